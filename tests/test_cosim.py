"""Co-simulation over the lockstep socket: real sockets, real processes (viper serve-controller,
a C peer built by gcc), the real JSBSim plant, logs read back with the mcap reader."""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aircraft.states import S, U
from controllers import wire
from harness.bridge import RunConfig, run
from harness.cli import main
from harness.log import read_run
from harness.metrics import run_metrics
from harness.report import verdict

ROOT = Path(__file__).resolve().parents[1]
KA, KQ = 0.5, 0.2  # tests/c/viper_peer.c's law


@pytest.fixture(scope="session")
def c_peer(tmp_path_factory) -> Path:
    """tests/c/viper_peer.c, compiled by gcc."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    exe = tmp_path_factory.mktemp("c") / "viper_peer"
    subprocess.run([gcc, "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off",
                    "-o", str(exe), str(ROOT / "tests/c/viper_peer.c")], check=True)
    return exe


@contextlib.contextmanager
def listening(cmd: list[str], sock: Path, timeout_s: float = 60.0):
    """Start a peer process and wait until its socket exists; kill it afterwards."""
    with contextlib.suppress(FileNotFoundError):
        sock.unlink()
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + timeout_s
        while not sock.exists():
            assert p.poll() is None, f"the peer exited: {p.stderr.read()}"
            assert time.monotonic() < t_end, "the peer never listened"
            time.sleep(0.02)
        yield p
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(10)


def served(name: str, sock: Path, *args: str):
    return listening([sys.executable, "-m", "harness.cli", "serve-controller", name, "--listen",
                      f"unix:{sock}", "--once", *args], sock)


def _cfg(tmp_path, name, controller="remote", duration_s=2.0, **kw) -> RunConfig:
    return RunConfig(maneuver="pullup", controller=controller, duration_s=duration_s,
                     out=tmp_path / f"{name}.mcap", **kw)


def _remote(tmp_path, name, sock, **kw) -> RunConfig:
    opts = {"address": f"unix:{sock}", **kw.pop("options", {})}
    return _cfg(tmp_path, name, controller_options=opts, **kw)


def _c_law(log) -> np.ndarray:
    """viper_peer.c's elevator, computed here from what the log says it was sent."""
    e0 = np.array(log.metadata["run"]["trim_u"])[U.ELEVATOR]
    x, r = log.control["x_hat"], log.control["ref"]["alpha"]
    return e0 + KA * (x[:, S.ALPHA] - r) + KQ * x[:, S.Q]


# ------------------------------------------------------------------------ the protocol page
def test_the_protocol_page_holds_the_codes_tables():
    page = (ROOT / "docs/wire-protocol.md").read_text()
    for block in wire.field_table().split("\n\n"):
        assert block in page, f"docs/wire-protocol.md lacks (or differs from):\n{block}"
    assert f"version {wire.VERSION}" in page
    assert wire.step_length(3) == 8 * (1 + 11 + 4 + 3 + 3 * 4)


# --------------------------------------------------------------------------- the LQR remote
def test_lqr_served_remotely_flies_the_in_process_lqr_to_the_bit(tmp_path):
    sock = tmp_path / "lqr.sock"
    here = read_run(run(_cfg(tmp_path, "here", controller="lqr")).log_path)
    with served("lqr", sock) as p:
        res = run(_remote(tmp_path, "there", sock, options={"controller": "lqr"}))
        assert p.wait(30) == 0
    there = read_run(res.log_path)
    assert res.status == "ok"
    np.testing.assert_array_equal(there.control["u_cmd"], here.control["u_cmd"])
    np.testing.assert_array_equal(there.plant["x"], here.plant["x"])  # the same truth
    np.testing.assert_array_equal(there.control["extra"]["z_alpha_deg_s"],
                                  here.control["extra"]["z_alpha_deg_s"])
    assert there.control["status"] == here.control["status"]
    ev = [e for e in there.events if e["kind"] == "controller_connected"]
    assert len(ev) == 1 and ev[0]["text"].startswith("lqr at unix:")
    # the timings are wall clock, under the one key: the bridge's call, the round trip, the
    # peer LQR's own solve (never in extra, which is the in-process LQR's exactly)
    wall = there.control["wall_clock_s"]
    assert {"controller", "controller.round_trip", "controller.solve"} <= set(wall)
    assert np.all(wall["controller.solve"] < wall["controller.round_trip"])
    assert np.all(wall["controller.round_trip"] <= wall["controller"])
    assert set(there.control["extra"]) == set(here.control["extra"])
    assert there.metadata["run"]["estimator_used"] == "passthrough"  # the preset's, as lqr's


