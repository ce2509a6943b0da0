"""The agent file: a data-only archive, how it is written and read, and what reading refuses.

An agent file is a zip archive of exactly two members:

* ``agent.json`` (UTF-8 JSON): ``schema`` (``prs3-agent/2``); ``name``; ``algo`` (``sac``,
  ``td3``, ``ppo``); ``network`` (the policy class, one of an allow-list, observation and action
  sizes, hidden sizes ``net_arch``, ``activation``, the action box); ``obs_normalizer``
  (``clip_obs``, ``epsilon``); the action mapping (``residual``: a baseline's name or null,
  ``action_scale`` [V]); ``env_id``; ``obs_layout`` (:meth:`ObsLayout.to_dict`); ``robot`` (the
  robot file's text) and ``robot_hash``; the training record (``command``, ``config``, ``seed``,
  ``timesteps``, ``n_envs``, ``wall_time_s``, ``steps_per_s``, ``evaluations``); ``exported``
  (where the file was made from); and ``weights_sha256``;
* ``weights.npz``: plain numeric arrays, little-endian float32 or float64: the actor's linear
  layers ``layer{i}.weight`` (out, in) and ``layer{i}.bias`` (out,), input to output, and the
  normaliser's ``obs_mean`` and ``obs_var`` (obs_dim,).

:func:`read_agent_file` reads only data: JSON, and ``.npy`` headers and numbers (no
``allow_pickle``, no ``torch.load``, no ``eval``). It checks sizes before reading (the file,
each member, each array), refuses a member it does not expect, an object (pickled) array, a
non-finite number and any array whose shape differs from what the metadata implies, and checks
the weights against their SHA-256. A file of the old format (``prs3-agent/1``, whose
``model.zip`` is stable-baselines3's own format with pickled entries) is refused with
:class:`LegacyAgentError`, without opening ``model.zip``. :func:`write_agent_file` writes a file
byte for byte the same for the same content, and reads it back before returning.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.network import ACTIVATIONS, POLICY_CLASSES, layer_shapes

AGENT_SCHEMA = "prs3-agent/2"
LEGACY_SCHEMA = "prs3-agent/1"
META_MEMBER = "agent.json"
WEIGHTS_MEMBER = "weights.npz"
MEMBERS = (META_MEMBER, WEIGHTS_MEMBER)
LEGACY_MODEL_MEMBER = "model.zip"
OBS_MEAN, OBS_VAR = "obs_mean", "obs_var"
NORMALIZER_KIND = "VecNormalize"
#: Sizes a file may have [bytes]: far above any policy that runs in a 10 ms period on the robot's
#: PC (the shipped one's weights are 0.1 MB), far below what would exhaust its memory.
MAX_FILE_BYTES = 64 * 2**20
MAX_META_BYTES = 4 * 2**20
MAX_WEIGHTS_BYTES = 64 * 2**20
MAX_LAYERS, MAX_WIDTH = 16, 8192
ARRAY_DTYPES = (np.dtype("<f4"), np.dtype("<f8"))
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # fixed member times: the same content gives the same bytes
_NPY_MAGIC = b"\x93NUMPY"


class AgentError(ValueError):
    """The file is not a usable prs3 agent (corrupt, refused, another schema, another robot)."""


class LegacyAgentError(AgentError):
    """The file is in the old format, which holds pickled data: refused, never unpickled."""


def legacy_message(path: str | Path) -> str:
    return (f"{path} is an agent file of the old format ({LEGACY_SCHEMA}): its "
            f"{LEGACY_MODEL_MEMBER} is stable-baselines3's own format, whose pickled entries run "
            "whatever code they carry when loaded, so agents.load refuses it (nothing in it was "
            "loaded). If you trust where the file comes from, convert it once into the "
            f"data-only format: `prs3 agent export {path} --out NEW.zip --trusted` "
            "(docs/security.md)")


def looks_pickled(data: bytes) -> bool:
    """True if ``data`` starts like a pickle of protocol 2 or later (what cloudpickle, torch and
    numpy's object arrays write)."""
    return len(data) >= 2 and data[0] == 0x80 and 2 <= data[1] <= 5


# --- metadata --------------------------------------------------------------------------------
def _field(doc: Mapping[str, Any], key: str, kinds: type | tuple[type, ...], where: str) -> Any:
    if key not in doc:
        raise AgentError(f"{where}: no {key!r} in the metadata")
    value = doc[key]
    allowed = kinds if isinstance(kinds, tuple) else (kinds,)
    if not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed):
        names = " or ".join(k.__name__ for k in allowed)
        raise AgentError(f"{where}: {key!r} must be {names}, got {value!r}")
    return value


