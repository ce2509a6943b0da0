"""One control period of the plant, compiled: the drives and MuJoCo's steps in one call.

A control period is one or two parts (the DAC's previous output for the computation delay, then
the new one), each of equal physics steps. At every physics step the drives
(:func:`prs3_env.sim.drive.drive_substep`) set the amplifiers' currents (``data.ctrl``) and the
sliders' dry-friction levels (``model.dof_frictionloss``), then ``mj_step`` and
``mj_kinematics`` run, the sliders' mean acceleration over the step is kept for the next one
and the worst loop-closure gap (rod end to sphere centre) is tracked; after each part the
warnings MuJoCo counted tell whether the simulation diverged. :func:`advance_part` and
:func:`advance_period` do all of it in compiled code that holds no GIL, reading and writing
MuJoCo's memory in place (:mod:`prs3_env.sim.native`), so that one call steps one plant and
threads step many at once. :class:`~prs3_env.sim.plant.Plant` is the Python face of it.

What the compiled code needs of a plant is three rows of numbers:

* its **addresses** (:func:`plant_addresses`, int64, the places named ``MODEL`` ...
  ``ACTUATOR_FORCE``): the C model and data and the buffers read or written;
* its drives' **constants** (:meth:`prs3_env.sim.drive.DriveConstants.packed`);
* its running **state** (float64, :data:`PLANT_STATE` values): the drives' state (spent I^2 t
  budgets, last currents), the sliders' mean acceleration over the last physics step
  [m/s^2], and the amplifiers' charge [A s] over the current period with the time it covers
  [s] (their ratio is the period's mean current).

The generated model lays out slide i and hinge i as joints 2i and 2i + 1 (``qpos`` and
``qvel`` entries), its amplifiers as actuators 0-2, and the rod-end and sphere sites in two runs
of three; :class:`~prs3_env.sim.plant.Plant` checks that before it uses these functions.
"""

from __future__ import annotations

import math

import mujoco
import numba as nb
import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.rows import Place, Row
from prs3_env.sim.drive import DRIVE_STATE, drive_substep
from prs3_env.sim.native import (
    array_address,
    f64_at,
    i32_at,
    mj_kinematics,
    mj_step,
    timestep_address,
)

# Places in a plant's address row.
(MODEL, DATA, TIMESTEP, QPOS, QVEL, QACC, CTRL, FRICTIONLOSS, ROD_ENDS, SPHERES, WARNINGS,
 WARNING_STRIDE, N_WARNINGS, PLATFORM_XPOS, PLATFORM_XMAT, ACTUATOR_FORCE) = range(16)
ADDRESSES = 16

# Places in a plant's running state.
DRIVE = 0                      # the drives' state (DRIVE_STATE values)
ACCEL = DRIVE + DRIVE_STATE    # 3: the sliders' mean acceleration over the last step [m/s^2]
CHARGE = ACCEL + 3             # 3: the amplifiers' charge over the current period [A s]
CHARGE_TIME = CHARGE + 3       # the time that charge covers [s]
PLANT_STATE = CHARGE_TIME + 1

#: A true-state record (:func:`read_true_state`), and what an environment's info reports of it.
TRUE_ROW = Row(
    "the true state after a period",
    Place("q", 3, "m", "slider positions", info="q"),
    Place("qd", 3, "m/s", "slider velocities"),
    Place("psi", 3, "rad", "rod elevations"),
    Place("qdd", 3, "m/s^2", "slider accelerations (MuJoCo's qacc)", info="qdd"),
    Place("pose", 3, "m, rad, rad", "the platform's task pose (z, roll, pitch)", info="pose"),
    Place("current", 3, "A", "the amplifiers' currents of the last physics step",
          info="current"),
)
TRUE = TRUE_ROW.at
TRUE_STATE = TRUE_ROW.size

# What advance_part / advance_period report besides the worst squared gap.
OK, DIVERGED = 0, 1


def plant_addresses(model: mujoco.MjModel, data: mujoco.MjData, platform_body: int,
                    rod_end_site: int, sphere_site: int) -> NDArray[np.int64]:
    """The address row of one model and data (valid while both live; rebuild it for a copy).

    platform_body: the platform body's id; rod_end_site, sphere_site: the first site of each
    run of three.
    """
    warnings = data.warning.number
    out = np.empty(ADDRESSES, dtype=np.int64)
    out[MODEL], out[DATA] = model._address, data._address
    out[TIMESTEP] = timestep_address(model)
    out[QPOS], out[QVEL], out[QACC] = (array_address(a) for a in (data.qpos, data.qvel,
                                                                   data.qacc))
    out[CTRL] = array_address(data.ctrl)
    out[FRICTIONLOSS] = array_address(model.dof_frictionloss)
    out[ROD_ENDS] = array_address(data.site_xpos[rod_end_site])
    out[SPHERES] = array_address(data.site_xpos[sphere_site])
    out[WARNINGS] = array_address(warnings)
    out[WARNING_STRIDE] = warnings.strides[0] // 4
    out[N_WARNINGS] = len(warnings)
    out[PLATFORM_XPOS] = array_address(data.xpos[platform_body])
    out[PLATFORM_XMAT] = array_address(data.xmat[platform_body])
    out[ACTUATOR_FORCE] = array_address(data.actuator_force)
    return out


