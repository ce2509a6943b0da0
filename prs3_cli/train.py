"""``prs3 train``: an RL agent with stable-baselines3."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    tr = sub.add_parser("train", help="train an RL agent (stable-baselines3)")
    tr.add_argument("--algo", choices=("sac", "td3", "ppo"), required=True)
    tr.add_argument("--env", default="PRS3-Track-v0")
    tr.add_argument("--timesteps", type=int, required=True)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", help="hyperparameter file (TOML); default agents/configs/ALGO")
    tr.add_argument("--residual", help="residual RL on top of this baseline (e.g. paden_panja); "
                                       "without it the agent learns the normalized action "
                                       "(gravity hold + 1.5 V x a)")
    tr.add_argument("--bound", type=float, default=0.5,
                    help="largest residual correction [V] (with --residual)")
    tr.add_argument("--n-envs", type=int, default=2, help="environments stepped together")
    tr.add_argument("--vectorization", choices=("auto", "batched", "subprocess"),
                    default="auto",
                    help="batched: one vector environment on worker threads; subprocess: one "
                         "environment per process; auto (default): batched where the "
                         "environment has a batched vector environment, else subprocess")
    tr.add_argument("--torch-threads", type=int, default=1,
                    help="torch's threads for the network updates (default 1: small networks, "
                         "and spinning OpenMP workers slow a busy machine down many times)")
    tr.add_argument("--normalize-obs", action=argparse.BooleanOptionalAction, default=None,
                    help="running observation normalisation (VecNormalize); default: on with "
                         "--residual, off without")
    tr.add_argument("--out", default="runs/agent", help="run folder (agent.zip, logs, "
                                                        "checkpoints)")
    tr.add_argument("--resume", help="checkpoint .zip to continue from")
    tr.add_argument("--eval-freq", type=int, default=20_000)
    tr.add_argument("--checkpoint-freq", type=int, default=50_000)
    tr.add_argument("--no-progress", action="store_true")
    tr.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from agents.training import check_names, resolve_vectorization, train

    try:
        check_names(args.algo, args.env, args.residual)
        resolve_vectorization(args.env, args.vectorization)
    except ValueError as exc:
        print(f"prs3 train: {exc}", file=sys.stderr)
        return 2

    record = train(args.algo, env_id=args.env, timesteps=args.timesteps, seed=args.seed,
                   config=args.config, residual=args.residual, bound=args.bound,
                   n_envs=args.n_envs, out=args.out, resume=args.resume,
                   eval_freq=args.eval_freq, checkpoint_freq=args.checkpoint_freq,
                   progress_bar=not args.no_progress, normalize_obs=args.normalize_obs,
                   vectorization=args.vectorization, torch_threads=args.torch_threads,
                   command="prs3 train " + " ".join(args.argv))
    print(f"trained {record.timesteps} steps in {record.wall_time_s:.0f} s "
          f"({record.steps_per_s:.0f} environment steps/s); agent: {record.agent_path}")
    return 0
