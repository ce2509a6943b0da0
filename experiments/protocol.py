"""The robustness protocol: the plants and loops of :mod:`prs3_env.envs.conditions` (one
documented distribution, named disjoint sets with fixed seeds) and the references of each set.

References: the ``eval`` set holds the standard tasks (the Fig. 7-like motion, the Table 5-like
set points) and random references drawn from the eval seeds; the ``train`` set only random ones
from the train seeds. The two sets never share a seed, a plant or a reference.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, is_dataclass, replace

import numpy as np

from experiments.harness import Task
from prs3_env.envs.conditions import (
    NOMINAL,
    SET_SEEDS,
    SET_SIZE,
    Condition,
    Distribution,
    check_set,
    draw_conditions,
)
from prs3_env.envs.point_to_point_v0 import random_set_points
from prs3_env.envs.track_v0 import random_training_reference
from prs3_env.references import Reference
from prs3_env.references.presets import fig7_tracking, table5_set_points
from prs3_env.robot.params import RobotParams

__all__ = ["FAMILIES", "NOMINAL", "SET_SEEDS", "Condition", "Distribution", "NamedReference",
           "draw_conditions", "references", "tasks"]

#: Task families: environment id of each.
FAMILIES = {"tracking": "PRS3-Track-v0", "point_to_point": "PRS3-PointToPoint-v0"}


@dataclass(frozen=True)
class NamedReference:
    """A reference of the protocol with its task family."""

    name: str
    family: str               # "tracking" or "point_to_point"
    reference: Reference


def references(set_name: str, count: int, params: RobotParams | None = None,
               families: tuple[str, ...] = ("tracking", "point_to_point"),
               duration: float | None = None) -> list[NamedReference]:
    """The references of a named set: per family, the standard task (eval set only) and
    ``count`` random ones from the set's seeds; ``duration`` [s] shortens every one."""
    start = check_set(set_name, count)
    params = params or RobotParams.default()
    out = []
    for family in families:
        if family not in FAMILIES:
            raise KeyError(f"unknown task family {family!r}; choose from {sorted(FAMILIES)}")
        if set_name == "eval":
            standard = fig7_tracking(params) if family == "tracking" else \
                table5_set_points(params)
            out.append(NamedReference("fig7_like" if family == "tracking" else "table5_like",
                                      family, standard))
        draw = random_training_reference if family == "tracking" else random_set_points
        for k in range(count):
            seed = start + (0 if family == "tracking" else SET_SIZE // 2) + k
            out.append(NamedReference(f"{family}_{set_name}_{k}", family,
                                      draw(params, np.random.default_rng(seed))))
    if duration is not None:
        out = [replace(r, reference=_shortened(r.reference, duration)) for r in out]
    return out


def _shortened(reference: Reference, duration: float) -> Reference:
    """A reference cut to ``duration`` seconds; references whose length is not a field (set
    points: the sum of their holds) are kept whole."""
    if (duration >= reference.duration or not is_dataclass(reference)
            or "duration" not in {f.name for f in fields(reference)}):
        return reference
    return replace(reference, duration=duration)


def tasks(conditions: list[Condition], refs: list[NamedReference]) -> list[Task]:
    """Every (condition, reference) pair as a harness task; the episode's seed is the
    condition's (sensor noise) and the task's name ``condition/reference``."""
    out = []
    for c in conditions:
        for r in refs:
            out.append(Task(f"{c.name}/{r.name}", FAMILIES[r.family], r.reference,
                            seed=c.seed or 0, perturbation=c.perturbation(),
                            env_kwargs=c.env_kwargs()))
    return out
