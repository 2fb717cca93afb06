"""Train the aerodynamic surrogates (tanh MLPs, torch) and write the artefact.

The structure (:mod:`surrogates.export`): one network per table argument, shared by every table
that reads it, and the 2-D tables as sums of products ``sum_r A_r(alpha) B_r(beta)``. Why: the
35 tables are piecewise linear on few breakpoints, all 16 alpha tables and the alpha rows of
all nine 2-D tables on the SAME twelve, so one alpha network's tanh units serve all of them;
and a bilinear table is exactly a sum of products of its rows and columns (rank <= its
columns), so a 2-D table costs a few outputs of the alpha network plus a small shared basis
network of its column argument, where a network of (alpha, beta) had to learn each table's
product structure through tanh ridges. Measured alternatives are in :data:`DESIGN_NOTES`.

Training, in three stages:

1. each row network (alpha, Mach, h/b) on its 1-D tables and (alpha) on the rows of the 2-D
   tables' SVD (``U S``), all its outputs at once;
2. each basis network (beta, elevator) on its groups' column SVD vectors (``V``);
3. each row network (alpha with the bases) on the tables themselves, in rounds: after each,
   every (table, sampling) weight is scaled by how near that one is to missing a target, so
   the effort goes where the margin is least (Lawson's minimax reweighting).

The last linear layer of every network is not trained by gradient: at each step it is the
weighted least-squares solution for the hidden layers as they are ("variable projection"), so
full-batch L-BFGS moves only the tanh layers; the loss is the squared error on each of the
four samplings of :mod:`surrogates.dataset` (uniform, breakpoints, edges, corners), per table
as a fraction of its range. The first layer starts with its units on the breakpoints
(smoothed steps across them); stages 1 and 2 are run from four such starts (:data:`STARTS`)
and keep the best, as L-BFGS ends in one of many local minima. Seeded and single-threaded: a
run is bit-reproducible. Progress bars (tqdm) on a terminal.

Run: ``viper surrogate train [--out surrogates/f16_aero.npz] [--seed 0]``. torch is only
imported here.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aircraft.aero import AeroDefinition, Table
from surrogates import dataset, export, fidelity


@dataclass(frozen=True)
class Architecture:
    """Hidden layer sizes per network and the rank of each 2-D group's product sum."""

    #: row networks, by the argument they read
    rows: dict[str, list[int]] = field(default_factory=lambda: {
        "aero/alpha-rad": [16, 16], "velocities/mach": [12, 12], "aero/h_b-mac-ft": [6, 6]})
    #: basis networks, by the column argument they read (short name)
    bases: dict[str, list[int]] = field(default_factory=lambda: {
        "beta": [8, 8], "elevator": [6, 6]})
    #: terms of each group's sum of products, a group being the 2-D tables of one column
    #: argument, "_odd" those odd in it (the SVD of the stacked tables: beta needs all 7 of its
    #: columns, beta_odd all 6 of its odd ones; the elevator tables are nearly rank 3)
    rank: dict[str, int] = field(default_factory=lambda: {
        "beta": 7, "beta_odd": 6, "elevator": 4})


