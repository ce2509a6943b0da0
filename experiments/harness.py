"""One evaluation harness for every policy (classical baselines, RL agents) on every task.

A :class:`Task` is an environment, a reference, a seed and a plant perturbation; a policy is
anything :func:`agents.make_policy` resolves (a baseline's name, an agent file,
``module:callable``, or a picklable factory ``(params, layout) -> Policy``). :func:`evaluate`
runs one episode, building the observation the policy carries, and returns its
:class:`EpisodeResult` with the paper's metrics (Tables 5-6: per actuator mean and RMS error in
metres) and more: task-space RMS (mm, deg), maximum error, settling time and steady-state error
for set points, time in voltage saturation, control effort, failures.
:func:`evaluate_many` runs many episodes of one policy in one process, all plants stepped
together by the batched vector environment (:mod:`prs3_env.envs.vector`) on worker threads;
:func:`run_comparison` runs every policy on every task that way by default (or one episode per
process, or on Ray); :mod:`experiments.outputs` writes CSV, JSON, markdown tables and PNG
figures.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, cast

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import prs3_env  # noqa: F401  (registers the environments)
from agents.resolve import PolicySpec, make_policy
from experiments.progress import Progress
from prs3_env.envs.base import DEFAULT_COMPUTE_DELAY, PRS3BaseEnv, checked_volts, load_robot
from prs3_env.references import PointToPoint, Reference
from prs3_env.sim.plant import PlantPerturbation

SETTLE_BAND = 1e-3  # m: a set point is reached when every slider stays within 1 mm of it
#: Oscillation band [Hz]: the error's content above this, well beyond the references' (up to
#: 1-2 Hz), is the loop's own ringing or limit cycle, not tracking.
OSCILLATION_HZ = 4.0


def oscillation_rms(error: NDArray, dt: float) -> float:
    """RMS [m] over the sliders of the error's content above :data:`OSCILLATION_HZ` (a
    zero-phase fourth-order Butterworth high-pass); 0 for a trace too short to filter."""
    from scipy import signal

    if len(error) < 30:
        return 0.0
    sos = signal.butter(4, OSCILLATION_HZ, "highpass", output="sos", fs=1.0 / dt)
    return float(np.sqrt(np.mean(signal.sosfiltfilt(sos, error, axis=0) ** 2)))


#: Environment arguments that may differ between the episodes :func:`evaluate_many` steps
#: together (the vector environment's per-environment settings), with their defaults.
PER_ENV_KWARGS: dict[str, Any] = {"compute_delay": DEFAULT_COMPUTE_DELAY, "sensor_noise": 0.0,
                                  "action_latency": 0, "randomization": None}


@dataclass(frozen=True)
class Task:
    """One evaluation episode's conditions (everything but the policy)."""

    name: str
    env_id: str
    reference: Reference
    seed: int = 0
    perturbation: PlantPerturbation | None = None
    env_kwargs: dict = field(default_factory=dict)


@dataclass
class Trace:
    """Time series of one episode, SI units: t (N,); q_measured (N, 3) [m]: the sliders as the
    encoders report them; q_ref (N, 3) [m]; pose, pose_ref (N, 3) [m, rad, rad]: the platform's
    true pose (what an external measurement would see) and its reference; volts (N, 3) [V],
    applied by the DAC; q (N, 3) [m]: the true slider positions."""

    t: NDArray
    q_measured: NDArray
    q_ref: NDArray
    pose: NDArray
    pose_ref: NDArray
    volts: NDArray
    q: NDArray


#: The information keys a :class:`Trace` records, in its fields' order (``voltage_applied``
#: is 0 V at the reset, before any command).
TRACE_KEYS = ("time", "q_measured", "q_ref", "pose", "pose_ref", "voltage_applied", "q")


def trace_row(info: dict[str, Any], i: int | None = None, reset: bool = False
              ) -> tuple[Any, ...]:
    """One row of a :class:`Trace` from a single environment's ``info`` (``i`` None) or from
    environment ``i`` of a vector environment's; a reset's row (``reset``) has 0 V applied."""
    row = []
    for key in TRACE_KEYS:
        if reset and key == "voltage_applied":
            row.append(np.zeros(3))
        else:
            row.append(info[key] if i is None else info[key][i])
    return tuple(row)


