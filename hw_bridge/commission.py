"""Commissioning the cards and the drives before the first run (``prs3 commission``).

1. **PCI-1720**: found in sysfs by its vendor and device IDs (13fe:1720), its BAR 2 an I/O
   BAR; then, on the card itself, the safe start and the range register read back +-10 V.
2. **PCL-833**: the base address restricted to the ISA I/O range and its 16-byte alignment; a
   card that reads 0xFF on every one of its 16 ports is absent (a wrong base address, the
   switches set elsewhere); its counters must read 0 after a reset.
3. **Each axis**, with the platform resting on its lower stops and at most ``max_volts`` (1 V):
   an open-loop ramp on one DAC channel, the others at 0 V, until an encoder moves. From the
   lower stops a slider can only rise, so the encoder that moved gives the channel mapping, the
   sign of its count change the encoder's sign, a slider lifted only by a negative command an
   inverted drive. An axis that passes is then lifted by ``jog_height`` and lowered again at
   ``jog_speed``, closed loop on its own encoder: the mean commands while rising and lowering
   give its gravity voltage (half their sum) and friction voltage (half their difference), and
   the travel its counts per millimetre, against a ruler (the emulated plant, or the operator
   with a dial gauge).
4. **The bands**: what the jogs measured, against the robot file's ``[tolerance]`` bands
   (:func:`hw_bridge.hardware_file.value_problems`, which deploy applies again); the report
   names the robot (``robot_id``, the serial or ID the operator gives).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hw_bridge.cards import PCI1720, PCL833, CardError, check_isa_base
from hw_bridge.hardware_file import AxisReport, HardwareReport, value_problems
from hw_bridge.motion import model_for, rest_positions
from hw_bridge.observer import SliderObserver
from hw_bridge.servo import JointMove, ServoGains, SliderServo
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.params import RobotParams

VENDOR_ADVANTECH = 0x13FE
DEVICE_PCI1720 = 0x1720
IORESOURCE_IO = 0x100
#: encoder counts that make a move (50 um at 2.5 um per count)
MOVE_COUNTS = 20


class CommissionError(RuntimeError):
    """A card is not there or not what it should be; the message says what to check."""


@dataclass(frozen=True)
class PciDevice:
    """A PCI function found in sysfs: bus address, IDs, its BAR 2 (start, end) and file."""

    bdf: str
    vendor: int
    device: int
    bar2: tuple[int, int, int]          # start, end, flags
    resource: str


def find_pci_devices(root: str | Path = "/sys/bus/pci/devices") -> list[PciDevice]:
    """Every PCI function under ``root`` with its BAR 2 (empty list when there is none)."""
    out = []
    for d in sorted(Path(root).glob("*")):
        try:
            vendor = int((d / "vendor").read_text(), 16)
            device = int((d / "device").read_text(), 16)
            bars = (d / "resource").read_text().split("\n")
        except (OSError, ValueError):
            continue
        words = bars[2].split() if len(bars) > 2 else []
        bar2 = (int(words[0], 16), int(words[1], 16), int(words[2], 16)) if len(words) == 3 \
            else (0, 0, 0)
        out.append(PciDevice(d.name, vendor, device, bar2, str(d / "resource2")))
    return out


def probe_pci1720(root: str | Path = "/sys/bus/pci/devices") -> PciDevice:
    """The PCI-1720 under ``root``; :class:`CommissionError` naming what is wrong otherwise."""
    found = [d for d in find_pci_devices(root)
             if d.vendor == VENDOR_ADVANTECH and d.device == DEVICE_PCI1720]
    if not found:
        raise CommissionError(f"no PCI device {VENDOR_ADVANTECH:04x}:{DEVICE_PCI1720:04x} "
                              f"(Advantech PCI-1720) under {root}: check `lspci -nn | grep "
                              "13fe` and that the card is seated")
    if len(found) > 1:
        where = ", ".join(d.bdf for d in found)
        raise CommissionError(f"{len(found)} PCI-1720 cards found ({where}): the bridge "
                              "drives one")
    dev = found[0]
    start, end, flags = dev.bar2
    if not flags & IORESOURCE_IO or end <= start:
        raise CommissionError(f"PCI-1720 at {dev.bdf}: BAR 2 is not an I/O BAR (flags "
                              f"0x{flags:x}): not the card the register map describes")
    if end - start + 1 < PCI1720.BOARD_ID + 1:
        raise CommissionError(f"PCI-1720 at {dev.bdf}: BAR 2 spans {end - start + 1} bytes, "
                              f"fewer than its registers need")
    return dev


def resource_problem(resource: str | Path) -> str:
    """Why ``resource`` is not the BAR 2 resource file of a PCI-1720 in sysfs ("" if it is):
    its directory must hold the device's ``vendor`` and ``device`` files with 13fe:1720."""
    path = Path(resource)
    try:
        vendor = int((path.parent / "vendor").read_text(), 16)
        device = int((path.parent / "device").read_text(), 16)
    except (OSError, ValueError):
        return (f"{path} is not a PCI resource file in sysfs (no vendor and device beside it): "
                "give /sys/bus/pci/devices/<bdf>/resource2 of the PCI-1720")
    if (vendor, device) != (VENDOR_ADVANTECH, DEVICE_PCI1720):
        return (f"{path} belongs to PCI device {vendor:04x}:{device:04x}, not the PCI-1720 "
                f"({VENDOR_ADVANTECH:04x}:{DEVICE_PCI1720:04x})")
    if path.name != "resource2":
        return f"{path} is not BAR 2 (resource2), where the PCI-1720's registers are"
    return ""


