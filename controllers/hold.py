"""The do-nothing controller: holds the trim command. The bridge benchmark flies it."""

from __future__ import annotations

import numpy as np

from core.interfaces import ControlInput, ControllerContext, Diagnostics


class Hold:
    name = "hold"

    def __init__(self, u_trim: np.ndarray) -> None:
        self.u = np.array(u_trim, float)

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        return self.u, Diagnostics()


def make(ctx: ControllerContext) -> Hold:
    """The registry's factory ("hold")."""
    return Hold(ctx.trim.u)
