"""Machinery shared by the prs3 Gymnasium environments (one class per environment lives beside).

:class:`PRS3BaseEnv` turns the MuJoCo :class:`~prs3_env.sim.Plant` into a Gymnasium environment
with the real robot's interface: the action is the three amplifier voltages (or, with
``action_scale="normalized"``, a deviation from the gravity hold in [-1, 1], see
:mod:`prs3_env.action`), applied through the 12-bit DAC and held for one 10 ms control period;
the observation is built by the :class:`~prs3_env.observation.ObservationBuilder` from encoder
positions, exactly as the hardware bridge builds it. The subclasses only choose the default
reference. As in Gymnasium's MuJoCo environments, :meth:`PRS3BaseEnv.step` is composed of small
methods: the action through the DAC, the physics and its divergence checks, the observation,
the failure check, the reward with its terms, the info.

Those pieces run compiled, as a batch of one environment (:class:`~prs3_env.envs.batch.EnvBatch`,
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
from gymnasium.envs.registration import EnvSpec
from numpy.typing import ArrayLike, NDArray

from prs3_env.action import NORMALIZED_SPAN, NormalizedAction, check_action_scale
from prs3_env.envs import kernel
from prs3_env.envs.batch import RESET_OPTIONS, EnvBatch, EnvSettings, ReferenceSource
from prs3_env.envs.options import (
    PhysicsLimits,
    RandomizationOptions,
    RewardOptions,
    plain_spec,
    sim_options_of,
)
from prs3_env.observation import DEFAULT_PREVIEW
from prs3_env.references import Reference, ReferenceSamples
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY
from prs3_env.sim.rendering import free_camera_config

__all__ = ["DEFAULT_COMPUTE_DELAY", "RENDER_MODES", "RESET_OPTIONS", "PRS3BaseEnv",
           "ReferenceSource", "checked_volts", "display_available", "load_robot",
           "reset_noise_halfwidths"]
RENDER_MODES = ["human", "rgb_array", "depth_array", "rgbd_tuple"]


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


def reset_noise_halfwidths(scale: float | tuple[float, float]) -> tuple[float, float]:
    """``reset_noise_scale`` as (slider position [m], slider velocity [m/s]) half-widths; one
    number gives both, as in Gymnasium's MuJoCo environments. Raises ``ValueError``."""
    values = (scale, scale) if isinstance(scale, int | float) else tuple(scale)
    if len(values) != 2 or not all(isinstance(v, int | float) and math.isfinite(v) and v >= 0.0
                                   for v in values):
        raise ValueError("reset_noise_scale must be a non-negative number, or a pair "
                         "(slider position [m], slider velocity [m/s]) of them, got "
                         f"{scale!r}")
    return float(values[0]), float(values[1])


def checked_volts(params: RobotParams, action: ArrayLike) -> NDArray[np.float64]:
    """An action as three finite volts [V]; ``ValueError`` naming the component otherwise."""
    desired = np.asarray(action, dtype=float)
    if desired.shape != (3,):
        raise ValueError(f"action must have shape (3,) (one per slider), got {desired.shape}")
    if not math.isfinite(desired[0] + desired[1] + desired[2]):
        sensors.dac_output(params, desired)  # raises, naming the component
    return desired


