"""The environments' step, compiled: one control period of one environment, for many at once.

:class:`~prs3_env.envs.batch.EnvBatch` keeps N environments as rows of arrays; the functions here
advance rows ``lo`` to ``hi - 1`` of them by one control period, holding no GIL, so that threads
step a batch in parallel and the single environment (a batch of one) runs the very same code:

1. a normalised action onto volts at the observation last returned
   (:func:`~prs3_env.action.normalized_volts_into`), the volts through the DAC
   (:func:`~prs3_env.robot.sensors.dac_output_into`) and the action latency's queue;
2. the physics (:func:`~prs3_env.sim.period.advance_period`) and its divergence checks (MuJoCo's
   warnings; non-finite slider positions, speeds, accelerations; the loop-closure gap, speeds
   and accelerations beyond :class:`~prs3_env.envs.options.PhysicsLimits`): the true state
   after a valid period, the last valid one otherwise;
3. the encoders (:func:`~prs3_env.robot.sensors.encoder_counts_into`: counts since homing, as
   positions from the drawing's values at homing), with the sensor noise the caller drew;
4. the observation (:func:`~prs3_env.observation.observe_into`: velocity estimate, forward
   kinematics, fields);
5. the failure checks (end stops, rod angles), the reward and its terms
   (:func:`reward_terms`, the one implementation of
   :class:`~prs3_env.envs.options.RewardOptions`: a healthy reward less bounded tracking and
   effort costs, a constant failure cost), the episode's metrics so far, the episode's end.

:func:`physics_rows` does 1-2, :func:`measure_rows` 3-5 (the caller draws sensor noise between
them, only for the environments whose physics held), :func:`step_rows` both at once. A failure
is a code and its numbers (:data:`FAILURE`, :data:`FAILURE_INDEX`, :data:`FAILURE_VALUE`); the
batch turns them into the message the environments report.

The rows: ``ints`` and ``floats`` (the places named below), the plants' ``addr``, ``drive``,
``pstate`` and ``schedule`` rows (:mod:`prs3_env.sim.period`), the observation builders'
``obs_state`` and reference rows ``ref_scaled``, ``ref_raw`` (:mod:`prs3_env.observation`),
the action queue ``pending`` (N, latency, 3), and the outputs ``true`` (N,
:data:`~prs3_env.sim.period.TRUE_STATE`), ``obs`` (N, size) float32, ``out`` (N,
:data:`OUT`).
"""

from __future__ import annotations

import math

import numpy as np

from prs3_env.action import normalized_volts_into
from prs3_env.observation import REF_Q, VEL, VEL_Q, observe_into
from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics.forward import SOLVED
from prs3_env.robot.sensors import dac_output_into, encoder_counts_into
from prs3_env.sim.period import (
    OK,
    TRUE_PSI,
    TRUE_Q,
    TRUE_QD,
    TRUE_QDD,
    TRUE_STATE,
    advance_period,
    read_true_state,
)

# Places in the reward's constants (RewardOptions.constants fills them): the healthy reward,
# the weights, the failure cost, how many tracking scales, the scales [m].
(HEALTHY_REWARD, TRACKING_WEIGHT, EFFORT_WEIGHT, FAILURE_COST, SCALE_COUNT, SCALES) = range(6)
MAX_SCALES = 4
REWARD_CONSTANTS = SCALES + MAX_SCALES
# Places of the reward's terms (reward_terms fills them, signed: what each adds to the reward).
TERM_HEALTHY, TERM_TRACKING, TERM_EFFORT, TERM_FAILURE = range(4)

# Places in the shared constants (EnvBatch fills them); the reward's from REWARD_AT on.
(ENCODER_RESOLUTION, DAC_LSB, DAC_ZERO_CODE, DAC_RANGE, END_STOP_LOW, END_STOP_HIGH, ROD_MIN,
 ROD_MAX, MAX_GAP, MAX_SPEED, MAX_ACCELERATION, NORMALIZED, REWARD_AT) = range(13)
STEP_CONSTANTS = REWARD_AT + REWARD_CONSTANTS

