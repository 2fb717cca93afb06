"""What the dissertation does with the model: linearisation, controllability and observability
(linear ranks and the nonlinear Lie-derivative test, ch. 5.3-5.4), modes and MIL-F-8785C levels.

All on :class:`aircraft.model.F16Model` (tables or surrogate), Jacobians by CasADi AD.
Flying qualities are judged for Class IV (fighter), flight phase Category A (the dissertation's
appendix tables 5-10).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from aircraft import sensors
from aircraft.model import F16Model
from aircraft.states import N_X, S, U

LONGITUDINAL = (S.VT, S.ALPHA, S.THETA, S.Q)
LATERAL = (S.BETA, S.PHI, S.P, S.R)


def output_matrix(preset: str) -> np.ndarray:
    """C of a sensor preset (:mod:`aircraft.sensors`; rows: its measured states)."""
    return np.eye(N_X)[list(sensors.preset(preset).measured)]


def linearise(model: F16Model, x0: np.ndarray, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time A = df/dx, B = df/du at (x0, u0), by AD."""
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", len(u0))
    f = model.f(x, u)
    jac = ca.Function("f16_linearise", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    a, b = jac(x0, u0)
    return np.array(a), np.array(b)


def discretise(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (exact, matrix exponential)."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = a, b
    e = scipy.linalg.expm(big * dt_s)
    return e[:n, :n], e[:n, n:]


def _rank(m: np.ndarray, rtol: float = 1e-9) -> int:
    s = np.linalg.svd(m, compute_uv=False)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0


def _scaling() -> np.ndarray:
    """State scales (ft/s, rad, ft, %) so ranks do not depend on units."""
    sc = np.ones(N_X)
    sc[S.VT], sc[S.H], sc[S.PA] = 100.0, 1000.0, 10.0
    return sc


def controllability_rank(a: np.ndarray, b: np.ndarray, rtol: float = 1e-9) -> int:
    """Rank of [B, AB, ..., A^(n-1) B] (eq 5.13), on unit-scaled states."""
    t = np.diag(1.0 / _scaling())
    a_s, b_s = t @ a @ np.linalg.inv(t), t @ b
    blocks, m = [], b_s
    for _ in range(a.shape[0]):
        blocks.append(m / max(np.abs(m).max(), 1e-300))
        m = a_s @ m
    return _rank(np.hstack(blocks), rtol)


def observability_rank(a: np.ndarray, c: np.ndarray, rtol: float = 1e-9) -> int:
    """Rank of [C; CA; ...; CA^(n-1)] (eq 5.1), on unit-scaled states."""
    t = np.diag(1.0 / _scaling())
    a_s, c_s = t @ a @ np.linalg.inv(t), c @ np.linalg.inv(t)
    blocks, m = [], c_s
    for _ in range(a.shape[0]):
        blocks.append(m / max(np.abs(m).max(), 1e-300))
        m = m @ a_s
    return _rank(np.vstack(blocks), rtol)


def lie_observability(model: F16Model, x0: np.ndarray, u0: np.ndarray, preset: str,
                      max_order: int | None = None, rtol: float = 1e-9) -> tuple[int, np.ndarray]:
    """Nonlinear observability (eqs 5.5-5.11): rank of the gradients of the Lie derivatives
    L_f^0 h .. L_f^k h of the outputs along f(x, u0), at x0. Stops as soon as the rank is n.

    Returns (rank, O) with O's rows the gradients (unit-scaled states).
    """
    x = ca.SX.sym("x", N_X)
    f = model.f(x, ca.DM(u0))
    lie = ca.mtimes(ca.DM(output_matrix(preset)), x)
    sc = _scaling()
    rows: list[np.ndarray] = []
    order = max_order if max_order is not None else N_X - 1
    rank = 0
    for _ in range(order + 1):
        grad = ca.jacobian(lie, x)
        g = np.array(ca.Function("lie_grad", [x], [grad])(x0)) * sc  # d/d(x/sc)
        for row in g:
            rows.append(row / max(np.abs(row).max(), 1e-300))
        rank = _rank(np.array(rows), rtol)
        if rank == N_X:
            break
        lie = ca.mtimes(grad, f)  # L_f^{k+1} h = dL_f^k h/dx . f
    return rank, np.array(rows)


# ---------------------------------------------------------------------------------------------
# Modes and MIL-F-8785C levels (Class IV, Category A)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Mode:
    name: str
    eig: complex
    wn: float  # rad/s
    zeta: float
    tau_s: float | None  # real modes: time constant (stable) or doubling time (unstable)
    level: int  # 1, 2, 3, or 4 (worse than level 3)
    criteria: str


def _wz(lam: complex) -> tuple[float, float]:
    wn = abs(lam)
    return wn, (-lam.real / wn if wn > 0 else 1.0)


def _level(checks: list[bool]) -> int:
    """First level whose checks all pass (checks for levels 1, 2, 3 in order)."""
    for lvl, ok in enumerate(checks, start=1):
        if ok:
            return lvl
    return 4


def modes(a: np.ndarray, n_alpha_g_per_rad: float | None = None) -> list[Mode]:
    """Short period, phugoid, dutch roll, roll and spiral of a linearisation about a wings-level
    trim, with their MIL-F-8785C levels (Class IV, Category A).

    ``n_alpha_g_per_rad``: load factor per alpha (g/rad) for the short-period CAP check
    (``wn_sp^2 / (n/alpha)`` within 0.28..3.6 for Level 1); skipped if None.
    """
    lon = np.array(LONGITUDINAL)
    lat = np.array(LATERAL)
    ev_lon = np.linalg.eigvals(a[np.ix_(lon, lon)])
    ev_lat = np.linalg.eigvals(a[np.ix_(lat, lat)])
    out: list[Mode] = []
    cplx = sorted([e for e in ev_lon if e.imag > 1e-9], key=abs)
    reals = sorted([e for e in ev_lon if abs(e.imag) <= 1e-9], key=lambda e: abs(e.real))
    # short period: the fast pair (or the two fast real roots if it is overdamped/unstable)
    if len(cplx) == 2:
        ph, sp = cplx[0], cplx[1]
    elif len(cplx) == 1:
        sp = cplx[0] if abs(cplx[0]) > 0.5 else None
        ph = cplx[0] if sp is None else None
    else:
        sp = ph = None
    if sp is not None:
        wn, z = _wz(sp)
        cap_ok = [True, True, True]
        crit = f"zeta {z:.3f}, wn {wn:.3f} rad/s"
        if n_alpha_g_per_rad:
            cap = wn**2 / n_alpha_g_per_rad
            crit += f", CAP {cap:.3f}"
            cap_ok = [0.28 <= cap <= 3.6, 0.16 <= cap <= 10.0, cap >= 0.16]
        lvl = _level([0.35 <= z <= 1.30 and wn >= 1.0 and cap_ok[0],
                      0.25 <= z <= 2.00 and wn >= 0.6 and cap_ok[1], z >= 0.15 and cap_ok[2]])
        out.append(Mode("short_period", complex(sp), wn, z, None, lvl, crit))
    else:
        fast = reals[-2:] if len(reals) >= 2 else reals
        for e in fast:
            out.append(Mode("short_period_real", complex(e), abs(e), 1.0 if e.real < 0 else -1.0,
                            1 / abs(e.real), 3 if e.real < 0 else 4, "real short-period root"))
    if ph is not None:
        wn, z = _wz(ph)
        t2 = np.log(2) / (z * wn) if z < 0 else None
        lvl = _level([z > 0.04, z > 0.0, t2 is None or t2 > 55.0])
        out.append(Mode("phugoid", complex(ph), wn, z, t2, lvl, f"zeta {z:.4f}"))
    cl = [e for e in ev_lat if e.imag > 1e-9]
    rl = sorted([e for e in ev_lat if abs(e.imag) <= 1e-9], key=lambda e: abs(e.real))
    if cl:
        wn, z = _wz(cl[0])
        lvl = _level([z >= 0.19 and z * wn >= 0.35 and wn >= 1.0,
                      z >= 0.02 and z * wn >= 0.05 and wn >= 0.4, z >= 0.0 and wn >= 0.4])
        out.append(Mode("dutch_roll", complex(cl[0]), wn, z, None, lvl,
                        f"zeta {z:.3f}, zeta*wn {z * wn:.3f}, wn {wn:.3f}"))
    if len(rl) >= 2:
        spiral, roll = rl[0], rl[-1]
        tau_r = 1.0 / abs(roll.real)
        lvl = _level([roll.real < 0 and tau_r <= 1.0, roll.real < 0 and tau_r <= 1.4,
                      roll.real < 0])
        out.append(Mode("roll", complex(roll), abs(roll), 1.0, tau_r, lvl, f"tau {tau_r:.3f} s"))
        if spiral.real > 0:
            t2 = np.log(2) / spiral.real
            lvl = _level([t2 >= 12.0, t2 >= 8.0, t2 >= 4.0])
            out.append(Mode("spiral", complex(spiral), abs(spiral), -1.0, t2, lvl,
                            f"unstable, doubling {t2:.1f} s"))
        else:
            out.append(Mode("spiral", complex(spiral), abs(spiral), 1.0,
                            1 / max(abs(spiral.real), 1e-12), 1, "stable"))
    return out


def n_alpha(model: F16Model, x0: np.ndarray, u0: np.ndarray) -> float:
    """Load factor per radian of alpha at a trim: d(lift)/d(alpha) / weight (g/rad)."""
    a, _ = linearise(model, x0, u0)
    # alpha_dot = q - (Z-force/m V) ...: with q fixed, -d(alpha_dot)/d(alpha) * V / g = n/alpha
    return float(-a[S.ALPHA, S.ALPHA] * x0[S.VT] / model.g0_fps2)


def closed_loop(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
    """A - B K for a state feedback u = -K x (K: (n_u, n_x))."""
    return a - b @ np.asarray(k)


__all__ = ["U", "closed_loop", "controllability_rank", "discretise",
           "lie_observability", "linearise", "modes", "n_alpha", "observability_rank",
           "output_matrix"]
