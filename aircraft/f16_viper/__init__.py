"""The project's F-16 for JSBSim: the stock ``f16.xml`` with direct actuators.

The aerodynamics, mass, engine and ground reactions are the stock model shipped in the jsbsim
wheel (``jsbsim.get_default_root_dir()/aircraft/f16/f16.xml``), read as it is at load time; this
module only swaps its ``<flight_control>`` section (a fly-by-wire with rate, g and alpha loops)
for direct actuators and drops the two ground-handling systems (pushback, arresting hook). The
result is written into a generated aircraft folder (:func:`aircraft_dir`), never committed, and
regenerated whenever the stock file or the actuator numbers change.

Control path of each surface, per step, all in radians::

    command (fcs/viper/<s>-cmd-rad) + trim (JSBSim's trim controls, scaled to rad)
      -> clip to the limits in force (fcs/viper/<s>-min-rad .. -max-rad, faults move these)
      -> JSBSim actuator: first-order lag, then rate limit, then clip to the hard stop
      -> fcs/<s>-pos-rad, the property the aero tables read

The fault limits act on the *command*, so a moving limit is followed at the actuator's rate.

Actuators (Stevens & Lewis, *Aircraft Control and Simulation*, F-16 model, from NASA TP-1538;
the dissertation's Table 5.2 for the travel):

* elevator: lag 20.2 rad/s, 60 deg/s, +-25 deg
* aileron:  lag 20.2 rad/s, 80 deg/s, +-21.5 deg
* rudder:   lag 20.2 rad/s, 120 deg/s, +-30 deg
* throttle: no actuator (the engine's own spool is the lag), 0..1

The aileron and rudder rates are the Stevens & Lewis values for the same servo family; the stock
JSBSim FCS moves them faster (kinematic 0.3 s and 0.4 s end to end, about 140 and 150 deg/s),
but that number belongs to its fly-by-wire, not to the dissertation's model.

Note JSBSim's actuator applies the rate limit to the lag's *output* (lag, then rate limit in
series), not to the lag's state derivative as Stevens & Lewis write it; small commands see the
pure 20.2 rad/s lag, large steps a 60 deg/s ramp that then joins the lag curve.

Decisions that change the stock model, and why:

* Flaperons: the stock FCS feeds the aileron into ``fcs/flaperon-mix-rad`` as
  ``-2 * 1.4324 * aileron`` (its left and right flaperon sum cancels the trailing-edge flap and
  doubles the aileron), so a roll command changed lift and drag symmetrically with a sign that
  depended on the roll direction. Here the aileron is a pure roll surface (``fcs/aileron-pos-rad``
  into the roll/yaw/side tables, as in Stevens & Lewis) and ``fcs/flaperon-mix-rad`` is 0.
* Leading-edge flaps: the stock FCS steps ``fcs/lef-pos-rad`` from 0 to 15 and 25 deg as alpha
  crosses 5 and 15 deg (a switch, i.e. a jump in lift, drag and Cmq). The dissertation's model
  (Stevens & Lewis) has no leading-edge flap, and a jump in the aerodynamics breaks
  linearisation and NMPC, so it is held at 0 here (a property, ``fcs/lef-pos-rad``).
* Speed brake held at 0; landing gear: no FCS channel, the plant sets ``gear/gear-pos-norm``.
* Throttle: ``fcs/throttle-cmd-norm`` (0..1, JSBSim's trim writes it) clipped to the limits in
  force, times 2 into ``fcs/throttle-pos-norm`` (0..2, above 1 is afterburner) as stock.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import logging
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import jsbsim
import numpy as np

from aircraft.states import U_MAX, U_MIN, U

DEG = np.pi / 180.0

#: Name JSBSim loads the aircraft by (the generated folder and file are named after it).
MODEL_NAME = "f16_viper"


@dataclass(frozen=True)
class Actuator:
    """One surface's actuator and where it plugs into JSBSim; angles in rad, rates in rad/s."""

    surface: str  # "elevator", "aileron", "rudder"
    index: int  # position in the project input vector
    output: str  # property the aero tables read
    trim_input: str  # JSBSim's normalised trim/command property its trim routine drives
    trim_scale_rad: float  # rad per unit of ``trim_input``
    limit_rad: float  # hard stop, symmetric
    rate_rad_s: float
    lag_rad_s: float

    @property
    def cmd_prop(self) -> str:
        return f"fcs/viper/{self.surface}-cmd-rad"

    @property
    def min_prop(self) -> str:
        return f"fcs/viper/{self.surface}-min-rad"

    @property
    def max_prop(self) -> str:
        return f"fcs/viper/{self.surface}-max-rad"

    @property
    def demand_prop(self) -> str:
        return f"fcs/viper/{self.surface}-demand-rad"


