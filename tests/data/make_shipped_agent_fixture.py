"""Record what the shipped agent's stable-baselines3 source did, once, as a table for the tests.

The shipped agent (``agents/pretrained/track_residual_sac.zip``) is a data-only file written from
a stable-baselines3 model: the final checkpoint of its training run (or, for the first shipped
agent, a file of the old pickle-based format). ``tests/test_agent_files.py`` checks that the
data-only file acts as that model; it cannot load the model itself (that would unpickle it, and
a clone does not have it), so this script runs the model once, through stable-baselines3's own
``predict``, and saves the observations and its actions.

Run (TRUSTED input only: loading a checkpoint or an old-format file unpickles it, i.e. runs
whatever code it carries)::

    python tests/data/make_shipped_agent_fixture.py \
        runs/protocol_sac/checkpoints/sac_150000_steps.zip \
        tests/data/shipped_agent_actions.npz --agent agents/pretrained/track_residual_sac.zip

A checkpoint needs its ``*_vecnormalize_*_steps.pkl`` beside it and the run's ``run.json`` above
it (what ``prs3 train`` writes).

What it records (``.npz``, plain arrays only):

* ``episode_obs`` (N, obs_dim): the observations of ``PRS3-Track-v0`` (seed 0) while the old
  agent drove it, in order from the reset;
* ``episode_learned_volts`` (N, 3) [V]: the old agent's learned correction on each of them,
  ``action_scale * clip(model.predict(normalise(obs)), -1, 1)``;
* ``episode_volts`` (N, 3) [V]: its whole command (baseline + correction), for the record;
* ``probe_obs`` (M, obs_dim) and ``probe_learned_volts`` (M, 3) [V]: observations far from the
  training data (beyond the normaliser's clip, saturating the tanh) and the correction on them;
* ``source_sha256``: the SHA-256 of the file it ran;
* ``agent_weights_sha256``: the ``weights_sha256`` of the data-only file it stands for
  (``--agent``), which binds the table to that file.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3

import agents
import baselines
import prs3_env  # noqa: F401  (registers the environments)
from agents.export import checkpoint_normalizer, find_run_file, spaces_only
from prs3_env.observation import ObsLayout
from prs3_env.robot.params import RobotParams

EPISODE_STEPS = 300
PROBES = 40


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path, help="the shipped agent's stable-baselines3 "
                        "source: a training checkpoint, or a file of the OLD agent format")
    parser.add_argument("out", type=Path, help="the .npz table to write")
    parser.add_argument("--agent", type=Path, default=Path("agents/pretrained/"
                                                             "track_residual_sac.zip"),
                        help="the data-only agent file the table stands for")
    args = parser.parse_args(argv)

    raw = args.source.read_bytes()
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        names = set(zf.namelist())
        if "agent.json" in names:  # the old format: model, normaliser and metadata in one zip
            meta = json.loads(zf.read("agent.json"))
            if meta.get("schema") != "prs3-agent/1":
                raise SystemExit(f"{args.source} is not in the old format (prs3-agent/1)")
            model = sb3.SAC.load(io.BytesIO(zf.read("model.zip")), device="cpu")  # trusted
            with np.load(io.BytesIO(zf.read("normalization.npz")), allow_pickle=False) as norm:
                mean, var = np.array(norm["mean"]), np.array(norm["var"])
                clip_obs, epsilon = float(norm["clip_obs"]), float(norm["epsilon"])
    if "agent.json" not in names:  # a training checkpoint, its normaliser and run beside it
        from stable_baselines3.common.vec_env import VecNormalize

        meta = json.loads(find_run_file(args.source, None).read_text())
        model = sb3.SAC.load(str(args.source), device="cpu")  # trusted input
        venv = VecNormalize.load(str(checkpoint_normalizer(args.source)),  # trusted input
                                 spaces_only(int(model.observation_space.shape[0]),
                                             int(model.action_space.shape[0])))
        mean, var = np.array(venv.obs_rms.mean), np.array(venv.obs_rms.var)
        clip_obs, epsilon = float(venv.clip_obs), float(venv.epsilon)
    shipped = agents.load(args.agent)
    params = RobotParams.from_toml_string(meta["robot"], origin="old agent [robot]")
    layout = ObsLayout.from_dict(params, meta["obs_layout"])
    scale = float(meta["action_scale"])
    baseline = baselines.make(meta["residual"], params=params, layout=layout)

    def learned(obs: np.ndarray) -> np.ndarray:
        norm_obs = np.clip((obs.astype(np.float64) - mean) / np.sqrt(var + epsilon),
                           -clip_obs, clip_obs)
        action, _ = model.predict(norm_obs.astype(np.float32), deterministic=True)
        return scale * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)

    env = gym.make("PRS3-Track-v0", robot=params)
    obs, _ = env.reset(seed=0)
    baseline.reset()
    ep_obs, ep_learned, ep_volts = [], [], []
    for _ in range(EPISODE_STEPS):
        base, _ = baseline.predict(obs)
        correction = learned(obs)
        volts = (correction + base).astype(np.float32)
        ep_obs.append(obs.copy())
        ep_learned.append(correction)
        ep_volts.append(volts)
        obs, _, terminated, truncated, _ = env.step(volts)
        if terminated or truncated:
            break
    env.close()

    rng = np.random.default_rng(16)
    picks = np.asarray(ep_obs)[rng.integers(0, len(ep_obs), PROBES)]
    spread = np.sqrt(var + epsilon) * rng.choice([3.0, 30.0], size=(PROBES, 1))
    probe_obs = (picks + spread * rng.standard_normal(picks.shape)).astype(np.float32)
    probe_learned = np.stack([learned(o) for o in probe_obs])

    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.out, episode_obs=np.asarray(ep_obs, dtype=np.float32),
        episode_learned_volts=np.asarray(ep_learned), episode_volts=np.asarray(ep_volts),
        probe_obs=probe_obs, probe_learned_volts=probe_learned,
        source_sha256=np.array(hashlib.sha256(raw).hexdigest()),
        agent_weights_sha256=np.array(shipped.meta["weights_sha256"]))
    print(f"wrote {args.out}: {len(ep_obs)} episode observations, {PROBES} probes; largest "
          f"correction {np.abs(ep_learned).max():.4f} V")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
