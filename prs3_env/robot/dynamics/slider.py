"""One slider against its friction under drive forces held a period each: the model the
hardware bridge plans its open-loop steps on (:class:`hw_bridge.stopping.SensingStop`).

Pure functions of the robot file's friction; the integration is compiled, so that a plan of a
few dozen periods costs microseconds inside the 10 ms loop at the moment of a fault.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.params import RobotParams

#: Rows of :func:`step_response`'s result: downward travel [m], peak speed [m/s], final
#: velocity [m/s].
TRAVEL, PEAK, FINAL = 0, 1, 2


def step_response(params: RobotParams, mass: ArrayLike, gravity: ArrayLike,
                  forces: Sequence[ArrayLike] | NDArray, dt: float, substeps: int = 20,
                  friction_scale: ArrayLike = 1.0) -> tuple[NDArray, NDArray, NDArray]:
    """How a slider at rest responds to drive forces held one period each, on the robot
    file's friction: (downward travel [m], peak speed [m/s], final velocity [m/s]) per slider.

    ``mass`` [kg] and ``gravity`` [N] per slider (or one number); ``forces`` [N] upward, one
    array (or number) per period of ``dt`` [s], integrated in ``substeps`` Euler steps per
    period. The friction is the robot file's, times ``friction_scale`` (per slider or one
    number): at rest the breakaway level ``static_friction``, sliding the Stribeck curve
    ``F_c + (F_s - F_c) exp(-(v / v_s)^2)`` and viscous friction, plus the screw's loss
    ``(1 - screw_efficiency)`` times the drive force; a slider whose speed would change sign
    stops.
    """
    p = params
    scale = np.broadcast_to(np.asarray(friction_scale, dtype=float), (3,))
    push = np.empty((len(forces), 3))
    for k, u in enumerate(forces):
        push[k] = np.broadcast_to(np.asarray(u, dtype=float), (3,))
    out = np.empty((3, 3))
    _step_response(np.ascontiguousarray(np.broadcast_to(np.asarray(mass, dtype=float), (3,))),
                   np.ascontiguousarray(np.broadcast_to(np.asarray(gravity, dtype=float), (3,))),
                   push, dt, substeps, scale * p.static_friction, scale * p.coulomb_friction,
                   scale * p.viscous_friction, p.stribeck_velocity, 1.0 - p.screw_efficiency,
                   out)
    return out[TRAVEL], out[PEAK], out[FINAL]


@jit
def _step_response(mass, gravity, forces, dt, substeps, f_s, f_c, f_v, v_s, loss,
                   out):  # pragma: no cover
    """:func:`step_response` for forces (n, 3) [N] into ``out`` (3, 3): rows travel, peak,
    final velocity; columns the sliders."""
    h = dt / substeps
    for i in range(3):
        v = x = peak = 0.0
        for k in range(forces.shape[0]):
            drive = forces[k, i]
            net = drive - gravity[i]                      # upward, before friction [N]
            for _ in range(substeps):
                moving = v != 0.0
                if moving:
                    level = f_c[i] + (f_s[i] - f_c[i]) * math.exp(-((v / v_s) ** 2))
                else:
                    level = f_s[i]
                level = level + loss * abs(drive)
                if not moving and abs(net) <= level:
                    v_new = 0.0                           # held by the breakaway friction
                else:
                    if moving:
                        direction = 1.0 if v > 0.0 else -1.0
                    else:
                        direction = 1.0 if net > 0.0 else -1.0
                    f = net - direction * level - f_v[i] * v
                    v_new = v + f / mass[i] * h
                    if moving and v_new * v < 0.0:
                        v_new = 0.0                       # friction stops it, not reverses it
                x = x + 0.5 * (v + v_new) * h
                v = v_new
                if abs(v) > peak:
                    peak = abs(v)
        out[TRAVEL, i] = -x
        out[PEAK, i] = peak
        out[FINAL, i] = v


__all__ = ["FINAL", "PEAK", "TRAVEL", "step_response"]
