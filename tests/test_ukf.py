"""The UKF (chapters 5-6) against JSBSim's truth, through the bridge, read from the log."""

from __future__ import annotations

import numpy as np

from aircraft.plant import Wind
from aircraft.states import DEG, S
from estimators.ukf import euler_from_quaternion, quaternion_from_euler
from harness.bridge import RunConfig, run
from harness.log import read_run

WRONG = {"alpha_deg": 3.0, "beta_deg": 2.0, "q_dps": 5.0, "vt_fps": 30.0, "theta_deg": 3.0}


def _errors(log) -> tuple[np.ndarray, np.ndarray]:
    """Control-step times and estimate - truth (project ordering; angles wrapped)."""
    c = log.control
    t = np.asarray(c["t_s"])
    pt = np.asarray(log.plant["t_s"])
    px = np.asarray(log.plant["x"])
    e = np.asarray(c["x_hat"]) - px[np.searchsorted(pt, t - 1e-9)]
    for i in (S.PHI, S.PSI):
        e[:, i] = (e[:, i] + np.pi) % (2 * np.pi) - np.pi
    return t, e


def _fly(tmp_path, name: str, **kw):
    res = run(RunConfig(out=tmp_path / f"{name}.mcap", **kw))
    assert res.status == "ok", res.reason
    return read_run(res.log_path)


def test_quaternion_and_euler_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(100):
        e = np.array([rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)])
        assert np.allclose(euler_from_quaternion(quaternion_from_euler(*e)), e, atol=1e-12)


def test_converges_from_a_wrong_start(tmp_path):
    """Full sensors: within 0.3 s every state of the wrong start is back inside the sensor
    noise (measured 0.1 s). alpha-psi: the states alpha and heading see (alpha, beta, the
    rates) within 1 s; Vt and theta only through the phugoid, slowly (not asserted beyond
    "no worse than the start")."""
    log = _fly(tmp_path, "full", maneuver="pullup", controller="lqr", sensors="full",
               estimator="ukf", target_deg=4.11, duration_s=1.5,
               estimator_options={"initial_error": WRONG})
    t, e = _errors(log)
    after = t >= 0.3
    assert np.max(np.abs(e[after, S.ALPHA])) < 0.3 * DEG
    assert np.max(np.abs(e[after, S.BETA])) < 0.3 * DEG
    assert np.max(np.abs(e[after, S.Q])) < 0.5 * DEG
    assert np.max(np.abs(e[after, S.THETA])) < 0.3 * DEG
    assert np.max(np.abs(e[after, S.VT])) < 3.0
    log = _fly(tmp_path, "ap", maneuver="pullup", controller="lqr", sensors="alpha-psi",
               estimator="ukf", target_deg=4.11, duration_s=3.0,
               estimator_options={"initial_error": WRONG})
    t, e = _errors(log)
    after = t >= 1.0
    assert np.max(np.abs(e[after, S.ALPHA])) < 0.3 * DEG
    assert np.max(np.abs(e[after, S.BETA])) < 0.7 * DEG
    assert np.max(np.abs(e[after, S.Q])) < 1.5 * DEG  # measured 1.15 deg/s
    assert np.max(np.abs(e[after, S.VT])) <= 31.0
    assert np.max(np.abs(e[after, S.THETA])) < 5.0 * DEG


def test_nis_and_nees_are_consistent_over_seeds(tmp_path):
    """Normalised innovation squared averages to about the number of measurements, and each
    state's error squared over its variance to about one, over three noise seeds of a pull-up
    with full sensors. Consistency bounds: a factor 2 either way (model and plant are not the
    same aircraft: the model's engine and JSBSim's integration differ)."""
    nis, nees = [], {s: [] for s in ("alpha", "beta", "p", "q", "r", "vt")}
    index = {"alpha": S.ALPHA, "beta": S.BETA, "p": S.P, "q": S.Q, "r": S.R, "vt": S.VT}
    for seed in (1, 2, 3):
        log = _fly(tmp_path, f"s{seed}", maneuver="pullup", controller="lqr", sensors="full",
                   estimator="ukf", target_deg=30.0, duration_s=4.0, seed=seed)
        ex = log.control["estimator_extra"]
        t, e = _errors(log)
        keep = t > 0.2
        nis += list(np.asarray(ex["nis"])[keep])
        for s, i in index.items():
            sd = np.asarray(ex[f"sd_{s}"])[keep]
            nees[s] += list((e[keep, i] / sd) ** 2)
    n_meas = 10  # the full preset's states but engine power (see estimators/ukf.py)
    assert 0.5 * n_meas < np.mean(nis) < 2.0 * n_meas
    for s, v in nees.items():
        assert 0.25 < np.mean(v) < 2.0, (s, np.mean(v))


def test_a_long_turbulent_run_keeps_the_covariance_positive_definite(tmp_path):
    """filterpy 2.0.0 recomputes sigma points from the predicted covariance every step (the
    change filterpy issue #218 reports failing Cholesky in long runs): 60 s of moderate
    turbulence, noisy sensors, no fallback square root, every standard deviation finite."""
    log = _fly(tmp_path, "long", maneuver="pullup", controller="lqr", sensors="full",
               estimator="ukf", target_deg=4.11, duration_s=60.0, seed=7,
               wind=Wind(turbulence_severity=4))
    ex = log.control["estimator_extra"]
    assert max(ex["sqrt_fallbacks"]) == 0
    for k in ("sd_alpha", "sd_q", "sd_vt", "sd_q0"):
        v = np.asarray(ex[k])
        assert np.all(np.isfinite(v)) and np.all(v > 0)
