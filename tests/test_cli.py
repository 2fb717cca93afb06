"""The viper command line end to end, on real runs: run -> summary and exit code -> log ->
metrics (one column per run), plot (overlays), trim, recover, list, help, version."""

from __future__ import annotations

import contextlib
import io
import json
import re

import numpy as np
import pytest

from aircraft.states import DEG
from harness.cli import EXIT_ABORTED, EXIT_CRITERIA, main
from harness.log import read_run


def _run(argv: list[str]) -> tuple[int, str]:
    """main(argv) with its stdout captured (usable in module-scoped fixtures)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    return code, out.getvalue()


@pytest.fixture(scope="module")
def pullup(tmp_path_factory):
    """The README's run: the pull-up with the LQR, its log and its printed summary."""
    out = tmp_path_factory.mktemp("cli") / "pullup.mcap"
    code, text = _run(["run", "pullup", "--controller", "lqr", "--out", str(out), "--seed", "1"])
    assert code == 0, text
    return out, text


@pytest.fixture(scope="module")
def herbst(tmp_path_factory):
    """The Herbst reversal with the LQR and the aileron stuck from 3 s: without roll control it
    cannot roll out (final |phi| far beyond the 10 deg criterion)."""
    out = tmp_path_factory.mktemp("cli") / "herbst.mcap"
    code, text = _run(["run", "herbst", "--controller", "lqr", "--out", str(out), "--fault",
                       "aileron-stuck"])
    return out, code, text