def _int_list(doc: Mapping[str, Any], key: str, where: str, low: int, high: int) -> list[int]:
    values = _field(doc, key, list, where)
    if not all(isinstance(v, int) and not isinstance(v, bool) and low <= v <= high
               for v in values):
        raise AgentError(f"{where}: {key!r} must be a list of integers in [{low}, {high}], got "
                         f"{values!r}")
    return list(values)


def _float_list(doc: Mapping[str, Any], key: str, where: str, size: int) -> tuple[float, ...]:
    values = _field(doc, key, list, where)
    if len(values) != size or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                      for v in values):
        raise AgentError(f"{where}: {key!r} must be a list of {size} numbers, got {values!r}")
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class NetworkSpec:
    """The ``network`` section: which actor the weights make up.

    ``policy_class``: the stable-baselines3 class the actor came from (the allow-listed one of
    ``algo``, :data:`agents.network.POLICY_CLASSES`); ``obs_dim``, ``action_dim``: input and
    output sizes; ``net_arch``: hidden sizes; ``activation``: a key of
    :data:`agents.network.ACTIVATIONS`; ``action_low``/``action_high``: the box of the
    normalised action the network outputs (dimensionless, [-1, 1] for prs3's wrappers).
    """

    algo: str
    policy_class: str
    obs_dim: int
    action_dim: int
    net_arch: tuple[int, ...]
    activation: str
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any], origin: str) -> NetworkSpec:
        algo = _field(meta, "algo", str, origin)
        if algo not in POLICY_CLASSES:
            raise AgentError(f"{origin}: unknown algorithm {algo!r}; expected one of "
                             f"{list(POLICY_CLASSES)}")
        net = _field(meta, "network", dict, origin)
        where = f"{origin} [network]"
        policy_class = _field(net, "policy_class", str, where)
        if policy_class != POLICY_CLASSES[algo].qualified_name:
            raise AgentError(f"{where}: policy_class {policy_class!r} is not allowed for {algo}; "
                             f"the one allowed is {POLICY_CLASSES[algo].qualified_name!r}")
        obs_dim = _field(net, "obs_dim", int, where)
        action_dim = _field(net, "action_dim", int, where)
        for key, value in (("obs_dim", obs_dim), ("action_dim", action_dim)):
            if not 1 <= value <= MAX_WIDTH:
                raise AgentError(f"{where}: {key!r} must be in [1, {MAX_WIDTH}], got {value}")
        net_arch = _int_list(net, "net_arch", where, 1, MAX_WIDTH)
        if len(net_arch) > MAX_LAYERS:
            raise AgentError(f"{where}: 'net_arch' has {len(net_arch)} layers, at most "
                             f"{MAX_LAYERS} are allowed")
        activation = _field(net, "activation", str, where)
        if activation not in ACTIVATIONS:
            raise AgentError(f"{where}: activation {activation!r} is not one of "
                             f"{list(ACTIVATIONS)}")
        low = _float_list(net, "action_low", where, action_dim)
        high = _float_list(net, "action_high", where, action_dim)
        if not all(np.isfinite(lo) and np.isfinite(hi) and lo < hi
                   for lo, hi in zip(low, high, strict=True)):
            raise AgentError(f"{where}: the action box must be finite with low < high, got "
                             f"{low} .. {high}")
        return cls(algo, policy_class, obs_dim, action_dim, tuple(net_arch), activation, low,
                   high)

    def to_dict(self) -> dict[str, Any]:
        """The ``network`` section (``algo`` lives at the top of the metadata)."""
        return {"policy_class": self.policy_class, "obs_dim": self.obs_dim,
                "action_dim": self.action_dim, "net_arch": list(self.net_arch),
                "activation": self.activation, "action_low": list(self.action_low),
                "action_high": list(self.action_high)}

    def array_shapes(self) -> dict[str, tuple[int, ...]]:
        """Name -> shape of every array ``weights.npz`` must hold, no more, no less."""
        shapes: dict[str, tuple[int, ...]] = {}
        for i, (w, b) in enumerate(layer_shapes(self.obs_dim, self.net_arch, self.action_dim)):
            shapes[f"layer{i}.weight"], shapes[f"layer{i}.bias"] = w, b
        shapes[OBS_MEAN] = shapes[OBS_VAR] = (self.obs_dim,)
        return shapes

    @property
    def n_parameters(self) -> int:
        return sum(int(np.prod(s)) for name, s in self.array_shapes().items()
                   if name.startswith("layer"))


