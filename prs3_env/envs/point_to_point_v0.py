"""PRS3-PointToPoint-v0: regulation to set points on the 3-PRS (the paper's Table 5 task)."""

from __future__ import annotations

from typing import Any

import numpy as np

from prs3_env.envs.base import PRS3BaseEnv
from prs3_env.references import PointToPoint, Reference
from prs3_env.robot.params import RobotParams

SET_POINT_SPAN = (0.04, 0.12, 0.12)  # m, rad, rad about the home pose
N_SET_POINTS = 4
HOLD = 2.0                           # s per set point
SET_POINT_TRANSITION = 1.0           # s: minimum-jerk move to each set point


def check_set_point_transition(transition: object) -> float:
    """``set_point_transition`` [s] as a float, or a ``ValueError`` naming it: a move to a set
    point must end within the set point's ``HOLD`` seconds, ``0 <= transition < HOLD``."""
    if not (isinstance(transition, int | float) and 0.0 <= transition < HOLD):
        raise ValueError(f"set_point_transition must lie in [0, {HOLD:g}) s, got {transition!r}")
    return float(transition)


def random_set_points(params: RobotParams, rng: np.random.Generator,
                      transition: float = SET_POINT_TRANSITION) -> Reference:
    """The default reference of PRS3-PointToPoint-v0: home for 2 s, then four random set points,
    each reached by a minimum-jerk move of ``transition`` seconds [0, 2) and held for the rest
    of its 2 s (10 s in all); ``transition = 0`` commands each set point as a step."""
    transition = check_set_point_transition(transition)
    home = np.array(params.home_pose)
    points = [tuple(home)] + [tuple(home + rng.uniform(-1.0, 1.0, 3) * np.array(SET_POINT_SPAN))
                              for _ in range(N_SET_POINTS)]
    return PointToPoint(poses=points, hold=HOLD - transition, transition=transition,
                        start=tuple(home))


class PRS3PointToPointEnv(PRS3BaseEnv):
    """Regulate the 3-PRS of Vallés et al. (2012) to a sequence of set points.

    Everything (actions, observations, rewards, episode end, information, arguments) is as in
    :class:`~prs3_env.envs.track_v0.PRS3TrackEnv`; only the task differs. The reference is a
    sequence of set-point poses, each reached by a minimum-jerk (quintic) move and held; with
    ``set_point_transition=0`` each is commanded as a step instead (the reference velocity and
    acceleration are zero, as for the paper's point-to-point controllers PD+G, PD+G0, PID and
    inverse dynamics with ``v = -Kd qd - Kp e``; the paper's Table 5 task,
    ``prs3_env.references.presets.table5_set_points``, is such a sequence of steps).

    ## Default reference
    The home pose for 2 s, then four set points drawn uniformly within +-40 mm of heave and
    +-0.12 rad of roll and pitch about home, each reached by a 1 s minimum-jerk move and held
    for 1 s: 10 s, 1000 steps. Steps would cost even the best controllers several millimetres
    for a few hundred milliseconds after each switch (Paden-Panja, seed 0: a return of 664 and
    3-9 mm RMS per slider, against 746 and 0.6-0.8 mm with the moves). Pass ``reference=PointToPoint(...)`` (or
    ``reset(options={"reference": ...})``) for your own sequence.

    ## Arguments
    Those of :class:`~prs3_env.envs.track_v0.PRS3TrackEnv`, and:

    | argument | default | meaning |
    | --- | --- | --- |
    | `set_point_transition` | 1.0 | duration [s] of the minimum-jerk move to each default set point, in [0, 2); 0: steps |

    ``PRS3-PointToPointNormalized-v0`` is this environment with ``action_scale="normalized"``
    ("Normalized" in an id names the action interface alone). On its default references the
    nine baselines return 572-983 (seeds 0, 1; PD+G0 the worst), so no crash before step
    k* = 572 beats any of them (see the tracking environment's Rewards).

    ## Version history
    * v0: first release; default set points reached by minimum-jerk moves (steps with
      ``set_point_transition=0``) before any published result.
    * v0 (issue 23, before any published result): the reward in Gymnasium's healthy-reward
      form, as for ``PRS3-Track-v0``.
    """

    def __init__(self, *args: Any, set_point_transition: float = SET_POINT_TRANSITION,
                 **kwargs: Any) -> None:
        self.set_point_transition = check_set_point_transition(set_point_transition)
        super().__init__(*args, **kwargs)

    def default_reference(self, rng: np.random.Generator) -> Reference:
        return random_set_points(self.params, rng, self.set_point_transition)
