"""The Rerun view: real .rrd recordings written headless and read back with Rerun's own reader.

The records fed in are a physically consistent straight, level flight (theta = alpha, so the
flight path is horizontal) at heading 30 deg with a steady wind, an alpha that moves, an
elevator limit that a fault pulls in, measurement gaps (null) and controller diagnostics, in
the fixed log format, written to a real MCAP file with harness.log.RunLog.
"""

from __future__ import annotations

import base64
import contextlib
import io
import itertools
import json
import math
import os
import shutil
import socket
import subprocess
import time
import urllib.parse
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
from PIL import Image
from rerun.chunk import RrdReader

from aircraft.states import DEG, STATE_NAMES, S, U
from harness.log import RunLog, read_run, versions
from harness.rerun_view import (
    INPUT_PLOTS,
    STATE_PLOTS,
    VELOCITY_ARROW_S,
    RerunSink,
    f16_mesh,
    quat_body_to_ned,
    recording_name,
    replay,
    rerun_binary,
    velocity_ned,
)

DT = 0.01
N_PLANT = 201  # 2 s at 100 Hz, the initial state included
K = 2  # control every 2nd plant step
VT, PSI, H0 = 500.0, 30 * DEG, 15000.0
WIND = np.array([10.0, -5.0, 0.0])
ELEV_UPPER_FAULT = 10 * DEG


def _alpha(t: float) -> float:
    return 3 * DEG + 2 * DEG * math.sin(2 * t)


def make_records() -> tuple[list[tuple[str, float, dict]], dict]:
    """(topic, t_s, msg) in the order the bridge writes them, and the outcome."""
    recs: list[tuple[str, float, dict]] = []
    ev = lambda t, kind, text: recs.append(("/events", t, {"t_s": t, "kind": kind, "text": text}))  # noqa: E731
    ev(0.0, "run_start", "synthetic level flight")
    ground = VT * np.array([math.cos(PSI), math.sin(PSI), 0.0]) + WIND
    for i in range(N_PLANT):
        t = i * DT
        a = _alpha(t)
        x = [VT, a, 0.0, 0.0, a, PSI, 0.0, 0.0, 0.0, H0, 40.0]
        upper = [1.0, ELEV_UPPER_FAULT if t >= 1.0 else 25 * DEG, 21.5 * DEG, 30 * DEG]
        elev = min(-2 * DEG + 15 * DEG * t, upper[U.ELEVATOR])  # rides the moved limit
        if i % K == 0 and i < N_PLANT - 1:
            meas = [v + 0.001 for v in x]
            meas[S.H] = None  # no altimeter
            meas[S.PA] = None
            recs.append(("/control", t, {
                "t_s": t, "meas_x": meas, "meas_surfaces": [None, elev, 0.0, 0.0],
                "x_hat": [v - 0.002 for v in x], "ref": {"alpha": 8 * DEG if t >= 0.5 else 3 * DEG,
                                                          "beta": 0.0, "phi": 0.0},
                "u_cmd": [0.4, elev, 0.0, 0.0], "solve_time_s": 0.002 + 1e-5 * i,
                "iterations": i % 7, "status": "ok", "cost": None if i % 4 else 0.5 * i,
                "extra": {"slack": 0.1 * i},
            }))
        if i == 100:
            ev(t, "fault_start", "elevator stall load: upper limit to 10 deg")
            ev(t, "limits_reconfigured", "elevator upper 10 deg")
        recs.append(("/plant", t, {
            "t_s": t, "x": x, "north_ft": ground[0] * t, "east_ft": ground[1] * t,
            "surfaces": [0.4, elev, 0.0, 0.0], "u_cmd": [0.4, elev + 0.5 * DEG, 0.0, 0.0],
            "limits_lower": [0.0, -25 * DEG, -21.5 * DEG, -30 * DEG], "limits_upper": upper,
            "wind_ned_fps": WIND.tolist(),
        }))
    ev((N_PLANT - 1) * DT, "run_end", "completed")
    return recs, {"status": "ok", "reason": "completed", "plant_steps": N_PLANT - 1}


