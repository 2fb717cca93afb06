"""The QP of one real-time iteration (RTI) of a multiple-shooting NMPC, and its solvers.

One RTI step (Diehl's real-time iteration) linearises the dynamics at every node of the last
plan ``(xbar, ubar)`` (shifted), then solves ONE QP for the correction::

    min  sum_k 1/2 |r_k|^2_W_k,   r_k = M [x_k; u_k] - goal_k         (least squares)
    s.t. x_0 = x_hat
         dx_{k+1} = A_k dx_k + B_k du_k + (F(xbar_k, ubar_k) - xbar_{k+1})    (linearised)
         u_lo <= u_k <= u_hi,   g_lo <= C x_k + D u_k <= g_hi                  (limits)

All residuals are linear, so the Gauss-Newton Hessian ``M' W M`` is exact. Two solvers of the
same problem (:class:`Problem`):

* :class:`StructuredQp`: the sparse QP over ``w = [x_0, u_0, ..., x_N]`` (x_0 by equal bounds),
  by HPIPM's Riccati interior point (``casadi.conic("hpipm")``), variables scaled to O(1).
* :class:`CondensedQp`: the states eliminated (``dx_k = c_k + G_k v``) and the inputs
  move-blocked (dissertation chapter 4: ``u`` held over blocks of intervals, ``v`` the block
  values), a small dense QP solved by DAQP's dual active set, warm-started with the last
  active set. The constraints ``C x + D u`` (the actuators' rate limits, which a held command
  meets at the start of its block or not at all) are kept at block starts.

:class:`Rti` is the NMPC's solver over either QP (:class:`controllers.ocp.OcpSolver`): the
linearisation of every node of every leaf in one compiled call (:class:`Linearisation`), then
one QP, iterated to an SQP when asked. This module knows nothing of aircraft: shapes, matrices
and bounds come from the controller's problem (:mod:`controllers.ocp`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.ocp import Solution, StepProblem
from core.codegen import Buffered

#: HPIPM replaces infinite bounds by this (its default 1e8 ruins its conditioning: measured,
#: the iteration limit with the right answer); deviations here are O(1) after scaling.
HPIPM_INF = 1e4


@dataclass
class Problem:
    """One RTI QP. Shapes: ``N`` intervals, ``nx`` states, ``nu`` inputs, ``nr`` residuals,
    ``ng`` stage constraint rows; ``nz = nx + nu``."""

    jac: np.ndarray  # (N, nx, nz) [A_k B_k]
    gaps: np.ndarray  # (N, nx) F(xbar_k, ubar_k) - xbar_{k+1}
    xbar: np.ndarray  # (N+1, nx)
    ubar: np.ndarray  # (N, nu)
    M: np.ndarray  # (nr, nz) residual rows (the last node uses the state columns)
    W: np.ndarray  # (N+1, nr) residual weights per node
    goal: np.ndarray  # (N+1, nr)
    x0: np.ndarray  # (nx,) the initial state
    u_lo: np.ndarray  # (nu,)
    u_hi: np.ndarray
    g_lo: np.ndarray  # (ng,) bounds of C x + D u
    g_hi: np.ndarray


@dataclass
class QpResult:
    x: np.ndarray  # (N+1, nx) the new plan
    u: np.ndarray  # (N, nu)
    status: str  # "ok" or the solver's failure
    iterations: int
    cost: float


@dataclass(frozen=True)
class Shape:
    """Stage dimensions and constant stage constraint rows ``C`` (ng, nx), ``D`` (ng, nu)."""

    N: int
    nx: int
    nu: int
    C: np.ndarray
    D: np.ndarray

    @property
    def ng(self) -> int:
        return self.C.shape[0]

    @property
    def nz(self) -> int:
        return self.nx + self.nu


def _wrapped(qp: ca.Function) -> Buffered:
    """``qp`` behind an MX wrapper, called through a buffer (HPIPM's interface called through
    a buffer directly keeps returning its first solution in CasADi 3.8.2; wrapped it does
    not, and DAQP the same way costs nothing extra)."""
    ins = [ca.MX.sym(qp.name_in(i), qp.sparsity_in(i)) for i in range(qp.n_in())]
    return Buffered(ca.Function(qp.name() + "_call", ins, qp.call(ins), qp.name_in(),
                                qp.name_out()))


def _solve(call: Buffered) -> tuple[str, int]:
    """Run the solver: ("ok" or what went wrong, iterations). CasADi raises on data it
    refuses (e.g. a lower bound above an upper one): that is a failed solve too, for the
    controller to fall back from, not an exception that ends the run."""
    try:
        call()
    except RuntimeError as e:
        first = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        return f"refused: {first[:120]}", -1
    st = call.stats()
    iters = st.get("iter_count", st.get("iter", -1))
    iters = -1 if iters is None else int(iters)
    if st.get("success", False):
        return "ok", iters
    return str(st.get("unified_return_status", st.get("return_status", "failed"))), iters


class StructuredQp:
    """The sparse QP by HPIPM: sparsity built once, numbers written into its buffers."""

    def __init__(self, shape: Shape, sx: np.ndarray, su: np.ndarray,
                 options: dict | None = None) -> None:
        self.shape = s = shape
        N, nx, nu, ng, nz = s.N, s.nx, s.nu, s.ng, s.nz
        self.nw = N * nz + nx
        # --- A: per stage k rows [gap_k (nx); con_k (ng)]; columns w
        rows, cols, src = [], [], []  # src: index into the value vector (_a_vals)
        n_jac = N * nx * nz
        cd = np.hstack([s.C, s.D])
        const_len = nx + ng * nz
        for k in range(N):
            r0, c0 = k * (nx + ng), k * nz
            for i in range(nx):  # gap rows: [A_k B_k] then -I on x_{k+1}
                rows += [r0 + i] * nz + [r0 + i]
                cols += [*range(c0, c0 + nz), c0 + nz + i]
                src += list(range(k * nx * nz + i * nz, k * nx * nz + (i + 1) * nz))
                src.append(n_jac + k * const_len + i)
            for i in range(ng):
                for j in np.flatnonzero(cd[i]):
                    rows.append(r0 + nx + i)
                    cols.append(c0 + int(j))
                    src.append(n_jac + k * const_len + nx + i * nz + int(j))
        self.na = N * (nx + ng)
        a_sp = ca.Sparsity.triplet(self.na, self.nw, rows, cols)
        trip = ca.DM.triplet(rows, cols, ca.DM(np.arange(len(rows), dtype=float)),
                             self.na, self.nw)
        self._a_src = np.asarray(src)[np.array(trip.nonzeros(), dtype=int)]  # CCS order
        zs = np.r_[sx, su]
        self.sx, self.su, self._zs = sx, su, zs
        self._a_vals = np.empty(n_jac + N * const_len)
        per = np.r_[-np.ones(nx), (cd * zs[None, :]).ravel()]  # -I, and C D on scaled vars
        self._a_vals[n_jac:] = np.tile(per, N)
        self._n_jac = n_jac
        self._jac_scale = (1.0 / sx)[:, None] * zs[None, :]  # gap rows divided by sx
        self.scale = np.r_[np.tile(zs, N), sx]
        h_sp = ca.diagcat(*([ca.Sparsity.dense(nz, nz)] * N + [ca.Sparsity.dense(nx, nx)]))
        opts = dict(options or {})
        opts = {"N": N, "nx": [nx] * (N + 1), "nu": [nu] * N + [0], "ng": [ng] * N + [0],
                "inf": HPIPM_INF, "error_on_fail": False,
                "hpipm": {"mode": "speed", "iter_max": 50, "warm_start": 0,
                          **opts.pop("hpipm", {})}, **opts}
        self.call = _wrapped(ca.conic("rti_hpipm", "hpipm", {"h": h_sp, "a": a_sp}, opts))
        c = self.call
        self._h = c.arg("h")
        self._hb = self._h[: N * nz * nz].reshape(N, nz, nz)
        self._hl = self._h[N * nz * nz:].reshape(nx, nx)
        self._lba = c.arg("lba").reshape(N, nx + ng)
        self._uba = c.arg("uba").reshape(N, nx + ng)
        self._lbx, self._ubx = c.arg("lbx"), c.arg("ubx")
        self._lbx[:], self._ubx[:] = -np.inf, np.inf
        self._lbu = self._lbx[: N * nz].reshape(N, nz)[:, nx:]
        self._ubu = self._ubx[: N * nz].reshape(N, nz)[:, nx:]

    def solve(self, p: Problem) -> QpResult:
        s = self.shape
        N, nx = s.N, s.nx
        self._a_vals[: self._n_jac] = (p.jac * self._jac_scale).ravel()
        np.take(self._a_vals, self._a_src, out=self.call.arg("a"))
        zbar = np.hstack([p.xbar[:-1], p.ubar])
        r = zbar @ p.M.T - p.goal[:-1]  # (N, nr) residuals at the plan
        Mx = p.M[:, :nx]
        rl = Mx @ p.xbar[-1] - p.goal[-1]
        zs = self._zs
        for k in range(N):  # the weights may differ per node: a loop of (nz, nz) products
            self._hb[k] = ((p.M.T * p.W[k]) @ p.M * np.outer(zs, zs)).T
        self._hl[:] = ((Mx.T * p.W[-1]) @ Mx * np.outer(self.sx, self.sx)).T
        g = self.call.arg("g")
        g[: N * s.nz] = ((r * p.W[:-1]) @ p.M * zs).ravel()
        g[N * s.nz:] = (Mx.T @ (rl * p.W[-1])) * self.sx
        gap = -p.gaps / self.sx
        cz = zbar @ np.hstack([s.C, s.D]).T  # (N, ng) constraint rows at the plan
        self._lba[:, :nx] = gap
        self._uba[:, :nx] = gap
        self._lba[:, nx:] = p.g_lo - cz
        self._uba[:, nx:] = p.g_hi - cz
        self._lbx[:nx] = self._ubx[:nx] = (p.x0 - p.xbar[0]) / self.sx
        self._lbu[:] = (p.u_lo - p.ubar) / self.su
        self._ubu[:] = (p.u_hi - p.ubar) / self.su
        status, iters = _solve(self.call)
        dw = self.call.out("x") * self.scale
        dx = np.vstack([dw[: N * s.nz].reshape(N, s.nz)[:, :nx], dw[N * s.nz:]])
        du = dw[: N * s.nz].reshape(N, s.nz)[:, nx:]
        cost = float(self.call.out("cost")[0]) + 0.5 * float(
            np.sum(r * r * p.W[:-1]) + np.sum(rl * rl * p.W[-1]))
        return QpResult(p.xbar + dx, p.ubar + du, status, iters, cost)


def block_matrix(blocks: tuple[int, ...], N: int) -> np.ndarray:
    """(N, nb) 0/1: interval k takes the value of block b (chapter 4's T, fixed blocks)."""
    if sum(blocks) != N or min(blocks) < 1:
        raise ValueError(f"blocks {list(blocks)} must be positive and sum to N = {N}")
    T = np.zeros((N, len(blocks)))
    k = 0
    for b, n in enumerate(blocks):
        T[k:k + n, b] = 1.0
        k += n
    return T


@dataclass(frozen=True)
class ScenarioTree:
    """A multi-stage (scenario) tree over the input blocks (dissertation 6.3, Figure 6.2).

    ``s`` branches at each of the first ``robust`` block boundaries, ``s ** robust`` leaves
    (scenarios), each a whole plan. Non-anticipativity: leaves that agree on the branches
    realised so far share their input (block 0, the move applied now, is shared by all);
    after the robust horizon every leaf goes on alone, its uncertainty fixed.
    """

    probabilities: np.ndarray  # (L,) leaf probabilities p_i, summing to 1
    var_block: np.ndarray  # (L, nb): the shared variable block of each leaf's block
    branch: np.ndarray  # (L, nb): the branch in force in each of the leaf's blocks
    n_var_blocks: int

    @property
    def leaves(self) -> int:
        return len(self.probabilities)


def scenario_tree(branch_probabilities: np.ndarray | list[float], robust: int, nb: int
                  ) -> ScenarioTree:
    """The tree of ``len(branch_probabilities)`` branches per stage, ``robust`` stages deep."""
    pb = np.asarray(branch_probabilities, float)
    s = len(pb)
    if s < 1 or abs(pb.sum() - 1.0) > 1e-9 or np.any(pb <= 0):
        raise ValueError(f"scenario probabilities {pb.tolist()} must be positive and sum to 1")
    if not 1 <= robust <= nb:
        raise ValueError(f"robust horizon {robust}; allowed: 1 .. {nb} (the input blocks)")
    leaves = list(np.ndindex(*([s] * robust))) if s > 1 else [(0,) * robust]
    ids: dict[tuple, int] = {}
    var_block = np.zeros((len(leaves), nb), int)
    branch = np.zeros((len(leaves), nb), int)
    for li, path in enumerate(leaves):
        for b in range(nb):
            known = path[:min(b, robust)]  # the branches realised before block b
            key = (b, known) if b < robust else (b, path)
            var_block[li, b] = ids.setdefault(key, len(ids))
            branch[li, b] = path[min(b, robust - 1)]
    probs = np.array([np.prod(pb[list(path)]) for path in leaves])
    return ScenarioTree(probs, var_block, branch, len(ids))


class CondensedQp:
    """The QP with the states eliminated and the inputs held over ``blocks`` of intervals,
    solved by DAQP (dense dual active set), warm-started from the last solution.

    With a :class:`ScenarioTree` it is the scenario MPC's one QP for the whole tree: each leaf
    condensed on its own linearisation, the expected cost ``sum p_i J_i`` (eqs. 6.9-6.10)
    over shared variables, every leaf's constraints kept (the limits hold in every scenario).
    """

    def __init__(self, shape: Shape, blocks: tuple[int, ...], options: dict | None = None,
                 tree: ScenarioTree | None = None) -> None:
        self.shape = s = shape
        self.T = block_matrix(blocks, s.N)
        self.starts = np.r_[0, np.cumsum(blocks)[:-1]].astype(int)
        self.block_of = np.argmax(self.T, axis=1)
        self.nb = len(blocks)
        self.tree = tree or scenario_tree([1.0], 1, self.nb)
        L = self.tree.leaves
        # global variable index of each leaf's local (block, input) variable
        nu = s.nu
        self._vmap = (self.tree.var_block[:, :, None] * nu + np.arange(nu)).reshape(L, -1)
        self.nv = nv = self.tree.n_var_blocks * nu
        ng = L * self.nb * s.ng
        opts = {"error_on_fail": False, **(options or {})}
        self.call = _wrapped(ca.conic("rti_daqp", "daqp", {"h": ca.Sparsity.dense(nv, nv),
                                                          "a": ca.Sparsity.dense(ng, nv)},
                                      opts))
        self._warm = False
        # the rate rows' input part: block i's D on its own variables
        self._D_rows = np.zeros((self.nb, s.ng, self.nb * nu))
        for i in range(self.nb):
            self._D_rows[i, :, i * nu:(i + 1) * nu] = s.D
        self._M_rows: tuple[np.ndarray, np.ndarray] | None = None

    def _input_rows(self, M: np.ndarray) -> np.ndarray:
        """The residuals' direct input part, (N+1, nr, nb * nu): interval k's ``M_u`` on its
        block's variables (none on the last node). Kept while M is the same array."""
        if self._M_rows is None or self._M_rows[0] is not M:
            s, nu = self.shape, self.shape.nu
            rows = np.zeros((s.N + 1, M.shape[0], self.nb * nu))
            for k in range(s.N):
                b = self.block_of[k] * nu
                rows[k, :, b:b + nu] = M[:, s.nx:]
            self._M_rows = (M, rows)
        return self._M_rows[1]

    def _leaves(self, probs: list[Problem]):
        """Every leaf condensed in its own block variables ``v`` (nb * nu), all leaves at once
        (batched products: the Python overhead is per interval, not per leaf): the cost's H,
        g and constant, the rate rows and their bounds, and ``x = xbar + c + G v``."""
        s = self.shape
        N, nx, nu = s.N, s.nx, s.nu
        nvl = self.nb * nu
        L = len(probs)
        jac = np.stack([p.jac for p in probs])  # (L, N, nx, nz)
        A, B = jac[:, :, :, :nx], jac[:, :, :, nx:]
        xbar = np.stack([p.xbar for p in probs])
        ubar = np.stack([p.ubar for p in probs])
        gaps = np.stack([p.gaps for p in probs])
        # c: the states' response to the plan's own inputs and gaps, G: to the block values;
        # one product per interval for both (column 0 is c)
        drive = gaps - (B @ ubar[..., None])[..., 0]  # (L, N, nx)
        cG = np.zeros((L, N + 1, nx, 1 + nvl))
        cG[:, 0, :, 0] = np.stack([p.x0 for p in probs]) - xbar[:, 0]
        for k in range(N):
            np.matmul(A[:, k], cG[:, k], out=cG[:, k + 1])
            cG[:, k + 1, :, 0] += drive[:, k]
            b = 1 + self.block_of[k] * nu
            cG[:, k + 1, :, b:b + nu] += B[:, k]
        c, G = cG[..., 0], cG[..., 1:]
        p0 = probs[0]  # the cost and the limits are the same in every leaf
        Mx = p0.M[:, :nx]
        e = (xbar + c) @ Mx.T - p0.goal  # (L, N+1, nr)
        E = Mx @ G + self._input_rows(p0.M)  # (L, N+1, nr, nvl)
        W = p0.W
        Ef = E.reshape(L, -1, nvl)
        H = np.swapaxes(Ef * W.reshape(1, -1, 1), 1, 2) @ Ef  # (L, nvl, nvl)
        g = np.einsum("lkr,lkrv->lv", e * W, E)
        const = 0.5 * np.sum(e * e * W, axis=(1, 2))
        st = self.starts
        A_rows = np.einsum("gx,lkxv->lkgv", s.C, G[:, st]) + self._D_rows  # (L, nb, ng, nvl)
        cx = (xbar[:, st] + c[:, st]) @ s.C.T  # (L, nb, ng)
        lo = (p0.g_lo - cx).reshape(L, -1)
        hi = (p0.g_hi - cx).reshape(L, -1)
        return H, g, const, A_rows.reshape(L, -1, nvl), lo, hi, c, G

    def solve(self, problems: Problem | list[Problem]) -> QpResult | list[QpResult]:
        """One problem (an NMPC: one leaf) or one per leaf of the tree, in leaf order."""
        single = isinstance(problems, Problem)
        probs = [problems] if single else list(problems)
        tree = self.tree
        if len(probs) != tree.leaves:
            raise ValueError(f"{len(probs)} problems for a tree of {tree.leaves} leaves")
        nv = self.nv
        Hl, gl, cl, Al, lo, hi, c, G = self._leaves(probs)
        w = tree.probabilities
        if tree.leaves == 1:
            H, g, const, A = Hl[0], gl[0], float(cl[0]), Al[0]
        else:
            H = np.zeros((nv, nv))
            g = np.zeros(nv)
            A = np.zeros((Al.shape[0] * Al.shape[1], nv))
            rows = Al.shape[1]
            for li in range(tree.leaves):
                m = self._vmap[li]
                H[np.ix_(m, m)] += w[li] * Hl[li]
                g[m] += w[li] * gl[li]
                A[li * rows:(li + 1) * rows, m] = Al[li]
            const = float(w @ cl)
        p0 = probs[0]
        call = self.call
        call.arg("h")[:] = H.T.ravel()
        call.arg("g")[:] = g
        call.arg("a")[:] = A.T.ravel()  # column-major
        call.arg("lba")[:] = lo.ravel()
        call.arg("uba")[:] = hi.ravel()
        n_blocks = tree.n_var_blocks
        call.arg("lbx").reshape(n_blocks, -1)[:] = p0.u_lo
        call.arg("ubx").reshape(n_blocks, -1)[:] = p0.u_hi
        if not self._warm:
            call.arg("x0")[:] = np.clip(np.tile(p0.ubar[0], n_blocks), call.arg("lbx"),
                                        call.arg("ubx"))
        status, iters = _solve(call)
        if status != "ok" and self._warm:  # a stale active set can fail where a cold start
            call.arg("lam_x0")[:] = 0.0    # does not
            call.arg("lam_a0")[:] = 0.0
            status, iters = _solve(call)
        v = call.out("x").copy()
        if status == "ok":
            call.arg("x0")[:] = v
            call.arg("lam_x0")[:] = call.out("lam_x")
            call.arg("lam_a0")[:] = call.out("lam_a")
            self._warm = True
        cost = 0.5 * float(v @ H @ v) + float(g @ v) + const
        nu = self.shape.nu
        out = []
        for li, p in enumerate(probs):
            vl = v[self._vmap[li]]
            out.append(QpResult(p.xbar + c[li] + G[li] @ vl, self.T @ vl.reshape(self.nb, nu),
                                status, iters, cost))
        return out[0] if single else out


class Linearisation:
    """Every shooting interval of every leaf linearised in one call of ``fn`` (the prediction
    model's ``lin``, mapped over leaves x intervals, leaf-major, and compiled:
    ``(xi, u, d, h, eff) -> (xi_next, jac)``), through buffers bound to numpy arrays.
    ``eff`` (L, N, n_eff): each interval's surface effectiveness (its scenario's)."""

    def __init__(self, fn: ca.Function, dts: np.ndarray, eff: np.ndarray) -> None:
        L, N = eff.shape[:2]
        self._call = Buffered(fn)
        self._call.arg("h")[:] = np.tile(dts, L)
        self._call.arg("eff").reshape(eff.shape)[:] = eff
        self._xi = self._call.arg("xi").reshape(L, N, -1)
        self._u = self._call.arg("u").reshape(L, N, -1)
        self._d = self._call.arg("d").reshape(L, N, -1)
        nx, nu = self._xi.shape[2], self._u.shape[2]
        #: (L, N, nx) each interval's end state
        self.next = self._call.out("xi_next").reshape(L, N, nx)
        #: (L, N, nz, nx) its Jacobian d next / d(xi, u), column-major: transpose to [A B]
        self.jac = self._call.out("jac").reshape(L, N, nx + nu, nx)

    def __call__(self, xs: np.ndarray, us: np.ndarray, d: np.ndarray) -> None:
        """Linearise at the plan ``xs`` (L, N+1, nx), ``us`` (L, N, nu) with the disturbance
        ``d`` (L, N, nd); the results in :attr:`next` and :attr:`jac`."""
        self._xi[:] = xs[:, :-1]
        self._u[:] = us
        self._d[:] = d
        self._call()


class Rti:
    """Real-time iteration (Diehl): one QP (``qp``: :class:`CondensedQp` by DAQP, or
    :class:`StructuredQp` by HPIPM) at the linearisation of the last plan, shifted; with
    ``iters`` > 1, SQP until the inputs move less than ``tol`` (scaled by ``su``)."""

    def __init__(self, lin: Linearisation, qp: CondensedQp | StructuredQp, iters: int,
                 tol: float, su: np.ndarray) -> None:
        self.lin, self.qp, self.iters, self.tol, self.su = lin, qp, iters, tol, su

    def solve(self, p: StepProblem) -> Solution:
        t0 = time.perf_counter()
        t_lin = 0.0
        xs, us = p.xs, p.us
        leaves = len(xs)
        lin = self.lin
        for sqp in range(1, self.iters + 1):  # noqa: B007 - sqp is reported
            t1 = time.perf_counter()
            lin(xs, us, p.d)
            t_lin += time.perf_counter() - t1
            probs = [Problem(lin.jac[li].transpose(0, 2, 1), lin.next[li] - xs[li, 1:], xs[li],
                             us[li], p.M, p.W, p.goal, p.x0, p.u_lo, p.u_hi, p.g_lo, p.g_hi)
                     for li in range(leaves)]
            # a tree (the condensed QP only) is one QP of every leaf; a plain NMPC one leaf's
            results = self.qp.solve(probs) if leaves > 1 else [self.qp.solve(probs[0])]
            if results[0].status != "ok" or self.iters == 1:
                break
            moved = max(float(np.max(np.abs(r.u - us[li]) / self.su))
                        for li, r in enumerate(results))
            xs = np.stack([r.x for r in results])
            us = np.stack([r.u for r in results])
            if moved < self.tol:
                break
        t_qp = time.perf_counter() - t0 - t_lin
        res = results[0]
        return Solution(np.stack([r.x for r in results]), np.stack([r.u for r in results]),
                        res.status, res.iterations, res.cost, sqp, xs, us,
                        {"linearise": t_lin, "qp": t_qp})
