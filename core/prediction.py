"""The nonlinear MPCs' prediction model: the actuated F-16 over one shooting interval.

State ``xi = [z, elevator, aileron, rudder]``: ``z`` the airframe in gravity form
(:class:`aircraft.states.G`: the Euler angles are singular in the vertical every pull-up
passes through), then the three surface positions (rad), the lag states of
:mod:`aircraft.actuators`. Input ``u`` the project's (throttle, then the three surface
*commands*). A disturbance ``d``, held constant over the horizon, is added to the derivatives
of the states named in ``channels`` (offset-free MPC, dissertation 5.5: it is what the
estimator finds the model missing, e.g. a pitching moment in ``q``). ``eff``, one gain per
surface, scales the deflection the aerodynamics sees (1: the model as it is): the scenario
MPC's uncertain control effectiveness (chapter 6).

One interval of ``h`` seconds: the commands are held (the bridge's zero-order hold), so the
surfaces follow their lags *exactly* (``pos(t) = cmd + (pos0 - cmd) exp(-lag t)``) and the
airframe is integrated by one classical RK4 step that reads the surfaces at the stage times.

Linearisation (:attr:`PredictionModel.lin`): the interval's end state is exact (the RK4 step);
its Jacobian is the RK4 step of the *linearised* continuous dynamics at the interval's start
(``I + hA + ... + (hA)^4/24`` and the matching input matrix). That is the exact Jacobian of a
linear model and first-order accurate otherwise; it costs one Jacobian of the continuous
dynamics instead of four chained ones (13.6k vs 46k SX instructions with table aero, 115k vs
840k with the NN). Real-time iteration tolerates an inexact Jacobian (the defects, which set
where the plan goes, are exact); converged SQP with it converges to a feasible point of the
same problem.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from aircraft import actuators, model
from aircraft.states import N_G, N_U, G, U

N_XI = N_G + actuators.N_ACT
AERO = ("nn", "tables")


@dataclass(frozen=True)
class PredictionModel:
    """The pieces an NMPC, its target calculation and its estimator evaluate."""

    aero: str
    channels: tuple[G, ...]
    f16: model.F16Model
    step: ca.Function  # (xi, u, d, h, eff) -> xi_next
    lin: ca.Function  # (xi, u, d, h, eff) -> (xi_next, J = d xi_next / d(xi, u))
    f: ca.Function  # (z, pos, throttle, d) -> (zdot, d zdot / d(z, pos, throttle))

    @property
    def nd(self) -> int:
        return len(self.channels)


#: %N2 over which the model's spool rate limit is smoothed: near equilibrium the spool is then a
#: 0.1 s lag (-10 /s), which one RK4 step of 0.05 s integrates stably; JSBSim's own (0.5 %)
#: is a 0.01 s lag that makes RK4 at MPC intervals blow up (measured: a condensed Hessian of
#: 1e19 after the throttle moved).
ENGINE_SMOOTH_PCT = 5.0


@cache
def airframe(aero: str) -> model.F16Model:
    """The CasADi F-16 with table aero (JSBSim's, exact) or the NN surrogate's."""
    if aero not in AERO:
        raise ValueError(f"aero {aero!r}; allowed: {', '.join(AERO)}")
    tables = None
    if aero == "nn":
        from aircraft.aero import parse_aero
        from surrogates import export

        tables = export.surrogate_tables_function(parse_aero(), export.load())
    return model.build_model(tables_fn=tables, engine_smooth_pct=ENGINE_SMOOTH_PCT)


def disturbance_matrix(channels: tuple[G, ...]) -> np.ndarray:
    """(N_G, nd): column j adds disturbance j to the derivative of state ``channels[j]``."""
    bd = np.zeros((N_G, len(channels)))
    for j, c in enumerate(channels):
        bd[c, j] = 1.0
    return bd


#: Integrators of one shooting interval: classical RK4, or the explicit midpoint rule (two
#: model evaluations instead of four; at 0.05 s intervals its error, (lambda h)^3 / 6 with the
#: airframe's fastest modes at a few rad/s, is a few 1e-4 of a step).
INTEGRATORS = ("rk4", "midpoint")


@cache
def build(aero: str = "nn", channels: tuple[G, ...] = (G.ALPHA, G.BETA, G.P, G.Q, G.R),
          integrator: str = "rk4") -> PredictionModel:
    """The prediction model with ``aero`` ("nn" | "tables"), disturbances on ``channels`` and
    one ``integrator`` step per interval."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator {integrator!r}; allowed: {', '.join(INTEGRATORS)}")
    f16 = airframe(aero)
    nd = len(channels)
    bd = ca.DM(disturbance_matrix(channels))
    lag = ca.DM(actuators.LAG_RAD_S)
    sym = ca.SX.sym
    xi, u, d, h = sym("xi", N_XI), sym("u", N_U), sym("d", nd), sym("h")
    eff = sym("eff", actuators.N_ACT)  # each surface's effectiveness (1: as modelled)
    z0, pos0 = xi[:N_G], xi[N_G:]
    cmd = ca.vertcat(*[u[i] for i in actuators.SURFACES])

    def fz(z, pos):
        return f16.f_gravity(z, ca.vertcat(u[U.THROTTLE], eff * pos)) + ca.mtimes(bd, d)

    def pos_at(t):
        return cmd + (pos0 - cmd) * ca.exp(-lag * t)

    p_mid, p_end = pos_at(h / 2), pos_at(h)
    k1 = fz(z0, pos0)
    k2 = fz(z0 + h / 2 * k1, p_mid)
    if integrator == "rk4":
        k3 = fz(z0 + h / 2 * k2, p_mid)
        k4 = fz(z0 + h * k3, p_end)
        z_next = z0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        z_next = z0 + h * k2
    xi_next = ca.vertcat(z_next, p_end)
    step = ca.Function("nmpc_step", [xi, u, d, h, eff], [xi_next],
                       ["xi", "u", "d", "h", "eff"], ["xi_next"])

    # continuous dynamics and their Jacobian (the target calculation's and lin's)
    zc, pc, thr = sym("z", N_G), sym("pos", actuators.N_ACT), sym("throttle")
    zdot = f16.f_gravity(zc, ca.vertcat(thr, pc)) + ca.mtimes(bd, d)
    jac = ca.densify(ca.jacobian(zdot, ca.vertcat(zc, pc, thr)))
    f = ca.Function("nmpc_f", [zc, pc, thr, d], [zdot, jac], ["z", "pos", "throttle", "d"],
                    ["zdot", "jac"])

    _, j0 = f(z0, eff * pos0, u[U.THROTTLE], d)
    a_c = ca.SX.zeros(N_XI, N_XI)
    b_c = ca.SX.zeros(N_XI, N_U)
    a_c[:N_G, :N_G] = j0[:, :N_G]
    a_c[:N_G, N_G:] = j0[:, N_G:N_XI] * ca.repmat(eff.T, N_G, 1)
    b_c[:N_G, U.THROTTLE] = j0[:, N_XI]
    for i, s in enumerate(actuators.SURFACES):
        a_c[N_G + i, N_G + i] = -actuators.LAG_RAD_S[i]
        b_c[N_G + i, s] = actuators.LAG_RAD_S[i]
    ah = h * a_c
    phi = term = ca.SX.eye(N_XI)
    gam = term_g = h * ca.SX.eye(N_XI)
    # 4th-order Taylor of expm whatever the integrator: the surfaces' lag is -20 /s, and at
    # 0.05 s intervals a 2nd-order one would put their decay at 0.50 instead of 0.36
    for k in range(1, 5):
        term = ca.mtimes(ah, term) / k
        phi = phi + term
        if k >= 2:
            term_g = ca.mtimes(ah, term_g) / k
            gam = gam + term_g
    jxu = ca.horzcat(phi, ca.mtimes(gam, b_c))
    lin = ca.Function("nmpc_lin", [xi, u, d, h, eff], [xi_next, jxu],
                      ["xi", "u", "d", "h", "eff"], ["xi_next", "jac"])
    return PredictionModel(aero, tuple(G(c) for c in channels), f16, step, lin, f)
