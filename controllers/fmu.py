"""An FMI 2.0 co-simulation FMU as the controller (``fmu``), through fmpy.

``viper run pullup --controller fmu --option path=CTRL.fmu``. The FMU's variables are matched
to the project's signals by name, read from its ``modelDescription.xml`` (the naming
convention; every viper variable is a Real, in the project's units: rad, rad/s, ft, ft/s):

==========================  ===========  ==================================================
name                        causality    value
==========================  ===========  ==================================================
``x_<state>``               input        the estimate of that state (``x_alpha``, ``x_vt``)
``surface_<input>``         input        the surface position the sensors report
``ref_<signal>``            input        the maneuver's reference (``ref_alpha``); one for
                                         every signal the maneuver steers is required (an
                                         FMU with no ``ref_`` at all flies open loop)
``u_prev_<input>``          input        the command held since the last step
``lim_lo_<input>``,         input        the position limits in force (faults move them)
``lim_hi_<input>``
``dist_<channel>``          input        the estimator's disturbance estimate in a channel
                                         of :mod:`core.channels` (0 where it estimates
                                         none)
``u_<input>``               output       the command, one for each of throttle, elevator,
                                         aileron, rudder (all four required)
``extra_<name>``            output       logged with the step's diagnostics (``extra``)
``viper_context``           parameter    (String, optional) set before initialisation to the
                                         run's design context as JSON (the wire protocol's,
                                         ``docs/wire-protocol.md``)
==========================  ===========  ==================================================

States: vt alpha beta phi theta psi p q r h pa; inputs: throttle elevator aileron rudder.
Any other input is refused (a misspelt ``x_alfa`` would silently stay at its start value),
as are a viper name with another type or causality, and a missing output or steered
reference; :func:`precheck` says so before the trim, naming the variables the FMU has.
Other parameters are set with ``--option parameters={"k_q": 0.5}``.

Each control step at ``t``: the inputs are set, ``fmi2DoStep(t, period)``, the outputs read
are the command from ``t`` on (held for the period, as an in-process controller's).
Without a deadline the FMU runs in the bridge's thread; with ``--deadline-ms`` in a worker
thread, so a late ``doStep`` is waited for no longer than the budget
(:mod:`controllers.external`).
"""

from __future__ import annotations

import ctypes
import json
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aircraft.plant import PlantInfo, SurfaceLimits
from aircraft.states import INPUT_NAMES, N_U, N_X, STATE_NAMES, U_MAX, U_MIN
from controllers.cosim_options import FmuOptions
from controllers.external import ExternalController
from controllers.wire import PeerError, PeerTimeout, context_to_json
from core.channels import CHANNELS
from core.interfaces import ControlInput, ControllerContext, Diagnostics
from core.reference import Maneuver

#: Input name prefixes, and the signals each may be followed by.
INPUT_PREFIXES: dict[str, tuple[str, ...]] = {
    "x_": STATE_NAMES, "surface_": INPUT_NAMES, "ref_": STATE_NAMES, "u_prev_": INPUT_NAMES,
    "lim_lo_": INPUT_NAMES, "lim_hi_": INPUT_NAMES, "dist_": tuple(CHANNELS),
}
CONTEXT_PARAMETER = "viper_context"
_FMI_OK_OR_WARNING = 1  # fmi2OK = 0, fmi2Warning = 1; above: discard, error, fatal, pending


@dataclass(frozen=True)
class Mapping:
    """The FMU's variables matched to the project's signals."""

    inputs: tuple[tuple[int, str, str], ...]  # (value reference, prefix, signal)
    outputs: tuple[int, ...]  # value references of u_throttle .. u_rudder
    extras: tuple[tuple[int, str], ...]  # (value reference, name) of extra_* outputs
    context_vr: int | None  # the viper_context String parameter, if any
    parameters: tuple[tuple[int, str, Any], ...]  # (value reference, type, value)
    unused_refs: tuple[str, ...]  # ref_ inputs this maneuver has no reference for


def _model_description(path: str) -> Any:
    try:
        from fmpy import read_model_description
    except ImportError:
        raise ValueError("controller 'fmu' needs fmpy, which is not installed; install the "
                         "'fmi' extra: pip install -e '.[fmi]'") from None
    try:
        md = read_model_description(path)
    except Exception as e:
        why = " ".join(str(e).split())
        raise ValueError(f"fmu {path!r} is not a readable FMU ({type(e).__name__}: "
                         f"{why[:300]})") from None
    if md.fmiVersion != "2.0":
        raise ValueError(f"fmu {path!r} is FMI {md.fmiVersion}; allowed: FMI 2.0")
    if md.coSimulation is None:
        raise ValueError(f"fmu {path!r} has no co-simulation interface (model exchange only); "
                         "allowed: a co-simulation FMU")
    return md


