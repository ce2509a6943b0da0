"""The drives between the DAC and the sliders: amplifiers, motors, ball screws and dry friction.

One :class:`Drive` per plant, advanced once per physics sub-step (the plant sets the MuJoCo
actuator's current and the slide's dry-friction level from it):

* **Amplifier in current mode** (Aerotech BA10): commanded current ``gain * V`` [A], limited to
  the peak current, and to the continuous current while its I^2 t budget is spent (a fold-back:
  the budget ``(I_peak^2 - I_cont^2) t_peak`` fills with ``I^2 - I_cont^2`` and drains below the
  continuous current).
* **Bus-voltage headroom**: the amplifier regulates the current only while the winding needs no
  more than its bus voltage, ``|R I + K_e w| <= V_bus`` (w the motor speed). Beyond, it is a
  voltage source: ``I = (+-V_bus - K_e w) / R``, a back-EMF damping of ``k_t K_e r^2 / R``
  (about 90 kN s/m at the slider, a time constant near 0.5 ms: far below the physics step). Over
  a sub-step of length h the slider then relaxes exponentially towards the speed where the motor
  force balances the load; the current applied is that motion's average, which makes the end of
  the step exact for the slider alone with a constant load (an exponential integrator: stable
  at any h). The slider's top speed is where the bus voltage is used up: near the motor's rated
  speed for the bundled robot file.
* **Ball screw**: ideal transmission ``k_t (2 pi / lead)`` [N/A] with its losses as a friction
  that grows with the force it transmits, ``(1 - eta) |F_motor - J r^2 a|`` (the rotor's own
  inertia force does not pass through the screw). Driving the load, the slider then receives
  ``eta`` of the motor's force; back-driven (the load turning the motor), the loss opposes the
  motion too: one efficiency, consistent in both directions and with the reflected inertia.
* **Dry friction** of the slider: the Coulomb level, or the Stribeck curve
  ``F_c + (F_s - F_c) exp(-(v / v_s)^2)`` (breakaway at rest), applied with the screw's loss as
  MuJoCo ``frictionloss`` (a constraint: exact stiction below the level).

The current loop's own dynamics (a 2 kHz bandwidth) are far faster than the 10 ms period and are
not modelled: the current follows its command within a sub-step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.compiled import jit
from prs3_env.robot.params import RobotParams
from prs3_env.robot.rows import Place, Row

FRICTION_MODELS = ("coulomb", "stribeck")


@dataclass(frozen=True)
class DriveConstants:
    """Per-leg constants of the drives (tuples of three floats, SI units).

    gain [A/V]; peak_current, continuous_current [A]; i2t_budget [A^2 s]; bus_voltage [V];
    resistance [ohm]; force_per_amp: ``k_t (2 pi / lead)`` [N/A]; emf_per_speed: ``K_e (2 pi /
    lead)`` [V s/m]; screw_loss: ``1 - eta``; reflected_inertia: ``J (2 pi / lead)^2`` [kg];
    effective_mass [kg] (what the exponential integrator accelerates); coulomb, static [N] and
    stribeck_velocity [m/s] of the dry friction.
    """

    gain: tuple[float, ...]
    peak_current: float
    continuous_current: float
    i2t_budget: float
    bus_voltage: float
    resistance: float
    force_per_amp: tuple[float, ...]
    emf_per_speed: tuple[float, ...]
    screw_loss: float
    reflected_inertia: tuple[float, ...]
    effective_mass: tuple[float, ...]
    coulomb: tuple[float, ...]
    static: tuple[float, ...]
    stribeck_velocity: float

    @classmethod
    def from_params(cls, params: RobotParams, mass_scale: float = 1.0,
                    friction_scale: float = 1.0, gain_scale: float = 1.0) -> DriveConstants:
        """The drives of a robot file (per leg, its ``[as_built]`` deviations included), with
        the factors of a plant perturbation on masses, dry friction and amplifier gain."""
        r = params.screw_ratio
        kt = params.leg_values("motor_torque_constant")
        ke = params.leg_values("motor_back_emf_constant")
        reflected = tuple(j * r * r for j in params.leg_values("rotor_inertia"))
        moving = [mass_scale * (c + rod + params.platform_mass * params.platform_mass_factor / 3)
                  for c, rod in zip(params.leg_values("carriage_mass"),
                                    params.leg_values("rod_mass"), strict=True)]
        ip, ic = params.amplifier_peak_current, params.amplifier_continuous_current
        return cls(
            gain=tuple(gain_scale * g for g in params.leg_values("amplifier_gain")),
            peak_current=ip, continuous_current=ic,
            i2t_budget=(ip * ip - ic * ic) * params.amplifier_peak_time,
            bus_voltage=params.amplifier_bus_voltage,
            resistance=params.motor_winding_resistance,
            force_per_amp=tuple(k * r for k in kt), emf_per_speed=tuple(k * r for k in ke),
            screw_loss=1.0 - params.screw_efficiency, reflected_inertia=reflected,
            effective_mass=tuple(a + m for a, m in zip(reflected, moving, strict=True)),
            coulomb=tuple(friction_scale * f for f in params.leg_values("coulomb_friction")),
            static=tuple(friction_scale * f for f in params.leg_values("static_friction")),
            stribeck_velocity=params.stribeck_velocity)

    def packed(self, friction: str = "stribeck") -> NDArray[np.float64]:
        """The constants as the compiled drive reads them: :data:`DRIVE_ROW`, each place the
        field of its name, with the friction model
        (``"stribeck"`` or ``"coulomb"``) as a flag."""
        if friction not in FRICTION_MODELS:
            raise ValueError(f"friction must be one of {FRICTION_MODELS}, got {friction!r}")
        out = DRIVE_ROW.zeros()
        for place in DRIVE_ROW.places:
            out[DRIVE_ROW.slice(place.name)] = (1.0 if friction == "stribeck" else 0.0) \
                if place.name == "stribeck_on" else getattr(self, place.name)
        return out


class Drive:
    """The three drives' state (the amplifiers' I^2 t budgets, the last currents) and their
    advance by one physics sub-step.

    Args:
        constants: the drives' constants.
        friction: ``"stribeck"`` (breakaway level at rest) or ``"coulomb"`` (constant level).
        state: the array holding the state (:data:`DRIVE_STATE` float64 values: the spent
            budgets, then the currents), or None for a fresh one; a plant passes a row of its
            own state so that its compiled period advances this very drive.

    The arithmetic is :func:`drive_substep`, compiled, which the plant's compiled control period
    (:mod:`prs3_env.sim.period`) calls too: one implementation of the drives.
    """

    def __init__(self, constants: DriveConstants, friction: str = "stribeck",
                 state: NDArray[np.float64] | None = None) -> None:
        if friction not in FRICTION_MODELS:
            raise ValueError(f"friction must be one of {FRICTION_MODELS}, got {friction!r}")
        self.constants = constants
        self.friction = friction
        #: the packed constants (:meth:`DriveConstants.packed`), what the compiled code reads
        self.packed = constants.packed(friction)
        self.state = np.zeros(DRIVE_STATE) if state is None else state
        if self.state.shape != (DRIVE_STATE,) or self.state.dtype != np.float64:
            raise ValueError(f"a drive's state is {DRIVE_STATE} float64 values, got "
                             f"{self.state.shape} {self.state.dtype}")
        self.reset()

    def reset(self) -> None:
        """Cold amplifiers, no current."""
        self.state[:] = 0.0

    @property
    def i2t(self) -> list[float]:
        """The spent I^2 t budgets [A^2 s] of the three amplifiers."""
        return self.state[DRIVE_STATE_ROW.slice("i2t")].tolist()

    @property
    def current(self) -> list[float]:
        """The amplifiers' output currents of the last sub-step [A]."""
        return self.state[DRIVE_STATE_ROW.slice("current")].tolist()

    @property
    def folded_back(self) -> list[bool]:
        """Per drive: the amplifier limits its current to the continuous current now."""
        return [e >= self.constants.i2t_budget for e in self.i2t]

    def substep(self, volts: ArrayLike, speed: ArrayLike, accel: ArrayLike,
                dt: float) -> tuple[list[float], list[float]]:
        """Currents [A] and dry-friction levels [N] of the three drives over a sub-step.

        volts: command voltages [V] at the amplifiers' inputs; speed [m/s] and accel [m/s^2]:
        the sliders' velocities now and accelerations over the last sub-step; dt [s].
        """
        current, level = np.empty(3), np.empty(3)
        drive_substep(self.packed, self.state, np.asarray(volts, dtype=float),
                      np.asarray(speed, dtype=float), np.asarray(accel, dtype=float),
                      float(dt), current, level)
        return current.tolist(), level.tolist()

    def limit_speed(self, i: int, force: float = 0.0) -> float:
        """The slider speed [m/s] at which drive i's bus voltage is used up, delivering motor
        force ``force`` [N] (steady state: ``(V_bus - R F / k_f) / (K_e r)``)."""
        c = self.constants
        return (c.bus_voltage - c.resistance * force / c.force_per_amp[i]) / c.emf_per_speed[i]


