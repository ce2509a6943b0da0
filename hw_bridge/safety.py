"""The safety layer between a policy and the DAC: every policy command passes through it.

It clamps and slew-limits the policy's voltages and decides, cycle by cycle, when the run must
end and how (:mod:`hw_bridge.stopping`). It never raises: it reports a :class:`Verdict`.

* **Controlled stop** (the sensors are trusted; the loop lands the platform closed loop):
  a slider that could not stop before its soft limit (``position_margin`` inside each end
  stop) at its present speed, counting the loop's latency and the brake's deceleration; a
  slider faster than ``max_speed``; a rod near its joint limit; a policy command of the
  wrong shape or not finite.
* **Sensing stop** (the encoders cannot be trusted; the loop lands the platform open loop
  from the last good state): an encoder jump (more than ``max_jump`` in one period), an
  encoder that reads below the lowest position its slider can reach (``floor``), an encoder
  that does not follow the drive (:class:`MotionCheck`: stuck, or moving against the force),
  forward kinematics that fail on the encoder positions.

Policy exceptions, overruns, signals and late cycles are the loop's to report
(:meth:`SafetyLayer.stop`). The slew limit applies to the policy's commands only: the stops'
brakes are not slowed by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.prediction import SliderPredictor, check_delay
from hw_bridge.stopping import CONTROLLED, SENSING, stopping_distance
from prs3_env.robot import kinematics
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of a run (SI units). Defaults are cautious for a first run on the robot.

    max_volts [V]: the policy's command clamp (the DAC itself saturates at +-10 V);
    max_slew [V/s]: the policy's slew limit; position_margin [m]: soft limit inside each end
    stop; max_speed [m/s]: slider speed limit (the motors' 2000 rpm give 0.33 m/s with a 10 mm
    lead); rod_margin [rad]: soft limit inside the rod joint limits; max_jump [m]: largest
    credible slider move in one period; latency [s]: measurement-to-command delay of the
    loop counted in the stopping distance (the velocity estimate's lag plus a late cycle);
    stuck_distance [m]: expected travel under the drive after which an encoder that has not
    followed is stuck or inverted; force_margin: share of the nominal drive force
    (force_per_volt) the motion check counts on; friction_margin: multiple of the robot
    file's breakaway friction it allows for; mass_margin: multiple of the model's effective
    mass it allows for; stop_tolerance [m]: how far below its lower stop an encoder homed
    on the stops may read (the platform pressed onto them; a reading further down is an
    encoder counting the wrong way or slipping).
    """

    max_volts: float = 3.0
    max_slew: float = 200.0
    position_margin: float = 0.01
    max_speed: float = 0.3
    rod_margin: float = 0.05
    max_jump: float = 0.01
    latency: float = 0.02
    stuck_distance: float = 0.0002
    force_margin: float = 0.5
    friction_margin: float = 2.0
    mass_margin: float = 1.5
    stop_tolerance: float = 0.0005

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"SafetyConfig.{f.name} must be a positive number, got "
                                 f"{value!r}")
        if self.force_margin > 1.0:
            raise ValueError(f"SafetyConfig.force_margin must lie in (0, 1], got "
                             f"{self.force_margin}")


@dataclass(frozen=True)
class Verdict:
    """What the safety layer lets through: ``volts`` [V] to write while ``stop`` is "" (run
    on); otherwise ``stop`` is the kind of stop ("controlled" or "sensing"), ``reason`` says
    why and ``suspect`` lists the sliders whose encoders a sensing stop must not trust (empty:
    all of them)."""

    volts: NDArray
    stop: str = ""
    reason: str = ""
    suspect: tuple[int, ...] = ()

    @property
    def running(self) -> bool:
        return not self.stop


