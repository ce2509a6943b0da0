"""``prs3 robot``: the robot file's values with their units and sources, derived values, the home
pose and the workspace; or its MJCF, or a picture."""

from __future__ import annotations

import argparse
import math

from prs3_cli.common import add_range_option, load_robot


def add_parser(sub: argparse._SubParsersAction) -> None:
    robot = sub.add_parser("robot", help="print the robot's parameters, home pose and workspace")
    robot.add_argument("--robot", help="robot file (TOML); default: the bundled UPV robot")
    add_range_option(robot)
    robot.add_argument("--mjcf", metavar="FILE", help="write the generated MJCF to FILE instead")
    robot.add_argument("--picture", metavar="PNG",
                       help="draw the robot at a tilted pose, its frames and parts labelled, "
                            "to a PNG file (a PDF and an SVG beside it) instead")
    robot.add_argument("--as-built", metavar="FILE",
                       help="write the robot as built (a seeded draw of machining, assembly "
                            "and component scatter) as a robot file instead")
    robot.add_argument("--seed", type=int, default=2012, help="seed of --as-built's draw")
    robot.set_defaults(func=run)


def _fmt_value(value: object) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:.6g}" for v in value) + "]"
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


def run(args: argparse.Namespace) -> int:
    from prs3_env.robot import kinematics
    from prs3_env.robot.params import physical_fields

    p = load_robot(args.robot, args.allow_out_of_range)
    if args.picture:
        from prs3_env.sim.rendering import labelled_picture

        png = labelled_picture(p, args.picture)
        print(f"wrote a labelled picture of {p.name!r} to {png} (and its .pdf and .svg)")
        return 0
    if args.as_built:
        from prs3_env.robot.as_built import draw_as_built

        built = draw_as_built(p, args.seed)
        built.to_toml(args.as_built)
        print(f"wrote {p.name!r} as built (seed {args.seed}) to {args.as_built}")
        return 0
    if args.mjcf:
        from prs3_env.sim.mjcf import build_mjcf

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
            ("slider_effective_mass", p.slider_effective_mass, "kg"),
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
