"""A controller in another process, any language, over the lockstep socket (``remote``).

``viper run ... --controller remote --option address=unix:/tmp/ctrl.sock`` connects to a peer
listening there (``viper serve-controller NAME --listen ADDRESS`` runs any registered
controller as one; ``tests/c/viper_peer.c`` is one in C), sends HELLO with the run's design
context and waits for WELCOME, before the log opens: a peer that is not there, speaks another
version or refuses the run is a configuration error (``viper run`` exits 2). Then one STEP
per control step, answered by one COMMAND (:mod:`controllers.wire`, ``docs/wire-protocol.md``);
:class:`controllers.external.ExternalController` holds the lockstep and its deadlines.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from controllers import wire
from controllers.cosim_options import RemoteOptions
from controllers.external import ExternalController
from core.interfaces import ControlInput, ControllerContext, Diagnostics


class SocketTransport:
    """STEP out, COMMAND back, over a connected socket (:class:`controllers.external.Transport`);
    a peer's own timings come back in COMMAND's tail."""

    def __init__(self, reader: wire.FrameReader, where: str, refs: tuple[str, ...],
                 disturbances: tuple[str, ...]) -> None:
        self.reader, self.sock = reader, reader.sock
        self.where = where
        self._packer = wire.StepPacker(refs, disturbances)

    def send(self, seq: int, inp: ControlInput) -> None:
        wire.send(self.sock, self._packer.pack(seq, inp))

    def use_deadlines(self) -> None:
        """Nothing to do: a socket is read with a timeout anyway."""

    def receive(self, deadline: float) -> tuple[int, np.ndarray, Diagnostics]:
        try:
            kind, seq, payload = self.reader.read(deadline, "COMMAND")
            if kind != wire.COMMAND:
                raise wire.PeerError(f"malformed message: {wire.TYPE_NAMES[kind]} where a "
                                     "COMMAND was due")
            return (seq, *wire.unpack_command(payload))
        except wire.PeerTimeout:
            raise
        except wire.PeerError as e:
            wire.send_error(self.sock, str(e))
            raise wire.PeerError(f"remote controller at {self.where}: {e}") from None

    def close(self, outcome: dict) -> None:
        try:
            wire.send(self.sock, wire.frame(wire.BYE, 0, json.dumps(
                {"status": outcome.get("status"), "reason": outcome.get("reason")}).encode()),
                timeout_s=0.5)
        except wire.PeerError:
            pass  # it is gone already: the outcome says why
        finally:
            self.sock.close()


def handshake(reader: wire.FrameReader, ctx: ControllerContext, refs: tuple[str, ...],
              o: RemoteOptions) -> dict[str, Any]:
    """HELLO out, WELCOME back: what the peer says about itself; ``ValueError`` if it refuses,
    speaks another version or is silent."""
    sock = reader.sock
    try:
        wire.send(sock, wire.hello(ctx, refs, o.controller or None, o.peer_options,
                                   o.disturbances or ()))
        kind, _, payload = reader.read(time.monotonic() + o.handshake_timeout_s, "WELCOME")
        if kind != wire.WELCOME:
            raise wire.PeerError(f"malformed message: {wire.TYPE_NAMES[kind]} where WELCOME "
                                 "was due")
        about = wire.parse_welcome(payload, len(refs))
    except wire.PeerError as e:
        wire.send_error(sock, str(e))
        sock.close()
        raise ValueError(f"remote controller at {o.address}: handshake failed: {e}") from None
    if o.controller and about.get("name") != o.controller:
        sock.close()
        raise ValueError(f"remote controller at {o.address} runs {about.get('name')!r}; "
                         f"--option controller={o.controller} asked for {o.controller!r}")
    return about


def make(ctx: ControllerContext) -> ExternalController:
    """The registry's factory ("remote"): connect, handshake, and step in lockstep."""
    o = RemoteOptions.of(ctx.options)
    refs = tuple(ctx.schedule.signals)
    reader = wire.FrameReader(wire.connect(o.address, o.connect_timeout_s))
    about = handshake(reader, ctx, refs, o)
    text = (f"{about.get('name', '?')} at {o.address} ({about.get('software', 'unknown')}), "
            f"options {about.get('options', {})}")
    transport = SocketTransport(reader, o.address, refs, o.disturbances or ())
    return ExternalController("remote", transport, o.timeout_s,
                              [("controller_connected", text)])
