"""What the classical controllers command about the gravity hold, and what random actions do.

``python -m experiments.action_span`` measures, on the simulator:

1. **span**: the nine baselines (:data:`baselines.NAMES`, tuned gains) on plants and loops of
   the protocol's ``train`` set (:mod:`experiments.protocol`: robots as built, payloads,
   friction, amplifier gains, delays, encoder noise) and on its tracking and point-to-point
   references: the deviation of their commanded volts from the gravity hold at the observed
   state, ``|volts - G(q, pose) / force_per_volt|`` [V], every slider of every step pooled;
   its percentiles, and the 99.9th rounded up to a tenth of a volt: the normalised action's
   default ``action_span`` (:data:`prs3_env.action.NORMALIZED_SPAN`).
2. **survival**: uniform random normalised actions on ``PRS3-TrackNormalized-v0`` (30 seeds),
   at the measured span and at the former 1.5 V: the median number of steps before a failure
   (an episode that reaches its end counts its length).
3. **spread**: each observation field's standard deviation as stored (pooled over its
   components and steps) under Paden-Panja on the default tracking task and under uniform
   random normalised actions: what :class:`~prs3_env.observation.ObsLayout`'s scales aim at
   order one for.

Writes ``docs/results/action_span.json`` (``--out`` another folder; schema
:data:`~experiments.results_schema.ACTION_SPAN`: volts in ``_v`` keys, survival in steps, the
spreads dimensionless as the observation stores them) and prints the figures
(:func:`printout`).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from numpy.typing import NDArray

import baselines
from experiments.protocol import draw_conditions, references
from experiments.results_schema import ACTION_SPAN, require
from prs3_env.action import NormalizedAction
from prs3_env.envs.vector import PRS3TrackVectorEnv, PRS3VectorEnv
from prs3_env.observation import ObsLayout

#: no autoreset: an evaluation steps the episodes still running, none past its end
DISABLED = AutoresetMode.DISABLED

PERCENTILES = (50.0, 90.0, 99.0, 99.9, 100.0)
FORMER_SPAN = 1.5  # V: the normalised action's span before this measurement


def baseline_deviations(conditions: int = 3, refs_per_family: int = 2,
                        duration: float = 4.0) -> NDArray[np.float64]:
    """|commanded volts - gravity hold| [V] of every baseline, slider and step (pooled), on
    ``conditions`` plants of the ``train`` set and its references (the tracking ones cut to
    ``duration`` seconds)."""
    pooled: list[NDArray] = []
    refs = references("train", refs_per_family, duration=duration)
    for cond in draw_conditions("train", conditions):
        for family in ("tracking", "point_to_point"):
            fam_refs = [r.reference for r in refs if r.family == family]
            jobs = [(name, ref) for name in baselines.NAMES for ref in fam_refs]
            venv = PRS3VectorEnv(len(jobs), reference=[ref for _, ref in jobs],
                                 **cond.env_kwargs(), threads=1, autoreset_mode=DISABLED)
            params = venv.params
            hold_map = NormalizedAction(params, venv.obs_layout)
            policies = [baselines.make(name, params=params, layout=venv.obs_layout)
                        for name, _ in jobs]
            obs, _ = venv.reset(seed=[cond.seed or 0] * len(jobs),
                                options={"perturbation": [cond.perturbation()] * len(jobs)})
            running = np.ones(len(jobs), dtype=bool)
            desired = np.zeros((len(jobs), 3))
            while running.any():
                live = np.flatnonzero(running)
                for i in live.tolist():
                    desired[i] = policies[i].predict(obs[i])[0]
                hold = hold_map.hold(obs[live])
                pooled.append(np.abs(desired[live] - hold).ravel())
                obs, _, terminated, truncated, _ = venv.step(desired, active=running)
                running &= ~(terminated | truncated)
            venv.close()
    return np.concatenate(pooled)


def random_survival(span: float, episodes: int = 30) -> list[int]:
    """Steps survived by uniform random normalised actions at ``span`` [V] on the default
    tracking task, one episode per seed 0..episodes-1."""
    venv = PRS3TrackVectorEnv(episodes, action_scale="normalized", action_span=span,
                              threads=1, autoreset_mode=DISABLED)
    venv.reset(seed=list(range(episodes)))
    rng = np.random.default_rng(12345)
    running = np.ones(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=int)
    while running.any():
        _, _, terminated, truncated, _ = venv.step(rng.uniform(-1.0, 1.0, (episodes, 3)),
                                                   active=running)
        steps[running] += 1
        running &= ~(terminated | truncated)
    venv.close()
    return steps.tolist()


def field_spreads(layout_obs: list[NDArray], layout: ObsLayout) -> dict[str, float]:
    """Standard deviation of each field's stored values, pooled over components and steps."""
    obs = np.concatenate(layout_obs)
    return {f.name: float(np.std(obs[:, f.slice])) for f in layout.fields}