def write_emulated_sysfs(folder: str | Path, pci_base: int, bdf: str = "0000:00:1e.0") -> Path:
    """A sysfs tree describing the emulated PCI-1720 (I/O BAR 2 at ``pci_base``, 32 bytes), so
    that the probe reads the emulator as it reads a real machine; returns its root."""
    d = Path(folder) / bdf
    d.mkdir(parents=True, exist_ok=True)
    (d / "vendor").write_text(f"0x{VENDOR_ADVANTECH:04x}\n")
    (d / "device").write_text(f"0x{DEVICE_PCI1720:04x}\n")
    zero = "0x0000000000000000 0x0000000000000000 0x0000000000000000"
    bar2 = f"0x{pci_base:016x} 0x{pci_base + 0x1F:016x} 0x{0x40101:016x}"
    (d / "resource").write_text("\n".join([zero, zero, bar2, zero, zero, zero]) + "\n")
    (d / "resource2").write_text("")
    return Path(folder)


def probe_pcl833(encoders: PCL833) -> list[str]:
    """Problems of the PCL-833 at its base (empty: present, counters reset to 0)."""
    try:
        check_isa_base(encoders.base)
    except ValueError as exc:
        return [str(exc)]
    seen = encoders.probe()
    if all(b == 0xFF for b in seen):
        return [f"no PCL-833 at 0x{encoders.base:X}: all 16 ports read 0xFF (a wrong base "
                "address: check the card's switches and --pcl-base)"]
    encoders.configure()
    encoders.reset_counters()
    raw = encoders.read_raw()
    if raw.tolist() != [0, 0, 0]:
        return [f"the PCL-833 at 0x{encoders.base:X} reads {raw.tolist()} right after a counter "
                "reset, not 0 (another card at that address, or the platform moving)"]
    return []


class Ruler(Protocol):
    """An independent measure of a slider's travel during a jog."""

    def start(self, axis: int) -> None: ...

    def travel(self, axis: int) -> float | None: ...   # [m] since start, None: not measured


class PlantRuler:
    """The emulated plant's true slider positions (the emulator's own ruler)."""

    def __init__(self, plant) -> None:  # noqa: ANN001 - a prs3_env.sim Plant
        self.plant = plant
        self._q0 = np.zeros(3)

    def start(self, axis: int) -> None:  # noqa: ARG002
        self._q0 = self.plant.q

    def travel(self, axis: int) -> float | None:
        return float(abs(self.plant.q[axis] - self._q0[axis]))


class NoRuler:
    """No independent measure: counts per millimetre stay unchecked."""

    def start(self, axis: int) -> None:
        pass

    def travel(self, axis: int) -> float | None:  # noqa: ARG002
        return None


class OperatorRuler:
    """The operator with a dial gauge: asks how far the slider went (Enter skips)."""

    def __init__(self, ask: Callable[[str], str] = input) -> None:
        self.ask = ask

    def start(self, axis: int) -> None:
        self.ask(f"Zero the dial gauge on slider {axis}, then press Enter: ")

    def travel(self, axis: int) -> float | None:
        text = self.ask(f"How far did slider {axis} rise, in mm (Enter: not measured)? ")
        return float(text) * 1e-3 if text.strip() else None


@dataclass(frozen=True)
class JogSettings:
    """The jogs: at most ``max_volts`` [V]; open-loop ramp ``ramp_rate`` [V/s]; lift of
    ``jog_height`` [m] at ``jog_speed`` [m/s]. What they measure is checked against the robot
    file's ``[tolerance]`` bands (:func:`hw_bridge.hardware_file.value_problems`)."""

    max_volts: float = 1.0
    ramp_rate: float = 0.25
    jog_height: float = 0.008
    jog_speed: float = 0.005


