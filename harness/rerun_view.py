"""Rerun view of a run: live from the bridge, or replayed from its MCAP log, through one sink.

:class:`RerunSink` is a bridge sink (``write(topic, t_s, msg)`` / ``close(outcome)``). It turns
the log's records ("/plant", "/control", "/events", see the common log format) into Rerun
entities on the simulated-time timeline ``sim_time``:

``world/aircraft``           truth position and attitude (Transform3D) with body axes;
``world/aircraft/body``      an F-16-like mesh built here (body axes x fwd, y right, z down, ft);
``world/trail``              the flight path, one segment per plant step (the blueprint shows
                             all segments up to the time cursor);
``world/velocity``           inertial velocity vector (air-relative + wind), drawn as the
                             distance flown in ``VELOCITY_ARROW_S``;
``plots/<signal>/<series>``  time series in display units (deg, deg/s, ft/s, ft, %):
                             states as ``truth`` (/plant), ``estimate``, ``measured``,
                             ``reference`` (/control); inputs as ``command`` (held, /plant),
                             ``actual``, ``measured``, ``lower_limit``, ``upper_limit``;
``plots/solver/*``           solve time (ms, the controller's account), controller and
                             estimator step times (ms, timed by the bridge), iterations,
                             cost; ``plots/extra/<name>``;
``events``                   the run's events as text log entries.

The world frame is NED in feet with the origin at the local tangent point of the plant:
x = north_ft, y = east_ft, z = -h_ft, so the ground is the plane z = 0 and the reference grid
drawn by the blueprint lies at the run's starting altitude.

Speed: ``write`` only appends the record to a buffer; rows are turned into arrays and sent
with ``send_columns`` every ``flush_rows`` plant rows or ``flush_wall_s`` of wall time, and at
``close``. Live and replay therefore produce the same entities and values (chunking may differ).
Nothing here changes what the bridge computes or logs: the sink only reads the dicts.
"""

from __future__ import annotations

import itertools
import json
import math
import numbers
import socket
import time
import urllib.parse
import uuid
import warnings
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.sinks import spawn as spawn_viewer

from aircraft.states import DEG, INPUT_NAMES, STATE_NAMES, S
from harness.log import wall_clock
from harness.topics import CONTROL, EVENTS, PLANT

TIMELINE = "sim_time"
APPLICATION_ID = "viper"
MODES = ("spawn", "connect", "save")
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
VELOCITY_ARROW_S = 0.1  # arrow length = distance flown in this time (500 ft/s -> 50 ft)
AXIS_LENGTH_FT = 20.0

#: Display name of each state and input: its name plus the unit it is plotted in.
_STATE_UNIT_SUFFIX = {
    "vt": "fps", "alpha": "deg", "beta": "deg", "phi": "deg", "theta": "deg", "psi": "deg",
    "p": "dps", "q": "dps", "r": "dps", "h": "ft", "pa": "pct",
}
STATE_PLOTS: tuple[str, ...] = tuple(f"{n}_{_STATE_UNIT_SUFFIX[n]}" for n in STATE_NAMES)
INPUT_PLOTS: tuple[str, ...] = tuple("throttle" if n == "throttle" else f"{n}_deg"
                                     for n in INPUT_NAMES)
#: Factor from internal units to display units (rad -> deg, rad/s -> deg/s, else 1).
STATE_SCALE = np.array([1.0 / DEG if _STATE_UNIT_SUFFIX[n] in ("deg", "dps") else 1.0
                        for n in STATE_NAMES])
INPUT_SCALE = np.array([1.0 if n == "throttle" else 1.0 / DEG for n in INPUT_NAMES])

_EVENT_LEVEL = {
    "run_aborted": "ERROR", "fault_start": "WARN", "fault_end": "WARN",
    "fault_detected": "WARN", "limits_reconfigured": "WARN", "limits_restored": "INFO",
    "solver_fallback": "WARN", "deadline_miss": "WARN",
}

# Series colours: the truth bright and wide (a thin estimate drawn over it leaves it visible),
# the estimate orange, the reference green, the command blue, the limits red, so a surface
# riding a moved limit reads at a glance.
_STYLE = {
    "truth": ((230, 230, 230), 3.0), "estimate": ((255, 150, 40), 1.0),
    "reference": ((60, 200, 90), 1.5), "command": ((70, 140, 255), 1.5),
    "actual": ((230, 230, 230), 2.0), "lower_limit": ((230, 60, 60), 1.5),
    "upper_limit": ((230, 60, 60), 1.5),
}
_MEASURED_COLOR = (160, 160, 160)


