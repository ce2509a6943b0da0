"""Learnable from scratch, measured: stable-baselines3 PPO and SAC with their default
hyperparameters on the normalised tracking task, several seeds, learning curves.

    python -m experiments.learning_curves [--algos ppo sac] [--seeds 0 1 2]
        [--ppo-steps 200000] [--sac-steps 100000] [--eval-every 10000] [--eval-episodes 3]
        [--workers 2] [--out docs/results]

Each run is what an RL researcher would try first: ``PPO("MlpPolicy", env)`` or
``SAC("MlpPolicy", env)`` on ``gym.make("PRS3-TrackNormalized-v0")`` (one environment, no
observation or reward normalisation, no tuning). Every ``eval_every`` steps the deterministic
policy runs on held-out references (the task's random references, drawn with seeds no training
episode uses): the return, the RMS slider error (true positions against the reference, over every
step of every episode, as the paper's Tables 5-6) and the failures. At the end a final
evaluation on ``final_episodes`` references gives the figures of the goal: PPO under 1 mm RMS
with no failure within 200k steps, SAC within 100k.

Writes ``learning_curves.json`` (every curve, the final figures, the settings, the machine and
the wall times), ``learning_curves.png`` (return and RMS error against steps, one thin line per
seed and the median) and ``learning_curves.md`` (the table) into ``--out``. A benchmark, not a
test: it takes hours of CPU at the default budgets (speed drifts with the machine; the figures
that matter are per step, not per second).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import prs3_env  # noqa: F401  (registers the environments)

ENV_ID = "PRS3-TrackNormalized-v0"
EVAL_SEED_BASE = 3_000_000     # held-out references: far from training and other evaluations
BUDGETS = {"ppo": 200_000, "sac": 100_000}
GOAL_RMS = 1e-3                # m


@dataclass(frozen=True)
class RunSpec:
    """One training run: algorithm, seed, steps, evaluation settings, environment."""

    algo: str
    seed: int
    timesteps: int
    eval_every: int
    eval_episodes: int
    final_episodes: int
    env_id: str = ENV_ID
    env_kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Evaluation:
    """Deterministic episodes on held-out references after ``timesteps`` training steps:
    mean return, RMS slider error [m] over all their steps, failures, mean length [steps]."""

    timesteps: int
    mean_return: float
    rms_error_m: float
    failures: int
    episodes: int
    mean_length: float


def evaluate_model(model: Any, env: gym.Env, episodes: int, timesteps: int) -> Evaluation:
    """Run ``episodes`` deterministic episodes of an SB3 model on held-out references."""
    returns, lengths, squared, count, failures = [], [], 0.0, 0, 0
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + i)
        total, steps = 0.0, 0
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            steps += 1
            error = info["q"] - info["q_ref"]
            squared += float(np.dot(error, error))
            count += 3
            if terminated or truncated:
                failures += int(bool(terminated))
                break
        returns.append(total)
        lengths.append(steps)
    return Evaluation(timesteps, float(np.mean(returns)), math.sqrt(squared / count), failures,
                      episodes, float(np.mean(lengths)))


def train_and_evaluate(spec: RunSpec) -> dict[str, Any]:
    """One run with stable-baselines3's defaults; its curve, final evaluation and wall time."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor

    from agents.training import set_torch_threads

    set_torch_threads(1)  # one core per run (runs go in parallel processes); subnormals flushed
    classes = {"ppo": sb3.PPO, "sac": sb3.SAC}
    env = Monitor(gym.make(spec.env_id, **spec.env_kwargs))
    eval_env = gym.make(spec.env_id, **spec.env_kwargs)
    model = classes[spec.algo]("MlpPolicy", env, seed=spec.seed, device="cpu", verbose=0)
    curve: list[Evaluation] = [evaluate_model(model, eval_env, spec.eval_episodes, 0)]
    failed: list[str] = []

    class Every(BaseCallback):
        """Evaluates every ``eval_every`` steps; counts the training episodes that failed."""

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                if done and info.get("failure"):
                    failed.append(info["failure"].split(":")[0])
            if self.num_timesteps % spec.eval_every == 0:
                curve.append(evaluate_model(self.model, eval_env, spec.eval_episodes,
                                            self.num_timesteps))
            return True

    start = time.perf_counter()
    model.learn(total_timesteps=spec.timesteps, callback=Every())
    wall = time.perf_counter() - start
    final = evaluate_model(model, eval_env, spec.final_episodes, int(model.num_timesteps))
    episodes = env.get_episode_rewards()
    env.close()
    eval_env.close()
    return {"spec": asdict(spec), "curve": [asdict(e) for e in curve], "final": asdict(final),
            "training_episodes": len(episodes), "training_failures": len(failed),
            "training_failure_kinds": {k: failed.count(k) for k in sorted(set(failed))},
            "wall_time_s": wall, "steps_per_s": spec.timesteps / wall}


def run_all(specs: list[RunSpec], workers: int = 1) -> list[dict[str, Any]]:
    """Every run, in ``workers`` processes (one core each)."""
    if workers <= 1:
        return [train_and_evaluate(s) for s in specs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(train_and_evaluate, specs))


