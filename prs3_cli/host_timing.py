"""``prs3 deploy --realtime``'s timing-check options; the check itself is
:func:`hw_bridge.deploy.check_host_timing`, run before any card is opened (every paced run but a
dry run, which moves nothing and puts no deadline on the policy)."""

from __future__ import annotations

import argparse

from hw_bridge.realtime import MAX_LATENCY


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
