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
    (["pitch-step"], ["cannot track theta", "--controller lmpc or blocking --plant pitch"]),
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
