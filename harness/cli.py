"""The ``viper`` command line. Each subcommand is a small function over the library.

Whatever a user types or points a command at ends in a result or in one line on stderr naming
the bad value and what is allowed, never a traceback; the exit code says which
(:data:`EXIT_CODES`, printed by ``viper --help``). Every path a command writes is checked by
:mod:`harness.outputs` before the work starts.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from aircraft.states import DEG, STATE_NAMES, to_display

EXIT_OK = 0
EXIT_USAGE = 2  # a bad name, number, file or path: one line on stderr
EXIT_ABORTED = 3  # the run aborted (diverged, NaN, solver exception); its log is finalised
EXIT_CRITERIA = 4  # a maneuver criterion failed (viper run, viper metrics)
EXIT_INTERNAL = 70  # a bug in viper (EX_SOFTWARE); VIPER_TRACEBACK=1 shows where
EXIT_INTERRUPTED = 130  # Ctrl-C

EXIT_CODES = f"""exit codes:
  {EXIT_OK}    ok
  {EXIT_USAGE}    bad input: a name, number, file or path (one line on stderr says which,
       and what is allowed)
  {EXIT_ABORTED}    viper run: the run aborted (diverged, NaN command, solver exception); the
       log up to then is finalised and its path printed
  {EXIT_CRITERIA}    viper run, viper metrics: a criterion of the maneuver failed
  {EXIT_INTERNAL}   an internal error (a bug: VIPER_TRACEBACK=1 shows the traceback)
  {EXIT_INTERRUPTED}  interrupted (Ctrl-C); a run's log up to then is finalised
  viper fidelity exits 1 when a fidelity target is missed."""

#: Bounds of `viper run`'s numbers (beyond them a run is a typo, or would never end).
MAX_DURATION_S = 3600.0
MAX_PLANT_RATE_HZ = 10_000.0
MAX_SEED = 2**32 - 1


class UserError(Exception):
    """An error in what the user asked for; printed as one line."""


# --------------------------------------------------------------------------- parsing
class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with its default, unless it has none to show (None, False);
    a description is wrapped, a text already broken into lines (the exit codes) kept."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text:
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if "%(default)" in text or d is None or d is False or d is argparse.SUPPRESS:
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{text} (default: %(default)s)"
        return text


_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^-(inf|infinity|nan)$",
                              re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and the defaults in every help (subparsers inherit it)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)
        # "--alt -1e4" is a number, not an option (argparse alone knows only -1 and -1.5)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {_one_line(message)} "
                              f"(see {self.prog} --help)\n")


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number")
    return v


def _positive(text: str) -> float:
    v = _finite(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return v


def _bounded(lo: float, hi: float, unit: str) -> Callable[[str], float]:
    """A finite number in lo < v <= hi (lo itself excluded when 0)."""
    def parse(text: str) -> float:
        v = _finite(text)
        if not (lo < v <= hi if lo == 0 else lo <= v <= hi):
            low = f"> {lo:g}" if lo == 0 else f">= {lo:g}"
            raise argparse.ArgumentTypeError(f"{text!r} {unit} is out of range; allowed: "
                                             f"{low} and <= {hi:g} {unit}")
        return v

    return parse


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range; allowed: 0..{MAX_SEED}")
    return v


def _no_constant(name: str) -> NoReturn:
    raise ValueError(f"{name} is not a finite number")


def _key_value(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--option``: VALUE as JSON if it parses (numbers, true, lists,
    objects), else the string itself; NaN and infinities are refused."""
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE (e.g. N=20, "
                                         "solver=\"daqp\", q=[1, 10])")
    try:
        value = json.loads(raw, parse_constant=_no_constant)
    except ValueError as e:
        if "finite" in str(e):
            raise argparse.ArgumentTypeError(f"{text!r}: {e}; allowed: finite numbers") from None
        value = raw
    return key, value


