"""The standard tasks of ``prs3 compare``: one tracking and one point-to-point episode.

The paper does not print its references; these follow its figures' kind and scale:

* ``tracking``: heave, roll and pitch sines together (as Fig. 7): 30 mm of heave at 2 s,
  0.10 rad of roll at 1.5 s and 0.10 rad of pitch at 1.7 s, about the home pose, 10 s.
* ``point_to_point``: set points commanded as steps (as Fig. 8 / Table 5): home for 1 s, then
  heave +30 mm, a 0.1 rad roll, a -0.1 rad pitch and home again, each held 2 s, 9 s in all.
"""

from __future__ import annotations

import numpy as np

from experiments.harness import Task
from prs3_env.params import RobotParams
from prs3_env.references import MultiSine, PointToPoint


def tracking_reference(params: RobotParams) -> MultiSine:
    return MultiSine.about_home(params, amplitude=(0.03, 0.10, 0.10), period=(2.0, 1.5, 1.7),
                                phase=(0.0, 0.0, 0.0), duration=10.0)


def point_to_point_reference(params: RobotParams) -> PointToPoint:
    home = np.array(params.home_pose)
    steps = [home, home + [0.03, 0.0, 0.0], home + [0.03, 0.10, 0.0],
             home + [0.03, 0.10, -0.10], home]
    return PointToPoint(poses=[tuple(p) for p in steps], hold=(1.0, 2.0, 2.0, 2.0, 2.0),
                        transition=0.0)


def standard_tasks(params: RobotParams | None = None, seed: int = 0) -> list[Task]:
    params = params or RobotParams.default()
    return [Task("tracking", "PRS3-Track-v0", tracking_reference(params), seed),
            Task("point_to_point", "PRS3-PointToPoint-v0", point_to_point_reference(params),
                 seed)]
