"""The standard comparison: every law (and any policy) on the robustness protocol, with spreads
and margins.

:func:`run_protocol` runs each policy on every (condition, reference) pair of the protocol's
``eval`` set (:mod:`experiments.protocol`); :func:`summarize` gives per policy and task family
the median, 90th percentile and worst of the RMS slider error (the encoders', as the paper
measures it), of the platform's heave and tilt errors (the true pose), the failure rate, the
effort, its period-to-period change (chatter) and the time in saturation, with bootstrap
intervals (:mod:`experiments.statistics`; a failed episode counts as an infinite error).
:func:`delay_margin` and :func:`model_margin` measure on the nominal condition how much loop
delay and how much model error each law stands. :func:`report` writes it all as markdown,
JSON and box plots.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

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
from experiments.statistics import Spread, fmt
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
                 ray_address: str | None = None, progress: bool = False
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


def _tilt_deg(r: EpisodeResult) -> float:
    if r.metrics["failure"]:
        return math.inf
    return float(np.hypot(r.metrics["roll_rms_deg"], r.metrics["pitch_rms_deg"]) / math.sqrt(2))


@dataclass(frozen=True)
class LawSummary:
    """One policy's figures over a task family's episodes of the protocol."""

    policy: str
    family: str
    episodes: int
    failures: int
    rms_joint_m: Spread
    heave_mm: Spread
    tilt_deg: Spread
    effort_v: float            # median RMS voltage
    chatter_v: float           # median RMS period-to-period voltage change
    saturation: float          # median fraction of periods with a saturated DAC channel

    @property
    def failure_rate(self) -> float:
        return self.failures / self.episodes

    def to_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "family": self.family, "episodes": self.episodes,
                "failures": self.failures, "rms_joint_m": self.rms_joint_m.to_dict(),
                "heave_mm": self.heave_mm.to_dict(), "tilt_deg": self.tilt_deg.to_dict(),
                "effort_rms_v": self.effort_v, "effort_change_rms_v": self.chatter_v,
                "saturation_fraction": self.saturation}


def family_of(task_name: str, refs: Sequence[NamedReference]) -> str:
    """The task family of a protocol task ``condition/reference``."""
    ref = task_name.split("/", 1)[1]
    return next(r.family for r in refs if r.name == ref)


def summarize(results: Sequence[EpisodeResult], refs: Sequence[NamedReference]
              ) -> list[LawSummary]:
    """Per policy and task family, in the order the policies first appear."""
    out = []
    order = list(dict.fromkeys(r.policy for r in results))
    for family in FAMILIES:
        for k, name in enumerate(order):
            rs = [r for r in results if r.policy == name and family_of(r.task, refs) == family]
            if not rs:
                continue
            ok = [r for r in rs if not r.metrics["failure"]] or rs
            heave = [math.inf if r.metrics["failure"] else r.metrics["heave_rms_mm"]
                     for r in rs]
            out.append(LawSummary(
                name, family, len(rs), sum(1 for r in rs if r.metrics["failure"]),
                Spread.of([_rms_joint(r) for r in rs], seed=k),
                Spread.of(heave, seed=k), Spread.of([_tilt_deg(r) for r in rs], seed=k),
                float(np.median([r.metrics["effort_rms_v"] for r in ok])),
                float(np.median([r.metrics["effort_change_rms_v"] for r in ok])),
                float(np.median([r.metrics["saturation_fraction"] for r in ok]))))
    return out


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
    latency = int(math.floor(total_delay / params.control_period + 1e-9))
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


def delay_margin(policies: Sequence[PolicySpec], workers: int | None = None
                 ) -> dict[str, float]:
    """Per policy: the largest total loop delay [s] of :data:`DELAYS` up to which every delay
    is stable on the nominal condition (against its run at the nominal 5 ms)."""
    delay_tasks = [_margin_task(f"delay_{1e3 * d:.1f}ms", d) for d in DELAYS]
    nominal_task = _margin_task("delay_nominal")
    results = run_comparison(list(policies), [nominal_task] + delay_tasks, workers=workers,
                             keep_traces=False, progress=False)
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
    gains: str = "tuned"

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


def model_margin(controllers: Sequence[str], gains: str = "tuned",
                 workers: int | None = None) -> dict[str, tuple[float, float]]:
    """Per baseline: the range of factors on all its model's parameters (of
    :data:`MODEL_SCALES_DOWN` and :data:`MODEL_SCALES_UP`) over which it stays stable on the
    nominal condition; (1, 1) if even the first step fails."""
    task = _margin_task("model_error")
    scales = (1.0,) + MODEL_SCALES_DOWN + MODEL_SCALES_UP
    specs = [ScaledModelPolicy(c, s, gains) for c in controllers for s in scales]
    results = run_comparison(specs, [task], workers=workers, keep_traces=False,
                             progress=False)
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

def tables(summaries: Sequence[LawSummary], delays: dict[str, float],
           models: dict[str, tuple[float, float]]) -> str:
    """Markdown tables, one per task family."""
    out = []
    for family in FAMILIES:
        rows = [s for s in summaries if s.family == family]
        if not rows:
            continue
        n = rows[0].episodes
        out += [f"### {family.replace('_', ' ')} ({n} episode{'s' if n > 1 else ''} per policy)",
                "",
                "| policy | RMS slider error [mm]: median [95 % CI] | p90 | worst | heave p90 "
                "[mm] | tilt p90 [deg] | failures | effort [V] | chatter [V] | saturated | "
                "delay margin [ms] | model margin |",
                "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
                " --- |"]
        for s in sorted(rows, key=lambda r: (r.failures, r.rms_joint_m.median)):
            d = delays.get(s.policy)
            m = models.get(s.policy)
            out.append(
                f"| {s.policy} | {s.rms_joint_m.text(1e3)} | {fmt(s.rms_joint_m.p90, 1e3)} | "
                f"{fmt(s.rms_joint_m.worst, 1e3)} | {fmt(s.heave_mm.p90)} | "
                f"{fmt(s.tilt_deg.p90, digits=3)} | {s.failures}/{s.episodes} | "
                f"{s.effort_v:.3f} | {s.chatter_v:.3f} | {100 * s.saturation:.1f} % | "
                + ("-" if d is None else ("< 0" if d < 0 else f"{1e3 * d:.1f}")) + " | "
                + ("-" if m is None else f"x{m[0]:g}-x{m[1]:g}") + " |")
        out.append("")
    return "\n".join(out)


def box_plot(results: Sequence[EpisodeResult], refs: Sequence[NamedReference],
             path: Path) -> Path:
    """Box plots of the RMS slider error per policy, one panel per task family (failures
    drawn at the top as crosses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = list(dict.fromkeys(r.policy for r in results))
    fig, axes = plt.subplots(1, len(FAMILIES), figsize=(7 * len(FAMILIES), 5), squeeze=False)
    for ax, family in zip(axes[0], FAMILIES, strict=True):
        data, fails = [], []
        for name in order:
            vals = [_rms_joint(r) * 1e3 for r in results
                    if r.policy == name and family_of(r.task, refs) == family]
            data.append([v for v in vals if np.isfinite(v)] or [np.nan])
            fails.append(sum(1 for v in vals if not np.isfinite(v)))
        ax.boxplot(data, orientation="horizontal", tick_labels=order, whis=(0, 100))
        top = max((max(d) for d in data if np.isfinite(np.nanmax(d))), default=1.0)
        for k, n in enumerate(fails):
            if n:
                ax.plot([top * 1.5] * 1, [k + 1], "rx")
                ax.annotate(f"{n} failed", (top * 1.5, k + 1), fontsize=7)
        ax.set_xscale("log")
        ax.set_xlabel("RMS slider error [mm] (log scale)")
        ax.set_title(family.replace("_", " "))
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle("The robustness protocol: every eval plant, loop and reference")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def paired_ratio(results: Sequence[EpisodeResult], refs: Sequence[NamedReference], a: str,
                 b: str, family: str) -> Spread | None:
    """Per episode (the same condition and reference), policy ``a``'s RMS slider error over
    ``b``'s: a paired comparison, with its spread; None if either is missing."""
    def by_task(name: str) -> dict[str, float]:
        return {r.task: _rms_joint(r) for r in results
                if r.policy == name and family_of(r.task, refs) == family}

    ea, eb = by_task(a), by_task(b)
    common = sorted(set(ea) & set(eb))
    if not common:
        return None
    ratios = [ea[t] / eb[t] if np.isfinite(ea[t]) and np.isfinite(eb[t]) else math.inf
              for t in common]
    return Spread.of(ratios)


def _overlap(x: Spread, y: Spread) -> bool:
    return x.median_ci[0] <= y.median_ci[1] and y.median_ci[0] <= x.median_ci[1]


def findings(summaries: Sequence[LawSummary], results: Sequence[EpisodeResult],
             refs: Sequence[NamedReference], delays: dict[str, float],
             models: dict[str, tuple[float, float]], agents: Sequence[str] = ("rl_agent",),
             baseline: str = "paden_panja") -> str:
    """What the tables show, in sentences computed from them: the best law on each axis (with
    the laws whose interval overlaps the best's), the paper's ranking, and each agent (by table
    name) against ``baseline``."""
    lines = ["## What it shows", ""]
    laws = [s for s in summaries if s.policy not in agents]
    for family in FAMILIES:
        rows = [s for s in laws if s.family == family and s.failures == 0]
        if not rows:
            continue
        best = min(rows, key=lambda r: r.rms_joint_m.median)
        tied = [r.policy for r in rows if r is not best and _overlap(r.rms_joint_m,
                                                                      best.rms_joint_m)]
        calm = min(rows, key=lambda r: r.chatter_v)
        lines.append(
            f"* **Accuracy, {family.replace('_', ' ')}**: `{best.policy}`, median "
            f"{best.rms_joint_m.text(1e3)} mm" + (
                f"; within its 95 % interval: {', '.join(f'`{t}`' for t in tied)}" if tied
                else "; no other law's interval overlaps it") +
            f". **Effort**: the calmest command is `{calm.policy}`'s "
            f"({calm.chatter_v:.3f} V RMS period-to-period change).")
    if delays:
        law_delays = {k: v for k, v in delays.items() if k not in agents}
        top = max(law_delays.values())
        most = [k for k, v in law_delays.items() if v == top]
        least = min(law_delays, key=lambda k: law_delays[k])
        lines.append(f"* **Robustness to loop delay**: {', '.join(f'`{k}`' for k in most)} "
                     f"({1e3 * top:.1f} ms of total delay); the least, `{least}` "
                     f"({1e3 * law_delays[least]:.1f} ms).")
    if models:
        widest = max(models, key=lambda k: models[k][1] / models[k][0])
        narrowest = min(models, key=lambda k: models[k][1] / models[k][0])
        lines.append(f"* **Robustness to model error**: `{widest}` stands its model's every "
                     f"parameter scaled x{models[widest][0]:g}-x{models[widest][1]:g}; "
                     f"`{narrowest}` only x{models[narrowest][0]:g}-x{models[narrowest][1]:g}.")
    ratio = paired_ratio(results, refs, "inverse_dynamics_tracking", "paden_panja", "tracking")
    if ratio is not None:
        lo, hi = ratio.median_ci
        verdict = ("appears" if lo > 1.5 else "appears weakly" if lo > 1.0 else
                   "does not appear: inverse dynamics tracks better" if hi < 1.0 else
                   "does not appear: the two are not distinguishable")
        lines.append(f"* **The paper's tracking ranking** (passivity ahead of inverse dynamics, "
                     f"about 3x in Table 6) {verdict} on this robot: inverse dynamics' error over "
                     f"Paden-Panja's, paired per episode, median {ratio.median:.2f} "
                     f"[{lo:.2f}, {hi:.2f}].")
    for agent in agents:
        if not any(s.policy == agent for s in summaries):
            continue
        for family in FAMILIES:
            mine = next((s for s in summaries if s.policy == agent and s.family == family), None)
            base = next((s for s in summaries if s.policy == baseline and s.family == family),
                        None)
            if mine is None or base is None:
                continue
            pr = paired_ratio(results, refs, agent, baseline, family)
            assert pr is not None
            lines.append(
                f"* **`{agent}`, {family.replace('_', ' ')}**: {mine.failures} failures in "
                f"{mine.episodes} episodes; median {mine.rms_joint_m.text(1e3)} mm against "
                f"`{baseline}`'s {base.rms_joint_m.text(1e3)} mm, p90 "
                f"{fmt(mine.rms_joint_m.p90, 1e3)} against {fmt(base.rms_joint_m.p90, 1e3)}; "
                f"its error over its baseline's, paired per episode: median {pr.median:.2f} "
                f"[{pr.median_ci[0]:.2f}, {pr.median_ci[1]:.2f}], worst {fmt(pr.worst)}; "
                f"chatter {mine.chatter_v:.3f} V against {base.chatter_v:.3f} V.")
        if agent in delays:
            lines.append(f"  Its delay margin: {1e3 * delays[agent]:.1f} ms (`{baseline}`: "
                         f"{1e3 * delays.get(baseline, math.nan):.1f} ms).")
    return "\n".join(lines) + "\n"


def report(results: Sequence[EpisodeResult], conditions: Sequence[Condition],
           refs: Sequence[NamedReference], delays: dict[str, float],
           models: dict[str, tuple[float, float]], out_dir: str | Path,
           agents: Sequence[str] = ("rl_agent",)) -> dict[str, Path]:
    """Write ``robustness.md``, ``robustness.json`` and ``robustness.png``; their paths.
    ``agents``: the table names of the agents among the policies (the findings compare each
    with its baseline)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summaries = summarize(results, refs)
    png = box_plot(results, refs, out / "robustness.png")
    cond_rows = "\n".join(
        f"| {c.name} | {c.seed} | {c.payload_kg:.2f} | {c.friction_scale:.2f} | "
        f"{c.gain_scale:.3f} | {1e3 * c.compute_delay_s:.2f} | {c.sensor_noise_counts:.2f} |"
        for c in conditions)
    text = "\n".join([
        "# The robustness protocol", "",
        "Every policy on every eval plant x reference (`experiments/protocol.py`: the "
        "distribution, the disjoint train and eval sets); errors are the encoders' RMS slider "
        "errors (root mean square over the three sliders), heave and tilt the true platform's; "
        "a failed episode counts as an infinite error. Delay margin: the largest total loop "
        "delay (computation delay plus whole periods) up to which the law stays stable on the "
        "nominal plant; model margin: the range of factors on every parameter of its model "
        "over which it does.", "",
        tables(summaries, delays, models), f"![box plots]({png.name})", "",
        findings(summaries, results, refs, delays, models, agents), "",
        "## The eval conditions", "",
        "| condition | seed | payload [kg] | friction | gain | delay [ms] | noise [counts] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |", cond_rows, "",
        "References: " + ", ".join(f"`{r.name}` ({r.family})" for r in refs) + ".", ""])
    md = out / "robustness.md"
    md.write_text(text)
    js = out / "robustness.json"
    js.write_text(json.dumps({
        "summaries": [s.to_dict() for s in summaries],
        "delay_margin_s": delays, "model_margin": {k: list(v) for k, v in models.items()},
        "conditions": [c.describe() for c in conditions],
        "references": [{"name": r.name, "family": r.family} for r in refs],
        "episodes": [{"policy": r.policy, "task": r.task, "rms_joint_m": _rms_joint(r)
                      if np.isfinite(_rms_joint(r)) else None,
                      "failure": r.metrics["failure"]} for r in results]}, indent=1) + "\n")
    return {"markdown": md, "json": js, "plot": png}
