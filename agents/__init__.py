"""Reinforcement-learning agents (stable-baselines3) for the prs3 environments.

* :func:`train` (``prs3 train``): SAC, TD3 or PPO, optionally as residual RL on top of one of
  the classical controllers (``residual="paden_panja"``), with the settings of
  ``agents/configs/<algo>.toml``.
* :func:`load`: an agent file as a policy with the ``predict``/``reset`` interface of the
  baselines (observation normalisation and action scaling included); no argument loads the
  shipped pretrained agent.
"""

from agents.policy import AgentError, AgentPolicy, load, save_agent
from agents.training import TrainingRecord, load_config, train
from agents.wrappers import ResidualAction, VoltageAction

__all__ = ["AgentError", "AgentPolicy", "ResidualAction", "TrainingRecord", "VoltageAction",
           "load", "load_config", "save_agent", "train"]
