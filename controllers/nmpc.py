"""Offset-free nonlinear MPC (dissertation chapter 5) by real-time iteration.

Every control step:

1. the estimate (``x_hat`` and the estimator's disturbance, :attr:`ControlInput.disturbance`)
   becomes the prediction model's initial state ``xi_0 = [z, surface positions]``
   (:mod:`core.prediction`, gravity form);
2. the offset-free target (:mod:`controllers.target`): the quasi-steady maneuver with which
   the *disturbed* model holds the references;
3. the last plan, shifted to the new time grid, is linearised at every node (one compiled
   call for all N intervals) and ONE QP is solved for the correction (:mod:`controllers.rti`:
   condensed and move-blocked by DAQP, the default, or sparse by HPIPM): Gauss-Newton on a
   least-squares tracking cost of the target, the actuators' position limits in force and
   rate limits as constraints;
4. the plan's first command is applied; a failed QP (or one over its time budget) falls back
   to the shifted previous plan, and says so in the log.

Cost (all residuals linear, so the Gauss-Newton Hessian is exact): per node, Bryson-weighted
deviations of alpha, beta, bank, p, q, r (and Vt, lightly) from the target, of the surface
commands from the target's, and of each surface's rate ``cmd - pos`` (what its actuator must
move: a move penalty that is local to the stage). Bank enters as ``g_y cos(phi_ref) - g_z
sin(phi_ref)`` (= ``cos(theta) sin(phi - phi_ref)``), blind to pitch and fading in the vertical
where bank is undefined. The last node's weights are ``terminal`` times the stage ones.

The reference is held over the horizon (the dissertation's ``R_ref``; no preview), so rise
times compare with the time-optimal bound's.

Scenario MPC (chapter 6, ``controllers.nmpc`` with ``scenarios`` > 1, registered as
``smpc``): the same controller over a scenario tree (:func:`controllers.rti.scenario_tree`):
each scenario a whole plan under its own surface effectiveness and aerodynamic error
(:data:`SCENARIO_SETS`), branching at the first ``robust_horizon`` input blocks, the expected
cost of eqs. 6.9-6.10 over them, one first move for all (non-anticipativity), every
constraint in every scenario; one linearisation call for all the tree's intervals and one QP.
The NMPC is the tree of one scenario.
"""

from __future__ import annotations

import time

import numpy as np

from aircraft import actuators
from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, N_G, N_U, N_X, G, S, U, to_gravity_form
from controllers import target as tgt
from controllers.fault_detect import FaultDetector
from controllers.nlp import Nlp
from controllers.nmpc_options import NmpcOptions
from controllers.rti import CondensedQp, Problem, Shape, StructuredQp, scenario_tree
from core.channels import CHANNELS
from core.codegen import Buffered, compiled
from core.interfaces import ControlInput, ControllerContext, Diagnostics
from core.prediction import N_XI, PredictionModel, build
from surrogates.export import outside_envelope

NZ = N_XI + N_U


#: Scales of the QP's variables (xi then u): deviations of about this size are O(1).
_SX = np.array([50.0, 0.2, 0.1, 1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 500.0, 20.0, 0.2, 0.2, 0.2])
_SU = np.array([0.5, 0.2, 0.2, 0.2])


def _rate_rows() -> tuple[np.ndarray, np.ndarray]:
    """Stage constraint rows ``lag (cmd - pos)``: C on xi, D on u."""
    C = np.zeros((actuators.N_ACT, N_XI))
    D = np.zeros((actuators.N_ACT, N_U))
    for i, s in enumerate(actuators.SURFACES):
        C[i, N_G + i] = -actuators.LAG_RAD_S[i]
        D[i, s] = actuators.LAG_RAD_S[i]
    return C, D


