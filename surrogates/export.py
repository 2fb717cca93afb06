"""Load a trained surrogate artefact, evaluate it (numpy), build its CasADi function, and say
where a state is outside its envelope. numpy/CasADi only: never imports torch.

The artefact is ``<name>.npz`` (every network's weights and biases) plus ``<name>.json`` (the
card: envelope, networks, how each table is assembled, architecture, seed, hashes, accuracy,
op counts). A network reads ONE table argument and is eqs. 5.44-5.47 of the dissertation::

    z_1 = 2 (x - x_min) / (x_max - x_min) - 1          (x clamped to the envelope first)
    z_{i+1} = tanh(W_i z_i + b_i)
    y = W_L z_L + b_L                                 (the rescaling of eq. 5.47 folded in)

Outputs that must be odd in the argument (from ``odd_from`` on: the beta basis of Clb and Cnb,
whose XML data is antisymmetric) are ``W_L (z_L(x) - z_L(-x)) / 2``, the hidden layers evaluated
at the mirrored argument too: zero at beta = 0 exactly, as in JSBSim.

A table is a sum of products of network outputs (:attr:`Surrogate.terms`): a 1-D table is one
output of its argument's network; a 2-D table f(alpha, beta) is ``sum_r A_r(alpha) B_r(beta)``,
``A_r`` outputs of the alpha network (one per table and r), ``B_r`` a basis shared by the
tables of the same column argument (beta, or elevator). So the 16 alpha tables and the alpha
dependence of all nine 2-D tables share one alpha network's tanh units.

:func:`surrogate_tables_function` returns a CasADi Function with the signature of
:func:`aircraft.aero.build_table_function` (``targs -> tvals``), so it plugs into
:func:`aircraft.aero.build_aero_function` unchanged.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from aircraft.aero import AERO_IN, PROPERTY_TO_INPUT, AeroDefinition
from aircraft.states import S, U
from surrogates import dataset

DEFAULT_ARTEFACT = Path(__file__).with_name("f16_aero.npz")


@dataclass
class Net:
    """One network of one table argument, in numpy."""

    name: str
    arg: str  # JSBSim property it reads
    x_min: float  # the envelope it clamps to and scales on
    x_max: float
    weights: list[np.ndarray]  # W_i, shape (out, in)
    biases: list[np.ndarray]
    outputs: list[str]  # names of its outputs, in order
    #: outputs from this index on are odd in the argument (see the module docstring)
    odd_from: int | None = None

    def hidden(self, z: np.ndarray) -> np.ndarray:
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            z = np.tanh(z @ w.T + b)
        return z

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Outputs (n, n_out) at argument values x (n,) (clamped to the envelope)."""
        x = np.clip(np.asarray(x, dtype=float).reshape(-1, 1), self.x_min, self.x_max)
        z = 2.0 * (x - self.x_min) / (self.x_max - self.x_min) - 1.0
        w, b = self.weights[-1], self.biases[-1]
        k = len(self.outputs) if self.odd_from is None else self.odd_from
        h = self.hidden(z)
        y = h @ w[:k].T + b[:k]
        if k < len(self.outputs):
            y = np.hstack([y, 0.5 * (h - self.hidden(-z)) @ w[k:].T])
        return y

    @property
    def layers(self) -> list[int]:
        return [int(w.shape[0]) for w in self.weights[:-1]]


@dataclass
class Surrogate:
    nets: list[Net]
    #: table name -> list of products, each a list of "net/output" names; in table order
    terms: dict[str, list[list[str]]]
    args: list[str]  # the table arguments, in the order of targs
    card: dict = field(default_factory=dict)

    @property
    def table_names(self) -> list[str]:
        return list(self.terms)

    def envelope(self) -> dict[str, tuple[float, float]]:
        """(low, high) each table argument is clamped to (the tables' own box)."""
        out = {}
        for n in self.nets:
            if n.arg in out and out[n.arg] != (n.x_min, n.x_max):
                raise ValueError(f"networks disagree on the envelope of {n.arg}")
            out[n.arg] = (n.x_min, n.x_max)
        return out

    def outputs(self, targs: np.ndarray) -> dict[str, np.ndarray]:
        """Every network output at targs (n, len(args)), by "net/output" name."""
        targs = np.atleast_2d(np.asarray(targs, dtype=float))
        out = {}
        for n in self.nets:
            y = n(targs[:, self.args.index(n.arg)])
            out.update({f"{n.name}/{o}": y[:, k] for k, o in enumerate(n.outputs)})
        return out

    def tables(self, targs: np.ndarray) -> np.ndarray:
        """Table values (n, n_tables) at targs (n, len(args)), in :attr:`table_names` order."""
        y = self.outputs(targs)
        cols = [sum(np.prod([y[f] for f in term], axis=0) for term in terms)
                for terms in self.terms.values()]
        return np.stack(cols, axis=1)


