"""How close the surrogate is to JSBSim's tables: every table over its whole box, on the four
samplings of :func:`surrogates.dataset.points` (uniform, breakpoints, edges, corners).

Targets (:data:`RMSE_TARGET`, :data:`MAX_TARGET`): on *each* sampling of each table, RMSE <= 0.5 %
and max error <= 3 % of the table's range. :func:`table_errors` measures them, :func:`worst`
keeps each table's worst sampling, :func:`misses` lists what is over a target. Training
(:mod:`surrogates.train`) writes these numbers into the card; the tests and ``viper fidelity``
(:mod:`harness.studies.fidelity`, which adds the flights against JSBSim) check them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from aircraft.aero import AeroDefinition
from surrogates import dataset

RMSE_TARGET = 0.005
MAX_TARGET = 0.03

#: ``tables(targs (n, len(d.table_args))) -> (n, len(d.tables))``, e.g. Surrogate.tables
TablesFn = Callable[[np.ndarray], np.ndarray]


def table_errors(d: AeroDefinition, tables: TablesFn, n_uniform: int = 20000,
                 seed: int = 12345) -> dict[str, dict]:
    """Per table: its range and, per sampling, RMSE and max error as fractions of that range.

    ``tables`` is evaluated at full argument vectors (the other arguments at the middle of the
    envelope: a table reads only its own). The range is the table data's (max - min), which a
    piecewise-linear table attains on its breakpoints.
    """
    env = dataset.envelope(d)
    col = {a: i for i, a in enumerate(d.table_args)}
    mid = np.array([0.5 * (env[a][0] + env[a][1]) for a in d.table_args])
    out: dict[str, dict] = {}
    for j, t in enumerate(d.tables):
        rng = float(np.ptp(t.data)) or 1.0
        row: dict = {"range": rng}
        for k, s in enumerate(dataset.SAMPLINGS):
            x = dataset.points(t, env, s, n_uniform=n_uniform, seed=seed + 7919 * j + k)
            full = np.tile(mid, (len(x), 1))
            full[:, [col[a] for a in t.args]] = x
            e = tables(full)[:, j] - t.lookup_many(x)
            row[s] = {"rmse_frac": float(np.sqrt(np.mean(e**2)) / rng),
                      "max_frac": float(np.max(np.abs(e)) / rng), "n": len(x)}
        out[t.name] = row
    return out


def worst(errors: dict[str, dict]) -> dict[str, dict]:
    """Per table: the worst RMSE and max over the samplings, and which sampling they are on."""
    out = {}
    for t, row in errors.items():
        rm = max(dataset.SAMPLINGS, key=lambda s: row[s]["rmse_frac"])
        mx = max(dataset.SAMPLINGS, key=lambda s: row[s]["max_frac"])
        out[t] = {"rmse_frac": row[rm]["rmse_frac"], "rmse_on": rm,
                  "max_frac": row[mx]["max_frac"], "max_on": mx}
    return out


def misses(errors: dict[str, dict]) -> list[str]:
    """One line per table and sampling over a target (empty when every target is met)."""
    out = []
    for t, row in errors.items():
        for s in dataset.SAMPLINGS:
            e = row[s]
            if e["rmse_frac"] > RMSE_TARGET:
                out.append(f"{t} ({s}): rmse {100 * e['rmse_frac']:.3f} % > "
                           f"{100 * RMSE_TARGET:g} %")
            if e["max_frac"] > MAX_TARGET:
                out.append(f"{t} ({s}): max {100 * e['max_frac']:.2f} % > {100 * MAX_TARGET:g} %")
    return out


def summary_lines(errors: dict[str, dict]) -> list[str]:
    """A table per line: RMSE / max (% of range) per sampling, the misses flagged."""
    head = f"  {'table':10s}" + "".join(f" {s:>17s}" for s in dataset.SAMPLINGS)
    lines = [head + "   (rmse % / max % of range)"]
    for t, row in errors.items():
        cells = "".join(f" {100 * row[s]['rmse_frac']:8.3f} /{100 * row[s]['max_frac']:6.2f}"
                        for s in dataset.SAMPLINGS)
        bad = any(row[s]["rmse_frac"] > RMSE_TARGET or row[s]["max_frac"] > MAX_TARGET
                  for s in dataset.SAMPLINGS)
        lines.append(f"  {t:10s}{cells}{'  MISS' if bad else ''}")
    return lines
