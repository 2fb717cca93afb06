"""``viper serve-controller NAME``: any registered controller on the far end of the socket.

It listens at an address (``unix:/path`` or ``tcp:HOST:PORT``); for each harness that
connects it reads HELLO, builds the controller from the design context HELLO carries (the same
:class:`controllers.base.ControllerContext` the bridge would build it from, so the commands
are the in-process controller's to the bit), answers WELCOME, then one COMMAND per STEP until
BYE. One run at a time; a harness that connects meanwhile waits in the listen queue. Every
read has a timeout: a harness silent for ``idle_timeout_s`` is dropped, never waited for.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from controllers import wire
from controllers.base import Controller, ControllerContext
from harness import registry
from harness.log import versions


def serve_connection(sock: Any, name: str, factory: Callable[[ControllerContext], Controller],
                     options: dict[str, Any], idle_timeout_s: float = 60.0) -> str:
    """One run with one harness; returns how it ended (a phrase). Protocol errors are sent to
    the harness as ERROR and returned, never raised."""
    reader = wire.FrameReader(sock)
    try:
        kind, _, payload = reader.read(time.monotonic() + idle_timeout_s, "HELLO")
        if kind != wire.HELLO:
            raise wire.PeerError(f"malformed message: {wire.TYPE_NAMES[kind]} before HELLO")
        doc = wire.parse_hello(payload)
        refs = tuple(doc.get("refs", ()))
        wants = doc.get("controller")
        if wants and wants != name:
            raise wire.PeerError(f"this peer runs {name!r}, not {wants!r}")
        ctx = wire.context_from_json(doc.get("context") or {})
        ctx = replace(ctx, options={**options, **ctx.options})
    except (wire.PeerError, ValueError) as e:
        wire.send_error(sock, str(e))
        return f"refused: {e}"
    try:
        controller = factory(ctx)
    except Exception as e:  # the controller refuses this run (another airframe, bad options)
        wire.send_error(sock, f"{name} cannot fly this run: {type(e).__name__}: {e}")
        return f"refused: {e}"
    wire.send(sock, wire.welcome(len(refs), {
        "name": name, "options": ctx.options, "software": f"viper {versions()['viper']}"}))
    n = 0
    try:
        while True:
            kind, seq, payload = reader.read(time.monotonic() + idle_timeout_s, "STEP or BYE")
            if kind == wire.BYE:
                return f"completed {n} steps"
            if kind != wire.STEP:
                raise wire.PeerError(f"malformed message: {wire.TYPE_NAMES[kind]} where a "
                                     "STEP was due")
            u, d = controller.step(wire.unpack_step(payload, refs))
            wire.send(sock, wire.command(seq, u, d))
            n += 1
    except wire.PeerError as e:
        wire.send_error(sock, str(e))
        return f"ended after {n} steps: {e}"
    except Exception as e:  # the controller failed: the harness's run aborts, saying why
        wire.send_error(sock, f"{name} failed at step {n}: {type(e).__name__}: {e}")
        return f"ended after {n} steps: {type(e).__name__}: {e}"


def serve(address: str, name: str, options: dict[str, Any], once: bool = False,
          factory: Callable[[ControllerContext], Controller] | None = None,
          log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True)) -> None:
    """Listen at ``address`` and serve runs with controller ``name`` (built by ``factory``,
    default the registry's), one at a time; ``once``: return after the first."""
    if factory is None:
        registry.get("controller", name)
        factory = registry.load("controller", name)
    listener = wire.listen(address)
    log(f"viper serve-controller: {name} listening at {address}")
    try:
        while True:
            conn, _ = listener.accept()
            if conn.family == socket.AF_INET:  # a COMMAND is one small write: send it now
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with conn:
                log(f"viper serve-controller: run {serve_connection(conn, name, factory, options)}")
            if once:
                return
    finally:
        listener.close()
        family, addr = wire.parse_address(address)
        if family == socket.AF_UNIX:
            with contextlib.suppress(OSError):
                os.unlink(addr)
