"""NMPC step time on the F-16: our real-time iteration against converged SQP and plain IPOPT.

1. record: one closed-loop NMPC pull-up to 40 deg on JSBSim (500 ft/s, 15 000 ft, noisy full
   sensors, the UKF), read back from its MCAP log: every control step's estimate, sensed
   surfaces, reference, last command and the UKF's disturbance estimate;
2. every contender replays that sequence in a fresh controller (warm-started step to step, as
   in the loop), each step timed in wall time and in CPU time of the thread
   (``time.thread_time``: on a loaded machine wall time also counts waiting for a core):

   * ``rti-nn``: ours, the default (NN aero, condensed move-blocked QP by DAQP)
   * ``rti-tables``: the same with JSBSim's table aero
   * ``rti-nn-hpipm``: the sparse QP by HPIPM, every interval's input free
   * ``sqp-nn``: SQP iterated to convergence (up to 10 iterations) each step
   * ``ipopt-nn``, ``ipopt-tables``: the whole NLP by IPOPT each step, warm-started (the
     plain baseline), on every ``--stride``-th step only (it is slow);

   with the per-step split (linearise / QP) the controller logs;
3. the horizon sweep N = 10, 20, 40 (``rti-nn``, dt 1.0 s / N, blocks scaled);
4. the UKF step alone (tables and NN aero) on the recorded measurements;
5. the wall time of whole 10 s pull-ups through the bridge (NMPC + UKF, and NMPC alone).

Goals (the issue): ``rti-nn`` median <= 1 ms and p99 <= 2 ms at N = 20, >= 100x the plain
baseline, the 10 s run in <= 2 s wall, the UKF step <= 0.3 ms. The dissertation's NMPC needed
214 s per 10 s of flight in MATLAB.

    PYTHONPATH=. python bench/bench_nmpc.py [--repeats 2] [--stride 25]

Results (numbers, the command, versions) go to bench/results/nmpc.{json,md} (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from aircraft.plant import SurfaceLimits  # noqa: E402
from aircraft.sensors import Measurement  # noqa: E402
from controllers.nmpc import Nmpc  # noqa: E402
from controllers.nmpc_options import NmpcOptions, blocks_for  # noqa: E402
from core.channels import Disturbance  # noqa: E402
from core.interfaces import ControlInput  # noqa: E402
from harness.bridge import RunConfig, run  # noqa: E402
from harness.log import read_run  # noqa: E402
from harness.progress import progress  # noqa: E402

CONTENDERS = {
    "rti-nn": {},
    "rti-tables": {"aero": "tables"},
    "rti-nn-hpipm": {"solver": "hpipm"},
    "sqp-nn": {"sqp_iters": 10},
    "ipopt-nn": {"solver": "ipopt"},
    "ipopt-tables": {"solver": "ipopt", "aero": "tables"},
}
SLOW = ("ipopt-nn", "ipopt-tables")


def record(out: Path, maneuver: str = "pullup", controller: str = "nmpc"
           ) -> tuple[list[ControlInput], list[Measurement], dict]:
    """Fly the recorded run (the 40 deg pull-up by default); return its control inputs,
    measurements and the trim."""
    cfg = RunConfig(maneuver=maneuver, controller=controller, sensors="full", estimator="ukf",
                    target_deg=40.0 if maneuver == "pullup" else None, out=out)
    res = run(cfg)
    if res.status != "ok":
        raise SystemExit(f"the recording run aborted: {res.reason}")
    log = read_run(res.log_path)
    c = log.control
    meta = log.metadata["run"]
    u_trim = np.asarray(meta["trim_u"], float)
    ex = c["estimator_extra"]
    channels = tuple(k[2:] for k in ex if k.startswith("d_"))  # the UKF's estimates
    inputs, meas = [], []
    u_prev = u_trim
    for k, t in enumerate(c["t_s"]):
        ref = {n: float(v[k]) for n, v in c["ref"].items()}
        dist = Disturbance(channels, np.array([ex[f"d_{ch}"][k] for ch in channels]))
        surf = np.asarray(c["meas_surfaces"][k], float)
        inputs.append(ControlInput(float(t), np.asarray(c["x_hat"][k], float), surf, ref,
                                   np.asarray(u_prev, float), SurfaceLimits(), dist))
        mx = np.asarray(c["meas_x"][k], float)
        meas.append(Measurement(float(t), mx, surf))
        u_prev = np.asarray(c["u_cmd"][k], float)
    return inputs, meas, {"u_trim": u_trim, "x_trim": np.asarray(meta["trim_x"], float),
                          "wall_s": res.wall_s, "channels": channels}


def replay(opts: dict, inputs: list[ControlInput], u_trim: np.ndarray, vt: float,
           stride: int = 1, desc: str = "") -> dict:
    """One contender over the recorded inputs: wall/CPU per step and the logged split (the
    disturbance read in every channel the recording's UKF estimated)."""
    channels = list(inputs[0].disturbance.channels)
    c = Nmpc(NmpcOptions.from_dict({"disturbances": channels, **opts}), 0.02, u_trim, vt)
    wall, cpu, lin, qp, status = [], [], [], [], []
    idx = range(0, len(inputs), stride)
    for i in progress(idx, desc, unit="step"):
        inp = inputs[i]
        w0, c0 = time.perf_counter(), time.thread_time()
        _, d = c.step(inp)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
        lin.append(d.timing_s.get("linearise", np.nan))
        qp.append(d.timing_s.get("qp", np.nan))
        status.append(d.status)
    w, cp = np.array(wall), np.array(cpu)
    return {"steps": len(w), "median_ms": float(np.median(w) * 1e3),
            "p99_ms": float(np.percentile(w, 99) * 1e3), "max_ms": float(w.max() * 1e3),
            "cpu_median_ms": float(np.median(cp) * 1e3),
            "cpu_p99_ms": float(np.percentile(cp, 99) * 1e3),
            "linearise_median_ms": float(np.nanmedian(lin) * 1e3),
            "qp_median_ms": float(np.nanmedian(qp) * 1e3),
            "ok_share": float(np.mean([s == "ok" for s in status])),
            "codegen": c.codegen, "wall": w, "cpu": cp}


def ukf_steps(meas: list[Measurement], inputs: list[ControlInput], x_trim: np.ndarray,
              aero: str) -> dict:
    from aircraft.sensors import PRESETS
    from estimators.options import DEFAULT_CHANNELS
    from estimators.ukf import Ukf

    p = PRESETS["full"]
    f = Ukf(0.02, p.measured, p.state_std, x_trim, DEFAULT_CHANNELS["full"], aero)
    wall, cpu = [], []
    for m, inp in zip(meas, inputs, strict=True):
        w0, c0 = time.perf_counter(), time.thread_time()
        f.step(m, inp.u_prev)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    w, cp = np.array(wall[1:]), np.array(cpu[1:])
    return {"median_ms": float(np.median(w) * 1e3), "p99_ms": float(np.percentile(w, 99) * 1e3),
            "max_ms": float(w.max() * 1e3), "cpu_median_ms": float(np.median(cp) * 1e3)}


def whole_runs(tmp: Path, repeats: int) -> dict:
    out = {}
    for name, est, sens in (("nmpc+ukf", "ukf", "full"), ("nmpc", "passthrough", "truth")):
        walls = []
        for i in range(repeats):
            cfg = RunConfig(maneuver="pullup", controller="nmpc", sensors=sens, estimator=est,
                            target_deg=40.0, out=tmp / f"whole-{name}-{i}.mcap")
            c0 = time.process_time()
            res = run(cfg)
            walls.append((res.wall_s, time.process_time() - c0, res.status))
        out[name] = {"wall_s": [w for w, _, _ in walls], "cpu_s": [c for _, c, _ in walls],
                     "status": [s for _, _, s in walls]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2, help="replays of each fast contender")
    ap.add_argument("--stride", type=int, default=25, help="IPOPT on every n-th step")
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40])
    a = ap.parse_args(argv)
    out = REPO / "bench" / "results"
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "nmpc-logs"
    tmp.mkdir(exist_ok=True)
    print("recording a closed-loop NMPC pull-up ...", flush=True)
    inputs, meas, rec = record(tmp / "recorded.mcap")
    u_trim, vt = rec["u_trim"], float(rec["x_trim"][0])
    rows: dict[str, dict] = {}
    for r in range(a.repeats):  # fast contenders interleaved, repeat by repeat
        for name, opts in CONTENDERS.items():
            if name in SLOW:
                continue
            res = replay(opts, inputs, u_trim, vt, desc=f"{name} {r + 1}/{a.repeats}")
            if name in rows:
                for k in ("wall", "cpu"):
                    rows[name][k] = np.r_[rows[name][k], res[k]]
            else:
                rows[name] = res
    for name in SLOW:
        rows[name] = replay(CONTENDERS[name], inputs, u_trim, vt, a.stride, desc=name)
    for r in rows.values():  # statistics over every repeat
        w, cp = r.pop("wall"), r.pop("cpu")
        r.update(median_ms=float(np.median(w) * 1e3), p99_ms=float(np.percentile(w, 99) * 1e3),
                 max_ms=float(w.max() * 1e3), cpu_median_ms=float(np.median(cp) * 1e3),
                 cpu_p99_ms=float(np.percentile(cp, 99) * 1e3))
    ours = rows["rti-nn"]
    for r in rows.values():
        r["ratio_to_ours"] = r["median_ms"] / ours["median_ms"]
        r["cpu_ratio_to_ours"] = r["cpu_median_ms"] / ours["cpu_median_ms"]
    sweep = {}
    for N in a.horizons:
        blocks = blocks_for(N)
        sweep[N] = replay({"N": N, "dt_s": 1.0 / N, "blocks": blocks}, inputs, u_trim, vt,
                          desc=f"N = {N}")
        sweep[N].pop("wall")
        sweep[N].pop("cpu")
        sweep[N]["blocks"] = list(blocks)
    ukf = {aero: ukf_steps(meas, inputs, rec["x_trim"], aero) for aero in ("tables", "nn")}
    print("whole 10 s runs ...", flush=True)
    whole = whole_runs(tmp, 2)
    meta = _meta(argv)
    (out / "nmpc.json").write_text(json.dumps({"meta": meta, "contenders": rows,
                                               "horizons": sweep, "ukf": ukf, "whole": whole},
                                              indent=2, default=str))
    md = _markdown(meta, rows, sweep, ukf, whole)
    (out / "nmpc.md").write_text(md)
    print(md)
    print(f"wrote {out / 'nmpc.json'} and {out / 'nmpc.md'}")
    return 0


