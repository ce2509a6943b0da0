"""Training agents with stable-baselines3 on the prs3 environments (``prs3 train``).

Vectorised environments (by default the batched vector environment,
:class:`agents.vec_env.BatchedVecEnv`: all ``n_envs`` plants in one process, stepped on worker
threads; ``vectorization="subprocess"`` runs one environment per process instead), observation
normalisation for residual RL (``VecNormalize``, saved into the agent file), TensorBoard logs,
periodic checkpoints (model and normaliser), evaluation on held-out references during training
(episodes seeded apart from the training ones, so their random references are new), a progress
bar, and resuming from a checkpoint. Hyperparameters come from ``agents/configs/<algo>.toml``
or a user's file.

A run's folder holds ``run.json`` (what the run is: written at its start, so that any checkpoint
can be exported), ``checkpoints/`` and ``tensorboard/`` in stable-baselines3's own formats
(pickles: for this machine's ``--resume`` only; ``tensorboard/`` also holds the task's
scalars of :mod:`agents.callbacks`: tracking RMS in mm, failure rate and DAC saturation per
training episode), ``eval/``, and at the end ``agent.zip``, the
data-only agent file (:mod:`agents.agent_file`) that is passed on and run, and
``training.json``.
"""

from __future__ import annotations

import json
import os
import sys
import time
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np

import prs3_env  # noqa: F401  (registers the environments, here and in subprocesses)
from agents.export import (
    RUN_FILE,
    checkpoint_normalizer,
    checkpoint_normalizer_path,
    export_model,
)
from agents.network import ALGORITHMS
from agents.wrappers import ResidualAction

if TYPE_CHECKING:
    from stable_baselines3.common.running_mean_std import RunningMeanStd

EVAL_SEED_OFFSET = 1_000_000  # evaluation episodes draw their references from other seeds


def load_config(algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The hyperparameters of an algorithm: ``agents/configs/<algo>.toml`` or ``path``."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    text = (Path(path).read_text() if path is not None
            else resources.files("agents").joinpath("configs", f"{algo}.toml").read_text())
    config = tomllib.loads(text)
    if config.get("algo", algo) != algo:
        raise ValueError(f"config {path} is for {config['algo']!r}, not {algo!r}")
    return config


def action_interface(residual: str | None, env_kwargs: dict | None = None) -> dict[str, str]:
    """The environment arguments of a training run's action: residual RL acts in volts (through
    :class:`~agents.wrappers.ResidualAction`), plain RL on the normalised action about the
    gravity hold (``prs3_env.action``), which keeps its exploration gentle."""
    chosen = (env_kwargs or {}).get("action_scale")
    wanted = "volts" if residual else "normalized"
    if chosen not in (None, wanted):
        raise ValueError(f"action_scale={chosen!r} cannot train here: "
                         + ("residual RL adds its correction to volts" if residual else
                            "plain RL learns the normalized action (give --residual NAME "
                            "to learn a correction of a baseline's volts)"))
    return {"action_scale": wanted}


def make_env(env_id: str, residual: str | None, bound: float, seed: int,
             env_kwargs: dict | None = None):
    """A factory of one training environment (for the vectorised environments)."""
    def build() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        kwargs = {**(env_kwargs or {}), **action_interface(residual, env_kwargs)}
        env = gym.make(env_id, **kwargs)
        if residual:
            env = ResidualAction(env, residual, bound)
        env = Monitor(env)
        env.reset(seed=seed)
        return env

    return build


def evaluations(folder: Path) -> list[dict[str, float]]:
    """The held-out evaluations of a run (``EvalCallback``'s ``evaluations.npz``, plain arrays):
    per evaluation, the step, the mean and spread of the episode return (reward units) and the
    mean episode length [steps]."""
    path = folder / "evaluations.npz"
    if not path.exists():
        return []
    with np.load(path, allow_pickle=False) as z:
        steps, returns, lengths = z["timesteps"], z["results"], z["ep_lengths"]
    return [{"timesteps": int(t), "mean_return": float(np.mean(r)),
             "std_return": float(np.std(r)), "mean_episode_steps": float(np.mean(n))}
            for t, r, n in zip(steps, returns, lengths, strict=True)]


@dataclass(frozen=True)
class TrainingRecord:
    """What a training run produced and how fast."""

    agent_path: Path
    timesteps: int
    wall_time_s: float
    steps_per_s: float


VECTORIZATIONS = ("auto", "batched", "subprocess")
#: torch's intra-op threads while training (``--torch-threads``). One: the networks are small
#: (two layers of 128-256) and torch's OpenMP workers spin while they wait, so on a machine
#: whose cores are busy with the environments (or anything else) two threads made a SAC update
#: 50-65x slower than one (250 ms against 4 ms for four updates of a 128x128 MLP, batch 256, on
#: this 2-core host under load; docs/agents.md).
TORCH_THREADS = 1


