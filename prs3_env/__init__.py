"""prs3_env: the 3-PRS parallel manipulator of Vallés et al. (2012) as a robot model, a MuJoCo
closed-chain simulation and Gymnasium environments.

Layers, each importing only those before it (``docs/architecture.md``):

* :mod:`prs3_env.robot`: parameters, kinematics, dynamics, sensors, the run-log format (numpy,
  scipy and numba only: the robot's own PC needs no simulator);
* :mod:`prs3_env.references`, :mod:`prs3_env.observation`, :mod:`prs3_env.policy`,
  :mod:`prs3_env.action`: task-space references, the observation pipeline, the policy interface
  shared with the hardware, and the normalised action's map onto volts;
* :mod:`prs3_env.sim`: the MuJoCo plant;
* :mod:`prs3_env.envs`: the Gymnasium environments ``PRS3-Track-v0`` and
  ``PRS3-PointToPoint-v0`` (volts), and ``PRS3-TrackNormalized-v0`` and
  ``PRS3-PointToPointNormalized-v0`` (the same with actions in [-1, 1] about the gravity hold),
  and ``PRS3-TrackRandomized-v0`` and ``PRS3-PointToPointRandomized-v0`` (each episode on
  another plant and loop of the robustness protocol's training distribution), with their
  ``...RandomizedNormalized-v0`` variants ("Normalized" in an id names the action interface
  alone);
* :mod:`prs3_env.identification`: identification of the dynamic model from run logs.

Importing this package imports neither MuJoCo nor Gymnasium. The environments are registered
with Gymnasium as soon as both this package and Gymnasium are imported, in either order, so
``import prs3_env; gymnasium.make("PRS3-Track-v0")`` works as usual.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import sys
from types import ModuleType

# Headless machines (no X display): render offscreen through EGL unless the user chose a
# backend. MuJoCo reads MUJOCO_GL when it is first imported, so this must come first.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

EPISODE_STEPS = 1000  # 10 s at the 10 ms control period

_TRACK = "prs3_env.envs.track_v0:PRS3TrackEnv"
_POINT_TO_POINT = "prs3_env.envs.point_to_point_v0:PRS3PointToPointEnv"
_RANDOMIZED = "prs3_env.envs.randomized:PRS3RandomizedEnv"

#: Gymnasium id -> (entry point of the environment class, its default arguments). "Normalized"
#: in an id names the action interface alone: actions in [-1, 1] about the gravity hold
#: (``prs3_env.action``) instead of volts; observations and rewards are the same.
ENVIRONMENTS: dict[str, tuple[str, dict[str, str]]] = {
    "PRS3-Track-v0": (_TRACK, {}),
    "PRS3-PointToPoint-v0": (_POINT_TO_POINT, {}),
    "PRS3-TrackNormalized-v0": (_TRACK, {"action_scale": "normalized"}),
    "PRS3-PointToPointNormalized-v0": (_POINT_TO_POINT, {"action_scale": "normalized"}),
    "PRS3-TrackRandomized-v0": (_RANDOMIZED, {"task": "tracking"}),
    "PRS3-PointToPointRandomized-v0": (_RANDOMIZED, {"task": "point_to_point"}),
    "PRS3-TrackRandomizedNormalized-v0": (_RANDOMIZED, {"task": "tracking",
                                                        "action_scale": "normalized"}),
    "PRS3-PointToPointRandomizedNormalized-v0": (_RANDOMIZED, {"task": "point_to_point",
                                                               "action_scale": "normalized"}),
}
#: Gymnasium id -> entry point of its batched vector environment: what
#: ``gymnasium.make_vec(id, num_envs)`` builds by default (``vectorization_mode=
#: "vector_entry_point"``; ``"sync"`` and ``"async"`` still wrap single environments).
VECTOR_ENTRY_POINTS = {
    "PRS3-Track-v0": "prs3_env.envs.vector:PRS3TrackVectorEnv",
    "PRS3-PointToPoint-v0": "prs3_env.envs.vector:PRS3PointToPointVectorEnv",
    "PRS3-TrackNormalized-v0": "prs3_env.envs.vector:PRS3TrackVectorEnv",
    "PRS3-PointToPointNormalized-v0": "prs3_env.envs.vector:PRS3PointToPointVectorEnv",
    "PRS3-TrackRandomized-v0": "prs3_env.envs.vector:PRS3RandomizedVectorEnv",
    "PRS3-PointToPointRandomized-v0": "prs3_env.envs.vector:PRS3RandomizedVectorEnv",
    "PRS3-TrackRandomizedNormalized-v0": "prs3_env.envs.vector:PRS3RandomizedVectorEnv",
    "PRS3-PointToPointRandomizedNormalized-v0": "prs3_env.envs.vector:PRS3RandomizedVectorEnv",
}


def register_environments() -> None:
    """Register the environments with Gymnasium (idempotent; imports Gymnasium)."""
    import gymnasium as gym

    for env_id, (entry_point, kwargs) in ENVIRONMENTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=EPISODE_STEPS,
                         kwargs=dict(kwargs),
                         vector_entry_point=VECTOR_ENTRY_POINTS.get(env_id))


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder):
    """Registers the environments right after ``gymnasium`` itself is first imported.

    It finds nothing itself: on the import of ``gymnasium`` it wraps the real loader so that
    :func:`register_environments` runs once the package is initialised, then removes itself.
    """

    def find_spec(self, fullname: str, path: object = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        loader = spec.loader
        exec_module = loader.exec_module

        def exec_and_register(module: ModuleType) -> None:
            exec_module(module)
            register_environments()

        loader.exec_module = exec_and_register  # type: ignore[method-assign]
        return spec


if "gymnasium" in sys.modules:
    register_environments()
elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterAfterGymnasium())

__all__ = ["ENVIRONMENTS", "EPISODE_STEPS", "VECTOR_ENTRY_POINTS", "register_environments"]
