"""Forward kinematics of the 3-PRS: task pose for slider positions (the paper's eqs. 1-4).

Newton-Raphson on the three rod elevations: the sphere centres must lie ``sqrt(3) h`` apart.
:func:`forward` solves one or many poses from a guess; :class:`ForwardSolver` follows a trajectory,
warm-starting itself (one per control loop: environment, hardware bridge).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics._backend import MATH, NUMPY, all_positive, dot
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
    if arr.ndim == 1:
        if guess is None:
            psi0 = [params.home_rod_elevation] * 3
        else:
            scalar = scalar_pose(guess)
            if scalar is None:
                as_pose(guess, "pose guess")
                raise KinematicsError("pose guess must be one pose of shape (3,) for one q")
            psi0 = elevations_of_pose(params, scalar)
        pose, psi, yaw, iters, res = _solve(MATH, params, [float(x) for x in arr], psi0, tol,
                                            max_iter)
        return ForwardSolution(np.array(pose), np.array(psi), yaw, iters, res)
    psi0s: NDArray[np.float64]
    if guess is None:
        psi0s = np.full(arr.shape, params.home_rod_elevation)
    else:
        g_arr, _ = as_pose(guess, "pose guess")
        psi0s = np.broadcast_to(rod_elevations(params, g_arr), arr.shape).copy()
    pose, psi, yaw, iters, res = _solve(NUMPY, params, list(arr.T), list(psi0s.T), tol, max_iter)
    return ForwardSolution(np.stack(pose, axis=-1), np.stack(psi, axis=-1), yaw, iters, res)


def _solve(m, params: RobotParams, q, psi0, tol: float, max_iter: int,
           residual: bool = True):
    """Newton, branch checks and pose extraction (generic backend); raises KinematicsError.

    The residual reported is that of the returned elevations (skipped when ``residual`` is
    False: NaN), or the last one Newton saw when it failed.
    """
    psi, iters, res = _newton(m, params, q, psi0, tol, max_iter)
    res = max(m.absmax(res[0]), m.absmax(res[1]), m.absmax(res[2]))

    def where() -> str:
        return f"slider positions q={np.array2string(np.stack(q, axis=-1), precision=6)} m"

    if iters > max_iter:
        raise KinematicsError(
            f"{where()} are out of reach or far from the guess: Newton did not converge in "
            f"{max_iter} iterations (residual {res:.3g} m^2)")
    if not (all_positive(m, m.sin(psi[0])) and all_positive(m, m.sin(psi[1]))
            and all_positive(m, m.sin(psi[2]))):
        raise KinematicsError(f"{where()} lead to an assembly with a rod below its slider "
                              "(another branch): out of reach from this guess")
    z, roll, pitch, yaw, r33 = _pose_from_elevations(m, params, q, psi)
    if not all_positive(m, r33):
        raise KinematicsError(f"{where()} give a flipped platform")
    res = _distance_residual(m, params, q, psi) if residual else math.nan
    return (z, roll, pitch), psi, yaw, iters, res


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
    """Newton from (p0, p1, p2), the branch checks and the pose: :func:`_solve` on floats."""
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
def _max3(a, b, c):  # pragma: no cover
    """``max(a, b, c)`` as Python computes it (the first of equals; NaN kept if first)."""
    m = a
    if b > m:
        m = b
    if c > m:
        m = c
    return m


def _newton(m, params: RobotParams, q, psi, tol: float, max_iter: int):
    """Newton on f_ij = |P_i - P_j|^2 - 3 h^2 for (ij) = (01), (02), (12); generic backend.

    With the legs 120 deg apart, ``|P_i - P_j|^2 = r_i^2 + r_j^2 + r_i r_j + (z_i - z_j)^2``,
    where ``r_i = g - l cos psi_i`` is the radial distance and ``z_i = q_i + l sin psi_i`` the
    height of sphere i, whatever the leg angle th0.
    """
    g, la = params.base_radius, params.rod_length
    target = 3.0 * params.platform_radius**2
    q0, q1, q2 = q
    p0, p1, p2 = psi
    f01 = f02 = f12 = math.inf
    for it in range(1, max_iter + 2):
        c0, c1, c2 = m.cos(p0), m.cos(p1), m.cos(p2)
        s0, s1, s2 = la * m.sin(p0), la * m.sin(p1), la * m.sin(p2)
        r0, r1, r2 = g - la * c0, g - la * c1, g - la * c2
        z01, z02, z12 = q0 + s0 - q1 - s1, q0 + s0 - q2 - s2, q1 + s1 - q2 - s2
        f01 = r0 * r0 + r1 * r1 + r0 * r1 + z01 * z01 - target
        f02 = r0 * r0 + r2 * r2 + r0 * r2 + z02 * z02 - target
        f12 = r1 * r1 + r2 * r2 + r1 * r2 + z12 * z12 - target
        lc0, lc1, lc2 = la * c0, la * c1, la * c2
        # Jacobian rows: f01 -> (a, b, 0), f02 -> (c, 0, d), f12 -> (0, e, k)
        a = (2.0 * r0 + r1) * s0 + 2.0 * z01 * lc0
        b = (2.0 * r1 + r0) * s1 - 2.0 * z01 * lc1
        c = (2.0 * r0 + r2) * s0 + 2.0 * z02 * lc0
        d = (2.0 * r2 + r0) * s2 - 2.0 * z02 * lc2
        e = (2.0 * r1 + r2) * s1 + 2.0 * z12 * lc1
        k = (2.0 * r2 + r1) * s2 - 2.0 * z12 * lc2
        det = -a * d * e - b * c * k
        # Cramer's rule for J dx = -f
        dx0 = (f01 * d * e + b * (f02 * k - d * f12)) / det
        dx1 = (c * k * f01 - a * (f02 * k - d * f12)) / det
        dx2 = (a * e * f02 + b * c * f12 - c * e * f01) / det
        p0, p1, p2 = p0 + dx0, p1 + dx1, p2 + dx2
        step = max(m.absmax(dx0), m.absmax(dx1), m.absmax(dx2))
        if not step == step or step > 10.0:  # NaN or diverging
            return [p0, p1, p2], max_iter + 1, (f01, f02, f12)
        if step < tol:
            return [p0, p1, p2], it, (f01, f02, f12)
    return [p0, p1, p2], max_iter + 1, (f01, f02, f12)


def _leg_points(m, params: RobotParams, q, psi, cs):
    """Sphere centres P_i for rod elevations psi and their derivatives dP_i/dpsi_i."""
    g, la = params.base_radius, params.rod_length
    pts, dpts = [], []
    for i in range(3):
        c, s = cs[i]
        cp, sp = m.cos(psi[i]), m.sin(psi[i])
        rad = g - la * cp
        pts.append((rad * c, rad * s, q[i] + la * sp))
        dpts.append((la * sp * c, la * sp * s, la * cp))
    return pts, dpts


def _distance_residual(m, params: RobotParams, q, psi) -> float:
    """Largest | |P_i - P_j|^2 - 3 h^2 | [m^2] at rod elevations psi."""
    pts, _ = _leg_points(m, params, q, psi, leg_cos_sin(params))
    target = 3.0 * params.platform_radius**2
    worst = 0.0
    for i, j in ((0, 1), (0, 2), (1, 2)):
        d = [pts[i][k] - pts[j][k] for k in range(3)]
        worst = max(worst, m.absmax(dot(d, d) - target))
    return worst


def _pose_from_elevations(m, params: RobotParams, q, psi):
    """Heave, roll, pitch, yaw and r33 from slider positions and rod elevations (generic).

    Sphere i is at ``(r_i cos th_i, r_i sin th_i, z_i)`` with ``r_i = g - l cos psi_i`` and
    ``z_i = q_i + l sin psi_i``; the platform origin is their centroid. The rotation follows from
    ``d_i = (P_i - p) / h = R u_i``: as ``sum_i u_i u_i^T = 3/2`` in the base plane and
    ``sum_i u_i = 0``, ``R e_x = 2/(3h) sum_i cos th_i P_i`` and
    ``R e_y = 2/(3h) sum_i sin th_i P_i``.
    """
    g, la = params.base_radius, params.rod_length
    scale = 2.0 / (3.0 * params.platform_radius)
    (c0, s0), (c1, s1), (c2, s2) = leg_cos_sin(params)
    r0, r1, r2 = g - la * m.cos(psi[0]), g - la * m.cos(psi[1]), g - la * m.cos(psi[2])
    z0, z1, z2 = q[0] + la * m.sin(psi[0]), q[1] + la * m.sin(psi[1]), q[2] + la * m.sin(psi[2])
    r11 = scale * (c0 * c0 * r0 + c1 * c1 * r1 + c2 * c2 * r2)
    r21 = scale * (c0 * s0 * r0 + c1 * s1 * r1 + c2 * s2 * r2)
    r22 = scale * (s0 * s0 * r0 + s1 * s1 * r1 + s2 * s2 * r2)
    r31 = scale * (c0 * z0 + c1 * z1 + c2 * z2)
    r32 = scale * (s0 * z0 + s1 * z1 + s2 * z2)
    r12 = r21
    r33 = r11 * r22 - r12 * r21
    pitch = m.atan2(-r31, m.sqrt(r32 * r32 + r33 * r33))
    roll = m.atan2(r32, r33)
    yaw = m.atan2(r21, r11)
    return (z0 + z1 + z2) / 3.0, roll, pitch, yaw, r33

