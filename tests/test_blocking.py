"""Blocking matrices of chapter 4: structure on hand-checked input sequences."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import blocking as bl
from core.reference import ReferenceSchedule


def test_fixed_blocks_of_three_over_ten():
    T = bl.fixed_blocking_matrix(10, 3)
    assert T.shape == (10, 4)
    assert bl.matrix_to_blocks(T) == [3, 3, 3, 1]
    # Kronecker with I_m keeps the pattern per input: 2 inputs -> 20 x 8.
    assert np.kron(T, np.eye(2)).shape == (20, 8)


def test_moving_window_pattern_slides_with_time():
    G = bl.moving_window_global(n_steps=6, horizon=10, block=3)
    assert G.shape == (16, 6)
    assert bl.matrix_to_blocks(bl.window(G, 0, 10)) == [3, 3, 3, 1]
    assert bl.matrix_to_blocks(bl.window(G, 1, 10)) == [2, 3, 3, 2]
    assert bl.matrix_to_blocks(bl.window(G, 2, 10)) == [1, 3, 3, 3]
    assert bl.matrix_to_blocks(bl.window(G, 3, 10)) == [3, 3, 3, 1]  # period = block


def test_lqr_blocking_hand_checked_sequence():
    # u:        0  0  1  2  3  3  3  3.0005
    # δu:       0  0  1  1  1  0  0  0.0005      (u(-1) = 0)
    # |Δδu|:    -  0  1  0  0  1  0  0.0005
    # new block at rows 0, 2, 5 (change >= e_th = 1e-3); row 7's 5e-4 change is blocked.
    u = np.array([0, 0, 1, 2, 3, 3, 3, 3.0005])
    T = bl.lqr_blocking_global(u, e_th=1e-3)
    assert bl.matrix_to_blocks(T) == [2, 3, 3]
    # Window at step 1 over 4 rows: rows 1..4 -> blocks [1, 3]; at step 4: rows 4..7 -> [1, 3].
    assert bl.matrix_to_blocks(bl.window(T, 1, 4)) == [1, 3]
    assert bl.matrix_to_blocks(bl.window(T, 4, 4)) == [1, 3]
    # The same threshold as a fraction of the largest change (1 here): e_th_rel 1e-3.
    sch = bl.lqr_schedule(u, 4, e_th=99.0, e_th_rel=1e-3)
    assert sch.info == {"e_th": 1e-3, "change_max": 1.0}
    np.testing.assert_array_equal(sch.T_global, T)
    with pytest.raises(ValueError, match="e_th_rel"):
        bl.lqr_schedule(u, 4, e_th=1e-3, e_th_rel=-0.1)
    # A threshold above every change blocks all into one column; zero blocks nothing.
    assert bl.lqr_blocking_global(u, e_th=2.0).shape == (8, 1)
    np.testing.assert_array_equal(bl.lqr_blocking_global(u, e_th=0.0), np.eye(8))


def test_lqr_blocking_mimo_uses_the_scaled_largest_change():
    # Input 0 ramps steadily (blocked); input 1 kinks at row 2 by 0.01, which is below e_th
    # in its own units but 10x above once scaled by 0.001.
    u = np.column_stack([np.arange(5.0), [0, 0, 0.01, 0.02, 0.03]])
    assert bl.matrix_to_blocks(bl.lqr_blocking_global(u, 0.05, u_prev0=[-1.0, 0.0])) == [5]
    T = bl.lqr_blocking_global(u, 0.05, u_prev0=[-1.0, 0.0], u_scale=[1.0, 0.001])
    assert bl.matrix_to_blocks(T) == [2, 3]


def test_window_drops_zero_columns_and_keeps_structure():
    T = bl.lqr_blocking_global(np.cumsum(np.cumsum(np.r_[0, 0, 1, 0, 0, -1, 0, 0, 0, 0])), 0.5)
    for k in range(T.shape[0] - 4 + 1):
        W = bl.window(T, k, 4)
        bl.check_blocking_matrix(W, horizon=4)


@pytest.mark.parametrize(
    "bad",
    [np.array([[1, 0], [1, 1]]), np.array([[1, 0], [0, 0]]), np.array([[0, 1], [1, 0]]),
     np.array([[2.0]]), np.array([[1, 0], [1, 0]])],
)
def test_check_rejects_non_blocking_matrices(bad):
    with pytest.raises(ValueError):
        bl.check_blocking_matrix(bad)


def test_bad_arguments_name_the_value():
    with pytest.raises(ValueError, match="e_th"):
        bl.lqr_blocking_global(np.zeros(3), -1.0)
    with pytest.raises(ValueError, match="block"):
        bl.fixed_blocking_matrix(10, 11)
    with pytest.raises(ValueError, match="step 8"):
        bl.window(np.eye(10), 8, 4)
    with pytest.raises(ValueError, match=r"sum to 9; they must sum to the horizon 10"):
        bl.fixed_schedule(10, lengths=(1, 3, 3, 2))
    with pytest.raises(ValueError, match="strategy 'lqr2'"):
        bl.BlockingOptions(strategy="lqr2")


def test_fixed_schedule_with_table_4_1_lengths():
    sch = bl.fixed_schedule(10, lengths=(1, 3, 3, 3))
    assert bl.matrix_to_blocks(sch.at(0)) == [1, 3, 3, 3] == bl.matrix_to_blocks(sch.at(57))


def test_pitch_plant_held_command_matches_the_zoh_model_at_the_control_period():
    # Ten 0.01 s plant steps with the command held = one step of (4.7) discretised at 0.1 s.
    from aircraft import linear_models as lm
    from aircraft.pitch_plant import PitchPlant
    from aircraft.plant import SurfaceLimits, Wind
    from aircraft.states import DEG, S, U

    plant = PitchPlant(dt_s=0.01)
    trim = plant.trim(420.6, 16404.0)
    plant.reset(trim, Wind(), 0)
    u = trim.u.copy()
    u[U.ELEVATOR] = -5 * DEG
    for _ in range(10):
        s = plant.step(u, SurfaceLimits())
    _, Bd = lm.discretize(lm.PITCH_A, lm.PITCH_B, 0.1)
    x = Bd[:, 0] * (-5 * DEG)
    np.testing.assert_allclose(s.x[[S.ALPHA, S.THETA, S.Q]], x, rtol=1e-12, atol=1e-15)
    assert s.x[S.THETA] > 0  # trailing edge up pitches the nose up (JSBSim's sign)


# --------------------------------------------------------------------------------------------
# The blocking MPC flown through the bridge on the pitch model (4.7), read back from its logs
# --------------------------------------------------------------------------------------------

DEG = np.pi / 180


@pytest.fixture(scope="module")
def pitch_runs(tmp_path_factory):
    """Section 4.4's runs (about 0.3 s each): name -> (summary, RunData)."""
    from harness.log import read_run
    from harness.studies.blocking import fly, summarise

    out = tmp_path_factory.mktemp("blocking")
    runs = {}
    for name, opts in [("none", {"strategy": "none"}), ("fixed", {"strategy": "fixed"}),
                       ("moving", {"strategy": "moving"}), ("lqr", {"strategy": "lqr"}),
                       ("lqr0", {"strategy": "lqr", "e_th": 0.0, "shift_warm_start": False}),
                       ("lqr0-shift", {"strategy": "lqr", "e_th": 0.0})]:
        log = fly("pitch", "pitch-step", opts, out / f"{name}.mcap", 0.1, name)
        runs[name] = (summarise(log, name, "theta"), read_run(log))
    return runs


