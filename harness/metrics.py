"""Tracking and run metrics, computed from the log only (plain functions over arrays).

The dissertation reports rise time t_r, settling time t_s and percent overshoot M_p for its
step responses (e.g. chapter 3: t_r = 1.30 s, t_s = 3.00 s, M_p = 8.3 %) without spelling the
definitions out; it worked in MATLAB, so the definitions here are those of MATLAB's
``stepinfo`` and of the textbooks, made precise for a reference that steps more than once.

For one step of the reference, in the window from the step time ``t0`` to the next step
(or the end of the record):

- ``y0`` is the output at ``t0`` (where the response starts from), ``y_final`` the mean
  output over the last 10 % of the window (where it ends up), ``A = y_final - y0`` the
  response's amplitude, ``r_final`` the mean reference over that same last 10 %.
- **rise time** (10-90 %): time between the first crossings of ``y0 + 0.1 A`` and
  ``y0 + 0.9 A`` (linear interpolation between samples). A first-order lag of time constant
  tau gives ln 9 tau = 2.197 tau.
- **settling time** (2 %): from ``t0`` to the last time ``|y - y_final|`` leaves the band
  ``0.02 |A|`` (interpolated); None if the output is outside the band at the window's end.
  First-order lag: ln 50 tau = 3.912 tau.
- **percent overshoot**: ``100 max(0, max over the window of (y - y_final) / A)`` (in the
  direction of the step). Also given against the reference: the same with ``r_final`` in
  place of ``y_final`` (``overshoot_vs_ref_pct``), which shows overshooting a target the
  output never settles on.
- **steady-state error**: ``r_final - y_final``, signed, in the signal's units (rad for
  alpha): the offset the band of the settling time does not see.

Timing needs a response: if the output moved less than 10 % of the reference's step
(``|A| < 0.1 |r_final - r_before|``) or the other way, rise time, settling time and
overshoot are None: the output did not follow, and the steady-state error says by how much.

A "step" is any change of the reference; changes closer together than ``merge_s`` (default
0.2 s) are one transition (a ramp, or a step sampled at the control rate), timed from its
first change. Metrics that cannot be defined (the output did not move, the window is too
short, it never reached 90 %) are None, never NaN, so ``--json`` stays valid JSON.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from aircraft.states import ANGLE_INPUTS, INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

RISE_LOW, RISE_HIGH = 0.1, 0.9
SETTLING_BAND = 0.02
FINAL_FRACTION = 0.1  # share of a step's window averaged for the final value
MERGE_S = 0.2
#: The output must move at least this share of the reference's step, its way, to be timed.
MIN_RESPONSE = 0.1
#: Surface positions beyond a limit by more than this count as violations (code units).
LIMIT_TOL = {name: (np.deg2rad(0.1) if name in ANGLE_INPUTS else 1e-3) for name in INPUT_NAMES}


def _opt(v: float | None) -> float | None:
    """A plain float, or None for anything undefined (NaN, inf, None)."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def _first_crossing(t: np.ndarray, p: np.ndarray, level: float) -> float | None:
    """First time the progress ``p`` reaches ``level`` (interpolated), or None."""
    idx = np.flatnonzero(p >= level)
    if idx.size == 0:
        return None
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    p0, p1 = p[i - 1], p[i]
    frac = (level - p0) / (p1 - p0) if p1 != p0 else 1.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def find_steps(t: np.ndarray, r: np.ndarray, merge_s: float = MERGE_S) -> list[tuple[int, int]]:
    """Transitions of the reference as (first index with the new value, last changed index).

    Changes closer together than ``merge_s`` seconds are merged into one transition.
    """
    r = np.asarray(r, float)
    scale = max(1.0, float(np.nanmax(np.abs(r)))) if r.size and np.isfinite(r).any() else 1.0
    dr = np.abs(np.diff(r))
    changed = np.flatnonzero(np.nan_to_num(dr, nan=0.0) > 1e-9 * scale) + 1
    steps: list[tuple[int, int]] = []
    for i in changed:
        if steps and t[i] - t[steps[-1][1]] <= merge_s:
            steps[-1] = (steps[-1][0], int(i))
        else:
            steps.append((int(i), int(i)))
    return steps


