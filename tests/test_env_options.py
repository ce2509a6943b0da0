"""The environments' options as plain keywords and data (issue 23): the reward's weights as
keywords like Gymnasium v5's ``ctrl_cost_weight``, options as dicts, a spec round trip for
every registered id, a batched vector environment for every id, and ``info["metrics"]``."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

import prs3_env
from prs3_env.envs.options import PhysicsLimits, RewardOptions
from prs3_env.envs.vector import PRS3RandomizedVectorEnv, PRS3VectorEnv
from prs3_env.references import HeaveSine
from prs3_env.robot import files
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions

ROBOT_FILE = str(Path(files.__file__).with_name("upv_3prs_as_built.toml"))
STEPS = 4


def plain_keywords(env_id: str) -> dict:
    """Every options keyword in its plain-data form (what JSON carries)."""
    kw = {"healthy_reward": 2.0, "tracking_weight": 1.2, "tracking_scales": [0.004, 0.0004],
          "effort_weight": 0.3, "failure_cost": 7.0,
          "physics_limits": {"max_gap": 2e-3, "speed_factor": 1.4},
          "sim_options": {"timestep": 0.005, "solref": [0.012, 1.0]},
          "preview": [1, 3], "sensor_noise": 0.0}
    if "Randomized" in env_id:
        del kw["sensor_noise"]  # the conditions' own
    else:
        kw["randomization"] = {"mass": 0.1}
        kw["robot"] = ROBOT_FILE
    return kw


def first_steps(env: gym.Env, seed: int = 3) -> tuple[np.ndarray, list[float]]:
    obs, _ = env.reset(seed=seed)
    rows, rewards = [obs], []
    hold = np.zeros(3, dtype=np.float32)
    for _ in range(STEPS):
        obs, reward, terminated, truncated, _ = env.step(hold)
        rows.append(obs)
        rewards.append(reward)
    return np.array(rows), rewards


@pytest.mark.parametrize("env_id", sorted(prs3_env.ENVIRONMENTS))
def test_every_id_round_trips_through_its_spec_and_json(env_id):
    """gym.make(id, **plain keywords), gym.make(env.spec) and gym.make(from_json(to_json))
    build the same options and give identical first observations and rewards; options given as
    objects round-trip too."""
    kw = plain_keywords(env_id)
    env = gym.make(env_id, **kw)
    again = gym.make(env.spec)
    from_json = gym.make(EnvSpec.from_json(env.spec.to_json()))
    want = RewardOptions(2.0, 1.2, (0.004, 0.0004), 0.3, 7.0)
    runs = []
    for e in (env, again, from_json):
        inner = e.unwrapped
        inner = inner.environment(0) if hasattr(inner, "environment") else inner
        assert inner.reward_options == want
        assert inner.physics_limits == PhysicsLimits(max_gap=2e-3, speed_factor=1.4)
        assert inner.plant.options == SimOptions(solref=(0.012, 1.0))
        assert inner.obs_layout.preview == (1, 3)
        runs.append(first_steps(e))
        e.close()
    for obs, rewards in runs[1:]:
        np.testing.assert_array_equal(obs, runs[0][0])
        assert rewards == runs[0][1]
    # an episode of 1 + STEPS healthy steps at the hold: about 2 per step, not the default 1
    assert all(1.0 < r <= 2.0 for r in runs[0][1])
    objects = gym.make(env_id, reward=want, physics_limits=PhysicsLimits(max_gap=2e-3),
                       sim_options=SimOptions(solref=(0.012, 1.0)))
    rebuilt = gym.make(EnvSpec.from_json(objects.spec.to_json()))
    assert rebuilt.unwrapped.spec.kwargs["reward"] == objects.spec.kwargs["reward"]
    np.testing.assert_array_equal(first_steps(rebuilt)[0], first_steps(objects)[0])
    objects.close()
    rebuilt.close()


def test_both_reward_forms_or_unknown_keys_raise_naming_them():
    with pytest.raises(ValueError, match="not both"):
        gym.make("PRS3-Track-v0", reward={"failure_cost": 1.0}, healthy_reward=2.0)
    with pytest.raises(ValueError, match="tracking_scale"):
        gym.make("PRS3-Track-v0", reward={"tracking_scale": 0.005})
    with pytest.raises(ValueError, match="max_gapp"):
        gym.make("PRS3-Track-v0", physics_limits={"max_gapp": 1.0})
    with pytest.raises(ValueError, match="healthy_reward"):
        gym.make_vec("PRS3-Track-v0", 2, healthy_reward=0.5)


@pytest.mark.parametrize("env_id", sorted(prs3_env.ENVIRONMENTS))
def test_make_vec_builds_the_batched_vector_environment_for_every_id(env_id):
    assert env_id in prs3_env.VECTOR_ENTRY_POINTS
    venv = gym.make_vec(env_id, num_envs=2)
    assert isinstance(venv.unwrapped, PRS3VectorEnv)
    assert isinstance(venv.unwrapped, PRS3RandomizedVectorEnv) == ("Randomized" in env_id)
    normalized = "Normalized" in env_id
    assert venv.single_action_space.high.tolist() == ([1.0] * 3 if normalized else
                                                      [pytest.approx(10.0)] * 3)
    venv.close()


def test_the_randomized_vector_env_runs_each_episode_on_a_condition_of_its_pool():
    """A sub-environment on condition c steps as the single randomized environment on c: the
    same plant (robot as built, friction, gain), delay and noise give the same true motion."""
    venv = gym.make_vec("PRS3-TrackRandomizedNormalized-v0", num_envs=2, conditions=8)
    single = gym.make("PRS3-TrackRandomizedNormalized-v0", conditions=8).unwrapped
    ref = HeaveSine(0.005, 1.0, 1.0, RobotParams.default().home_pose)
    _, info = venv.reset(seed=0, options={"condition": [3, 5], "reference": ref})
    assert list(info["condition"]["name"]) == ["train_3", "train_5"]
    assert venv.unwrapped.condition_index == [3, 5]
    single.reset(seed=0, options={"condition": 5, "reference": ref})
    inner = single.environment(5)
    assert venv.unwrapped.batch.plants[1].params == inner.robot
    assert venv.unwrapped.batch.settings[1].compute_delay == inner.compute_delay
    push = np.array([0.3, -0.2, 0.1], dtype=np.float32)
    for _ in range(20):
        _, _, _, _, vinfo = venv.step(np.tile(push, (2, 1)))
        _, _, _, _, sinfo = single.step(push)
    # true positions agree (the encoder noise streams differ): 20 steps of the same plant,
    # pushed off the hold by millimetres
    assert np.max(np.abs(sinfo["q"] - sinfo["q_ref"])) > 2e-3
    np.testing.assert_allclose(vinfo["q"][1], sinfo["q"], atol=2e-6)
    venv.close()


def test_metrics_are_the_episode_so_far_alike_single_and_batched(robot):
    """info["metrics"] against a recomputation over the episode (true sliders against the
    reference, steps with a component at the DAC's end codes), and the vector environment's
    the same numbers."""
    ref = HeaveSine(0.01, 1.0, 1.5, robot.home_pose)
    env = gym.make("PRS3-Track-v0", reference=ref)
    venv = gym.make_vec("PRS3-Track-v0", num_envs=2, reference=ref)
    env.reset(seed=1)
    venv.reset(seed=1)
    hold = env.unwrapped.plant.gravity_voltage()
    rng = np.random.default_rng(0)
    errors, saturated = [], []
    for k in range(150):
        volts = hold + (rng.uniform(-12, 12, 3) if 40 <= k < 45 else 0.0)
        _, _, terminated, truncated, info = env.step(volts.astype(np.float32))
        _, _, _, _, vinfo = venv.step(np.tile(volts.astype(np.float32), (2, 1)))
        errors.append(info["q"] - info["q_ref"])
        saturated.append(np.any(np.abs(info["voltage_applied"])
                                >= robot.dac_range - robot.dac_lsb))
        m = info["metrics"]
        assert m["steps"] == k + 1
        np.testing.assert_allclose(m["tracking_rms_m"],
                                   np.sqrt(np.mean(np.square(errors), axis=0)), rtol=1e-12)
        assert m["saturation_fraction"] == pytest.approx(np.mean(saturated), abs=1e-12)
        np.testing.assert_array_equal(vinfo["metrics"]["tracking_rms_m"][0], m["tracking_rms_m"])
        assert vinfo["metrics"]["saturation_fraction"][0] == m["saturation_fraction"]
        if terminated or truncated:
            break
    assert 0 < m["saturation_fraction"] < 0.1 and np.all(m["tracking_rms_m"] > 1e-3)
    env.close()
    venv.close()


def test_the_physics_limits_quoted_by_help_are_the_bundled_robots():
    """Every number ``help(env)`` quotes for the physics limits (PhysicsLimits' and the
    tracking environment's docstrings) is what the code computes for the bundled robot."""
    import re

    from prs3_env.envs.track_v0 import PRS3TrackEnv

    env = gym.make("PRS3-Track-v0")
    p, limits = env.unwrapped.params, env.unwrapped.physics_limits
    peak = p.peak_force / p.reflected_inertia
    drive_speed = np.sqrt(2 * p.peak_force * p.stroke / p.reflected_inertia)
    doc = " ".join(PhysicsLimits.__doc__.split())
    m = re.search(r"robot file: ([\d.]+) N, ([\d.]+) m, ([\d.]+) kg, so ([\d.]+) m/s; times "
                  r"([\d.]+): ([\d.]+) m/s", doc)
    assert m, doc
    quoted = [float(v) for v in m.groups()]
    assert quoted == [round(p.peak_force), p.stroke, round(p.reflected_inertia, 1),
                      round(drive_speed, 1), limits.speed_factor,
                      round(limits.max_speed(p), 1)]
    m = re.search(r"\(([\d.]+) N / ([\d.]+) kg = ([\d.]+) m/s\^2; times ([\d.]+): ([\d.]+) m/s\^2",
                  doc)
    assert m, doc
    assert [float(v) for v in m.groups()] == [round(p.peak_force), round(p.reflected_inertia, 1),
                                              round(peak), limits.acceleration_factor,
                                              round(limits.max_acceleration(p))]
    doc = " ".join(PRS3TrackEnv.__doc__.split())
    m = re.search(r"faster than ([\d.]+) m/s or accelerating beyond ([\d.]+) m/s\^2", doc)
    assert m, doc
    assert [float(v) for v in m.groups()] == [round(limits.max_speed(p), 1),
                                              round(limits.max_acceleration(p))]
    env.close()
