"""FMUs of viper's own parts, built with pythonfmu (``viper export-fmu``).

``controller_fmu("lqr", "LQR.fmu")``: any registered controller as an FMI 2.0 co-simulation
FMU whose variables follow :mod:`controllers.fmu`'s naming convention, so the ``fmu``
controller flies it (and another master can: it reads the ``viper_context`` parameter, the
wire protocol's design context, and designs the controller as the bridge would). Its inputs:
every ``x_``, ``surface_``, ``u_prev_``, ``lim_lo_`` and ``lim_hi_`` signal and a ``ref_`` for
every signal the controller's registry entry tracks; its outputs the four ``u_``.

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
        from dataclasses import replace

        from aircraft.plant import SurfaceLimits
        from controllers.base import ControlInput
        from controllers.wire import context_from_json
        from harness import registry

        if not self.viper_context:
            raise RuntimeError("the viper_context parameter is not set")
        ctx = context_from_json(json.loads(self.viper_context))
        ctx = replace(ctx, options={{**OPTIONS, **ctx.options}})
        self._controller = registry.build("controller", CONTROLLER, ctx)
        # the references this run has, where the FMU has an input for them
        self._refs = [(s, INPUTS.index("ref_" + s)) for s in ctx.schedule.signals
                      if "ref_" + s in INPUTS]
        self._limits, self._input = SurfaceLimits, ControlInput

    def do_step(self, current_time, step_size):
        v = self._in.copy()  # x (11), surfaces, u_prev, lim_lo, lim_hi (4 each), refs
        lim = self._limits(v[23:27], v[27:31])
        ref = {{s: float(v[i]) for s, i in self._refs}}
        u, _ = self._controller.step(self._input(current_time, v[:11], v[11:15], ref,
                                                 v[15:19], lim))
        self._out[:] = u
        return True
'''


def controller_variables(name: str) -> tuple[list[str], list[str]]:
    """The inputs and outputs of controller ``name``'s FMU, in value-reference order."""
    from aircraft.states import INPUT_NAMES, STATE_NAMES

    e = registry.get("controller", name)
    refs = sorted({s for t in e.tracks.values() for s in t}, key=STATE_NAMES.index)
    inputs = ([f"x_{s}" for s in STATE_NAMES] + [f"surface_{u}" for u in INPUT_NAMES]
              + [f"u_prev_{u}" for u in INPUT_NAMES] + [f"lim_lo_{u}" for u in INPUT_NAMES]
              + [f"lim_hi_{u}" for u in INPUT_NAMES] + [f"ref_{s}" for s in refs])
    return inputs, [f"u_{u}" for u in INPUT_NAMES]


def controller_fmu(name: str, out: Path, options: dict[str, Any] | None = None) -> Path:
    """Write controller ``name`` (with ``options`` over the run's) as an FMU at ``out``."""
    from pythonfmu import FmuBuilder

    e = registry.get("controller", name)
    if e.external:
        raise ValueError(f"controller {name!r} runs outside this process already; allowed: "
                         "one that runs in it")
    inputs, outputs = controller_variables(name)
    cls = "Viper" + "".join(p.capitalize() for p in name.replace("-", "_").split("_"))
    src = _CONTROLLER_SLAVE.format(name=name, options=dict(options or {}), inputs=inputs,
                                   outputs=outputs, cls=cls)
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="viper_fmu_") as tmp:
        script = Path(tmp) / f"viper_{cls.lower()}.py"
        script.write_text(src)
        built = FmuBuilder.build_FMU(script, dest=Path(tmp) / "out")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(built.read_bytes())
    return out
