"""The ``viper`` command line. Each subcommand is a small function over the library.

Errors a user can make (unknown names, bad numbers, impossible configurations) end in one
line naming the value and what is allowed, and a non-zero exit; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from aircraft.states import DEG, STATE_NAMES, display_unit, to_display

EXIT_USAGE = 2
EXIT_ABORTED = 3


class UserError(Exception):
    """An error in what the user asked for; printed as one line."""


def _positive(kind: type) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not v > 0 or v != v or v == float("inf"):
            raise argparse.ArgumentTypeError(f"{text!r} must be a positive finite number")
        return v

    return parse


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if v != v or abs(v) == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return v


# --------------------------------------------------------------------------- run


def _add_run(sub: argparse._SubParsersAction) -> None:
    from harness.registry import names

    p = sub.add_parser("run", help="fly a maneuver headless and write its MCAP log")
    p.add_argument("maneuver", help="shipped maneuver name (see `viper list`) or a .toml file")
    p.add_argument("--controller", default="lqr",
                   help=f"one of: {', '.join(names('controller'))}")
    p.add_argument("--plant", default="jsbsim", help=f"one of: {', '.join(names('plant'))}")
    p.add_argument("--out", type=Path, help="log path (default logs/<maneuver>-...mcap)")
    p.add_argument("--duration", type=_positive(float), help="seconds (default: the maneuver's)")
    p.add_argument("--vt", type=_positive(float), help="trim true airspeed, ft/s")
    p.add_argument("--alt", type=_finite, help="trim altitude, ft")
    p.add_argument("--target-deg", type=_finite, help="alpha target of the maneuver, deg")
    p.add_argument("--seed", type=int, default=0, help="seeds sensor noise and turbulence")
    p.add_argument("--fault", help="shipped fault schedule (see `viper list`) or a .toml file")
    p.add_argument("--sensors", default="full", help=f"one of: {', '.join(names('sensors'))}")
    p.add_argument("--estimator", help="default: the sensor preset's")
    p.add_argument("--plant-rate", type=_positive(float), default=100.0, help="Hz (>= 100)")
    p.add_argument("--control-period", type=_positive(float), default=0.02,
                   help="s, a whole number of plant steps")
    p.add_argument("--delay", action="store_true", help="model a one-period computation delay")
    p.add_argument("--realtime", action="store_true",
                   help="pace to the wall clock and count deadline misses")
    p.add_argument("--turbulence", type=int, default=0, choices=range(8),
                   help="JSBSim milspec turbulence severity 0..7")
    p.add_argument("--wind", type=_finite, nargs=3, metavar=("N", "E", "D"),
                   help="steady wind, NED ft/s")
    p.add_argument("--gust", type=_finite, nargs=5, metavar=("N", "E", "D", "START", "LEN"),
                   help="1-cos gust: peak NED ft/s, start s, duration s")
    p.add_argument("--moment-disturbance", type=_finite, nargs=3, metavar=("L", "M", "N"),
                   help="constant body-axis moment the plant adds from t = 0 (roll, pitch, "
                        "yaw; lbf ft), unmodelled by every controller (offset-free tests)")
    rr_group = p.add_mutually_exclusive_group()
    rr_group.add_argument("--rerun", action="store_true",
                          help="stream the run live to a newly spawned Rerun viewer")
    rr_group.add_argument("--rerun-connect", metavar="URL",
                          help="stream to a running Rerun viewer (rerun+http://HOST:9876/proxy)")
    rr_group.add_argument("--rerun-save", type=Path, metavar="PATH.rrd",
                          help="write the Rerun recording to an .rrd file, headless")
    p.set_defaults(func=cmd_run)


def cmd_run(a: argparse.Namespace) -> int:
    from aircraft.plant import Wind
    from harness.bridge import RunConfig, default_log_path, run

    gust = a.gust or (0.0, 0.0, 0.0, 0.0, 0.0)
    if a.gust and not gust[4] > 0:
        raise UserError(f"--gust duration {gust[4]} s must be > 0")
    wind = Wind(steady_ned_fps=tuple(a.wind) if a.wind else (0.0, 0.0, 0.0),
                gust_ned_fps=tuple(gust[:3]), gust_start_s=gust[3], gust_duration_s=gust[4],
                turbulence_severity=a.turbulence)
    cfg = RunConfig(
        maneuver=a.maneuver, controller=a.controller, plant=a.plant, duration_s=a.duration,
        vt_fps=a.vt, alt_ft=a.alt, target_deg=a.target_deg, seed=a.seed, fault=a.fault,
        sensors=a.sensors, estimator=a.estimator, plant_rate_hz=a.plant_rate,
        control_period_s=a.control_period, realtime=a.realtime, delay_periods=int(a.delay),
        wind=wind,
        moment_disturbance_lbsft=tuple(a.moment_disturbance or (0.0, 0.0, 0.0)),
    )
    cfg.out = a.out or default_log_path(cfg)
    sinks = _rerun_sinks(a, cfg)
    try:
        res = run(cfg, extra_sinks=sinks, progress=sys.stderr.isatty())
    except KeyboardInterrupt:
        print(f"aborted: interrupted (Ctrl-C); the log up to then is in {cfg.out}",
              file=sys.stderr)
        return 130
    if res.status != "ok":
        print(f"aborted: {res.reason}; the log up to then is in {res.log_path}", file=sys.stderr)
        return EXIT_ABORTED
    rt = f", {res.deadline_misses} deadline misses" if cfg.realtime else ""
    print(f"log: {res.log_path}  ({res.plant_steps} plant steps, {res.control_steps} control "
          f"steps, {res.wall_s:.2f} s wall{rt})")
    return 0


def _rerun_sinks(a: argparse.Namespace, cfg) -> list:
    """Rerun sinks asked for on the command line (none by default)."""
    if not (a.rerun or a.rerun_connect or a.rerun_save):
        return []
    from harness.rerun_view import RerunSink, recording_name

    name = recording_name(cfg.maneuver, cfg.controller)
    if a.rerun_save:
        return [RerunSink(name, mode="save", path=a.rerun_save)]
    if a.rerun_connect:
        return [RerunSink(name, mode="connect", url=a.rerun_connect)]
    return [RerunSink(name, mode="spawn")]


# --------------------------------------------------------------------------- replay


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="show a finished run in Rerun, from its MCAP log")
    p.add_argument("log", type=Path)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--save", type=Path, metavar="PATH.rrd", help="write an .rrd file instead")
    g.add_argument("--connect", metavar="URL", help="send to a running viewer at URL")
    p.set_defaults(func=cmd_replay)


def cmd_replay(a: argparse.Namespace) -> int:
    from harness.rerun_view import replay

    if not a.log.exists():
        raise UserError(f"log {str(a.log)!r} does not exist")
    sink = replay(a.log, save=a.save, connect=a.connect)
    where = a.save or a.connect or "a spawned viewer"
    print(f"replayed {a.log} to {where} ({sink.recording_name})")
    return 0


# --------------------------------------------------------------------------- metrics


def _add_metrics(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("metrics", help="tracking metrics of a run, from its log")
    p.add_argument("log", type=Path)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_metrics)


def _read_log(path: Path):
    from harness.log import read_run

    if not path.exists():
        raise UserError(f"log {str(path)!r} does not exist")
    try:
        return read_run(path)
    except Exception as e:
        raise UserError(f"log {str(path)!r} cannot be read ({e}); if the run was killed, "
                        f"try `viper recover {path}`") from None


def cmd_metrics(a: argparse.Namespace) -> int:
    from harness.metrics import run_metrics

    m = run_metrics(_read_log(a.log))
    if a.json:
        print(json.dumps(m, indent=2, default=float))
        return 0
    print(f"{'signal':8} {'rise 10-90% s':>14} {'settle 2% s':>12} {'overshoot %':>12} "
          f"{'ss error':>10}")
    for name, v in m.items():
        if isinstance(v, dict) and "rise_time_s" in v:
            sse = v["steady_state_error"]
            sse = None if sse is None else to_display(name, sse)
            print(f"{name:8} {_fmt(v['rise_time_s']):>14} {_fmt(v['settling_time_s']):>12} "
                  f"{_fmt(v['overshoot_pct']):>12} {_fmt(sse):>10} {display_unit(name)}")
    lv, c = m.get("limit_violations"), m.get("compute")
    if lv is not None:
        print(f"limit violations: {lv['count']} samples, {lv['duration_s']:.2f} s")
    if c is not None:
        print(f"compute per control step (timed by the {c['timed_by']}): median "
              f"{_fmt(c['solve_time_median_ms'])} ms, max {_fmt(c['solve_time_max_ms'])} ms over "
              f"{c['control_steps']} steps; status {json.dumps(c['status'])}")
        if c["estimator_time_median_ms"] is not None:
            print(f"estimator per control step: median {_fmt(c['estimator_time_median_ms'])} ms, "
                  f"max {_fmt(c['estimator_time_max_ms'])} ms")
    for name, r in m.get("criteria", {}).items():
        print(f"criterion {name}: {_fmt(r['value'])} vs {r['limit']:g} "
              f"{'passed' if r['passed'] else 'FAILED'}  ({r['what']})")
    return 0


def _fmt(v: float | None) -> str:
    return "-" if v is None or v != v else f"{v:.3f}"


def _add_plot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="PNG of a run's tracking and surfaces, from its log")
    p.add_argument("log", type=Path)
    p.add_argument("--out", type=Path, help="default: <log>.png")
    p.set_defaults(func=cmd_plot)


def cmd_plot(a: argparse.Namespace) -> int:
    from harness.plots import run_figure

    out = a.out or a.log.with_suffix(".png")
    print(f"plot: {run_figure(_read_log(a.log), out)}")
    return 0


# --------------------------------------------------------------------------- trim


def _add_trim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trim", help="straight-and-level trim of a plant")
    p.add_argument("--vt", type=_positive(float), default=500.0, help="ft/s")
    p.add_argument("--alt", type=_finite, default=15000.0, help="ft")
    p.add_argument("--plant", default="jsbsim")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_trim)


def cmd_trim(a: argparse.Namespace) -> int:
    from aircraft.states import INPUT_NAMES, STATE_NAMES
    from harness import registry

    t = registry.build("plant", a.plant, dt_s=0.01).trim(a.vt, a.alt)
    out = {
        "vt_fps": a.vt, "alt_ft": a.alt,
        "state": {n: float(v) for n, v in zip(STATE_NAMES, t.x, strict=True)},
        "input": {n: float(v) for n, v in zip(INPUT_NAMES, t.u, strict=True)},
        "alpha_deg": float(t.x[1] / DEG), "elevator_deg": float(t.u[1] / DEG),
        "throttle": float(t.u[0]), **{k: float(v) for k, v in t.info.items()},
    }
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"trim at Vt {a.vt:g} ft/s, h {a.alt:g} ft ({a.plant}):")
        for n, v in out["state"].items():
            print(f"  {n:9} {to_display(n, v):12.4f}")
        for n, v in out["input"].items():
            print(f"  {n:9} {to_display(n, v):12.4f}")
    return 0


# --------------------------------------------------------------------------- list, recover


def _add_list(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="maneuvers, controllers, estimators, plants, faults, sensor "
                       "presets, sinks, studies, and what fits what")
    p.add_argument("--json", action="store_true", help="the same as one JSON object")
    p.set_defaults(func=cmd_list)


def cmd_list(a: argparse.Namespace) -> int:
    from harness import faults, maneuvers, registry

    reg = registry.describe()
    man = {}
    for n in maneuvers.available():
        m = maneuvers.load(n)
        man[n] = {"description": m.description, "steers": list(m.steered),
                  "flown_by": [list(cp) for cp in registry.flown_by(m)]}
    data = {"maneuvers": man, "controllers": reg["controller"], "estimators": reg["estimator"],
            "plants": reg["plant"],
            "faults": {n: {"description": faults.load(n).description}
                       for n in faults.available()},
            "sensor presets": reg["sensors"], "sinks": reg["sink"], "studies": reg["study"]}
    if a.json:
        print(json.dumps(data, indent=2))
        return 0
    for section, items in data.items():
        print(f"{section}:")
        w = 22 if section == "faults" else 14
        for n, d in items.items():
            print(f"  {n:{w}} {d['description']}")
            fit = _fits(section, d)
            if fit:
                print(f"  {'':{w}} {fit}")
    return 0


def _fits(section: str, d: dict) -> str:
    """The second line of a `viper list` item: what it fits ("" for nothing to say)."""
    if section == "maneuvers":
        by_c: dict[str, list[str]] = {}
        for c, p in d["flown_by"]:
            by_c.setdefault(c, []).append(p)
        flown = "; ".join(f"{c} on {', '.join(ps)}" for c, ps in by_c.items())
        return f"steers {', '.join(d['steers'])}; flown by: {flown or 'nothing registered'}"
    if section == "controllers":
        if not any(d["tracks"].values()):
            return "any plant; tracks nothing (flies open loop)"
        by_t: dict[tuple[str, ...], list[str]] = {}
        for p, t in d["tracks"].items():
            by_t.setdefault(tuple(t), []).append(p)
        on = "; ".join(f"{', '.join(t)} on {', '.join(ps)}" for t, ps in by_t.items())
        return f"tracks {on}; " + ("lateral" if d["lateral"] else "longitudinal only")
    if section == "estimators":
        return f"sensor presets: {', '.join(d['sensors'])}"
    if section == "plants":
        states = "every state" if len(d["states"]) == len(STATE_NAMES) else ", ".join(d["states"])
        rng = d["alpha_range_deg"]
        alpha = "" if rng is None else f"; alpha {rng[0]:g}..{rng[1]:g} deg"
        return f"airframe {d['airframe']}; models {states}{alpha}"
    if section == "sensor presets":
        missing = "" if d["estimator_available"] else " (not in this build)"
        return f"estimator {d['estimator']}{missing}"
    return ""


def _add_recover(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="recover a log whose run was killed (no footer)")
    p.add_argument("log", type=Path)
    p.add_argument("--out", type=Path, help="default: <log>.recovered.mcap")
    p.set_defaults(func=cmd_recover)


def cmd_recover(a: argparse.Namespace) -> int:
    from harness.log import recover

    if not a.log.exists():
        raise UserError(f"log {str(a.log)!r} does not exist")
    out = a.out or a.log.with_suffix(".recovered.mcap")
    rep = recover(a.log, out)
    print(f"recovered: {out}  ({rep})")
    return 0


# --------------------------------------------------------------------------- main

#: Subcommands whose own parser lives in their module: ``viper <words> ARGS`` calls
#: ``module:main(ARGS)``. Dispatched before argparse, which cannot hand options on untouched.
PASSTHROUGH: dict[tuple[str, ...], tuple[str, str]] = {
    ("surrogate", "train"): ("surrogates.train:main",
                             "train the NN surrogates with torch (needs the train extra)"),
    ("fidelity",): ("surrogates.fidelity:main",
                    "surrogate and model fidelity against JSBSim; exits 1 on a missed target"),
}


def _call(target: str, argv: list[str]) -> int:
    import importlib

    module, func = target.split(":")
    try:
        main_ = getattr(importlib.import_module(module), func)
    except ImportError as e:
        hint = " (pip install -e '.[train]')" if e.name == "torch" else ""
        raise UserError(f"{module} needs a package that is not installed: {e.name}{hint}") from None
    return int(main_(argv) or 0)


def _add_surrogates(sub: argparse._SubParsersAction) -> None:
    """Listed for --help only; ``main`` dispatches them (see PASSTHROUGH)."""
    s = sub.add_parser("surrogate", help="NN surrogates of the aero tables: `surrogate train`")
    train_help = PASSTHROUGH[("surrogate", "train")][1]
    s.add_subparsers(metavar="train").add_parser("train", help=train_help)
    sub.add_parser("fidelity", help=PASSTHROUGH[("fidelity",)][1])


def _add_analyze(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="the CasADi model at a trim: ranks per sensor preset, "
                       "modes and MIL-F-8785C levels (dissertation 5.3-5.4, appendix)")
    p.add_argument("--vt", type=_positive(float), default=500.0, help="ft/s")
    p.add_argument("--alt", type=_finite, default=20000.0, help="ft")
    p.add_argument("--surrogate", action="store_true", help="aero from the NN surrogate")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_analyze)


def cmd_analyze(a: argparse.Namespace) -> int:
    from aircraft import aero, analysis, model

    tables = None
    if a.surrogate:
        from surrogates import export

        tables = export.surrogate_tables_function(aero.parse_aero(), export.load())
    f16 = model.build_model(tables_fn=tables)
    t = model.trim(f16, a.vt, a.alt)
    am, bm = analysis.linearise(f16, t.x, t.u)
    out = {"vt_fps": a.vt, "alt_ft": a.alt, "aero": "surrogate" if a.surrogate else "tables",
           "controllability_rank": analysis.controllability_rank(am, bm), "observability": {},
           "modes": []}
    for name in ("full", "alpha-psi"):  # "truth" measures what "full" does, without noise
        c = analysis.output_matrix(name)
        out["observability"][name] = {
            "linear_rank": analysis.observability_rank(am, c),
            "lie_rank": analysis.lie_observability(f16, t.x, t.u, name)[0]}
    for m in analysis.modes(am, analysis.n_alpha(f16, t.x, t.u)):
        out["modes"].append({"name": m.name, "eig": [m.eig.real, m.eig.imag], "wn_rad_s": m.wn,
                             "zeta": m.zeta, "tau_s": m.tau_s, "level": m.level,
                             "criteria": m.criteria})
    if a.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"CasADi F-16 ({out['aero']}) trimmed at Vt {a.vt:g} ft/s, h {a.alt:g} ft; "
          f"controllability rank {out['controllability_rank']} of 11")
    for name, r in out["observability"].items():
        print(f"  observability, sensors {name:9}: linear rank {r['linear_rank']}, "
              f"Lie-derivative rank {r['lie_rank']}")
    for m in out["modes"]:
        tau = "" if m["tau_s"] is None else f", tau {m['tau_s']:.2f} s"
        print(f"  {m['name']:13} wn {m['wn_rad_s']:.3f} rad/s, zeta {m['zeta']:.3f}{tau}: "
              f"level {m['level']} ({m['criteria']})")
    return 0


def _add_studies(sub: argparse._SubParsersAction) -> None:
    """``viper <study> ...``: each registered study adds its own subcommand."""
    from harness import registry

    for name in registry.names("study"):
        registry.load("study", name)(sub)


SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_run, _add_replay, _add_metrics, _add_plot, _add_trim, _add_list, _add_recover,
    _add_studies, _add_analyze, _add_surrogates,
]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="viper", description="F-16 co-simulation: JSBSim truth plant, MPC controllers, "
        "MCAP logs, Rerun views")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from aircraft.plant import TrimError

    # Piped into `head`: end quietly, as a Unix tool does, rather than a BrokenPipe traceback.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv else ""
    try:
        for words, (target, _) in PASSTHROUGH.items():
            if tuple(argv[: len(words)]) == words:
                return _call(target, argv[len(words):])
        args = parser().parse_args(argv)
        return int(args.func(args) or 0)
    except (UserError, ValueError, TrimError) as e:
        print(f"viper {command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