def write_log(path, recs, outcome):
    log = RunLog(path, {"maneuver": "pullup", "controller": "lqr", "seed": 0}, versions())
    for topic, t, msg in recs:
        log.write(topic, t, msg)
    log.close(outcome)
    return path


def read_rrd(path) -> tuple[dict, dict]:
    """Temporal data {entity: {component: {t_ns: [values in row order]}}}, static data
    {entity: {component: value}}; what Rerun's own reader finds in the file."""
    temporal: dict = defaultdict(lambda: defaultdict(dict))
    static: dict = defaultdict(dict)
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch()
        comps = [c for c in rb.schema.names if ":" in c]
        if ch.is_static:
            for c in comps:
                static[ch.entity_path][c] = rb.column(c).to_pylist()[-1]
            continue
        t = rb.column("sim_time").cast(pa.int64()).to_pylist()
        for c in comps:
            col = temporal[ch.entity_path][c]
            for ti, v in zip(t, rb.column(c).to_pylist(), strict=True):
                col.setdefault(ti, []).append(v)
    return temporal, static


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    d = tmp_path_factory.mktemp("rerun")
    recs, outcome = make_records()
    log = write_log(d / "run.mcap", recs, outcome)
    replay(log, save=d / "replay.rrd")
    live = RerunSink("live", mode="save", path=d / "live.rrd", flush_rows=37)  # odd chunking
    for topic, t, msg in recs:
        live.write(topic, t, msg)
    live.close(outcome)
    return {"log": log, "replay": d / "replay.rrd", "live": d / "live.rrd",
            "data": read_run(log), "rrd": read_rrd(d / "replay.rrd")}


def _series(temporal, entity, comp="Scalars:scalars"):
    col = temporal[entity][comp]
    assert all(len(v) == 1 for v in col.values()), f"{entity}: more than one row at a time"
    t = np.array(sorted(col)) * 1e-9
    return t, np.array([col[k][0] for k in sorted(col)]).squeeze(-1)


def _rows(temporal, entity, comp):
    """All rows of one component in time order (several at one time stay in logged order)."""
    col = temporal[entity][comp]
    return [v for k in sorted(col) for v in col[k]]


def test_entities_and_row_counts_match_the_log(saved):
    temporal, static = saved["rrd"]
    run = saved["data"]
    n_plant, n_ctrl = len(run.plant["t_s"]), len(run.control["t_s"])
    assert (n_plant, n_ctrl) == (N_PLANT, 100)
    for e in ("world/aircraft", "world/trail", "world/velocity"):
        assert len(next(iter(temporal[f"/{e}"].values()))) == n_plant, e
    for sig in STATE_PLOTS:
        assert len(temporal[f"/plots/{sig}/truth"]["Scalars:scalars"]) == n_plant
        assert len(temporal[f"/plots/{sig}/estimate"]["Scalars:scalars"]) == n_ctrl
    for sig in INPUT_PLOTS:
        for series in ("command", "actual", "lower_limit", "upper_limit"):
            assert len(temporal[f"/plots/{sig}/{series}"]["Scalars:scalars"]) == n_plant
    # measured only where measured: h and pa are null in every /control record
    assert len(temporal["/plots/alpha_deg/measured"]["Scalars:scalars"]) == n_ctrl
    assert "/plots/h_ft/measured" not in temporal and "/plots/pa_pct/measured" not in temporal
    assert "/plots/throttle/measured" not in temporal
    assert len(temporal["/plots/elevator_deg/measured"]["Scalars:scalars"]) == n_ctrl
    # references exist for the tracked signals only
    refs = {e.split("/")[2] for e in temporal if e.endswith("/reference")}
    assert refs == {"alpha_deg", "beta_deg", "phi_deg"}
    # cost is null on 3 control steps of 4; solver time and iterations on every one
    assert len(temporal["/plots/solver/cost"]["Scalars:scalars"]) == n_ctrl // 2
    assert len(temporal["/plots/solver/iterations"]["Scalars:scalars"]) == n_ctrl
    assert len(temporal["/plots/extra/slack"]["Scalars:scalars"]) == n_ctrl
    assert len(_rows(temporal, "/events", "TextLog:text")) == len(run.events) == 4
    assert "Mesh3D:vertex_positions" in static["/world/aircraft/body"]
    assert "TransformAxes3D:axis_length" in static["/world/aircraft"]


