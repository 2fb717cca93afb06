"""Campaigns on the real thing: JSBSim runs in this process, in a spawned process pool and on
a local Ray cluster; real SIGKILLs of the driver and of a worker; Parquet read back with
pyarrow; MCAP logs compared message by message (harness.campaign.identity.log_digest)."""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from aircraft.states import DEG, S
from harness import faults
from harness.campaign import results, run_campaign
from harness.campaign.identity import log_digest
from harness.campaign.report import campaign_rows, summarise
from harness.campaign.spec import SpecError, load, parse
from harness.cli import main
from harness.log import read_run
from harness.metrics import run_metrics

#: Short runs: the pull-up's first 0.6 s (before its step) with the LQR, about 0.35 s each
#: (the design is most of it).
SHORT = {"maneuver": "pullup", "controller": "lqr", "duration_s": 0.6}


def _short(**kw) -> dict:
    return {**SHORT, **kw}


# --------------------------------------------------------------------------------- the spec
BASE_SPEC = {
    "name": "t", "base": {"maneuver": "pullup", "controller": "lqr", "duration_s": 1.0},
    "grid": {"vt_fps": [450.0, 500.0], "target_deg": [20.0, 30.0]},
    "random": {"draws": 3, "rng_seed": 7, "seed": {"integers": [0, 9]},
               "wind_north_fps": {"uniform": [-20.0, 20.0]}},
}


def test_spec_is_a_grid_times_the_same_seeded_draws():
    s = parse(BASE_SPEC)
    assert len(s.runs) == 2 * 2 * 3 and s.varied == ("vt_fps", "target_deg", "seed",
                                                     "wind_north_fps")
    # every grid point meets the same three draws; the draws are the rng_seed's
    draws = [(r["seed"], r["wind_north_fps"]) for r in s.runs]
    assert draws[:3] == draws[3:6] == draws[9:12]
    assert len(set(draws[:3])) == 3
    assert all(0 <= r["seed"] <= 9 and -20 <= r["wind_north_fps"] <= 20 for r in s.runs)
    assert [r["wind_north_fps"] for r in parse(BASE_SPEC).runs] == [
        r["wind_north_fps"] for r in s.runs]
    # adding a parameter leaves the others' draws alone (each has its own stream)
    more = {**BASE_SPEC, "random": {**BASE_SPEC["random"], "turbulence": {"choice": [0, 3]}}}
    assert [r["seed"] for r in parse(more).runs] == [r["seed"] for r in s.runs]
    cfg = s.configs()[4]
    assert cfg["wind"]["steady_ned_fps"] == [s.runs[4]["wind_north_fps"], 0.0, 0.0]
    assert cfg["vt_fps"] == 450.0 and cfg["target_deg"] == 30.0 and cfg["repeat"] == 0


@pytest.mark.parametrize("change, said", [
    ({"grid": {"vt": [1.0]}}, "unknown key 'vt'; allowed: maneuver"),
    ({"grid": {"vt_fps": []}}, "grid.vt_fps = []; allowed: a non-empty list"),
    ({"grid": {"vt_fps": ["fast"]}}, "vt_fps = 'fast'; allowed: a finite number"),
    ({"random": {"turbulence": {"uniform": [0, 7]}}}, "turbulence is an integer; draw it"),
    ({"random": {"seed": {"gauss": [0, 1]}}}, "seed = {'gauss': [0, 1]}; allowed: one of"),
    ({"random": {"alt_ft": {"uniform": [1.0]}}}, "allowed: uniform = [lo, hi]"),
    ({"random": {"vt_fps": {"uniform": [400.0, 500.0]}}}, "vt_fps is both in grid and random"),
    ({"base": {"turbulence": 9}}, "turbulence = 9; allowed: an integer 0..7"),
    ({"base": {"fault": {"severity": 0.5}}}, "fault.severity needs fault.kind"),
    ({"base": {"fault": {"kind": "stuck", "severity": 0.5}}},
     "fault.severity does not apply to fault.kind = 'stuck'"),
    ({"base": {"fault": {"kind": "stall", "severity": 1.5}}}, "fault.severity = 1.5; allowed"),
    ({"repeats": 0}, "repeats = 0; allowed: an integer >= 1"),
    ({"runs": 3}, "unknown key 'runs'; allowed: name, description"),
    ({"name": "report"}, "name = 'report'"),
])
def test_a_bad_spec_is_refused_in_one_line_naming_the_key(change, said):
    data = {**BASE_SPEC, **change}
    with pytest.raises(SpecError) as e:
        parse(data, "bad.toml")
    msg = str(e.value)
    assert said in msg and "\n" not in msg and msg.startswith("bad.toml")