def trace_of(rows: Sequence[tuple[Any, ...]]) -> Trace:
    """The :class:`Trace` of an episode's rows (:func:`trace_row`)."""
    return Trace(*(np.array([r[k] for r in rows]) for k in range(len(TRACE_KEYS))))


@dataclass
class EpisodeResult:
    policy: str
    task: str
    seed: int
    metrics: dict[str, Any]
    trace: Trace | None = None
    wall_time: float = 0.0


def policy_name(policy: PolicySpec) -> str:
    """The name a result carries: the spec itself for a name or a path, else its ``__name__``."""
    return str(policy) if isinstance(policy, str) else getattr(policy, "__name__", "policy")


def evaluate(policy: PolicySpec, task: Task, keep_trace: bool = True) -> EpisodeResult:
    """Run one episode of ``policy`` on ``task``; metrics computed from the true motion.

    The environment builds the observation the policy carries (its layout's preview).
    """
    start = time.perf_counter()
    params = load_robot(task.env_kwargs.get("robot")).design()  # what the policy may know
    pol = make_policy(policy, params)
    # a policy commands volts: the environment takes them as such, whatever the task's id
    kwargs = {**task.env_kwargs, **pol.obs_layout.env_kwargs(), "action_scale": "volts"}
    env = gym.make(task.env_id, reference=task.reference,
                   max_episode_steps=int(round(task.reference.duration / params.control_period))
                   + 1, **kwargs)
    base_env = cast(PRS3BaseEnv, env.unwrapped)  # every task's env_id is a prs3 environment
    if base_env.obs_layout != pol.obs_layout:
        raise ValueError(f"{policy_name(policy)} reads another observation layout than "
                         f"{task.env_id} builds")
    options = {"perturbation": task.perturbation} if task.perturbation else None
    obs, info = env.reset(seed=task.seed, options=options)
    if hasattr(pol, "reset"):
        pol.reset()
    rows = [trace_row(info, reset=True)]
    failure = ""
    while True:
        action, _ = pol.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        rows.append(trace_row(info))
        if terminated:
            failure = info["failure"]
        if terminated or truncated:
            break
    env.close()
    trace = trace_of(rows)
    return EpisodeResult(policy_name(policy), task.name, task.seed,
                         metrics(trace, task, failure, base_env.params),
                         trace if keep_trace else None, time.perf_counter() - start)


#: ``on_progress(steps, episodes)``: simulated steps and finished episodes since the last call.
ProgressCallback = Callable[[int, int], None]


def planned_steps(task: Task, control_period: float) -> int:
    """The control periods ``task``'s episode runs when it does not fail: its reference's."""
    return int(round(task.reference.duration / control_period))


def evaluate_many(policy: PolicySpec, tasks: Sequence[Task], keep_trace: bool = True,
                  threads: int | None = None,
                  on_progress: ProgressCallback | None = None) -> list[EpisodeResult]:
    """:func:`evaluate` of ``policy`` on every task, in one process: the episodes' plants are
    stepped together (one batched vector environment per group of tasks of the same
    environment and shared arguments, each episode with its own policy instance, reference,
    seed, perturbation and :data:`PER_ENV_KWARGS`), so the results are those of
    :func:`evaluate`, episode by episode. ``on_progress`` hears of every step (an episode that
    ends early is counted at its planned length, :func:`planned_steps`)."""
    results: dict[int, EpisodeResult] = {}
    groups: dict[tuple[str, str], list[int]] = {}
    for index, task in enumerate(tasks):
        shared = sorted((k, v) for k, v in task.env_kwargs.items() if k not in PER_ENV_KWARGS)
        groups.setdefault((task.env_id, repr(shared)), []).append(index)
    for members in groups.values():
        for index, result in zip(members, _evaluate_group(policy, [tasks[i] for i in members],
                                                          keep_trace, threads, on_progress),
                                 strict=True):
            results[index] = result
    return [results[i] for i in range(len(tasks))]


