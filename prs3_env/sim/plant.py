"""The simulated robot: MuJoCo closed-chain plant driven by amplifier voltages.

:class:`Plant` owns a ``mujoco.MjModel`` / ``MjData`` pair built from a
:class:`~prs3_env.robot.params.RobotParams` (as built, when the robot file says how the built
robot differs from its drawing). Its input is the three amplifier command voltages [V]: each
control period :meth:`Plant.step` holds the previous period's output for the computation delay,
then the new one for the rest of the period, over physics steps no longer than
``options.timestep``. The plant models what lies after the DAC: the drives
(:mod:`prs3_env.sim.drive`: current-mode amplifiers with their peak, continuous and bus-voltage
limits, motors with their back-EMF, ball screws with their losses, dry friction), the mechanism,
viscous friction and end stops. DAC saturation and quantisation belong to the electronics and
live in :mod:`prs3_env.robot.sensors`, applied by whoever stands for the PC (environment or
bridge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import kinematics
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.dynamics.parameters import BODIES, leg_frame
from prs3_env.robot.params import RobotParams
from prs3_env.sim.assembly import assemble
from prs3_env.sim.drive import Drive, DriveConstants
from prs3_env.sim.mjcf import (
    PLATFORM_BODY,
    PLATFORM_JOINT,
    SimOptions,
    actuator_name,
    build_model,
    hinge_name,
    rod_end_site,
    slide_name,
    sphere_site,
)

#: Time from the encoders' sampling to the DAC's write [s], the real loop's: the paper measured
#: its controller's mean execution time, encoder reads and D/A conversions included, under 4 ms
#: (section 4.3); with the cycles above the mean and the card accesses, the default takes half
#: the period, which the physics step divides exactly. The environments and the emulated cards
#: use it.
DEFAULT_COMPUTE_DELAY = 0.005


@dataclass(frozen=True)
class PlantPerturbation:
    """The simulated robot's deviation from its robot file (domain randomisation, robustness).

    mass_scale: factor on the masses and inertias of carriages, rods and platform;
    friction_scale: factor on viscous, Coulomb and breakaway friction;
    gain_scale: factor on the amplifiers' transconductance (A/V). All 1.0: the robot file's.
    """

    mass_scale: float = 1.0
    friction_scale: float = 1.0
    gain_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mass_scale", "friction_scale", "gain_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PlantPerturbation.{name} must be positive, got {value}")


class PlantError(RuntimeError):
    """The simulation diverged or was given an invalid input or state."""


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the true simulated state (base frame, SI units).

    time [s]; q, qd: slider positions [m] and velocities [m/s]; rod_elevation [rad];
    pose: true task pose (z [m], roll [rad], pitch [rad]) of the platform body; position [m],
    rotation and yaw [rad] of the platform; current: amplifier currents [A]; force: slider
    forces from the motors [N].
    """

    time: float
    q: NDArray
    qd: NDArray
    rod_elevation: NDArray
    pose: NDArray
    position: NDArray
    rotation: NDArray
    yaw: float
    current: NDArray
    force: NDArray