def test_run_ends_with_the_verdict_of_every_step(pullup, capsys):
    out, text = pullup
    assert text.splitlines()[0].startswith(f"log: {out}")
    assert main(["metrics", str(out), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    up, down = m["alpha"]["steps"]
    # both steps of the pull-up, each with its numbers and units, as in the JSON
    assert "alpha step 1" in text and "alpha step 2" in text
    for s in (up, down):
        assert f"{s['rise_time_s']:.3f} s" in text
        assert f"{s['overshoot_pct']:.1f} %" in text
        assert f"{s['steady_state_error'] / DEG:.3f} deg" in text
    assert re.search(r"settling_time_max_s\s+\d+\.\d\d s <= 3: passed", text)
    assert "limit violations" in text and "none" in text
    med = m["compute"]["solve_time_median_ms"]
    assert f"median {med:.3f} ms" in text  # the bridge's clock
    assert text.rstrip().splitlines()[-1] == "verdict: completed; all 2 criteria passed"


def test_metrics_json_keeps_its_keys_and_names_its_units(pullup, capsys):
    assert main(["metrics", str(pullup[0]), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    alpha = m["alpha"]
    for key in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error",
                "steps", "max_abs_error"):
        assert key in alpha
    # the LQR baseline's pull-up to 30 deg: settles within the maneuver's 3 s criterion
    assert 0.5 < alpha["rise_time_s"] < 2.5
    assert alpha["settling_time_s"] < 3.0
    assert alpha["overshoot_pct"] < 10.0
    assert m["limit_violations"]["count"] == 0
    assert m["signals"] == ["alpha", "beta", "phi"]
    u = m["units"]
    assert u["alpha"]["steady_state_error"] == "rad" and u["alpha"]["rise_time_s"] == "s"
    assert u["alpha"]["overshoot_pct"] == "%" and u["compute"]["solve_time_max_ms"] == "ms"
    assert u["limit_violations"]["inputs"]["max_excess"]["elevator"] == "rad"
    assert u["criteria"] == {"alpha_max_deg": "deg", "settling_time_max_s": "s"}
    # the step back to trim ends within a degree of it (rad, as the units map says)
    assert abs(alpha["steps"][1]["steady_state_error"]) < 1.0 * DEG


def test_metrics_text_puts_a_unit_beside_every_number(pullup, capsys):
    assert main(["metrics", str(pullup[0])]) == 0
    text = capsys.readouterr().out
    rows = [ln for ln in text.splitlines() if re.match(r"\s+(rise|settling|overshoot|steady|"
                                                      r"max \|)", ln)]
    assert len(rows) >= 2 * 4 + 2 * 2  # two alpha steps; beta and phi held
    for ln in rows:
        for num in re.finditer(r"-?\d+\.\d+", ln):
            assert re.match(r" (s|%|deg)(\s|$)", ln[num.end():]), ln


def test_a_failed_criterion_exits_4_in_run_and_metrics(herbst, capsys):
    out, code, text = herbst
    assert code == EXIT_CRITERIA
    assert re.search(r"final_phi_abs_max_deg\s+\d+\.\d\d deg <= 10: FAILED", text)
    assert re.match(r"verdict: completed; criteria FAILED: .*final_phi_abs_max_deg.* \(\d of 5 "
                    r"passed\)", text.rstrip().splitlines()[-1])
    assert main(["metrics", str(out), "--json"]) == EXIT_CRITERIA
    c = json.loads(capsys.readouterr().out)["criteria"]
    assert set(c) == {"heading_change_min_deg", "beta_abs_max_deg", "final_alpha_error_max_deg",
                      "final_phi_abs_max_deg", "alpha_max_deg"}
    # the LQR turns most of the way round, within the tables, but cannot roll out on rudder
    assert c["heading_change_min_deg"]["value"] > 150 and c["alpha_max_deg"]["passed"]
    assert c["final_phi_abs_max_deg"]["value"] > 10 and not c["final_phi_abs_max_deg"]["passed"]


def test_quiet_prints_only_the_log_path(tmp_path, capsys):
    out = tmp_path / "deep" / "er" / "q.mcap"  # folders are made as needed
    assert main(["run", "pitch-step", "--plant", "pitch", "--controller", "lmpc",
                 "--duration", "0.5", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == f"{out}\n"
    assert read_run(out).metadata["outcome"]["status"] == "ok"


def test_controller_options_reach_the_controller_and_bad_ones_are_one_line(tmp_path, capsys):
    out = tmp_path / "opt.mcap"
    assert main(["run", "pitch-step", "--plant", "pitch", "--controller", "lmpc",
                 "--duration", "0.5", "--out", str(out), "-q", "--option", "N=5",
                 "--option", "q=[2.0]", "--option", "solver=daqp"]) == 0
    meta = read_run(out).metadata["run"]
    assert meta["controller_options"] == {"N": 5, "q": [2.0], "solver": "daqp"}
    capsys.readouterr()
    bad = tmp_path / "bad.mcap"
    assert main(["run", "pitch-step", "--plant", "pitch", "--controller", "lmpc",
                 "--out", str(bad), "--option", "horizon=5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "horizon" in err[0] and "allowed" in err[0]
    assert not bad.exists()


@pytest.mark.parametrize("at_s", [0.0, 0.3])
def test_an_aborted_run_exits_3_and_is_marked_everywhere(tmp_path, capsys, stub, at_s):
    out = tmp_path / "nan.mcap"
    assert main(["run", "pullup", "--controller", stub("nan", at_s), "--duration", "1",
                 "--out", str(out)]) == EXIT_ABORTED
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "aborted" in err[0] and str(out) in err[0]
    assert f"ABORTED at t = {at_s:.2f} s" in cap.out
    # metrics and plot of the log (the issue: a traceback for a run aborted at t = 0)
    assert main(["metrics", str(out)]) == EXIT_CRITERIA  # the pull-up's settling: not measured
    assert "ABORTED" in capsys.readouterr().out
    assert main(["metrics", str(out), "--json"]) == EXIT_CRITERIA
    m = json.loads(capsys.readouterr().out)
    assert m["outcome"] == "aborted"
    assert m["criteria"]["settling_time_max_s"]["value"] is None
    assert main(["plot", str(out), "--out", str(tmp_path / "nan.png")]) == 0


def test_ctrl_c_exits_130_with_the_log_finalised(tmp_path, capsys, stub):
    out = tmp_path / "int.mcap"
    assert main(["run", "pullup", "--controller", stub("interrupt", 0.3), "--duration", "1",
                 "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Ctrl-C" in err[0] and str(out) in err[0]
    log = read_run(out)
    assert log.metadata["outcome"]["status"] == "aborted"
    assert log.plant["t_s"][-1] == pytest.approx(0.3)


def test_metrics_of_several_runs_is_one_table_a_column_each(pullup, herbst, tmp_path, capsys):
    torn = tmp_path / "torn.mcap"
    data = pullup[0].read_bytes()
    torn.write_bytes(data[: len(data) // 2])
    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(torn), "--out", str(fixed)]) == 0
    capsys.readouterr()
    logs = [str(pullup[0]), str(herbst[0]), str(fixed)]
    assert main(["metrics", *logs]) == EXIT_CRITERIA  # herbst's final |phi|
    lines = capsys.readouterr().out.splitlines()
    header = lines[0]
    assert header.split("  ")[-1].strip().endswith("[RECOVERED]")
    # labelled by controller and seed (they differ), then by log where that is not enough
    assert "lqr, seed 1 (pullup)" in header and "(herbst)" in header
    (log_row,) = [ln for ln in lines if ln.startswith("log ")]
    assert all(p in log_row for p in logs)
    (outcome,) = [ln for ln in lines if ln.startswith("outcome")]
    assert "ok (completed, 10 s)" in outcome and "ok (completed, 18 s)" in outcome
    assert "RECOVERED (a killed run)" in outcome
    (phi,) = [ln for ln in lines if ln.startswith("  final_phi_abs_max_deg")]
    assert "FAILED" in phi
    assert main(["metrics", *logs, "--json"]) == EXIT_CRITERIA
    ms = json.loads(capsys.readouterr().out)
    assert [m["log"] for m in ms] == logs and ms[2]["outcome"] == "recovered"


def _colour_pixels(png, rgb: tuple[int, int, int]) -> int:
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB")).astype(int)
    return int((np.abs(a - np.array(rgb)).sum(axis=2) < 30).sum())


def test_plot_overlays_runs_in_a_colour_each(pullup, herbst, tmp_path, capsys):
    from PIL import Image

    one, two = tmp_path / "one.png", tmp_path / "sub" / "two.png"
    assert main(["plot", str(pullup[0]), "--out", str(one)]) == 0
    assert main(["plot", str(pullup[0]), str(herbst[0]), "--out", str(two)]) == 0
    w, h = Image.open(one).size
    assert w > 600 and h > 1000  # seven stacked panels: alpha, beta, phi and four inputs
    orange = (255, 127, 14)  # matplotlib's second colour: the second run
    assert _colour_pixels(one, orange) < 20 < 2000 < _colour_pixels(two, orange)
    assert main(["plot", str(pullup[0]), str(herbst[0])]) == 2
    assert "--out" in capsys.readouterr().err


def test_trim_json_matches_jsbsim_trim(capsys):
    assert main(["trim", "--vt", "500", "--alt", "15000", "--json"]) == 0
    t = json.loads(capsys.readouterr().out)
    # JSBSim's own trim of this aircraft (the stock f16 trims at 4.1 deg, -1.35 deg, 0.229)
    assert t["alpha_deg"] == pytest.approx(4.11, abs=0.05)
    assert t["elevator_deg"] == pytest.approx(-1.35, abs=0.05)
    assert t["throttle"] == pytest.approx(0.229, abs=0.005)


def test_trim_outside_the_envelope_is_one_line(capsys):
    assert main(["trim", "--vt", "150", "--alt", "40000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "150" in err[0]


def test_recover_a_torn_log(pullup, tmp_path, capsys):
    torn = tmp_path / "torn.mcap"
    data = pullup[0].read_bytes()
    torn.write_bytes(data[: len(data) * 2 // 3])  # no footer, no summary, a torn chunk
    assert main(["metrics", str(torn)]) == 2
    err = capsys.readouterr().err.strip()
    assert "incomplete MCAP log" in err and err.count("viper recover") == 1
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(torn), "--out", str(out)]) == 0
    full, fixed = read_run(pullup[0]), read_run(out)
    n = len(fixed.plant["t_s"])
    assert 0 < n < len(full.plant["t_s"])
    assert (fixed.plant["x"] == full.plant["x"][:n]).all()


def test_a_recovered_log_with_no_records_is_reported_not_a_traceback(tmp_path, capsys):
    """What recover wrote for a non-MCAP file before it refused them: a valid MCAP holding
    only a "recovered" outcome (the issue's TypeError in metrics)."""
    from harness.log import _meta_encode
    from harness.mcap_file import McapFile

    empty = tmp_path / "empty.recovered.mcap"
    f = McapFile(empty)
    f.add_metadata("outcome", _meta_encode({"status": "recovered", "reason": "nothing kept"}))
    f.finish()
    assert main(["metrics", str(empty)]) == 0
    out = capsys.readouterr().out
    assert "RECOVERED (a killed run), records up to t = 0.00 s" in out
    assert main(["metrics", str(empty), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["signals"] == [] and m["outcome"] == "recovered"
    assert main(["plot", str(empty), "--out", str(tmp_path / "empty.png")]) == 0


def test_list_names_what_a_run_can_use(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("pullup", "herbst", "lqr", "lmpc", "lmpc-fd", "nmpc", "elevator-stall",
                 "alpha-psi", "ukf"):
        assert name in out
    assert main(["list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert ["lqr", "jsbsim"] in data["maneuvers"]["pullup"]["flown_by"]
    assert "DAQP" in data["controllers"]["lmpc"]["description"]


def test_help_shows_every_default_and_the_exit_codes(capsys):
    with pytest.raises(SystemExit) as e:
        main(["run", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for default in ("(default: nmpc)", "(default: jsbsim)", "(default: 0)", "(default: full)",
                    "(default: 100.0)", "(default: 0.02)", "(default: the maneuver's"):
        assert default in text, default
    assert "exit codes:" in text and "4 viper run, viper metrics: a criterion" in text
    for argv, default in ((["trim", "--help"], "(default: 15000.0)"),
                          (["analyze", "--help"], "(default: 20000.0)")):
        with pytest.raises(SystemExit):
            main(argv)
        assert default in " ".join(capsys.readouterr().out.split())
    with pytest.raises(SystemExit):
        main(["metrics", "--help"])
    assert "settling time" in capsys.readouterr().out


def test_version_names_the_package_and_the_commit(capsys):
    from harness.log import versions

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out.strip()
    v = versions()
    assert out.startswith(f"viper {v['viper']}")
    if v["git_commit"] != "unknown":
        assert v["git_commit"][:12] in out


def test_analyze_reports_ranks_modes_and_only_defined_levels(capsys):
    assert main(["analyze", "--vt", "500", "--alt", "20000", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    # dissertation 5.3-5.4: controllable, and observable from alpha and psi alone
    assert r["controllability_rank"] == 11
    assert r["observability"]["alpha-psi"] == {"linear_rank": 11, "lie_rank": 11}
    assert {m["name"] for m in r["modes"]} == {"short_period", "phugoid", "dutch_roll", "roll",
                                                "spiral"}
    # MIL-F-8785C defines levels 1, 2 and 3; a mode meeting none is said to be worse
    for m in r["modes"]:
        assert m["level"] in (1, 2, 3, None)
        assert m["level_text"] == (f"level {m['level']}" if m["level"] else "worse than level 3")
