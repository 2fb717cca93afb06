"""The committed NN surrogate: meets its accuracy targets over every table's whole box, clamps
like JSBSim, says when a state is outside its envelope, loads without torch, and its CasADi
function is the network."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from aircraft import aero, model
from aircraft.states import DEG, S, U
from harness.studies import fidelity as study
from surrogates import dataset, export, fidelity

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def d() -> aero.AeroDefinition:
    return aero.parse_aero()


@pytest.fixture(scope="module")
def surrogate() -> export.Surrogate:
    return export.load()


def _box(d):
    env = dataset.envelope(d)
    return (np.array([env[a][0] for a in d.table_args]),
            np.array([env[a][1] for a in d.table_args]))


def test_artefact_matches_the_tables(d, surrogate):
    """The card records the tables it was fitted to; they are the aircraft's; every table is
    assembled; the envelope is the tables' own box."""
    assert surrogate.card["tables_sha256"] == dataset.tables_hash(d)
    assert surrogate.table_names == list(d.table_names)
    assert surrogate.envelope() == dataset.envelope(d)
    assert surrogate.envelope()["velocities/mach"] == (0.0, 1.8)  # not 1.2 any more
    assert export.DEFAULT_ARTEFACT.stat().st_size < 300_000  # small enough to commit


def test_accuracy_on_every_sampling(d, surrogate):
    """RMSE <= 0.5 % and max <= 3 % of each table's range on fresh uniform points, on every
    breakpoint (combination), along the edges and at the corners of each table's box."""
    errs = fidelity.table_errors(d, surrogate.tables, n_uniform=5000, seed=2024)
    assert set(errs) == set(d.table_names)
    assert not fidelity.misses(errs)
    # the check measures what it says: the breakpoints are the table's own grid points
    clr = next(t for t in d.tables if t.name == "Clr")
    assert errs["Clr"]["breakpoints"]["n"] == len(clr.grids[0])
    clb = next(t for t in d.tables if t.name == "Clb")
    assert errs["Clb"]["breakpoints"]["n"] == len(clb.grids[0]) * len(clb.grids[1])


def test_the_check_can_fail(d, surrogate):
    """A surrogate off by 0.4 % of range at one breakpoint only is missed there (and only
    there): the uniform sampling alone would not see it."""
    j = d.table_names.index("Cmq")
    cmq = d.tables[j]
    b = float(cmq.grids[0][5])
    rng = float(np.ptp(cmq.data))
    col = d.table_args.index("aero/alpha-rad")

    def bumped(targs):
        y = surrogate.tables(targs)
        y[:, j] += 0.04 * rng * (np.abs(targs[:, col] - b) < 1e-12)
        return y

    errs = fidelity.table_errors(d, bumped, n_uniform=2000, seed=1)
    bad = fidelity.misses(errs)
    assert bad and all(m.startswith("Cmq (breakpoints)") for m in bad), bad


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_casadi_function_is_the_network(d, surrogate, sym):
    """The CasADi function is the numpy evaluation, beyond the envelope too (clamped)."""
    tf = export.surrogate_tables_function(d, surrogate, sym)
    lo, hi = _box(d)
    pts = lo + np.random.default_rng(5).uniform(-0.1, 1.1, (300, len(lo))) * (hi - lo)
    got = np.array(tf.map(len(pts))(pts.T)).T
    np.testing.assert_allclose(got, surrogate.tables(pts), rtol=1e-12, atol=1e-12)


def test_clamps_like_jsbsim(d, surrogate):
    """Beyond the box the surrogate holds its value at the box's face, as JSBSim's lookups
    do (the interpolants of aircraft.aero clamp the same way)."""
    lo, hi = _box(d)
    pts = lo + np.random.default_rng(6).uniform(-0.5, 1.5, (500, len(lo))) * (hi - lo)
    inside = np.clip(pts, lo, hi)
    np.testing.assert_array_equal(surrogate.tables(pts), surrogate.tables(inside))
    tf = aero.build_table_function(d).map(len(pts))
    np.testing.assert_allclose(np.array(tf(pts.T)), np.array(tf(inside.T)), atol=1e-15)


