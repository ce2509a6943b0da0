"""The observation: what the real robot's encoders give, plus the reference, scaled for learning.

One implementation, shared by the Gymnasium environments and the hardware bridge:

* :class:`VelocityEstimator`: slider velocities from filtered differences of encoder positions.
* :class:`ObsLayout`: the named fields of the flat observation vector, their units, offsets and
  scales, so that controllers read ``layout.get(obs, "q_error")`` in SI units instead of magic
  indices.
* :class:`ObservationBuilder`: measured slider positions + reference samples + last action ->
  observation vector (float32), with the velocity estimate and forward kinematics inside.

Every field is stored as ``(value - offset) / scale`` so that its typical range is about [-1, 1].

The arithmetic of an observation (the velocity update, the forward kinematics, the fields) is
one compiled function, :func:`observe_into`, working on a builder's state and reference rows as
arrays: the builder calls it for one observation, the environments' compiled step for many
(``prs3_env.envs``), so both give the very same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import kinematics
from prs3_env.robot.compiled import jit
from prs3_env.robot.kinematics.forward import (
    ELEVATION_STATE,
    SOLVED,
    TRACKING_GEOMETRY,
    tracking_failure,
    tracking_solve,
)
from prs3_env.robot.params import RobotParams

DEFAULT_PREVIEW = (1, 2, 5, 10)  # control periods ahead: 10, 20, 50, 100 ms
LAYOUT_SCHEMA = "prs3-obs-layout/1"


class VelocityEstimator:
    """Slider velocities [m/s] from encoder positions: first-order low-pass of differences.

    ``v_k = a v_{k-1} + (1 - a) (q_k - q_{k-1}) / dt`` with ``a = exp(-2 pi f_c dt)``. With the
    default 20 Hz cut-off at dt = 10 ms (a = 0.285), white position noise such as the encoder's
    quantisation (0.25 mm/s steps in a plain difference for 2.5 um counts) comes out with
    ``(1 - a) / sqrt(1 + a)`` = 63 % of the plain difference's RMS, while the estimate lags a
    real motion by a / (1 - a) = 0.4 periods more than a plain difference: 4 ms, 9 ms in all
    with the difference's half period. ``cutoff_hz = math.inf`` gives the plain difference
    (``a = 0``: 5 ms of lag, the quantisation steps unfiltered).
    The hardware bridge uses this very class; its update is :func:`velocity_update`.

    ``state`` (optional): the array holding the estimator's :data:`VELOCITY_STATE` values (the
    last positions [m], then the estimate [m/s]), such as a part of a builder's state.
    """

    def __init__(self, dt: float, cutoff_hz: float = 20.0,
                 state: NDArray[np.float64] | None = None) -> None:
        if not (dt > 0.0 and cutoff_hz > 0.0):
            raise ValueError(f"VelocityEstimator needs dt > 0 and cutoff_hz > 0 (the "
                             f"environments' velocity_cutoff_hz [Hz]; math.inf for the plain "
                             f"backward difference), got {dt}, {cutoff_hz}")
        self.dt = dt
        self.cutoff_hz = cutoff_hz
        self.alpha = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        self.gain = (1.0 - self.alpha) / dt
        self.state = np.zeros(VELOCITY_STATE) if state is None else state

    def reset(self, q: ArrayLike, qd: ArrayLike | None = None) -> None:
        """Start from positions q [m] (and a known velocity, default rest)."""
        self.state[VEL_Q:VEL_Q + 3] = np.asarray(q, dtype=float)
        self.state[VEL_V:VEL_V + 3] = 0.0 if qd is None else np.asarray(qd, dtype=float)

    @property
    def position(self) -> NDArray:
        """The last positions given [m]."""
        return self.state[VEL_Q:VEL_Q + 3].copy()

    @property
    def estimate(self) -> NDArray:
        """The velocity estimate [m/s]."""
        return self.state[VEL_V:VEL_V + 3].copy()

    def update(self, q: ArrayLike) -> NDArray:
        """New positions q [m] one period later; returns the velocity estimate [m/s]."""
        velocity_update(self.alpha, self.gain, self.state, np.asarray(q, dtype=float))
        return self.estimate


@dataclass(frozen=True)
class ObsField:
    """One named field of the observation: ``obs[start:start+size] * scale + offset`` is SI."""

    name: str
    start: int
    size: int
    unit: str
    offset: NDArray
    scale: NDArray
    doc: str

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


class ObsLayout:
    """Named fields of the flat observation vector (see :meth:`table` for the layout).

    ``get(obs, name)`` decodes a field into SI units (works on one observation or a batch).
    """

    def __init__(self, params: RobotParams, preview: tuple[int, ...] = DEFAULT_PREVIEW) -> None:
        if any(int(k) != k or k < 1 for k in preview):
            raise ValueError(f"preview must list positive whole control periods, got {preview}")
        self.preview = tuple(int(k) for k in preview)
        home = np.array(params.home_pose)
        q_home = np.full(3, params.home_slider_position)
        half = params.stroke / 2.0
        pose_scale = np.array([half, 0.5, 0.5])
        pose_err_scale = np.array([0.01, 0.05, 0.05])
        zeros = np.zeros(3)
        n_prev = len(self.preview)
        specs = [
            ("q", 3, "m", q_home, np.full(3, half), "slider positions from the encoders"),
            ("qd", 3, "m/s", zeros, np.full(3, 0.5),
             "slider velocities, filtered differences of encoder positions"),
            ("pose", 3, "m, rad, rad", home, pose_scale,
             "task pose (heave, roll, pitch) by forward kinematics of the encoder positions"),
            ("q_ref", 3, "m", q_home, np.full(3, half), "reference slider positions now"),
            ("qd_ref", 3, "m/s", zeros, np.full(3, 0.5), "reference slider velocities now"),
            ("qdd_ref", 3, "m/s^2", zeros, np.full(3, 10.0),
             "reference slider accelerations now"),
            ("pose_ref", 3, "m, rad, rad", home, pose_scale, "reference task pose now"),
            ("q_ref_preview", 3 * n_prev, "m", np.tile(q_home, n_prev),
             np.full(3 * n_prev, half),
             f"reference slider positions {', '.join(str(k) for k in self.preview)} periods "
             "ahead (3 values each)"),
            ("pose_ref_preview", 3 * n_prev, "m, rad, rad", np.tile(home, n_prev),
             np.tile(pose_scale, n_prev), "reference task poses at the same preview times"),
            ("q_error", 3, "m", zeros, np.full(3, 0.01), "q - q_ref"),
            ("qd_error", 3, "m/s", zeros, np.full(3, 0.1), "qd - qd_ref"),
            ("pose_error", 3, "m, rad, rad", zeros, pose_err_scale, "pose - pose_ref"),
            ("last_action", 3, "V", zeros, np.full(3, params.dac_range),
             "voltages the DAC applied last period"),
        ]
        fields, start = [], 0
        for name, size, unit, offset, scale, doc in specs:
            fields.append(ObsField(name, start, size, unit, np.asarray(offset, float),
                                   np.asarray(scale, float), doc))
            start += size
        self.fields: tuple[ObsField, ...] = tuple(fields)
        self.size = start
        self._by_name = {f.name: f for f in fields}
        self.offset = np.concatenate([f.offset for f in fields])
        self.scale = np.concatenate([f.scale for f in fields])

    def field(self, name: str) -> ObsField:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no observation field {name!r}; fields: "
                           f"{[f.name for f in self.fields]}") from None

    def slice(self, name: str) -> slice:
        return self.field(name).slice

    def get(self, obs: ArrayLike, name: str) -> NDArray[np.float64]:
        """The field ``name`` of one observation (or a batch, last axis) in SI units."""
        f = self.field(name)
        return np.asarray(obs, dtype=float)[..., f.slice] * f.scale + f.offset

    def decode(self, obs: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Every field in SI units."""
        return {f.name: self.get(obs, f.name) for f in self.fields}

    def encode(self, values: dict[str, ArrayLike]) -> NDArray[np.float32]:
        """Inverse of :meth:`decode` (every field required)."""
        raw = np.concatenate([np.asarray(values[f.name], dtype=float).ravel()
                              for f in self.fields])
        return ((raw - self.offset) / self.scale).astype(np.float32)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObsLayout):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((self.preview, self.size))

    def to_dict(self) -> dict:
        """The layout as plain data (JSON-ready): schema, preview and every field's name, place,
        unit, offset and scale. Agent files store it; :meth:`from_dict` reads it back."""
        return {"schema": LAYOUT_SCHEMA, "preview": list(self.preview),
                "fields": [{"name": f.name, "start": f.start, "size": f.size, "unit": f.unit,
                            "offset": f.offset.tolist(), "scale": f.scale.tolist()}
                           for f in self.fields]}

    @classmethod
    def from_dict(cls, params: RobotParams, data: dict) -> ObsLayout:
        """The layout described by :meth:`to_dict` for the robot ``params``; raises
        ``ValueError`` naming the first field that differs from what this version builds."""
        schema = data.get("schema") if isinstance(data, dict) else None
        if schema != LAYOUT_SCHEMA:
            raise ValueError(f"observation layout: schema {schema!r}, expected {LAYOUT_SCHEMA!r}")
        layout = cls(params, tuple(data.get("preview", ())))
        mine = layout.to_dict()["fields"]
        theirs = data.get("fields", [])
        for a, b in zip(mine, theirs, strict=False):
            if a != b:
                raise ValueError(f"observation layout: field {b.get('name')!r} differs from this "
                                 f"version's {a['name']!r} ({a} != {b})")
        if len(mine) != len(theirs):
            raise ValueError(f"observation layout: {len(theirs)} fields, this version has "
                             f"{len(mine)}")
        return layout

    def table(self) -> str:
        """Markdown table of the layout: indices, names, units, scaling, meaning."""
        lines = ["| indices | field | unit | stored as | meaning |",
                 "| --- | --- | --- | --- | --- |"]
        for f in self.fields:
            scale = np.unique(f.scale)
            scale_txt = ", ".join(f"{s:g}" for s in scale)
            lines.append(f"| {f.start}-{f.start + f.size - 1} | `{f.name}` | {f.unit} | "
                         f"(x - offset) / {scale_txt} | {f.doc} |")
        return "\n".join(lines)


