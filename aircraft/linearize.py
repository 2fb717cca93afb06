"""Numerical linearisation of the JSBSim F-16 (viper definition) about any flight condition.

``f(x, u)`` is evaluated on a dedicated ``FGFDMExec``: the state is written as initial
conditions (attitude first, then body velocities, so JSBSim keeps exactly the alpha, beta and
Vt asked for), the surfaces and throttle as commands, and ``run_ic()`` runs every model once
without advancing time. The derivatives are then read from JSBSim's own outputs of that pass:

* ``accelerations/[uvw]dot-ft_sec2`` -> Vt_dot, alpha_dot, beta_dot (equations 1.25-1.27);
  ``aero/alphadot-rad_sec`` is not used, it is computed before the accelerations in JSBSim's
  model order and so lags by one pass;
* ``accelerations/[pqr]dot-rad_sec2`` -> p_dot, q_dot, r_dot;
* Euler angle rates from p, q, r (equations 1.4-1.6), h_dot = -``velocities/v-down-fps``.

This is cleaner than differencing a short time step: no integration error, no actuator or
engine transient, and the derivative is exactly the one JSBSim integrates.

Nothing that came before changes a number: ``f(x, u)`` is a function of ``(x, u)`` alone, and
a linearisation or a frozen point of its point alone, to the bit. JSBSim's initial-condition
object keeps the previous evaluation's velocity, attitude and implied wind and re-derives each
newly set value from them, carrying round-off from one evaluation to the next (about 1e-14 in
``f``, 1e-11 in an LQR gain, so a second design in one process, and the runs flown with it,
differed from the first). So each of them first loads an empty ``<planet>``, which changes no
constant but makes JSBSim re-initialise the initial-condition object and every model
(``FGFDMExec::LoadPlanet``), and then evaluates in a fixed order: about 30 us once per
linearisation (its ~30 evaluations cost ~2 ms). Central differences
of ``f`` give the continuous ``A = df/dx`` and ``B = df/du`` in the project ordering
(:mod:`aircraft.states`).

Actuators are *excluded*: ``B`` is with respect to surface *positions* (the FCS is put in
JSBSim's trim mode for the pass, in which actuators pass their input through). A design that
wants the 20.2 rad/s servo adds it itself (:func:`with_actuators`).

Engine: in a pass with no time step JSBSim's turbine gives the steady thrust of the throttle
position, so the thrust depends on throttle directly. The engine state Pa is modelled as a
first-order lag towards the steady power of the throttle, ``Pa_dot = (Pa_ss(throttle) - Pa) /
ENGINE_TAU_S``, and the thrust effect is expressed through Pa: column Pa of ``A`` is
``df/dthrottle / (dPa_ss/dthrottle)``, column throttle of ``B`` is non-zero only in row Pa.
JSBSim really spools N2 at a bounded rate (about 16 % N2 per second at 500 ft/s, 15 000 ft,
so a 10 %-power step is a ramp of about 0.6 s, mean delay 0.3 s); ``ENGINE_TAU_S`` = 0.5 s is a
linear stand-in of that order, slightly conservative.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft.f16_viper import ACTUATORS, THROTTLE_CMD, aircraft_dir, make_fdm
from aircraft.states import DEG, N_U, N_X, S, U

ENGINE_TAU_S = 0.5

#: Central-difference half steps: small against the 5 deg spacing of the aero tables, large
#: against JSBSim's rounding (the derivatives come out to ~1e-12).
DX = np.array([0.5, 0.05 * DEG, 0.05 * DEG, 0.05 * DEG, 0.05 * DEG, 0.05 * DEG,
               0.005, 0.005, 0.005, 10.0, 0.5])
DU = np.array([0.005, 0.05 * DEG, 0.05 * DEG, 0.05 * DEG])

#: Dissertation's longitudinal ordering (section 2.4.1.1): h, theta, v, alpha, q.
LONG_STATES = (S.H, S.THETA, S.VT, S.ALPHA, S.Q)
LONG_INPUTS = (U.THROTTLE, U.ELEVATOR)


@dataclass(frozen=True)
class Linearization:
    """``x_dot ~ f0 + A (x - x0) + B (u - u0)`` about (x0, u0); continuous time."""

    x0: np.ndarray  # (N_X,)
    u0: np.ndarray  # (N_U,)
    f0: np.ndarray  # (N_X,) derivative at the point (zero at an equilibrium)
    A: np.ndarray  # (N_X, N_X)
    B: np.ndarray  # (N_X, N_U)

    def longitudinal(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) on the dissertation's longitudinal states [h, theta, v, alpha, q] and inputs
        [throttle, elevator rad] (no actuator or engine states; Pa folded in as quasi-steady)."""
        ix, iu = list(LONG_STATES), list(LONG_INPUTS)
        A = self.A[np.ix_(ix, ix)]
        B = self.B[np.ix_(ix, iu)].copy()
        # Quasi-steady engine: thrust follows throttle, so the throttle column is Pa's column
        # times dPa_ss/dthrottle (B[Pa, throttle] * tau).
        B[:, 0] = self.A[np.ix_(ix, [S.PA])][:, 0] * self.B[S.PA, U.THROTTLE] * ENGINE_TAU_S
        return A, B


