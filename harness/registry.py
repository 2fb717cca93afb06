"""The one registry: every plant, controller, estimator, sensor preset, sink and study by name.

One :class:`Entry` per thing: its kind and name, a one-line description, where its code is
(``"module:callable"``, imported only when used, so naming one controller never imports the
solvers of another) and what it fits. Everything that takes a name (the bridge, the command
line, ``viper list``) looks it up here, and :func:`check` asks the entries, before anything is
built or trimmed, whether a run's maneuver, controller, plant, sensors and estimator fit;
:func:`options` checks a controller's or estimator's options against its options class
(``"module:Class"``, a :class:`core.options.Options`), :func:`pair` the disturbance a
controller reads against what its estimator estimates, and :func:`precheck` runs a
controller's own check with its options (an FMU's variables against the maneuver). A peer
outside the process, which knows the run by its context alone, asks :func:`fits` and
:func:`pair_channels` the same (``harness.serve.design``).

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
from core.options import Options
from core.reference import Maneuver

#: Kinds of entry, and how a message names each.
KINDS = {"plant": "plant", "controller": "controller", "estimator": "estimator",
         "sensors": "sensor preset", "sink": "sink", "study": "study"}
#: The controller a run flies unless it names one: the design's system, the NMPC (with its
#: UKF, :func:`estimator_for`).
DEFAULT_CONTROLLER = "nmpc"
#: In a controller's ``tracks``: designs for any airframe (tracking nothing, e.g. ``hold``).
ANY = "*"
_LATERAL = frozenset(STATE_NAMES[s] for s in LATERAL_STATES)


@dataclass(frozen=True)
class Entry:
    """One registered thing. Only the fields of its kind are set.

    ``target`` is called with the entry's ``kwargs`` bound: a plant class (``dt_s=``), a
    controller or estimator factory (a :class:`core.interfaces.ControllerContext`, its
    ``options`` an instance of the entry's ``options`` class), the sensors class (``seed=``),
    a sink class, a study's ``add_subcommand(subparsers)``.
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
    airframes: tuple[str, ...] = ()  # estimator: airframes its model is of (empty: any)
    #: controller: the estimator it flies with unless the run names one (empty: the sensor
    #: preset's); sensor preset: the estimator a run gets unless it or its controller names one
    estimator: str = ""
    #: controller: runs outside this process (an FMU, a remote peer); what it tracks is its
    #: own business (checked by ``precheck`` or at its handshake), and it may have a deadline
    external: bool = False
    #: controller: ``"module:callable"`` called as ``f(options, maneuver, plant_info)`` with
    #: its checked options before anything is built or trimmed; raises ``ValueError`` naming
    #: what does not fit (an FMU's variables against the maneuver)
    precheck: str = ""
    kwargs: Mapping[str, Any] = field(default_factory=dict, hash=False)
    #: controller, estimator: its options class, ``"module:Class"`` (a
    #: :class:`core.options.Options`; imported only when used)
    options: str = "core.options:NoOptions"
    #: controller, estimator: option values over the class's defaults (a variant of a
    #: component that is its options: ``smpc`` is ``nmpc`` with three scenarios)
    defaults: Mapping[str, Any] = field(default_factory=dict, hash=False)


_F16 = "f16-6dof"  # the JSBSim F-16 (aircraft.plant.PlantInfo.airframe)
_F16_LONG = "f16-longitudinal"  # the dissertation's linear longitudinal model (2.4.1.1)
_PITCH = "pitch"  # the 3-state pitch model (4.7)
_NMPC = "controllers.nmpc_options:NmpcOptions"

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
          "benchmarks)", "controllers.hold:make", tracks={ANY: ()}, estimator="passthrough",
          estimators=("passthrough",)),
    Entry("controller", "lqr", "LQR with integral action on the plant linearised about trim, "
          "gain-scheduled", "controllers.lqr:make",
          tracks={_F16: ("alpha", "beta", "phi", "vt")}, lateral=True,
          options="controllers.options:LqrOptions"),
    Entry("controller", "lmpc", "linear MPC with integral action (dissertation 1.5.1, 3.3), "
          "DAQP", "controllers.lmpc:make",
          tracks={_F16: ("alpha",), _F16_LONG: ("alpha",), _PITCH: ("theta",)},
          options="controllers.options:LmpcOptions"),
    Entry("controller", "lmpc-fd", "linear MPC with time-varying fault detection and "
          "reconfiguration (ch. 3)", "controllers.lmpc:make",
          tracks={_F16: ("alpha",), _F16_LONG: ("alpha",)},
          options="controllers.options:LmpcFdOptions"),
    Entry("controller", "blocking", "move-blocking linear MPC (ch. 4): strategy "
          "none|fixed|moving|lqr", "controllers.blocking:make",
          tracks={_F16: ("alpha",), _F16_LONG: ("alpha",), _PITCH: ("theta",)},
          options="controllers.options:BlockingOptions"),
    Entry("controller", "nmpc", "offset-free nonlinear MPC (ch. 5) by real-time iteration, "
          "NN-surrogate aero, HPIPM or condensed DAQP", "controllers.nmpc:make",
          tracks={_F16: ("alpha", "beta", "phi")}, lateral=True, options=_NMPC,
          estimator="ukf"),
    Entry("controller", "smpc", "offset-free scenario (multi-stage) NMPC (ch. 6): surface "
          "effectiveness and aero error scenarios, one QP for the tree", "controllers.nmpc:make",
          tracks={_F16: ("alpha", "beta", "phi")}, lateral=True, options=_NMPC,
          defaults={"scenarios": 3}, estimator="ukf"),
    Entry("controller", "smpc-fd", "the scenario NMPC with the surface limits found by the "
          "chapter-3 fault detector (ch. 6.5)", "controllers.nmpc:make",
          tracks={_F16: ("alpha", "beta", "phi")}, lateral=True, options=_NMPC,
          defaults={"scenarios": 3, "limits": "detected"}, estimator="ukf"),
    # outside the process: they read the estimate as any controller does, so they fly with
    # the sensor preset's estimator (as the LQR does) unless the run names one
    Entry("controller", "remote", "a controller in another process, any language, over the "
          "lockstep socket (option address; docs/wire-protocol.md)",
          "controllers.remote:make", tracks={ANY: ()}, lateral=True, external=True,
          options="controllers.cosim_options:RemoteOptions"),
    Entry("controller", "fmu", "an FMI 2.0 co-simulation FMU as the controller, through fmpy "
          "(option path; its variables named by the convention of controllers/fmu.py)",
          "controllers.fmu:make", tracks={ANY: ()}, lateral=True, external=True,
          options="controllers.cosim_options:FmuOptions", precheck="controllers.fmu:precheck"),
    Entry("controller", "replay", "replays a command time series open loop on the F-16 "
          "(options t_s, u, start_s; viper bound flies its optimum with it)",
          "controllers.replay:make", tracks={_F16: ()}, lateral=True,
          options="controllers.options:ReplayOptions", estimator="passthrough",
          estimators=("passthrough",)),
    # --------------------------------------------------------------------------- estimators
    Entry("estimator", "passthrough", "the measurement is the estimate (needs every state "
          "measured)", "estimators.passthrough:make", sensors=("full", "truth")),
    Entry("estimator", "ukf", "unscented Kalman filter on the CasADi F-16 with disturbance "
          "states (ch. 5)", "estimators.ukf:make", sensors=("full", "alpha-psi", "truth"),
          airframes=(_F16,), options="estimators.options:UkfOptions"),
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


