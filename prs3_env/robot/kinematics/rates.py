"""Velocity and acceleration kinematics of the 3-PRS: Jacobian, joint and task rates, platform
motion.

Differentiating the leg-plane constraints ``t_i . P_i = 0`` once gives the parasitic rates
(x, y, yaw); twice, their accelerations. ``q_i = P_iz - sqrt(l^2 - w_i^2)`` with
``w_i = u_i . P_i - g`` gives the slider rates. The formulas are written once, compiled, in
:mod:`~prs3_env.robot.kinematics.motion`; these are their NumPy face, one pose or many.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.kinematics import motion
from prs3_env.robot.kinematics.geometry import as_pose, scalar_pose
from prs3_env.robot.params import RobotParams


@dataclass(frozen=True)
class PlatformMotion:
    """Platform motion for task trajectory points, base frame, shapes (N, ...).

    position [m], rotation, velocity [m/s], angular_velocity [rad/s], acceleration [m/s^2],
    angular_acceleration [rad/s^2] of the platform origin; yaw, yaw_rate, yaw_acceleration of the
    parasitic yaw; q, qd, qdd of the sliders [m, m/s, m/s^2].
    """

    position: NDArray
    rotation: NDArray
    velocity: NDArray
    angular_velocity: NDArray
    acceleration: NDArray
    angular_acceleration: NDArray
    yaw: NDArray
    yaw_rate: NDArray
    yaw_acceleration: NDArray
    q: NDArray
    qd: NDArray
    qdd: NDArray


def _rates_input(pose, pose_d, pose_dd):
    x, _ = as_pose(pose)
    xd, _ = as_pose(pose_d, "pose rate")
    xdd = np.zeros(3) if pose_dd is None else as_pose(pose_dd, "pose acceleration")[0]
    single = x.ndim == 1 and xd.ndim == 1 and xdd.ndim == 1
    return x, xd, xdd, single


def platform_motion(params: RobotParams, pose: ArrayLike, pose_d: ArrayLike,
                    pose_dd: ArrayLike | None = None) -> PlatformMotion:
    """Full platform motion and slider rates for pose, pose rate and pose acceleration.

    The parasitic rates (x, y, yaw) follow from differentiating the leg-plane constraints
    ``t_i . P_i = 0`` once and twice; the slider rates from ``q_i = P_iz - sqrt(l^2 - w_i^2)``
    (:func:`~prs3_env.robot.kinematics.motion.motion_into`). Inputs of shape (3,) or (N, 3)
    [m, rad; per s; per s^2]; outputs batched, shape (N, ...); NaN sliders where a rod cannot
    reach its sphere.
    """
    x, xd, xdd, _ = _rates_input(pose, pose_d, pose_dd)
    n = max(len(a) if a.ndim == 2 else 1 for a in (x, xd, xdd))
    x, xd, xdd = (np.ascontiguousarray(np.broadcast_to(a, (n, 3))) for a in (x, xd, xdd))
    position, q, qd, qdd = (np.empty((n, 3)) for _ in range(4))
    rotation, yaw, twist = np.empty((n, 9)), np.empty(n), np.empty((n, motion.TWIST))
    motion.motion_rows(motion.geometry_of(params), x, xd, xdd, position, rotation, yaw, twist,
                       q, qd, qdd)

    def part(at: int, size: int = 3) -> NDArray[np.float64]:
        return twist[:, at:at + size] if size > 1 else twist[:, at]

    return PlatformMotion(position, rotation.reshape(n, 3, 3), part(motion.VEL),
                          part(motion.OMEGA), part(motion.ACC), part(motion.ALPHA), yaw,
                          part(motion.YAW_RATE, 1), part(motion.YAW_ACC, 1), q, qd, qdd)


def jacobian(params: RobotParams, pose: ArrayLike) -> NDArray[np.float64]:
    """Jacobian ``J = dq / d(z, roll, pitch)`` with ``qd = J pose_d``, shape (..., 3, 3)
    (:func:`~prs3_env.robot.kinematics.motion.velocity_map_into`).

    Column 0 is all ones: pure heave moves every slider by the same amount.
    """
    scalar = scalar_pose(pose)
    arr = np.array(scalar, dtype=float) if scalar is not None else as_pose(pose)[0]
    rows = np.ascontiguousarray(arr.reshape(-1, 3), dtype=float)
    jac = np.empty((len(rows), 3, 3))
    motion.jacobian_rows(motion.geometry_of(params), rows, jac)
    return jac[0] if arr.ndim == 1 else jac


def joint_rates(params: RobotParams, pose: ArrayLike, pose_d: ArrayLike,
                pose_dd: ArrayLike | None = None) -> tuple[NDArray, NDArray]:
    """Slider velocity [m/s] and acceleration [m/s^2]: ``qd = J pose_d``,
    ``qdd = J pose_dd + Jd pose_d``. Shapes (3,) for one pose, (N, 3) for many."""
    x, xd, xdd, single = _rates_input(pose, pose_d, pose_dd)
    if single:  # one pose: straight to the kernel, without the whole motion's arrays
        out = np.empty((7, 3))
        motion.motion_rows(motion.geometry_of(params), x[None], xd[None], xdd[None], out[0:1],
                           np.empty((1, 9)), out[1, 0:1], np.empty((1, motion.TWIST)),
                           out[2:3], out[3:4], out[4:5])
        return out[3], out[4]
    mot = platform_motion(params, x, xd, xdd)
    return mot.qd, mot.qdd


def jacobian_dot_times(params: RobotParams, pose: ArrayLike,
                       pose_d: ArrayLike) -> NDArray[np.float64]:
    """The velocity-product term ``Jd pose_d`` [m/s^2] (slider acceleration at pose_dd = 0)."""
    return joint_rates(params, pose, pose_d)[1]


def task_rates(params: RobotParams, pose: ArrayLike, qd: ArrayLike,
               qdd: ArrayLike | None = None) -> tuple[NDArray, NDArray]:
    """Inverse of :func:`joint_rates`: ``pose_d = J^-1 qd``, ``pose_dd = J^-1 (qdd - Jd pose_d)``.

    Returns zeros for pose_dd when qdd is None. Shapes (3,) for one pose, (N, 3) for many.
    """
    arr, _ = as_pose(pose)
    qd_arr = np.asarray(qd, dtype=float)
    jac = jacobian(params, arr)
    pose_d = np.linalg.solve(jac, qd_arr[..., None])[..., 0]
    if qdd is None:
        return pose_d, np.zeros_like(pose_d)
    bias = joint_rates(params, arr, pose_d)[1]
    pose_dd = np.linalg.solve(jac, (np.asarray(qdd, dtype=float) - bias)[..., None])[..., 0]
    return pose_d, pose_dd