class Plant:
    """MuJoCo closed-chain model of the 3-PRS with voltage inputs.

    Args:
        params: the robot (default: the bundled robot file).
        options: numerical settings (:class:`~prs3_env.sim.mjcf.SimOptions`).

    ``model`` and ``data`` are the MuJoCo objects; ``drive`` the drives' state.
    """

    def __init__(self, params: RobotParams | None = None,
                 options: SimOptions | None = None) -> None:
        self.params = params or RobotParams.default()
        self.options = options or SimOptions()
        self.period = self.params.control_period
        self.model = build_model(self.params, self.options)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._slide_qpos = np.array([m.joint(slide_name(i)).qposadr[0] for i in range(3)])
        self._slide_dof = np.array([m.joint(slide_name(i)).dofadr[0] for i in range(3)])
        self._hinge_qpos = np.array([m.joint(hinge_name(i)).qposadr[0] for i in range(3)])
        self._hinge_dof = np.array([m.joint(hinge_name(i)).dofadr[0] for i in range(3)])
        free = m.joint(PLATFORM_JOINT)
        self._free_qpos = int(free.qposadr[0])
        self._free_dof = int(free.dofadr[0])
        self._platform_body = m.body(PLATFORM_BODY).id
        self._actuators = np.array([m.actuator(actuator_name(i)).id for i in range(3)])
        site_a = [m.site(rod_end_site(i)).id for i in range(3)]
        site_b = [m.site(sphere_site(i)).id for i in range(3)]
        # views into data.site_xpos (fixed buffers) for a cheap per-substep violation check
        self._site_a, self._site_b = np.array(site_a), np.array(site_b)
        self._ends = self.data.site_xpos[site_a[0]:site_a[0] + 3]
        self._spheres = self.data.site_xpos[site_b[0]:site_b[0] + 3]
        if list(np.diff(site_a)) != [1, 1] or list(np.diff(site_b)) != [1, 1]:
            raise PlantError("model sites are not laid out as expected (rod ends, spheres)")
        # Strided views of the joint coordinates (the builder lays out slide i, hinge i in turn).
        if list(self._slide_qpos) != [0, 2, 4] or list(self._hinge_qpos) != [1, 3, 5] or \
                list(self._slide_dof) != [0, 2, 4] or list(self._hinge_dof) != [1, 3, 5]:
            raise PlantError("unexpected joint layout in the generated model")
        self._q_view = self.data.qpos[0:6:2]
        self._qd_view = self.data.qvel[0:6:2]
        self._psi_view = self.data.qpos[1:6:2]
        self._ctrl_view = self.data.ctrl[0:3]
        self._friction_view = self.model.dof_frictionloss[0:6:2]
        if list(self._actuators) != [0, 1, 2]:
            raise PlantError("unexpected actuator layout in the generated model")
        self.drive = Drive(DriveConstants.from_params(self.params), self.options.friction)
        self._moving_bodies = np.array([m.body(f"carriage{i}").id for i in range(3)]
                                       + [m.body(f"rod{i}").id for i in range(3)]
                                       + [self._platform_body])
        self._nominal = {
            "body_mass": m.body_mass.copy(), "body_inertia": m.body_inertia.copy(),
            "dof_damping": m.dof_damping.copy()}
        self.perturbation = PlantPerturbation()
        self._truth: DynamicModel | None = None
        self.reset()

    def perturb(self, perturbation: PlantPerturbation) -> None:
        """Change masses, friction and amplifier gain from their robot-file values (in place)."""
        m, nom = self.model, self._nominal
        bodies, slides = self._moving_bodies, self._slide_dof
        m.body_mass[bodies] = nom["body_mass"][bodies] * perturbation.mass_scale
        m.body_inertia[bodies] = nom["body_inertia"][bodies] * perturbation.mass_scale
        m.dof_damping[slides] = nom["dof_damping"][slides] * perturbation.friction_scale
        self.drive = Drive(DriveConstants.from_params(
            self.params, perturbation.mass_scale, perturbation.friction_scale,
            perturbation.gain_scale), self.options.friction)
        self.perturbation = perturbation

    # --- state ------------------------------------------------------------------------------
    def reset(self, pose: ArrayLike | None = None, pose_d: ArrayLike | None = None) -> None:
        """Put the robot at a task pose (default: home), at rest or moving; cold drives.

        pose: (z [m], roll [rad], pitch [rad]); pose_d: its rate (default zero). A robot built
        to its drawing is assembled exactly at the pose. A robot as built has its sliders where
        the drawing's inverse kinematics puts them for the pose, less its homing offsets (so that
        its encoders, homed here, read the drawing's values), and its platform wherever the
        built geometry then puts it. Raises :class:`~prs3_env.robot.kinematics.KinematicsError`
        when the pose is outside the stroke.
        """
        x = np.array(self.params.home_pose if pose is None else pose, dtype=float)
        xd = np.zeros(3) if pose_d is None else np.asarray(pose_d, dtype=float)
        kinematics.inverse(self.params, x)  # raises with a clear message when out of stroke
        mujoco.mj_resetData(self.model, self.data)
        if self.params.is_as_built:
            q, qd, psi, psi_d, position, rotation, velocity, omega = self._built_state(x, xd)
        else:
            mot = kinematics.platform_motion(self.params, x, xd)
            psi = kinematics.rod_elevations(self.params, x)
            u, _ = kinematics.leg_frames(self.params)
            sph_d = mot.velocity[0][None] + np.cross(mot.angular_velocity[0][None],
                                                     kinematics.sphere_centres(self.params, x)
                                                     - mot.position[0][None])
            psi_d = np.einsum("ij,ij->i", sph_d, u) / (self.params.rod_length * np.sin(psi))
            q, qd = mot.q[0], mot.qd[0]
            position, rotation = mot.position[0], mot.rotation[0]
            velocity, omega = mot.velocity[0], mot.angular_velocity[0]
        qpos, qvel = self.data.qpos, self.data.qvel
        qpos[self._slide_qpos] = q
        qpos[self._hinge_qpos] = psi
        qpos[self._free_qpos:self._free_qpos + 3] = position
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation).ravel())
        qpos[self._free_qpos + 3:self._free_qpos + 7] = quat
        qvel[self._slide_dof] = qd
        qvel[self._hinge_dof] = psi_d
        qvel[self._free_dof:self._free_dof + 3] = velocity
        # free-joint angular velocity is expressed in the body frame
        qvel[self._free_dof + 3:self._free_dof + 6] = rotation.T @ omega
        self.drive.reset()
        self._accel = [0.0, 0.0, 0.0]
        self._charge, self._charge_time = [0.0, 0.0, 0.0], 0.0
        mujoco.mj_forward(self.model, self.data)

    def _built_state(self, pose: NDArray, pose_d: NDArray, eps: float = 1e-7) -> tuple:
        """Sliders, rods and platform of the robot as built for a pose the drawing commands:
        positions, and velocities by central differences of the assembly along the sliders'
        rates (exact to about eps^2)."""
        design = self.params.design()
        offset = np.asarray(self.params.slider_height_offset)
        q = kinematics.inverse(design, pose) + offset
        qd, _ = kinematics.joint_rates(design, pose, pose_d)
        here = assemble(self.params, q)
        ahead = assemble(self.params, q + eps * qd, here.rod_elevation)
        behind = assemble(self.params, q - eps * qd, here.rod_elevation)
        psi_d = (ahead.rod_elevation - behind.rod_elevation) / (2 * eps)
        velocity = (ahead.position - behind.position) / (2 * eps)
        r_dot = (ahead.rotation - behind.rotation) / (2 * eps)
        w = r_dot @ here.rotation.T                      # skew(omega)
        omega = np.array([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]]) / 2.0
        return (q, qd, here.rod_elevation, psi_d, here.position, here.rotation, velocity, omega)

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return float(self.data.time)

    @property
    def q(self) -> NDArray:
        """True slider positions [m] (a copy)."""
        return self._q_view.copy()

    @property
    def qd(self) -> NDArray:
        """True slider velocities [m/s] (a copy)."""
        return self._qd_view.copy()

    @property
    def rod_elevation(self) -> NDArray:
        """True rod elevations [rad] (a copy)."""
        return self._psi_view.copy()

    @property
    def mean_current(self) -> NDArray:
        """Amplifier output currents [A] averaged over the last :meth:`step` (the period, both
        DAC values and every limit included; zeros before the first step)."""
        t = self._charge_time
        return np.array(self._charge) / t if t > 0.0 else np.zeros(3)

    @property
    def current(self) -> NDArray:
        """Amplifier output currents [A] of the last step (saturated at the peak current)."""
        return self.data.actuator_force[self._actuators].copy()

    def pose(self) -> NDArray:
        """True task pose (z [m], roll [rad], pitch [rad]) of the simulated platform."""
        r = self.data.xmat[self._platform_body]
        return np.array([self.data.xpos[self._platform_body, 2], math.atan2(r[7], r[8]),
                         math.atan2(-r[6], math.hypot(r[7], r[8]))])

    def state(self) -> PlantState:
        """Snapshot of the true state (positions are those of the last kinematics pass)."""
        r = self.data.xmat[self._platform_body].reshape(3, 3).copy()
        return PlantState(
            time=self.time, q=self.q, qd=self.qd,
            rod_elevation=self.rod_elevation, pose=self.pose(),
            position=self.data.xpos[self._platform_body].copy(), rotation=r,
            yaw=math.atan2(r[1, 0], r[0, 0]), current=self.current,
            force=self.data.qfrc_actuator[self._slide_dof].copy())

    def constraint_violation(self) -> float:
        """Worst loop-closure distance now: rod end to its sphere centre [m]."""
        return math.sqrt(self._squared_violation())

    def _squared_violation(self) -> float:
        """Largest squared rod-end-to-sphere distance [m^2] (plain floats: this runs every
        physics step)."""
        a = self._ends.tolist()
        b = self._spheres.tolist()
        return max((a[i][0] - b[i][0]) ** 2 + (a[i][1] - b[i][1]) ** 2 + (a[i][2] - b[i][2]) ** 2
                   for i in range(3))

    # --- stepping ---------------------------------------------------------------------------
    def step(self, voltage: ArrayLike, previous: ArrayLike | None = None,
             delay: float = 0.0) -> float:
        """One control period: ``previous`` [V] for ``delay`` seconds, then ``voltage`` [V].

        The real loop samples its encoders at the start of the period and writes its DAC a
        computation later: ``delay`` [s] (0 <= delay < period) is that time, ``previous`` what
        the DAC holds until then (default: ``voltage``). Each part is simulated in equal physics
        steps no longer than ``options.timestep``. Returns the worst loop-closure violation over
        the period [m]; a non-finite voltage raises ``ValueError`` naming the channel; a
        diverged simulation raises :class:`PlantError`.
        """
        v = _volts(voltage, "voltage")
        if not 0.0 <= delay < self.period:
            raise ValueError(f"delay must lie in [0, {self.period}) s, got {delay}")
        self._charge, self._charge_time = [0.0, 0.0, 0.0], 0.0
        if previous is None or delay == 0.0:
            return self.advance(v, self.period)
        first = self.advance(_volts(previous, "previous"), delay)
        return max(first, self.advance(v, self.period - delay))

    def advance(self, voltage: ArrayLike, duration: float) -> float:
        """Hold amplifier voltages [V] for ``duration`` seconds of physics (equal steps of at
        most ``options.timestep``); the worst loop-closure violation [m] (see :meth:`step`)."""
        v = _volts(voltage, "voltage").tolist()
        n = self.options.steps_of(duration)
        if n == 0:
            return 0.0
        h = duration / n
        model, data, drive = self.model, self.data, self.drive
        model.opt.timestep = h
        worst = 0.0
        charge = [0.0, 0.0, 0.0]
        for _ in range(n):
            before = self._qd_view.tolist()
            current, level = drive.substep(v, before, self._accel, h)
            charge = [c + i * h for c, i in zip(charge, current, strict=True)]
            self._ctrl_view[:] = current
            self._friction_view[:] = level
            mujoco.mj_step(model, data)
            mujoco.mj_kinematics(model, data)
            # the sliders' mean acceleration over the step (RK4 leaves qacc of one stage)
            self._accel = [(a - b) / h for a, b in zip(self._qd_view.tolist(), before,
                                                       strict=True)]
            worst = max(worst, self._squared_violation())
        self._charge = [a + b for a, b in zip(self._charge, charge, strict=True)]
        self._charge_time += duration
        problem = self.divergence()
        if problem:
            raise PlantError(f"simulation diverged at t={self.time:.4f} s: {problem}")
        return math.sqrt(worst)

    def step_lengths(self, delay: float = 0.0) -> list[float]:
        """The physics steps [s] of one control period with a computation delay ``delay``."""
        parts = [self.period] if delay <= 0.0 else [delay, self.period - delay]
        return [part / n for part in parts for n in [self.options.steps_of(part)]
                for _ in range(n)]

    def steps_per_period(self, delay: float = 0.0) -> int:
        """Physics steps in one control period with a computation delay ``delay`` [s]."""
        return len(self.step_lengths(delay))

    def divergence(self) -> str | None:
        """Why the simulation can no longer be trusted (MuJoCo warnings, NaN state), or None.

        MuJoCo checks positions, velocities and accelerations at every step (NaN or huge values
        give mjWARN_BADQPOS / BADQVEL / BADQACC, and it resets the state itself) and counts its
        warnings in ``data.warning``; any count since the last reset means the run diverged.
        """
        counts = self.data.warning.number.tolist()
        if any(counts):
            names = [mujoco.mjtWarning(i).name for i, n in enumerate(counts) if n]
            return f"MuJoCo warning(s) {', '.join(names)}"
        return None

    # --- statics and parameters ----------------------------------------------------------
    def gravity_voltage(self, pose: ArrayLike | None = None) -> NDArray:
        """Amplifier voltages [V] whose slider forces statically balance gravity at a pose
        (default: home) on this plant's robot file: ``G(q) / force_per_volt``, with G from the
        robot file's own dynamic model (a simulator may know its own truth; a controller uses
        an identified model)."""
        x = np.asarray(self.params.home_pose if pose is None else pose, dtype=float)
        if self._truth is None:
            self._truth = DynamicModel.from_params(self.params)
        q = kinematics.inverse(self.params, x)
        return self._truth.force_to_volts(self._truth.gravity(q, x))

    def standard_parameters(self) -> NDArray[np.float64]:
        """The 79 standard parameters of the simulated robot as MuJoCo holds them now
        (perturbation included), in the order of
        :func:`prs3_env.robot.dynamics.standard_parameter_names`."""
        m = self.model
        frames = {f"rod{i}": leg_frame(kinematics.leg_angles(self.params)[i]) for i in range(3)}
        phi = [_inertial_of_body(m, b, frames.get(b)) for b in BODIES]
        dofs = self._slide_dof
        drive = np.concatenate([m.dof_armature[dofs], m.dof_damping[dofs],
                                m.dof_frictionloss[dofs]])
        return np.concatenate([*phi, drive])


    # --- accelerations and copies ----------------------------------------------------------
    @property
    def qdd(self) -> NDArray:
        """True slider accelerations [m/s^2] of the last physics step (a copy): MuJoCo's
        ``qacc``, which after an RK4 step is the stages' weighted combination."""
        return self.data.qacc[self._slide_dof].copy()

    def __getstate__(self) -> dict[str, Any]:
        """State for ``pickle`` and ``copy.deepcopy``.

        The MuJoCo model and data pickle themselves with every buffer, so a copy steps on bit
        for bit; the NumPy views this plant keeps into the data's buffers would come back as
        detached arrays, so each is stored as the place it views and rebuilt on the copy.
        """
        state = dict(self.__dict__)
        views = {}
        for name, value in self.__dict__.items():
            if isinstance(value, np.ndarray):
                for owner in ("data", "model"):
                    where = DataView.of(getattr(self, owner), value)
                    if where is not None:
                        views[name] = (owner, where)
                        del state[name]
                        break
        state["_data_views"] = views
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        views = state.pop("_data_views")
        self.__dict__.update(state)
        for name, (owner, where) in views.items():
            setattr(self, name, where.bind(getattr(self, owner)))


