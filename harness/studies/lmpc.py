"""Chapters 2 and 3 reproduced on the dissertation's own linear F-16 model, read from the logs.

One command flies the three runs through the bridge (plant "linear", sensors "truth"), reads
their MCAP logs back, computes the metrics with :mod:`harness.metrics` and prints them beside
the dissertation's:

    PYTHONPATH=. python -m harness.studies.lmpc          # or: viper lmpc reproduce
    PYTHONPATH=. python -m harness.studies.lmpc jsbsim   # JSBSim pull-up 30-45 deg, LQR/LMPC/FD
    PYTHONPATH=. python -m harness.studies.lmpc detection  # FD delay / false alarms sweep

1. chapter 2 (2.4.3.3): alpha +60 deg at 1 s, back at 6 s, Table 2.3 limits; the dissertation
   reports a settling time of about 1.5 s (no other number);
2. chapter 3 (3.5.2) without the FD: the same under a time-varying elevator stall load;
   dissertation t_r 1.30 s, t_s 3.00 s, M_p 8.3 %;
3. chapter 3 with the FD module: dissertation t_r 1.20 s, t_s 2.50 s, M_p 3.3 %.

What the dissertation does not give, and what we chose (all recorded in the logs' metadata):

- The maneuver is a 60 deg step of the model's *deviation* alpha (the linear model has no
  absolute alpha; "back to 0" is back to trim): the reference is trim + 60 deg.
- Sample time Ts = 0.02 s (the elevator's 20.2 rad/s lag is 2.5 samples; the text cites
  1 ms from its reference [30] for a much larger model), plant step 0.01 s.
- Horizons P = 40 (0.8 s, about one short-period time constant), N = 10.
- Weights as printed in 2.4.3.3: q = diag(1, 0, 0) on (alpha, thrust, elevator), r = diag(1, 1)
  on the input increments, with alpha in deg, thrust in klb and elevator in deg (the text
  does not give the units the weights apply to).
- Alpha's Table 2.3 range -20..90 deg is a soft output bound; u and du bounds are hard.
- The stall load: the dissertation's figures are not in our copy of the text. We use a
  saturation whose lower (trailing-edge-up) limit rises from -25 deg to about -15 deg from
  1.2 s and wanders between -13.5 and -15.5 deg until 5.5 s (the shipped fault
  ``elevator-stall-linear``). The shipped ``elevator-stall`` schedule (made for JSBSim,
  lower limit up to -10.5 deg) asks the linear model for more than it can give: holding
  +60 deg needs about -11 deg of elevator, so it cannot settle under that one, with or
  without detection.
- FD (section 3.4): dd = 5 control steps (0.1 s), C_e^th = 1 deg (fault-free runs stay below
  0.05 deg: the predicted actuator is the plant's own), gamma = 0.5 deg, alpha = 2 deg, delay
  0.5 s. The text chose them "by trial and error" and prints none.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from aircraft.states import DEG, S, U
from harness import faults
from harness.campaign.command import add_backend_options
from harness.plots import pyplot, save_figure

#: What the dissertation reports (None: not reported).
DISSERTATION = {
    "ch2": {"rise_time_s": None, "settling_time_s": 1.5, "overshoot_pct": None},
    "ch3_no_fd": {"rise_time_s": 1.30, "settling_time_s": 3.00, "overshoot_pct": 8.3},
    "ch3_fd": {"rise_time_s": 1.20, "settling_time_s": 2.50, "overshoot_pct": 3.3},
}

TS_S = 0.02
PLANT_RATE_HZ = 100.0
ALPHA_STEP_DEG = 60.0
#: Our tuning (see the module docstring); the controller options of every run.
TUNING = {
    "P": 40, "N": 10, "q": [1.0, 0.0, 0.0], "r": [1.0, 1.0],
    "fd": {"window": 5, "threshold_deg": 1.0, "gamma_deg": 0.5, "alpha_deg": 2.0,
           "delay_s": 0.5},
}


def options_for(controller: str, options: dict | None = None) -> dict:
    """A run's controller options: ``options`` (default :data:`TUNING`), its fault
    detector's (``fd``) only for ``lmpc-fd``, the one with a detector."""
    out = dict(options or TUNING)
    if controller != "lmpc-fd":
        out.pop("fd", None)
    return out