def _evaluate_group(policy: PolicySpec, tasks: Sequence[Task], keep_trace: bool,
                    threads: int | None, on_progress: ProgressCallback | None = None
                    ) -> list[EpisodeResult]:
    """The episodes of tasks that share an environment and its arguments, stepped together
    through the vector environment's public API: no autoreset, each step only the episodes
    still running (``step(actions, active=...)``), the episode's own end its only limit."""
    from gymnasium.vector import AutoresetMode

    from prs3_env.envs.vector import PRS3VectorEnv

    start = time.perf_counter()
    first = tasks[0]
    params = load_robot(first.env_kwargs.get("robot")).design()  # what the policy may know
    policies = [make_policy(policy, params) for _ in tasks]
    layout = policies[0].obs_layout
    shared = {k: v for k, v in first.env_kwargs.items() if k not in PER_ENV_KWARGS}
    per_env = {k: [t.env_kwargs[k] if k in t.env_kwargs else default
                   for t in tasks] for k, default in PER_ENV_KWARGS.items()
               if any(k in t.env_kwargs for t in tasks)}
    venv = gym.make_vec(first.env_id, num_envs=len(tasks), vectorization_mode="vector_entry_point",
                        reference=[t.reference for t in tasks], threads=threads,
                        autoreset_mode=AutoresetMode.DISABLED, max_episode_steps=None,
                        # a policy commands volts, whatever the task's id (as evaluate)
                        **{**shared, **per_env, **layout.env_kwargs(),
                           "action_scale": "volts"})
    vector = cast(PRS3VectorEnv, venv.unwrapped)
    if vector.obs_layout != layout:
        raise ValueError(f"{policy_name(policy)} reads another observation layout than "
                         f"{first.env_id} builds")
    n = len(tasks)
    obs, info = vector.reset(seed=[t.seed for t in tasks],
                             options={"perturbation": [t.perturbation for t in tasks]})
    rows: list[list[tuple]] = []
    for i, pol in enumerate(policies):
        if hasattr(pol, "reset"):
            pol.reset()
        rows.append([trace_row(info, i, reset=True)])
    running = np.ones(n, dtype=bool)
    failures = [""] * n
    desired = np.zeros((n, 3))
    planned = np.array([planned_steps(t, params.control_period) for t in tasks])
    taken = np.zeros(n, dtype=int)
    while running.any():
        for i in np.flatnonzero(running).tolist():
            action, _ = policies[i].predict(obs[i], deterministic=True)
            desired[i] = checked_volts(params, action)
        obs, _, terminated, truncated, info = vector.step(desired, active=running)
        for i in np.flatnonzero(running).tolist():
            rows[i].append(trace_row(info, i))
            if terminated[i]:
                failures[i] = info["failure"][i]
        ended = running & (terminated | truncated)
        taken[running] += 1
        running &= ~ended
        if on_progress is not None:
            on_progress(int(np.count_nonzero(running | ended))
                        + int(np.sum(np.maximum(planned[ended] - taken[ended], 0))),
                        int(np.count_nonzero(ended)))
    venv.close()
    wall = (time.perf_counter() - start) / n
    results = []
    for task, episode, failure in zip(tasks, rows, failures, strict=True):
        trace = trace_of(episode)
        results.append(EpisodeResult(policy_name(policy), task.name, task.seed,
                                     metrics(trace, task, failure, params),
                                     trace if keep_trace else None, wall))
    return results


def metrics(trace: Trace, task: Task, failure: str, params) -> dict[str, Any]:
    """The paper's per-actuator mean and RMS errors, and the rest (see the module doc).

    Joint errors are the encoders' (the paper's e = q - q_d, all its prototype could measure);
    the task-space errors are the true platform's (a robot as built is not where its drawing's
    kinematics of the encoders says), and ``true_rms_error_m`` the true sliders'.
    """
    e = trace.q_measured - trace.q_ref              # the paper's e = q - q_d, per slider
    pe = trace.pose - trace.pose_ref
    out: dict[str, Any] = {
        "failure": failure,
        "duration_s": float(trace.t[-1]),
        "mean_error_m": e.mean(axis=0).tolist(),
        "rms_error_m": np.sqrt(np.mean(e**2, axis=0)).tolist(),
        "true_rms_error_m": np.sqrt(np.mean((trace.q - trace.q_ref) ** 2, axis=0)).tolist(),
        "max_error_m": float(np.max(np.abs(e))),
        "heave_rms_m": float(np.sqrt(np.mean(pe[:, 0] ** 2))),
        "roll_rms_rad": float(np.sqrt(np.mean(pe[:, 1] ** 2))),
        "pitch_rms_rad": float(np.sqrt(np.mean(pe[:, 2] ** 2))),
        "saturation_fraction": float(np.mean(np.any(
            np.abs(trace.volts) >= params.dac_range - params.dac_lsb, axis=1))),
        "effort_rms_v": float(np.sqrt(np.mean(trace.volts**2))),
        # period-to-period change of the command: chatter, which effort's RMS does not show
        "effort_change_rms_v": float(np.sqrt(np.mean(np.diff(trace.volts, axis=0) ** 2)))
        if len(trace.volts) > 1 else 0.0,
        "oscillation_rms_m": oscillation_rms(e, params.control_period),
    }
    if isinstance(task.reference, PointToPoint) and task.reference.transition == 0.0:
        settle, steady = [], []
        for seg in task.reference.segments:
            inside = (trace.t >= seg.t_start - 1e-9) & (trace.t < seg.t_end - 1e-9)
            if seg.t_start == 0.0 or not np.any(inside):
                continue
            err = np.max(np.abs(e[inside]), axis=1)
            t_seg = trace.t[inside] - seg.t_start
            outside = np.flatnonzero(err > SETTLE_BAND)
            settled = t_seg[outside[-1] + 1] if len(outside) and outside[-1] + 1 < len(err) \
                else (0.0 if not len(outside) else math.inf)
            settle.append(float(settled))
            steady.append(float(err[-1]))
        out["settling_time_s"] = settle
        out["steady_state_error_m"] = steady
    return out


