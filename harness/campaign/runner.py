"""Fly a campaign: in this process, on a local process pool, or as Ray tasks.

The one entry point is :func:`run_campaign`::

    from harness.campaign import run_campaign

    res = run_campaign([{"maneuver": "pullup", "controller": "lqr", "duration_s": 1.0,
                         "vt_fps": v} for v in (450.0, 500.0, 550.0)],
                       backend="local", workers=2, out="logs/my-sweep")
    res.rows[0]["alpha.rise_time_s"], res.log(0)   # in the order given

It takes a :class:`harness.campaign.spec.Spec` or a list of runs, each a
:class:`harness.bridge.RunConfig` or its fields as a dict (``wind`` as a table of
:class:`aircraft.plant.Wind`'s fields; ``fault`` a name, a path, or a fault file's table; and
``"repeat": k`` to fly one configuration more than once, for compute statistics).

What it promises:

- **Nothing flies that cannot**: every run is checked first (:func:`harness.bridge.check_config`:
  names, numbers, files, what fits); one that cannot fly stops the campaign before any flies,
  with one line naming the run and the bad value.
- **Resumable**: a run's identity is a hash of its resolved configuration
  (:mod:`harness.campaign.identity`); its log goes to ``<out>/runs/<id>.mcap`` and its row to
  ``<out>/results/<id>.parquet`` (:mod:`harness.campaign.results`) the moment it finishes, so
  a SIGKILL of the driver loses no finished run, and a rerun skips every finished id.
- **Honest about failure**: a run that raises (a failed trim, say), or whose worker dies, is
  tried once more, then recorded "failed" with its reason; a run the bridge aborts (plant
  diverged, solver exception) is a result ("aborted", its log says why), not a failure. The
  result counts what was flown, skipped and failed.
- **Same run, same log**: one JSBSim per worker process (``spawn``: a new interpreter, nothing
  inherited), and nothing in a process changes the next run's numbers, so a run's log is the
  same bar its wall-clock fields on every backend (``tests/test_campaign.py`` checks).

Backends (:mod:`harness.campaign.backends`): ``inline`` (this process, one run after another),
``local`` (the default: a pool of ``workers`` processes, default one per CPU), ``ray`` (Ray
tasks, one CPU each; ``address`` joins a running cluster, else a local one starts for the
campaign; on a cluster whose workers do not share ``out``'s filesystem the logs come back
with the results). Each runs :func:`harness.campaign.worker.fly` per run.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import uuid
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from harness.bridge import RunConfig
from harness.campaign import results
from harness.campaign.backends import check_backend, make_backend
from harness.campaign.identity import code_identity, config_data, config_from_data, run_id
from harness.campaign.spec import Spec, fault_toml

#: A run is flown at most this often: once, and once more after it raised or its worker died.
MAX_ATTEMPTS = 2
_MARKER = ".campaign-token"  # in <out>: a worker that reads it shares the driver's disk


# ------------------------------------------------------------------------------------ tasks
@dataclass
class Task:
    """One run of the campaign, as the driver tracks it."""

    index: int
    run_id: str
    config: dict[str, Any]  # RunConfig as data, ``out`` = its log path
    params: dict[str, Any]  # the varied parameters, for the row
    repeat: int = 0
    attempts: int = 0
    reasons: list[str] = field(default_factory=list)


def _as_data(run: RunConfig | dict[str, Any]) -> dict[str, Any]:
    if isinstance(run, RunConfig):
        return {**config_data(run), "repeat": 0}
    if not isinstance(run, dict):
        raise ValueError(f"a campaign run must be a RunConfig or a dict of its fields; got "
                         f"{type(run).__name__}")
    return dict(run)


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and k != "fault":
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _varied(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For a plain list of runs: the fields that differ between them, flattened."""
    flat = [_flat({k: v for k, v in r.items() if k != "repeat"}) for r in runs]
    keys: dict[str, None] = {}
    for f in flat:
        keys.update(dict.fromkeys(f))
    differ = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flat}) > 1]
    return [{k: f.get(k) for k in differ} for f in flat]


