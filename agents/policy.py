"""A trained agent behind the policy interface, loaded from a data-only agent file.

:func:`load` reads an agent file (:mod:`agents.agent_file`: JSON and plain arrays, nothing is
unpickled or executed), checks its robot file, observation layout and action mapping, and
returns an :class:`AgentPolicy` with the same ``predict``/``reset`` as the classical baselines:
it normalises the observation (:class:`~agents.normalizer.ObsNormalizer`), runs the actor in
numpy (:class:`~agents.network.MlpActor`, what stable-baselines3's deterministic ``predict``
computes) and turns its action ``a`` in [-1, 1] into volts by the action interface it was
trained with (``agent.json``'s ``action_interface``):

* ``"normalized"``: the environments' normalised action, the gravity hold of the robot file's
  model at the observed state plus ``action_scale`` volts times ``a``
  (:class:`prs3_env.action.NormalizedAction`, the very map the environment applied);
* ``"residual"``: a correction of at most ``action_scale`` volts added to its baseline
  controller's volts, ``baseline(obs) + action_scale * a``;
* ``"volts"``: ``action_scale * a`` (agents trained before the normalised action existed).

Loading and running an agent needs neither torch, nor stable-baselines3, nor Gymnasium, so the
robot's PC runs it as it runs a baseline.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.agent_file import OBS_MEAN, OBS_VAR, AgentError, AgentFile, read_agent_file
from agents.network import ALGORITHMS, POLICY_CLASSES, MlpActor
from agents.normalizer import ObsNormalizer
from prs3_env.action import NormalizedAction
from prs3_env.observation import ObsLayout
from prs3_env.robot.params import RobotParams, RobotParamsError

__all__ = ["ACTION_INTERFACES", "ALGORITHMS", "PRETRAINED", "AgentError", "AgentPolicy", "load",
           "to_volts"]

#: How an agent's action in [-1, 1] becomes volts (see the module docstring).
ACTION_INTERFACES = ("normalized", "residual", "volts")

PRETRAINED = Path(__file__).parent / "pretrained" / "track_residual_sac.zip"


def to_volts(action: ArrayLike, scale: float) -> NDArray[np.float64]:
    """Normalised action(s) in [-1, 1] -> volts, ``scale * clip(a, -1, 1)``."""
    return scale * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)


def residual_volts(baseline: Any, observation: ArrayLike, action: ArrayLike, bound: float,
                   episode_start: ArrayLike | None = None
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Residual RL's command: ``baseline(obs) + bound * clip(a, -1, 1)`` volts, and the
    baseline's own volts, for one observation or a batch. The one composition that training
    (:class:`~agents.wrappers.ResidualAction`, :class:`~agents.vec_env.BatchedVecEnv`) and a
    trained agent (:class:`AgentPolicy`) share."""
    base, _ = baseline.predict(observation, episode_start=episode_start)
    base = np.asarray(base, dtype=np.float64)
    return base + to_volts(action, bound), base


class AgentPolicy:
    """A trained agent behind the policy interface (:class:`prs3_env.policy.Policy`).

    ``meta``: the agent's metadata (``agent.json``); ``actor``: the network;
    ``normalizer``: the observation normaliser; ``params``: the robot file it was trained on;
    ``obs_layout``: the observation it reads; ``residual``: its baseline's name or None;
    ``interface``: its action interface (:data:`ACTION_INTERFACES`); ``bound``: the action
    scale [V] (the largest correction, the normalised span, or the full voltage range).
    """

    def __init__(self, meta: dict[str, Any], actor: MlpActor, normalizer: ObsNormalizer,
                 params: RobotParams, obs_layout: ObsLayout) -> None:
        if normalizer.size != actor.obs_dim or obs_layout.size != actor.obs_dim:
            raise AgentError(f"normaliser ({normalizer.size}), layout ({obs_layout.size}) and "
                             f"network ({actor.obs_dim}) disagree on the observation size")
        self.meta = meta
        self.actor = actor
        self.normalizer = normalizer
        self.params = params
        self.obs_layout = obs_layout
        self.residual: str | None = meta.get("residual")
        self.interface = action_interface(meta)
        self.bound = float(meta["action_scale"])
        self.name = str(meta.get("name", "agent"))
        self.baseline = None
        self.normalized = (NormalizedAction(params, obs_layout, self.bound)
                           if self.interface == "normalized" else None)
        if self.interface == "residual" and self.residual is not None:
            import baselines

            try:
                self.baseline = baselines.make(self.residual, params=params, layout=obs_layout)
            except (KeyError, ValueError) as exc:
                raise AgentError(f"{self.name}: cannot build its baseline {self.residual!r} "
                                 f"({exc})") from exc

    def reset(self) -> None:
        if self.baseline is not None:
            self.baseline.reset()

    def _checked(self, observation: ArrayLike) -> NDArray[np.float64]:
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.actor.obs_dim:
            raise ValueError(f"{self.name}: observation must have {self.actor.obs_dim} values, "
                             f"got shape {obs.shape}")
        bad = np.argwhere(~np.isfinite(obs))
        if bad.size:
            index = int(bad[0][-1])
            name = next(f.name for f in self.obs_layout.fields
                        if f.start <= index < f.start + f.size)
            raise ValueError(f"{self.name}: observation has a non-finite value at index "
                             f"{index} (field {name!r})")
        return obs

    def learned_volts(self, observation: ArrayLike) -> NDArray[np.float64]:
        """The network's part of the command [V]: ``action_scale * clip(actor(norm(obs)))``."""
        obs = self._checked(observation)
        return to_volts(self.actor(self.normalizer(obs)), self.bound)

    def predict(self, observation: ArrayLike, state: Any = None,
                episode_start: ArrayLike | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], Any]:
        """Volts [V] for one observation (obs_dim,) or a batch (n, obs_dim).

        An agent file holds the deterministic actor only: ``deterministic=False`` raises."""
        if not deterministic:
            raise ValueError(f"{self.name}: an agent file holds the deterministic actor only; "
                             "sample exploration noise from the training checkpoint instead")
        obs = self._checked(observation)
        action = self.actor(self.normalizer(obs))
        if self.normalized is not None:
            volts = self.normalized.to_volts(action, obs)
        elif self.baseline is not None:
            volts, _ = residual_volts(self.baseline, obs, action, self.bound, episode_start)
        else:
            volts = to_volts(action, self.bound)
        return volts.astype(np.float32), state