def test_shipped_specs_load_by_name():
    sizes = {n: len(load(n).runs) for n in ("smoke", "pullup-envelope", "stall-montecarlo")}
    assert 10 <= sizes["smoke"] <= 20
    assert sizes["pullup-envelope"] == 42 and sizes["stall-montecarlo"] == 50
    with pytest.raises(ValueError, match="unknown campaign spec 'nope'; allowed: "
                       "pullup-envelope, smoke, stall-montecarlo"):
        load("nope")


def test_a_stall_made_from_parameters_is_a_real_fault_schedule(tmp_path):
    from harness.campaign.spec import fault_table, fault_toml

    table = fault_table({"fault.kind": "stall", "fault.start_s": 1.5, "fault.severity": 0.6,
                         "fault.end_s": 4.0})
    path = tmp_path / "stall.toml"
    path.write_text(fault_toml(table))
    f = faults.load(str(path))
    surf = np.zeros(4)
    # the elevator's lower stop, -25 deg, rises by 60 % of it over 0.3 s and is released
    assert f.limits(1.0, surf).lower[1] == pytest.approx(-25.0 * DEG)
    assert f.limits(1.5, surf).lower[1] == pytest.approx(-25.0 * DEG)
    assert f.limits(1.65, surf).lower[1] == pytest.approx(-17.5 * DEG)
    assert f.limits(3.0, surf).lower[1] == pytest.approx(-10.0 * DEG)
    assert f.limits(4.5, surf).lower[1] == pytest.approx(-25.0 * DEG)


# ------------------------------------------------------------------ same run, same log
def test_jsbsim_linearisation_does_not_remember_the_last_one():
    """The root of "a second design differs from the first": JSBSim's own derivatives at a
    point must not depend on the points evaluated before (they did, by ~1e-14)."""
    from aircraft import linearize as lz
    from aircraft.jsbsim_plant import JSBSimPlant

    trim = JSBSimPlant(dt_s=0.01).trim(500.0, 15000.0)
    fresh = lz.JSBSimModel().linearize(trim.x, trim.u)
    m = lz.model()
    for alpha in (10.0, 30.0):  # somewhere else first, on the process-wide model
        x = trim.x.copy()
        x[S.ALPHA], x[S.VT] = alpha * DEG, 350.0
        m.linearize(x, trim.u)
    again = m.linearize(trim.x, trim.u)
    assert np.array_equal(again.A, fresh.A) and np.array_equal(again.B, fresh.B)


def test_same_run_same_log_alone_after_others_and_in_a_pool(tmp_path):
    """One LQR run and one LMPC run: flown in this process after other designs (the test
    process has flown many), again after a different run, and in a fresh spawned worker:
    their logs are equal bar the wall clock. A different seed is a different log."""
    a, b = _short(vt_fps=480.0, seed=3, duration_s=1.5), _short(vt_fps=520.0)
    c = {**a, "controller": "lmpc"}
    runs = [a, b, {**a, "repeat": 1}, c, {**c, "repeat": 1}, {**a, "seed": 4}]
    inline = run_campaign(runs, backend="inline", out=tmp_path / "inline", progress=False)
    pool = run_campaign([a, c], backend="local", workers=2, out=tmp_path / "pool",
                        progress=False)
    assert inline.flown == 6 and pool.flown == 2 and inline.failed == pool.failed == 0
    d = [log_digest(inline.log(i)) for i in range(len(runs))]
    assert d[0] == d[2] == log_digest(pool.log(0))  # lqr: alone, after another, in a pool
    assert d[3] == d[4] == log_digest(pool.log(1))  # lmpc likewise
    assert d[5] != d[0] and d[1] != d[0]  # the digest sees a different run
    assert inline.rows[0]["run_id"] == pool.rows[0]["run_id"] != inline.rows[2]["run_id"]
    by = summarise(inline.rows)["by"]["controller"]  # the report's side-by-side breakdown
    assert (by["lqr"]["runs"], by["lmpc"]["runs"]) == (4, 2)