def _options(pairs: list[tuple[str, Any]] | None, flag: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs or []:
        if k in out:
            raise UserError(f"{flag} {k} is given twice ({out[k]!r} and {v!r}); allowed: once")
        out[k] = v
    return out


# --------------------------------------------------------------------------- run


def _add_run(sub: argparse._SubParsersAction) -> None:
    from harness.registry import DEFAULT_CONTROLLER, names

    p = sub.add_parser("run", help="fly a maneuver headless, write its MCAP log, print a summary",
                       description="Fly one maneuver headless and write its MCAP log; then print "
                       "the run's summary (outcome, metrics per tracked signal and step, the "
                       "maneuver's criteria, limit violations, compute) and exit 3 if it "
                       "aborted, 4 if a criterion failed.",
                       epilog=_options_epilog() + "\n\n" + EXIT_CODES)
    p.add_argument("maneuver", help="shipped maneuver name (see `viper list`) or a .toml file")
    p.add_argument("--controller", default=DEFAULT_CONTROLLER,
                   help=f"one of: {', '.join(names('controller'))}")
    p.add_argument("--plant", default="jsbsim", help=f"one of: {', '.join(names('plant'))}")
    p.add_argument("--out", type=Path,
                   help="log path (default: logs/<maneuver>-<controller>-<plant>-<time>.mcap)")
    p.add_argument("--duration", type=_bounded(0, MAX_DURATION_S, "s"),
                   help="simulated seconds (default: the maneuver's)")
    p.add_argument("--vt", type=_positive, help="trim true airspeed, ft/s (default: the "
                   "maneuver's, 500 for the shipped F-16 maneuvers)")
    p.add_argument("--alt", type=_finite, help="trim altitude, ft (default: the maneuver's, "
                   "15000 for the shipped F-16 maneuvers)")
    p.add_argument("--target-deg", type=_finite,
                   help="alpha target of the maneuver, deg (default: the maneuver's)")
    p.add_argument("--seed", type=_seed, default=0,
                   help=f"seeds sensor noise and turbulence, 0..{MAX_SEED}")
    p.add_argument("--fault", help="shipped fault schedule (see `viper list`) or a .toml file "
                   "(default: none)")
    p.add_argument("--sensors", default="full", help=f"one of: {', '.join(names('sensors'))}")
    p.add_argument("--estimator", help=f"one of: {', '.join(names('estimator'))} (default: the "
                   "controller's, else the sensor preset's: see `viper list`)")
    p.add_argument("--option", type=_key_value, action="append", metavar="KEY=VALUE",
                   help="a controller option (repeatable; VALUE is JSON if it parses, else a "
                   "string), e.g. --option N=30 --option solver=daqp")
    p.add_argument("--estimator-option", type=_key_value, action="append", metavar="KEY=VALUE",
                   help="an estimator option, as --option")
    p.add_argument("--plant-rate", type=_bounded(100, MAX_PLANT_RATE_HZ, "Hz"), default=100.0,
                   help="plant steps per second, Hz")
    p.add_argument("--control-period", type=_bounded(0, 10.0, "s"), default=0.02,
                   help="s, a whole number of plant steps")
    p.add_argument("--delay", action="store_true", help="model a one-period computation delay")
    p.add_argument("--realtime", action="store_true",
                   help="pace to the wall clock and count deadline misses")
    p.add_argument("--deadline-ms", type=_bounded(0, 60_000.0, "ms"),
                   help="wall-clock budget per control step of a controller outside this "
                   "process (fmu, remote), ms: a late answer holds the last command and is "
                   "logged as a deadline_miss (default: wait for it, up to its timeout_s)")
    p.add_argument("--turbulence", type=int, default=0, choices=range(8), metavar="0..7",
                   help="JSBSim milspec turbulence severity 0..7 (seeded)")
    p.add_argument("--wind", type=_finite, nargs=3, metavar=("N", "E", "D"),
                   help="steady wind, NED ft/s (default: none)")
    p.add_argument("--gust", type=_finite, nargs=5, metavar=("N", "E", "D", "START", "LEN"),
                   help="1-cos gust: peak NED ft/s, start s (>= 0), duration s (> 0) "
                        "(default: none)")
    p.add_argument("--moment-disturbance", type=_finite, nargs=3, metavar=("L", "M", "N"),
                   help="constant body-axis moment the plant adds from t = 0 (roll, pitch, "
                        "yaw; lbf ft), unmodelled by every controller (offset-free tests) "
                        "(default: none)")
    p.add_argument("--quiet", "-q", action="store_true",
                   help="print only the log's path (the exit code still tells the outcome)")
    rr_group = p.add_mutually_exclusive_group()
    rr_group.add_argument("--rerun", action="store_true",
                          help="stream the run live to a newly spawned Rerun viewer")
    rr_group.add_argument("--rerun-connect", metavar="URL",
                          help="stream to a running Rerun viewer (rerun+http://HOST:9876/proxy)")
    rr_group.add_argument("--rerun-save", type=Path, metavar="PATH.rrd",
                          help="write the Rerun recording to an .rrd file, headless")
    p.set_defaults(func=cmd_run)


def _options_epilog() -> str:
    """Every controller's and estimator's options (``--option``, ``--estimator-option``), one
    each: name = default (range or choices, unit): help; a variant's only where it differs."""
    import dataclasses
    import textwrap

    from core.options import describe_lines
    from harness import registry

    lines = ["options (--option KEY=VALUE for the controller, --estimator-option for the "
             "estimator; VALUE is JSON, e.g. N=30, q=[1, 10], solver=osqp):"]
    airframes = sorted({registry.plant_info(p).airframe for p in registry.names("plant")})
    for kind in ("controller", "estimator"):
        shown: dict[type, str] = {}
        for name in registry.names(kind):
            cls = registry.options_class(kind, name)
            over = ", ".join(f"{k} = {json.dumps(v)}" for k, v in
                             registry.get(kind, name).defaults.items())
            if cls in shown:
                lines.append(f"  {kind} {name}: {shown[cls]}'s options"
                             + (f", with {over}" if over else ""))
                continue
            base = next((c for c in cls.__mro__[1:] if c in shown), None)
            body = describe_lines(cls, "    ")
            head = f"  {kind} {name}:"
            if base is not None:  # a variant: its own options beside its base's
                own = {f.name for f in dataclasses.fields(cls)} - {
                    f.name for f in dataclasses.fields(base)}
                body = [ln for ln in body if ln.split()[0] in own]
                head = f"  {kind} {name}: {shown[base]}'s options, and"
            shown[cls] = name
            lines.append(head + ("" if body or base else " none"))
            lines += [textwrap.fill(ln, 100, subsequent_indent=" " * 8) for ln in body]
            for af in airframes:
                d = cls.defaults_for(af)
                if d and base is None:
                    lines.append(textwrap.fill(
                        f"    on airframe {af}: " + ", ".join(f"{k} = {json.dumps(v)}"
                                                         for k, v in d.items()), 100,
                        subsequent_indent=" " * 8))
    return "\n".join(lines)


def cmd_run(a: argparse.Namespace) -> int:
    from aircraft.plant import Wind
    from harness.bridge import RunConfig, default_log_path, run
    from harness.outputs import check_file

    gust = a.gust or (0.0, 0.0, 0.0, 0.0, 0.0)
    if a.gust and not gust[4] > 0:
        raise UserError(f"--gust duration {gust[4]:g} s; allowed: > 0 s")
    if a.gust and gust[3] < 0:
        raise UserError(f"--gust start {gust[3]:g} s; allowed: >= 0 s")
    wind = Wind(steady_ned_fps=tuple(a.wind) if a.wind else (0.0, 0.0, 0.0),
                gust_ned_fps=tuple(gust[:3]), gust_start_s=gust[3], gust_duration_s=gust[4],
                turbulence_severity=a.turbulence)
    cfg = RunConfig(
        maneuver=a.maneuver, controller=a.controller, plant=a.plant, duration_s=a.duration,
        vt_fps=a.vt, alt_ft=a.alt, target_deg=a.target_deg, seed=a.seed, fault=a.fault,
        sensors=a.sensors, estimator=a.estimator, plant_rate_hz=a.plant_rate,
        control_period_s=a.control_period, realtime=a.realtime, delay_periods=int(a.delay),
        deadline_ms=a.deadline_ms,
        wind=wind,
        moment_disturbance_lbsft=tuple(a.moment_disturbance or (0.0, 0.0, 0.0)),
        controller_options=_options(a.option, "--option"),
        estimator_options=_options(a.estimator_option, "--estimator-option"),
    )
    cfg.out = check_file(a.out or default_log_path(cfg), "log", ".mcap")
    if a.rerun_save is not None:
        check_file(a.rerun_save, "--rerun-save recording", ".rrd")
        if Path(a.rerun_save).absolute() == Path(cfg.out).absolute():
            raise UserError(f"--rerun-save {str(a.rerun_save)!r} is the log's own path; "
                            "allowed: another file (an .rrd)")
    sinks = _rerun_sinks(a, cfg)
    try:
        res = run(cfg, extra_sinks=sinks, progress=not a.quiet)
    except KeyboardInterrupt:
        where = f"; the log up to then is in {cfg.out}" if Path(cfg.out).exists() else ""
        print(f"viper run: interrupted (Ctrl-C){where}", file=sys.stderr)
        return EXIT_INTERRUPTED
    return _run_summary(res, a.quiet)


def _run_summary(res: Any, quiet: bool) -> int:
    """Print the run's verdict (or only its log's path) and return its exit code."""
    from harness.log import LogError, read_run
    from harness.metrics import run_metrics
    from harness.report import failed_criteria, table, verdict

    aborted = res.status != "ok"
    if aborted:
        print(f"viper run: aborted: {_one_line(res.reason)}; the log up to then is in "
              f"{res.log_path}", file=sys.stderr)
    try:
        log = read_run(res.log_path)
        m = run_metrics(log)
    except LogError as e:  # the log was finalised; reading it back failing is worth saying
        print(f"viper run: the log {res.log_path} cannot be read back: {e}", file=sys.stderr)
        return EXIT_ABORTED if aborted else EXIT_INTERNAL
    code = EXIT_ABORTED if aborted else EXIT_CRITERIA if failed_criteria(m) else EXIT_OK
    if quiet:
        print(res.log_path)
        return code
    rt = f", {res.deadline_misses} deadline misses" if log.metadata.get("run", {}).get(
        "realtime") else ""
    run = log.metadata.get("run", {})
    print(f"log: {res.log_path}  ({res.plant_steps} plant steps, {res.control_steps} control "
          f"steps, {res.wall_s:.2f} s wall{rt})")
    print(f"flown: {run.get('controller')} with the {run.get('estimator_used')} estimator on "
          f"{run.get('plant')}, sensors {run.get('sensors')}")
    print(table([log], [m]))
    print(verdict(log, m))
    return code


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


# --------------------------------------------------------------------------- co-simulation


def _add_serve(sub: argparse._SubParsersAction) -> None:
    from harness.registry import get, names

    p = sub.add_parser("serve-controller", help="run a registered controller as the peer of "
                       "`viper run --controller remote` (the lockstep socket)",
                       description="Listen at an address and fly each run that connects with "
                       "a registered controller, designed from the context the harness's "
                       "HELLO carries (docs/wire-protocol.md); one run at a time.",
                       epilog=EXIT_CODES)
    p.add_argument("controller", help="one of: " + ", ".join(
        n for n in names("controller") if not get("controller", n).external))
    p.add_argument("--listen", required=True, metavar="ADDRESS",
                   help="unix:/path/to.sock or tcp:HOST:PORT")
    p.add_argument("--option", type=_key_value, action="append", metavar="KEY=VALUE",
                   help="a controller option, as viper run's (a run's peer_options override "
                   "it)")
    p.add_argument("--once", action="store_true", help="exit after one run")
    p.set_defaults(func=cmd_serve)


def cmd_serve(a: argparse.Namespace) -> int:
    from controllers.cosim_options import parse_address
    from harness import registry
    from harness.serve import serve

    if registry.get("controller", a.controller).external:
        raise UserError(f"controller {a.controller!r} runs outside this process already; "
                        "allowed: one that runs in it")
    parse_address(a.listen)
    serve(a.listen, a.controller, _options(a.option, "--option"), once=a.once)
    return EXIT_OK


def _add_export_fmu(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export-fmu", help="write a viper controller, or the JSBSim F-16, as an "
                       "FMI 2.0 co-simulation FMU (pythonfmu)",
                       description="Write a registered controller as an FMU that follows the "
                       "fmu controller's naming convention (controllers/fmu.py): it designs "
                       "itself from the viper_context parameter, as the bridge would. Or "
                       "'plant': the JSBSim F-16 with its sensors, faults and wind, for another "
                       "master to fly (its variables: harness/fmu_export.py).")
    p.add_argument("controller", help="a controller that runs in this process (e.g. lqr), or "
                   "'plant'")
    p.add_argument("--out", type=Path, required=True, help="the .fmu file to write")
    p.add_argument("--option", type=_key_value, action="append", metavar="KEY=VALUE",
                   help="a controller option baked into the FMU")
    p.set_defaults(func=cmd_export_fmu)


def cmd_export_fmu(a: argparse.Namespace) -> int:
    from harness import registry
    from harness.fmu_export import controller_fmu, controller_variables, plant_fmu
    from harness.outputs import check_file, make_parents

    options = _options(a.option, "--option")
    if a.controller != "plant":
        registry.get("controller", a.controller)
        controller_variables(a.controller, options)  # its options checked before any file
    elif a.option:
        raise UserError("viper export-fmu plant takes no --option; its parameters are the FMU's "
                        "(vt_fps, alt_ft, seed, sensors, fault, wind_*_fps, ...)")
    out = make_parents(check_file(a.out, "FMU", ".fmu"), "FMU")
    try:
        import pythonfmu  # noqa: F401
    except ModuleNotFoundError as e:
        raise UserError(f"viper export-fmu needs {e.name}, which is not installed; install the "
                        "'fmi' extra: pip install -e '.[fmi]'") from None
    built = (plant_fmu(out) if a.controller == "plant"
             else controller_fmu(a.controller, out, options))
    print(f"fmu: {built}")
    return EXIT_OK


# --------------------------------------------------------------------------- replay


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="show a finished run in Rerun, from its MCAP log",
                       description="Feed a run's MCAP log to Rerun through the same logging "
                       "code as the live stream: to a spawned viewer (default), a running one, "
                       "or an .rrd file.")
    p.add_argument("log", type=Path, help="a run's .mcap log")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--save", type=Path, metavar="PATH.rrd", help="write an .rrd file instead")
    g.add_argument("--connect", metavar="URL", help="send to a running viewer at URL "
                   "(rerun+http://HOST:9876/proxy)")
    p.set_defaults(func=cmd_replay)


