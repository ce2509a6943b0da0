"""A short simulation of the robot that prints what it did (the kit's first main job).

The robot starts at home, holds there on its gravity-balancing voltages, then moves to a tilted
pose under the paper's PD + gravity-compensation law (Table 2, eq. 19) in joint space. Everything
goes through the real signal chain: encoder counts -> slider positions -> forward kinematics ->
control law -> 12-bit DAC -> amplifiers -> MuJoCo plant.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from prs3_env import kinematics, sensors
from prs3_env.params import RobotParams
from prs3_env.plant import Plant, gravity_forces


@dataclass(frozen=True)
class DemoResult:
    """Summary of :func:`run_demo` (SI units)."""

    target_pose: np.ndarray
    final_pose: np.ndarray
    final_error: np.ndarray          # slider position error at the end [m]
    settling_time: float             # first time all slider errors stay below 1 mm [s]
    max_constraint_violation: float  # worst loop-closure distance [m]
    max_voltage: float               # largest DAC output [V]
    simulated_time: float            # [s]
    wall_time: float                 # [s]


def run_demo(params: RobotParams | None = None, seconds: float = 3.0,
             target: tuple[float, float, float] | None = None, verbose: bool = True
             ) -> DemoResult:
    """Hold at home for 0.5 s, then PD + G to ``target`` (default: 30 mm up, 8 deg roll, -6 deg
    pitch); print a line every 0.25 s and return the summary."""
    params = params or RobotParams.default()
    plant = Plant(params)
    home = np.array(params.home_pose)
    goal = home + np.array([0.03, math.radians(8.0), math.radians(-6.0)]) if target is None \
        else np.asarray(target, dtype=float)
    q_goal = kinematics.inverse(params, goal)
    # PD gains for a closed-loop bandwidth of 30 rad/s, critically damped, on the slider's
    # effective mass (reflected rotor inertia dominates it).
    m_eff = params.reflected_inertia + params.carriage_mass + params.rod_mass \
        + params.platform_mass / 3.0
    omega, zeta = 30.0, 1.0
    kp = m_eff * omega**2 / params.force_per_volt                                   # V/m
    kd = max(2.0 * zeta * omega * m_eff - params.viscous_friction, 0.0) / params.force_per_volt
    q_offset = plant.q  # homing: counters reset with the sliders at home
    counts = sensors.position_to_counts(params, plant.q, q_offset)
    q_meas = sensors.counts_to_position(params, counts, q_offset)
    pose_est = home.copy()
    qd_est = np.zeros(3)
    dt = params.control_period
    steps = round(seconds / dt)
    hold_steps = round(0.5 / dt)
    worst_gap, v_max, settled_at = 0.0, 0.0, math.nan
    if verbose:
        print(f"prs3 simulate: {params.name}")
        print(f"  home pose: heave {home[0] * 1e3:.1f} mm, level; target: heave "
              f"{goal[0] * 1e3:.1f} mm, roll {math.degrees(goal[1]):.1f} deg, pitch "
              f"{math.degrees(goal[2]):.1f} deg")
        print(f"  PD+G in joint space: Kp {kp:.1f} V/m, Kd {kd:.2f} V s/m; "
              f"{plant.n_substeps} physics steps of {plant.options.timestep * 1e3:g} ms per "
              f"{dt * 1e3:g} ms control period")
        print("   t [s]   heave [mm]  roll [deg]  pitch [deg]   volts [V]                   "
              "max |q - q_ref| [mm]")
    start = time.perf_counter()
    for k in range(steps):
        q_ref = home if k < hold_steps else goal
        q_des = kinematics.inverse(params, q_ref)
        pose_est = kinematics.forward(params, q_meas, guess=pose_est)
        force = gravity_forces(params, pose_est)
        volts = force / params.force_per_volt - kp * (q_meas - q_des) - kd * qd_est
        applied = sensors.dac_output(params, volts)
        v_max = max(v_max, float(np.max(np.abs(applied))))
        worst_gap = max(worst_gap, plant.step(applied))
        counts = sensors.position_to_counts(params, plant.q, q_offset)
        q_new = sensors.counts_to_position(params, counts, q_offset)
        qd_est = 0.7 * qd_est + 0.3 * (q_new - q_meas) / dt  # filtered difference
        q_meas = q_new
        err = float(np.max(np.abs(plant.q - q_goal)))
        tracking = float(np.max(np.abs(plant.q - q_des)))
        if k >= hold_steps:
            if err < 1e-3 and math.isnan(settled_at):
                settled_at = plant.time - 0.5
            elif err >= 1e-3:
                settled_at = math.nan
        if verbose and (k + 1) % 25 == 0:
            pose = plant.pose()
            print(f"  {plant.time:6.2f}  {pose[0] * 1e3:10.2f}  {math.degrees(pose[1]):10.3f}  "
                  f"{math.degrees(pose[2]):11.3f}   [{applied[0]:+.3f} {applied[1]:+.3f} "
                  f"{applied[2]:+.3f}]   {tracking * 1e3:8.3f}")
    wall = time.perf_counter() - start
    result = DemoResult(goal, plant.pose(), plant.q - q_goal, settled_at, worst_gap, v_max,
                        plant.time, wall)
    if verbose:
        print(f"  final slider errors: {np.array2string(result.final_error * 1e3, precision=3)} mm"
              f" (encoder resolution {params.encoder_resolution * 1e6:.2f} um)")
        print(f"  (PD+G leaves a static error from Coulomb friction of up to F_c / Kp = "
              f"{params.coulomb_friction / (kp * params.force_per_volt) * 1e3:.3f} mm: the "
              "paper's dead-zone effect)")
        print(f"  settled within 1 mm after {settled_at:.2f} s; largest DAC output "
              f"{v_max:.3f} V; worst loop-closure gap {worst_gap * 1e6:.3f} um")
        print(f"  simulated {plant.time:.2f} s in {wall:.2f} s of wall time "
              f"({plant.time / wall:.1f}x real time)")
    return result
