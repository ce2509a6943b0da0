"""``prs3 simulate``: a short simulation of the robot that prints what it did."""

from __future__ import annotations

import argparse
import sys

from prs3_cli.common import add_range_option, load_robot


def add_parser(sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser("simulate", help="a short simulation that prints what it did")
    sim.add_argument("--robot", help="robot file (TOML) to simulate; default: the bundled robot "
                                     "as built")
    add_range_option(sim)
    sim.add_argument("--seconds", type=float, default=3.0, help="simulated time [s]")
    sim.add_argument("--plot", metavar="PNG", default=None,
                     help="draw the run: slider positions against the reference, and volts")
    sim.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments.demo import run_demo

    robot = None if args.robot is None else load_robot(args.robot, args.allow_out_of_range)
    result = run_demo(robot, seconds=args.seconds, plot=args.plot)
    if args.plot:
        print(f"plot: {args.plot}")
    if result.failure:
        print(f"prs3 simulate: the simulation ended early at t = {result.simulated_time:.2f} s "
              f"of {args.seconds:g} s: {result.failure}", file=sys.stderr)
        return 1
    return 0
