"""The dissertation's linear state-space models, as printed, with the one correction they need.

Models here are continuous time, ``x_dot = A x + B u``, in the units the dissertation prints
(which are not the project's: the F-16 longitudinal model takes thrust in lb and elevator in
DEGREES). :mod:`aircraft.linear_plant` converts to the project's ordering and units at one
boundary; nothing else should use these units.

F-16 longitudinal model, 500 ft/s, 15 000 ft (section 2.4.1.1; the same airframe in 3.2.1-3.2.2)
-----------------------------------------------------------------------------------------------
States ``[h ft, theta rad, v ft/s, alpha rad, q rad/s, delta_t lb, delta_e deg]`` (deviations from
trim), inputs ``[delta_t command lb, delta_e command deg]``. The last two states are the actuators
of 3.2.2: thrust lag 1/(s+1), elevator lag 20.2/(s+20.2).

The printed A has one misprint, fixed in :data:`F16_LONG_A`: the (v, h) entry is printed
``1.074e4`` where the source model (Russell's F-16 linearisation, the dissertation's [34]/[69],
whose manual prints ``1.074e-04``) has ``1.074e-4``. As printed, the matrix has a real pole at
+10.9 rad/s (an altitude-speed divergence doubling every 64 ms) that no aircraft has; with the
fix its poles are the F-16's short period (-0.78 +- 0.73j), phugoid (-0.0036 +- 0.068j), an
altitude pole at ~0 and the two actuators. Physically dv/dh is (dT/dh - dD/dh)/m, of order
1e-4 (ft/s^2)/ft. The printed matrix is kept as :data:`F16_LONG_A_PRINTED` (tests show the
difference). The 5-state B of 3.2.1 prints the elevator->q entry as ``-0.0188`` where the 7-state
A prints ``-1.188e-1``; the 7-state value is the one consistent with the source and with
qbar S c Cm_de / Iyy at this condition (~ -0.11 rad/s^2 per deg), and is the one used.

Pitch model (4.7) of chapter 4 (Cessna-type, 5000 m, 128.2 m/s), for the move-blocking example:
states ``[alpha rad, theta rad, q rad/s]``, input elevator rad, output theta.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm


@dataclass(frozen=True)
class StateSpace:
    """A continuous-time model ``x_dot = A x + B u``, ``y = C x + D u``, with names and units."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    @property
    def n_u(self) -> int:
        return self.B.shape[1]


def discretize(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: ``x[k+1] = Ad x[k] + Bd u[k]`` over ``dt_s``.

    Uses the block-matrix exponential expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]], which
    is exact for a held input and needs no inverse of A (A is singular here: h is an integrator).
    """
    if not dt_s > 0:
        raise ValueError(f"dt_s = {dt_s} must be > 0")
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt_s)
    return E[:n, :n], E[:n, n:]


# ---------------------------------------------------------------------------------------------
# F-16 longitudinal, 500 ft/s, 15 000 ft (section 2.4.1.1)
# ---------------------------------------------------------------------------------------------

F16_LONG_STATES = ("h", "theta", "v", "alpha", "q", "delta_t", "delta_e")
F16_LONG_STATE_UNITS = ("ft", "rad", "ft/s", "rad", "rad/s", "lb", "deg")
F16_LONG_INPUTS = ("delta_t_cmd", "delta_e_cmd")
F16_LONG_INPUT_UNITS = ("lb", "deg")

#: Index of each state of the 7-state model.
LH, LTHETA, LV, LALPHA, LQ, LDT, LDE = range(7)

#: Section 2.4.1.1 exactly as printed (including the 1.074e4 misprint, see the module doc).
F16_LONG_A_PRINTED = np.array([
    [0.0, 500.0, 3.553e-10, -500.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
    [1.074e4, -32.17, -1.321e-2, -2.669, -1.186, 1.565e-3, 3.870e-2],
    [2.076e-6, -3.681e-13, -2.552e-4, -6.761e-1, 9.392e-1, -2.48e-7, -1.437e-3],
    [9.632e-12, 0.0, -1.184e-9, -5.757e-1, -8.741e-1, 0.0, -1.188e-1],
    [0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0],
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -20.20],
])

#: The same with the (v, h) entry corrected to its source value 1.074e-4. Use this one.
F16_LONG_A = F16_LONG_A_PRINTED.copy()
F16_LONG_A[LV, LH] = 1.074e-4

F16_LONG_B = np.array([
    [0.0, 0.0],
    [0.0, 0.0],
    [0.0, 0.0],
    [0.0, 0.0],
    [0.0, 0.0],
    [1.0, 0.0],
    [0.0, 20.20],
])

#: Actuator model of section 3.2.2 (thrust lb, elevator deg), the last two states above.
F16_ACT_A = np.diag([-1.0, -20.20])
F16_ACT_B = np.diag([1.0, 20.20])
ELEVATOR_LAG_RPS = 20.20
THRUST_LAG_RPS = 1.0

#: Table 2.3, in the model's units.
THRUST_MIN_LB = 1000.0
THRUST_MAX_LB = 19000.0
THRUST_RATE_LBPS = 1000.0
ELEVATOR_MIN_DEG = -25.0
ELEVATOR_MAX_DEG = 25.0
ELEVATOR_RATE_DPS = 60.0
ALPHA_MIN_DEG = -20.0
ALPHA_MAX_DEG = 90.0

#: The flight condition the model was linearised about.
F16_LONG_VT_FPS = 500.0
F16_LONG_H_FT = 15000.0


def f16_longitudinal(printed: bool = False) -> StateSpace:
    """The 7-state F-16 longitudinal model with actuators; all states are outputs.

    ``printed=True`` gives the matrix with the dissertation's misprint (unstable, see module doc).
    """
    A = F16_LONG_A_PRINTED if printed else F16_LONG_A
    return StateSpace(
        A=A.copy(), B=F16_LONG_B.copy(), C=np.eye(7), D=np.zeros((7, 2)),
        states=F16_LONG_STATES, inputs=F16_LONG_INPUTS, outputs=F16_LONG_STATES,
        state_units=F16_LONG_STATE_UNITS, input_units=F16_LONG_INPUT_UNITS,
    )


# ---------------------------------------------------------------------------------------------
# Pitch model (4.7), chapter 4
# ---------------------------------------------------------------------------------------------

PITCH_A = np.array([
    [-1.2822, 0.0, 0.98],
    [0.0, 0.0, 1.0],
    [-5.4293, 0.0, -1.8366],
])
PITCH_B = np.array([[-0.3], [0.0], [-17.0]])
PITCH_C = np.array([[0.0, 1.0, 0.0]])
PITCH_D = np.zeros((1, 1))
#: Table 4.2 limits (rad): |theta| <= 20 deg, |elevator| <= 15 deg.
PITCH_THETA_MAX_RAD = np.deg2rad(20.0)
PITCH_ELEVATOR_MAX_RAD = np.deg2rad(15.0)