#: The time-varying elevator stall load used on the linear model (chapter 3).
STALL_TOML = (faults.SHIPPED_DIR / "elevator-stall-linear.toml").read_text()

CASES = (
    ("ch2", "chapter 2: 60 deg alpha, no fault", "lmpc", False),
    ("ch3_no_fd", "chapter 3: stall load, MPC without FD", "lmpc", True),
    ("ch3_fd", "chapter 3: stall load, MPC with FD", "lmpc-fd", True),
)


def fly(case: str, controller: str, fault_path: Path | None, out_dir: Path,
        options: dict | None = None):
    """Fly one case through the bridge; returns (RunResult, metrics dict from the log)."""
    from aircraft.linear_plant import LinearPlant
    from harness.bridge import RunConfig, run
    from harness.log import read_run
    from harness.metrics import run_metrics

    alpha0_deg = LinearPlant().trim(500.0, 15000.0).x[S.ALPHA] / DEG
    cfg = RunConfig(
        maneuver="pullup", controller=controller, plant="linear",
        target_deg=alpha0_deg + ALPHA_STEP_DEG, sensors="truth",
        fault=None if fault_path is None else str(fault_path), plant_rate_hz=PLANT_RATE_HZ,
        control_period_s=TS_S, controller_options=options_for(controller, options),
        out=out_dir / f"{case}.mcap",
    )
    res = run(cfg)
    if res.status != "ok":
        raise RuntimeError(f"{case}: run aborted: {res.reason}")
    data = read_run(res.log_path)
    return res, data, run_metrics(data)


def reproduce(out_dir: Path = Path("logs/lmpc"), plots: bool = True,
              options: dict | None = None) -> dict:
    """Fly the three cases, print ours beside the dissertation's, write results.json (+ png)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fault_path = faults.SHIPPED_DIR / "elevator-stall-linear.toml"
    results, runs = {}, {}
    for case, title, controller, faulty in CASES:
        res, data, m = fly(case, controller, fault_path if faulty else None, out_dir, options)
        step = m["alpha"]["steps"][0]
        results[case] = {
            "title": title, "log": str(res.log_path),
            "rise_time_s": step["rise_time_s"], "settling_time_s": step["settling_time_s"],
            "overshoot_pct": step["overshoot_pct"],
            "steady_state_error_deg": _deg(step["steady_state_error"]),
            "return_step": {k: m["alpha"]["steps"][1][k] for k in
                            ("rise_time_s", "settling_time_s", "overshoot_pct")},
            "limit_violations": m["limit_violations"]["count"],
            "solve_time_median_ms": m["compute"]["solve_time_median_ms"],
            "solve_time_max_ms": m["compute"]["solve_time_max_ms"],
            "status": m["compute"]["status"], "events": m["events"],
            "dissertation": DISSERTATION[case],
        }
        runs[case] = data
    print_table(results)
    (out_dir / "results.json").write_text(json.dumps(
        {"tuning": options or TUNING, "Ts_s": TS_S, "plant_rate_hz": PLANT_RATE_HZ,
         "results": results}, indent=2))
    print(f"wrote {out_dir / 'results.json'}")
    if plots:
        plot(runs, out_dir / "lmpc_ch2_ch3.png")
    return results


def _deg(v: float | None) -> float | None:
    return None if v is None else v / DEG


def _fmt(v: float | None, unit: str) -> str:
    return "  --  " if v is None else f"{v:5.2f}{unit}" if unit == " s" else f"{v:5.1f}{unit}"


def print_table(results: dict) -> None:
    """Our metrics beside the dissertation's (the 60 deg step at 1 s)."""
    print("\nalpha +60 deg step at 1 s on the linear F-16 model (metrics from the MCAP logs)")
    print(f"{'case':42s} {'':5s} {'t_r':>8s} {'t_s':>8s} {'M_p':>8s}   notes")
    for r in results.values():
        d = r["dissertation"]
        print(f"{r['title']:42s} {'ours':5s} {_fmt(r['rise_time_s'], ' s'):>8s} "
              f"{_fmt(r['settling_time_s'], ' s'):>8s} {_fmt(r['overshoot_pct'], ' %'):>8s}   "
              f"sse {r['steady_state_error_deg']:+.3f} deg, limit violations "
              f"{r['limit_violations']}, solve median {r['solve_time_median_ms']:.2f} ms")
        print(f"{'':42s} {'diss.':5s} {_fmt(d['rise_time_s'], ' s'):>8s} "
              f"{_fmt(d['settling_time_s'], ' s'):>8s} {_fmt(d['overshoot_pct'], ' %'):>8s}")
        ev = {k: v for k, v in r["events"].items() if k not in ("run_start", "run_end")}
        if ev:
            print(f"{'':42s} events: {ev}")


