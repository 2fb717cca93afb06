"""The baseline: LQR with integral action on the JSBSim F-16 linearised along the maneuver.

Design (once, before the run: about 0.1 s with single-threaded BLAS; multi-threaded OpenBLAS
on small matrices on a loaded 2-core machine makes it 5-10x slower):

1. Operating points: the run's trim, and "frozen" pull-up points on a grid of alphas (0..40
   deg) at the trim's Vt and at 0.8 and 0.6 of it
   (:meth:`aircraft.linearize.JSBSimModel.frozen_point`: the pitch rate and elevator that hold
   alpha still, alpha_dot = q_dot = 0, at gamma = 0 and the trim's throttle). One
   linearisation at the 4 deg trim does not fly a 30 deg pull-up: with its gains and
   feedforward alpha stalls out near 21 deg (tests/test_lqr.py), so the gains and the
   operating point are scheduled over alpha and, since a pull-up bleeds speed (500 -> 310 ft/s
   in 10 s), over Vt.
2. At each point, the JSBSim linearisation (:mod:`aircraft.linearize`) reduced to the states a
   tracking law needs, ``[Vt, alpha, beta, phi, p, q, r, Pa]`` (theta, psi and h are left out:
   in a pull-up they drift by design and only enter through gravity, which the operating point
   and the integrators absorb), plus the 20.2 rad/s servos of elevator, aileron and rudder (the
   law sees the surface positions, measured or modelled), plus integrators of the alpha, beta
   and phi errors.
3. Discretised with a zero-order hold at the control period, gains from the discrete Riccati
   equation (``scipy.linalg.solve_discrete_are``), weights by Bryson's rule (below).

Law, every control period::

    u = u_op - K(alpha, Vt) [x - x_op, z],      z += T (y - y_ref)   (inside a band only)

* ``K`` interpolated linearly in the measured alpha within each Vt row, then across rows.
* The alpha reference is shaped by a critically damped second-order filter (3 rad/s): a
  26 deg step asked of the loop at once saturates the elevator and its 60 deg/s rate and
  overshoots towards the F-16's deep-stall region (above 45 deg its nose-down authority is
  marginal); shaped, the same gains reach 30 deg with ~1 % overshoot.
* ``x_op, u_op``: the frozen point at the shaped alpha and the measured Vt (its pitch rate and
  elevator), corrected to first order for the actual thrust (Pa) and for gravity (climbing or
  banked only ``g cos(gamma) cos(phi)`` opposes lift), plus half the shaped alpha rate in q.
* Vt is held at its reference (the trim's unless the maneuver gives one) by throttle through
  the state weight, without an integrator (a 30 deg pull-up bleeds speed that full throttle
  cannot hold; an integrator would only wind up).
* Integrators run only while their surface is not saturated and their error is within 3 deg
  (conditional integration: no wind-up on the big step). The command is clipped to
  ``U_MIN .. U_MAX``.

* Bank: Euler angles are ambiguous through the vertical (a pull-up that loops reads phi =
  180 deg over the top); the law uses the equivalent triple whose bank is nearest the
  reference, and fades the bank error out above 60 deg of pitch, where bank is undefined.

Measured (tests/test_lqr.py, noisy full sensors, 50 Hz): the 30 deg pull-up at 500 ft/s,
15 000 ft rises (10-90 %) in 1.5 s, settles (2 %) in 2.8 s, overshoots 1 %; the same at
400 ft/s, 30 000 ft, and 650 ft/s (which loops) stays within ~2 % overshoot and 3.1 s. The
lateral law tracks bank with aileron and holds beta with rudder: on ``herbst`` it reverses the
heading by 157 deg with |beta| < 2.4 deg, but its roll-out overshoots (final |phi| 15 deg
against the maneuver's 10 deg criterion; ``viper metrics`` checks them).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from aircraft.linearize import PULLUP_VT_FRACTIONS, linearize, pullup_grid
from aircraft.plant import Trim
from aircraft.states import DEG, N_U, U_MAX, U_MIN, S, U
from controllers.options import LQR_ALPHAS_DEG, LqrOptions
from core.interfaces import ControlInput, ControllerContext, Diagnostics
from core.reference import ReferenceSchedule

#: Design states (indices into the project state) and integrated outputs.
DESIGN_STATES = (S.VT, S.ALPHA, S.BETA, S.PHI, S.P, S.Q, S.R, S.PA)
SERVO_INPUTS = (U.ELEVATOR, U.AILERON, U.RUDDER)
TRACKED = (S.ALPHA, S.BETA, S.PHI)
#: Signals this law can follow; a maneuver that references anything else is refused.
ALLOWED_REFS = frozenset({"alpha", "beta", "phi", "vt"})

SERVO_LAG = 20.2  # rad/s (dissertation / Stevens & Lewis)
G0 = 32.174  # ft/s^2

#: Bryson's rule, 1 / (largest acceptable value)^2: design states, servo positions,
#: integrators, inputs.
_Q_STATES = {S.VT: 20.0, S.ALPHA: 2.0 * DEG, S.BETA: 0.5 * DEG, S.PHI: 2.0 * DEG,
             S.P: 20.0 * DEG, S.Q: 2.0 * DEG, S.R: 5.0 * DEG, S.PA: 50.0}
_Q_SERVO = 25.0 * DEG
_Q_INT = {S.ALPHA: 1.5 * DEG, S.BETA: 0.5 * DEG, S.PHI: 1.0 * DEG}  # rad s
_R = {U.THROTTLE: 0.3, U.ELEVATOR: 5.0 * DEG, U.AILERON: 10.0 * DEG, U.RUDDER: 15.0 * DEG}

#: Integrators run only while their error is inside this band (rad): a 26 deg step is the
#: proportional part's job; integrating its transient would only wind up and overshoot.
INTEGRATION_BAND = 3.0 * DEG

#: Share of the shaped alpha rate fed forward into the pitch-rate operating point. All of it
#: over-asks (in a pull-up gamma_dot grows with alpha, so q rises by less than alpha_dot),
#: none of it lags; 0.5 was the best of 0, 0.5, 1 on the 30 deg pull-up (tests/test_lqr.py).
RATE_FF = 0.5


@dataclass(frozen=True)
class GainPoint:
    """One point of the schedule: operating point and discrete LQR gain."""

    alpha: float  # rad
    x_op: np.ndarray  # (N_X,)
    u_op: np.ndarray  # (N_U,)
    K: np.ndarray  # (N_U, n_design + n_servo + n_int)
    closed_loop_radius: float  # spectral radius of the discrete closed loop (< 1)
    #: Operating-point sensitivity: [dq, d_elevator] = op_gain @ [d alpha_dot, d q_dot], the
    #: change of the (q, elevator) that hold alpha when something else (thrust, gravity)
    #: adds ``d alpha_dot``, ``d q_dot``; ``-inv([[da/dq, da/de], [dq/dq, dq/de]])``.
    op_gain: np.ndarray  # (2, 2)
    pa_effect: np.ndarray  # (2,) [d alpha_dot / d Pa, d q_dot / d Pa] (per %)


def _q_matrix() -> tuple[np.ndarray, np.ndarray]:
    q = [1.0 / _Q_STATES[s] ** 2 for s in DESIGN_STATES]
    q += [1.0 / _Q_SERVO**2] * len(SERVO_INPUTS)
    q += [1.0 / _Q_INT[s] ** 2 for s in TRACKED]
    r = [1.0 / _R[u] ** 2 for u in U]
    return np.diag(q), np.diag(r)


def design_model(A: np.ndarray, B: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete design model ``[design states, servo positions, integrators]`` from the full
    continuous linearisation (A 11x11, B 11x4 w.r.t. surface positions)."""
    ix = list(DESIGN_STATES)
    n, k, m = len(ix), len(SERVO_INPUTS), N_U
    nc = n + k
    Ac = np.zeros((nc, nc))
    Bc = np.zeros((nc, m))
    Ac[:n, :n] = A[np.ix_(ix, ix)]
    Bc[:n, U.THROTTLE] = B[ix, U.THROTTLE]
    for i, j in enumerate(SERVO_INPUTS):
        Ac[:n, n + i] = B[ix, j]
        Ac[n + i, n + i] = -SERVO_LAG
        Bc[n + i, j] = SERVO_LAG
    # Exact zero-order hold.
    M = np.zeros((nc + m, nc + m))
    M[:nc, :nc] = Ac * period_s
    M[:nc, nc:] = Bc * period_s
    E = sla.expm(M)
    Ad, Bd = E[:nc, :nc], E[:nc, nc:]
    # Integrators z_{k+1} = z_k + T * (tracked outputs), the same forward sum the law runs.
    ni = len(TRACKED)
    C = np.zeros((ni, nc))
    for i, s in enumerate(TRACKED):
        C[i, ix.index(s)] = 1.0
    Aa = np.block([[Ad, np.zeros((nc, ni))], [period_s * C, np.eye(ni)]])
    Ba = np.vstack([Bd, np.zeros((ni, m))])
    return Aa, Ba


