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

    * ``push``: ``n_push`` periods at the hold minus ``breakaway_margin`` times the robot
      file's breakaway friction (every slider the breakaway holds starts to slide); as many
      periods as keep the speed a push reaches on the robot file's friction (Stribeck curve,
      viscous friction, the screw's loss) below ``pulse_speed``;
    * ``catch``: ``n_catch`` periods at the hold plus ``catch_share`` times the breakaway
      friction (below the breakaway: it cannot lift a slider at rest): as many periods as
      that friction model takes to stop the slider, and one more (the write comes a
      computation into the period); then the next push.

    All three sliders step together. Each step ends at rest whatever the step before did, so
    errors of the model do not add up into speed: they only change how far a step goes. The
    push's length and the catch's are planned on ``1 - friction_tolerance`` times the robot
    file's friction (the fastest push, the longest catch), the number of steps on
    ``1 + friction_tolerance`` times it (the shortest step), times ``sensing_margin``; then the
    command ramps to 0 V over ``sensing_release_time``. The gravity hold under the steps is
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
        decel = brake_deceleration(model, dataclasses.replace(config,
                                                              brake_volts=config.motion_volts), q0)
        self.v_left = np.array(qd_good, dtype=float)
        self.brake_dv = decel * self.dt
        self.q_ref = q0.copy()
        # the steps, planned on the model's gravity and masses and on the robot file's friction
        # scaled across its tolerance: a push may last as long as it stays slow on the least
        # friction, a catch as long as the least friction takes to stop the slider, and the
        # descent as many steps as the most friction needs
        gravity = model.volts_to_force(self.hold_volts)
        low, high = 1.0 - config.friction_tolerance, 1.0 + config.friction_tolerance
        measured = np.asarray(config.friction_scale, dtype=float)   # 1: the robot file's
        push = config.breakaway_margin * p.static_friction * measured
        catch = config.catch_share * p.static_friction * measured
        self.push_volts = self.model.force_to_volts(push)
        self.catch_volts = self.model.force_to_volts(catch)
        mass = self.observer.mass

        def respond(pushes: int, catches: int, scale: float) -> tuple[NDArray, NDArray, NDArray]:
            return step_response(p, mass, gravity, [gravity - push] * pushes
                                 + [gravity + catch] * catches, self.dt,
                                 friction_scale=scale * measured)

        self.n_push = 1
        while self.n_push < round(1.0 / self.dt):     # at most a second of push
            if np.max(respond(self.n_push + 1, 0, low)[1]) > config.pulse_speed:
                break
            self.n_push += 1
        self.n_catch = 1
        while (np.any(respond(self.n_push, self.n_catch, low)[2] != 0.0)
               and self.n_catch < round(1.0 / self.dt)):
            self.n_catch += 1
        self.n_catch += 1
        _, self.step_peak, _ = respond(self.n_push, self.n_catch, low)
        travel, _, _ = respond(self.n_push, self.n_catch, high)
        #: a step's travel [m] on the robot file's own friction: where the hold expects a
        #: slider whose encoder it may not read
        self.step_travel, _, _ = respond(self.n_push, self.n_catch, 1.0)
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
        return self._feedforward(q, np.zeros(3), np.zeros(3))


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


__all__ = ["CONTROLLED", "SENSING", "ControlledStop", "SensingStop", "largest_speed",
           "step_response", "stopping_distance"]
