"""The environments' two action interfaces, and the normalised one's map onto volts.

* ``"volts"``: the action is the three amplifier command voltages [V], ``Box(-10, 10)``, as the
  real robot's interface card takes them.
* ``"normalized"``: the action ``a`` in ``Box(-1, 1)`` is the deviation from the voltage that
  holds the robot still where its encoders say it is, in units of :data:`NORMALIZED_SPAN` volts:
  ``volts = G(q, pose) / force_per_volt + span * a``. ``a = 0`` holds the platform against
  gravity, and the whole box is the range good control uses (with a wide margin), so that an RL
  algorithm's exploration, which spreads over the whole box, stays gentle.

:class:`NormalizedAction` is the one implementation of that map: the environments apply it to
the observation they just returned, agent files trained on it apply it to the observation they
are given (:mod:`agents.policy`), so both compute the very same volts. The gravity force comes
from the robot file's own dynamic model (what an environment may know about its robot), not from
the simulator.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.observation import ObsLayout
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

ACTION_SCALES = ("volts", "normalized")

#: Volts one unit of normalised action adds to the gravity hold. The nine classical controllers
#: stay within 0.35 V of the hold on the default tracking task (0.08-0.09 V RMS) and within
#: 0.14 V on the default point-to-point task (docs/environments.md); 1.5 V leaves room for
#: stiction, a 20 % heavier or weaker plant and recovering from a disturbance, while a constant
#: full-scale action (485 N, 12 m/s^2 at a slider) still takes 0.15 s to cross the half stroke.
NORMALIZED_SPAN = 1.5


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

    def hold(self, observation: ArrayLike) -> NDArray[np.float64]:
        """The gravity-hold voltages [V] at the measured state of one observation (shape (3,))
        or a batch ((n, 3))."""
        obs = np.asarray(observation, dtype=np.float64)
        q, pose = self.layout.get(obs, "q"), self.layout.get(obs, "pose")
        return self.model.force_to_volts(self.model.gravity(q, pose))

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
        return self.hold(observation) + self.span * np.clip(a, -1.0, 1.0)
