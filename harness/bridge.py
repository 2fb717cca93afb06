"""The bridge: owns time, steps the plant at a fixed rate and the controller every k-th step.

One run, in order, every plant step ``i`` (t = i * dt):

1. if ``i % k == 0``: sensors sample the truth, the estimator updates, the controller
   computes (the bridge times both calls on the wall clock, so compute figures never rest on
   a controller's own account); its command is held (zero-order hold) from now, or from the
   next control step when a one-period computation delay is modelled;
2. the faults give the limits in force; the plant advances one step with the held command;
3. every record goes to every sink (the MCAP log always; Rerun when asked).

Lockstep by default: simulated time waits for the controller. ``realtime=True`` paces the
loop to the wall clock and counts the control steps that missed their deadline.
``deadline_ms`` gives a controller outside the process (an FMU, a remote peer:
:mod:`controllers.external`) a wall-clock budget per step: a late answer holds the last
command and is logged (``deadline_miss``), so the plant never waits longer than that.

Whatever ends the run (its end, a diverged plant, a NaN command, a solver exception,
Ctrl-C) the sinks are closed with an outcome, so the log is always finalised and readable.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Protocol

import numpy as np

from aircraft.plant import PlantDiverged, PlantState, SurfaceLimits, Wind
from aircraft.states import DEG, N_U, STATE_NAMES
from core.interfaces import ControlInput, ControllerContext, Diagnostics
from core.options import Options
from core.reference import Maneuver, ReferenceSchedule
from harness import faults, maneuvers, registry
from harness.progress import bar
from harness.topics import CONTROL, EVENTS, PLANT, WALL_CLOCK


class Sink(Protocol):
    """Receives every record of a run: the MCAP log, the Rerun stream."""

    def write(self, topic: str, t_s: float, msg: dict) -> None: ...

    def close(self, outcome: dict) -> None: ...


@dataclass
class RunConfig:
    """Everything that defines a run. Times in s, speeds in ft/s, altitudes in ft."""

    maneuver: str = "pullup"
    controller: str = registry.DEFAULT_CONTROLLER
    plant: str = "jsbsim"
    duration_s: float | None = None  # None: the maneuver's own
    vt_fps: float | None = None  # None: the maneuver's trim condition
    alt_ft: float | None = None
    target_deg: float | None = None  # overrides the maneuver's alpha target
    seed: int = 0
    fault: str | None = None
    sensors: str = "full"
    estimator: str | None = None  # None: the controller's, else the sensor preset's
    plant_rate_hz: float = 100.0
    control_period_s: float = 0.02
    realtime: bool = False
    delay_periods: int = 0  # 0, or 1 for a one-period computation delay
    #: wall-clock budget of a controller outside the process per step, ms (None: it is
    #: waited for, up to its own timeout); a late answer holds the last command
    deadline_ms: float | None = None
    wind: Wind = field(default_factory=Wind)
    #: a constant body-axis moment (roll, pitch, yaw; lbf ft) the plant adds from t = 0, which
    #: no controller models (offset-free tests); plants that cannot apply it refuse it
    moment_disturbance_lbsft: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: a start away from the trim: state name with its unit -> offset, e.g. {"alpha_deg": 2,
    #: "q_dps": 5, "vt_fps": -20} (the Lyapunov check of section 5.8); plants that cannot
    #: start elsewhere refuse it
    initial_offset: dict = field(default_factory=dict)
    controller_options: dict = field(default_factory=dict)
    estimator_options: dict = field(default_factory=dict)
    out: Path | None = None  # None: logs/<maneuver>-<controller>-<time>.mcap


@dataclass
class RunResult:
    log_path: Path
    status: str  # "ok" or "aborted"
    reason: str
    plant_steps: int
    control_steps: int
    deadline_misses: int
    wall_s: float


#: The unit suffixes an initial offset's keys may carry, and the factor to internal units.
_OFFSET_UNITS = {"deg": DEG, "dps": DEG, "fps": 1.0}


def initial_offset(spec: dict) -> np.ndarray | None:
    """{"alpha_deg": 2, ...} as a state offset in internal units (None when empty)."""
    if not spec:
        return None
    dx = np.zeros(len(STATE_NAMES))
    for key, v in spec.items():
        name, _, unit = str(key).rpartition("_")
        if name not in STATE_NAMES or unit not in _OFFSET_UNITS:
            raise ValueError(f"initial offset key {key!r}; allowed: a state name with its unit, "
                             "e.g. alpha_deg, q_dps, vt_fps")
        if not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"initial offset {key} = {v!r}; allowed: a finite number")
        dx[STATE_NAMES.index(name)] = float(v) * _OFFSET_UNITS[unit]
    return dx


def steps_per_period(plant_rate_hz: float, control_period_s: float) -> int:
    """k such that the controller runs every k plant steps; refuses a non-integer k."""
    if not (plant_rate_hz > 0 and math.isfinite(plant_rate_hz)):
        raise ValueError(f"plant rate {plant_rate_hz} Hz must be a positive number")
    if plant_rate_hz < 100:
        raise ValueError(f"plant rate {plant_rate_hz} Hz is too slow; allowed: >= 100 Hz")
    if not (control_period_s > 0 and math.isfinite(control_period_s)):
        raise ValueError(f"control period {control_period_s} s must be a positive number")
    k = control_period_s * plant_rate_hz
    if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
        dt = 1.0 / plant_rate_hz
        raise ValueError(
            f"control period {control_period_s} s is not a whole number of plant steps of "
            f"{dt:g} s (plant rate {plant_rate_hz} Hz: {k:g} steps); allowed: multiples of "
            f"{dt:g} s"
        )
    return round(k)


def default_log_path(cfg: RunConfig) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    return Path("logs") / f"{Path(cfg.maneuver).stem}-{cfg.controller}-{cfg.plant}-{stamp}.mcap"


def plant_record(s: PlantState, u_cmd: np.ndarray, lim: SurfaceLimits) -> dict:
    return {
        "t_s": s.t_s, "x": s.x.tolist(), "north_ft": s.north_ft, "east_ft": s.east_ft,
        "surfaces": s.surfaces.tolist(), "u_cmd": u_cmd.tolist(),
        "limits_lower": lim.lower.tolist(), "limits_upper": lim.upper.tolist(),
        "wind_ned_fps": s.wind_ned_fps.tolist(),
    }


def control_record(inp: ControlInput, meas_x: np.ndarray, u: np.ndarray, d: Diagnostics,
                   ed: Diagnostics, controller_s: float, estimator_s: float) -> dict:
    """The /control record: what the controller saw and commanded, its diagnostics ``d``, the
    estimator's ``ed``, and every wall-clock time of the step under one key
    (:data:`harness.topics.WALL_CLOCK`): the two calls as the bridge measured them, then each
    component's own account by part."""
    wall = {"controller": controller_s, "estimator": estimator_s}
    for k, v in d.timing_s.items():
        wall["controller." + k] = v
    for k, v in ed.timing_s.items():
        wall["estimator." + k] = v
    # NaN (not measured) stays NaN here: the log writes it as JSON null, Rerun as a gap.
    return {
        "t_s": inp.t_s, "meas_x": meas_x.tolist(), "meas_surfaces": inp.surfaces.tolist(),
        "x_hat": inp.x_hat.tolist(), "ref": inp.ref, "u_cmd": u.tolist(),
        WALL_CLOCK: wall, "iterations": d.iterations, "status": d.status,
        "cost": None if d.cost != d.cost else d.cost, "extra": d.extra,
        "estimator_status": ed.status, "estimator_extra": ed.extra,
    }


