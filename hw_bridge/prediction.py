"""Where the sliders will be when a command reaches the DAC: the bridge's model-based prediction.

The real loop samples its encoders at the start of each 10 ms period and writes its DAC a
computation later, ``delay`` seconds after the sample (the paper: under 4 ms). Until that write
the command of the previous cycle still acts. A command computed from the state at the sample
acts on the state at the write, so the bridge's own motions (rise, stops, servo, open-loop
landing) and its stopping-distance limit start from the state at the write, predicted from the
state at the sample under the command still on the DAC. Over a whole period the same
prediction, with the command before the write and the command after it, is the observer's
(:mod:`hw_bridge.observer`).

:class:`SliderPredictor` integrates each slider as a mass ``m`` [kg] under the drive's force for
its command, the model's gravity force and the model's viscous and Coulomb friction:
``m dv/dt = F(V) - G - F_f(v)`` (one Euler step of the velocity, the trapezoid for the
position). Dry friction holds a slider whose net drive force is below the robot file's breakaway
level when the step would take it through rest (or start it from rest), and the end stops hold
a slider that reaches them. The amplifier regulates its current only while the winding needs
no more than the bus voltage, ``R I + K_e w <= V_bus``: beyond, the back-EMF holds the slider
at the speed where the current the bus can still drive balances the load, ``v = V_bus / (K_e r)
- R (G + F_f) / (k_f K_e r)`` (0.343 m/s upward for the bundled robot file; the approach takes
about half a millisecond), so a command pushing a slider on cannot take it beyond that speed.
Gravity is held over the prediction (over 10 ms a slider moves a few millimetres: the gravity
force changes by far less than the model's own error).

SI units: positions [m], velocities [m/s], forces [N], voltages [V], times [s]; slider
coordinates.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.dynamics import DynamicModel


def check_delay(delay: float, period: float) -> float:
    """``delay`` [s] as a float, or a ``ValueError`` naming it: a DAC write happens within the
    period that its sample starts, ``0 <= delay < period``."""
    d = float(delay)
    if not (math.isfinite(d) and 0.0 <= d < period):
        raise ValueError(f"delay must lie in [0, {period}) s (a DAC write within the period of "
                         f"its sample), got {delay!r} s")
    return d


class SliderPredictor:
    """The three sliders' positions [m] and velocities [m/s] some time ahead under known
    commands, with ``model`` (drive force, friction) and effective masses ``mass`` [kg]."""

    def __init__(self, model: DynamicModel, mass: ArrayLike) -> None:
        self.model = model
        self.params = model.params
        self.period = model.params.control_period
        self.mass = np.broadcast_to(np.asarray(mass, dtype=float), (3,)).copy()
        if not np.all(np.isfinite(self.mass) & (self.mass > 0.0)):
            raise ValueError(f"SliderPredictor needs positive masses [kg], got "
                             f"{self.mass.tolist()}")
        #: net drive force [N] below which a slider at rest stays at rest (the breakaway)
        self.breakaway = model.params.static_friction
        p = model.params
        #: the back-EMF per slider speed [V s/m] and the slider force per winding volt [N/V]
        self._emf = p.motor_back_emf_constant * p.screw_ratio
        self._force_per_winding_volt = p.force_per_current / p.motor_winding_resistance
        self._bus = float(p.amplifier_bus_voltage)
        self._q_min, self._q_max = float(p.slider_min), float(p.slider_max)
        self._mass = self.mass.tolist()

    def bus_limited_speed(self, volts: ArrayLike, load: ArrayLike) -> NDArray[np.float64]:
        """The speed [m/s] (signed, along each command's push) at which the bus voltage is used
        up and the drive's force balances ``load`` [N] (gravity and friction, slider
        coordinates): ``s V_bus / (K_e r) - R load / (k_f K_e r)``; 0 where the command is 0."""
        v, f = _three(volts), _three(load)
        return np.array([self._bus_speed(_sign(v[i]), f[i]) for i in range(3)])

    def _bus_speed(self, sign: float, load: float) -> float:
        """:meth:`bus_limited_speed` of one slider whose command has ``sign``."""
        if sign == 0.0:
            return 0.0
        return (sign * self._bus - load / self._force_per_winding_volt) / self._emf

    def over(self, q: ArrayLike, qd: ArrayLike, volts: ArrayLike, gravity: ArrayLike,
             duration: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions [m] and velocities [m/s] ``duration`` [s] after (q, qd) with ``volts``
        [V] held and gravity force ``gravity`` [N].

        Three sliders of floats, one after the other (a few microseconds; the same arithmetic
        in the same order as on arrays): the model's drive force and friction, then the dry
        friction, the bus voltage and the end stops."""
        h = float(duration)
        if not (math.isfinite(h) and h >= 0.0):
            raise ValueError(f"duration must be a non-negative time [s], got {duration!r}")
        q0 = np.array(q, dtype=float)
        v0 = np.array(qd, dtype=float)
        if h == 0.0:
            return q0, v0
        us, g = _three(volts), _three(gravity)
        force = self.model.volts_to_force(us).tolist()
        friction = self.model.friction(v0).tolist()
        qs, vs, mass = q0.tolist(), v0.tolist(), self._mass
        q_out, v_out = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            drive = force[i] - g[i]
            v = vs[i]
            v1 = v + (drive - friction[i]) / mass[i] * h
            # dry friction holds a slider that comes to rest (or starts from rest) under a
            # drive force below the breakaway level
            if abs(drive) < self.breakaway and _sign(v1) != _sign(v):
                v1 = 0.0
            # the bus voltage: a push cannot drive a slider on beyond the back-EMF's speed
            sign = _sign(us[i])
            if sign != 0.0:
                limit = self._bus_speed(sign, g[i] + friction[i])
                if sign * v1 > sign * limit:
                    v1 = limit
            q1 = qs[i] + 0.5 * (v + v1) * h
            # the end stops hold a slider that reaches them; an estimate already beyond one
            # stays where it is (the encoders or the stops disagree with the robot file: for
            # the checks of the motions to see, not for the prediction to hide)
            lo, hi = min(self._q_min, qs[i]), max(self._q_max, qs[i])
            if (q1 <= lo and v1 < 0.0) or (q1 >= hi and v1 > 0.0):
                v1 = 0.0
            q_out[i] = lo if q1 < lo else (hi if q1 > hi else q1)
            v_out[i] = v1
        return np.array(q_out), np.array(v_out)

    def period_ahead(self, q: ArrayLike, qd: ArrayLike, volts: ArrayLike, gravity: ArrayLike,
                     previous: ArrayLike | None = None,
                     delay: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One control period after (q, qd): ``previous`` [V] for ``delay`` [s] (the time from
        the sample to the DAC write), then ``volts`` [V] for the rest of the period (default:
        ``volts`` throughout)."""
        d = check_delay(delay, self.period)
        if previous is None or d == 0.0:
            return self.over(q, qd, volts, gravity, self.period)
        q1, v1 = self.over(q, qd, previous, gravity, d)
        return self.over(q1, v1, volts, gravity, self.period - d)


def _three(x: ArrayLike) -> list[float]:
    """Three floats: one per slider (one number: the same for each)."""
    a = np.asarray(x, dtype=float)
    return (a if a.shape == (3,) else np.broadcast_to(a, (3,))).tolist()


def _sign(x: float) -> float:
    """numpy's ``sign`` of one float: -1, 0 or +1 (NaN for NaN)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else x)


__all__ = ["SliderPredictor", "check_delay"]
