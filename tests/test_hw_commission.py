"""``prs3 commission`` on the emulated cards: a sound robot passes with its gravity, friction
and encoder scale measured; each staged wiring fault is reported as such; deploy needs the
file on the real cards."""

from __future__ import annotations

import numpy as np
import pytest

from hw_bridge.commission import (
    CommissionError,
    JogSettings,
    probe_pci1720,
    resource_problem,
    write_emulated_sysfs,
)
from hw_bridge.hardware_file import HardwareFileError, HardwareReport
from hw_bridge.motion import model_for, rest_positions
from prs3_cli.main import main
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

P = RobotParams.default()
BUILT = RobotParams.default_as_built()  # what `prs3 commission` emulates; the bridge knows P
TRUTH = DynamicModel.from_params(BUILT)


def force_per_volt(i):
    """Slider i's force per volt [N/V] as built: the drawing's, times its motor's torque
    constant and its amplifier's gain factors."""
    return (P.force_per_volt * BUILT.torque_constant_factor[i]
            * BUILT.amplifier_gain_factor[i])


def jog_friction_volts(gravity, speed, i):
    """Half the difference [V] of the commands that move slider i up and down at ``speed``
    [m/s] against ``gravity`` [N] on the emulated drive (prs3_env.sim.drive): the slider's dry
    friction on the Stribeck curve and its viscous friction as built, ``f``, and the screw's
    loss, a friction of ``(1 - eta)`` times the motor's force (``force_per_volt`` counts
    ``eta`` already): rising, ``eta F = G + f``; lowering, ``(2 - eta) F = G - f``."""
    coulomb = BUILT.leg_values("coulomb_friction")[i]
    static = BUILT.leg_values("static_friction")[i]
    viscous = BUILT.leg_values("viscous_friction")[i]
    f = (coulomb + (static - coulomb) * np.exp(-(speed / P.stribeck_velocity) ** 2)
         + viscous * speed)
    eta = P.screw_efficiency
    up = (gravity + f) / force_per_volt(i)
    down = eta * (gravity - f) / ((2.0 - eta) * force_per_volt(i))
    return 0.5 * (up - down)


def commission(tmp_path, *extra):
    out = tmp_path / "hardware.toml"
    code = main(["commission", "--out", str(out), *extra])
    return code, HardwareReport.load(out)


@pytest.mark.parametrize("delay", [None, "0", "0.008"])
def test_a_sound_robot_passes_with_its_gravity_friction_and_scale_measured(tmp_path, capsys,
                                                                            delay):
    # the emulated DAC written 5 ms into each period (its default), then none, then 8 ms
    code, report = commission(tmp_path, *([] if delay is None else ["--dac-delay", delay]))
    assert code == 0 and report.passed, capsys.readouterr().out
    assert report.pci_vendor == 0x13FE and report.pci_device == 0x1720
    assert report.pci_range_readback == 0xFF and report.pcl_base == 0x300
    model = model_for(P)
    for i, axis in enumerate(report.axes):
        assert (axis.encoder_channel, axis.encoder_sign) == (i, 1)
        # against the physics of the emulated drive, the robot as built: gravity within 5 %
        # of its own dynamic model's (0.5, 2.5 and 3.8 % measured on the three sliders; on
        # the drawing it was within 3 %) and 7 % of the identified model's the bridge uses
        # (the built motors and amplifiers differ by up to 4 %), the friction voltage that of each
        # slider's own friction at the jog's speed (0.84-1.33 times the robot file's: the
        # file the commissioning writes knows the robot better than the robot file does)
        q_top = rest_positions(P)
        q_top[i] += JogSettings().jog_height
        gravity = float(TRUTH.gravity(q_top)[i])
        assert axis.gravity_volts == pytest.approx(gravity / force_per_volt(i), rel=0.05)
        assert axis.gravity_volts == pytest.approx(axis.model_gravity_volts, rel=0.07)
        friction = jog_friction_volts(gravity, axis.jog_speed, i)
        assert axis.friction_volts == pytest.approx(friction, rel=0.1)
        assert axis.counts_per_mm == pytest.approx(1e-3 / P.encoder_resolution, rel=0.005)
        assert 0.0 < axis.breakaway_volts <= 1.0
    report.check_for(P, 0x300)                                   # deploy accepts it
    with pytest.raises(HardwareFileError, match="not at --pcl-base 0x310"):
        report.check_for(P, 0x310)
    with pytest.raises(HardwareFileError, match="another robot file"):
        report.check_for(P.replace(platform_mass=5.0), 0x300)
    assert model.params.file_hash() == report.robot_hash


