"""Linear MPC (1.5.1, 3.3) and the fault detector (3.4) against physics and the dissertation.

All runs fly the dissertation's own linear F-16 model through the real bridge and are read
back from their MCAP logs; the QPs are solved by the real OSQP.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from aircraft import linear_models as lm
from aircraft.linear_plant import LinearPlant
from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, S, U
from controllers.fault_detect import FaultDetector, FdOptions
from controllers.qp import SOLVERS, LinearMpc, MpcLimits, augment
from core.interfaces import ControlInput
from harness.bridge import RunConfig, run
from harness.log import read_run

TS = 0.02
ALPHA0_DEG = 4.1  # the linear plant's trim alpha


def _fly(tmp_path, controller="lmpc", fault=None, options=None, name="run"):
    cfg = RunConfig(maneuver="pullup", controller=controller, plant="linear",
                    target_deg=60.0 + ALPHA0_DEG, sensors="truth", fault=fault,
                    control_period_s=TS, controller_options=options or {},
                    out=tmp_path / f"{name}.mcap")
    res = run(cfg)
    assert res.status == "ok", res.reason
    return read_run(res.log_path)


@pytest.fixture(scope="module")
def nominal_run(tmp_path_factory):
    return _fly(tmp_path_factory.mktemp("lmpc"), name="nominal")


def test_constraints_never_violated(nominal_run):
    d = nominal_run
    el = d.plant["surfaces"][:, U.ELEVATOR] / DEG
    thrust = 1000 + 18000 * d.plant["surfaces"][:, U.THROTTLE]
    # Table 2.3: elevator +-25 deg at 60 deg/s, thrust 1000..19000 lb at 1000 lb/s
    assert el.min() >= -25 - 1e-9 and el.max() <= 25 + 1e-9
    assert thrust.min() >= 1000 - 1e-6 and thrust.max() <= 19000 + 1e-6
    dt = np.diff(d.plant["t_s"])
    assert np.max(np.abs(np.diff(el)) / dt) <= 60 + 1e-6
    assert np.max(np.abs(np.diff(thrust)) / dt) <= 1000 + 1e-6
    # the MPC's own commands respect position and rate limits (per control period)
    uc = d.control["u_cmd"]
    assert np.abs(uc[:, U.ELEVATOR]).max() <= 25 * DEG + 1e-9
    assert np.max(np.abs(np.diff(uc[:, U.ELEVATOR])) / DEG) <= 60 * TS + 1e-6
    assert np.max(np.abs(np.diff(1000 + 18000 * uc[:, U.THROTTLE]))) <= 1000 * TS + 1e-6
    alpha = d.plant["x"][:, S.ALPHA] / DEG
    assert alpha.min() >= -20 and alpha.max() <= 90  # Table 2.3 alpha range
    assert set(d.control["status"]) <= {"ok", "inaccurate", "max_iter"}


def test_tracks_60_deg_with_zero_steady_state_error(nominal_run):
    d = nominal_run
    t, a = d.plant["t_s"], d.plant["x"][:, S.ALPHA] / DEG - ALPHA0_DEG
    hold = (t > 4.0) & (t < 6.0)
    # integral action: no offset although v falls by ~300 ft/s and theta runs away meanwhile
    assert np.max(np.abs(a[hold] - 60.0)) < 0.05
    back = t > 9.5
    assert np.max(np.abs(a[back])) < 0.05
    # settling (2 % band) of the 60 deg step: the dissertation reports about 1.5 s
    out = np.nonzero((t >= 1.0) & (t < 6.0) & (np.abs(a - 60) > 1.2))[0]
    assert 1.2 < t[out[-1] + 1] - 1.0 < 2.0


def test_integral_action_removes_offset_under_model_error():
    """Plant elevator 30 % less effective and a constant pitch-moment disturbance: no offset."""
    design_A = lm.F16_LONG_A
    Ad, Bd = lm.discretize(design_A, lm.F16_LONG_B, TS)
    C = np.zeros((1, 7))
    C[0, lm.LALPHA] = 1 / DEG  # alpha in deg
    mpc = LinearMpc(Ad, Bd, C, P=40, N=10, q=[1.0], r=[1e-3, 1.0])
    B_true = lm.F16_LONG_B.copy()
    A_true = lm.F16_LONG_A.copy()
    A_true[lm.LQ, lm.LDE] *= 0.7
    Adt, Bdt = lm.discretize(A_true, B_true, TS)
    w = np.zeros(7)
    w[lm.LQ] = 0.01 * TS  # constant pitch acceleration disturbance, rad/s^2 * Ts
    lim = MpcLimits(np.array([-1000, -25.0]), np.array([17000, 25.0]), np.array([-20, -1.2]),
                    np.array([20, 1.2]), np.array([-np.inf]), np.array([np.inf]))
    x = np.zeros(7)
    x_prev = x.copy()
    u = np.zeros(2)
    for _ in range(400):  # 8 s to 10 deg
        x_a = np.concatenate([x - x_prev, C @ x])
        sol = mpc.solve(x_a, np.array([10.0]), u, lim)
        u = sol.u0
        x_prev, x = x, Adt @ x + Bdt @ u + w
    assert C @ x == pytest.approx([10.0], abs=1e-3)


@pytest.mark.parametrize("solver", SOLVERS)
def test_unconstrained_mpc_with_riccati_terminal_weight_equals_lqr(solver):
    """P = N, terminal weight S - Q (S from the DARE): the first move is -K x_a exactly."""
    # the 7-state model in the controller's design units (deg, klb) for good conditioning
    Sx = np.diag([1.0, DEG, 1.0, DEG, DEG, 1000.0, 1.0])
    Su = np.diag([1000.0, 1.0])
    A = np.linalg.solve(Sx, lm.F16_LONG_A @ Sx)
    B = np.linalg.solve(Sx, lm.F16_LONG_B @ Su)
    Ad, Bd = lm.discretize(A, B, TS)
    C = np.zeros((1, 7))
    C[0, lm.LALPHA] = 1.0
    qy, r = np.array([1.0]), np.array([0.5, 2.0])
    Aa, Ba, Ca = augment(Ad, Bd, C)
    Q = Ca.T @ np.diag(qy) @ Ca
    Rm = np.diag(r)
    Sric = solve_discrete_are(Aa, Ba, Q, Rm)
    K = np.linalg.solve(Rm + Ba.T @ Sric @ Ba, Ba.T @ Sric @ Aa)
    for H in (5, 30):
        mpc = LinearMpc(Ad, Bd, C, P=H, N=H, q=qy, r=r, soft_outputs=(),
                        terminal=Sric - Q, solver=solver,
                        osqp_settings=dict(eps_abs=1e-10, eps_rel=1e-10, max_iter=200000,
                                           polishing=True))
        rng = np.random.default_rng(H)
        inf = np.full(2, np.inf)
        lim = MpcLimits(-inf, inf, -inf, inf, np.array([-np.inf]), np.array([np.inf]))
        for _ in range(3):
            x_a = rng.normal(size=8) * [5, 1, 2, 1, 2, 0.1, 1, 3]
            du_lqr = -K @ x_a
            np.testing.assert_allclose(mpc.unconstrained(x_a, 0.0)[0], du_lqr, rtol=1e-8,
                                       atol=1e-10)
            sol = mpc.solve(x_a, np.zeros(1), np.zeros(2), lim)
            np.testing.assert_allclose(sol.du[0], du_lqr, rtol=1e-4, atol=1e-6)


def _alpha_problem():
    """The 7-state model at TS with alpha (deg) as the tracked output, Table 2.3's limits."""
    Ad, Bd = lm.discretize(lm.F16_LONG_A, lm.F16_LONG_B, TS)
    C = np.zeros((1, 7))
    C[0, lm.LALPHA] = 1 / DEG
    lim = MpcLimits(np.array([-1000, -25.0]), np.array([17000, 25.0]), np.array([-20, -1.2]),
                    np.array([20, 1.2]), np.array([-20.0]), np.array([90.0]))
    return Ad, Bd, C, lim


