"""A diverging simulation ends the episode as a ``physics:`` failure, with the reward, the
observation and the info of the last valid state: never a huge or non-finite number (issue 13)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import baselines
import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs.options import PhysicsLimits
from prs3_env.references import HeaveSine
from prs3_env.sim.mjcf import PLATFORM_JOINT, slide_name

#: Nine in-range full-scale commands from home [V]. The robot's drives cannot make them
#: violent (their bus voltage holds the sliders near 0.34 m/s), so they are run on VIOLENT, the
#: drawing with a 5 kV bus: a drive without its speed limit, as the kit's earlier plant was.
#: There the sliders reach 2-3 m/s and the loop-closure gap opens to 2.1 mm at step 7 (a
#: slider at 709 m/s^2); unchecked, step 8 reports a rod past its limit with a 6 mm gap.
NINE_STEPS = [[-5, -10, -10], [5, -5, -10], [5, 10, -10], [5, 10, 0], [-10, 0, 5],
              [10, 10, -5], [10, 10, -10], [-5, 10, 0], [5, 10, 5]]
UNCHECKED = PhysicsLimits(max_gap=1e9, speed_factor=1e9, acceleration_factor=1e9)


def violent(robot):
    """The drawing with its drives' speed limit removed (bus voltage 5 kV)."""
    return robot.replace(amplifier_bus_voltage=5000.0)


def at_home(robot, seconds: float = 10.0) -> HeaveSine:
    return HeaveSine(0.0, 1.0, seconds, robot.home_pose)


def run(env: gym.Env, commands, reference) -> list[tuple]:
    obs, info = env.reset(seed=0, options={"reference": reference})
    out = []
    for volts in commands:
        obs, reward, terminated, truncated, info = env.step(np.asarray(volts, np.float32))
        out.append((obs, reward, terminated, info))
        if terminated or truncated:
            break
    return out


def assert_physical(env: gym.Env, obs: np.ndarray, info: dict) -> None:
    """What a valid state can give: finite, sliders within the stroke (the end stops, joint
    limits with a 10 ms time constant, give by up to 13 mm at a 3 m/s impact), speeds within
    the physics limit, errors within the stroke, volts within the DAC's range."""
    u = env.unwrapped
    p, lay = u.params, u.obs_layout
    assert np.all(np.isfinite(obs))
    for name in ("q", "q_ref"):
        q = lay.get(obs, name)
        assert np.all((q > p.slider_min - 2e-2) & (q < p.slider_max + 2e-2)), (name, q)
    assert np.max(np.abs(lay.get(obs, "qd"))) <= u.physics_limits.max_speed(p)
    assert np.max(np.abs(lay.get(obs, "q_error"))) <= p.stroke + 4e-2
    assert np.max(np.abs(lay.get(obs, "last_action"))) <= p.dac_range
    assert np.all((info["q"] > p.slider_min - 2e-2) & (info["q"] < p.slider_max + 2e-2))
    assert np.all(np.isfinite(info["pose"])) and np.all(np.isfinite(info["current"]))


def test_the_nine_step_sequence_ends_in_a_physics_failure_with_sane_numbers(robot):
    # on the robot's own drives the sequence is harmless: no failure in nine steps
    assert not run(gym.make("PRS3-Track-v0"), NINE_STEPS, at_home(robot))[-1][2]
    env = gym.make("PRS3-Track-v0", robot=violent(robot))
    steps = run(env, NINE_STEPS, at_home(robot))
    obs, reward, terminated, info = steps[-1]
    assert terminated and len(steps) == 7, [s[3]["failure"] for s in steps]
    assert info["failure"].startswith("physics: loop-closure gap"), info["failure"]
    assert info["constraint_violation"] > 1e-3  # the gap that diverged is reported
    low, _ = env.unwrapped.reward_options.step_range()
    assert low <= reward <= 0.0 and info["reward_healthy"] == 0.0  # the failing step
    assert reward == (info["reward_healthy"] + info["reward_tracking"] + info["reward_effort"]
                      + info["reward_failure"])
    for obs, _, _, info in steps:
        assert_physical(env, obs, info)
    # from the last valid state: the terminal observation's positions are the last valid ones
    lay = env.unwrapped.obs_layout
    assert lay.get(obs, "q") == pytest.approx(lay.get(steps[-2][0], "q"), abs=1e-6)
    assert info["q"] == pytest.approx(steps[-2][3]["q"])
    env.close()
    # unchecked, the same commands run on into a torn loop and blame a rod angle for it
    env = gym.make("PRS3-Track-v0", robot=violent(robot), physics_limits=UNCHECKED)
    steps = run(env, NINE_STEPS, at_home(robot))
    assert len(steps) == 8 and steps[-1][3]["failure"].startswith("rod_angle")
    assert steps[-1][3]["constraint_violation"] > 5e-3
    env.close()


