"""The options of the linear controllers and the replay: LQR, LMPC (and with its fault
detector), move blocking, replay (the NMPC's are :mod:`controllers.nmpc_options`).

Plain data on :class:`core.options.Options`, kept apart from the controllers' code so that
``viper list`` and ``viper run --help`` describe them without importing a solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import Any, ClassVar

from aircraft.linearize import PULLUP_ALPHAS_DEG, PULLUP_VT_FRACTIONS
from aircraft.states import N_U
from controllers.fault_detect import FdOptions
from core.options import OptionError, Options, option

# ------------------------------------------------------------------------------------ LQR
#: The LQR's schedule: the frozen pull-up grid up to 40 deg (27 points + the trim). A finer
#: one (-5..40 deg by 4-5, 4 airspeeds) flew the pull-ups within 0.1 s and 0.3 % of these; a
#: coarser one (every 10 deg) lost ~0.1 s. The grid's 45 deg point is the LMPC's, for its
#: 45 deg holds; the LQR's runs were measured without it (above 40 deg it holds 40's gains).
LQR_ALPHAS_DEG = tuple(a for a in PULLUP_ALPHAS_DEG if a <= 40.0)


@dataclass(frozen=True)
class LqrOptions(Options):
    component: ClassVar[str] = "LQR"

    scheduled: bool = option(True, "gain-schedule over alpha and Vt (false: the one "
                             "linearisation at trim)")
    alphas_deg: tuple[float, ...] = option(LQR_ALPHAS_DEG, "the schedule's alphas",
                                           unit="deg", lo=-20.0, hi=45.0)
    vt_fractions: tuple[float, ...] = option(PULLUP_VT_FRACTIONS, "the schedule's airspeeds, "
                                             "as fractions of the trim's", lo=0.2, hi=1.0)
    ref_filter_rad_s: float = option(3.0, "bandwidth of the alpha command shaping (0: off; "
                                     "critically damped, 10-90 % rise 3.36 / w)",
                                     unit="rad/s", lo=0.0, hi=50.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.alphas_deg) > 40 or len(self.vt_fractions) > 10:
            raise self.refuse("alphas_deg", list(self.alphas_deg), "at most 40 alphas and 10 "
                              "airspeeds (each point is a JSBSim linearisation)")


# ----------------------------------------------------------------------------------- LMPC
#: Tuning that differs from :class:`LmpcOptions`'s (the linear-model reproduction's), per
#: airframe (:attr:`aircraft.plant.PlantInfo.airframe`).
#:
#: ``f16-6dof`` (JSBSim): one linearisation at trim is far from the aircraft at 30 deg and
#: 250 ft/s (elevator power falls with dynamic pressure): with it the dissertation's r = 1
#: makes the plan bang-bang and the loop oscillates (measured: 16 % overshoot, no settling of
#: the return), r = 100 and a 1.6 s horizon fly 30 deg (about 9 % overshoot) but not 40 (55 %,
#: then the aircraft stalls out and the run aborts). So the prediction model is scheduled over
#: frozen pull-up points (as the LQR's gains are), looked up at the alpha *reference*: the
#: model of the point the hold will be at. Looked up at the measured alpha instead, the plan
#: is made with the low-alpha model all the way up and overshoots (23 % at 40 deg); halfway,
#: 19 %. r = 50 (of 30, 50, 100, 300 measured with the reference lookup) flies 30, 40 and 45
#: deg within 7 % overshoot; see harness/studies/lmpc.py's jsbsim comparison.
#:
#: ``pitch`` (model 4.7, chapter 4): section 4.4's horizon 10, the weights of the reproduction
#: (the dissertation prints none): theta error 1 per deg^2, move 0.1 per deg^2; the pitch
#: bound's slack penalty and OSQP's settings pinned here so the reproduction does not move
#: when lmpc retunes its own defaults: a fixed rho-update interval makes OSQP's iterations
#: (and so the runs) repeatable; its default times them by the setup's wall clock.
AIRFRAME_DEFAULTS: dict[str, dict[str, Any]] = {
    "f16-6dof": {"P": 80, "N": 10, "r": (50.0, 50.0), "scheduled": True,
                 "sched_alpha": "reference"},
    "pitch": {"P": 10, "N": 10, "q": (1.0,), "r": (0.1,), "slack_weights": (1e4, 1e3),
              "osqp": {"eps_abs": 1e-4, "eps_rel": 1e-4, "adaptive_rho_interval": 25}},
}
#: The linear MPC's QP solvers (:data:`controllers.qp.SOLVERS`: why DAQP by default).
QP_SOLVERS = ("daqp", "qpoases", "osqp")


@dataclass(frozen=True)
class LmpcOptions(Options):
    """Tuning, with the values used for the dissertation reproduction (harness/studies/lmpc.py);
    per airframe, :data:`AIRFRAME_DEFAULTS` over them."""

    component: ClassVar[str] = "lmpc"

    P: int = option(40, "prediction horizon", unit="steps", lo=1, hi=400)
    N: int = option(10, "control horizon (at most P)", unit="steps", lo=1, hi=200)
    q: tuple[float, ...] = option((1.0, 0.0, 0.0), "output weights, one per output of the "
                                  "design model (2.4.3.3: alpha only)", lo=0.0, hi=1e9)
    r: tuple[float, ...] = option((1.0, 1.0), "input increment weights, one per input of the "
                                  "design model (2.4.3.3: identity)", above=0.0, hi=1e9)
    preview: bool = option(False, "use the future reference (the dissertation holds r(k), "
                           "1.44)")
    slack_weights: tuple[float, float] = option((1.0, 100.0), "the soft output bounds' "
                                                "slack penalty: quadratic, linear", lo=0.0,
                                                hi=1e12)
    osqp: dict[str, Any] = option({}, "OSQP settings (solver osqp only)")
    solver: str = option("daqp", "QP solver", choices=QP_SOLVERS)
    scheduled: bool = option(False, "JSBSim only: schedule the prediction model over frozen "
                             "pull-up points (alpha, Vt) instead of the one linearisation at "
                             "trim")
    alphas_deg: tuple[float, ...] = option(PULLUP_ALPHAS_DEG, "the schedule's alphas",
                                           unit="deg", lo=-20.0, hi=45.0)
    vt_fractions: tuple[float, ...] = option(PULLUP_VT_FRACTIONS, "the schedule's airspeeds, "
                                             "as fractions of the trim's", lo=0.2, hi=1.0)
    sched_alpha: str = option("measured", "the alpha the schedule is looked up at: the "
                              "measured one, the alpha reference (where the hold will be) or "
                              "halfway", choices=("measured", "reference", "mean"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.N > self.P:
            raise self.refuse("N", self.N, f"an integer 1..P ({self.P})")
        if len(self.alphas_deg) > 40 or len(self.vt_fractions) > 10:
            raise self.refuse("alphas_deg", list(self.alphas_deg), "at most 40 alphas and 10 "
                              "airspeeds (each point is a JSBSim linearisation)")

    @classmethod
    def defaults_for(cls, airframe: str) -> dict[str, Any]:
        return dict(AIRFRAME_DEFAULTS.get(airframe, {}))


@dataclass(frozen=True)
class LmpcFdOptions(LmpcOptions):
    """The LMPC with the fault detector of section 3.4 (``lmpc-fd``)."""

    component: ClassVar[str] = "lmpc-fd"

    fd: FdOptions = option(FdOptions(), "the fault detector (Table 3.1)")


# ------------------------------------------------------------------------------- blocking
BLOCKING_STRATEGIES = ("none", "fixed", "moving", "lqr")


@dataclass(frozen=True)
class BlockingOptions(LmpcOptions):
    """How to block (chapter 4), beside every option of the LMPC it blocks.

    ``e_th`` is in the project's input units (rad for surfaces, 0..1 for throttle), divided
    per input by ``u_scale`` (default 1). The offline LQR of (4.6) weighs the tracked outputs
    with the LMPC's ``q``, their integrals with ``lqr_qe`` and the inputs with ``lqr_r``
    (default the LMPC's ``r``), all in its design units.
    """

    component: ClassVar[str] = "blocking"

    strategy: str = option("lqr", "none | fixed | moving (window) | lqr (section 4.3)",
                           choices=BLOCKING_STRATEGIES)
    block: int = option(3, "rows per block (fixed, moving)", unit="steps", lo=1, hi=200)
    blocks: tuple[int, ...] | None = option(None, "fixed only: explicit block lengths, "
                                            "summing to N", unit="steps", lo=1, hi=200)
    e_th: float = option(1e-3, "the LQR blocking's threshold on the change of the input "
                         "increment", unit="rad", lo=0.0, hi=10.0)
    e_th_rel: float | None = option(None, "if set: e_th is this times the largest LQR "
                                    "change", lo=0.0, hi=1.0)
    lqr_qe: float = option(0.1, "the offline LQR's integral weight", lo=0.0, hi=1e9)
    lqr_r: tuple[float, ...] | None = option(None, "the offline LQR's input weights "
                                             "(default: the LMPC's r)", above=0.0, hi=1e9)
    u_scale: tuple[float, ...] | None = option(None, "per-input scale of e_th (default 1)",
                                               above=0.0, hi=1e9)
    prebuild: bool = option(True, "set up every window's QP before the run (T is known "
                            "offline)")
    shift_warm_start: bool | None = option(None, "start each QP from the last plan shifted "
                                           "(default: for the time-varying strategies)")

    def __post_init__(self) -> None:
        if isinstance(self.strategy, str) and self.strategy not in BLOCKING_STRATEGIES:
            raise OptionError(self.component, text=f"blocking strategy {self.strategy!r}; "
                              f"allowed: {', '.join(BLOCKING_STRATEGIES)}")
        super().__post_init__()


# --------------------------------------------------------------------------------- replay
@dataclass(frozen=True)
class ReplayOptions(Options):
    """A command series, piecewise constant: ``u[k]`` from ``start_s + t_s[k]`` to
    ``start_s + t_s[k + 1]`` (``viper bound`` writes them)."""

    component: ClassVar[str] = "replay"

    t_s: tuple[float, ...] = option((), "node times from the start, from 0, increasing (n+1 "
                                    "of them)", unit="s", lo=0.0, hi=3600.0)
    u: tuple[tuple[float, ...], ...] = option((), "one command per interval (n of them, "
                                              "each throttle 0..1, elevator, aileron, rudder "
                                              "rad)", lo=-10.0, hi=10.0)
    start_s: float = option(1.0, "when the series starts (the trim command before)", unit="s",
                            lo=0.0, hi=3600.0)

    def __post_init__(self) -> None:
        s = self.start_s
        if isinstance(s, int | float) and not isinstance(s, bool) and s < 0.0:  # as it said
            raise OptionError(self.component, text=f"replay: start_s = {self.start_s}; "
                              "allowed: >= 0")
        super().__post_init__()
        if not self.t_s or not self.u:
            raise OptionError(self.component, text="controller 'replay' needs options t_s "
                              "(node times, s) and u (one command per interval); `viper "
                              "bound` writes them")
        n_u = N_U
        if len(self.u) != len(self.t_s) - 1 or any(len(c) != n_u for c in self.u):
            raise OptionError(self.component, text=f"replay: t_s has {len(self.t_s)} times, u "
                              f"{len(self.u)} commands of {sorted({len(c) for c in self.u})} "
                              f"entries; allowed: n+1 times and (n, {n_u}) commands")
        if self.t_s[0] != 0.0 or any(b <= a for a, b in pairwise(self.t_s)):
            raise OptionError(self.component, text="replay: t_s must start at 0 and increase")