# Places in an environment's integer row.
K = 0            # control periods done in the episode
ROWS = 1         # reference rows of the episode (its steps + 1)
LATENCY = 2      # action latency [control periods]
HEAD = 3         # the action queue's next place
FAILURE = 4      # why the last step failed (NONE ...), or NONE
FAILURE_INDEX = 5  # which slider or rod (NON_FINITE: slider + 3 x quantity); for KINEMATICS
#                    the forward kinematics' status
ACTIVE = 6       # 1: step this row; 0: leave it alone (an environment being reset)
STEP_INTS = 7

# Places in an environment's float row.
HOMED = 0         # 3: true slider positions at homing [m] (the counters' zero)
ORIGIN = 3        # 3: the drawing's slider positions of the homing pose [m]
LAST_APPLIED = 6  # 3: what the DAC applied last period [V]
NOISE = 9         # 3: this step's encoder noise [m], drawn by the caller
SQUARED_ERROR = 12  # 3: the episode's sums of squared true slider errors q - q_ref [m^2]
SATURATED = 15      # steps of the episode with a DAC-saturated component
STEP_FLOATS = 16

# Places in an environment's output row.
REWARD, GAP, TERMINATED, TRUNCATED = 0, 1, 2, 3
TERMS = 4          # 4: the reward's terms (healthy, tracking, effort, failure: TERM_...)
FAILURE_VALUE = 8  # the failure's number: the quantity beyond its limit, or the residual
Q_MEASURED = 9     # 3: the encoders' positions [m]
COUNTS = 12        # 3: the encoder counts since homing
DESIRED = 15       # 3: the volts asked for [V]
APPLIED = 18       # 3: the volts the DAC applied [V]
ACTION = 21        # 3: the action given (volts, or the normalised action)
OUT = 24

# Failures: the physics' (MuJoCo's warnings, a non-finite slider position, speed or
# acceleration, the loop-closure gap, a speed, an acceleration beyond its limit), then the
# forward kinematics', the end stops', the rod joints', an encoder count beyond 64 bits.
(NONE, DIVERGED, NON_FINITE, GAP_LIMIT, SPEED_LIMIT, ACCELERATION_LIMIT, KINEMATICS, END_STOP,
 ROD_ANGLE, ENCODER) = range(10)
#: The last of the physics' failures: a step with one of these keeps the last valid state.
LAST_PHYSICS = ACCELERATION_LIMIT


@jit
def reward_terms(rc, error, volts, dac_range, failed, terms):  # pragma: no cover
    """The step's reward (:class:`~prs3_env.envs.options.RewardOptions`, constants ``rc`` at
    the places above) for slider errors ``error`` (3,) [m], applied volts ``volts`` (3,) [V]
    with the DAC's range ``dac_range`` [V], and whether the step ended in a failure: its four
    signed terms into ``terms`` (TERM_...), their sum returned (in that order, so that the
    terms add up to it exactly).

    * healthy: ``healthy_reward`` on a step that does not fail, else 0;
    * tracking: ``-tracking_weight * mean over sliders and scales s of x^2 / (1 + x^2)``,
      ``x = error / s``;
    * effort: ``-effort_weight * mean_i (volts_i / dac_range)^2``;
    * failure: ``-failure_cost`` on a failing step, else 0.
    """
    count = int(rc[SCALE_COUNT])
    kernel_sum = 0.0
    for j in range(3):
        for m in range(count):
            x = error[j] / rc[SCALES + m]
            x = x * x
            kernel_sum += x / (1.0 + x)
    square_sum = 0.0
    for j in range(3):
        u = volts[j] / dac_range
        square_sum += u * u
    terms[TERM_HEALTHY] = 0.0 if failed else rc[HEALTHY_REWARD]
    terms[TERM_TRACKING] = -(rc[TRACKING_WEIGHT] * kernel_sum / (3.0 * count))
    terms[TERM_EFFORT] = -(rc[EFFORT_WEIGHT] * square_sum / 3.0)
    terms[TERM_FAILURE] = -rc[FAILURE_COST] if failed else 0.0
    return ((terms[TERM_HEALTHY] + terms[TERM_TRACKING]) + terms[TERM_EFFORT]
            + terms[TERM_FAILURE])



