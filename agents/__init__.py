"""Reinforcement-learning agents (stable-baselines3) for the prs3 environments.

Training, residual RL on top of the baselines and saved agents that load as policies land with the
issue that builds them.
"""
