"""Test oracles and drivers shared by several test modules (plain functions; fixtures live in
``conftest.py``).

The gravity oracle is independent of the dynamic model it checks: the potential energy of the
moving bodies from the exact kinematics, differentiated by virtual work.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import kinematics
from prs3_env.robot.params import RobotParams


def potential_energy(params: RobotParams, pose: ArrayLike) -> float:
    """Gravitational potential energy of the moving bodies at a task pose [J] (base plane = 0)."""
    x = np.asarray(pose, dtype=float)
    q = kinematics.inverse(params, x, check_stroke=False)
    psi = kinematics.rod_elevations(params, x)
    fp = kinematics.full_pose(params, x)
    com_platform = fp.position[2] + fp.rotation[2] @ np.asarray(params.platform_com)
    com_rods = q + params.rod_com_distance * np.sin(psi)
    return params.gravity * (params.carriage_mass * q.sum() + params.rod_mass * com_rods.sum()
                             + params.platform_mass * com_platform)


def gravity_forces(params: RobotParams, pose: ArrayLike, step: float = 1e-6) -> NDArray:
    """Slider forces [N] that hold the robot still against gravity at a task pose.

    Virtual work in task coordinates: ``J^T F = dU/dx``, so ``F = J^-T dU/dx``, with the
    gradient by central differences of :func:`potential_energy` (error ~ step^2).
    """
    x = np.asarray(pose, dtype=float)
    grad = np.empty(3)
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = step
        grad[k] = (potential_energy(params, x + dx) - potential_energy(params, x - dx)) / (2 * step)
    jac = kinematics.jacobian(params, x)
    return np.linalg.solve(jac.T, grad)



def regressor_terms(model, q: ArrayLike, qd: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """M(q), C(q, qd) qd and G(q) from the regressor alone (the paper's eqs. 13, 14 and 18),
    independently of the compiled one-state kernel: ``G = K(q, 0, 0) Phi``,
    ``M e_i = K(q, 0, e_i) Phi - G``, ``C qd = K(q, qd, 0) Phi - G - F(qd)``."""
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    rows = np.tile(q, (5, 1))
    vel = np.zeros((5, 3))
    vel[4] = qd
    acc = np.zeros((5, 3))
    acc[1:4] = np.eye(3)
    tau = model.inverse_dynamics(rows, vel, acc)
    g = tau[0]
    return (tau[1:4] - g).T, tau[4] - g - model.friction(qd), g


def dead_zone(robot: RobotParams, kp: float) -> NDArray:
    """The largest static error [m] per slider a PD law of stiffness ``kp`` [N/m] may be left with
    by the drives' dry friction at the home pose: the breakaway level of each slider and the
    ball screw's loss on the force it carries, ``(F_s + (1 - eta) (G + F_s)) / (eta Kp)``."""
    eta = robot.screw_efficiency
    static = np.asarray(robot.leg_values("static_friction"))
    weight = robot.gravity * (np.asarray(robot.leg_values("carriage_mass"))
                              + np.asarray(robot.leg_values("rod_mass"))
                              + robot.platform_mass * robot.platform_mass_factor / 3.0)
    return (static + (1.0 - eta) * (weight + static)) / (eta * kp)


#: [s] of wall clock: how long a wait on another process may take before the machine counts as
#: hung. It bounds a test's duration only; no verdict is a measured duration.
HANG_GUARD = 240.0


def wait_for(predicate: Callable[[], bool], what: str, proc: subprocess.Popen | None = None,
             *, guard: float = HANG_GUARD, clock: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], None] = time.sleep, poll: float = 0.05) -> None:
    """Poll ``predicate`` until it holds, for a test that waits on another process (a log
    writer, a deploy, a supervisor). The verdict comes from the processes, not the clock: with
    ``proc`` (the run the wait depends on), that process ending first fails at once, naming
    its exit code and stderr; ``guard`` seconds of ``clock`` only keep a hung machine from
    hanging the suite (``AssertionError`` "hung: ..."). ``clock`` and ``sleep`` are injected
    so that the guard itself is tested in simulated time."""
    start = clock()
    while not predicate():
        if proc is not None and proc.poll() is not None and not predicate():
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {what}: "
                                 f"{proc.stderr.read() if proc.stderr else ''}")
        if clock() - start > guard:
            raise AssertionError(f"hung: {what} did not happen within {guard:g} s")
        sleep(poll)
