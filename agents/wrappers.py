"""Residual RL: the action interface between stable-baselines3 and a classical controller.

:class:`ResidualAction`: ``volts = baseline(obs) + bound * a`` with ``a`` in [-1, 1]^3 (the
wrapped action space; components outside are clipped to it, as stable-baselines3 does for a Box
space: the bound is the definition of the action, not a silent limit). The learned part is a
bounded correction (``bound`` volts at most) of the identified-model law, so "RL on top of
Paden-Panja" is a flag. Plain RL needs no wrapper: the environments' normalised action
(``action_scale="normalized"``, :mod:`prs3_env.action`) is already a box about the gravity hold.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.policy import residual_volts

UNIT_BOX = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


class ResidualAction(gym.Wrapper):
    """``volts = baseline.predict(obs) + bound * clip(a, -1, 1)`` on the wrapped environment.

    Args:
        env: a prs3 environment.
        baseline: a controller name (``baselines.NAMES``) or a policy object.
        bound: the largest correction [V] the learned part may add per slider.
        model: the dynamic model of a named baseline (default: the bundled identified one).
    """

    def __init__(self, env: gym.Env, baseline: Any, bound: float = 0.5,
                 model: Any = None) -> None:
        super().__init__(env)
        if not (np.isfinite(bound) and bound > 0.0):
            raise ValueError(f"ResidualAction.bound must be positive volts, got {bound}")
        if isinstance(baseline, str):
            import baselines

            baseline = baselines.make(baseline, env=env, model=model)
        self.baseline = baseline
        self.bound = float(bound)
        self.action_space = UNIT_BOX
        self._obs: NDArray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.baseline.reset()
        self._obs = obs
        return obs, info

    def step(self, action: NDArray):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        volts, base = residual_volts(self.baseline, self._obs, action, self.bound)
        obs, reward, terminated, truncated, info = self.env.step(volts.astype(np.float32))
        info["voltage_baseline"] = base
        self._obs = obs
        return obs, reward, terminated, truncated, info
