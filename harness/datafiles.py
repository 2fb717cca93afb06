"""Maneuvers and faults are TOML files: shipped ones by name, a user's own by path."""

from __future__ import annotations

import tomllib
from pathlib import Path


def shipped(folder: Path) -> list[str]:
    """Names of the shipped files in ``folder`` (without ``.toml``)."""
    return sorted(p.stem for p in folder.glob("*.toml"))


def find_toml(name_or_path: str, folder: Path, kind: str) -> Path:
    """The file ``name_or_path`` names: a shipped one in ``folder`` by name, or a ``.toml`` path.

    Errors name the value and what is allowed; ``kind`` ("maneuver", "fault") words them.
    """
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = folder / f"{name_or_path}.toml"
        if not path.exists():
            raise ValueError(f"unknown {kind} {name_or_path!r}; allowed: "
                             f"{', '.join(shipped(folder))} or a path to a .toml {kind} file")
    elif not path.exists():
        raise ValueError(f"{kind} file {str(path)!r} does not exist")
    return path


def read_toml(name_or_path: str, folder: Path, kind: str) -> tuple[dict, str]:
    """The parsed table and its path: ``name_or_path`` is a shipped name or a ``.toml`` path
    (:func:`find_toml`)."""
    path = find_toml(name_or_path, folder, kind)
    try:
        return tomllib.loads(path.read_text()), str(path)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{kind} file {str(path)!r} is not valid TOML: {e}") from None
