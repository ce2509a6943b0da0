"""The dynamic parameters of the 3-PRS: names, units and their values for a robot file.

The model (``tau = K(q, qd, qdd) Phi``, the paper's eq. 12) has 79 standard parameters: for each of
seven rigid bodies (three carriages, three rods, the platform) its mass ``m``, first moment
``h = m c`` (``mx, my, mz``) and inertia about its frame origin (``Ixx ... Izz``); and for each
of the three drives the reflected rotor inertia (``armature``), viscous and Coulomb friction.

Body frames: a carriage's frame is parallel to the base frame at its revolute-axis point
``B_i``; a rod's frame is its leg frame ``(x, y, z) = (-u_i, -t_i, e_z)`` at ``B_i`` at the home
rod elevation, turning about ``t_i`` with the rod, so that a rod's parameters read naturally
(``mx``: first moment towards the centre, ``mz``: upwards, ``Iyy``: inertia about the revolute
axis); the platform's frame is the platform frame. :func:`standard_parameters` computes them
from the robot file's values; the simulator builds its bodies from the same values
(``tests/test_dynamics.py`` checks that MuJoCo's compiled model carries exactly these).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.params import RobotParams

INERTIAL = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
INERTIAL_UNITS = ("kg", "kg m", "kg m", "kg m") + ("kg m^2",) * 6
DRIVE = ("armature", "viscous", "coulomb")
DRIVE_UNITS = ("kg", "N s/m", "N")
BODIES = ("carriage0", "carriage1", "carriage2", "rod0", "rod1", "rod2", "platform")
N_STANDARD = len(BODIES) * len(INERTIAL) + 3 * len(DRIVE)

#: Half-extents of the carriage's block [m] (x radial, y tangential, z up): its inertia only.
#: A carriage only translates, so its inertia never acts on the sliders.
CARRIAGE_HALF_EXTENTS = (0.025, 0.04, 0.03)


@functools.cache
def standard_parameter_names() -> tuple[str, ...]:
    """Names of the 79 standard parameters, in regressor column order (``body.param``)."""
    names = [f"{b}.{p}" for b in BODIES for p in INERTIAL]
    names += [f"drive{i}.{p}" for p in DRIVE for i in range(3)]
    return tuple(names)


@functools.cache
def standard_parameter_units() -> tuple[str, ...]:
    """SI units of the 79 standard parameters, in regressor column order."""
    units = [u for _ in BODIES for u in INERTIAL_UNITS]
    units += [u for u in DRIVE_UNITS for _ in range(3)]
    return tuple(units)


def leg_frame(angle: float) -> NDArray[np.float64]:
    """Axes (columns) of a leg's frame in base coordinates: (-u_i, -t_i, e_z), right-handed:
    x towards the centre, y along the revolute axis (reversed), z up."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[-c, s, 0.0], [-s, -c, 0.0], [0.0, 0.0, 1.0]])


def carriage_inertia(params: RobotParams) -> tuple[float, float, float]:
    """Principal inertias of a carriage about its centre [kg m^2] (a uniform block)."""
    a, b, c = CARRIAGE_HALF_EXTENTS
    m = params.carriage_mass
    return (m / 3 * (b**2 + c**2), m / 3 * (a**2 + c**2), m / 3 * (a**2 + b**2))


def rod_home_direction(params: RobotParams) -> NDArray[np.float64]:
    """Unit vector along a rod at the home pose, in its leg frame (-u, -t, e_z)."""
    psi = params.home_rod_elevation
    return np.array([math.cos(psi), 0.0, math.sin(psi)])


def inertial_parameters(mass: float, com: NDArray, inertia_com: NDArray) -> NDArray[np.float64]:
    """(m, h, I about the frame origin) of a body: 10 values, from its mass [kg], centre of mass
    [m] and inertia about the centre of mass [kg m^2] (3 x 3), all in the body frame."""
    c = np.asarray(com, dtype=float)
    i_o = np.asarray(inertia_com, dtype=float) + mass * (np.dot(c, c) * np.eye(3)
                                                         - np.outer(c, c))
    h = mass * c
    return np.array([mass, *h, i_o[0, 0], i_o[0, 1], i_o[0, 2], i_o[1, 1], i_o[1, 2],
                     i_o[2, 2]])


def standard_parameters(params: RobotParams) -> NDArray[np.float64]:
    """The 79 standard parameters of a robot file, in regressor column order (SI units).

    Per leg, a robot file's ``[as_built]`` factors on the carriages', rods', rotors' and
    friction values and on the platform's mass apply (its geometric deviations are not
    parameters of the model: the model has the drawing's kinematics).
    """
    d = rod_home_direction(params)
    rod_i = (params.rod_inertia_transverse * (np.eye(3) - np.outer(d, d))
             + params.rod_inertia_axial * np.outer(d, d))
    carriages, rods = [], []
    for mass, factor in zip(params.leg_values("carriage_mass"), params.carriage_mass_factor,
                            strict=True):
        carriages.append(inertial_parameters(
            mass, np.zeros(3), factor * np.diag(carriage_inertia(params))))
    for mass, factor in zip(params.leg_values("rod_mass"), params.rod_mass_factor, strict=True):
        rods.append(inertial_parameters(mass, params.rod_com_distance * d, factor * rod_i))
    platform = inertial_parameters(
        params.platform_mass * params.platform_mass_factor,
        np.add(params.platform_com, params.platform_com_offset),
        params.platform_mass_factor * np.diag(params.platform_inertia))
    drive = np.concatenate([np.asarray(params.leg_values("rotor_inertia")) * params.screw_ratio**2,
                            params.leg_values("viscous_friction"),
                            params.leg_values("coulomb_friction")])
    return np.concatenate([*carriages, *rods, platform, drive])