class ObservationBuilder:
    """Builds observations from measured slider positions, the reference and the last action.

    Args:
        params: the robot.
        layout: the observation layout (default: :class:`ObsLayout` with the default preview).
        velocity_cutoff_hz: cut-off of the :class:`VelocityEstimator`.
        state: the array holding the builder's :data:`OBS_STATE` values (the velocity
            estimator's, the forward solver's, the last pose and velocity), or None for its
            own; the environments give each builder a row of theirs.

    Per episode: :meth:`set_reference` with the reference sampled every control period (rows =
    time, row k at k control periods), then :meth:`reset` with the first measurement; then
    :meth:`observe` once per control period. The reference fields, previews included, are
    scaled once in :meth:`set_reference` (or row by row, :meth:`write_reference`, as a lazily
    sampled reference arrives); preview rows beyond the end repeat the last row.
    """

    _MEASURED = ("q", "qd", "pose")
    _REFERENCE = ("q_ref", "qd_ref", "qdd_ref", "pose_ref", "q_ref_preview", "pose_ref_preview")
    _TAIL = ("q_error", "qd_error", "pose_error", "last_action")

    def __init__(self, params: RobotParams, layout: ObsLayout | None = None,
                 velocity_cutoff_hz: float = 20.0,
                 state: NDArray[np.float64] | None = None) -> None:
        self.params = params
        self.layout = layout or ObsLayout(params)
        lay = self.layout
        names = [f.name for f in lay.fields]
        if names != [*self._MEASURED, *self._REFERENCE, *self._TAIL]:
            raise ValueError(f"ObservationBuilder expects the fields in the order of ObsLayout, "
                             f"got {names}")
        self.state = np.zeros(OBS_STATE) if state is None else state
        if self.state.shape != (OBS_STATE,):
            raise ValueError(f"an observation builder's state is {OBS_STATE} values, got "
                             f"shape {self.state.shape}")
        self.velocity = VelocityEstimator(params.control_period, velocity_cutoff_hz,
                                          self.state[VEL:VEL + VELOCITY_STATE])
        self.forward = kinematics.ForwardSolver(params,
                                                elevations=self.state[FK:FK + ELEVATION_STATE])
        self.constants = builder_constants(lay, self.velocity, self.forward)
        self._ref_slice = slice(lay.field("q_ref").start,
                                lay.field("pose_ref_preview").slice.stop)
        self.ref_scaled = np.zeros((0, self._ref_slice.stop - self._ref_slice.start))
        self.ref_raw = np.zeros((0, REF_RAW))
        self.rows = 0  # reference rows written
        self.state[POSE:POSE + 3] = params.home_pose
        self._out = np.empty(lay.size, dtype=np.float32)

    def bind(self, state: NDArray[np.float64], ref_scaled: NDArray[np.float64],
             ref_raw: NDArray[np.float64]) -> None:
        """Keep the state and the reference rows in the caller's arrays (rows of a batch's
        tables: :data:`OBS_STATE` values; (capacity, reference columns) and (capacity,
        :data:`REF_RAW`)), the values written so far carried over."""
        if state.shape != (OBS_STATE,) or ref_scaled.shape[1:] != self.ref_scaled.shape[1:] \
                or ref_raw.shape[1:] != (REF_RAW,) or len(ref_scaled) != len(ref_raw):
            raise ValueError("ObservationBuilder.bind: arrays of the wrong shape")
        if len(ref_scaled) < self.rows:
            raise ValueError(f"ObservationBuilder.bind: room for {len(ref_scaled)} reference "
                             f"rows, {self.rows} written")
        state[:] = self.state
        ref_scaled[:self.rows] = self.ref_scaled[:self.rows]
        ref_raw[:self.rows] = self.ref_raw[:self.rows]
        self.state, self.ref_scaled, self.ref_raw = state, ref_scaled, ref_raw
        self.velocity.state = state[VEL:VEL + VELOCITY_STATE]
        self.forward.elevations = state[FK:FK + ELEVATION_STATE]

    @property
    def pose(self) -> NDArray:
        """The task pose of the last observation (z [m], roll, pitch [rad])."""
        return self.state[POSE:POSE + 3].copy()

    @property
    def qd(self) -> NDArray:
        """The slider velocities of the last observation [m/s]."""
        return self.state[QD:QD + 3].copy()

    def set_reference(self, q_ref: ArrayLike, qd_ref: ArrayLike, qdd_ref: ArrayLike,
                      pose_ref: ArrayLike) -> None:
        """The episode's reference, sampled every control period: arrays of shape (N, 3)
        [m, m/s, m/s^2; m, rad, rad]."""
        q_ref, qd_ref, qdd_ref, pose_ref = (np.asarray(a, dtype=float)
                                            for a in (q_ref, qd_ref, qdd_ref, pose_ref))
        n = len(q_ref)
        if not all(a.shape == (n, 3) for a in (qd_ref, qdd_ref, pose_ref)) or n < 1:
            raise ValueError("reference arrays must all have shape (N, 3), N >= 1")
        self.start_reference(n)
        self.write_reference(0, n, n, q_ref, qd_ref, qdd_ref, pose_ref)

    def start_reference(self, n: int) -> None:
        """Make room for a reference of ``n`` rows (none written yet)."""
        if len(self.ref_scaled) < n:
            self.ref_scaled = np.zeros((n, self.ref_scaled.shape[1]))
            self.ref_raw = np.zeros((n, REF_RAW))
        self.rows = 0

    def write_reference(self, start: int, stop: int, n: int, q_ref: NDArray, qd_ref: NDArray,
                        qdd_ref: NDArray, pose_ref: NDArray) -> None:
        """Scale rows ``start`` to ``stop`` of a reference of ``n`` rows whose samples from row
        ``start`` on are given (at least up to row ``min(stop - 1 + max preview, n - 1)``, for
        the previews), arrays of shape (M, 3) starting at row ``start``."""
        pre = np.array(self.layout.preview)
        rows = np.minimum(np.arange(start, stop)[:, None] + pre, n - 1) - start
        sl = self._ref_slice
        count = stop - start
        raw = np.concatenate((q_ref[:count], qd_ref[:count], qdd_ref[:count], pose_ref[:count],
                              q_ref[rows].reshape(count, -1), pose_ref[rows].reshape(count, -1)),
                             axis=1)
        self.ref_scaled[start:stop] = (raw - self.layout.offset[sl]) / self.layout.scale[sl]
        self.ref_raw[start:stop, REF_Q:REF_Q + 3] = q_ref[:count]
        self.ref_raw[start:stop, REF_QD:REF_QD + 3] = qd_ref[:count]
        self.ref_raw[start:stop, REF_POSE:REF_POSE + 3] = pose_ref[:count]
        self.rows = max(self.rows, stop)

    def reset(self, q_measured: ArrayLike, pose_guess: ArrayLike | None = None,
              qd: ArrayLike | None = None) -> None:
        """Start from a first measurement [m] (homing pose known to ``pose_guess``), at rest or,
        in a simulation that starts moving, at known slider velocities ``qd`` [m/s]."""
        q = np.array(q_measured, dtype=float)
        self.forward.reset(pose_guess)
        self.velocity.reset(q, qd)
        self.state[POSE:POSE + 3] = self.forward.solve(q)
        self.state[QD:QD + 3] = 0.0 if qd is None else np.asarray(qd, dtype=float)

    def observe(self, q_measured: NDArray, k: int, last_action: NDArray,
                first: bool = False) -> NDArray[np.float32]:
        """Observation at reference row ``k`` for measured slider positions [m].

        ``first`` marks the observation right after :meth:`reset` (no velocity update).
        Raises :class:`~prs3_env.robot.kinematics.KinematicsError` if the forward kinematics of the
        measurement fails (the velocity estimate has moved on, the pose has not).
        """
        if not 0 <= k < self.rows:
            if self.rows == 0:
                raise RuntimeError("ObservationBuilder.observe() before set_reference()")
            raise IndexError(f"reference row {k} is not written (rows 0-{self.rows - 1})")
        q = np.asarray(q_measured, dtype=float)
        status, residual = observe_into(self.constants, self.state, self.ref_scaled,
                                        self.ref_raw, k, q, np.asarray(last_action, dtype=float),
                                        first, self._out)
        if status != SOLVED:
            raise kinematics.KinematicsError(
                tracking_failure(status, q, self.forward.max_iter, residual))
        return self._out.copy()


