"""The dissertation's linear F-16 longitudinal model (section 2.4.1.1) as a plant.

It implements :class:`aircraft.plant.Plant`, so the bridge and every controller fly it exactly as
they fly JSBSim. Inside, the 7-state deviation model of :mod:`aircraft.linear_models` (h, theta,
v, alpha, q, thrust lb, elevator deg) is integrated exactly over each step ``dt_s`` with the
command held (zero-order hold, ``scipy.linalg.expm``): no integration error at all.

The one unit boundary (everything outside this module is in the project's units):

- throttle 0..1 <-> thrust lb: ``thrust_lb = 1000 + 18000 * throttle`` (linear over Table 2.3's
  1000..19000 lb), see :func:`throttle_to_thrust_lb`;
- elevator rad <-> deg (the model's elevator is in degrees);
- model states are deviations from trim: vt = 500 + v, alpha = alpha0 + alpha, theta = theta0 +
  theta, h = 15000 + h, q as is; Pa (engine power %) reports the thrust state as percent of the
  throttle range, ``100 * throttle(thrust)``.

Actuators (per step, in this order, like the JSBSim plant): the command is clipped to the limits
in force (faults move them; clipping the *command* means a moving limit is followed at the
actuator's rate, never jumped to), then rate limited (Table 2.3: elevator 60 deg/s, thrust
1000 lb/s), then drives the model's own actuator lags (thrust 1/(s+1), elevator 20.2/(s+20.2)).
A first-order lag driven by a rate-limited, position-limited input stays within both limits.
Aileron and rudder are not in the longitudinal model: they are ideal position-limited actuators
whose positions are reported but drive nothing; beta, phi, psi, p, r stay at trim.

Trim: the model is a linearisation at one point, so :meth:`LinearPlant.trim` accepts only
500 ft/s, 15 000 ft. The source does not print the trim values themselves; the defaults are the
project's JSBSim F-16 trim at the same condition (alpha 4.1 deg, elevator -1.35 deg) and a trim
thrust of 2000 lb (the order of the F-16's drag there). They only place the absolute limits
relative to the deviation model (e.g. thrust may fall 1000 lb below trim, rise 17 000 lb above).
"""

from __future__ import annotations

import numpy as np

from aircraft import linear_models as lm
from aircraft.plant import (
    PlantDiverged,
    PlantInfo,
    PlantState,
    SurfaceLimits,
    Trim,
    TrimError,
    Wind,
)
from aircraft.states import DEG, N_U, N_X, U_MAX, U_MIN, S, U

THRUST_SPAN_LB = lm.THRUST_MAX_LB - lm.THRUST_MIN_LB


def throttle_to_thrust_lb(throttle: float | np.ndarray) -> float | np.ndarray:
    """Thrust (lb) for a throttle 0..1: linear over Table 2.3's 1000..19000 lb."""
    return lm.THRUST_MIN_LB + THRUST_SPAN_LB * throttle


def thrust_lb_to_throttle(thrust_lb: float | np.ndarray) -> float | np.ndarray:
    """Inverse of :func:`throttle_to_thrust_lb`."""
    return (thrust_lb - lm.THRUST_MIN_LB) / THRUST_SPAN_LB


