"""Throughput of the environments against the physics they run, and against Gymnasium's Hopper.

What ``prs3 bench`` reports under ``speed`` (``docs/benchmarks.md``), measured in one run, in
rounds that interleave every configuration so that all of them see the same machine load (the
figures are medians over the rounds):

* the single environment (``gym.make("PRS3-Track-v0")``) in steps/s, against the raw physics of
  its own model (``mj_step`` over a control period's physics steps, from Python, with the
  amplifier currents the same actions ask for: the same kind of motion) and against
  ``Hopper-v5`` driven the same way; the raw physics held still at the home pose is reported too
  (a robot at rest costs MuJoCo's constraint solver less than a moving one);
* the batched vector environment's aggregate steps/s at N = 1, 8, 32, against MuJoCo's own
  threaded ``mujoco.rollout`` of N copies of the same model on the same number of threads, one
  control period (the period's physics steps) per call, with those currents: the physics bound
  of a vector environment;
* the time of a reset (median over the rounds' resets, each after an episode of steps);
* how well the machine runs ``threads`` threads at once now: a compiled loop that holds no GIL,
  on one thread and then the same work on each of ``threads`` threads (1.0: no gain, ``threads``:
  every core free). A shared machine whose other cores are busy cannot give a vector
  environment, nor MuJoCo's rollout, more than that factor over one core.

Actions are drawn in advance: the gravity hold of the home pose plus uniform noise of +-0.2 V
(Hopper: uniform +-0.2 on its own action scale), so that episodes last.
"""

from __future__ import annotations

import os
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import gymnasium as gym
import mujoco
import mujoco.rollout
import numba
import numpy as np

import prs3_env  # noqa: F401  (registers the environments)
from prs3_env.envs.base import PRS3BaseEnv
from prs3_env.envs.vector import PRS3VectorEnv
from prs3_env.robot import sensors

VECTOR_SIZES = (1, 8, 32)
ACTION_NOISE = 0.2  # V (Hopper: its action units)


class _Loop:
    """One configuration: ``run(steps)`` times ``steps`` of it and returns the rate [/s]."""

    def __init__(self, run: Callable[[int], float]) -> None:
        self.run = run
        self.rates: list[float] = []


def _single_env(env_id: str, seed: int, resets: list[float], gaps: list[float]) -> _Loop:
    env = gym.make(env_id)
    env.reset(seed=seed)
    u = cast(PRS3BaseEnv, env.unwrapped)
    hold = u.plant.gravity_voltage()
    rng = np.random.default_rng(seed)
    clock = time.perf_counter

    def run(steps: int) -> float:
        actions = (hold + rng.uniform(-ACTION_NOISE, ACTION_NOISE, (steps, 3))).astype(
            np.float32)
        spent = 0.0
        worst = 0.0
        for a in actions:
            t0 = clock()
            _, _, terminated, truncated, info = env.step(a)
            spent += clock() - t0
            worst = max(worst, info["constraint_violation"])
            if terminated or truncated:
                t0 = clock()
                env.reset()
                resets.append(clock() - t0)
        gaps.append(worst)
        t0 = clock()
        env.reset()  # each round ends with a reset after an episode's worth of steps
        resets.append(clock() - t0)
        return steps / spent

    return _Loop(run)


@dataclass
class _Recording:
    """A plant's physics over control periods driven by the benchmark's actions: the state it
    started from and, per physics step, its length [s], the amplifier currents (``ctrl``) [A]
    and the sliders' dry-friction levels [N] the drives set: the very inputs of its
    ``mj_step`` calls, so that replaying them repeats its motion bit for bit."""

    start: np.ndarray
    lengths: np.ndarray     # (periods, steps per period)
    ctrl: np.ndarray        # (periods, steps per period, 3)
    friction: np.ndarray    # (periods, steps per period, 3)


