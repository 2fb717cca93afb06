"""Chapter 5 on JSBSim: the offset-free NMPC's flights and its Lyapunov check, from the logs.

    viper nmpc flights [--out DIR]     # the pull-ups, herbst, the stall load: tr/ts/OS/sse
    viper nmpc lyapunov [--runs 20]    # section 5.8 / figure 5.17: the optimal cost from
                                       # random starts around trim, the share that decreases

``flights``: the NMPC with the UKF (noisy ``full`` sensors, and ``alpha-psi``: alpha and
heading only) on the pull-up to 30, 40 and 45 deg from trim (500 ft/s, 15 000 ft), on herbst,
and on the 40 deg pull-up under the heavy elevator stall load with the limits as the actuators
report them and as the chapter-3 detector finds them; the LQR and the LMPC on the same
pull-ups beside it, and the dissertation's NMPC (5.7: tr 1.0 s, ts 2.5 s, OS 8 %).

``lyapunov``: the regulation problem of 5.8. Each run starts at the trim plus a random offset
(alpha and beta +-3 deg, bank +-10 deg, p, q, r +-10 deg/s, Vt +-20 ft/s; seeded) and holds
the trim (maneuver ``hold``); the Lyapunov candidate is the controller's optimal cost (5.51),
logged every step. Reported: per run and over all, the share of steps where it decreases
(5.53), and whether it ends below one-thousandth of its start; plotted like figure 5.17.
The cost is that of the real-time iteration's one QP (the plan is not iterated to the optimum
in a step), so a small increase can mark the plan's improvement rather than a rise.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from aircraft.states import DEG
from harness.campaign.command import add_backend_options
from harness.plots import pyplot, save_figure

#: The dissertation's NMPC on its own model (section 5.7).
DISSERTATION_NMPC = {"rise_time_s": 1.0, "settling_time_s": 2.5, "overshoot_pct": 8.0}
#: Random start: uniform within +- these (user-facing units).
OFFSETS = {"alpha_deg": 3.0, "beta_deg": 3.0, "phi_deg": 10.0, "p_dps": 10.0, "q_dps": 10.0,
           "r_dps": 10.0, "vt_fps": 20.0}


def _fly(configs: list, out: Path, name: str, backend: str = "local",
         workers: int | None = None) -> list:
    """Fly every RunConfig as one campaign (logs in ``out/runs``, a rerun flies nothing
    twice); (its result row, its log read back) per run, in order."""
    from harness.campaign import run_campaign

    return run_campaign(configs, backend=backend, workers=workers, out=out,
                        name=name).rows_and_data()


def flight_cases() -> list[tuple[str, object]]:
    """(label, RunConfig) of every flight of the table."""
    from harness.bridge import RunConfig

    cases = []
    for tgt in (30.0, 40.0, 45.0):
        for sens in ("full", "alpha-psi"):
            cases.append((f"nmpc {sens} pullup {tgt:g}", RunConfig(
                maneuver="pullup", controller="nmpc", sensors=sens, estimator="ukf",
                target_deg=tgt)))
        for ctrl in ("lqr", "lmpc"):
            cases.append((f"{ctrl} full pullup {tgt:g}", RunConfig(
                maneuver="pullup", controller=ctrl, sensors="full", target_deg=tgt)))
    cases.append(("nmpc full herbst", RunConfig(maneuver="herbst", controller="nmpc",
                                                sensors="full", estimator="ukf")))
    for lim in ("reported", "detected"):
        cases.append((f"nmpc stall-heavy ({lim} limits) pullup 40", RunConfig(
            maneuver="pullup", controller="nmpc", sensors="full", estimator="ukf",
            target_deg=40.0, fault="elevator-stall-heavy", controller_options={"limits": lim})))
    return cases


def flights(out: Path, backend: str = "local", workers: int | None = None) -> list[dict]:
    from harness.metrics import run_metrics

    out.mkdir(parents=True, exist_ok=True)
    cases = flight_cases()
    rows = []
    flown = _fly([c for _, c in cases], out, "nmpc-flights", backend, workers)
    for (label, _), (row, log) in zip(cases, flown, strict=True):
        if log is None:
            rows.append({"case": label, "status": "failed", "log": ""})
            continue
        m = run_metrics(log)
        a = m.get("alpha", {})
        sse = a.get("steady_state_error")
        rows.append({"case": label, "status": row["status"],
                     "rise_time_s": a.get("rise_time_s"),
                     "settling_time_s": a.get("settling_time_s"),
                     "overshoot_pct": a.get("overshoot_pct"),
                     "sse_deg": None if sse is None else sse / DEG,
                     "violations": m["limit_violations"]["count"],
                     "criteria": "pass" if all(c["passed"] for c in m["criteria"].values())
                     else "FAIL",
                     "compute_median_ms": m["compute"]["solve_time_median_ms"],
                     "log": str(out / row["log"])})
    with open(out / "flights.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["case", "status", "rise_time_s", "settling_time_s",
                                          "overshoot_pct", "sse_deg", "violations", "criteria",
                                          "compute_median_ms", "log"], restval="")
        w.writeheader()
        w.writerows(rows)
    md = ["| case | tr s | ts s | OS % | sse deg | violations | criteria | compute ms |",
          "|---|---|---|---|---|---|---|---|",
          f"| dissertation NMPC (5.7, its own model) | {DISSERTATION_NMPC['rise_time_s']} | "
          f"{DISSERTATION_NMPC['settling_time_s']} | {DISSERTATION_NMPC['overshoot_pct']} | "
          "- | - | - | 21x slower than real time |"]
    for r in rows:
        if r["status"] == "failed":
            md.append(f"| {r['case']} (FAILED to fly) | - | - | - | - | - | - | - |")
            continue
        md.append(f"| {r['case']}{'' if r['status'] == 'ok' else ' (ABORTED)'} | "
                  f"{_f(r['rise_time_s'])} | {_f(r['settling_time_s'])} | "
                  f"{_f(r['overshoot_pct'], 1)} | {_f(r['sse_deg'])} | {r['violations']} | "
                  f"{r['criteria']} | {_f(r['compute_median_ms'])} |")
    (out / "flights.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"wrote {out / 'flights.md'} and {out / 'flights.csv'}")
    return rows


def _f(v, nd: int = 2) -> str:
    return "-" if v is None or v != v else f"{v:.{nd}f}"


def lyapunov(out: Path, runs: int = 20, seed: int = 0, options: dict | None = None,
             plots: bool = True, backend: str = "local", workers: int | None = None) -> dict:
    from harness.bridge import RunConfig

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    configs, starts = [], []
    for i in range(runs):
        off = {k: float(rng.uniform(-v, v)) for k, v in OFFSETS.items()}
        starts.append(off)
        configs.append(RunConfig(maneuver="hold", controller="nmpc", sensors="truth",
                                 estimator="passthrough", initial_offset=off,
                                 controller_options=dict(options or {}), seed=i))
    per_run, curves = [], []
    for off, (row, log) in zip(starts, _fly(configs, out, "nmpc-lyapunov", backend, workers),
                               strict=True):
        if log is None:
            per_run.append({"start": off, "status": "failed"})
            continue
        t = np.asarray(log.control["t_s"], float)
        v = np.asarray([np.nan if c is None else c for c in log.control["cost"]], float)
        dv = np.diff(v)
        ok = np.isfinite(dv)
        share = float(np.mean(dv[ok] < 0)) if ok.any() else float("nan")
        # steps where V is already at the noise floor (1e-6 of its start) count as settled
        floor = 1e-6 * v[0]
        active = ok & (v[:-1] > floor)
        share_active = float(np.mean(dv[active] < 0)) if active.any() else float("nan")
        per_run.append({"start": off, "status": row["status"], "V0": float(v[0]),
                        "V_end": float(v[-1]), "decrease_share": share,
                        "decrease_share_above_floor": share_active,
                        "converged": bool(v[-1] < 1e-3 * v[0])})
        curves.append((t, v))
    allv = [r for r in per_run if r["status"] == "ok"]
    summary = {"runs": runs, "flown": len(allv),
               "decrease_share_mean": float(np.mean([r["decrease_share"] for r in allv])),
               "decrease_share_above_floor_mean": float(np.nanmean(
                   [r["decrease_share_above_floor"] for r in allv])),
               "converged": int(sum(r["converged"] for r in allv)),
               "offsets": OFFSETS, "seed": seed, "per_run": per_run}
    (out / "lyapunov.json").write_text(json.dumps(summary, indent=2))
    if plots:
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(7, 4))
        for t, v in curves:
            ax.semilogy(t, np.maximum(v, 1e-12), lw=0.8)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("optimal cost V (Lyapunov candidate)")
        ax.grid(True, which="both", alpha=0.3)
        save_figure(fig, out / "lyapunov.png",
                    f"NMPC from {runs} random starts around trim (cf. figure 5.17): V falls in "
                    f"{100 * summary['decrease_share_above_floor_mean']:.0f} % of steps")
    print(f"{summary['flown']}/{runs} runs flown; V decreases in "
          f"{100 * summary['decrease_share_mean']:.1f} % of steps (in "
          f"{100 * summary['decrease_share_above_floor_mean']:.1f} % of those above "
          f"1e-6 of its start); {summary['converged']} runs end below 1e-3 of their start")
    print(f"wrote {out / 'lyapunov.json'}" + (f" and {out / 'lyapunov.png'}" if plots else ""))
    return summary


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """``viper nmpc flights|lyapunov``."""
    p = sub.add_parser("nmpc", help="the offset-free NMPC (ch. 5) on JSBSim: its flights beside "
                       "the dissertation's, and the Lyapunov check of 5.8")
    p.add_argument("what", choices=("flights", "lyapunov"),
                   help="flights: pull-ups, herbst and the stall load, tr/ts/OS/sse beside LQR, "
                   "LMPC and the dissertation; lyapunov: the optimal cost from random starts")
    p.add_argument("--out", type=Path, default=None,
                   help="log/plot folder (default logs/nmpc/flights or logs/nmpc/lyapunov)")
    p.add_argument("--runs", type=int, default=20, help="lyapunov: random starts")
    p.add_argument("--seed", type=int, default=0, help="lyapunov: seed of the starts")
    p.add_argument("--no-plots", action="store_true")
    add_backend_options(p)
    p.set_defaults(func=cmd_nmpc)


def cmd_nmpc(a: argparse.Namespace) -> int:
    if a.what == "flights":
        flights(a.out or Path("logs/nmpc/flights"), a.backend, a.workers)
    else:
        if a.runs < 1:
            raise ValueError(f"--runs {a.runs}; allowed: >= 1")
        lyapunov(a.out or Path("logs/nmpc/lyapunov"), a.runs, a.seed, plots=not a.no_plots,
                 backend=a.backend, workers=a.workers)
    return 0
