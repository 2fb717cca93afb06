"""What a controller is given to track: a maneuver's references, in the code's units.

A :class:`Maneuver` holds a reference per tracked signal as breakpoints; a
:class:`ReferenceSchedule` binds them to a trim (``"trim"`` breakpoints become numbers) and
answers ``at(t)`` every control step. Reading maneuvers from TOML files is
:mod:`harness.maneuvers`' job; these are the types controllers see.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

from aircraft.states import state_index


@dataclass(frozen=True)
class Reference:
    """Breakpoints of one tracked signal, in internal units (values may be ``None`` = trim)."""

    signal: str
    times_s: tuple[float, ...]
    values: tuple[float | None, ...]
    offsets: tuple[float, ...]  # added to the trim value where ``values`` is None
    interp: str = "step"

    @property
    def moves(self) -> bool:
        """The reference changes during the maneuver (not one value, or "trim", throughout)."""
        return len(set(zip(self.values, self.offsets, strict=True))) > 1

    def resolve(self, trim_value: float) -> tuple[np.ndarray, np.ndarray]:
        """Breakpoint times and values with "trim" replaced by ``trim_value``."""
        pairs = zip(self.values, self.offsets, strict=True)
        v = [trim_value + o if x is None else x for x, o in pairs]
        return np.asarray(self.times_s, float), np.asarray(v, float)


@dataclass(frozen=True)
class Maneuver:
    name: str
    description: str
    duration_s: float
    vt_fps: float
    alt_ft: float
    references: dict[str, Reference]
    criteria: dict[str, float] = field(default_factory=dict)
    source: str = ""

    @property
    def steered(self) -> tuple[str, ...]:
        """The signals whose reference moves: what a controller must track to fly this. One
        held at a constant (the pull-up's beta = phi = 0) the trim can hold by itself."""
        return tuple(s for s, r in self.references.items() if r.moves)

    def with_target(self, signal: str, target: float) -> Maneuver:
        """A copy whose non-trim breakpoints of ``signal`` are replaced by ``target`` (rad)."""
        r = self.references[signal]
        vals = tuple(None if v is None else target for v in r.values)
        refs = dict(self.references)
        refs[signal] = Reference(r.signal, r.times_s, vals, r.offsets, r.interp)
        return Maneuver(self.name, self.description, self.duration_s, self.vt_fps,
                        self.alt_ft, refs, dict(self.criteria), self.source)


class ReferenceSchedule:
    """A maneuver's references bound to a trim: ``at(t)`` gives every tracked value.

    Controllers that preview the reference (MPC, offline LQR blocking) call ``value`` with
    arrays of future times. ``at`` runs every control step, so it is plain Python (bisect on
    lists): numpy's per-call overhead on scalars cost more than the rest of the step.
    """

    def __init__(self, maneuver: Maneuver, trim_x: np.ndarray) -> None:
        self.signals = tuple(maneuver.references)
        self._tables: dict[str, tuple[list[float], list[float], bool]] = {}
        for name, ref in maneuver.references.items():
            t, v = ref.resolve(float(trim_x[state_index(name)]))
            self._tables[name] = (t.tolist(), v.tolist(), ref.interp == "linear")

    def value(self, signal: str, t_s: float | np.ndarray) -> float | np.ndarray:
        """Reference of ``signal`` at time(s) ``t_s``; held before the first breakpoint."""
        t, v, linear = self._tables[signal]
        if linear:
            return np.interp(t_s, t, v)
        i = np.clip(np.searchsorted(t, t_s, side="right") - 1, 0, len(t) - 1)
        return np.asarray(v)[i]

    def _scalar(self, signal: str, t_s: float) -> float:
        t, v, linear = self._tables[signal]
        i = bisect_right(t, t_s) - 1
        if i < 0:
            return v[0]
        if not linear or i == len(t) - 1:
            return v[i]
        t0, t1 = t[i], t[i + 1]
        return v[i] if t1 == t0 else v[i] + (v[i + 1] - v[i]) * (t_s - t0) / (t1 - t0)

    def at(self, t_s: float) -> dict[str, float]:
        return {s: self._scalar(s, t_s) for s in self.signals}

    def breakpoints(self) -> dict[str, dict]:
        """Every reference as resolved: signal -> interp, times (s), values (code units)."""
        return {s: {"interp": "linear" if linear else "step", "times_s": list(t),
                    "values": list(v)} for s, (t, v, linear) in self._tables.items()}
