"""The F-16's aerodynamics, parsed from the JSBSim aircraft XML into CasADi.

Nothing here is retyped: the ``<aerodynamics>`` section is read as JSBSim reads it (functions
made of ``product``, ``sum``, ``difference``, ``quotient``, ``property``, ``value`` and
``table``), every table becomes a CasADi linear interpolant whose inputs are clamped to the
table's ends (JSBSim's lookup never extrapolates), and the axes are combined the way
``FGAerodynamics`` does:

* the DRAG, SIDE, LIFT sums are the wind-axis forces D, Y, L; body forces are
  ``Tw2b @ (-D, Y, -L)`` with JSBSim's ``Tw2b(alpha, beta)``;
* the ROLL, PITCH, YAW sums are moments about the aerodynamic reference point (AERORP) in body
  axes; the moments about the CG add ``r_rp x F_body``, ``r_rp`` the AERORP relative to the CG in
  body axes (ft), exactly as ``vMoments = vMomentsMRC + vDXYZcg * vForces``.

The model is split in two layers so the aerodynamics are pluggable:

1. the *table layer* ``tables(targs) -> tvals``: every table lookup of the XML, a function of
   the few table arguments (alpha, beta, elevator, Mach, h/b at the MAC). This is what an NN
   surrogate replaces (``surrogates/``), keeping the same signature;
2. the *assembly* ``aero(ain) -> (f_body, m_cg, f_dsl)``: the products and sums of the XML,
   exact algebra, the same for the tables and for the surrogate.

``ain`` is the aerodynamic state vector, ordered as :data:`AERO_IN` (units in the names).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

#: The aerodynamic state the assembly takes, in this order (ft/s, rad, rad/s, -, psf).
AERO_IN: tuple[str, ...] = (
    "vt_fps",
    "alpha_rad",
    "beta_rad",
    "p_rps",
    "q_rps",
    "r_rps",
    "elevator_rad",
    "aileron_rad",
    "rudder_rad",
    "lef_rad",
    "flaperon_mix_rad",
    "speedbrake_rad",
    "gear_norm",
    "mach",
    "qbar_psf",
    "h_b_mac",
)
N_AERO_IN = len(AERO_IN)

#: JSBSim property read by the aero functions -> name in :data:`AERO_IN`.
PROPERTY_TO_INPUT: dict[str, str] = {
    "aero/alpha-rad": "alpha_rad",
    "aero/beta-rad": "beta_rad",
    "velocities/p-aero-rad_sec": "p_rps",
    "velocities/q-aero-rad_sec": "q_rps",
    "velocities/r-aero-rad_sec": "r_rps",
    "fcs/elevator-pos-rad": "elevator_rad",
    "fcs/aileron-pos-rad": "aileron_rad",
    "fcs/rudder-pos-rad": "rudder_rad",
    "fcs/lef-pos-rad": "lef_rad",
    "fcs/flaperon-mix-rad": "flaperon_mix_rad",
    "fcs/speedbrake-pos-rad": "speedbrake_rad",
    "gear/gear-pos-norm": "gear_norm",
    "velocities/mach": "mach",
    "aero/qbar-psf": "qbar_psf",
    "aero/h_b-mac-ft": "h_b_mac",
}
#: Properties derived from the state and the metrics (not inputs of their own).
DERIVED_PROPERTIES = ("aero/ci2vel", "aero/bi2vel", "metrics/Sw-sqft", "metrics/bw-ft",
                      "metrics/cbarw-ft")

FORCE_AXES = ("DRAG", "SIDE", "LIFT")
MOMENT_AXES = ("ROLL", "PITCH", "YAW")
IN_TO_FT = 1.0 / 12.0


def stock_f16_xml() -> Path:
    """The F-16 definition shipped in the jsbsim wheel (same aerodynamics as the viper plant)."""
    import jsbsim

    return Path(jsbsim.get_default_root_dir()) / "aircraft" / "f16" / "f16.xml"


def default_aircraft_xml() -> Path:
    """The aircraft the project flies: the viper plant's XML when it exists, else the stock F-16.

    ``VIPER_AIRCRAFT_XML`` overrides both (used to check against another definition).
    """
    env = os.environ.get("VIPER_AIRCRAFT_XML")
    if env:
        return Path(env)
    try:
        from aircraft.f16_viper import aircraft_xml_path  # the plant's generated aircraft

        p = Path(aircraft_xml_path())
        if p.exists():
            return p
    except ImportError:
        pass
    return stock_f16_xml()


# ---------------------------------------------------------------------------------------------
# Parsed form
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Table:
    """One JSBSim table: ``args`` are the property names (row, column), grids in their units."""

    name: str
    args: tuple[str, ...]
    grids: tuple[np.ndarray, ...]
    data: np.ndarray  # shape (len(grid0),) or (len(grid0), len(grid1))

    def lookup(self, *x: float) -> float:
        """JSBSim's lookup in numpy (linear, clamped); a reference for tests."""
        if len(self.grids) == 1:
            return float(np.interp(x[0], self.grids[0], self.data))
        g0, g1 = self.grids
        col = np.array([np.interp(x[1], g1, row) for row in self.data])
        return float(np.interp(x[0], g0, col))

    def lookup_many(self, x: np.ndarray) -> np.ndarray:
        """JSBSim's lookup at many points ``x`` (n, n_args), vectorised."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if len(self.grids) == 1:
            return np.interp(x[:, 0], self.grids[0], self.data)
        g0, g1 = self.grids
        cols = np.array([np.interp(x[:, 1], g1, row) for row in self.data])  # (n0, n)
        i = np.clip(np.searchsorted(g0, x[:, 0]) - 1, 0, len(g0) - 2)
        f = np.clip((x[:, 0] - g0[i]) / (g0[i + 1] - g0[i]), 0.0, 1.0)
        k = np.arange(x.shape[0])
        return cols[i, k] * (1.0 - f) + cols[i + 1, k] * f

    @property
    def value_range(self) -> tuple[float, float]:
        return float(self.data.min()), float(self.data.max())


@dataclass(frozen=True)
class Node:
    """An operation of a JSBSim function: op in {product, sum, difference, quotient, property,
    value, table, neg}; ``arg`` is the property name, the value or the table index."""

    op: str
    children: tuple[Node, ...] = ()
    arg: object = None


@dataclass
class AeroDefinition:
    """The aerodynamics of one aircraft XML, in parsed form."""

    xml_path: Path
    wing_area_sqft: float
    wingspan_ft: float
    chord_ft: float
    aero_rp_in: np.ndarray  # structural frame, inches
    tables: list[Table] = field(default_factory=list)
    named: dict[str, Node] = field(default_factory=dict)  # top-level aero/function/*
    axes: dict[str, list[tuple[str, Node]]] = field(default_factory=dict)

    @property
    def table_args(self) -> tuple[str, ...]:
        """Distinct table arguments (property names), in order of first appearance."""
        out: list[str] = []
        for t in self.tables:
            for a in t.args:
                if a not in out:
                    out.append(a)
        return tuple(out)

    @property
    def table_names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.tables)

    def properties_read(self) -> set[str]:
        """Every property the aero functions read (to check a plant feeds them all)."""
        props: set[str] = set()

        def walk(n: Node) -> None:
            if n.op == "property":
                props.add(str(n.arg))
            for c in n.children:
                walk(c)

        for n in self.named.values():
            walk(n)
        for funcs in self.axes.values():
            for _, n in funcs:
                walk(n)
        for t in self.tables:
            props.update(t.args)
        return props


def _num(text: str | None, what: str) -> float:
    try:
        return float((text or "").strip())
    except ValueError:
        raise ValueError(f"{what}: expected a number, got {text!r}") from None


def _length_ft(el: ET.Element | None, what: str) -> float:
    if el is None:
        raise ValueError(f"aircraft XML has no {what}")
    unit = el.get("unit", "FT").upper()
    v = _num(el.text, what)
    factors = {"FT": 1.0, "IN": IN_TO_FT, "M": 1.0 / 0.3048}
    if unit not in factors:
        raise ValueError(f"{what}: unit {unit!r} not supported; allowed {sorted(factors)}")
    return v * factors[unit]


def _area_sqft(el: ET.Element | None) -> float:
    if el is None:
        raise ValueError("aircraft XML has no metrics/wingarea")
    unit = el.get("unit", "FT2").upper()
    factors = {"FT2": 1.0, "M2": 1.0 / 0.3048**2}
    if unit not in factors:
        raise ValueError(f"wingarea: unit {unit!r} not supported; allowed {sorted(factors)}")
    return _num(el.text, "wingarea") * factors[unit]


def location_in(parent: ET.Element, name: str) -> np.ndarray:
    """A named ``<location>`` child of ``parent`` in inches (structural frame)."""
    for loc in parent.findall("location"):
        if loc.get("name") == name:
            return _triplet_in(loc, name)
    raise ValueError(f"no <location name={name!r}> in <{parent.tag}>")


def _triplet_in(loc: ET.Element, what: str) -> np.ndarray:
    unit = loc.get("unit", "IN").upper()
    f = {"IN": 1.0, "FT": 12.0, "M": 1.0 / 0.0254}.get(unit)
    if f is None:
        raise ValueError(f"location {what}: unit {unit!r} not supported")
    return np.array([_num(loc.findtext(k, "0"), f"{what}/{k}") for k in "xyz"]) * f


def _parse_table(el: ET.Element, name: str) -> Table:
    ivars = el.findall("independentVar")
    if len(el.findall("tableData")) != 1:
        raise ValueError(f"table {name}: only single <tableData> tables are supported")
    rows = [r.split() for r in el.findtext("tableData", "").strip().splitlines() if r.strip()]
    if len(ivars) == 1:
        arr = np.array([[float(v) for v in r] for r in rows])
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"table {name}: a 1-D table needs two columns")
        grids: tuple[np.ndarray, ...] = (arr[:, 0],)
        data = arr[:, 1]
        args: tuple[str, ...] = (ivars[0].text.strip(),)
    elif len(ivars) == 2:
        lookup = {iv.get("lookup", "row"): iv.text.strip() for iv in ivars}
        if set(lookup) != {"row", "column"}:
            raise ValueError(f"table {name}: 2-D table needs lookup='row' and 'column'")
        cols = np.array([float(v) for v in rows[0]])
        body = np.array([[float(v) for v in r] for r in rows[1:]])
        if body.shape[1] != len(cols) + 1:
            raise ValueError(f"table {name}: rows have {body.shape[1] - 1} values, "
                             f"{len(cols)} columns declared")
        grids = (body[:, 0], cols)
        data = body[:, 1:]
        args = (lookup["row"], lookup["column"])
    else:
        raise ValueError(f"table {name}: {len(ivars)}-D tables are not supported (1-D, 2-D)")
    for g in grids:
        if np.any(np.diff(g) <= 0):
            raise ValueError(f"table {name}: breakpoints must increase strictly, got {g}")
    return Table(name=name, args=args, grids=grids, data=data)


_OPS = ("product", "sum", "difference", "quotient")


def _parse_node(el: ET.Element, fname: str, tables: list[Table]) -> Node:
    tag = el.tag
    if tag in _OPS:
        kids = tuple(_parse_node(c, fname, tables) for c in el if c.tag != "description")
        return Node(tag, kids)
    if tag == "property" or tag == "p":
        text = el.text.strip()
        if text.startswith("-"):
            return Node("neg", (Node("property", arg=text[1:]),))
        return Node("property", arg=text)
    if tag == "value" or tag == "v":
        return Node("value", arg=_num(el.text, f"{fname} value"))
    if tag == "table":
        short = fname.rsplit("/", 1)[-1]
        name = short if not any(t.name == short for t in tables) else f"{short}_{len(tables)}"
        tables.append(_parse_table(el, name))
        return Node("table", arg=len(tables) - 1)
    raise ValueError(f"aero function {fname}: element <{tag}> is not supported; allowed: "
                     f"{', '.join((*_OPS, 'property', 'value', 'table'))}")


def _parse_function(fel: ET.Element, tables: list[Table]) -> Node:
    name = fel.get("name", "?")
    ops = [c for c in fel if c.tag != "description"]
    if len(ops) != 1:
        raise ValueError(f"aero function {name}: expected one operation, got {len(ops)}")
    return _parse_node(ops[0], name, tables)


def parse_aero(xml_path: str | Path | None = None) -> AeroDefinition:
    """Read metrics and the ``<aerodynamics>`` section of a JSBSim aircraft XML."""
    path = Path(xml_path) if xml_path is not None else default_aircraft_xml()
    root = ET.parse(path).getroot()
    metrics = root.find("metrics")
    aero = root.find("aerodynamics")
    if metrics is None or aero is None:
        raise ValueError(f"{path}: needs <metrics> and <aerodynamics>")
    d = AeroDefinition(
        xml_path=path,
        wing_area_sqft=_area_sqft(metrics.find("wingarea")),
        wingspan_ft=_length_ft(metrics.find("wingspan"), "metrics/wingspan"),
        chord_ft=_length_ft(metrics.find("chord"), "metrics/chord"),
        aero_rp_in=location_in(metrics, "AERORP"),
    )
    for fel in aero.findall("function"):
        d.named[fel.get("name")] = _parse_function(fel, d.tables)
    for ax in aero.findall("axis"):
        aname = ax.get("name", "").upper()
        if aname not in FORCE_AXES + MOMENT_AXES:
            raise ValueError(f"{path}: axis {aname!r} not supported; allowed "
                             f"{FORCE_AXES + MOMENT_AXES}")
        if ax.get("frame", "BODY").upper() not in ("BODY", ""):
            raise ValueError(f"{path}: axis {aname} frame {ax.get('frame')!r}: only body moments")
        d.axes[aname] = [(f.get("name"), _parse_function(f, d.tables))
                         for f in ax.findall("function")]
    unknown = (d.properties_read() - set(PROPERTY_TO_INPUT) - set(DERIVED_PROPERTIES)
               - set(d.named))
    if unknown:
        raise ValueError(f"{path}: aero reads properties the model does not provide: "
                         f"{sorted(unknown)}; known: {sorted(PROPERTY_TO_INPUT)}")
    return d


# ---------------------------------------------------------------------------------------------
# CasADi
# ---------------------------------------------------------------------------------------------


def _interp(t: Table, x: list[ca.SX]) -> ca.SX:
    """JSBSim lookup as a CasADi linear interpolant with inputs clamped to the table's ends."""
    f = ca.interpolant(f"tbl_{t.name}", "linear", [list(g) for g in t.grids],
                       np.asarray(t.data).ravel(order="F").tolist())
    xc = [ca.fmin(ca.fmax(xi, float(g[0])), float(g[-1])) for xi, g in zip(x, t.grids,
                                                                          strict=True)]
    return f(ca.vertcat(*xc))


