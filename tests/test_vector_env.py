"""The batched vector environment (prs3_env/envs/vector.py) against N single environments, its
autoreset modes, per-environment settings, the stable-baselines3 adapter, and the single
environment's recorded reference runs (tests/data/env_reference.npz)."""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from reference_runs import ENV_CASES, env_case

import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs.vector import PRS3VectorEnv
from prs3_env.references import HeaveSine
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import PlantPerturbation

REFERENCE = Path(__file__).parent / "data" / "env_reference.npz"
#: What an observation or a reward of the batched environment may differ from a single
#: environment's by: both run the same compiled step, so nothing but the last bit.
EQUAL = 1e-12


def actions(hold: np.ndarray, n: int, steps: int, seed: int = 0,
            normalized: bool = False) -> np.ndarray:
    """Hold +-0.3 V, with a +6 V push from step 300 to 340 that ends episodes at an end stop
    (on the normalised scale: +-0.2 about the hold, pushes of +1)."""
    rng = np.random.default_rng(seed)
    if normalized:
        a = rng.uniform(-0.2, 0.2, (steps, n, 3))
        a[300:340] = 1.0
        return a.astype(np.float32)
    a = hold + rng.uniform(-0.3, 0.3, (steps, n, 3))
    a[300:340] += 6.0
    return a.astype(np.float32)


def single_envs(env_id: str, kwargs_per_env: list[dict]) -> gym.vector.SyncVectorEnv:
    """N single environments (``gym.make``, with its time limit) stepped by Gymnasium's own
    SyncVectorEnv: the reference behaviour, next-step autoreset."""
    return gym.vector.SyncVectorEnv([lambda kw=kw: gym.make(env_id, **kw)
                                     for kw in kwargs_per_env])


@pytest.mark.slow
@pytest.mark.parametrize(("env_id", "shared"), [
    ("PRS3-Track-v0", {}), ("PRS3-PointToPoint-v0", {}),
    # a wide span (1.5 V) so that the random actions still crash within the run
    ("PRS3-TrackNormalized-v0", {"reset_noise_scale": (0.002, 0.01), "action_span": 1.5})])
def test_the_batch_gives_the_observations_and_rewards_of_single_environments(env_id, shared):
    """Four environments with their own computation delays, randomisation, sensor noise and
    action latency (volts, or normalised actions with reset noise), over 1,250 steps that cross
    time limits, end-stop failures and the autoresets after them: the batch equals four single
    environments to the last bit."""
    per_env = {"compute_delay": [0.005, 0.004, 0.0, 0.005],
               "randomization": [None, {"mass": 0.2, "friction": 0.3}, None, {"gain": 0.1}],
               "sensor_noise": [0.0, 0.0, 0.7, 0.0],
               "action_latency": [0, 1, 0, 2]}
    n = 4
    kwargs = [{**{k: v[i] for k, v in per_env.items()}, **shared} for i in range(n)]
    batched = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                           **per_env, **shared)
    assert isinstance(batched.unwrapped, PRS3VectorEnv)
    reference = single_envs(env_id, kwargs)
    obs_b, info_b = batched.reset(seed=11)
    obs_s, info_s = reference.reset(seed=11)
    np.testing.assert_allclose(obs_b, obs_s, rtol=0, atol=EQUAL)
    hold = batched.unwrapped.plants[0].gravity_voltage()
    ends = 0
    for a in actions(hold, n, 1250, normalized="Normalized" in env_id):
        obs_b, rew_b, term_b, trunc_b, info_b = batched.step(a)
        obs_s, rew_s, term_s, trunc_s, info_s = reference.step(a)
        np.testing.assert_allclose(obs_b, obs_s, rtol=0, atol=EQUAL)
        np.testing.assert_allclose(rew_b, rew_s, rtol=0, atol=EQUAL)
        np.testing.assert_array_equal(term_b, term_s)
        np.testing.assert_array_equal(trunc_b, trunc_s)
        stepped = info_s["_q"]
        np.testing.assert_array_equal(info_b["_q"], stepped)
        np.testing.assert_allclose(info_b["q"][stepped], info_s["q"][stepped], rtol=0,
                                   atol=EQUAL)
        assert list(info_b["failure"][term_b]) == list(info_s["failure"][term_s])
        ends += int(np.sum(term_b | trunc_b))
    assert ends >= 8  # failures and time limits both happened, and the autoresets after them
    batched.close()
    reference.close()


