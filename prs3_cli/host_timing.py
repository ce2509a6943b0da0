"""``prs3 deploy --realtime``'s timing check before the platform moves (every paced run but a
dry run, which moves nothing and puts no deadline on the policy).

For ``--realtime-check`` seconds (default 3; 0 skips it) the host paces the loop's periods in
a thread scheduled as the loop will be (SCHED_FIFO, pinned to the loop's CPU), before any
card is opened, running the computation of a cycle (the observation, the policy's action, the
observer, the model's gravity and volts: :func:`hw_bridge.realtime.cycle_work`) between each
wake-up and the moment that stands for the DAC write
(:func:`hw_bridge.realtime.check_host_timing`). The figures are printed; the run is refused
when more than ``--realtime-max-missed`` of the deadlines were missed, or more periods in a
row than ``--max-late-cycles`` (which would stop the run anyway).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from prs3_env.robot.params import RobotParams


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The check's options of ``prs3 deploy``."""
    parser.add_argument("--realtime-check", type=float, default=3.0, metavar="SECONDS",
                        help="paced runs but dry runs: seconds of paced periods, before the "
                             "cards are opened, that measure the host's missed deadlines and "
                             "latency; the run is refused when the deadline cannot be held "
                             "(0: skip)")
    parser.add_argument("--realtime-max-missed", type=float, default=0.02, metavar="SHARE",
                        help="share of missed deadlines (writes more than half a period "
                             "late) over which the timing check refuses the run")


def check(args: argparse.Namespace, params: RobotParams, cpu: int,
          say: Callable[[str], None] = print) -> str:
    """Run the check for a paced deploy; print its figures; return why the run may not
    start ("" when it may, or when ``--realtime-check 0`` skips it)."""
    from hw_bridge.realtime import MonotonicClock, check_in_realtime_thread, cycle_work

    seconds, share = args.realtime_check, args.realtime_max_missed
    if not (np.isfinite(seconds) and seconds >= 0.0):
        return f"--realtime-check must be a number of seconds >= 0, got {seconds}"
    if not 0.0 <= share <= 1.0:
        return f"--realtime-max-missed must be a share in [0, 1], got {share}"
    periods = round(seconds / params.control_period)
    if periods == 0:
        return ""
    from agents.resolve import make_policy

    # the policy's own computation counts too: a copy of it, never the run's
    work = cycle_work(params, make_policy(args.policy, params))
    result, missing = check_in_realtime_thread(MonotonicClock(), params.control_period,
                                               periods, work, cpu=cpu)
    say(f"prs3 deploy: host timing on CPU {cpu}" + (f" (without {', '.join(missing)})"
                                                  if missing else "")
        + f": {result.describe()}")
    problem = result.problem(share, args.max_late_cycles)
    if not problem:
        return ""
    return (f"this host cannot hold the {1e3 * params.control_period:g} ms deadline now: "
            f"{problem}. Stop what else runs on it (or give the loop a CPU of its own, "
            "--cpu), use a PREEMPT_RT kernel, or set --realtime-max-missed if you accept it "
            "(docs/hardware.md)")