def save(path: str | Path, s: Surrogate) -> None:
    """Write ``path`` (.npz) and its card (.json next to it)."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {}
    for n in s.nets:
        for i, (w, b) in enumerate(zip(n.weights, n.biases, strict=True)):
            arrays[f"{n.name}/W{i}"] = np.asarray(w, dtype=np.float64)
            arrays[f"{n.name}/b{i}"] = np.asarray(b, dtype=np.float64)
    np.savez_compressed(path, **arrays)
    card = dict(s.card)
    card["args"] = s.args
    card["nets"] = [{"name": n.name, "arg": n.arg, "x_min": n.x_min, "x_max": n.x_max,
                     "layers": n.layers, "outputs": n.outputs, "odd_from": n.odd_from}
                    for n in s.nets]
    card["terms"] = [[t, terms] for t, terms in s.terms.items()]  # a list: keeps table order
    path.with_suffix(".json").write_text(json.dumps(card, indent=1, sort_keys=True) + "\n")


def load(path: str | Path = DEFAULT_ARTEFACT) -> Surrogate:
    """Read an artefact (.npz + .json card)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"surrogate artefact {path} not found; train one with "
                                "`viper surrogate train`")
    card = json.loads(path.with_suffix(".json").read_text())
    if "nets" not in card:
        raise ValueError(f"{path}: not a surrogate artefact of this version (no 'nets' in its "
                         "card); retrain with `viper surrogate train`")
    z = np.load(path)
    nets = []
    for c in card["nets"]:
        nl = len(c["layers"]) + 1
        nets.append(Net(name=c["name"], arg=c["arg"], x_min=float(c["x_min"]),
                        x_max=float(c["x_max"]),
                        weights=[z[f"{c['name']}/W{i}"] for i in range(nl)],
                        biases=[z[f"{c['name']}/b{i}"] for i in range(nl)],
                        outputs=list(c["outputs"]), odd_from=c["odd_from"]))
    return Surrogate(nets, {t: terms for t, terms in card["terms"]}, list(card["args"]), card)


# ---------------------------------------------------------------------------------------------
# CasADi
# ---------------------------------------------------------------------------------------------


