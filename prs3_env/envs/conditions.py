"""Plants and loops drawn from one documented distribution, in named, disjoint sets with fixed
seeds: the robustness protocol's conditions, and domain randomisation for training.

A *condition* is one plant and one loop: a robot as built, its payload, friction, amplifier
gain, the loop's computation delay and the encoders' noise. Per condition, drawn from
``numpy.random.default_rng(seed)``:

=======================  ===========================================  ==========================
quantity                 distribution                                 why
=======================  ===========================================  ==========================
robot as built           a fresh draw of the as-built scatter         another prototype of the
                         (:func:`prs3_env.robot.as_built.draw_as_built`,  same drawing
                         with the condition's seed)
payload                  uniform 0-2 kg on the platform               a tool, a sensor, a plate
friction                 log-uniform x0.5-2 (viscous and dry)         lubrication, temperature,
                                                                      wear
amplifier gain           uniform x0.9-1.1                             amplifier trim, a warm
                                                                      motor's torque constant
computation delay        uniform 0-9 ms                               the loop's budget: the DAC
                                                                      written before the next
                                                                      sample
encoder noise            uniform 0-1 count (standard deviation)       electrical noise
=======================  ===========================================  ==========================

Sets: ``train`` (seeds from 0) tunes gains and trains agents; ``eval`` (seeds from 1,000,000)
evaluates them; the two never share a seed. The nominal condition is the bundled robot as
built with no payload, nominal friction and gain, the default 5 ms delay and no noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from prs3_env.envs.base import DEFAULT_COMPUTE_DELAY
from prs3_env.robot.as_built import draw_as_built
from prs3_env.robot.params import RobotParams
from prs3_env.sim import PlantPerturbation

#: First seed of each named set (plants and references); sets never overlap.
SET_SEEDS = {"train": 0, "eval": 1_000_000}
SET_SIZE = 1_000_000


def with_payload(robot: RobotParams, payload_kg: float) -> RobotParams:
    """``robot`` with ``payload_kg`` [kg] more on its platform, spread like the platform itself
    (its mass and inertias scale together: the ``[as_built]`` platform_mass_factor grows)."""
    if not (math.isfinite(payload_kg) and payload_kg >= 0.0):
        raise ValueError(f"payload_kg must be a non-negative mass [kg], got {payload_kg!r}")
    mass = robot.platform_mass * robot.platform_mass_factor
    return robot.replace(platform_mass_factor=robot.platform_mass_factor
                         * (mass + payload_kg) / mass)


@dataclass(frozen=True)
class Distribution:
    """The ranges of the plant and loop distribution (see the module table), SI units."""

    payload_kg: tuple[float, float] = (0.0, 2.0)
    friction_scale: tuple[float, float] = (0.5, 2.0)    # log-uniform
    gain_scale: tuple[float, float] = (0.9, 1.1)
    compute_delay_s: tuple[float, float] = (0.0, 0.009)
    sensor_noise_counts: tuple[float, float] = (0.0, 1.0)
    as_built: bool = True                                # a fresh as-built draw per condition

    def __post_init__(self) -> None:
        for name in ("payload_kg", "friction_scale", "gain_scale", "compute_delay_s",
                     "sensor_noise_counts"):
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and 0.0 <= low <= high):
                raise ValueError(f"Distribution.{name} must be a range 0 <= low <= high, got "
                                 f"{(low, high)}")
        if self.friction_scale[0] <= 0.0 or self.gain_scale[0] <= 0.0:
            raise ValueError("Distribution.friction_scale and gain_scale must be positive")
        if self.compute_delay_s[1] >= 0.01:
            raise ValueError("Distribution.compute_delay_s must stay inside the 10 ms period")


@dataclass(frozen=True)
class Condition:
    """One plant and loop of the protocol (SI units); ``seed`` also drives the as-built draw."""

    name: str
    seed: int | None          # None: the bundled robot as built
    payload_kg: float = 0.0
    friction_scale: float = 1.0
    gain_scale: float = 1.0
    compute_delay_s: float = DEFAULT_COMPUTE_DELAY
    sensor_noise_counts: float = 0.0
    _robot: RobotParams | None = field(default=None, repr=False, compare=False)

    def robot(self) -> RobotParams:
        """The simulated robot: the as-built draw with the payload on its platform (a plate
        spread like the platform itself: mass and inertias scale together)."""
        if self._robot is not None:
            return self._robot
        design = RobotParams.default()
        built = RobotParams.default_as_built() if self.seed is None else \
            draw_as_built(design, self.seed)
        robot = with_payload(built, self.payload_kg)
        object.__setattr__(self, "_robot", robot)
        return robot

    def perturbation(self) -> PlantPerturbation:
        """Friction and gain as a plant perturbation (applied at reset)."""
        return PlantPerturbation(friction_scale=self.friction_scale, gain_scale=self.gain_scale)

    def env_kwargs(self) -> dict[str, Any]:
        """The environment's arguments for this condition."""
        return {"robot": self.robot(), "compute_delay": self.compute_delay_s,
                "sensor_noise": self.sensor_noise_counts}

    def describe(self) -> dict[str, float | int | str | None]:
        """The condition as plain values (for tables and JSON)."""
        return {"name": self.name, "seed": self.seed, "payload_kg": self.payload_kg,
                "friction_scale": self.friction_scale, "gain_scale": self.gain_scale,
                "compute_delay_s": self.compute_delay_s,
                "sensor_noise_counts": self.sensor_noise_counts}


NOMINAL = Condition("nominal", None)


def check_set(name: str, count: int) -> int:
    if name not in SET_SEEDS:
        raise KeyError(f"unknown set {name!r}; the protocol's sets are {sorted(SET_SEEDS)}")
    if not 0 <= count <= SET_SIZE:
        raise ValueError(f"count must lie in [0, {SET_SIZE}], got {count}")
    return SET_SEEDS[name]


def draw_conditions(set_name: str, count: int,
                    distribution: Distribution | None = None) -> list[Condition]:
    """``count`` conditions of a named set (``train`` or ``eval``), each from its own seed."""
    start = check_set(set_name, count)
    dist = distribution or Distribution()
    out = []
    for k in range(count):
        seed = start + k
        rng = np.random.default_rng(seed)
        f_lo, f_hi = dist.friction_scale
        out.append(Condition(
            name=f"{set_name}_{k}", seed=seed if dist.as_built else None,
            payload_kg=float(rng.uniform(*dist.payload_kg)),
            friction_scale=float(math.exp(rng.uniform(math.log(f_lo), math.log(f_hi)))),
            gain_scale=float(rng.uniform(*dist.gain_scale)),
            compute_delay_s=float(rng.uniform(*dist.compute_delay_s)),
            sensor_noise_counts=float(rng.uniform(*dist.sensor_noise_counts))))
    return out
