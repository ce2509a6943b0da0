"""Task-space reference trajectories for tracking and point-to-point control.

A :class:`Reference` gives the desired task pose ``(z [m], roll [rad], pitch [rad])`` of the
platform (heave of the platform origin above the base plane, X-Y-Z fixed angles, exactly as in
:mod:`prs3_env.kinematics`) and its first and second time derivatives ``[m/s, rad/s]``,
``[m/s^2, rad/s^2]`` at times ``t`` in ``[0, duration]`` seconds. The derivatives are the exact
analytic derivatives of the pose, so a tracking controller may use them as feed-forward.

Built-in references (frozen dataclasses, validated on construction with a ``ValueError`` naming
the field):

* :class:`HeaveSine`: the paper's heave sine of Fig. 10 (:func:`paper_fig10_periods`).
* :class:`MultiSine`: one sine per coordinate, for combined motions like the paper's Fig. 7.
* :class:`PointToPoint`: set points joined by quintic (minimum-jerk) blends, then held, as in the
  point-to-point experiments of Fig. 8 / Table 5.
* :class:`RandomSmooth`: random band-limited smooth motions for training, seeded.
* :class:`SampledTable`: a table ``(t, z, roll, pitch)`` (CSV) interpolated by a clamped cubic
  spline.

The references do not need the robot: centres are plain poses; ``about_home(params, ...)`` builds
the sine and random references about ``params.home_pose``. :func:`sample_reference` samples a
reference, maps it to slider positions, velocities and accelerations and checks, vectorised, that
every sample lies inside the robot's workspace.
"""

from __future__ import annotations

import abc
import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from prs3_env import kinematics
from prs3_env.kinematics import POSE_NAMES, KinematicsError
from prs3_env.params import RobotParams

Pose = tuple[float, float, float]
"""A task pose (z [m], roll [rad], pitch [rad])."""

Evaluation = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
"""(pose, pose_d, pose_dd): shapes (3,) for a scalar time, (N, 3) for N times."""

#: Lowest frequency of the components of :class:`RandomSmooth` [Hz].
RANDOM_MIN_FREQUENCY = 0.05
#: Times this far outside ``[0, duration]`` (relative to ``max(1 s, duration)``) are accepted and
#: clipped, so that a time grid accumulated in floating point may end on the duration.
TIME_TOLERANCE = 1e-9
_TABLE_COLUMNS = ("t", "z", "roll", "pitch")
_TABLE_NAMES = ("time", "heave", "roll", "pitch")


# --- the interface ------------------------------------------------------------------------------

class Reference(abc.ABC):
    """A task-space reference: pose, velocity and acceleration at times in ``[0, duration]``.

    Subclasses provide ``duration`` [s] (finite, > 0; a dataclass field or a property) and
    :meth:`evaluate`. ``duration`` is declared here as an attribute rather than an abstract
    property because a dataclass field cannot override a property of its base class.
    """

    duration: float
    """Length of the reference [s], finite and > 0."""

    @abc.abstractmethod
    def evaluate(self, t: ArrayLike) -> Evaluation:
        """Pose ``(z, roll, pitch)`` [m, rad, rad], its rate and its acceleration at time(s) t [s].

        For a scalar t each array has shape (3,); for t of shape (N,) each has shape (N, 3).
        Raises ``ValueError`` naming the time when a time lies outside ``[0, duration]``.
        """

    def initial_pose(self) -> NDArray[np.float64]:
        """The pose at t = 0, shape (3,) [m, rad, rad]."""
        return self.evaluate(0.0)[0]

    # helpers for subclasses ---------------------------------------------------------------------
    def _times(self, t: ArrayLike) -> tuple[NDArray[np.float64], bool]:
        """Times as a 1-D array clipped into ``[0, duration]``, and whether t was a scalar."""
        arr = np.asarray(t, dtype=float)
        if arr.ndim > 1:
            raise ValueError(f"time must be a scalar or have shape (N,), got shape {arr.shape}")
        flat = np.atleast_1d(arr)
        duration = float(self.duration)
        tol = TIME_TOLERANCE * max(1.0, duration)
        bad = ~np.isfinite(flat) | (flat < -tol) | (flat > duration + tol)
        if np.any(bad):
            k = int(np.argmax(bad))
            where = f" (index {k})" if arr.ndim == 1 else ""
            raise ValueError(f"time {float(flat[k])!r} s{where} is outside the reference's "
                             f"time range [0, {duration:g}] s")
        return np.clip(flat, 0.0, duration), arr.ndim == 0

    @staticmethod
    def _shaped(scalar: bool, *arrays: NDArray[np.float64]) -> Evaluation:
        if scalar:
            return tuple(a[0] for a in arrays)
        return arrays


