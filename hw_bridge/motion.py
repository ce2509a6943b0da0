"""The bridge's own motions of the platform (the rise off the lower stops, the controlled stop,
the landing), and what they share: their settings and a servo on observer estimates.

The robot is vertical and back-drivable: at 0 V its current-mode amplifiers give no torque and
the platform falls onto its lower stops. So the bridge never simply "lets go": it starts from
the platform resting on its lower stops, lifts it to the reference's first pose, hands it to
the policy, and on every way out takes it back, holds it against gravity and lowers it onto
its stops slowly before writing 0 V (:mod:`hw_bridge.rise`, :mod:`hw_bridge.stopping`).

A :class:`ServoMotion` is driven once per control period by :meth:`~ServoMotion.step` with the
encoder positions and returns the voltages to write; it counts its own time in periods, so it
behaves the same in simulated and in wall-clock time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.observer import SliderObserver
from hw_bridge.prediction import check_delay
from hw_bridge.servo import ServoGains, SliderServo
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

#: ``MotionConfig.friction_tolerance`` when commissioning measured each slider's friction: the
#: jog measures it at one speed, within 10 % on the emulated robot as built
MEASURED_FRICTION_TOLERANCE = 0.15


@dataclass(frozen=True)
class MotionConfig:
    """Settings of the bridge's own motions (SI units).

    lower_speed, rise_speed [m/s]: peak slider speed of the landing and of the rise;
    accel [m/s^2]: their acceleration; hold_time [s]: hold against gravity after the brake
    and before handing over to the policy; brake_volts [V]: the brake's command clamp (the
    amplifier's +-10 V input: braking to rest within one 10 ms period from 0.15 m/s takes about
    2 V, from 0.3 m/s about 4 V); motion_volts [V]: the clamp of the hold, rise and landing;
    overtravel [m]: how far below the lower stops the landing's reference ends (it presses the
    sliders onto them); max_overtravel [m]: how far below the robot file's stops it may creep
    when a slider has not come to rest; rest_speed [m/s], rest_time [s]: a slider slower than
    that for that long, pressed below its reference or at its stop, rests; release_time [s]:
    ramp of the command to 0 V once resting; liftoff_time [s]: ramp of the gravity
    feed-forward before the rise; max_error [m]: tracking error that aborts a motion (the
    sensors or the drive cannot be trusted); the open-loop landing after a sensing fault, in
    steps (:class:`hw_bridge.stopping.SensingStop`): breakaway_margin, least multiple of the
    robot file's breakaway friction a step pushes down with (every slider it holds starts to
    slide); pulse_speed [m/s], the speed a push may reach on the least friction of the
    tolerance; catch_share,
    share of the breakaway friction the catch pushes up with after a push (below 1: it cannot
    lift a slider at rest); sensing_margin, multiple of the descent time the friction model
    expects; sensing_release_time [s], the ramp to 0 V after the steps; friction_tolerance,
    the share by which each slider's friction may differ from the robot file's (0.3: the
    steps are planned to stay slow at 0.7 times the robot file's friction and to go down at
    1.3 times it; a built robot's ball nuts and guides scatter by about 0.2, one standard
    deviation, docs/hardware.md); friction_scale, each slider's friction over the robot
    file's, as commissioning measured it (`prs3 deploy --hardware FILE` sets it, and the
    tolerance to :data:`MEASURED_FRICTION_TOLERANCE`);
    observer_alpha, observer_beta: the observer's gains; gains: the servo's.
    """

    lower_speed: float = 0.010
    rise_speed: float = 0.010
    accel: float = 0.05
    hold_time: float = 0.3
    brake_volts: float = 10.0
    motion_volts: float = 3.0
    overtravel: float = 0.003
    max_overtravel: float = 0.02
    rest_speed: float = 0.002
    rest_time: float = 0.2
    release_time: float = 0.5
    liftoff_time: float = 0.5
    max_error: float = 0.005
    breakaway_margin: float = 1.75
    pulse_speed: float = 0.02
    catch_share: float = 0.1
    sensing_margin: float = 2.0
    sensing_release_time: float = 2.0
    friction_tolerance: float = 0.3
    friction_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    observer_alpha: float = 0.5
    observer_beta: float = 0.3
    gains: ServoGains = field(default_factory=ServoGains)

    def __post_init__(self) -> None:
        scale = self.friction_scale
        if not (isinstance(scale, tuple) and len(scale) == 3
                and all(isinstance(x, int | float) and math.isfinite(x) and x > 0.0
                        for x in scale)):
            raise ValueError("MotionConfig.friction_scale must be three positive numbers (each "
                             f"slider's friction over the robot file's), got {scale!r}")
        for f in fields(self):
            if f.name in ("gains", "friction_scale"):
                continue
            value = getattr(self, f.name)
            # a catch may just hold; a robot file may be trusted to know its friction
            least = 0.0 if f.name in ("catch_share", "friction_tolerance") else None
            if not (isinstance(value, int | float) and math.isfinite(value)
                    and (value > 0 if least is None else value >= least)):
                raise ValueError(f"MotionConfig.{f.name} must be a positive number, got "
                                 f"{value!r}")
        if self.motion_volts > self.brake_volts:
            raise ValueError(f"MotionConfig.motion_volts ({self.motion_volts} V) exceeds "
                             f"brake_volts ({self.brake_volts} V)")
        if self.breakaway_margin <= 1.0 or not 0.0 <= self.catch_share < 1.0:
            raise ValueError(f"MotionConfig.breakaway_margin ({self.breakaway_margin}) must "
                             f"exceed 1 and catch_share ({self.catch_share}) stay below 1: a "
                             "step must unstick a slider the breakaway holds, a catch must "
                             "not lift one")
        if not self.friction_tolerance < min(self.breakaway_margin - 1.0, 1.0 - self.catch_share):
            raise ValueError(f"MotionConfig.friction_tolerance ({self.friction_tolerance}) "
                             f"must stay below breakaway_margin - 1 "
                             f"({self.breakaway_margin - 1.0:g}) and 1 - catch_share "
                             f"({1.0 - self.catch_share:g}): a step must unstick a slider whose "
                             "friction is that much above the robot file's, a catch must not "
                             "lift one whose friction is that much below")
        if self.pulse_speed > 0.03:
            raise ValueError(f"MotionConfig.pulse_speed = {self.pulse_speed} m/s: a landing "
                             "faster than 0.03 m/s is not a slow one")
        if self.lower_speed > 0.03:
            raise ValueError(f"MotionConfig.lower_speed = {self.lower_speed} m/s: a landing "
                             "faster than 0.03 m/s is not a controlled one")


def model_for(params: RobotParams, model: DynamicModel | None = None) -> DynamicModel:
    """The dynamic model the bridge's motions use: ``model`` if given; the bundled identified
    model when ``params`` is the bundled robot file; else the robot file's own model."""
    if model is not None:
        return model
    bundled = DynamicModel.default()
    if bundled.params.file_hash() == params.file_hash():
        return bundled
    return DynamicModel.from_params(params)