def set_torch_threads(threads: int) -> None:
    """Set torch up for training on the CPU: ``threads`` intra-op threads (a ``ValueError``
    unless a whole number >= 1), and subnormal floats flushed to zero.

    Before torch is first imported this also sets ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS``
    (unless already set): torch's OpenMP runtime sizes its pool when it loads, and with a pool
    of two on this 2-core host one worker spun beside every matrix product, as busy as the
    main thread, even after ``torch.set_num_threads(1)``; two such runs side by side trained at
    11 environment steps/s instead of 100-200. Weights, gradients and
    Adam's moments drift into the subnormal range as training goes on, and this CPU computes
    on them many times slower (an update of a 128x128 MLP with subnormal weights: 16 ms, 2.7 ms
    flushed); a value below 1.2e-38 changes no network output that matters."""

    if int(threads) != threads or threads < 1:
        raise ValueError(f"torch_threads must be a whole number >= 1, got {threads!r}")
    if "torch" not in sys.modules:
        for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, str(int(threads)))
    import torch

    torch.set_num_threads(int(threads))
    torch.set_flush_denormal(True)


def resolve_vectorization(env_id: str, vectorization: str) -> str:
    """``"batched"`` or ``"subprocess"`` for ``env_id``: ``"auto"`` is batched where the id has
    a batched vector environment (``prs3_env.VECTOR_ENTRY_POINTS``) and subprocess otherwise
    (the randomized environments: each condition is a MuJoCo model of its own)."""
    from prs3_env import VECTOR_ENTRY_POINTS

    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {VECTORIZATIONS}, got "
                         f"{vectorization!r}")
    if vectorization == "auto":
        return "batched" if env_id in VECTOR_ENTRY_POINTS else "subprocess"
    if vectorization == "batched" and env_id not in VECTOR_ENTRY_POINTS:
        raise ValueError(f"{env_id} has no batched vector environment (ids that have one: "
                         f"{sorted(VECTOR_ENTRY_POINTS)}); use vectorization='subprocess' "
                         "or 'auto'")
    return vectorization


def check_names(algo: str, env_id: str, residual: str | None) -> None:
    """Refuse, before anything is made, an algorithm, environment id (one of the kit's) or
    residual baseline that does not exist: ``ValueError`` naming the argument and its closest
    valid name."""
    import difflib

    import baselines

    def unknown(what: str, name: str, valid: list[str], kind: str) -> ValueError:
        close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
        hint = f"did you mean {close[0]!r}? " if close else ""
        return ValueError(f"{what} {name!r} is not one of {kind}; {hint}choose one of "
                          f"{', '.join(valid)}")

    if algo not in ALGORITHMS:
        raise unknown("algo", algo, sorted(ALGORITHMS), "the algorithms")
    kit = sorted(i for i, spec in gym.registry.items()
                 if str(spec.entry_point).startswith("prs3_env"))
    if env_id not in kit:             # the agents train on the kit's environments only
        raise unknown("env_id", env_id, kit, "the kit's environments")
    if residual is not None and residual not in baselines.NAMES:
        raise unknown("residual", residual, list(baselines.NAMES), "the baselines")