# --- validation helpers -------------------------------------------------------------------------

def _name(obj: object, fname: str) -> str:
    return f"{type(obj).__name__}.{fname}"


def _finite(obj: object, fname: str, value: object) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{_name(obj, fname)} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{_name(obj, fname)} must be finite, got {value!r}")
    return x


def _positive(obj: object, fname: str, value: object, unit: str) -> float:
    x = _finite(obj, fname, value)
    if x <= 0.0:
        raise ValueError(f"{_name(obj, fname)} must be positive, got {x!r} {unit}")
    return x


def _triple(obj: object, fname: str, value: object, *, nonnegative: bool = False,
            positive: bool = False) -> Pose:
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.shape != (3,):
        raise ValueError(f"{_name(obj, fname)} must have three components (heave, roll, pitch), "
                         f"got {value!r}")
    for name, x in zip(POSE_NAMES, arr, strict=True):
        if not math.isfinite(x):
            raise ValueError(f"{_name(obj, fname)}: {name} must be finite, got {float(x)!r}")
        if nonnegative and x < 0.0:
            raise ValueError(f"{_name(obj, fname)}: {name} must not be negative, got {float(x)!r}")
        if positive and x <= 0.0:
            raise ValueError(f"{_name(obj, fname)}: {name} must be positive, got {float(x)!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _quintic(tau: NDArray[np.float64]) -> Evaluation:
    """Minimum-jerk blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] and its derivatives
    ds/dtau, d2s/dtau2 (tau is clipped to [0, 1]: s = 0 before, 1 after, exactly)."""
    tau = np.clip(tau, 0.0, 1.0)
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


# --- sines --------------------------------------------------------------------------------------

def paper_fig10_periods() -> NDArray[np.float64]:
    """The ten heave-sine periods of the paper's Fig. 10 [s], from 1.3 s down to 0.5 s.

    The paper: "10 different values of frequency of this sine reference were considered: from
    1/1.3 sec. until 1/0.5 sec." It does not say how they are spaced; these are evenly spaced
    periods, ``np.linspace(1.3, 0.5, 10)`` (frequencies 0.77 Hz to 2 Hz).
    """
    return np.linspace(1.3, 0.5, 10)


@dataclass(frozen=True)
class HeaveSine(Reference):
    """Heave sine about a centre pose (the paper's Fig. 10 experiment); roll and pitch fixed.

    ``z = center_z + amplitude sin(2 pi t / period + phase)``, ``roll = center_roll``,
    ``pitch = center_pitch``. amplitude [m] >= 0, period [s] > 0, duration [s] > 0, center
    (z [m], roll [rad], pitch [rad]), phase [rad]. With phase 0 the motion starts at the centre
    with its full velocity ``2 pi amplitude / period``, as a sine reference does.
    """

    amplitude: float
    period: float
    duration: float
    center: Pose
    phase: float = 0.0

    def __post_init__(self) -> None:
        amp = _finite(self, "amplitude", self.amplitude)
        if amp < 0.0:
            raise ValueError(f"HeaveSine.amplitude must not be negative, got {amp!r} m")
        object.__setattr__(self, "amplitude", amp)
        object.__setattr__(self, "period", _positive(self, "period", self.period, "s"))
        object.__setattr__(self, "duration", _positive(self, "duration", self.duration, "s"))
        object.__setattr__(self, "center", _triple(self, "center", self.center))
        object.__setattr__(self, "phase", _finite(self, "phase", self.phase))

    @classmethod
    def about_home(cls, params: RobotParams, amplitude: float, period: float, duration: float,
                   phase: float = 0.0) -> HeaveSine:
        """The heave sine about the robot's home pose ``params.home_pose``."""
        return cls(amplitude, period, duration, params.home_pose, phase)

    @property
    def frequency(self) -> float:
        """1 / period [Hz]."""
        return 1.0 / self.period

    def evaluate(self, t: ArrayLike) -> Evaluation:
        ts, scalar = self._times(t)
        w = 2.0 * math.pi / self.period
        arg = w * ts + self.phase
        sin, cos = np.sin(arg), np.cos(arg)
        pose = np.empty((ts.size, 3))
        pose[:] = self.center
        pose[:, 0] += self.amplitude * sin
        vel = np.zeros((ts.size, 3))
        vel[:, 0] = self.amplitude * w * cos
        acc = np.zeros((ts.size, 3))
        acc[:, 0] = -self.amplitude * w * w * sin
        return self._shaped(scalar, pose, vel, acc)


@dataclass(frozen=True)
class MultiSine(Reference):
    """An independent sine on each task coordinate (heave, roll, pitch), e.g. the paper's Fig. 7.

    ``pose_j = center_j + amplitude_j sin(2 pi t / period_j + phase_j)`` for j = heave, roll,
    pitch. center (z [m], roll [rad], pitch [rad]); amplitude [m, rad, rad] >= 0 (0 keeps the
    coordinate at its centre); period [s] > 0 each; phase [rad]; duration [s] > 0.
    """

    center: Pose
    amplitude: Pose
    period: Pose
    phase: Pose
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _triple(self, "center", self.center))
        object.__setattr__(self, "amplitude",
                           _triple(self, "amplitude", self.amplitude, nonnegative=True))
        object.__setattr__(self, "period", _triple(self, "period", self.period, positive=True))
        object.__setattr__(self, "phase", _triple(self, "phase", self.phase))
        object.__setattr__(self, "duration", _positive(self, "duration", self.duration, "s"))

    @classmethod
    def about_home(cls, params: RobotParams, amplitude: ArrayLike, period: ArrayLike,
                   phase: ArrayLike, duration: float) -> MultiSine:
        """The sines about the robot's home pose ``params.home_pose``."""
        return cls(params.home_pose, amplitude, period, phase, duration)

    def evaluate(self, t: ArrayLike) -> Evaluation:
        ts, scalar = self._times(t)
        amp = np.asarray(self.amplitude)
        w = 2.0 * math.pi / np.asarray(self.period)
        arg = ts[:, None] * w + np.asarray(self.phase)
        sin, cos = np.sin(arg), np.cos(arg)
        pose = np.asarray(self.center) + amp * sin
        vel = amp * w * cos
        acc = -amp * w * w * sin
        return self._shaped(scalar, pose, vel, acc)


