"""``viper serve-controller NAME``: any registered controller on the far end of the socket.

It listens at an address (``unix:/path`` or ``tcp:HOST:PORT``); for each harness that
connects it reads HELLO, designs the controller from the context HELLO carries
(:func:`design`: the same :class:`core.interfaces.ControllerContext`, the same registry
entry and typed options the bridge would build it from in process, so the commands are the
in-process controller's to the bit), answers WELCOME, then one COMMAND per STEP until BYE.
One run at a time; a harness that connects meanwhile waits in the listen queue. Every read
has a timeout: a harness silent for ``idle_timeout_s`` is dropped, never waited for.

A viper controller exported as an FMU (:mod:`harness.fmu_export`) designs itself by
:func:`design` too, from its ``viper_context`` parameter.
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
from core.interfaces import Controller, ControllerContext
from core.options import OptionError
from harness import registry
from harness.log import versions

Factory = Callable[[ControllerContext], Controller]


def design(name: str, context: dict[str, Any], options: dict[str, Any],
           factory: Factory | None = None) -> tuple[Controller, ControllerContext]:
    """Controller ``name`` designed from a run's context as sent (HELLO's ``context``, a viper
    FMU's ``viper_context``: :func:`controllers.wire.context_to_json`), by the path an
    in-process run takes: its fit to the maneuver on the plant's airframe
    (:func:`registry.fits`), its options (the run's over ``options``, this side's, over the
    entry's defaults, checked by its class: :func:`registry.options`), the disturbance
    channels it reads paired with those the run's estimator estimates
    (:func:`registry.pair_channels`), then its factory (``factory``: another, for tests and
    benchmarks, with the entry's options). Returns it and the context it was designed from,
    its options typed; ``ValueError`` naming what does not fit."""
    ctx, sent, channels = wire.context_from_json(context)
    info = ctx.plant_info
    registry.fits(ctx.maneuver, name, info)
    copts = registry.options("controller", name, {**options, **sent}, info.airframe)
    copts = registry.pair_channels(name, copts, channels, "the run's estimator does not "
                                   "estimate")
    ctx = replace(ctx, options=copts)
    return (factory or registry.load("controller", name))(ctx), ctx


def serve_connection(sock: Any, name: str, options: dict[str, Any],
                     factory: Factory | None = None, idle_timeout_s: float = 60.0) -> str:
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
    except (wire.PeerError, ValueError) as e:
        wire.send_error(sock, str(e))
        return f"refused: {e}"
    try:
        controller, ctx = design(name, doc.get("context") or {}, options, factory)
    except Exception as e:  # it does not fit this run (another airframe, bad options, ...)
        why = str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"
        wire.send_error(sock, f"{name} cannot fly this run: {why}")
        return f"refused: {why}"
    wire.send(sock, wire.welcome(len(refs), {"name": name, "options": ctx.options.to_dict(),
                                             "software": f"viper {versions()['viper']}"}))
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
          factory: Factory | None = None,
          log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True)) -> None:
    """Listen at ``address`` and serve runs with controller ``name`` (a registry entry: its
    options class checks ``options`` now, and each run's; built by its factory, or
    ``factory``), one at a time; ``once``: return after the first."""
    try:  # an option it does not have is refused before listening (values: per run, as
        registry.options("controller", name, options, "")  # they follow the airframe)
    except OptionError as e:
        if e.unknown:
            raise
    listener = wire.listen(address)
    log(f"viper serve-controller: {name} listening at {address}")
    try:
        while True:
            conn, _ = listener.accept()
            if conn.family == socket.AF_INET:  # a COMMAND is one small write: send it now
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with conn:
                log(f"viper serve-controller: run "
                    f"{serve_connection(conn, name, options, factory)}")
            if once:
                return
    finally:
        listener.close()
        family, addr = wire.parse_address(address)
        if family == socket.AF_UNIX:
            with contextlib.suppress(OSError):
                os.unlink(addr)
