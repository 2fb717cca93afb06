"""Move blocking for the linear MPC: the blocking matrices of dissertation chapter 4.

Blocking is a parametrisation of the linear MPC's decision variables, eq. (4.5)::

    ΔU = (T ⊗ I_m) ΔÛ,    T in {0, 1}^(N x M),  M <= N

Every row of T holds exactly one 1: the move Δu(k+i) at horizon row i *equals* the reduced
move ΔÛ_j of the block j it belongs to. So within a block the input increment is held
constant (the "delta-input" blocking the chapter's algorithm builds: it groups rows whose LQR
increments δu are nearly equal). The MPC itself is :mod:`controllers.lmpc`'s; this module only
builds T and hands it over.

Three strategies, all producing the N x M_k matrix ``T_k`` for control step k:

- **fixed**: one time-invariant T, blocks of ``block`` rows counted from the horizon start
  (the chapter's "blocking 3 consecutive inputs").
- **moving window**: the same blocks of ``block`` rows, but anchored to *absolute* time, so the
  pattern slides through the horizon as time advances (the first block shrinks by one row each
  step, then a new one enters at the end). This is Cagienard et al.'s moving-window blocking,
  under which the shifted previous solution stays admissible (recursive feasibility).
- **LQR-based optimal** (section 4.3): offline, fly the unconstrained LQR of the integral-
  augmented model (4.6) along the known reference, difference its inputs, start a new block
  wherever the change of the increment is at least ``e_th``; online, take the window of that
  global T for the current step and discard its zero columns.

Conventions: row j of a *global* T is the move at absolute control step j, Δu(j) = u(j) - u(j-1),
with u(-1) the input held before the run. A global T has n_steps + N rows so every window is
defined. Inputs are in the MPC's units (rad for surfaces).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from controllers.lmpc import make_lmpc
from controllers.options import BlockingOptions
from core.interfaces import ControllerContext

# --------------------------------------------------------------------------------------------
# Building and checking blocking matrices
# --------------------------------------------------------------------------------------------


def blocks_to_matrix(lengths: list[int] | tuple[int, ...] | np.ndarray) -> np.ndarray:
    """The 0/1 matrix whose column j is ones over the j-th block of ``lengths`` rows.

    ``blocks_to_matrix([1, 3])`` -> [[1, 0], [0, 1], [0, 1], [0, 1]].
    """
    lengths = [int(n) for n in lengths]
    if not lengths or any(n < 1 for n in lengths):
        raise ValueError(f"block lengths must be a non-empty list of integers >= 1, got {lengths}")
    T = np.zeros((sum(lengths), len(lengths)))
    r = 0
    for j, n in enumerate(lengths):
        T[r : r + n, j] = 1.0
        r += n
    return T


def matrix_to_blocks(T: np.ndarray) -> list[int]:
    """Block lengths of a valid blocking matrix (inverse of :func:`blocks_to_matrix`)."""
    check_blocking_matrix(T)
    return [int(n) for n in T.sum(axis=0)]


def check_blocking_matrix(T: np.ndarray, horizon: int | None = None) -> None:
    """Raise ``ValueError`` unless T is a blocking matrix.

    A blocking matrix is 0/1, every row has exactly one 1, every column at least one, and
    the blocks are contiguous and in order (row i's column index never decreases and grows by at
    most one), so each reduced move ΔÛ_j acts on one run of consecutive horizon rows.
    """
    T = np.asarray(T)
    if T.ndim != 2 or T.shape[0] < 1 or T.shape[1] < 1:
        raise ValueError(f"blocking matrix must be 2-D and non-empty, got shape {T.shape}")
    if horizon is not None and T.shape[0] != horizon:
        raise ValueError(f"blocking matrix has {T.shape[0]} rows, the horizon is {horizon}")
    if not np.all((T == 0) | (T == 1)):
        raise ValueError("blocking matrix entries must be 0 or 1")
    if not np.all(T.sum(axis=1) == 1):
        bad = np.flatnonzero(T.sum(axis=1) != 1)
        raise ValueError(f"every row of a blocking matrix needs exactly one 1; rows {bad} do not")
    if not np.all(T.sum(axis=0) >= 1):
        raise ValueError("blocking matrix has an all-zero column (discard it)")
    col = T.argmax(axis=1)
    steps = np.diff(col)
    if col[0] != 0 or np.any((steps != 0) & (steps != 1)):
        raise ValueError(f"blocks must be contiguous and in order; column of each row: {col}")


def fixed_blocking_matrix(horizon: int, block: int = 3) -> np.ndarray:
    """Time-invariant T: blocks of ``block`` rows from the horizon start, the last one shorter.

    N = 10, block = 3 -> blocks [3, 3, 3, 1], 4 decision variables per input.
    """
    _check_horizon_block(horizon, block)
    n_full, rest = divmod(horizon, block)
    return blocks_to_matrix([block] * n_full + ([rest] if rest else []))


def moving_window_global(n_steps: int, horizon: int, block: int = 3) -> np.ndarray:
    """Global T of blocks of ``block`` rows anchored at absolute steps 0, block, 2 block, ...

    Windowed with :func:`window`, the pattern slides through the horizon as time advances.
    """
    _check_horizon_block(horizon, block)
    rows = n_steps + horizon
    n_full, rest = divmod(rows, block)
    return blocks_to_matrix([block] * n_full + ([rest] if rest else []))


def lqr_blocking_global(
    u_seq: np.ndarray,
    e_th: float,
    u_prev0: np.ndarray | float = 0.0,
    u_scale: np.ndarray | float = 1.0,
) -> np.ndarray:
    """The global blocking matrix of section 4.3 from an input sequence.

    ``u_seq`` (n_rows, m) or (n_rows,) is the offline LQR's input at every step (it should
    cover the run plus one horizon, so every window is defined). With
    δu(j) = u(j) - u(j-1) (u(-1) = ``u_prev0``) and the change vector e(j) = δu(j) - δu(j-1),
    row j starts a new block when max_i |e_i(j)| / u_scale_i >= ``e_th`` and joins the block
    of row j-1 otherwise. ``u_scale`` normalises the inputs of a MIMO plant so one threshold
    fits all (elevator rad against throttle fraction); for one input leave it at 1.
    ``e_th = 0`` blocks nothing: T is the identity. (Section 4.3 counts a new block when
    |e| >= e_th but blocks when |e| <= e_th; the two differ only at equality, and the strict
    "< e_th blocks" chosen here is the one that makes e_th = 0 mean "no blocking" even where
    the LQR input is exactly constant, e.g. before the first step.)
    """
    if not np.isfinite(e_th) or e_th < 0:
        raise ValueError(f"e_th must be a finite number >= 0 (input units), got {e_th}")
    change = change_vector(u_seq, u_prev0, u_scale)
    new_block = change >= e_th
    new_block[0] = True
    col = np.cumsum(new_block) - 1
    T = np.zeros((change.size, int(col[-1]) + 1))
    T[np.arange(change.size), col] = 1.0
    return T


def change_vector(
    u_seq: np.ndarray, u_prev0: np.ndarray | float = 0.0, u_scale: np.ndarray | float = 1.0
) -> np.ndarray:
    """Section 4.3's change vector: max_i |δu_i(j) - δu_i(j-1)| / u_scale_i per row j (0 at j = 0).

    See :func:`lqr_blocking_global` for the conventions.
    """
    u = np.asarray(u_seq, float)
    if u.ndim == 1:
        u = u[:, None]
    if u.ndim != 2 or u.shape[0] < 1:
        raise ValueError(f"u_seq must be (n_rows,) or (n_rows, m), got shape {np.shape(u_seq)}")
    scale = np.broadcast_to(np.asarray(u_scale, float), (u.shape[1],))
    if np.any(scale <= 0):
        raise ValueError(f"u_scale must be > 0 for every input, got {scale}")
    prev = np.broadcast_to(np.asarray(u_prev0, float), (u.shape[1],))
    du = np.diff(np.vstack([prev, u]), axis=0)  # du[j] = u[j] - u[j-1]
    change = np.zeros(u.shape[0])
    change[1:] = np.max(np.abs(np.diff(du, axis=0)) / scale, axis=1)  # |δu(j) - δu(j-1)|
    return change


def window(T_global: np.ndarray, k: int, horizon: int) -> np.ndarray:
    """Rows k .. k+N-1 of a global T with its all-zero columns discarded: T_k, (N, M_k)."""
    if not 0 <= k <= T_global.shape[0] - horizon:
        raise ValueError(
            f"step {k} with horizon {horizon} needs rows up to {k + horizon - 1}; the global "
            f"blocking matrix has {T_global.shape[0]} rows (0 .. {T_global.shape[0] - horizon} "
            "allowed)"
        )
    T1 = T_global[k : k + horizon]
    return T1[:, np.any(T1 != 0, axis=0)]


def _check_horizon_block(horizon: int, block: int) -> None:
    if int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon must be an integer >= 1, got {horizon}")
    if int(block) != block or not 1 <= block <= horizon:
        raise ValueError(f"block must be an integer in 1 .. horizon ({horizon}), got {block}")


# --------------------------------------------------------------------------------------------
# The offline LQR of section 4.3 (model (4.6))
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LqrTrajectory:
    """The unconstrained LQR flown offline along the reference: what the blocking is built from."""

    u: np.ndarray  # (n_rows, m) input at every step, absolute (the model's input coordinates)
    y: np.ndarray  # (n_rows, p) output
    K: np.ndarray  # (m, n + p) gain on [x; e]


def integral_lqr_gain(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, q_y: np.ndarray, q_e: np.ndarray, r_u: np.ndarray
) -> np.ndarray:
    """Discrete LQR gain K on z = [x; e] for model (4.6): e(k+1) = e(k) + C x(k) - r(k).

    (The dissertation prints the input matrix of (4.6) as [A_m; 0] and the reference with a
    plus sign; both are misprints of [B_m; 0] and of the integrated tracking error.)
    Weights: output error C x through ``q_y`` (p x p), integral ``q_e`` (p x p), input ``r_u``.
    """
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    Az = np.block([[A, np.zeros((n, p))], [C, np.eye(p)]])
    Bz = np.vstack([B, np.zeros((p, m))])
    Qz = scipy.linalg.block_diag(C.T @ np.atleast_2d(q_y) @ C, np.atleast_2d(q_e))
    R = np.atleast_2d(r_u)
    P = scipy.linalg.solve_discrete_are(Az, Bz, Qz, R)
    return np.linalg.solve(R + Bz.T @ P @ Bz, Bz.T @ P @ Az)


def lqr_reference_run(
    A: np.ndarray,
    B: np.ndarray,
    C: np.ndarray,
    ref: np.ndarray,
    x0: np.ndarray,
    q_y: np.ndarray,
    q_e: np.ndarray,
    r_u: np.ndarray,
    x_eq: np.ndarray | None = None,
    u_eq: np.ndarray | None = None,
) -> LqrTrajectory:
    """Fly the unconstrained integral LQR of (4.6) on the discrete model along ``ref`` (n_rows, p).

    The model is in deviation coordinates about (x_eq, u_eq) (zero by default); ``ref`` is in
    absolute output units, the returned ``u`` absolute. u(k) = u_eq - K [x(k) - x_eq; e(k)].
    """
    ref = np.asarray(ref, float)
    if ref.ndim == 1:
        ref = ref[:, None]
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if ref.shape[1] != p:
        raise ValueError(f"ref has {ref.shape[1]} columns, the model has {p} outputs")
    x_eq = np.zeros(n) if x_eq is None else np.asarray(x_eq, float)
    u_eq = np.zeros(m) if u_eq is None else np.asarray(u_eq, float)
    y_eq = C @ x_eq
    K = integral_lqr_gain(A, B, C, q_y, q_e, r_u)
    x = np.asarray(x0, float) - x_eq
    e = np.zeros(p)
    us, ys = np.zeros((len(ref), m)), np.zeros((len(ref), p))
    for k in range(len(ref)):
        du = -K @ np.concatenate([x, e])
        us[k], ys[k] = u_eq + du, y_eq + C @ x
        e = e + C @ x - (ref[k] - y_eq)
        x = A @ x + B @ du
    return LqrTrajectory(us, ys, K)


# --------------------------------------------------------------------------------------------
# A schedule: which T at which step
# --------------------------------------------------------------------------------------------


@dataclass
class BlockingSchedule:
    """The blocking matrix to use at each control step for one strategy.

    ``T_fixed`` for a time-invariant strategy, else ``T_global`` windowed at each step.
    """

    name: str
    horizon: int
    T_fixed: np.ndarray | None = None
    T_global: np.ndarray | None = None
    info: dict[str, float] = field(default_factory=dict)
    _windows: list[np.ndarray] | None = field(default=None, repr=False)

    def at(self, k: int) -> np.ndarray | None:
        """T_k (N, M_k) for control step k; None means no blocking (T = I)."""
        if self.T_fixed is not None:
            return self.T_fixed
        if self.T_global is None:
            return None
        last = self.T_global.shape[0] - self.horizon
        # Past the end of the offline trajectory the last window holds (its blocks are the
        # steady state's); the runs here never go there, a longer bridge run might.
        k = min(int(k), last)
        if self._windows is None:  # every window, cut once (offline): none is cut online
            self._windows = [window(self.T_global, j, self.horizon) for j in range(last + 1)]
        return self._windows[k]

    def n_free(self, k: int) -> int:
        """Decision variables per input at step k (M_k)."""
        T = self.at(k)
        return self.horizon if T is None else T.shape[1]


def unblocked(horizon: int) -> BlockingSchedule:
    return BlockingSchedule("unblocked", horizon)


def fixed_schedule(horizon: int, block: int = 3,
                   lengths: tuple[int, ...] | None = None) -> BlockingSchedule:
    """Time-invariant blocking: blocks of ``block`` rows, or the explicit block ``lengths``
    (e.g. Table 4.1's (1, 3, 3, 3): the first move free, then blocks of three)."""
    if lengths is None:
        return BlockingSchedule(f"fixed{block}", horizon,
                                T_fixed=fixed_blocking_matrix(horizon, block))
    if sum(lengths) != horizon:
        raise ValueError(f"fixed block lengths {tuple(lengths)} sum to {sum(lengths)}; they "
                         f"must sum to the horizon {horizon}")
    return BlockingSchedule("fixed" + "-".join(map(str, lengths)), horizon,
                            T_fixed=blocks_to_matrix(lengths))


def moving_window_schedule(n_steps: int, horizon: int, block: int = 3) -> BlockingSchedule:
    return BlockingSchedule(
        f"moving{block}", horizon, T_global=moving_window_global(n_steps, horizon, block)
    )


def lqr_schedule(
    u_seq: np.ndarray,
    horizon: int,
    e_th: float,
    u_prev0: np.ndarray | float = 0.0,
    u_scale: np.ndarray | float = 1.0,
    e_th_rel: float | None = None,
) -> BlockingSchedule:
    """Section 4.3's schedule from the offline LQR inputs ``u_seq`` (n_steps + N rows).

    ``e_th_rel``, if given, replaces ``e_th`` by that fraction of the largest change of the
    LQR's increments over the run: a threshold that follows the plant, the maneuver and the
    sampling (second differences shrink with the square of the period) instead of a number
    found by trial and error (section 4.4's "for now").
    """
    change_max = float(change_vector(u_seq, u_prev0, u_scale).max())
    if e_th_rel is not None:
        if not (np.isfinite(e_th_rel) and e_th_rel >= 0):
            raise ValueError(f"e_th_rel must be a finite number >= 0, got {e_th_rel}")
        e_th = e_th_rel * change_max
    T = lqr_blocking_global(u_seq, e_th, u_prev0, u_scale)
    return BlockingSchedule("lqr", horizon, T_global=T,
                            info={"e_th": float(e_th), "change_max": change_max})


# --------------------------------------------------------------------------------------------
# The controller: lmpc's MPC with the step's T
# --------------------------------------------------------------------------------------------

class BlockingController:
    """lmpc's linear MPC flown with a blocking schedule: ΔU = (T_k ⊗ I_m) ΔÛ at step k.

    The MPC, its state handling, limits and fallback are lmpc's, untouched; only the
    decision variables of each solve change. Diagnostics add ``n_free`` (decision variables
    M_k m of the step) to lmpc's, and the QP alone to its timings (``timing_s["qp"]``).

    Warm start. lmpc keeps one QP solver per distinct T, each warm-started from its own last
    solution: right for a time-invariant T (unblocked, fixed), stale for one that moves with
    time. With ``shift_warm_start`` (default: for the time-varying strategies) every solve
    starts from the previous step's plan shifted by one step instead (lmpc's ``warm``).
    """

    def __init__(self, inner, schedule: BlockingSchedule, period_s: float,
                 prebuild: bool = True, shift_warm_start: bool | None = None) -> None:
        self.inner = inner
        self.schedule = schedule
        self.period_s = float(period_s)
        self.name = f"blocking-{schedule.name}"
        if shift_warm_start is None:
            shift_warm_start = schedule.T_global is not None  # T moves with time
        self.shift_warm_start = shift_warm_start
        self.m = inner.mpc.m
        if prebuild and schedule.T_global is not None:
            self._prebuild()

    def _prebuild(self) -> None:
        """Set up the QP of every distinct window offline, so no step pays a solver setup
        (unless there are more than lmpc's cache keeps: they would evict each other)."""
        windows = {}
        last = self.schedule.T_global.shape[0] - self.schedule.horizon
        for k in range(last + 1):
            T = self.schedule.at(k)
            windows.setdefault((T.shape, T.tobytes()), T)
        mpc = self.inner.mpc
        if len(windows) <= mpc.cache_size:
            for T in windows.values():
                mpc.prepare(T)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, inp):
        k = round(inp.t_s / self.period_s)
        u, diag = self.inner.step(inp, self.schedule.at(k), self.shift_warm_start)
        diag.extra["n_free"] = float(self.schedule.n_free(k) * self.m)
        if "e_th" in self.schedule.info:  # the threshold in force, so the log carries it
            diag.extra["e_th"] = self.schedule.info["e_th"]
        diag.timing_s["qp"] = float(self.inner.last.solve_time_s)
        return u, diag


