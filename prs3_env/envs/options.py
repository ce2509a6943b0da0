"""Options of the prs3 environments, as frozen dataclasses (like :class:`~prs3_env.sim.SimOptions`).

* :class:`RewardOptions`: the reward (healthy reward, tracking and effort costs, failure cost);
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
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.envs import kernel
from prs3_env.robot.params import RobotParams
from prs3_env.sim.mjcf import SimOptions
from prs3_env.sim.plant import PlantPerturbation


def _check_nonnegative(owner: object, name: str, value: float, positive: bool = False) -> None:
    ok = isinstance(value, int | float) and math.isfinite(value) and (
        value > 0.0 if positive else value >= 0.0)
    if not ok:
        kind = "positive" if positive else "non-negative"
        raise ValueError(f"{type(owner).__name__}.{name} must be a {kind} finite number, "
                         f"got {value!r}")


#: The keywords of every environment that set the reward (RewardOptions' fields).
REWARD_KEYWORDS = ("healthy_reward", "tracking_weight", "tracking_scales", "effort_weight",
                   "failure_cost")


def _options_of(cls: type, name: str, value: Any) -> Any:
    """``value`` as ``cls`` (a frozen dataclass): itself, None (the defaults), or built from
    a mapping of its fields (unknown keys raise ``ValueError`` naming them)."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(value) - set(names))
        if unknown:
            raise ValueError(f"{name} key(s) {unknown} unknown; use {names}")
        return cls(**dict(value))
    raise TypeError(f"{name} must be {cls.__name__} or a dict of its fields, got "
                    f"{type(value).__name__}")


def plain(options: Any) -> dict[str, Any]:
    """A frozen options dataclass as plain data (tuples as lists): what ``env.spec.kwargs``
    holds and JSON carries; ``of`` builds it back."""
    return {f.name: (list(v) if isinstance(v := getattr(options, f.name), tuple) else v)
            for f in dataclasses.fields(options)}


