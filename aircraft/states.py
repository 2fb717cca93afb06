"""The one state and input ordering of the whole project.

State, the dissertation's 11 (chapter 5.2, 6.2), in JSBSim's sign conventions:

    x = [Vt ft/s, alpha, beta, phi, theta, psi (rad), p, q, r (rad/s), h ft, Pa (engine power, %)]

Input:

    u = [throttle 0..1, elevator, aileron, rudder (rad)]

Surface signs are JSBSim's: positive elevator is trailing edge down (nose-down moment) and
positive rudder yaws left, as in the dissertation's Table 1.1; positive aileron rolls *right*
in JSBSim (measured: +5 deg gives p = +6.9 deg/s), the opposite of Table 1.1. Anything taken
from the dissertation with an aileron in it flips that sign where it enters.

Index with the enums, never with bare numbers: ``x[S.ALPHA]``, ``u[U.ELEVATOR]``.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class S(IntEnum):
    """Index of each state in the state vector."""

    VT = 0
    ALPHA = 1
    BETA = 2
    PHI = 3
    THETA = 4
    PSI = 5
    P = 6
    Q = 7
    R = 8
    H = 9
    PA = 10


class U(IntEnum):
    """Index of each input in the input vector."""

    THROTTLE = 0
    ELEVATOR = 1
    AILERON = 2
    RUDDER = 3


class G(IntEnum):
    """Index of each state in the prediction models' attitude-free form ``z``.

    The Euler angles of ``x`` are singular at theta = +-90 deg, and every pull-up above 30 deg
    from 500 ft/s passes through the vertical (the LQR's own flights: theta 85-90 deg at 5-6 s).
    The dynamics need the attitude only as the direction of gravity in body axes,
    ``g_hat = [-sin theta, sin phi cos theta, cos phi cos theta]`` (a unit vector, turning at
    ``-w`` in body axes), and heading not at all; so the MPCs predict ``z`` and the estimator
    carries a quaternion. :func:`to_gravity_form` / :func:`euler_from_gravity` convert.
    """

    VT = 0
    ALPHA = 1
    BETA = 2
    GX = 3
    GY = 4
    GZ = 5
    P = 6
    Q = 7
    R = 8
    H = 9
    PA = 10


N_X = len(S)
N_U = len(U)
N_G = len(G)

#: Signal names as they appear in logs, metrics and Rerun (lower case, no unit).
STATE_NAMES: tuple[str, ...] = tuple(s.name.lower() for s in S)
INPUT_NAMES: tuple[str, ...] = tuple(u.name.lower() for u in U)

#: Unit of each state and input inside the code.
STATE_UNITS: dict[str, str] = {
    "vt": "ft/s", "alpha": "rad", "beta": "rad", "phi": "rad", "theta": "rad", "psi": "rad",
    "p": "rad/s", "q": "rad/s", "r": "rad/s", "h": "ft", "pa": "%",
}
INPUT_UNITS: dict[str, str] = {
    "throttle": "1", "elevator": "rad", "aileron": "rad", "rudder": "rad",
}

#: States shown and entered in degrees in user-facing places (configs, reports, plots).
ANGLE_STATES = frozenset({"alpha", "beta", "phi", "theta", "psi"})
RATE_STATES = frozenset({"p", "q", "r"})
ANGLE_INPUTS = frozenset({"elevator", "aileron", "rudder"})

DEG = np.pi / 180.0

#: Actuator position limits of the dissertation (Table 5.2), in the project's units.
U_MIN = np.array([0.0, -25.0 * DEG, -21.5 * DEG, -30.0 * DEG])
U_MAX = np.array([1.0, 25.0 * DEG, 21.5 * DEG, 30.0 * DEG])


def state_index(name: str) -> int:
    """Index of a state by its signal name; a clear error for an unknown one."""
    try:
        return STATE_NAMES.index(name)
    except ValueError:
        raise ValueError(
            f"unknown state {name!r}; allowed: {', '.join(STATE_NAMES)}"
        ) from None


def input_index(name: str) -> int:
    """Index of an input by its signal name; a clear error for an unknown one."""
    try:
        return INPUT_NAMES.index(name)
    except ValueError:
        raise ValueError(
            f"unknown input {name!r}; allowed: {', '.join(INPUT_NAMES)}"
        ) from None


def display_unit(name: str) -> str:
    """The unit :func:`to_display` gives ``name`` in."""
    if name in ANGLE_STATES or name in ANGLE_INPUTS:
        return "deg"
    if name in RATE_STATES:
        return "deg/s"
    return STATE_UNITS.get(name) or INPUT_UNITS.get(name, "")


def to_display(name: str, value: float) -> float:
    """Value in user-facing units: degrees for angles, deg/s for rates, else unchanged."""
    if name in ANGLE_STATES or name in RATE_STATES or name in ANGLE_INPUTS:
        return value / DEG
    return value


def gravity_direction(phi: float, theta: float) -> np.ndarray:
    """Unit vector of gravity in body axes for bank ``phi`` and pitch ``theta`` (rad)."""
    return np.array([-np.sin(theta), np.sin(phi) * np.cos(theta), np.cos(phi) * np.cos(theta)])


def to_gravity_form(x: np.ndarray) -> np.ndarray:
    """``z`` (:class:`G` ordering) of a state ``x`` (:class:`S` ordering); drops psi."""
    z = np.empty(N_G)
    z[[G.VT, G.ALPHA, G.BETA]] = x[[S.VT, S.ALPHA, S.BETA]]
    z[G.GX:G.GZ + 1] = gravity_direction(x[S.PHI], x[S.THETA])
    z[[G.P, G.Q, G.R, G.H, G.PA]] = x[[S.P, S.Q, S.R, S.H, S.PA]]
    return z


def euler_from_gravity(g_hat: np.ndarray) -> tuple[float, float]:
    """(phi, theta) rad of a gravity direction in body axes (phi is undefined at the vertical:
    it comes out as whatever atan2 gives there)."""
    gx, gy, gz = g_hat / np.linalg.norm(g_hat)
    return float(np.arctan2(gy, gz)), float(-np.arcsin(np.clip(gx, -1.0, 1.0)))