def test_e_th_zero_blocks_nothing_and_moves_equal_the_unblocked_mpc(pitch_runs):
    s0, d0 = pitch_runs["lqr0"]
    _, d = pitch_runs["none"]
    assert np.all(s0.n_free == 10)  # T_k = I_10 at every step
    # Same QP, same warm starts: the commands agree to the last bit OSQP leaves (1e-12 rad).
    np.testing.assert_allclose(d0.control["u_cmd"], d.control["u_cmd"], atol=1e-12, rtol=0)
    # Warm-started from the shifted plan instead (the default for a time-varying T), OSQP
    # stops elsewhere inside its tolerance (eps 1e-4, relative to the problem's norms): the
    # commands agree to 0.25 deg (measured 0.19), the pitch to 0.05 deg (measured 0.027).
    _, d1 = pitch_runs["lqr0-shift"]
    np.testing.assert_allclose(d1.control["u_cmd"], d.control["u_cmd"], atol=0.25 * DEG, rtol=0)
    np.testing.assert_allclose(d1.plant["x"][:, 4], d.plant["x"][:, 4], atol=0.05 * DEG, rtol=0)


def test_lqr_schedule_windows_are_blocking_matrices_and_vary_with_time():
    from aircraft.pitch_plant import PitchPlant
    from controllers.blocking import make_blocking
    from harness import maneuvers

    plant = PitchPlant(0.01)
    man = maneuvers.load("pitch-step")
    trim = plant.trim(man.vt_fps, man.alt_ft)
    ctl = make_blocking("pitch", trim, 0.1, ReferenceSchedule(man, trim.x), man,
                        {"strategy": "lqr", "e_th": 1e-3})
    sizes = []
    for k in range(100):
        T = ctl.schedule.at(k)
        bl.check_blocking_matrix(T, horizon=10)
        sizes.append(T.shape[1])
    # One variable while the LQR input is still (before 1 s, long after each step), up to
    # the full 10 around the steps at 1 s and 7 s, where the LQR's increments change.
    assert sizes[0] == 1 and max(sizes) == 10 and sizes[45] == 1
    assert max(sizes[5:15]) == 10 and max(sizes[65:75]) == 10


