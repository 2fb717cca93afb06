"""The F-16 prediction model in CasADi: 6-DOF rigid body, JSBSim's numbers, pluggable aero.

State and input are the project's (:mod:`aircraft.states`):
``x = [Vt, alpha, beta, phi, theta, psi, p, q, r, h, Pa]``, ``u = [throttle, de, da, dr]``;
north and east positions ride along in :attr:`F16Model.f_full`.

Equations (dissertation ch. 1.2): body forces (eqs 1.1-1.3) turned into Vt, alpha, beta
(eqs 1.22-1.27), Euler kinematics (1.4-1.6), moments with JSBSim's full inertia matrix
(``pqr_dot = J^-1 (M - w x J w)``, which is eqs 1.7-1.9 with Ixy = Iyz = 0), navigation
(1.10-1.12, with the DCM's textbook terms; eq 1.10's "-cos psi sin psi" is a misprint of
"-cos phi sin psi", and eq 1.5's "+ r sin phi" of "- r sin phi"). Flat, non-rotating Earth
with gravity falling off as (R / (R + h))^2.

Everything numeric comes from the JSBSim files, parsed:

* mass, CG and inertia: ``<mass_balance>`` (empty weight, base CG and inertia, point masses)
  plus the fuel in the ``<propulsion>`` tanks, combined as JSBSim's ``FGMassBalance`` does
  (parallel-axis terms about the total CG). Fuel burn is not modelled (mass fixed per model).
* aerodynamics: :mod:`aircraft.aero` (the tables, or a surrogate with the same signature), with
  the moment transfer from the AERORP to the CG.
* atmosphere: the 1976 US Standard Atmosphere as JSBSim's ``FGStandardAtmosphere`` evaluates it
  (geopotential altitude, layer lapse rates), checked against JSBSim's ``atmosphere/*``.
* engine: the F100's thrust tables from the engine XML (idle, military, afterburner vs Mach and
  density altitude, which in a standard day is the altitude itself) combined like
  ``FGTurbine::Run``, thrust along the thruster's axis at its location. Pa follows the plant's
  definition (:mod:`aircraft.jsbsim_plant`): 0 idle, 50 military, 100 full afterburner, dry part
  ``50 n2norm^2``. Dry spool: JSBSim's N2 ``Seek`` (rate-limited; its acceleration depends on
  N2 and density, deceleration 3x) smoothed with tanh over 0.5 % N2 so it is differentiable;
  the afterburner part, instantaneous in JSBSim, is a 0.05 s first-order lag here (the model's
  Pa is continuous). A model Pa above 50 means N2 at maximum plus afterburner.

Gravity: by default the effective gravity the plant feels (JSBSim's WGS84 J2 gravitation minus
the centrifugal term at the equator, where the plant flies). Not modelled, by choice: the
Coriolis term (zero flying north or south at the equator, up to 2 Omega V = 0.13 ft/s^2 flying
east or west at 900 ft/s) and the curvature of "level" flight over a round Earth (V^2/R, about
0.03 ft/s^2), actuator lags (the plant's 20.2 rad/s; the model takes surface positions),
engine angular momentum (JSBSim's turbine has none either).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from aircraft import aero
from aircraft.states import N_G, N_U, N_X, G, S, U

LBTOSLUG = 1.0 / 32.174049  # JSBSim's lbtoslug
G0_FPS2 = 9.80665 / 0.3048  # standard gravity
EARTH_RADIUS_FT = 6356766.0 / 0.3048  # 1976 standard atmosphere's geopotential radius
# JSBSim's default planet (FGInertial: WGS84 GM, J2, semimajor axis, rotation rate); the plant
# flies it at latitude 0, where gravity is radial and the centrifugal term is largest.
_WGS84_GM = 14.0764417572e15  # ft^3/s^2
_WGS84_J2 = 1.08262982e-03
_WGS84_A_FT = 20925646.32546
_OMEGA_EARTH = 0.00007292115  # rad/s
#: Effective gravity at sea level on the equator as JSBSim's plant sees it: J2 gravitation
#: minus the centrifugal acceleration of the rotating Earth (32.0876 ft/s^2). The model's default.
G_EQUATOR_FPS2 = (_WGS84_GM / _WGS84_A_FT**2 * (1.0 + 1.5 * _WGS84_J2)
                  - _OMEGA_EARTH**2 * _WGS84_A_FT)


# ---------------------------------------------------------------------------------------------
# Mass properties
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MassProperties:
    """Total mass (slug), CG (structural in) and inertia matrix J about the CG (slug ft^2),
    J as JSBSim's ``mJ``: off-diagonals are minus the products of inertia."""

    mass_slug: float
    cg_in: np.ndarray
    J: np.ndarray

    @property
    def weight_lbs(self) -> float:
        return self.mass_slug / LBTOSLUG