def build_table_function(d: AeroDefinition) -> ca.Function:
    """``aero_tables(targs) -> tvals``: every table lookup; targs ordered as ``d.table_args``."""
    targs = ca.SX.sym("targs", len(d.table_args))
    idx = {a: i for i, a in enumerate(d.table_args)}
    vals = [_interp(t, [targs[idx[a]] for a in t.args]) for t in d.tables]
    return ca.Function("aero_tables", [targs], [ca.vertcat(*vals)], ["targs"], ["tvals"])


def _smooth_ramp(u: ca.SX, w: float) -> ca.SX:
    """``max(u, 0)`` with its corner replaced by a parabola over ``|u| < w`` (C1, off by at
    most ``w / 4`` at ``u = 0``, exact for ``|u| >= w``)."""
    a = ca.fmin(ca.fmax(u + w, 0.0), 2.0 * w)
    return a * a / (4.0 * w) + ca.fmax(u - w, 0.0)


def _smooth_hats(x: ca.SX, grid: np.ndarray, corner: float) -> ca.SX:
    """The clamped linear interpolation's weights of each grid point at ``x``, their corners
    (at each grid point, and the clamps at the ends) rounded over ``corner`` times the
    narrower neighbouring cell. Weights still sum to one."""
    g = np.asarray(grid, float)
    cells = np.diff(g)
    widths = corner * np.minimum(np.r_[cells[0], cells], np.r_[cells, cells[-1]])
    ramps = ca.vertcat(*[_smooth_ramp(x - gi, wi) for gi, wi in zip(g, widths, strict=True)])
    clamp = ramps[:-1] - ramps[1:]  # each cell's share of x, in [0, cell]
    slopes = (np.eye(len(g))[1:] - np.eye(len(g))[:-1]).T / cells  # (m, m-1)
    return ca.DM(np.eye(len(g))[0]) + ca.mtimes(ca.DM(slopes), clamp)


