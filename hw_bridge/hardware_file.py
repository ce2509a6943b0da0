"""The hardware file: what commissioning found on a robot's cards, which ``prs3 deploy`` needs.

A data-only TOML file (schema :data:`SCHEMA`): when and for which robot file it was made, the
PCI-1720 found (bus address, vendor and device, I/O BAR, board ID, range read-back) and the
PCL-833's base address, and per axis what the jogs measured: the DAC channel and the encoder
channel that moved, the encoder's sign, the breakaway, gravity and friction voltages, counts
per millimetre; plus every problem found and whether all checks passed.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from prs3_env.robot.params import RobotParams

SCHEMA = "prs3-hardware/1"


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
    travel) and the robot file's; passed: no problem on this axis.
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
    passed: bool = False


@dataclass
class HardwareReport:
    """The whole hardware file."""

    robot_hash: str
    created: str
    backend: str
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
        lines = ["# prs3 hardware file, written by `prs3 commission` (data only)",
                 f'schema = "{SCHEMA}"', f"passed = {str(self.passed).lower()}"]
        for f in fields(self):
            if f.name not in ("axes",):
                lines.append(f"{f.name} = {_value(getattr(self, f.name))}")
        for axis in self.axes:
            lines += ["", "[[axes]]"]
            lines += [f"{k} = {_value(v)}" for k, v in asdict(axis).items()]
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml())

    @classmethod
    def load(cls, path: str | Path) -> HardwareReport:
        try:
            doc = tomllib.loads(Path(path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise HardwareFileError(f"cannot read the hardware file {path}: {exc}") from exc
        if doc.get("schema") != SCHEMA:
            raise HardwareFileError(f"{path} is not a prs3 hardware file (schema "
                                    f"{doc.get('schema')!r}, expected {SCHEMA!r})")
        axes = [AxisReport(**_floats(a)) for a in doc.pop("axes", [])]
        doc.pop("schema")
        doc.pop("passed", None)
        names = {f.name for f in fields(cls)}
        unknown = set(doc) - names
        if unknown:
            raise HardwareFileError(f"{path}: unknown fields {sorted(unknown)}")
        return cls(**doc, axes=axes)

    def friction_scales(self, params: RobotParams) -> tuple[float, float, float]:
        """Each slider's friction over the robot file's, from its jog (:func:`jog_friction`
        against the robot file's friction at the jog's speed). Raises
        :class:`HardwareFileError` when an axis has no friction measured."""
        scales = []
        for axis in sorted(self.axes, key=lambda a: a.dac_channel):
            values = (axis.gravity_volts, axis.friction_volts, axis.jog_speed)
            if not all(math.isfinite(v) for v in values):
                raise HardwareFileError(f"axis {axis.dac_channel}: no friction measured "
                                        "(gravity_volts, friction_volts, jog_speed)")
            v = axis.jog_speed
            expected = (params.coulomb_friction + (params.static_friction
                                                   - params.coulomb_friction)
                        * math.exp(-(v / params.stribeck_velocity) ** 2)
                        + params.viscous_friction * v)
            scales.append(jog_friction(params, axis.gravity_volts, axis.friction_volts)
                          / expected)
        if len(scales) != 3:
            raise HardwareFileError(f"{len(scales)} axes in the hardware file, not 3")
        return (scales[0], scales[1], scales[2])

    def check_for(self, params: RobotParams, pcl_base: int,
                  pci_resource: str | None = None) -> None:
        """Raise :class:`HardwareFileError` unless this file says the checks passed, for this
        robot file, these cards."""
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


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def _floats(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (float(v) if isinstance(v, float) else v) for k, v in d.items()}


def jog_friction(params: RobotParams, gravity_volts: float, friction_volts: float) -> float:
    """A slider's friction force [N] from its jog's gravity and friction voltages [V] (half the
    sum and half the difference of the mean commands rising and lowering at one speed). The
    screw's loss acts on the motor's force ``F`` (``force_per_volt`` counts the efficiency
    ``eta`` already): rising ``eta F = G + f``, lowering ``(2 - eta) F = G - f``, so the two
    commands are ``a (G + f)`` and ``b (G - f)`` with ``a = 1 / force_per_volt`` and
    ``b = eta / ((2 - eta) force_per_volt)``; solved for ``f``."""
    eta = params.screw_efficiency
    a = 1.0 / params.force_per_volt
    b = eta / ((2.0 - eta) * params.force_per_volt)
    total, difference = 2.0 * gravity_volts, 2.0 * friction_volts
    return ((a + b) * difference - (a - b) * total) / (4.0 * a * b)
