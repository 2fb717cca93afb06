"""Unscented Kalman filter (dissertation 5.5, 6.4) on the CasADi F-16, with disturbance states.

filterpy's ``UnscentedKalmanFilter`` with Merwe's scaled sigma points, on the prediction
model's discrete step over one control period:

* state ``e`` (:class:`E`): Vt, alpha, beta, p, q, r, h, Pa, the attitude as a unit
  quaternion (body to NED, scalar first: Euler angles are singular in the vertical a pull-up
  passes through) and the disturbances the offset-free MPC needs, constant in the model
  (random walks through the process noise), added to the derivatives of their channels;
* process: one midpoint step of :func:`core.prediction.build`'s continuous dynamics
  with the surfaces lagging from their last sensed positions towards the held command; all
  sigma points in ONE call of a mapped, compiled CasADi function;
* measurements: the sensor preset's states with its noise; bank and heading innovations are
  wrapped to +-pi, and their noise grows as 1/cos(theta) in the vertical, where a heading or
  bank reading carries no information.

filterpy 2.0.0 recomputes the sigma points from the predicted covariance after every
``predict`` (the change filterpy issue #218 reports: Cholesky failures of a covariance that
drifted from symmetric positive definite in long runs). Here the covariance is symmetrised
after every predict and update and its square root falls back to an eigenvalue-floored one
where Cholesky fails (counted in the diagnostics; tests fly long noisy runs without one).

Logged each step (``Diagnostics.extra``): the normalised innovation squared (NIS), every
innovation, the standard deviation of every state, and the disturbance estimates.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg import cholesky

from aircraft import actuators
from aircraft.states import DEG, N_G, N_U, N_X, STATE_NAMES, G, S, U
from core.channels import CHANNELS, Disturbance
from core.codegen import Buffered, compiled
from core.interfaces import ControllerContext, Diagnostics, EstimatorOutput, Measurement
from core.prediction import build
from estimators.options import ERROR_UNITS, UkfOptions
from estimators.ukf_state import N_E, E

_QUAT = slice(E.Q0, E.Q3 + 1)
#: G-form states that are also estimator states, in pairs (G index, E index).
_SHARED = [(G.VT, E.VT), (G.ALPHA, E.ALPHA), (G.BETA, E.BETA), (G.P, E.P), (G.Q, E.Q),
           (G.R, E.R), (G.H, E.H), (G.PA, E.PA)]


def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    c1, s1 = np.cos(phi / 2), np.sin(phi / 2)
    c2, s2 = np.cos(theta / 2), np.sin(theta / 2)
    c3, s3 = np.cos(psi / 2), np.sin(psi / 2)
    return np.array([c1 * c2 * c3 + s1 * s2 * s3, s1 * c2 * c3 - c1 * s2 * s3,
                     c1 * s2 * c3 + s1 * c2 * s3, c1 * c2 * s3 - s1 * s2 * c3])


def euler_from_quaternion(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions -> (..., 3) phi, theta, psi (psi in -pi..pi)."""
    q0, q1, q2, q3 = (q[..., i] for i in range(4))
    phi = np.arctan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    theta = np.arcsin(np.clip(2 * (q0 * q2 - q3 * q1), -1.0, 1.0))
    psi = np.arctan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    return np.stack([phi, theta, psi], axis=-1)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def process_model(aero: str, channels: tuple[G, ...], dt_s: float) -> ca.Function:
    """``fx(e, u, pos0) -> e_next``: one midpoint step of ``dt_s`` with the command ``u`` held
    and the surfaces lagging from ``pos0`` towards it (exact)."""
    pm = build(aero, channels)
    nd = len(channels)
    e = ca.SX.sym("e", N_E + nd)
    u = ca.SX.sym("u", N_U)
    pos0 = ca.SX.sym("pos0", actuators.N_ACT)
    cmd = ca.vertcat(*[u[i] for i in actuators.SURFACES])
    lag = ca.DM(actuators.LAG_RAD_S)
    d = e[N_E:]

    def deriv(x, pos):
        qt = x[_QUAT]
        q0, q1, q2, q3 = qt[0], qt[1], qt[2], qt[3]
        g_hat = ca.vertcat(2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1),
                           q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)
        z = ca.SX.zeros(N_G)
        for gi, ei in _SHARED:
            z[gi] = x[ei]
        z[G.GX:G.GZ + 1] = g_hat
        zdot, _ = pm.f(z, pos, u[U.THROTTLE], d)
        p, q, r = x[E.P], x[E.Q], x[E.R]
        qdot = 0.5 * ca.vertcat(-q1 * p - q2 * q - q3 * r, q0 * p + q2 * r - q3 * q,
                                q0 * q + q3 * p - q1 * r, q0 * r + q1 * q - q2 * p)
        out = ca.SX.zeros(N_E + nd)
        for gi, ei in _SHARED:
            out[ei] = zdot[gi]
        out[_QUAT] = qdot
        return out

    h = dt_s

    def pos_at(t):
        return cmd + (pos0 - cmd) * ca.exp(-lag * t)

    # the explicit midpoint rule: over one control period (0.02 s) its error, (lambda h)^3 / 6
    # with the airframe's fastest modes at a few rad/s, is 1e-5 of a step, far inside the
    # process noise; RK4 would cost twice the model evaluations for 35 sigma points
    k1 = deriv(e, pos0)
    k2 = deriv(e + h / 2 * k1, pos_at(h / 2))
    nxt = e + h * k2
    qn = nxt[_QUAT]
    nxt[_QUAT] = qn / ca.norm_2(qn)
    # keep sigma points where the model is defined: the engine's power scale, a flying speed
    nxt[E.PA] = ca.fmin(ca.fmax(nxt[E.PA], 0.0), 100.0)
    nxt[E.VT] = ca.fmax(nxt[E.VT], 100.0)
    return ca.Function("ukf_fx", [e, u, pos0], [nxt], ["e", "u", "pos0"], ["e_next"])


