"""The environments' two action interfaces, and the normalised one's map onto volts.

* ``"volts"``: the action is the three amplifier command voltages [V], ``Box(-10, 10)``, as the
  real robot's interface card takes them.
* ``"normalized"``: the action ``a`` in ``Box(-1, 1)`` is the deviation from the voltage that
  holds the robot still where its encoders say it is, in units of the environment's
  ``action_span`` volts (default :data:`NORMALIZED_SPAN`): ``volts = G(q, pose) /
  force_per_volt + span * a``. ``a = 0`` holds the platform against gravity, and the whole box is
  the range good control uses, so that an RL algorithm's exploration, which spreads over the
  whole box, stays gentle.

:class:`NormalizedAction` is the one implementation of that map: the environments apply it to
the observation they just returned, agent files trained on it apply it to the observation they
are given (:mod:`agents.policy`), so both compute the very same volts. The gravity force comes
from the robot file's own dynamic model (what an environment may know about its robot), not from
the simulator. Its arithmetic is one compiled function, :func:`normalized_volts_into` (the
dynamic model's compiled kernel for G), which the environments' compiled step calls too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.observation import DEFAULT_ACTION_SPAN, ObsLayout
from prs3_env.robot.compiled import jit
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.dynamics.kernel import KernelConstants, terms_kernel
from prs3_env.robot.params import RobotParams
from prs3_env.robot.rows import Place, Row

ACTION_SCALES = ("volts", "normalized")

#: Volts [V] one unit of normalised action adds to the gravity hold by default (the
#: environments' ``action_span``). Chosen from what the nine classical controllers command on
#: the protocol's plants (``python -m experiments.action_span``, docs/results/action_span.json,
#: docs/environments.md): over 3 plants of the protocol's ``train`` set, 2 tracking and 2
#: point-to-point references each, every step of the nine, their deviation from the hold has a
#: median of 0.04 V, a 99th percentile of 0.24 V, a 99.9th of 0.37 V (rounded up: 0.4 V) and a
#: maximum of 0.56 V. Uniform random actions at 0.4 V survive a median of 526 steps on the
#: default tracking task (30 episodes), against 123 at the former 1.5 V.
NORMALIZED_SPAN: float = DEFAULT_ACTION_SPAN


def check_action_span(action_span: float) -> float:
    """``action_span`` [V] as a float if it is positive and finite, else ``ValueError``."""
    if not (isinstance(action_span, int | float) and not isinstance(action_span, bool)
            and np.isfinite(action_span) and action_span > 0.0):
        raise ValueError(f"action_span must be positive finite volts [V] of one unit of "
                         f"normalised action (default {NORMALIZED_SPAN}), got {action_span!r}")
    return float(action_span)


def check_action_scale(action_scale: str) -> str:
    """``action_scale`` itself if it is one of :data:`ACTION_SCALES`, else ``ValueError``."""
    if action_scale not in ACTION_SCALES:
        raise ValueError(f"action_scale must be one of {ACTION_SCALES}, got {action_scale!r}")
    return action_scale


class NormalizedAction:
    """``volts = G(q, pose) / force_per_volt + span * clip(a, -1, 1)`` from an observation.

    Args:
        params: the robot file (its own dynamic model gives G).
        layout: the layout of the observations given to :meth:`to_volts` (``q`` and ``pose``,
            the encoder positions [m] and their forward kinematics, are read from it).
        span: volts of one unit of action [V], > 0.

    Components of ``a`` outside [-1, 1] are clipped to it, as stable-baselines3 does for a Box
    action space: the box is the definition of the action. NaN or inf raises ``ValueError``
    naming the component.
    """

    def __init__(self, params: RobotParams, layout: ObsLayout,
                 span: float = NORMALIZED_SPAN) -> None:
        if not (np.isfinite(span) and span > 0.0):
            raise ValueError(f"NormalizedAction.span must be positive volts, got {span!r}")
        self.params = params
        self.layout = layout
        self.span = float(span)
        self.model = DynamicModel.from_params(params)
        pose = layout.field("pose")
        if pose.compression != "linear":
            raise ValueError("NormalizedAction reads the pose field linearly; this layout "
                             f"stores it as {pose.compression!r}")
        #: what :func:`normalized_volts_into` reads: the constants (:data:`MAP_ROW`) and the
        #: dynamic model's kernel constants
        self.constants = MAP_ROW.zeros()
        for name, value in (("pose_start", pose.start), ("pose_scale", pose.scale),
                            ("pose_offset", pose.offset),
                            ("force_per_volt", params.force_per_volt), ("span", self.span)):
            self.constants[MAP_ROW.slice(name)] = value
        self.dynamics: KernelConstants = self.model._constants()

    def hold(self, observation: ArrayLike) -> NDArray[np.float64]:
        """The gravity-hold voltages [V] at the measured state of one observation (shape (3,))
        or a batch ((n, 3))."""
        obs = np.asarray(observation, dtype=np.float64)
        return self.to_volts(np.zeros(obs.shape[:-1] + (3,)), obs)

    def to_volts(self, action: ArrayLike, observation: ArrayLike) -> NDArray[np.float64]:
        """Command volts [V] for normalised action(s) ``a`` (shape (3,) or (n, 3)) taken on
        ``observation`` (matching shape)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape[-1:] != (3,):
            raise ValueError(f"a normalised action has three components, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            where = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"action[{int(where[-1])}] is {a[tuple(where)]}: a normalised "
                             "action must be finite")
        obs = np.asarray(observation, dtype=np.float64)
        rows_a, rows_obs = a.reshape(-1, 3), obs.reshape(-1, obs.shape[-1])
        if len(rows_a) != len(rows_obs) or obs.shape[-1] != self.layout.size:
            raise ValueError(f"actions of shape {a.shape} need observations of shape "
                             f"{a.shape[:-1] + (self.layout.size,)}, got {obs.shape}")
        out = np.empty((len(rows_a), 3))
        for k in range(len(rows_a)):
            normalized_volts_into(self.constants, *self.dynamics, rows_a[k], rows_obs[k],
                                  out[k])
        return out.reshape(a.shape)