def build_smooth_table_function(d: AeroDefinition, corner: float = 0.05) -> ca.Function:
    """:func:`build_table_function` with every corner of the linear interpolation rounded:
    over ``corner`` (a share of the neighbouring cells) around each breakpoint and table end.

    For solvers that need smooth derivatives (a Newton method cycles when an optimum sits on a
    breakpoint, and the F-16's alpha grid is every 5 deg: 30, 40 and 45 deg are breakpoints).
    Differs from the tables only within ``corner`` of a breakpoint, by at most a quarter of
    the smoothing width times the jump of slope there; equal elsewhere.
    """
    targs = ca.SX.sym("targs", len(d.table_args))
    idx = {a: i for i, a in enumerate(d.table_args)}
    hats: dict[tuple, ca.SX] = {}

    def weights(arg: str, grid: np.ndarray) -> ca.SX:
        key = (arg, tuple(np.asarray(grid).tolist()))
        if key not in hats:
            hats[key] = _smooth_hats(targs[idx[arg]], grid, corner)
        return hats[key]

    vals = []
    for t in d.tables:
        w = [weights(a, g) for a, g in zip(t.args, t.grids, strict=True)]
        data = ca.DM(np.asarray(t.data, float))
        vals.append(ca.dot(data, w[0]) if len(w) == 1 else ca.dot(w[0], ca.mtimes(data, w[1])))
    return ca.Function("aero_tables_smooth", [targs], [ca.vertcat(*vals)], ["targs"], ["tvals"])