class _Ukf(UnscentedKalmanFilter):
    """filterpy's filter with the sigma points propagated in one compiled call and the
    measurement function evaluated on all sigma points at once."""

    def __init__(self, n: int, nz: int, dt: float, fx_call: Buffered, hx_all, points,
                 z_angles: np.ndarray) -> None:
        points.sqrt = self._sqrt  # the sigma points' square root, made robust
        super().__init__(n, nz, dt, hx=None, fx=None, points=points, sqrt_fn=self._sqrt,
                         x_mean_fn=self._x_mean, z_mean_fn=self._z_mean,
                         residual_z=self._residual_z)
        self._fx = fx_call
        self._fx_e = fx_call.arg("e").reshape(-1, n)
        self._fx_out = fx_call.out("e_next").reshape(-1, n)
        self._hx_all = hx_all
        self._zang = z_angles  # bool (nz,): wrap these innovations
        self.sqrt_fallbacks = 0

    # -- numerics kept symmetric positive definite (filterpy issue #218) -------------------
    def _sqrt(self, P: np.ndarray) -> np.ndarray:
        P = 0.5 * (P + P.T)
        try:
            return cholesky(P)
        except np.linalg.LinAlgError:
            self.sqrt_fallbacks += 1
            w, V = np.linalg.eigh(P)
            w = np.maximum(w, 1e-12 * max(1.0, float(w.max())))
            return (V * np.sqrt(w)).T

    @staticmethod
    def _x_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
        x = Wm @ sigmas
        q = x[_QUAT]
        x[_QUAT] = q / np.linalg.norm(q)
        return x

    def _z_mean(self, sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
        z = Wm @ sigmas
        a = self._zang
        z[a] = np.arctan2(Wm @ np.sin(sigmas[:, a]), Wm @ np.cos(sigmas[:, a]))
        return z

    def _residual_z(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        y = np.subtract(a, b)
        y[..., self._zang] = _wrap(y[..., self._zang])
        return y

    # -- filterpy hooks ---------------------------------------------------------------------
    def compute_process_sigmas(self, dt, fx=None, **fx_args) -> None:
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self._fx_e[:] = sigmas
        self._fx()
        self.sigmas_f = self._fx_out.copy()

    def predict(self, dt=None, UT=None, fx=None, **fx_args) -> None:
        super().predict(dt, UT, fx, **fx_args)
        self.P = 0.5 * (self.P + self.P.T)

    def update(self, z, R=None, UT=None, hx=None, **hx_args) -> None:
        sigmas_h = self._hx_all(self.sigmas_f)
        # filterpy's unscented_transform with a residual function loops over the sigma
        # points; the wrapped residual works on all of them at once
        zp = self._z_mean(sigmas_h, self.Wm)
        dz = self._residual_z(sigmas_h, zp)
        S = (dz * self.Wc[:, None]).T @ dz + (self.R if R is None else R)
        self.S = S
        self.SI = np.linalg.inv(S)
        dx = self.sigmas_f - self.x
        Pxz = (dx * self.Wc[:, None]).T @ dz
        self.K = Pxz @ self.SI
        self.y = self._residual_z(z, zp)
        self.x = self.x + self.K @ self.y
        q = self.x[_QUAT]
        self.x[_QUAT] = q / np.linalg.norm(q)
        self.P = self.P - self.K @ S @ self.K.T
        self.P = 0.5 * (self.P + self.P.T)
        self.z = np.array(z)


#: Process noise (1 sigma per sqrt(s)) of each estimator state, and of each disturbance.
_Q_STATE = {E.VT: 2.0, E.ALPHA: 0.2 * DEG, E.BETA: 0.2 * DEG, E.P: 2.0 * DEG,
            E.Q: 2.0 * DEG, E.R: 2.0 * DEG, E.H: 5.0, E.PA: 2.0}
_Q_QUAT = 0.02 * DEG
#: Innovations beyond this many standard deviations are not used (counted as "gated").
GATE_SIGMA = 6.0
_Q_DIST = {"alpha": 0.5 * DEG, "beta": 0.5 * DEG, "p": 5.0 * DEG, "q": 2.0 * DEG,
           "r": 2.0 * DEG, "vt": 2.0}


class Ukf:
    """The estimator (:class:`core.interfaces.Estimator`)."""

    name = "ukf"

    def __init__(self, period_s: float, measured: tuple[S, ...], state_std: np.ndarray,
                 x_init: np.ndarray, channels: tuple[str, ...], aero: str = "tables",
                 initial_std: dict[str, float] | None = None,
                 initial_error: dict[str, float] | None = None) -> None:
        self.period_s = float(period_s)
        # The plant's Pa reading is a definition (50 n2^2 + 50 x the afterburner command, which
        # JSBSim lights at once while N2 still spools) that the model's engine, whose Pa is
        # what its thrust follows, does not share in afterburner transients (up to 50 % apart):
        # the filter keeps the model's Pa, driven by the known throttle, and ignores the reading.
        self.measured = tuple(S(m) for m in measured if m != S.PA)
        self.channels = tuple(channels)
        nd = len(channels)
        n = N_E + nd
        self.n = n
        gch = tuple(CHANNELS[c] for c in channels)
        fx = process_model(aero, gch, self.period_s)
        n_sigma = 2 * n + 1
        mapped = fx.map(n_sigma)
        ins = mapped.mx_in()
        fxm = ca.Function(f"ukf_fx{n_sigma}_{aero}", ins, mapped.call(ins), ["e", "u", "pos0"],
                          ["e_next"])
        c = compiled(fxm)
        self.codegen = c.mode
        self._fx = Buffered(c.fn)
        self._fx_u = self._fx.arg("u").reshape(n_sigma, N_U)
        self._fx_pos = self._fx.arg("pos0").reshape(n_sigma, actuators.N_ACT)
        self._z_idx = list(self.measured)
        self._z_ang = np.array([m in (S.PHI, S.PSI) for m in self.measured])
        self._R0 = np.diag(np.square(np.maximum(state_std[self._z_idx], 1e-6)))
        points = MerweScaledSigmaPoints(n, alpha=0.3, beta=2.0, kappa=0.0)
        self.f = _Ukf(n, len(self._z_idx), self.period_s, self._fx, self._h, points,
                      self._z_ang)
        q = np.zeros(n)
        for k, v in _Q_STATE.items():
            q[k] = v
        q[_QUAT] = _Q_QUAT
        for j, ch in enumerate(channels):
            q[N_E + j] = _Q_DIST[ch]
        self.f.Q = np.diag(np.square(q)) * self.period_s
        self._x_init = np.asarray(x_init, float)
        self._init_std = dict(initial_std or {})
        self._init_err = {}
        for k, v in (initial_error or {}).items():  # "alpha_deg": 3, "vt_fps": 30, ...
            name, _, unit = k.rpartition("_")
            if name not in STATE_NAMES or unit not in ERROR_UNITS:
                raise ValueError(f"ukf initial_error key {k!r}: a state name with its unit, "
                                 "e.g. alpha_deg, q_dps, vt_fps, h_ft")
            self._init_err[STATE_NAMES.index(name)] = float(v) * (DEG if unit in ("deg", "dps")
                                                                 else 1.0)
        self.reset()

    def reset(self) -> None:
        self._started = False
        self.gated = 0
        self._pos: np.ndarray | None = None
        self._psi = 0.0

    def _start(self, meas: Measurement) -> None:
        """First estimate: the measured states, the trim's for the rest."""
        x = self._x_init.copy()
        got = np.isfinite(meas.x)
        x[got] = meas.x[got]
        for i, v in self._init_err.items():  # a deliberately wrong start (tests, studies)
            x[i] += v
        e = np.zeros(self.n)
        for s, ei in ((S.VT, E.VT), (S.ALPHA, E.ALPHA), (S.BETA, E.BETA), (S.P, E.P),
                      (S.Q, E.Q), (S.R, E.R), (S.H, E.H), (S.PA, E.PA)):
            e[ei] = x[s]
        e[_QUAT] = quaternion_from_euler(x[S.PHI], x[S.THETA], x[S.PSI])
        self._psi = float(x[S.PSI])
        sd = np.zeros(self.n)
        for k, v in {E.VT: 10.0, E.ALPHA: 1.0 * DEG, E.BETA: 1.0 * DEG, E.P: 2.0 * DEG,
                     E.Q: 2.0 * DEG, E.R: 2.0 * DEG, E.H: 50.0, E.PA: 5.0}.items():
            sd[k] = v
        sd[_QUAT] = 0.01
        for j in range(len(self.channels)):
            sd[N_E + j] = 2.0 * DEG
        for name, v in self._init_std.items():
            sd[_std_index(name, self.channels)] = v
        self.f.x = e
        self.f.P = np.diag(np.square(sd))
        self._started = True

    def _h(self, sigmas: np.ndarray) -> np.ndarray:
        """Measurements of all sigma points (n_sigma, nz)."""
        eul = euler_from_quaternion(sigmas[:, _QUAT])
        cols = []
        for m in self.measured:
            if m in (S.PHI, S.THETA, S.PSI):
                cols.append(eul[:, m - S.PHI])
            else:
                cols.append(sigmas[:, _E_OF[m]])
        return np.stack(cols, axis=1)

    def step(self, meas: Measurement, u_applied: np.ndarray) -> EstimatorOutput:
        t0 = time.perf_counter()
        pos_now = np.asarray(meas.surfaces)[list(actuators.SURFACES)]
        if not self._started:
            self._start(meas)
        else:
            self._fx_u[:] = u_applied
            self._fx_pos[:] = np.where(np.isfinite(self._pos), self._pos, u_applied[1:])
            self.f.predict()
        self._pos = pos_now
        z = meas.x[self._z_idx]
        theta = float(euler_from_quaternion(self.f.x[_QUAT])[1])
        R = self._R0.copy()
        vert = 1.0 / max(abs(np.cos(theta)), 0.02) ** 2  # bank and heading fade at 90 deg
        R[self._z_ang, self._z_ang] *= vert
        x_pr, P_pr = self.f.x.copy(), self.f.P.copy()
        self.f.update(z, R=R)
        # Innovation gate: a reading GATE_SIGMA standard deviations off what the filter expects
        # is not used this step (heading and bank over the top of a loop swing by 180 deg in
        # a few steps: no linearisation of that helps)
        out = np.abs(self.f.y) > GATE_SIGMA * np.sqrt(np.diag(self.f.S))
        gated = int(out.sum())
        if gated:
            R[out, out] = 1e12
            self.f.x, self.f.P = x_pr, P_pr
            self.f.update(z, R=R)
            self.gated += gated
        e = self.f.x
        eul = euler_from_quaternion(e[_QUAT])
        self._psi = self._psi + float(_wrap(eul[2] - self._psi))  # continuous heading
        x = np.empty(N_X)
        for s, ei in ((S.VT, E.VT), (S.ALPHA, E.ALPHA), (S.BETA, E.BETA), (S.P, E.P),
                      (S.Q, E.Q), (S.R, E.R), (S.H, E.H), (S.PA, E.PA)):
            x[s] = e[ei]
        x[S.PHI], x[S.THETA], x[S.PSI] = eul[0], eul[1], self._psi
        y = self.f.y
        nis = float(y @ self.f.SI @ y)
        sd = np.sqrt(np.maximum(np.diag(self.f.P), 0.0))
        extra = {"nis": nis, "sqrt_fallbacks": float(self.f.sqrt_fallbacks),
                 "gated": float(gated), "gated_total": float(self.gated)}
        for m, v in zip(self.measured, y, strict=True):
            extra[f"innov_{STATE_NAMES[m]}"] = float(v)
        for ei in E:
            extra[f"sd_{ei.name.lower()}"] = float(sd[ei])
        for j, c in enumerate(self.channels):
            extra[f"d_{c}"] = float(e[N_E + j])
            extra[f"sd_d_{c}"] = float(sd[N_E + j])
        return EstimatorOutput(x, Disturbance(self.channels, e[N_E:].copy()),
                               Diagnostics(extra=extra,
                                           timing_s={"solve": time.perf_counter() - t0}))


_E_OF = {S.VT: E.VT, S.ALPHA: E.ALPHA, S.BETA: E.BETA, S.P: E.P, S.Q: E.Q, S.R: E.R,
         S.H: E.H, S.PA: E.PA}


def _std_index(name: str, channels: tuple[str, ...]) -> int:
    if name.startswith("d_") and name[2:] in channels:
        return N_E + channels.index(name[2:])
    try:
        return E[name.upper()]
    except KeyError:
        raise ValueError(f"ukf initial_std key {name!r}; allowed: "
                         f"{', '.join(e.name.lower() for e in E)}, d_<channel>") from None


def make(ctx: ControllerContext) -> Ukf:
    """Factory: the UKF for the context's sensor preset (:class:`estimators.options.UkfOptions`)."""
    o = UkfOptions.of(ctx.options)
    p = ctx.sensors
    return Ukf(ctx.period_s, p.measured, p.state_std, ctx.trim.x, o.channels(p.name), o.aero,
               o.initial_std, o.initial_error)
