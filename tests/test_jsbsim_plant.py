"""The JSBSim truth plant on the real JSBSim: actuators, limits, trim, wind, divergence."""

from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from aircraft.f16_viper import ACTUATORS, aircraft_xml_path, make_fdm, stock_xml_path
from aircraft.jsbsim_plant import JSBSimPlant
from aircraft.plant import PlantDiverged, SurfaceLimits, TrimError, Wind
from aircraft.states import DEG, U_MAX, U_MIN, S, U

DT = 0.01
LAG = 20.2  # rad/s, dissertation / Stevens & Lewis elevator servo
RATE = 60.0 * DEG  # rad/s


@pytest.fixture(scope="module")
def plant() -> JSBSimPlant:
    return JSBSimPlant(DT)


@pytest.fixture(scope="module")
def trim(plant):
    return plant.trim(500.0, 15000.0)


def fly(plant, trim, u_of_t, n, limits_of_t=None, wind=None, seed=0):
    """Reset at ``trim`` and step ``n`` times; returns (t, x, surfaces) arrays."""
    plant.reset(trim, wind or Wind(), seed)
    ts, xs, ss = [], [], []
    for k in range(n):
        t = k * DT
        lim = limits_of_t(t) if limits_of_t else SurfaceLimits()
        st = plant.step(u_of_t(t), lim)
        ts.append(st.t_s)
        xs.append(st.x)
        ss.append(st.surfaces)
    return np.array(ts), np.array(xs), np.array(ss)


def test_aircraft_is_stock_aero_with_direct_actuators():
    """Same aero tables as the stock file, none of its fly-by-wire, our actuators in."""
    ours = ET.parse(aircraft_xml_path()).getroot()
    stock = ET.parse(stock_xml_path()).getroot()
    assert ET.tostring(ours.find("aerodynamics")) == ET.tostring(stock.find("aerodynamics"))
    assert ET.tostring(ours.find("mass_balance")) == ET.tostring(stock.find("mass_balance"))
    names = {el.get("name") for el in ours.find("flight_control").iter() if el.get("name")}
    assert "fcs/g-load-pid" not in names and "fcs/roll-rate-pid" not in names
    acts = {el.get("name"): el for el in ours.iter("actuator")}
    el = acts["fcs/viper/elevator-actuator"]
    assert float(el.findtext("lag")) == LAG
    assert float(el.findtext("rate_limit")) == pytest.approx(RATE)
    assert el.findtext("output") == "fcs/elevator-pos-rad"
    fdm = make_fdm(DT)
    assert fdm.get_delta_t() == DT


def test_trim_500_ft_s_15000_ft(plant, trim):
    """Values measured on the stock model here: alpha 4.1, elevator -1.35 deg, throttle 0.229.

    At alpha 4.1 deg the stock leading-edge flap is still retracted (it deploys above 5 deg)
    and the aileron is 0, so the stock and the viper aero are the same here: the tolerance is
    the trim's own convergence, not a model difference.
    """
    assert trim.x[S.ALPHA] / DEG == pytest.approx(4.11, abs=0.02)
    assert trim.u[U.ELEVATOR] / DEG == pytest.approx(-1.35, abs=0.02)
    assert trim.u[U.THROTTLE] == pytest.approx(0.229, abs=0.001)
    assert trim.x[S.VT] == pytest.approx(500.0, abs=0.01)
    assert trim.x[S.THETA] == pytest.approx(trim.x[S.ALPHA], abs=1e-4)  # level: gamma = 0
    assert abs(trim.x[S.PHI]) < 1e-6 and abs(trim.x[S.BETA]) < 1e-6
    assert 0.0 < trim.x[S.PA] < 50.0  # dry thrust, below military power
    assert np.max(np.abs(plant.accelerations())) < 1e-3
    # An equilibrium: 2 s holding the trim command moves nothing that matters.
    _, x, s = fly(plant, trim, lambda t: trim.u, 200)
    assert np.max(np.abs(x[:, S.ALPHA] - trim.x[S.ALPHA])) < 0.01 * DEG
    assert np.max(np.abs(x[:, S.Q])) < 1e-3
    assert np.max(np.abs(x[:, S.VT] - 500.0)) < 0.05
    assert np.max(np.abs(x[:, S.H] - 15000.0)) < 1.0
    assert np.max(np.abs(s - trim.u)) < 1e-9  # actuators sit at the trim, no transient