# ------------------------------------------------------------- results, rerun, the report
def test_rows_read_back_with_pyarrow_match_the_logs_and_a_rerun_skips_them(tmp_path):
    import pyarrow.parquet as pq

    runs = [_short(vt_fps=v, duration_s=4.0) for v in (450.0, 550.0)]
    res = run_campaign(runs, backend="inline", out=tmp_path, progress=False, name="rb")
    files = sorted((tmp_path / "results").glob("*.parquet"))
    assert len(files) == 2
    for i, r in enumerate(res.rows):
        t = pq.read_table(tmp_path / "results" / f"{r['run_id']}.parquet")
        assert t.num_rows == 1
        row = t.to_pylist()[0]
        m = run_metrics(read_run(tmp_path / row["log"]))
        assert row["alpha.rise_time_s"] == pytest.approx(m["alpha"]["rise_time_s"])
        assert row["alpha.settling_time_s"] == pytest.approx(m["alpha"]["settling_time_s"])
        assert row["compute.median_ms"] == pytest.approx(m["compute"]["solve_time_median_ms"])
        assert row["criterion.settling_time_max_s.value"] == row["alpha.settling_time_s"]
        assert row["status"] == "ok" and row["campaign"] == "rb" and row["index"] == i
        assert row["param.vt_fps"] == runs[i]["vt_fps"]
        # the LQR's 30 deg pull-up (the smoke campaign's numbers): rise 1.4-1.5 s, settling
        # 2.4-2.5 s, within the maneuver's 3 s, alpha below the tables' 45 deg
        assert 1.3 < row["alpha.rise_time_s"] < 1.6 and 2.2 < row["alpha.settling_time_s"] < 2.7
        assert row["passed"] is True and row["criterion.alpha_max_deg.value"] < 32.0
    again = run_campaign(runs, backend="inline", out=tmp_path, progress=False)
    assert (again.flown, again.skipped, again.failed) == (0, 2, 0)
    assert [r["run_id"] for r in again.rows] == [r["run_id"] for r in res.rows]
    s = summarise(results.rows(tmp_path))
    assert s["counts"] == {"ok": 2, "aborted": 0, "failed": 0, "runs": 2, "passed": 2}
    assert s["criteria"]["settling_time_max_s"]["passed"] == 2
    assert s["criteria"]["alpha_max_deg"]["rate"] == 1.0
    rise = [r["alpha.rise_time_s"] for r in res.rows]
    assert s["signals"]["alpha"]["rise_time_s"]["p50"] == pytest.approx(np.median(rise))
    assert s["varied"] == ["vt_fps"]
    # another plan into the same folder: the report is of it alone, the older rows kept aside
    other = run_campaign([_short(vt_fps=500.0)], backend="inline", out=tmp_path, progress=False)
    rows, missing, stale = campaign_rows(tmp_path)
    assert [r["run_id"] for r in rows] == [other.rows[0]["run_id"]] and (missing, stale) == (0, 2)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the workers")
