"""The campaign's backends: this process, a local process pool, Ray tasks.

Each takes tasks (:meth:`submit`, at most :attr:`capacity` at once) and gives back, one at a
time, a finished task and what :func:`harness.campaign.worker.fly` returned for it, or, when
its worker died, ``{"ok": False, "died": True, "reason": ...}`` (:meth:`next`).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from harness.campaign.worker import fly

BACKENDS = ("inline", "local", "ray")


class InlineBackend:
    """This process, one run after another."""

    name = "inline"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self.capacity = 1
        self._queue: deque[tuple[Any, dict]] = deque()

    def submit(self, task: Any, payload: dict) -> None:
        self._queue.append((task, payload))

    def next(self) -> tuple[Any, dict]:
        task, payload = self._queue.popleft()
        return task, fly(payload)

    def close(self) -> None:
        self._queue.clear()


def _die_with_parent() -> None:
    """Linux: this process gets SIGKILL when the driver dies, so no run outlives it."""
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


_READY = "ready"  # a worker's first message: it started (imports done) and takes runs


def _worker_main(conn) -> None:  # runs in a spawned process
    _die_with_parent()
    conn.send(_READY)
    while True:
        try:
            payload = conn.recv()
        except (EOFError, OSError):
            return
        if payload is None:
            return
        conn.send(fly(payload))


@dataclass
class _Worker:
    process: Any
    conn: Any
    task: Any = None
    started: bool = False  # it sent _READY


class LocalBackend:
    """A pool of ``workers`` processes (``spawn``: fresh interpreters), one run each at a
    time. A worker that dies is replaced; the driver learns which run it was flying."""

    name = "local"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        import multiprocessing as mp

        self._ctx = mp.get_context("spawn")
        self.capacity = max(1, workers or os.cpu_count() or 1)
        self._workers = [self._start() for _ in range(self.capacity)]

    def _start(self) -> _Worker:
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker_main, args=(child,), daemon=True,
                              name="viper-campaign-worker")
        p.start()
        child.close()
        return _Worker(p, parent)

    def pids(self) -> list[int]:
        return [w.process.pid for w in self._workers]

    def submit(self, task: Any, payload: dict) -> None:
        w = next(w for w in self._workers if w.task is None)
        w.task = task
        w.conn.send(payload)

    def next(self) -> tuple[Any, dict]:
        from multiprocessing.connection import wait

        while True:
            by_handle: dict[Any, _Worker] = {}
            for w in self._workers:
                if w.task is not None:
                    by_handle[w.conn] = w
                    by_handle[w.process.sentinel] = w
            ready = wait(list(by_handle))
            w = by_handle[ready[0]]
            if w.conn in ready or w.conn.poll():
                try:
                    msg = w.conn.recv()
                except (EOFError, OSError):
                    msg = None
                if msg == _READY:
                    w.started = True
                    continue
                if msg is not None:
                    task, w.task = w.task, None
                    return task, msg
            w.process.join(5)
            code = w.process.exitcode
            how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            if not w.started:  # it never took a run: every worker would fail alike
                raise ValueError(
                    f"the local pool's worker could not start ({how}; its error is above). "
                    "A spawned worker imports the driver's __main__: run the campaign from a "
                    "file, under `if __name__ == '__main__':`, or use backend='inline'")
            task, w.task = w.task, None
            self._workers[self._workers.index(w)] = self._start()
            return task, {"ok": False, "reason": f"worker {w.process.pid} died ({how})",
                          "died": True}

    def close(self) -> None:
        for w in self._workers:
            with contextlib.suppress(OSError, ValueError):
                w.conn.send(None)
        deadline = time.monotonic() + 5.0
        for w in self._workers:
            w.process.join(max(0.0, deadline - time.monotonic()))
            if w.process.is_alive():
                w.process.kill()
                w.process.join(1.0)
            w.conn.close()


class RayBackend:
    """Ray tasks of one CPU each; ``address`` joins a cluster ("auto", "HOST:PORT"), else a
    local one starts (``workers`` CPUs) and stops with the campaign."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("the ray backend needs Ray: pip install -e '.[ray]'") from None
        self._ray = ray
        self._owner = not ray.is_initialized()
        if self._owner:
            env = {"env_vars": {"OPENBLAS_NUM_THREADS": "1"}}
            try:
                if address:
                    ray.init(address=address, runtime_env=env, log_to_driver=False)
                else:  # "local": a new instance, never one someone else runs here
                    ray.init(address="local", num_cpus=workers or os.cpu_count(),
                             include_dashboard=False, runtime_env=env, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise ValueError(f"cannot start or join Ray at {address or 'a local cluster'}: "
                                 f"{str(e).splitlines()[0] if str(e) else type(e).__name__}"
                                 ) from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.capacity = max(1, min(workers, cpus) if workers else cpus)
        self._fly = ray.remote(num_cpus=1, max_retries=0)(fly)
        self._refs: dict[Any, Any] = {}

    def submit(self, task: Any, payload: dict) -> None:
        self._refs[self._fly.remote(payload)] = task

    def next(self) -> tuple[Any, dict]:
        ready, _ = self._ray.wait(list(self._refs), num_returns=1)
        task = self._refs.pop(ready[0])
        try:
            return task, self._ray.get(ready[0])
        except self._ray.exceptions.RayError as e:  # the worker process died
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            return task, {"ok": False, "died": True,
                          "reason": f"worker died ({type(e).__name__}: {first})"}

    def close(self) -> None:
        for ref in self._refs:
            self._ray.cancel(ref, force=True)
        self._refs.clear()
        if self._owner:
            self._ray.shutdown()


def check_backend(name: str, workers: int | None, address: str | None) -> None:
    """Refuse a backend, worker count or address that cannot work, naming it."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; allowed: {', '.join(BACKENDS)}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ValueError(f"workers = {workers!r}; allowed: an integer >= 1")
    if address and name != "ray":
        raise ValueError(f"an address ({address}) is for the ray backend; got {name!r}")


def make_backend(name: str, workers: int | None, address: str | None):
    check_backend(name, workers, address)
    return {"inline": InlineBackend, "local": LocalBackend, "ray": RayBackend}[name](
        workers, address)