def test_a_peer_running_another_controller_than_asked_is_refused(tmp_path, capsys):
    sock = tmp_path / "hold.sock"
    with served("hold", sock):
        code = main(["run", "pullup", "--controller", "remote", "--option",
                     f"address=unix:{sock}", "--option", "controller=lqr", "--out",
                     str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err
    assert code == 2 and "runs 'hold', not 'lqr'" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


def test_over_tcp_the_served_hold_holds_the_trim(tmp_path):
    with socket.socket() as probe:  # a free port on the loopback
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    p = subprocess.Popen([sys.executable, "-m", "harness.cli", "serve-controller", "hold",
                          "--listen", f"tcp:127.0.0.1:{port}", "--once"],
                         stderr=subprocess.PIPE, text=True)
    try:
        assert "listening at" in p.stderr.readline()
        res = run(_cfg(tmp_path, "tcp", duration_s=1.0,
                       controller_options={"address": f"tcp:127.0.0.1:{port}"}))
        assert p.wait(30) == 0
    finally:
        if p.poll() is None:
            p.kill()
    log = read_run(res.log_path)
    assert res.status == "ok" and len(log.control["t_s"]) == 50
    np.testing.assert_array_equal(log.control["u_cmd"],
                                  np.tile(log.metadata["run"]["trim_u"], (50, 1)))


# --------------------------------------------------------------------------------- C peer
def test_a_c_peer_flies_its_law_exactly(tmp_path, c_peer):
    sock = tmp_path / "c.sock"
    with listening([str(c_peer), str(sock)], sock) as p:
        res = run(_remote(tmp_path, "c", sock))
        assert p.wait(10) == 0  # it got BYE and exited cleanly
    log = read_run(res.log_path)
    assert res.status == "ok" and res.control_steps == 100
    # what C computed from what it was sent is what Python computes from the log, to the bit
    np.testing.assert_array_equal(log.control["u_cmd"][:, U.ELEVATOR], _c_law(log))
    np.testing.assert_array_equal(log.control["u_cmd"][:, U.THROTTLE],
                                  log.metadata["run"]["trim_u"][U.THROTTLE])
    alpha_deg = np.degrees(log.plant["x"][:, S.ALPHA])
    assert alpha_deg[-1] > alpha_deg[0] + 5  # it follows the pull-up's reference up


def test_a_peer_that_answers_late_holds_the_command_and_stays_in_step(tmp_path, c_peer):
    """The answer to step 10 comes 125 ms late against a 50 ms deadline: steps 10 and 11 hold
    the last command, the late answer is discarded and logged with its lateness (~75 ms), and
    every step that got an answer got its own (the law matches step by step: no step took
    another's). A loaded machine may make the peer miss another step now and then; each such
    step holds too, and is counted."""
    sock = tmp_path / "late.sock"
    with listening([str(c_peer), str(sock), "--sleep-at", "10", "--sleep-ms", "125"], sock):
        res = run(_remote(tmp_path, "late", sock, deadline_ms=50.0))
    log = read_run(res.log_path)
    status = log.control["status"]
    missed = [k for k, s in enumerate(status) if s == "deadline_miss"]
    assert res.status == "ok" and res.deadline_misses == len(missed)
    assert {10, 11} <= set(missed)
    u = log.control["u_cmd"]
    for k in missed:
        np.testing.assert_array_equal(u[k], u[k - 1])
    ok = [k for k, s in enumerate(status) if s == "ok"]
    assert len(ok) == 100 - len(missed)
    np.testing.assert_array_equal(u[ok, U.ELEVATOR], _c_law(log)[ok])
    (miss,) = [e for e in log.events if e["kind"] == "deadline_miss" and e["step"] == 10]
    assert miss["held_steps"] >= 2 and miss["t_step_s"] == pytest.approx(0.2)
    assert 0.05 < miss["lateness_s"] < 0.5  # slept 125 ms from a 50 ms deadline
    m = run_metrics(log)
    assert m["deadline"]["held_steps"] == len(missed) and m["deadline"]["late_answers"] >= 1
    assert f"{len(missed)} control steps missed the 50 ms deadline" in verdict(log, m)


def test_a_peer_killed_mid_run_aborts_the_run_with_its_log_readable(tmp_path, c_peer, capsys):
    sock = tmp_path / "dies.sock"
    out = tmp_path / "dies.mcap"
    with listening([str(c_peer), str(sock), "--die-at", "20"], sock) as p:
        code = main(["run", "pullup", "--controller", "remote", "--option",
                     f"address=unix:{sock}", "--duration", "2", "--out", str(out), "--quiet"])
        assert p.wait(10) == -signal.SIGKILL
    err = capsys.readouterr().err
    assert code == 3 and "the peer closed the connection" in err and str(out) in err
    log = read_run(out)
    assert log.metadata["outcome"]["status"] == "aborted"
    assert len(log.control["t_s"]) == 20  # steps 0..19 answered, 20 never
    assert log.events[-1]["kind"] == "run_aborted"


def test_a_malformed_message_aborts_the_run_naming_it(tmp_path, c_peer):
    sock = tmp_path / "garbage.sock"
    with listening([str(c_peer), str(sock), "--garbage-at", "5"], sock):
        res = run(_remote(tmp_path, "garbage", sock))
    assert res.status == "aborted" and "malformed message" in res.reason
    assert len(read_run(res.log_path).control["t_s"]) == 5


def test_a_hung_peer_without_a_deadline_times_out(tmp_path, c_peer):
    sock = tmp_path / "hung.sock"
    with listening([str(c_peer), str(sock), "--sleep-at", "3", "--sleep-ms", "60000"], sock):
        t0 = time.perf_counter()
        res = run(_remote(tmp_path, "hung", sock, options={"timeout_s": 0.5}))
        assert time.perf_counter() - t0 < 30
    assert res.status == "aborted" and "no answer to step 3" in res.reason
    assert len(read_run(res.log_path).control["t_s"]) == 3


def test_a_version_mismatch_at_the_handshake_is_one_line_and_no_log(tmp_path, c_peer, capsys):
    sock = tmp_path / "v2.sock"
    out = tmp_path / "v2.mcap"
    with listening([str(c_peer), str(sock), "--version", "2"], sock):
        code = main(["run", "pullup", "--controller", "remote", "--option",
                     f"address=unix:{sock}", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and not out.exists()
    assert "speaks protocol version 2; this side speaks 1" in err


def test_the_server_answers_another_versions_hello_with_an_error(tmp_path):
    sock = tmp_path / "srv.sock"
    with served("hold", sock) as p:
        s = socket.socket(socket.AF_UNIX)
        s.connect(str(sock))
        s.sendall(wire.frame(wire.HELLO, 0, b"\0" * 20, version=7))
        s.settimeout(10)
        data = s.recv(4096)
        s.close()
        assert p.wait(30) == 0  # it refused that run and, --once, exited
    magic, version, kind, _, n = wire.HEADER.unpack(data[:16])
    assert (magic, version, kind) == (wire.MAGIC, 1, wire.ERROR)
    assert b"version 7; this side speaks 1" in data[16:16 + n]


# ---------------------------------------------------------------------------- bad input
def test_nobody_listening_is_a_one_line_error_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "none.mcap"
    code = main(["run", "pullup", "--controller", "remote", "--option",
                 f"address=unix:{tmp_path / 'nobody.sock'}", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "cannot connect to the remote controller" in err
    assert len(err.splitlines()) == 1 and not out.exists()


@pytest.mark.parametrize("args, says", [
    (["--controller", "lqr", "--deadline-ms", "5"], "a deadline is for controllers outside"),
    (["--controller", "remote", "--option", "address=udp:x"], "allowed: unix:/path/to.sock"),
    (["--controller", "remote"], "needs --option address="),
    (["--controller", "remote", "--option", "address=unix:/x", "--option", "adress=1"],
     'unknown remote option "adress" (did you mean "address"?)'),
    (["--controller", "remote", "--option", "address=unix:/x", "--deadline-ms", "0"],
     "--deadline-ms"),
])
def test_bad_cosim_input_is_refused_in_one_line(tmp_path, capsys, args, says):
    out = tmp_path / "bad.mcap"
    try:
        code = main(["run", "pullup", *args, "--out", str(out)])
    except SystemExit as e:  # argparse's own refusal
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and says in err and len(err.splitlines()) == 1 and not out.exists()


def test_serve_controller_refuses_an_unknown_controller(capsys):
    assert main(["serve-controller", "nope", "--listen", "unix:/tmp/x.sock"]) == 2
    assert "unknown controller 'nope'" in capsys.readouterr().err


def test_a_message_cut_by_a_deadline_is_read_whole_next_time():
    """A deadline that passes mid-message keeps what came: the next read resumes there, so
    the stream never desynchronises (a late answer is then read whole and judged by seq)."""
    a, b = socket.socketpair()
    with a, b:
        reader = wire.FrameReader(a)
        msg = wire.command(7, np.arange(4.0))
        b.sendall(msg[:10])  # part of the header
        with pytest.raises(wire.PeerTimeout):
            reader.read(time.monotonic() + 0.05, "COMMAND")
        b.sendall(msg[10:20])  # the header and a little
        with pytest.raises(wire.PeerTimeout):
            reader.read(time.monotonic(), "COMMAND")  # no time left: still looked at
        b.sendall(msg[20:] + wire.command(8, np.ones(4)))  # the rest, and the next at once
        kind, seq, payload = reader.read(time.monotonic(), "COMMAND")
        assert (kind, seq) == (wire.COMMAND, 7)
        np.testing.assert_array_equal(wire.unpack_command(payload)[0], np.arange(4.0))
        assert reader.read(time.monotonic(), "COMMAND")[1] == 8
        b.sendall(b"VIPX" + bytes(12))
        with pytest.raises(wire.PeerError, match="malformed message: header begins b'VIPX'"):
            reader.read(time.monotonic() + 1, "COMMAND")


def test_addresses():
    assert wire.parse_address("unix:/tmp/a.sock") == (socket.AF_UNIX, "/tmp/a.sock")
    assert wire.parse_address("tcp:127.0.0.1:5555") == (socket.AF_INET, ("127.0.0.1", 5555))
    for bad in ("tcp:host", "tcp:host:0", "unix:", "/tmp/a.sock"):
        with pytest.raises(ValueError, match="allowed"):
            wire.parse_address(bad)


# ------------------------------------------------- the registry, options, the peer's design
def test_remote_and_fmu_are_registered_with_typed_options_and_the_presets_estimator(capsys):
    from harness.bridge import check_config

    assert main(["list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for name, required in (("remote", "address"), ("fmu", "path")):
        d = data["controllers"][name]
        assert d["external"] is True and d["estimator"] is None and d["estimators"] == "any"
        opts = {o["name"]: o for o in d["options"]}
        assert {required, "timeout_s", "peer_options", "disturbances"} <= set(opts)
        assert opts["timeout_s"]["range"] == "> 0 and <= 3600" and opts["timeout_s"]["unit"] == "s"
        assert all(name not in cp for cp in data["maneuvers"]["pullup"]["flown_by"])
    assert main(["list"]) == 0
    assert ("any plant; tracks what the controller outside this process tracks; any estimator "
            "(default: the sensor preset's)") in capsys.readouterr().out
    # the estimator is the sensor preset's, and the disturbance handed on is what it estimates
    for sensors, est, channels in (("full", "passthrough", ()), ("alpha-psi", "ukf", ("q", "r"))):
        c = check_config(RunConfig(controller="remote", sensors=sensors,
                                   controller_options={"address": "unix:/x"}))
        assert (c.estimator, c.controller_options.disturbances) == (est, channels)
    with pytest.raises(ValueError, match=r"reads the disturbance channel\(s\) alpha .*estimator "
                                         "'ukf' does not estimate"):
        check_config(RunConfig(controller="remote", sensors="alpha-psi", controller_options={
            "address": "unix:/x", "disturbances": ["alpha"]}))


def _context(plant: str = "jsbsim", **kw) -> dict:
    """A run's context as HELLO sends it (the linear plant's trim: it is instant)."""
    from aircraft.sensors import preset
    from core.interfaces import ControllerContext
    from core.reference import ReferenceSchedule
    from harness import maneuvers, registry

    man = maneuvers.load("pullup")
    trim = registry.build("plant", "linear", dt_s=0.01).trim(man.vt_fps, man.alt_ft)
    ctx = ControllerContext(registry.plant_info(plant), trim, 0.02,
                            ReferenceSchedule(man, trim.x), man, preset("full"))
    return wire.context_to_json(ctx, kw.get("options", {}), kw.get("disturbances", ()))


def test_the_peer_designs_its_controller_through_the_registry():
    """serve-controller's design: the fit, the typed options (the run's over its own), the
    disturbance paired with what the run's estimator estimates, as in process."""
    from controllers.hold import Hold
    from core.options import NoOptions
    from harness.serve import design

    controller, ctx = design("hold", _context(), {})
    assert isinstance(controller, Hold) and ctx.options == NoOptions()
    np.testing.assert_array_equal(controller.u, ctx.trim.u)
    with pytest.raises(ValueError, match="controller 'lqr' has no design model for airframe "
                                         "f16-longitudinal"):
        design("lqr", _context("linear"), {})
    with pytest.raises(ValueError, match='unknown lqr option "schedule" \\(did you mean '
                                         '"scheduled"'):
        design("lqr", _context(options={"schedule": False}), {})
    with pytest.raises(ValueError, match='lqr option "ref_filter_rad_s" = 100'):
        design("lqr", _context(), {"ref_filter_rad_s": 100})  # this side's, checked too
    with pytest.raises(ValueError, match=r"nmpc' reads the disturbance channel\(s\) alpha .*"
                                         r"which the run's estimator does not estimate \(it "
                                         r"estimates: q\)"):
        design("nmpc", _context(options={"disturbances": ["alpha"]}, disturbances=("q",)), {})


def test_serve_controller_refuses_an_unknown_option_before_listening(tmp_path, capsys):
    sock = tmp_path / "never.sock"
    assert main(["serve-controller", "lqr", "--listen", f"unix:{sock}", "--option",
                 "schedule=false"]) == 2
    err = capsys.readouterr().err
    assert 'unknown lqr option "schedule"' in err and len(err.splitlines()) == 1
    assert not sock.exists()


def test_a_remote_controller_reads_the_estimate_and_disturbance_the_bridge_hands_it(
        tmp_path, monkeypatch):
    """With the alpha and psi sensors the run gets the preset's UKF: the peer is handed its
    estimate and its q, r disturbance over the socket, to the bit what the same controller
    is handed in process."""
    import threading

    from harness import registry
    from harness.serve import serve
    from tests import stub_controllers

    entry = registry.Entry("controller", "recording", "test", "tests.stub_controllers:"
                           "make_recording", tracks={registry.ANY: ("alpha",)})
    monkeypatch.setitem(registry.ENTRIES, ("controller", "recording"), entry)
    sock = tmp_path / "rec.sock"
    seen = {}
    for name in ("here", "there"):
        stub_controllers.RECORDED.clear()
        if name == "here":
            run(_cfg(tmp_path, name, controller="recording", duration_s=1.0,
                     sensors="alpha-psi"))
        else:
            peer = threading.Thread(target=serve, args=(f"unix:{sock}", "recording", {}),
                                    kwargs={"once": True, "log": lambda s: None})
            peer.start()
            while not sock.exists():
                time.sleep(0.01)
            res = run(_remote(tmp_path, name, sock, duration_s=1.0, sensors="alpha-psi"))
            peer.join(30)
            assert res.status == "ok"
        seen[name] = list(stub_controllers.RECORDED)
    assert len(seen["here"]) == len(seen["there"]) == 50
    for a, b in zip(seen["here"], seen["there"], strict=True):
        assert a.disturbance.channels == b.disturbance.channels == ("q", "r")
        np.testing.assert_array_equal(a.disturbance.values, b.disturbance.values)
        np.testing.assert_array_equal(a.x_hat, b.x_hat)
    assert np.any(seen["there"][-1].disturbance.values != 0)  # the UKF estimated something