class Nmpc:
    """The controller (:class:`core.interfaces.Controller`)."""

    name = "nmpc"

    def __init__(self, opts: NmpcOptions, period_s: float, u_trim: np.ndarray,
                 vt_ref_fps: float, model: PredictionModel | None = None) -> None:
        self.o = opts
        self.period_s = float(period_s)
        self.u_trim = np.asarray(u_trim, float)
        self.vt_ref = float(vt_ref_fps)
        self.channels = opts.model_channels
        self._read = [self.channels.index(c) for c in opts.read]
        self._d = np.zeros(len(self.channels))
        self.model = model or build(opts.aero, tuple(CHANNELS[c] for c in self.channels),
                                    opts.integrator)
        N = opts.N
        self.dts = np.full(N, opts.dt_s)
        self.tau = np.r_[0.0, np.cumsum(self.dts)]
        scen = opts.scenario_list
        self.tree = scenario_tree([sc.probability for sc in scen], opts.robust_horizon,
                                  len(opts.blocks))
        L = self.leaves = self.tree.leaves
        # every interval of every leaf in one call: leaf-major (L, N)
        lin_map = self.model.lin.map(L * N)
        lin = compiled(_as_function(lin_map, f"nmpc_lin{L}x{N}_{opts.aero}_{opts.integrator}"))
        f = compiled(self.model.f)
        self.codegen = lin.mode
        self.codegen_note = lin.note
        self._lin = Buffered(lin.fn)
        self._lin.arg("h")[:] = np.tile(self.dts, L)
        self._lin_xi = self._lin.arg("xi").reshape(L, N, N_XI)
        self._lin_u = self._lin.arg("u").reshape(L, N, N_U)
        self._lin_d = self._lin.arg("d").reshape(L, N, -1)
        self._lin_next = self._lin.out("xi_next").reshape(L, N, N_XI)
        self._lin_jac = self._lin.out("jac").reshape(L, N, NZ, N_XI)  # col-major (N_XI, NZ)
        # each interval's scenario: the branch in force in its block, per leaf
        block_of = np.repeat(np.arange(len(opts.blocks)), opts.blocks) if opts.solver == \
            "daqp" else np.zeros(N, int)
        br = self.tree.branch[:, block_of]  # (L, N)
        self._lin.arg("eff").reshape(L, N, 3)[:] = np.array(
            [[scen[b].effectiveness for b in row] for row in br])
        dchan = self.channels
        self._d_offset = np.array([[[scen[b].disturbance.get(c, 0.0) for c in dchan]
                                    for b in row] for row in br])  # (L, N, nd)
        self._f = tgt.buffered_f(f.fn)
        self._weights()
        C, D = _rate_rows()
        shape = Shape(N, N_XI, N_U, C, D)
        so = dict(opts.solver_options)
        if opts.solver == "daqp":
            self.qp = CondensedQp(shape, opts.blocks, so, self.tree)
        elif opts.solver == "hpipm":
            self.qp = StructuredQp(shape, _SX, _SU, so)
        else:
            self._nlp = Nlp(self.model, self.dts, len(self._W[0]), C, D, so)
        self.detector = (FaultDetector(opts.fd_options, period_s)
                         if opts.limits == "detected" else None)
        self.nominal = SurfaceLimits()
        self.reset()

    # ------------------------------------------------------------------ set-up
    #: The residual rows: states (on xi), then inputs and rates (on u and xi).
    STATE_ROWS = (G.ALPHA, G.BETA, G.GY, G.P, G.Q, G.R, G.VT)  # g_y's row: bank (set per step)

    def _weights(self) -> None:
        o = self.o
        # rows: alpha, beta, bank, p, q, r, vt; three surface commands, throttle; three rates
        # (cmd - pos)
        w = [1 / (o.alpha_deg * DEG), 1 / (o.beta_deg * DEG), 1 / (o.phi_deg * DEG),
             1 / (o.p_dps * DEG), 1 / (o.q_dps * DEG), 1 / (o.r_dps * DEG), 1 / o.vt_fps]
        w += [1 / (o.surface_deg * DEG)] * 3 + [1 / o.throttle]
        w += [1 / (o.rate_dps * DEG / actuators.LAG_RAD_S[i]) for i in range(actuators.N_ACT)]
        ns = len(self.STATE_ROWS)
        w2 = np.square(np.array(w))
        self._W = np.tile(w2, (o.N + 1, 1))
        self._W[-1, :ns] *= o.terminal
        self._W[-1, ns:] = 0.0  # the last node has no input
        M = np.zeros((len(w), NZ))
        for row, col in enumerate(self.STATE_ROWS):
            M[row, col] = 1.0
        for i, s in enumerate(actuators.SURFACES):
            M[ns + i, N_XI + s] = 1.0
            M[ns + 4 + i, N_XI + s] = 1.0
            M[ns + 4 + i, N_G + i] = -1.0
        M[ns + 3, N_XI + U.THROTTLE] = 1.0
        self._M = M

    def reset(self) -> None:
        self.w: np.ndarray | None = None  # the plan per leaf: (L, N+1, N_XI) states,
        self.u_plan: np.ndarray | None = None  # (L, N, N_U) inputs
        self.target: tgt.Target | None = None
        self._pos = None
        self._lim_prev: SurfaceLimits | None = None
        self._outside: tuple[str, ...] = ()  # the envelope's arguments the state is outside
        if self.detector is not None:
            self.detector.reset()

    # ------------------------------------------------------------------ one step
    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        t0 = time.perf_counter()
        o = self.o
        events: list[tuple[str, str]] = []
        extra: dict[str, float] = {}
        limits = inp.limits if o.limits == "reported" and inp.limits is not None else self.nominal
        if self.detector is not None:
            limits, ev, ex = self.detector.update(inp, limits)
            events += ev
            extra.update(ex)
        limits = self._lead_moving_limits(limits)
        xi0 = self._initial_state(inp)
        events += self._envelope_events(inp, xi0)
        d = self._disturbance(inp)
        ref = inp.ref
        alpha_r = float(ref.get("alpha", inp.x_hat[S.ALPHA]))
        beta_r = float(ref.get("beta", 0.0))
        phi_r = float(ref.get("phi", 0.0))
        lo_s, hi_s = tgt.surface_limits(limits.lower, limits.upper)
        self.target = tgt.solve(self._f, xi0[:N_G], float(inp.u_prev[U.THROTTLE]), d,
                                alpha_r, beta_r, phi_r, lo_s, hi_s, self.target,
                                iters=o.target_iters,
                                vt_rate=(self.vt_ref - xi0[G.VT]) / o.speed_tau_s)
        tg = self.target
        # --- warm start: the last plan on the new grid
        xs, us = self._shifted(xi0, inp.u_prev)
        W, goal = self._cost(tg, phi_r)
        u_lo, u_hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
        # A limit in force can jump away from where its surface is (a surface stuck elsewhere):
        # the plant then moves it at its rate limit, the command clipped; widen the rate rows
        # just enough that the QP stays feasible rather than fail on it
        pos0 = xi0[N_G:]
        need = actuators.LAG_RAD_S * (np.clip(pos0, lo_s, hi_s) - pos0)
        rate_lo = np.minimum(-actuators.RATE_RAD_S, need)
        rate_hi = np.maximum(actuators.RATE_RAD_S, need)
        t_lin = 0.0
        t_qp0 = time.perf_counter()
        if o.solver == "ipopt":
            r0 = self._nlp.solve(xs[0], us[0], xi0, d, self._M, W, goal, u_lo, u_hi, rate_lo,
                                 rate_hi)
            results, sqp = [r0], 1
        else:  # real-time iteration; more than one iteration is SQP towards convergence
            for sqp in range(1, o.sqp_iters + 1):  # noqa: B007 - sqp is reported
                t1 = time.perf_counter()
                self._lin_xi[:] = xs[:, :-1]
                self._lin_u[:] = us
                self._lin_d[:] = d + self._d_offset
                self._lin()
                t_lin += time.perf_counter() - t1
                probs = [Problem(self._lin_jac[li].transpose(0, 2, 1),
                                 self._lin_next[li] - xs[li, 1:], xs[li], us[li], self._M, W,
                                 goal, xi0, u_lo, u_hi, rate_lo, rate_hi)
                         for li in range(self.leaves)]
                results = (self.qp.solve(probs) if self.leaves > 1
                           else [self.qp.solve(probs[0])])
                if results[0].status != "ok" or o.sqp_iters == 1:
                    break
                moved = max(float(np.max(np.abs(r.u - us[li]) / _SU))
                            for li, r in enumerate(results))
                xs = np.stack([r.x for r in results])
                us = np.stack([r.u for r in results])
                if moved < o.sqp_tol:
                    break
        t_qp = time.perf_counter() - t_qp0 - t_lin
        t_end = time.perf_counter()
        res = results[0]
        status = res.status
        if status == "ok" and all(np.all(np.isfinite(r.u)) for r in results):
            x_new = np.stack([r.x for r in results])
            u_new = np.stack([r.u for r in results])
        else:
            x_new, u_new = xs, us
            status = "fallback"
            events.append(("solver_fallback", f"{o.solver} returned {res.status} at t = "
                           f"{inp.t_s:.3f} s; previous plan shifted"))
        if o.budget_s is not None and t_end - t0 > o.budget_s and status == "ok":
            x_new, u_new, status = xs, us, "over_budget"
            events.append(("solver_fallback", f"step took {1e3 * (t_end - t0):.2f} ms > "
                           f"budget {1e3 * o.budget_s:.2f} ms at t = {inp.t_s:.3f} s; previous "
                           "plan shifted"))
        self.w, self.u_plan = x_new, u_new
        u = np.clip(u_new[0, 0], limits.lower, limits.upper)
        extra.update({
            "sqp_iterations": float(sqp),
            "target_alpha_deg": tg.z[G.ALPHA] / DEG, "target_q_dps": tg.z[G.Q] / DEG,
            "target_elevator_deg": tg.pos[0] / DEG, "target_residual": tg.residual,
            **{f"d_{n}": float(v) for n, v in zip(self.channels, d, strict=True)},
        })
        if self.leaves > 1:  # non-anticipativity: one first move for every scenario
            extra["first_move_spread"] = float(np.max(np.ptp(u_new[:, 0], axis=0)))
        return u, Diagnostics(timing_s={"solve": time.perf_counter() - t0, "linearise": t_lin,
                                        "qp": t_qp},
                              iterations=res.iterations if res.iterations >= 0 else sqp,
                              status=status, cost=res.cost,
                              events=events, extra=extra)

    # ------------------------------------------------------------------ pieces
    def _lead_moving_limits(self, limits: SurfaceLimits) -> SurfaceLimits:
        """A limit that moves (a stall load) is followed by the surface one lag behind its
        command: a command on a lower limit rising at ``v`` leaves the surface ``v / lag``
        below it. Keep the commands that far inside a moving limit (its rate from the last
        step), so the surface stays inside the limit in force."""
        prev, self._lim_prev = self._lim_prev, limits
        if prev is None:
            return limits
        idx = list(actuators.SURFACES)
        rate_lo = (limits.lower[idx] - prev.lower[idx]) / self.period_s
        rate_hi = (limits.upper[idx] - prev.upper[idx]) / self.period_s
        if not (np.any(rate_lo > 0) or np.any(rate_hi < 0)):
            return limits
        out = limits.copy()
        # a limit that jumps (a detector's reconfiguration) is not followed either way: the lead
        # is at most the lag of a surface moving at its rate limit
        cap = actuators.RATE_RAD_S / actuators.LAG_RAD_S
        lead_lo = np.minimum(np.maximum(rate_lo, 0.0) / actuators.LAG_RAD_S, cap)
        lead_hi = np.maximum(np.minimum(rate_hi, 0.0) / actuators.LAG_RAD_S, -cap)
        lo = out.lower[idx] + lead_lo
        hi = out.upper[idx] + lead_hi
        mid = 0.5 * (limits.lower[idx] + limits.upper[idx])
        out.lower[idx] = np.minimum(lo, np.maximum(mid, limits.lower[idx]))
        out.upper[idx] = np.maximum(hi, np.minimum(mid, limits.upper[idx]))
        return out

    def _initial_state(self, inp: ControlInput) -> np.ndarray:
        """xi_0: the estimate in gravity form and the surfaces, sensed or modelled."""
        cmd = np.asarray(inp.u_prev)[list(actuators.SURFACES)]
        if self._pos is None:
            self._pos = cmd.copy()
        else:
            a, b = actuators.lag_discrete(self.period_s)
            self._pos = a * self._pos + b * cmd
        sensed = np.asarray(inp.surfaces)[list(actuators.SURFACES)]
        pos = np.where(np.isfinite(sensed), sensed, self._pos)
        self._pos = pos
        return np.concatenate((to_gravity_form(inp.x_hat), pos))

    def _envelope_events(self, inp: ControlInput, xi0: np.ndarray) -> list[tuple[str, str]]:
        """An event when the state leaves the NN surrogate's envelope, and one when it returns:
        outside it the networks hold their edge values while JSBSim's tables clamp theirs, so
        the model is no longer trained there (tables need no check: the same clamp as JSBSim)."""
        if self.o.aero != "nn":
            return []
        surfaces = np.zeros(N_U)
        # a surface cannot pass its stop (the tables' end too): beyond it is sensor noise
        surfaces[list(actuators.SURFACES)] = np.clip(xi0[N_G:], -actuators.STOP_RAD,
                                                     actuators.STOP_RAD)
        out = outside_envelope(inp.x_hat, surfaces)
        names = tuple(e.argument for e in out)
        if names == self._outside:
            return []
        self._outside = names
        if not out:
            return [("envelope_returned", f"back inside the NN surrogate's envelope at t = "
                     f"{inp.t_s:.3f} s")]
        what = "; ".join(f"{e.argument} = {e.value:.4g} outside [{e.allowed[0]:.4g}, "
                         f"{e.allowed[1]:.4g}]" for e in out)
        return [("envelope_left", f"outside the NN surrogate's envelope at t = {inp.t_s:.3f} s: "
                 f"{what}")]

    def _disturbance(self, inp: ControlInput) -> np.ndarray:
        """The model's disturbance: the estimate in the channels read, zero in the rest."""
        d = self._d.copy()
        if self._read:
            d[self._read] = inp.disturbance.pick(self.o.read)
        return d

    def _shifted(self, xi0: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every leaf's last plan moved one control period on (states interpolated, inputs
        held), or a roll-out of the held command for the first step: (L, N+1, N_XI) and
        (L, N, N_U)."""
        N, L = self.o.N, self.leaves
        if self.w is None:
            xs = np.empty((N + 1, N_XI))
            us = np.tile(np.asarray(u_prev, float), (N, 1))
            xs[0] = xi0
            step = self.model.step
            for k in range(N):
                xs[k + 1] = np.asarray(step(xs[k], us[k], np.zeros(self.model.nd),
                                            self.dts[k], np.ones(3))).ravel()
            return np.repeat(xs[None], L, 0), np.repeat(us[None], L, 0)
        t = self.tau + self.period_s
        k = np.minimum(np.searchsorted(self.tau, t, side="right") - 1, N - 1)
        frac = np.clip((t - self.tau[k]) / self.dts[k], 0.0, 1.0)[None, :, None]
        xs = self.w[:, k] + frac * (self.w[:, k + 1] - self.w[:, k])  # linear interpolation
        us = self.u_plan[:, k[:-1]]
        xs[:, 0] = xi0
        return xs, us

    def _cost(self, tg: tgt.Target, phi_r: float) -> tuple[np.ndarray, np.ndarray]:
        """Residual weights per node and goals: the target, held over the horizon. Bank is
        ``g_y cos(phi_ref) - g_z sin(phi_ref)`` (= ``cos(theta) sin(phi - phi_ref)``): linear in
        the state, blind to pitch (a pull-up changes g_z, not this), fading in the vertical
        where bank loses its meaning. (It is as happy upside down; the maneuvers here never
        ask for more than a 90 deg change of bank.)"""
        N = self.o.N
        self._M[2, G.GY], self._M[2, G.GZ] = np.cos(phi_r), -np.sin(phi_r)
        z, pos = tg.z, tg.pos
        goal = np.array([z[G.ALPHA], z[G.BETA], 0.0, z[G.P], z[G.Q], z[G.R], self.vt_ref,
                         pos[0], pos[1], pos[2], tg.throttle, 0.0, 0.0, 0.0])
        return self._W, np.broadcast_to(goal, (N + 1, goal.size))


def _as_function(mapped, name: str):
    import casadi as ca

    ins = mapped.mx_in()
    return ca.Function(name, ins, mapped.call(ins), ["xi", "u", "d", "h", "eff"],
                       ["xi_next", "jac"])


def make(ctx: ControllerContext) -> Nmpc:
    """Factory: the NMPC for the context's plant (the 6-DOF F-16 only); the scenario MPC when
    its options name scenarios (``smpc``: three unless they name others; ``-fd``: the surface
    limits from the chapter-3 fault detector rather than as the actuators report them)."""
    opts = NmpcOptions.of(ctx.options)
    vt_ref = ctx.trim.x[S.VT]
    if hasattr(ctx.schedule, "signals") and "vt" in ctx.schedule.signals:
        vt_ref = float(ctx.schedule.value("vt", 0.0))
    assert N_X == 11
    c = Nmpc(opts, ctx.period_s, ctx.trim.u, vt_ref)
    c.name = ("smpc" if len(opts.scenario_list) > 1 else "nmpc") + (
        "-fd" if opts.limits == "detected" else "")
    return c