def options_class(kind: str, name: str) -> type[Options]:
    """A controller's or estimator's options class (imported now, its module only)."""
    module, attr = get(kind, name).options.split(":")
    return getattr(importlib.import_module(module), attr)


def options(kind: str, name: str, given: Mapping[str, Any] | None, airframe: str) -> Options:
    """A controller's or estimator's options: ``given`` (JSON-shaped, as ``--option`` gives
    them) over the entry's ``defaults`` over the class's per-airframe defaults, checked
    (:meth:`core.options.Options.from_dict`: ``ValueError`` naming the bad one)."""
    e = get(kind, name)
    cls = options_class(kind, name)
    return cls.from_dict({**cls.defaults_for(airframe), **e.defaults, **(given or {})},
                         name=name)


def plant_info(name: str) -> PlantInfo:
    """What a registered plant flies (its class's ``info``; the class is imported, not built)."""
    return load("plant", name).info


def default_estimator(sensors: str) -> str:
    return get("sensors", sensors).estimator


# ------------------------------------------------------------------------------ what fits
def _misfit(man: Maneuver, controller: Entry, plant: str, info: PlantInfo,
            where: str = "") -> str | None:
    """Why ``controller`` on ``plant`` cannot fly ``man`` (a phrase), or None if it can;
    ``where``: how the phrase names the plant (default: plant 'name')."""
    airframe = "" if where else f" (airframe {info.airframe})"
    where = where or f"plant {plant!r}"
    steered = man.steered
    unmodelled = [s for s in steered if s not in info.state_names]
    if unmodelled:
        why = " (it has no lateral axis)" if _LATERAL & set(unmodelled) else ""
        return (f"{where} does not model {', '.join(unmodelled)}{why}, which "
                f"{man.name} steers")
    if controller.external:  # its precheck or handshake says
        return None
    tracks = controller.tracks.get(info.airframe, controller.tracks.get(ANY))
    if tracks is None:
        return f"controller {controller.name!r} has no design model for {where}{airframe}"
    untracked = [s for s in steered if s not in tracks]
    if tracks and untracked:  # a controller that tracks nothing (hold) flies open loop
        why = (" (it has no lateral control)" if _LATERAL & set(untracked)
               and not controller.lateral else "")
        return (f"controller {controller.name!r} cannot track {', '.join(untracked)} on "
                f"{where}{why}, which {man.name} steers")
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


