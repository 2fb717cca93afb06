"""Maneuvers as data: TOML files a user can copy and edit.

A maneuver names its default flight condition, its duration, a reference for each tracked
signal and its success criteria. A reference is a list of ``[t_s, value]`` breakpoints held
(``interp = "step"``) or joined by straight lines (``interp = "linear"``). Values are in the
unit the key names (``alpha_deg``, ``vt_fps``); the word ``"trim"`` means the trim value of
that signal, and ``"trim+X"`` means X above it. Inside the code references are in radians.

Shipped maneuvers live in ``harness/maneuvers/``; ``viper run path/to/file.toml`` flies any.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

from aircraft.states import DEG, STATE_NAMES
from core.reference import Maneuver, Reference
from harness.datafiles import number, read_toml, shipped, table

SHIPPED_DIR = Path(__file__).parent / "maneuvers"

_UNIT_SUFFIX = {"deg": DEG, "dps": DEG, "fps": 1.0, "ft": 1.0, "pct": 1.0}


def available() -> list[str]:
    """Names of the shipped maneuvers."""
    return shipped(SHIPPED_DIR)


def load(name_or_path: str) -> Maneuver:
    """A shipped maneuver by name, or any maneuver file by path."""
    data, source = read_toml(name_or_path, SHIPPED_DIR, "maneuver")
    return parse(data, source=source)


def _signal_and_scale(key: str, where: str) -> tuple[str, float]:
    stem, _, unit = key.rpartition("_")
    if unit not in _UNIT_SUFFIX or stem not in STATE_NAMES:
        raise ValueError(
            f"{where}: reference key {key!r} must be a state name with a unit suffix, "
            f"e.g. alpha_deg, vt_fps, h_ft; states: {', '.join(STATE_NAMES)}"
        )
    return stem, _UNIT_SUFFIX[unit]


def _parse_value(raw: object, scale: float, where: str) -> tuple[float | None, float]:
    if isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw):
        return float(raw) * scale, 0.0
    if isinstance(raw, str) and raw.replace(" ", "").startswith("trim"):
        rest = raw.replace(" ", "")[4:]
        try:
            offset = float(rest) if rest else 0.0
        except ValueError:
            offset = math.nan
        if math.isfinite(offset):
            return None, offset * scale
    raise ValueError(f"{where}: value {raw!r} must be a finite number, 'trim' or 'trim+X'")


def parse(data: dict, source: str = "") -> Maneuver:
    """Build a :class:`Maneuver` from the parsed TOML table, checking every field."""
    where = source or "maneuver"
    for key in ("name", "duration_s", "reference"):
        if key not in data:
            raise ValueError(f"{where}: missing required key {key!r}")
    duration = number(data["duration_s"], where, "duration_s")
    if not duration > 0:
        raise ValueError(f"{where}: duration_s = {duration} must be > 0")
    trim = table(data.get("trim", {}), where, "trim")
    refs: dict[str, Reference] = {}
    for key, spec in table(data["reference"], where, "reference").items():
        signal, scale = _signal_and_scale(key, where)
        spec = table(spec, where, f"reference.{key}")
        interp = spec.get("interp", "step")
        if interp not in ("step", "linear"):
            raise ValueError(f"{where}: {key}.interp = {interp!r}; allowed: step, linear")
        pts = spec.get("points", [])
        if (not isinstance(pts, list) or not pts
                or any(not isinstance(p, list) or len(p) != 2 for p in pts)):
            raise ValueError(f"{where}: {key}.points must be a list of [t_s, value] pairs")
        times = tuple(number(p[0], where, f"{key}.points time", minimum=0.0) for p in pts)
        if any(b < a for a, b in itertools.pairwise(times)):
            raise ValueError(f"{where}: {key}.points times {times} must not decrease")
        parsed = [_parse_value(p[1], scale, f"{where}: {key}") for p in pts]
        refs[signal] = Reference(signal, times, tuple(v for v, _ in parsed),
                                 tuple(o for _, o in parsed), interp)
    from harness.metrics import CRITERIA

    criteria = {k: number(v, where, f"criteria.{k}")
                for k, v in table(data.get("criteria", {}), where, "criteria").items()}
    for k in criteria:
        if k not in CRITERIA:
            raise ValueError(f"{where}: unknown criterion {k!r}; allowed: {', '.join(CRITERIA)}")
    return Maneuver(
        name=str(data["name"]),
        description=str(data.get("description", "")),
        duration_s=duration,
        vt_fps=number(trim.get("vt_fps", 500.0), where, "trim.vt_fps", minimum=0.0),
        alt_ft=number(trim.get("alt_ft", 15000.0), where, "trim.alt_ft"),
        references=refs,
        criteria=criteria,
        source=source,
    )
