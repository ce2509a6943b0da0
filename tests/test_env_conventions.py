"""Gymnasium's conventions (issue 13): copies that behave identically, a clear error after the
end, start-state noise, render modes and camera, fixed metadata, video recording, and the
normalised action scale."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.action import NORMALIZED_SPAN, NormalizedAction
from prs3_env.envs.base import display_available
from prs3_env.envs.track_v0 import PRS3TrackEnv
from prs3_env.references import HeaveSine
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.sim.plant import PlantPerturbation

COPIES = {"pickle": lambda env: pickle.loads(pickle.dumps(env)), "deepcopy": copy.deepcopy}
ALL_IDS = ["PRS3-Track-v0", "PRS3-PointToPoint-v0", "PRS3-TrackNormalized-v0",
           "PRS3-PointToPointNormalized-v0"]


# --- copies ---------------------------------------------------------------------------------
@pytest.mark.parametrize("how", COPIES)
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_gymnasiums_pickle_check_passes(env_id, how):
    """Gymnasium's check: a copy, reset with the same seed and stepped with the same actions,
    gives the same observations, rewards and infos."""
    env = gym.make(env_id)
    twin = COPIES[how](env)
    assert data_equivalence(env.reset(seed=5), twin.reset(seed=5), exact=True)
    rng = np.random.default_rng(0)
    hold = env.unwrapped.plant.gravity_voltage()
    for _ in range(20):
        action = (rng.uniform(-0.3, 0.3, 3) + (0 if "Normalized" in env_id else hold))
        action = action.astype(np.float32)
        assert data_equivalence(env.step(action), twin.step(action), exact=True)
    env.close()
    twin.close()


@pytest.mark.render
@pytest.mark.parametrize("how", COPIES)
def test_a_copy_taken_mid_episode_continues_it_bit_for_bit(how):
    env = gym.make("PRS3-Track-v0", randomization={"mass": 0.2, "friction": 0.3},
                   sensor_noise=1.0, action_latency=1, reset_noise_scale=(0.002, 0.01),
                   render_mode="rgb_array", width=64, height=48)
    env.reset(seed=3)
    hold = env.unwrapped.plant.gravity_voltage()

    def volts(k):  # a gentle wobble: about 6 mm
        return (hold + 0.3 * np.sin(k / 5.0 + np.arange(3))).astype(np.float32)

    for k in range(30):
        env.step(volts(k))
    env.render()  # an OpenGL context exists now: the copy opens its own
    twin = COPIES[how](env)
    u, v = env.unwrapped, twin.unwrapped
    assert v.data is v.plant.data and v.model is v.plant.model  # one MuJoCo state per copy
    assert v.data is not u.data
    for k in range(30, 70):
        a, b = env.step(volts(k)), twin.step(volts(k))
        assert not a[2] and data_equivalence(a, b, exact=True)
    assert np.array_equal(env.render(), twin.render())
    # and they are independent: pushing one leaves the other alone
    twin.step(np.full(3, 5.0, dtype=np.float32))
    assert not np.array_equal(u.plant.q, v.plant.q)
    env.close()
    twin.close()


# --- the end of an episode ------------------------------------------------------------------
def test_stepping_after_the_end_raises_a_clear_error(robot):
    env = gym.make("PRS3-Track-v0", reference=HeaveSine(0.0, 1.0, 0.05, robot.home_pose))
    with pytest.raises(RuntimeError, match=r"reset\(\) before step"):
        env.unwrapped.step(np.zeros(3, dtype=np.float32))
    env.reset(seed=0)
    hold = env.unwrapped.plant.gravity_voltage().astype(np.float32)
    for _ in range(5):
        *_, truncated, _ = env.step(hold)
    assert truncated
    with pytest.raises(RuntimeError, match=r"after the episode ended.*truncated.*t = 0\.05 s"):
        env.step(hold)
    env.reset(seed=0)  # a new episode runs again
    env.step(hold)
    env = gym.make("PRS3-Track-v0")
    env.reset(seed=0)
    while not env.step(np.zeros(3, dtype=np.float32))[2]:
        pass
    with pytest.raises(RuntimeError, match=r"terminated by a failure \(end_stop: slider"):
        env.step(np.zeros(3, dtype=np.float32))
    env.close()


# --- start-state noise ----------------------------------------------------------------------
def test_reset_noise_scale_spreads_the_start_state_within_its_half_widths(robot):
    # the drawing itself, so that its true sliders are where its kinematics puts them
    env = gym.make("PRS3-Track-v0", robot=robot)
    obs, info = env.reset(seed=0)
    lay = env.unwrapped.obs_layout
    assert np.all(env.unwrapped.plant.qd == 0.0)  # default: at rest on the reference
    assert np.max(np.abs(info["q"] - info["q_ref"])) < 1e-9
    dq, dqd = 0.003, 0.02
    env = gym.make("PRS3-Track-v0", robot=robot, reset_noise_scale=(dq, dqd))
    errors, speeds = [], []
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        errors.append(info["q"] - info["q_ref"])
        speeds.append(env.unwrapped.plant.qd)
        # the observation starts from the true velocity, as if the encoders had been running
        assert lay.get(obs, "qd") == pytest.approx(speeds[-1], abs=1e-6)
    errors, speeds = np.array(errors), np.array(speeds)
    assert np.max(np.abs(errors)) <= dq + 1e-9 and np.max(np.abs(speeds)) <= dqd + 1e-9
    assert np.ptp(errors) > dq and np.ptp(speeds) > dqd  # they really spread
    assert np.all(np.std(errors, axis=0) > 0.3 * dq)
    # the loop is closed at the noisy start, and the same seed gives the same start
    assert env.unwrapped.plant.constraint_violation() < 1e-9
    again, _ = env.reset(seed=29)
    assert np.array_equal(again, obs)
    one = gym.make("PRS3-Track-v0", reset_noise_scale=0.001).unwrapped
    assert one.reset_noise_scale == (0.001, 0.001)  # one number: both, as in Gymnasium
    with pytest.raises(ValueError, match="reset_noise_scale"):
        gym.make("PRS3-Track-v0", reset_noise_scale=-0.1)
    with pytest.raises(ValueError, match="reset_noise_scale"):
        gym.make("PRS3-Track-v0", reset_noise_scale=(0.1, 0.2, 0.3))
    env.close()


# --- metadata, rendering, video -------------------------------------------------------------
def test_metadata_is_the_classs_own():
    a = gym.make("PRS3-Track-v0").unwrapped
    b = gym.make("PRS3-PointToPoint-v0", render_mode="rgb_array").unwrapped
    assert a.metadata is type(a).metadata and b.metadata is type(b).metadata
    assert a.metadata == {"render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
                          "render_fps": 100}
    assert a.metadata["render_fps"] == round(1.0 / a.dt)
    if not display_available():
        with pytest.raises(RuntimeError, match="display"):
            PRS3TrackEnv(render_mode="human")


@pytest.mark.render
def test_depth_and_the_default_camera_config(robot):
    env = gym.make("PRS3-Track-v0", render_mode="depth_array", width=96, height=72)
    env.reset(seed=0)
    depth = env.render()
    assert depth.shape == (72, 96) and depth.dtype == np.float32
    assert 0.0 <= depth.min() < depth.max() <= 1.0
    assert np.ptp(depth) > 0.005  # the robot stands in front of the background
    env.close()
    # no camera named: the free camera of default_camera_config, by default the front view
    front = gym.make("PRS3-Track-v0", render_mode="rgb_array", width=96, height=72)
    free = gym.make("PRS3-Track-v0", render_mode="rgb_array", width=96, height=72,
                    camera_name=None)
    front.reset(seed=0)
    free.reset(seed=0)
    assert np.abs(front.render().astype(int) - free.render()).mean() < 1.0
    config = free.unwrapped.default_camera_config
    assert config["distance"] == pytest.approx(1.31, abs=0.01)
    assert config["lookat"][2] == pytest.approx(0.55 * robot.home_pose[0])
    far = gym.make("PRS3-Track-v0", render_mode="rgb_array", width=96, height=72,
                   camera_name=None, default_camera_config={**config, "distance": 4.0})
    far.reset(seed=0)
    red = [np.sum((f[..., 0] > 120) & (f[..., 1] < 70) & (f[..., 2] < 70))
           for f in (free.render(), far.render())]
    assert red[1] < red[0] / 4  # farther away, the red platform covers fewer pixels
    both = gym.make("PRS3-Track-v0", render_mode="rgbd_tuple", width=32, height=24)
    both.reset(seed=0)
    rgb, d = both.render()
    assert rgb.shape == (24, 32, 3) and d.shape == (24, 32)
    with pytest.raises(ValueError, match="camera_name or camera_id"):
        gym.make("PRS3-Track-v0", camera_id=0)
    for e in (front, free, far, both):
        e.close()


@pytest.mark.render
def test_record_video_writes_an_episode(tmp_path):
    pytest.importorskip("moviepy", reason="gymnasium's RecordVideo needs moviepy: "
                                          "pip install 'prs3[video]'")
    from gymnasium.wrappers import RecordVideo

    folder = tmp_path / "videos"          # a new folder: RecordVideo warns over an existing one
    env = RecordVideo(gym.make("PRS3-Track-v0", render_mode="rgb_array", width=64, height=48),
                      str(folder), episode_trigger=lambda episode: True, disable_logger=True)
    env.reset(seed=0)
    hold = env.unwrapped.plant.gravity_voltage().astype(np.float32)
    for _ in range(20):
        env.step(hold)
    env.close()
    videos = list(folder.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


# --- the normalised action scale ------------------------------------------------------------
def test_the_normalized_action_is_a_deviation_from_the_gravity_hold(robot):
    env = gym.make("PRS3-TrackNormalized-v0", robot=robot)  # the drawing, simulated as drawn
    u = env.unwrapped
    assert u.action_scale == "normalized"
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert gym.make("PRS3-Track-v0").action_space.high[0] == pytest.approx(10.0)
    obs, _ = env.reset(seed=0, options={"reference": HeaveSine(0.0, 1.0, 2.0,
                                                               robot.home_pose)})
    # the hold at home from the robot file's own model (not the simulator's): about 0.1 V
    model = DynamicModel.from_params(robot)
    lay = u.obs_layout
    hold = model.force_to_volts(model.gravity(lay.get(obs, "q"), lay.get(obs, "pose")))
    assert hold == pytest.approx(u.plant.gravity_voltage(), abs=1e-6)
    assert 0.05 < hold.mean() < 0.2
    _, _, _, _, info = env.step(np.array([1.0, -1.0, 0.5], dtype=np.float32))
    assert info["voltage_desired"] == pytest.approx(hold + NORMALIZED_SPAN * np.array(
        [1.0, -1.0, 0.5]), abs=1e-6)
    assert np.max(np.abs(info["voltage_applied"] - info["voltage_desired"])) <= robot.dac_lsb
    # beyond the box: clipped to it (as stable-baselines3 does), not past the span
    _, _, _, _, info = env.step(np.array([4.0, -7.0, 0.0], dtype=np.float32))
    assert info["voltage_desired"][:2] == pytest.approx(
        NormalizedAction(robot, lay).hold(env.unwrapped._obs)[:2]
        + NORMALIZED_SPAN * np.array([1.0, -1.0]), abs=1e-3)
    with pytest.raises(ValueError, match=r"action\[1\] is nan"):
        env.step(np.array([0.0, np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="action_scale"):
        gym.make("PRS3-Track-v0", action_scale="amps")
    env.close()


def test_zero_normalized_action_holds_the_robot_and_ignores_the_simulators_truth(robot):
    """a = 0 holds the nominal robot within friction's dead band; on a plant twice as heavy
    it still commands the robot file's hold, so the platform sinks: the map knows no truth."""
    reference = HeaveSine(0.0, 1.0, 1.0, robot.home_pose)
    env = gym.make("PRS3-TrackNormalized-v0", robot=robot)  # the drawing, simulated as drawn
    env.reset(seed=0, options={"reference": reference})
    for _ in range(100):
        _, _, terminated, _, info = env.step(np.zeros(3, dtype=np.float32))
        assert not terminated
    assert np.max(np.abs(info["q"] - info["q_ref"])) < 1e-4
    nominal = info["voltage_desired"]
    env.reset(seed=0, options={"reference": reference,
                               "perturbation": PlantPerturbation(mass_scale=2.0)})
    for _ in range(100):
        _, _, terminated, _, info = env.step(np.zeros(3, dtype=np.float32))
        if terminated:
            break
    assert info["voltage_desired"] == pytest.approx(nominal, abs=2e-3)
    assert np.min(info["q"] - info["q_ref"]) < -1e-3
    env.close()