class _Sinks:
    """Fans each record out to every sink."""

    def __init__(self, sinks: Sequence[Sink]) -> None:
        self.sinks = list(sinks)

    def write(self, topic: str, t_s: float, msg: dict) -> None:
        for s in self.sinks:
            s.write(topic, t_s, msg)

    def event(self, t_s: float, kind: str, text: str, fields: dict | None = None) -> None:
        """An event; ``fields``: values beside the text, named in the log's events schema
        (a deadline miss's step, held_steps, lateness_s: :class:`Diagnostics` ``events``)."""
        self.write(EVENTS, t_s, {**(fields or {}), "t_s": t_s, "kind": kind, "text": text})

    def close(self, outcome: dict) -> None:
        errors = []
        for s in self.sinks:
            try:
                s.close(outcome)
            except Exception as e:  # one failing sink must not keep the log from closing
                errors.append(e)
        if errors:
            raise errors[0]


def _config_meta(cfg: RunConfig, k: int, trim_x: np.ndarray, trim_u: np.ndarray,
                 estimator: str, airframe: str) -> dict:
    meta = {key: (str(v) if isinstance(v, Path) else v) for key, v in asdict(cfg).items()}
    meta.update(steps_per_control=k, trim_x=trim_x.tolist(), trim_u=trim_u.tolist(),
                start_utc=datetime.now(UTC).isoformat(timespec="seconds"),
                estimator_used=estimator, airframe=airframe)
    return meta


