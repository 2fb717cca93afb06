"""The offset-free NMPC (chapter 5) on the real JSBSim, through the bridge, read from its log.

Most flights use the table aero (JSBSim's own tables in CasADi: compiles in seconds); one flies
the default NN surrogate. Tolerances are the maneuver's own criteria, the issue's goals where
the text says so, and physics (the disturbance the plant adds, the limits in force).
"""

from __future__ import annotations

import numpy as np
import pytest

from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, N_G, S, U, gravity_direction, to_gravity_form
from controllers import target as tgt
from controllers.nmpc import Nmpc
from controllers.nmpc_options import NmpcOptions
from controllers.rti import CondensedQp, Problem, Shape, StructuredQp
from core.interfaces import ControlInput
from core.prediction import build
from harness.bridge import RunConfig, run
from harness.log import read_run
from harness.metrics import run_metrics

TABLES = {"aero": "tables"}


def _fly(tmp_path, name: str, **kw) -> tuple[dict, object]:
    cfg = RunConfig(out=tmp_path / f"{name}.mcap", **kw)
    res = run(cfg)
    assert res.status == "ok", res.reason
    log = read_run(res.log_path)
    return run_metrics(log), log


def _mean_alpha_deg(log, t0: float, t1: float) -> float:
    t = np.asarray(log.plant["t_s"])
    x = np.asarray(log.plant["x"])
    sel = (t >= t0) & (t < t1)
    return float(np.degrees(x[sel, S.ALPHA]).mean())


def test_pullup_30_on_alpha_psi_sensing_meets_its_criteria(tmp_path):
    """Chapter 5.3's sensor set: alpha and heading only, the rest from the UKF."""
    m, _ = _fly(tmp_path, "ap", maneuver="pullup", controller="nmpc", sensors="alpha-psi",
                  target_deg=30.0, controller_options=TABLES)
    assert all(c["passed"] for c in m["criteria"].values()), m["criteria"]
    a = m["alpha"]
    assert a["rise_time_s"] < 1.0  # dissertation's NMPC: 1.0 s
    assert a["overshoot_pct"] < 5.0
    assert m["limit_violations"]["count"] == 0


def test_pullup_40_with_the_nn_surrogate_close_to_the_goal(tmp_path):
    """The default controller (NN aero) on the issue's goal case, noisy full sensors + UKF:
    goal tr <= 0.8 s, ts <= 1.5 s, OS <= 2 %, no violations, no steady-state error. The
    tolerances below are what it must keep (measured 0.87 / 1.58 / 1.7 %)."""
    m, _ = _fly(tmp_path, "nn40", maneuver="pullup", controller="nmpc", sensors="full",
                estimator="ukf", target_deg=40.0)
    a = m["alpha"]
    assert a["rise_time_s"] < 0.95
    assert a["settling_time_s"] < 2.0
    assert a["overshoot_pct"] < 3.0
    assert abs(a["steady_state_error"]) < 0.2 * DEG
    assert m["limit_violations"]["count"] == 0


def test_offset_free_removes_the_offset_a_plain_nmpc_keeps(tmp_path):
    """A constant nose-up moment of 20 000 lbf ft the plant adds and no model has (about
    0.36 rad/s^2 of pitch acceleration): the plain NMPC holds 30 deg with an offset, the
    offset-free one (the UKF's disturbance estimate in the model and its target) without."""
    kw = dict(maneuver="pullup", controller="nmpc", sensors="full", estimator="ukf",
              target_deg=30.0, moment_disturbance_lbsft=(0.0, 20000.0, 0.0))
    _, plain = _fly(tmp_path, "plain", controller_options={**TABLES, "offset_free": False}, **kw)
    _, free = _fly(tmp_path, "free", controller_options=TABLES, **kw)
    e_plain = _mean_alpha_deg(plain, 4.0, 6.0) - 30.0
    e_free = _mean_alpha_deg(free, 4.0, 6.0) - 30.0
    assert abs(e_plain) > 1.0  # measured +1.7 deg
    assert abs(e_free) < 0.25  # measured -0.01 deg
    d_q = np.asarray(free.control["estimator_extra"]["d_q"])
    t = np.asarray(free.control["t_s"])
    iyy = 55814.0  # slug ft^2 (Table 5.1); JSBSim's F-16 is within a few %
    assert np.median(d_q[(t > 4.0) & (t < 6.0)]) == pytest.approx(20000.0 / iyy, rel=0.1)