def spreads(span: float, episodes: int = 8) -> dict[str, dict[str, float]]:
    """Fields' stored spreads under Paden-Panja (default tracking task, volts) and under
    uniform random normalised actions (the same task, ``span`` [V], also the layout's),
    ``episodes`` seeds."""
    out: dict[str, dict[str, float]] = {}
    for label in ("paden_panja", "random"):
        normalized = label == "random"
        venv = PRS3TrackVectorEnv(episodes,
                                  action_scale="normalized" if normalized else "volts",
                                  action_span=span, threads=1, autoreset_mode=DISABLED)
        policy = None if normalized else baselines.make("paden_panja", params=venv.params,
                                                         layout=venv.obs_layout)
        obs, _ = venv.reset(seed=list(range(episodes)))
        rng = np.random.default_rng(7)
        running = np.ones(episodes, dtype=bool)
        seen = [obs]
        while running.any():
            if policy is None:
                action = rng.uniform(-1.0, 1.0, (episodes, 3))
            else:
                action = policy.predict(obs)[0].astype(float)
            obs, _, terminated, truncated, _ = venv.step(action, active=running)
            seen.append(obs[running])
            running &= ~(terminated | truncated)
        out[label] = field_spreads(seen, venv.obs_layout)
        venv.close()
    return out


def measure(conditions: int = 3, refs_per_family: int = 2,
            duration: float = 4.0) -> dict[str, Any]:
    """Every figure of the module docstring, as written to ``action_span.json``: the
    baselines' deviation from the hold (its samples and their percentiles [V]), the span [V],
    random actions' survival per span [steps] and the fields' spreads (dimensionless)."""
    dev = baseline_deviations(conditions, refs_per_family, duration)
    pct = {f"p{p:g}": float(np.percentile(dev, p)) for p in PERCENTILES}
    span = math.ceil(pct["p99.9"] * 10.0 - 1e-9) / 10.0
    survival = [(s, random_survival(s)) for s in (span, FORMER_SPAN)]
    return {
        "schema": ACTION_SPAN,
        "command": "python -m experiments.action_span",
        "deviation": {"samples": int(dev.size), "conditions": conditions,
                      "references_per_family": refs_per_family,
                      "tracking_duration_s": duration, "percentiles_v": pct},
        "span_v": span,
        "random_survival": [{"span_v": s, "median_steps": float(np.median(v)),
                             "episode_steps": v} for s, v in survival],
        "spread": spreads(span),
    }


def printout(doc: dict[str, Any]) -> str:
    """The figures of a :data:`~experiments.results_schema.ACTION_SPAN` document as printed
    (volts and steps); :class:`~experiments.results_schema.SchemaError` for another."""
    require(doc, ACTION_SPAN)
    d = doc["deviation"]
    lines = [f"baselines' |volts - hold| over {d['samples']} samples: "
             + ", ".join(f"{k} {v:.3f} V" for k, v in d["percentiles_v"].items()),
             f"span: {doc['span_v']} V"]
    lines += [f"random actions at {r['span_v']:g} V: median survival {r['median_steps']:g} steps"
              for r in doc["random_survival"]]
    lines += ["| field | std, Paden-Panja | std, random actions |", "| --- | --- | --- |"]
    lines += [f"| `{name}` | {value:.3g} | {doc['spread']['random'][name]:.3g} |"
              for name, value in doc["spread"]["paden_panja"].items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/action_span"),
                        help="output folder (default: %(default)s; the committed copy: "
                             "docs/results)")
    parser.add_argument("--conditions", type=int, default=3)
    parser.add_argument("--refs", type=int, default=2)
    args = parser.parse_args(argv)
    doc = measure(args.conditions, args.refs)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "action_span.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(printout(doc))


if __name__ == "__main__":
    main()