def plot(runs: dict, path: Path) -> None:
    plt = pyplot()

    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for case, title, *_ in CASES:
        d = runs[case]
        t = d.plant["t_s"]
        a0 = d.plant["x"][0, S.ALPHA]
        ax[0].plot(t, (d.plant["x"][:, S.ALPHA] - a0) / DEG, label=title)
        ax[1].plot(t, d.plant["surfaces"][:, U.ELEVATOR] / DEG, label=title)
    d = runs["ch3_fd"]
    ax[1].plot(d.plant["t_s"], d.plant["limits_lower"][:, U.ELEVATOR] / DEG, "k:",
               label="stall-load lower limit")
    fd = d.control["extra"].get("fd_lower_deg")
    if fd is not None:
        ax[1].plot(d.control["t_s"], fd, "r--", lw=0.8, label="FD's reconfigured lower bound")
    tc = d.control["t_s"]
    ref = d.control["ref"]["alpha"]
    ax[0].plot(tc, (ref - ref[0]) / DEG, "k--", lw=0.8, label="reference")
    ax[0].set_ylabel("alpha - trim (deg)")
    ax[1].set_ylabel("elevator (deg)")
    ax[1].set_xlabel("t (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    save_figure(fig, path, "LMPC on the dissertation's linear F-16 model "
                "(figures 2.3-2.4, 3.3-3.6)")
    print(f"wrote {path}")


def metrics_within(results: dict, tol: dict) -> list[str]:
    """Names of the metrics farther than ``tol[metric]`` from the dissertation's (reported)."""
    bad = []
    for case, r in results.items():
        for k, v in r["dissertation"].items():
            if v is not None and (r[k] is None or abs(r[k] - v) > tol[k]):
                bad.append(f"{case}.{k}: ours {r[k]}, dissertation {v}")
    return bad


# --------------------------------------------------------------------------------------------
# The JSBSim pull-up: LQR, LMPC, LMPC+FD side by side, with and without a stall load
# --------------------------------------------------------------------------------------------

#: A heavier stall load for the JSBSim pull-up: the shipped ``elevator-stall`` does not bind
#: there (the MPC's pull-up needs at most about -15 deg, and only before the limit rises).
STALL_JSBSIM_TOML = (faults.SHIPPED_DIR / "elevator-stall-heavy.toml").read_text()


#: The JSBSim comparison's controllers: (label, registry name, options). "lmpc-trim" is the
#: LMPC with its one linearisation at trim (the unscheduled design), for reference: it holds
#: 30 and 35 deg but overshoots 40 deg by half and then stalls out (the run aborts).
JSBSIM_CONTROLLERS: tuple[tuple[str, str, dict], ...] = (
    ("lqr", "lqr", {}),
    ("lmpc-trim", "lmpc", {"scheduled": False, "r": [100.0, 100.0]}),
    ("lmpc", "lmpc", {}),
    ("lmpc-fd", "lmpc-fd", {}),
)


