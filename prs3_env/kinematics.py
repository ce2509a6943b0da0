"""Exact kinematics of the 3-PRS: inverse, forward, velocity, acceleration and workspace.

Conventions (``docs/conventions.md``; corrected equations of ``paper-errata.md``):

* Base frame: origin at the centre of the base plane, z up. Leg i (i = 0, 1, 2) lies at angle
  ``th_i = th0 + i 2 pi / 3``; ``u_i = (cos th_i, sin th_i, 0)`` is its radial unit vector and
  ``t_i = (-sin th_i, cos th_i, 0)`` its tangent. Guide i is the vertical line through ``g u_i``.
* Slider position ``q_i`` [m]: height of slider i's revolute axis (along ``t_i``) above the base
  plane. Rod i (length ``l_a``) moves in the vertical radial plane of leg i; the slider is below
  its sphere.
* Sphere i sits at ``h u_i`` in the platform frame, whose origin is the centroid of the three
  sphere centres. Orientation by X-Y-Z fixed angles ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
* Task pose ``(z [m], roll [rad], pitch [rad])``: heave = height of the platform origin above the
  base plane. Yaw and the x, y translations are parasitic: fixed by the pose.
* Rod elevation ``psi_i`` [rad]: angle between rod i and the base plane, measured from the inward
  horizontal ``-u_i`` (pi/2 = vertical). The rod runs from ``B_i = g u_i + q_i e_z`` to
  ``P_i = B_i + l_a (-cos psi_i u_i + sin psi_i e_z)``. The paper's D-H coordinates q2, q7, q9
  (about -2 pi / 5) are these angles with the opposite sign.

Every function takes one pose, shape (3,), or many, shape (N, 3), and returns matching shapes.
Single poses take a pure-``math`` path (a few microseconds); batches are vectorised in numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.params import RobotParams

POSE_NAMES = ("heave", "roll", "pitch")
POSE_UNITS = ("m", "rad", "rad")
TWO_PI_3 = 2.0 * math.pi / 3.0

_MATH = SimpleNamespace(cos=math.cos, sin=math.sin, sqrt=math.sqrt, atan2=math.atan2,
                        absmax=abs)
_NUMPY = SimpleNamespace(cos=np.cos, sin=np.sin, sqrt=np.sqrt, atan2=np.arctan2,
                         absmax=lambda x: float(np.max(np.abs(x))))


class KinematicsError(ValueError):
    """A pose or slider position is invalid, out of reach, or the solver did not converge."""


# --- leg geometry -------------------------------------------------------------------------------

def leg_angles(params: RobotParams) -> NDArray[np.float64]:
    """Angles th_i of the three legs about the base z axis [rad], shape (3,)."""
    return params.first_leg_angle + TWO_PI_3 * np.arange(3)


def leg_frames(params: RobotParams) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Radial unit vectors u_i and tangents t_i (revolute axes), each shape (3, 3) [leg, xyz]."""
    th = leg_angles(params)
    u = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=1)
    t = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=1)
    return u, t


def _leg_cos_sin(params: RobotParams) -> tuple[tuple[float, float], ...]:
    """(cos th_i, sin th_i) of the three legs, as plain floats for the scalar paths."""
    return _leg_cos_sin_of(params.first_leg_angle)


@functools.lru_cache(maxsize=64)
def _leg_cos_sin_of(th0: float) -> tuple[tuple[float, float], ...]:
    return tuple((math.cos(th0 + i * TWO_PI_3), math.sin(th0 + i * TWO_PI_3)) for i in range(3))


# --- orientation --------------------------------------------------------------------------------

