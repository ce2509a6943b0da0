"""The start of a run on a vertical, back-drivable robot: from its lower stops to the first pose.

With the amplifiers enabled at 0 V the platform rests on its lower stops: that is where the
incremental encoders are homed (the stops are the mechanical datum the robot file gives,
``slider_min``). :class:`Rise` then takes it, closed loop, to the reference's first pose:
``liftoff``: the gravity feed-forward ramps in while the reference stays on the stops;
``rise``: a synchronised move at ``rise_speed``; ``settle``: a hold against gravity before the
policy takes over. A tracking error beyond ``max_error`` sets ``failed`` (the loop then lands
the platform again).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.motion import MotionConfig, ServoMotion
from hw_bridge.servo import JointMove
from prs3_env.robot.dynamics import DynamicModel


class Rise(ServoMotion):
    """Lift-off, rise to ``target`` (slider positions [m]), settle."""

    def __init__(self, model: DynamicModel, config: MotionConfig, q: ArrayLike,
                 target: ArrayLike, volts: ArrayLike | None = None) -> None:
        super().__init__(model, config, q, np.zeros(3), np.zeros(3) if volts is None else volts)
        self.start_q = self.q_hat.copy()
        self.target = np.array(target, dtype=float)
        lo, hi = self.params.slider_min, self.params.slider_max
        bad = (self.target < lo) | (self.target > hi)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise ValueError(f"rise target of slider {i}, {self.target[i]:.4f} m, is outside "
                             f"the stroke [{lo}, {hi}] m")
        self.move = JointMove(self.start_q, self.target, config.rise_speed, config.accel)
        self._enter("liftoff")

    def _advance(self, q: NDArray) -> NDArray:
        cfg, dt = self.config, self.dt
        zero = np.zeros(3)
        if self.phase == "liftoff":
            share = min((self.phase_time + dt) / cfg.liftoff_time, 1.0)
            volts = self._servo_volts(self.start_q, zero, zero, cfg.motion_volts, share)
            if share >= 1.0:
                self._enter("rise")
            return volts
        if self.phase == "rise":
            q_ref, qd_ref, qdd_ref = self.move.sample(self.write_time)
            volts = self._servo_volts(q_ref, qd_ref, qdd_ref, cfg.motion_volts)
            self._check_error(q_ref)
            if self.phase_time + dt >= self.move.duration:
                self._enter("settle")
            return volts
        volts = self._servo_volts(self.target, zero, zero, cfg.motion_volts)
        self._check_error(self.target)
        if self.phase_time + dt >= cfg.hold_time:
            self.done = True
            self._enter("done")
        return volts
