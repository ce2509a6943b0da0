"""The bridge's own motions on the simulated robot, without the cards: the controlled stop
lands the platform whatever the model gets wrong, the rise lifts it off its stops, the joint
moves keep their speed, the observer follows a brake that a filtered difference cannot."""

from __future__ import annotations

import numpy as np
import pytest

from hw_bridge.motion import MotionConfig, model_for, rest_pose, rest_positions
from hw_bridge.observer import SliderObserver
from hw_bridge.rise import Rise
from hw_bridge.servo import JointMove
from hw_bridge.stopping import ControlledStop, SensingStop, largest_speed, step_response
from prs3_env.observation import VelocityEstimator
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions
from prs3_env.sim.plant import Plant, PlantPerturbation

P = RobotParams.default()
BUILT = RobotParams.default_as_built()  # the emulated robot: the drawing, built
MODEL = model_for(P)
DT = P.control_period


def encoders(plant, origin):
    return sensors.counts_to_position(P, sensors.position_to_counts(P, plant.q, origin), origin)


def test_joint_move_is_synchronised_and_keeps_its_speed():
    move = JointMove([0.20, 0.15, 0.10], [0.05, 0.05, 0.05], speed=0.01, accel=0.05)
    assert move.duration == pytest.approx(0.15 / 0.01 + 0.01 / 0.05)
    t = np.arange(0.0, move.duration + 0.1, DT)
    q = np.array([move.sample(x)[0] for x in t])
    assert largest_speed(t, q) <= 0.01 + 1e-9
    np.testing.assert_allclose(q[-1], [0.05, 0.05, 0.05])
    # a straight line in slider space: the three ways shrink in proportion
    frac = (q - q[-1]) / (q[0] - q[-1])
    np.testing.assert_allclose(frac[:, 0], frac[:, 1], atol=1e-12)
    with pytest.raises(ValueError, match="speed > 0"):
        JointMove([0, 0, 0], [1, 1, 1], 0.0, 1.0)


class DelayedDac:
    """The loop's timing on a bare plant: a command reaches the DAC ``delay`` seconds after the
    sample it was computed from; until then the last one acts (``Plant.step``)."""

    def __init__(self, plant, volts, delay):
        self.plant, self.delay = plant, delay
        self.held = sensors.dac_output(P, np.asarray(volts, dtype=float))

    def period(self, volts):
        out = sensors.dac_output(P, volts)
        self.plant.step(out, self.held, self.delay)
        self.held = out


MODEL_ERRORS = [("coulomb", 1.0, 1.0, 1.0), ("stribeck", 1.0, 1.0, 1.0),
                ("stribeck", 1.3, 2.0, 0.8), ("stribeck", 0.7, 0.5, 1.2)]
DELAYS = [0.0, 0.005, 0.008]   # [s]: none, the emulator's default, twice the paper's 4 ms


