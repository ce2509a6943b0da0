"""The interface of every task-space reference, and the checks its implementations share.

A :class:`Reference` gives the desired task pose ``(z [m], roll [rad], pitch [rad])`` of the
platform (heave of the platform origin above the base plane, X-Y-Z fixed angles, exactly as in
:mod:`prs3_env.robot.kinematics`) and its first and second time derivatives ``[m/s, rad/s]``,
``[m/s^2, rad/s^2]`` at times ``t`` in ``[0, duration]`` seconds. The derivatives are the exact
analytic derivatives of the pose, so a tracking controller may use them as feed-forward.
"""

from __future__ import annotations

import abc
import math
from typing import TYPE_CHECKING, SupportsFloat, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.kinematics import POSE_NAMES

Pose = tuple[float, float, float]
"""A task pose (z [m], roll [rad], pitch [rad])."""

Evaluation = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
"""(pose, pose_d, pose_dd): shapes (3,) for a scalar time, (N, 3) for N times."""

#: Times this far outside ``[0, duration]`` (relative to ``max(1 s, duration)``) are accepted and
#: clipped, so that a time grid accumulated in floating point may end on the duration.
TIME_TOLERANCE = 1e-9

#: Guard added before flooring a duration's periods [periods]: a duration that is a whole
#: number of periods counts them all though ``duration / period`` may come out a few 1e-15 short.
PERIOD_GUARD = 1e-9


def periods_in(duration: float, period: float) -> int:
    """The whole control periods in ``duration`` [s] at ``period`` [s]:
    ``floor(duration / period)`` (a run samples ``k * period`` for k = 0 ... that count)."""
    return int(math.floor(duration / period + PERIOD_GUARD))


class Reference(abc.ABC):
    """A task-space reference: pose, velocity and acceleration at times in ``[0, duration]``.

    Subclasses provide ``duration`` [s] (finite, > 0; a dataclass field or a property) and
    :meth:`evaluate`. ``duration`` is declared here as an attribute rather than an abstract
    property because a dataclass field cannot override a property of its base class.
    """

    if TYPE_CHECKING:
        # To the type checker a read-only property, which a subclass may implement either as a
        # property or as a (frozen) dataclass field; at run time only an annotation.
        @property
        def duration(self) -> float:
            """Length of the reference [s], finite and > 0."""
            raise NotImplementedError
    else:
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
    def _shaped(scalar: bool, pose: NDArray[np.float64], pose_d: NDArray[np.float64],
                pose_dd: NDArray[np.float64]) -> Evaluation:
        if scalar:
            return pose[0], pose_d[0], pose_dd[0]
        return pose, pose_d, pose_dd



# --- validation helpers (for the references' frozen dataclasses) --------------------------------

def field_name(obj: object, fname: str) -> str:
    return f"{type(obj).__name__}.{fname}"


def finite(obj: object, fname: str, value: object) -> float:
    try:
        x = float(cast(SupportsFloat, value))  # anything float() takes; the rest is caught
    except (TypeError, ValueError):
        raise ValueError(f"{field_name(obj, fname)} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{field_name(obj, fname)} must be finite, got {value!r}")
    return x


def positive(obj: object, fname: str, value: object, unit: str) -> float:
    x = finite(obj, fname, value)
    if x <= 0.0:
        raise ValueError(f"{field_name(obj, fname)} must be positive, got {x!r} {unit}")
    return x


def triple(obj: object, fname: str, value: object, *, nonnegative: bool = False,
           positive: bool = False) -> Pose:
    where = field_name(obj, fname)
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.shape != (3,):
        raise ValueError(f"{where} must have three components (heave, roll, pitch), "
                         f"got {value!r}")
    for name, x in zip(POSE_NAMES, arr, strict=True):
        if not math.isfinite(x):
            raise ValueError(f"{where}: {name} must be finite, got {float(x)!r}")
        if nonnegative and x < 0.0:
            raise ValueError(f"{where}: {name} must not be negative, got {float(x)!r}")
        if positive and x <= 0.0:
            raise ValueError(f"{where}: {name} must be positive, got {float(x)!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def quintic(tau: NDArray[np.float64]) -> Evaluation:
    """Minimum-jerk blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] and its derivatives
    ds/dtau, d2s/dtau2 (tau is clipped to [0, 1]: s = 0 before, 1 after, exactly)."""
    tau = np.clip(tau, 0.0, 1.0)
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds

