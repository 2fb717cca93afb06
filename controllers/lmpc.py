"""Linear MPC with integral action (dissertation sections 1.5.1, 3.3) as a controller.

:class:`LmpcController` is a design model (:mod:`controllers.designs`, picked by the plant's
airframe) plus the QP engine (:mod:`controllers.qp`), optionally with the fault detector of
section 3.4 (:mod:`controllers.fault_detect`). The registry names it twice, ``lmpc`` and
``lmpc-fd``: one factory, :func:`make`; the second's options hold the detector's.
"""

from __future__ import annotations

import time

import numpy as np

from aircraft import linear_models as lm
from aircraft.plant import SurfaceLimits, Trim
from aircraft.states import DEG, S
from controllers.designs import DesignModel, design_for
from controllers.fault_detect import FdOptions
from controllers.options import LmpcFdOptions, LmpcOptions
from controllers.qp import LinearMpc, MpcSolution, ScheduledMpc
from core.interfaces import ControlInput, ControllerContext, Diagnostics


class LmpcController:
    """Linear MPC as a :class:`core.interfaces.Controller`.

    Every step: the model state from the estimate (actuator positions from the sensed
    surfaces, else from the controller's own actuator model), the integrator-augmented state
    ``[x - x_prev; y]``, the output references, the limits in force (nominal, or the fault
    detector's reconfigured ones), one QP, the first move. Inputs the model does not drive
    (aileron, rudder on the longitudinal models) are held at trim. ``last`` is the step's
    :class:`MpcSolution` (None before the first step).
    """

    def __init__(self, design: DesignModel, period_s: float, opts: LmpcOptions,
                 u_trim: np.ndarray, schedule=None, detector=None,
                 nominal_limits: SurfaceLimits | None = None, name: str = "lmpc",
                 model_schedule: list[tuple[float, float, np.ndarray, np.ndarray]] | None = None,
                 ) -> None:
        """``model_schedule``: optional (alpha rad, vt ft/s, A, B) operating points, A and B
        continuous in the design's units; the MPC then predicts with the one nearest the
        measured (alpha, vt) (:class:`ScheduledMpc`); the design's own model is its first."""
        self.name = name
        self.design = design
        self.period_s = float(period_s)
        self.opts = opts
        self.schedule = schedule
        self.detector = detector
        self.nominal = nominal_limits or SurfaceLimits()
        self.u_trim = np.array(u_trim, float)
        Ad, Bd = lm.discretize(design.A, design.B, self.period_s)
        self.Ad, self.Bd = Ad, Bd
        p = design.C.shape[0]
        if len(opts.q) != p or len(opts.r) != design.B.shape[1]:
            raise ValueError(f"weights q has {len(opts.q)} entries, r {len(opts.r)}; the "
                             f"{type(design).__name__} needs q: {p} ({', '.join(design.outputs)})"
                             f", r: {design.B.shape[1]}")
        soft = tuple(i for i, _ in enumerate(design.outputs)
                     if np.isfinite(design.limits_from(self.nominal, period_s).y_min[i])
                     or np.isfinite(design.limits_from(self.nominal, period_s).y_max[i]))
        def mpc_for(Ad: np.ndarray, Bd: np.ndarray) -> LinearMpc:
            return LinearMpc(Ad, Bd, design.C, opts.P, opts.N, np.array(opts.q),
                             np.array(opts.r), soft_outputs=soft,
                             slack_weights=opts.slack_weights, osqp_settings=opts.osqp,
                             solver=opts.solver)

        self.mpc: LinearMpc | ScheduledMpc = mpc_for(Ad, Bd)
        if model_schedule:
            mpcs = [self.mpc] + [mpc_for(*lm.discretize(A, B, self.period_s))
                                 for _, _, A, B in model_schedule]
            trim_x = design.trim.x
            self.mpc = ScheduledMpc(
                np.r_[trim_x[S.ALPHA], [a for a, _, _, _ in model_schedule]],
                np.r_[trim_x[S.VT], [v for _, v, _, _ in model_schedule]], mpcs)
        self._z_prev: np.ndarray | None = None
        self.last: MpcSolution | None = None
        self._act: np.ndarray | None = None  # actuator model state (design units)
        self._act_decay = np.exp(-design.actuator_lags * self.period_s)

    def reset(self) -> None:
        self._z_prev = None
        self.last = None
        self._act = None
        if self.detector is not None:
            self.detector.reset()

    def _references(self, inp: ControlInput) -> np.ndarray:
        P, p = self.opts.P, self.design.C.shape[0]
        R = np.zeros((P, p))
        for sig, j in self.design.tracked.items():
            if self.opts.preview and self.schedule is not None:
                ts = inp.t_s + self.period_s * np.arange(1, P + 1)
                vals = np.asarray(self.schedule.value(sig, ts), float)
            else:
                vals = np.full(P, inp.ref.get(sig, np.nan))
            if not np.all(np.isfinite(vals)):
                raise ValueError(f"reference for {sig!r} is missing at t = {inp.t_s:.3f} s")
            R[:, j] = [self.design.output_ref(sig, v) for v in vals]
        return R

    def step(self, inp: ControlInput, T: np.ndarray | None = None,
             shift_warm_start: bool = False) -> tuple[np.ndarray, Diagnostics]:
        """One control step. ``T``: this step's blocking matrix (N, M), None = unblocked;
        ``shift_warm_start``: start the QP from the last step's plan shifted by one step
        (:meth:`LinearMpc.solve`'s ``warm``), not from T's own last solution."""
        t0 = time.perf_counter()
        d = self.design
        u_prev_d = d.to_design_input(inp.u_prev)
        # actuator positions: sensed if available, else the controller's own lag model
        meas_act = d.measured_actuators(inp.surfaces)
        if self._act is None:
            self._act = np.where(np.isfinite(meas_act), meas_act, u_prev_d)
        else:
            self._act = self._act_decay * self._act + (1 - self._act_decay) * u_prev_d
        act = np.where(np.isfinite(meas_act), meas_act, self._act)
        z = d.model_state(inp, act)
        if self._z_prev is None:
            self._z_prev = z
        x_a = np.concatenate([z - self._z_prev, d.C @ z])
        self._z_prev = z
        events: list[tuple[str, str]] = []
        extra: dict[str, float] = {}
        limits = self.nominal
        if self.detector is not None:
            limits, ev, ex = self.detector.update(inp, self.nominal)
            events += ev
            extra.update(ex)
        mlim = d.limits_from(limits, self.period_s)
        R = self._references(inp)
        select = getattr(self.mpc, "select", None)
        if select is not None:  # a scheduled prediction model: the point nearest the state
            a_meas = float(inp.x_hat[S.ALPHA])
            a_ref = float(inp.ref.get("alpha", a_meas))
            a_sched = {"measured": a_meas, "reference": a_ref,
                       "mean": 0.5 * (a_meas + a_ref)}[self.opts.sched_alpha]
            extra["sched_point"] = float(select(a_sched, float(inp.x_hat[S.VT])))
            extra["sched_alpha_deg"] = float(self.mpc.alphas[int(extra["sched_point"])] / DEG)
        sol = self.mpc.solve(x_a, R, u_prev_d, mlim, T,
                             warm=self.last if shift_warm_start else None)
        self.last = sol
        if sol.status == "fallback":
            events.append(("solver_fallback", f"{self.mpc.solver} {sol.solver_status} at t = "
                           f"{inp.t_s:.3f} s; previous plan shifted"))
        u = d.to_project_input(sol.u0, self.u_trim)
        extra["slack_max"] = float(sol.slack.max()) if sol.slack.size else 0.0
        diag = Diagnostics(iterations=sol.iterations, status=sol.status, cost=sol.cost,
                           events=events, extra=extra,
                           timing_s={"solve": time.perf_counter() - t0})
        return u, diag


