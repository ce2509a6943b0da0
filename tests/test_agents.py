"""RL agents: short trainings of each algorithm complete, save, load and run like baselines."""

from __future__ import annotations

import dataclasses
import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import agents
import baselines
import prs3_env  # noqa: F401
from agents.policy import PRETRAINED
from experiments.harness import Task, evaluate
from experiments.standard import tracking_reference
from prs3_env.action import NORMALIZED_SPAN
from prs3_env.observation import ObsLayout
from prs3_env.policy import Policy
from prs3_env.robot.params import RobotParams

ROBOT = RobotParams.default()
SHORT = dataclasses.replace(tracking_reference(ROBOT), duration=1.0)
TINY = {  # settings that make a few hundred steps a real (if useless) training run
    "sac": "[hyperparameters]\nlearning_starts = 64\nbatch_size = 32\nbuffer_size = 2000\n"
           "[policy]\nnet_arch = [16, 16]\n",
    "td3": "[hyperparameters]\nlearning_starts = 64\nbatch_size = 32\nbuffer_size = 2000\n"
           "action_noise_std = 0.1\n[policy]\nnet_arch = [16, 16]\n",
    "ppo": "[hyperparameters]\nn_steps = 64\nbatch_size = 32\nn_epochs = 2\n"
           "[policy]\nnet_arch = [16, 16]\n",
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = {}
    for algo, text in TINY.items():
        root = tmp_path_factory.mktemp(algo)
        cfg = root / "config.toml"
        cfg.write_text(f'algo = "{algo}"\n' + text)
        record = agents.train(algo, timesteps=192, seed=1, config=cfg, n_envs=1,
                              out=root / "run", eval_freq=128, eval_episodes=1,
                              checkpoint_freq=128, progress_bar=False,
                              residual="paden_panja" if algo == "sac" else None)
        out[algo] = (record, root)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_short_training_saves_loads_and_runs_through_the_harness(trained, algo):
    record, root = trained[algo]
    assert record.timesteps >= 192 and record.steps_per_s > 0
    assert (root / "run" / "checkpoints").is_dir() and any((root / "run" / "checkpoints").glob(
        "*vecnormalize*.pkl"))
    assert any((root / "run" / "tensorboard").iterdir())
    assert (root / "run" / "eval" / "evaluations.npz").exists()  # held-out evaluation ran
    policy = agents.load(record.agent_path)
    assert isinstance(policy, Policy) and policy.obs_layout == ObsLayout(ROBOT)
    env = gym.make("PRS3-Track-v0")
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs)
    assert action.shape == (3,) and action.dtype == np.float32 and state is None
    batch, _ = policy.predict(np.stack([obs, obs]))
    assert batch.shape == (2, 3) and np.allclose(batch[0], action)
    if algo != "sac":  # plain RL: volts within the DAC range
        assert np.all(np.abs(batch) <= ROBOT.dac_range)
    result = evaluate(str(record.agent_path), Task("short", "PRS3-Track-v0", SHORT))
    assert np.all(np.isfinite(result.metrics["rms_error_m"]))
    archive = zipfile.ZipFile(record.agent_path)
    assert sorted(archive.namelist()) == ["agent.json", "weights.npz"]  # data only
    meta = json.loads(archive.read("agent.json"))
    assert meta["algo"] == algo and meta["timesteps"] == record.timesteps
    assert meta["network"]["net_arch"] == [16, 16]
    assert [e["timesteps"] for e in meta["evaluations"]] == [128]  # eval_freq 128, 192 steps
    assert (root / "run" / "run.json").exists()
    assert meta["torch_threads"] == 1  # training's default: see agents.training.TORCH_THREADS


