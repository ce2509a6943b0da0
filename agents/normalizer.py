"""The observation normaliser an agent was trained behind (stable-baselines3's ``VecNormalize``).

``normalised = clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``, computed in
float64 and handed to the network as float32, exactly as ``VecNormalize`` then ``predict`` do.
``mean`` and ``var`` are in the observation's own (scaled, dimensionless) units. An agent
trained without ``VecNormalize`` has the identity: mean 0, variance 1, ``epsilon`` 0 and no
clipping (``clip_obs`` None).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ObsNormalizer:
    """Running mean ``mean`` and variance ``var`` (obs_dim,), ``clip_obs`` > 0 (None: no
    clipping), ``epsilon`` >= 0 with ``var + epsilon`` > 0."""

    mean: NDArray[np.float64]
    var: NDArray[np.float64]
    clip_obs: float | None
    epsilon: float

    def __post_init__(self) -> None:
        if self.mean.ndim != 1 or self.var.shape != self.mean.shape:
            raise ValueError(f"normaliser mean {self.mean.shape} and variance {self.var.shape} "
                             "must be vectors of one length")
        if not (np.all(np.isfinite(self.mean)) and np.all(np.isfinite(self.var))):
            raise ValueError("normaliser mean and variance must be finite")
        if np.any(self.var < 0.0):
            raise ValueError(f"normaliser variance is negative at index "
                             f"{int(np.argmax(self.var < 0.0))}")
        if self.clip_obs is not None and not (np.isfinite(self.clip_obs) and self.clip_obs > 0.0):
            raise ValueError(f"normaliser clip_obs must be a positive number or None, got "
                             f"{self.clip_obs}")
        if not (np.isfinite(self.epsilon) and self.epsilon >= 0.0):
            raise ValueError(f"normaliser epsilon must be a non-negative number, got "
                             f"{self.epsilon}")
        if np.any(self.var + self.epsilon <= 0.0):
            raise ValueError("normaliser variance plus epsilon must be positive, at index "
                             f"{int(np.argmax(self.var + self.epsilon <= 0.0))}")

    @property
    def size(self) -> int:
        return int(self.mean.size)

    def __call__(self, obs: NDArray) -> NDArray[np.float32]:
        """Normalised observation(s), float32, same shape as ``obs``."""
        std = np.sqrt(self.var + self.epsilon)
        norm = (np.asarray(obs, dtype=np.float64) - self.mean) / std
        if self.clip_obs is not None:
            norm = np.clip(norm, -self.clip_obs, self.clip_obs)
        return norm.astype(np.float32)
