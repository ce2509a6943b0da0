"""A benchmark of standard RL algorithms learning the robot from scratch: stable-baselines3's
PPO, SAC and TD3 at their default hyperparameters, several seeds each, learning curves and
rliable-style aggregates, with holding still and Paden-Panja measured beside them.

    python -m experiments.learning_curves [--tasks tracking point_to_point]
        [--algos ppo sac td3 td3_noise td3_zoo] [--seeds 0 1 2] [--ppo-steps 200000]
        [--sac-steps 100000] [--td3-steps 100000] [--td3-noise-steps 100000]
        [--td3-zoo-steps 100000]
        [--eval-every 10000] [--eval-episodes 3] [--final-episodes 10]
        [--episode-steps N] [--workers 2] [--out docs/results]

Each run is what an RL researcher would try first: ``PPO("MlpPolicy", env)`` (or SAC, TD3) on
``Monitor(gym.make(id))`` with whatever defaults the id has (no observation or reward
normalisation, no tuning; ``device="cpu"``, one torch thread per run). Two more learners
are TD3 as others publish it, labelled so on the page (stable-baselines3's TD3 explores with
no noise by default): ``td3_noise`` with the exploration noise of its authors, N(0, 0.1)
(:data:`TD3_EXPLORATION_STD`), and ``td3_zoo`` with that noise after the RL Zoo's 10,000
uniformly random steps (:data:`RL_ZOO_TD3_LEARNING_STARTS`; the class's default is 100). The
runs (by default: PPO, SAC and the three TD3 on
``PRS3-TrackNormalized-v0``, PPO on ``PRS3-PointToPointNormalized-v0``;
``--algos`` runs the algorithms it names on every task of ``--tasks``) go in ``--workers``
parallel processes, one core each.

Every ``eval_every`` training steps the deterministic policy runs on ``eval_episodes``
held-out references (the task's own random references, drawn with seeds from
:data:`EVAL_SEED_BASE` on, which no training episode uses), and after training on
``final_episodes`` of them. Per episode: the RMS slider error [m] of the true slider positions
(``info["q"]``) against the reference (``info["q_ref"]``) over the episode's steps, its return,
length [steps] and failure. The same held-out references (the same seeds give the volts id and
the normalised id the same references) are run by two reference lines: ``a = 0`` (the
normalised action's gravity hold: holding still) and Paden-Panja on the volts id.

Figures (:func:`summarize`, a function of the JSON document alone, so that a test re-renders
the page from it): per run the final RMS error (over every step of the final episodes), its
failures, the steps to reach the goal (the first periodic evaluation under 1 mm RMS with no
failure), wall time and steps per second; per algorithm and task the interquartile mean (IQM,
rliable's aggregate) of the per-episode final RMS errors pooled over seeds and episodes (a
failed episode counts as an infinite error), its 95 % interval by a two-level bootstrap
(:func:`iqm_interval`), the median, and the seeds that reach the goal (under 1 mm, no
failure). The goal is met when at least two thirds of the seeds (2 of 3) reach it.

Writes ``learning_curves.json`` (schema :data:`~experiments.results_schema.LEARNING_CURVES`:
every evaluation's episodes, the summaries, the settings, the machine, wall times [s], the
command), ``learning_curves.md`` (the tables) and
``learning_curves.png`` (RMS error against steps, one panel per task) into ``--out``, and
each job's own document into ``--out/jobs/`` as it ends (``--merge`` joins documents). A line
per evaluation is printed as it happens. A benchmark, not a test: hours of CPU at the default
budgets.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import scipy.stats as st

import prs3_env  # noqa: F401  (registers the environments)
from experiments.comparison_report import seed_of
from experiments.harness import EpisodeResult, Task, Trace, metrics, trace_of, trace_row
from experiments.results_schema import LEARNING_CURVES, require
from prs3_env import figures
from prs3_env.envs.base import PRS3BaseEnv

EVAL_SEED_BASE = 3_000_000     # held-out references: far from training and other evaluations
GOAL_RMS = 1e-3                # m: the goal, under 1 mm RMS slider error with no failure
GOAL_SEED_FRACTION = 2 / 3     # the goal is met when this share of the seeds reach it
GOAL_MIN_SEEDS = 3             # ... of at least this many seeds; fewer are not judged


@dataclass(frozen=True)
class Algorithm:
    """A learner of the benchmark: its stable-baselines3 class, its label on the page, its
    training budget [steps], its colour in the figure, its exploration noise's std in
    normalised action units and the uniformly random steps before learning starts (None: the
    class's own default, which for TD3 is no noise and 100 steps)."""

    sb3_class: str
    label: str
    budget: int
    colour: str
    action_noise_std: float | None = None
    learning_starts: int | None = None


#: TD3's exploration noise as its authors publish it (Fujimoto et al. 2018, N(0, 0.1) on an
#: action in [-1, 1]) and as the RL Zoo and stable-baselines3's docs set it: SB3's class
#: default is no noise, with which the deterministic actor saturates within 1000 steps here
#: (docs/agents.md), so the page shows both.
TD3_EXPLORATION_STD = 0.1
#: The random steps the RL Zoo's TD3 settings collect before learning: every one of its
#: continuous-control entries (rl-baselines3-zoo ``hyperparams/td3.yml``) that names a
#: warm-up sets 10,000 with the noise above; stable-baselines3's default is 100.
RL_ZOO_TD3_LEARNING_STARTS = 10_000
ALGORITHMS = {
    "ppo": Algorithm("PPO", "PPO", 200_000, figures.OKABE_ITO["blue"]),
    "sac": Algorithm("SAC", "SAC", 100_000, figures.OKABE_ITO["orange"]),
    "td3": Algorithm("TD3", "TD3", 100_000, figures.OKABE_ITO["green"]),
    "td3_noise": Algorithm("TD3", f"TD3 + N(0, {TD3_EXPLORATION_STD}) exploration", 100_000,
                           figures.OKABE_ITO["purple"], TD3_EXPLORATION_STD),
    "td3_zoo": Algorithm("TD3", f"TD3 + N(0, {TD3_EXPLORATION_STD}), "
                         f"{RL_ZOO_TD3_LEARNING_STARTS // 1000}k random steps first (RL Zoo)",
                         100_000, figures.OKABE_ITO["sky_blue"], TD3_EXPLORATION_STD,
                         RL_ZOO_TD3_LEARNING_STARTS),
}
ALGOS = tuple(ALGORITHMS)
BUDGETS = {name: a.budget for name, a in ALGORITHMS.items()}   # training steps
#: The runs by default: every algorithm on tracking, PPO on point to point.
DEFAULT_PLAN = {"tracking": ("ppo", "sac", "td3", "td3_noise", "td3_zoo"),
                "point_to_point": ("ppo",)}
BOOTSTRAP_RESAMPLES = 9999
LEVEL = 0.95
IQM_CUT = 0.25                 # the interquartile mean trims a quarter from each end
ZERO_ACTION, PADEN_PANJA = "zero_action", "paden_panja"
REFERENCE_LABELS = {ZERO_ACTION: "a = 0 (holding still)", PADEN_PANJA: "Paden-Panja"}
INTERVAL_METHOD = ("two-level percentile bootstrap: runs with replacement, then each drawn "
                   "run's episodes with replacement")


@dataclass(frozen=True)
class TaskIds:
    """A task's Gymnasium ids: the normalised action the learners use, and volts."""

    normalized: str
    volts: str


TASKS = {"tracking": TaskIds("PRS3-TrackNormalized-v0", "PRS3-Track-v0"),
         "point_to_point": TaskIds("PRS3-PointToPointNormalized-v0", "PRS3-PointToPoint-v0")}


@dataclass(frozen=True)
class RunSpec:
    """One training run: task, algorithm, seed, training steps, evaluation settings;
    ``episode_steps`` truncates every episode (None: the id's own limit, 1000 steps)."""

    task: str
    algo: str
    seed: int
    timesteps: int
    eval_every: int
    eval_episodes: int
    final_episodes: int
    episode_steps: int | None = None

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {sorted(TASKS)}, got {self.task!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        for name in ("timesteps", "eval_every", "eval_episodes", "final_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")

    @property
    def env_id(self) -> str:
        return TASKS[self.task].normalized


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference line: ``policy`` (:data:`ZERO_ACTION` or :data:`PADEN_PANJA`) on a task's
    first ``episodes`` held-out references."""

    task: str
    policy: str
    episodes: int
    episode_steps: int | None = None

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {sorted(TASKS)}, got {self.task!r}")
        if self.policy not in REFERENCE_LABELS:
            raise ValueError(f"reference policy must be one of {sorted(REFERENCE_LABELS)}, "
                             f"got {self.policy!r}")

    @property
    def env_id(self) -> str:
        return TASKS[self.task].volts if self.policy == PADEN_PANJA else \
            TASKS[self.task].normalized


def pooled_rms_m(trace: Trace) -> float:
    """An evaluation episode's one figure: the RMS slider error [m] of the true positions
    against the reference over its steps and the three sliders (``true_rms_error_m``
    pooled), summed step by step in the order of the benchmark's first documents, so that
    reference lines measured by any version merge (:func:`merge` compares them exactly)."""
    squared = 0.0
    for error in trace.q - trace.q_ref:
        squared += float(error @ error)
    return math.sqrt(squared / (3 * len(trace.t)))


def make_env(env_id: str, episode_steps: int | None) -> gym.Env:
    """``gym.make(env_id)`` with the id's defaults (and ``max_episode_steps`` if given)."""
    return gym.make(env_id) if episode_steps is None else \
        gym.make(env_id, max_episode_steps=episode_steps)


def evaluate(policy: Any, env: gym.Env, episodes: int, name: str = "policy"
             ) -> list[EpisodeResult]:
    """``episodes`` deterministic episodes of ``policy`` (anything with ``predict(obs,
    deterministic=True)``, and ``reset()`` if it keeps a state) on the held-out references
    (seeds ``EVAL_SEED_BASE + i``), as the harness's records (``name``: the policy's): the
    harness's metrics over the episode's steps (the reset's row left out: what a learner
    is scored on is what its actions did), plus ``rms_error_pooled_m``
    (:func:`pooled_rms_m`), its ``return`` and ``length_steps``."""
    base = cast(PRS3BaseEnv, env.unwrapped)  # every task's id is a prs3 environment
    out = []
    for i in range(episodes):
        seed = EVAL_SEED_BASE + i
        start = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset()
        total, rows = 0.0, []
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            rows.append(trace_row(info))
            if terminated or truncated:
                break
        reference = base.reference
        assert reference is not None                  # set by every reset
        env_id = env.spec.id if env.spec else "env"
        task = Task(f"{env_id} seed {seed}", env_id, reference, seed)
        trace = trace_of(rows)
        result = metrics(trace, task, info["failure"] if terminated else "", base.params)
        out.append(EpisodeResult(name, task.name, seed,
                                 {**result, "rms_error_pooled_m": pooled_rms_m(trace),
                                  "return": total, "length_steps": len(rows)},
                                 None, time.perf_counter() - start))
    return out


class HoldStill:
    """The policy ``a = 0`` of a normalised id: the gravity hold, holding the robot still."""

    def __init__(self) -> None:
        self.action = np.zeros(3, dtype=np.float32)  # one per slider

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return self.action, None


class DeterministicActor:
    """A stable-baselines3 model's action as ``model.predict(obs, deterministic=True)`` gives
    it, without that call's per-step overhead (every module switched to evaluation mode, the
    generic observation path): the policy is switched once, and back by :meth:`close`. The
    action is the policy's own ``_predict``, clipped to the box (PPO) or unscaled from the
    squashed [-1, 1] (SAC, TD3) as ``predict`` does; a test checks they agree."""

    def __init__(self, model: Any) -> None:
        import torch

        self._torch = torch
        self.policy = model.policy
        self._was_training = bool(self.policy.training)
        self.policy.set_training_mode(False)
        self.low, self.high = self.policy.action_space.low, self.policy.action_space.high

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        torch = self._torch
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).reshape(1, -1)
            action = self.policy._predict(x, deterministic=True).numpy().reshape(-1)
        if self.policy.squash_output:
            return self.policy.unscale_action(action), None
        return np.clip(action, self.low, self.high), None

    def close(self) -> None:
        self.policy.set_training_mode(self._was_training)


def episode_document(result: EpisodeResult) -> dict[str, Any]:
    """An evaluation episode as the benchmark's documents keep it: its reference's seed, its
    pooled RMS slider error [m] (:func:`pooled_rms_m`), return, length [steps] and failure
    (``""`` if it survived)."""
    m = result.metrics
    return {"seed": result.seed, "rms_error_m": m["rms_error_pooled_m"],
            "episode_return": m["return"], "length": m["length_steps"],
            "failure": m["failure"]}


def _record(timesteps: int, episodes: list[EpisodeResult], wall: float) -> dict[str, Any]:
    return {"timesteps": timesteps, "wall_time_s": wall,
            "episodes": [episode_document(e) for e in episodes]}


def reference_line(spec: ReferenceSpec) -> dict[str, Any]:
    """A reference line's episodes on the held-out references."""
    import baselines

    env = make_env(spec.env_id, spec.episode_steps)
    base = cast(PRS3BaseEnv, env.unwrapped)  # every task's id is a prs3 environment
    if spec.policy == PADEN_PANJA:
        policy: Any = baselines.make(PADEN_PANJA, params=base.params, layout=base.obs_layout)
    else:
        policy = HoldStill()
    start = time.perf_counter()
    episodes = evaluate(policy, env, spec.episodes, spec.policy)
    env.close()
    return {"spec": asdict(spec), "env_id": spec.env_id,
            "final": _record(0, episodes, time.perf_counter() - start)}


def job_name(job: RunSpec | ReferenceSpec) -> str:
    """A job's name in progress lines and file names, e.g. ``tracking sac seed 0``."""
    return (f"{job.task} {job.algo} seed {job.seed}" if isinstance(job, RunSpec)
            else f"{job.task} {job.policy}")


def progress_line(spec: RunSpec, record: dict[str, Any], elapsed_s: float) -> str:
    """One evaluation of a run as a line: steps, pooled RMS [mm], failures, elapsed time."""
    figures = evaluation_figures(record)
    return (f"{job_name(spec)}: {figures['timesteps']:>7d} / {spec.timesteps} steps, RMS "
            f"{_mm(figures['rms_error_m'])} mm, {figures['failures']} / {figures['episodes']} "
            f"failed, {elapsed_s / 60:.1f} min")


def make_model(algo: str, env: gym.Env, seed: int) -> Any:
    """``algo``'s stable-baselines3 model on ``env`` with its class's defaults, plus the
    exploration noise and warm-up the algorithm names (:class:`Algorithm`); ``device="cpu"``."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise

    algorithm = ALGORITHMS[algo]
    extra: dict[str, Any] = {}
    if algorithm.action_noise_std is not None:
        n = int(np.prod(cast(gym.spaces.Box, env.action_space).shape))
        extra["action_noise"] = NormalActionNoise(np.zeros(n),
                                                  np.full(n, algorithm.action_noise_std))
    if algorithm.learning_starts is not None:
        extra["learning_starts"] = algorithm.learning_starts
    return getattr(sb3, algorithm.sb3_class)("MlpPolicy", env, seed=seed, device="cpu",
                                             verbose=0, **extra)


def train_and_evaluate(spec: RunSpec, progress: Callable[[str], None] | None = None
                       ) -> dict[str, Any]:
    """One run with stable-baselines3's defaults: its curve, final evaluation, wall times;
    ``progress`` gets a line per evaluation (:func:`progress_line`)."""
    from agents.training import set_torch_threads

    set_torch_threads(1)  # before torch loads: one core per run, subnormals flushed
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    env = Monitor(make_env(spec.env_id, spec.episode_steps))
    eval_env = make_env(spec.env_id, spec.episode_steps)
    model = make_model(spec.algo, env, spec.seed)
    failed: list[str] = []
    curve: list[dict[str, Any]] = []
    eval_time = [0.0]
    started = time.perf_counter()

    def evaluate_now(timesteps: int, episodes: int) -> dict[str, Any]:
        start = time.perf_counter()
        actor = DeterministicActor(model)
        result = evaluate(actor, eval_env, episodes, spec.algo)
        actor.close()
        wall = time.perf_counter() - start
        eval_time[0] += wall
        record = _record(timesteps, result, wall)
        if progress is not None:
            progress(progress_line(spec, record, time.perf_counter() - started))
        return record

    class Every(BaseCallback):
        """Evaluates every ``eval_every`` steps up to the budget (PPO's last rollout may run
        past it); counts the training episodes that failed."""

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                if done and info.get("failure"):
                    failed.append(info["failure"].split(":")[0])
            n = self.num_timesteps
            if n % spec.eval_every == 0 and n <= spec.timesteps:
                curve.append(evaluate_now(n, spec.eval_episodes))
            return True

    curve.append(evaluate_now(0, spec.eval_episodes))
    eval_time[0] = 0.0  # the evaluation before training is not part of its wall time
    start = time.perf_counter()
    model.learn(total_timesteps=spec.timesteps, callback=Every())
    wall = time.perf_counter() - start
    final = evaluate_now(int(model.num_timesteps), spec.final_episodes)
    eval_time[0] -= final["wall_time_s"]
    episodes = env.get_episode_rewards()
    env.close()
    eval_env.close()
    train_time = wall - eval_time[0]
    return {"spec": asdict(spec), "env_id": spec.env_id, "trained_steps": int(model.num_timesteps),
            "curve": curve, "final": final, "training_episodes": len(episodes),
            "training_failures": len(failed),
            "training_failure_kinds": {k: failed.count(k) for k in sorted(set(failed))},
            "wall_time_s": wall, "eval_time_s": eval_time[0],
            "steps_per_s": model.num_timesteps / train_time}


Job = RunSpec | ReferenceSpec


def _print(text: str) -> None:
    print(text, flush=True)


def run_job(job: Job, verbose: bool = False) -> dict[str, Any]:
    """A job's result; ``verbose`` prints a line per evaluation of a run (from whichever
    process runs it)."""
    if isinstance(job, RunSpec):
        return train_and_evaluate(job, _print if verbose else None)
    return reference_line(job)


def _cost(job: Job) -> float:
    """A rough relative CPU cost, to start the longest jobs first."""
    if isinstance(job, ReferenceSpec):
        return 0.0
    return job.timesteps * (1.0 if job.algo == "ppo" else 8.0)


def run_all(jobs: Sequence[Job], workers: int = 1,
            progress: Callable[[str], None] | None = None,
            finished: Callable[[Job, dict[str, Any]], None] | None = None
            ) -> list[dict[str, Any]]:
    """Every job, in ``workers`` processes (one core each; the longest first); results in the
    jobs' order. ``progress`` gets a line as each job ends (and, when given, the runs print a
    line per evaluation); ``finished`` gets each job and its result as it ends."""
    report = progress or (lambda text: None)
    verbose = progress is not None

    def done(job: Job, result: dict[str, Any]) -> None:
        if finished is not None:
            finished(job, result)
        report(f"done: {job_name(job)}")

    if workers <= 1:
        results = []
        for job in jobs:
            results.append(run_job(job, verbose))
            done(job, results[-1])
        return results
    order = sorted(range(len(jobs)), key=lambda i: -_cost(jobs[i]))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures: dict[int, Future] = {i: pool.submit(run_job, jobs[i], verbose) for i in order}
        for i, future in futures.items():
            def on_done(f: Future, job: Job = jobs[i]) -> None:
                if f.exception() is None:
                    done(job, f.result())

            future.add_done_callback(on_done)
        return [futures[i].result() for i in range(len(jobs))]


# --- statistics ----------------------------------------------------------------------------
def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray | float:
    """The interquartile mean: the mean of the middle half (``scipy.stats.trim_mean`` cutting
    ``int(0.25 n)`` values from each end); an infinite value in the middle half makes it
    infinite."""
    return st.trim_mean(np.asarray(values, dtype=float), IQM_CUT, axis=axis)


def iqm_interval(runs: Sequence[Sequence[float]], seed: int,
                 resamples: int = BOOTSTRAP_RESAMPLES, level: float = LEVEL
                 ) -> tuple[float, float]:
    """Percentile interval at ``level`` of the IQM of the pooled episodes of ``runs`` (one
    sequence of per-episode values per run, the same number each) by a two-level bootstrap:
    each resample draws the runs with replacement, then within each drawn run its episodes
    with replacement (rliable's stratified bootstrap, a run's episodes its stratum)."""
    if len({len(r) for r in runs}) > 1:
        raise ValueError("runs must have the same number of episodes each, got "
                         f"{[len(r) for r in runs]}")
    x = np.asarray(runs, dtype=float)
    if x.ndim != 2 or x.size == 0:
        raise ValueError("runs must be a non-empty list of runs with the same number of "
                         f"episodes each, got shape {x.shape}")
    if np.isnan(x).any():
        raise ValueError("runs: NaN among the episodes (a failed episode is +inf, not NaN)")
    n_runs, n_episodes = x.shape
    rng = np.random.default_rng(seed)
    run = rng.integers(n_runs, size=(resamples, n_runs, 1))
    episode = rng.integers(n_episodes, size=(resamples, n_runs, n_episodes))
    stats = iqm(x[run, episode].reshape(resamples, -1), axis=1)
    tail = (1.0 - level) / 2
    low, high = st.quantile(stats, [tail, 1.0 - tail])  # keeps infinities (numpy gives NaN)
    return float(low), float(high)


def _num(v: float) -> float | str:
    """A float for JSON; infinity as ``"inf"``."""
    return "inf" if v == math.inf else float(v)


def pooled_rms(episodes: Sequence[dict[str, Any]]) -> float:
    """RMS slider error [m] over every step of the episodes."""
    steps = sum(e["length"] for e in episodes)
    return math.sqrt(sum(e["rms_error_m"] ** 2 * e["length"] for e in episodes) / steps)


def episode_errors(episodes: Sequence[dict[str, Any]]) -> list[float]:
    """Per-episode RMS errors [m], a failed episode infinite."""
    return [math.inf if e["failure"] else e["rms_error_m"] for e in episodes]


def evaluation_figures(record: dict[str, Any]) -> dict[str, Any]:
    """An evaluation's pooled RMS error [m], failures, episodes and mean return."""
    eps = record["episodes"]
    return {"timesteps": record["timesteps"], "rms_error_m": pooled_rms(eps),
            "failures": sum(bool(e["failure"]) for e in eps), "episodes": len(eps),
            "mean_return": float(np.mean([e["episode_return"] for e in eps]))}


