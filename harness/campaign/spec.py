"""Campaign specs: a base run and what varies, as data (TOML), shipped by name like maneuvers.

A spec names a base run and what varies around it: a grid (every combination of some lists)
and seeded random draws, each over the same parameters::

    name = "smoke"
    description = "a dozen short LQR pull-ups"
    repeats = 1                      # fly each run this many times (compute statistics)

    [base]                           # every run starts from this (RunConfig's defaults else)
    maneuver = "pullup"
    controller = "lqr"
    duration_s = 2.0

    [grid]                           # a full factorial: 3 x 2 = 6 points
    vt_fps = [450.0, 500.0, 550.0]
    alt_ft = [10000.0, 20000.0]

    [random]                         # seeded draws: the same `draws` at every grid point
    draws = 2
    rng_seed = 2026
    seed = {integers = [0, 999999]}  # the run's sensor-noise and turbulence seed
    wind_north_fps = {uniform = [-20.0, 20.0]}

Draws: ``uniform = [lo, hi]``, ``normal = [mean, sd]``, ``integers = [lo, hi]`` (both ends
included), ``choice = [a, b, ...]``. Every grid point gets the same draws (common random
numbers: two controllers of a grid meet the same noise, faults and wind), and each parameter
draws from its own stream (seeded by ``rng_seed`` and its name), so adding one leaves the
others' draws alone.

The parameters (:data:`PARAMS`; the same keys in ``base``, ``grid`` and ``random``), in the
units their names carry: names (``maneuver``, ``controller``, ``plant``, ``sensors``,
``estimator``, ``fault``: a shipped name or a path), the trim (``vt_fps``, ``alt_ft``), the
target (``target_deg``), ``duration_s``, ``seed``, the rates, steady wind
(``wind_north_fps``...), a 1-cos gust (``gust_north_fps``..., ``gust_start_s``,
``gust_duration_s``), ``turbulence`` (0..7), the plant-side moment disturbance that no
controller models (``moment_roll_lbsft``, ``moment_pitch_lbsft``, ``moment_yaw_lbsft``: the
model mismatch the JSBSim plant offers), any controller or estimator option
(``controller_options.KEY``, ``estimator_options.KEY``), and a fault made from parameters:
``fault.kind`` = "stall" (from ``fault.start_s`` the ``fault.bound`` limit of
``fault.surface`` moves, over ``fault.ramp_s``, from its stop towards zero by the share
``fault.severity`` of the travel, until ``fault.end_s`` if given) or "stuck" (the surface held
from ``fault.start_s`` at ``fault.position_deg``, else where it is). Defaults: elevator,
lower bound (trailing edge up, which a pull-up needs), ramp 0.3 s, no end.

A bad spec is refused with one line naming the key and what is allowed.
"""

from __future__ import annotations

import itertools
import json
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aircraft.states import INPUT_NAMES, U_MAX, U_MIN, input_index
from harness.datafiles import read_toml, shipped

SHIPPED_DIR = Path(__file__).resolve().parent.parent / "campaigns"
#: `viper campaign report DIR` takes this word where a spec goes: no spec may be named so.
RESERVED = ("report",)


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise TypeError("a finite number")
    return float(v)


