"""The JSBSim linearisation and the baseline LQR, on the real JSBSim and through the bridge."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

import aircraft.linearize as lz
from aircraft.jsbsim_plant import JSBSimPlant
from aircraft.plant import SurfaceLimits, Wind
from aircraft.states import DEG, N_X, U_MAX, U_MIN, S, U
from controllers.lqr import make_lqr
from core.interfaces import ControlInput
from core.reference import ReferenceSchedule
from harness import maneuvers
from harness.bridge import RunConfig, run
from harness.log import read_run
from harness.metrics import run_metrics

#: The dissertation's longitudinal model at 500 ft/s, 15 000 ft (section 2.4.1.1), the
#: short-period block [alpha, q] (rows/columns 4, 5 of its A) and M_delta_e (per deg).
DISS_SP = np.array([[-0.6761, 0.9392], [-0.5757, -0.8741]])
DISS_M_DE_PER_DEG = -0.1188


@pytest.fixture(scope="module")
def plant():
    return JSBSimPlant(0.01)


@pytest.fixture(scope="module")
def trim(plant):
    return plant.trim(500.0, 15000.0)


@pytest.fixture(scope="module")
def lin(trim):
    return lz.linearize(trim.x, trim.u)


def _wn_zeta(ev: complex) -> tuple[float, float]:
    wn = abs(ev)
    return wn, -ev.real / wn


def test_linearisation_at_trim_is_an_equilibrium_with_dissertation_short_period(lin):
    assert np.max(np.abs(lin.f0)) < 1e-3
    sp = lin.A[np.ix_([S.ALPHA, S.Q], [S.ALPHA, S.Q])]
    ev = np.linalg.eigvals(sp)
    ev_d = np.linalg.eigvals(DISS_SP)
    assert np.all(ev.real < 0) and np.all(np.abs(ev.imag) > 0)  # stable, oscillatory
    wn, zeta = _wn_zeta(ev[0])
    wn_d, zeta_d = _wn_zeta(ev_d[0])
    # Same airframe data family (Stevens & Lewis / NASA TP-1538), different CG and engine
    # model: the magnitudes agree, not the digits. Measured: 0.95 vs 1.06 rad/s, 0.72 vs 0.73.
    assert wn == pytest.approx(wn_d, rel=0.2)
    assert zeta == pytest.approx(zeta_d, abs=0.1)
    assert lin.B[S.Q, U.ELEVATOR] * DEG == pytest.approx(DISS_M_DE_PER_DEG, rel=0.25)
    # Kinematics exact: h_dot = Vt (theta - alpha) at wings level; theta_dot = q.
    assert lin.A[S.H, S.THETA] == pytest.approx(500.0, rel=1e-4)
    assert lin.A[S.H, S.ALPHA] == pytest.approx(-500.0, rel=1e-4)
    assert lin.A[S.THETA, S.Q] == pytest.approx(1.0, abs=1e-9)
    # Lateral: a lightly damped Dutch roll and a fast roll mode, as for any fighter.
    lat = [S.BETA, S.PHI, S.P, S.R]
    ev_lat = np.linalg.eigvals(lin.A[np.ix_(lat, lat)])
    dutch = ev_lat[np.argmax(np.abs(ev_lat.imag))]
    assert 1.5 < abs(dutch) < 5.0 and 0.0 < _wn_zeta(dutch)[1] < 0.3
    assert np.min(ev_lat.real) < -1.0  # roll subsidence
    # The dissertation's longitudinal ordering [h, theta, v, alpha, q], [throttle, elevator].
    A5, B5 = lin.longitudinal()
    assert A5.shape == (5, 5) and B5.shape == (5, 2)
    assert A5[3:, 3:] == pytest.approx(sp)
    assert B5[4, 1] == lin.B[S.Q, U.ELEVATOR]
    assert B5[2, 0] > 0  # throttle accelerates


def test_linearisation_does_not_depend_on_the_step_size(trim, lin, monkeypatch):
    monkeypatch.setattr(lz, "DX", lz.DX * 4)
    monkeypatch.setattr(lz, "DU", lz.DU * 4)
    lin4 = lz.model().linearize(trim.x, trim.u)
    big = np.abs(lin.A) > 1e-3
    assert np.max(np.abs(lin4.A - lin.A)[big] / np.abs(lin.A)[big]) < 1e-3
    bigb = np.abs(lin.B) > 1e-3
    assert np.max(np.abs(lin4.B - lin.B)[bigb] / np.abs(lin.B)[bigb]) < 1e-3


def test_linear_model_predicts_the_jsbsim_plant(plant, trim, lin):
    """A 1 deg elevator, 0.5 deg aileron pulse of 0.5 s: the linear model (with the 20.2
    rad/s servos) follows JSBSim within 10 % of each response's peak over 3 s."""
    Aa, Ba = lz.with_actuators(lin.A, lin.B)
    n, dt = Aa.shape[0], 0.01
    M = np.zeros((n + 4, n + 4))
    M[:n, :n], M[:n, n:] = Aa * dt, Ba * dt
    E = sla.expm(M)
    Ad, Bd = E[:n, :n], E[:n, n:]
    z = np.zeros(n)
    plant.reset(trim, Wind(), 0)
    resp, err = [], []
    for k in range(300):
        du = np.zeros(4)
        if k < 50:
            du[U.ELEVATOR], du[U.AILERON] = -1.0 * DEG, 0.5 * DEG
        st = plant.step(trim.u + du, SurfaceLimits())
        z = Ad @ z + Bd @ du
        resp.append(st.x - trim.x)
        err.append(st.x - trim.x - z[:N_X])
    resp, err = np.abs(np.array(resp)), np.abs(np.array(err))
    for s in (S.ALPHA, S.Q, S.THETA, S.VT, S.PHI, S.P):
        assert err[:, s].max() < 0.1 * resp[:, s].max(), s.name