def recording_name(maneuver: str, controller: str, start: datetime | None = None) -> str:
    """The name a run's recording carries in the viewer: maneuver, controller, start (UTC)."""
    start = start or datetime.now(UTC)
    return f"{Path(maneuver).stem} · {controller} · {start.strftime('%Y-%m-%d %H:%M:%S')}Z"


def _check_listening(url: str, timeout_s: float = 2.0) -> None:
    """Refuse a viewer URL nobody listens on, with one clear error (host and port checked)."""
    parsed = urllib.parse.urlparse(url)
    if parsed.scheme not in ("rerun", "rerun+http", "rerun+https") or not parsed.hostname:
        raise ValueError(f"Rerun viewer URL {url!r} is not of the form "
                         f"rerun+http://HOST:PORT/proxy (e.g. {DEFAULT_URL})")
    port = parsed.port or (443 if parsed.scheme == "rerun+https" else 9876)
    try:
        socket.create_connection((parsed.hostname, port), timeout=timeout_s).close()
    except OSError as e:
        raise ValueError(f"no Rerun viewer listening at {url} ({e.strerror or e}); start one "
                         f"with `rerun` (or `rerun --serve-grpc`), or use --rerun-save") from None


def rerun_binary() -> Path:
    """The Rerun viewer/server executable that ships with rerun-sdk (rerun_cli package).

    Start this one directly rather than the ``rerun`` console script: that script is a Python
    wrapper whose child survives when the wrapper alone is terminated.
    """
    import rerun_cli

    exe = Path(rerun_cli.__file__).with_name("rerun")
    if not exe.is_file():
        raise FileNotFoundError(f"no Rerun executable at {exe}; reinstall rerun-sdk")
    return exe


# --------------------------------------------------------------------------------------------
# Geometry


