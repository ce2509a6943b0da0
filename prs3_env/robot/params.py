"""The robot's physical parameters: one source of truth, loaded from a TOML robot file.

Every physical value of the kit (geometry, masses, drive train, friction, electronics) lives in a
:class:`RobotParams`, loaded from a robot file in which each value carries its unit and its source:

.. code-block:: toml

    [geometry]
    base_radius = { value = 0.25, unit = "m", source = "estimate", range = [0.2, 0.4],
                    note = "g = l_b / sqrt(3), circumradius of the three guides" }

``source`` is one of ``paper`` (printed in Valles et al. 2012), ``datasheet`` (the vendor's
documentation), ``estimate`` (typical of a robot this size; replace with your robot's value),
``measured`` or ``identified`` (your own robot). Values are stored in SI units; a file may use a
few common non-SI units (``mm``, ``deg``, ``g``, ``rpm``, ...), converted on loading. Loading
validates every field and raises :class:`RobotParamsError` naming the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

SCHEMA = "prs3-robot/1"
SOURCES = ("paper", "datasheet", "estimate", "measured", "identified")

# Accepted non-SI units, as factors to the SI unit of the field.
_UNIT_FACTORS: dict[str, dict[str, float]] = {
    "m": {"mm": 1e-3, "cm": 1e-2},
    "rad": {"deg": math.pi / 180.0},
    "kg": {"g": 1e-3},
    "kg m^2": {"kg cm^2": 1e-4, "g cm^2": 1e-7},
    "m/rev": {"mm/rev": 1e-3},
    "rad/s": {"rpm": 2.0 * math.pi / 60.0},
    "s": {"ms": 1e-3},
}


class RobotParamsError(ValueError):
    """A robot file or a parameter value is invalid; ``field`` names the offending field."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


class RobotRangeWarning(UserWarning):
    """A robot file's value lies outside the range the file declares for it, loaded anyway
    (``allow_out_of_range=True``); the message names the field, the value and the range."""


@dataclass(frozen=True)
class ParamMeta:
    """Provenance of one value: where it comes from and what range is typical."""

    source: str = "estimate"
    range: tuple[float, float] | None = None
    note: str = ""


def _spec(section: str, unit: str, check: str, doc: str) -> Any:
    """Field with its section in the robot file, SI unit, validity check and description."""
    return field(metadata={"section": section, "unit": unit, "check": check, "doc": doc})


#: Neutral values of the ``[as_built]`` deviations: a robot built exactly to its drawing.
NO_OFFSET: tuple[float, float, float] = (0.0, 0.0, 0.0)
NO_FACTOR: tuple[float, float, float] = (1.0, 1.0, 1.0)


def _tolerance(doc: str, default: float) -> Any:
    """An optional ``[tolerance]`` field: how far commissioning may find the robot from what
    this file says (a share, 0 <= value < 1). A file that leaves it out has ``default``, and
    a value equal to ``default`` is not written back (the file's hash stays that of a file
    without it)."""
    return field(default=default, metadata={"section": "tolerance", "unit": "1",
                                            "check": "share", "doc": doc, "default": default})


