"""A sampled task-space trajectory's slider motion and workspace margins, compiled.

An environment samples its reference every control period (``prs3_env.references``): for each
sample, the slider positions, velocities and accelerations (:func:`~.inverse.inverse`,
:func:`~.rates.joint_rates`) and whether the pose is inside the workspace
(:func:`~.workspace.evaluate_workspace`). :func:`trajectory_rows` computes all of it for a block
of samples in one compiled pass, with the formulas of those modules (the parasitic motion of
``platform_frame``, the differentiated leg-plane constraints of ``_rate_setup`` and ``_motion``,
the velocity map of ``_velocity_map``) written out on floats; ``tests/test_kinematics.py``
checks it against them.

It decides nothing at a limit: it reports the poses that are *clearly* inside the workspace,
every limit farther than :data:`MARGIN` away. A caller checks any other pose with
:func:`~.workspace.evaluate_workspace`, the one definition of the limits, which also names what a
pose violates.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics.geometry import leg_cos_sin
from prs3_env.robot.params import RobotParams

#: How far inside every limit a pose must be for :func:`trajectory_rows` to call it inside
#: (m, rad, and of the conditioning ratio): far above the last bits in which the compiled and
#: the vectorised arithmetic may differ, far below anything physical.
MARGIN = 1e-9

# Places in the geometry (trajectory_geometry).
(BASE_RADIUS, ROD_LENGTH, PLATFORM_RADIUS, COS_3TH0, SIN_3TH0, SLIDER_MIN, SLIDER_MAX,
 ROD_MIN, ROD_MAX, SPHERICAL_MAX, MIN_CONDITIONING) = range(11)
LEG_CS = 11  # then cos, sin of each leg angle
TRAJECTORY_GEOMETRY = LEG_CS + 6
SCRATCH = 45 + 43  # working values of one row


def trajectory_geometry(params: RobotParams, min_conditioning: float) -> NDArray[np.float64]:
    """What :func:`trajectory_rows` needs of a robot and of the conditioning limit (0: none)."""
    out = np.empty(TRAJECTORY_GEOMETRY)
    out[BASE_RADIUS], out[ROD_LENGTH] = params.base_radius, params.rod_length
    out[PLATFORM_RADIUS] = params.platform_radius
    out[COS_3TH0] = math.cos(3.0 * params.first_leg_angle)
    out[SIN_3TH0] = math.sin(3.0 * params.first_leg_angle)
    out[SLIDER_MIN], out[SLIDER_MAX] = params.slider_min, params.slider_max
    out[ROD_MIN], out[ROD_MAX] = params.rod_elevation_min, params.rod_elevation_max
    out[SPHERICAL_MAX] = params.spherical_joint_max_angle
    out[MIN_CONDITIONING] = min_conditioning
    out[LEG_CS:] = np.ravel(leg_cos_sin(params))
    return out


@jit
def trajectory_rows(geometry, pose, pose_d, pose_dd, q, qd, qdd, inside):  # pragma: no cover
    """For each row of ``pose``, ``pose_d``, ``pose_dd`` (M, 3) [m, rad; per s; per s^2]: the
    slider positions ``q`` [m], velocities ``qd`` [m/s] and accelerations ``qdd`` [m/s^2], and
    ``inside``: True when the pose is finite and clearly inside the workspace (every limit
    more than :data:`MARGIN` away). Returns the number of rows not clearly inside."""
    doubtful = 0
    scratch = np.empty(SCRATCH)
    for k in range(pose.shape[0]):
        ok = True
        for j in range(3):
            if not (math.isfinite(pose[k, j]) and math.isfinite(pose_d[k, j])
                    and math.isfinite(pose_dd[k, j])):
                ok = False
        if ok:
            ok = _row(geometry, pose[k], pose_d[k], pose_dd[k], q[k], qd[k], qdd[k], scratch)
        inside[k] = ok
        if not ok:
            doubtful += 1
    return doubtful


@jit
def _row(geo, x, xd, xdd, q, qd, qdd, scratch):  # pragma: no cover
    """One sample: the slider motion into q, qd, qdd; True when clearly inside."""
    h = geo[PLATFORM_RADIUS]
    z, roll, pitch = x[0], x[1], x[2]
    # platform_frame: the parasitic yaw, the rotation entries, the origin
    yaw = math.atan2(math.sin(pitch) * math.sin(roll), math.cos(pitch) + math.cos(roll))
    cg, sg = math.cos(roll), math.sin(roll)
    cb, sb = math.cos(pitch), math.sin(pitch)
    ca, sa = math.cos(yaw), math.sin(yaw)
    r = scratch[0:9]
    r[0], r[1], r[2] = ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg
    r[3], r[4], r[5] = sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg
    r[6], r[7], r[8] = -sb, cb * sg, cb * cg
    half_diff = 0.5 * (r[4] - r[0])
    p = scratch[9:12]
    p[0] = h * (-half_diff * geo[COS_3TH0] + r[3] * geo[SIN_3TH0])
    p[1] = -h * (half_diff * geo[SIN_3TH0] + r[3] * geo[COS_3TH0])
    p[2] = z
    # _rate_setup: per leg r_i = R h u_i and c_i = r_i x t_i; the matrix A by its adjugate
    ri = scratch[12:21].reshape((3, 3))
    cvec = scratch[21:30].reshape((3, 3))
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
    adj = scratch[30:39].reshape((3, 3))
    adj[0, 0], adj[0, 1], adj[0, 2] = (a22 * a33 - a23 * a32, a13 * a32 - a12 * a33,
                                       a12 * a23 - a13 * a22)
    adj[1, 0], adj[1, 1], adj[1, 2] = (a23 * a31 - a21 * a33, a11 * a33 - a13 * a31,
                                       a13 * a21 - a11 * a23)
    adj[2, 0], adj[2, 1], adj[2, 2] = (a21 * a32 - a22 * a31, a12 * a31 - a11 * a32,
                                       a11 * a22 - a12 * a21)
    det = a11 * adj[0, 0] + a12 * adj[1, 0] + a13 * adj[2, 0]
    a_pitch = scratch[39:42]
    a_pitch[0], a_pitch[1], a_pitch[2] = -sa, ca, 0.0
    a_roll = scratch[42:45]
    a_roll[0], a_roll[1], a_roll[2] = r[0], r[3], r[6]
    work = scratch[45:]
    ok = _motion(geo, p, ri, cvec, adj, det, a_pitch, a_roll, z, xd, xdd, q, qd, qdd, work)
    return ok and _clearly_inside(geo, r, p, ri, cvec, adj, det, a_pitch, a_roll, q, work)


@jit
def _solve_a(adj, det, rhs0, rhs1, rhs2, out):  # pragma: no cover
    """A^-1 rhs by the adjugate (x, y, yaw components of the parasitic motion)."""
    for k in range(3):
        out[k] = (adj[k, 0] * rhs0 + adj[k, 1] * rhs1 + adj[k, 2] * rhs2) / det


@jit
def _cross(a0, a1, a2, b0, b1, b2, out):  # pragma: no cover
    out[0] = a1 * b2 - a2 * b1
    out[1] = a2 * b0 - a0 * b2
    out[2] = a0 * b1 - a1 * b0


@jit
def _motion(geo, p, ri, cvec, adj, det, a_pitch, a_roll, z, xd, xdd, q, qd, qdd,
            work):  # pragma: no cover
    """``_motion`` on floats: the slider positions, velocities and accelerations; False when a
    rod cannot reach its sphere (clearly)."""
    g, la = geo[BASE_RADIUS], geo[ROD_LENGTH]
    zd, rolld, pitchd = xd[0], xd[1], xd[2]
    zdd, rolldd, pitchdd = xdd[0], xdd[1], xdd[2]
    w_known = work[0:3]
    for j in range(3):
        w_known[j] = 0.0 + pitchd * a_pitch[j] + rolld * a_roll[j]
    sol = work[3:6]
    r0, r1, r2 = _rhs(cvec, w_known)
    _solve_a(adj, det, r0, r1, r2, sol)
    xd_, yd_, yawd = sol[0], sol[1], sol[2]
    omega = work[6:9]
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
    _solve_a(adj, det, rhs[0], rhs[1], rhs[2], sol)
    xdd_, ydd_, yawdd = sol[0], sol[1], sol[2]
    alpha0 = kvec[0] + (0.0 + yawdd * 0.0)
    alpha1 = kvec[1] + (0.0 + yawdd * 0.0)
    alpha2 = kvec[2] + (0.0 + yawdd * 1.0)
    cr = work[33:36]
    ca_ = work[36:39]
    reach = True
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        _cross(omega[0], omega[1], omega[2], ri[i, 0], ri[i, 1], ri[i, 2], cr)
        _cross(alpha0, alpha1, alpha2, ri[i, 0], ri[i, 1], ri[i, 2], ca_)
        sph0, sph1, sph2 = p[0] + ri[i, 0], p[1] + ri[i, 1], p[2] + ri[i, 2]
        sd0, sd1, sd2 = xd_ + cr[0], yd_ + cr[1], zd + cr[2]
        sdd0 = xdd_ + ca_[0] + cents[i, 0]
        sdd1 = ydd_ + ca_[1] + cents[i, 1]
        sdd2 = zdd + ca_[2] + cents[i, 2]
        w = c * sph0 + s * sph1 - g
        wd = c * sd0 + s * sd1
        wdd = c * sdd0 + s * sdd1
        disc = la * la - w * w
        if not disc > MARGIN * la * la:
            reach = False
            disc = max(disc, 0.0)
        root = math.sqrt(disc)
        q[i] = sph2 - root
        qd[i] = sd2 + w * wd / root
        qdd[i] = sdd2 + (wd * wd + w * wdd) / root + (w * wd) ** 2 / root ** 3
    return reach


@jit
def _rhs(cvec, vec):  # pragma: no cover
    """``-(vec . c_i)`` per leg."""
    return (-(vec[0] * cvec[0, 0] + vec[1] * cvec[0, 1] + vec[2] * cvec[0, 2]),
            -(vec[0] * cvec[1, 0] + vec[1] * cvec[1, 1] + vec[2] * cvec[1, 2]),
            -(vec[0] * cvec[2, 0] + vec[1] * cvec[2, 1] + vec[2] * cvec[2, 2]))


@jit
def _clearly_inside(geo, r, p, ri, cvec, adj, det, a_pitch, a_roll, q,
                    work):  # pragma: no cover
    """Stroke, rod joints, spherical joints and conditioning, each more than MARGIN inside."""
    g, la = geo[BASE_RADIUS], geo[ROD_LENGTH]
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        if not (q[i] - geo[SLIDER_MIN] > MARGIN and geo[SLIDER_MAX] - q[i] > MARGIN):
            return False
        w = c * (p[0] + ri[i, 0]) + s * (p[1] + ri[i, 1]) - g
        psi = math.atan2(math.sqrt(max(la * la - w * w, 0.0)), -w)
        if not (psi - geo[ROD_MIN] > MARGIN and geo[ROD_MAX] - psi > MARGIN):
            return False
        cos_angle = -math.cos(psi) * (r[2] * c + r[5] * s) + math.sin(psi) * r[8]
        angle = math.acos(min(max(cos_angle, -1.0), 1.0))
        if not geo[SPHERICAL_MAX] - angle > MARGIN:
            return False
    if geo[MIN_CONDITIONING] > 0.0:
        return _conditioning(geo, p, ri, cvec, adj, det, a_pitch, a_roll, work) \
            - geo[MIN_CONDITIONING] > MARGIN
    return True


@jit
def _conditioning(geo, p, ri, cvec, adj, det, a_pitch, a_roll, work):  # pragma: no cover
    """``1 / cond(J diag(1, 1/h, 1/h))`` (the ratio of the extreme singular values), with J by
    ``_velocity_map`` and the singular values from the eigenvalues of ``M^T M``."""
    g, la, h = geo[BASE_RADIUS], geo[ROD_LENGTH], geo[PLATFORM_RADIUS]
    hinv = 1.0 / h
    m = work[0:9].reshape((3, 3))
    sol = work[9:12]
    cr = work[12:15]
    cols = work[15:25].reshape((2, 5))  # per unit roll and pitch rate: xd, yd, omega
    for j in range(2):
        a_vec = a_roll if j == 0 else a_pitch
        r0, r1, r2 = _rhs(cvec, a_vec)
        _solve_a(adj, det, r0, r1, r2, sol)
        cols[j, 0], cols[j, 1] = sol[0], sol[1]
        cols[j, 2], cols[j, 3], cols[j, 4] = a_vec[0], a_vec[1], a_vec[2] + sol[2]
    for i in range(3):
        c, s = geo[LEG_CS + 2 * i], geo[LEG_CS + 2 * i + 1]
        w = c * (p[0] + ri[i, 0]) + s * (p[1] + ri[i, 1]) - g
        ratio = w / (la * la - w * w) ** 0.5
        m[i, 0] = 1.0
        for j in range(2):
            _cross(cols[j, 2], cols[j, 3], cols[j, 4], ri[i, 0], ri[i, 1], ri[i, 2], cr)
            m[i, 1 + j] = (ratio * c * (cols[j, 0] + cr[0]) + ratio * s * (cols[j, 1] + cr[1])
                           + cr[2]) * hinv
    # eigenvalues of the symmetric A = M^T M (trigonometric closed form)
    a = work[25:34].reshape((3, 3))
    b = work[34:43].reshape((3, 3))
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