def _has(md: Any) -> str:
    by = {"input": [], "output": [], "parameter": []}
    for v in md.modelVariables:
        if v.causality in by:
            by[v.causality].append(f"{v.name} ({v.type})")
    return "; ".join(f"{k}s: {', '.join(n) or 'none'}" for k, n in by.items())


def map_variables(md: Any, path: str, man: Maneuver, parameters: dict[str, Any]) -> Mapping:
    """Match the FMU's variables to the signals (the module's convention); ``ValueError``
    naming what is missing, misspelt or mistyped, and what the FMU has."""
    def refuse(why: str) -> ValueError:
        return ValueError(f"fmu {path!r}: {why}; the FMU has {_has(md)}")

    by_name = {v.name: v for v in md.modelVariables}
    inputs, extras = [], []
    for v in md.modelVariables:
        if v.causality == "input":
            prefix = next((p for p in INPUT_PREFIXES if v.name.startswith(p)), None)
            signal = v.name[len(prefix):] if prefix else ""
            allowed = INPUT_PREFIXES.get(prefix or "", ())
            if prefix is None or signal not in allowed:
                raise refuse(f"input {v.name!r} is not a viper signal (allowed: x_<state>, "
                             "surface_<input>, ref_<state>, u_prev_<input>, lim_lo_<input>, "
                             f"lim_hi_<input>, dist_<channel>; channels: {', '.join(CHANNELS)})")
            if v.type != "Real":
                raise refuse(f"input {v.name!r} is {v.type}; allowed: Real")
            inputs.append((v.valueReference, prefix, signal))
        elif v.causality == "output" and v.name.startswith("extra_"):
            if v.type != "Real":
                raise refuse(f"output {v.name!r} is {v.type}; allowed: Real")
            extras.append((v.valueReference, v.name[len("extra_"):]))
    outputs = []
    for name in INPUT_NAMES:
        v = by_name.get(f"u_{name}")
        if v is None:
            raise refuse(f"no output u_{name} (a command is needed for each of "
                         f"{', '.join(INPUT_NAMES)})")
        if v.causality != "output" or v.type != "Real":
            raise refuse(f"u_{name} is a {v.causality} {v.type}; allowed: an output Real")
        outputs.append(v.valueReference)
    have_refs = {s for _, p, s in inputs if p == "ref_"}
    for s in man.steered if have_refs else ():  # none at all: it flies open loop (as hold)
        if s not in have_refs:
            raise refuse(f"no input ref_{s} for {s}, which {man.name} steers")
    ctx_var = by_name.get(CONTEXT_PARAMETER)
    if ctx_var is not None and (ctx_var.type != "String" or ctx_var.causality != "parameter"):
        raise refuse(f"{CONTEXT_PARAMETER} is a {ctx_var.causality} {ctx_var.type}; allowed: "
                     "a String parameter")
    params = []
    for name, value in parameters.items():
        v = by_name.get(name)
        if v is None or v.causality != "parameter":
            raise refuse(f"parameters: {name!r} is not a parameter of the FMU")
        ok = {"Real": (int, float), "Integer": (int,), "Boolean": (bool,), "String": (str,)}
        if not isinstance(value, ok.get(v.type, ())) or (v.type != "Boolean"
                                                         and isinstance(value, bool)):
            raise refuse(f"parameters: {name} = {value!r}, but {name} is {v.type}")
        params.append((v.valueReference, v.type, value))
    unused = tuple(sorted(have_refs - set(man.references)))
    return Mapping(tuple(inputs), tuple(outputs), tuple(extras),
                   None if ctx_var is None else ctx_var.valueReference, tuple(params), unused)


def precheck(o: FmuOptions, man: Maneuver, info: PlantInfo) -> None:
    """Before the trim, with the checked options (the registry's ``precheck``): the file is
    an FMI 2.0 co-simulation FMU and its variables fit the convention and the maneuver."""
    map_variables(_model_description(o.path), o.path, man, o.parameters)


