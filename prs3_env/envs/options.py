"""Options of the prs3 environments, as frozen dataclasses (like :class:`~prs3_env.sim.SimOptions`).

* :class:`RewardOptions`: the reward's bounded terms and the failure penalty they imply;
* :class:`PhysicsLimits`: where the simulation stops being trusted (loop-closure gap, slider
  speed and acceleration);
* :class:`RandomizationOptions`: the relative ranges of the plant's domain randomisation, drawn
  at every reset.

Each validates itself on construction and raises ``ValueError`` naming the field.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import PlantPerturbation


def _check_nonnegative(owner: object, name: str, value: float, positive: bool = False) -> None:
    ok = isinstance(value, int | float) and math.isfinite(value) and (
        value > 0.0 if positive else value >= 0.0)
    if not ok:
        kind = "positive" if positive else "non-negative"
        raise ValueError(f"{type(owner).__name__}.{name} must be a {kind} finite number, "
                         f"got {value!r}")


@dataclass(frozen=True)
class RewardOptions:
    """The reward: a bounded cost per step, and a failure penalty that makes crashing never pay.

    Per step ``reward = -(tracking + effort)``, every term bounded:

    * ``tracking = tracking_weight * mean_i x_i^2 / (1 + x_i^2)``, ``x_i = e_i / tracking_scale``
      with ``e_i = q_i - q_ref_i`` the slider error from the encoders [m]: quadratic, ``x^2``,
      for small errors, half the weight at the scale, never above ``tracking_weight``, and
      still sloped far out (at 5 scales its slope is 1.5 % of the largest, where a Gaussian
      kernel ``1 - exp(-x^2)``'s is 1e-10: a learner that holds still while the reference
      moves 25 mm away would feel no pull back);
    * ``effort = effort_weight * mean_i (V_i / dac_range)^2`` with ``V_i`` the volts the DAC
      applied: never above ``effort_weight``, since the DAC cannot leave its range.

    So a step costs at most :attr:`step_cost_bound` ``= tracking_weight + effort_weight``. The
    step that ends an episode of ``N`` steps by a failure after ``k`` steps also pays
    :meth:`failure_cost` ``= step_cost_bound * (N + (N - k))``. The first part is a whole
    episode at its worst, so any crash scores below any episode that survives (whose return is
    at least ``-N * step_cost_bound``); the second is the rest of this episode at its worst, so
    a crash one step later never scores lower: the earlier the crash, the lower the return.

    tracking_scale [m]: the error at which the tracking kernel reaches half its bound;
    tracking_weight, effort_weight: the bounds of the two terms (dimensionless).
    """

    tracking_scale: float = 0.005
    tracking_weight: float = 1.0
    effort_weight: float = 0.01

    def __post_init__(self) -> None:
        _check_nonnegative(self, "tracking_scale", self.tracking_scale, positive=True)
        _check_nonnegative(self, "tracking_weight", self.tracking_weight, positive=True)
        _check_nonnegative(self, "effort_weight", self.effort_weight)

    @property
    def step_cost_bound(self) -> float:
        """The largest cost of one step, ``tracking_weight + effort_weight``."""
        return self.tracking_weight + self.effort_weight

    def tracking_cost(self, error: NDArray[np.float64]) -> float:
        """The tracking term for slider errors ``error`` [m], shape (3,); in
        ``[0, tracking_weight]``."""
        x = [(e / self.tracking_scale) ** 2 for e in error.tolist()]
        return self.tracking_weight * sum(v / (1.0 + v) for v in x) / len(x)

    def effort_cost(self, volts: NDArray[np.float64], dac_range: float) -> float:
        """The effort term for applied volts [V], shape (3,), with the DAC's range [V]; in
        ``[0, effort_weight]``."""
        u = [v / dac_range for v in volts.tolist()]
        return self.effort_weight * sum(v * v for v in u) / len(u)

    def failure_cost(self, episode_steps: int, steps_done: int) -> float:
        """The penalty of a failure at step ``steps_done`` of an episode of ``episode_steps``
        steps: ``step_cost_bound * (episode_steps + episode_steps - steps_done)``."""
        if not 0 <= steps_done <= episode_steps:
            raise ValueError(f"steps_done must lie in [0, episode_steps = {episode_steps}], "
                             f"got {steps_done}")
        return self.step_cost_bound * (2 * episode_steps - steps_done)


@dataclass(frozen=True)
class PhysicsLimits:
    """What the mechanism can do: a simulation outside it has diverged (``"physics: ..."``).

    Checked after every control period, on what the plant reports:

    * max_gap [m]: the worst loop-closure gap over the period (rod end to sphere centre). The
      default settings keep it below 1 um in any motion the drives can make
      (``docs/simulation.md``); 1 mm means the constraint solver has lost the closed chain.
    * speed_factor: the slider speed limit as a multiple of the speed a drive at its peak force
      gives the rotor inertia alone over the whole stroke, ``sqrt(2 F_peak stroke / m_rotor)``
      (robot file: 3234 N, 0.25 m, 39.5 kg, so 6.4 m/s; times 1.5: 9.6 m/s). Full-scale
      volts from home reach 3.6 m/s at the end stop; the motor's rating (2000 rpm, 0.33 m/s)
      is the drive's business, not a sign of divergence.
    * acceleration_factor: the slider acceleration limit as a multiple of what the drive's peak
      force gives the rotor inertia alone (3234 N / 39.5 kg = 82 m/s^2; times 5: 409 m/s^2).
      Constant full-scale volts give about 75 m/s^2, impacts on the end stops up to 100.

    Any non-finite slider position, speed or acceleration, and any MuJoCo warning, is a
    divergence too.
    """

    max_gap: float = 1e-3
    speed_factor: float = 1.5
    acceleration_factor: float = 5.0

    def __post_init__(self) -> None:
        _check_nonnegative(self, "max_gap", self.max_gap, positive=True)
        _check_nonnegative(self, "speed_factor", self.speed_factor, positive=True)
        _check_nonnegative(self, "acceleration_factor", self.acceleration_factor, positive=True)

    def max_speed(self, params: RobotParams) -> float:
        """The slider speed limit [m/s] of a robot."""
        return self.speed_factor * math.sqrt(2.0 * params.peak_force * params.stroke
                                             / params.reflected_inertia)

    def max_acceleration(self, params: RobotParams) -> float:
        """The slider acceleration limit [m/s^2] of a robot."""
        return self.acceleration_factor * params.peak_force / params.reflected_inertia


@dataclass(frozen=True)
class RandomizationOptions:
    """Domain randomisation of the plant: relative ranges in [0, 1), drawn uniformly per reset.

    mass: factor ``1 +- mass`` on the masses and inertias of carriages, rods and platform;
    friction: ``1 +- friction`` on viscous, Coulomb and breakaway friction; gain:
    ``1 +- gain`` on the amplifiers' transconductance (A/V). All 0: the nominal plant.
    """

    mass: float = 0.0
    friction: float = 0.0
    gain: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value)
                    and 0.0 <= value < 1.0):
                raise ValueError(f"RandomizationOptions.{f.name} is a relative range in [0, 1), "
                                 f"got {value!r}")

    @classmethod
    def of(cls, value: RandomizationOptions | Mapping[str, float] | None
           ) -> RandomizationOptions:
        """The options themselves, or built from a mapping such as ``{"mass": 0.2}`` (unknown
        keys raise ``ValueError`` naming them)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            names = {f.name for f in dataclasses.fields(cls)}
            unknown = sorted(set(value) - names)
            if unknown:
                raise ValueError(f"randomization key(s) {unknown} unknown; use "
                                 f"{sorted(names)}")
            return cls(**{k: float(v) for k, v in value.items()})
        raise TypeError(f"randomization must be RandomizationOptions or a mapping, got "
                        f"{type(value).__name__}")

    def draw(self, rng: np.random.Generator) -> PlantPerturbation:
        """One perturbation of the plant, uniformly within the ranges."""
        return PlantPerturbation(
            mass_scale=float(rng.uniform(1 - self.mass, 1 + self.mass)),
            friction_scale=float(rng.uniform(1 - self.friction, 1 + self.friction)),
            gain_scale=float(rng.uniform(1 - self.gain, 1 + self.gain)))
