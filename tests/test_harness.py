"""The evaluation harness: metrics as defined, reproducible, the same in parallel."""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest

from experiments.harness import Task, Trace, evaluate, metrics, run_comparison
from experiments.outputs import write_outputs
from experiments.results_schema import EPISODES, validate
from experiments.standard import point_to_point_reference, standard_tasks, tracking_reference
from prs3_env.references import PointToPoint
from prs3_env.robot.params import RobotParams

ROBOT = RobotParams.default()


def test_metrics_follow_their_definitions():
    t = np.arange(0, 3.01, 0.01)
    q_ref = np.full((len(t), 3), 0.2)
    q = q_ref + np.array([0.001, -0.002, 0.0])
    q[t < 1.5] += 0.01  # 10 mm off until 1.5 s, then within 1 mm
    pose = np.zeros((len(t), 3))
    volts = np.zeros((len(t), 3))
    volts[:30, 0] = ROBOT.dac_range  # saturated for 30 samples
    ref = PointToPoint([(0.48, 0.0, 0.0), (0.5, 0.0, 0.0)], hold=(0.5, 2.51), transition=0.0)
    m = metrics(Trace(t, q, q_ref, pose, pose, volts, q), Task("x", "PRS3-Track-v0", ref), "",
                ROBOT)
    e = q - q_ref
    assert m["mean_error_m"] == pytest.approx(e.mean(axis=0).tolist())
    assert m["rms_error_m"] == pytest.approx(np.sqrt(np.mean(e**2, axis=0)).tolist())
    assert m["max_error_m"] == pytest.approx(0.011)
    assert m["saturation_fraction"] == pytest.approx(30 / len(t))
    # the second set point is commanded at 0.5 s; the error leaves the 1 mm band at 1.5 s...
    # but slider 1 stays 2 mm off, so it never settles
    assert m["settling_time_s"] == [float("inf")]
    assert m["steady_state_error_m"] == pytest.approx([0.002])


@pytest.mark.slow
def test_episodes_are_reproducible_and_parallel_runs_agree(tmp_path):
    short = dataclasses.replace(tracking_reference(ROBOT), duration=2.0)
    tasks = [Task("track", "PRS3-Track-v0", short, seed=3),
        Task("p2p", "PRS3-PointToPoint-v0", point_to_point_reference(ROBOT), seed=3)]
    a = evaluate("paden_panja", tasks[0])
    b = evaluate("paden_panja", tasks[0])
    assert a.metrics == b.metrics
    assert np.array_equal(a.trace.q, b.trace.q)
    serial = run_comparison(["pid", "paden_panja"], tasks, workers=1, progress=False)
    parallel = run_comparison(["pid", "paden_panja"], tasks, workers=2, progress=False)
    assert [r.metrics for r in serial] == [r.metrics for r in parallel]
    assert [(r.policy, r.task) for r in serial] == [
        ("pid", "track"), ("pid", "p2p"), ("paden_panja", "track"), ("paden_panja", "p2p")]
    # the tracking law follows a moving reference far better than the point-to-point one
    rms = {(r.policy, r.task): max(r.metrics["rms_error_m"]) for r in serial}
    assert rms[("paden_panja", "track")] < 0.3 * rms[("pid", "track")]
    paths = write_outputs(serial, tmp_path, tasks)
    with paths["csv"].open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and float(rows[0]["rms_e0_m"]) == pytest.approx(
        serial[0].metrics["rms_error_m"][0])
    doc = json.loads(paths["json"].read_text())
    assert validate(doc) == EPISODES and len(doc["episodes"]) == 4
    # SI in the keys: the heave the table prints in millimetres is stored in metres
    assert doc["episodes"][0]["metrics"]["heave_rms_m"] == serial[0].metrics["heave_rms_m"]
    assert f"| {1e3 * serial[0].metrics['heave_rms_m']:.3f} |" in paths["markdown"].read_text()
    assert "| paden_panja |" in paths["markdown"].read_text()
    assert paths["track"].stat().st_size > 10_000


