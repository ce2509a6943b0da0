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
is a code and its numbers (the integer row's ``failure`` and ``failure_index``, the output
row's ``failure_value``); the batch turns them into the message the environments report.

The rows, each declared once as a :class:`~prs3_env.robot.rows.Row` of named places (the
kernels index with its offsets, ``ints[i, INT.k]``): :data:`CONSTS_ROW` (shared), and per
environment :data:`INTS_ROW`, :data:`FLOATS_ROW` and :data:`OUT_ROW` (what a step reports; its
places with an ``info`` key are what ``info`` reports), the plants' ``addr``, ``drive``,
``pstate`` and ``schedule`` rows (:mod:`prs3_env.sim.period`), the observation builders'
``obs_state`` and reference rows ``ref_scaled``, ``ref_raw`` (:mod:`prs3_env.observation`), the
action queue ``pending`` (N, latency, 3), and the outputs ``true`` (N,
:data:`~prs3_env.sim.period.TRUE_ROW`) and ``obs`` (N, size) float32.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from prs3_env.action import normalized_volts_into
from prs3_env.observation import REF, STATE, VELOCITY, observe_into
from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics.forward import SOLVED
from prs3_env.robot.rows import Place, Row
from prs3_env.robot.sensors import dac_output_into, encoder_counts_into
from prs3_env.sim.period import OK, TRUE, TRUE_STATE, advance_period, read_true_state

#: The reward's constants (:meth:`~prs3_env.envs.options.RewardOptions.constants` fills them).
MAX_SCALES = 4
REWARD_ROW = Row(
    "the reward's constants",
    Place("healthy_reward", doc="earned by a step that does not fail"),
    Place("tracking_weight", doc="the tracking cost's weight"),
    Place("effort_weight", doc="the effort cost's weight"),
    Place("failure_cost", doc="paid once by a failing step"),
    Place("scale_count", doc="how many tracking scales are used"),
    Place("scales", MAX_SCALES, "m", "the tracking kernel's scales"),
)
REWARD_CONST = REWARD_ROW.at
REWARD_CONSTANTS = REWARD_ROW.size
#: The reward's terms (:func:`reward_terms` fills them, signed: what each adds to the reward).
TERMS_ROW = Row("the reward's terms", Place("healthy"), Place("tracking"), Place("effort"),
                Place("failure"))
TERM = TERMS_ROW.at
TERMS = TERMS_ROW.size

#: The constants the environments of a batch share (:class:`~prs3_env.envs.batch.EnvBatch`
#: fills them).
CONSTS_ROW = Row(
    "the step's shared constants",
    Place("encoder_resolution", unit="m/count", doc="slider travel per encoder count"),
    Place("dac_lsb", unit="V", doc="the DAC's step"),
    Place("dac_zero_code", doc="the DAC's code of 0 V"),
    Place("dac_range", unit="V", doc="the DAC's bipolar range"),
    Place("end_stop_low", unit="m", doc="a slider below this has hit its lower end stop"),
    Place("end_stop_high", unit="m", doc="a slider above this has hit its upper end stop"),
    Place("rod_min", unit="rad", doc="the rods' lowest elevation"),
    Place("rod_max", unit="rad", doc="the rods' highest elevation"),
    Place("max_gap", unit="m", doc="the largest loop-closure gap a valid period has"),
    Place("max_speed", unit="m/s", doc="the largest slider speed a valid period has"),
    Place("max_acceleration", unit="m/s^2", doc="the largest slider acceleration"),
    Place("normalized", doc="1: the actions are normalised (prs3_env.action), 0: volts"),
    Place("reward", REWARD_CONSTANTS, doc="the reward's constants (REWARD_ROW)"),
)
CONST = CONSTS_ROW.at

#: An environment's integer row.
INTS_ROW = Row(
    "an environment's integer row",
    Place("k", doc="control periods done in the episode"),
    Place("rows", doc="reference rows of the episode (its steps + 1)"),
    Place("latency", doc="action latency [control periods]"),
    Place("head", doc="the action queue's next place"),
    Place("failure", doc="why the last step failed (NONE ...), or NONE"),
    Place("failure_index", doc="which slider or rod (NON_FINITE: slider + 3 x quantity); for "
                               "KINEMATICS the forward kinematics' status"),
    Place("active", doc="1: step this row; 0: leave it alone (an environment being reset)"),
)
INT = INTS_ROW.at

#: An environment's float row.
FLOATS_ROW = Row(
    "an environment's float row",
    Place("homed", 3, "m", "true slider positions at homing (the counters' zero)"),
    Place("origin", 3, "m", "the drawing's slider positions of the homing pose"),
    Place("last_applied", 3, "V", "what the DAC applied last period"),
    Place("noise", 3, "m", "this step's encoder noise, drawn by the caller"),
    Place("squared_error", 3, "m^2", "the episode's sums of squared true slider errors "
                                     "q - q_ref"),
    Place("saturated", doc="steps of the episode with a DAC-saturated component"),
)
FLOAT = FLOATS_ROW.at

#: An environment's output row: what a step reports.
OUT_ROW = Row(
    "an environment's output row",
    Place("reward", doc="the step's reward"),
    Place("gap", unit="m", doc="the worst loop-closure gap of the period",
          info="constraint_violation"),
    Place("terminated", doc="1: the step failed"),
    Place("truncated", doc="1: the episode's reference ended"),
    Place("terms", TERMS_ROW.size, doc="the reward's terms (TERMS_ROW)",
          info=tuple(f"reward_{p.name}" for p in TERMS_ROW.places)),
    Place("failure_value", doc="the failure's number: the quantity beyond its limit, or the "
                               "residual"),
    Place("q_measured", 3, "m", "the encoders' positions", info="q_measured"),
    Place("counts", 3, doc="the encoder counts since homing", info="encoder_counts",
          integer=True),
    Place("desired", 3, "V", "the volts asked for", info="voltage_desired"),
    Place("applied", 3, "V", "the volts the DAC applied", info="voltage_applied"),
    Place("action", 3, doc="the action given (volts, or the normalised action)"),
)
OUTPUT = OUT_ROW.at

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
    count = int(rc[REWARD_CONST.scale_count])
    kernel_sum = 0.0
    for j in range(3):
        for m in range(count):
            x = error[j] / rc[REWARD_CONST.scales + m]
            x = x * x
            kernel_sum += x / (1.0 + x)
    square_sum = 0.0
    for j in range(3):
        u = volts[j] / dac_range
        square_sum += u * u
    terms[TERM.healthy] = 0.0 if failed else rc[REWARD_CONST.healthy_reward]
    terms[TERM.tracking] = -(rc[REWARD_CONST.tracking_weight] * kernel_sum / (3.0 * count))
    terms[TERM.effort] = -(rc[REWARD_CONST.effort_weight] * square_sum / 3.0)
    terms[TERM.failure] = -rc[REWARD_CONST.failure_cost] if failed else 0.0
    return ((terms[TERM.healthy] + terms[TERM.tracking]) + terms[TERM.effort]
            + terms[TERM.failure])



#: The arrays of a batch the step reads and writes (:meth:`~prs3_env.envs.batch.EnvBatch.arrays`):
#: the shared constants, the environments' rows, the plants' rows, the action queue, the
#: observation builders' constants, state and reference rows, and the outputs.
StepArrays = namedtuple("StepArrays", (
    "consts", "ints", "floats", "addr", "drive", "pstate", "schedule", "pending", "obs_const",
    "obs_state", "ref_scaled", "ref_raw", "true", "obs", "out"))
#: The normalised action's map (:class:`~prs3_env.action.NormalizedAction`): its constants and
#: the dynamic model's (a :class:`~prs3_env.robot.dynamics.kernel.KernelConstants`).
ActionMap = namedtuple("ActionMap", ("constants", "dynamics"))


@jit
def physics_rows(lo, hi, a, action_map):  # pragma: no cover
    """Steps 1-2 for rows lo to hi - 1 of the arrays ``a`` (:data:`StepArrays`): each row's
    ``action`` output holds its action (``action_map``: :data:`ActionMap`)."""
    applied = np.empty(3)
    out, d = a.out, action_map.dynamics
    for i in range(lo, hi):
        if a.ints[i, INT.active]:
            if a.consts[CONST.normalized] != 0.0:
                normalized_volts_into(action_map.constants, d.geometry, d.leg_cs, d.tvec, d.legs,
                                      d.rod_h, d.bodies, d.platform_h, d.platform_i,
                                      out[i, OUTPUT.action:OUTPUT.action + 3], a.obs[i],
                                      out[i, OUTPUT.desired:OUTPUT.desired + 3])
            else:
                for j in range(3):
                    out[i, OUTPUT.desired + j] = out[i, OUTPUT.action + j]
            _physics(i, a.consts, a.ints, a.floats, a.addr, a.drive, a.pstate, a.schedule,
                     a.pending, a.true, out, applied)


@jit
def measure_rows(lo, hi, a):  # pragma: no cover
    """Steps 3-5 for rows lo to hi - 1 of the arrays ``a``, after :func:`physics_rows`."""
    for i in range(lo, hi):
        if a.ints[i, INT.active]:
            _measure(i, a.consts, a.ints, a.floats, a.obs_const, a.obs_state, a.ref_scaled,
                     a.ref_raw, a.true, a.obs, a.out)


@jit
def step_rows(lo, hi, a, action_map):  # pragma: no cover
    """Steps 1-5 for rows lo to hi - 1 of the arrays ``a`` (no sensor noise, or noise drawn in
    advance)."""
    for i in range(lo, hi):
        if a.ints[i, INT.active]:
            physics_rows(i, i + 1, a, action_map)
            _measure(i, a.consts, a.ints, a.floats, a.obs_const, a.obs_state, a.ref_scaled,
                     a.ref_raw, a.true, a.obs, a.out)


@jit
def _physics(i, consts, ints, floats, addr, drive, pstate, schedule, pending, true, out,
             applied):  # pragma: no cover
    row = out[i]
    dac_output_into(consts[CONST.dac_lsb], consts[CONST.dac_zero_code],
                    row[OUTPUT.desired:OUTPUT.desired + 3], applied)
    latency = ints[i, INT.latency]
    if latency > 0:  # a queue of `latency` periods: apply the oldest, keep the newest
        slot = ints[i, INT.head] % latency
        for j in range(3):
            oldest = pending[i, slot, j]
            pending[i, slot, j] = applied[j]
            applied[j] = oldest
        ints[i, INT.head] += 1
    for j in range(3):
        row[OUTPUT.applied + j] = applied[j]
    gap, status = advance_period(addr[i], drive[i], pstate[i], applied,
                                 floats[i, FLOAT.last_applied:FLOAT.last_applied + 3],
                                 schedule[i, 0],
                                 int(schedule[i, 1]), schedule[i, 2], int(schedule[i, 3]))
    ints[i, INT.k] += 1
    for j in range(3):
        floats[i, FLOAT.last_applied + j] = applied[j]
    if status != OK:
        ints[i, INT.failure] = DIVERGED
        row[OUTPUT.gap] = math.nan
        return
    row[OUTPUT.gap] = gap
    now = np.empty(TRUE_STATE)
    read_true_state(addr[i], now)
    failure = _divergence(consts, ints, i, row, now, gap)
    ints[i, INT.failure] = failure
    if failure == NONE:  # a valid period: the true state moves on
        for j in range(TRUE_STATE):
            true[i, j] = now[j]


@jit
def _divergence(consts, ints, i, row, now, gap):  # pragma: no cover
    """Why the state after a period is not to be trusted (NON_FINITE ... ACCELERATION_LIMIT),
    in the order of the checks, or NONE; the slider and the value into the rows."""
    for quantity, place in enumerate((TRUE.q, TRUE.qd, TRUE.qdd)):
        for j in range(3):
            if not math.isfinite(now[place + j]):
                ints[i, INT.failure_index] = j + 3 * quantity
                row[OUTPUT.failure_value] = now[place + j]
                return NON_FINITE
    if gap > consts[CONST.max_gap]:
        row[OUTPUT.failure_value] = gap
        return GAP_LIMIT
    for code, place, limit in ((SPEED_LIMIT, TRUE.qd, consts[CONST.max_speed]),
                               (ACCELERATION_LIMIT, TRUE.qdd, consts[CONST.max_acceleration])):
        worst = 0
        for j in range(1, 3):  # the first of the largest magnitudes, as numpy's argmax
            if abs(now[place + j]) > abs(now[place + worst]):
                worst = j
        if abs(now[place + worst]) > limit:
            ints[i, INT.failure_index] = worst
            row[OUTPUT.failure_value] = now[place + worst]
            return code
    return NONE


@jit
def _measure(i, consts, ints, floats, obs_const, obs_state, ref_scaled, ref_raw, true, obs,
             out):  # pragma: no cover
    row = out[i]
    k = ints[i, INT.k]
    failure = ints[i, INT.failure]
    q_meas = row[OUTPUT.q_measured:OUTPUT.q_measured + 3]
    # the episode's metrics so far: the true sliders against the reference (info's q, q_ref),
    # and whether the DAC saturated a component (as experiments/harness.py counts it)
    saturated = False
    for j in range(3):
        e = true[i, TRUE.q + j] - ref_raw[i, k, REF.q + j]
        floats[i, FLOAT.squared_error + j] += e * e
        if abs(row[OUTPUT.applied + j]) >= consts[CONST.dac_range] - consts[CONST.dac_lsb]:
            saturated = True
    if saturated:
        floats[i, FLOAT.saturated] += 1.0
    if failure != NONE:  # diverged: the encoders' last positions stand
        for j in range(3):
            q_meas[j] = obs_state[i, STATE.velocity + VELOCITY.q + j]
    else:
        q = np.empty(3)
        for j in range(3):
            q[j] = true[i, TRUE.q + j] + floats[i, FLOAT.noise + j]
        bad = encoder_counts_into(consts[CONST.encoder_resolution], q,
                                  floats[i, FLOAT.homed:FLOAT.homed + 3],
                                  floats[i, FLOAT.origin:FLOAT.origin + 3],
                                  row[OUTPUT.counts:OUTPUT.counts + 3], q_meas)
        if bad >= 0:
            ints[i, INT.failure] = ENCODER
            ints[i, INT.failure_index] = bad
            return
    status, residual = observe_into(obs_const, obs_state[i], ref_scaled[i], ref_raw[i], k,
                                    q_meas, row[OUTPUT.applied:OUTPUT.applied + 3], False, obs[i])
    if status != SOLVED and failure == NONE:
        failure = KINEMATICS
        ints[i, INT.failure_index] = status
        row[OUTPUT.failure_value] = residual
    if failure == NONE:
        for j in range(3):
            q = true[i, TRUE.q + j]
            if not consts[CONST.end_stop_low] < q < consts[CONST.end_stop_high]:
                failure = END_STOP
                ints[i, INT.failure_index] = j
                row[OUTPUT.failure_value] = q
                break
    if failure == NONE:
        for j in range(3):
            psi = true[i, TRUE.psi + j]
            if not consts[CONST.rod_min] < psi < consts[CONST.rod_max]:
                failure = ROD_ANGLE
                ints[i, INT.failure_index] = j
                row[OUTPUT.failure_value] = psi
                break
    ints[i, INT.failure] = failure
    # the reward (RewardOptions): healthy reward, tracking and effort costs, failure cost
    error = np.empty(3)
    for j in range(3):
        error[j] = q_meas[j] - ref_raw[i, k, REF.q + j]
    row[OUTPUT.reward] = reward_terms(consts[CONST.reward:CONST.reward + REWARD_CONSTANTS],
                                      error, row[OUTPUT.applied:OUTPUT.applied + 3],
                                      consts[CONST.dac_range], failure != NONE,
                                      row[OUTPUT.terms:OUTPUT.terms + TERMS])
    episode = ints[i, INT.rows] - 1
    row[OUTPUT.terminated] = 1.0 if failure != NONE else 0.0
    row[OUTPUT.truncated] = 1.0 if failure == NONE and k >= episode else 0.0
