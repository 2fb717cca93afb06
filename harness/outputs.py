"""Where commands write: one way to check an output path and make its folders.

Every command that writes (a run's log and .rrd, replay's .rrd, a plot, a recovered log, a
study's folder) checks its path here before any work, so a path that cannot be written is
refused at once in one line naming it (exit 2 at the command line), never by a traceback
after the work: a file path that is a folder, a path under a regular file, a folder that
cannot be written. :func:`check_file` / :func:`check_folder` only look (a file is created in the
nearest existing folder and removed, to know it is writable); :func:`make_parents` /
:func:`make_folder` create the missing folders, so a command creates them only when it is
about to write, and a refused run leaves nothing behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that cannot be written; the message names it and why."""


def _existing_ancestor(p: Path) -> Path:
    """The nearest of ``p``'s parents that exists (``p`` itself not included)."""
    for a in p.absolute().parents:
        if a.exists():
            return a
    return Path(p.absolute().anchor)


def _writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder``: tried for real (and removed), because
    root passes access(2) everywhere but on a read-only mount, and /proc refuses anyway."""
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def _check_ancestor(p: Path, what: str) -> None:
    a = _existing_ancestor(p)
    if not a.is_dir():
        raise OutputPathError(f"{what} {str(p)!r} lies under {str(a)!r}, which is a file, "
                              "not a folder; allowed: a path in a folder")
    if not _writable(a):
        raise OutputPathError(f"{what} {str(p)!r}: folder {str(a)!r} is not writable")


def check_file(path: str | os.PathLike[str], what: str = "output file",
               suffix: str = "") -> Path:
    """``path`` as a Path if a file can be written there (its folders may be missing), else
    :class:`OutputPathError`. Creates nothing. ``suffix`` shapes the example in the message."""
    p = Path(path)
    if str(path) == "":
        raise OutputPathError(f"{what} path is empty; allowed: a file path")
    if p.is_dir():
        raise OutputPathError(f"{what} {str(p)!r} is a folder; allowed: a file path, "
                              f"e.g. {str(p / ('out' + suffix))!r}")
    _check_ancestor(p, what)
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"{what} {str(p)!r} exists and is not writable")
    return p


def check_folder(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """``path`` as a Path if it is, or can become, a writable folder; else
    :class:`OutputPathError`. Creates nothing."""
    p = Path(path)
    if str(path) == "":
        raise OutputPathError(f"{what} path is empty; allowed: a folder path")
    if p.exists():
        if not p.is_dir():
            raise OutputPathError(f"{what} {str(p)!r} is a file, not a folder")
        if not _writable(p):
            raise OutputPathError(f"{what} {str(p)!r} is not writable")
        return p
    _check_ancestor(p, what)
    return p


def _mkdir(folder: Path, what: str, p: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputPathError(f"{what} {str(p)!r}: cannot write in {str(folder)!r} "
                              f"({e.strerror or e})") from None


def make_parents(path: str | os.PathLike[str], what: str = "output file",
                 suffix: str = "") -> Path:
    """:func:`check_file`, then create the file's missing folders; returns the path."""
    p = check_file(path, what, suffix)
    _mkdir(p.parent, what, p)
    return p


def make_folder(path: str | os.PathLike[str], what: str = "output folder") -> Path:
    """:func:`check_folder`, then create the folder (and its parents); returns the path."""
    p = check_folder(path, what)
    _mkdir(p, what, p)
    return p