def _deviation(unit: str, check: str, doc: str, neutral: Any) -> Any:
    """An optional ``[as_built]`` field: how the built robot differs from its drawing."""
    return field(default=neutral, metadata={"section": "as_built", "unit": unit,
                                            "check": check, "doc": doc, "neutral": neutral})


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of a 3-PRS robot, SI units throughout.

    Frames: the base frame has its origin at the centre of the base plane, z up; leg i
    (i = 0, 1, 2) lies at angle ``first_leg_angle + i * 2 pi / 3`` about z. Slider position q_i is
    the height of slider i's revolute axis above the base plane. See ``prs3_env.robot.kinematics``.
    """

    # --- geometry -----------------------------------------------------------------------------
    base_radius: float = _spec("geometry", "m", "positive",
                               "g: circumradius of the three vertical guides")
    platform_radius: float = _spec("geometry", "m", "positive",
                                   "h: circumradius of the three sphere centres on the platform")
    rod_length: float = _spec("geometry", "m", "positive",
                              "l_a: revolute axis to sphere centre")
    first_leg_angle: float = _spec("geometry", "rad", "finite",
                                   "th0: angle of leg 0 about the base z axis")
    slider_min: float = _spec("geometry", "m", "nonnegative",
                              "height of the revolute axis at the lower end stop")
    stroke: float = _spec("geometry", "m", "positive", "travel of each slider between end stops")
    rod_elevation_min: float = _spec("geometry", "rad", "positive",
                                     "lowest rod elevation the revolute joint allows")
    rod_elevation_max: float = _spec("geometry", "rad", "positive",
                                     "highest rod elevation the revolute joint allows")
    spherical_joint_max_angle: float = _spec(
        "geometry", "rad", "positive",
        "largest angle between a rod and the platform normal the spherical joints allow")
    # --- inertia ------------------------------------------------------------------------------
    carriage_mass: float = _spec("inertia", "kg", "positive",
                                 "slider carriage with ball nut and revolute joint")
    rod_mass: float = _spec("inertia", "kg", "positive", "one connecting rod")
    rod_com_distance: float = _spec("inertia", "m", "nonnegative",
                                    "rod centre of mass from the revolute axis, along the rod")
    rod_inertia_transverse: float = _spec("inertia", "kg m^2", "positive",
                                          "rod inertia about its centre of mass, across the rod")
    rod_inertia_axial: float = _spec("inertia", "kg m^2", "positive",
                                     "rod inertia about its own axis")
    platform_mass: float = _spec("inertia", "kg", "positive", "moving platform with its payload")
    platform_com: tuple[float, float, float] = _spec(
        "inertia", "m", "finite3", "platform centre of mass in the platform frame")
    platform_inertia: tuple[float, float, float] = _spec(
        "inertia", "kg m^2", "inertia3",
        "platform principal inertias about its centre of mass, along the platform axes")
    # --- drive train --------------------------------------------------------------------------
    screw_lead: float = _spec("drive", "m/rev", "positive", "ball-screw lead")
    screw_efficiency: float = _spec("drive", "1", "fraction", "ball-screw forward efficiency")
    rotor_inertia: float = _spec("drive", "kg m^2", "nonnegative",
                                 "motor rotor plus screw inertia about the screw axis")
    motor_torque_constant: float = _spec("drive", "N m/A", "positive",
                                         "motor torque per amplifier output current")
    motor_continuous_torque: float = _spec("drive", "N m", "positive",
                                           "continuous stall torque (BMS465 AH)")
    motor_peak_torque: float = _spec("drive", "N m", "positive", "peak torque (BMS465 AH)")
    motor_max_speed: float = _spec("drive", "rad/s", "positive", "rated speed (BMS465 AH)")
    motor_back_emf_constant: float = _spec(
        "drive", "V s/rad", "positive",
        "back-EMF per motor speed; equals the torque constant in SI units (six-step drive)")
    motor_winding_resistance: float = _spec("drive", "ohm", "positive",
                                            "motor terminal resistance, line to line")
    amplifier_gain: float = _spec("drive", "A/V", "positive",
                                  "current-mode transconductance of the BA10 amplifier")
    amplifier_continuous_current: float = _spec("drive", "A", "positive",
                                                "continuous output current (BA10)")
    amplifier_peak_current: float = _spec("drive", "A", "positive",
                                          "peak output current (BA10): the current saturates here")
    amplifier_peak_time: float = _spec("drive", "s", "positive",
                                       "time the peak current may flow from cold before the "
                                       "amplifier folds back to its continuous current (I^2 t)")
    amplifier_bus_voltage: float = _spec("drive", "V", "positive",
                                         "DC bus of the amplifier's power stage: the largest "
                                         "voltage it can put across the motor")
    # --- friction (at the slider) -------------------------------------------------------------
    viscous_friction: float = _spec("friction", "N s/m", "nonnegative",
                                    "viscous friction of one slider (screw, nut, motor)")
    coulomb_friction: float = _spec("friction", "N", "nonnegative",
                                    "Coulomb (kinetic) friction of one slider")
    static_friction: float = _spec("friction", "N", "nonnegative",
                                   "breakaway friction of one slider (Stribeck model only)")
    stribeck_velocity: float = _spec("friction", "m/s", "positive",
                                     "Stribeck velocity (Stribeck model only)")
    # --- electronics --------------------------------------------------------------------------
    encoder_lines: int = _spec("electronics", "lines/rev", "count",
                               "motor encoder lines per revolution (counted x4)")
    encoder_counter_bits: int = _spec("electronics", "bit", "count",
                                      "PCL-833 counter width (wraps)")
    dac_bits: int = _spec("electronics", "bit", "count", "PCI-1720 DAC resolution")
    dac_range: float = _spec("electronics", "V", "positive",
                             "PCI-1720 bipolar output range +-dac_range")
    control_period: float = _spec("electronics", "s", "positive",
                                  "sampling period of the control loop")
    # --- environment --------------------------------------------------------------------------
    gravity: float = _spec("environment", "m/s^2", "positive", "local gravitational acceleration")
    # --- as built (optional: how the built robot differs from its drawing; per leg 0, 1, 2) ------
    leg_angle_offset: tuple[float, float, float] = _deviation(
        "rad", "finite3", "angle of each guide about z, from the drawing's", NO_OFFSET)
    base_radius_offset: tuple[float, float, float] = _deviation(
        "m", "finite3", "radius of each guide, from base_radius", NO_OFFSET)
    slider_height_offset: tuple[float, float, float] = _deviation(
        "m", "finite3", "height of each slider at its homing reference, above the drawing's "
        "(the encoders read the true position less this)", NO_OFFSET)
    rod_length_offset: tuple[float, float, float] = _deviation(
        "m", "finite3", "length of each rod, from rod_length", NO_OFFSET)
    platform_radius_offset: tuple[float, float, float] = _deviation(
        "m", "finite3", "radius of each sphere centre on the platform, from platform_radius",
        NO_OFFSET)
    carriage_mass_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each carriage's mass over carriage_mass", NO_FACTOR)
    rod_mass_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each rod's mass and inertias over rod_mass's", NO_FACTOR)
    rotor_inertia_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each drive's rotor inertia over rotor_inertia", NO_FACTOR)
    torque_constant_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each motor's torque and back-EMF constants over the nominal ones",
        NO_FACTOR)
    amplifier_gain_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each amplifier's transconductance over amplifier_gain", NO_FACTOR)
    viscous_friction_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each slider's viscous friction over viscous_friction", NO_FACTOR)
    dry_friction_factor: tuple[float, float, float] = _deviation(
        "1", "factor3", "each slider's Coulomb and breakaway friction over the nominal ones",
        NO_FACTOR)
    platform_mass_factor: float = _deviation(
        "1", "positive", "the built platform's mass and inertias over platform_mass's", 1.0)
    platform_com_offset: tuple[float, float, float] = _deviation(
        "m", "finite3", "the built platform's centre of mass, from platform_com (platform frame)",
        NO_OFFSET)

    # --- tolerance (optional: the bands commissioning is checked against) ------------------
    friction_tolerance: float = _tolerance(
        "share by which each slider's friction, as commissioned (its jog at 5 mm/s), may "
        "differ from this file's; beyond it `prs3 deploy` refuses the hardware file, and the "
        "sensing stop plans across it when no hardware file gives the friction", 0.3)
    gravity_tolerance: float = _tolerance(
        "share by which each slider's gravity voltage, as commissioned, may differ from the "
        "dynamic model's at the same pose (payload, drive gain)", 0.15)
    counts_per_mm_tolerance: float = _tolerance(
        "share by which the encoder counts per millimetre, measured against a ruler, may "
        "differ from this file's (encoder_lines, screw_lead)", 0.02)

    name: str = field(default="unnamed 3-PRS", compare=False)
    #: the serial or ID of the one robot this file describes ("": any robot of its drawing);
    #: `prs3 deploy` checks a hardware file's ``robot_id`` against it
    robot_id: str = field(default="", compare=False)
    meta: Mapping[str, ParamMeta] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        _validate(self)

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def default(cls) -> RobotParams:
        """The bundled robot file ``prs3_env/robot/files/upv_3prs.toml`` (paper + estimates)."""
        text = resources.files("prs3_env.robot.files").joinpath("upv_3prs.toml").read_text()
        return cls.from_toml_string(text, origin="upv_3prs.toml")

    @classmethod
    def default_as_built(cls) -> RobotParams:
        """The bundled robot as built, ``prs3_env/robot/files/upv_3prs_as_built.toml``: the
        bundled drawing with a seeded ``[as_built]`` scatter (:mod:`prs3_env.robot.as_built`).
        The environments simulate it by default; its :meth:`design` is :meth:`default`."""
        text = resources.files("prs3_env.robot.files").joinpath(
            "upv_3prs_as_built.toml").read_text()
        return cls.from_toml_string(text, origin="upv_3prs_as_built.toml")

    @classmethod
    def from_toml(cls, path: str | Path, allow_out_of_range: bool = False) -> RobotParams:
        """Load a robot file. Raises :class:`RobotParamsError` naming the first invalid field,
        also for a value outside the ``range`` its entry declares, unless
        ``allow_out_of_range``: then each such value gives a :class:`RobotRangeWarning`."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise RobotParamsError("robot file", f"cannot read {path}: {exc}") from exc
        return cls.from_toml_string(text, origin=str(path),
                                    allow_out_of_range=allow_out_of_range)

    @classmethod
    def from_toml_string(cls, text: str, origin: str = "<string>",
                         allow_out_of_range: bool = False,
                         check_ranges: bool = True) -> RobotParams:
        """A robot file's text (``origin``: where it came from, for messages); as
        :meth:`from_toml`. ``check_ranges=False`` skips the ranges: for the kit's own copies
        of a robot a process already holds (the bridge's supervisor and card server, a model
        or agent file's robot), whose values were judged when it was first loaded or made."""
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise RobotParamsError("robot file", f"{origin} is not valid TOML: {exc}") from exc
        return _from_document(cls, doc, origin, allow_out_of_range, check_ranges)

    def to_toml(self, path: str | Path) -> None:
        """Write this robot as a robot file (SI units) that :meth:`from_toml` reads back equal
        (a value set outside its declared range, e.g. by :meth:`replace`, is written as it is,
        with its range: the file then loads with ``allow_out_of_range=True``)."""
        Path(path).write_text(self.to_toml_string())

    def to_toml_string(self) -> str:
        lines = [
            "# prs3 robot file: every value in SI units, with its source",
            "# (paper | datasheet | estimate | measured | identified).",
            f'schema = "{SCHEMA}"',
            f"name = {_toml_str(self.name)}",
        ]
        if self.robot_id:
            lines.append(f"robot_id = {_toml_str(self.robot_id)}")
        section = None
        for f in physical_fields():
            if "neutral" in f.metadata and getattr(self, f.name) == f.metadata["neutral"]:
                continue  # a drawing's value of an optional [as_built] deviation
            if "default" in f.metadata and getattr(self, f.name) == f.metadata["default"]:
                continue  # an optional [tolerance] band at its default
            sec = f.metadata["section"]
            if sec != section:
                lines += ["", f"[{sec}]"]
                section = sec
            meta = self.meta.get(f.name, ParamMeta(note="set in code"))
            value = getattr(self, f.name)
            items = [f"value = {_toml_value(value)}", f"unit = {_toml_str(f.metadata['unit'])}",
                     f"source = {_toml_str(meta.source)}"]
            if meta.range is not None:
                low, high = (_toml_value(x) for x in meta.range)
                items.append(f"range = [{low}, {high}]")
            if meta.note:
                items.append(f"note = {_toml_str(meta.note)}")
            lines.append(f"{f.name} = {{ " + ", ".join(items) + " }")
        return "\n".join(lines) + "\n"

    def replace(self, **changes: Any) -> RobotParams:
        """A copy with some values changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # --- as built ----------------------------------------------------------------------------
    @property
    def is_as_built(self) -> bool:
        """True when the file describes a built robot that differs from its drawing."""
        return any(getattr(self, f.name) != f.metadata["neutral"] for f in as_built_fields())

    def design(self) -> RobotParams:
        """The drawing of this robot: every ``[as_built]`` deviation at its neutral value.

        This is what a user knows before identification and what controllers, observations and
        references use; the simulator builds the robot itself. The design of a file that is the
        design file plus an ``[as_built]`` section writes back exactly that design file.
        """
        neutral = {f.name: f.metadata["neutral"] for f in as_built_fields()}
        meta = {k: v for k, v in self.meta.items() if k not in neutral}
        return dataclasses.replace(self, **neutral, meta=meta)

    def leg_values(self, name: str) -> tuple[float, float, float]:
        """A per-leg value of the built robot [SI]: the nominal field combined with its
        ``[as_built]`` deviation (``base_radius``, ``rod_length``, ``platform_radius``,
        ``leg_angle``, ``carriage_mass``, ``rod_mass``, ``rotor_inertia``,
        ``motor_torque_constant``, ``motor_back_emf_constant``, ``amplifier_gain``,
        ``viscous_friction``, ``coulomb_friction``, ``static_friction``)."""
        th = [self.first_leg_angle + i * 2.0 * math.pi / 3.0 for i in range(3)]
        offsets = {"base_radius": ("base_radius", self.base_radius_offset),
                   "rod_length": ("rod_length", self.rod_length_offset),
                   "platform_radius": ("platform_radius", self.platform_radius_offset)}
        factors = {"carriage_mass": self.carriage_mass_factor,
                   "rod_mass": self.rod_mass_factor, "rotor_inertia": self.rotor_inertia_factor,
                   "motor_torque_constant": self.torque_constant_factor,
                   "motor_back_emf_constant": self.torque_constant_factor,
                   "amplifier_gain": self.amplifier_gain_factor,
                   "viscous_friction": self.viscous_friction_factor,
                   "coulomb_friction": self.dry_friction_factor,
                   "static_friction": self.dry_friction_factor}
        if name == "leg_angle":
            values = [a + d for a, d in zip(th, self.leg_angle_offset, strict=True)]
        elif name in offsets:
            base, delta = offsets[name]
            values = [getattr(self, base) + d for d in delta]
        elif name in factors:
            values = [getattr(self, name) * f for f in factors[name]]
        else:
            raise KeyError(f"{name!r} has no per-leg value; choose one of "
                           f"{['leg_angle', *offsets, *factors]}")
        return (float(values[0]), float(values[1]), float(values[2]))

    def file_hash(self) -> str:
        """SHA-256 (64 lowercase hex digits) of :meth:`to_toml_string`, the robot file's text.

        The text includes the robot's name and every value's source, range and note, so two
        robots with equal physical values but different provenance hash differently. Run logs,
        identified models and agent files record it to say which robot they belong to.
        """
        return hashlib.sha256(self.to_toml_string().encode("utf-8")).hexdigest()

    # --- derived quantities (not stored: they follow from the fields above) --------------------
    @property
    def slider_max(self) -> float:
        """Height of the revolute axis at the upper end stop [m]."""
        return self.slider_min + self.stroke

    @property
    def home_slider_position(self) -> float:
        """Slider position at the home pose: mid-stroke [m]."""
        return self.slider_min + 0.5 * self.stroke

    @property
    def home_rod_elevation(self) -> float:
        """Rod elevation above the base plane at the home pose [rad] (paper: about 2 pi / 5)."""
        return math.acos((self.base_radius - self.platform_radius) / self.rod_length)

    @property
    def home_pose(self) -> tuple[float, float, float]:
        """Home task pose (heave [m], roll [rad], pitch [rad]): sliders at mid-stroke, level."""
        radial = self.base_radius - self.platform_radius
        return (self.home_slider_position + math.sqrt(self.rod_length**2 - radial**2), 0.0, 0.0)

    @property
    def screw_ratio(self) -> float:
        """Motor angle per slider displacement, 2 pi / lead [rad/m]."""
        return 2.0 * math.pi / self.screw_lead

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at the slider, J_rotor (2 pi / lead)^2 [kg]."""
        return self.rotor_inertia * self.screw_ratio**2

    @property
    def slider_effective_mass(self) -> float:
        """The mass one slider's drive feels at the home pose, to first order [kg].

        Reflected rotor inertia + carriage + rod + a third of the platform: the diagonal of the
        mass matrix M(q) to within a few per cent (the rotor dominates it). For gain
        derivations; the dynamic model gives the exact M(q).
        """
        return (self.reflected_inertia + self.carriage_mass + self.rod_mass
                + self.platform_mass / 3.0)

    @property
    def force_per_current(self) -> float:
        """Slider force per amplifier current, k_t (2 pi / lead) eta [N/A]."""
        return self.motor_torque_constant * self.screw_ratio * self.screw_efficiency

    @property
    def force_per_volt(self) -> float:
        """Slider force per command volt below current saturation [N/V]."""
        return self.force_per_current * self.amplifier_gain

    @property
    def peak_force(self) -> float:
        """Slider force at the amplifier's peak current [N]."""
        return self.force_per_current * self.amplifier_peak_current

    @property
    def encoder_resolution(self) -> float:
        """Slider displacement per encoder count, lead / (4 lines) [m/count]."""
        return self.screw_lead / (4 * self.encoder_lines)

    @property
    def dac_lsb(self) -> float:
        """DAC step, 2 dac_range / 2^bits [V]."""
        return 2.0 * self.dac_range / (1 << self.dac_bits)