# --- point to point -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Segment:
    """One set point of a :class:`PointToPoint` sequence.

    The reference moves from ``origin`` to ``target`` (poses, m and rad) over
    ``[t_start, t_reached]`` by a quintic blend and holds ``target`` over ``[t_reached, t_end]``
    (times in s from the start of the reference). ``target`` is commanded from ``t_start`` on.
    """

    index: int
    origin: Pose
    target: Pose
    t_start: float
    t_reached: float
    t_end: float


@dataclass(frozen=True)
class PointToPoint(Reference):
    """A sequence of set points joined by minimum-jerk blends (the paper's Fig. 8, Table 5).

    Starting at ``start`` (default: the first pose), segment k moves to ``poses[k]`` by the
    quintic ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (zero velocity and acceleration at both
    ends) over ``transition`` seconds, then holds it exactly for ``hold`` seconds (one value for
    every point, or one per point). When the start equals the first pose the first transition
    is a rest. ``duration = sum over k of (transition + hold_k)``. With ``transition = 0`` the
    set points are steps, as for regulation: each is commanded from its switching time on, with
    zero reference velocity and acceleration (the pose at t = 0 is then the first set point).

    poses: (M, 3) set points (z [m], roll [rad], pitch [rad]), M >= 1; hold [s] >= 0;
    transition [s] >= 0; start: a pose or None.
    """

    poses: tuple[Pose, ...]
    hold: float | tuple[float, ...]
    transition: float
    start: Pose | None = None
    _segments: tuple[Segment, ...] = field(init=False, repr=False, compare=False)
    _t_start: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _origins: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _targets: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        arr = np.asarray(self.poses, dtype=float)
        if arr.ndim == 1 and arr.shape == (3,):
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 1:
            raise ValueError("PointToPoint.poses must be a sequence of at least one pose "
                             f"(z, roll, pitch), got shape {arr.shape}")
        poses = tuple(_triple(self, f"poses[{k}]", p) for k, p in enumerate(arr))
        object.__setattr__(self, "poses", poses)
        if np.ndim(self.hold) == 0:
            hold: float | tuple[float, ...] = _finite(self, "hold", self.hold)
            holds = [hold] * len(poses)
        else:
            holds = [_finite(self, f"hold[{k}]", h) for k, h in enumerate(self.hold)]
            if len(holds) != len(poses):
                raise ValueError(f"PointToPoint.hold has {len(holds)} values for {len(poses)} "
                                 "set points")
            hold = tuple(holds)
        for k, h in enumerate(holds):
            if h < 0.0:
                fname = "hold" if np.ndim(self.hold) == 0 else f"hold[{k}]"
                raise ValueError(f"PointToPoint.{fname} must not be negative, got {h!r} s")
        object.__setattr__(self, "hold", hold)
        transition = _finite(self, "transition", self.transition)
        if transition < 0.0:
            raise ValueError(f"PointToPoint.transition must not be negative, got {transition!r} s")
        object.__setattr__(self, "transition", transition)
        if self.start is not None:
            object.__setattr__(self, "start", _triple(self, "start", self.start))
        origin = self.start if self.start is not None else poses[0]
        segments = []
        t = 0.0
        for k, target in enumerate(poses):
            segments.append(Segment(k, origin, target, t, t + transition,
                                    t + transition + holds[k]))
            t += transition + holds[k]
            origin = target
        object.__setattr__(self, "_segments", tuple(segments))
        object.__setattr__(self, "_t_start", np.array([s.t_start for s in segments]))
        object.__setattr__(self, "_origins", np.array([s.origin for s in segments]))
        object.__setattr__(self, "_targets", np.array([s.target for s in segments]))

    @property
    def duration(self) -> float:
        return self._segments[-1].t_end

    @property
    def start_pose(self) -> NDArray[np.float64]:
        """The pose at t = 0, shape (3,)."""
        return self._origins[0].copy()

    @property
    def set_points(self) -> NDArray[np.float64]:
        """The set points, shape (M, 3) [m, rad, rad]."""
        return self._targets.copy()

    @property
    def segments(self) -> tuple[Segment, ...]:
        """One :class:`Segment` per set point, in order."""
        return self._segments

    @property
    def switching_times(self) -> NDArray[np.float64]:
        """Times at which each set point starts being commanded [s], shape (M,); the first is 0."""
        return self._t_start.copy()

    def segment_index(self, t: ArrayLike) -> NDArray[np.intp] | int:
        """Index of the segment (set point) commanded at time(s) t [s].

        Segment k covers ``[t_start_k, t_start_{k+1})``; the last one also covers the duration.
        """
        ts, scalar = self._times(t)
        idx = self._index(ts)
        return int(idx[0]) if scalar else idx

    def target_at(self, t: ArrayLike) -> NDArray[np.float64]:
        """The set point commanded at time(s) t [s]: shape (3,) for a scalar t, (N, 3) for N."""
        ts, scalar = self._times(t)
        out = self._targets[self._index(ts)]
        return out[0] if scalar else out

    def _index(self, ts: NDArray[np.float64]) -> NDArray[np.intp]:
        idx = np.searchsorted(self._t_start, ts, side="right") - 1
        return np.clip(idx, 0, len(self._segments) - 1)

    def evaluate(self, t: ArrayLike) -> Evaluation:
        ts, scalar = self._times(t)
        idx = self._index(ts)
        origin, target = self._origins[idx], self._targets[idx]
        if self.transition == 0.0:  # steps: each set point is commanded from its t_start on
            zeros = np.zeros_like(target)
            return self._shaped(scalar, target.copy(), zeros, zeros.copy())
        tau = (ts - self._t_start[idx]) / self.transition
        s, ds, dds = (x[:, None] for x in _quintic(tau))
        # origin (1 - s) + target s is exactly the origin at s = 0 and the target at s = 1.
        pose = origin * (1.0 - s) + target * s
        delta = target - origin
        vel = delta * (ds / self.transition)
        acc = delta * (dds / self.transition**2)
        return self._shaped(scalar, pose, vel, acc)


