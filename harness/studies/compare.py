"""Table 7.1 on a plant none of the controllers wrote: every controller, maneuver and fault.

    viper compare [--out DIR] [--controllers ...] [--maneuvers pullup herbst]

Flies (seeded, noisy ``full`` sensors; each controller with the estimator the registry gives
it, the NMPCs the UKF) every combination of the controllers lqr, lmpc, lmpc-fd, blocking, nmpc,
smpc, smpc-fd (the limits from the chapter-3 detector rather than as the actuators report
them), the maneuvers pull-up to 40 deg and herbst, and fault-free / the heavy elevator stall
load / the stuck aileron, where the registry says the combination fits (the linear MPCs control
no lateral axis: no herbst), and writes:

* ``table71.md`` and ``table71.csv``: per run, alpha's rise time (10-90 %), settling time
  (2 %), overshoot and steady-state error, the surface-limit violations, the maneuver's
  criteria, the compute per control step (median and p99, the bridge's clock), with the
  dissertation's Table 7.1 beside (LMPC 1.2 / 2.2 / 3.3 %, NMPC 1.0 / 2.5 / 8.0 %, SMPC 0.1 /
  0.2 / 0.0 %, STSMC 1.7 / 2.5 / 0.0 %; on its own simplified model) and, when ``--bound``
  names a time-optimal bound's JSON (``viper bound``), each rise time as a ratio to it;
* ``<maneuver>-<fault>.png``: every controller's flight overlaid, per maneuver and fault.

The logs are the record (``<out>/runs``); the table is read from them.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from aircraft.states import DEG
from harness.campaign.command import add_backend_options

#: The dissertation's Table 7.1 (its own model): (tr s, ts s, OS %).
TABLE_7_1 = {"lmpc": (1.2, 2.2, 3.3), "nmpc": (1.0, 2.5, 8.0), "smpc": (0.1, 0.2, 0.0),
             "stsmc": (1.7, 2.5, 0.0)}
CONTROLLERS = ("lqr", "lmpc", "lmpc-fd", "blocking", "nmpc", "smpc", "smpc-fd")
MANEUVERS = {"pullup": {"target_deg": 40.0}, "herbst": {}}
FAULTS = {"none": None, "stall": "elevator-stall-heavy", "stuck": "aileron-stuck"}


def cases(out: Path, controllers=CONTROLLERS, maneuvers=tuple(MANEUVERS), seed: int = 0
          ) -> list[tuple[dict, object]]:
    """(labels, RunConfig) of every combination that fits."""
    from harness import maneuvers as man_files
    from harness import registry
    from harness.bridge import RunConfig

    todo = []
    for m in maneuvers:
        man = man_files.load(m)
        for fname, fault in FAULTS.items():
            for c in controllers:
                try:  # each with the estimator the registry gives it (the NMPCs: the UKF)
                    registry.check(man, c, "jsbsim", "full")
                except ValueError:
                    continue  # the combination does not fit (e.g. lmpc on herbst)
                cfg = RunConfig(maneuver=m, controller=c, sensors="full", fault=fault,
                                seed=seed, **MANEUVERS[m])
                todo.append(({"maneuver": m, "fault": fname, "controller": c}, cfg))
    return todo


def row_of(labels: dict, flown: dict, log, bound: dict | None) -> dict:
    from harness.metrics import run_metrics

    if log is None:
        return {**labels, "status": "failed", "criteria": f"FAILED to fly: "
                f"{flown.get('reason', '')}", "violations": "-"}
    m = run_metrics(log)
    a = m.get("alpha") or {}
    sse = a.get("steady_state_error")
    ct = np.asarray(log.control.get("controller_time_s", []), float) * 1e3
    ct = ct[np.isfinite(ct)]
    row = {**labels, "status": flown["status"],
           "rise_time_s": a.get("rise_time_s"), "settling_time_s": a.get("settling_time_s"),
           "overshoot_pct": a.get("overshoot_pct"),
           "sse_deg": None if sse is None else sse / DEG,
           "violations": m["limit_violations"]["count"],
           "criteria": "pass" if all(c["passed"] for c in m["criteria"].values()) else
           "FAIL: " + ", ".join(k for k, c in m["criteria"].items() if not c["passed"]),
           "compute_median_ms": float(np.median(ct)) if ct.size else None,
           "compute_p99_ms": float(np.percentile(ct, 99)) if ct.size else None,
           "log": str(log.path)}
    tb = (bound or {}).get("rise_time_s")
    if tb and row["rise_time_s"] and labels["maneuver"] == "pullup":
        row["rise_vs_bound"] = row["rise_time_s"] / tb
    return row


def compare(out: Path, controllers=CONTROLLERS, maneuvers=tuple(MANEUVERS),
            bound_json: Path | None = None, plots: bool = True, backend: str = "local",
            workers: int | None = None) -> list[dict]:
    from harness.campaign import run_campaign

    out.mkdir(parents=True, exist_ok=True)
    bound = json.loads(Path(bound_json).read_text()) if bound_json else None
    todo = cases(out, controllers, maneuvers)
    # one campaign: logs in out/runs, a rerun flies nothing twice
    flown = run_campaign([c for _, c in todo], backend=backend, workers=workers, out=out,
                         name="compare").rows_and_data()
    rows = [row_of(lab, row, log, bound) for (lab, _), (row, log) in
            zip(todo, flown, strict=True)]
    fields = ["maneuver", "fault", "controller", "status", "rise_time_s", "settling_time_s",
              "overshoot_pct", "sse_deg", "violations", "criteria", "compute_median_ms",
              "compute_p99_ms", "rise_vs_bound", "log"]
    with open(out / "table71.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    md = ["# Table 7.1 on JSBSim", "",
          "alpha's first step (tr 10-90 %, ts 2 %, OS), noisy full sensors, seed 0; the "
          "dissertation's numbers are for its own model.", "",
          "| maneuver | fault | controller | tr s | ts s | OS % | sse deg | violations | "
          "criteria | compute median / p99 ms | Table 7.1 tr / ts / OS |"
          + (" tr / bound |" if bound else ""),
          "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if bound else "")]
    for r in rows:
        ref = TABLE_7_1.get(r["controller"].replace("-fd", ""))
        ref_s = "-" if ref is None else " / ".join(f"{v:g}" for v in ref)
        md.append(f"| {r['maneuver']} | {r['fault']} | {r['controller']}"
                  f"{'' if r['status'] == 'ok' else ' (ABORTED)'} | {_f(r['rise_time_s'])} | "
                  f"{_f(r['settling_time_s'])} | {_f(r['overshoot_pct'], 1)} | "
                  f"{_f(r['sse_deg'])} | {r['violations']} | {r['criteria']} | "
                  f"{_f(r['compute_median_ms'])} / {_f(r['compute_p99_ms'])} | {ref_s} |"
                  + (f" {_f(r.get('rise_vs_bound'))} |" if bound else ""))
    md += ["", f"STSMC (Table 7.1, [105], thrust vectoring): {TABLE_7_1['stsmc'][0]} / "
           f"{TABLE_7_1['stsmc'][1]} / {TABLE_7_1['stsmc'][2]} %"]
    (out / "table71.md").write_text("\n".join(md) + "\n")
    if plots:
        from harness.plots import run_figure

        for m in maneuvers:
            for fname in FAULTS:
                logs = [log for (lab, _), (_, log) in zip(todo, flown, strict=True)
                        if lab["maneuver"] == m and lab["fault"] == fname and log is not None]
                if logs:
                    run_figure(logs, out / f"{m}-{fname}.png")
    print("\n".join(md))
    print(f"wrote {out / 'table71.md'}, {out / 'table71.csv'}"
          + (" and the overlay plots" if plots else ""))
    return rows


def _f(v, nd: int = 2) -> str:
    return "-" if v is None or v != v else f"{v:.{nd}f}"


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="Table 7.1 on JSBSim: every controller on the pull-up "
                       "and herbst, fault-free, stall load and stuck aileron")
    p.add_argument("--out", type=Path, default=Path("logs/compare"),
                   help="folder of the logs, table and plots (default logs/compare)")
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS),
                   help=f"default: {' '.join(CONTROLLERS)}")
    p.add_argument("--maneuvers", nargs="+", default=list(MANEUVERS), choices=list(MANEUVERS),
                   help="default: pullup herbst")
    p.add_argument("--bound", type=Path, default=None,
                   help="a time-optimal bound's JSON (viper bound): rise times as ratios to it")
    p.add_argument("--no-plots", action="store_true")
    add_backend_options(p)
    p.set_defaults(func=cmd_compare)


def cmd_compare(a: argparse.Namespace) -> int:
    from harness import registry

    for c in a.controllers:
        registry.get("controller", c)
    if a.bound is not None and not a.bound.is_file():
        raise ValueError(f"--bound {str(a.bound)!r} is not a file; allowed: the JSON "
                         "`viper bound` writes")
    compare(a.out, tuple(a.controllers), tuple(a.maneuvers), a.bound, plots=not a.no_plots,
            backend=a.backend, workers=a.workers)
    return 0
