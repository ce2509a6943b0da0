"""Slider position and velocity between encoder reads, for the bridge's own motions.

The controlled stop brakes a moving slider to rest within one control period. A filtered
difference of encoder positions (the observation's :class:`~prs3_env.observation.VelocityEstimator`)
lags such a brake by more than a period, so a damping term fed by it keeps pushing after the
slider has stopped and sends it back the other way. :class:`SliderObserver` instead predicts
each slider's motion over the period from what is known to act on it (the drive's force for
the commands the DAC held, the model's gravity and friction: :mod:`hw_bridge.prediction`) and
corrects the prediction with the encoder position: an alpha-beta observer with a model-based
prediction. Errors of the model (mass, friction) only slow the correction; they do not bias the
estimate at rest.

The loop writes its DAC a computation after it samples the encoders, so over a period the
command of the cycle before acts until the write and the new one after it: the prediction
takes both and the delay. :meth:`SliderObserver.at_write` gives the state at the coming write,
from which the bridge computes its commands.

SI units: positions [m], velocities [m/s], forces [N], voltages [V], times [s]; slider
coordinates.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.prediction import SliderPredictor
from prs3_env.robot.dynamics import DynamicModel


class SliderObserver:
    """Estimates of the three sliders' positions [m] and velocities [m/s] at the last sample.

    Per period: :meth:`update` with the new encoder positions, the commands the DAC held over
    the period that just ended (``previous`` until ``delay`` seconds after its start, ``volts``
    after) and the gravity force [N] at the start of that period. ``alpha`` and ``beta`` are
    the position and velocity correction gains (0 < alpha <= 1, 0 < beta < 2); ``mass`` [kg]
    is each slider's effective mass (default: the diagonal of the model's mass matrix at the
    reset position).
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
        self.predictor = SliderPredictor(model, self.mass)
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
        self.predictor = SliderPredictor(self.model, self.mass)

    def predict(self, volts: ArrayLike, gravity: ArrayLike, previous: ArrayLike | None = None,
                delay: float = 0.0) -> tuple[NDArray, NDArray]:
        """Positions [m] and velocities [m/s] one period after the estimate: ``previous`` [V]
        for ``delay`` [s], then ``volts`` [V] (default ``volts`` throughout), with gravity force
        ``gravity`` [N] (see :class:`~hw_bridge.prediction.SliderPredictor`)."""
        return self.predictor.period_ahead(self.q, self.qd, volts, gravity, previous, delay)

    def at_write(self, volts: ArrayLike, gravity: ArrayLike,
                 delay: float) -> tuple[NDArray, NDArray]:
        """Positions [m] and velocities [m/s] ``delay`` [s] after the estimate, when the DAC
        write of this cycle happens, under ``volts`` [V], the command the DAC still holds."""
        return self.predictor.over(self.q, self.qd, volts, gravity, delay)

    def update(self, q_measured: ArrayLike, volts: ArrayLike, gravity: ArrayLike,
               previous: ArrayLike | None = None, delay: float = 0.0) -> tuple[NDArray, NDArray]:
        """Correct the one-period prediction (:meth:`predict`) with the encoder positions [m];
        returns the position [m] and velocity [m/s] estimates now."""
        q_pred, v_pred = self.predict(volts, gravity, previous, delay)
        residual = np.asarray(q_measured, dtype=float) - q_pred
        self.q = q_pred + self.alpha * residual
        self.qd = v_pred + self.beta / self.dt * residual
        return self.q.copy(), self.qd.copy()
