"""The velocity and acceleration kinematics of the 3-PRS, compiled on floats: the one
implementation of the platform frame's parasitic motion, the slider rates and the Jacobian.

Differentiating the leg-plane constraints ``t_i . P_i = 0`` (``t_i = (-s_i, c_i, 0)``, ``P_i``
leg i's sphere) once gives the parasitic rates (x, y, yaw); twice, their accelerations.
``q_i = P_iz - sqrt(l^2 - w_i^2)`` with ``w_i = u_i . P_i - g`` gives ``qd_i = Pd_iz + w wd / s``
and ``qdd_i = Pdd_iz + (wd^2 + w wdd) / s + w^2 wd^2 / s^3`` (``s = sqrt(l^2 - w^2)``), and
``qd_i = n_i . Pd_i`` with ``n_i = e_z + (w_i / s_i) u_i`` the Jacobian's rows.

Three layers, all on one robot's :func:`motion_geometry`:

- :func:`frame_into` fills a pose's :data:`FRAME` (rotation, origin, sphere offsets, the
  constraint matrix's adjugate and determinant);
- :func:`motion_into` and :func:`velocity_map_into` work on a frame;
- :func:`motion_rows` and :func:`jacobian_rows` loop over many poses.

:mod:`~prs3_env.robot.kinematics.rates` is their NumPy face, and
:mod:`~prs3_env.robot.kinematics.trajectory` samples references with them.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.params import RobotParams

TWO_PI_3 = 2.0 * math.pi / 3.0

#: How far inside a rod's reach (``l^2 - w^2 > MARGIN l^2``) a sphere must be for
#: :func:`motion_into` to call it reached; also the margin of the workspace's quick check.
MARGIN = 1e-9

# Places in the geometry (motion_geometry).
(BASE_RADIUS, ROD_LENGTH, PLATFORM_RADIUS, COS_3TH0, SIN_3TH0, SLIDER_MIN, SLIDER_MAX,
 ROD_MIN, ROD_MAX, SPHERICAL_MAX, MIN_CONDITIONING) = range(11)
LEG_CS = 11  # then cos, sin of each leg angle
GEOMETRY = LEG_CS + 6

# Places in a frame (frame_into): rotation entries (row-major), origin [m], sphere offsets
# r_i = R h u_i (3 x 3) [m], c_i = r_i x t_i (3 x 3), the adjugate of the constraint matrix
# (3 x 3), a_pitch and a_roll (the axes of the pitch and roll rates), its determinant, yaw.
ROT, ORIGIN, OFFSETS, CVEC, ADJ, A_PITCH, A_ROLL = 0, 9, 12, 21, 30, 39, 42
DET, YAW = 45, 46
FRAME = 47

# Places in a twist (motion_into): velocity [m/s], angular velocity [rad/s], acceleration
# [m/s^2], angular acceleration [rad/s^2] of the platform origin, yaw rate and acceleration.
VEL, OMEGA, ACC, ALPHA, YAW_RATE, YAW_ACC = 0, 3, 6, 9, 12, 13
TWIST = 14
WORK = 40  # working values of motion_into and velocity_map_into


@functools.lru_cache(maxsize=64)
def leg_cos_sin_of(th0: float) -> tuple[tuple[float, float], ...]:
    """(cos th_i, sin th_i) of the legs at th_i = th0 + i 2 pi / 3 [rad]."""
    return tuple((math.cos(th0 + i * TWO_PI_3), math.sin(th0 + i * TWO_PI_3)) for i in range(3))


def motion_geometry(params: RobotParams, min_conditioning: float = 0.0) -> NDArray[np.float64]:
    """What the kernels need of a robot (and of the conditioning limit, 0: none), (GEOMETRY,)."""
    return geometry_values(params.base_radius, params.rod_length, params.platform_radius,
                           params.first_leg_angle, params.slider_min, params.slider_max,
                           params.rod_elevation_min, params.rod_elevation_max,
                           params.spherical_joint_max_angle, min_conditioning)


def geometry_values(base_radius: float, rod_length: float, platform_radius: float,
                    first_leg_angle: float, slider_min: float = math.nan,
                    slider_max: float = math.nan, rod_elevation_min: float = math.nan,
                    rod_elevation_max: float = math.nan,
                    spherical_joint_max_angle: float = math.nan,
                    min_conditioning: float = 0.0) -> NDArray[np.float64]:
    """:func:`motion_geometry` from the values themselves [m, rad] (the limits NaN unless
    given: the rates need none)."""
    out = np.empty(GEOMETRY)
    out[BASE_RADIUS], out[ROD_LENGTH] = base_radius, rod_length
    out[PLATFORM_RADIUS] = platform_radius
    out[COS_3TH0] = math.cos(3.0 * first_leg_angle)
    out[SIN_3TH0] = math.sin(3.0 * first_leg_angle)
    out[SLIDER_MIN], out[SLIDER_MAX] = slider_min, slider_max
    out[ROD_MIN], out[ROD_MAX] = rod_elevation_min, rod_elevation_max
    out[SPHERICAL_MAX] = spherical_joint_max_angle
    out[MIN_CONDITIONING] = min_conditioning
    out[LEG_CS:] = np.ravel(leg_cos_sin_of(first_leg_angle))
    return out


@functools.lru_cache(maxsize=32)
def _geometry(base_radius: float, rod_length: float, platform_radius: float,
              first_leg_angle: float) -> NDArray[np.float64]:
    geo = geometry_values(base_radius, rod_length, platform_radius, first_leg_angle)
    geo.flags.writeable = False
    return geo


def geometry_of(params: RobotParams) -> NDArray[np.float64]:
    """The kernels' geometry of ``params`` without its limits (read-only, made once per
    robot): what the kinematics' NumPy face passes to the kernels."""
    return _geometry(params.base_radius, params.rod_length, params.platform_radius,
                     params.first_leg_angle)


