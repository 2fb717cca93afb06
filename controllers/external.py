"""A controller outside this process (an FMU, a peer on a socket), stepped in lockstep.

The bridge sees an :class:`ExternalController` like any controller; what differs is that its
answer can be late. One policy, for every transport:

- Each control step is sent with a sequence number ``seq`` (the control step's index) and
  only an answer carrying that ``seq`` is taken as its command: a late answer to step k is
  never mistaken for the answer to step k+1.
- Without a deadline, :meth:`ExternalController.step` waits for the answer up to
  ``timeout_s`` (a peer that hangs ends the run as aborted, never the harness).
- With one (``viper run --deadline-ms``), :meth:`ExternalController.step_within` waits until
  the wall-clock budget of the step is spent and returns ``None`` if no answer came: the
  bridge holds the last command. The peer then *owes* that answer: the next steps are not
  sent until it arrives (a slow peer is never handed a queue), each waits for it within its
  own budget (and holds the command if it does not come), and when it comes it is discarded
  and logged as a ``deadline_miss`` event with its lateness. So a step costs at most its
  budget, whatever the peer does.

A transport (:class:`Transport`) only moves one step's input out and one answer back. The
step's timings are the controller's own account (:attr:`Diagnostics.timing_s`, logged under
the bridge's wall-clock key, never in ``extra``): ``round_trip``, from handing the step over
to its answer, and the transport's parts (a remote peer's own ``solve``, an FMU's
``do_step``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from controllers.wire import PeerError, PeerTimeout
from core.interfaces import ControlInput, Diagnostics


class Transport(Protocol):
    """Moves one control step to the controller and its answer back."""

    #: where the controller is, for messages ("unix:/tmp/c.sock", "CTRL.fmu")
    where: str

    def send(self, seq: int, inp: ControlInput) -> None:
        """Hand step ``seq`` over (returns at once, or after computing it if synchronous)."""
        ...

    def receive(self, deadline: float) -> tuple[int, np.ndarray, Diagnostics]:
        """The next answer (seq, command, diagnostics) before the ``time.monotonic``
        ``deadline``; :class:`PeerTimeout` if none, :class:`PeerError` if the peer broke."""
        ...

    def use_deadlines(self) -> None:
        """Called before the first step with a deadline: a transport that computes in the
        calling thread moves to a worker, so that it can be waited for with a timeout."""
        ...

    def close(self, outcome: dict) -> None:
        """End the session (BYE, fmi2Terminate), best effort."""
        ...


class ExternalController:
    """Lockstep with sequence numbers and deadlines over a :class:`Transport` (see the module
    docstring). ``events`` are logged with the first step (the handshake's account)."""

    def __init__(self, name: str, transport: Transport, timeout_s: float,
                 events: list[tuple[str, str]] | None = None) -> None:
        self.name = name
        self.transport = transport
        self.timeout_s = float(timeout_s)
        self._seq = 0
        self._owed: tuple[int, float, float] | None = None  # (seq, t_s, deadline monotonic)
        self._held = 0  # steps held while the owed answer is out
        self._pending: list[tuple] = list(events or [])
        self._deadlines = False
        self._clock: Callable[[], float] = time.monotonic

    def step(self, inp: ControlInput) -> tuple[np.ndarray, Diagnostics]:
        """Send the step, wait up to ``timeout_s`` for its answer."""
        seq = self._seq
        self._seq += 1
        t0 = time.perf_counter()
        self.transport.send(seq, inp)
        try:
            got, u, d = self.transport.receive(self._clock() + self.timeout_s)
        except PeerTimeout:
            raise PeerError(f"{self.where}: no answer to step {seq} (t = {inp.t_s:.3f} s) "
                            f"within {self.timeout_s:g} s") from None
        d.timing_s["round_trip"] = time.perf_counter() - t0
        if got != seq:
            raise PeerError(f"{self.where}: answered step {got} when step {seq} was asked")
        return u, self._with_pending(d)

    def step_within(self, inp: ControlInput, budget_s: float
                    ) -> tuple[np.ndarray | None, Diagnostics]:
        """The command for this step if it comes within ``budget_s`` of wall clock, else
        None (hold the last command); see the module docstring."""
        if not self._deadlines:
            self.transport.use_deadlines()
            self._deadlines = True
        deadline = self._clock() + budget_s
        seq = self._seq
        self._seq += 1
        if self._owed is not None and not self._await_owed(deadline, seq, inp.t_s):
            self._held += 1
            return None, self._with_pending(Diagnostics(status="deadline_miss"))
        t0 = time.perf_counter()
        self.transport.send(seq, inp)
        try:
            got, u, d = self.transport.receive(deadline)
        except PeerTimeout:
            self._owed, self._held = (seq, inp.t_s, deadline), 1
            return None, self._with_pending(Diagnostics(status="deadline_miss"))
        d.timing_s["round_trip"] = time.perf_counter() - t0
        if got != seq:
            raise PeerError(f"{self.where}: answered step {got} when step {seq} was asked")
        return u, self._with_pending(d)

    def _await_owed(self, deadline: float, seq: int, t_s: float) -> bool:
        """Wait for the owed answer until ``deadline``: True once it came (and was logged)."""
        owed_seq, owed_t, owed_deadline = self._owed  # type: ignore[misc]
        try:
            got, _, _ = self.transport.receive(deadline)
        except PeerTimeout:
            return False
        arrived = self._clock()
        if got != owed_seq:
            raise PeerError(f"{self.where}: answered step {got} when step {owed_seq} was owed")
        self._late(owed_seq, owed_t, arrived - owed_deadline, self._held)
        self._owed, self._held = None, 0
        return True

    def _late(self, seq: int, t_s: float, lateness_s: float | None, held: int) -> None:
        # how late is the field lateness_s only: the text stays the same from run to run
        late = "never answered" if lateness_s is None else "answered after its deadline"
        self._pending.append(("deadline_miss", f"step {seq} (t = {t_s:.3f} s) {late}; the "
                              f"last command was held for {held} control step(s)",
                              {"step": seq, "t_step_s": t_s, "held_steps": held,
                               "lateness_s": lateness_s}))

    def _with_pending(self, d: Diagnostics) -> Diagnostics:
        if self._pending:
            d.events = [*self._pending, *d.events]
            self._pending = []
        return d

    @property
    def where(self) -> str:
        return f"{self.name} controller at {self.transport.where}"

    def close(self, outcome: dict) -> list[tuple]:
        """End the session; the events still to log (an answer owed and never given)."""
        if self._owed is not None:
            seq, t_s, _ = self._owed
            self._late(seq, t_s, None, self._held)
            self._owed = None
        try:
            self.transport.close(outcome)
        except Exception as e:  # closing must not hide how the run ended
            self._pending.append(("controller_close_failed", f"{type(e).__name__}: {e}"))
        out, self._pending = self._pending, []
        return out