@jit
def advance_part(addr, drive, state, volts, duration, n):  # pragma: no cover
    """Hold ``volts`` [V] for ``duration`` seconds in ``n`` equal physics steps (n >= 1).

    Adds the part's charge to the period's (``state[CHARGE:]``, ``state[CHARGE_TIME]``).
    Returns the worst squared loop-closure gap over the part [m^2] and :data:`OK` or
    :data:`DIVERGED` (MuJoCo counted a warning since its last reset).
    """
    model, data = addr[MODEL], addr[DATA]
    qvel = nb.carray(f64_at(addr[QVEL]), 6)
    ctrl = nb.carray(f64_at(addr[CTRL]), 3)
    friction = nb.carray(f64_at(addr[FRICTIONLOSS]), 6)
    timestep = nb.carray(f64_at(addr[TIMESTEP]), 1)
    ends = nb.carray(f64_at(addr[ROD_ENDS]), 9)
    spheres = nb.carray(f64_at(addr[SPHERES]), 9)
    drive_state = state[DRIVE:DRIVE + DRIVE_STATE]
    accel = state[ACCEL:ACCEL + 3]
    before = np.empty(3)
    current = np.empty(3)
    level = np.empty(3)
    h = duration / n
    timestep[0] = h
    worst = 0.0
    c0 = c1 = c2 = 0.0
    for _ in range(n):
        before[0], before[1], before[2] = qvel[0], qvel[2], qvel[4]
        drive_substep(drive, drive_state, volts, before, accel, h, current, level)
        c0 = c0 + current[0] * h
        c1 = c1 + current[1] * h
        c2 = c2 + current[2] * h
        ctrl[0], ctrl[1], ctrl[2] = current[0], current[1], current[2]
        friction[0], friction[2], friction[4] = level[0], level[1], level[2]
        mj_step(model, data)
        mj_kinematics(model, data)
        # the sliders' mean acceleration over the step (RK4 leaves qacc of one stage)
        for i in range(3):
            accel[i] = (qvel[2 * i] - before[i]) / h
        # the largest squared rod-end-to-sphere distance, leg by leg in order
        sq = 0.0
        for i in range(3):
            dx = ends[3 * i] - spheres[3 * i]
            dy = ends[3 * i + 1] - spheres[3 * i + 1]
            dz = ends[3 * i + 2] - spheres[3 * i + 2]
            d = dx * dx + dy * dy + dz * dz
            if i == 0 or d > sq:
                sq = d
        if sq > worst:
            worst = sq
    state[CHARGE] = state[CHARGE] + c0
    state[CHARGE + 1] = state[CHARGE + 1] + c1
    state[CHARGE + 2] = state[CHARGE + 2] + c2
    state[CHARGE_TIME] += duration
    warnings = nb.carray(i32_at(addr[WARNINGS]), addr[N_WARNINGS] * addr[WARNING_STRIDE])
    for w in range(addr[N_WARNINGS]):
        if warnings[w * addr[WARNING_STRIDE]] != 0:
            return worst, DIVERGED
    return worst, OK


@jit
def advance_period(addr, drive, state, volts, previous, first, n_first, second,
                   n_second):  # pragma: no cover
    """One control period: ``previous`` [V] for ``first`` seconds in ``n_first`` steps, then
    ``volts`` [V] for ``second`` seconds in ``n_second`` steps (a part of no steps is
    skipped). Starts the period's charge afresh; stops after a part that diverged.

    Returns the worst loop-closure gap over the period [m] and :data:`OK` or :data:`DIVERGED`.
    """
    for i in range(3):
        state[CHARGE + i] = 0.0
    state[CHARGE_TIME] = 0.0
    worst = 0.0
    if n_first > 0:
        worst, status = advance_part(addr, drive, state, previous, first, n_first)
        if status != OK:
            return math.sqrt(worst), status
    if n_second > 0:
        part, status = advance_part(addr, drive, state, volts, second, n_second)
        if part > worst:
            worst = part
        if status != OK:
            return math.sqrt(worst), status
    return math.sqrt(worst), OK


@jit
def read_true_state(addr, out):  # pragma: no cover
    """The true state after a period into ``out`` (:data:`TRUE_ROW`): slider positions
    [m], velocities [m/s], rod elevations [rad], slider accelerations [m/s^2] (MuJoCo's
    ``qacc``), the platform's task pose (z [m], roll, pitch [rad]) and the amplifiers' currents
    of the last physics step [A]."""
    qpos = nb.carray(f64_at(addr[QPOS]), 6)
    qvel = nb.carray(f64_at(addr[QVEL]), 6)
    qacc = nb.carray(f64_at(addr[QACC]), 6)
    xpos = nb.carray(f64_at(addr[PLATFORM_XPOS]), 3)
    r = nb.carray(f64_at(addr[PLATFORM_XMAT]), 9)
    force = nb.carray(f64_at(addr[ACTUATOR_FORCE]), 3)
    for i in range(3):
        out[TRUE.q + i] = qpos[2 * i]
        out[TRUE.qd + i] = qvel[2 * i]
        out[TRUE.psi + i] = qpos[2 * i + 1]
        out[TRUE.qdd + i] = qacc[2 * i]
        out[TRUE.current + i] = force[i]
    out[TRUE.pose] = xpos[2]
    out[TRUE.pose + 1] = math.atan2(r[7], r[8])
    out[TRUE.pose + 2] = math.atan2(-r[6], math.hypot(r[7], r[8]))


@jit
def advance_periods(lo, hi, addr, drive, state, volts, previous, schedule, gap,
                    status):  # pragma: no cover
    """:func:`advance_period` for plants ``lo`` to ``hi - 1`` of a batch (rows of ``addr``,
    ``drive``, ``state``, ``volts``, ``previous``; ``schedule`` rows: first [s], its steps,
    second [s], its steps), their gaps [m] and statuses into ``gap`` and ``status``."""
    for i in range(lo, hi):
        gap[i], status[i] = advance_period(addr[i], drive[i], state[i], volts[i], previous[i],
                                           schedule[i, 0], int(schedule[i, 1]), schedule[i, 2],
                                           int(schedule[i, 3]))
