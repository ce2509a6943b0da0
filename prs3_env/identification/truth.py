"""A model's force error against a simulated robot's truth: what no lab can measure, and what a
simulator knows exactly.

On the real robot a model is validated against the voltage it was driven with, through motion
estimated from quantised encoders (:mod:`~prs3_env.identification.validation`). On the virtual
robot the truth is at hand: the sliders' exact positions, velocities and mean accelerations
over every period, and the current each amplifier actually delivered (both DAC values of the
period, the bus-voltage headroom and the current limits included). :func:`force_error` drives a
run on a simulated robot, evaluates a model at the true motion and compares its force with the
true one.

Forces are in the model's units: newtons at the drawing's force per volt, i.e. the voltage a
model-based controller would command, times ``force_per_volt``. The true force of a period is
``I_mean / gain_i * force_per_volt``, with ``I_mean`` the amplifier's mean output current and
``gain_i`` that leg's actual amplifier gain: the command that produced the motion, wherever the
amplifier delivered what it was told.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from prs3_env.envs.base import DEFAULT_COMPUTE_DELAY
from prs3_env.envs.track_v0 import PRS3TrackEnv
from prs3_env.identification.recording import ExcitationTracker
from prs3_env.references import Reference, periods_in
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams
from prs3_env.sim import SimOptions


@dataclass(frozen=True)
class TrueMotion:
    """A run's true motion and forces, one row per control period (SI units).

    ``q``, ``qd``: the sliders' mean position [m] and velocity [m/s] over the period, in the
    encoder frame (what the drawing's kinematics calls the sliders' positions once homed);
    ``qdd``: their mean acceleration [m/s^2]; ``force``: the true force [N] in model units
    (see the module docstring); ``volts``: the DAC's output of the period [V].
    """

    t: NDArray
    q: NDArray
    qd: NDArray
    qdd: NDArray
    force: NDArray
    volts: NDArray


@dataclass(frozen=True)
class ForceError:
    """A model's force against the truth on a run (N, per slider; relative figures of RMS)."""

    truth: TrueMotion
    predicted: NDArray          # N, the model at the true motion
    rms_error: NDArray          # N per slider
    relative_rms_error: float   # of the true force's RMS, all samples and sliders
    relative_rms_error_moving: float  # on samples with every slider faster than min_speed
    max_error: float            # N, largest over samples and sliders

    def summary(self) -> dict[str, float | list[float]]:
        """The figures as plain numbers (for JSON)."""
        return {"rms_error_n": self.rms_error.tolist(),
                "relative_rms_error": self.relative_rms_error,
                "relative_rms_error_moving": self.relative_rms_error_moving,
                "max_error_n": self.max_error,
                "true_force_rms_n": float(np.sqrt(np.mean(self.truth.force ** 2)))}


def record_truth(plant_params: RobotParams, reference: Reference, *,
                 compute_delay: float | None = None, sim_options: SimOptions | None = None,
                 seed: int = 0, bandwidth: float = 15.0) -> TrueMotion:
    """Run ``reference`` on the simulated robot ``plant_params`` under the excitation tracker
    (the loop the identification records with) and return its true motion and forces.

    ``compute_delay`` [s]: the loop's delay (default: the environment's); the first and last
    periods are dropped (no mean acceleration across the start).
    """
    env = PRS3TrackEnv(robot=plant_params, reference=reference, sim_options=sim_options,
                       compute_delay=DEFAULT_COMPUTE_DELAY
                       if compute_delay is None else compute_delay)
    params = env.params
    policy = ExcitationTracker(params, env.obs_layout, bandwidth)
    obs, _ = env.reset(seed=seed)
    shift = env.encoder_origin - env.plant.q          # plant frame -> encoder frame
    gain = np.asarray(plant_params.leg_values("amplifier_gain"))
    n = periods_in(reference.duration, params.control_period)
    rows: list[tuple] = []
    q0, qd0 = env.plant.q, env.plant.qd
    for k in range(n):
        action, _ = policy.predict(obs)
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            raise RuntimeError(f"the run failed at t = {info['time']:.2f} s: {info['failure']}")
        q1, qd1 = env.plant.q, env.plant.qd
        force = env.plant.mean_current / gain * params.force_per_volt
        rows.append(((k + 0.5) * params.control_period, 0.5 * (q0 + q1) + shift,
                     0.5 * (qd0 + qd1), (qd1 - qd0) / params.control_period, force,
                     info["voltage_applied"]))
        q0, qd0 = q1, qd1
    env.close()
    t, q, qd, qdd, force, volts = (np.array(c) for c in zip(*rows[1:-1], strict=True))
    return TrueMotion(t, q, qd, qdd, force, volts)


def force_error(model: DynamicModel, truth: TrueMotion, min_speed: float = 0.005) -> ForceError:
    """The model's force at the true motion against the true force.

    ``min_speed`` [m/s]: the "moving" figure leaves out samples where a slider is slower
    (stiction, where the friction force is whatever holds the slider).
    """
    predicted = model.inverse_dynamics(truth.q, truth.qd, truth.qdd)
    err = predicted - truth.force
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    rel = float(np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(truth.force ** 2)))
    moving = np.all(np.abs(truth.qd) > min_speed, axis=1)
    rel_moving = float(np.sqrt(np.mean(err[moving] ** 2))
                       / np.sqrt(np.mean(truth.force[moving] ** 2)))
    return ForceError(truth, predicted, rms, rel, rel_moving, float(np.max(np.abs(err))))