# --- the action span and the observation's bounds -------------------------------------------
def test_the_action_span_sets_the_normalized_volts_and_the_last_actions_scale():
    env = gym.make("PRS3-TrackNormalized-v0", action_span=0.2)
    u = env.unwrapped
    obs, _ = env.reset(seed=3)
    hold = NormalizedAction(u.params, u.obs_layout).hold(obs)
    a = np.array([1.0, -0.5, 0.25], dtype=np.float32)
    obs, _, _, _, info = env.step(a)
    assert info["voltage_desired"] == pytest.approx(hold + 0.2 * a, abs=1e-6)
    # last_action: the applied volts over the span
    lay = u.obs_layout
    assert obs[lay.slice("last_action")] == pytest.approx(info["voltage_applied"] / 0.2,
                                                          rel=1e-6)
    assert lay.get(obs, "last_action") == pytest.approx(info["voltage_applied"], abs=1e-6)
    assert u.normalized_action.span == 0.2 and lay.action_span == 0.2
    # the vector environment builds the same layout from the same keyword
    venv = gym.make_vec("PRS3-TrackNormalized-v0", num_envs=2, action_span=0.2,
                        vectorization_mode="vector_entry_point")
    assert venv.unwrapped.obs_layout == lay
    assert venv.unwrapped.single_observation_space == u.observation_space
    assert NORMALIZED_SPAN == 0.4  # the measured default (docs/results/action_span.json)
    for bad in (0.0, -0.3, float("nan"), float("inf"), "0.3"):
        with pytest.raises(ValueError, match="action_span"):
            gym.make("PRS3-TrackNormalized-v0", action_span=bad)


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_random_actions_keep_every_observation_inside_its_finite_box(env_id):
    """Uniform random actions over the whole box (volts: mostly failures at an end stop within
    tens of steps; normalised: a few hundred steps), every observation returned, the last of a
    failing step included, lies inside the finite observation space; Gymnasium's checker has
    nothing to say about it."""
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, max_episode_steps=300)
    space = env.observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    env.action_space.seed(0)
    failures, steps = 0, 0
    for episode in range(8):
        obs, _ = env.reset(seed=episode)
        assert space.contains(obs)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            steps += 1
            outside = np.flatnonzero((obs < space.low) | (obs > space.high))
            assert outside.size == 0, (episode, steps, outside, obs[outside])
            failures += terminated
            done = terminated or truncated
    assert failures >= (2 if "Normalized" not in env_id else 0) and steps >= 200
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # (the volts ids' action box is +-10 V by design, which the checker remarks on)
    about_obs = [str(w.message) for w in caught if "observation" in str(w.message).lower()]
    assert not about_obs, about_obs
