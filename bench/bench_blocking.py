"""Compute of the blocking strategies against the unblocked MPC, measured side by side.

Each repeat flies, one after the other under the same load, every strategy of a case through
the bridge (MCAP log, as ``viper blocking`` does) and reads the per-step times back from the
log: the controller's step (the bridge's ``controller_time_s``) and the QP alone
(``wall_clock_s["controller.qp"]``). The ratio strategy / unblocked of the per-run median QP
time is taken per repeat, then its median and worst over the repeats. OSQP's iterations are
deterministic (fixed rho-update interval) and printed beside, since on problems this small a
QP costs little more than its overhead.

Cases: ``pitch`` (section 4.4: model (4.7), N = P = 10, 0.1 s, one input) and ``mimo``
(lmpc with its own tuning on the linear F-16, throttle + elevator, 0.02 s, pullup) and
``mimo-jsbsim`` (the same on the JSBSim F-16).

    PYTHONPATH=. python bench/bench_blocking.py [--repeats 5] [--case pitch]

Results go to bench/results/ (git-ignored) as JSON and Markdown.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from harness.studies.blocking import PITCH_PERIOD_S, fly, summarise  # noqa: E402

DETERMINISTIC: dict = {}  # lmpc fixes OSQP's rho-update interval itself (repeatable iterations)
CASES = {
    "pitch": ("pitch", "pitch-step", PITCH_PERIOD_S, "theta",
              [("unblocked", {"strategy": "none"}), ("fixed", {"strategy": "fixed"}),
               ("moving", {"strategy": "moving"}), ("lqr 1e-3", {"strategy": "lqr"})]),
    "mimo": ("linear", "pullup", 0.02, "alpha",
             [("unblocked", {"strategy": "none", **DETERMINISTIC}),
              ("fixed", {"strategy": "fixed", **DETERMINISTIC}),
              ("moving", {"strategy": "moving", **DETERMINISTIC}),
              ("lqr 1e-3", {"strategy": "lqr", "e_th": 1e-3, **DETERMINISTIC}),
              ("lqr 1e-4", {"strategy": "lqr", "e_th": 1e-4, **DETERMINISTIC})]),
}
CASES["mimo-jsbsim"] = ("jsbsim", *CASES["mimo"][1:])


def bench(case: str, repeats: int, solver: str | None = None) -> dict:
    plant, maneuver, period, signal, runs = CASES[case]
    if solver is not None:
        runs = [(n, {**o, "solver": solver}) for n, o in runs]
    per: dict[str, dict[str, list[float]]] = {n: {"qp": [], "step": [], "ratio": [],
                                                  "worst": []} for n, _ in runs}
    info: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            base = None
            for name, opts in runs:
                log = fly(plant, maneuver, opts, Path(tmp) / "run.mcap", period, name)
                m = summarise(log, name, signal).metrics
                base = m["qp_median_ms"] if base is None else base
                per[name]["qp"].append(m["qp_median_ms"])
                per[name]["step"].append(m["step_median_ms"])
                per[name]["worst"].append(m["step_worst_ms"])
                per[name]["ratio"].append(m["qp_median_ms"] / base)
                info[name] = {"vars": m["n_free_mean"], "iters": m["iters_mean"],
                              "rms_deg": m["rms_error_deg"]}
    rows = {}
    for name, _ in runs:
        p = per[name]
        rows[name] = {
            **info[name], "qp_median_ms": statistics.median(p["qp"]),
            "step_median_ms": statistics.median(p["step"]), "step_worst_ms": max(p["worst"]),
            "qp_ratio_median": statistics.median(p["ratio"]), "qp_ratio_worst": max(p["ratio"]),
        }
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--case", choices=(*CASES, "all"), default="all")
    ap.add_argument("--solver", help="lmpc's QP solver for every run (default: lmpc's own)")
    a = ap.parse_args()
    if a.repeats < 1:
        ap.error(f"--repeats {a.repeats}; allowed: >= 1")
    cases = list(CASES) if a.case == "all" else [a.case]
    out: dict = {"command": " ".join(sys.argv), "repeats": a.repeats,
                 "machine": platform.platform(), "python": platform.python_version(),
                 "cases": {}}
    md = [f"# bench_blocking ({datetime.now(UTC):%Y-%m-%d %H:%M} UTC, {a.repeats} repeats)", ""]
    for c in cases:
        rows = bench(c, a.repeats, a.solver)
        out["cases"][c] = rows
        head = (f"{'strategy':10} {'vars':>6} {'iters':>6} {'QP ms':>7} {'QP/unbl.':>9} "
                f"{'worst':>6} {'step ms':>8} {'worst ms':>9} {'RMS deg':>8}")
        lines = [f"## {c} (QP solver: {a.solver or 'lmpc default'})", "", "```", head]
        for n, r in rows.items():
            lines.append(f"{n:10} {r['vars']:6.2f} {r['iters']:6.1f} {r['qp_median_ms']:7.3f} "
                         f"{r['qp_ratio_median']:9.2f} {r['qp_ratio_worst']:6.2f} "
                         f"{r['step_median_ms']:8.3f} {r['step_worst_ms']:9.2f} "
                         f"{r['rms_deg']:8.3f}")
        lines += ["```", ""]
        print("\n".join(lines))
        md += lines
    res = REPO / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    (res / f"bench_blocking-{stamp}.json").write_text(json.dumps(out, indent=2))
    (res / f"bench_blocking-{stamp}.md").write_text("\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
