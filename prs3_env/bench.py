"""Benchmarks of the kinematics and the plant: ``prs3 bench`` prints and saves the figures.

Each figure is the median over repeats of the mean time per call, on random poses inside the
workspace (drawn in advance, so drawing is not timed). Results go to a JSON file with the
machine's description, so that figures from different machines can be told apart.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from prs3_env import kinematics
from prs3_env.model_builder import SimOptions
from prs3_env.params import RobotParams
from prs3_env.plant import Plant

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
                   plant_steps: int = 2000) -> dict:
    """Time the kinematics and the plant; returns a JSON-ready dictionary (times in us)."""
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
    iters = [kinematics.forward_solve(params, q).iterations for q in qs[:200]]
    res["forward_cold_iterations_mean"] = float(np.mean(iters))
    worst = float(np.max(np.abs(kinematics.forward(params, qs) - poses)))
    res["forward_inverse_roundtrip_max_error"] = worst

    plant_figures = {}
    for label, options in (("rk4_2ms", SimOptions()),
                           ("implicitfast_2ms", SimOptions(integrator="implicitfast"))):
        plant = Plant(params, options)
        volts = plant.gravity_voltage() + np.random.default_rng(1).uniform(
            -0.05, 0.05, size=(plant_steps, 3))
        start = time.perf_counter()
        for v in volts:
            plant.step(v)
        elapsed = time.perf_counter() - start
        plant_figures[label] = {
            "control_steps_per_s": plant_steps / elapsed,
            "real_time_factor": plant_steps * params.control_period / elapsed,
            "physics_steps_per_control_step": plant.n_substeps,
        }
    return {
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "machine": platform.machine(), "cpus": os.cpu_count()},
        "poses": n, "repeats": repeats,
        "kinematics": res,
        "targets_us": TARGETS_US,
        "plant": plant_figures,
    }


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
        "plant (MuJoCo, one control period = 10 ms of simulated time per step):",
    ]
    for label, fig in report["plant"].items():
        lines.append(f"  {label:17s} {fig['control_steps_per_s']:8.0f} steps/s  "
                     f"({fig['real_time_factor']:.0f}x real time, "
                     f"{fig['physics_steps_per_control_step']} physics steps each)")
    return "\n".join(lines)


def save_report(report: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    return path