def cmd_replay(a: argparse.Namespace) -> int:
    from harness.outputs import check_file, make_parents
    from harness.rerun_view import replay

    _check_log(a.log)
    if a.save is not None:
        make_parents(check_file(a.save, "recording", ".rrd"), "recording")
    sink = replay(a.log, save=a.save, connect=a.connect)
    where = a.save or a.connect or "a spawned viewer"
    print(f"replayed {a.log} to {where} ({sink.recording_name})")
    return 0


# --------------------------------------------------------------------------- metrics, plot


def _check_log(path: Path) -> None:
    from harness.log import log_problem

    why = log_problem(path)
    if why is not None:
        raise UserError(f"log {str(path)!r} {why}")


def _read_log(path: Path):
    from harness.log import read_run

    _check_log(path)
    return read_run(path)  # LogError (a ValueError) for what the quick check cannot see


def _add_metrics(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("metrics", help="tracking metrics of runs from their logs, a column per "
                       "run; exits 4 on a failed criterion",
                       description="Rise time (10-90 %), settling time (2 %), overshoot and "
                       "steady-state error of every step of every tracked signal; the "
                       "maneuver's criteria as the log recorded them; limit violations; "
                       "compute time as the bridge timed it. One log: one column; several: a "
                       "column each. Exits 4 when a criterion of any run failed.",
                       epilog=EXIT_CODES)
    p.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="a run's .mcap log")
    p.add_argument("--json", action="store_true", help="print JSON instead (code units, named "
                   "in its 'units' map): one object for one log, a list for several")
    p.add_argument("--bound", type=Path, metavar="FILE.json", help="a `viper bound` result: "
                   "each run's alpha rise and settling time also as a ratio to it (JSON: "
                   "'bound_ratios')")
    p.set_defaults(func=cmd_metrics)