# --- random smooth ------------------------------------------------------------------------------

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
        object.__setattr__(self, "center", _triple(self, "center", self.center))
        object.__setattr__(self, "amplitude",
                           _triple(self, "amplitude", self.amplitude, nonnegative=True))
        bandwidth = _finite(self, "bandwidth", self.bandwidth)
        if bandwidth <= RANDOM_MIN_FREQUENCY:
            raise ValueError(f"RandomSmooth.bandwidth must exceed {RANDOM_MIN_FREQUENCY} Hz, "
                             f"got {bandwidth!r} Hz")
        object.__setattr__(self, "bandwidth", bandwidth)
        duration = _positive(self, "duration", self.duration, "s")
        object.__setattr__(self, "duration", duration)
        for fname in ("seed", "n_components"):
            value = getattr(self, fname)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"RandomSmooth.{fname} must be an integer, got {value!r}")
            if value < (0 if fname == "seed" else 1):
                raise ValueError(f"RandomSmooth.{fname} must be "
                                 f"{'>= 0' if fname == 'seed' else '>= 1'}, got {value!r}")
            object.__setattr__(self, fname, int(value))
        fade = _positive(self, "fade_in", self.fade_in, "s")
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
        return cls(params.home_pose, amplitude, bandwidth, duration, seed,
                   n_components, fade_in)

    def _peak_bound(self) -> NDArray[np.float64]:
        """Upper bound of max |e(t) g_j(t)| over [0, duration] for the unscaled weights, (3,)."""
        dt = min(0.02 / self.bandwidth, self.fade_in / 50.0)
        n = int(math.ceil(self.duration / dt)) + 1
        grid = np.linspace(0.0, self.duration, n)
        dt = self.duration / (n - 1)
        peak = np.zeros(3)
        for start in range(0, n, 20000):
            dev = self._deviation(grid[start:start + 20000])[0]
            peak = np.maximum(peak, np.max(np.abs(dev), axis=0))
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
        e0, e1, e2 = _quintic(ts / self.fade_in)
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


