"""Offset-free nonlinear MPC (dissertation chapter 5) by real-time iteration.

Every control step (:meth:`Nmpc.step`):

1. the estimate (``x_hat`` and the estimator's disturbance, :attr:`ControlInput.disturbance`)
   becomes the prediction model's initial state ``xi_0 = [z, surface positions]``
   (:mod:`core.prediction`, gravity form), in the limits the NMPC holds;
2. the offset-free target (:mod:`controllers.target`): the quasi-steady maneuver with which
   the *disturbed* model holds the references;
3. the optimal control problem (:mod:`controllers.ocp`: the target's least-squares tracking
   cost, the actuators' position limits in force and rate limits) is solved from the last
   plan, shifted to the new time grid, by the solver the options name: one real-time
   iteration, the plan linearised at every node in one compiled call and ONE QP for the
   correction (:mod:`controllers.rti`: condensed and move-blocked by DAQP, the default, or
   sparse by HPIPM), or the whole NLP by IPOPT (:mod:`controllers.nlp`);
4. the plan's first command is applied; a failed solve (or one over its time budget) falls
   back to the shifted previous plan, and says so in the log.

The reference is held over the horizon (the dissertation's ``R_ref``; no preview), so rise
times compare with the time-optimal bound's.

Scenario MPC (chapter 6, ``controllers.nmpc`` with ``scenarios`` > 1, registered as
``smpc``): the same controller over a scenario tree (:func:`controllers.rti.scenario_tree`):
each scenario a whole plan under its own surface effectiveness and aerodynamic error
(:data:`controllers.nmpc_options.SCENARIO_SETS`), branching at the first ``robust_horizon``
input blocks, the expected cost of eqs. 6.9-6.10 over them, one first move for all
(non-anticipativity), every constraint in every scenario; one linearisation call for all the
tree's intervals and one QP. The NMPC is the tree of one scenario.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from aircraft import actuators
from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, N_G, N_U, N_X, G, S, U, to_gravity_form
from controllers import target as tgt
from controllers.fault_detect import FaultDetector
from controllers.nlp import Nlp
from controllers.nmpc_options import NmpcOptions
from controllers.ocp import SU, SX, Ocp, OcpSolver, Solution, StepProblem
from controllers.rti import CondensedQp, Linearisation, Rti, Shape, StructuredQp, scenario_tree
from core.channels import CHANNELS
from core.codegen import compiled
from core.interfaces import ControlInput, ControllerContext, Diagnostics
from core.prediction import N_XI, PredictionModel, build
from surrogates.export import outside_envelope


class Nmpc:
    """The controller (:class:`core.interfaces.Controller`)."""

    name = "nmpc"

    def __init__(self, opts: NmpcOptions, period_s: float, u_trim: np.ndarray,
                 vt_ref_fps: float, model: PredictionModel | None = None) -> None:
        self.o = opts
        self.period_s = float(period_s)
        self.u_trim = np.asarray(u_trim, float)
        self.vt_ref = float(vt_ref_fps)
        #: the model's disturbance channels, and where those read from the estimator go
        self.channels = opts.model_channels
        self._read = [self.channels.index(c) for c in opts.read]
        self._d = np.zeros(len(self.channels))
        self.model = model or build(opts.aero, tuple(CHANNELS[c] for c in self.channels),
                                    opts.integrator)
        self.ocp = Ocp.of(opts)
        N = opts.N
        self.dts = self.ocp.dts
        self.tau = np.r_[0.0, np.cumsum(self.dts)]
        scen = opts.scenario_list
        self.tree = scenario_tree([sc.probability for sc in scen], opts.robust_horizon,
                                  len(opts.blocks))
        self.leaves = self.tree.leaves
        # each interval's scenario: the branch in force in its block, per leaf (L, N)
        block_of = np.repeat(np.arange(len(opts.blocks)), opts.blocks) if opts.solver == \
            "daqp" else np.zeros(N, int)
        br = self.tree.branch[:, block_of]
        eff = np.array([[scen[b].effectiveness for b in row] for row in br])
        self._d_offset = np.array([[[scen[b].disturbance.get(c, 0.0) for c in self.channels]
                                    for b in row] for row in br])  # (L, N, nd)
        self._f = tgt.buffered_f(compiled(self.model.f).fn)
        self.solver, self.codegen, self.codegen_note = self._solver(eff)
        self.detector = (FaultDetector(opts.fd_options, period_s)
                         if opts.limits == "detected" else None)
        self.nominal = SurfaceLimits()
        self.reset()

    def _solver(self, eff: np.ndarray) -> tuple[OcpSolver, str, str]:
        """The options' solver of the problem: RTI over the condensed or the sparse QP, every
        interval of every leaf (surface effectiveness ``eff``, (L, N, 3)) linearised in one
        compiled call; or the NLP. With how the linearisation runs (compiled C or CasADi's
        VM, and why)."""
        o, ocp = self.o, self.ocp
        so = dict(o.solver_options)
        if o.solver == "ipopt":
            return Nlp(self.model, self.dts, len(ocp.W[0]), ocp.C, ocp.D, so), "none", ""
        N, L = o.N, self.leaves
        lin = compiled(_as_function(self.model.lin.map(L * N),
                                    f"nmpc_lin{L}x{N}_{o.aero}_{o.integrator}"))
        shape = Shape(N, N_XI, N_U, ocp.C, ocp.D)
        qp = (CondensedQp(shape, o.blocks, so, self.tree) if o.solver == "daqp"
              else StructuredQp(shape, SX, SU, so))
        rti = Rti(Linearisation(lin.fn, self.dts, eff), qp, o.sqp_iters, o.sqp_tol, SU)
        return rti, lin.mode, lin.note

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
        events: list[tuple[str, str]] = []
        extra: dict[str, float] = {}
        # 1. the estimate as the model's initial state, in the limits held
        limits = self._limits(inp, events, extra)
        xi0 = self._initial_state(inp)
        events += self._envelope_events(inp, xi0)
        d = self._disturbance(inp)
        # 2. the offset-free target
        phi_r = float(inp.ref.get("phi", 0.0))
        lo_s, hi_s = tgt.surface_limits(limits.lower, limits.upper)
        tg = self._target(inp, xi0, d, phi_r, lo_s, hi_s)
        # 3. the problem solved from the last plan on the new time grid
        xs, us = self._shifted(xi0, inp.u_prev)
        W, goal = self.ocp.cost(tg.z, tg.pos, tg.throttle, phi_r, self.vt_ref)
        sol = self.solver.solve(StepProblem(xi0, xs, us, d + self._d_offset, self.ocp.M, W,
                                            goal, *self.ocp.bounds(limits, lo_s, hi_s,
                                                                   xi0[N_G:])))
        t_end = time.perf_counter()
        # 4. its first command, or the last plan shifted when it failed or was late
        status = self._keep(sol, inp.t_s, t_end - t0, events)
        u = np.clip(self.u_plan[0, 0], limits.lower, limits.upper)
        extra.update({
            "sqp_iterations": float(sol.sqp_iterations),
            "target_alpha_deg": tg.z[G.ALPHA] / DEG, "target_q_dps": tg.z[G.Q] / DEG,
            "target_elevator_deg": tg.pos[0] / DEG, "target_residual": tg.residual,
            **{f"d_{n}": float(v) for n, v in zip(self.channels, d, strict=True)},
        })
        if self.leaves > 1:  # non-anticipativity: one first move for every scenario
            extra["first_move_spread"] = float(np.max(np.ptp(self.u_plan[:, 0], axis=0)))
        return u, Diagnostics(
            iterations=sol.iterations if sol.iterations >= 0 else sol.sqp_iterations,
            status=status, cost=sol.cost, events=events, extra=extra,
            timing_s={"solve": time.perf_counter() - t0, **sol.timing_s})

    # ------------------------------------------------------------------ its parts
    def _limits(self, inp: ControlInput, events: list[tuple[str, str]],
                extra: dict[str, float]) -> SurfaceLimits:
        """The limits held: as reported, nominal, or the fault detector's; led where they
        move (:meth:`_lead_moving_limits`)."""
        o = self.o
        limits = inp.limits if o.limits == "reported" and inp.limits is not None else self.nominal
        if self.detector is not None:
            limits, ev, ex = self.detector.update(inp, limits)
            events += ev
            extra.update(ex)
        return self._lead_moving_limits(limits)

    def _target(self, inp: ControlInput, xi0: np.ndarray, d: np.ndarray, phi_r: float,
                lo_s: np.ndarray, hi_s: np.ndarray) -> tgt.Target:
        """Eqs. 5.26-5.28 from the last target, and the throttle that recovers the speed."""
        o, ref = self.o, inp.ref
        alpha_r = float(ref.get("alpha", inp.x_hat[S.ALPHA]))
        beta_r = float(ref.get("beta", 0.0))
        self.target = tgt.solve(self._f, xi0[:N_G], float(inp.u_prev[U.THROTTLE]), d,
                                alpha_r, beta_r, phi_r, lo_s, hi_s, self.target,
                                iters=o.target_iters,
                                vt_rate=(self.vt_ref - xi0[G.VT]) / o.speed_tau_s)
        return self.target

    def _keep(self, sol: Solution, t_s: float, step_s: float,
              events: list[tuple[str, str]]) -> str:
        """Keep the solver's plan, or fall back to the one it started from (the last plan,
        shifted) when it failed or the step took longer than the budget; the step's status."""
        o = self.o
        status = "ok"
        plan = (sol.xs, sol.us)
        if not sol.solved:
            plan, status = (sol.x_start, sol.u_start), "fallback"
            events.append(("solver_fallback", f"{o.solver} returned {sol.status} at t = "
                           f"{t_s:.3f} s; previous plan shifted"))
        if o.budget_s is not None and step_s > o.budget_s and status == "ok":
            plan, status = (sol.x_start, sol.u_start), "over_budget"
            events.append(("solver_fallback", f"step took {1e3 * step_s:.2f} ms > budget "
                           f"{1e3 * o.budget_s:.2f} ms at t = {t_s:.3f} s; previous plan "
                           "shifted"))
        self.w, self.u_plan = plan
        return status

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


def _as_function(mapped: ca.Function, name: str) -> ca.Function:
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
