"""Geometry of the 3-PRS: legs, platform orientation and parasitic motion, input checks.

Conventions (``docs/conventions.md``; the corrected equations of ``docs/kinematics.md``):

* Base frame: origin at the centre of the base plane, z up. Leg i (i = 0, 1, 2) lies at angle
  ``th_i = th0 + i 2 pi / 3``; ``u_i = (cos th_i, sin th_i, 0)`` is its radial unit vector and
  ``t_i = (-sin th_i, cos th_i, 0)`` its tangent. Guide i is the vertical line through ``g u_i``.
* Sphere i sits at ``h u_i`` in the platform frame, whose origin is the centroid of the three
  sphere centres. Orientation by X-Y-Z fixed angles ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
* Task pose ``(z [m], roll [rad], pitch [rad])``: heave = height of the platform origin above the
  base plane. Yaw and the x, y translations are parasitic: fixed by the pose.
* Rod elevation ``psi_i`` [rad]: angle between rod i and the base plane, measured from the inward
  horizontal ``-u_i`` (pi/2 = vertical).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.kinematics import motion
from prs3_env.robot.kinematics.motion import TWO_PI_3, leg_cos_sin_of
from prs3_env.robot.params import RobotParams

POSE_NAMES = ("heave", "roll", "pitch")
POSE_UNITS = ("m", "rad", "rad")


class KinematicsError(ValueError):
    """A pose or slider position is invalid, out of reach, or the solver did not converge."""


def leg_angles(params: RobotParams) -> NDArray[np.float64]:
    """Angles th_i of the three legs about the base z axis [rad], shape (3,)."""
    # float64 at run time; numpy's stubs type a float times an integer array as floating[Any]
    return cast(NDArray[np.float64], params.first_leg_angle + TWO_PI_3 * np.arange(3))


def leg_frames(params: RobotParams) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Radial unit vectors u_i and tangents t_i (revolute axes), each shape (3, 3) [leg, xyz]."""
    th = leg_angles(params)
    u = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=1)
    t = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=1)
    return u, t


def leg_cos_sin(params: RobotParams) -> tuple[tuple[float, float], ...]:
    """(cos th_i, sin th_i) of the three legs, as plain floats for the scalar paths."""
    return leg_cos_sin_of(params.first_leg_angle)


