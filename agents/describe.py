"""What an agent file is, in words, without building its network (``prs3 agent FILE``).

:func:`describe` reads the file's metadata and checks its arrays (data only, as
:func:`agents.load` does), and returns a text: format, algorithm and policy class, network
architecture, action mapping, observation and normaliser, robot file, the training command and
its figures, the held-out evaluations recorded during training, where the file was exported
from, and the hashes of the file and of its weights. A file that :func:`agents.load` would
refuse is still described from its ``agent.json`` (when it has one), followed by why it is
refused.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.agent_file import (
    AGENT_SCHEMA,
    LEGACY_SCHEMA,
    AgentError,
    NetworkSpec,
    locate,
    read_agent_file,
    read_metadata,
)
from agents.network import POLICY_CLASSES
from agents.policy import check


@dataclass(frozen=True)
class Description:
    """The text of :func:`describe`; whether :func:`agents.load` accepts the file (every check
    of ``load``: format, arrays, hash, robot file, layout, action mapping); ``problem``: why
    not."""

    text: str
    loadable: bool
    problem: str | None


def _network_line(net: NetworkSpec) -> str:
    sizes = " -> ".join(str(n) for n in (net.obs_dim, *net.net_arch, net.action_dim))
    head = POLICY_CLASSES[net.algo].head.value
    return (f"network:     {sizes}, {net.activation} ({net.n_parameters:,} parameters); "
            f"action = {head} [{min(net.action_low):g}, {max(net.action_high):g}]")


def _action_line(meta: dict[str, Any]) -> str:
    scale = meta.get("action_scale")
    if meta.get("residual"):
        return (f"action:      residual RL: {meta['residual']}(obs) + {scale} V x a "
                "(a in [-1, 1] per slider)")
    return f"action:      volts = {scale} V x a (a in [-1, 1] per slider)"


def _training_lines(meta: dict[str, Any]) -> list[str]:
    lines = []
    if meta.get("command"):
        lines.append(f"trained by:  {meta['command']}")
    facts = []
    if "timesteps" in meta:
        facts.append(f"{meta['timesteps']:,} environment steps")
    if "seed" in meta:
        facts.append(f"seed {meta['seed']}")
    if "n_envs" in meta:
        facts.append(f"{meta['n_envs']} environments")
    if isinstance(meta.get("wall_time_s"), int | float):
        facts.append(f"{meta['wall_time_s'] / 60:.1f} min")
    if isinstance(meta.get("steps_per_s"), int | float):
        facts.append(f"{meta['steps_per_s']:.0f} steps/s")
    if facts:
        lines.append("training:    " + ", ".join(facts))
    hyper = (meta.get("config") or {}).get("hyperparameters") if isinstance(
        meta.get("config"), dict) else None
    if isinstance(hyper, dict) and hyper:
        lines.append("hyperparams: " + ", ".join(f"{k}={v}" for k, v in hyper.items()))
    evals = meta.get("evaluations")
    if isinstance(evals, list) and evals:
        lines.append("held-out evaluations during training (return, reward units):")
        lines += [f"  step {e.get('timesteps'):>9}: {e.get('mean_return'):10.2f} +- "
                  f"{e.get('std_return'):.2f} over episodes of {e.get('mean_episode_steps'):.0f}"
                  " steps" for e in evals if isinstance(e, dict)]
    return lines


def describe(path: str | Path) -> Description:
    """Describe an agent file (see the module doc); raises :class:`AgentError` only when not
    even its metadata can be read."""
    path = locate(path)
    meta = read_metadata(path)
    raw = path.read_bytes()
    lines = [f"agent file:  {path} ({len(raw) / 1e3:.1f} kB, sha256 "
             f"{hashlib.sha256(raw).hexdigest()})"]
    schema = meta.get("schema")
    problem: str | None = None
    net: NetworkSpec | None = None
    try:
        agent = read_agent_file(path)
        net = agent.network
        check(agent)
    except AgentError as exc:
        problem = str(exc)
    kind = {AGENT_SCHEMA: "data only: JSON metadata and plain arrays",
            LEGACY_SCHEMA: "OLD format: its model.zip holds pickled Python objects"}.get(
        str(schema), "unknown")
    lines.append(f"format:      {schema} ({kind})")
    lines.append(f"name:        {meta.get('name')}; algorithm {meta.get('algo')}"
                 + (f" ({net.policy_class})" if net else ""))
    if net is not None:
        lines.append(_network_line(net))
    lines.append(_action_line(meta))
    layout = meta.get("obs_layout")
    if isinstance(layout, dict):
        fields = layout.get("fields") or []
        size = sum(f.get("size", 0) for f in fields if isinstance(f, dict))
        lines.append(f"observation: {size} values in {len(fields)} fields, reference preview "
                     f"{layout.get('preview')} steps ahead; environment {meta.get('env_id')}")
    norm = meta.get("obs_normalizer")
    if isinstance(norm, dict):
        lines.append(f"normaliser:  {norm.get('kind')}, clip_obs {norm.get('clip_obs')}, "
                     f"epsilon {norm.get('epsilon')}")
    robot = meta.get("robot")
    name = next((line.split("=", 1)[1].strip().strip('"') for line in str(robot).splitlines()
                 if line.startswith("name =")), "?")
    lines.append(f"robot:       {name} (robot file sha256 {meta.get('robot_hash')})")
    lines += _training_lines(meta)
    exported = meta.get("exported")
    if isinstance(exported, dict):
        lines.append("exported:    " + ", ".join(f"{k} {v}" for k, v in exported.items()))
    if meta.get("weights_sha256"):
        status = "checked" if problem is None else "NOT checked"
        lines.append(f"weights:     sha256 {meta['weights_sha256']} ({status})")
    if problem is not None:
        lines.append(f"REFUSED by agents.load: {problem}")
    return Description("\n".join(lines), problem is None, problem)