# --- the compiled arithmetic ------------------------------------------------------------------
#: The drives' constants as the compiled drive reads them (:meth:`DriveConstants.packed`): the
#: per-leg values (three each), then the shared ones, each the field of DriveConstants of its
#: name, and the friction model's flag.
DRIVE_ROW = Row(
    "the drives' packed constants",
    Place("gain", 3, "A/V", "the amplifiers' transconductance"),
    Place("force_per_amp", 3, "N/A", "k_t (2 pi / lead)"),
    Place("emf_per_speed", 3, "V s/m", "K_e (2 pi / lead)"),
    Place("reflected_inertia", 3, "kg", "J (2 pi / lead)^2"),
    Place("effective_mass", 3, "kg", "reflected inertia plus the moving mass"),
    Place("coulomb", 3, "N", "Coulomb friction"),
    Place("static", 3, "N", "static friction"),
    Place("peak_current", 1, "A", "the amplifiers' peak current"),
    Place("continuous_current", 1, "A", "the amplifiers' continuous current"),
    Place("i2t_budget", 1, "A^2 s", "the I^2 t the amplifiers allow above continuous"),
    Place("bus_voltage", 1, "V", "the amplifiers' bus voltage"),
    Place("resistance", 1, "ohm", "the motor winding's resistance"),
    Place("screw_loss", 1, "", "1 - the screw's efficiency"),
    Place("stribeck_velocity", 1, "m/s", "the Stribeck curve's velocity"),
    Place("stribeck_on", 1, "", "1: Stribeck friction, 0: Coulomb"),
)
DRIVE = DRIVE_ROW.at
DRIVE_CONSTANTS = DRIVE_ROW.size
#: A drive's state.
DRIVE_STATE_ROW = Row(
    "the drives' state",
    Place("i2t", 3, "A^2 s", "the spent I^2 t budgets"),
    Place("current", 3, "A", "the last sub-step's currents"),
)
STATE = DRIVE_STATE_ROW.at
DRIVE_STATE = DRIVE_STATE_ROW.size