ACTUATORS: tuple[Actuator, ...] = (
    # Pitch trim is what JSBSim's longitudinal trim moves (qdot axis); the stock model scales the
    # normalised pitch command to +-0.436 rad, so does this one.
    Actuator("elevator", U.ELEVATOR, "fcs/elevator-pos-rad", "fcs/pitch-trim-cmd-norm",
             0.436332, float(U_MAX[U.ELEVATOR]), 60.0 * DEG, 20.2),
    # Full trim drives fcs/aileron-cmd-norm and fcs/rudder-cmd-norm (pdot, rdot axes).
    Actuator("aileron", U.AILERON, "fcs/aileron-pos-rad", "fcs/aileron-cmd-norm",
             0.375246, float(U_MAX[U.AILERON]), 80.0 * DEG, 20.2),
    Actuator("rudder", U.RUDDER, "fcs/rudder-pos-rad", "fcs/rudder-cmd-norm",
             0.523599, float(U_MAX[U.RUDDER]), 120.0 * DEG, 20.2),
)

@dataclass(frozen=True)
class DisturbanceMoment:
    """A body-axis moment the truth plant can apply (off: 0), for testing offset-free control:
    an unmodelled moment no controller's model has. JSBSim adds it to the aerodynamic and
    propulsive moments (``<external_reactions>``, about the CG)."""

    name: str
    axis: tuple[int, int, int]

    @property
    def prop(self) -> str:
        return f"external_reactions/{self.name}/magnitude-lbsft"


#: roll (L), pitch (M), yaw (N) disturbance moments, lbf ft, JSBSim's body axes.
DISTURBANCE_MOMENTS = (DisturbanceMoment("viper-disturbance-roll", (1, 0, 0)),
                       DisturbanceMoment("viper-disturbance-pitch", (0, 1, 0)),
                       DisturbanceMoment("viper-disturbance-yaw", (0, 0, 1)))

THROTTLE_CMD = "fcs/throttle-cmd-norm"
THROTTLE_MIN = "fcs/viper/throttle-min-norm"
THROTTLE_MAX = "fcs/viper/throttle-max-norm"