@pytest.mark.parametrize("h_ft", [500.0, 15000.0, 35000.0])
@pytest.mark.parametrize("vt_fps", [390.0, 600.0, 900.0])
def test_trim_across_the_dissertation_envelope(plant, vt_fps, h_ft):
    """Table 5.2's envelope (390..900 ft/s, 0..40 000 ft): an equilibrium everywhere, alpha in
    the tables, throttle dry below 1, more alpha where the air is thinner or slower."""
    t = plant.trim(vt_fps, h_ft)
    assert np.max(np.abs(plant.accelerations())) < 1e-2
    assert -5.0 * DEG < t.x[S.ALPHA] < 20.0 * DEG
    assert 0.0 < t.u[U.THROTTLE] < 0.5
    assert t.info["qbar_psf"] == pytest.approx(plant["aero/qbar-psf"])


def test_trim_that_cannot_converge_names_the_condition(plant):
    with pytest.raises(TrimError, match=r"vt = 160 ft/s, h = 45000 ft"):
        plant.trim(160.0, 45000.0)
    with pytest.raises(TrimError, match=r"vt = 390 ft/s, h = 40000 ft"):  # Table 5.2's corner
        plant.trim(390.0, 40000.0)
    with pytest.raises(ValueError, match=r"vt = 20.0 ft/s; allowed"):
        plant.trim(20.0, 15000.0)
    with pytest.raises(ValueError, match=r"h = -5.0 ft; allowed"):
        plant.trim(500.0, -5.0)


def test_elevator_small_step_is_the_20_2_rad_s_lag(plant, trim):
    """A 1 deg step (below the rate limit) follows 1 - exp(-20.2 t).

    JSBSim's lag is the Tustin discretisation, which sees a step as a ramp over one sample:
    exactly half a sample of delay, hence t - dt/2.
    """
    d = 1.0 * DEG
    u = trim.u.copy()
    u[U.ELEVATOR] += d
    t, _, s = fly(plant, trim, lambda t: u, 30)
    resp = (s[:, U.ELEVATOR] - trim.u[U.ELEVATOR]) / d
    expected = 1.0 - np.exp(-LAG * (t - DT / 2))
    assert np.max(np.abs(resp - expected)) < 0.005
    # 63 % at one time constant 1/20.2 s (+ the half sample).
    assert np.interp(1 / LAG + DT / 2, t, resp) == pytest.approx(1 - math.exp(-1), abs=0.005)


def test_elevator_large_step_is_rate_limited_then_clipped(plant, trim):
    """-40 deg commanded: a 60 deg/s ramp, then the lag, never past the -25 deg stop."""
    u = trim.u.copy()
    u[U.ELEVATOR] = -40.0 * DEG
    _, _, s = fly(plant, trim, lambda t: u, 60)
    e = s[:, U.ELEVATOR]
    rates = np.diff(np.concatenate([[trim.u[U.ELEVATOR]], e])) / DT
    assert np.min(rates) == pytest.approx(-RATE, rel=1e-9)  # exactly 60 deg/s
    assert np.all(rates >= -RATE * (1 + 1e-9))
    n_ramp = int(np.argmax(rates > -RATE * 0.999))  # steps spent on the rate limit
    ramp_end = trim.u[U.ELEVATOR] - RATE * DT * n_ramp
    assert e[n_ramp - 1] == pytest.approx(ramp_end, abs=1e-9)
    assert np.min(e) >= -25.0 * DEG - 1e-12
    assert e[-1] == pytest.approx(-25.0 * DEG, abs=0.05 * DEG)


