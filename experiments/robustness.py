"""The standard comparison: every law (and any policy) on the robustness protocol, with spreads
and margins.

:func:`run_protocol` runs each policy on every (condition, reference) pair of the protocol's
``eval`` set (:mod:`experiments.protocol`); ``prs3 compare`` runs every law twice, at its tuned
gains and at the common (w, zeta) of :func:`common_gains` (:func:`common_gain_policies`).
:func:`delay_margin` and :func:`model_margin` measure on the nominal condition how much loop
delay and how much model error each law stands. :func:`write_report` writes the episodes and
margins as JSON (:func:`document`, with its summaries) and, computed from that document alone
(:mod:`experiments.comparison_report`), the markdown page with its per-reference summaries,
its per-episode ratios, its findings, and box plots with every episode drawn.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from baselines.gains import GainSet
from experiments.comparison_report import (
    AGENT,
    COMMON,
    REFERENCE_LAW,
    TUNED,
    box_plot,
    normalised,
    page,
    summaries,
    summaries_json,
    tables,
)
from experiments.harness import EpisodeResult, PolicySpec, Task, policy_name, run_comparison
from experiments.protocol import (
    FAMILIES,
    NOMINAL,
    Condition,
    NamedReference,
    draw_conditions,
    references,
    tasks,
)
from experiments.results_schema import ROBUSTNESS as ROBUSTNESS_SCHEMA
from experiments.statistics import to_json
from experiments.tuning import GainCandidate
from prs3_env.references import periods_in
from prs3_env.references.presets import fig7_tracking
from prs3_env.robot.params import RobotParams

#: Total loop delays [s] (computation delay plus whole periods of latency) the delay margin
#: tries, in order; the margin is the last one before the first unstable one.
DELAYS = (0.0, 0.0025, 0.005, 0.0075, 0.01, 0.0125, 0.015, 0.02, 0.025, 0.03, 0.04)
#: Factors on every parameter of the controller's model the model-error margin tries.
MODEL_SCALES_DOWN = (0.8, 0.67, 0.5, 0.33)
MODEL_SCALES_UP = (1.25, 1.5, 2.0, 3.0)
#: Length of a margin episode [s] (the Fig. 7-like motion, cut).
MARGIN_DURATION = 4.0


@dataclass(frozen=True)
class ProtocolSize:
    """How many conditions and references the protocol draws from its eval set."""

    conditions: int = 12
    random_references: int = 1      # per task family, beside its standard task


def run_protocol(policies: Sequence[PolicySpec], size: ProtocolSize | None = None,
                 workers: int | None = None, executor: str = "vector",
                 ray_address: str | None = None, progress: bool | str = False
                 ) -> tuple[list[EpisodeResult], list[Condition], list[NamedReference]]:
    """Every policy on every eval (condition, reference) pair; results and what was drawn."""
    size = size or ProtocolSize()
    conditions = draw_conditions("eval", size.conditions)
    refs = references("eval", size.random_references)
    results = run_comparison(list(policies), tasks(conditions, refs), workers=workers,
                             keep_traces=False, progress=progress, executor=executor,
                             ray_address=ray_address)
    return results, conditions, refs


def _rms_joint(r: EpisodeResult) -> float:
    """Root mean square over the three sliders of their RMS errors [m]; inf for a failure."""
    if r.metrics["failure"]:
        return math.inf
    return float(np.sqrt(np.mean(np.square(r.metrics["rms_error_m"]))))


def _tilt_rad(r: EpisodeResult) -> float:
    """Root mean square of the true platform's roll and pitch RMS errors [rad]; inf for a
    failure."""
    if r.metrics["failure"]:
        return math.inf
    return float(np.hypot(r.metrics["roll_rms_rad"], r.metrics["pitch_rms_rad"]) / math.sqrt(2))


def common_gains(gains: GainSet = "tuned") -> tuple[float, float]:
    """The common (w [rad/s], zeta) every law also runs at: Paden-Panja's tuned pair, read
    from the gain set's provenance (default ``baselines/gains.toml``; see
    :data:`COMMON_GAINS_WHY`). ``KeyError`` for a gain file without one."""
    from baselines.gains import gain_provenance, gain_set_label

    prov = gain_provenance(REFERENCE_LAW, gains)
    if "omega" not in prov:
        raise KeyError(f"{gain_set_label(gains)} records no tuning of {REFERENCE_LAW} "
                       "([provenance.paden_panja], written by prs3 tune), which the common "
                       "gains need")
    return float(prov["omega"]), float(prov["zeta"])


#: Why the common pair is Paden-Panja's tuned one (written on the page).
COMMON_GAINS_WHY = (
    "Paden-Panja's tuned pair: the paper's Table 6 ranks inverse dynamics against Paden-Panja, "
    "so at this pair the comparison runs at Paden-Panja's own tuning, not the other law's; "
    "its w is also the median of the nine laws' tuned bandwidths")


@dataclass(frozen=True)
class CommonGains(GainCandidate):
    """A law at the common (w, zeta), named ``<law>@common`` in the results."""

    @property
    def __name__(self) -> str:
        return f"{self.law}{COMMON_SUFFIX}"


COMMON_SUFFIX = "@common"


def common_gain_policies(laws: Sequence[str], gains: GainSet = "tuned") -> list[CommonGains]:
    """Every law at the common (w, zeta) of the gain set ``gains`` (:func:`common_gains`)."""
    omega, zeta = common_gains(gains)
    return [CommonGains(law, omega, zeta) for law in laws]


def episode_record(r: EpisodeResult, refs: Sequence[NamedReference],
                   agents: Sequence[str]) -> dict[str, Any]:
    """One episode as the comparison's JSON stores it: policy, gain set (``tuned``,
    ``common`` or ``agent``), condition, reference, family, failure (the reason, or empty),
    and its figures (errors +inf, stored as ``"inf"``, for a failure)."""
    condition, reference = r.task.split("/", 1)
    if r.policy.endswith(COMMON_SUFFIX):
        policy, gains = r.policy[:-len(COMMON_SUFFIX)], COMMON
    else:
        policy, gains = r.policy, (AGENT if r.policy in agents else TUNED)
    m = r.metrics
    heave = math.inf if m["failure"] else m["heave_rms_m"]
    return {"policy": policy, "gains": gains, "condition": condition, "reference": reference,
            "family": family_of(r.task, refs), "failure": m["failure"],
            "rms_joint_m": to_json(_rms_joint(r)), "heave_rms_m": to_json(heave),
            "tilt_rms_rad": to_json(_tilt_rad(r)), "effort_rms_v": m["effort_rms_v"],
            "effort_change_rms_v": m["effort_change_rms_v"],
            "saturation_fraction": m["saturation_fraction"]}


def family_of(task_name: str, refs: Sequence[NamedReference]) -> str:
    """The task family of a protocol task ``condition/reference``."""
    ref = task_name.split("/", 1)[1]
    return next(r.family for r in refs if r.name == ref)

@dataclass(frozen=True)
class AgentSpec:
    """An agent file (None: the shipped agent) under a table name (a picklable factory)."""

    path: str | None
    name: str = "rl_agent"

    @property
    def __name__(self) -> str:
        return self.name

    def __call__(self, params: RobotParams, layout):
        import agents

        return agents.load(self.path)


# --- margins -------------------------------------------------------------------------------

def _margin_task(name: str, total_delay: float = NOMINAL.compute_delay_s) -> Task:
    """The nominal condition on the cut Fig. 7-like motion, with a total loop delay [s]."""
    params = RobotParams.default()
    latency = periods_in(total_delay, params.control_period)  # whole periods of delay
    compute = max(total_delay - latency * params.control_period, 0.0)
    kwargs = {**NOMINAL.env_kwargs(), "compute_delay": compute, "action_latency": latency}
    ref = replace(fig7_tracking(params), duration=MARGIN_DURATION)
    return Task(name, FAMILIES["tracking"], ref, perturbation=NOMINAL.perturbation(),
                env_kwargs=kwargs)


#: Oscillation [m] (the error above 4 Hz, RMS) a stable loop may show beyond its nominal one.
OSCILLATION_ALLOWANCE = 1e-4


def stable(result: EpisodeResult, nominal: EpisodeResult) -> bool:
    """No failure, no ringing or limit cycle (the error's content above 4 Hz at most twice the
    nominal episode's plus 0.1 mm RMS), and an error no worse than twice the nominal one plus
    0.5 mm; a loop that only tracks a little worse passes. The first test is absolute in
    millimetres, so that a law with a large tracking error is held to the same stability
    standard as an accurate one."""
    m, n = result.metrics, nominal.metrics
    return (not m["failure"]
            and m["oscillation_rms_m"] < 2 * n["oscillation_rms_m"] + OSCILLATION_ALLOWANCE
            and _rms_joint(result) < 2 * _rms_joint(nominal) + 5e-4)


def delay_margin(policies: Sequence[PolicySpec], workers: int | None = None,
                 progress: bool | str = False) -> dict[str, float]:
    """Per policy: the largest total loop delay [s] of :data:`DELAYS` up to which every delay
    is stable on the nominal condition (against its run at the nominal 5 ms)."""
    delay_tasks = [_margin_task(f"delay_{1e3 * d:.1f}ms", d) for d in DELAYS]
    nominal_task = _margin_task("delay_nominal")
    results = run_comparison(list(policies), [nominal_task] + delay_tasks, workers=workers,
                             keep_traces=False, progress=progress)
    out: dict[str, float] = {}
    per = len(delay_tasks) + 1
    for k, spec in enumerate(policies):
        rs = results[k * per:(k + 1) * per]
        nominal, sweep = rs[0], rs[1:]
        margin = -1.0
        for d, r in zip(DELAYS, sweep, strict=True):
            if not stable(r, nominal):
                break
            margin = d
        out[policy_name(spec)] = margin
    return out


@dataclass(frozen=True)
class ScaledModelPolicy:
    """A baseline whose model's parameters are all ``scale`` times the bundled identified
    model's (a picklable policy factory); gains as the named gain set."""

    controller: str
    scale: float
    gains: GainSet = "tuned"

    @property
    def __name__(self) -> str:
        return f"{self.controller}@model_x{self.scale:g}"

    def __call__(self, params: RobotParams, layout):
        import baselines
        from prs3_env.robot.dynamics import DynamicModel

        bundled = DynamicModel.default()
        model = DynamicModel(bundled.params, bundled.base, bundled.values * self.scale,
                             bundled.std, "scaled", bundled.metadata)
        return baselines.make(self.controller, model=model, params=params, layout=layout,
                              gains=self.gains)


def model_margin(controllers: Sequence[str], gains: GainSet = "tuned",
                 workers: int | None = None, progress: bool | str = False
                 ) -> dict[str, tuple[float, float]]:
    """Per baseline: the range of factors on all its model's parameters (of
    :data:`MODEL_SCALES_DOWN` and :data:`MODEL_SCALES_UP`) over which it stays stable on the
    nominal condition; (1, 1) if even the first step fails."""
    task = _margin_task("model_error")
    scales = (1.0,) + MODEL_SCALES_DOWN + MODEL_SCALES_UP
    specs = [ScaledModelPolicy(c, s, gains) for c in controllers for s in scales]
    results = run_comparison(specs, [task], workers=workers, keep_traces=False,
                             progress=progress)
    out = {}
    for k, c in enumerate(controllers):
        rs = dict(zip(scales, results[k * len(scales):(k + 1) * len(scales)], strict=True))
        nominal = rs[1.0]
        low = high = 1.0
        for s in MODEL_SCALES_DOWN:
            if not stable(rs[s], nominal):
                break
            low = s
        for s in MODEL_SCALES_UP:
            if not stable(rs[s], nominal):
                break
            high = s
        out[c] = (low, high)
    return out


# --- report --------------------------------------------------------------------------------

def document(results: Sequence[EpisodeResult], conditions: Sequence[Condition],
             refs: Sequence[NamedReference], delays: dict[str, float],
             models: dict[str, tuple[float, float]], agents: Sequence[str] = ("rl_agent",),
             gains: GainSet = "tuned") -> dict[str, Any]:
    """The comparison's JSON document before its summaries: every episode, the margins, the
    gain sets (the laws ran at ``gains``: a set's name or a gain file); the summaries, the page
    and its findings are computed from it (:mod:`experiments.comparison_report`)."""
    from baselines.gains import gain_provenance
    from baselines.registry import NAMES

    omega, zeta = common_gains(gains)
    doc: dict[str, Any] = {
        "schema": ROBUSTNESS_SCHEMA,
        "statistics": "median: numpy.median; p90: linear 90th percentile (scipy.stats.quantile)"
                      "; failures +inf; intervals: scipy.stats.bootstrap, BCa, else percentile "
                      "(named per interval); summaries per reference, or of the per-episode "
                      f"ratio to {REFERENCE_LAW} (tuned) on the same plant and reference",
        "common_gains": {"omega": omega, "zeta": zeta, "why": COMMON_GAINS_WHY},
        "tuned_gains": {law: {"omega": gain_provenance(law, gains)["omega"],
                              "zeta": gain_provenance(law, gains)["zeta"]}
                        for law in NAMES if gain_provenance(law, gains)},
        "agents": list(agents),
        "delay_margin_s": dict(delays), "model_margin": {k: list(v) for k, v in models.items()},
        "conditions": [c.describe() for c in conditions],
        "references": [{"name": r.name, "family": r.family} for r in refs],
        "episodes": [episode_record(r, refs, agents) for r in results]}
    return doc


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote (``markdown``, ``json``, ``plot``) and the page's
    tables as text (what ``prs3 compare`` prints)."""

    paths: dict[str, Path]
    tables: str


def write_report(results: Sequence[EpisodeResult], conditions: Sequence[Condition],
                 refs: Sequence[NamedReference], delays: dict[str, float],
                 models: dict[str, tuple[float, float]], out_dir: str | Path,
                 agents: Sequence[str] = ("rl_agent",), gains: GainSet = "tuned") -> Report:
    """Write ``robustness.md``, ``robustness.json`` and ``robustness.png``. ``agents``: the
    table names of the agents among the policies (the findings compare each with its
    baseline). The summaries (every median's bootstrap interval) are computed once, for the
    JSON, the page and the printed tables alike."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc = document(results, conditions, refs, delays, models, agents, gains)
    rows, norms = summaries(doc), normalised(doc)
    doc.update(summaries_json(rows, norms))
    js = out / "robustness.json"
    js.write_text(json.dumps(doc, indent=1) + "\n")
    png = box_plot(doc, out / "robustness.png")
    md = out / "robustness.md"
    md.write_text(page(doc, png.name, rows, norms))
    return Report({"markdown": md, "json": js, "plot": png}, tables(doc, rows, norms))