def physical_fields() -> tuple[dataclasses.Field, ...]:
    """The fields of :class:`RobotParams` that the robot file holds, in file order."""
    return tuple(f for f in fields(RobotParams) if "section" in f.metadata)


def as_built_fields() -> tuple[dataclasses.Field, ...]:
    """The optional ``[as_built]`` fields: deviations of the built robot from its drawing."""
    return tuple(f for f in physical_fields() if "neutral" in f.metadata)


# --- loading ------------------------------------------------------------------------------------

def _from_document(cls: type[RobotParams], doc: dict, origin: str,
                   allow_out_of_range: bool = False, check_ranges: bool = True) -> RobotParams:
    specs = {f.name: f for f in physical_fields()}
    schema = doc.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise RobotParamsError("schema", f"{origin} has schema {schema!r}; expected {SCHEMA!r}")
    name = doc.get("name", Path(origin).stem)
    robot_id = doc.get("robot_id", "")
    if not isinstance(robot_id, str):
        raise RobotParamsError("robot_id", f"must be a string (the robot's serial or ID), got "
                                           f"{robot_id!r}")
    values: dict[str, Any] = {}
    meta: dict[str, ParamMeta] = {}
    for key, section in doc.items():
        if key in ("schema", "name", "robot_id"):
            continue
        if not isinstance(section, dict):
            raise RobotParamsError(key, f"unexpected top-level value in {origin}; "
                                        "values belong in sections such as [geometry]")
        for fname, entry in section.items():
            if fname not in specs:
                hint = difflib.get_close_matches(fname, specs, n=1)
                extra = f"; did you mean {hint[0]!r}?" if hint else ""
                raise RobotParamsError(fname, f"unknown field in [{key}] of {origin}{extra}")
            spec = specs[fname]
            if spec.metadata["section"] != key:
                raise RobotParamsError(
                    fname, f"belongs in [{spec.metadata['section']}], found in [{key}]")
            values[fname], meta[fname] = _parse_entry(fname, entry, spec)
    for fname, spec in specs.items():
        if fname not in values and "neutral" not in spec.metadata \
                and "default" not in spec.metadata:
            raise RobotParamsError(
                fname, f"missing from {origin} (expected in [{spec.metadata['section']}], "
                       f"unit {spec.metadata['unit']!r})")
    robot = cls(**values, name=str(name), robot_id=robot_id, meta=meta)  # validates
    for fname, problem in out_of_range(robot) if check_ranges else ():
        if not allow_out_of_range:
            raise RobotParamsError(fname, f"{problem} in {origin}: correct the value (or its "
                                          "range), or load it anyway with "
                                          "allow_out_of_range=True (on the command line: "
                                          "--allow-out-of-range)")
        warnings.warn(RobotRangeWarning(f"{fname}: {problem} in {origin}"), stacklevel=4)
    return robot


