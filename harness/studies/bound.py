"""The physical limit: time-optimal maneuvers of the CasADi F-16 under the plant's actuators.

What a controller's rise and settling times should be read against: the least time the
airframe (table aero, which equals JSBSim's forces and moments) needs for a maneuver, with the
plant's own actuators (:mod:`aircraft.actuators`: 20.2 rad/s lags, the rate and position limits
of each surface) and the engine as modelled. Solved as a minimum-time optimal control problem,
then flown open loop on JSBSim through the bridge (``controllers/replay.py``).

The problem's transcription, solver and checks are in :mod:`harness.studies.bound_ocp`; here
are the maneuvers posed on it, the flights (guesses, replays, the controllers beside the
bound), the JSON, the plot, the README's table and ``viper bound``.

**The pull-up**: three problems, each the least time of one metric of :mod:`harness.metrics`,
so each number bounds that metric (not a property of one trajectory):

* **settling** (the headline optimum, replayed on JSBSim): least ``t_c`` such that alpha is in
  the 2 % band from ``t_c`` on. "From then on" is made precise as a **hold** phase of fixed
  length (``hold_s``, 1 s) after the capture with alpha in the band at every node, ending in
  equilibrium of the short period: alpha on the target, ``alpha_dot = q_dot = 0`` and the
  elevator at rest. The issue's "pitch rate zero" is read as this: holding 40 deg of alpha at
  500 ft/s the lift is ~4 g, the flight path turns up at ~14 deg/s and the body must turn with
  it (q = gamma_dot), so body q = 0 is not a hold of alpha; q_dot = 0 and alpha_dot = 0 are.
  A terminal equilibrium alone would let the optimum pass through the band on its way out; a
  hold alone would let it drift across the band within the hold.
* **rise** (10-90 %): to the 10 % level (alpha below it, a free phase of at most
  ``RECOVER_MAX_S`` that may not gain airspeed), from there to 90 % (below it: first
  crossings); least time of the second phase. Nothing after the 90 % crossing is asked: a
  rise time does not depend on it, so any controller's is at least this.
* **time to band**: least time to the band's near edge (first entry), likewise.

Free phases the objective does not time weigh 1e-3 per second (so they are not degenerate);
that can lengthen the timed phase only by 1e-3 of the time it saves them.

**The Herbst-type reversal**: least time to a heading turned by at least 180 deg, with
|beta| within the maneuver's bound (herbst.toml: 3 deg) at every node, back to wings level
(|phi| within the maneuver's 10 deg, p and r within 5 deg/s) with alpha within the
maneuver's 2 deg of trim and the pitch within 30 deg of level. Pitch stays within 30 deg
throughout by default (a turn, as herbst.toml flies it); ``--max-pitch-deg 85`` (the Euler
angles' limit: a loop over the top is outside this model's reach) lets it dive through the
vertical instead.

**Guesses** come from a flown run (the LQR pull-up or Herbst through the bridge, read back from
its MCAP log): the problem's phases are laid onto the run's own crossing times; the surface
rates are the run's.

"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft import actuators as act
from aircraft.states import DEG, INPUT_NAMES, STATE_NAMES, S, U
from harness.studies.bound_ocp import (
    ALPHA_TABLE_RAD,
    POS,
    TABLE_CORNER,
    THETA_MAX_RAD,
    VT_MIN_FPS,
    Flown,
    Guess,
    Phase,
    Problem,
    Solution,
    constraint_check,
    dynamics_residual,
    solve,
)

#: Longest free lead-in of the rise problem (to the 10 % level), s.
RECOVER_MAX_S = 3.0
#: The replay's plant rate and control period: 1 kHz, so the command follows cmd(t) closely
#: (the lag sees a 1 ms hold: 98 % of the asked rate).
REPLAY_RATE_HZ = 1000.0
#: The replay starts where the maneuvers step (pullup.toml's alpha step, herbst.toml's ramp).
REPLAY_START_S = 1.0


# ------------------------------------------------------------------------------- flown runs


def read_flown(log_path: str | Path, start_s: float = REPLAY_START_S) -> Flown:
    """The run in ``log_path`` from ``start_s`` on (the log is the record)."""
    from harness.log import read_run

    run = read_run(log_path)
    t = run.plant["t_s"]
    keep = t >= start_s - 1e-9
    xa = np.column_stack([run.plant["x"], run.plant["surfaces"][:, list(act.SURFACES)]])
    return Flown(t[keep] - start_s, xa[keep], run.plant["u_cmd"][keep], str(log_path))


def fly(maneuver: str, controller: str, out: Path, vt_fps: float, alt_ft: float,
        target_deg: float | None = None, duration_s: float | None = None,
        options: dict | None = None, plant_rate_hz: float = 100.0,
        control_period_s: float = 0.02) -> Path:
    """One JSBSim run through the bridge (full sensors, as ``viper run``); its log's path."""
    from harness.bridge import RunConfig, run

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res = run(RunConfig(maneuver=maneuver, controller=controller, plant="jsbsim",
                        vt_fps=vt_fps, alt_ft=alt_ft, target_deg=target_deg,
                        duration_s=duration_s, controller_options=dict(options or {}),
                        plant_rate_hz=plant_rate_hz, control_period_s=control_period_s,
                        out=out))
    if res.status != "ok":
        raise RuntimeError(f"{controller} on {maneuver} aborted: {res.reason} (log {out})")
    return res.log_path


def trim_state(vt_fps: float, alt_ft: float) -> np.ndarray:
    """JSBSim's trim at (vt, h) as the augmented start (surfaces at their trim commands): the
    replay holds that trim until it starts, so JSBSim is there when it does."""
    from aircraft.jsbsim_plant import JSBSimPlant

    trim = JSBSimPlant(0.01).trim(vt_fps, alt_ft)
    return np.r_[trim.x, trim.u[list(act.SURFACES)]]