def quat_body_to_ned(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) as x, y, z, w (Rerun's order) rotating body vectors into NED.

    Euler angles in rad, the aerospace 3-2-1 sequence (yaw psi, pitch theta, roll phi).
    """
    cr, sr = np.cos(phi / 2), np.sin(phi / 2)
    cp, sp = np.cos(theta / 2), np.sin(theta / 2)
    cy, sy = np.cos(psi / 2), np.sin(psi / 2)
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=-1)


def velocity_ned(x: np.ndarray, wind_ned_fps: np.ndarray) -> np.ndarray:
    """Inertial velocity (n, 3) in NED, ft/s, from states (n, 11) and wind (n, 3).

    Air-relative body velocity u = Vt cos(a) cos(b), v = Vt sin(b), w = Vt sin(a) cos(b)
    rotated to NED with the 3-2-1 direction cosines, plus the wind (the air's NED velocity).
    """
    vt, a, b = x[:, S.VT], x[:, S.ALPHA], x[:, S.BETA]
    phi, th, psi = x[:, S.PHI], x[:, S.THETA], x[:, S.PSI]
    u, v, w = vt * np.cos(a) * np.cos(b), vt * np.sin(b), vt * np.sin(a) * np.cos(b)
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
    cp, sp = np.cos(psi), np.sin(psi)
    vn = ct * cp * u + (sf * st * cp - cf * sp) * v + (cf * st * cp + sf * sp) * w
    ve = ct * sp * u + (sf * st * sp + cf * cp) * v + (cf * st * sp - sf * cp) * w
    vd = -st * u + sf * ct * v + cf * ct * w
    return np.stack([vn, ve, vd], axis=-1) + wind_ned_fps


def _loft(stations: list[tuple[float, float, float]], z0: float, squash: float,
          n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A closed body of revolution-like loft: stations (x, radius, z centre), elliptic sections.

    ``squash`` scales the vertical radius. Zero-radius stations become single tip vertices.
    Returns vertices (m, 3) and outward-wound triangles (k, 3).
    """
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    verts: list[np.ndarray] = []
    rings: list[list[int]] = []
    for x, r, zc in stations:
        if r == 0.0:
            rings.append([len(verts)])
            verts.append(np.array([x, 0.0, zc + z0]))
        else:
            start = len(verts)
            for a in ang:
                verts.append(np.array([x, r * np.cos(a), zc + z0 + squash * r * np.sin(a)]))
            rings.append(list(range(start, start + n)))
    tris: list[tuple[int, int, int]] = []
    for r0, r1 in itertools.pairwise(rings):
        for i in range(n):
            j = (i + 1) % n
            if len(r0) == 1:
                tris.append((r0[0], r1[j], r1[i]))
            elif len(r1) == 1:
                tris.append((r0[i], r0[j], r1[0]))
            else:
                tris += [(r0[i], r0[j], r1[j]), (r0[i], r1[j], r1[i])]
    return np.array(verts), np.array(tris)


def _plate(points: list[tuple[float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """A flat convex polygon (vertices in order) as a triangle fan."""
    v = np.array(points, float)
    return v, np.array([(0, i, i + 1) for i in range(1, len(v) - 1)])


def f16_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An F-16-like mesh in body axes (x forward, y right, z down), feet, origin near the CG.

    Proportions of the real aircraft: length about 47 ft, span 31 ft (no tip missiles),
    40 deg leading-edge sweep, chin intake, bubble canopy, single fin.
    Returns vertex positions (n, 3), triangle indices (m, 3), vertex colours (n, 3) uint8 and
    vertex normals (n, 3).
    """
    sweep = math.tan(40 * DEG)
    grey, dark, glass = (150, 156, 162), (110, 114, 120), (210, 175, 70)
    parts: list[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]] = []
    fuselage = [(24.5, 0.0, 0.0), (21.0, 1.0, 0.2), (16.0, 1.8, 0.2), (10.0, 2.4, 0.0),
                (4.0, 2.6, 0.0), (-4.0, 2.6, 0.0), (-12.0, 2.5, 0.0), (-18.0, 2.2, 0.0),
                (-22.5, 1.6, 0.0), (-22.5, 0.0, 0.0)]
    parts.append((*_loft(fuselage, 0.0, 0.9), grey))
    canopy = [(15.5, 0.0, 0.0), (13.0, 1.0, 0.0), (10.0, 1.25, 0.0), (7.0, 1.0, 0.0),
              (4.5, 0.0, 0.0)]
    parts.append((*_loft(canopy, -2.0, 1.4), glass))
    intake = [(8.0, 0.0, 0.0), (7.5, 1.3, 0.0), (0.0, 1.3, 0.0), (-4.0, 0.0, 0.0)]
    parts.append((*_loft(intake, 2.3, 0.6), dark))
    root_le, root_y, tip_y, tip_chord = 4.0, 2.4, 15.5, 3.5
    tip_le = root_le - (tip_y - root_y) * sweep
    for s in (1.0, -1.0):
        parts.append((*_plate([(root_le, s * root_y, 0.3), (tip_le, s * tip_y, 0.3),
                               (tip_le - tip_chord, s * tip_y, 0.3), (-12.5, s * root_y, 0.3)]),
                      grey))
        lex_y = 4.8
        parts.append((*_plate([(16.0, s * 1.8, 0.3), (root_le - (lex_y - root_y) * sweep,
                                                       s * lex_y, 0.3), (0.0, s * 1.8, 0.3)]),
                      grey))
        parts.append((*_plate([(-16.0, s * 2.2, 0.4), (-21.5, s * 9.2, 0.6),
                               (-23.5, s * 9.2, 0.6), (-23.5, s * 2.2, 0.4)]), dark))
    parts.append((*_plate([(-13.0, 0.0, -2.2), (-20.5, 0.0, -10.5), (-23.0, 0.0, -10.5),
                           (-22.5, 0.0, -2.2)]), dark))
    verts, tris, cols = [], [], []
    offset = 0
    for v, t, c in parts:
        verts.append(v)
        tris.append(t + offset)
        cols.append(np.tile(np.array(c, np.uint8), (len(v), 1)))
        offset += len(v)
    v, t, c = np.vstack(verts), np.vstack(tris).astype(np.uint32), np.vstack(cols)
    # Area-weighted vertex normals from the triangle winding, so the viewer can shade it.
    fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, t[:, k], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return v, t, c, n


# --------------------------------------------------------------------------------------------
# Blueprint


def _series_view(signal: str, title: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=f"plots/{signal}", name=title)


def make_blueprint(start_ned_ft: np.ndarray, psi0_rad: float) -> rrb.Blueprint:
    """The layout a recording opens with: 3D chase view and events left, plots right.

    The camera orbits and follows ``world/aircraft``; it starts 160 ft behind and 50 ft above
    the aircraft's starting point along its heading. The reference grid lies at the starting
    altitude, 500 ft spacing, so climbs and dives read against it.
    """
    p0 = np.asarray(start_ned_ft, float)
    behind = np.array([math.cos(psi0_rad), math.sin(psi0_rad), 0.0])
    eye = p0 - 160.0 * behind + np.array([0.0, 0.0, -50.0])
    trail_range = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                       end=rrb.TimeRangeBoundary.cursor_relative())
    view3d = rrb.Spatial3DView(
        origin="world", name="3D (NED, ft)",
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=eye,
                                       look_target=p0, eye_up=[0.0, 0.0, -1.0],
                                       tracking_entity="world/aircraft"),
        line_grid=rrb.LineGrid3D(visible=True, spacing=500.0,
                                 plane=rr.components.Plane3D([0.0, 0.0, -1.0], float(-p0[2]))),
        overrides={"world/trail": rrb.VisibleTimeRanges(trail_range)},
    )
    st = dict(zip(STATE_NAMES, STATE_PLOTS, strict=True))
    inp = dict(zip(INPUT_NAMES, INPUT_PLOTS, strict=True))
    longitudinal = rrb.Grid(*[_series_view(st[s], st[s]) for s in ("alpha", "theta", "q", "vt",
                                                                    "h", "pa")],
                            _series_view(inp["elevator"], inp["elevator"]),
                            _series_view(inp["throttle"], inp["throttle"]), name="longitudinal")
    lateral = rrb.Grid(*[_series_view(st[s], st[s]) for s in ("beta", "phi", "psi", "p", "r")],
                       _series_view(inp["aileron"], inp["aileron"]),
                       _series_view(inp["rudder"], inp["rudder"]), name="lateral")
    solver = rrb.Grid(rrb.TimeSeriesView(origin="plots/solver/solve_time_ms", name="solve time ms"),
                      rrb.TimeSeriesView(origin="plots/solver/controller_time_ms",
                                         name="controller step ms (bridge)"),
                      rrb.TimeSeriesView(origin="plots/solver/estimator_time_ms",
                                         name="estimator step ms (bridge)"),
                      rrb.TimeSeriesView(origin="plots/solver/timing",
                                         name="step parts ms (their own)"),
                      rrb.TimeSeriesView(origin="plots/solver/iterations", name="iterations"),
                      rrb.TimeSeriesView(origin="plots/solver/cost", name="cost"),
                      rrb.TimeSeriesView(origin="plots/extra", name="controller extras"),
                      name="solver")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(view3d, rrb.TextLogView(origin="events", name="events"),
                         row_shares=[3, 1]),
            rrb.Tabs(longitudinal, lateral, solver),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


# --------------------------------------------------------------------------------------------
# The sink


def _ns(t_s: np.ndarray) -> np.ndarray:
    """Seconds to integer-nanosecond durations, rounded (the MCAP log_time convention)."""
    return np.round(np.asarray(t_s, float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def _floats(rows: list[list], width: int) -> np.ndarray:
    """Rows of numbers or None (JSON null) as a float array, NaN for None."""
    if not rows:
        return np.empty((0, width))
    return np.array(rows, float)  # numpy turns None into NaN for a float array


class RerunSink:
    """Streams a run to Rerun: a bridge sink, also fed by :func:`replay`.

    ``mode``: ``"spawn"`` starts a local viewer and streams to it; ``"connect"`` streams to a
    running viewer at ``url`` (``rerun+http://host:9876/proxy``; None = that default on
    localhost); ``"save"`` writes an ``.rrd`` file at ``path`` headless.

    Each sink is its own recording (fresh recording id) named ``recording_name`` in the
    viewer, so many runs never merge.
    """

    def __init__(self, recording_name: str, mode: str = "spawn", url: str | None = None,
                 path: str | Path | None = None, *, flush_rows: int = 2000,
                 flush_wall_s: float = 0.5, recording_id: str | None = None) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown Rerun mode {mode!r}; allowed: {', '.join(MODES)}")
        if mode == "save" and path is None:
            raise ValueError("Rerun mode 'save' needs a path for the .rrd file")
        if mode != "save" and path is not None:
            raise ValueError(f"a path ({path}) is only used with mode 'save', not {mode!r}")
        if mode != "connect" and url is not None:
            raise ValueError(f"a url ({url}) is only used with mode 'connect', not {mode!r}")
        if flush_rows < 1:
            raise ValueError(f"flush_rows = {flush_rows}; allowed: >= 1")
        self.recording_name = recording_name
        self.recording_id = recording_id or str(uuid.uuid4())
        self.mode, self.flush_rows, self.flush_wall_s = mode, flush_rows, flush_wall_s
        self.where = str(path) if mode == "save" else url or DEFAULT_URL
        if mode == "connect":
            _check_listening(self.where)  # a typo in the URL fails now, not after the run
        self.rec: rr.RecordingStream | None = None  # opened by the first record
        self._closed = False
        self._blueprint_sent = False
        self._last_pos: np.ndarray | None = None  # trail continuity across flushes
        self._last_flush = time.perf_counter()
        self._clear_buffers()

    def _open(self) -> rr.RecordingStream:
        """Start the recording at the first record, so a run refused before it starts (a
        bad configuration) leaves no .rrd file and spawns no viewer."""
        rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=self.recording_id)
        if self.mode == "save":
            Path(self.where).parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.where)
        elif self.mode == "connect":
            rec.connect_grpc(self.where)
        else:
            # the viewer that ships with rerun-sdk, found without relying on PATH
            spawn_viewer(recording=rec, executable_path=str(rerun_binary()))
        rec.send_recording_name(self.recording_name)
        self.rec = rec
        self._log_static()
        return rec

    # ---- bridge sink interface -----------------------------------------------------------

    def write(self, topic: str, t_s: float, msg: dict) -> None:
        """Buffer one record (cheap); send buffered rows now and then (see the module doc).

        Rows are kept by reference until the next flush, so the caller must not change a
        message's lists afterwards (the bridge builds fresh ones for every record).

        Topics other than "/plant", "/control" and "/events" are ignored, so a log with more
        channels still replays.
        """
        if self._closed:
            raise RuntimeError("RerunSink.write after close")
        if self.rec is None:
            self._open()
        if topic == PLANT:
            if not self._blueprint_sent:
                x = msg["x"]
                self.rec.send_blueprint(make_blueprint(
                    np.array([msg["north_ft"], msg["east_ft"], -x[S.H]]), x[S.PSI]))
                self._blueprint_sent = True
            self._plant.append(msg)
        elif topic == CONTROL:
            # ref and extra may be dicts a controller keeps and updates in place: copy them,
            # as rows wait here until the next flush (the bridge builds the lists afresh)
            self._control.append({**msg, "ref": dict(msg.get("ref") or {}),
                                  "extra": dict(msg.get("extra") or {})})
        elif topic == EVENTS:
            self._events.append(msg)
        else:
            return
        if (len(self._plant) >= self.flush_rows or len(self._control) >= self.flush_rows
                or time.perf_counter() - self._last_flush > self.flush_wall_s):
            self.flush()

    def close(self, outcome: dict) -> None:
        """Send what is buffered, the outcome as a recording property, and finish the stream."""
        if self._closed:
            return
        if self.rec is None:
            self._open()
        self.flush()
        if not self._blueprint_sent:  # a run that died before its first plant record
            self.rec.send_blueprint(make_blueprint(np.zeros(3), 0.0))
            self._blueprint_sent = True
        if isinstance(outcome, dict) and outcome:
            self.rec.send_property("outcome", rr.AnyValues(
                **{k: (v if isinstance(v, int | float | str) else json.dumps(v))
                   for k, v in outcome.items()}))
        self._closed = True
        try:
            self.rec.flush()
        except RuntimeError as e:  # the viewer went away: the run and its log are not affected
            warnings.warn(f"Rerun stream to {self.where} incomplete: {e}", RuntimeWarning,
                          stacklevel=2)
        finally:
            self.rec.disconnect()

    # ---- internals ---------------------------------------------------------------------

    def _clear_buffers(self) -> None:
        self._plant: list[dict] = []
        self._control: list[dict] = []
        self._events: list[dict] = []

    def _log_static(self) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.FRD, static=True)  # NED: x north, y east, z down
        v, t, c, n = f16_mesh()
        rec.log("world/aircraft/body", rr.Mesh3D(vertex_positions=v, triangle_indices=t,
                                                 vertex_colors=c, vertex_normals=n), static=True)
        rec.log("world/aircraft", rr.TransformAxes3D(AXIS_LENGTH_FT), static=True)
        rec.log("world/trail", rr.LineStrips3D.from_fields(colors=[(255, 200, 60)],
                                                           radii=[rr.Radius.ui_points(1.5)]),
                static=True)
        rec.log("world/velocity", rr.Arrows3D.from_fields(colors=[(80, 220, 255)],
                                                          radii=[0.6]), static=True)
        for sig in STATE_PLOTS:
            for series in ("truth", "estimate", "reference"):
                self._style(f"plots/{sig}/{series}", series)
            self._style(f"plots/{sig}/measured", "measured")
        for sig in INPUT_PLOTS:
            for series in ("command", "actual", "lower_limit", "upper_limit"):
                self._style(f"plots/{sig}/{series}", series)
            self._style(f"plots/{sig}/measured", "measured")

    def _style(self, path: str, series: str) -> None:
        if series == "measured":
            self.rec.log(path, rr.SeriesPoints(colors=[_MEASURED_COLOR], names=[series],
                                               markers=["circle"], marker_sizes=[1.5]),
                         static=True)
        else:
            color, width = _STYLE[series]
            self.rec.log(path, rr.SeriesLines(colors=[color], widths=[width], names=[series]),
                         static=True)

    def _scalars(self, path: str, t_ns: np.ndarray, v: np.ndarray) -> None:
        """One time series; NaN (null in the log: not measured, no cost) rows are left out."""
        m = np.isfinite(v)
        if m.any():
            self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t_ns[m])],
                                  columns=rr.Scalars.columns(scalars=v[m]))

    def flush(self) -> None:
        """Send every buffered row as columns (one send per entity)."""
        if self._plant:
            self._flush_plant(self._plant)
        if self._control:
            self._flush_control(self._control)
        if self._events:
            self._flush_events(self._events)
        self._clear_buffers()
        self._last_flush = time.perf_counter()

    def _flush_plant(self, rows: list[dict]) -> None:
        t = _ns([r["t_s"] for r in rows])
        idx = [rr.TimeColumn(TIMELINE, duration=t)]
        x = _floats([r["x"] for r in rows], len(STATE_NAMES))
        pos = np.column_stack([[r["north_ft"] for r in rows], [r["east_ft"] for r in rows],
                               -x[:, S.H]])
        self.rec.send_columns("world/aircraft", indexes=idx, columns=rr.Transform3D.columns(
            translation=pos, quaternion=quat_body_to_ned(x[:, S.PHI], x[:, S.THETA],
                                                         x[:, S.PSI])))
        prev = np.vstack([pos[:1] if self._last_pos is None else self._last_pos, pos[:-1]])
        self._last_pos = pos[-1:].copy()
        self.rec.send_columns("world/trail", indexes=idx, columns=rr.LineStrips3D.columns(
            strips=np.stack([prev, pos], axis=1)))
        wind = _floats([r.get("wind_ned_fps", [0.0, 0.0, 0.0]) for r in rows], 3)
        vel = velocity_ned(x, wind)
        self.rec.send_columns("world/velocity", indexes=idx, columns=rr.Arrows3D.columns(
            origins=pos, vectors=vel * VELOCITY_ARROW_S))
        xd = x * STATE_SCALE
        for i, sig in enumerate(STATE_PLOTS):
            self._scalars(f"plots/{sig}/truth", t, xd[:, i])
        for key, series in (("u_cmd", "command"), ("surfaces", "actual"),
                            ("limits_lower", "lower_limit"), ("limits_upper", "upper_limit")):
            u = _floats([r[key] for r in rows], len(INPUT_NAMES)) * INPUT_SCALE
            for i, sig in enumerate(INPUT_PLOTS):
                self._scalars(f"plots/{sig}/{series}", t, u[:, i])

    def _flush_control(self, rows: list[dict]) -> None:
        t = _ns([r["t_s"] for r in rows])
        n_x, n_u = len(STATE_NAMES), len(INPUT_NAMES)
        for key, series in (("x_hat", "estimate"), ("meas_x", "measured")):
            v = _floats([r.get(key) or [None] * n_x for r in rows], n_x) * STATE_SCALE
            for i, sig in enumerate(STATE_PLOTS):
                self._scalars(f"plots/{sig}/{series}", t, v[:, i])
        ms = _floats([r.get("meas_surfaces") or [None] * n_u for r in rows], n_u) * INPUT_SCALE
        for i, sig in enumerate(INPUT_PLOTS):
            self._scalars(f"plots/{sig}/measured", t, ms[:, i])
        refs = sorted({k for r in rows for k in (r.get("ref") or {})})
        for name in refs:
            if name not in STATE_NAMES:
                continue  # a reference on a signal that is not a state has no plot to join
            i = STATE_NAMES.index(name)
            v = _column([(r.get("ref") or {}).get(name) for r in rows]) * STATE_SCALE[i]
            self._scalars(f"plots/{STATE_PLOTS[i]}/reference", t, v)
        walls = [wall_clock(r) for r in rows]
        for key in sorted({k for w in walls for k in w}):
            path = _TIME_PLOTS.get(key, f"plots/solver/timing/{key}_ms")
            self._scalars(path, t, _column([w.get(key) for w in walls]) * 1e3)
        for key in ("iterations", "cost"):
            self._scalars(f"plots/solver/{key}", t, _column([r.get(key) for r in rows]))
        extras = sorted({k for r in rows for k in (r.get("extra") or {})})
        for name in extras:
            v = _column([(r.get("extra") or {}).get(name) for r in rows])
            self._scalars(f"plots/extra/{name}", t, v)

    def _flush_events(self, rows: list[dict]) -> None:
        t = _ns([r["t_s"] for r in rows])
        self.rec.send_columns("events", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                              columns=rr.TextLog.columns(
                                  text=[f"[{r['kind']}] {r['text']}" for r in rows],
                                  level=[_EVENT_LEVEL.get(r["kind"], "INFO") for r in rows]))


#: Where the step's wall-clock times are plotted (the rest of them: plots/solver/timing/).
_TIME_PLOTS = {"controller.solve": "plots/solver/solve_time_ms",
               "controller": "plots/solver/controller_time_ms",
               "estimator": "plots/solver/estimator_time_ms"}


def _column(values: list) -> np.ndarray:
    """Logged numbers as a float array, NaN for null / missing / anything not a number."""
    try:
        return np.array(values, float)  # fast path: numbers and None (-> NaN)
    except (TypeError, ValueError):
        return np.array([_num(v) for v in values])


def _num(v: object) -> float:
    """A logged number (Python or numpy) or NaN for null / missing / non-numeric."""
    return float(v) if isinstance(v, numbers.Real) and not isinstance(v, bool) else math.nan


# --------------------------------------------------------------------------------------------
# Replay


def replay_name(log_path: Path, meta: dict[str, dict]) -> str:
    """A replayed recording's name: maneuver, controller and start time from the log."""
    run = meta.get("run", {})
    maneuver = run.get("maneuver") or log_path.stem
    controller = run.get("controller") or "?"
    start = None
    for key in ("start_utc", "started_utc", "start_time"):
        s = run.get(key) or meta.get("versions", {}).get(key)
        if isinstance(s, str):
            try:
                start = datetime.fromisoformat(s.replace("Z", "+00:00"))
                break
            except ValueError:
                pass
    if start is None:  # the log file's own time stamp stands in for the run's start
        start = datetime.fromtimestamp(log_path.stat().st_mtime, UTC)
    return recording_name(str(maneuver), str(controller), start) + " (replay)"


def replay(log_path: str | Path, save: str | Path | None = None, connect: str | None = None,
           *, flush_rows: int = 5000) -> RerunSink:
    """Show a finished run from its MCAP log: to an .rrd file (``save``), to a running viewer
    (``connect`` URL), or else in a newly spawned viewer. Returns the closed sink.

    The log's records go through the same :class:`RerunSink` as a live run, so the recording
    holds the same entities and values. A log without an "outcome" record (a run that died)
    replays up to its last record.
    """
    log_path = Path(log_path)
    if not log_path.is_file():
        raise FileNotFoundError(f"no MCAP log at {log_path}")
    if save is not None and connect is not None:
        raise ValueError("replay: give --save or --connect, not both")
    from harness.log import iter_records, read_metadata

    meta = read_metadata(log_path)
    mode = "save" if save is not None else "connect" if connect is not None else "spawn"
    sink = RerunSink(replay_name(log_path, meta), mode=mode, url=connect, path=save,
                     flush_rows=flush_rows, flush_wall_s=math.inf)
    try:
        for topic, t_s, msg in iter_records(log_path):
            sink.write(topic, t_s, msg)
    finally:
        sink.close(meta.get("outcome", {}))
    return sink