def reaches_goal(figures: dict[str, Any]) -> bool:
    return bool(figures["rms_error_m"] < GOAL_RMS and figures["failures"] == 0)


def steps_to_goal(curve: Sequence[dict[str, Any]]) -> int | None:
    """Training steps of the first evaluation (figures of :func:`evaluation_figures`) under
    the goal's RMS error with no failure; None if none is."""
    return next((c["timesteps"] for c in curve if reaches_goal(c)), None)


def aggregate(runs: Sequence[Sequence[dict[str, Any]]], labels: Sequence[str]
              ) -> dict[str, Any]:
    """IQM of the per-episode errors pooled over the runs (one list of final episodes per
    run), its interval, the median, the failures."""
    errors = [episode_errors(r) for r in runs]
    if len({len(e) for e in errors}) != 1:
        raise ValueError(f"{'/'.join(labels)}: runs with different numbers of final episodes "
                         f"({[len(e) for e in errors]}); run them with one --final-episodes")
    pooled = np.concatenate(errors)
    low, high = iqm_interval(errors, seed_of(*labels))
    return {"statistic": "IQM of the per-episode final RMS slider error, pooled over runs x "
                         "episodes (a failed episode infinite)",
            "n_runs": len(errors), "n_episodes": int(pooled.size),
            "iqm_rms_m": _num(float(iqm(pooled))),
            "iqm_interval_m": {"low": _num(low), "high": _num(high), "level": LEVEL,
                               "method": INTERVAL_METHOD, "resamples": BOOTSTRAP_RESAMPLES},
            "median_rms_m": _num(float(np.median(pooled))),
            "pooled_rms_m": pooled_rms([e for r in runs for e in r]),
            "failures": int(np.sum(~np.isfinite(pooled)))}