# --- sampled table ------------------------------------------------------------------------------

class _TableRowError(ValueError):
    """A bad row of a :class:`SampledTable`; ``row`` is its index (0 = first data row)."""

    def __init__(self, row: int, message: str) -> None:
        super().__init__(message)
        self.row = row


@dataclass(frozen=True, eq=False)
class SampledTable(Reference):
    """A tabulated reference: rows ``(t [s], z [m], roll [rad], pitch [rad])``, splined.

    Each coordinate is interpolated by ``scipy.interpolate.CubicSpline`` with
    ``bc_type="clamped"``: zero velocity at the first and last sample, so the table starts and
    ends at rest, and pose, velocity and acceleration are consistent (C2). The spline passes
    through every sample exactly. Times must start at exactly 0 (no shifting) and increase
    strictly; all values must be finite; at least two rows. Errors name the row (0 = first row)
    and the column. ``rows`` is stored as a read-only (M, 4) array; tables compare by identity.
    """

    rows: NDArray[np.float64]
    _spline: CubicSpline = field(init=False, repr=False)

    def __post_init__(self) -> None:
        try:
            arr = np.array(self.rows, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"SampledTable.rows must be numbers: {exc}") from None
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise ValueError("SampledTable.rows must have shape (M, 4): columns t [s], z [m], "
                             f"roll [rad], pitch [rad]; got shape {arr.shape}")
        if len(arr) < 2:
            raise ValueError(f"SampledTable.rows has {len(arr)} row(s); at least 2 are needed")
        bad = ~np.isfinite(arr)
        if np.any(bad):
            r, c = (int(x) for x in np.argwhere(bad)[0])
            raise _TableRowError(
                r, f"SampledTable: row {r}, {_TABLE_NAMES[c]} is {float(arr[r, c])!r}")
        if arr[0, 0] != 0.0:
            raise _TableRowError(
                0, f"SampledTable: row 0: time {float(arr[0, 0])!r} s must be 0 "
                   "(a table starts at t = 0)")
        steps = np.diff(arr[:, 0])
        if np.any(steps <= 0.0):
            r = int(np.argmax(steps <= 0.0)) + 1
            raise _TableRowError(
                r, f"SampledTable: row {r}: time {float(arr[r, 0])!r} is not after "
                   f"the previous {float(arr[r - 1, 0])!r}")
        arr.setflags(write=False)
        object.__setattr__(self, "rows", arr)
        object.__setattr__(self, "_spline",
                           CubicSpline(arr[:, 0], arr[:, 1:], axis=0, bc_type="clamped"))

    @property
    def duration(self) -> float:
        return float(self.rows[-1, 0])

    @property
    def times(self) -> NDArray[np.float64]:
        """Sample times [s], shape (M,)."""
        return self.rows[:, 0].copy()

    @property
    def poses(self) -> NDArray[np.float64]:
        """Sampled poses [m, rad, rad], shape (M, 3)."""
        return self.rows[:, 1:].copy()

    def evaluate(self, t: ArrayLike) -> Evaluation:
        ts, scalar = self._times(t)
        spline = self._spline
        return self._shaped(scalar, spline(ts), spline(ts, 1), spline(ts, 2))

    @classmethod
    def from_csv(cls, path: str | Path) -> SampledTable:
        """Read a comma-separated table with columns t, z, roll, pitch in SI units.

        One header line is allowed (column names ``t``/``time``, ``z``/``heave``, ``roll``,
        ``pitch``, in that order, optionally followed by a unit in brackets, e.g. ``t [s]``);
        blank lines and lines starting with ``#`` are skipped. Errors name the file and line.
        """
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ValueError(f"cannot read reference table {path}: {exc}") from exc
        rows: list[list[float]] = []
        lines: list[int] = []
        header_seen = False
        for lineno, fields in enumerate(csv.reader(io.StringIO(text)), start=1):
            if not fields or not "".join(fields).strip() or fields[0].lstrip().startswith("#"):
                continue
            if len(fields) != 4:
                raise ValueError(f"{path}, line {lineno}: expected 4 comma-separated columns "
                                 f"(t, z, roll, pitch), got {len(fields)}")
            try:
                rows.append([float(x) for x in fields])
            except ValueError:
                if rows or header_seen:
                    raise ValueError(f"{path}, line {lineno}: not a number in "
                                     f"{','.join(fields)!r}") from None
                _check_header(path, lineno, fields)
                header_seen = True
                continue
            lines.append(lineno)
        try:
            return cls(np.array(rows, dtype=float).reshape(-1, 4))
        except _TableRowError as exc:
            raise ValueError(f"{path}, line {lines[exc.row]}: {exc}") from None
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def to_csv(self, path: str | Path) -> None:
        """Write the table as CSV with a header line; :meth:`from_csv` reads it back exactly."""
        out = [",".join(_TABLE_COLUMNS)]
        out += [",".join(repr(float(x)) for x in row) for row in self.rows]
        Path(path).write_text("\n".join(out) + "\n")