def test_autoreset_modes():
    """NEXT_STEP: the step after an end resets (reward 0, the first observation); SAME_STEP:
    the ending step resets at once and keeps the last observation in info["final_obs"];
    DISABLED: stepping an ended environment before resetting it is an error."""
    ref = HeaveSine(0.0, 1.0, 0.05, RobotParams.default().home_pose)  # 5 steps
    obs = {}
    for mode in AutoresetMode:
        env = gym.make_vec("PRS3-Track-v0", num_envs=2, vectorization_mode="vector_entry_point",
                           reference=ref, autoreset_mode=mode)
        assert env.metadata["autoreset_mode"] == mode
        first, _ = env.reset(seed=0)
        hold = env.unwrapped.plants[0].gravity_voltage()
        volts = np.tile(hold, (2, 1)).astype(np.float32)
        for _ in range(4):
            env.step(volts)
        last, reward, terminated, truncated, info = env.step(volts)
        assert truncated.all() and not terminated.any()
        if mode == AutoresetMode.SAME_STEP:
            np.testing.assert_array_equal(last, first)  # already reset
            assert info["_final_obs"].all() and info["final_obs"][0].shape == (57,)
            assert not np.array_equal(info["final_obs"][0], first[0])
            assert "reward_tracking" in info["final_info"]
            assert not info["_reward_tracking"].any()
        elif mode == AutoresetMode.NEXT_STEP:
            again, reward, terminated, truncated, info = env.step(volts)
            np.testing.assert_array_equal(again, first)
            assert (reward == 0.0).all() and not (terminated | truncated).any()
            assert info["_perturbation"].all() and not info["_reward_tracking"].any()
        else:
            with pytest.raises(RuntimeError, match="DISABLED"):
                env.step(volts)
            again, _ = env.reset(options={"reset_mask": np.array([True, False])})
            np.testing.assert_array_equal(again[0], first[0])
            with pytest.raises(RuntimeError, match=r"environments \[1\] ended"):
                env.step(volts)
        obs[mode] = last
        env.close()


def test_an_evaluation_steps_only_the_episodes_still_running():
    """step(actions, active=mask), DISABLED autoreset: the environments left out hold (their
    observation, their truth), report no reward or end and mask their information; the one
    stepped runs as it would alone; an ended one stays ended until reset; other modes refuse
    the mask."""
    robot = RobotParams.default()
    short, long = (HeaveSine(0.0, 1.0, d, robot.home_pose) for d in (0.03, 0.08))  # 3, 8 steps
    env = gym.make_vec("PRS3-Track-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       reference=[short, long], autoreset_mode=AutoresetMode.DISABLED,
                       max_episode_steps=None)
    alone = gym.make("PRS3-Track-v0", reference=long)
    obs, _ = env.reset(seed=[0, 1])
    single, _ = alone.reset(seed=1)
    hold = np.tile(env.unwrapped.plants[0].gravity_voltage(), (2, 1)).astype(np.float32)
    running = np.ones(2, dtype=bool)
    steps = 0
    while running.any():
        before = obs.copy()
        q_before = env.unwrapped.batch.info(0)["q"]
        obs, reward, terminated, truncated, info = env.step(hold, active=running)
        steps += 1
        single, r1, _, t1, i1 = alone.step(hold[1])
        np.testing.assert_array_equal(obs[1], single)
        assert reward[1] == r1 and truncated[1] == t1
        assert np.array_equal(info["q"][1], i1["q"])
        if not running[0]:  # held: nothing moved, nothing reported
            np.testing.assert_array_equal(obs[0], before[0])
            assert env.unwrapped.batch.info(0)["q"].tolist() == q_before.tolist()
            assert reward[0] == 0.0 and not (terminated[0] or truncated[0])
            assert not info["_q"][0] and info["_q"][1]
        running &= ~(terminated | truncated)
        assert running.tolist() == [steps < 3, steps < 8]
    assert steps == 8
    with pytest.raises(RuntimeError, match=r"environments \[0\] ended"):
        env.step(hold, active=np.array([True, False]))
    with pytest.raises(ValueError, match="bool array of shape"):
        env.step(hold, active=np.array([1, 0]))
    next_step = gym.make_vec("PRS3-Track-v0", num_envs=2, vectorization_mode="vector_entry_point")
    next_step.reset(seed=0)
    with pytest.raises(ValueError, match="autoreset_mode DISABLED"):
        next_step.step(hold, active=np.array([True, False]))