def replay(sol: Solution, maneuver: str, out: Path, vt_fps: float, alt_ft: float,
           target_deg: float | None = None) -> Path:
    """Fly the optimum's command open loop on JSBSim through the bridge (1 kHz), from
    ``REPLAY_START_S`` to the optimum's end; its log's path. The command series (sampled at
    the control period) rides in the controller options, so the log holds what was flown."""
    dt = 1.0 / REPLAY_RATE_HZ
    n = math.ceil(sol.final_time_s / dt - 1e-9)
    t = np.arange(n + 1) * dt
    opts = {"start_s": REPLAY_START_S, "t_s": t.tolist(), "u": sol.commands(t[:-1]).tolist()}
    return fly(maneuver, "replay", out, vt_fps, alt_ft, target_deg,
               duration_s=REPLAY_START_S + n * dt, options=opts, plant_rate_hz=REPLAY_RATE_HZ,
               control_period_s=dt)


def alpha_error(sol: Solution, log_path: Path) -> dict[str, float]:
    """Largest |alpha model - alpha JSBSim| (deg) of the replay: over its first second and
    over the whole optimum (the model re-integrated finely, at the log's plant times)."""
    fl = read_flown(log_path)
    ts, xs = sol.simulate()
    keep = fl.t_s <= sol.final_time_s + 1e-9
    err = np.abs(np.interp(fl.t_s[keep], ts, xs[:, S.ALPHA]) - fl.x[keep, S.ALPHA]) / DEG
    first = fl.t_s[keep] <= 1.0 + 1e-9
    return {"max_alpha_error_first_s_deg": float(err[first].max()),
            "max_alpha_error_deg": float(err.max()),
            "at_s": float(fl.t_s[keep][int(np.argmax(err))])}


# ------------------------------------------------------------------------------- the pull-up

#: The pull-up problems: the metric each one minimises.
PULLUP_KINDS = ("settle", "rise", "band")
#: Intervals per phase (settle: capture, hold; rise: to 10 %, 10-90 %; band: reach).
#: ``--coarse`` divides them.
PULLUP_N = {"settle": (40, 20), "rise": (12, 24), "band": (36,)}
#: The problems' band is this share of the metric's: alpha between nodes may bulge past a
#: node's bound, which the metric would count (measured with 0.98: 0.012 deg past the band
#: in the hold's 50 ms intervals, 0.5 % of the 30 deg pull-up's band; the re-integrated
#: optimum then "settled" 0.18 s late). 0.9 costs the bound a few ms.
BAND_MARGIN = 0.9


@dataclass(frozen=True)
class PullupSpec:
    """A pull-up from the augmented trim ``x0`` to ``target_rad`` (alpha) and the metric
    levels it is judged by (:mod:`harness.metrics`: 10-90 % rise, 2 % band)."""

    x0: np.ndarray
    target_rad: float
    hold_s: float = 1.0

    @property
    def alpha0(self) -> float:
        return float(self.x0[S.ALPHA])

    @property
    def band_rad(self) -> float:
        from harness.metrics import SETTLING_BAND

        return SETTLING_BAND * abs(self.target_rad - self.alpha0)

    def level(self, fraction: float) -> float:
        return self.alpha0 + fraction * (self.target_rad - self.alpha0)


def pullup_problem(spec: PullupSpec, kind: str, n: tuple[int, ...] | None = None) -> Problem:
    """The pull-up problem of one kind (module docstring); ``n``: intervals per phase."""
    if kind not in PULLUP_KINDS:
        raise ValueError(f"pull-up problem {kind!r}; allowed: {', '.join(PULLUP_KINDS)}")
    if spec.target_rad <= spec.alpha0 + 1.0 * DEG:
        raise ValueError(f"target alpha {spec.target_rad / DEG:.2f} deg is not above trim "
                         f"({spec.alpha0 / DEG:.2f} deg) by 1 deg: only pull-ups are posed")
    n = n or PULLUP_N[kind]
    tgt, band = spec.target_rad, spec.band_rad
    in_band = {S.ALPHA: (tgt - BAND_MARGIN * band, tgt + BAND_MARGIN * band)}
    hold = Phase("hold", n[-1], duration_s=spec.hold_s, path=in_band,
                 end={S.ALPHA: (tgt, tgt)}, steady=(S.ALPHA, S.Q, POS[0]))
    if kind == "settle":
        phases = (Phase("capture", n[0], timed=True, end=in_band), hold)
    elif kind == "band":
        edge = tgt - band
        phases = (Phase("reach", n[0], timed=True, path={S.ALPHA: (-np.inf, edge)},
                        end={S.ALPHA: (edge, edge)}),)
    else:
        a10, a90 = spec.level(0.1), spec.level(0.9)
        vt0 = float(spec.x0[S.VT])
        phases = (Phase("to10", n[0], path={S.ALPHA: (-np.inf, a10)},
                        end={S.ALPHA: (a10, a10), S.VT: (VT_MIN_FPS, vt0)},
                        max_s=RECOVER_MAX_S),
                  Phase("rise", n[1], timed=True, path={S.ALPHA: (-np.inf, a90)},
                        end={S.ALPHA: (a90, a90)}))
    # A target at the tables' end (45 deg) has half its band beyond them; there JSBSim holds
    # the end values and so does the model (equal, if not physics). Bounding alpha at the end
    # made the hold's equilibrium sit on the bound and IPOPT ran out of iterations (measured:
    # settling at 45 deg, 500 iterations from the flight and from the band optimum).
    return Problem(f"pullup_{kind}", spec.x0, phases, symmetric=True,
                   alpha_max_rad=max(ALPHA_TABLE_RAD[1], tgt + band))