def build_schedule(design, inner, opts: BlockingOptions, schedule, n_steps: int,
                   period_s: float, u_trim: np.ndarray) -> BlockingSchedule:
    """The blocking schedule of a strategy for the MPC ``inner`` over ``n_steps`` steps."""
    N = inner.mpc.N
    if opts.strategy == "none":
        return unblocked(N)
    if opts.strategy == "fixed":
        return fixed_schedule(N, opts.block, opts.blocks)
    if opts.strategy == "moving":
        return moving_window_schedule(n_steps, N, opts.block)
    traj = offline_lqr(design, inner, opts, schedule, n_steps + N, period_s)
    # the inputs in project units, so e_th means rad (surfaces) / fraction (throttle)
    u_proj = np.array([design.to_project_input(v, u_trim)[list(design.inputs)] for v in traj.u])
    u0 = np.asarray(u_trim, float)[list(design.inputs)]
    scale = 1.0 if opts.u_scale is None else np.asarray(opts.u_scale, float)
    sch = lqr_schedule(u_proj, N, opts.e_th, u0, scale, opts.e_th_rel)
    sch.info["lqr_u_min"] = float(u_proj.min())
    sch.info["lqr_u_max"] = float(u_proj.max())
    return sch


def offline_lqr(design, inner, opts: BlockingOptions, schedule, n_rows: int,
                period_s: float) -> LqrTrajectory:
    """Fly the unconstrained LQR of (4.6) on the MPC's discrete design model along the
    maneuver's reference, from trim (zero deviation), for ``n_rows`` control steps."""
    mpc = inner.mpc
    q = np.asarray(inner.opts.q, float)
    tracked = [j for j in design.tracked.values() if q[j] > 0]
    if not tracked:
        raise ValueError("the LQR-based blocking needs at least one tracked output with q > 0")
    C = design.C[tracked]
    ts = period_s * np.arange(n_rows)
    ref = np.zeros((n_rows, len(tracked)))
    for sig, j in design.tracked.items():
        if j in tracked:
            vals = np.asarray(schedule.value(sig, ts), float)
            ref[:, tracked.index(j)] = [design.output_ref(sig, v) for v in vals]
    r = inner.opts.r if opts.lqr_r is None else opts.lqr_r
    return lqr_reference_run(mpc.Ad, mpc.Bd, C, ref, np.zeros(mpc.n), np.diag(q[tracked]),
                             opts.lqr_qe * np.eye(len(tracked)), np.diag(np.asarray(r, float)))


