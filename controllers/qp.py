"""The QP engine of the linear MPCs (dissertation sections 1.5.1 and 3.3): DAQP, qpOASES or OSQP.

The formulation, as in the dissertation
---------------------------------------
The discrete plant ``x(k+1) = Ad x(k) + Bd u(k)``, ``y = C x`` is augmented with an integrator
(1.32)-(1.33): ``x_a = [dx(k); y(k)]`` with ``dx(k) = x(k) - x(k-1)``, driven by the input
increment ``du(k) = u(k) - u(k-1)``. Over a prediction horizon P with control horizon N (the
input is held after N moves) the outputs are ``Y = F x_a + Phi dU`` (1.41)-(1.43) and the cost
(1.45) is

    J = (R - Y)' Qbar (R - Y) + dU' Rbar dU   [+ (x_a(P) - x_ref)' Qf (x_a(P) - x_ref)]

with ``Qbar = I_P kron diag(q)``, ``Rbar = I_N kron diag(r)`` and an optional terminal weight Qf
(not in the dissertation; the tests use a Riccati Qf to show the unconstrained MPC equals the
LQR of the augmented system). Constraints on u, du and y are all written in dU, (1.47)-(1.53):
``M dU <= gamma``. Because the model is in increments, a constant disturbance or model error
leaves no steady-state error (integral action).

Choices made here (and why)
---------------------------
- Solver: DAQP by default, OSQP or qpOASES by option (``solver``; see :data:`SOLVERS` for the
  measured step times). The Hessian ``Phi' Qbar Phi + Rbar`` and the constraint matrix do not
  depend on the state, the reference or the limits, so they are built once per blocking
  matrix; each step only the cost vector and the bounds change (``M`` fixed, ``gamma``
  moving), and the previous solution (primal and multipliers) warm-starts the next. DAQP (a
  dual active-set solver for small dense QPs, through CasADi's conic interface, shipped in
  the casadi wheel) is exact and, at N = 20, 1.5x faster than OSQP, whose ADMM needs ~80
  iterations once rate and position limits are active; OSQP (sparse, factored once) has the
  lower median from N = 40 and stays available.
- Input and rate constraints are hard. Output constraints are soft: one slack per constrained
  output (shared along the horizon) with a linear plus quadratic penalty, so the QP is always
  feasible. Each step first solves with the slacks held at zero (the hard problem); only if
  the solver finds that infeasible are the slacks freed and the problem solved again. A penalty
  large enough to be exact would slow ADMM down on every step (it dominates OSQP's cost
  scaling), so it is paid only when needed; after a step that needed them the next starts
  with them free. The stage-2 weights (1 quadratic, 100 linear per unit of violation) trade
  violation against tracking; they are not an exact penalty.
- If the previous command lies outside the current input limits (a fault moved them, or the
  detector reconfigured them), the position bounds are relaxed to what the rate limit can
  reach at each step, so the QP stays feasible and the input returns inside at full rate.
- OSQP runs to eps 1e-4 (abs and rel; design units are degrees, so 1e-4 deg); at its
  iteration cap (4000) the last iterate is used (status "max_iter"). If the solver fails
  (infeasible, non-convex, NaN, exception) the step falls back to the previous plan shifted
  by one step (or to holding the command), reports ``status = "fallback"`` and a
  ``solver_fallback`` event. The loop never crashes on a solver failure.
- Move blocking (chapter 4) is not a second MPC: :meth:`LinearMpc.solve` takes a blocking
  matrix ``T`` (N x M), ``dU = (T kron I_m) dU_hat``; each distinct T gets its own solver
  instance, cached (the last ``cache_size``), the default is T = identity.
  :meth:`LinearMpc.prepare` sets one up ahead of time (a schedule of T known offline), and
  ``solve(..., warm=previous_solution)`` starts the solver from the previous step's plan
  shifted by one step instead of from that T's own last solution (stale when T moves with
  time).

Units: the MPC works in "design units" chosen per model so that the numbers are of order one
(degrees for angles, klb for thrust, throttle 0..1): see :mod:`controllers.designs`. Weights
q, r are in those units. The controller around this engine is :mod:`controllers.lmpc`.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

INF = np.inf

#: Slack (design units) below which an output bound counts as met: 10x OSQP's eps_abs.
SLACK_TOL = 1e-3
#: QP solvers :class:`LinearMpc` can use. "daqp" (the default): DAQP, a dual active-set
#: solver for small dense QPs, through CasADi's conic interface; "qpoases": qpOASES (online
#: active set) the same way; "osqp": OSQP (ADMM, sparse). Both active-set solvers ship inside
#: the casadi wheel. bench/bench_lmpc.py on the 7-state model (step medians, worst in
#: brackets, ms): N = P = 10 DAQP 0.13 (1.8), OSQP 0.11 (1.7); N = P = 20 DAQP 0.22 (0.9),
#: OSQP 0.34 (7.8; its ADMM needs ~80 iterations once rate and position limits are active);
#: N = P = 40 DAQP 0.56 (3.3), OSQP 0.43 (23); N = P = 80 DAQP 2.8 (8.5), OSQP 1.1 (69).
#: DAQP is exact (OSQP stops at 1e-4), never the slowest worst case, and faster at the
#: horizons flown here; OSQP's median is lower from N = 40. qpOASES times as DAQP at N = 20.
SOLVERS = ("daqp", "qpoases", "osqp")
#: While the slacks are needed, try the hard problem again every this many steps.
SOFT_RETRY = 25

#: OSQP outcomes whose iterate is used (the first move is clipped to the limits anyway): an
#: inaccurate solution, or the last ADMM iterate when the iteration cap is hit (ADMM iterates
#: approach the optimum steadily; this is far better than discarding it).
_USABLE = {
    osqp.SolverStatus.OSQP_SOLVED: "ok",
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: "inaccurate",
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: "max_iter",
}


def augment(Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrator-augmented model (1.32)-(1.33): x_a = [dx; y], input du."""
    n = Bd.shape[0]
    p = C.shape[0]
    Aa = np.zeros((n + p, n + p))
    Aa[:n, :n] = Ad
    Aa[n:, :n] = C @ Ad
    Aa[n:, n:] = np.eye(p)
    Ba = np.vstack([Bd, C @ Bd])
    Ca = np.hstack([np.zeros((p, n)), np.eye(p)])
    return Aa, Ba, Ca


