"""What the aerodynamic surrogates approximate, where, and the points they are trained and
checked on.

What is approximated is the *table layer* of :mod:`aircraft.aero` (every table lookup of the
XML); the products with qbar, S, b, c, rates and surfaces stay exact algebra, as chapter 5.6
does ("only necessary parameters have been approximated").

The envelope (:func:`envelope`) is not chosen: it is the tables' own box, per argument the
union of the breakpoint ranges of the tables that read it (alpha -10..45 deg, beta +-30 deg,
elevator +-25 deg, Mach 0..1.8, h/b at the MAC 0..1.1). Beyond it JSBSim clamps its lookups,
and the surrogate clamps its inputs the same way, so it is JSBSim's function everywhere. Inside
it a table whose own breakpoints end earlier (Cma_M stops at Mach 1.2) is held at its end
value, as JSBSim holds it, and the surrogate is trained and checked on that too.

The points (:func:`points`) are the four samplings the targets hold on: ``uniform`` random
points of the box, every ``breakpoint`` (for a 2-D table every combination of its row and
column breakpoints), the ``edges`` of the box (1-D: its outermost cells, densely), and its
``corners``.
"""

from __future__ import annotations

import hashlib

import numpy as np

from aircraft.aero import AeroDefinition, Table, parse_aero

#: Table argument (JSBSim property) -> short name used in cards and plots.
SHORT_NAMES: dict[str, str] = {
    "aero/alpha-rad": "alpha",
    "aero/beta-rad": "beta",
    "fcs/elevator-pos-rad": "elevator",
    "velocities/mach": "mach",
    "aero/h_b-mac-ft": "h_b_mac",
}
#: Envelope ends beyond which the clamped table is the physics, not a lack of data: above 1.1
#: wingspans the aircraft is out of ground effect (kCLge = 1), which is all of normal flight.
#: :func:`surrogates.export.outside_envelope` does not report these.
OPEN_ABOVE: dict[str, str] = {
    "aero/h_b-mac-ft": "out of ground effect above the table's last breakpoint (kCLge = 1)",
}
SAMPLINGS: tuple[str, ...] = ("uniform", "breakpoints", "edges", "corners")


def short_name(arg: str) -> str:
    if arg not in SHORT_NAMES:
        raise ValueError(f"table argument {arg!r} has no short name; known: {sorted(SHORT_NAMES)}")
    return SHORT_NAMES[arg]


def envelope(d: AeroDefinition) -> dict[str, tuple[float, float]]:
    """Per table argument (``d.table_args`` order): (low, high), the union of the breakpoint
    ranges of every table reading it."""
    out: dict[str, tuple[float, float]] = {}
    for a in d.table_args:
        short_name(a)
        grids = [t.grids[t.args.index(a)] for t in d.tables if a in t.args]
        out[a] = (float(min(g[0] for g in grids)), float(max(g[-1] for g in grids)))
    return out


def _box(t: Table, env: dict[str, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([env[a][0] for a in t.args]), np.array([env[a][1] for a in t.args]))


def knots(t: Table, env: dict[str, tuple[float, float]], k: int) -> np.ndarray:
    """Breakpoints of argument ``k`` of ``t`` with the envelope's ends (sorted, unique)."""
    a = t.args[k]
    return np.union1d(t.grids[k], env[a])


def points(t: Table, env: dict[str, tuple[float, float]], sampling: str, n_uniform: int = 20000,
           seed: int = 0, n_edge: int = 401) -> np.ndarray:
    """Points (n, len(t.args)) of one sampling of ``t``'s box (see the module docstring);
    ``n_edge`` points along each edge (1-D: across each outermost cell)."""
    lo, hi = _box(t, env)
    n = len(t.args)
    if sampling == "uniform":
        return lo + np.random.default_rng(seed).uniform(size=(n_uniform, n)) * (hi - lo)
    if sampling == "breakpoints":
        mesh = np.meshgrid(*[knots(t, env, k) for k in range(n)], indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)
    if sampling == "edges":
        if n == 1:
            kn = knots(t, env, 0)
            return np.r_[np.linspace(kn[0], kn[1], n_edge),
                         np.linspace(kn[-2], kn[-1], n_edge)][:, None]
        s = np.linspace(0.0, 1.0, n_edge)
        out = []
        for k in range(n):
            for v in (lo[k], hi[k]):
                p = lo + s[:, None] * (hi - lo)
                p[:, k] = v
                out.append(p)
        return np.concatenate(out)
    if sampling == "corners":
        c = np.meshgrid(*[[lo[k], hi[k]] for k in range(n)], indexing="ij")
        return np.stack([m.ravel() for m in c], axis=1)
    raise ValueError(f"unknown sampling {sampling!r}; allowed {SAMPLINGS}")


def tables_hash(d: AeroDefinition) -> str:
    """SHA-256 of every table's arguments, breakpoints and data: what the surrogate was fit to."""
    h = hashlib.sha256()
    for t in d.tables:
        h.update(t.name.encode())
        h.update("|".join(t.args).encode())
        for g in t.grids:
            h.update(np.ascontiguousarray(g, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(t.data, dtype=np.float64).tobytes())
    return h.hexdigest()


def data_hash(*arrays: np.ndarray) -> str:
    """SHA-256 of training arrays (as float64)."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def default_definition() -> AeroDefinition:
    return parse_aero()