def make_blocking(airframe: str, trim, period_s: float, schedule, maneuver,
                  options: BlockingOptions | dict | None = None) -> BlockingController:
    """Build the blocking MPC for a plant's airframe: lmpc's MPC (its design model and defaults
    for that airframe, :func:`controllers.lmpc.make_lmpc`) flown with a blocking schedule.

    ``options``: :class:`controllers.options.BlockingOptions` (the blocking's and every lmpc
    option: P, N, q, r, preview...), or a dict of them over the airframe's defaults.
    """
    opts = options if isinstance(options, BlockingOptions) else BlockingOptions.from_dict(
        {**BlockingOptions.defaults_for(airframe), **(options or {})})
    inner = make_lmpc(airframe, trim, period_s, schedule, opts)
    n_steps = round(maneuver.duration_s / period_s)
    sch = build_schedule(inner.design, inner, opts, schedule, n_steps, period_s, trim.u)
    return BlockingController(inner, sch, period_s, prebuild=opts.prebuild,
                              shift_warm_start=opts.shift_warm_start)


def make(ctx: ControllerContext) -> BlockingController:
    """The registry's factory ("blocking")."""
    return make_blocking(ctx.plant_info.airframe, ctx.trim, ctx.period_s, ctx.schedule,
                         ctx.maneuver, ctx.options)
