"""The plant's surface actuators as a prediction model sees them (CasADi), defined once.

The truth plant (:mod:`aircraft.f16_viper`) runs each surface through: command clipped to the
limits in force -> first-order lag (``lag_rad_s``) -> rate limit on the lag's output -> hard
stop. A model that keeps ``|lag * (cmd - position)|`` within the rate limit never engages the
plant's rate limiter, and then the plant's surface *is* the lag state. So a controller or an
optimal-control problem carries the three surface positions as states and holds two linear
constraints per surface and step:

* position: ``lower <= cmd <= upper`` (the limits in force; the lag keeps the position inside),
* rate: ``-rate <= lag * (cmd - position) <= rate``.

Augmented state ``xa = [x (11, :mod:`aircraft.states`), elevator, aileron, rudder (rad)]``;
input ``u = [throttle, elevator_cmd, aileron_cmd, rudder_cmd]`` (throttle has no actuator: the
engine's spool in the model is its lag).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from aircraft.f16_viper import ACTUATORS
from aircraft.model import F16Model
from aircraft.states import N_U, N_X, U

#: Input index of each actuated surface, in the order of the augmented states.
SURFACES: tuple[int, ...] = tuple(int(a.index) for a in ACTUATORS)
N_ACT = len(SURFACES)
N_XA = N_X + N_ACT
#: Per actuated surface (order of :data:`SURFACES`): lag (rad/s), rate limit (rad/s), stop (rad).
LAG_RAD_S = np.array([a.lag_rad_s for a in ACTUATORS])
RATE_RAD_S = np.array([a.rate_rad_s for a in ACTUATORS])
STOP_RAD = np.array([a.limit_rad for a in ACTUATORS])

assert SURFACES == (U.ELEVATOR, U.AILERON, U.RUDDER)


def augmented_dynamics(f16: F16Model, sym: type = ca.SX) -> ca.Function:
    """``fa(xa[14], u[4]) -> xa_dot[14]``: the airframe driven by the lagged surfaces."""
    xa = sym.sym("xa", N_XA)
    u = sym.sym("u", N_U)
    pos = xa[N_X:]
    u_air = ca.vertcat(u[U.THROTTLE], pos)  # the airframe sees surface positions
    pos_dot = ca.DM(LAG_RAD_S) * (ca.vertcat(*[u[i] for i in SURFACES]) - pos)
    xdot = ca.vertcat(f16.f(xa[:N_X], u_air), pos_dot)
    return ca.Function("f16_actuated", [xa, u], [xdot], ["xa", "u"], ["xa_dot"])


def lag_discrete(dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of the lags over ``dt_s``: per surface,
    ``pos_next = a * pos + (1 - a) * cmd``; returns ``(a, 1 - a)``."""
    a = np.exp(-LAG_RAD_S * dt_s)
    return a, 1.0 - a


def command_for_rate(pos, rate):
    """The command that moves each surface at ``rate`` (rad/s) from ``pos`` (rad): ``pos +
    rate / lag``, since the lag's ``pos_dot = lag (cmd - pos)``. numpy or CasADi.

    With ``|rate|`` within :data:`RATE_RAD_S` the plant's rate limiter stays idle, and a
    command that follows the position this way (sampled fast against the lag) ramps the
    surface at ``rate``: the fastest the plant's actuator moves. A command held over an
    interval ``h`` cannot: the rate decays as the position nears it, to an average of
    ``(1 - exp(-lag h)) / (lag h)`` of its start (0.82 at 20 ms, 0.72 at 35 ms)."""
    lag = ca.DM(LAG_RAD_S) if isinstance(rate, ca.SX | ca.MX) else LAG_RAD_S
    return pos + rate / lag


def surface_rate(pos: np.ndarray, cmd: np.ndarray) -> np.ndarray:
    """Initial rate (rad/s) of each surface towards ``cmd`` from ``pos`` (both per surface):
    the quantity the rate limit bounds."""
    return LAG_RAD_S * (np.asarray(cmd) - np.asarray(pos))