def rest_positions(params: RobotParams) -> NDArray[np.float64]:
    """Slider positions [m] of the platform resting on its lower stops (the robot file's)."""
    return np.full(3, params.slider_min)


def rest_pose(params: RobotParams) -> NDArray[np.float64]:
    """Task pose (z [m], roll, pitch [rad]) of the platform resting on its lower stops."""
    radial = params.base_radius - params.platform_radius
    # a hair above the stops so that the stroke check of the inverse kinematics accepts it
    return np.array([params.slider_min + 1e-9 + math.sqrt(params.rod_length**2 - radial**2),
                     0.0, 0.0])


def brake_deceleration(model: DynamicModel, config: MotionConfig,
                       q: ArrayLike | None = None) -> NDArray[np.float64]:
    """Deceleration [m/s^2] per slider the brake counts on: 80 % of what ``brake_volts`` gives
    against gravity at slider positions q (default home) on the model's effective mass."""
    params = model.params
    qa = np.full(3, params.home_slider_position) if q is None else np.asarray(q, dtype=float)
    force = float(model.volts_to_force(config.brake_volts))
    gravity = np.abs(model.gravity(qa))
    mass = np.diag(model.mass_matrix(qa))
    return 0.8 * np.maximum(force - gravity, 0.0) / mass