def _fcs_xml() -> str:
    """The replacement ``<flight_control>`` section, generated from :data:`ACTUATORS`."""
    chans = []
    decl = []
    for a in ACTUATORS:
        lo, hi = -a.limit_rad, a.limit_rad
        decl += [
            f'  <property value="0.0">{a.cmd_prop}</property>',
            f'  <property value="{lo:.9f}">{a.min_prop}</property>',
            f'  <property value="{hi:.9f}">{a.max_prop}</property>',
        ]
        chans.append(f"""
  <channel name="{a.surface}">
   <pure_gain name="fcs/viper/{a.surface}-trim-rad">
    <input>{a.trim_input}</input>
    <gain>{a.trim_scale_rad}</gain>
   </pure_gain>
   <!-- command + trim, clipped to the limits in force BEFORE the actuator -->
   <summer name="{a.demand_prop}">
    <input>{a.cmd_prop}</input>
    <input>fcs/viper/{a.surface}-trim-rad</input>
    <clipto>
     <min>{a.min_prop}</min>
     <max>{a.max_prop}</max>
    </clipto>
   </summer>
   <actuator name="fcs/viper/{a.surface}-actuator">
    <input>{a.demand_prop}</input>
    <lag>{a.lag_rad_s}</lag>
    <rate_limit>{a.rate_rad_s:.9f}</rate_limit>
    <clipto>
     <min>{lo:.9f}</min>
     <max>{hi:.9f}</max>
    </clipto>
    <output>{a.output}</output>
   </actuator>
  </channel>""")
    tlo, thi = float(U_MIN[U.THROTTLE]), float(U_MAX[U.THROTTLE])
    return f"""<flight_control name="viper direct actuators">
  <!-- Generated by aircraft/f16_viper/__init__.py: edit there, not here. -->
{chr(10).join(decl)}
  <property value="{tlo}">{THROTTLE_MIN}</property>
  <property value="{thi}">{THROTTLE_MAX}</property>
  <property value="0.0">fcs/lef-pos-rad</property>
  <property value="0.0">fcs/flaperon-mix-rad</property>
{"".join(chans)}
  <channel name="throttle">
   <summer name="fcs/viper/throttle-demand-norm">
    <input>{THROTTLE_CMD}</input>
    <clipto>
     <min>{THROTTLE_MIN}</min>
     <max>{THROTTLE_MAX}</max>
    </clipto>
   </summer>
   <pure_gain name="fcs/viper/throttle-pos">
    <input>fcs/viper/throttle-demand-norm</input>
    <gain>2</gain>
    <output>fcs/throttle-pos-norm</output>
   </pure_gain>
  </channel>
 </flight_control>
"""


_LEVELS = {
    jsbsim.LogLevel.BULK: logging.DEBUG, jsbsim.LogLevel.DEBUG: logging.DEBUG,
    jsbsim.LogLevel.INFO: logging.INFO, jsbsim.LogLevel.WARN: logging.WARNING,
    jsbsim.LogLevel.ERROR: logging.ERROR, jsbsim.LogLevel.FATAL: logging.CRITICAL,
    jsbsim.LogLevel.STDOUT: logging.INFO,
}


class JSBSimLog(jsbsim.FGLogger):
    """Routes JSBSim's messages to Python's ``logging`` (logger ``"jsbsim"``), off stdout.

    JSBSim's default backend prints to stdout (its banner at every ``FGFDMExec``, trim
    complaints), which would corrupt ``viper trim --json`` and the like. While
    :func:`capturing` is active, records are only kept (a trim failure quotes them in its
    error) instead of being logged.
    """

    def __init__(self) -> None:
        super().__init__()
        self.log = logging.getLogger("jsbsim")
        self.recent: collections.deque[str] = collections.deque(maxlen=20)
        self.capture = False
        self._level = jsbsim.LogLevel.INFO
        self._parts: list[str] = []

    def set_level(self, level: jsbsim.LogLevel) -> None:
        self._level, self._parts = level, []

    def file_location(self, filename: str, line: int) -> None:
        self._parts.append(f"{filename}:{line}: ")

    def message(self, message: str) -> None:
        self._parts.append(message)

    def format(self, format: jsbsim.LogFormat) -> None:
        pass

    def flush(self) -> None:
        text = " ".join("".join(self._parts).split())
        self._parts = []
        if not text:
            return
        self.recent.append(text)
        if not self.capture:
            self.log.log(_LEVELS.get(self._level, logging.INFO), text)


_LOG: JSBSimLog | None = None


def jsbsim_log() -> JSBSimLog:
    """The JSBSim log backend, installed for this thread on first use."""
    global _LOG
    if _LOG is None:
        _LOG = JSBSimLog()
    if jsbsim.get_logger() is not _LOG:
        jsbsim.set_logger(_LOG)
    return _LOG


@contextlib.contextmanager
def capturing():
    """Keep JSBSim's messages (in ``jsbsim_log().recent``) instead of logging them."""
    lg = jsbsim_log()
    lg.recent.clear()
    lg.capture = True
    try:
        yield lg
    finally:
        lg.capture = False


def stock_root() -> Path:
    """JSBSim's own data folder (aircraft/, engine/, systems/) from the installed wheel."""
    return Path(jsbsim.get_default_root_dir())