def table_args_expr(d: AeroDefinition, ain: ca.SX) -> ca.SX:
    """The table arguments as expressions of the aerodynamic state vector."""
    return ca.vertcat(*[ain[AERO_IN.index(PROPERTY_TO_INPUT[a])] for a in d.table_args])


def wind_to_body(alpha: ca.SX, beta: ca.SX) -> ca.SX:
    """JSBSim's ``Tw2b``: wind-axis vector to body axes."""
    ca_, sa, cb, sb = ca.cos(alpha), ca.sin(alpha), ca.cos(beta), ca.sin(beta)
    return ca.vertcat(
        ca.horzcat(ca_ * cb, -ca_ * sb, -sa),
        ca.horzcat(sb, cb, 0),
        ca.horzcat(sa * cb, -sa * sb, ca_),
    )


def build_aero_function(
    d: AeroDefinition,
    rp_body_ft: np.ndarray,
    tables_fn: ca.Function | None = None,
    sym: type = ca.SX,
) -> ca.Function:
    """``aero(ain) -> (f_body lbf, m_cg lbf ft, f_dsl lbf)``.

    ``rp_body_ft``: AERORP relative to the CG, body axes (x fwd, y right, z down), ft.
    ``tables_fn``: the table layer, ``build_table_function(d)`` by default or a surrogate with
    the same signature. ``f_dsl`` is (drag, side, lift), the sums of the three force axes.
    """
    tables_fn = tables_fn if tables_fn is not None else build_table_function(d)
    ain = sym.sym("ain", N_AERO_IN)
    x = {n: ain[i] for i, n in enumerate(AERO_IN)}
    tvals = tables_fn(table_args_expr(d, ain))
    vt = x["vt_fps"]
    props: dict[str, object] = {p: x[n] for p, n in PROPERTY_TO_INPUT.items()}
    props.update({
        "aero/ci2vel": d.chord_ft / (2.0 * vt),
        "aero/bi2vel": d.wingspan_ft / (2.0 * vt),
        "metrics/Sw-sqft": d.wing_area_sqft,
        "metrics/bw-ft": d.wingspan_ft,
        "metrics/cbarw-ft": d.chord_ft,
    })

    def ev(n: Node):
        if n.op == "property":
            return props[n.arg]
        if n.op == "value":
            return n.arg
        if n.op == "table":
            return tvals[n.arg]
        if n.op == "neg":
            return -ev(n.children[0])
        vals = [ev(c) for c in n.children]
        if n.op == "product":
            out = vals[0]
            for v in vals[1:]:
                out = out * v
            return out
        if n.op == "sum":
            return sum(vals[1:], vals[0])
        if n.op == "difference":
            out = vals[0]
            for v in vals[1:]:
                out = out - v
            return out
        if n.op == "quotient":
            return vals[0] / vals[1]
        raise AssertionError(n.op)

    for name, node in d.named.items():  # e.g. aero/function/kCLge, read by the axes below
        props[name] = ev(node)

    def axis_sum(a: str):
        return sum((ev(n) for _, n in d.axes.get(a, [])), sym(0))

    drag, side, lift = (axis_sum(a) for a in FORCE_AXES)
    f_body = ca.mtimes(wind_to_body(x["alpha_rad"], x["beta_rad"]), ca.vertcat(-drag, side, -lift))
    m_rp = ca.vertcat(*(axis_sum(a) for a in MOMENT_AXES))
    m_cg = m_rp + ca.cross(ca.DM(np.asarray(rp_body_ft, dtype=float)), f_body)
    return ca.Function("aero", [ain], [f_body, m_cg, ca.vertcat(drag, side, lift)],
                       ["ain"], ["f_body", "m_cg", "f_dsl"])


