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


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``--help`` names each option's default, ``(default: X)``, unless its help already
    says it or it has none worth naming (None, False: an absent flag, or a required option)."""

    @staticmethod
    def names_default(action: argparse.Action) -> bool:
        """Whether ``--help`` names this option's default."""
        default = action.default
        return (bool(action.option_strings) and not action.required
                and not (default is None or default is False or default == argparse.SUPPRESS)
                and "default" not in (action.help or ""))

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = (action.help or "").strip()
        if self.names_default(action):
            default = action.default
            shown = " ".join(map(str, default)) if isinstance(default, list | tuple) \
                else default
            text = f"{text} (default: {shown})".strip()
        return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="prs3", description="Research kit for the 3-PRS parallel manipulator of Valles "
                                 "et al. (2012).")
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    for command_parser in sub.choices.values():
        command_parser.formatter_class = DefaultsHelpFormatter
        for action in command_parser._actions:  # an option without help still shows its default
            if action.help is None and DefaultsHelpFormatter.names_default(action):
                action.help = "(default: %(default)s)"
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
