"""Every subcommand against what a user can type or point it at: no traceback, ever.

A table of bad inputs (names, numbers, missing / empty / truncated / non-MCAP files, folders,
paths under regular files, read-only targets) for every subcommand, then property-based
fuzzing (hypothesis) of the numeric options and of maneuver and fault TOML files. Each bad
input must exit 2 with one line on stderr naming the bad value, and leave nothing behind; a
run that started may end otherwise (3, 4) but then leaves a finalised, readable log.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from harness.cli import EXIT_ABORTED, EXIT_USAGE, main
from harness.log import read_run
from harness.metrics import CRITERIA

#: A run that trims and flies in well under a second (no criteria: it exits 0).
QUICK = ["pitch-step", "--plant", "pitch", "--controller", "lmpc", "--duration", "0.3"]
#: The same on the JSBSim F-16, flying open loop (any maneuver fits: hold tracks nothing).
OPEN_LOOP = ["--controller", "hold", "--duration", "0.05", "--vt", "500", "--alt", "15000"]


def _main(argv: list[str]) -> tuple[int, str, str]:
    """``main(argv)`` in-process: (exit code, stdout, stderr); argparse's exits included."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def _tree(root: Path) -> dict[str, int]:
    """Every file and folder under ``root`` with its size (folders: -1)."""
    return {str(p.relative_to(root)): (p.stat().st_size if p.is_file() else -1)
            for p in root.rglob("*")}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, str]:
    """The things a user may point a command at, in one folder."""
    root = tmp_path_factory.mktemp("world")
    good = root / "good.mcap"
    code, _, err = _main(["run", *QUICK, "--out", str(good), "-q"])
    assert code == 0, err
    data = good.read_bytes()
    (root / "empty.mcap").write_bytes(b"")
    (root / "text.mcap").write_text("not a log\n")
    (root / "torn.mcap").write_bytes(data[: len(data) // 2])
    (root / "magic.mcap").write_bytes(data[:8])  # MCAP's magic bytes, then nothing
    (root / "folder").mkdir()
    (root / "folder.mcap").mkdir()
    (root / "file.txt").write_text("a regular file\n")
    (root / "empty.toml").write_text("")
    (root / "broken.toml").write_text("name = \n[[[")
    (root / "binary.toml").write_bytes(b"\xff\xfe\x00name")
    (root / "folder.toml").mkdir()
    (root / "fault.toml").write_text('[[limit]]\nsurface = "flap"\nbound = "upper"\n'
                                     "points_deg = [[0, 1], [1, 2]]\n")
    if os.geteuid() == 0:  # root writes through any mode bits: /proc refuses new files anyway
        ro = Path("/proc")
    else:
        ro = root / "readonly"
        ro.mkdir()
        ro.chmod(0o555)
    return {"root": str(root), "ro": str(ro),
            **{p.name.replace(".", "_"): str(p) for p in root.iterdir()}}


#: (id, argv with {placeholders} from ``world``, what the one line must name)
BAD = [
    # ---- no command, unknown command, unknown option
    ("no-command", "", "COMMAND"),
    ("unknown-command", "fly pullup", "'fly'"),
    ("unknown-option", "--bogus", "--bogus"),
    # ---- run: names
    ("run-maneuver", "run nope", "'nope'"),
    ("run-controller", "run pullup --controller pid", "'pid'"),
    ("run-plant", "run pullup --plant x-plane", "'x-plane'"),
    ("run-sensors", "run pullup --sensors radar", "'radar'"),
    ("run-estimator", "run pullup --estimator kalman", "'kalman'"),
    ("run-fault", "run pullup --fault wing-off", "'wing-off'"),
    ("run-misfit", "run herbst --plant linear", "plant 'linear'"),
    ("run-estimator-option", "run pullup --estimator-option initial_error=0", "initial_error"),
    # ---- run: numbers
    ("run-vt-nan", "run pullup --vt nan", "'nan'"),
    ("run-vt-negative", "run pullup --vt -5", "'-5'"),
    ("run-vt-inf", "run pullup --vt inf", "'inf'"),
    ("run-vt-overflow", "run pullup --vt 1e400", "'1e400'"),
    ("run-vt-text", "run pullup --vt fast", "'fast'"),
    ("run-vt-huge", "run pullup --controller hold --vt 1e9", "1000000000.0"),
    ("run-alt-huge", "run pullup --controller hold --alt 1e7", "10000000.0"),
    ("run-alt-negative", "run pullup --controller hold --alt -1e5", "-100000.0"),
    ("run-duration-zero", "run pullup --duration 0", "'0'"),
    ("run-duration-huge", "run pullup --duration 1e9", "'1e9'"),
    ("run-target-outside", "run pullup --target-deg 60", "60"),
    ("run-target-no-alpha", "run pitch-step --plant pitch --controller lmpc --target-deg 10",
     "alpha"),
    ("run-seed-negative", "run pullup --seed -1", "'-1'"),
    ("run-seed-fraction", "run pullup --seed 1.5", "'1.5'"),
    ("run-seed-huge", "run pullup --seed 99999999999", "'99999999999'"),
    ("run-plant-rate-slow", "run pullup --plant-rate 50", "'50'"),
    ("run-plant-rate-huge", "run pullup --plant-rate 1e12", "'1e12'"),
    ("run-period-fraction", "run pullup --control-period 0.015", "0.015"),
    ("run-period-negative", "run pullup --control-period -0.02", "'-0.02'"),
    ("run-turbulence", "run pullup --turbulence 9", "invalid choice: 9"),
    ("run-wind-short", "run pullup --wind 1 2", "--wind"),
    ("run-gust-length", "run pullup --gust 0 0 10 1 0", "--gust duration 0"),
    ("run-gust-start", "run pullup --gust 0 0 10 -1 1", "--gust start -1"),
    ("run-moment-nan", "run pullup --moment-disturbance nan 0 0", "'nan'"),
    ("run-moment-linear", "run pullup --plant linear --controller lmpc "
     "--moment-disturbance 1 0 0", "moment disturbance"),
    # ---- run: options
    ("run-option-no-value", "run pullup --option N", "'N'"),
    ("run-option-no-key", "run pullup --option =3", "'=3'"),
    ("run-option-nan", "run pullup --option N=NaN", "'N=NaN'"),
    ("run-option-twice", "run pullup --option N=1 --option N=2", "--option N"),
    ("run-option-unknown", "run pitch-step --plant pitch --controller lmpc --option horizon=5",
     "horizon"),
    ("run-option-bad-type", "run pitch-step --plant pitch --controller lmpc --option "
     "N=abc", "'abc'"),
    ("run-option-bad-shape", "run pitch-step --plant pitch --controller lmpc --option "
     'q={{"a":1}}', '"q"'),
    # ---- run: maneuver and fault files
    ("run-toml-missing", "run {root}/none.toml", "none.toml"),
    ("run-toml-empty", "run {empty_toml}", "'name'"),
    ("run-toml-broken", "run {broken_toml}", "broken.toml"),
    ("run-toml-binary", "run {binary_toml}", "binary.toml"),
    ("run-toml-folder", "run {folder_toml}", "folder.toml"),
    ("run-fault-file", "run pullup --fault {fault_toml}", "'flap'"),
    # ---- run: where it writes
    ("run-out-folder", "run " + " ".join(QUICK) + " --out {folder}", "{folder}"),
    ("run-out-under-file", "run " + " ".join(QUICK) + " --out {file_txt}/x.mcap", "{file_txt}"),
    ("run-out-readonly", "run " + " ".join(QUICK) + " --out {ro}/x.mcap", "{ro}"),
    ("run-rrd-folder", "run " + " ".join(QUICK) + " --rerun-save {folder}", "{folder}"),
    ("run-rrd-under-file", "run " + " ".join(QUICK) + " --rerun-save {file_txt}/x.rrd",
     "{file_txt}"),
    ("run-rrd-is-the-log", "run " + " ".join(QUICK) + " --out {root}/x.mcap --rerun-save "
     "{root}/x.mcap", "{root}/x.mcap"),
    ("run-connect-nobody", "run " + " ".join(QUICK) + " --rerun-connect "
     "rerun+http://127.0.0.1:9/proxy", "127.0.0.1:9"),
    ("run-connect-garbage", "run " + " ".join(QUICK) + " --rerun-connect not-a-url",
     "'not-a-url'"),
    # ---- logs, for every command that reads one
    *[(f"{cmd}-{what}", f"{cmd} {{{what}}}" + extra, f"{{{what}}}")
      for cmd, extra in (("metrics", ""), ("plot", ""), ("replay", " --save {root}/r.rrd"))
      for what in ("empty_mcap", "text_mcap", "torn_mcap", "magic_mcap", "folder_mcap")],
    ("metrics-missing", "metrics {root}/none.mcap", "none.mcap"),
    ("metrics-one-bad-of-two", "metrics {good_mcap} {text_mcap}", "{text_mcap}"),
    ("plot-missing", "plot {root}/none.mcap", "none.mcap"),
    ("replay-missing", "replay {root}/none.mcap", "none.mcap"),
    # ---- plot and replay: where they write
    ("plot-out-folder", "plot {good_mcap} --out {folder}", "{folder}"),
    ("plot-out-under-file", "plot {good_mcap} --out {file_txt}/x.png", "{file_txt}"),
    ("plot-out-readonly", "plot {good_mcap} --out {ro}/x.png", "{ro}"),
    ("plot-out-format", "plot {good_mcap} --out {root}/x.jpg", "'.jpg'"),
    ("plot-two-no-out", "plot {good_mcap} {good_mcap}", "--out"),
    ("replay-save-folder", "replay {good_mcap} --save {folder}", "{folder}"),
    ("replay-save-under-file", "replay {good_mcap} --save {file_txt}/x.rrd", "{file_txt}"),
    ("replay-save-readonly", "replay {good_mcap} --save {ro}/x.rrd", "{ro}"),
    ("replay-connect-nobody", "replay {good_mcap} --connect rerun+http://127.0.0.1:9/proxy",
     "127.0.0.1:9"),
    # ---- recover
    ("recover-missing", "recover {root}/none.mcap", "none.mcap"),
    ("recover-empty", "recover {empty_mcap}", "{empty_mcap}"),
    ("recover-not-mcap", "recover {text_mcap}", "{text_mcap}"),
    ("recover-nothing", "recover {magic_mcap}", "{magic_mcap}"),
    ("recover-folder", "recover {folder_mcap}", "{folder_mcap}"),
    ("recover-out-folder", "recover {torn_mcap} --out {folder}", "{folder}"),
    ("recover-out-under-file", "recover {torn_mcap} --out {file_txt}/x.mcap", "{file_txt}"),
    ("recover-out-readonly", "recover {torn_mcap} --out {ro}/x.mcap", "{ro}"),
    ("recover-onto-itself", "recover {torn_mcap} --out {torn_mcap}", "{torn_mcap}"),
    # ---- trim, analyze, list
    ("trim-vt-nan", "trim --vt nan", "'nan'"),
    ("trim-vt-negative", "trim --vt -1", "'-1'"),
    ("trim-alt-inf", "trim --alt inf", "'inf'"),
    ("trim-plant", "trim --plant x-plane", "'x-plane'"),
    ("trim-vt-huge", "trim --vt 1e9", "1000000000.0"),
    ("analyze-vt-nan", "analyze --vt nan", "'nan'"),
    ("analyze-vt-huge", "analyze --vt 1e9", "1e+09"),
    ("analyze-alt-huge", "analyze --alt 1e9", "1e+09"),
    ("list-option", "list --bogus", "--bogus"),
    # ---- studies (their work never starts)
    ("lmpc-what", "lmpc nope", "'nope'"),
    ("lmpc-out-file", "lmpc reproduce --out {file_txt}", "{file_txt}"),
    ("lmpc-out-under-file", "lmpc reproduce --out {file_txt}/sub", "{file_txt}"),
    ("lmpc-out-readonly", "lmpc reproduce --out {ro}/sub", "{ro}"),
    ("lmpc-options-json", "lmpc reproduce --options nope", "'nope'"),
    ("lmpc-options-list", "lmpc reproduce --options [1]", "[1]"),
    ("blocking-what", "blocking nope", "'nope'"),
    ("blocking-e-th", "blocking sweep --e-th nan", "nan"),
    ("blocking-repeats", "blocking sweep --repeats 0", "0"),
    ("blocking-out-file", "blocking sweep --out {file_txt}", "{file_txt}"),
    ("blocking-options", "blocking sweep --options 5", "5"),
    # ---- surrogate, fidelity (their own parsers)
    ("surrogate-none", "surrogate", "train"),
    ("surrogate-what", "surrogate bogus", "'bogus'"),
    ("fidelity-points", "fidelity --points many", "'many'"),
    ("fidelity-log", "fidelity --log {text_mcap} --points 10 --no-prediction", "{text_mcap}"),
]


@pytest.mark.parametrize("case, template, names", BAD, ids=[c[0] for c in BAD])
def test_bad_input_is_one_line_naming_it_and_leaves_nothing(world, monkeypatch, case, template,
                                                            names):
    root = Path(world["root"])
    monkeypatch.chdir(root)  # default outputs (logs/...) would land here
    before = _tree(root)
    argv = [a.format(**world) for a in template.split()]
    code, out, err = _main(argv)
    lines = err.strip().splitlines()
    assert code == EXIT_USAGE, (code, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert names.format(**world) in lines[0], lines[0]
    assert out == "", out
    assert _tree(root) == before  # no partial output


def test_surrogate_train_without_torch_names_the_extra(world):
    try:
        import torch  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("torch is installed: training would start")
    code, _, err = _main(["surrogate", "train"])
    assert code == EXIT_USAGE and err.count("\n") == 1
    assert "torch" in err and "pip install -e '.[train]'" in err


@pytest.mark.parametrize("argv", [
    ["metrics", "{text_mcap}"],
    ["plot", "{good_mcap}", "--out", "{file_txt}/x.png"],
    ["run", "pullup", "--vt", "nan"],
    ["surrogate"],
])
def test_a_real_process_prints_no_traceback(world, argv):
    """The console script as a user runs it: a child process, its stderr as printed."""
    argv = [a.format(**world) for a in argv]
    res = subprocess.run([sys.executable, "-m", "harness.cli", *argv], capture_output=True,
                         text=True, timeout=120, cwd=world["root"],
                         env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert res.returncode == EXIT_USAGE, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert res.stdout == ""


def test_a_run_that_diverges_exits_3_with_a_finalised_log(world, tmp_path):
    out = tmp_path / "wind.mcap"
    code, stdout, err = _main(["run", "pullup", "--controller", "hold", "--duration", "1",
                               "--moment-disturbance", "0", "1e7", "0", "--out", str(out)])
    assert code == EXIT_ABORTED
    assert len(err.strip().splitlines()) == 1 and str(out) in err and "aborted" in err
    assert "ABORTED" in stdout
    log = read_run(out)
    assert log.metadata["outcome"]["status"] == "aborted"
    assert 0.05 < log.plant["t_s"][-1] < 1.0  # it flew a while, then diverged
    code, _, err = _main(["run", "pullup", *OPEN_LOOP, "--wind", "1e30", "0", "0",
                          "--out", str(tmp_path / "never.mcap")])
    assert code == EXIT_USAGE and "wind [1e+30, 0.0, 0.0]" in err  # cannot even start
    assert not (tmp_path / "never.mcap").exists()


def test_output_folders_are_made_alike_by_every_command(world, tmp_path):
    """run, plot, recover and replay make the missing folders of their output the same way."""
    good, torn = world["good_mcap"], world["torn_mcap"]
    for argv, made in (
        (["run", *QUICK, "--out", str(tmp_path / "a" / "b" / "run.mcap"), "-q"], "a/b/run.mcap"),
        (["plot", good, "--out", str(tmp_path / "c" / "plot.png")], "c/plot.png"),
        (["recover", torn, "--out", str(tmp_path / "d" / "e" / "rec.mcap")], "d/e/rec.mcap"),
        (["replay", good, "--save", str(tmp_path / "f" / "rep.rrd")], "f/rep.rrd"),
    ):
        code, _, err = _main(argv)
        assert code == 0, err
        assert (tmp_path / made).is_file() and (tmp_path / made).stat().st_size > 0


# ------------------------------------------------------------------------------- hypothesis
FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

#: `viper run`'s numeric options and how many numbers each takes.
NUMERIC = {"--vt": 1, "--alt": 1, "--duration": 1, "--target-deg": 1, "--seed": 1,
           "--plant-rate": 1, "--control-period": 1, "--turbulence": 1, "--wind": 3,
           "--gust": 5, "--moment-disturbance": 3}

any_number = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**30, max_value=10**30),
    st.sampled_from(["nan", "-inf", "1e400", "-0", "0x10", "1_000", "", " ", "--", "1e-400"]),
    st.text(max_size=6),
).map(str)


def _names(err: str, values: list[str], *also: str) -> bool:
    """Whether the error line names one of ``values`` (as typed or as Python prints it)."""
    shown = set(values) | set(also)
    for v in values:
        with contextlib.suppress(ValueError):
            f = float(v)
            shown |= {f"{f:g}", repr(f), str(f)}
    return any(s and s in err for s in shown)


@FUZZ
@given(option=st.sampled_from(sorted(NUMERIC)), data=st.data())
def test_any_text_for_a_numeric_option_is_refused_by_name_or_passes_the_parser(option, data):
    """With a controller that does not exist, nothing flies: a value the parser refuses is
    named; one it takes leads to the controller's name being refused instead."""
    values = [data.draw(any_number) for _ in range(NUMERIC[option])]
    code, out, err = _main(["run", "pullup", "--controller", "no-such", option, *values])
    lines = err.strip().splitlines()
    assert code == EXIT_USAGE and len(lines) == 1 and out == "", err
    assert _names(lines[0], values, "'no-such'", option), lines[0]


finite = st.floats(allow_nan=False, allow_infinity=False)


@FUZZ
@given(option=st.sampled_from(["--vt", "--alt", "--target-deg", "--plant-rate",
                               "--control-period", "--wind", "--gust", "--moment-disturbance"]),
       data=st.data())
def test_numbers_the_parser_takes_fly_or_are_refused_before_flying(option, data, tmp_path):
    """A short open-loop run with one option fuzzed: refused by name (nothing written), or
    flown to a finalised log, whether it completes or diverges."""
    values = [str(data.draw(st.one_of(finite, st.floats(-1e3, 1e3))))
              for _ in range(NUMERIC[option])]
    out = tmp_path / "fuzz.mcap"
    out.unlink(missing_ok=True)
    # the fuzzed option comes last: it wins over OPEN_LOOP's --vt and --alt
    code, stdout, err = _main(["run", "pullup", *OPEN_LOOP, "--out", str(out), "-q", option,
                               *values])
    event(f"exit {code}")
    assert code in (0, 2, 3, 4), err
    if code == EXIT_USAGE:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and _names(lines[0], values, option), err
        assert not out.exists()
    else:
        assert stdout == f"{out}\n"
        status = read_run(out).metadata["outcome"]["status"]
        assert status == ("aborted" if code == EXIT_ABORTED else "ok")


# ---- TOML files: a small emitter for what hypothesis draws (the standard library only reads)
def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(d: dict, prefix: tuple[str, ...] = ()) -> str:
    """Tables as [a."b"], lists of tables as [[a]], everything else inline."""
    def head(keys: tuple[str, ...]) -> str:
        return ".".join(json.dumps(k) for k in keys)

    lines, later = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            later.append(f"\n[{head((*prefix, k))}]\n" + to_toml(v, (*prefix, k)))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            later += [f"\n[[{head((*prefix, k))}]]\n" + to_toml(x, (*prefix, k)) for x in v]
        else:
            lines.append(f"{json.dumps(k)} = {_toml_value(v)}")
    return "\n".join(lines) + "".join(later) + "\n"


scalar = st.one_of(st.floats(), st.integers(-2**63, 2**63 - 1), st.booleans(),
                   st.text(st.characters(exclude_categories=("Cs",)), max_size=5))
value = st.one_of(scalar, st.lists(scalar, max_size=3))
small = st.floats(-50, 50)


def _maybe(strategy, junk=value):
    """Mostly ``strategy``, now and then anything: files near valid reach the deep checks."""
    return st.integers(0, 9).flatmap(lambda i: junk if i == 9 else strategy)


def _pairs(times, values, min_size: int):
    """Breakpoints [[t, v], ...], times non-decreasing (a few entries may be junk)."""
    return st.lists(st.tuples(times, values), min_size=min_size, max_size=4).map(
        lambda ps: [list(p) for p in sorted(ps, key=lambda p: p[0])]).flatmap(
        lambda ps: st.lists(_maybe(st.just(None)), min_size=len(ps), max_size=len(ps)).map(
            lambda junk: [p if j is None else j for p, j in zip(ps, junk, strict=True)]))


ref_value = st.one_of(small, st.sampled_from(["trim", "trim+2", "trim + -1", "trim+x"]))
reference = st.dictionaries(
    _maybe(st.sampled_from(["alpha_deg", "beta_deg", "phi_deg", "theta_deg", "vt_fps", "h_ft"]),
           st.sampled_from(["bogus_deg", "alpha", "alpha_rad", ""])),
    _maybe(st.fixed_dictionaries(
        {"points": _pairs(st.floats(0, 0.04), ref_value, 1)},
        optional={"interp": _maybe(st.sampled_from(["step", "linear"]))})),
    min_size=1, max_size=3)
maneuver = st.fixed_dictionaries(
    {"name": _maybe(st.just("fuzz")), "duration_s": _maybe(st.floats(0.01, 0.05)),
     "reference": _maybe(reference)},
    optional={"description": value,
              "trim": _maybe(st.fixed_dictionaries({}, optional={"vt_fps": _maybe(small),
                                                                 "alt_ft": _maybe(small)})),
              "criteria": _maybe(st.dictionaries(_maybe(st.sampled_from(sorted(CRITERIA)),
                                                        st.just("bogus")),
                                                 _maybe(small), max_size=2))})


@FUZZ
@given(spec=maneuver)
def test_any_maneuver_file_flies_or_is_refused_naming_the_file(spec, tmp_path):
    _fly_file(tmp_path, spec, lambda path: ["run", str(path)])


surface = _maybe(st.sampled_from(["throttle", "elevator", "aileron", "rudder"]),
                 st.sampled_from(["flap", "", "Elevator"]))
limit = st.fixed_dictionaries(
    {"surface": surface, "bound": _maybe(st.sampled_from(["lower", "upper"])),
     "points_deg": _maybe(_pairs(st.floats(0, 0.05), small, 2))})
stuck = st.fixed_dictionaries({"surface": surface}, optional={
    "start_s": _maybe(st.floats(0, 0.03)), "end_s": _maybe(st.floats(0.03, 2)),
    "position_deg": _maybe(small)})
fault = st.one_of(
    st.fixed_dictionaries({"limit": _maybe(st.lists(limit, min_size=1, max_size=2))}),
    st.fixed_dictionaries({"stuck": _maybe(st.lists(stuck, min_size=1, max_size=2))}),
    st.fixed_dictionaries({"limit": st.lists(limit, max_size=1),
                           "stuck": st.lists(stuck, max_size=1)},
                          optional={"name": value, "description": value}))


@FUZZ
@given(spec=fault)
def test_any_fault_file_flies_or_is_refused_naming_the_file(spec, tmp_path):
    _fly_file(tmp_path, spec, lambda path: ["run", "pullup", "--fault", str(path)])


def _fly_file(tmp_path: Path, spec: dict, argv_for) -> None:
    """Write ``spec`` as TOML, fly it open loop: exit 2 naming the file (no log), or a log."""
    folder = tmp_path / "toml"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    path, out = folder / "fuzz.toml", folder / "fuzz.mcap"
    path.write_text(to_toml(spec))
    code, _, err = _main([*argv_for(path), *OPEN_LOOP, "--out", str(out), "-q"])
    event(f"exit {code}")
    assert code in (0, 2, 3, 4), err
    if code == EXIT_USAGE:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert str(path) in lines[0] or "fuzz" in lines[0], lines[0]
        assert not out.exists()
    else:
        read_run(out)  # finalised and readable
