"""The NMPC's optimal control problem as one NLP, solved to convergence by IPOPT.

The baseline the real-time iteration is measured against (bench/bench_nmpc.py) and an option
of the controller (``solver = "ipopt"``): the same prediction model (multiple shooting, one
RK4 interval per node), the same least-squares cost, the same position and rate limits as
:mod:`controllers.rti`'s QP (:mod:`controllers.ocp`'s problem, the same call:
:class:`controllers.ocp.OcpSolver`), but every interval's input free (no move blocking) and the
nonlinear problem solved to IPOPT's tolerance each step, warm-started from the last plan.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from controllers.ocp import Solution, StepProblem
from core.prediction import N_XI, PredictionModel


class Nlp:
    """The OCP for fixed shapes, one leaf (no scenario tree): ``solve`` takes the same
    problem as an RTI step."""

    def __init__(self, pm: PredictionModel, dts: np.ndarray, nr: int, C: np.ndarray,
                 D: np.ndarray, options: dict | None = None) -> None:
        N = len(dts)
        nu = C.shape[1] if D is None else D.shape[1]
        self.N, self.nu = N, nu
        X = ca.MX.sym("X", N_XI, N + 1)
        Uv = ca.MX.sym("U", nu, N)
        nd = pm.nd
        # parameters: disturbance, residual rows M (nr x nz), weights (nr x N+1), goal (nr)
        nz = N_XI + nu
        P_d = ca.MX.sym("d", nd)
        P_M = ca.MX.sym("M", nr, nz)
        P_W = ca.MX.sym("W", nr, N + 1)
        P_g = ca.MX.sym("goal", nr)
        step = pm.step.map(N)
        Xn = step(X[:, :-1], Uv, ca.repmat(P_d, 1, N), ca.DM(dts).T, ca.DM.ones(3, N))
        gaps = Xn - X[:, 1:]
        Z = ca.vertcat(X[:, :-1], Uv)
        R = ca.mtimes(P_M, Z) - ca.repmat(P_g, 1, N)
        Rl = ca.mtimes(P_M[:, :N_XI], X[:, -1]) - P_g
        cost = 0.5 * (ca.sum1(ca.sum2(P_W[:, :N] * R * R)) + ca.sum1(P_W[:, N] * Rl * Rl))
        rates = ca.mtimes(ca.DM(C), X[:, :-1]) + ca.mtimes(ca.DM(D), Uv)
        w = ca.vertcat(ca.vec(X), ca.vec(Uv))
        p = ca.vertcat(P_d, ca.vec(P_M), ca.vec(P_W), P_g)
        g = ca.vertcat(ca.vec(gaps), ca.vec(rates))
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-6,
                "ipopt.max_iter": 200, "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-4, "ipopt.sb": "yes", **(options or {})}
        self.solver = ca.nlpsol("nmpc_ipopt", "ipopt", {"x": w, "p": p, "f": cost, "g": g},
                                opts)
        self.ng_gap = N_XI * N
        self.ng_rate = C.shape[0] * N
        self._lam_g = None
        self._lam_x = None

    def solve(self, p: StepProblem) -> Solution:
        """IPOPT from the warm start; the disturbance is the first interval's (it is held)."""
        t0 = time.perf_counter()
        N, nu = self.N, self.nu
        nx = N_XI
        w0 = np.r_[p.xs[0].ravel(), p.us[0].ravel()]  # column-major vec of (nx, N+1) = row-major
        lbx = np.full(w0.size, -np.inf)
        ubx = np.full(w0.size, np.inf)
        lbx[:nx] = ubx[:nx] = p.x0
        o = nx * (N + 1)
        lbx[o:] = np.tile(p.u_lo, N)
        ubx[o:] = np.tile(p.u_hi, N)
        lbg = np.r_[np.zeros(self.ng_gap), np.tile(p.g_lo, N)]
        ubg = np.r_[np.zeros(self.ng_gap), np.tile(p.g_hi, N)]
        # M, W column-major (W given (N+1, nr))
        par = np.r_[p.d[0, 0], p.M.T.ravel(), p.W.ravel(), p.goal[0]]
        args = {"x0": w0, "p": par, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if self._lam_g is not None:
            args.update(lam_g0=self._lam_g, lam_x0=self._lam_x)
        sol = self.solver(**args)
        st = self.solver.stats()
        ok = bool(st.get("success", False))
        if ok:
            self._lam_g = sol["lam_g"]
            self._lam_x = sol["lam_x"]
        wv = np.asarray(sol["x"]).ravel()
        x = wv[:o].reshape(N + 1, nx)
        u = wv[o:].reshape(N, nu)
        status = "ok" if ok else str(st.get("return_status", "failed"))
        return Solution(x[None], u[None], status, int(st.get("iter_count", -1)),
                        float(sol["f"]), 1, p.xs, p.us,
                        {"linearise": 0.0, "qp": time.perf_counter() - t0})