def _record(env: PRS3BaseEnv, periods: int, seed: int) -> _Recording:
    """What ``periods`` control periods of the environment's plant feed ``mj_step``."""
    plant = env.plant
    rng = np.random.default_rng(seed)
    volts = sensors.dac_output(env.params, plant.gravity_voltage() + rng.uniform(
        -ACTION_NOISE, ACTION_NOISE, (periods, 3)))
    plant.reset()
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    start = np.zeros(mujoco.mj_stateSize(plant.model, spec))
    mujoco.mj_getState(plant.model, plant.data, start, spec)
    lengths = plant.step_lengths(env.compute_delay)
    first = plant.steps_per_period(env.compute_delay) - plant.options.steps_of(
        plant.period - env.compute_delay) if env.compute_delay > 0.0 else 0
    n = len(lengths)
    ctrl, friction = np.zeros((periods, n, 3)), np.zeros((periods, n, 3))
    previous = np.zeros(3)
    for k in range(periods):
        for j, h in enumerate(lengths):
            plant.advance(previous if j < first else volts[k], h)
            ctrl[k, j] = plant.data.ctrl[:3]
            friction[k, j] = plant.model.dof_frictionloss[0:6:2]
        previous = volts[k]
    return _Recording(start, np.tile(lengths, (periods, 1)), ctrl, friction)


def _raw_physics(env_id: str, seed: int, steps: int) -> _Loop:
    """``mj_step`` from Python with the inputs the environment's own plant gave it over
    ``steps`` periods of the benchmark's actions (:class:`_Recording`), on its model."""
    env = cast(PRS3BaseEnv, gym.make(env_id).unwrapped)
    env.reset(seed=seed)
    rec = _record(env, steps, seed)
    model, data = env.plant.model, env.plant.data
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    friction = model.dof_frictionloss[0:6:2]

    def run(periods: int) -> float:
        mujoco.mj_setState(model, data, rec.start, spec)
        ctrl, opt = data.ctrl, model.opt
        lengths, currents, levels = rec.lengths.tolist(), rec.ctrl, rec.friction
        t0 = time.perf_counter()
        for k in range(min(periods, len(lengths))):
            for j, h in enumerate(lengths[k]):
                ctrl[:] = currents[k, j]
                friction[:] = levels[k, j]
                opt.timestep = h
                mujoco.mj_step(model, data)
        return min(periods, len(lengths)) / (time.perf_counter() - t0)

    return _Loop(run)


def _raw_physics_at_rest(env_id: str, seed: int) -> _Loop:
    """``mj_step`` from Python holding the robot still at home (the gravity hold's currents):
    what the raw figure was before it replayed the motion (a robot at rest costs MuJoCo's
    constraint solver less)."""
    env = cast(PRS3BaseEnv, gym.make(env_id).unwrapped)
    env.reset(seed=seed)
    plant = env.plant
    lengths = plant.step_lengths(env.compute_delay)
    model, data = plant.model, plant.data
    currents = plant.gravity_voltage() * np.asarray(env.robot.leg_values("amplifier_gain"))

    def run(steps: int) -> float:
        plant.reset()
        data.ctrl[:] = currents
        t0 = time.perf_counter()
        for _ in range(steps):
            for h in lengths:
                model.opt.timestep = h
                mujoco.mj_step(model, data)
        return steps / (time.perf_counter() - t0)

    return _Loop(run)


def _hopper(seed: int) -> _Loop | None:
    try:
        env = gym.make("Hopper-v5")
    except Exception:  # noqa: BLE001  (Gymnasium's MuJoCo extra not installed)
        return None
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    assert shape is not None
    clock = time.perf_counter

    def run(steps: int) -> float:
        actions = rng.uniform(-ACTION_NOISE, ACTION_NOISE, (steps, *shape)).astype(np.float32)
        spent = 0.0
        for a in actions:
            t0 = clock()
            _, _, terminated, truncated, _ = env.step(a)
            spent += clock() - t0
            if terminated or truncated:
                env.reset()
        return steps / spent

    return _Loop(run)