def lqr_gain(Aa: np.ndarray, Ba: np.ndarray) -> tuple[np.ndarray, float]:
    """Discrete LQR gain for the design model, and the closed loop's spectral radius."""
    Q, R = _q_matrix()
    P = sla.solve_discrete_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    rho = float(np.max(np.abs(np.linalg.eigvals(Aa - Ba @ K))))
    return K, rho


def design_schedule(trim: Trim, period_s: float, alphas_deg=LQR_ALPHAS_DEG,
                    vt_fractions=PULLUP_VT_FRACTIONS, scheduled: bool = True,
                    ) -> list[list[GainPoint]]:
    """Gain points: one row per airspeed (the trim's and fractions of it, highest last), each
    a list sorted by alpha. The trim's row holds the trim itself and frozen pull-up points at
    ``alphas_deg`` (:func:`aircraft.linearize.pullup_grid`); the slower rows hold frozen points
    only. Unscheduled: the trim point alone."""
    vt = float(trim.x[S.VT])
    grid = pullup_grid(trim.x, trim.u, alphas_deg, vt_fractions) if scheduled else [(vt, [])]
    rows = []
    for row_vt, frozen in grid:
        # the trim's own airspeed has the trim as a point
        pts = [(trim.x.copy(), trim.u.copy())] if row_vt == vt else []
        pts += list(frozen)
        row = []
        for x0, u0 in sorted(pts, key=lambda p: p[0][S.ALPHA]):
            lin = linearize(x0, u0)
            K, rho = lqr_gain(*design_model(lin.A, lin.B, period_s))
            if not rho < 1.0:
                raise RuntimeError(
                    f"LQR design at alpha = {x0[S.ALPHA] / DEG:.1f} deg, vt = {x0[S.VT]:.0f} "
                    f"ft/s is not stabilising (closed-loop radius {rho:.4f})")
            J = np.array([[lin.A[S.ALPHA, S.Q], lin.B[S.ALPHA, U.ELEVATOR]],
                          [lin.A[S.Q, S.Q], lin.B[S.Q, U.ELEVATOR]]])
            pa = np.array([lin.A[S.ALPHA, S.PA], lin.A[S.Q, S.PA]])
            row.append(GainPoint(float(x0[S.ALPHA]), x0, u0, K, rho, -np.linalg.inv(J), pa))
        if row:
            rows.append(row)
    return rows


