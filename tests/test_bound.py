"""The physical limit (harness/studies/bound.py, bound_ocp.py): a coarse least-time pull-up,
solved with IPOPT on the CasADi F-16, checked against the plant's actuator limits, an
independent integrator, its open-loop replay on JSBSim (read back from the MCAP log), the LQR
and the NMPC flown on it, and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aircraft import actuators as act
from aircraft import aero
from aircraft.states import DEG, U
from harness.cli import main
from harness.log import read_run
from harness.metrics import run_metrics
from harness.report import ratios_to_bound
from harness.studies import bound as B
from harness.studies import bound_ocp as ocp

TARGET_DEG, VT_FPS, ALT_FT = 30.0, 500.0, 15000.0
#: Coarse grids (the full ones are in bound.PULLUP_N) and a 0.5 s hold: ~10 s for all three.
COARSE = {"settle": (16, 5), "rise": (6, 12), "band": (12,)}


@pytest.fixture(scope="module")
def bound(tmp_path_factory):
    out = tmp_path_factory.mktemp("bound")
    result, sols = B.pullup_bound(TARGET_DEG, VT_FPS, ALT_FT, out, COARSE, hold_s=0.5, log=None)
    return result, sols


@pytest.fixture(scope="module")
def lqr_log(tmp_path_factory):
    """The LQR flown on the same pull-up (viper run pullup --target-deg 30), its log."""
    return B.fly("pullup", "lqr", tmp_path_factory.mktemp("lqr") / "lqr.mcap", VT_FPS, ALT_FT,
                 TARGET_DEG)


def test_every_problem_converges_and_the_json_says_what_it_found(bound):
    result, sols = bound
    assert all(s.stats["success"] for s in sols.values()), {
        k: s.stats["status"] for k, s in sols.items()}
    data = json.loads(Path(result["json"]).read_text())
    for key in ("rise_time_s", "settling_time_s", "time_to_band_s", "final_time_s",
                "max_alpha_error_deg", "max_alpha_error_first_s_deg"):
        assert isinstance(data[key], float), key
    # The three bounds are ordered as their definitions are: rising 10-90 % takes part of
    # the way to the band, which comes no later than settling in it.
    assert data["rise_time_s"] < data["time_to_band_s"] <= data["settling_time_s"] + 1e-9
    # The least-settling optimum's own metrics (harness.metrics on the re-integrated model)
    # meet its bound: it settles when the problem says, and cannot rise faster than the bound.
    opt = data["optimum"]
    assert opt["settling_time_s"] == pytest.approx(data["settling_time_s"], abs=0.02)
    assert opt["rise_time_s"] >= data["rise_time_s"] - 1e-6
    assert len(data["history"]["t_s"]) == sum(COARSE["settle"]) + 1


def test_optimum_keeps_every_actuator_limit_and_the_dynamics(bound):
    _, sols = bound
    for kind, sol in sols.items():
        c = ocp.constraint_check(sol)
        # IPOPT's tolerance is 1e-8; 1e-6 rad is 6e-5 deg.
        assert c["rate_excess_rad_s"] <= 1e-6, kind
        assert c["command_excess_rad"] <= 1e-6, kind
        assert c["position_excess_rad"] <= 1e-6, kind
        assert c["max_defect_scaled"] <= 1e-7, kind
        # Against RK4 at 0.5 ms from every node (an integration 100x finer than the
        # transcription's two steps per interval of up to 100 ms): within 5e-4 in scaled units
        # (rad, rad/s, 100 ft/s, 1000 ft), i.e. 0.03 deg of alpha (measured 4e-5 .. 8e-5), and
        # the engine within 0.5 % Pa (measured 0.09 %).
        res = ocp.dynamics_residual(sol)
        assert res["airframe_scaled"] < 5e-4 and res["pa_pct"] < 0.5, (kind, res)


def test_elevator_is_bang_bang_where_the_capture_is_timed(bound):
    _, sols = bound
    c = ocp.constraint_check(sols["settle"])
    # A least-time capture drives the elevator at its rate limit or holds it on a stop
    # nearly throughout (measured 0.875 on this grid, 0.93 on the full one).
    assert c["elevator_on_limit_share"] >= 0.75, c
    rate = sols["settle"].rate[:, list(act.SURFACES).index(U.ELEVATOR)]
    assert np.max(np.abs(rate)) == pytest.approx(act.RATE_RAD_S[0], rel=1e-6)


def test_replay_on_jsbsim_follows_the_model_and_keeps_its_rate_limiter_idle(bound):
    result, sols = bound
    run = read_run(result["replay"]["log"])
    assert run.metadata["run"]["controller"] == "replay"
    # Open loop, the first second: within 0.2 deg (measured 0.08; the tables are JSBSim's,
    # the differences are integration and the rounded table corners).
    err = B.alpha_error(sols["settle"], result["replay"]["log"])
    assert err["max_alpha_error_first_s_deg"] < 0.2, err
    assert err == pytest.approx({k: result["replay"][k] for k in err})
    # JSBSim's surfaces never move faster than the limit: its rate limiter did not engage.
    t, s = run.plant["t_s"], run.plant["surfaces"]
    rates = np.abs(np.diff(s[:, list(act.SURFACES)], axis=0)) / np.diff(t)[:, None]
    assert np.all(rates <= act.RATE_RAD_S * 1.001)
    assert run_metrics(run)["limit_violations"]["count"] == 0


@pytest.mark.parametrize("controller", ["lqr", "nmpc"])
def test_a_controller_never_rises_or_settles_faster_than_the_bound(bound, lqr_log, controller,
                                                                   tmp_path):
    """The LQR and the fastest controller here (the NMPC: 40 deg in tr 0.87 s) on the same
    pull-up, flown through the bridge with full sensors, as `viper run` does."""
    result, _ = bound
    log = lqr_log if controller == "lqr" else B.fly(
        "pullup", controller, tmp_path / f"{controller}.mcap", VT_FPS, ALT_FT, TARGET_DEG)
    metrics = run_metrics(read_run(log))
    m = metrics["alpha"]
    assert m["rise_time_s"] >= result["rise_time_s"], (
        f"the {controller} rose in {m['rise_time_s']:.3f} s, below the bound's "
        f"{result['rise_time_s']:.3f} s: the bound is wrong")
    assert m["settling_time_s"] >= result["settling_time_s"], (
        f"the {controller} settled in {m['settling_time_s']:.3f} s, below the bound's "
        f"{result['settling_time_s']:.3f} s: the bound is wrong")
    r = ratios_to_bound(metrics, result)["alpha"]
    assert r["rise_time_s"]["ratio"] == pytest.approx(m["rise_time_s"] / result["rise_time_s"])


def test_metrics_cli_gives_ratios_to_the_bound(bound, lqr_log, capsys):
    result, _ = bound
    log = lqr_log
    assert main(["metrics", str(log), "--bound", result["json"]]) == 0
    out = capsys.readouterr().out
    assert "lqr: alpha rise_time_s " in out and "x the bound" in out
    assert main(["metrics", str(log), "--bound", str(log)]) == 2  # an MCAP is not a bound
    err = capsys.readouterr().err
    assert err.startswith("viper metrics: error: --bound") and err.count("\n") == 1, err


def test_ratios_to_bound_warns_when_the_targets_differ():
    bound = {"maneuver": "pullup", "rise_time_s": 0.5, "settling_time_s": 1.0,
             "conditions": {"target_deg": 40.0}}
    metrics = {"alpha": {"rise_time_s": 1.5, "settling_time_s": None,
                         "steps": [{"ref_to": 30.0 * DEG}]}}
    r = ratios_to_bound(metrics, bound)
    assert r["alpha"]["rise_time_s"]["ratio"] == pytest.approx(3.0)
    assert r["alpha"]["settling_time_s"]["ratio"] is None
    assert "40 deg" in r["warning"]
    assert ratios_to_bound(metrics, {**bound, "maneuver": "herbst"}) == {}


def test_rounded_table_corners_equal_the_tables_away_from_them():
    d = aero.parse_aero()
    exact = aero.build_table_function(d)
    smooth = aero.build_smooth_table_function(d, ocp.TABLE_CORNER)
    names = [t.name for t in d.tables]
    # Each table mid-cell in each of its arguments (2.5 deg past an alpha breakpoint, ...):
    # the rounding (over 2 % of a cell) does not reach there, the values are the tables'.
    for i, t in enumerate(d.tables):
        x = np.full(len(d.table_args), 0.3)
        for a, g in zip(t.args, t.grids, strict=True):
            x[d.table_args.index(a)] = 0.5 * (g[len(g) // 2 - 1] + g[len(g) // 2])
        assert float(smooth(x)[i]) == pytest.approx(float(exact(x)[i]), abs=1e-12), t.name
    # On a breakpoint the rounding moves a value by at most a quarter of the rounding width
    # times the jump of slope there; over the alpha grid of CLq (the steepest): < 0.1.
    i = names.index("CLq")
    x = np.full(len(d.table_args), 0.3)
    diffs = []
    for alpha in d.tables[i].grids[0]:
        x[d.table_args.index("aero/alpha-rad")] = alpha
        diffs.append(abs(float(exact(x)[i]) - float(smooth(x)[i])))
    assert 0 < max(diffs) < 0.1, diffs


def test_bound_cli_refuses_bad_input_in_one_line(capsys, tmp_path):
    for argv in (["bound", "pullup", "--target-deg", "50"],
                 ["bound", "herbst", "--target-deg", "30"], ["bound", "pullup", "--vt", "90"],
                 ["bound", "table", "--vt", "2000"],
                 ["bound", "pullup", "--compare", str(tmp_path / "none.mcap")]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("viper bound: error:") and "\n" not in err, err
    with pytest.raises(SystemExit) as e:  # argparse's own refusal: same exit code, one line
        main(["bound", "loop"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "invalid choice: 'loop'" in err and "\n" not in err, err


def test_bound_cli_writes_the_json_and_the_plot_with_a_flown_run(lqr_log, tmp_path, capsys):
    """`viper bound pullup` end to end on coarse grids: the JSON `viper compare --bound` reads
    (rise_time_s), the replay's log and the plot overlaying the LQR's flight."""
    out = tmp_path / "b"
    assert main(["bound", "pullup", "--target-deg", "30", "--coarse", "4", "--quiet",
                 "--out", str(out), "--compare", str(lqr_log)]) == 0
    text = capsys.readouterr().out
    data = json.loads((out / "bound-pullup-30deg-500fps-15000ft.json").read_text())
    assert f"rise 10-90 % {data['rise_time_s']:.3f} s" in text
    # the coarse bound is near the fine one (measured 0.534 s on the test's grid)
    assert 0.4 < data["rise_time_s"] < 0.7 and data["converged"], data["problems"]
    assert (out / "bound-pullup-30deg-500fps-15000ft.png").stat().st_size > 10_000
    assert read_run(data["replay"]["log"]).metadata["run"]["controller"] == "replay"


def test_replay_controller_refuses_a_missing_or_malformed_series(tmp_path, capsys):
    out = tmp_path / "never.mcap"
    for argv, said in (
            ([], "needs options t_s"),
            (["--option", "t_s=[0, 0.1]", "--option", "u=[[0.5, 0, 0]]"], "allowed: n+1 times"),
            (["--option", "t_s=[0, 0.1]", "--option", "u=[[0.5, 0, 0, 0]]",
              "--option", "start_s=-1"], "start_s = -1"),
            (["--plant", "pitch"], "no design model for plant 'pitch'")):
        man = ["pitch-step"] if "pitch" in argv else ["pullup"]
        assert main(["run", *man, "--controller", "replay", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert said in err and "\n" not in err, err
    assert not out.exists()
