"""The learning-curve benchmark (``python -m experiments.learning_curves``): its statistics
against hand computations (the interquartile mean, its two-level bootstrap interval, the steps
to reach 1 mm, the goal's verdict), its page re-rendered from its JSON, its evaluation's RMS
error against a known motion, and the real script on a tiny budget. What the curves reach is
the benchmark's business (docs/agents.md), not a test's."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from experiments import learning_curves as lc
from experiments.harness import EpisodeResult
from experiments.results_schema import LEARNING_CURVES, SchemaError, validate
from prs3_env.references import HeaveSine
from prs3_env.robot.params import RobotParams

ROBOT = RobotParams.default()
COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "results" / "learning_curves.json"


def test_the_iqm_is_the_mean_of_the_middle_half():
    # 8 values: a quarter (2) cut from each end, the mean of 3, 4, 5, 6
    assert lc.iqm(np.array([8.0, 1, 7, 2, 6, 3, 5, 4])) == pytest.approx(4.5, abs=1e-12)
    # a failure (infinite) among the cut quarter leaves it finite; in the middle half, not
    assert lc.iqm(np.array([1.0, 2, 3, 4, 5, 6, 7, math.inf])) == pytest.approx(4.5)
    assert lc.iqm(np.array([1.0, 2, math.inf, math.inf, math.inf, math.inf])) == math.inf


def test_the_interval_resamples_the_runs_and_each_runs_episodes():
    # runs whose episodes are all equal: only drawing the runs with replacement spreads the
    # IQM: both runs 1 mm (p = 1/4), both 9 mm (1/4), one of each: the middle half 1, 1, 9, 9
    low, high = lc.iqm_interval([[1e-3] * 4, [9e-3] * 4], seed=0)
    assert (low, high) == (pytest.approx(1e-3), pytest.approx(9e-3))
    # one run: only drawing its episodes spreads it, around its IQM and inside its range
    one = [[1.0, 2, 3, 4, 5, 6, 7, 8]]
    low, high = lc.iqm_interval(one, seed=0)
    assert 1.0 < low < 4.0 < 4.5 < 5.0 < high < 8.0
    assert lc.iqm_interval([[2.0] * 5] * 3, seed=0) == (2.0, 2.0)
    # failures (infinite) stay infinite, not NaN
    assert lc.iqm_interval([[math.inf] * 4] * 2, seed=0) == (math.inf, math.inf)
    with pytest.raises(ValueError, match="same number of episodes"):
        lc.iqm_interval([[1.0, 2.0], [1.0]], seed=0)


def _episodes(rms_mm, failures=(), length=1000):
    return [{"seed": lc.EVAL_SEED_BASE + i, "rms_error_m": 1e-3 * r, "episode_return": -r,
             "length": length, "failure": "end_stop: slider 0" if i in failures else ""}
            for i, r in enumerate(rms_mm)]


def test_the_steps_to_reach_1_mm_are_the_first_evaluation_under_it_with_no_failure():
    curve = [{"timesteps": 0, "rms_error_m": 20e-3, "failures": 0},
             {"timesteps": 10_000, "rms_error_m": 0.9e-3, "failures": 1},  # a failure
             {"timesteps": 20_000, "rms_error_m": 1.0e-3, "failures": 0},  # not under
             {"timesteps": 30_000, "rms_error_m": 0.8e-3, "failures": 0},
             {"timesteps": 40_000, "rms_error_m": 1.5e-3, "failures": 0}]
    assert lc.steps_to_goal(curve) == 30_000
    assert lc.steps_to_goal(curve[:3]) is None
    # an evaluation's RMS is over every step of its episodes: 1 and 2 mm over 100 and 300
    figures = lc.evaluation_figures({"timesteps": 5, "episodes": (
        _episodes([1.0], length=100) + _episodes([2.0], length=300))})
    assert figures["rms_error_m"] == pytest.approx(1e-3 * math.sqrt((100 + 4 * 300) / 400))


def _run(task, algo, seed, finals_mm, failures=(), curve_mm=(20.0, 5.0, 0.5)):
    return {"spec": {"task": task, "algo": algo, "seed": seed, "timesteps": 20_000,
                     "eval_every": 10_000, "eval_episodes": 2, "final_episodes": len(finals_mm),
                     "episode_steps": None},
            "env_id": lc.TASKS[task].normalized, "trained_steps": 20_480,
            "curve": [{"timesteps": 10_000 * k, "wall_time_s": 1.0,
                       "episodes": _episodes([r, r])} for k, r in enumerate(curve_mm)],
            "final": {"timesteps": 20_480, "wall_time_s": 2.0,
                      "episodes": _episodes(finals_mm, failures)},
            "training_episodes": 30, "training_failures": 4,
            "training_failure_kinds": {"end_stop": 4},
            "wall_time_s": 60.0 + seed, "eval_time_s": 3.0, "steps_per_s": 350.0}


def _reference(task, policy, rms_mm):
    return {"spec": {"task": task, "policy": policy, "episodes": len(rms_mm),
                     "episode_steps": None},
            "env_id": lc.ReferenceSpec(task, policy, len(rms_mm)).env_id,
            "final": {"timesteps": 0, "wall_time_s": 1.0, "episodes": _episodes(rms_mm)}}


def synthetic_document():
    """Two algorithms on tracking (PPO: 2 of 3 seeds reach the goal; SAC: 1 of 3), PPO on
    point to point, and the reference lines."""
    results = [_run("tracking", "ppo", 0, [0.3, 0.4, 0.5, 0.6]),
               _run("tracking", "ppo", 1, [0.2, 0.3, 0.4, 0.5]),
               _run("tracking", "ppo", 2, [0.5, 0.6, 0.8, 1.4]),   # 0.896 mm pooled: reaches
               _run("tracking", "sac", 0, [0.5, 0.5, 0.5, 0.5], failures=(3,)),
               _run("tracking", "sac", 1, [30.0, 40.0, 50.0, 60.0], curve_mm=(20.0, 30.0)),
               _run("tracking", "sac", 2, [0.4, 0.4, 0.4, 0.4]),
               _run("point_to_point", "ppo", 0, [2.0, 2.0, 2.0, 2.0]),
               _reference("tracking", lc.ZERO_ACTION, [18.0, 19.0, 17.0, 20.0]),
               _reference("tracking", lc.PADEN_PANJA, [0.7, 0.8, 0.75, 0.9]),
               _reference("point_to_point", lc.ZERO_ACTION, [5.0, 6.0, 5.0, 6.0]),
               _reference("point_to_point", lc.PADEN_PANJA, [3.0, 3.0, 3.0, 3.0])]
    settings = {"tasks": list(lc.TASKS), "algos": None, "seeds": [0, 1, 2], "eval_every": 10_000,
                "eval_episodes": 2, "final_episodes": 4, "episode_steps": None, "workers": 2,
                "ppo_steps": 20_000, "sac_steps": 20_000, "td3_steps": 20_000}
    return lc.document(results, list(lc.TASKS), "python -m experiments.learning_curves (test)",
                       settings, 600.0)


def test_the_summary_pools_seeds_and_episodes_and_counts_the_seeds_reaching_the_goal():
    summary = synthetic_document()["summary"]
    ppo = summary["tracking"]["algorithms"]["ppo"]
    pooled = [0.3, 0.4, 0.5, 0.6, 0.2, 0.3, 0.4, 0.5, 0.5, 0.6, 0.8, 1.4]
    # 12 episodes, 3 cut from each end: the mean of the middle six, by hand
    middle = sorted(pooled)[3:9]
    assert ppo["iqm_rms_m"] == pytest.approx(1e-3 * sum(middle) / 6)
    assert ppo["iqm_interval_m"]["low"] <= ppo["iqm_rms_m"] <= ppo["iqm_interval_m"]["high"]
    assert ppo["median_rms_m"] == pytest.approx(1e-3 * np.median(pooled))
    assert (ppo["n_runs"], ppo["n_episodes"], ppo["failures"]) == (3, 12, 0)
    assert ppo["seeds_reaching_goal"] == 3 and ppo["goal_met"]
    assert ppo["steps_to_goal"] == [20_000, 20_000, 20_000]
    sac = summary["tracking"]["algorithms"]["sac"]
    # seed 0 failed once, seed 1 is far off: 1 of 3 seeds, the goal not met
    assert sac["seeds_reaching_goal"] == 1 and not sac["goal_met"] and sac["failures"] == 1
    assert sac["steps_to_goal"] == [20_000, None, 20_000]
    # the curve's band: over the seeds at the evaluations all of them have
    assert sac["curve"]["timesteps"] == [0, 10_000]
    assert sac["curve"]["max_m"] == pytest.approx([20e-3, 30e-3])
    lines = summary["tracking"]["references"]
    assert lines[lc.PADEN_PANJA]["env_id"] == "PRS3-Track-v0"
    assert lines[lc.ZERO_ACTION]["env_id"] == "PRS3-TrackNormalized-v0"
    assert lines[lc.ZERO_ACTION]["n_episodes"] == 4
    assert set(summary["point_to_point"]["algorithms"]) == {"ppo"}


def check_page(doc: dict, md: str) -> None:
    """The document's summary and page are recomputed from its runs and reference lines."""
    assert json.loads(json.dumps(lc.summarize(doc))) == doc["summary"]
    assert lc.markdown(doc) == md