def _worker(args) -> EpisodeResult:
    policy, task, keep = args
    return evaluate(policy, task, keep)


EXECUTORS = ("vector", "process", "ray")


def run_comparison(policies: Sequence[PolicySpec], tasks: Sequence[Task],
                   workers: int | None = None,
                   keep_traces: bool = True, progress: bool | str = True,
                   executor: str = "vector", ray_address: str | None = None
                   ) -> list[EpisodeResult]:
    """Every policy on every task, in parallel; results in (policy, task) order.

    ``executor="vector"`` (default): in this process, each policy's episodes stepped together
    by the batched vector environment on ``workers`` threads (default: the cores)
    (:func:`evaluate_many`). ``executor="process"``: one episode per local process
    (``workers``, default: the cores). ``executor="ray"``: Ray tasks on the cluster at
    ``ray_address`` (``None``: start a local Ray instance with ``workers`` CPUs), for sweeps
    larger than one machine. Policies are names (or picklable factories), so that workers can
    build them. Every executor gives the same results. ``progress``: report the episodes and
    steps done on stderr (:class:`~experiments.progress.Progress`; a string names the phase).
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    jobs = [(p, t, keep_traces) for p in policies for t in tasks]
    workers = workers or os.cpu_count() or 1
    results: dict[int, EpisodeResult] = {}
    bar, steps = None, []
    if progress:  # the planned steps only for the display (reading a robot file costs ms)
        periods: dict[int, float] = {}
        for t in tasks:
            robot = t.env_kwargs.get("robot")
            if id(robot) not in periods:
                periods[id(robot)] = load_robot(robot).control_period
            steps.append(planned_steps(t, periods[id(robot)]))
        bar = Progress(progress if isinstance(progress, str) else "episodes",
                       len(policies) * sum(steps), len(jobs))

    def done(i: int) -> None:
        if bar is not None:
            bar.advance(steps[i % len(tasks)], 1)

    if executor == "vector":
        for j, policy in enumerate(policies):
            for k, result in enumerate(evaluate_many(
                    policy, tasks, keep_traces, workers,
                    None if bar is None else bar.advance)):
                results[j * len(tasks) + k] = result
    elif executor == "ray":
        results = _run_on_ray(jobs, workers, ray_address, done)
    elif workers == 1:
        for i, job in enumerate(jobs):
            results[i] = _worker(job)
            done(i)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_worker, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                done(futures[fut])
    if bar is not None:
        bar.close()
    return [results[i] for i in range(len(jobs))]


def _run_on_ray(jobs, workers: int, address: str | None,
                done: Callable[[int], None]) -> dict[int, EpisodeResult]:
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("executor='ray' needs Ray: pip install 'prs3[cluster]'") from exc
    if not ray.is_initialized():
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(_worker)
    refs = {remote.remote(job): i for i, job in enumerate(jobs)}
    results: dict[int, EpisodeResult] = {}
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            results[refs[ref]] = ray.get(ref)
            done(refs[ref])
    return results