class MotionCheck:
    """Does each encoder follow what its drive does? Stuck and inverted encoders.

    Per slider, while the drive pushes one way by more than can be resisted (the force's
    uncertainty, ``friction_margin`` times the breakaway friction, 10 % of the gravity force),
    it integrates the least travel that push adds to the motion the slider had when the push
    began: ``E``, twice the integral of the least acceleration, the least net force on the
    largest credible mass (``mass_margin`` times the effective mass). The encoder's travel
    beyond the coasting ``v0 t`` (v0 from the velocity estimate) must then be at least ``E``.
    Once ``E`` exceeds ``stuck_distance``, an encoder whose excess travel is below ``E / 2``
    does not follow: stuck if it has not moved, inverted otherwise (the motion and the estimate
    both come from it, so both are mirrored). The estimate's lag only ever adds to the excess
    travel of a correct encoder, and the expectation is a lower bound whatever the model gets
    wrong within its margins. A slider pushed onto its end stop is not expected to move, nor
    one moving faster than two thirds of the motors' rated speed (the back-EMF takes the torque
    away near it).

    The loop writes its DAC ``delay`` seconds after it samples the encoders, so over the
    period between two samples the previous command acts for ``delay`` and the last one for
    the rest. A push is the last command's; the previous command's part of the period counts
    with its own least force along the push, which may be negative (a command that pushed the
    other way or not at all, a force that could hold the slider back; on the smallest credible
    mass, the effective mass over ``mass_margin``). That is a lower bound for the delay the
    loop measured, and it counts a new push from the write that began it.
    """

    def __init__(self, model: DynamicModel, config: SafetyConfig) -> None:
        self.model = model
        self.params = model.params
        self.config = config
        self.dt = self.params.control_period
        nominal = np.diag(model.mass_matrix(np.full(3, self.params.home_slider_position)))
        self.mass = config.mass_margin * nominal           # the largest credible mass [kg]
        self.least_mass = nominal / config.mass_margin     # the smallest [kg]
        self.nominal = SliderPredictor(model, nominal)
        self.top_speed = self.params.motor_max_speed / self.params.screw_ratio * 2.0 / 3.0
        self._sign = np.zeros(3)
        self._q0 = np.zeros(3)
        self._v0 = np.zeros(3)
        self._t = np.zeros(3)
        self._e = np.zeros(3)   # least travel the push adds to coasting [m]
        self._w = np.zeros(3)   # least velocity it adds [m/s]
        self._q_model = np.zeros(3)  # state the nominal model predicts from the commands [m]
        self._v_model = np.zeros(3)  # [m/s]

    def reset(self) -> None:
        """Forget the pushes."""
        self._sign[:] = 0.0

    def _least_force(self, volts: NDArray, gravity: NDArray) -> tuple[NDArray, NDArray]:
        """The nominal net force [N] of a command and the most that can resist it [N]."""
        cfg, p = self.config, self.params
        drive = self.model.volts_to_force(volts)
        resist = ((1.0 - cfg.force_margin) * np.abs(drive)
                  + cfg.friction_margin * p.static_friction + 0.1 * np.abs(gravity))
        return drive - gravity, resist

    def _least_accel(self, sign: NDArray, net: NDArray, resist: NDArray) -> NDArray:
        """The least acceleration [m/s^2] along ``sign`` of a nominal net force [N]."""
        least = sign * net - resist
        return np.where(least >= 0.0, least / self.mass, least / self.least_mass)

    def check(self, q_prev: NDArray, qd_prev: NDArray, previous: NDArray, volts: NDArray,
              gravity: NDArray, q: NDArray, delay: float = 0.0) -> tuple[str, int]:
        """After a period in which ``previous`` [V] (until the DAC's write, ``delay`` [s] after
        the sample) and then ``volts`` [V] drove the sliders from q_prev [m] (velocity estimate
        qd_prev [m/s], gravity force [N]) to the encoder positions q [m]: ("", -1) or the fault
        and its slider."""
        cfg, p = self.config, self.params
        d = check_delay(delay, self.dt)
        last = np.asarray(volts, dtype=float)
        before = np.asarray(previous, dtype=float)
        net_b, resist_b = self._least_force(before, gravity)
        net_l, resist_l = self._least_force(last, gravity)
        sign = np.where(np.abs(net_l) > resist_l, np.sign(net_l), 0.0)
        near = 0.001  # a slider pushed onto its end stop cannot move
        sign = np.where((sign < 0) & (q_prev < p.slider_min + near), 0.0, sign)
        sign = np.where((sign > 0) & (q_prev > p.slider_max - near), 0.0, sign)
        sign = np.where(np.abs(qd_prev) > self.top_speed, 0.0, sign)
        fresh = sign != self._sign
        self._q0 = np.where(fresh, q_prev, self._q0)
        self._v0 = np.where(fresh, qd_prev, self._v0)
        self._t = np.where(fresh, 0.0, self._t)
        self._e = np.where(fresh, 0.0, self._e)
        self._w = np.where(fresh, 0.0, self._w)
        restart = fresh | (sign == 0.0)
        self._q_model = np.where(restart, q_prev, self._q_model)
        self._v_model = np.where(restart, qd_prev, self._v_model)
        self._sign = sign
        self._q_model, self._v_model = self.nominal.period_ahead(
            self._q_model, self._v_model, last, gravity, before, d)
        # the least acceleration of each part of the period, integrated twice (exact for a
        # piecewise-constant one)
        for accel, h in ((self._least_accel(sign, net_b, resist_b), d),
                         (self._least_accel(sign, net_l, resist_l), self.dt - d)):
            accel = np.where(sign != 0.0, accel, 0.0)
            self._e = self._e + self._w * h + 0.5 * accel * h * h
            self._w = self._w + accel * h
        self._t = self._t + self.dt
        moved = q - self._q0
        beyond = sign * (moved - self._v0 * self._t)
        one_count = p.encoder_resolution
        for i in range(3):
            following = beyond[i] >= 0.5 * self._e[i]
            if sign[i] == 0.0 or self._e[i] <= cfg.stuck_distance or following:
                continue
            direction = "upward" if sign[i] > 0 else "downward"
            if abs(moved[i]) <= 2 * one_count:
                return (f"stuck encoder: slider {i} did not move although a net {direction} "
                        f"drive force should have moved it at least {self._e[i] * 1e3:.2f} mm "
                        f"(command {volts[i]:+.2f} V)"), i
            return (f"inverted encoder or drive: slider {i} moved {moved[i] * 1e3:+.2f} mm "
                    f"under a net {direction} drive force that should have added at least "
                    f"{self._e[i] * 1e3:.2f} mm {direction} (command {volts[i]:+.2f} V)"), i
        return "", -1

    def state_from_commands(self) -> tuple[NDArray, NDArray]:
        """Slider positions [m] and velocities [m/s] at the last sample as the nominal model
        predicts them from the commands since each push began (from the encoder's state then):
        what an open-loop brake can go by once an encoder is found faulty."""
        return self._q_model.copy(), self._v_model.copy()