def _first(t: np.ndarray, ok: np.ndarray, default: float) -> float:
    i = np.flatnonzero(ok)
    return float(t[i[0]]) if i.size else default


def pullup_guess(flown: Flown, spec: PullupSpec, kind: str) -> Guess:
    """The flown pull-up (from its step on) cut at its own crossings of the problem's
    levels: 10 %, 90 %, the band's edge (its first entry; the capture's end in a settle
    problem, whose hold then starts as the run goes on)."""
    t, a = flown.t_s, flown.x[:, S.ALPHA]
    end = float(t[-1])
    t_band = _first(t, a >= spec.target_rad - spec.band_rad, 0.5 * end)
    t10 = _first(t, a >= spec.level(0.1), 0.2 * t_band)
    t90 = _first(t, a >= spec.level(0.9), 0.8 * t_band)
    hold = spec.hold_s
    ends = {"settle": (t_band, t_band + hold), "band": (t_band,), "rise": (t10, t90)}[kind]
    if ends[-1] > end:  # a short run: its crossings compressed onto it
        ends = tuple(e * end / ends[-1] for e in ends)
    return Guess(t, flown.x, flown.u[:, U.THROTTLE], ends)


def pullup_metrics(sol: Solution, spec: PullupSpec) -> dict:
    """The optimum's metrics by :func:`harness.metrics.step_metrics` (re-integrated at 1 ms,
    the step at t = 0), plus ``time_to_band_s``: its first entry into the same 2 % band."""
    from harness.metrics import SETTLING_BAND, step_metrics

    ts, xs = sol.simulate()
    # The hold ends in equilibrium on the target: continued there (a tail 9x the optimum's
    # length), the metrics' final value is the target, as the problem's band is.
    tail = ts[-1] + np.linspace(0.0, 9.0 * ts[-1], 200)[1:]
    t = np.r_[-1e-3, ts, tail]
    a = np.r_[spec.alpha0, xs[:, S.ALPHA], np.full(tail.size, spec.target_rad)]
    m = step_metrics(t, a, np.where(t < 0, spec.alpha0, spec.target_rad))
    st = m["steps"][0]
    band = SETTLING_BAND * abs(st["y_final"] - spec.alpha0)
    inside = np.flatnonzero(np.abs(xs[:, S.ALPHA] - st["y_final"]) <= band)
    return {"rise_time_s": m["rise_time_s"], "settling_time_s": m["settling_time_s"],
            "time_to_band_s": float(ts[inside[0]]) if inside.size else None,
            "overshoot_pct": m["overshoot_pct"], "peak_deg": st["peak"] / DEG}


# ------------------------------------------------------------------------------- the Herbst

#: The end of the reversal, beside the maneuver's criteria (harness/maneuvers/herbst.toml:
#: heading >= 180 deg, |beta| <= 3 deg throughout, |phi| <= 10 deg and alpha within 2 deg of
#: the trim at the end): wings level means the roll and yaw rates at rest too (within
#: HERBST_FINAL_RATE_RAD_S), and the pitch within HERBST_FINAL_PITCH_RAD of level (the LQR's
#: own reversal ends in a 22 deg dive; steeper, the heading of a near-vertical body turns for
#: free: the Euler angles' singularity, not a reversal).
HERBST_FINAL_RATE_RAD_S = 5.0 * DEG
HERBST_FINAL_PITCH_RAD = 30.0 * DEG
#: Pitch bound throughout (default): the herbst maneuver is a turn, not a split-S. Left at
#: the Euler limit (85 deg), the least time is a dive through the vertical (measured: 8.95 s,
#: theta -83 deg), a different maneuver than any controller flies on herbst.toml.
HERBST_PITCH_MAX_DEG = 30.0
HERBST_PITCH_MAX_RAD = HERBST_PITCH_MAX_DEG * DEG
HERBST_N = 60


@dataclass(frozen=True)
class HerbstSpec:
    """The reversal's bounds, from the maneuver's criteria (rad)."""

    beta_max_rad: float
    final_phi_rad: float
    final_alpha_rad: float
    heading_change_rad: float

    @classmethod
    def from_maneuver(cls, name: str = "herbst") -> HerbstSpec:
        from harness import maneuvers

        c = maneuvers.load(name).criteria
        return cls(c["beta_abs_max_deg"] * DEG, c["final_phi_abs_max_deg"] * DEG,
                   c["final_alpha_error_max_deg"] * DEG, c["heading_change_min_deg"] * DEG)


def herbst_problem(x0: np.ndarray, spec: HerbstSpec, n: int = HERBST_N,
                   theta_max_rad: float = HERBST_PITCH_MAX_RAD) -> Problem:
    """Least time to a heading turned right by at least the spec's change (180 deg), |beta|
    within its bound at every node, ending wings level (module docstring and
    :data:`HERBST_FINAL_PITCH_RAD`): |phi| within the maneuver's bound, p and r at rest,
    alpha within the maneuver's 2 deg of trim, the pitch within 30 deg of level; the pitch
    within ``theta_max_rad`` throughout (:data:`HERBST_PITCH_MAX_RAD`)."""
    a0, psi0 = float(x0[S.ALPHA]), float(x0[S.PSI])
    rate = (-HERBST_FINAL_RATE_RAD_S, HERBST_FINAL_RATE_RAD_S)
    end = {S.PSI: (psi0 + spec.heading_change_rad, psi0 + 2.0 * np.pi),
           S.PHI: (-spec.final_phi_rad, spec.final_phi_rad), S.P: rate, S.R: rate,
           S.ALPHA: (a0 - spec.final_alpha_rad, a0 + spec.final_alpha_rad),
           S.THETA: (-HERBST_FINAL_PITCH_RAD, HERBST_FINAL_PITCH_RAD)}
    path = {S.BETA: (-spec.beta_max_rad, spec.beta_max_rad),
            S.THETA: (-theta_max_rad, theta_max_rad)}
    phase = Phase("reversal", n, timed=True, path=path, end=end, max_s=60.0)
    return Problem("herbst", x0, (phase,), n_sub=4)