@pytest.mark.slow
def test_a_checkpoint_exports_to_an_agent_file_that_acts_as_it(trained, tmp_path):
    """``prs3 agent export CHECKPOINT``: the data-only file acts as the checkpoint does through
    stable-baselines3 (model and VecNormalize loaded here, from this test's own run)."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.export import checkpoint_normalizer, spaces_only
    from prs3_cli.main import main

    _, root = trained["sac"]
    checkpoint = sorted((root / "run" / "checkpoints").glob("sac_*_steps.zip"))[-1]
    out = tmp_path / "exported.zip"
    assert main(["agent", "export", str(checkpoint), "--out", str(out), "--trusted"]) == 0
    policy = agents.load(out)
    assert policy.residual == "paden_panja" and policy.bound == 0.5
    model = sb3.SAC.load(str(checkpoint), device="cpu")
    norm = VecNormalize.load(str(checkpoint_normalizer(checkpoint)),
                             spaces_only(57, 3))
    assert policy.meta["timesteps"] == model.num_timesteps
    env = gym.make("PRS3-Track-v0")
    obs = np.stack([env.reset(seed=s)[0] for s in range(5)] + [env.observation_space.sample()
                                                             for _ in range(20)])
    action, _ = model.predict(norm.normalize_obs(obs).astype(np.float32), deterministic=True)
    assert np.abs(policy.learned_volts(obs) - 0.5 * np.clip(action, -1, 1)).max() < 1e-6


@pytest.mark.slow
def test_a_plain_agent_commands_the_volts_its_normalized_training_env_applied(trained):
    """Plain RL learns the normalised action; its agent file turns the network's action into
    volts by the environment's own map, so the harness and the bridge (volts) run it exactly
    as it was trained."""
    record, _ = trained["ppo"]
    policy = agents.load(record.agent_path)
    assert policy.meta["action_interface"] == "normalized"
    assert policy.meta["action_scale"] == NORMALIZED_SPAN
    # plain RL sees the layout's own scaling: the file's normaliser is the identity
    assert policy.meta["normalize_obs"] is False and policy.normalizer.clip_obs is None
    assert policy.meta["obs_normalizer"]["kind"] == "identity"
    assert np.all(policy.normalizer.mean == 0.0) and np.all(policy.normalizer.var == 1.0)
    assert agents.load(trained["sac"][0].agent_path).meta["normalize_obs"] is True  # residual
    env = gym.make("PRS3-TrackNormalized-v0")
    obs, _ = env.reset(seed=4)
    for _ in range(20):
        volts, _ = policy.predict(obs)
        # the network's action, as stable-baselines3's predict gives it
        action = policy.actor(policy.normalizer(obs)).astype(np.float32)
        obs, _, terminated, _, info = env.step(action)
        assert info["voltage_desired"] == pytest.approx(volts, abs=1e-5)
        if terminated:
            break
    with pytest.raises(ValueError, match="normalized action"):
        agents.train("ppo", timesteps=64, n_envs=1, env_kwargs={"action_scale": "volts"},
                     progress_bar=False)


@pytest.mark.slow
def test_training_resumes_from_a_checkpoint(trained, tmp_path, monkeypatch):
    """Resuming continues the checkpoint's run: training starts from its weights, its
    optimiser's state and its step count, not from a new network of the same seed."""
    import stable_baselines3 as sb3
    import torch

    record, root = trained["ppo"]
    checkpoint = max((root / "run" / "checkpoints").glob("ppo_*_steps.zip"),
                     key=lambda path: int(path.stem.split("_")[1]))
    saved = sb3.PPO.load(str(checkpoint), device="cpu")
    at_start: dict[str, object] = {}
    learn = sb3.PPO.learn

    def learn_from_here(self, *args, **kwargs):
        at_start["steps"] = self.num_timesteps
        at_start["weights"] = {k: v.clone() for k, v in self.policy.state_dict().items()}
        at_start["optimizer"] = {i: {k: v.clone() for k, v in moments.items()} for i, moments
                                 in self.policy.optimizer.state_dict()["state"].items()}
        return learn(self, *args, **kwargs)

    monkeypatch.setattr(sb3.PPO, "learn", learn_from_here)
    again = agents.train("ppo", timesteps=64, seed=1, config=root / "config.toml", n_envs=1,
                         out=tmp_path / "resumed", resume=checkpoint, eval_freq=10_000,
                         checkpoint_freq=10_000, progress_bar=False)
    assert at_start["steps"] == saved.num_timesteps == int(checkpoint.stem.split("_")[1])
    weights = saved.policy.state_dict()
    assert at_start["weights"].keys() == weights.keys()
    for name, value in weights.items():
        assert torch.equal(at_start["weights"][name], value), name
    # the trained network is not the seed's initial one: 192 steps of PPO moved it
    fresh = sb3.PPO("MlpPolicy", saved.get_env() or gym.make("PRS3-TrackNormalized-v0"),
                    seed=1, device="cpu", policy_kwargs={"net_arch": [16, 16]})
    assert not all(torch.equal(fresh.policy.state_dict()[k], v) for k, v in weights.items())
    # Adam's moments came back too (a restart would begin with an empty state)
    moments = saved.policy.optimizer.state_dict()["state"]
    assert moments and all(torch.equal(at_start["optimizer"][i]["exp_avg"], m["exp_avg"])
                           for i, m in moments.items())
    assert again.timesteps == saved.num_timesteps + 64  # continued counting, not restarted