def weights_sha256(arrays: Mapping[str, NDArray]) -> str:
    """SHA-256 of the arrays' content, independent of how the archive was compressed: for each
    name in sorted order, a JSON line ``[name, dtype, shape]`` and the C-order bytes."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(json.dumps([name, array.dtype.str, list(array.shape)]).encode() + b"\n")
        digest.update(array.tobytes())
    return digest.hexdigest()


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    doc: dict[str, Any] = {}
    for key, value in pairs:
        if key in doc:
            raise ValueError(f"key {key!r} appears twice")
        doc[key] = value
    return doc


def parse_json(data: bytes, origin: str) -> dict[str, Any]:
    """A JSON object from bytes; NaN, Infinity and repeated keys are refused."""
    if looks_pickled(data):
        raise AgentError(f"{origin} holds pickled Python data, not JSON: refused (nothing was "
                         "unpickled)")
    try:
        doc = json.loads(data.decode("utf-8"), parse_constant=_reject_constant,
                         object_pairs_hook=_unique_keys)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise AgentError(f"{origin} is not valid JSON ({exc})") from exc
    if not isinstance(doc, dict):
        raise AgentError(f"{origin} must hold a JSON object, got {type(doc).__name__}")
    return doc


# --- the archive -----------------------------------------------------------------------------
def _open_archive(path: Path) -> zipfile.ZipFile:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise AgentError(f"no agent file at {path}") from None
    except OSError as exc:
        raise AgentError(f"cannot read {path}: {exc}") from exc
    if not path.is_file():
        raise AgentError(f"{path} is not a file")
    if size > MAX_FILE_BYTES:
        raise AgentError(f"{path} is {size / 2**20:.1f} MiB, more than an agent file may be "
                         f"({MAX_FILE_BYTES / 2**20:.0f} MiB)")
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise AgentError(f"{path} is not a prs3 agent file ({type(exc).__name__}: {exc})") \
            from exc
    names = archive.namelist()
    if len(names) != len(set(names)):
        archive.close()
        raise AgentError(f"{path} is not a prs3 agent file: a member name appears twice")
    return archive


_ZIP_ERRORS = (zipfile.BadZipFile, RuntimeError, OSError, EOFError, NotImplementedError,
               ValueError)


def _inflate(archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int) -> bytes:
    """A member's bytes, never inflating more than its declared size, which must be at most
    ``limit`` [bytes] (``read(n)`` decompresses at most n bytes at a time; reaching the declared
    size checks the CRC)."""
    if info.file_size > limit:
        raise AgentError(f"member {info.filename!r} is {info.file_size / 2**20:.1f} MiB, more "
                         f"than allowed ({limit / 2**20:.1f} MiB)")
    with archive.open(info) as fh:
        data = fh.read(info.file_size)
        if len(data) != info.file_size or fh.read(1):
            raise zipfile.BadZipFile(f"member {info.filename!r} is not of its declared size")
    return data


def _read_member(archive: zipfile.ZipFile, name: str, limit: int, origin: str) -> bytes:
    try:
        return _inflate(archive, archive.getinfo(name), limit)
    except AgentError as exc:
        raise AgentError(f"{origin}: {exc}") from None
    except _ZIP_ERRORS as exc:
        raise AgentError(f"{origin}: cannot read member {name!r} ({exc})") from exc


def _head(archive: zipfile.ZipFile, name: str) -> bytes:
    """The first two bytes of a member (to say what it is), or nothing if unreadable."""
    try:
        with archive.open(name) as fh:
            return fh.read(2)
    except _ZIP_ERRORS:
        return b""


def locate(path: str | Path) -> Path:
    """``path`` when it exists; else, when it names a shipped agent (``NAME.zip``,
    ``pretrained/NAME.zip`` or ``agents/pretrained/NAME.zip``, as the docs write it), the
    installed package's copy: the same file from any folder and from a wheel."""
    given = Path(path)
    if given.exists() or given.suffix != ".zip":
        return given
    parts = given.parts
    if parts[:-1] in ((), ("pretrained",), ("agents", "pretrained")):
        from importlib import resources

        shipped = resources.files("agents").joinpath("pretrained", given.name)
        if shipped.is_file():
            return Path(str(shipped))
    return given


