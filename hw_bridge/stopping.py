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
* :class:`SensingStop`, for faults of sensing (encoder jump, stuck or inverted encoder, torn
  read, failed forward kinematics): open loop from the last good state, because the
  encoders cannot be trusted. ``brake``: the model's force to cancel the last good velocity
  (or, when the encoder's own estimate is suspect, the velocity the model predicts from the
  commands), within the motion clamp; ``hold``: gravity at the last good pose; ``ramp``: down to the
  voltage under which the model's friction lets the sliders descend at ``lower_speed``;
  ``descend``: for the expected descent time times ``sensing_margin``; ``release``: slowly to
  0 V. Its landing speed depends on how well the model knows the friction (docs/hardware.md).

Both count their time in control periods. SI units: m, m/s, V, N.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.motion import MotionConfig, ServoMotion, brake_deceleration
from hw_bridge.servo import JointMove
from prs3_env.robot import kinematics
from prs3_env.robot.dynamics import DynamicModel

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
            q_ref, qd_ref, qdd_ref = self.move.sample(self.phase_time)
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
    """Open loop from the last good state: brake, hold, descend, release.

    Every slider gets the model's inverse dynamics along a planned synchronised descent at
    ``lower_speed`` from the last good positions, and never more upward push than it had
    before (a model that overrates the gravity must not lift the platform: it can only be let
    down). No encoder is used, not even a trusted one: with one slider open loop and the others
    closed loop, a slider held by its friction falls behind, the platform tilts, the load
    moves off it and it falls further behind (seen on the emulated robot).
    """

    kind = SENSING

    def __init__(self, model: DynamicModel, config: MotionConfig, q_good: ArrayLike,
                 qd_good: ArrayLike, volts: ArrayLike, reason: str = "") -> None:
        super().__init__(model, config, q_good, qd_good, volts)
        self.reason = reason
        q0 = np.array(q_good, dtype=float)
        self.q_good = q0
        self.hold_volts = self._feedforward(q0, np.zeros(3), np.zeros(3))
        self.move = JointMove(q0, np.full(3, self.params.slider_min - config.overtravel),
                              config.lower_speed, config.accel)
        decel = brake_deceleration(model, dataclasses.replace(config,
                                                              brake_volts=config.motion_volts), q0)
        self.v_left = np.array(qd_good, dtype=float)
        self.brake_dv = decel * self.dt
        self.last_volts = self.hold_volts.copy()
        self.q_ref = q0.copy()
        self._enter("brake")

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
        """The encoders are not trusted: nothing to estimate."""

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
        t = self.phase_time
        if self.phase == "hold":
            if t + 1e-9 >= cfg.hold_time:
                self._enter("descend")
            return self.hold_volts.copy()
        if self.phase == "descend":
            q_plan, qd_plan, qdd_plan = self.move.sample(t)
            self.q_ref = q_plan
            volts = np.clip(self._feedforward(q_plan, qd_plan, qdd_plan), -cfg.motion_volts,
                            cfg.motion_volts)
            volts = np.minimum(volts, self.last_volts)
            self.last_volts = volts
            if t + self.dt >= self.move.duration * cfg.sensing_margin:
                self._enter("release")
            return volts
        left = max(1.0 - (t + self.dt) / cfg.sensing_release_time, 0.0)
        if left == 0.0:
            self.done = True
            self._enter("done")
        return self.last_volts * left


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
           "stopping_distance"]