def estimator_for(controller: str, sensors: str, estimator: str | None = None) -> str:
    """The estimator a run flies with: ``estimator`` if it names one, else the controller's
    (``nmpc`` flies with the UKF whatever the sensors), else the sensor preset's."""
    return estimator or get("controller", controller).estimator or get("sensors",
                                                                        sensors).estimator


def check(man: Maneuver, controller: str, plant: str, sensors: str,
          estimator: str | None = None) -> str:
    """Refuse a combination that cannot fly, with one line naming what would; return the
    estimator the run gets (:func:`estimator_for`).

    Checked: every name is registered; the plant models every signal the maneuver steers; the
    controller has a design model for the plant's airframe and tracks every steered signal
    there (unless it tracks nothing at all: ``hold``; a controller outside the process says
    what it tracks itself, :func:`precheck`); the estimator exists, works with the sensor
    preset, models the plant's airframe, and is one the controller works with (one that
    reads no estimate, ``hold``, ``replay``, takes only the passthrough). Whether the
    estimator estimates the disturbance the controller reads is :func:`pair`'s to check.
    """
    c = get("controller", controller)
    get("sensors", sensors)  # an unknown preset is refused here, by name
    info = plant_info(plant)
    why = _misfit(man, c, plant, info)
    if why is not None:
        raise ValueError(f"{why}; {_what_works(man, controller, plant)}")
    est = estimator_for(controller, sensors, estimator)
    if estimator is None and ("estimator", est) not in ENTRIES:
        whose = f"controller {controller!r}" if c.estimator else f"sensor preset {sensors!r}"
        raise ValueError(f"{whose} needs the {est!r} estimator, which this build does not "
                         f"have; estimators: {', '.join(names('estimator'))}")
    e = get("estimator", est)
    if sensors not in e.sensors:
        raise ValueError(f"estimator {est!r} does not work with sensor preset {sensors!r}; it "
                         f"works with: {', '.join(e.sensors)}")
    if e.airframes and info.airframe not in e.airframes:
        raise ValueError(f"estimator {est!r} models airframe {', '.join(e.airframes)} only, not "
                         f"plant {plant!r} (airframe {info.airframe}); allowed there: "
                         + ", ".join(f"--estimator {n}" for n in names("estimator")
                                     if not get("estimator", n).airframes
                                     or info.airframe in get("estimator", n).airframes))
    if c.estimators and est not in c.estimators:
        raise ValueError(f"controller {controller!r} does not work with estimator {est!r}; it "
                         f"works with: {', '.join(c.estimators)}")
    return est


def pair(controller: str, copts: Options, estimator: str, eopts: Options,
         sensors: str) -> Options:
    """The controller's options with the disturbance channels it reads resolved to what the
    estimator estimates with these sensors (where it asked for every one); refused in one line
    when it asks for one the estimator does not estimate."""
    return pair_channels(controller, copts, eopts.disturbance_estimated(sensors),
                         f"estimator {estimator!r} does not estimate with sensor preset "
                         f"{sensors!r}")


def pair_channels(controller: str, copts: Options, estimated: tuple[str, ...],
                  who: str) -> Options:
    """:func:`pair` given the ``estimated`` channels themselves (a peer outside the process
    learns them from the run's handshake); ``who`` ends the refusal's "which ..." clause."""
    asked = copts.disturbance_asked()
    missing = [ch for ch in asked or () if ch not in estimated]
    if missing:
        raise ValueError(f"controller {controller!r} reads the disturbance channel(s) "
                         f"{', '.join(missing)} (option disturbances), which {who} (it "
                         f"estimates: {', '.join(estimated) or 'none'}); allowed: disturbances "
                         f"within those, or an estimator that estimates them (ukf, "
                         "--estimator-option disturbances=[...])")
    return copts.with_disturbance(tuple(estimated))


def precheck(controller: str, copts: Options, man: Maneuver, info: PlantInfo) -> None:
    """The controller's own check before anything is built (its entry's ``precheck``, given
    its checked options): an FMU's variables against the naming convention and the maneuver.
    ``ValueError`` naming what does not fit; nothing for a controller without one."""
    e = get("controller", controller)
    if e.precheck:
        module, attr = e.precheck.split(":")
        getattr(importlib.import_module(module), attr)(copts, man, info)


def fits(man: Maneuver, controller: str, info: PlantInfo) -> None:
    """:func:`check`'s fit of a controller to a maneuver on a plant known only by its
    :class:`PlantInfo` (the context a peer outside the process is sent); ``ValueError``
    naming what does not fit."""
    why = _misfit(man, get("controller", controller), info.airframe, info,
                  where=f"airframe {info.airframe}")
    if why is not None:
        raise ValueError(why)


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
                     estimators=list(e.estimators) or "any", estimator=e.estimator or None,
                     external=e.external, options=options_class(kind, name).describe(),
                     defaults=dict(e.defaults))
        elif kind == "estimator":
            d.update(sensors=list(e.sensors), airframes=list(e.airframes) or "any",
                     options=options_class(kind, name).describe(),
                     defaults=dict(e.defaults))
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
