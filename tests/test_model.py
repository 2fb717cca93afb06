"""The CasADi F-16 model against JSBSim itself (never against itself).

Each check puts JSBSim at a state, lets it compute, and compares with the CasADi model fed the
same state: aerodynamic forces and moments, the atmosphere, the state derivatives, trim and
short open-loop predictions.
"""

from __future__ import annotations

import numpy as np
import pytest

from aircraft import aero

N_AERO_POINTS = 2000


@pytest.fixture(scope="module")
def aero_def() -> aero.AeroDefinition:
    return aero.parse_aero()


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    return aero.make_probe_fdm(workdir=tmp_path_factory.mktemp("probe"))


def _random_aero_points(fdm, n: int, seed: int):
    """n random states and surface sets over (and beyond) the envelope, JSBSim evaluated."""
    rng = np.random.default_rng(seed)
    ain, out, given = [], [], []
    for i in range(n):
        low = i % 10 == 0  # every tenth point in ground effect (h/b < 1.1 at the MAC)
        h = rng.uniform(12.0, 33.0) if low else rng.uniform(100.0, 50000.0)
        att = 0.15 if low else 1.2
        surfaces = {
            "elevator_rad": rng.uniform(-0.5, 0.5),  # a little beyond the table ends
            "aileron_rad": rng.uniform(-0.4, 0.4),
            "rudder_rad": rng.uniform(-0.55, 0.55),
            "lef_rad": rng.uniform(-0.05, 0.45),
            "flaperon_mix_rad": rng.uniform(-0.6, 0.6),
            "speedbrake_rad": rng.uniform(0.0, 1.05),
            "gear_norm": float(rng.integers(0, 2)),
        }
        state = dict(vt_fps=rng.uniform(150.0, 1500.0), alpha=rng.uniform(-0.35, 0.95),
                     beta=rng.uniform(-0.6, 0.6), p=rng.uniform(-2, 2), q=rng.uniform(-1, 1),
                     r=rng.uniform(-1, 1), h_ft=h)
        aero.probe_set_state(fdm, **state, phi=rng.uniform(-att, att),
                             theta=rng.uniform(-att, att), surfaces=surfaces)
        ain.append(aero.probe_aero_in(fdm))
        out.append(aero.probe_aero_out(fdm))
        given.append([state["vt_fps"], state["alpha"], state["beta"],
                      *[surfaces[k] for k in aero.AERO_IN if k in surfaces]])
    return np.array(ain), out, np.array(given)


def test_aero_matches_jsbsim(aero_def, probe):
    """Forces and moments equal JSBSim's forces/f*-aero-lbs and moments/*-aero-lbsft."""
    probe.run_ic()
    cg = np.array([probe[f"inertia/cg-{a}-in"] for a in "xyz"])
    rp = aero.structural_to_body_ft(aero_def.aero_rp_in, cg)
    f = aero.build_aero_function(aero_def, rp)
    ain, out, given = _random_aero_points(probe, N_AERO_POINTS, seed=1)
    # JSBSim saw exactly the state we gave it
    cols = [0, 1, 2] + [i for i, k in enumerate(aero.AERO_IN) if k in aero.PROBE_SURFACES]
    np.testing.assert_allclose(ain[:, cols], given, rtol=1e-12, atol=1e-12)
    f_body, m_cg, f_dsl = (np.array(v).T for v in f.map(len(ain))(ain.T))
    ref = {k: np.array([o[k] for o in out]) for k in out[0]}
    f_wind = f_dsl  # JSBSim's forces/fw{x,y,z}-aero-lbs report drag, side, lift as positive
    for name, mine, theirs in (("f_body", f_body, ref["f_body"]), ("m_cg", m_cg, ref["m_cg"]),
                               ("f_wind", f_wind, ref["f_wind"])):
        scale = np.abs(theirs).max(axis=0)
        # relative to each value, with a floor of 1e-6 of the component's largest magnitude
        rel = np.abs(mine - theirs) / np.maximum(np.abs(theirs), 1e-6 * scale)
        assert rel.max() < 1e-6, f"{name}: max relative error {rel.max():.2e}"


