"""FMUs of viper's own parts, built with pythonfmu (``viper export-fmu``).

``plant_fmu("F16.fmu")``: the JSBSim F-16 with its sensors, faults and wind as an FMI 2.0
co-simulation FMU, for another master to fly (:data:`PLANT_PARAMETERS`, :func:`plant_variables`;
see below). Stepped at the control period with the command held, it does what the bridge does
between two control steps, to the bit: the fault schedule's limits every plant step, the plant
step, the sensors sampled once at the end.

``controller_fmu("lqr", "LQR.fmu")``: any registered controller as an FMI 2.0 co-simulation
FMU whose variables follow :mod:`controllers.fmu`'s naming convention, so the ``fmu``
controller flies it (and another master can: it reads the ``viper_context`` parameter, the
wire protocol's design context, and designs the controller as the bridge would:
:func:`harness.serve.design`). Its inputs: every ``x_``, ``surface_``, ``u_prev_``, ``lim_lo_``
and ``lim_hi_`` signal, a ``ref_`` for every signal the controller's registry entry tracks,
and a ``dist_`` for every disturbance channel its options read (every channel of
:mod:`core.channels` for one that reads all its estimator estimates, as the NMPC; none for
the LQR); its outputs the four ``u_``.

A pythonfmu FMU runs Python: the host's interpreter when the master is a Python process (as
the bridge is), or the one its binary embeds; either needs viper importable.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from harness import registry

_CONTROLLER_SLAVE = '''"""A viper controller as an FMI 2.0 co-simulation slave (export-fmu)."""

import json

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String

CONTROLLER = {name!r}
OPTIONS = {options!r}
INPUTS = {inputs!r}
OUTPUTS = {outputs!r}
STATES, COMMANDS = {states!r}, {commands!r}
CHANNELS = {channels!r}


class {cls}(Fmi2Slave):
    description = "viper controller " + CONTROLLER + " (controllers/fmu.py's naming convention)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.viper_context = ""
        self._in = np.zeros(len(INPUTS))
        self._out = np.zeros(len(OUTPUTS))
        for n in INPUTS:
            self.register_variable(Real(n, causality=Fmi2Causality.input))
        for n in OUTPUTS:
            self.register_variable(Real(n, causality=Fmi2Causality.output))
        self.register_variable(String("viper_context", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.tunable))
        self._n = len(INPUTS) + len(OUTPUTS)
        self._controller = None

    # Value references are the registration order: inputs, outputs, then the context.
    def set_real(self, vrs, values):
        for vr, v in zip(vrs, values):
            if vr >= len(INPUTS):
                raise TypeError(f"valueReference {{vr}} is not an input")
            self._in[vr] = v

    def get_real(self, vrs):
        n = len(INPUTS)
        return [float(self._in[vr]) if vr < n else float(self._out[vr - n]) for vr in vrs]

    def set_string(self, vrs, values):
        for vr, v in zip(vrs, values):
            if vr != self._n:
                raise TypeError(f"valueReference {{vr}} is not a String")
            self.viper_context = v

    def get_string(self, vrs):
        return [self.viper_context for _ in vrs]

    def exit_initialization_mode(self):
        from aircraft.plant import SurfaceLimits
        from core.channels import Disturbance
        from core.interfaces import ControlInput
        from harness.serve import design

        if not self.viper_context:
            raise RuntimeError("the viper_context parameter is not set")
        self._controller, ctx = design(CONTROLLER, json.loads(self.viper_context), OPTIONS)
        # where each signal is among the inputs, by name; the references this run has, where
        # the FMU has an input for them
        def at(prefix, names):
            return np.array([INPUTS.index(prefix + n) for n in names])

        self._ix = [at(p, STATES if p == "x_" else COMMANDS)
                    for p in ("x_", "surface_", "u_prev_", "lim_lo_", "lim_hi_")]
        self._refs = [(s, INPUTS.index("ref_" + s)) for s in ctx.schedule.signals
                      if "ref_" + s in INPUTS]
        # the disturbance channels the run hands on, where this FMU has an input for them
        read = ctx.options.disturbance_asked() or ()
        self._channels = tuple(c for c in CHANNELS if c in read and "dist_" + c in INPUTS)
        self._dist = at("dist_", self._channels) if self._channels else None
        self._limits, self._input, self._disturbance = SurfaceLimits, ControlInput, Disturbance

    def do_step(self, current_time, step_size):
        v = self._in
        x, surfaces, u_prev, lo, hi = (v[i] for i in self._ix)  # copies
        ref = {{s: float(v[i]) for s, i in self._refs}}
        inp = self._input(current_time, x, surfaces, ref, u_prev, self._limits(lo, hi))
        if self._dist is not None:
            inp.disturbance = self._disturbance(self._channels, v[self._dist])
        u, _ = self._controller.step(inp)
        self._out[:] = u
        return True
'''


#: The plant FMU's parameters: name -> (FMI type, default, what).
PLANT_PARAMETERS: dict[str, tuple[str, Any, str]] = {
    "vt_fps": ("Real", 500.0, "trim true airspeed, ft/s"),
    "alt_ft": ("Real", 15000.0, "trim altitude, ft"),
    "plant_rate_hz": ("Real", 100.0, "plant steps per second (a doStep is a whole number)"),
    "wind_north_fps": ("Real", 0.0, "steady wind, NED, ft/s"),
    "wind_east_fps": ("Real", 0.0, "steady wind, NED, ft/s"),
    "wind_down_fps": ("Real", 0.0, "steady wind, NED, ft/s"),
    "seed": ("Integer", 0, "seeds sensor noise and turbulence"),
    "turbulence": ("Integer", 0, "JSBSim milspec severity 0..7"),
    "sensors": ("String", "full", "sensor preset: full, alpha-psi, truth"),
    "fault": ("String", "", "a shipped fault schedule's name or a TOML path; empty: none"),
}


def plant_variables() -> tuple[list[str], list[str]]:
    """The plant FMU's inputs (the command) and outputs, in value-reference order: the truth
    ``x_<state>``, the measurement ``y_<state>`` (NaN: not measured) and ``surface_<input>``
    (measured), the actual positions ``pos_<input>``, the limits in force ``lim_lo_``,
    ``lim_hi_``, and the trim ``trim_x_<state>``, ``trim_u_<input>``; then the parameters."""
    from aircraft.states import INPUT_NAMES, STATE_NAMES

    outputs = [f"{p}{s}" for p in ("x_", "y_") for s in STATE_NAMES]
    outputs += [f"{p}{u}" for p in ("surface_", "pos_", "lim_lo_", "lim_hi_")
                for u in INPUT_NAMES]
    outputs += [f"trim_x_{s}" for s in STATE_NAMES] + [f"trim_u_{u}" for u in INPUT_NAMES]
    return [f"u_{u}" for u in INPUT_NAMES], outputs


_PLANT_SLAVE = '''"""The JSBSim F-16, its sensors, faults and wind: an FMI 2.0 slave."""

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

INPUTS = {inputs!r}
OUTPUTS = {outputs!r}
PARAMETERS = {parameters!r}
TYPES = {{"Real": Real, "Integer": Integer, "String": String}}


class ViperF16(Fmi2Slave):
    description = "viper: the JSBSim F-16 with its sensors, faults and wind"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._v = np.zeros(len(INPUTS) + len(OUTPUTS))
        for n in INPUTS:
            self.register_variable(Real(n, causality=Fmi2Causality.input))
        for n in OUTPUTS:
            self.register_variable(Real(n, causality=Fmi2Causality.output))
        self._p = {{}}
        for name, (kind, default, what) in PARAMETERS.items():
            setattr(self, name, default)
            self.register_variable(TYPES[kind](name, causality=Fmi2Causality.parameter,
                                               variability=Fmi2Variability.fixed,
                                               description=what))
        self._n = len(self._v)

    # Value references: inputs, outputs (the array), then the parameters (attributes).
    def set_real(self, vrs, values):
        for vr, v in zip(vrs, values):
            if vr < len(INPUTS):
                self._v[vr] = v
            else:
                self.vars[vr].setter(v)

    def get_real(self, vrs):
        return [float(self._v[vr]) if vr < self._n else float(self.vars[vr].getter())
                for vr in vrs]

    def exit_initialization_mode(self):
        from aircraft.jsbsim_plant import JSBSimPlant
        from aircraft.plant import SurfaceLimits, Wind
        from aircraft.sensors import Sensors
        from harness import faults

        self.dt = 1.0 / self.plant_rate_hz
        self.plant = JSBSimPlant(self.dt)
        self.trim = self.plant.trim(self.vt_fps, self.alt_ft)
        wind = Wind(steady_ned_fps=(self.wind_north_fps, self.wind_east_fps,
                                    self.wind_down_fps), turbulence_severity=self.turbulence)
        self.state = self.plant.reset(self.trim, wind, self.seed)
        self._sensors = Sensors(self.sensors, self.seed)
        self._fault = faults.load(self.fault) if self.fault else None
        self.lim = SurfaceLimits()
        self.i = 0
        n = len(INPUTS)
        self._v[:n] = self.trim.u
        self._v[n + 38:n + 49] = self.trim.x
        self._v[n + 49:n + 53] = self.trim.u
        self._publish()

    def _publish(self):
        n, s = len(INPUTS), self.state
        meas = self._sensors.measure(s)  # once per communication point, as the bridge does
        v = self._v
        v[n:n + 11], v[n + 11:n + 22] = s.x, meas.x
        v[n + 22:n + 26], v[n + 26:n + 30] = meas.surfaces, s.surfaces
        v[n + 30:n + 34], v[n + 34:n + 38] = self.lim.lower, self.lim.upper

    def do_step(self, current_time, step_size):
        k = step_size / self.dt
        if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
            raise ValueError(f"a step of {{step_size}} s is not a whole number of plant steps "
                             f"of {{self.dt}} s")
        u = self._v[:len(INPUTS)].copy()
        for _ in range(round(k)):
            t = self.i * self.dt
            if self._fault is not None:
                self.lim = self._fault.limits(t, self.state.surfaces)
                for kind, text in self._fault.transitions(t):
                    self.log(f"t = {{t:.3f}} s: {{kind}}: {{text}}")
            self.state = self.plant.step(u, self.lim)
            self.i += 1
        self._publish()
        return True
'''


def plant_fmu(out: Path) -> Path:
    """Write the JSBSim F-16 (sensors, faults, wind) as an FMU at ``out``."""
    inputs, outputs = plant_variables()
    src = _PLANT_SLAVE.format(inputs=inputs, outputs=outputs, parameters=PLANT_PARAMETERS)
    return _build(src, "viper_f16", Path(out))


def _build(src: str, module: str, out: Path) -> Path:
    from pythonfmu import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="viper_fmu_") as tmp:
        script = Path(tmp) / f"{module}.py"
        script.write_text(src)
        built = FmuBuilder.build_FMU(script, dest=Path(tmp) / "out")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(built.read_bytes())
    return out


def controller_variables(name: str, options: dict[str, Any] | None = None
                         ) -> tuple[list[str], list[str]]:
    """The inputs and outputs of controller ``name``'s FMU (with ``options`` baked in, which
    say the disturbance channels it reads), in value-reference order; ``ValueError`` for a
    controller outside the process or an option it does not take."""
    from aircraft.states import INPUT_NAMES, STATE_NAMES
    from core.channels import CHANNELS

    e = registry.get("controller", name)
    if e.external:
        raise ValueError(f"controller {name!r} runs outside this process already; allowed: "
                         "one that runs in it")
    refs = sorted({s for t in e.tracks.values() for s in t}, key=STATE_NAMES.index)
    cls = registry.options_class("controller", name)
    asked = cls.from_dict({**e.defaults, **(options or {})}, name=name).disturbance_asked()
    channels = tuple(CHANNELS) if asked is None else asked
    inputs = ([f"x_{s}" for s in STATE_NAMES] + [f"surface_{u}" for u in INPUT_NAMES]
              + [f"u_prev_{u}" for u in INPUT_NAMES] + [f"lim_lo_{u}" for u in INPUT_NAMES]
              + [f"lim_hi_{u}" for u in INPUT_NAMES] + [f"ref_{s}" for s in refs]
              + [f"dist_{c}" for c in channels])
    return inputs, [f"u_{u}" for u in INPUT_NAMES]


def controller_fmu(name: str, out: Path, options: dict[str, Any] | None = None) -> Path:
    """Write controller ``name`` (with ``options`` under the run's) as an FMU at ``out``."""
    from aircraft.states import INPUT_NAMES, STATE_NAMES
    from core.channels import CHANNELS

    inputs, outputs = controller_variables(name, options)
    cls = "Viper" + "".join(p.capitalize() for p in name.replace("-", "_").split("_"))
    src = _CONTROLLER_SLAVE.format(name=name, options=dict(options or {}), inputs=inputs,
                                   outputs=outputs, cls=cls, states=STATE_NAMES,
                                   commands=INPUT_NAMES, channels=tuple(CHANNELS))
    return _build(src, f"viper_{cls.lower()}", Path(out))
