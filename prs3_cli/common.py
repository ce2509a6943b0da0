"""What the commands share: loading a robot file, and the robot the emulated cards move."""

from __future__ import annotations

import dataclasses

from prs3_env.robot.params import RobotParams

#: help text of ``--emulated-robot`` (``prs3 deploy`` and ``prs3 commission``)
EMULATED_ROBOT_HELP = ("emulated backend: the robot file of the robot the emulated cards move "
                       "(default: the bundled robot as built when --robot is the bundled "
                       "drawing, else --robot's own file); its drawing must be --robot's")


def load_robot(path: str | None) -> RobotParams:
    """The bundled robot file, or the one at ``path``."""
    return RobotParams.default() if path is None else RobotParams.from_toml(path)


def emulated_robot(path: str | None, params: RobotParams) -> RobotParams:
    """The robot the emulated cards move, for a bridge that knows ``params``: the file at
    ``path``; by default the bundled robot as built when ``params`` is the bundled drawing (a
    built robot differs from its drawing, as the environments simulate it), else ``params``
    itself. Raises ``ValueError`` naming the first field where its drawing is not
    ``params``'s: the bridge would be rehearsed on another robot."""
    if path is None:
        return RobotParams.default_as_built() if params == RobotParams.default() else params
    built = RobotParams.from_toml(path)
    mine, theirs = built.design(), params.design()
    if mine != theirs:
        for f in dataclasses.fields(RobotParams):
            if f.name != "meta" and getattr(mine, f.name) != getattr(theirs, f.name):
                raise ValueError(f"--emulated-robot {path}: its drawing differs from the "
                                 f"bridge's robot file in {f.name} ({getattr(mine, f.name)!r} "
                                 f"against {getattr(theirs, f.name)!r}); pass the same drawing "
                                 "with --robot")
    return built
