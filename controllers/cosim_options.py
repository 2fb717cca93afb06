"""The options of the controllers outside the process: ``remote`` (a peer over the lockstep
socket) and ``fmu`` (an FMI 2.0 co-simulation FMU).

Plain data on :class:`core.options.Options`, apart from the transports' code (sockets,
fmpy), so that ``viper list`` and ``viper run --help`` describe them without importing it;
checked before the trim like every component's. Both read the estimator's disturbance like
an in-process controller that asks for every channel (``disturbances``: resolved to what the
run's estimator estimates, :func:`harness.registry.pair`): they hand it on, and a viper
controller on the far side reads what it asks of it.
"""

from __future__ import annotations

import dataclasses
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from core.channels import CHANNELS
from core.options import OptionError, Options, option

#: s: the longest any timeout may be (a peer silent for an hour is gone)
MAX_TIMEOUT_S = 3600.0


def parse_address(text: str) -> tuple[int, Any]:
    """``unix:/path/to.sock`` or ``tcp:HOST:PORT`` as (socket family, address);
    ``ValueError`` naming what is allowed."""
    kind, _, rest = str(text).partition(":")
    if kind == "unix" and rest:
        return socket.AF_UNIX, rest
    if kind == "tcp":
        host, _, port = rest.rpartition(":")
        if host and port.isdigit() and 0 < int(port) < 65536:
            return socket.AF_INET, (host, int(port))
    raise ValueError(f"address {text!r}; allowed: unix:/path/to.sock or tcp:HOST:PORT")


_DISTURBANCES = ("the disturbance channels handed on (default: every one the run's estimator "
                 "estimates)")


@dataclass(frozen=True)
class RemoteOptions(Options):
    """Options of the ``remote`` controller (``--option KEY=VALUE``); docs/wire-protocol.md."""

    component: ClassVar[str] = "remote"

    address: str = option("", "where the peer listens: unix:/path/to.sock or tcp:HOST:PORT "
                          "(required)")
    timeout_s: float = option(10.0, "the longest wait for one answer without --deadline-ms "
                              "(a silent peer aborts the run)", unit="s", above=0.0,
                              hi=MAX_TIMEOUT_S)
    connect_timeout_s: float = option(5.0, "the longest wait to connect", unit="s",
                                      above=0.0, hi=MAX_TIMEOUT_S)
    handshake_timeout_s: float = option(120.0, "from HELLO to WELCOME (the peer designs its "
                                        "controller in between)", unit="s", above=0.0,
                                        hi=MAX_TIMEOUT_S)
    controller: str = option("", "the controller the peer must run (its WELCOME's name); "
                             "empty: any")
    peer_options: dict[str, Any] = option({}, "options of the peer's controller, over the "
                                          "peer's own (the log records them)")
    disturbances: tuple[str, ...] | None = option(None, _DISTURBANCES,
                                                  choices=tuple(CHANNELS))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.address:
            raise OptionError(self.component, text="controller 'remote' needs --option "
                              "address=unix:/path/to.sock (or tcp:HOST:PORT): where `viper "
                              "serve-controller` listens")
        try:
            parse_address(self.address)
        except ValueError as e:
            raise self.refuse("address", self.address, str(e).split("allowed: ")[1]) from None

    def disturbance_asked(self) -> tuple[str, ...] | None:
        return self.disturbances

    def with_disturbance(self, channels: tuple[str, ...]) -> RemoteOptions:
        if self.disturbances is not None:
            return self
        return dataclasses.replace(self, disturbances=tuple(channels))


@dataclass(frozen=True)
class FmuOptions(Options):
    """Options of the ``fmu`` controller (``--option KEY=VALUE``); the FMU's variables are
    checked against the maneuver by :func:`controllers.fmu.precheck`."""

    component: ClassVar[str] = "fmu"

    path: str = option("", "the .fmu file: FMI 2.0, co-simulation (required)")
    parameters: dict[str, Any] = option({}, 'FMU parameters by name, set before '
                                        'initialisation, e.g. {"k_q": 0.5}')
    timeout_s: float = option(10.0, "the longest wait for one doStep when --deadline-ms runs "
                              "the FMU in a worker thread", unit="s", above=0.0,
                              hi=MAX_TIMEOUT_S)
    peer_options: dict[str, Any] = option({}, "options of the viper controller inside (its "
                                          "viper_context's)")
    disturbances: tuple[str, ...] | None = option(None, _DISTURBANCES,
                                                  choices=tuple(CHANNELS))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.path:
            raise OptionError(self.component, text="controller 'fmu' needs --option "
                              "path=CTRL.fmu (an FMI 2.0 co-simulation FMU)")
        p = Path(self.path)
        if not p.is_file():
            why = "is a folder" if p.is_dir() else "does not exist"
            raise OptionError(self.component, text=f"fmu path {self.path!r} {why}; allowed: "
                              "an .fmu file")
        for name, value in self.parameters.items():
            if not isinstance(value, bool | int | float | str):
                raise self.refuse(f"parameters.{name}", value, "a number, true or false, or "
                                  "a string")

    def disturbance_asked(self) -> tuple[str, ...] | None:
        return self.disturbances

    def with_disturbance(self, channels: tuple[str, ...]) -> FmuOptions:
        if self.disturbances is not None:
            return self
        return dataclasses.replace(self, disturbances=tuple(channels))