def test_fewer_than_three_seeds_are_not_judged():
    """One seed that reaches the goal is not "2 of 3": the page says the goal is not judged."""
    whole = synthetic_document()
    one = [r for r in whole["runs"] if r["spec"]["task"] == "tracking"
           and r["spec"]["algo"] == "ppo"][:1]
    doc = lc.document(one + whole["references"], list(lc.TASKS), "one seed", whole["settings"],
                      60.0)
    ppo = doc["summary"]["tracking"]["algorithms"]["ppo"]
    assert ppo["seeds_reaching_goal"] == 1 and ppo["goal_met"] is None
    assert "| 1 / 1 | not judged (1 of 3 seeds run) |" in lc.markdown(doc)


def test_the_page_is_rendered_from_the_json_alone(tmp_path):
    paths = lc.save(synthetic_document(), tmp_path)
    doc = json.loads(paths["json"].read_text())
    md = paths["md"].read_text()
    check_page(doc, md)
    assert validate(doc) == LEARNING_CURVES
    assert "| PPO | 2 | 20480 | 0.896 | 0 / 4 | 20000 |" in md
    assert "| SAC | 20000 | 3 x 4 |" in md and "| 1 / 3 | no |" in md
    assert "| Paden-Panja (`PRS3-Track-v0`) | - | 1 x 4 |" in md
    assert paths["png"].stat().st_size > 20_000
    if COMMITTED.exists():
        check_page(json.loads(COMMITTED.read_text()), COMMITTED.with_suffix(".md").read_text())