def _one_step(t: np.ndarray, y: np.ndarray, r: np.ndarray, t0: float,
              ref_from: float) -> dict[str, Any]:
    """Metrics of the response in one window (arrays start at the step time ``t0``)."""
    out: dict[str, Any] = {
        "t_step_s": round(float(t0), 9), "ref_from": _opt(ref_from), "ref_to": None,
        "y_start": None,
        "y_final": None, "rise_time_s": None, "settling_time_s": None, "overshoot_pct": None,
        "overshoot_vs_ref_pct": None, "steady_state_error": None, "peak": None,
        "peak_time_s": None,
    }
    ok = np.isfinite(y) & np.isfinite(r)
    t, y, r = t[ok], y[ok], r[ok]
    if t.size < 3:
        return out
    n_final = max(1, int(np.ceil(FINAL_FRACTION * t.size)))
    y0 = float(y[0])
    y_final = float(np.mean(y[-n_final:]))
    r_final = float(np.mean(r[-n_final:]))
    out.update(y_start=y0, y_final=y_final, ref_to=r_final,
               steady_state_error=r_final - y_final)
    amp = y_final - y0
    ref_step = r_final - ref_from
    if not (np.isfinite(ref_step) and amp * ref_step > 0
            and abs(amp) >= MIN_RESPONSE * abs(ref_step)):
        return out  # the output did not follow the step (or went the other way): no timing
    p = (y - y0) / amp  # progress from start (0) to final (1), in the step's direction
    t10 = _first_crossing(t, p, RISE_LOW)
    t90 = _first_crossing(t, p, RISE_HIGH)
    if t10 is not None and t90 is not None:
        out["rise_time_s"] = t90 - t10
    k = int(np.argmax(p))
    out["peak"] = float(y[k])
    out["peak_time_s"] = round(float(t[k] - t0), 9)
    out["overshoot_pct"] = 100.0 * max(0.0, float(p[k]) - 1.0)
    ref_amp = r_final - y0
    if abs(ref_amp) > 1e-12 * max(1.0, abs(y0)):
        out["overshoot_vs_ref_pct"] = 100.0 * max(0.0, float(np.max((y - r_final) / ref_amp)))
    dev = np.abs(y - y_final) - SETTLING_BAND * abs(amp)
    outside = np.flatnonzero(dev > 0)
    if outside.size == 0:
        out["settling_time_s"] = 0.0
    elif outside[-1] == t.size - 1:
        out["settling_time_s"] = None  # still outside the band at the end of the window
    else:
        j = int(outside[-1])
        frac = dev[j] / (dev[j] - dev[j + 1])  # dev goes from > 0 to <= 0 between j, j+1
        out["settling_time_s"] = float(t[j] + frac * (t[j + 1] - t[j]) - t0)
    return out


def step_metrics(
    t: np.ndarray, y: np.ndarray, r: np.ndarray, merge_s: float = MERGE_S
) -> dict[str, Any]:
    """Step-response metrics of output ``y`` tracking reference ``r``, both sampled at ``t`` (s).

    Returns the first step's ``rise_time_s``, ``settling_time_s``, ``overshoot_pct`` and
    ``steady_state_error`` (reference minus output, the signal's units) as the headline, the
    list ``steps`` with the same for every step (plus ``t_step_s``, ``ref_from``, ``ref_to``,
    ``y_start``, ``y_final``, ``peak``, ``peak_time_s`` and ``overshoot_vs_ref_pct``), and
    ``max_abs_error`` / ``rms_error`` of ``r - y`` over the whole record. Definitions: the
    module docstring. With no step at all, the steady-state error is taken over the last 10 %
    of the record and the timing metrics are None.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    r = np.asarray(r, float)
    if not (t.shape == y.shape == r.shape and t.ndim == 1):
        raise ValueError(f"t, y, r must be 1-D arrays of one length; got shapes {t.shape}, "
                         f"{y.shape}, {r.shape}")
    err = r - y
    fin = np.isfinite(err)
    out: dict[str, Any] = {
        "rise_time_s": None, "settling_time_s": None, "overshoot_pct": None,
        "steady_state_error": None, "steps": [],
        "max_abs_error": _opt(np.max(np.abs(err[fin]))) if fin.any() else None,
        "rms_error": _opt(np.sqrt(np.mean(err[fin] ** 2))) if fin.any() else None,
    }
    steps = find_steps(t, r, merge_s)
    for n, (i0, _i1) in enumerate(steps):
        i_end = steps[n + 1][0] if n + 1 < len(steps) else t.size
        s = _one_step(t[i0:i_end], y[i0:i_end], r[i0:i_end], float(t[i0]), float(r[i0 - 1]))
        out["steps"].append(s)
    if out["steps"]:
        first = out["steps"][0]
        for key in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error"):
            out[key] = first[key]
    elif fin.any():
        tail = err[fin][-max(1, int(np.ceil(FINAL_FRACTION * fin.sum()))):]
        out["steady_state_error"] = _opt(np.mean(tail))
    return out


def _zoh(t_src: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of ``v`` (sampled at ``t_src``) at times ``t``; before the first: v[0]."""
    if t_src.size == 0:
        return np.full(t.shape, np.nan)
    i = np.searchsorted(t_src, t + 1e-9, side="right") - 1  # 1 ns: time stamps are exact ns
    return v[np.clip(i, 0, None)]


