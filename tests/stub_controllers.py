"""Controllers that misbehave on purpose, to test what the bridge does about it.

They stand in for a controller, never for JSBSim or a solver.
"""

from __future__ import annotations

import numpy as np

from aircraft.states import U
from core.channels import NO_DISTURBANCE
from core.interfaces import ControlInput, Diagnostics, EstimatorOutput


class _Scripted:
    name = "scripted"

    def __init__(self, u_trim: np.ndarray, at_s: float, action: str) -> None:
        self.u, self.at_s, self.action, self.calls = np.array(u_trim), at_s, action, []

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        self.calls.append(inp.t_s)
        if inp.t_s >= self.at_s - 1e-9:
            if self.action == "nan":
                return np.full(4, np.nan), Diagnostics()
            if self.action == "interrupt":
                raise KeyboardInterrupt
            if self.action == "raise":
                raise RuntimeError("solver exploded")
            if self.action == "step":
                u = self.u.copy()
                u[U.ELEVATOR] -= 0.05
                return u, Diagnostics(status="stepped")
        return self.u, Diagnostics()


def make(action: str, at_s: float):
    return lambda ctx: _Scripted(ctx.trim.u, at_s, action)


#: What every recording controller was handed, in order (tests clear it).
RECORDED: list[ControlInput] = []


class _Recording:
    """Holds the trim and keeps every input it is given (in :data:`RECORDED`), so a test can
    compare what reached it through an FMU with what the bridge handed it directly."""

    name = "recording"

    def __init__(self, u_trim: np.ndarray) -> None:
        self.u = np.array(u_trim)

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        RECORDED.append(inp)
        return self.u, Diagnostics()


def make_recording(ctx) -> _Recording:
    return _Recording(ctx.trim.u)


class _ReportingEstimator:
    """Passes the measurement through and reports on every step, as a filter would: a
    counter in ``extra`` and, at ``at_s``, an event."""

    name = "reporting"

    def __init__(self, at_s: float) -> None:
        self.at_s, self.n = at_s, 0

    def step(self, meas, u_applied):
        self.n += 1
        events = [("estimator_reset", f"reset at {meas.t_s:.2f} s")] if (
            abs(meas.t_s - self.at_s) < 1e-9) else []
        return EstimatorOutput(meas.x, NO_DISTURBANCE, Diagnostics(
            status="ok" if meas.t_s < self.at_s else "reset", extra={"steps": float(self.n)},
            events=events))


def make_estimator(at_s: float):
    return lambda ctx: _ReportingEstimator(at_s)