def make_lmpc(airframe: str, trim: Trim, period_s: float, schedule=None,
              options: LmpcOptions | dict | None = None, fd: bool = False) -> LmpcController:
    """Build the linear MPC for a plant's airframe (its design model: ``designs.DESIGNS``).

    ``period_s``: controller period (the model is discretised exactly at it); ``schedule``:
    the maneuver's ReferenceSchedule (used when ``options.preview``); ``options``:
    :class:`controllers.options.LmpcOptions` (:class:`~controllers.options.LmpcFdOptions`
    with ``fd=True``: the fault detector of section 3.4, Table 3.1), or a dict of their fields
    over the airframe's defaults (:data:`controllers.options.AIRFRAME_DEFAULTS`).
    """
    cls = LmpcFdOptions if fd else LmpcOptions
    opts = options if isinstance(options, LmpcOptions) else cls.from_dict(
        {**cls.defaults_for(airframe), **(options or {})})
    design = design_for(airframe, trim)
    detector = None
    if fd:
        from controllers.fault_detect import FaultDetector

        detector = FaultDetector(opts.fd if isinstance(opts, LmpcFdOptions) else FdOptions(),
                                 period_s)
    models = None
    if opts.scheduled:
        model_schedule = getattr(design, "model_schedule", None)
        if model_schedule is None:
            raise ValueError(f"lmpc option scheduled = true needs a design model with a "
                             f"schedule (airframe f16-6dof), not airframe {airframe!r}")
        models = model_schedule(opts.alphas_deg, opts.vt_fractions)
    return LmpcController(design, period_s, opts, trim.u, schedule, detector,
                          name="lmpc-fd" if fd else "lmpc", model_schedule=models)


def make(ctx: ControllerContext) -> LmpcController:
    """The registry's factory: ``lmpc``, and ``lmpc-fd`` (its options,
    :class:`~controllers.options.LmpcFdOptions`, hold the detector's)."""
    return make_lmpc(ctx.plant_info.airframe, ctx.trim, ctx.period_s, ctx.schedule,
                     ctx.options, fd=isinstance(ctx.options, LmpcFdOptions))