class ServoMotion:
    """One of the bridge's motions: observer, servo and gravity model, stepped once a period.

    Start it with the measured positions q [m], the velocity estimate qd [m/s] and the
    voltages [V] the DAC holds now; then call :meth:`step` once per period (the first call
    in the same period, with the same positions). ``phase`` names what it is doing,
    ``done`` says it has finished, ``failed`` why it gave up ("" while it has not).

    Each command is computed for the time it reaches the DAC, ``delay`` seconds after the
    sample (:mod:`hw_bridge.prediction`): the servo acts on the state predicted for the write
    under the command still on the DAC (``q_write``, ``qd_write``), against the reference at
    that time (``write_time`` into the phase), and the observer's prediction over the period
    counts the previous command until the write and the new one after it.
    """

    #: what kind of motion (the stops: "controlled" or "sensing")
    kind = "motion"

    def __init__(self, model: DynamicModel, config: MotionConfig, q: ArrayLike, qd: ArrayLike,
                 volts: ArrayLike) -> None:
        self.model = model
        self.params = model.params
        self.config = config
        self.dt = self.params.control_period
        q0 = np.array(q, dtype=float)
        self.observer = SliderObserver(model, config.observer_alpha, config.observer_beta)
        self.observer.reset(q0, qd)
        self.servo = SliderServo(self.observer.mass, config.gains, self.dt)
        self.forward = kinematics.ForwardSolver(self.params)
        self.forward.reset()
        self.pose = self._solve(q0, np.array(self.params.home_pose))
        self.gravity = model.gravity(q0, self.pose)
        #: what the DAC holds now [V], and what it held before that was written
        self.volts = sensors.dac_output(self.params, np.asarray(volts, dtype=float))
        self.volts_before = self.volts.copy()
        self.q_hat, self.qd_hat = self.observer.q.copy(), self.observer.qd.copy()
        #: the state predicted for this period's DAC write [m], [m/s]
        self.q_write, self.qd_write = self.q_hat.copy(), self.qd_hat.copy()
        self.delay = 0.0            # [s] from this period's sample to its DAC write
        self.phase = ""
        self.done = False
        self.failed = ""
        self.failed_slider: int | None = None
        self.periods = 0            # periods stepped so far
        self._phase_start = 0

    # --- bookkeeping -------------------------------------------------------------------------
    def _solve(self, q: NDArray, fallback: NDArray) -> NDArray:
        try:
            return self.forward.solve(q)
        except kinematics.KinematicsError:
            return fallback

    @property
    def phase_time(self) -> float:
        """Time [s] from the start of the present phase to this period's sample."""
        return (self.periods - self._phase_start) * self.dt

    @property
    def write_time(self) -> float:
        """Time [s] from the start of the present phase to this period's DAC write, when the
        command computed now begins to act."""
        return self.phase_time + self.delay

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self._phase_start = self.periods

    def _estimate(self, q_measured: NDArray) -> None:
        """Update the observer with the new positions (not in the first period), then predict
        the state at the write under the command still on the DAC."""
        if self.periods > 0:
            self.q_hat, self.qd_hat = self.observer.update(q_measured, self.volts, self.gravity,
                                                           self.volts_before, self.delay)
            self.pose = self._solve(q_measured, self.pose)
            self.gravity = self.model.gravity(q_measured, self.pose)
        self.q_write, self.qd_write = self.observer.at_write(self.volts, self.gravity,
                                                             self.delay)

    def _servo_volts(self, q_ref: NDArray, qd_ref: NDArray, qdd_ref: NDArray, clamp: float,
                     feedforward: float = 1.0) -> NDArray:
        """Volts [V] within +-``clamp`` for the reference (q [m], qd [m/s], qdd [m/s^2]) at the
        write, from the state predicted for it."""
        force = self.servo.force(self.q_write, self.qd_write, q_ref, qd_ref, qdd_ref,
                                 self.gravity, feedforward)
        return np.clip(self.model.force_to_volts(force), -clamp, clamp)

    def _check_error(self, q_ref: NDArray) -> None:
        err = q_ref - self.q_write
        worst = int(np.argmax(np.abs(err)))
        if abs(err[worst]) > self.config.max_error:
            self.failed_slider = worst
            self.failed = (f"slider {worst} is {err[worst] * 1e3:+.1f} mm from the "
                           f"{self.phase} reference (limit {self.config.max_error * 1e3:.0f} mm)")

    def step(self, q_measured: ArrayLike, delay: float = 0.0) -> NDArray[np.float64]:
        """Voltages [V] to write this period, for the encoder positions q [m] read now.

        ``delay`` [s]: from the sample to the DAC write (0 <= delay < period), as the loop
        measured it for its last write: how long the command before the last one acted in the
        period that just ended, and how long the last one acts before this write."""
        q = np.asarray(q_measured, dtype=float)
        self.delay = check_delay(delay, self.dt)
        self._estimate(q)
        volts = np.zeros(3) if self.done else self._advance(q)
        self.volts_before = self.volts
        self.volts = sensors.dac_output(self.params, volts)
        self.periods += 1
        return volts

    def _advance(self, q: NDArray) -> NDArray:
        raise NotImplementedError
