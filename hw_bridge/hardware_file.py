"""The hardware file: what commissioning found on a robot's cards, which ``prs3 deploy`` needs.

A data-only TOML file (schema :data:`SCHEMA`): when, for which robot file and on which robot
(``robot_id``, the serial or ID the operator gave) it was made, the PCI-1720 found (bus
address, vendor and device, I/O BAR, board ID, range read-back) and the PCL-833's base
address, and per axis what the jogs measured: the DAC channel and the encoder channel that
moved, the encoder's sign, the breakaway, gravity and friction voltages, counts per
millimetre; plus every problem found and whether all checks passed.

Deploy does not trust the file's verdict alone: :func:`load_checked` checks every value
again against the robot file (:func:`value_problems`): the channels one to one, the encoder
and drive signs, the counts per millimetre within ``counts_per_mm_tolerance``, each gravity
voltage within ``gravity_tolerance`` of the dynamic model's at the jog's pose, each friction
within ``friction_tolerance`` of the robot file's (the band the sensing stop's plan is
tested to land across, docs/hardware.md); then the robot file's hash, the cards' addresses
and the robot's ID. A mismatch is refused with the field, its value, the band and the fix.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hw_bridge.motion import MEASURED_FRICTION_TOLERANCE, model_for, rest_positions
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

SCHEMA = "prs3-hardware/2"
#: the schemas before this one (refused: commission again)
OLD_SCHEMAS = ("prs3-hardware/1",)


class HardwareFileError(ValueError):
    """A hardware file is missing, malformed, or does not fit the run asked for."""


@dataclass
class AxisReport:
    """What the jogs of one DAC channel found (SI units; NaN: not measured).

    dac_channel; encoder_channel: the counter that moved (-1: none); encoder_sign: +1 when its
    count rose as the slider rose off its stop, -1 when it fell (inverted); lift_volts [V]:
    the command that lifted the slider (negative: the drive is wired the wrong way round);
    breakaway_volts [V]: where the open-loop ramp first moved it; gravity_volts,
    friction_volts [V]: half sum and half difference of the mean commands rising and lowering
    at ``jog_speed``; model_gravity_volts [V]: the dynamic model's gravity voltage at the same
    pose; counts_per_mm, expected_counts_per_mm: measured (encoder counts over the ruler's
    travel) and the robot file's; jog_height [m]: how far the jog lifted the slider off its
    lower stop (where the gravity voltage is measured); passed: no problem on this axis.
    """

    dac_channel: int
    encoder_channel: int = -1
    encoder_sign: int = 0
    lift_volts: float = math.nan
    breakaway_volts: float = math.nan
    gravity_volts: float = math.nan
    friction_volts: float = math.nan
    model_gravity_volts: float = math.nan
    jog_speed: float = math.nan
    counts_per_mm: float = math.nan
    expected_counts_per_mm: float = math.nan
    jog_height: float = math.nan
    passed: bool = False


@dataclass
class HardwareReport:
    """The whole hardware file."""

    robot_hash: str
    created: str
    backend: str
    robot_id: str = ""
    pci_bdf: str = ""
    pci_vendor: int = 0
    pci_device: int = 0
    pci_io_bar: list[int] = field(default_factory=list)
    pci_resource: str = ""
    pci_board_id: int = -1
    pci_range_readback: int = -1
    pcl_base: int = 0
    axes: list[AxisReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.problems and len(self.axes) == 3 and all(a.passed for a in self.axes)

    # --- file ---------------------------------------------------------------------------
    def to_toml(self) -> str:
        """The report as a hardware file (TOML written by ``tomli_w``, data only)."""
        import tomli_w

        doc: dict[str, Any] = {"schema": SCHEMA, "passed": self.passed}
        doc.update((f.name, getattr(self, f.name)) for f in fields(self) if f.name != "axes")
        doc["axes"] = [asdict(axis) for axis in self.axes]
        return ("# prs3 hardware file, written by `prs3 commission` (data only)\n"
                + tomli_w.dumps(doc))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml())

    @classmethod
    def load(cls, path: str | Path) -> HardwareReport:
        try:
            doc = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise HardwareFileError(f"cannot read the hardware file {path}: {exc}") from exc
        if doc.get("schema") in OLD_SCHEMAS:
            raise HardwareFileError(f"{path} has schema {doc.get('schema')!r}, written before "
                                    "deploy checked each value and the robot's ID: commission "
                                    "again (prs3 commission --robot-id ID)")
        if doc.get("schema") != SCHEMA:
            raise HardwareFileError(f"{path} is not a prs3 hardware file (schema "
                                    f"{doc.get('schema')!r}, expected {SCHEMA!r})")
        known = {f.name for f in fields(AxisReport)}
        axes = []
        for i, a in enumerate(doc.pop("axes", [])):
            if set(a) - known:
                raise HardwareFileError(f"{path}: axes[{i}]: unknown fields "
                                        f"{sorted(set(a) - known)}")
            axes.append(AxisReport(**_floats(a)))
        doc.pop("schema")
        doc.pop("passed", None)
        names = {f.name for f in fields(cls)}
        unknown = set(doc) - names
        if unknown:
            raise HardwareFileError(f"{path}: unknown fields {sorted(unknown)}")
        return cls(**doc, axes=axes)

    def friction_scale(self, params: RobotParams, axis: AxisReport) -> float:
        """One slider's friction over the robot file's at the jog's speed (NaN when the jog
        measured none)."""
        values = (axis.gravity_volts, axis.friction_volts, axis.jog_speed)
        if not all(math.isfinite(v) for v in values) or axis.jog_speed <= 0.0:
            return math.nan
        return jog_friction(params, axis.gravity_volts, axis.friction_volts) / \
            friction_at(params, axis.jog_speed)

    def friction_scales(self, params: RobotParams) -> tuple[float, float, float]:
        """Each slider's friction over the robot file's, from its jog (:func:`jog_friction`
        against the robot file's friction at the jog's speed). Raises
        :class:`HardwareFileError` when an axis has no friction measured."""
        scales = []
        for axis in sorted(self.axes, key=lambda a: a.dac_channel):
            scale = self.friction_scale(params, axis)
            if not math.isfinite(scale):
                raise HardwareFileError(f"axis {axis.dac_channel}: no friction measured "
                                        "(gravity_volts, friction_volts, jog_speed)")
            scales.append(scale)
        if len(scales) != 3:
            raise HardwareFileError(f"{len(scales)} axes in the hardware file, not 3")
        return (scales[0], scales[1], scales[2])

    def check_for(self, params: RobotParams, pcl_base: int,
                  pci_resource: str | None = None, robot_id: str | None = None,
                  require_id: bool = False) -> None:
        """Raise :class:`HardwareFileError` unless this file says the checks passed, for this
        robot file, these cards, this robot (``robot_id``, else the robot file's: an ID to
        check against is needed when ``require_id``), and every value lies within the robot
        file's bands (:func:`value_problems`)."""
        if not self.passed:
            raise HardwareFileError("commissioning found problems: " + "; ".join(
                self.problems or [f"axis {a.dac_channel} failed" for a in self.axes
                                  if not a.passed]))
        if self.robot_hash != params.file_hash():
            raise HardwareFileError("the hardware file was made for another robot file "
                                    "(its hash differs): commission again")
        if self.pcl_base != pcl_base:
            raise HardwareFileError(f"the hardware file found the PCL-833 at 0x{self.pcl_base:X}"
                                    f", not at --pcl-base 0x{pcl_base:X}")
        if pci_resource is not None and self.pci_resource and pci_resource != self.pci_resource:
            raise HardwareFileError(f"the hardware file found the PCI-1720 at "
                                    f"{self.pci_resource}, not at {pci_resource}")
        expected = robot_id or params.robot_id
        if expected and self.robot_id != expected:
            whose = "--robot-id" if robot_id else "the robot file's robot_id"
            raise HardwareFileError(f"robot_id = {self.robot_id!r}: the hardware file was "
                                    f"commissioned on another robot than {expected!r} "
                                    f"({whose}): commission this one (prs3 commission "
                                    f"--robot-id {expected})")
        if require_id and not expected:
            raise HardwareFileError(f"which robot is this? The hardware file was commissioned "
                                    f"on {self.robot_id!r}: give the ID on the robot's label "
                                    "(--robot-id), or robot_id in the robot file")
        problems = [text for _, text in value_problems(self, params)]
        if problems:
            raise HardwareFileError("; ".join(problems))