def test_table_lookup_semantics(aero_def):
    """CasADi tables clamp at the ends and interpolate linearly, like JSBSim's FGTable."""
    tf = aero.build_table_function(aero_def)
    rng = np.random.default_rng(2)
    idx = {a: i for i, a in enumerate(aero_def.table_args)}
    lo = np.array([min(t.grids[t.args.index(a)][0] for t in aero_def.tables if a in t.args)
                   for a in aero_def.table_args])
    hi = np.array([max(t.grids[t.args.index(a)][-1] for t in aero_def.tables if a in t.args)
                   for a in aero_def.table_args])
    span = hi - lo
    pts = lo + rng.uniform(-0.2, 1.2, (500, len(lo))) * span
    vals = np.array(tf.map(len(pts))(pts.T)).T
    for j, t in enumerate(aero_def.tables):
        ref = np.array([t.lookup(*[p[idx[a]] for a in t.args]) for p in pts])
        np.testing.assert_allclose(t.lookup_many(pts[:, [idx[a] for a in t.args]]), ref,
                                   rtol=1e-12, atol=1e-12, err_msg=t.name)
        np.testing.assert_allclose(vals[:, j], ref, rtol=1e-12, atol=1e-12, err_msg=t.name)


# ---------------------------------------------------------------------------------------------
# Mass, atmosphere, state derivatives
# ---------------------------------------------------------------------------------------------

from aircraft import model  # noqa: E402
from aircraft.states import S  # noqa: E402


@pytest.fixture(scope="module")
def f16() -> model.F16Model:
    return model.build_model()


@pytest.fixture(scope="module")
def f16_g0() -> model.F16Model:
    """The model with standard gravity, to meet JSBSim on the non-rotating sphere."""
    return model.build_model(g0_fps2=model.G0_FPS2)


@pytest.fixture(scope="module")
def sphere_probe(tmp_path_factory):
    """JSBSim with engine, on a non-rotating sphere with the model's gravity (GM = g0 R^2)."""
    planet = {"radius_ft": model.EARTH_RADIUS_FT,
              "gm_ft3_s2": model.G0_FPS2 * model.EARTH_RADIUS_FT**2}
    return aero.make_probe_fdm(workdir=tmp_path_factory.mktemp("sphere"), keep_engine=True,
                               planet=planet)


def test_mass_properties_match_jsbsim(probe):
    mp = model.parse_mass()
    probe.run_ic()
    assert mp.mass_slug == pytest.approx(probe["inertia/mass-slugs"], rel=1e-12)
    np.testing.assert_allclose(mp.cg_in, [probe[f"inertia/cg-{a}-in"] for a in "xyz"],
                               rtol=1e-12, atol=1e-9)
    ref = [probe[f"inertia/i{a}-slugs_ft2"] for a in ("xx", "yy", "zz", "xz")]
    np.testing.assert_allclose([mp.J[0, 0], mp.J[1, 1], mp.J[2, 2], mp.J[0, 2]], ref,
                               rtol=1e-12)


def test_atmosphere_matches_jsbsim(probe):
    """The 1976 standard atmosphere, through the tropopause and into the stratosphere."""
    for h in (0.0, 3000.0, 20000.0, 36089.24, 36200.0, 45000.0, 65000.0, 80000.0):
        aero.probe_set_state(probe, 600.0, 0.05, 0.0, 0.0, 0.0, 0.0, h)
        mine = np.array(model.atmosphere(h), dtype=float)
        ref = [probe[p] for p in ("atmosphere/T-R", "atmosphere/P-psf",
                                  "atmosphere/rho-slugs_ft3", "atmosphere/a-fps")]
        np.testing.assert_allclose(mine, ref, rtol=1e-8, err_msg=f"h = {h} ft")


