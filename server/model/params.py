"""Robot parameters: typed, validated values loaded from a TOML robot file.

The default robot (``default_robot.toml`` beside this module) holds the values of the
README's "The robot file" section. Every value is SI inside; a TOML file may spell an
angle as ``<key>_deg`` and a speed as ``<key>_rpm`` instead of the SI key, and the loader
converts it. Unknown keys are refused, so a typo never passes silently.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import numpy as np

from server.errors import ConfigError

__all__ = [
    "Control",
    "Drive",
    "Geometry",
    "Hardware",
    "Inertia",
    "PAYLOAD_HEIGHT",
    "PAYLOAD_RADIUS",
    "PERIOD_RANGE",
    "RobotParams",
    "SIM_PRESETS",
    "Safety",
    "Sim",
    "Workspace",
    "cylinder_payload",
    "default_robot_path",
    "json_safe",
    "load_params",
    "params_from_dict",
]

Range = tuple[float, float]


PAYLOAD_RADIUS, PAYLOAD_HEIGHT = 0.08, 0.05
"""The mismatched payload of the experiments and the twin: a solid cylinder of this radius and height [m]."""


def cylinder_payload(mass: float, radius: float = PAYLOAD_RADIUS, height: float = PAYLOAD_HEIGHT) -> dict[str, Any]:
    """An ``[inertia]`` payload section: a solid cylinder of ``mass`` [kg], ``radius`` and ``height``
    [m] standing on the platform (centre of mass h/2 above the platform frame; the payload a
    controller's model does not know, in the experiments' and the twin's plant mismatches).
    """
    side, axial = mass * (3 * radius * radius + height * height) / 12.0, mass * radius * radius / 2.0
    return {"payload_mass": mass, "payload_com": [0.0, 0.0, height / 2.0],
            "payload_inertia": [[side, 0.0, 0.0], [0.0, side, 0.0], [0.0, 0.0, axial]]}


def json_safe(value: Any) -> Any:
    """``value`` (nested dicts, lists and tuples) with every non-finite float as None: JSON has
    no inf or NaN, and robot parameters carry unbounded ranges (``to_dict()`` output, the
    command line's ``--json`` and the console's API)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
Int3 = tuple[int, int, int]


# Sane bounds of a lab-scale robot: a value beyond them is a typo or a unit slip (1e300 kg,
# a watchdog of 30 years), and the numerics of the model or the loop would fail on it later.
_LAB = "a lab-scale robot"
_LAB_LENGTH = 5.0
"""Largest length of a lab-scale robot [m]."""
_LAB_MASS = (1e-3, 1e3)
"""Smallest and largest mass of one body of a lab-scale robot [kg]."""
_LAB_INERTIA = 1e2
"""Largest principal moment of inertia of one body of a lab-scale robot [kg*m^2]."""
PERIOD_RANGE = (1e-4, 0.1)
"""Bounds of a control period [s]: below 0.1 ms every cycle overruns, above 0.1 s no law holds the robot."""
_TILT = math.pi / 2
"""Largest |roll|, |pitch| of a workspace range [rad]: beyond 90° the platform faces downwards."""


def _f(unit: str, *, gt: float | None = None, ge: float | None = None, le: float | None = None,
       lt: float | None = None, note: str = "", default: Any = dataclasses.MISSING) -> Any:
    """A parameter field with its unit and bounds (checked by the loader); ``note`` says why."""
    return field(default=default, metadata={"unit": unit, "gt": gt, "ge": ge, "le": le, "lt": lt, "note": note})


@dataclass(frozen=True)
class Geometry:
    """Kinematic dimensions (the README's Conventions, "Frames"; the paper's l_b = g·√3, l_m = h·√3)."""

    base_radius: float = _f("m", gt=0.0, le=_LAB_LENGTH, note=_LAB)
    """g: radius of the rails about the base z axis [m]."""
    platform_radius: float = _f("m", gt=0.0, le=_LAB_LENGTH, note=_LAB)
    """h: radius of the spherical joints about the platform origin [m]."""
    rod_length: float = _f("m", gt=0.0, le=_LAB_LENGTH, note=_LAB)
    """l: distance from a revolute axis to its spherical joint [m]."""
    stroke: Range = _f("m", ge=0.0, le=_LAB_LENGTH, note=_LAB)
    """Hard limits of each slider height s_i [m]."""
    home_heave: float = _f("m", gt=0.0, le=2 * _LAB_LENGTH, note=_LAB)
    """Heave of the home pose (roll = pitch = 0) [m]."""


@dataclass(frozen=True)
class Inertia:
    """Mass properties of the moving bodies (per leg for sliders and rods)."""

    slider_mass: float = _f("kg", gt=0.0, ge=_LAB_MASS[0], le=_LAB_MASS[1], note=_LAB)
    rod_mass: float = _f("kg", gt=0.0, ge=_LAB_MASS[0], le=_LAB_MASS[1], note=_LAB)
    rod_com: float = _f("m", ge=0.0)
    """Distance of the rod's centre of mass from its revolute axis, along the rod [m]."""
    rod_inertia: float = _f("kg*m^2", gt=0.0, le=_LAB_INERTIA, note=_LAB)
    """Rod inertia about its COM around an axis parallel to the revolute axis [kg·m²]."""
    platform_mass: float = _f("kg", gt=0.0, ge=_LAB_MASS[0], le=_LAB_MASS[1], note=_LAB)
    platform_com: Vec3 = _f("m", ge=-_LAB_LENGTH, le=_LAB_LENGTH, note=_LAB)
    """Platform centre of mass in the platform frame [m]."""
    platform_inertia: Mat3 = _f("kg*m^2")
    """Platform inertia about its COM in platform axes [kg·m²]."""
    payload_mass: float = _f("kg", ge=0.0, le=_LAB_MASS[1], note=_LAB, default=0.0)
    payload_com: Vec3 = _f("m", ge=-_LAB_LENGTH, le=_LAB_LENGTH, note=_LAB, default=(0.0, 0.0, 0.0))
    payload_inertia: Mat3 = _f("kg*m^2", default=((0.0, 0.0, 0.0),) * 3)


@dataclass(frozen=True)
class Drive:
    """Motor, amplifier, screw, DAC, encoder and friction at each slider."""

    screw_lead: float = _f("m/rev", gt=0.0)
    rotor_inertia: float = _f("kg*m^2", ge=0.0, le=1.0, note=_LAB)
    """Rotor plus screw inertia about the screw axis [kg·m²]."""
    torque_constant: float = _f("N*m/A", gt=0.0)
    amplifier_gain: float = _f("A/V", gt=0.0)
    amplifier_peak_current: float = _f("A", gt=0.0)
    amplifier_continuous_current: float = _f("A", gt=0.0)
    motor_peak_torque: float = _f("N*m", gt=0.0)
    continuous_torque: float = _f("N*m", gt=0.0)
    max_speed: float = _f("rad/s", gt=0.0)
    dac_bits: int = _f("bit", ge=1, le=32)
    dac_range: Range = _f("V")
    dac_channels: int = _f("", ge=3)
    encoder_counts_per_rev: int = _f("count/rev", ge=1)
    encoder_counter_bits: int = _f("bit", ge=8, le=64)
    viscous_friction: float = _f("N*s/m", ge=0.0)
    coulomb_friction: float = _f("N", ge=0.0)

    @property
    def force_per_volt(self) -> float:
        """Slider force per commanded volt, 2π/lead·K_t·K_amp [N/V] (the README's Conventions, "Dynamics")."""
        return 2.0 * math.pi / self.screw_lead * self.torque_constant * self.amplifier_gain

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at the slider, J·(2π/lead)² [kg]."""
        return self.rotor_inertia * (2.0 * math.pi / self.screw_lead) ** 2

    @property
    def counts_per_metre(self) -> float:
        """Encoder counts per metre of slider travel [count/m]."""
        return self.encoder_counts_per_rev / self.screw_lead


@dataclass(frozen=True)
class Workspace:
    """Limits of the usable workspace, inside the mechanism's own limits."""

    heave_range: Range = _f("m")
    roll_range: Range = _f("rad", ge=-_TILT, le=_TILT, note="±90°: beyond, the platform faces downwards")
    pitch_range: Range = _f("rad", ge=-_TILT, le=_TILT, note="±90°: beyond, the platform faces downwards")
    rod_angle_range: Range = _f("rad")
    """Allowed rod angle q (the paper's q2, q7, q9; −72.5° at home) [rad]."""
    joint_cone: float = _f("rad", gt=0.0, le=math.pi)
    """Half-angle of each spherical joint's cone about its home rod direction [rad]."""
    min_inverse_condition: float = _f("", ge=0.0, lt=1.0)
    """Smallest allowed 1/cond of the scaled Jacobians; below it the pose is near-singular."""


@dataclass(frozen=True)
class Control:
    """Real-time loop settings."""

    period: float = _f("s", gt=0.0, ge=PERIOD_RANGE[0], le=PERIOD_RANGE[1],
                       note="below 0.1 ms every cycle overruns; above 0.1 s no law holds the robot")


@dataclass(frozen=True)
class Hardware:
    """Which I/O backend drives the robot and, for real cards, where its signals are.

    Every field has a default, so robot files without a ``[hardware]`` section load (and run
    the virtual robot). The PCI-1720 (Comedi driver ``adv_pci1720``) has only the analog-output
    subdevice 0 and a board-ID input, so the encoder counters and the amplifier-enable line
    live on other cards (``counter_device``, ``dio_device``).
    """

    backend: Literal["sim", "comedi"] = _f("", default="sim")
    """I/O backend: the virtual robot or real cards through Comedi."""
    device: str = _f("", default="/dev/comedi0")
    """Comedi device of the D/A card (PCI-1720)."""
    ao_driver: str = _f("", default="adv_pci1720")
    """Comedi driver expected on ``device``; "" skips the check."""
    ao_subdevice: int = _f("", ge=0, default=0)
    ao_channels: Int3 = _f("", ge=0, default=(0, 1, 2))
    """D/A channel of each slider 1, 2, 3."""
    ao_range: int = _f("", ge=-1, default=-1)
    """Comedi range index of the D/A channels; -1 finds the range equal to drive.dac_range."""
    counter_device: str = _f("", default="/dev/comedi1")
    """Comedi device of the encoder counter card; "" means ``device``."""
    counter_subdevice: int = _f("", ge=0, default=0)
    counter_channels: Int3 = _f("", ge=0, default=(0, 1, 2))
    """Counter channel of each slider 1, 2, 3."""
    dio_device: str = _f("", default="/dev/comedi2")
    """Comedi device carrying the amplifier-enable line; "" means ``device``."""
    dio_subdevice: int = _f("", ge=0, default=0)
    enable_channel: int = _f("", ge=0, default=0)
    enable_active_low: bool = _f("", default=False)
    """True if the amplifiers are enabled by driving the line low."""
    encoder_signs: Int3 = _f("", default=(1, 1, 1))
    """+1 or -1 per slider: sign of counts for upward motion."""
    dac_signs: Int3 = _f("", default=(1, 1, 1))
    """+1 or -1 per slider: sign of the volts that push the slider up."""
    watchdog: float = _f("s", gt=0.0, le=1.0, note="a robot left unwatched longer falls", default=0.05)
    """Longest allowed period between two writes; a longer one is an error and 0 V [s]
    (in (control.period, 1 s])."""
    homing: Literal["hard_stop", "known_pose"] = _f("", default="hard_stop")
    """How the incremental encoders get their offsets before any controller runs."""
    homing_force: float = _f("N", gt=0.0, default=30.0)
    """Largest force a slider is driven with while homing [N]."""
    homing_speed: float = _f("m/s", gt=0.0, default=0.01)
    """Downward slider speed while homing towards the hard stop [m/s]."""
    homing_speed_tolerance: float = _f("m/s", gt=0.0, default=0.002)
    """A slider slower than this counts as standing at its stop [m/s]."""
    homing_settle_time: float = _f("s", gt=0.0, default=0.3)
    """How long a slider must stand still at its stop [s]."""
    homing_timeout: float = _f("s", gt=0.0, default=60.0)
    """Homing fails if it has not finished after this long [s]."""
    holding_brakes: bool = _f("", default=False)
    """The motors have spring-applied holding brakes (engaged without power; simulated on "sim")."""
    brake_engage_time: float = _f("s", ge=0.0, le=1.0, note="brakes slower than 1 s hold nothing in a stop",
                                  default=0.02)
    """Time from the brake line's release signal going off to the brakes holding [s]."""
    brake_release_time: float = _f("s", ge=0.0, le=1.0, note="brakes slower than 1 s hold nothing in a stop",
                                   default=0.03)
    """Time from the brake line's release signal going on to the brakes letting go [s]."""
    brake_holding_force: float = _f("N", gt=0.0, le=1e5, note=_LAB, default=200.0)
    """Largest axial force an engaged brake holds a slider against, per slider [N]."""
    brake_channel: int = _f("", ge=0, default=1)
    """Digital output (on ``dio_device``/``dio_subdevice``) that releases the brakes when high."""
    watchdog_channel: int = _f("", ge=0, default=2)
    """Digital output the loop toggles every period, for a watchdog relay in series with the
    amplifier enable (README, "Real hardware")."""


@dataclass(frozen=True)
class Safety:
    """How the loop stops (IEC 60204-1 stop categories) and how a category-1 stop brakes.

    Category 0: the drives lose power at once (0 V, amplifiers off, brakes engaged).
    Category 1: the drives stay powered while each slider brakes to rest at
    ``braking_deceleration`` (at most ``max_braking_time``); then the brakes engage and the
    power goes off. A fault that makes the positions or the output doubtful (encoder jump,
    hard stroke, card failure, non-finite output) is always category 0.
    """

    estop_category: int = _f("", ge=0, le=1, note="IEC 60204-1 stop category 0 or 1", default=1)
    """Stop category of an e-stop (operator, e-stop word, e-stop-severity limit)."""
    fault_category: int = _f("", ge=0, le=1, note="IEC 60204-1 stop category 0 or 1", default=1)
    """Stop category of a fault (soft stroke, following error, workspace, law failure ...)."""
    braking_deceleration: float = _f("m/s^2", gt=0.0, le=1e3, note=_LAB, default=20.0)
    """Deceleration of each slider's braking reference in a category-1 stop [m/s²]."""
    max_braking_time: float = _f("s", gt=0.0, le=10.0, note="a stop must end in bounded time", default=0.5)
    """A category-1 stop powers off after this long even if the robot is not at rest [s]."""
    rest_speed: float = _f("m/s", gt=0.0, le=0.1, default=0.002)
    """A slider slower than this (and its braking reference done) is at rest [m/s]."""


SimPreset = Literal["ideal", "prototype"]

SIM_PRESETS: dict[str, dict[str, Any]] = {
    "ideal": {},
    "prototype": {
        "current_bandwidth": 500.0,
        "no_load_speed": 2600.0 * 2.0 * math.pi / 60.0,
        "screw_stiffness": 5.0e6,
        "screw_damping": 600.0,
        "backlash": 5.0e-6,
        "breakaway_friction": 45.0,
        "stribeck_speed": 0.015,
        "friction_scale": (1.0, 1.15, 0.9),
        "friction_ripple": 0.05,
        "friction_ripple_wavelength": 0.05,
        "cogging_torque": 0.005,
        "cogging_cycles": 6,
        "delay_periods": 1,
        "payload_mass": 0.5,
        "force_noise": 0.5,
        "force_noise_relative": 0.01,
        "encoder_noise": 0.3,
    },
}
"""The values each ``[sim] preset`` gives the keys of :class:`Sim` that the file leaves out.

``"ideal"``: every effect off, the virtual robot follows the robot file's model exactly (up to
the DAC and encoder quanta and the stick-slip of its Coulomb friction). ``"prototype"``: a
plant as imperfect as the paper's prototype (README, "The virtual robot"), chosen so that the
paper's tracking experiments at T = 10 ms land in its range (Table 6, Fig. 10).
"""


@dataclass(frozen=True)
class Sim:
    """What the virtual robot adds to the robot file's model: the imperfections of real drives
    and mechanisms (each zero or off by default; ``preset`` fills the keys a file leaves out).

    The laws never see these: they use the robot file's (or the identified) model, so every
    effect here is a plant-model mismatch, as on a real robot. Used by the ``sim`` backend
    (:class:`~server.model.simulator.VirtualRobot`, :class:`~server.io.sim.SimHardware`);
    ignored on real cards.
    """

    preset: SimPreset = _f("", default="ideal")
    """Where the unset keys come from (:data:`SIM_PRESETS`)."""
    current_bandwidth: float = _f("Hz", ge=0.0, le=1e5, note="0: the current follows at once", default=0.0)
    """Amplifier current loop: first-order lag of this bandwidth [Hz] (0: none)."""
    no_load_speed: float = _f("rad/s", ge=0.0, le=1e5, note="0: no back-EMF limit", default=0.0)
    """Supply-limited top motor speed [rad/s]: the available current falls linearly from the
    peak at rest to 0 at this speed when motoring (back-EMF; 0: no limit)."""
    screw_stiffness: float = _f("N/m", ge=0.0, le=1e10, note="0: a rigid transmission", default=0.0)
    """Axial stiffness between the motor side and the slider side (ball screw and coupling, a
    two-mass model with the encoder on the motor side) [N/m] (0: rigid)."""
    screw_damping: float = _f("N*s/m", ge=0.0, le=1e6, default=0.0)
    """Damping in parallel with ``screw_stiffness`` [N·s/m]."""
    backlash: float = _f("m", ge=0.0, le=1e-3, note="a millimetre of play is a broken screw", default=0.0)
    """Total play of the transmission (dead band of the spring, needs ``screw_stiffness``) [m]."""
    breakaway_friction: float = _f("N", ge=0.0, le=1e4, note="0: the Coulomb friction", default=0.0)
    """Static (breakaway) friction of each slider [N] (0: ``drive.coulomb_friction``)."""
    stribeck_speed: float = _f("m/s", ge=0.0, le=1.0, note="0: no Stribeck curve", default=0.0)
    """Characteristic speed of the Stribeck curve [m/s]: the sliding friction falls from the
    breakaway force to the Coulomb force as exp(-(v/v_s)²) (0: Coulomb force at any speed)."""
    friction_scale: Vec3 = _f("", ge=0.1, le=10.0, default=(1.0, 1.0, 1.0))
    """Per-slider factor on the viscous, Coulomb and breakaway friction (sliders 1, 2, 3)."""
    friction_ripple: float = _f("", ge=0.0, lt=1.0, default=0.0)
    """Relative variation of each slider's friction along its stroke (amplitude of a sine in s)."""
    friction_ripple_wavelength: float = _f("m", gt=0.0, le=_LAB_LENGTH, default=0.05)
    """Wavelength of that variation along the stroke [m]."""
    cogging_torque: float = _f("N*m", ge=0.0, le=10.0, default=0.0)
    """Amplitude of the cogging (detent) torque of each motor [N·m]."""
    cogging_cycles: int = _f("1/rev", ge=1, le=1000, default=6)
    """Cogging cycles per motor revolution."""
    delay: float = _f("s", ge=0.0, le=0.1, default=0.0)
    """Measurement-to-output latency of the control path [s] (added to ``delay_periods``)."""
    delay_periods: int = _f("", ge=0, le=10, default=0)
    """The same latency in whole control periods (the paper writes at the next tick: 1)."""
    payload_mass: float = _f("kg", ge=0.0, le=_LAB_MASS[1], default=0.0)
    """A payload on the platform that the model does not know [kg] (a solid cylinder,
    :func:`cylinder_payload`)."""
    force_noise: float = _f("N", ge=0.0, le=1e3, default=0.0)
    """White force noise on each slider, standard deviation [N]."""
    force_noise_relative: float = _f("", ge=0.0, le=0.5, default=0.0)
    """Drive-force noise as a fraction of the force (standard deviation)."""
    encoder_noise: float = _f("count", ge=0.0, le=1e3, default=0.0)
    """Measurement noise on the encoder reading before quantisation [count] (standard deviation)."""

    def latency(self, period: float) -> float:
        """The measurement-to-output latency [s] for a control period [s]."""
        return self.delay + self.delay_periods * period


@dataclass(frozen=True)
class RobotParams:
    """Every parameter of one robot, SI units."""

    geometry: Geometry
    inertia: Inertia
    drive: Drive
    workspace: Workspace
    control: Control
    hardware: Hardware = field(default_factory=Hardware)
    safety: Safety = field(default_factory=Safety)
    sim: Sim = field(default_factory=Sim)
    gravity: float = _f("m/s^2", ge=0.0, le=100.0, note="ten times the Earth's", default=9.81)
    name: str = "prs3-default"

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict with the TOML key names, SI units (what `prs3 config --json` prints)."""
        return _plain(dataclasses.asdict(self))

    def replace(self, **sections: Any) -> RobotParams:
        """A copy with whole sections or top-level values replaced (validated again)."""
        return params_from_dict(_merge(self.to_dict(), sections))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        for suffix, _ in _ALT_UNITS.values():
            if key.endswith(suffix):  # an update in degrees/rpm replaces the SI value
                out.pop(key[: -len(suffix)], None)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            value = _plain(dataclasses.asdict(value))
        if key == "sim" and isinstance(value, dict) and "preset" in value:
            out[key] = dict(value)  # a preset named anew: its values, then the given keys
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


_SECTIONS = {"geometry": Geometry, "inertia": Inertia, "drive": Drive, "workspace": Workspace,
             "control": Control}
_OPTIONAL_SECTIONS = {"hardware": Hardware, "safety": Safety, "sim": Sim}
_ALT_UNITS = {"rad": ("_deg", math.pi / 180.0), "rad/s": ("_rpm", 2.0 * math.pi / 60.0)}


def default_robot_path() -> Path:
    """Path of the robot file that ships with prs3."""
    return Path(str(resources.files("server.model").joinpath("default_robot.toml")))


def load_params(path: str | Path | None = None) -> RobotParams:
    """Load and validate a robot file.

    Args:
        path: TOML robot file; ``None`` loads the default robot.

    Raises:
        ConfigError: unreadable file, unknown or missing key, wrong type, value out of bounds,
            or a geometry that cannot be assembled; the message names key, unit and bound.
    """
    file = Path(path) if path is not None else default_robot_path()
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"robot file not found: {file}") from None
    except IsADirectoryError:
        raise ConfigError(f"robot file {file} is a directory, not a TOML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"robot file {file} is not a text (UTF-8 TOML) file") from None
    except OSError as exc:
        raise ConfigError(f"robot file {file} cannot be read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"robot file {file} is not valid TOML: {exc}") from None
    return params_from_dict(data, source=str(file))


def params_from_dict(data: dict[str, Any], *, source: str = "robot") -> RobotParams:
    """Validate a nested dict (TOML layout) into :class:`RobotParams`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a table of sections, got {type(data).__name__}")
    known = set(_SECTIONS) | set(_OPTIONAL_SECTIONS) | {"gravity", "name"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{source}: unknown key '{key}' (valid: {', '.join(sorted(known))})")
    sections: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        if name not in data:
            raise ConfigError(f"{source}: missing section [{name}]")
        if not isinstance(data[name], dict):
            raise ConfigError(f"{source}: [{name}] must be a table")
        sections[name] = _section(cls, data[name], f"{name}", source)
    for name, cls in _OPTIONAL_SECTIONS.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: [{name}] must be a table")
        if name == "sim":
            table = _with_preset(table, source)
        sections[name] = _section(cls, table, name, source)
    top = {"gravity": data.get("gravity", 9.81), "name": data.get("name", "prs3-default")}
    if not isinstance(top["name"], str):
        raise ConfigError(f"{source}: 'name' must be a string")
    gravity = _number(top["gravity"], "gravity", "m/s^2", source)
    _bounds(gravity, "gravity", _meta(RobotParams, "gravity"), source)
    params = RobotParams(**sections, gravity=gravity, name=top["name"])
    _check_physics(params, source)
    return params


def _with_preset(table: dict[str, Any], source: str) -> dict[str, Any]:
    """The ``[sim]`` table with its preset's values under the keys it leaves out."""
    preset = table.get("preset", "ideal")
    if preset not in SIM_PRESETS:
        raise ConfigError(f"{source}: 'sim.preset' must be one of {', '.join(map(repr, SIM_PRESETS))}, got {preset!r}")
    given = set(table)
    for suffix, _ in _ALT_UNITS.values():  # no_load_speed_rpm sets no_load_speed
        given |= {k[: -len(suffix)] for k in table if k.endswith(suffix)}
    out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in SIM_PRESETS[preset].items() if k not in given}
    out.update(table)
    return out


def _meta(cls: type, name: str) -> dict[str, Any]:
    return dict(next(f for f in dataclasses.fields(cls) if f.name == name).metadata)


def _section(cls: type, table: dict[str, Any], prefix: str, source: str) -> Any:
    hints = get_type_hints(cls)
    values: dict[str, Any] = {}
    consumed: set[str] = set()
    for fld in dataclasses.fields(cls):
        key = f"{prefix}.{fld.name}"
        unit = fld.metadata.get("unit", "")
        raw, scale = _lookup(table, fld.name, unit, key, source, consumed)
        if raw is None:
            if fld.default is dataclasses.MISSING:
                alt = _ALT_UNITS.get(unit)
                hint = f" (or {fld.name}{alt[0]})" if alt else ""
                raise ConfigError(f"{source}: missing key '{key}'{hint} [{unit}]")
            values[fld.name] = fld.default
            continue
        values[fld.name] = _convert(raw, hints[fld.name], key, unit, scale, source)
        _bounds(values[fld.name], key, fld.metadata, source)
    unknown = set(table) - consumed
    if unknown:
        valid = ", ".join(f.name for f in dataclasses.fields(cls))
        raise ConfigError(f"{source}: unknown key '{prefix}.{sorted(unknown)[0]}' (valid: {valid})")
    return cls(**values)


def _lookup(table: dict[str, Any], name: str, unit: str, key: str, source: str,
            consumed: set[str]) -> tuple[Any, float]:
    alt = _ALT_UNITS.get(unit)
    has_si = name in table
    if alt is None:
        if has_si:
            consumed.add(name)
            return table[name], 1.0
        return None, 1.0
    suffix, alt_scale = alt
    has_alt = name + suffix in table
    if has_si and has_alt:
        raise ConfigError(f"{source}: give '{key}' or '{key}{suffix}', not both")
    if has_si:
        consumed.add(name)
        return table[name], 1.0
    if has_alt:
        consumed.add(name + suffix)
        return table[name + suffix], alt_scale
    return None, 1.0


def _number(raw: Any, key: str, unit: str, source: str, scale: float = 1.0) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ConfigError(f"{source}: '{key}' must be a number [{unit}], got {raw!r}")
    value = float(raw) * scale
    if not math.isfinite(value):
        raise ConfigError(f"{source}: '{key}' must be finite [{unit}], got {raw!r}")
    return value


def _convert(raw: Any, hint: Any, key: str, unit: str, scale: float, source: str) -> Any:
    if get_origin(hint) is Literal:
        options = get_args(hint)
        if raw not in options:
            raise ConfigError(f"{source}: '{key}' must be one of {', '.join(map(repr, options))}, got {raw!r}")
        return raw
    if hint is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{source}: '{key}' must be a string, got {raw!r}")
        return raw
    if hint is bool:
        if not isinstance(raw, bool):
            raise ConfigError(f"{source}: '{key}' must be true or false, got {raw!r}")
        return raw
    if hint == Int3:
        if not (isinstance(raw, list) and len(raw) == 3
                and all(isinstance(v, int) and not isinstance(v, bool) for v in raw)):
            raise ConfigError(f"{source}: '{key}' must be a list of 3 integers, got {raw!r}")
        return tuple(raw)
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(f"{source}: '{key}' must be an integer [{unit}], got {raw!r}")
        return raw
    if hint is float:
        return _number(raw, key, unit, source, scale)
    if hint in (Range, Vec3):
        n = 2 if hint == Range else 3
        if not isinstance(raw, list) or len(raw) != n:
            raise ConfigError(f"{source}: '{key}' must be a list of {n} numbers [{unit}], got {raw!r}")
        vals = tuple(_number(v, key, unit, source, scale) for v in raw)
        if hint == Range and not vals[0] < vals[1]:
            raise ConfigError(f"{source}: '{key}' must be [low, high] with low < high [{unit}], got {raw!r}")
        return vals
    if hint == Mat3:
        if isinstance(raw, list) and len(raw) == 3 and all(not isinstance(v, list) for v in raw):
            d = [_number(v, key, unit, source, scale) for v in raw]  # a diagonal
            return ((d[0], 0.0, 0.0), (0.0, d[1], 0.0), (0.0, 0.0, d[2]))
        if not (isinstance(raw, list) and len(raw) == 3 and all(isinstance(r, list) and len(r) == 3 for r in raw)):
            raise ConfigError(f"{source}: '{key}' must be a 3-list (diagonal) or 3x3 list [{unit}], got {raw!r}")
        return tuple(tuple(_number(v, key, unit, source, scale) for v in row) for row in raw)
    raise ConfigError(f"{source}: '{key}' has an unsupported type")  # pragma: no cover


def _bounds(value: Any, key: str, meta: Mapping[str, Any], source: str) -> None:
    unit = meta.get("unit", "")
    vals = value if isinstance(value, tuple) else (value,)
    if vals and isinstance(vals[0], (tuple, str)):
        return
    for v in vals:
        for op, bound, text in (("gt", meta.get("gt"), ">"), ("ge", meta.get("ge"), ">="),
                                ("lt", meta.get("lt"), "<"), ("le", meta.get("le"), "<=")):
            if bound is None:
                continue
            ok = {"gt": v > bound, "ge": v >= bound, "lt": v < bound, "le": v <= bound}[op]
            if not ok:
                note = f" ({meta['note']})" if meta.get("note") else ""
                raise ConfigError(f"{source}: '{key}' = {v:g} [{unit}] must be {text} {bound:g}{note}")


def _check_inertia(tensor: Mat3, mass: float, key: str, source: str, *, allow_zero: bool) -> None:
    inertia = np.array(tensor, dtype=float)
    if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12):
        raise ConfigError(f"{source}: '{key}' must be symmetric [kg*m^2]")
    if allow_zero and mass == 0.0 and not inertia.any():
        return
    eig = np.linalg.eigvalsh(inertia)
    if eig[2] > _LAB_INERTIA:
        raise ConfigError(f"{source}: '{key}' has a principal moment {eig[2]:g} [kg*m^2], must be <= "
                          f"{_LAB_INERTIA:g} ({_LAB})")
    if eig[0] <= 0.0:
        raise ConfigError(f"{source}: '{key}' must be positive definite [kg*m^2], smallest eigenvalue {eig[0]:g}")
    if eig[2] > eig[0] + eig[1] * (1 + 1e-9):
        raise ConfigError(f"{source}: '{key}' violates the triangle inequality of principal moments "
                          f"({eig[2]:g} > {eig[0]:g} + {eig[1]:g} [kg*m^2]): no rigid body has it")


