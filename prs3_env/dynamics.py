"""The dynamic model of the 3-PRS, linear in its parameters (Vallés et al. 2012, eqs. 11-18).

``tau = K(q, qd, qdd) Phi`` (eq. 12): the slider forces [N] that produce slider accelerations
``qdd`` at positions ``q`` and velocities ``qd``, for the parameters ``Phi`` of seven rigid
bodies (three carriages, three rods, the platform: ten standard inertial parameters each) and
three drives (reflected rotor inertia, viscous and Coulomb friction each): 79 parameters.

The closed chain is handled as the paper's eqs. (15)-(17) do: the open tree's Newton-Euler
equations are projected onto the independent (actuated) coordinates through the constraint
Jacobian. Here the projection uses the exact velocity kinematics: for each body b, its partial
velocities ``dv_b / dqd`` and ``domega_b / dqd`` (the columns of the null-space matrix that maps
the three slider rates onto the tree's twelve rates), and

    tau_k = sum_b  v_b^(k) . f_b + omega_b^(k) . n_b,

with ``f_b = m (a - g) + alpha x h + omega x (omega x h)`` and
``n_b = I alpha + omega x (I omega) + h x (a - g)`` about the body's frame origin, in its frame
(``h = m c`` the first moment, ``I`` the inertia about the origin). Each term is linear in
``(m, h, I)``, which gives the regressor.

Body frames: a carriage's frame is parallel to the base frame at the revolute axis point
``B_i``; a rod's frame is its leg frame ``(x, y, z) = (-u_i, -t_i, e_z)`` at ``B_i`` at the home
rod elevation, turning about ``t_i`` (minus its y axis) by ``psi_i - psi_home``, so that a rod's
parameters read naturally (``mx``: first moment towards the centre, ``mz``: upwards, ``Iyy``:
inertia about the revolute axis); the platform's frame is the platform frame. The true
parameter values are read from the compiled MuJoCo model of the robot file (and rotated into
these frames), so the model and the simulator cannot drift apart.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env import kinematics
from prs3_env.model_builder import build_model, slide_name
from prs3_env.params import RobotParams
from prs3_env.run_log import robot_file_hash as robot_hash

INERTIAL = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
INERTIAL_UNITS = ("kg", "kg m", "kg m", "kg m") + ("kg m^2",) * 6
DRIVE = ("armature", "viscous", "coulomb")
DRIVE_UNITS = ("kg", "N s/m", "N")
BODIES = ("carriage0", "carriage1", "carriage2", "rod0", "rod1", "rod2", "platform")


def standard_parameter_names() -> tuple[str, ...]:
    """Names of the 79 standard parameters, in regressor column order (``body.param``)."""
    names = [f"{b}.{p}" for b in BODIES for p in INERTIAL]
    names += [f"drive{i}.{p}" for p in DRIVE for i in range(3)]
    return tuple(names)


def standard_parameter_units() -> tuple[str, ...]:
    units = [u for _ in BODIES for u in INERTIAL_UNITS]
    units += [u for u in DRIVE_UNITS for _ in range(3)]
    return tuple(units)


N_STANDARD = len(BODIES) * len(INERTIAL) + 3 * len(DRIVE)


def _inertial_of_body(model: mujoco.MjModel, name: str,
                      frame: NDArray | None = None) -> NDArray[np.float64]:
    """(m, h, I about the body origin) of a MuJoCo body: 10 values, in the MuJoCo body frame
    or, given ``frame`` (columns: the axes of another frame at the same origin, in MuJoCo body
    coordinates), in that frame."""
    b = model.body(name)
    m = float(b.mass[0])
    c = np.array(b.ipos)
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.array(b.iquat))
    rot = rot.reshape(3, 3)
    i_com = rot @ np.diag(b.inertia) @ rot.T
    i_o = i_com + m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
    h = m * c
    if frame is not None:
        h, i_o = frame.T @ h, frame.T @ i_o @ frame
    return np.array([m, *h, i_o[0, 0], i_o[0, 1], i_o[0, 2], i_o[1, 1], i_o[1, 2], i_o[2, 2]])


def standard_parameters(params: RobotParams) -> NDArray[np.float64]:
    """The 79 standard parameters of a robot file, read from its compiled MuJoCo model."""
    model = build_model(params)
    return standard_parameters_of_model(model)


def standard_parameters_of_model(model: mujoco.MjModel) -> NDArray[np.float64]:
    """The 79 standard parameters of a compiled prs3 model (perturbed or not)."""
    frames = {f"rod{i}": leg_frame(model_leg_angle(model, i)) for i in range(3)}
    phi = [_inertial_of_body(model, b, frames.get(b)) for b in BODIES]
    dofs = [model.joint(slide_name(i)).dofadr[0] for i in range(3)]
    drive = np.concatenate([model.dof_armature[dofs], model.dof_damping[dofs],
                            model.dof_frictionloss[dofs]])
    return np.concatenate([*phi, drive])


def leg_frame(angle: float) -> NDArray[np.float64]:
    """Axes (columns) of a leg's frame in base coordinates: (-u_i, -t_i, e_z), right-handed:
    x towards the centre, y along the revolute axis (reversed), z up."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[-c, s, 0.0], [-s, -c, 0.0], [0.0, 0.0, 1.0]])


