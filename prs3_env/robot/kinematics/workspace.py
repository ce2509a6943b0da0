"""The workspace of the 3-PRS: where task poses stand against the robot's limits.

One set of limits, evaluated in one place (:func:`evaluate_workspace`, vectorised over poses):

* reach: every rod reaches its sphere;
* stroke: every slider inside ``[slider_min, slider_max]``;
* rod joints: every rod elevation inside ``[rod_elevation_min, rod_elevation_max]``;
* spherical joints: every rod within ``spherical_joint_max_angle`` of the platform normal;
* singularity: the conditioning ``1 / cond(J diag(1, 1/h, 1/h))`` at least ``min_conditioning``.

:func:`workspace_check` reports on one pose (every violated limit, never raises);
:func:`first_violation` finds the earliest sample of a trajectory outside the workspace (the
references use it to refuse a trajectory, naming the time and the limit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.kinematics import motion
from prs3_env.robot.kinematics.geometry import KinematicsError, as_pose, pose_geometry
from prs3_env.robot.params import RobotParams

#: The limits in order of precedence (an unreachable pose has no slider positions to check).
LIMITS = ("reach", "stroke_low", "stroke_high", "rod_low", "rod_high", "spherical", "singular")
DEFAULT_MIN_CONDITIONING = 0.05


@dataclass(frozen=True)
class WorkspaceEvaluation:
    """Every limit for N poses (shapes (N, 3) per leg, (N,) per pose; NaN where unreachable).

    q [m]; stroke_margin [m] (distance to the nearest end stop, negative outside);
    rod_elevation [rad]; rod_margin [rad]; spherical_angle [rad]; conditioning in (0, 1];
    sphere_offset [m]: horizontal distance of each sphere from its guide (the reach test);
    violated (N, len(LIMITS), 3): which limit fails on which leg (the singularity on leg 0).
    """

    q: NDArray
    stroke_margin: NDArray
    rod_elevation: NDArray
    rod_margin: NDArray
    spherical_angle: NDArray
    conditioning: NDArray
    sphere_offset: NDArray
    violated: NDArray
    min_conditioning: float

    def inside(self) -> NDArray[np.bool_]:
        """True for the poses inside the workspace, shape (N,)."""
        # (N, limit, leg) reduced over two axes is an array; numpy's stubs allow a scalar too
        return cast(NDArray[np.bool_], ~self.violated.any(axis=(1, 2)))

    def reasons(self, params: RobotParams, row: int) -> list[str]:
        """Readable reasons pose ``row`` is outside, in order of precedence (empty inside)."""
        out = []
        for c, name in enumerate(LIMITS):
            for leg in np.flatnonzero(self.violated[row, c]):
                out.append(self._reason(params, name, int(leg), row))
        return out

    def _reason(self, params: RobotParams, limit: str, i: int, row: int) -> str:
        lo, hi = params.slider_min, params.slider_max
        if limit == "reach":
            return (f"rod {i} cannot reach its sphere (out of reach): sphere {i} lies "
                    f"{abs(self.sphere_offset[row, i]):.4f} m from guide {i} horizontally, more "
                    f"than the rod length {params.rod_length:.4g} m")
        if limit in ("stroke_low", "stroke_high"):
            side = "below" if limit == "stroke_low" else "above"
            return (f"slider {i} at {self.q[row, i]:.4f} m is {side} its stroke "
                    f"[{lo:.4g}, {hi:.4g}] m")
        if limit in ("rod_low", "rod_high"):
            side, name, value = (("below", "rod_elevation_min", params.rod_elevation_min)
                                 if limit == "rod_low" else
                                 ("above", "rod_elevation_max", params.rod_elevation_max))
            return (f"rod {i} elevation {self.rod_elevation[row, i]:.4f} rad is {side} its joint "
                    f"limit {name} {value:.4f} rad")
        if limit == "spherical":
            return (f"spherical joint {i} at {self.spherical_angle[row, i]:.4f} rad exceeds its "
                    f"limit spherical_joint_max_angle {params.spherical_joint_max_angle:.4f} rad")
        return (f"near a singularity: conditioning {self.conditioning[row]:.3g} is below "
                f"{self.min_conditioning:g}")


def conditioning(params: RobotParams, poses: ArrayLike) -> NDArray[np.float64]:
    """``1 / cond(J diag(1, 1/h, 1/h))`` of poses (N, 3), in (0, 1] (0: singular), by
    :func:`~.motion.conditioning_of`."""
    rows = np.ascontiguousarray(np.asarray(poses, dtype=float).reshape(-1, 3))
    out = np.empty(len(rows))
    motion.conditioning_rows(motion.geometry_of(params), rows, out)
    return out


def evaluate_workspace(params: RobotParams, poses: ArrayLike,
                       min_conditioning: float = DEFAULT_MIN_CONDITIONING) -> WorkspaceEvaluation:
    """Every workspace limit for poses of shape (N, 3) (z [m], roll [rad], pitch [rad]).

    ``min_conditioning`` = 0 disables the singularity limit.
    """
    pose = np.asarray(poses, dtype=float).reshape(-1, 3)
    n = len(pose)
    geo = pose_geometry(params, pose)
    q = np.empty((n, 3))
    motion.inverse_rows(motion.geometry_of(params), np.ascontiguousarray(pose), q)
    violated = np.zeros((n, len(LIMITS), 3), dtype=bool)
    violated[:, 0] = np.isnan(q)   # the rod cannot reach its sphere: no slider position
    ok = ~violated[:, 0].any(axis=1)
    q[~ok] = np.nan
    nan = np.full((n, 3), np.nan)
    psi, sph = nan.copy(), nan.copy()
    cond = np.zeros(n)
    idx = np.flatnonzero(ok)
    if idx.size:
        psi[idx], sph[idx] = geo.elevation[idx], geo.spherical[idx]
        cond[idx] = conditioning(params, pose[idx])
    with np.errstate(invalid="ignore"):
        violated[:, 1] = q < params.slider_min
        violated[:, 2] = q > params.slider_max
        violated[:, 3] = psi < params.rod_elevation_min
        violated[:, 4] = psi > params.rod_elevation_max
        violated[:, 5] = sph > params.spherical_joint_max_angle
    if min_conditioning > 0.0:
        violated[:, 6, 0] = ok & (cond < min_conditioning)
    margin = np.minimum(q - params.slider_min, params.slider_max - q)
    rod_margin = np.minimum(psi - params.rod_elevation_min, params.rod_elevation_max - psi)
    return WorkspaceEvaluation(q, margin, psi, rod_margin, sph, cond, geo.offset, violated,
                               float(min_conditioning))


def first_violation(params: RobotParams, poses: ArrayLike,
                    min_conditioning: float = DEFAULT_MIN_CONDITIONING
                    ) -> tuple[int, str] | None:
    """The first row of ``poses`` (N, 3) outside the workspace and why, or None."""
    ev = evaluate_workspace(params, poses, min_conditioning)
    outside = np.flatnonzero(~ev.inside())
    if outside.size == 0:
        return None
    k = int(outside[0])
    return k, ev.reasons(params, k)[0]


@dataclass(frozen=True)
class WorkspaceStatus:
    """Where one task pose stands against the robot's limits (a report: it never raises).

    q: slider positions [m] (NaN where unreachable); stroke_margin: distance to the nearest end
    stop [m] (negative outside); rod_elevation [rad]; rod_margin: distance to the nearest rod
    joint limit [rad]; spherical_angle: angle between each rod and the platform normal [rad];
    conditioning: 1 / cond(J diag(1, 1/h, 1/h)), in (0, 1], 0 at a singularity; violations:
    readable reasons the pose is outside the workspace (empty when inside).
    """

    q: NDArray
    stroke_margin: NDArray
    rod_elevation: NDArray
    rod_margin: NDArray
    spherical_angle: NDArray
    conditioning: float
    violations: tuple[str, ...]

    @property
    def inside(self) -> bool:
        return not self.violations


def workspace_check(params: RobotParams, pose: ArrayLike,
                    min_conditioning: float = DEFAULT_MIN_CONDITIONING) -> WorkspaceStatus:
    """Check one task pose (z [m], roll [rad], pitch [rad]) against every workspace limit."""
    arr, single = as_pose(pose)
    if not single:
        raise KinematicsError("workspace_check takes one pose of shape (3,); use "
                              "evaluate_workspace for many")
    ev = evaluate_workspace(params, arr, min_conditioning)
    return WorkspaceStatus(ev.q[0], ev.stroke_margin[0], ev.rod_elevation[0], ev.rod_margin[0],
                           ev.spherical_angle[0], float(ev.conditioning[0]),
                           tuple(ev.reasons(params, 0)))


@dataclass(frozen=True)
class WorkspaceExtent:
    """Ranges of each task coordinate reachable from the home pose with the others at home.

    heave [m], roll [rad], pitch [rad]: (low, high) each; home: the home task pose.
    """

    home: tuple[float, float, float]
    heave: tuple[float, float]
    roll: tuple[float, float]
    pitch: tuple[float, float]


def workspace_extent(params: RobotParams, tol: float = 1e-7) -> WorkspaceExtent:
    """Bisect along each task axis from the home pose to the workspace boundary."""
    home = np.array(params.home_pose)
    spans = (params.stroke, 1.5, 1.5)

    def edge(axis: int, sign: float) -> float:
        lo, hi = 0.0, spans[axis]
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            pose = home.copy()
            pose[axis] += sign * mid
            if workspace_check(params, pose).inside:
                lo = mid
            else:
                hi = mid
        return float(home[axis] + sign * lo)

    ranges = [(edge(a, -1.0), edge(a, 1.0)) for a in range(3)]
    return WorkspaceExtent((float(home[0]), float(home[1]), float(home[2])), *ranges)