def cmd_metrics(a: argparse.Namespace) -> int:
    from harness.metrics import run_metrics
    from harness.report import (
        bound_text,
        failed_criteria,
        labels,
        load_bound,
        ratios_to_bound,
        table,
    )

    bound = None if a.bound is None else load_bound(a.bound)
    runs = [_read_log(p) for p in a.logs]
    ms = [run_metrics(r) for r in runs]
    if bound is not None:
        for m in ms:
            m["bound_ratios"] = ratios_to_bound(m, bound)
    if a.json:
        data = ms[0] if len(ms) == 1 else ms
        print(json.dumps(data, indent=2, default=float))
    else:
        print(table(runs, ms))
        if bound is not None:
            for label, m in zip(labels(runs), ms, strict=True):
                print(bound_text(label, m["bound_ratios"]))
    return EXIT_CRITERIA if any(failed_criteria(m) for m in ms) else EXIT_OK


#: Figure formats ``viper plot --out`` writes (by suffix).
PLOT_FORMATS = (".png", ".pdf", ".svg")


def _add_plot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="figure of runs' tracking and surfaces from their logs, "
                       "overlaid", description="Each tracked signal (truth against reference) "
                       "and each surface (actual, command, the limits in force) of one run, or "
                       "of several overlaid, labelled by controller, fault and seed; aborted "
                       "and recovered runs are marked.")
    p.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="a run's .mcap log")
    p.add_argument("--out", type=Path, help="figure path, .png, .pdf or .svg (default: "
                   "<log>.png for one log; needed for several)")
    p.set_defaults(func=cmd_plot)


