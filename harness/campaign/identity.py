"""A run's identity, and what "the same log" means.

A run is named by a hash of everything that decides what it does: its configuration as data
(:class:`harness.bridge.RunConfig` without ``out``, where its log goes), the *contents* of its
maneuver and fault files (so editing a file is a new run, and a shipped name and the path to
the same file are one run), its repeat number, and the code that flies it (the package and
dependency versions and the git commit; when the tracked files differ from that commit, a
hash of the difference too). Rerunning a campaign skips the runs whose hash is done.

"Same run, same log": two flights of one configuration write logs that are equal to the bit
except for the wall-clock fields (:data:`harness.topics.WALL_CLOCK_FIELDS`: every step timing,
the bridge's and the components' own, under one key of the /control record; the start time;
the outcome's wall time) and the path the log was written to.
:func:`log_digest` hashes a log without those, so equal digests mean equal logs.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from aircraft.plant import Wind
from harness import faults, maneuvers
from harness.bridge import RunConfig
from harness.datafiles import find_toml
from harness.topics import WALL_CLOCK_FIELDS

#: Wall-clock fields of a log (defined in :mod:`harness.topics`): nothing else in a log
#: depends on the machine's clock or load.
WALL_CLOCK = frozenset(WALL_CLOCK_FIELDS)
#: Where the log was written: part of the "run" metadata, not of the run.
LOCATION = frozenset({"out"})

ID_LENGTH = 16  # hex digits of sha256: 64 bits, no collision in any campaign we will fly


def config_data(cfg: RunConfig) -> dict[str, Any]:
    """The configuration as plain JSON data (``out`` left out: it is where, not what)."""
    d = asdict(cfg)
    d.pop("out", None)
    return json.loads(json.dumps(d))  # tuples -> lists, as they come back from JSON


def config_from_data(data: dict[str, Any]) -> RunConfig:
    """A RunConfig from :func:`config_data`'s form (``wind`` a table, lists for tuples);
    an unknown key is refused by name."""
    allowed = {f.name for f in fields(RunConfig)}
    bad = sorted(data.keys() - allowed)
    if bad:
        raise ValueError(f"run config key {bad[0]!r} is not a RunConfig field; allowed: "
                         f"{', '.join(sorted(allowed))}")
    d = dict(data)
    w = d.get("wind")
    if isinstance(w, dict):
        d["wind"] = Wind(**{k: tuple(v) if isinstance(v, list) else v for k, v in w.items()})
    if "moment_disturbance_lbsft" in d:
        d["moment_disturbance_lbsft"] = tuple(d["moment_disturbance_lbsft"])
    if d.get("out") is not None:
        d["out"] = Path(d["out"])
    return RunConfig(**d)


def file_text(name_or_path: str, folder: Path, kind: str) -> str:
    """The text of a shipped data file by name, or of any file by path."""
    return find_toml(name_or_path, folder, kind).read_text()


def code_identity() -> dict[str, str]:
    """The code that flies a run: :func:`harness.log.versions`, plus a hash of the difference
    between the tracked files and the commit when there is one (``git diff HEAD``)."""
    from harness.log import versions

    v = dict(versions())
    if v.get("git_dirty") == "yes":
        repo = Path(__file__).resolve().parents[2]
        try:
            diff = subprocess.run(["git", "diff", "HEAD", "--binary"], cwd=repo,
                                  capture_output=True, timeout=30).stdout
            v["git_diff_sha256"] = hashlib.sha256(diff).hexdigest()
        except (OSError, subprocess.SubprocessError):
            v["git_diff_sha256"] = "unknown"
    return v


def resolved(cfg: RunConfig, repeat: int, code: dict[str, str]) -> dict[str, Any]:
    """Everything the run's identity hashes (the module docstring), as data."""
    run = config_data(cfg)
    run.pop("maneuver")
    run.pop("fault")
    return {
        "run": run,
        "repeat": int(repeat),
        "maneuver_toml": file_text(cfg.maneuver, maneuvers.SHIPPED_DIR, "maneuver"),
        "fault_toml": (file_text(cfg.fault, faults.SHIPPED_DIR, "fault") if cfg.fault
                       else None),
        "code": code,
    }


def run_id(cfg: RunConfig, repeat: int = 0, code: dict[str, str] | None = None) -> str:
    """The run's identity: the first :data:`ID_LENGTH` hex digits of the sha256 of
    :func:`resolved` as canonical JSON."""
    data = resolved(cfg, repeat, code_identity() if code is None else code)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:ID_LENGTH]


def _without(obj: Any, keys: frozenset[str]) -> Any:
    if isinstance(obj, dict):
        return {k: _without(v, keys) for k, v in obj.items() if k not in keys}
    if isinstance(obj, list):
        return [_without(v, keys) for v in obj]
    return obj


def comparable(path: str | Path) -> dict[str, Any]:
    """A log as data without its wall-clock fields and location: every message (topic, time,
    content) in log order, and every metadata record."""
    from harness.log import iter_records, read_metadata

    drop = WALL_CLOCK | LOCATION
    messages = [[topic, t_s, _without(msg, drop)] for topic, t_s, msg in iter_records(path)]
    meta = {name: _without(rec, drop) for name, rec in read_metadata(path).items()}
    return {"metadata": meta, "messages": messages}


def log_digest(path: str | Path) -> str:
    """sha256 of :func:`comparable`: equal for two logs that are the same bar the clock."""
    text = json.dumps(comparable(path), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