#: The fields :func:`harness.bridge.check_config` looks at (runs alike in these are checked once).
_CHECKED = ("maneuver", "controller", "plant", "sensors", "estimator", "plant_rate_hz",
            "control_period_s", "delay_periods", "target_deg", "duration_s", "fault",
            "controller_options", "estimator_options")


def plan(what: Spec | Sequence[RunConfig | dict[str, Any]], out: Path,
         name: str = "campaign") -> list[Task]:
    """The campaign's tasks: fault tables written to ``<out>/faults/`` (named by their
    content), identities computed, every run checked (:func:`harness.bridge.check_config`);
    a run that cannot fly raises ``ValueError`` naming it and the bad value."""
    from harness.bridge import check_config

    if isinstance(what, Spec):
        datas, params = what.configs(), what.params()
    else:
        datas = [_as_data(r) for r in what]
        params = _varied(datas)
    code = code_identity()
    tasks, checked = [], {}
    for i, (d, p) in enumerate(zip(datas, params, strict=True)):
        d = dict(d)
        repeat = d.pop("repeat", 0)
        if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 0:
            raise ValueError(f"run {i}: repeat = {repeat!r}; allowed: an integer >= 0")
        d.pop("out", None)
        try:
            if isinstance(d.get("fault"), dict):
                d["fault"] = str(_write_fault(out, d["fault"]))
            cfg = config_from_data(d)
            key = json.dumps({k: d.get(k) for k in _CHECKED}, sort_keys=True, default=str)
            if key not in checked:
                checked[key] = check_config(cfg)
            rid = run_id(cfg, repeat, code)
        except (ValueError, TypeError) as e:
            what_ = ", ".join(f"{k}={v}" for k, v in p.items()) or "the base run"
            raise ValueError(f"campaign {name}: run {i} ({what_}): {e}") from None
        d["out"] = str(Path(out).resolve() / "runs" / f"{rid}.mcap")
        tasks.append(Task(i, rid, d, {k: results.cell(v) for k, v in p.items()}, repeat))
    return tasks


def _write_fault(out: Path, table: dict[str, Any]) -> Path:
    import hashlib

    text = fault_toml(table)
    folder = Path(out).resolve() / "faults"
    folder.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = folder / f"{table.get('name', 'fault')}-{digest}.toml"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return path


# ----------------------------------------------------------------------------------- driver
@dataclass
class CampaignResult:
    """What a campaign flew: one row per run, in the order given (a skipped run's row is the
    one on disk), and the counts."""

    name: str
    out: Path
    rows: list[dict[str, Any]]
    flown: int  # runs flown now to a result (ok or aborted)
    skipped: int  # runs already finished before
    failed: int  # runs that could not be flown (raised or lost their worker twice)
    wall_s: float
    backend: str
    workers: int

    @property
    def passed(self) -> int:
        return sum(bool(r.get("passed")) for r in self.rows)

    def log(self, i: int) -> Path | None:
        """The log of run ``i``, or None if it failed."""
        rel = self.rows[i].get("log")
        return None if not rel else self.out / rel

    def data(self, i: int):  # -> harness.log.RunData | None
        """Run ``i``'s log read back (:func:`harness.log.read_run`), or None if it failed."""
        from harness.log import read_run

        path = self.log(i)
        return None if path is None else read_run(path)

    def rows_and_data(self) -> list[tuple[dict[str, Any], Any]]:
        """(result row, log read back or None) of every run, in the campaign's order."""
        return [(row, self.data(i)) for i, row in enumerate(self.rows)]

    def summary(self) -> str:
        finished = [r for r in self.rows if r.get("status") in results.DONE]
        title = self.name if self.name.startswith("campaign") else f"campaign {self.name}"
        return (f"{title}: {len(self.rows)} runs: {self.flown} flown, "
                f"{self.skipped} skipped (done before), {self.failed} failed; "
                f"{self.passed} of {len(finished)} finished passed every criterion; "
                f"{self.wall_s:.1f} s on {self.backend} x {self.workers}; {self.out}")


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, *args: Any, **kwargs: Any) -> None:
        pass


