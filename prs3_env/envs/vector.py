"""The batched vector environments: N plants stepped in MuJoCo's C code on worker threads.

``gym.make_vec("PRS3-Track-v0", num_envs=N, vectorization_mode="vector_entry_point")`` (and
every other id of ``prs3_env.VECTOR_ENTRY_POINTS``; the randomized ids give
:class:`PRS3RandomizedVectorEnv`) gives a :class:`PRS3VectorEnv`: Gymnasium's
:class:`~gymnasium.vector.VectorEnv` over one :class:`~prs3_env.envs.batch.EnvBatch`, so every
sub-environment runs the single environment's own compiled step, rows split over threads that
hold no GIL, and observations and rewards equal those of N single environments (seeded
``seed + i``) to the last bit.

* **Autoreset** (``metadata["autoreset_mode"]``, chosen with ``autoreset_mode=``): ``NEXT_STEP``
  (Gymnasium's default: the step after an episode's end resets that environment, ignores its
  action and returns its first observation with reward 0), ``SAME_STEP`` (the ending step
  resets at once; the last observation and info are in ``info["final_obs"]`` and
  ``info["final_info"]``, masked by ``info["_final_obs"]``), ``DISABLED`` (reset ended
  environments with ``reset(options={"reset_mask": mask})``).
* **Per-environment settings**: ``reference``, ``sensor_noise``, ``randomization``,
  ``action_latency`` and ``compute_delay`` take one value for all or a list of ``num_envs``
  values; so do a reset's ``options`` (``reference``, ``initial_pose`` (N, 3),
  ``perturbation``). The other arguments are the single environment's, shared (``action_scale=
  "normalized"``: the ``...Normalized-v0`` ids).
* **Information**: the single environment's keys as arrays over the environments, each with its
  ``"_key"`` mask (False where an environment was reset instead of stepped).
* ``max_episode_steps`` (``make_vec`` passes the registered 1000): the time limit
  ``gym.make`` adds to a single environment.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from prs3_env.action import NORMALIZED_SPAN, NormalizedAction, check_action_scale
from prs3_env.envs import kernel
from prs3_env.envs.base import DEFAULT_COMPUTE_DELAY, load_robot, reset_noise_halfwidths
from prs3_env.envs.batch import EnvBatch, EnvSettings, ReferenceSource, check_settings
from prs3_env.envs.conditions import Condition, Distribution, draw_conditions
from prs3_env.envs.options import (
    PhysicsLimits,
    RandomizationOptions,
    RewardOptions,
    plain_spec,
    sim_options_of,
)
from prs3_env.envs.point_to_point_v0 import (
    SET_POINT_TRANSITION,
    check_set_point_transition,
    random_set_points,
)
from prs3_env.envs.randomized import check_pool_arguments, pick_condition
from prs3_env.envs.track_v0 import random_training_reference
from prs3_env.observation import DEFAULT_PREVIEW
from prs3_env.references import Reference
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions
from prs3_env.sim.plant import Plant

PER_ENV_RESET_OPTIONS = ("reference", "initial_pose", "perturbation")


def per_env(name: str, value: Any, n: int, is_one: Any) -> list[Any]:
    """``value`` for each of ``n`` environments: itself when ``is_one(value)``, else a
    sequence of ``n`` values (``ValueError`` naming ``name`` otherwise)."""
    if is_one(value):
        return [value] * n
    if isinstance(value, Sequence) and not isinstance(value, str | bytes) and len(value) == n:
        return list(value)
    raise ValueError(f"{name} must be one value for all {n} environments or a list of {n} "
                     f"values, got {value!r}")


def _scalar(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating)


def _reference_like(value: Any) -> bool:
    return value is None or isinstance(value, Reference) or callable(value)


def _randomization_like(value: Any) -> bool:
    return value is None or isinstance(value, RandomizationOptions | Mapping)


class PRS3VectorEnv(gym.vector.VectorEnv[NDArray[np.float32], NDArray[np.float32],
                                         NDArray[Any]]):
    """N environments of one task, batched (see the module).

    Args:
        num_envs: N.
        robot, sim_options, reward, preview, velocity_cutoff_hz, end_stop_margin,
            action_scale, action_span, obs_scaling, reset_noise_scale, physics_limits: as for
            the single environment
            (shared).
        reference, sensor_noise, randomization, action_latency, compute_delay: as for the
            single environment; one value or a list of N.
        max_episode_steps: the time limit [steps] (None: the reference's end alone).
        autoreset_mode: :class:`gymnasium.vector.AutoresetMode` (or its value).
        threads: worker threads (default: the machine's cores, at most N).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": [],
                                "render_fps": 100}
    #: a reset's options that take one value per environment (and ``initial_pose``)
    reset_options: tuple[str, ...] = PER_ENV_RESET_OPTIONS
    _spec: EnvSpec | None = None

    @property
    def spec(self) -> EnvSpec | None:
        """The :class:`~gymnasium.envs.registration.EnvSpec` ``gymnasium.make_vec`` set, its
        options as plain data (:func:`~prs3_env.envs.options.plain_kwargs`)."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = plain_spec(value)

    def __init__(self, num_envs: int = 1, robot: RobotParams | str | Path | None = None,
                 reference: ReferenceSource | Sequence[ReferenceSource | None] | None = None,
                 sensor_noise: float | Sequence[float] = 0.0,
                 randomization: Any = None,
                 action_latency: int | Sequence[int] = 0,
                 compute_delay: float | Sequence[float] = DEFAULT_COMPUTE_DELAY,
                 sim_options: SimOptions | Mapping[str, Any] | None = None,
                 reward: RewardOptions | Mapping[str, Any] | None = None,
                 preview: tuple[int, ...] = DEFAULT_PREVIEW, velocity_cutoff_hz: float = 20.0,
                 end_stop_margin: float = 1e-4, max_episode_steps: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 threads: int | None = None, render_mode: str | None = None,
                 action_scale: str = "volts",
                 reset_noise_scale: float | tuple[float, float] = 0.0,
                 physics_limits: PhysicsLimits | Mapping[str, float] | None = None,
                 healthy_reward: float | None = None, tracking_weight: float | None = None,
                 tracking_scales: tuple[float, ...] | None = None,
                 effort_weight: float | None = None,
                 failure_cost: float | None = None,
                 action_span: float = NORMALIZED_SPAN, obs_scaling: str = "unit") -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a whole number >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError(f"the batched vector environment does not render (render_mode "
                             f"{render_mode!r}); render a single environment (gym.make) or "
                             "use vectorization_mode='sync'")
        if max_episode_steps is not None and (int(max_episode_steps) != max_episode_steps
                                              or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be a whole number >= 1 or None, got "
                             f"{max_episode_steps!r}")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be one of "
                             f"{[m.value for m in AutoresetMode]}, got {autoreset_mode!r}") \
                from None
        n = self.num_envs = int(num_envs)
        self.robot = load_robot(robot)
        self.params = self.robot.design()
        self.render_mode = None
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        settings = [check_settings(self.params, noise, rand, latency, delay, ref)
                    for ref, noise, rand, latency, delay in zip(
                        per_env("reference", reference, n, _reference_like),
                        per_env("sensor_noise", sensor_noise, n, _scalar),
                        per_env("randomization", randomization, n, _randomization_like),
                        per_env("action_latency", action_latency, n, _scalar),
                        per_env("compute_delay", compute_delay, n, _scalar), strict=True)]
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        physics_limits = PhysicsLimits.of(physics_limits)
        reward = RewardOptions.of(reward, healthy_reward=healthy_reward,
                                  tracking_weight=tracking_weight,
                                  tracking_scales=tracking_scales, effort_weight=effort_weight,
                                  failure_cost=failure_cost)
        sim_options = sim_options_of(sim_options)
        preview = tuple(preview)
        self.reward_options = reward
        self.action_scale = check_action_scale(action_scale)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self.batch = EnvBatch(self.robot, settings, self._default_reference, self._rng,
                              sim_options, reward, preview, velocity_cutoff_hz, end_stop_margin,
                              threads, physics_limits=physics_limits,
                              reset_noise=reset_noise_halfwidths(reset_noise_scale),
                              action_scale=self.action_scale, action_span=action_span,
                              obs_scaling=obs_scaling)
        self.obs_layout = self.batch.layout
        self.dt = self.params.control_period
        self.normalized_action: NormalizedAction | None = self.batch.normalized_action
        if self.normalized_action is not None:
            self.single_action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        else:
            v = np.float32(self.params.dac_range)
            self.single_action_space = spaces.Box(-v, v, shape=(3,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = spaces.Box(self.obs_layout.low, self.obs_layout.high,
                                                   dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._ended = np.zeros(n, dtype=bool)     # episodes that ended at the last step
        self._started = np.zeros(n, dtype=bool)
        self._desired = np.zeros((n, 3))

    # --- the task ---------------------------------------------------------------------------
    def default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        """The reference of an episode when none is given (subclasses choose)."""
        raise NotImplementedError

    def _default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        return self.default_reference(params, rng)

    def _rng(self, i: int) -> np.random.Generator:
        rng = self._rngs[i]
        if rng is None:
            rng, _ = seeding.np_random()
            self._rngs[i] = rng
        return rng

    @property
    def plants(self) -> list[Any]:
        """The sub-environments' plants (:class:`~prs3_env.sim.Plant`)."""
        return self.batch.plants

    # --- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None
              ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Reset every environment, or those of ``options["reset_mask"]``; ``seed``: None, an
        int (environment i gets ``seed + i``) or a list of N; ``options``: the single
        environment's (``reference``, ``initial_pose``, ``perturbation``), each one value or
        a list of N (``initial_pose``: (3,) or (N, 3))."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be None, an int or a list of num_envs={n} seeds, "
                                 f"got {len(seeds)}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,)
                  and mask.any()):
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with "
                             f"a True value, got {mask!r}")
        per_option = self._per_env_options(options)
        infos: list[dict[str, Any] | None] = [None] * n
        for i in np.flatnonzero(mask).tolist():
            if seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
            infos[i] = self._reset_row(i, per_option[i])
            self._elapsed[i] = 0
            self._ended[i] = False
            self._started[i] = True
        return self.batch.obs.copy(), _gather(infos, n)

    def _reset_row(self, i: int, options: dict[str, Any]) -> dict[str, Any]:
        """Start environment i's episode (its generator already seeded); its info."""
        return self.batch.reset(i, options)

    def _per_env_options(self, options: dict[str, Any]) -> list[dict[str, Any]]:
        n = self.num_envs
        out: list[dict[str, Any]] = [{} for _ in range(n)]
        for name, value in options.items():
            if name == "initial_pose":
                arr = np.asarray(value, dtype=float)
                values = [arr] * n if arr.shape == (3,) else list(arr) if arr.shape == (n, 3) \
                    else None
                if values is None:
                    raise ValueError(f"options['initial_pose'] must have shape (3,) or ({n}, "
                                     f"3), got {arr.shape}")
            elif name in self.reset_options:
                values = per_env(f"options[{name!r}]", value, n,
                                 lambda v: not isinstance(v, list | tuple))
            else:
                raise ValueError(f"unknown reset options [{name!r}]; accepted: "
                                 f"{', '.join((*self.reset_options, 'reset_mask'))}")
            for i in range(n):
                out[i][name] = values[i]
        return out

    def step(self, actions: ArrayLike, active: ArrayLike | None = None
             ) -> tuple[NDArray[np.float32], NDArray[Any], NDArray[Any], NDArray[Any],
                        dict[str, Any]]:
        """One control period of every environment (volts (N, 3)); see the module for the
        autoreset modes.

        ``active`` (``autoreset_mode`` DISABLED only; None: all): a bool mask (N,) of the
        environments to step. The others hold: their actions are ignored, their observations
        stay, their rewards and ends are 0 and False and their information is masked out
        (``info["_key"]`` False). An evaluation steps the episodes still running this way,
        none past its end, and an ended environment stays ended until it is reset."""
        n = self.num_envs
        if not self._started.all():
            raise RuntimeError("call reset() before step()")
        desired = self._desired
        desired[:] = self._checked(actions)
        mode = self.autoreset_mode
        if active is not None:
            active = self._checked_active(active)
        resetting = self._ended.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        ended_before = self._ended & (True if active is None else active)
        if mode == AutoresetMode.DISABLED and ended_before.any():
            raise RuntimeError(f"environments {np.flatnonzero(ended_before).tolist()} ended; "
                               "with autoreset_mode DISABLED reset them (options['reset_mask'])"
                               " or leave them out of `active` before the next step")
        stepping = ~resetting if active is None else active
        batch = self.batch
        batch.step(desired, None if stepping.all() else stepping)
        out = batch.out
        rewards = np.where(stepping, out[:, kernel.OUTPUT.reward], 0.0)
        terminated = stepping & (out[:, kernel.OUTPUT.terminated] != 0.0)
        truncated = stepping & (out[:, kernel.OUTPUT.truncated] != 0.0)
        self._elapsed[stepping] += 1
        if self.max_episode_steps is not None:
            truncated |= stepping & (self._elapsed >= self.max_episode_steps)
        info = batch.infos()
        masks = {key: stepping for key in info}
        if resetting.any() or mode == AutoresetMode.SAME_STEP:
            ended = terminated | truncated
            if mode == AutoresetMode.SAME_STEP and ended.any():
                info["final_obs"] = np.full(n, None, dtype=object)
                info["final_info"] = _gather([_row_of(info, i) if ended[i] else None
                                              for i in range(n)], n)
                for i in np.flatnonzero(ended).tolist():
                    info["final_obs"][i] = batch.obs[i].copy()
                masks["final_obs"] = masks["final_info"] = ended
                resetting = ended
            if resetting.any():
                resets = [self._reset_row(i, {}) if resetting[i] else None for i in range(n)]
                self._elapsed[resetting] = 0
                if mode == AutoresetMode.NEXT_STEP:
                    rewards[resetting] = 0.0
                    terminated[resetting] = False
                    truncated[resetting] = False
                _merge_resets(info, masks, resets)
        for key, mask in list(masks.items()):
            info["_" + key] = mask.copy()
        if active is None:
            self._ended = terminated | truncated
        else:  # the environments left out keep their state, ended or not
            self._ended = np.where(stepping, terminated | truncated, self._ended)
        if mode == AutoresetMode.SAME_STEP:
            self._ended[:] = False
        return batch.obs.copy(), rewards, terminated, truncated, info

    def _checked_active(self, active: ArrayLike) -> NDArray[np.bool_]:
        """``step``'s ``active`` mask, checked: DISABLED autoreset, bool, shape (N,)."""
        if self.autoreset_mode != AutoresetMode.DISABLED:
            raise ValueError(f"step(active=...) holds environments out of a step, which only "
                             f"autoreset_mode DISABLED allows (this one is "
                             f"{self.autoreset_mode.value!r}): make the vector environment "
                             "with autoreset_mode=AutoresetMode.DISABLED")
        mask = np.asarray(active)
        if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
            raise ValueError(f"active must be a bool array of shape ({self.num_envs},), got "
                             f"{mask.dtype} {mask.shape}")
        return mask.copy()

    def _checked(self, actions: ArrayLike) -> NDArray[np.float64]:
        """The actions (N, 3) (volts, or normalised: the step maps them onto volts at the
        observations just returned); ``ValueError`` naming the environment and the component
        for a non-finite one."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3) (one per slider of "
                             f"each environment), got {a.shape}")
        if not np.isfinite(a).all():
            i, j = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"actions[{i}, {j}] is {a[i, j]}: environment {i}'s "
                             f"action[{j}] must be finite")
        return a

    def close_extras(self, **kwargs: Any) -> None:
        self.batch.close()


def _row_of(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Environment i's entries of a vector info."""
    return {key: _row_of(value, i) if isinstance(value, dict) else value[i]
            for key, value in info.items() if not key.startswith("_")}