@pytest.mark.parametrize("solver", SOLVERS)
def test_blocking_matrix_parametrises_the_same_mpc(solver):
    Ad, Bd, C, lim = _alpha_problem()
    mpc = LinearMpc(Ad, Bd, C, P=20, N=6, q=[1.0], r=[1e-3, 1.0], solver=solver)
    x_a = np.zeros(8)
    full = mpc.solve(x_a, np.array([5.0]), np.zeros(2), lim)
    ident = mpc.solve(x_a, np.array([5.0]), np.zeros(2), lim, T=np.eye(6))
    np.testing.assert_allclose(ident.du, full.du, atol=1e-4)
    T = np.zeros((6, 2))
    T[:3, 0] = T[3:, 1] = 1.0  # two blocks of three equal increments
    blk = mpc.solve(x_a, np.array([5.0]), np.zeros(2), lim, T=T)
    assert blk.status == "ok"
    # (only the applied first move is clipped exactly; the rest carry OSQP's 1e-4 tolerance)
    np.testing.assert_allclose(blk.du[:3], np.repeat(blk.du[:1], 3, axis=0), atol=2e-4)
    np.testing.assert_allclose(blk.du[4:], np.repeat(blk.du[3:4], 2, axis=0), atol=1e-12)
    assert np.all(np.abs(blk.du[:, 1]) <= 1.2 + 2e-4)
    with pytest.raises(ValueError, match="blocking matrix T has shape"):
        mpc.solve(x_a, np.array([5.0]), np.zeros(2), lim, T=np.eye(5))


