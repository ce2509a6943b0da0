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

* its **addresses** (:func:`plant_addresses`, int64, the places of :data:`ADDRESS_ROW`): the
  C model and data and the buffers read or written;
* its drives' **constants** (:meth:`prs3_env.sim.drive.DriveConstants.packed`);
* its running **state** (float64, :data:`PLANT_ROW`): the drives' state (spent I^2 t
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

#: A plant's address row (:func:`plant_addresses`): where its C model and data and the buffers
#: the period reads and writes are.
ADDRESS_ROW = Row(
    "a plant's addresses",
    Place("model", doc="the mjModel"), Place("data", doc="the mjData"),
    Place("timestep", doc="the model's timestep [s]"),
    Place("qpos", doc="joint positions"), Place("qvel", doc="joint velocities"),
    Place("qacc", doc="joint accelerations"), Place("ctrl", doc="the actuators' controls"),
    Place("frictionloss", doc="the joints' dry-friction levels"),
    Place("rod_ends", doc="the rods' end sites' positions"),
    Place("spheres", doc="the spherical joints' sites' positions"),
    Place("warnings", doc="MuJoCo's warning counters"),
    Place("warning_stride", doc="the warning records' stride [int32]"),
    Place("n_warnings", doc="how many warning records"),
    Place("platform_xpos", doc="the platform's position"),
    Place("platform_xmat", doc="the platform's orientation"),
    Place("actuator_force", doc="the actuators' forces (the amplifiers' currents)"),
)
ADDR = ADDRESS_ROW.at
ADDRESSES = ADDRESS_ROW.size

#: A plant's running state.
PLANT_ROW = Row(
    "a plant's running state",
    Place("drive", DRIVE_STATE, doc="the drives' state (prs3_env.sim.drive.DRIVE_STATE_ROW)"),
    Place("accel", 3, "m/s^2", "the sliders' mean acceleration over the last step"),
    Place("charge", 3, "A s", "the amplifiers' charge over the current period"),
    Place("charge_time", 1, "s", "the time that charge covers"),
)
PLANT = PLANT_ROW.at
PLANT_STATE = PLANT_ROW.size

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
    out[ADDR.model], out[ADDR.data] = model._address, data._address
    out[ADDR.timestep] = timestep_address(model)
    out[ADDR.qpos], out[ADDR.qvel], out[ADDR.qacc] = (array_address(a) for a in (
        data.qpos, data.qvel, data.qacc))
    out[ADDR.ctrl] = array_address(data.ctrl)
    out[ADDR.frictionloss] = array_address(model.dof_frictionloss)
    out[ADDR.rod_ends] = array_address(data.site_xpos[rod_end_site])
    out[ADDR.spheres] = array_address(data.site_xpos[sphere_site])
    out[ADDR.warnings] = array_address(warnings)
    out[ADDR.warning_stride] = warnings.strides[0] // 4
    out[ADDR.n_warnings] = len(warnings)
    out[ADDR.platform_xpos] = array_address(data.xpos[platform_body])
    out[ADDR.platform_xmat] = array_address(data.xmat[platform_body])
    out[ADDR.actuator_force] = array_address(data.actuator_force)
    return out


@jit
def advance_part(addr, drive, state, volts, duration, n):  # pragma: no cover
    """Hold ``volts`` [V] for ``duration`` seconds in ``n`` equal physics steps (n >= 1).

    Adds the part's charge to the period's (the state's ``charge`` and ``charge_time``).
    Returns the worst squared loop-closure gap over the part [m^2] and :data:`OK` or
    :data:`DIVERGED` (MuJoCo counted a warning since its last reset).
    """
    model, data = addr[ADDR.model], addr[ADDR.data]
    qvel = nb.carray(f64_at(addr[ADDR.qvel]), 6)
    ctrl = nb.carray(f64_at(addr[ADDR.ctrl]), 3)
    friction = nb.carray(f64_at(addr[ADDR.frictionloss]), 6)
    timestep = nb.carray(f64_at(addr[ADDR.timestep]), 1)
    ends = nb.carray(f64_at(addr[ADDR.rod_ends]), 9)
    spheres = nb.carray(f64_at(addr[ADDR.spheres]), 9)
    drive_state = state[PLANT.drive:PLANT.drive + DRIVE_STATE]
    accel = state[PLANT.accel:PLANT.accel + 3]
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
    state[PLANT.charge] = state[PLANT.charge] + c0
    state[PLANT.charge + 1] = state[PLANT.charge + 1] + c1
    state[PLANT.charge + 2] = state[PLANT.charge + 2] + c2
    state[PLANT.charge_time] += duration
    warnings = nb.carray(i32_at(addr[ADDR.warnings]),
                         addr[ADDR.n_warnings] * addr[ADDR.warning_stride])
    for w in range(addr[ADDR.n_warnings]):
        if warnings[w * addr[ADDR.warning_stride]] != 0:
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
        state[PLANT.charge + i] = 0.0
    state[PLANT.charge_time] = 0.0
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
    qpos = nb.carray(f64_at(addr[ADDR.qpos]), 6)
    qvel = nb.carray(f64_at(addr[ADDR.qvel]), 6)
    qacc = nb.carray(f64_at(addr[ADDR.qacc]), 6)
    xpos = nb.carray(f64_at(addr[ADDR.platform_xpos]), 3)
    r = nb.carray(f64_at(addr[ADDR.platform_xmat]), 9)
    force = nb.carray(f64_at(addr[ADDR.actuator_force]), 3)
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
