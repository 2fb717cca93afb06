"""The estimators' options (the UKF's; the passthrough takes none), kept apart from the filter
so that ``viper list`` and ``viper run --help`` describe them without importing it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from aircraft.states import STATE_NAMES
from core.channels import CHANNELS
from core.options import Options, option
from core.prediction import AERO
from estimators.ukf_state import E

#: Disturbance channels a UKF estimates by default, per sensor preset: as many as the
#: sensors observe. alpha-psi: a pitching moment (seen in alpha) and a yawing one (in psi).
DEFAULT_CHANNELS = {"full": ("alpha", "beta", "p", "q", "r"), "truth": ("alpha", "beta", "p",
                    "q", "r"), "alpha-psi": ("q", "r")}
#: Units an ``initial_error`` key may carry (``alpha_deg``), as a state's name's suffix.
ERROR_UNITS = ("deg", "dps", "fps", "ft", "pct")


@dataclass(frozen=True)
class UkfOptions(Options):
    component: ClassVar[str] = "ukf"

    disturbances: tuple[str, ...] | None = option(
        None, "the disturbance channels it estimates (default: per sensor preset, as many as "
        "they observe: full, truth: alpha, beta, p, q, r; alpha-psi: q, r)",
        choices=tuple(CHANNELS))
    aero: str = option("tables", "the model's aero: JSBSim's tables, or the NN surrogate",
                       choices=AERO)
    initial_std: dict[str, float] = option({}, "the first estimate's standard deviation by "
                                           "state (vt, alpha, ..., q3, d_<channel>), in the "
                                           "code's units", lo=0.0)
    initial_error: dict[str, float] = option({}, "a deliberately wrong start, by state with its "
                                             "unit (alpha_deg, q_dps, vt_fps, h_ft, pa_pct)")

    def __post_init__(self) -> None:
        super().__post_init__()
        states = [e.name.lower() for e in E]
        for k in self.initial_std:
            if k not in states and not (k.startswith("d_") and k[2:] in CHANNELS):
                raise self.refuse("initial_std", self.initial_std, "keys among "
                                  f"{', '.join(states)}, d_<channel>")
        for k in self.initial_error:
            name, _, unit = k.rpartition("_")
            if name not in STATE_NAMES or unit not in ERROR_UNITS:
                raise self.refuse("initial_error", self.initial_error, "keys a state name with "
                                  "its unit, e.g. alpha_deg, q_dps, vt_fps, h_ft")

    def channels(self, sensors: str) -> tuple[str, ...]:
        """The channels it estimates with the sensor preset ``sensors``."""
        if self.disturbances is not None:
            return self.disturbances
        return DEFAULT_CHANNELS.get(sensors, ("q", "r"))

    def disturbance_estimated(self, sensors: str) -> tuple[str, ...]:
        return self.channels(sensors)