def train(algo: str, env_id: str = "PRS3-Track-v0", timesteps: int = 100_000, seed: int = 0,
          config: str | Path | None = None, residual: str | None = None, bound: float = 0.5,
          n_envs: int = 2, out: str | Path = "runs/agent", resume: str | Path | None = None,
          eval_freq: int = 20_000, eval_episodes: int = 2, checkpoint_freq: int = 50_000,
          progress_bar: bool = True, env_kwargs: dict | None = None,
          command: str | None = None, normalize_obs: bool | None = None,
          vectorization: str = "auto", torch_threads: int = TORCH_THREADS) -> TrainingRecord:
    """Train an agent and write ``out/agent.zip`` (a data-only agent file).

    ``residual``: a baseline's name for residual RL (action = baseline + ``bound`` volts x a);
    otherwise the agent learns the normalised action, ``volts = gravity hold + action_span x a``
    (``action_scale="normalized"``, :mod:`prs3_env.action`). ``resume``: a checkpoint ``.zip``
    written by an earlier run (its ``*_vecnormalize_*_steps.pkl`` beside it); it is unpickled,
    so resume only from your own runs. ``normalize_obs``: stable-baselines3's running
    observation normalisation (``VecNormalize``); default: on for residual RL (the shipped
    agent's recipe), off for plain RL, whose observation the layout already scales (PPO with it
    reached 18 mm in 30,000 steps, without it 0.84 mm). ``vectorization``: ``"batched"`` (the
    batched vector environment, one process), ``"subprocess"`` (one environment per process
    for ``n_envs > 1``) or ``"auto"`` (:func:`resolve_vectorization`). ``torch_threads``:
    torch's threads for the network updates (:func:`set_torch_threads`).
    """
    check_names(algo, env_id, residual)
    vectorization = resolve_vectorization(env_id, vectorization)
    set_torch_threads(torch_threads)
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import (
        DummyVecEnv,
        SubprocVecEnv,
        VecEnv,
        VecMonitor,
        VecNormalize,
    )

    action_interface(residual, env_kwargs)  # raises before anything is made
    normalize = bool(residual) if normalize_obs is None else bool(normalize_obs)
    cfg = load_config(algo, config)
    hyper = dict(cfg.get("hyperparameters", {}))
    policy_kwargs = dict(cfg.get("policy", {}))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    raw_venv: VecEnv
    if vectorization == "batched":
        from agents.vec_env import make_batched_vec_env

        kwargs = {**(env_kwargs or {}), **action_interface(residual, env_kwargs)}
        raw_venv = VecMonitor(make_batched_vec_env(env_id, n_envs, seed, residual, bound,
                                                   kwargs))
        raw_eval_env: VecEnv = VecMonitor(make_batched_vec_env(
            env_id, 1, seed + EVAL_SEED_OFFSET, residual, bound, kwargs, threads=1))
    else:
        fns = [make_env(env_id, residual, bound, seed + i, env_kwargs) for i in range(n_envs)]
        raw_venv = SubprocVecEnv(fns) if n_envs > 1 else DummyVecEnv(fns)
        raw_eval_env = DummyVecEnv([make_env(env_id, residual, bound, seed + EVAL_SEED_OFFSET,
                                             env_kwargs)])
    classes: dict[str, type[sb3.SAC] | type[sb3.TD3] | type[sb3.PPO]] = {
        "sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}
    cls = classes[algo]
    venv: VecNormalize
    if resume is not None:
        resume = Path(resume)
        venv = VecNormalize.load(str(checkpoint_normalizer(resume)), raw_venv)
        model = cls.load(str(resume), env=venv, device="cpu",
                         tensorboard_log=str(out / "tensorboard"))
    else:
        venv = VecNormalize(raw_venv, norm_obs=normalize, norm_reward=False, clip_obs=10.0)
        if algo == "td3":
            std = float(hyper.pop("action_noise_std", 0.1))
            hyper["action_noise"] = NormalActionNoise(np.zeros(3), std * np.ones(3))
        model = cls("MlpPolicy", venv, seed=seed, device="cpu", verbose=0,
                    tensorboard_log=str(out / "tensorboard"), policy_kwargs=policy_kwargs,
                    **hyper)
    eval_env = VecNormalize(raw_eval_env, training=False, norm_obs=venv.norm_obs,
                            norm_reward=False, clip_obs=10.0)
    from agents.callbacks import EpisodeMetricsCallback

    callbacks = [
        EpisodeMetricsCallback(),
        CheckpointCallback(save_freq=max(checkpoint_freq // n_envs, 1),
                           save_path=str(out / "checkpoints"), name_prefix=algo,
                           save_vecnormalize=True),
        EvalCallback(eval_env, n_eval_episodes=eval_episodes,
                     eval_freq=max(eval_freq // n_envs, 1), log_path=str(out / "eval"),
                     best_model_save_path=None, deterministic=True, verbose=0),
    ]
    unwrapped = venv.get_attr("unwrapped")[0]
    params = unwrapped.params
    run = {
        "name": f"{algo}{'+' + residual if residual else ''}", "algo": algo, "env_id": env_id,
        "residual": residual, "action_interface": "residual" if residual else "normalized",
        "action_scale": bound if residual else unwrapped.normalized_action.span,
        "robot": params.to_toml_string(), "robot_hash": params.file_hash(),
        "obs_layout": unwrapped.obs_layout.to_dict(),
        "config": cfg, "seed": seed, "n_envs": n_envs, "vectorization": vectorization,
        "command": command, "normalize_obs": bool(venv.norm_obs),
        "torch_threads": int(torch_threads),
    }
    (out / RUN_FILE).write_text(json.dumps(run, indent=1, allow_nan=False) + "\n")
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=callbacks, progress_bar=progress_bar,
                reset_num_timesteps=resume is None)
    wall = time.perf_counter() - start
    # the final model as a checkpoint too (the callback's last one precedes the last update):
    # what --resume continues from and what the exported agent file is, exactly
    final = out / "checkpoints" / f"{algo}_{int(model.num_timesteps)}_steps.zip"
    model.save(str(final))
    venv.save(str(checkpoint_normalizer_path(final)))
    meta = {**run, "timesteps": int(model.num_timesteps), "wall_time_s": wall,
            "steps_per_s": timesteps / wall, "evaluations": evaluations(out / "eval")}
    if venv.norm_obs:
        # one RunningMeanStd for the Box observations; stable-baselines3 declares obs_rms by
        # its first assignment, the dict of a Dict observation space
        rms = cast("RunningMeanStd", venv.obs_rms)
        path = export_model(model, out / "agent.zip", meta, rms.mean, rms.var, venv.clip_obs,
                            venv.epsilon)
    else:  # the network saw the observation itself: the identity normaliser, no clipping
        size = unwrapped.obs_layout.size
        path = export_model(model, out / "agent.zip", meta, np.zeros(size), np.ones(size),
                            None, 0.0)
    (out / "training.json").write_text(json.dumps(
        {k: v for k, v in meta.items() if k != "robot"}, indent=1, default=str) + "\n")
    venv.close()
    eval_env.close()
    return TrainingRecord(path, int(model.num_timesteps), wall, timesteps / wall)
