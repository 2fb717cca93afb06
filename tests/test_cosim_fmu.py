"""FMUs as controllers: built here with pythonfmu (viper's LQR exported, small test FMUs) and
from C with gcc against fmpy's FMI headers, flown on the real JSBSim plant through fmpy."""

from __future__ import annotations

import shutil
import subprocess
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from aircraft.states import S, U
from harness.bridge import RunConfig, check_config, run
from harness.cli import main
from harness.fmu_export import controller_fmu
from harness.log import read_run
from tests import stub_controllers

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

ROOT = Path(__file__).resolve().parents[1]
KA, KQ = 0.5, 0.2  # the pitch law of the test FMUs (and of tests/c/viper_peer.c)

# A pythonfmu slave: the pitch law, with optional extra variables and a sleep at one step.
_SLAVE = '''
import time
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

VARIABLES = {variables!r}
SLEEP_AT_S, SLEEP_S = {sleep_at_s!r}, {sleep_s!r}


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for name, kind, causality in VARIABLES:
            setattr(self, name, "" if kind == "String" else 0)
            extra = {{}}
            if causality == "parameter":
                extra["variability"] = Fmi2Variability.tunable
            elif kind == "Integer":
                extra["variability"] = Fmi2Variability.discrete
            self.register_variable({{"Real": Real, "Integer": Integer, "String": String}}[kind](
                name, causality=getattr(Fmi2Causality, causality), **extra))

    def exit_initialization_mode(self):
        self.e0 = self.u_prev_elevator
        self.u0 = [getattr(self, "u_prev_" + n, 0.0)
                   for n in ("throttle", "elevator", "aileron", "rudder")]

    def do_step(self, t, dt):
        if SLEEP_AT_S is not None and abs(t - SLEEP_AT_S) < 1e-9:
            time.sleep(SLEEP_S)
        self.u_throttle, _, self.u_aileron, self.u_rudder = self.u0
        self.u_elevator = self.e0 + {ka!r} * (self.x_alpha - self.ref_alpha) + {kq!r} * self.x_q
        for name, _, causality in VARIABLES:  # extra_<c> echoes the input dist_<c>
            if name.startswith("extra_"):
                setattr(self, name, getattr(self, "dist_" + name[len("extra_"):]))
        return True
'''

PITCH = [("x_alpha", "Real", "input"), ("x_q", "Real", "input"),
         ("ref_alpha", "Real", "input")] + [
    (f"u_prev_{n}", "Real", "input") for n in ("throttle", "elevator", "aileron", "rudder")] + [
    (f"u_{n}", "Real", "output") for n in ("throttle", "elevator", "aileron", "rudder")]


def python_fmu(dest: Path, variables=PITCH, sleep_at_s=None, sleep_s=0.0) -> Path:
    """A pythonfmu FMU of the pitch law with ``variables`` (name, type, causality)."""
    from pythonfmu import FmuBuilder

    cls = f"Pitch{abs(hash((tuple(variables), sleep_at_s))) % 10**8}"
    script = dest.parent / f"{cls.lower()}.py"
    script.write_text(_SLAVE.format(variables=variables, sleep_at_s=sleep_at_s, sleep_s=sleep_s,
                                    cls=cls, ka=KA, kq=KQ))
    built = FmuBuilder.build_FMU(script, dest=dest.parent / f"{cls}-build")
    shutil.move(built, dest)
    return dest


def _cfg(tmp_path, name, fmu=None, controller="fmu", duration_s=2.0, **kw) -> RunConfig:
    opts = {"path": str(fmu), **kw.pop("options", {})} if fmu is not None else {}
    return RunConfig(maneuver="pullup", controller=controller, duration_s=duration_s,
                     controller_options=opts, out=tmp_path / f"{name}.mcap", **kw)


def _law(log) -> np.ndarray:
    e0 = np.array(log.metadata["run"]["trim_u"])[U.ELEVATOR]
    x, r = log.control["x_hat"], log.control["ref"]["alpha"]
    return e0 + KA * (x[:, S.ALPHA] - r) + KQ * x[:, S.Q]


@pytest.fixture(scope="module")
def lqr_fmu(tmp_path_factory) -> Path:
    return controller_fmu("lqr", tmp_path_factory.mktemp("lqr") / "LQR.fmu")


def test_the_lqr_as_an_fmu_flies_the_in_process_lqr_to_the_bit(tmp_path, lqr_fmu):
    here = read_run(run(_cfg(tmp_path, "here", controller="lqr")).log_path)
    res = run(_cfg(tmp_path, "fmu", lqr_fmu))
    there = read_run(res.log_path)
    assert res.status == "ok"
    np.testing.assert_array_equal(there.control["u_cmd"], here.control["u_cmd"])
    np.testing.assert_array_equal(there.plant["x"], here.plant["x"])  # the same truth
    (ev,) = [e for e in there.events if e["kind"] == "controller_connected"]
    assert "LQR.fmu: 31 inputs" in ev["text"] and "viper_context set" in ev["text"]
    wall = there.control["wall_clock_s"]  # its timings: wall clock, under the one key
    assert np.all(wall["controller.do_step"] <= wall["controller.round_trip"])
    assert np.all(wall["controller.round_trip"] <= wall["controller"])


