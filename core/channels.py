"""The disturbance channels, defined once: where an estimated model error enters the
prediction model (offset-free MPC, dissertation 5.5).

A channel is named by the state whose derivative it adds to; its value is in that state's
unit per second (``"q"``: rad/s^2 on q_dot; ``"vt"``: ft/s^2 on Vt_dot). The prediction
model's index of each is a state of its gravity form (:class:`aircraft.states.G`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from aircraft.states import G

#: Disturbance channels by name, in the prediction model's terms.
CHANNELS: dict[str, G] = {"alpha": G.ALPHA, "beta": G.BETA, "p": G.P, "q": G.Q, "r": G.R,
                          "vt": G.VT}


class Disturbance(NamedTuple):
    """An estimator's disturbance estimate: one value per channel, in ``channels``' order
    (a NamedTuple: one is made every control step)."""

    channels: tuple[str, ...]
    values: np.ndarray  # (len(channels),)

    def pick(self, channels: tuple[str, ...]) -> np.ndarray:
        """The values of ``channels`` (each must be estimated: :class:`KeyError` naming the
        first that is not)."""
        idx = []
        for c in channels:
            if c not in self.channels:
                raise KeyError(f"disturbance channel {c!r} is not estimated (estimated: "
                               f"{', '.join(self.channels) or 'none'})")
            idx.append(self.channels.index(c))
        return self.values[idx]


#: The estimate of an estimator that estimates none.
NO_DISTURBANCE = Disturbance((), np.zeros(0))

