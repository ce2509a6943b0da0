"""Classical controllers of Valles et al. (2012) as policies (passivity-based and inverse dynamics).

The controllers land with the issue that builds them; they will share the policy interface of the
RL agents (``predict(observation, state, episode_start, deterministic) -> (action, state)``).
"""