def test_outside_envelope(d, surrogate):
    """Inside: nothing. Outside: the argument, its value and the allowed range; from table
    arguments or from a state and its surfaces. Flying out of ground effect is not outside."""
    col = {a: i for i, a in enumerate(d.table_args)}
    env = surrogate.envelope()
    mid = np.array([0.5 * sum(env[a]) for a in d.table_args])
    assert export.outside_envelope(mid, s=surrogate) == []
    p = mid.copy()
    p[col["aero/alpha-rad"]] = 50 * DEG
    (e,) = export.outside_envelope(p, s=surrogate)
    assert e.argument == "aero/alpha-rad" and e.value == pytest.approx(50 * DEG)
    assert e.allowed == env["aero/alpha-rad"]
    # a state: level flight at 15 000 ft (h/b about 500: out of ground effect, not reported)
    x = np.zeros(11)
    x[S.VT], x[S.ALPHA], x[S.H] = 600.0, 5 * DEG, 15000.0
    u = np.zeros(4)
    assert export.outside_envelope(x, u, s=surrogate, d=d) == []
    x[S.VT], x[S.BETA] = 2000.0, -35 * DEG  # Mach 1.9 and beyond the beta table
    got = {e.argument: e for e in export.outside_envelope(x, u, s=surrogate, d=d)}
    assert set(got) == {"velocities/mach", "aero/beta-rad"}
    assert got["velocities/mach"].value > 1.8 and got["aero/beta-rad"].value < -30 * DEG
    u[U.ELEVATOR] = -30 * DEG
    assert "fcs/elevator-pos-rad" in {e.argument for e in
                                      export.outside_envelope(x, u, s=surrogate, d=d)}
    with pytest.raises(ValueError, match="needs the surfaces"):
        export.outside_envelope(x, s=surrogate)


def test_the_envelope_checks_quick_path_agrees_with_the_full_one(d, surrogate):
    """A state's check first reads what it can off the state (alpha, beta, elevator; Mach
    bounded by the least speed of sound): on 3000 random states, inside and outside every
    argument, near the ground and above Mach 1.8, it answers as the full computation does."""
    rng = np.random.default_rng(1)
    n_out = 0
    for _ in range(3000):
        x = np.zeros(11)
        x[S.ALPHA], x[S.BETA] = rng.uniform(-15, 50) * DEG, rng.uniform(-35, 35) * DEG
        x[S.PHI], x[S.THETA] = rng.uniform(-1, 1), rng.uniform(-1, 1)
        x[S.VT], x[S.H] = rng.uniform(50, 2200), rng.uniform(-50, 80000)
        u = np.zeros(4)
        u[U.ELEVATOR] = rng.uniform(-27, 27) * DEG
        got = export.outside_envelope(x, u, s=surrogate, d=d)
        assert got == export.outside_envelope(export.table_args(d, x, u), s=surrogate), (x, u)
        n_out += bool(got)
    assert 1000 < n_out < 2900  # both answers were asked for


