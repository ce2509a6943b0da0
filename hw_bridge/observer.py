"""Slider position and velocity between encoder reads, for the bridge's own motions.

The controlled stop brakes a moving slider to rest within one control period. A filtered
difference of encoder positions (the observation's :class:`~prs3_env.observation.VelocityEstimator`)
lags such a brake by more than a period, so a damping term fed by it keeps pushing after the
slider has stopped and sends it back the other way. :class:`SliderObserver` instead predicts
each slider's motion over the period from what is known to act on it (the drive's force for
the command the DAC held, the model's gravity and friction) and corrects the prediction with
the encoder position: an alpha-beta observer with a model-based prediction. Errors of the model
(mass, friction) only slow the correction; they do not bias the estimate at rest.

SI units: positions [m], velocities [m/s], forces [N], voltages [V]; slider coordinates.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.dynamics import DynamicModel


class SliderObserver:
    """Estimates of the three sliders' positions [m] and velocities [m/s].

    Per period: :meth:`update` with the new encoder positions, the voltages the DAC held over
    the period that just ended and the gravity force [N] at the start of that period.
    ``alpha`` and ``beta`` are the position and velocity correction gains (0 < alpha <= 1,
    0 < beta < 2); ``mass`` [kg] is each slider's effective mass (default: the diagonal of the
    model's mass matrix at the reset position).
    """

    def __init__(self, model: DynamicModel, alpha: float = 0.5, beta: float = 0.3,
                 mass: ArrayLike | None = None) -> None:
        if not (0.0 < alpha <= 1.0 and 0.0 < beta < 2.0):
            raise ValueError(f"SliderObserver needs 0 < alpha <= 1 and 0 < beta < 2, got "
                             f"alpha={alpha}, beta={beta}")
        self.model = model
        self.params = model.params
        self.dt = model.params.control_period
        self.alpha, self.beta = alpha, beta
        self._fixed_mass = None if mass is None else np.asarray(mass, dtype=float)
        self.mass = np.ones(3)
        #: force below which a slider at rest stays at rest [N] (the robot file's breakaway)
        self.breakaway = model.params.static_friction
        self.q = np.zeros(3)
        self.qd = np.zeros(3)

    def reset(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """Start from positions q [m] and velocities qd [m/s] (default rest)."""
        self.q = np.array(q, dtype=float)
        self.qd = np.zeros(3) if qd is None else np.array(qd, dtype=float)
        if self._fixed_mass is not None:
            self.mass = self._fixed_mass.copy()
        else:
            self.mass = np.diag(self.model.mass_matrix(self.q)).copy()

    def predict(self, volts: ArrayLike, gravity: ArrayLike) -> tuple[NDArray, NDArray]:
        """Positions [m] and velocities [m/s] one period ahead under ``volts`` [V] held for the
        period, with gravity force ``gravity`` [N]; a slider at rest whose net drive force is
        below the breakaway level stays at rest, one that such a force would reverse stops, and the
        end stops (the robot file's) hold a slider that reaches them."""
        drive = self.model.volts_to_force(volts) - np.asarray(gravity, dtype=float)
        v0 = self.qd
        v1 = v0 + (drive - self.model.friction(v0)) / self.mass * self.dt
        # dry friction holds a slider that comes to rest (or starts from rest) under a drive
        # force below the breakaway level
        weak = np.abs(drive) < self.breakaway
        v1 = np.where(weak & (np.sign(v1) != np.sign(v0)), 0.0, v1)
        q1 = self.q + 0.5 * (v0 + v1) * self.dt
        # the end stops hold a slider that reaches them
        lo, hi = self.params.slider_min, self.params.slider_max
        v1 = np.where(((q1 <= lo) & (v1 < 0.0)) | ((q1 >= hi) & (v1 > 0.0)), 0.0, v1)
        return np.clip(q1, lo, hi), v1

    def update(self, q_measured: ArrayLike, volts: ArrayLike,
               gravity: ArrayLike) -> tuple[NDArray, NDArray]:
        """Correct the one-period prediction with the encoder positions [m]; returns the
        position [m] and velocity [m/s] estimates now."""
        q_pred, v_pred = self.predict(volts, gravity)
        residual = np.asarray(q_measured, dtype=float) - q_pred
        self.q = q_pred + self.alpha * residual
        self.qd = v_pred + self.beta / self.dt * residual
        return self.q.copy(), self.qd.copy()
