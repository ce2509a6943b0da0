"""Recording an excitation run on the virtual robot, as the real robot's cards would log it.

:func:`record_run` runs a reference (an excitation) in the ``PRS3-Track-v0`` environment under
:class:`ExcitationTracker`, a policy like any other (it reads only the observation), and logs
what the cards see every control period: the encoder counts and the DAC codes
(:class:`~prs3_env.robot.run_log.RunLog`). The simulated robot is a robot file of its own: a
different file plays "the real robot whose true parameters we do not know".
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.envs.base import DEFAULT_COMPUTE_DELAY
from prs3_env.envs.track_v0 import PRS3TrackEnv
from prs3_env.observation import ObsLayout
from prs3_env.references import Reference, periods_in
from prs3_env.robot import sensors
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams
from prs3_env.robot.run_log import RunLog
from prs3_env.sim.mjcf import SimOptions


class ExcitationTracker:
    """Feed-forward from a model at the reference plus joint PD: the loop that tracks an
    excitation while it is recorded (a :class:`~prs3_env.policy.Policy`).

    ``V = [M(q_d) qdd_d + C(q_d, qd_d) qd_d + G(q_d) + F(qd_d)] / (N/V) - Kp e - Kd e'`` with the
    model of the robot file (what is known before identification) and gains for a closed-loop
    bandwidth ``bandwidth`` [rad/s], critically damped on the slider's effective mass:
    ``Kp = m w^2``, ``Kd = 2 w m - b`` (b the viscous friction), in volts per metre.
    """

    def __init__(self, params: RobotParams, layout: ObsLayout | None = None,
                 bandwidth: float = 15.0) -> None:
        self.params = params
        self.obs_layout = layout or ObsLayout(params)
        self.model = DynamicModel.from_params(params)
        m_eff = params.slider_effective_mass
        self.kp = m_eff * bandwidth**2 / params.force_per_volt
        self.kd = max(2.0 * bandwidth * m_eff - params.viscous_friction, 0.0) \
            / params.force_per_volt

    def reset(self) -> None:
        """Nothing to forget: the law has no state."""

    def predict(self, observation: ArrayLike, state: Any = None,
                episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """Volts [V] for one observation."""
        lay = self.obs_layout
        q_ref, qd_ref = lay.get(observation, "q_ref"), lay.get(observation, "qd_ref")
        terms = self.model.terms(q_ref, qd_ref, lay.get(observation, "pose_ref"))
        assert terms.coriolis is not None
        force = (terms.mass_matrix @ lay.get(observation, "qdd_ref") + terms.coriolis
                 + terms.gravity + self.model.friction(qd_ref))
        volts = (self.model.force_to_volts(force) - self.kp * lay.get(observation, "q_error")
                 - self.kd * lay.get(observation, "qd_error"))
        return volts.astype(np.float32), state


def record_run(params: RobotParams, reference: Reference,
               plant_params: RobotParams | None = None, description: str = "",
               noise_counts: float = 0.0, seed: int = 0, bandwidth: float = 15.0,
               compute_delay: float | None = None,
               sim_options: SimOptions | None = None) -> RunLog:
    """Run ``reference`` on the simulated robot under :class:`ExcitationTracker`; return the
    log of encoder counts and DAC codes.

    ``params``: the robot file the loop knows (and whose encoders and DAC the log describes);
    ``plant_params``: the simulated robot (default ``params``): the same drawing as built, or
    another robot file of the same geometry (other masses, friction); ``noise_counts``: encoder
    noise, standard deviation in counts; ``seed``: the episode's seed (noise);
    ``compute_delay``: the loop's delay from sampling to the DAC write [s] (default: the
    environment's), recorded in the log as ``extra["dac_delay_s"]``; ``sim_options``: the
    simulation's settings (friction model, steps).
    """
    truth = plant_params or params
    env = PRS3TrackEnv(robot=truth, reference=reference, sensor_noise=noise_counts,
                       sim_options=sim_options, compute_delay=DEFAULT_COMPUTE_DELAY
                       if compute_delay is None else compute_delay)
    policy = ExcitationTracker(params, env.obs_layout, bandwidth)
    obs, info = env.reset(seed=seed)
    n = periods_in(reference.duration, params.control_period)
    counts = [info["encoder_counts"]]
    codes = []
    for _ in range(n):
        action, _ = policy.predict(obs)
        codes.append(sensors.volts_to_dac_code(params, action))
        obs, _, terminated, _, info = env.step(action)
        counts.append(info["encoder_counts"])
        if terminated:
            raise RuntimeError(f"the excitation run failed at t = {info['time']:.2f} s: "
                               f"{info['failure']}")
    env.close()
    codes.append(codes[-1])  # the last row's codes: held after the run (not used)
    return RunLog.from_signals(params, env.encoder_origin, np.array(counts), np.array(codes),
                               params.file_hash(), "simulation", description,
                               extra={"plant_robot_hash": truth.file_hash(),
                                      "encoder_noise_counts": float(noise_counts),
                                      "dac_delay_s": env.compute_delay})