@dataclass(frozen=True)
class RewardOptions:
    """The reward: a healthy reward per surviving step, less bounded costs (Gymnasium's MuJoCo
    v5 form); Markov, and bounded by the discounted horizon.

    Per step, from the encoders' slider errors ``e_i = q_i - q_ref_i`` [m] and the volts
    ``V_i`` the DAC applied:

    * ``tracking = tracking_weight * mean over sliders i and scales s of x^2 / (1 + x^2)``,
      ``x = e_i / s``: each kernel quadratic for small errors, half its bound at its scale,
      never above 1, still sloped far out; the coarse scale (5 mm) pulls from far away, the
      fine one (0.5 mm) keeps a slope down to the encoders' resolution;
    * ``effort = effort_weight * mean_i (V_i / dac_range)^2``: at most ``effort_weight``;
    * a step that does not end in a failure earns ``healthy_reward - tracking - effort``,
      which is at least 0 (validated: ``healthy_reward >= tracking_weight +
      effort_weight``); the failing step earns ``-(tracking + effort + failure_cost)``, no
      healthy reward, and ends the episode.

    So the reward depends on the step alone (no step index), lies in :meth:`step_range`, and a
    return is at most :meth:`discounted_return_bound` ``= healthy_reward / (1 - gamma)``. A
    crash at step k scores at most :meth:`crash_return_bound` ``(k) = (k - 1) *
    healthy_reward - failure_cost``, and the same behaviour crashing one step later scores no
    lower (the extra step earns at least 0). The computation is one compiled function,
    :func:`prs3_env.envs.kernel.reward_terms`, which the environments' step and
    :meth:`terms` both run.

    healthy_reward: per surviving step; tracking_weight, effort_weight: the costs' bounds
    (dimensionless); tracking_scales [m]: one to four kernel scales; failure_cost: paid once
    on the failing step (>= 0).
    """

    healthy_reward: float = 1.0
    tracking_weight: float = 0.9
    tracking_scales: tuple[float, ...] = (0.005, 0.0005)
    effort_weight: float = 0.1
    failure_cost: float = 0.0

    def __post_init__(self) -> None:
        scales = self.tracking_scales
        if isinstance(scales, int | float):
            scales = (scales,)
        if not (isinstance(scales, tuple | list) and 1 <= len(scales) <= kernel.MAX_SCALES):
            raise ValueError(f"RewardOptions.tracking_scales must be 1 to {kernel.MAX_SCALES} "
                             f"positive lengths [m], got {self.tracking_scales!r}")
        for s in scales:
            _check_nonnegative(self, "tracking_scales", s, positive=True)
        object.__setattr__(self, "tracking_scales", tuple(float(s) for s in scales))
        _check_nonnegative(self, "healthy_reward", self.healthy_reward)
        _check_nonnegative(self, "tracking_weight", self.tracking_weight, positive=True)
        _check_nonnegative(self, "effort_weight", self.effort_weight)
        _check_nonnegative(self, "failure_cost", self.failure_cost)
        if self.healthy_reward < self.tracking_weight + self.effort_weight:
            raise ValueError(f"RewardOptions.healthy_reward ({self.healthy_reward}) must be at "
                             f"least tracking_weight + effort_weight ({self.tracking_weight} + "
                             f"{self.effort_weight}), so that a surviving step never earns less "
                             "than 0 and an earlier crash never scores higher; raise it or "
                             "lower the weights")

    @classmethod
    def of(cls, value: RewardOptions | Mapping[str, Any] | None = None,
           **keywords: Any) -> RewardOptions:
        """The options from an environment's ``reward=`` (RewardOptions, a dict of its fields
        or None) and its plain keywords (``healthy_reward=``... : those not None). Giving
        both forms, or an unknown key, raises ``ValueError`` naming it."""
        given = {k: v for k, v in keywords.items() if v is not None}
        unknown = sorted(set(given) - set(REWARD_KEYWORDS))
        if unknown:
            raise ValueError(f"unknown reward keyword(s) {unknown}; use {list(REWARD_KEYWORDS)}")
        if given and value is not None:
            raise ValueError(f"give the reward as reward= or as keywords {sorted(given)}, not "
                             "both")
        if given:
            return cls(**given)
        return _options_of(cls, "reward", value)

    @property
    def constants(self) -> NDArray[np.float64]:
        """The options at their places of :data:`prs3_env.envs.kernel.REWARD_ROW`."""
        row = kernel.REWARD_ROW
        c = row.zeros()
        for name in ("healthy_reward", "tracking_weight", "effort_weight", "failure_cost"):
            c[row.offset(name)] = getattr(self, name)
        c[row.offset("scale_count")] = len(self.tracking_scales)
        c[row.offset("scales"):row.offset("scales") + len(self.tracking_scales)] = \
            self.tracking_scales
        return c

    def terms(self, error: ArrayLike, volts: ArrayLike, dac_range: float,
              failed: bool = False) -> dict[str, float]:
        """The step's reward and its terms as ``info`` holds them (``reward``,
        ``reward_healthy``, ``reward_tracking``, ``reward_effort``, ``reward_failure``) for
        slider errors [m] (3,), applied volts [V] (3,) and the DAC's range [V]."""
        out = kernel.TERMS_ROW.zeros()
        reward = kernel.reward_terms(self.constants, np.asarray(error, dtype=float),
                                     np.asarray(volts, dtype=float), float(dac_range),
                                     bool(failed), out)
        keys = kernel.OUT_ROW.place("terms").info
        assert isinstance(keys, tuple)  # one info key per term
        return {"reward": float(reward),
                **{key: float(value) for key, value in zip(keys, out, strict=True)}}

    def tracking_cost(self, error: ArrayLike) -> float:
        """The tracking cost of slider errors ``error`` [m] (3,); in ``[0, tracking_weight]``."""
        return -self.terms(error, np.zeros(3), 1.0)["reward_tracking"]

    def effort_cost(self, volts: ArrayLike, dac_range: float) -> float:
        """The effort cost of applied volts [V] (3,) with the DAC's range [V]; in
        ``[0, effort_weight]``."""
        return -self.terms(np.zeros(3), volts, dac_range)["reward_effort"]

    def step_range(self) -> tuple[float, float]:
        """The smallest and largest reward of one step: ``-(tracking_weight + effort_weight +
        failure_cost)`` (a failing step at the worst costs) and ``healthy_reward``."""
        return (-(self.tracking_weight + self.effort_weight + self.failure_cost),
                self.healthy_reward)

    def discounted_return_bound(self, gamma: float = 0.99) -> float:
        """The largest discounted return, ``healthy_reward / (1 - gamma)`` (100 at 0.99)."""
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {gamma!r}")
        return self.healthy_reward / (1.0 - gamma)

    def crash_return_bound(self, steps: int) -> float:
        """The largest return of an episode that fails at its step ``steps`` (>= 1):
        ``(steps - 1) * healthy_reward - failure_cost``."""
        if int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be a whole number >= 1, got {steps!r}")
        return (steps - 1) * self.healthy_reward - self.failure_cost

    def crash_horizon(self, worst_return: float) -> int:
        """k*: the last step at which a crash scores below ``worst_return`` whatever came
        before, the largest k with ``crash_return_bound(k) < worst_return``."""
        if self.healthy_reward == 0.0:
            raise ValueError("with healthy_reward 0 no step count bounds a crash's return")
        return int(math.ceil((worst_return + self.failure_cost) / self.healthy_reward))


