"""Benchmarks of the kit: ``prs3 bench`` (``make bench``) prints and saves the figures.

Kinematics, dynamics, the controllers' ``predict``, the plant, the environments' throughput
(:mod:`experiments.speed`: the single and the vector environment against the raw physics of the
same model, MuJoCo's threaded rollout and Hopper-v5; resets), and the import times of the
packages the robot's PC loads. Each
figure is the median over repeats of the mean time per call, on random poses inside the
workspace (drawn in advance, so drawing is not timed). Results go to a JSON file with the
machine's description, so that figures from different machines can be told apart.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

import baselines
from experiments.speed import format_speed, run_speed_benchmark
from prs3_env.robot import kinematics
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams
from prs3_env.sim import Plant, SimOptions

TARGETS_US = {"inverse": 20.0, "forward": 100.0}


def _time_per_call(fn: Callable[[int], object], n: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean wall time of ``fn(i)`` for i in range(n) [s]."""
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(n):
            fn(i)
        samples.append((time.perf_counter() - start) / n)
    return statistics.median(samples)


def random_workspace_poses(params: RobotParams, n: int, seed: int = 0) -> np.ndarray:
    """``n`` task poses drawn uniformly in a box around home, kept if inside the workspace."""
    rng = np.random.default_rng(seed)
    home = np.array(params.home_pose)
    span = np.array([0.4 * params.stroke, 0.3, 0.3])
    out: list[np.ndarray] = []
    while len(out) < n:
        pose = home + rng.uniform(-span, span)
        if kinematics.workspace_check(params, pose).inside:
            out.append(pose)
    return np.array(out)