@jit
def drive_substep(c, state, volts, speed, accel, dt, current_out, level_out):  # pragma: no cover
    """Advance the three drives by one sub-step of ``dt`` seconds (compiled; see the module).

    c: packed constants; state: the drives' state (updated); volts [V], speed [m/s], accel
    [m/s^2]: per drive, the command, the slider's velocity now and its acceleration over the
    last sub-step; writes the sub-step's currents [A] and dry-friction levels [N].
    """
    for i in range(3):
        limit = (c[DRIVE.continuous_current] if state[STATE.i2t + i] >= c[DRIVE.i2t_budget]
                 else c[DRIVE.peak_current])
        i_amp = min(max(c[DRIVE.gain + i] * volts[i], -limit), limit)
        # every force on the slider but the motor's, as the last step realised it
        load = (c[DRIVE.force_per_amp + i] * state[STATE.current + i]
                - c[DRIVE.effective_mass + i] * accel[i])
        current = _average_current(c, i, i_amp, speed[i], load, dt)
        cont = c[DRIVE.continuous_current]
        state[STATE.i2t + i] = max(state[STATE.i2t + i] + (current * current - cont * cont) * dt,
                                   0.0)
        # the screw carries the motor's force less what accelerates the rotor itself
        rate = (c[DRIVE.force_per_amp + i] * current - load) / c[DRIVE.effective_mass + i]
        transmitted = c[DRIVE.force_per_amp + i] * current - c[DRIVE.reflected_inertia + i] * rate
        dry = c[DRIVE.coulomb + i]
        if c[DRIVE.stribeck_on] != 0.0:
            x = speed[i] / c[DRIVE.stribeck_velocity]
            dry += (c[DRIVE.static + i] - c[DRIVE.coulomb + i]) * math.exp(-(x * x))
        current_out[i] = current
        level_out[i] = dry + c[DRIVE.screw_loss] * abs(transmitted)
    for i in range(3):
        state[STATE.current + i] = current_out[i]