@dataclass(frozen=True)
class PhysicsLimits:
    """What the mechanism can do: a simulation outside it has diverged (``"physics: ..."``).

    Checked after every control period, on what the plant reports:

    * max_gap [m]: the worst loop-closure gap over the period (rod end to sphere centre). The
      default settings keep it below 1 um in any motion the drives can make
      (``docs/simulation.md``); 1 mm means the constraint solver has lost the closed chain.
    * speed_factor: the slider speed limit as a multiple of the speed a drive at its peak force
      gives the rotor inertia alone over the whole stroke, ``sqrt(2 F_peak stroke / m_rotor)``
      (robot file: 4185 N, 0.25 m, 39.5 kg, so 7.3 m/s; times 1.5: 10.9 m/s). Full-scale
      volts from home reach 3.6 m/s at the end stop; the motor's rating (2000 rpm, 0.33 m/s)
      is the drive's business, not a sign of divergence.
    * acceleration_factor: the slider acceleration limit as a multiple of what the drive's peak
      force gives the rotor inertia alone (4185 N / 39.5 kg = 106 m/s^2; times 5: 530 m/s^2).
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

    @classmethod
    def of(cls, value: PhysicsLimits | Mapping[str, float] | None) -> PhysicsLimits:
        """The limits themselves, the defaults (None), or built from a dict of the fields
        (unknown keys raise ``ValueError`` naming them)."""
        return _options_of(cls, "physics_limits", value)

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
        """The options themselves, the defaults (None), or built from a mapping such as
        ``{"mass": 0.2}`` (unknown keys raise ``ValueError`` naming them)."""
        return _options_of(cls, "randomization", value)

    def draw(self, rng: np.random.Generator) -> PlantPerturbation:
        """One perturbation of the plant, uniformly within the ranges."""
        return PlantPerturbation(
            mass_scale=float(rng.uniform(1 - self.mass, 1 + self.mass)),
            friction_scale=float(rng.uniform(1 - self.friction, 1 + self.friction)),
            gain_scale=float(rng.uniform(1 - self.gain, 1 + self.gain)))


def sim_options_of(value: SimOptions | Mapping[str, Any] | None) -> SimOptions | None:
    """``sim_options``: :class:`~prs3_env.sim.SimOptions`, None (the defaults) or a dict of
    its fields (lists as tuples; unknown keys raise ``ValueError`` naming them)."""
    if isinstance(value, Mapping):
        value = {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
    return None if value is None else _options_of(SimOptions, "sim_options", value)


#: The options keywords of the environments and how each is built from its plain form.
OPTION_KEYWORDS = {"reward": RewardOptions, "randomization": RandomizationOptions,
                   "physics_limits": PhysicsLimits, "sim_options": SimOptions}


def plain_kwargs(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """An environment's keywords with its options objects as plain data (dicts, lists), as
    ``env.spec.kwargs`` keeps them: ``EnvSpec.to_json`` and ``gymnasium.make(env.spec)``
    then give the same environment."""
    out = dict(kwargs)
    for name, cls in OPTION_KEYWORDS.items():
        if isinstance(out.get(name), cls):
            out[name] = plain(out[name])
    if isinstance(out.get("preview"), tuple):
        out["preview"] = list(out["preview"])
    return out


def plain_spec(spec: Any) -> Any:
    """A :class:`~gymnasium.envs.registration.EnvSpec` (or None) with :func:`plain_kwargs`."""
    return None if spec is None else dataclasses.replace(spec, kwargs=plain_kwargs(spec.kwargs))
