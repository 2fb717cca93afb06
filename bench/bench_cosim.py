"""Cost of a controller outside the process, per control step, against the in-process LQR.

Each repeat flies the same pull-up (``--duration`` s at 50 Hz, full sensors, seed 0) once per
path, one after the other under the same load:

1. ``lqr``: the in-process LQR (the reference);
2. ``remote-unix``: the same LQR served by ``viper serve-controller lqr`` over a Unix socket;
3. ``remote-tcp``: the same over TCP on the loopback;
4. ``fmu``: the LQR exported as an FMU (``viper export-fmu lqr``), flown through fmpy in the
   bridge's thread;
5. ``fmu-thread``: the same FMU in the worker thread a ``--deadline-ms`` puts it in (a
   deadline of 1 s, never reached: the cost of the thread hand-off alone).

A step's cost is the bridge's own wall clock around the controller call (the log's
``wall_clock_s`` ``controller``): for a remote or FMU path the whole round trip, the
controller's work included. Beside it the controller's own step: the LQR's ``solve`` (in
process, or as the peer reports it), the FMU's ``do_step`` (the LQR inside and pythonfmu's
dispatch). Per repeat: each path's median and 99th percentile, and their ratios to the
in-process LQR's of the same repeat; then the median and worst of those ratios over the
repeats. Goal: within 2x. The runs' commands are checked equal to the in-process LQR's.

Beside them, the operating system's own share: a bare round trip of a STEP-sized message
between two processes over a socket pair, the far one busy for the LQR's own step time
(its median in the remote runs) and this one for the bridge's work between control steps,
as the remote path is; under load the wake-ups cost what the Python code does not.

Then a deadline of one control period (20 ms) against a peer that sleeps 3 periods every 50
steps: every step that held the command should cost the deadline, no more (the excess over it
is reported, median and worst), and the plant never waits longer.

    PYTHONPATH=. python bench/bench_cosim.py [--repeats 3] [--duration 10]

Results (numbers, the command, versions, machine load) go to bench/results/ (git-ignored) as
JSON and Markdown.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from harness.bridge import RunConfig, run  # noqa: E402
from harness.log import read_run, versions  # noqa: E402

PERIOD_S = 0.02
PATHS = ("lqr", "remote-unix", "remote-tcp", "fmu", "fmu-thread")
SLEEP_EVERY, SLEEP_PERIODS = 50, 3
#: s, about the bridge's own work between two control steps (two plant steps, the sensors,
#: the log), for the OS floor's pattern
NEAR_BUSY_S = 0.5e-3


class SleepyLqr:
    """The LQR, asleep for SLEEP_PERIODS control periods every SLEEP_EVERY steps."""

    name = "sleepy-lqr"

    def __init__(self, ctx) -> None:
        from controllers.lqr import make

        self.inner, self.k = make(ctx), 0

    def step(self, inp):
        if self.k % SLEEP_EVERY == SLEEP_EVERY // 2:
            time.sleep(SLEEP_PERIODS * PERIOD_S)
        self.k += 1
        return self.inner.step(inp)


def _ms(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f} ms"


def _sleepy_peer(address: str) -> None:
    from harness.serve import serve

    serve(address, "lqr", {}, once=True, factory=SleepyLqr, log=lambda s: None)


def _server(address: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "harness.cli", "serve-controller", "lqr",
                          "--listen", address], stderr=subprocess.PIPE, text=True, cwd=REPO)
    line = p.stderr.readline()
    if "listening at" not in line:
        raise SystemExit(f"bench_cosim: the peer did not start: {line}")
    return p


def _cfg(path: str, out: Path, duration: float, opts: dict, **kw) -> RunConfig:
    controller = "lqr" if path == "lqr" else path.split("-")[0]
    return RunConfig(maneuver="pullup", controller=controller, duration_s=duration,
                     control_period_s=PERIOD_S, controller_options=opts.get(path, {}),
                     out=out, **kw)


def _fly(path: str, out: Path, duration: float, opts: dict):
    kw = {"deadline_ms": 1000.0} if path == "fmu-thread" else {}
    res = run(_cfg(path, out, duration, opts, **kw))
    if res.status != "ok":
        raise SystemExit(f"bench_cosim: the {path} run aborted: {res.reason}")
    return read_run(res.log_path)


def _stats(log) -> dict:
    wall = log.control["wall_clock_s"]
    t = np.asarray(wall["controller"]) * 1e6
    own = np.asarray(wall.get("controller.solve", wall.get("controller.do_step"))) * 1e6
    return {"median_us": float(np.median(t)), "p99_us": float(np.percentile(t, 99)),
            "max_us": float(t.max()), "own_median_us": float(np.median(own))}


def _spin(s: float) -> None:
    end = time.perf_counter() + s
    while time.perf_counter() < end:
        pass


def os_floor(busy_far_s: float, busy_near_s: float, n: int = 500) -> dict:
    """Round trips of 256 bytes to a forked process that is busy ``busy_far_s`` per message
    while this one is busy ``busy_near_s`` between them; the time beyond ``busy_far_s``."""
    import socket

    a, b = socket.socketpair()
    pid = os.fork()
    if pid == 0:  # the far end: busy, then echo
        a.close()
        while data := b.recv(4096):
            _spin(busy_far_s)
            b.sendall(data)
        os._exit(0)
    b.close()
    over = []
    for _ in range(n):
        _spin(busy_near_s)
        t0 = time.perf_counter()
        a.sendall(bytes(256))
        a.recv(4096)
        over.append(time.perf_counter() - t0 - busy_far_s)
    a.close()
    os.waitpid(pid, 0)
    return {"median_us": statistics.median(over) * 1e6,
            "p99_us": float(np.percentile(over, 99)) * 1e6}


def deadline_check(tmp: Path, duration: float) -> dict:
    """A 20 ms deadline against the sleepy peer: what each held step cost."""
    address = f"unix:{tmp / 'sleepy.sock'}"
    peer = multiprocessing.get_context("spawn").Process(target=_sleepy_peer, args=(address,))
    peer.start()
    t_end = time.monotonic() + 60
    while not (tmp / "sleepy.sock").exists():
        if not peer.is_alive() or time.monotonic() > t_end:
            raise SystemExit("bench_cosim: the sleepy peer did not start")
        time.sleep(0.05)
    t0 = time.perf_counter()
    res = run(RunConfig(maneuver="pullup", controller="remote", duration_s=duration,
                        control_period_s=PERIOD_S, deadline_ms=PERIOD_S * 1e3,
                        controller_options={"address": address}, out=tmp / "deadline.mcap"))
    wall = time.perf_counter() - t0
    peer.join(30)
    log = read_run(res.log_path)
    t = np.asarray(log.control["wall_clock_s"]["controller"])
    held = np.array([s == "deadline_miss" for s in log.control["status"]])
    excess_ms = (t[held] - PERIOD_S) * 1e3
    late = [e["lateness_s"] * 1e3 for e in log.events if e.get("kind") == "deadline_miss"
            and e.get("lateness_s") is not None]
    return {"deadline_ms": PERIOD_S * 1e3, "sleep_ms": SLEEP_PERIODS * PERIOD_S * 1e3,
            "control_steps": int(t.size), "held_steps": int(held.sum()),
            "late_answers": len(late), "lateness_ms_median": statistics.median(late) if late
            else None,
            "held_step_cost_ms_median": float(np.median(t[held]) * 1e3) if held.any() else None,
            "held_step_excess_ms_median": float(np.median(excess_ms)) if held.any() else None,
            "held_step_excess_ms_worst": float(excess_ms.max()) if held.any() else None,
            "answered_step_ms_max": float(t[~held].max() * 1e3), "run_wall_s": wall,
            "status": res.status}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per run")
    ap.add_argument("--out-dir", type=Path, default=REPO / "bench" / "results")
    args = ap.parse_args()
    if args.repeats < 1 or not args.duration >= 1:
        ap.error("need --repeats >= 1 and --duration >= 1")
    command = "PYTHONPATH=. " + " ".join([sys.executable, *sys.argv])
    tmp = Path(tempfile.mkdtemp(prefix="bench_cosim_"))
    load_before = os.getloadavg()
    print(f"bench_cosim: {args.repeats} x {len(PATHS)} pull-ups of {args.duration:g} s at "
          f"{1 / PERIOD_S:g} Hz, interleaved; logs in {tmp}", flush=True)

    from harness.fmu_export import controller_fmu

    fmu = controller_fmu("lqr", tmp / "LQR.fmu")
    unix, tcp = f"unix:{tmp / 'lqr.sock'}", "tcp:127.0.0.1:47623"
    servers = [_server(unix), _server(tcp)]
    opts = {"remote-unix": {"address": unix}, "remote-tcp": {"address": tcp},
            "fmu": {"path": str(fmu)}, "fmu-thread": {"path": str(fmu)}}
    rows = []
    try:
        for path in PATHS:  # warm-up: imports, first calls, the codegen cache
            _fly(path, tmp / f"warm-{path}.mcap", 1.0, opts)
        for i in range(args.repeats):
            logs = {p: _fly(p, tmp / f"{p}-{i}.mcap", args.duration, opts) for p in PATHS}
            ref = logs["lqr"].control["u_cmd"]
            row = {p: _stats(lg) for p, lg in logs.items()}
            row["os-floor"] = os_floor(row["remote-unix"]["own_median_us"] * 1e-6, NEAR_BUSY_S)
            for p, lg in logs.items():
                row[p]["overhead_median_us"] = row[p]["median_us"] - row[p]["own_median_us"]
                row[p]["same_commands"] = bool(np.array_equal(lg.control["u_cmd"], ref))
                row[p]["ratio_median"] = row[p]["median_us"] / row["lqr"]["median_us"]
                row[p]["ratio_p99"] = row[p]["p99_us"] / row["lqr"]["p99_us"]
            rows.append(row)
            print(f"  repeat {i + 1}/{args.repeats} (us per step, median / p99, ratio to lqr): "
                  + "   ".join(f"{p} {r['median_us']:.0f} / {r['p99_us']:.0f} "
                             f"({r['ratio_median']:.2f}x / {r['ratio_p99']:.2f}x)"
                             for p, r in row.items() if p in PATHS)
                  + f"   the OS's round trip alone {row['os-floor']['median_us']:.0f} / "
                  f"{row['os-floor']['p99_us']:.0f}", flush=True)
        dl = deadline_check(tmp, args.duration)
    finally:
        for s in servers:
            s.terminate()
            s.wait(10)
    print(f"deadline {dl['deadline_ms']:g} ms against a peer asleep {dl['sleep_ms']:g} ms every "
          f"{SLEEP_EVERY} steps: {dl['held_steps']} of {dl['control_steps']} steps held the "
          f"command; each cost {_ms(dl['held_step_cost_ms_median'])} in the median (excess "
          f"over the deadline: median {_ms(dl['held_step_excess_ms_median'], 3)}, worst "
          f"{_ms(dl['held_step_excess_ms_worst'], 3)}); late answers "
          f"{_ms(dl['lateness_ms_median'], 1)} late in the median")

    summary: dict = {"goal_ratio": 2.0, "deadline": dl, "os_floor": {
        k: statistics.median(r["os-floor"][k] for r in rows) for k in ("median_us", "p99_us")}}
    for p in PATHS:
        summary[p] = {
            "median_us": statistics.median(r[p]["median_us"] for r in rows),
            "p99_us": statistics.median(r[p]["p99_us"] for r in rows),
            "own_median_us": statistics.median(r[p]["own_median_us"] for r in rows),
            "overhead_median_us": statistics.median(r[p]["overhead_median_us"] for r in rows),
            "ratio_median": statistics.median(r[p]["ratio_median"] for r in rows),
            "ratio_median_worst": max(r[p]["ratio_median"] for r in rows),
            "ratio_p99": statistics.median(r[p]["ratio_p99"] for r in rows),
            "ratio_p99_worst": max(r[p]["ratio_p99"] for r in rows),
            "same_commands": all(r[p]["same_commands"] for r in rows)}
    for p in PATHS:
        s = summary[p]
        print(f"{p:12} median {s['median_us']:7.0f} us (x{s['ratio_median']:.2f}, worst "
              f"x{s['ratio_median_worst']:.2f})   p99 {s['p99_us']:7.0f} us "
              f"(x{s['ratio_p99']:.2f}, worst x{s['ratio_p99_worst']:.2f})   the controller's "
              f"own step {s['own_median_us']:.0f} us (overhead {s['overhead_median_us']:.0f} us)"
              f"   commands equal to lqr's: {s['same_commands']}")
    fl = summary["os_floor"]
    print(f"the OS's round trip alone, the same pattern: median {fl['median_us']:.0f} us, p99 "
          f"{fl['p99_us']:.0f} us")

    result = {"bench": "bench_cosim", "command": command,
              "when_utc": datetime.now(UTC).isoformat(timespec="seconds"),
              "repeats": args.repeats, "duration_s": args.duration, "period_s": PERIOD_S,
              "summary": summary, "rows": rows, "versions": versions(),
              "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "loadavg_before": load_before, "loadavg_after": os.getloadavg()}}
    args.out_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    jpath = args.out_dir / f"bench_cosim-{stamp}.json"
    jpath.write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# bench_cosim {result['when_utc']}", "", f"    {command}", "",
             f"{args.repeats} repeats x {args.duration:g} s pull-ups at {1 / PERIOD_S:g} Hz, "
             f"interleaved; load average before {load_before[0]:.2f}, after "
             f"{result['machine']['loadavg_after'][0]:.2f} on {os.cpu_count()} CPUs. The "
             "bridge's wall clock around the controller call, per control step.", "",
             "| path | median (us) | ratio to lqr (median, worst) | p99 (us) | ratio to lqr "
             "(median, worst) | controller's own step (us) | overhead (us) | commands = "
             "lqr's |", "|---|---|---|---|---|---|---|---|",
             *(f"| {p} | {s['median_us']:.0f} | {s['ratio_median']:.2f}, "
               f"{s['ratio_median_worst']:.2f} | {s['p99_us']:.0f} | {s['ratio_p99']:.2f}, "
               f"{s['ratio_p99_worst']:.2f} | {s['own_median_us']:.0f} | "
               f"{s['overhead_median_us']:.0f} | {s['same_commands']} |"
               for p, s in ((p, summary[p]) for p in PATHS)), "",
             f"The OS's round trip alone (the same pattern, a socket pair): median "
             f"{summary['os_floor']['median_us']:.0f} us, p99 "
             f"{summary['os_floor']['p99_us']:.0f} us.", "",
             f"Deadline {dl['deadline_ms']:g} ms, a peer asleep {dl['sleep_ms']:g} ms every "
             f"{SLEEP_EVERY} steps: {dl['held_steps']} of {dl['control_steps']} steps held; a "
             f"held step cost {_ms(dl['held_step_cost_ms_median'])} (median; excess over the "
             f"deadline median {_ms(dl['held_step_excess_ms_median'], 3)}, worst "
             f"{_ms(dl['held_step_excess_ms_worst'], 3)}); the longest answered step "
             f"{_ms(dl['answered_step_ms_max'])}; late answers "
             f"{_ms(dl['lateness_ms_median'], 1)} late in the median.", ""]
    jpath.with_suffix(".md").write_text("\n".join(lines))
    print(f"  results: {jpath} and {jpath.with_suffix('.md').name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