def test_the_evaluation_measures_the_rms_slider_error_of_the_true_motion():
    """Holding still (a = 0, the gravity hold) on a 10 mm heave sine misses it by the sine's
    own RMS at the sliders, 10 mm / sqrt(2), whatever the reward."""
    import gymnasium as gym

    reference = HeaveSine(0.01, 1.0, 2.0, ROBOT.home_pose)
    env = gym.make(lc.TASKS["tracking"].normalized, reference=reference)
    [episode] = lc.evaluate(lc.HoldStill(), env, episodes=1, name="hold still")
    # the harness's record and metrics, over the 200 steps (2 s at 10 ms), not the reset
    assert isinstance(episode, EpisodeResult) and episode.policy == "hold still"
    assert episode.metrics["failure"] == "" and episode.metrics["length_steps"] == 200
    assert episode.seed == lc.EVAL_SEED_BASE
    pooled = episode.metrics["rms_error_pooled_m"]
    assert pooled == pytest.approx(0.01 / math.sqrt(2), rel=0.03)
    assert pooled == pytest.approx(math.sqrt(np.mean(np.square(
        episode.metrics["true_rms_error_m"]))), rel=1e-12)
    # a pure heave: every slider misses by the same, and the platform's heave by the sine's
    assert np.ptp(episode.metrics["true_rms_error_m"]) < 2e-4
    assert episode.metrics["heave_rms_m"] == pytest.approx(0.010 / math.sqrt(2), rel=0.03)
    # the benchmark's document of it: the pooled figure, the return, length and failure
    doc = lc.episode_document(episode)
    assert doc == {"seed": lc.EVAL_SEED_BASE, "rms_error_m": pooled,
                   "episode_return": episode.metrics["return"], "length": 200, "failure": ""}
    env.close()


