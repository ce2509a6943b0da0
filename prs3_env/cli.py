"""The ``prs3`` command: ``prs3 robot``, ``prs3 simulate``, ``prs3 bench``.

Later parts of the kit add ``compare``, ``identify``, ``train`` and ``deploy``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from prs3_env.params import RobotParams, RobotParamsError, physical_fields


def _load_robot(path: str | None) -> RobotParams:
    return RobotParams.default() if path is None else RobotParams.from_toml(path)


def _fmt_value(value) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:.6g}" for v in value) + "]"
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


def cmd_robot(args: argparse.Namespace) -> int:
    from prs3_env import kinematics
    from prs3_env.model_builder import build_mjcf

    p = _load_robot(args.robot)
    if args.picture:
        from prs3_env.rendering import render_png

        render_png(p, args.picture)
        print(f"wrote a picture of {p.name!r} to {args.picture}")
        return 0
    if args.mjcf:
        with open(args.mjcf, "w") as fh:
            fh.write(build_mjcf(p))
        print(f"wrote the MJCF of {p.name!r} to {args.mjcf}")
        return 0
    print(f"robot: {p.name}")
    section = None
    for f in physical_fields():
        if f.metadata["section"] != section:
            section = f.metadata["section"]
            print(f"[{section}]")
        meta = p.meta.get(f.name)
        source = meta.source if meta else "?"
        print(f"  {f.name:30s} {_fmt_value(getattr(p, f.name)):>24s} {f.metadata['unit']:10s}"
              f" {source}")
    print("derived:")
    for name, value, unit in (
            ("slider_max", p.slider_max, "m"),
            ("reflected_inertia (J (2pi/lead)^2)", p.reflected_inertia, "kg"),
            ("force_per_current (kt 2pi/lead eta)", p.force_per_current, "N/A"),
            ("force_per_volt", p.force_per_volt, "N/V"),
            ("peak_force", p.peak_force, "N"),
            ("encoder_resolution", p.encoder_resolution * 1e6, "um/count"),
            ("dac_lsb", p.dac_lsb * 1e3, "mV"),
            ("max slider speed at motor_max_speed", p.motor_max_speed / p.screw_ratio, "m/s")):
        print(f"  {name:38s} {value:12.6g} {unit}")
    home = p.home_pose
    status = kinematics.workspace_check(p, home)
    print("home pose:")
    print(f"  heave {home[0] * 1e3:.2f} mm, roll 0, pitch 0; sliders at "
          f"{p.home_slider_position * 1e3:.1f} mm; rod elevation "
          f"{math.degrees(p.home_rod_elevation):.2f} deg (paper: about 72 deg = 2 pi / 5); "
          f"conditioning {status.conditioning:.3f}")
    ext = kinematics.workspace_extent(p)
    print("workspace (each coordinate alone from home, to the first limit reached):")
    print(f"  heave [{ext.heave[0] * 1e3:.1f}, {ext.heave[1] * 1e3:.1f}] mm")
    print(f"  roll  [{math.degrees(ext.roll[0]):.2f}, {math.degrees(ext.roll[1]):.2f}] deg")
    print(f"  pitch [{math.degrees(ext.pitch[0]):.2f}, {math.degrees(ext.pitch[1]):.2f}] deg")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from prs3_env.simulate import run_demo

    run_demo(_load_robot(args.robot), seconds=args.seconds)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from prs3_env.bench import format_report, run_benchmarks, save_report

    report = run_benchmarks(_load_robot(args.robot), n=args.poses, repeats=args.repeats,
                            env_steps=args.env_steps)
    print(format_report(report))
    print(f"saved to {save_report(report, args.out)}")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    from prs3_env.identification import IdentificationError, run_identification
    from prs3_env.run_log import RunLog, RunLogError

    params = _load_robot(args.robot)
    try:
        log = None if args.log is None else RunLog.load(args.log, params.control_period)
        val = None if args.validation_log is None else RunLog.load(args.validation_log,
                                                                   params.control_period)
        plant = None if args.plant_robot is None else RobotParams.from_toml(args.plant_robot)
        report = run_identification(params, log, val, plant, seed=args.seed,
                                    noise_counts=args.noise)
    except (IdentificationError, RunLogError) as exc:
        print(f"prs3 identify: {exc}", file=sys.stderr)
        return 2
    res = report.result
    meta = dict(res.model.metadata)
    meta["command"] = "prs3 identify " + " ".join(sys.argv[2:] if args.argv is None
                                                  else args.argv)
    model = type(res.model)(res.model.params, res.model.base, res.model.values, res.model.std,
                            res.model.source, meta)
    model.save(args.out)
    from pathlib import Path

    out = Path(args.out)
    png = report.validation.plot(out.with_suffix(".png"))
    if args.save_logs:
        report.log.save(out.with_name(out.stem + "_excitation.npz"))
        report.validation_log.save(out.with_name(out.stem + "_validation.npz"))
    report_md = out.with_suffix(".md")
    report_md.write_text(
        f"# Identified model: {params.name}\n\n"
        f"Command: `{meta['command']}`\n\n"
        f"Excitation: {report.log.description}\n\n"
        f"Samples used: {res.samples_used}; condition number of the base regressor "
        f"{res.condition:.1f}; relevant parameters identified: "
        f"{len(meta['identified'])} of {model.base.rank} (the others fixed at the robot "
        f"file's values).\n\n"
        f"Validation on another run: voltage RMS error "
        f"{100 * report.validation.relative_rms_error:.2f} % of the measured voltage's RMS "
        f"(per slider {', '.join(f'{1e3 * e:.1f}' for e in report.validation.rms_error)} mV), "
        f"{100 * report.validation.relative_rms_error_moving:.2f} % away from velocity "
        "reversals, where the Coulomb model cannot follow the real friction's stiction; "
        f"plot: `{png.name}`.\n\n" + report.table() + "\n")
    print(report.table())
    print(f"condition number {res.condition:.1f}; {res.samples_used} samples; validation RMS "
          f"error {100 * report.validation.relative_rms_error:.2f} % "
          f"({100 * report.validation.relative_rms_error_moving:.2f} % away from reversals)")
    print(f"wrote {out}, {png}, {report_md}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    import time

    import baselines
    from experiments.harness import markdown_table, run_comparison, write_outputs
    from experiments.standard import standard_tasks

    names = args.controllers or list(baselines.NAMES)
    unknown = [n for n in names if n not in baselines.NAMES]
    if unknown:
        print(f"prs3 compare: unknown controllers {unknown}; choose from {list(baselines.NAMES)}",
              file=sys.stderr)
        return 2
    tasks = standard_tasks(seed=args.seed)
    start = time.perf_counter()
    print(f"prs3 compare: {len(names)} controllers x {len(tasks)} tasks on the virtual robot "
          f"({args.workers or 'all'} worker processes)")
    results = run_comparison(names, tasks, workers=args.workers,
                             executor="ray" if args.ray_address else "process",
                             ray_address=None if args.ray_address == "local"
                             else args.ray_address)
    paths = write_outputs(results, args.out, tasks)
    for task in tasks:
        print(f"\n{task.name}: errors e = q - q_d per slider [m] (Tables 5-6's columns)")
        print(markdown_table(results, task.name))
    print(f"\nwrote {', '.join(str(p) for p in paths.values())} in "
          f"{time.perf_counter() - start:.1f} s")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from agents import train

    record = train(args.algo, env_id=args.env, timesteps=args.timesteps, seed=args.seed,
                   config=args.config, residual=args.residual, bound=args.bound,
                   n_envs=args.n_envs, out=args.out, resume=args.resume,
                   eval_freq=args.eval_freq, checkpoint_freq=args.checkpoint_freq,
                   progress_bar=not args.no_progress,
                   command="prs3 train " + " ".join(sys.argv[2:]))
    print(f"trained {record.timesteps} steps in {record.wall_time_s:.0f} s "
          f"({record.steps_per_s:.0f} environment steps/s); agent: {record.agent_path}")
    return 0


def _deploy_reference(spec: str, params: RobotParams):
    from experiments.standard import point_to_point_reference, tracking_reference
    from prs3_env.references import HeaveSine, SampledTable

    if spec == "tracking":
        return tracking_reference(params)
    if spec == "point_to_point":
        return point_to_point_reference(params)
    if spec == "hold":
        return HeaveSine.about_home(params, amplitude=0.0, period=1.0, duration=60.0)
    return SampledTable.from_csv(spec)


def _deploy_policy(spec: str, env):
    import baselines

    if spec in baselines.NAMES:
        return baselines.make(spec, env=env)
    import agents

    return agents.load(spec)


def cmd_deploy(args: argparse.Namespace) -> int:
    import gymnasium as gym

    from hw_bridge.loop import realtime_setup, run
    from hw_bridge.safety import SafetyConfig

    params = _load_robot(args.robot)
    reference = _deploy_reference(args.reference, params)
    env = gym.make("PRS3-Track-v0", robot=params)  # the layout the policy was built for
    policy = _deploy_policy(args.policy, env)
    safety = SafetyConfig(max_volts=args.max_volts)
    if args.backend == "emulated":
        from hw_bridge.backends import EmulatedBackend
        from hw_bridge.emulator import CardEmulator
        from prs3_env.plant import Plant

        plant = Plant(params)
        plant.reset(reference.initial_pose())  # the robot homed at the reference's start
        emulator = CardEmulator(plant)
        backend = EmulatedBackend(params, emulator, realtime=args.realtime)
    elif args.backend == "devport":
        from hw_bridge.backends import PortBackend, SplitPortIO
        from hw_bridge.ports import DevPortIO, SysfsResourceIO

        if not args.pci_resource:
            print("prs3 deploy: --backend devport needs --pci-resource (the PCI-1720's BAR2 "
                  "resource file in /sys/bus/pci/devices/...)", file=sys.stderr)
            return 2
        io = SplitPortIO(SysfsResourceIO(args.pci_resource), DevPortIO(), args.pcl_base)
        if not args.yes:
            answer = input(f"The robot will move for {args.duration or reference.duration} s "
                           f"under {args.policy}, commands clamped at {args.max_volts} V. Is "
                           "the emergency stop in reach? Type 'yes' to start: ")
            if answer.strip().lower() != "yes":
                print("prs3 deploy: not started", file=sys.stderr)
                return 1
        missing = realtime_setup()
        for item in missing:
            print(f"prs3 deploy: running without {item}", file=sys.stderr)
        backend = PortBackend(params, io, 0, args.pcl_base)
    else:
        print(f"prs3 deploy: backend {args.backend!r} is not available; use emulated or devport",
              file=sys.stderr)
        return 2
    summary = run(policy, backend, reference, duration=args.duration, safety=safety,
                  log_path=args.log, dry_run=args.dry_run)
    if args.journal and args.backend == "emulated":
        from hw_bridge.ports import journal_to_csv

        journal_to_csv(emulator.journal, args.journal)
    print(f"{summary.cycles} cycles ({summary.duration_s:.2f} s): {summary.ended}")
    print(f"RMS slider error {', '.join(f'{1e3 * e:.3f}' for e in summary.rms_error_m)} mm; "
          f"lateness {summary.lateness_ms} ms; compute {summary.compute_ms} ms; "
          f"missed deadlines {summary.missed_deadlines}")
    if args.log:
        print(f"log: {args.log}")
    return 0 if summary.ended == "completed" else 3


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="prs3", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    robot = sub.add_parser("robot", help="print the robot's parameters, home pose and workspace")
    robot.add_argument("--robot", help="robot file (TOML); default: the bundled UPV robot")
    robot.add_argument("--mjcf", metavar="FILE", help="write the generated MJCF to FILE instead")
    robot.add_argument("--picture", metavar="PNG",
                       help="render the robot at a tilted pose to a PNG file instead")
    robot.set_defaults(func=cmd_robot)
    sim = sub.add_parser("simulate", help="a short simulation that prints what it did")
    sim.add_argument("--robot", help="robot file (TOML)")
    sim.add_argument("--seconds", type=float, default=3.0, help="simulated time [s]")
    sim.set_defaults(func=cmd_simulate)
    bench = sub.add_parser("bench", help="benchmark kinematics and plant; print and save")
    bench.add_argument("--robot", help="robot file (TOML)")
    bench.add_argument("--poses", type=int, default=2000)
    bench.add_argument("--repeats", type=int, default=5)
    bench.add_argument("--env-steps", type=int, default=5000,
                       help="environment steps per environment (0: skip the environments)")
    bench.add_argument("--out", default="results/bench.json", help="JSON output file")
    bench.set_defaults(func=cmd_bench)
    tr = sub.add_parser("train", help="train an RL agent (stable-baselines3)")
    tr.add_argument("--algo", choices=("sac", "td3", "ppo"), required=True)
    tr.add_argument("--env", default="PRS3-Track-v0")
    tr.add_argument("--timesteps", type=int, required=True)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", help="hyperparameter file (TOML); default agents/configs/ALGO")
    tr.add_argument("--residual", help="residual RL on top of this baseline (e.g. paden_panja)")
    tr.add_argument("--bound", type=float, default=0.5,
                    help="largest residual correction [V] (with --residual)")
    tr.add_argument("--n-envs", type=int, default=2, help="environments in subprocesses")
    tr.add_argument("--out", default="runs/agent", help="run folder (agent.zip, logs, "
                                                        "checkpoints)")
    tr.add_argument("--resume", help="checkpoint .zip to continue from")
    tr.add_argument("--eval-freq", type=int, default=20_000)
    tr.add_argument("--checkpoint-freq", type=int, default=50_000)
    tr.add_argument("--no-progress", action="store_true")
    tr.set_defaults(func=cmd_train)
    dep = sub.add_parser("deploy", help="run a policy on the robot's cards (or their emulator)")
    dep.add_argument("--policy", required=True, help="a baseline name or an agent file")
    dep.add_argument("--backend", choices=("emulated", "devport", "comedi"), default="emulated")
    dep.add_argument("--reference", default="tracking",
                     help="tracking, point_to_point, hold, or a CSV table (t, z, roll, pitch)")
    dep.add_argument("--duration", type=float, default=None, help="seconds (default: the "
                                                                  "reference's)")
    dep.add_argument("--log", help="per-cycle CSV log")
    dep.add_argument("--journal", help="emulated backend: register-write journal (CSV)")
    dep.add_argument("--robot", help="robot file (TOML)")
    dep.add_argument("--max-volts", type=float, default=3.0, help="command clamp [V]")
    dep.add_argument("--realtime", action="store_true", help="pace the emulator by the clock")
    dep.add_argument("--dry-run", action="store_true", help="compute commands, write 0 V")
    dep.add_argument("--yes", action="store_true", help="answer the confirmation prompt")
    dep.add_argument("--pci-resource", help="devport: PCI-1720 resource file (sysfs)")
    dep.add_argument("--pcl-base", type=lambda x: int(x, 0), default=0x300,
                     help="devport: PCL-833 base I/O address (switches on the card)")
    dep.set_defaults(func=cmd_deploy)
    comp = sub.add_parser("compare", help="run the paper's controllers on the standard tasks "
                                          "and write the comparison")
    comp.add_argument("--out", default="results/compare", help="output folder")
    comp.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    comp.add_argument("--controllers", nargs="*", help="subset of the controllers")
    comp.add_argument("--seed", type=int, default=0)
    comp.add_argument("--ray-address", help="run the episodes on a Ray cluster at this address "
                                            "('local' starts a local Ray instance)")
    comp.set_defaults(func=cmd_compare)
    ident = sub.add_parser("identify", help="identify the dynamic model from a log or from "
                                            "runs on the virtual robot")
    ident.add_argument("--robot", help="robot file (TOML) of the robot to identify")
    ident.add_argument("--out", required=True, help="identified-model file to write (JSON)")
    ident.add_argument("--log", help="run log (.npz) recorded on the robot; default: run an "
                                     "optimised excitation on the virtual robot")
    ident.add_argument("--validation-log", help="a second log to validate on (default: the "
                                                "last 30 %% of --log, or a second virtual run)")
    ident.add_argument("--plant-robot", help="virtual runs only: simulate this robot file as "
                                             "'the real robot' (true parameters unknown to "
                                             "the fit)")
    ident.add_argument("--noise", type=float, default=0.0,
                       help="virtual runs only: encoder noise, std in counts")
    ident.add_argument("--seed", type=int, default=0, help="excitation design seed")
    ident.add_argument("--save-logs", action="store_true",
                       help="also write the excitation and validation logs beside --out")
    ident.set_defaults(func=cmd_identify, argv=None)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if argv is not None:
        args.argv = list(argv)[1:]
    np.set_printoptions(suppress=True)
    try:
        return args.func(args)
    except RobotParamsError as exc:
        print(f"prs3: invalid robot file: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
