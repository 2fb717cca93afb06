"""The offset-free target (dissertation 5.5, eqs. 5.26-5.28): the steady maneuver the
disturbed model holds at the reference.

An aircraft pulling at 40 deg alpha has no steady state: it climbs, slows and turns. What the
tracked signals (alpha, beta, bank) *can* hold still is the quasi-steady maneuver at the
present speed, altitude, pitch and thrust: the body rates and surface positions with which
the disturbed model keeps alpha, beta and bank where the reference puts them::

    0 = alpha_dot = beta_dot = p_dot = q_dot = r_dot      (with the disturbance estimate)
    0 = cos(theta) phi_dot = cos(theta) p + sin(theta) (q sin phi + r cos phi)

six equations in (p, q, r, elevator, aileron, rudder), solved by Newton from the last target
(one or two iterations per control step). Then the throttle and engine power that hold the
speed or recover it (``Vt_dot = vt_rate``, ``Pa_dot = 0``), within 0..1 (a 40 deg pull-up
bleeds speed at full afterburner: the target throttle is then full). Solving the speed apart
keeps a saturated throttle from bending the moment balance; tracking the target throttle
instead of Vt keeps the MPC from trading alpha for speed. The bank equation is multiplied by
cos(theta), so it stays regular through the vertical a pull-up passes, where bank loses its
meaning. Surface positions are kept within the limits in force; where a limit binds (a stall
load) the target is the best the limited surfaces can do (least squares), and
:attr:`Target.residual` says by how much it misses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aircraft import actuators
from aircraft.model import throttle_for_pa
from aircraft.states import N_G, G, U, gravity_direction

#: Columns of the model's continuous Jacobian d zdot / d(z, pos, throttle) for the unknowns.
_UNKNOWN_COLS = [G.P, G.Q, G.R, N_G, N_G + 1, N_G + 2]
_EQ_ROWS = [G.ALPHA, G.BETA, G.P, G.Q, G.R]
_EQ_BLOCK = np.ix_(_EQ_ROWS, _UNKNOWN_COLS)


@dataclass
class Target:
    z: np.ndarray  # (N_G,) target airframe state (gravity form)
    pos: np.ndarray  # (3,) target surface positions = commands, rad
    throttle: float  # the throttle that holds the speed, 0..1 (1 when it cannot)
    residual: float  # max |moment-balance equation| left (rad/s, rad/s^2)
    iterations: int


def solve(f, z_now: np.ndarray, throttle: float, d: np.ndarray, alpha: float, beta: float,
          phi: float, lower: np.ndarray, upper: np.ndarray, guess: Target | None = None,
          iters: int = 3, tol: float = 1e-7, vt_rate: float = 0.0) -> Target:
    """The quasi-steady target at the present Vt, h, Pa and pitch of ``z_now``.

    ``f``: the prediction model's ``(z, pos, throttle, d) -> (zdot, jac)`` returning numpy
    arrays (zdot (N_G,), jac (N_G, N_G + 4)), e.g. :func:`buffered_f`; ``alpha, beta,
    phi``: the references (rad); ``lower, upper``: limits in force on the three surfaces;
    ``vt_rate``: the speed change (ft/s^2) the throttle is to give (0: hold the speed).
    """
    theta = float(-np.arcsin(np.clip(z_now[G.GX], -1.0, 1.0)))
    z = z_now.copy()
    z[G.ALPHA], z[G.BETA] = alpha, beta
    z[G.GX:G.GZ + 1] = gravity_direction(phi, theta)
    if guess is None:
        v = np.zeros(6)
        v[3:] = np.clip(0.0, lower, upper)
    else:
        v = np.concatenate((guess.z[[G.P, G.Q, G.R]], guess.pos))
        z[G.PA], throttle = guess.z[G.PA], guess.throttle
    c, s = np.cos(theta), np.sin(theta)
    sp, cp = np.sin(phi), np.cos(phi)
    res = np.inf
    k = 0
    for k in range(1, iters + 1):  # noqa: B007 - k is reported
        z[[G.P, G.Q, G.R]] = v[:3]
        zdot, jac = f(z, v[3:], throttle, d)
        e = np.append(zdot[_EQ_ROWS], c * v[0] + s * (v[1] * sp + v[2] * cp))
        res = float(np.max(np.abs(e)))
        if res < tol:
            break
        J = np.vstack([jac[_EQ_BLOCK], [c, s * sp, s * cp, 0, 0, 0]])
        try:
            step = np.linalg.solve(J, -e)
        except np.linalg.LinAlgError:  # singular (a surface without effect): least squares
            step = np.linalg.lstsq(J, -e, rcond=None)[0]
        v = v + step
        v[3:] = np.clip(v[3:], lower, upper)
        # speed: the power that gives Vt_dot = vt_rate (thrust rises with power over 0..100),
        # then the throttle whose steady power that is. Not Newton on (Pa, throttle) together:
        # the throttle has no local effect on the dry spool above half throttle nor on the
        # afterburner below it, and from there Newton threw the throttle to full and held it
        dvt_dpa = jac[G.VT, G.PA]
        if dvt_dpa > 1e-9:
            z[G.PA] = float(np.clip(z[G.PA] - (zdot[G.VT] - vt_rate) / dvt_dpa, 0.0, 100.0))
        throttle = throttle_for_pa(z[G.PA])
    z[[G.P, G.Q, G.R]] = v[:3]
    return Target(z, v[3:].copy(), throttle, res, k)


def surface_limits(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The three actuated surfaces' limits out of full input-vector limits."""
    idx = list(actuators.SURFACES)
    assert idx == [U.ELEVATOR, U.AILERON, U.RUDDER]
    return np.asarray(lower)[idx], np.asarray(upper)[idx]


def buffered_f(fn):
    """The prediction model's continuous ``f`` as :func:`solve` calls it: through a buffer
    (numpy in and out, no conversions)."""
    from core.codegen import Buffered

    b = Buffered(fn)
    z, pos, thr, d = (b.arg(n) for n in ("z", "pos", "throttle", "d"))
    zdot, jac = b.out("zdot"), b.out("jac")
    n = zdot.size

    def f(zv, posv, throttle, dv):
        z[:] = zv
        pos[:] = posv
        thr[0] = throttle
        d[:] = dv
        b()
        return zdot.copy(), jac.reshape(-1, n).T.copy()

    return f