def friction_at(params: RobotParams, speed: float) -> float:
    """The robot file's friction force [N] of a slider sliding at ``speed`` [m/s] (> 0): the
    Stribeck curve from breakaway to Coulomb friction, plus the viscous friction."""
    return (params.coulomb_friction + (params.static_friction - params.coulomb_friction)
            * math.exp(-(speed / params.stribeck_velocity) ** 2)
            + params.viscous_friction * speed)


def _band(value: float, centre: float, share: float) -> bool:
    """``value`` within ``share`` of ``centre`` (relative, both sides; edges included)."""
    return math.isfinite(value) and abs(value / centre - 1.0) <= share + 1e-9


RECOMMISSION = "recommission (prs3 commission)"


def value_problems(report: HardwareReport, params: RobotParams,
                   model: DynamicModel | None = None) -> list[tuple[int | None, str]]:
    """Every value of ``report`` outside what the robot file ``params`` allows, as (axis or
    None, message naming the field, its value, the band and the fix); empty when all fit.

    The channels one to one (DAC channel i moves encoder i), the encoder counting up and the
    drive lifting on a positive command; counts per millimetre (when a ruler measured them)
    within ``counts_per_mm_tolerance`` of the robot file's; each slider's gravity force as the
    jog measured it (:func:`jog_gravity`) within ``gravity_tolerance`` of the dynamic model's
    (``model``, default the bridge's, :func:`hw_bridge.motion.model_for`) at the jog's pose;
    each slider's friction at
    the jog's speed (:func:`jog_friction`) within ``friction_tolerance`` of the robot file's
    (:func:`friction_at`)."""
    p = params
    model = model_for(p, model)
    out: list[tuple[int | None, str]] = []
    channels = sorted(a.dac_channel for a in report.axes)
    if channels != [0, 1, 2]:
        out.append((None, f"axes: DAC channels {channels} measured, not one each of [0, 1, 2]: "
                          f"{RECOMMISSION}"))
        return out
    expected_cpm = 1e-3 / p.encoder_resolution
    for a in sorted(report.axes, key=lambda x: x.dac_channel):
        i = a.dac_channel
        name = f"axis {i}"
        if a.encoder_channel != i:
            out.append((i, f"{name} encoder_channel = {a.encoder_channel}: DAC channel {i} must "
                           f"move encoder {i}; check the cabling, then {RECOMMISSION}"))
        if a.encoder_sign != 1:
            out.append((i, f"{name} encoder_sign = {a.encoder_sign:+d}: the count must rise as "
                           f"the slider rises (+1); swap the encoder's A and B, then "
                           f"{RECOMMISSION}"))
        if not (math.isfinite(a.lift_volts) and a.lift_volts > 0.0):
            out.append((i, f"{name} lift_volts = {a.lift_volts:+.3f} V: a positive command must "
                           f"lift the slider; check the drive's wiring, then {RECOMMISSION}"))
        if not math.isclose(a.expected_counts_per_mm, expected_cpm, rel_tol=1e-9):
            out.append((i, f"{name} expected_counts_per_mm = {a.expected_counts_per_mm:.1f}: "
                           f"the robot file gives {expected_cpm:.1f} (encoder_lines, "
                           f"screw_lead); {RECOMMISSION}"))
        if not math.isnan(a.counts_per_mm) and not _band(a.counts_per_mm, expected_cpm,
                                                         p.counts_per_mm_tolerance):
            out.append((i, f"{name} counts_per_mm = {a.counts_per_mm:.1f}: outside "
                           f"{expected_cpm * (1 - p.counts_per_mm_tolerance):.1f}-"
                           f"{expected_cpm * (1 + p.counts_per_mm_tolerance):.1f} (the robot "
                           f"file's {expected_cpm:.1f}, counts_per_mm_tolerance = "
                           f"{p.counts_per_mm_tolerance:g}): check encoder_lines and "
                           f"screw_lead, then {RECOMMISSION}"))
        if not (math.isfinite(a.jog_height) and 0.0 < a.jog_height < p.stroke):
            out.append((i, f"{name} jog_height = {a.jog_height} m: not a lift within the "
                           f"stroke ({p.stroke} m); {RECOMMISSION}"))
            continue
        q_top = np.array(rest_positions(p), dtype=float)
        q_top[i] += a.jog_height
        model_gravity = float(model.gravity(q_top)[i])
        gravity = jog_gravity(p, a.gravity_volts, a.friction_volts)
        if not _band(gravity, model_gravity, p.gravity_tolerance):
            least, most = (model_gravity * (1.0 + x * p.gravity_tolerance) for x in (-1, 1))
            out.append((i, f"{name} gravity_volts = {a.gravity_volts:+.4f} V: a gravity force "
                           f"of {gravity:.1f} N, outside {least:.1f}-{most:.1f} N (the dynamic "
                           f"model's {model_gravity:.1f} N {a.jog_height * 1e3:g} mm above the "
                           f"stop, gravity_tolerance = {p.gravity_tolerance:g}): {RECOMMISSION};"
                           " if the jog finds it again, the payload or the drive's gain differs "
                           "from the robot file's (identify the robot: prs3 identify)"))
        scale = report.friction_scale(p, a)
        low, high = 1.0 - p.friction_tolerance, 1.0 + p.friction_tolerance
        if not _band(scale, 1.0, p.friction_tolerance):
            nominal = friction_at(p, a.jog_speed) if a.jog_speed > 0 else math.nan
            out.append((i, f"{name} friction_volts = {a.friction_volts:.4f} V: a friction "
                           f"{scale:.2f} times the robot file's ({scale * nominal:.1f} N "
                           f"against {nominal:.1f} N at {a.jog_speed * 1e3:g} mm/s), outside "
                           f"the band {low:.2f}-{high:.2f} (friction_tolerance = "
                           f"{p.friction_tolerance:g}) the sensing stop lands across: "
                           f"{RECOMMISSION}; if the jog finds it again, identify the "
                           "friction (prs3 identify) and correct the robot file's [friction]"))
    return out


