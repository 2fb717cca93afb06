"""JSBSim's F-16 (the viper definition, direct actuators) as the project's truth plant.

One ``FGFDMExec`` per plant, stepped at ``dt_s``. Every property the hot path touches is a cached
property node (about 3x cheaper than ``fdm['...']``). The command is written to the actuators'
inputs; limits in force clip it *before* the actuators (see :mod:`aircraft.f16_viper`).

State mapping (JSBSim property -> project state, :mod:`aircraft.states`):

* Vt: ``velocities/vt-fps`` (airspeed, relative to the air mass)
* alpha, beta: ``aero/alpha-rad``, ``aero/beta-rad`` (relative to the air mass)
* phi, theta: ``attitude/*-rad``; psi: ``attitude/psi-rad`` unwrapped step to step from the
  start of the run (JSBSim's is 0..2 pi), so a turn through north stays continuous
* p, q, r: ``velocities/[pqr]-rad_sec`` (body rates relative to the Earth frame)
* h: ``position/h-sl-ft``
* Pa, engine power in percent, on Stevens & Lewis's scale (0 idle, 50 military, 100 full
  afterburner): ``50 * n2norm**2 + 50 * augment``, where ``n2norm = (N2 - idle N2) /
  (max N2 - idle N2)`` and ``augment`` is the afterburner command (``throttle-pos-norm - 1``,
  0..1). JSBSim's dry thrust is ``T_idle + (T_mil - T_idle) * n2norm**2`` and its afterburner
  blends linearly towards max thrust, so Pa is the thrust fraction as Stevens & Lewis scale it;
  N2 is the engine's lagged (spooling) state, the afterburner is instantaneous in JSBSim.

north_ft, east_ft: ``position/from-start-neu-[ne]-ft`` (from where the run started).
Surfaces reported: the actuator outputs (``fcs/*-pos-rad``); for the throttle, the command
clipped to the limits in force (0..1; the engine's response is Pa).

Trim and reset: JSBSim's own full trim at (vt, h), wings level, gamma 0, heading north, gear
up, engine started, in calm air, then checked to be an equilibrium. ``reset`` re-trims (a few
ms) so every run starts from the same exact state; a steady wind is then entered by adding it
to the ground velocity (the motion relative to the air is the trim's), a 1-cos gust is written
to ``atmosphere/wind-*-fps`` every step, and JSBSim's MIL-F-8785C turbulence
(``atmosphere/turb-type`` 3) runs at the asked severity, its random engine seeded through
``simulation/randomseed`` (same seed, identical run).

Divergence (:class:`aircraft.plant.PlantDiverged`, naming time and value): a non-finite state,
h <= 0, alpha outside -20..60 deg or |beta| > 40 deg (the tables end at 45 and 30 deg; JSBSim
holds a table's end value beyond it), Vt outside 150..2000 ft/s.

The hot path (:meth:`JSBSimPlant.step`) writes the command and the limits only when they
changed and reads 21 properties through bound node getters into one array; write JSBSim's
command properties through ``step`` only (it caches what it wrote).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import jsbsim
import numpy as np

from aircraft.f16_viper import (
    ACTUATORS,
    DISTURBANCE_MOMENTS,
    THROTTLE_CMD,
    THROTTLE_MAX,
    THROTTLE_MIN,
    aircraft_xml_path,
    capturing,
    make_fdm,
)
from aircraft.f16_viper import stock_root as _stock_root
from aircraft.plant import (
    PlantDiverged,
    PlantInfo,
    PlantState,
    SurfaceLimits,
    Trim,
    TrimError,
    Wind,
)
from aircraft.states import DEG, N_U, N_X, U_MAX, U_MIN, S, U

#: Envelope checked every step. The aero tables span alpha -10..45 deg and beta -30..30 deg;
#: JSBSim holds a table's end value beyond it, so a little past the end is still physical
#: enough to recover from, far past it is not. Ground and NaN end a run too.
ALPHA_MIN = -20.0 * DEG
ALPHA_MAX = 60.0 * DEG
BETA_ABS_MAX = 40.0 * DEG
VT_MIN_FPS = 150.0
VT_MAX_FPS = 2000.0

#: Straight-and-level trim is offered for these conditions (outside: a ValueError); inside,
#: a condition the aircraft cannot hold raises TrimError.
TRIM_VT_RANGE_FPS = (150.0, 1500.0)
TRIM_H_RANGE_FT = (500.0, 50000.0)

#: An equilibrium must have translational accelerations under this (ft/s^2) and angular ones
#: under this (rad/s^2): 0.01 ft/s^2 is 0.03 % of g, 1e-3 rad/s^2 moves q by 0.06 deg/s per s.
TRIM_ACCEL_TOL = 0.05
TRIM_ANG_ACCEL_TOL = 1e-3

#: MIL-F-8785C wind at 20 ft for light / moderate / severe turbulence (15, 30, 45 kt), used by
#: JSBSim's milspec model below 2000 ft; above, the severity alone sets the intensity.
_W20_FPS = {0: 0.0, 1: 25.0, 2: 25.0, 3: 50.0, 4: 50.0, 5: 75.0, 6: 75.0, 7: 75.0}

_STATE_PROPS = (
    "velocities/vt-fps", "aero/alpha-rad", "aero/beta-rad",
    "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
    "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
    "position/h-sl-ft",
)
_ACCEL_PROPS = (
    "accelerations/udot-ft_sec2", "accelerations/vdot-ft_sec2", "accelerations/wdot-ft_sec2",
    "accelerations/pdot-rad_sec2", "accelerations/qdot-rad_sec2", "accelerations/rdot-rad_sec2",
)


def _engine_n2_range() -> tuple[float, float]:
    """Idle and max N2 (%) of the stock F100 engine file, for the Pa scale."""
    root = ET.parse(_stock_root() / "engine" / "F100-PW-229.xml").getroot()
    return float(root.findtext("idlen2")), float(root.findtext("maxn2"))


class JSBSimPlant:
    """The JSBSim F-16 truth plant (:class:`aircraft.plant.Plant`)."""

    name = "jsbsim"
    #: every state; alpha within the aerodynamic tables (JSBSim's F-16 data end at -10, 45 deg)
    info = PlantInfo("f16-6dof", tuple(S), alpha_range_deg=(-10.0, 45.0))

    def __init__(self, dt_s: float = 0.01) -> None:
        self.dt_s = float(dt_s)
        self.fdm = make_fdm(self.dt_s)
        pm = self.fdm.get_property_manager()

        def node(path: str) -> jsbsim.FGPropertyNode:
            n = pm.get_node(path, False)
            if n is None:
                raise RuntimeError(f"JSBSim property {path!r} missing from the viper F-16")
            return n

        self._node = node
        self._x_nodes = [node(p) for p in _STATE_PROPS]
        self._n2 = node("propulsion/engine/n2")
        self._tpos = node("fcs/throttle-pos-norm")
        self._north = node("position/from-start-neu-n-ft")
        self._east = node("position/from-start-neu-e-ft")
        self._time = node("simulation/sim-time-sec")
        self._accel_nodes = [node(p) for p in _ACCEL_PROPS]
        # Command inputs and limit properties in the project's input order.
        self._cmd_nodes = [None] * N_U
        self._lo_nodes = [None] * N_U
        self._hi_nodes = [None] * N_U
        self._pos_nodes = [None] * N_U
        self._cmd_nodes[U.THROTTLE] = node(THROTTLE_CMD)
        self._lo_nodes[U.THROTTLE] = node(THROTTLE_MIN)
        self._hi_nodes[U.THROTTLE] = node(THROTTLE_MAX)
        self._pos_nodes[U.THROTTLE] = node("fcs/viper/throttle-demand-norm")
        self._trim_nodes = []
        for a in ACTUATORS:
            self._cmd_nodes[a.index] = node(a.cmd_prop)
            self._lo_nodes[a.index] = node(a.min_prop)
            self._hi_nodes[a.index] = node(a.max_prop)
            self._pos_nodes[a.index] = node(a.output)
            self._trim_nodes.append(node(a.trim_input))
        self._wind_nodes = [node(f"atmosphere/wind-{d}-fps") for d in ("north", "east", "down")]
        self._total_wind_nodes = [
            node(f"atmosphere/total-wind-{d}-fps") for d in ("north", "east", "down")
        ]
        idle, mx = _engine_n2_range()
        self._n2_idle, self._n2_span = idle, mx - idle
        self._wind = Wind()
        self._gusty = False
        self._t0 = 0.0
        self._psi_prev = 0.0
        self._cmd_set = [n.set_double_value for n in self._cmd_nodes]
        self._lim_set = ([n.set_double_value for n in self._lo_nodes]
                         + [n.set_double_value for n in self._hi_nodes])
        self._u_last: list[float] = []
        self._lim_last: list[float] = []
        # Everything _read needs, in this order: 0-9 the first 10 states, 10 N2 (replaced by
        # Pa), 11-14 the surface positions (throttle: clipped command 0..1), 15 north, 16 east,
        # 17 time, 18-20 total wind NED.
        self._read_getters = (
            [n.get_double_value for n in self._x_nodes]
            + [self._n2.get_double_value]
            + [n.get_double_value for n in self._pos_nodes]
            + [self._north.get_double_value, self._east.get_double_value,
               self._time.get_double_value]
            + [n.get_double_value for n in self._total_wind_nodes]
        )

    # ------------------------------------------------------------------ properties

    def __getitem__(self, prop: str) -> float:
        """Any JSBSim property (slow path; for tests and diagnostics, not the loop)."""
        return self.fdm[prop]

    def pa_percent(self) -> float:
        """Engine power Pa (%), see the module docstring."""
        n = (self._n2.get_double_value() - self._n2_idle) / self._n2_span
        n = min(max(n, 0.0), 1.0)
        aug = min(max(self._tpos.get_double_value() - 1.0, 0.0), 1.0)
        return 50.0 * n * n + 50.0 * aug

    def state(self) -> np.ndarray:
        """The 11-state vector now (project ordering; psi wrapped to -pi .. pi)."""
        v = [n.get_double_value() for n in self._x_nodes]
        v[5] = (v[5] + math.pi) % (2 * math.pi) - math.pi
        v.append(self.pa_percent())
        return np.array(v)

    def surfaces(self) -> np.ndarray:
        """Actual actuator positions (throttle: the clipped throttle command, 0..1)."""
        return np.array([n.get_double_value() for n in self._pos_nodes])

    def accelerations(self) -> np.ndarray:
        """Body accelerations [udot, vdot, wdot ft/s^2, pdot, qdot, rdot rad/s^2]."""
        return np.array([n.get_double_value() for n in self._accel_nodes])

    # ------------------------------------------------------------------ trim

    def _initial_conditions(self, vt_fps: float, h_ft: float) -> None:
        """Wings level, gamma 0, heading north, gear up, engine running, at (vt, h), calm air."""
        fdm = self.fdm
        self._u_last = []  # the command properties are written directly below
        fdm.reset_to_initial_conditions(0)
        fdm["atmosphere/turb-type"] = 0
        fdm["ic/vw-mag-fps"] = 0.0
        for n in self._wind_nodes:
            n.set_double_value(0.0)
        fdm["ic/h-sl-ft"] = h_ft
        fdm["ic/vt-fps"] = vt_fps
        fdm["ic/gamma-deg"] = 0.0
        fdm["ic/beta-rad"] = 0.0
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/psi-true-rad"] = 0.0
        fdm["ic/p-rad_sec"] = 0.0
        fdm["ic/q-rad_sec"] = 0.0
        fdm["ic/r-rad_sec"] = 0.0
        fdm["ic/lat-geod-deg"] = 0.0
        fdm["ic/long-gc-deg"] = 0.0
        # Gear up: the stock gear in the air adds about 1500 lbf of drag.
        fdm["gear/gear-cmd-norm"] = 0.0
        fdm["gear/gear-pos-norm"] = 0.0
        for n in self._cmd_nodes[1:]:
            n.set_double_value(0.0)
        for n in self._trim_nodes:
            n.set_double_value(0.0)
        self._set_limits(SurfaceLimits())
        fdm.run_ic()
        # Not running after run_ic unless started; a trim would then "succeed" with no thrust.
        fdm["propulsion/set-running"] = -1

    def trim(self, vt_fps: float, h_ft: float) -> Trim:
        """Straight and level trim at airspeed ``vt_fps`` (ft/s), altitude ``h_ft`` (ft).

        JSBSim's own full trim (throttle, alpha, pitch trim, and roll/yaw for symmetry), then a
        check that the result is an equilibrium with the engine running and the surfaces inside
        their limits. Raises :class:`TrimError` naming the condition if any of that fails.
        """
        self._check_condition(vt_fps, h_ft)
        where = f"vt = {vt_fps:g} ft/s, h = {h_ft:g} ft"
        self._initial_conditions(vt_fps, h_ft)
        with capturing() as log:
            try:
                self.fdm.do_trim(1)
                failed = None
            except RuntimeError as e:  # jsbsim.TrimFailureError is one
                failed = e
        if failed is not None:
            said = "; ".join(log.recent)
            raise TrimError(f"JSBSim trim did not converge at {where}: {failed}"
                            + (f" ({said})" if said else "")) from None
        self._fold_trim_into_commands()
        x, u = self.state(), self._commands()
        acc = self.accelerations()
        problems = []
        if np.max(np.abs(acc[:3])) > TRIM_ACCEL_TOL:
            problems.append(f"body accelerations {np.round(acc[:3], 4)} ft/s^2 not ~0")
        if np.max(np.abs(acc[3:])) > TRIM_ANG_ACCEL_TOL:
            problems.append(f"angular accelerations {np.round(acc[3:], 5)} rad/s^2 not ~0")
        if self["propulsion/engine/thrust-lbs"] <= 0.0:
            problems.append("engine gives no thrust")
        if np.any(u < U_MIN - 1e-9) or np.any(u > U_MAX + 1e-9):
            problems.append(f"trim command {np.round(u, 4)} outside {U_MIN} .. {U_MAX}")
        if abs(x[S.VT] - vt_fps) > 0.5 or abs(x[S.H] - h_ft) > 1.0:
            problems.append(f"ended at vt = {x[S.VT]:.2f} ft/s, h = {x[S.H]:.1f} ft")
        if not ALPHA_MIN < x[S.ALPHA] < 45.0 * DEG:
            problems.append(f"alpha = {x[S.ALPHA] / DEG:.2f} deg beyond the tables' 45 deg")
        if problems:
            raise TrimError(f"JSBSim trim at {where} is not an equilibrium: "
                            + "; ".join(problems))
        info = {
            "alpha_deg": x[S.ALPHA] / DEG,
            "elevator_deg": u[U.ELEVATOR] / DEG,
            "throttle": u[U.THROTTLE],
            "thrust_lbf": self["propulsion/engine/thrust-lbs"],
            "n2_pct": self._n2.get_double_value(),
            "weight_lbf": self["inertia/weight-lbs"],
            "mach": self["velocities/mach"],
            "qbar_psf": self["aero/qbar-psf"],
            "max_accel_residual": float(np.max(np.abs(acc))),
        }
        return Trim(vt_fps=float(vt_fps), h_ft=float(h_ft), x=x, u=u, info=info)

    @staticmethod
    def _check_condition(vt_fps: float, h_ft: float) -> None:
        lo, hi = TRIM_VT_RANGE_FPS
        if not (math.isfinite(vt_fps) and lo <= vt_fps <= hi):
            raise ValueError(f"trim airspeed vt = {vt_fps} ft/s; allowed: {lo:g} .. {hi:g} ft/s")
        lo, hi = TRIM_H_RANGE_FT
        if not (math.isfinite(h_ft) and lo <= h_ft <= hi):
            raise ValueError(f"trim altitude h = {h_ft} ft; allowed: {lo:g} .. {hi:g} ft")

    def _fold_trim_into_commands(self) -> None:
        """Move the trim routine's normalised controls into the rad commands, zero them.

        The demand (command + trim) is unchanged, so the aircraft does not notice; afterwards
        the project's command is the absolute surface position, as :mod:`aircraft.states` says.
        """
        for a, tnode in zip(ACTUATORS, self._trim_nodes, strict=True):
            cmd = self._cmd_nodes[a.index]
            cmd.set_double_value(cmd.get_double_value()
                                 + a.trim_scale_rad * tnode.get_double_value())
            tnode.set_double_value(0.0)

    def _commands(self) -> np.ndarray:
        return np.array([n.get_double_value() for n in self._cmd_nodes])

    # ------------------------------------------------------------------ run

    def _set_limits(self, limits: SurfaceLimits) -> None:
        self._lim_last = []
        lo, hi = limits.lower, limits.upper
        for i in range(N_U):
            self._lo_nodes[i].set_double_value(lo[i])
            self._hi_nodes[i].set_double_value(hi[i])

    def reset(self, trim: Trim, wind: Wind, seed: int,
              moment_lbsft: tuple[float, float, float] = (0.0, 0.0, 0.0),
              x_offset: np.ndarray | None = None) -> PlantState:
        """Start at t = 0 from ``trim`` (re-trimmed here), in ``wind``, randomness seeded.

        ``moment_lbsft``: a constant body-axis moment (roll, pitch, yaw; lbf ft) the plant
        applies from t = 0 on top of its own (:data:`aircraft.f16_viper.DISTURBANCE_MOMENTS`),
        an unmodelled disturbance for offset-free control; the trim is flown without it.
        ``x_offset``: (N_X,) added to the trim state at t = 0 (Vt, alpha, beta, phi, theta, p, q,
        r; the rest must be 0): a start away from equilibrium (the Lyapunov check, 5.8); calm
        air only.

        JSBSim is re-trimmed at the trim's (vt, h) in the steady wind (trim is a few ms), so the
        start is an equilibrium relative to the air mass; a ``trim`` that JSBSim's does not
        reproduce (one from another plant) is refused rather than flown from a jolt.
        """
        if not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed = {seed!r}; allowed: an integer >= 0")
        if wind.turbulence_severity not in _W20_FPS:
            raise ValueError(f"turbulence severity {wind.turbulence_severity}; allowed: 0 .. 7")
        self._check_condition(trim.vt_fps, trim.h_ft)
        moment = [float(m) for m in moment_lbsft]
        if len(moment) != 3 or not all(math.isfinite(m) for m in moment):
            raise ValueError(f"moment disturbance {moment_lbsft!r}; allowed: three finite "
                             "numbers (roll, pitch, yaw), lbf ft")
        fdm = self.fdm
        for dm in DISTURBANCE_MOMENTS:  # the trim is flown without the disturbance
            fdm[dm.prop] = 0.0
        fresh = self.trim(trim.vt_fps, trim.h_ft)
        dx = np.abs(fresh.x - trim.x)
        dx[S.PSI] = abs((fresh.x[S.PSI] - trim.x[S.PSI] + np.pi) % (2 * np.pi) - np.pi)
        tol = np.array([0.5, 0.2 * DEG, 0.2 * DEG, 0.2 * DEG, 0.2 * DEG, 1.0 * DEG,
                        1e-3, 1e-3, 1e-3, 2.0, 1.0])
        if np.any(dx > tol):
            bad = [f"{s.name.lower()}: {trim.x[s]:.5g} vs {fresh.x[s]:.5g}" for s in S
                   if dx[s] > tol[s]]
            raise ValueError(
                "reset: this trim is not JSBSim's equilibrium at "
                f"vt = {trim.vt_fps:g} ft/s, h = {trim.h_ft:g} ft ({'; '.join(bad)}); "
                "use JSBSimPlant.trim() for the JSBSim plant"
            )
        w0 = wind.ned_at(0.0)
        if any(w0):
            self._enter_wind(w0)
        if x_offset is not None and np.any(x_offset):
            self._perturb(np.asarray(x_offset, float), wind)
        # JSBSim's random engine (turbulence) is seeded through this property; turbulence
        # starts only now, after the trim.
        fdm["simulation/randomseed"] = int(seed)
        if wind.turbulence_severity:
            fdm["atmosphere/turb-type"] = 3  # milspec (Dryden form)
            fdm["atmosphere/turbulence/milspec/severity"] = wind.turbulence_severity
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = (
                _W20_FPS[wind.turbulence_severity])
        self._wind = wind
        self._gusty = wind.gust_duration_s > 0 and any(wind.gust_ned_fps)
        for dm, m in zip(DISTURBANCE_MOMENTS, moment, strict=True):
            fdm[dm.prop] = m
        # One real step at the trim command before t = 0: on the first step after run_ic
        # JSBSim's turbine sets N2 straight to whatever throttle is commanded (measured: a
        # 0.45 command jumped thrust 2190 -> 8730 lbf in 0.01 s); after one step it spools.
        # The trim is an equilibrium, so the state after this step is still the trim's.
        fdm.run()
        self._t0 = self._time.get_double_value()
        self._psi_prev = 0.0
        self._u_last, self._lim_last = [], []  # trim wrote the properties directly
        return self._read()

    def _perturb(self, dx: np.ndarray, wind: Wind) -> None:
        """Start from the trim plus ``dx`` (through JSBSim's initial conditions: attitude
        first, then body velocities, as aircraft.linearize does, so alpha, beta and Vt come
        out as asked)."""
        if dx.shape != (N_X,) or not np.all(np.isfinite(dx)):
            raise ValueError(f"initial offset {dx!r}; allowed: {N_X} finite numbers")
        fixed = [S.PSI, S.H, S.PA]
        if np.any(dx[fixed]):
            raise ValueError("initial offset: psi, h and Pa cannot be offset; allowed: vt, "
                             "alpha, beta, phi, theta, p, q, r")
        if not wind.calm:
            raise ValueError("an initial offset needs calm air (no wind, gust or turbulence)")
        fdm = self.fdm
        x = self.state() + dx
        fdm["ic/h-sl-ft"] = x[S.H]
        fdm["ic/phi-rad"] = x[S.PHI]
        fdm["ic/theta-rad"] = x[S.THETA]
        fdm["ic/psi-true-rad"] = fdm["attitude/psi-rad"]
        ca_, cb = math.cos(x[S.ALPHA]), math.cos(x[S.BETA])
        fdm["ic/u-fps"] = x[S.VT] * ca_ * cb
        fdm["ic/v-fps"] = x[S.VT] * math.sin(x[S.BETA])
        fdm["ic/w-fps"] = x[S.VT] * math.sin(x[S.ALPHA]) * cb
        fdm["ic/p-rad_sec"] = x[S.P]
        fdm["ic/q-rad_sec"] = x[S.Q]
        fdm["ic/r-rad_sec"] = x[S.R]
        fdm.run_ic()

    def _enter_wind(self, wind_ned_fps: np.ndarray) -> None:
        """Put the trimmed aircraft into a steady wind, keeping its motion relative to the air.

        The trim is done in calm air; here the ground velocity becomes air velocity + wind and
        the atmosphere's wind is set, so alpha, beta and Vt are the trim's. (JSBSim's own IC
        wind, ``ic/vw-*``, is not used: in 1.3.3 it enters the initial ground velocity with the
        opposite sign to the atmosphere's wind, so vt came out 60 ft/s off in a 30 ft/s wind.)
        """
        fdm = self.fdm
        v_ned = [fdm[f"velocities/v-{d}-fps"] for d in ("north", "east", "down")]
        keep = {k: fdm[k] for k in (
            "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad",
            "velocities/p-rad_sec", "velocities/q-rad_sec", "velocities/r-rad_sec",
            "position/h-sl-ft", "position/lat-geod-deg", "position/long-gc-deg")}
        fdm["ic/vw-mag-fps"] = 0.0
        fdm["ic/lat-geod-deg"] = keep["position/lat-geod-deg"]
        fdm["ic/long-gc-deg"] = keep["position/long-gc-deg"]
        fdm["ic/h-sl-ft"] = keep["position/h-sl-ft"]
        fdm["ic/phi-rad"] = keep["attitude/phi-rad"]
        fdm["ic/theta-rad"] = keep["attitude/theta-rad"]
        fdm["ic/psi-true-rad"] = keep["attitude/psi-rad"]
        for d, v, w in zip(("vn", "ve", "vd"), v_ned, wind_ned_fps, strict=True):
            fdm[f"ic/{d}-fps"] = v + float(w)
        fdm["ic/p-rad_sec"] = keep["velocities/p-rad_sec"]
        fdm["ic/q-rad_sec"] = keep["velocities/q-rad_sec"]
        fdm["ic/r-rad_sec"] = keep["velocities/r-rad_sec"]
        fdm.run_ic()
        for n, w in zip(self._wind_nodes, wind_ned_fps, strict=True):
            n.set_double_value(float(w))
        # One pass of the models without advancing time, so alpha, beta and Vt read now are
        # relative to the air mass (the actuators and engine sit at their trim, unchanged).
        fdm.suspend_integration()
        fdm.run()
        fdm.resume_integration()

    def step(self, u_cmd: np.ndarray, limits: SurfaceLimits) -> PlantState:
        """Hold ``u_cmd`` (clipped to ``limits`` before the actuators) for one ``dt_s``."""
        # Hot path. Properties are written only when their value changed (the command changes
        # once per control period, the limits only under a fault): a list compare is cheaper
        # than the writes.
        u = u_cmd.tolist()
        if u != self._u_last:
            if not math.isfinite(u[0] + u[1] + u[2] + u[3]):
                raise ValueError(f"command {u} is not finite")
            for n, v in zip(self._cmd_set, u, strict=True):
                n(v)
            self._u_last = u
        lim = limits.lower.tolist() + limits.upper.tolist()
        if lim != self._lim_last:
            for n, v in zip(self._lim_set, lim, strict=True):
                n(v)
            self._lim_last = lim
        if self._gusty:
            t_next = self._time.get_double_value() - self._t0 + self.dt_s
            for n, w in zip(self._wind_nodes, self._wind.ned_at(t_next), strict=True):
                n.set_double_value(float(w))
        self.fdm.run()
        return self._read()

    def _read(self) -> PlantState:
        # Hot path: bound getters, one list, one array; views split it (no copies).
        v = [g() for g in self._read_getters]
        # Heading unwrapped step to step (JSBSim gives 0..2 pi), so a turn through north is
        # continuous and a 180 deg reversal reads as 180 deg.
        psi = self._psi_prev + (v[5] - self._psi_prev + math.pi) % (2 * math.pi) - math.pi
        v[5] = self._psi_prev = psi
        vt, alpha, beta, h = v[0], v[1], v[2], v[9]
        if not (math.isfinite(sum(v)) and h > 0.0 and ALPHA_MIN < alpha < ALPHA_MAX
                and abs(beta) < BETA_ABS_MAX and VT_MIN_FPS < vt < VT_MAX_FPS):
            self._diverged(v[17] - self._t0, v[:10])
        # Pa from N2 (v[10]) and the throttle (v[11], 0..1; x2 is JSBSim's throttle-pos-norm).
        n = min(max((v[10] - self._n2_idle) / self._n2_span, 0.0), 1.0)
        aug = min(max(2.0 * v[11] - 1.0, 0.0), 1.0)
        v[10] = 50.0 * n * n + 50.0 * aug
        a = np.array(v)
        return PlantState(v[17] - self._t0, a[:11], a[11:15], v[15], v[16], a[18:21])

    @staticmethod
    def _diverged(t: float, v: list[float]) -> None:
        vt, alpha, beta, h = v[0], v[1], v[2], v[9]
        if not math.isfinite(sum(v)):
            bad = [f"{s.name.lower()} = {x}" for s, x in zip(S, v, strict=False)
                   if not math.isfinite(x)]
            raise PlantDiverged(f"t = {t:.3f} s: JSBSim state is not finite ({', '.join(bad)})")
        if h <= 0.0:
            raise PlantDiverged(f"t = {t:.3f} s: hit the ground (h = {h:.1f} ft)")
        if not ALPHA_MIN < alpha < ALPHA_MAX:
            raise PlantDiverged(
                f"t = {t:.3f} s: alpha = {alpha / DEG:.1f} deg outside "
                f"{ALPHA_MIN / DEG:.0f} .. {ALPHA_MAX / DEG:.0f} deg (aero tables end at 45)")
        if abs(beta) >= BETA_ABS_MAX:
            raise PlantDiverged(f"t = {t:.3f} s: beta = {beta / DEG:.1f} deg beyond "
                                f"+-{BETA_ABS_MAX / DEG:.0f} deg (aero tables end at 30)")
        raise PlantDiverged(f"t = {t:.3f} s: vt = {vt:.1f} ft/s outside "
                            f"{VT_MIN_FPS:g} .. {VT_MAX_FPS:g} ft/s")


def make_plant(dt_s: float = 0.01) -> JSBSimPlant:
    """The JSBSim F-16 at plant step ``dt_s`` (the registry builds the class itself)."""
    return JSBSimPlant(dt_s)


__all__ = ["JSBSimPlant", "aircraft_xml_path", "make_fdm", "make_plant"]