def out_of_range(robot: RobotParams) -> list[tuple[str, str]]:
    """The values of ``robot`` outside the ranges their entries declare (SI units, bounds
    included), in field order: (field, what is wrong). A robot loaded from a file has none
    unless it was loaded with ``allow_out_of_range``; one changed by :meth:`~RobotParams.
    replace` or fitted (``prs3 identify --robot-out``) may."""
    problems = []
    for f in physical_fields():
        meta = robot.meta.get(f.name)
        if meta is None or meta.range is None:
            continue
        low, high = meta.range
        value = getattr(robot, f.name)
        if all(low <= x <= high for x in (value if isinstance(value, tuple) else (value,))):
            continue
        unit = f.metadata["unit"]
        unit = "" if unit == "1" else f" {unit}"          # a ratio has no unit to print
        problems.append((f.name, f"{value!r}{unit} lies outside its declared range "
                                 f"[{low:g}, {high:g}]{unit}"))
    return problems


def _parse_entry(fname: str, entry: Any, spec: dataclasses.Field) -> tuple[Any, ParamMeta]:
    if not isinstance(entry, dict):
        raise RobotParamsError(
            fname, "must be a table { value = ..., unit = ..., source = ... }, "
                   f"got {entry!r}")
    unknown = set(entry) - {"value", "unit", "source", "range", "note"}
    if unknown:
        raise RobotParamsError(fname, f"unknown keys {sorted(unknown)}")
    for key in ("value", "unit", "source"):
        if key not in entry:
            raise RobotParamsError(fname, f"has no {key!r}")
    si_unit = spec.metadata["unit"]
    unit = entry["unit"]
    if unit == si_unit:
        factor = 1.0
    elif unit in _UNIT_FACTORS.get(si_unit, {}):
        factor = _UNIT_FACTORS[si_unit][unit]
    else:
        accepted = [si_unit, *_UNIT_FACTORS.get(si_unit, {})]
        raise RobotParamsError(fname, f"unit {unit!r} not accepted; use one of {accepted}")
    source = entry["source"]
    if source not in SOURCES:
        raise RobotParamsError(fname, f"source {source!r} must be one of {list(SOURCES)}")
    value = _convert(fname, entry["value"], factor, spec.metadata["check"])
    rng = entry.get("range")
    if rng is not None:
        if (not isinstance(rng, list) or len(rng) != 2
                or not all(isinstance(x, int | float) for x in rng)):
            raise RobotParamsError(fname, f"range must be [low, high], got {rng!r}")
        rng = (float(rng[0]) * factor, float(rng[1]) * factor)
    return value, ParamMeta(source=source, range=rng, note=str(entry.get("note", "")))