def test_residual_action_adds_a_bounded_correction_to_its_baseline():
    env = agents.ResidualAction(gym.make("PRS3-Track-v0"), "paden_panja", bound=0.3)
    ref = baselines.make("paden_panja", env=env)
    obs, _ = env.reset(seed=0)
    expected, _ = ref.predict(obs)
    _, _, _, _, info = env.step(np.array([1.0, -5.0, 0.0], dtype=np.float32))
    assert info["voltage_baseline"] == pytest.approx(expected, abs=1e-6)
    # +1 -> +0.3 V, -5 is outside [-1, 1] and means -1 -> -0.3 V; then the DAC quantises
    assert info["voltage_applied"] == pytest.approx(expected + [0.3, -0.3, 0.0],
                                                    abs=ROBOT.dac_lsb)
    assert env.action_space.high[0] == 1.0
    with pytest.raises(ValueError, match="bound"):
        agents.ResidualAction(gym.make("PRS3-Track-v0"), "paden_panja", bound=0.0)


def test_corrupt_or_foreign_agent_files_fail_clearly(tmp_path):
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(b"not a zip file")
    with pytest.raises(agents.AgentError, match="not a prs3 agent"):
        agents.load(garbage)
    with pytest.raises(agents.AgentError, match="no agent file"):
        agents.load(tmp_path / "missing.zip")
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as zf:
        zf.writestr("agent.json", json.dumps({"schema": "someone-else/3"}))
        zf.writestr("model.zip", b"")
        zf.writestr("normalization.npz", b"")
    with pytest.raises(agents.AgentError, match="not a prs3 agent|schema"):
        agents.load(other)
    with pytest.raises(ValueError, match="algo"):
        agents.load_config("a2c")


def test_shipped_agent_is_a_residual_on_paden_panja_and_tracks_new_references():
    """The shipped agent, residual SAC on Paden-Panja trained on the robustness protocol's
    training conditions (PRS3-TrackRandomized-v0), on a reference it never saw, on the robot as
    built with the default 5 ms delay: no failure, and well inside Paden-Panja's error (the
    protocol's paired ratio, agent over Paden-Panja, is about 0.25 in tracking; here 0.22 mm
    against 0.84 mm; docs/agents.md).
    A broken agent file (a wrong normaliser, layout or action map) tracks worse than its
    baseline, not better."""
    from experiments.agent_comparison import HELD_OUT_SEEDS
    from prs3_env.envs.track_v0 import random_training_reference

    policy = agents.load()
    meta = policy.meta
    assert meta["algo"] == "sac" and meta["residual"] == "paden_panja"
    assert meta["command"].startswith("prs3 train --algo sac")
    assert meta["env_id"] == "PRS3-TrackRandomized-v0"
    seed = HELD_OUT_SEEDS[0]
    ref = dataclasses.replace(random_training_reference(ROBOT, np.random.default_rng(seed)),
                              duration=4.0)
    task = Task("held_out", "PRS3-Track-v0", ref, seed=seed)
    agent = evaluate(str(PRETRAINED), task, keep_trace=False)
    paden = evaluate("paden_panja", task, keep_trace=False)
    rms_agent = np.sqrt(np.mean(np.square(agent.metrics["rms_error_m"])))
    rms_paden = np.sqrt(np.mean(np.square(paden.metrics["rms_error_m"])))
    assert agent.metrics["failure"] == ""
    assert rms_agent <= 0.6 * rms_paden, f"agent {rms_agent * 1e3:.3f} mm, Paden-Panja " \
                                         f"{rms_paden * 1e3:.3f} mm"


