"""Machinery shared by the prs3 Gymnasium environments (one class per environment lives beside).

:class:`PRS3BaseEnv` turns the MuJoCo :class:`~prs3_env.sim.Plant` into a Gymnasium environment
with the real robot's interface: the action is the three amplifier voltages, applied through the
12-bit DAC and held for one 10 ms control period; the observation is built by the
:class:`~prs3_env.observation.ObservationBuilder` from encoder positions, exactly as the hardware
bridge builds it. The subclasses only choose the default reference. As in Gymnasium's MuJoCo
environments, :meth:`PRS3BaseEnv.step` is composed of small methods: the action through the
DAC, the physics, the observation, the failure check, the reward with its terms, the info.

Those pieces run compiled, as one batch of one environment (:class:`~prs3_env.envs.batch.EnvBatch`,
:mod:`prs3_env.envs.kernel`): the very code the vector environment
(:class:`~prs3_env.envs.vector.PRS3VectorEnv`) runs for many, so the two give the same numbers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from prs3_env.envs import kernel
from prs3_env.envs.batch import RESET_OPTIONS, EnvBatch, EnvSettings, ReferenceSource
from prs3_env.envs.options import RandomizationOptions, RewardOptions
from prs3_env.observation import DEFAULT_PREVIEW
from prs3_env.references import Reference, ReferenceSamples
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions

__all__ = ["DEFAULT_COMPUTE_DELAY", "RESET_OPTIONS", "PRS3BaseEnv", "ReferenceSource",
           "checked_volts", "display_available", "load_robot"]
#: Time from the encoders' sampling to the DAC's write [s]. The paper measured its controller's
#: mean execution time, encoder reads and D/A conversions included, under 4 ms (section 4.3);
#: with the cycles above the mean and the card accesses, the default takes half the period, which
#: the physics step divides exactly.
DEFAULT_COMPUTE_DELAY = 0.005


def display_available() -> bool:
    """True when an X or Wayland display exists (MuJoCo's viewer needs one)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def load_robot(robot: RobotParams | str | Path | None) -> RobotParams:
    """The robot to simulate: the bundled robot as built (None), a :class:`RobotParams`, or a
    robot file's path."""
    if robot is None:
        return RobotParams.default_as_built()
    if isinstance(robot, RobotParams):
        return robot
    return RobotParams.from_toml(robot)


def checked_volts(params: RobotParams, action: ArrayLike) -> NDArray[np.float64]:
    """An action as three finite volts [V]; ``ValueError`` naming the component otherwise."""
    desired = np.asarray(action, dtype=float)
    if desired.shape != (3,):
        raise ValueError(f"action must be three voltages, shape (3,), got {desired.shape}")
    if not math.isfinite(desired[0] + desired[1] + desired[2]):
        sensors.dac_output(params, desired)  # raises, naming the component
    return desired


class PRS3BaseEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Common base of ``PRS3-Track-v0`` and ``PRS3-PointToPoint-v0`` (see their docstrings)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 100}

    def __init__(
        self,
        robot: RobotParams | str | Path | None = None,
        reference: ReferenceSource | None = None,
        sensor_noise: float = 0.0,
        randomization: RandomizationOptions | Mapping[str, float] | None = None,
        action_latency: int = 0,
        compute_delay: float = DEFAULT_COMPUTE_DELAY,
        render_mode: str | None = None,
        sim_options: SimOptions | None = None,
        reward: RewardOptions | None = None,
        preview: tuple[int, ...] = DEFAULT_PREVIEW,
        velocity_cutoff_hz: float = 20.0,
        end_stop_margin: float = 1e-4,
        width: int = 480,
        height: int = 480,
        camera_name: str = "front",
    ) -> None:
        #: the robot the simulator builds (as built, when its file says how it differs from its
        #: drawing); ``params`` is its drawing: what a controller knows
        self.robot = load_robot(robot)
        self.params = self.robot.design()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or "
                             f"None, got {render_mode!r}")
        if render_mode == "human" and not display_available():
            raise RuntimeError("render_mode='human' opens MuJoCo's viewer and needs a display, "
                               "but neither DISPLAY nor WAYLAND_DISPLAY is set; use "
                               "render_mode='rgb_array' on a headless machine")
        # What this instance can render here (Gymnasium's checker renders every listed mode).
        self.metadata = {**type(self).metadata, "render_modes": (
            ["rgb_array", "human"] if display_available() else ["rgb_array"])}
        self.render_mode = render_mode
        if not (math.isfinite(sensor_noise) and sensor_noise >= 0.0):
            raise ValueError(f"sensor_noise must be a non-negative number of encoder counts, "
                             f"got {sensor_noise}")
        if int(action_latency) != action_latency or action_latency < 0:
            raise ValueError(f"action_latency must be a whole number of control periods >= 0, "
                             f"got {action_latency}")
        if not (math.isfinite(compute_delay) and 0.0 <= compute_delay < self.params.control_period):
            raise ValueError(f"compute_delay must lie in [0, {self.params.control_period}) s "
                             f"(the DAC is written within the period), got {compute_delay}")
        if not (math.isfinite(end_stop_margin) and end_stop_margin >= 0.0):
            raise ValueError(f"end_stop_margin must be a non-negative distance [m], "
                             f"got {end_stop_margin}")
        self.randomization = RandomizationOptions.of(randomization)
        self.reward_options = reward if reward is not None else RewardOptions()
        if not isinstance(self.reward_options, RewardOptions):
            raise TypeError(f"reward must be RewardOptions, got {type(reward).__name__}")
        self.sensor_noise = float(sensor_noise)
        self.action_latency = int(action_latency)
        self.compute_delay = float(compute_delay)
        self.end_stop_margin = float(end_stop_margin)
        self._reference_source = reference

        settings = EnvSettings(reference, self.sensor_noise, self.randomization,
                               self.action_latency, self.compute_delay)
        #: the pipeline: this environment as a batch of one (its row 0)
        self.batch = EnvBatch(self.robot, [settings], self._default_reference, self._rng,
                              sim_options, self.reward_options, preview, velocity_cutoff_hz,
                              self.end_stop_margin, threads=1)
        self.plant = self.batch.plants[0]
        self.frame_skip = self.plant.steps_per_period(self.compute_delay)
        self.dt = self.params.control_period
        self.obs_layout = self.batch.layout
        self._builder = self.batch.builders[0]

        v = np.float32(self.params.dac_range)
        self.action_space = spaces.Box(-v, v, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.obs_layout.size,),
                                            dtype=np.float32)

        self._width, self._height, self._camera_name = width, height, camera_name
        self._renderer: Any = None
        self._running = False

    @property
    def model(self) -> Any:
        """The MuJoCo model (``mujoco.MjModel``) of the plant."""
        return self.plant.model

    @property
    def data(self) -> Any:
        """The MuJoCo data (``mujoco.MjData``) of the plant."""
        return self.plant.data

    @property
    def reference(self) -> Reference | None:
        """The episode's reference (None before the first reset)."""
        return self.batch.references[0]

    @property
    def samples(self) -> ReferenceSamples | None:
        """The episode's reference sampled every control period (the episode samples it as it
        goes; asking for all of it samples the rest now)."""
        return self.batch.samples(0)

    @property
    def encoder_origin(self) -> NDArray[np.float64]:
        """The drawing's slider positions of the homing pose [m]: what the counters' zero
        reads as."""
        return self.batch.floats[0, kernel.ORIGIN:kernel.ORIGIN + 3].copy()

    def _rng(self, i: int) -> np.random.Generator:
        return self.np_random

    def _default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        return self.default_reference(rng)

    # --- references ------------------------------------------------------------------------
    def default_reference(self, rng: np.random.Generator) -> Reference:
        """The reference of an episode when none is given (subclasses choose)."""
        raise NotImplementedError

    # --- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict]:
        """Start an episode; ``options``: ``reference``, ``initial_pose``, ``perturbation``.

        Raises ``ValueError`` (naming the time and the coordinate) when the reference leaves
        the workspace, and :class:`~prs3_env.robot.kinematics.KinematicsError` when the initial
        pose is outside it. The reference is sampled as the episode reaches it: one that leaves
        the workspace after its first 0.15 s raises from the :meth:`step` that reaches it.
        """
        super().reset(seed=seed)
        self._running = False
        info = self.batch.reset(0, options)
        self._running = True
        if self.render_mode == "human":
            self.render()
        return self.batch.obs[0].copy(), info

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict]:
        if not self._running:
            raise RuntimeError("call reset() before step()")
        self.batch.step_one(self._checked_action(action))
        out = self.batch.out[0]
        info = self.batch.info(0)
        if self.render_mode == "human":
            self.render()
        return (self.batch.obs[0].copy(), float(out[kernel.REWARD]),
                bool(out[kernel.TERMINATED]), bool(out[kernel.TRUNCATED]), info)

    def _checked_action(self, action: ArrayLike) -> NDArray[np.float64]:
        return checked_volts(self.params, action)

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode="
                            "'rgb_array' to gymnasium.make")
            return None
        if self._renderer is None:
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self._renderer = MujocoRenderer(self.model, self.data, width=self._width,
                                            height=self._height, camera_name=self._camera_name)
        return self._renderer.render(self.render_mode)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