def test_standard_tasks_fit_the_workspace():
    tasks = standard_tasks(ROBOT)
    assert [t.name for t in tasks] == ["tracking", "point_to_point"]
    assert tasks[0].reference.duration == 10.0 and tasks[1].reference.duration == 9.0


@pytest.mark.slow
def test_ray_executor_on_a_local_ray_instance_gives_the_same_results():
    ray = pytest.importorskip("ray")
    short = dataclasses.replace(tracking_reference(ROBOT), duration=1.5)
    tasks = [Task("track", "PRS3-Track-v0", short, seed=1)]
    local = run_comparison(["pid", "paden_panja"], tasks, workers=1, progress=False)
    try:
        remote = run_comparison(["pid", "paden_panja"], tasks, workers=2, progress=False,
                                executor="ray")
    finally:
        ray.shutdown()
    assert [r.metrics for r in remote] == [r.metrics for r in local]
    with pytest.raises(ValueError, match="executor"):
        run_comparison(["pid"], tasks, executor="dask")


def test_many_episodes_in_one_process_are_the_episodes_one_by_one():
    """evaluate_many steps the episodes of a policy together on the batched vector environment
    (different references, seeds, perturbations, computation delays and sensor noise, episodes
    of different lengths): each result is evaluate's, to the last bit of every metric."""
    from experiments.harness import evaluate_many
    from prs3_env.sim.plant import PlantPerturbation

    track = dataclasses.replace(tracking_reference(ROBOT), duration=1.5)
    tasks = [Task(f"t{i}", "PRS3-Track-v0", track, seed=i,
                  perturbation=PlantPerturbation(1.0 + 0.1 * i),
                  env_kwargs={"compute_delay": (0.005, 0.004, 0.0)[i % 3],
                              "sensor_noise": 0.5 * (i % 2)}) for i in range(4)]
    tasks.append(Task("p2p", "PRS3-PointToPoint-v0", point_to_point_reference(ROBOT), seed=3))
    together = evaluate_many("paden_panja", tasks)
    for task, result in zip(tasks, together, strict=True):
        alone = evaluate("paden_panja", task)
        assert result.metrics == alone.metrics, task.name
        assert np.array_equal(result.trace.volts, alone.trace.volts)
    assert len(together[-1].trace.t) > len(together[0].trace.t)  # lengths differ


def test_many_episodes_of_a_normalized_task_id_run_their_policy_in_volts():
    from experiments.harness import evaluate_many

    track = dataclasses.replace(tracking_reference(ROBOT), duration=1.0)
    tasks = [Task("n", "PRS3-TrackNormalized-v0", track, seed=2)]
    assert evaluate_many("pd_g", tasks)[0].metrics == evaluate("pd_g", tasks[0]).metrics


@pytest.mark.slow
def test_the_shipped_agent_of_layout_schema_1_runs_on_its_own_legacy_observation():
    """The shipped agent stores a schema-1 layout (every field linear, the errors at 1 cm):
    the harness builds that observation (``obs_scaling="legacy"``) and the agent tracks as it
    did when trained, a quarter millimetre RMS on 2 s of the Fig. 7-like motion (4 s measured
    0.24, 0.20, 0.22 mm before and after the unit-scale layout)."""
    import agents
    from experiments.harness import evaluate_many

    path = "agents/pretrained/track_residual_sac.zip"
    policy = agents.load(path)
    assert policy.obs_layout.scaling == "legacy"
    assert policy.obs_layout.field("q_error").compression == "linear"
    track = dataclasses.replace(tracking_reference(ROBOT), duration=2.0)
    result = evaluate_many(path, [Task("agent", "PRS3-Track-v0", track, seed=0)])[0]
    assert not result.metrics["failure"]
    assert max(result.metrics["rms_error_m"]) < 0.5e-3