def test_blocked_moves_respect_every_constraint(pitch_runs):
    for name, (_, d) in pitch_runs.items():
        u = d.control["u_cmd"][:, 1]
        theta = d.control["x_hat"][:, 4]
        assert np.max(np.abs(u)) <= 15 * DEG + 1e-12, name  # Table 4.2, hard
        # Table 4.2's 20 deg pitch limit is a soft (exact-penalty) output bound in lmpc: at
        # the control samples it holds to OSQP's tolerance (measured 1.4e-5 deg at worst).
        assert np.max(np.abs(theta)) <= 20 * DEG + 1e-3 * DEG, name
        assert set(d.control["status"]) == {"ok"}, name


def test_section_4_4_reproduced_within_stated_tolerances(pitch_runs):
    m = {k: v[0].metrics for k, v in pitch_runs.items()}
    # The dissertation's ranking holds: LQR-based settles fastest, then moving window, then
    # fixed (ours 0.60 / 1.22 / 1.87 s, dissertation 0.7 / 1.8 / 2.1 s), and rises fastest.
    assert m["lqr"]["settling_time_s"] < m["moving"]["settling_time_s"] < m["fixed"][
        "settling_time_s"]
    assert m["lqr"]["rise_time_s"] < m["moving"]["rise_time_s"] < m["fixed"]["rise_time_s"]
    # Absolute figures: settling within 0.15 s (LQR-based) and 0.6 s (the others) of the
    # dissertation's; rise times 0.3-0.4 s faster than printed (its weights are not printed;
    # ours: q = 1, r = 0.1 per deg^2); overshoot no larger than printed (the 20 deg pitch
    # limit holds the response at the reference, which sits on it).
    assert abs(m["lqr"]["settling_time_s"] - 0.7) <= 0.15
    assert abs(m["moving"]["settling_time_s"] - 1.8) <= 0.6
    assert abs(m["fixed"]["settling_time_s"] - 2.1) <= 0.6
    for k, tr in (("fixed", 0.9), ("moving", 0.8), ("lqr", 0.7)):
        assert 0.25 <= tr - m[k]["rise_time_s"] <= 0.4, k
    for k, os_ in (("fixed", 10.0), ("moving", 7.5), ("lqr", 0.5)):
        assert m[k]["overshoot_pct"] <= os_, k
    # LQR-based blocking flies as the unblocked MPC does with a third of its variables.
    assert abs(m["lqr"]["settling_time_s"] - m["none"]["settling_time_s"]) <= 0.05
    assert abs(m["lqr"]["rms_error_deg"] - m["none"]["rms_error_deg"]) <= 0.05
    assert m["lqr"]["n_free_mean"] < 4.0 == m["fixed"]["n_free_mean"] == m["moving"][
        "n_free_mean"]