def test_no_torch_at_run_time():
    """Loading the surrogate into the model never imports torch."""
    code = ("import sys; from surrogates import export; from aircraft import model, aero; "
            "d = aero.parse_aero(); s = export.load(); "
            "model.build_model(tables_fn=export.surrogate_tables_function(d, s)); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(REPO))


def test_surrogates_import_no_harness_or_controllers():
    """Imports run one way: harness > controllers > surrogates > aircraft."""
    for path in (REPO / "surrogates").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for n in names:
                assert n.split(".")[0] not in ("harness", "controllers"), (path.name, n)


def test_surrogate_model_trims_like_the_tables(d, surrogate):
    """Trims within 0.1 deg alpha, 0.35 deg elevator, 0.01 throttle of the tables', supersonic
    too (Mach 1.4 at 30 000 ft, where the previous surrogate held its Mach 1.2 values).

    The elevator's bound is the accuracy target seen through the trim: 0.5 % of CmDh's range
    (0.511) is 0.0026 in Cm, which its slope of about 0.01 per degree of elevator makes
    0.25 deg, plus the share of the Mach tables (Cma_M) at Mach 1.4. Measured: 0.04-0.28 deg."""
    m_tab = model.build_model()
    m_nn = model.build_model(tables_fn=export.surrogate_tables_function(d, surrogate))
    for vt, h in ((500.0, 20000.0), (800.0, 30000.0), (1400.0, 30000.0)):
        a, b = model.trim(m_tab, vt, h), model.trim(m_nn, vt, h)
        assert a.residual < 1e-9 and b.residual < 1e-9
        assert abs(a.x[S.ALPHA] - b.x[S.ALPHA]) < 0.1 * DEG
        assert abs(a.u[U.ELEVATOR] - b.u[U.ELEVATOR]) < 0.35 * DEG
        assert abs(a.u[U.THROTTLE] - b.u[U.THROTTLE]) < 0.01
    # and its Jacobian exists everywhere (smooth network, no NaN)
    x = ca.SX.sym("x", 11)
    u = ca.SX.sym("u", 4)
    jac = ca.Function("j", [x, u], [ca.jacobian(m_nn.f(x, u), ca.vertcat(x, u))])
    t = model.trim(m_nn, 600.0, 15000.0)
    assert np.all(np.isfinite(np.array(jac(t.x, t.u))))


def test_errors_along_a_logged_flight(d, surrogate, tmp_path):
    """A JSBSim flight written as a real MCAP run log, read back, the surrogate checked along
    it. Errors as coefficients (force / qbar S, moment / qbar S b or c): a small fraction of
    the coefficients' ranges (CL spans 2.7, CmDh 0.5, Cnb 0.2): forces within 0.3 % of CL's
    span (0.008; measured 0.0056, in CL), moments within 0.005 (1 % of CmDh's;
    measured 0.0037, in Cm)."""
    from harness.log import RunLog

    flight = study.fly_plant(conditions=((600.0, 15000.0),), t_s=3.0)[0]
    path = tmp_path / "flight.mcap"
    with RunLog(path, {"what": "fidelity test"}, {"python": sys.version}) as log:
        for k in range(len(flight.t)):
            log.write("/plant", float(flight.t[k]), {
                "t_s": float(flight.t[k]), "x": flight.x[k].tolist(), "north_ft": 0.0,
                "east_ft": 0.0, "surfaces": flight.surfaces[k].tolist(),
                "u_cmd": flight.surfaces[k].tolist(), "limits_lower": [0, -1, -1, -1],
                "limits_upper": [1, 1, 1, 1], "wind_ned_fps": [0.0, 0.0, 0.0]})
    mp = model.parse_mass()
    rp = aero.structural_to_body_ft(d.aero_rp_in, mp.cg_in)
    res = study.log_errors(d, surrogate, path, rp)
    assert res["n"] == len(flight.t)
    assert max(res["force_lbf"]["max_coefficient"]) < 0.008
    assert max(res["moment_lbfft"]["max_coefficient"]) < 0.005
    assert res["outside_envelope"] == []  # a subsonic flight at moderate alpha


def test_fidelity_command_gates_on_targets(tmp_path, capsys):
    """``viper fidelity`` exits 0 on the committed artefact and 1 on a degraded copy."""
    assert study.main(["--no-prediction", "--points", "2000"]) == 0
    s = export.load()
    s.nets[0].biases[-1] = s.nets[0].biases[-1] + 0.1 * 1.229  # kCLge 50 % of its range off
    export.save(tmp_path / "bad.npz", s)
    assert study.main(["--no-prediction", "--points", "2000", "--json",
                       "--artefact", str(tmp_path / "bad.npz")]) == 1
    assert '"ok": false' in capsys.readouterr().out


def test_surrogate_open_loop_prediction(d, surrogate):
    """1 s predictions of the surrogate model from JSBSim flight states stay within the
    fidelity command's targets (about 2-3x the table model's own residual)."""
    m_nn = model.build_model(tables_fn=export.surrogate_tables_function(d, surrogate))
    flights = study.fly_plant(t_s=4.0, conditions=((500.0, 20000.0), (850.0, 30000.0)))
    e = study.prediction_errors(m_nn, flights)
    for k, lim in study.PREDICTION_TARGETS.items():
        assert e[k]["max_over_horizon"] < lim, (k, e[k])


def test_symmetric_flight_has_no_lateral_moments(d, surrogate):
    """Clb and Cnb are odd in beta in the XML; the surrogate keeps that exactly, so wings-level
    flight at zero sideslip, rates and lateral surfaces has no side force, roll or yaw
    moment (a spurious one would need aileron to trim)."""
    mp = model.parse_mass()
    rp = aero.structural_to_body_ft(d.aero_rp_in, mp.cg_in)
    f = aero.build_aero_function(d, rp, export.surrogate_tables_function(d, surrogate))
    n = 200
    ain = np.zeros((n, aero.N_AERO_IN))
    col = {k: i for i, k in enumerate(aero.AERO_IN)}
    rng = np.random.default_rng(9)
    ain[:, col["vt_fps"]] = rng.uniform(300, 1500, n)
    ain[:, col["alpha_rad"]] = rng.uniform(-0.17, 0.78, n)
    ain[:, col["q_rps"]] = rng.uniform(-0.5, 0.5, n)
    ain[:, col["elevator_rad"]] = rng.uniform(-0.4, 0.4, n)
    ain[:, col["mach"]] = rng.uniform(0.2, 1.6, n)
    ain[:, col["qbar_psf"]] = rng.uniform(100, 800, n)
    ain[:, col["h_b_mac"]] = 100.0
    f_body, m_cg, _ = (np.array(v).T for v in f.map(n)(ain.T))
    np.testing.assert_allclose(f_body[:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(m_cg[:, [0, 2]], 0.0, atol=1e-7)


def test_training_is_reproducible(tmp_path, monkeypatch):
    """Two seeded trainings (a tiny architecture, a few steps) write identical weights."""
    pytest.importorskip("torch")
    from surrogates import train

    monkeypatch.setattr(train, "STEPS", {"rows": 20, "bases": 20, "joint": 20})
    monkeypatch.setattr(train, "N_UNIFORM", {1: 200, 2: 100})
    monkeypatch.setattr(train, "N_GRID", {1: 201, 2: 9})
    tiny = train.Architecture(
        rows={"aero/alpha-rad": [6, 6], "velocities/mach": [4, 4], "aero/h_b-mac-ft": [3, 3]},
        bases={"beta": [3, 3], "beta_odd": [3, 3], "elevator": [3, 3]},
        rank={"beta": 2, "beta_odd": 2, "elevator": 2})
    for k in ("a", "b"):
        train.train(tmp_path / f"{k}.npz", seed=3, arch=tiny, log=lambda m: None)
    za, zb = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    assert sorted(za.files) == sorted(zb.files)
    for k in za.files:
        np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