@pytest.mark.parametrize("delay", DELAYS)
@pytest.mark.parametrize("friction, mass, friction_scale, gain", MODEL_ERRORS)
def test_controlled_stop_lands_a_moving_platform_whatever_the_model_gets_wrong(
        friction, mass, friction_scale, gain, delay):
    plant = Plant(P, SimOptions(friction=friction))
    plant.perturb(PlantPerturbation(mass_scale=mass, friction_scale=friction_scale,
                                    gain_scale=gain))
    plant.reset(P.home_pose, [0.09, 0.4, 0.2])   # sliders moving at up to 0.15 m/s
    origin = plant.q
    q0, qd0 = encoders(plant, origin), plant.qd
    # the platform moving under the command that held it: it acts until the brake's first write
    hold = MODEL.force_to_volts(MODEL.gravity(q0))
    dac = DelayedDac(plant, hold, delay)
    stop = ControlledStop(MODEL, MotionConfig(), q0, qd0, hold)
    t, q, truth = [0.0], [q0], []
    while not stop.done and len(t) < 3000:
        dac.period(stop.step(encoders(plant, origin), delay))
        t.append(len(t) * DT)
        q.append(encoders(plant, origin))
        truth.append(plant.qd)
    assert stop.done and stop.rest_detected and not stop.failed
    # the slider coasts until the brake's first write, then the brake stops it within one
    # period (a zero-order hold: half its speed on average; a drive weaker than the model
    # leaves some of it, 20 % weaker a fifth, which the hold takes in its first period): the
    # brake's travel over the first two periods
    weak = 1.0 - min(gain, 1.0)
    travel = np.abs(qd0) * (delay + DT * (1.0 - 0.5 * (1.0 - weak)) + weak * (DT - delay))
    assert np.all(np.abs(q[2] - q[0]) <= travel + 1e-4), (np.abs(q[2] - q[0]), travel)
    # from then on never faster than 0.03 m/s (10 mm/s nominal)
    assert largest_speed(t[2:], q[2:]) < 0.03
    assert np.abs(truth[1:]).max() < 0.03
    assert plant.q.max() < P.slider_min + 1e-4           # resting on the lower stops
    for _ in range(50):
        plant.step(np.zeros(3))
    assert plant.q.max() < P.slider_min + 1e-4           # and it stays there at 0 V


@pytest.mark.parametrize("delay, pose, qd, perturbation", [
    (DELAYS[0], P.home_pose, [0.03, 0.1, 0.0], None),
    (DELAYS[1], P.home_pose, [0.03, 0.1, 0.0], None),
    (DELAYS[2], P.home_pose, [0.03, 0.1, 0.0], None),
    (DELAYS[1], (0.40, 0.05, -0.05), [0.0, 0.0, 0.0], None),          # tilted, lower
    (DELAYS[1], P.home_pose, [0.0, 0.0, 0.0], (0.85, 0.7, 1.1)),      # light, slippery, strong
    (DELAYS[1], P.home_pose, [0.0, 0.0, 0.0], (1.15, 1.3, 0.9)),      # heavy, sticky, weak
])
def test_sensing_stop_steps_the_platform_down_slowly_without_its_encoders(delay, pose, qd,
                                                                          perturbation):
    # the robot as built (its friction 0.84-1.33 times the robot file's), or the drawing with
    # a model error of its own (friction 0.7 and 1.3 times it, with mass and motor errors)
    plant = Plant(BUILT if perturbation is None else P)
    if perturbation is not None:
        plant.perturb(PlantPerturbation(*perturbation))
    plant.reset(pose, qd)
    q0 = plant.q
    hold = MODEL.force_to_volts(MODEL.gravity(q0))
    dac = DelayedDac(plant, hold, delay)
    stop = SensingStop(MODEL, MotionConfig(), q0, plant.qd, hold)
    # the steps: pushes to a peak below pulse_speed on the robot file's friction, each
    # caught to rest before the next
    assert stop.n_push >= 1 and stop.n_catch >= 2 and stop.n_steps > 0
    assert np.max(stop.step_peak) <= MotionConfig().pulse_speed
    phases, speed = [], []
    blind = plant.q + 1.0   # what the stop is given as encoder positions: nothing it may use
    while not stop.done and len(phases) < 20000:
        volts = stop.step(blind, delay)
        assert np.abs(volts).max() <= MotionConfig().motion_volts + 1e-12
        dac.period(volts)
        phases.append(stop.phase)
        speed.append(np.abs(plant.qd).max())
    assert stop.done
    descent = [v for v, ph in zip(speed, phases, strict=True) if ph in ("step", "release")]
    # the open-loop brake takes off the speed the stop began with; the steps and the release
    # stay below 0.03 m/s (0.015 m/s nominal)
    assert max(speed[2:]) < 0.05 and max(descent) < 0.03
    assert plant.q.max() < P.slider_min + 1e-4           # resting on the lower stops
    for _ in range(50):
        plant.step(np.zeros(3))
    assert plant.q.max() < P.slider_min + 1e-4


