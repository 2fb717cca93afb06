"""The estimator that needs no model: the measurement is the estimate. (Estimators with a model,
such as the UKF of the NMPC chapters, get modules of their own.)"""

from __future__ import annotations

import numpy as np

from aircraft.sensors import Measurement
from aircraft.states import STATE_NAMES
from core.channels import NO_DISTURBANCE
from core.interfaces import ControllerContext, Diagnostics, EstimatorOutput


class Passthrough:
    """The measured state is the estimate; refuses a preset that leaves states unmeasured."""

    name = "passthrough"
    #: It has nothing to report, so one account serves every step (it is on the bridge's hot
    #: path: a new Diagnostics costs ~0.4 us a step)
    _nothing = Diagnostics()

    def step(self, meas: Measurement, u_applied: np.ndarray) -> EstimatorOutput:
        return EstimatorOutput(meas.x, NO_DISTURBANCE, self._nothing)


def make(ctx: ControllerContext) -> Passthrough:
    """The registry's factory ("passthrough")."""
    measured = ctx.sensors.measured
    missing = [n for i, n in enumerate(STATE_NAMES) if i not in measured]
    if missing:
        raise ValueError(
            f"sensor preset {ctx.sensors.name!r} does not measure {', '.join(missing)}; the "
            "passthrough estimator needs every state: use --sensors full or truth, or an "
            "estimator that reconstructs the rest"
        )
    return Passthrough()