def model_leg_angle(model: mujoco.MjModel, i: int) -> float:
    """Leg angle th_i [rad] of a compiled prs3 model, from its revolute axis t_i."""
    axis = model.joint(f"rod_hinge{i}").axis
    return math.atan2(-axis[0], axis[1])


# --- kinematic quantities of every body ---------------------------------------------------------

@dataclass(frozen=True)
class BodyMotion:
    """Motion of every body for a batch of N samples, base frame unless stated.

    For each of the 7 bodies (order of ``BODIES``): ``rotation`` (N, 7, 3, 3) body-to-base,
    ``acc`` (N, 7, 3) acceleration of the frame origin [m/s^2], ``omega`` and ``alpha``
    (N, 7, 3) [rad/s, rad/s^2], and the partial velocities ``v_partial``, ``w_partial``
    (N, 7, 3, 3) [m/s, rad/s per m/s of slider k], axis 2 = k. ``pose`` (N, 3) the task pose.
    """

    pose: NDArray
    rotation: NDArray
    acc: NDArray
    omega: NDArray
    alpha: NDArray
    v_partial: NDArray
    w_partial: NDArray


def _rotation_about(axis: NDArray, angle: NDArray) -> NDArray:
    """Rodrigues: rotation matrices (N, 3, 3) about a fixed unit axis (3,) by angles (N,)."""
    c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) * c + s * k + (1.0 - c) * np.outer(axis, axis)