def test_state_derivatives_match_jsbsim(f16_g0, sphere_probe):
    """Forces, moments, thrust and body accelerations equal JSBSim's at random states.

    JSBSim flies here over a non-rotating sphere with gravity GM/r^2 (what the model assumes),
    so the comparison is exact up to float rounding; on the WGS84 rotating Earth the model's
    accelerations differ by the Coriolis/centrifugal terms (about 0.1-0.2 ft/s^2).
    """
    fdm = sphere_probe
    rng = np.random.default_rng(3)
    fixed = {"lef_rad": 0.0, "flaperon_mix_rad": 0.0, "speedbrake_rad": 0.0, "gear_norm": 0.0}
    for _ in range(200):
        vt, a, b = rng.uniform(350, 950), rng.uniform(-0.15, 0.75), rng.uniform(-0.4, 0.4)
        p, q, r = rng.uniform(-1, 1, 3) * [1.5, 0.5, 0.5]
        h = rng.uniform(1000, 40000)
        phi, th, psi = rng.uniform(-1, 1), rng.uniform(-0.8, 0.8), rng.uniform(-3, 3)
        thr = rng.uniform(0, 1)
        de, da, dr = rng.uniform(-0.43, 0.43), rng.uniform(-0.37, 0.37), rng.uniform(-0.52, 0.52)
        surf = {"elevator_rad": de, "aileron_rad": da, "rudder_rad": dr,
                "throttle_pos_norm": 2 * thr, **fixed}
        aero.probe_set_state(fdm, vt, a, b, p, q, r, h, phi=phi, theta=th, psi=psi,
                             surfaces=surf)
        tp, aug = min(2 * thr, 1.0), max(2 * thr - 1.0, 0.0)
        x = np.array([vt, a, b, phi, th, psi, p, q, r, h, 50 * tp**2 + 50 * aug])
        u = np.array([thr, de, da, dr])
        fb, mc, thrust, uvw_dot = (np.array(v).ravel() for v in f16_g0.forces(x, u))
        np.testing.assert_allclose(thrust, fdm["propulsion/engine/thrust-lbs"], rtol=1e-9,
                                   atol=1e-9 * f16_g0.engine.max_thrust)
        # relative to the vector's size: a small component of a large vector has only the
        # large one's rounding
        ref_f = np.array([fdm[f"forces/fb{c}-total-lbs"] for c in "xyz"])
        ref_m = np.array([fdm[f"moments/{c}-total-lbsft"] for c in "lmn"])
        np.testing.assert_allclose(fb, ref_f, rtol=0, atol=1e-8 * np.abs(ref_f).max())
        np.testing.assert_allclose(mc, ref_m, rtol=0, atol=1e-8 * np.abs(ref_m).max())
        np.testing.assert_allclose(uvw_dot, [fdm[f"accelerations/{c}dot-ft_sec2"] for c in "uvw"],
                                   atol=1e-5)
        xd = f16_g0.xdot(x, u)
        np.testing.assert_allclose(xd[S.P:S.R + 1],
                                   [fdm[f"accelerations/{c}dot-rad_sec2"] for c in "pqr"],
                                   atol=1e-7)
        np.testing.assert_allclose(xd[S.ALPHA], fdm["aero/alphadot-rad_sec"], atol=1e-7)
        np.testing.assert_allclose(xd[S.BETA], fdm["aero/betadot-rad_sec"], atol=1e-7)
        np.testing.assert_allclose(xd[S.H], fdm["velocities/h-dot-fps"], rtol=1e-9, atol=1e-6)
        # Euler rates: JSBSim's include the transport rate of flying over the sphere, V/R
        eul = [fdm[f"velocities/{c}dot-rad_sec"] for c in ("phi", "theta", "psi")]
        np.testing.assert_allclose(xd[S.PHI:S.PSI + 1], eul, atol=3 * vt / model.EARTH_RADIUS_FT
                                   / np.cos(th))


# ---------------------------------------------------------------------------------------------
# Trim and open-loop prediction against the JSBSim plant
# ---------------------------------------------------------------------------------------------

TRIM_CONDITIONS = ((400.0, 5000.0), (500.0, 20000.0), (600.0, 10000.0), (800.0, 30000.0),
                   (900.0, 40000.0), (700.0, 1000.0))


@pytest.fixture(scope="module")
def plant():
    from aircraft.jsbsim_plant import make_plant

    return make_plant(0.01)


@pytest.mark.parametrize(("vt", "h"), TRIM_CONDITIONS)
def test_trim_agrees_with_jsbsim(f16, plant, vt, h):
    """Straight-and-level trim: alpha, elevator, throttle as JSBSim's own trim finds them.

    The tolerance covers what the model leaves out (level flight over a round Earth needs
    V^2/R ~ 0.03 ft/s^2 less lift) and JSBSim's trim tolerance.
    """
    tj = plant.trim(vt, h)
    tm = model.trim(f16, vt, h)
    assert tm.residual < 1e-9
    assert abs(tm.x[S.ALPHA] - tj.x[S.ALPHA]) < 0.005 * np.pi / 180
    assert abs(tm.u[1] - tj.u[1]) < 0.005 * np.pi / 180
    assert abs(tm.u[0] - tj.u[0]) < 2e-4
    assert abs(tm.x[S.PA] - tj.x[S.PA]) < 0.02