ARCHITECTURE = Architecture()
#: L-BFGS iterations per stage (row fit, basis fit, joint)
STEPS = {"rows": 1500, "bases": 600, "joint": 1500}
ROUNDS = 5  # reweighting rounds of stage 3
#: Tighter targets (rmse, max as fractions of range) the reweighting of stage 3 aims at for the
#: tables that set the trim and the pitch response: lift and pitching moment. An error of
#: 0.3 % of CLDh's range is 0.1 deg of trim alpha and 0.008 of CL; 0.4 % of CmDh's range is
#: 0.2 deg of trim elevator (tests/test_surrogate.py holds the surrogate's trims and forces
#: to those); the issue's 0.5 % / 3 % leave them 3-10x looser than that.
TRAIN_TARGETS = {"CLDh": (0.0005, 0.0015), "CmDh": (0.001, 0.003)}
#: starts tried in stages 1 and 2, the best kept (see _Trainer._make_hidden): the first layer's
#: widths and the seed of the rest decide which of the many local minima L-BFGS ends in
STARTS = (("interleaved", 0), ("wide first", 0), ("interleaved", 1), ("wide first", 1))
#: training points: uniform random per table (plus a regular grid), edge points per edge
N_UNIFORM = {1: 1500, 2: 1000}
N_GRID = {1: 2001, 2: 25}
N_EDGE = 101
#: What was measured before choosing (errors are the worst over the four samplings of the
#: tables' whole box; SX instructions of the forward pass of all 35 tables).
DESIGN_NOTES = [
    "one network per table (the previous artefact, 2x8 .. 2x24, 24 .. 48 tanh each): 856 tanh, "
    "22 909 SX instructions; trained to Mach 1.2 only",
    "one 2x16 network for the 16 alpha tables, trained on the MSE: worst rmse 1.08 % (at the "
    "breakpoints); on the four samplings' errors: 0.53-0.58 %; 2x24 0.53 %, 2x32 0.48 %; "
    "one hidden layer (24, 48, 64): 1.1-1.8 %",
    "the same with the last layer solved by least squares at each step (variable projection): "
    "2x16 0.39 %; with the 52 SVD rows of the 2-D tables as extra outputs 0.37 % (rows 0.18 %); "
    "2x12 1.0 %, 16x10 2.0 %, 20x8 4.7 %: the alpha functions need ~16 last-layer units",
    "2-D tables as one network per (alpha, beta) pair needed 2x16 .. 2x24 per table (Cndr 2x24: "
    "~650 weights) for ~0.4 %; as products of alpha outputs and a shared basis: 119 weights a "
    "table (7 alpha outputs of 17) and all within 0.34 %",
]


# ---------------------------------------------------------------------------------------------
# The structure, from the tables
# ---------------------------------------------------------------------------------------------


def odd_in_column(t: Table, env: dict[str, tuple[float, float]]) -> bool:
    """Is ``t`` (2-D) odd in its column argument (symmetric grid and envelope, antisymmetric
    data)?"""
    g = t.grids[1]
    lo, hi = env[t.args[1]]
    return bool(np.isclose(lo, -hi) and np.allclose(g, -g[::-1], atol=1e-12)
                and np.allclose(t.data, -t.data[:, ::-1], atol=1e-12))


@dataclass
class Plan:
    """Which network serves which table: rows[arg] -> 1-D tables; groups[name] -> (column
    argument, odd, 2-D tables)."""

    rows: dict[str, list[str]]
    groups: dict[str, tuple[str, bool, list[str]]]
    two_d_row: str | None  # the row argument of the 2-D tables (alpha)


def plan(d: AeroDefinition, arch: Architecture) -> Plan:
    env = dataset.envelope(d)
    rows: dict[str, list[str]] = {}
    groups: dict[str, tuple[str, bool, list[str]]] = {}
    for t in d.tables:
        rows.setdefault(t.args[0], [])
        if len(t.args) == 1:
            rows[t.args[0]].append(t.name)
        elif len(t.args) == 2:
            odd = odd_in_column(t, env)
            name = dataset.short_name(t.args[1]) + ("_odd" if odd else "")
            groups.setdefault(name, (t.args[1], odd, []))[2].append(t.name)
        else:
            raise ValueError(f"table {t.name}: {len(t.args)}-D tables are not supported")
    for a in rows:
        if a not in arch.rows:
            raise ValueError(f"no layer sizes for the {a} network; give them in "
                             f"Architecture.rows (has {sorted(arch.rows)})")
    for g, (col, _, _) in groups.items():
        if dataset.short_name(col) not in arch.bases:
            raise ValueError(f"no layer sizes for the {col} basis network; give them in "
                             f"Architecture.bases (has {sorted(arch.bases)})")
        if g not in arch.rank:
            raise ValueError(f"no rank for group {g!r}; give it in Architecture.rank "
                             f"(has {sorted(arch.rank)})")
    row_args = sorted({t.args[0] for t in d.tables if len(t.args) == 2})
    if len(row_args) > 1:
        raise ValueError(f"2-D tables with different row arguments {row_args}: the rows "
                         "share one network, so one row argument is supported")
    return Plan(rows, groups, row_args[0] if row_args else None)