@pytest.mark.parametrize("fault, words", [
    (["--invert-encoder", "0"], "axis 0: encoder 0 counted down while its slider rose"),
    (["--invert-encoder", "2", "--dac-delay", "0.008"],
     "axis 2: encoder 2 counted down while its slider rose"),
    (["--pcl-base", "0x2A0"], "no PCL-833 at 0x2A0: all 16 ports read 0xFF"),
    (["--swap-dac", "0", "1"], "DAC channel 0 moves encoder channel 1: the channels are "
                               "swapped"),
    (["--invert-drive", "2"], "axis 2: DAC channel 2 lifts a slider only with a negative"),
    (["--encoder-scale", "0.5"], "200.0 counts per mm measured, the robot file gives 400.0"),
    (["--pcl-base", "0x2A8"], "not a multiple of 0x10"),
    (["--pcl-base", "0x3F8"], "outside the ISA I/O range"),
])
def test_each_wiring_fault_is_reported_as_such(tmp_path, fault, words, capsys):
    code, report = commission(tmp_path, *fault)
    out = capsys.readouterr().out
    assert code == 4 and not report.passed
    assert any(words in p for p in report.problems), report.problems
    assert words in out
    with pytest.raises(HardwareFileError, match="commissioning found problems"):
        report.check_for(P, 0x300)


def test_a_dac_delay_beyond_the_period_is_refused(tmp_path, capsys):
    for command in (["commission", "--out", str(tmp_path / "h.toml")],
                    ["deploy", "--policy", "pd_g"]):
        assert main([*command, "--dac-delay", "0.01"]) == 2
        assert "--dac-delay must lie in [0, 0.01) s" in capsys.readouterr().err


def test_the_pci_probe_reads_sysfs_and_names_what_is_wrong(tmp_path):
    root = write_emulated_sysfs(tmp_path / "ok", 0xE000)
    dev = probe_pci1720(root)
    assert dev.bdf == "0000:00:1e.0" and dev.bar2[:2] == (0xE000, 0xE01F)
    assert dev.resource.endswith("0000:00:1e.0/resource2")
    with pytest.raises(CommissionError, match="no PCI device 13fe:1720"):
        probe_pci1720(tmp_path / "empty")
    memory = write_emulated_sysfs(tmp_path / "mem", 0xE000)
    res = memory / "0000:00:1e.0" / "resource"
    lines = res.read_text().split("\n")
    lines[2] = lines[2].rsplit(" ", 1)[0] + " 0x0000000000040200"  # a memory BAR
    res.write_text("\n".join(lines))
    with pytest.raises(CommissionError, match="not an I/O BAR"):
        probe_pci1720(memory)
    two = write_emulated_sysfs(tmp_path / "two", 0xE000)
    write_emulated_sysfs(two, 0xD000, bdf="0000:00:1f.0")
    with pytest.raises(CommissionError, match="2 PCI-1720 cards found"):
        probe_pci1720(two)


def test_deploy_on_the_real_cards_needs_a_passed_hardware_file(tmp_path, capsys):
    resource = write_emulated_sysfs(tmp_path / "sysfs", 0xE000) / "0000:00:1e.0" / "resource2"
    args = ["deploy", "--policy", "pd_g", "--backend", "devport", "--pci-resource",
            str(resource), "--yes"]
    assert main(args) == 2
    assert "prs3 commission" in capsys.readouterr().err
    # any file does not pass as the PCI-1720's resource
    other = tmp_path / "not-sysfs" / "resource2"
    other.parent.mkdir()
    other.write_bytes(bytes(32))
    assert main([*args[:6], str(other), "--yes"]) == 2
    assert "is not a PCI resource file in sysfs" in capsys.readouterr().err
    (other.parent / "vendor").write_text("0x8086\n")
    (other.parent / "device").write_text("0x1234\n")
    assert resource_problem(other).startswith(f"{other} belongs to PCI device 8086:1234")
    code, _ = commission(tmp_path, "--invert-encoder", "1")
    assert code == 4
    assert main([*args, "--hardware", str(tmp_path / "hardware.toml")]) == 2
    assert "encoder 1 counted down" in capsys.readouterr().err
