"""``prs3 deploy --realtime``'s timing check before the platform moves (every paced run but a
dry run, which moves nothing and puts no deadline on the policy).

For ``--realtime-check`` seconds (default 3; 0 skips it) the host paces the loop's periods in
a thread scheduled as the loop will be (SCHED_FIFO, pinned to the loop's CPU), before any
card is opened, running the computation of a cycle (the observation, the policy's action, the
observer, the model's gravity and volts: :func:`hw_bridge.realtime.cycle_work`) between each
wake-up and the moment that stands for the DAC write
(:func:`hw_bridge.realtime.check_host_timing`). The figures are printed; the run is refused
when more than ``--realtime-max-missed`` of the deadlines were missed, more periods in a row
than ``--max-late-cycles`` (which would stop the run anyway), or the computation's p99 took
longer than ``--realtime-max-latency`` (:data:`MAX_LATENCY`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from prs3_env.robot.params import RobotParams

#: the default of ``--realtime-max-latency`` [s]: of the half period within which a DAC write
#: counts as on time (5 ms), what the cycle's computation may take, leaving 2 ms for what the
#: check does not time (card I/O: tens of microseconds on the ports, 1.5 ms median on the
#: emulator's card server; the policy worker's round trip; the log)
MAX_LATENCY = 0.003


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
    parser.add_argument("--realtime-max-latency", type=float, default=MAX_LATENCY,
                        metavar="SECONDS",
                        help="the longest the cycle's computation may take in the timing check "
                             f"(its p99; default {MAX_LATENCY} s: 2 ms of the 5 ms half period "
                             "left for the card I/O, the policy worker's round trip and the log)")


def check(args: argparse.Namespace, params: RobotParams, cpu: int,
          say: Callable[[str], None] = print) -> str:
    """Run the check for a paced deploy; print its figures; return why the run may not
    start ("" when it may, or when ``--realtime-check 0`` skips it)."""
    from hw_bridge.realtime import MonotonicClock, check_in_realtime_thread, cycle_work

    seconds, share = args.realtime_check, args.realtime_max_missed
    latency = args.realtime_max_latency
    if not (np.isfinite(seconds) and seconds >= 0.0):
        return f"--realtime-check must be a number of seconds >= 0, got {seconds}"
    if not 0.0 <= share <= 1.0:
        return f"--realtime-max-missed must be a share in [0, 1], got {share}"
    if not latency > 0.0:
        return f"--realtime-max-latency must be a positive number of seconds, got {latency}"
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
    problem = result.problem(share, args.max_late_cycles, latency)
    if not problem:
        return ""
    return (f"this host cannot hold the {1e3 * params.control_period:g} ms deadline now: "
            f"{problem}. Stop what else runs on it (or give the loop a CPU of its own, "
            "--cpu), use a PREEMPT_RT kernel, or set --realtime-max-missed and "
            "--realtime-max-latency if you accept it "
            "(docs/hardware.md)")
