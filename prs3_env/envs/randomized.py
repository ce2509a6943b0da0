"""Every episode on another plant and loop: domain randomisation over a condition distribution.

:class:`PRS3RandomizedEnv` holds a pool of conditions of :mod:`prs3_env.envs.conditions` (by
default the robustness protocol's first 64 ``train`` conditions: robots as built, payloads,
friction, amplifier gains, computation delays, encoder noise) and at each reset runs the episode
in the environment of one of them, drawn by the episode's seed. The environments are built
lazily, one per condition, and kept: a robot as built is a MuJoCo model of its own. Everything
a policy sees is the same for every condition (observation layout, action space, the drawing
``params``), as it is for one controller facing many built robots.

=================  ==========================================================================
argument           meaning
=================  ==========================================================================
``task``           ``"tracking"`` (:class:`~prs3_env.envs.track_v0.PRS3TrackEnv`) or
                   ``"point_to_point"``
``conditions``     how many conditions of the set the pool holds (default 64)
``set_name``       ``"train"`` (default) or ``"eval"``
``distribution``   the :class:`~prs3_env.envs.conditions.Distribution` (default: the protocol's)
other keywords     passed to every environment (``action_scale``, ``reference``, ``reward``...);
                   ``robot``, ``compute_delay``, ``sensor_noise`` and ``randomization`` are the
                   conditions' and are refused
=================  ==========================================================================

Registered as ``PRS3-TrackRandomized-v0`` and ``PRS3-PointToPointRandomized-v0`` (volts) and
``PRS3-TrackRandomizedNormalized-v0`` and ``PRS3-PointToPointRandomizedNormalized-v0``
(``action_scale="normalized"``: "Normalized" in an id names the action interface alone);
``gymnasium.make_vec`` of each builds the batched
:class:`~prs3_env.envs.vector.PRS3RandomizedVectorEnv`. Options may be plain data (``reward``
as a dict or as its keywords, ``physics_limits``...): ``env.spec`` keeps them so.

``info["condition"]`` names the episode's condition at reset; ``reset(options=...)`` accepts the
inner environments' options, and ``"condition"`` (an index into the pool) to choose one.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec
from numpy.typing import ArrayLike, NDArray

from prs3_env.envs.base import PRS3BaseEnv
from prs3_env.envs.conditions import Condition, Distribution, draw_conditions
from prs3_env.envs.options import plain_spec
from prs3_env.envs.point_to_point_v0 import PRS3PointToPointEnv
from prs3_env.envs.track_v0 import PRS3TrackEnv

TASKS: dict[str, type[PRS3BaseEnv]] = {"tracking": PRS3TrackEnv,
                                       "point_to_point": PRS3PointToPointEnv}
CONDITION_ARGUMENTS = ("robot", "compute_delay", "sensor_noise", "randomization")


def check_pool_arguments(task: str, conditions: int, env_kwargs: Mapping[str, Any]) -> None:
    """The arguments of a randomized environment (single or vector): a known task, at least
    one condition, none of the conditions' own keywords; ``ValueError`` naming the one
    that is wrong."""
    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    taken = sorted(set(env_kwargs) & set(CONDITION_ARGUMENTS))
    if taken:
        raise ValueError(f"{taken} are the conditions' own (each episode draws them); pass "
                         "a Distribution instead")
    if conditions < 1:
        raise ValueError(f"conditions must be at least 1, got {conditions}")


def pick_condition(options: dict[str, Any], pool_size: int, rng: np.random.Generator) -> int:
    """The pool index of an episode: ``options["condition"]`` (taken out of ``options``;
    ``ValueError`` unless it indexes the pool), else one drawn uniformly with ``rng``."""
    index = options.pop("condition", None)
    if index is None:
        return int(rng.integers(pool_size))
    if not (isinstance(index, int | np.integer) and 0 <= index < pool_size):
        raise ValueError(f"condition must index the pool of {pool_size}, got {index!r}")
    return int(index)


class PRS3RandomizedEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """The tracking (or point-to-point) task, each episode on one condition of a pool drawn
    from a plant and loop distribution (see the module docstring for the arguments)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 100}
    _spec: EnvSpec | None = None

    def __init__(self, task: str = "tracking", conditions: int = 64, set_name: str = "train",
                 distribution: Distribution | None = None, **env_kwargs: Any) -> None:
        check_pool_arguments(task, conditions, env_kwargs)
        self.task = task
        self.pool: list[Condition] = draw_conditions(set_name, conditions, distribution)
        self._env_kwargs = dict(env_kwargs)
        self._envs: dict[int, PRS3BaseEnv] = {}
        first = self.environment(0)
        self.action_space = first.action_space
        self.observation_space = first.observation_space
        self.render_mode = first.render_mode
        self.params = first.params          # the drawing: the same for every condition
        self.obs_layout = first.obs_layout
        self.dt = first.dt
        self.condition: Condition = self.pool[0]
        self._active: PRS3BaseEnv = first

    @property
    def spec(self) -> EnvSpec | None:
        """The :class:`~gymnasium.envs.registration.EnvSpec` ``gymnasium.make`` set, its
        options as plain data (:func:`~prs3_env.envs.options.plain_kwargs`): ``make(env.spec)``
        and its JSON round trip build the same environment."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        self._spec = plain_spec(value)

    def environment(self, index: int) -> PRS3BaseEnv:
        """The environment of pool condition ``index`` (built on first use)."""
        env = self._envs.get(index)
        if env is None:
            cond = self.pool[index]
            env = TASKS[self.task](**{**self._env_kwargs, **cond.env_kwargs()})
            self._envs[index] = env
        return env

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        index = pick_condition(options, len(self.pool), self.np_random)
        self.condition = self.pool[index]
        self._active = self.environment(index)
        options.setdefault("perturbation", self.condition.perturbation())
        obs, info = self._active.reset(seed=int(self.np_random.integers(2**31)),
                                       options=options)
        info["condition"] = self.condition.describe()
        return obs, info

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict]:
        return self._active.step(action)

    def render(self) -> Any:
        return self._active.render()

    def close(self) -> None:
        for env in self._envs.values():
            env.close()

    @property
    def environments(self) -> Mapping[int, PRS3BaseEnv]:
        """The environments built so far, by pool index."""
        return self._envs