def cmd_plot(a: argparse.Namespace) -> int:
    from harness.outputs import check_file, make_parents
    from harness.plots import run_figure

    if a.out is None and len(a.logs) > 1:
        raise UserError(f"{len(a.logs)} logs to overlay need --out PATH.png")
    out = a.out or a.logs[0].with_suffix(".png")
    if out.suffix.lower() not in PLOT_FORMATS:
        raise UserError(f"--out {str(out)!r}: format {out.suffix or '(none)'!r}; allowed: "
                        f"{', '.join(PLOT_FORMATS)}")
    check_file(out, "figure", ".png")
    runs = [_read_log(p) for p in a.logs]
    print(f"plot: {run_figure(runs, make_parents(out, 'figure'))}")
    return 0


# --------------------------------------------------------------------------- trim


def _add_trim(sub: argparse._SubParsersAction) -> None:
    from harness.registry import names

    p = sub.add_parser("trim", help="straight-and-level trim of a plant")
    p.add_argument("--vt", type=_positive, default=500.0, help="true airspeed, ft/s")
    p.add_argument("--alt", type=_finite, default=15000.0, help="altitude, ft")
    p.add_argument("--plant", default="jsbsim", help=f"one of: {', '.join(names('plant'))}")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_trim)


def cmd_trim(a: argparse.Namespace) -> int:
    from aircraft.states import INPUT_NAMES, STATE_NAMES
    from harness import registry

    registry.get("plant", a.plant)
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
        from aircraft.states import display_unit

        print(f"trim at Vt {a.vt:g} ft/s, h {a.alt:g} ft ({a.plant}):")
        for n, v in (*out["state"].items(), *out["input"].items()):
            unit = "0..1" if n == "throttle" else display_unit(n)
            print(f"  {n:9} {to_display(n, v):12.4f} {unit}")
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
        if d.get("external"):
            return ("any plant; tracks what the controller outside this process tracks; any "
                    "estimator (default: the sensor preset's)")
        if not any(d["tracks"].values()):
            est = f"; estimator {d['estimator']}" if d["estimator"] else ""
            return f"on {', '.join(d['tracks'])}; tracks nothing (flies open loop){est}"
        by_t: dict[tuple[str, ...], list[str]] = {}
        for p, t in d["tracks"].items():
            by_t.setdefault(tuple(t), []).append(p)
        on = "; ".join(f"{', '.join(t)} on {', '.join(ps)}" for t, ps in by_t.items())
        est = f"; estimator {d['estimator']}" if d["estimator"] else ""
        return f"tracks {on}; " + ("lateral" if d["lateral"] else "longitudinal only") + est
    if section == "estimators":
        af = "" if d["airframes"] == "any" else f"; airframe {', '.join(d['airframes'])}"
        return f"sensor presets: {', '.join(d['sensors'])}{af}"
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
    p = sub.add_parser("recover", help="recover a log whose run was killed (no footer)",
                       description="Rebuild a readable log from one whose run was killed "
                       "(SIGKILL, power loss): everything up to its last complete chunk. A "
                       "file that is not MCAP is refused and nothing is written.")
    p.add_argument("log", type=Path, help="the torn .mcap log")
    p.add_argument("--out", type=Path, help="where to write (default: <log>.recovered.mcap)")
    p.set_defaults(func=cmd_recover)