class _Row:
    """One airspeed of the schedule, interpolated in alpha (held at the ends)."""

    def __init__(self, pts: list[GainPoint]) -> None:
        self.vt = float(pts[0].x_op[S.VT])
        self.alphas = np.array([p.alpha for p in pts])
        self.K = np.stack([p.K for p in pts])
        self.q_op = np.array([p.x_op[S.Q] for p in pts])
        self.e_op = np.array([p.u_op[U.ELEVATOR] for p in pts])
        self.op_gain = np.stack([p.op_gain for p in pts])
        self.pa_effect = np.stack([p.pa_effect for p in pts])

    def at(self, table: np.ndarray, a: float) -> np.ndarray:
        al = self.alphas
        if len(al) == 1 or a <= al[0]:
            return table[0]
        if a >= al[-1]:
            return table[-1]
        i = int(np.searchsorted(al, a)) - 1
        w = (a - al[i]) / (al[i + 1] - al[i])
        return (1.0 - w) * table[i] + w * table[i + 1]


class LQRController:
    """Gain-scheduled LQR with integral action (:class:`core.interfaces.Controller`)."""

    name = "lqr"

    def __init__(self, trim: Trim, period_s: float, rows: list[list[GainPoint]],
                 vt_ref_default: float, ref_filter_rad_s: float = 0.0) -> None:
        self.period_s = float(period_s)
        self.points = [p for r in rows for p in r]
        self._rows = [_Row(r) for r in rows]
        self._vts = np.array([r.vt for r in self._rows])
        self._trim = trim
        self._vt_ref = vt_ref_default
        self._z = np.zeros(len(TRACKED))
        self._servo = trim.u[list(SERVO_INPUTS)].copy()  # model of the surfaces if unmeasured
        self._servo_decay = float(np.exp(-SERVO_LAG * period_s))
        self._is = list(SERVO_INPUTS)
        # Integrator i stops while its surface is saturated: alpha-elevator, beta-rudder,
        # phi-aileron.
        self._int_surface = (U.ELEVATOR, U.RUDDER, U.AILERON)
        # Alpha command shaping: a critically damped second-order filter (exact ZOH).
        self._wf = float(ref_filter_rad_s)
        self._af = np.array([trim.x[S.ALPHA], 0.0])  # shaped alpha ref, its rate
        if self._wf > 0:
            w = self._wf
            Fc = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
            Gc = np.array([0.0, w * w])
            M = np.zeros((3, 3))
            M[:2, :2], M[:2, 2] = Fc * period_s, Gc * period_s
            E = sla.expm(M)
            self._F, self._G = E[:2, :2], E[:2, 2]

    def _lookup(self, name: str, a: float, vt: float) -> np.ndarray:
        """Table ``name`` at (alpha, vt): linear in alpha within a row, then across rows."""
        rows, vts = self._rows, self._vts
        if len(rows) == 1 or vt <= vts[0]:
            r = rows[0]
            return r.at(getattr(r, name), a)
        if vt >= vts[-1]:
            r = rows[-1]
            return r.at(getattr(r, name), a)
        i = int(np.searchsorted(vts, vt)) - 1
        w = (vt - vts[i]) / (vts[i + 1] - vts[i])
        lo, hi = rows[i], rows[i + 1]
        return (1.0 - w) * lo.at(getattr(lo, name), a) + w * hi.at(getattr(hi, name), a)

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        t0 = time.perf_counter()
        x = inp.x_hat
        ref = inp.ref
        a_cmd = ref.get("alpha", self._trim.x[S.ALPHA])
        if self._wf > 0:  # the law follows the shaped alpha; its rate is fed forward in q
            a_ref, a_ref_rate = self._af
            self._af = self._F @ self._af + self._G * a_cmd
        else:
            a_ref, a_ref_rate = a_cmd, 0.0
        y_ref = np.array([a_ref, ref.get("beta", 0.0), ref.get("phi", 0.0)])
        vt_ref = ref.get("vt", self._vt_ref)
        # Surfaces: the measured positions, or the servo model of the commands given.
        meas = inp.surfaces[self._is]
        self._servo = self._servo_decay * self._servo + (1 - self._servo_decay) * (
            inp.u_prev[self._is])
        servo = np.where(np.isfinite(meas), meas, self._servo)
        vt = float(x[S.VT])
        # Operating point at the reference alpha and the present airspeed: the pitch rate and
        # elevator that hold it. The frozen points are at the trim's thrust, gamma = 0, phi = 0;
        # the actual thrust (through Pa) and gravity, of which only g cos(gamma) cos(phi)
        # opposes lift when climbing or banked, shift that (q, elevator) by the points'
        # linear sensitivities.
        a, b, ph, th = x[S.ALPHA], x[S.BETA], x[S.PHI], x[S.THETA]
        # Euler angles are ambiguous: (phi, theta, psi) and (phi + pi, pi - theta, psi + pi)
        # are the same attitude, and JSBSim switches between them through the vertical (over
        # the top of a loop phi jumps by 180 deg). Use the one whose bank is nearest the
        # reference, so a pull-up through the vertical is not read as a 180 deg bank error.
        e_ph = (ph - y_ref[2] + math.pi) % (2 * math.pi) - math.pi
        if abs(e_ph) > 0.5 * math.pi:
            ph, th = ph + math.pi, math.pi - th
            e_ph = (ph - y_ref[2] + math.pi) % (2 * math.pi) - math.pi
        # Near the vertical bank is undefined (phi swings at any yaw rate): fade the bank error
        # out above 60 deg of pitch, and let its integrator wait.
        bank_weight = min(1.0, abs(math.cos(th)) / 0.5)
        e_ph *= bank_weight
        sin_gamma = (math.cos(a) * math.cos(b) * math.sin(th)
                     - (math.sin(ph) * math.sin(b) + math.cos(ph) * math.sin(a) * math.cos(b))
                     * math.cos(th))
        cos_gamma = math.sqrt(max(0.0, 1.0 - sin_gamma * sin_gamma))
        d_pa = x[S.PA] - self._trim.x[S.PA]
        pa_eff = self._lookup("pa_effect", a_ref, vt)
        d_rates = np.array([pa_eff[0] * d_pa + G0 / vt * (cos_gamma * math.cos(ph) - 1.0),
                            pa_eff[1] * d_pa])
        dq_op, de_op = self._lookup("op_gain", a_ref, vt) @ d_rates
        q_op = float(self._lookup("q_op", a_ref, vt)) + dq_op + RATE_FF * a_ref_rate
        e_op = float(self._lookup("e_op", a_ref, vt)) + de_op
        dx = np.array([
            vt - vt_ref, x[S.ALPHA] - a_ref, x[S.BETA] - y_ref[1], e_ph,
            x[S.P], x[S.Q] - q_op, x[S.R], x[S.PA] - self._trim.x[S.PA],
        ])
        u_op = self._trim.u.copy()
        u_op[U.ELEVATOR] = e_op
        dservo = servo - u_op[self._is]
        sched = float(x[S.ALPHA])
        K = self._lookup("K", sched, vt)
        u_raw = u_op - K @ np.concatenate([dx, dservo, self._z])
        u = np.clip(u_raw, U_MIN, U_MAX)
        # Conditional integration: an integrator whose surface is pinned, or whose error is
        # still a transient, waits.
        err = np.array([x[S.ALPHA] - a_ref, x[S.BETA] - y_ref[1], e_ph])
        run_int = (True, True, bank_weight == 1.0)
        for i, s in enumerate(self._int_surface):
            if run_int[i] and u[s] == u_raw[s] and abs(err[i]) < INTEGRATION_BAND:
                self._z[i] += self.period_s * err[i]
        d = Diagnostics(
            timing_s={"solve": time.perf_counter() - t0},
            status="ok" if np.array_equal(u[1:], u_raw[1:]) else "saturated",
            extra={"alpha_shaped_deg": a_ref / DEG, "sched_alpha_deg": sched / DEG,
                   "z_alpha_deg_s": self._z[0] / DEG, "elevator_ff_deg": e_op / DEG,
                   "q_ff_dps": q_op / DEG},
        )
        return u, d


