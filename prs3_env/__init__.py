"""prs3_env: the 3-PRS parallel manipulator of Valles et al. (2012) as parameters, exact
kinematics and a MuJoCo closed-chain plant driven by amplifier voltages.

Main entry points:

* :class:`RobotParams`: every physical value, from a TOML robot file (``RobotParams.default()``).
* :mod:`prs3_env.kinematics`: ``inverse``, ``forward``, ``full_pose``, ``jacobian``,
  ``joint_rates``, ``task_rates``, ``workspace_check``.
* :class:`Plant`: the MuJoCo model with voltage inputs; :mod:`prs3_env.sensors`: the encoder
  and DAC models shared with the hardware bridge.
"""

import os

# Headless machines (no X display): render offscreen through EGL unless the user chose a
# backend. MuJoCo reads MUJOCO_GL when it is first imported, so this must come first.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

from prs3_env.kinematics import KinematicsError  # noqa: E402
from prs3_env.model_builder import SimOptions, build_mjcf, build_model  # noqa: E402
from prs3_env.params import RobotParams, RobotParamsError  # noqa: E402
from prs3_env.plant import Plant, PlantError  # noqa: E402

EPISODE_STEPS = 1000  # 10 s at the 10 ms control period


def _register() -> None:
    import gymnasium as gym

    for env_id, entry in (("PRS3-Track-v0", "prs3_env.envs.track_v0:PRS3TrackEnv"),
                          ("PRS3-PointToPoint-v0",
                           "prs3_env.envs.point_to_point_v0:PRS3PointToPointEnv")):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, max_episode_steps=EPISODE_STEPS)


_register()

__all__ = [
    "KinematicsError",
    "Plant",
    "PlantError",
    "RobotParams",
    "RobotParamsError",
    "SimOptions",
    "build_mjcf",
    "build_model",
]
