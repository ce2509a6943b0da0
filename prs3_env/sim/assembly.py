"""Assembling a robot as built: where its platform sits for given slider positions.

The kinematics of :mod:`prs3_env.robot.kinematics` are the drawing's (three identical legs,
closed-form parasitic motion). A built robot differs by machining and assembly tolerances (a
robot file's ``[as_built]`` section): each guide at its own angle and radius, each rod of its own
length, each sphere at its own radius on the platform. The simulator needs that robot's forward
kinematics to assemble its closed chain; :func:`assemble` solves it numerically, as the paper's
forward kinematics does, by Newton on the three rod elevations ``psi_i``: the sphere centres

    P_i = (g_i - l_i cos psi_i) u_i + (q_i + l_i sin psi_i) e_z

must lie as far apart as the spheres on the platform, then the platform's pose is the rigid
motion that carries its spheres onto them. For a robot built exactly to its drawing this gives
the drawing's forward kinematics (``tests/test_plant.py`` checks both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import kinematics
from prs3_env.robot.params import RobotParams

_PAIRS = ((0, 1), (0, 2), (1, 2))


class AssemblyError(ValueError):
    """The built robot cannot be assembled at these slider positions."""


@dataclass(frozen=True)
class BuiltGeometry:
    """A built robot's legs in the base frame and its spheres in the platform frame [m].

    radial, tangent: u_i and t_i (3, 3) of each guide; guide_radius g_i, rod_length l_i (3,);
    spheres: sphere centres in the platform frame (3, 3).
    """

    radial: NDArray[np.float64]
    tangent: NDArray[np.float64]
    guide_radius: NDArray[np.float64]
    rod_length: NDArray[np.float64]
    spheres: NDArray[np.float64]

    @classmethod
    def of(cls, params: RobotParams) -> BuiltGeometry:
        th = params.leg_values("leg_angle")
        u = np.array([[math.cos(a), math.sin(a), 0.0] for a in th])
        t = np.array([[-math.sin(a), math.cos(a), 0.0] for a in th])
        u_design, _ = kinematics.leg_frames(params)
        spheres = np.asarray(params.leg_values("platform_radius"))[:, None] * u_design
        return cls(u, t, np.asarray(params.leg_values("base_radius")),
                   np.asarray(params.leg_values("rod_length")), spheres)


@dataclass(frozen=True)
class Assembly:
    """The built robot assembled: rod elevations psi [rad] (3,), sphere centres [m] (3, 3) and
    the platform's position [m] (3,) and rotation (3, 3), base frame."""

    rod_elevation: NDArray[np.float64]
    sphere_centres: NDArray[np.float64]
    position: NDArray[np.float64]
    rotation: NDArray[np.float64]

    @property
    def pose(self) -> NDArray[np.float64]:
        """Task pose (z [m], roll [rad], pitch [rad]) of the platform frame."""
        r = self.rotation
        return np.array([self.position[2], math.atan2(r[2, 1], r[2, 2]),
                         math.atan2(-r[2, 0], math.hypot(r[2, 1], r[2, 2]))])


def _centres(geo: BuiltGeometry, q: NDArray, psi: NDArray) -> tuple[NDArray, NDArray]:
    """Sphere centres and their derivatives with respect to each rod's elevation."""
    lc, ls = geo.rod_length * np.cos(psi), geo.rod_length * np.sin(psi)
    ez = np.array([0.0, 0.0, 1.0])
    centres = (geo.guide_radius - lc)[:, None] * geo.radial + (q + ls)[:, None] * ez
    derivs = ls[:, None] * geo.radial + lc[:, None] * ez
    return centres, derivs


def assemble(params: RobotParams, q: ArrayLike, guess: ArrayLike | None = None,
             tol: float = 1e-13, max_iter: int = 30) -> Assembly:
    """The built robot ``params`` assembled at true slider positions ``q`` [m].

    ``guess``: rod elevations [rad] to start Newton from (default: the drawing's forward
    kinematics of q). Raises :class:`AssemblyError` when Newton does not converge or a rod
    ends up below its slider.
    """
    geo = BuiltGeometry.of(params)
    q = np.asarray(q, dtype=float)
    if guess is None:
        design = params.design()
        pose = kinematics.forward(design, q)
        guess = kinematics.rod_elevations(design, pose)
    psi = np.array(guess, dtype=float)
    target = np.array([np.sum((geo.spheres[i] - geo.spheres[j]) ** 2) for i, j in _PAIRS])
    for _ in range(max_iter):
        centres, derivs = _centres(geo, q, psi)
        f = np.empty(3)
        jac = np.zeros((3, 3))
        for row, (i, j) in enumerate(_PAIRS):
            d = centres[i] - centres[j]
            f[row] = d @ d - target[row]
            jac[row, i] = 2.0 * d @ derivs[i]
            jac[row, j] = -2.0 * d @ derivs[j]
        step = np.linalg.solve(jac, -f)
        psi = psi + step
        if np.max(np.abs(step)) < tol:
            break
    else:
        raise AssemblyError(f"slider positions q={q.tolist()} m: the built robot does not "
                            f"assemble (Newton did not converge in {max_iter} iterations)")
    if np.any(np.sin(psi) <= 0.0):
        raise AssemblyError(f"slider positions q={q.tolist()} m put a rod below its slider")
    centres, _ = _centres(geo, q, psi)
    rotation, position = _rigid_fit(geo.spheres, centres)
    return Assembly(psi, centres, position, rotation)


def _rigid_fit(local: NDArray, world: NDArray) -> tuple[NDArray, NDArray]:
    """Rotation R and origin p with ``world_i = p + R local_i`` (Kabsch; exact for a rigid
    triangle)."""
    lc, wc = local.mean(axis=0), world.mean(axis=0)
    h = (local - lc).T @ (world - wc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rotation, wc - rotation @ lc