def read_metadata(path: str | Path) -> dict[str, Any]:
    """``agent.json`` of an agent file of any schema (the old one included), as a dict; reads
    nothing else. Raises :class:`AgentError`."""
    path = locate(path)
    with _open_archive(path) as archive:
        if META_MEMBER not in archive.namelist():
            raise AgentError(f"{path} is not a prs3 agent file: it has no {META_MEMBER}")
        return parse_json(_read_member(archive, META_MEMBER, MAX_META_BYTES, str(path)),
                          f"{path} [{META_MEMBER}]")


@dataclass(frozen=True)
class AgentFile:
    """A checked agent file: its metadata, the network it describes and its arrays."""

    path: Path
    meta: dict[str, Any]
    network: NetworkSpec
    arrays: dict[str, NDArray]


def read_agent_file(path: str | Path) -> AgentFile:
    """Read and check a data-only agent file (see the module doc); raises :class:`AgentError`
    (:class:`LegacyAgentError` for the old format) naming what is wrong; a shipped agent is
    found from any folder (:func:`locate`)."""
    path = locate(path)
    origin = str(path)
    with _open_archive(path) as archive:
        names = archive.namelist()
        if META_MEMBER not in names:
            if LEGACY_MODEL_MEMBER in names:
                raise LegacyAgentError(legacy_message(path))
            raise AgentError(f"{path} is not a prs3 agent file: it has no {META_MEMBER}")
        meta = parse_json(_read_member(archive, META_MEMBER, MAX_META_BYTES, origin),
                          f"{path} [{META_MEMBER}]")
        schema = meta.get("schema")
        if schema == LEGACY_SCHEMA or (LEGACY_MODEL_MEMBER in names and schema is None):
            raise LegacyAgentError(legacy_message(path))
        if schema != AGENT_SCHEMA:
            raise AgentError(f"{path} is not a prs3 agent file of this version: agent schema "
                             f"{schema!r}, expected {AGENT_SCHEMA!r}")
        for name in names:
            if name not in MEMBERS:
                pickled = looks_pickled(_head(archive, name))
                raise AgentError(f"{path}: unexpected member {name!r}"
                                 f"{' holding pickled Python data' if pickled else ''}; a "
                                 f"data-only agent file holds only {' and '.join(MEMBERS)} "
                                 "(refused; nothing was unpickled)")
        if WEIGHTS_MEMBER not in names:
            raise AgentError(f"{path} has no {WEIGHTS_MEMBER}")
        network = NetworkSpec.from_meta(meta, origin)
        shapes = network.array_shapes()
        needed = sum(8 * int(np.prod(s)) for s in shapes.values())
        if needed > MAX_WEIGHTS_BYTES:
            raise AgentError(f"{origin}: a network of {network.n_parameters} parameters is "
                             f"larger than an agent file may hold ({MAX_WEIGHTS_BYTES / 2**20:.0f}"
                             " MiB)")
        raw = _read_member(archive, WEIGHTS_MEMBER, MAX_WEIGHTS_BYTES, origin)
    arrays = _read_arrays(raw, shapes, f"{path} [{WEIGHTS_MEMBER}]")
    recorded = meta.get("weights_sha256")
    if recorded != weights_sha256(arrays):
        raise AgentError(f"{origin}: the weights do not match the SHA-256 recorded in "
                         f"{META_MEMBER} ({recorded!r}): the file is damaged or was edited")
    return AgentFile(path, meta, network, arrays)


