"""Cost of the bridge per plant step against bare JSBSim stepping, side by side in one process.

Each repeat runs, one after the other on the same machine:

1. bare: ``FGFDMExec.run()`` of the viper F-16, trimmed at 500 ft/s, 15 000 ft, ``--steps``
   times, nothing else (the floor: JSBSim's own integration);
2. plant: ``JSBSimPlant.step()`` the same number of times (JSBSim plus the plant's property
   I/O: command and limits in, state out), for the breakdown;
3. bridge: ``harness.bridge.run`` with the do-nothing ``hold`` controller, the ``full`` sensor
   preset and the MCAP log, timed per plant step from its first to its last /plant record
   (model load, trim and the log's close are outside the loop and excluded).

The ratio bridge / bare is taken per repeat (the two ran seconds apart, under the same load),
then its median and worst over the repeats. The target is <= 2. Also reported: the cost of
the log alone, writing the records of one bridge run again through ``RunLog``.

    PYTHONPATH=. python bench/bench_bridge.py [--repeats 5] [--steps 2000]

Results (numbers, the command, versions, machine) go to bench/results/ (git-ignored) as JSON
and Markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from aircraft.jsbsim_plant import JSBSimPlant  # noqa: E402
from aircraft.plant import SurfaceLimits, Wind  # noqa: E402
from harness.bridge import RunConfig, run  # noqa: E402
from harness.log import RunLog, versions  # noqa: E402
from harness.topics import PLANT, TOPICS  # noqa: E402

DT = 0.01  # the bridge's default plant rate, 100 Hz
VT, ALT = 500.0, 15000.0


def _clocks() -> tuple[float, float]:
    """(wall, this thread's CPU) time in s."""
    return time.perf_counter(), time.thread_time()


class _StepClock:
    """A sink that reads the clocks at the first and the last /plant record of a run.

    Between the two, the bridge did exactly ``steps`` plant steps, each with its control,
    sensor, estimator and log work. The sink itself costs one call and a compare per record.
    """

    def __init__(self, steps: int) -> None:
        self.steps = steps
        self.n = 0
        self.first = self.last = (0.0, 0.0)

    def write(self, topic: str, t_s: float, msg: dict) -> None:
        if topic == PLANT:
            if self.n == 0:
                self.first = _clocks()
            elif self.n == self.steps:
                self.last = _clocks()
            self.n += 1

    def close(self, outcome: dict) -> None:
        pass

    def per_step(self) -> tuple[float, float]:
        return ((self.last[0] - self.first[0]) / self.steps,
                (self.last[1] - self.first[1]) / self.steps)


class _Recorder:
    """A sink that keeps every record, to replay them into RunLog alone."""

    def __init__(self) -> None:
        self.records: list[tuple[str, float, dict]] = []

    def write(self, topic: str, t_s: float, msg: dict) -> None:
        self.records.append((topic, t_s, msg))

    def close(self, outcome: dict) -> None:
        pass


def _per_step(t0: tuple[float, float], steps: int) -> tuple[float, float]:
    w, c = _clocks()
    return (w - t0[0]) / steps, (c - t0[1]) / steps


def bare_step_s(plant: JSBSimPlant, trim, steps: int) -> tuple[float, float]:
    plant.reset(trim, Wind(), 0)
    fdm_run = plant.fdm.run
    t0 = _clocks()
    for _ in range(steps):
        fdm_run()
    return _per_step(t0, steps)


def plant_step_s(plant: JSBSimPlant, trim, steps: int) -> tuple[float, float]:
    plant.reset(trim, Wind(), 0)
    u, lim, step = trim.u.copy(), SurfaceLimits(), plant.step
    t0 = _clocks()
    for _ in range(steps):
        step(u, lim)
    return _per_step(t0, steps)


def _cfg(out: Path, steps: int) -> RunConfig:
    return RunConfig(maneuver="pullup", controller="hold", plant="jsbsim", sensors="full",
                     duration_s=steps * DT, plant_rate_hz=1.0 / DT, out=out)


def bridge_step_s(out: Path, steps: int) -> tuple[float, float]:
    clock = _StepClock(steps)
    res = run(_cfg(out, steps), extra_sinks=[clock])
    if res.status != "ok":
        raise RuntimeError(f"bridge run aborted: {res.reason}")
    assert clock.n == steps + 1, clock.n
    return clock.per_step()


def log_only_step_s(records: list[tuple[str, float, dict]], out: Path,
                    steps: int) -> tuple[float, float]:
    log = RunLog(out, {}, {})
    write = log.write
    t0 = _clocks()
    for topic, t_s, msg in records:
        write(topic, t_s, msg)
    res = _per_step(t0, steps)
    log.close({"status": "ok"})
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000, help="plant steps per measurement")
    ap.add_argument("--out-dir", type=Path, default=REPO / "bench" / "results")
    args = ap.parse_args()
    if args.repeats < 1 or args.steps < 10:
        ap.error(f"--repeats {args.repeats} / --steps {args.steps}: need >= 1 and >= 10")
    command = "PYTHONPATH=. " + " ".join([sys.executable, *sys.argv])
    tmp = Path(tempfile.mkdtemp(prefix="bench_bridge_"))
    load_before = os.getloadavg()

    print(f"bench_bridge: {args.repeats} x {args.steps} plant steps at {1 / DT:g} Hz, "
          f"interleaved bare / plant / bridge; logs in {tmp}", flush=True)
    plant = JSBSimPlant(DT)
    trim = plant.trim(VT, ALT)
    # warm-up (first-call costs, imports, caches), not counted
    bare_step_s(plant, trim, 200)
    plant_step_s(plant, trim, 200)
    bridge_step_s(tmp / "warmup.mcap", 200)
    rec = _Recorder()
    run(_cfg(tmp / "recorded.mcap", args.steps), extra_sinks=[rec])

    rows = []
    for i in range(args.repeats):
        bare = bare_step_s(plant, trim, args.steps)
        pl = plant_step_s(plant, trim, args.steps)
        br = bridge_step_s(tmp / f"bridge{i}.mcap", args.steps)
        lg = log_only_step_s(rec.records, tmp / f"log{i}.mcap", args.steps)
        row = {}
        for j, clock in enumerate(("wall", "cpu")):
            row[clock] = {"bare_us": bare[j] * 1e6, "plant_us": pl[j] * 1e6,
                          "bridge_us": br[j] * 1e6, "log_us": lg[j] * 1e6,
                          "ratio": br[j] / bare[j]}
        rows.append(row)
        c, w = row["cpu"], row["wall"]
        print(f"  repeat {i + 1}/{args.repeats} (us/step, CPU | wall): bare {c['bare_us']:5.1f} "
              f"| {w['bare_us']:5.1f}   plant.step {c['plant_us']:5.1f} | {w['plant_us']:5.1f}   "
              f"bridge {c['bridge_us']:5.1f} | {w['bridge_us']:5.1f}   log alone "
              f"{c['log_us']:4.1f} | {w['log_us']:4.1f}   ratio {c['ratio']:4.2f} | "
              f"{w['ratio']:4.2f}", flush=True)

    n_rec = {t: sum(1 for r in rec.records if r[0] == t) for t in TOPICS}
    summary: dict = {"target": 2.0, "records_per_run": n_rec}
    for clock in ("cpu", "wall"):
        ratios = [r[clock]["ratio"] for r in rows]
        summary[clock] = {
            "ratio_median": statistics.median(ratios), "ratio_worst": max(ratios),
            "ratio_best": min(ratios),
            "median_us_per_step": {k: statistics.median(r[clock][k] for r in rows)
                                   for k in ("bare_us", "plant_us", "bridge_us", "log_us")},
        }
    for clock, what in (("cpu", "CPU time (this thread)"), ("wall", "wall time")):
        s_ = summary[clock]
        med = s_["median_us_per_step"]
        print(f"bridge / bare JSBSim per plant step, {what}: median {s_['ratio_median']:.2f}x, "
              f"worst {s_['ratio_worst']:.2f}x (target <= 2); medians us/step: bare "
              f"{med['bare_us']:.2f}, plant.step {med['plant_us']:.2f}, bridge "
              f"{med['bridge_us']:.2f}, log alone {med['log_us']:.2f}")
    print(f"  ({n_rec['/plant']} /plant + {n_rec['/control']} /control + {n_rec['/events']} "
          f"/events records per {args.steps} steps)")

    result = {
        "bench": "bench_bridge", "command": command,
        "when_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "repeats": args.repeats, "steps": args.steps, "plant_rate_hz": 1 / DT,
        "condition": {"vt_fps": VT, "alt_ft": ALT, "controller": "hold", "sensors": "full"},
        "summary": summary, "rows": rows, "versions": versions(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
    }
    args.out_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    jpath = args.out_dir / f"bench_bridge-{stamp}.json"
    jpath.write_text(json.dumps(result, indent=2) + "\n")
    c, w = summary["cpu"], summary["wall"]
    lines = [
        f"# bench_bridge {result['when_utc']}", "", f"    {command}", "",
        f"bridge / bare JSBSim per plant step: CPU time **median {c['ratio_median']:.2f}x, "
        f"worst {c['ratio_worst']:.2f}x**; wall time median {w['ratio_median']:.2f}x, worst "
        f"{w['ratio_worst']:.2f}x (target <= 2). {args.repeats} x {args.steps} steps, "
        f"interleaved; load average before {load_before[0]:.2f}, after "
        f"{result['machine']['loadavg_after'][0]:.2f} on {os.cpu_count()} CPUs.", "",
        "us per plant step, CPU | wall:", "",
        "| repeat | bare | plant.step | bridge | log alone | ratio |",
        "|---|---|---|---|---|---|",
        *("| {} | {} |".format(i + 1, " | ".join(
            f"{r['cpu'][k]:.2f} \\| {r['wall'][k]:.2f}"
            for k in ("bare_us", "plant_us", "bridge_us", "log_us", "ratio")))
          for i, r in enumerate(rows)),
        "",
    ]
    mpath = jpath.with_suffix(".md")
    mpath.write_text("\n".join(lines))
    print(f"  results: {jpath} and {mpath.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