def body_motion(params: RobotParams, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike,
                pose_guess: ArrayLike | None = None) -> BodyMotion:
    """Kinematics of all bodies from slider positions, velocities and accelerations (N, 3)."""
    q, qd, qdd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
    n = max(len(q), len(qd), len(qdd))
    q, qd, qdd = (np.broadcast_to(a, (n, 3)) for a in (q, qd, qdd))
    pose = kinematics.forward(params, q, guess=pose_guess)
    jac = kinematics.jacobian(params, pose)
    jinv = np.linalg.inv(jac)                                   # pose_d = J^-1 qd
    pose_d, pose_dd = kinematics.task_rates(params, pose, qd, qdd)
    mot = kinematics.platform_motion(params, pose, pose_d, pose_dd)
    # partial motions: pose rate for a unit rate of slider k (velocity part only)
    unit = np.concatenate([jinv[:, :, k] for k in range(3)])   # (3n, 3), k-major
    part = kinematics.platform_motion(params, np.tile(pose, (3, 1)), unit)
    pv = part.velocity.reshape(3, n, 3).transpose(1, 2, 0)      # (n, xyz, k)
    pw = part.angular_velocity.reshape(3, n, 3).transpose(1, 2, 0)

    u, t = kinematics.leg_frames(params)
    la = params.rod_length
    r = params.platform_radius * np.einsum("nab,ib->nia", mot.rotation, u)  # R h u_i
    sph_d = mot.velocity[:, None] + np.cross(mot.angular_velocity[:, None], r)
    sph_dd = (mot.acceleration[:, None] + np.cross(mot.angular_acceleration[:, None], r)
              + np.cross(mot.angular_velocity[:, None],
                         np.cross(mot.angular_velocity[:, None], r)))
    psi = kinematics.rod_elevations(params, pose)                # (n, 3)
    lsin, lcos = la * np.sin(psi), la * np.cos(psi)
    psi_d = np.einsum("nia,ia->ni", sph_d, u) / lsin
    psi_dd = (np.einsum("nia,ia->ni", sph_dd, u) - lcos * psi_d**2) / lsin
    # partial rod rates: u_i . (v^(k) + w^(k) x r_i) / (l sin psi_i)
    sph_pd = pv[:, None, :, :] + np.cross(pw.transpose(0, 2, 1)[:, None, :, :],
                                          r[:, :, None, :]).transpose(0, 1, 3, 2)
    psi_p = np.einsum("niak,ia->nik", sph_pd, u) / lsin[:, :, None]   # (n, leg, k)

    rot = np.zeros((n, 7, 3, 3))
    acc = np.zeros((n, 7, 3))
    omega = np.zeros((n, 7, 3))
    alpha = np.zeros((n, 7, 3))
    vp = np.zeros((n, 7, 3, 3))
    wp = np.zeros((n, 7, 3, 3))
    psi_home = params.home_rod_elevation
    legs = [leg_frame(a) for a in kinematics.leg_angles(params)]
    for i in range(3):
        # carriage i: translation along z
        rot[:, i] = np.eye(3)
        acc[:, i, 2] = qdd[:, i]
        vp[:, i, 2, i] = 1.0
        # rod i: carried by its slider, turning about t_i
        j = 3 + i
        rot[:, j] = _rotation_about(t[i], psi[:, i] - psi_home) @ legs[i]
        acc[:, j, 2] = qdd[:, i]
        omega[:, j] = psi_d[:, i, None] * t[i]
        alpha[:, j] = psi_dd[:, i, None] * t[i]
        vp[:, j, 2, i] = 1.0
        wp[:, j] = t[i][None, :, None] * psi_p[:, i, None, :]
    rot[:, 6] = mot.rotation
    acc[:, 6] = mot.acceleration
    omega[:, 6] = mot.angular_velocity
    alpha[:, 6] = mot.angular_acceleration
    vp[:, 6] = pv
    wp[:, 6] = pw
    return BodyMotion(pose, rot, acc, omega, alpha, vp, wp)


def _sym_bilinear(x: NDArray, y: NDArray) -> NDArray:
    """Coefficients of x^T I y in (Ixx, Ixy, Ixz, Iyy, Iyz, Izz) for symmetric I (..., 6)."""
    return np.stack([x[..., 0] * y[..., 0], x[..., 0] * y[..., 1] + x[..., 1] * y[..., 0],
                     x[..., 0] * y[..., 2] + x[..., 2] * y[..., 0], x[..., 1] * y[..., 1],
                     x[..., 1] * y[..., 2] + x[..., 2] * y[..., 1], x[..., 2] * y[..., 2]],
                    axis=-1)


def regressor(params: RobotParams, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike,
              pose_guess: ArrayLike | None = None) -> NDArray[np.float64]:
    """Standard regressor K (N, 3, 79) with ``tau = K Phi`` [N] (eq. 12), base frame gravity.

    q [m], qd [m/s], qdd [m/s^2]: slider positions, velocities, accelerations, shape (3,) or
    (N, 3). Columns in the order of :func:`standard_parameter_names`.
    """
    q2, qd2, qdd2 = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (q, qd, qdd))
    bm = body_motion(params, q2, qd2, qdd2, pose_guess)
    n = len(bm.pose)
    qd2 = np.broadcast_to(qd2, (n, 3))
    qdd2 = np.broadcast_to(qdd2, (n, 3))
    rt = bm.rotation.transpose(0, 1, 3, 2)                         # base-to-body
    g = np.array([0.0, 0.0, params.gravity])
    a = np.einsum("nbij,nbj->nbi", rt, bm.acc + g)                 # a - g_vector, body frame
    w = np.einsum("nbij,nbj->nbi", rt, bm.omega)
    al = np.einsum("nbij,nbj->nbi", rt, bm.alpha)
    v_k = np.einsum("nbij,nbjk->nbki", rt, bm.v_partial)           # (n, body, k, 3)
    w_k = np.einsum("nbij,nbjk->nbki", rt, bm.w_partial)
    a_, w_, al_ = a[:, :, None], w[:, :, None], al[:, :, None]      # broadcast over k
    col_m = np.einsum("nbki,nbki->nbk", v_k, np.broadcast_to(a_, v_k.shape))
    vw = np.einsum("nbki,nbki->nbk", v_k, np.broadcast_to(w_, v_k.shape))
    ww = np.einsum("nbi,nbi->nb", w, w)
    col_h = (np.cross(v_k, al_) + vw[..., None] * w_ - ww[:, :, None, None] * v_k
             + np.cross(a_, w_k))
    col_i = _sym_bilinear(w_k, al_) + _sym_bilinear(np.cross(w_k, w_), w_)
    body_cols = np.concatenate([col_m[..., None], col_h, col_i], axis=-1)  # (n, body, k, 10)
    k_mat = np.zeros((n, 3, N_STANDARD))
    k_mat[:, :, :70] = body_cols.transpose(0, 2, 1, 3).reshape(n, 3, 70)
    eye = np.eye(3)
    k_mat[:, :, 70:73] = eye * qdd2[:, None, :]
    k_mat[:, :, 73:76] = eye * qd2[:, None, :]
    k_mat[:, :, 76:79] = eye * np.sign(qd2)[:, None, :]
    return k_mat


