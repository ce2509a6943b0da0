"""Policies that misbehave, for the bridge's tests, importable as ``module:callable`` specs by a
policy worker process (``agents.make_policy``)."""

from __future__ import annotations

import baselines
from prs3_env.observation import ObsLayout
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

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls > self.after:
            while True:
                pass
        return self.inner.predict(obs)


def hang_after_50(params: RobotParams, layout: ObsLayout | None = None) -> HangsAfter:
    return HangsAfter(params, 50)


def raise_after_50(params: RobotParams, layout: ObsLayout | None = None):
    policy = HangsAfter(params, 10**9)

    def predict(obs, state=None, episode_start=None, deterministic=True):
        policy.calls += 1
        if policy.calls > 50:
            raise RuntimeError("boom in the worker")
        return policy.inner.predict(obs)

    policy.predict = predict  # type: ignore[method-assign]
    return policy
