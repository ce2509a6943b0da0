"""Forward kinematics of the 3-PRS: task pose for slider positions (the paper's eqs. 1-4).

Newton-Raphson on the three rod elevations: the sphere centres must lie ``sqrt(3) h`` apart.
:func:`forward` solves one or many poses from a guess; :class:`ForwardSolver` follows a trajectory,
warm-starting itself (one per control loop: environment, hardware bridge). Both run the one
compiled Newton, :func:`_solve_from` (the environments' compiled step calls it too).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics.geometry import (
    KinematicsError,
    as_pose,
    elevations_of_pose,
    leg_cos_sin,
    rod_elevations,
    scalar_pose,
)
from prs3_env.robot.params import RobotParams


@dataclass(frozen=True)
class ForwardSolution:
    """Result of :func:`forward_solve`.

    pose: task pose (z [m], roll [rad], pitch [rad]); rod_elevation: psi_i [rad];
    yaw: parasitic yaw [rad]; iterations: Newton steps taken; residual: largest
    ``| |P_i - P_j|^2 - 3 h^2 |`` at the solution [m^2].
    """

    pose: NDArray[np.float64]
    rod_elevation: NDArray[np.float64]
    yaw: float | NDArray[np.float64]
    iterations: int
    residual: float


DEFAULT_TOL = 1e-8  # rad: Newton step below which forward kinematics stops (error ~ tol^2)


def forward(params: RobotParams, q: ArrayLike, guess: ArrayLike | None = None, *,
            tol: float = DEFAULT_TOL, max_iter: int = 30) -> NDArray[np.float64]:
    """Task pose(s) ``(z [m], roll [rad], pitch [rad])`` for slider positions q [m].

    Newton-Raphson on the three rod elevations (the paper's form, eqs. 1-4): the sphere
    centres must lie ``sqrt(3) h`` apart. ``guess`` is a nearby task pose (warm start; the home
    pose's rod elevation otherwise). Stops after a Newton step smaller than ``tol`` rad, which by
    quadratic convergence leaves an error of order ``tol**2``; raises :class:`KinematicsError`
    when q is out of reach or Newton does not converge in ``max_iter`` steps. For repeated
    solves along a trajectory use :class:`ForwardSolver`, which warm-starts itself.
    """
    return forward_solve(params, q, guess, tol=tol, max_iter=max_iter).pose


def forward_solve(params: RobotParams, q: ArrayLike, guess: ArrayLike | None = None, *,
                  tol: float = DEFAULT_TOL, max_iter: int = 30) -> ForwardSolution:
    """:func:`forward` with the rod elevations, yaw, iteration count and residual."""
    arr = np.asarray(q, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise KinematicsError(f"slider positions q must have shape (3,) or (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = tuple(np.argwhere(~np.isfinite(arr))[0])
        raise KinematicsError(f"slider position q[{bad[-1]}] is not finite ({arr[bad]})")
    single = arr.ndim == 1
    qs = np.ascontiguousarray(arr.reshape(-1, 3))
    psi: NDArray[np.float64]
    if guess is None:
        psi = np.full(qs.shape, params.home_rod_elevation)
    elif single:
        scalar = scalar_pose(guess)
        if scalar is None:
            as_pose(guess, "pose guess")
            raise KinematicsError("pose guess must be one pose of shape (3,) for one q")
        psi = np.array([elevations_of_pose(params, scalar)])
    else:
        g_arr, _ = as_pose(guess, "pose guess")
        psi = np.broadcast_to(rod_elevations(params, g_arr), qs.shape).copy()
    n = qs.shape[0]
    pose, yaw_residual = np.empty((n, 3)), np.empty((n, 2))
    status, iters = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    _solve_rows(tracking_geometry(params), qs, psi, tol, max_iter, pose, yaw_residual,
                status, iters)
    failed = np.flatnonzero(status != SOLVED)
    if failed.size:
        row = int(failed[0])
        text = tracking_failure(int(status[row]), qs[row], max_iter, yaw_residual[row, 1])
        raise KinematicsError(text if single else f"row {row}: {text}")
    iterations, residual = int(iters.max()), float(yaw_residual[:, 1].max())
    if single:
        return ForwardSolution(pose[0], psi[0], float(yaw_residual[0, 0]), iterations, residual)
    return ForwardSolution(pose, psi, yaw_residual[:, 0].copy(), iterations, residual)


class ForwardSolver:
    """Forward kinematics along a trajectory, warm-started from its own previous solutions.

    One per control loop (environment, hardware bridge): ``solve(q)`` starts Newton from the
    rod elevations extrapolated linearly from its last two solutions (a 10 ms control period
    keeps that within about 1e-4 rad, so Newton needs two steps), and raises
    :class:`KinematicsError` like :func:`forward`. ``reset(pose)`` restarts it from a known
    pose (default: home) at rest. The solve is compiled (:func:`tracking_solve`, the very
    function the environments' compiled step calls); its state is :attr:`elevations`.
    """

    def __init__(self, params: RobotParams, tol: float = DEFAULT_TOL, max_iter: int = 30,
                 elevations: NDArray[np.float64] | None = None):
        self.params = params
        self.tol = tol
        self.max_iter = max_iter
        self.iterations = 0
        #: what :func:`tracking_solve` reads and writes: the geometry and the solver's state
        #: (the last and previous solutions' rod elevations [rad]; an array of the caller's,
        #: such as a part of an observation builder's state, when given)
        self.geometry = tracking_geometry(params)
        self.elevations = np.empty(ELEVATION_STATE) if elevations is None else elevations
        self._pose = np.empty(3)
        self.reset()

    def reset(self, pose: ArrayLike | None = None) -> None:
        """Restart from a task pose (z [m], roll [rad], pitch [rad]) at rest; default: home."""
        self.elevations[:] = start_elevations(self.params, pose)

    @property
    def rod_elevation(self) -> NDArray[np.float64]:
        """Rod elevations [rad] of the last solution."""
        return self.elevations[LAST:LAST + 3].copy()

    def solve(self, q: NDArray[np.float64] | Sequence[float]) -> NDArray[np.float64]:
        """Task pose (z [m], roll [rad], pitch [rad]) for slider positions q [m], shape (3,)."""
        qs = np.asarray(q, dtype=float)
        if qs.shape != (3,) or not math.isfinite(qs[0] + qs[1] + qs[2]):
            raise KinematicsError(f"slider positions q must be three finite values, got {q!r}")
        status, self.iterations, residual = tracking_solve(
            self.geometry, qs, self.elevations, self.tol, self.max_iter, self._pose)
        if status != SOLVED:
            raise KinematicsError(tracking_failure(status, qs, self.max_iter, residual))
        return self._pose.copy()


def start_elevations(params: RobotParams, pose: ArrayLike | None = None) -> NDArray[np.float64]:
    """The state of :func:`tracking_solve` at rest at a task pose (default: home): the pose's
    rod elevations as both the last and the previous solution. Raises
    :class:`KinematicsError` for anything but one finite pose."""
    if pose is None:
        psi = [params.home_rod_elevation] * 3
    else:
        scalar = scalar_pose(pose)
        if scalar is None:
            as_pose(pose)
            raise KinematicsError("ForwardSolver.reset takes one pose of shape (3,)")
        psi = elevations_of_pose(params, scalar)
    return np.array(psi + psi, dtype=float)


# --- the compiled tracking solve --------------------------------------------------------------
# Places in the geometry of tracking_solve: base radius g, rod length l [m], 3 h^2 [m^2], the
# pose extraction's 2 / (3 h) [1/m], then cos, sin of each leg angle.
BASE_RADIUS, ROD_LENGTH, SPHERE_DISTANCE_SQ, POSE_SCALE, LEG_CS = 0, 1, 2, 3, 4
TRACKING_GEOMETRY = 10
# Places in the solver's state: the last solution's rod elevations, then the previous one's.
LAST, PREVIOUS = 0, 3
ELEVATION_STATE = 6
# What tracking_solve reports.
SOLVED, NOT_CONVERGED, OTHER_BRANCH, FLIPPED = 0, 1, 2, 3


def tracking_geometry(params: RobotParams) -> NDArray[np.float64]:
    """What :func:`tracking_solve` needs of a robot (:data:`TRACKING_GEOMETRY` values)."""
    out = np.empty(TRACKING_GEOMETRY)
    out[BASE_RADIUS], out[ROD_LENGTH] = params.base_radius, params.rod_length
    out[SPHERE_DISTANCE_SQ] = 3.0 * params.platform_radius**2
    out[POSE_SCALE] = 2.0 / (3.0 * params.platform_radius)
    out[LEG_CS:LEG_CS + 6] = np.ravel(leg_cos_sin(params))
    return out


def tracking_failure(status: int, q: NDArray[np.float64], max_iter: int,
                     residual: float) -> str:
    """The message of a failed :func:`tracking_solve` (those of :func:`forward`)."""
    where = f"slider positions q={np.array2string(q, precision=6)} m"
    if status == NOT_CONVERGED:
        return (f"{where} are out of reach or far from the guess: Newton did not converge in "
                f"{max_iter} iterations (residual {residual:.3g} m^2)")
    if status == OTHER_BRANCH:
        return (f"{where} lead to an assembly with a rod below its slider (another branch): "
                "out of reach from this guess")
    return f"{where} give a flipped platform"


@jit
def tracking_solve(geometry, q, elevations, tol, max_iter, pose):  # pragma: no cover
    """Forward kinematics of slider positions ``q`` [m] from the solver's state ``elevations``.

    Newton from the rod elevations extrapolated from the last two solutions, then, if that
    fails, from the last solution itself. On success writes the task pose (z [m], roll, pitch
    [rad]) into ``pose`` and moves the state on; returns (status, Newton steps, residual [m^2]:
    the last one Newton saw, for a failure's message).
    """
    l0, l1, l2 = elevations[LAST], elevations[LAST + 1], elevations[LAST + 2]
    status, iters, residual, p0, p1, p2 = _solve_from(
        geometry, q, 2.0 * l0 - elevations[PREVIOUS], 2.0 * l1 - elevations[PREVIOUS + 1],
        2.0 * l2 - elevations[PREVIOUS + 2], tol, max_iter, pose)
    if status != SOLVED:  # a jump: retry from the last solution itself
        status, iters, residual, p0, p1, p2 = _solve_from(geometry, q, l0, l1, l2, tol,
                                                          max_iter, pose)
        if status != SOLVED:
            return status, iters, residual
    elevations[PREVIOUS], elevations[PREVIOUS + 1], elevations[PREVIOUS + 2] = l0, l1, l2
    elevations[LAST], elevations[LAST + 1], elevations[LAST + 2] = p0, p1, p2
    return SOLVED, iters, residual


@jit
def _solve_from(geometry, q, p0, p1, p2, tol, max_iter, pose):  # pragma: no cover
    """Newton from rod elevations (p0, p1, p2) [rad] for slider positions ``q`` [m], the
    branch checks and the pose, written into ``pose``; returns (status, Newton steps, the last
    residual Newton saw [m^2], the elevations).

    Newton solves f_ij = |P_i - P_j|^2 - 3 h^2 = 0 for (ij) = (01), (02), (12). With the legs
    120 deg apart, ``|P_i - P_j|^2 = r_i^2 + r_j^2 + r_i r_j + (z_i - z_j)^2``, where
    ``r_i = g - l cos psi_i`` is the radial distance and ``z_i = q_i + l sin psi_i`` the height
    of sphere i, whatever the leg angle. It stops after a step below ``tol`` (converged), or
    after ``max_iter`` steps, a NaN or a step over 10 rad (not converged). The pose: sphere i is
    at ``(r_i cos th_i, r_i sin th_i, z_i)`` and the platform origin is their centroid; as
    ``d_i = (P_i - p) / h = R u_i`` with ``sum_i u_i u_i^T = 3/2`` in the base plane and
    ``sum_i u_i = 0``, ``R e_x = 2/(3h) sum_i cos th_i P_i`` and
    ``R e_y = 2/(3h) sum_i sin th_i P_i``; r33 <= 0 is a flipped platform.
    """
    g, la, target = geometry[BASE_RADIUS], geometry[ROD_LENGTH], geometry[SPHERE_DISTANCE_SQ]
    q0, q1, q2 = q[0], q[1], q[2]
    f01 = f02 = f12 = math.inf
    iters = max_iter + 1
    for it in range(1, max_iter + 2):
        c0, c1, c2 = math.cos(p0), math.cos(p1), math.cos(p2)
        s0, s1, s2 = la * math.sin(p0), la * math.sin(p1), la * math.sin(p2)
        r0, r1, r2 = g - la * c0, g - la * c1, g - la * c2
        z01, z02, z12 = q0 + s0 - q1 - s1, q0 + s0 - q2 - s2, q1 + s1 - q2 - s2
        f01 = r0 * r0 + r1 * r1 + r0 * r1 + z01 * z01 - target
        f02 = r0 * r0 + r2 * r2 + r0 * r2 + z02 * z02 - target
        f12 = r1 * r1 + r2 * r2 + r1 * r2 + z12 * z12 - target
        lc0, lc1, lc2 = la * c0, la * c1, la * c2
        a = (2.0 * r0 + r1) * s0 + 2.0 * z01 * lc0
        b = (2.0 * r1 + r0) * s1 - 2.0 * z01 * lc1
        c = (2.0 * r0 + r2) * s0 + 2.0 * z02 * lc0
        d = (2.0 * r2 + r0) * s2 - 2.0 * z02 * lc2
        e = (2.0 * r1 + r2) * s1 + 2.0 * z12 * lc1
        k = (2.0 * r2 + r1) * s2 - 2.0 * z12 * lc2
        det = -a * d * e - b * c * k
        dx0 = (f01 * d * e + b * (f02 * k - d * f12)) / det
        dx1 = (c * k * f01 - a * (f02 * k - d * f12)) / det
        dx2 = (a * e * f02 + b * c * f12 - c * e * f01) / det
        p0, p1, p2 = p0 + dx0, p1 + dx1, p2 + dx2
        step = _max3(abs(dx0), abs(dx1), abs(dx2))
        if not step == step or step > 10.0:  # NaN or diverging
            break
        if step < tol:
            iters = it
            break
    residual = _max3(abs(f01), abs(f02), abs(f12))
    if iters > max_iter:
        return NOT_CONVERGED, iters, residual, p0, p1, p2
    if not (math.sin(p0) > 0.0 and math.sin(p1) > 0.0 and math.sin(p2) > 0.0):
        return OTHER_BRANCH, iters, residual, p0, p1, p2
    # the pose (_pose_from_elevations on floats)
    scale = geometry[POSE_SCALE]
    c0, s0 = geometry[LEG_CS], geometry[LEG_CS + 1]
    c1, s1 = geometry[LEG_CS + 2], geometry[LEG_CS + 3]
    c2, s2 = geometry[LEG_CS + 4], geometry[LEG_CS + 5]
    r0, r1, r2 = g - la * math.cos(p0), g - la * math.cos(p1), g - la * math.cos(p2)
    z0, z1, z2 = q0 + la * math.sin(p0), q1 + la * math.sin(p1), q2 + la * math.sin(p2)
    r11 = scale * (c0 * c0 * r0 + c1 * c1 * r1 + c2 * c2 * r2)
    r21 = scale * (c0 * s0 * r0 + c1 * s1 * r1 + c2 * s2 * r2)
    r22 = scale * (s0 * s0 * r0 + s1 * s1 * r1 + s2 * s2 * r2)
    r31 = scale * (c0 * z0 + c1 * z1 + c2 * z2)
    r32 = scale * (s0 * z0 + s1 * z1 + s2 * z2)
    r33 = r11 * r22 - r21 * r21
    if not r33 > 0.0:
        return FLIPPED, iters, residual, p0, p1, p2
    pose[0] = (z0 + z1 + z2) / 3.0
    pose[1] = math.atan2(r32, r33)
    pose[2] = math.atan2(-r31, math.sqrt(r32 * r32 + r33 * r33))
    return SOLVED, iters, residual, p0, p1, p2


@jit
def _solve_rows(geometry, q, psi, tol, max_iter, pose, yaw_residual, status,
                iters):  # pragma: no cover
    """:func:`_solve_from` row by row: slider positions ``q`` (N, 3) [m] from the rod
    elevations ``psi`` (N, 3) [rad], which it overwrites with the solutions; writes the poses
    (N, 3), the yaw [rad] and the residual [m^2] at the solution (or, for a failed row, the last
    one Newton saw) into ``yaw_residual`` (N, 2), the statuses and Newton steps (N,)."""
    for i in range(q.shape[0]):
        st, it, residual, p0, p1, p2 = _solve_from(geometry, q[i], psi[i, 0], psi[i, 1],
                                                   psi[i, 2], tol, max_iter, pose[i])
        status[i], iters[i] = st, it
        psi[i, 0], psi[i, 1], psi[i, 2] = p0, p1, p2
        if st == SOLVED:
            yaw_residual[i, 0], yaw_residual[i, 1] = _yaw_and_residual(geometry, q[i], p0, p1,
                                                                       p2)
        else:
            yaw_residual[i, 0], yaw_residual[i, 1] = math.nan, residual


@jit
def _yaw_and_residual(geometry, q, p0, p1, p2):  # pragma: no cover
    """The parasitic yaw [rad] of the platform at rod elevations (p0, p1, p2) and the largest
    ``| |P_i - P_j|^2 - 3 h^2 |`` there [m^2] (``R e_x`` as in :func:`_solve_from`)."""
    g, la, target = geometry[BASE_RADIUS], geometry[ROD_LENGTH], geometry[SPHERE_DISTANCE_SQ]
    r0, r1, r2 = g - la * math.cos(p0), g - la * math.cos(p1), g - la * math.cos(p2)
    z0, z1, z2 = q[0] + la * math.sin(p0), q[1] + la * math.sin(p1), q[2] + la * math.sin(p2)
    f01 = r0 * r0 + r1 * r1 + r0 * r1 + (z0 - z1) * (z0 - z1) - target
    f02 = r0 * r0 + r2 * r2 + r0 * r2 + (z0 - z2) * (z0 - z2) - target
    f12 = r1 * r1 + r2 * r2 + r1 * r2 + (z1 - z2) * (z1 - z2) - target
    c0, s0 = geometry[LEG_CS], geometry[LEG_CS + 1]
    c1, s1 = geometry[LEG_CS + 2], geometry[LEG_CS + 3]
    c2, s2 = geometry[LEG_CS + 4], geometry[LEG_CS + 5]
    r11 = c0 * c0 * r0 + c1 * c1 * r1 + c2 * c2 * r2
    r21 = c0 * s0 * r0 + c1 * s1 * r1 + c2 * s2 * r2
    return math.atan2(r21, r11), _max3(abs(f01), abs(f02), abs(f12))


@jit
def _max3(a, b, c):  # pragma: no cover
    """``max(a, b, c)`` as Python computes it (the first of equals; NaN kept if first)."""
    m = a
    if b > m:
        m = b
    if c > m:
        m = c
    return m
