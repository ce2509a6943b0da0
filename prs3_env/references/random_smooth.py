"""Random band-limited smooth motions about a centre pose, for training (seeded)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.references.base import (
    Evaluation,
    Pose,
    Reference,
    finite,
    positive,
    quintic,
    triple,
)
from prs3_env.robot.compiled import jit
from prs3_env.robot.params import RobotParams

#: Lowest frequency of the components of :class:`RandomSmooth` [Hz].
RANDOM_MIN_FREQUENCY = 0.05


@dataclass(frozen=True)
class RandomSmooth(Reference):
    """Random band-limited smooth motion about a centre pose, for training (seeded).

    Per coordinate j (heave, roll, pitch) the deviation from ``center`` is
    ``d_j(t) = c_j e(t) sum_k w_jk sin(2 pi f_jk t + phi_jk)``, k < ``n_components``, with
    frequencies f uniform in (0.05 Hz, bandwidth], phases uniform in [0, 2 pi), weights uniform
    in [0.2, 1], all drawn from ``numpy.random.default_rng(seed)``. The fade-in envelope
    ``e(t) = s(t / fade_in)``, s the quintic ``10 u^3 - 15 u^4 + 6 u^5`` (e = 1 after
    ``fade_in``), makes the motion start exactly at the centre with zero velocity and
    acceleration. The scale c_j is set so that the peak ``max |d_j|`` over ``[0, duration]`` is at
    most ``amplitude_j`` (it is within about 0.1 % of it): the peak is found on a fine grid and
    raised by a bound on the error of the grid (``max |d''| dt^2 / 8``).

    center (z [m], roll [rad], pitch [rad]); amplitude [m, rad, rad] >= 0; bandwidth [Hz] > 0.05;
    duration [s] > 0; seed: int >= 0; n_components >= 1; fade_in [s], 0 < fade_in <= duration.
    """

    center: Pose
    amplitude: Pose
    bandwidth: float
    duration: float
    seed: int
    n_components: int = 6
    fade_in: float = 0.5
    _omega: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _phase: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _weight: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", triple(self, "center", self.center))
        object.__setattr__(self, "amplitude",
                           triple(self, "amplitude", self.amplitude, nonnegative=True))
        bandwidth = finite(self, "bandwidth", self.bandwidth)
        if bandwidth <= RANDOM_MIN_FREQUENCY:
            raise ValueError(f"RandomSmooth.bandwidth must exceed {RANDOM_MIN_FREQUENCY} Hz, "
                             f"got {bandwidth!r} Hz")
        object.__setattr__(self, "bandwidth", bandwidth)
        duration = positive(self, "duration", self.duration, "s")
        object.__setattr__(self, "duration", duration)
        for fname in ("seed", "n_components"):
            value = getattr(self, fname)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"RandomSmooth.{fname} must be an integer, got {value!r}")
            if value < (0 if fname == "seed" else 1):
                raise ValueError(f"RandomSmooth.{fname} must be "
                                 f"{'>= 0' if fname == 'seed' else '>= 1'}, got {value!r}")
            object.__setattr__(self, fname, int(value))
        fade = positive(self, "fade_in", self.fade_in, "s")
        if fade > duration:
            raise ValueError(f"RandomSmooth.fade_in ({fade} s) is longer than the duration "
                             f"({duration} s)")
        object.__setattr__(self, "fade_in", fade)

        rng = np.random.default_rng(self.seed)
        shape = (3, self.n_components)
        freq = bandwidth - rng.uniform(0.0, bandwidth - RANDOM_MIN_FREQUENCY, shape)  # (lo, hi]
        phase = rng.uniform(0.0, 2.0 * math.pi, shape)
        weight = rng.uniform(0.2, 1.0, shape)
        omega = 2.0 * math.pi * freq
        object.__setattr__(self, "_omega", omega)
        object.__setattr__(self, "_phase", phase)
        object.__setattr__(self, "_weight", weight)
        peak = self._peak_bound()
        amp = np.asarray(self.amplitude)
        scale = np.divide(amp, peak, out=np.zeros(3), where=peak > 0.0)
        object.__setattr__(self, "_weight", weight * scale[:, None])

    @classmethod
    def about_home(cls, params: RobotParams, amplitude: ArrayLike, bandwidth: float,
                   duration: float, seed: int, n_components: int = 6,
                   fade_in: float = 0.5) -> RandomSmooth:
        """The random reference about the robot's home pose ``params.home_pose``."""
        # __post_init__ checks the amplitude triple and makes it a Pose tuple
        return cls(params.home_pose, cast(Pose, amplitude), bandwidth, duration, seed,
                   n_components, fade_in)

    def _peak_bound(self) -> NDArray[np.float64]:
        """Upper bound of max |e(t) g_j(t)| over [0, duration] for the unscaled weights, (3,)."""
        dt = min(0.02 / self.bandwidth, self.fade_in / 50.0)
        n = int(math.ceil(self.duration / dt)) + 1
        grid = np.linspace(0.0, self.duration, n)
        dt = self.duration / (n - 1)
        peak = np.zeros(3)
        _largest_deviation(grid, quintic(grid / self.fade_in)[0], self._omega, self._phase,
                           self._weight, peak)
        w, om = np.abs(self._weight), self._omega
        s0, s1, s2 = w.sum(axis=1), (w * om).sum(axis=1), (w * om**2).sum(axis=1)
        e1, e2 = 1.875 / self.fade_in, (10.0 / math.sqrt(3.0)) / self.fade_in**2
        return peak + (e2 * s0 + 2.0 * e1 * s1 + s2) * dt * dt / 8.0

    def _deviation(self, ts: NDArray[np.float64]) -> Evaluation:
        arg = ts[:, None, None] * self._omega + self._phase          # (N, 3, K)
        sin, cos = np.sin(arg), np.cos(arg)
        w, om = self._weight, self._omega
        g0 = np.sum(w * sin, axis=-1)
        g1 = np.sum(w * om * cos, axis=-1)
        g2 = -np.sum(w * om * om * sin, axis=-1)
        e0, e1, e2 = quintic(ts / self.fade_in)
        e0, e1, e2 = e0[:, None], (e1 / self.fade_in)[:, None], (e2 / self.fade_in**2)[:, None]
        return e0 * g0, e1 * g0 + e0 * g1, e2 * g0 + 2.0 * e1 * g1 + e0 * g2

    @property
    def frequencies(self) -> NDArray[np.float64]:
        """Frequencies of the components [Hz], shape (3, n_components) (heave, roll, pitch)."""
        return self._omega / (2.0 * math.pi)

    def evaluate(self, t: ArrayLike) -> Evaluation:
        ts, scalar = self._times(t)
        dev, vel, acc = self._deviation(ts)
        return self._shaped(scalar, np.asarray(self.center) + dev, vel, acc)



@jit
def _largest_deviation(ts, envelope, omega, phase, weight, peak):  # pragma: no cover
    """``max_t |e(t) g_j(t)|`` over the times ``ts`` into ``peak`` (3,), compiled: the first
    result of :meth:`RandomSmooth._deviation` at each time (envelope ``e``, the sum of the
    weighted sines in order) without the derivatives, and no (N, 3, K) temporaries."""
    for j in range(3):
        largest = 0.0
        for t in range(ts.shape[0]):
            g = 0.0
            for k in range(omega.shape[1]):
                g += weight[j, k] * math.sin(ts[t] * omega[j, k] + phase[j, k])
            value = abs(envelope[t] * g)
            if value > largest:
                largest = value
        peak[j] = largest