def _convert(fname: str, raw: Any, factor: float, check: str) -> Any:
    if check == "count":
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise RobotParamsError(fname, f"must be an integer, got {raw!r}")
        return raw
    if check in ("finite3", "inertia3", "factor3"):
        if (not isinstance(raw, list) or len(raw) != 3
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in raw)):
            raise RobotParamsError(fname, f"must be a list of three numbers, got {raw!r}")
        return tuple(float(x) * factor for x in raw)
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise RobotParamsError(fname, f"must be a number, got {raw!r}")
    return float(raw) * factor


# --- validation ---------------------------------------------------------------------------------

def _validate(p: RobotParams) -> None:
    for f in physical_fields():
        value = getattr(p, f.name)
        check = f.metadata["check"]
        unit = f.metadata["unit"]
        if check == "count":
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise RobotParamsError(f.name, f"must be a positive integer, got {value!r}")
            continue
        triple = check in ("finite3", "inertia3", "factor3")
        items = value if triple else (value,)
        if triple and len(items) != 3:
            raise RobotParamsError(f.name, f"must have three components, got {value!r}")
        for x in items:
            if not isinstance(x, int | float) or isinstance(x, bool) or not math.isfinite(x):
                raise RobotParamsError(f.name, f"must be a finite number, got {x!r}")
        if check in ("positive", "inertia3", "factor3") and min(items) <= 0.0:
            raise RobotParamsError(f.name, f"must be positive, got {value!r} {unit}")
        if check == "nonnegative" and value < 0.0:
            raise RobotParamsError(f.name, f"must not be negative, got {value!r} {unit}")
        if check == "fraction" and not 0.0 < value <= 1.0:
            raise RobotParamsError(f.name, f"must lie in (0, 1], got {value!r}")
        if check == "share" and not 0.0 <= value < 1.0:
            raise RobotParamsError(f.name, f"must lie in [0, 1) (a share of the value it "
                                           f"bounds), got {value!r}")
    _validate_relations(p)


