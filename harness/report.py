"""Metrics as people read them: one table with a column per run, units beside every number.

``viper metrics A.mcap B.mcap ...`` prints :func:`table` of the runs; ``viper run`` prints it
for its one run as its summary, then :func:`verdict`. Runs are labelled by controller, fault
and seed from each log's metadata (:func:`labels`, also the legend of ``viper plot``), and an
aborted or recovered run says so (:func:`outcome_text`). Values are shown in the user-facing
units (degrees for angles, :func:`aircraft.states.to_display`); the JSON of ``viper metrics
--json`` keeps the code's units and names them in its ``units`` map.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from aircraft.states import STATE_NAMES, display_unit, to_display
from harness.metrics import CRITERIA, tracked_signals


# ----------------------------------------------------------------------------- run identity
def outcome(run: Any) -> tuple[str, str]:
    """(status, one-line description) of a run from its log: status is "ok", "aborted",
    "recovered" or "unknown"; the description says when and why a run ended early."""
    o = run.metadata.get("outcome") or {}
    status = str(o.get("status", "unknown")) if isinstance(o, dict) else "unknown"
    t = run.plant.get("t_s")
    t_end = float(t[-1]) if t is not None and len(t) else 0.0
    reason = str(o.get("reason", "")) if isinstance(o, dict) else ""
    if status == "ok":
        return status, f"ok (completed, {t_end:g} s)"
    if status == "aborted":
        return status, f"ABORTED at t = {t_end:.2f} s: {reason}"
    if status == "recovered":
        orig = o.get("original_outcome")
        was = (f"the source's outcome: {orig.get('status', '?')}" if isinstance(orig, dict)
               else "a killed run")
        return status, f"RECOVERED ({was}), records up to t = {t_end:.2f} s"
    return "unknown", f"unknown (the log records no outcome), records up to t = {t_end:.2f} s"


def _meta(run: Any) -> dict[str, Any]:
    m = run.metadata.get("run") or {}
    return m if isinstance(m, dict) else {}


def labels(runs: list[Any]) -> list[str]:
    """A short, distinct label per run: its controller, its fault if any, its seed if the runs'
    seeds differ, then the log's name if that is still not enough; aborted and recovered runs
    are marked."""
    metas = [_meta(r) for r in runs]
    seeds = {str(m.get("seed")) for m in metas}
    out = []
    for r, m in zip(runs, metas, strict=True):
        parts = [str(m.get("controller") or Path(r.path).stem or "?")]
        if m.get("fault"):
            parts.append(Path(str(m["fault"])).stem)
        if len(seeds) > 1 and m.get("seed") is not None:
            parts.append(f"seed {m['seed']}")
        out.append(", ".join(parts))
    if len(set(out)) < len(out):
        out = [f"{lab} ({Path(r.path).stem})" for lab, r in zip(out, runs, strict=True)]
    for i, r in enumerate(runs):
        status = outcome(r)[0]
        if status in ("aborted", "recovered", "unknown"):
            out[i] += f" [{status.upper()}]"
    return out


# ----------------------------------------------------------------------------- formatting
def _num(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None or not isinstance(v, int | float) or v != v:
        return "-"
    return f"{v:.{digits}f} {unit}".rstrip()


def _sig(name: str, v: Any, digits: int = 3) -> str:
    """A value of signal ``name`` (code units) in display units, with the unit."""
    if v is None or not isinstance(v, int | float) or v != v:
        return "-"
    shown = to_display(name, v) if name in STATE_NAMES else v
    return _num(shown, display_unit(name), digits)


def _step_cells(name: str, s: dict[str, Any] | None) -> dict[str, str]:
    if s is None:
        return {"at": "no such step"}
    at = (f"{s['t_step_s']:.2f} s: {_sig(name, s.get('ref_from'), 1)} -> "
          f"{_sig(name, s.get('ref_to'), 1)}")
    followed = s.get("overshoot_pct") is not None
    settle = (_num(s.get("settling_time_s"), "s") if s.get("settling_time_s") is not None
              else "not settled" if followed else "-")
    return {
        "at": at,
        "rise 10-90 %": _num(s.get("rise_time_s"), "s") if followed else "did not follow",
        "settling 2 %": settle,
        "overshoot": _num(s.get("overshoot_pct"), "%", 1),
        "steady-state error": _sig(name, s.get("steady_state_error")),
    }


def _clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _nth(items: list[Any], k: int) -> Any:
    return items[k] if k < len(items) else None


def _criterion_cell(name: str, r: dict[str, Any] | None) -> str:
    if r is None:
        return ""
    unit = "deg" if name.endswith("_deg") else "s" if name.endswith("_s") else ""
    is_min = CRITERIA[name][1] if name in CRITERIA else False
    limit = r.get("limit")
    lim = f"{limit:g}" if isinstance(limit, int | float) else str(limit)
    value = "not measured" if r.get("value") is None else _num(r["value"], unit, 2)
    return f"{value} {'>=' if is_min else '<='} {lim}: {'passed' if r.get('passed') else 'FAILED'}"


def _violations_cell(lv: dict[str, Any] | None) -> str:
    if not lv:
        return "-"
    if not lv.get("count"):
        return "none"
    worst = [f"{n} {_sig(n, v['max_excess'], 2)}" for n, v in lv.get("inputs", {}).items()
             if v.get("count")]
    return (f"{lv['count']} samples, {lv['duration_s']:.2f} s (beyond by at most: "
            f"{', '.join(worst)})")


def _time_cell(median: Any, peak: Any) -> str:
    if median is None:
        return "-"
    return f"median {_num(median, 'ms')}, max {_num(peak, 'ms')}"


def table(runs: list[Any], metrics: list[dict[str, Any]]) -> str:
    """The metrics of ``runs`` (their :class:`harness.log.RunData`) as one text table, a
    column per run: what was flown and how it ended, every step of every tracked signal (rise,
    settling, overshoot, steady-state error), the criteria, limit violations, compute."""
    rows: list[tuple[str, list[str] | None]] = []

    def row(label: str, cells: list[str]) -> None:
        rows.append((label, cells))

    metas = [_meta(r) for r in runs]
    if len(runs) > 1:
        row("", labels(runs))
    row("log", [r.path for r in runs])
    row("maneuver", [str(m.get("maneuver", "?")) for m in metas])
    row("controller on plant", [f"{m.get('controller', '?')} on {m.get('plant', '?')}"
                                for m in metas])
    row("fault", [str(m["fault"]) if m.get("fault") else "none" for m in metas])
    row("seed, sensors", [f"{m.get('seed', '?')}, {m.get('sensors', '?')}" for m in metas])
    row("outcome", [_clip(outcome(r)[1], 60 if len(runs) > 1 else 200) for r in runs])

    signals: list[str] = []
    for m in metrics:
        signals += [s for s in tracked_signals(m) if s not in signals]
    for name in signals:
        per_run = [m.get(name) or {} for m in metrics]
        n_steps = max(len(p.get("steps", [])) for p in per_run)
        if n_steps == 0:
            rows.append((f"{name} (no step)", None))
            row("  steady-state error", [_sig(name, p.get("steady_state_error"))
                                         for p in per_run])
            row("  max |error|", [_sig(name, p.get("max_abs_error")) for p in per_run])
            continue
        for k in range(n_steps):
            rows.append((f"{name} step {k + 1}", None))
            cells = [_step_cells(name, _nth(p.get("steps") or [], k)) for p in per_run]
            for key in ("at", "rise 10-90 %", "settling 2 %", "overshoot",
                        "steady-state error"):
                row(f"  {key}", [c.get(key, "") for c in cells])

    criteria: list[str] = []
    for m in metrics:
        criteria += [c for c in m.get("criteria", {}) if c not in criteria]
    if criteria:
        rows.append(("criteria", None))
        for c in criteria:
            row(f"  {c}", [_criterion_cell(c, m.get("criteria", {}).get(c)) for m in metrics])
    row("limit violations", [_violations_cell(m.get("limit_violations")) for m in metrics])
    comp = [m.get("compute") or {} for m in metrics]
    timed_by = {c.get("timed_by", "bridge") for c in comp
                if c.get("solve_time_median_ms") is not None} or {"bridge"}
    row(f"controller step time ({'/'.join(sorted(timed_by))})",
        [_time_cell(c.get("solve_time_median_ms"), c.get("solve_time_max_ms")) for c in comp])
    if any(c.get("estimator_time_median_ms") is not None for c in comp):
        row("estimator step time", [_time_cell(c.get("estimator_time_median_ms"),
                                               c.get("estimator_time_max_ms")) for c in comp])
    dl = [m.get("deadline") or {} for m in metrics]
    if any(d.get("deadline_ms") is not None for d in dl):
        row("deadline", [_deadline_cell(d) for d in dl])
    row("control steps, status", [
        f"{c.get('control_steps', 0)}: " + (", ".join(f"{k} {v}" for k, v in
                                                      (c.get("status") or {}).items()) or "-")
        for c in comp])
    return _render(rows)


def _deadline_cell(d: dict[str, Any]) -> str:
    if d.get("deadline_ms") is None:
        return "-"
    text = f"{d['deadline_ms']:g} ms: {d.get('held_steps', 0)} steps held the last command"
    if d.get("worst_lateness_ms") is not None:
        text += f", worst answer {d['worst_lateness_ms']:.2f} ms late"
    if d.get("never_answered"):
        text += f", {d['never_answered']} never answered"
    return text


def _render(rows: list[tuple[str, list[str] | None]]) -> str:
    w0 = max(len(label) for label, _ in rows)
    n = max((len(c) for _, c in rows if c is not None), default=0)
    widths = [max((len(c[j]) for _, c in rows if c is not None), default=0) for j in range(n)]
    lines = []
    for label, cells in rows:
        if cells is None:
            lines.append(label)
            continue
        text = "  ".join(f"{c:{w}}" for c, w in zip(cells, widths, strict=True))
        lines.append(f"{label:{w0}}  {text}".rstrip())
    return "\n".join(lines)


def failed_criteria(m: dict[str, Any]) -> list[str]:
    """Names of the criteria a run failed (one it could not measure fails)."""
    return [c for c, r in (m.get("criteria") or {}).items() if not r.get("passed")]


def verdict(run: Any, m: dict[str, Any]) -> str:
    """One line: how the run ended and whether its maneuver's criteria passed."""
    status, text = outcome(run)
    crit = m.get("criteria") or {}
    failed = failed_criteria(m)
    if not crit:
        judged = "the maneuver states no criteria"
    elif failed:
        judged = f"criteria FAILED: {', '.join(failed)} ({len(crit) - len(failed)} of " \
                 f"{len(crit)} passed)"
    else:
        judged = f"all {len(crit)} criteria passed"
    dl = m.get("deadline") or {}
    if dl.get("held_steps"):
        judged += (f"; {dl['held_steps']} control steps missed the {dl['deadline_ms']:g} ms "
                   "deadline")
    return f"verdict: {text if status != 'ok' else 'completed'}; {judged}"