def load_checked(path: str | Path, params: RobotParams, pcl_base: int,
                 pci_resource: str | None = None, robot_id: str | None = None,
                 require_id: bool = False) -> HardwareReport:
    """The hardware file at ``path``, checked (:meth:`HardwareReport.check_for`) for the
    robot file ``params``, the PCL-833 at ``pcl_base``, the PCI-1720 at ``pci_resource`` and
    the robot ``robot_id``. Raises :class:`HardwareFileError` naming what does not fit."""
    report = HardwareReport.load(path)
    report.check_for(params, pcl_base, pci_resource, robot_id, require_id)
    return report


def sensing_friction(params: RobotParams, report: HardwareReport | None
                     ) -> tuple[tuple[float, float, float], float]:
    """What the sensing stop plans on (``MotionConfig.friction_scale`` and
    ``friction_tolerance``): each slider's friction as a checked hardware file gives it,
    within :data:`~hw_bridge.motion.MEASURED_FRICTION_TOLERANCE`; without one, the robot
    file's friction within its ``friction_tolerance``."""
    if report is None:
        return (1.0, 1.0, 1.0), params.friction_tolerance
    return report.friction_scales(params), MEASURED_FRICTION_TOLERANCE


def _floats(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (float(v) if isinstance(v, float) else v) for k, v in d.items()}


