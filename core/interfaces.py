"""What the bridge hands a controller and an estimator, and what they hand back.

A controller never reads the plant: it sees the estimate, the surface positions the sensors
report, the reference and the command it gave last. That keeps the co-sim honest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from aircraft.plant import PlantInfo, SurfaceLimits, Trim
from aircraft.sensors import Measurement, SensorPreset
from core.channels import NO_DISTURBANCE, Disturbance
from core.options import NoOptions, Options
from core.reference import Maneuver, ReferenceSchedule


@dataclass
class ControlInput:
    """Everything a controller may use at one control step."""

    t_s: float
    x_hat: np.ndarray  # (N_X,) state estimate
    surfaces: np.ndarray  # (N_U,) surface positions as the sensors report them
    ref: dict[str, float]  # tracked signal name -> reference value (rad, ft/s, ...)
    u_prev: np.ndarray  # (N_U,) the command held since the last step
    #: the surface limits in force as the actuators report them (None: not reported); a
    #: controller may hold them, or its nominal ones and detect faults itself (chapter 3)
    limits: SurfaceLimits | None = None
    #: what the estimator finds the model missing, by channel (:mod:`core.channels`: "q" is
    #: rad/s^2 on q_dot), as it estimated it this step
    disturbance: Disturbance = NO_DISTURBANCE


@dataclass
class Diagnostics:
    """A controller's or estimator's account of one step, logged with it."""

    iterations: int = 0
    status: str = "ok"  # "ok", or what went wrong: "fallback", "infeasible", "max_iter", ...
    cost: float = float("nan")
    #: for the log's /events: (kind, text), or (kind, text, fields) with ``fields`` a dict of
    #: values logged beside the text, each named in the log's events schema
    #: (:data:`harness.log.EVENTS_SCHEMA`: a ``deadline_miss``'s step, t_step_s, held_steps,
    #: lateness_s)
    events: list[tuple[str, str] | tuple[str, str, dict[str, Any]]] = field(
        default_factory=list)
    extra: dict[str, float] = field(default_factory=dict)
    #: its own wall-clock account of the step, s, by part ("solve": the whole step; the
    #: NMPC's "linearise", "qp"): logged with the bridge's own timings, never in ``extra``
    timing_s: dict[str, float] = field(default_factory=dict)


class Controller(Protocol):
    """A control law stepped every control period by the bridge."""

    name: str

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        """Return the command (N_U,) to hold until the next step, and diagnostics."""
        ...


class EstimatorOutput(NamedTuple):
    """What an estimator returns each step (a NamedTuple: one is made every control step)."""

    x_hat: np.ndarray  # (N_X,) the state estimate at the measurement's time
    #: what it finds the model missing, for offset-free control (dissertation 5.5):
    #: :data:`core.channels.NO_DISTURBANCE` if it estimates none
    disturbance: Disturbance
    diagnostics: Diagnostics


class Estimator(Protocol):
    """Turns measurements (and the commands applied) into a full state estimate."""

    name: str

    def step(self, meas: Measurement, u_applied: np.ndarray) -> EstimatorOutput:
        """The estimate at ``meas.t_s``, its disturbance estimate and its account."""
        ...


@dataclass(frozen=True)
class ControllerContext:
    """What a factory may use to design its controller, all known before the run starts."""

    plant_info: PlantInfo  # what the plant flies: the design model follows its airframe
    trim: Trim
    period_s: float
    schedule: ReferenceSchedule
    maneuver: Maneuver
    sensors: SensorPreset
    #: the component's options (its registry entry's class), checked before the run
    options: Options = field(default_factory=NoOptions)