def make_lqr(trim: Trim, period_s: float, schedule: ReferenceSchedule,
             options: LqrOptions | dict | None = None) -> LQRController:
    """Design the LQR for a run: linearise JSBSim about ``trim`` (and along the pull-up).

    ``options``: :class:`controllers.options.LqrOptions` (or its dict).
    """
    o = LqrOptions.of(options)
    if not (period_s > 0 and np.isfinite(period_s)):
        raise ValueError(f"control period {period_s} s must be a positive number")
    unsupported = set(schedule.signals) - ALLOWED_REFS
    if unsupported:
        raise ValueError(f"the LQR cannot track {sorted(unsupported)}; it tracks "
                         f"{sorted(ALLOWED_REFS)}")
    rows = design_schedule(trim, period_s, o.alphas_deg, o.vt_fractions, o.scheduled)
    return LQRController(trim, period_s, rows, trim.x[S.VT], o.ref_filter_rad_s)


def make(ctx: ControllerContext) -> LQRController:
    """The registry's factory ("lqr"): designs on the JSBSim F-16 (airframe "f16-6dof") only."""
    if ctx.plant_info.airframe != "f16-6dof":
        raise ValueError(f"the LQR is designed on the JSBSim F-16 (airframe f16-6dof), not "
                         f"airframe {ctx.plant_info.airframe!r}")
    return make_lqr(ctx.trim, ctx.period_s, ctx.schedule, ctx.options)