# --- base parameters ----------------------------------------------------------------------------

@dataclass(frozen=True)
class BaseParameters:
    """The identifiable combinations of the standard parameters (numerical QR).

    ``independent``: indices of the standard parameters kept (column pivoting order);
    ``combination`` (n_base, 79): ``Phi_base = combination @ Phi``; ``names``: readable names
    (the kept parameter, plus what folds into it); ``rank`` = n_base.
    """

    independent: NDArray[np.intp]
    combination: NDArray[np.float64]
    names: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def rank(self) -> int:
        return len(self.independent)

    def of(self, phi: ArrayLike) -> NDArray[np.float64]:
        """Base parameters of a standard parameter vector."""
        return self.combination @ np.asarray(phi, dtype=float)

    def reduce(self, k_mat: NDArray) -> NDArray:
        """Base regressor (..., 3, n_base) from the standard one."""
        return k_mat[..., self.independent]

    def describe(self, tol: float = 1e-9) -> list[str]:
        """One line per base parameter: its name = its combination of standard parameters."""
        names = standard_parameter_names()
        lines = []
        for row, name in zip(self.combination, self.names, strict=True):
            terms = [f"{c:+.6g} {names[j]}" for j, c in enumerate(row) if abs(c) > tol]
            lines.append(f"{name} = {' '.join(terms)}")
        return lines


def random_states(params: RobotParams, n: int, seed: int = 0,
                  speed: float = 0.3, accel: float = 5.0) -> tuple[NDArray, NDArray, NDArray]:
    """n random (q, qd, qdd) inside the workspace: poses uniform in a box about home kept when
    inside, slider velocities [m/s] and accelerations [m/s^2] uniform in +-speed, +-accel."""
    rng = np.random.default_rng(seed)
    home = np.array(params.home_pose)
    span = np.array([0.45 * params.stroke, 0.35, 0.35])
    poses = []
    while len(poses) < n:
        pose = home + rng.uniform(-span, span)
        if kinematics.workspace_check(params, pose).inside:
            poses.append(pose)
    q = kinematics.inverse(params, np.array(poses))
    return q, rng.uniform(-speed, speed, (n, 3)), rng.uniform(-accel, accel, (n, 3))