def test_one_linearisation_does_not_fly_the_pullup_the_schedule_does():
    """Gains and feedforward of the 4 deg trim alone stall out near 21 deg (measured 21.5)."""
    r = run(RunConfig(maneuver="pullup", controller="lqr", sensors="truth", duration_s=6.0,
                      controller_options={"scheduled": False}, out=_tmp("unsched.mcap")))
    assert r.status == "ok"
    alpha = read_run(r.log_path).plant["x"][:, S.ALPHA]
    assert alpha.max() < 25.0 * DEG


def _tmp(name: str):
    import tempfile
    from pathlib import Path

    return Path(tempfile.mkdtemp(prefix="viper-lqr-")) / name


def test_lqr_pullup_to_30_deg_through_the_bridge():
    """The pull-up with the realistic noisy sensors: alpha reaches 30 deg and settles within
    the maneuver's 3 s, little overshoot, no surface beyond its limits, beta and phi held.

    Measured here: rise 1.48 s, settling 2.8 s, overshoot 1.0 %, steady error 0.25 deg; back
    to trim: settling 1.9 s.
    """
    r = run(RunConfig(maneuver="pullup", controller="lqr", sensors="full",
                      out=_tmp("pullup.mcap")))
    assert r.status == "ok", r.reason
    d = read_run(r.log_path)
    m = run_metrics(d)
    up, down = m["alpha"]["steps"][:2]
    man = maneuvers.load("pullup")
    assert up["settling_time_s"] is not None
    assert up["settling_time_s"] <= man.criteria["settling_time_max_s"]
    assert up["rise_time_s"] < 2.0
    assert up["overshoot_pct"] < 10.0
    assert abs(up["steady_state_error"]) < 0.5 * DEG
    assert down["settling_time_s"] is not None and down["settling_time_s"] < 3.0
    x = d.plant["x"]
    t = d.plant["t_s"]
    assert x[:, S.ALPHA].max() < man.criteria["alpha_max_deg"] * DEG
    hold = (t > 4.0) & (t < 6.0)  # from 3 s after the step to the step back
    assert np.max(np.abs(x[hold, S.ALPHA] - 30.0 * DEG)) < 1.0 * DEG
    assert np.max(np.abs(x[:, S.BETA])) < 0.5 * DEG
    assert np.max(np.abs(x[:, S.PHI])) < 2.0 * DEG
    assert abs(x[-1, S.ALPHA] - x[0, S.ALPHA]) < 1.0 * DEG
    assert m["limit_violations"]["count"] == 0
    u = d.control["u_cmd"]
    assert np.all(u >= U_MIN - 1e-12) and np.all(u <= U_MAX + 1e-12)


def test_lqr_pullup_over_the_top_keeps_the_wings_level():
    """At 650 ft/s the 30 deg pull-up loops: Euler phi jumps 0 -> 180 deg through the vertical
    (same attitude, other Euler triple). The law must not read that as a bank error and roll:
    sideslip and roll rate stay near 0 through two passes of the vertical."""
    r = run(RunConfig(maneuver="pullup", controller="lqr", sensors="truth", vt_fps=650.0,
                      out=_tmp("loop.mcap")))
    assert r.status == "ok", r.reason
    x = read_run(r.log_path).plant["x"]
    assert np.max(np.abs(x[:, S.PHI])) > 170.0 * DEG  # it did go over the top
    assert np.max(np.abs(x[:, S.BETA])) < 0.5 * DEG
    assert np.max(np.abs(x[:, S.P])) < 5.0 * DEG


def test_lqr_command_within_limits_and_bad_options(trim):
    sch = ReferenceSchedule(maneuvers.load("pullup"), trim.x)
    c = make_lqr(trim, 0.02, sch, {"alphas_deg": [10.0, 30.0], "vt_fractions": [1.0]})
    x = trim.x.copy()
    x[S.ALPHA] += 20 * DEG
    x[S.Q] = -1.0
    x[S.P] = 2.0
    u, d = c.step(ControlInput(0.0, x, trim.u.copy(), {"alpha": 30 * DEG}, trim.u.copy()))
    assert np.all(u >= U_MIN) and np.all(u <= U_MAX)
    assert d.status == "saturated"
    with pytest.raises(ValueError, match="unknown LQR option"):
        make_lqr(trim, 0.02, sch, {"gain": 3})
    bad = maneuvers.parse({"name": "climb", "duration_s": 5.0,
                           "reference": {"h_ft": {"points": [[0.0, "trim"]]}}})
    with pytest.raises(ValueError, match=r"cannot track \['h'\]"):
        make_lqr(trim, 0.02, ReferenceSchedule(bad, trim.x), {})