def svd_factors(d: AeroDefinition, tables: list[str], rank: int) -> tuple[dict, np.ndarray]:
    """The stacked tables' (each over its range) truncated SVD: per table its row factors
    (rank, n_rows) in table units, and the shared column factors (rank, n_cols)."""
    tab = {t.name: t for t in d.tables}
    m = np.vstack([tab[n].data / np.ptp(tab[n].data) for n in tables])
    u, sv, vt = np.linalg.svd(m, full_matrices=False)
    nr = tab[tables[0]].data.shape[0]
    rows = {n: (u[k * nr:(k + 1) * nr, :rank] * sv[:rank] * np.ptp(tab[n].data)).T
            for k, n in enumerate(tables)}
    return rows, vt[:rank]


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


def _progress(total: int, desc: str):
    """tqdm bar on a terminal, nothing otherwise (CI logs, pipes)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, leave=False, disable=not sys.stderr.isatty())


class _Trainer:
    """torch side: the hidden layers as modules, the last layers solved by least squares."""

    def __init__(self, d: AeroDefinition, arch: Architecture, seed: int, log) -> None:
        import torch

        self.torch = torch
        self.d, self.arch, self.seed, self.log = d, arch, seed, log
        self.env = dataset.envelope(d)
        self.tab = {t.name: t for t in d.tables}
        self.plan = plan(d, arch)
        self.hidden = {}  # net name -> torch.nn.Sequential of Linear+Tanh
        self.info: dict = {}
        self._joint: dict = {}  # row argument -> (training data, weights, features) of stage 3

    # -- pieces -------------------------------------------------------------------------------

    def _scale(self, arg: str, x: np.ndarray):
        lo, hi = self.env[arg]
        return self.torch.tensor(2.0 * (np.clip(x, lo, hi) - lo) / (hi - lo) - 1.0)[:, None]

    def _make_hidden(self, name: str, arg: str, layers: list[int], knots: np.ndarray,
                     start: int = 0):
        """Linear+tanh layers, the first with units on the knots: smoothed steps across them,
        3x and 1x the distance to the nearer neighbour wide. ``start`` picks one of
        :data:`STARTS` starts: which units get which width when there are fewer units than
        twice the knots (all knots the wide step first, or wide and narrow interleaved), and
        the seed of the random rest."""
        torch = self.torch
        scheme, k_seed = STARTS[start]
        torch.manual_seed(1000 * self.seed + k_seed)
        mods, n_in = [], 1
        for h in layers:
            mods += [torch.nn.Linear(n_in, h, dtype=torch.float64), torch.nn.Tanh()]
            n_in = h
        net = torch.nn.Sequential(*mods)
        lo, hi = self.env[arg]
        sc = np.unique(2.0 * (np.asarray(knots) - lo) / (hi - lo) - 1.0)
        inside = sc[(sc > -1 + 1e-9) & (sc < 1 - 1e-9)]
        allp = np.union1d(sc, [-1.0, 1.0])
        gap = np.array([min(c - allp[allp < c - 1e-12].max(), allp[allp > c + 1e-12].min() - c)
                        for c in inside])
        first = net[0]
        n = first.out_features
        units = [(wf / g, c) for wf in (3.0, 1.0) for c, g in zip(inside, gap, strict=True)]
        if len(units) > n:
            if scheme == "wide first":  # every knot a wide step, then narrow ones, evenly
                wide = units[:len(inside)]
                if len(wide) >= n:
                    units = [wide[i] for i in np.linspace(0, len(wide) - 1, n).round().astype(int)]
                else:
                    narrow = units[len(inside):]
                    pick = np.linspace(0, len(narrow) - 1, n - len(wide)).round().astype(int)
                    units = wide + [narrow[i] for i in pick]
            else:  # "interleaved": an even subset of (wide ..., narrow ...)
                units = [units[i] for i in np.linspace(0, len(units) - 1, n).round().astype(int)]
        with torch.no_grad():
            for i, (w, c) in enumerate(units):
                first.weight[i, 0] = w
                first.bias[i] = -w * c
        self.hidden[name] = net
        return net

    def _features(self, name: str, z, odd: bool = False):
        torch = self.torch
        h = self.hidden[name]
        if odd:
            return 0.5 * (h(z) - h(-z))
        return torch.cat([h(z), torch.ones_like(z)], dim=1)

    def _lstsq(self, f, y, w):
        """Weighted least squares ``min sum w (f c - y)^2`` (columns of y solved together)."""
        torch = self.torch
        a = f.T @ (f * w[:, None])
        a = a + 1e-12 * torch.trace(a) / a.shape[0] * torch.eye(a.shape[0], dtype=a.dtype)
        return torch.linalg.solve(a, f.T @ (y * w[:, None]))

    def _lbfgs(self, params, loss_fn, iters: int, desc: str) -> float:
        torch = self.torch
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=20, history_size=50,
                                line_search_fn="strong_wolfe", tolerance_grad=1e-14,
                                tolerance_change=1e-16)

        def closure():
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            return loss

        loss = float("nan")
        with _progress(iters, desc) as bar:
            for _ in range(max(1, iters // 20)):
                loss = float(opt.step(closure).detach())
                bar.update(20)
                bar.set_postfix(loss=f"{loss:.4g}")
        return loss

    def _fit_from_starts(self, name: str, arg: str, layers: list[int], knots: np.ndarray,
                         loss_fn, iters: int, desc: str) -> float:
        """Fit network ``name`` from each of :data:`STARTS`, keep the one of least loss."""
        best = None
        for k in range(len(STARTS)):
            self._make_hidden(name, arg, layers, knots, start=k)
            val = self._lbfgs(list(self.hidden[name].parameters()), loss_fn, iters,
                              f"{desc} (start {k + 1}/{len(STARTS)})")
            if best is None or val < best[0]:
                best = (val, self.hidden[name])
        self.hidden[name] = best[1]
        return best[0]

    # -- data ---------------------------------------------------------------------------------

    def _points_1d(self, arg: str, knots: np.ndarray):
        """Training points of a row network: (x, kind weight) over the four samplings."""
        lo, hi = self.env[arg]
        rng = np.random.default_rng(self.seed)
        kn = np.union1d(knots, [lo, hi])
        parts = [np.r_[lo + rng.uniform(size=N_UNIFORM[1]) * (hi - lo),
                       np.linspace(lo, hi, N_GRID[1])],
                 kn,
                 np.r_[np.linspace(kn[0], kn[1], N_EDGE), np.linspace(kn[-2], kn[-1], N_EDGE)],
                 np.array([lo, hi])]
        x = np.concatenate(parts)
        w = np.concatenate([np.full(len(p), 1.0 / len(p)) for p in parts])
        return x, w

    def _points_table(self, t: Table):
        """Training points of one table over the four samplings: (x, sampling index, y)."""
        rng = np.random.default_rng(self.seed + 1 + [x.name for x in self.d.tables].index(t.name))
        lo = np.array([self.env[a][0] for a in t.args])
        hi = np.array([self.env[a][1] for a in t.args])
        n = len(t.args)
        if n == 1:
            grid = np.linspace(lo, hi, N_GRID[1])
        else:
            m = np.meshgrid(*[np.linspace(lo[k], hi[k], N_GRID[2]) for k in range(n)],
                            indexing="ij")
            grid = np.stack([q.ravel() for q in m], axis=1)
        parts = [np.r_[lo + rng.uniform(size=(N_UNIFORM[n], n)) * (hi - lo), grid],
                 dataset.points(t, self.env, "breakpoints"),
                 dataset.points(t, self.env, "edges", n_edge=N_EDGE),
                 dataset.points(t, self.env, "corners")]
        x = np.concatenate(parts)
        kind = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts)])
        return x, kind, t.lookup_many(x)

    # -- stages -------------------------------------------------------------------------------

    def fit_row(self, arg: str) -> None:
        """Stage 1: the row network on its 1-D tables and the SVD rows of its 2-D tables."""
        torch = self.torch
        name = dataset.short_name(arg)
        one_d = self.plan.rows[arg]
        groups = self.plan.groups if arg == self.plan.two_d_row else {}
        knots = np.unique(np.concatenate(
            [self.tab[n].grids[0] for n in one_d]
            + [self.tab[n].grids[0] for _, _, ts in groups.values() for n in ts]))
        x, w = self._points_1d(arg, knots)
        cols, norms = [], []
        for n in one_d:
            t = self.tab[n]
            cols.append(np.interp(x, t.grids[0], t.data))
            norms.append(np.ptp(t.data))
        for g, (_, _, ts) in groups.items():
            rows, vt = svd_factors(self.d, ts, self.arch.rank[g])
            for n in ts:
                for r in range(self.arch.rank[g]):
                    cols.append(np.interp(x, self.tab[n].grids[0], rows[n][r]))
                    # a row's error reaches the table scaled by its column factor
                    norms.append(np.ptp(self.tab[n].data) / np.abs(vt[r]).max())
        y = torch.tensor(np.stack(cols, axis=1) / np.array(norms))
        z, wt = self._scale(arg, x), torch.tensor(w)

        def loss():
            f = self._features(name, z)
            c = self._lstsq(f, y, wt)
            return torch.sum(wt[:, None] * (f @ c - y) ** 2) / y.shape[1]

        t0 = time.time()
        val = self._fit_from_starts(name, arg, self.arch.rows[arg], knots, loss, STEPS["rows"],
                                    f"{name} network")
        self.info[f"{name}_rows_s"] = round(time.time() - t0, 1)
        self.log(f"  {name}: {len(one_d)} tables + {y.shape[1] - len(one_d)} rows of 2-D "
                 f"tables, loss {val:.4g} ({time.time() - t0:.0f} s)")

    def basis_nets(self) -> dict[str, list[str]]:
        """Basis network name (its column argument's short name) -> the groups it serves,
        plain ones first."""
        out: dict[str, list[str]] = {}
        for g, (col, _, _) in sorted(self.plan.groups.items(), key=lambda kv: kv[1][1]):
            out.setdefault(dataset.short_name(col), []).append(g)
        return out

    def fit_bases(self) -> None:
        """Stage 2: each basis network on its groups' SVD column vectors (the odd group's from
        the odd part of the network)."""
        torch = self.torch
        self.basis_out = {}
        for net, gs in self.basis_nets().items():
            arg = self.plan.groups[gs[0]][0]
            grids = [self.tab[self.plan.groups[g][2][0]].grids[1] for g in gs]
            lo, hi = self.env[arg]
            knots = np.unique(np.concatenate(grids))
            x = np.r_[np.linspace(lo, hi, 1001), knots]
            w = torch.tensor(np.r_[np.full(1001, 1 / 1001), np.full(len(knots), 1 / len(knots))])
            z = self._scale(arg, x)
            targets = {}
            for g, grid in zip(gs, grids, strict=True):
                _, vt = svd_factors(self.d, self.plan.groups[g][2], self.arch.rank[g])
                targets[g] = torch.tensor(np.stack([np.interp(x, grid, v) for v in vt], axis=1))

            def loss(net=net, gs=gs, z=z, w=w, targets=targets):
                tot = 0.0
                for g in gs:
                    f = self._features(net, z, self.plan.groups[g][1])
                    c = self._lstsq(f, targets[g], w)
                    tot = tot + torch.sum(w[:, None] * (f @ c - targets[g]) ** 2)
                return tot

            t0 = time.time()
            val = self._fit_from_starts(net, arg, self.arch.bases[net], knots, loss,
                                        STEPS["bases"], f"{net} basis")
            with torch.no_grad():  # the basis as trained: its last layer from least squares
                for g in gs:
                    f = self._features(net, z, self.plan.groups[g][1])
                    self.basis_out[g] = self._lstsq(f, targets[g], w)
            self.log(f"  {net}: basis of " + ", ".join(
                f"{g} (rank {self.arch.rank[g]}: {', '.join(self.plan.groups[g][2])})"
                for g in gs) + f"; loss {val:.3g} ({time.time() - t0:.0f} s)")

    def _basis(self, g: str, z):
        """Basis outputs (n, rank) of group ``g``; its last layer is a trained parameter here."""
        col, odd, _ = self.plan.groups[g]
        return self._features(dataset.short_name(col), z, odd) @ self.basis_w[g]

    def fit_joint(self, arg: str) -> None:
        """Stage 3: the row network (with the bases, for the 2-D tables' row argument) on the
        tables themselves, each table's last layer by its own least squares. In ``ROUNDS``
        rounds: after each, every (table, sampling) weight is scaled by how far that one is
        from its targets, so the optimiser spends its effort where a target is closest to
        being missed (a minimax in the manner of Lawson's algorithm)."""
        torch = self.torch
        name = dataset.short_name(arg)
        two_d = arg == self.plan.two_d_row
        groups = self.plan.groups if two_d else {}
        if two_d:
            self.basis_w = {g: torch.nn.Parameter(c.clone().contiguous())
                            for g, c in self.basis_out.items()}
        data = {}
        for n in self.plan.rows[arg] + [n for _, _, ts in groups.values() for n in ts]:
            t = self.tab[n]
            x, kind, y = self._points_table(t)
            data[n] = ([self._scale(a, x[:, k]) for k, a in enumerate(t.args)], kind,
                       torch.tensor(y)[:, None], float(np.ptp(t.data)))
        lam = {n: np.ones(len(dataset.SAMPLINGS)) for n in data}
        group_of = {n: g for g, (_, _, ts) in groups.items() for n in ts}

        def table_features(n, zs):
            f = self._features(name, zs[0])
            if n not in group_of:
                return f
            b = self._basis(group_of[n], zs[1])
            return (f[:, :, None] * b[:, None, :]).reshape(len(f), -1)

        def weights(n):
            _, kind, _, r = data[n]
            counts = np.bincount(kind, minlength=len(dataset.SAMPLINGS))
            return torch.tensor(lam[n][kind] / counts[kind] / r**2)

        def loss(ws):
            tot = 0.0
            for n, (zs, _, y, _) in data.items():
                f = table_features(n, zs)
                c = self._lstsq(f, y, ws[n])
                tot = tot + torch.sum(ws[n][:, None] * (f @ c - y) ** 2)
            return tot / len(data)

        params = list(self.hidden[name].parameters())
        if two_d:
            params += [p for net in self.basis_nets() for p in self.hidden[net].parameters()]
            params += list(self.basis_w.values())
        t0 = time.time()
        for k in range(ROUNDS):
            ws = {n: weights(n) for n in data}
            val = self._lbfgs(params, lambda ws=ws: loss(ws), STEPS["joint"] // ROUNDS,
                              f"{name} joint {k + 1}/{ROUNDS}")
            worst = 0.0
            with torch.no_grad():
                for n, (zs, kind, y, r) in data.items():
                    f = table_features(n, zs)
                    e = ((f @ self._lstsq(f, y, ws[n]) - y)[:, 0] / r).numpy()
                    rt, mt = TRAIN_TARGETS.get(n, (fidelity.RMSE_TARGET, fidelity.MAX_TARGET))
                    q = np.array([max(np.sqrt(np.mean(e[kind == i] ** 2)) / rt,
                                      np.abs(e[kind == i]).max() / mt)
                                  for i in range(len(dataset.SAMPLINGS))])
                    worst = max(worst, q.max())
                    lam[n] = lam[n] * q / q.mean()
            tot = sum(v.sum() for v in lam.values())
            lam = {n: v * len(lam) * len(dataset.SAMPLINGS) / tot for n, v in lam.items()}
            self.log(f"  {name}{' + bases' if two_d else ''} on {len(data)} tables, round "
                     f"{k + 1}: loss {val:.4g}, worst of target {worst:.3f} "
                     f"({time.time() - t0:.0f} s)")
        self.info[f"{name}_joint_s"] = round(time.time() - t0, 1)
        ws = {n: weights(n) for n in data}
        self._joint[arg] = (data, ws, table_features)

    # -- export -------------------------------------------------------------------------------

    def _linear(self, net_name: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
        mods = [m for m in self.hidden[net_name] if isinstance(m, self.torch.nn.Linear)]
        return ([m.weight.detach().numpy().copy() for m in mods],
                [m.bias.detach().numpy().copy() for m in mods])

    def export(self) -> export.Surrogate:
        """The trained networks in numpy, last layers from the final least squares."""
        torch = self.torch
        nets, terms = [], {}
        with torch.no_grad():
            for arg, one_d in self.plan.rows.items():
                name = dataset.short_name(arg)
                outs, rows_w = [], []
                data, lsw, table_features = self._joint[arg]
                for n in data:
                    zs, _, y, _ = data[n]
                    c = self._lstsq(table_features(n, zs), y, lsw[n]).numpy()[:, 0]
                    if n in one_d:
                        outs.append(n)
                        rows_w.append(c)
                    else:  # c is (hidden+1) x rank, hidden-major
                        g = next(g for g, (_, _, ts) in self.plan.groups.items() if n in ts)
                        cr = c.reshape(-1, self.arch.rank[g])
                        for r in range(self.arch.rank[g]):
                            outs.append(f"{n}#{r}")
                            rows_w.append(cr[:, r])
                ws, bs = self._linear(name)
                wl = np.array(rows_w)
                nets.append(export.Net(name, arg, *self.env[arg], [*ws, wl[:, :-1]],
                                       [*bs, wl[:, -1]], outs))
            for net, gs in self.basis_nets().items():
                ws, bs = self._linear(net)
                outs, w_rows, b_rows, odd_from = [], [], [], None
                for g in gs:
                    _, odd, _ = self.plan.groups[g]
                    c = self.basis_w[g].detach().numpy()
                    if odd:
                        odd_from = len(outs) if odd_from is None else odd_from
                        w_rows.append(c.T)
                        b_rows.append(np.zeros(c.shape[1]))
                    else:
                        w_rows.append(c[:-1].T)
                        b_rows.append(c[-1])
                    outs += [f"{g}#{r}" for r in range(self.arch.rank[g])]
                arg = self.plan.groups[gs[0]][0]
                nets.append(export.Net(net, arg, *self.env[arg], [*ws, np.vstack(w_rows)],
                                       [*bs, np.concatenate(b_rows)], outs, odd_from=odd_from))
        for t in self.d.tables:
            if len(t.args) == 1:
                terms[t.name] = [[f"{dataset.short_name(t.args[0])}/{t.name}"]]
            else:
                g = next(g for g, (_, _, ts) in self.plan.groups.items() if t.name in ts)
                row = dataset.short_name(t.args[0])
                net = dataset.short_name(t.args[1])
                terms[t.name] = [[f"{row}/{t.name}#{r}", f"{net}/{g}#{r}"]
                                 for r in range(self.arch.rank[g])]
        return export.Surrogate(nets, terms, list(self.d.table_args))


def op_counts(d: AeroDefinition, s: export.Surrogate) -> dict[str, int]:
    """SX instructions of the forward pass and of its Jacobian w.r.t. the table arguments,
    and the tanh among them (what the CasADi VM and the generated C execute)."""
    import casadi as ca

    f = export.surrogate_tables_function(d, s)
    x = ca.SX.sym("x", f.size1_in(0))
    jac = ca.Function("j", [x], [ca.jacobian(f(x), x)])
    n_tanh = sum(1 for k in range(f.n_instructions()) if f.instruction_id(k) == ca.OP_TANH)
    return {"forward": f.n_instructions(), "forward_tanh": n_tanh,
            "jacobian": jac.n_instructions()}


def train(out: Path, seed: int = 0, arch: Architecture = ARCHITECTURE, log=print) -> dict:
    """Train every network, write ``out`` (.npz + .json card), return the card."""
    import torch

    torch.set_num_threads(1)
    d = dataset.default_definition()
    t0 = time.time()
    tr = _Trainer(d, arch, seed, log)
    for arg in tr.plan.rows:
        tr.fit_row(arg)
    if tr.plan.two_d_row is not None:
        tr.fit_bases()
    for arg in tr.plan.rows:
        tr.fit_joint(arg)
    s = tr.export()
    train_s = round(time.time() - t0, 1)
    errors = fidelity.table_errors(d, s.tables, n_uniform=20000, seed=12345)
    s.card = {
        "what": "tanh MLP surrogates of the JSBSim F-16 aerodynamic tables (eqs. 5.43-5.47), "
                "one network per table argument, 2-D tables as sums of products",
        "aircraft_xml": d.xml_path.name,
        "tables_sha256": dataset.tables_hash(d),
        "seed": seed,
        "torch": torch.__version__,
        "envelope": {a: {"name": dataset.short_name(a), "min": lo, "max": hi,
                         **({"open_above": dataset.OPEN_ABOVE[a]} if a in dataset.OPEN_ABOVE
                            else {})}
                     for a, (lo, hi) in dataset.envelope(d).items()},
        "architecture": {"rows": arch.rows, "bases": arch.bases, "rank": arch.rank},
        "training": {"steps": STEPS, "rounds": ROUNDS, "starts": STARTS,
                     "train_targets": TRAIN_TARGETS, "n_uniform": N_UNIFORM, "n_grid": N_GRID,
                     "n_edge": N_EDGE, "optimiser": "L-BFGS (strong Wolfe) on the tanh layers, "
                     "last layers by weighted least squares at every step", **tr.info},
        "train_total_s": train_s,
        "op_counts": op_counts(d, s),
        "accuracy": {"targets": {"rmse_frac": fidelity.RMSE_TARGET,
                                 "max_frac": fidelity.MAX_TARGET},
                     "n_uniform": 20000, "seed": 12345, "tables": errors,
                     "worst": fidelity.worst(errors), "misses": fidelity.misses(errors)},
        "design_notes": DESIGN_NOTES,
    }
    export.save(out, s)
    log(f"wrote {out} ({out.stat().st_size} bytes); trained in {train_s:.0f} s")
    log("\n".join(fidelity.summary_lines(errors)))
    oc = s.card["op_counts"]
    log(f"SX instructions: forward {oc['forward']} ({oc['forward_tanh']} tanh), "
        f"Jacobian {oc['jacobian']}")
    return s.card


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="viper surrogate train", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", type=Path, default=export.DEFAULT_ARTEFACT,
                    help="the artefact to write (.npz, its card .json beside it)")
    ap.add_argument("--seed", type=int, default=0,
                    help="torch's seed: the committed artefact is seed 0 (bit-reproducible)")
    a = ap.parse_args(argv)
    train(a.out, a.seed, log=lambda m: print(m, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