def summarize(doc: dict[str, Any]) -> dict[str, Any]:
    """Every figure of the page, from the document's runs and reference lines alone: per task,
    per run, per algorithm (with its median curve and min-max band over seeds) and per
    reference line. :class:`~experiments.results_schema.SchemaError` unless ``doc`` is a
    :data:`~experiments.results_schema.LEARNING_CURVES` document (an older one: how to upgrade
    it)."""
    require(doc, LEARNING_CURVES)
    out: dict[str, Any] = {}
    for task in doc["tasks"]:
        runs = [r for r in doc["runs"] if r["spec"]["task"] == task]
        per_run = []
        for r in runs:
            curve = [evaluation_figures(c) for c in r["curve"]]
            final = evaluation_figures(r["final"])
            per_run.append({
                "algo": r["spec"]["algo"], "seed": r["spec"]["seed"],
                "timesteps": r["spec"]["timesteps"], "trained_steps": r["trained_steps"],
                "final": final, "reaches_goal": reaches_goal(final),
                "steps_to_goal": steps_to_goal(curve), "curve": curve,
                "wall_time_s": r["wall_time_s"], "steps_per_s": r["steps_per_s"],
                "training_episodes": r["training_episodes"],
                "training_failures": r["training_failures"]})
        algos: dict[str, Any] = {}
        for algo in dict.fromkeys(p["algo"] for p in per_run):
            mine = [p for p in per_run if p["algo"] == algo]
            finals = [r["final"]["episodes"] for r in runs if r["spec"]["algo"] == algo]
            entry = aggregate(finals, (task, algo))
            n = min(len(p["curve"]) for p in mine)
            rms = np.array([[c["rms_error_m"] for c in p["curve"][:n]] for p in mine])
            reached = sum(p["reaches_goal"] for p in mine)
            entry.update({
                "seeds": [p["seed"] for p in mine], "timesteps": mine[0]["timesteps"],
                "seeds_reaching_goal": reached,
                "goal_met": (None if len(mine) < GOAL_MIN_SEEDS else
                             bool(reached >= math.ceil(GOAL_SEED_FRACTION * len(mine) - 1e-9))),
                "steps_to_goal": [p["steps_to_goal"] for p in mine],
                "curve": {"timesteps": [c["timesteps"] for c in mine[0]["curve"][:n]],
                          "median_m": np.median(rms, axis=0).tolist(),
                          "min_m": rms.min(axis=0).tolist(), "max_m": rms.max(axis=0).tolist()},
                "wall_time_s": [p["wall_time_s"] for p in mine],
                "steps_per_s": [p["steps_per_s"] for p in mine]})
            algos[algo] = entry
        lines = {}
        for ref in doc["references"]:
            if ref["spec"]["task"] == task:
                policy = ref["spec"]["policy"]
                lines[policy] = {**aggregate([ref["final"]["episodes"]], (task, policy)),
                                 "env_id": ref["env_id"]}
        out[task] = {"runs": per_run, "algorithms": algos, "references": lines}
    return out


