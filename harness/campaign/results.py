"""A campaign's results: one row per run, one Parquet file per finished run.

``<out>/results/<run id>.parquet`` holds one row, written to a temporary name and renamed
into place, so a killed driver never leaves a torn row and every finished run survives it.
:func:`read` gathers them into one table (columns of all rows; a column a run lacks is null).

Columns (a dot separates a group from its member):

- identity and outcome: ``run_id``, ``index`` (position in the campaign), ``campaign``,
  ``repeat``, ``status`` ("ok": flown to the end; "aborted": the run stopped early, e.g. the
  plant diverged, its log says why; "failed": it could not be flown: it raised, or its worker
  died, twice), ``reason``, ``attempts``, ``retried_after`` (why an earlier attempt did not
  finish, "" if none), ``passed`` (flown to the end and every criterion
  passed), ``log`` (the MCAP log, relative to ``<out>``), ``worker``, ``finished_utc``;
- the run: ``config`` (its RunConfig as JSON), ``param.<name>`` for each varied parameter;
- per tracked signal (``alpha``, ``beta``, ...), its first step as :mod:`harness.metrics`
  measures it: ``<signal>.rise_time_s``, ``.settling_time_s``, ``.overshoot_pct``,
  ``.steady_state_error`` (the signal's code units: rad for angles), ``.max_abs_error``,
  ``.rms_error``;
- ``criterion.<name>.value``, ``.limit``, ``.passed`` (the maneuver's criteria as the log
  recorded them); ``violations.count``, ``violations.duration_s`` (surfaces beyond the limits
  in force);
- compute, timed by the bridge: ``compute.median_ms``, ``.p95_ms``, ``.p99_ms``, ``.max_ms``
  per control step, ``estimator.median_ms``; ``plant_steps``, ``control_steps``, ``wall_s``;
- ``timing.run_s`` (the worker's wall time in ``harness.bridge.run``: design, trim, flight,
  log; ``timing.run_cpu_s`` the same in its CPU time) and ``timing.worker_s`` (with the
  campaign's work around it: measuring, the row);
- ``events`` (count per kind) and ``metrics`` (all of :func:`harness.metrics.run_metrics`),
  as JSON text.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

#: Per tracked signal, the first step's metrics kept as columns.
SIGNAL_KEYS = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error",
               "max_abs_error", "rms_error")
DONE = ("ok", "aborted")  # a run with one of these is finished: a rerun skips it


def _num(v: Any) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def measure(data: Any, plant_steps: int, control_steps: int, wall_s: float) -> dict[str, Any]:
    """The outcome and metrics columns of a run, from its log (:class:`harness.log.RunData`)."""
    from harness.metrics import run_metrics

    m = run_metrics(data)
    outcome = data.metadata.get("outcome", {})
    row: dict[str, Any] = {"status": str(m["outcome"] or "unknown"),
                           "reason": str(outcome.get("reason", "")),
                           "plant_steps": int(plant_steps), "control_steps": int(control_steps),
                           "wall_s": float(wall_s)}
    for name, v in m.items():
        if isinstance(v, dict) and "rise_time_s" in v:
            for k in SIGNAL_KEYS:
                row[f"{name}.{k}"] = _num(v.get(k))
    lv, c = m["limit_violations"], m["compute"]
    row["violations.count"] = int(lv["count"])
    row["violations.duration_s"] = float(lv["duration_s"])
    st = np.asarray(data.control.get("controller_time_s", []), float)
    st = st[np.isfinite(st)]
    row["compute.median_ms"] = _num(c["solve_time_median_ms"])
    row["compute.p95_ms"] = _num(c["solve_time_p95_ms"])
    row["compute.p99_ms"] = _num(np.percentile(st, 99) * 1e3) if st.size else None
    row["compute.max_ms"] = _num(c["solve_time_max_ms"])
    row["estimator.median_ms"] = _num(c["estimator_time_median_ms"])
    passed = row["status"] == "ok"
    for name, r in m["criteria"].items():
        row[f"criterion.{name}.value"] = _num(r["value"])
        row[f"criterion.{name}.limit"] = float(r["limit"])
        row[f"criterion.{name}.passed"] = bool(r["passed"])
        passed = passed and bool(r["passed"])
    row["passed"] = passed
    row["events"] = json.dumps(m["events"], sort_keys=True)
    row["metrics"] = json.dumps(m, default=float)
    return row


def cell(v: Any) -> Any:
    """A parameter's value as a column holds it: scalars as they are, the rest as JSON."""
    return v if v is None or isinstance(v, bool | int | float | str) else json.dumps(v)


def folder(out: Path) -> Path:
    return Path(out) / "results"


def write(out: Path, row: dict[str, Any]) -> Path:
    """Write one run's row to ``<out>/results/<run_id>.parquet`` (atomically)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = folder(out)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{row['run_id']}.parquet"
    tmp = d / f".{row['run_id']}.{os.getpid()}.tmp"
    pq.write_table(pa.Table.from_pylist([row]), tmp)
    os.replace(tmp, path)
    return path


MANIFEST = "campaign.json"


def write_manifest(out: Path, name: str, run_ids: list[str]) -> None:
    """``<out>/campaign.json``: the campaign's runs, in order, as last planned. The report
    reads the rows of these (a row of an earlier plan, e.g. flown by older code, is not one
    of them)."""
    from datetime import UTC, datetime

    path = Path(out) / MANIFEST
    tmp = path.with_name(f".{MANIFEST}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"name": name, "planned_utc": datetime.now(UTC).isoformat(
        timespec="seconds"), "runs": run_ids}, indent=1))
    os.replace(tmp, path)


def manifest(out: Path) -> dict[str, Any] | None:
    path = Path(out) / MANIFEST
    return json.loads(path.read_text()) if path.exists() else None


def _files(out: Path) -> list[Path]:
    return sorted(folder(out).glob("*.parquet"))


def read(out: Path, columns: list[str] | None = None):  # -> pyarrow.Table
    """Every row under ``<out>/results/`` as one pyarrow table, in campaign order (``index``).

    Rows of runs with other tracked signals or criteria have other columns: the table has
    all of them, null where a row has none; ints and floats of one column become floats.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = []
    for f in _files(out):
        t = pq.read_table(f)
        if columns is not None:
            t = t.select([c for c in columns if c in t.column_names])
        tables.append(t)
    if not tables:
        return pa.table({})
    table = pa.concat_tables(tables, promote_options="permissive")
    if "index" in table.column_names:
        table = table.sort_by("index")
    return table


def rows(out: Path, columns: list[str] | None = None) -> list[dict[str, Any]]:
    """:func:`read` as a list of dicts."""
    return read(out, columns).to_pylist()


def finished(out: Path) -> dict[str, dict[str, Any]]:
    """Run id -> row, for every run with a row whose status is finished (:data:`DONE`) and
    whose log is still there: what a rerun skips."""
    out = Path(out)
    done = {}
    for r in rows(out):
        if r.get("status") in DONE and r.get("log") and (out / r["log"]).exists():
            done[r["run_id"]] = r
    return done
