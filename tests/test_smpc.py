"""The scenario MPC (chapter 6) on JSBSim: herbst, the stall load, non-anticipativity."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.nmpc_options import SCENARIO_SETS, NmpcOptions, scenario_set
from controllers.rti import scenario_tree
from harness.bridge import RunConfig, run
from harness.log import read_run
from harness.metrics import run_metrics

TABLES = {"aero": "tables"}


@pytest.fixture(scope="module")
def stalled(tmp_path_factory):
    out = tmp_path_factory.mktemp("smpc") / "herbst-stall.mcap"
    res = run(RunConfig(maneuver="herbst", controller="smpc", sensors="full", estimator="ukf",
                        fault="elevator-stall-heavy", controller_options=TABLES, out=out))
    assert res.status == "ok", res.reason
    return read_run(res.log_path)


def test_herbst_under_the_stall_load_meets_its_criteria_inside_the_limits(stalled):
    m = run_metrics(stalled)
    assert all(c["passed"] for c in m["criteria"].values()), m["criteria"]
    assert m["limit_violations"]["count"] == 0  # the surfaces never outside the limits in force
    assert m["criteria"]["heading_change_min_deg"]["value"] >= 180.0
    assert m["criteria"]["beta_abs_max_deg"]["value"] <= 3.0


def test_one_first_move_for_every_scenario(stalled):
    """Non-anticipativity: every scenario's plan starts with the same command, every step."""
    spread = np.asarray(stalled.control["extra"]["first_move_spread"], float)
    assert spread.size == len(stalled.control["t_s"])
    assert np.nanmax(spread) < 1e-9


def test_herbst_fault_free_meets_its_criteria(tmp_path):
    res = run(RunConfig(maneuver="herbst", controller="smpc", sensors="full", estimator="ukf",
                        controller_options=TABLES, out=tmp_path / "h.mcap"))
    m = run_metrics(read_run(res.log_path))
    assert all(c["passed"] for c in m["criteria"].values()), m["criteria"]
    assert m["limit_violations"]["count"] == 0


def test_the_tree_shares_what_is_known_and_weights_by_probability():
    t = scenario_tree([0.25, 0.5, 0.25], 1, 8)
    assert t.leaves == 3 and np.all(t.var_block[:, 0] == 0)  # one first move
    assert len(set(t.var_block[:, 1])) == 3  # then each scenario its own
    assert t.probabilities.sum() == pytest.approx(1.0)
    t2 = scenario_tree([0.5, 0.5], 2, 4)
    assert t2.leaves == 4
    assert t2.var_block[0, 1] == t2.var_block[1, 1] != t2.var_block[2, 1]  # shared by branch
    assert sum(sc.probability for sc in SCENARIO_SETS[9]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="sum to 1"):
        scenario_set([{"probability": 0.4}, {"probability": 0.4}], ("q",))
    with pytest.raises(ValueError, match="needs solver daqp"):
        NmpcOptions(scenarios=3, solver="hpipm")