def rotation_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> NDArray[np.float64]:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (X-Y-Z fixed angles, eq. 6 corrected), (..., 3, 3)."""
    g, b, a = np.asarray(roll, float), np.asarray(pitch, float), np.asarray(yaw, float)
    return np.stack(_rotation_entries(_NUMPY, g, b, a), axis=-1).reshape(*np.shape(g), 3, 3)


def _rotation_entries(m, roll, pitch, yaw):
    cg, sg = m.cos(roll), m.sin(roll)
    cb, sb = m.cos(pitch), m.sin(pitch)
    ca, sa = m.cos(yaw), m.sin(yaw)
    return (ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg,
            sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg,
            -sb, cb * sg, cb * cg)


def parasitic_yaw(roll: ArrayLike, pitch: ArrayLike) -> NDArray[np.float64] | float:
    """Yaw forced by the three leg planes, ``atan2(s_b s_g, c_b + c_g)`` (eq. 7) [rad]."""
    return np.arctan2(np.sin(pitch) * np.sin(roll), np.cos(pitch) + np.cos(roll))


def _platform(m, params: RobotParams, z, roll, pitch):
    """Yaw, rotation entries and origin of the platform for a task pose (generic backend)."""
    yaw = m.atan2(m.sin(pitch) * m.sin(roll), m.cos(pitch) + m.cos(roll))
    r = _rotation_entries(m, roll, pitch, yaw)
    h = params.platform_radius
    c3, s3 = math.cos(3.0 * params.first_leg_angle), math.sin(3.0 * params.first_leg_angle)
    half_diff = 0.5 * (r[4] - r[0])
    x = h * (-half_diff * c3 + r[3] * s3)
    y = -h * (half_diff * s3 + r[3] * c3)
    return yaw, r, (x, y, z)


def _spheres(params: RobotParams, r, p):
    """Sphere centres P_i (base frame) from rotation entries and platform origin."""
    h = params.platform_radius
    out = []
    for c, s in _leg_cos_sin(params):
        out.append((p[0] + h * (r[0] * c + r[1] * s),
                    p[1] + h * (r[3] * c + r[4] * s),
                    p[2] + h * (r[6] * c + r[7] * s)))
    return out


# --- input checking -----------------------------------------------------------------------------

def _as_pose(pose: ArrayLike, what: str = "pose") -> tuple[NDArray[np.float64], bool]:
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


def _scalar_pose(pose: ArrayLike) -> tuple[float, float, float] | None:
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


# --- inverse kinematics -------------------------------------------------------------------------

def inverse(params: RobotParams, pose: ArrayLike, *, check_stroke: bool = True) -> NDArray:
    """Slider positions q [m] for task pose(s) ``(z [m], roll [rad], pitch [rad])``.

    ``q_i = P_iz - sqrt(l_a^2 - (u_i . P_i - g)^2)`` with ``P_i = p + R h u_i`` (errata).
    Raises :class:`KinematicsError` naming the leg when a rod cannot reach its sphere, or, with
    ``check_stroke``, when a slider would leave its stroke ``[slider_min, slider_max]``.
    """
    scalar = _scalar_pose(pose)
    if scalar is not None:
        q = _inverse_scalar(params, *scalar)
        if check_stroke and not all(params.slider_min <= x <= params.slider_max for x in q):
            _check_stroke(params, np.array(q), np.array(scalar))
        return np.array(q)
    arr, _ = _as_pose(pose)
    out = _inverse_batch(params, arr) if arr.ndim == 2 else np.array(
        _inverse_scalar(params, *map(float, arr)))
    if check_stroke:
        _check_stroke(params, out, arr)
    return out


def _inverse_scalar(params: RobotParams, z: float, roll: float, pitch: float) -> list[float]:
    _, r, p = _platform(_MATH, params, z, roll, pitch)
    g, l2 = params.base_radius, params.rod_length**2
    q = []
    for i, ((c, s), sphere) in enumerate(zip(_leg_cos_sin(params), _spheres(params, r, p),
                                             strict=True)):
        w = c * sphere[0] + s * sphere[1] - g
        disc = l2 - w * w
        if disc <= 0.0:
            raise KinematicsError(_unreachable_msg(params, i, w, (z, roll, pitch)))
        q.append(sphere[2] - math.sqrt(disc))
    return q


def _inverse_batch(params: RobotParams, arr: NDArray) -> NDArray:
    _, r, p = _platform(_NUMPY, params, arr[:, 0], arr[:, 1], arr[:, 2])
    g, l2 = params.base_radius, params.rod_length**2
    q = np.empty_like(arr)
    for i, ((c, s), sphere) in enumerate(zip(_leg_cos_sin(params), _spheres(params, r, p),
                                             strict=True)):
        w = c * sphere[0] + s * sphere[1] - g
        disc = l2 - w * w
        if np.any(disc <= 0.0):
            k = int(np.argmax(disc <= 0.0))
            raise KinematicsError(f"row {k}: " + _unreachable_msg(params, i, w[k], arr[k]))
        q[:, i] = sphere[2] - np.sqrt(disc)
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


# --- platform pose in full ----------------------------------------------------------------------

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


def full_pose(params: RobotParams, pose: ArrayLike) -> PlatformPose:
    """Platform position, rotation and parasitic yaw for task pose(s) (errata formulas)."""
    arr, single = _as_pose(pose)
    a = arr[None] if single else arr
    yaw, r, p = _platform(_NUMPY, params, a[:, 0], a[:, 1], a[:, 2])
    position = np.stack(p, axis=-1)
    rotation = np.stack(r, axis=-1).reshape(-1, 3, 3)
    if single:
        return PlatformPose(position[0], rotation[0], yaw[0])
    return PlatformPose(position, rotation, yaw)


def sphere_centres(params: RobotParams, pose: ArrayLike) -> NDArray[np.float64]:
    """Sphere centres P_i in the base frame [m], shape (..., 3 legs, 3 xyz)."""
    fp = full_pose(params, pose)
    u, _ = leg_frames(params)
    return fp.position[..., None, :] + params.platform_radius * np.einsum(
        "...jk,ik->...ij", fp.rotation, u)


def rod_elevations(params: RobotParams, pose: ArrayLike) -> NDArray[np.float64]:
    """Rod elevations psi_i above the base plane [rad] for task pose(s), shape (..., 3)."""
    spheres = sphere_centres(params, pose)
    u, _ = leg_frames(params)
    w = np.einsum("...ij,ij->...i", spheres, u) - params.base_radius
    return np.arctan2(np.sqrt(np.maximum(params.rod_length**2 - w * w, 0.0)), -w)


# --- forward kinematics -------------------------------------------------------------------------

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
            scalar = _scalar_pose(guess)
            if scalar is None:
                _as_pose(guess, "pose guess")
                raise KinematicsError("pose guess must be one pose of shape (3,) for one q")
            psi0 = _elevations_scalar(params, scalar)
        pose, psi, yaw, iters, res = _solve(_MATH, params, [float(x) for x in arr], psi0, tol,
                                            max_iter)
        return ForwardSolution(np.array(pose), np.array(psi), yaw, iters, res)
    if guess is None:
        psi0 = np.full(arr.shape, params.home_rod_elevation)
    else:
        g_arr, _ = _as_pose(guess, "pose guess")
        psi0 = np.broadcast_to(rod_elevations(params, g_arr), arr.shape).copy()
    pose, psi, yaw, iters, res = _solve(_NUMPY, params, list(arr.T), list(psi0.T), tol, max_iter)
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
    if not (_all_positive(m, m.sin(psi[0])) and _all_positive(m, m.sin(psi[1]))
            and _all_positive(m, m.sin(psi[2]))):
        raise KinematicsError(f"{where()} lead to an assembly with a rod below its slider "
                              "(another branch): out of reach from this guess")
    z, roll, pitch, yaw, r33 = _pose_from_elevations(m, params, q, psi)
    if not _all_positive(m, r33):
        raise KinematicsError(f"{where()} give a flipped platform")
    res = _distance_residual(m, params, q, psi) if residual else math.nan
    return (z, roll, pitch), psi, yaw, iters, res


def _all_positive(m, x) -> bool:
    return x > 0.0 if m is _MATH else bool(np.all(x > 0.0))


class ForwardSolver:
    """Forward kinematics along a trajectory, warm-started from its own previous solutions.

    One per control loop (environment, hardware bridge): ``solve(q)`` starts Newton from the
    rod elevations extrapolated linearly from its last two solutions (a 10 ms control period
    keeps that within about 1e-4 rad, so Newton needs two steps), and raises
    :class:`KinematicsError` like :func:`forward`. ``reset(pose)`` restarts it from a known
    pose (default: home) at rest.
    """

    def __init__(self, params: RobotParams, tol: float = DEFAULT_TOL, max_iter: int = 30):
        self.params = params
        self.tol = tol
        self.max_iter = max_iter
        self.iterations = 0
        self._psi = [params.home_rod_elevation] * 3
        self._psi_prev = list(self._psi)

    def reset(self, pose: ArrayLike | None = None) -> None:
        """Restart from a task pose (z [m], roll [rad], pitch [rad]) at rest; default: home."""
        if pose is None:
            self._psi = [self.params.home_rod_elevation] * 3
        else:
            scalar = _scalar_pose(pose)
            if scalar is None:
                _as_pose(pose)
                raise KinematicsError("ForwardSolver.reset takes one pose of shape (3,)")
            self._psi = _elevations_scalar(self.params, scalar)
        self._psi_prev = list(self._psi)

    @property
    def rod_elevation(self) -> NDArray[np.float64]:
        """Rod elevations [rad] of the last solution."""
        return np.array(self._psi)

    def solve(self, q: ArrayLike) -> NDArray[np.float64]:
        """Task pose (z [m], roll [rad], pitch [rad]) for slider positions q [m], shape (3,)."""
        qs = q.tolist() if isinstance(q, np.ndarray) else [float(x) for x in q]
        if len(qs) != 3 or not math.isfinite(qs[0] + qs[1] + qs[2]):
            raise KinematicsError(f"slider positions q must be three finite values, got {q!r}")
        last, prev = self._psi, self._psi_prev
        guess = [2.0 * last[0] - prev[0], 2.0 * last[1] - prev[1], 2.0 * last[2] - prev[2]]
        try:
            pose, psi, _, self.iterations, _ = _solve(_MATH, self.params, qs, guess, self.tol,
                                                      self.max_iter, residual=False)
        except KinematicsError:  # a jump: retry from the last solution itself
            pose, psi, _, self.iterations, _ = _solve(_MATH, self.params, qs, last, self.tol,
                                                      self.max_iter, residual=False)
        self._psi_prev, self._psi = last, psi
        return np.array(pose)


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
    pts, _ = _leg_points(m, params, q, psi, _leg_cos_sin(params))
    target = 3.0 * params.platform_radius**2
    worst = 0.0
    for i, j in ((0, 1), (0, 2), (1, 2)):
        d = [pts[i][k] - pts[j][k] for k in range(3)]
        worst = max(worst, m.absmax(_dot(d, d) - target))
    return worst


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _elevations_scalar(params: RobotParams, pose: tuple[float, float, float]) -> list[float]:
    """Rod elevations for one task pose (pure math): the warm start of :func:`forward`."""
    _, r, p = _platform(_MATH, params, *pose)
    g, l2 = params.base_radius, params.rod_length**2
    out = []
    for (c, s), sphere in zip(_leg_cos_sin(params), _spheres(params, r, p), strict=True):
        w = c * sphere[0] + s * sphere[1] - g
        out.append(math.atan2(math.sqrt(max(l2 - w * w, 0.0)), -w))
    return out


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
    (c0, s0), (c1, s1), (c2, s2) = _leg_cos_sin(params)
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


# --- velocity and acceleration ------------------------------------------------------------------
#
# Component-wise vector algebra on 3-tuples whose entries are floats (one pose, math backend) or
# arrays of shape (N,) (many poses, numpy backend): one implementation for both.

def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _axpy(*terms):
    """Sum of scalar * vector terms, given as (scalar, vector) pairs."""
    x = y = z = 0.0
    for coef, vec in terms:
        x = x + coef * vec[0]
        y = y + coef * vec[1]
        z = z + coef * vec[2]
    return (x, y, z)


def _vadd(a, b, c=None):
    if c is None:
        return (a[0] + b[0], a[1] + b[1], a[2] + b[2])
    return (a[0] + b[0] + c[0], a[1] + b[1] + c[1], a[2] + b[2] + c[2])


@dataclass(frozen=True)
class _RateSetup:
    """What the velocity and acceleration formulas share for one pose (generic backend).

    r: rotation entries; p: platform origin; yaw; legs: per leg (c, s, r_i, cvec_i) with
    r_i = R h u_i and cvec_i = r_i x t_i; adj, det: adjugate and determinant of the matrix A of
    the differentiated leg-plane constraints, rows (t_ix, t_iy, (r_i x t_i)_z).
    """

    r: tuple
    p: tuple
    yaw: object
    legs: tuple
    adj: tuple
    det: object
    a_pitch: tuple
    a_roll: tuple


def _rate_setup(m, params: RobotParams, z, roll, pitch) -> _RateSetup:
    yaw, r, p = _platform(m, params, z, roll, pitch)
    h = params.platform_radius
    legs = []
    rows = []
    for c, s in _leg_cos_sin(params):
        ri = (h * (r[0] * c + r[1] * s), h * (r[3] * c + r[4] * s), h * (r[6] * c + r[7] * s))
        cvec = (-ri[2] * c, -ri[2] * s, ri[0] * c + ri[1] * s)   # r_i x t_i, t_i = (-s, c, 0)
        legs.append((c, s, ri, cvec))
        rows.append((-s, c, cvec[2]))
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = rows
    adj = ((a22 * a33 - a23 * a32, a13 * a32 - a12 * a33, a12 * a23 - a13 * a22),
           (a23 * a31 - a21 * a33, a11 * a33 - a13 * a31, a13 * a21 - a11 * a23),
           (a21 * a32 - a22 * a31, a12 * a31 - a11 * a32, a11 * a22 - a12 * a21))
    det = a11 * adj[0][0] + a12 * adj[1][0] + a13 * adj[2][0]
    ca, sa = m.cos(yaw), m.sin(yaw)
    zero = 0.0 * ca
    return _RateSetup(r, p, yaw, tuple(legs), adj, det, (-sa, ca, zero), (r[0], r[3], r[6]))


def _solve_a(st: _RateSetup, rhs):
    """A^-1 rhs by the adjugate (x, y, yaw components of the parasitic motion)."""
    return tuple((st.adj[k][0] * rhs[0] + st.adj[k][1] * rhs[1] + st.adj[k][2] * rhs[2]) / st.det
                 for k in range(3))


def _motion(m, params: RobotParams, st: _RateSetup, z, zd, rolld, pitchd, zdd, rolldd, pitchdd):
    """Platform twist and its derivative, and the slider positions, velocities, accelerations.

    Differentiating the leg-plane constraints ``t_i . P_i = 0`` once gives the parasitic rates
    (x, y, yaw); twice, their accelerations. ``q_i = P_iz - sqrt(l^2 - w_i^2)`` with
    ``w_i = u_i . P_i - g`` gives ``qd_i = Pd_iz + w wd / s`` and
    ``qdd_i = Pdd_iz + (wd^2 + w wdd) / s + w^2 wd^2 / s^3``.
    """
    g, la = params.base_radius, params.rod_length
    ez = (0.0, 0.0, 1.0)
    w_known = _axpy((pitchd, st.a_pitch), (rolld, st.a_roll))
    rhs = [-(w_known[0] * cv[0] + w_known[1] * cv[1] + w_known[2] * cv[2])
           for (_, _, _, cv) in st.legs]
    xd, yd, yawd = _solve_a(st, rhs)
    omega = _vadd(w_known, _axpy((yawd, ez)))
    vel = (xd, yd, zd)
    omega_ab = _axpy((yawd, ez), (pitchd, st.a_pitch))
    ca, sa = st.a_pitch[1], -st.a_pitch[0]
    da_pitch = (-yawd * ca, -yawd * sa, 0.0 * yawd)
    da_roll = _cross(omega_ab, st.a_roll)
    k = _axpy((pitchdd, st.a_pitch), (rolldd, st.a_roll), (pitchd, da_pitch), (rolld, da_roll))
    cents = [_cross(omega, _cross(omega, ri)) for (_, _, ri, _) in st.legs]
    rhs = [-(k[0] * cv[0] + k[1] * cv[1] + k[2] * cv[2]) - (-s * ce[0] + c * ce[1])
           for (c, s, _, cv), ce in zip(st.legs, cents, strict=True)]
    xdd, ydd, yawdd = _solve_a(st, rhs)
    alpha = _vadd(k, _axpy((yawdd, ez)))
    acc = (xdd, ydd, zdd)
    q, qd, qdd = [], [], []
    for (c, s, ri, _), ce in zip(st.legs, cents, strict=True):
        sph = _vadd(st.p, ri)
        sph_d = _vadd(vel, _cross(omega, ri))
        sph_dd = _vadd(acc, _cross(alpha, ri), ce)
        w = c * sph[0] + s * sph[1] - g
        wd = c * sph_d[0] + s * sph_d[1]
        wdd = c * sph_dd[0] + s * sph_dd[1]
        root = m.sqrt(la * la - w * w)
        q.append(sph[2] - root)
        qd.append(sph_d[2] + w * wd / root)
        qdd.append(sph_dd[2] + (wd * wd + w * wdd) / root + (w * wd) ** 2 / root**3)
    return vel, omega, acc, alpha, (yawd, yawdd), q, qd, qdd


def _velocity_map(st: _RateSetup, params: RobotParams):
    """J = dq/d(z, roll, pitch) by rows, and the platform twist per unit roll and pitch rate.

    ``qd_i = n_i . Pd_i`` with ``n_i = e_z + (w_i/s_i) u_i``. Returns ``(rows, cols)`` with
    ``cols[j] = ((xd, yd), omega)`` for a unit rate of roll (j = 0) or pitch (j = 1); a unit
    heave rate moves the platform by e_z without turning it.
    """
    g, la = params.base_radius, params.rod_length
    cols = []
    for a_vec in (st.a_roll, st.a_pitch):
        rhs = [-(a_vec[0] * cv[0] + a_vec[1] * cv[1] + a_vec[2] * cv[2])
               for (_, _, _, cv) in st.legs]
        xd, yd, yawd = _solve_a(st, rhs)
        cols.append(((xd, yd), (a_vec[0], a_vec[1], a_vec[2] + yawd)))
    rows = []
    for c, s, ri, _ in st.legs:
        w = c * (st.p[0] + ri[0]) + s * (st.p[1] + ri[1]) - g
        ratio = w / (la * la - w * w) ** 0.5
        n = (ratio * c, ratio * s, 1.0)
        row = [1.0]
        for (xd, yd), om in cols:
            cr = _cross(om, ri)
            row.append(n[0] * (xd + cr[0]) + n[1] * (yd + cr[1]) + cr[2])
        rows.append(row)
    return rows, cols


def _jacobian_entries(st: _RateSetup, params: RobotParams):
    """Rows of J = dq/d(z, roll, pitch)."""
    return _velocity_map(st, params)[0]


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
    x, _ = _as_pose(pose)
    xd, _ = _as_pose(pose_d, "pose rate")
    xdd = np.zeros(3) if pose_dd is None else _as_pose(pose_dd, "pose acceleration")[0]
    single = x.ndim == 1 and xd.ndim == 1 and xdd.ndim == 1
    return x, xd, xdd, single


def platform_motion(params: RobotParams, pose: ArrayLike, pose_d: ArrayLike,
                    pose_dd: ArrayLike | None = None) -> PlatformMotion:
    """Full platform motion and slider rates for pose, pose rate and pose acceleration.

    The parasitic rates (x, y, yaw) follow from differentiating the leg-plane constraints
    ``t_i . P_i = 0`` once and twice; the slider rates from ``q_i = P_iz - sqrt(l^2 - w_i^2)``.
    Inputs of shape (3,) or (N, 3) [m, rad; per s; per s^2]; outputs batched, shape (N, ...).
    """
    x, xd, xdd, _ = _rates_input(pose, pose_d, pose_dd)
    n = max(len(a) if a.ndim == 2 else 1 for a in (x, xd, xdd))
    x, xd, xdd = (np.broadcast_to(a, (n, 3)) for a in (x, xd, xdd))
    st = _rate_setup(_NUMPY, params, x[:, 0], x[:, 1], x[:, 2])
    vel, omega, acc, alpha, (yawd, yawdd), q, qd, qdd = _motion(
        _NUMPY, params, st, x[:, 0], xd[:, 0], xd[:, 1], xd[:, 2], xdd[:, 0], xdd[:, 1],
        xdd[:, 2])

    def stack(v):
        return np.stack(np.broadcast_arrays(*v), axis=-1)

    rot = np.stack(np.broadcast_arrays(*st.r), axis=-1).reshape(n, 3, 3)
    return PlatformMotion(stack(st.p), rot, stack(vel), stack(omega), stack(acc), stack(alpha),
                          np.asarray(st.yaw), yawd, yawdd, stack(q), stack(qd), stack(qdd))


def jacobian(params: RobotParams, pose: ArrayLike) -> NDArray[np.float64]:
    """Jacobian ``J = dq / d(z, roll, pitch)`` with ``qd = J pose_d``, shape (..., 3, 3).

    Column 0 is all ones: pure heave moves every slider by the same amount.
    """
    scalar = _scalar_pose(pose)
    if scalar is not None:
        return np.array(_jacobian_entries(_rate_setup(_MATH, params, *scalar), params))
    arr, _ = _as_pose(pose)
    if arr.ndim == 1:
        return np.array(_jacobian_entries(_rate_setup(_MATH, params, *map(float, arr)), params))
    st = _rate_setup(_NUMPY, params, arr[:, 0], arr[:, 1], arr[:, 2])
    rows = _jacobian_entries(st, params)
    return np.stack([np.stack(np.broadcast_arrays(*row), axis=-1) for row in rows], axis=-2)


def joint_rates(params: RobotParams, pose: ArrayLike, pose_d: ArrayLike,
                pose_dd: ArrayLike | None = None) -> tuple[NDArray, NDArray]:
    """Slider velocity [m/s] and acceleration [m/s^2]: ``qd = J pose_d``,
    ``qdd = J pose_dd + Jd pose_d``. Shapes (3,) for one pose, (N, 3) for many."""
    x, xd, xdd, single = _rates_input(pose, pose_d, pose_dd)
    if single:
        st = _rate_setup(_MATH, params, *map(float, x))
        *_, qd, qdd = _motion(_MATH, params, st, float(x[0]), *map(float, xd), *map(float, xdd))
        return np.array(qd), np.array(qdd)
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
    arr, _ = _as_pose(pose)
    qd_arr = np.asarray(qd, dtype=float)
    jac = jacobian(params, arr)
    pose_d = np.linalg.solve(jac, qd_arr[..., None])[..., 0]
    if qdd is None:
        return pose_d, np.zeros_like(pose_d)
    bias = joint_rates(params, arr, pose_d)[1]
    pose_dd = np.linalg.solve(jac, (np.asarray(qdd, dtype=float) - bias)[..., None])[..., 0]
    return pose_d, pose_dd


# --- workspace ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class WorkspaceStatus:
    """Where a task pose stands against the robot's limits (a report: it never raises).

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
                    min_conditioning: float = 0.05) -> WorkspaceStatus:
    """Check one task pose against stroke, rod and spherical-joint limits and singularity."""
    arr, single = _as_pose(pose)
    if not single:
        raise KinematicsError("workspace_check takes one pose of shape (3,)")
    nan3 = np.full(3, np.nan)
    try:
        q = inverse(params, arr, check_stroke=False)
    except KinematicsError as exc:
        return WorkspaceStatus(nan3, nan3, nan3, nan3, nan3, 0.0, (str(exc),))
    violations = []
    margin = np.minimum(q - params.slider_min, params.slider_max - q)
    for i in np.flatnonzero(margin < 0.0):
        violations.append(f"slider {i} at {q[i]:.6g} m is outside its stroke "
                          f"[{params.slider_min:.6g}, {params.slider_max:.6g}] m")
    psi = rod_elevations(params, arr)
    rod_margin = np.minimum(psi - params.rod_elevation_min, params.rod_elevation_max - psi)
    for i in np.flatnonzero(rod_margin < 0.0):
        violations.append(f"rod {i} elevation {psi[i]:.6g} rad is outside its joint limits "
                          f"[{params.rod_elevation_min:.6g}, {params.rod_elevation_max:.6g}] rad")
    fp = full_pose(params, arr)
    u, _ = leg_frames(params)
    rod_dir = -np.cos(psi)[:, None] * u + np.sin(psi)[:, None] * np.array([0.0, 0.0, 1.0])
    sph_angle = np.arccos(np.clip(rod_dir @ fp.rotation[:, 2], -1.0, 1.0))
    for i in np.flatnonzero(sph_angle > params.spherical_joint_max_angle):
        violations.append(f"spherical joint {i} at {sph_angle[i]:.6g} rad exceeds its limit "
                          f"{params.spherical_joint_max_angle:.6g} rad")
    jac = jacobian(params, arr) * np.array([1.0, 1.0 / params.platform_radius,
                                            1.0 / params.platform_radius])
    cond = 1.0 / float(np.linalg.cond(jac))
    if cond < min_conditioning:
        violations.append(f"near a singularity: conditioning {cond:.3g} < {min_conditioning}")
    return WorkspaceStatus(q, margin, psi, rod_margin, sph_angle, cond, tuple(violations))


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
    return WorkspaceExtent(tuple(float(x) for x in home), *ranges)