@pytest.mark.parametrize("limits, message", [
    (PhysicsLimits(speed_factor=1e9, acceleration_factor=1e9), "loop-closure gap"),
    (PhysicsLimits(max_gap=1e9, speed_factor=1e9), "slider 2 acceleration"),
])
def test_each_limit_alone_catches_the_divergence(robot, limits, message):
    """The gap and the acceleration each catch the tearing loop at step 7 (the speed, 2.5 m/s,
    stays under its limit here; a state beyond it is the next test's)."""
    env = gym.make("PRS3-Track-v0", robot=violent(robot), physics_limits=limits)
    steps = run(env, NINE_STEPS, at_home(robot))
    obs, reward, terminated, info = steps[-1]
    assert terminated and len(steps) == 7 and message in info["failure"], info["failure"]
    assert_physical(env, obs, info)
    env.close()


@pytest.mark.parametrize("kick, limits, message", [
    ("gap", PhysicsLimits(), "loop-closure gap"),
    ("speed", PhysicsLimits(speed_factor=0.5), "velocity +4."),
    ("acceleration", PhysicsLimits(max_gap=1e9, speed_factor=1e9), "slider 1 acceleration")])
def test_a_state_beyond_each_limit_ends_the_episode_from_the_last_valid_state(robot, kick,
                                                                              limits, message):
    """Whatever the drives can do, a state beyond a limit is caught: the platform displaced
    off its rod ends by 5 mm, the whole robot thrown upwards at 5 m/s against a speed limit of
    3.6 m/s, or a slider pushed by 100 kN (which opens the gap too and throws it fast, so those
    checks are loosened). On the drawing without its drives' speed limit: the real drive's
    back-EMF would brake a 5 m/s slider within a millisecond."""
    env = gym.make("PRS3-Track-v0", robot=violent(robot), physics_limits=limits)
    obs, info = env.reset(seed=0, options={"reference": at_home(robot)})
    u = env.unwrapped
    hold = u.plant.gravity_voltage().astype(np.float32)
    env.step(hold)
    before = env.step(hold)[4]
    slider = u.model.joint(slide_name(1)).dofadr[0]
    if kick == "gap":
        u.data.qpos[u.model.joint(PLATFORM_JOINT).qposadr[0]] += 0.005
    elif kick == "speed":  # assembled exactly, every body moving with the heave
        u.plant.reset(u.plant.pose(), (5.0, 0.0, 0.0))
    else:
        u.data.qfrc_applied[slider] = 1e5
    obs, reward, terminated, _, info = env.step(hold)
    assert terminated and info["failure"].startswith("physics") and message in info["failure"], \
        info["failure"]
    assert_physical(env, obs, info)
    assert info["q"] == pytest.approx(before["q"])  # the last valid state's
    assert info["reward_healthy"] == 0.0
    assert reward == pytest.approx(
        info["reward_tracking"] + info["reward_effort"] - u.reward_options.failure_cost)
    env.close()


def test_the_limits_come_from_the_robot_file(robot):
    limits = PhysicsLimits()
    # a drive at its peak force over the whole stroke against the rotor inertia alone
    v_drive = np.sqrt(2 * robot.peak_force * robot.stroke / robot.reflected_inertia)
    assert limits.max_speed(robot) == pytest.approx(1.5 * v_drive) == pytest.approx(10.9, abs=0.1)
    assert limits.max_acceleration(robot) == pytest.approx(
        5 * robot.peak_force / robot.reflected_inertia) == pytest.approx(530, abs=1)
    lighter = robot.replace(rotor_inertia=robot.rotor_inertia / 4)
    assert limits.max_speed(lighter) == pytest.approx(2 * limits.max_speed(robot))
    with pytest.raises(ValueError, match="max_gap"):
        PhysicsLimits(max_gap=-1.0)


@pytest.mark.slow
def test_random_full_scale_commands_always_end_with_sane_numbers(robot):
    """Eighty random sequences of full, half and zero volts per slider, on the drawing without
    its drives' speed limit: every one ends in a failure within 40 steps, and no step gives a
    non-finite or huge reward or observation."""
    env = gym.make("PRS3-Track-v0", robot=violent(robot))
    rng = np.random.default_rng(7)
    kinds = set()
    low, high = env.unwrapped.reward_options.step_range()
    for _ in range(80):
        commands = rng.choice([-10.0, -5.0, 0.0, 5.0, 10.0], size=(40, 3))
        steps = run(env, commands, at_home(robot))
        assert steps[-1][2], "every full-scale sequence crashes"
        for obs, reward, _, info in steps:
            assert low <= reward <= high
            assert_physical(env, obs, info)
        kinds.add(steps[-1][3]["failure"].split(":")[0])
    assert "end_stop" in kinds
    env.close()


def test_legitimate_violent_motion_is_not_a_divergence(robot):
    """Full-scale volts up to the end stop (0.35 m/s, 69 m/s^2: the drives' limit) and the
    paper's controllers on step set points stay inside the limits."""
    env = gym.make("PRS3-Track-v0")
    for volts in (10.0, -10.0):
        steps = run(env, [[volts] * 3] * 50, at_home(robot))
        assert steps[-1][3]["failure"].startswith("end_stop"), steps[-1][3]["failure"]
    env.close()
    env = gym.make("PRS3-PointToPoint-v0", set_point_transition=0.0)
    policy = baselines.make("sadegh_horowitz", env=env)
    obs, info = env.reset(seed=0)
    policy.reset()
    while True:
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        assert not terminated, info["failure"]
        if truncated:
            break
    env.close()