# ----------------------------------------------------------------------- ratios to a bound
#: The step metrics a ``viper bound`` JSON bounds (its keys, in s).
BOUND_KEYS = ("rise_time_s", "settling_time_s")


def load_bound(path: Path) -> dict[str, Any]:
    """A ``viper bound`` result (:mod:`harness.studies.bound`); ``ValueError`` naming the path
    and what is allowed for anything else."""
    import json

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        why = getattr(e, "strerror", None) or type(e).__name__
        raise ValueError(f"--bound {str(path)!r} cannot be read ({why}); allowed: the JSON "
                         "`viper bound` writes") from None
    if not isinstance(data, dict) or "maneuver" not in data or "final_time_s" not in data:
        raise ValueError(f"--bound {str(path)!r} is not a `viper bound` result; allowed: the "
                         "JSON `viper bound` writes")
    return data


def ratios_to_bound(metrics: dict[str, Any], bound: dict[str, Any]) -> dict[str, Any]:
    """Each alpha step metric of ``metrics`` (:func:`harness.metrics.run_metrics`) that the
    pull-up ``bound`` also has, as ``{"alpha": {key: {"run": s, "bound": s, "ratio": x}}}``
    (ratio None where the run has no value: never settled); ``"warning"`` when the run steps
    alpha to another target than the bound's. Empty for a Herbst bound (no step metric)."""
    sig = metrics.get("alpha")
    out: dict[str, Any] = {}
    if bound.get("maneuver") != "pullup" or not isinstance(sig, dict):
        return out
    for k in BOUND_KEYS:
        v, b = sig.get(k), bound.get(k)
        if b is not None:
            out.setdefault("alpha", {})[k] = {"run": v, "bound": b,
                                              "ratio": None if v is None else v / b}
    steps = sig.get("steps") or []
    target = bound.get("conditions", {}).get("target_deg")
    ref_to = steps[0].get("ref_to") if steps else None
    if target is not None and ref_to is not None:
        ref_deg = float(to_display("alpha", ref_to))
        if abs(ref_deg - target) > 0.1:
            out["warning"] = (f"the run steps alpha to {ref_deg:.1f} deg, the bound is for "
                              f"{target:g} deg")
    return out


def bound_text(label: str, ratios: dict[str, Any]) -> str:
    """:func:`ratios_to_bound`'s result as lines under ``viper metrics``'s table."""
    def num(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    lines = [f"{label}: alpha {k} {num(v['run'], '.3f')} s = {num(v['ratio'], '.2f')} x the "
             f"bound ({v['bound']:.3f} s)" for k, v in ratios.get("alpha", {}).items()]
    if "warning" in ratios:
        lines.append(f"{label}: bound warning: {ratios['warning']}")
    return "\n".join(lines) or f"{label}: no metric of this run has a bound in that file"