def test_values_are_the_logged_ones_in_display_units(saved):
    temporal, _ = saved["rrd"]
    run = saved["data"]
    t, alpha = _series(temporal, "/plots/alpha_deg/truth")
    np.testing.assert_allclose(t, run.plant["t_s"], atol=1e-9)
    np.testing.assert_allclose(alpha, run.plant["x"][:, S.ALPHA] / DEG, rtol=1e-12)
    _, h = _series(temporal, "/plots/h_ft/truth")
    np.testing.assert_array_equal(h, H0)
    t, ref = _series(temporal, "/plots/alpha_deg/reference")
    np.testing.assert_allclose(ref, np.where(t >= 0.5, 8.0, 3.0), rtol=1e-12)
    _, ms = _series(temporal, "/plots/solver/solve_time_ms")
    np.testing.assert_allclose(ms, run.control["solve_time_s"] * 1e3, rtol=1e-12)
    # the fault: elevator upper limit at 25 deg, then 10 deg from t = 1 s, the surface riding it
    t, up = _series(temporal, "/plots/elevator_deg/upper_limit")
    np.testing.assert_allclose(up, np.where(t >= 1.0 - 1e-9, 10.0, 25.0), rtol=1e-12)
    _, act = _series(temporal, "/plots/elevator_deg/actual")
    assert np.all(act <= up + 1e-9) and np.sum(np.isclose(act, up)) > 50
    texts = [v[0] for v in _rows(temporal, "/events", "TextLog:text")]
    levels = [v[0] for v in _rows(temporal, "/events", "TextLog:level")]
    assert texts[1] == "[fault_start] elevator stall load: upper limit to 10 deg"
    assert levels == ["INFO", "WARN", "WARN", "INFO"]


def test_3d_pose_and_velocity_follow_the_flight(saved):
    temporal, _ = saved["rrd"]
    ac = temporal["/world/aircraft"]
    keys = sorted(ac["Transform3D:translation"])
    pos = np.array([ac["Transform3D:translation"][k][0][0] for k in keys])
    q = np.array([ac["Transform3D:quaternion"][k][0][0] for k in keys])
    t = np.array(keys) * 1e-9
    ground = VT * np.array([math.cos(PSI), math.sin(PSI), 0.0]) + WIND
    # NED world: x north, y east, z = -h (float32 in Rerun: ~1e-3 ft at 15000 ft)
    np.testing.assert_allclose(pos, np.column_stack([ground[0] * t, ground[1] * t,
                                                     np.full_like(t, -H0)]), atol=2e-3)
    # the body x axis (nose) points along heading PSI, pitched up by theta = alpha
    nose = np.array([_rotate(qi, [1.0, 0.0, 0.0]) for qi in q])
    theta = np.array([_alpha(ti) for ti in t])
    np.testing.assert_allclose(nose, np.column_stack([np.cos(theta) * math.cos(PSI),
                                                      np.cos(theta) * math.sin(PSI),
                                                      -np.sin(theta)]), atol=1e-6)
    # velocity vector: level flight (theta = alpha) plus the wind, drawn as VELOCITY_ARROW_S
    vel = temporal["/world/velocity"]
    vec = np.array([vel["Arrows3D:vectors"][k][0][0] for k in keys])
    org = np.array([vel["Arrows3D:origins"][k][0][0] for k in keys])
    np.testing.assert_allclose(vec, np.tile(ground * VELOCITY_ARROW_S, (len(t), 1)), atol=1e-3)
    np.testing.assert_allclose(org, pos, atol=1e-6)
    # trail: consecutive segments join up (across flushes: live == replay is tested below)
    strips = [temporal["/world/trail"]["LineStrips3D:strips"][k][0][0] for k in keys]
    for a, b in itertools.pairwise(strips):
        np.testing.assert_allclose(a[1], b[0], atol=1e-9)


