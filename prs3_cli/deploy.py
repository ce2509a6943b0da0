"""``prs3 deploy``: run a policy on the robot's cards, or on their register-level emulator.

With ``--backend devport`` nothing here imports MuJoCo or Gymnasium: the robot's PC needs only
the robot model, the observation pipeline, the policy and the bridge.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import TYPE_CHECKING

from prs3_cli import commission, host_timing
from prs3_cli.common import EMULATED_ROBOT_HELP, add_range_option, emulated_robot, load_robot
from prs3_env.references import Reference
from prs3_env.robot.params import RobotParams

if TYPE_CHECKING:
    from hw_bridge.deploy import DeploySettings
    from hw_bridge.loop import RunSummary

BACKENDS = ("emulated", "devport", "comedi")


def add_parser(sub: argparse._SubParsersAction) -> None:
    dep = sub.add_parser("deploy", help="run a policy on the robot's cards (or their emulator)")
    dep.add_argument("--policy", required=True,
                     help="a baseline name, an agent file, or module:callable")
    dep.add_argument("--gains", default=None, metavar="SET|FILE",
                     help="a baseline policy's gains: a set's name (tuned, hand) or a gain "
                          "file (prs3 tune --out) (default: the tuned set)")
    dep.add_argument("--backend", choices=BACKENDS, default="emulated")
    dep.add_argument("--reference", default="tracking",
                     help="tracking, point_to_point, hold, or a CSV table (t, z, roll, pitch)")
    dep.add_argument("--duration", type=float, default=None, help="seconds (default: the "
                                                                  "reference's)")
    dep.add_argument("--log", help="per-cycle CSV log (with its .npz beside it; refused when "
                                   "another run's log is there, unless --overwrite)")
    dep.add_argument("--overwrite", action="store_true",
                     help="replace the logs of an earlier run at --log")
    dep.add_argument("--plot", action="store_true",
                     help="after the run, draw the cycle log (--log) as a PNG beside it: "
                          "positions against the reference, error and volts")
    dep.add_argument("--journal", help="emulated backend: register-write journal (CSV)")
    dep.add_argument("--emulator-state",
                     help="emulated backend: the cards' and the plant's final state (JSON)")
    dep.add_argument("--robot", help="robot file (TOML)")
    dep.add_argument("--emulated-robot", help=EMULATED_ROBOT_HELP)
    add_range_option(dep)
    dep.add_argument("--max-volts", type=float, default=3.0, help="command clamp [V]")
    dep.add_argument("--start", choices=("rest", "pose"), default="rest",
                     help="rest: the platform rests on its lower stops (homed there) and rises "
                          "to the reference's first pose; pose: it is held at that pose")
    dep.add_argument("--lower-speed", type=float, default=0.010,
                     help="slider speed of the landing that ends every run [m/s]")
    dep.add_argument("--rise-speed", type=float, default=0.010,
                     help="slider speed of the rise off the lower stops [m/s]")
    dep.add_argument("--realtime", action="store_true", help="pace the emulator by the clock")
    dep.add_argument("--dac-delay", type=float, default=None,
                     help="emulated, simulated time: seconds from the encoders' sample to the "
                          "DAC write within each period (default: the environments' "
                          "computation delay, 0.005; paced runs apply the measured one)")
    dep.add_argument("--cpu", type=int, default=None,
                     help="paced runs: the CPU the loop is pinned to (default: the last one)")
    dep.add_argument("--max-late-cycles", type=int, default=3,
                     help="late cycles in a row (each holding the last command) before the run "
                          "is stopped")
    dep.add_argument("--timing-only", action="store_true",
                     help="emulated, paced: count overruns and late cycles instead of stopping "
                          "on them (a timing benchmark; refused on the real cards)")
    dep.add_argument("--in-process", action="store_true",
                     help="call the policy in the loop's own process (no deadline can stop a "
                          "policy that hangs; for trusted policies)")
    dep.add_argument("--watchdog-timeout", type=float, default=None,
                     help="seconds without a heartbeat before the supervisor takes over "
                          "(default 0.05 when paced; none in simulated time, where a dead loop "
                          "is taken over at once and a stopped one after 0.2 s)")
    dep.add_argument("--hang-timeout", type=float, default=2.0,
                     help="simulated time: seconds of wall clock after which a policy that "
                          "has not answered is taken as hung")
    dep.add_argument("--dry-run", action="store_true",
                     help="compute commands, write 0 V (needs --amplifiers-disabled: 0 V lets a "
                          "powered robot fall)")
    dep.add_argument("--amplifiers-disabled", action="store_true",
                     help="confirm that the amplifiers' enable chain is open (for --dry-run)")
    dep.add_argument("--hardware", help="the hardware file `prs3 commission` wrote (required "
                                        "on the real cards unless --force)")
    dep.add_argument("--force", action="store_true",
                     help="run on the real cards without a passed hardware file")
    dep.add_argument("--yes", action="store_true", help="answer the confirmation prompt")
    dep.add_argument("--pci-resource", help="devport: PCI-1720 resource file (sysfs)")
    dep.add_argument("--comedi-device", default="/dev/comedi0",
                     help="comedi: the PCI-1720's comedi device")
    dep.add_argument("--pcl-base", type=lambda x: int(x, 0), default=0x300,
                     help="devport, comedi: PCL-833 base I/O address (switches on the card)")
    dep.add_argument("--isa-access", choices=("auto", "ioperm", "devport"), default="auto",
                     help="devport, comedi: the PCL-833's ports by ioperm or /dev/port (auto: "
                          "ioperm where granted)")
    host_timing.add_arguments(dep)
    commission.add_deploy_arguments(dep)
    dep.set_defaults(func=run)


def reference_of(spec: str, params: RobotParams, duration: float | None = None) -> Reference:
    """A named reference (``tracking``, ``point_to_point``, ``hold``) or a CSV table. The
    periodic ones (``tracking``, ``hold``) last ``duration`` seconds when that is longer than
    their own (e.g. a 10-minute timing run)."""
    import dataclasses

    from prs3_env.references import SampledTable
    from prs3_env.references.presets import fig7_tracking, hold_home, table5_set_points

    if spec == "tracking":
        ref = fig7_tracking(params)
        return dataclasses.replace(ref, duration=max(ref.duration, duration or 0.0))
    if spec == "hold":
        return hold_home(params, duration=max(60.0, duration or 0.0))
    if spec == "point_to_point":
        return table5_set_points(params)
    return SampledTable.from_csv(spec)


def _say(text: str, stream=None) -> None:  # noqa: ANN001
    """Print, unless the terminal is gone (SIGHUP: an SSH session that dropped)."""
    try:
        print(text, file=stream or sys.stdout, flush=True)
    except OSError:
        pass


def _confirm_dry_run(args: argparse.Namespace) -> bool:
    if args.amplifiers_disabled:
        return True
    if args.yes:
        _say("prs3 deploy: --dry-run writes 0 V, which lets a powered robot fall: it needs "
             "--amplifiers-disabled (--yes does not answer this)", sys.stderr)
        return False
    answer = input("Dry run: the DAC gets 0 V throughout, and 0 V lets a powered robot fall. "
                   "Is the amplifiers' enable chain open (amplifiers disabled)? Type "
                   "'disabled' to start: ")
    return answer.strip().lower() == "disabled"


def _confirm(question: str) -> bool:
    return input(f"{question} Type 'yes' to start: ").strip().lower() == "yes"


def settings_of(args: argparse.Namespace, params: RobotParams) -> DeploySettings:
    """The library's settings from the command line (``ValueError`` for a robot file or a
    reference that cannot be read)."""
    from hw_bridge.deploy import DeploySettings

    built = (emulated_robot(args.emulated_robot, params, args.allow_out_of_range)
             if args.backend == "emulated" else None)
    try:
        reference = reference_of(args.reference, params, args.duration)
    except (OSError, KeyError) as exc:
        raise ValueError(f"--reference {args.reference}: {exc}") from exc
    names = {f.name for f in dataclasses.fields(DeploySettings)} - {
        "reference", "params", "emulated_robot", "card_server", "log_fault"}
    return DeploySettings(reference=reference, params=params, emulated_robot=built,
                          **{name: getattr(args, name) for name in names})


def _report(summary: RunSummary, log: str | None) -> None:
    _say(f"{summary.cycles} cycles ({summary.duration_s:.2f} s), {summary.run_cycles} under "
         f"the policy: {summary.ended}")
    if summary.stop_kind:
        _say(f"{summary.stop_kind} stop: {'landed on the lower stops' if summary.landed else ''}"
             f"{'' if summary.landed else 'rest not confirmed by the encoders'}; largest slider "
             f"speed {summary.brake_speed_m_s * 1e3:.1f} mm/s over the brake's two periods, "
             f"{summary.stop_max_speed_m_s * 1e3:.1f} mm/s after it")
    _say(f"RMS slider error {', '.join(f'{1e3 * e:.3f}' for e in summary.rms_error_m)} mm; "
         f"missed deadlines {summary.missed_deadlines}, late policy cycles "
         f"{summary.late_cycles}, skipped periods {summary.skipped_periods}")
    _say("timing [ms]      median      p99      max")
    for label, stats in (("wake-up late", summary.lateness_ms),
                         ("DAC write late", summary.write_lateness_ms),
                         ("computation", summary.compute_ms)):
        _say(f"  {label:14s} " + " ".join(f"{stats.get(k, float('nan')):8.3f}"
                                          for k in ("median", "p99", "max")))
    if summary.ignored_signals:
        _say(f"signals during the landing (it went on): {', '.join(summary.ignored_signals)}")
    if summary.log_lost:
        _say(f"log LOST: {summary.log_lost}", sys.stderr)
    elif log:
        _say(f"log: {log}")


def run(args: argparse.Namespace) -> int:
    from hw_bridge.deploy import FAILED, STOPPED, DeployError, deploy

    if args.plot and not args.log:
        _say("prs3 deploy: --plot draws the run's cycle log: give --log FILE.csv too",
             sys.stderr)
        return 2
    if args.dry_run and not _confirm_dry_run(args):
        _say("prs3 deploy: not started", sys.stderr)
        return 1
    params = load_robot(args.robot, args.allow_out_of_range)
    try:
        settings = settings_of(args, params)
        if args.dry_run:
            settings = dataclasses.replace(settings, amplifiers_disabled=True)
        summary = deploy(settings, say=lambda text: _say(f"prs3 deploy: {text}"),
                         warn=lambda text: _say(f"prs3 deploy: {text}", sys.stderr),
                         confirm=None if args.yes else _confirm)
    except (DeployError, ValueError) as exc:
        _say(f"prs3 deploy: {exc}", sys.stderr)
        return exc.code if isinstance(exc, DeployError) else 2
    except KeyboardInterrupt:
        _say("prs3 deploy: interrupted before the run; nothing moved", sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - one line, the traceback in a file
        import tempfile
        import traceback

        with tempfile.NamedTemporaryFile("w", prefix="prs3-deploy-error-", suffix=".txt",
                                         delete=False) as fh:
            traceback.print_exc(file=fh)
        _say(f"prs3 deploy: {type(exc).__name__}: {exc} (traceback: {fh.name})", sys.stderr)
        return FAILED
    _report(summary, args.log)
    if args.plot and not summary.log_lost:
        from hw_bridge.cycle_log import plot_run

        _say(f"plot: {plot_run(args.log)}")
    if summary.log_lost:
        _say(f"prs3 deploy: the run was stopped because its log was lost: {summary.log_lost}",
             sys.stderr)
    return 0 if summary.ended == "completed" and not summary.log_lost else STOPPED