class SafetyLayer:
    """Per-run state of the safety checks (one per run: create, then :meth:`check` per cycle).

    ``model``: the dynamic model for gravity and masses (default: the robot file's own);
    ``brake_decel`` [m/s^2]: the deceleration the controlled stop's brake counts on (see
    :func:`hw_bridge.motion.brake_deceleration`; default 20 m/s^2); ``floor`` [m]: the lowest
    slider position an encoder can credibly read (homed on the lower stops: ``slider_min``
    less ``stop_tolerance``, see :func:`floor_for`; None: no such check).

    Each cycle's checks take ``delay`` [s], the time from the encoders' sample to the DAC
    write as the loop measured it for its last write: in the period that just ended the
    command before :attr:`last` acted that long (the motion check), and in this one
    :attr:`last` acts that long before a brake decided now could (the stopping distance).
    """

    def __init__(self, params: RobotParams, config: SafetyConfig | None = None,
                 model: DynamicModel | None = None,
                 brake_decel: ArrayLike | None = None, floor: float | None = None) -> None:
        self.params = params
        self.floor = -math.inf if floor is None else float(floor)
        self.config = config or SafetyConfig()
        self.model = model if model is not None else DynamicModel.from_params(params)
        self.brake_decel = (np.full(3, 20.0) if brake_decel is None
                            else np.broadcast_to(np.asarray(brake_decel, dtype=float),
                                                 (3,)).copy())
        self.dt = params.control_period
        self.motion = MotionCheck(self.model, self.config)
        self.predictor = SliderPredictor(self.model, np.diag(self.model.mass_matrix(
            np.full(3, params.home_slider_position))))
        self.last = np.zeros(3)           # the last command let through [V]
        self.q_good: NDArray | None = None  # the last encoder positions found consistent [m]
        self.qd_good = np.zeros(3)
        self._q_prev: NDArray | None = None
        self._previous = np.zeros(3)      # the command ``last`` replaced on the DAC [V]
        self._gravity_prev = np.zeros(3)
        self.verdict: Verdict | None = None  # the stop, once decided

    def start(self, q: ArrayLike, volts: ArrayLike | None = None,
              held: ArrayLike | None = None) -> None:
        """The policy takes over at encoder positions q [m] from the command ``volts`` [V]
        (the last of the rise; the slew limit starts from it), which replaces ``held`` [V] on
        the DAC this period (default: ``volts``)."""
        self._q_prev = np.array(q, dtype=float)
        self.q_good = self._q_prev.copy()
        self.last = np.zeros(3) if volts is None else np.array(volts, dtype=float)
        self._previous = self.last.copy() if held is None else np.array(held, dtype=float)
        self._gravity_prev = self._gravity(self._q_prev, None)
        self.motion.reset()

    def _gravity(self, q: NDArray, pose: NDArray | None) -> NDArray:
        try:
            return self.model.gravity(q, pose)
        except kinematics.KinematicsError:
            return self._gravity_prev

    def stop(self, kind: str, reason: str, suspect: tuple[int, ...] = ()) -> Verdict:
        """A stop decided here or by the loop (policy error, overrun, signal, late cycles)."""
        if kind not in (CONTROLLED, SENSING):
            raise ValueError(f"stop kind must be {CONTROLLED!r} or {SENSING!r}, got {kind!r}")
        if self.verdict is None:
            self.verdict = Verdict(self.last.copy(), kind, reason, suspect)
        return self.verdict

    def sensors(self, q: NDArray, qd: NDArray, pose: NDArray | None,
                delay: float = 0.0) -> Verdict | None:
        """The encoder checks alone (every cycle, also while the platform is being stopped):
        None, or the sensing stop they call for. After a fault, ``q_good`` and ``qd_good``
        hold the state at this sample that the model predicts from the last one found good
        through the commands since (what an open-loop stop can go by)."""
        cfg = self.config
        d = check_delay(delay, self.dt)
        if self._q_prev is None:
            self.start(q)
        assert self._q_prev is not None
        q_prev = self._q_prev
        previous, self._previous = self._previous, self.last.copy()
        jump = np.abs(q - q_prev)
        if np.any(jump > cfg.max_jump):
            i = int(np.argmax(jump))
            self._predict_good(previous, d)
            return Verdict(self.last.copy(), SENSING,
                           f"encoder jump: slider {i} moved {jump[i] * 1e3:.2f} mm in one period "
                           f"(limit {cfg.max_jump * 1e3:.1f} mm)", (i,))
        low = int(np.argmin(q))
        if q[low] < self.floor:
            self._predict_good(previous, d)
            return Verdict(self.last.copy(), SENSING,
                           f"encoder {low} reads {q[low]:.4f} m, "
                           f"{(self.params.slider_min - q[low]) * 1e3:.2f} mm below the lower "
                           f"stop, lower than its slider can go ({self.floor:.4f} m): an "
                           "inverted or slipping encoder", (low,))
        if pose is None:
            self._predict_good(previous, d)
            return Verdict(self.last.copy(), SENSING,
                           "forward kinematics failed on the encoder positions")
        fault, slider = self.motion.check(q_prev, self.qd_good, previous, self.last,
                                          self._gravity_prev, q, d)
        if fault:
            # the velocity estimate came from the faulty encoder too: go by the commands'
            self.q_good, self.qd_good = self.motion.state_from_commands()
            return Verdict(self.last.copy(), SENSING, fault, (slider,))
        self._q_prev = q.copy()
        self.q_good, self.qd_good = q.copy(), np.array(qd, dtype=float)
        self._gravity_prev = self._gravity(q, pose)
        return None

    def missed_read(self, delay: float = 0.0) -> None:
        """No encoder reading this cycle (a failed read): ``q_good`` and ``qd_good`` move on
        by the period that just ended, with the model (``delay`` [s]: see the class)."""
        if self._q_prev is None:
            return
        previous, self._previous = self._previous, self.last.copy()
        self._predict_good(previous, check_delay(delay, self.dt))

    def _predict_good(self, previous: NDArray, delay: float) -> None:
        """Move the last good state on by the period that just ended, with the model."""
        assert self.q_good is not None
        self.q_good, self.qd_good = self.predictor.period_ahead(
            self.q_good, self.qd_good, self.last, self._gravity_prev, previous, delay)

    def check(self, q: NDArray, qd: NDArray, pose: NDArray | None, action: object,
              delay: float = 0.0) -> Verdict:
        """Filter the policy's ``action`` given measured slider positions q [m], velocity
        estimate qd [m/s], the pose from forward kinematics (None if it failed) and the
        loop's computation delay [s] (see the class)."""
        if self.verdict is not None:
            return self.verdict
        fault = self.sensors(q, qd, pose, delay)
        if fault is not None:
            return self.stop(fault.stop, fault.reason, fault.suspect)
        assert pose is not None
        reason = self._soft_limit(q, qd, pose, delay)
        if reason:
            return self.stop(CONTROLLED, reason)
        desired = np.asarray(action, dtype=float)
        if desired.shape != (3,):
            return self.stop(CONTROLLED, f"policy returned shape {desired.shape}, expected (3,)")
        if not np.all(np.isfinite(desired)):
            return self.stop(CONTROLLED, f"policy returned a non-finite command "
                                         f"{desired.tolist()}")
        cfg = self.config
        volts = np.clip(desired, -cfg.max_volts, cfg.max_volts)
        step = cfg.max_slew * self.dt
        volts = np.clip(volts, self.last - step, self.last + step)
        self.last = volts
        return Verdict(volts)

    def _soft_limit(self, q: NDArray, qd: NDArray, pose: NDArray, delay: float) -> str:
        """A slider too fast, one that could not stop before its soft limit, a rod near its
        joint limit: the reason ("" if none). The stopping distance starts where a brake
        decided now would reach the DAC: the state ``delay`` [s] on under :attr:`last`."""
        cfg, p = self.config, self.params
        q_w, qd_w = self.predictor.over(q, qd, self.last, self._gravity_prev, delay)
        travel = stopping_distance(qd_w, self.brake_decel, self.dt, cfg.latency)
        for i in range(3):
            if abs(qd[i]) > cfg.max_speed:
                return f"slider {i} moves at {qd[i]:+.3f} m/s (limit {cfg.max_speed} m/s)"
            if qd_w[i] < 0.0:
                room, end = q_w[i] - p.slider_min, "lower"
            else:
                room, end = p.slider_max - q_w[i], "upper"
            if room < cfg.position_margin + travel[i]:
                return (f"slider {i} at {q[i]:.4f} m, moving at {qd[i]:+.3f} m/s, will be "
                        f"{room * 1e3:.1f} mm from its {end} end stop when a brake can act "
                        f"({delay * 1e3:.1f} ms on): it needs {travel[i] * 1e3:.1f} mm to stop "
                        f"and a {cfg.position_margin * 1e3:.0f} mm margin")
        psi = kinematics.rod_elevations(p, pose)
        for i in range(3):
            if not (p.rod_elevation_min + cfg.rod_margin <= psi[i]
                    <= p.rod_elevation_max - cfg.rod_margin):
                return f"rod {i} at {psi[i]:.3f} rad is near its joint limit"
        return ""


def floor_for(params: RobotParams, config: SafetyConfig, homed_on_stops: bool,
              stops_below: float = 0.0) -> float:
    """The lowest slider position [m] an encoder can credibly read: homed on the lower stops
    (the datum), ``slider_min - stop_tolerance``; homed elsewhere, ``stops_below`` [m] lower
    still (how far below the robot file's the real stops may sit: the landing's
    ``max_overtravel``)."""
    return params.slider_min - config.stop_tolerance - (0.0 if homed_on_stops else stops_below)
