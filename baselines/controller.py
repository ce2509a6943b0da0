"""The base class of the paper's controllers: decode the observation, apply a force law, send
volts through the policy interface of :mod:`prs3_env.policy` (stable-baselines3's ``predict``).

Controllers read the observation only through its :class:`~prs3_env.observation.ObsLayout`,
never through the simulator, so the same object runs in the environments and on the robot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from baselines.gains import load_gains
from prs3_env.observation import ObsLayout
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams


class ClassicalController:
    """Base of the paper's controllers: decode the observation, apply a force law, send volts.

    Subclasses set ``name``, ``table`` (where the paper gives the law), ``gain_names`` and
    implement :meth:`law`, which returns slider forces [N]. The forces become amplifier
    commands through the drive constants (force / ``params.force_per_volt``), saturated at the
    DAC range (``params.dac_range``), as the card would; integral terms, where a law has
    one, are clamped at ``integral_limit`` [N] (anti-windup) and reset by :meth:`reset` or
    ``episode_start``.

    Args:
        params: the robot (geometry and drive constants).
        model: the dynamic model the law uses (the identified one in the paper).
        gains: a gain set's name (``"tuned"``, the default, or ``"hand"``: see
            :mod:`baselines.gains`) or a gain file's path (``prs3 tune --out``), or gain
            values overriding the tuned set's.
        layout: the observation layout of the environment (default: the standard one).
    """

    name: ClassVar[str] = ""
    table: ClassVar[str] = ""
    gain_names: ClassVar[tuple[str, ...]] = ()
    integral: ClassVar[bool] = False

    def __init__(self, params: RobotParams, model: DynamicModel,
                 gains: Mapping[str, float] | str | Path | None = None,
                 layout: ObsLayout | None = None) -> None:
        self.params = params
        self.model = model
        if isinstance(gains, str | Path):
            merged = load_gains(self.name, gains)
        else:
            merged = {**load_gains(self.name), **dict(gains or {})}
        for key in self.gain_names + (("integral_limit",) if self.integral else ()):
            value = merged.get(key)
            if value is None or not (isinstance(value, int | float) and math.isfinite(value)
                                     and value >= 0.0):
                raise ValueError(f"{self.name}: gain {key!r} must be a non-negative number, "
                                 f"got {value!r}")
        unknown = set(merged) - set(self.gain_names) - {"integral_limit"}
        if unknown:
            raise ValueError(f"{self.name}: unknown gains {sorted(unknown)}; this law uses "
                             f"{list(self.gain_names)}")
        self.gains = {k: float(v) for k, v in merged.items()}
        self.obs_layout = layout or ObsLayout(params)
        self.dt = params.control_period
        self._integral = np.zeros((1, 3))
        # one gather decodes the six fields the laws read (q, qd, pose, q_ref, qd_ref, qdd_ref)
        fields = [self.obs_layout.field(n) for n in ("q", "qd", "pose", "q_ref", "qd_ref",
                                                  "qdd_ref")]
        compressed = [f.name for f in fields if f.compression != "linear"]
        if compressed:
            raise ValueError(f"{self.name}: the laws read {compressed} linearly; this layout "
                             "stores them compressed")
        self._idx = np.concatenate([np.arange(f.start, f.start + f.size) for f in fields])
        self._scale = np.concatenate([f.scale for f in fields])
        self._offset = np.concatenate([f.offset for f in fields])

    def reset(self) -> None:
        """Forget the integral of the error (a new episode)."""
        self._integral = np.zeros_like(self._integral)

    def predict(self, observation: ArrayLike, state: Any = None,
                episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """Voltages [V] for one observation (obs_dim,) or a batch (n, obs_dim)."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.obs_layout.size:
            raise ValueError(f"{self.name}: observation must have {self.obs_layout.size} values "
                             f"(or shape (n, {self.obs_layout.size})), got shape {obs.shape}")
        if not np.isfinite(batch.sum()):
            row, col = (int(x) for x in np.argwhere(~np.isfinite(batch))[0])
            field = next(f for f in self.obs_layout.fields if f.start <= col < f.start + f.size)
            where = f"row {row}, " if not single else ""
            raise ValueError(f"{self.name}: observation {where}field {field.name!r} (index "
                             f"{col}) is {batch[row, col]}")
        n = len(batch)
        if self._integral.shape[0] != n:
            self._integral = np.zeros((n, 3))
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,))
            self._integral[starts] = 0.0
        out = np.empty((n, 3), dtype=np.float32)
        limit = self.params.dac_range
        decoded = batch[:, self._idx] * self._scale + self._offset
        for i in range(n):
            d = decoded[i]
            force = self.law(d[0:3], d[3:6], d[6:9], d[9:12], d[12:15], d[15:18], i)
            out[i] = np.clip(force / self.params.force_per_volt, -limit, limit)
        return (out[0] if single else out), state

    def law(self, q: NDArray, qd: NDArray, pose: NDArray, q_ref: NDArray, qd_ref: NDArray,
            qdd_ref: NDArray, i: int) -> NDArray:
        """Slider forces [N] for measured and reference joint quantities (SI units)."""
        raise NotImplementedError

    def _integrate(self, e: NDArray, i: int, scale: float | NDArray = 1.0) -> NDArray:
        """Integral of the error, clamped so that |scale * Ki * int(e)| <= integral_limit."""
        ki, lim = self.gains["ki"], self.gains["integral_limit"]
        acc = self._integral[i] + e * self.dt
        if ki > 0.0:
            bound = lim / (ki * np.maximum(np.abs(scale), 1e-12))
            acc = np.clip(acc, -bound, bound)
        self._integral[i] = acc
        return acc
