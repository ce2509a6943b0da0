"""The run log: what the robot's interface cards record every control period, versioned.

A :class:`RunLog` holds, for each control period k (time ``t_k = k * period`` [s]), the three
continuous encoder counts read at ``t_k`` (unwrapped, int64, counted from the homing reset) and
the three DAC codes written right after that read and held until ``t_{k+1}`` (int, ``dac_bits``
wide, ``2**(dac_bits-1)`` = 0x800 = 0 V for 12 bits), plus the metadata needed to turn them into
SI units (``q_offset``, ``encoder_resolution``, ``dac_lsb``, ``dac_bits``, ``period``) and to
trace the run (``robot_hash``, ``source``, ``description``, ``extra``). The simulation writes it,
the hardware bridge writes the same format, and the identification of the dynamic model reads it.

Files (schema :data:`RUN_LOG_SCHEMA`)
    :meth:`RunLog.save` / :meth:`RunLog.load`: one ``.npz`` (``numpy.savez_compressed``) with the
    arrays ``counts`` (N, 3) int64, ``dac_codes`` (N, 3) int64, ``q_offset`` (3,) float64 and
    ``meta``, a 0-d string array holding a JSON object (``schema``, ``period``,
    ``encoder_resolution``, ``dac_lsb``, ``dac_bits``, ``robot_hash``, ``source``,
    ``description``, ``extra``). :meth:`RunLog.to_csv` / :meth:`RunLog.from_csv`: the same for
    humans, ``# key: value`` header lines (values in JSON, ``q_offset`` among them), the column
    header ``k,count0,count1,count2,code0,code1,code2`` and one row per sample. Both round trips
    are exact (floats are written with Python's shortest round-tripping repr).

Filtering and differentiating the signals of a log is the identification's business
(:mod:`prs3_env.identification.signals`).

Invalid input raises :class:`RunLogError` (a ``ValueError``) naming the field and, for a bad
value, the sample index and its time.
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams

__all__ = [
    "CSV_COLUMNS",
    "RUN_LOG_SCHEMA",
    "RunLog",
    "RunLogError",
]

#: Schema string stored in every run-log file; :meth:`RunLog.load` reads only this version.
RUN_LOG_SCHEMA = "prs3-run-log/1"

#: Column header of the CSV form, one row per sample.
CSV_COLUMNS = ("k", "count0", "count1", "count2", "code0", "code1", "code2")

#: Keys of the JSON metadata of the ``.npz`` form (the CSV header adds ``q_offset``).
_META_KEYS = ("schema", "period", "encoder_resolution", "dac_lsb", "dac_bits", "robot_hash",
              "source", "description", "extra")
_CSV_KEYS = (*_META_KEYS[:5], "q_offset", *_META_KEYS[5:])
_NPZ_ARRAYS = ("counts", "dac_codes", "q_offset", "meta")

#: Widest DAC handled: codes must fit comfortably in int64 and JSON.
_MAX_DAC_BITS = 32

#: Relative tolerance of :meth:`RunLog.check_period` (periods written as decimal text).
_PERIOD_RTOL = 1e-9

_INT_RE = re.compile(r"[+-]?[0-9]+")
_HASH_RE = re.compile(r"[0-9a-f]{64}")


class RunLogError(ValueError):
    """A run log or a run-log file is invalid.

    ``field`` names the offending field (``"counts"``, ``"period"``, ``"schema"``, a CSV column,
    ...); ``sample`` is the sample index k of a bad value, or None.
    """

    def __init__(self, field: str, message: str, sample: int | None = None) -> None:
        super().__init__(message)
        self.field = field
        self.sample = sample


@dataclass(frozen=True)
class _Electronics:
    """The electronics that :func:`sensors.counts_to_position` and
    :func:`sensors.dac_code_to_volts` read, taken from a log's own metadata so that a log converts
    to SI units without its robot file (and with exactly the sensors module's arithmetic)."""

    encoder_resolution: float
    dac_bits: int
    dac_lsb: float


@dataclass(frozen=True, eq=False, repr=False)
class RunLog:
    """One run on the robot (virtual or real), sampled every control period.

    Row k of ``counts`` and ``dac_codes`` belongs to ``t_k = k * period``: the counts read at
    ``t_k`` and the codes written right after them, held by the DAC until ``t_{k+1}``.

    Fields
        ``period`` [s]: the control period (0.01 for the bundled robot).
        ``counts`` (N, 3) int64: continuous (unwrapped) encoder counts, 0 at the homing reset.
        ``dac_codes`` (N, 3) int64: DAC codes in ``[0, 2**dac_bits - 1]``; ``2**(dac_bits-1)``
        is 0 V.
        ``q_offset`` (3,) [m]: slider positions at the homing reset (lower edge of count 0).
        ``encoder_resolution`` [m/count], ``dac_lsb`` [V/code], ``dac_bits`` [bit].
        ``robot_hash``: :meth:`RobotParams.file_hash` of the robot the run used.
        ``source``: where the log comes from, e.g. ``"simulation"`` or ``"hardware"``.
        ``description``: free text; ``extra``: free metadata, ``str`` keys to ``str``, ``int`` or
        finite ``float`` values (e.g. the excitation's description), stored read-only.

    The arrays are stored as read-only int64/float64 copies; N >= 2. Construction validates
    everything and raises :class:`RunLogError` naming the field (and the sample and its time for
    a bad value). Two logs compare equal when all arrays and metadata are equal.
    """

    period: float
    counts: NDArray[np.int64]
    dac_codes: NDArray[np.int64]
    q_offset: NDArray[np.float64]
    encoder_resolution: float
    dac_lsb: float
    dac_bits: int
    robot_hash: str
    source: str
    description: str = ""
    extra: Mapping[str, str | float | int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        setf = object.__setattr__
        setf(self, "period", check_positive("period", self.period, "s"))
        setf(self, "encoder_resolution",
             check_positive("encoder_resolution", self.encoder_resolution, "m/count"))
        setf(self, "dac_lsb", check_positive("dac_lsb", self.dac_lsb, "V"))
        bits = self.dac_bits
        if isinstance(bits, bool) or not isinstance(bits, int | np.integer):
            raise RunLogError("dac_bits", f"dac_bits must be an integer, got {bits!r}")
        if not 1 <= int(bits) <= _MAX_DAC_BITS:
            raise RunLogError("dac_bits", f"dac_bits = {bits} is outside [1, {_MAX_DAC_BITS}]")
        setf(self, "dac_bits", int(bits))
        counts = _sample_array("counts", self.counts, self.period)
        codes = _sample_array("dac_codes", self.dac_codes, self.period)
        if codes.shape != counts.shape:
            raise RunLogError("dac_codes", f"dac_codes has shape {codes.shape} but counts has "
                                           f"{counts.shape}: one row of each per sample")
        top = (1 << self.dac_bits) - 1
        bad = (codes < 0) | (codes > top)
        if bad.any():
            k, j = (int(i) for i in np.argwhere(bad)[0])
            raise RunLogError(
                "dac_codes", f"dac_codes[{k}, {j}] = {codes[k, j]} at sample {k} "
                             f"(t = {k * self.period:.3f} s) is outside [0, {top}] of a "
                             f"{self.dac_bits}-bit DAC", sample=k)
        setf(self, "counts", counts)
        setf(self, "dac_codes", codes)
        setf(self, "q_offset", _q_offset(self.q_offset))
        if not isinstance(self.robot_hash, str) or not _HASH_RE.fullmatch(self.robot_hash):
            raise RunLogError("robot_hash", "robot_hash must be a SHA-256 hex digest (64 "
                                            f"lowercase hex digits), got {self.robot_hash!r}")
        if not isinstance(self.source, str) or not self.source:
            raise RunLogError("source", f"source must be a non-empty string, got {self.source!r}")
        if not isinstance(self.description, str):
            raise RunLogError("description",
                              f"description must be a string, got {self.description!r}")
        setf(self, "extra", _extra(self.extra))

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_signals(cls, params: RobotParams, q_offset: ArrayLike, counts: ArrayLike,
                     dac_codes: ArrayLike, robot_hash: str, source: str, description: str,
                     extra: Mapping[str, str | float | int] | None = None) -> RunLog:
        """A log of ``counts`` and ``dac_codes`` (N, 3) recorded on the robot ``params``.

        ``period``, ``encoder_resolution``, ``dac_lsb`` and ``dac_bits`` come from ``params``
        (``control_period`` [s], ``encoder_resolution`` [m/count], ``dac_lsb`` [V], ``dac_bits``);
        ``q_offset`` [m] is the slider positions at the homing reset. Pass
        ``params.file_hash()`` as ``robot_hash`` for a log of this very robot file.
        """
        return cls(period=params.control_period, counts=np.asarray(counts),
                   dac_codes=np.asarray(dac_codes), q_offset=np.asarray(q_offset),
                   encoder_resolution=params.encoder_resolution, dac_lsb=params.dac_lsb,
                   dac_bits=params.dac_bits, robot_hash=robot_hash, source=source,
                   description=description, extra={} if extra is None else extra)

    # --- derived signals ----------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        """Number of samples N (control periods recorded)."""
        return int(self.counts.shape[0])

    @property
    def times(self) -> NDArray[np.float64]:
        """Sample times ``t_k = k * period`` [s], shape (N,), starting at 0."""
        return np.arange(self.n_samples, dtype=np.float64) * self.period

    @property
    def duration(self) -> float:
        """Time the run covers, ``N * period`` [s]: N periods, the last codes held until t_N."""
        return self.n_samples * self.period

    def positions(self) -> NDArray[np.float64]:
        """Slider positions [m], shape (N, 3): :func:`sensors.counts_to_position` of the counts.

        The centre of each count's interval, ``q_offset + (count + 0.5) * encoder_resolution``
        with the log's own resolution, exactly what :func:`sensors.encoder_reading` reported.
        """
        return sensors.counts_to_position(self._electronics(), self.counts, self.q_offset)

    def voltages(self) -> NDArray[np.float64]:
        """DAC output voltages [V], shape (N, 3), held over ``[t_k, t_{k+1})``.

        ``(code - 2**(dac_bits-1)) * dac_lsb`` by :func:`sensors.dac_code_to_volts` with the log's
        own ``dac_bits`` and ``dac_lsb``: what :func:`sensors.dac_output` gave for the command.
        """
        return sensors.dac_code_to_volts(self._electronics(), self.dac_codes)

    def _electronics(self) -> _Electronics:
        return _Electronics(self.encoder_resolution, self.dac_bits, self.dac_lsb)

    # --- checks -------------------------------------------------------------------------------
    def check_period(self, expected: float) -> None:
        """Raise :class:`RunLogError` unless ``period`` equals ``expected`` [s] (rel. 1e-9)."""
        expected = check_positive("expected_period", expected, "s")
        if not math.isclose(self.period, expected, rel_tol=_PERIOD_RTOL, abs_tol=0.0):
            raise RunLogError("period", f"log period {self.period:g} s differs from the robot's "
                                        f"control period {expected:g} s")

    def require_duration(self, min_seconds: float) -> None:
        """Raise :class:`RunLogError` if :attr:`duration` is shorter than ``min_seconds`` [s]."""
        if self.duration < min_seconds:
            raise RunLogError("duration", f"log is too short: {self.duration:.2f} s < "
                                          f"{min_seconds:.2f} s needed")

    # --- .npz files ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write the log to ``path`` (exactly that name: no ``.npz`` is appended)."""
        meta = json.dumps(self._meta(), allow_nan=False)
        with open(path, "wb") as f:
            np.savez_compressed(f, counts=self.counts, dac_codes=self.dac_codes,
                                q_offset=self.q_offset, meta=np.array(meta))

    @classmethod
    def load(cls, path: str | Path, expected_period: float | None = None) -> RunLog:
        """Read a log written by :meth:`save`, check its schema and validate it again.

        With ``expected_period`` [s] (e.g. ``params.control_period``) also check the period.
        Raises :class:`RunLogError` for an unreadable file, a missing array, a missing or unknown
        schema, missing or unknown metadata keys and any invalid value.
        """
        origin = str(path)
        try:
            with open(path, "rb") as f:
                magic = f.read(6)
            if not magic.startswith(b"PK\x03\x04") and not magic.startswith(b"\x93NUMPY"):
                # numpy would take any other bytes for a pickle and say so: say what it is
                raise RunLogError("file", f"{origin} is not an .npz archive (it starts with "
                                          f"{magic!r}, not a zip file's b'PK\\x03\\x04'); "
                                          "a run log is what RunLog.save or prs3 deploy "
                                          "--log writes")
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise RunLogError("file", f"{origin} is not an .npz archive (a bare .npy array)")
            with z:
                missing = [name for name in _NPZ_ARRAYS if name not in z.files]
                if missing:
                    raise RunLogError(missing[0], f"run log {origin} has no array "
                                                  f"{missing[0]!r} (found: {sorted(z.files)})")
                arrays = {name: z[name] for name in _NPZ_ARRAYS}
        except RunLogError:
            raise
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise RunLogError("file", f"cannot read run log {origin}: {exc}") from exc
        raw = arrays["meta"]
        if raw.shape != () or raw.dtype.kind != "U":
            raise RunLogError("meta", f"array 'meta' of {origin} must be a JSON string, got "
                                      f"dtype {raw.dtype} shape {raw.shape}")
        try:
            meta = json.loads(str(raw[()]))
        except json.JSONDecodeError as exc:
            raise RunLogError("meta", f"array 'meta' of {origin} is not JSON: {exc}") from exc
        log = cls._from_meta(meta, _META_KEYS, origin, counts=arrays["counts"],
                             dac_codes=arrays["dac_codes"], q_offset=arrays["q_offset"])
        if expected_period is not None:
            log.check_period(expected_period)
        return log

    # --- CSV files ----------------------------------------------------------------------------
    def to_csv(self, path: str | Path) -> None:
        """Write the log as text: ``# key: value`` lines (JSON values), columns, a row a sample."""
        meta = self._meta()
        meta["q_offset"] = [float(x) for x in self.q_offset]
        lines = [f"# {key}: {json.dumps(meta[key], allow_nan=False)}" for key in _CSV_KEYS]
        lines.append(",".join(CSV_COLUMNS))
        table = np.column_stack([np.arange(self.n_samples), self.counts, self.dac_codes])
        lines += [",".join(str(int(v)) for v in row) for row in table.tolist()]
        Path(path).write_text("\n".join(lines) + "\n")

    @classmethod
    def from_csv(cls, path: str | Path, expected_period: float | None = None) -> RunLog:
        """Read a log written by :meth:`to_csv` (or by hand in that form) and validate it.

        Rows are numbered from 0 after the column header and must run ``k = 0, 1, 2, ...``:
        a gap raises ``"sample k=17 missing (t = 0.170 s)"``, a repeated or earlier k raises too.
        Every field must be an integer literal (``"row 5, count1 is nan"`` otherwise). With
        ``expected_period`` [s] also check the period. Raises :class:`RunLogError`.
        """
        origin = str(path)
        try:
            text = Path(path).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise RunLogError("file", f"cannot read run log {origin}: {exc}") from exc
        lines = text.splitlines()
        meta: dict[str, Any] = {}
        i = 0
        while i < len(lines) and lines[i].startswith("#"):
            key, sep, value = lines[i][1:].partition(":")
            key = key.strip()
            if not sep or not key:
                raise RunLogError("header", f"line {i + 1} of {origin}: expected '# key: value', "
                                            f"got {lines[i]!r}")
            if key in meta:
                raise RunLogError(key, f"line {i + 1} of {origin}: {key!r} given twice")
            try:
                meta[key] = json.loads(value)
            except json.JSONDecodeError as exc:
                raise RunLogError(key, f"line {i + 1} of {origin}: value of {key!r} is not "
                                       f"JSON: {value.strip()!r}") from exc
            i += 1
        header = lines[i].strip() if i < len(lines) else ""
        if header != ",".join(CSV_COLUMNS):
            raise RunLogError("columns", f"line {i + 1} of {origin}: expected the column header "
                                         f"{','.join(CSV_COLUMNS)!r}, got {header!r}")
        _check_schema(meta, origin)
        if "period" not in meta:
            raise RunLogError("period", f"metadata of {origin} has no 'period'")
        period = check_positive("period", meta["period"], "s")
        rows = [(n + i + 2, line) for n, line in enumerate(lines[i + 1:]) if line.strip()]
        table = np.empty((len(rows), len(CSV_COLUMNS)), dtype=np.int64)
        for r, (lineno, line) in enumerate(rows):
            fields = line.split(",")
            if len(fields) != len(CSV_COLUMNS):
                raise RunLogError("row", f"row {r} (line {lineno} of {origin}) has "
                                         f"{len(fields)} fields, expected {len(CSV_COLUMNS)}",
                                  sample=r)
            for c, (name, s) in enumerate(zip(CSV_COLUMNS, fields, strict=True)):
                table[r, c] = _csv_int(s.strip(), name, r, lineno, origin)
            k = int(table[r, 0])
            if k > r:
                raise RunLogError("k", f"sample k={r} missing (t = {r * period:.3f} s): row {r} "
                                       f"(line {lineno} of {origin}) holds k={k}", sample=r)
            if k < r:
                raise RunLogError("k", f"row {r} (line {lineno} of {origin}): sample k={k} "
                                       f"repeated or out of order, expected k={r}", sample=r)
        log = cls._from_meta(meta, _CSV_KEYS, origin, counts=table[:, 1:4],
                             dac_codes=table[:, 4:7], q_offset=meta.get("q_offset"))
        if expected_period is not None:
            log.check_period(expected_period)
        return log

    # --- helpers ------------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        return {"schema": RUN_LOG_SCHEMA, "period": self.period,
                "encoder_resolution": self.encoder_resolution, "dac_lsb": self.dac_lsb,
                "dac_bits": self.dac_bits, "robot_hash": self.robot_hash, "source": self.source,
                "description": self.description, "extra": dict(self.extra)}

    @classmethod
    def _from_meta(cls, meta: Any, keys: tuple[str, ...], origin: str,
                   **arrays: Any) -> RunLog:
        _check_schema(meta, origin)
        missing = [k for k in keys if k not in meta]
        if missing:
            raise RunLogError(missing[0], f"metadata of {origin} has no {missing[0]!r}")
        unknown = sorted(set(meta) - set(keys))
        if unknown:
            raise RunLogError(unknown[0], f"metadata of {origin} has unknown keys {unknown}")
        if "q_offset" in meta and not isinstance(meta["q_offset"], list):
            raise RunLogError("q_offset", f"q_offset of {origin} must be a list of three "
                                          f"numbers, got {meta['q_offset']!r}")
        if not isinstance(meta["extra"], dict):
            raise RunLogError("extra", f"extra of {origin} must be a JSON object, "
                                       f"got {meta['extra']!r}")
        scalars = {k: meta[k] for k in _META_KEYS if k != "schema"}
        return cls(**scalars, **arrays)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RunLog):
            return NotImplemented
        return (np.array_equal(self.counts, other.counts)
                and np.array_equal(self.dac_codes, other.dac_codes)
                and np.array_equal(self.q_offset, other.q_offset)
                and self._meta() == other._meta())

    def __repr__(self) -> str:
        return (f"RunLog(source={self.source!r}, n_samples={self.n_samples}, "
                f"period={self.period!r}, description={self.description!r})")