def test_the_committed_reference_line_is_measured_again_to_the_bit():
    """:func:`merge` compares reference lines exactly: holding still on the first held-out
    reference gives the committed document's figures bit for bit (runs of a later version
    merge with the committed ones)."""
    import gymnasium as gym

    committed = json.loads(COMMITTED.read_text())
    line = next(r for r in committed["references"]
                if r["spec"]["task"] == "tracking" and r["spec"]["policy"] == lc.ZERO_ACTION)
    env = gym.make(line["env_id"])
    [episode] = lc.evaluate(lc.HoldStill(), env, episodes=1, name=lc.ZERO_ACTION)
    env.close()
    assert lc.episode_document(episode) == line["final"]["episodes"][0]


def test_td3_noise_is_td3_with_the_published_exploration_and_td3_has_none():
    import gymnasium as gym

    env = gym.make(lc.TASKS["tracking"].normalized)
    plain, noisy = (lc.make_model(a, env, seed=0) for a in ("td3", "td3_noise"))
    env.close()
    assert type(plain).__name__ == type(noisy).__name__ == "TD3"
    assert plain.action_noise is None   # stable-baselines3's default: no exploration at all
    assert np.array_equal(noisy.action_noise._mu, np.zeros(3))
    assert np.array_equal(noisy.action_noise._sigma, np.full(3, 0.1))  # normalised units
    assert lc.ALGORITHMS["td3_noise"].label == "TD3 + N(0, 0.1) exploration"
    # everything else is the class's default
    assert (noisy.learning_rate, noisy.batch_size, noisy.learning_starts) == \
        (plain.learning_rate, plain.batch_size, plain.learning_starts)
    # the RL Zoo's: the same noise after 10,000 random steps instead of the class's 100
    env = gym.make(lc.TASKS["tracking"].normalized)
    zoo = lc.make_model("td3_zoo", env, seed=0)
    env.close()
    assert plain.learning_starts == 100 and zoo.learning_starts == 10_000
    assert np.array_equal(zoo.action_noise._sigma, np.full(3, 0.1))
    assert (zoo.learning_rate, zoo.batch_size, zoo.gamma, zoo.policy_delay) == \
        (plain.learning_rate, plain.batch_size, plain.gamma, plain.policy_delay)


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted({a.sb3_class.lower() for a in lc.ALGORITHMS.values()}))
def test_the_evaluation_acts_as_the_models_own_deterministic_predict(algo):
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch

    env = gym.make(lc.TASKS["tracking"].normalized)
    model = getattr(sb3, algo.upper())("MlpPolicy", env, seed=3, device="cpu",
                                       buffer_size=1000) if algo != "ppo" else \
        sb3.PPO("MlpPolicy", env, seed=3, device="cpu")
    if algo == "ppo":  # PPO's mean action past the box, so that predict's clipping acts
        with torch.no_grad():
            model.policy.action_net.weight.mul_(300.0)
    actor = lc.DeterministicActor(model)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=lc.EVAL_SEED_BASE)
    for scale in (0.0, 1.0, 30.0):
        x = (obs + scale * rng.normal(size=obs.shape)).astype(np.float32)
        action = actor.predict(x)[0]
        np.testing.assert_array_equal(action, model.predict(x, deterministic=True)[0])
        assert np.all(np.abs(action) <= 1.0)
    if algo == "ppo":
        assert np.abs(action).max() == 1.0  # clipped
    actor.close()
    env.close()


