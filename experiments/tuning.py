"""One tuning procedure for every law: ``prs3 tune`` writes ``baselines/gains.toml``.

Every law's gains follow one rule from a closed-loop bandwidth ``w`` and a damping ratio
``zeta`` (:func:`baselines.gains.derive_gains`: at equal (w, zeta) all nine have the same
nominal error dynamics), and every law gets its (w, zeta) from the same search with the same
objective, on the robustness protocol's **train** set (never its eval set):

* **episodes**: the law on each training condition (``conditions`` draws of the protocol's
  distribution, plus the nominal robot at the timing budget's two ends, 0 and 9 ms of
  computation delay) and each training reference of its task family (point to point for
  Table 2's laws and inverse dynamics with ``v = -Kd qd - Kp e``, tracking for the others);
* **cost of an episode**: its RMS slider error in millimetres plus its RMS period-to-period
  voltage change in tenths of a volt (``effort_weight``: a chattering loop pays for it);
* **objective**: the 90th percentile of the episodes' costs as an order statistic (numpy's
  ``inverted_cdf``: the smallest cost with at least 90 % of the episodes at or below it, one of
  the episodes' own costs); a candidate with any failed episode is not robust and is rejected;
* **search**: ``w`` over a geometric grid (:data:`OMEGA_GRID`) at ``zeta = 1``, then ``zeta`` over
  :data:`ZETA_GRID` at the best ``w``; ties go to the lower bandwidth.

The file records for every law the chosen (w, zeta), its objective, the grid and the command
(``[provenance.<law>]``), so that anyone can rerun it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from baselines.gains import derive_gains
from baselines.registry import NAMES, POINT_TO_POINT
from experiments.harness import EpisodeResult, run_comparison
from experiments.protocol import (
    NOMINAL,
    Condition,
    Distribution,
    NamedReference,
    draw_conditions,
    references,
    tasks,
)
from prs3_env.robot.params import RobotParams

OMEGA_GRID = tuple(float(w) for w in np.geomspace(10.0, 60.0, 9))   # rad/s
ZETA_GRID = (0.7, 1.4)                                                # beside zeta = 1
EFFORT_WEIGHT = 10.0   # cost units per volt of RMS period-to-period change (1 per 0.1 V)


@dataclass(frozen=True)
class TuneSettings:
    """The size of the training set and the search (defaults: ``prs3 tune``'s)."""

    conditions: int = 6
    references: int = 2            # per task family
    duration: float = 6.0          # s, each training reference cut to this
    omega_grid: tuple[float, ...] = OMEGA_GRID
    zeta_grid: tuple[float, ...] = ZETA_GRID
    effort_weight: float = EFFORT_WEIGHT


def family(law: str) -> str:
    """The task family a law is made for (Tables 2-4)."""
    return "point_to_point" if law in POINT_TO_POINT else "tracking"


def training_conditions(settings: TuneSettings) -> list[Condition]:
    """The protocol's train draws plus the nominal robot at 0 and 9 ms of delay."""
    edge = Distribution().compute_delay_s
    return draw_conditions("train", settings.conditions) + [
        replace(NOMINAL, name="nominal_0ms", compute_delay_s=edge[0]),
        replace(NOMINAL, name="nominal_9ms", compute_delay_s=edge[1])]


@dataclass(frozen=True)
class GainCandidate:
    """A law at one (w, zeta): a picklable policy factory for the harness."""

    law: str
    omega: float
    zeta: float

    @property
    def __name__(self) -> str:
        return f"{self.law}@w{self.omega:.4g}z{self.zeta:g}"

    def gains(self, params: RobotParams) -> dict[str, float]:
        return derive_gains(self.law, params, self.omega, self.zeta)

    def __call__(self, params: RobotParams, layout):
        import baselines

        return baselines.make(self.law, params=params, layout=layout,
                              gains=self.gains(params))


def episode_cost(result: EpisodeResult, effort_weight: float) -> float:
    """RMS slider error [mm] plus ``effort_weight`` x RMS voltage change [V]; inf if failed."""
    if result.metrics["failure"]:
        return math.inf
    err = float(np.sqrt(np.mean(np.square(result.metrics["rms_error_m"]))))
    return 1e3 * err + effort_weight * result.metrics["effort_change_rms_v"]


@dataclass
class LawTuning:
    """The search of one law: every candidate's objective, and the choice."""

    law: str
    objectives: dict[tuple[float, float], float] = field(default_factory=dict)
    failures: dict[tuple[float, float], int] = field(default_factory=dict)

    def best(self) -> tuple[float, float]:
        """The (w, zeta) of least objective (the lower w on a tie); raises if none is
        robust."""
        robust = {k: v for k, v in self.objectives.items() if math.isfinite(v)}
        if not robust:
            raise RuntimeError(f"{self.law}: no candidate is robust on the training set")
        return min(robust, key=lambda k: (robust[k], k[0]))


def _evaluate(candidates: Sequence[GainCandidate], train: list[Condition],
              refs: dict[str, list[NamedReference]], settings: TuneSettings,
              workers: int | None, tunings: dict[str, LawTuning],
              progress: str | None = None) -> None:
    jobs = {f: tasks(train, r) for f, r in refs.items()}
    for f, job in jobs.items():
        batch = [c for c in candidates if family(c.law) == f]
        if not batch:
            continue
        results = run_comparison(batch, job, workers=workers, keep_traces=False,
                                 progress=f"{progress}, {f.replace('_', ' ')} laws"
                                 if progress else False)
        for k, cand in enumerate(batch):
            costs = [episode_cost(r, settings.effort_weight)
                     for r in results[k * len(job):(k + 1) * len(job)]]
            key = (cand.omega, cand.zeta)
            tun = tunings[cand.law]
            tun.failures[key] = sum(1 for c in costs if not math.isfinite(c))
            tun.objectives[key] = math.inf if tun.failures[key] else \
                float(np.quantile(costs, 0.9, method="inverted_cdf"))


def tune(laws: Sequence[str] = NAMES, settings: TuneSettings | None = None,
         workers: int | None = None, progress: bool = False) -> dict[str, LawTuning]:
    """Search every law's (w, zeta) on the train set (see the module docstring);
    ``progress``: report each search's episodes on stderr."""
    settings = settings or TuneSettings()
    unknown = [law for law in laws if law not in NAMES]
    if unknown:
        raise KeyError(f"unknown controllers {unknown}; choose from {list(NAMES)}")
    train = training_conditions(settings)
    refs = {f: references("train", settings.references, families=(f,),
                          duration=settings.duration)
            for f in ("tracking", "point_to_point")}
    tunings = {law: LawTuning(law) for law in laws}
    _evaluate([GainCandidate(law, w, 1.0) for law in laws for w in settings.omega_grid],
              train, refs, settings, workers, tunings,
              "tune 1/2: bandwidths" if progress else None)
    _evaluate([GainCandidate(law, tunings[law].best()[0], z) for law in laws
               for z in settings.zeta_grid], train, refs, settings, workers, tunings,
              "tune 2/2: damping ratios" if progress else None)
    return tunings


def gains_file(tunings: dict[str, LawTuning], settings: TuneSettings, command: str,
               params: RobotParams | None = None) -> str:
    """The text of ``baselines/gains.toml`` for a search's results."""
    params = params or RobotParams.default()
    lines = [
        "# The tuned gain set of the nine controllers (Valles et al. 2012, Tables 2-4), SI units.",
        f"# Written by `{command}`; do not edit by hand: rerun it (experiments/tuning.py says",
        "# how the gains are chosen). Each law's gains follow baselines.gains.derive_gains from",
        "# its (omega, zeta), recorded with the search in [provenance.<law>].",
        f"# Slider mass M0 = {params.slider_effective_mass:.2f} kg (the robot file's "
        "slider_effective_mass).", ""]
    for law, tun in tunings.items():
        omega, zeta = tun.best()
        lines.append(f"[{law}]")
        for k, v in derive_gains(law, params, omega, zeta).items():
            lines.append(f"{k} = {v!r}")
        lines.append("")
    for law, tun in tunings.items():
        omega, zeta = tun.best()
        tried = sorted(tun.objectives)
        lines += [f"[provenance.{law}]", f"omega = {omega!r}   # rad/s", f"zeta = {zeta!r}",
                  f"family = \"{family(law)}\"",
                  f"objective = {tun.objectives[(omega, zeta)]!r}   # p90 episode cost",
                  "omega_grid = [" + ", ".join(f"{w:.6g}" for w in settings.omega_grid) + "]",
                  "zeta_grid = [1.0, " + ", ".join(f"{z:g}" for z in settings.zeta_grid) + "]",
                  "objectives = [" + ", ".join(
                      "inf" if not math.isfinite(tun.objectives[k]) else
                      f"{tun.objectives[k]:.6g}" for k in tried) + "]   # per (omega, zeta) of "
                  "tried, in order",
                  "tried = [" + ", ".join(f"[{w:.6g}, {z:g}]" for w, z in tried) + "]",
                  f"train_conditions = {settings.conditions + 2}",
                  f"train_references = {settings.references}",
                  f"duration_s = {settings.duration!r}",
                  f"effort_weight = {settings.effort_weight!r}",
                  f"command = \"{command}\"", ""]
    return "\n".join(lines)


def write_gains(tunings: dict[str, LawTuning], settings: TuneSettings, command: str,
                path: str | Path) -> Path:
    """Write the gain file (see :func:`gains_file`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(gains_file(tunings, settings, command))
    return path