def _validate_relations(p: RobotParams) -> None:
    if p.platform_radius >= p.base_radius:
        raise RobotParamsError(
            "platform_radius",
            f"{p.platform_radius} m is not smaller than base_radius {p.base_radius} m: a platform "
            "as wide as the base puts the rods vertical or outward, outside this kit's model")
    radial = p.base_radius - p.platform_radius
    if p.rod_length <= radial:
        raise RobotParamsError(
            "rod_length", f"{p.rod_length} m is too short to reach from the guides to the "
                          f"platform (base_radius - platform_radius = {radial} m)")
    if not p.rod_elevation_min < p.rod_elevation_max <= math.pi:
        raise RobotParamsError(
            "rod_elevation_max", f"need rod_elevation_min ({p.rod_elevation_min}) < "
                                 f"rod_elevation_max ({p.rod_elevation_max}) <= pi rad")
    home = p.home_rod_elevation
    if not p.rod_elevation_min < home < p.rod_elevation_max:
        raise RobotParamsError(
            "rod_elevation_min",
            f"the home rod elevation {home:.4f} rad lies outside the joint limits "
            f"[{p.rod_elevation_min}, {p.rod_elevation_max}] rad")
    if p.spherical_joint_max_angle <= math.pi / 2 - home:
        raise RobotParamsError(
            "spherical_joint_max_angle",
            f"{p.spherical_joint_max_angle} rad is smaller than the home angle "
            f"{math.pi / 2 - home:.4f} rad between rod and platform normal")
    if p.rod_com_distance > p.rod_length:
        raise RobotParamsError("rod_com_distance",
                               f"{p.rod_com_distance} m lies beyond the rod ({p.rod_length} m)")
    if p.rod_inertia_axial > 2.0 * p.rod_inertia_transverse:
        raise RobotParamsError("rod_inertia_axial",
                               "violates the triangle inequality with rod_inertia_transverse")
    a, b, c = p.platform_inertia
    if a + b < c or b + c < a or a + c < b:
        raise RobotParamsError("platform_inertia",
                               f"{p.platform_inertia} violates the triangle inequality")
    if p.motor_peak_torque < p.motor_continuous_torque:
        raise RobotParamsError("motor_peak_torque", "is smaller than motor_continuous_torque")
    if p.amplifier_peak_current < p.amplifier_continuous_current:
        raise RobotParamsError("amplifier_peak_current",
                               "is smaller than amplifier_continuous_current")
    if p.static_friction < p.coulomb_friction:
        raise RobotParamsError("static_friction", "is smaller than coulomb_friction")
    ratio = p.motor_back_emf_constant / p.motor_torque_constant
    if not 2.0 / 3.0 <= ratio <= 1.5:
        raise RobotParamsError(
            "motor_back_emf_constant",
            f"{p.motor_back_emf_constant} V s/rad is not consistent with motor_torque_constant "
            f"{p.motor_torque_constant} N m/A: both are the motor's flux linkage and agree to "
            "within the winding convention (a ratio between 2/3 and 3/2)")
    _validate_as_built(p)
    if p.encoder_counter_bits > 63 or p.dac_bits > 24:
        raise RobotParamsError("encoder_counter_bits" if p.encoder_counter_bits > 63
                               else "dac_bits", "is implausibly large")


