"""The reward (issue 23): a healthy reward less bounded costs, Markov and bounded by the
discounted horizon; its terms sum to it exactly; an earlier crash scores lower, and on each
task's default references every baseline scores above what any crash before step k* can reach
(issue 13's properties, measured)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import baselines
import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs.options import RewardOptions
from prs3_env.references import HeaveSine

TERMS = ("reward_healthy", "reward_tracking", "reward_effort", "reward_failure")
#: k* per task with the default reward (docs/environments.md states them): a crash at or before
#: this step scores below every one of the nine baselines on the task's default references
#: (seeds 0 and 1; a crash at step k scores at most k - 1, the healthy reward of the k - 1
#: steps before it, so k* is the worst baseline's return rounded up: PD+G0 on both tasks,
#: 325.9 and 571.8).
K_STAR = {"PRS3-Track-v0": 326, "PRS3-PointToPoint-v0": 572}


def run_episode(env: gym.Env, seed: int, act) -> tuple[float, int, dict]:
    """Return, number of steps and last info of one episode of ``act(obs, k) -> action``."""
    obs, info = env.reset(seed=seed)
    total, k = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(act(obs, k))
        total += reward
        k += 1
        if terminated or truncated:
            return total, k, info


def kernel_mean(e: np.ndarray, scales: tuple[float, ...]) -> float:
    """The tracking kernel's mean over sliders and scales, written out independently."""
    return float(np.mean([(e / s) ** 2 / (1 + (e / s) ** 2) for s in scales]))


def test_options_are_validated_naming_the_field():
    for kwargs, field in (({"healthy_reward": 0.5}, "healthy_reward"),
                          ({"tracking_scales": ()}, "tracking_scales"),
                          ({"tracking_scales": (0.005, -1.0)}, "tracking_scales"),
                          ({"tracking_scales": (1e-3,) * 5}, "tracking_scales"),
                          ({"failure_cost": -1.0}, "failure_cost"),
                          ({"effort_weight": math.nan}, "effort_weight")):
        with pytest.raises(ValueError, match=field):
            RewardOptions(**kwargs)
    with pytest.raises(ValueError, match="not both"):
        RewardOptions.of({"failure_cost": 1.0}, healthy_reward=2.0)
    with pytest.raises(ValueError, match="bogus"):
        RewardOptions.of({"bogus": 1.0})
    assert RewardOptions.of({"tracking_scales": [0.01]}) == RewardOptions(tracking_scales=(0.01,))


def test_the_bounds_and_the_kernels():
    opt = RewardOptions()
    assert opt.step_range() == (-1.0, 1.0)
    assert opt.discounted_return_bound(0.99) == pytest.approx(100.0)
    assert RewardOptions(failure_cost=50.0).step_range() == (-51.0, 1.0)
    assert RewardOptions(failure_cost=50.0).crash_return_bound(10) == 9 - 50
    # 0.1 mm costs the fine kernel (0.0005 m) 0.04 of its bound: slope at encoder resolution
    small = opt.tracking_cost(np.full(3, 1e-4))
    assert small == pytest.approx(0.9 * ((0.02**2 / 1.0004) + 0.2**2 / 1.04) / 2, rel=1e-9)
    assert opt.tracking_cost(np.full(3, 2e-4)) > 3.5 * small
    assert opt.tracking_cost(np.full(3, 1e3)) == pytest.approx(0.9)
    assert opt.effort_cost(np.full(3, -10.0), 10.0) == pytest.approx(0.1)
    terms = opt.terms(np.full(3, 1e3), np.full(3, 10.0), 10.0, failed=True)
    assert terms["reward"] == pytest.approx(-1.0) and terms["reward_healthy"] == 0.0


