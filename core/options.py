"""Typed options of a controller or an estimator: one frozen dataclass per component.

Each field is declared with :func:`option`: its default, a one-line help, its unit, and the
range or the choices that bound it (every number has a range that bounds the work it asks
for: ``sqp_iters = 1000000`` is refused, not flown). :class:`Options` checks and normalises
every field when an instance is made (lists become tuples, an object of a nested component's
options its class), so an instance is valid however it was made; :meth:`Options.from_dict`
reads the JSON-shaped dicts that ``viper run --option KEY=VALUE``, a campaign spec or a study
give, and refuses an unknown key by name with the nearest known one. Every refusal is one
line, an :class:`OptionError` (a ``ValueError``)::

    nmpc option "N" = 1.5; allowed: an integer 2..200
    unknown nmpc option "sqp_iter" (did you mean "sqp_iters"?); allowed: N, dt_s, ...

:meth:`Options.describe` says the same as plain data (name, type, default, unit, range or
choices, help) for ``viper list --json`` and ``viper run --help``.

An option that follows from others (the NMPC's input blocks from its horizon) takes ``None``
as its default, filled in by the class's ``__post_init__``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self

#: Items of a list option at most (a JSON list on the command line is not a data file).
MAX_ITEMS = 100_000


class OptionError(ValueError):
    """A refused option, one line: the component, the option's name (dotted inside a nested
    object: ``fd.window``), its value and what is allowed; or, for a check of its own, a
    class's ``text``."""

    def __init__(self, component: str, key: str = "", detail: str = "", *,
                 unknown: bool = False, text: str | None = None) -> None:
        self.component, self.key, self.detail, self.unknown, self.text = (
            component, key, detail, unknown, text)
        if text is not None:
            message = text
        elif unknown:
            message = f'unknown {component} option "{key}"{detail}'
        else:
            message = f'{component} option "{key}" = {detail}'
        super().__init__(message)

    def renamed(self, component: str, prefix: str = "") -> OptionError:
        """The same refusal as the component ``component`` says it (``prefix``: the field
        that holds the nested object)."""
        if self.text is not None:
            return self
        detail = self.detail.replace('did you mean "', f'did you mean "{prefix}', 1)
        return OptionError(component, prefix + self.key, detail, unknown=self.unknown)