def maneuver_meta(man: Maneuver, schedule: ReferenceSchedule, vt_fps: float,
                  alt_ft: float, duration_s: float) -> dict:
    """The maneuver as flown (the log's "maneuver" metadata): its references resolved with
    the trim, in the code's units (rad, ft/s, ft), and its success criteria."""
    return {"name": man.name, "description": man.description, "source": man.source,
            "duration_s": duration_s, "vt_fps": vt_fps, "alt_ft": alt_ft,
            "references": schedule.breakpoints(), "criteria": dict(man.criteria)}


@dataclass(frozen=True)
class Checked:
    """What :func:`check_config` found: the maneuver as it will be flown (retargeted), the
    estimator the run gets, the controller's and the estimator's options (checked), the
    resolved numbers, the fault schedule (fresh: it has state)."""

    maneuver: Maneuver
    estimator: str
    controller_options: Options
    estimator_options: Options
    steps_per_control: int
    duration_s: float
    vt_fps: float
    alt_ft: float
    fault: faults.FaultSchedule | None


def check_config(cfg: RunConfig) -> Checked:
    """Everything :func:`run` checks before it builds anything (no plant, no trim): every name
    is registered, the numbers are allowed, the maneuver and fault files load, the retarget is
    within the plant's tables, and the maneuver, controller, plant, sensors and estimator fit
    (:func:`harness.registry.check`), the controller's and the estimator's options are
    theirs (:func:`harness.registry.options`), a deadline is given only to a controller
    outside the process, and that controller's own check passes with its options
    (:func:`harness.registry.precheck`: an FMU's variables). Raises ``ValueError`` naming
    the bad value.
    """
    for kind, name in (("plant", cfg.plant), ("controller", cfg.controller),
                       ("sensors", cfg.sensors), ("estimator", cfg.estimator)):
        if name is not None:
            registry.get(kind, name)  # an unknown name fails here, first
    k = steps_per_period(cfg.plant_rate_hz, cfg.control_period_s)
    if cfg.delay_periods not in (0, 1):
        raise ValueError(f"delay_periods = {cfg.delay_periods}; allowed: 0 or 1")
    man = maneuvers.load(cfg.maneuver)
    if cfg.target_deg is not None:
        if "alpha" not in man.references:
            raise ValueError(f"maneuver {man.name!r} has no alpha reference to retarget")
        lo, hi = registry.plant_info(cfg.plant).alpha_range_deg or (-math.inf, math.inf)
        if not lo <= cfg.target_deg <= hi:
            raise ValueError(f"alpha target {cfg.target_deg} deg is outside the aerodynamic "
                             f"tables; allowed: {lo:g}..{hi:g} deg")
        man = man.with_target("alpha", cfg.target_deg * DEG)
    est = registry.check(man, cfg.controller, cfg.plant, cfg.sensors, cfg.estimator)
    info = registry.plant_info(cfg.plant)
    copts = registry.options("controller", cfg.controller, cfg.controller_options,
                             info.airframe)
    eopts = registry.options("estimator", est, cfg.estimator_options, info.airframe)
    copts = registry.pair(cfg.controller, copts, est, eopts, cfg.sensors)
    if cfg.deadline_ms is not None:
        if not (isinstance(cfg.deadline_ms, int | float) and 0 < cfg.deadline_ms <= 60_000):
            raise ValueError(f"deadline {cfg.deadline_ms!r} ms; allowed: 0 < ms <= 60000")
        if not registry.get("controller", cfg.controller).external:
            outside = [n for n in registry.names("controller")
                       if registry.get("controller", n).external]
            raise ValueError(f"a deadline is for controllers outside this process "
                             f"({', '.join(outside)}); {cfg.controller!r} runs in it and "
                             "cannot be preempted")
    registry.precheck(cfg.controller, copts, man, info)
    duration = man.duration_s if cfg.duration_s is None else cfg.duration_s
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration {duration} s must be a positive number")
    vt = man.vt_fps if cfg.vt_fps is None else cfg.vt_fps
    alt = man.alt_ft if cfg.alt_ft is None else cfg.alt_ft
    fault = faults.load(cfg.fault) if cfg.fault else None
    return Checked(man, est, copts, eopts, k, duration, vt, alt, fault)