def _rotate(q_xyzw, v):
    x, y, z, w = q_xyzw
    qv = np.array([x, y, z])
    v = np.asarray(v, float)
    return v + 2 * np.cross(qv, np.cross(qv, v) + w * v)


def test_live_and_replay_hold_the_same_entities_and_values(saved):
    live_t, live_s = read_rrd(saved["live"])
    rep_t, rep_s = read_rrd(saved["replay"])
    assert set(live_t) == set(rep_t)
    for e in rep_t:
        assert live_t[e] == rep_t[e], e  # every component, every time stamp, exactly
    ignore = {"/__properties", "/__properties/outcome"}  # names and the log's message counts
    assert {e for e in live_s if e not in ignore} == {e for e in rep_s if e not in ignore}
    for e in set(rep_s) - ignore:
        assert live_s[e] == rep_s[e], e


def test_each_recording_is_its_own_with_a_blueprint(saved):
    ids = set()
    for key in ("live", "replay"):
        r = RrdReader(saved[key])
        (rec,) = r.recordings()
        assert rec.application_id == "viper"
        ids.add(rec.recording_id)
        (bp,) = r.blueprints()
        views = {}
        for ch in r.stream(store=bp):
            rb = ch.to_record_batch()
            if "ViewBlueprint:class_identifier" in rb.schema.names:
                views[rb.column("ViewBlueprint:space_origin").to_pylist()[0][0]] = \
                    rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
            if "EyeControls3D:tracking_entity" in rb.schema.names:
                assert rb.column("EyeControls3D:tracking_entity").to_pylist()[0] == \
                    ["world/aircraft"]
        assert views["world"] == "3D" and views["events"] == "TextLog"
        for sig in STATE_PLOTS + INPUT_PLOTS:
            assert views[f"plots/{sig}"] == "TimeSeries"
    assert len(ids) == 2
    _, static = read_rrd(saved["replay"])
    name = static["/__properties"]["RecordingInfo:name"]
    assert name[0].startswith("pullup · lqr · ") and name[0].endswith("(replay)")


def test_quaternion_is_the_321_direction_cosine_matrix():
    rng = np.random.default_rng(1)
    phi, th, psi = rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50)
    q = quat_body_to_ned(phi, th, psi)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    for i in range(50):
        cf, sf, ct, st, cp, sp = (np.cos(phi[i]), np.sin(phi[i]), np.cos(th[i]), np.sin(th[i]),
                                  np.cos(psi[i]), np.sin(psi[i]))
        dcm = np.array([  # body -> NED, Stevens & Lewis (1.3-20) transposed
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct]])
        for axis in np.eye(3):
            np.testing.assert_allclose(_rotate(q[i], axis), dcm @ axis, atol=1e-12)
    # velocity: a 90 deg bank with beta = 0 and alpha = 10 deg points the w component east/west
    x = np.zeros((1, len(STATE_NAMES)))
    x[0, [S.VT, S.ALPHA, S.PHI]] = 500.0, 10 * DEG, 90 * DEG
    v = velocity_ned(x, np.zeros((1, 3)))[0]
    np.testing.assert_allclose(v, [500 * math.cos(10 * DEG), -500 * math.sin(10 * DEG), 0.0],
                               atol=1e-9)


def test_mesh_has_f16_proportions():
    v, t, c, n = f16_mesh()
    length, span = np.ptp(v[:, 0]), np.ptp(v[:, 1])
    assert 45 < length < 50  # F-16 length 49.3 ft with the pitot, 47 ft without
    assert 30 < span < 32.7  # span 31 ft without tip missiles, 32.7 ft with
    assert t.max() < len(v) and len(c) == len(v) and np.allclose(np.linalg.norm(n, axis=1), 1)
    assert v[:, 2].min() < -10  # the fin stands up (z is down in body axes)


