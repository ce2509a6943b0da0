"""Compile every kernel the kit's commands call, once: ``python -m experiments.warm_kernels``
(``make venv`` runs it, so that no later command stops to compile).

numba compiles a kernel on its first call with each set of argument types and caches it beside
its module (:mod:`prs3_env.robot.compiled`). This makes the calls the commands make: the
environments' step and reset (single, normalised and vector), and short episodes of the
harness's tracking task, with and without sensor noise, with two controllers (the dynamic
model's terms, the step that measures apart), which ``prs3 compare`` otherwise compiled in its
first seconds, with no output for as long (17 s on 18 December 2026).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym

import prs3_env  # noqa: F401 - registers the environments
from experiments.harness import evaluate_many
from experiments.standard import standard_tasks

#: the controllers of the short episodes: one with the model's gravity, one with its terms
CONTROLLERS = ("pd_g", "paden_panja")
#: the short episodes' length [s]
DURATION = 0.2


def warm() -> None:
    """Make every call that compiles a kernel (a few seconds once cached)."""
    for env_id in ("PRS3-Track-v0", "PRS3-TrackNormalized-v0"):
        env = gym.make(env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
    vec = gym.make_vec("PRS3-Track-v0", 2)
    vec.reset(seed=0)
    vec.step(vec.action_space.sample())
    vec.close()
    tracking = next(t for t in standard_tasks() if t.name == "tracking")
    sines: Any = tracking.reference  # the paper's Fig. 7 sines (a dataclass), shortened
    short = dataclasses.replace(tracking, reference=dataclasses.replace(sines,
                                                                        duration=DURATION))
    # with sensor noise too: the step then measures apart (drawing the noise between)
    tasks = [short, dataclasses.replace(short, env_kwargs={"sensor_noise": 1.0})]
    for controller in CONTROLLERS:
        evaluate_many(controller, tasks, keep_trace=False)


if __name__ == "__main__":
    warm()
