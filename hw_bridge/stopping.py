"""The two ways the bridge ends a run: both land the platform on its lower stops, then 0 V.

* :class:`ControlledStop`, for every stop whose sensors can be trusted (run completed, a
  signal, a policy that raises, returns NaN, overruns or hangs, a soft limit, late cycles):
  closed loop on the encoders through the observer and the servo of :mod:`hw_bridge.motion`.
  ``brake``: each slider's reference decelerates from the measured velocity to rest at the
  deceleration the brake clamp gives (from 0.15 m/s: within one period); ``hold``: against
  gravity; ``lower``: a synchronised descent at ``lower_speed`` (10 mm/s) to ``overtravel``
  below the lower stops; ``settle``: until every slider rests (a slider not yet resting, e.g.
  on an as-built robot whose stops sit lower, creeps on down to ``max_overtravel``);
  ``release``: the command ramps to 0 V on the resting platform. If the tracking error grows
  beyond ``max_error`` the sensors or the drive cannot be trusted: it hands over to
* :class:`SensingStop`, for faults of sensing (encoder jump, stuck or inverted encoder, an
  encoder below its stop, torn read, failed forward kinematics): open loop from the last good
  state, because the encoders cannot be trusted. ``brake``: the model's force to cancel the
  velocity the model predicts at the first write (from the last good state, or, when the
  encoder's own estimate is suspect, from the commands), within the motion clamp; ``hold``:
  gravity at the last good pose; ``step``: short pushes down, each caught to rest by the
  slider's own friction, planned across the friction's tolerance (``friction_tolerance``: slow
  on the least friction, long enough on the most) with the gravity hold following the
  sliders down (the trusted encoders' positions, the planned ones of the others); ``release``:
  the hold ramps to 0 V. Its speed depends on how well the robot file knows the friction
  (docs/hardware.md).

The bridge writes the DAC a computation after it samples the encoders (``delay``, from the
backend): each motion computes its command for the state the model predicts at the write, under
the command still on the DAC (:mod:`hw_bridge.prediction`).

Both count their time in control periods. SI units: m, m/s, V, N, s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.motion import MotionConfig, ServoMotion, brake_deceleration
from hw_bridge.servo import JointMove
from prs3_env.robot import kinematics
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.dynamics.slider import step_response
from prs3_env.robot.params import RobotParams

#: kinds of stop
CONTROLLED = "controlled"
SENSING = "sensing"


class ControlledStop(ServoMotion):
    """Brake, hold, lower onto the stops, settle, release: closed loop on the encoders."""

    kind = CONTROLLED

    def __init__(self, model: DynamicModel, config: MotionConfig, q: ArrayLike, qd: ArrayLike,
                 volts: ArrayLike, reason: str = "") -> None:
        super().__init__(model, config, q, qd, volts)
        self.reason = reason
        self.decel = brake_deceleration(model, config, self.q_hat)
        self.q_ref = self.q_hat.copy()
        self.qd_ref = self.qd_hat.copy()
        self.rest_target = np.full(3, self.params.slider_min - config.overtravel)
        self.floor = self.params.slider_min - config.max_overtravel
        self.move: JointMove | None = None
        self.resting_for = np.zeros(3)
        self.rest_detected = False
        self.release_from = np.zeros(3)
        self._q_last: NDArray | None = None
        self._enter("brake")

    def _advance(self, q: NDArray) -> NDArray:
        cfg, dt = self.config, self.dt
        if self.phase == "brake":
            if self.periods == 0:
                # the brake starts where its first command reaches the DAC: the state the
                # observer predicts for the write, under the command still on the DAC
                self.q_ref, self.qd_ref = self.q_write.copy(), self.qd_write.copy()
            dv = np.clip(-self.qd_ref, -self.decel * dt, self.decel * dt)
            qdd = dv / dt
            volts = self._servo_volts(self.q_ref, self.qd_ref, qdd, cfg.brake_volts)
            self._check_error(self.q_ref)
            self.q_ref = self.q_ref + self.qd_ref * dt + 0.5 * qdd * dt * dt
            self.qd_ref = self.qd_ref + dv
            if np.all(self.qd_ref == 0.0):
                self._enter("hold")
            return volts
        if self.phase == "hold":
            volts = self._servo_volts(self.q_ref, np.zeros(3), np.zeros(3), cfg.motion_volts)
            self._check_error(self.q_ref)
            if self.phase_time + 1e-9 >= cfg.hold_time:
                self.move = JointMove(self.q_ref, self.rest_target, cfg.lower_speed, cfg.accel)
                self._enter("lower")
            return volts
        if self.phase == "lower":
            assert self.move is not None
            q_ref, qd_ref, qdd_ref = self.move.sample(self.write_time)
            volts = self._servo_volts(q_ref, qd_ref, qdd_ref, cfg.motion_volts)
            self._check_error(q_ref)
            self.q_ref = q_ref
            if self.phase_time + dt >= self.move.duration:
                self.q_ref = self.move.end.copy()
                self._enter("settle")
            return volts
        if self.phase == "settle":
            return self._settle(q)
        # release: the platform rests on its stops; the command ramps to 0 V
        left = max(1.0 - (self.phase_time + dt) / cfg.release_time, 0.0)
        if left == 0.0:
            self.done = True
            self._enter("done")
        return self.release_from * left

    def _settle(self, q: NDArray) -> NDArray:
        cfg, dt = self.config, self.dt
        volts = self._servo_volts(self.q_ref, np.zeros(3), np.zeros(3), cfg.motion_volts)
        # the encoders themselves say whether a slider moves (the observer does not know the
        # stops' reaction force and overrates the speed of a slider pressed onto one)
        previous = self._q_last if self._q_last is not None else q
        self._q_last = q.copy()
        slow = np.abs(q - previous) / dt < cfg.rest_speed
        pressed = (q - self.q_ref > 0.5 * cfg.overtravel) | (
            q < self.params.slider_min + 0.5 * cfg.overtravel)
        resting = slow & pressed
        self.resting_for = np.where(resting, self.resting_for + dt, 0.0)
        # a slider that neither rests nor presses creeps on down (its stop sits lower)
        creep = ~pressed & (self.q_ref > self.floor)
        self.q_ref = np.where(creep, np.maximum(self.q_ref - cfg.lower_speed * dt, self.floor),
                              self.q_ref)
        timeout = (cfg.max_overtravel / cfg.lower_speed + 2.0 * cfg.rest_time + 1.0)
        if np.all(self.resting_for + 1e-9 >= cfg.rest_time) or self.phase_time >= timeout:
            self.rest_detected = bool(np.all(self.resting_for + 1e-9 >= cfg.rest_time))
            self.release_from = volts.copy()
            self._enter("release")
        return volts


class SensingStop(ServoMotion):
    """Open loop from the last good state: brake, hold, step down, release.

    No encoder closes a loop, not even a trusted one: with one slider open loop and the
    others closed loop, a slider held by its friction falls behind, the platform tilts, the
    load moves off it and it falls further behind (seen on the emulated robot). The trusted
    encoders only tell the gravity hold where their sliders are (below).

    Why steps and not a ramp: on a back-drivable screw an open-loop command sets a slider's
    *force*, not its speed. A slider the static friction ``F_s`` holds starts to slide when
    the command drops ``F_s`` below its gravity force; the friction then falls to the Coulomb
    level ``F_c`` and the slider accelerates until the viscous friction takes up ``F_s - F_c``
    (0.06 m/s on the bundled robot file), faster as the ramp goes on; a model that misjudges
    a slider's friction or load by a few newtons sends it down at several centimetres per
    second or leaves it stuck while the others go down, tilting the platform and unloading it
    further. So the descent is a train of short steps whose speed dry friction itself bounds:

    * ``push``: ``n_push`` periods at the hold minus the largest force whose speed stays under
      ``pulse_speed`` on the least friction of the tolerance (Stribeck curve, viscous
      friction, the screw's loss), and at least ``breakaway_margin`` times the robot file's
      breakaway friction (every slider the breakaway holds starts to slide);
    * ``catch``: ``n_catch`` periods at the hold plus ``catch_share`` times the breakaway
      friction (below the breakaway: it cannot lift a slider at rest): as many periods as
      that friction model takes to stop the slider, and one more (the write comes a
      computation into the period); then the next push.

    All three sliders step together. Each step ends at rest whatever the step before did, so
    errors of the model do not add up into speed: they only change how far a step goes.
    :func:`plan_steps` plans them: the push and the catch on ``1 - friction_tolerance`` times
    the robot file's friction (the fastest push, the longest catch), the push length (1 to 20
    periods) for the fastest descent of the slowest slider on ``1 + friction_tolerance``
    times it, and as many steps as that slider needs, times ``sensing_margin``; then the
    command ramps to 0 V over ``sensing_release_time``. On the bundled robot file: a push of
    96 N for one period, a catch of six, 62 s from home (a fixed push of 1.75 times the
    breakaway for three periods took 126 s). The gravity hold under the steps is
    recomputed every period where the sliders are: the encoders not in ``suspect`` are read
    (an empty ``suspect``: none is), the others are taken where the steps should have brought
    them. As the sliders part, the platform's weight shifts onto the lowest: on the robot as
    built, a hold kept at the start pose let the slider with the least friction run away at
    0.045 m/s after a frozen encoder (0.067 m/s after an encoder jump).
    """

    kind = SENSING

    def __init__(self, model: DynamicModel, config: MotionConfig, q_good: ArrayLike,
                 qd_good: ArrayLike, volts: ArrayLike, reason: str = "",
                 suspect: Sequence[int] = ()) -> None:
        super().__init__(model, config, q_good, qd_good, volts)
        self.reason = reason
        #: sliders whose encoders the gravity hold may read (none when ``suspect`` is empty:
        #: every encoder is suspect)
        self.trusted = np.zeros(3, dtype=bool)
        if suspect:
            self.trusted[:] = True
            self.trusted[list(suspect)] = False
        q0 = np.array(q_good, dtype=float)
        p = self.params
        self.q_good = q0
        self.hold_volts = self._feedforward(q0, np.zeros(3), np.zeros(3))
        #: the gravity hold where the sliders are now (:meth:`_hold_along`) [V]
        self.hold_along = self.hold_volts.copy()
        decel = brake_deceleration(model, dataclasses.replace(config,
                                                              brake_volts=config.motion_volts), q0)
        self.v_left = np.array(qd_good, dtype=float)
        self.brake_dv = decel * self.dt
        self.q_ref = q0.copy()
        gravity = model.volts_to_force(self.hold_volts)
        plan = plan_steps(p, self.observer.mass, gravity,
                          model.volts_to_force(np.full(3, config.motion_volts)), self.dt,
                          config)
        self.plan = plan
        self.n_push, self.n_catch, self.step_peak = plan.n_push, plan.n_catch, plan.peak
        self.push_volts = self.model.force_to_volts(plan.push)
        self.catch_volts = self.model.force_to_volts(plan.catch)
        travel = plan.travel_most
        #: a step's travel [m] on the robot file's own friction: where the hold expects a
        #: slider whose encoder it may not read
        self.step_travel = plan.travel
        height = np.maximum(q0 - p.slider_min, 0.0) + config.overtravel
        #: number of steps of the descent (0: the friction model expects a step to move no slider)
        self.n_steps = (int(np.ceil(config.sensing_margin * np.max(height / travel)))
                        if np.all(travel > 0.0) else 0)
        self._enter("brake")

    @property
    def step_periods(self) -> int:
        """Periods of one step of the descent (push and catch)."""
        return self.n_push + self.n_catch

    @property
    def descent_time(self) -> float:
        """Duration [s] of the planned descent (the steps)."""
        return self.n_steps * self.step_periods * self.dt

    def _feedforward(self, q: NDArray, qd: NDArray, qdd: NDArray) -> NDArray:
        """Volts [V] of the model's inverse dynamics along a planned motion (no feedback)."""
        try:
            pose = self.forward.solve(q)
        except kinematics.KinematicsError:
            pose = None
        force = (self.model.gravity(q, pose) + self.observer.mass * qdd
                 + self.model.friction(qd))
        return self.model.force_to_volts(force)

    def _estimate(self, q_measured: NDArray) -> None:
        """The encoders are not trusted: the brake goes by the state the model predicts for
        its first write from the last good state, under the command still on the DAC."""
        if self.periods == 0:
            self.q_write, self.qd_write = self.observer.at_write(self.volts, self.gravity,
                                                                 self.delay)
            self.v_left = self.qd_write.copy()

    def _advance(self, q: NDArray) -> NDArray:
        cfg = self.config
        if self.phase == "brake":
            dv = np.clip(-self.v_left, -self.brake_dv, self.brake_dv)
            self.v_left = self.v_left + dv
            force = (self.model.volts_to_force(self.hold_volts)
                     + self.observer.mass * dv / self.dt)
            if np.all(self.v_left == 0.0):
                self._enter("hold")
            # an open-loop brake is no more trusted than the rest: within the motion clamp
            return np.clip(self.model.force_to_volts(force), -cfg.motion_volts,
                           cfg.motion_volts)
        k = self.periods - self._phase_start          # periods into the phase
        if self.phase == "hold":
            if (k + 1) * self.dt + 1e-9 >= cfg.hold_time:
                self._enter("step" if self.n_steps else "release")
            return self.hold_volts.copy()
        if self.phase == "step":
            hold = self._hold_along(q, k // self.step_periods)
            if k + 1 >= self.n_steps * self.step_periods:
                self._enter("release")
            if k % self.step_periods < self.n_push:
                volts = hold - self.push_volts
            else:
                volts = hold + self.catch_volts
            return np.clip(volts, -cfg.motion_volts, cfg.motion_volts)
        hold = self._hold_along(q, self.n_steps)
        left = max(1.0 - (k + 1) * self.dt / cfg.sensing_release_time, 0.0)
        if left == 0.0:
            self.done = True
            self._enter("done")
        return hold * left

    def _hold_along(self, q_measured: NDArray, steps: int) -> NDArray:
        """The gravity hold [V] after ``steps`` steps of the descent: at the trusted encoders'
        positions and, for the others, where the steps should have taken their sliders on
        the robot file's friction (no lower than the stops). As the sliders part, the
        platform's weight moves onto the lowest; a hold kept at the start pose would let that
        slider run away."""
        planned = np.maximum(self.q_good - steps * self.step_travel, self.params.slider_min)
        read = self.trusted & np.isfinite(q_measured)
        q = np.where(read, q_measured, planned)
        try:
            self.hold_along = self._feedforward(q, np.zeros(3), np.zeros(3))
        except kinematics.KinematicsError:
            pass  # no assembly there (a trusted encoder gone wrong too): the last hold stays
        return self.hold_along


@dataclasses.dataclass(frozen=True)
class StepPlan:
    """The steps of a sensing stop's descent (per slider where an array; N, m, m/s).

    push, catch: the force below and above the gravity hold [N]; n_push, n_catch: their
    periods; peak: the speed a step reaches on the least friction of the tolerance;
    travel_most, travel: how far a step goes on the most friction and on the robot file's
    (times the measured scale).
    """

    push: NDArray
    catch: NDArray
    n_push: int
    n_catch: int
    peak: NDArray
    travel_most: NDArray
    travel: NDArray

    @property
    def rate(self) -> float:
        """Descent rate of the slowest slider on the most friction [m per period]."""
        return float(np.min(self.travel_most)) / (self.n_push + self.n_catch)


def plan_steps(params: RobotParams, mass: ArrayLike, gravity: ArrayLike, clamp: ArrayLike,
               dt: float, config: MotionConfig) -> StepPlan:
    """The fastest steps the friction model allows (:func:`step_response`), per slider of
    effective mass ``mass`` [kg] under ``gravity`` [N], the command clamped at ``clamp`` [N]
    of drive force either way, across the friction's tolerance.

    For each push length of 1 to 20 periods: the largest push [N] whose speed stays under
    ``pulse_speed`` on the least friction (``1 - friction_tolerance`` times the robot file's,
    times the measured ``friction_scale``), at least ``breakaway_margin`` times the breakaway
    friction (it unsticks every slider the breakaway holds); the catch, ``catch_share`` times
    the breakaway friction above the hold, for as many periods as the least friction takes to
    stop the slider, and one more. The push length kept is the one whose steps take the
    slowest slider down fastest on the most friction (``1 + friction_tolerance``). A longer
    push needs a smaller force, a shorter one a longer catch: the search weighs the two.
    """
    p = params
    low, high = 1.0 - config.friction_tolerance, 1.0 + config.friction_tolerance
    measured = np.asarray(config.friction_scale, dtype=float)   # 1: the robot file's
    g = np.broadcast_to(np.asarray(gravity, dtype=float), (3,))
    floor = config.breakaway_margin * p.static_friction * measured
    ceiling = np.maximum(g + np.asarray(clamp, dtype=float), floor)  # hold - push >= -clamp
    catch = config.catch_share * p.static_friction * measured
    longest = round(1.0 / dt)

    def response(push: NDArray, n_push: int, n_catch: int, scale: float
                 ) -> tuple[NDArray, NDArray, NDArray]:
        return step_response(p, mass, g, [g - push] * n_push + [g + catch] * n_catch, dt,
                             friction_scale=scale * measured)

    best: StepPlan | None = None
    for n_push in range(1, round(0.2 / dt) + 1):
        if best is not None and np.max(response(floor, n_push, 0, low)[1]) > config.pulse_speed:
            break                                 # even the least push is too fast now
        lo, hi = floor.copy(), ceiling.copy()     # bisect the largest push that stays slow
        for _ in range(16):
            mid = 0.5 * (lo + hi)
            slow = response(mid, n_push, 0, low)[1] <= config.pulse_speed
            lo, hi = np.where(slow, mid, lo), np.where(slow, hi, mid)
        push = lo
        n_catch = 1
        while np.any(response(push, n_push, n_catch, low)[2] != 0.0) and n_catch < longest:
            n_catch += 1
        n_catch += 1                              # the write comes a computation late
        plan = StepPlan(push, catch, n_push, n_catch, response(push, n_push, n_catch, low)[1],
                        response(push, n_push, n_catch, high)[0],
                        response(push, n_push, n_catch, 1.0)[0])
        if best is None or plan.rate > best.rate:
            best = plan
    assert best is not None
    return best


def stopping_distance(speed: ArrayLike, decel: ArrayLike, dt: float,
                      latency: float) -> NDArray[np.float64]:
    """Travel [m] of a slider moving at ``speed`` [m/s] before a brake of ``decel`` [m/s^2]
    stops it: ``latency`` [s] (measurement to command), half a period of the zero-order hold
    during the brake's first period, and ``v^2 / (2 a)``."""
    v = np.abs(np.asarray(speed, dtype=float))
    return v * (latency + 0.5 * dt) + v * v / (2.0 * np.asarray(decel, dtype=float))


def largest_speed(t: ArrayLike, q: ArrayLike) -> float:
    """Largest slider speed [m/s] between consecutive samples of times t [s] (N,) and slider
    positions q [m] (N, 3); 0 for fewer than two samples."""
    ta, qa = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    if len(ta) < 2:
        return 0.0
    dt = np.diff(ta)
    if np.any(dt <= 0.0):
        i = int(np.argmax(dt <= 0.0))
        raise ValueError(f"times must increase: t[{i + 1}] = {ta[i + 1]} s after t[{i}] = "
                         f"{ta[i]} s")
    return float(np.max(np.abs(np.diff(qa, axis=0)) / dt[:, None]))


__all__ = ["CONTROLLED", "SENSING", "ControlledStop", "SensingStop", "StepPlan",
           "largest_speed", "plan_steps", "step_response", "stopping_distance"]