def test_terms_sum_exactly_to_the_reward_and_follow_the_formula():
    """A kick off the gravity hold until the robot hits an end stop: each surviving step earns
    healthy - costs in [0, 1], the failing step -(costs + failure_cost)."""
    env = gym.make("PRS3-Track-v0", failure_cost=5.0, tracking_scales=(0.004, 0.001, 0.0002))
    opt = env.unwrapped.reward_options
    assert opt == RewardOptions(failure_cost=5.0, tracking_scales=(0.004, 0.001, 0.0002))
    env.reset(seed=0)
    volts = (env.unwrapped.plant.gravity_voltage() + [3.0, -3.0, 1.0]).astype(np.float32)
    for _ in range(60):
        _, reward, terminated, _, info = env.step(volts)
        assert reward == sum(info[t] for t in TERMS)  # exactly
        e = info["q_measured"] - info["q_ref"]
        assert -info["reward_tracking"] == pytest.approx(0.9 * kernel_mean(e, opt.tracking_scales))
        assert -info["reward_effort"] == pytest.approx(
            0.1 * np.mean((info["voltage_applied"] / 10.0) ** 2))
        if terminated:
            break
        assert info["reward_healthy"] == 1.0 and info["reward_failure"] == 0.0
        assert 0.0 <= reward <= 1.0
    assert terminated and info["failure"]
    assert info["reward_healthy"] == 0.0 and info["reward_failure"] == -5.0
    assert -6.0 <= reward <= -5.0
    env.close()


def test_holding_still_on_a_sine_earns_one_less_the_kernels_means(robot):
    """At 0 normalised action (the gravity hold) on a 10 mm heave sine the sliders stay home:
    x = A sin(2 pi t) with A = 2 (5 mm) and 20 (0.5 mm), whose kernel averages
    1 - 1/sqrt(1 + A^2) over a period; the effort of the ~0.1 V hold is negligible."""
    env = gym.make("PRS3-TrackNormalized-v0", reference=HeaveSine(0.01, 1.0, 2.0,
                                                                  robot.home_pose))
    total, steps, info = run_episode(env, 0, lambda obs, k: np.zeros(3, dtype=np.float32))
    assert steps == 200 and info["failure"] == ""
    tracking = 0.9 * np.mean([1 - 1 / math.sqrt(1 + a * a) for a in (2.0, 20.0)])
    assert total == pytest.approx(200 * (1 - tracking), abs=0.5)
    assert info["metrics"]["tracking_rms_m"] == pytest.approx(np.full(3, 0.01 / math.sqrt(2)),
                                                              rel=0.02)
    env.close()


def test_crashing_now_never_beats_surviving_one_more_step(robot):
    """For one behaviour up to step k, ending it at step k scores lower than at step k + 1:
    the gravity hold, then 0 V (the robot falls onto its end stop), switched ever later."""
    env = gym.make("PRS3-Track-v0", reference=HeaveSine(0.0, 1.0, 3.0, robot.home_pose))
    hold = env.unwrapped.plant.gravity_voltage().astype(np.float32)
    results = []
    for switch in (0, 1, 2, 5, 20, 100, 150):
        total, steps, info = run_episode(
            env, 0, lambda obs, k, s=switch: hold if k < s else np.zeros(3, np.float32))
        assert info["failure"].startswith("end_stop")
        results.append((steps, total))
    assert all(a[0] < b[0] and a[1] < b[1] for a, b in zip(results, results[1:],
                                                            strict=False)), results
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(K_STAR))
def test_every_baseline_scores_above_any_crash_before_k_star(env_id):
    """The nine baselines on the task's default references (seeds 0, 1) survive and score
    above ``crash_return_bound(k*)``, the best a crash at step k* could reach; k* is the
    worst baseline return rounded up (so the bound is tight to one step)."""
    env = gym.make(env_id)
    opt = env.unwrapped.reward_options
    returns = {}
    for name in baselines.NAMES:
        policy = baselines.make(name, env=env)
        for seed in (0, 1):
            policy.reset()
            total, steps, info = run_episode(env, seed, lambda obs, k, p=policy: p.predict(obs)[0])
            assert steps == 1000 and info["failure"] == "", (name, info["failure"])
            returns[name, seed] = total
    env.close()
    worst = min(returns.values())
    assert opt.crash_horizon(worst) == K_STAR[env_id], (worst, returns)
    assert opt.crash_return_bound(K_STAR[env_id]) < worst <= opt.crash_return_bound(
        K_STAR[env_id] + 1)