class JSBSimModel:
    """``f(x, u)`` of the JSBSim F-16 on its own ``FGFDMExec`` (never the plant's)."""

    def __init__(self) -> None:
        self.fdm = make_fdm(0.01)
        self._planet = str(_reset_planet())
        self._reset()
        fdm = self.fdm
        pm = fdm.get_property_manager()
        self._get = {p: pm.get_node(p, False).get_double_value for p in (
            "accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2",
            "accelerations/wdot-ft_sec2", "accelerations/pdot-rad_sec2",
            "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2",
            "velocities/u-fps", "velocities/v-fps", "velocities/w-fps",
            "velocities/v-down-fps", "propulsion/engine/thrust-lbs",
        )}
        self._n2_idle, self._n2_span = 53.0, 47.0
        from aircraft.jsbsim_plant import _engine_n2_range

        idle, mx = _engine_n2_range()
        self._n2_idle, self._n2_span = idle, mx - idle

    def _reset(self):  # -> jsbsim.FGFDMExec
        """The FDM re-initialised (module docstring: why), gear up; returns it."""
        fdm = self.fdm
        if not fdm.load_planet(self._planet, False):
            raise RuntimeError(f"JSBSim could not load {self._planet}")
        fdm["gear/gear-cmd-norm"] = 0.0
        fdm["gear/gear-pos-norm"] = 0.0
        return fdm

    def pa_steady(self, throttle: float) -> float:
        """Pa (%) the engine settles at for a throttle 0..1 (N2 = idle + pos * span)."""
        pos = 2.0 * throttle
        n = min(max(pos, 0.0), 1.0)
        aug = min(max(pos - 1.0, 0.0), 1.0)
        return 50.0 * n * n + 50.0 * aug

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State derivative (project ordering) at state ``x``, surface positions ``u``.

        The thrust is the steady thrust of ``u[throttle]``; ``x[Pa]`` only enters Pa_dot
        (see the module docstring for how :func:`linearize` folds the two together).
        """
        self._reset()
        return self._f(x, u)

    def _f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`f` from wherever the FDM is (a caller that reset it decides the order)."""
        fdm = self.fdm
        vt, alpha, beta = x[S.VT], x[S.ALPHA], x[S.BETA]
        fdm["ic/h-sl-ft"] = x[S.H]
        fdm["ic/phi-rad"] = x[S.PHI]
        fdm["ic/theta-rad"] = x[S.THETA]
        fdm["ic/psi-true-rad"] = x[S.PSI]
        ca, cb = math.cos(alpha), math.cos(beta)
        fdm["ic/u-fps"] = vt * ca * cb
        fdm["ic/v-fps"] = vt * math.sin(beta)
        fdm["ic/w-fps"] = vt * math.sin(alpha) * cb
        fdm["ic/p-rad_sec"] = x[S.P]
        fdm["ic/q-rad_sec"] = x[S.Q]
        fdm["ic/r-rad_sec"] = x[S.R]
        fdm[THROTTLE_CMD] = u[U.THROTTLE]
        for a in ACTUATORS:
            fdm[a.cmd_prop] = u[a.index]
            fdm[a.trim_input] = 0.0
        # Trim mode: the actuators pass their input straight to the surface (no lag state).
        fdm.set_trim_status(True)
        try:
            fdm.run_ic()
        finally:
            fdm.set_trim_status(False)
        g = self._get
        ud, vd, wd = (g["accelerations/udot-ft_sec2"](), g["accelerations/vdot-ft_sec2"](),
                      g["accelerations/wdot-ft_sec2"]())
        U_, V_, W_ = g["velocities/u-fps"](), g["velocities/v-fps"](), g["velocities/w-fps"]()
        Vt = math.sqrt(U_ * U_ + V_ * V_ + W_ * W_)
        vt_dot = (U_ * ud + V_ * vd + W_ * wd) / Vt
        alpha_dot = (U_ * wd - W_ * ud) / (U_ * U_ + W_ * W_)
        beta_dot = (vd * Vt - V_ * vt_dot) / (Vt * Vt * math.cos(math.asin(V_ / Vt)))
        phi, theta = x[S.PHI], x[S.THETA]
        p, q, r = x[S.P], x[S.Q], x[S.R]
        sp, cp, ct = math.sin(phi), math.cos(phi), math.cos(theta)
        out = np.empty(N_X)
        out[S.VT] = vt_dot
        out[S.ALPHA] = alpha_dot
        out[S.BETA] = beta_dot
        out[S.PHI] = p + math.tan(theta) * (q * sp + r * cp)
        out[S.THETA] = q * cp - r * sp
        out[S.PSI] = (q * sp + r * cp) / ct
        out[S.P] = g["accelerations/pdot-rad_sec2"]()
        out[S.Q] = g["accelerations/qdot-rad_sec2"]()
        out[S.R] = g["accelerations/rdot-rad_sec2"]()
        out[S.H] = -g["velocities/v-down-fps"]()
        out[S.PA] = (self.pa_steady(u[U.THROTTLE]) - x[S.PA]) / ENGINE_TAU_S
        return out

    def linearize(self, x0: np.ndarray, u0: np.ndarray) -> Linearization:
        """Central differences of :meth:`f` about (x0, u0)."""
        x0 = np.asarray(x0, float).copy()
        u0 = np.asarray(u0, float).copy()
        self._reset()  # once: the evaluations below then always run in the same order
        f0 = self._f(x0, u0)
        A = np.zeros((N_X, N_X))
        B = np.zeros((N_X, N_U))
        for i in range(N_X):
            if i == S.PA:
                continue  # filled below from the throttle column
            dx = np.zeros(N_X)
            dx[i] = DX[i]
            A[:, i] = (self._f(x0 + dx, u0) - self._f(x0 - dx, u0)) / (2 * DX[i])
        for j in range(N_U):
            du = np.zeros(N_U)
            du[j] = DU[j]
            B[:, j] = (self._f(x0, u0 + du) - self._f(x0, u0 - du)) / (2 * DU[j])
        # Engine: the thrust effect of throttle becomes the effect of Pa (see module docstring).
        dpa = (self.pa_steady(u0[U.THROTTLE] + DU[0])
               - self.pa_steady(u0[U.THROTTLE] - DU[0])) / (2 * DU[0])
        thrust_col = B[:, U.THROTTLE].copy()
        thrust_col[S.PA] = 0.0
        A[:, S.PA] = thrust_col / dpa if dpa > 0 else 0.0
        A[S.PA, S.PA] = -1.0 / ENGINE_TAU_S
        B[:, U.THROTTLE] = 0.0
        B[S.PA, U.THROTTLE] = dpa / ENGINE_TAU_S
        f0[S.PA] = 0.0 if abs(f0[S.PA]) < 1e-9 else f0[S.PA]
        return Linearization(x0, u0, f0, A, B)

    def frozen_point(self, x_ref: np.ndarray, u_ref: np.ndarray, alpha: float,
                     iters: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """The instantaneous equilibrium of a pull-up at ``alpha``: q and elevator such that
        alpha_dot = 0 and q_dot = 0, everything else as in (x_ref, u_ref) (Vt, h, throttle).

        Not a trim (Vt, theta and h still change), but the condition an alpha-hold passes
        through; linearising there is what a gain schedule over alpha needs. Newton on
        (q, elevator) with central-difference Jacobians; raises ``ValueError`` if the elevator
        needed is beyond its stops.
        """
        x = np.asarray(x_ref, float).copy()
        u = np.asarray(u_ref, float).copy()
        x[S.ALPHA] = alpha
        x[S.THETA] = alpha  # gamma = 0 at this instant
        e_max = ACTUATORS[0].limit_rad
        self._reset()  # once, as in linearize
        for _ in range(iters):
            f = self._f(x, u)
            res = np.array([f[S.ALPHA], f[S.Q]])
            if np.max(np.abs(res)) < 1e-9:
                break
            J = np.zeros((2, 2))
            for k, (vec, idx, h) in enumerate(((x, S.Q, 1e-3), (u, U.ELEVATOR, 1e-3))):
                save = vec[idx]
                vec[idx] = save + h
                fp = self._f(x, u)
                vec[idx] = save - h
                fm = self._f(x, u)
                vec[idx] = save
                J[:, k] = [(fp[S.ALPHA] - fm[S.ALPHA]) / (2 * h), (fp[S.Q] - fm[S.Q]) / (2 * h)]
            step = np.linalg.solve(J, -res)
            x[S.Q] += step[0]
            u[U.ELEVATOR] = float(np.clip(u[U.ELEVATOR] + step[1], -e_max, e_max))
        else:
            raise ValueError(f"frozen pull-up point at alpha = {alpha / DEG:.1f} deg did not "
                             f"converge (residual alpha_dot, q_dot = {res})")
        if abs(u[U.ELEVATOR]) >= e_max - 1e-9:
            raise ValueError(f"alpha = {alpha / DEG:.1f} deg needs the elevator past its "
                             f"{e_max / DEG:.0f} deg stop")
        return x, u


#: An empty planet: JSBSim keeps every constant of the one loaded, and re-initialises.
_RESET_PLANET_XML = '<?xml version="1.0"?>\n<planet name="Earth"/>\n'


def _reset_planet() -> Path:
    """The empty planet file, beside the generated aircraft (written once, atomically)."""
    path = aircraft_dir() / "viper-reset-planet.xml"
    if not path.exists() or path.read_text() != _RESET_PLANET_XML:
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(_RESET_PLANET_XML)
        os.replace(tmp, path)
    return path


_MODEL: JSBSimModel | None = None


def model() -> JSBSimModel:
    """A process-wide :class:`JSBSimModel` (its own FGFDMExec, loaded once)."""
    global _MODEL
    if _MODEL is None:
        _MODEL = JSBSimModel()
    return _MODEL


def linearize(x0: np.ndarray, u0: np.ndarray) -> Linearization:
    """Continuous (A, B) of the JSBSim F-16 about (x0, u0), actuators excluded."""
    return model().linearize(x0, u0)


def with_actuators(A: np.ndarray, B: np.ndarray, lag_rad_s: float = 20.2,
                   surfaces: tuple[int, ...] = (U.ELEVATOR, U.AILERON, U.RUDDER),
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Append first-order servo states (positions of ``surfaces``) driven by the commands.

    Returns (A_aug, B_aug): states ``[x, surface positions]``, inputs the commands in the same
    ordering as before. Inputs not in ``surfaces`` (throttle) stay direct.
    """
    n, m = B.shape
    k = len(surfaces)
    Aa = np.zeros((n + k, n + k))
    Ba = np.zeros((n + k, m))
    Aa[:n, :n] = A
    for j in range(m):
        if j not in surfaces:
            Ba[:n, j] = B[:, j]
    for i, j in enumerate(surfaces):
        Aa[:n, n + i] = B[:, j]
        Aa[n + i, n + i] = -lag_rad_s
        Ba[n + i, j] = lag_rad_s
    return Aa, Ba


#: The frozen pull-up grid, defined once for every design that schedules over a pull-up (the
#: LQR's gains, the LMPC's prediction models): alphas (deg) at the trim's airspeed and at
#: fractions of it, since a pull-up bleeds speed (30 deg of alpha from 500 ft/s ends near
#: 300 ft/s in 5 s).
PULLUP_ALPHAS_DEG = (0.0, 8.0, 12.0, 16.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0)
PULLUP_VT_FRACTIONS = (0.6, 0.8, 1.0)


def pullup_grid(trim_x: np.ndarray, trim_u: np.ndarray, alphas_deg=PULLUP_ALPHAS_DEG,
                vt_fractions=PULLUP_VT_FRACTIONS
                ) -> Iterator[tuple[float, Iterator[tuple[np.ndarray, np.ndarray]]]]:
    """The frozen pull-up points about a trim: ``(vt_fps, points)`` per airspeed, slowest
    first, each ``points`` the frozen points ``(x, u)`` in the order of ``alphas_deg``.

    A point is :meth:`JSBSimModel.frozen_point` at alpha and the trim's Vt times the fraction
    (the trim's throttle and altitude: the pitch rate and elevator that hold alpha still at
    gamma = 0); a design linearises it (:func:`linearize`). The trim's own airspeed is always
    a row; in it the alpha within 1 deg of the trim's is skipped (the trim is that point, and
    a design has it already). Alphas beyond the elevator's authority are skipped: the row ends
    before them.

    Found lazily, in this order. Each evaluation of JSBSim's ``f`` is independent of those
    before it (module docstring), so neither the order nor an earlier design in the process
    changes a number.
    """
    m = model()

    def row(x_ref: np.ndarray, own: bool) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for a in alphas_deg:
            if own and abs(a * DEG - trim_x[S.ALPHA]) < 1.0 * DEG:
                continue
            try:
                yield m.frozen_point(x_ref, trim_u, a * DEG)
            except ValueError:
                continue

    for frac in sorted(set(vt_fractions) | {1.0}):
        x_ref = np.array(trim_x, float)
        x_ref[S.VT] = trim_x[S.VT] * frac
        yield float(x_ref[S.VT]), row(x_ref, frac == 1.0)
