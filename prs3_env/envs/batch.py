"""N environments of the same robot as rows of arrays, stepped together: the one pipeline.

:class:`EnvBatch` is what both the single environment (:class:`~prs3_env.envs.base.PRS3BaseEnv`,
a batch of one) and the vector environment (:class:`~prs3_env.envs.vector.PRS3VectorEnv`) run.
Each environment has its own plant (MuJoCo model and data), observation builder, reference and
settings (:class:`EnvSettings`: reference source, sensor noise, randomisation, action latency,
computation delay); their running values are rows of shared arrays, which the compiled step
(:mod:`prs3_env.envs.kernel`) advances, rows split over threads that hold no GIL.

A reset (:meth:`EnvBatch.reset`) is per environment and does no work that can be done once or
later: the plant, its compiled period and the observation's constants exist from construction,
a plant reuses the joint state it assembled for the same start, and the reference is sampled
lazily in blocks (:class:`~prs3_env.references.ReferenceSampler`) as the episode reaches them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from prs3_env.action import (
    NORMALIZED_SPAN,
    NormalizedAction,
    check_action_scale,
    check_action_span,
)
from prs3_env.envs import kernel
from prs3_env.envs.options import PhysicsLimits, RandomizationOptions, RewardOptions
from prs3_env.observation import (
    OBS_STATE,
    REF_RAW,
    REF_RAW_ROW,
    ObservationBuilder,
    ObsLayout,
)
from prs3_env.references import Reference, ReferenceSampler, ReferenceSamples
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.kinematics.forward import tracking_failure
from prs3_env.robot.kinematics.trajectory import trajectory_geometry
from prs3_env.robot.params import RobotParams
from prs3_env.robot.rows import Row
from prs3_env.sim.drive import DRIVE_CONSTANTS
from prs3_env.sim.mjcf import SimOptions
from prs3_env.sim.period import ADDRESSES, PLANT_STATE, TRUE_ROW, TRUE_STATE
from prs3_env.sim.period import read_true_state as _read_true_state
from prs3_env.sim.plant import Plant, PlantPerturbation

ReferenceSource = Reference | Callable[[RobotParams, np.random.Generator], Reference]
RESET_OPTIONS = ("reference", "initial_pose", "perturbation")
#: The reward's terms in ``info``, in the order of the output row's ``terms`` place: they sum to
#: the reward exactly.
REWARD_TERMS = cast(tuple[str, ...], kernel.OUT_ROW.place("terms").info)
#: The rows whose places with an ``info`` key ``info`` reports, in its order: the true state,
#: the step's outputs, the reference at the step (:data:`~prs3_env.observation.REF_RAW_ROW`).
INFO_ROWS: tuple[tuple[str, Row], ...] = (("true", TRUE_ROW), ("out", kernel.OUT_ROW),
                                          ("reference", REF_RAW_ROW))


def _info_entries() -> tuple[tuple[str, int, int | slice, str], ...]:
    """``(key, source, where in its row, kind)`` of every value ``info`` reports from
    :data:`INFO_ROWS` (``source``: the row's index there); kind: ``"array"``, ``"integer"``
    (an ``np.int64`` array) or ``"scalar"`` (a float)."""
    out: list[tuple[str, int, int | slice, str]] = []
    for source, (_, row) in enumerate(INFO_ROWS):
        for place in row.info_places():
            start = row.offset(place.name)
            if isinstance(place.info, tuple):  # one key per value
                out += [(key, source, start + j, "scalar") for j, key in enumerate(place.info)]
            elif place.size == 1:
                out.append((str(place.info), source, start, "scalar"))
            else:
                out.append((str(place.info), source, row.slice(place.name),
                            "integer" if place.integer else "array"))
    return tuple(out)


INFO_ENTRIES = _info_entries()
_INFO_BY_KIND = {kind: tuple((key, source, at) for key, source, at, k in INFO_ENTRIES
                             if k == kind) for kind in ("array", "integer", "scalar")}
# The rows of the step's arrays (prs3_env.envs.kernel) and their places' offsets.
CONSTS, INTS, FLOATS, OUTS = kernel.CONSTS_ROW, kernel.INTS_ROW, kernel.FLOATS_ROW, kernel.OUT_ROW
CONST, INT, FLOAT, OUTPUT = kernel.CONST, kernel.INT, kernel.FLOAT, kernel.OUTPUT
_ACTION, _NOISE = OUTS.slice("action"), FLOATS.slice("noise")  # read every step
_SQUARED_ERROR = FLOATS.slice("squared_error")


@dataclass(frozen=True)
class EnvSettings:
    """What may differ between the environments of a batch.

    reference: the reference source (a :class:`~prs3_env.references.Reference`, a callable
    ``(params, rng) -> Reference`` drawn at each reset, or None for the environment's default);
    sensor_noise: encoder noise [counts, standard deviation]; randomization: the plant's
    domain randomisation; action_latency: control periods between an action and its
    application; compute_delay: time from the encoders' sampling to the DAC's write [s].
    """

    reference: ReferenceSource | None
    sensor_noise: float
    randomization: RandomizationOptions
    action_latency: int
    compute_delay: float


class EnvBatch:
    """N environments of one robot, stepped together (see the module).

    Args:
        robot: the robot the simulator builds (as built, when its file says so); ``params``, its
            drawing, is what a controller knows.
        settings: one :class:`EnvSettings` per environment.
        default_reference: the reference of an episode when its settings give none
            ``(params, rng) -> Reference``.
        rng: the random generator of environment i (``rng(i)``): reference draws,
            randomisation, sensor noise.
        sim_options, reward, preview, velocity_cutoff_hz, end_stop_margin, physics_limits: as
            for the environments (shared by all).
        threads: worker threads for :meth:`step` (default: the machine's cores, at most N).
        reset_noise: the half-widths of the start's uniform noise on the slider positions [m]
            and velocities [m/s] (the environments' ``reset_noise_scale``).
        action_scale: ``"volts"`` or ``"normalized"`` (:mod:`prs3_env.action`): what
            :meth:`step`'s actions are.
        action_span: volts [V] of one unit of normalised action (and the scale of the
            observation's ``last_action``).
        obs_scaling: the observation layout's scaling, ``"unit"`` or ``"legacy"``
            (:class:`~prs3_env.observation.ObsLayout`).
    """

    def __init__(self, robot: RobotParams, settings: Sequence[EnvSettings],
                 default_reference: Callable[[RobotParams, np.random.Generator], Reference],
                 rng: Callable[[int], np.random.Generator],
                 sim_options: SimOptions | None = None, reward: RewardOptions | None = None,
                 preview: tuple[int, ...] = (1, 2, 5, 10), velocity_cutoff_hz: float = 20.0,
                 end_stop_margin: float = 1e-4, threads: int | None = None,
                 physics_limits: PhysicsLimits | None = None,
                 reset_noise: tuple[float, float] = (0.0, 0.0),
                 action_scale: str = "volts", action_span: float = NORMALIZED_SPAN,
                 obs_scaling: str = "unit") -> None:
        if not settings:
            raise ValueError("an EnvBatch needs at least one environment")
        self.robot = robot
        self.params = robot.design()
        self.settings = list(settings)
        self.n = len(self.settings)
        self.default_reference = default_reference
        self.rng = rng
        self.reward_options = reward if reward is not None else RewardOptions()
        self.physics_limits = physics_limits if physics_limits is not None else PhysicsLimits()
        self.reset_noise = reset_noise
        self.end_stop_margin = float(end_stop_margin)
        self.dt = self.params.control_period
        self.action_span = check_action_span(action_span)
        self.layout = ObsLayout(self.params, preview, obs_scaling, self.action_span)
        self.max_preview = max(self.layout.preview)
        self.action_scale = check_action_scale(action_scale)
        #: the normalised action's map (None for volts)
        self.normalized_action = (NormalizedAction(self.params, self.layout, self.action_span)
                                  if self.action_scale == "normalized" else None)
        self._geometry = trajectory_geometry(self.params, kinematics.DEFAULT_MIN_CONDITIONING)
        self.sim_options = sim_options
        self.plants = [Plant(robot, sim_options) for _ in range(self.n)]
        self.builders = [ObservationBuilder(self.params, self.layout, velocity_cutoff_hz)
                         for _ in range(self.n)]
        self.references: list[Reference | None] = [None] * self.n
        self.samplers: list[ReferenceSampler | None] = [None] * self.n
        self.failures = [""] * self.n
        self.threads = max(1, min(threads or os.cpu_count() or 1, self.n))
        self._noisy = [i for i, s in enumerate(self.settings) if s.sensor_noise]
        #: the row ranges the threads take in turn: about four per thread
        size = max(1, -(-self.n // (4 * self.threads)))
        self._chunks = [(lo, min(lo + size, self.n)) for lo in range(0, self.n, size)]
        self._pool: ThreadPoolExecutor | None = None
        self._step_arrays: Any = None  # the arrays and entry points of the step (_compiled)
        self._entries: dict[Any, Callable[..., None]] = {}
        self._make_tables()

    # --- the arrays ------------------------------------------------------------------------
    def _make_tables(self) -> None:
        n, p = self.n, self.params
        opt = self.reward_options
        limits = self.physics_limits
        values = {"encoder_resolution": p.encoder_resolution, "dac_lsb": p.dac_lsb,
                  "dac_zero_code": sensors.dac_zero_code(p), "dac_range": p.dac_range,
                  "end_stop_low": p.slider_min + self.end_stop_margin,
                  "end_stop_high": p.slider_max - self.end_stop_margin,
                  "rod_min": p.rod_elevation_min, "rod_max": p.rod_elevation_max,
                  "max_gap": limits.max_gap, "max_speed": limits.max_speed(p),
                  "max_acceleration": limits.max_acceleration(p),
                  "normalized": 1.0 if self.normalized_action is not None else 0.0,
                  "reward": opt.constants}
        unset = {place.name for place in CONSTS.places} - set(values)
        assert not unset, f"the step's constants {sorted(unset)} are not set"
        self._forget_arrays()
        self.consts = CONSTS.zeros()
        for name, value in values.items():
            self.consts[CONSTS.slice(name)] = value
        self.ints = INTS.zeros(n, dtype=np.int64)
        self.floats = FLOATS.zeros(n)
        self.out = OUTS.zeros(n)
        self.true = TRUE_ROW.zeros(n)
        self.obs = np.zeros((n, self.layout.size), dtype=np.float32)
        self.addr = np.zeros((n, ADDRESSES), dtype=np.int64)
        self.drive = np.zeros((n, DRIVE_CONSTANTS))
        self.pstate = np.zeros((n, PLANT_STATE))
        self.schedule = np.zeros((n, 4))
        self.pending = np.zeros((n, max(1, max(s.action_latency for s in self.settings)), 3))
        self.obs_state = np.zeros((n, OBS_STATE))
        self.obs_const = self.builders[0].constants
        self.ref_scaled = np.zeros((n, 0, self.builders[0].ref_scaled.shape[1]))
        self.ref_raw = np.zeros((n, 0, REF_RAW))
        self._grow_reference(1 + self.max_preview)
        for i, (plant, builder, s) in enumerate(zip(self.plants, self.builders, self.settings,
                                                    strict=True)):
            plant.bind_state(self.pstate[i])
            builder.bind(self.obs_state[i], self.ref_scaled[i], self.ref_raw[i])
            self.addr[i] = plant.addresses
            self.drive[i] = plant.drive.packed
            self.schedule[i] = plant.schedule(s.compute_delay)
            self.ints[i, INT.latency] = s.action_latency
        self._rows_written = np.zeros(n, dtype=np.int64)
        # the normalised action's map: the environments' own, or for volts the same map of
        # this robot and layout, which the step reads only when the actions are normalised
        gravity_map = self.normalized_action or NormalizedAction(self.params, self.layout,
                                                                 self.action_span)
        self._action_map = kernel.ActionMap(gravity_map.constants, gravity_map.dynamics)

    def arrays(self) -> Any:
        """The arrays the step reads and writes, by name (:data:`~prs3_env.envs.kernel.
        StepArrays`): made at each call, so that it always holds the arrays the batch has now
        (the reference rows grow)."""
        return kernel.StepArrays(self.consts, self.ints, self.floats, self.addr, self.drive,
                                 self.pstate, self.schedule, self.pending, self.obs_const,
                                 self.obs_state, self.ref_scaled, self.ref_raw, self.true,
                                 self.obs, self.out)

    def _compiled(self, function: Any, *tail: Any) -> tuple[Callable[..., None], Any]:
        """``function``'s compiled entry point for a call ``(lo, hi, arrays, *tail)`` on this
        batch's arrays, and those arrays (:meth:`arrays`, made again after the tables change:
        :meth:`_forget_arrays`).

        numba finds the types of a call's arguments on every call; for a named tuple of
        arrays it does so in Python, about 8 us a call (measured: 12 us against the 4 us of
        the same arrays passed one by one), paid once per chunk of a step and holding the
        GIL. The entry point of the signature those types give skips that search: it is what
        the dispatcher calls once it has found them, and these arrays are all it is given."""
        if self._step_arrays is None:
            self._step_arrays, self._entries = self.arrays(), {}
        entry = self._entries.get(function)
        if entry is None:
            args = (0, 0, self._step_arrays, *tail)
            entry = function.compile(tuple(function.typeof_pyval(x) for x in args))
            self._entries[function] = entry
        return entry, self._step_arrays

    def _forget_arrays(self) -> None:
        """The tables were made anew: the next step gathers them (and their entry points)
        again."""
        self._step_arrays = None
        self._entries = {}

    def set_plant(self, i: int, plant: Plant, setting: EnvSettings) -> None:
        """Environment i runs on ``plant`` (another robot as built of the same drawing, or
        the same robot) with ``setting`` from its next :meth:`reset` on."""
        if setting.action_latency > self.pending.shape[1]:
            raise ValueError(f"environment {i}'s action latency {setting.action_latency} does "
                             "not fit the batch's action queue")
        self.plants[i] = plant
        self.settings[i] = setting
        plant.bind_state(self.pstate[i])
        self.addr[i] = plant.addresses
        self.drive[i] = plant.drive.packed
        self.schedule[i] = plant.schedule(setting.compute_delay)
        self.ints[i, INT.latency] = setting.action_latency
        self._noisy = [j for j, s in enumerate(self.settings) if s.sensor_noise]

    def _grow_reference(self, rows: int) -> None:
        """Room for ``rows`` reference rows in every environment's tables."""
        cap = self.ref_scaled.shape[1]
        if rows <= cap:
            return
        cap = max(rows, 2 * cap)
        scaled = np.zeros((self.n, cap, self.ref_scaled.shape[2]))
        raw = np.zeros((self.n, cap, REF_RAW))
        old = self.ref_scaled.shape[1]
        scaled[:, :old], raw[:, :old] = self.ref_scaled, self.ref_raw
        self.ref_scaled, self.ref_raw = scaled, raw
        self._forget_arrays()
        for i, builder in enumerate(self.builders):
            builder.ref_scaled, builder.ref_raw = scaled[i], raw[i]

    def __getstate__(self) -> dict[str, Any]:
        """``pickle`` and ``copy.deepcopy``: everything but the thread pool; the copy binds its
        plants and builders to its own arrays and makes its own addresses."""
        state = dict(self.__dict__)
        state["_pool"] = None
        state["_step_arrays"], state["_entries"] = None, {}  # compiled code: made again
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        for i, (plant, builder) in enumerate(zip(self.plants, self.builders, strict=True)):
            plant.bind_state(self.pstate[i])
            builder.bind(self.obs_state[i], self.ref_scaled[i], self.ref_raw[i])
            self.addr[i] = plant.addresses

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    # --- reset -----------------------------------------------------------------------------
    def reset(self, i: int, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Start environment i's episode; ``options``: ``reference``, ``initial_pose``,
        ``perturbation``. Its observation is ``obs[i]``; returns its info.

        Raises ``ValueError`` (naming the time and the coordinate) when the reference's first
        block leaves the workspace, and :class:`~prs3_env.robot.kinematics.KinematicsError`
        when the initial pose is outside it.
        """
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; accepted: "
                             f"{', '.join(RESET_OPTIONS)}")
        setting, rng, plant = self.settings[i], self.rng(i), self.plants[i]
        reference = self._draw_reference(options.get("reference", setting.reference), rng)
        sampler = ReferenceSampler(self.params, reference, self.dt, geometry=self._geometry)
        sampler.ensure(1 + self.max_preview)
        given = "initial_pose" in options
        initial = (np.asarray(options["initial_pose"], dtype=float) if given
                   else sampler.pose[0].copy())
        perturbation = options.get("perturbation") or setting.randomization.draw(rng)
        pose, pose_d, qd = self._start_state(initial, rng, check=given)
        if perturbation != plant.perturbation:
            plant.perturb(perturbation)
            self.drive[i] = plant.drive.packed
        plant.reset(pose, pose_d)
        self.references[i], self.samplers[i] = reference, sampler
        ints, floats, row = self.ints[i], self.floats[i], self.out[i]
        ints[INT.k] = 0
        ints[INT.rows] = sampler.rows
        ints[INT.head] = 0
        ints[INT.failure] = kernel.NONE
        self.failures[i] = ""
        self.pending[i] = 0.0
        floats[:] = 0.0  # the episode's sums, the last volts, the noise: none yet
        row[:] = 0.0     # no reward, volts, gap or end yet
        # homing: the counters start at zero here, which the controller takes for the drawing's
        # slider positions of the initial pose (a robot as built is not exactly there)
        now = self._true_now(i)
        floats[FLOATS.slice("homed")] = now[TRUE_ROW.slice("q")]
        self.true[i] = now
        floats[FLOATS.slice("origin")] = (
            sampler.q[0] if pose is initial and not given  # the first sample's, the same IK
            else kinematics.inverse(self.params, pose))
        q_meas = self._measure_at_reset(i, rng)
        self._grow_reference(sampler.rows)
        builder = self.builders[i]
        builder.start_reference(sampler.rows)
        self._rows_written[i] = 0
        self._write_reference(i)
        builder.reset(q_meas, pose, qd)
        self.obs[i] = builder.observe(q_meas, 0, np.zeros(3), first=True)
        info = self.info(i)
        for name in REWARD_TERMS:
            del info[name]
        info["perturbation"] = plant.perturbation
        return info

    def _true_now(self, i: int) -> NDArray[np.float64]:
        """Environment i's true state now (:func:`~prs3_env.sim.period.read_true_state`)."""
        now = np.empty(TRUE_STATE)
        _read_true_state(self.addr[i], now)
        return now

    def _start_state(self, pose: NDArray[np.float64], rng: np.random.Generator,
                     check: bool) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                           NDArray[np.float64]]:
        """The start pose, its rate and the slider velocities [m/s]: ``pose`` at rest (checked
        against the workspace when ``check``: a reference's first sample was), with the reset
        noise's uniform offsets of the slider positions and velocities."""
        if check:
            status = kinematics.workspace_check(self.params, pose)
            if not status.inside:
                raise kinematics.KinematicsError(
                    f"initial_pose {pose.tolist()} is outside the workspace: "
                    + "; ".join(status.violations))
        dq, dqd = self.reset_noise
        if dq == 0.0 and dqd == 0.0:
            return pose, np.zeros(3), np.zeros(3)
        q = kinematics.inverse(self.params, pose) + rng.uniform(-dq, dq, 3)
        noisy = kinematics.forward(self.params, q, guess=pose)
        status = kinematics.workspace_check(self.params, noisy)
        if not status.inside:
            raise kinematics.KinematicsError(
                f"the initial pose with reset noise, {noisy.tolist()}, is outside the "
                "workspace: " + "; ".join(status.violations) + "; reduce reset_noise_scale")
        qd = rng.uniform(-dqd, dqd, 3)
        pose_d, _ = kinematics.task_rates(self.params, noisy, qd)
        return noisy, pose_d, qd

    def _draw_reference(self, source: Any, rng: np.random.Generator) -> Reference:
        if source is None:
            return self.default_reference(self.params, rng)
        if isinstance(source, Reference):
            return source
        if callable(source):
            ref = source(self.params, rng)
            if not isinstance(ref, Reference):
                raise TypeError(f"the reference factory returned {type(ref).__name__}, "
                                "not a prs3_env.references.Reference")
            return ref
        raise TypeError(f"reference must be a Reference or a callable (params, rng) -> "
                        f"Reference, got {type(source).__name__}")

    def _measure_at_reset(self, i: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """The encoders at homing (counts and positions, noise included), as the compiled
        step measures them."""
        floats, row = self.floats[i], self.out[i]
        q = self.true[i, TRUE_ROW.slice("q")].copy()
        noise = self.settings[i].sensor_noise
        if noise:
            q = q + rng.normal(0.0, noise, 3) * self.params.encoder_resolution
        homed = floats[FLOATS.slice("homed")]
        if sensors.encoder_counts_into(self.params.encoder_resolution, q, homed,
                                       floats[FLOATS.slice("origin")],
                                       row[OUTS.slice("counts")],
                                       row[OUTS.slice("q_measured")]) >= 0:
            sensors.position_to_counts(self.params, q, homed)  # raises, naming the channel
        return row[OUTS.slice("q_measured")].copy()

    def _write_reference(self, i: int) -> None:
        """Scale the reference rows environment i's next step needs (sampling a block when
        the sampler has not reached them)."""
        sampler, builder = self.samplers[i], self.builders[i]
        assert sampler is not None
        start = int(self._rows_written[i])
        sampler.ensure(start + 1 + self.max_preview)
        stop = sampler.rows if sampler.ready == sampler.rows else sampler.ready - self.max_preview
        builder.write_reference(start, stop, sampler.rows, sampler.q[start:], sampler.qd[start:],
                                sampler.qdd[start:], sampler.pose[start:])
        self._rows_written[i] = stop

    def samples(self, i: int) -> ReferenceSamples | None:
        """Environment i's whole reference, sampled (the rest of it sampled now)."""
        sampler = self.samplers[i]
        return None if sampler is None else sampler.samples()

    # --- step ------------------------------------------------------------------------------
    def step(self, actions: NDArray[np.float64], active: NDArray[np.bool_] | None = None) -> None:
        """One control period of the environments ``active`` (default: all) for the actions
        ``actions`` (N, 3), finite (volts [V], or normalised); results in :attr:`obs`,
        :attr:`out`, :attr:`true` and :attr:`failures`."""
        ints = self.ints
        if active is None:
            ints[:, INT.active] = 1
            rows = np.flatnonzero(ints[:, INT.k] + 1 >= self._rows_written).tolist()
        else:
            ints[:, INT.active] = active
            rows = np.flatnonzero(active & (ints[:, INT.k] + 1 >= self._rows_written)
                                  ).tolist()
        for i in rows:  # the reference rows of this step, sampled when first needed
            self._write_reference(i)
        self.out[:, _ACTION] = actions
        if self._noisy:
            physics, arrays = self._compiled(kernel.physics_rows, self._action_map)
            self._run(physics, arrays, self._action_map)
            res = self.params.encoder_resolution
            for i in self._noisy:  # the encoders are read only after a period that held
                if ints[i, INT.active] and ints[i, INT.failure] == kernel.NONE:
                    self.floats[i, _NOISE] = self.rng(i).normal(
                        0.0, self.settings[i].sensor_noise, 3) * res
            measure, arrays = self._compiled(kernel.measure_rows)
            self._run(measure, arrays)
        else:
            step, arrays = self._compiled(kernel.step_rows, self._action_map)
            self._run(step, arrays, self._action_map)
        failures = self.failures
        for i in np.flatnonzero(ints[:, INT.failure] * ints[:, INT.active]).tolist():
            failures[i] = self._failure_message(i)
        self._clear_failures(active)

    def _clear_failures(self, active: NDArray[np.bool_] | None) -> None:
        """Forget the failure messages of the environments that stepped without one."""
        ints, failures = self.ints, self.failures
        for i, message in enumerate(failures):
            if message and ints[i, INT.failure] == kernel.NONE and (
                    active is None or active[i]):
                failures[i] = ""

    def step_one(self, action: NDArray[np.float64]) -> None:
        """:meth:`step` of a batch of one, for the action ``action`` (3,) (the single
        environment's path: the same compiled step, less bookkeeping)."""
        ints, out = self.ints, self.out
        ints[0, INT.active] = 1
        if ints[0, INT.k] + 1 >= self._rows_written[0]:
            self._write_reference(0)
        out[0, _ACTION] = action
        if self._noisy:
            self.step(out[:, _ACTION].copy())
            return
        step, arrays = self._compiled(kernel.step_rows, self._action_map)
        step(0, 1, arrays, self._action_map)
        self.failures[0] = self._failure_message(0) if ints[0, INT.failure] else ""

    def _run(self, function: Callable[..., None], *tables: Any) -> None:
        """``function(lo, hi, *tables)`` over all rows, in chunks that this thread and the
        worker threads take in turn (a worker the machine does not schedule soon leaves its
        share to the others instead of holding the step up)."""
        if self.threads == 1:
            function(0, self.n, *tables)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix="prs3-step")
        chunks = iter(self._chunks)  # next() on it is atomic under the GIL

        def take() -> None:
            for lo, hi in chunks:
                function(lo, hi, *tables)

        futures = [self._pool.submit(take) for _ in range(self.threads - 1)]
        take()
        for future in futures:
            if not future.cancel():  # started: let it finish its chunk
                future.result()

    def _failure_message(self, i: int) -> str:
        """Why environment i's last step failed, as the environments report it."""
        code = int(self.ints[i, INT.failure])
        index = int(self.ints[i, INT.failure_index])
        value = float(self.out[i, OUTPUT.failure_value])
        p, plant, limits = self.params, self.plants[i], self.physics_limits
        t = plant.time
        if code == kernel.DIVERGED:
            return (f"physics: simulation diverged at t={t:.4f} s: "
                    f"{plant.divergence() or 'MuJoCo warning(s)'}")
        if code == kernel.NON_FINITE:
            name = ("position", "velocity", "acceleration")[index // 3]
            return f"physics: slider {index % 3} {name} is {value} at t = {t:.3f} s"
        if code == kernel.GAP_LIMIT:
            return (f"physics: loop-closure gap {value * 1e3:.3f} mm at t = {t:.3f} s, over the "
                    f"{limits.max_gap * 1e3:g} mm limit (the closed chain came apart)")
        if code in (kernel.SPEED_LIMIT, kernel.ACCELERATION_LIMIT):
            speed = code == kernel.SPEED_LIMIT
            name, unit = ("velocity", "m/s") if speed else ("acceleration", "m/s^2")
            limit = float(self.consts[CONST.max_speed if speed else CONST.max_acceleration])
            why = (f"{limits.speed_factor:g} x what the peak force gives over the stroke" if speed
                   else f"{limits.acceleration_factor:g} x the peak force on the rotor inertia")
            return (f"physics: slider {index} {name} {value:+.3f} {unit} at t = {t:.3f} s, "
                    f"beyond the {limit:.3f} {unit} the drive can reach ({why})")
        if code == kernel.KINEMATICS:
            q = self.out[i, OUTS.slice("q_measured")].copy()
            return "kinematics: " + tracking_failure(index, q, self.builders[i].forward.max_iter,
                                                     value)
        if code == kernel.END_STOP:
            return f"end_stop: slider {index} at {value:.5f} m reached its end stop"
        if code == kernel.ROD_ANGLE:
            return (f"rod_angle: rod {index} at {value:.4f} rad is past its joint limits "
                    f"[{p.rod_elevation_min:.4f}, {p.rod_elevation_max:.4f}] rad")
        # an encoder count beyond 64 bits: what the encoder model says of it
        q = self.true[i, TRUE_ROW.slice("q")] + self.floats[i, FLOATS.slice("noise")]
        sensors.position_to_counts(p, q, self.floats[i, FLOATS.slice("homed")])
        raise AssertionError(f"encoder failure without an encoder error at slider {index}")

    # --- what the environments report ------------------------------------------------------
    def info(self, i: int) -> dict[str, Any]:
        """Environment i's information after its last step or reset (SI units)."""
        return self._info(i)

    def _info(self, rows: int | slice) -> dict[str, Any]:
        """The information of environment ``rows`` (an int: its values, floats for scalars)
        or of every environment (``slice(None)``: arrays over the environments, fresh, views
        of one copy of the batch's rows): the time, every place of :data:`INFO_ROWS` with an
        ``info`` key (:data:`INFO_ENTRIES`), the failure, the episode's metrics."""
        k = self.ints[rows, INT.k]
        if isinstance(rows, int):  # one environment: its rows, floats for scalars
            sources = (self.true[rows].copy(), self.out[rows].copy(),
                       self.ref_raw[rows, k].copy())
            info: dict[str, Any] = {"time": k * self.dt}
            for key, source, at in _INFO_BY_KIND["array"]:
                info[key] = sources[source][at]
            for key, source, at in _INFO_BY_KIND["integer"]:
                info[key] = sources[source][at].astype(np.int64)
            for key, source, at in _INFO_BY_KIND["scalar"]:
                info[key] = float(sources[source][at])
        else:
            sources = (self.true.copy(), self.out.copy(), self.ref_raw[np.arange(self.n), k])
            info = {"time": k * self.dt}
            for key, source, at in _INFO_BY_KIND["array"]:
                info[key] = sources[source][:, at]
            for key, source, at in _INFO_BY_KIND["integer"]:
                info[key] = sources[source][:, at].astype(np.int64)
            for key, source, at in _INFO_BY_KIND["scalar"]:
                info[key] = sources[source][:, at]
        info["failure"] = (self.failures[rows] if isinstance(rows, int)
                           else np.array(self.failures, dtype=object))
        info["metrics"] = self._metrics(self.floats[rows], k)
        return info

    @staticmethod
    def _metrics(floats: NDArray[np.float64], k: Any) -> dict[str, Any]:
        """``info["metrics"]`` of one environment (its float row (F,), ``k`` its steps) or of
        every environment (rows (n, F), ``k`` (n,)): the episode so far, over its ``k`` steps
        (the reset's state not counted): the true sliders' RMS error against the reference
        [m] (3,), the share of steps with a DAC-saturated component (``|V| >= dac_range -
        dac_lsb``, as ``experiments/harness.py`` counts it), the steps."""
        one = floats.ndim == 1  # the single environment's path, every step: plain numbers
        steps: Any = max(int(k), 1) if one else np.maximum(k, 1)
        saturation = floats[..., FLOAT.saturated] / steps
        return {"tracking_rms_m": np.sqrt(floats[..., _SQUARED_ERROR]
                                          / (steps if one else steps[:, None])),
                "saturation_fraction": float(saturation) if one else saturation,
                "steps": int(k) if one else k.copy()}

    def infos(self) -> dict[str, Any]:
        """Every environment's information after the last step, as arrays (first axis: the
        environment; fresh arrays, views of one copy of the batch's rows)."""
        return self._info(slice(None))

    def frame_skip(self, i: int) -> int:
        """Physics steps per control period of environment i."""
        return int(self.schedule[i, 1] + self.schedule[i, 3])


def check_settings(params: RobotParams, sensor_noise: float, randomization: Any,
                   action_latency: int, compute_delay: float,
                   reference: ReferenceSource | None) -> EnvSettings:
    """One environment's settings, checked (``ValueError`` naming the argument)."""
    if not (isinstance(sensor_noise, int | float) and math.isfinite(sensor_noise)
            and sensor_noise >= 0.0):
        raise ValueError(f"sensor_noise must be a non-negative number of encoder counts, "
                         f"got {sensor_noise}")
    if int(action_latency) != action_latency or action_latency < 0:
        raise ValueError(f"action_latency must be a whole number of control periods >= 0, "
                         f"got {action_latency}")
    if not (isinstance(compute_delay, int | float) and math.isfinite(compute_delay)
            and 0.0 <= compute_delay < params.control_period):
        raise ValueError(f"compute_delay must lie in [0, {params.control_period}) s "
                         f"(the DAC is written within the period), got {compute_delay}")
    return EnvSettings(reference, float(sensor_noise), RandomizationOptions.of(randomization),
                       int(action_latency), float(compute_delay))


def perturbation_of(value: Any) -> PlantPerturbation | None:
    """A reset's ``perturbation`` option: a :class:`PlantPerturbation` or None."""
    if value is None or isinstance(value, PlantPerturbation):
        return value
    raise TypeError(f"perturbation must be a PlantPerturbation, got {type(value).__name__}")