def _pointmass_inertia(mass_slug: float, r_in: np.ndarray, cg_in: np.ndarray) -> np.ndarray:
    """JSBSim's ``GetPointmassInertia``: a point mass's inertia about the CG, body axes."""
    v = aero.structural_to_body_ft(r_in, cg_in)
    sv = mass_slug * v
    xx, yy, zz = sv * v
    xy, xz, yz = -sv[0] * v[1], -sv[0] * v[2], -sv[1] * v[2]
    return np.array([[yy + zz, xy, xz], [xy, xx + zz, yz], [xz, yz, xx + yy]])


def _value(el: ET.Element, tag: str, unit_default: str, factors: dict[str, float]) -> float:
    child = el.find(tag)
    if child is None:
        return 0.0
    unit = child.get("unit", unit_default).upper()
    if unit not in factors:
        raise ValueError(f"<{tag}> unit {unit!r} not supported; allowed {sorted(factors)}")
    return float(child.text) * factors[unit]


def parse_mass(xml_path: str | Path | None = None) -> MassProperties:
    """Mass, CG and inertia of the aircraft with its tanks' initial contents (JSBSim's way)."""
    path = Path(xml_path) if xml_path is not None else aero.default_aircraft_xml()
    root = ET.parse(path).getroot()
    mb = root.find("mass_balance")
    if mb is None:
        raise ValueError(f"{path}: no <mass_balance>")
    inertia = {"SLUG*FT2": 1.0, "KG*M2": 0.737562149}
    lbs = {"LBS": 1.0, "KG": 2.20462262}
    ixx, iyy, izz, ixy, ixz, iyz = (_value(mb, k, "SLUG*FT2", inertia)
                                    for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"))
    if mb.get("negated_crossproduct_inertia", "true").lower() == "false":
        ixy, ixz, iyz = -ixy, -ixz, -iyz
    base_j = np.array([[ixx, -ixy, ixz], [-ixy, iyy, -iyz], [ixz, -iyz, izz]])
    empty_w = _value(mb, "emptywt", "LBS", lbs)
    base_cg = aero.location_in(mb, "CG")
    masses: list[tuple[float, np.ndarray]] = []  # (weight lbs, location in)
    for pm in mb.findall("pointmass"):
        if pm.find("form") is not None:
            raise ValueError(f"{path}: pointmass {pm.get('name')} with a <form> not supported")
        masses.append((_value(pm, "weight", "LBS", lbs), aero._triplet_in(pm.find("location"),
                                                                          "pointmass")))
    prop = root.find("propulsion")
    for tank in ([] if prop is None else prop.findall("tank")):
        if tank.find("radius") is not None:
            raise ValueError(f"{path}: tanks with a radius (own inertia) not supported")
        masses.append((_value(tank, "contents", "LBS", lbs),
                       aero._triplet_in(tank.find("location"), "tank")))
    weight = empty_w + sum(w for w, _ in masses)
    cg = (empty_w * base_cg + sum(w * r for w, r in masses)) / weight
    J = base_j + _pointmass_inertia(LBTOSLUG * empty_w, base_cg, cg)
    for w, r in masses:
        J = J + _pointmass_inertia(LBTOSLUG * w, r, cg)
    return MassProperties(mass_slug=LBTOSLUG * weight, cg_in=cg, J=J)


# ---------------------------------------------------------------------------------------------
# Atmosphere (1976 US standard, as JSBSim's FGStandardAtmosphere)
# ---------------------------------------------------------------------------------------------

_RSTAR = 8.31432  # J/(mol K), the 1976 standard's gas constant
_MAIR = 28.9645 / 1000.0  # kg/mol, JSBSim's
_FT = 0.3048
_R_ENG = _RSTAR / _MAIR / _FT**2 / 1.8  # ft lbf/(slug R): m^2/(s^2 K) -> ft^2/(s^2 R)
_GAMMA = 1.4
# geopotential ft, lapse R/ft: base temperature 518.67 R (288.15 K)
_LAYERS_KM = [(0.0, -6.5), (11.0, 0.0), (20.0, 1.0), (32.0, 2.8), (47.0, 0.0), (51.0, -2.8),
              (71.0, -2.0)]
_P0_PSF = 2116.228  # JSBSim's sea-level pressure (101325 Pa)
_T0_R = 518.67


def _layers() -> list[tuple[float, float, float, float]]:
    """(base geopotential ft, base T R, lapse R/ft, base P psf) per layer, computed once."""
    g0 = G0_FPS2
    out = []
    t, p = _T0_R, _P0_PSF
    for i, (hk, lapse_k_per_km) in enumerate(_LAYERS_KM):
        hb = hk * 1000.0 / _FT
        lapse = lapse_k_per_km * 1.8 / (1000.0 / _FT)
        out.append((hb, t, lapse, p))
        if i + 1 < len(_LAYERS_KM):
            dh = _LAYERS_KM[i + 1][0] * 1000.0 / _FT - hb
            if lapse == 0.0:
                p = p * np.exp(-g0 * dh / (_R_ENG * t))
            else:
                p = p * ((t + lapse * dh) / t) ** (-g0 / (_R_ENG * lapse))
            t = t + lapse * dh
    return out


_LAYER_TABLE = _layers()
_LAYERS = np.array(_LAYER_TABLE, float)  # (base ft, base T R, lapse R/ft, base P psf)


def atmosphere(h_ft):
    """(T R, P psf, rho slug/ft^3, a ft/s) at geometric altitude ``h_ft`` (numpy or CasADi).

    Layers below 71 km geopotential; the controller envelope lives in the first two.
    """
    if not isinstance(h_ft, ca.SX | ca.MX):  # numpy: each altitude's layer looked up
        hg = np.asarray(h_ft, float) * EARTH_RADIUS_FT / (EARTH_RADIUS_FT + np.asarray(h_ft, float))
        hb, tb, lapse, pb = (_LAYERS[:, j] for j in range(4))
        i = np.clip(np.searchsorted(hb, hg, side="right") - 1, 0, len(hb) - 1)
        dh = hg - hb[i]
        T = tb[i] + lapse[i] * dh
        iso = lapse[i] == 0.0
        power = -G0_FPS2 / (_R_ENG * np.where(iso, 1.0, lapse[i]))
        P = np.where(iso, pb[i] * np.exp(-G0_FPS2 * dh / (_R_ENG * tb[i])),
                     pb[i] * (T / tb[i]) ** power)
        rho = P / (_R_ENG * T)
        return T, P, rho, np.sqrt(_GAMMA * _R_ENG * T)
    exp, where = ca.exp, ca.if_else
    hg = h_ft * EARTH_RADIUS_FT / (EARTH_RADIUS_FT + h_ft)
    T = P = None
    for i in range(len(_LAYER_TABLE) - 1, -1, -1):  # top layer first, lower ones override
        hb, tb, lapse, pb = _LAYER_TABLE[i]
        dh = hg - hb
        if lapse == 0.0:
            t_l = tb + 0.0 * dh
            p_l = pb * exp(-G0_FPS2 * dh / (_R_ENG * tb))
        else:
            t_l = tb + lapse * dh
            p_l = pb * (t_l / tb) ** (-G0_FPS2 / (_R_ENG * lapse))
        if T is None:
            T, P = t_l, p_l
        else:
            top = _LAYER_TABLE[i + 1][0]
            T, P = where(hg < top, t_l, T), where(hg < top, p_l, P)
    rho = P / (_R_ENG * T)
    a = (_GAMMA * _R_ENG * T) ** 0.5
    return T, P, rho, a


RHO0 = float(atmosphere(0.0)[2])


# ---------------------------------------------------------------------------------------------
# Engine
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Engine:
    """The turbine of the aircraft XML: thrust tables and spool constants, thruster geometry."""

    mil_thrust: float
    max_thrust: float
    idle: aero.Table
    mil: aero.Table
    aug: aero.Table
    idle_n2: float
    max_n2: float
    delay: float  # JSBSim's 90 / (bypass + 3), %N2/s
    location_in: np.ndarray
    direction_body: np.ndarray


def parse_engine(xml_path: str | Path | None = None) -> Engine:
    """The (single) turbine engine of the aircraft XML and its thruster."""
    import jsbsim

    path = Path(xml_path) if xml_path is not None else aero.default_aircraft_xml()
    root = ET.parse(path).getroot()
    engines = root.findall("propulsion/engine")
    if len(engines) != 1:
        raise ValueError(f"{path}: the model supports one engine, found {len(engines)}")
    e = engines[0]
    efile = Path(jsbsim.get_default_root_dir()) / "engine" / (e.get("file") + ".xml")
    for cand in (path.parent / "Engines" / (e.get("file") + ".xml"),
                 path.parent / (e.get("file") + ".xml")):
        if cand.exists():
            efile = cand
    te = ET.parse(efile).getroot()
    if te.tag != "turbine_engine":
        raise ValueError(f"{efile}: only turbine engines are modelled, got <{te.tag}>")
    if int(float(te.findtext("augmethod", "0"))) != 2:
        raise ValueError(f"{efile}: only augmethod 2 (afterburner blended by throttle) modelled")
    tables = {}
    for fn in te.findall("function"):
        tables[fn.get("name")] = aero._parse_table(fn.find("table"), fn.get("name"))
    for k in ("IdleThrust", "MilThrust", "AugThrust"):
        if k not in tables:
            raise ValueError(f"{efile}: no {k} table")
        if tables[k].args != ("velocities/mach", "atmosphere/density-altitude"):
            raise ValueError(f"{efile}: {k} must read (mach, density-altitude)")
    th = e.find("thruster")
    orient = th.find("orient")
    if orient is not None and any(abs(float(orient.findtext(k, "0"))) > 0
                                  for k in ("roll", "pitch", "yaw")):
        raise ValueError(f"{path}: tilted thrusters are not modelled")
    return Engine(
        mil_thrust=float(te.findtext("milthrust")), max_thrust=float(te.findtext("maxthrust")),
        idle=tables["IdleThrust"], mil=tables["MilThrust"], aug=tables["AugThrust"],
        idle_n2=float(te.findtext("idlen2")), max_n2=float(te.findtext("maxn2")),
        delay=90.0 / (float(te.findtext("bypassratio", "0")) + 3.0),
        location_in=aero._triplet_in(th.find("location"), "thruster"),
        direction_body=np.array([1.0, 0.0, 0.0]),
    )


def _lookup2(t: aero.Table, x0, x1):
    f = ca.interpolant(f"eng_{t.name}", "linear", [list(g) for g in t.grids],
                       np.asarray(t.data).ravel(order="F").tolist())
    return f(ca.vertcat(ca.fmin(ca.fmax(x0, t.grids[0][0]), t.grids[0][-1]),
                        ca.fmin(ca.fmax(x1, t.grids[1][0]), t.grids[1][-1])))


def thrust_lbf(eng: Engine, pa, mach, h_ft):
    """Thrust (lbf) at engine power Pa (%), Mach and altitude (standard day)."""
    dry_frac = ca.fmin(ca.fmax(pa, 0.0), 50.0) / 50.0  # = n2norm^2
    ab = ca.fmin(ca.fmax(pa - 50.0, 0.0), 50.0) / 50.0
    idle = eng.mil_thrust * _lookup2(eng.idle, mach, h_ft)
    mil = (eng.mil_thrust - idle) * _lookup2(eng.mil, mach, h_ft)
    dry = idle + mil * dry_frac
    return dry + (eng.max_thrust * _lookup2(eng.aug, mach, h_ft) - dry) * ab


def pa_dot(eng: Engine, pa, throttle, sigma, smooth_pct: float = 0.5, tau_ab_s: float = 0.05):
    """Engine power rate (%/s): JSBSim's N2 spool (smoothed Seek) and a fast afterburner lag."""
    tpos = 2.0 * throttle  # the plant's throttle-pos-norm
    tp = ca.fmin(ca.fmax(tpos, 0.0), 1.0)
    aug = ca.fmin(ca.fmax(tpos - 1.0, 0.0), 1.0)
    dry = ca.fmin(ca.fmax(pa, 0.0), 50.0)
    n2norm = ca.sqrt(dry / 50.0 + 1e-12)
    n = ca.fmin(n2norm + 0.1, 1.0)
    spoolup = eng.delay / (1.0 + 3.0 * (1.0 - n) ** 3 + (1.0 - sigma))  # %N2/s
    err = (tp - n2norm) * (eng.max_n2 - eng.idle_n2)  # %N2
    w = smooth_pct
    rate = spoolup * (2.0 - ca.tanh(err / w)) * ca.tanh(err / w)  # up: spoolup, down: 3x
    n2dot = rate / (eng.max_n2 - eng.idle_n2)
    dry_dot = 100.0 * n2norm * n2dot  # d(50 n2norm^2)/dt
    ab_dot = (50.0 + 50.0 * aug - pa) / tau_ab_s
    # At or above military the afterburner lag drives Pa (down to 50 when the AB is off);
    # below it the spool (an AB command means tp = 1, so N2 spools to full first).
    return ca.if_else(pa >= 50.0, ab_dot, dry_dot)


# ---------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------


@dataclass
class F16Model:
    """The CasADi F-16: ``f(x, u) -> xdot`` (and friends), aero pluggable."""

    f: ca.Function  # (x[11], u[4]) -> xdot[11]
    f_full: ca.Function  # (x[11], u[4]) -> (xdot[11], north_dot, east_dot)
    forces: ca.Function  # (x, u) -> (f_body_total[3] lbf (no gravity), m_cg[3] lbf ft, thrust)
    f_gravity: ca.Function  # (z[N_G], u[4]) -> zdot: attitude as gravity in body axes
    aero_fn: ca.Function
    mass: MassProperties
    engine: Engine
    aero_def: aero.AeroDefinition
    g0_fps2: float
    fixed_surfaces: dict[str, float] = field(default_factory=dict)

    def xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.array(self.f(x, u)).ravel()


def build_model(
    xml_path: str | Path | None = None,
    tables_fn: ca.Function | None = None,
    sym: type = ca.SX,
    g0_fps2: float = G_EQUATOR_FPS2,
    lef_rad: float = 0.0,
    flaperon_mix_rad: float = 0.0,
    speedbrake_rad: float = 0.0,
    gear_norm: float = 0.0,
    engine_smooth_pct: float = 0.5,
) -> F16Model:
    """Build the model of the aircraft XML (the viper plant's by default).

    ``tables_fn``: the aero table layer (JSBSim tables if None, else e.g. the NN surrogate's
    :func:`surrogates.export.surrogate_tables_function`). The surfaces the plant holds fixed
    (leading-edge flap, flaperon mix, speed brake, gear) are constants of the model.
    ``engine_smooth_pct``: the %N2 over which the spool's rate limit is smoothed (tanh). Near
    its equilibrium the smoothed spool is a lag of time constant ``w / (2 spool rate)``:
    0.5 % (JSBSim's behaviour, the default) is ~0.01 s, stiff for an explicit integrator at
    MPC intervals; prediction models use a few percent.
    """
    d = aero.parse_aero(xml_path)
    mp = parse_mass(xml_path)
    eng = parse_engine(xml_path)
    rp = aero.structural_to_body_ft(d.aero_rp_in, mp.cg_in)
    aero_fn = aero.build_aero_function(d, rp, tables_fn=tables_fn, sym=sym)
    r_thr = aero.structural_to_body_ft(eng.location_in, mp.cg_in)
    J = ca.DM(mp.J)
    Jinv = ca.DM(np.linalg.inv(mp.J))

    def rigid_body(vt, alpha, beta, g_hat, w_b, h, pa, u):
        """Derivatives of (Vt, alpha, beta, p, q, r, h, Pa), the body forces and moments, the
        body velocity and its derivative, given the attitude only as the unit vector of gravity
        in body axes ``g_hat`` (= [-sin theta, sin phi cos theta, cos phi cos theta]): that is
        all the dynamics need of it, and it has no singularity at theta = +-90 deg."""
        _, _, rho, a_snd = atmosphere(h)
        mach = vt / a_snd
        qbar = 0.5 * rho * vt**2
        # JSBSim's aero/h_b-mac-ft: (h_agl - z_local of the AERORP) / span, terrain at sea level
        h_b = (h - ca.dot(g_hat, ca.DM(rp))) / d.wingspan_ft
        ain_vals = {
            "vt_fps": vt, "alpha_rad": alpha, "beta_rad": beta,
            "p_rps": w_b[0], "q_rps": w_b[1], "r_rps": w_b[2],
            "elevator_rad": u[U.ELEVATOR], "aileron_rad": u[U.AILERON],
            "rudder_rad": u[U.RUDDER],
            "lef_rad": lef_rad, "flaperon_mix_rad": flaperon_mix_rad,
            "speedbrake_rad": speedbrake_rad, "gear_norm": gear_norm,
            "mach": mach, "qbar_psf": qbar, "h_b_mac": h_b,
        }
        ain = ca.vertcat(*[ain_vals[n] for n in aero.AERO_IN])
        f_aero, m_aero, _ = aero_fn(ain)
        thrust = thrust_lbf(eng, pa, mach, h)
        f_thr = thrust * ca.DM(eng.direction_body)
        f_tot = f_aero + f_thr
        m_tot = m_aero + ca.cross(ca.DM(r_thr), f_thr)
        # translational: body velocity derivative (eqs 1.1-1.3), gravity in body axes
        uvw = ca.vertcat(vt * ca.cos(alpha) * ca.cos(beta), vt * ca.sin(beta),
                         vt * ca.sin(alpha) * ca.cos(beta))
        g = g0_fps2 * (EARTH_RADIUS_FT / (EARTH_RADIUS_FT + h)) ** 2
        uvw_dot = f_tot / mp.mass_slug + g * g_hat - ca.cross(w_b, uvw)
        U_, V_, W_ = uvw[0], uvw[1], uvw[2]
        vt_dot = (U_ * uvw_dot[0] + V_ * uvw_dot[1] + W_ * uvw_dot[2]) / vt  # 1.25
        alpha_dot = (U_ * uvw_dot[2] - W_ * uvw_dot[0]) / (U_**2 + W_**2)  # 1.26
        beta_dot = (uvw_dot[1] * vt - V_ * vt_dot) / (vt**2 * ca.cos(beta))  # 1.27
        # rotational (1.7-1.9 with the full J)
        w_dot = ca.mtimes(Jinv, m_tot - ca.cross(w_b, ca.mtimes(J, w_b)))
        h_dot = -ca.dot(g_hat, uvw)  # (1.12): minus the velocity's component along gravity
        padot = pa_dot(eng, pa, u[U.THROTTLE], rho / RHO0, smooth_pct=engine_smooth_pct)
        return (vt_dot, alpha_dot, beta_dot, w_dot, h_dot, padot, f_tot, m_tot, thrust,
                uvw, uvw_dot)

    x = sym.sym("x", N_X)
    u = sym.sym("u", N_U)
    phi, theta, psi = x[S.PHI], x[S.THETA], x[S.PSI]
    w_b = ca.vertcat(x[S.P], x[S.Q], x[S.R])
    cph, sph, cth, sth, cps, sps = (ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta),
                                    ca.cos(psi), ca.sin(psi))
    g_hat = ca.vertcat(-sth, sph * cth, cph * cth)
    (vt_dot, alpha_dot, beta_dot, w_dot, h_dot, padot, f_tot, m_tot, thrust, uvw,
     uvw_dot) = rigid_body(x[S.VT], x[S.ALPHA], x[S.BETA], g_hat, w_b, x[S.H], x[S.PA], u)
    # kinematics (1.4-1.6)
    p_, q_, r_ = w_b[0], w_b[1], w_b[2]
    phi_dot = p_ + ca.tan(theta) * (q_ * sph + r_ * cph)
    theta_dot = q_ * cph - r_ * sph
    psi_dot = (q_ * sph + r_ * cph) / cth
    # navigation (1.10-1.11)
    U_, V_, W_ = uvw[0], uvw[1], uvw[2]
    n_dot = (U_ * cth * cps + V_ * (-cph * sps + sph * sth * cps)
             + W_ * (sph * sps + cph * sth * cps))
    e_dot = (U_ * cth * sps + V_ * (cph * cps + sph * sth * sps)
             + W_ * (-sph * cps + cph * sth * sps))

    xdot = ca.vertcat(vt_dot, alpha_dot, beta_dot, phi_dot, theta_dot, psi_dot,
                      w_dot[0], w_dot[1], w_dot[2], h_dot, padot)
    f = ca.Function("f16_dynamics", [x, u], [xdot], ["x", "u"], ["xdot"])
    f_full = ca.Function("f16_dynamics_full", [x, u], [xdot, n_dot, e_dot],
                         ["x", "u"], ["xdot", "north_dot", "east_dot"])
    forces = ca.Function("f16_forces", [x, u], [f_tot, m_tot, thrust, uvw_dot],
                         ["x", "u"], ["f_body", "m_cg", "thrust", "uvw_dot"])

    # The same dynamics with the attitude as the gravity direction in body axes (G ordering,
    # aircraft/states.py): g_hat is fixed in the Earth frame, so in body axes it turns at -w.
    z = sym.sym("z", N_G)
    gz_hat = z[G.GX:G.GZ + 1]
    wz = ca.vertcat(z[G.P], z[G.Q], z[G.R])
    (vt_dot, alpha_dot, beta_dot, w_dot, h_dot, padot, *_) = rigid_body(
        z[G.VT], z[G.ALPHA], z[G.BETA], gz_hat, wz, z[G.H], z[G.PA], u)
    g_dot = ca.cross(gz_hat, wz)
    zdot = ca.vertcat(vt_dot, alpha_dot, beta_dot, g_dot, w_dot, h_dot, padot)
    f_gravity = ca.Function("f16_dynamics_g", [z, u], [zdot], ["z", "u"], ["zdot"])
    return F16Model(f=f, f_full=f_full, forces=forces, f_gravity=f_gravity, aero_fn=aero_fn,
                    mass=mp, engine=eng,
                    aero_def=d, g0_fps2=g0_fps2,
                    fixed_surfaces={"lef_rad": lef_rad, "flaperon_mix_rad": flaperon_mix_rad,
                                    "speedbrake_rad": speedbrake_rad, "gear_norm": gear_norm})


