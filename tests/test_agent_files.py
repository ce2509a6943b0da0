"""Agent files that are safe to share: loading one reads data and never runs code.

The payloads below would create a marker file if they ever ran; each test first shows that its
payload is live (the unsafe loader it targets does run it), then that the kit refuses the file
and the marker does not exist.
"""

from __future__ import annotations

import base64
import copy
import io
import json
import os
import pickle
import shlex
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3 as sb3
import torch

import agents
import baselines
import prs3_env  # noqa: F401
from agents.agent_file import (
    AGENT_SCHEMA,
    MAX_FILE_BYTES,
    META_MEMBER,
    WEIGHTS_MEMBER,
    weights_sha256,
)
from agents.export import ExportError, actor_of, checkpoint_normalizer, export_model
from agents.policy import PRETRAINED, to_volts
from prs3_cli.main import main
from prs3_env.policy import PolicyError

DATA = Path(__file__).parent / "data"
FIXTURE = DATA / "shipped_agent_actions.npz"
VOLT_TOLERANCE = 1e-6  # V: the converted agent acts as the old one to this


class Payload:
    """Unpickling this runs a shell command that creates ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(self.marker)}",))


def members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {name: zf.read(name) for name in zf.namelist()}


def repack(path: Path, files: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return path


def shipped_meta() -> dict:
    return json.loads(members(PRETRAINED)[META_MEMBER])


def with_meta(tmp_path: Path, name: str, **changes) -> Path:
    """The shipped agent with metadata fields changed (its weights untouched)."""
    files = members(PRETRAINED)
    meta = {**shipped_meta(), **changes}
    files[META_MEMBER] = json.dumps(meta).encode()
    return repack(tmp_path / name, files)


def env_meta(env: gym.Env, name: str, residual: str | None = None, scale: float | None = None
             ) -> dict:
    u = env.unwrapped
    return {"name": name, "env_id": "PRS3-Track-v0", "residual": residual,
            "action_scale": u.params.dac_range if scale is None else scale,
            "robot": u.params.to_toml_string(), "robot_hash": u.params.file_hash(),
            "obs_layout": u.obs_layout.to_dict()}


def sb3_model(algo: str, use_sde: bool = False, **policy_kwargs):
    env = gym.make("PRS3-TrackNormalized-v0")  # a Box(-1, 1) action, as agents learn
    cls = {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[algo]
    extra = {"n_steps": 8, "batch_size": 8} if algo == "ppo" else {"buffer_size": 10}
    if use_sde:
        extra["use_sde"] = True
    return cls("MlpPolicy", env, device="cpu", seed=1,
               policy_kwargs={"net_arch": [32, 32], **policy_kwargs}, **extra), env


# --- the shipped agent ------------------------------------------------------------------------
def test_shipped_agent_acts_as_the_one_it_replaces():
    """The data-only file against the actions of the stable-baselines3 model it was written
    from (its training run's final checkpoint), recorded through stable-baselines3's own
    predict by tests/data/make_shipped_agent_fixture.py."""
    table = np.load(FIXTURE, allow_pickle=False)
    policy = agents.load()
    assert policy.meta["weights_sha256"] == str(table["agent_weights_sha256"])
    for kind in ("episode", "probe"):
        learned = policy.learned_volts(table[f"{kind}_obs"])
        assert np.abs(learned - table[f"{kind}_learned_volts"]).max() <= VOLT_TOLERANCE, kind
    # the whole command, in order from a reset: its baseline (as this version computes it)
    # plus the recorded correction
    assert np.abs(table["probe_learned_volts"]).max() == pytest.approx(0.3, abs=1e-6)
    baseline = baselines.make("paden_panja", params=policy.params, layout=policy.obs_layout)
    policy.reset()
    baseline.reset()
    for obs, learned in zip(table["episode_obs"], table["episode_learned_volts"], strict=True):
        volts, _ = policy.predict(obs)
        base, _ = baseline.predict(obs)
        assert np.abs(volts - (base + learned)).max() <= VOLT_TOLERANCE + 1e-6  # float32 volts


def test_shipped_agent_holds_no_pickled_member():
    files = members(PRETRAINED)
    assert sorted(files) == [META_MEMBER, WEIGHTS_MEMBER]
    assert PRETRAINED.stat().st_size < 200e3
    meta = json.loads(files[META_MEMBER])
    assert meta["schema"] == AGENT_SCHEMA
    with zipfile.ZipFile(io.BytesIO(files[WEIGHTS_MEMBER])) as npz:
        for name in npz.namelist():
            blob = npz.read(name)
            assert name.endswith(".npy") and blob.startswith(b"\x93NUMPY"), name
            header = np.lib.format.read_array_header_1_0(io.BytesIO(blob[8:]))
            assert not header[2].hasobject and header[2].kind == "f", name
    with zipfile.ZipFile(io.BytesIO(files[WEIGHTS_MEMBER])) as npz:
        arrays = {n.removesuffix(".npy"): np.lib.format.read_array(
            io.BytesIO(npz.read(n)), allow_pickle=False) for n in npz.namelist()}
    assert weights_sha256(arrays) == meta["weights_sha256"]


# --- payloads that must never run -------------------------------------------------------------
def legacy_file(tmp_path: Path, marker: Path) -> tuple[Path, bytes, sb3.SAC]:
    """An agent file of the old format whose model.zip's learning_rate entry is a pickled
    payload (the attack of issue 16); returns it, the crafted model.zip and the model."""
    model, env = sb3_model("sac")
    buf = io.BytesIO()
    model.save(buf)
    with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as zf:
        sb3_files = {name: zf.read(name) for name in zf.namelist()}
    data = json.loads(sb3_files["data"])
    data["learning_rate"] = {":type:": "<class 'function'>", ":serialized:": base64.b64encode(
        pickle.dumps(Payload(marker))).decode()}
    sb3_files["data"] = json.dumps(data).encode()
    crafted = repack(tmp_path / "model.zip", sb3_files).read_bytes()
    norm = io.BytesIO()
    n = env.unwrapped.obs_layout.size
    np.savez(norm, mean=np.zeros(n), var=np.ones(n), clip_obs=10.0, epsilon=1e-8)
    meta = {"schema": "prs3-agent/1", "algo": "sac", **env_meta(env, "crafted")}
    path = repack(tmp_path / "crafted_agent.zip", {
        META_MEMBER: json.dumps(meta).encode(), "model.zip": crafted,
        "normalization.npz": norm.getvalue()})
    return path, crafted, model


def test_old_format_file_with_a_pickled_payload_is_refused_and_never_runs(tmp_path, capsys):
    marker = tmp_path / "payload_ran"
    path, crafted, _ = legacy_file(tmp_path, marker)
    # the payload is live: stable-baselines3's own load runs it
    try:
        sb3.SAC.load(io.BytesIO(crafted), device="cpu")
    except Exception:  # noqa: BLE001  (whatever happens after the payload ran)
        pass
    assert marker.exists()
    marker.unlink()

    with pytest.raises(agents.LegacyAgentError, match=r"old format.*prs3 agent export"):
        agents.load(path)
    with pytest.raises(PolicyError, match="old format"):
        agents.make_policy(str(path))
    assert main(["agent", str(path)]) == 1  # described from its JSON, and refused
    assert "REFUSED" in capsys.readouterr().out
    assert main(["deploy", "--policy", str(path), "--backend", "emulated", "--duration", "0.1",
                 "--yes"]) == 2
    assert "old format" in capsys.readouterr().err
    assert main(["agent", "export", str(path), "--out", str(tmp_path / "new.zip")]) == 2
    assert "--trusted" in capsys.readouterr().err
    assert not marker.exists()
    assert not (tmp_path / "new.zip").exists()


def test_new_format_with_a_pickled_array_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "payload_ran"
    files = members(PRETRAINED)
    with zipfile.ZipFile(io.BytesIO(files[WEIGHTS_MEMBER])) as npz:
        arrays = {n.removesuffix(".npy"): np.lib.format.read_array(io.BytesIO(npz.read(n)))
                  for n in npz.namelist()}
    arrays["layer0.bias"] = np.array([Payload(marker)], dtype=object)
    poisoned = io.BytesIO()
    np.savez(poisoned, **arrays)  # numpy pickles an object array
    with np.load(io.BytesIO(poisoned.getvalue()), allow_pickle=True) as z:
        z["layer0.bias"]  # the payload is live: numpy's pickle-allowing load runs it
    assert marker.exists()
    marker.unlink()
    files[WEIGHTS_MEMBER] = poisoned.getvalue()
    path = repack(tmp_path / "poisoned.zip", files)
    with pytest.raises(agents.AgentError, match=r"'layer0.bias' holds pickled Python objects"):
        agents.load(path)
    assert not marker.exists()


@pytest.mark.parametrize("member", [META_MEMBER, WEIGHTS_MEMBER, "extra.pkl"])
def test_any_member_that_is_a_pickle_is_refused(tmp_path, member):
    marker = tmp_path / "payload_ran"
    files = members(PRETRAINED)
    files[member] = pickle.dumps(Payload(marker))
    path = repack(tmp_path / "pickled.zip", files)
    with pytest.raises(agents.AgentError, match="pickled Python data"):
        agents.load(path)
    assert not marker.exists()


def test_torch_weights_in_place_of_the_arrays_are_refused(tmp_path):
    files = members(PRETRAINED)
    buf = io.BytesIO()
    torch.save({"layer0.weight": torch.zeros(3)}, buf)  # a zip holding data.pkl
    files[WEIGHTS_MEMBER] = buf.getvalue()
    with pytest.raises(agents.AgentError, match="unexpected member"):
        agents.load(repack(tmp_path / "torch.zip", files))


# --- integrity and clear errors ---------------------------------------------------------------
def test_edited_weights_fail_their_hash(tmp_path):
    files = members(PRETRAINED)
    with zipfile.ZipFile(io.BytesIO(files[WEIGHTS_MEMBER])) as npz:
        arrays = {n.removesuffix(".npy"): np.lib.format.read_array(io.BytesIO(npz.read(n)))
                  for n in npz.namelist()}
    arrays["layer2.bias"] = arrays["layer2.bias"] + np.float32(1e-3)
    edited = io.BytesIO()
    np.savez(edited, **arrays)
    files[WEIGHTS_MEMBER] = edited.getvalue()
    with pytest.raises(agents.AgentError, match="SHA-256"):
        agents.load(repack(tmp_path / "edited.zip", files))


@pytest.mark.parametrize(("changes", "message"), [
    ({"algo": "a2c"}, "unknown algorithm 'a2c'"),
    ({"network": {**shipped_meta()["network"], "policy_class": "builtins.eval"}},
     "policy_class 'builtins.eval' is not allowed"),
    ({"network": {**shipped_meta()["network"], "activation": "gelu"}}, "activation 'gelu'"),
    ({"network": {**shipped_meta()["network"], "net_arch": [128, 64]}},
     r"'layer1.bias' has shape \(128,\), the network section implies \(64,\)"),
    ({"network": {**shipped_meta()["network"], "obs_dim": True}}, "'obs_dim' must be int"),
    ({"residual": "os:system"}, "'residual' names no baseline"),
    ({"action_scale": 50.0}, "'action_scale' must be volts"),
    ({"robot_hash": "0" * 64}, "robot file does not match its hash"),
    ({"obs_normalizer": {"kind": "VecNormalize", "clip_obs": -1.0, "epsilon": 1e-8}},
     "clip_obs must be a positive number"),
    ({"schema": "prs3-agent/9"}, "agent schema 'prs3-agent/9'"),
])
def test_bad_metadata_is_refused_naming_the_field(tmp_path, changes, message):
    with pytest.raises(agents.AgentError, match=message):
        agents.load(with_meta(tmp_path, "bad.zip", **changes))


@pytest.mark.parametrize(("text", "message"), [
    ('{"schema": "prs3-agent/2", "action_scale": NaN}', "NaN is not a number JSON allows"),
    ('{"schema": "prs3-agent/2", "schema": "prs3-agent/2"}', "'schema' appears twice"),
    ("[1, 2]", "must hold a JSON object"),
    ('{"a": ' * 100_000, "not valid JSON"),
])
def test_malformed_json_is_refused(tmp_path, text, message):
    files = members(PRETRAINED)
    files[META_MEMBER] = text.encode()
    with pytest.raises(agents.AgentError, match=message):
        agents.load(repack(tmp_path / "json.zip", files))


def test_oversized_files_are_refused_before_they_are_read(tmp_path):
    big = tmp_path / "big.zip"
    with big.open("wb") as fh:
        fh.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(agents.AgentError, match="more than an agent file may be"):
        agents.load(big)
    files = members(PRETRAINED)  # a member that inflates to 20 MiB from 20 kB
    files["agent.json"] = b" " * (20 * 2**20)
    with zipfile.ZipFile(tmp_path / "bomb.zip", "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    with pytest.raises(agents.AgentError, match="'agent.json' is 20.0 MiB"):
        agents.load(tmp_path / "bomb.zip")


def test_a_member_that_lies_about_its_size_is_refused_without_inflating_it(tmp_path):
    files = members(PRETRAINED)
    files[META_MEMBER] = b" " * (20 * 2**20)
    path = tmp_path / "liar.zip"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    raw = bytearray(path.read_bytes())  # the central directory now declares 1 kB
    entry = raw.index(b"PK\x01\x02")
    while raw[entry + 46:entry + 46 + len(META_MEMBER)] != META_MEMBER.encode():
        entry = raw.index(b"PK\x01\x02", entry + 4)
    raw[entry + 24:entry + 28] = (1024).to_bytes(4, "little")
    path.write_bytes(bytes(raw))
    assert zipfile.ZipFile(path).getinfo(META_MEMBER).file_size == 1024
    with pytest.raises(agents.AgentError, match="cannot read member 'agent.json'"):
        agents.load(path)


def test_predict_refuses_what_it_cannot_do():
    policy = agents.load()
    obs = np.zeros(policy.obs_layout.size)
    with pytest.raises(ValueError, match="deterministic actor only"):
        policy.predict(obs, deterministic=False)
    obs[46] = np.nan
    with pytest.raises(ValueError, match="index 46 \\(field 'q_error'\\)"):
        policy.predict(obs)
    with pytest.raises(ValueError, match="57 values"):
        policy.predict(np.zeros(56))


# --- the network: what stable-baselines3's deterministic predict computes --------------------
def torch_double_reference(model, algo: str, norm_obs: np.ndarray) -> np.ndarray:
    """The same network evaluated by torch in float64 from its own modules (no export)."""
    policy = copy.deepcopy(model.policy).double()
    x = torch.as_tensor(norm_obs.astype(np.float64))
    with torch.no_grad():
        if algo == "sac":
            out = torch.tanh(policy.actor.mu(policy.actor.latent_pi(x)))
        elif algo == "td3":
            out = policy.actor.mu(x)
        else:
            out = policy.action_net(policy.mlp_extractor.policy_net(x))
    a = out.numpy()
    low, high = model.action_space.low, model.action_space.high
    return np.clip(a, low, high) if algo == "ppo" else low + 0.5 * (a + 1.0) * (high - low)


@pytest.mark.parametrize(("algo", "policy_kwargs"), [
    ("sac", {}), ("sac", {"activation_fn": torch.nn.ELU}), ("td3", {}),
    ("td3", {"activation_fn": torch.nn.LeakyReLU}), ("ppo", {}),
    ("ppo", {"activation_fn": torch.nn.SiLU, "net_arch": {"pi": [32, 16], "vf": [8]}}),
])
def test_exported_network_acts_as_stable_baselines3(tmp_path, algo, policy_kwargs):
    model, env = sb3_model(algo, **policy_kwargs)
    with torch.no_grad():  # outputs large enough that some saturate (SAC, TD3) or clip (PPO)
        last = {"sac": lambda p: p.actor.mu, "td3": lambda p: p.actor.mu[-2],
                "ppo": lambda p: p.action_net}[algo](model.policy)
        last.weight.mul_(100.0 if algo == "ppo" else 5.0)
    rng = np.random.default_rng(7)
    n = env.unwrapped.obs_layout.size
    mean, var = rng.normal(0.0, 0.5, n), rng.uniform(0.1, 2.0, n)
    path = export_model(model, tmp_path / f"{algo}.zip", {"algo": algo, **env_meta(env, algo)},
                        mean, var, 10.0, 1e-8)
    policy = agents.load(path)
    obs = mean + np.sqrt(var) * rng.standard_normal((400, n)) * rng.choice([1, 3, 30], (400, 1))
    norm = np.clip((obs - mean) / np.sqrt(var + 1e-8), -10.0, 10.0).astype(np.float32)
    ours = policy.actor(policy.normalizer(obs))
    # exactly the network (torch in float64 from the model's own modules) ...
    assert np.abs(ours - torch_double_reference(model, algo, norm)).max() < 1e-9
    # ... and what predict gives, up to torch's float32 rounding (measured: <= 4.8e-6)
    theirs, _ = model.predict(norm, deterministic=True)
    assert np.abs(ours - theirs).max() < 1e-5
    saturated = np.mean(np.abs(theirs) >= 0.999)
    assert 0.01 < saturated < 0.99, saturated  # both regimes are exercised
    volts, _ = policy.predict(obs)
    assert np.abs(volts - to_volts(theirs, env.unwrapped.params.dac_range)).max() < 1e-4


def test_export_refuses_networks_it_cannot_rebuild(tmp_path):
    model, env = sb3_model("sac", use_sde=True)
    with pytest.raises(ExportError, match="gSDE"):
        actor_of(model)
    model, env = sb3_model("ppo", activation_fn=torch.nn.GELU)
    with pytest.raises(ExportError, match="GELU.*not an activation"):
        actor_of(model)
    a2c = sb3.A2C("MlpPolicy", env, device="cpu")
    with pytest.raises(ExportError, match="only SAC, TD3 and PPO"):
        actor_of(a2c)


def test_checkpoint_normaliser_is_the_one_of_the_same_step(tmp_path):
    for name in ("ppo_64_steps.zip", "ppo_128_steps.zip", "ppo_vecnormalize_64_steps.pkl",
                 "ppo_vecnormalize_128_steps.pkl"):
        (tmp_path / name).write_bytes(b"")
    assert checkpoint_normalizer(tmp_path / "ppo_128_steps.zip").name == \
        "ppo_vecnormalize_128_steps.pkl"
    with pytest.raises(ExportError, match="PREFIX_N_steps"):
        checkpoint_normalizer(tmp_path / "agent.zip")


# --- inspection and conversion from the command line ------------------------------------------
def test_agent_command_describes_the_shipped_agent(capsys):
    assert main(["agent", str(PRETRAINED)]) == 0
    out = capsys.readouterr().out
    meta = shipped_meta()
    assert "prs3-agent/2 (data only" in out
    assert "57 -> 128 -> 128 -> 3, relu (24,323 parameters)" in out
    assert "paden_panja(obs) + 0.3 V x a" in out
    assert meta["command"] in out and "150,000 environment steps" in out
    assert f"{meta['wall_time_s'] / 60:.1f} min" in out  # the training's wall time, as recorded
    assert f"sha256 {meta['weights_sha256']} (checked)" in out


def test_agent_command_refuses_what_load_refuses(tmp_path, capsys):
    path = with_meta(tmp_path, "other_robot.zip", robot_hash="0" * 64)
    assert main(["agent", str(path)]) == 1
    out = capsys.readouterr().out
    assert "sac+paden_panja" in out and "REFUSED by agents.load" in out and "hash" in out
    (tmp_path / "junk.zip").write_bytes(b"junk")
    assert main(["agent", str(tmp_path / "junk.zip")]) == 1
    assert "not a prs3 agent file" in capsys.readouterr().err


def test_export_command_converts_a_trusted_old_file(tmp_path, capsys):
    """The same crafted file, from a trusted source, converted by `prs3 agent export`: the
    export does unpickle (the marker appears) and the data-only result acts as the model."""
    marker = tmp_path / "payload_ran"
    path, _, model = legacy_file(tmp_path, marker)
    out = tmp_path / "converted.zip"
    assert main(["agent", "export", str(path), "--out", str(out), "--trusted"]) == 0
    assert marker.exists()  # the trusted path really is the one that runs code
    assert "wrote the data-only agent file" in capsys.readouterr().out
    assert sorted(members(out)) == [META_MEMBER, WEIGHTS_MEMBER]
    policy = agents.load(out)
    assert policy.meta["exported"]["source_sha256"]
    obs = np.random.default_rng(3).normal(0.0, 2.0, (50, policy.obs_layout.size))
    action, _ = model.predict(np.clip(obs, -10, 10).astype(np.float32), deterministic=True)
    assert np.abs(policy.learned_volts(obs) - 10.0 * action).max() < 1e-4  # +-10 V scale
    assert main(["agent", "export", str(out), "--out", str(tmp_path / "again.zip"),
                 "--trusted"]) == 1
    assert "already a data-only agent file" in capsys.readouterr().err


def test_the_shipped_agent_is_found_from_any_folder(tmp_path, monkeypatch):
    """The docs' ``agents/pretrained/track_residual_sac.zip`` names the installed copy from
    any working folder; a path that exists is read as given, others stay as given."""
    from agents.agent_file import locate
    from agents.policy import PRETRAINED

    monkeypatch.chdir(tmp_path)
    for name in ("agents/pretrained/track_residual_sac.zip", "pretrained/track_residual_sac.zip",
                 "track_residual_sac.zip"):
        assert locate(name).resolve() == PRETRAINED.resolve(), name
    assert agents.load("agents/pretrained/track_residual_sac.zip").obs_layout is not None
    (tmp_path / "track_residual_sac.zip").write_bytes(b"mine")     # a file here wins
    assert locate("track_residual_sac.zip") == Path("track_residual_sac.zip")
    assert locate("elsewhere/track_residual_sac.zip") == Path("elsewhere/track_residual_sac.zip")
    assert locate("agents/pretrained/none.zip") == Path("agents/pretrained/none.zip")
