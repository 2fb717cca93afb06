"""The least-time optimal control problem of :mod:`harness.studies.bound`: its transcription,
IPOPT, and the checks of a solution against the plant's actuator limits and the dynamics.

Plain arrays in and out, no flights: the CasADi F-16 with table aero (JSBSim's tables, their
corners rounded, :data:`TABLE_CORNER`) driven through the plant's actuators
(:mod:`aircraft.actuators`).

**Transcription.** Direct multiple shooting in phases: a phase has ``n`` intervals over a free
(or fixed) duration, the actuated model's 14 states (:data:`aircraft.actuators.N_XA`) at every
node. Path bounds hold at the nodes. IPOPT (exact Hessian) through ``casadi.nlpsol``, every
variable scaled to order one.

**The command.** A command held over an interval cannot move a surface at its rate limit:
keeping the plant's rate limiter idle (``|lag (cmd - pos)| <= rate``) at the interval's start,
the rate then decays as the position nears the held command, to an average of 72 % of the
limit over 35 ms. A 50 Hz controller whose large steps ride JSBSim's rate limiter ramps the
surface at the full limit, and so out-ran an optimum posed that way (the LQR with a fast
reference filter rose in 0.75 s against 0.83 s). So over each interval the command follows
the surface, ``cmd(t) = pos(t) + v_k / lag`` (:func:`aircraft.actuators.command_for_rate`): the
lag then moves the surface at exactly ``v_k``, and the two constraints of
:mod:`aircraft.actuators` hold at every instant, ``|lag (cmd - pos)| = |v_k| <= rate`` and
``lower <= cmd <= upper`` (``cmd`` is linear over the interval: checked at both ends). The
decision variables per interval are the throttle and the three surface rates ``v_k``; the
command the plant is given is ``cmd(t)``, replayed at 1 kHz. Over an interval the surfaces are
exact (linear in time) and the airframe takes ``n_sub`` RK4 steps seeing them at their stage
times.

**Held fixed, and why.** The throttle is held at military power (0.5) from the start, in the
model and in the replay: more thrust only helps a least-time maneuver here, and a free
throttle is degenerate and meets the spool model's steep tanh, which stalled IPOPT. Not the
afterburner: the model (:func:`aircraft.model.pa_dot`) lights it only once Pa reaches 50 %,
which its spool approaches from below but never reaches (exponentially, tau ~ 0.02 s), so
integrated finely the model's full throttle *is* military power, and only a coarse RK4 step
overshooting 50 % lights it (measured: at 1.4 s with 50 ms steps, never with 10 ms): thrust
that depends on the step size. At military both branches of the engine model agree at 50 %
(continuous). The bound is therefore at military power; a controller on JSBSim with the
afterburner has more thrust, which in the seconds of a pull-up moves the airspeed by a few
ft/s (and the Herbst's speed bleed more; see the README). The pull-up, a wings-level
maneuver, holds aileron and rudder at zero; left free, the symmetric optimum is a saddle in
their directions and IPOPT wandered in them without converging.

A solution is not proved global: it is feasible (a time the airframe can do, within the
stated tolerances) and locally least (IPOPT's KKT conditions at ``tol``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from aircraft import actuators as act
from aircraft.model import F16Model, build_model
from aircraft.states import DEG, N_U, N_X, S, U

# ------------------------------------------------------------------------------- constants

#: The aerodynamic tables' range: beyond it JSBSim holds the end value (no physics there).
ALPHA_TABLE_RAD = (-10.0 * DEG, 45.0 * DEG)
BETA_TABLE_RAD = 30.0 * DEG
#: Pitch attitude bound: the Euler kinematics divide by cos(theta).
THETA_MAX_RAD = 85.0 * DEG
#: The JSBSim plant ends a run below this (aircraft.jsbsim_plant.VT_MIN_FPS).
VT_MIN_FPS = 150.0
#: Weight (per s) on the free phases the objective does not time.
UNTIMED_WEIGHT = 1e-3
#: Scale of each augmented state (order one in IPOPT's variables).
X_SCALE = np.array([100.0, 1, 1, 1, 1, 1, 1, 1, 1, 1000.0, 100.0, 1, 1, 1])
#: Index of each surface's position in the augmented state (order of act.SURFACES).
POS = tuple(range(N_X, act.N_XA))
#: The throttle that asks for military power (aircraft.model.pa_dot: N2 at maximum, no
#: afterburner): the bound's (module docstring).
MILITARY = 0.5


# ------------------------------------------------------------------------------- problem


@dataclass(frozen=True)
class Phase:
    """One stretch of the trajectory. Bounds are ``state index -> (lo, hi)`` in code units
    (augmented state); ``path`` at every node of the phase (both ends), ``end`` at its last
    node; ``steady`` lists states whose time derivative is zero at its last node."""

    name: str
    n: int
    duration_s: float | None = None  # None: free
    timed: bool = False  # the objective is the sum of the timed phases' durations
    path: dict[int, tuple[float, float]] = field(default_factory=dict)
    end: dict[int, tuple[float, float]] = field(default_factory=dict)
    steady: tuple[int, ...] = ()
    max_s: float = 20.0  # upper bound of a free duration


@dataclass(frozen=True)
class Problem:
    name: str
    x0: np.ndarray  # (N_XA,) the start, fixed
    phases: tuple[Phase, ...]
    #: RK4 steps per interval: at most ~75 ms each, where the engine's spool (a ~0.02 s lag
    #: near military) is still integrated stably (measured: 137 ms steps hold Pa at 48 %)
    n_sub: int = 2
    throttle: float = MILITARY  # held there (module docstring)
    symmetric: bool = False  # aileron and rudder held at zero (a wings-level maneuver)
    #: alpha's upper bound everywhere (rad): the tables' end unless a problem says otherwise
    alpha_max_rad: float = ALPHA_TABLE_RAD[1]

    @property
    def n(self) -> int:
        return sum(p.n for p in self.phases)


@dataclass
class Solution:
    """An optimum: node times from the start (s), states (n+1, N_XA) and per interval the
    throttle (n,) and surface rates (n, 3) rad/s; the commands follow (module docstring)."""

    problem: Problem
    t_s: np.ndarray
    x: np.ndarray
    throttle: np.ndarray
    rate: np.ndarray
    phase_bounds_s: dict[str, tuple[float, float]]
    stats: dict

    @property
    def final_time_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def objective_s(self) -> float:
        timed = {p.name for p in self.problem.phases if p.timed}
        return float(sum(b - a for k, (a, b) in self.phase_bounds_s.items() if k in timed))

    def interval(self, t: np.ndarray) -> np.ndarray:
        """Index of the interval each time (s) falls in (the last one past the end)."""
        k = np.searchsorted(self.t_s, np.asarray(t, float) + 1e-9, side="right") - 1
        return np.clip(k, 0, len(self.rate) - 1)

    def commands(self, t: np.ndarray) -> np.ndarray:
        """The commands (len(t), N_U) the optimum gives the plant at times ``t`` (s)."""
        t = np.asarray(t, float)
        k = self.interval(t)
        tau = np.clip(t - self.t_s[k], 0.0, None)[:, None]
        pos = self.x[k][:, list(POS)] + self.rate[k] * tau
        u = np.zeros((t.size, N_U))
        u[:, U.THROTTLE] = self.throttle[k]
        u[:, list(act.SURFACES)] = act.command_for_rate(pos, self.rate[k])
        return u

    def simulate(self, dt_s: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """The optimum re-integrated finely (each interval in steps of at most ``dt_s``, the
        problem's RK4): times (s) and augmented states, for metrics and comparisons."""
        F = step_function(1)
        ts, xs = [0.0], [self.x[0]]
        for k in range(len(self.rate)):
            h = self.t_s[k + 1] - self.t_s[k]
            m = max(1, math.ceil(h / dt_s - 1e-9))
            w = np.r_[self.throttle[k], self.rate[k]]
            xk = self.x[k]  # restart each interval from its node: defects do not accumulate
            for j in range(m):
                xk = np.array(F(xk, w, h / m)).ravel()
                ts.append(self.t_s[k] + (j + 1) * h / m)
                xs.append(xk)
        return np.array(ts), np.array(xs)

    def as_flown(self) -> Flown:
        """This optimum as a trajectory another problem can start from (re-integrated)."""
        t, x = self.simulate()
        return Flown(t, x, self.commands(t), f"optimum {self.problem.name}")


@dataclass(frozen=True)
class Guess:
    """A trajectory to start from: times (s), augmented states (m, N_XA), throttle (m,) held
    from each time on, and the time each of the problem's phases ends at (in order)."""

    t_s: np.ndarray
    x: np.ndarray
    throttle: np.ndarray
    phase_ends_s: tuple[float, ...]


# ------------------------------------------------------------------------------- dynamics

_MODEL: F16Model | None = None
_STEP: dict[int, ca.Function] = {}
#: Corners of the table interpolation rounded over this share of a cell (module docstring).
TABLE_CORNER = 0.02


def model() -> F16Model:
    """The CasADi F-16 with table aero (corners rounded, module docstring), built once."""
    global _MODEL
    if _MODEL is None:
        from aircraft import aero

        tables = aero.build_smooth_table_function(aero.parse_aero(), TABLE_CORNER)
        _MODEL = build_model(tables_fn=tables)
    return _MODEL


def step_function(n_sub: int = 1) -> ca.Function:
    """``F(xa, w, h) -> xa_next``: ``h`` seconds with ``w = [throttle, surface rates (3)]``
    held; the surfaces move linearly (their command follows them, module docstring), the
    airframe takes ``n_sub`` RK4 steps seeing them at the stage times."""
    if n_sub in _STEP:
        return _STEP[n_sub]
    f = model().f
    xa = ca.SX.sym("xa", act.N_XA)
    w = ca.SX.sym("w", 1 + act.N_ACT)
    h = ca.SX.sym("h")
    pos0, v = xa[N_X:], w[1:]
    dt = h / n_sub

    def air(xk: ca.SX, t: ca.SX) -> ca.SX:
        return f(xk, ca.vertcat(w[0], pos0 + v * t))

    x = xa[:N_X]
    for i in range(n_sub):
        t = i * dt
        k1 = air(x, t)
        k2 = air(x + dt / 2 * k1, t + dt / 2)
        k3 = air(x + dt / 2 * k2, t + dt / 2)
        k4 = air(x + dt * k3, t + dt)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    _STEP[n_sub] = ca.Function("f16_interval", [xa, w, h], [ca.vertcat(x, pos0 + v * h)],
                               ["xa", "w", "h"], ["xa_next"])
    return _STEP[n_sub]


def box_bounds() -> tuple[np.ndarray, np.ndarray]:
    """State bounds everywhere (augmented state, code units): the tables, the Euler
    singularity, the plant's envelope. The surfaces have none: the command's bounds keep them
    inside their stops (a surface at a stop can only move off it), and bounding both would
    make the active constraints at a stop dependent, which IPOPT does not converge on."""
    lo = np.full(act.N_XA, -np.inf)
    hi = np.full(act.N_XA, np.inf)
    lo[S.ALPHA], hi[S.ALPHA] = ALPHA_TABLE_RAD
    lo[S.BETA], hi[S.BETA] = -BETA_TABLE_RAD, BETA_TABLE_RAD
    lo[S.THETA], hi[S.THETA] = -THETA_MAX_RAD, THETA_MAX_RAD
    lo[S.VT] = VT_MIN_FPS
    lo[S.H] = 500.0
    lo[S.PA], hi[S.PA] = 0.0, 100.0
    return lo, hi


# ------------------------------------------------------------------------------- solve


def _resample(guess: Guess, problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The guess at the problem's nodes (phase i's nodes spread evenly over the guess's
    [end of phase i-1, end of phase i]): states interpolated, throttle held; and the surface
    rates that join the nodes' positions, within the rate limits."""
    parts, start = [np.array([guess.t_s[0]])], guess.t_s[0]
    for ph, end in zip(problem.phases, guess.phase_ends_s, strict=True):
        parts.append(np.linspace(start, end, ph.n + 1)[1:])
        start = end
    tn = np.concatenate(parts)
    x = np.column_stack([np.interp(tn, guess.t_s, guess.x[:, j]) for j in range(act.N_XA)])
    k = np.clip(np.searchsorted(guess.t_s, tn[:-1] + 1e-9, side="right") - 1, 0, None)
    rate = np.diff(x[:, list(POS)], axis=0) / np.diff(tn)[:, None]
    rate = np.clip(rate, -act.RATE_RAD_S, act.RATE_RAD_S)
    return tn, x, np.column_stack([guess.throttle[k], rate])


def _engine_as_modelled(guess: Guess, throttle: float) -> Guess:
    """The guess with the engine's power (Pa) the model's at the problem's fixed throttle: a
    flown run's throttle moves (the LQR holds the airspeed), and its Pa would start the
    shooting defects ~90 % of Pa away from feasible. Pa's derivative depends on Pa, the
    throttle and the altitude only: integrated along the guess (explicit Euler at its own
    steps, ms)."""
    f = model().f
    x = guess.x.copy()
    for k in range(len(guess.t_s) - 1):
        u = np.r_[throttle, x[k, N_X:]]
        pa_dot = float(f(x[k, :N_X], u)[S.PA])
        x[k + 1, S.PA] = np.clip(x[k, S.PA] + (guess.t_s[k + 1] - guess.t_s[k]) * pa_dot,
                                 0.0, 100.0)
    return Guess(guess.t_s, x, np.full(len(guess.t_s), throttle), guess.phase_ends_s)


def solve(problem: Problem, guess: Guess, verbose: bool = False, max_iter: int = 500,
          tol: float = 1e-8) -> Solution:
    """Transcribe ``problem`` (module docstring), start IPOPT from ``guess`` and return the
    optimum with solver statistics (status, iterations, build and solve times, the largest
    defect). ``verbose`` prints IPOPT's progress (every 10th iteration)."""
    t_build = time.perf_counter()
    phases, n = problem.phases, problem.n
    F = step_function(problem.n_sub)
    xs = ca.DM(X_SCALE)
    free = [p for p in phases if p.duration_s is None]
    T = ca.MX.sym("T", len(free))
    Xn = ca.MX.sym("X", act.N_XA, n + 1)
    W = ca.MX.sym("W", 1 + act.N_ACT, n)  # throttle, surface rates
    X = ca.diag(xs) @ Xn

    durations, h, i_free = [], [], 0
    for p in phases:
        if p.duration_s is None:
            d = T[i_free]
            i_free += 1
        else:
            d = ca.MX(p.duration_s)
        durations.append(d)
        h += [d / p.n] * p.n
    x_next = F.map(n)(X[:, :-1], W, ca.horzcat(*h))
    defects = ca.vec((x_next - X[:, 1:]) / ca.repmat(xs, 1, n))
    v = W[1:, :]
    cmd_start = act.command_for_rate(X[N_X:, :-1], v)  # cmd is linear over an interval:
    cmd_end = act.command_for_rate(X[N_X:, 1:], v)  # inside the stops at both ends
    g = [defects, ca.vec(cmd_start), ca.vec(cmd_end)]
    stop = np.tile(act.STOP_RAD, n)
    lbg = [np.zeros(act.N_XA * n), -stop, -stop]
    ubg = [np.zeros(act.N_XA * n), stop, stop]

    box_lo, box_hi = box_bounds()
    box_hi[S.ALPHA] = problem.alpha_max_rad
    lo, hi = np.tile(box_lo, (n + 1, 1)), np.tile(box_hi, (n + 1, 1))
    lo[0] = hi[0] = problem.x0
    fa = act.augmented_dynamics(model(), ca.MX)
    k0 = 0
    for p in phases:
        k1 = k0 + p.n
        for j, (a, b) in p.path.items():
            lo[k0:k1 + 1, j] = np.maximum(lo[k0:k1 + 1, j], a)
            hi[k0:k1 + 1, j] = np.minimum(hi[k0:k1 + 1, j], b)
        for j, (a, b) in p.end.items():
            lo[k1, j], hi[k1, j] = max(lo[k1, j], a), min(hi[k1, j], b)
        if p.steady:
            u_end = ca.MX.zeros(N_U)
            u_end[U.THROTTLE] = W[0, k1 - 1]
            u_end[list(act.SURFACES)] = cmd_end[:, k1 - 1]
            xdot = fa(X[:, k1], u_end)
            g.append(ca.vertcat(*[xdot[j] / X_SCALE[j] for j in p.steady]))
            lbg.append(np.zeros(len(p.steady)))
            ubg.append(np.zeros(len(p.steady)))
        k0 = k1
    if np.any(lo > hi):
        raise ValueError(f"{problem.name}: contradictory state bounds")
    cost = sum(d * (1.0 if p.timed else UNTIMED_WEIGHT)
               for d, p in zip(durations, phases, strict=True) if p.duration_s is None)

    w_lo = np.r_[problem.throttle, -act.RATE_RAD_S]
    w_hi = np.r_[problem.throttle, act.RATE_RAD_S]
    if problem.symmetric:
        for j in (U.AILERON, U.RUDDER):
            w_lo[list(act.SURFACES).index(j) + 1] = w_hi[list(act.SURFACES).index(j) + 1] = 0.0
    lbz = np.r_[[0.02 * p.n for p in free], (lo / X_SCALE).ravel(), np.tile(w_lo, n)]
    ubz = np.r_[[p.max_s for p in free], (hi / X_SCALE).ravel(), np.tile(w_hi, n)]
    guess = _engine_as_modelled(guess, problem.throttle)
    _, xg, wg = _resample(guess, problem)
    t_guess, start = [], guess.t_s[0]
    for p, end in zip(phases, guess.phase_ends_s, strict=True):
        if p.duration_s is None:
            t_guess.append(min(max(end - start, 0.02 * p.n), p.max_s))
        start = end
    xg = np.clip(xg, lo, hi)  # a flown run may graze a bound the problem holds hard
    z0 = np.r_[t_guess, (xg / X_SCALE).ravel(), np.clip(wg, w_lo, w_hi).ravel()]
    z = ca.vertcat(T, ca.vec(Xn), ca.vec(W))
    opts = {"ipopt.max_iter": max_iter, "ipopt.tol": tol, "ipopt.sb": "yes",
            "ipopt.print_level": 5 if verbose else 0, "ipopt.print_frequency_iter": 10,
            "print_time": False}
    solver = ca.nlpsol(problem.name, "ipopt", {"x": z, "f": cost, "g": ca.vertcat(*g)}, opts)
    t_build = time.perf_counter() - t_build
    t_solve = time.perf_counter()
    sol = solver(x0=z0, lbx=lbz, ubx=ubz, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    t_solve = time.perf_counter() - t_solve
    st = solver.stats()
    zs = np.array(sol["x"]).ravel()
    nf = len(free)
    x_sol = zs[nf:nf + act.N_XA * (n + 1)].reshape(n + 1, act.N_XA) * X_SCALE
    w_sol = zs[nf + act.N_XA * (n + 1):].reshape(n, 1 + act.N_ACT)
    bounds, t_nodes, t0, i_free = {}, [0.0], 0.0, 0
    for p in phases:
        d = p.duration_s if p.duration_s is not None else float(zs[i_free])
        i_free += p.duration_s is None
        t_nodes += list(t0 + d * np.arange(1, p.n + 1) / p.n)
        bounds[p.name] = (t0, t0 + d)
        t0 += d
    g_val = np.array(sol["g"]).ravel()
    stats = {"status": st["return_status"], "success": bool(st["success"]),
             "iterations": int(st["iter_count"]), "build_time_s": t_build,
             "solve_time_s": t_solve, "n_intervals": n, "n_variables": int(z.numel()),
             "max_defect_scaled": float(np.max(np.abs(g_val[:act.N_XA * n]))),
             "objective": float(sol["f"])}
    return Solution(problem, np.array(t_nodes), x_sol, w_sol[:, 0], w_sol[:, 1:], bounds, stats)


@dataclass(frozen=True)
class Flown:
    """A flown run from a start time on: times from the start (s), augmented states and
    commands at the plant rate, and where its log is."""

    t_s: np.ndarray
    x: np.ndarray
    u: np.ndarray
    log: str


# ------------------------------------------------------------------------------- checks


def constraint_check(sol: Solution) -> dict[str, float]:
    """How far the optimum is from violating the plant's actuators and the dynamics, in code
    units: the largest surface rate beyond its limit (rad/s), command beyond a stop (rad),
    position beyond a stop (rad), defect of the shooting (scaled), and the share of the
    timed phases' intervals whose surfaces ride a rate limit or a stop (bang-bang)."""
    ts = sol.t_s
    pos = sol.x[:, list(POS)]
    cmd0 = act.command_for_rate(pos[:-1], sol.rate)
    cmd1 = act.command_for_rate(pos[1:], sol.rate)
    F = step_function(sol.problem.n_sub)
    defects = [(np.array(F(sol.x[k], np.r_[sol.throttle[k], sol.rate[k]], ts[k + 1] - ts[k]))
                .ravel() - sol.x[k + 1]) / X_SCALE for k in range(len(sol.rate))]
    timed = np.zeros(len(sol.rate), bool)
    k0 = 0
    for p in sol.problem.phases:
        timed[k0:k0 + p.n] = p.timed
        k0 += p.n
    active = (np.abs(sol.rate) >= 0.99 * act.RATE_RAD_S) | (
        np.maximum(np.abs(cmd0), np.abs(cmd1)) >= act.STOP_RAD - 1e-6)
    lead = list(act.SURFACES).index(U.ELEVATOR)
    return {
        "rate_excess_rad_s": float(np.max(np.abs(sol.rate) - act.RATE_RAD_S)),
        "command_excess_rad": float(np.max(np.maximum(np.abs(cmd0), np.abs(cmd1))
                                           - act.STOP_RAD)),
        "position_excess_rad": float(np.max(np.abs(pos) - act.STOP_RAD)),
        "max_defect_scaled": float(np.max(np.abs(defects))),
        "elevator_on_limit_share": float(np.mean(active[timed, lead])) if timed.any() else 0.0,
    }


#: Step of the independent check of the dynamics (s): RK4 at 0.5 ms, 40x finer than the
#: transcription's finest interval.
CHECK_STEP_S = 5e-4


def dynamics_residual(sol: Solution, dt_s: float = CHECK_STEP_S) -> dict[str, float]:
    """Largest state error (scaled as the defects) of the optimum's nodes against an
    independent integration: every interval re-integrated from its node with its commands by
    fixed-step RK4 at ``dt_s`` (all intervals at once, each in the same number of steps), so it
    measures the transcription's own RK4 error. (A variable-step CVODES check failed on the
    Herbst: its error test gave up at the engine model's switch to the afterburner, which the
    bound no longer asks for.) The airframe's states scaled, the engine's Pa in %."""
    n = len(sol.rate)
    h = np.diff(sol.t_s)
    m = max(1, math.ceil(float(h.max()) / dt_s - 1e-9))
    step = step_function(1).map(n)
    w = np.column_stack([sol.throttle, sol.rate]).T
    x = sol.x[:-1].T
    for _ in range(m):
        x = np.array(step(x, w, h / m))
    err = np.abs(x.T - sol.x[1:]) / X_SCALE
    air = [j for j in range(act.N_XA) if j != S.PA]
    return {"airframe_scaled": float(err[:, air].max()),
            "pa_pct": float(np.abs(x.T[:, S.PA] - sol.x[1:, S.PA]).max()),
            "check_step_s": float(h.max() / m)}
