"""Scenario-MPC step time on the F-16: 1, 3 and 9 scenarios at N = 20, beside the NMPC.

1. record: one closed-loop SMPC herbst on JSBSim (noisy full sensors, the UKF), read back from
   its MCAP log (estimate, sensed surfaces, reference, last command, disturbance estimate);
2. replay that sequence in fresh controllers, warm-started step to step as in the loop, each
   step timed in wall and thread-CPU time: the NMPC (one scenario), the SMPC with 3 and with 9
   scenarios (robust horizon 1), and 3 scenarios with robust horizon 2 (9 leaves), every one
   with the NN aero (the default) and with the tables; the per-step split (linearise / QP)
   from the controller's diagnostics, and the QP's size.

Goal (the issue): median <= 4 ms for 3 scenarios (the dissertation's SMPC was slower than its
NMPC and faster than its LMPC).

    PYTHONPATH=. python bench/bench_smpc.py [--repeats 2] [--aero nn tables]

Results (numbers, the command, versions) go to bench/results/smpc.{json,md} (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from bench.bench_nmpc import _meta, record, replay  # noqa: E402

CASES = {
    "nmpc (1 scenario)": {"scenarios": 1},
    "smpc 3 scenarios": {"scenarios": 3},
    "smpc 9 scenarios": {"scenarios": 9},
    "smpc 3 x robust 2 (9 leaves)": {"scenarios": 3, "robust_horizon": 2},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--aero", nargs="+", default=["nn", "tables"], choices=["nn", "tables"])
    a = ap.parse_args(argv)
    out = REPO / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "smpc-logs"
    tmp.mkdir(exist_ok=True)
    print("recording a closed-loop SMPC herbst ...", flush=True)
    inputs, _, rec = record(tmp / "recorded.mcap", maneuver="herbst", controller="smpc")
    u_trim, vt = rec["u_trim"], float(rec["x_trim"][0])
    rows: dict[str, dict] = {}
    for r in range(a.repeats):
        for aero in a.aero:
            for name, opts in CASES.items():
                key = f"{name}, {aero}"
                res = replay({**opts, "aero": aero}, inputs, u_trim, vt,
                             desc=f"{key} {r + 1}/{a.repeats}")
                if key in rows:
                    for k in ("wall", "cpu"):
                        rows[key][k] = np.r_[rows[key][k], res[k]]
                else:
                    rows[key] = res
    for r in rows.values():
        w, cp = r.pop("wall"), r.pop("cpu")
        r.update(median_ms=float(np.median(w) * 1e3), p99_ms=float(np.percentile(w, 99) * 1e3),
                 max_ms=float(w.max() * 1e3), cpu_median_ms=float(np.median(cp) * 1e3))
    meta = _meta(argv)
    meta["command"] = meta["command"].replace("bench_nmpc", "bench_smpc")
    (out / "smpc.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2,
                                              default=str))
    md = ["# bench_smpc", "", f"`{meta['command']}` ({meta['when']}, load "
          f"{meta['load_avg_1min']:.1f} on {meta['cpus']} CPUs)", "",
          "Per control step, N = 20, on the recorded herbst (wall; CPU of the thread):", "",
          "| case | median ms | p99 ms | max ms | CPU median ms | linearise ms | QP ms | ok |",
          "|---|---|---|---|---|---|---|---|"]
    for n, r in rows.items():
        md.append(f"| {n} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.2f} | "
                  f"{r['cpu_median_ms']:.3f} | {r['linearise_median_ms']:.3f} | "
                  f"{r['qp_median_ms']:.3f} | {r['ok_share']:.0%} |")
    (out / "smpc.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"wrote {out / 'smpc.json'} and {out / 'smpc.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