def _close_controller(controller: object, status: str, reason: str) -> list[tuple]:
    """End an external controller's session (BYE, fmi2Terminate); the events it still has
    (an answer owed past a deadline and never given). In-process controllers have nothing."""
    close = getattr(controller, "close", None)
    return close({"status": status, "reason": reason}) if callable(close) else []


def run(cfg: RunConfig, extra_sinks: Sequence[Sink] = (), progress: bool = False) -> RunResult:
    """Fly one run; always returns with the log finalised (see the module docstring).

    Configuration errors (unknown names, bad numbers, a combination that cannot fly: see
    :func:`check_config`, a failed trim) raise ``ValueError`` or ``TrimError`` before anything
    is written. Once the log is open nothing escapes but ``KeyboardInterrupt``, re-raised after
    the log is closed.
    """
    checked = check_config(cfg)
    man, est, k = checked.maneuver, checked.estimator, checked.steps_per_control
    duration, vt, alt, fault = checked.duration_s, checked.vt_fps, checked.alt_ft, checked.fault
    dt = 1.0 / cfg.plant_rate_hz
    sensors = registry.build("sensors", cfg.sensors, seed=cfg.seed)

    plant = registry.build("plant", cfg.plant, dt_s=dt)
    trim = plant.trim(vt, alt)
    schedule = ReferenceSchedule(man, trim.x)
    ctx = ControllerContext(plant.info, trim, cfg.control_period_s, schedule, man, sensors.preset,
                            checked.controller_options)
    estimator = registry.build("estimator", est, replace(ctx, options=checked.estimator_options))

    x_offset = initial_offset(cfg.initial_offset)
    # a plant refuses what it cannot apply (a moment disturbance on a linear model), or cannot
    # even start from (a wind of 1e30 ft/s), here, before the log exists: that is a
    # configuration error, not an aborted run
    try:
        state = plant.reset(trim, cfg.wind, cfg.seed, tuple(cfg.moment_disturbance_lbsft),
                            x_offset)
    except PlantDiverged as e:
        w = cfg.wind
        given = [f"{name} {list(v)}" for name, v in (
            ("wind", w.steady_ned_fps), ("gust", (*w.gust_ned_fps, w.gust_start_s,
                                                  w.gust_duration_s)),
            ("moment disturbance", cfg.moment_disturbance_lbsft)) if any(v)]
        raise ValueError(f"the plant cannot start with {', '.join(given) or 'this trim'}: "
                         f"{e}") from None
    # built last: a controller outside the process holds a connection from here on, which
    # the loop's ``finally`` closes
    controller = registry.build("controller", cfg.controller, ctx)

    from harness.log import RunLog, versions
    from harness.outputs import make_parents

    path = make_parents(Path(cfg.out) if cfg.out else default_log_path(cfg), "log", ".mcap")
    log = RunLog(path, _config_meta(cfg, k, trim.x, trim.u, est, plant.info.airframe), versions(),
                 metadata={"maneuver": maneuver_meta(man, schedule, vt, alt, duration)})
    sinks = _Sinks([log, *extra_sinks])

    n_steps = round(duration / dt)
    u_hold = trim.u.copy()
    u_next = trim.u.copy()  # the command computed but not yet applied (delay_periods = 1)
    lim = SurfaceLimits()
    status, reason, i, n_ctrl, misses = "ok", "completed", 0, 0, 0
    wall0 = time.perf_counter()
    # The loop below is the hot path (one pass per plant step): names are bound locally and
    # the single-sink case writes straight to the log.
    write = sinks.sinks[0].write if len(sinks.sinks) == 1 else sinks.write
    realtime, delayed, period = cfg.realtime, bool(cfg.delay_periods), cfg.control_period_s
    budget_s = None if cfg.deadline_ms is None else cfg.deadline_ms * 1e-3
    clock = time.perf_counter
    # plant steps flown, on stderr when it is a terminal (harness.progress)
    shown = bar(n_steps, f"{man.name} with {cfg.controller}", unit="step") if progress else None
    try:
        sinks.event(0.0, "run_start", f"{man.name} with {cfg.controller} on {cfg.plant}, "
                    f"trim Vt {vt:g} ft/s, h {alt:g} ft, seed {cfg.seed}")
        write(PLANT, 0.0, plant_record(state, u_hold, lim))
        for i in range(n_steps):
            t = i * dt
            if i % k == 0:
                c0 = clock()
                meas = sensors.measure(state)
                e0 = clock()
                x_hat, dist, ediag = estimator.step(meas, u_hold)
                e1 = clock()
                inp = ControlInput(t, x_hat, meas.surfaces, schedule.at(t), u_hold.copy(),
                                   lim, dist)
                c1 = clock()
                if budget_s is None:
                    u_new, diag = controller.step(inp)
                else:  # an external controller: its answer, or None when it is late
                    u_new, diag = controller.step_within(inp, budget_s)
                    if u_new is None:
                        u_new, misses = (u_next if delayed else u_hold), misses + 1
                c2 = clock()
                u_new = np.array(u_new, float)  # a copy: the controller may reuse its array
                if u_new.shape != (N_U,) or not math.isfinite(sum(u_new.tolist())):
                    raise FloatingPointError(f"controller {cfg.controller} returned command "
                                             f"{u_new!r} at t = {t:.3f} s")
                if delayed:
                    u_hold, u_next = u_next, u_new
                else:
                    u_hold = u_new
                write(CONTROL, t, control_record(inp, meas.x, u_new, diag, ediag, c2 - c1,
                                                 e1 - e0))
                for kind, text, *fields in ediag.events:
                    sinks.event(t, kind, text, *fields)
                for kind, text, *fields in diag.events:
                    sinks.event(t, kind, text, *fields)
                n_ctrl += 1
                if realtime and budget_s is None:
                    misses += (clock() - c0) > period
            if fault is not None:
                lim = fault.limits(t, state.surfaces)
                for kind, text in fault.transitions(t):
                    sinks.event(t, kind, text)
            state = plant.step(u_hold, lim)
            write(PLANT, state.t_s, plant_record(state, u_hold, lim))
            if realtime:
                lag = (wall0 + (i + 1) * dt) - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
            if shown is not None and i % 100 == 99:
                shown.update(100)
        i = n_steps
    except KeyboardInterrupt:
        status, reason = "aborted", f"interrupted (Ctrl-C) at t = {i * dt:.3f} s"
        raise
    except (PlantDiverged, FloatingPointError, ArithmeticError) as e:
        status, reason = "aborted", f"{type(e).__name__}: {e}"
    except Exception as e:  # a controller or solver failing must still leave its log
        status, reason = "aborted", f"{type(e).__name__} at t = {i * dt:.3f} s: {e}"
    finally:
        if shown is not None:
            shown.close()
        t_end = i * dt
        for kind, text, *fields in _close_controller(controller, status, reason):
            sinks.event(t_end, kind, text, *fields)
        if status != "ok":
            sinks.event(t_end, "run_aborted", reason)
        else:
            sinks.event(t_end, "run_end", f"completed {n_steps} plant steps")
        outcome = {"status": status, "reason": reason, "plant_steps": i,
                   "control_steps": n_ctrl, "deadline_misses": misses,
                   "wall_s": time.perf_counter() - wall0}
        sinks.close(outcome)
    return RunResult(path, status, reason, i, n_ctrl, misses, time.perf_counter() - wall0)