def _gather(infos: Sequence[dict[str, Any] | None], n: int) -> dict[str, Any]:
    """Per-environment infos (None: absent) as one vector info with ``_key`` masks."""
    out: dict[str, Any] = {}
    for i, single in enumerate(infos):
        if single is None:
            continue
        for key, value in single.items():
            if isinstance(value, dict):  # a nested dict (metrics): its own arrays and masks
                continue
            if key not in out:
                if isinstance(value, np.ndarray):
                    out[key] = np.zeros((n, *value.shape), dtype=value.dtype)
                elif isinstance(value, bool | int | float | np.number):
                    out[key] = np.zeros(n, dtype=type(value))
                else:
                    out[key] = np.full(n, None, dtype=object)
                out["_" + key] = np.zeros(n, dtype=bool)
            out[key][i] = value
            out["_" + key][i] = True
    nested = {key for single in infos if single is not None
              for key, value in single.items() if isinstance(value, dict)}
    for key in sorted(nested):
        inner = [single.get(key) if single is not None else None for single in infos]
        out[key] = _gather(inner, n)
        out["_" + key] = np.array([value is not None for value in inner])
    return out


def _merge_resets(info: dict[str, Any], masks: dict[str, NDArray[np.bool_]],
                  resets: Sequence[dict[str, Any] | None]) -> None:
    """Put the reset environments' infos into a step's (their entries replace the step's)."""
    n = len(resets)
    for i, single in enumerate(resets):
        if single is None:
            continue
        for key, value in single.items():
            if isinstance(value, dict) and isinstance(info.get(key), dict):
                for sub, v in value.items():  # a nested dict (metrics): its arrays by name
                    info[key][sub][i] = v
                masks[key] = masks[key].copy()
                masks[key][i] = True
                continue
            if key not in info:
                info[key] = (np.zeros((n, *value.shape), dtype=value.dtype)
                             if isinstance(value, np.ndarray)
                             else np.full(n, None, dtype=object))
                masks[key] = np.zeros(n, dtype=bool)
            info[key][i] = value
            masks[key] = masks[key].copy()
            masks[key][i] = True
        for key in masks:
            if key not in single and key not in ("final_obs", "final_info"):
                masks[key] = masks[key].copy()
                masks[key][i] = False