def rotation_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> NDArray[np.float64]:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (X-Y-Z fixed angles, eq. 6 corrected), (..., 3, 3)
    (:func:`~.motion.rotation_into`)."""
    g, b, a = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (roll, pitch, yaw)))
    out = np.empty((g.size, 9))
    motion.rotation_rows(np.ascontiguousarray(g).ravel(), np.ascontiguousarray(b).ravel(),
                         np.ascontiguousarray(a).ravel(), out)
    return out.reshape(*g.shape, 3, 3)


def parasitic_yaw(roll: ArrayLike, pitch: ArrayLike) -> NDArray[np.float64] | float:
    """Yaw forced by the three leg planes, ``atan2(s_b s_g, c_b + c_g)`` (eq. 7) [rad]
    (:func:`~.motion.parasitic_yaw_of`); a float for scalar angles."""
    g, b = np.broadcast_arrays(np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float))
    out = np.empty(g.size)
    motion.parasitic_yaw_rows(np.ascontiguousarray(g).ravel(), np.ascontiguousarray(b).ravel(),
                              out)
    return float(out[0]) if g.ndim == 0 else out.reshape(g.shape)


# --- input checking -----------------------------------------------------------------------------

def as_pose(pose: ArrayLike, what: str = "pose") -> tuple[NDArray[np.float64], bool]:
    arr = np.asarray(pose, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise KinematicsError(f"{what} must have shape (3,) or (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        col = int(bad[-1])
        where = f"row {int(bad[0])}, " if arr.ndim == 2 else ""
        raise KinematicsError(
            f"{what} has a non-finite {_coord_name(what, col)} ({where}value {arr[tuple(bad)]})")
    return arr, arr.ndim == 1


def scalar_pose(pose: ArrayLike) -> tuple[float, float, float] | None:
    """The pose as three finite floats when it is a single pose; None otherwise (slow path)."""
    if isinstance(pose, np.ndarray) and pose.shape == (3,) or (
            isinstance(pose, tuple | list) and len(pose) == 3):
        try:
            z, a, b = float(pose[0]), float(pose[1]), float(pose[2])
        except (TypeError, ValueError):
            return None
        if math.isfinite(z) and math.isfinite(a) and math.isfinite(b):
            return z, a, b
    return None


def _coord_name(what: str, col: int) -> str:
    if what.startswith("pose"):
        return f"{POSE_NAMES[col]} [{POSE_UNITS[col]}]"
    return f"component {col} (slider {col})"



# --- the platform in full -----------------------------------------------------------------------

@dataclass(frozen=True)
class PlatformPose:
    """Full platform pose in the base frame for a task pose.

    position: platform origin (centroid of the sphere centres) [m], shape (..., 3).
    rotation: platform-to-base rotation, shape (..., 3, 3).
    yaw: parasitic yaw [rad], shape (...).
    """

    position: NDArray[np.float64]
    rotation: NDArray[np.float64]
    yaw: NDArray[np.float64]


@dataclass(frozen=True)
class PoseGeometry:
    """What a pose fixes of the robot, base frame, shapes (N, ...): the platform origin
    ``position`` [m], ``rotation``, parasitic ``yaw`` [rad]; per leg the sphere centres
    ``spheres`` (N, 3 legs, 3 xyz) [m], their horizontal ``offset`` w from the guide [m], the
    rod ``elevation`` [rad] and the ``spherical`` joint angle [rad] (out of reach, ``|w| >= l``:
    as for a rod lying flat)."""

    position: NDArray[np.float64]
    rotation: NDArray[np.float64]
    yaw: NDArray[np.float64]
    spheres: NDArray[np.float64]
    offset: NDArray[np.float64]
    elevation: NDArray[np.float64]
    spherical: NDArray[np.float64]


def pose_geometry(params: RobotParams, pose: ArrayLike) -> PoseGeometry:
    """:class:`PoseGeometry` of task poses (3,) or (N, 3), batched (:func:`~.motion.pose_rows`)."""
    arr, _ = as_pose(pose)
    rows = np.ascontiguousarray(arr.reshape(-1, 3))
    n = len(rows)
    out = PoseGeometry(np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n), np.empty((n, 3, 3)),
                       np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)))
    motion.pose_rows(motion.geometry_of(params), rows, out.position, out.rotation.reshape(n, 9),
                     out.yaw, out.spheres, out.offset, out.elevation, out.spherical)
    return out


def full_pose(params: RobotParams, pose: ArrayLike) -> PlatformPose:
    """Platform position, rotation and parasitic yaw for task pose(s) (errata formulas)."""
    single = np.ndim(pose) == 1
    geo = pose_geometry(params, pose)
    if single:
        return PlatformPose(geo.position[0], geo.rotation[0], geo.yaw[0])
    return PlatformPose(geo.position, geo.rotation, geo.yaw)


def sphere_centres(params: RobotParams, pose: ArrayLike) -> NDArray[np.float64]:
    """Sphere centres P_i in the base frame [m], shape (..., 3 legs, 3 xyz)."""
    spheres = pose_geometry(params, pose).spheres
    return spheres[0] if np.ndim(pose) == 1 else spheres


def rod_elevations(params: RobotParams, pose: ArrayLike) -> NDArray[np.float64]:
    """Rod elevations psi_i above the base plane [rad] for task pose(s), shape (..., 3)."""
    psi = pose_geometry(params, pose).elevation
    return psi[0] if np.ndim(pose) == 1 else psi


def elevations_of_pose(params: RobotParams, pose: tuple[float, float, float]) -> list[float]:
    """Rod elevations for one task pose: the warm start of :func:`forward`."""
    return [float(x) for x in pose_geometry(params, pose).elevation[0]]