def structural_to_body_ft(r_in: np.ndarray, cg_in: np.ndarray) -> np.ndarray:
    """JSBSim's ``StructuralToBody``: structural inches (x aft, z up) -> body ft about the CG."""
    r_in, cg_in = np.asarray(r_in, float), np.asarray(cg_in, float)
    return IN_TO_FT * np.array([cg_in[0] - r_in[0], r_in[1] - cg_in[1], cg_in[2] - r_in[2]])


# ---------------------------------------------------------------------------------------------
# JSBSim as the reference: evaluate its aerodynamics at exactly a given state
# ---------------------------------------------------------------------------------------------

#: ``fcs/*`` properties written directly in the probe (its flight control is removed).
PROBE_SURFACES = {
    "elevator_rad": "fcs/elevator-pos-rad",
    "aileron_rad": "fcs/aileron-pos-rad",
    "rudder_rad": "fcs/rudder-pos-rad",
    "lef_rad": "fcs/lef-pos-rad",
    "flaperon_mix_rad": "fcs/flaperon-mix-rad",
    "speedbrake_rad": "fcs/speedbrake-pos-rad",
    "gear_norm": "gear/gear-pos-norm",
    # JSBSim's throttle position 0..2 (above 1 afterburner); FGFCS copies the command into
    # the position every run, so the command is what is written.
    "throttle_pos_norm": "fcs/throttle-cmd-norm",
}