class FmuTransport:
    """One FMU instance stepped at the control period (:class:`controllers.external.Transport`):
    in the calling thread, or (:meth:`use_deadlines`) in a worker thread."""

    def __init__(self, ctx: ControllerContext, o: FmuOptions) -> None:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave

        md = _model_description(o.path)
        self.m = map_variables(md, o.path, ctx.maneuver, o.parameters)
        self.where = o.path
        self.o = o
        self.period_s = ctx.period_s
        self.variable_step = bool(md.coSimulation.canHandleVariableCommunicationStepSize)
        self._dir = extract(o.path)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._dir,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="viper_controller")
        # The raw calls: fmpy's wrappers build ctypes arrays and log on every call.
        f = self.fmu._functions
        self._set, self._get, self._do = f["fmi2SetReal"], f["fmi2GetReal"], f["fmi2DoStep"]
        # where each input's value is in the row [x_hat, surfaces, ref, u_prev, lo, hi, dist];
        # the FMU's dist_ channels the estimator hands on are read, the others stay 0
        self._refs = tuple(ctx.schedule.signals)
        has = {s for _, p, s in self.m.inputs if p == "dist_"}
        self._dist = tuple(c for c in CHANNELS if c in has)
        self._dist_read = tuple(c for c in self._dist if c in (o.disturbances or ()))
        self._dist_at = np.array([self._dist.index(c) for c in self._dist_read], int)
        base = {"x_": (0, STATE_NAMES), "surface_": (N_X, INPUT_NAMES),
                "ref_": (N_X + N_U, self._refs), "u_prev_": (N_X + N_U + len(self._refs),
                                                             INPUT_NAMES)}
        base["lim_lo_"] = (base["u_prev_"][0] + N_U, INPUT_NAMES)
        base["lim_hi_"] = (base["lim_lo_"][0] + N_U, INPUT_NAMES)
        base["dist_"] = (base["lim_hi_"][0] + N_U, self._dist)
        self._n_row = base["dist_"][0] + len(self._dist)
        live = [(vr, base[p][0] + base[p][1].index(s)) for vr, p, s in self.m.inputs
                if not (p == "ref_" and s in self.m.unused_refs)]
        self._pick = np.array([i for _, i in live], int)
        self._in_vr = (ctypes.c_uint * len(live))(*[vr for vr, _ in live])
        self._in_val = (ctypes.c_double * len(live))()
        self._in_np = np.ctypeslib.as_array(self._in_val)
        out_vrs = [*self.m.outputs, *[vr for vr, _ in self.m.extras]]
        self._out_vr = (ctypes.c_uint * len(out_vrs))(*out_vrs)
        self._out_val = (ctypes.c_double * len(out_vrs))()
        self._out_np = np.ctypeslib.as_array(self._out_val)
        self._row = np.empty(self._n_row)
        self._t_next = 0.0  # where the FMU's time is: the end of its last doStep
        self._done: tuple[int, np.ndarray, Diagnostics] | None = None
        self._worker: threading.Thread | None = None
        self._jobs: queue.Queue = queue.Queue(maxsize=1)
        self._answers: queue.Queue = queue.Queue()
        try:
            self._initialise(ctx)
        except Exception as e:  # the FMU refuses this run: a configuration error
            raise ValueError(f"fmu {o.path!r} failed to initialise: {e}{self.said()}"
                             ) from None

    def _logger(self) -> Any:
        """FMI callbacks whose logger keeps the FMU's last messages (for our errors)."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        def log(_env: Any, _name: bytes, status: int, _cat: bytes, msg: bytes) -> None:
            if status > _FMI_OK_OR_WARNING:
                self.messages = [*self.messages[-4:], (msg or b"").decode("utf-8", "replace")]

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))
        return cb

    def said(self) -> str:
        """What the FMU last logged as an error, for a message ("" if nothing)."""
        return f" (the FMU says: {' | '.join(m.strip() for m in self.messages)})" \
            if self.messages else ""

    def _initialise(self, ctx: ControllerContext) -> None:
        fmu = self.fmu
        self.messages: list[str] = []
        self._callbacks = self._logger()  # kept: the FMU calls it until it is freed
        fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        fmu.setupExperiment(startTime=0.0)
        setters = {"Real": fmu.setReal, "Integer": fmu.setInteger, "Boolean": fmu.setBoolean,
                   "String": fmu.setString}
        for vr, kind, value in self.m.parameters:
            setters[kind]([vr], [value])
        if self.m.context_vr is not None:
            context = context_to_json(ctx, self.o.peer_options, self.o.disturbances or ())
            fmu.setString([self.m.context_vr], [json.dumps(context)])
        fmu.enterInitializationMode()
        # the inputs it initialises with: the trim, the references at t = 0, nominal limits
        trim = ctx.trim
        self._fill(ControlInput(0.0, trim.x, trim.u, ctx.schedule.at(0.0), trim.u,
                                SurfaceLimits()))
        self._check("fmi2SetReal", self._set(fmu.component, self._in_vr, len(self._in_vr),
                                              self._in_val))
        fmu.exitInitializationMode()

    def _check(self, call: str, status: int) -> None:
        if status > _FMI_OK_OR_WARNING:
            names = {2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
            raise PeerError(f"fmu {self.where}: {call} returned {names.get(status, status)}"
                            f"{self.said()}")

    def _fill(self, inp: ControlInput) -> None:
        row, nr = self._row, len(self._refs)
        row[:N_X] = inp.x_hat
        row[N_X:N_X + N_U] = inp.surfaces
        ref = inp.ref
        for i, s in enumerate(self._refs):
            row[N_X + N_U + i] = ref.get(s, math.nan)
        j = N_X + N_U + nr
        row[j:j + N_U] = inp.u_prev
        lim = inp.limits
        row[j + N_U:j + 2 * N_U] = U_MIN if lim is None else lim.lower
        row[j + 2 * N_U:j + 3 * N_U] = U_MAX if lim is None else lim.upper
        k = j + 3 * N_U
        row[k:] = 0.0
        if self._dist_read and inp.disturbance.channels:  # none before the first step
            row[k + self._dist_at] = inp.disturbance.pick(self._dist_read)
        self._in_np[:] = row[self._pick]

    def _compute(self, seq: int, inp: ControlInput) -> tuple[int, np.ndarray, Diagnostics]:
        comp = self.fmu.component
        t0 = time.perf_counter()
        self._fill(inp)
        self._check("fmi2SetReal", self._set(comp, self._in_vr, len(self._in_vr), self._in_val))
        t, h = inp.t_s, self.period_s
        if self._t_next < t - 1e-9:
            # steps skipped while the FMU was late: its clock catches up, in one variable step
            # or, if it cannot take those, in steps of the period
            while not self.variable_step and self._t_next < t - 1e-9:
                self._check("fmi2DoStep", self._do(comp, self._t_next, h, 1))
                self._t_next += h
            t, h = self._t_next, t + h - self._t_next
        self._check("fmi2DoStep", self._do(comp, t, h, 1))
        self._t_next = inp.t_s + self.period_s
        self._check("fmi2GetReal", self._get(comp, self._out_vr, len(self._out_vr),
                                              self._out_val))
        out = self._out_np
        extra = {name: float(out[N_U + i]) for i, (_, name) in enumerate(self.m.extras)}
        return seq, out[:N_U].copy(), Diagnostics(
            extra=extra, timing_s={"do_step": time.perf_counter() - t0})

    # ------------------------------------------------------------------- the Transport
    def use_deadlines(self) -> None:
        """From now on each step runs in a worker thread, so it can be waited for with a
        timeout (an FMU call cannot be interrupted)."""
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="fmu-controller",
                                            daemon=True)
            self._worker.start()

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                self._answers.put(self._compute(*job))
            except Exception as e:
                self._answers.put(e)

    def send(self, seq: int, inp: ControlInput) -> None:
        if self._worker is None:
            self._done = self._compute(seq, inp)
        else:
            self._jobs.put((seq, inp))

    def receive(self, deadline: float) -> tuple[int, np.ndarray, Diagnostics]:
        if self._worker is None:
            done, self._done = self._done, None
            if done is None:
                raise PeerError(f"fmu {self.where}: no step was handed over")
            return done
        try:
            got = self._answers.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise PeerTimeout(f"fmu {self.where}: doStep still running") from None
        if isinstance(got, Exception):
            raise got if isinstance(got, PeerError) else PeerError(
                f"fmu {self.where}: {type(got).__name__}: {got}")
        return got

    def close(self, outcome: dict) -> None:
        if self._worker is not None:
            self._jobs.put(None)
            self._worker.join(timeout=1.0)
            if self._worker.is_alive():  # stuck in a doStep: the FMU cannot be freed
                return
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            import shutil

            shutil.rmtree(self._dir, ignore_errors=True)


def make(ctx: ControllerContext) -> ExternalController:
    """The registry's factory ("fmu"): load, map, initialise; step in lockstep."""
    o = FmuOptions.of(ctx.options)
    t = FmuTransport(ctx, o)
    unused = (f"; inputs {', '.join('ref_' + s for s in t.m.unused_refs)} have no reference "
              "in this maneuver and keep their start values" if t.m.unused_refs else "")
    text = (f"{Path(o.path).name}: {len(t.m.inputs)} inputs, {len(t.m.extras)} extra outputs, "
            f"viper_context {'set' if t.m.context_vr is not None else 'not declared'}{unused}")
    return ExternalController("fmu", t, o.timeout_s, [("controller_connected", text)])
