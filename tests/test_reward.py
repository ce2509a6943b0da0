"""The reward: bounded terms that sum to it, and a failure penalty under which crashing never
pays (issue 13: on the default task every crash scores below all nine baselines, and the earlier
the crash, the lower the return)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import baselines
import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs.options import RewardOptions
from prs3_env.references import HeaveSine

SEEDS = (0, 1)


def run_episode(env: gym.Env, seed: int, act) -> tuple[float, int, dict]:
    """Return, number of steps and last info of one episode of ``act(obs, k) -> volts``."""
    obs, info = env.reset(seed=seed)
    total, k = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(act(obs, k))
        total += reward
        k += 1
        if terminated or truncated:
            return total, k, info


def test_each_term_is_bounded_and_they_sum_to_the_reward(robot):
    opt = RewardOptions()
    assert opt.step_cost_bound == pytest.approx(1.01)
    # the kernel: quadratic for small errors, half its bound at the scale, never above it,
    # and still sloped far out (25 mm costs visibly more than 12.5 mm)
    assert opt.tracking_cost(np.full(3, 1e-4)) == pytest.approx((1e-4 / 5e-3) ** 2, rel=1e-3)
    assert opt.tracking_cost(np.full(3, 5e-3)) == pytest.approx(0.5)
    assert opt.tracking_cost(np.array([1e3, -1e3, 1e3])) == pytest.approx(1.0)
    assert opt.tracking_cost(np.full(3, 0.025)) - opt.tracking_cost(np.full(3, 0.0125)) > 0.09
    assert opt.effort_cost(np.array([-10.0, -10.0, -10.0]), 10.0) == pytest.approx(0.01)
    assert opt.failure_cost(1000, 0) == pytest.approx(2020.0)
    assert opt.failure_cost(1000, 1000) == pytest.approx(1010.0)
    with pytest.raises(ValueError, match="steps_done"):
        opt.failure_cost(100, 101)
    with pytest.raises(ValueError, match="tracking_scale"):
        RewardOptions(tracking_scale=0.0)

    env = gym.make("PRS3-Track-v0")
    env.reset(seed=0)
    u = env.unwrapped
    volts = (u.plant.gravity_voltage() + [3.0, -3.0, 1.0]).astype(np.float32)
    for _ in range(30):
        _, reward, terminated, _, info = env.step(volts)
        terms = info["reward_tracking"], info["reward_effort"], info["reward_failure"]
        assert reward == terms[0] + terms[1] + terms[2]  # exactly
        assert -opt.tracking_weight <= terms[0] <= 0.0 and -opt.effort_weight <= terms[1] <= 0
        e = info["q_measured"] - info["q_ref"]
        assert -terms[0] == pytest.approx(np.mean((e / 0.005) ** 2 / (1 + (e / 0.005) ** 2)))
        assert -terms[1] == pytest.approx(0.01 * np.mean((info["voltage_applied"] / 10.0) ** 2))
        if terminated:
            break
    assert terminated and terms[2] == -opt.failure_cost(1000, u._k)
    env.close()


def test_holding_still_on_a_sine_costs_the_kernels_mean(robot):
    """At 0 normalised action (the gravity hold) on a 10 mm heave sine the sliders stay home:
    x = 2 sin(2 pi t), whose kernel averages 1 - 1/sqrt(5) = 0.553 over a period."""
    env = gym.make("PRS3-TrackNormalized-v0", reference=HeaveSine(0.01, 1.0, 2.0,
                                                                  robot.home_pose))
    total, steps, info = run_episode(env, 0, lambda obs, k: np.zeros(3, dtype=np.float32))
    assert steps == 200 and info["failure"] == ""
    assert total == pytest.approx(-200 * (1 - 1 / math.sqrt(5)), abs=0.5)
    env.close()


@pytest.fixture(scope="module")
def baseline_returns() -> dict[tuple[str, int], float]:
    """The nine controllers' returns on the default tracking task, two seeds (about 5 s)."""
    env = gym.make("PRS3-Track-v0")
    out = {}
    for name in baselines.NAMES:
        policy = baselines.make(name, env=env)
        for seed in SEEDS:
            policy.reset()
            total, steps, info = run_episode(env, seed, lambda obs, k, p=policy: p.predict(obs)[0])
            assert steps == 1000 and info["failure"] == "", (name, info["failure"])
            out[name, seed] = total
    env.close()
    return out


def tracks_then_crashes(env: gym.Env, name: str, switch: int, volts: float):
    """The baseline ``name`` until step ``switch``, then constant volts."""
    policy = baselines.make(name, env=env)
    policy.reset()

    def act(obs, k):
        return policy.predict(obs)[0] if k < switch else np.full(3, volts, dtype=np.float32)

    return act


@pytest.mark.slow
def test_every_crash_scores_below_every_baseline_and_earlier_crashes_score_lower(
        baseline_returns):
    """Crashes of the issue (+10 V from the start: 6 steps; 0 V, the robot falls: about 110
    steps) and the best tracker or the worst baseline crashing ever later."""
    env = gym.make("PRS3-Track-v0")
    worst_baseline = min(baseline_returns.values())
    assert max(baseline_returns.values()) > -10.0 and worst_baseline > -600.0
    bound = env.unwrapped.reward_options.step_cost_bound
    for seed in SEEDS:
        for base in ("sadegh_horowitz", "pd_g"):
            crashes = []
            # the last one 1 s before the end: the drives' speed limit (0.34 m/s) takes a few
            # tenths of a second to reach a stop
            for switch, volts in ((0, 10.0), (0, 0.0), (50, -10.0), (300, 0.0), (700, 10.0),
                                  (900, -10.0)):
                total, steps, info = run_episode(
                    env, seed, tracks_then_crashes(env, base, switch, volts))
                assert info["failure"], (base, switch, volts)
                crashes.append((switch, steps, total))
            # however well it tracked before, a crash scores below every baseline, and below a
            # whole episode at the worst cost a surviving policy could have
            assert max(c[2] for c in crashes) < worst_baseline, crashes
            assert max(c[2] for c in crashes) < -1000 * bound
            # the same behaviour crashing later scores higher
            later = sorted(c for c in crashes if c[0] > 0)
            assert all(a[1] < b[1] and a[2] < b[2] for a, b in zip(later, later[1:],
                                                                    strict=False)), later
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


def test_the_penalty_follows_the_episode_length(robot):
    """A 2 s reference: the penalty is 2 x 200 - k steps at the worst cost (not a constant)."""
    env = gym.make("PRS3-Track-v0", reference=HeaveSine(0.0, 1.0, 2.0, robot.home_pose))
    total, steps, info = run_episode(env, 0, lambda obs, k: np.zeros(3, dtype=np.float32))
    assert info["failure"].startswith("end_stop")
    assert info["reward_failure"] == pytest.approx(-1.01 * (400 - steps))
    assert total < -200 * 1.01
    env.close()


def test_point_to_point_costs_little_with_its_default_minimum_jerk_moves():
    """The default set points are reached by 1 s minimum-jerk moves: the good controllers pay
    a few tens per episode (Paden-Panja with its tuned gains: 21), two orders below a crash
    (steps cost them hundreds)."""
    returns = {}
    for transition in (1.0, 0.0):
        env = gym.make("PRS3-PointToPoint-v0", set_point_transition=transition)
        policy = baselines.make("paden_panja", env=env)
        policy.reset()
        total, steps, info = run_episode(env, 0, lambda obs, k, p=policy: p.predict(obs)[0])
        returns[transition] = total
        env.close()
    assert -40.0 < returns[1.0] < 0.0
    assert returns[0.0] < 5 * returns[1.0]