def limit_violations(plant: dict[str, np.ndarray], tol: dict[str, float] | None = None
                     ) -> dict[str, Any]:
    """Surface positions outside the limits in force by more than ``tol`` (code units).

    A rate-limited actuator that a fault's moving limit overtakes is outside the new limit
    until it catches up: that is counted, which is the point (the log shows the physics).
    Per input: samples ``count``, ``duration_s`` (count x plant step) and ``max_excess``
    (code units: rad, throttle fraction); totals at the top.
    """
    tol = LIMIT_TOL if tol is None else tol
    t = plant["t_s"]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    s, lo, hi = plant["surfaces"], plant["limits_lower"], plant["limits_upper"]
    excess = np.fmax(lo - s, s - hi)  # > 0 outside; NaN-safe: fmax ignores one NaN
    out: dict[str, Any] = {"count": 0, "duration_s": 0.0, "tolerance": dict(tol), "inputs": {}}
    any_bad = np.zeros(t.shape, bool)
    for j, name in enumerate(INPUT_NAMES):
        bad = np.nan_to_num(excess[:, j], nan=0.0) > tol[name]
        any_bad |= bad
        out["inputs"][name] = {
            "count": int(bad.sum()), "duration_s": float(bad.sum() * dt),
            "max_excess": float(max(0.0, np.nanmax(excess[:, j]))) if t.size else 0.0,
        }
    out["count"] = int(any_bad.sum())
    out["duration_s"] = float(any_bad.sum() * dt)
    return out


def _finite(control: dict[str, Any], key: str) -> np.ndarray:
    v = np.asarray(control.get(key, []), float)
    return v[np.isfinite(v)]


def compute_metrics(control: dict[str, Any]) -> dict[str, Any]:
    """Controller step time (wall clock, ms): median, 95th percentile, max; status counts.

    The times are the bridge's (``controller_time_s``: the wall clock around the controller's
    step call), so no controller's own account decides a comparison; ``timed_by`` says
    "bridge", or "controller" for a log written before the bridge timed the steps (its
    ``solve_time_s``). Beside them: the controller's own median (``reported_median_ms``) and
    the estimator's step time (``estimator_time_median_ms``, ``estimator_time_max_ms``).
    """
    st, own, et = (_finite(control, k) for k in
                   ("controller_time_s", "solve_time_s", "estimator_time_s"))
    timed_by = "bridge"
    if not st.size:
        st, timed_by = own, "controller"
    it = _finite(control, "iterations")
    return {
        "control_steps": len(control["status"]),
        "timed_by": timed_by,
        "solve_time_median_ms": _opt(np.median(st) * 1e3) if st.size else None,
        "solve_time_p95_ms": _opt(np.percentile(st, 95) * 1e3) if st.size else None,
        "solve_time_max_ms": _opt(np.max(st) * 1e3) if st.size else None,
        "reported_median_ms": _opt(np.median(own) * 1e3) if own.size else None,
        "estimator_time_median_ms": _opt(np.median(et) * 1e3) if et.size else None,
        "estimator_time_max_ms": _opt(np.max(et) * 1e3) if et.size else None,
        "iterations_median": _opt(np.median(it)) if it.size else None,
        "status": dict(Counter(control["status"])),
    }


