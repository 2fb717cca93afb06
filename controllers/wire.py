"""The lockstep wire protocol between the bridge and a controller in another process.

Version :data:`VERSION`, documented for implementers in ``docs/wire-protocol.md`` (its field
tables are :func:`field_table`'s output, checked by a test, so the page cannot drift from this
module). In short: every message is a 16-byte header and a payload, little-endian:

    header   magic b"VIPR" | u16 version | u16 type | u32 seq | u32 payload length

The numbers a controller needs are fixed arrays of float64 in the project's ordering and units
(:mod:`aircraft.states`: rad, rad/s, ft, ft/s; NaN where a value is not available), so a C
peer reads them with one ``memcpy``; anything of variable shape (the design context, a
controller's diagnostics) rides after them as an optional UTF-8 JSON tail, which a peer may
ignore: the payload length says where it ends.

The harness connects; the peer listens. HELLO (harness -> peer: sizes, names, the control
period, the design context) is answered by WELCOME (peer -> harness: the sizes it expects, who
it is); then one STEP per control step, each answered by a COMMAND with the same ``seq``; BYE
ends a run; ERROR (either way) says why the sender is closing. Every read has a timeout.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import time
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np
import orjson

from aircraft.plant import PlantInfo, SurfaceLimits, Trim
from aircraft.sensors import preset
from aircraft.states import INPUT_NAMES, INPUT_UNITS, N_U, N_X, STATE_NAMES, STATE_UNITS
from aircraft.states import S as _S
from controllers.cosim_options import parse_address
from core.channels import CHANNELS, NO_DISTURBANCE, Disturbance
from core.interfaces import ControlInput, ControllerContext, Diagnostics
from core.reference import Maneuver, Reference, ReferenceSchedule

VERSION = 1
MAGIC = b"VIPR"
HEADER = struct.Struct("<4sHHII")  # magic, version, type, seq, payload length
HELLO, WELCOME, STEP, COMMAND, BYE, ERROR = 1, 2, 3, 4, 5, 6
TYPE_NAMES = {HELLO: "HELLO", WELCOME: "WELCOME", STEP: "STEP", COMMAND: "COMMAND",
              BYE: "BYE", ERROR: "ERROR"}
#: A payload longer than this is malformed (a STEP is ~250 bytes; a HELLO's context ~5 kB).
MAX_PAYLOAD = 1 << 20
#: HELLO's and WELCOME's fixed part: u16 n_x, u16 n_u, u16 n_ref, u16 reserved (0).
SIZES = struct.Struct("<HHHH")
_F64 = np.dtype("<f8")
#: A write to a peer that is gone fails with EPIPE instead of killing the process with
#: SIGPIPE (which `viper` leaves at its default, for pipes into `head`): the log must close.
_NOSIGNAL = getattr(socket, "MSG_NOSIGNAL", 0)


class PeerError(RuntimeError):
    """The other end broke the protocol (a malformed message, a version it does not speak,
    an ERROR it sent), or went away (closed, reset) or stayed silent past a timeout."""


class PeerTimeout(PeerError):
    """No message within the time allowed."""


# ------------------------------------------------------------------------------- layouts
def step_fields(refs: tuple[str, ...]) -> list[tuple[str, int, str]]:
    """STEP's float64 arrays in payload order: (name, length, unit). ``refs``: the
    reference signals in HELLO's order."""
    units = ", ".join(INPUT_UNITS[n] for n in INPUT_NAMES)
    return [("t_s", 1, "s"),
            ("x_hat", N_X, ", ".join(STATE_UNITS[n] for n in STATE_NAMES)),
            ("surfaces", N_U, units),
            ("ref", len(refs), ", ".join(STATE_UNITS.get(r, "?") for r in refs) or "-"),
            ("u_prev", N_U, units), ("lim_lo", N_U, units), ("lim_hi", N_U, units)]


def step_length(n_ref: int) -> int:
    """Bytes of STEP's fixed part (:func:`step_fields`: t_s, x_hat, surfaces, ref, u_prev,
    lim_lo, lim_hi)."""
    return 8 * (1 + N_X + 4 * N_U + n_ref)


