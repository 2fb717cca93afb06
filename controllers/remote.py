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

import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from controllers import wire
from controllers.base import ControlInput, ControllerContext, Diagnostics
from controllers.external import ExternalController


@dataclass(frozen=True)
class RemoteOptions:
    """Options of the ``remote`` controller (``--option KEY=VALUE``)."""

    #: where the peer listens: unix:/path/to.sock or tcp:HOST:PORT
    address: str = ""
    #: s, the longest wait for one answer when no --deadline-ms is set (a hung peer aborts)
    timeout_s: float = 10.0
    #: s, to connect
    connect_timeout_s: float = 5.0
    #: s, from HELLO to WELCOME (the peer designs its controller in between)
    handshake_timeout_s: float = 120.0
    #: the controller the peer must run (its WELCOME's name); empty: any
    controller: str = ""
    #: options for the peer's controller, over the peer's own (the log records them)
    peer_options: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RemoteOptions:
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown option(s) {bad} of controller 'remote'; allowed: "
                             f"{sorted(known)}")
        o = cls(**d)
        if not o.address:
            raise ValueError("controller 'remote' needs --option address=unix:/path/to.sock "
                             "(or tcp:HOST:PORT): where `viper serve-controller` listens")
        wire.parse_address(o.address)
        for name in ("timeout_s", "connect_timeout_s", "handshake_timeout_s"):
            v = getattr(o, name)
            if not isinstance(v, int | float) or not 0 < v <= 3600:
                raise ValueError(f"remote option {name} = {v!r}; allowed: 0 < s <= 3600")
        if not isinstance(o.peer_options, dict):
            raise ValueError(f"remote option peer_options = {o.peer_options!r}; allowed: a "
                             'JSON object, e.g. peer_options={"scheduled": false}')
        return o


class SocketTransport:
    """STEP out, COMMAND back, over a connected socket (:class:`controllers.external.Transport`)."""

    def __init__(self, reader: wire.FrameReader, where: str, refs: tuple[str, ...]) -> None:
        self.reader, self.sock = reader, reader.sock
        self.where = where
        self._packer = wire.StepPacker(refs)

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
        import json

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
    wctx = ControllerContext(ctx.plant_info, ctx.trim, ctx.period_s, ctx.schedule,
                             ctx.maneuver, ctx.sensors, dict(o.peer_options))
    try:
        wire.send(sock, wire.hello(wctx, refs, o.controller or None))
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


def precheck(options: dict[str, Any], man: Any, info: Any) -> None:
    """Before the trim: the options parse (the registry's ``precheck``); whether the peer is
    there, and flies this run, the handshake says."""
    RemoteOptions.from_dict(options)


def make(ctx: ControllerContext) -> ExternalController:
    """The registry's factory ("remote"): connect, handshake, and step in lockstep."""
    o = RemoteOptions.from_dict(ctx.options)
    refs = tuple(ctx.schedule.signals)
    reader = wire.FrameReader(wire.connect(o.address, o.connect_timeout_s))
    about = handshake(reader, ctx, refs, o)
    text = (f"{about.get('name', '?')} at {o.address} ({about.get('software', 'unknown')}), "
            f"options {about.get('options', {})}")
    return ExternalController("remote", SocketTransport(reader, o.address, refs), o.timeout_s,
                              [("controller_connected", text)])
