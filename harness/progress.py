"""Progress for long work (sweeps, studies, campaigns, training, benchmarks): one place.

A tqdm bar on a terminal (stderr), with the running counts a caller gives it; nothing when
stderr is not a terminal (scripts, CI, pipes), so logs of long jobs stay clean. Use it as
``for item in progress(items, "e_th sweep"): ...`` or, when the work is not a loop over a
sequence, ``with bar(total, "campaign") as b: ...; b.update(1); b.set_postfix(ok=3)``.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def enabled() -> bool:
    """Whether bars are drawn: stderr is a terminal."""
    return sys.stderr.isatty()


def bar(total: int | None, desc: str, unit: str = "run") -> tqdm:
    """A progress bar over ``total`` units (disabled when stderr is not a terminal)."""
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled(), leave=False,
                dynamic_ncols=True)


def progress(items: Iterable[T], desc: str, total: int | None = None,
             unit: str = "run") -> Iterator[T]:
    """``items`` with a progress bar while they are consumed."""
    total = total if total is not None else (len(items) if hasattr(items, "__len__") else None)
    with bar(total, desc, unit) as b:
        for x in items:
            yield x
            b.update(1)