def test_aileron_and_rudder_rates_and_stops(plant, trim):
    u = trim.u.copy()
    u[U.AILERON] = 30.0 * DEG
    u[U.RUDDER] = -40.0 * DEG
    _, _, s = fly(plant, trim, lambda t: u, 10)
    rates = {a.surface: a for a in ACTUATORS}
    assert (s[1, U.AILERON] - s[0, U.AILERON]) / DT == pytest.approx(rates["aileron"].rate_rad_s)
    assert (s[1, U.RUDDER] - s[0, U.RUDDER]) / DT == pytest.approx(-rates["rudder"].rate_rad_s)
    assert rates["aileron"].rate_rad_s == pytest.approx(80 * DEG)
    assert rates["rudder"].rate_rad_s == pytest.approx(120 * DEG)
    _, _, s = fly(plant, trim, lambda t: u, 50)
    assert s[-1, U.AILERON] == pytest.approx(U_MAX[U.AILERON], abs=0.05 * DEG)
    assert s[-1, U.RUDDER] == pytest.approx(U_MIN[U.RUDDER], abs=0.05 * DEG)
    assert np.max(s[:, U.AILERON]) <= 21.5 * DEG + 1e-12


def test_fault_limit_moves_are_followed_at_the_actuator_rate(plant, trim):
    """A limit that jumps is followed at 60 deg/s, one that ramps is tracked, never jumped."""
    e0 = trim.u[U.ELEVATOR]

    def jumping(t):
        lim = SurfaceLimits()
        if t >= 0.1:
            lim.upper[U.ELEVATOR] = e0 - 10.0 * DEG  # stall load: upper limit below trim
        return lim

    _, _, s = fly(plant, trim, lambda t: trim.u, 60, jumping)
    e = s[:, U.ELEVATOR]
    steps = np.diff(e)
    assert np.min(steps) == pytest.approx(-RATE * DT, rel=1e-9)  # no jump, the rate limit
    assert e[-1] == pytest.approx(e0 - 10.0 * DEG, abs=0.01 * DEG)
    assert np.all(e >= e0 - 10.0 * DEG - 1e-12)

    def ramping(t):  # upper limit sweeps down at 20 deg/s from t = 0, then back up
        lim = SurfaceLimits()
        lim.upper[U.ELEVATOR] = e0 - 20.0 * DEG * min(t, 0.4) + 20.0 * DEG * max(t - 0.6, 0.0)
        return lim

    t, _, s = fly(plant, trim, lambda t: trim.u, 140, ramping)
    e = s[:, U.ELEVATOR]
    lim = np.minimum([ramping(tk).upper[U.ELEVATOR] for tk in t - DT], e0)
    # Lag of a 20 deg/s ramp: steady error 20 deg/s / 20.2 rad/s ~ 1 deg, never a jump.
    assert np.max(np.abs(np.diff(e))) < 20.0 * DEG * DT * 1.01
    assert np.max(np.abs(e - lim)) < 1.05 * DEG
    assert e[60] == pytest.approx(e0 - 8.0 * DEG, abs=0.05 * DEG)  # held at the low point
    assert e[-1] == pytest.approx(e0, abs=0.005 * DEG)  # back to the command once released


def test_stuck_surface_as_equal_limits_stays_put(plant, trim):
    """A stuck aileron (lower = upper = where it is, as harness.faults does it) ignores a 10 deg
    command and holds exactly; released, it moves again at its 80 deg/s."""
    def lim_of_t(t):
        lim = SurfaceLimits()
        if t < 0.3:
            lim.lower[U.AILERON] = lim.upper[U.AILERON] = trim.u[U.AILERON]
        return lim

    u = trim.u.copy()
    u[U.AILERON] = 10.0 * DEG
    _, _, s = fly(plant, trim, lambda t: u, 40, lim_of_t)
    assert np.max(np.abs(s[:30, U.AILERON] - trim.u[U.AILERON])) < 1e-12
    assert (s[30, U.AILERON] - s[29, U.AILERON]) / DT == pytest.approx(80.0 * DEG, rel=1e-9)


def test_throttle_limit_clips_the_command(plant, trim):
    def lim_of_t(t):
        lim = SurfaceLimits()
        lim.upper[U.THROTTLE] = 0.1
        return lim

    u = trim.u.copy()
    u[U.THROTTLE] = 1.0
    _, x, s = fly(plant, trim, lambda t: u, 100, lim_of_t)
    assert np.all(s[:, U.THROTTLE] == pytest.approx(0.1))
    assert x[-1, S.PA] < trim.x[S.PA]  # the engine spools down towards 0.1, not up to 1