# --- the compiled map ----------------------------------------------------------------------------
#: The map's constants (NormalizedAction.constants).
MAP_ROW = Row(
    "the normalised action's constants",
    Place("pose_start", doc="where the pose field starts in an observation"),
    Place("pose_scale", 3, doc="the pose field's scale (stored value to m, rad, rad)"),
    Place("pose_offset", 3, "m, rad, rad", "the pose field's offset"),
    Place("force_per_volt", unit="N/V", doc="the robot's force per volt"),
    Place("span", unit="V", doc="volts of one unit of action"),
)
MAP = MAP_ROW.at
MAP_CONSTANTS = MAP_ROW.size


@jit
def normalized_volts_into(constants, geometry, leg_cs, tvec, legs, rod_h, bodies, platform_h,
                          platform_i, action, observation, out):  # pragma: no cover
    """``G(pose) / force_per_volt + span * clip(a, -1, 1)`` [V] into ``out`` for one action and
    the observation it is taken on (its pose decoded as :meth:`ObsLayout.get` decodes it; G
    by the dynamic model's compiled kernel, as :meth:`DynamicModel.gravity` computes it)."""
    start = int(constants[MAP.pose_start])
    pose = np.empty(3)
    for j in range(3):
        pose[j] = (np.float64(observation[start + j]) * constants[MAP.pose_scale + j]
                   + constants[MAP.pose_offset + j])
    _, _, g, _ = terms_kernel(geometry, leg_cs, tvec, legs, rod_h, bodies, platform_h,
                              platform_i, pose, np.zeros(3), np.empty((0, 3)), False)
    for j in range(3):
        a = min(max(action[j], -1.0), 1.0)
        out[j] = g[j] / constants[MAP.force_per_volt] + constants[MAP.span] * a