def test_per_environment_references_and_reset_options():
    robot = RobotParams.default()
    home = np.array(robot.home_pose)
    refs = [HeaveSine(0.01 * (i + 1), 1.0, 2.0, robot.home_pose) for i in range(3)]
    env = gym.make_vec("PRS3-Track-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       reference=refs)
    obs, info = env.reset(seed=0, options={"perturbation": [None, PlantPerturbation(1.3),
                                                            None]})
    assert info["perturbation"][1].mass_scale == 1.3
    assert info["perturbation"][0].mass_scale == 1.0
    lay = env.unwrapped.obs_layout
    hold = env.unwrapped.plants[0].gravity_voltage()
    for _ in range(25):
        obs, *_ = env.step(np.tile(hold, (3, 1)).astype(np.float32))
    heave = lay.get(obs, "pose_ref")[:, 0] - home[0]
    amplitude = np.array([0.01, 0.02, 0.03])
    assert heave == pytest.approx(amplitude * np.sin(2 * np.pi * 0.25), rel=1e-6)
    start = np.array([home, home + [0.01, 0.0, 0.0], home + [0.0, 0.05, 0.0]])
    obs, _ = env.reset(options={"initial_pose": start})
    np.testing.assert_allclose(lay.get(obs, "pose"), start, atol=2e-5)
    with pytest.raises(ValueError, match="compute_delay must be one value for all 3"):
        gym.make_vec("PRS3-Track-v0", num_envs=3, vectorization_mode="vector_entry_point",
                     compute_delay=[0.005, 0.004])
    with pytest.raises(ValueError, match=r"actions\[1, 2\] is nan"):
        env.step(np.array([[0.0] * 3, [0.0, 0.0, np.nan], [0.0] * 3]))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"referense": refs})
    env.close()


def test_the_stable_baselines3_adapter_steps_ends_and_reports_like_a_vec_env():
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.vec_env import BatchedVecEnv, make_batched_vec_env

    ref = HeaveSine(0.0, 1.0, 0.1, RobotParams.default().home_pose)  # 10 steps
    venv = VecMonitor(make_batched_vec_env("PRS3-Track-v0", 3, seed=4,
                                           env_kwargs={"reference": ref}))
    obs = venv.reset()
    assert obs.shape == (3, 57) and venv.action_space.high.tolist() == [1.0, 1.0, 1.0]
    hold = venv.get_attr("unwrapped")[0].plants[0].gravity_voltage()
    normalised = np.tile(hold / 10.0, (3, 1))  # plain RL: volts = 10 V x a
    for _ in range(10):
        obs, rewards, dones, infos = venv.step(normalised)
        assert rewards.dtype == np.float32 and len(infos) == 3
    assert dones.all()
    assert all(i["TimeLimit.truncated"] for i in infos)
    assert infos[0]["terminal_observation"].shape == (57,)
    assert infos[0]["episode"]["l"] == 10  # VecMonitor saw the whole episode
    # the hold tracks a still reference: ten healthy rewards, nearly no cost
    assert 9.9 < infos[0]["episode"]["r"] <= 10.0
    with pytest.raises(ValueError, match="SAME_STEP"):
        BatchedVecEnv(gym.make_vec("PRS3-Track-v0", num_envs=2,
                                   vectorization_mode="vector_entry_point").unwrapped)
    venv.close()


