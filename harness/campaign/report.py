"""A campaign's report, from its rows alone: pass rates, percentiles, the worst runs, plots.

``viper campaign report DIR`` (and the end of ``viper campaign SPEC``) prints:

- the counts: runs ok, aborted, failed (could not be flown), and how many passed every
  criterion;
- per criterion of the maneuvers, its pass rate over the finished runs;
- per tracked signal that steps, the 5th, 50th and 95th percentile and the worst of its first
  step's rise time, settling time and overshoot (and the compute time per control step);
- per value of a categorical varied parameter (the controllers of a grid, say): its runs,
  pass rate per criterion and median timing, side by side;
- the worst runs: the finished runs farthest beyond a criterion's limit (relative to it),
  with their varied parameters and logs; then every failed run with its reason.

It writes ``DIR/report/summary.json`` (the same as data), ``distributions.png`` (a histogram
per metric, the criteria's limits marked) and ``metrics_vs_<param>.png`` (each metric against
each varied parameter, passed runs apart from the others).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from aircraft.states import STATE_NAMES, display_unit, to_display
from harness.campaign import results

TIMING = (("rise_time_s", "rise time (10-90 %)", "s"), ("settling_time_s", "settling (2 %)", "s"),
          ("overshoot_pct", "overshoot", "%"))
PERCENTILES = (5, 50, 95)
N_WORST = 5
MAX_GROUPS = 12  # a categorical parameter with at most this many values gets a breakdown


def _values(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    v = [r.get(key) for r in rows]
    return np.array([x for x in v if isinstance(x, int | float) and math.isfinite(x)], float)


def _stats(v: np.ndarray) -> dict[str, Any]:
    if not v.size:
        return {"n": 0}
    return {"n": int(v.size), **{f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES},
            "max": float(v.max())}


def signals(rows: list[dict[str, Any]]) -> list[str]:
    """Tracked signals whose first step was timed in at least one run."""
    names = {k.split(".")[0] for r in rows for k in r if k.endswith(".rise_time_s")}
    return [s for s in STATE_NAMES if s in names
            and _values(rows, f"{s}.rise_time_s").size]


def criteria(rows: list[dict[str, Any]]) -> list[str]:
    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(k.split(".")[1] for k in r
                                   if k.startswith("criterion.") and k.endswith(".passed")))
    return list(names)


def params(rows: list[dict[str, Any]]) -> list[str]:
    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(k[len("param."):] for k in r if k.startswith("param.")))
    return list(names)


def margin(row: dict[str, Any], name: str) -> float:
    """How far beyond its limit a run's criterion is, relative to the limit (> 0: failed);
    inf when it could not be measured."""
    from harness.metrics import CRITERIA

    v, lim = row.get(f"criterion.{name}.value"), row.get(f"criterion.{name}.limit")
    if v is None or lim is None or not math.isfinite(v):
        return math.inf
    is_min = CRITERIA.get(name, ("", False))[1]
    return ((lim - v) if is_min else (v - lim)) / max(abs(lim), 1e-9)


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The report as data (the module docstring)."""
    finished = [r for r in rows if r.get("status") in results.DONE]
    counts = {s: sum(r.get("status") == s for r in rows) for s in ("ok", "aborted", "failed")}
    counts.update(runs=len(rows), passed=sum(bool(r.get("passed")) for r in finished))
    crit = {}
    for c in criteria(finished):
        have = [r for r in finished if f"criterion.{c}.passed" in r
                and r[f"criterion.{c}.passed"] is not None]
        ok = sum(bool(r[f"criterion.{c}.passed"]) for r in have)
        lim = next((r.get(f"criterion.{c}.limit") for r in have), None)
        crit[c] = {"passed": ok, "of": len(have), "rate": ok / len(have) if have else None,
                   "limit": lim, **_stats(_values(have, f"criterion.{c}.value"))}
    sig = {}
    for s in signals(finished):
        sig[s] = {k: _stats(_values(finished, f"{s}.{k}")) for k, _, _ in TIMING}
        sse = _values(finished, f"{s}.steady_state_error")
        sig[s]["steady_state_error"] = _stats(np.abs(to_display(s, sse)) if sse.size else sse)
        sig[s]["steady_state_error"]["unit"] = display_unit(s)
    compute = _stats(_values(finished, "compute.median_ms"))
    compute_p99 = _stats(_values(finished, "compute.p99_ms"))
    names = criteria(finished)

    def worst_key(r: dict[str, Any]) -> float:
        return max((margin(r, c) for c in names), default=-math.inf)

    groups = {}
    for p in params(finished):
        values = [r.get(f"param.{p}") for r in finished]
        kinds = {str(v) for v in values}
        if all(isinstance(v, str | bool) for v in values) and 1 < len(kinds) <= MAX_GROUPS:
            groups[p] = {k: _group([r for r, v in zip(finished, values, strict=True)
                                    if str(v) == k]) for k in sorted(kinds)}
    worst = sorted((r for r in finished if not r.get("passed")), key=worst_key, reverse=True)
    worst += sorted((r for r in finished if r.get("passed")), key=worst_key, reverse=True)
    return {
        "counts": counts, "criteria": crit, "signals": sig, "by": groups,
        "compute_median_ms": compute, "compute_p99_ms": compute_p99,
        "varied": params(rows),
        "worst": [_brief(r, names) for r in worst[:N_WORST]],
        "failed": [_brief(r, []) for r in rows if r.get("status") == "failed"],
    }