def jsbsim_compare(out_dir: Path = Path("logs/lmpc/jsbsim"), targets=(30.0, 40.0, 45.0),
                   controllers=JSBSIM_CONTROLLERS) -> list[dict]:
    """Fly ``pullup`` on JSBSim (full noisy sensors) per target, controller, fault; print.

    ``controllers``: (label, registry name, controller options) triples. 45 deg is the
    highest target the maneuver allows (the aerodynamic tables end there)."""
    from harness.bridge import RunConfig, run
    from harness.log import read_run
    from harness.metrics import run_metrics

    out_dir.mkdir(parents=True, exist_ok=True)
    fault_path = faults.SHIPPED_DIR / "elevator-stall-heavy.toml"
    rows = []
    for target in targets:
        for fault in (None, str(fault_path)):
            for c, reg, copts in controllers:
                name = f"pullup{target:g}-{c}-{'stall' if fault else 'nofault'}"
                print(f"  flying {name} ...", flush=True)
                res = run(RunConfig(maneuver="pullup", controller=reg, plant="jsbsim",
                                    target_deg=target, fault=fault, controller_options=copts,
                                    out=out_dir / f"{name}.mcap"))
                row = {"target_deg": target, "controller": c, "fault": bool(fault),
                       "log": str(res.log_path), "status": res.status, "reason": res.reason}
                try:
                    m = run_metrics(read_run(res.log_path))
                    st = m["alpha"]["steps"][0]
                    row.update({k: st[k] for k in ("rise_time_s", "settling_time_s",
                                                   "overshoot_pct")})
                    row["peak_deg"] = None if st["peak"] is None else st["peak"] / DEG
                    row["solve_median_ms"] = m["compute"]["solve_time_median_ms"]
                    row["events"] = {k: v for k, v in m["events"].items()
                                     if k not in ("run_start", "run_end")}
                except Exception as e:  # an aborted run's log still reads; say if not
                    row["error"] = f"{type(e).__name__}: {e}"
                rows.append(row)
    print("\npullup on JSBSim (full sensors), alpha step at 1 s, metrics from the logs")
    print(f"{'target':>6s} {'fault':>6s} {'controller':>10s} {'t_r':>7s} {'t_s':>7s} {'M_p':>7s} "
          f"{'peak':>7s} {'solve':>8s}  status / events")
    for r in rows:
        print(f"{r['target_deg']:6.0f} {('stall' if r['fault'] else '-'):>6s} "
              f"{r['controller']:>10s} {_fmt(r.get('rise_time_s'), ' s'):>7s} "
              f"{_fmt(r.get('settling_time_s'), ' s'):>7s} {_fmt(r.get('overshoot_pct'), ' %'):>7s}"
              f" {_fmt(r.get('peak_deg'), ' d'):>7s} {_fmt(r.get('solve_median_ms'), 'ms'):>8s}"
              f"  {r['status']} {r.get('events', '')}")
    (out_dir / "jsbsim.json").write_text(json.dumps(rows, indent=2))
    print(f"wrote {out_dir / 'jsbsim.json'}")
    return rows


# --------------------------------------------------------------------------------------------
# Detection quality: delay and false alarms for a few (dd, threshold), from logs
# --------------------------------------------------------------------------------------------


def _random_stall(rng: np.random.Generator) -> str:
    """A seeded stall load: lower elevator limit up to a random level at a random time."""
    t0 = rng.uniform(1.1, 2.5)
    level = rng.uniform(-18.0, -12.0)
    ramp = rng.uniform(0.2, 0.6)
    pts = [[t0, -25.0], [t0 + ramp, level]]
    t = t0 + ramp
    while t < 5.0:
        t += rng.uniform(0.3, 0.7)
        pts.append([round(t, 3), round(level + rng.uniform(-1.5, 1.5), 3)])
    pts.append([round(t + 0.3, 3), -25.0])
    body = ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in pts)
    return (f'name = "stall-seeded"\n[[limit]]\nsurface = "elevator"\nbound = "lower"\n'
            f"points_deg = [{body}]\n")


