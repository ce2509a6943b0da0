"""Record reference trajectories of the plant and of the environments, as fixed tables for tests.

The plant's control period and the environments' step pipeline were rewritten for speed
(compiled period kernels, batched plants, the vector environment). ``tests/test_period_kernel.py``
and ``tests/test_vector_env.py`` check that the rewritten code reproduces what the code before
the rewrite did, to 1e-9 or better: this script ran that code once and saved what it produced
(the plant's cases on main at f24a555, the environments' on main at 9f3218a, where the
environments of issue 13 joined the plant of issue 11). Rerun it only to record a deliberate
change of the simulation's semantics::

    python tests/data/make_period_reference.py plant tests/data/plant_reference.npz
    python tests/data/make_period_reference.py env tests/data/env_reference.npz

What it records (``.npz``, plain arrays only). Plant cases ``<case>/...``: the command
volts given (``volts``, (N, 3) [V]), and after each period the true slider positions ``q`` [m],
velocities ``qd`` [m/s], rod elevations ``psi`` [rad], the platform's pose [m, rad, rad], the
amplifiers' period-mean currents ``mean_current`` and last currents ``current`` [A], the worst
loop-closure gap ``gap`` [m], the spent I^2 t budgets ``i2t`` [A^2 s] and the whole MuJoCo state
``qpos``, ``qvel``. Environment cases ``<case>/...``: the actions, and per step the
observation, reward, termination flags and ``info["q"]``, ``info["current"]``,
``info["constraint_violation"]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: the reference runs

from reference_runs import ENV_CASES, PLANT_CASES, env_case, plant_case  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("plant", "env"), help="which cases to record")
    parser.add_argument("out", type=Path, help="the .npz table to write")
    args = parser.parse_args(argv)
    tables: dict[str, np.ndarray] = {}
    if args.what == "plant":
        for name in PLANT_CASES:
            for key, value in plant_case(name).items():
                tables[f"{name}/{key}"] = value
    else:
        for name in ENV_CASES:
            for key, value in env_case(name).items():
                tables[f"{name}/{key}"] = value
    np.savez_compressed(args.out, **tables)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
