"""Reinforcement-learning agents (stable-baselines3) for the prs3 environments.

* :func:`train` (``prs3 train``): SAC, TD3 or PPO, optionally as residual RL on top of one of
  the classical controllers (``residual="paden_panja"``), with the settings of
  ``agents/configs/<algo>.toml``; it ends by writing a data-only agent file.
* :func:`load`: an agent file as a policy with the ``predict``/``reset`` interface of the
  baselines (observation normalisation and action scaling included); no argument loads the
  shipped pretrained agent. It reads data only (JSON and plain arrays) and runs the network in
  numpy: nothing is unpickled, and neither torch nor stable-baselines3 is needed.
* :func:`describe` (``prs3 agent FILE``): what an agent file holds, without building it.
* :func:`export_agent` (``prs3 agent export``): an old-format agent file or a training
  checkpoint as a data-only agent file (trusted input only: it unpickles its source).
* :func:`make_policy`: any policy from its name: a baseline, an agent file, ``module:callable``.

Importing the package is cheap: torch, stable-baselines3 and Gymnasium load only when a name
that needs them is first used.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "AgentError": "agents.agent_file", "LegacyAgentError": "agents.agent_file",
    "read_metadata": "agents.agent_file",
    "AgentPolicy": "agents.policy", "load": "agents.policy",
    "describe": "agents.describe",
    "ExportError": "agents.export", "export_agent": "agents.export",
    "export_model": "agents.export",
    "TrainingRecord": "agents.training", "load_config": "agents.training",
    "train": "agents.training",
    "ResidualAction": "agents.wrappers",
    "make_policy": "agents.resolve", "PolicySpec": "agents.resolve",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
