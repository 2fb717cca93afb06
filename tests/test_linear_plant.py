"""The dissertation's linear F-16 model as a plant: exact discretisation, units, actuators."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from aircraft import linear_models as lm
from aircraft.linear_plant import LinearPlant, throttle_to_thrust_lb, thrust_lb_to_throttle
from aircraft.plant import SurfaceLimits, TrimError, Wind
from aircraft.states import DEG, S, U


def _plant(dt=0.01):
    p = LinearPlant(dt_s=dt)
    trim = p.trim(500.0, 15000.0)
    p.reset(trim, Wind(), seed=0)
    return p, trim


def test_corrected_model_has_the_f16_modes_and_printed_one_diverges():
    ev = np.linalg.eigvals(lm.F16_LONG_A)
    sp = ev[np.argmax(np.abs(ev.imag))]  # short period: largest imaginary part
    assert sp.real == pytest.approx(-0.778, abs=2e-3)
    assert abs(sp.imag) == pytest.approx(0.729, abs=2e-3)
    assert np.all(ev.real < 1e-6)  # no unstable mode (h is a near-zero pole)
    ev_printed = np.linalg.eigvals(lm.F16_LONG_A_PRINTED)
    assert ev_printed.real.max() == pytest.approx(10.88, abs=0.01)  # the misprint's divergence


def test_zoh_discretisation_matches_continuous_integration():
    dt = 0.02
    Ad, Bd = lm.discretize(lm.F16_LONG_A, lm.F16_LONG_B, dt)
    rng = np.random.default_rng(1)
    x0 = rng.normal(size=7) * [10, 0.1, 5, 0.1, 0.1, 100, 2]
    u = np.array([500.0, -3.0])
    sol = solve_ivp(lambda t, x: lm.F16_LONG_A @ x + lm.F16_LONG_B @ u, (0, dt), x0,
                    rtol=1e-12, atol=1e-12, method="DOP853")
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, sol.y[:, -1], rtol=1e-9, atol=1e-9)


def test_trim_is_an_equilibrium_and_other_conditions_are_refused():
    p, trim = _plant()
    assert trim.x[S.VT] == 500.0 and trim.x[S.H] == 15000.0
    assert trim.x[S.THETA] == trim.x[S.ALPHA]
    for _ in range(1000):  # 10 s at the trim command
        st = p.step(trim.u, SurfaceLimits())
    np.testing.assert_allclose(st.x, trim.x, atol=1e-9)
    np.testing.assert_allclose(st.surfaces, trim.u, atol=1e-12)
    with pytest.raises(TrimError, match="500 ft/s, 15000 ft"):
        p.trim(600.0, 15000.0)
    with pytest.raises(ValueError, match="no wind"):
        p.reset(trim, Wind(steady_ned_fps=(10.0, 0.0, 0.0)), 0)


def test_unit_boundary_throttle_to_lb_and_elevator_to_deg():
    assert throttle_to_thrust_lb(0.0) == 1000.0 and throttle_to_thrust_lb(1.0) == 19000.0
    assert thrust_lb_to_throttle(10000.0) == pytest.approx(0.5)
    p, trim = _plant()
    assert throttle_to_thrust_lb(trim.u[U.THROTTLE]) == pytest.approx(2000.0)
    u = trim.u.copy()
    u[U.ELEVATOR] += 0.5 * DEG  # within one step's rate limit (0.6 deg at 60 deg/s)
    u[U.THROTTLE] = thrust_lb_to_throttle(2005.0)
    np.testing.assert_allclose(p.to_model_input(u), [5.0, 0.5], atol=1e-9)
    # one step: the elevator state responds with the model's 20.2 rad/s lag to +0.5 deg
    p.step(u, SurfaceLimits())
    de = p.model_state[lm.LDE]
    assert de == pytest.approx(0.5 * (1.0 - np.exp(-20.2 * 0.01)), rel=1e-9)
    # the airframe sees degrees: q responds with B's -0.1188 rad/s^2 per deg, not per rad
    for _ in range(10):
        p.step(u, SurfaceLimits())
    assert -0.1188 * 0.5 * 0.11 < p.model_state[lm.LQ] < 0  # |q| < B * de * t after 0.11 s


def test_actuator_rate_and_position_limits_and_fault_limits():
    p, trim = _plant()
    u = trim.u.copy()
    u[U.ELEVATOR] = -40 * DEG  # beyond the limit
    u[U.THROTTLE] = 1.0
    limits = SurfaceLimits()
    el, th = [], []
    for _ in range(200):
        st = p.step(u, limits)
        el.append(st.surfaces[U.ELEVATOR])
        th.append(throttle_to_thrust_lb(st.surfaces[U.THROTTLE]))
    el, th = np.array(el) / DEG, np.array(th)
    assert el.min() >= -25.0 - 1e-9
    assert np.abs(np.diff(el)).max() <= 60.0 * 0.01 + 1e-9
    assert el[-1] == pytest.approx(-25.0, abs=0.01)
    assert np.diff(th).max() <= 1000.0 * 0.01 + 1e-9
    # a fault narrows the lower elevator limit to -10 deg: followed at the actuator's rate
    limits.lower[U.ELEVATOR] = -10 * DEG
    el2 = [p.step(u, limits).surfaces[U.ELEVATOR] / DEG for _ in range(100)]
    assert np.diff(el2).max() <= 60.0 * 0.01 + 1e-9
    assert el2[-1] == pytest.approx(-10.0, abs=0.01)
