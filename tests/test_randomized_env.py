"""Domain randomisation over the robustness protocol's conditions: PRS3-TrackRandomized-v0."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import prs3_env
from prs3_env.envs.conditions import draw_conditions
from prs3_env.robot.params import RobotParams


def test_each_episode_runs_on_a_condition_of_the_training_pool():
    env = gym.make("PRS3-TrackRandomized-v0", conditions=8)
    u = env.unwrapped
    assert u.pool == draw_conditions("train", 8)
    assert env.action_space == gym.make("PRS3-Track-v0").action_space
    assert u.params == RobotParams.default()          # a controller knows only the drawing
    seen = set()
    for seed in range(12):
        _, info = env.reset(seed=seed)
        cond = u.condition
        inner = u.environments[u.pool.index(cond)]
        assert info["condition"]["name"] == cond.name
        # the episode runs on that condition's robot, loop and perturbation
        assert inner.robot == cond.robot() and inner.compute_delay == cond.compute_delay_s
        assert inner.sensor_noise == cond.sensor_noise_counts
        assert info["perturbation"] == cond.perturbation()
        seen.add(cond.name)
    assert len(seen) >= 5                               # the pool is sampled, not one plant
    # the same seed, the same condition and the same start
    a, info_a = env.reset(seed=3)
    b, info_b = env.reset(seed=3)
    assert info_a["condition"] == info_b["condition"] and np.array_equal(a, b)
    # one chosen by index
    _, info = env.reset(seed=0, options={"condition": 2})
    assert info["condition"]["name"] == "train_2"
    # the drawn delays make the physics different: a voltage step moves the sliders less when
    # the DAC is written later
    moved = {}
    for k in range(8):
        env.reset(seed=0, options={"condition": k})
        hold = u._active.plant.gravity_voltage()
        q0 = u._active.plant.q
        _, _, _, _, info = env.step((hold + 2.0).astype(np.float32))
        moved[u.condition.compute_delay_s] = float(np.mean(info["q"] - q0))
    delays = sorted(moved)
    assert moved[delays[0]] > moved[delays[-1]]
    env.close()


def test_a_baseline_and_a_residual_agent_run_on_it():
    import baselines
    from agents.wrappers import ResidualAction

    env = gym.make("PRS3-TrackRandomized-v0", conditions=4)
    policy = baselines.make("paden_panja", env=env)
    obs, _ = env.reset(seed=5)
    for _ in range(200):
        obs, _, terminated, _, info = env.step(policy.predict(obs)[0])
        assert not terminated, info["failure"]
    residual = ResidualAction(env, "paden_panja", 0.3)
    obs, _ = residual.reset(seed=1)
    obs, _, terminated, _, info = residual.step(np.zeros(3, dtype=np.float32))
    assert not terminated


def test_condition_arguments_are_refused():
    with pytest.raises(ValueError, match="conditions' own"):
        gym.make("PRS3-TrackRandomized-v0", compute_delay=0.002)
    with pytest.raises(ValueError, match="task"):
        gym.make("PRS3-TrackRandomized-v0", task="juggling")
    env = gym.make("PRS3-TrackRandomized-v0", conditions=2)
    with pytest.raises(ValueError, match="condition must index"):
        env.reset(options={"condition": 5})


def test_training_picks_the_vectorization_each_environment_supports() -> None:
    """Every prs3 id, the randomized ones too (issue 23), has a batched vector environment:
    ``auto`` picks it; an id without one trains one environment per process, and asking it
    for ``batched`` is refused by name instead of failing inside Gymnasium."""
    from agents.training import resolve_vectorization

    for env_id in prs3_env.ENVIRONMENTS:
        assert resolve_vectorization(env_id, "auto") == "batched", env_id
    assert resolve_vectorization("Pendulum-v1", "auto") == "subprocess"
    with pytest.raises(ValueError, match="Pendulum-v1 has no batched"):
        resolve_vectorization("Pendulum-v1", "batched")
    with pytest.raises(ValueError, match="vectorization must be one of"):
        resolve_vectorization("PRS3-Track-v0", "threads")