def prediction_matrices(Aa: np.ndarray, Ba: np.ndarray, Ca: np.ndarray, P: int, N: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F (P p x n_a), Phi (P p x N m) of (1.42)-(1.43), and the terminal-state maps.

    Returns ``F, Phi, AP, Gamma`` with ``x_a(P) = AP x_a + Gamma dU`` (for a terminal weight).
    Row block i (0-based) is the output at k+i+1; column block j is du(k+j), held at zero for
    j >= N.
    """
    if not (isinstance(P, int | np.integer) and isinstance(N, int | np.integer)):
        raise ValueError(f"horizons must be integers, got P = {P!r}, N = {N!r}")
    if not 1 <= N <= P:
        raise ValueError(f"horizons P = {P}, N = {N}; allowed: 1 <= N <= P")
    na, m = Ba.shape
    p = Ca.shape[0]
    powers = [np.eye(na)]
    for _ in range(P):
        powers.append(Aa @ powers[-1])
    F = np.vstack([Ca @ powers[i + 1] for i in range(P)])
    CAB = [Ca @ powers[i] @ Ba for i in range(P)]  # Markov parameters C A^i B
    Phi = np.zeros((P * p, N * m))
    for i in range(P):
        for j in range(min(i + 1, N)):
            Phi[i * p:(i + 1) * p, j * m:(j + 1) * m] = CAB[i - j]
    Gamma = np.hstack([powers[P - 1 - j] @ Ba for j in range(N)])
    return F, Phi, powers[P], Gamma


@dataclass
class MpcLimits:
    """Bounds in design units; +-inf where there is none. Shapes (m,), (m,), (m,), (m,), (p,)."""

    u_min: np.ndarray
    u_max: np.ndarray
    du_min: np.ndarray
    du_max: np.ndarray
    y_min: np.ndarray
    y_max: np.ndarray

    def copy(self) -> MpcLimits:
        return MpcLimits(*(np.array(v, float) for v in (self.u_min, self.u_max, self.du_min,
                                                         self.du_max, self.y_min, self.y_max)))


@dataclass
class MpcSolution:
    """One solve: the full increment plan (N, m), the first command, and the solver's account."""

    du: np.ndarray  # (N, m) increments, after blocking expansion
    u0: np.ndarray  # (m,) first command u_prev + du[0]
    status: str  # "ok", "inaccurate", "max_iter" (iterate used) or "fallback"
    solver_status: str
    iterations: int
    cost: float
    solve_time_s: float
    slack: np.ndarray  # (2 n_soft,) slack variables [upper..., lower...]: violations accepted
    y_pred: np.ndarray  # (P, p) predicted outputs
    #: the hard-problem solver instance that made this solution: a later ``solve(warm=this)``
    #: on another instance (another T) copies its multipliers (lmpc-internal)
    _solver: object = field(default=None, repr=False, compare=False)


class _ConicSolver:
    """A dense QP solver through CasADi's conic interface (DAQP or qpOASES) for one pattern.

    The QP is OSQP's, row for row: ``l <= A z <= u`` with rows [u(k+j) - u_prev (N m),
    du (N m), soft outputs (P k), slacks (2 k)] (see :meth:`LinearMpc._build`). The rows
    that only bound one variable (the slacks, and du when every row of T kron I selects one
    column: identity and 0/1 blocking matrices) become variable bounds, which an active-set
    solver handles far more cheaply than general rows. Hessian and constraint matrix are
    constants inside one CasADi function whose single packed input is
    ``[g, lba, uba, lbx, ubx, x0, lam_x0, lam_a0]`` and output ``[x, lam_x, lam_a]``: one
    call and one array conversion per solve (separate keyword arguments cost more than the
    solve at these sizes). The previous solution and multipliers warm-start the next solve
    (the active set carries over).

    ``warm_start(x, y)`` and :attr:`y` mirror OSQP's warm start and multipliers, with ``y``
    in OSQP's row layout (for :meth:`LinearMpc.solve`'s ``warm``).
    """

    def __init__(self, plugin: str, Hfull: np.ndarray, A: np.ndarray, Tk: np.ndarray,
                 n_soft_rows: int, ns: int) -> None:
        import casadi as ca

        nm, nv = Tk.shape
        self.plugin = plugin
        self.nm, self.nv, self.ns = nm, nv, ns
        nx = nv + ns
        # one representative du row per column when du bounds can be variable bounds
        sel = bool(np.all((Tk == 0.0) | (Tk == 1.0)) and np.all(Tk.sum(axis=1) == 1.0))
        self.rate_as_bounds = sel
        gen = np.r_[np.arange(nm), np.arange(2 * nm, 2 * nm + n_soft_rows)]
        if not sel:
            gen = np.r_[np.arange(2 * nm), np.arange(2 * nm, 2 * nm + n_soft_rows)]
        self.gen_rows = gen  # rows of A kept as general constraints
        rep = np.argmax(Tk, axis=0) + nm  # a du row of each column (sel only)
        nrow = self.nrow = A.shape[0]
        self.var_rows = np.r_[rep if sel else np.zeros(0, int), np.arange(nrow - ns, nrow)]
        self._var_free = 0 if sel else nv  # leading variables without bounds
        Ag = A[gen]
        nb = Ag.shape[0]
        self.nx, self.nb = nx, nb
        opts: dict = {"error_on_fail": False}
        if plugin == "qpoases":
            opts.update({"printLevel": "none", "sparse": False})
        conic = ca.conic("lmpc_qp", plugin, {"h": ca.DM(Hfull).sparsity(),
                                            "a": ca.DM(Ag).sparsity()}, opts)
        z = ca.MX.sym("z", 5 * nx + 3 * nb)
        o = np.cumsum([0, nx, nb, nb, nx, nx, nx, nx, nb])
        parts = [z[o[i]:o[i + 1]] for i in range(8)]
        r = conic(h=ca.DM(Hfull), a=ca.DM(Ag), g=parts[0], lba=parts[1], uba=parts[2],
                  lbx=parts[3], ubx=parts[4], x0=parts[5], lam_x0=parts[6], lam_a0=parts[7])
        self.fn = ca.Function("lmpc_qp_packed", [z], [ca.vertcat(r["x"], r["lam_x"],
                                                              r["lam_a"])])
        self._o = o
        self.buf = np.zeros(5 * nx + 3 * nb)
        self.warm = np.zeros(2 * nx + nb)  # [x, lam_x, lam_a] of the last solve
        self._Tk = Tk

    def run(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
            ) -> tuple[bool, str, np.ndarray, int]:
        """Solve with cost ``q`` and OSQP-layout bounds: (success, status, x, iterations).

        Iterations are -1 where the plugin does not report them (DAQP through CasADi 3.8).
        """
        o, b = self._o, self.buf
        b[o[0]:o[1]] = q
        b[o[1]:o[2]] = lo[self.gen_rows]
        b[o[2]:o[3]] = hi[self.gen_rows]
        f = self._var_free
        b[o[3]:o[3] + f] = -INF
        b[o[4]:o[4] + f] = INF
        b[o[3] + f:o[4]] = lo[self.var_rows]
        b[o[4] + f:o[5]] = hi[self.var_rows]
        b[o[5]:] = self.warm
        out = self.fn(b).full().ravel()
        st = self.fn.stats()
        ok = bool(st.get("success", False))
        if not ok and np.any(self.warm):
            # a warm start from a distant active set (this instance last ran steps ago, or
            # the problem changed a lot) can fail where a cold start does not: retry cold
            b[o[5]:] = 0.0
            out = self.fn(b).full().ravel()
            st = self.fn.stats()
            ok = bool(st.get("success", False))
        if ok:
            self.warm[:] = out
        iters = int(st.get("iter_count", st.get("n_iter", -1)))
        status = f"{st.get('unified_return_status', '')} ({st.get('return_status', '')})"
        return ok, status, out[:self.nx], iters

    def warm_start(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> None:
        """OSQP-style warm start: primal ``x``, duals ``y`` in OSQP's row layout."""
        nx = self.nx
        if x is not None:
            self.warm[:nx] = x
        if y is not None:
            y = np.asarray(y, float)
            self.warm[nx + self._var_free:2 * nx] = y[self.var_rows]
            self.warm[2 * nx:] = y[self.gen_rows]

    @property
    def y(self) -> np.ndarray:
        """The last multipliers in OSQP's row layout (for a warm start elsewhere)."""
        nx, nm = self.nx, self.nm
        lam_x, lam_a = self.warm[nx:2 * nx], self.warm[2 * nx:]
        y = np.zeros(self.nrow)
        y[self.gen_rows] = lam_a
        if self.rate_as_bounds:
            y[nm:2 * nm] = self._Tk @ lam_x[:self.nv]
        if self.ns:
            y[self.nrow - self.ns:] = lam_x[self.nv:]
        return y


def _duals(solver: osqp.OSQP | _ConicSolver) -> np.ndarray:
    """A solver's last multipliers in OSQP's row layout (the rows mean the same for every T)."""
    if isinstance(solver, _ConicSolver):
        return solver.y
    return np.array(solver._solver.solution.y)  # osqp 1.1 has no public accessor


@dataclass
class _Qp:
    """One QP solver instance for one blocking matrix (the default: identity)."""

    solver: osqp.OSQP | _ConicSolver
    Tk: np.ndarray  # (N m, M m) = T kron I_m
    H: np.ndarray  # reduced Hessian (M m)^2, for the cost
    Gx: np.ndarray  # q = Gx x_a + Gr R (+ Gt x_term terms)
    Gr: np.ndarray
    Gt_a: np.ndarray | None
    Gt_r: np.ndarray | None
    lo: np.ndarray = None  # type: ignore[assignment]  # bound and cost buffers, reused
    hi: np.ndarray = None  # type: ignore[assignment]
    q: np.ndarray = None  # type: ignore[assignment]
    solver2: osqp.OSQP | _ConicSolver | None = None  # stage 2: the widened soft rows
    lo2: np.ndarray | None = None
    hi2: np.ndarray | None = None
    last_x: np.ndarray | None = None
    soft_active: bool = False  # the last solve needed its output slacks
    soft_steps: int = 0  # steps since the slacks were last found needed
    block_sizes: np.ndarray | None = None  # rows per column of Tk if a 0/1 blocking matrix


class LinearMpc:
    """The augmented-integrator MPC of 1.5.1 / 3.3 on a discrete model, solved by a QP solver.

    ``Ad, Bd, C``: the discrete design model; ``P, N``: prediction and control horizons (steps);
    ``q`` (p,): output weights; ``r`` (m,): increment weights; ``soft_outputs``: indices of the
    outputs that carry (soft) bounds; ``terminal``: optional weight Qf on x_a(P) - [0; r_P];
    ``solver``: one of :data:`SOLVERS`; ``osqp_settings`` apply to "osqp" only.
    """

    def __init__(
        self,
        Ad: np.ndarray,
        Bd: np.ndarray,
        C: np.ndarray,
        P: int,
        N: int,
        q: np.ndarray,
        r: np.ndarray,
        soft_outputs: tuple[int, ...] | None = None,
        terminal: np.ndarray | None = None,
        slack_weights: tuple[float, float] = (1.0, 100.0),
        osqp_settings: dict | None = None,
        cache_size: int = 128,
        solver: str = "daqp",
    ) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"QP solver {solver!r}; allowed: {', '.join(SOLVERS)}")
        self.solver = solver
        self.Ad, self.Bd, self.C = (np.asarray(a, float) for a in (Ad, Bd, C))
        self.n, self.m = self.Bd.shape
        self.p = self.C.shape[0]
        self.P, self.N = P, N
        self.q = np.broadcast_to(np.asarray(q, float), (self.p,)).copy()
        self.r = np.broadcast_to(np.asarray(r, float), (self.m,)).copy()
        if np.any(self.q < 0) or np.any(self.r <= 0):
            raise ValueError(f"weights must be q >= 0 and r > 0; got q = {self.q}, r = {self.r}")
        self.Aa, self.Ba, self.Ca = augment(self.Ad, self.Bd, self.C)
        self.F, self.Phi, self.AP, self.Gamma = prediction_matrices(
            self.Aa, self.Ba, self.Ca, P, N)
        self.na = self.Aa.shape[0]
        self.soft = tuple(range(self.p)) if soft_outputs is None else tuple(soft_outputs)
        self.terminal = None if terminal is None else np.asarray(terminal, float)
        self.slack_weights = slack_weights
        self.settings = dict(verbose=False, warm_starting=True, polishing=False,
                             eps_abs=1e-4, eps_rel=1e-4, max_iter=4000,
                             check_termination=10, adaptive_rho=True,
                             # a fixed interval: OSQP's automatic one is set from a measured
                             # setup time, so iterates (and commands) could differ run to run
                             adaptive_rho_interval=50)
        self.settings.update(osqp_settings or {})
        self._cache: OrderedDict[bytes, _Qp] = OrderedDict()
        #: QP instances kept, one per blocking matrix (least recently used dropped first)
        self.cache_size = cache_size
        # condensed cost pieces in the full dU (independent of T)
        Qbar = np.tile(self.q, P)
        self.H = self.Phi.T @ (Qbar[:, None] * self.Phi) + np.diag(np.tile(self.r, N))
        self._PhiQ = self.Phi.T * Qbar  # (N m, P p)
        if self.terminal is not None:
            self.H = self.H + self.Gamma.T @ self.terminal @ self.Gamma
        # rows of Y that carry soft bounds
        self._soft_rows = np.array([i * self.p + j for i in range(P) for j in self.soft], int)
        self._C2 = np.kron(np.tril(np.ones((N, N))), np.eye(self.m))  # u(k+j) - u_prev
        self._Fs = self.F[self._soft_rows]
        self._soft_idx = np.array(self.soft, int)
        self._mult = np.arange(1.0, N + 1)[:, None]  # steps to reach, per move
        self._qrep = np.tile(self.q, P)
        self._rrep = np.tile(self.r, N)
        self._qp_for(None)  # the unblocked QP set up now: no control step pays for it

    # -- blocking -----------------------------------------------------------------------------
    def prepare(self, T: np.ndarray | None) -> None:
        """Set up (and cache) the QP for blocking matrix ``T`` (N, M) now, so the solve that
        first uses it does not pay the solver setup. ``None`` is T = identity (set up at
        construction). Only the last :attr:`cache_size` matrices used or prepared are kept."""
        self._qp_for(T)

    def _qp_for(self, T: np.ndarray | None) -> _Qp:
        key = b"I" if T is None else np.asarray(T, float).tobytes() + str(np.shape(T)).encode()
        qp = self._cache.get(key)
        if qp is not None:
            self._cache.move_to_end(key)
            return qp
        if T is None:
            Tk = np.eye(self.N * self.m)
        else:
            T = np.asarray(T, float)
            if T.ndim != 2 or T.shape[0] != self.N or not 1 <= T.shape[1] <= self.N:
                raise ValueError(f"blocking matrix T has shape {T.shape}; allowed: "
                                 f"({self.N}, M) with 1 <= M <= {self.N}")
            Tk = np.kron(T, np.eye(self.m))
        qp = self._build(Tk)
        self._cache[key] = qp
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return qp

    def _build(self, Tk: np.ndarray) -> _Qp:
        nv = Tk.shape[1]
        ns = 2 * len(self.soft)  # an upper and a lower slack per constrained output
        rho2, _ = self.slack_weights
        H = Tk.T @ self.H @ Tk
        Pm = sp.block_diag([sp.csc_matrix(np.triu(H)), sp.eye(ns) * rho2], format="csc")
        blocks = [[sp.csc_matrix(self._C2 @ Tk), None], [sp.csc_matrix(Tk), None]]
        solver2 = None
        if ns:
            Phis = sp.csc_matrix(self.Phi[self._soft_rows] @ Tk)
            E = np.kron(np.ones((self.P, 1)), np.eye(ns // 2))
            Z = np.zeros_like(E)
            # Stage 1 (slacks held at zero): one two-sided row per output and step,
            # y in [y_min, y_max]. Stage 2 (slacks free): two one-sided rows,
            # y - s_up <= y_max and y + s_lo >= y_min (one slack pair per output, shared along
            # the horizon). A two-sided y - s_up + s_lo in [y_min, y_max] would only shift the
            # band, not widen it: a predicted free response spanning more than y_max - y_min
            # over the horizon (a drifting model at high alpha) would leave even the soft
            # problem infeasible. Stage 1 keeps the fewer rows: it is the one solved every step.
            slack_rows = [None, sp.eye(ns)]
            A = sp.bmat([*blocks, [Phis, sp.csc_matrix(np.hstack([-E, E]))], slack_rows],
                        format="csc")
            A2 = sp.bmat([*blocks, [Phis, sp.csc_matrix(np.hstack([-E, Z]))],
                          [Phis, sp.csc_matrix(np.hstack([Z, E]))], slack_rows], format="csc")
        else:
            A = A2 = sp.vstack([b[0] for b in blocks], format="csc")
            Pm = sp.csc_matrix(np.triu(H))
        nrow = A.shape[0]
        solver = self._make_solver(Pm, A, Tk, len(self._soft_rows) if ns else 0, ns)
        if ns:
            solver2 = self._make_solver(Pm, A2, Tk, 2 * len(self._soft_rows), ns)
        Gx = Tk.T @ (self._PhiQ @ self.F)
        Gr = -Tk.T @ self._PhiQ
        Gt_a = Gt_r = None
        if self.terminal is not None:
            GQ = Tk.T @ self.Gamma.T @ self.terminal
            Gt_a = GQ @ self.AP  # times x_a
            Gt_r = -GQ  # times x_ref
        blocking = bool(np.all((Tk == 0.0) | (Tk == 1.0)) and np.all(Tk.sum(axis=1) == 1.0))
        return _Qp(solver, Tk, H, Gx, Gr, Gt_a, Gt_r, lo=np.zeros(nrow), hi=np.zeros(nrow),
                   q=np.zeros(nv + ns), solver2=solver2, lo2=np.zeros(A2.shape[0]),
                   hi2=np.zeros(A2.shape[0]),
                   block_sizes=Tk.sum(axis=0) if blocking else None)

    def _make_solver(self, Pm: sp.csc_matrix, A: sp.csc_matrix, Tk: np.ndarray,
                     n_soft_rows: int, ns: int) -> osqp.OSQP | _ConicSolver:
        """One solver instance for cost ``Pm`` (upper triangle) and rows ``A``."""
        nrow, nx = A.shape
        if self.solver == "osqp":
            solver = osqp.OSQP()
            solver.setup(Pm, np.zeros(nx), A, -np.ones(nrow) * INF, np.ones(nrow) * INF,
                         **self.settings)
            return solver
        Hfull = Pm.toarray()
        Hfull = Hfull + np.triu(Hfull, 1).T  # Pm holds the upper triangle (OSQP's form)
        return _ConicSolver(self.solver, Hfull, A.toarray(), Tk, n_soft_rows, ns)

    # -- one solve ----------------------------------------------------------------------------
    def solve(
        self,
        x_a: np.ndarray,
        ref_traj: np.ndarray,
        u_prev: np.ndarray,
        limits: MpcLimits,
        T: np.ndarray | None = None,
        warm: MpcSolution | None = None,
    ) -> MpcSolution:
        """Solve one step.

        ``x_a`` (n+p,): [x(k) - x(k-1); y(k)]; ``ref_traj`` (P, p) or (p,): output references at
        k+1..k+P; ``u_prev`` (m,): the command held since the last step; ``limits``: bounds;
        ``T``: optional blocking matrix (N, M). Never raises on a solver failure.

        ``warm``: the previous step's solution (of any T, or of another :class:`LinearMpc` with
        the same horizons and outputs) to start the solver from, instead of this T's own last
        solution, which is stale when T moves with time (that instance last ran steps ago, at
        another state). The start is its plan shifted by one step (the last move repeated),
        projected onto the span of ``T kron I`` (the mean over each block: T must be a 0/1
        blocking matrix, one 1 per row; exact for the windows of a global T, whose blocks only
        slide), its slacks, and its multipliers (the constraint rows mean the same for every
        T). This is the shifted-plan argument of moving-window blocking's recursive
        feasibility, used for the solver. A fallback solution is ignored.
        """
        t0 = time.perf_counter()
        qp = self._qp_for(T)
        if warm is not None and warm.status != "fallback":
            self._warm_shifted(qp, warm)
        P, N, m, p = self.P, self.N, self.m, self.p
        R = np.broadcast_to(np.asarray(ref_traj, float), (P, p)).reshape(-1)
        x_a = np.asarray(x_a, float)
        u_prev = np.asarray(u_prev, float)
        ns, nm = 2 * len(self.soft), N * m
        # linear cost
        qv = qp.Gx @ x_a + qp.Gr @ R
        x_ref = None
        if self.terminal is not None:
            x_ref = np.concatenate([np.zeros(self.n), R[-p:]])
            qv = qv + qp.Gt_a @ x_a + qp.Gt_r @ x_ref
        # bounds (in preallocated buffers, filled by broadcasting over the horizon): u with the
        # reachability relaxation (above the upper limit: come down as fast as allowed), du,
        # soft y, slacks (held at zero in stage 1)
        lo, hi = qp.lo, qp.hi
        lo[:nm].reshape(N, m)[:] = np.minimum(limits.u_min - u_prev,
                                              self._mult * np.maximum(limits.du_max, 0.0))
        hi[:nm].reshape(N, m)[:] = np.maximum(limits.u_max - u_prev,
                                              self._mult * np.minimum(limits.du_min, 0.0))
        lo[nm:2 * nm].reshape(N, m)[:] = limits.du_min
        hi[nm:2 * nm].reshape(N, m)[:] = limits.du_max
        k = ns // 2
        if ns:
            ysl = (self._Fs @ x_a).reshape(P, k)
            lo[2 * nm:2 * nm + P * k].reshape(P, k)[:] = limits.y_min[self._soft_idx] - ysl
            hi[2 * nm:2 * nm + P * k].reshape(P, k)[:] = limits.y_max[self._soft_idx] - ysl
            lo[-ns:] = 0.0
            hi[-ns:] = 0.0
        # Stage 1: the slacks held at zero (hard output bounds, the problem as printed). Only
        # if that is infeasible, stage 2 frees them with their penalty. Two stages because a
        # penalty large enough to be exact makes ADMM slow on every step, not just the rare
        # infeasible one; the pattern is the same, only bounds and q change.
        qfull = qp.q
        qfull[:qv.size] = qv
        qfull[qv.size:] = 0.0
        status, solver_status, iters, z, ok = "ok", "", 0, None, False
        # after a step that needed its slacks, start at stage 2 (proving infeasibility again
        # would cost ADMM thousands of iterations on every step of an infeasible stretch)
        # (but retry the hard problem every SOFT_RETRY steps: a stretch ends)
        if qp.soft_active:
            qp.soft_steps += 1
            if qp.soft_steps >= SOFT_RETRY:
                qp.soft_active, qp.soft_steps = False, 0
        stages = (2,) if (ns and qp.soft_active) else (1, 2) if ns else (1,)
        for stage in stages:
            solver, lo_s, hi_s = qp.solver, lo, hi
            if stage == 2:  # the widened rows (see _build), the slacks free and penalised
                solver, lo_s, hi_s = qp.solver2, qp.lo2, qp.hi2
                r0, r1, r2 = 2 * nm, 2 * nm + P * k, 2 * nm + 2 * P * k
                lo_s[:r0], hi_s[:r0] = lo[:r0], hi[:r0]
                lo_s[r0:r1], hi_s[r0:r1] = -INF, hi[r0:r1]
                lo_s[r1:r2], hi_s[r1:r2] = lo[r0:r1], INF
                lo_s[r2:], hi_s[r2:] = 0.0, INF
                qfull[-ns:] = self.slack_weights[1]
            try:
                if isinstance(solver, _ConicSolver):
                    # an active-set solve is exact or fails (infeasible, iteration cap)
                    ok, solver_status, z, it = solver.run(qfull, lo_s, hi_s)
                    iters = it if it < 0 else max(iters, 0) + it
                    ok = ok and bool(np.all(np.isfinite(z)))
                    status = "ok" if ok else "fallback"
                else:
                    solver.update(q=qfull, l=lo_s, u=hi_s)
                    res = solver.solve(raise_error=False)
                    solver_status = str(res.info.status)
                    iters += int(res.info.iter)
                    sv = res.info.status_val
                    z = np.asarray(res.x, float)
                    ok = (sv in _USABLE and z.shape == (qfull.size,)
                          and bool(np.all(np.isfinite(z))))
                    status = _USABLE.get(sv, "fallback")
            except Exception as e:  # a solver exception is a failed step, not a crashed run
                ok, solver_status, z = False, f"exception: {e}", None
            if ok or not np.all(np.isfinite(qfull)):
                break
        if ok:
            dU_hat = z[:-ns] if ns else z
            slack = z[-ns:].copy() if ns else np.zeros(0)
            dU = qp.Tk @ dU_hat
            qp.last_x = z
            # a slack within the solver's tolerance is not a violation: back to stage 1
            was = qp.soft_active
            qp.soft_active = bool(ns) and float(slack.max()) > SLACK_TOL
            if qp.soft_active and not was:
                qp.soft_steps = 0
        else:
            status = "fallback"
            dU, slack = self._fallback(qp, u_prev, limits), np.zeros(ns)
        du = dU.reshape(N, m)
        # re-impose the rate and position limits on the first move (solver tolerance)
        du0 = np.clip(du[0], limits.du_min, limits.du_max)
        u0 = u_prev + du0
        lo0 = np.minimum(limits.u_min, u_prev + np.maximum(limits.du_max, 0))
        hi0 = np.maximum(limits.u_max, u_prev + np.minimum(limits.du_min, 0))
        u0 = np.clip(u0, lo0, hi0)
        du[0] = u0 - u_prev
        duv = du.reshape(-1)
        Y = self.F @ x_a + self.Phi @ duv
        e = R - Y
        cost = float(e @ (self._qrep * e) + duv @ (self._rrep * duv))
        if self.terminal is not None:
            e = self.AP @ x_a + self.Gamma @ du.reshape(-1) - x_ref
            cost += float(e @ self.terminal @ e)
        return MpcSolution(du, u0, status, solver_status, iters, cost,
                           time.perf_counter() - t0, slack, Y.reshape(P, p), qp.solver)

    def _warm_shifted(self, qp: _Qp, prev: MpcSolution) -> None:
        """Warm-start ``qp``'s hard-problem solver from ``prev`` shifted (see :meth:`solve`)."""
        if qp.block_sizes is None:
            raise ValueError("solve(warm=...) needs a 0/1 blocking matrix T with one 1 per row "
                             "(the shifted plan is projected by the mean over each block)")
        du = prev.du
        plan = np.vstack([du[1:], du[-1:]]).reshape(-1)
        x0 = (qp.Tk.T @ plan) / qp.block_sizes
        # the instance that made prev keeps its own multipliers; another copies them
        y0 = None if prev._solver is qp.solver else _duals(prev._solver)
        qp.solver.warm_start(x=np.concatenate([x0, prev.slack]), y=y0)

    def _fallback(self, qp: _Qp, u_prev: np.ndarray, limits: MpcLimits) -> np.ndarray:
        """Previous plan shifted one step if there is one, else hold; clipped to the limits."""
        N, m = self.N, self.m
        dU = np.zeros(N * m)
        if qp.last_x is not None:
            ns = 2 * len(self.soft)
            prev = (qp.Tk @ (qp.last_x[:-ns] if ns else qp.last_x)).reshape(N, m)
            dU.reshape(N, m)[:-1] = prev[1:]
        d = dU.reshape(N, m)
        d[:] = np.clip(d, limits.du_min, limits.du_max)
        return dU

    def unconstrained(self, x_a: np.ndarray, ref_traj: np.ndarray) -> np.ndarray:
        """The unconstrained optimum dU (N, m) by a linear solve (for tests and checks)."""
        R = np.broadcast_to(np.asarray(ref_traj, float), (self.P, self.p)).reshape(-1)
        g = self._PhiQ @ (self.F @ x_a - R)
        if self.terminal is not None:
            x_ref = np.concatenate([np.zeros(self.n), R[-self.p:]])
            g = g + self.Gamma.T @ self.terminal @ (self.AP @ x_a - x_ref)
        return np.linalg.solve(self.H, -g).reshape(self.N, self.m)


class ScheduledMpc:
    """LinearMpc's over a grid of operating points: the prediction model switched with alpha.

    The MPC is in increments (velocity form): ``dx(k+1) = A dx(k) + B du(k)`` holds to first
    order about wherever the aircraft is, with the Jacobians of *that* point; the operating
    point's offsets cancel. So scheduling the prediction model needs no offsets, only the
    (A, B) of the point nearest the present state: each grid point gets its own
    :class:`LinearMpc` (condensed matrices and QP set up offline), all in the same design
    coordinates, and :meth:`select` picks one per step from the measured alpha and airspeed
    (nearest alpha within the nearest airspeed row). The interface is LinearMpc's: ``solve``
    and every attribute go to the selected one (so move blocking uses it unchanged).
    """

    def __init__(self, alphas: np.ndarray, vts: np.ndarray, mpcs: list[LinearMpc]) -> None:
        if not (len(alphas) == len(vts) == len(mpcs) >= 1):
            raise ValueError(f"schedule needs one alpha and vt per MPC; got {len(alphas)} "
                             f"alphas, {len(vts)} vts, {len(mpcs)} MPCs")
        self.alphas = np.asarray(alphas, float)
        self.vts = np.asarray(vts, float)
        self.mpcs = list(mpcs)
        self.index = 0
        self._row_vts = np.unique(self.vts)

    def select(self, alpha: float, vt: float) -> int:
        """Use the grid point nearest (alpha rad, vt ft/s): the nearest airspeed row, then
        the nearest alpha in it. Returns its index."""
        row = self._row_vts[int(np.argmin(np.abs(self._row_vts - vt)))]
        cand = np.flatnonzero(self.vts == row)
        self.index = int(cand[np.argmin(np.abs(self.alphas[cand] - alpha))])
        return self.index

    @property
    def current(self) -> LinearMpc:
        return self.mpcs[self.index]

    def solve(self, x_a, ref_traj, u_prev, limits, T=None, warm=None) -> MpcSolution:
        return self.current.solve(x_a, ref_traj, u_prev, limits, T, warm)

    def __getattr__(self, name: str):
        return getattr(self.mpcs[self.__dict__["index"]], name)
