"""The interface every plant shares, so one bridge and one set of controllers fly them all.

A plant owns its actuators: it takes a *command* vector in the project's input ordering
(:mod:`aircraft.states`), rate-limits and lags it, clips it to the limits in force (which
faults may move every step) and integrates one fixed step. The bridge never sees inside.

A plant describes itself (:class:`PlantInfo`): the airframe it flies, which a controller's
design model follows, and the states it models. Code asks that, never the plant's name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from aircraft.states import STATE_NAMES, U_MAX, U_MIN, S

#: States of the lateral-directional axes: a plant that models them has a lateral axis.
LATERAL_STATES = (S.BETA, S.PHI, S.PSI, S.P, S.R)


@dataclass(frozen=True)
class Trim:
    """An equilibrium of a plant: straight and level flight at (vt_fps, h_ft).

    ``x`` is the 11-state vector, ``u`` the 4-input vector that holds it.
    """

    vt_fps: float
    h_ft: float
    x: np.ndarray
    u: np.ndarray
    info: dict[str, float] = field(default_factory=dict)


@dataclass
class SurfaceLimits:
    """Position limits in force on each input, in the project's input units.

    Faults narrow these; plants apply them to the command *before* the actuator, so a
    moving limit is followed at the actuator's rate rather than jumped to.
    """

    lower: np.ndarray = field(default_factory=lambda: U_MIN.copy())
    upper: np.ndarray = field(default_factory=lambda: U_MAX.copy())

    def copy(self) -> SurfaceLimits:
        return SurfaceLimits(self.lower.copy(), self.upper.copy())


@dataclass
class PlantState:
    """What a plant reports after each step: the truth, never shown to a controller as is."""

    t_s: float
    x: np.ndarray  # (N_X,) project state ordering
    surfaces: np.ndarray  # (N_U,) actual actuator positions, input ordering and units
    north_ft: float = 0.0
    east_ft: float = 0.0
    wind_ned_fps: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class Wind:
    """Wind for a run: steady (NED, ft/s), a 1-cos gust, JSBSim turbulence (seeded).

    Plants that cannot model a part of it say so with a clear error rather than ignore it.
    """

    steady_ned_fps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_ned_fps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_start_s: float = 0.0
    gust_duration_s: float = 0.0
    turbulence_severity: int = 0  # JSBSim milspec severity 0 (none) .. 7

    @property
    def calm(self) -> bool:
        return (
            not any(self.steady_ned_fps)
            and not any(self.gust_ned_fps)
            and self.turbulence_severity == 0
        )

    def ned_at(self, t_s: float) -> np.ndarray:
        """Steady plus gust wind at time ``t_s`` (turbulence is the plant's own)."""
        w = np.array(self.steady_ned_fps, dtype=float)
        if self.gust_duration_s > 0 and 0 <= t_s - self.gust_start_s <= self.gust_duration_s:
            phase = 2 * np.pi * (t_s - self.gust_start_s) / self.gust_duration_s
            w += 0.5 * (1 - np.cos(phase)) * np.array(self.gust_ned_fps)
        return w


@dataclass(frozen=True)
class PlantInfo:
    """What a plant can fly, known without building it.

    ``airframe`` names the aircraft model the plant simulates; a controller picks its design
    model by it ("f16-6dof": the nonlinear F-16 with its aero tables, JSBSim's;
    "f16-longitudinal": the dissertation's linear longitudinal model, 2.4.1.1; "pitch": the
    3-state pitch model, 4.7), so two plants flying one airframe share every design.
    ``states``: the states the plant models (the others stay at trim). ``alpha_range_deg``:
    the alpha its aerodynamic data cover, where a retargeted maneuver must stay (None: not
    limited).
    """

    airframe: str
    states: tuple[S, ...]
    alpha_range_deg: tuple[float, float] | None = None

    @property
    def lateral(self) -> bool:
        """Models the lateral-directional axes (aileron and rudder move something)."""
        return all(s in self.states for s in LATERAL_STATES)

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(STATE_NAMES[s] for s in self.states)


class Plant(Protocol):
    """A plant flown by the bridge at a fixed step ``dt_s``."""

    name: str
    info: PlantInfo
    dt_s: float

    def trim(self, vt_fps: float, h_ft: float) -> Trim:
        """Straight and level trim; raises ``TrimError`` naming the condition if it fails."""
        ...

    def reset(self, trim: Trim, wind: Wind, seed: int,
              moment_lbsft: tuple[float, float, float] = (0.0, 0.0, 0.0),
              x_offset: np.ndarray | None = None) -> PlantState:
        """Start from ``trim`` at t = 0 with ``wind``; ``seed`` seeds any randomness.

        ``moment_lbsft``: a constant body-axis moment (roll, pitch, yaw; lbf ft) added from
        t = 0, which no controller models; ``x_offset``: (N_X,) added to the trim state at
        t = 0. A plant that cannot apply one of them (a wind, a moment, an offset) refuses it
        with a ``ValueError`` naming it, rather than ignore it.
        """
        ...

    def step(self, u_cmd: np.ndarray, limits: SurfaceLimits) -> PlantState:
        """Advance one step of ``dt_s`` with command ``u_cmd`` held, limits in force."""
        ...


class TrimError(RuntimeError):
    """Trim did not converge; the message names the flight condition."""


class PlantDiverged(RuntimeError):
    """The plant left the envelope it can fly (NaN, ground, overspeed); aborts a run."""