def deadline_metrics(run: Any) -> dict[str, Any]:
    """A controller outside the process against its per-step deadline (``viper run
    --deadline-ms``), from the log: ``deadline_ms`` (None: no deadline), ``held_steps`` (the
    control steps that held the last command: /control status "deadline_miss"),
    ``late_answers`` (the deadline_miss events: answers that came late, or never),
    ``never_answered``, ``worst_lateness_ms`` (the latest answer that came)."""
    deadline = (run.metadata.get("run") or {}).get("deadline_ms")
    late = [e for e in run.events if e.get("kind") == "deadline_miss"]
    lateness = [float(e["lateness_s"]) for e in late if e.get("lateness_s") is not None]
    return {"deadline_ms": deadline,
            "held_steps": sum(s == "deadline_miss" for s in run.control.get("status", [])),
            "late_answers": len(late), "never_answered": len(late) - len(lateness),
            "worst_lateness_ms": max(lateness) * 1e3 if lateness else None}


def _final(v: np.ndarray, t: np.ndarray, window_s: float = 0.5) -> float:
    """Mean of ``v`` over the last ``window_s`` of the run (a single sample is too noisy)."""
    return float(np.mean(v[t >= t[-1] - window_s]))


#: Success criteria a maneuver file may state (``[criteria]``), each measured on the truth:
#: name -> (what it measures, is the limit a minimum?, measure(t, x, ref_alpha, signals)).
CRITERIA: dict[str, tuple[str, bool, Any]] = {
    "alpha_max_deg": ("largest alpha, deg", False,
                      lambda t, x, ra, m: np.degrees(x[:, 1].max())),
    "beta_abs_max_deg": ("largest |beta|, deg", False,
                         lambda t, x, ra, m: np.degrees(np.abs(x[:, 2]).max())),
    "settling_time_max_s": ("alpha's first-step settling time (2 %), s", False,
                            lambda t, x, ra, m: (m.get("alpha") or {}).get("settling_time_s")),
    "heading_change_min_deg": ("|psi(end) - psi(0)|, deg", True,
                               lambda t, x, ra, m: abs(np.degrees(_final(x[:, 5], t) - x[0, 5]))),
    "final_alpha_error_max_deg": ("|alpha - reference| at the end, deg", False,
                                  lambda t, x, ra, m: abs(np.degrees(_final(x[:, 1] - ra, t)))),
    "final_phi_abs_max_deg": ("|phi| at the end, deg", False,
                              lambda t, x, ra, m: abs(np.degrees(_final(x[:, 3], t)))),
}


def check_criteria(criteria: dict[str, float], run: Any, signals: dict[str, Any]
                   ) -> dict[str, dict[str, Any]]:
    """Each criterion of a maneuver measured on the run: value, limit, passed.

    ``signals`` is the per-signal part of :func:`run_metrics` (settling times come from it).
    A criterion that cannot be measured (no alpha step to settle) does not pass.
    """
    t, x = run.plant["t_s"], run.plant["x"]
    ref = run.control["ref"].get("alpha")
    ra = x[:, 1] if ref is None else _zoh(run.control["t_s"], np.asarray(ref, float), t)
    out = {}
    for name, limit in criteria.items():
        what, is_min, measure = CRITERIA[name]
        v = _opt(measure(t, x, ra, signals)) if t.size else None  # no record: not measured
        ok = v is not None and (v >= limit if is_min else v <= limit)
        out[name] = {"what": what, "value": v, "limit": limit, "passed": bool(ok)}
    return out


def run_metrics(run: Any, merge_s: float = MERGE_S) -> dict[str, Any]:
    """All metrics of a run read from its log (:class:`harness.log.RunData`).

    One entry per tracked signal (each reference in the /control records that names a state,
    e.g. ``"alpha"``) holding :func:`step_metrics` of the true state against the reference
    held between control steps, at the plant rate; then ``limit_violations``, ``compute``,
    ``events`` (count per kind), ``outcome`` (the log's outcome status) and ``criteria`` (the
    logged maneuver's, :func:`check_criteria`); ``signals`` (the tracked signals' names, the
    keys above that hold step metrics), ``units`` (:func:`units`: the unit of every number,
    by the same keys) and ``log`` (the log's path).
    """
    plant, control = run.plant, run.control
    t = plant["t_s"]
    out: dict[str, Any] = {}
    for name, r_ctrl in control["ref"].items():
        if name not in STATE_NAMES:
            out[name] = {"rise_time_s": None, "settling_time_s": None, "overshoot_pct": None,
                         "steady_state_error": None, "steps": [],
                         "note": f"{name!r} is not a state in the log; not measured"}
            continue
        y = plant["x"][:, STATE_NAMES.index(name)]
        r = _zoh(control["t_s"], np.asarray(r_ctrl, float), t)
        out[name] = step_metrics(t, y, r, merge_s)
    out["limit_violations"] = limit_violations(plant)
    out["compute"] = compute_metrics(control)
    out["deadline"] = deadline_metrics(run)
    out["events"] = dict(Counter(e.get("kind", "?") for e in run.events))
    out["outcome"] = run.metadata.get("outcome", {}).get("status")
    out["criteria"] = _maneuver_criteria(run, out)
    out["signals"] = list(control["ref"])
    out["units"] = units(out["signals"], out["criteria"])
    out["log"] = run.path
    return out