def option(default: Any, help: str, *, unit: str = "", lo: float | None = None,
           hi: float | None = None, above: float | None = None,
           choices: tuple[Any, ...] | None = None) -> Any:
    """A field of an :class:`Options` class.

    ``lo``, ``hi``: inclusive bounds of a number (of every number of a list); ``above``: an
    exclusive lower bound (``> 0``); ``choices``: the values a string or a number (every item
    of a list) may take. A dict default is copied for each instance.
    """
    meta = {"help": help, "unit": unit, "lo": lo, "hi": hi, "above": above,
            "choices": None if choices is None else tuple(choices)}
    if isinstance(default, dict):
        return dataclasses.field(default_factory=lambda: dict(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class Options:
    """The base of every component's options (see the module docstring). A subclass sets
    ``component`` (the name its messages use unless :meth:`from_dict` is given another) and
    declares its fields with :func:`option`; its own ``__post_init__`` (checks across fields,
    derived options) calls this one first."""

    component: ClassVar[str] = "component"

    def __post_init__(self) -> None:
        hints = _hints(type(self))
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            try:
                object.__setattr__(self, f.name, _coerce(v, hints[f.name], f.metadata))
            except _Bad as e:
                raise self.refuse(f.name, v, e.allowed) from None
            except OptionError as e:  # a nested object's refusal, named from this one
                raise e.renamed(self.component, f"{f.name}.") from None

    # ------------------------------------------------------------------------ making one
    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, *, name: str | None = None) -> Self:
        """An instance from JSON-shaped data (lists for tuples, objects for nested options).
        An unknown key, a wrong type, a number out of range or a value not among the choices
        is refused in one line; ``name``: the component as messages name it (a registry
        entry's, e.g. ``smpc``; default: the class's ``component``)."""
        if d is not None and not isinstance(d, Mapping):
            raise OptionError(name or cls.component, text=f"{name or cls.component} options "
                              f"{_show(d)}; allowed: an object of options")
        d = dict(d or {})
        known = [f.name for f in dataclasses.fields(cls)]
        try:
            for key in d:
                if key not in known:
                    near = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
                    hint = f' (did you mean "{near[0]}"?)' if near else ""
                    allowed = ", ".join(known) or f"none ({name or cls.component} takes none)"
                    raise OptionError(cls.component, str(key), f"{hint}; allowed: {allowed}",
                                      unknown=True)
            return cls(**d)
        except OptionError as e:
            if name is not None:
                raise e.renamed(name) from None
            raise

    @classmethod
    def of(cls, value: Options | Mapping[str, Any] | None) -> Self:
        """``value`` as this class: an instance as it is, a dict read by :meth:`from_dict`,
        None the defaults."""
        if isinstance(value, cls):
            return value
        if isinstance(value, Options):
            raise TypeError(f"{cls.__name__} from {type(value).__name__}")  # a caller's bug
        return cls.from_dict(value)

    @classmethod
    def defaults_for(cls, airframe: str) -> dict[str, Any]:
        """Defaults for the plant's airframe over the class's own (a design's tuning), under
        a registry entry's and the user's: none unless a class says."""
        return {}

    def refuse(self, key: str, value: Any, allowed: str) -> OptionError:
        """The one-line refusal of ``key = value`` (for a subclass's checks across fields)."""
        return OptionError(self.component, key, f"{_show(value)}; allowed: {allowed}")

    # ------------------------------------------------------------------------ reading one
    def to_dict(self) -> dict[str, Any]:
        """The values as JSON-shaped data (tuples as lists, nested options as objects)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """Every option as plain data: name, type, default, unit, range or choices, help (an
        object of a nested component's options lists those under ``options``)."""
        hints = _hints(cls)
        out = []
        for f in dataclasses.fields(cls):
            tp, meta = hints[f.name], f.metadata
            default = (f.default_factory() if f.default_factory is not dataclasses.MISSING
                       else f.default)
            d: dict[str, Any] = {"name": f.name, "type": _allowed(tp, {}),
                                 "default": _plain(default), "unit": meta.get("unit", ""),
                                 "help": meta.get("help", "")}
            rng = _range_text(meta, _number_type(tp) is int)
            if rng:
                d["range"] = rng
            if meta.get("choices") is not None:
                d["choices"] = list(meta["choices"])
            nested = next((a for a in (tp, *typing.get_args(tp)) if _is_options(a)), None)
            if nested is not None:
                d["options"] = nested.describe()
            out.append(d)
        return out

    # ------------------------------------------------------------- disturbance channels
    def disturbance_asked(self) -> tuple[str, ...] | None:
        """A controller's: the disturbance channels it reads from its estimator
        (:mod:`core.channels`); None: every one the estimator estimates; () (the default):
        none."""
        return ()

    def with_disturbance(self, channels: tuple[str, ...]) -> Self:
        """A controller's: these options with the channels it reads resolved to
        ``channels`` (what its estimator estimates), where it asked for all of them."""
        return self

    def disturbance_estimated(self, sensors: str) -> tuple[str, ...]:
        """An estimator's: the disturbance channels it estimates with the sensor preset
        ``sensors`` (default: none)."""
        return ()


@dataclass(frozen=True)
class NoOptions(Options):
    """The options of a component that takes none (hold, passthrough)."""

    component: ClassVar[str] = "this component"


def describe_lines(cls: type[Options], indent: str = "  ") -> list[str]:
    """``cls``'s options as lines of text, one each (``viper run --help``'s epilog)."""
    lines = []
    for d in cls.describe():
        bound = d.get("range") or ", ".join(map(str, d.get("choices", ())))
        unit = f" {d['unit']}" if d["unit"] else ""
        lines.append(f"{indent}{d['name']} = {json.dumps(d['default'])}"
                     f" ({(bound + unit) if bound else (d['unit'] or d['type'])}): {d['help']}")
    return lines


# ------------------------------------------------------------------------------ checks
class _Bad(Exception):
    """Raised inside the checks with what is allowed; becomes an :class:`OptionError`."""

    def __init__(self, allowed: str) -> None:
        super().__init__(allowed)
        self.allowed = allowed


def _show(v: Any) -> str:
    """A value as a message shows it (Python's repr, cut short)."""
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_options(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, Options)


def _range_text(meta: Mapping[str, Any], integer: bool) -> str:
    lo, hi, above = meta.get("lo"), meta.get("hi"), meta.get("above")

    def fmt(x: float) -> str:
        return str(int(x)) if integer else f"{x:g}"

    if above is not None:
        return f"> {fmt(above)}" + ("" if hi is None else f" and <= {fmt(hi)}")
    if lo is not None and hi is not None:
        return f"{fmt(lo)}..{fmt(hi)}"
    if lo is not None:
        return f">= {fmt(lo)}"
    if hi is not None:
        return f"<= {fmt(hi)}"
    return ""


def _allowed(tp: Any, meta: Mapping[str, Any]) -> str:
    """What a value of type ``tp`` within ``meta``'s bounds may be, in words."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    choices = meta.get("choices")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_allowed(a, meta) for a in args)
    if tp is type(None):
        return "null"
    if tp is Any:
        return "any value"
    if tp is bool:
        return "true or false"
    if tp in (int, float):
        if choices is not None:
            return "one of " + ", ".join(map(str, choices))
        rng = _range_text(meta, tp is int)
        return ("an integer" if tp is int else "a number") + (f" {rng}" if rng else "") + unit
    if tp is str:
        return "a string" if choices is None else "one of " + ", ".join(choices)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return "a list of " + _plural(_allowed(args[0], meta))
        return f"a list of {len(args)}: " + ", ".join(_allowed(a, meta) for a in args)
    if tp is dict or origin in (dict, Mapping):
        if len(args) == 2 and args[1] is not Any:
            return "an object of " + _plural(_allowed(args[1], meta))
        return "an object"
    if _is_options(tp):
        return f"an object of {tp.component} options"
    return str(tp)


def _plural(text: str) -> str:
    for one, many in (("an integer", "integers"), ("a number", "numbers"),
                      ("a string", "strings"), ("an object", "objects"), ("a list", "lists"),
                      ("one of ", "values among "), ("true or false", "true or false values")):
        if text.startswith(one):
            return many + text[len(one):]
    return text


def _coerce(v: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    """``v`` checked against ``tp`` and ``meta``'s bounds, in its normal form (tuples for
    lists, an :class:`Options` for an object of options); :class:`_Bad` if it is not one."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        for a in args:
            try:
                return _coerce(v, a, meta)
            except _Bad:
                continue
        raise _Bad(_allowed(tp, meta))
    if tp is type(None):
        if v is not None:
            raise _Bad("null")
        return None
    if tp is Any:
        return v
    if tp is bool:
        if not isinstance(v, bool):
            raise _Bad(_allowed(tp, meta))
        return v
    if tp in (int, float):
        return _number(v, tp, meta)
    if tp is str:
        choices = meta.get("choices")
        if not isinstance(v, str) or (choices is not None and v not in choices):
            raise _Bad(_allowed(tp, meta))
        return v
    if origin is tuple:
        if hasattr(v, "tolist") and not isinstance(v, str | bytes):  # a numpy array
            v = v.tolist()
        variadic = len(args) == 2 and args[1] is Ellipsis
        if not isinstance(v, list | tuple) or (not variadic and len(v) != len(args)):
            raise _Bad(_allowed(tp, meta))
        if len(v) > MAX_ITEMS:
            raise _Bad(f"{_allowed(tp, meta)}, at most {MAX_ITEMS} of them")
        items = [args[0]] * len(v) if variadic else args
        try:
            return tuple(_coerce(x, a, meta) for x, a in zip(v, items, strict=True))
        except _Bad:
            raise _Bad(_allowed(tp, meta)) from None
    if tp is dict or origin in (dict, Mapping):
        if not isinstance(v, Mapping) or not all(isinstance(k, str) for k in v):
            raise _Bad(_allowed(tp, meta))
        if len(args) != 2 or args[1] is Any:
            return dict(v)
        try:
            return {k: _coerce(x, args[1], meta) for k, x in v.items()}
        except _Bad:
            raise _Bad(_allowed(tp, meta)) from None
    if _is_options(tp):
        if isinstance(v, tp):
            return v
        if not isinstance(v, Mapping):
            raise _Bad(_allowed(tp, meta))
        return tp.from_dict(v)
    raise TypeError(f"option type {tp!r} is not one Options checks")  # a bug in a class


def _number(v: Any, tp: type, meta: Mapping[str, Any]) -> float | int:
    ok = (isinstance(v, numbers.Integral) if tp is int else isinstance(v, numbers.Real))
    if not ok or isinstance(v, bool) or not math.isfinite(v):
        raise _Bad(_allowed(tp, meta))
    lo, hi, above, choices = (meta.get(k) for k in ("lo", "hi", "above", "choices"))
    if ((lo is not None and v < lo) or (hi is not None and v > hi)
            or (above is not None and not v > above)
            or (choices is not None and v not in choices)):
        raise _Bad(_allowed(tp, meta))
    return int(v) if tp is int else float(v)


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _number_type(tp: Any) -> Any:
    """int or float: the numbers of ``tp`` (also inside lists and optionals), else None."""
    if tp in (int, float):
        return tp
    for a in typing.get_args(tp):
        inner = _number_type(a)
        if inner is not None:
            return inner
    return None


def _plain(v: Any) -> Any:
    if isinstance(v, Options):
        return v.to_dict()
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # JSON has no infinity: "inf"
    return v