def cmd_recover(a: argparse.Namespace) -> int:
    from harness.log import log_problem, recover
    from harness.outputs import check_file

    why = log_problem(a.log)
    if why is not None and not why.startswith("is an incomplete MCAP log"):
        raise UserError(f"log {str(a.log)!r} {why}")
    out = check_file(a.out or a.log.with_suffix(".recovered.mcap"), "recovered log", ".mcap")
    rep = recover(a.log, out)  # reads all it keeps first; writes (and makes folders) only then
    print(f"recovered: {out}  ({rep})")
    return 0


# --------------------------------------------------------------------------- passthrough

#: Subcommands whose own parser lives in their module: ``viper <words> ARGS`` calls
#: ``module:main(ARGS)``. Dispatched before argparse, which cannot hand options on untouched.
PASSTHROUGH: dict[tuple[str, ...], tuple[str, str]] = {
    ("surrogate", "train"): ("surrogates.train:main",
                             "train the NN surrogates with torch (needs the train extra)"),
    ("fidelity",): ("harness.studies.fidelity:main",
                    "surrogate and model fidelity against JSBSim; exits 1 on a missed target"),
}

#: The pip extra that brings a package a command may need.
EXTRAS = {"torch": "train"}


def _call(target: str, argv: list[str]) -> int:
    import importlib

    module, func = target.split(":")
    try:
        main_ = getattr(importlib.import_module(module), func)
        with _one_line_usage_errors():
            return int(main_(argv) or 0)
    except ModuleNotFoundError as e:
        if e.name is None or e.name.split(".")[0] not in EXTRAS:
            raise
        extra = EXTRAS[e.name.split(".")[0]]
        raise UserError(f"this command needs {e.name}, which is not installed; install the "
                        f"{extra!r} extra: pip install -e '.[{extra}]'") from None