@pytest.mark.parametrize("solver", SOLVERS)
def test_prepare_and_shifted_warm_start_leave_the_optimum_alone(solver):
    # prepare(T) only moves a QP's setup ahead of time: a prepared and an unprepared MPC
    # solve the same sequence of blocked steps to the same bits.
    Ad, Bd, C, lim = _alpha_problem()

    def mpc():
        return LinearMpc(Ad, Bd, C, P=20, N=6, q=[1.0], r=[1e-3, 1.0], solver=solver)

    T1, T2 = np.kron(np.eye(3), np.ones((2, 1))), np.zeros((6, 3))
    T2[0, 0] = T2[1:4, 1] = T2[4:, 2] = 1.0  # the window of T1's pattern one step later
    prepared, lazy = mpc(), mpc()
    prepared.prepare(T1)
    prepared.prepare(T2)
    x_a = np.zeros(8)
    for T in (T1, T2, T1):
        a = prepared.solve(x_a, np.array([5.0]), np.zeros(2), lim, T=T)
        b = lazy.solve(x_a, np.array([5.0]), np.zeros(2), lim, T=T)
        assert a.status == b.status == "ok"
        np.testing.assert_array_equal(a.du, b.du)
    # A warm start from the previous step's plan (made with another T) changes where the
    # solver starts, not the optimum: the active-set solvers are exact (1e-9), OSQP stops
    # within its eps 1e-4, relative to the problem's norms (measured 4e-5 and 1.7e-3 here).
    for ref in (0.5, 5.0):  # an interior optimum; the elevator rate limit active throughout
        a = prepared.solve(x_a, np.array([ref]), np.zeros(2), lim, T=T1)
        x1 = prepared.Aa @ x_a + prepared.Ba @ a.du[0]  # where the first move takes the model
        warm = prepared.solve(x1, np.array([ref]), a.u0, lim, T=T2, warm=a)
        cold = mpc().solve(x1, np.array([ref]), a.u0, lim, T=T2)
        assert warm.status == cold.status == "ok"
        np.testing.assert_allclose(warm.du, cold.du, atol=5e-3 if solver == "osqp" else 1e-9)
    with pytest.raises(ValueError, match="0/1 blocking matrix"):
        prepared.solve(x1, np.array([5.0]), a.u0, lim, T=np.full((6, 1), 0.5), warm=a)


