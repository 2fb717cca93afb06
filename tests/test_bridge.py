"""The bridge on the real JSBSim plant: lockstep timing, seeding, delay, aborts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aircraft.states import DEG, S
from harness import maneuvers, registry
from harness.bridge import RunConfig, run
from harness.cli import main
from harness.log import read_run
from harness.metrics import run_metrics
from tests import stub_controllers


def _cfg(tmp_path, name="run", **kw) -> RunConfig:
    kw.setdefault("controller", "hold")
    kw.setdefault("duration_s", 1.0)
    return RunConfig(maneuver="pullup", out=tmp_path / f"{name}.mcap", **kw)


@pytest.mark.parametrize("period_s, k", [(0.02, 2), (0.05, 5)])
def test_controller_runs_exactly_every_k_plant_steps(tmp_path, period_s, k):
    res = run(_cfg(tmp_path, control_period_s=period_s))
    log = read_run(res.log_path)
    n = 100  # 1 s at 100 Hz
    assert res.status == "ok" and res.plant_steps == n
    assert len(log.plant["t_s"]) == n + 1  # the initial state, then one per step
    np.testing.assert_allclose(np.diff(log.plant["t_s"]), 0.01, atol=1e-9)
    assert len(log.control["t_s"]) == n // k
    np.testing.assert_allclose(log.control["t_s"], np.arange(n // k) * period_s, atol=1e-9)


def test_same_seed_same_log_other_seed_other_noise(tmp_path):
    a = read_run(run(_cfg(tmp_path, "a", seed=3)).log_path)
    b = read_run(run(_cfg(tmp_path, "b", seed=3)).log_path)
    c = read_run(run(_cfg(tmp_path, "c", seed=4)).log_path)
    for key in ("x", "surfaces", "u_cmd"):
        np.testing.assert_array_equal(a.plant[key], b.plant[key])
    np.testing.assert_array_equal(a.control["meas_x"], b.control["meas_x"])
    assert not np.array_equal(a.control["meas_x"], c.control["meas_x"])


def test_one_period_delay_shifts_the_command_by_one_period(tmp_path, stub):
    name = stub("step", 0.2)
    now = read_run(run(_cfg(tmp_path, "now", controller=name)).log_path)
    late = read_run(run(_cfg(tmp_path, "late", controller=name, delay_periods=1)).log_path)

    def first_change(log):
        du = np.abs(log.plant["u_cmd"][:, 1] - log.plant["u_cmd"][0, 1])
        return log.plant["t_s"][np.argmax(du > 1e-9)]

    # the command computed at 0.2 s is held from the step ending at 0.21 s, or one period later
    assert first_change(now) == pytest.approx(0.21)
    assert first_change(late) == pytest.approx(0.23)


@pytest.mark.parametrize("action, reason", [("nan", "FloatingPointError"),
                                            ("raise", "solver exploded")])
def test_aborted_run_leaves_a_readable_log_up_to_the_failure(tmp_path, stub, action, reason):
    res = run(_cfg(tmp_path, controller=stub(action, 0.5)))
    assert res.status == "aborted" and reason in res.reason
    log = read_run(res.log_path)
    assert log.plant["t_s"][-1] == pytest.approx(0.5)
    assert [e["kind"] for e in log.events][-1] == "run_aborted"
    assert log.metadata["outcome"]["status"] == "aborted"


def test_ctrl_c_still_finalises_the_log(tmp_path, stub):
    cfg = _cfg(tmp_path, controller=stub("interrupt", 0.3))
    with pytest.raises(KeyboardInterrupt):
        run(cfg)
    log = read_run(cfg.out)
    assert log.metadata["outcome"]["status"] == "aborted"
    assert "Ctrl-C" in log.metadata["outcome"]["reason"]
    assert log.plant["t_s"][-1] == pytest.approx(0.3)


def test_realtime_mode_paces_to_the_wall_clock(tmp_path):
    res = run(_cfg(tmp_path, duration_s=0.3, realtime=True))
    assert res.wall_s >= 0.3 and res.deadline_misses == 0


def test_the_bridge_times_each_step_itself_and_logs_the_estimators_account(tmp_path,
                                                                          monkeypatch):
    """controller_time_s is the wall clock around the call, so it can only exceed what the
    controller measures inside it (the LQR's solve_time_s); the estimator's diagnostics and
    events land in the log beside the controller's."""
    entry = registry.Entry("estimator", "reporting", "test", "tests.stub_controllers:reporting",
                           sensors=("full",))
    monkeypatch.setitem(registry.ENTRIES, ("estimator", "reporting"), entry)
    monkeypatch.setattr(stub_controllers, "reporting", stub_controllers.make_estimator(0.2),
                        raising=False)
    res = run(_cfg(tmp_path, controller="lqr", estimator="reporting", duration_s=0.5))
    log = read_run(res.log_path)
    c = log.control
    assert np.all(c["controller_time_s"] >= c["solve_time_s"]) and np.all(c["solve_time_s"] > 0)
    assert np.all(c["estimator_time_s"] > 0)
    np.testing.assert_array_equal(c["estimator_extra"]["steps"], np.arange(1, 26))
    assert c["estimator_status"] == ["ok"] * 10 + ["reset"] * 15
    assert [e["t_s"] for e in log.events if e["kind"] == "estimator_reset"] == [0.2]
    m = run_metrics(log)["compute"]
    assert m["timed_by"] == "bridge"
    assert m["solve_time_median_ms"] == pytest.approx(np.median(c["controller_time_s"]) * 1e3)
    assert log.metadata["run"]["estimator_used"] == "reporting"


def test_the_log_holds_the_maneuver_as_flown(tmp_path, capsys):
    """The maneuver's references resolved with the trim (rad) and its criteria are in the
    log: metrics checks the criteria from there, even after the maneuver file changed."""
    man = tmp_path / "climb-check.toml"
    man.write_text(maneuvers.SHIPPED_DIR.joinpath("pullup.toml").read_text())
    out = tmp_path / "run.mcap"
    # exit 4: hold never settles on the target, so settling_time_max_s fails
    assert main(["run", str(man), "--controller", "hold", "--duration", "1",
                 "--target-deg", "20", "--out", str(out)]) == 4
    man.write_text(man.read_text().replace("alpha_max_deg = 45.0", "alpha_max_deg = 1.0"))
    log = read_run(out)
    flown = log.metadata["maneuver"]
    alpha0 = log.metadata["run"]["trim_x"][S.ALPHA]
    assert flown["references"]["alpha"] == {"interp": "step", "times_s": [0.0, 1.0, 6.0],
                                            "values": [alpha0, 20 * DEG, alpha0]}
    assert flown["criteria"] == {"alpha_max_deg": 45.0, "settling_time_max_s": 3.0}
    capsys.readouterr()
    assert main(["metrics", str(out), "--json"]) == 4
    c = json.loads(capsys.readouterr().out)["criteria"]
    assert c["alpha_max_deg"]["limit"] == 45.0 and c["alpha_max_deg"]["passed"]
    assert not c["settling_time_max_s"]["passed"]
