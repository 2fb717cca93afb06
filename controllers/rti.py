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

This module knows nothing of aircraft: shapes, matrices and bounds come from the controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from controllers.codegen import Buffered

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


class CondensedQp:
    """The QP with the states eliminated and the inputs held over ``blocks`` of intervals,
    solved by DAQP (dense dual active set), warm-started from the last solution."""

    def __init__(self, shape: Shape, blocks: tuple[int, ...], options: dict | None = None
                 ) -> None:
        self.shape = s = shape
        self.T = block_matrix(blocks, s.N)
        self.starts = np.r_[0, np.cumsum(blocks)[:-1]].astype(int)
        self.block_of = np.argmax(self.T, axis=1)
        self.nb = len(blocks)
        self.nv = nv = self.nb * s.nu
        ng = self.nb * s.ng
        opts = {"error_on_fail": False, **(options or {})}
        self.call = _wrapped(ca.conic("rti_daqp", "daqp", {"h": ca.Sparsity.dense(nv, nv),
                                                          "a": ca.Sparsity.dense(ng, nv)},
                                      opts))
        self._warm = False

    def solve(self, p: Problem) -> QpResult:
        s = self.shape
        N, nx, nu = s.N, s.nx, s.nu
        nv = self.nv
        # dx_k = c_k + G_k v (v: absolute block inputs), from dx_0 = x0 - xbar_0
        c = np.empty((N + 1, nx))
        G = np.zeros((N + 1, nx, nv))
        c[0] = p.x0 - p.xbar[0]
        for k in range(N):
            A, B = p.jac[k, :, :nx], p.jac[k, :, nx:]
            c[k + 1] = A @ c[k] - B @ p.ubar[k] + p.gaps[k]
            G[k + 1] = A @ G[k]
            b = self.block_of[k] * nu
            G[k + 1][:, b:b + nu] += B
        # residuals r_k = e_k + E_k v
        Mx, Mu = p.M[:, :nx], p.M[:, nx:]
        e = (p.xbar + c) @ Mx.T - p.goal  # (N+1, nr)
        E = Mx @ G  # (N+1, nr, nv)
        for k in range(N):
            b = self.block_of[k] * nu
            E[k][:, b:b + nu] += Mu
        W = p.W
        Ew = E * W[:, :, None]
        Er = E.reshape(-1, nv)
        H = Ew.reshape(-1, nv).T @ Er
        g = np.einsum("kr,krv->v", e * W, E)
        # rate rows at block starts: C x_kb + D u_kb
        st = self.starts
        Arow = np.einsum("gx,kxv->kgv", s.C, G[st])
        for i in range(self.nb):
            Arow[i][:, i * nu:(i + 1) * nu] += s.D
        cx = (p.xbar[st] + c[st]) @ s.C.T  # (nb, ng)
        call = self.call
        call.arg("h")[:] = H.T.ravel()
        call.arg("g")[:] = g
        call.arg("a")[:] = Arow.reshape(-1, nv).T.ravel()  # column-major
        call.arg("lba")[:] = (p.g_lo[None, :] - cx).ravel()
        call.arg("uba")[:] = (p.g_hi[None, :] - cx).ravel()
        call.arg("lbx")[:] = np.tile(p.u_lo, self.nb)
        call.arg("ubx")[:] = np.tile(p.u_hi, self.nb)
        if not self._warm:
            call.arg("x0")[:] = np.clip(np.tile(p.ubar[0], self.nb), call.arg("lbx"),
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
        x = p.xbar + c + G @ v
        u = (self.T @ v.reshape(self.nb, nu))
        cost = 0.5 * float(v @ H @ v) + float(g @ v) + 0.5 * float(np.sum(e * e * W))
        return QpResult(x, u, status, iters, cost)