def test_bad_mode_and_arguments_are_refused_clearly(tmp_path):
    with pytest.raises(ValueError, match="unknown Rerun mode 'web'; allowed: spawn, connect, save"):
        RerunSink("x", mode="web")
    with pytest.raises(ValueError, match="needs a path"):
        RerunSink("x", mode="save")
    with pytest.raises(ValueError, match="no Rerun viewer listening at rerun"):
        RerunSink("x", mode="connect", url=f"rerun+http://127.0.0.1:{_free_port()}/proxy")
    with pytest.raises(ValueError, match="not of the form rerun"):
        RerunSink("x", mode="connect", url="http://127.0.0.1:9876")
    with pytest.raises(FileNotFoundError, match="no MCAP log"):
        replay(tmp_path / "missing.mcap", save=tmp_path / "x.rrd")
    assert recording_name("harness/maneuvers/pullup.toml", "nmpc").startswith("pullup · nmpc · ")
    # a run refused before it starts leaves no recording behind
    from harness.cli import main

    rrd = tmp_path / "never.rrd"
    assert main(["run", "pullup", "--controller", "no-such", "--rerun-save", str(rrd)]) == 2
    assert not rrd.exists()


@pytest.mark.parametrize("plant", ["jsbsim", "linear"])
def test_viper_run_with_rerun_save_logs_the_same_and_replays_the_same(tmp_path, plant):
    """The CLI end to end on a real plant: streaming does not change the MCAP log, and the
    replay of that log holds what the live stream held."""
    from harness.cli import main
    from harness.log import iter_records
    from harness.topics import WALL_CLOCK_FIELDS

    common = ["run", "pullup", "--plant", plant, "--controller", "hold", "--duration", "2",
              "--fault", "elevator-stall"]
    a, b = tmp_path / "plain.mcap", tmp_path / "streamed.mcap"
    # exit 4: hold on a 2 s pull-up meets none of its criteria (the run itself completes)
    assert main([*common, "--out", str(a)]) == 4
    assert main([*common, "--out", str(b), "--rerun-save", str(tmp_path / "live.rrd")]) == 4
    def sim(path):  # every record but the wall-clock fields (they differ run to run)
        return [(tp, t, {k: v for k, v in m.items() if k not in WALL_CLOCK_FIELDS})
                for tp, t, m in iter_records(path)]

    assert sim(a) == sim(b) and len(sim(a)) > 300
    assert main(["replay", str(b), "--save", str(tmp_path / "replay.rrd")]) == 0
    live, _ = read_rrd(tmp_path / "live.rrd")
    rep, _ = read_rrd(tmp_path / "replay.rrd")
    assert set(live) == set(rep) and all(live[e] == rep[e] for e in rep)
    run = read_run(b)
    n = len(run.plant["t_s"])
    assert n == 201
    _, alpha = _series(rep, "/plots/alpha_deg/truth")
    np.testing.assert_allclose(alpha, run.plant["x"][:, S.ALPHA] / DEG, rtol=1e-12)
    t, low = _series(rep, "/plots/elevator_deg/lower_limit")
    np.testing.assert_allclose(low, run.plant["limits_lower"][:, U.ELEVATOR] / DEG, rtol=1e-12)
    # the stall load moves the limit: -25 deg until 1.5 s, rising towards -14 deg at 2 s
    np.testing.assert_allclose(low[t <= 1.5], -25.0, atol=1e-9)
    assert -14.6 < low[-1] < -14.0
    texts = [v[0] for v in _rows(rep, "/events", "TextLog:text")]
    assert len(texts) == len(run.events) and any(x.startswith("[fault_start]") for x in texts)