def test_turbulence_is_seeded(plant, trim):
    w = Wind(turbulence_severity=3)
    _, xa, _ = fly(plant, trim, lambda t: trim.u, 150, wind=w, seed=7)
    _, xb, _ = fly(plant, trim, lambda t: trim.u, 150, wind=w, seed=7)
    _, xc, _ = fly(plant, trim, lambda t: trim.u, 150, wind=w, seed=8)
    assert np.array_equal(xa, xb)
    assert np.max(np.abs(xa[:, S.ALPHA] - xc[:, S.ALPHA])) > 0.01 * DEG
    assert np.max(np.abs(xa[:, S.ALPHA] - trim.x[S.ALPHA])) > 0.01 * DEG  # it does something


def test_steady_wind_and_gust(plant, trim):
    """Trimmed in the air mass: a 30 ft/s tailwind leaves airspeed at 500, adds ground speed."""
    wind = Wind(steady_ned_fps=(30.0, 0.0, 0.0), gust_ned_fps=(0.0, 0.0, 20.0),
                gust_start_s=0.5, gust_duration_s=0.5)
    st0 = plant.reset(trim, wind, 0)
    assert st0.x[S.VT] == pytest.approx(500.0, abs=0.01)
    assert plant["velocities/v-north-fps"] == pytest.approx(500.0 + 30.0, abs=0.05)
    ws, alphas = [], []
    for _ in range(100):
        st = plant.step(trim.u, SurfaceLimits())
        ws.append(st.wind_ned_fps.copy())
        alphas.append(st.x[S.ALPHA])
    ws = np.array(ws)
    assert ws[10, 0] == pytest.approx(30.0) and ws[10, 2] == pytest.approx(0.0)
    assert np.max(ws[:, 2]) == pytest.approx(20.0, abs=0.01)  # 1-cos peak at mid-gust
    # A 20 ft/s downdraft at 500 ft/s: about -2.3 deg of alpha at its peak.
    assert np.min(alphas) - trim.x[S.ALPHA] < -1.0 * DEG


def test_divergence_is_an_error_with_time_and_value(plant, trim):
    u = trim.u.copy()
    u[U.ELEVATOR] = -25.0 * DEG  # full nose-up, open loop: the unstable F-16 pitches up
    with pytest.raises(PlantDiverged, match=r"t = 1\.\d+ s: alpha = 6\d\.\d deg"):
        fly(plant, trim, lambda t: u, 300)
    plant.reset(trim, Wind(), 0)
    with pytest.raises(ValueError, match="not finite"):
        plant.step(np.array([0.2, np.nan, 0.0, 0.0]), SurfaceLimits())


def test_reset_refuses_a_foreign_trim(plant, trim):
    from aircraft.plant import Trim

    other = Trim(trim.vt_fps, trim.h_ft, trim.x.copy(), trim.u.copy())
    other.x[S.ALPHA] += 1.0 * DEG
    with pytest.raises(ValueError, match="not JSBSim's equilibrium"):
        plant.reset(other, Wind(), 0)


def test_jsbsim_prints_nothing_on_stdout(capfd):
    """JSBSim's banner and trim complaints go to logging, so `viper trim --json` stays JSON."""
    p = JSBSimPlant(DT)
    p.trim(500.0, 15000.0)
    with pytest.raises(TrimError, match="trimmable"):  # JSBSim's own reason is quoted
        p.trim(160.0, 45000.0)
    assert capfd.readouterr().out == ""


def test_first_throttle_command_spools_the_engine_up(plant, trim):
    """A dry-thrust command right after reset spools N2 instead of jumping to it (JSBSim's
    turbine jumps on its first step after run_ic; reset steps once at trim to avoid that)."""
    plant.reset(trim, Wind(), 0)
    u = trim.u.copy()
    u[U.THROTTLE] = 0.45  # dry power, below the afterburner
    pa = [plant.step(u, SurfaceLimits()).x[S.PA] for _ in range(5)]
    assert pa[0] < trim.x[S.PA] + 1.0  # 0.01 s later: barely moved (it was ~30 % in one step)
    assert all(b > a for a, b in itertools.pairwise(pa))  # and rising