def surrogate_tables_function(d: AeroDefinition, s: Surrogate,
                              sym: type = ca.SX) -> ca.Function:
    """``aero_tables(targs) -> tvals`` from the networks, ordered as ``d``'s tables.

    Each argument is clamped to the envelope and scaled once; each network is a few dense
    matrix products; the tables are one sparse sum over the network outputs and the products
    of pairs of them. Numerically it is :meth:`Surrogate.tables`.
    """
    if list(d.table_args) != s.args:
        raise ValueError(f"surrogate reads {s.args}, the aircraft's tables {list(d.table_args)}")
    missing = [t for t in d.table_names if t not in s.terms]
    if missing:
        raise ValueError(f"surrogate does not cover tables {missing}")
    targs = sym.sym("targs", len(s.args))
    env = s.envelope()
    z: dict[str, object] = {}
    for a, (lo, hi) in env.items():
        xc = ca.fmin(ca.fmax(targs[s.args.index(a)], lo), hi)
        z[a] = 2.0 / (hi - lo) * (xc - lo) - 1.0
    names: list[str] = []
    ys = []
    for n in s.nets:
        def hidden(v, n=n):
            for w, b in zip(n.weights[:-1], n.biases[:-1], strict=True):
                v = ca.tanh(ca.mtimes(ca.DM(w), v) + ca.DM(b))
            return v

        w, b = n.weights[-1], n.biases[-1]
        k = len(n.outputs) if n.odd_from is None else n.odd_from
        h = hidden(z[n.arg])
        if k > 0:
            ys.append(ca.mtimes(ca.DM(w[:k]), h) + ca.DM(b[:k]))
        if k < len(n.outputs):  # odd outputs: the difference first, so exactly 0 at x = 0
            ys.append(ca.mtimes(ca.DM(w[k:]), 0.5 * (h - hidden(-z[n.arg]))))
        names += [f"{n.name}/{o}" for o in n.outputs]
    y = ca.vertcat(*ys)
    idx = {k: i for i, k in enumerate(names)}
    # tvals = S1 y + S2 (y[ia] * y[ib]): single outputs and products of pairs
    r1, c1, r2, ia, ib = [], [], [], [], []
    for r, t in enumerate(d.table_names):
        for term in s.terms[t]:
            if len(term) == 1:
                r1.append(r)
                c1.append(idx[term[0]])
            elif len(term) == 2:
                r2.append(r)
                ia.append(idx[term[0]])
                ib.append(idx[term[1]])
            else:
                raise ValueError(f"table {t}: products of {len(term)} outputs not supported")
    nt = len(d.table_names)
    out = ca.mtimes(ca.DM.triplet(r1, c1, [1.0] * len(r1), nt, len(names)), y)
    if r2:
        s2 = ca.DM.triplet(r2, list(range(len(r2))), [1.0] * len(r2), nt, len(r2))
        out = out + ca.mtimes(s2, y[ia] * y[ib])
    return ca.Function("aero_tables_nn", [targs], [out], ["targs"], ["tvals"])


# ---------------------------------------------------------------------------------------------
# The envelope
# ---------------------------------------------------------------------------------------------


#: Within this share of an argument's range past its edge counts as inside: the XML's
#: breakpoints are rounded (the elevator's table ends at 0.436 rad, its stop is 25 deg =
#: 0.43633 rad), and a surface on its stop is no excursion.
EDGE_SLACK = 1e-3


class Excursion(NamedTuple):
    """A table argument outside the surrogate's envelope: its value and the allowed range."""

    argument: str
    value: float
    allowed: tuple[float, float]


def outside_envelope(point: np.ndarray, surfaces: np.ndarray | None = None,
                     s: Surrogate | None = None,
                     d: AeroDefinition | None = None) -> list[Excursion]:
    """What is outside the surrogate's envelope at ``point``: empty when all is inside.

    ``point`` is either the table arguments (``len(s.args)``, ordered as ``d.table_args``:
    h/b, alpha, elevator, Mach, beta) or a state x (11, :mod:`aircraft.states`), which then
    needs ``surfaces`` (4, the positions acting: elevator, aileron, rudder in rad after the
    throttle) to give the elevator argument. Beyond the envelope the surrogate clamps, as
    JSBSim's lookups clamp, so the model stays JSBSim's function there; but the tables hold a
    value they have no data for, which a controller should know about. h/b above the top of
    kCLge is normal flight (out of ground effect, :data:`surrogates.dataset.OPEN_ABOVE`) and
    not reported.
    """
    s = s if s is not None else _default_surrogate()
    p = np.asarray(point, dtype=float).ravel()
    if len(p) != len(s.args):
        if surfaces is None:
            raise ValueError(f"a state ({len(p)} values) needs the surfaces too, or pass the "
                             f"{len(s.args)} table arguments {s.args}")
        surfaces = np.asarray(surfaces, dtype=float).ravel()
        if _surely_inside(p, surfaces, s):
            return []
        d = d if d is not None else _default_definition()
        p = table_args(d, p[None, :], surfaces[None, :])[0]
    out = []
    for a, (lo, hi) in s.envelope().items():
        v = float(p[s.args.index(a)])
        slack = EDGE_SLACK * (hi - lo)
        if not np.isfinite(v) or v < lo - slack or (v > hi + slack and a not in dataset.OPEN_ABOVE):
            out.append(Excursion(a, v, (lo, hi)))
    return out


