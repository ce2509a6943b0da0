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
    most ``amplitude_j`` (within 1 % of it: 0.65 % below at worst over 300 seeds at 0.3-2 Hz): the
    peak is found on a fine grid and raised by a bound on the error of the grid
    (``max |d''| dt^2 / 8``) and of the compiled sum's rounding.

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
        """Upper bound of max |e(t) g_j(t)| over [0, duration] for the weights, (3,)
        (:func:`_peak_bound_of`)."""
        peak = np.empty(3)
        _peak_bound_of(self.duration, self.bandwidth, self.fade_in, self._omega, self._phase,
                       self._weight, peak)
        return peak

    def _deviation(self, ts: NDArray[np.float64]) -> Evaluation:
        out = np.empty((3, ts.shape[0], 3))
        _deviation_rows(np.ascontiguousarray(ts, dtype=np.float64), self.fade_in, self._omega,
                        self._phase, self._weight, out)
        return out[0], out[1], out[2]

    @property
    def frequencies(self) -> NDArray[np.float64]:
        """Frequencies of the components [Hz], shape (3, n_components) (heave, roll, pitch)."""
        return self._omega / (2.0 * math.pi)

    def evaluate(self, t: ArrayLike) -> Evaluation:
        ts, scalar = self._times(t)
        dev, vel, acc = self._deviation(ts)
        return self._shaped(scalar, np.asarray(self.center) + dev, vel, acc)



#: Grid points between exact evaluations of the sines in :func:`_largest_deviation`.
RESYNC = 64
#: Bound on the relative rounding of the rotated sines of :func:`_largest_deviation` (at most
#: :data:`RESYNC` rotations of a few ulps each, 1.1e-16), times the sum of the |weights|.
ROUNDING_ALLOWANCE = 1e-12


@jit
def _peak_bound_of(duration, bandwidth, fade_in, omega, phase, weight,
                   peak):  # pragma: no cover
    """Upper bound of ``max |e(t) g_j(t)|`` over [0, ``duration``] into ``peak`` (3,): the
    largest value on a uniform grid of spacing ``dt <= min(0.02 / bandwidth, fade_in / 50)``
    (:func:`_largest_deviation`), raised by the grid's error bound ``max |(e g_j)''| dt^2 / 8``
    and by the rounding allowance of the rotated sines (:data:`ROUNDING_ALLOWANCE`).

    ``|(e g)''| <= |e''| sum w + 2 |e'| sum w omega + sum w omega^2``, with the quintic's
    ``max |e'| = 1.875 / fade_in`` and ``max |e''| = (10 / sqrt 3) / fade_in^2``."""
    dt = min(0.02 / bandwidth, fade_in / 50.0)
    n = int(math.ceil(duration / dt)) + 1
    dt = duration / (n - 1)
    _largest_deviation(n, dt, fade_in, omega, phase, weight, peak)
    e1, e2 = 1.875 / fade_in, (10.0 / math.sqrt(3.0)) / fade_in**2
    for j in range(3):
        s0 = s1 = s2 = 0.0
        for k in range(omega.shape[1]):
            w, om = abs(weight[j, k]), omega[j, k]
            s0 += w
            s1 += w * om
            s2 += w * om * om
        peak[j] += (e2 * s0 + 2.0 * e1 * s1 + s2) * dt * dt / 8.0 + ROUNDING_ALLOWANCE * s0


@jit
def _largest_deviation(n, dt, fade_in, omega, phase, weight, peak):  # pragma: no cover
    """``max |e(t) g_j(t)|`` over the grid ``t = i dt``, i < n, into ``peak`` (3,), compiled.

    ``g_j(t) = sum_k w_jk sin(omega_jk t + phase_jk)`` and ``e`` the fade-in envelope. The sines
    are advanced along the grid by a rotation (sin and cos of ``omega dt``) and evaluated exactly
    every :data:`RESYNC` points, so that their rounding stays under ``RESYNC`` rotations' worth
    (:data:`ROUNDING_ALLOWANCE`). The components of a coordinate advance side by side (their
    rotations are independent, which the processor overlaps: all 3 x K of them at each point);
    no array of the grid's size."""
    n_comp = omega.shape[1]
    sin, cos = np.empty((3, n_comp)), np.empty((3, n_comp))
    step_sin, step_cos = np.empty((3, n_comp)), np.empty((3, n_comp))
    for j in range(3):
        peak[j] = 0.0
        for k in range(n_comp):
            step_sin[j, k], step_cos[j, k] = math.sin(omega[j, k] * dt), math.cos(omega[j, k] * dt)
    for start in range(0, n, RESYNC):
        for j in range(3):
            for k in range(n_comp):
                arg = omega[j, k] * (start * dt) + phase[j, k]
                sin[j, k], cos[j, k] = math.sin(arg), math.cos(arg)
        for i in range(start, min(start + RESYNC, n)):
            tau = min(i * dt / fade_in, 1.0)
            envelope = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
            for j in range(3):
                g = 0.0
                for k in range(n_comp):
                    s, c = sin[j, k], cos[j, k]
                    g += weight[j, k] * s
                    sin[j, k] = s * step_cos[j, k] + c * step_sin[j, k]
                    cos[j, k] = c * step_cos[j, k] - s * step_sin[j, k]
                value = abs(envelope * g)
                if value > peak[j]:
                    peak[j] = value


@jit
def _deviation_rows(ts, fade_in, omega, phase, weight, out):  # pragma: no cover
    """The deviation ``d = e g``, its rate and acceleration at the times ``ts`` into
    ``out[0]``, ``out[1]``, ``out[2]`` (each (N, 3)), compiled; ``e`` the fade-in envelope
    (:func:`~prs3_env.references.base.quintic` of ``t / fade_in``)."""
    for i in range(ts.shape[0]):
        t = ts[i]
        tau = min(max(t / fade_in, 0.0), 1.0)
        t2 = tau * tau
        e0 = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        e1 = 30.0 * t2 * (1.0 - tau) ** 2 / fade_in
        e2 = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (fade_in * fade_in)
        for j in range(3):
            g0 = g1 = g2 = 0.0
            for k in range(omega.shape[1]):
                w, om = weight[j, k], omega[j, k]
                arg = t * om + phase[j, k]
                sn, cs = math.sin(arg), math.cos(arg)
                g0 += w * sn
                g1 += w * om * cs
                g2 -= w * om * om * sn
            out[0, i, j] = e0 * g0
            out[1, i, j] = e1 * g0 + e0 * g1
            out[2, i, j] = e2 * g0 + 2.0 * e1 * g1 + e0 * g2
