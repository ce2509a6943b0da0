"""The bridge's own slider servo and the joint-space moves it follows (lift-off, rise, landing).

* :class:`JointMove`: a synchronised straight line in slider space from one position to
  another, with a trapezoidal speed profile: the slider with the longest way moves at
  ``speed``, the others proportionally slower, so the platform's tilt changes monotonically
  (it stays inside the workspace when both ends are inside it).
* :class:`SliderServo`: per slider, ``F = G(q) + m qdd_ref + kp e + kd ed + ki \\int e``: gravity
  from the dynamic model, feed-forward of the reference's acceleration, PD on the observer's
  estimates and a bounded integral that absorbs what the model gets wrong (mass, friction,
  the gravity of an as-built robot). Gains follow from the model's effective mass and a
  closed-loop bandwidth well below the 10 ms period's Nyquist rate.

SI units: slider positions [m], velocities [m/s], accelerations [m/s^2], forces [N].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class ServoGains:
    """The servo's tuning: closed-loop bandwidth [Hz] and damping ratio of the PD on the
    effective mass, integral corner [Hz] (ki = kp 2 pi f_i), integral force bound [N]."""

    bandwidth_hz: float = 4.0
    damping: float = 0.9
    integral_hz: float = 0.3
    integral_limit: float = 40.0

    def __post_init__(self) -> None:
        for name in ("bandwidth_hz", "damping", "integral_hz", "integral_limit"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"ServoGains.{name} must be a positive number, got {value!r}")


class SliderServo:
    """Force [N] per slider that follows a reference, for effective masses ``mass`` [kg]."""

    def __init__(self, mass: ArrayLike, gains: ServoGains, dt: float) -> None:
        self.mass = np.asarray(mass, dtype=float)
        self.gains = gains
        self.dt = dt
        w = 2.0 * math.pi * gains.bandwidth_hz
        self.kp = self.mass * w * w                      # [N/m]
        self.kd = self.mass * 2.0 * gains.damping * w    # [N s/m]
        self.ki = self.kp * 2.0 * math.pi * gains.integral_hz  # [N/(m s)]
        self.integral = np.zeros(3)                      # [N]

    def reset(self, integral: ArrayLike | None = None) -> None:
        """Forget the integral (or start it at ``integral`` [N])."""
        self.integral = np.zeros(3) if integral is None else np.array(integral, dtype=float)

    def force(self, q: NDArray, qd: NDArray, q_ref: NDArray, qd_ref: NDArray,
              qdd_ref: NDArray, gravity: NDArray, feedforward: float = 1.0) -> NDArray:
        """Slider forces [N] for estimates q [m], qd [m/s], the reference (q, qd, qdd) and
        the gravity force [N] (scaled by ``feedforward`` in [0, 1] during a lift-off)."""
        e = q_ref - q
        lim = self.gains.integral_limit
        self.integral = np.clip(self.integral + self.ki * e * self.dt, -lim, lim)
        return (feedforward * gravity + self.mass * qdd_ref + self.kp * e
                + self.kd * (qd_ref - qd) + self.integral)


class JointMove:
    """A synchronised straight line from ``start`` to ``end`` (slider positions [m]) at peak
    speed ``speed`` [m/s] with acceleration ``accel`` [m/s^2] (of the longest way)."""

    def __init__(self, start: ArrayLike, end: ArrayLike, speed: float, accel: float) -> None:
        if not (speed > 0.0 and accel > 0.0):
            raise ValueError(f"JointMove needs speed > 0 and accel > 0, got {speed}, {accel}")
        self.start = np.array(start, dtype=float)
        self.end = np.array(end, dtype=float)
        self.delta = self.end - self.start
        self.length = float(np.max(np.abs(self.delta)))      # [m], the longest way
        self.speed, self.accel = speed, accel
        if self.length == 0.0:
            self.t_acc = self.t_flat = 0.0
            self.v_peak = 0.0
        elif self.length * accel < speed * speed:            # triangle: never at full speed
            self.t_acc = math.sqrt(self.length / accel)
            self.t_flat = 0.0
            self.v_peak = accel * self.t_acc
        else:
            self.t_acc = speed / accel
            self.t_flat = self.length / speed - self.t_acc
            self.v_peak = speed
        self.duration = 2.0 * self.t_acc + self.t_flat        # [s]

    def _path(self, t: float) -> tuple[float, float, float]:
        """Distance [m], speed [m/s] and acceleration [m/s^2] along the longest way."""
        a, ta, tf = self.accel, self.t_acc, self.t_flat
        if t <= 0.0 or self.length == 0.0:
            return 0.0, 0.0, 0.0
        if t < ta:
            return 0.5 * a * t * t, a * t, a
        if t < ta + tf:
            return 0.5 * a * ta * ta + self.v_peak * (t - ta), self.v_peak, 0.0
        if t < self.duration:
            r = self.duration - t
            return self.length - 0.5 * a * r * r, a * r, -a
        return self.length, 0.0, 0.0

    def sample(self, t: float) -> tuple[NDArray, NDArray, NDArray]:
        """Reference positions [m], velocities [m/s], accelerations [m/s^2] at time t [s]."""
        s, sd, sdd = self._path(t)
        if self.length == 0.0:
            return self.end.copy(), np.zeros(3), np.zeros(3)
        u = self.delta / self.length
        return self.start + s * u, sd * u, sdd * u