def time_meeting_end(flown: Flown, problem: Problem) -> float | None:
    """The first time (s from the start) a flown run meets the problem's end (for the Herbst:
    heading reversed, wings level) with its path bounds held until then; None if never."""
    ok = np.ones(len(flown.t_s), bool)
    for j, (a, b) in problem.phases[-1].end.items():
        ok &= (flown.x[:, j] >= a) & (flown.x[:, j] <= b)
    inside = np.ones(len(flown.t_s), bool)
    for j, (a, b) in problem.phases[-1].path.items():
        inside &= (flown.x[:, j] >= a) & (flown.x[:, j] <= b)
    held = np.cumprod(inside).astype(bool)  # the path bounds held from the start to here
    hit = np.flatnonzero(ok & held)
    return float(flown.t_s[hit[0]]) if hit.size else None


def herbst_guess(flown: Flown, problem: Problem) -> Guess:
    """The flown Herbst up to the first time it meets the problem's end (heading reversed,
    wings level), so the guess starts feasible; to its largest heading change if never."""
    t_end = time_meeting_end(flown, problem)
    if t_end is None:
        t_end = float(flown.t_s[int(np.argmax(np.abs(flown.x[:, S.PSI] - flown.x[0, S.PSI])))])
    return Guess(flown.t_s, flown.x, flown.u[:, U.THROTTLE], (t_end,))


# ------------------------------------------------------------------------------- the bounds

#: The LQR flies the guess with this reference filter (rad/s; its default 3 rises in 1.5 s):
#: a run closer to the optimum's pace converges in fewer iterations.
GUESS_REF_FILTER = 10.0
#: Seconds of the guess run after the step (pullup.toml returns to trim at 6 s).
GUESS_AFTER_STEP_S = 5.0


def _tag(target_deg: float | None, vt_fps: float, alt_ft: float) -> str:
    head = "" if target_deg is None else f"{target_deg:g}deg-"
    return f"{head}{vt_fps:g}fps-{alt_ft:g}ft"


def _history(sol: Solution) -> dict[str, list[float]]:
    """Node histories with units in the keys: states, surfaces, their rates and commands
    (command at each interval's start; the last node repeats the last interval's)."""
    rate = np.vstack([sol.rate, sol.rate[-1]])
    cmd = act.command_for_rate(sol.x[:, list(POS)], rate)
    out: dict[str, list[float]] = {"t_s": sol.t_s.tolist()}
    units = {"vt": ("fps", 1.0), "h": ("ft", 1.0), "pa": ("pct", 1.0)}
    for i, name in enumerate(STATE_NAMES):
        unit, scale = units.get(name, ("dps" if name in ("p", "q", "r") else "deg", 1 / DEG))
        out[f"{name}_{unit}"] = (sol.x[:, i] * scale).tolist()
    for j, i in enumerate(act.SURFACES):
        name = INPUT_NAMES[i]
        out[f"{name}_deg"] = (sol.x[:, POS[j]] / DEG).tolist()
        out[f"{name}_rate_dps"] = (rate[:, j] / DEG).tolist()
        out[f"{name}_cmd_deg"] = (cmd[:, j] / DEG).tolist()
    out["throttle"] = np.r_[sol.throttle, sol.throttle[-1]].tolist()
    return out


def _solver_record(sol: Solution) -> dict:
    return {"objective_s": sol.objective_s, "phases_s": {k: list(v) for k, v in
                                                          sol.phase_bounds_s.items()},
            "solver": sol.stats, "constraints": constraint_check(sol)}


def _note(log, text: str) -> None:
    if log is not None:
        log(text)


