"""``prs3 identify``: the dynamic model identified from a log, or from runs on the virtual robot."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from prs3_cli.common import add_range_option, load_robot
from prs3_env.robot.params import RobotParams, out_of_range


def add_parser(sub: argparse._SubParsersAction) -> None:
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
                                             "the fit); default: the bundled robot as built "
                                             "for the bundled drawing, else --robot itself")
    add_range_option(ident)
    ident.add_argument("--noise", type=float, default=0.0,
                       help="virtual runs only: encoder noise, std in counts")
    ident.add_argument("--seed", type=int, default=0, help="excitation design seed")
    ident.add_argument("--physical", action="store_true",
                       help="physically consistent identification: fit the robot file's own "
                            "values (positive masses, feasible inertias) instead of free base "
                            "parameters")
    ident.add_argument("--robot-out", metavar="FILE",
                       help="also fit the robot file's values with the simulator's drive "
                            "(screw losses, per-leg force scales) and write them as a robot "
                            "file: a simulator of the robot the log came from")
    ident.add_argument("--save-logs", action="store_true",
                       help="also write the excitation and validation logs beside --out")
    ident.set_defaults(func=run)


#: Validation error (voltage RMS error over the measured voltage's RMS) above which identify
#: warns: the bundled model's is 9.0 % on its validation run (1.1 % away from velocity
#: reversals), and a model that leaves a fifth of the voltage unexplained does not describe
#: the robot the log came from.
VALIDATION_WARNING = 0.20


def validation_warning(relative_rms_error: float) -> str | None:
    """The warning for a fit whose validation error is implausible, or None."""
    if relative_rms_error <= VALIDATION_WARNING:
        return None
    return (f"the model leaves {100 * relative_rms_error:.1f} % of the validation run's "
            f"voltage RMS unexplained (above {100 * VALIDATION_WARNING:.0f} %): too little "
            "excitation in the log, a rehearsal's or another robot's log, or the wrong "
            "--robot; do not trust the fitted values")


def run(args: argparse.Namespace) -> int:
    from prs3_env.identification import IdentificationError, run_identification
    from prs3_env.robot.dynamics import DynamicModel
    from prs3_env.robot.run_log import RunLog, RunLogError

    params = load_robot(args.robot, args.allow_out_of_range)
    try:
        log = None if args.log is None else RunLog.load(args.log, params.control_period)
        val = None if args.validation_log is None else RunLog.load(args.validation_log,
                                                                   params.control_period)
        if args.plant_robot is not None:
            plant = load_robot(args.plant_robot, args.allow_out_of_range)
        elif args.robot is None:
            plant = RobotParams.default_as_built()
        else:
            plant = None
        start = time.monotonic()

        def say(text: str) -> None:
            print(f"prs3 identify: {text} ({time.monotonic() - start:.0f} s in)",
                  file=sys.stderr, flush=True)

        report = run_identification(params, log, val, plant, seed=args.seed,
                                    noise_counts=args.noise, physical=args.physical,
                                    fit_robot=args.robot_out is not None, on_step=say)
    except (IdentificationError, RunLogError) as exc:
        print(f"prs3 identify: {exc}", file=sys.stderr)
        return 2
    res = report.result
    fitted = report.model
    meta = dict(fitted.metadata or {})
    meta["command"] = "prs3 identify " + " ".join(args.argv)
    model = DynamicModel(fitted.params, fitted.base, fitted.values, fitted.std, fitted.source,
                         meta)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    png = report.validation.plot(out.with_suffix(".png"))
    if args.save_logs:
        report.log.save(out.with_name(out.stem + "_excitation.npz"))
        report.validation_log.save(out.with_name(out.stem + "_validation.npz"))
    report_md = out.with_suffix(".md")
    kind = ("physically consistent fit of the robot file's values (model structure); "
            if report.physical else
            f"relevant parameters identified: {len(meta['identified'])} of {model.base.rank} "
            "(the others fixed at the robot file's values); ")
    sections = [
        f"# Identified model: {params.name}\n",
        f"Command: `{meta['command']}`\n",
        f"Excitation: {report.log.description}\n",
        f"Samples used: {res.samples_used}; condition number of the base regressor "
        f"{res.condition:.1f}; {kind}truth, where known: the simulated robot in the model's "
        "units (its screw losses and per-leg force scales folded in).\n",
        f"Validation on another run: voltage RMS error "
        f"{100 * report.validation.relative_rms_error:.2f} % of the measured voltage's RMS "
        f"(per slider {', '.join(f'{1e3 * e:.1f}' for e in report.validation.rms_error)} mV), "
        f"{100 * report.validation.relative_rms_error_moving:.2f} % away from velocity "
        "reversals, where the Coulomb model cannot follow the real friction's stiction; "
        f"plot: `{png.name}`.\n",
        report.table() + "\n"]
    if report.physical is not None:
        sections += ["## Physically consistent fit\n", report.physical.table() + "\n"]
    if report.robot_fit is not None and report.robot_validation is not None:
        robot_out = Path(args.robot_out)
        report.robot_fit.robot.to_toml(robot_out)
        rv = report.robot_validation
        sections += [
            f"## Identified robot file `{robot_out.name}`\n",
            "The robot file's values fitted with the simulator's drive (screw losses in both "
            "directions, a force scale per leg). Validation on the other run: voltage RMS "
            f"error {100 * rv.relative_rms_error:.2f} % ({100 * rv.relative_rms_error_moving:.2f}"
            " % away from reversals).\n", report.robot_fit.table() + "\n"]
        print(f"wrote {robot_out}: validation error {100 * rv.relative_rms_error_moving:.2f} % "
              "away from reversals")
        for fname, problem in out_of_range(report.robot_fit.robot):
            print(f"prs3 identify: warning: fitted {fname}: {problem}; the file loads only "
                  "with --allow-out-of-range (or widen the range if the fit is right)",
                  file=sys.stderr)
    report_md.write_text("\n".join(sections))
    warning = validation_warning(report.validation.relative_rms_error)
    if warning:
        print(f"prs3 identify: warning: {warning}", file=sys.stderr)
    print(report.table())
    print(f"condition number {res.condition:.1f}; {res.samples_used} samples; validation RMS "
          f"error {100 * report.validation.relative_rms_error:.2f} % "
          f"({100 * report.validation.relative_rms_error_moving:.2f} % away from reversals)")
    print(f"wrote {out}, {png}, {report_md}")
    return 0
