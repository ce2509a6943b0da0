"""Exact kinematics of the 3-PRS: inverse, forward, velocity, acceleration and workspace.

Conventions in ``docs/conventions.md``; the corrected equations of the paper in
``docs/kinematics.md``. Every function takes one pose, shape (3,), or many, shape (N, 3), and
returns matching shapes. The formulas are written once, compiled on floats, in
:mod:`~prs3_env.robot.kinematics.motion`; the modules below call its row kernels, one pose or
many (a single pose in about 10 microseconds, a thousand in about one millisecond).

* :mod:`~prs3_env.robot.kinematics.geometry`: legs, orientation, parasitic motion;
* :mod:`~prs3_env.robot.kinematics.inverse`: slider positions for task poses;
* :mod:`~prs3_env.robot.kinematics.forward`: task poses for slider positions (Newton);
* :mod:`~prs3_env.robot.kinematics.rates`: Jacobian, joint and task rates, platform motion;
* :mod:`~prs3_env.robot.kinematics.workspace`: the robot's limits.
"""

from prs3_env.robot.kinematics.forward import (
    DEFAULT_TOL,
    ForwardSolution,
    ForwardSolver,
    forward,
    forward_solve,
)
from prs3_env.robot.kinematics.geometry import (
    POSE_NAMES,
    POSE_UNITS,
    KinematicsError,
    PlatformPose,
    full_pose,
    leg_angles,
    leg_frames,
    parasitic_yaw,
    rod_elevations,
    rotation_matrix,
    sphere_centres,
)
from prs3_env.robot.kinematics.inverse import inverse
from prs3_env.robot.kinematics.rates import (
    PlatformMotion,
    jacobian,
    jacobian_dot_times,
    joint_rates,
    platform_motion,
    task_rates,
)
from prs3_env.robot.kinematics.workspace import (
    DEFAULT_MIN_CONDITIONING,
    WorkspaceEvaluation,
    WorkspaceExtent,
    WorkspaceStatus,
    evaluate_workspace,
    first_violation,
    workspace_check,
    workspace_extent,
)

__all__ = [
    "DEFAULT_MIN_CONDITIONING",
    "DEFAULT_TOL",
    "POSE_NAMES",
    "POSE_UNITS",
    "ForwardSolution",
    "ForwardSolver",
    "KinematicsError",
    "PlatformMotion",
    "PlatformPose",
    "WorkspaceEvaluation",
    "WorkspaceExtent",
    "WorkspaceStatus",
    "evaluate_workspace",
    "first_violation",
    "forward",
    "forward_solve",
    "full_pose",
    "inverse",
    "jacobian",
    "jacobian_dot_times",
    "joint_rates",
    "leg_angles",
    "leg_frames",
    "parasitic_yaw",
    "platform_motion",
    "rod_elevations",
    "rotation_matrix",
    "sphere_centres",
    "task_rates",
    "workspace_check",
    "workspace_extent",
]