def test_the_volts_and_normalised_ids_draw_the_same_held_out_references():
    import gymnasium as gym

    for ids in lc.TASKS.values():
        envs = [gym.make(ids.normalized), gym.make(ids.volts)]
        for seed in (lc.EVAL_SEED_BASE, lc.EVAL_SEED_BASE + 1):
            refs = []
            for env in envs:
                _, info = env.reset(seed=seed)
                trace = [info["q_ref"]]
                for _ in range(30):
                    trace.append(env.step(np.zeros(3, dtype=np.float32))[4]["q_ref"])
                refs.append(np.array(trace))
            assert np.ptp(refs[0], axis=0).max() > 0 or ids.normalized.startswith("PRS3-Point")
            np.testing.assert_array_equal(refs[0], refs[1])
        for env in envs:
            env.close()


def test_bad_settings_are_refused_with_the_field():
    with pytest.raises(ValueError, match="algo must be one of"):
        lc.RunSpec("tracking", "ddpg", 0, 100, 10, 1, 1)
    with pytest.raises(ValueError, match="eval_every must be at least 1"):
        lc.RunSpec("tracking", "ppo", 0, 100, 0, 1, 1)
    with pytest.raises(ValueError, match="reference policy must be one of"):
        lc.ReferenceSpec("tracking", "lqr", 3)
    with pytest.raises(ValueError, match="different numbers of final episodes"):
        lc.aggregate([_episodes([1.0, 2.0]), _episodes([1.0])], ("tracking", "ppo"))


@pytest.mark.slow
def test_the_script_on_a_tiny_budget_writes_curves_reference_lines_and_its_page(tmp_path,
                                                                             capsys):
    out = tmp_path / "lc"
    assert lc.main(["--tasks", "tracking", "--algos", "ppo", "--seeds", "0", "--ppo-steps",
                    "2048", "--eval-every", "1024", "--eval-episodes", "1", "--final-episodes",
                    "1", "--episode-steps", "60", "--out", str(out)]) == 0
    doc = json.loads((out / "learning_curves.json").read_text())
    assert validate(doc) == LEARNING_CURVES
    # the machine's directory is not part of the recorded command
    assert doc["command"] == ("python -m experiments.learning_curves --tasks tracking --algos "
                              "ppo --seeds 0 --ppo-steps 2048 --eval-every 1024 "
                              "--eval-episodes 1 --final-episodes 1 --episode-steps 60")
    # a line per evaluation, as it happens: the steps and the RMS error of that evaluation
    printed = capsys.readouterr().out
    for c in doc["runs"][0]["curve"]:
        rms = lc.evaluation_figures(c)["rms_error_m"]
        assert (f"tracking ppo seed 0: {c['timesteps']:>7d} / 2048 steps, RMS "
                f"{1e3 * rms:.3f} mm") in printed
    # each job's document saved as it ended; merged, they are the whole benchmark's page
    jobs = sorted((out / "jobs").glob("*.json"))
    assert [j.name for j in jobs] == ["tracking_paden_panja.json", "tracking_ppo_seed_0.json",
                                      "tracking_zero_action.json"]
    merged = lc.merge([json.loads(j.read_text()) for j in jobs])
    assert {validate(json.loads(j.read_text())) for j in jobs} == {LEARNING_CURVES}
    assert merged["summary"] == doc["summary"] and merged["command"] == doc["command"]
    check_page(doc, (out / "learning_curves.md").read_text())
    [run] = doc["runs"]
    assert [c["timesteps"] for c in run["curve"]] == [0, 1024, 2048]
    assert run["trained_steps"] == 2048 and run["steps_per_s"] > 0
    for record in run["curve"] + [run["final"]]:
        [episode] = record["episodes"]
        assert episode["seed"] == lc.EVAL_SEED_BASE
        assert 1 <= episode["length"] <= 60
        # a real run's RMS slider error: above the encoder's resolution, within the stroke
        assert ROBOT.encoder_resolution < episode["rms_error_m"] < ROBOT.stroke
    lines = doc["summary"]["tracking"]["references"]
    # on the same reference Paden-Panja tracks, holding still does not
    assert lines[lc.PADEN_PANJA]["pooled_rms_m"] < 0.5 * lines[lc.ZERO_ACTION]["pooled_rms_m"]
    assert (out / "learning_curves.png").stat().st_size > 20_000


