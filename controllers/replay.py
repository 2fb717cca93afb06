"""Open-loop replay of a command time series: flies a precomputed optimum (``viper bound``).

The series is piecewise constant: command ``u[k]`` (project input ordering, rad and 0..1) is
held from ``start_s + t_s[k]`` to ``start_s + t_s[k + 1]``. Before ``start_s`` the trim command
is held, after the last node the last command (the bound's hold ends in equilibrium, so that
is its natural continuation). Nothing is fed back: what JSBSim does with the command is the
point. The series rides in the controller options, so the run's log records what was flown.
"""

from __future__ import annotations

import numpy as np

from controllers.options import ReplayOptions
from core.interfaces import ControlInput, ControllerContext, Diagnostics

#: Time stamps are multiples of the plant step; this keeps a node exactly on a step from
#: falling into the previous interval by rounding (the log's ZOH uses the same 1 ns).
_EPS_S = 1e-9


class Replay:
    name = "replay"

    def __init__(self, u_trim: np.ndarray, start_s: float, t_s: np.ndarray, u: np.ndarray) -> None:
        self.u_trim = np.array(u_trim, float)
        self.start_s = float(start_s)
        self.t_s = np.asarray(t_s, float)
        self.u = np.asarray(u, float)

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        tau = inp.t_s - self.start_s
        if tau < -_EPS_S:
            return self.u_trim, Diagnostics(status="trim")
        k = int(np.searchsorted(self.t_s, tau + _EPS_S, side="right")) - 1
        if k >= len(self.u):
            return self.u[-1], Diagnostics(status="held")
        return self.u[k], Diagnostics(extra={"interval": float(k)})


def make(ctx: ControllerContext) -> Replay:
    """Registry factory ("replay"): :class:`controllers.options.ReplayOptions` (``t_s``: n+1
    node times from the start, s, increasing from 0; ``u``: n commands, each N_U long;
    ``start_s``, default 1.0)."""
    o = ReplayOptions.of(ctx.options)
    return Replay(ctx.trim.u, o.start_s, np.asarray(o.t_s, float), np.asarray(o.u, float))
