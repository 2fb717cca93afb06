"""Maneuvers and faults are TOML files: shipped ones by name, a user's own by path."""

from __future__ import annotations

import math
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
    elif not path.is_file():
        raise ValueError(f"{kind} file {str(path)!r} is not a file (a folder?)")
    return path


def read_toml(name_or_path: str, folder: Path, kind: str) -> tuple[dict, str]:
    """The parsed table and its path: ``name_or_path`` is a shipped name or a ``.toml`` path
    (:func:`find_toml`)."""
    path = find_toml(name_or_path, folder, kind)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8")), str(path)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{kind} file {str(path)!r} is not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{kind} file {str(path)!r} is not UTF-8 text (TOML)") from None
    except OSError as e:
        raise ValueError(f"{kind} file {str(path)!r} cannot be read: {e.strerror}") from None


def number(raw: object, where: str, key: str, *, minimum: float | None = None) -> float:
    """A finite number from a data file (TOML ints and floats; not booleans, not text), or a
    ValueError naming the file, the key and the value."""
    if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
        raise ValueError(f"{where}: {key} = {raw!r}; allowed: a finite number")
    if minimum is not None and not raw >= minimum:
        raise ValueError(f"{where}: {key} = {raw!r}; allowed: >= {minimum:g}")
    return float(raw)


def table(raw: object, where: str, key: str) -> dict:
    """A TOML table (dict), or a ValueError naming the file and the key."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: {key} = {raw!r}; allowed: a table ([{key}])")
    return raw