def action_interface(meta: dict[str, Any]) -> str:
    """An agent's action interface: ``action_interface``, or for files written before it was
    recorded ``"residual"`` when the agent names a baseline and ``"volts"`` otherwise."""
    interface = meta.get("action_interface",
                         "residual" if meta.get("residual") else "volts")
    if interface not in ACTION_INTERFACES:
        raise AgentError(f"unknown action interface {interface!r}; expected one of "
                         f"{ACTION_INTERFACES}")
    if (interface == "residual") != (meta.get("residual") is not None):
        raise AgentError(f"action interface {interface!r} with 'residual' = "
                         f"{meta.get('residual')!r}: a residual agent, and only it, names its "
                         "baseline")
    return interface


def load(path: str | Path | None = None) -> AgentPolicy:
    """An agent file as a policy; no argument: the shipped pretrained agent.

    Reads data only (see :mod:`agents.agent_file`); raises :class:`AgentError` naming what is
    wrong, and :class:`~agents.agent_file.LegacyAgentError` (a kind of it) for a file of the
    old, pickle-based format, whose ``model.zip`` it never opens."""
    return build(read_agent_file(PRETRAINED if path is None else Path(path)))


def check(agent: AgentFile) -> tuple[RobotParams, ObsLayout, ObsNormalizer]:
    """Check what an agent file says beyond its format (its robot file and hash, observation
    layout, action mapping, sizes, normaliser) without building its network or its baseline;
    returns the robot, the layout and the normaliser. Raises :class:`AgentError`."""
    meta, origin = agent.meta, str(agent.path)
    robot_text = meta.get("robot")
    if not isinstance(robot_text, str):
        raise AgentError(f"{origin}: no embedded robot file ('robot')")
    try:
        params = RobotParams.from_toml_string(robot_text, origin=f"{origin} [robot]",
                                              check_ranges=False)
    except RobotParamsError as exc:
        raise AgentError(f"{origin}: the embedded robot file is invalid ({exc})") from exc
    if params.file_hash() != meta.get("robot_hash"):
        raise AgentError(f"{origin}: the embedded robot file does not match its hash "
                         "('robot_hash')")
    try:
        layout = ObsLayout.from_dict(params, meta["obs_layout"])
    except (KeyError, TypeError, ValueError) as exc:
        raise AgentError(f"{origin}: no usable observation layout ('obs_layout': {exc})") \
            from exc
    residual = meta.get("residual")
    try:
        action_interface(meta)
    except AgentError as exc:
        raise AgentError(f"{origin}: {exc}") from exc
    scale = meta.get("action_scale")
    if not isinstance(scale, int | float) or isinstance(scale, bool) or \
            not (np.isfinite(scale) and 0.0 < scale <= params.dac_range):
        raise AgentError(f"{origin}: 'action_scale' must be volts in (0, {params.dac_range}] "
                         f"(the DAC's range), got {scale!r}")
    if residual is not None:
        import baselines

        if residual not in baselines.NAMES:
            raise AgentError(f"{origin}: 'residual' names no baseline: {residual!r} (known: "
                             f"{', '.join(baselines.NAMES)})")
    net = agent.network
    if layout.size != net.obs_dim:
        raise AgentError(f"{origin}: observation layout of {layout.size} values, the network "
                         f"reads {net.obs_dim}")
    if net.action_dim != 3:
        raise AgentError(f"{origin}: the network gives {net.action_dim} actions, the robot has "
                         "3 sliders")
    norm = meta.get("obs_normalizer")
    try:
        if not isinstance(norm, dict):
            raise TypeError("missing")
        clip = norm["clip_obs"]
        normalizer = ObsNormalizer(
            np.asarray(agent.arrays[OBS_MEAN], dtype=np.float64),
            np.asarray(agent.arrays[OBS_VAR], dtype=np.float64),
            None if clip is None else float(clip), float(norm["epsilon"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise AgentError(f"{origin}: no usable observation normaliser ('obs_normalizer': "
                         f"{exc})") from exc
    return params, layout, normalizer


def build(agent: AgentFile) -> AgentPolicy:
    """The policy of a checked agent file: robot file, layout, action mapping, network."""
    params, layout, normalizer = check(agent)
    meta, net = agent.meta, agent.network
    n_layers = len(net.net_arch) + 1
    actor = MlpActor(
        weights=tuple(agent.arrays[f"layer{i}.weight"].astype(np.float64)
                      for i in range(n_layers)),
        biases=tuple(agent.arrays[f"layer{i}.bias"].astype(np.float64) for i in range(n_layers)),
        activation=net.activation, head=POLICY_CLASSES[net.algo].head,
        action_low=np.array(net.action_low, dtype=np.float32).astype(np.float64),
        action_high=np.array(net.action_high, dtype=np.float32).astype(np.float64))
    return AgentPolicy(meta, actor, normalizer, params, layout)
