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
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from prs3_env.action import NORMALIZED_SPAN, NormalizedAction, check_action_scale
from prs3_env.envs.options import PhysicsLimits, RandomizationOptions, RewardOptions
from prs3_env.observation import DEFAULT_PREVIEW, ObservationBuilder, ObsLayout
from prs3_env.references import Reference, ReferenceSamples, sample_reference
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY, Plant, PlantError
from prs3_env.sim.rendering import free_camera_config

ReferenceSource = Reference | Callable[[RobotParams, np.random.Generator], Reference]
RESET_OPTIONS = ("reference", "initial_pose", "perturbation")
RENDER_MODES = ["human", "rgb_array", "depth_array", "rgbd_tuple"]
__all__ = ["DEFAULT_COMPUTE_DELAY", "PRS3BaseEnv", "load_robot"]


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


@dataclass(frozen=True)
class TrueState:
    """What the info reports of the simulated robot: slider positions q [m], task pose (z [m],
    roll, pitch [rad]) and amplifier currents [A] after a valid control period."""

    q: NDArray[np.float64]
    pose: NDArray[np.float64]
    current: NDArray[np.float64]


class PRS3BaseEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Common base of ``PRS3-Track-v0`` and ``PRS3-PointToPoint-v0`` (see their docstrings)."""

    # The same for every instance. "human" opens MuJoCo's viewer, which needs a display:
    # asking for it on a headless machine raises at construction, naming the problem.
    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 100}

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
        camera_name: str | None = "front",
        action_scale: str = "volts",
        reset_noise_scale: float | tuple[float, float] = 0.0,
        physics_limits: PhysicsLimits | None = None,
        camera_id: int | None = None,
        default_camera_config: Mapping[str, Any] | None = None,
        max_geom: int = 1000,
        visual_options: Mapping[int, bool] | None = None,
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
        self.reward_options = reward if reward is not None else RewardOptions()
        if not isinstance(self.reward_options, RewardOptions):
            raise TypeError(f"reward must be RewardOptions, got {type(reward).__name__}")
        self.physics_limits = physics_limits if physics_limits is not None else PhysicsLimits()
        if not isinstance(self.physics_limits, PhysicsLimits):
            raise TypeError(f"physics_limits must be PhysicsLimits, got "
                            f"{type(physics_limits).__name__}")
        self.action_scale = check_action_scale(action_scale)
        self.reset_noise_scale = reset_noise_halfwidths(reset_noise_scale)
        self.sensor_noise = float(sensor_noise)
        self.action_latency = int(action_latency)
        self.compute_delay = float(compute_delay)
        self.end_stop_margin = float(end_stop_margin)
        self._reference_source = reference

        self.plant = Plant(self.robot, sim_options)
        self.frame_skip = self.plant.steps_per_period(self.compute_delay)
        self.dt = self.params.control_period
        self.obs_layout = ObsLayout(self.params, preview)
        self._builder = ObservationBuilder(self.params, self.obs_layout, velocity_cutoff_hz)
        self._max_speed = self.physics_limits.max_speed(self.params)
        self._max_acceleration = self.physics_limits.max_acceleration(self.params)

        self.normalized_action: NormalizedAction | None = None
        if self.action_scale == "normalized":
            self.normalized_action = NormalizedAction(self.params, self.obs_layout,
                                                      NORMALIZED_SPAN)
            self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        else:
            v = np.float32(self.params.dac_range)
            self.action_space = spaces.Box(-v, v, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.obs_layout.size,),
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
        self.reference: Reference | None = None
        self.samples: ReferenceSamples | None = None
        self._k = 0
        self._ended = ""
        self._q_homed = np.zeros(3)
        self.encoder_origin = np.zeros(3)
        self._counts = np.zeros(3, dtype=np.int64)
        self._last_applied = np.zeros(3)
        self._obs: NDArray[np.float32] = np.zeros(self.obs_layout.size, dtype=np.float32)
        self._true = TrueState(np.zeros(3), np.zeros(3), np.zeros(3))
        self._pending: deque[NDArray] = deque()

    @property
    def model(self) -> Any:
        """The MuJoCo model (``mujoco.MjModel``) of the plant."""
        return self.plant.model

    @property
    def data(self) -> Any:
        """The MuJoCo data (``mujoco.MjData``) of the plant."""
        return self.plant.data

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

    def _draw_reference(self, options: Mapping[str, Any]) -> Reference:
        source = options.get("reference", self._reference_source)
        if source is None:
            return self.default_reference(self.np_random)
        if isinstance(source, Reference):
            return source
        if callable(source):
            ref = source(self.params, self.np_random)
            if not isinstance(ref, Reference):
                raise TypeError(f"the reference factory returned {type(ref).__name__}, "
                                "not a prs3_env.references.Reference")
            return ref
        raise TypeError(f"reference must be a Reference or a callable (params, rng) -> "
                        f"Reference, got {type(source).__name__}")

    # --- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict]:
        """Start an episode; ``options``: ``reference``, ``initial_pose``, ``perturbation``.

        Raises ``ValueError`` (naming the time and the coordinate) when the reference leaves
        the workspace, and :class:`~prs3_env.robot.kinematics.KinematicsError` when the initial
        pose (noise included) is outside it.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; accepted: "
                             f"{', '.join(RESET_OPTIONS)}")
        self.reference = self._draw_reference(options)
        n = int(math.floor(self.reference.duration / self.dt + 1e-9))
        self.samples = sample_reference(self.params, self.reference, np.arange(n + 1) * self.dt)
        initial = np.asarray(options.get("initial_pose", self.samples.pose[0]), dtype=float)
        perturbation = options.get("perturbation") or self.randomization.draw(self.np_random)
        pose, pose_d, qd = self._start_state(initial)
        self.plant.perturb(perturbation)
        self.plant.reset(pose, pose_d)
        self._k = 0
        self._ended = ""
        # homing: the counters start at zero here, which the controller takes for the drawing's
        # slider positions of the start pose (a robot as built is not exactly there)
        self._q_homed = self.plant.q
        self.encoder_origin = kinematics.inverse(self.params, pose)
        self._last_applied = np.zeros(3)
        q_meas = self._measure()
        s = self.samples
        self._builder.set_reference(s.q, s.qd, s.qdd, s.pose)
        self._builder.reset(q_meas, pose, qd)
        self._pending = deque(np.zeros(3) for _ in range(self.action_latency))
        self._true = self._true_state()
        self._obs = self._builder.observe(q_meas, 0, np.zeros(3), first=True)
        info = self._get_info(np.zeros(3), np.zeros(3), 0.0, q_meas)
        info["perturbation"] = self.plant.perturbation
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), info

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict]:
        self._check_running()
        desired, applied = self._apply_action(action)
        gap, failure = self._simulate(applied)
        self._k += 1
        if failure:  # diverged: everything below comes from the last valid state
            q_meas = self._builder.velocity.position
        else:
            q_meas = self._measure()
            self._true = self._true_state()
        obs, failure = self._get_obs(q_meas, applied, failure)
        self._last_applied = applied
        failure = failure or self._failure()
        reward, terms = self._get_reward(q_meas, applied, failure)
        terminated = bool(failure)
        truncated = not terminated and self._k >= len(self._samples.t) - 1
        info = self._get_info(desired, applied, gap, q_meas)
        info.update(terms, failure=failure)
        if terminated or truncated:
            self._ended = (f"terminated by a failure ({failure})" if terminated else
                           "truncated at the end of its reference")
        self._obs = obs
        if self.render_mode == "human":
            self.render()
        return obs.copy(), reward, terminated, truncated, info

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

    # --- the pieces of reset and step ------------------------------------------------------
    @property
    def _samples(self) -> ReferenceSamples:
        assert self.samples is not None  # set by reset(), which _check_running() requires
        return self.samples

    def _check_running(self) -> None:
        """Raise ``RuntimeError`` before the first reset and after the episode ended."""
        if self.samples is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError(f"step() after the episode ended: it was {self._ended} at "
                               f"t = {self._k * self.dt:.2f} s; call reset() to start another")

    def _start_state(self, pose: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """The start pose, its rate and the slider velocities [m/s]: ``pose`` at rest, with
        ``reset_noise_scale``'s uniform noise on the slider positions and velocities."""
        status = kinematics.workspace_check(self.params, pose)
        if not status.inside:
            raise kinematics.KinematicsError(
                f"initial_pose {pose.tolist()} is outside the workspace: "
                + "; ".join(status.violations))
        dq, dqd = self.reset_noise_scale
        if dq == 0.0 and dqd == 0.0:
            return pose, np.zeros(3), np.zeros(3)
        q = kinematics.inverse(self.params, pose) + self.np_random.uniform(-dq, dq, 3)
        noisy = kinematics.forward(self.params, q, guess=pose)
        status = kinematics.workspace_check(self.params, noisy)
        if not status.inside:
            raise kinematics.KinematicsError(
                f"the initial pose with reset noise, {noisy.tolist()}, is outside the "
                "workspace: " + "; ".join(status.violations) + "; reduce reset_noise_scale")
        qd = self.np_random.uniform(-dqd, dqd, 3)
        pose_d, _ = kinematics.task_rates(self.params, noisy, qd)
        return noisy, pose_d, qd

    def _apply_action(self, action: ArrayLike) -> tuple[NDArray, NDArray]:
        """The desired volts and what the DAC applies this period (quantised, saturated,
        delayed by ``action_latency`` periods). A normalised action is mapped onto volts at
        the observation just returned. NaN or inf raises ``ValueError`` naming it."""
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) (one per slider), got {a.shape}")
        if self.normalized_action is not None:
            desired = self.normalized_action.to_volts(a, self._obs)
        else:
            desired = a
        applied = sensors.dac_output(self.params, desired)
        if self.action_latency:
            self._pending.append(applied)
            applied = self._pending.popleft()
        return desired, applied

    def _simulate(self, applied: NDArray) -> tuple[float, str]:
        """One control period of physics: the DAC holds last period's output for the
        computation delay, then this period's; the worst loop-closure gap [m] and a failure
        when the simulation diverged or left what the mechanism can do
        (:class:`PhysicsLimits`)."""
        try:
            gap = self.plant.step(applied, self._last_applied, self.compute_delay)
        except PlantError as exc:
            return math.nan, f"physics: {exc}"
        return gap, self._divergence(gap)

    def _divergence(self, gap: float) -> str:
        """Why the plant's new state is not to be trusted (``"physics: ..."``), or ""."""
        t = self.plant.time
        measured = (("position", "m", self.plant.q), ("velocity", "m/s", self.plant.qd),
                    ("acceleration", "m/s^2", self.plant.qdd))
        for name, _, values in measured:
            if not np.all(np.isfinite(values)):
                i = int(np.flatnonzero(~np.isfinite(values))[0])
                return f"physics: slider {i} {name} is {values[i]} at t = {t:.3f} s"
        limits = self.physics_limits
        if gap > limits.max_gap:
            return (f"physics: loop-closure gap {gap * 1e3:.3f} mm at t = {t:.3f} s, over the "
                    f"{limits.max_gap * 1e3:g} mm limit (the closed chain came apart)")
        for (name, unit, values), limit, why in (
                (measured[1], self._max_speed,
                 f"{limits.speed_factor:g} x what the peak force gives over the stroke"),
                (measured[2], self._max_acceleration,
                 f"{limits.acceleration_factor:g} x the peak force on the rotor inertia")):
            i = int(np.argmax(np.abs(values)))
            if abs(values[i]) > limit:
                return (f"physics: slider {i} {name} {values[i]:+.3f} {unit} at t = {t:.3f} s, "
                        f"beyond the {limit:.3f} {unit} the drive can reach ({why})")
        return ""

    def _get_obs(self, q_meas: NDArray, applied: NDArray,
                 failure: str) -> tuple[NDArray[np.float32], str]:
        """The observation of the new period; a failed forward kinematics is a failure."""
        try:
            return self._builder.observe(q_meas, self._k, applied), failure
        except kinematics.KinematicsError as exc:
            obs = self._builder.observe(q_meas, self._k, applied, first=True)
            return obs, failure or f"kinematics: {exc}"

    def _get_reward(self, q_meas: NDArray, applied: NDArray,
                    failure: str) -> tuple[float, dict[str, float]]:
        """The reward and its terms, which sum to it exactly (:class:`RewardOptions`)."""
        opt = self.reward_options
        tracking = -opt.tracking_cost(q_meas - self._samples.q[self._k])
        effort = -opt.effort_cost(applied, self.params.dac_range)
        failed = -opt.failure_cost(len(self._samples.t) - 1, self._k) if failure else 0.0
        reward = tracking + effort + failed
        return reward, {"reward_tracking": tracking, "reward_effort": effort,
                        "reward_failure": failed}

    def _measure(self) -> NDArray[np.float64]:
        """Slider positions as the encoders report them [m]: counts since homing (optional
        count noise), as positions from the homing pose's drawing values."""
        q = self.plant.q
        if self.sensor_noise:
            q = q + self.np_random.normal(0.0, self.sensor_noise, 3) * \
                self.params.encoder_resolution
        self._counts = sensors.position_to_counts(self.params, q, self._q_homed)
        return sensors.counts_to_position(self.params, self._counts, self.encoder_origin)

    def _true_state(self) -> TrueState:
        return TrueState(self.plant.q, self.plant.pose(), self.plant.current)

    def _failure(self) -> str:
        """Why the episode must end now (end stop, rod angle limit), or ""."""
        p = self.params
        lo, hi = p.slider_min + self.end_stop_margin, p.slider_max - self.end_stop_margin
        for i, q in enumerate(self.plant.q.tolist()):
            if not lo < q < hi:
                return f"end_stop: slider {i} at {q:.5f} m reached its end stop"
        for i, psi in enumerate(self.plant.rod_elevation.tolist()):
            if not p.rod_elevation_min < psi < p.rod_elevation_max:
                return (f"rod_angle: rod {i} at {psi:.4f} rad is past its joint limits "
                        f"[{p.rod_elevation_min:.4f}, {p.rod_elevation_max:.4f}] rad")
        return ""

    def _get_info(self, desired: NDArray, applied: NDArray, gap: float,
                  q_meas: NDArray) -> dict:
        s, k, true = self._samples, self._k, self._true
        return {
            "time": k * self.dt,
            "q": true.q.copy(),
            "q_measured": q_meas.copy(),
            "encoder_counts": self._counts.copy(),
            "q_ref": s.q[k].copy(),
            "pose": true.pose.copy(),
            "pose_ref": s.pose[k].copy(),
            "voltage_desired": np.array(desired, dtype=float),
            "voltage_applied": np.array(applied, dtype=float),
            "current": true.current.copy(),
            "constraint_violation": gap,
            "failure": "",
        }