class LinearPlant:
    """The 7-state F-16 longitudinal model at 500 ft/s, 15 000 ft, flown at a fixed step."""

    name = "linear"
    info = PlantInfo("f16-longitudinal", (S.VT, S.ALPHA, S.THETA, S.Q, S.H, S.PA))

    def __init__(
        self,
        dt_s: float = 0.01,
        alpha0_deg: float = 4.1,
        elevator0_deg: float = -1.35,
        thrust0_lb: float = 2000.0,
        printed_model: bool = False,
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s = {dt_s} must be > 0")
        if not lm.THRUST_MIN_LB <= thrust0_lb <= lm.THRUST_MAX_LB:
            raise ValueError(f"thrust0_lb = {thrust0_lb} must be within 1000..19000 lb")
        self.dt_s = float(dt_s)
        self.model = lm.f16_longitudinal(printed=printed_model)
        self.Ad, self.Bd = lm.discretize(self.model.A, self.model.B, self.dt_s)
        self.alpha0 = alpha0_deg * DEG
        self.elevator0 = elevator0_deg * DEG
        self.thrust0_lb = float(thrust0_lb)
        # Rate limits per step in model units [lb, deg]
        self._rate_step = np.array([lm.THRUST_RATE_LBPS, lm.ELEVATOR_RATE_DPS]) * self.dt_s
        self._trim: Trim | None = None
        self._z = np.zeros(7)  # model deviation state
        self._cmd = np.zeros(2)  # last command into the actuator lags (model units, deviation)
        self._lat = np.zeros(2)  # aileron, rudder positions (rad)
        self._t = 0.0

    # -- unit boundary ------------------------------------------------------------------------
    def to_model_input(self, u: np.ndarray) -> np.ndarray:
        """Project input (4,) -> model input deviation [thrust lb, elevator deg]."""
        return np.array([
            throttle_to_thrust_lb(u[U.THROTTLE]) - self.thrust0_lb,
            (u[U.ELEVATOR] - self.elevator0) / DEG,
        ])

    def from_model_input(self, v: np.ndarray) -> tuple[float, float]:
        """Model input/actuator deviation [lb, deg] -> (throttle 0..1, elevator rad)."""
        return (float(thrust_lb_to_throttle(v[0] + self.thrust0_lb)),
                float(self.elevator0 + v[1] * DEG))

    def state_from_model(self, z: np.ndarray) -> np.ndarray:
        """Model deviation state (7,) -> project state (11,)."""
        x = np.zeros(N_X)
        x[S.VT] = lm.F16_LONG_VT_FPS + z[lm.LV]
        x[S.ALPHA] = self.alpha0 + z[lm.LALPHA]
        x[S.THETA] = self.alpha0 + z[lm.LTHETA]  # level trim: theta0 = alpha0
        x[S.Q] = z[lm.LQ]
        x[S.H] = lm.F16_LONG_H_FT + z[lm.LH]
        x[S.PA] = 100.0 * thrust_lb_to_throttle(z[lm.LDT] + self.thrust0_lb)
        return x

    # -- Plant protocol -----------------------------------------------------------------------
    def trim(self, vt_fps: float, h_ft: float) -> Trim:
        if abs(vt_fps - lm.F16_LONG_VT_FPS) > 1e-6 or abs(h_ft - lm.F16_LONG_H_FT) > 1e-6:
            raise TrimError(
                f"the linear plant is the dissertation's model linearised at 500 ft/s, 15000 ft "
                f"only; asked vt = {vt_fps} ft/s, h = {h_ft} ft"
            )
        u = np.zeros(N_U)
        u[U.THROTTLE] = thrust_lb_to_throttle(self.thrust0_lb)
        u[U.ELEVATOR] = self.elevator0
        x = self.state_from_model(np.zeros(7))
        return Trim(vt_fps=float(vt_fps), h_ft=float(h_ft), x=x, u=u,
                    info={"thrust_lb": self.thrust0_lb})

    def reset(self, trim: Trim, wind: Wind, seed: int,
              moment_lbsft: tuple[float, float, float] = (0.0, 0.0, 0.0),
              x_offset: np.ndarray | None = None) -> PlantState:
        if x_offset is not None and np.any(x_offset):
            raise ValueError("the linear plant starts only from its trim; allowed: an "
                             "initial offset on the jsbsim plant")
        if any(moment_lbsft):
            raise ValueError("the linear plant takes no moment disturbance; allowed: "
                             "the jsbsim plant")
        del seed  # deterministic
        if not wind.calm:
            raise ValueError("the linear plant models no wind; run it with calm wind")
        self._trim = trim
        self._z = np.zeros(7)
        self._cmd = np.zeros(2)
        self._lat = trim.u[[U.AILERON, U.RUDDER]].copy()
        self._t = 0.0
        return self._report()

    def step(self, u_cmd: np.ndarray, limits: SurfaceLimits) -> PlantState:
        if self._trim is None:
            raise RuntimeError("LinearPlant.step before reset")
        u_cmd = np.asarray(u_cmd, float)
        if u_cmd.shape != (N_U,) or not np.all(np.isfinite(u_cmd)):
            raise ValueError(f"u_cmd must be {N_U} finite numbers, got {u_cmd}")
        lo = np.maximum(limits.lower, U_MIN)
        hi = np.minimum(limits.upper, U_MAX)
        # 1. position limits on the command, before the actuator
        c = self.to_model_input(np.clip(u_cmd, lo, hi))
        # 2. rate limits (Table 2.3)
        c = self._cmd + np.clip(c - self._cmd, -self._rate_step, self._rate_step)
        self._cmd = c
        # 3. exact ZOH step of airframe + actuator lags
        self._z = self.Ad @ self._z + self.Bd @ c
        self._lat = np.clip(u_cmd[[U.AILERON, U.RUDDER]], lo[[U.AILERON, U.RUDDER]],
                            hi[[U.AILERON, U.RUDDER]])
        self._t += self.dt_s
        if not np.all(np.isfinite(self._z)):
            raise PlantDiverged(f"linear plant state is not finite at t = {self._t:.3f} s")
        return self._report()

    def _report(self) -> PlantState:
        surfaces = np.zeros(N_U)
        surfaces[U.THROTTLE], surfaces[U.ELEVATOR] = self.from_model_input(self._z[lm.LDT:])
        surfaces[U.AILERON], surfaces[U.RUDDER] = self._lat
        # north: distance flown along track at the trim speed plus the speed deviation's
        # integral is not modelled; report t * vt so 3D views move forward.
        return PlantState(t_s=self._t, x=self.state_from_model(self._z), surfaces=surfaces,
                          north_ft=self._t * lm.F16_LONG_VT_FPS)

    @property
    def model_state(self) -> np.ndarray:
        """The model's own deviation state (7,), model units (for tests and reproduction)."""
        return self._z.copy()
