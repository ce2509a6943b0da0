"""The robustness protocol's distribution and its disjoint sets (its statistics:
tests/test_statistics.py)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import prs3_env  # noqa: F401  (registers the environments)
from experiments.protocol import (
    NOMINAL,
    Distribution,
    draw_conditions,
    references,
    tasks,
)
from prs3_env.robot.params import RobotParams


def test_conditions_follow_the_documented_distribution():
    dist = Distribution()
    conds = draw_conditions("eval", 200)
    payload = np.array([c.payload_kg for c in conds])
    friction = np.array([c.friction_scale for c in conds])
    gain = np.array([c.gain_scale for c in conds])
    delay = np.array([c.compute_delay_s for c in conds])
    noise = np.array([c.sensor_noise_counts for c in conds])
    for values, (low, high) in ((payload, dist.payload_kg), (friction, dist.friction_scale),
                                (gain, dist.gain_scale), (delay, dist.compute_delay_s),
                                (noise, dist.sensor_noise_counts)):
        assert values.min() >= low and values.max() <= high
        assert values.max() - values.min() > 0.8 * (high - low)   # the range is covered
    # friction is log-uniform: as many draws below 1 as above
    assert abs(np.mean(friction < 1.0) - 0.5) < 0.12
    assert np.median(delay) == pytest.approx(0.0045, abs=0.001)
    # every condition is its own robot as built, carrying its payload on the platform
    c = conds[0]
    robot = c.robot()
    assert robot.is_as_built and robot.design() == RobotParams.default()
    from prs3_env.robot.as_built import draw_as_built

    bare = draw_as_built(RobotParams.default(), c.seed)
    added = robot.platform_mass * (robot.platform_mass_factor - bare.platform_mass_factor)
    assert added == pytest.approx(c.payload_kg, rel=1e-9)


def test_train_and_eval_sets_are_disjoint_and_reproducible():
    train, evals = draw_conditions("train", 50), draw_conditions("eval", 50)
    assert not {c.seed for c in train} & {c.seed for c in evals}
    assert draw_conditions("eval", 5) == evals[:5]                 # fixed seeds
    r_train = references("train", 3)
    r_eval = references("eval", 3)
    assert not {r.name for r in r_train} & {r.name for r in r_eval}
    assert {r.name for r in r_eval} >= {"fig7_like", "table5_like"}
    assert all(r.reference != s.reference for r in r_train for s in r_eval)
    with pytest.raises(KeyError, match="sets are"):
        draw_conditions("test", 1)


def test_a_condition_builds_its_environment():
    c = draw_conditions("eval", 1)[0]
    task = tasks([c], references("eval", 0, families=("tracking",)))[0]
    env = gym.make(task.env_id, reference=task.reference, **task.env_kwargs)
    _, info = env.reset(seed=task.seed, options={"perturbation": task.perturbation})
    u = env.unwrapped
    assert u.compute_delay == pytest.approx(c.compute_delay_s)
    assert u.sensor_noise == pytest.approx(c.sensor_noise_counts)
    assert info["perturbation"].friction_scale == pytest.approx(c.friction_scale)
    env.close()
    assert NOMINAL.robot() == RobotParams.default_as_built()


def test_bad_distributions_are_refused():
    with pytest.raises(ValueError, match="compute_delay_s"):
        Distribution(compute_delay_s=(0.0, 0.012))
    with pytest.raises(ValueError, match="payload_kg"):
        Distribution(payload_kg=(2.0, 1.0))


