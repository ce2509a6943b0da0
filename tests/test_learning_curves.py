"""The learning-curve benchmark (``python -m experiments.learning_curves``) on a tiny budget:
it trains, evaluates on held-out references and writes a finite curve, a figure and a table.
What the curves reach is the benchmark's business (docs/agents.md), not a test's."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from experiments import learning_curves as lc
from prs3_env.references import HeaveSine
from prs3_env.robot.params import RobotParams

ROBOT = RobotParams.default()


@pytest.mark.slow
def test_a_tiny_benchmark_writes_finite_curves_a_figure_and_a_table(tmp_path):
    short = {"reference": HeaveSine(0.01, 1.0, 1.0, ROBOT.home_pose)}  # 100-step episodes
    specs = [lc.RunSpec("ppo", 0, 2048, 1024, 1, 2, env_kwargs=short),
             lc.RunSpec("sac", 1, 256, 128, 1, 2, env_kwargs=short)]
    runs = lc.run_all(specs)
    paths = lc.save(runs, tmp_path, "test")
    report = json.loads(paths["json"].read_text())
    assert report["env_id"] == "PRS3-TrackNormalized-v0"
    for run, spec in zip(report["runs"], specs, strict=True):
        steps = [c["timesteps"] for c in run["curve"]]
        assert steps == list(range(0, spec.timesteps + 1, spec.eval_every))
        for point in run["curve"] + [run["final"]]:
            assert math.isfinite(point["mean_return"]) and point["mean_return"] <= 0.0
            # an RMS slider error of a real run: above the encoder's resolution, within stroke
            assert ROBOT.encoder_resolution < point["rms_error_m"] < ROBOT.stroke
            assert 0 <= point["failures"] <= point["episodes"]
            assert 1 <= point["mean_length"] <= 100
        assert run["final"]["episodes"] == 2 and run["steps_per_s"] > 0
        assert run["training_episodes"] >= run["training_failures"] >= 0
    assert set(report["summary"]) == {"ppo", "sac"}
    assert isinstance(report["summary"]["ppo"]["goal_met"], bool)
    assert paths["png"].stat().st_size > 10_000
    table = paths["md"].read_text()
    assert "| PPO | 0 | 2048 |" in table and "| SAC | 1 | 256 |" in table


def test_evaluation_measures_the_rms_slider_error_of_the_true_motion():
    """The evaluation's RMS error is that of the true slider positions against the reference:
    a model that always answers 0 (the gravity hold) on a 10 mm heave sine misses it by the
    sine's own RMS at the sliders, 10 mm / sqrt(2)."""
    import gymnasium as gym

    class Hold:
        def predict(self, obs, deterministic=True):
            return np.zeros(3, dtype=np.float32), None

    reference = HeaveSine(0.01, 1.0, 2.0, ROBOT.home_pose)
    env = gym.make(lc.ENV_ID, reference=reference)
    result = lc.evaluate_model(Hold(), env, episodes=1, timesteps=0)
    assert result.failures == 0 and result.mean_length == 200
    assert result.rms_error_m == pytest.approx(0.01 / math.sqrt(2), rel=0.03)
    # the kernel's mean over the sine, 1 - 1/sqrt(5) per step
    assert result.mean_return == pytest.approx(-200 * (1 - 1 / math.sqrt(5)), abs=0.5)
    env.close()
