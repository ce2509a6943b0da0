"""Compiled evaluation of ``M(q)``, ``C(q, qd) qd``, ``G(q)`` and ``C(q, qd) v`` for one state.

The model-based control laws need these every 10 ms control period, and interpreted Python
spends over 100 us on the few thousand floating-point operations. This module writes the same
computation as the regressor (Kane's equations over the seven bodies after the closed chain's
velocity kinematics) as one numba-compiled kernel; ``tests/test_dynamics.py`` checks it against
the batched regressor ``K(q, qd, qdd) Phi`` to round-off. Compiled once per machine (cached
beside this file).

Names: ``v_pose`` / ``w_pose`` (3 x 3) are the platform's velocity and angular velocity per unit
rate of heave, roll and pitch (columns); ``v_slider`` / ``w_slider`` the same per unit slider
rate; ``jinv`` = J^-1 maps slider rates onto pose rates.
"""

from __future__ import annotations

import math
from typing import NamedTuple, TypedDict

import numba as nb
import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.dynamics.parameters import leg_frame
from prs3_env.robot.kinematics import leg_angles, leg_frames, motion
from prs3_env.robot.kinematics.motion import ROD_LENGTH
from prs3_env.robot.params import RobotParams


class _JitOptions(TypedDict):
    """Keyword arguments of ``numba.njit`` for every function of the kernel."""

    cache: bool
    nogil: bool
    fastmath: bool


_JIT: _JitOptions = {"cache": True, "nogil": True, "fastmath": False}

# Entries of the kernel's ``geometry`` vector: the kinematics' (motion.motion_geometry), then
# gravity [m/s^2], the rods' home elevation [rad] and the platform's mass [kg].
GRAVITY, PSI_HOME, PLATFORM_MASS = range(motion.GEOMETRY, motion.GEOMETRY + 3)


class KernelConstants(NamedTuple):
    """What the kernel needs of a robot and its parameters, as contiguous float64 arrays.

    geometry (GEOMETRY + 3,): entries named by the index constants; leg_cs (3, 2): cos, sin of
    the leg angles; tvec (3, 3): revolute axes t_i; legs (3, 3, 3): leg frames; rod_h (3, 3):
    rods' first moments (leg frames) [kg m]; bodies (3, 4): per leg armature [kg], carriage mass
    [kg], rod mass [kg], rod inertia about its revolute axis [kg m^2]; platform_h (3,) [kg m],
    platform_i (3, 3) [kg m^2]: the platform's first moment and inertia (platform frame).
    """

    geometry: NDArray
    leg_cs: NDArray
    tvec: NDArray
    legs: NDArray
    rod_h: NDArray
    bodies: NDArray
    platform_h: NDArray
    platform_i: NDArray


