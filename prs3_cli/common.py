"""What the commands share: loading a robot file, and the robot the emulated cards move."""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import sys
import warnings

from prs3_env.robot.params import RobotParams, RobotRangeWarning

#: help text of ``--emulated-robot`` (``prs3 deploy`` and ``prs3 commission``)
EMULATED_ROBOT_HELP = ("emulated backend: the robot file of the robot the emulated cards move "
                       "(default: the bundled robot as built when --robot is the bundled "
                       "drawing, else --robot's own file); its drawing must be --robot's")


def unknown_names(what: str, given: list[str], valid: list[str]) -> str | None:
    """One line naming the ``given`` names not in ``valid``, each with its closest valid name
    where one is close, and the valid ones; None when all are valid."""
    bad = [n for n in given if n not in valid]
    if not bad:
        return None
    named = []
    for name in bad:
        close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
        named.append(f"{name!r} (did you mean {close[0]!r}?)" if close else repr(name))
    return f"unknown {what} {', '.join(named)}; choose from {', '.join(valid)}"


def add_range_option(parser: argparse.ArgumentParser) -> None:
    """``--allow-out-of-range``, for a command that reads robot files."""
    parser.add_argument("--allow-out-of-range", action="store_true",
                        help="load robot files whose values lie outside the ranges they "
                             "declare, with a warning naming each (default: refuse them)")


def _read(path: str, allow_out_of_range: bool) -> RobotParams:
    """The robot file at ``path``; each value out of its range, when allowed, a warning line."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RobotRangeWarning)
        params = RobotParams.from_toml(path, allow_out_of_range=allow_out_of_range)
    for w in caught:
        print(f"prs3: warning: robot file {path}: {w.message}", file=sys.stderr)
    return params


def load_robot(path: str | None, allow_out_of_range: bool = False) -> RobotParams:
    """The bundled robot file, or the one at ``path`` (out-of-range values refused unless
    ``allow_out_of_range``)."""
    return RobotParams.default() if path is None else _read(path, allow_out_of_range)


def emulated_robot(path: str | None, params: RobotParams,
                   allow_out_of_range: bool = False) -> RobotParams:
    """The robot the emulated cards move, for a bridge that knows ``params``: the file at
    ``path``; by default the bundled robot as built when ``params`` is the bundled drawing (a
    built robot differs from its drawing, as the environments simulate it), else ``params``
    itself. Raises ``ValueError`` naming the first field where its drawing is not
    ``params``'s: the bridge would be rehearsed on another robot."""
    if path is None:
        return RobotParams.default_as_built() if params == RobotParams.default() else params
    built = _read(path, allow_out_of_range)
    mine, theirs = built.design(), params.design()
    if mine != theirs:
        for f in dataclasses.fields(RobotParams):
            if f.name != "meta" and getattr(mine, f.name) != getattr(theirs, f.name):
                raise ValueError(f"--emulated-robot {path}: its drawing differs from the "
                                 f"bridge's robot file in {f.name} ({getattr(mine, f.name)!r} "
                                 f"against {getattr(theirs, f.name)!r}); pass the same drawing "
                                 "with --robot")
    return built
