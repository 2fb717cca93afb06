"""The NMPC's options (``nmpc``, ``smpc``, ``smpc-fd``), and the scenario sets they name.

Angles in deg and rates in deg/s where the name says so (user-facing); the controller
converts. Options that follow from others: ``blocks`` from ``N`` (:func:`blocks_for`), the
disturbance channels from the estimator's (:meth:`NmpcOptions.with_disturbance`), the
scenarios from ``scenarios`` (:attr:`NmpcOptions.scenario_list`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from controllers.fault_detect import FdOptions
from core.channels import CHANNELS
from core.options import OptionError, Options, option
from core.prediction import AERO, INTEGRATORS

#: Where the limits the NMPC holds come from: the limits in force as the actuators report them,
#: the nominal ones (Table 5.2), or the chapter-3 fault detector's reconfiguration of them.
LIMITS = ("reported", "nominal", "detected")
#: daqp: the condensed, move-blocked QP; hpipm: the sparse QP, every interval free; ipopt:
#: the whole NLP to convergence (the benchmark's baseline).
SOLVERS = ("daqp", "hpipm", "ipopt")
#: The disturbance channels the prediction model always takes (zero where nothing estimates
#: them): one compiled model for every estimator and scenario set.
MODEL_CHANNELS = ("alpha", "beta", "p", "q", "r")
#: The input blocks of N = 20 (intervals each): short first, where the plan acts now.
BLOCKS_20 = (1, 1, 1, 2, 2, 3, 4, 6)
#: Scenario-tree leaves at most (a leaf is a whole plan in the QP).
MAX_LEAVES = 81


def blocks_for(N: int) -> tuple[int, ...]:
    """:data:`BLOCKS_20` scaled to ``N`` intervals: rounded, at least one interval each,
    summing to N (the largest block, the last of equals, gives or takes the difference);
    ``N`` blocks of one below 8."""
    if len(BLOCKS_20) > N:
        return (1,) * N
    b = [max(1, round(n * N / 20.0)) for n in BLOCKS_20]
    while sum(b) > N:
        i = max(range(len(b)), key=lambda j: (b[j], j))
        b[i] -= 1
    b[-1] += N - sum(b)
    return tuple(b)


@dataclass(frozen=True)
class Scenario:
    """One branch of the scenario tree: what the model may have wrong."""

    effectiveness: tuple[float, float, float]  # elevator, aileron, rudder deflection gains
    disturbance: dict[str, float]  # offsets added to the estimated disturbance, by channel
    probability: float


#: The aerodynamic error a scenario adds (rad/s^2 on p, q, r): about the surrogate's largest
#: moment error (3 % of a table's range) at the trim's dynamic pressure (ΔCm ~ 0.005 is
#: ~0.06 rad/s^2 on q at 500 ft/s, 15 000 ft).
AERO_ERROR = {"p": 0.05, "q": 0.05, "r": 0.02}
#: Surface effectiveness spread (a stall load, a damaged surface, the surrogate's
#: control-derivative error): +-20 %.
EFFECTIVENESS = (0.8, 1.0, 1.2)
#: Branch probabilities of a three-level uncertainty (low, nominal, high).
P3 = (0.25, 0.5, 0.25)


def _error(sign: float) -> dict[str, float]:
    return {c: sign * v for c, v in AERO_ERROR.items()}


#: The preset scenario sets by size: the model as it is; weak surfaces with the error that
#: needs them most, nominal, strong; every effectiveness with every aerodynamic error.
SCENARIO_SETS: dict[int, list[Scenario]] = {
    1: [Scenario((1.0, 1.0, 1.0), {}, 1.0)],
    3: [Scenario((e,) * 3, _error(s), p)
        for e, s, p in zip(EFFECTIVENESS, (-1.0, 0.0, 1.0), P3, strict=True)],
    9: [Scenario((e,) * 3, _error(s), pe * ps)
        for e, pe in zip(EFFECTIVENESS, P3, strict=True)
        for s, ps in zip((-1.0, 0.0, 1.0), P3, strict=True)],
}


def _gain(x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not 0.0 < x <= 10.0:
        raise ValueError
    return float(x)


def scenario_set(spec: int | list | tuple, channels: tuple[str, ...]) -> list[Scenario]:
    """The scenarios an option names: a preset size or explicit dicts (``effectiveness``: one
    or three gains, ``disturbance``: channel -> offset, ``probability``)."""
    if isinstance(spec, int) and not isinstance(spec, bool):
        if spec not in SCENARIO_SETS:
            raise ValueError(f"nmpc scenarios = {spec}; allowed presets: "
                             f"{', '.join(map(str, SCENARIO_SETS))} (or a list)")
        out = SCENARIO_SETS[spec]
    elif isinstance(spec, list | tuple) and spec:
        out = []
        for i, d in enumerate(spec):
            if not isinstance(d, dict) or set(d) - {"effectiveness", "disturbance",
                                                    "probability"}:
                raise ValueError(f"nmpc scenario {i}: {d!r}; allowed keys: effectiveness, "
                                 "disturbance, probability")
            try:
                e = d.get("effectiveness", 1.0)
                e = (_gain(e),) * 3 if not isinstance(e, list | tuple) else tuple(map(_gain, e))
                if len(e) != 3:
                    raise ValueError
            except (ValueError, TypeError):
                raise ValueError(f"nmpc scenario {i}: effectiveness {d.get('effectiveness')!r}; "
                                 "allowed: one or three gains in 0..10") from None
            dist = d.get("disturbance", {})
            p = d.get("probability", 1.0 / len(spec))
            if not isinstance(dist, dict) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    for v in dist.values()):
                raise ValueError(f"nmpc scenario {i}: disturbance {dist!r}; allowed: an object "
                                 "channel -> offset (a number)")
            if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 < p <= 1.0:
                raise ValueError(f"nmpc scenario {i}: probability {p!r}; allowed: 0 < p <= 1")
            out.append(Scenario(e, {str(k): float(v) for k, v in dist.items()}, float(p)))
    else:
        raise ValueError(f"nmpc scenarios = {spec!r}; allowed: 1, 3, 9 or a list of scenarios")
    for sc in out:
        bad = set(sc.disturbance) - set(channels)
        if bad:
            raise ValueError(f"nmpc scenario disturbance channel(s) {sorted(bad)}; allowed: "
                             f"{', '.join(channels)}")
    if abs(sum(sc.probability for sc in out) - 1.0) > 1e-6:
        raise ValueError(f"nmpc scenario probabilities sum to "
                         f"{sum(sc.probability for sc in out):g}; they must sum to 1")
    return out


@dataclass(frozen=True)
class NmpcOptions(Options):
    """The NMPC's tuning (see :mod:`controllers.nmpc` for what each weight weighs)."""

    component: ClassVar[str] = "nmpc"

    N: int = option(20, "shooting intervals of the horizon", lo=2, hi=200)
    dt_s: float = option(0.05, "shooting interval (the horizon is N * dt_s)", unit="s",
                         above=0.0, hi=1.0)
    aero: str = option("nn", "the model's aero: the NN surrogate, or JSBSim's tables (exact)",
                       choices=AERO)
    integrator: str = option("midpoint", "one step per interval (midpoint: half rk4's model "
                             "evaluations; the 40 deg pull-up, herbst and the stalled herbst "
                             "fly the same to 0.01 s)", choices=INTEGRATORS)
    solver: str = option("daqp", "daqp: condensed, move-blocked QP; hpipm: sparse QP, every "
                         "interval free; ipopt: the whole NLP to convergence (the benchmark's "
                         "baseline)", choices=SOLVERS)
    sqp_iters: int = option(1, "1: real-time iteration; more: SQP until the inputs move less "
                            "than sqp_tol", lo=1, hi=50)
    sqp_tol: float = option(1e-4, "SQP's stop: the scaled input change", above=0.0, hi=1.0)
    solver_options: dict[str, Any] = option({}, "passed to casadi.conic (casadi.nlpsol for "
                                            "ipopt)")
    blocks: tuple[int, ...] | None = option(None, "intervals per input block (daqp), summing "
                                            "to N (default: 1, 1, 1, 2, 2, 3, 4, 6 at N = 20, "
                                            "scaled to N)", lo=1, hi=200)
    offset_free: bool = option(True, "add the estimator's disturbance estimate to the model "
                               "(false: the plain NMPC)")
    disturbances: tuple[str, ...] | None = option(None, "the disturbance channels read from "
                                                  "the estimator (default: every one it "
                                                  "estimates)", choices=tuple(CHANNELS))
    # Bryson's rule: one unit of cost per this deviation
    alpha_deg: float = option(0.5, "alpha's deviation worth one unit of cost", unit="deg",
                              above=0.0, hi=90.0)
    beta_deg: float = option(0.5, "beta's", unit="deg", above=0.0, hi=90.0)
    phi_deg: float = option(2.0, "bank's", unit="deg", above=0.0, hi=180.0)
    p_dps: float = option(10.0, "p's", unit="deg/s", above=0.0, hi=1000.0)
    q_dps: float = option(4.0, "q's (5: 2.1 % overshoot at 40 deg with noisy sensors and the "
                          "UKF, 4: 1.7 %)", unit="deg/s", above=0.0, hi=1000.0)
    r_dps: float = option(5.0, "r's", unit="deg/s", above=0.0, hi=1000.0)
    vt_fps: float = option(1e3, "the speed error's (the throttle holds the speed through the "
                           "target, not this)", unit="ft/s", above=0.0, hi=1e6)
    speed_tau_s: float = option(5.0, "the target throttle recovers the reference speed at "
                                "this time constant", unit="s", above=0.0, hi=1000.0)
    surface_deg: float = option(20.0, "a surface command's away from the target's",
                                unit="deg", above=0.0, hi=180.0)
    throttle: float = option(0.3, "the throttle's away from the target's (the one that holds "
                             "the speed)", above=0.0, hi=100.0)
    rate_dps: float = option(30.0, "a surface rate's", unit="deg/s", above=0.0, hi=1000.0)
    terminal: float = option(10.0, "the last node's weights, times the stage ones", lo=0.0,
                             hi=1e6)
    budget_s: float | None = option(None, "a step slower than this falls back to the shifted "
                                    "plan (default: no budget)", unit="s", above=0.0, hi=10.0)
    target_iters: int = option(1, "Newton steps of the target a control step, from the last "
                               "target (it moves little)", lo=1, hi=50)
    limits: str = option("reported", "the limits held: reported (in force, as the actuators "
                         "report them), nominal (Table 5.2), detected (the chapter-3 fault "
                         "detector's)", choices=LIMITS)
    fd_options: FdOptions = option(FdOptions(), "the fault detector (limits = detected)")
    scenarios: int | tuple[dict[str, Any], ...] = option(
        1, "scenarios per branching: 1 (the NMPC), a preset of 3 or 9, or a list of "
        '{"effectiveness": [e, a, r] or one gain, "disturbance": {channel: offset}, '
        '"probability": p}', choices=tuple(SCENARIO_SETS))
    robust_horizon: int = option(1, "input blocks over which the scenarios branch", lo=1,
                                 hi=20)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.blocks is None:
            object.__setattr__(self, "blocks", blocks_for(self.N))
        if self.solver == "daqp" and sum(self.blocks) != self.N:
            raise self.refuse("blocks", list(self.blocks), f"positive integers summing to N "
                              f"= {self.N} (they sum to {sum(self.blocks)})")
        if self.limits != "detected" and self.fd_options != FdOptions():
            raise self.refuse("fd_options", self.fd_options.to_dict(), "the fault detector's "
                              "options with limits = detected")
        try:
            scen = scenario_set(self.scenarios, self.model_channels)
        except ValueError as e:
            raise OptionError(self.component, text=str(e)) from None
        object.__setattr__(self, "_scenarios", scen)
        if len(scen) > 1 and self.solver != "daqp":
            raise OptionError(self.component, text=f"nmpc solver {self.solver!r} solves one "
                              "scenario; the scenario tree needs solver daqp")
        if self.robust_horizon > len(self.blocks):
            raise self.refuse("robust_horizon", self.robust_horizon, f"1..{len(self.blocks)} "
                              "(the input blocks)")
        if len(scen) ** self.robust_horizon > MAX_LEAVES:
            raise self.refuse("robust_horizon", self.robust_horizon, f"a tree of at most "
                              f"{MAX_LEAVES} leaves ({len(scen)} scenarios ** robust_horizon)")

    @property
    def scenario_list(self) -> list[Scenario]:
        """The scenarios ``scenarios`` names (one, the model as it is, for the NMPC)."""
        return self._scenarios  # type: ignore[attr-defined]

    @property
    def read(self) -> tuple[str, ...]:
        """The disturbance channels read from the estimator (none for the plain NMPC)."""
        return (self.disturbances or ()) if self.offset_free else ()

    @property
    def model_channels(self) -> tuple[str, ...]:
        """The prediction model's disturbance channels: :data:`MODEL_CHANNELS` and any other
        the options read, in :data:`core.channels.CHANNELS` order."""
        want = set(MODEL_CHANNELS) | set(self.disturbances or ())
        return tuple(c for c in CHANNELS if c in want)

    def disturbance_asked(self) -> tuple[str, ...] | None:
        if not self.offset_free:
            return ()
        return self.disturbances

    def with_disturbance(self, channels: tuple[str, ...]) -> NmpcOptions:
        if self.disturbances is not None:
            return self
        return dataclasses.replace(self, disturbances=tuple(channels))
