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

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import kinematics
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.dynamics.parameters import BODIES, leg_frame
from prs3_env.robot.params import RobotParams
from prs3_env.sim import period as kernel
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

#: Time from the encoders' sampling to the DAC's write [s]. The paper measured its controller's
#: *mean* execution time, encoder reads and D/A conversions included, under 4 ms (section 4.3).
#: This default is pessimistic on purpose: half the period, above the paper's mean, for the
#: cycles above the mean and a non-real-time kernel's jitter (the physics step divides it
#: exactly). The environments and the emulated cards use it; ``experiments/paper_lab.py`` runs
#: the paper's 4 ms (``docs/simulation.md``, "The loop's timing").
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


#: How many assembled start states (task pose and rate -> joint state) a plant keeps.
ASSEMBLIES_KEPT = 16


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

    ``model`` and ``data`` are the MuJoCo objects; ``drive`` the drives' state. A control
    period runs in one compiled call (:mod:`prs3_env.sim.period`) that works on MuJoCo's
    memory in place and holds no GIL.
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
        self._site_a, self._site_b = np.array(site_a), np.array(site_b)
        if list(np.diff(site_a)) != [1, 1] or list(np.diff(site_b)) != [1, 1]:
            raise PlantError("model sites are not laid out as expected (rod ends, spheres)")
        # Strided views of the joint coordinates (the builder lays out slide i, hinge i in turn).
        if list(self._slide_qpos) != [0, 2, 4] or list(self._hinge_qpos) != [1, 3, 5] or \
                list(self._slide_dof) != [0, 2, 4] or list(self._hinge_dof) != [1, 3, 5]:
            raise PlantError("unexpected joint layout in the generated model")
        if list(self._actuators) != [0, 1, 2]:
            raise PlantError("unexpected actuator layout in the generated model")
        #: the running state the compiled period updates (drives, accelerations, charge)
        self.kernel_state = np.zeros(kernel.PLANT_STATE)
        self.drive = self._new_drive(DriveConstants.from_params(self.params))
        self._bind_views()
        self._schedules: dict[float, tuple[float, int, float, int]] = {}
        self._assemblies: dict[tuple[float, ...], tuple[NDArray, NDArray]] = {}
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
        self.drive = self._new_drive(DriveConstants.from_params(
            self.params, perturbation.mass_scale, perturbation.friction_scale,
            perturbation.gain_scale))
        self.perturbation = perturbation

    def _bind_views(self) -> None:
        """Views into this plant's MuJoCo buffers (the slides' and hinges' coordinates, the
        rod ends and spheres), the drives' state as a part of the plant's, and no address row
        yet (made on first use)."""
        site_a, site_b = int(self._site_a[0]), int(self._site_b[0])
        self._ends = self.data.site_xpos[site_a:site_a + 3]
        self._spheres = self.data.site_xpos[site_b:site_b + 3]
        self._q_view = self.data.qpos[0:6:2]
        self._qd_view = self.data.qvel[0:6:2]
        self._psi_view = self.data.qpos[1:6:2]
        self.drive.state = self.kernel_state[kernel.PLANT_ROW.slice("drive")]
        self._addresses: NDArray[np.int64] | None = None

    def bind_state(self, row: NDArray[np.float64]) -> None:
        """Keep the running state (:attr:`kernel_state`, the drives' state with it) in ``row``
        (:data:`~prs3_env.sim.period.PLANT_STATE` float64 values, such as a row of a batch's
        table), its values carried over."""
        if row.shape != (kernel.PLANT_STATE,) or row.dtype != np.float64:
            raise ValueError(f"a plant's state row is {kernel.PLANT_STATE} float64 values, got "
                             f"{row.shape} {row.dtype}")
        row[:] = self.kernel_state
        self.kernel_state = row
        self.drive.state = row[kernel.PLANT_ROW.slice("drive")]

    def _new_drive(self, constants: DriveConstants) -> Drive:
        """Drives of these constants whose state is this plant's (cold)."""
        return Drive(constants, self.options.friction,
                     self.kernel_state[kernel.PLANT_ROW.slice("drive")])

    @property
    def addresses(self) -> NDArray[np.int64]:
        """The address row of this plant's MuJoCo model and data for the compiled period
        (:func:`prs3_env.sim.period.plant_addresses`), made on first use: a copy of the plant
        has its own model and data, and makes its own."""
        if self._addresses is None:
            self._addresses = kernel.plant_addresses(self.model, self.data,
                                                     self._platform_body,
                                                     int(self._site_a[0]),
                                                     int(self._site_b[0]))
        return self._addresses

    def schedule(self, delay: float = 0.0) -> tuple[float, int, float, int]:
        """The parts of a control period with computation delay ``delay`` [s]: (duration [s]
        and physics steps of the previous output, the same of the new one); no first part
        without a delay."""
        cached = self._schedules.get(delay)
        if cached is None:
            if not 0.0 <= delay < self.period:
                raise ValueError(f"delay must lie in [0, {self.period}) s, got {delay}")
            if delay == 0.0:
                cached = (0.0, 0, self.period, self.options.steps_of(self.period))
            else:
                rest = self.period - delay
                cached = (delay, self.options.steps_of(delay), rest, self.options.steps_of(rest))
            self._schedules[delay] = cached
        return cached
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
        key = (*x.tolist(), *xd.tolist())
        joints = self._assemblies.get(key)
        if joints is None:
            joints = self._assemble(x, xd)
            if len(self._assemblies) >= ASSEMBLIES_KEPT:
                self._assemblies.pop(next(iter(self._assemblies)))
            self._assemblies[key] = joints
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = joints[0]
        self.data.qvel[:] = joints[1]
        self.kernel_state[:] = 0.0  # cold drives, no acceleration, no charge
        mujoco.mj_forward(self.model, self.data)

    def _assemble(self, x: NDArray, xd: NDArray) -> tuple[NDArray, NDArray]:
        """MuJoCo's joint positions and velocities (``qpos``, ``qvel``) of the robot at task pose
        ``x`` moving at ``xd`` (see :meth:`reset`; the geometry alone decides them, so a plant
        keeps the last few it made)."""
        kinematics.inverse(self.params, x)  # raises with a clear message when out of stroke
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
        qpos, qvel = np.zeros(self.model.nq), np.zeros(self.model.nv)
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
        return qpos, qvel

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
        state = self.kernel_state
        t = float(state[kernel.PLANT.charge_time])
        return state[kernel.PLANT_ROW.slice("charge")] / t if t > 0.0 else np.zeros(3)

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
        if previous is None or delay == 0.0:
            first, n_first, second, n_second = 0.0, 0, self.period, self._steps(self.period)
            prev = v
        else:
            first, n_first, second, n_second = self.schedule(delay)
            prev = _volts(previous, "previous")
        gap, status = kernel.advance_period(self.addresses, self.drive.packed, self.kernel_state,
                                            v, prev, first, n_first, second, n_second)
        if status != kernel.OK:
            self._raise_divergence()
        return gap

    def advance(self, voltage: ArrayLike, duration: float) -> float:
        """Hold amplifier voltages [V] for ``duration`` seconds of physics (equal steps of at
        most ``options.timestep``); the worst loop-closure violation [m] (see :meth:`step`).
        The charge adds to the period's (:meth:`step` starts it afresh)."""
        v = _volts(voltage, "voltage")
        n = self._steps(duration)
        if n == 0:
            return 0.0
        worst, status = kernel.advance_part(self.addresses, self.drive.packed, self.kernel_state,
                                            v, float(duration), n)
        if status != kernel.OK:
            self._raise_divergence()
        return math.sqrt(worst)

    def _steps(self, duration: float) -> int:
        return self.options.steps_of(duration)

    def _raise_divergence(self) -> None:
        raise PlantError(f"simulation diverged at t={self.time:.4f} s: "
                         f"{self.divergence() or 'MuJoCo warning(s)'}")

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

    # --- copies ----------------------------------------------------------------------------
    _VIEWS = ("_ends", "_spheres", "_q_view", "_qd_view", "_psi_view", "_addresses")

    def __getstate__(self) -> dict:
        """State for ``pickle`` and ``copy.deepcopy``: the MuJoCo model and data pickle
        themselves with every buffer, so a copy steps on bit for bit; the views into them and
        the address row belong to this model and data, and the copy makes its own."""
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_views()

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

    # --- accelerations ----------------------------------------------------------------------
    @property
    def qdd(self) -> NDArray:
        """True slider accelerations [m/s^2] of the last physics step (a copy): MuJoCo's
        ``qacc``, which after an RK4 step is the stages' weighted combination."""
        return self.data.qacc[self._slide_dof].copy()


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