def _postfix(rows: dict[str, dict[str, Any]]) -> dict[str, int]:
    vals = list(rows.values())
    return {"passed": sum(bool(r.get("passed")) for r in vals),
            "not passed": sum(r.get("status") in results.DONE and not r.get("passed")
                              for r in vals),
            "failed": sum(r.get("status") == "failed" for r in vals)}


def run_campaign(what: Spec | Sequence[RunConfig | dict[str, Any]], backend: str = "local",
                 workers: int | None = None, address: str | None = None,
                 out: str | Path | None = None, progress: bool = True,
                 name: str | None = None) -> CampaignResult:
    """Fly every run of ``what`` not already finished under ``out`` (the module docstring).

    ``out`` defaults to ``logs/campaigns/<name>``. ``progress``: a bar with the ETA and the
    running counts (only on a terminal, :mod:`harness.progress`). Bad input (an unknown
    backend, a run that cannot fly) raises ``ValueError`` before anything flies.
    """
    from harness import progress as bars

    t0 = time.perf_counter()
    name = what.name if isinstance(what, Spec) else (name or "campaign")
    out = Path(out) if out is not None else Path("logs/campaigns") / name
    check_backend(backend, workers, address)
    tasks = plan(what, out, name)
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs").mkdir(exist_ok=True)
    token = uuid.uuid4().hex
    (out / _MARKER).write_text(token)
    marker = [str((out / _MARKER).resolve()), token]

    results.write_manifest(out, name, [t.run_id for t in tasks])
    done = results.finished(out)
    by_id: dict[str, dict[str, Any]] = {}
    todo: list[Task] = []
    for t in tasks:
        if t.run_id in done:
            by_id[t.run_id] = done[t.run_id]
        elif t.run_id not in {u.run_id for u in todo}:
            todo.append(t)
    skipped = len({t.run_id for t in tasks if t.run_id in done})
    flown = failed = 0
    be = make_backend(backend, workers, address) if todo else None
    n_workers = be.capacity if be is not None else 0
    queue = deque(todo)
    in_flight = 0
    try:
        total = len({t.run_id for t in tasks})
        desc = name if name.startswith("campaign") else f"campaign {name}"
        with (bars.bar(total, desc) if progress
              else contextlib.nullcontext(_NoBar())) as bar:
            bar.update(skipped)
            bar.set_postfix(_postfix(by_id))
            while queue or in_flight:
                while queue and in_flight < be.capacity:
                    t = queue.popleft()
                    t.attempts += 1
                    be.submit(t, {"config": t.config, "marker": marker})
                    in_flight += 1
                t, res = be.next()
                in_flight -= 1
                if not res.get("ok"):
                    t.reasons.append(res.get("reason", "unknown"))
                    if t.attempts < MAX_ATTEMPTS:
                        queue.appendleft(t)
                        continue
                row = _row(name, t, res, out)
                if res.get("ok") and res.get("log") is not None:
                    _write_bytes(out / row["log"], res["log"])
                results.write(out, row)
                by_id[t.run_id] = row
                if row["status"] == "failed":
                    failed += 1
                else:
                    flown += 1
                bar.update(1)
                bar.set_postfix(_postfix(by_id))
    finally:
        if be is not None:
            be.close()
    rows = [by_id[t.run_id] for t in tasks]
    return CampaignResult(name, out, rows, flown, skipped, failed, time.perf_counter() - t0,
                          backend, n_workers)


def _write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _row(name: str, t: Task, res: dict[str, Any], out: Path) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run_id": t.run_id, "index": t.index, "campaign": name, "repeat": t.repeat,
        "attempts": t.attempts, "worker": res.get("worker", ""),
        "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "config": json.dumps({k: v for k, v in t.config.items() if k != "out"},
                             sort_keys=True),
        **{f"param.{k}": v for k, v in t.params.items()},
    }
    if res.get("ok"):
        row.update(res["row"])
        row["log"] = str(Path(t.config["out"]).relative_to(Path(out).resolve()))
        row["retried_after"] = "; ".join(t.reasons)  # why an earlier attempt did not finish
    else:
        row.update(status="failed", reason="; ".join(t.reasons), passed=False, log=None,
                   retried_after="; ".join(t.reasons[:-1]))
    return row