@pytest.mark.parametrize("solver", SOLVERS)
def test_soft_output_bound_and_solver_failure_never_crash(solver):
    Ad, Bd, C, lim = _alpha_problem()
    # alpha already 5 deg above a 2 deg upper bound: the hard problem is infeasible
    mpc = LinearMpc(Ad, Bd, C, P=20, N=5, q=[1.0], r=[1e-3, 1.0], solver=solver)
    x_a = np.zeros(8)
    x_a[-1] = 7.0
    lim.y_max[:] = 2.0
    sol = mpc.solve(x_a, np.array([0.0]), np.zeros(2), lim)
    assert sol.status in ("ok", "inaccurate") and sol.slack[0] > 1.0
    if solver == "osqp":
        # an OSQP capped at 1 iteration: its iterate is used, the applied move within limits
        capped = LinearMpc(Ad, Bd, C, P=20, N=5, q=[1.0], r=[1e-3, 1.0],
                           osqp_settings=dict(max_iter=1), solver="osqp")
        sol = capped.solve(x_a, np.array([30.0]), np.array([0.0, 24.9]), lim)
        assert sol.status == "max_iter"
        assert np.all(sol.u0 <= lim.u_max + 1e-12) and np.all(np.abs(sol.du[0]) <= [20, 1.2])
    # a failed solve (a NaN estimate reaches the QP): a fallback within the limits, no crash
    ok = mpc.solve(np.zeros(8), np.array([30.0]), np.array([0.0, 24.9]), lim)
    assert ok.status == "ok"
    bad = x_a.copy()
    bad[3] = np.nan
    sol = mpc.solve(bad, np.array([30.0]), np.array([0.0, 24.9]), lim)
    assert sol.status == "fallback"
    assert np.all(np.isfinite(sol.u0)) and np.all(sol.u0 <= lim.u_max + 1e-12)
    # the fallback is the previous plan shifted by one step
    np.testing.assert_allclose(sol.du[0], np.clip(ok.du[1], lim.du_min, lim.du_max), atol=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_soft_bound_widens_when_the_prediction_spans_more_than_the_band(solver):
    """An integrator drifting 1 per step for 20 steps, bounds +-1, moves capped at 0.01: no
    plan stays inside, nor inside any shifted band; the soft problem must still solve, with
    the upper slack taking the violation (about 20 - 1 minus what the moves take back)."""
    mpc = LinearMpc(np.eye(1), np.eye(1), np.eye(1), P=20, N=5, q=[1.0], r=[1.0],
                    solver=solver)
    lim = MpcLimits(np.array([-10.0]), np.array([10.0]), np.array([-0.01]), np.array([0.01]),
                    np.array([-1.0]), np.array([1.0]))
    sol = mpc.solve(np.array([1.0, 0.0]), np.zeros(1), np.zeros(1), lim)
    assert sol.status in ("ok", "inaccurate")
    # the moves can take back at most 0.01 per step, held after N: under 0.2 over 20 steps
    assert 18.0 < sol.slack[0] < 19.0 + 1e-3 and sol.slack[1] < 1e-3
    np.testing.assert_allclose(sol.du[:, 0], -0.01, atol=1e-3)


def _fd_input(t, actual_deg, cmd_deg):
    s = np.zeros(4)
    s[U.ELEVATOR] = actual_deg * DEG
    u = np.zeros(4)
    u[U.ELEVATOR] = cmd_deg * DEG
    return ControlInput(t, np.zeros(11), s, {}, u)


def test_fault_detector_against_the_actuator_it_models():
    """The real linear plant's elevator: no alarm fault-free, detection within the window."""
    opts = FdOptions(window=5, threshold_deg=1.0)
    for faulty in (False, True):
        plant = LinearPlant(dt_s=0.01)
        trim = plant.trim(500.0, 15000.0)
        from aircraft.plant import Wind

        st = plant.reset(trim, Wind(), 0)
        fd = FaultDetector(opts, TS)
        u = trim.u.copy()
        detected = None
        for k in range(150):  # 3 s of a +-20 deg elevator square wave at full rate
            t = k * TS
            target = -20 * DEG if (t // 0.6) % 2 == 0 else 20 * DEG
            prev = u.copy()
            u[U.ELEVATOR] = prev[U.ELEVATOR] + np.clip(target - prev[U.ELEVATOR],
                                                       -60 * DEG * TS, 60 * DEG * TS)
            inp = ControlInput(t, st.x, st.surfaces, {}, prev)
            lim, events, _ = fd.update(inp, SurfaceLimits())
            kinds = [e[0] for e in events]
            if "fault_detected" in kinds and detected is None:
                detected = t
            fault_lim = SurfaceLimits()
            if faulty and t >= 1.0:
                fault_lim.lower[U.ELEVATOR] = -10 * DEG  # stall load from 1 s
            for _ in range(2):
                st = plant.step(u, fault_lim)
        if faulty:
            # the elevator, slewing from +20 to -20 deg at 60 deg/s from 1.2 s, meets the
            # -10 deg stall limit at 1.7 s; detection within the window of 5 steps after that
            assert detected is not None and 1.7 - 1e-9 <= detected <= 1.7 + 5 * TS
            assert lim.lower[U.ELEVATOR] > -10 * DEG - 1e-9  # a reachable bound now
        else:
            assert detected is None, f"false alarm at {detected} s"


def test_fault_detector_table_3_1_sequence():
    """Detect, tight bound for the delay, probe, follow; restore when the elevator leaves."""
    from aircraft.plant import Wind

    o = FdOptions(window=3, threshold_deg=1.0, gamma_deg=0.5, alpha_deg=2.0, delay_s=0.2)
    fd = FaultDetector(o, TS)
    nom = SurfaceLimits()
    plant = LinearPlant(dt_s=0.01)
    trim = plant.trim(500.0, 15000.0)
    st = plant.reset(trim, Wind(), 0)
    stall = SurfaceLimits()
    stall.lower[U.ELEVATOR] = -12 * DEG
    u = trim.u.copy()
    seq, lows = [], []
    for k in range(60):
        t = k * TS
        prev = u.copy()
        lim, ev, _ = fd.update(ControlInput(t, st.x, st.surfaces, {}, prev), nom)
        seq += [(e[0], round(t, 2)) for e in ev]
        lows.append(lim.lower[U.ELEVATOR] / DEG)
        # a controller that wants -20 deg (+5 deg after 1 s) within the bounds it is given
        want = -20 * DEG if t < 1.0 else 5 * DEG
        target = np.clip(want, lim.lower[U.ELEVATOR], lim.upper[U.ELEVATOR])
        u[U.ELEVATOR] = prev[U.ELEVATOR] + np.clip(target - prev[U.ELEVATOR], -60 * DEG * TS,
                                                   60 * DEG * TS)
        for _ in range(2):
            st = plant.step(u, stall)
    kinds = [k for k, _ in seq]
    assert kinds[:2] == ["fault_detected", "limits_reconfigured"]
    t_det = seq[0][1]
    assert 0.15 < t_det < 0.3  # the elevator reaches -12 deg at ~0.19 s
    tight = [v for v in lows if abs(v - lows[round(t_det / TS)]) < 1e-12]
    assert len(tight) >= round(0.2 / TS)  # the tight bound holds for the delay
    # delta_f + gamma: just inside the stall limit (detected while still lagging onto it)
    assert -12.0 < lows[round(t_det / TS)] < -10.0
    assert min(lows[round(t_det / TS):round(1.0 / TS)]) < -12.5  # a probe opened it
    assert "limits_restored" in kinds and seq[kinds.index("limits_restored")][1] > 1.0
    assert lows[-1] == pytest.approx(-25.0)


#: Stated tolerances of the reproduction against the dissertation's numbers (chapters 2-3):
#: rise time 0.2 s, settling time 0.5 s, overshoot 3 percentage points.
REPRO_TOL = {"rise_time_s": 0.2, "settling_time_s": 0.5, "overshoot_pct": 3.0}


def test_reproduction_of_chapters_2_and_3_from_the_logs(tmp_path):
    """The one-command reproduction: metrics from the MCAP logs beside the dissertation's."""
    from harness.studies.lmpc import metrics_within, reproduce

    res = reproduce(tmp_path, plots=False)
    assert metrics_within(res, REPRO_TOL) == []
    # and the qualitative claims of 3.5.3: with FD, less overshoot and faster settling
    nofd, fd = res["ch3_no_fd"], res["ch3_fd"]
    assert fd["overshoot_pct"] < nofd["overshoot_pct"] - 2.0
    assert fd["settling_time_s"] < nofd["settling_time_s"] - 0.3
    assert "fault_detected" in fd["events"] and "limits_restored" in fd["events"]
    assert "fault_detected" not in nofd["events"]
    for r in res.values():
        assert abs(r["steady_state_error_deg"]) < 0.02  # integral action
        assert set(r["status"]) <= {"ok", "inaccurate", "max_iter"}


def test_fd_does_not_fire_on_a_fault_free_run(tmp_path):
    d = _fly(tmp_path, "lmpc-fd", name="fd_free")
    kinds = [e["kind"] for e in d.events]
    assert "fault_detected" not in kinds and "limits_reconfigured" not in kinds
    # the residual the detector sees stays far below its 1 deg threshold
    assert np.nanmax(d.control["extra"]["fd_ce_deg"]) < 0.2


@pytest.mark.parametrize(("target", "options", "tol", "peak_max"), [
    (30.0, {"scheduled": False, "r": [100.0, 100.0]}, 1.5, 36.0),  # one model, at trim
    (45.0, {}, 1.0, 47.0),  # the default: the model scheduled over frozen pull-up points
])
def test_lmpc_flies_the_jsbsim_pullup(tmp_path, target, options, tol, peak_max):
    """The same MPC on the JSBSim F-16: on its trim linearisation 30 deg is held; with the
    prediction model scheduled over alpha, the tables' last 45 deg."""
    cfg = RunConfig(maneuver="pullup", controller="lmpc", plant="jsbsim", target_deg=target,
                    controller_options=options, out=tmp_path / "jsb.mcap")
    res = run(cfg)
    assert res.status == "ok", res.reason
    d = read_run(res.log_path)
    t, a = d.plant["t_s"], d.plant["x"][:, S.ALPHA] / DEG
    hold = (t > 4.5) & (t < 6.0)
    assert np.max(np.abs(a[hold] - target)) < tol  # noisy full sensors, 250-350 ft/s by then
    assert a.max() < peak_max  # overshoot stays (about) inside the tables' 45 deg
    el = d.plant["surfaces"][:, U.ELEVATOR] / DEG
    assert np.abs(el).max() <= 25.0 + 1e-6
    assert "fallback" not in d.control["status"]
    if not options:  # the hold was predicted with the 45 deg point's model
        assert np.nanmax(d.control["extra"]["sched_alpha_deg"]) == pytest.approx(45.0, abs=0.5)


def test_detector_replayed_on_a_log_matches_the_loop(tmp_path):
    """The detection sweep replays the FD on logs of runs flown without it: its first
    detection must be the one the in-loop FD makes (until then the FD does not act)."""
    from controllers.fault_detect import FdOptions
    from harness.studies.lmpc import STALL_TOML, TS_S, detection_first, fault_binds_at

    fault = tmp_path / "stall.toml"
    fault.write_text(STALL_TOML)
    free = _fly(tmp_path, "lmpc", fault=str(fault), name="nofd")
    with_fd = _fly(tmp_path, "lmpc-fd", fault=str(fault), name="fd")
    t_loop = next(e["t_s"] for e in with_fd.events if e["kind"] == "fault_detected")
    t_replay = detection_first(free, FdOptions(), TS_S)
    assert t_replay == pytest.approx(t_loop, abs=1e-9)
    t_bind = fault_binds_at(free)
    assert t_bind is not None and 0.0 <= t_replay - t_bind <= FdOptions().window * TS_S