def _read_arrays(data: bytes, shapes: Mapping[str, tuple[int, ...]], origin: str
                 ) -> dict[str, NDArray]:
    """The arrays of an ``.npz`` archive, each checked against ``shapes`` before it is read."""
    if looks_pickled(data):
        raise AgentError(f"{origin} holds pickled Python data, not arrays: refused (nothing was "
                         "unpickled)")
    try:
        inner = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise AgentError(f"{origin} is not an .npz archive ({exc})") from exc
    arrays: dict[str, NDArray] = {}
    with inner:
        infos = inner.infolist()
        keys = [info.filename.removesuffix(".npy") for info in infos]
        if len(set(keys)) != len(keys):
            raise AgentError(f"{origin}: an array name appears twice")
        for info, key in zip(infos, keys, strict=True):
            if key not in shapes or not info.filename.endswith(".npy"):
                raise AgentError(f"{origin}: unexpected member {info.filename!r}; it holds only "
                                 f"{sorted(shapes)} (.npy arrays)")
        missing = [k for k in shapes if k not in keys]
        if missing:
            raise AgentError(f"{origin}: no array {missing[0]!r} (the network section needs "
                             f"{sorted(shapes)})")
        for info, key in zip(infos, keys, strict=True):
            expected = shapes[key]
            limit = 8 * int(np.prod(expected)) + 4096  # the numbers and a header
            try:
                blob = _inflate(inner, info, limit)
            except AgentError as exc:
                raise AgentError(f"{origin}: array {key!r}: {exc}, more than {expected} "
                                 "numbers take") from None
            except _ZIP_ERRORS as exc:
                raise AgentError(f"{origin}: cannot read array {key!r} ({exc})") from exc
            arrays[key] = _read_npy(blob, key, expected, origin)
    return arrays


def _read_npy(blob: bytes, key: str, expected: tuple[int, ...], origin: str) -> NDArray:
    if not blob.startswith(_NPY_MAGIC):
        what = "pickled Python data" if looks_pickled(blob) else "not a .npy array"
        raise AgentError(f"{origin}: array {key!r} is {what}: refused (nothing was unpickled)")
    fp = io.BytesIO(blob)
    try:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            raise ValueError(f".npy version {version} is not read here")
    except ValueError as exc:
        raise AgentError(f"{origin}: array {key!r} has an unreadable header ({exc})") from exc
    if dtype.hasobject:
        raise AgentError(f"{origin}: array {key!r} holds pickled Python objects (dtype "
                         f"{dtype}); agent files hold plain numbers only: refused (nothing was "
                         "unpickled)")
    if dtype not in ARRAY_DTYPES:
        raise AgentError(f"{origin}: array {key!r} has dtype {dtype}, expected little-endian "
                         "float32 or float64")
    if tuple(shape) != tuple(expected):
        raise AgentError(f"{origin}: array {key!r} has shape {tuple(shape)}, the network "
                         f"section implies {tuple(expected)}")
    fp.seek(0)
    try:
        array = np.lib.format.read_array(fp, allow_pickle=False)
    except ValueError as exc:
        raise AgentError(f"{origin}: array {key!r} cannot be read ({exc})") from exc
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise AgentError(f"{origin}: array {key!r} has a non-finite value at flat index "
                         f"{int(bad[0])}")
    return array


def write_agent_file(path: str | Path, meta: Mapping[str, Any],
                     arrays: Mapping[str, NDArray]) -> Path:
    """Write an agent file from its metadata (without ``schema`` and ``weights_sha256``, which
    this adds) and its arrays; the file is read back and checked before this returns."""
    path = Path(path)
    plain = {name: np.ascontiguousarray(a, dtype=np.asarray(a).dtype.newbyteorder("<"))
             for name, a in arrays.items()}
    for name, array in plain.items():
        if array.dtype not in ARRAY_DTYPES:
            raise AgentError(f"array {name!r}: dtype {array.dtype}, expected float32 or float64")
    doc = {"schema": AGENT_SCHEMA, **{k: v for k, v in meta.items()
                                     if k not in ("schema", "weights_sha256")},
           "weights_sha256": weights_sha256(plain)}
    try:
        text = json.dumps(doc, indent=1, allow_nan=False)
    except ValueError as exc:
        raise AgentError(f"the metadata cannot be written as JSON ({exc})") from exc
    npz = io.BytesIO()
    with zipfile.ZipFile(npz, "w", compression=zipfile.ZIP_DEFLATED) as inner:
        for name in sorted(plain):
            member = zipfile.ZipInfo(f"{name}.npy", _ZIP_TIME)
            member.compress_type = zipfile.ZIP_DEFLATED
            with inner.open(member, "w") as fh:
                np.lib.format.write_array(fh, plain[name], allow_pickle=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with zipfile.ZipFile(partial, "w") as archive:
        for name, data in ((META_MEMBER, text.encode("utf-8")), (WEIGHTS_MEMBER, npz.getvalue())):
            info = zipfile.ZipInfo(name, _ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, data)
    try:
        read_agent_file(partial)
    except AgentError:
        partial.unlink()
        raise
    partial.replace(path)
    return path