@jit
def _average_current(c, i, i_amp, speed, load, dt):  # pragma: no cover
    """The current of drive i averaged over a sub-step of ``dt`` seconds.

    In current mode the amplifier delivers ``i_amp``, as long as the winding's voltage
    ``R i_amp + K_e w`` stays within the bus voltage; the slider accelerates at the rate of
    the last sub-step's balance. If it reaches the speed where the headroom ends within the
    step, the rest of the step is at the bus voltage: the slider relaxes exponentially to
    its limit speed (time constant ``m R / (k_f K_e)``). The average over both parts makes
    the step's end exact for the slider alone with a constant ``load`` [N].
    """
    kf, ke, res, mass = (c[DRIVE.force_per_amp + i], c[DRIVE.emf_per_speed + i],
                         c[DRIVE.resistance], c[DRIVE.effective_mass + i])
    if i_amp == 0.0:
        return 0.0
    sign = 1.0 if i_amp > 0.0 else -1.0
    v_knee = (sign * c[DRIVE.bus_voltage] - res * i_amp) / ke  # headroom ends here
    if sign * (speed - v_knee) < 0.0:                   # below the knee: current mode
        rate = (kf * i_amp - load) / mass
        if sign * rate <= 0.0 or sign * (speed + rate * dt - v_knee) <= 0.0:
            return i_amp                                # stays in current mode all step
        t_knee = (v_knee - speed) / rate
        tail = dt - t_knee
        return (i_amp * t_knee + tail * _at_bus_voltage(c, i, sign, v_knee, load, tail,
                                                        i_amp)) / dt
    return _at_bus_voltage(c, i, sign, speed, load, dt, i_amp)


@jit
def _at_bus_voltage(c, i, sign, speed, load, dt, i_amp):  # pragma: no cover
    """The average current over ``dt`` seconds with the amplifier at ``sign`` times its bus
    voltage, the slider starting at ``speed`` [m/s] against a constant ``load`` [N]."""
    kf, ke, res, mass = (c[DRIVE.force_per_amp + i], c[DRIVE.emf_per_speed + i],
                         c[DRIVE.resistance], c[DRIVE.effective_mass + i])
    damping = kf * ke / res                                    # N s/m
    v_limit = (kf * sign * c[DRIVE.bus_voltage] / res - load) / damping
    x = dt * damping / mass                                    # dt / time constant
    average = (1.0 - math.exp(-x)) / x if x > 1e-9 else 1.0 - 0.5 * x
    v_mean = v_limit + (speed - v_limit) * average
    current = (sign * c[DRIVE.bus_voltage] - ke * v_mean) / res
    # the amplifier never exceeds its command: once the motor slows, current mode resumes
    return min(current, i_amp) if sign > 0 else max(current, i_amp)


def stribeck_level(params: RobotParams, qd: ArrayLike) -> NDArray[np.float64]:
    """Dry-friction level of the sliders [N] at slider velocities qd [m/s] (Stribeck curve of
    the robot file's nominal values): ``F_c + (F_s - F_c) exp(-(v / v_s)^2)``."""
    v = np.asarray(qd, dtype=float)
    return params.coulomb_friction + (params.static_friction - params.coulomb_friction) * np.exp(
        -((v / params.stribeck_velocity) ** 2))