#: Per-signal (and per-step) values in the signal's own unit, the code's (rad, ft/s, ft).
SIGNAL_VALUE_KEYS = ("steady_state_error", "ref_from", "ref_to", "y_start", "y_final", "peak",
                     "max_abs_error", "rms_error")
_SUFFIX_UNITS = {"_s": "s", "_ms": "ms", "_pct": "%", "_deg": "deg"}


def _unit_of_name(key: str) -> str:
    """The unit a key's name carries (``rise_time_s`` -> "s"), or ""."""
    for suffix, unit in _SUFFIX_UNITS.items():
        if key.endswith(suffix):
            return unit
    return ""


def signal_unit(name: str) -> str:
    """The code's unit of a tracked signal ("rad" for alpha, "ft/s" for vt)."""
    return STATE_UNITS.get(name, "")


def units(signals: list[str], criteria: dict[str, Any]) -> dict[str, Any]:
    """The unit of every number :func:`run_metrics` gives, by the same keys: ``units[signal]``
    covers the signal's metrics and each of its ``steps``; ``units["criteria"][name]`` the
    criterion's value and limit. Signal values are in the code's units (rad, ft/s, ft);
    times in s, overshoots in %, compute in ms; "" for counts."""
    step_keys = ("t_step_s", "rise_time_s", "settling_time_s", "peak_time_s", "overshoot_pct",
                 "overshoot_vs_ref_pct")
    surf = {n: ("fraction 0..1" if INPUT_UNITS[n] == "1" else INPUT_UNITS[n])
            for n in INPUT_NAMES}
    return {
        **{s: {**{k: _unit_of_name(k) for k in step_keys},
               **dict.fromkeys(SIGNAL_VALUE_KEYS, signal_unit(s))} for s in signals},
        "limit_violations": {"count": "samples", "duration_s": "s", "tolerance": surf,
                             "inputs": {"count": "samples", "duration_s": "s",
                                        "max_excess": surf}},
        "compute": {k: ("ms" if k.endswith("_ms") else "") for k in (
            "solve_time_median_ms", "solve_time_p95_ms", "solve_time_max_ms",
            "reported_median_ms", "estimator_time_median_ms", "estimator_time_max_ms",
            "iterations_median", "control_steps")},
        "criteria": {c: _unit_of_name(c) for c in criteria},
        "deadline": {"deadline_ms": "ms", "held_steps": "control steps", "late_answers": "",
                     "never_answered": "", "worst_lateness_ms": "ms"},
    }


def tracked_signals(m: dict[str, Any]) -> list[str]:
    """The signals of a :func:`run_metrics` result (its ``signals``; for one made before that
    key existed, the entries holding step metrics)."""
    if "signals" in m:
        return list(m["signals"])
    return [k for k, v in m.items() if isinstance(v, dict) and "rise_time_s" in v]


def _maneuver_criteria(run: Any, signals: dict[str, Any]) -> dict[str, Any]:
    """The success criteria the log records (its "maneuver" metadata: the maneuver as flown,
    not its file, which may have changed since) checked on the run; {} if it states none, or
    the log predates that record. A criterion this version does not know is reported, not
    passed."""
    criteria = run.metadata.get("maneuver", {}).get("criteria", {}) or {}
    known = {k: float(v) for k, v in criteria.items() if k in CRITERIA}
    out = check_criteria(known, run, signals)
    for k in criteria.keys() - known.keys():
        out[k] = {"what": "unknown to this version of viper", "value": None,
                  "limit": criteria[k], "passed": False}
    return out