def _meta(argv: list[str] | None) -> dict:
    import casadi

    return {"command": "PYTHONPATH=. python bench/bench_nmpc.py "
            + " ".join(argv if argv is not None else sys.argv[1:]),
            "when": datetime.now(UTC).isoformat(timespec="seconds"),
            "python": platform.python_version(), "casadi": casadi.__version__,
            "machine": platform.machine(), "cpus": os.cpu_count(),
            "load_avg_1min": os.getloadavg()[0]}


def _markdown(meta, rows, sweep, ukf, whole) -> str:
    md = ["# bench_nmpc", "", f"`{meta['command']}` ({meta['when']}, load "
          f"{meta['load_avg_1min']:.1f} on {meta['cpus']} CPUs)", "",
          "Per control step, N = 20, on the recorded 40 deg pull-up (wall; CPU of the thread):",
          "", "| contender | steps | median ms | p99 ms | max ms | CPU median ms | linearise ms "
          "| QP ms | ok | x ours (CPU) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in rows.items():
        md.append(f"| {n} | {r['steps']} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | "
                  f"{r['max_ms']:.2f} | {r['cpu_median_ms']:.3f} | "
                  f"{r['linearise_median_ms']:.3f} | {r['qp_median_ms']:.3f} | "
                  f"{r['ok_share']:.0%} | {r['ratio_to_ours']:.1f} "
                  f"({r['cpu_ratio_to_ours']:.1f}) |")
    md += ["", "Horizon sweep (rti-nn, horizon 1 s):", "",
           "| N | blocks | median ms | p99 ms | CPU median ms | linearise ms | QP ms |",
           "|---|---|---|---|---|---|---|"]
    for N, r in sweep.items():
        md.append(f"| {N} | {r['blocks']} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | "
                  f"{r['cpu_median_ms']:.3f} | {r['linearise_median_ms']:.3f} | "
                  f"{r['qp_median_ms']:.3f} |")
    md += ["", "UKF step (17 states, 35 sigma points, full sensors):", "",
           "| aero | median ms | p99 ms | max ms | CPU median ms |", "|---|---|---|---|---|"]
    for aero, r in ukf.items():
        md.append(f"| {aero} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.2f} | "
                  f"{r['cpu_median_ms']:.3f} |")
    md += ["", "Whole 10 s pull-ups through the bridge (the dissertation: 214 s):", "",
           "| run | wall s | CPU s | status |", "|---|---|---|---|"]
    for n, r in whole.items():
        md.append(f"| {n} | {', '.join(f'{w:.2f}' for w in r['wall_s'])} | "
                  f"{', '.join(f'{c:.2f}' for c in r['cpu_s'])} | {', '.join(r['status'])} |")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
