"""``prs3 bench``: every speed figure of the kit, printed and saved as JSON."""

from __future__ import annotations

import argparse

from prs3_cli.common import add_range_option, load_robot


def add_parser(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("bench", help="benchmark the kit; print and save the figures")
    bench.add_argument("--robot", help="robot file (TOML)")
    add_range_option(bench)
    bench.add_argument("--poses", type=int, default=2000)
    bench.add_argument("--repeats", type=int, default=5)
    bench.add_argument("--env-steps", type=int, default=3000,
                       help="environment steps per round and configuration (0: skip the "
                            "environments)")
    bench.add_argument("--threads", type=int, default=None,
                       help="threads of the vector environment and of the rollout bound "
                            "(default: the cores)")
    bench.add_argument("--first-make", action="store_true",
                       help="only the first gym.make of fresh processes, by stage")
    bench.add_argument("--out", default="results/bench.json", help="JSON output file")
    bench.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from experiments.benchmarks import (
        first_make_benchmark,
        format_first_make,
        format_report,
        run_benchmarks,
        save_report,
    )

    if args.first_make:
        first = first_make_benchmark(repeats=args.repeats)
        print(format_first_make(first))
        print(f"saved to {save_report(first, args.out)}")
        return 0
    report = run_benchmarks(load_robot(args.robot, args.allow_out_of_range), n=args.poses,
                            repeats=args.repeats, env_steps=args.env_steps,
                            threads=args.threads)
    print(format_report(report))
    print(f"saved to {save_report(report, args.out)}")
    return 0