@dataclass(frozen=True)
class DataView:
    """Where a NumPy view looks into an ``MjData`` (or ``MjModel``) buffer: the field, byte
    offset, shape and strides, so that the same view can be made on a copy."""

    field: str
    offset: int
    shape: tuple[int, ...]
    strides: tuple[int, ...]

    @classmethod
    def of(cls, data: mujoco.MjData, array: NDArray) -> DataView | None:
        """The place ``array`` views in ``data``, or None when it owns its memory."""
        if array.base is None:
            return None
        start = array.__array_interface__["data"][0]
        for name in dir(data):
            if name.startswith("_"):
                continue
            buf = getattr(data, name, None)
            if not isinstance(buf, np.ndarray) or buf.size == 0 or buf.dtype != array.dtype:
                continue
            offset = start - buf.__array_interface__["data"][0]
            if 0 <= offset < buf.nbytes and np.shares_memory(array, buf):
                return cls(name, offset, array.shape, array.strides)
        return None

    def bind(self, data: mujoco.MjData) -> NDArray:
        """The same view on ``data``."""
        buf = getattr(data, self.field)
        return np.ndarray(self.shape, buf.dtype, buffer=buf, offset=self.offset,
                          strides=self.strides)


def _inertial_of_body(model: mujoco.MjModel, name: str,
                      frame: NDArray | None = None) -> NDArray[np.float64]:
    """(m, h, I about the body origin) of a MuJoCo body: 10 values, in the MuJoCo body frame
    or, given ``frame`` (columns: the axes of another frame at the same origin, in MuJoCo body
    coordinates), in that frame."""
    b = model.body(name)
    m = float(b.mass[0])
    c = np.array(b.ipos)
    rot: NDArray[np.float64] = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.array(b.iquat))
    rot = rot.reshape(3, 3)
    i_com = rot @ np.diag(b.inertia) @ rot.T
    i_o = i_com + m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
    h = m * c
    if frame is not None:
        h, i_o = frame.T @ h, frame.T @ i_o @ frame
    return np.array([m, *h, i_o[0, 0], i_o[0, 1], i_o[0, 2], i_o[1, 1], i_o[1, 2], i_o[2, 2]])


def _volts(voltage: ArrayLike, name: str) -> NDArray[np.float64]:
    """Three finite amplifier voltages [V]; ValueError naming the channel otherwise."""
    v = np.asarray(voltage, dtype=float)
    if v.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        i = int(np.flatnonzero(~np.isfinite(v))[0])
        raise ValueError(f"{name}[{i}] is {v[i]}: amplifier inputs must be finite volts")
    return v