def test_a_copy_of_the_single_environment_continues_exactly():
    env = gym.make("PRS3-Track-v0")
    env.reset(seed=5)
    hold = env.unwrapped.plant.gravity_voltage()
    for _ in range(40):
        env.step((hold + 0.05).astype(np.float32))
    twins = [copy.deepcopy(env.unwrapped), pickle.loads(pickle.dumps(env.unwrapped))]
    drive = (hold - 0.03).astype(np.float32)
    runs = [[other.step(drive)[0] for _ in range(60)] for other in (env.unwrapped, *twins)]
    for other in runs[1:]:
        np.testing.assert_array_equal(np.array(other), np.array(runs[0]))


@pytest.mark.parametrize("case", list(ENV_CASES))
def test_the_single_environment_reproduces_its_recorded_runs(case):
    """260 steps of each recorded case (tracking at the default 5 ms delay; a 4 ms delay with
    action latency and sensor noise; point-to-point with domain randomisation), with episodes
    ending at end stops and restarting: the rewritten pipeline gives the recorded
    observations, rewards, flags, true positions and currents."""
    recorded = np.load(REFERENCE)
    run = env_case(case)
    for key, values in run.items():
        if key == "reward":  # recorded with the reward before issue 23 (test_reward.py pins it)
            continue
        np.testing.assert_allclose(np.asarray(values, dtype=float),
                                   recorded[f"{case}/{key}"].astype(float),
                                   rtol=1e-12, atol=1e-9, err_msg=f"{case}: {key}")
    assert recorded[f"{case}/terminated"].sum() >= 3


def test_point_to_point_transition_is_checked_alike_single_and_batched():
    """One check of ``set_point_transition`` [s] for the reference, the single and the batched
    environment: a move must end within the set point's 2 s hold."""
    from prs3_env.envs.point_to_point_v0 import random_set_points

    params = RobotParams.default()
    for build in (lambda v: gym.make("PRS3-PointToPoint-v0", set_point_transition=v),
                  lambda v: gym.make_vec("PRS3-PointToPoint-v0", num_envs=2,
                                         set_point_transition=v),
                  lambda v: random_set_points(params, np.random.default_rng(0), v)):
        for bad in (2.0, -0.1, "1"):
            with pytest.raises(ValueError, match=r"set_point_transition must lie in \[0, 2\) s"):
                build(bad)
    ref = random_set_points(params, np.random.default_rng(0), 0.5)
    assert ref.transition == 0.5 and ref.hold == pytest.approx(1.5)


def test_a_longer_reference_after_steps_is_stepped_on_its_own_rows():
    """The step's compiled entry point is bound to the batch's arrays: a reset to a longer
    reference grows the reference tables after steps were taken, and the steps after it read
    the new tables (the environment steps as a fresh one reset to that reference does)."""
    from prs3_env.references import HeaveSine
    from prs3_env.robot.params import RobotParams

    home = RobotParams.default().home_pose
    short = HeaveSine(amplitude=0.005, period=1.0, duration=0.5, center=home)
    long = HeaveSine(amplitude=0.01, period=2.0, duration=8.0, center=home)
    env = gym.make("PRS3-TrackNormalized-v0")   # a = 0: the gravity hold
    fresh = gym.make("PRS3-TrackNormalized-v0")
    env.reset(seed=0, options={"reference": short})
    for _ in range(20):
        env.step(np.zeros(3, dtype=np.float32))
    got = [env.reset(seed=1, options={"reference": long})[0]]
    want = [fresh.reset(seed=1, options={"reference": long})[0]]
    for k in range(300):
        a = np.full(3, 0.1 * np.sin(0.05 * k), dtype=np.float32)
        got.append(env.step(a)[0])
        want.append(fresh.step(a)[0])
    np.testing.assert_array_equal(np.array(got), np.array(want))