def test_step_response_follows_the_robot_files_friction():
    m, g = 40.0, 30.0
    # below the breakaway a slider at rest stays at rest; beyond, it slides and the catch
    # (less than the breakaway above gravity) stops it again without lifting it
    held, peak, v = step_response(P, m, g, [g - 0.9 * P.static_friction] * 5, DT)
    assert np.all(held == 0.0) and np.all(peak == 0.0) and np.all(v == 0.0)
    travel, peak, v = step_response(P, m, g, [g - 1.5 * P.static_friction] * 3
                                    + [g + 0.5 * P.static_friction] * 5, DT)
    assert np.all(travel > 0.0) and np.all(peak > 0.0) and np.all(v == 0.0)
    # the peak of a push: the net force over the mass, less what friction adds with speed
    a = (1.5 * P.static_friction - P.coulomb_friction) / m
    assert np.all(peak < a * 3 * DT) and np.all(peak > 0.5 * a * 3 * DT)


def test_the_brake_needs_no_more_than_the_brake_clamp_from_the_speed_limit():
    plant = Plant(BUILT)
    plant.reset(P.home_pose, [0.3, 0.0, 0.0])             # every slider at 0.3 m/s
    origin = plant.q
    stop = ControlledStop(MODEL, MotionConfig(), encoders(plant, origin), plant.qd,
                          MODEL.force_to_volts(MODEL.gravity(plant.q)))
    first = stop.step(encoders(plant, origin))
    assert np.abs(first).max() < MotionConfig().brake_volts
    plant.step(sensors.dac_output(P, first))
    plant.step(sensors.dac_output(P, stop.step(encoders(plant, origin))))
    assert np.abs(plant.qd).max() < 0.03                  # at rest after the brake


def test_rise_lifts_the_platform_off_its_stops_to_the_first_pose():
    plant = Plant(P, SimOptions(friction="stribeck"))
    plant.reset(rest_pose(P))
    for _ in range(20):
        plant.step(np.zeros(3))                             # resting at 0 V
    origin = rest_positions(P)
    target = np.full(3, P.home_slider_position) + [0.01, -0.005, 0.0]
    rise = Rise(MODEL, MotionConfig(rise_speed=0.02), encoders(plant, origin), target)
    t, q = [], []
    while not rise.done:
        plant.step(sensors.dac_output(P, rise.step(encoders(plant, origin))))
        t.append(len(t) * DT)
        q.append(plant.q)
    assert not rise.failed
    assert largest_speed(t, q) < 0.02 * 1.2
    np.testing.assert_allclose(plant.q, target, atol=0.5e-3)
    with pytest.raises(ValueError, match="outside the stroke"):
        Rise(MODEL, MotionConfig(), origin, [0.5, 0.1, 0.1])


def test_observer_follows_a_one_period_brake_that_the_filtered_difference_lags():
    plant = Plant(BUILT)
    plant.reset(P.home_pose, [0.15, 0.0, 0.0])
    origin = plant.q
    observer = SliderObserver(MODEL)
    filtered = VelocityEstimator(DT)
    q0 = encoders(plant, origin)
    observer.reset(q0, plant.qd)
    filtered.reset(q0, plant.qd)
    g = MODEL.gravity(plant.q)
    brake = MODEL.force_to_volts(g + np.diag(MODEL.mass_matrix(plant.q)) * (-plant.qd / DT))
    volts = sensors.dac_output(P, brake)
    plant.step(volts)
    q1 = encoders(plant, origin)
    _, v_obs = observer.update(q1, volts, g)
    v_filt = filtered.update(q1)
    assert np.abs(plant.qd).max() < 0.01                 # the brake stopped it
    assert np.abs(v_obs - plant.qd).max() < 0.02
    assert np.abs(v_filt - plant.qd).max() > 0.05         # still thinks it moves


