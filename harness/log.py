"""The run log: one MCAP file per run, written on the bridge's hot path, read back as arrays.

Format (fixed, see the common brief): JSON message encoding, one jsonschema per channel, one
message per record, ``log_time = publish_time = simulated time in ns``. Topics :data:`PLANT`
(every plant step), :data:`CONTROL` (every control step), :data:`EVENTS` (named once, in
:mod:`harness.topics`). Metadata records ``"run"``, ``"versions"`` and ``"maneuver"`` (the
maneuver as flown: its references resolved with the trim, in the code's units, and its
criteria, so a log stays meaningful after its TOML file is edited) at open, ``"outcome"`` at
close. MCAP metadata values are
str -> str, so every value is stored as its JSON text (``"pullup"`` is stored as ``'"pullup"'``)
and decoded again on reading: the round trip is exact and unambiguous.

Non-finite numbers (NaN, +-inf) are written as JSON ``null`` (JSON has no NaN) and read back as
NaN, so "not measured" survives the trip.

The bytes are written by :class:`harness.mcap_file.McapFile` (why a writer of our own: see
there). Encoding uses ``orjson`` when present (~1.3 us for a /plant message, numpy arrays and
NaN -> null natively); the standard library's ``json`` (~24 us with the NaN fix) and a
prebuilt ``%r`` format string (~21 us: Python's float repr is the cost) are the fallback and
the rejected option. ``RunLog.write`` of a /plant message: ~3 us in all. Chunks are not
compressed by default: lz4 costs ~0.6 us per message more for files ~2.5x smaller. Numbers:
``bench/bench_log.py`` (CPU time, medians of interleaved repeats).

Robustness: chunks close every ``chunk_s`` of simulated time (default 1 s) and are written with
unbuffered OS writes, so after a SIGKILL everything but the chunk being filled is on disk;
:func:`recover` turns such a torn file into a valid one. :meth:`RunLog.close` is idempotent and
never raises on a bad outcome, so a ``finally:`` in the bridge always leaves a finalised file.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from importlib import metadata as _importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import (
    Channel,
    Chunk,
    Footer,
    Message,
    Metadata,
    Schema,
)

from aircraft.states import INPUT_NAMES, INPUT_UNITS, N_U, N_X, STATE_NAMES, STATE_UNITS
from harness.mcap_file import DEFAULT_CHUNK_BYTES, DEFAULT_CHUNK_S, MCAP_MAGIC, McapFile
from harness.topics import CONTROL, EVENTS, PLANT, TOPICS, WALL_CLOCK

try:  # fast path: C encoder with numpy support, NaN/inf -> null by itself
    import orjson as _orjson
except ImportError:  # pragma: no cover - exercised only where orjson is missing
    _orjson = None

__all__ = ["CONTROL", "EVENTS", "PLANT", "TOPICS", "LogError", "RunData", "RunLog", "decode",
           "encode", "iter_records", "log_problem", "read_metadata", "read_run", "recover",
           "run_data", "versions", "wall_clock"]


# ------------------------------------------------------------------------------------ schemas
def _num(desc: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": desc}


def _vec(n: int, desc: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": ["number", "null"]},
        "minItems": n,
        "maxItems": n,
        "description": desc,
    }


_X_DESC = "[" + ", ".join(f"{n} {STATE_UNITS[n]}" for n in STATE_NAMES) + "]"
_U_DESC = "[" + ", ".join(f"{n} {INPUT_UNITS[n]}" for n in INPUT_NAMES) + "]"
_NULL_NOTE = " null = not available (NaN)."

PLANT_SCHEMA: dict[str, Any] = {
    "title": "viper.PlantStep",
    "description": "Truth of the plant after one plant step (never shown to a controller as is).",
    "type": "object",
    "properties": {
        "t_s": _num("simulated time, s"),
        "x": _vec(N_X, "true state " + _X_DESC + "." + _NULL_NOTE),
        "north_ft": _num("position north of the start point, ft"),
        "east_ft": _num("position east of the start point, ft"),
        "surfaces": _vec(N_U, "actual actuator positions " + _U_DESC),
        "u_cmd": _vec(N_U, "command held this step " + _U_DESC),
        "limits_lower": _vec(N_U, "lower position limits in force " + _U_DESC),
        "limits_upper": _vec(N_U, "upper position limits in force " + _U_DESC),
        "wind_ned_fps": _vec(3, "wind [north, east, down], ft/s"),
    },
    "required": [
        "t_s", "x", "north_ft", "east_ft", "surfaces", "u_cmd",
        "limits_lower", "limits_upper", "wind_ned_fps",
    ],
}

CONTROL_SCHEMA: dict[str, Any] = {
    "title": "viper.ControlStep",
    "description": "One control step: what the controller saw, what it commanded, how it fared.",
    "type": "object",
    "properties": {
        "t_s": _num("simulated time, s"),
        "meas_x": _vec(N_X, "measured state " + _X_DESC + ". null = not measured."),
        "meas_surfaces": _vec(N_U, "measured surface positions " + _U_DESC
                              + ". null = not measured."),
        "x_hat": _vec(N_X, "state estimate " + _X_DESC + "." + _NULL_NOTE),
        "ref": {
            "type": "object",
            "additionalProperties": {"type": ["number", "null"]},
            "description": "reference per tracked signal name, in the code's units "
                           "(rad, ft/s, ft, ...), e.g. {\"alpha\": 0.52}",
        },
        "u_cmd": _vec(N_U, "command issued " + _U_DESC),
        WALL_CLOCK: {
            "type": "object",
            "additionalProperties": {"type": ["number", "null"]},
            "description": "every wall-clock time of the step, s (the only fields of a log "
                           "that depend on the machine's clock and load): \"controller\" and "
                           "\"estimator\", the bridge's clock around their step calls; "
                           "\"controller.<part>\", \"estimator.<part>\", their own accounts "
                           "(\"solve\": the whole step; the NMPC's \"linearise\" and \"qp\")",
        },
        "iterations": {"type": ["integer", "null"], "description": "solver iterations"},
        "status": {"type": "string", "description": "ok, fallback, infeasible, max_iter, ..."},
        "cost": _num("optimal cost, controller-defined units." + _NULL_NOTE),
        "extra": {
            "type": "object",
            "additionalProperties": {"type": ["number", "null"]},
            "description": "controller-specific diagnostics, name -> value",
        },
        "estimator_status": {"type": "string", "description": "the estimator's: ok, ..."},
        "estimator_extra": {
            "type": "object",
            "additionalProperties": {"type": ["number", "null"]},
            "description": "estimator-specific diagnostics, name -> value",
        },
    },
    # The bridge writes every property; the last four joined later, so logs written before
    # lack them and they are not required (readers take them as NaN / "" / {}).
    "required": [
        "t_s", "meas_x", "meas_surfaces", "x_hat", "ref", "u_cmd",
        WALL_CLOCK, "iterations", "status", "cost", "extra",
    ],
}

#: An event's fields beside t_s, kind and text are a component's (``Diagnostics.events``'
#: third element, :mod:`core.interfaces`), each named here; ``lateness_s`` is wall clock
#: (:data:`harness.topics.WALL_CLOCK_FIELDS`).
EVENTS_SCHEMA: dict[str, Any] = {
    "title": "viper.Event",
    "description": "Something that happened during the run; an event may carry fields "
                   "beside its text (a deadline_miss's step, t_step_s, held_steps, "
                   "lateness_s).",
    "type": "object",
    "properties": {
        "t_s": _num("simulated time, s"),
        "kind": {
            "type": "string",
            "description": "run_start, fault_start, fault_end, fault_detected, "
                           "limits_reconfigured, limits_restored, solver_fallback, "
                           "controller_connected, deadline_miss, run_aborted, run_end, ...",
        },
        "text": {"type": "string", "description": "human-readable detail"},
        "step": {"type": "integer", "description": "deadline_miss: the control step whose "
                 "answer was late"},
        "t_step_s": _num("deadline_miss: that step's simulated time, s"),
        "held_steps": {"type": "integer", "description": "deadline_miss: control steps that "
                       "held the last command while the answer was owed"},
        "lateness_s": _num("deadline_miss: wall clock from the step's deadline to its answer, "
                           "s (null: never answered); a wall-clock field"),
    },
    "required": ["t_s", "kind", "text"],
}

SCHEMAS: dict[str, dict[str, Any]] = {
    PLANT: PLANT_SCHEMA,
    CONTROL: CONTROL_SCHEMA,
    EVENTS: EVENTS_SCHEMA,
}


# ----------------------------------------------------------------------------------- encoding
def _to_builtin(obj: Any) -> Any:
    """``default=`` hook: numpy things to Python ones (non-finite floats become NaN/inf)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    raise TypeError(f"cannot log a value of type {type(obj).__name__}: {obj!r}; allowed: "
                    "numbers, strings, None, lists, dicts with str keys, numpy arrays")


