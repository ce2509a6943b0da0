"""The ``prs3`` command line: the parser, and one module per command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from prs3_cli import (
    agent,
    bench,
    commission,
    compare,
    deploy,
    identify,
    robot,
    simulate,
    train,
    tune,
)
from prs3_env.robot.params import RobotParamsError

COMMANDS = (robot, simulate, bench, identify, tune, compare, train, commission, deploy, agent)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="prs3", description="Research kit for the 3-PRS parallel manipulator of Valles "
                                 "et al. (2012).")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``prs3`` with ``argv`` (default: the process's arguments); returns the exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(args_list)
    args.argv = args_list[1:]  # the command's own arguments, recorded by identify and train
    np.set_printoptions(suppress=True)
    try:
        return int(args.func(args))
    except RobotParamsError as exc:
        print(f"prs3: invalid robot file: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