def test_the_open_loop_steps_settings_are_checked_by_name():
    with pytest.raises(ValueError, match="breakaway_margin"):
        MotionConfig(breakaway_margin=0.9)     # a push the breakaway may hold
    with pytest.raises(ValueError, match="catch_share"):
        MotionConfig(catch_share=1.0)          # a catch that may lift a slider at rest
    with pytest.raises(ValueError, match="pulse_speed"):
        MotionConfig(pulse_speed=0.05)
    MotionConfig(catch_share=0.0)              # a catch that only holds is allowed


@pytest.mark.slow
def test_commissioned_friction_shortens_the_sensing_stop_on_the_robot_as_built(tmp_path):
    """`prs3 commission` on the emulated robot as built measures each slider's friction (its
    dry friction 1.07, 0.84 and 1.33 times the robot file's); a sensing stop planned on those
    figures, within a narrower tolerance, covers every slider's friction (the stickiest one's
    1.33 lies beyond the robot file's band of 0.7-1.3), lands slowly, and takes no longer
    than one planned on the robot file's friction and its whole tolerance (58 s against 62 s
    from home)."""
    from hw_bridge.hardware_file import HardwareReport
    from hw_bridge.motion import MEASURED_FRICTION_TOLERANCE
    from prs3_cli.main import main

    assert main(["commission", "--out", str(tmp_path / "hw.toml")]) == 0
    scales = HardwareReport.load(tmp_path / "hw.toml").friction_scales(P)
    # the jog's friction at 5 mm/s: dry friction mostly, the viscous share scattered too
    np.testing.assert_allclose(scales, BUILT.dry_friction_factor, rtol=0.12)
    measured = MotionConfig(friction_scale=scales,
                            friction_tolerance=MEASURED_FRICTION_TOLERANCE)
    times = {}
    for name, config in (("robot file", MotionConfig()), ("commissioned", measured)):
        plant = Plant(BUILT)
        plant.reset(P.home_pose)
        q0 = plant.q
        hold = MODEL.force_to_volts(MODEL.gravity(q0))
        dac = DelayedDac(plant, hold, 0.005)
        stop = SensingStop(MODEL, config, q0, np.zeros(3), hold)
        speed = []
        while not stop.done and len(speed) < 20000:
            dac.period(stop.step(plant.q + 1.0, 0.005))
            speed.append(float(np.abs(plant.qd).max()))
        assert stop.done and max(speed) < 0.03, (name, max(speed))
        assert plant.q.max() < P.slider_min + 1e-4, name
        times[name] = stop.descent_time
    # the push's force and length searched for the fastest descent (plan_steps): 62 s from
    # home on the robot file's friction; a fixed push of 1.75 times the breakaway over three
    # periods needed 126 s
    assert times["robot file"] < 70.0 and times["commissioned"] <= times["robot file"], times
    true = np.array(BUILT.dry_friction_factor)
    band = np.array(scales) * (1.0 + np.array([-1.0, 1.0])[:, None] * MEASURED_FRICTION_TOLERANCE)
    assert np.all((band[0] <= true) & (true <= band[1])), (band, true)
    assert true.max() > 1.0 + MotionConfig().friction_tolerance  # beyond the file's band


def test_sensing_stop_keeps_its_hold_when_a_trusted_encoder_reads_no_assembly():
    """The gravity hold reads the encoders the fault did not touch; one that reads a position
    no assembly reaches leaves the last hold in place, and the stop goes on."""
    q0 = np.array(rest_positions(P)) + 0.1
    hold = MODEL.force_to_volts(MODEL.gravity(q0))
    stop = SensingStop(MODEL, MotionConfig(), q0, np.zeros(3), hold, suspect=(0,))
    volts = []
    while stop.phase in ("brake", "hold", "step") and len(volts) < 200:
        # slider 1 "trusted", but 0.9 m above the others: out of any assembly's reach
        volts.append(stop.step(q0 + np.array([0.0, 0.9, 0.0]), 0.005))
    assert stop.phase == "step" and np.all(np.isfinite(volts))
    np.testing.assert_allclose(stop.hold_along, stop.hold_volts)
