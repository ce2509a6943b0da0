"""Agent files from stable-baselines3: the training side, for TRUSTED input only.

Training keeps stable-baselines3's own format for what only training reads (checkpoints and
their ``*_vecnormalize_*.pkl``, for ``--resume``); everything that is passed on to be run is an
agent file in the data-only format (:mod:`agents.agent_file`). This module makes them:

* :func:`export_model`: from a model in memory (``prs3 train`` ends with it);
* :func:`export_agent` (``prs3 agent export SOURCE --out FILE --trusted``): from a file, either
  an agent file of the old format (``prs3-agent/1``) or a training checkpoint
  (``runs/x/checkpoints/sac_50000_steps.zip`` with its normaliser beside it and the run's
  ``run.json`` above it).

Reading either of those files **unpickles** it (stable-baselines3's ``load`` and
``VecNormalize.load``), which runs whatever code it carries: export only files you made or
trust, never one from a stranger (``docs/security.md``). The export reads the actor's layers
from the model's own modules and refuses any it cannot rebuild exactly (gSDE, a features
extractor other than flattening, normalisation layers, an activation outside
:data:`agents.network.ACTIVATIONS`); the file it writes is read back by the data-only loader
before it is kept.
"""

from __future__ import annotations

import hashlib
import io
import re
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from agents.agent_file import (
    AGENT_SCHEMA,
    LEGACY_MODEL_MEMBER,
    LEGACY_SCHEMA,
    META_MEMBER,
    NORMALIZER_KIND,
    OBS_MEAN,
    OBS_VAR,
    AgentError,
    NetworkSpec,
    parse_json,
    read_metadata,
    write_agent_file,
)
from agents.network import POLICY_CLASSES

if TYPE_CHECKING:
    from stable_baselines3.common.running_mean_std import RunningMeanStd

RUN_FILE = "run.json"  # what a training run is (written at its start), beside its checkpoints
_CHECKPOINT = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps$")


class ExportError(AgentError):
    """The model or file cannot be exported into the data-only format."""


def _algo_classes() -> dict[str, Any]:
    import stable_baselines3 as sb3

    return {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}


def _activation_name(module: Any) -> str | None:
    """The :data:`agents.network.ACTIVATIONS` name of a torch activation module with torch's
    default parameters, or None."""
    from torch import nn

    if type(module) is nn.ReLU:
        return "relu"
    if type(module) is nn.Tanh:
        return "tanh"
    if type(module) is nn.SiLU:
        return "silu"
    if type(module) is nn.ELU and module.alpha == 1.0:
        return "elu"
    if type(module) is nn.LeakyReLU and module.negative_slope == 0.01:
        return "leaky_relu"
    return None


def _linear_stack(modules: list[Any], where: str
                  ) -> tuple[list[NDArray[np.float32]], list[NDArray[np.float32]], str]:
    """Weights, biases and the one activation of ``Linear (activation Linear)*``."""
    from torch import nn

    weights, biases, activations = [], [], set()
    for index, module in enumerate(modules):
        if index % 2 == 0:
            if type(module) is not nn.Linear:
                raise ExportError(f"{where}: module {index} is {type(module).__name__}, expected "
                                  "Linear: the data-only format holds plain MLPs only")
            weight = module.weight.detach().cpu().numpy()
            if weight.dtype != np.float32:
                raise ExportError(f"{where}: weights of dtype {weight.dtype}, expected float32")
            bias = (module.bias.detach().cpu().numpy() if module.bias is not None
                    else np.zeros(weight.shape[0], dtype=np.float32))
            weights.append(np.array(weight, dtype=np.float32))
            biases.append(np.array(bias, dtype=np.float32))
        else:
            name = _activation_name(module)
            if name is None:
                raise ExportError(f"{where}: module {index} ({module!r}) is not an activation "
                                  "the data-only format rebuilds")
            activations.add(name)
    if len(modules) % 2 == 0:
        raise ExportError(f"{where}: the network must end with a Linear layer")
    if len(activations) > 1:
        raise ExportError(f"{where}: several activations {sorted(activations)}, expected one")
    return weights, biases, activations.pop() if activations else "relu"


