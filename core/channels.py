"""The disturbance channels, defined once: where an estimated model error enters the
prediction model (offset-free MPC, dissertation 5.5).

A channel is named by the state whose derivative it adds to; its value is in that state's
unit per second (``"q"``: rad/s^2 on q_dot; ``"vt"``: ft/s^2 on Vt_dot). The prediction
model's index of each is a state of its gravity form (:class:`aircraft.states.G`).
"""

from __future__ import annotations

from aircraft.states import G

#: Disturbance channels by name, in the prediction model's terms.
CHANNELS: dict[str, G] = {"alpha": G.ALPHA, "beta": G.BETA, "p": G.P, "q": G.Q, "r": G.R,
                          "vt": G.VT}