#: The least speed of sound (ft/s) of the standard atmosphere below 200 000 ft, rounded down
#: (it is 873 at the top): below that height no speed under ``A_MIN_FPS`` times the envelope's
#: highest Mach can be outside it.
A_MIN_FPS = 850.0


def _surely_inside(x: np.ndarray, surfaces: np.ndarray, s: Surrogate) -> bool:
    """A state (11) that is inside the envelope by what can be read off it directly (alpha,
    beta, elevator; Mach bounded by the least speed of sound; h/b > 0 well above the ground),
    without the atmosphere: the common case, checked in a few microseconds every NMPC step.
    False means "compute it", not "outside"."""
    env = s.envelope()
    for arg, v in (("aero/alpha-rad", x[S.ALPHA]), ("aero/beta-rad", x[S.BETA]),
                   ("fcs/elevator-pos-rad", surfaces[U.ELEVATOR])):
        if arg in env and not env[arg][0] <= v <= env[arg][1]:
            return False
    mach = env.get("velocities/mach")
    return (100.0 < x[S.H] < 200000.0 and x[S.VT] >= 0.0
            and (mach is None or (mach[0] <= 0.0 and x[S.VT] <= A_MIN_FPS * mach[1])))


@functools.cache
def _default_surrogate() -> Surrogate:
    return load()


@functools.cache
def _default_definition() -> AeroDefinition:
    return dataset.default_definition()


@functools.cache
def _aero_rp_body_ft(xml_path: str | Path) -> np.ndarray:
    from aircraft.aero import parse_aero, structural_to_body_ft
    from aircraft.model import parse_mass

    return structural_to_body_ft(parse_aero(xml_path).aero_rp_in, parse_mass(xml_path).cg_in)


def aero_inputs(d: AeroDefinition, x: np.ndarray, surfaces: np.ndarray,
                names: tuple[str, ...] = AERO_IN) -> np.ndarray:
    """The aero state vector (n, len(names)) of states (n, 11) and surface positions (n, 4),
    with the viper plant's fixed surfaces (leading-edge flap, flaperon, speed brake, gear all
    0); ``names`` out of :data:`aircraft.aero.AERO_IN` (all by default), each computed only
    when asked for."""
    from aircraft.model import atmosphere

    x = np.atleast_2d(np.asarray(x, dtype=float))
    surfaces = np.atleast_2d(np.asarray(surfaces, dtype=float))
    zero = np.zeros(len(x))

    def h_b_mac() -> np.ndarray:
        rp = _aero_rp_body_ft(d.xml_path)
        phi, th = x[:, S.PHI], x[:, S.THETA]
        z_rp = (-np.sin(th) * rp[0] + np.sin(phi) * np.cos(th) * rp[1]
                + np.cos(phi) * np.cos(th) * rp[2])
        return (x[:, S.H] - z_rp) / d.wingspan_ft

    vals = {
        "vt_fps": lambda: x[:, S.VT], "alpha_rad": lambda: x[:, S.ALPHA],
        "beta_rad": lambda: x[:, S.BETA], "p_rps": lambda: x[:, S.P],
        "q_rps": lambda: x[:, S.Q], "r_rps": lambda: x[:, S.R],
        "elevator_rad": lambda: surfaces[:, U.ELEVATOR],
        "aileron_rad": lambda: surfaces[:, U.AILERON],
        "rudder_rad": lambda: surfaces[:, U.RUDDER], "lef_rad": lambda: zero,
        "flaperon_mix_rad": lambda: zero, "speedbrake_rad": lambda: zero,
        "gear_norm": lambda: zero,
        "mach": lambda: x[:, S.VT] / atmosphere(x[:, S.H])[3],
        "qbar_psf": lambda: 0.5 * atmosphere(x[:, S.H])[2] * x[:, S.VT] ** 2,
        "h_b_mac": h_b_mac,
    }
    return np.stack([np.asarray(vals[n](), dtype=float) for n in names], axis=1)


def table_args(d: AeroDefinition, x: np.ndarray, surfaces: np.ndarray) -> np.ndarray:
    """The table arguments (n, len(d.table_args)) of states and surface positions."""
    return aero_inputs(d, x, surfaces, tuple(PROPERTY_TO_INPUT[a] for a in d.table_args))