def _group(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One value of a categorical parameter (a controller, say): its runs, pass rates and
    median timing."""
    out: dict[str, Any] = {"runs": len(rows), "passed": sum(bool(r.get("passed")) for r in rows),
                           "criteria": {}, "median": {}}
    for c in criteria(rows):
        have = [r[f"criterion.{c}.passed"] for r in rows
                if r.get(f"criterion.{c}.passed") is not None]
        out["criteria"][c] = sum(map(bool, have)) / len(have) if have else None
    for sgn in signals(rows):
        for k, _, _ in TIMING:
            v = _values(rows, f"{sgn}.{k}")
            out["median"][f"{sgn}.{k}"] = float(np.median(v)) if v.size else None
    return out


def _brief(r: dict[str, Any], names: list[str]) -> dict[str, Any]:
    bad = {c: {"value": r.get(f"criterion.{c}.value"), "limit": r.get(f"criterion.{c}.limit")}
           for c in names if r.get(f"criterion.{c}.passed") is False}
    return {"run_id": r.get("run_id"), "index": r.get("index"), "status": r.get("status"),
            "reason": r.get("reason"), "passed": bool(r.get("passed")),
            "params": {k[len("param."):]: v for k, v in r.items() if k.startswith("param.")},
            "failed_criteria": bad, "log": r.get("log")}


def _f(v: Any, fmt: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def print_summary(s: dict[str, Any], title: str = "") -> None:
    c = s["counts"]
    fin = c["ok"] + c["aborted"]
    print(f"{title}{c['runs']} runs: {c['ok']} ok, {c['aborted']} aborted, {c['failed']} failed "
          f"(could not be flown); {c['passed']} of {fin} finished passed every criterion")
    if s["criteria"]:
        print("criteria (pass rate over the finished runs; value p50 / p95 / worst):")
        for name, r in s["criteria"].items():
            rate = "-" if r["rate"] is None else f"{100 * r['rate']:.0f} %"
            print(f"  {name:26} {r['passed']:4d}/{r['of']:<4d} {rate:>6}   limit "
                  f"{_f(r['limit'])}; {_f(r.get('p50'))} / {_f(r.get('p95'))} / "
                  f"{_f(r.get('max'))}")
    for sig, m in s["signals"].items():
        print(f"{sig}, first step (n, p5 / p50 / p95 / worst):")
        for k, label, unit in TIMING:
            st = m[k]
            print(f"  {label:22} {st['n']:4d}  {_f(st.get('p5'))} / {_f(st.get('p50'))} / "
                  f"{_f(st.get('p95'))} / {_f(st.get('max'))} {unit}")
        st = m["steady_state_error"]
        print(f"  {'|steady-state error|':22} {st['n']:4d}  {_f(st.get('p5'))} / "
              f"{_f(st.get('p50'))} / {_f(st.get('p95'))} / {_f(st.get('max'))} {st['unit']}")
    for p, groups in s["by"].items():
        print(f"by {p}:")
        for value, g in groups.items():
            rates = ", ".join(f"{c} {_pct(r)}" for c, r in g["criteria"].items())
            med = ", ".join(f"{k.split('.')[0]} {_ABBR[k.split('.')[1]]} {_f(v)}"
                            for k, v in g["median"].items())
            print(f"  {value:12} {g['runs']:4d} runs, {g['passed']} passed every criterion"
                  f"{'; ' + rates if rates else ''}{'; medians: ' + med if med else ''}")
    cm, cp = s["compute_median_ms"], s["compute_p99_ms"]
    if cm["n"]:
        print(f"compute per control step (bridge-timed): median of runs' medians "
              f"{_f(cm['p50'])} ms (worst {_f(cm['max'])}); runs' p99 worst {_f(cp.get('max'))} "
              "ms")
    if s["worst"]:
        print("worst runs (farthest beyond, or nearest to, a criterion's limit):")
        for w in s["worst"]:
            bad = ", ".join(f"{k} {_f(v['value'])} (limit {_f(v['limit'])})"
                            for k, v in w["failed_criteria"].items())
            verdict = "passed" if w["passed"] else (bad or w["status"])
            if w["status"] == "aborted":
                verdict = f"aborted: {w['reason']}"
            print(f"  #{w['index']} {w['run_id']} {_params(w['params'])}: {verdict}  {w['log']}")
    for w in s["failed"]:
        print(f"  FAILED #{w['index']} {w['run_id']} {_params(w['params'])}: {w['reason']}")


_ABBR = {"rise_time_s": "tr s", "settling_time_s": "ts s", "overshoot_pct": "OS %"}


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.0f} %"


def _params(p: dict[str, Any]) -> str:
    return "(" + ", ".join(f"{k}={_f(v, '.6g') if isinstance(v, float) else v}"
                           for k, v in p.items()) + ")" if p else "(base)"


# ------------------------------------------------------------------------------------ plots
def _metrics(rows: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """(column, label) of everything worth a histogram: timing per signal, criteria, compute."""
    out = [(f"{s}.{k}", f"{s} {label} ({unit})") for s in signals(rows) for k, label, unit in
           TIMING]
    out += [(f"criterion.{c}.value", c) for c in criteria(rows)]
    out.append(("compute.median_ms", "compute per step, median (ms)"))
    return [(k, lab) for k, lab in out if _values(rows, k).size]


def plots(rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    """distributions.png and metrics_vs_<param>.png (the module docstring)."""
    from harness.plots import pyplot, save_figure

    finished = [r for r in rows if r.get("status") in results.DONE]
    metrics = _metrics(finished)
    if not metrics:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    from matplotlib.ticker import MaxNLocator

    paths = []
    n = len(metrics)
    cols = min(3, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4.2 * cols,
                                                                   3.0 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for ax, (key, label) in zip(axes.flat, metrics, strict=False):
        v = _values(finished, key)
        ax.hist(v, bins=min(30, max(5, v.size // 3)), color="C0", alpha=0.8)
        if key.startswith("criterion."):
            lim = next((r.get(key.replace(".value", ".limit")) for r in finished), None)
            if lim is not None:
                ax.axvline(lim, color="r", ls="--", lw=1, label=f"limit {lim:g}")
                ax.legend(fontsize=7)
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel("runs")
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    paths.append(save_figure(fig, folder / "distributions.png",
                             f"{len(finished)} finished runs: distributions"))
    for p in params(rows):
        paths.append(_against(plt, save_figure, finished, metrics, p, folder))
    return paths


def _against(plt, save_figure, rows, metrics, param: str, folder: Path) -> Path:
    raw = [r.get(f"param.{param}") for r in rows]
    numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in raw
                  if x is not None)
    if numeric:
        x = np.array([np.nan if v is None else float(v) for v in raw])
        ticks = None
    else:
        cats = sorted({str(v) for v in raw})
        jitter = np.random.default_rng(0).uniform(-0.15, 0.15, len(raw))
        x = np.array([cats.index(str(v)) for v in raw], float) + jitter
        ticks = cats
    ok = np.array([bool(r.get("passed")) for r in rows])
    n = len(metrics)
    cols = min(3, n)
    nrows = (n + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.0 * nrows), squeeze=False)
    for ax, (key, label) in zip(axes.flat, metrics, strict=False):
        y = np.array([np.nan if not isinstance(r.get(key), int | float) else r[key]
                      for r in rows], float)
        ax.plot(x[ok], y[ok], "o", ms=4, color="C2", label="passed")
        ax.plot(x[~ok], y[~ok], "x", ms=5, color="C3", label="not passed")
        ax.set_ylabel(label, fontsize=8)
        ax.set_xlabel(param, fontsize=8)
        if ticks is not None:
            ax.set_xticks(range(len(ticks)), ticks, fontsize=7, rotation=20)
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in param)
    return save_figure(fig, folder / f"metrics_vs_{safe}.png", f"metrics against {param}")


def campaign_rows(out: Path) -> tuple[list[dict[str, Any]], int, int]:
    """The rows of the campaign as last planned in ``out`` (its ``campaign.json``), in its
    order; how many of its runs have no row yet; how many rows on disk belong to no run of it
    (an earlier plan: another spec, older code). Without a plan: every row."""
    every = results.rows(out)
    plan = results.manifest(out)
    if plan is None:
        return every, 0, 0
    by_id = {r["run_id"]: r for r in every}
    ids = list(dict.fromkeys(plan["runs"]))
    rows = [by_id[i] for i in ids if i in by_id]
    return rows, len(ids) - len(rows), len(by_id.keys() - set(ids))


def report(out: Path, draw: bool = True, title: str = "") -> dict[str, Any]:
    """Read ``out``'s rows, print the summary, write ``out/report/`` (summary.json, plots)."""
    out = Path(out)
    if not out.is_dir():
        raise ValueError(f"campaign folder {str(out)!r} does not exist")
    rows, missing, stale = campaign_rows(out)
    if not rows:
        raise ValueError(f"campaign folder {str(out)!r} has no results (no "
                         f"{results.folder(out).name}/*.parquet of its runs)")
    s = summarise(rows)
    s["counts"].update(not_flown_yet=missing, rows_of_other_plans=stale)
    print_summary(s, title)
    if missing:
        print(f"{missing} of the campaign's runs have no row yet: run the campaign again to fly "
              "them")
    if stale:
        print(f"({stale} rows in {results.folder(out)} belong to an earlier plan, e.g. older "
              "code, and are left out)")
    folder = out / "report"
    folder.mkdir(exist_ok=True)
    (folder / "summary.json").write_text(json.dumps(s, indent=2, default=str))
    written = [folder / "summary.json"]
    if draw:
        written += plots(rows, folder)
    print(f"wrote {', '.join(str(p) for p in written)}")
    return s