def test_sigkill_of_the_driver_loses_no_finished_run(tmp_path):
    """Kill the driver (SIGKILL) of a 10-run local campaign once 3 rows are on disk: its
    workers die with it, every row on disk reads, and the rerun flies only the rest."""
    out = tmp_path / "c"
    script = tmp_path / "driver.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        from harness.campaign import run_campaign
        if __name__ == "__main__":
            runs = [{SHORT!r} | {{"vt_fps": 400.0 + 10 * i}} for i in range(10)]
            run_campaign(runs, backend="local", workers=2, out=sys.argv[1], progress=False)
    """))
    p = subprocess.Popen([sys.executable, str(script), str(out)])
    try:
        deadline = time.monotonic() + 120
        while len(list((out / "results").glob("*.parquet"))) < 3:
            assert p.poll() is None, "the driver ended before it was killed"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        workers = _children(p.pid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert len(workers) >= 2
    t_end = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers), "a worker outlived the driver"
    before = results.rows(out)  # every file on disk is a whole row
    assert 3 <= len(before) < 10 and all(r["status"] == "ok" for r in before)
    runs = [SHORT | {"vt_fps": 400.0 + 10 * i} for i in range(10)]
    res = run_campaign(runs, backend="inline", out=out, progress=False)
    assert (res.skipped, res.flown, res.failed) == (len(before), 10 - len(before), 0)
    assert len(results.rows(out)) == 10
    for i in range(10):
        assert read_run(res.log(i)).metadata["outcome"]["status"] == "ok"


def _writer_of(path: Path) -> int | None:
    """The process that has ``path`` open (the worker flying that run), or None."""
    target = str(path)
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            for fd in (d / "fd").iterdir():
                if os.readlink(fd) == target:
                    return int(d.name)
        except OSError:
            continue
    return None


class _Killer(threading.Thread):
    """SIGKILLs the process writing ``log`` (the worker flying that run), ``times`` times:
    each time a process (a new one, the retry's) has it open."""

    def __init__(self, log: Path, times: int) -> None:
        super().__init__(daemon=True)
        self.log, self.times, self.killed = log, times, []
        self.stop = threading.Event()

    def run(self) -> None:
        while len(self.killed) < self.times and not self.stop.is_set():
            pid = _writer_of(self.log) if self.log.exists() else None
            if pid is not None and pid not in self.killed:
                os.kill(pid, signal.SIGKILL)
                self.killed.append(pid)
            time.sleep(0.005)

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.join(5)

    def __enter__(self) -> _Killer:
        self.start()
        return self


def _log_of(runs: list[dict], i: int, out: Path) -> Path:
    from harness.campaign.runner import plan

    return Path(plan(runs, out)[i].config["out"])


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the worker")
def test_a_killed_worker_and_a_run_that_raises_are_retried_once_then_failed(tmp_path):
    """A pool of one: the first run's worker is SIGKILLed twice mid-flight, the second run
    cannot trim (150 ft/s at 40 000 ft); both are flown twice, then recorded failed with the
    reason; the third flies. A rerun (no killer) retries only the failed ones."""
    runs = [_short(duration_s=10.0), _short(vt_fps=150.0, alt_ft=40000.0), _short()]
    out = tmp_path / "c"
    with _Killer(_log_of(runs, 0, out), times=2) as killer:
        res = run_campaign(runs, backend="local", workers=1, out=out, progress=False)
    assert len(killer.killed) == 2
    v, trim, ok = res.rows
    assert v["status"] == "failed" and v["attempts"] == 2 and v["log"] is None
    assert v["reason"].count("died (signal 9)") == 2, v["reason"]
    assert trim["status"] == "failed" and trim["attempts"] == 2
    assert trim["reason"].startswith("TrimError") and "150" in trim["reason"]
    assert ok["status"] == "ok" and ok["attempts"] == 1 and ok["retried_after"] == ""
    assert (res.flown, res.skipped, res.failed) == (1, 0, 2)
    again = run_campaign(runs, backend="local", workers=1, out=out, progress=False)
    assert (again.flown, again.skipped, again.failed) == (1, 1, 1)
    assert again.rows[0]["status"] == "ok"


def test_a_pool_whose_workers_cannot_start_says_so_once(tmp_path):
    """A driver read from stdin: spawned workers cannot import its __main__ and die before
    they take a run. One clear error, not every run "failed" twice."""
    script = f"from harness.campaign import run_campaign\nrun_campaign([{SHORT!r}], " \
             f"backend='local', workers=1, out={str(tmp_path / 'c')!r}, progress=False)\n"
    res = subprocess.run([sys.executable, "-"], input=script, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode != 0
    assert "the local pool's worker could not start (exit code 1" in res.stderr
    assert not (tmp_path / "c" / "results").exists()


# ---------------------------------------------------------------------------------------- Ray
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ensure_ray_token(folder: Path) -> None:
    """Ray 2.61 starts a head only with an authentication token: where this machine has none
    (no ~/.ray/auth_token, no RAY_AUTH_TOKEN_PATH), one in ``folder`` for this test's head and
    driver."""
    if os.environ.get("RAY_AUTH_TOKEN_PATH") or (Path.home() / ".ray" / "auth_token").exists():
        return
    token = folder / "auth_token"
    token.write_text(secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)


@pytest.fixture(scope="module")
def ray_address(tmp_path_factory):
    """A Ray cluster on 127.0.0.1: .ci/run's (VIPER_RAY_ADDRESS), else a head started here
    (``ray start --head --block``, stopped by its own process id afterwards)."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]'); "
                        ".ci/run installs it")
    if os.environ.get("VIPER_RAY_ADDRESS"):
        yield os.environ["VIPER_RAY_ADDRESS"]
        return
    ray_cli = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    port = _free_port()
    # its own temp folder (short: Ray's sockets live there), so the head leaves no
    # /tmp/ray/ray_current_cluster behind for another ray.init() on this machine to find
    temp = Path(tempfile.mkdtemp(prefix="vray", dir="/tmp"))
    _ensure_ray_token(temp)
    head = subprocess.Popen(
        [ray_cli, "start", "--head", "--block", "--node-ip-address=127.0.0.1",
         f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
         "--disable-usage-stats", f"--temp-dir={temp}"], stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
        start_new_session=True)
    address = f"127.0.0.1:{port}"
    try:
        import ray

        deadline = time.monotonic() + 90
        while True:
            try:
                ray.init(address=address, log_to_driver=False)
                ray.shutdown()
                break
            except (ConnectionError, RuntimeError):
                assert head.poll() is None and time.monotonic() < deadline, "no Ray head"
                time.sleep(1.0)
        yield address
    finally:
        head.terminate()  # `ray start --block` stops the processes it started
        try:
            head.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)


def test_ray_cluster_flies_the_same_logs_and_retries_a_killed_worker(tmp_path, ray_address):
    """On the cluster: the logs equal those flown here; the worker flying the first run is
    SIGKILLed once mid-flight, and the run is flown again on another."""
    runs = [_short(vt_fps=460.0, seed=2, duration_s=10.0), _short(vt_fps=540.0, seed=2),
            _short(controller="lmpc")]
    out = tmp_path / "ray"
    with _Killer(_log_of(runs, 0, out), times=1) as killer:
        ray_res = run_campaign(runs, backend="ray", address=ray_address, workers=2, out=out,
                               progress=False)
    assert (ray_res.flown, ray_res.failed) == (3, 0)
    assert len(killer.killed) == 1
    first = ray_res.rows[0]
    assert first["attempts"] == 2 and "worker died" in first["retried_after"], first
    assert all(r["worker"] for r in ray_res.rows)
    here = run_campaign(runs, backend="inline", out=tmp_path / "inline", progress=False)
    for i in range(3):  # the retried run too
        assert ray_res.rows[i]["run_id"] == here.rows[i]["run_id"]
        assert log_digest(ray_res.log(i)) == log_digest(here.log(i))
        assert ray_res.rows[i]["alpha.max_abs_error"] == here.rows[i]["alpha.max_abs_error"]


# ------------------------------------------------------------------------ the command line
def test_command_line_flies_a_spec_and_reports(tmp_path, capsys):
    spec = tmp_path / "two.toml"
    spec.write_text('name = "two"\n[base]\nmaneuver = "pullup"\ncontroller = "lqr"\n'
                    'duration_s = 2.5\n[grid]\ntarget_deg = [20.0, 30.0]\n')
    out = tmp_path / "out"
    assert main(["campaign", str(spec), "--backend", "inline", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "campaign two: 2 runs: 2 flown, 0 skipped" in text
    assert "alpha_max_deg" in text and "2/2" in text and "rise time" in text
    assert (out / "report" / "distributions.png").exists()
    assert (out / "report" / "metrics_vs_target_deg.png").exists()
    assert main(["campaign", "report", str(out), "--no-plots"]) == 0
    assert "2 runs: 2 ok, 0 aborted, 0 failed" in capsys.readouterr().out


@pytest.mark.parametrize("args, said", [
    (["campaign", "nope"], "unknown campaign spec 'nope'"),
    (["campaign", "report"], "report needs the campaign's folder"),
    (["campaign", "report", "/nonexistent/x"], "'/nonexistent/x' does not exist"),
    (["campaign", "smoke", "extra"], "unexpected argument 'extra'"),
    (["campaign", "smoke", "--address", "1.2.3.4:1"], "an address (1.2.3.4:1) is for the ray"),
])
def test_command_line_refuses_bad_input_in_one_line(args, said, capsys, tmp_path):
    assert main([*args, "--out", str(tmp_path / "o")] if "report" not in args else args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and said in err[0], err


def test_a_run_that_cannot_fly_stops_the_campaign_before_any_flies(tmp_path, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text('[base]\nmaneuver = "pullup"\n[grid]\ntarget_deg = [20.0, 60.0]\n')
    assert main(["campaign", str(spec), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "run 1 (target_deg=60.0)" in err and "outside the aerodynamic tables" in err
    assert not (tmp_path / "o" / "results").exists()


def test_a_bad_option_in_one_run_stops_the_campaign_before_any_flies(tmp_path):
    """Runs that differ only in their options are each checked: the second's is refused by
    name at plan time, not recorded as a failed run after the first has flown."""
    from harness.campaign.runner import plan

    runs = [{**SHORT, "controller": "lmpc", "controller_options": {"N": n}} for n in (5, 1.5)]
    with pytest.raises(ValueError, match=r'run 1 .*lmpc option "N" = 1.5; allowed: an integer'):
        plan(runs, tmp_path / "o")
    assert not (tmp_path / "o" / "results").exists()