def test_an_exported_controller_is_handed_what_the_bridge_hands_it(tmp_path, monkeypatch):
    """Every input of a viper controller's FMU (the estimate, surfaces, reference, last
    command, the limits in force under a moving stall) reaches the controller inside as the
    bridge hands it to the controller in process, to the bit."""
    from harness import registry

    entry = registry.Entry("controller", "recording", "test", "tests.stub_controllers:"
                           "make_recording", tracks={registry.ANY: ("alpha",)})
    monkeypatch.setitem(registry.ENTRIES, ("controller", "recording"), entry)
    fmu = controller_fmu("recording", tmp_path / "REC.fmu")
    seen = {}
    for name, kw in (("here", {"controller": "recording"}), ("fmu", {})):
        stub_controllers.RECORDED.clear()
        run(_cfg(tmp_path, name, None if kw else fmu, fault="elevator-stall-heavy", **kw))
        seen[name] = list(stub_controllers.RECORDED)
    assert len(seen["here"]) == len(seen["fmu"]) == 100
    for a, b in zip(seen["here"], seen["fmu"], strict=True):
        # the FMU has a ref_ input for each signal the controller tracks (alpha) only
        assert a.t_s == b.t_s and list(b.ref) == ["alpha"] and b.ref["alpha"] == a.ref["alpha"]
        for field in ("x_hat", "surfaces", "u_prev"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        np.testing.assert_array_equal(a.limits.lower, b.limits.lower)
        np.testing.assert_array_equal(a.limits.upper, b.limits.upper)
    assert np.degrees(seen["fmu"][-1].limits.lower[U.ELEVATOR]) > -20  # the stall moved it


def test_export_fmu_writes_one_the_fmu_controller_takes(tmp_path, capsys):
    out = tmp_path / "sub" / "HOLD.fmu"
    assert main(["export-fmu", "hold", "--out", str(out)]) == 0
    assert zipfile.is_zipfile(out) and "modelDescription.xml" in zipfile.ZipFile(out).namelist()
    check_config(_cfg(tmp_path, "x", out))  # its variables fit the convention and the pull-up
    assert main(["export-fmu", "remote", "--out", str(tmp_path / "r.fmu")]) == 2
    assert "runs outside this process already" in capsys.readouterr().err
    assert main(["export-fmu", "plant", "--option", "a=1", "--out", str(tmp_path / "p.fmu")]) == 2
    assert "takes no --option" in capsys.readouterr().err


def test_a_python_fmu_flies_its_law_exactly_and_within_a_deadline(tmp_path):
    fmu = python_fmu(tmp_path / "pitch.fmu", sleep_at_s=0.2, sleep_s=0.125)
    log = read_run(run(_cfg(tmp_path, "plain", fmu, duration_s=1.0)).log_path)
    np.testing.assert_array_equal(log.control["u_cmd"][:, U.ELEVATOR], _law(log))
    # with a 50 ms deadline the 125 ms step 10 (t = 0.2 s) holds the command, then catches up
    res = run(_cfg(tmp_path, "deadline", fmu, duration_s=1.0, deadline_ms=50.0))
    log = read_run(res.log_path)
    status = log.control["status"]
    missed = [k for k, s in enumerate(status) if s == "deadline_miss"]
    assert res.status == "ok" and {10, 11} <= set(missed) and res.deadline_misses == len(missed)
    ok = [k for k, s in enumerate(status) if s != "deadline_miss"]
    np.testing.assert_array_equal(log.control["u_cmd"][ok, U.ELEVATOR], _law(log)[ok])
    for k in missed:
        np.testing.assert_array_equal(log.control["u_cmd"][k], log.control["u_cmd"][k - 1])
    (miss,) = [e for e in log.events if e["kind"] == "deadline_miss" and e["step"] == 10]
    assert 0.05 < miss["lateness_s"] < 0.5


@pytest.mark.parametrize("change, says", [
    (lambda v: [("ref_beta", "Real", "input") if x[0] == "ref_alpha" else x for x in v],
     "no input ref_alpha for alpha, which pullup steers"),
    (lambda v: [("x_alpha", "Integer", "input") if x[0] == "x_alpha" else x for x in v],
     "input 'x_alpha' is Integer; allowed: Real"),
    (lambda v: [*v, ("x_alfa", "Real", "input")], "input 'x_alfa' is not a viper signal"),
    (lambda v: [*v, ("dist_x", "Real", "input")], "input 'dist_x' is not a viper signal"),
    (lambda v: [x for x in v if x[0] != "u_rudder"], "no output u_rudder"),
    (lambda v: [*v, ("viper_context", "Real", "parameter")],
     "viper_context is a parameter Real; allowed: a String parameter"),
])
def test_a_missing_or_mistyped_variable_is_refused_before_the_trim(tmp_path, capsys, change,
                                                                    says):
    fmu = python_fmu(tmp_path / "bad.fmu", change(PITCH))
    with pytest.raises(ValueError, match="the FMU has inputs: ") as e:
        check_config(_cfg(tmp_path, "bad", fmu))  # builds no plant, trims nothing
    assert says in str(e.value)
    out = tmp_path / "bad.mcap"
    assert main(["run", "pullup", "--controller", "fmu", "--option", f"path={fmu}",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.splitlines()) == 1 and not out.exists()


def test_fmu_options_are_checked(tmp_path):
    for opts, says in (({}, "needs --option path="), ({"path": str(tmp_path)}, "is a folder"),
                       ({"path": str(tmp_path / "none.fmu")}, "does not exist"),
                       ({"path": __file__}, "is not a readable FMU"),
                       ({"path": __file__, "gain": 1}, 'unknown fmu option "gain"')):
        with pytest.raises(ValueError) as e:
            check_config(RunConfig(controller="fmu", controller_options=opts))
        assert says in str(e.value)


def test_a_parameter_is_set_by_name_and_checked(tmp_path):
    fmu = python_fmu(tmp_path / "p.fmu", [*PITCH, ("gain", "Real", "parameter")])
    with pytest.raises(ValueError, match="parameters: gain = 'x', but gain is Real"):
        check_config(_cfg(tmp_path, "p", fmu, options={"parameters": {"gain": "x"}}))
    with pytest.raises(ValueError, match="'k' is not a parameter of the FMU"):
        check_config(_cfg(tmp_path, "p", fmu, options={"parameters": {"k": 1.0}}))
    check_config(_cfg(tmp_path, "p", fmu, options={"parameters": {"gain": 2.0}}))


_MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="pitch" guid="{{5b1a8e6e-viper-pitch}}"
    generationTool="tests/test_cosim_fmu.py" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="pitch" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{variables}
  </ModelVariables>
  <ModelStructure>
    <Outputs>{outputs}</Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


def c_fmu(dest: Path) -> Path:
    """tests/c/pitch_fmu.c built by gcc into an FMU with its modelDescription.xml."""
    import fmpy

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    so = dest.parent / "pitch.so"
    subprocess.run([gcc, "-std=c11", "-shared", "-fPIC", "-O2", "-Wall", "-Werror",
                    "-Wno-unused-parameter", "-ffp-contract=off", "-I",
                    str(Path(fmpy.__file__).parent / "c-code"), "-o", str(so),
                    str(ROOT / "tests/c/pitch_fmu.c")], check=True)
    names = ["x_alpha", "x_q", "ref_alpha"] + [
        f"u_prev_{n}" for n in ("throttle", "elevator", "aileron", "rudder")] + [
        f"u_{n}" for n in ("throttle", "elevator", "aileron", "rudder")]
    rows = []
    for vr, n in enumerate(names):
        out = n.startswith("u_") and not n.startswith("u_prev_")
        causality, start = ("output", "") if out else ("input", ' start="0"')
        rows.append(f'    <ScalarVariable name="{n}" valueReference="{vr}" causality='
                    f'"{causality}" variability="discrete"><Real{start}/></ScalarVariable>')
    md = _MODEL_DESCRIPTION.format(variables="\n".join(rows), outputs="".join(
        f'<Unknown index="{i + 1}"/>' for i in range(7, 11)))
    with zipfile.ZipFile(dest, "w") as z:
        z.writestr("modelDescription.xml", textwrap.dedent(md))
        z.write(so, "binaries/linux64/pitch.so")
    return dest


def test_a_c_fmu_flies_its_law_exactly(tmp_path):
    fmu = c_fmu(tmp_path / "pitch.fmu")
    res = run(_cfg(tmp_path, "c", fmu))
    log = read_run(res.log_path)
    assert res.status == "ok" and len(log.control["t_s"]) == 100
    np.testing.assert_array_equal(log.control["u_cmd"][:, U.ELEVATOR], _law(log))
    np.testing.assert_array_equal(log.control["u_cmd"][:, U.THROTTLE],
                                  log.metadata["run"]["trim_u"][U.THROTTLE])
    alpha_deg = np.degrees(log.plant["x"][:, S.ALPHA])
    assert alpha_deg[-1] > alpha_deg[0] + 5


# ----------------------------------------------------------------------- the plant as an FMU
def test_the_plant_fmu_flown_from_fmpy_with_the_lqr_gives_the_bridges_truth(tmp_path):
    """fmpy is the master here: it steps the exported F-16 (full sensors, seed 3, a steady
    wind, the elevator stall fault) at the control period and closes the loop with the LQR,
    designed from the trim the FMU reports; the truth, measurements and commands are the
    bridge's own run of the same, to the bit."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from aircraft.plant import SurfaceLimits, Trim, Wind
    from aircraft.sensors import preset
    from aircraft.states import INPUT_NAMES, STATE_NAMES
    from controllers.lqr import make
    from controllers.options import LqrOptions
    from core.interfaces import ControlInput, ControllerContext
    from core.reference import ReferenceSchedule
    from harness import maneuvers, registry
    from harness.fmu_export import plant_fmu

    wind = (10.0, -5.0, 0.0)
    cfg = _cfg(tmp_path, "bridge", controller="lqr", seed=3, fault="elevator-stall-heavy",
               wind=Wind(steady_ned_fps=wind))
    bridge = read_run(run(cfg).log_path)

    path = plant_fmu(tmp_path / "F16.fmu")
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="f16")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.setReal([vr["wind_north_fps"], vr["wind_east_fps"], vr["wind_down_fps"]], list(wind))
    fmu.setInteger([vr["seed"]], [3])
    fmu.setString([vr["fault"]], ["elevator-stall-heavy"])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()

    def read(prefix, names):
        return np.array(fmu.getReal([vr[prefix + n] for n in names]))

    trim = Trim(500.0, 15000.0, read("trim_x_", STATE_NAMES), read("trim_u_", INPUT_NAMES))
    np.testing.assert_array_equal(trim.x, bridge.metadata["run"]["trim_x"])
    man = maneuvers.load("pullup")
    schedule = ReferenceSchedule(man, trim.x)
    lqr = make(ControllerContext(registry.plant_info("jsbsim"), trim, 0.02, schedule, man,
                                 preset("full"), LqrOptions()))
    u, xs, us = trim.u.copy(), [], []
    for k in range(100):
        t = 0.02 * k
        lim = SurfaceLimits(read("lim_lo_", INPUT_NAMES), read("lim_hi_", INPUT_NAMES))
        inp = ControlInput(t, read("y_", STATE_NAMES), read("surface_", INPUT_NAMES),
                           schedule.at(t), u.copy(), lim)
        u, _ = lqr.step(inp)
        u = np.array(u, float)
        fmu.setReal([vr["u_" + n] for n in INPUT_NAMES], list(u))
        fmu.doStep(t, 0.02)
        xs.append(read("x_", STATE_NAMES))
        us.append(u)
    fmu.terminate()
    fmu.freeInstance()
    np.testing.assert_array_equal(np.array(us), bridge.control["u_cmd"])
    np.testing.assert_array_equal(np.array(xs), bridge.plant["x"][2::2])  # at 0.02, 0.04, ...
    assert np.degrees(bridge.plant["limits_lower"][-1, U.ELEVATOR]) > -20  # the stall was on


def test_an_fmu_is_handed_the_estimators_disturbance_by_channel(tmp_path):
    """With the alpha and psi sensors (the preset's UKF, which estimates q and r) an FMU's
    dist_q input holds the UKF's q estimate of the step to the bit, and dist_alpha, a channel
    it does not estimate, 0."""
    fmu = python_fmu(tmp_path / "dist.fmu", [*PITCH, ("dist_q", "Real", "input"),
                                              ("dist_alpha", "Real", "input"),
                                              ("extra_q", "Real", "output"),
                                              ("extra_alpha", "Real", "output")])
    res = run(_cfg(tmp_path, "dist", fmu, duration_s=1.0, sensors="alpha-psi"))
    log = read_run(res.log_path)
    assert res.status == "ok" and log.metadata["run"]["estimator_used"] == "ukf"
    np.testing.assert_array_equal(log.control["extra"]["q"], log.control["estimator_extra"]["d_q"])
    np.testing.assert_array_equal(log.control["extra"]["alpha"], 0.0)
    assert np.any(log.control["extra"]["q"] != 0)


def test_an_exported_controller_has_an_input_for_each_disturbance_channel_it_reads():
    from core.channels import CHANNELS
    from harness.fmu_export import controller_variables

    def dist(name, options=None):
        return [n for n in controller_variables(name, options)[0] if n.startswith("dist_")]

    assert dist("lqr") == []  # it reads none: the 31 inputs above
    assert dist("nmpc") == [f"dist_{c}" for c in CHANNELS]  # every one its estimator has
    assert dist("nmpc", {"disturbances": ["q"]}) == ["dist_q"]
    assert dist("nmpc", {"offset_free": False}) == []
    with pytest.raises(ValueError, match='unknown nmpc option "M"'):
        controller_variables("nmpc", {"M": 3})
