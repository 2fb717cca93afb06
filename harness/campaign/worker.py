"""One run, wherever it flies: :func:`fly`, what every backend's worker calls."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
import traceback
from dataclasses import replace
from pathlib import Path
from typing import Any

from harness.campaign import results
from harness.campaign.identity import config_from_data


def fly(payload: dict[str, Any]) -> dict[str, Any]:
    """Fly one run and measure it from its log; what every backend's worker calls.

    Never raises (but KeyboardInterrupt): returns ``{"ok": True, "row": ..., "log": bytes or
    None}`` or ``{"ok": False, "reason": ...}``. The log is written where the task says when
    this process sees the driver's disk (the campaign's token file), else in a temporary
    folder and returned as bytes for the driver to write.
    """
    tmp = None
    worker = f"{socket.gethostname()}:{os.getpid()}"
    t0 = time.perf_counter()
    try:
        cfg = config_from_data(payload["config"])
        marker, token = payload.get("marker") or (None, None)
        shared = marker is None or _reads(marker) == token
        if not shared:
            tmp = Path(tempfile.mkdtemp(prefix="viper-campaign-"))
            cfg = replace(cfg, out=tmp / Path(cfg.out).name)
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        from harness.bridge import run
        from harness.log import read_metadata, run_data

        rec = _Recorder()
        t1, c1 = time.perf_counter(), time.process_time()
        res = run(cfg, extra_sinks=[rec])
        t2, c2 = time.perf_counter(), time.process_time()
        data = run_data(rec.records(), read_metadata(res.log_path), str(res.log_path))
        row = results.measure(data, res.plant_steps, res.control_steps, res.wall_s)
        log = None if shared else Path(res.log_path).read_bytes()
        row["timing.run_s"] = t2 - t1  # bridge.run: design, trim, flight, log
        row["timing.run_cpu_s"] = c2 - c1  # the same in this process's CPU time
        row["timing.worker_s"] = time.perf_counter() - t0  # and the campaign's work around it
        return {"ok": True, "row": row, "log": log, "worker": worker}
    except Exception as e:  # a run that raises is the campaign's to retry, not ours
        last = traceback.extract_tb(e.__traceback__)[-1:] if e.__traceback__ else []
        where = f" ({Path(last[0].filename).name}:{last[0].lineno})" if last else ""
        return {"ok": False, "reason": f"{type(e).__name__}: {e}{where}", "worker": worker}
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


class _Recorder:
    """A sink that keeps each record as the log encodes it, so the run's metrics come from
    the bytes the log holds without parsing the MCAP file back (~50 ms a 10 s run)."""

    def __init__(self) -> None:
        from harness.log import encode

        self._encode = encode
        self._items: list[tuple[str, float, bytes]] = []

    def write(self, topic: str, t_s: float, msg: dict) -> None:
        self._items.append((topic, t_s, self._encode(msg)))

    def close(self, outcome: dict) -> None:
        pass

    def records(self):  # -> Iterator[tuple[str, float, dict]], as harness.log.iter_records
        from harness.log import decode

        # the log's order: by time, ties in the order written (a stable sort)
        for topic, t_s, data in sorted(self._items, key=lambda item: item[1]):
            yield topic, t_s, decode(data)


def _reads(path: str) -> str | None:
    try:
        return Path(path).read_text()
    except OSError:
        return None