# ---------------------------------------------------------------------------------------------
# Integration and trim
# ---------------------------------------------------------------------------------------------


def rk4_step(model: F16Model, dt_s: float, n_sub: int = 1, sym: type = ca.SX) -> ca.Function:
    """``F(x, u) -> x_next``: ``n_sub`` RK4 steps over ``dt_s`` with ``u`` held."""
    x = sym.sym("x", N_X)
    u = sym.sym("u", N_U)
    h = dt_s / n_sub
    xk = x
    for _ in range(n_sub):
        k1 = model.f(xk, u)
        k2 = model.f(xk + h / 2 * k1, u)
        k3 = model.f(xk + h / 2 * k2, u)
        k4 = model.f(xk + h * k3, u)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("f16_rk4", [x, u], [xk], ["x", "u"], ["x_next"])


@dataclass(frozen=True)
class ModelTrim:
    vt_fps: float
    h_ft: float
    x: np.ndarray
    u: np.ndarray
    residual: float


def trim(model: F16Model, vt_fps: float, h_ft: float, gamma_rad: float = 0.0) -> ModelTrim:
    """Wings-level straight flight at (Vt, h, flight-path angle): solve for alpha, elevator,
    throttle (and Pa = its steady value) with Newton (CasADi rootfinder)."""
    z = ca.SX.sym("z", 3)  # alpha, elevator, throttle
    alpha, de, thr = z[0], z[1], z[2]
    pa = _pa_steady(thr)
    x = ca.vertcat(vt_fps, alpha, 0, 0, alpha + gamma_rad, 0, 0, 0, 0, h_ft, pa)
    u = ca.vertcat(thr, de, 0, 0)
    xd = model.f(x, u)
    res = ca.vertcat(xd[S.VT], xd[S.ALPHA], xd[S.Q])
    rf = ca.rootfinder("trim", "newton", ca.Function("r", [z], [res]),
                       {"abstol": 1e-10, "max_iter": 100, "error_on_fail": False,
                        # a start far from the trim may meet NaN: the residual below judges
                        # the result, so CasADi's warnings would only be noise on stderr
                        "show_eval_warnings": False})
    best = None
    for a0, t0 in ((0.05, 0.3), (0.15, 0.5), (0.3, 0.7), (0.02, 0.15)):
        sol = np.array(rf(ca.DM([a0, -0.02, t0]))).ravel()
        r = float(np.max(np.abs(np.array(ca.Function("r", [z], [res])(sol)))))
        if best is None or r < best[1]:
            best = (sol, r)
        if r < 1e-8 and 0 <= sol[2] <= 1:
            break
    sol, r = best
    xs = np.array([vt_fps, sol[0], 0, 0, sol[0] + gamma_rad, 0, 0, 0, 0, h_ft,
                   float(_pa_steady(sol[2]))])
    return ModelTrim(vt_fps, h_ft, xs, np.array([sol[2], sol[1], 0.0, 0.0]), r)


def throttle_for_pa(pa: float) -> float:
    """The throttle (0..1) whose steady engine power is ``pa`` (%): :func:`_pa_steady`
    inverted (dry: Pa = 50 (2 throttle)^2 below half throttle; afterburner above)."""
    pa = min(max(float(pa), 0.0), 100.0)
    return 0.5 * np.sqrt(pa / 50.0) if pa <= 50.0 else 0.5 + 0.5 * (pa - 50.0) / 50.0


def _pa_steady(throttle):
    """Steady Pa (%) for a throttle (0..1): 50 n2norm^2 dry + 50 x afterburner."""
    tpos = 2.0 * throttle
    tp = ca.fmin(ca.fmax(tpos, 0.0), 1.0)
    aug = ca.fmin(ca.fmax(tpos - 1.0, 0.0), 1.0)
    return 50.0 * tp**2 + 50.0 * aug
