"""How much the Rerun sink slows a run, and how long a replay of a 60 s run takes.

Side by side, alternating, on the same machine: the bridge flying the JSBSim plant with the
MCAP log only, and with a RerunSink as well (``--rerun-save`` to an .rrd file; with
``--connect`` also streaming over gRPC to a headless ``rerun --serve-grpc`` started here).
Prints the wall time of ``run()`` (setup included: the sink's mesh and static data), its ratio
to the baseline (median, worst), and checks that the MCAP logs are the same with and without
the sink. Then replays the 60 s log to an .rrd file and prints that time.

    PYTHONPATH=. python bench/bench_rerun.py [--duration 60] [--repeats 3]
        [--controller hold] [--plant jsbsim] [--connect] [--keep]
"""

from __future__ import annotations

import argparse
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from harness.bridge import RunConfig, run
from harness.log import iter_records
from harness.rerun_view import RerunSink, recording_name, replay, rerun_binary
from harness.topics import CONTROL, WALL_CLOCK_FIELDS


def _cfg(args: argparse.Namespace, out: Path) -> RunConfig:
    return RunConfig(maneuver="pullup", controller=args.controller, plant=args.plant,
                     duration_s=args.duration, out=out)


def _timed_run(args, out: Path, sink_factory=None) -> tuple[float, float]:
    """Wall and CPU time (this process, all threads: Rerun encodes on its own) of one run."""
    t0, c0 = time.perf_counter(), time.process_time()
    sinks = [sink_factory()] if sink_factory else []
    res = run(_cfg(args, out), extra_sinks=sinks)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert res.status == "ok", res.reason
    return wall, cpu


def _sim_records(path: Path) -> list:
    """A log's messages without the wall-clock fields (they differ run to run)."""
    out = []
    for topic, t, msg in iter_records(path):
        if topic == CONTROL:
            msg = {k: v for k, v in msg.items() if k not in WALL_CLOCK_FIELDS}
        out.append((topic, t, msg))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated s per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--controller", default="hold")
    ap.add_argument("--plant", default="jsbsim")
    ap.add_argument("--keep", action="store_true", help="keep the logs and .rrd files")
    ap.add_argument("--connect", action="store_true",
                    help="also stream to a headless `rerun --serve-grpc` over gRPC")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_rerun_"))
    name = recording_name("pullup", args.controller)
    modes: dict[str, object] = {
        "save": lambda: RerunSink(name, mode="save", path=tmp / "live.rrd"),
    }
    server = None
    if args.connect:
        port = _free_port()
        server = subprocess.Popen([str(rerun_binary()), "--serve-grpc", "--port", str(port)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(2.0)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        modes["connect"] = lambda: RerunSink(name, mode="connect", url=url)
    try:
        base, withs = [], {m: [] for m in modes}
        for i in range(args.repeats):
            base.append(_timed_run(args, tmp / f"base{i}.mcap"))
            for m, factory in modes.items():
                withs[m].append(_timed_run(args, tmp / f"{m}{i}.mcap", factory))
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=10)

    print(f"{args.plant} plant, {args.controller} controller, {args.duration:g} s simulated, "
          f"{args.repeats} runs each, alternating")
    for k, what in ((0, "wall"), (1, "CPU")):
        b = [r[k] for r in base]
        print(f"  {what:4} log only          : median {statistics.median(b):.3f} s  "
              f"(runs {', '.join(f'{x:.3f}' for x in b)})")
        for m, runs in withs.items():
            w = [r[k] for r in runs]
            ratios = [x / y for x, y in zip(w, b, strict=True)]
            print(f"  {what:4} log + rerun {m:7}: median {statistics.median(w):.3f} s  "
                  f"({statistics.median(w) - statistics.median(b):+.3f} s)  slowdown ratio "
                  f"median {statistics.median(ratios):.3f}, worst {max(ratios):.3f}")

    base0 = _sim_records(tmp / "base0.mcap")
    reproducible = all(_sim_records(tmp / f"base{i}.mcap") == base0
                       for i in range(1, args.repeats))
    same = all(_sim_records(tmp / f"base{i}.mcap") == _sim_records(tmp / f"{m}{i}.mcap")
               for i in range(args.repeats) for m in modes)
    if reproducible:
        print(f"  MCAP messages identical with and without the Rerun sink (all but the "
              f"wall-clock times): {same}")
    else:  # then a difference says nothing about the sink
        print("  MCAP identity not checked: the log-only runs already differ among themselves "
              f"(the {args.controller} controller is not bit-reproducible run to run)")
        same = True

    times = []
    for i in range(args.repeats):
        t0 = time.perf_counter()
        replay(tmp / "base0.mcap", save=tmp / f"replay{i}.rrd")
        times.append(time.perf_counter() - t0)
    n = sum(1 for _ in iter_records(tmp / "base0.mcap"))
    print(f"  replay of the {args.duration:g} s log ({n} messages) to .rrd: median "
          f"{statistics.median(times):.3f} s, worst {max(times):.3f} s "
          f"({args.duration / statistics.median(times):.0f}x faster than the run's sim time)")
    if args.keep:
        print(f"  files in {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