def _check_physics(p: RobotParams, source: str) -> None:
    g = p.geometry
    offset = abs(g.base_radius - g.platform_radius)
    if g.rod_length <= offset:
        raise ConfigError(f"{source}: 'geometry.rod_length' = {g.rod_length:g} [m] must be > the "
                          f"rail-to-joint offset |base_radius - platform_radius| = {offset:g} [m]: "
                          "the robot cannot be assembled")
    if g.home_heave <= g.stroke[0]:
        raise ConfigError(f"{source}: 'geometry.home_heave' = {g.home_heave:g} [m] must be > stroke low "
                          f"{g.stroke[0]:g} [m]")
    if p.inertia.rod_com > g.rod_length:
        raise ConfigError(f"{source}: 'inertia.rod_com' = {p.inertia.rod_com:g} [m] must be <= rod_length "
                          f"{g.rod_length:g} [m]")
    ine = p.inertia
    _check_inertia(ine.platform_inertia, ine.platform_mass, "inertia.platform_inertia", source, allow_zero=False)
    _check_inertia(ine.payload_inertia, ine.payload_mass, "inertia.payload_inertia", source, allow_zero=True)
    d = p.drive
    if not d.dac_range[0] < 0.0 < d.dac_range[1]:
        raise ConfigError(f"{source}: 'drive.dac_range' = {list(d.dac_range)} [V] must be bipolar "
                          "(low < 0 < high) for torque mode")
    if d.amplifier_continuous_current > d.amplifier_peak_current:
        raise ConfigError(f"{source}: 'drive.amplifier_continuous_current' [A] must be <= amplifier_peak_current")
    w = p.workspace
    if not -math.pi / 2 < w.rod_angle_range[0] < w.rod_angle_range[1] < math.pi / 2:
        raise ConfigError(f"{source}: 'workspace.rod_angle_range' [rad] must lie within (-pi/2, pi/2)")
    _check_hardware(p.hardware, source)
    _check_safety(p, source)
    _check_sim(p, source)
    if not p.hardware.watchdog > p.control.period:
        raise ConfigError(f"{source}: 'hardware.watchdog' = {p.hardware.watchdog:g} [s] must be > "
                          f"control.period = {p.control.period:g} [s]: every period would trip it")
    _check_home(p, source)