def make_probe_fdm(xml_path: str | Path | None = None, workdir: str | Path | None = None,
                   keep_engine: bool = False, planet: dict[str, float] | None = None):
    """A JSBSim FDM of the aircraft with flight control and engine removed, to evaluate its aero.

    The XML is copied (with its directory, for the systems files) to ``workdir`` with
    ``<flight_control>`` replaced by bare property declarations, so surface positions written
    with property writes stay as written: ``run_ic`` then evaluates every model once at exactly
    the initial condition and surfaces given. The aerodynamics section is copied verbatim.
    ``keep_engine``: keep the engine, started running (``run_ic`` evaluates it in JSBSim's trim
    phase: N2 at the throttle's steady value); write ``fcs/throttle-cmd-norm`` directly.
    ``planet``: replace JSBSim's rotating WGS84 Earth by a sphere, keys ``radius_ft``,
    ``gm_ft3_s2``, ``rotation_rad_s`` (standard GM/r^2 gravity), to check the flat-Earth
    model's derivatives without the Earth-rotation terms it leaves out.
    """
    import re
    import shutil
    import tempfile

    import jsbsim

    src = Path(xml_path) if xml_path is not None else default_aircraft_xml()
    work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="viper_probe_"))
    name = src.stem + "_probe"
    dst_dir = work / "aircraft" / name
    shutil.rmtree(dst_dir, ignore_errors=True)
    shutil.copytree(src.parent, dst_dir)
    text = src.read_text()
    decl = "\n".join(f"  <property>{p}</property>" for p in
                     ("fcs/lef-pos-rad", "fcs/flaperon-mix-rad", "fcs/aileron-pos-rad"))
    probe_fcs = f'<flight_control name="probe">\n{decl}\n </flight_control>'
    text, n = re.subn(r"<flight_control.*?</flight_control>", probe_fcs, text, flags=re.S)
    if n == 0:  # no flight control section: add the declarations before the aerodynamics
        text = text.replace("<aerodynamics>", probe_fcs + "\n <aerodynamics>", 1)
    text = re.sub(r"<system\b[^>]*?/>|<system\b.*?</system>", "", text, flags=re.S)
    # No engine: a shut-down turbine evaluated by run_ic can return NaN thrust, which NaNs
    # the state through the (zero-length) integration step. The tanks stay, so mass and CG
    # are the aircraft's.
    if not keep_engine:
        text = re.sub(r"<engine\b.*?</engine>", "", text, flags=re.S)
    (dst_dir / f"{name}.xml").write_text(text)
    root = Path(jsbsim.get_default_root_dir())
    fdm = jsbsim.FGFDMExec(str(root), None)
    fdm.set_debug_level(0)
    fdm.set_aircraft_path(str(work / "aircraft"))
    fdm.set_engine_path(str(root / "engine"))
    fdm.set_systems_path(str(root / "systems"))
    if planet is not None:
        pfile = work / "planet.xml"
        pfile.write_text(
            '<?xml version="1.0"?>\n<planet name="probe">\n'
            f' <semimajor_axis unit="FT"> {planet["radius_ft"]!r} </semimajor_axis>\n'
            f' <semiminor_axis unit="FT"> {planet["radius_ft"]!r} </semiminor_axis>\n'
            f' <rotation_rate unit="RAD/SEC"> {planet.get("rotation_rad_s", 0.0)!r} '
            '</rotation_rate>\n'
            f' <GM unit="FT3/SEC2"> {planet["gm_ft3_s2"]!r} </GM>\n <J2> 0.0 </J2>\n</planet>\n')
        if not fdm.load_planet(str(pfile), False):
            raise RuntimeError(f"JSBSim could not load the planet file {pfile}")
        fdm["simulation/gravity-model"] = 0
    if not fdm.load_model(name):
        raise RuntimeError(f"JSBSim could not load the probe copy of {src}")
    if keep_engine:
        fdm["propulsion/set-running"] = -1
    return fdm


