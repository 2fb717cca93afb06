"""Campaign backends side by side: N short LQR pull-ups inline, on the local pool, on Ray.

Each repeat flies, one after the other on the same machine, the same short runs (the
pull-up's first ``--duration`` s with the LQR, full noisy sensors, a different seed each):

1. ``bare``: ``harness.bridge.run`` in a loop in this process: the floor, no campaign at all;
2. ``inline``: ``run_campaign(backend="inline")``: the campaign's own work per run (identity,
   checks, metrics from the recorded records, one Parquet row) and nothing in parallel;
3. ``local``: ``run_campaign(backend="local", workers=W)``: a spawned process pool;
4. ``ray``: ``run_campaign(backend="ray", workers=W)`` on a local Ray cluster of W CPUs,
   started once before the repeats (its start-up is reported apart; Ray keeps its worker
   processes between campaigns, the local pool spawns new ones each campaign).

Each contender flies two campaigns per repeat, of ``n1 = N/2`` and ``n2 = N`` runs. The
difference separates what a campaign costs once (``fixed``: pool start-up, the workers'
imports, cluster connection) from what each run costs (``per_run``: the slope, wall s per
run). Reported per contender, median and worst over the repeats:

- ``speedup`` = bare(N) / contender(N), end to end (goal for W = 2 workers: >= 1.8x);
- ``overhead`` = (W x per_run - bare per_run) / bare per_run: the worker time a backend
  spends per run beyond the run itself (goal: <= 5 %);
- ``fixed`` s per campaign;
- the same in CPU time (this process and its finished children, i.e. the local pool's
  workers, start-up included; for Ray the workers' busy wall time from the rows), which a
  machine shared with other work disturbs far less than wall time: ``cpu_per_run``,
  ``cpu_overhead`` = (cpu_per_run - bare's) / bare's, ``cpu_fixed``, and the CPU of the
  whole N-run campaign against bare's (``cpu_total_overhead``, start-up included);
- the campaign's own work in the worker around each run (measuring, the row), from the rows'
  ``timing.worker_s - timing.run_s``, and a run's own CPU where it flew (the rows'
  ``timing.run_cpu_s``; bare: this process's), which says whether a run costs more in a
  worker than in one long-lived process (a worker's first run pays its first-call costs).

Then runs per hour per controller (lqr, lmpc, nmpc with ``{"aero": "tables"}``): the whole
10 s pull-up, ``--per-controller`` runs each, on the local pool of W workers, end to end.

    PYTHONPATH=. python bench/bench_campaign.py [--runs 20] [--repeats 3] [--workers 2]
        [--duration 1.0] [--per-controller 4] [--no-ray]

The machine is shared: the load average before and after is in the results. Results (numbers,
the command, versions, machine) go to bench/results/ (git-ignored) as JSON and Markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from harness.bridge import run  # noqa: E402
from harness.campaign import run_campaign  # noqa: E402
from harness.campaign.identity import config_from_data  # noqa: E402
from harness.log import versions  # noqa: E402

CONTROLLERS = (("lqr", {}), ("lmpc", {}), ("nmpc", {"aero": "tables"}))


def _runs(n: int, duration: float, first_seed: int) -> list[dict]:
    return [{"maneuver": "pullup", "controller": "lqr", "duration_s": duration,
             "seed": first_seed + i} for i in range(n)]


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _cpu() -> float:
    """CPU s of this process and of its finished children (the local pool's workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _bare(runs: list[dict], folder: Path, run_cpu: list[float]) -> float:
    """Wall s of the runs one after another; each run's CPU s appended to ``run_cpu``."""
    folder.mkdir(parents=True, exist_ok=True)

    def go() -> None:
        for i, r in enumerate(runs):
            c0 = time.process_time()
            res = run(config_from_data({**r, "out": str(folder / f"{i}.mcap")}))
            run_cpu.append(time.process_time() - c0)
            assert res.status == "ok", res.reason

    return _time(go)


def _campaign(runs: list[dict], folder: Path, backend: str, workers: int,
              run_cpu: list[float]) -> tuple[float, float, float]:
    """Wall s of the campaign; the rows' summed ``timing.run_s`` and ``timing.worker_s``;
    each run's CPU s in its worker appended to ``run_cpu``."""
    rows = []

    def go() -> None:
        res = run_campaign(runs, backend=backend, workers=workers, out=folder, progress=False)
        assert res.flown == len(runs) and res.failed == 0, res.summary()
        rows.extend(res.rows)

    t = _time(go)
    run_cpu.extend(r["timing.run_cpu_s"] for r in rows)
    return t, sum(r["timing.run_s"] for r in rows), sum(r["timing.worker_s"] for r in rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="N, runs of the larger campaign")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=1.0, help="s of the pull-up per run")
    ap.add_argument("--per-controller", type=int, default=4,
                    help="runs of the full pull-up per controller for runs per hour (0: skip)")
    ap.add_argument("--no-ray", action="store_true", help="leave the Ray backend out")
    ap.add_argument("--out-dir", type=Path, default=REPO / "bench" / "results")
    args = ap.parse_args()
    if args.runs < 4 or args.repeats < 1 or args.workers < 1 or not args.duration > 0:
        ap.error("need --runs >= 4, --repeats >= 1, --workers >= 1, --duration > 0")
    command = "PYTHONPATH=. " + " ".join([sys.executable, *sys.argv])
    tmp = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    load_before = os.getloadavg()
    w, n2 = args.workers, args.runs
    n1 = n2 // 2
    contenders = ["bare", "inline", "local"]
    ray_start_s = None
    if not args.no_ray:
        try:
            import ray

            ray_start_s = _time(lambda: ray.init(
                address="local", num_cpus=w, include_dashboard=False, log_to_driver=False,
                runtime_env={"env_vars": {"OPENBLAS_NUM_THREADS": "1"}}))
            contenders.append("ray")
        except ImportError:
            print("  Ray is not installed (pip install -e '.[ray]'): ray left out")
    print(f"bench_campaign: {args.repeats} repeats of {n1} and {n2} LQR pull-ups of "
          f"{args.duration:g} s per contender ({', '.join(contenders)}), {w} workers; "
          f"scratch {tmp}", flush=True)
    if ray_start_s is not None:
        print(f"  local Ray cluster of {w} CPUs started in {ray_start_s:.1f} s")
    _bare(_runs(1, args.duration, 0), tmp / "warmup", [])  # imports, first-call costs

    rows = []
    seed = 1000
    for rep in range(args.repeats):
        row: dict[str, dict[str, float]] = {}
        order = contenders if rep % 2 == 0 else [contenders[0], *reversed(contenders[1:])]
        for c in order:
            t, cpu, in_run, in_worker, run_cpu = {}, {}, 0.0, 0.0, []
            for n in (n1, n2):
                runs = _runs(n, args.duration, seed)
                seed += n
                folder = tmp / f"r{rep}-{c}-{n}"
                c0 = _cpu()
                if c == "bare":
                    t[n] = _bare(runs, folder, run_cpu)
                else:
                    t[n], r_s, w_s = _campaign(runs, folder, c, 1 if c == "inline" else w,
                                               run_cpu)
                    in_run, in_worker = in_run + r_s, in_worker + w_s
                # Ray's workers are not our children: their time is the rows' (wall, busy)
                cpu[n] = _cpu() - c0 + (w_s if c == "ray" else 0.0)
                shutil.rmtree(folder, ignore_errors=True)
            per_run = (t[n2] - t[n1]) / (n2 - n1)
            cpu_per_run = (cpu[n2] - cpu[n1]) / (n2 - n1)
            row[c] = {"t_n1_s": t[n1], "t_n2_s": t[n2], "per_run_s": per_run,
                      "fixed_s": t[n2] - n2 * per_run, "cpu_n2_s": cpu[n2],
                      "cpu_per_run_s": cpu_per_run, "cpu_fixed_s": cpu[n2] - n2 * cpu_per_run,
                      # the campaign's work in the worker around each run, share of the run
                      "worker_share": (in_worker - in_run) / in_run if in_run else 0.0,
                      "worker_ms_per_run": 1e3 * (in_worker - in_run) / (n1 + n2),
                      # one run's own CPU where it flew (a worker's first is its warm-up)
                      "run_cpu_median_s": statistics.median(run_cpu)}
        bare = row["bare"]
        for c, r in row.items():
            k = 1 if c in ("bare", "inline") else w
            r["speedup"] = bare["t_n2_s"] / r["t_n2_s"]
            r["overhead"] = (k * r["per_run_s"] - bare["per_run_s"]) / bare["per_run_s"]
            r["cpu_overhead"] = (r["cpu_per_run_s"] - bare["cpu_per_run_s"]) / bare[
                "cpu_per_run_s"]
            # end to end, start-up included: the least noisy of these on a loaded machine
            r["cpu_total_overhead"] = (r["cpu_n2_s"] - bare["cpu_n2_s"]) / bare["cpu_n2_s"]
        rows.append(row)
        print(f"  repeat {rep + 1}/{args.repeats}: " + "; ".join(
            f"{c} {r['t_n2_s']:.1f} s ({r['speedup']:.2f}x, {1e3 * r['per_run_s']:.0f} ms/run, "
            f"fixed {r['fixed_s']:.1f} s; CPU {1e3 * r['cpu_per_run_s']:.0f} ms/run, fixed "
            f"{r['cpu_fixed_s']:.1f} s)" for c, r in row.items()), flush=True)

    summary: dict = {"goals": {"speedup_min": 1.8, "overhead_max": 0.05}}
    for c in contenders:
        s = {}
        for key, worst in (("speedup", min), ("overhead", max), ("per_run_s", max),
                           ("fixed_s", max), ("t_n2_s", max), ("worker_share", max),
                           ("worker_ms_per_run", max), ("cpu_per_run_s", max),
                           ("cpu_overhead", max), ("cpu_fixed_s", max),
                           ("cpu_total_overhead", max), ("run_cpu_median_s", max)):
            vals = [r[c][key] for r in rows]
            s[key] = {"median": statistics.median(vals), "worst": worst(vals)}
        summary[c] = s
    print(f"side by side, {n2} runs of {args.duration:g} s (median, worst of {args.repeats}):")
    for c in contenders:
        s = summary[c]
        print(f"  {c:6} {s['t_n2_s']['median']:6.1f} s  speed-up {s['speedup']['median']:.2f}x "
              f"(worst {s['speedup']['worst']:.2f}x)  per run {1e3 * s['per_run_s']['median']:.0f}"
              f" ms  overhead {100 * s['overhead']['median']:+.1f} % (worst "
              f"{100 * s['overhead']['worst']:+.1f} %)  fixed {s['fixed_s']['median']:.1f} s"
              + f"; CPU per run {1e3 * s['cpu_per_run_s']['median']:.0f} ms, overhead "
              f"{100 * s['cpu_overhead']['median']:+.1f} % (worst "
              f"{100 * s['cpu_overhead']['worst']:+.1f} %), fixed "
              f"{s['cpu_fixed_s']['median']:.1f} s; CPU of all {n2} runs "
              f"{100 * s['cpu_total_overhead']['median']:+.1f} % (worst "
              f"{100 * s['cpu_total_overhead']['worst']:+.1f} %)"
              + f"; a run's own CPU where it flew: median "
              f"{1e3 * s['run_cpu_median_s']['median']:.0f} ms"
              + (f"; worker-side {s['worker_ms_per_run']['median']:.1f} ms/run "
                 f"({100 * s['worker_share']['median']:.1f} % of the run)" if c != "bare"
                 else ""))

    per_controller = {}
    if args.per_controller > 0:
        print(f"runs per hour, the 10 s pull-up, {args.per_controller} runs each on the local "
              f"pool of {w}:", flush=True)
        for name, opts in CONTROLLERS:
            runs = [{"maneuver": "pullup", "controller": name, "controller_options": opts,
                     "seed": 5000 + i} for i in range(args.per_controller)]
            folder = tmp / f"per-{name}"
            t0 = time.perf_counter()
            res = run_campaign(runs, backend="local", workers=w, out=folder, progress=False)
            t = time.perf_counter() - t0
            statuses = sorted({r["status"] for r in res.rows})
            per_controller[name] = {"runs": len(runs), "wall_s": t,
                                    "runs_per_hour": 3600.0 * len(runs) / t,
                                    "statuses": statuses, "options": opts,
                                    "passed": res.passed}
            print(f"  {name:5} {3600.0 * len(runs) / t:7.0f} runs/h ({t:.1f} s for "
                  f"{len(runs)}; statuses {statuses}; {res.passed} passed every criterion)",
                  flush=True)
            shutil.rmtree(folder, ignore_errors=True)

    if ray_start_s is not None:
        import ray

        ray.shutdown()
    result = {
        "bench": "bench_campaign", "command": command,
        "when_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "runs": [n1, n2], "repeats": args.repeats, "workers": w, "duration_s": args.duration,
        "ray_start_s": ray_start_s, "summary": summary, "rows": rows,
        "per_controller": per_controller, "versions": versions(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "loadavg_before": load_before, "loadavg_after": os.getloadavg()},
    }
    args.out_dir.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    jpath = args.out_dir / f"bench_campaign-{stamp}.json"
    jpath.write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        f"# bench_campaign {result['when_utc']}", "", f"    {command}", "",
        f"{n2} short LQR pull-ups ({args.duration:g} s) per contender, {w} workers, "
        f"{args.repeats} repeats; load average before {load_before[0]:.2f}, after "
        f"{result['machine']['loadavg_after'][0]:.2f} on {os.cpu_count()} CPUs. Goals: "
        "speed-up >= 1.8x, overhead <= 5 %.", "",
        "| contender | wall s (N runs) | speed-up median / worst | per run ms | overhead median "
        "/ worst | fixed s | CPU per run ms | CPU overhead median / worst | CPU fixed s | "
        "CPU of all N runs vs bare | campaign work in the worker per run |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *(f"| {c} | {s['t_n2_s']['median']:.1f} | {s['speedup']['median']:.2f} / "
          f"{s['speedup']['worst']:.2f} | {1e3 * s['per_run_s']['median']:.0f} | "
          f"{100 * s['overhead']['median']:+.1f} % / {100 * s['overhead']['worst']:+.1f} % | "
          f"{s['fixed_s']['median']:.1f} | {1e3 * s['cpu_per_run_s']['median']:.0f} | "
          f"{100 * s['cpu_overhead']['median']:+.1f} % / "
          f"{100 * s['cpu_overhead']['worst']:+.1f} % | {s['cpu_fixed_s']['median']:.1f} | "
          f"{100 * s['cpu_total_overhead']['median']:+.1f} % | "
          f"{s['worker_ms_per_run']['median']:.1f} ms ({100 * s['worker_share']['median']:.1f} %)"
          " |" for c, s in ((c, summary[c]) for c in contenders)),
        "", *(f"- {name}: {p['runs_per_hour']:.0f} runs/h (10 s pull-up, local pool of {w})"
              for name, p in per_controller.items()), "",
    ]
    mpath = jpath.with_suffix(".md")
    mpath.write_text("\n".join(lines))
    print(f"  results: {jpath} and {mpath.name}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