def _check_home(p: RobotParams, source: str) -> None:
    """The home pose (home_heave, 0, 0) lies inside the workspace ranges.

    Whether the mechanism reaches it (stroke, rod angles, joint cones, singularity) is the
    workspace check's answer, not a file error: test robots with tight limits are legitimate.
    """
    w, z = p.workspace, p.geometry.home_heave
    for key, (lo, hi), value, unit in (("heave_range", w.heave_range, z, "m"), ("roll_range", w.roll_range, 0.0, "rad"),
                                       ("pitch_range", w.pitch_range, 0.0, "rad")):
        if not lo <= value <= hi:
            raise ConfigError(f"{source}: 'workspace.{key}' = [{lo:g}, {hi:g}] [{unit}] must contain the home pose's "
                              f"{value:g} (geometry.home_heave, roll = pitch = 0)")


def _check_hardware(hw: Hardware, source: str) -> None:
    for key in ("encoder_signs", "dac_signs"):
        signs = getattr(hw, key)
        if any(v not in (-1, 1) for v in signs):
            raise ConfigError(f"{source}: 'hardware.{key}' = {list(signs)} must hold +1 or -1 per slider")
    for key in ("ao_channels", "counter_channels"):
        channels = getattr(hw, key)
        if len(set(channels)) != 3:
            raise ConfigError(f"{source}: 'hardware.{key}' = {list(channels)} must name 3 different channels")
    if hw.homing_speed_tolerance >= hw.homing_speed:
        raise ConfigError(f"{source}: 'hardware.homing_speed_tolerance' = {hw.homing_speed_tolerance:g} [m/s] "
                          f"must be < hardware.homing_speed = {hw.homing_speed:g} [m/s]")


