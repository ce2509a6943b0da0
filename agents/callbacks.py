"""What a training run reports to TensorBoard beyond stable-baselines3's own scalars: per
finished training episode, the task's figures from the environment's ``info["metrics"]``.

``rollout/tracking_rms_mm``: the true sliders' RMS error against the reference over the
episode [mm] (pooled over the three sliders); ``rollout/failure_rate``: the share of episodes
that ended by a failure (a crash, a torn chain, a divergence: ``info["failure"]``);
``rollout/saturation_fraction``: the share of the episode's steps with a DAC-saturated
command. Each is the mean over the episodes finished since the last dump, as SB3's own
``rollout/ep_rew_mean``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback


def episode_scalars(info: Mapping[str, Any]) -> dict[str, float]:
    """The scalars of one finished episode from its last ``info`` (empty when the info has no
    ``metrics``: an environment that is not the kit's)."""
    metrics = info.get("metrics")
    if metrics is None:
        return {}
    rms = [float(x) for x in metrics["tracking_rms_m"]]
    return {"rollout/tracking_rms_mm": 1e3 * math.sqrt(sum(x * x for x in rms) / len(rms)),
            "rollout/failure_rate": 1.0 if info.get("failure") else 0.0,
            "rollout/saturation_fraction": float(metrics["saturation_fraction"])}


class EpisodeMetricsCallback(BaseCallback):
    """Records :func:`episode_scalars` of every training episode that ends."""

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done:
                for key, value in episode_scalars(info).items():
                    self.logger.record_mean(key, value)
        return True


__all__ = ["EpisodeMetricsCallback", "episode_scalars"]
