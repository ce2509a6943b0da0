"""``prs3 commission``: probe the cards, jog each axis at most 1 V, write the hardware file that
``prs3 deploy`` needs (``hw_bridge.commission``).

On the emulator, wiring faults can be staged (an inverted encoder, swapped DAC channels, a
drive wired the wrong way round, the PCL-833's switches at another base) to see each reported.
"""

from __future__ import annotations

import argparse
import sys
import tempfile

from prs3_cli.common import EMULATED_ROBOT_HELP, add_range_option, emulated_robot, load_robot

BACKENDS = ("emulated", "devport", "comedi")


#: the robot ID a commissioning on the emulator records unless --robot-id gives one
EMULATED_ROBOT_ID = "emulator"


def _int(text: str) -> int:
    return int(text, 0)


def add_deploy_arguments(parser: argparse.ArgumentParser) -> None:
    """``prs3 deploy``'s option naming the robot its hardware file must be of."""
    parser.add_argument("--robot-id", default=None,
                        help="the serial or ID of the robot in front of you (its label): the "
                             "hardware file must have been commissioned on it (default: the "
                             "robot file's robot_id; required on the real cards when that is "
                             "empty)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    com = sub.add_parser("commission", help="check the cards and the drives' wiring, measure "
                                            "each axis, write the hardware file")
    com.add_argument("--out", required=True, help="the hardware file to write (TOML)")
    com.add_argument("--backend", choices=BACKENDS, default="emulated")
    com.add_argument("--robot-id", default=None,
                     help="the serial or ID of the robot (its label), written into the "
                          "hardware file: deploy refuses the file on another robot (required "
                          f"on the real cards; emulated: {EMULATED_ROBOT_ID!r})")
    com.add_argument("--robot", help="robot file (TOML)")
    com.add_argument("--emulated-robot", help=EMULATED_ROBOT_HELP)
    add_range_option(com)
    com.add_argument("--pcl-base", type=_int, default=0x300,
                     help="PCL-833 base I/O address (its switches), ISA range 0x100-0x3F0")
    com.add_argument("--pci-resource", help="devport: the PCI-1720's BAR 2 resource file "
                                            "(default: the one sysfs lists for 13fe:1720)")
    com.add_argument("--comedi-device", default="/dev/comedi0",
                     help="comedi: the PCI-1720's comedi device")
    com.add_argument("--isa-access", choices=("auto", "ioperm", "devport"), default="auto",
                     help="the PCL-833's ports by ioperm or /dev/port (auto: ioperm where "
                          "granted)")
    com.add_argument("--sysfs", default="/sys/bus/pci/devices",
                     help="devport: where to look for PCI devices")
    com.add_argument("--max-volts", type=float, default=1.0, help="jog clamp [V] (at most 1)")
    com.add_argument("--no-ruler", action="store_true",
                     help="devport: do not ask for dial-gauge readings (counts per mm unchecked)")
    com.add_argument("--yes", action="store_true", help="answer the confirmation prompt")
    fault = com.add_argument_group("emulated wiring faults (rehearsals)")
    fault.add_argument("--card-at", type=_int, default=0x300,
                       help="where the emulated PCL-833's switches put it")
    fault.add_argument("--invert-encoder", type=int, action="append", default=[],
                       metavar="CHANNEL", help="an encoder counting the wrong way")
    fault.add_argument("--invert-drive", type=int, action="append", default=[],
                       metavar="CHANNEL", help="a drive wired the wrong way round")
    fault.add_argument("--swap-dac", type=int, nargs=2, metavar=("A", "B"),
                       help="DAC channels A and B cabled to each other's amplifier")
    fault.add_argument("--encoder-scale", type=float, default=1.0,
                       help="the emulated encoders' counts per metre times this")
    fault.add_argument("--dac-delay", type=float, default=None,
                       help="seconds from the encoders' sample to the emulated DAC's write "
                            "within each period (default: the environments' 0.005)")
    com.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from hw_bridge.backends import CardBackend, EmulatedBackend
    from hw_bridge.commission import (
        CommissionError,
        JogSettings,
        NoRuler,
        OperatorRuler,
        PlantRuler,
        Ruler,
        probe_pci1720,
        run_commissioning,
        write_emulated_sysfs,
    )
    from hw_bridge.motion import rest_pose
    from hw_bridge.ports import PortOpenError

    params = load_robot(args.robot, args.allow_out_of_range)
    if args.dac_delay is not None and not 0.0 <= args.dac_delay < params.control_period:
        print(f"prs3 commission: --dac-delay must lie in [0, {params.control_period}) s (a DAC "
              f"write within the period of its sample), got {args.dac_delay}", file=sys.stderr)
        return 2
    if not 0.0 < args.max_volts <= 1.0:
        print("prs3 commission: --max-volts must lie in (0, 1] V", file=sys.stderr)
        return 2
    robot_id = args.robot_id or params.robot_id or (
        EMULATED_ROBOT_ID if args.backend == "emulated" else "")
    if not robot_id.strip():
        print("prs3 commission: name the robot the hardware file is for: --robot-id ID (the "
              "serial or ID on its label), or robot_id in the robot file", file=sys.stderr)
        return 2
    settings = JogSettings(max_volts=args.max_volts)
    sysfs = args.sysfs
    backend: CardBackend
    ruler: Ruler
    if args.backend == "emulated":
        from hw_bridge.emulator import CardEmulator
        from prs3_env.sim.plant import Plant

        try:
            built = emulated_robot(args.emulated_robot, params, args.allow_out_of_range)
        except ValueError as exc:
            print(f"prs3 commission: {exc}", file=sys.stderr)
            return 2
        plant = Plant(built)
        plant.reset(rest_pose(params))   # at power-on the platform rests on its lower stops
        dac_map = [0, 1, 2]
        if args.swap_dac:
            a, b = args.swap_dac
            dac_map[a], dac_map[b] = dac_map[b], dac_map[a]
        emulator = CardEmulator(
            plant, pcl_base=args.card_at,
            encoder_sign=[-1 if c in args.invert_encoder else 1 for c in range(3)],
            motor_sign=[-1 if c in args.invert_drive else 1 for c in range(3)],
            dac_map=dac_map, encoder_scale=args.encoder_scale,
            **({} if args.dac_delay is None else {"dac_delay": args.dac_delay}))
        backend = EmulatedBackend(params, emulator, pcl_base=args.pcl_base)
        sysfs = write_emulated_sysfs(tempfile.mkdtemp(prefix="prs3-sysfs-"), emulator.pci_base)
        ruler = PlantRuler(plant)
    try:
        pci, pci_problem = probe_pci1720(sysfs), ""
    except CommissionError as exc:
        pci, pci_problem = None, str(exc)
    if args.backend != "emulated":
        from hw_bridge.access import CardAccess
        from hw_bridge.comedi import ComediError
        from hw_bridge.ownership import CardLock, CardsBusy, card_names

        resource = args.pci_resource or (pci.resource if pci is not None else None)
        if resource is None and args.backend == "devport":
            print(f"prs3 commission: {pci_problem}", file=sys.stderr)
            return 4
        if not args.yes:
            answer = input("The platform must rest on its lower stops, the emergency stop in "
                           f"reach: each axis will be jogged with at most {args.max_volts} V. "
                           "Type 'yes' to start: ")
            if answer.strip().lower() != "yes":
                print("prs3 commission: not started", file=sys.stderr)
                return 1
        pci_file = resource if args.backend == "devport" else None
        comedi = args.comedi_device if args.backend == "comedi" else None
        try:
            # one owner per card set: refused while a run (or another commissioning) holds them
            owner = CardLock(card_names(pci_resource=pci_file, comedi_device=comedi,
                                        pcl_base=args.pcl_base), role="prs3 commission")
        except (CardsBusy, OSError) as exc:
            print(f"prs3 commission: {exc}", file=sys.stderr)
            return 2
        access = CardAccess(True, pci_resource=pci_file, comedi_device=comedi,
                            pcl_base=args.pcl_base, isa_access=args.isa_access, owner=owner)
        try:
            backend = access.open(params)
        except (PortOpenError, ComediError, ValueError) as exc:
            print(f"prs3 commission: {exc}", file=sys.stderr)
            return 2
        ruler = NoRuler() if args.no_ruler else OperatorRuler()
    report = run_commissioning(backend, params, ruler, pci, pci_problem, settings,
                               args.backend, log=lambda text: print(f"  {text}"),
                               robot_id=robot_id)
    report.save(args.out)
    if pci is not None:
        print(f"PCI-1720 at {pci.bdf}, I/O BAR 0x{pci.bar2[0]:X}-0x{pci.bar2[1]:X}; range "
              f"reads back 0x{report.pci_range_readback:02X}, board ID {report.pci_board_id}")
    for axis in report.axes:
        print(f"axis {axis.dac_channel}: encoder channel {axis.encoder_channel}, sign "
              f"{axis.encoder_sign:+d}, breakaway {axis.breakaway_volts:+.3f} V, gravity "
              f"{axis.gravity_volts:+.4f} V (model {axis.model_gravity_volts:+.4f} V), friction "
              f"{axis.friction_volts:.4f} V at {axis.jog_speed * 1e3:.0f} mm/s, "
              f"{axis.counts_per_mm:.1f} counts/mm (robot file {axis.expected_counts_per_mm:.1f})"
              f": {'ok' if axis.passed else 'FAILED'}")
    for problem in report.problems:
        print(f"problem: {problem}")
    print(f"hardware file of robot {robot_id!r}: {args.out} "
          f"({'passed' if report.passed else 'FAILED'})")
    return 0 if report.passed else 4