def field_table() -> str:
    """The wire-protocol page's tables: the elements of the state and input vectors (from
    :mod:`aircraft.states`) and STEP's layout (from :func:`step_fields`); a test checks that
    the page holds this text."""
    rows = ["| index | state | unit |", "|---|---|---|"]
    rows += [f"| {int(s)} | {STATE_NAMES[s]} | {STATE_UNITS[STATE_NAMES[s]]} |" for s in _S]
    rows += ["", "| index | input | unit |", "|---|---|---|"]
    rows += [f"| {j} | {n} | {INPUT_UNITS[n]} |" for j, n in enumerate(INPUT_NAMES)]
    rows += ["", "| byte offset | float64 count | field | holds |", "|---|---|---|---|"]
    what = {"t_s": "simulated time of the step, s",
            "x_hat": "the state estimate, state order (NaN: not estimated)",
            "surfaces": "surface positions as the sensors report them, input order (NaN: "
                        "not measured)",
            "ref": "the references, in HELLO's order of reference names, in their state's "
                   "unit",
            "u_prev": "the command held since the last step, input order",
            "lim_lo": "lower position limits in force, input order (NaN: not reported)",
            "lim_hi": "upper position limits in force, input order (NaN: not reported)"}
    fixed, per_ref = 0, 0
    for name, n, _ in step_fields(("R",)):
        off = f"{fixed}" + (" + 8 R" if per_ref else "")
        count = "R" if name == "ref" else str(n)
        rows.append(f"| {off} | {count} | `{name}` | {what[name]} |")
        if name == "ref":
            per_ref = 1
        else:
            fixed += 8 * n
    rows.append(f"| {fixed} + 8 R | | (JSON tail, optional) | {{\"disturbance\": {{channel: "
                f"value}}}} for HELLO's `disturbances` (none: no tail), each in its state's "
                f"unit per second |")
    return "\n".join(rows)


# ------------------------------------------------------------------------------- framing
def frame(kind: int, seq: int, payload: bytes = b"", version: int = VERSION) -> bytes:
    return HEADER.pack(MAGIC, version, kind, seq, len(payload)) + payload


