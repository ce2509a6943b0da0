"""PRS3-Track-v0 and PRS3-PointToPoint-v0 as an RL researcher and a control engineer use them."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from helpers import gravity_forces

import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs.base import display_available
from prs3_env.references import HeaveSine, MultiSine, PointToPoint, SampledTable
from prs3_env.robot import kinematics, sensors
from prs3_env.sim.plant import PlantPerturbation

ENV_IDS = ["PRS3-Track-v0", "PRS3-PointToPoint-v0", "PRS3-TrackNormalized-v0",
           "PRS3-PointToPointNormalized-v0"]


def pd_policy(env: gym.Env, obs: np.ndarray) -> np.ndarray:
    """Feed-forward + PD in joint space from the observation alone (a test driver)."""
    u = env.unwrapped
    p, lay = u.params, u.obs_layout
    pose = lay.get(obs, "pose")
    m_eff = p.reflected_inertia + p.carriage_mass + p.rod_mass + p.platform_mass / 3
    force = (gravity_forces(p, pose) + m_eff * lay.get(obs, "qdd_ref")
             + p.viscous_friction * lay.get(obs, "qd_ref")
             + p.coulomb_friction * np.tanh(lay.get(obs, "qd_ref") / 1e-3))
    volts = (force / p.force_per_volt - 150.0 * lay.get(obs, "q_error")
             - 8.0 * lay.get(obs, "qd_error"))
    return volts.astype(np.float32)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_checker_passes_with_rendering(env_id):
    from gymnasium.utils.env_checker import check_env
    from gymnasium.utils.passive_env_checker import env_render_passive_checker

    env = gym.make(env_id, render_mode=None, width=64, height=64)
    assert env.metadata["render_modes"] == ["human", "rgb_array", "depth_array", "rgbd_tuple"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # the checker makes every declared render mode; "human" needs a display
        check_env(env.unwrapped, skip_render_check=not display_available())
        for mode in env.metadata["render_modes"]:
            if mode != "human":
                other = gym.make(env_id, render_mode=mode, width=64, height=64)
                other.reset(seed=0)
                env_render_passive_checker(other.unwrapped)
                other.close()
    messages = [str(w.message) for w in caught]
    assert not [m for m in messages if "not" in m and "determin" in m], messages
    assert not [m for m in messages if "render" in m], messages
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_stable_baselines3_checker_passes(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, warn=True)
    env.close()


def test_construction_and_timing(robot):
    env = gym.make("PRS3-Track-v0")
    u = env.unwrapped
    assert u.dt == 0.01
    # two physics steps per period: 5 ms of the last output, then 5 ms of the new one
    assert u.frame_skip == 2 and u.plant.options.timestep == pytest.approx(0.005)
    assert u.model.nv == 12 and u.data.qpos.shape == (13,)
    assert env.spec.max_episode_steps == 1000
    assert env.action_space.shape == (3,) and env.action_space.high[0] == 10.0
    assert env.observation_space.shape == (u.obs_layout.size,) == (57,)
    env.close()


def test_make_without_prior_import():
    code = ("import gymnasium as gym; env = gym.make('prs3_env:PRS3-Track-v0'); "
            "obs, _ = env.reset(seed=0); print(obs.shape[0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "57"


def test_same_seed_gives_identical_trajectories():
    runs = []
    for _ in range(2):
        env = gym.make("PRS3-Track-v0", randomization={"mass": 0.2, "friction": 0.3},
                       sensor_noise=1.0)
        obs, _ = env.reset(seed=123)
        actions = np.random.default_rng(5).uniform(-0.3, 0.5, size=(60, 3)).astype(np.float32)
        traj = [obs]
        for a in actions:
            obs, *_ = env.step(a)
            traj.append(obs)
        runs.append(np.array(traj))
        env.close()
    assert np.array_equal(runs[0], runs[1])
    env = gym.make("PRS3-Track-v0")
    other, _ = env.reset(seed=124)
    assert not np.array_equal(other, runs[0][0])  # another seed, another reference


def test_tracking_with_a_pd_policy_is_accurate_and_the_loops_stay_closed(robot):
    env = gym.make("PRS3-Track-v0", robot=robot)  # built to its drawing: exact kinematics
    obs, info = env.reset(seed=3)
    lay = env.unwrapped.obs_layout
    errors, gaps, pose_gap = [], [], 0.0
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(pd_policy(env, obs))
        assert not terminated, info["failure"]
        errors.append(info["q"] - info["q_ref"])
        gaps.append(info["constraint_violation"])
        # the true pose agrees with forward kinematics of the true slider positions
        pose_gap = max(pose_gap, float(np.max(np.abs(
            info["pose"] - kinematics.forward(robot, info["q"])))))
        # the observation carries the encoder reading and its forward kinematics
        assert np.max(np.abs(lay.get(obs, "q") - info["q"])) <= robot.encoder_resolution
        assert np.allclose(lay.get(obs, "last_action"), info["voltage_applied"], atol=1e-6)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < 1e-3, f"RMS slider error {rms * 1e3:.3f} mm"
    assert max(gaps) < 10e-6
    assert pose_gap < 1e-5
    assert reward == (info["reward_healthy"] + info["reward_tracking"] + info["reward_effort"]
                      + info["reward_failure"])
    assert info["reward_failure"] == 0.0 and info["reward_healthy"] == 1.0
    env.close()


def test_actions_go_through_the_dac(robot):
    # no computation delay and a 1 kV bus: the whole period at the new command, no back-EMF
    # limit, so the amplifier's current is its command
    env = gym.make("PRS3-Track-v0", robot=robot.replace(amplifier_bus_voltage=1000.0),
                   compute_delay=0.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([12.0, -15.0, 1.0001], dtype=np.float32))
    applied = info["voltage_applied"]
    lsb = robot.dac_lsb
    assert applied[0] == pytest.approx(robot.dac_range - lsb)   # top code, +9.995 V
    assert applied[1] == pytest.approx(-robot.dac_range)        # bottom code
    assert abs(applied[2] - 1.0001) <= lsb / 2 and applied[2] / lsb == pytest.approx(
        round(applied[2] / lsb))
    assert info["voltage_desired"][0] == pytest.approx(12.0)
    assert info["current"][0] == pytest.approx((robot.dac_range - lsb) * robot.amplifier_gain)
    with pytest.raises(ValueError, match=r"voltage\[1\] is nan"):
        env.step(np.array([0.0, np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, dtype=np.float32))
    env.close()


def free_fall_time(p, drop: float) -> float:
    """Time for the level platform to fall by ``drop`` at 0 V: 1-D heave model per slider."""
    m = p.reflected_inertia + p.carriage_mass + p.rod_mass + p.platform_mass / 3
    weight = p.gravity * (p.carriage_mass + p.rod_mass + p.platform_mass / 3)
    x, v, t, dt = 0.0, 0.0, 0.0, 1e-4
    while x < drop:
        a = (weight - p.coulomb_friction - p.viscous_friction * v) / m
        v += a * dt
        x += v * dt
        t += dt
    return t


def test_falling_robot_terminates_at_an_end_stop(robot):
    env = gym.make("PRS3-Track-v0")
    env.reset(seed=0)
    steps = 0
    while steps < 200:
        _, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
        steps += 1
        if terminated:
            break
    assert terminated and not truncated
    assert info["failure"].startswith("end_stop")
    assert np.min(info["q"]) < robot.slider_min + 1e-3
    opt = env.unwrapped.reward_options
    assert info["reward_failure"] == -opt.failure_cost and info["reward_healthy"] == 0.0
    assert reward == (info["reward_healthy"] + info["reward_tracking"] + info["reward_effort"]
                      + info["reward_failure"])
    drop = robot.home_slider_position - (robot.slider_min + env.unwrapped.end_stop_margin)
    assert steps * 0.01 == pytest.approx(free_fall_time(robot, drop), rel=0.05)
    env.close()


def test_reference_end_truncates_and_sampled_tables_are_reproduced(robot):
    home = np.array(robot.home_pose)
    t = np.linspace(0.0, 0.5, 6)
    rows = np.column_stack([t, home[0] + 0.01 * np.sin(2 * np.pi * t), 0.02 * t,
                            -0.03 * t])
    env = gym.make("PRS3-Track-v0", reference=SampledTable(rows))
    obs, info = env.reset(seed=0)
    assert info["pose_ref"] == pytest.approx(rows[0, 1:], abs=1e-12)
    seen = {0: info["pose_ref"]}
    for k in range(1, 100):
        obs, _, terminated, truncated, info = env.step(pd_policy(env, obs))
        seen[k] = info["pose_ref"]
        if terminated or truncated:
            break
    assert truncated and not terminated and k == 50
    for row in rows:
        assert seen[round(row[0] / 0.01)] == pytest.approx(row[1:], abs=1e-12)
    env.close()


def test_reference_outside_the_workspace_raises_at_reset(robot):
    env = gym.make("PRS3-Track-v0")
    too_big = HeaveSine(amplitude=0.2, period=1.0, duration=2.0, center=robot.home_pose)
    with pytest.raises(ValueError, match=r"t = 0\.[0-9]+ s.*slider"):
        env.reset(seed=0, options={"reference": too_big})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"referense": too_big})
    with pytest.raises(kinematics.KinematicsError, match="initial_pose"):
        env.reset(seed=0, options={"initial_pose": [robot.home_pose[0] + 0.3, 0.0, 0.0]})
    env.close()


def test_action_latency_delays_the_applied_voltage(robot):
    env = gym.make("PRS3-Track-v0", action_latency=2)
    env.reset(seed=0)
    actions = [np.full(3, v, dtype=np.float32) for v in (0.5, 1.0, 1.5, 2.0)]
    applied = [env.step(a)[4]["voltage_applied"] for a in actions]
    assert np.all(applied[0] == 0.0) and np.all(applied[1] == 0.0)
    assert applied[2] == pytest.approx(sensors.dac_output(robot, actions[0]))
    assert applied[3] == pytest.approx(sensors.dac_output(robot, actions[1]))
    env.close()


def test_domain_randomization_draws_within_ranges_and_changes_the_plant():
    env = gym.make("PRS3-Track-v0", randomization={"mass": 0.2, "friction": 0.3, "gain": 0.1})
    scales = []
    for seed in range(20):
        _, info = env.reset(seed=seed)
        pert = info["perturbation"]
        scales.append((pert.mass_scale, pert.friction_scale, pert.gain_scale))
    scales = np.array(scales)
    assert np.all(np.abs(scales - 1.0) <= [0.2, 0.3, 0.1])
    assert np.all(np.ptp(scales, axis=0) > [0.1, 0.15, 0.05])  # they really vary
    u = env.unwrapped
    assert u.plant.drive.constants.gain[0] == pytest.approx(
        u.robot.leg_values("amplifier_gain")[0] * u.plant.perturbation.gain_scale)
    _, info = env.reset(seed=0, options={"perturbation": PlantPerturbation(mass_scale=1.5)})
    assert u.model.body_mass[u.model.body("platform").id] == pytest.approx(
        1.5 * u.robot.platform_mass * u.robot.platform_mass_factor)
    with pytest.raises(ValueError, match="randomization"):
        gym.make("PRS3-Track-v0", randomization={"inertia": 0.1})
    env.close()


def test_point_to_point_holds_set_points_as_steps():
    env = gym.make("PRS3-PointToPoint-v0", set_point_transition=0.0)
    obs, info = env.reset(seed=1)
    s = env.unwrapped.samples
    assert np.all(s.qd == 0.0) and np.all(s.qdd == 0.0)
    changes = np.flatnonzero(np.any(np.diff(s.q, axis=0) != 0.0, axis=1))
    assert len(changes) == 4  # four set points after home, commanded as steps
    assert np.allclose(np.diff(changes) * env.unwrapped.dt, 2.0)
    # PD from the observation settles at each set point within a few mm
    for _ in range(390):  # 2 s at home, then 1.9 s after the first step
        obs, _, terminated, _, info = env.step(pd_policy(env, obs))
        assert not terminated, info["failure"]
    assert np.max(np.abs(info["q"] - info["q_ref"])) < 1e-3
    env.close()


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_environments(mode):
    envs = gym.make_vec("PRS3-Track-v0", num_envs=2, vectorization_mode=mode)
    obs, _ = envs.reset(seed=[1, 2])
    assert obs.shape == (2, 57) and not np.array_equal(obs[0], obs[1])
    volts = np.full((2, 3), 0.1, dtype=np.float32)
    obs, reward, terminated, truncated, info = envs.step(volts)
    assert obs.shape == (2, 57) and reward.shape == (2,)
    assert np.all(np.isfinite(reward))
    envs.close()


@pytest.mark.render
def test_rgb_array_rendering_and_human_mode_without_display(robot):
    env = gym.make("PRS3-Track-v0", render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    assert np.sum((r > 120) & (g < 70) & (b < 70)) > 50  # the red platform is in view
    env.close()
    if not display_available():
        with pytest.raises(RuntimeError, match="display"):
            prs3_env.envs.PRS3TrackEnv(render_mode="human")


def test_heave_sine_reference_maps_to_joint_space(robot):
    ref = MultiSine(center=robot.home_pose, amplitude=(0.02, 0.05, 0.0),
                    period=(1.0, 2.0, 1.0), phase=(0.0, 0.0, 0.0), duration=1.0)
    env = gym.make("PRS3-Track-v0", reference=ref)
    obs, info = env.reset(seed=0)
    s = env.unwrapped.samples
    assert s.q == pytest.approx(kinematics.inverse(robot, s.pose), abs=1e-12)
    qd, qdd = kinematics.joint_rates(robot, s.pose, s.pose_d, s.pose_dd)
    assert s.qd == pytest.approx(qd, abs=1e-12) and s.qdd == pytest.approx(qdd, abs=1e-12)
    lay = env.unwrapped.obs_layout
    assert lay.get(obs, "q_ref") == pytest.approx(s.q[0], abs=1e-6)
    assert lay.get(obs, "q_ref_preview")[9:12] == pytest.approx(s.q[10], abs=1e-6)
    assert math.isclose(env.unwrapped.reference.duration, 1.0)
    env.close()


def test_point_to_point_reference_with_transitions(robot):
    home = np.array(robot.home_pose)
    ref = PointToPoint(poses=[tuple(home + [0.02, 0.05, 0.0])], hold=1.0, transition=0.5,
                       start=tuple(home))
    env = gym.make("PRS3-PointToPoint-v0", reference=ref)
    env.reset(seed=0)
    s = env.unwrapped.samples
    assert s.pose[0] == pytest.approx(home) and s.pose[-1] == pytest.approx(home + [0.02, 0.05, 0])
    assert np.max(np.abs(s.qd)) > 0.0  # quintic moves, not steps
    env.close()


def test_diverged_physics_terminates_with_a_named_failure():
    env = gym.make("PRS3-Track-v0")
    env.reset(seed=0)
    env.unwrapped.data.qvel[0] = np.nan  # what a blown-up simulation looks like to MuJoCo
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
    assert terminated and info["failure"].startswith("physics")
    assert "mjWARN_BAD" in info["failure"]
    assert np.all(np.isfinite(obs))
    env.close()


def test_rod_past_its_joint_limit_terminates(robot):
    psi0 = robot.home_rod_elevation
    tight = robot.replace(rod_elevation_min=psi0 - 0.03, rod_elevation_max=psi0 + 0.03)
    env = gym.make("PRS3-Track-v0", robot=tight)
    env.reset(seed=0, options={"reference": HeaveSine(0.0, 1.0, 5.0, tight.home_pose)})
    hold = env.unwrapped.plant.gravity_voltage()
    push = (hold + [0.3, -0.3, 0.0]).astype(np.float32)  # tilts the platform
    for _ in range(300):
        _, _, terminated, _, info = env.step(push)
        if terminated:
            break
    assert terminated and info["failure"].startswith("rod_angle"), info["failure"]
    env.close()


def test_default_references_stay_inside_the_workspace(robot):
    from prs3_env.envs.point_to_point_v0 import random_set_points
    from prs3_env.envs.track_v0 import random_training_reference
    from prs3_env.references import sample_reference

    rng = np.random.default_rng(0)
    times = np.arange(0, 1001) * 0.01
    for _ in range(25):
        for factory in (random_training_reference, random_set_points):
            s = sample_reference(robot, factory(robot, rng), times)  # raises if outside
            assert np.all((s.q > robot.slider_min) & (s.q < robot.slider_max))


@pytest.mark.render
def test_an_episode_can_be_saved_as_a_video(tmp_path, robot):
    import imageio.v3 as iio

    from prs3_env.sim.rendering import record_episode

    env = gym.make("PRS3-Track-v0", render_mode="rgb_array", width=96, height=72)
    path = record_episode(env, lambda obs: pd_policy(env, obs), tmp_path / "episode.gif",
                          seconds=0.4, every=4)
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == 11 and frames.shape[1:3] == (72, 96)  # first + 10 frames
    assert np.ptp(frames.astype(int)) > 50  # not blank
    env.close()


def test_the_docstring_observation_table_is_the_layouts_own(robot):
    """The table users read in ``help(PRS3TrackEnv)`` is what ``ObsLayout.table()`` prints."""
    import inspect

    from prs3_env.envs.track_v0 import PRS3TrackEnv
    from prs3_env.observation import ObsLayout

    assert ObsLayout(robot).table() in inspect.cleandoc(PRS3TrackEnv.__doc__)


def test_the_environments_page_shows_the_layouts_own_table(robot):
    from pathlib import Path

    from prs3_env.observation import ObsLayout

    page = (Path(__file__).resolve().parents[1] / "docs" / "environments.md").read_text()
    assert ObsLayout(robot).table() in page


def test_the_environments_page_lists_every_registered_id_once():
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "environments.md").read_text()
    table = re.findall(r"^\| `(PRS3-[A-Za-z]+-v\d+)` \|", page, flags=re.MULTILINE)
    registered = sorted(i for i, spec in gym.registry.items()
                        if str(spec.entry_point).startswith("prs3_env"))
    assert sorted(table) == registered and len(table) == len(set(table)) == 8
    assert "registers the eight ids" in page