def actor_of(model: Any) -> tuple[NetworkSpec, dict[str, NDArray[np.float32]]]:
    """The deterministic actor of a SAC, TD3 or PPO ``MlpPolicy`` model: its ``network``
    section and its layer arrays (``layer{i}.weight``, ``layer{i}.bias``)."""
    from gymnasium import spaces
    from stable_baselines3.common.distributions import (
        DiagGaussianDistribution,
        SquashedDiagGaussianDistribution,
    )
    from stable_baselines3.common.torch_layers import FlattenExtractor

    algo = next((name for name, cls in _algo_classes().items() if type(model) is cls), None)
    if algo is None:
        raise ExportError(f"a {type(model).__name__} model: only SAC, TD3 and PPO are exported")
    policy = model.policy
    qualified = f"{type(policy).__module__}.{type(policy).__qualname__}"
    if qualified != POLICY_CLASSES[algo].qualified_name:
        raise ExportError(f"{algo}: policy class {qualified} is not the one the data-only format "
                          f"rebuilds ({POLICY_CLASSES[algo].qualified_name})")
    obs_space, act_space = policy.observation_space, policy.action_space
    if not (isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1
            and isinstance(act_space, spaces.Box) and len(act_space.shape) == 1):
        raise ExportError(f"{algo}: observation and action spaces must be flat Boxes, got "
                          f"{obs_space} and {act_space}")
    where = f"{algo} actor"
    if algo == "sac":
        actor = policy.actor
        if actor.use_sde or not isinstance(actor.action_dist, SquashedDiagGaussianDistribution):
            raise ExportError(f"{where}: gSDE (use_sde=True) is not exported")
        extractor, modules = actor.features_extractor, [*actor.latent_pi, actor.mu]
    elif algo == "td3":
        actor = policy.actor
        modules = list(actor.mu)
        from torch import nn

        if not modules or type(modules[-1]) is not nn.Tanh:
            raise ExportError(f"{where}: expected the actor to end with Tanh")
        extractor, modules = actor.features_extractor, modules[:-1]
    else:
        if policy.use_sde or policy.squash_output or \
                type(policy.action_dist) is not DiagGaussianDistribution:
            raise ExportError(f"{where}: only the diagonal Gaussian (no gSDE, no squashing) is "
                              "exported")
        extractor = policy.pi_features_extractor
        modules = [*policy.mlp_extractor.policy_net, policy.action_net]
    if type(extractor) is not FlattenExtractor:
        raise ExportError(f"{where}: features extractor {type(extractor).__name__}, expected "
                          "FlattenExtractor")
    weights, biases, activation = _linear_stack(modules, where)
    spec = NetworkSpec(
        algo=algo, policy_class=qualified, obs_dim=int(obs_space.shape[0]),
        action_dim=int(act_space.shape[0]),
        net_arch=tuple(int(w.shape[0]) for w in weights[:-1]), activation=activation,
        action_low=tuple(float(v) for v in act_space.low),
        action_high=tuple(float(v) for v in act_space.high))
    arrays: dict[str, NDArray[np.float32]] = {}
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        arrays[f"layer{i}.weight"], arrays[f"layer{i}.bias"] = w, b
    return spec, arrays


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    return {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}