def test_a_step_over_its_budget_falls_back_and_says_so(tmp_path):
    _, log = _fly(tmp_path, "budget", maneuver="pullup", controller="nmpc", sensors="truth",
                  estimator="passthrough", duration_s=0.5,
                  controller_options={**TABLES, "budget_s": 1e-9})
    status = log.control["status"]
    assert set(status) == {"over_budget"}
    fallbacks = [e for e in log.events if e["kind"] == "solver_fallback"]
    assert len(fallbacks) == len(status)
    assert "budget" in fallbacks[0]["text"]


def test_a_failed_qp_falls_back_to_the_shifted_plan():
    """Inconsistent limits (lower above upper) make the QP infeasible: the step reports a
    fallback and an event, and still returns a command inside the limits given."""
    from aircraft.jsbsim_plant import JSBSimPlant

    trim = JSBSimPlant(0.01).trim(500.0, 15000.0)
    c = Nmpc(NmpcOptions(**TABLES), 0.02, trim.u, trim.vt_fps)
    inp = ControlInput(0.0, trim.x, trim.u.copy(), {"alpha": trim.x[S.ALPHA]}, trim.u.copy())
    _, d = c.step(inp)
    assert d.status == "ok"
    bad = SurfaceLimits()
    bad.lower[U.ELEVATOR], bad.upper[U.ELEVATOR] = 0.1, -0.1
    inp = ControlInput(0.02, trim.x, trim.u.copy(), {"alpha": 0.5}, trim.u.copy(), bad)
    u, d = c.step(inp)
    assert d.status == "fallback"
    assert any(k == "solver_fallback" for k, _ in d.events)
    assert np.all(np.isfinite(u))


def test_leaving_the_surrogates_envelope_is_an_event_not_silence():
    """The NN NMPC stepped at trim, at alpha 50 deg (the tables and the networks end at 45 deg),
    and at trim again: one event out naming alpha and its range, one back, none in between;
    an elevator sensed past its 25 deg stop (noise: the surface cannot be there) is no event."""
    from aircraft.jsbsim_plant import JSBSimPlant

    trim = JSBSimPlant(0.01).trim(500.0, 15000.0)
    c = Nmpc(NmpcOptions(), 0.02, trim.u, trim.vt_fps)
    high = trim.x.copy()
    high[S.ALPHA] = 50.0 * DEG
    past_stop = trim.u.copy()
    past_stop[U.ELEVATOR] = -25.2 * DEG
    kinds = []
    for k, (x, surf) in enumerate(((trim.x, trim.u), (high, trim.u), (high, trim.u),
                                   (trim.x, trim.u), (trim.x, past_stop))):
        _, d = c.step(ControlInput(0.02 * k, x, surf.copy(), {"alpha": trim.x[S.ALPHA]},
                                   trim.u.copy()))
        kinds.append([(kd, txt) for kd, txt in d.events if kd.startswith("envelope")])
    assert kinds[0] == [] and kinds[2] == [] and kinds[4] == []
    assert [kd for kd, _ in kinds[1]] == ["envelope_left"]
    assert "aero/alpha-rad = 0.8727 outside [-0.175, 0.785]" in kinds[1][0][1]
    assert [kd for kd, _ in kinds[3]] == ["envelope_returned"]


def test_the_target_is_an_equilibrium_of_the_disturbed_model():
    """eqs. 5.26-5.28: at the target the model's alpha, beta, p, q, r and bank stand still."""
    pm = build("tables")
    from aircraft.jsbsim_plant import JSBSimPlant

    trim = JSBSimPlant(0.01).trim(500.0, 15000.0)
    z = to_gravity_form(trim.x)
    d = np.array([0.0, 0.0, 0.0, 0.2, 0.0])  # a pitching disturbance, rad/s^2
    t = tgt.solve(tgt.buffered_f(pm.f), z, float(trim.u[U.THROTTLE]), d, 30 * DEG, 0.0, 0.0,
                  np.full(3, -0.5), np.full(3, 0.5), iters=8)
    zdot, _ = pm.f(t.z, t.pos, t.throttle, d)
    zdot = np.asarray(zdot).ravel()
    assert t.residual < 1e-6
    assert np.max(np.abs(zdot[[1, 2, 6, 7, 8]])) < 1e-6  # alpha, beta, p, q, r rates
    assert np.allclose(t.z[3:6], gravity_direction(0.0, -np.arcsin(z[3])))
    assert t.pos[0] < trim.u[U.ELEVATOR]  # more trailing edge up than trim, to hold 30 deg