@jit
def physics_rows(lo, hi, consts, ints, floats, addr, drive, pstate, schedule, pending, true,
                 obs, out, amap, geometry, leg_cs, tvec, legs, rod_h, bodies, platform_h,
                 platform_i):  # pragma: no cover
    """Steps 1-2 for rows lo to hi - 1: ``out[i, ACTION:]`` holds the action (``amap`` and
    the dynamic model's constants: those of :class:`~prs3_env.action.NormalizedAction`)."""
    applied = np.empty(3)
    for i in range(lo, hi):
        if ints[i, ACTIVE]:
            if consts[NORMALIZED] != 0.0:
                normalized_volts_into(amap, geometry, leg_cs, tvec, legs, rod_h, bodies,
                                      platform_h, platform_i, out[i, ACTION:ACTION + 3], obs[i],
                                      out[i, DESIRED:DESIRED + 3])
            else:
                for j in range(3):
                    out[i, DESIRED + j] = out[i, ACTION + j]
            _physics(i, consts, ints, floats, addr, drive, pstate, schedule, pending, true, out,
                     applied)


@jit
def measure_rows(lo, hi, consts, ints, floats, obs_const, obs_state, ref_scaled, ref_raw, true,
                 obs, out):  # pragma: no cover
    """Steps 3-5 for rows lo to hi - 1, after :func:`physics_rows`."""
    for i in range(lo, hi):
        if ints[i, ACTIVE]:
            _measure(i, consts, ints, floats, obs_const, obs_state, ref_scaled, ref_raw, true,
                     obs, out)


@jit
def step_rows(lo, hi, consts, ints, floats, addr, drive, pstate, schedule, pending, obs_const,
              obs_state, ref_scaled, ref_raw, true, obs, out, amap, geometry, leg_cs, tvec,
              legs, rod_h, bodies, platform_h, platform_i):  # pragma: no cover
    """Steps 1-5 for rows lo to hi - 1 (no sensor noise, or noise drawn in advance)."""
    for i in range(lo, hi):
        if ints[i, ACTIVE]:
            physics_rows(i, i + 1, consts, ints, floats, addr, drive, pstate, schedule, pending,
                         true, obs, out, amap, geometry, leg_cs, tvec, legs, rod_h, bodies,
                         platform_h, platform_i)
            _measure(i, consts, ints, floats, obs_const, obs_state, ref_scaled, ref_raw, true,
                     obs, out)


@jit
def _physics(i, consts, ints, floats, addr, drive, pstate, schedule, pending, true, out,
             applied):  # pragma: no cover
    row = out[i]
    dac_output_into(consts[DAC_LSB], consts[DAC_ZERO_CODE], row[DESIRED:DESIRED + 3], applied)
    latency = ints[i, LATENCY]
    if latency > 0:  # a queue of `latency` periods: apply the oldest, keep the newest
        slot = ints[i, HEAD] % latency
        for j in range(3):
            oldest = pending[i, slot, j]
            pending[i, slot, j] = applied[j]
            applied[j] = oldest
        ints[i, HEAD] += 1
    for j in range(3):
        row[APPLIED + j] = applied[j]
    gap, status = advance_period(addr[i], drive[i], pstate[i], applied,
                                 floats[i, LAST_APPLIED:LAST_APPLIED + 3], schedule[i, 0],
                                 int(schedule[i, 1]), schedule[i, 2], int(schedule[i, 3]))
    ints[i, K] += 1
    for j in range(3):
        floats[i, LAST_APPLIED + j] = applied[j]
    if status != OK:
        ints[i, FAILURE] = DIVERGED
        row[GAP] = math.nan
        return
    row[GAP] = gap
    now = np.empty(TRUE_STATE)
    read_true_state(addr[i], now)
    failure = _divergence(consts, ints, i, row, now, gap)
    ints[i, FAILURE] = failure
    if failure == NONE:  # a valid period: the true state moves on
        for j in range(TRUE_STATE):
            true[i, j] = now[j]


