"""The hardware file is checked, not trusted: every value against the robot file's bands, the
robot it names against the one in front of the operator; and the sensing stop's plan lands
the platform on any friction inside the band the check accepts (at its edges)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hw_bridge.hardware_file import (
    AxisReport,
    HardwareFileError,
    HardwareReport,
    friction_at,
    load_checked,
    sensing_friction,
    value_problems,
)
from hw_bridge.motion import MotionConfig, model_for, rest_positions
from hw_bridge.stopping import SensingStop
from prs3_cli.main import main
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams, RobotParamsError
from prs3_env.sim.plant import Plant

P = RobotParams.default()
MODEL = model_for(P)
DT = P.control_period
JOG_HEIGHT, JOG_SPEED = 0.008, 0.005   # the jogs of `prs3 commission` [m, m/s]
LOW, HIGH = 1.0 - P.friction_tolerance, 1.0 + P.friction_tolerance


def jog_volts(i: int, friction_scale: float, gravity_scale: float = 1.0) -> tuple[float, float]:
    """(gravity_volts, friction_volts) [V] the jog of slider i measures on a robot whose
    friction is ``friction_scale`` times the robot file's and whose gravity is
    ``gravity_scale`` times the model's: the mean commands rising, ``(G + f) / k``, and
    lowering, ``eta (G - f) / ((2 - eta) k)`` (the screw's loss; k: force per volt), half
    their sum and half their difference."""
    q = np.array(rest_positions(P), dtype=float)
    q[i] += JOG_HEIGHT
    g = gravity_scale * float(MODEL.gravity(q)[i])
    f = friction_scale * friction_at(P, JOG_SPEED)
    eta, k = P.screw_efficiency, P.force_per_volt
    up, down = (g + f) / k, eta * (g - f) / ((2.0 - eta) * k)
    return 0.5 * (up + down), 0.5 * (up - down)


def report_for(scales=(1.0, 1.0, 1.0), robot_id="UPV-1", gravity_scale=1.0) -> HardwareReport:
    """The hardware file a passed commissioning writes for a robot of the given frictions."""
    axes = []
    for i, s in enumerate(scales):
        g, f = jog_volts(i, s, gravity_scale)
        axes.append(AxisReport(i, i, 1, 0.13, 0.13, g, f, g, JOG_SPEED, 400.0,
                               1e-3 / P.encoder_resolution, JOG_HEIGHT, True))
    return HardwareReport(P.file_hash(), "2026-12-17T00:00:00", "emulated", robot_id,
                          pcl_base=0x300, axes=axes)


def test_the_jog_model_of_this_test_is_the_one_deploy_inverts():
    # the friction deploy reads back from the jog's voltages is the one put in
    for s in (LOW, 1.0, HIGH):
        np.testing.assert_allclose(report_for((s, s, s)).friction_scales(P), s, rtol=1e-12)


@pytest.mark.parametrize("factor", [0.5, 3.0])
def test_a_file_with_friction_halved_or_tripled_is_refused_naming_the_field(tmp_path, capsys,
                                                                            factor):
    report = report_for()
    for axis in report.axes:
        axis.friction_volts *= factor
    problems = value_problems(report, P)
    assert [axis for axis, _ in problems] == [0, 1, 2]
    # x0.5 on the voltage is less than half the friction (the gravity share stays): 0.4 and
    # 3.4 times the robot file's
    scale = report.friction_scale(P, report.axes[0])
    assert (scale < LOW) if factor < 1 else (scale > HIGH)
    path = tmp_path / "hw.toml"
    report.save(path)
    with pytest.raises(HardwareFileError, match=r"axis 0 friction_volts = .* outside the band "
                                                r"0\.70-1\.30 .*recommission"):
        load_checked(path, P, 0x300)
    # deploy refuses it before anything starts, with the field and the fix
    code = main(["deploy", "--policy", "pd_g", "--duration", "0.1", "--hardware", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and "friction_volts" in err and "recommission" in err, err
    assert f"{scale:.2f} times the robot file's" in err


def test_a_file_within_the_bands_is_accepted_and_planned_on(tmp_path):
    scales = (0.75, 1.0, 1.25)   # within the robot file's 0.7-1.3
    path = tmp_path / "hw.toml"
    report_for(scales).save(path)
    report = load_checked(path, P, 0x300, robot_id="UPV-1")
    friction, tolerance = sensing_friction(P, report)
    np.testing.assert_allclose(friction, scales, rtol=1e-9)
    assert tolerance < P.friction_tolerance
    assert sensing_friction(P, None) == ((1.0, 1.0, 1.0), P.friction_tolerance)


@pytest.mark.parametrize("change, field", [
    (lambda a: setattr(a, "gravity_volts", 1.5 * a.gravity_volts), "axis 1 gravity_volts"),
    (lambda a: setattr(a, "encoder_sign", -1), "axis 1 encoder_sign = -1"),
    (lambda a: setattr(a, "encoder_channel", 2), "axis 1 encoder_channel = 2"),
    (lambda a: setattr(a, "lift_volts", -0.13), "axis 1 lift_volts = -0.130 V"),
    (lambda a: setattr(a, "counts_per_mm", 380.0), "axis 1 counts_per_mm = 380.0: outside "
                                                   "392.0-408.0"),
    (lambda a: setattr(a, "jog_height", math.nan), "axis 1 jog_height = nan"),
])
def test_each_value_outside_its_band_is_refused_naming_it(change, field):
    report = report_for()
    assert value_problems(report, P) == []
    change(report.axes[1])
    problems = value_problems(report, P)
    assert problems and problems[0][0] == 1 and problems[0][1].startswith(field), problems
    assert "recommission" in problems[0][1]
    # just inside a band passes, just outside fails: 14 % and 16 % off the model's gravity
    for scale, ok in ((1.14, True), (1.16, False), (0.86, True), (0.84, False)):
        assert (value_problems(report_for(gravity_scale=scale), P) == []) is ok


def test_another_robots_file_is_refused(tmp_path, capsys):
    path = tmp_path / "hw.toml"
    report_for(robot_id="UPV-1").save(path)
    with pytest.raises(HardwareFileError, match=r"robot_id = 'UPV-1'.*another robot than "
                                                r"'UPV-2' \(--robot-id\).*--robot-id UPV-2"):
        load_checked(path, P, 0x300, robot_id="UPV-2")
    # the robot file may name its robot: then that is the ID the file must have
    mine = P.replace(robot_id="UPV-2")
    assert RobotParams.from_toml_string(mine.to_toml_string()).robot_id == "UPV-2"
    assert mine.file_hash() != P.file_hash()
    report = report_for(robot_id="UPV-1")
    report.robot_hash = mine.file_hash()
    with pytest.raises(HardwareFileError, match="the robot file's robot_id"):
        report.check_for(mine, 0x300)
    # on the real cards an ID to check against is needed
    with pytest.raises(HardwareFileError, match="which robot is this"):
        load_checked(path, P, 0x300, require_id=True)
    load_checked(path, P, 0x300, robot_id="UPV-1", require_id=True)
    code = main(["deploy", "--policy", "pd_g", "--duration", "0.1", "--hardware", str(path),
                 "--robot-id", "UPV-2"])
    assert code == 2 and "commissioned on another robot" in capsys.readouterr().err
    # a file of the schema before these checks is refused with the fix
    old = tmp_path / "old.toml"
    old.write_text(path.read_text().replace("prs3-hardware/2", "prs3-hardware/1"))
    with pytest.raises(HardwareFileError, match="commission again"):
        HardwareReport.load(old)


def test_the_tolerance_bands_live_in_the_robot_file_with_unit_and_source():
    assert (P.friction_tolerance, P.gravity_tolerance, P.counts_per_mm_tolerance) == (
        0.3, 0.15, 0.02)
    assert P.meta["friction_tolerance"].source == "estimate"
    # the bundled file's hash is what it was before the bands were written into it
    assert P.file_hash() == RobotParams.from_toml_string(P.to_toml_string()).file_hash()
    wide = P.replace(friction_tolerance=0.4)
    assert 'friction_tolerance = { value = 0.4, unit = "1"' in wide.to_toml_string()
    with pytest.raises(RobotParamsError, match="friction_tolerance: must lie in"):
        P.replace(friction_tolerance=1.2)
    # a band the plan cannot cover is refused where the plan is made
    with pytest.raises(ValueError, match="friction_tolerance"):
        MotionConfig(friction_tolerance=sensing_friction(P.replace(friction_tolerance=0.8),
                                                         None)[1])


def land_blind(robot: RobotParams, config: MotionConfig, delay: float = 0.005
               ) -> tuple[float, float, float]:
    """A sensing stop from the home pose on ``robot``, its encoders not trusted: (largest
    slider speed [m/s] after the brake, highest slider above its stop [m] at the end, the
    descent's duration [s])."""
    plant = Plant(robot)
    plant.reset(P.home_pose)
    q0 = plant.q
    hold = MODEL.force_to_volts(MODEL.gravity(q0))
    held = sensors.dac_output(P, hold)
    stop = SensingStop(MODEL, config, q0, np.zeros(3), hold)
    speeds = []
    while not stop.done and len(speeds) < 30000:
        out = sensors.dac_output(P, stop.step(plant.q + 1.0, delay))
        plant.step(out, held, delay)
        held = out
        speeds.append(float(np.abs(plant.qd).max()))
    assert stop.done
    return max(speeds[2:]), float(plant.q.max() - P.slider_min), stop.descent_time


@pytest.mark.slow
@pytest.mark.parametrize("edge", [LOW, HIGH])
@pytest.mark.parametrize("planned", ["commissioned", "robot file"])
def test_the_sensing_stop_lands_on_any_friction_the_check_accepts(edge, planned):
    """A robot whose every slider's friction lies at an edge of the band the check accepts
    (0.7 and 1.3 times the robot file's): its hardware file passes, and the sensing stop
    planned as deploy plans it (on that file's friction, or on the robot file's and its whole
    band) steps it down onto its stops at no more than 0.03 m/s."""
    robot = P.replace(dry_friction_factor=(edge,) * 3, viscous_friction_factor=(edge,) * 3)
    report = report_for((edge,) * 3)
    assert value_problems(report, P) == []                    # at the edge: accepted
    scale, tolerance = sensing_friction(P, report if planned == "commissioned" else None)
    config = MotionConfig(friction_scale=scale, friction_tolerance=tolerance)
    speed, height, duration = land_blind(robot, config)
    assert speed <= 0.03, (edge, planned, speed)
    assert height < 1e-4, (edge, planned, height)             # on the lower stops
    assert duration < 120.0


def test_commissioning_the_real_cards_needs_the_robots_id(tmp_path, capsys):
    code = main(["commission", "--backend", "devport", "--out", str(tmp_path / "hw.toml")])
    assert code == 2 and "--robot-id ID" in capsys.readouterr().err
    assert not (tmp_path / "hw.toml").exists()


def commission_scaled(tmp_path, factor: float, *extra: str) -> tuple[int, RobotParams, Path]:
    """`prs3 commission` on the emulated robot whose sliders have ``factor`` times the robot
    file's friction (dry and viscous): (exit code, that robot, the hardware file)."""
    robot = P.replace(dry_friction_factor=(factor,) * 3, viscous_friction_factor=(factor,) * 3)
    robot.to_toml(tmp_path / "robot.toml")
    out = tmp_path / "hw.toml"
    code = main(["commission", "--out", str(out), "--emulated-robot",
                 str(tmp_path / "robot.toml"), *extra])
    return code, robot, out


@pytest.mark.slow
@pytest.mark.parametrize("factor", [0.75, 1.4])
def test_robots_commissioned_near_the_bands_edges_pass_and_land_on_their_plan(tmp_path,
                                                                             factor):
    """The jogs themselves at the band's edges: a robot whose friction is 0.75 or 1.4 times
    the robot file's passes (the jog reads friction above the robot file's low: 1.19-1.28 for
    1.4; 0.73-0.75 for 0.75), and the sensing stop planned on its file lands it blind."""
    code, robot, out = commission_scaled(tmp_path, factor, "--robot-id", "LAB-7")
    assert code == 0
    report = load_checked(out, P, 0x300, robot_id="LAB-7")
    scales = np.array(report.friction_scales(P))
    assert np.all((scales >= LOW) & (scales <= HIGH)), scales
    assert np.all(np.abs(scales / factor - 1.0) < 0.2), scales    # what the jog reads
    scale, tolerance = sensing_friction(P, report)
    speed, height, _ = land_blind(robot, MotionConfig(friction_scale=scale,
                                                      friction_tolerance=tolerance))
    assert speed <= 0.03 and height < 1e-4, (speed, height)


@pytest.mark.slow
def test_commissioning_a_robot_whose_friction_is_outside_the_band_fails_naming_it(tmp_path,
                                                                                  capsys):
    """On the emulated robot whose sliders have 0.6 times the robot file's friction, the jogs
    measure it and the commissioning fails on each slider's friction_volts; the file names the
    robot it was made on, and deploy refuses it."""
    code, _, out = commission_scaled(tmp_path, 0.6, "--robot-id", "LAB-7")
    assert code == 4, capsys.readouterr().out
    report = HardwareReport.load(out)
    assert report.robot_id == "LAB-7" and not report.passed
    scales = report.friction_scales(P)
    assert all(s < LOW for s in scales), scales             # the jog reads 0.59-0.60
    assert [p.split(" friction_volts")[0] for p in report.problems] == [
        "axis 0", "axis 1", "axis 2"], report.problems
    with pytest.raises(HardwareFileError, match="commissioning found problems"):
        load_checked(out, P, 0x300, robot_id="LAB-7")