def export_model(model: Any, path: str | Path, meta: dict[str, Any], mean: NDArray,
                 var: NDArray, clip_obs: float | None, epsilon: float,
                 exported: dict[str, Any] | None = None) -> Path:
    """Write the data-only agent file of a stable-baselines3 model and its observation
    normaliser (``mean``, ``var``, ``clip_obs``, ``epsilon`` of ``VecNormalize``; an agent
    trained without it passes the identity: zeros, ones, None, 0).

    ``meta``: the rest of the metadata (name, action mapping, robot, layout, training record;
    see :mod:`agents.agent_file`); ``exported``: where the model came from (recorded)."""
    spec, arrays = actor_of(model)
    if meta.get("algo", spec.algo) != spec.algo:
        raise ExportError(f"the metadata says {meta['algo']!r}, the model is {spec.algo!r}")
    mean = np.asarray(mean, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    if mean.shape != (spec.obs_dim,) or var.shape != (spec.obs_dim,):
        raise ExportError(f"normaliser for {mean.shape} observations, the network reads "
                          f"{spec.obs_dim}")
    doc = {**{k: v for k, v in meta.items() if k not in ("schema", "weights_sha256")},
           "algo": spec.algo, "network": spec.to_dict(),
           "obs_normalizer": {"kind": NORMALIZER_KIND if clip_obs is not None else "identity",
                              "clip_obs": None if clip_obs is None else float(clip_obs),
                              "epsilon": float(epsilon)},
           "exported": {**(exported or {"from": "the model at the end of training"}),
                        **_versions()}}
    return write_agent_file(path, doc, {**arrays, OBS_MEAN: mean, OBS_VAR: var})


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def convert_legacy(source: str | Path, out: str | Path) -> Path:
    """An agent file of the old format (``prs3-agent/1``) rewritten in the data-only format.

    TRUSTED input only: this unpickles the file's ``model.zip``."""
    source = Path(source)
    meta = read_metadata(source)
    if meta.get("schema") != LEGACY_SCHEMA:
        raise ExportError(f"{source}: agent schema {meta.get('schema')!r}, not the old "
                          f"{LEGACY_SCHEMA!r}")
    algo = meta.get("algo")
    if algo not in POLICY_CLASSES:
        raise ExportError(f"{source}: unknown algorithm {algo!r}")
    with zipfile.ZipFile(source) as archive:
        model_bytes = archive.read(LEGACY_MODEL_MEMBER)
        with np.load(io.BytesIO(archive.read("normalization.npz")), allow_pickle=False) as norm:
            mean, var = np.array(norm["mean"]), np.array(norm["var"])
            clip_obs, epsilon = float(norm["clip_obs"]), float(norm["epsilon"])
    model = _algo_classes()[algo].load(io.BytesIO(model_bytes), device="cpu")  # unpickles
    return export_model(model, out, meta, mean, var, clip_obs, epsilon, exported={
        "from": f"an agent file of the old format ({LEGACY_SCHEMA})", "source": source.name,
        "source_sha256": _sha256(source)})


def checkpoint_normalizer_path(checkpoint: str | Path) -> Path:
    """Where the ``VecNormalize`` file of a checkpoint goes, as stable-baselines3's
    ``CheckpointCallback`` names it: ``{prefix}_{N}_steps.zip`` ->
    ``{prefix}_vecnormalize_{N}_steps.pkl``."""
    checkpoint = Path(checkpoint)
    match = _CHECKPOINT.match(checkpoint.stem)
    if match is None:
        raise ExportError(f"{checkpoint}: a checkpoint is named PREFIX_N_steps.zip")
    return checkpoint.with_name(f"{match['prefix']}_vecnormalize_{match['steps']}_steps.pkl")


def checkpoint_normalizer(checkpoint: str | Path) -> Path:
    """The ``VecNormalize`` file written beside a checkpoint (:func:`checkpoint_normalizer_path`);
    an ``ExportError`` when it is not there."""
    checkpoint = Path(checkpoint)
    path = checkpoint_normalizer_path(checkpoint)
    if not path.exists():
        raise ExportError(f"no normaliser {path.name} beside {checkpoint}")
    return path


def find_run_file(checkpoint: Path, run: str | Path | None) -> Path:
    """The run's ``run.json``: ``run``, or beside or above the checkpoints' folder."""
    candidates = [Path(run)] if run is not None else [checkpoint.parent / RUN_FILE,
                                                      checkpoint.parent.parent / RUN_FILE]
    for path in candidates:
        if path.is_file():
            return path
    raise ExportError(f"no {RUN_FILE} for {checkpoint} (looked at "
                      f"{', '.join(str(p) for p in candidates)}); give it with --run")


def spaces_only(obs_dim: int, action_dim: int) -> Any:
    """A vectorised environment that has spaces only: what ``VecNormalize.load`` checks its
    statistics against (nothing is simulated)."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    class SpacesOnly(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)

    return DummyVecEnv([SpacesOnly])


def export_checkpoint(checkpoint: str | Path, out: str | Path,
                      run: str | Path | None = None) -> Path:
    """A training checkpoint (and its normaliser) as a data-only agent file, with the run's
    metadata from ``run.json`` (:func:`find_run_file`).

    TRUSTED input only: this unpickles the checkpoint and its ``_vecnormalize`` file."""
    from stable_baselines3.common.vec_env import VecNormalize

    checkpoint = Path(checkpoint)
    run_path = find_run_file(checkpoint, run)
    meta = parse_json(run_path.read_bytes(), str(run_path))
    algo = meta.get("algo")
    if algo not in POLICY_CLASSES:
        raise ExportError(f"{run_path}: unknown algorithm {algo!r}")
    model = _algo_classes()[algo].load(str(checkpoint), device="cpu")  # unpickles
    obs_dim, action_dim = int(model.observation_space.shape[0]), int(model.action_space.shape[0])
    venv = VecNormalize.load(str(checkpoint_normalizer(checkpoint)),  # unpickles
                             spaces_only(obs_dim, action_dim))
    rms = cast("RunningMeanStd", venv.obs_rms)  # one for a Box observation (see training)
    meta = {**meta, "timesteps": int(model.num_timesteps)}
    return export_model(model, out, meta, rms.mean, rms.var, venv.clip_obs, venv.epsilon,
                        exported={"from": "a training checkpoint", "source": checkpoint.name,
                                  "source_sha256": _sha256(checkpoint)})


def export_agent(source: str | Path, out: str | Path, run: str | Path | None = None) -> Path:
    """``prs3 agent export``: an old-format agent file or a training checkpoint, as a data-only
    agent file at ``out``. TRUSTED input only (it unpickles ``source``)."""
    source = Path(source)
    if not source.is_file():
        raise ExportError(f"no file at {source}")
    try:
        with zipfile.ZipFile(source) as archive:
            names = set(archive.namelist())
    except zipfile.BadZipFile as exc:
        raise ExportError(f"{source} is neither an agent file nor a checkpoint ({exc})") from exc
    if META_MEMBER in names:
        schema = read_metadata(source).get("schema")
        if schema == AGENT_SCHEMA:
            raise ExportError(f"{source} is already a data-only agent file ({AGENT_SCHEMA})")
        return convert_legacy(source, out)
    if {"data", "policy.pth"} <= names:
        return export_checkpoint(source, out, run)
    raise ExportError(f"{source} is neither an agent file ({META_MEMBER}, {LEGACY_MODEL_MEMBER}) "
                      "nor a stable-baselines3 checkpoint (data, policy.pth)")