class FrameReader:
    """Reads whole messages from one connection, each before a wall-clock deadline.

    What arrived of a message when a deadline passed is kept for the next read, so a timeout
    never leaves the stream mid-message (a late answer is then read whole, and discarded by
    its seq). Bytes already received are always looked at, even with no time left."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._buf = bytearray()

    def _take(self) -> tuple[int, int, bytes] | None:
        """The first whole message in the buffer (consumed), or None; refuses a bad header."""
        buf = self._buf
        if len(buf) < HEADER.size:
            return None
        magic, version, kind, seq, n = HEADER.unpack_from(buf)
        if magic != MAGIC:
            raise PeerError(f"malformed message: header begins {bytes(buf[:4])!r}, not "
                            f"{MAGIC!r}")
        if version != VERSION:
            raise PeerError(f"the peer speaks protocol version {version}; this side speaks "
                            f"{VERSION}")
        if kind not in TYPE_NAMES:
            raise PeerError(f"malformed message: unknown type {kind}")
        if n > MAX_PAYLOAD:
            raise PeerError(f"malformed message: {TYPE_NAMES[kind]} payload of {n} bytes "
                            f"(at most {MAX_PAYLOAD})")
        if len(buf) < HEADER.size + n:
            return None
        payload = bytes(buf[HEADER.size:HEADER.size + n])
        del buf[:HEADER.size + n]
        if kind == ERROR:
            raise PeerError(f"the peer reports an error: {payload.decode('utf-8', 'replace')}")
        return kind, seq, payload

    def read(self, deadline: float, what: str = "message") -> tuple[int, int, bytes]:
        """(type, seq, payload) of the next message before the ``time.monotonic`` deadline;
        :class:`PeerTimeout` if it is not whole by then, :class:`PeerError` if the
        connection fails or the message is malformed (a bad magic, another version, an
        unknown type, an oversized payload) or is an ERROR."""
        while True:
            got = self._take()
            if got is not None:
                return got
            self.sock.settimeout(max(0.0, deadline - time.monotonic()))  # 0: one try
            try:
                chunk = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                raise PeerTimeout(f"no {what} within the time allowed") from None
            except OSError as e:
                raise PeerError(f"the connection failed while reading {what}: "
                                f"{e.strerror or e}") from None
            if not chunk:
                mid = " mid-message" if self._buf else ""
                raise PeerError(f"the peer closed the connection{mid} (while reading {what})")
            self._buf += chunk


def send(sock: socket.socket, data: bytes, timeout_s: float = 5.0) -> None:
    sock.settimeout(timeout_s)
    try:
        sock.sendall(data, _NOSIGNAL)
    except OSError as e:
        raise PeerError(f"the connection failed while sending: {e.strerror or e}") from None


def send_error(sock: socket.socket, text: str, seq: int = 0) -> None:
    """Tell the peer why we close (best effort: it may be gone already)."""
    try:
        sock.settimeout(0.5)
        sock.sendall(frame(ERROR, seq, text.encode()), _NOSIGNAL)
    except OSError:
        pass


def _json_tail(data: bytes, what: str) -> dict[str, Any]:
    if not data:
        return {}
    try:
        out = orjson.loads(data)
    except orjson.JSONDecodeError as e:
        raise PeerError(f"malformed message: {what}'s JSON tail does not parse ({e})") from None
    if not isinstance(out, dict):
        raise PeerError(f"malformed message: {what}'s JSON tail is not an object")
    return out


# ------------------------------------------------------------------------------ addresses
# (their syntax, parse_address, is controllers.cosim_options': the remote's options check it)
def connect(address: str, timeout_s: float) -> socket.socket:
    """A connected socket (TCP without Nagle's delay), or ``ValueError`` saying why not."""
    family, addr = parse_address(address)
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        sock.connect(addr)
    except OSError as e:
        sock.close()
        why = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise ValueError(f"cannot connect to the remote controller at {address} ({why}); is "
                         f"`viper serve-controller NAME --listen {address}` running?") from None
    if family == socket.AF_INET:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def listen(address: str) -> socket.socket:
    """A listening socket at ``address`` (a stale Unix socket file is replaced)."""
    import os
    import stat

    family, addr = parse_address(address)
    sock = socket.socket(family, socket.SOCK_STREAM)
    if family == socket.AF_UNIX:
        if os.path.exists(addr) and stat.S_ISSOCK(os.stat(addr).st_mode):
            os.unlink(addr)
    else:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError as e:
        sock.close()
        raise ValueError(f"cannot listen at {address}: {e.strerror or e}") from None
    sock.listen(4)
    return sock


# ------------------------------------------------------------------ the context, as JSON
def context_to_json(ctx: ControllerContext, options: Mapping[str, Any],
                    disturbances: tuple[str, ...]) -> dict[str, Any]:
    """Everything a peer needs to design its controller as the bridge would design it in
    process: the :class:`ControllerContext` as plain data (floats exact: JSON keeps 17
    digits), the peer controller's ``options`` (JSON-shaped, to be checked by its options
    class) and the ``disturbances`` the run's estimator estimates and STEP carries."""
    man = ctx.maneuver
    return {
        "plant_info": {"airframe": ctx.plant_info.airframe,
                       "states": list(ctx.plant_info.state_names),
                       "alpha_range_deg": ctx.plant_info.alpha_range_deg},
        "trim": {"vt_fps": ctx.trim.vt_fps, "h_ft": ctx.trim.h_ft, "x": ctx.trim.x.tolist(),
                 "u": ctx.trim.u.tolist(), "info": dict(ctx.trim.info)},
        "period_s": ctx.period_s,
        "maneuver": {"name": man.name, "description": man.description,
                     "duration_s": man.duration_s, "vt_fps": man.vt_fps, "alt_ft": man.alt_ft,
                     "criteria": dict(man.criteria), "source": man.source,
                     "references": {s: {k: v for k, v in asdict(r).items() if k != "signal"}
                                    for s, r in man.references.items()}},
        "sensors": ctx.sensors.name,
        "options": dict(options),
        "disturbances": list(disturbances),
    }


def context_from_json(d: dict[str, Any]
                      ) -> tuple[ControllerContext, dict[str, Any], tuple[str, ...]]:
    """:func:`context_to_json`'s inverse: the context (its options not yet typed: the
    peer's registry entry types them), the options as sent, the disturbance channels;
    ``ValueError`` naming what is missing or wrong."""
    try:
        pi, tr, m = d["plant_info"], d["trim"], d["maneuver"]
        info = PlantInfo(str(pi["airframe"]), tuple(_S[s.upper()] for s in pi["states"]),
                         None if pi.get("alpha_range_deg") is None
                         else tuple(pi["alpha_range_deg"]))
        trim = Trim(float(tr["vt_fps"]), float(tr["h_ft"]), np.array(tr["x"], float),
                    np.array(tr["u"], float), {k: float(v) for k, v in tr["info"].items()})
        refs = {s: Reference(s, tuple(r["times_s"]), tuple(r["values"]), tuple(r["offsets"]),
                             r.get("interp", "step")) for s, r in m["references"].items()}
        man = Maneuver(m["name"], m["description"], float(m["duration_s"]), float(m["vt_fps"]),
                       float(m["alt_ft"]), refs, dict(m["criteria"]), m.get("source", ""))
        if trim.x.shape != (N_X,) or trim.u.shape != (N_U,):
            raise ValueError(f"trim x has shape {trim.x.shape}, u {trim.u.shape}")
        options = d.get("options") or {}
        if not isinstance(options, dict):
            raise ValueError(f"options {options!r} is not an object")
        channels = tuple(str(c) for c in d.get("disturbances") or ())
        unknown = [c for c in channels if c not in CHANNELS]
        if unknown:
            raise ValueError(f"disturbance channel(s) {unknown}; allowed: "
                             f"{', '.join(CHANNELS)}")
        ctx = ControllerContext(info, trim, float(d["period_s"]),
                                ReferenceSchedule(man, trim.x), man, preset(d["sensors"]))
        return ctx, dict(options), channels
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise ValueError(f"the HELLO's context is not a viper context ({type(e).__name__}: "
                         f"{e})") from None


# ----------------------------------------------------------------------- HELLO, WELCOME
def hello(ctx: ControllerContext, refs: tuple[str, ...], wants: str | None,
          options: Mapping[str, Any], disturbances: tuple[str, ...]) -> bytes:
    """HELLO: sizes, the control period, the names (NUL-terminated: states, inputs, refs),
    then the JSON: names with units, what the harness wants, the design context
    (:func:`context_to_json`: with the peer controller's options and the disturbance
    channels each STEP carries)."""
    names = b"".join(n.encode() + b"\0" for n in (*STATE_NAMES, *INPUT_NAMES, *refs))
    doc = {"protocol": VERSION, "states": list(STATE_NAMES),
           "state_units": [STATE_UNITS[n] for n in STATE_NAMES], "inputs": list(INPUT_NAMES),
           "input_units": [INPUT_UNITS[n] for n in INPUT_NAMES], "refs": list(refs),
           "period_s": ctx.period_s, "controller": wants,
           "context": context_to_json(ctx, options, disturbances)}
    payload = (SIZES.pack(N_X, N_U, len(refs), 0) + struct.pack("<dI", ctx.period_s, len(names))
               + names + json.dumps(doc).encode())
    return frame(HELLO, 0, payload)


def parse_hello(payload: bytes) -> dict[str, Any]:
    """HELLO's JSON document, its sizes checked against the names it carries."""
    head = SIZES.size + 12
    if len(payload) < head:
        raise PeerError(f"malformed message: HELLO of {len(payload)} bytes")
    n_x, n_u, n_ref, _ = SIZES.unpack_from(payload)
    period_s, n_names = struct.unpack_from("<dI", payload, SIZES.size)
    names = payload[head:head + n_names].split(b"\0")[:-1]
    doc = _json_tail(payload[head + n_names:], "HELLO")
    if len(names) != n_x + n_u + n_ref or doc.get("period_s") != period_s:
        raise PeerError("malformed message: HELLO's sizes, names and period disagree")
    return doc


def welcome(n_ref: int, about: dict[str, Any]) -> bytes:
    """WELCOME: the sizes the peer expects (it must echo HELLO's), then JSON about itself."""
    return frame(WELCOME, 0, SIZES.pack(N_X, N_U, n_ref, 0) + json.dumps(about).encode())


def parse_welcome(payload: bytes, n_ref: int) -> dict[str, Any]:
    if len(payload) < SIZES.size:
        raise PeerError(f"malformed message: WELCOME of {len(payload)} bytes")
    sizes = SIZES.unpack_from(payload)[:3]
    if sizes != (N_X, N_U, n_ref):
        raise PeerError(f"the peer expects {sizes[0]} states, {sizes[1]} inputs and {sizes[2]} "
                        f"references; this run sends {N_X}, {N_U} and {n_ref}")
    return _json_tail(payload[SIZES.size:], "WELCOME")


# --------------------------------------------------------------------------- STEP, COMMAND
class StepPacker:
    """Writes STEP messages into one reused buffer (the hot path: no per-step allocation
    beyond the bytes handed to the socket); ``disturbances``: the channels of the
    estimator's disturbance the JSON tail carries (none: no tail)."""

    def __init__(self, refs: tuple[str, ...], disturbances: tuple[str, ...] = ()) -> None:
        self.refs = refs
        self.disturbances = disturbances
        self._n = step_length(len(refs)) // 8
        self._v = np.empty(self._n, _F64)
        self._r = 1 + N_X + N_U  # where the references start

    def pack(self, seq: int, inp: ControlInput) -> bytes:
        v, r, nr = self._v, self._r, len(self.refs)
        v[0] = inp.t_s
        v[1:1 + N_X] = inp.x_hat
        v[1 + N_X:r] = inp.surfaces
        ref = inp.ref
        for i, s in enumerate(self.refs):
            v[r + i] = ref.get(s, math.nan)
        j = r + nr
        v[j:j + N_U] = inp.u_prev
        lim = inp.limits
        if lim is None:
            v[j + N_U:] = math.nan
        else:
            v[j + N_U:j + 2 * N_U] = lim.lower
            v[j + 2 * N_U:] = lim.upper
        ch = self.disturbances
        tail = (orjson.dumps({"disturbance": dict(zip(ch, inp.disturbance.pick(ch).tolist(),
                                                      strict=True))}) if ch else b"")
        body = v.tobytes()
        return HEADER.pack(MAGIC, VERSION, STEP, seq, len(body) + len(tail)) + body + tail


def unpack_step(payload: bytes, refs: tuple[str, ...]) -> ControlInput:
    n = step_length(len(refs))
    if len(payload) < n:
        raise PeerError(f"malformed message: STEP of {len(payload)} bytes; it needs {n}")
    v = np.frombuffer(payload, _F64, n // 8).copy()  # one copy; the arrays below view it
    r = 1 + N_X + N_U
    j = r + len(refs)
    lo = v[j + N_U:j + 2 * N_U]
    lim = None if math.isnan(lo[0]) else SurfaceLimits(lo, v[j + 2 * N_U:])
    ref = dict(zip(refs, v[r:j].tolist(), strict=True))
    dist = _json_tail(payload[n:], "STEP").get("disturbance", {}) if len(payload) > n else {}
    try:
        d = (Disturbance(tuple(map(str, dist)), np.array([float(x) for x in dist.values()]))
             if dist else NO_DISTURBANCE)
    except (TypeError, ValueError, AttributeError) as e:
        raise PeerError(f"malformed message: STEP's disturbance ({e})") from None
    return ControlInput(float(v[0]), v[1:1 + N_X], v[1 + N_X:r], ref, v[j:j + N_U], lim, d)


def command(seq: int, u: np.ndarray, d: Diagnostics | None = None) -> bytes:
    """COMMAND: the command (N_U float64), then the diagnostics as JSON (optional)."""
    body = np.asarray(u, _F64).tobytes()
    tail = b""
    if d is not None:  # orjson: NaN becomes null, numpy floats are numbers
        tail = orjson.dumps({"timing_s": d.timing_s, "iterations": d.iterations,
                             "status": d.status, "cost": d.cost, "extra": d.extra,
                             "events": d.events}, option=orjson.OPT_SERIALIZE_NUMPY)
    return HEADER.pack(MAGIC, VERSION, COMMAND, seq, len(body) + len(tail)) + body + tail


def unpack_command(payload: bytes) -> tuple[np.ndarray, Diagnostics]:
    if len(payload) < 8 * N_U:
        raise PeerError(f"malformed message: COMMAND of {len(payload)} bytes; it needs "
                        f"{8 * N_U}")
    u = np.frombuffer(payload, _F64, N_U).copy()
    if len(payload) == 8 * N_U:
        return u, Diagnostics()
    t = _json_tail(payload[8 * N_U:], "COMMAND")
    try:
        cost = t.get("cost")
        d = Diagnostics(int(t.get("iterations", 0)), str(t.get("status", "ok")),
                        math.nan if cost is None else float(cost),
                        [_event(e) for e in t.get("events", ())],
                        {str(k): (math.nan if x is None else float(x))
                         for k, x in t.get("extra", {}).items()},
                        {str(k): float(x) for k, x in t.get("timing_s", {}).items()})
    except (TypeError, ValueError, AttributeError) as e:
        raise PeerError(f"malformed message: COMMAND's diagnostics ({e})") from None
    return u, d


def _event(e: Any) -> tuple[str, str] | tuple[str, str, dict[str, Any]]:
    """A COMMAND's event, [kind, text] or [kind, text, {fields}], as Diagnostics holds it."""
    if len(e) == 3:
        return str(e[0]), str(e[1]), {str(k): x for k, x in dict(e[2]).items()}
    kind, text = e
    return str(kind), str(text)