def _check_header(path: Path, lineno: int, fields: list[str]) -> None:
    allowed = ({"t", "time"}, {"z", "heave"}, {"roll"}, {"pitch"})
    for k, (name, ok) in enumerate(zip(fields, allowed, strict=True)):
        bare = name.split("[")[0].strip().lower()
        if bare not in ok:
            raise ValueError(f"{path}, line {lineno}: column {k} of the header is {name!r}; "
                             f"expected {_TABLE_COLUMNS[k]!r} (columns t, z, roll, pitch)")


# --- sampling in joint space --------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ReferenceSamples:
    """A reference sampled at times t, in task and joint space (read-only arrays).

    t [s], shape (N,); pose, pose_d, pose_dd: task pose (z, roll, pitch) [m, rad], its rate and
    acceleration, shape (N, 3); q, qd, qdd: slider positions [m], velocities [m/s] and
    accelerations [m/s^2], shape (N, 3) (leg 0, 1, 2; ``qd = J pose_d``,
    ``qdd = J pose_dd + Jd pose_d``).
    """

    t: NDArray[np.float64]
    pose: NDArray[np.float64]
    pose_d: NDArray[np.float64]
    pose_dd: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.t)


def sample_reference(params: RobotParams, reference: Reference, times: ArrayLike, *,
                     min_conditioning: float = 0.05) -> ReferenceSamples:
    """Sample ``reference`` at ``times`` [s] (shape (N,)) and map it to the sliders.

    Checks, vectorised, that every sample is finite and inside the workspace, the same limits as
    :func:`prs3_env.kinematics.workspace_check`: every rod reaches its sphere; sliders inside
    ``[slider_min, slider_max]``; rod elevations inside ``[rod_elevation_min,
    rod_elevation_max]``; the angle between each rod and the platform normal at most
    ``spherical_joint_max_angle``; conditioning ``1 / cond(J diag(1, 1/h, 1/h))`` at least
    ``min_conditioning`` (0 disables this check). At the earliest offending time it raises
    ``ValueError`` naming the time, the limit and the pose.
    """
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must have shape (N,) with N >= 1, got shape {t.shape}")
    pose, pose_d, pose_dd = (np.array(a, dtype=float).reshape(-1, 3)
                             for a in reference.evaluate(t))
    _check_finite(t, pose, pose_d, pose_dd)
    _check_workspace(params, t, pose, min_conditioning)
    try:
        q = kinematics.inverse(params, pose, check_stroke=False)
        qd, qdd = kinematics.joint_rates(params, pose, pose_d, pose_dd)
    except KinematicsError as exc:  # not expected after _check_workspace; keep the cause
        raise ValueError(f"reference leaves the workspace: {exc}") from exc
    arrays = [t.copy(), pose, pose_d, pose_dd, np.asarray(q), np.asarray(qd), np.asarray(qdd)]
    for a in arrays:
        a.setflags(write=False)
    return ReferenceSamples(*arrays)