def test_planned_moves_are_constant_within_each_block_and_inside_the_limits():
    # Drive the controller directly over the pitch step and look at every plan it made.
    from aircraft.pitch_plant import PitchPlant
    from aircraft.plant import SurfaceLimits, Wind
    from controllers.blocking import make_blocking
    from core.interfaces import ControlInput
    from harness import maneuvers

    plant = PitchPlant(0.1)
    man = maneuvers.load("pitch-step")
    trim = plant.trim(man.vt_fps, man.alt_ft)
    sched = ReferenceSchedule(man, trim.x)
    for strategy in ("fixed", "moving", "lqr"):
        ctl = make_blocking("pitch", trim, 0.1, sched, man, {"strategy": strategy})
        state, u = plant.reset(trim, Wind(), 0), trim.u.copy()
        for k in range(100):
            inp = ControlInput(k * 0.1, state.x, state.surfaces, sched.at(k * 0.1), u)
            u, _ = ctl.step(inp)
            T = ctl.schedule.at(k)
            du = ctl.inner.last.du[:, 0]  # the plan, deg, after (T ⊗ I) expansion
            for j in range(T.shape[1]):
                rows = np.flatnonzero(T[:, j])
                assert np.ptp(du[rows]) <= 1e-12, (strategy, k, j)
            plan_u = (u[1] / DEG) + np.cumsum(du) - du[0]
            # the whole plan, not only the applied u0 (clipped exactly by lmpc), holds Table
            # 4.2's 15 deg to OSQP's tolerance (eps 1e-4 abs + rel x 15 deg; seen 1.0e-3 deg)
            assert np.all(np.abs(plan_u) <= 15 + 0.01), (strategy, k)
            assert abs(u[1]) <= 15 * DEG + 1e-12
            state = plant.step(u, SurfaceLimits())


def test_mimo_blocking_on_the_linear_f16_keeps_the_unblocked_performance(tmp_path):
    # lmpc's two-input (throttle, elevator) MPC on the linear F-16 flying pullup: the LQR
    # blocking at e_th = 1e-4 uses ~8 of 20 variables per step and tracks alpha as well as the
    # unblocked MPC (RMS error within 1 %, settling within 0.05 s); limits hold throughout.
    from harness.studies.blocking import fly, summarise

    s = {}
    for name, o in (("none", {"strategy": "none"}), ("lqr", {"strategy": "lqr", "e_th": 1e-4})):
        log = fly("linear", "pullup", o, tmp_path / f"{name}.mcap", 0.02, name)
        s[name] = summarise(log, name, "alpha").metrics
    assert s["none"]["n_free_mean"] == 20
    assert 6 <= s["lqr"]["n_free_mean"] <= 10
    assert abs(s["lqr"]["rms_error_deg"] / s["none"]["rms_error_deg"] - 1) <= 0.01
    assert abs(s["lqr"]["settling_time_s"] - s["none"]["settling_time_s"]) <= 0.05
    assert s["lqr"]["limit_violations"] == 0 == s["none"]["limit_violations"]


def test_reproduce_command_prints_the_table_and_writes_figures_4_1_to_4_6(tmp_path, capsys):
    from harness.studies.blocking import main

    assert main(["reproduce", "--out", str(tmp_path), "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    for row in ("unblocked", "fixed (3)", "moving window (3)", "LQR-based", "/ 2.10", "/ 1.130"):
        assert row in out
    assert len(list(tmp_path.glob("fig4_*.png"))) == 6
    assert len(list(tmp_path.glob("*.repeat.mcap"))) == 0
    with pytest.raises(ValueError, match=r"--e-th -1.0; allowed"):
        main(["reproduce", "--e-th", "-1"])
    with pytest.raises(ValueError, match=r"--repeats 0; allowed"):
        main(["sweep", "--repeats", "0"])