def _jog_gains(params: RobotParams) -> tuple[float, float]:
    """Volts per newton of the mean command rising (``a``) and lowering (``b``) against a
    slider's load (:func:`jog_friction`)."""
    eta = params.screw_efficiency
    return 1.0 / params.force_per_volt, eta / ((2.0 - eta) * params.force_per_volt)


def jog_gravity(params: RobotParams, gravity_volts: float, friction_volts: float) -> float:
    """A slider's gravity force [N] from its jog's gravity and friction voltages [V]: rising
    the command is ``a (G + f)``, lowering ``b (G - f)`` (:func:`jog_friction`); solved for
    ``G``."""
    a, b = _jog_gains(params)
    up, down = gravity_volts + friction_volts, gravity_volts - friction_volts
    return 0.5 * (up / a + down / b)


def jog_friction(params: RobotParams, gravity_volts: float, friction_volts: float) -> float:
    """A slider's friction force [N] from its jog's gravity and friction voltages [V] (half the
    sum and half the difference of the mean commands rising and lowering at one speed). The
    screw's loss acts on the motor's force ``F`` (``force_per_volt`` counts the efficiency
    ``eta`` already): rising ``eta F = G + f``, lowering ``(2 - eta) F = G - f``, so the two
    commands are ``a (G + f)`` and ``b (G - f)`` with ``a = 1 / force_per_volt`` and
    ``b = eta / ((2 - eta) force_per_volt)``; solved for ``f``."""
    a, b = _jog_gains(params)
    total, difference = 2.0 * gravity_volts, 2.0 * friction_volts
    return ((a + b) * difference - (a - b) * total) / (4.0 * a * b)