def run_benchmarks(params: RobotParams | None = None, n: int = 2000, repeats: int = 5,
                   plant_steps: int = 2000, env_steps: int = 3000,
                   threads: int | None = None) -> dict:
    """Time the kinematics, the plant and the environments (:mod:`experiments.speed`: single
    and vector environments against the raw physics, MuJoCo's threaded rollout and
    Hopper-v5, resets); returns a JSON-ready dictionary (times in us)."""
    params = params or RobotParams.default()
    poses = random_workspace_poses(params, n)
    qs = kinematics.inverse(params, poses)
    near = poses + 1e-3  # a warm start 1 mm / 1 mrad away, as from the previous control period
    res: dict[str, float] = {}
    res["inverse_us"] = 1e6 * _time_per_call(lambda i: kinematics.inverse(params, poses[i]),
                                             n, repeats)
    res["inverse_batch_us_per_pose"] = 1e6 * _time_per_call(
        lambda i: kinematics.inverse(params, poses), 1, repeats) / n
    res["forward_cold_us"] = 1e6 * _time_per_call(lambda i: kinematics.forward(params, qs[i]),
                                                  n, repeats)
    res["forward_warm_us"] = 1e6 * _time_per_call(
        lambda i: kinematics.forward(params, qs[i], guess=near[i]), n, repeats)
    res["forward_batch_us_per_pose"] = 1e6 * _time_per_call(
        lambda i: kinematics.forward(params, qs), 1, repeats) / n
    res["jacobian_us"] = 1e6 * _time_per_call(lambda i: kinematics.jacobian(params, poses[i]),
                                              n // 4, repeats)
    model = DynamicModel.from_params(params)
    qd = np.random.default_rng(2).uniform(-0.2, 0.2, size=qs.shape)
    m = min(n, 500)
    res["dynamics_terms_us"] = 1e6 * _time_per_call(
        lambda i: model.terms(qs[i], qd[i], poses[i]), m, repeats)
    res["dynamics_terms_with_forward_us"] = 1e6 * _time_per_call(
        lambda i: model.terms(qs[i], qd[i]), m, repeats)
    res["inverse_dynamics_batch_us_per_state"] = 1e6 * _time_per_call(
        lambda i: model.inverse_dynamics(qs[:m], qd[:m], qd[:m]), 1, repeats) / m
    res.update(controller_benchmark())
    res["sensing_stop_plan_ms"] = sensing_stop_benchmark()
    res["bridge_cycle_ms"] = bridge_cycle_benchmark(max(repeats // 2, 1))
    iters = [kinematics.forward_solve(params, q).iterations for q in qs[:200]]
    res["forward_cold_iterations_mean"] = float(np.mean(iters))
    worst = float(np.max(np.abs(kinematics.forward(params, qs) - poses)))
    res["forward_inverse_roundtrip_max_error"] = worst

    plant_figures = {}
    configurations = (("default_rk4_5ms", SimOptions()),
                      ("rk4_2ms", SimOptions(timestep=0.002, solref=(0.004, 1.0))),
                      ("implicitfast_2ms", SimOptions(timestep=0.002, solref=(0.004, 1.0),
                                                      integrator="implicitfast")))
    plants = {label: Plant(params, options) for label, options in configurations}
    rates: dict[str, list[float]] = {label: [] for label in plants}
    for _ in range(repeats):  # interleaved, so that every configuration sees the same load
        for label, plant in plants.items():
            plant.reset()
            volts = plant.gravity_voltage() + np.random.default_rng(1).uniform(
                -0.05, 0.05, size=(plant_steps // repeats, 3))
            start = time.perf_counter()
            for v in volts:
                plant.step(v)
            rates[label].append(len(volts) / (time.perf_counter() - start))
    for label, plant in plants.items():
        rate = statistics.median(rates[label])
        plant_figures[label] = {
            "control_steps_per_s": rate,
            "real_time_factor": rate * params.control_period,
            "physics_steps_per_control_step": plant.steps_per_period(),
        }
    return {
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "machine": platform.machine(), "cpus": os.cpu_count()},
        "poses": n, "repeats": repeats,
        "kinematics": res,
        "targets_us": TARGETS_US,
        "plant": plant_figures,
        "helpers": helper_start_benchmark(max(repeats // 2, 1)),
        "speed": run_speed_benchmark(steps=env_steps, rounds=repeats, threads=threads)
        if env_steps else None,
        "imports": import_benchmark(repeats=max(repeats // 2, 1)),
    }


def import_benchmark(repeats: int = 3) -> dict[str, dict]:
    """Import time [s] of the packages in a fresh interpreter (median over ``repeats``), against
    ``import numpy`` measured the same way, and whether MuJoCo or Gymnasium came along."""
    code = ("import sys, time; t = time.perf_counter(); import {m}; "
            "print(time.perf_counter() - t, 'mujoco' in sys.modules, "
            "'gymnasium' in sys.modules)")
    out = {}
    for module in ("numpy", "hw_bridge.loop", "baselines", "agents", "prs3_cli.main"):
        times: list[float] = []
        flags: Sequence[str] = ("", "")
        for _ in range(repeats):
            res = subprocess.run([sys.executable, "-c", code.format(m=module)],
                                 capture_output=True, text=True, check=True)
            value, *flags = res.stdout.split()
            times.append(float(value))
        out[module] = {"seconds": statistics.median(times), "loads_mujoco": flags[0] == "True",
                       "loads_gymnasium": flags[1] == "True"}
    return out


FIRST_MAKE_STAGES = ("import gymnasium, prs3_env", "import prs3_env.envs (numba, kernels' "
                     "modules)", "gym.make (the cached kernels' first load, MuJoCo model)",
                     "reset and one step")


def first_make_benchmark(env_id: str = "PRS3-Track-v0", repeats: int = 3) -> dict[str, Any]:
    """The first ``gymnasium.make(env_id)`` of a fresh process [s] (median over ``repeats``
    fresh interpreters, after one that warms the kernel cache), split into
    :data:`FIRST_MAKE_STAGES`."""
    code = ("import time; t0 = time.perf_counter(); import gymnasium as gym, prs3_env; "
            "t1 = time.perf_counter(); import prs3_env.envs.base; t2 = time.perf_counter(); "
            f"e = gym.make({env_id!r}); t3 = time.perf_counter(); e.reset(seed=0); "
            "e.step(e.action_space.sample() * 0); t4 = time.perf_counter(); "
            "print(t1 - t0, t2 - t1, t3 - t2, t4 - t3)")
    runs = []
    for i in range(repeats + 1):
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True)
        if i:  # the first fills the kernel cache if it was empty
            runs.append([float(v) for v in res.stdout.split()])
    stages = {name: statistics.median(r[j] for r in runs)
              for j, name in enumerate(FIRST_MAKE_STAGES)}
    return {"env_id": env_id, "repeats": repeats, "stages_s": stages,
            "first_make_s": statistics.median(sum(r[:3]) for r in runs)}


def format_first_make(report: dict[str, Any]) -> str:
    lines = [f"first gym.make({report['env_id']!r}) of a fresh process, seconds (median of "
             f"{report['repeats']}): {report['first_make_s']:.2f}"]
    lines += [f"  {name:62s} {value:6.2f}" for name, value in report["stages_s"].items()]
    return "\n".join(lines)


def _median_time(fn: Callable[[], object], samples: int) -> float:
    """Median wall time of one call of ``fn`` over ``samples`` calls [s]."""
    times = []
    for _ in range(samples):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def controller_benchmark(samples: int = 1000) -> dict[str, float]:
    """Median time of one ``predict`` of each of the paper's nine controllers and of the
    shipped agent file (its Paden-Panja baseline plus the network in numpy) [us]; the agent's
    network alone [us]; loading the agent file (``agents.load``: reading, checking, building)
    [ms]."""
    import gymnasium as gym

    import agents

    env = gym.make("PRS3-Track-v0")
    obs, _ = env.reset(seed=0)
    out = {}
    for name in baselines.NAMES:
        ctl = baselines.make(name, env=env)
        out[f"predict_{name}_us"] = 1e6 * _median_time(partial(ctl.predict, obs), samples)
    agent = agents.load()
    out["predict_rl_agent_us"] = 1e6 * _median_time(lambda: agent.predict(obs), samples)
    out["agent_network_us"] = 1e6 * _median_time(
        lambda: agent.actor(agent.normalizer(obs)), samples)
    out["agent_load_ms"] = 1e3 * _median_time(agents.load, 5)
    env.close()
    return out


def sensing_stop_benchmark(repeats: int = 20) -> float:
    """Median time [ms] to plan a sensing stop (:class:`hw_bridge.stopping.SensingStop`: its
    steps on the friction model across the tolerance), which the loop does inside the period
    of the fault, from home at rest."""
    from hw_bridge.motion import MotionConfig, model_for
    from hw_bridge.stopping import SensingStop

    params = RobotParams.default()
    model = model_for(params)
    q = kinematics.inverse(params, params.home_pose)
    hold = model.force_to_volts(model.gravity(q))
    config = MotionConfig()
    return 1e3 * _median_time(lambda: SensingStop(model, config, q, np.zeros(3), hold), repeats)


def bridge_cycle_benchmark(runs: int = 3) -> float:
    """Median wall time [ms] of one cycle of the bridge's loop on the emulated cards in this
    process: the kill sweep's run without a kill (Paden-Panja, a rise, 1 s of tracking and the
    landing: 830 cycles of the loop, its checks, predictions, log and the plant's period)."""
    from experiments.kill_sweep import schedule

    schedule(duration=0.1)  # the kernels' first calls
    times, cycles = [], 0
    for _ in range(runs):
        start = time.perf_counter()
        cycles = len(schedule())
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times) / cycles


_HELPER_STARTS = """
import json, os, statistics, sys, time
from hw_bridge.card_server import EmulatorSpec, start_card_server, stop_card_server
from hw_bridge.motion import rest_pose
from prs3_env.robot.params import RobotParams

def main():
    p = RobotParams.default()
    spec = EmulatorSpec(p.to_toml_string(), tuple(float(x) for x in rest_pose(p)), {})
    times = []
    for _ in range(int(sys.argv[1]) + 1):
        start = time.perf_counter()
        process, address = start_card_server(spec)
        times.append(time.perf_counter() - start)
        stop_card_server(process, address)
    print(json.dumps({"first_s": times[0], "next_s": statistics.median(times[1:])}))

if __name__ == "__main__":
    main()
"""


def helper_start_benchmark(repeats: int = 3) -> dict[str, dict[str, float]]:
    """Wall time [s] from starting one of the bridge's helper processes (a card server) to its
    being ready, in a fresh interpreter, by each start method (:mod:`hw_bridge.processes`):
    the first helper (with the fork server: its own start and preload) and the median of the
    ``repeats`` after it."""
    from hw_bridge.processes import START_VARIABLE

    out = {}
    for method in ("spawn", "forkserver"):
        res = subprocess.run([sys.executable, "-c", _HELPER_STARTS, str(repeats)],
                             capture_output=True, text=True, check=True,
                             env={**os.environ, START_VARIABLE: method})
        out[method] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def format_report(report: dict) -> str:
    k = report["kinematics"]
    lines = [
        "kinematics (one pose per call unless 'batch'), microseconds:",
        f"  inverse               {k['inverse_us']:8.2f}   (target < {TARGETS_US['inverse']:g})",
        f"  inverse, batch        {k['inverse_batch_us_per_pose']:8.2f}   per pose",
        f"  forward, cold start   {k['forward_cold_us']:8.2f}   "
        f"(target < {TARGETS_US['forward']:g};"
        f" {k['forward_cold_iterations_mean']:.1f} Newton steps)",
        f"  forward, warm start   {k['forward_warm_us']:8.2f}",
        f"  forward, batch        {k['forward_batch_us_per_pose']:8.2f}   per pose",
        f"  jacobian              {k['jacobian_us']:8.2f}",
        f"  forward(inverse(x)) - x, worst: {k['forward_inverse_roundtrip_max_error']:.2e}",
        "dynamics (ground-truth model), microseconds:",
        f"  M, C qd, G of one state   {k['dynamics_terms_us']:8.1f}   (pose known; target "
        "< 100)",
        f"  the same with forward     {k['dynamics_terms_with_forward_us']:8.1f}",
        f"  inverse dynamics, batch   {k['inverse_dynamics_batch_us_per_state']:8.1f}   per state",
        "controllers, median predict, microseconds (Paden-Panja target < 100):",
        *(f"  {key[8:-3]:26s} {value:8.1f}" for key, value in k.items()
          if key.startswith("predict_")),
        f"  (rl_agent: the shipped agent file; its network alone {k['agent_network_us']:.1f},"
        f" loading the file {k['agent_load_ms']:.1f} ms)",
        "the bridge, milliseconds:",
        f"  a sensing stop's plan (inside the period of the fault)"
        f" {k['sensing_stop_plan_ms']:6.2f}",
        f"  one cycle of the loop on the emulated cards (a 10 ms period)"
        f" {k['bridge_cycle_ms']:6.2f}",
        *(f"  a helper process ready, {method:10s}: first {fig['first_s'] * 1e3:7.0f}, "
          f"next {fig['next_s'] * 1e3:6.0f}" for method, fig in report["helpers"].items()),
        "plant (MuJoCo, one control period = 10 ms of simulated time per step):",
    ]
    for label, fig in report["plant"].items():
        lines.append(f"  {label:17s} {fig['control_steps_per_s']:8.0f} steps/s  "
                     f"({fig['real_time_factor']:.0f}x real time, "
                     f"{fig['physics_steps_per_control_step']} physics steps each)")
    if report.get("speed"):
        lines.extend(format_speed(report["speed"]))
    if report.get("imports"):
        lines.append("imports in a fresh interpreter, seconds (median):")
        for module, fig in report["imports"].items():
            extra = [name for name, key in (("mujoco", "loads_mujoco"),
                                            ("gymnasium", "loads_gymnasium")) if fig[key]]
            lines.append(f"  import {module:24s} {fig['seconds']:6.3f}"
                         + (f"   (loads {', '.join(extra)})" if extra else ""))
    return "\n".join(lines)


def save_report(report: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    return path