# --- the compiled arithmetic ------------------------------------------------------------------
# Places in a builder's state: the velocity estimator's (the last positions [m], the estimate
# [m/s]), the forward solver's (rod elevations [rad]), the last pose and velocity observed.
VEL_Q, VEL_V = 0, 3
VELOCITY_STATE = 6
VEL = 0
FK = VEL + VELOCITY_STATE
POSE = FK + ELEVATION_STATE
QD = POSE + 3
OBS_STATE = QD + 3
# Places in a builder's constants: the estimator's coefficient and gain [1/s], the forward
# solver's tolerance [rad] and iteration limit, its geometry, then the offsets and the inverse
# scales of the fields computed per observation (q, qd, pose, q_error, qd_error, pose_error,
# last_action: 21 values each).
ALPHA, VEL_GAIN, FK_TOL, FK_MAX_ITER = 0, 1, 2, 3
FK_GEOMETRY = 4
HEAD = FK_GEOMETRY + TRACKING_GEOMETRY
N_HEAD = 21
N_MEASURED = 9
OBS_CONSTANTS = HEAD + 2 * N_HEAD
# Columns of a builder's raw reference rows: q_ref [m], qd_ref [m/s], pose_ref [m, rad, rad].
REF_Q, REF_QD, REF_POSE = 0, 3, 6
REF_RAW = 9


