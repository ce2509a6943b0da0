"""stable-baselines3's ``VecEnv`` over the batched vector environment (training at scale).

:class:`BatchedVecEnv` runs a :class:`~prs3_env.envs.vector.PRS3VectorEnv` in
``SAME_STEP`` autoreset mode (stable-baselines3's own: an ended episode restarts within the
step, its last observation in ``infos[i]["terminal_observation"]``, a time limit's end marked
``infos[i]["TimeLimit.truncated"]``, its failure and metrics in ``infos[i]["failure"]`` and
``infos[i]["metrics"]``) with the training action interfaces applied to the whole
batch at once: the learner's actions in [-1, 1] are the environments' normalised action
(``action_scale="normalized"``: the environment maps them onto volts about the gravity hold,
as :func:`agents.training.action_interface` asks for plain RL), or, for residual RL
(:class:`~agents.wrappers.ResidualAction`'s interface), ``baseline(obs) + bound * a`` volts with
one batched baseline controller. :func:`make_batched_vec_env` builds it from an environment
id.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

import prs3_env  # noqa: F401  (registers the environments)
from agents.policy import residual_volts, to_volts
from agents.wrappers import UNIT_BOX
from prs3_env.envs.vector import PRS3VectorEnv


class BatchedVecEnv(VecEnv):
    """stable-baselines3's ``VecEnv`` over a batched vector environment (see the module).

    Args:
        venv: the vector environment, in ``SAME_STEP`` autoreset mode (volts for residual RL;
            for plain RL normalised actions, or volts that the learner's [-1, 1] spans).
        residual: a baseline controller's name for residual RL, or None.
        bound: the largest residual correction [V] (with ``residual``).
        model: the dynamic model of the baseline (default: the bundled identified one).
    """

    def __init__(self, venv: PRS3VectorEnv, residual: str | None = None, bound: float = 0.5,
                 model: Any = None) -> None:
        if venv.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError("BatchedVecEnv needs the vector environment in SAME_STEP "
                             f"autoreset mode, got {venv.metadata.get('autoreset_mode')}")
        if not (np.isfinite(bound) and bound > 0.0):
            raise ValueError(f"BatchedVecEnv.bound must be positive volts, got {bound}")
        if residual is not None and venv.action_scale != "volts":
            raise ValueError("residual RL adds its correction to volts: the vector environment "
                             f"must take volts, not action_scale={venv.action_scale!r}")
        self.venv = venv
        self.residual = residual
        self.bound = float(bound)
        self.scale = float(venv.params.dac_range)
        self.baseline: Any = None
        if residual is not None:
            import baselines

            self.baseline = baselines.make(residual, params=venv.params,
                                           layout=venv.obs_layout, model=model)
        super().__init__(venv.num_envs, venv.single_observation_space, UNIT_BOX)
        self._actions: NDArray[np.float64] = np.zeros((venv.num_envs, 3))
        self._obs: NDArray[np.float32] = np.zeros((venv.num_envs, venv.obs_layout.size),
                                                  np.float32)

    # --- stable-baselines3's API -----------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        options: dict[str, Any] = {}
        for key in sorted({k for o in self._options for k in o}):
            if any(key not in o for o in self._options):
                raise ValueError(f"reset option {key!r} must be given for every environment")
            options[key] = [o[key] for o in self._options]
        obs, info = self.venv.reset(seed=seeds, options=options or None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [_single(info, i) for i in range(self.num_envs)]
        if self.baseline is not None:
            self.baseline.reset()
        self._obs = obs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 3)

    def step_wait(self) -> VecEnvStepReturn:
        volts = self._volts(self._actions)
        obs, rewards, terminated, truncated, info = self.venv.step(volts)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [
            {"TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
            for i in range(self.num_envs)]
        ended = np.flatnonzero(dones).tolist()
        for i in ended:
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["failure"] = info["final_info"]["failure"][i]
            # the episode's figures (the tracking RMS, the saturation: TensorBoard's
            # rollout/ scalars, agents.callbacks)
            infos[i]["metrics"] = _single(info["final_info"]["metrics"], i)
            self.reset_infos[i] = _single(info, i)
        if self.baseline is not None:
            self._episode_start = dones
        self._obs = obs
        return obs, rewards.astype(np.float32), dones, infos

    def _volts(self, actions: NDArray[np.float64]) -> NDArray[np.float64]:
        """The learner's actions in [-1, 1] as the vector environment's actions."""
        if self.baseline is None:
            if self.venv.action_scale == "normalized":
                return actions  # the environment maps them (and clips them to the box)
            return to_volts(actions, self.scale)
        start = getattr(self, "_episode_start", None)
        self._episode_start = None
        return residual_volts(self.baseline, self._obs, actions, self.bound, start)[0]

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The vector environment's attribute, once per environment asked for (every
        sub-environment is the same environment class: ``unwrapped`` is the vector env)."""
        value = self.venv if attr_name == "unwrapped" else getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        return list(self._get_indices(indices))


def _single(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Environment i's entries of a vector info (those its mask marks; a nested dict such as
    ``metrics`` by its own masks)."""
    return {k: _single(v, i) if isinstance(v, dict) else v[i] for k, v in info.items()
            if not k.startswith("_") and k not in ("final_obs", "final_info")
            and (isinstance(v, dict) or info.get("_" + k, np.ones(len(v), bool))[i])}


def make_batched_vec_env(env_id: str, n_envs: int, seed: int | None = None,
                         residual: str | None = None, bound: float = 0.5,
                         env_kwargs: dict[str, Any] | None = None,
                         threads: int | None = None) -> BatchedVecEnv:
    """``n_envs`` environments ``env_id`` batched for stable-baselines3, seeded ``seed + i``
    at their first reset (see :class:`BatchedVecEnv`); ``env_kwargs`` are the environment's
    (``action_scale`` included)."""
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, threads=threads,
                        **(env_kwargs or {}))
    if not isinstance(venv.unwrapped, PRS3VectorEnv):
        raise ValueError(f"{env_id} has no batched vector environment")
    out = BatchedVecEnv(venv.unwrapped, residual, bound)
    if seed is not None:
        out.seed(seed)
    return out