def _integer(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError("an integer")
    return int(v)


def _text(v: Any) -> str:
    if not isinstance(v, str) or not v:
        raise TypeError("a non-empty string")
    return v


def _one_of(*allowed: str) -> Callable[[Any], str]:
    def check(v: Any) -> str:
        if v not in allowed:
            raise TypeError(f"one of {', '.join(allowed)}")
        return str(v)
    return check


def _turbulence(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 7:
        raise TypeError("an integer 0..7 (JSBSim milspec severity)")
    return int(v)


def _severity(v: Any) -> float:
    x = _number(v)
    if not 0.0 <= x <= 1.0:
        raise TypeError("a share of the surface's travel, 0..1")
    return x


def _any(v: Any) -> Any:
    return v


#: Every parameter a spec may set or vary: name -> check (returns the value as the run needs
#: it, raises TypeError naming what is allowed).
PARAMS: dict[str, Callable[[Any], Any]] = {
    "maneuver": _text, "controller": _text, "plant": _text, "sensors": _text,
    "estimator": _text, "fault": _text,
    "duration_s": _number, "vt_fps": _number, "alt_ft": _number, "target_deg": _number,
    "seed": _integer, "plant_rate_hz": _number, "control_period_s": _number,
    "delay_periods": _integer,
    "wind_north_fps": _number, "wind_east_fps": _number, "wind_down_fps": _number,
    "gust_north_fps": _number, "gust_east_fps": _number, "gust_down_fps": _number,
    "gust_start_s": _number, "gust_duration_s": _number, "turbulence": _turbulence,
    "moment_roll_lbsft": _number, "moment_pitch_lbsft": _number, "moment_yaw_lbsft": _number,
    "fault.kind": _one_of("stall", "stuck"), "fault.surface": _one_of(*INPUT_NAMES),
    "fault.bound": _one_of("lower", "upper"), "fault.start_s": _number,
    "fault.end_s": _number, "fault.ramp_s": _number, "fault.severity": _severity,
    "fault.position_deg": _number,
}
#: Prefixes of the open-ended parameters: any option of the controller or the estimator.
OPTION_PREFIXES = ("controller_options.", "estimator_options.")
_INT_PARAMS = {k for k, f in PARAMS.items() if f in (_integer, _turbulence)}
_WIND_AXES = {"north": 0, "east": 1, "down": 2}
_MOMENT_AXES = {"roll": 0, "pitch": 1, "yaw": 2}
DISTRIBUTIONS = ("uniform", "normal", "integers", "choice")
TOP_KEYS = ("name", "description", "repeats", "base", "grid", "random")


@dataclass(frozen=True)
class Spec:
    """A campaign: its runs' parameters (flat, :data:`PARAMS`' keys) in the order they fly."""

    name: str
    description: str
    source: str
    runs: tuple[dict[str, Any], ...]
    varied: tuple[str, ...]  # the parameters the grid and the draws set
    repeats: int = 1

    def configs(self) -> list[dict[str, Any]]:
        """One RunConfig as data per run and repeat (:func:`to_config`; ``"repeat"`` set)."""
        return [{**to_config(p), "repeat": r} for p in self.runs for r in range(self.repeats)]

    def params(self) -> list[dict[str, Any]]:
        """The varied parameters of each run and repeat, in :meth:`configs`' order."""
        return [{k: p[k] for k in self.varied if k in p}
                for p in self.runs for _ in range(self.repeats)]


def available() -> list[str]:
    """Names of the shipped campaign specs."""
    return shipped(SHIPPED_DIR)


def load(name_or_path: str) -> Spec:
    """A shipped spec by name, or any spec file by path."""
    data, source = read_toml(name_or_path, SHIPPED_DIR, "campaign spec")
    return parse(data, source, default_name=Path(source).stem)


class SpecError(ValueError):
    """A bad spec: one line naming the key."""


def _key_ok(key: str) -> bool:
    return key in PARAMS or any(key.startswith(p) and len(key) > len(p)
                                for p in OPTION_PREFIXES)


def _flatten(table: dict, is_leaf: Callable[[Any], bool], prefix: str = "") -> dict[str, Any]:
    """Nested tables as dotted keys (``fault.start_s``), down to the leaves ``is_leaf`` says;
    a quoted dotted key ("fault.start_s") and a nested one come out alike."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not is_leaf(v):
            out.update(_flatten(v, is_leaf, key + "."))  # {} adds nothing
        else:
            out[key] = v
    return out


def _check(where: str, key: str, value: Any) -> Any:
    if not _key_ok(key):
        raise SpecError(f"{where}: unknown key {key!r}; allowed: {', '.join(PARAMS)}, "
                        f"controller_options.KEY, estimator_options.KEY")
    check = PARAMS.get(key, _any)
    try:
        return check(value)
    except TypeError as e:
        raise SpecError(f"{where}: {key} = {value!r}; allowed: {e}") from None


def _is_draw(v: Any) -> bool:
    return isinstance(v, dict) and len(v) == 1 and next(iter(v)) in DISTRIBUTIONS


def _draws(where: str, key: str, dist: Any, seed: int, n: int) -> list[Any]:
    """``n`` draws of ``key`` from its own stream, each checked as the parameter's value."""
    if not _is_draw(dist):
        raise SpecError(f"{where}: {key} = {dist!r}; allowed: one of "
                        f"{{{' | '.join(f'{d} = [...]' for d in DISTRIBUTIONS)}}}")
    kind, args = next(iter(dist.items()))
    rng = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(key.encode())]))
    bad = SpecError(f"{where}: {key} = {dist!r}; allowed: uniform = [lo, hi], normal = [mean, "
                    "sd >= 0], integers = [lo, hi] (integers, both included), choice = [a, ...]")
    if not isinstance(args, list) or not args:
        raise bad
    if kind == "choice":
        values = [args[i] for i in rng.integers(0, len(args), n)]
    else:
        if len(args) != 2 or any(isinstance(a, bool) or not isinstance(a, int | float)
                                 for a in args):
            raise bad
        lo, hi = args
        if kind == "uniform" and lo <= hi:
            values = rng.uniform(lo, hi, n).tolist()
        elif kind == "normal" and hi >= 0:
            values = rng.normal(lo, hi, n).tolist()
        elif kind == "integers" and isinstance(lo, int) and isinstance(hi, int) and lo <= hi:
            values = rng.integers(lo, hi, n, endpoint=True).tolist()
        else:
            raise bad
        if key in _INT_PARAMS and kind != "integers":
            raise SpecError(f"{where}: {key} is an integer; draw it with integers = [lo, hi] "
                            "or choice = [...]")
    return [_check(where, key, v) for v in values]