@contextlib.contextmanager
def _one_line_usage_errors() -> Iterator[None]:
    """A passthrough module builds a plain argparse parser; while it runs, its usage errors are
    the one line of :class:`_Parser` too, not argparse's usage block."""
    original = argparse.ArgumentParser.error
    argparse.ArgumentParser.error = _Parser.error  # type: ignore[method-assign]
    try:
        yield
    finally:
        argparse.ArgumentParser.error = original  # type: ignore[method-assign]


def _add_surrogates(sub: argparse._SubParsersAction) -> None:
    """Listed for --help only; ``main`` dispatches them (see PASSTHROUGH)."""
    s = sub.add_parser("surrogate", help="NN surrogates of the aero tables: `surrogate train`")
    train_help = PASSTHROUGH[("surrogate", "train")][1]
    s.add_subparsers(metavar="train").add_parser("train", help=train_help)
    s.set_defaults(func=_missing_subcommand(s, ("train",)))
    sub.add_parser("fidelity", help=PASSTHROUGH[("fidelity",)][1])


def _missing_subcommand(p: argparse.ArgumentParser, allowed: Sequence[str]
                        ) -> Callable[[argparse.Namespace], int]:
    def refuse(_a: argparse.Namespace) -> int:
        raise UserError(f"{p.prog} needs a subcommand; allowed: {', '.join(allowed)}")

    return refuse


# --------------------------------------------------------------------------- analyze