def _nan_to_none(obj: Any) -> Any:
    """Copy of ``obj`` with every non-finite float replaced by None (slow path only)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _nan_to_none(obj.tolist())
    if isinstance(obj, np.generic):
        return _nan_to_none(obj.item())
    return obj


def _dumps_std(msg: dict[str, Any]) -> bytes:
    """Standard-library JSON, NaN/inf -> null (the fallback when orjson is missing)."""
    text = json.dumps(msg, default=_to_builtin, separators=(",", ":"))
    if "NaN" in text or "Infinity" in text:  # rare: redo with the non-finite values nulled
        text = json.dumps(_nan_to_none(msg), default=_to_builtin, separators=(",", ":"))
    return text.encode()


if _orjson is not None:
    _OPT = _orjson.OPT_SERIALIZE_NUMPY
    _fast_dumps = _orjson.dumps

    def encode(msg: dict[str, Any]) -> bytes:
        """One message as compact JSON bytes; NaN/inf -> null, numpy arrays as lists."""
        try:
            return _orjson.dumps(msg, option=_OPT)
        except TypeError:
            pass
        try:  # e.g. a non-contiguous or object array: the default hook makes it a list
            return _orjson.dumps(msg, default=_to_builtin, option=_OPT)
        except TypeError as exc:
            raise TypeError(f"cannot log this message ({exc}); allowed: numbers, strings, "
                            "None, lists, dicts with str keys, numpy arrays") from None

    _loads = _orjson.loads
    decode = _orjson.loads
else:  # pragma: no cover
    _OPT = 0

    def _fast_dumps(msg: Any, option: int = 0) -> bytes:
        raise TypeError("no orjson")  # sends RunLog.write to the standard-library path

    encode = _dumps_std
    _loads = decode = json.loads


def _jsonable(obj: Any) -> Any:
    """Best effort for metadata: anything unknown becomes its ``str``; never raises."""
    try:
        return json.loads(json.dumps(_nan_to_none(obj), default=_to_builtin))
    except (TypeError, ValueError):
        if isinstance(obj, dict):
            return {str(k): _jsonable(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return [_jsonable(v) for v in obj]
        return str(obj)


def _meta_encode(d: dict[str, Any]) -> dict[str, str]:
    """A metadata dict as MCAP wants it (str -> str): each value as its JSON text."""
    return {str(k): json.dumps(_jsonable(v), sort_keys=True) for k, v in d.items()}


def _meta_decode(d: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        try:
            out[k] = json.loads(v)
        except ValueError:  # written by someone else as a bare string
            out[k] = v
    return out


# ------------------------------------------------------------------------------------ RunLog
def _dist_version(dist: str) -> str:
    try:
        return _importlib_metadata.version(dist)
    except _importlib_metadata.PackageNotFoundError:
        return "not installed"


def _viper_version() -> str:
    """The installed distribution's version, else the source tree's pyproject.toml one."""
    v = _dist_version("viper-cosim")
    if v != "not installed":
        return v
    try:
        import tomllib

        with open(Path(__file__).resolve().parent.parent / "pyproject.toml", "rb") as f:
            return str(tomllib.load(f)["project"]["version"]) + " (source tree)"
    except (OSError, KeyError, ValueError):
        return "unknown"


def versions() -> dict[str, str]:
    """Versions of everything that shapes a run, and the git commit of the code.

    Read from package metadata (no imports: importing rerun or casadi costs seconds). The git
    commit is ``"unknown"`` outside a checkout or without git; ``git_dirty`` says whether the
    tracked files differ from that commit.
    """
    out = {
        "python": sys.version.split()[0],
        "viper": _viper_version(),
        "jsbsim": _dist_version("jsbsim"),
        "casadi": _dist_version("casadi"),
        "numpy": np.__version__,
        "mcap": _dist_version("mcap"),
        "rerun": _dist_version("rerun-sdk"),
        "orjson": _dist_version("orjson"),
        "git_commit": "unknown",
        "git_dirty": "unknown",
    }
    repo = Path(__file__).resolve().parent.parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True,
                             text=True, timeout=5)
        if res.returncode == 0:
            out["git_commit"] = res.stdout.strip()
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                   cwd=repo, capture_output=True, text=True, timeout=5)
            if dirty.returncode == 0:
                out["git_dirty"] = "yes" if dirty.stdout.strip() else "no"
    except (OSError, subprocess.SubprocessError):
        pass
    return out


class RunLog:
    """The MCAP sink of a run: ``write(topic, t_s, msg)`` per record, ``close(outcome)`` once.

    ``run_meta`` (configuration, seed, maneuver, ...) and ``versions`` become the "run" and
    "versions" metadata at open, and each of ``metadata`` (name -> dict; the bridge's
    "maneuver") a record of its own; ``close`` writes "outcome" (the bridge's dict plus the
    message counts per topic) and finalises the file. Use it as a context manager, or call
    ``close`` in a ``finally``: it is idempotent and does not raise because of a bad outcome.

    ``compression``: "" (none, the default: the fastest, bench/bench_log.py), "lz4" (~0.6 us
    more per message, files ~2.5x smaller) or "zstd" (~1.8 us more, ~4.5x smaller).
    ``chunk_s``: simulated seconds per chunk, the most a SIGKILL can lose.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        run_meta: dict[str, Any],
        versions: dict[str, Any],
        *,
        compression: str = "",
        chunk_s: float = DEFAULT_CHUNK_S,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        metadata: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.closed = False
        self._file = McapFile(self.path, compression, chunk_s, chunk_bytes)
        self._channel: dict[str, int] = {}
        try:
            for topic, schema in SCHEMAS.items():
                sid = self._file.add_schema(schema["title"], "jsonschema",
                                            json.dumps(schema, indent=1).encode())
                self._channel[topic] = self._file.add_channel(topic, "json", sid)
            self._file.add_metadata("run", _meta_encode(run_meta))
            self._file.add_metadata("versions", _meta_encode(versions))
            for name, record in (metadata or {}).items():
                self._file.add_metadata(name, _meta_encode(record))
        except BaseException:
            self._file.finish()
            self.closed = True
            raise

    def write(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        """Log ``msg`` on ``topic`` at simulated time ``t_s`` (s, >= 0)."""
        try:
            cid = self._channel[topic]
            ns = round(t_s * 1e9)
        except KeyError:
            if self.closed:
                raise RuntimeError(f"write to {self.path} after close") from None
            raise ValueError(f"unknown topic {topic!r}; allowed: {', '.join(TOPICS)}") from None
        except (ValueError, OverflowError, TypeError):
            msg_ = f"bad time t_s={t_s!r} on {topic}: must be a finite number of s"
            raise ValueError(msg_) from None
        if ns < 0:
            raise ValueError(f"bad time t_s={t_s!r} on {topic}: must be >= 0")
        try:
            data = _fast_dumps(msg, option=_OPT)  # the hot path: orjson straight away
        except TypeError:  # what orjson cannot take as is (or no orjson): the careful path
            try:
                data = encode(msg)
            except TypeError as exc:
                raise TypeError(f"{topic} at t = {t_s} s: {exc}") from None
        self._file.add_message(cid, ns, data)

    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        counts = self._file.message_counts
        return {topic: counts[cid] for topic, cid in self._channel.items()}

    def close(self, outcome: dict[str, Any] | None = None) -> None:
        """Write the "outcome" metadata and finalise the file. Safe to call more than once."""
        if self.closed:
            return
        self.closed = True
        channels, self._channel = self._channel, {}
        try:
            out = dict(outcome) if isinstance(outcome, dict) else {"status": "unknown",
                                                                    "reason": repr(outcome)}
            counts = self._file.message_counts
            out.setdefault("messages", {topic: counts[cid] for topic, cid in channels.items()})
            self._file.add_metadata("outcome", _meta_encode(out))
        finally:
            self._file.finish()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        if exc is None:
            self.close({"status": "ok"})
        else:
            self.close({"status": "aborted", "reason": f"{exc_type.__name__}: {exc}"})


# ----------------------------------------------------------------------------------- reading
@dataclass
class RunData:
    """A run read back from its log: numpy arrays, NaN where the log has null.

    ``plant``: "t_s" (n,), "x" (n, 11), "north_ft", "east_ft" (n,), "surfaces", "u_cmd",
    "limits_lower", "limits_upper" (n, 4), "wind_ned_fps" (n, 3).
    ``control``: "t_s", "iterations", "cost" (m,), "meas_x", "x_hat" (m, 11), "meas_surfaces",
    "u_cmd" (m, 4), "status" and "estimator_status" (lists of m str), "ref", "extra",
    "estimator_extra" and "wall_clock_s" (name -> (m,) array, NaN where a step did not carry
    the name), and of the last the three every reader wants: "controller_time_s" and
    "estimator_time_s" (the bridge's clock), "solve_time_s" (the controller's own account). A
    log written before the bridge timed the steps has NaN timings (and "" estimator status);
    one written before the timings had their own key has them read from where it put them.
    ``events``: the event dicts in time order. ``metadata``: name -> decoded dict.
    """

    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    plant: dict[str, np.ndarray] = field(default_factory=dict)
    control: dict[str, Any] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    path: str = ""


_PLANT_SHAPES = {
    "t_s": (), "x": (N_X,), "north_ft": (), "east_ft": (), "surfaces": (N_U,), "u_cmd": (N_U,),
    "limits_lower": (N_U,), "limits_upper": (N_U,), "wind_ned_fps": (3,),
}
_CONTROL_SHAPES = {
    "t_s": (), "meas_x": (N_X,), "meas_surfaces": (N_U,), "x_hat": (N_X,), "u_cmd": (N_U,),
    "iterations": (), "cost": (),
}
#: RunData's names of the wall-clock times every reader wants, and their keys under
#: :data:`WALL_CLOCK` (a log written before that key had them as top-level fields by these
#: names, which :func:`wall_clock` reads).
TIMES = {"controller_time_s": "controller", "estimator_time_s": "estimator",
         "solve_time_s": "controller.solve"}


def wall_clock(msg: dict[str, Any]) -> dict[str, Any]:
    """A /control record's wall-clock times by name (:data:`WALL_CLOCK`), also from a log
    written before they had their key."""
    wall = msg.get(WALL_CLOCK)
    if isinstance(wall, dict):
        return wall
    return {key: msg[old] for old, key in TIMES.items() if old in msg}


class LogError(ValueError):
    """A file that is not a readable log; the message names it and says why (and, for a torn
    log, how to recover it)."""


def _file_problem(p: Path) -> str | None:
    """Why ``p`` cannot be opened as a file at all (a phrase), or None."""
    if not p.exists():
        return "does not exist"
    if p.is_dir():
        return "is a folder, not an MCAP log"
    if not p.is_file():
        return "is not a regular file"
    if not os.access(p, os.R_OK):
        return "cannot be read (permission denied)"
    if p.stat().st_size == 0:
        return "is empty"
    return None


def log_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` is not a complete MCAP log (a phrase to follow its name), or None.

    Cheap (the first and last bytes only): missing, a folder, empty, not MCAP (no magic at the
    start), torn (no magic at the end: the run was killed; ``viper recover`` mends it).
    """
    p = Path(path)
    why = _file_problem(p)
    if why is not None:
        return why
    n = len(MCAP_MAGIC)
    with open(p, "rb") as f:
        head = f.read(n)
        if head != MCAP_MAGIC:
            return "is not an MCAP file (it does not begin with the MCAP magic bytes)"
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(n, size - n))
        tail = f.read(n)
    if size < 2 * n or tail != MCAP_MAGIC:
        return (f"is an incomplete MCAP log (no footer: was its run killed?); recover it: "
                f"viper recover {p}")
    return None


def _open_reader(path: str | os.PathLike[str]):  # type: ignore[no-untyped-def]
    from mcap.reader import make_reader

    why = log_problem(path)
    if why is not None:
        raise LogError(f"log {str(path)!r} {why}")
    f = open(path, "rb")  # noqa: SIM115 - the caller closes it
    try:
        reader = make_reader(f)
        reader.get_summary()  # fails here, clearly, on a damaged file
    except Exception as exc:
        f.close()
        raise LogError(f"log {str(path)!r} is a damaged MCAP log ({type(exc).__name__}: "
                       f"{exc}); `viper recover {path}` keeps its complete chunks") from None
    return f, reader


def iter_records(path: str | os.PathLike[str]) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """Every message of a log as ``(topic, t_s, msg)`` in log-time order (ties: file order).

    These are the dicts the bridge gave its sinks (NaN as None), so replay can feed them to
    the same sink the bridge feeds live.
    """
    f, reader = _open_reader(path)
    with f:
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            msg = _loads(message.data)
            t_s = msg.get("t_s") if isinstance(msg, dict) else None
            yield channel.topic, (message.log_time * 1e-9 if t_s is None else t_s), msg


def read_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Only the metadata records of a log, name -> decoded dict."""
    f, reader = _open_reader(path)
    with f:
        return {m.name: _meta_decode(m.metadata) for m in reader.iter_metadata()}


def _stack(rows: list[Any], shape: tuple[int, ...]) -> np.ndarray:
    """Rows of (possibly null) numbers as a float array; None -> NaN."""
    if not rows:
        return np.zeros((0, *shape))
    arr = np.array(rows, dtype=float)
    if arr.shape[1:] != shape:
        raise ValueError(f"expected rows of shape {shape}, got {arr.shape[1:]}")
    return arr


def _columns(dicts: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """List of name -> value dicts as name -> (n,) arrays, NaN where a row lacks the name."""
    names: dict[str, None] = {}
    for d in dicts:
        for k in d:
            names.setdefault(k, None)
    return {k: np.array([d.get(k) for d in dicts], dtype=float) for k in names}


def read_run(path: str | os.PathLike[str]) -> RunData:
    """Read a whole log into :class:`RunData` (arrays in log-time order, NaN for null).

    A file that is not a complete viper log (missing, not MCAP, torn, another program's MCAP)
    raises :class:`LogError` naming it and why.
    """
    try:
        return run_data(iter_records(path), read_metadata(path), str(path))
    except LogError:
        raise
    except Exception as exc:  # an MCAP file whose records are not a viper run's
        raise LogError(f"log {str(path)!r} is not a viper run log ({type(exc).__name__}: "
                       f"{exc})") from None


def run_data(records: Iterable[tuple[str, float, dict[str, Any]]],
             metadata: dict[str, dict[str, Any]], path: str = "") -> RunData:
    """:class:`RunData` from a log's records as :func:`iter_records` gives them (decoded
    messages, NaN as None, in log-time order) and its metadata: what :func:`read_run` reads."""
    plant_rows: dict[str, list[Any]] = {k: [] for k in _PLANT_SHAPES}
    ctrl_rows: dict[str, list[Any]] = {k: [] for k in _CONTROL_SHAPES}
    refs: list[dict[str, Any]] = []
    extras: list[dict[str, Any]] = []
    est_extras: list[dict[str, Any]] = []
    walls: list[dict[str, Any]] = []
    status: list[str] = []
    est_status: list[str] = []
    events: list[dict[str, Any]] = []
    for topic, t_s, msg in records:
        if topic == PLANT:
            for k, rows in plant_rows.items():
                rows.append(t_s if k == "t_s" else msg.get(k))
        elif topic == CONTROL:
            for k, rows in ctrl_rows.items():
                rows.append(t_s if k == "t_s" else msg.get(k))
            refs.append(msg.get("ref") or {})
            extras.append(msg.get("extra") or {})
            est_extras.append(msg.get("estimator_extra") or {})
            walls.append(wall_clock(msg))
            status.append(str(msg.get("status", "")))
            est_status.append(str(msg.get("estimator_status", "")))
        elif topic == EVENTS:
            events.append(msg)
    plant = {k: _stack(rows, _PLANT_SHAPES[k]) for k, rows in plant_rows.items()}
    control: dict[str, Any] = {k: _stack(rows, _CONTROL_SHAPES[k]) for k, rows in
                               ctrl_rows.items()}
    control["status"] = status
    control["ref"] = _columns(refs)
    control["extra"] = _columns(extras)
    control["estimator_status"] = est_status
    control["estimator_extra"] = _columns(est_extras)
    control[WALL_CLOCK] = _columns(walls)
    for name, key in TIMES.items():
        control[name] = control[WALL_CLOCK].get(key, np.full(len(walls), np.nan))
    return RunData(metadata=metadata, plant=plant, control=control, events=events, path=path)


# ---------------------------------------------------------------------------------- recovery
@dataclass
class RecoverReport:
    """What :func:`recover` found and kept."""

    src: str
    dst: str
    file_bytes: int  # size of the source
    good_bytes: int  # bytes of the source read as complete records
    complete: bool  # the source had its footer: nothing was torn
    stop_reason: str  # why reading stopped ("footer" for a complete file)
    chunks: int  # chunks recovered
    messages: dict[str, int]  # messages recovered per topic
    last_t_s: float  # simulated time of the last message recovered (NaN if none)
    metadata: list[str]  # metadata records recovered (by name)

    def __str__(self) -> str:
        msgs = ", ".join(f"{n} {topic}" for topic, n in self.messages.items()) or "no messages"
        until = "" if self.last_t_s != self.last_t_s else f" up to t = {self.last_t_s:.3f} s"
        state = "source was complete" if self.complete else (
            f"kept {self.good_bytes} of {self.file_bytes} bytes; stopped at {self.stop_reason}")
        return f"recovered {msgs} in {self.chunks} chunks{until}; {state}"


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoverReport:
    """Rebuild a valid MCAP ``dst`` from a log that may be torn (killed run, no footer).

    Reads ``src`` record by record with the mcap stream reader and keeps every complete,
    CRC-valid chunk (a torn chunk fails its CRC or runs into the end of the file), the schemas,
    channels and metadata found before the tear. Writes an "outcome" metadata with
    ``status = "recovered"``, where reading stopped and why, and the source's own outcome if it
    had one. ``src`` is not modified.
    """
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader, breakup_chunk

    src, dst = str(src), str(dst)
    why = _file_problem(Path(src))
    if why is not None:
        raise LogError(f"log {src!r} {why}")
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ValueError(f"recover: destination {dst!r} must differ from the source")
    with open(src, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogError(f"log {src!r} is not an MCAP file (it does not begin with the MCAP "
                           "magic bytes): there is nothing to recover")
    size = os.path.getsize(src)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    chunks: list[list[Any]] = []
    good = 0
    complete = False
    stop = "end of file"
    with open(src, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, record_size_limit=size)
        records = reader.records
        try:
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                if isinstance(record, Chunk):
                    if len(record.data) != _chunk_payload_len(record):
                        raise McapError("chunk cut short by the end of the file")
                    inner = breakup_chunk(record, validate_crc=True)
                    chunks.append(inner)
                    for r in inner:
                        if isinstance(r, Schema):
                            schemas[r.id] = r
                        elif isinstance(r, Channel):
                            channels[r.id] = r
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata.append(record)
                elif isinstance(record, Footer):
                    complete = True
                    stop = "footer"
                    good = f.tell()
                    break
                good = f.tell()
        except Exception as exc:  # a torn record: EOF, bad CRC, bad length, bad decompression
            if good == size:
                stop = f"end of file after the last complete record at byte {good}, no footer"
            else:
                detail = str(exc) or "the file ends inside the record"
                stop = f"torn record after byte {good} ({type(exc).__name__}: {detail})"
    if not channels and not metadata:
        raise LogError(f"log {src!r} holds no complete record of a run to recover (stopped at "
                       f"{stop})")
    original_outcome: dict[str, Any] | None = None
    kept_meta = []
    for m in metadata:
        if m.name == "outcome":
            original_outcome = _meta_decode(m.metadata)
        else:
            kept_meta.append(m)

    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    out = McapFile(dst)
    sid_map = {sid: out.add_schema(s.name, s.encoding, s.data) for sid, s in schemas.items()}
    cid_map: dict[int, int] = {}
    topic_of: dict[int, str] = {}
    for cid, c in channels.items():
        cid_map[cid] = out.add_channel(c.topic, c.message_encoding,
                                       sid_map.get(c.schema_id, 0), c.metadata)
        topic_of[cid] = c.topic
    for m in kept_meta:
        out.add_metadata(m.name, m.metadata)
    counts: dict[str, int] = {c.topic: 0 for c in channels.values()}
    last_ns = -1
    n_chunks = 0
    try:
        for inner in chunks:
            n_chunks += 1
            for r in inner:
                if not isinstance(r, Message) or r.channel_id not in cid_map:
                    continue
                out.add_message(cid_map[r.channel_id], r.log_time, r.data)
                counts[topic_of[r.channel_id]] += 1
                last_ns = max(last_ns, r.log_time)
        last_t = last_ns * 1e-9 if last_ns >= 0 else float("nan")
        outcome = {
            "status": "recovered",
            "reason": f"recovered from {os.path.basename(src)}: {stop}",
            "source_bytes": size,
            "good_bytes": good,
            "complete": complete,
            "last_t_s": last_t if last_ns >= 0 else None,
            "messages": counts,
            "original_outcome": original_outcome,
        }
        out.add_metadata("outcome", _meta_encode(outcome))
    except BaseException:
        out.finish()
        Path(dst).unlink(missing_ok=True)  # no half-written copy left behind
        raise
    out.finish()
    return RecoverReport(
        src=src, dst=dst, file_bytes=size, good_bytes=good, complete=complete,
        stop_reason=stop, chunks=n_chunks, messages=counts, last_t_s=last_t,
        metadata=[m.name for m in kept_meta] + ["outcome"],
    )


def _chunk_payload_len(chunk: Chunk) -> int:
    """Length the chunk's data should have; ``Chunk.read`` returns short data at EOF silently."""
    if chunk.compression == "":
        return chunk.uncompressed_size
    return len(chunk.data)  # compressed: the CRC/decompression check catches a short read