def probe_set_state(fdm, vt_fps: float, alpha: float, beta: float, p: float, q: float,
                    r: float, h_ft: float, phi: float = 0.0, theta: float = 0.0,
                    psi: float = 0.0, surfaces: dict[str, float] | None = None) -> None:
    """Put the probe FDM at a state (calm air) with surfaces, and evaluate every model once.

    The velocity goes in as body components (u, v, w): setting ``ic/alpha-rad`` and friends
    makes JSBSim re-solve its flight-path angles from the previous initial condition, which
    turns NaN for some sequences of states.
    """
    u = vt_fps * np.cos(alpha) * np.cos(beta)
    v = vt_fps * np.sin(beta)
    w = vt_fps * np.sin(alpha) * np.cos(beta)
    for k, val in (("h-sl-ft", h_ft), ("phi-rad", phi), ("theta-rad", theta),
                   ("psi-true-rad", psi), ("u-fps", u), ("v-fps", v), ("w-fps", w),
                   ("p-rad_sec", p), ("q-rad_sec", q), ("r-rad_sec", r)):
        fdm[f"ic/{k}"] = val
    for k, v in (surfaces or {}).items():
        if k not in PROBE_SURFACES:
            raise ValueError(f"unknown surface {k!r}; allowed {sorted(PROBE_SURFACES)}")
        fdm[PROBE_SURFACES[k]] = v
    fdm.run_ic()


def probe_aero_in(fdm) -> np.ndarray:
    """The aerodynamic state vector (:data:`AERO_IN`) as JSBSim currently sees it."""
    props = {"vt_fps": "velocities/vt-fps", **{n: p for p, n in PROPERTY_TO_INPUT.items()}}
    props.update({k: v for k, v in PROBE_SURFACES.items() if k in AERO_IN})
    return np.array([fdm[props[n]] for n in AERO_IN])


def probe_aero_out(fdm) -> dict[str, np.ndarray]:
    """JSBSim's aero forces (body, lbf), moments about the CG (lbf ft) and wind-axis forces.

    ``forces/fw{x,y,z}-aero-lbs`` are drag, side force and lift as positive numbers, i.e. the
    same as the assembly's ``f_dsl``.
    """
    return {
        "f_body": np.array([fdm[f"forces/fb{a}-aero-lbs"] for a in "xyz"]),
        "m_cg": np.array([fdm[f"moments/{a}-aero-lbsft"] for a in "lmn"]),
        "f_wind": np.array([fdm[f"forces/fw{a}-aero-lbs"] for a in "xyz"]),
    }