def _add_analyze(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="the CasADi model at a trim: ranks per sensor preset, "
                       "modes and MIL-F-8785C levels (dissertation 5.3-5.4, appendix)")
    p.add_argument("--vt", type=_positive, default=500.0, help="trim true airspeed, ft/s")
    p.add_argument("--alt", type=_finite, default=20000.0, help="trim altitude, ft (the "
                   "dissertation's chapter 5 condition)")
    p.add_argument("--surrogate", action="store_true", help="aero from the NN surrogate "
                   "(default: JSBSim's tables)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_analyze)


def _level_text(level: int) -> str:
    """MIL-F-8785C defines levels 1-3; analysis reports 4 for a mode that meets none."""
    return f"level {level}" if level in (1, 2, 3) else "worse than level 3"


def cmd_analyze(a: argparse.Namespace) -> int:
    from aircraft import aero, analysis, model

    tables = None
    if a.surrogate:
        from surrogates import export

        tables = export.surrogate_tables_function(aero.parse_aero(), export.load())
    f16 = model.build_model(tables_fn=tables)
    t = model.trim(f16, a.vt, a.alt)
    if not (t.residual < 1e-6 and 0.0 <= t.u[0] <= 1.0):
        raise UserError(f"the CasADi F-16 has no straight-and-level trim at --vt {a.vt:g} ft/s, "
                        f"--alt {a.alt:g} ft (residual {t.residual:.3g}, throttle "
                        f"{t.u[0]:.3g}); allowed: a condition inside the envelope, e.g. the "
                        "defaults")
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
                             "zeta": m.zeta, "tau_s": m.tau_s,
                             "level": m.level if m.level in (1, 2, 3) else None,
                             "level_text": _level_text(m.level), "criteria": m.criteria})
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
              f"{m['level_text']} ({m['criteria']})")
    return 0


# --------------------------------------------------------------------------- studies, main


def _add_studies(sub: argparse._SubParsersAction) -> None:
    """``viper <study> ...``: each registered study adds its own subcommand."""
    from harness import registry

    for name in registry.names("study"):
        registry.load("study", name)(sub)


def _check_study_out(args: argparse.Namespace) -> None:
    """A study's ``--out`` is a folder: refuse one that cannot be, before the study's work."""
    from harness import registry
    from harness.outputs import check_folder

    if args.command in registry.names("study") and getattr(args, "out", None) is not None:
        check_folder(args.out, f"{args.command} --out folder")


SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_run, _add_serve, _add_export_fmu, _add_replay, _add_metrics, _add_plot, _add_trim,
    _add_list, _add_recover, _add_studies, _add_analyze, _add_surrogates,
]


class _Version(argparse.Action):
    """``--version``: the package version and the git commit (looked up only when asked)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 **kw: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser: argparse.ArgumentParser, *_args: Any) -> NoReturn:
        print(version_text())
        parser.exit(0)


def version_text() -> str:
    """``viper 0.1.0 (git 1f43f04, modified)``: the version and the commit, where known."""
    from harness.log import versions

    v = versions()
    commit = v.get("git_commit", "unknown")
    git = "" if commit == "unknown" else f" (git {commit[:12]}" + (
        ", modified" if v.get("git_dirty") == "yes" else "") + ")"
    return f"viper {v['viper']}{git}"


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="viper", description="F-16 co-simulation: JSBSim truth plant, MPC "
                "controllers, MCAP logs, Rerun views", epilog=EXIT_CODES)
    p.add_argument("--version", action=_Version, help="print the version and git commit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from aircraft.plant import TrimError

    # Piped into `head`: end quietly, as a Unix tool does, rather than a BrokenPipe traceback.
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and not argv[0].startswith("-") else ""
    prog = f"viper {command}".strip()
    try:
        for words, (target, _) in PASSTHROUGH.items():
            if tuple(argv[: len(words)]) == words:
                return _call(target, argv[len(words):])
        if argv and argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version"):
            raise UserError(f"unknown option {argv[0]!r} before the command; allowed: --help, "
                            "--version, or a command (viper --help lists them)")
        args = parser().parse_args(argv)
        _check_study_out(args)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted (Ctrl-C)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (UserError, ValueError, TrimError) as e:
        print(f"{prog}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as e:  # a path the checks above did not foresee (a full disk, a race)
        where = f" {e.filename!r}" if e.filename else ""
        print(f"{prog}: error: cannot use{where}: {e.strerror or _one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:
        if os.environ.get("VIPER_TRACEBACK"):
            raise
        print(f"{prog}: internal error: {type(e).__name__}: {_one_line(e)} (a bug in viper; "
              "VIPER_TRACEBACK=1 shows where)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