@jit
def _divergence(consts, ints, i, row, now, gap):  # pragma: no cover
    """Why the state after a period is not to be trusted (NON_FINITE ... ACCELERATION_LIMIT),
    in the order of the checks, or NONE; the slider and the value into the rows."""
    for quantity, place in enumerate((TRUE_Q, TRUE_QD, TRUE_QDD)):
        for j in range(3):
            if not math.isfinite(now[place + j]):
                ints[i, FAILURE_INDEX] = j + 3 * quantity
                row[FAILURE_VALUE] = now[place + j]
                return NON_FINITE
    if gap > consts[MAX_GAP]:
        row[FAILURE_VALUE] = gap
        return GAP_LIMIT
    for code, place, limit in ((SPEED_LIMIT, TRUE_QD, consts[MAX_SPEED]),
                               (ACCELERATION_LIMIT, TRUE_QDD, consts[MAX_ACCELERATION])):
        worst = 0
        for j in range(1, 3):  # the first of the largest magnitudes, as numpy's argmax
            if abs(now[place + j]) > abs(now[place + worst]):
                worst = j
        if abs(now[place + worst]) > limit:
            ints[i, FAILURE_INDEX] = worst
            row[FAILURE_VALUE] = now[place + worst]
            return code
    return NONE


@jit
def _measure(i, consts, ints, floats, obs_const, obs_state, ref_scaled, ref_raw, true, obs,
             out):  # pragma: no cover
    row = out[i]
    k = ints[i, K]
    failure = ints[i, FAILURE]
    q_meas = row[Q_MEASURED:Q_MEASURED + 3]
    # the episode's metrics so far: the true sliders against the reference (info's q, q_ref),
    # and whether the DAC saturated a component (as experiments/harness.py counts it)
    saturated = False
    for j in range(3):
        e = true[i, TRUE_Q + j] - ref_raw[i, k, REF_Q + j]
        floats[i, SQUARED_ERROR + j] += e * e
        if abs(row[APPLIED + j]) >= consts[DAC_RANGE] - consts[DAC_LSB]:
            saturated = True
    if saturated:
        floats[i, SATURATED] += 1.0
    if failure != NONE:  # diverged: the encoders' last positions stand
        for j in range(3):
            q_meas[j] = obs_state[i, VEL + VEL_Q + j]
    else:
        q = np.empty(3)
        for j in range(3):
            q[j] = true[i, TRUE_Q + j] + floats[i, NOISE + j]
        bad = encoder_counts_into(consts[ENCODER_RESOLUTION], q, floats[i, HOMED:HOMED + 3],
                                  floats[i, ORIGIN:ORIGIN + 3], row[COUNTS:COUNTS + 3], q_meas)
        if bad >= 0:
            ints[i, FAILURE] = ENCODER
            ints[i, FAILURE_INDEX] = bad
            return
    status, residual = observe_into(obs_const, obs_state[i], ref_scaled[i], ref_raw[i], k,
                                    q_meas, row[APPLIED:APPLIED + 3], False, obs[i])
    if status != SOLVED and failure == NONE:
        failure = KINEMATICS
        ints[i, FAILURE_INDEX] = status
        row[FAILURE_VALUE] = residual
    if failure == NONE:
        for j in range(3):
            q = true[i, TRUE_Q + j]
            if not consts[END_STOP_LOW] < q < consts[END_STOP_HIGH]:
                failure = END_STOP
                ints[i, FAILURE_INDEX] = j
                row[FAILURE_VALUE] = q
                break
    if failure == NONE:
        for j in range(3):
            psi = true[i, TRUE_PSI + j]
            if not consts[ROD_MIN] < psi < consts[ROD_MAX]:
                failure = ROD_ANGLE
                ints[i, FAILURE_INDEX] = j
                row[FAILURE_VALUE] = psi
                break
    ints[i, FAILURE] = failure
    # the reward (RewardOptions): healthy reward, tracking and effort costs, failure cost
    error = np.empty(3)
    for j in range(3):
        error[j] = q_meas[j] - ref_raw[i, k, REF_Q + j]
    row[REWARD] = reward_terms(consts[REWARD_AT:REWARD_AT + REWARD_CONSTANTS], error,
                               row[APPLIED:APPLIED + 3], consts[DAC_RANGE], failure != NONE,
                               row[TERMS:TERMS + 4])
    episode = ints[i, ROWS] - 1
    row[TERMINATED] = 1.0 if failure != NONE else 0.0
    row[TRUNCATED] = 1.0 if failure == NONE and k >= episode else 0.0
