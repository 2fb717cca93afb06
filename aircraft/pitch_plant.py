"""The 3-state pitch model of dissertation section 4.4, eq. (4.7), as a bridge plant.

x = [alpha, theta, q] (rad, rad, rad/s), u = elevator (rad), linearised at 5000 m and
128.2 m/s. Its states are deviations from that trim; they ride in the project's 11-state
vector at S.ALPHA, S.THETA, S.Q, the other eight held at trim. No actuator dynamics (the
chapter has none): the elevator command, clipped to the limits in force, acts directly.
The continuous model is discretised exactly (zero-order hold) at the plant step, so a
command held for a control period of k plant steps gives the same samples as the ZOH
discretisation at that period.
"""

from __future__ import annotations

import numpy as np

from aircraft import linear_models as lm
from aircraft.plant import PlantDiverged, PlantInfo, PlantState, SurfaceLimits, Trim, Wind
from aircraft.states import N_U, N_X, S, U

#: Where the model's states [alpha, theta, q] and input (elevator) sit in the project's vectors.
PITCH_STATES = (S.ALPHA, S.THETA, S.Q)
PITCH_INPUTS = (U.ELEVATOR,)


class PitchPlant:
    """Model (4.7) flown by the bridge (see the module docstring)."""

    name = "pitch"
    info = PlantInfo("pitch", PITCH_STATES)

    def __init__(self, dt_s: float = 0.01) -> None:
        self.dt_s = float(dt_s)
        self.Ad, self.Bd = lm.discretize(lm.PITCH_A, lm.PITCH_B, self.dt_s)
        self._trim: Trim | None = None
        self._x = np.zeros(3)
        self._t = 0.0
        self._surf = np.zeros(N_U)

    def trim(self, vt_fps: float, h_ft: float) -> Trim:
        """The model's own trim: every deviation zero (the model is valid only there)."""
        x = np.zeros(N_X)
        x[S.VT], x[S.H] = vt_fps, h_ft
        return Trim(vt_fps, h_ft, x, np.zeros(N_U), {"model": 4.7})

    def reset(self, trim: Trim, wind: Wind, seed: int,
              moment_lbsft: tuple[float, float, float] = (0.0, 0.0, 0.0),
              x_offset: np.ndarray | None = None) -> PlantState:
        if x_offset is not None and np.any(x_offset):
            raise ValueError("the pitch model (4.7) starts only from its trim; allowed: an "
                             "initial offset on the jsbsim plant")
        if any(moment_lbsft):
            raise ValueError("the pitch model (4.7) takes no moment disturbance; allowed: "
                             "the jsbsim plant")
        if not wind.calm:
            raise ValueError("the pitch model (4.7) has no wind input; allowed: calm wind only")
        self._trim, self._x, self._t = trim, np.zeros(3), 0.0
        self._surf = trim.u.copy()
        return self._state()

    def step(self, u_cmd: np.ndarray, limits: SurfaceLimits) -> PlantState:
        if self._trim is None:
            raise RuntimeError("PitchPlant.step before reset")
        u = np.clip(np.asarray(u_cmd, float), limits.lower, limits.upper)
        self._surf = u
        du = u[list(PITCH_INPUTS)] - self._trim.u[list(PITCH_INPUTS)]
        self._x = self.Ad @ self._x + self.Bd @ du
        self._t += self.dt_s
        if not np.all(np.isfinite(self._x)) or np.max(np.abs(self._x)) > 10.0:
            raise PlantDiverged(f"pitch model left its linear range: x = {self._x}")
        return self._state()

    def _state(self) -> PlantState:
        assert self._trim is not None
        x = self._trim.x.copy()
        x[list(PITCH_STATES)] += self._x
        return PlantState(self._t, x, self._surf.copy())