# --- the page --------------------------------------------------------------------------------
def _mm(v: float | str | None, digits: int = 3) -> str:
    if v is None:
        return "-"
    value = math.inf if v == "inf" else float(v)
    return "fail" if not math.isfinite(value) else f"{1e3 * value:.{digits}f}"


def _label(algo: str) -> str:
    """An algorithm's name on the page (a key unknown to this version: itself, upper case)."""
    return ALGORITHMS[algo].label if algo in ALGORITHMS else algo.upper()


def _interval(entry: dict[str, Any]) -> str:
    ci = entry["iqm_interval_m"]
    return f"{_mm(entry['iqm_rms_m'])} [{_mm(ci['low'])}, {_mm(ci['high'])}]"


def _verdict(goal_met: bool | None, n_runs: int) -> str:
    """The goal's verdict as the page writes it; fewer than GOAL_MIN_SEEDS seeds are not
    judged."""
    if goal_met is None:
        return f"not judged ({n_runs} of {GOAL_MIN_SEEDS} seeds run)"
    return "yes" if goal_met else "no"


def markdown(doc: dict[str, Any]) -> str:
    """The page: per task, a table per run, the aggregate per algorithm and the reference
    lines; every number from :func:`summarize` of the document."""
    summary = summarize(doc)
    s = doc["settings"]
    parts = [
        "# Learning curves: stable-baselines3's defaults, from scratch\n",
        f"Command: `{doc['command']}` ({doc['machine']['cpus']} CPUs, {s['workers']} "
        f"workers, {doc['wall_time_s'] / 60:.1f} min). `\"MlpPolicy\"`, default "
        "hyperparameters, `Monitor` only, `device=\"cpu\"`, one torch thread per run. "
        f"Evaluation: deterministic policy on held-out references (seeds {EVAL_SEED_BASE} "
        f"on), {s['eval_episodes']} every {s['eval_every']} steps, "
        f"{s['final_episodes']} at the end; RMS slider error of the true positions over "
        "each episode's steps. Goal: under 1 mm with no failure; met when at least two "
        "thirds of the seeds (2 of 3) reach it in the final evaluation; with fewer than "
        f"{GOAL_MIN_SEEDS} seeds it is not judged. Figure: "
        "[learning_curves.png](learning_curves.png).\n"]
    for task, entry in summary.items():
        ids = TASKS[task]
        parts.append(f"## {task} (`{ids.normalized}`)\n")
        parts.append("| algorithm | seed | steps | final RMS [mm] | failures / episodes | "
                     "steps to 1 mm | training episodes (failed) | wall time [min] | "
                     "steps/s |\n| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for p in entry["runs"]:
            f = p["final"]
            parts.append(f"| {_label(p['algo'])} | {p['seed']} | {p['trained_steps']} | "
                         f"{_mm(f['rms_error_m'])} | {f['failures']} / {f['episodes']} | "
                         f"{p['steps_to_goal'] if p['steps_to_goal'] is not None else 'never'}"
                         f" | {p['training_episodes']} ({p['training_failures']}) | "
                         f"{p['wall_time_s'] / 60:.1f} | {p['steps_per_s']:.0f} |")
        parts.append("")
        parts.append("| policy | steps | n (runs x episodes) | IQM final RMS [mm] [95 % interval] "
                     "| median [mm] | failures | seeds reaching the goal | goal met |\n"
                     "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
        for algo, a in entry["algorithms"].items():
            parts.append(f"| {_label(algo)} | {a['timesteps']} | {a['n_runs']} x "
                         f"{a['n_episodes'] // a['n_runs']} | {_interval(a)} | "
                         f"{_mm(a['median_rms_m'])} | {a['failures']} | "
                         f"{a['seeds_reaching_goal']} / {a['n_runs']} | "
                         f"{_verdict(a['goal_met'], a['n_runs'])} |")
        for policy, r in entry["references"].items():
            parts.append(f"| {REFERENCE_LABELS[policy]} (`{r['env_id']}`) | - | 1 x "
                         f"{r['n_episodes']} | {_interval(r)} | {_mm(r['median_rms_m'])} | "
                         f"{r['failures']} | - | - |")
        parts.append("")
    parts.append(f"IQM: the mean of the middle half of the per-episode final RMS errors pooled "
                 f"over seeds and episodes (a failed episode counts as infinite, `fail` an "
                 f"infinite value; `scipy.stats.trim_mean(x, 0.25)`). Interval: {LEVEL:.0%} "
                 f"{INTERVAL_METHOD}, {BOOTSTRAP_RESAMPLES} resamples. Steps to 1 mm: the "
                 "first periodic evaluation under 1 mm RMS with no failure. Wall time: "
                 "training with its periodic evaluations; steps/s: training steps per second "
                 "of training alone (evaluations excluded).\n")
    return "\n".join(parts)


def plot(doc: dict[str, Any], path: Path) -> Path:
    """RMS slider error against training steps, log y, one panel per task: per algorithm the
    median over seeds, a min-max band and thin per-seed lines (a cross: an evaluation with a
    failure); the goal dashed; a = 0 and Paden-Panja as horizontal lines; the legend under
    each panel (:mod:`prs3_env.figures`: PNG, PDF and SVG)."""
    summary = summarize(doc)
    with figures.style():
        fig, axes = figures.subplots(1, len(summary), figsize=(6.4 * len(summary), 6.6),
                                     squeeze=False)
        _draw_curves(axes[0], summary)
        fig.suptitle("stable-baselines3 defaults from scratch (lines: seeds; band: min-max; "
                     "x: evaluation with a failure)")
        return figures.save(fig, path)


def _draw_curves(axes: Any, summary: dict[str, Any]) -> None:
    from matplotlib.ticker import EngFormatter

    styles = {ZERO_ACTION: ("0.45", ":"), PADEN_PANJA: ("k", "-.")}
    for ax, (task, entry) in zip(axes, summary.items(), strict=True):
        for algo, a in entry["algorithms"].items():
            colour = ALGORITHMS[algo].colour
            for p in (p for p in entry["runs"] if p["algo"] == algo):
                steps = [c["timesteps"] for c in p["curve"]]
                ax.plot(steps, [1e3 * c["rms_error_m"] for c in p["curve"]], color=colour,
                        lw=0.6, alpha=0.45)
                bad = [c for c in p["curve"] if c["failures"]]
                ax.plot([c["timesteps"] for c in bad], [1e3 * c["rms_error_m"] for c in bad],
                        "x", color=colour, ms=4, alpha=0.7)
            c = a["curve"]
            ax.fill_between(c["timesteps"], 1e3 * np.array(c["min_m"]),
                            1e3 * np.array(c["max_m"]), color=colour, alpha=0.15, lw=0)
            ax.plot(c["timesteps"], 1e3 * np.array(c["median_m"]), color=colour, lw=2,
                    label=f"{_label(algo)} (median of {a['n_runs']} "
                          f"seed{'s' if a['n_runs'] != 1 else ''}; final IQM "
                          + (f"{_mm(a['iqm_rms_m'], 2)} mm)" if a["iqm_rms_m"] != "inf"
                             else "infinite: failures)"))
        for policy, r in entry["references"].items():
            colour, ls = styles[policy]
            ax.axhline(1e3 * r["pooled_rms_m"], color=colour, ls=ls, lw=1.2,
                       label=f"{REFERENCE_LABELS[policy]}: {_mm(r['pooled_rms_m'], 2)} mm, "
                             f"final RMS" + (f" ({r['failures']} failed)" if r["failures"] else ""))
        ax.axhline(1e3 * GOAL_RMS, color=figures.OKABE_ITO["vermillion"], ls="--", lw=1,
                   label="goal, 1 mm")
        ax.set_yscale("log")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 20k, not 20000 (the ticks fit)
        ax.set_xlabel("training steps")
        ax.set_ylabel("RMS slider error on held-out references [mm]")
        ax.set_title(f"{task} ({TASKS[task].normalized})")
        ax.grid(True, which="both", alpha=0.25)
        figures.legend_below(ax)


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("stable-baselines3", "torch", "gymnasium", "numpy", "scipy", "mujoco"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def document(results: Sequence[dict[str, Any]], tasks: Sequence[str], command: str,
             settings: dict[str, Any], wall_time_s: float) -> dict[str, Any]:
    """The JSON document of a benchmark: runs, reference lines, settings, machine, summary."""
    doc = {"schema": LEARNING_CURVES, "command": command, "settings": settings,
           "tasks": list(tasks), "task_ids": {t: asdict(TASKS[t]) for t in tasks},
           "eval_seed_base": EVAL_SEED_BASE, "goal_rms_m": GOAL_RMS,
           "machine": {"machine": platform.machine(), "cpus": os.cpu_count(),
                       "versions": _versions()},
           "wall_time_s": wall_time_s,
           "runs": [r for r in results if "curve" in r],
           "references": [r for r in results if "curve" not in r]}
    doc["summary"] = summarize(doc)
    return doc


#: settings that must agree for runs to share a page (the evaluation protocol)
COMPARABLE = ("eval_every", "eval_episodes", "final_episodes", "episode_steps")


def merge(docs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One document of several benchmark runs made apart (e.g. the off-policy runs and PPO's on
    a machine shared in turn): their runs together, each reference line once, the commands
    joined by "; ", the wall times added. ``ValueError`` names the setting when their
    evaluation protocols differ, or a task's reference line when two documents measured it
    differently (the same references must give the same numbers);
    :class:`~experiments.results_schema.SchemaError` (a ``ValueError``) a document that is not
    of :data:`~experiments.results_schema.LEARNING_CURVES` (an older one: how to upgrade it)."""
    if not docs:
        raise ValueError("merge needs at least one benchmark document")
    first = docs[0]
    for doc in docs:
        require(doc, LEARNING_CURVES)
        for setting in COMPARABLE:
            if doc["settings"].get(setting) != first["settings"].get(setting):
                raise ValueError(f"documents evaluated differently: {setting} "
                                 f"{first['settings'].get(setting)!r} and "
                                 f"{doc['settings'].get(setting)!r}")
    tasks = list(dict.fromkeys(t for doc in docs for t in doc["tasks"]))
    references: dict[tuple[str, str], dict[str, Any]] = {}
    for doc in docs:
        for ref in doc["references"]:
            key = (ref["spec"]["task"], ref["spec"]["policy"])
            if key in references and references[key]["final"]["episodes"] != \
                    ref["final"]["episodes"]:
                raise ValueError(f"reference line {key[1]!r} on {key[0]!r} differs between "
                                 "the documents")
            references.setdefault(key, ref)
    workers = [doc["settings"].get("workers") for doc in docs]
    merged = {**first, "command": "; ".join(dict.fromkeys(doc["command"] for doc in docs)),
              "settings": {**first["settings"],
                           "workers": " and ".join(dict.fromkeys(str(w) for w in workers))},
              "tasks": tasks,
              "task_ids": {t: d["task_ids"][t] for d in docs for t in d["tasks"]},
              "wall_time_s": sum(doc["wall_time_s"] for doc in docs),
              "runs": [r for doc in docs for r in doc["runs"]],
              "references": list(references.values())}
    merged["summary"] = summarize(merged)
    return merged


def save(doc: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """Write the JSON, the page and the figure into ``out``; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "learning_curves.json", "md": out / "learning_curves.md",
             "png": out / "learning_curves.png"}
    paths["json"].write_text(json.dumps(doc, indent=1) + "\n")
    paths["md"].write_text(markdown(doc))
    plot(doc, paths["png"])
    return paths


def plan(tasks: Sequence[str], algos: Sequence[str] | None, seeds: Sequence[int],
         steps: dict[str, int], eval_every: int, eval_episodes: int, final_episodes: int,
         episode_steps: int | None = None) -> list[Job]:
    """The runs (``algos`` on every task; None: :data:`DEFAULT_PLAN`) and the reference lines
    (a = 0 and Paden-Panja per task, on the final evaluation's references)."""
    jobs: list[Job] = []
    for task in tasks:
        for algo in (algos if algos is not None else DEFAULT_PLAN[task]):
            jobs += [RunSpec(task, algo, seed, steps[algo], eval_every, eval_episodes,
                             final_episodes, episode_steps) for seed in seeds]
        jobs += [ReferenceSpec(task, policy, final_episodes, episode_steps)
                 for policy in (ZERO_ACTION, PADEN_PANJA)]
    return jobs


def recorded_command(argv: Sequence[str]) -> str:
    """The command as the documents record it: without ``--out``, whose directory is the
    machine's and not part of what was measured."""
    kept: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--out":
            skip = True
        elif not arg.startswith("--out="):
            kept.append(arg)
    return " ".join(["python -m experiments.learning_curves", *kept])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", choices=sorted(TASKS), default=list(TASKS))
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=None,
                        help="run these on every task (default: PPO, SAC, TD3, td3_noise and "
                             "td3_zoo on tracking, PPO on point to point)")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    for algo in ALGOS:
        parser.add_argument(f"--{algo.replace('_', '-')}-steps", type=int, default=BUDGETS[algo],
                            help=f"{ALGORITHMS[algo].label}'s training steps (default "
                                 f"{BUDGETS[algo]})")
    parser.add_argument("--eval-every", type=int, default=10_000, help="training steps")
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--final-episodes", type=int, default=10)
    parser.add_argument("--episode-steps", type=int, default=None,
                        help="truncate every episode at this many steps (smoke runs; default: "
                             "the id's 1000)")
    parser.add_argument("--workers", type=int, default=1,
                        help="runs in parallel processes, one core each")
    parser.add_argument("--out", default="results/learning_curves",
                        help="output folder (default: %(default)s; the committed copy: "
                             "docs/results)")
    parser.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                        help="run nothing: merge these learning_curves.json files (runs made "
                             "apart, same evaluation settings) into one page in --out")
    args = parser.parse_args(argv)
    if args.merge:
        try:
            doc = merge([json.loads(Path(f).read_text()) for f in args.merge])
        except (OSError, ValueError, KeyError) as error:
            parser.error(f"--merge: {error}")
        paths = save(doc, args.out)
        print(paths["md"].read_text())
        print(f"saved {', '.join(str(p) for p in paths.values())}")
        return 0
    if args.episode_steps is not None and args.episode_steps < 1:
        parser.error(f"--episode-steps must be at least 1, got {args.episode_steps}")
    steps = {a: getattr(args, f"{a}_steps") for a in ALGOS}
    try:
        jobs = plan(args.tasks, args.algos, args.seeds, steps, args.eval_every,
                    args.eval_episodes, args.final_episodes, args.episode_steps)
    except ValueError as error:
        parser.error(str(error))
    command = recorded_command(sys.argv[1:] if argv is None else argv)
    start = time.perf_counter()
    settings = {k: v for k, v in vars(args).items() if k != "out"}
    jobs_dir = Path(args.out) / "jobs"

    def keep(job: Job, result: dict[str, Any]) -> None:
        """Each job's own document as it ends, so that a long benchmark cut short keeps what
        it finished (``--merge`` joins them)."""
        jobs_dir.mkdir(parents=True, exist_ok=True)
        one = document([result], [job.task], command, settings, result["wall_time_s"]
                       if "wall_time_s" in result else result["final"]["wall_time_s"])
        (jobs_dir / (job_name(job).replace(" ", "_") + ".json")).write_text(
            json.dumps(one, indent=1) + "\n")

    print(f"{len(jobs)} jobs in {args.workers} worker(s); each one's document is saved in "
          f"{jobs_dir} as it ends", flush=True)
    results = run_all(jobs, args.workers, _print, keep)
    doc = document(results, args.tasks, command, settings, time.perf_counter() - start)
    paths = save(doc, args.out)
    print(paths["md"].read_text())
    print(f"saved {', '.join(str(p) for p in paths.values())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
