"""A reference sampled in task and joint space, checked against the workspace.

:func:`sample_reference` samples a whole reference at once; :class:`ReferenceSampler` samples
one every control period lazily, in blocks, as an episode reaches them (an environment's reset
then costs one small block, and an episode that ends early never samples the rest). Both give
the same numbers and refuse a reference at its earliest sample outside the workspace with the
same message; the lazy one does so when it reaches that block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.references.base import Reference, periods_in
from prs3_env.robot import kinematics
from prs3_env.robot.kinematics import POSE_NAMES, KinematicsError
from prs3_env.robot.kinematics.trajectory import trajectory_geometry, trajectory_rows
from prs3_env.robot.params import RobotParams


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
                     min_conditioning: float = kinematics.DEFAULT_MIN_CONDITIONING
                     ) -> ReferenceSamples:
    """Sample ``reference`` at ``times`` [s] (shape (N,)) and map it to the sliders.

    Checks, vectorised, that every sample is finite and inside the workspace
    (:mod:`prs3_env.robot.kinematics.workspace`: reach, stroke, rod and spherical joint limits,
    conditioning at least ``min_conditioning``, 0 disabling that check). At the earliest
    offending time it raises ``ValueError`` naming the time, the limit and the pose.
    """
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"times must have shape (N,) with N >= 1, got shape {t.shape}")
    arrays = [t.copy(), *_sample(params, reference, t, min_conditioning)]
    for a in arrays:
        a.setflags(write=False)
    return ReferenceSamples(*arrays)


def _sample(params: RobotParams, reference: Reference, t: NDArray[np.float64],
            min_conditioning: float, geometry: NDArray[np.float64] | None = None
            ) -> tuple[NDArray[np.float64], ...]:
    """pose, pose_d, pose_dd, q, qd, qdd at times t, checked (see :func:`sample_reference`).

    The slider motion comes from the compiled pass of
    :func:`~prs3_env.robot.kinematics.trajectory.trajectory_rows`; when it finds a sample not
    clearly inside the workspace, the samples are checked by the workspace's own evaluation
    (which raises, naming the limit) and mapped by :func:`~prs3_env.robot.kinematics.inverse`
    and :func:`~prs3_env.robot.kinematics.joint_rates`.
    """
    pose, pose_d, pose_dd = (np.array(a, dtype=float).reshape(-1, 3)
                             for a in reference.evaluate(t))
    q, qd, qdd = (np.empty_like(pose) for _ in range(3))
    inside = np.empty(len(pose), dtype=bool)
    if geometry is None:
        geometry = trajectory_geometry(params, min_conditioning)
    if trajectory_rows(geometry, pose, pose_d, pose_dd, q, qd, qdd, inside) == 0:
        return pose, pose_d, pose_dd, q, qd, qdd
    _check_finite(t, pose, pose_d, pose_dd)
    _check_workspace(params, t, pose, min_conditioning)
    try:
        q = kinematics.inverse(params, pose, check_stroke=False)
        qd, qdd = kinematics.joint_rates(params, pose, pose_d, pose_dd)
    except KinematicsError as exc:  # not expected after _check_workspace; keep the cause
        raise ValueError(f"reference leaves the workspace: {exc}") from exc
    return pose, pose_d, pose_dd, np.asarray(q), np.asarray(qd), np.asarray(qdd)



class ReferenceSampler:
    """A reference sampled every control period, lazily: rows as they are needed, in blocks.

    Args:
        params: the robot (its workspace).
        reference: the reference.
        period: the sampling period [s]; rows at ``k * period`` for k = 0 ...
            ``floor(duration / period)``.
        min_conditioning: as for :func:`sample_reference`.

    :meth:`ensure` samples blocks until the rows asked for are there: the first block of
    :attr:`FIRST_BLOCK` rows, each next one twice as long, up to :attr:`LARGEST_BLOCK`. The
    arrays ``pose``, ``pose_d``, ``pose_dd``, ``q``, ``qd``, ``qdd`` (shape (rows, 3), units of
    :class:`ReferenceSamples`) hold valid values in their first :attr:`ready` rows. A reference
    leaving the workspace raises ``ValueError`` (naming the time) from the :meth:`ensure` that
    reaches it.
    """

    FIRST_BLOCK = 16
    LARGEST_BLOCK = 512

    def __init__(self, params: RobotParams, reference: Reference, period: float, *,
                 min_conditioning: float = kinematics.DEFAULT_MIN_CONDITIONING,
                 geometry: NDArray[np.float64] | None = None) -> None:
        self.params = params
        self.reference = reference
        self.min_conditioning = min_conditioning
        #: what the compiled pass needs of the robot (made here unless a caller that samples
        #: many references of the robot passes its own)
        self.geometry = (trajectory_geometry(params, min_conditioning) if geometry is None
                         else geometry)
        n = periods_in(reference.duration, period)
        self.times: NDArray[np.float64] = np.arange(n + 1, dtype=np.float64) * period
        self.rows = n + 1
        self.pose, self.pose_d, self.pose_dd, self.q, self.qd, self.qdd = (
            np.empty((self.rows, 3), dtype=np.float64) for _ in range(6))
        self.ready = 0
        self._block = self.FIRST_BLOCK

    def ensure(self, rows: int) -> None:
        """Sample until the first ``rows`` rows (at most all) are ready."""
        while self.ready < min(rows, self.rows):
            start, stop = self.ready, min(self.ready + self._block, self.rows)
            self._block = min(2 * self._block, self.LARGEST_BLOCK)
            values = _sample(self.params, self.reference, self.times[start:stop],
                             self.min_conditioning, self.geometry)
            for store, value in zip((self.pose, self.pose_d, self.pose_dd, self.q, self.qd,
                                     self.qdd), values, strict=True):
                store[start:stop] = value
            self.ready = stop

    def samples(self) -> ReferenceSamples:
        """Every row, as :class:`ReferenceSamples` (read-only copies; samples the rest)."""
        self.ensure(self.rows)
        arrays: list[NDArray[np.float64]] = [
            a.copy() for a in (self.times, self.pose, self.pose_d, self.pose_dd, self.q, self.qd,
                               self.qdd)]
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
    """Raise ValueError at the earliest sample outside the workspace."""
    ev = kinematics.evaluate_workspace(params, pose, min_conditioning)
    outside = np.flatnonzero(~ev.inside())
    if outside.size:
        k = int(outside[np.argmin(t[outside])])
        raise ValueError(f"reference leaves the workspace at t = {t[k]:.3f} s: "
                         f"{ev.reasons(params, k)[0]} {_pose_text(pose[k])}")
