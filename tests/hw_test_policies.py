"""Policies that misbehave, for the bridge's tests, importable as ``module:callable`` specs by a
policy worker process (``agents.make_policy``)."""

from __future__ import annotations

from experiments.faulty_policies import HangsAfter
from prs3_env.observation import ObsLayout
from prs3_env.robot.params import RobotParams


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