def test_documents_made_apart_merge_into_the_page_of_one_run(tmp_path, capsys):
    """Split the synthetic benchmark into its tracking and point-to-point halves (as runs made
    on a shared machine in turn are): merged, they give the same summary as the whole; a
    different evaluation protocol, or one reference line measured differently, is refused."""
    whole = synthetic_document()
    halves = []
    for task in lc.TASKS:
        results = ([r for r in whole["runs"] if r["spec"]["task"] == task]
                   + [r for r in whole["references"] if r["spec"]["task"] == task])
        halves.append(lc.document(results, [task], f"half {task}", whole["settings"], 300.0))
    merged = lc.merge(halves)
    assert merged["summary"] == whole["summary"]
    assert merged["wall_time_s"] == 600.0
    assert merged["command"] == "half tracking; half point_to_point"
    # the same reference line twice is kept once
    assert len(lc.merge([whole, halves[0]])["references"]) == len(whole["references"])
    other = {**halves[1], "settings": {**halves[1]["settings"], "final_episodes": 10}}
    with pytest.raises(ValueError, match="final_episodes"):
        lc.merge([halves[0], other])
    moved = json.loads(json.dumps(halves[0]))
    moved["references"][0]["final"]["episodes"][0]["rms_error_m"] *= 2
    with pytest.raises(ValueError, match="differs"):
        lc.merge([whole, moved])
    # a document of another schema (here the unversioned format 2) is refused, in one line
    # that says how to upgrade it
    old = {"format": 2, **{k: v for k, v in halves[1].items() if k != "schema"}}
    with pytest.raises(SchemaError, match="expected a 'prs3-learning-curves/1' document, got no "
                       "\"schema\" field .*upgrade the file with python -m "
                       "experiments.upgrade_results FILE"):
        lc.merge([halves[0], old])
    with pytest.raises(SchemaError, match="got schema 'prs3-robustness/3'"):
        lc.merge([{**halves[0], "schema": "prs3-robustness/3"}])
    (tmp_path / "a.json").write_text(json.dumps(halves[0]))
    (tmp_path / "b.json").write_text(json.dumps(halves[1]))
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(SystemExit) as exit_info:
        lc.main(["--merge", str(tmp_path / "a.json"), str(tmp_path / "old.json"),
                 "--out", str(tmp_path / "refused")])
    assert exit_info.value.code == 2
    [message] = [line for line in capsys.readouterr().err.splitlines() if "error: --merge" in line]
    assert "prs3-learning-curves/0" in message and "upgrade_results" in message
    assert not (tmp_path / "refused").exists()
    assert lc.main(["--merge", str(tmp_path / "a.json"), str(tmp_path / "b.json"),
                    "--out", str(tmp_path / "page")]) == 0
    check_page(json.loads((tmp_path / "page" / "learning_curves.json").read_text()),
               (tmp_path / "page" / "learning_curves.md").read_text())