def _pose_text(pose: NDArray[np.float64]) -> str:
    return (f"(pose: heave {pose[0]:.4f} m, roll {pose[1]:.4f} rad, "
            f"pitch {pose[2]:.4f} rad)")


def _check_finite(t: NDArray, pose: NDArray, pose_d: NDArray, pose_dd: NDArray) -> None:
    first: tuple[float, str] | None = None
    for arr, what in ((pose, ""), (pose_d, " rate"), (pose_dd, " acceleration")):
        bad = ~np.isfinite(arr)
        if np.any(bad):
            rows = np.flatnonzero(bad.any(axis=1))
            k = int(rows[np.argmin(t[rows])])
            col = int(np.argmax(bad[k]))
            text = f"{POSE_NAMES[col]}{what} is {float(arr[k, col])!r}"
            if first is None or t[k] < first[0]:
                first = (float(t[k]), text)
    if first is not None:
        raise ValueError(f"reference is not finite at t = {first[0]:.3f} s: {first[1]}")


def _check_workspace(params: RobotParams, t: NDArray, pose: NDArray,
                     min_conditioning: float) -> None:
    """Raise ValueError at the earliest sample outside the workspace (vectorised)."""
    n = len(t)
    u, _ = kinematics.leg_frames(params)
    spheres = kinematics.sphere_centres(params, pose)                       # (N, 3, 3)
    w = np.einsum("nij,ij->ni", spheres, u) - params.base_radius
    unreachable = params.rod_length**2 - w * w <= 0.0                       # (N, 3)
    ok = ~unreachable.any(axis=1)
    # Violation codes per sample, in order of precedence: first failing check, and its leg.
    code = np.full(n, -1)
    leg = np.zeros(n, dtype=int)
    value = np.zeros(n)
    code[~ok] = 0
    leg[~ok] = np.argmax(unreachable[~ok], axis=1)
    value[~ok] = np.abs(w[~ok, leg[~ok]])
    idx = np.flatnonzero(ok)
    if idx.size:
        p = pose[idx]
        q = kinematics.inverse(params, p, check_stroke=False)
        psi = kinematics.rod_elevations(params, p)
        normal = kinematics.full_pose(params, p).rotation[:, :, 2]          # (n, 3)
        cos_angle = (-np.cos(psi) * (normal @ u.T) + np.sin(psi) * normal[:, 2:3])
        sph = np.arccos(np.clip(cos_angle, -1.0, 1.0))
        checks = [
            (1, q < params.slider_min, q),
            (2, q > params.slider_max, q),
            (3, psi < params.rod_elevation_min, psi),
            (4, psi > params.rod_elevation_max, psi),
            (5, sph > params.spherical_joint_max_angle, sph),
        ]
        if min_conditioning > 0.0:
            hinv = 1.0 / params.platform_radius
            jac = kinematics.jacobian(params, p) * np.array([1.0, hinv, hinv])
            sv = np.linalg.svd(jac, compute_uv=False)
            cond = np.divide(sv[:, -1], sv[:, 0], out=np.zeros(len(p)), where=sv[:, 0] > 0)
            low = cond < min_conditioning
            checks.append((6, np.repeat(low[:, None], 3, axis=1), np.repeat(cond[:, None], 3, 1)))
        for c, bad, val in reversed(checks):   # reversed: earlier checks take precedence
            rows = np.flatnonzero(bad.any(axis=1))
            legs = np.argmax(bad[rows], axis=1)
            code[idx[rows]] = c
            leg[idx[rows]] = legs
            value[idx[rows]] = val[rows, legs]
    failing = np.flatnonzero(code >= 0)
    if failing.size == 0:
        return
    k = int(failing[np.argmin(t[failing])])
    i, x = int(leg[k]), float(value[k])
    lo, hi = params.slider_min, params.slider_max
    reasons = {
        0: f"rod {i} cannot reach its sphere: sphere {i} lies {x:.4f} m from guide {i} "
           f"horizontally, more than the rod length {params.rod_length:.4g} m",
        1: f"slider {i} at {x:.4f} m is below its stroke [{lo:.4g}, {hi:.4g}] m",
        2: f"slider {i} at {x:.4f} m is above its stroke [{lo:.4g}, {hi:.4g}] m",
        3: f"rod {i} elevation {x:.4f} rad is below its joint limit rod_elevation_min "
           f"{params.rod_elevation_min:.4f} rad",
        4: f"rod {i} elevation {x:.4f} rad is above its joint limit rod_elevation_max "
           f"{params.rod_elevation_max:.4f} rad",
        5: f"spherical joint {i} at {x:.4f} rad exceeds its limit spherical_joint_max_angle "
           f"{params.spherical_joint_max_angle:.4f} rad",
        6: f"near a singularity: conditioning {x:.3g} is below {min_conditioning:g}",
    }
    raise ValueError(f"reference leaves the workspace at t = {t[k]:.3f} s: "
                     f"{reasons[int(code[k])]} {_pose_text(pose[k])}")


__all__ = [
    "HeaveSine",
    "MultiSine",
    "PointToPoint",
    "RandomSmooth",
    "Reference",
    "ReferenceSamples",
    "SampledTable",
    "Segment",
    "paper_fig10_periods",
    "sample_reference",
]