def _check_safety(p: RobotParams, source: str) -> None:
    """The stop settings fit the drive: a category-1 stop can end in time; the lines differ."""
    hw, sf, d = p.hardware, p.safety, p.drive
    v_max = d.max_speed * d.screw_lead / (2.0 * math.pi)
    t_stop = v_max / sf.braking_deceleration
    if sf.max_braking_time < t_stop + hw.brake_engage_time:
        raise ConfigError(f"{source}: 'safety.max_braking_time' = {sf.max_braking_time:g} [s] must be >= "
                          f"{t_stop + hw.brake_engage_time:g} [s]: braking from the top slider speed {v_max:.4g} m/s "
                          f"at safety.braking_deceleration = {sf.braking_deceleration:g} m/s^2 takes {t_stop:.4g} s, "
                          f"then the brakes take hardware.brake_engage_time = {hw.brake_engage_time:g} s")
    lines = {"enable_channel": hw.enable_channel, "watchdog_channel": hw.watchdog_channel}
    if hw.holding_brakes:
        lines["brake_channel"] = hw.brake_channel
    if len(set(lines.values())) != len(lines):
        raise ConfigError(f"{source}: 'hardware' digital outputs {lines} must be different channels")



def _check_sim(p: RobotParams, source: str) -> None:
    """The plant's imperfections are consistent with the drive they add to."""
    sim, d = p.sim, p.drive
    if sim.breakaway_friction and sim.breakaway_friction < d.coulomb_friction:
        raise ConfigError(f"{source}: 'sim.breakaway_friction' = {sim.breakaway_friction:g} [N] must be >= "
                          f"drive.coulomb_friction = {d.coulomb_friction:g} [N] (or 0: the Coulomb friction)")
    if sim.backlash and not sim.screw_stiffness:
        raise ConfigError(f"{source}: 'sim.backlash' = {sim.backlash:g} [m] needs sim.screw_stiffness > 0 [N/m] "
                          "(play between two masses: a rigid transmission has none)")
    if sim.screw_stiffness and d.rotor_inertia <= 0.0:
        raise ConfigError(f"{source}: 'sim.screw_stiffness' needs drive.rotor_inertia > 0 [kg*m^2] "
                          "(the motor side's mass)")
    if sim.no_load_speed and sim.no_load_speed <= d.max_speed:
        raise ConfigError(f"{source}: 'sim.no_load_speed' = {sim.no_load_speed:g} [rad/s] must be > "
                          f"drive.max_speed = {d.max_speed:g} [rad/s] (or 0: no limit)")
    if sim.latency(p.control.period) >= p.hardware.watchdog:
        raise ConfigError(f"{source}: the latency sim.delay + sim.delay_periods x control.period = "
                          f"{sim.latency(p.control.period):g} [s] must be < hardware.watchdog = "
                          f"{p.hardware.watchdog:g} [s]")
