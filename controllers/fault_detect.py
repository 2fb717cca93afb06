"""Time-varying elevator fault (stall load) detection and MPC reconfiguration (section 3.4).

The detector runs beside the MPC (Table 3.1). Every control step it predicts where a
fault-free elevator actuator would be, given the commands actually sent (the actuator model:
rate limit, then first-order lag, integrated at the plant's step), and compares it with the
position the sensors report. The cost (3.10) is the RMS of the difference over the last ``dd``
control steps:

    C_e(t) = sqrt( 1/dd * sum_{t+1-dd}^{t} (delta_e_actual - delta_e_predicted)^2 )

and ``C_e >= C_e^th`` means a fault. Table 3.1's reconfiguration, as implemented here:

1. (FD) ``C_e >= C_e^th``: fault detected. Its side is the sign of the mean residual (the
   surface stays *above* its prediction -> it cannot reach low deflections -> the lower bound
   is faulty). ``delta_e^f`` = the sensed position at detection.
2. (MPC) for ``delay_s`` after detection the faulty bound is set just inside the fault:
   lower ``delta_e^f + gamma`` (upper ``delta_e^f - gamma``), so every command is reachable.
3. (MPC) after the delay the bound is opened to ``delta_e^f - alpha`` (upper: ``+ alpha``)
   for another ``delay_s``, probing whether the limit has moved.
4. (FD) if after the probe the surface is still within ``alpha`` of ``delta_e^f`` the stall
   load is active: ``delta_e^f`` takes the sensed position and we go back to step 2 (this is
   how a limit that moves with time is followed; a residual above the threshold, e.g. when
   the limit closes in further, re-detects at once).
   Once the surface moves further than ``alpha`` from ``delta_e^f`` the stall load has ended:
5. (MPC) the original bounds are restored.

On every (re)detection the prediction is re-synchronised to the sensed position and the
residual window cleared, so one fault is not detected again and again from old residuals
(on a restore only the window is cleared: the model has tracked every command since).
Decisions go out as Diagnostics events: ``fault_detected``, ``limits_reconfigured``,
``limits_restored``.

The dissertation gives none of dd, C_e^th, gamma, alpha or the delay (chosen "by trial and
error", 3.6); the defaults below are ours, chosen as the text says: C_e^th above the RMS
residual of fault-free runs, dd long enough not to fire on one noisy sample.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, U
from core.interfaces import ControlInput
from core.options import Options, option

NOMINAL, TIGHT, PROBE = 0, 1, 2
_STATE_NAMES = {NOMINAL: "nominal", TIGHT: "tight", PROBE: "probe"}


@dataclass(frozen=True)
class FdOptions(Options):
    """Detector tuning (degrees and seconds in the names; converted inside)."""

    component: ClassVar[str] = "fd"

    window: int = option(5, "dd: the residual's window", unit="control steps", lo=1, hi=1000)
    threshold_deg: float = option(1.0, "C_e^th: a residual RMS at least this is a fault",
                                  unit="deg", above=0.0, hi=90.0)
    gamma_deg: float = option(0.5, "the margin inside the fault while the bound is tight",
                              unit="deg", above=0.0, hi=30.0)
    alpha_deg: float = option(2.0, "the probing margin, and the distance from the fault "
                              "position at which the stall load has ended", unit="deg",
                              above=0.0, hi=30.0)
    delay_s: float = option(0.5, "how long the tight bound holds before probing", unit="s",
                            lo=0.0, hi=60.0)
    lag_rps: float = option(20.2, "the fault-free actuator model's elevator lag (3.2.2)",
                            unit="rad/s", above=0.0, hi=1000.0)
    rate_dps: float = option(60.0, "the fault-free actuator model's rate limit (Table 2.3)",
                             unit="deg/s", above=0.0, hi=1000.0)
    substep_s: float = option(0.01, "integration step of the actuator model (the plant's)",
                              unit="s", lo=1e-4, hi=1.0)


class FaultDetector:
    """The FD module of Table 3.1 on the elevator, stepped once per control period."""

    def __init__(self, opts: FdOptions, period_s: float) -> None:
        self.o = opts
        self.period_s = float(period_s)
        n_sub = max(1, round(self.period_s / opts.substep_s))
        self._n_sub = n_sub
        self._h = self.period_s / n_sub
        self._decay = np.exp(-opts.lag_rps * self._h)
        self.reset()

    def reset(self) -> None:
        self.state = NOMINAL
        self.side: str | None = None  # "lower" or "upper"
        self.delta_f = np.nan  # rad
        self.t_fault = -np.inf
        self._pred: float | None = None  # predicted position, rad
        self._cmd_in: float = 0.0  # rate-limited command inside the model, rad
        self._res: deque[float] = deque(maxlen=self.o.window)
        self.ce = 0.0  # rad

    # -- the fault-free actuator model ---------------------------------------------------------
    def _predict(self, u_cmd: float, lower: float, upper: float) -> None:
        rate = self.o.rate_dps * DEG * self._h
        c = float(np.clip(u_cmd, lower, upper))
        for _ in range(self._n_sub):
            self._cmd_in += float(np.clip(c - self._cmd_in, -rate, rate))
            self._pred = self._decay * self._pred + (1 - self._decay) * self._cmd_in

    def _resync(self, actual: float) -> None:
        self._pred = actual
        self._cmd_in = actual
        self._res.clear()

    # -- one control step ---------------------------------------------------------------------
    def update(self, inp: ControlInput, nominal: SurfaceLimits
               ) -> tuple[SurfaceLimits, list[tuple[str, str]], dict[str, float]]:
        """Limits the MPC must use now, the events of this step and values for the log."""
        o, e = self.o, U.ELEVATOR
        actual = float(inp.surfaces[e])
        events: list[tuple[str, str]] = []
        if not np.isfinite(actual):  # the preset has no surface sensor: nothing to detect from
            return nominal, events, {"fd_state": -1.0}
        if self._pred is None:
            self._resync(actual)
        else:
            self._predict(float(inp.u_prev[e]), float(nominal.lower[e]), float(nominal.upper[e]))
        r = actual - self._pred
        self._res.append(r)
        self.ce = float(np.sqrt(np.sum(np.square(self._res)) / o.window))
        t = inp.t_s
        if self.ce >= o.threshold_deg * DEG:  # steps 1 (and re-detection while faulty)
            side = "lower" if np.mean(self._res) > 0 else "upper"
            events.append(("fault_detected",
                           f"elevator residual RMS {self.ce / DEG:.2f} deg >= "
                           f"{o.threshold_deg:g} deg over {o.window} steps: stall load on the "
                           f"{side} bound at {actual / DEG:.2f} deg"))
            self.side, self.delta_f, self.t_fault, self.state = side, actual, t, TIGHT
            self._resync(actual)
            events.append(self._reconfigured_event(nominal))
        elif self.state != NOMINAL:
            if abs(actual - self.delta_f) > o.alpha_deg * DEG:  # step 4 -> 5: load ended
                self.state, self.side = NOMINAL, None
                events.append(("limits_restored",
                               f"elevator {actual / DEG:.2f} deg moved more than "
                               f"{o.alpha_deg:g} deg from the fault position "
                               f"{self.delta_f / DEG:.2f} deg: original limits restored"))
                # no resync here: since detection every command was reachable, so the model
                # has tracked the actuator; resyncing its rate-limiter state would not
                self._res.clear()
            elif self.state == TIGHT and t >= self.t_fault + o.delay_s - 1e-9:  # step 3
                self.state, self.t_fault = PROBE, t
                events.append(self._reconfigured_event(nominal))
            elif self.state == PROBE and t >= self.t_fault + o.delay_s - 1e-9:
                # step 4: still within alpha after a probe -> active; follow it, back to 2
                self.delta_f, self.t_fault, self.state = actual, t, TIGHT
                events.append(self._reconfigured_event(nominal))
        lim = self.limits(nominal)
        extra = {"fd_ce_deg": self.ce / DEG, "fd_state": float(self.state),
                 "fd_lower_deg": float(lim.lower[e] / DEG),
                 "fd_upper_deg": float(lim.upper[e] / DEG)}
        return lim, events, extra

    def limits(self, nominal: SurfaceLimits) -> SurfaceLimits:
        """The nominal limits with the faulty elevator bound reconfigured (Table 3.1)."""
        lim = nominal.copy()
        if self.state == NOMINAL:
            return lim
        e, o = U.ELEVATOR, self.o
        margin = o.gamma_deg * DEG if self.state == TIGHT else -o.alpha_deg * DEG
        if self.side == "lower":
            lim.lower[e] = float(np.clip(self.delta_f + margin, nominal.lower[e],
                                         nominal.upper[e]))
        else:
            lim.upper[e] = float(np.clip(self.delta_f - margin, nominal.lower[e],
                                         nominal.upper[e]))
        return lim

    def _reconfigured_event(self, nominal: SurfaceLimits) -> tuple[str, str]:
        lim = self.limits(nominal)
        b = lim.lower[U.ELEVATOR] if self.side == "lower" else lim.upper[U.ELEVATOR]
        return ("limits_reconfigured",
                f"elevator {self.side} bound {b / DEG:.2f} deg ({_STATE_NAMES[self.state]}, "
                f"fault position {self.delta_f / DEG:.2f} deg)")