class PRS3TrackVectorEnv(PRS3VectorEnv):
    """N ``PRS3-Track-v0`` environments, batched."""

    def default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        return random_training_reference(params, rng)


class PRS3PointToPointVectorEnv(PRS3VectorEnv):
    """N ``PRS3-PointToPoint-v0`` environments, batched (``set_point_transition`` as for the
    single environment)."""

    def __init__(self, *args: Any, set_point_transition: float = SET_POINT_TRANSITION,
                 **kwargs: Any) -> None:
        self.set_point_transition = check_set_point_transition(set_point_transition)
        super().__init__(*args, **kwargs)

    def default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        return random_set_points(params, rng, self.set_point_transition)


class PRS3RandomizedVectorEnv(PRS3VectorEnv):
    """N environments of a ``...Randomized...-v0`` id, batched: as
    :class:`~prs3_env.envs.randomized.PRS3RandomizedEnv`, each episode of each sub-environment
    runs on a condition of the pool (a robot as built, payload, friction, gain, computation
    delay, encoder noise) drawn by its generator, or the reset option ``"condition"`` (an index
    into the pool, one or a list of N); ``info["condition"]`` describes it at reset.

    A robot as built is a MuJoCo model of its own: the plants are built on first use and kept,
    one per condition and sub-environment that needed it at once.

    Args:
        num_envs: N.
        task: ``"tracking"`` or ``"point_to_point"``.
        conditions, set_name, distribution: the pool (as for the single environment).
        set_point_transition: as for ``PRS3-PointToPoint-v0``.
        other keywords: as for :class:`PRS3VectorEnv`; ``robot``, ``compute_delay``,
            ``sensor_noise`` and ``randomization`` are the conditions' and are refused.
    """

    reset_options = (*PER_ENV_RESET_OPTIONS, "condition")

    def __init__(self, num_envs: int = 1, task: str = "tracking", conditions: int = 64,
                 set_name: str = "train", distribution: Distribution | None = None,
                 set_point_transition: float = SET_POINT_TRANSITION, **kwargs: Any) -> None:
        check_pool_arguments(task, conditions, kwargs)
        self.task = task
        self.set_point_transition = check_set_point_transition(set_point_transition)
        self.pool: list[Condition] = draw_conditions(set_name, conditions, distribution)
        first = self.pool[0]
        super().__init__(num_envs, robot=first.robot(), compute_delay=first.compute_delay_s,
                         sensor_noise=first.sensor_noise_counts, **kwargs)
        #: the pool index of each sub-environment's condition
        self.condition_index = [0] * self.num_envs
        self._spare: dict[int, list[Plant]] = {}

    def default_reference(self, params: RobotParams, rng: np.random.Generator) -> Reference:
        if self.task == "tracking":
            return random_training_reference(params, rng)
        return random_set_points(params, rng, self.set_point_transition)

    def _reset_row(self, i: int, options: dict[str, Any]) -> dict[str, Any]:
        options = dict(options)
        index = pick_condition(options, len(self.pool), self._rng(i))
        condition = self.pool[index]
        self._use(i, index)
        options.setdefault("perturbation", condition.perturbation())
        info = self.batch.reset(i, options)
        info["condition"] = condition.describe()
        return info

    def _use(self, i: int, index: int) -> None:
        """Sub-environment i on pool condition ``index`` (its plant built on first use)."""
        if self.condition_index[i] == index:
            return
        batch = self.batch
        self._spare.setdefault(self.condition_index[i], []).append(batch.plants[i])
        spare = self._spare.get(index)
        condition = self.pool[index]
        plant = spare.pop() if spare else Plant(condition.robot(), batch.sim_options)
        old = batch.settings[i]
        batch.set_plant(i, plant, EnvSettings(old.reference, condition.sensor_noise_counts,
                                              old.randomization, old.action_latency,
                                              condition.compute_delay_s))
        self.condition_index[i] = index