def test_torch_threads_are_checked_by_name():
    from agents.training import set_torch_threads

    with pytest.raises(ValueError, match="torch_threads must be a whole number >= 1"):
        set_torch_threads(0)


def test_training_episodes_report_tracking_failures_and_saturation_to_tensorboard():
    """The task's scalars of every finished training episode, from ``info["metrics"]``, as
    means over the episodes since the last dump (as SB3's ep_rew_mean)."""
    from types import SimpleNamespace

    from stable_baselines3.common.logger import Logger

    from agents.callbacks import EpisodeMetricsCallback, episode_scalars

    env = gym.make("PRS3-TrackNormalized-v0")
    env.reset(seed=0)
    for _ in range(20):
        _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    env.close()
    one = episode_scalars(info)
    rms = info["metrics"]["tracking_rms_m"]
    assert one["rollout/tracking_rms_mm"] == pytest.approx(1e3 * np.sqrt(np.mean(rms ** 2)))
    assert one["rollout/failure_rate"] == 0.0 and one["rollout/saturation_fraction"] == 0.0
    crashed = {"metrics": {"tracking_rms_m": np.full(3, 0.02), "saturation_fraction": 0.5,
                           "steps": 40}, "failure": "slider 0 hit its end stop"}
    callback = EpisodeMetricsCallback()
    callback.model = SimpleNamespace(logger=Logger(folder=None, output_formats=[]))
    callback.locals = {"dones": np.array([True, False, True]),
                       "infos": [info, crashed, crashed]}
    assert callback._on_step()
    values = callback.logger.name_to_value
    assert values["rollout/failure_rate"] == pytest.approx(0.5)       # one of two ended
    assert values["rollout/tracking_rms_mm"] == pytest.approx(
        (one["rollout/tracking_rms_mm"] + 20.0) / 2)
    assert values["rollout/saturation_fraction"] == pytest.approx(0.25)
    assert episode_scalars({"episode": {"r": 1.0}}) == {}     # not the kit's environment


@pytest.mark.slow
def test_prs3_training_writes_the_tasks_scalars_to_tensorboard(tmp_path):
    """agents.train installs the episode-metrics callback: a short PPO run on 1 s episodes
    writes ``rollout/tracking_rms_mm`` (in millimetres: an untrained agent near the gravity
    hold is centimetres off the reference, a = 0 scores 18-19 mm), the failure rate and the
    saturation into its TensorBoard events."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = tmp_path / "config.toml"
    cfg.write_text('algo = "ppo"\n' + TINY["ppo"])
    agents.train("ppo", timesteps=192, seed=1, config=cfg, n_envs=1, out=tmp_path / "run",
                 eval_freq=10_000, eval_episodes=1, checkpoint_freq=10_000, progress_bar=False,
                 env_kwargs={"reference": SHORT})
    (events,) = {p.parent for p in (tmp_path / "run" / "tensorboard").rglob("events.*")}
    acc = EventAccumulator(str(events))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"rollout/tracking_rms_mm", "rollout/failure_rate",
            "rollout/saturation_fraction"} <= tags, sorted(tags)
    rms = [e.value for e in acc.Scalars("rollout/tracking_rms_mm")]
    assert all(1.0 < v < 200.0 for v in rms), rms
    assert all(0.0 <= e.value <= 1.0 for e in acc.Scalars("rollout/failure_rate"))