def test_open_loop_prediction_close_to_jsbsim(f16):
    """1 s predictions from many states of JSBSim flights (random doublets on all controls),
    fed the surfaces JSBSim's actuators held. At JSBSim's 0.01 s step the residual is the
    step size (JSBSim's Adams-Bashforth integrator and the actuators moving within a step vs
    RK4 with surfaces held): a 4x smaller step shrinks it about 5x (see the report)."""
    from harness.studies import fidelity

    flights = fidelity.fly_plant(t_s=4.0, conditions=((500.0, 20000.0), (700.0, 10000.0)))
    e = fidelity.prediction_errors(f16, flights)
    assert e["n_predictions"] >= 20
    assert e["alpha_deg"]["max_over_horizon"] < 0.3
    assert e["beta_deg"]["max_over_horizon"] < 0.2
    assert e["vt_fps"]["max_over_horizon"] < 0.5
    assert e["q_dps"]["max_over_horizon"] < 0.8


# ---------------------------------------------------------------------------------------------
# Analysis: linearisation, ranks, modes
# ---------------------------------------------------------------------------------------------

from aircraft import analysis  # noqa: E402


def test_linearisation_matches_jsbsim_numerical(f16, plant):
    """AD linearisation of the model vs JSBSim's own central differences (aircraft.linearize).

    B (surfaces) agrees to 1e-8 relative: the aero is JSBSim's. A differs by at most ~1e-4
    absolute: the Earth terms the model leaves out, and dVt_dot/dh where the thrust table has a
    breakpoint at 20000 ft (AD takes one side's slope, central differences average both).
    """
    from aircraft import linearize

    tj = plant.trim(500.0, 20000.0)
    a, b = analysis.linearise(f16, tj.x, tj.u)
    ref = linearize.linearize(tj.x, tj.u)
    surf = slice(1, 4)
    np.testing.assert_allclose(b[:, surf], ref.B[:, surf], rtol=0,
                               atol=1e-8 * np.abs(ref.B[:, surf]).max())
    keep = [i for i in range(11) if i not in (S.PSI, S.PA)]  # Pa: JSBSim side models a lag
    np.testing.assert_allclose(a[np.ix_(keep, keep)], ref.A[np.ix_(keep, keep)], rtol=0,
                               atol=3e-4)


def test_ranks_for_sensor_presets(f16):
    """Chapter 5.3-5.4 at the dissertation's condition (Vt 500 ft/s, h 20000 ft): locally
    controllable, observable from all states and from alpha and psi alone, linearly and by
    the Lie-derivative test."""
    t = model.trim(f16, 500.0, 20000.0)
    a, b = analysis.linearise(f16, t.x, t.u)
    assert analysis.controllability_rank(a, b) == 11
    for preset in ("full", "alpha-psi"):
        assert analysis.observability_rank(a, analysis.output_matrix(preset)) == 11
        rank, _ = analysis.lie_observability(f16, t.x, t.u, preset)
        assert rank == 11, preset
    # psi alone sees nothing longitudinal: rank stays below n
    c_psi = np.eye(11)[[S.PSI]]
    assert analysis.observability_rank(a, c_psi) < 11
    with pytest.raises(ValueError, match="unknown sensor preset"):
        analysis.output_matrix("gps")


def test_modes_and_levels(f16):
    """The five classical modes exist at cruise; a stiff pitch loop moves the short period."""
    t = model.trim(f16, 600.0, 15000.0)
    a, b = analysis.linearise(f16, t.x, t.u)
    ms = {m.name: m for m in analysis.modes(a, analysis.n_alpha(f16, t.x, t.u))}
    assert {"short_period", "phugoid", "dutch_roll", "roll", "spiral"} <= set(ms)
    assert ms["short_period"].wn > 1.0 and ms["short_period"].zeta > 0
    assert 0.02 < ms["phugoid"].wn < 0.2
    assert ms["roll"].tau_s < 1.4
    assert all(m.level in (1, 2, 3, 4) for m in ms.values())
    # closed loop with a pitch-rate damper (elevator = +0.1 q, trailing edge down against a
    # nose-up rate; u = -K x): more short-period damping
    k = np.zeros((4, 11))
    k[1, S.Q] = -0.1
    ms_cl = {m.name: m for m in analysis.modes(analysis.closed_loop(a, b, k))}
    assert ms_cl["short_period"].zeta > ms["short_period"].zeta
