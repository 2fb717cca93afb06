"""The MCAP run log: real files written with RunLog, read back with the mcap reader, read_run,
recovered after a real SIGKILL, and opened by `rerun mcap convert`."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader

from harness.log import (
    CONTROL,
    EVENTS,
    PLANT,
    SCHEMAS,
    LogError,
    RunLog,
    _dumps_std,
    encode,
    iter_records,
    read_run,
    recover,
    versions,
)

REPO = Path(__file__).resolve().parent.parent
DT = 0.01
K = 2  # a control step every K plant steps
N = 301  # 3 s of plant steps at 100 Hz, t = 0 included
RUN_META = {"maneuver": "pullup", "controller": "lqr", "seed": 7, "dt_s": DT,
            "trim_x": [500.0, 0.07, 0.0], "out": "x.mcap"}


def plant_msg(k: int) -> dict:
    """A deterministic /plant record for step k, numpy arrays as the bridge may hand them."""
    t = k * DT
    x = np.array([500.0 + 0.1 * k, 0.07 + 0.01 * math.sin(t), 0.0, 0.0, 0.07, 0.5, 0.0,
                  0.01 * math.cos(t), 0.0, 15000.0 - 1e-3 * k, 40.0 + 1.0 / 3.0])
    if k % 50 == 7:
        x[2] = np.nan  # a NaN in the truth must survive as null -> NaN
    return {"t_s": t, "x": x, "north_ft": 500.0 * t, "east_ft": -2.0 * t,
            "surfaces": np.array([0.229, -0.0235 - 1e-4 * k, 0.0, 0.0]),
            "u_cmd": [0.229, -0.0235 - 1e-4 * k, 0.0, 0.0],
            "limits_lower": np.array([0.0, -0.4363323129985824, -0.3752457891787809,
                                      -0.5235987755982988]),
            "limits_upper": [1.0, 0.4363323129985824 if t < 1.5 else 0.1, 0.375, 0.5236],
            "wind_ned_fps": np.array([1.0, 2.0, 0.0])}


def control_msg(k: int) -> dict:
    """A /control record at plant step k: alpha-only sensors (the rest null), a NaN cost."""
    t = k * DT
    meas = [None] * 11
    meas[1] = 0.07 + 0.002 * k
    return {"t_s": t, "meas_x": meas, "meas_surfaces": np.full(4, np.nan),
            "x_hat": np.linspace(0.0, 1.0, 11) + k, "ref": {"alpha": 0.52 if t >= 1.0 else 0.07},
            "u_cmd": np.array([0.3, -0.02, 0.0, 0.0]),
            "wall_clock_s": {"controller.solve": 1e-3 * (1 + k % 5)},
            "iterations": k % 9, "status": "ok" if k % 20 else "fallback",
            "cost": float("nan") if k % 4 == 0 else 0.5 * k,
            "extra": {"slack": 0.1 * k} if k > 10 else {}}


def write_run(path: Path, n: int = N, outcome: dict | None = None) -> None:
    """Write n plant steps in the bridge's order: event, then control and plant per step."""
    with RunLog(path, RUN_META, versions()) as log:
        log.write(EVENTS, 0.0, {"t_s": 0.0, "kind": "run_start", "text": "synthetic"})
        for k in range(n):
            if k % K == 0:
                log.write(CONTROL, k * DT, control_msg(k))
            log.write(PLANT, k * DT, plant_msg(k))
            if k == 150:
                log.write(EVENTS, k * DT, {"t_s": k * DT, "kind": "fault_start", "text": "stall"})
        log.write(EVENTS, (n - 1) * DT, {"t_s": (n - 1) * DT, "kind": "run_end", "text": "ok"})
        if outcome is not None:
            log.close(outcome)


def _f(v) -> float:
    return float("nan") if v is None else float(v)


