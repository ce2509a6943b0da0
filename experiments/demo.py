"""A short simulation of the robot that prints what it did (``prs3 simulate``, ``make simulate``).

The robot starts at home, holds there, then moves to a tilted pose under the paper's PD + gravity
compensation law (Table 2, eq. 19) as a policy in ``PRS3-PointToPoint-v0``. Everything goes
through the real signal chain: encoder counts -> slider positions -> forward kinematics ->
observation -> control law -> 12-bit DAC -> amplifiers -> MuJoCo plant.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, cast

import gymnasium as gym
import numpy as np

import baselines
import prs3_env  # noqa: F401  (registers the environments)
from experiments.harness import EpisodeResult, trace_of, trace_row
from prs3_env.references import PointToPoint
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

if TYPE_CHECKING:
    from prs3_env.envs.base import PRS3BaseEnv

SETTLE_BAND = 1e-3  # m


@dataclass(frozen=True)
class DemoResult:
    """Summary of :func:`run_demo` (SI units)."""

    target_pose: np.ndarray
    final_pose: np.ndarray
    final_error: np.ndarray          # slider position error at the end, from the encoders [m]
    settling_time: float             # first time all slider errors stay below 1 mm [s]
    max_constraint_violation: float  # worst loop-closure distance [m]
    max_voltage: float               # largest DAC output [V]
    simulated_time: float            # [s]
    wall_time: float                 # [s]
    failure: str = ""                # why the episode ended early ("": it ran its time)


def run_demo(robot: RobotParams | None = None, seconds: float = 3.0,
             target: tuple[float, float, float] | None = None, hold: float = 0.5,
             verbose: bool = True, plot: str | Path | None = None) -> DemoResult:
    """Hold at home for ``hold`` s, then PD + G to ``target`` (default: 30 mm up, 8 deg roll,
    -6 deg pitch); print a line every 0.25 s and return the summary.

    ``robot``: the robot simulated (default: the bundled robot as built); the controller knows
    its drawing, with the bundled identified model for the bundled drawing and the robot file's
    own model for any other. ``plot``: a PNG of the run (slider positions against the
    reference, and the volts, per slider).
    """
    robot = robot or RobotParams.default_as_built()
    params = robot.design()
    home = np.array(params.home_pose)
    goal = home + np.array([0.03, math.radians(8.0), math.radians(-6.0)]) if target is None \
        else np.asarray(target, dtype=float)
    reference = PointToPoint(poses=[tuple(home), tuple(goal)], hold=(hold, seconds - hold),
                             transition=0.0)
    env = gym.make("PRS3-PointToPoint-v0", robot=robot, reference=reference,
                   max_episode_steps=round(seconds / params.control_period))
    bundled = params.file_hash() == DynamicModel.default().params.file_hash()
    # the hand-picked, stiff gains: the tuned set trades stiffness for the protocol's delay
    # budget, and its PD+G stops within a dead zone wider than the demo's 1 mm band
    policy = baselines.make("pd_g", env=env, model=None if bundled else "truth", gains="hand")
    kp, kd = policy.gains["kp"], policy.gains["kd"]
    if verbose:
        frame_skip = cast("PRS3BaseEnv", env.unwrapped).frame_skip
        print(f"prs3 simulate: {params.name}")
        print(f"  home pose: heave {home[0] * 1e3:.1f} mm, level; target: heave "
              f"{goal[0] * 1e3:.1f} mm, roll {math.degrees(goal[1]):.1f} deg, pitch "
              f"{math.degrees(goal[2]):.1f} deg")
        print(f"  PD+G in joint space (Table 2): Kp {kp:.0f} N/m, Kd {kd:.0f} N s/m, gravity "
              f"from the {'identified' if bundled else 'robot file'} model; "
              f"{frame_skip} physics steps per "
              f"{params.control_period * 1e3:g} ms control period")
        print("   t [s]   heave [mm]  roll [deg]  pitch [deg]   volts [V]                   "
              "max |q - q_ref| [mm]")
    obs, info = env.reset(seed=0)
    policy.reset()
    rows = [trace_row(info, reset=True)]
    worst_gap, v_max, settled_at, k = 0.0, 0.0, math.nan, 0
    start = time.perf_counter()
    while True:
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        rows.append(trace_row(info))
        k += 1
        applied = info["voltage_applied"]
        v_max = max(v_max, float(np.max(np.abs(applied))))
        worst_gap = max(worst_gap, info["constraint_violation"])
        err = float(np.max(np.abs(info["q_measured"] - info["q_ref"])))
        if info["time"] > hold:
            if err < SETTLE_BAND and math.isnan(settled_at):
                settled_at = info["time"] - hold
            elif err >= SETTLE_BAND:
                settled_at = math.nan
        if verbose and k % 25 == 0:
            pose = info["pose"]
            print(f"  {info['time']:6.2f}  {pose[0] * 1e3:10.2f}  {math.degrees(pose[1]):10.3f}"
                  f"  {math.degrees(pose[2]):11.3f}   [{applied[0]:+.3f} {applied[1]:+.3f} "
                  f"{applied[2]:+.3f}]   {err * 1e3:8.3f}")
        if terminated or truncated:
            break
    wall = time.perf_counter() - start
    env.close()
    if plot is not None:
        from experiments.outputs import plot_joint_responses

        plot_joint_responses([EpisodeResult("pd_g", "simulate", 0, {}, trace_of(rows))],
                             "simulate", Path(plot))
    result = DemoResult(goal, info["pose"], info["q_measured"] - info["q_ref"], settled_at,
                        worst_gap, v_max, info["time"], wall,
                        info["failure"] if terminated else "")
    if verbose:
        print(f"  final slider errors: {np.array2string(result.final_error * 1e3, precision=3)} mm"
              f" (encoder resolution {params.encoder_resolution * 1e6:.2f} um)")
        print(f"  (PD+G leaves a static error from dry friction of about F_s / Kp = "
              f"{params.static_friction / kp * 1e3:.3f} mm, more on a stickier slider: the "
              "paper's dead-zone effect)")
        settled = ("never settled within 1 mm" if math.isnan(settled_at) else
                   f"settled within 1 mm after {settled_at:.2f} s")
        print(f"  {settled}; largest DAC output {v_max:.3f} V; worst loop-closure gap "
              f"{worst_gap * 1e6:.3f} um")
        print(f"  simulated {info['time']:.2f} s in {wall:.2f} s of wall time "
              f"({info['time'] / wall:.1f}x real time)")
        if result.failure:
            print(f"  ended early at t = {info['time']:.2f} s of {seconds:g} s: "
                  f"{result.failure}")
    return result
