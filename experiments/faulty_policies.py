"""Policies that misbehave on purpose, to prove the bridge's stops: importable by a policy
worker process as ``module:callable`` specs (``agents.make_policy``) without loading the
simulator."""

from __future__ import annotations

from typing import Any

import baselines
from prs3_env.robot.params import RobotParams


class HangsAfter:
    """The Paden-Panja controller that, after ``after`` calls, never returns: a pure-Python
    busy loop, which holds the interpreter lock of its process."""

    def __init__(self, params: RobotParams, after: int) -> None:
        self.inner = baselines.make("paden_panja", params=params)
        self.obs_layout = self.inner.obs_layout
        self.after, self.calls = after, 0

    def reset(self) -> None:
        self.inner.reset()
        self.calls = 0

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> Any:
        """Paden-Panja's volts [V] for ``obs``, until the call after ``after``: that one never
        returns."""
        self.calls += 1
        while self.calls > self.after:
            pass
        return self.inner.predict(obs)