class Commissioning:
    """The jogs of one backend (a :class:`~hw_bridge.backends.CardBackend` whose cards started
    and whose counters are homed at the lower stops)."""

    def __init__(self, backend, params: RobotParams, ruler: Ruler,  # noqa: ANN001
                 settings: JogSettings | None = None,
                 log: Callable[[str], None] = print) -> None:
        self.backend = backend
        self.params = params
        self.ruler = ruler
        self.settings = settings or JogSettings()
        self.model = model_for(params)
        self.dt = params.control_period
        self.log = log
        self.t0 = backend.now()
        self.cycle = 0

    def _period(self, volts: NDArray) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Write ``volts`` [V] (within the jog's clamp), wait one period, read the encoders:
        (counts, positions [m])."""
        self.backend.write(np.clip(volts, -self.settings.max_volts, self.settings.max_volts))
        self.cycle += 1
        self.backend.wait_until(self.t0 + self.cycle * self.dt)
        return self.backend.read()

    def _settle(self, seconds: float) -> NDArray[np.int64]:
        counts = self.backend.read()[0]
        for _ in range(int(round(seconds / self.dt))):
            counts = self._period(np.zeros(3))[0]
        return counts

    def _ramp(self, axis: int, sign: float) -> tuple[float, int, int]:
        """Open-loop ramp on one channel until an encoder moves: (volts, channel, its change);
        (nan, -1, 0) when none did by ``max_volts``."""
        s = self.settings
        start = self._settle(0.3)
        volts = np.zeros(3)
        n = int(math.ceil(s.max_volts / (s.ramp_rate * self.dt)))
        for k in range(1, n + 1):
            volts[axis] = sign * min(k * s.ramp_rate * self.dt, s.max_volts)
            moved = self._period(volts)[0] - start
            j = int(np.argmax(np.abs(moved)))
            if abs(moved[j]) >= MOVE_COUNTS:
                applied = float(sensors.dac_output(self.params, volts)[axis])
                self._settle(0.5)  # 0 V: back onto its stop from a fraction of a millimetre
                return applied, j, int(np.sign(moved[j]))
        self._settle(0.5)
        return math.nan, -1, 0

    def _measure(self, axis: int, report: AxisReport) -> None:
        """Lift the axis by ``jog_height`` and lower it at ``jog_speed``, closed loop on its
        own encoder: gravity, friction, counts per millimetre."""
        s, p, model = self.settings, self.params, self.model
        counts, q = self.backend.read()
        observer = SliderObserver(model)
        observer.reset(q)
        gains = ServoGains()
        servo = SliderServo(observer.mass, gains, self.dt)
        forward = kinematics.ForwardSolver(p)
        target = q.copy()
        target[axis] += s.jog_height
        up, down = JointMove(q, target, s.jog_speed, 0.05), JointMove(target, q, s.jog_speed,
                                                                       0.05)
        self.ruler.start(axis)
        c0 = int(counts[axis])
        means: list[float] = []
        travel_counts = 0
        gravity = model.gravity(q, forward.solve(q))
        held = sensors.dac_output(p, np.zeros(3))    # what the DAC holds [V]
        before = held.copy()                          # what it held before the last write [V]
        for move, label in ((up, "up"), (down, "down")):
            samples: list[float] = []
            n = int(math.ceil(move.duration / self.dt)) + int(round(0.3 / self.dt))
            for k in range(n):
                # the command reaches the DAC a computation after the sample: it is computed
                # for the state predicted then, under the command still on the DAC, and for
                # the reference then (hw_bridge.prediction)
                delay = self.backend.dac_delay()
                q_ref, qd_ref, qdd_ref = move.sample(k * self.dt + delay)
                q_hat, qd_hat = observer.at_write(held, gravity, delay)
                force = servo.force(q_hat, qd_hat, q_ref, qd_ref, qdd_ref, gravity)
                volts = np.zeros(3)
                volts[axis] = float(model.force_to_volts(force)[axis])
                volts = np.clip(volts, -s.max_volts, s.max_volts)
                cruising = abs(qd_ref[axis]) >= 0.999 * s.jog_speed
                if cruising:
                    samples.append(float(volts[axis]))
                counts, q = self._period(volts)
                before, held = held, sensors.dac_output(p, volts)
                observer.update(q, held, gravity, before, delay)
                try:
                    gravity = model.gravity(q, forward.solve(q))
                except kinematics.KinematicsError:
                    pass
                if abs(q_ref[axis] - observer.q[axis]) > 0.005:
                    raise CommissionError(f"axis {axis}: the jog lost its slider ({label}): "
                                          f"{(q_ref[axis] - observer.q[axis]) * 1e3:+.1f} mm")
            means.append(float(np.mean(samples)) if samples else math.nan)
            if label == "up":
                travel_counts = int(counts[axis]) - c0
                measured = self.ruler.travel(axis)
                if measured:
                    report.counts_per_mm = travel_counts / (measured * 1e3)
        self._settle(0.5)
        v_up, v_down = means
        report.jog_speed, report.jog_height = s.jog_speed, s.jog_height
        report.gravity_volts = 0.5 * (v_up + v_down)
        report.friction_volts = 0.5 * (v_up - v_down)
        q_top = rest_positions(p).copy()
        q_top[axis] += s.jog_height
        report.model_gravity_volts = float(model.force_to_volts(model.gravity(q_top))[axis])

    def axis(self, axis: int) -> tuple[AxisReport, list[str]]:
        """Jog one DAC channel; its report and the problems found."""
        p = self.params
        report = AxisReport(axis, expected_counts_per_mm=1e-3 / p.encoder_resolution)
        problems: list[str] = []
        self.log(f"axis {axis}: ramp up to +{self.settings.max_volts} V on DAC channel {axis}")
        volts, channel, sign = self._ramp(axis, +1.0)
        if channel < 0:
            self.log(f"axis {axis}: nothing moved; ramp down to -{self.settings.max_volts} V")
            volts, channel, sign = self._ramp(axis, -1.0)
            if channel < 0:
                return report, [f"axis {axis}: no encoder moved under +-{self.settings.max_volts}"
                                f" V on DAC channel {axis}: amplifier disabled or not wired, "
                                "or a brake engaged"]
            problems.append(f"axis {axis}: DAC channel {axis} lifts a slider only with a "
                            f"negative command ({volts:+.3f} V): the drive (amplifier or motor "
                            "phases) is wired the wrong way round")
        report.lift_volts = report.breakaway_volts = volts
        report.encoder_channel, report.encoder_sign = channel, sign
        if channel != axis:
            problems.append(f"axis {axis}: DAC channel {axis} moves encoder channel {channel}: "
                            "the channels are swapped (DAC or encoder cabling)")
        if sign < 0:
            problems.append(f"axis {axis}: encoder {channel} counted down while its slider "
                            "rose off its lower stop (the only way it can move from there): the "
                            "encoder is inverted (swap its A and B)")
        if not problems:
            self.log(f"axis {axis}: wiring right; lift {self.settings.jog_height * 1e3:.0f} mm "
                     f"and lower at {self.settings.jog_speed * 1e3:.0f} mm/s")
            try:
                self._measure(axis, report)
            except CommissionError as exc:
                problems.append(str(exc))
            if not problems and math.isfinite(report.counts_per_mm):
                ratio = report.counts_per_mm / report.expected_counts_per_mm
                if abs(ratio - 1.0) > p.counts_per_mm_tolerance:
                    problems.append(
                        f"axis {axis}: {report.counts_per_mm:.1f} counts per mm measured, the "
                        f"robot file gives {report.expected_counts_per_mm:.1f} (encoder_lines or "
                        "screw_lead is wrong)")
        report.passed = not problems
        return report, problems


def run_commissioning(backend, params: RobotParams, ruler: Ruler,  # noqa: ANN001
                      pci: PciDevice | None, pci_problem: str = "",
                      settings: JogSettings | None = None, backend_name: str = "",
                      log: Callable[[str], None] = print,
                      robot_id: str = "") -> HardwareReport:
    """Probe both cards on ``backend``, jog the three axes, and return the hardware report
    of the robot ``robot_id`` (its serial or ID), its values checked against the robot
    file's bands (:func:`~hw_bridge.hardware_file.value_problems`: an axis outside them
    fails). The backend's cards are started here (safe start) and left at 0x800."""
    report = HardwareReport(params.file_hash(), time.strftime("%Y-%m-%dT%H:%M:%S"),
                            backend_name, robot_id=robot_id, pcl_base=backend.encoders.base)
    if pci is not None:
        report.pci_bdf, report.pci_vendor, report.pci_device = pci.bdf, pci.vendor, pci.device
        report.pci_io_bar = [pci.bar2[0], pci.bar2[1]]
        report.pci_resource = pci.resource
    if pci_problem:
        report.problems.append(pci_problem)
        return report
    dac = backend.dac
    try:
        dac.safe_start()
        if isinstance(dac, PCI1720):
            report.pci_range_readback = dac.read_range()
            report.pci_board_id = dac.board_id()
    except CardError as exc:
        report.problems.append(str(exc))
        return report
    problems = probe_pcl833(backend.encoders)
    if problems:
        report.problems += problems
        backend.zero()
        return report
    backend.encoders.home(rest_positions(params), reset=False)
    jogs = Commissioning(backend, params, ruler, settings, log)
    try:
        for axis in range(3):
            axis_report, axis_problems = jogs.axis(axis)
            report.axes.append(axis_report)
            report.problems += axis_problems
    finally:
        backend.zero()
    if not report.problems:
        # what the jogs measured, against the robot file's bands (what deploy checks again)
        for failed, problem in value_problems(report, params):
            report.problems.append(problem)
            for a in report.axes:
                if failed is None or a.dac_channel == failed:
                    a.passed = False
    return report
