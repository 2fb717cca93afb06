"""The registry: what it says fits is what the code does, and a run that cannot fly is refused
before anything is trimmed, with one line naming what would work."""

from __future__ import annotations

import json

import pytest

from aircraft.sensors import PRESETS
from aircraft.states import N_X
from controllers import lqr
from controllers.designs import DESIGNS
from harness import maneuvers, registry
from harness.cli import main


@pytest.mark.parametrize("args, said", [
    # lqr tracks alpha, beta, phi, vt on the JSBSim F-16; theta is tracked on the pitch model
    (["pitch-step", "--controller", "lqr"], ["cannot track theta",
                                             "--controller lmpc or blocking --plant pitch"]),
    # herbst rolls to 80 deg of bank: the longitudinal model has no phi
    (["herbst", "--plant", "linear"], ["does not model phi", "no lateral axis",
                                       "--plant jsbsim"]),
    # lmpc holds aileron and rudder at trim (today it would abort at 10 s)
    (["herbst", "--controller", "lmpc"], ["cannot track phi", "no lateral control",
                                          "--controller lqr"]),
    (["pullup", "--sensors", "alpha-psi", "--estimator", "passthrough"],
     ["'passthrough' does not work with sensor preset 'alpha-psi'", "full, truth"]),
])
def test_incompatible_runs_are_refused_in_one_line(tmp_path, capsys, args, said):
    out = tmp_path / "never.mcap"
    assert main(["run", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for text in said:
        assert text in err[0]
    assert not out.exists()


def test_what_the_registry_says_a_controller_tracks_is_what_its_design_tracks():
    """The entries' ``tracks`` against the code: each design model of lmpc and blocking at a
    real trim of a plant of that airframe, and the signals the LQR accepts."""
    for c in ("lmpc", "lmpc-fd", "blocking"):
        for airframe, signals in registry.get("controller", c).tracks.items():
            plant = next(p for p in registry.names("plant")
                         if registry.plant_info(p).airframe == airframe)
            man = maneuvers.load("pitch-step" if airframe == "pitch" else "pullup")
            trim = registry.build("plant", plant, dt_s=0.01).trim(man.vt_fps, man.alt_ft)
            assert set(DESIGNS[airframe](trim).tracked) == set(signals), (c, airframe)
    assert set(registry.get("controller", "lqr").tracks["f16-6dof"]) == lqr.ALLOWED_REFS


def test_every_entry_loads_and_names_agree_with_the_code():
    for kind in registry.KINDS:
        for name in registry.names(kind):
            assert callable(registry.load(kind, name)), (kind, name)
    for name in registry.names("plant"):
        assert registry.load("plant", name).name == name
    assert registry.names("sensors") == list(PRESETS)
    # passthrough fits exactly the presets that measure every state
    fits = set(registry.get("estimator", "passthrough").sensors)
    assert fits == {n for n, p in PRESETS.items() if len(p.measured) == N_X}


def test_list_shows_what_flies_what(capsys):
    assert main(["list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["maneuvers"]["herbst"]["flown_by"] == [["lqr", "jsbsim"], ["nmpc", "jsbsim"],
                                                       ["smpc", "jsbsim"], ["smpc-fd", "jsbsim"]]
    assert ["blocking", "pitch"] in data["maneuvers"]["pitch-step"]["flown_by"]
    assert ["lmpc-fd", "linear"] in data["maneuvers"]["pullup"]["flown_by"]
    assert data["controllers"]["lqr"]["tracks"] == {"jsbsim": ["alpha", "beta", "phi", "vt"]}
    assert data["plants"]["linear"]["lateral"] is False
    assert data["sensor presets"]["alpha-psi"] == {
        "description": "alpha and psi only (dissertation 5.3), surfaces",
        "target": "aircraft.sensors:Sensors", "estimator": "ukf", "estimator_available": True}
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    assert ("steers alpha, phi; flown by: lqr on jsbsim; nmpc on jsbsim; smpc on jsbsim; "
            "smpc-fd on jsbsim") in text


def test_each_controller_flies_with_its_estimator_unless_the_run_names_one():
    """given > the controller's preference > the sensor preset's default; the NMPCs get the
    UKF with any sensors, a controller that reads no estimate only the passthrough, and the
    UKF (a model of the 6-DOF F-16) no other airframe."""
    pullup = maneuvers.load("pullup")
    for c in ("nmpc", "smpc", "smpc-fd"):
        for sensors in ("full", "truth", "alpha-psi"):
            assert registry.check(pullup, c, "jsbsim", sensors) == "ukf", (c, sensors)
        assert registry.check(pullup, c, "jsbsim", "full", "passthrough") == "passthrough"
    assert registry.check(pullup, "lqr", "jsbsim", "full") == "passthrough"  # the preset's
    assert registry.check(pullup, "lqr", "jsbsim", "alpha-psi") == "ukf"
    assert registry.check(pullup, "hold", "jsbsim", "full") == "passthrough"
    with pytest.raises(ValueError, match="controller 'hold' does not work with estimator 'ukf'"):
        registry.check(pullup, "hold", "jsbsim", "full", "ukf")
    with pytest.raises(ValueError, match=r"estimator 'ukf' models airframe f16-6dof only, not "
                                         r"plant 'linear'.*--estimator passthrough"):
        registry.check(pullup, "lmpc", "linear", "full", "ukf")


def test_a_controller_reads_only_the_disturbance_its_estimator_estimates(tmp_path):
    """The NMPC reads what its estimator estimates (the UKF's channels follow the sensors);
    an explicit channel the estimator does not estimate is refused before the trim."""
    from harness.bridge import RunConfig, check_config, run

    def read(**kw):
        return check_config(RunConfig(controller="nmpc", **kw)).controller_options.read

    assert read(sensors="full") == ("alpha", "beta", "p", "q", "r")
    assert read(sensors="alpha-psi") == ("q", "r")
    assert read(sensors="full", estimator="passthrough") == ()
    assert read(sensors="full", controller_options={"offset_free": False}) == ()
    cfg = RunConfig(controller="nmpc", sensors="alpha-psi", out=tmp_path / "never.mcap",
                    controller_options={"disturbances": ["alpha", "q"]})
    with pytest.raises(ValueError, match=r"reads the disturbance channel\(s\) alpha .*estimator "
                                         r"'ukf' does not estimate with sensor preset "
                                         r"'alpha-psi' \(it estimates: q, r\)"):
        run(cfg)
    assert not cfg.out.exists()
    cfg.estimator_options = {"disturbances": ["alpha", "q", "r"]}
    assert check_config(cfg).controller_options.read == ("alpha", "q")


def test_the_default_run_is_the_nmpc_with_its_ukf_and_says_so(tmp_path, capsys):
    out = tmp_path / "default.mcap"
    main(["run", "pullup", "--duration", "0.1", "--out", str(out)])
    text = capsys.readouterr().out
    assert "flown: nmpc with the ukf estimator on jsbsim, sensors full" in text, text
    assert main(["list"]) == 0
    assert "lateral; estimator ukf" in capsys.readouterr().out