def summary(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per algorithm: final RMS error per seed [m], failures, and whether the goal is met."""
    out: dict[str, dict[str, Any]] = {}
    for run in runs:
        algo = run["spec"]["algo"]
        entry = out.setdefault(algo, {"seeds": [], "final_rms_error_m": [], "final_failures": [],
                                      "timesteps": run["spec"]["timesteps"],
                                      "wall_time_s": []})
        entry["seeds"].append(run["spec"]["seed"])
        entry["final_rms_error_m"].append(run["final"]["rms_error_m"])
        entry["final_failures"].append(run["final"]["failures"])
        entry["wall_time_s"].append(run["wall_time_s"])
    for entry in out.values():
        entry["goal_met"] = bool(max(entry["final_rms_error_m"]) < GOAL_RMS
                                 and sum(entry["final_failures"]) == 0)
    return out


def markdown(runs: list[dict[str, Any]], command: str) -> str:
    """The table of final figures, per run."""
    lines = ["| algorithm | seed | steps | final RMS slider error [mm] | failures / episodes | "
             "training episodes (failed) | wall time [min] |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for run in runs:
        s, f = run["spec"], run["final"]
        lines.append(f"| {s['algo'].upper()} | {s['seed']} | {s['timesteps']} | "
                     f"{1e3 * f['rms_error_m']:.3f} | {f['failures']} / {f['episodes']} | "
                     f"{run['training_episodes']} ({run['training_failures']}) | "
                     f"{run['wall_time_s'] / 60:.1f} |")
    return (f"Command: `{command}`; stable-baselines3's default hyperparameters on "
            f"`{ENV_ID}`; held-out references.\n\n" + "\n".join(lines) + "\n")


def plot(runs: list[dict[str, Any]], path: Path) -> Path:
    """Cost (minus the return) and RMS slider error against training steps, log scales: one
    thin line per seed, the median thick; the goal (1 mm) dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_ret, ax_rms) = plt.subplots(1, 2, figsize=(11, 4))
    colours = {"ppo": "tab:blue", "sac": "tab:orange"}
    for algo in sorted({r["spec"]["algo"] for r in runs}):
        curves = [r["curve"] for r in runs if r["spec"]["algo"] == algo]
        for i, curve in enumerate(curves):
            steps = [c["timesteps"] for c in curve]
            ax_ret.plot(steps, [-c["mean_return"] for c in curve], color=colours.get(algo),
                        lw=0.8, alpha=0.5)
            ax_rms.plot(steps, [1e3 * c["rms_error_m"] for c in curve], color=colours.get(algo),
                        lw=0.8, alpha=0.5, label=algo.upper() if i == 0 else None)
        n = min(len(c) for c in curves)
        steps = [c["timesteps"] for c in curves[0][:n]]
        ax_ret.plot(steps, np.median([[-c["mean_return"] for c in cu[:n]] for cu in curves],
                                     axis=0), color=colours.get(algo), lw=2)
        ax_rms.plot(steps, np.median([[1e3 * c["rms_error_m"] for c in cu[:n]]
                                      for cu in curves], axis=0), color=colours.get(algo), lw=2)
    ax_ret.set_xlabel("training steps")
    ax_ret.set_ylabel("evaluation cost, -return (a crash: over 1010)")
    ax_ret.set_yscale("log")
    ax_rms.axhline(1e3 * GOAL_RMS, color="k", ls="--", lw=0.8)
    ax_rms.set_xlabel("training steps")
    ax_rms.set_ylabel("RMS slider error [mm]")
    ax_rms.set_yscale("log")
    ax_rms.legend()
    for ax in (ax_ret, ax_rms):
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"stable-baselines3 defaults on {ENV_ID} (held-out references)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save(runs: list[dict[str, Any]], out: str | Path, command: str) -> dict[str, Path]:
    """Write the JSON, the figure and the table; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"command": command, "env_id": ENV_ID, "runs": runs, "summary": summary(runs),
              "machine": {"python": platform.python_version(), "machine": platform.machine(),
                          "cpus": os.cpu_count()}}
    paths = {"json": out / "learning_curves.json", "png": out / "learning_curves.png",
             "md": out / "learning_curves.md"}
    paths["json"].write_text(json.dumps(report, indent=1) + "\n")
    plot(runs, paths["png"])
    paths["md"].write_text(markdown(runs, command))
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", choices=sorted(BUDGETS), default=["ppo", "sac"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--sac-seeds", nargs="+", type=int, default=None,
                        help="SAC's seeds, if not --seeds (SAC's updates cost 5-10x PPO's)")
    parser.add_argument("--ppo-steps", type=int, default=BUDGETS["ppo"])
    parser.add_argument("--sac-steps", type=int, default=BUDGETS["sac"])
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--final-episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel processes")
    parser.add_argument("--out", default="docs/results")
    args = parser.parse_args(argv)
    steps = {"ppo": args.ppo_steps, "sac": args.sac_steps}
    specs = [RunSpec(a, s, steps[a], args.eval_every, args.eval_episodes, args.final_episodes)
             for a in args.algos
             for s in (args.sac_seeds if a == "sac" and args.sac_seeds else args.seeds)]
    command = "python -m experiments.learning_curves " + " ".join(
        sys.argv[1:] if argv is None else argv)
    runs = run_all(specs, args.workers)
    paths = save(runs, args.out, command.strip())
    print(paths["md"].read_text())
    for algo, entry in summary(runs).items():
        rms = ", ".join(f"{1e3 * r:.3f}" for r in entry["final_rms_error_m"])
        print(f"{algo}: final RMS [mm] {rms}; failures {sum(entry['final_failures'])}; "
              f"goal (< 1 mm, no failure, {entry['timesteps']} steps) "
              f"{'met' if entry['goal_met'] else 'not met'}")
    print(f"saved {', '.join(str(p) for p in paths.values())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