def _vector_env(env_id: str, n: int, threads: int, seed: int) -> _Loop:
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                        threads=threads)
    venv.reset(seed=seed)
    vector = cast(PRS3VectorEnv, venv.unwrapped)
    hold = vector.plants[0].gravity_voltage()
    rng = np.random.default_rng(seed)

    def run(steps: int) -> float:
        calls = max(steps // n, 1)
        actions = (hold + rng.uniform(-ACTION_NOISE, ACTION_NOISE, (calls, n, 3))).astype(
            np.float32)
        t0 = time.perf_counter()
        for a in actions:
            venv.step(a)
        return n * calls / (time.perf_counter() - t0)

    return _Loop(run)


def _rollout(env_id: str, n: int, threads: int, seed: int, rec: _Recording) -> _Loop:
    """``mujoco.rollout`` of n copies of the environment's model on ``threads`` threads, one
    control period per call (each call starts from the states the last one ended in), with
    the currents of the environment's own motion (:class:`_Recording`)."""
    envs = [cast(PRS3BaseEnv, gym.make(env_id).unwrapped) for _ in range(n)]
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    models = [env.plant.model for env in envs]
    nstep = rec.ctrl.shape[1]
    for m in models:
        m.opt.timestep = float(rec.lengths[0, -1])
        m.dof_frictionloss[0:6:2] = rec.friction.mean(axis=(0, 1))
    datas = [mujoco.MjData(models[0]) for _ in range(max(threads, 1))]
    start = np.tile(rec.start, (n, 1))
    out = np.zeros((n, nstep, start.shape[1]))
    pool = mujoco.rollout.Rollout(nthread=threads if threads > 1 else 0)

    def run(steps: int) -> float:
        calls = max(steps // n, 1)
        controls = np.repeat(rec.ctrl[np.arange(calls) % len(rec.ctrl)][:, None], n, axis=1)
        state = start.copy()
        t0 = time.perf_counter()
        for k in range(calls):
            pool.rollout(models, datas, state, controls[k], nstep=nstep, state=out,
                         skip_checks=True)
            state = out[:, -1]
        return n * calls / (time.perf_counter() - t0)

    return _Loop(run)


@numba.njit(nogil=True)
def _busy(n: int) -> float:  # pragma: no cover
    total = 0.0
    for i in range(n):
        total += (i % 7) * 1e-9
    return total


def thread_scaling(threads: int, seconds: float = 0.3) -> float:
    """How many times one thread's work ``threads`` threads did in the same time."""
    _busy(10)
    n = 1_000_000
    t0 = time.perf_counter()
    _busy(n)
    n = max(int(n * seconds / max(time.perf_counter() - t0, 1e-9)), n)
    t0 = time.perf_counter()
    _busy(n)
    one = time.perf_counter() - t0
    workers = [threading.Thread(target=_busy, args=(n,)) for _ in range(threads)]
    t0 = time.perf_counter()
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    return threads * one / (time.perf_counter() - t0)


def run_speed_benchmark(env_id: str = "PRS3-Track-v0", steps: int = 3000, rounds: int = 5,
                        threads: int | None = None, sizes: tuple[int, ...] = VECTOR_SIZES,
                        seed: int = 0) -> dict[str, Any]:
    """The figures of the module's docstring; ``steps`` per round and configuration."""
    threads = threads or os.cpu_count() or 1
    resets: list[float] = []
    gaps: list[float] = []
    raw = _raw_physics(env_id, seed, steps)
    loops: dict[str, _Loop | None] = {
        "single_env": _single_env(env_id, seed, resets, gaps),
        "raw_physics": raw,
        "raw_physics_at_rest": _raw_physics_at_rest(env_id, seed),
        "hopper_v5": _hopper(seed),
    }
    recording = _record(cast(PRS3BaseEnv, gym.make(env_id).unwrapped), steps, seed)
    for n in sizes:
        loops[f"vector_{n}"] = _vector_env(env_id, n, threads, seed)
        loops[f"rollout_{n}"] = _rollout(env_id, n, threads, seed, recording)
    for loop in loops.values():  # warm up: compilation, caches
        if loop is not None:
            loop.run(max(steps // 20, max(sizes)))
    resets.clear()
    for _ in range(rounds):
        for loop in loops.values():
            if loop is not None:
                loop.rates.append(loop.run(steps))
    rate = {name: statistics.median(loop.rates) for name, loop in loops.items()
            if loop is not None}
    scaling = thread_scaling(threads)
    single = rate["single_env"]
    out: dict[str, Any] = {
        "env_id": env_id, "steps_per_round": steps, "rounds": rounds, "threads": threads,
        "thread_scaling": scaling,
        "rates_per_s": rate,
        "single_env": {
            "steps_per_s": single,
            "raw_physics_periods_per_s": rate["raw_physics"],
            "overhead_vs_raw_physics": rate["raw_physics"] / single,
            "raw_physics_at_rest_periods_per_s": rate["raw_physics_at_rest"],
            "overhead_vs_raw_physics_at_rest": rate["raw_physics_at_rest"] / single,
            "hopper_v5_steps_per_s": rate.get("hopper_v5"),
            "ratio_to_hopper_v5": single / rate["hopper_v5"] if "hopper_v5" in rate else None,
            "worst_constraint_violation_m": max(gaps),
        },
        "vector_env": [{
            "num_envs": n, "steps_per_s": rate[f"vector_{n}"],
            "rollout_periods_per_s": rate[f"rollout_{n}"],
            "ratio_to_rollout": rate[f"vector_{n}"] / rate[f"rollout_{n}"],
            "ratio_to_single_env": rate[f"vector_{n}"] / single,
        } for n in sizes],
        "reset_ms": {"median": 1e3 * statistics.median(resets),
                     "p90": 1e3 * float(np.percentile(resets, 90)), "count": len(resets)},
    }
    return out


def format_speed(report: dict[str, Any]) -> list[str]:
    """The speed figures as the lines ``prs3 bench`` prints."""
    s = report["single_env"]
    lines = [f"{report['env_id']}: throughput ({report['rounds']} rounds of "
             f"{report['steps_per_round']} steps, interleaved; {report['threads']} threads, "
             f"which run {report['thread_scaling']:.2f}x one thread's compute now):",
             f"  single environment   {s['steps_per_s']:8.0f} steps/s",
             f"  raw mj_step          {s['raw_physics_periods_per_s']:8.0f} control periods/s"
             f"   (single environment overhead {s['overhead_vs_raw_physics']:.2f}x)",
             f"  raw mj_step at rest  {s['raw_physics_at_rest_periods_per_s']:8.0f} control "
             f"periods/s   (overhead {s['overhead_vs_raw_physics_at_rest']:.2f}x)"]
    if s["hopper_v5_steps_per_s"]:
        lines.append(f"  Hopper-v5            {s['hopper_v5_steps_per_s']:8.0f} steps/s"
                     f"   (single environment / Hopper-v5 = {s['ratio_to_hopper_v5']:.2f})")
    else:
        lines.append("  Hopper-v5            not installed (pip install 'gymnasium[mujoco]')")
    for v in report["vector_env"]:
        lines.append(f"  vector N={v['num_envs']:<3d}         {v['steps_per_s']:8.0f} steps/s"
                     f"   rollout bound {v['rollout_periods_per_s']:.0f}/s: "
                     f"{v['ratio_to_rollout']:.2f}x of it; {v['ratio_to_single_env']:.2f}x "
                     "the single environment")
    r = report["reset_ms"]
    lines.append(f"  reset                {r['median']:8.3f} ms median ({r['p90']:.3f} ms p90, "
                 f"{r['count']} resets)")
    return lines
