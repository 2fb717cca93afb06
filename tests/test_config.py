"""Maneuvers, faults, sensors and the bridge's refusals: the parts that need no plant."""

from __future__ import annotations

import numpy as np
import pytest

from aircraft.plant import PlantState
from aircraft.sensors import Sensors
from aircraft.states import DEG, N_U, N_X, S, U
from core.reference import ReferenceSchedule
from harness import faults, maneuvers
from harness.bridge import RunConfig, run, steps_per_period
from harness.cli import main


def test_pullup_reference_steps_at_1_and_6_s():
    trim_x = np.zeros(N_X)
    trim_x[S.ALPHA] = 4.1 * DEG
    ref = ReferenceSchedule(maneuvers.load("pullup"), trim_x)
    assert ref.value("alpha", 0.99) == pytest.approx(4.1 * DEG)
    assert ref.value("alpha", 1.0) == pytest.approx(30 * DEG)
    assert ref.value("alpha", 5.99) == pytest.approx(30 * DEG)
    assert ref.value("alpha", 6.0) == pytest.approx(4.1 * DEG)
    retargeted = maneuvers.load("pullup").with_target("alpha", 45 * DEG)
    assert ReferenceSchedule(retargeted, trim_x).value("alpha", 3.0) == pytest.approx(
        45 * DEG)


def test_herbst_reference_is_linear_between_breakpoints():
    ref = ReferenceSchedule(maneuvers.load("herbst"), np.zeros(N_X))
    assert ref.value("phi", 1.5) == pytest.approx(40 * DEG)  # 0 at 1 s to 80 deg at 2 s
    assert ref.value("beta", 7.0) == 0.0


def test_maneuver_errors_name_the_value(tmp_path):
    bad = tmp_path / "m.toml"
    bad.write_text('name = "x"\nduration_s = 5\n[reference.alpha_rad]\npoints = [[0, 1]]\n')
    with pytest.raises(ValueError, match="alpha_rad"):
        maneuvers.load(str(bad))
    bad.write_text('name = "x"\nduration_s = 5\n[reference.alpha_deg]\npoints = [[0, 1]]\n'
                   '[criteria]\nlooks_good = 1\n')
    with pytest.raises(ValueError, match="unknown criterion 'looks_good'; allowed: alpha_max_deg"):
        maneuvers.load(str(bad))
    with pytest.raises(ValueError, match=r"unknown maneuver .loop.; allowed: .*pullup"):
        maneuvers.load("loop")


def test_stall_limit_moves_with_time_and_stuck_holds_position():
    f = faults.load("elevator-stall")
    lower = [f.limits(t, np.zeros(N_U)).lower[U.ELEVATOR] / DEG for t in (1.0, 2.0, 3.0, 6.0)]
    assert lower == pytest.approx([-25.0, -14.0, -13.5, -25.0])
    s = faults.load("aileron-stuck")
    surf = np.array([0.5, 0.0, 0.1, 0.0])
    assert s.limits(2.9, surf).upper[U.AILERON] == pytest.approx(21.5 * DEG)
    lim = s.limits(3.0, surf)
    assert lim.lower[U.AILERON] == lim.upper[U.AILERON] == pytest.approx(0.1)
    # once stuck it stays where it was at the start, wherever the actuator is reported later
    assert s.limits(4.0, np.zeros(N_U)).upper[U.AILERON] == pytest.approx(0.1)
    kinds = [k for k, _ in s.transitions(2.0)] + [k for k, _ in s.transitions(3.5)]
    assert kinds == ["fault_start"]


def test_sensor_noise_is_seeded_and_presets_mask_states():
    truth = PlantState(0.0, np.arange(N_X, dtype=float), np.zeros(N_U))
    a, b = Sensors("full", 7).measure(truth), Sensors("full", 7).measure(truth)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, Sensors("full", 8).measure(truth).x)
    m = Sensors("alpha-psi", 1).measure(truth)
    assert set(np.flatnonzero(np.isfinite(m.x))) == {S.ALPHA, S.PSI}
    np.testing.assert_array_equal(Sensors("truth", 1).measure(truth).x, truth.x)


def test_control_period_must_be_whole_plant_steps():
    assert steps_per_period(100.0, 0.02) == 2
    assert steps_per_period(120.0, 1 / 40) == 3
    with pytest.raises(ValueError, match="not a whole number of plant steps"):
        steps_per_period(100.0, 0.015)
    with pytest.raises(ValueError, match=">= 100 Hz"):
        steps_per_period(50.0, 0.02)


@pytest.mark.parametrize("cfg, match", [
    (RunConfig(controller="pid"), "unknown controller 'pid'"),
    (RunConfig(plant="x-plane"), "unknown plant 'x-plane'"),
    (RunConfig(control_period_s=0.013), "not a whole number"),
    (RunConfig(fault="wing-off"), "unknown fault 'wing-off'"),
    (RunConfig(sensors="radar"), "unknown sensor preset 'radar'"),
    (RunConfig(target_deg=60.0), "outside the aerodynamic tables"),
    (RunConfig(sensors="alpha-psi", estimator="passthrough"),
     "estimator 'passthrough' does not work with sensor preset 'alpha-psi'"),
])
def test_run_refuses_bad_configs_before_flying(cfg, match, tmp_path):
    cfg.out = tmp_path / "never.mcap"
    with pytest.raises(ValueError, match=match):
        run(cfg)
    assert not cfg.out.exists()


def test_cli_bad_input_is_one_line_and_nonzero(capsys):
    assert main(["run", "pullup", "--controller", "pid"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown controller 'pid'" in err[0] and "allowed:" in err[0]
    with pytest.raises(SystemExit) as e:
        main(["run", "pullup", "--duration", "-3"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'-3' s is out of range; allowed: > 0 and <= 3600 s" in err[0]