def stock_xml_path() -> Path:
    return stock_root() / "aircraft" / "f16" / "f16.xml"


def build_xml() -> str:
    """The viper aircraft definition: the stock f16.xml with the flight control swapped."""
    ET.register_namespace("xsi", "http://www.w3.org/2001/XMLSchema-instance")
    tree = ET.parse(stock_xml_path())
    root = tree.getroot()
    old = root.find("flight_control")
    if old is None:
        raise RuntimeError(f"{stock_xml_path()} has no <flight_control> section to replace")
    idx = list(root).index(old)
    root.remove(old)
    root.insert(idx, ET.fromstring(_fcs_xml()))
    # Pushback and the arresting hook are ground handling; they only cost time in flight.
    for sysel in root.findall("system"):
        root.remove(sysel)
    ext = root.find("external_reactions")
    if ext is None:
        ext = ET.SubElement(root, "external_reactions")
    for m in DISTURBANCE_MOMENTS:
        ext.append(ET.fromstring(
            f'<moment name="{m.name}" frame="BODY"><direction><x>{m.axis[0]}</x>'
            f"<y>{m.axis[1]}</y><z>{m.axis[2]}</z></direction></moment>"))
    root.set("name", "General Dynamics F-16A, viper direct actuators")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode")


def _cache_candidates() -> list[Path]:
    here = Path(__file__).parent / "_generated"
    tmp = Path(tempfile.gettempdir()) / f"viper-aircraft-{os.getuid()}"
    return [here, tmp]


_AIRCRAFT_DIR: Path | None = None


def aircraft_dir() -> Path:
    """Folder to hand JSBSim as its aircraft path (it holds ``f16_viper/f16_viper.xml``).

    Written on first use in this process: under the package (``_generated/``, git-ignored) or,
    if that is read-only, in the temp folder. The file is replaced atomically and only when its
    content changes, so concurrent processes never read a half-written file.
    """
    global _AIRCRAFT_DIR
    if _AIRCRAFT_DIR is not None:
        return _AIRCRAFT_DIR
    text = build_xml()
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    err: Exception | None = None
    for base in _cache_candidates():
        try:
            folder = base / MODEL_NAME
            folder.mkdir(parents=True, exist_ok=True)
            target = folder / f"{MODEL_NAME}.xml"
            stamp = folder / "content.sha256"
            if not (target.exists() and stamp.exists() and stamp.read_text() == digest):
                for path, content in ((target, text), (stamp, digest)):
                    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
                    with os.fdopen(fd, "w") as f:
                        f.write(content)
                    os.replace(tmp, path)
            _AIRCRAFT_DIR = base
            return base
        except OSError as e:  # read-only install: try the next place
            err = e
    raise RuntimeError(f"cannot write the generated aircraft folder: {err}")


def aircraft_xml_path() -> Path:
    """The generated viper aircraft XML (same aero tables as the stock f16.xml)."""
    return aircraft_dir() / MODEL_NAME / f"{MODEL_NAME}.xml"


def make_fdm(dt_s: float = 0.01, debug_level: int = 0) -> jsbsim.FGFDMExec:
    """A fresh ``FGFDMExec`` with the viper F-16 loaded, stepping at ``dt_s`` seconds.

    ``set_dt`` comes before ``load_model``: JSBSim fixes the actuator lag coefficients at load.
    Engines and systems come from the stock JSBSim folders.
    """
    if not (0 < dt_s <= 0.05):
        raise ValueError(f"dt_s = {dt_s} s; allowed: 0 < dt_s <= 0.05 (JSBSim needs >= 20 Hz)")
    root = stock_root()
    jsbsim_log()  # before the constructor: its banner must not reach stdout
    fdm = jsbsim.FGFDMExec(str(root))
    fdm.set_debug_level(debug_level)
    fdm.set_dt(dt_s)
    ok = fdm.load_model_with_paths(MODEL_NAME, str(aircraft_dir()), str(root / "engine"),
                                   str(root / "systems"))
    if not ok:
        raise RuntimeError(f"JSBSim could not load {aircraft_xml_path()}")
    return fdm