@nb.njit(**_JIT)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@nb.njit(**_JIT)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@nb.njit(**_JIT)
def _inv3(a):
    c11 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c12 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c13 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c11 + a[0, 1] * c12 + a[0, 2] * c13
    out = np.empty((3, 3))
    inv = 1.0 / det
    out[0, 0] = c11 * inv
    out[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * inv
    out[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * inv
    out[1, 0] = c12 * inv
    out[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
    out[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
    out[2, 0] = c13 * inv
    out[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
    out[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv
    return out, det


@nb.njit(**_JIT)
def _bias(geometry, fr, leg_cs, jinv, v_pose, w_pose, rod_scalars, rod_vectors, mp, platform_h,
          platform_i, qd):
    """c(q, qd): slider forces at zero slider acceleration, less gravity (one velocity), at the
    pose of frame ``fr``; the platform's motion by
    :func:`~prs3_env.robot.kinematics.motion.motion_into` at zero pose acceleration."""
    pd = jinv @ qd
    twist = np.empty(motion.TWIST)
    work = np.empty(motion.WORK)
    q_now, qd_now, qdd0 = np.empty(3), np.empty(3), np.empty(3)
    motion.motion_into(geometry, fr, pd, np.zeros(3), twist, q_now, qd_now, qdd0, work)
    vel = twist[motion.VEL:motion.VEL + 3]
    omega = twist[motion.OMEGA:motion.OMEGA + 3]
    acc = twist[motion.ACC:motion.ACC + 3]
    alpha = twist[motion.ALPHA:motion.ALPHA + 3]
    rot = fr[motion.ROT:motion.ROT + 9].reshape((3, 3))
    ri = fr[motion.OFFSETS:motion.OFFSETS + 9].reshape((3, 3))
    pdd0 = -(jinv @ qdd0)
    acc_b = acc + v_pose @ pdd0
    alpha_b = alpha + w_pose @ pdd0
    cvec = np.zeros(3)
    for i in range(3):
        u = np.array([leg_cs[i, 0], leg_cs[i, 1], 0.0])
        lsin, lcos = rod_scalars[i, 0], rod_scalars[i, 1]
        s_t, i_tt = rod_scalars[i, 2], rod_scalars[i, 3]
        pi = rod_vectors[i, 0]
        h = rod_vectors[i, 1]
        wxr = _cross(omega, ri[i])
        psi_d = (_dot(u, vel) + _dot(u, wxr)) / lsin
        sph_dd = acc_b + _cross(alpha_b, ri[i]) + _cross(omega, wxr)
        psi_dd = (_dot(u, sph_dd) - lcos * psi_d * psi_d) / lsin
        cvec += pi * (i_tt * psi_dd)
        cvec[i] += psi_dd * s_t - psi_d * psi_d * h[2]
    rt = rot.T
    om, al, ac = rt @ omega, rt @ alpha_b, rt @ acc_b
    force = mp * ac + _cross(al, platform_h) + _cross(om, _cross(om, platform_h))
    moment = platform_i @ al + _cross(om, platform_i @ om) + _cross(platform_h, ac)
    vb = rt @ (v_pose @ jinv)
    wb = rt @ (w_pose @ jinv)
    for kk in range(3):
        cvec[kk] += _dot(vb[:, kk], force) + _dot(wb[:, kk], moment)
    return cvec


@nb.njit(**_JIT)
def terms_kernel(geometry, leg_cs, tvec, legs, rod_h, bodies, platform_h, platform_i, pose, qd,
                 velocities, want_c):
    """M (3, 3) [kg], c = C(q, qd) qd (3,) [N], G (3,) [N] and C(q, qd) v [N] for each row v of
    ``velocities`` (n, 3), at a task pose (z [m], roll, pitch [rad]) and slider rates qd [m/s].

    The first eight arguments are a :class:`KernelConstants`; ``want_c`` False skips c (zeros).
    """
    la = geometry[ROD_LENGTH]
    g, psi0 = geometry[GRAVITY], geometry[PSI_HOME]
    fr = np.empty(motion.FRAME)
    motion.frame_into(geometry, pose, fr)
    rot = fr[motion.ROT:motion.ROT + 9].reshape((3, 3))
    ri = fr[motion.OFFSETS:motion.OFFSETS + 9].reshape((3, 3))
    # the velocity map: J's rows, and the platform's twist per unit pose rate (columns)
    jac = np.empty((3, 3))
    cols = np.empty((2, 5))
    motion.velocity_map_into(geometry, fr, jac, cols, np.empty(motion.WORK))
    v_pose = np.zeros((3, 3))
    w_pose = np.zeros((3, 3))
    v_pose[2, 0] = 1.0
    for col in range(2):
        v_pose[0, col + 1], v_pose[1, col + 1] = cols[col, 0], cols[col, 1]
        for j in range(3):
            w_pose[j, col + 1] = cols[col, 2 + j]
    jinv, _ = _inv3(jac)
    v_slider = v_pose @ jinv            # platform partial velocities, column k per slider
    w_slider = w_pose @ jinv
    m_mat = np.zeros((3, 3))
    grav = np.zeros(3)
    for i in range(3):
        m_mat[i, i] = bodies[i, 0] + bodies[i, 1]
        grav[i] = bodies[i, 1] * g
    rod_scalars = np.empty((3, 4))
    rod_vectors = np.empty((3, 2, 3))
    sphere = np.empty(3)
    for i in range(3):
        c, s = leg_cs[i, 0], leg_cs[i, 1]
        u = np.array([c, s, 0.0])
        t = tvec[i]
        psi = motion.elevation_of(la, motion.sphere_into(geometry, fr, i, sphere))
        lsin, lcos = la * math.sin(psi), la * math.cos(psi)
        rxu = _cross(ri[i], u)
        pi = (u @ v_slider + rxu @ w_slider) / lsin
        # rod first moment in base axes: Rot(t, psi - psi0) (leg frame) h_body
        v = legs[i] @ rod_h[i]
        ang = psi - psi0
        cth, sth = math.cos(ang), math.sin(ang)
        h = v * cth + _cross(t, v) * sth + t * (_dot(t, v) * (1.0 - cth))
        s_t = t[0] * h[1] - t[1] * h[0]
        m_r, i_tt = bodies[i, 2], bodies[i, 3]
        m_mat[i, i] += m_r
        m_mat += i_tt * np.outer(pi, pi)
        m_mat[:, i] += s_t * pi
        m_mat[i, :] += s_t * pi
        grav += g * s_t * pi
        grav[i] += m_r * g
        rod_scalars[i, 0], rod_scalars[i, 1] = lsin, lcos
        rod_scalars[i, 2], rod_scalars[i, 3] = s_t, i_tt
        rod_vectors[i, 0] = pi
        rod_vectors[i, 1] = h
    rt = rot.T
    vb = rt @ v_slider
    wb = rt @ w_slider
    mp = geometry[PLATFORM_MASS]
    hx = np.array([[0.0, -platform_h[2], platform_h[1]], [platform_h[2], 0.0, -platform_h[0]],
                   [-platform_h[1], platform_h[0], 0.0]])
    x = wb.T @ hx @ vb
    m_mat += mp * (vb.T @ vb) + wb.T @ platform_i @ wb + x + x.T
    g_b = np.array([g * rot[2, 0], g * rot[2, 1], g * rot[2, 2]])
    grav += mp * (vb.T @ g_b) + wb.T @ _cross(platform_h, g_b)
    n = velocities.shape[0]
    c_times_v = np.empty((n, 3))
    for j in range(n):
        c_times_v[j] = 0.25 * (
            _bias(geometry, fr, leg_cs, jinv, v_pose, w_pose, rod_scalars, rod_vectors, mp,
                  platform_h, platform_i, qd + velocities[j])
            - _bias(geometry, fr, leg_cs, jinv, v_pose, w_pose, rod_scalars, rod_vectors, mp,
                    platform_h, platform_i, qd - velocities[j]))
    cvec = np.zeros(3)
    if want_c:
        cvec = _bias(geometry, fr, leg_cs, jinv, v_pose, w_pose, rod_scalars, rod_vectors, mp,
                     platform_h, platform_i, qd)
    return m_mat, cvec, grav, c_times_v


def kernel_constants(params: RobotParams, phi: NDArray) -> KernelConstants:
    """The kernel's constants for a robot and an (equivalent) standard parameter vector."""
    body = phi[:70].reshape(7, 10)
    th = leg_angles(params)
    _, t = leg_frames(params)
    ixx, ixy, ixz, iyy, iyz, izz = body[6, 4:]
    geometry = np.concatenate([motion.motion_geometry(params),
                               [params.gravity, params.home_rod_elevation, body[6, 0]]])
    leg_cs = np.stack([np.cos(th), np.sin(th)], axis=1)
    legs = np.array([leg_frame(a) for a in th])
    bodies = np.stack([phi[70:73], body[:3, 0], body[3:6, 0], body[3:6, 7]], axis=1)
    platform_i = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return KernelConstants(geometry, leg_cs, np.ascontiguousarray(t), legs,
                           np.ascontiguousarray(body[3:6, 1:4]), np.ascontiguousarray(bodies),
                           body[6, 1:4].copy(), platform_i)