@jit
def parasitic_yaw_of(roll, pitch):  # pragma: no cover
    """The yaw the three leg planes force [rad], ``atan2(s_b s_g, c_b + c_g)`` (eq. 7)."""
    return math.atan2(math.sin(pitch) * math.sin(roll), math.cos(pitch) + math.cos(roll))


@jit
def rotation_into(roll, pitch, yaw, r):  # pragma: no cover
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (X-Y-Z fixed angles, eq. 6 corrected) into ``r``
    (9,), row-major."""
    cg, sg = math.cos(roll), math.sin(roll)
    cb, sb = math.cos(pitch), math.sin(pitch)
    ca, sa = math.cos(yaw), math.sin(yaw)
    r[0], r[1], r[2] = ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg
    r[3], r[4], r[5] = sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg
    r[6], r[7], r[8] = -sb, cb * sg, cb * cg


@jit
def frame_into(geo, x, fr):  # pragma: no cover
    """The frame of pose ``x`` = (z, roll, pitch) [m, rad] into ``fr`` (FRAME,): the parasitic
    yaw ``atan2(sin pitch sin roll, cos pitch + cos roll)``, the rotation, the origin, and per
    leg the sphere offset and ``c_i``; the constraint matrix (rows ``(t_ix, t_iy, c_iz)``) by
    its adjugate and determinant."""
    h = geo[PLATFORM_RADIUS]
    z, roll, pitch = x[0], x[1], x[2]
    yaw = parasitic_yaw_of(roll, pitch)
    ca, sa = math.cos(yaw), math.sin(yaw)
    r = fr[ROT:ROT + 9]
    rotation_into(roll, pitch, yaw, r)
    half_diff = 0.5 * (r[4] - r[0])
    p = fr[ORIGIN:ORIGIN + 3]
    p[0] = h * (-half_diff * geo[COS_3TH0] + r[3] * geo[SIN_3TH0])
    p[1] = -h * (half_diff * geo[SIN_3TH0] + r[3] * geo[COS_3TH0])
    p[2] = z
    ri = fr[OFFSETS:OFFSETS + 9].reshape((3, 3))
    cvec = fr[CVEC:CVEC + 9].reshape((3, 3))
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        ri[i, 0] = h * (r[0] * c + r[1] * s)
        ri[i, 1] = h * (r[3] * c + r[4] * s)
        ri[i, 2] = h * (r[6] * c + r[7] * s)
        cvec[i, 0] = -ri[i, 2] * c
        cvec[i, 1] = -ri[i, 2] * s
        cvec[i, 2] = ri[i, 0] * c + ri[i, 1] * s
    a11, a12, a13 = -geo[LEG_CS + 1], geo[LEG_CS], cvec[0, 2]
    a21, a22, a23 = -geo[LEG_CS + 3], geo[LEG_CS + 2], cvec[1, 2]
    a31, a32, a33 = -geo[LEG_CS + 5], geo[LEG_CS + 4], cvec[2, 2]
    adj = fr[ADJ:ADJ + 9].reshape((3, 3))
    adj[0, 0], adj[0, 1], adj[0, 2] = (a22 * a33 - a23 * a32, a13 * a32 - a12 * a33,
                                       a12 * a23 - a13 * a22)
    adj[1, 0], adj[1, 1], adj[1, 2] = (a23 * a31 - a21 * a33, a11 * a33 - a13 * a31,
                                       a13 * a21 - a11 * a23)
    adj[2, 0], adj[2, 1], adj[2, 2] = (a21 * a32 - a22 * a31, a12 * a31 - a11 * a32,
                                       a11 * a22 - a12 * a21)
    fr[DET] = a11 * adj[0, 0] + a12 * adj[1, 0] + a13 * adj[2, 0]
    fr[A_PITCH], fr[A_PITCH + 1], fr[A_PITCH + 2] = -sa, ca, 0.0
    fr[A_ROLL], fr[A_ROLL + 1], fr[A_ROLL + 2] = r[0], r[3], r[6]
    fr[YAW] = yaw


@jit
def sphere_into(geo, fr, i, sph):  # pragma: no cover
    """Leg i's sphere centre ``P_i = p + r_i`` [m] (base frame) into ``sph`` (3,); returns
    ``w_i = u_i . P_i - g`` [m], its horizontal offset from the guide (reach: ``|w| < l``)."""
    at = OFFSETS + 3 * i
    sph[0] = fr[ORIGIN] + fr[at]
    sph[1] = fr[ORIGIN + 1] + fr[at + 1]
    sph[2] = fr[ORIGIN + 2] + fr[at + 2]
    return geo[LEG_CS + 2 * i] * sph[0] + geo[LEG_CS + 2 * i + 1] * sph[1] - geo[BASE_RADIUS]


@jit
def reach_of(la, w):  # pragma: no cover
    """``l^2 - w^2`` [m^2] for a rod of length ``la`` [m] and its sphere's offset ``w`` [m]
    from the guide: positive while the rod reaches the sphere (the rod's vertical extent is
    its square root)."""
    return la * la - w * w


@jit
def slider_into(geo, fr, i, sph):  # pragma: no cover
    """Slider i's position ``q_i = P_iz - sqrt(l^2 - w_i^2)`` [m] for frame ``fr``'s pose,
    ``sqrt(l^2 - w_i^2)`` (the rod's vertical extent) [m], both NaN where the rod cannot reach
    its sphere, and the sphere's offset ``w_i`` [m] (:func:`sphere_into`). Its sphere centre
    goes into ``sph`` (3,)."""
    w = sphere_into(geo, fr, i, sph)
    disc = reach_of(geo[ROD_LENGTH], w)
    if disc > 0.0:
        root = math.sqrt(disc)
        return sph[2] - root, root, w
    return math.nan, math.nan, w


@jit
def elevation_of(la, w):  # pragma: no cover
    """A rod's elevation above the base plane [rad] at offset ``w`` [m] (rod length ``la``)."""
    return math.atan2(math.sqrt(max(reach_of(la, w), 0.0)), -w)


@jit
def spherical_angle_of(fr, i, c, s, psi):  # pragma: no cover
    """Spherical joint i's angle [rad] between the rod and the platform's normal."""
    r = fr[ROT:ROT + 9]
    cos_angle = -math.cos(psi) * (r[2] * c + r[5] * s) + math.sin(psi) * r[8]
    return math.acos(min(max(cos_angle, -1.0), 1.0))


@jit
def _solve_a(fr, rhs0, rhs1, rhs2, out):  # pragma: no cover
    """A^-1 rhs by the adjugate (x, y, yaw components of the parasitic motion)."""
    det = fr[DET]
    for k in range(3):
        at = ADJ + 3 * k
        out[k] = (fr[at] * rhs0 + fr[at + 1] * rhs1 + fr[at + 2] * rhs2) / det


@jit
def _cross(a0, a1, a2, b0, b1, b2, out):  # pragma: no cover
    out[0] = a1 * b2 - a2 * b1
    out[1] = a2 * b0 - a0 * b2
    out[2] = a0 * b1 - a1 * b0


@jit
def _rhs(fr, v0, v1, v2):  # pragma: no cover
    """``-(v . c_i)`` per leg."""
    c = CVEC
    return (-(v0 * fr[c] + v1 * fr[c + 1] + v2 * fr[c + 2]),
            -(v0 * fr[c + 3] + v1 * fr[c + 4] + v2 * fr[c + 5]),
            -(v0 * fr[c + 6] + v1 * fr[c + 7] + v2 * fr[c + 8]))


@jit
def motion_into(geo, fr, xd, xdd, twist, q, qd, qdd, work):  # pragma: no cover
    """The platform's twist and its derivative into ``twist`` (TWIST,), and the slider
    positions ``q`` [m], velocities ``qd`` [m/s] and accelerations ``qdd`` [m/s^2], for the
    pose of frame ``fr``, pose rate ``xd`` and pose acceleration ``xdd`` (z, roll, pitch; per s,
    per s^2). False when a rod cannot clearly reach its sphere (``l^2 - w^2 <= MARGIN l^2``);
    where it cannot reach it at all, that slider's values are NaN."""
    la = geo[ROD_LENGTH]
    zd, rolld, pitchd = xd[0], xd[1], xd[2]
    zdd, rolldd, pitchdd = xdd[0], xdd[1], xdd[2]
    ri = fr[OFFSETS:OFFSETS + 9].reshape((3, 3))
    cvec = fr[CVEC:CVEC + 9].reshape((3, 3))
    a_pitch = fr[A_PITCH:A_PITCH + 3]
    a_roll = fr[A_ROLL:A_ROLL + 3]
    w_known = work[0:3]
    for j in range(3):
        w_known[j] = 0.0 + pitchd * a_pitch[j] + rolld * a_roll[j]
    sol = work[3:6]
    r0, r1, r2 = _rhs(fr, w_known[0], w_known[1], w_known[2])
    _solve_a(fr, r0, r1, r2, sol)
    xd_, yd_, yawd = sol[0], sol[1], sol[2]
    omega = twist[OMEGA:OMEGA + 3]
    omega[0] = w_known[0] + (0.0 + yawd * 0.0)
    omega[1] = w_known[1] + (0.0 + yawd * 0.0)
    omega[2] = w_known[2] + (0.0 + yawd * 1.0)
    o0 = 0.0 + yawd * 0.0 + pitchd * a_pitch[0]
    o1 = 0.0 + yawd * 0.0 + pitchd * a_pitch[1]
    o2 = 0.0 + yawd * 1.0 + pitchd * a_pitch[2]
    ca, sa = a_pitch[1], -a_pitch[0]
    da_pitch = work[9:12]
    da_pitch[0], da_pitch[1], da_pitch[2] = -yawd * ca, -yawd * sa, 0.0 * yawd
    da_roll = work[12:15]
    _cross(o0, o1, o2, a_roll[0], a_roll[1], a_roll[2], da_roll)
    kvec = work[15:18]
    for j in range(3):
        kvec[j] = (0.0 + pitchdd * a_pitch[j] + rolldd * a_roll[j] + pitchd * da_pitch[j]
                   + rolld * da_roll[j])
    cents = work[18:27].reshape((3, 3))
    inner = work[27:30]
    rhs = work[30:33]
    for i in range(3):
        _cross(omega[0], omega[1], omega[2], ri[i, 0], ri[i, 1], ri[i, 2], inner)
        _cross(omega[0], omega[1], omega[2], inner[0], inner[1], inner[2], cents[i])
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        rhs[i] = (-(kvec[0] * cvec[i, 0] + kvec[1] * cvec[i, 1] + kvec[2] * cvec[i, 2])
                  - (-s * cents[i, 0] + c * cents[i, 1]))
    _solve_a(fr, rhs[0], rhs[1], rhs[2], sol)
    xdd_, ydd_, yawdd = sol[0], sol[1], sol[2]
    alpha = twist[ALPHA:ALPHA + 3]
    alpha[0] = kvec[0] + (0.0 + yawdd * 0.0)
    alpha[1] = kvec[1] + (0.0 + yawdd * 0.0)
    alpha[2] = kvec[2] + (0.0 + yawdd * 1.0)
    twist[VEL], twist[VEL + 1], twist[VEL + 2] = xd_, yd_, zd
    twist[ACC], twist[ACC + 1], twist[ACC + 2] = xdd_, ydd_, zdd
    twist[YAW_RATE], twist[YAW_ACC] = yawd, yawdd
    cr = work[33:36]
    ca_ = work[36:39]
    sph = work[0:3]
    reach = True
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        _cross(omega[0], omega[1], omega[2], ri[i, 0], ri[i, 1], ri[i, 2], cr)
        _cross(alpha[0], alpha[1], alpha[2], ri[i, 0], ri[i, 1], ri[i, 2], ca_)
        q[i], root, w = slider_into(geo, fr, i, sph)
        sd0, sd1, sd2 = xd_ + cr[0], yd_ + cr[1], zd + cr[2]
        sdd0 = xdd_ + ca_[0] + cents[i, 0]
        sdd1 = ydd_ + ca_[1] + cents[i, 1]
        sdd2 = zdd + ca_[2] + cents[i, 2]
        wd = c * sd0 + s * sd1
        wdd = c * sdd0 + s * sdd1
        if not reach_of(la, w) > MARGIN * la * la:
            reach = False
        qd[i] = sd2 + w * wd / root    # NaN with the root where the rod cannot reach
        qdd[i] = sdd2 + (wd * wd + w * wdd) / root + (w * wd) ** 2 / root ** 3
    return reach


@jit
def velocity_map_into(geo, fr, jac, cols, work):  # pragma: no cover
    """The Jacobian ``J = dq/d(z, roll, pitch)`` of frame ``fr``'s pose into ``jac`` (3, 3)
    (column 0 all ones: heave moves every slider alike), and into ``cols`` (2, 5) the platform
    motion per unit roll (row 0) and pitch (row 1) rate: xd, yd, omega."""
    la = geo[ROD_LENGTH]
    ri = fr[OFFSETS:OFFSETS + 9].reshape((3, 3))
    sol = work[0:3]
    cr = work[3:6]
    sph = work[6:9]
    for j in range(2):
        a_vec = fr[A_ROLL:A_ROLL + 3] if j == 0 else fr[A_PITCH:A_PITCH + 3]
        r0, r1, r2 = _rhs(fr, a_vec[0], a_vec[1], a_vec[2])
        _solve_a(fr, r0, r1, r2, sol)
        cols[j, 0], cols[j, 1] = sol[0], sol[1]
        cols[j, 2], cols[j, 3], cols[j, 4] = a_vec[0], a_vec[1], a_vec[2] + sol[2]
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        w = sphere_into(geo, fr, i, sph)
        ratio = w / reach_of(la, w) ** 0.5
        jac[i, 0] = 1.0
        for j in range(2):
            _cross(cols[j, 2], cols[j, 3], cols[j, 4], ri[i, 0], ri[i, 1], ri[i, 2], cr)
            jac[i, 1 + j] = ratio * c * (cols[j, 0] + cr[0]) + ratio * s * (cols[j, 1] + cr[1]) \
                + cr[2]


@jit
def motion_rows(geo, pose, pose_d, pose_dd, position, rotation, yaw, twist, q, qd, qdd
                ):  # pragma: no cover
    """For each row of ``pose``, ``pose_d``, ``pose_dd`` (N, 3): the platform's origin
    ``position`` (N, 3) [m], ``rotation`` (N, 9) (row-major), parasitic ``yaw`` (N,) [rad],
    ``twist`` (N, TWIST) and the slider motion ``q``, ``qd``, ``qdd`` (N, 3) (NaN where a rod
    cannot reach)."""
    fr = np.empty(FRAME)
    work = np.empty(WORK)
    for k in range(pose.shape[0]):
        frame_into(geo, pose[k], fr)
        motion_into(geo, fr, pose_d[k], pose_dd[k], twist[k], q[k], qd[k], qdd[k], work)
        position[k] = fr[ORIGIN:ORIGIN + 3]
        rotation[k] = fr[ROT:ROT + 9]
        yaw[k] = fr[YAW]


@jit
def jacobian_rows(geo, pose, jac):  # pragma: no cover
    """The Jacobian of each row of ``pose`` (N, 3) into ``jac`` (N, 3, 3)."""
    fr = np.empty(FRAME)
    work = np.empty(WORK)
    cols = np.empty((2, 5))
    for k in range(pose.shape[0]):
        frame_into(geo, pose[k], fr)
        velocity_map_into(geo, fr, jac[k], cols, work)


@jit
def pose_rows(geo, pose, position, rotation, yaw, spheres, offset, elevation, spherical
              ):  # pragma: no cover
    """For each row of ``pose`` (N, 3): the platform origin ``position`` (N, 3) [m],
    ``rotation`` (N, 9), ``yaw`` (N,) [rad]; per leg the sphere centres ``spheres`` (N, 3, 3)
    [m], their ``offset`` w (N, 3) [m], the rods' ``elevation`` (N, 3) [rad] and the spherical
    joints' angles ``spherical`` (N, 3) [rad] (where a rod cannot reach, ``|w| >= l``: the
    elevation of a rod lying flat, 0 or pi)."""
    fr = np.empty(FRAME)
    la = geo[ROD_LENGTH]
    for k in range(pose.shape[0]):
        frame_into(geo, pose[k], fr)
        position[k] = fr[ORIGIN:ORIGIN + 3]
        rotation[k] = fr[ROT:ROT + 9]
        yaw[k] = fr[YAW]
        for i in range(3):
            w = sphere_into(geo, fr, i, spheres[k, i])
            offset[k, i] = w
            elevation[k, i] = elevation_of(la, w)
            spherical[k, i] = spherical_angle_of(fr, i, geo[LEG_CS + 2 * i],
                                                 geo[LEG_CS + 2 * i + 1], elevation[k, i])


@jit
def inverse_rows(geo, pose, q):  # pragma: no cover
    """Slider positions ``q`` (N, 3) [m] of each row of ``pose`` (N, 3) by
    :func:`slider_into` (NaN where a rod cannot reach). Returns how many are NaN."""
    fr = np.empty(FRAME)
    sph = np.empty(3)
    unreachable = 0
    for k in range(pose.shape[0]):
        frame_into(geo, pose[k], fr)
        for i in range(3):
            q[k, i], _, _ = slider_into(geo, fr, i, sph)
            if math.isnan(q[k, i]):
                unreachable += 1
    return unreachable


@jit
def rotation_rows(roll, pitch, yaw, out):  # pragma: no cover
    """:func:`rotation_into` for each entry of the flat arrays ``roll``, ``pitch``, ``yaw``
    into ``out`` (N, 9)."""
    for k in range(roll.shape[0]):
        rotation_into(roll[k], pitch[k], yaw[k], out[k])


@jit
def parasitic_yaw_rows(roll, pitch, out):  # pragma: no cover
    """:func:`parasitic_yaw_of` for each entry of the flat arrays ``roll``, ``pitch``."""
    for k in range(roll.shape[0]):
        out[k] = parasitic_yaw_of(roll[k], pitch[k])


@jit
def conditioning_of(geo, fr, jac, cols, work):  # pragma: no cover
    """``1 / cond(J diag(1, 1/h, 1/h))`` (the ratio of the extreme singular values) of frame
    ``fr``'s pose, with J by :func:`velocity_map_into` and the singular values from the
    eigenvalues of ``M^T M`` (trigonometric closed form)."""
    hinv = 1.0 / geo[PLATFORM_RADIUS]
    velocity_map_into(geo, fr, jac, cols, work)
    m = work[9:18].reshape((3, 3))
    for i in range(3):
        m[i, 0] = jac[i, 0]
        m[i, 1] = jac[i, 1] * hinv
        m[i, 2] = jac[i, 2] * hinv
    a = work[18:27].reshape((3, 3))
    b = work[27:36].reshape((3, 3))
    for i in range(3):
        for j in range(3):
            a[i, j] = m[0, i] * m[0, j] + m[1, i] * m[1, j] + m[2, i] * m[2, j]
    p1 = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
    qq = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    p2 = (a[0, 0] - qq) ** 2 + (a[1, 1] - qq) ** 2 + (a[2, 2] - qq) ** 2 + 2.0 * p1
    pp = math.sqrt(p2 / 6.0)
    if pp == 0.0:
        return 1.0
    for i in range(3):
        for j in range(3):
            b[i, j] = (a[i, j] - (qq if i == j else 0.0)) / pp
    half_det = (b[0, 0] * (b[1, 1] * b[2, 2] - b[1, 2] * b[2, 1])
                - b[0, 1] * (b[1, 0] * b[2, 2] - b[1, 2] * b[2, 0])
                + b[0, 2] * (b[1, 0] * b[2, 1] - b[1, 1] * b[2, 0])) / 2.0
    phi = math.acos(min(max(half_det, -1.0), 1.0)) / 3.0
    largest = qq + 2.0 * pp * math.cos(phi)
    smallest = qq + 2.0 * pp * math.cos(phi + 2.0 * math.pi / 3.0)
    if largest <= 0.0:
        return 0.0
    return math.sqrt(max(smallest, 0.0) / largest)


@jit
def conditioning_rows(geo, pose, out):  # pragma: no cover
    """:func:`conditioning_of` for each row of ``pose`` (N, 3) into ``out`` (N,)."""
    fr = np.empty(FRAME)
    work = np.empty(WORK)
    jac = np.empty((3, 3))
    cols = np.empty((2, 5))
    for k in range(pose.shape[0]):
        frame_into(geo, pose[k], fr)
        out[k] = conditioning_of(geo, fr, jac, cols, work)


__all__ = ["FRAME", "GEOMETRY", "MARGIN", "TWIST", "conditioning_of", "conditioning_rows",
           "elevation_of", "frame_into", "geometry_of", "geometry_values", "inverse_rows",
           "jacobian_rows", "leg_cos_sin_of", "motion_geometry", "motion_into", "motion_rows",
           "parasitic_yaw_of", "parasitic_yaw_rows", "pose_rows", "reach_of", "rotation_into",
           "rotation_rows", "slider_into", "sphere_into", "spherical_angle_of",
           "velocity_map_into"]
