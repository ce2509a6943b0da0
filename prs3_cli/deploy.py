"""``prs3 deploy``: run a policy on the robot's cards, or on their register-level emulator.

With ``--backend devport`` nothing here imports MuJoCo or Gymnasium: the robot's PC needs only
the robot model, the observation pipeline, the policy and the bridge.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys

from prs3_cli import commission, host_timing
from prs3_cli.common import EMULATED_ROBOT_HELP, emulated_robot, load_robot
from prs3_env.references import Reference
from prs3_env.robot.params import RobotParams

BACKENDS = ("emulated", "devport", "comedi")


def add_parser(sub: argparse._SubParsersAction) -> None:
    dep = sub.add_parser("deploy", help="run a policy on the robot's cards (or their emulator)")
    dep.add_argument("--policy", required=True,
                     help="a baseline name, an agent file, or module:callable")
    dep.add_argument("--backend", choices=BACKENDS, default="emulated")
    dep.add_argument("--reference", default="tracking",
                     help="tracking, point_to_point, hold, or a CSV table (t, z, roll, pitch)")
    dep.add_argument("--duration", type=float, default=None, help="seconds (default: the "
                                                                  "reference's)")
    dep.add_argument("--log", help="per-cycle CSV log")
    dep.add_argument("--journal", help="emulated backend: register-write journal (CSV)")
    dep.add_argument("--emulator-state",
                     help="emulated backend: the cards' and the plant's final state (JSON)")
    dep.add_argument("--robot", help="robot file (TOML)")
    dep.add_argument("--emulated-robot", help=EMULATED_ROBOT_HELP)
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
                          "(default 0.05 when paced, 5 in simulated time)")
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


def _hardware_problem(args: argparse.Namespace, params: RobotParams) -> str:
    """Why the run may not start for want of a commissioned hardware file ("" if it may)."""
    from hw_bridge.commission import resource_problem
    from hw_bridge.hardware_file import HardwareFileError, load_checked

    real = args.backend != "emulated"
    if args.backend == "devport" and args.pci_resource and not args.dry_run and not args.force:
        problem = resource_problem(args.pci_resource)
        if problem:
            return problem + " (--force runs anyway)"
    if args.hardware:
        try:
            load_checked(args.hardware, params, args.pcl_base,
                         args.pci_resource if real else None, args.robot_id, require_id=real)
        except HardwareFileError as exc:
            return f"--hardware {args.hardware}: {exc}" + (" (--force runs anyway)" if real
                                                           else "")
        return ""
    if real and not args.dry_run and not args.force:
        return ("the real cards need the hardware file of `prs3 commission` (--hardware FILE): "
                "wiring, encoder signs and the cards' addresses checked before the first run "
                "(--force runs without it)")
    return ""


def run(args: argparse.Namespace) -> int:
    from agents.resolve import make_policy
    from hw_bridge.access import CardAccess
    from hw_bridge.loop import Backend
    from hw_bridge.loop import run as run_loop
    from hw_bridge.motion import MotionConfig
    from hw_bridge.policy_worker import PolicyRunner, ProcessRunner, WorkerError
    from hw_bridge.realtime import default_loop_cpu, realtime_setup
    from hw_bridge.safety import SafetyConfig
    from hw_bridge.supervisor import Supervisor
    from prs3_env.policy import Policy, PolicyError

    params = load_robot(args.robot)
    if args.dac_delay is not None and not 0.0 <= args.dac_delay < params.control_period:
        print(f"prs3 deploy: --dac-delay must lie in [0, {params.control_period}) s (a DAC "
              f"write within the period of its sample), got {args.dac_delay}", file=sys.stderr)
        return 2
    reference = reference_of(args.reference, params, args.duration)
    if args.dry_run and not _confirm_dry_run(args):
        _say("prs3 deploy: not started", sys.stderr)
        return 1
    if args.timing_only and args.backend != "emulated":
        _say("prs3 deploy: --timing-only is for the emulator: on the real cards overruns and "
             "late cycles always stop the run", sys.stderr)
        return 2
    problem = _hardware_problem(args, params)
    if problem and not (args.force and args.backend != "emulated"):
        _say(f"prs3 deploy: {problem}", sys.stderr)
        return 2
    # the sensing stop plans on each slider's friction as commissioned, when checked
    friction_scale, friction_tolerance = commission.planned_friction(args, params, problem, _say)
    try:
        safety = SafetyConfig(max_volts=args.max_volts)
        motion = MotionConfig(lower_speed=args.lower_speed, rise_speed=args.rise_speed,
                              friction_scale=friction_scale,
                              friction_tolerance=friction_tolerance)
    except ValueError as exc:
        _say(f"prs3 deploy: {exc}", sys.stderr)
        return 2
    cards = server = None
    backend: Backend
    cpu = default_loop_cpu() if args.cpu is None else args.cpu
    # paced: the loop (and its policy) on its CPU, the supervisor and the emulated cards on
    # another where there is one
    others = sorted(set(os.sched_getaffinity(0)) - {cpu})
    side_cpu = others[0] if others else cpu
    if (args.realtime or args.backend != "emulated") and not args.dry_run and (
            refused := host_timing.check(args, params, cpu, _say)):
        _say(f"prs3 deploy: not started: {refused}", sys.stderr)
        return 2
    if args.backend == "emulated":
        from hw_bridge.backends import EmulatedBackend
        from hw_bridge.card_server import EmulatorSpec, RemoteCards, start_card_server
        from hw_bridge.motion import rest_pose

        # the robot rests on its lower stops, or is held at the reference's start; its cards
        # are served by a process of their own, as real cards outlive the loop
        pose = rest_pose(params) if args.start == "rest" else reference.initial_pose()
        z, roll, pitch = (float(x) for x in pose)
        options: dict[str, object] = {"amplifiers_enabled": not args.dry_run}
        if args.dac_delay is not None:
            options["dac_delay"] = args.dac_delay
        try:
            built = emulated_robot(args.emulated_robot, params)
        except ValueError as exc:
            _say(f"prs3 deploy: {exc}", sys.stderr)
            return 2
        spec = EmulatorSpec(built.to_toml_string(), (z, roll, pitch), options)
        server, address = start_card_server(spec, args.journal, args.emulator_state,
                                            realtime=(70, side_cpu) if args.realtime else None)
        cards = RemoteCards(address)
        access = CardAccess(args.realtime, server=address)
        backend = EmulatedBackend(params, cards, realtime=args.realtime)
    else:
        from hw_bridge.cards import check_isa_base
        from hw_bridge.comedi import ComediError
        from hw_bridge.ports import PortOpenError

        if args.backend == "devport" and not args.pci_resource:
            _say("prs3 deploy: --backend devport needs --pci-resource (the PCI-1720's BAR2 "
                 "resource file in /sys/bus/pci/devices/...)", sys.stderr)
            return 2
        try:
            check_isa_base(args.pcl_base)
        except ValueError as exc:
            _say(f"prs3 deploy: --pcl-base: {exc}", sys.stderr)
            return 2
        access = CardAccess(True, pci_resource=args.pci_resource if args.backend == "devport"
                            else None,
                            comedi_device=args.comedi_device if args.backend == "comedi"
                            else None, pcl_base=args.pcl_base, isa_access=args.isa_access)
        if not args.yes and not args.dry_run:
            answer = input(f"The robot will rise off its lower stops, run for "
                           f"{args.duration or reference.duration} s under {args.policy} "
                           f"(commands clamped at {args.max_volts} V) and land. Is the "
                           "emergency stop in reach? Type 'yes' to start: ")
            if answer.strip().lower() != "yes":
                _say("prs3 deploy: not started", sys.stderr)
                return 1
        try:
            backend = access.open(params)
        except (PortOpenError, ComediError) as exc:
            _say(f"prs3 deploy: {exc}", sys.stderr)
            return 2
    paced = backend.paced
    policy: Policy | PolicyRunner
    try:
        if args.in_process:
            policy = make_policy(args.policy, params)
        else:
            make_policy(args.policy, params)  # a bad spec fails here, with its message
            policy = ProcessRunner(functools.partial(make_policy, args.policy, params), params,
                                   backend.clock, hang_timeout=args.hang_timeout,
                                   realtime=(79, cpu) if paced else None)
    except (PolicyError, WorkerError) as exc:
        _say(f"prs3 deploy: {exc}", sys.stderr)
        return 2
    watchdog = None
    if not args.dry_run:
        watchdog = Supervisor(params, access, motion, safety, args.log,
                              timeout=args.watchdog_timeout, cpu=side_cpu if paced else None)
    if paced:
        for item in realtime_setup(cpu=cpu):
            _say(f"prs3 deploy: running without {item}", sys.stderr)
    try:
        summary = run_loop(policy, backend, reference, duration=args.duration, safety=safety,
                           motion=motion, log_path=args.log, dry_run=args.dry_run,
                           start=args.start, watchdog=watchdog,
                           max_late_cycles=args.max_late_cycles,
                           timing_stops=not args.timing_only)
    finally:
        if watchdog is not None:
            watchdog.close()
        if cards is not None and server is not None:
            cards.shutdown()   # the server writes the journal and the final state
            server.join(60.0)
    _say(f"{summary.cycles} cycles ({summary.duration_s:.2f} s), {summary.run_cycles} under "
         f"the policy: {summary.ended}")
    if summary.stop_kind:
        _say(f"{summary.stop_kind} stop: {'landed on the lower stops' if summary.landed else ''}"
             f"{'' if summary.landed else 'rest not confirmed by the encoders'}; largest slider "
             f"speed {summary.brake_speed_m_s * 1e3:.1f} mm/s over the brake's two periods, "
             f"{summary.stop_max_speed_m_s * 1e3:.1f} mm/s after it")
    _say(f"RMS slider error {', '.join(f'{1e3 * e:.3f}' for e in summary.rms_error_m)} mm; "
         f"lateness {summary.lateness_ms} ms; DAC write {summary.write_lateness_ms} ms; "
         f"compute {summary.compute_ms} ms; missed deadlines {summary.missed_deadlines}, "
         f"late policy cycles {summary.late_cycles}, skipped periods {summary.skipped_periods}")
    if summary.ignored_signals:
        _say(f"signals during the landing (it went on): {', '.join(summary.ignored_signals)}")
    if args.log:
        _say(f"log: {args.log}")
    return 0 if summary.ended == "completed" else 3