def coarse_intervals(k: int) -> dict[str, tuple[int, ...]]:
    """:data:`PULLUP_N` with every phase's intervals divided by ``k`` (at least 4)."""
    return {kind: tuple(max(4, n // k) for n in ns) for kind, ns in PULLUP_N.items()}


def pullup_bound(target_deg: float, vt_fps: float, alt_ft: float, out_dir: Path,
                 intervals: dict[str, tuple[int, ...]] | None = None, hold_s: float = 1.0,
                 verbose: bool = False, log=print) -> tuple[dict, dict]:
    """The pull-up's bounds at one condition (module docstring): fly the LQR guess, solve
    settling (from the guess), rise and time to band (from the settling optimum), replay the
    settling optimum on JSBSim. Writes ``bound-pullup-<tag>.json`` and the logs into
    ``out_dir``; returns the result (as written) and the solutions by kind. ``intervals``:
    per problem kind, the intervals per phase (default :data:`PULLUP_N`)."""
    out_dir = Path(out_dir)
    tag = _tag(target_deg, vt_fps, alt_ft)
    x0 = trim_state(vt_fps, alt_ft)
    spec = PullupSpec(x0, target_deg * DEG, hold_s)
    intervals = {**PULLUP_N, **(intervals or {})}
    _note(log, f"pullup {target_deg:g} deg at {vt_fps:g} ft/s, {alt_ft:g} ft: flying the LQR "
               "guess")
    guess_log = fly("pullup", "lqr", out_dir / f"guess-pullup-{tag}.mcap", vt_fps, alt_ft,
                    target_deg, duration_s=REPLAY_START_S + GUESS_AFTER_STEP_S,
                    options={"ref_filter_rad_s": GUESS_REF_FILTER})
    flight = read_flown(guess_log)
    sols: dict[str, Solution] = {}

    def attempt(kind: str, start: Flown, name: str) -> Solution:
        n = intervals[kind]
        _note(log, f"  solving {kind} ({sum(n)} intervals) from {name} ...")
        sol = solve(pullup_problem(spec, kind, n), pullup_guess(start, spec, kind),
                    verbose=verbose)
        sol.stats["guess"] = name
        _note(log, f"    {sol.stats['status']}: {sol.objective_s:.4f} s after "
                   f"{sol.stats['iterations']} iterations, {sol.stats['solve_time_s']:.1f} s")
        return sol

    # Settling from the flight, the others from the settling optimum. A failed solve is
    # retried from another converged optimum: at 45 deg (the tables' end) settling from the
    # flight ran out of iterations, and the time-to-band problem (from the flight) converges;
    # its optimum is a good start for the others.
    sols["settle"] = attempt("settle", flight, "the LQR flight")
    if not sols["settle"].stats["success"]:
        sols["band"] = attempt("band", flight, "the LQR flight")
        if sols["band"].stats["success"]:
            sols["settle"] = attempt("settle", sols["band"].as_flown(), "the band optimum")
    for kind in ("rise", "band"):
        if kind in sols and sols[kind].stats["success"]:
            continue
        base = "settle" if sols["settle"].stats["success"] else "band"
        sols[kind] = attempt(kind, sols[base].as_flown(), f"the {base} optimum")
        if (kind == "rise" and not sols[kind].stats["success"] and "band" in sols
                and sols["band"].stats["success"]):
            sols[kind] = attempt(kind, sols["band"].as_flown(), "the band optimum")
    sols = {k: sols[k] for k in PULLUP_KINDS}
    best = sols["settle"]
    _note(log, "  replaying the settling optimum on JSBSim ...")
    replay_log = replay(best, "pullup", out_dir / f"replay-pullup-{tag}.mcap", vt_fps, alt_ft,
                        target_deg)
    err = alpha_error(best, replay_log)
    from harness.log import read_run
    from harness.metrics import run_metrics

    flown = run_metrics(read_run(replay_log))["alpha"]
    result = {
        "maneuver": "pullup",
        "conditions": {"vt_fps": vt_fps, "alt_ft": alt_ft, "target_deg": target_deg,
                       "alpha_trim_deg": spec.alpha0 / DEG, "band_deg": spec.band_rad / DEG,
                       "hold_s": spec.hold_s},
        "rise_time_s": sols["rise"].objective_s,
        "settling_time_s": best.objective_s,
        "time_to_band_s": sols["band"].objective_s,
        "final_time_s": best.final_time_s,
        "converged": all(s.stats["success"] for s in sols.values()),
        "optimum": pullup_metrics(best, spec),
        **_record(best, sols, err, replay_log, guess_log),
    }
    result["replay"]["jsbsim_metrics"] = {k: flown[k] for k in ("rise_time_s",
                                                                 "settling_time_s",
                                                                 "overshoot_pct")}
    return _write(result, out_dir / f"bound-pullup-{tag}.json"), sols


def herbst_bound(vt_fps: float, alt_ft: float, out_dir: Path, n: int = HERBST_N,
                 pitch_max_deg: float = HERBST_PITCH_MAX_DEG, verbose: bool = False,
                 log=print) -> tuple[dict, Solution]:
    """The Herbst reversal's bound at one condition (pitch within ``pitch_max_deg``
    throughout): fly the LQR Herbst as the guess, solve, replay on JSBSim;
    ``bound-herbst-<tag>.json`` in ``out_dir``. The LQR's own time to the same end (heading
    reversed, wings level: :func:`herbst_guess`) is recorded beside it."""
    out_dir = Path(out_dir)
    tag = _tag(None, vt_fps, alt_ft) + ("" if pitch_max_deg == HERBST_PITCH_MAX_DEG
                                        else f"-pitch{pitch_max_deg:g}")
    x0 = trim_state(vt_fps, alt_ft)
    _note(log, f"herbst at {vt_fps:g} ft/s, {alt_ft:g} ft: flying the LQR guess")
    guess_log = fly("herbst", "lqr", out_dir / f"guess-herbst-{tag}.mcap", vt_fps, alt_ft)
    spec = HerbstSpec.from_maneuver()
    beta_max_deg = spec.beta_max_rad / DEG
    _note(log, f"  solving the reversal ({n} intervals, |beta| <= {beta_max_deg:g} deg) ...")
    problem = herbst_problem(x0, spec, n, pitch_max_deg * DEG)
    guess = herbst_guess(read_flown(guess_log), problem)
    sol = solve(problem, guess, verbose=verbose)
    _note(log, f"    {sol.stats['status']}: {sol.objective_s:.3f} s after "
               f"{sol.stats['iterations']} iterations, {sol.stats['solve_time_s']:.1f} s")
    _note(log, "  replaying it on JSBSim ...")
    replay_log = replay(sol, "herbst", out_dir / f"replay-herbst-{tag}.mcap", vt_fps, alt_ft)
    err = alpha_error(sol, replay_log)
    x = sol.x
    result = {
        "maneuver": "herbst",
        "conditions": {"vt_fps": vt_fps, "alt_ft": alt_ft, "beta_max_deg": beta_max_deg,
                       "heading_change_deg": spec.heading_change_rad / DEG,
                       "final_phi_max_deg": spec.final_phi_rad / DEG,
                       "final_rates_max_dps": HERBST_FINAL_RATE_RAD_S / DEG,
                       "final_alpha_error_max_deg": spec.final_alpha_rad / DEG,
                       "pitch_max_deg": pitch_max_deg,
                       "final_pitch_max_deg": HERBST_FINAL_PITCH_RAD / DEG,
                       "alpha_trim_deg": x0[S.ALPHA] / DEG, "throttle": problem.throttle},
        "reversal_time_s": sol.objective_s,
        "lqr_reversal_time_s": time_meeting_end(read_flown(guess_log), problem),
        "final_time_s": sol.final_time_s,
        "converged": sol.stats["success"],
        "max_alpha_deg": float(x[:, S.ALPHA].max() / DEG),
        "max_abs_beta_deg": float(np.abs(x[:, S.BETA]).max() / DEG),
        "pitch_range_deg": [float(x[:, S.THETA].min() / DEG), float(x[:, S.THETA].max() / DEG)],
        "min_vt_fps": float(x[:, S.VT].min()),
        "altitude_change_ft": float(x[-1, S.H] - x[0, S.H]),
        **_record(sol, {"reversal": sol}, err, replay_log, guess_log),
    }
    return _write(result, out_dir / f"bound-herbst-{tag}.json"), sol


def _record(sol: Solution, sols: dict[str, Solution], err: dict[str, float], replay_log: Path,
            guess_log: Path) -> dict:
    """A result's common part: the replay's alpha error, every problem's solver record, the
    headline optimum's dynamics check and node histories, the model."""
    return {
        "max_alpha_error_first_s_deg": err["max_alpha_error_first_s_deg"],
        "max_alpha_error_deg": err["max_alpha_error_deg"],
        "replay": {"log": str(replay_log), "plant_rate_hz": REPLAY_RATE_HZ,
                   "start_s": REPLAY_START_S, **err},
        "problems": {k: _solver_record(s) for k, s in sols.items()},
        "dynamics_residual": dynamics_residual(sol),
        "guess_log": str(guess_log),
        "model": _model_record(),
        "history": _history(sol),
    }


def _write(result: dict, path: Path) -> dict:
    """Write ``result`` as JSON to ``path``; the result with its ``json`` path."""
    path.write_text(json.dumps(result, indent=1))
    return {**result, "json": str(path)}


def _model_record() -> dict:
    return {"aero": f"JSBSim tables, corners rounded over {TABLE_CORNER} of a cell",
            "actuators": "aircraft.actuators: lag 20.2 rad/s, rate and position limits; "
                         "command cmd = pos + v / lag over each interval",
            "throttle": "military power (0.5), no afterburner (harness.studies.bound_ocp)",
            "integrator": "RK4 per interval, surfaces exact"}


# ------------------------------------------------------------------------------- plot


def _step_time(run) -> float:
    """When a logged run's alpha reference first moves (its maneuver's step), s."""
    from harness.metrics import find_steps

    ref = run.control["ref"].get("alpha")
    steps = find_steps(run.control["t_s"], np.asarray(ref, float)) if ref is not None else []
    return float(run.control["t_s"][steps[0][0]]) if steps else REPLAY_START_S


def plot_bound(result: dict, compare: list[Path], path: Path) -> Path:
    """The optimum (model, at its nodes), its JSBSim replay and each compared run (aligned at
    its own alpha step; a Herbst at its roll-in, 1 s), in degrees, as a PNG."""
    from harness.log import read_run
    from harness.plots import pyplot, save_figure

    plt = pyplot()
    hist = result["history"]
    herbst = result["maneuver"] == "herbst"
    rows = (("alpha_deg", "alpha (deg)"), ("beta_deg", "beta (deg)"), ("phi_deg", "phi (deg)"),
            ("psi_deg", "psi (deg)"), ("elevator_deg", "elevator (deg)"),
            ("aileron_deg", "aileron (deg)"), ("rudder_deg", "rudder (deg)")) if herbst else (
        ("alpha_deg", "alpha (deg)"), ("q_dps", "q (deg/s)"), ("elevator_deg", "elevator (deg)"),
        ("vt_fps", "Vt (ft/s)"))
    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 1.9 * len(rows)), sharex=True)
    t_end = result["final_time_s"]
    runs = [("JSBSim replay", Path(result["replay"]["log"]), REPLAY_START_S, "C1")]
    runs += [(Path(p).stem, Path(p), None, f"C{i + 2}") for i, p in enumerate(compare)]
    for ax, (key, label) in zip(axes, rows, strict=True):
        ax.plot(hist["t_s"], hist[key], "k-", lw=1.6, label="optimum (model)")
        if key.endswith("cmd_deg") or key == "elevator_deg":
            ax.step(hist["t_s"], hist["elevator_cmd_deg"], "k:", lw=0.8, where="post",
                    label="optimum command")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for name, log, t0, color in runs:
        run = read_run(log)
        if t0 is None:  # the Herbst's roll-in starts at 1 s, before its alpha reference moves
            t0 = REPLAY_START_S if herbst else _step_time(run)
        t = run.plant["t_s"] - t0
        keep = (t >= -0.2) & (t <= t_end + 1.5)
        for ax, (key, _) in zip(axes, rows, strict=True):
            stem = key.rsplit("_", 1)[0]
            if stem in STATE_NAMES:
                y = run.plant["x"][:, STATE_NAMES.index(stem)]
            else:
                y = run.plant["surfaces"][:, INPUT_NAMES.index(stem)]
            y = y if key.endswith(("_fps", "_ft", "_pct")) else y / DEG
            ax.plot(t[keep], y[keep], color=color, lw=1.0, label=name)
    if not herbst:
        c = result["conditions"]
        for edge in (c["target_deg"] - c["band_deg"], c["target_deg"] + c["band_deg"]):
            axes[0].axhline(edge, color="0.6", lw=0.6, ls="--")
    axes[0].legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("time from the step (s)")
    c = result["conditions"]
    what = ("Herbst reversal" if herbst else f"pull-up to {c['target_deg']:g} deg")
    head = (f"{what} at {c['vt_fps']:g} ft/s, {c['alt_ft']:g} ft: least time "
            + (f"{result['reversal_time_s']:.2f} s" if herbst else
               f"tr {result['rise_time_s']:.2f} s, ts {result['settling_time_s']:.2f} s"))
    return save_figure(fig, path, head)


# ------------------------------------------------------------------------------- table

#: The README's conditions: (vt ft/s, alt ft) and the pull-up targets (deg).
TABLE_CONDITIONS = ((500.0, 15000.0), (700.0, 25000.0))
TABLE_TARGETS = (30.0, 40.0, 45.0)
#: The dissertation's Table 7.1 (its own models and maneuvers): tr s, ts s, overshoot %.
DISSERTATION_7_1 = {"LMPC": (1.2, 2.2, 3.3), "NMPC": (1.0, 2.5, 8.0), "SMPC": (0.1, 0.2, 0.0),
                    "STSMC": (1.7, 2.5, 0.0)}
#: Controllers flown beside each bound (``viper run pullup --controller C``).
TABLE_CONTROLLERS = ("lqr", "lmpc", "nmpc")


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None else format(v, fmt)


def _controller_cell(controller: str, target_deg: float, vt_fps: float, alt_ft: float,
                     out_dir: Path, bound: dict) -> tuple[str, Path | None]:
    """Fly ``viper run pullup --target-deg X --controller C`` at the condition: "tr / ts (tr
    ratio to the bound)" from its log, or why it has none; and the log."""
    from harness.log import read_run
    from harness.metrics import run_metrics
    from harness.report import ratios_to_bound

    try:
        log = fly("pullup", controller, out_dir / f"pullup-{controller}-"
                  f"{_tag(target_deg, vt_fps, alt_ft)}.mcap", vt_fps, alt_ft, target_deg)
    except (RuntimeError, ValueError) as e:  # aborted, or refused at this condition
        return f"- ({str(e).split(':')[0]})", None
    m = run_metrics(read_run(log))
    a = m["alpha"]
    ratio = ratios_to_bound(m, bound).get("alpha", {}).get("rise_time_s", {}).get("ratio")
    return f"{_f(a['rise_time_s'])} / {_f(a['settling_time_s'])} ({_f(ratio, '.1f')}x)", log


def bound_table(out_dir: Path, intervals: dict | None = None, log=print,
                controllers: tuple[str, ...] = TABLE_CONTROLLERS) -> str:
    """The README's table: the pull-up bounds at each condition and target beside our
    controllers flown there (tr / ts and tr as a ratio to the bound), the Herbst bound, the
    dissertation's Table 7.1. Every number from a solve or a flight of this call; returns the
    markdown. Each bound's plot (beside its JSON) overlays the controllers' flights."""
    ctl = " | ".join(f"{c.upper()} tr / ts (s)" for c in controllers)
    lines = [f"| condition | target (deg) | bound tr 10-90 % (s) | bound ts 2 % (s) | bound "
             f"to band (s) | {ctl} | replay alpha error 1st s / all (deg) |",
             "|---" * (6 + len(controllers)) + "|"]
    notes = []
    for vt, alt in TABLE_CONDITIONS:
        for target in TABLE_TARGETS:
            res, _ = pullup_bound(target, vt, alt, out_dir, intervals, log=log)
            flown = [_controller_cell(c, target, vt, alt, out_dir, res) for c in controllers]
            cells = [cell for cell, _ in flown]
            plot_bound(res, [log for _, log in flown if log is not None],
                       Path(res["json"]).with_suffix(".png"))
            lines.append(f"| {vt:g} ft/s, {alt:g} ft | {target:g} | {res['rise_time_s']:.2f} | "
                         f"{res['settling_time_s']:.2f} | {res['time_to_band_s']:.2f} | "
                         + " | ".join(cells)
                         + f" | {res['max_alpha_error_first_s_deg']:.2f} / "
                         f"{res['max_alpha_error_deg']:.2f} |")
            failed = [k for k, p in res["problems"].items() if not p["solver"]["success"]]
            if failed:
                notes.append(f"- {target:g} deg at {vt:g} ft/s: IPOPT did not converge on "
                             f"{', '.join(failed)} (the number is its last iterate's)")
    lines += ["", "| dissertation Table 7.1 (its own models) | tr (s) | ts (s) | overshoot (%) |",
              "|---|---|---|---|"]
    lines += [f"| {name} | {tr:.1f} | {ts:.1f} | {os_:.1f} |"
              for name, (tr, ts, os_) in DISSERTATION_7_1.items()]
    vt, alt = TABLE_CONDITIONS[0]
    lines += ["", "| Herbst reversal at 500 ft/s, 15000 ft (heading >= 180 deg, abs(beta) <= 3 "
              "deg; at the end abs(phi) <= 10 deg, p, r <= 5 deg/s, alpha within 2 deg of trim, "
              "abs(theta) <= 30 deg) | bound (s) | LQR on JSBSim (s) | max alpha (deg) | "
              "pitch range (deg) | altitude change (ft) | replay alpha error 1st s / all (deg) "
              "|", "|---" * 7 + "|"]
    for pitch in (HERBST_PITCH_MAX_DEG, THETA_MAX_RAD / DEG):
        h, _ = herbst_bound(vt, alt, out_dir, pitch_max_deg=pitch, log=log)
        plot_bound(h, [Path(h["guess_log"])], Path(h["json"]).with_suffix(".png"))
        lqr = h["lqr_reversal_time_s"]
        lines.append(
            f"| abs(theta) <= {pitch:g} deg throughout"
            f"{'' if h['converged'] else ' (IPOPT did not converge)'} | "
            f"{h['reversal_time_s']:.2f} | "
            + ("never meets the end" if lqr is None else
               f"{lqr:.2f} ({lqr / h['reversal_time_s']:.2f}x)")
            + f" | {h['max_alpha_deg']:.1f} | {h['pitch_range_deg'][0]:.0f} .. "
            f"{h['pitch_range_deg'][1]:.0f} | {h['altitude_change_ft']:.0f} | "
            f"{h['max_alpha_error_first_s_deg']:.2f} / {h['max_alpha_error_deg']:.2f} |")
    if notes:
        lines += ["", *notes]
    return "\n".join(lines)


# ------------------------------------------------------------------------------- command


def add_subcommand(sub: argparse._SubParsersAction) -> None:
    """``viper bound``: append to harness.cli's subcommands."""
    p = sub.add_parser("bound", help="the physical limit: least-time pull-up / Herbst under "
                       "the plant's actuator limits, flown open loop on JSBSim")
    p.add_argument("maneuver", choices=("pullup", "herbst", "table"),
                   help="pullup (alpha step), herbst (heading reversal), or table: the README's "
                   "table (every condition and target, the LQR, LMPC and NMPC flown there, "
                   "the Herbst) written to OUT/table.md")
    p.add_argument("--target-deg", type=float, default=None,
                   help="pull-up alpha target, deg (default: pullup.toml's, 30)")
    p.add_argument("--vt", type=float, default=500.0, help="trim airspeed, ft/s")
    p.add_argument("--alt", type=float, default=15000.0, help="trim altitude, ft")
    p.add_argument("--out", type=Path, default=Path("logs/bound"),
                   help="folder for the JSON, plot and logs")
    p.add_argument("--compare", type=Path, nargs="+", default=[], metavar="LOG",
                   help="runs (MCAP logs) to overlay on the plot")
    p.add_argument("--max-pitch-deg", type=float, default=HERBST_PITCH_MAX_DEG,
                   help="herbst: |theta| bound throughout, deg (30: a turn; up to 85, the Euler "
                   "angles' limit, where the least time is a dive through the vertical)")
    p.add_argument("--coarse", type=int, default=1, metavar="K",
                   help="divide every phase's intervals by K (quick looks)")
    p.add_argument("--quiet", action="store_true", help="no IPOPT progress")
    p.set_defaults(func=cmd_bound)


def _check_args(a: argparse.Namespace) -> None:
    if not (150.0 <= a.vt <= 1500.0):
        raise ValueError(f"--vt {a.vt:g} ft/s; allowed: 150 .. 1500 ft/s")
    if not (500.0 <= a.alt <= 50000.0):
        raise ValueError(f"--alt {a.alt:g} ft; allowed: 500 .. 50000 ft")
    if not (5.0 <= a.max_pitch_deg <= THETA_MAX_RAD / DEG):
        raise ValueError(f"--max-pitch-deg {a.max_pitch_deg:g}; allowed: 5 .. "
                         f"{THETA_MAX_RAD / DEG:g} deg (the Euler angles' limit)")
    if a.coarse < 1:
        raise ValueError(f"--coarse {a.coarse}; allowed: an integer >= 1")
    if a.target_deg is not None and (a.maneuver != "pullup" or not 0.0 < a.target_deg <= 45.0):
        raise ValueError(f"--target-deg {a.target_deg:g}; allowed: 0 .. 45 deg (the tables' "
                         "end), with the pullup maneuver")
    for p in a.compare:
        if not p.exists():
            raise ValueError(f"--compare log {str(p)!r} does not exist")


def cmd_bound(a: argparse.Namespace) -> int:
    _check_args(a)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.maneuver == "table":
        text = bound_table(a.out, coarse_intervals(a.coarse))
        (a.out / "table.md").write_text(text + "\n")
        print(text)
        print(f"table: {a.out / 'table.md'}")
        return 0
    if a.maneuver == "pullup":
        from harness import maneuvers

        ref = maneuvers.load("pullup").references["alpha"]
        target = a.target_deg if a.target_deg is not None else max(
            v for v in ref.values if v is not None) / DEG
        res, _ = pullup_bound(target, a.vt, a.alt, a.out, coarse_intervals(a.coarse),
                              verbose=not a.quiet)
        print(f"pull-up to {target:g} deg at {a.vt:g} ft/s, {a.alt:g} ft (trim alpha "
              f"{res['conditions']['alpha_trim_deg']:.2f} deg), least times: rise 10-90 % "
              f"{res['rise_time_s']:.3f} s, settling 2 % {res['settling_time_s']:.3f} s, to "
              f"the band {res['time_to_band_s']:.3f} s"
              + ("" if res["converged"] else "  (a problem did not converge: see the JSON)"))
        o = res["optimum"]
        print(f"  the least-settling optimum: rise {_f(o['rise_time_s'], '.3f')} s, overshoot "
              f"{_f(o['overshoot_pct'], '.1f')} %, ends at {res['final_time_s']:.2f} s")
    else:
        res, _ = herbst_bound(a.vt, a.alt, a.out, pitch_max_deg=a.max_pitch_deg,
                              verbose=not a.quiet)
        print(f"Herbst reversal at {a.vt:g} ft/s, {a.alt:g} ft: least time "
              f"{res['reversal_time_s']:.3f} s (alpha up to {res['max_alpha_deg']:.1f} deg, "
              f"pitch {res['pitch_range_deg'][0]:.0f} .. {res['pitch_range_deg'][1]:.0f} deg)"
              + ("" if res["converged"] else "  (not converged: see the JSON)"))
        lqr = res["lqr_reversal_time_s"]
        print("  the LQR's flight (the guess) " + ("never meets the same end" if lqr is None
                                                   else f"meets the same end at {lqr:.2f} s"))
    print(f"  replayed on JSBSim: max alpha error {res['max_alpha_error_first_s_deg']:.3f} deg "
          f"over the first second, {res['max_alpha_error_deg']:.3f} deg over "
          f"{res['final_time_s']:.2f} s ({res['replay']['log']})")
    png = plot_bound(res, a.compare, Path(res["json"]).with_suffix(".png"))
    print(f"  json: {res['json']}\n  plot: {png}")
    return 0