def detection_first(data, opts, period_s: float) -> float | None:
    """Replay the fault detector on a logged run; time of its first detection or None.

    Until its first detection the detector does not act on the loop, so replaying it on a
    run flown without it gives exactly the first detection it would have made in the loop.
    """
    from aircraft.plant import SurfaceLimits
    from controllers.fault_detect import FaultDetector
    from core.interfaces import ControlInput

    fd = FaultDetector(opts, period_s)
    c = data.control
    nom = SurfaceLimits()
    u_prev = np.asarray(data.metadata["run"]["trim_u"], float)
    for k in range(len(c["t_s"])):
        inp = ControlInput(float(c["t_s"][k]), c["x_hat"][k], c["meas_surfaces"][k], {},
                           u_prev)
        _, ev, _ = fd.update(inp, nom)
        if any(e[0] == "fault_detected" for e in ev):
            return float(c["t_s"][k])
        u_prev = c["u_cmd"][k]
    return None


def fault_binds_at(data, tol_deg: float = 0.05) -> float | None:
    """First time a fault limit cuts into the elevator command (the fault becomes visible)."""
    p = data.plant
    cut = p["limits_lower"][:, U.ELEVATOR] - p["u_cmd"][:, U.ELEVATOR] > tol_deg * DEG
    cut |= p["u_cmd"][:, U.ELEVATOR] - p["limits_upper"][:, U.ELEVATOR] > tol_deg * DEG
    i = np.flatnonzero(cut)
    return float(p["t_s"][i[0]]) if i.size else None


def detection_sweep(out_dir: Path = Path("logs/lmpc/detection"), n_faulty: int = 10,
                    n_free: int = 5, windows=(1, 3, 5, 10, 20),
                    thresholds_deg=(0.1, 0.2, 0.5, 1.0, 2.0), plots: bool = True,
                    backend: str = "local", workers: int | None = None) -> dict:
    """Fly seeded stall loads and fault-free runs (linear plant, noisy ``full`` sensors, LMPC
    without FD) as one campaign (:func:`harness.campaign.run_campaign`: logs in
    ``out_dir/runs/``, a rerun flies none again), replay the detector on every log for every
    (dd, threshold); print and plot detection delay (from the time the fault first cuts into
    the command) and false alarms."""
    from aircraft.linear_plant import LinearPlant
    from controllers.fault_detect import FdOptions
    from harness.campaign import run_campaign
    from harness.log import read_run

    out_dir.mkdir(parents=True, exist_ok=True)
    alpha0_deg = LinearPlant().trim(500.0, 15000.0).x[S.ALPHA] / DEG
    rng = np.random.default_rng(2026)
    configs = []
    for i in range(n_faulty + n_free):
        fault = None
        if i < n_faulty:
            fault = out_dir / f"stall-{i:02d}.toml"
            fault.write_text(_random_stall(rng))
        configs.append({"maneuver": "pullup", "controller": "lmpc", "plant": "linear",
                        "target_deg": alpha0_deg + ALPHA_STEP_DEG, "sensors": "full",
                        "seed": i, "fault": None if fault is None else str(fault),
                        "control_period_s": TS_S,
                        "controller_options": options_for("lmpc")})
    print(f"fault detection: {n_faulty} seeded stall loads and {n_free} fault-free runs "
          f"({backend}), logs in {out_dir / 'runs'}", flush=True)
    res = run_campaign(configs, backend=backend, workers=workers, out=out_dir,
                       name="lmpc detection")
    runs = []
    for i, row in enumerate(res.rows):
        if res.log(i) is None:
            raise RuntimeError(f"detection run {i} could not be flown: {row['reason']}")
        d = read_run(res.log(i))
        faulty = i < n_faulty
        runs.append((faulty, d, fault_binds_at(d) if faulty else None))
    table = []
    for dd in windows:
        for th in thresholds_deg:
            opts = FdOptions(window=dd, threshold_deg=th)
            delays, missed, false_alarms, exercised = [], 0, 0, 0
            for faulty, d, t_bind in runs:
                t_det = detection_first(d, opts, TS_S)
                if not faulty or t_bind is None:
                    false_alarms += t_det is not None
                    continue
                exercised += 1
                if t_det is None:
                    missed += 1
                elif t_det < t_bind - 1e-9:
                    false_alarms += 1
                else:
                    delays.append(t_det - t_bind)
            table.append({
                "window": dd, "threshold_deg": th, "faulty_runs_exercised": exercised,
                "detected": len(delays), "missed": missed, "false_alarms": false_alarms,
                "runs": len(runs),
                "delay_median_s": float(np.median(delays)) if delays else None,
                "delay_max_s": float(np.max(delays)) if delays else None,
            })
    print("\nfault detection quality (linear plant, noisy surface sensors 0.05 deg, LMPC; FD "
          "replayed on the logs)")
    print(f"{'dd':>3s} {'C_th':>6s} {'detected':>9s} {'missed':>7s} {'false':>6s} "
          f"{'delay med':>10s} {'delay max':>10s}")
    for r in table:
        print(f"{r['window']:3d} {r['threshold_deg']:6.2f} "
              f"{r['detected']:4d}/{r['faulty_runs_exercised']:<4d} {r['missed']:7d} "
              f"{r['false_alarms']:3d}/{r['runs']:<2d} {_fmt(r['delay_median_s'], ' s'):>10s} "
              f"{_fmt(r['delay_max_s'], ' s'):>10s}")
    (out_dir / "detection.json").write_text(json.dumps(table, indent=2))
    print(f"wrote {out_dir / 'detection.json'}")
    if plots:
        _plot_detection(table, windows, thresholds_deg, out_dir / "detection.png")
    return {"table": table}


