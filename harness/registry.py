"""The one registry: every plant, controller, estimator, sensor preset, sink and study by name.

One :class:`Entry` per thing: its kind and name, a one-line description, where its code is
(``"module:callable"``, imported only when used, so naming one controller never imports the
solvers of another) and what it fits. Everything that takes a name (the bridge, the command
line, ``viper list``) looks it up here, and :func:`check` asks the entries, before anything is
built or trimmed, whether a run's maneuver, controller, plant, sensors and estimator fit.

What fits is said in the plants' own terms: a plant describes itself
(:class:`aircraft.plant.PlantInfo`: the airframe it flies, the states it models); a
controller names, per airframe it has a design model for, the reference signals it tracks
there. A maneuver *steers* the signals whose reference moves (:attr:`Maneuver.steered`); one
held constant (the pull-up's beta = phi = 0) is left to the trim by a controller that does
not track it.

Adding a controller or an estimator is its module(s) plus its entry below; nothing else in the
repository names it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from aircraft.plant import LATERAL_STATES, PlantInfo
from aircraft.states import STATE_NAMES
from controllers.reference import Maneuver

#: Kinds of entry, and how a message names each.
KINDS = {"plant": "plant", "controller": "controller", "estimator": "estimator",
         "sensors": "sensor preset", "sink": "sink", "study": "study"}
#: In a controller's ``tracks``: designs for any airframe (tracking nothing, e.g. ``hold``).
ANY = "*"
_LATERAL = frozenset(STATE_NAMES[s] for s in LATERAL_STATES)


@dataclass(frozen=True)
class Entry:
    """One registered thing. Only the fields of its kind are set.

    ``target`` is called with the entry's ``kwargs`` bound: a plant class (``dt_s=``), a
    controller or estimator factory (a :class:`controllers.base.ControllerContext`), the
    sensors class (``seed=``), a sink class, a study's ``add_subcommand(subparsers)``.
    """

    kind: str
    name: str
    description: str
    target: str
    #: controller: airframe -> the reference signals it tracks on it (``ANY``: every airframe)
    tracks: Mapping[str, tuple[str, ...]] = field(default_factory=dict, hash=False)
    lateral: bool = False  # controller: commands aileron and rudder
    estimators: tuple[str, ...] = ()  # controller: estimators it works with (empty: any)
    sensors: tuple[str, ...] = ()  # estimator: sensor presets it works with
    estimator: str = ""  # sensor preset: the estimator a run gets unless it names one
    #: controller: runs outside this process (an FMU, a remote peer); what it tracks is its
    #: own business (checked by ``precheck`` or at its handshake), and it may have a deadline
    external: bool = False
    #: controller: ``"module:callable"`` called as ``f(options, maneuver, plant_info)`` before
    #: anything is built or trimmed; raises ``ValueError`` naming what does not fit
    precheck: str = ""
    kwargs: Mapping[str, Any] = field(default_factory=dict, hash=False)


_F16 = "f16-6dof"  # the JSBSim F-16 (aircraft.plant.PlantInfo.airframe)
_F16_LONG = "f16-longitudinal"  # the dissertation's linear longitudinal model (2.4.1.1)
_PITCH = "pitch"  # the 3-state pitch model (4.7)

ENTRIES: dict[tuple[str, str], Entry] = {(e.kind, e.name): e for e in (
    # ------------------------------------------------------------------------------- plants
    Entry("plant", "jsbsim", "the JSBSim F-16 with direct actuators (truth plant)",
          "aircraft.jsbsim_plant:JSBSimPlant"),
    Entry("plant", "linear", "the dissertation's F-16 longitudinal model at 500 ft/s, 15000 ft "
          "(2.4.1.1)", "aircraft.linear_plant:LinearPlant"),
    Entry("plant", "pitch", "the 3-state pitch model (4.7) of chapter 4, 5000 m, 128.2 m/s",
          "aircraft.pitch_plant:PitchPlant"),
    # -------------------------------------------------------------------------- controllers
    Entry("controller", "hold", "holds the trim command (a do-nothing controller, for "
          "benchmarks)", "controllers.hold:make", tracks={ANY: ()}),
    Entry("controller", "lqr", "LQR with integral action on the plant linearised about trim, "
          "gain-scheduled", "controllers.lqr:make",
          tracks={_F16: ("alpha", "beta", "phi", "vt")}, lateral=True),
    Entry("controller", "lmpc", "linear MPC with integral action (dissertation 1.5.1, 3.3), "
          "DAQP", "controllers.lmpc:make",
          tracks={_F16: ("alpha",), _F16_LONG: ("alpha",), _PITCH: ("theta",)}),
    Entry("controller", "lmpc-fd", "linear MPC with time-varying fault detection and "
          "reconfiguration (ch. 3)", "controllers.lmpc:make",
          tracks={_F16: ("alpha",), _F16_LONG: ("alpha",)}, kwargs={"fd": True}),
    Entry("controller", "blocking", "move-blocking linear MPC (ch. 4): strategy "
          "none|fixed|moving|lqr", "controllers.blocking:make",
          tracks={_F16: ("alpha",), _F16_LONG: ("alpha",), _PITCH: ("theta",)}),
    Entry("controller", "nmpc", "offset-free nonlinear MPC (ch. 5) by real-time iteration, "
          "NN-surrogate aero, HPIPM or condensed DAQP", "controllers.nmpc:make",
          tracks={_F16: ("alpha", "beta", "phi")}, lateral=True),
    Entry("controller", "smpc", "offset-free scenario (multi-stage) NMPC (ch. 6): surface "
          "effectiveness and aero error scenarios, one QP for the tree", "controllers.nmpc:make",
          tracks={_F16: ("alpha", "beta", "phi")}, lateral=True, kwargs={"smpc": True}),
    Entry("controller", "smpc-fd", "the scenario NMPC with the surface limits found by the "
          "chapter-3 fault detector (ch. 6.5)", "controllers.nmpc:make",
          tracks={_F16: ("alpha", "beta", "phi")}, lateral=True,
          kwargs={"smpc": True, "fd": True}),
    Entry("controller", "remote", "a controller in another process, any language, over the "
          "lockstep socket (options address, timeout_s; docs/wire-protocol.md)",
          "controllers.remote:make", tracks={ANY: ()}, lateral=True, external=True,
          precheck="controllers.remote:precheck"),
    Entry("controller", "fmu", "an FMI 2.0 co-simulation FMU as the controller, through fmpy "
          "(option path; its variables named by the convention of controllers/fmu.py)",
          "controllers.fmu:make", tracks={ANY: ()}, lateral=True, external=True,
          precheck="controllers.fmu:precheck"),
    Entry("controller", "replay", "replays a command time series open loop on the F-16 "
          "(options t_s, u, start_s; viper bound flies its optimum with it)",
          "controllers.replay:make", tracks={_F16: ()}, lateral=True),
    # --------------------------------------------------------------------------- estimators
    Entry("estimator", "passthrough", "the measurement is the estimate (needs every state "
          "measured)", "controllers.estimators:make", sensors=("full", "truth")),
    Entry("estimator", "ukf", "unscented Kalman filter on the CasADi F-16 with disturbance "
          "states (ch. 5)", "controllers.ukf:make", sensors=("full", "alpha-psi", "truth")),
    # ----------------------------------------------------------------------- sensor presets
    Entry("sensors", "full", "air data, gyros, attitude, altitude, engine, surfaces; noisy",
          "aircraft.sensors:Sensors", estimator="passthrough", kwargs={"preset_name": "full"}),
    Entry("sensors", "alpha-psi", "alpha and psi only (dissertation 5.3), surfaces",
          "aircraft.sensors:Sensors", estimator="ukf", kwargs={"preset_name": "alpha-psi"}),
    Entry("sensors", "truth", "every state, no noise", "aircraft.sensors:Sensors",
          estimator="passthrough", kwargs={"preset_name": "truth"}),
    # -------------------------------------------------------------------------------- sinks
    Entry("sink", "mcap", "the run's log: every record in one MCAP file (always written)",
          "harness.log:RunLog"),
    Entry("sink", "rerun", "live 3D and time-series view (viper run --rerun...; viper replay)",
          "harness.rerun_view:RerunSink"),
    # ------------------------------------------------------------------------------ studies
    Entry("study", "lmpc", "chapters 2-3: LMPC and LMPC+FD on the linear model, on JSBSim; "
          "fault detection (viper lmpc)", "harness.studies.lmpc:add_subcommand"),
    Entry("study", "nmpc", "chapter 5 on JSBSim: the NMPC's flights beside the dissertation's, "
          "the Lyapunov check of 5.8 (viper nmpc)", "harness.studies.nmpc:add_subcommand"),
    Entry("study", "compare", "Table 7.1 on JSBSim: every controller, maneuver and fault "
          "(viper compare)", "harness.studies.compare:add_subcommand"),
    Entry("study", "blocking", "chapter 4: move blocking beside section 4.4, e_th sweeps, MIMO "
          "(viper blocking)", "harness.studies.blocking:add_subcommand"),
    Entry("study", "bound", "the physical limit: least-time pull-up and Herbst reversal under "
          "the plant's actuators, replayed on JSBSim (viper bound)",
          "harness.studies.bound:add_subcommand"),
    Entry("study", "campaign", "many runs from a spec (grids, seeded draws) on a local pool or "
          "Ray, resumable, with a report (viper campaign)",
          "harness.campaign.command:add_subcommand"),
)}


# ------------------------------------------------------------------------------------ lookup
def names(kind: str) -> list[str]:
    """The registered names of a kind, in registry order."""
    return [n for k, n in ENTRIES if k == kind]


def get(kind: str, name: str) -> Entry:
    """The entry, or ``ValueError`` naming the bad name and the allowed ones."""
    try:
        return ENTRIES[(kind, name)]
    except KeyError:
        raise ValueError(f"unknown {KINDS[kind]} {name!r}; allowed: "
                         f"{', '.join(names(kind))}") from None


def load(kind: str, name: str) -> Callable:
    """The entry's target, imported now, with the entry's ``kwargs`` bound."""
    e = get(kind, name)
    module, attr = e.target.split(":")
    try:
        target = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"{KINDS[kind]} {name!r} is not available in this build: {exc}"
                         ) from None
    if not e.kwargs:
        return target
    return lambda *args, **kw: target(*args, **{**e.kwargs, **kw})


def build(kind: str, name: str, *args: Any, **kwargs: Any) -> Any:
    """``load(kind, name)(*args, **kwargs)``: a plant, controller, estimator, sensors..."""
    return load(kind, name)(*args, **kwargs)


def plant_info(name: str) -> PlantInfo:
    """What a registered plant flies (its class's ``info``; the class is imported, not built)."""
    return load("plant", name).info


def default_estimator(sensors: str) -> str:
    return get("sensors", sensors).estimator


# ------------------------------------------------------------------------------ what fits
def _misfit(man: Maneuver, controller: Entry, plant: str, info: PlantInfo) -> str | None:
    """Why ``controller`` on ``plant`` cannot fly ``man`` (a phrase), or None if it can."""
    steered = man.steered
    unmodelled = [s for s in steered if s not in info.state_names]
    if unmodelled:
        why = " (it has no lateral axis)" if _LATERAL & set(unmodelled) else ""
        return (f"plant {plant!r} does not model {', '.join(unmodelled)}{why}, which "
                f"{man.name} steers")
    if controller.external:  # its precheck or handshake says
        return None
    tracks = controller.tracks.get(info.airframe, controller.tracks.get(ANY))
    if tracks is None:
        return (f"controller {controller.name!r} has no design model for plant {plant!r} "
                f"(airframe {info.airframe})")
    untracked = [s for s in steered if s not in tracks]
    if tracks and untracked:  # a controller that tracks nothing (hold) flies open loop
        why = (" (it has no lateral control)" if _LATERAL & set(untracked)
               and not controller.lateral else "")
        return (f"controller {controller.name!r} cannot track {', '.join(untracked)} on plant "
                f"{plant!r}{why}, which {man.name} steers")
    return None


def flown_by(man: Maneuver) -> list[tuple[str, str]]:
    """The (controller, plant) pairs that can fly ``man``, leaving out open-loop controllers."""
    out = []
    for c in names("controller"):
        e = get("controller", c)
        if not any(e.tracks.values()) or e.external:
            continue
        out += [(c, p) for p in names("plant") if _misfit(man, e, p, plant_info(p)) is None]
    return out


def _what_works(man: Maneuver, controller: str, plant: str) -> str:
    """The advice after a misfit: another controller on this plant, this controller on
    another plant, or the pairs that fly the maneuver at all."""
    pairs = flown_by(man)
    here = [c for c, p in pairs if p == plant]
    if here:
        return f"what would work: --controller {' or '.join(here)}"
    there = [p for c, p in pairs if c == controller]
    if there:
        return f"what would work: --plant {' or '.join(there)}"
    if not pairs:
        return f"no registered controller and plant fly {man.name}"
    by_plant: dict[str, list[str]] = {}
    for c, p in pairs:
        by_plant.setdefault(p, []).append(c)
    return "what would work: " + "; ".join(f"--controller {' or '.join(cs)} --plant {p}"
                                           for p, cs in by_plant.items())


def check(man: Maneuver, controller: str, plant: str, sensors: str,
          estimator: str | None = None, options: Mapping[str, Any] | None = None) -> str:
    """Refuse a combination that cannot fly, with one line naming what would; return the
    estimator the run gets (``estimator``, or the sensor preset's default).

    Checked: every name is registered; the sensor preset's estimator exists and works with
    the preset; the controller works with that estimator; the plant models every signal the
    maneuver steers; the controller has a design model for the plant's airframe and tracks
    every steered signal there (unless it tracks nothing at all: ``hold``); an external
    controller's ``precheck`` with its ``options`` (an FMU's variables against the maneuver).
    """
    c, s = get("controller", controller), get("sensors", sensors)
    info = plant_info(plant)
    est = estimator or s.estimator
    if estimator is None and ("estimator", est) not in ENTRIES:
        raise ValueError(f"sensor preset {sensors!r} needs the {est!r} estimator, which this "
                         f"build does not have; estimators: {', '.join(names('estimator'))} "
                         "(use --sensors full or truth)")
    e = get("estimator", est)
    if sensors not in e.sensors:
        raise ValueError(f"estimator {est!r} does not work with sensor preset {sensors!r}; it "
                         f"works with: {', '.join(e.sensors)}")
    if c.estimators and est not in c.estimators:
        raise ValueError(f"controller {controller!r} does not work with estimator {est!r}; it "
                         f"works with: {', '.join(c.estimators)}")
    why = _misfit(man, c, plant, info)
    if why is not None:
        raise ValueError(f"{why}; {_what_works(man, controller, plant)}")
    if c.precheck:
        module, attr = c.precheck.split(":")
        getattr(importlib.import_module(module), attr)(dict(options or {}), man, info)
    return est


def describe() -> dict[str, dict[str, dict[str, Any]]]:
    """Every entry as plain data, kind -> name -> fields (``viper list --json``)."""
    out: dict[str, dict[str, dict[str, Any]]] = {k: {} for k in KINDS}
    for (kind, name), e in ENTRIES.items():
        d: dict[str, Any] = {"description": e.description, "target": e.target}
        if kind == "plant":
            info = plant_info(name)
            d.update(airframe=info.airframe, states=list(info.state_names),
                     lateral=info.lateral, alpha_range_deg=info.alpha_range_deg)
        elif kind == "controller":
            d.update(tracks=controller_tracks(name), lateral=e.lateral,
                     estimators=list(e.estimators) or "any", external=e.external)
        elif kind == "estimator":
            d.update(sensors=list(e.sensors))
        elif kind == "sensors":
            d.update(estimator=e.estimator,
                     estimator_available=("estimator", e.estimator) in ENTRIES)
        out[kind][name] = d
    return out


def controller_tracks(name: str) -> dict[str, list[str]]:
    """Plant name -> the signals the controller tracks on it, for every plant it designs for."""
    e = get("controller", name)
    out = {}
    for p in names("plant"):
        tracks = e.tracks.get(plant_info(p).airframe, e.tracks.get(ANY))
        if tracks is not None:
            out[p] = list(tracks)
    return out