def base_parameters(params: RobotParams, n_states: int = 400, seed: int = 0,
                    rel_tol: float = 1e-8) -> BaseParameters:
    """Base parameters by QR with column pivoting of the regressor stacked over random states.

    A standard parameter is dependent when its column lies in the span of the pivoted ones to
    ``rel_tol`` times the largest diagonal of R; the combination matrix folds each dependent
    parameter into the kept ones (``Phi_base = Phi_1 + R11^-1 R12 Phi_2``).
    """
    import scipy.linalg

    q, qd, qdd = random_states(params, n_states, seed)
    w = regressor(params, q, qd, qdd).reshape(-1, N_STANDARD)
    # Scale columns to unit RMS so that units do not decide the pivoting. A column that is
    # zero up to round-off (a parameter that never acts, e.g. a rod's inertia about an axis it
    # never turns about) is zeroed, not scaled up into noise.
    norms = np.linalg.norm(w, axis=0)
    null = norms <= 1e-9 * norms.max()
    scale = np.where(null, 1.0, norms)
    w = np.where(null, 0.0, w)
    _, r, piv = scipy.linalg.qr(w / scale, mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    rank = int(np.sum(diag > rel_tol * diag[0]))
    keep, dep = piv[:rank], piv[rank:]
    beta = scipy.linalg.solve_triangular(r[:rank, :rank], r[:rank, rank:])  # scaled units
    comb = np.zeros((rank, N_STANDARD))
    comb[np.arange(rank), keep] = 1.0
    # undo the column scaling: w_dep = w_keep (S_keep^-1 beta S_dep)
    comb[:, dep] = (beta * scale[dep][None, :]) / scale[keep][:, None]
    order = np.argsort(keep)  # present them in standard-parameter order
    keep, comb = keep[order], comb[order]
    names_all = standard_parameter_names()
    units_all = standard_parameter_units()
    names = []
    for idx, row in zip(keep, comb, strict=True):
        folded = sum(1 for j in dep if abs(row[j]) > 1e-9)
        names.append(names_all[idx] + (f" (+{folded} folded)" if folded else ""))
    return BaseParameters(keep, comb, tuple(names), tuple(units_all[i] for i in keep))


# --- fast evaluation of M, C qd and G for one state ----------------------------------------------

@dataclass(frozen=True)
class _FastTerms:
    """Body-by-body evaluation of M, C qd and G for one state (Kane's equations).

    With the partial velocities V (3 x 3, xyz by slider) and partial angular velocities W of a
    body, its first moment h and inertia I about its origin in base axes:
    ``M_b = m V^T V + W^T I W + W^T [h]x V + (W^T [h]x V)^T``,
    ``G_b = V^T m g e_z + W^T (h x g e_z)`` and
    ``c_b = V^T (m a + alpha x h + w x (w x h)) + W^T (I alpha + w x I w + h x a)``, with the
    accelerations a, alpha at zero slider acceleration. Carriages and rods reduce to scalars.
    """

    params: RobotParams
    constants: tuple

    @classmethod
    def build(cls, params: RobotParams, phi: NDArray) -> _FastTerms:
        from prs3_env.dynamics_kernel import kernel_constants

        return cls(params, kernel_constants(params, phi))

    def terms(self, q: ArrayLike, qd: ArrayLike, pose: ArrayLike | None,
              velocities: tuple = (), coriolis: bool = True) -> tuple:
        """``(M, C(q, qd) qd, G)`` and, for each ``v`` in ``velocities``, ``C(q, qd) v``.

        ``C(q, qd) v`` is the Christoffel form: with ``c(x) = C(q, x) x`` quadratic in x,
        ``C(q, qd) v = (c(qd + v) - c(qd - v)) / 4`` (polarisation), so ``M' - 2 C`` is skew.
        ``coriolis=False`` skips ``C(q, qd) qd`` (None in its place). Compiled kernel:
        :mod:`prs3_env.dynamics_kernel`.
        """
        from prs3_env.dynamics_kernel import terms_kernel

        if pose is None:
            pose = kinematics.forward(self.params, np.asarray(q, dtype=float))
        # always C-contiguous float64: one compiled specialisation serves every caller
        vels = np.ascontiguousarray(np.reshape(np.asarray(velocities, dtype=float), (-1, 3)))
        m_mat, c, g, cv = terms_kernel(*self.constants,
                                       np.ascontiguousarray(pose, dtype=float),
                                       np.ascontiguousarray(qd, dtype=float), vels,
                                       bool(coriolis))
        return (m_mat, c if coriolis else None, g, *cv)


# --- the model ----------------------------------------------------------------------------------

MODEL_SCHEMA = "prs3-dynamic-model/1"


@dataclass(frozen=True)
class DynamicModel:
    """``M(q) qdd + C(q, qd) qd + G(q) + F(qd) = tau`` in slider coordinates, SI units.

    Evaluated from the base regressor: ``G(q) = K(q, 0, 0) Phi`` (eq. 13), the columns of M
    from ``K(q, 0, e_i) Phi - G`` (eq. 14), ``C qd = K(q, qd, 0) Phi - G - F(qd)`` (eq. 18).
    ``params`` gives the geometry (kinematics) and the drive constants that turn forces into
    volts; ``base`` and ``values`` the dynamics (ground truth or identified).
    """

    params: RobotParams
    base: BaseParameters
    values: NDArray[np.float64]
    std: NDArray[np.float64] | None = None
    source: str = "ground truth"
    metadata: dict | None = None

    def __post_init__(self) -> None:
        values = np.asarray(self.values, dtype=float)
        if values.shape != (self.base.rank,) or not np.all(np.isfinite(values)):
            raise ValueError(f"DynamicModel.values must be {self.base.rank} finite numbers")
        # An equivalent standard parameter vector: the kept parameters take the base values,
        # the folded ones zero. It gives exactly the same forces (K Phi_eq = K_base Phi_base).
        eq = np.zeros(N_STANDARD)
        eq[self.base.independent] = values
        object.__setattr__(self, "_fast", _FastTerms.build(self.params, eq))

    @classmethod
    def from_params(cls, params: RobotParams) -> DynamicModel:
        """The ground-truth model of a robot file (its MuJoCo model's parameters)."""
        base = base_parameters(params)
        return cls(params, base, base.of(standard_parameters(params)), source="ground truth",
                   metadata={"robot_hash": robot_hash(params)})

    # --- evaluation -----------------------------------------------------------------------
    def inverse_dynamics(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> NDArray:
        """Slider forces [N] for positions [m], velocities [m/s], accelerations [m/s^2]."""
        single = np.ndim(q) == 1 and np.ndim(qd) == 1 and np.ndim(qdd) == 1
        k_mat = self.base.reduce(regressor(self.params, q, qd, qdd))
        tau = k_mat @ self.values
        return tau[0] if single else tau

    def terms(self, q: ArrayLike, qd: ArrayLike, pose: ArrayLike | None = None
              ) -> tuple[NDArray, NDArray, NDArray]:
        """``(M(q), C(q, qd) qd, G(q))`` of one state at once: the fast path for control.

        q [m], qd [m/s]; ``pose`` (z [m], roll, pitch [rad]), if known (e.g. from the
        observation), saves the forward kinematics. Same values as :meth:`mass_matrix`,
        :meth:`coriolis` and :meth:`gravity` (to round-off) in tens of microseconds.
        """
        return self._fast.terms(q, qd, pose)[:3]

    def gravity_fast(self, q: ArrayLike, pose: ArrayLike | None = None) -> NDArray:
        """G(q) [N] of one state through the fast path (no velocity terms evaluated)."""
        return self._fast.terms(q, np.zeros(3), pose, (), coriolis=False)[2]

    def coriolis_times(self, q: ArrayLike, qd: ArrayLike, v: ArrayLike,
                       pose: ArrayLike | None = None) -> NDArray:
        """``C(q, qd) v`` [N] with the Christoffel-symbol C (``M' - 2 C`` skew-symmetric), as
        the passivity-based laws need it (``C(q, qd) qd_d``, ``C(q, qd) qd_r``)."""
        return self._fast.terms(q, qd, pose, (v,), coriolis=False)[3]

    def control_terms(self, q: ArrayLike, qd: ArrayLike, velocities: tuple = (),
                      pose: ArrayLike | None = None, coriolis: bool = True) -> tuple:
        """``(M, C qd, G, C v_1, C v_2, ...)`` of one state in one pass (shared kinematics);
        ``coriolis=False`` leaves out ``C qd`` (None), which the passivity laws do not use."""
        return self._fast.terms(q, qd, pose, tuple(velocities), coriolis)

    def gravity(self, q: ArrayLike) -> NDArray:
        """G(q) [N]: slider forces that hold the robot still (eq. 13)."""
        z = np.zeros_like(np.asarray(q, dtype=float))
        return self.inverse_dynamics(q, z, z)

    def friction(self, qd: ArrayLike) -> NDArray:
        """F(qd) [N]: viscous and Coulomb friction of the drives."""
        qd = np.asarray(qd, dtype=float)
        fv, fc = self._drive("viscous"), self._drive("coulomb")
        return fv * qd + fc * np.sign(qd)

    def mass_matrix(self, q: ArrayLike) -> NDArray:
        """M(q) [kg] (3, 3), rotor inertia included (eq. 14, via eq. 17's reduction)."""
        q = np.asarray(q, dtype=float)
        rows = np.concatenate([q[None], np.tile(q, (3, 1))])
        z = np.zeros((4, 3))
        acc = np.concatenate([np.zeros((1, 3)), np.eye(3)])
        tau = self.inverse_dynamics(rows, z, acc)
        return (tau[1:] - tau[0]).T

    def coriolis(self, q: ArrayLike, qd: ArrayLike) -> NDArray:
        """The vector C(q, qd) qd [N] (eq. 18)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        tau = self.inverse_dynamics(np.stack([q, q]), np.stack([np.zeros(3), qd]),
                                    np.zeros((2, 3)))
        return tau[1] - tau[0] - self.friction(qd)

    def _drive(self, kind: str) -> NDArray:
        """Per-axis drive parameter from the base parameters (0 if it was not identifiable)."""
        names = standard_parameter_names()
        out = np.zeros(3)
        for i in range(3):
            j = names.index(f"drive{i}.{kind}")
            hit = np.flatnonzero(self.base.independent == j)
            if len(hit):
                out[i] = self.values[hit[0]]
        return out

    # --- volts -----------------------------------------------------------------------------
    def force_to_volts(self, force: ArrayLike) -> NDArray:
        """Amplifier command [V] for slider forces [N] below current saturation."""
        return np.asarray(force, dtype=float) / self.params.force_per_volt

    def volts_to_force(self, volts: ArrayLike) -> NDArray:
        """Slider forces [N] for amplifier commands [V] (saturation at the peak current)."""
        v = np.asarray(volts, dtype=float)
        current = np.clip(v * self.params.amplifier_gain, -self.params.amplifier_peak_current,
                          self.params.amplifier_peak_current)
        return current * self.params.force_per_current

    # --- files -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the model as JSON: base-parameter names, values, std, combination, metadata."""
        doc = {
            "schema": MODEL_SCHEMA, "source": self.source,
            "robot": self.params.to_toml_string(), "robot_hash": robot_hash(self.params),
            "standard_names": list(standard_parameter_names()),
            "base": [{"name": n, "unit": u, "index": int(i), "value": float(v),
                      "std": None if self.std is None else float(s)}
                     for n, u, i, v, s in zip(self.base.names, self.base.units,
                                              self.base.independent, self.values,
                                              self.std if self.std is not None
                                              else [math.nan] * len(self.values), strict=True)],
            "combination": self.base.combination.tolist(),
            "metadata": self.metadata or {},
        }
        Path(path).write_text(json.dumps(doc, indent=1) + "\n")

    @classmethod
    def default(cls) -> DynamicModel:
        """The bundled identified model of the bundled robot file (``prs3_env/models``), made by
        the command in its metadata (``prs3 identify``); the baselines use it by default."""
        return cls.load(Path(__file__).parent / "models" / "upv_3prs_identified.json")

    @classmethod
    def load(cls, path: str | Path) -> DynamicModel:
        """Read a model file written by :meth:`save` (identified or ground truth)."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read dynamic model {path}: {exc}") from exc
        if doc.get("schema") != MODEL_SCHEMA:
            raise ValueError(f"{path} is not a prs3 dynamic model (schema "
                             f"{doc.get('schema')!r}, expected {MODEL_SCHEMA!r})")
        if list(doc["standard_names"]) != list(standard_parameter_names()):
            raise ValueError(f"{path} was made for another parameterisation")
        params = RobotParams.from_toml_string(doc["robot"], origin=f"{path} [robot]")
        if robot_hash(params) != doc["robot_hash"]:
            raise ValueError(f"{path}: the embedded robot file does not match its hash")
        entries = doc["base"]
        base = BaseParameters(
            independent=np.array([e["index"] for e in entries], dtype=np.intp),
            combination=np.array(doc["combination"], dtype=float),
            names=tuple(e["name"] for e in entries), units=tuple(e["unit"] for e in entries))
        values = np.array([e["value"] for e in entries], dtype=float)
        stds = [e["std"] for e in entries]
        std = None if any(s is None for s in stds) else np.array(stds, dtype=float)
        return cls(params, base, values, std, doc.get("source", "file"), doc.get("metadata"))
