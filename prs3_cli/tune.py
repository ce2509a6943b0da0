"""``prs3 tune``: every law's gains by one procedure on the protocol's training set."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from prs3_cli.common import unknown_names

#: Where ``prs3 tune`` writes by default: beside the other results, not into the package.
DEFAULT_OUT = "results/tune/gains.toml"


def add_parser(sub: argparse._SubParsersAction) -> None:
    tune = sub.add_parser("tune", help="tune every controller's gains by one procedure on the "
                                       "robustness protocol's training plants and references")
    tune.add_argument("--out", default=DEFAULT_OUT,
                      help="gain file to write (default: %(default)s; the kit's own gain set "
                           "is baselines/gains.toml, which needs all nine controllers); "
                           "use it with --gains FILE on compare and deploy")
    tune.add_argument("--controllers", nargs="*", help="a subset of the controllers")
    tune.add_argument("--conditions", type=int, default=6, help="training plants drawn")
    tune.add_argument("--references", type=int, default=2,
                      help="training references per task family")
    tune.add_argument("--duration", type=float, default=6.0,
                      help="length of each training episode [s]")
    tune.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    tune.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import baselines
    from experiments.tuning import TuneSettings, tune, write_gains

    laws = args.controllers or list(baselines.NAMES)
    unknown = unknown_names("controllers", laws, list(baselines.NAMES))
    if unknown:
        print(f"prs3 tune: {unknown}", file=sys.stderr)
        return 2
    out = Path(args.out)
    package = Path(baselines.__file__).with_name("gains.toml")
    if out.resolve() == package.resolve() and set(laws) != set(baselines.NAMES):
        print(f"prs3 tune: the package's gain file holds all nine controllers; tune them all "
              f"or pass another --out than {package}", file=sys.stderr)
        return 2
    settings = TuneSettings(conditions=args.conditions, references=args.references,
                            duration=args.duration)
    start = time.perf_counter()
    tunings = tune(laws, settings, workers=args.workers, progress=True)
    command = "prs3 tune" + (" " + " ".join(args.argv) if args.argv else "")
    write_gains(tunings, settings, command, out)
    for law, tun in tunings.items():
        omega, zeta = tun.best()
        print(f"{law:28s} omega {omega:6.2f} rad/s  zeta {zeta:.2f}  objective "
              f"{tun.objectives[(omega, zeta)]:.3f}")
    print(f"wrote {out} in {time.perf_counter() - start:.0f} s")
    return 0