def builder_constants(layout: ObsLayout, velocity: VelocityEstimator,
                      forward: kinematics.ForwardSolver) -> NDArray[np.float64]:
    """The constants :func:`observe_into` reads for a layout, an estimator and a solver."""
    head = [layout.field(n) for n in (*ObservationBuilder._MEASURED, *ObservationBuilder._TAIL)]
    out = np.empty(OBS_CONSTANTS)
    out[ALPHA], out[VEL_GAIN] = velocity.alpha, velocity.gain
    out[FK_TOL], out[FK_MAX_ITER] = forward.tol, forward.max_iter
    out[FK_GEOMETRY:FK_GEOMETRY + TRACKING_GEOMETRY] = forward.geometry
    out[HEAD:HEAD + N_HEAD] = np.concatenate([f.offset for f in head])
    out[HEAD + N_HEAD:] = 1.0 / np.concatenate([f.scale for f in head])
    return out


@jit
def velocity_update(alpha, gain, state, q):  # pragma: no cover
    """One step of the velocity estimator (:class:`VelocityEstimator`) on its state."""
    for i in range(3):
        state[VEL_V + i] = alpha * state[VEL_V + i] + gain * (q[i] - state[VEL_Q + i])
        state[VEL_Q + i] = q[i]


@jit
def observe_into(constants, state, ref_scaled, ref_raw, k, q, last_action, first,
                 out):  # pragma: no cover
    """The observation at reference row ``k`` for measured slider positions ``q`` [m] into
    ``out`` (float32), the builder's state moved on (:meth:`ObservationBuilder.observe`).

    Returns the forward kinematics' status (:data:`~prs3_env.robot.kinematics.forward.SOLVED`
    or why it failed: then the velocity estimate has moved on, the pose has not, and ``out``
    holds the fields with the last pose) and the residual Newton saw [m^2].
    """
    status, residual = SOLVED, 0.0
    if not first:
        velocity_update(constants[ALPHA], constants[VEL_GAIN], state[VEL:VEL + VELOCITY_STATE],
                        q)
        for i in range(3):
            state[QD + i] = state[VEL + VEL_V + i]
        pose = np.empty(3)
        status, _, residual = tracking_solve(
            constants[FK_GEOMETRY:FK_GEOMETRY + TRACKING_GEOMETRY], q,
            state[FK:FK + ELEVATION_STATE], constants[FK_TOL], int(constants[FK_MAX_ITER]), pose)
        if status == SOLVED:
            for i in range(3):
                state[POSE + i] = pose[i]
    raw = np.empty(N_HEAD)
    for i in range(3):
        raw[i] = q[i]
        raw[3 + i] = state[QD + i]
        raw[6 + i] = state[POSE + i]
        raw[9 + i] = q[i] - ref_raw[k, REF_Q + i]
        raw[12 + i] = state[QD + i] - ref_raw[k, REF_QD + i]
        raw[15 + i] = state[POSE + i] - ref_raw[k, REF_POSE + i]
        raw[18 + i] = last_action[i]
    n_ref = ref_scaled.shape[1]
    for j in range(N_MEASURED):
        out[j] = (raw[j] - constants[HEAD + j]) * constants[HEAD + N_HEAD + j]
    for j in range(n_ref):
        out[N_MEASURED + j] = ref_scaled[k, j]
    for j in range(N_MEASURED, N_HEAD):
        out[n_ref + j] = (raw[j] - constants[HEAD + j]) * constants[HEAD + N_HEAD + j]
    return status, residual