class PRS3BaseEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Common base of ``PRS3-Track-v0`` and ``PRS3-PointToPoint-v0`` (see their docstrings)."""

    # The same for every instance. "human" opens MuJoCo's viewer, which needs a display:
    # asking for it on a headless machine raises at construction, naming the problem.
    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 100}
    _spec: EnvSpec | None = None

    def __init__(
        self,
        robot: RobotParams | str | Path | None = None,
        reference: ReferenceSource | None = None,
        sensor_noise: float = 0.0,
        randomization: RandomizationOptions | Mapping[str, float] | None = None,
        action_latency: int = 0,
        compute_delay: float = DEFAULT_COMPUTE_DELAY,
        render_mode: str | None = None,
        sim_options: SimOptions | Mapping[str, Any] | None = None,
        reward: RewardOptions | Mapping[str, Any] | None = None,
        preview: tuple[int, ...] = DEFAULT_PREVIEW,
        velocity_cutoff_hz: float = 20.0,
        end_stop_margin: float = 1e-4,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = "front",
        action_scale: str = "volts",
        reset_noise_scale: float | tuple[float, float] = 0.0,
        physics_limits: PhysicsLimits | Mapping[str, float] | None = None,
        camera_id: int | None = None,
        default_camera_config: Mapping[str, Any] | None = None,
        max_geom: int = 1000,
        visual_options: Mapping[int, bool] | None = None,
        healthy_reward: float | None = None,
        tracking_weight: float | None = None,
        tracking_scales: tuple[float, ...] | None = None,
        effort_weight: float | None = None,
        failure_cost: float | None = None,
        action_span: float = NORMALIZED_SPAN,
        obs_scaling: str = "unit",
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
        #: the reward (:class:`~prs3_env.envs.options.RewardOptions`), from ``reward=`` or the
        #: plain keywords
        self.reward_options = RewardOptions.of(
            reward, healthy_reward=healthy_reward, tracking_weight=tracking_weight,
            tracking_scales=tracking_scales, effort_weight=effort_weight,
            failure_cost=failure_cost)
        self.physics_limits = PhysicsLimits.of(physics_limits)
        sim_options = sim_options_of(sim_options)
        self.sim_options = sim_options
        preview = tuple(preview)
        self.action_scale = check_action_scale(action_scale)
        self.reset_noise_scale = reset_noise_halfwidths(reset_noise_scale)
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
                              self.end_stop_margin, threads=1,
                              physics_limits=self.physics_limits,
                              reset_noise=self.reset_noise_scale,
                              action_scale=self.action_scale, action_span=action_span,
                              obs_scaling=obs_scaling)
        self.plant = self.batch.plants[0]
        self.frame_skip = self.plant.steps_per_period(self.compute_delay)
        self.dt = self.params.control_period
        self.obs_layout = self.batch.layout
        self._builder = self.batch.builders[0]
        self._max_speed = self.physics_limits.max_speed(self.params)
        self._max_acceleration = self.physics_limits.max_acceleration(self.params)

        #: the normalised action's map onto volts (None with ``action_scale="volts"``)
        self.normalized_action: NormalizedAction | None = self.batch.normalized_action
        if self.normalized_action is not None:
            self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        else:
            v = np.float32(self.params.dac_range)
            self.action_space = spaces.Box(-v, v, shape=(3,), dtype=np.float32)
        #: bounds that hold whatever the actions (:class:`~prs3_env.observation.ObsLayout`)
        self.observation_space = spaces.Box(self.obs_layout.low, self.obs_layout.high,
                                            dtype=np.float32)

        if camera_id is not None and camera_name is not None:
            raise ValueError("give camera_name or camera_id, not both (camera_name defaults to "
                             "'front': pass camera_name=None with a camera_id)")
        self.width, self.height = int(width), int(height)
        self.camera_name, self.camera_id = camera_name, camera_id
        self.default_camera_config = dict(
            free_camera_config(self.plant.model, "front") if default_camera_config is None
            else default_camera_config)
        self._max_geom = int(max_geom)
        self._visual_options = dict(visual_options or {})
        vis = self.model.vis.global_  # the offscreen buffer must hold the frames asked for
        vis.offwidth, vis.offheight = max(vis.offwidth, self.width), max(vis.offheight,
                                                                          self.height)
        self._renderer: Any = None
        self._started = False
        self._ended = ""

    @property
    def spec(self) -> EnvSpec | None:
        """The environment's :class:`~gymnasium.envs.registration.EnvSpec` (``gymnasium.make``
        sets it); its ``kwargs`` hold the options as plain data (:func:`~prs3_env.envs.options.
        plain_kwargs`), so ``gymnasium.make(env.spec)`` and ``EnvSpec.from_json(env.spec.
        to_json())`` build the same environment."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = plain_spec(value)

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
        return self.batch.floats[0, kernel.FLOATS_ROW.slice("origin")].copy()

    @property
    def _obs(self) -> NDArray[np.float32]:
        """The observation last returned (what a normalised action is taken on)."""
        return self.batch.obs[0]

    @property
    def _k(self) -> int:
        return int(self.batch.ints[0, kernel.INT.k])

    def _rng(self, i: int) -> np.random.Generator:
        return self.np_random

    def _default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        return self.default_reference(rng)

    def __getstate__(self) -> dict[str, Any]:
        """``pickle`` and ``copy.deepcopy`` copy everything but the renderer (an OpenGL
        context); the copy continues the episode exactly and opens its own renderer."""
        state = dict(self.__dict__)
        state["_renderer"] = None
        return state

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
        pose (noise included) is outside it. The reference is sampled as the episode reaches
        it: one that leaves the workspace after its first 0.15 s raises from the :meth:`step`
        that reaches it.
        """
        super().reset(seed=seed)
        self._started = False
        info = self.batch.reset(0, options)
        self._started, self._ended = True, ""
        if self.render_mode == "human":
            self.render()
        return self.batch.obs[0].copy(), info

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict]:
        self._check_running()
        batch = self.batch
        batch.step_one(self._checked_action(action))
        out = batch.out[0]
        terminated = bool(out[kernel.OUTPUT.terminated])
        truncated = bool(out[kernel.OUTPUT.truncated])
        info = batch.info(0)
        if terminated or truncated:
            self._ended = (f"terminated by a failure ({info['failure']})" if terminated else
                           "truncated at the end of its reference")
        if self.render_mode == "human":
            self.render()
        return batch.obs[0].copy(), float(out[kernel.OUTPUT.reward]), terminated, truncated, info

    def render(self) -> Any:
        """A frame in the ``render_mode`` the environment was made with: ``"rgb_array"``
        (height, width, 3) uint8, ``"depth_array"`` (height, width) float32 (OpenGL depth
        buffer in [0, 1]), ``"rgbd_tuple"`` both, ``"human"`` MuJoCo's viewer (None)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode="
                            "'rgb_array' to gymnasium.make")
            return None
        if self._renderer is None:
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            self._renderer = MujocoRenderer(
                self.model, self.data, self.default_camera_config, width=self.width,
                height=self.height, max_geom=self._max_geom, camera_id=self.camera_id,
                camera_name=self.camera_name, visual_options=self._visual_options)
        return self._renderer.render(self.render_mode)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- the pieces of a step --------------------------------------------------------------
    def _check_running(self) -> None:
        """Raise ``RuntimeError`` before the first reset and after the episode ended."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError(f"step() after the episode ended: it was {self._ended} at "
                               f"t = {self._k * self.dt:.2f} s; call reset() to start another")

    def _checked_action(self, action: ArrayLike) -> NDArray[np.float64]:
        """The action as three finite numbers (volts, or the normalised action, which the step
        maps onto volts at the observation just returned); ``ValueError`` naming the component
        otherwise."""
        if self.normalized_action is None:
            return checked_volts(self.params, action)
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) (one per slider), got {a.shape}")
        if not math.isfinite(a[0] + a[1] + a[2]):
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ValueError(f"action[{i}] is {a[i]}: a normalised action must be finite")
        return a