def _validate_as_built(p: RobotParams) -> None:
    """An as-built deviation is small: machining and assembly tolerances, not another robot."""
    limits = {"leg_angle_offset": (0.02, "rad"), "base_radius_offset": (0.02 * p.base_radius, "m"),
              "slider_height_offset": (0.02 * p.stroke, "m"),
              "rod_length_offset": (0.02 * p.rod_length, "m"),
              "platform_radius_offset": (0.02 * p.platform_radius, "m"),
              "platform_com_offset": (0.1 * p.platform_radius, "m")}
    for name, (limit, unit) in limits.items():
        worst = max(abs(x) for x in getattr(p, name))
        if worst > limit:
            raise RobotParamsError(name, f"deviation {worst:.4g} {unit} is more than an as-built "
                                         f"tolerance ({limit:.4g} {unit}): change the nominal "
                                         "value instead")
    for f in as_built_fields():
        if f.metadata["check"] in ("factor3", "positive"):
            values = getattr(p, f.name)
            values = values if isinstance(values, tuple) else (values,)
            if not all(0.5 <= v <= 2.0 for v in values):
                raise RobotParamsError(f.name, f"factors {values} lie outside [0.5, 2]: an "
                                               "as-built deviation is small; change the "
                                               "nominal value instead")


# --- TOML writing (tomllib reads only) ---------------------------------------------------------

def _toml_str(s: str) -> str:
    """A TOML basic string: JSON's escapes (quote, backslash, control characters) are TOML's."""
    return json.dumps(s)


def _toml_value(v: Any) -> str:
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    return repr(float(v))
