"""Actuator faults as editable schedules (TOML files in ``harness/faults/``).

Two kinds, both expressed as the position limits in force on a surface, which the plant
applies to the command before the actuator:

- ``[[limit]]``: a time-varying stall load (dissertation figures 6.6-6.7, chapter 3): the
  upper and/or lower limit of a surface follows breakpoints ``[t_s, value_deg]`` (linear
  between them); outside the breakpoints the surface's normal limit holds.
- ``[[stuck]]``: from ``start_s`` to ``end_s`` the surface is held where it was at
  ``start_s`` (or at ``position_deg`` if given): both limits collapse to that position.

``viper run --fault NAME`` takes a shipped schedule by name or any schedule file by path.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, INPUT_NAMES, U_MAX, U_MIN, input_index
from harness.datafiles import number, read_toml, shipped

SHIPPED_DIR = Path(__file__).parent / "faults"


@dataclass(frozen=True)
class LimitSchedule:
    surface: int
    bound: str  # "lower" or "upper"
    times_s: np.ndarray
    values: np.ndarray  # internal units (rad; throttle 0..1)

    def active(self, t_s: float) -> bool:
        return bool(self.times_s[0] <= t_s <= self.times_s[-1])


@dataclass(frozen=True)
class Stuck:
    surface: int
    start_s: float
    end_s: float
    position: float | None  # None: where the surface is at start_s


@dataclass
class FaultSchedule:
    """All faults of a run; ``limits(t, surfaces)`` gives the limits in force."""

    name: str
    description: str
    limit_schedules: tuple[LimitSchedule, ...] = ()
    stuck: tuple[Stuck, ...] = ()

    def __post_init__(self) -> None:
        self._stuck_at: dict[int, float] = {}
        self._was_active: dict[str, bool] = {}

    def limits(self, t_s: float, surfaces: np.ndarray) -> SurfaceLimits:
        lim = SurfaceLimits()
        for f in self.limit_schedules:
            if f.active(t_s):
                v = float(np.interp(t_s, f.times_s, f.values))
                if f.bound == "lower":
                    lim.lower[f.surface] = max(v, U_MIN[f.surface])
                else:
                    lim.upper[f.surface] = min(v, U_MAX[f.surface])
        for i, f in enumerate(self.stuck):
            if f.start_s <= t_s < f.end_s:
                pos = self._stuck_at.setdefault(
                    i, f.position if f.position is not None else float(surfaces[f.surface]))
                lim.lower[f.surface] = lim.upper[f.surface] = pos
        return lim

    def transitions(self, t_s: float) -> list[tuple[str, str]]:
        """Events (kind, text) for faults that started or ended since the last call."""
        out = []
        items = [(f"{INPUT_NAMES[f.surface]} {f.bound} limit", f.active(t_s))
                 for f in self.limit_schedules]
        items += [(f"{INPUT_NAMES[f.surface]} stuck", f.start_s <= t_s < f.end_s)
                  for f in self.stuck]
        for key, now in items:
            before = self._was_active.get(key, False)
            if now and not before:
                out.append(("fault_start", f"{self.name}: {key} fault starts"))
            elif before and not now:
                out.append(("fault_end", f"{self.name}: {key} fault ends"))
            self._was_active[key] = now
        return out


def available() -> list[str]:
    """Names of the shipped fault schedules."""
    return shipped(SHIPPED_DIR)


def load(name_or_path: str) -> FaultSchedule:
    """A shipped fault schedule by name, or any fault schedule file by path."""
    data, source = read_toml(name_or_path, SHIPPED_DIR, "fault")
    return parse(data, source)


def _scale(surface: int) -> float:
    return 1.0 if INPUT_NAMES[surface] == "throttle" else DEG


def _surface(spec: dict, source: str) -> int:
    try:
        return input_index(spec.get("surface", "?"))
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


def _tables(data: dict, key: str, source: str) -> list[dict]:
    """The array of tables ``[[key]]`` (empty if absent), each checked to be a table."""
    items = data.get(key, [])
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise ValueError(f"{source}: {key} = {items!r}; allowed: [[{key}]] tables")
    return items


def parse(data: dict, source: str = "fault") -> FaultSchedule:
    limits = []
    for spec in _tables(data, "limit", source):
        s = _surface(spec, source)
        bound = spec.get("bound")
        if bound not in ("lower", "upper"):
            raise ValueError(f"{source}: limit bound {bound!r}; allowed: lower, upper")
        raw = spec.get("points_deg", [])
        ok = (isinstance(raw, list) and len(raw) >= 2 and all(
            isinstance(p, list) and len(p) == 2 and all(
                isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
                for v in p) for p in raw))
        pts = np.asarray(raw, float) if ok else np.zeros((0, 2))
        if not ok or np.any(np.diff(pts[:, 0]) < 0):
            raise ValueError(f"{source}: limit points_deg = {raw!r}; allowed: >= 2 [t_s, value] "
                             "pairs of finite numbers with non-decreasing times")
        limits.append(LimitSchedule(s, bound, pts[:, 0], pts[:, 1] * _scale(s)))
    stuck = []
    for spec in _tables(data, "stuck", source):
        s = _surface(spec, source)
        start = number(spec.get("start_s", 0.0), source, "stuck start_s", minimum=0.0)
        end = spec.get("end_s", np.inf)
        end = np.inf if end == np.inf else number(end, source, "stuck end_s")
        if not end > start:
            raise ValueError(f"{source}: stuck end_s = {end} must be after start_s = {start}")
        pos = spec.get("position_deg")
        pos = None if pos is None else number(pos, source, "stuck position_deg") * _scale(s)
        stuck.append(Stuck(s, start, end, pos))
    if not limits and not stuck:
        raise ValueError(f"{source}: a fault schedule needs at least one [[limit]] or [[stuck]]")
    return FaultSchedule(str(data.get("name", Path(source).stem)),
                         str(data.get("description", "")), tuple(limits), tuple(stuck))
