"""A sampled task-space trajectory's slider motion and workspace margins, compiled.

An environment samples its reference every control period (``prs3_env.references``): for each
sample, the slider positions, velocities and accelerations and whether the pose is inside the
workspace (:func:`~.workspace.evaluate_workspace`). :func:`trajectory_rows` computes all of it
for a block of samples in one compiled pass, with the kinematics' one implementation
(:mod:`~prs3_env.robot.kinematics.motion`, which :func:`~.workspace.evaluate_workspace` uses
too); ``tests/test_kinematics.py`` checks the verdicts against it.

It decides nothing at a limit: it reports the poses that are *clearly* inside the workspace,
every limit farther than :data:`MARGIN` away. A caller checks any other pose with
:func:`~.workspace.evaluate_workspace`, the one definition of the limits, which also names what a
pose violates.
"""

from __future__ import annotations

import math

import numpy as np

from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics.motion import (
    FRAME,
    LEG_CS,
    MARGIN,
    MIN_CONDITIONING,
    ROD_LENGTH,
    ROD_MAX,
    ROD_MIN,
    SLIDER_MAX,
    SLIDER_MIN,
    SPHERICAL_MAX,
    TWIST,
    WORK,
    conditioning_of,
    elevation_of,
    frame_into,
    motion_geometry,
    motion_into,
    sphere_into,
    spherical_angle_of,
)

#: What :func:`trajectory_rows` needs of a robot and of the conditioning limit (0: none).
trajectory_geometry = motion_geometry

@jit
def trajectory_rows(geometry, pose, pose_d, pose_dd, q, qd, qdd, inside):  # pragma: no cover
    """For each row of ``pose``, ``pose_d``, ``pose_dd`` (M, 3) [m, rad; per s; per s^2]: the
    slider positions ``q`` [m], velocities ``qd`` [m/s] and accelerations ``qdd`` [m/s^2], and
    ``inside``: True when the pose is finite and clearly inside the workspace (every limit
    more than :data:`MARGIN` away). Returns the number of rows not clearly inside."""
    doubtful = 0
    fr = np.empty(FRAME)
    twist = np.empty(TWIST)
    work = np.empty(WORK)
    jac = np.empty((3, 3))
    cols = np.empty((2, 5))
    for k in range(pose.shape[0]):
        ok = True
        for j in range(3):
            if not (math.isfinite(pose[k, j]) and math.isfinite(pose_d[k, j])
                    and math.isfinite(pose_dd[k, j])):
                ok = False
        if ok:
            frame_into(geometry, pose[k], fr)
            ok = motion_into(geometry, fr, pose_d[k], pose_dd[k], twist, q[k], qd[k], qdd[k],
                             work)
            ok = ok and _clearly_inside(geometry, fr, q[k], jac, cols, work)
        inside[k] = ok
        if not ok:
            doubtful += 1
    return doubtful


@jit
def _clearly_inside(geo, fr, q, jac, cols, work):  # pragma: no cover
    """Stroke, rod joints, spherical joints and conditioning, each more than MARGIN inside."""
    sph = np.empty(3)
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        if not (q[i] - geo[SLIDER_MIN] > MARGIN and geo[SLIDER_MAX] - q[i] > MARGIN):
            return False
        psi = elevation_of(geo[ROD_LENGTH], sphere_into(geo, fr, i, sph))
        if not (psi - geo[ROD_MIN] > MARGIN and geo[ROD_MAX] - psi > MARGIN):
            return False
        if not geo[SPHERICAL_MAX] - spherical_angle_of(fr, i, c, s, psi) > MARGIN:
            return False
    if geo[MIN_CONDITIONING] > 0.0:
        return conditioning_of(geo, fr, jac, cols, work) - geo[MIN_CONDITIONING] > MARGIN
    return True
