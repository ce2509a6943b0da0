"""What the fork server of the bridge's helpers holds before it forks one
(:mod:`hw_bridge.processes`): the helpers' modules, imported, and the compiled kernels they call
(the kinematics, the dynamic model's terms) loaded from numba's cache, so that a helper starts
without either. Nothing of the simulation: the robot's PC has no MuJoCo, and a card server
(the emulated cards, for rehearsals and tests) imports its plant itself.

Importing this module runs :func:`warm` on the bundled robot, as drawn and as built: a fraction
of a second in the server.
"""

from __future__ import annotations

import numpy as np

import hw_bridge.card_server
import hw_bridge.log_writer
import hw_bridge.policy_worker
import hw_bridge.supervisor  # noqa: F401 - imported for the helpers forked from here
from hw_bridge.motion import model_for, rest_pose
from prs3_env.robot import kinematics
from prs3_env.robot.params import RobotParams


def warm(params: RobotParams) -> None:
    """Call each compiled kernel a helper uses once, at ``params``'s rest pose (their first
    calls in a process load them from numba's cache)."""
    pose = rest_pose(params)
    q = kinematics.inverse(params, pose)
    kinematics.forward(params, q)
    model_for(params).terms(q, np.zeros(3), velocities=(np.zeros(3),))


for _robot in (RobotParams.default(), RobotParams.default_as_built()):
    warm(_robot)