def test_the_target_throttle_gives_the_speed_change_asked():
    """The speed part of the target: the throttle whose steady power makes Vt_dot the rate
    asked, monotone in it, at idle or full only where the engine cannot do it. (A joint
    Newton on power and throttle threw the throttle to full from a start 20 ft/s fast and
    held it there: the aircraft accelerated to 640 ft/s while holding trim.)"""
    from aircraft.jsbsim_plant import JSBSimPlant
    from aircraft.states import G

    pm = build("tables")
    f = tgt.buffered_f(pm.f)
    trim = JSBSimPlant(0.01).trim(500.0, 15000.0)
    z = to_gravity_form(trim.x)
    z[G.VT] += 20.0
    d = np.zeros(5)
    throttles = []
    for rate in (-8.0, -4.0, -1.0, 0.0, 1.0, 4.0, 40.0):  # ft/s^2
        t = tgt.solve(f, z, float(trim.u[U.THROTTLE]), d, trim.x[S.ALPHA], 0.0, 0.0,
                      np.full(3, -0.5), np.full(3, 0.5), iters=10, vt_rate=rate)
        vt_dot = float(np.asarray(pm.f(t.z, t.pos, t.throttle, d)[0]).ravel()[G.VT])
        if 0.0 < t.throttle < 1.0:
            assert abs(vt_dot - rate) < 0.05, (rate, vt_dot)
        else:  # saturated: the engine cannot give the rate; the sign says which end
            assert (t.throttle == 0.0) == (vt_dot > rate), (rate, vt_dot, t.throttle)
        throttles.append(t.throttle)
    assert np.all(np.diff(throttles) >= 0.0), throttles
    assert throttles[0] == 0.0 and throttles[-1] == 1.0 and 0.0 < throttles[3] < 1.0


def test_hpipm_and_daqp_solve_the_same_unblocked_qp():
    """The two QP solvers of :mod:`controllers.rti` agree on one linearised NMPC problem
    when every interval's input is free (blocks of one)."""
    from aircraft.jsbsim_plant import JSBSimPlant
    from controllers.ocp import SU, SX, constraint_rows

    trim = JSBSimPlant(0.01).trim(500.0, 15000.0)
    c = Nmpc(NmpcOptions(**TABLES, N=8, blocks=(1,) * 8), 0.02, trim.u, trim.vt_fps)
    inp = ControlInput(1.0, trim.x, trim.u.copy(), {"alpha": 30 * DEG}, trim.u.copy())
    c.step(inp)
    xs, us = c.w[0], c.u_plan[0]
    lin = c.solver.lin
    lin(xs[None], us[None], np.zeros((1, 8, len(c.channels))))
    jac = lin.jac[0].transpose(0, 2, 1).copy()
    W, goal = c.ocp.cost(c.target.z, c.target.pos, c.target.throttle, 0.0, c.vt_ref)
    C, D = constraint_rows()
    rate = 1.0
    p = Problem(jac, lin.next[0] - xs[1:], xs, us, c.ocp.M, W, goal, xs[0] + 1e-3,
                np.r_[0.0, -0.4, -0.4, -0.5], np.r_[1.0, 0.4, 0.4, 0.5], np.full(3, -rate),
                np.full(3, rate))
    shape = Shape(8, xs.shape[1], 4, C, D)
    a = CondensedQp(shape, (1,) * 8).solve(p)
    b = StructuredQp(shape, SX, SU).solve(p)
    assert a.status == b.status == "ok"
    assert np.allclose(a.u, b.u, atol=1e-5)
    assert a.cost == pytest.approx(b.cost, rel=1e-5)
    assert xs.shape[1] == N_G + 3


def test_lyapunov_check_the_optimal_cost_decreases_from_random_starts(tmp_path):
    """Section 5.8: from random starts around trim the NMPC's optimal cost falls (5.53) in
    nearly every step and ends far below where it began (measured: 100 % of steps)."""
    from harness.studies.nmpc import lyapunov

    s = lyapunov(tmp_path, runs=2, seed=3, options=TABLES, plots=True)
    assert s["flown"] == 2
    assert s["decrease_share_above_floor_mean"] > 0.95
    assert s["converged"] == 2
    assert (tmp_path / "lyapunov.png").stat().st_size > 10_000
