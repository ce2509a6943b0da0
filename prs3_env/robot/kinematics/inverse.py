"""Inverse kinematics of the 3-PRS: slider positions for task poses (the corrected eqs. 8-10).

``q_i = P_iz - sqrt(l_a^2 - (u_i . P_i - g)^2)`` with ``P_i = p + R h u_i``: the height of slider
i's revolute axis above the base plane, the slider below its sphere (``docs/kinematics.md``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.kinematics import motion
from prs3_env.robot.kinematics.geometry import (
    KinematicsError,
    as_pose,
    pose_geometry,
    scalar_pose,
)
from prs3_env.robot.params import RobotParams


def inverse(params: RobotParams, pose: ArrayLike, *, check_stroke: bool = True) -> NDArray:
    """Slider positions q [m] for task pose(s) ``(z [m], roll [rad], pitch [rad])``.

    ``q_i = P_iz - sqrt(l_a^2 - (u_i . P_i - g)^2)`` with ``P_i = p + R h u_i`` (errata;
    :func:`~.motion.inverse_rows`). Raises :class:`KinematicsError` naming the leg when a rod
    cannot reach its sphere, or, with ``check_stroke``, when a slider would leave its stroke
    ``[slider_min, slider_max]``.
    """
    scalar = scalar_pose(pose)
    arr = np.array(scalar, dtype=float) if scalar is not None else as_pose(pose)[0]
    rows = arr.reshape(-1, 3)
    q = np.empty_like(rows)
    if motion.inverse_rows(motion.geometry_of(params), rows, q):
        k, leg = (int(x) for x in np.argwhere(np.isnan(q))[0])
        w = float(pose_geometry(params, rows[k]).offset[0, leg])
        raise KinematicsError(("" if arr.ndim == 1 else f"row {k}: ")
                              + _unreachable_msg(params, leg, w, rows[k]))
    if arr.ndim == 1:
        out = q[0]
        if check_stroke and not all(params.slider_min <= x <= params.slider_max for x in out):
            _check_stroke(params, out, arr)
        return out
    if check_stroke:
        _check_stroke(params, q, arr)
    return q


def _unreachable_msg(params: RobotParams, leg: int, w: float, pose) -> str:
    return (f"pose (z={pose[0]:.6g} m, roll={pose[1]:.6g} rad, pitch={pose[2]:.6g} rad) is out "
            f"of reach: sphere {leg} lies {abs(w):.6g} m from guide {leg} horizontally, more "
            f"than the rod length {params.rod_length} m")


def _check_stroke(params: RobotParams, q: NDArray, pose: NDArray) -> None:
    lo, hi = params.slider_min, params.slider_max
    bad = (q < lo) | (q > hi)
    if np.any(bad):
        idx = tuple(np.argwhere(bad)[0])
        leg = idx[-1]
        where = f"row {idx[0]}: " if q.ndim == 2 else ""
        pz = pose[idx[0]] if q.ndim == 2 else pose
        raise KinematicsError(
            f"{where}pose (z={pz[0]:.6g} m, roll={pz[1]:.6g} rad, pitch={pz[2]:.6g} rad) needs "
            f"slider {leg} at {q[idx]:.6g} m, outside its stroke [{lo:.6g}, {hi:.6g}] m")