def parse(data: dict, source: str = "campaign spec", default_name: str = "campaign") -> Spec:
    """Build a :class:`Spec` from the parsed TOML table, checking every key and value."""
    where = source
    for k in data:
        if k not in TOP_KEYS:
            raise SpecError(f"{where}: unknown key {k!r}; allowed: {', '.join(TOP_KEYS)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or name in RESERVED:
        raise SpecError(f"{where}: name = {name!r}; allowed: a non-empty string other than "
                        f"{', '.join(RESERVED)}")
    repeats = data.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise SpecError(f"{where}: repeats = {repeats!r}; allowed: an integer >= 1")
    for section in ("base", "grid", "random"):
        if not isinstance(data.get(section, {}), dict):
            raise SpecError(f"{where}: {section} must be a table ([{section}])")
    base = {k: _check(f"{where}: base", k, v)
            for k, v in _flatten(data.get("base", {}), lambda v: False).items()}

    grid = _flatten(data.get("grid", {}), lambda v: False)
    axes: dict[str, list[Any]] = {}
    for k, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SpecError(f"{where}: grid.{k} = {values!r}; allowed: a non-empty list of "
                            "values")
        axes[k] = [_check(f"{where}: grid", k, v) for v in values]
    points = [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]

    rand = dict(data.get("random", {}))
    draws = rand.pop("draws", 1)
    rng_seed = rand.pop("rng_seed", 0)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise SpecError(f"{where}: random.draws = {draws!r}; allowed: an integer >= 1")
    if isinstance(rng_seed, bool) or not isinstance(rng_seed, int) or rng_seed < 0:
        raise SpecError(f"{where}: random.rng_seed = {rng_seed!r}; allowed: an integer >= 0")
    # a leaf is a draw, or anything meant as one (a table of lists: {gauss = [0, 1]})
    rand = _flatten(rand, lambda v: _is_draw(v) or (bool(v) and not any(
        isinstance(x, dict) for x in v.values())))
    for k in rand:
        if k in axes:
            raise SpecError(f"{where}: {k} is both in grid and random; allowed: one of them")
    if not rand:
        draws = 1  # nothing drawn: more draws would be the same runs again
    drawn = {k: _draws(f"{where}: random", k, d, rng_seed, draws) for k, d in rand.items()}

    runs = []
    for point in points:
        for j in range(draws):
            run = {**base, **point, **{k: v[j] for k, v in drawn.items()}}
            try:
                to_config(run)
            except SpecError as e:
                raise SpecError(f"{where}: run {len(runs)} ({_short(point)}): {e}") from None
            runs.append(run)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"{where}: description must be a string")
    return Spec(name, description, source, tuple(runs), (*axes, *rand), repeats)


def _short(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items()) or "base"