@pytest.fixture(scope="module")
def logfile(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    write_run(path, outcome={"status": "ok", "reason": "completed", "plant_steps": N - 1})
    return path


def test_read_run_gives_back_exactly_what_was_written(logfile):
    run = read_run(logfile)
    k = np.arange(N)
    assert run.plant["x"].shape == (N, 11) and run.plant["wind_ned_fps"].shape == (N, 3)
    np.testing.assert_array_equal(run.plant["t_s"], k * DT)
    for key in ("x", "surfaces", "u_cmd", "limits_lower", "limits_upper", "wind_ned_fps"):
        want = np.array([np.asarray(plant_msg(i)[key], float) for i in k])
        # shortest round-trip float text: exact, bit for bit, NaN where NaN
        np.testing.assert_array_equal(run.plant[key], want, err_msg=key)
    assert np.isnan(run.plant["x"][7, 2]) and np.isnan(run.plant["x"][57, 2])
    np.testing.assert_array_equal(run.plant["north_ft"], [plant_msg(i)["north_ft"] for i in k])

    kc = np.arange(0, N, K)
    c = run.control
    np.testing.assert_array_equal(c["t_s"], kc * DT)
    assert np.isnan(c["meas_x"][:, 0]).all() and np.isnan(c["meas_surfaces"]).all()
    np.testing.assert_array_equal(c["meas_x"][:, 1], 0.07 + 0.002 * kc)
    np.testing.assert_array_equal(c["x_hat"], np.linspace(0.0, 1.0, 11) + kc[:, None])
    np.testing.assert_array_equal(c["ref"]["alpha"], np.where(kc * DT >= 1.0, 0.52, 0.07))
    np.testing.assert_array_equal(c["cost"], [_f(control_msg(i)["cost"]) for i in kc])
    np.testing.assert_array_equal(c["iterations"], kc % 9)
    np.testing.assert_array_equal(c["solve_time_s"], 1e-3 * (1 + kc % 5))
    # "slack" appears from step 12 on: NaN before, the value after
    np.testing.assert_array_equal(c["extra"]["slack"], np.where(kc > 10, 0.1 * kc, np.nan))
    assert c["status"] == [control_msg(i)["status"] for i in kc]
    assert [e["kind"] for e in run.events] == ["run_start", "fault_start", "run_end"]
    assert run.events[1]["t_s"] == pytest.approx(1.5)

    assert run.metadata["run"] == RUN_META
    assert run.metadata["versions"]["mcap"] == "1.6.0"
    out = run.metadata["outcome"]
    assert out["status"] == "ok" and out["plant_steps"] == N - 1
    assert out["messages"] == {PLANT: N, CONTROL: len(kc), EVENTS: 3}


def test_the_mcap_reader_sees_channels_schemas_counts_and_metadata(logfile):
    n_ctrl = len(range(0, N, K))
    with open(logfile, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {PLANT, CONTROL, EVENTS}
        counts = summary.statistics.channel_message_counts
        assert {t: counts[c.id] for t, c in topics.items()} == {PLANT: N, CONTROL: n_ctrl,
                                                               EVENTS: 3}
        assert summary.statistics.message_count == N + n_ctrl + 3
        for topic, channel in topics.items():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc == SCHEMAS[topic]
            # self-describing: every field documented, units in the descriptions
            assert all(p.get("description") for p in doc["properties"].values())
        assert "ft/s" in SCHEMAS[PLANT]["properties"]["x"]["description"]
        # chunks hold at most ~1 s of simulated time: what a SIGKILL can lose
        spans = [(ci.message_end_time - ci.message_start_time) * 1e-9
                 for ci in summary.chunk_indexes]
        assert len(spans) >= 3 and max(spans) <= 1.0 + 1e-9

        seen = {PLANT: 0, CONTROL: 0, EVENTS: 0}
        last = -1
        for schema, channel, message in reader.iter_messages():
            msg = json.loads(message.data)
            props = json.loads(schema.data)
            assert set(msg) == set(props["required"]) <= set(props["properties"])
            assert message.log_time == message.publish_time == round(msg["t_s"] * 1e9)
            assert message.log_time >= last
            last = message.log_time
            seen[channel.topic] += 1
        assert seen == {PLANT: N, CONTROL: n_ctrl, EVENTS: 3}

        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert list(meta) == ["run", "versions", "outcome"]
        assert all(isinstance(v, str) for d in meta.values() for v in d.values())
        assert json.loads(meta["run"]["maneuver"]) == "pullup"
        assert json.loads(meta["outcome"]["status"]) == "ok"

    # a plain streaming read, validating every chunk CRC, agrees
    with open(logfile, "rb") as f:
        n = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
    assert n == N + n_ctrl + 3


def test_message_indexes_point_at_their_messages(logfile):
    """Each chunk's MessageIndex records give every message's log time and offset exactly."""
    with open(logfile, "rb") as f:
        records = list(StreamReader(f, emit_chunks=True).records)
    n_checked = 0
    for i, rec in enumerate(records):
        if not isinstance(rec, Chunk):
            continue
        data = lz4.frame.decompress(rec.data) if rec.compression == "lz4" else rec.data
        actual: dict[int, list[tuple[int, int]]] = {}
        off = 0
        while off < len(data):  # walk the chunk's records: opcode u8, length u64, body
            opcode, length = struct.unpack_from("<BQ", data, off)
            if opcode == Opcode.MESSAGE:
                cid, _seq, log_time = struct.unpack_from("<HIQ", data, off + 9)
                actual.setdefault(cid, []).append((log_time, off))
            off += 9 + length
        indexed = {}
        for r in records[i + 1:]:
            if not isinstance(r, MessageIndex):
                break
            indexed[r.channel_id] = r.records
        assert indexed == actual
        n_checked += sum(len(v) for v in actual.values())
    assert n_checked == N + len(range(0, N, K)) + 3


def test_iter_records_replays_in_the_order_written(logfile):
    recs = list(iter_records(logfile))
    assert recs[0][0] == EVENTS and recs[1][0] == CONTROL and recs[2][0] == PLANT
    assert [r[1] for r in recs] == sorted(r[1] for r in recs)
    _, t, msg = recs[2]
    assert t == 0.0 and msg["x"][0] == 500.0 and msg["wind_ned_fps"] == [1.0, 2.0, 0.0]


def test_nan_and_inf_become_null_and_come_back_as_nan(tmp_path):
    msg = {"t_s": 0.0, "kind": "k", "text": "NaN in text stays text", "v": [1.5, float("nan"),
           float("inf"), -float("inf")], "a": np.array([np.nan, 2.0]), "s": np.float64(np.nan)}
    fast, std = encode(msg), _dumps_std(msg)
    for raw in (fast, std):
        doc = json.loads(raw)  # strict JSON: no NaN/Infinity tokens
        assert b"Infinity" not in raw and doc["text"] == "NaN in text stays text"
        assert doc["v"] == [1.5, None, None, None] and doc["a"] == [None, 2.0]
        assert doc["s"] is None
    assert json.loads(fast) == json.loads(std)

    path = tmp_path / "nan.mcap"
    with RunLog(path, {}, {}) as log:
        m = plant_msg(0)
        m["x"][:] = np.nan
        m["north_ft"] = float("nan")
        log.write(PLANT, 0.0, m)
    run = read_run(path)
    assert np.isnan(run.plant["x"]).all() and np.isnan(run.plant["north_ft"][0])
    assert run.plant["surfaces"][0, 1] == -0.0235


@pytest.mark.parametrize("exc", [ZeroDivisionError("division by zero"),
                                 FloatingPointError("alpha is NaN"), KeyboardInterrupt()])
def test_a_log_closed_after_an_exception_is_complete_and_says_why(tmp_path, exc):
    path = tmp_path / "boom.mcap"
    with pytest.raises(type(exc)), RunLog(path, RUN_META, {}) as log:
        for k in range(150):
            log.write(PLANT, k * DT, plant_msg(k))
        raise exc
    assert log.closed
    run = read_run(path)  # the seeking reader needs the footer and summary: it is there
    assert len(run.plant["t_s"]) == 150
    assert run.metadata["outcome"]["status"] == "aborted"
    assert type(exc).__name__ in run.metadata["outcome"]["reason"]
    assert run.metadata["outcome"]["messages"][PLANT] == 150
    log.close({"status": "ok"})  # idempotent: a second close changes nothing
    assert read_run(path).metadata["outcome"]["status"] == "aborted"
    with pytest.raises(RuntimeError, match="after close"):
        log.write(PLANT, 2.0, plant_msg(200))


def test_bad_input_gets_one_clear_error(tmp_path):
    with RunLog(tmp_path / "bad.mcap", {}, {}) as log:
        with pytest.raises(ValueError, match=r"unknown topic '/plnt'.*/plant"):
            log.write("/plnt", 0.0, {})
        for bad in (float("nan"), -0.01, None):
            with pytest.raises(ValueError, match="bad time"):
                log.write(PLANT, bad, plant_msg(0))
        with pytest.raises(TypeError, match="cannot log"):
            log.write(EVENTS, 0.0, {"t_s": 0.0, "kind": object()})
    with pytest.raises(ValueError, match="compression"):
        RunLog(tmp_path / "c.mcap", {}, {}, compression="gzip")
    assert read_run(tmp_path / "bad.mcap").metadata["outcome"]["status"] == "ok"


def test_metadata_that_is_not_json_does_not_break_close(tmp_path):
    path = tmp_path / "m.mcap"
    log = RunLog(path, {"path": Path("/x"), "arr": np.arange(3), "obj": object}, {})
    log.close({"status": "ok", "weird": {1, 2}, "nan": float("nan")})
    meta = read_run(path).metadata
    assert meta["run"]["arr"] == [0, 1, 2] and meta["run"]["path"] == "/x"
    assert meta["outcome"]["nan"] is None and sorted(meta["outcome"]["weird"]) == [1, 2]


def test_versions_names_the_commit_or_says_unknown(monkeypatch, tmp_path):
    v = versions()
    for key in ("python", "jsbsim", "casadi", "numpy", "mcap", "rerun", "git_commit"):
        assert v[key], key
    assert v["jsbsim"] == "1.3.3" and v["mcap"] == "1.6.0"
    assert re.fullmatch(r"[0-9a-f]{40}|unknown", v["git_commit"])
    monkeypatch.setenv("GIT_DIR", str(tmp_path / "no-repo-here"))
    assert versions()["git_commit"] == "unknown"
    monkeypatch.setenv("PATH", str(tmp_path))  # no git at all
    assert versions()["git_commit"] == "unknown"


# ------------------------------------------------------------------------------ recovery
CHILD = r"""
import itertools, sys, time
sys.path.insert(0, sys.argv[2])
from harness.log import CONTROL, EVENTS, PLANT, RunLog, versions
from tests.test_log import DT, K, RUN_META, control_msg, plant_msg
log = RunLog(sys.argv[1], RUN_META, versions())
log.write(EVENTS, 0.0, {"t_s": 0.0, "kind": "run_start", "text": "to be killed"})
for k in itertools.count():
    if k % K == 0:
        log.write(CONTROL, k * DT, control_msg(k))
    log.write(PLANT, k * DT, plant_msg(k))
    if k % 50 == 0:
        print(k, flush=True)
    time.sleep(2e-4)  # a run in progress: the kill lands while a chunk is being filled
"""


def _check_recovered_prefix(path: Path, n_min: int) -> int:
    """The recovered file holds steps 0..n-1 exactly, consecutively; returns n."""
    run = read_run(path)
    n = len(run.plant["t_s"])
    assert n >= n_min
    np.testing.assert_array_equal(run.plant["t_s"], np.arange(n) * DT)
    want = np.array([plant_msg(i)["x"] for i in range(n)])
    np.testing.assert_array_equal(run.plant["x"], want)
    kc = run.control["t_s"] / DT
    np.testing.assert_allclose(kc, np.arange(0, len(kc) * K, K), atol=1e-6)
    assert run.metadata["run"] == RUN_META
    return n


def test_a_run_killed_with_sigkill_is_recovered_up_to_its_last_chunk(tmp_path):
    src, dst = tmp_path / "killed.mcap", tmp_path / "recovered.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(src), str(REPO)],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        for line in proc.stdout:
            if int(line) >= 350:  # 3.5 s simulated: chunks up to ~3 s are on disk
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    with pytest.raises(ValueError, match="recover"):
        read_run(src)  # no footer, no summary: a clear error pointing at recovery
    rep = recover(src, dst)
    assert not rep.complete and rep.stop_reason != "footer"
    assert rep.good_bytes <= rep.file_bytes and rep.chunks >= 3
    assert rep.last_t_s >= 3.0 - 1e-9
    n = _check_recovered_prefix(dst, n_min=300)
    assert rep.messages[PLANT] == n and "recovered" in str(rep)
    out = read_run(dst).metadata["outcome"]
    assert out["status"] == "recovered" and out["original_outcome"] is None
    assert out["good_bytes"] == rep.good_bytes and out["messages"][PLANT] == n
    with open(dst, "rb") as f:  # a valid, indexed MCAP again
        assert make_reader(f, validate_crcs=True).get_summary().statistics.message_count > n


def test_truncation_anywhere_keeps_exactly_the_complete_chunks(logfile, tmp_path):
    with open(logfile, "rb") as f:
        data = f.read()
        f.seek(0)
        summary = make_reader(f).get_summary()
    chunk_ends = [(ci.chunk_start_offset + ci.chunk_length, ci.message_end_time)
                  for ci in summary.chunk_indexes]
    first_chunk = summary.chunk_indexes[0].chunk_start_offset
    cuts = [len(data) - 5, chunk_ends[1][0], chunk_ends[1][0] - 1, chunk_ends[0][0] + 100,
            first_chunk + 10, first_chunk, 40]
    for cut in cuts:
        torn, dst = tmp_path / f"torn{cut}.mcap", tmp_path / f"rec{cut}.mcap"
        torn.write_bytes(data[:cut])
        if cut == 40:  # inside the first schema: no channel, no metadata, nothing of the run
            with pytest.raises(LogError, match="no complete record"):
                recover(torn, dst)
            assert not dst.exists()
            continue
        rep = recover(torn, dst)
        complete = [t for end, t in chunk_ends if end <= cut]
        assert rep.chunks == len(complete), cut
        if complete:
            assert rep.last_t_s == pytest.approx(complete[-1] * 1e-9)
            _check_recovered_prefix(dst, n_min=1)
        else:
            assert math.isnan(rep.last_t_s) and len(read_run(dst).plant["t_s"]) == 0
    # a complete file is recovered whole, its own outcome kept
    rep = recover(logfile, tmp_path / "whole.mcap")
    assert rep.complete and rep.messages[PLANT] == N
    out = read_run(tmp_path / "whole.mcap").metadata["outcome"]
    assert out["original_outcome"]["status"] == "ok"
    with pytest.raises(ValueError, match="differ"):
        recover(logfile, logfile)


# ---------------------------------------------------------------------------------- rerun
def _rerun_cli() -> str:
    beside = Path(sys.executable).parent / "rerun"
    cli = str(beside) if beside.exists() else shutil.which("rerun")
    if cli is None:
        pytest.fail("the rerun CLI (from rerun-sdk) is neither next to python nor on PATH")
    return cli


def test_rerun_mcap_convert_opens_the_log(logfile, tmp_path):
    rrd = tmp_path / "run.rrd"
    cli = _rerun_cli()
    res = subprocess.run([cli, "mcap", "convert", str(logfile), "-o", str(rrd),
                          "--timeline-type", "duration"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    # read the recording back: every MCAP message became one row of its topic's entity
    res = subprocess.run([cli, "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    rows: dict[str, int] = {}
    for m in re.finditer(r"with (\d+) rows .* - (/\w+) - data columns: \[McapMessage:data\]",
                         res.stdout):
        rows[m.group(2)] = rows.get(m.group(2), 0) + int(m.group(1))
    assert rows == {PLANT: N, CONTROL: len(range(0, N, K)), EVENTS: 3}
