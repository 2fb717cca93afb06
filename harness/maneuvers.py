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
from pathlib import Path

from aircraft.states import DEG, STATE_NAMES
from controllers.reference import Maneuver, Reference
from harness.datafiles import read_toml, shipped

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
    if isinstance(raw, int | float):
        return float(raw) * scale, 0.0
    if isinstance(raw, str) and raw.replace(" ", "").startswith("trim"):
        rest = raw.replace(" ", "")[4:]
        try:
            return None, (float(rest) * scale if rest else 0.0)
        except ValueError:
            pass
    raise ValueError(f"{where}: value {raw!r} must be a number, 'trim' or 'trim+X'")


def parse(data: dict, source: str = "") -> Maneuver:
    """Build a :class:`Maneuver` from the parsed TOML table, checking every field."""
    where = source or "maneuver"
    for key in ("name", "duration_s", "reference"):
        if key not in data:
            raise ValueError(f"{where}: missing required key {key!r}")
    duration = float(data["duration_s"])
    if not duration > 0:
        raise ValueError(f"{where}: duration_s = {duration} must be > 0")
    trim = data.get("trim", {})
    refs: dict[str, Reference] = {}
    for key, spec in data["reference"].items():
        signal, scale = _signal_and_scale(key, where)
        interp = spec.get("interp", "step")
        if interp not in ("step", "linear"):
            raise ValueError(f"{where}: {key}.interp = {interp!r}; allowed: step, linear")
        pts = spec.get("points", [])
        if not pts or any(len(p) != 2 for p in pts):
            raise ValueError(f"{where}: {key}.points must be a list of [t_s, value] pairs")
        times = tuple(float(p[0]) for p in pts)
        if any(b < a for a, b in itertools.pairwise(times)):
            raise ValueError(f"{where}: {key}.points times {times} must not decrease")
        parsed = [_parse_value(p[1], scale, f"{where}: {key}") for p in pts]
        refs[signal] = Reference(signal, times, tuple(v for v, _ in parsed),
                                 tuple(o for _, o in parsed), interp)
    from harness.metrics import CRITERIA

    criteria = {k: float(v) for k, v in data.get("criteria", {}).items()}
    for k in criteria:
        if k not in CRITERIA:
            raise ValueError(f"{where}: unknown criterion {k!r}; allowed: {', '.join(CRITERIA)}")
    return Maneuver(
        name=str(data["name"]),
        description=str(data.get("description", "")),
        duration_s=duration,
        vt_fps=float(trim.get("vt_fps", 500.0)),
        alt_ft=float(trim.get("alt_ft", 15000.0)),
        references=refs,
        criteria=criteria,
        source=source,
    )