# --------------------------------------------------------------------- parameters -> RunConfig
def fault_table(params: dict[str, Any]) -> dict[str, Any] | None:
    """The fault schedule (as a fault TOML's table) the ``fault.*`` parameters make, or None."""
    fp = {k[len("fault."):]: v for k, v in params.items() if k.startswith("fault.")}
    if not fp:
        return None
    kind = fp.get("kind")
    if kind is None:
        raise SpecError(f"fault.{next(iter(fp))} needs fault.kind (stall or stuck)")
    allowed = {"stall": {"kind", "surface", "bound", "start_s", "end_s", "ramp_s", "severity"},
               "stuck": {"kind", "surface", "start_s", "end_s", "position_deg"}}[kind]
    extra = sorted(fp.keys() - allowed)
    if extra:
        raise SpecError(f"fault.{extra[0]} does not apply to fault.kind = {kind!r}; allowed: "
                        f"{', '.join(f'fault.{k}' for k in sorted(allowed))}")
    surface = fp.get("surface", "elevator")
    start = fp.get("start_s", 0.0)
    end = fp.get("end_s")
    if end is not None and not end > start:
        raise SpecError(f"fault.end_s = {end} must be after fault.start_s = {start}")
    if kind == "stuck":
        where = (f"at {fp['position_deg']:g} deg" if "position_deg" in fp
                 else "where it is")
        stuck = {"surface": surface, "start_s": start, **({"end_s": end} if end else {}),
                 **({"position_deg": fp["position_deg"]} if "position_deg" in fp else {})}
        return {"name": f"{surface}-stuck", "description": f"{surface} stuck {where} from "
                f"{start:g} s", "stuck": [stuck]}
    if "severity" not in fp:
        raise SpecError("fault.kind = 'stall' needs fault.severity (0..1)")
    bound = fp.get("bound", "lower")
    ramp = fp.get("ramp_s", 0.3)
    if not ramp > 0:
        raise SpecError(f"fault.ramp_s = {ramp}; allowed: > 0 s")
    i = input_index(surface)
    scale = 1.0 if surface == "throttle" else 180.0 / math.pi
    stop = float((U_MIN if bound == "lower" else U_MAX)[i]) * scale
    level = stop * (1.0 - fp["severity"])
    pts = [[start, stop], [start + ramp, level]]
    pts += [[end, level], [end + ramp, stop]] if end is not None else [[1e9, level]]
    return {"name": f"{surface}-stall", "description": f"{surface} {bound} limit {stop:g} -> "
            f"{level:.3g} from {start:g} s", "limit": [{"surface": surface, "bound": bound,
                                                        "points_deg": pts}]}


def fault_toml(table: dict[str, Any]) -> str:
    """A fault table as TOML text (its values are strings, numbers and lists of numbers,
    which JSON writes as TOML reads them)."""
    lines = [f"{k} = {json.dumps(table[k])}" for k in ("name", "description") if k in table]
    for section in ("limit", "stuck"):
        for item in table.get(section, []):
            lines += ["", f"[[{section}]]", *(f"{k} = {json.dumps(v)}" for k, v in item.items())]
    return "\n".join(lines) + "\n"


def _set(d: dict, dotted: str, value: Any) -> None:
    *path, last = dotted.split(".")
    for p in path:
        d = d.setdefault(p, {})
    d[last] = value


def to_config(params: dict[str, Any]) -> dict[str, Any]:
    """A run's parameters as RunConfig data (:func:`harness.campaign.identity.config_from_data`
    builds the RunConfig): wind and moment axes gathered, options nested, a fault made from
    ``fault.*`` given as its table (the runner writes it to a file)."""
    cfg: dict[str, Any] = {}
    steady, gust, moment = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    wind: dict[str, Any] = {}
    copts: dict[str, Any] = {}
    eopts: dict[str, Any] = {}
    for k, v in params.items():
        head, _, tail = k.partition("_")
        if k.startswith("controller_options."):
            _set(copts, k[len("controller_options."):], v)
        elif k.startswith("estimator_options."):
            _set(eopts, k[len("estimator_options."):], v)
        elif k.startswith("fault."):
            continue
        elif head == "wind" and tail.removesuffix("_fps") in _WIND_AXES:
            steady[_WIND_AXES[tail.removesuffix("_fps")]] = v
        elif head == "gust" and tail.removesuffix("_fps") in _WIND_AXES:
            gust[_WIND_AXES[tail.removesuffix("_fps")]] = v
        elif k in ("gust_start_s", "gust_duration_s"):
            wind[k] = v
        elif k == "turbulence":
            wind["turbulence_severity"] = v
        elif head == "moment":
            moment[_MOMENT_AXES[tail.removesuffix("_lbsft")]] = v
        else:
            cfg[k] = v
    table = fault_table(params)
    if table is not None:
        if "fault" in params:
            raise SpecError("fault names a file and fault.kind makes one; allowed: one of them")
        cfg["fault"] = table
    if any(gust) and not wind.get("gust_duration_s", 0.0) > 0:
        raise SpecError("a gust needs gust_duration_s > 0")
    cfg["wind"] = {"steady_ned_fps": steady, "gust_ned_fps": gust,
                   "gust_start_s": wind.get("gust_start_s", 0.0),
                   "gust_duration_s": wind.get("gust_duration_s", 0.0),
                   "turbulence_severity": wind.get("turbulence_severity", 0)}
    cfg["moment_disturbance_lbsft"] = moment
    cfg["controller_options"] = copts
    cfg["estimator_options"] = eopts
    return cfg