def test_live_stream_over_grpc_holds_what_the_replay_holds(saved, tmp_path):
    """connect mode end to end: a headless Rerun receiver (`rerun --save`) writes what it
    gets over gRPC to an .rrd, which must hold the replay's entities and values."""
    port, received = _free_port(), tmp_path / "received.rrd"
    server = subprocess.Popen([str(rerun_binary()), "--port", str(port), "--save",
                               str(received)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):  # until it listens
            with contextlib.suppress(OSError):
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            time.sleep(0.1)
        recs, outcome = make_records()
        sink = RerunSink("grpc", mode="connect", url=f"rerun+http://127.0.0.1:{port}/proxy",
                         flush_rows=50)
        for topic, t, msg in recs:
            sink.write(topic, t, msg)
        sink.close(outcome)
    finally:
        time.sleep(0.5)  # let the receiver write what it got
        server.terminate()
        server.wait(timeout=10)
    with pytest.warns(Warning, match="no footer"):  # a streamed file has no manifest
        got, _ = read_rrd(received)
    want, _ = saved["rrd"]
    assert set(got) == set(want) and all(got[e] == want[e] for e in want)


# ------------------------------------------------------------------ web viewer, headless Chromium


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _HeadlessChromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (fds 3 and 4), so no
    driver package or websocket library is needed."""

    def __init__(self, width: int = 1600, height: int = 900) -> None:
        to_chrome, self._w = os.pipe()
        self._r, from_chrome = os.pipe()
        hi_in, hi_out = os.dup(to_chrome), os.dup(from_chrome)  # not 3/4, so dup2 really moves

        def child_fds() -> None:
            os.dup2(hi_in, 3)
            os.dup2(hi_out, 4)

        self.proc = subprocess.Popen(
            ["chromium", "--headless=new", "--no-sandbox", "--disable-gpu",
             "--disable-background-networking", "--enable-unsafe-swiftshader",
             "--use-angle=swiftshader", f"--window-size={width},{height}",
             "--remote-debugging-pipe", "about:blank"],
            preexec_fn=child_fds, close_fds=False, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        for fd in (to_chrome, from_chrome, hi_in, hi_out):
            os.close(fd)
        self._buf, self._id = b"", 0
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target,
                                 flatten=True)["sessionId"]

    def call(self, method: str, session: str | None = None, **params) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    assert "error" not in reply, reply
                    return reply["result"]
            chunk = os.read(self._r, 1 << 20)
            assert chunk, "chromium closed the DevTools pipe"
            self._buf += chunk

    def screenshot(self) -> np.ndarray:
        png = self.call("Page.captureScreenshot", self.session, format="png")["data"]
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(png))).convert("RGB")).astype(int)

    def close(self) -> None:
        with contextlib.suppress(OSError, AssertionError):
            self.call("Browser.close")
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._w)
        os.close(self._r)


def _pixels(img: np.ndarray, rgb, x0: float, x1: float, y0: float, y1: float) -> int:
    """How many pixels of the region (fractions of width and height) are close to ``rgb``."""
    h, w, _ = img.shape
    region = img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]
    return int((np.abs(region - np.array(rgb)).max(axis=2) < 25).sum())


@pytest.mark.skipif(shutil.which("chromium") is None,
                    reason="needs Debian's chromium (apt-get install -y chromium)")
def test_web_viewer_opens_the_recording_on_the_3d_view_and_the_plots(saved):
    """The blueprint as a user sees it: the web viewer (WebGL on Chromium's software
    rasteriser) shows the flight-path trail in the 3D view on the left, the alpha reference
    and the elevator limits in the plots on the right."""
    grpc, web = _free_port(), _free_port()
    server = subprocess.Popen([str(rerun_binary()), "--web-viewer", "--port", str(grpc),
                               "--web-viewer-port", str(web), str(saved["replay"])],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    browser = None
    try:
        time.sleep(1.0)
        browser = _HeadlessChromium()
        proxy = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        browser.call("Page.navigate", browser.session, url=f"http://127.0.0.1:{web}/?url={proxy}")
        deadline, seen = time.monotonic() + 120.0, {}
        while time.monotonic() < deadline:
            time.sleep(3.0)
            img = browser.screenshot()
            seen = {  # the series colours of harness.rerun_view, where the blueprint puts them
                "trail in 3D view": _pixels(img, (255, 200, 60), 0.0, 0.38, 0.08, 0.65),
                "alpha reference": _pixels(img, (60, 200, 90), 0.42, 1.0, 0.05, 0.95),
                "elevator limits": _pixels(img, (230, 60, 60), 0.42, 1.0, 0.05, 0.95),
            }
            if min(seen.values()) > 100:
                break
        assert min(seen.values()) > 100, seen
    finally:
        if browser is not None:
            browser.close()
        server.terminate()
        server.wait(timeout=10)