# --- validation helpers -------------------------------------------------------------------------

def check_positive(name: str, value: Any, unit: str) -> float:
    """``value`` as a finite positive float; raises RunLogError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise RunLogError(name, f"{name} must be a number [{unit}], got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise RunLogError(name, f"{name} must be finite and positive, got {v} {unit}")
    return v


def _sample_array(name: str, x: Any, period: float) -> NDArray[np.int64]:
    """An (N, 3) integer array, N >= 2, as a read-only int64 copy."""
    arr = np.asarray(x)
    if arr.dtype.kind not in "iu":
        raise RunLogError(name, f"{name} must have an integer dtype, got {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RunLogError(name, f"{name} must have shape (N, 3), one column per slider, "
                                f"got {arr.shape}")
    if arr.shape[0] < 2:
        raise RunLogError(name, f"{name} has {arr.shape[0]} samples; a run log needs at least 2")
    if arr.dtype.kind == "u":
        big = arr > np.iinfo(np.int64).max
        if big.any():
            k, j = (int(i) for i in np.argwhere(big)[0])
            raise RunLogError(name, f"{name}[{k}, {j}] = {arr[k, j]} at sample {k} "
                                    f"(t = {k * period:.3f} s) does not fit int64", sample=k)
    out = arr.astype(np.int64, copy=True)
    out.setflags(write=False)
    return out


def _q_offset(x: Any) -> NDArray[np.float64]:
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RunLogError("q_offset", f"q_offset must be three numbers [m]: {exc}") from exc
    if arr.shape != (3,):
        raise RunLogError("q_offset", f"q_offset must have shape (3,), got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        j = int(np.argmax(bad))
        raise RunLogError("q_offset", f"q_offset[{j}] is {arr[j]}")
    arr.setflags(write=False)
    return arr


def _extra(extra: Any) -> Mapping[str, str | float | int]:
    if not isinstance(extra, Mapping):
        raise RunLogError("extra", f"extra must be a mapping of str to str/int/float, "
                                   f"got {type(extra).__name__}")
    out: dict[str, str | float | int] = {}
    for key, value in extra.items():
        if not isinstance(key, str) or not key:
            raise RunLogError("extra", f"extra keys must be non-empty strings, got {key!r}")
        if isinstance(value, bool | np.bool_):
            raise RunLogError("extra", f"extra[{key!r}] = {value!r}: booleans are not allowed "
                                       "(use 0/1 or a string)")
        if isinstance(value, str):
            out[key] = value
        elif isinstance(value, int | np.integer):
            out[key] = int(value)
        elif isinstance(value, float | np.floating) and math.isfinite(value):
            out[key] = float(value)
        else:
            raise RunLogError("extra", f"extra[{key!r}] = {value!r} must be a str, an int or a "
                                       "finite float")
    return MappingProxyType(out)


def _check_schema(meta: Any, origin: str) -> None:
    if not isinstance(meta, dict):
        raise RunLogError("meta", f"metadata of {origin} must be a JSON object, got {meta!r}")
    if "schema" not in meta:
        raise RunLogError("schema", f"{origin} has no schema: not a run log "
                                    f"(expected {RUN_LOG_SCHEMA!r})")
    if meta["schema"] != RUN_LOG_SCHEMA:
        raise RunLogError("schema", f"{origin} has unknown run-log schema {meta['schema']!r}; "
                                    f"this version reads {RUN_LOG_SCHEMA!r}")


def _csv_int(s: str, column: str, row: int, lineno: int, origin: str) -> int:
    if _INT_RE.fullmatch(s):
        return int(s)
    where = f"(line {lineno} of {origin})"
    if not s:
        raise RunLogError(column, f"row {row}, {column} is empty {where}", sample=row)
    try:
        v = float(s)
    except ValueError:
        v = None
    if v is not None and not math.isfinite(v):
        raise RunLogError(column, f"row {row}, {column} is {v} {where}", sample=row)
    raise RunLogError(column, f"row {row}, {column} = {s!r} is not an integer {where}",
                      sample=row)
