"""Design models of the linear MPC: how a plant's signals map to the MPC's model, in design units.

One per airframe a linear MPC can be designed for (:data:`DESIGNS`, keyed by
:attr:`aircraft.plant.PlantInfo.airframe`, never by plant name):

- ``f16-longitudinal``: :class:`LinearDesign`, the dissertation's 7-state model (2.4.1.1), which
  is the ``linear`` plant itself;
- ``f16-6dof``: :class:`JsbsimDesign`, the JSBSim F-16 linearised about the run's trim
  (longitudinal subset), optionally scheduled over the frozen pull-up grid;
- ``pitch``: :class:`PitchDesign`, the 3-state pitch model (4.7) of chapter 4.

A design is made at design time from the trim, never from the truth plant's instance.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from aircraft import linear_models as lm
from aircraft.linear_plant import throttle_to_thrust_lb, thrust_lb_to_throttle
from aircraft.pitch_plant import PITCH_STATES
from aircraft.plant import SurfaceLimits, Trim
from aircraft.states import DEG, U_MAX, U_MIN, S, U
from controllers.qp import INF, MpcLimits
from core.interfaces import ControlInput


@dataclass
class DesignModel:
    """A continuous design model plus the maps between the project's signals and its own.

    Subclasses fill ``A, B, C`` (design units), output names and the limits, and implement
    the maps. ``inputs`` are the project input indices the model's inputs drive.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    outputs: tuple[str, ...]
    inputs: tuple[int, ...]
    tracked: dict[str, int]  # reference signal -> output index
    nominal: MpcLimits = field(repr=False, default=None)  # type: ignore[assignment]

    def model_state(self, inp: ControlInput, act: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def to_design_input(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def to_project_input(self, v: np.ndarray, base: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def output_ref(self, signal: str, value: float) -> float:
        raise NotImplementedError

    def limits_from(self, lim: SurfaceLimits, period_s: float) -> MpcLimits:
        raise NotImplementedError


class LinearDesign(DesignModel):
    """The dissertation's 7-state model (the "linear" plant), in design units.

    Design units: states [h ft, theta deg, v ft/s, alpha deg, q deg/s, thrust klb, elevator
    deg], inputs [thrust klb, elevator deg] (deviations from trim). Outputs follow section
    2.4.3.3: y = [alpha deg, thrust klb, elevator deg]. Only alpha carries an output bound
    (Table 2.3, -20..90 deg absolute); the actuator positions need none because a first-order
    lag driven by inputs within [u_min, u_max] stays there.
    """

    def __init__(self, trim: Trim, alpha_bounds_deg: tuple[float, float] = (
            lm.ALPHA_MIN_DEG, lm.ALPHA_MAX_DEG)) -> None:
        self.trim = trim
        self._thr = throttle_to_thrust_lb
        self.alpha0 = float(trim.x[S.ALPHA])
        self.theta0 = float(trim.x[S.THETA])
        self.thrust0_lb = float(throttle_to_thrust_lb(trim.u[U.THROTTLE]))
        self.elev0 = float(trim.u[U.ELEVATOR])
        Sx = np.diag([1.0, DEG, 1.0, DEG, DEG, 1000.0, 1.0])  # design -> model units
        Su = np.diag([1000.0, 1.0])
        A = np.linalg.solve(Sx, lm.F16_LONG_A @ Sx)
        B = np.linalg.solve(Sx, lm.F16_LONG_B @ Su)
        C = np.zeros((3, 7))
        C[0, lm.LALPHA] = C[1, lm.LDT] = C[2, lm.LDE] = 1.0
        super().__init__(A, B, C, ("alpha", "thrust", "elevator"), (U.THROTTLE, U.ELEVATOR),
                         {"alpha": 0})
        self.alpha_bounds = (alpha_bounds_deg[0] - self.alpha0 / DEG,
                             alpha_bounds_deg[1] - self.alpha0 / DEG)
        self.actuator_lags = np.array([lm.THRUST_LAG_RPS, lm.ELEVATOR_LAG_RPS])

    def to_design_input(self, u: np.ndarray) -> np.ndarray:
        return np.array([(self._thr(u[U.THROTTLE]) - self.thrust0_lb) / 1000.0,
                         (u[U.ELEVATOR] - self.elev0) / DEG])

    def to_project_input(self, v: np.ndarray, base: np.ndarray) -> np.ndarray:
        u = np.array(base, float)
        u[U.THROTTLE] = thrust_lb_to_throttle(self.thrust0_lb + 1000.0 * v[0])
        u[U.ELEVATOR] = self.elev0 + v[1] * DEG
        return u

    def model_state(self, inp: ControlInput, act: np.ndarray) -> np.ndarray:
        x = inp.x_hat
        z = np.empty(7)
        z[lm.LH] = x[S.H] - lm.F16_LONG_H_FT
        z[lm.LTHETA] = (x[S.THETA] - self.theta0) / DEG
        z[lm.LV] = x[S.VT] - lm.F16_LONG_VT_FPS
        z[lm.LALPHA] = (x[S.ALPHA] - self.alpha0) / DEG
        z[lm.LQ] = x[S.Q] / DEG
        z[lm.LDT:] = act
        return z

    def measured_actuators(self, surfaces: np.ndarray) -> np.ndarray:
        """Actuator positions in design units from the sensed surfaces (NaN if unsensed)."""
        return self.to_design_input(surfaces)

    def output_ref(self, signal: str, value: float) -> float:
        return (value - self.alpha0) / DEG

    def limits_from(self, lim: SurfaceLimits, period_s: float) -> MpcLimits:
        lo = self.to_design_input(np.maximum(lim.lower, U_MIN))
        hi = self.to_design_input(np.minimum(lim.upper, U_MAX))
        rate = np.array([lm.THRUST_RATE_LBPS / 1000.0, lm.ELEVATOR_RATE_DPS]) * period_s
        return MpcLimits(lo, hi, -rate, rate,
                         np.array([self.alpha_bounds[0], -INF, -INF]),
                         np.array([self.alpha_bounds[1], INF, INF]))




class JsbsimDesign(DesignModel):
    """The JSBSim F-16 linearised about the run's trim: the longitudinal subset, in design units.

    States ``[vt ft/s, alpha deg, theta deg, q deg/s, h ft, Pa %, elevator deg]`` (deviations
    from trim; the last is the 20.2 rad/s elevator servo, which the linearisation excludes),
    inputs ``[throttle %, elevator deg]``. Outputs as for the linear model: ``[alpha, Pa,
    elevator]``. From :func:`aircraft.linearize.linearize` (JSBSim's own derivatives, central
    differences) at the trim. The lateral axes are not controlled by this design: aileron and
    rudder are held at their trim values (the pull-up is symmetric; see the issue notes).
    Alpha's output bounds are the aerodynamic tables' -10..45 deg (JSBSim's F-16 data end
    there), not Table 2.3's -20..90 deg. Throttle rate: 100 %/s (our choice; the JSBSim
    throttle has no servo, the engine's own spool-up is slower).

    With ``scheduled`` (the default on JSBSim, see :data:`controllers.options.AIRFRAME_DEFAULTS`)
    this design keeps the coordinates (deviations from trim) and the trim model is one point of
    a :class:`controllers.qp.ScheduledMpc`; the others are :meth:`model_schedule`'s frozen
    pull-up points in the same units.
    """

    STATES = (S.VT, S.ALPHA, S.THETA, S.Q, S.H, S.PA)
    SCALE = np.array([1.0, DEG, DEG, DEG, 1.0, 1.0])  # design -> code units, per state

    def __init__(self, trim: Trim, A11: np.ndarray, B11: np.ndarray,
                 alpha_bounds_deg: tuple[float, float] = (-10.0, 45.0),
                 throttle_rate_per_s: float = 1.0) -> None:
        self.trim = trim
        ix = list(self.STATES)
        n = len(ix)
        A = np.zeros((n + 1, n + 1))
        B = np.zeros((n + 1, 2))
        A[:n, :n] = A11[np.ix_(ix, ix)]
        A[:n, n] = B11[ix, U.ELEVATOR]
        A[n, n] = -lm.ELEVATOR_LAG_RPS
        B[:n, 0] = B11[ix, U.THROTTLE]
        B[n, 1] = lm.ELEVATOR_LAG_RPS
        Sx = np.diag(np.concatenate([self.SCALE, [DEG]]))
        Su = np.diag([0.01, DEG])
        A = np.linalg.solve(Sx, A @ Sx)
        B = np.linalg.solve(Sx, B @ Su)
        C = np.zeros((3, n + 1))
        C[0, 1] = C[1, 5] = C[2, n] = 1.0
        super().__init__(A, B, C, ("alpha", "pa", "elevator"), (U.THROTTLE, U.ELEVATOR),
                         {"alpha": 0})
        self.x0 = trim.x[ix].copy()
        self.alpha0 = float(trim.x[S.ALPHA])
        self.thr0 = float(trim.u[U.THROTTLE])
        self.elev0 = float(trim.u[U.ELEVATOR])
        self.alpha_bounds = (alpha_bounds_deg[0] - self.alpha0 / DEG,
                             alpha_bounds_deg[1] - self.alpha0 / DEG)
        self.throttle_rate = throttle_rate_per_s
        self.actuator_lags = np.array([1e3, lm.ELEVATOR_LAG_RPS])  # throttle: direct

    @classmethod
    def from_trim(cls, trim: Trim) -> JsbsimDesign:
        from aircraft.linearize import linearize

        lin = linearize(trim.x, trim.u)
        return cls(trim, lin.A, lin.B)

    def model_schedule(self, alphas_deg: tuple[float, ...], vt_fractions: tuple[float, ...]
                       ) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
        """Prediction models over the frozen pull-up grid: (alpha rad, vt ft/s, A, B) per point.

        The points of :func:`aircraft.linearize.pullup_grid` (as the LQR's gain schedule), each
        linearised by JSBSim's own derivatives and put in this design's units. The trim itself
        is this design's own model, not repeated here.
        """
        from aircraft.linearize import linearize, pullup_grid

        out = []
        for _, row in pullup_grid(self.trim.x, self.trim.u, alphas_deg, vt_fractions):
            for x0, u0 in row:
                lin = linearize(x0, u0)
                d = JsbsimDesign(self.trim, lin.A, lin.B)
                out.append((float(x0[S.ALPHA]), float(x0[S.VT]), d.A, d.B))
        return out

    def to_design_input(self, u: np.ndarray) -> np.ndarray:
        return np.array([(u[U.THROTTLE] - self.thr0) * 100.0, (u[U.ELEVATOR] - self.elev0) / DEG])

    def to_project_input(self, v: np.ndarray, base: np.ndarray) -> np.ndarray:
        u = np.array(base, float)
        u[U.THROTTLE] = self.thr0 + v[0] / 100.0
        u[U.ELEVATOR] = self.elev0 + v[1] * DEG
        return u

    def measured_actuators(self, surfaces: np.ndarray) -> np.ndarray:
        return self.to_design_input(surfaces)

    def model_state(self, inp: ControlInput, act: np.ndarray) -> np.ndarray:
        z = (inp.x_hat[list(self.STATES)] - self.x0) / self.SCALE
        return np.concatenate([z, act[1:]])

    def output_ref(self, signal: str, value: float) -> float:
        return (value - self.alpha0) / DEG

    def limits_from(self, lim: SurfaceLimits, period_s: float) -> MpcLimits:
        lo = self.to_design_input(np.maximum(lim.lower, U_MIN))
        hi = self.to_design_input(np.minimum(lim.upper, U_MAX))
        rate = np.array([100.0 * self.throttle_rate, lm.ELEVATOR_RATE_DPS]) * period_s
        return MpcLimits(lo, hi, -rate, rate,
                         np.array([self.alpha_bounds[0], -INF, -INF]),
                         np.array([self.alpha_bounds[1], INF, INF]))


class PitchDesign:
    """Design model for the "pitch" plant: model (4.7) in lmpc's design units (degrees).

    States [alpha deg, theta deg, q deg/s], input elevator deg, output theta deg. Scaling
    every state and the input by the same 180/pi leaves A and B as printed. Limits: Table 4.2,
    |elevator| <= 15 deg (hard, intersected with the limits in force), |theta| <= 20 deg (an
    output bound: lmpc holds it hard and frees a penalised slack only when that is
    infeasible); no rate limit (the chapter has none).
    """

    outputs = ("theta",)
    tracked = {"theta": 0}  # noqa: RUF012 - read-only, as lmpc's DesignModel
    actuator_lags = np.zeros(1)  # no actuator states in (4.7)

    def __init__(self, trim) -> None:
        self.A, self.B, self.C = lm.PITCH_A.copy(), lm.PITCH_B.copy(), lm.PITCH_C.copy()
        self.inputs = (U.ELEVATOR,)
        self.trim = trim
        self._e = int(U.ELEVATOR)
        self._x = list(PITCH_STATES)

    def model_state(self, inp, act: np.ndarray) -> np.ndarray:
        return (inp.x_hat[self._x] - self.trim.x[self._x]) / DEG

    def to_design_input(self, u: np.ndarray) -> np.ndarray:
        return np.array([(u[self._e] - self.trim.u[self._e]) / DEG])

    measured_actuators = to_design_input

    def to_project_input(self, v: np.ndarray, base: np.ndarray) -> np.ndarray:
        u = np.array(base, float)
        u[self._e] = self.trim.u[self._e] + v[0] * DEG
        return u

    def output_ref(self, signal: str, value: float) -> float:
        return (value - self.trim.x[S.THETA]) / DEG

    def limits_from(self, lim, period_s: float) -> MpcLimits:
        e, emax = self._e, lm.PITCH_ELEVATOR_MAX_RAD
        lo = (max(lim.lower[e], -emax) - self.trim.u[e]) / DEG
        hi = (min(lim.upper[e], emax) - self.trim.u[e]) / DEG
        th = lm.PITCH_THETA_MAX_RAD / DEG
        return MpcLimits(np.array([lo]), np.array([hi]), np.array([-np.inf]),
                         np.array([np.inf]), np.array([-th]), np.array([th]))


#: The design model of each airframe a linear MPC can be designed for (from the run's trim).
DESIGNS: dict[str, Callable[[Trim], DesignModel | PitchDesign]] = {
    "f16-longitudinal": LinearDesign,
    "f16-6dof": JsbsimDesign.from_trim,
    "pitch": PitchDesign,
}


def design_for(airframe: str, trim: Trim) -> DesignModel | PitchDesign:
    """The design model for ``airframe`` (:attr:`aircraft.plant.PlantInfo.airframe`) at ``trim``."""
    if airframe not in DESIGNS:
        raise ValueError(f"no linear-MPC design model for airframe {airframe!r}; allowed: "
                         f"{', '.join(DESIGNS)}")
    return DESIGNS[airframe](trim)
