"""The NMPC's optimal control problem, described once (acados' split: the OCP here, its solvers
in :mod:`controllers.rti` and :mod:`controllers.nlp`, the loop in :mod:`controllers.nmpc`).

Over ``N`` shooting intervals of the prediction model (:mod:`core.prediction`; state
``xi = [z, surface positions]``, input ``u``), on every leaf of a scenario tree (one leaf: the
NMPC)::

    min  sum_k 1/2 |M [xi_k; u_k] - goal_k|^2_W_k      (the residual rows :class:`Row`)
    s.t. xi_0 = the estimate,  xi_{k+1} = F(xi_k, u_k, d_k, eff_k)
         u_lo <= u_k <= u_hi                            (the limits in force)
         g_lo <= C xi_k + D u_k <= g_hi                 (the stage rows :class:`Con`)

Every residual is linear in (xi, u), so the Gauss-Newton Hessian ``M' W M`` is exact: per
node, Bryson-weighted deviations of alpha, beta, bank, p, q, r (and Vt, lightly) from the
target, of the surface commands and the throttle from the target's, and of each surface's
rate ``cmd - pos`` (what its actuator must move: a move penalty local to the stage). Bank is
``g_y cos(phi_ref) - g_z sin(phi_ref)`` (= ``cos(theta) sin(phi - phi_ref)``), its row set each
step. The last node's state weights are ``terminal`` times the stage ones, its input ones zero.

The stage rows are the actuators' rate limits, ``lag (cmd - pos)`` within the rate (the
command a first-order actuator can follow without its rate limiter acting). A new stage
constraint (a soft alpha or load-factor limit) is a row of :class:`Con` with its ``C``/``D``
entries in :meth:`Ocp.constraint_rows` and its bounds in :meth:`Ocp.bounds`; the solvers take
every row as it is (the condensed QP at each block's start: see :mod:`controllers.rti`).

One solve is a :class:`StepProblem` handed to an :class:`OcpSolver` (the condensed DAQP QP,
the sparse HPIPM QP, the IPOPT NLP), which returns a :class:`Solution`: one call for all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol

import numpy as np

from aircraft import actuators
from aircraft.plant import SurfaceLimits
from aircraft.states import DEG, N_G, N_U, G, U
from controllers.nmpc_options import NmpcOptions
from core.prediction import N_XI

NZ = N_XI + N_U


class Row(IntEnum):
    """The cost's residual rows, each one unit of cost per the option's deviation."""

    ALPHA = 0  # alpha_deg
    BETA = 1  # beta_deg
    BANK = 2  # phi_deg: g_y cos(phi_ref) - g_z sin(phi_ref)
    P = 3  # p_dps
    Q = 4  # q_dps
    R = 5  # r_dps
    VT = 6  # vt_fps
    ELEVATOR = 7  # surface_deg: the command away from the target's
    AILERON = 8
    RUDDER = 9
    THROTTLE = 10  # throttle: away from the target's (the one that holds the speed)
    ELEVATOR_RATE = 11  # rate_dps: cmd - pos, the actuator's move (rate / lag)
    AILERON_RATE = 12
    RUDDER_RATE = 13


#: The rows on the state: weighted ``terminal`` times at the last node, which has no input.
STATE_ROWS = (Row.ALPHA, Row.BETA, Row.BANK, Row.P, Row.Q, Row.R, Row.VT)
#: The gravity-form state each state row reads (bank's: g_y, with g_z set each step).
_STATE_COLUMN = {Row.ALPHA: G.ALPHA, Row.BETA: G.BETA, Row.BANK: G.GY, Row.P: G.P, Row.Q: G.Q,
                 Row.R: G.R, Row.VT: G.VT}
#: The command rows and the rate rows of each surface, in actuator order.
_COMMAND_ROWS = (Row.ELEVATOR, Row.AILERON, Row.RUDDER)
_RATE_ROWS = (Row.ELEVATOR_RATE, Row.AILERON_RATE, Row.RUDDER_RATE)


class Con(IntEnum):
    """The stage constraint rows ``g_lo <= C xi + D u <= g_hi``."""

    ELEVATOR_RATE = 0  # lag (cmd - pos) within the actuator's rate limit
    AILERON_RATE = 1
    RUDDER_RATE = 2


#: Scales of the QP's variables (xi then u): deviations of about this size are O(1).
SX = np.array([50.0, 0.2, 0.1, 1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 500.0, 20.0, 0.2, 0.2, 0.2])
SU = np.array([0.5, 0.2, 0.2, 0.2])


def weights(o: NmpcOptions) -> np.ndarray:
    """(N+1, nr) residual weights per node, from the options (Bryson's rule, squared)."""
    w = np.zeros(len(Row))
    w[Row.ALPHA] = 1 / (o.alpha_deg * DEG)
    w[Row.BETA] = 1 / (o.beta_deg * DEG)
    w[Row.BANK] = 1 / (o.phi_deg * DEG)
    w[Row.P] = 1 / (o.p_dps * DEG)
    w[Row.Q] = 1 / (o.q_dps * DEG)
    w[Row.R] = 1 / (o.r_dps * DEG)
    w[Row.VT] = 1 / o.vt_fps
    for r in _COMMAND_ROWS:
        w[r] = 1 / (o.surface_deg * DEG)
    w[Row.THROTTLE] = 1 / o.throttle
    for i, r in enumerate(_RATE_ROWS):
        w[r] = 1 / (o.rate_dps * DEG / actuators.LAG_RAD_S[i])
    W = np.tile(np.square(w), (o.N + 1, 1))
    ns = len(STATE_ROWS)
    W[-1, :ns] *= o.terminal
    W[-1, ns:] = 0.0  # the last node has no input
    return W


def residual_rows() -> np.ndarray:
    """(nr, NZ) ``M``: each row's entries on [xi, u] (bank's g_z entry is set per step)."""
    M = np.zeros((len(Row), NZ))
    for row in STATE_ROWS:
        M[row, _STATE_COLUMN[row]] = 1.0
    for i, s in enumerate(actuators.SURFACES):
        M[_COMMAND_ROWS[i], N_XI + s] = 1.0
        M[_RATE_ROWS[i], N_XI + s] = 1.0
        M[_RATE_ROWS[i], N_G + i] = -1.0
    M[Row.THROTTLE, N_XI + U.THROTTLE] = 1.0
    return M


def constraint_rows() -> tuple[np.ndarray, np.ndarray]:
    """(ng, N_XI) ``C`` and (ng, N_U) ``D`` of the stage rows: ``lag (cmd - pos)`` of each
    surface."""
    C = np.zeros((len(Con), N_XI))
    D = np.zeros((len(Con), N_U))
    for i, s in enumerate(actuators.SURFACES):
        C[i, N_G + i] = -actuators.LAG_RAD_S[i]
        D[i, s] = actuators.LAG_RAD_S[i]
    return C, D


@dataclass
class Ocp:
    """The problem for fixed options: its horizon, cost and constraint rows, bounds per step.

    ``M`` is one array for the controller's life, its bank row rewritten in place each step
    (:meth:`cost`): the condensed QP keeps what it derives from M while M is the same array.
    """

    N: int
    dts: np.ndarray  # (N,) interval lengths, s
    W: np.ndarray  # (N+1, nr) residual weights per node
    M: np.ndarray = field(default_factory=residual_rows)  # (nr, NZ)
    C: np.ndarray = field(init=False)  # (ng, N_XI) stage rows on xi
    D: np.ndarray = field(init=False)  # (ng, N_U) and on u

    def __post_init__(self) -> None:
        self.C, self.D = constraint_rows()

    @classmethod
    def of(cls, o: NmpcOptions) -> Ocp:
        """The NMPC's problem for its options: N intervals of dt_s, Bryson's weights."""
        return cls(o.N, np.full(o.N, o.dt_s), weights(o))

    def cost(self, z: np.ndarray, pos: np.ndarray, throttle: float, phi_ref: float,
             vt_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """Weights per node and goals: the target (its state ``z``, surfaces ``pos``,
        ``throttle``), held over the horizon (the dissertation's ``R_ref``: no preview). Bank
        is linear in the state, blind to pitch (a pull-up changes g_z, not this), fading in
        the vertical where bank loses its meaning (and as happy upside down; the maneuvers
        here never ask for more than a 90 deg change of bank)."""
        self.M[Row.BANK, G.GY], self.M[Row.BANK, G.GZ] = np.cos(phi_ref), -np.sin(phi_ref)
        goal = np.zeros(len(Row))
        goal[Row.ALPHA], goal[Row.BETA], goal[Row.BANK] = z[G.ALPHA], z[G.BETA], 0.0
        goal[Row.P], goal[Row.Q], goal[Row.R], goal[Row.VT] = z[G.P], z[G.Q], z[G.R], vt_ref
        goal[list(_COMMAND_ROWS)] = pos
        goal[Row.THROTTLE] = throttle
        return self.W, np.broadcast_to(goal, (self.N + 1, goal.size))

    def bounds(self, limits: SurfaceLimits, lo_s: np.ndarray, hi_s: np.ndarray,
               pos0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``u_lo, u_hi, g_lo, g_hi``: the limits in force on the commands, the rates on the
        stage rows. A limit in force can jump away from where its surface is (a surface stuck
        elsewhere): the plant then moves it at its rate limit, the command clipped; the rate
        rows widen just enough (from ``pos0`` to within ``lo_s .. hi_s``) that the QP stays
        feasible rather than fail on it."""
        u_lo, u_hi = np.asarray(limits.lower, float), np.asarray(limits.upper, float)
        need = actuators.LAG_RAD_S * (np.clip(pos0, lo_s, hi_s) - pos0)
        g_lo = np.minimum(-actuators.RATE_RAD_S, need)
        g_hi = np.maximum(actuators.RATE_RAD_S, need)
        return u_lo, u_hi, g_lo, g_hi


@dataclass
class StepProblem:
    """One step's problem for a solver, on every leaf: the same call for every solver."""

    x0: np.ndarray  # (N_XI,) the estimate, the initial state
    xs: np.ndarray  # (L, N+1, N_XI) the warm start: the last plan on the new time grid
    us: np.ndarray  # (L, N, N_U)
    d: np.ndarray  # (L, N, nd) the disturbance per leaf and interval (estimate + scenario)
    M: np.ndarray  # (nr, NZ) residual rows
    W: np.ndarray  # (N+1, nr) residual weights
    goal: np.ndarray  # (N+1, nr)
    u_lo: np.ndarray  # (N_U,)
    u_hi: np.ndarray
    g_lo: np.ndarray  # (ng,) bounds of the stage rows C xi + D u
    g_hi: np.ndarray


@dataclass
class Solution:
    """What a solver found: the new plan of every leaf if ``solved`` (and every command
    finite), else its status says why; ``x_start``, ``u_start``: the plan its last iteration
    started from (the warm start after one real-time iteration), the controller's fallback."""

    xs: np.ndarray  # (L, N+1, N_XI)
    us: np.ndarray  # (L, N, N_U)
    status: str  # "ok" or the solver's failure
    iterations: int  # the solver's (-1: it reports none)
    cost: float
    sqp_iterations: int
    x_start: np.ndarray
    u_start: np.ndarray
    timing_s: dict[str, float]  # "linearise", "qp": its parts' wall-clock times

    @property
    def solved(self) -> bool:
        return self.status == "ok" and bool(np.all(np.isfinite(self.us)))


class OcpSolver(Protocol):
    """Solves one :class:`StepProblem` (:class:`controllers.rti.Rti` over the condensed DAQP
    or the sparse HPIPM QP, :class:`controllers.nlp.Nlp` by IPOPT)."""

    def solve(self, p: StepProblem) -> Solution: ...
