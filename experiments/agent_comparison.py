"""The shipped RL agent beside the nine classical controllers, on references it never saw.

    python -m experiments.agent_comparison [--agent FILE] [--out docs/results]

Held-out references: the standard Fig. 7-like tracking motion (training only ever used random
smooth references) and three random smooth references drawn with seeds far from the training
and evaluation seeds, each one episode on the nominal robot as built. Every law runs at its
tuned gains and at the comparison's common (w, zeta). Writes ``agents.md`` (the table, computed
from the episodes) and ``agents.json`` (every episode) in the output folder.

The references differ in difficulty, so no figure pools their errors: each cell is one
episode's error, and across references the page summarises the per-episode ratio to
Paden-Panja (tuned) on the same reference (its median with a bootstrap interval).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

import baselines
from experiments.comparison_report import REFERENCE_LAW, seed_of
from experiments.harness import Task, evaluate, run_comparison
from experiments.results_schema import AGENT_COMPARISON
from experiments.standard import tracking_reference
from experiments.statistics import INTERVAL_LEGEND, Spread, from_json, paired_ratios
from prs3_env.envs.track_v0 import random_training_reference
from prs3_env.robot.params import RobotParams

HELD_OUT_SEEDS = (2_000_001, 2_000_002, 2_000_003)


def held_out_tasks(params: RobotParams) -> list[Task]:
    tasks = [Task("fig7_like", "PRS3-Track-v0", tracking_reference(params))]
    for s in HELD_OUT_SEEDS:
        ref = random_training_reference(params, np.random.default_rng(s))
        tasks.append(Task(f"random_{s}", "PRS3-Track-v0", ref, seed=s))
    return tasks


class _AgentFactory:
    """Picklable ``(params, layout) -> policy`` for an agent file, named ``rl_agent`` in the
    tables (worker processes load the file themselves)."""

    def __init__(self, path: str | None) -> None:
        self.path = path
        self.__name__ = "rl_agent"

    def __call__(self, params, layout):
        import agents

        return agents.load(self.path)


def compare(agent: str | None = None, workers: int | None = None) -> dict[str, Any]:
    """Every law (tuned and at the common gains) and the agent on the held-out tasks: the
    JSON document (one record per episode, RMS slider error in metres, ``"inf"`` if failed)."""
    from experiments.robustness import COMMON_SUFFIX, common_gain_policies, common_gains

    params = RobotParams.default()
    tasks = held_out_tasks(params)
    specs = list(baselines.NAMES) + common_gain_policies(baselines.NAMES)
    results = run_comparison(specs, tasks, workers=workers, keep_traces=False, progress=False)
    results += [evaluate(_AgentFactory(agent), t, keep_trace=False) for t in tasks]
    episodes = []
    for r in results:
        common = r.policy.endswith(COMMON_SUFFIX)
        err = math.inf if r.metrics["failure"] else \
            float(np.sqrt(np.mean(np.square(r.metrics["rms_error_m"]))))
        episodes.append({"policy": r.policy[:-len(COMMON_SUFFIX)] if common else r.policy,
                         "gains": "common" if common else
                         ("agent" if r.policy == "rl_agent" else "tuned"),
                         "reference": r.task, "failure": r.metrics["failure"],
                         "rms_joint_m": "inf" if err == math.inf else err})
    omega, zeta = common_gains()
    return {"schema": AGENT_COMPARISON, "references": [t.name for t in tasks],
            "common_gains": {"omega": omega, "zeta": zeta}, "episodes": episodes}


def _error(doc: dict[str, Any], policy: str, gains: str, reference: str) -> float:
    (e,) = [e for e in doc["episodes"] if e["policy"] == policy and e["gains"] == gains
            and e["reference"] == reference]
    return from_json(e["rms_joint_m"])


def ratio_to_reference_law(doc: dict[str, Any], policy: str, gains: str) -> Spread:
    """Per held-out reference, the policy's error over Paden-Panja's (tuned) on it."""
    refs = doc["references"]
    return Spread.of(paired_ratios([_error(doc, policy, gains, r) for r in refs],
                                   [_error(doc, REFERENCE_LAW, "tuned", r) for r in refs]),
                     seed=seed_of(policy, gains, "held_out"))


def table(doc: dict[str, Any]) -> str:
    """Markdown: one row per policy and gain set, one column per reference (one episode's
    RMS slider error [mm] each), and the ratio to Paden-Panja across the references."""
    refs = doc["references"]
    order = list(dict.fromkeys((e["policy"], e["gains"]) for e in doc["episodes"]))
    policies = list(dict.fromkeys(p for p, _ in order))
    rows = sorted(order, key=lambda pg: (policies.index(pg[0]), pg[1] == "common"))
    n = len(refs)
    lines = ["| policy | gains | " + " | ".join(f"`{r}` [mm]" for r in refs) +
             f" | error / `{REFERENCE_LAW}` (tuned) per reference: median [95 % CI], n = {n} |",
             "| --- | --- |" + " ---: |" * n + " --- |"]
    for policy, gains in rows:
        vals = [_error(doc, policy, gains, r) for r in refs]
        lines.append(f"| {policy} | {gains} | " + " | ".join(
            "fail" if not math.isfinite(v) else f"{1e3 * v:.3f}" for v in vals) +
            f" | {ratio_to_reference_law(doc, policy, gains).text(digits=3)} |")
    return "\n".join(lines)


def page(doc: dict[str, Any], meta: dict[str, Any]) -> str:
    """The page of a comparison document and the agent's metadata."""
    c = doc["common_gains"]
    agent = ratio_to_reference_law(doc, "rl_agent", "agent")
    best_law = min((pg for pg in dict.fromkeys((e["policy"], e["gains"])
                                               for e in doc["episodes"]) if pg[1] != "agent"),
                   key=lambda pg: ratio_to_reference_law(doc, *pg).median)
    best = ratio_to_reference_law(doc, *best_law)
    return (f"# The RL agent beside the classical controllers\n\n"
            f"Agent: `{meta['name']}` ({meta['algo']}, residual on {meta['residual']} with "
            f"+-{meta['action_scale']} V), {meta['timesteps']} steps, seed {meta['seed']}, "
            f"{meta['wall_time_s'] / 60:.1f} min of training at {meta['steps_per_s']:.0f} "
            f"environment steps/s on this 2-core machine; command: `{meta.get('command')}`."
            f"\n\nRMS slider error [mm] (root mean square over the three sliders) of one "
            f"episode on the nominal robot as built per reference the agent never saw in "
            f"training (`python -m experiments.agent_comparison`; episodes in `agents.json`). "
            f"Every law at its tuned gains and at the common gains w = {c['omega']:.2f} rad/s, "
            f"zeta = {c['zeta']:g} (Paden-Panja's tuned pair, "
            f"[robustness.md](robustness.md)). The references differ in difficulty, so the "
            f"last column summarises the ratio to Paden-Panja (tuned) on the same reference, "
            f"not a pool of errors; {INTERVAL_LEGEND}.\n\n{table(doc)}\n\n"
            f"The agent's error over Paden-Panja's, per reference: median "
            f"{agent.text(digits=3)} (worst {agent.worst:.3f}); the best law, `{best_law[0]}` "
            f"at {best_law[1]} gains: {best.text(digits=3)}.\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", help="agent file (default: the shipped pretrained agent)")
    parser.add_argument("--out", default="results/agents",
                        help="output folder (default: %(default)s; the committed copy: "
                             "docs/results)")
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args(argv)
    doc = compare(args.agent, args.workers)
    import agents

    meta = agents.load(args.agent).meta
    doc["agent"] = {k: meta.get(k) for k in ("name", "algo", "residual", "action_scale",
                                              "timesteps", "seed", "wall_time_s",
                                              "steps_per_s", "command")}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "agents.json").write_text(json.dumps(doc, indent=1) + "\n")
    text = page(doc, doc["agent"])
    (out / "agents.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
