"""Sensors: which states a controller gets to see, and with how much noise.

Presets (``viper run --sensors NAME``; registered, with the estimator each gets, in
:mod:`harness.registry`):

- ``full``: a realistic full set: air data (Vt, alpha, beta), rate gyros (p, q, r), attitude
  (phi, theta, psi), baro altitude, engine power, and surface position sensors.
- ``alpha-psi``: the dissertation's set of chapter 5.3: alpha and psi only (plus surface
  positions, which every actuator reports); the rest must be estimated (UKF).
- ``truth``: every state without noise, for reproductions and tests of control laws alone.

Noise is white and Gaussian, one standard deviation per channel, drawn from a generator
seeded by the run's seed, so the same seed gives the same measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aircraft.plant import PlantState
from aircraft.states import DEG, N_U, N_X, S

# 1-sigma noise per state, project units. Air-data and INS figures of a typical fighter suite:
# 0.1 deg vane noise, 0.05 deg/s gyro noise, 0.05 deg attitude, 1 ft/s airspeed, 5 ft baro.
_FULL_STD = np.zeros(N_X)
_FULL_STD[S.VT] = 1.0
_FULL_STD[[S.ALPHA, S.BETA]] = 0.1 * DEG
_FULL_STD[[S.PHI, S.THETA, S.PSI]] = 0.05 * DEG
_FULL_STD[[S.P, S.Q, S.R]] = 0.05 * DEG
_FULL_STD[S.H] = 5.0
_FULL_STD[S.PA] = 0.5
_SURFACE_STD = np.array([0.002, 0.05 * DEG, 0.05 * DEG, 0.05 * DEG])


@dataclass
class Measurement:
    """One sensor sample. Arrays are in the project ordering; NaN marks what is not measured."""

    t_s: float
    x: np.ndarray  # (N_X,) measured states, NaN where the preset has no sensor
    surfaces: np.ndarray  # (N_U,) measured actuator positions, NaN where not measured


@dataclass(frozen=True)
class SensorPreset:
    name: str
    measured: tuple[S, ...]
    state_std: np.ndarray  # (N_X,)
    surface_std: np.ndarray  # (N_U,)


PRESETS: dict[str, SensorPreset] = {p.name: p for p in (
    SensorPreset("full", tuple(S), _FULL_STD, _SURFACE_STD),
    SensorPreset("alpha-psi", (S.ALPHA, S.PSI), _FULL_STD, _SURFACE_STD),
    SensorPreset("truth", tuple(S), np.zeros(N_X), np.zeros(N_U)),
)}


def preset(name: str) -> SensorPreset:
    if name not in PRESETS:
        raise ValueError(f"unknown sensor preset {name!r}; allowed: {', '.join(PRESETS)}")
    return PRESETS[name]


class Sensors:
    """Samples the truth through a preset; seeded."""

    def __init__(self, preset_name: str, seed: int) -> None:
        self.preset = preset(preset_name)
        self._rng = np.random.default_rng(seed)
        self._mask = np.full(N_X, np.nan)
        self._mask[list(self.preset.measured)] = 1.0
        self._std = np.concatenate([self.preset.state_std, self.preset.surface_std])

    def measure(self, truth: PlantState) -> Measurement:
        noise = self._std * self._rng.standard_normal(N_X + N_U)  # one draw: cheaper
        x = (truth.x + noise[:N_X]) * self._mask
        return Measurement(truth.t_s, x, truth.surfaces + noise[N_X:])
