"""The observation: what the real robot's encoders give, plus the reference, scaled for learning.

One implementation, shared by the Gymnasium environments and the hardware bridge:

* :class:`VelocityEstimator`: slider velocities from filtered differences of encoder positions.
* :class:`ObsLayout`: the named fields of the flat observation vector, their units, offsets and
  scales, so that controllers read ``layout.get(obs, "q_error")`` in SI units instead of magic
  indices.
* :class:`ObservationBuilder`: measured slider positions + reference samples + last action ->
  observation vector (float32), with the velocity estimate and forward kinematics inside.

Every field is stored as ``(value - offset) / scale`` (``"linear"``) or, for the tracking errors,
``asinh((value - offset) / scale)`` (``"asinh"``: linear within a few scales, logarithmic
beyond), so that its spread both under good tracking and under random exploration is of order
one (measured: ``python -m experiments.action_span``, docs/environments.md). Layouts of
``scaling="legacy"`` (schema ``prs3-obs-layout/1``: every field linear, errors at 1 cm, the last
action at 10 V) remain readable, so that agents trained on them run unchanged.

The arithmetic of an observation (the velocity update, the forward kinematics, the fields) is
one compiled function, :func:`observe_into`, working on a builder's state and reference rows as
arrays: the builder calls it for one observation, the environments' compiled step for many
(``prs3_env.envs``), so both give the very same numbers.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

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
from prs3_env.robot.rows import Place, Row

DEFAULT_PREVIEW = (1, 2, 5, 10)  # control periods ahead: 10, 20, 50, 100 ms
LAYOUT_SCHEMA = "prs3-obs-layout/2"
#: the schema of layouts written before the compression existed: every field linear, the
#: scales of ``scaling="legacy"``
LEGACY_LAYOUT_SCHEMA = "prs3-obs-layout/1"
#: ``ObsLayout(scaling=...)``: ``"unit"`` (errors compressed at unit scale, the last action over
#: the action span) or ``"legacy"`` (the layout of schema 1)
SCALINGS = ("unit", "legacy")
COMPRESSIONS = ("linear", "asinh")
#: Scales of the compressed error fields (``"unit"`` scaling): 1 mm on slider positions,
#: 10 mm/s on slider velocities, (1 mm, 5 mrad, 5 mrad) on the task pose. Under Paden-Panja's
#: tracking the errors' spreads are a fraction of these (stored std about 0.1-0.5); uniform
#: random actions drive them to centimetres, which ``asinh`` stores as about 3-6.
Q_ERROR_SCALE = 1e-3
QD_ERROR_SCALE = 1e-2
POSE_ERROR_SCALE = (1e-3, 5e-3, 5e-3)
#: Scale [m/s^2] of the reference accelerations (``"unit"`` scaling; ``"legacy"``: 10 m/s^2,
#: which stores the default tracking task's at a std of 0.03).
QDD_REF_SCALE = 1.0
#: Volts [V] of one unit of normalised action by default (``prs3_env.action.NORMALIZED_SPAN``,
#: where its measurement is described); the scale of ``last_action`` in ``"unit"`` layouts.
DEFAULT_ACTION_SPAN = 0.4

#: The fields computed per observation, in the order of the raw values (their ``offset``,
#: ``scale`` and ``compression`` in the builder's constants): the measured ones first.
COMPUTED_ROW = Row(
    "the fields an observation computes",
    Place("q", 3, "m"), Place("qd", 3, "m/s"), Place("pose", 3, "m, rad, rad"),
    Place("q_error", 3, "m"), Place("qd_error", 3, "m/s"), Place("pose_error", 3, "m, rad, rad"),
    Place("last_action", 3, "V"),
)
COMPUTED = COMPUTED_ROW.at
N_COMPUTED = COMPUTED_ROW.size
N_MEASURED = COMPUTED.q_error  # q, qd and pose come before the reference's fields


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
        self.state[VELOCITY_ROW.slice("q")] = np.asarray(q, dtype=float)
        self.state[VELOCITY_ROW.slice("v")] = 0.0 if qd is None else np.asarray(qd, dtype=float)

    @property
    def position(self) -> NDArray:
        """The last positions given [m]."""
        return self.state[VELOCITY_ROW.slice("q")].copy()

    @property
    def estimate(self) -> NDArray:
        """The velocity estimate [m/s]."""
        return self.state[VELOCITY_ROW.slice("v")].copy()

    def update(self, q: ArrayLike) -> NDArray:
        """New positions q [m] one period later; returns the velocity estimate [m/s]."""
        velocity_update(self.alpha, self.gain, self.state, np.asarray(q, dtype=float))
        return self.estimate


@dataclass(frozen=True)
class ObsField:
    """One named field of the observation: ``obs[start:start+size] * scale + offset`` is SI
    (``compression="linear"``), or ``sinh(obs[start:start+size]) * scale + offset``
    (``"asinh"``). ``low``/``high``: bounds of the stored values (float32 observation space)."""

    name: str
    start: int
    size: int
    unit: str
    offset: NDArray
    scale: NDArray
    doc: str
    compression: str = "linear"
    low: NDArray | None = None
    high: NDArray | None = None

    def to_si(self, stored: NDArray) -> NDArray[np.float64]:
        """Stored values (last axis: this field's) in SI units."""
        x = np.asarray(stored, dtype=float)
        if self.compression == "asinh":
            x = np.sinh(x)
        return x * self.scale + self.offset

    def from_si(self, value: ArrayLike) -> NDArray[np.float64]:
        """SI values as stored (the inverse of :meth:`to_si`)."""
        x = (np.asarray(value, dtype=float) - self.offset) / self.scale
        return np.arcsinh(x) if self.compression == "asinh" else x

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


def _symmetric(bound: NDArray) -> tuple[NDArray, NDArray]:
    """(-bound, bound) as float arrays."""
    b = np.asarray(bound, dtype=float)
    return -b, b


class ObsLayout:
    """Named fields of the flat observation vector (see :meth:`table` for the layout).

    Args:
        params: the robot (its stroke, home pose and DAC range set offsets, scales, bounds).
        preview: control periods ahead of the previewed reference samples.
        scaling: ``"unit"`` (default: the tracking errors compressed, ``asinh`` at
            :data:`Q_ERROR_SCALE`, :data:`QD_ERROR_SCALE`, :data:`POSE_ERROR_SCALE`; the last
            action over ``action_span``) or ``"legacy"`` (schema 1's layout: every field
            linear, the errors at 1 cm, 0.1 m/s, (1 cm, 50 mrad, 50 mrad), the last action at
            the DAC's 10 V), for agents trained on it.
        action_span: volts [V] of one unit of normalised action (the environments'
            ``action_span``): the scale of ``last_action`` with ``"unit"`` scaling (unused by
            ``"legacy"``).

    ``get(obs, name)`` decodes a field into SI units (works on one observation or a batch).
    ``low``/``high``: bounds of every stored value that hold whatever the actions (the
    environments' observation space, float32): positions within the end stops (plus 10 % of
    the stroke for what an impact may press into them), poses of any rod elevation, velocity
    estimates within the largest travel in one control period, reference velocities and
    accelerations within that travel per period (and per period squared).
    """

    def __init__(self, params: RobotParams, preview: tuple[int, ...] = DEFAULT_PREVIEW,
                 scaling: str = "unit", action_span: float = DEFAULT_ACTION_SPAN) -> None:
        if any(int(k) != k or k < 1 for k in preview):
            raise ValueError(f"preview must list positive whole control periods, got {preview}")
        if scaling not in SCALINGS:
            raise ValueError(f"observation scaling must be one of {SCALINGS}, got {scaling!r}")
        if not (isinstance(action_span, int | float) and math.isfinite(action_span)
                and action_span > 0.0):
            raise ValueError(f"action_span must be positive finite volts [V], got "
                             f"{action_span!r}")
        self.preview = tuple(int(k) for k in preview)
        self.scaling = scaling
        self.action_span = float(action_span)
        legacy = scaling == "legacy"
        home = np.array(params.home_pose)
        q_home = np.full(3, params.home_slider_position)
        half = params.stroke / 2.0
        pose_scale = np.array([half, 0.5, 0.5])
        zeros = np.zeros(3)
        n_prev = len(self.preview)
        if legacy:
            err = "linear"
            q_err, qd_err = np.full(3, 0.01), np.full(3, 0.1)
            pose_err = np.array([0.01, 0.05, 0.05])
            action_scale = np.full(3, params.dac_range)
            accel_scale = 10.0
        else:
            err = "asinh"
            q_err, qd_err = np.full(3, Q_ERROR_SCALE), np.full(3, QD_ERROR_SCALE)
            pose_err = np.array(POSE_ERROR_SCALE)
            action_scale = np.full(3, self.action_span)
            accel_scale = QDD_REF_SCALE
        # bounds [SI] that hold whatever the actions (see the class docstring)
        dt = params.control_period
        margin = 0.1 * params.stroke
        q_lo, q_hi = params.slider_min - margin, params.slider_max + margin
        travel = q_hi - q_lo
        speed, accel = travel / dt, travel / dt ** 2
        reach = params.rod_length
        pose_lo = np.array([q_lo - reach, -math.pi, -math.pi])
        pose_hi = np.array([q_hi + reach, math.pi, math.pi])
        q_b = (np.full(3, q_lo), np.full(3, q_hi))
        pose_b = (pose_lo, pose_hi)
        specs = [
            ("q", 3, "m", q_home, np.full(3, half), "linear", q_b,
             "slider positions from the encoders"),
            ("qd", 3, "m/s", zeros, np.full(3, 0.5), "linear", _symmetric(np.full(3, speed)),
             "slider velocities, filtered differences of encoder positions"),
            ("pose", 3, "m, rad, rad", home, pose_scale, "linear", pose_b,
             "task pose (heave, roll, pitch) by forward kinematics of the encoder positions"),
            ("q_ref", 3, "m", q_home, np.full(3, half), "linear", q_b,
             "reference slider positions now"),
            ("qd_ref", 3, "m/s", zeros, np.full(3, 0.5), "linear",
             _symmetric(np.full(3, speed)), "reference slider velocities now"),
            ("qdd_ref", 3, "m/s^2", zeros, np.full(3, accel_scale), "linear",
             _symmetric(np.full(3, accel)), "reference slider accelerations now"),
            ("pose_ref", 3, "m, rad, rad", home, pose_scale, "linear", pose_b,
             "reference task pose now"),
            ("q_ref_preview", 3 * n_prev, "m", np.tile(q_home, n_prev),
             np.full(3 * n_prev, half), "linear",
             (np.full(3 * n_prev, q_lo), np.full(3 * n_prev, q_hi)),
             f"reference slider positions {', '.join(str(k) for k in self.preview)} periods "
             "ahead (3 values each)"),
            ("pose_ref_preview", 3 * n_prev, "m, rad, rad", np.tile(home, n_prev),
             np.tile(pose_scale, n_prev), "linear",
             (np.tile(pose_lo, n_prev), np.tile(pose_hi, n_prev)),
             "reference task poses at the same preview times"),
            ("q_error", 3, "m", zeros, q_err, err, _symmetric(np.full(3, travel)), "q - q_ref"),
            ("qd_error", 3, "m/s", zeros, qd_err, err, _symmetric(np.full(3, 2.0 * speed)),
             "qd - qd_ref"),
            ("pose_error", 3, "m, rad, rad", zeros, pose_err, err, _symmetric(pose_hi - pose_lo),
             "pose - pose_ref"),
            ("last_action", 3, "V", zeros, action_scale, "linear",
             _symmetric(np.full(3, params.dac_range)), "voltages the DAC applied last period"),
        ]
        fields, start = [], 0
        for name, size, unit, offset, scale, compression, (lo, hi), doc in specs:
            f = ObsField(name, start, size, unit, np.asarray(offset, float),
                         np.asarray(scale, float), doc, compression)
            low, high = f.from_si(lo), f.from_si(hi)
            fields.append(dataclasses.replace(
                f, low=np.nextafter(low.astype(np.float32), np.float32(-np.inf)),
                high=np.nextafter(high.astype(np.float32), np.float32(np.inf))))
            start += size
        self.fields: tuple[ObsField, ...] = tuple(fields)
        self.size = start
        self._by_name = {f.name: f for f in fields}
        self.offset = np.concatenate([f.offset for f in fields])
        self.scale = np.concatenate([f.scale for f in fields])
        #: bounds of the stored values (float32): the environments' observation space
        self.low = np.concatenate([f.low for f in fields]).astype(np.float32)
        self.high = np.concatenate([f.high for f in fields]).astype(np.float32)

    def env_kwargs(self) -> dict[str, Any]:
        """The environments' keywords that build this layout (``preview``, ``obs_scaling`` and,
        for ``"unit"`` scaling, ``action_span``)."""
        out: dict[str, Any] = {"preview": self.preview, "obs_scaling": self.scaling}
        if self.scaling == "unit":
            out["action_span"] = self.action_span
        return out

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
        return f.to_si(np.asarray(obs, dtype=float)[..., f.slice])

    def decode(self, obs: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Every field in SI units."""
        return {f.name: self.get(obs, f.name) for f in self.fields}

    def encode(self, values: dict[str, ArrayLike]) -> NDArray[np.float32]:
        """Inverse of :meth:`decode` (every field required)."""
        return np.concatenate([f.from_si(np.asarray(values[f.name], dtype=float).ravel())
                               for f in self.fields]).astype(np.float32)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObsLayout):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash((self.preview, self.size, self.scaling))

    def to_dict(self) -> dict:
        """The layout as plain data (JSON-ready): schema, preview, scaling, action span and every
        field's name, place, unit, offset, scale and compression. Agent files store it;
        :meth:`from_dict` reads it back."""
        return {"schema": LAYOUT_SCHEMA, "preview": list(self.preview), "scaling": self.scaling,
                "action_span": self.action_span,
                "fields": [{"name": f.name, "start": f.start, "size": f.size, "unit": f.unit,
                            "offset": f.offset.tolist(), "scale": f.scale.tolist(),
                            "compression": f.compression}
                           for f in self.fields]}

    @classmethod
    def from_dict(cls, params: RobotParams, data: dict) -> ObsLayout:
        """The layout described by :meth:`to_dict` for the robot ``params`` (or by schema 1,
        ``prs3-obs-layout/1``: a ``"legacy"`` layout, every field linear); raises
        ``ValueError`` naming the first field that differs from what this version builds."""
        schema = data.get("schema") if isinstance(data, dict) else None
        theirs = data.get("fields", []) if isinstance(data, dict) else []
        preview = tuple(data.get("preview", ())) if isinstance(data, dict) else ()
        if schema == LEGACY_LAYOUT_SCHEMA:
            layout = cls(params, preview, scaling="legacy")
            mine = [{k: v for k, v in f.items() if k != "compression"}
                    for f in layout.to_dict()["fields"]]
        elif schema == LAYOUT_SCHEMA:
            layout = cls(params, preview, scaling=data.get("scaling", "unit"),
                         action_span=data.get("action_span", DEFAULT_ACTION_SPAN))
            mine = layout.to_dict()["fields"]
        else:
            raise ValueError(f"observation layout: schema {schema!r}, expected {LAYOUT_SCHEMA!r} "
                             f"(or {LEGACY_LAYOUT_SCHEMA!r})")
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
            scale = f.scale[:3]  # the previews repeat their three scales
            if len(np.unique(scale)) == 1:
                scale = scale[:1]
            scale_txt = ", ".join(f"{s:g}" for s in scale)
            if len(scale) > 1:
                scale_txt = f"({scale_txt})"
            stored = (f"asinh((x - offset) / {scale_txt})" if f.compression == "asinh"
                      else f"(x - offset) / {scale_txt}")
            lines.append(f"| {f.start}-{f.start + f.size - 1} | `{f.name}` | {f.unit} | "
                         f"{stored} | {f.doc} |")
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

    _MEASURED = tuple(p.name for p in COMPUTED_ROW.places[:3])  # q, qd, pose
    _REFERENCE = ("q_ref", "qd_ref", "qdd_ref", "pose_ref", "q_ref_preview", "pose_ref_preview")
    _TAIL = tuple(p.name for p in COMPUTED_ROW.places[3:])  # the errors, the last action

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
                                          self.state[OBS_STATE_ROW.slice("velocity")])
        self.forward = kinematics.ForwardSolver(params,
                                                elevations=self.state[OBS_STATE_ROW.slice("elevations")])
        self.constants = builder_constants(lay, self.velocity, self.forward)
        self._ref_slice = slice(lay.field("q_ref").start,
                                lay.field("pose_ref_preview").slice.stop)
        self.ref_scaled = np.zeros((0, self._ref_slice.stop - self._ref_slice.start))
        self.ref_raw = np.zeros((0, REF_RAW))
        self.rows = 0  # reference rows written
        self.state[OBS_STATE_ROW.slice("pose")] = params.home_pose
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
        self.velocity.state = state[OBS_STATE_ROW.slice("velocity")]
        self.forward.elevations = state[OBS_STATE_ROW.slice("elevations")]

    @property
    def pose(self) -> NDArray:
        """The task pose of the last observation (z [m], roll, pitch [rad])."""
        return self.state[OBS_STATE_ROW.slice("pose")].copy()

    @property
    def qd(self) -> NDArray:
        """The slider velocities of the last observation [m/s]."""
        return self.state[OBS_STATE_ROW.slice("qd")].copy()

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
        self.ref_raw[start:stop, REF.q:REF.q + 3] = q_ref[:count]
        self.ref_raw[start:stop, REF.qd:REF.qd + 3] = qd_ref[:count]
        self.ref_raw[start:stop, REF.pose:REF.pose + 3] = pose_ref[:count]
        self.rows = max(self.rows, stop)

    def reset(self, q_measured: ArrayLike, pose_guess: ArrayLike | None = None,
              qd: ArrayLike | None = None) -> None:
        """Start from a first measurement [m] (homing pose known to ``pose_guess``), at rest or,
        in a simulation that starts moving, at known slider velocities ``qd`` [m/s]."""
        q = np.array(q_measured, dtype=float)
        self.forward.reset(pose_guess)
        self.velocity.reset(q, qd)
        self.state[OBS_STATE_ROW.slice("pose")] = self.forward.solve(q)
        self.state[OBS_STATE_ROW.slice("qd")] = 0.0 if qd is None else np.asarray(qd, dtype=float)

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
#: The velocity estimator's state (:class:`VelocityEstimator`).
VELOCITY_ROW = Row(
    "the velocity estimator's state",
    Place("q", 3, "m", "the last measured slider positions"),
    Place("v", 3, "m/s", "the velocity estimate"),
)
VELOCITY = VELOCITY_ROW.at
VELOCITY_STATE = VELOCITY_ROW.size
#: A builder's state: the velocity estimator's, the forward solver's, the last pose and
#: velocity observed.
OBS_STATE_ROW = Row(
    "an observation builder's state",
    Place("velocity", VELOCITY_STATE, doc="the velocity estimator's state (VELOCITY_ROW)"),
    Place("elevations", ELEVATION_STATE, "rad", "the forward solver's rod elevations"),
    Place("pose", 3, "m, rad, rad", "the last pose observed"),
    Place("qd", 3, "m/s", "the last slider velocity observed"),
)
STATE = OBS_STATE_ROW.at
OBS_STATE = OBS_STATE_ROW.size
#: A builder's constants.
OBS_CONSTANTS_ROW = Row(
    "an observation builder's constants",
    Place("alpha", doc="the velocity estimator's coefficient"),
    Place("velocity_gain", unit="1/s", doc="the velocity estimator's gain"),
    Place("fk_tol", unit="rad", doc="the forward solver's tolerance"),
    Place("fk_max_iter", doc="the forward solver's iteration limit"),
    Place("fk_geometry", TRACKING_GEOMETRY, doc="the forward solver's geometry"),
    Place("offset", N_COMPUTED, doc="the computed fields' offsets (COMPUTED_ROW)"),
    Place("inverse_scale", N_COMPUTED, doc="1 / the computed fields' scales"),
    Place("asinh", N_COMPUTED, doc="1: the field is asinh-compressed, 0: linear"),
)
OBS_CONST = OBS_CONSTANTS_ROW.at
OBS_CONSTANTS = OBS_CONSTANTS_ROW.size
#: A builder's raw reference row, per control period (and what ``info`` reports of it).
REF_RAW_ROW = Row(
    "the reference's raw values at a control period",
    Place("q", 3, "m", "slider positions", info="q_ref"),
    Place("qd", 3, "m/s", "slider velocities"),
    Place("pose", 3, "m, rad, rad", "the task pose (z, roll, pitch)", info="pose_ref"),
)
REF = REF_RAW_ROW.at
REF_RAW = REF_RAW_ROW.size


def builder_constants(layout: ObsLayout, velocity: VelocityEstimator,
                      forward: kinematics.ForwardSolver) -> NDArray[np.float64]:
    """The constants :func:`observe_into` reads for a layout, an estimator and a solver."""
    head = [layout.field(p.name) for p in COMPUTED_ROW.places]
    row = OBS_CONSTANTS_ROW
    out = row.zeros()
    out[OBS_CONST.alpha], out[OBS_CONST.velocity_gain] = velocity.alpha, velocity.gain
    out[OBS_CONST.fk_tol], out[OBS_CONST.fk_max_iter] = forward.tol, forward.max_iter
    out[row.slice("fk_geometry")] = forward.geometry
    out[row.slice("offset")] = np.concatenate([f.offset for f in head])
    out[row.slice("inverse_scale")] = 1.0 / np.concatenate([f.scale for f in head])
    out[row.slice("asinh")] = np.concatenate([np.full(f.size, float(f.compression == "asinh"))
                                              for f in head])
    return out


@jit
def velocity_update(alpha, gain, state, q):  # pragma: no cover
    """One step of the velocity estimator (:class:`VelocityEstimator`) on its state."""
    for i in range(3):
        state[VELOCITY.v + i] = (alpha * state[VELOCITY.v + i]
                                 + gain * (q[i] - state[VELOCITY.q + i]))
        state[VELOCITY.q + i] = q[i]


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
        velocity_update(constants[OBS_CONST.alpha], constants[OBS_CONST.velocity_gain],
                        state[STATE.velocity:STATE.velocity + VELOCITY_STATE], q)
        for i in range(3):
            state[STATE.qd + i] = state[STATE.velocity + VELOCITY.v + i]
        pose = np.empty(3)
        status, _, residual = tracking_solve(
            constants[OBS_CONST.fk_geometry:OBS_CONST.fk_geometry + TRACKING_GEOMETRY], q,
            state[STATE.elevations:STATE.elevations + ELEVATION_STATE],
            constants[OBS_CONST.fk_tol], int(constants[OBS_CONST.fk_max_iter]), pose)
        if status == SOLVED:
            for i in range(3):
                state[STATE.pose + i] = pose[i]
    raw = np.empty(N_COMPUTED)
    for i in range(3):
        raw[COMPUTED.q + i] = q[i]
        raw[COMPUTED.qd + i] = state[STATE.qd + i]
        raw[COMPUTED.pose + i] = state[STATE.pose + i]
        raw[COMPUTED.q_error + i] = q[i] - ref_raw[k, REF.q + i]
        raw[COMPUTED.qd_error + i] = state[STATE.qd + i] - ref_raw[k, REF.qd + i]
        raw[COMPUTED.pose_error + i] = state[STATE.pose + i] - ref_raw[k, REF.pose + i]
        raw[COMPUTED.last_action + i] = last_action[i]
    n_ref = ref_scaled.shape[1]
    for j in range(N_COMPUTED):
        x = ((raw[j] - constants[OBS_CONST.offset + j])
             * constants[OBS_CONST.inverse_scale + j])
        if constants[OBS_CONST.asinh + j] != 0.0:
            x = np.arcsinh(x)
        out[j if j < N_MEASURED else n_ref + j] = x
    for j in range(n_ref):
        out[N_MEASURED + j] = ref_scaled[k, j]
    return status, residual