def _plot_detection(table, windows, thresholds, path: Path) -> None:
    plt = pyplot()

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for dd in windows:
        rows = [r for r in table if r["window"] == dd]
        th = [r["threshold_deg"] for r in rows]
        ax[0].plot(th, [np.nan if r["delay_median_s"] is None else r["delay_median_s"]
                        for r in rows], "o-", label=f"dd = {dd}")
        ax[1].plot(th, [r["false_alarms"] for r in rows], "o-", label=f"dd = {dd}")
    ax[0].set_ylabel("median detection delay (s)")
    ax[1].set_ylabel(f"false alarms (of {table[0]['runs']} runs)")
    for a in ax:
        a.set_xscale("log")
        a.set_xlabel("threshold C_e^th (deg)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    save_figure(fig, path, "Fault detection (3.4): delay and false alarms, seeded stall loads")
    print(f"wrote {path}")


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """``viper lmpc reproduce``: append to harness.cli's subcommands."""
    p = sub.add_parser("lmpc", help="linear MPC and fault detection (ch. 2-3) on the "
                       "dissertation's linear F-16 model")
    p.add_argument("what", choices=("reproduce", "jsbsim", "detection"),
                   help="reproduce: chapters 2-3 on the linear model; jsbsim: the pull-up with "
                   "LQR, LMPC, LMPC+FD, with and without a stall load; detection: delay and "
                   "false alarms of the FD for a few (dd, threshold)")
    p.add_argument("--out", type=Path, default=None, help="log/plot folder (default "
                   "logs/lmpc[/jsbsim|/detection])")
    p.add_argument("--options", type=json.loads, default=None,
                   help="controller options as JSON (default: the recorded tuning)")
    add_backend_options(p, note="detection only")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=cmd_lmpc)


def cmd_lmpc(a: argparse.Namespace) -> int:
    if a.options is not None and not isinstance(a.options, dict):
        raise ValueError(f"--options {a.options!r}; allowed: a JSON object")
    if a.workers is not None and a.workers < 1:
        raise ValueError(f"--workers {a.workers}; allowed: an integer >= 1")
    if a.what == "reproduce":
        reproduce(a.out or Path("logs/lmpc"), plots=not a.no_plots, options=a.options)
    elif a.what == "jsbsim":
        jsbsim_compare(a.out or Path("logs/lmpc/jsbsim"))
    else:
        detection_sweep(a.out or Path("logs/lmpc/detection"), plots=not a.no_plots,
                        backend=a.backend, workers=a.workers)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m harness.studies.lmpc")
    add_subcommand(p.add_subparsers(dest="command", required=True))
    argv = list(argv if argv is not None else __import__("sys").argv[1:])
    if not argv or argv[0] not in ("reproduce", "jsbsim", "detection"):
        argv = ["reproduce", *argv]
    a = p.parse_args(["lmpc", *argv])
    return a.func(a)


if __name__ == "__main__":
    raise SystemExit(main())
