"""Sensor and actuator-interface model of the real robot: encoders (PCL-833) and DAC (PCI-1720).

This is the one model of what the cards measure and output, shared by the Gymnasium environment
(to give the simulated controller exactly what the real one sees) and by the hardware bridge (to
turn register values into SI units and back). Everything is a pure function of the robot's
electronics (a :class:`~prs3_env.robot.params.RobotParams`, or anything with the attributes of
:class:`EncoderSpec` / :class:`DacSpec`, such as a run log's own metadata), except
:class:`CounterUnwrapper`, which keeps the state the bridge needs to unwrap the counters. SI units
throughout: slider positions in m, voltages in V.

Encoders
    An incremental quadrature encoder on each motor, counted x4 by the PCL-833, gives one count per
    ``params.encoder_resolution`` = lead / (4 lines) metres of slider travel (2.5 um for the
    bundled robot). Counting starts at the homing reset: the slider position ``q_offset`` at
    which the counter was reset is taken as the lower edge of count 0, so the continuous count is
    ``floor((q - q_offset) / resolution)``. The card's counters are ``encoder_counter_bits`` wide
    (24 bits; 48 when cascaded) and wrap; :func:`wrap_counts` gives the register value and
    :class:`CounterUnwrapper` recovers the continuous count from successive register reads.

DAC
    The PCI-1720 on its bipolar range +-``dac_range`` V with ``dac_bits`` bits (12): code
    ``2**(bits-1)`` (0x800) is 0 V and one code is ``params.dac_lsb`` = 2 range / 2**bits V, so
    the codes span [-range, +range - lsb]: +range itself is not reachable.

Integer results are ``np.int64`` arrays, voltages and positions ``np.float64`` arrays, with the
shape of the input (0-d arrays for scalar inputs). Invalid input raises :class:`ValueError` naming
the offending component.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from prs3_env.robot.compiled import jit

__all__ = [
    "CounterSpec",
    "CounterUnwrapper",
    "DacSpec",
    "EncoderSpec",
    "counts_to_position",
    "dac_code_to_volts",
    "dac_output",
    "dac_output_into",
    "dac_zero_code",
    "encoder_reading",
    "encoder_counts_into",
    "encoder_resolution",
    "position_to_counts",
    "volts_to_dac_code",
    "wrap_counts",
]

#: Guard added to the count value before flooring [counts]: a position that is an exact multiple
#: of the resolution above ``q_offset`` must give that count although ``(q - q_offset) / res`` may
#: come out a few 1e-11 below it in floating point. 1e-9 counts is 2.5e-15 m at 2.5 um per count,
#: far below any physical effect, and exceeds the floating error for |q| up to several metres.
_COUNT_GUARD = 1e-9

#: Widest counter this model handles: register values and their differences must fit np.int64.
_MAX_COUNTER_BITS = 63

#: Largest continuous count accepted [counts]: keeps every count and difference inside np.int64.
_MAX_COUNT = 2**62


class EncoderSpec(Protocol):
    """What the encoder model reads of a robot: the slider travel per count [m/count]."""

    @property
    def encoder_resolution(self) -> float: ...


class CounterSpec(Protocol):
    """What the counter-wrap model reads of a robot: the counter width [bit]."""

    @property
    def encoder_counter_bits(self) -> int: ...


class DacSpec(Protocol):
    """What the DAC model reads of a robot: resolution [bit] and step [V] (the bipolar range
    is ``dac_lsb * 2**dac_bits / 2``)."""

    @property
    def dac_bits(self) -> int: ...

    @property
    def dac_lsb(self) -> float: ...


# --- input checking -----------------------------------------------------------------------------

def _index(idx: tuple[int | np.integer, ...]) -> str:
    """``(1,)`` -> ``"[1]"``, ``(4, 1)`` -> ``"[4, 1]"``, ``()`` -> ``""``."""
    return "[" + ", ".join(str(int(i)) for i in idx) + "]" if idx else ""


def _first(mask: NDArray[np.bool_]) -> tuple[int, ...]:
    """Index of the first True entry of ``mask`` (which has at least one)."""
    return tuple(int(i) for i in np.argwhere(mask)[0])


def _finite_array(name: str, x: ArrayLike) -> NDArray[np.float64]:
    """``x`` as a float64 array; raises ValueError naming the first non-finite component."""
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numbers: {exc}") from exc
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = _first(bad)
        raise ValueError(f"{name}{_index(idx)} is {arr[idx]}")
    return arr


def _integer_array(name: str, x: ArrayLike) -> NDArray[np.int64]:
    """``x`` as an int64 array; raises ValueError naming the first non-integer component.

    Integer-valued floats (``3.0``) are accepted; booleans, fractions, NaN, inf and values beyond
    +-2**63 are not.
    """
    arr = np.asarray(x)
    if arr.dtype == np.bool_:
        raise ValueError(f"{name} must be integers, got booleans")
    if np.issubdtype(arr.dtype, np.signedinteger):
        return arr.astype(np.int64)
    if np.issubdtype(arr.dtype, np.unsignedinteger):
        big = arr > np.iinfo(np.int64).max
        if big.any():
            idx = _first(big)
            raise ValueError(f"{name}{_index(idx)} = {arr[idx]} does not fit a 64-bit count")
        return arr.astype(np.int64)
    if arr.dtype == object:  # Python ints too large for int64, mixed lists, ...
        flat = arr.reshape(-1)
        for k, v in enumerate(flat):
            ok = isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)
            if ok and -(2**63) <= int(v) < 2**63:
                continue
            if isinstance(v, float | np.floating) and np.isfinite(v) and float(v).is_integer():
                continue
            at = np.unravel_index(k, arr.shape) if arr.ndim else ()
            raise ValueError(f"{name}{_index(at)} = {v!r} is not a 64-bit integer")
        arr = np.array([int(v) for v in flat], dtype=np.int64).reshape(arr.shape)
        return arr
    try:
        f = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be integers: {exc}") from exc
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(f) | (f != np.floor(f)) | (np.abs(f) >= 2.0**63)
    if bad.any():
        idx = _first(bad)
        raise ValueError(f"{name}{_index(idx)} = {f[idx]} is not an integer")
    return f.astype(np.int64)


def _check_channels(name: str, arr: NDArray) -> None:
    """Encoder arrays hold the three sliders: shape (3,) or (N, 3)."""
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3), got {arr.shape}")


def _offset_array(q_offset: ArrayLike) -> NDArray[np.float64]:
    off = _finite_array("q_offset", q_offset)
    if off.shape not in ((), (3,)):
        raise ValueError(f"q_offset must be a scalar or have shape (3,), got {off.shape}")
    return off


def _check_bits(bits: int, what: str = "bits") -> int:
    if isinstance(bits, bool) or not isinstance(bits, int | np.integer):
        raise ValueError(f"{what} must be an integer, got {bits!r}")
    if not 1 <= int(bits) <= _MAX_COUNTER_BITS:
        raise ValueError(f"{what} = {bits} is outside [1, {_MAX_COUNTER_BITS}]: "
                         "register values must fit a signed 64-bit integer")
    return int(bits)


# --- encoder ------------------------------------------------------------------------------------

def encoder_resolution(params: EncoderSpec) -> float:
    """Slider travel per encoder count [m/count]: ``params.encoder_resolution`` = lead/(4 lines)."""
    return params.encoder_resolution


def position_to_counts(params: EncoderSpec, q: ArrayLike, q_offset: ArrayLike) -> NDArray[np.int64]:
    """Continuous (unwrapped) encoder counts for slider positions ``q`` [m].

    ``q`` has shape (3,) or (N, 3) (one column per slider); ``q_offset`` [m], a scalar or shape
    (3,), is the slider position at which the counter was reset (homing), the lower edge of count
    0. Returns ``floor((q - q_offset) / resolution)`` as int64 with the shape of ``q``: a slider
    anywhere in ``[q_offset + n res, q_offset + (n + 1) res)`` reads count n, negative below the
    homing position. A tiny guard (1e-9 count) makes exact multiples of the resolution map to
    their count despite floating-point error.

    Raises ValueError naming the component if ``q`` or ``q_offset`` is not finite, and if a count
    would exceed +-2**62.
    """
    qa = _finite_array("q", q)
    _check_channels("q", qa)
    off = _channels(_offset_array(q_offset))
    rows = np.ascontiguousarray(qa.reshape(-1, 3))
    counts = np.empty(rows.shape, dtype=np.int64)
    bad = counts_into(params.encoder_resolution, rows, off, counts)
    if bad >= 0:
        idx = np.unravel_index(bad, qa.shape) if qa.ndim == 2 else (bad,)
        x = (qa[idx] - off[bad % 3]) / params.encoder_resolution
        raise ValueError(f"q{_index(idx)} = {qa[idx]} m is {x:.3g} counts from q_offset: "
                         "beyond a 64-bit count")
    return counts.reshape(qa.shape)


def counts_to_position(params: EncoderSpec, counts: ArrayLike,
                       q_offset: ArrayLike) -> NDArray[np.float64]:
    """Slider position estimate [m] from continuous encoder counts, shape (3,) or (N, 3).

    Returns ``q_offset + (counts + 0.5) * resolution``: the centre of the count's interval
    ``[q_offset + n res, q_offset + (n + 1) res)`` (see :func:`position_to_counts`). This choice
    makes the estimate unbiased, with a quantisation error in (-res/2, +res/2] (RMS res/sqrt(12)
    for a uniformly distributed position), where the interval's lower edge would be biased by
    -res/2 and have errors up to a full count.

    Raises ValueError naming the component if a count is not an integer or ``q_offset`` is not
    finite.
    """
    n = _integer_array("counts", counts)
    _check_channels("counts", n)
    out = np.empty(n.shape, dtype=np.float64)
    positions_into(params.encoder_resolution, np.ascontiguousarray(n.reshape(-1, 3)),
                   _channels(_offset_array(q_offset)), out.reshape(-1, 3))
    return out


def wrap_counts(params: CounterSpec, counts: ArrayLike) -> NDArray[np.int64]:
    """Raw register value of an ``encoder_counter_bits``-bit counter for continuous ``counts``.

    ``counts mod 2**bits`` (two's-complement wrap), int64 values in [0, 2**bits), any shape: with
    24 bits, count -1 reads 0xFFFFFF and count 2**24 reads 0. This assumes the counter was reset
    to 0 at count 0; the PCL-833 can also reset to mid-scale (0x800000), in which case add
    ``2**(bits-1)`` to the counts first (and tell :meth:`CounterUnwrapper.reset`).

    Raises ValueError naming the component if a count is not an integer.
    """
    bits = _check_bits(params.encoder_counter_bits, "encoder_counter_bits")
    n = _integer_array("counts", counts)
    return np.bitwise_and(n, np.int64((1 << bits) - 1))


def encoder_reading(params: EncoderSpec, q: ArrayLike, q_offset: ArrayLike) -> NDArray[np.float64]:
    """Slider positions [m] the real robot reports for true positions ``q`` [m].

    The whole chain ``q -> counts -> position``: :func:`position_to_counts` then
    :func:`counts_to_position`, shape (3,) or (N, 3) like ``q``. The wrap of the counter registers
    drops out (the bridge unwraps with :class:`CounterUnwrapper`), so only the quantisation
    remains: the error lies in (-res/2, +res/2]. This runs every control period, so it takes a
    fast path for finite input (same arithmetic, checks only when something is wrong).
    """
    qa = np.asarray(q, dtype=np.float64)
    off = np.asarray(q_offset, dtype=np.float64)
    if qa.shape[-1:] == (3,) and qa.ndim <= 2 and off.shape in ((), (3,)):
        rows = np.ascontiguousarray(qa.reshape(-1, 3))
        off3 = _channels(off)
        counts = np.empty(rows.shape, dtype=np.int64)
        out = np.empty(rows.shape, dtype=np.float64)
        if encoder_rows_into(params.encoder_resolution, rows, off3, off3, counts, out) < 0:
            return out.reshape(qa.shape)
    # something is wrong (a non-finite value, a count beyond 64 bits, a shape): say what
    return counts_to_position(params, position_to_counts(params, q, q_offset), q_offset)


class CounterUnwrapper:
    """Unwraps raw ``bits``-bit counter register values into continuous counts.

    Call :meth:`reset` once with a register reading and the continuous count it stands for, then
    :meth:`update` with every new reading. Between two updates each channel must move by fewer
    than ``2**(bits-1)`` counts (8 388 608 for 24 bits, about 21 m of slider travel at 2.5 um per
    count, while the motors' rated 2000 rpm gives about 0.33 m/s): the difference of two readings
    is taken modulo ``2**bits`` and mapped into ``[-2**(bits-1), 2**(bits-1))``, the shortest
    path. Invalid input raises before any state changes.
    """

    def __init__(self, bits: int, n_channels: int = 3) -> None:
        self._bits = _check_bits(bits)
        if isinstance(n_channels, bool) or not isinstance(n_channels, int) or n_channels < 1:
            raise ValueError(f"n_channels must be a positive integer, got {n_channels!r}")
        self._n = n_channels
        self._mask = np.uint64((1 << self._bits) - 1)
        self._shift = np.uint64(64 - self._bits)
        self._raw: NDArray[np.int64] | None = None
        self._counts: NDArray[np.int64] | None = None

    @property
    def bits(self) -> int:
        """Counter width [bit]."""
        return self._bits

    @property
    def n_channels(self) -> int:
        """Number of counter channels."""
        return self._n

    @property
    def counts(self) -> NDArray[np.int64] | None:
        """Continuous counts after the last reset or update (a copy), None before :meth:`reset`."""
        return None if self._counts is None else self._counts.copy()

    def reset(self, raw: ArrayLike, counts: ArrayLike | None = None) -> None:
        """Set the reference: register values ``raw`` correspond to continuous ``counts``.

        ``raw`` has shape (n_channels,), integers in [0, 2**bits); ``counts`` (default 0, e.g.
        right after the card's counter reset) is a scalar or has shape (n_channels,).
        """
        r = self._check_raw(raw)
        if counts is None:
            c = np.zeros(self._n, dtype=np.int64)
        else:
            c = _integer_array("counts", counts)
            if c.shape not in ((), (self._n,)):
                raise ValueError(f"counts must be a scalar or have shape ({self._n},), "
                                 f"got {c.shape}")
            big = np.abs(c) >= _MAX_COUNT
            if big.any():
                idx = _first(big)
                raise ValueError(f"counts{_index(idx)} is beyond +-2**62")
            c = np.broadcast_to(c, (self._n,)).copy()
        self._raw = r
        self._counts = c

    def update(self, raw: ArrayLike) -> NDArray[np.int64]:
        """Continuous counts, int64 shape (n_channels,), for new register values ``raw``.

        Raises RuntimeError before :meth:`reset`, ValueError naming the channel for a raw value
        outside [0, 2**bits) or not an integer.
        """
        if self._raw is None or self._counts is None:
            raise RuntimeError("CounterUnwrapper.update() called before reset(): call "
                               "reset(raw, counts) with a first register reading to set the "
                               "reference count")
        r = self._check_raw(raw)
        # Difference modulo 2**bits in uint64, then sign-extended from `bits` bits: the shortest
        # path in [-2**(bits-1), 2**(bits-1)).
        d = (r.astype(np.uint64) - self._raw.astype(np.uint64)) & self._mask
        step = (d << self._shift).view(np.int64) >> self._shift.astype(np.int64)
        self._counts = self._counts + step
        self._raw = r
        return self._counts.copy()

    def _check_raw(self, raw: ArrayLike) -> NDArray[np.int64]:
        r = _integer_array("raw", raw)
        if r.shape != (self._n,):
            raise ValueError(f"raw must have shape ({self._n},), one value per channel, "
                             f"got {r.shape}")
        bad = (r < 0) | (r >= (1 << self._bits))
        if bad.any():
            ch = int(np.argmax(bad))
            raise ValueError(f"raw[{ch}] = {r[ch]} (channel {ch}) is outside [0, 2**{self._bits})"
                             f" = [0, {1 << self._bits}) of a {self._bits}-bit counter")
        return r


# --- DAC ----------------------------------------------------------------------------------------

def dac_zero_code(params: DacSpec) -> int:
    """DAC code of 0 V on the bipolar range, ``2**(dac_bits-1)`` (0x800 for 12 bits)."""
    return 1 << (params.dac_bits - 1)


def volts_to_dac_code(params: DacSpec, volts: ArrayLike) -> NDArray[np.int64]:
    """DAC codes for desired output voltages [V], int64 with the shape of ``volts``.

    ``code = round(volts / lsb) + 2**(dac_bits-1)`` (``np.rint``, ties to even), clipped to
    ``[0, 2**dac_bits - 1]``. Voltages beyond the range saturate to the end codes as the hardware
    does: +dac_range V and above give the top code (+dac_range - lsb V), -dac_range V and below
    give code 0 (-dac_range V). That saturation is the documented behaviour, not an error.

    Raises ValueError naming the component and value for NaN or inf (e.g. "voltage[1] is nan").
    """
    zero = dac_zero_code(params)
    return _dac_steps(params, volts).astype(np.int64) + zero


def dac_code_to_volts(params: DacSpec, code: ArrayLike) -> NDArray[np.float64]:
    """Output voltage [V] of DAC codes: ``(code - 2**(dac_bits-1)) * lsb``, float64.

    Code 0 gives -dac_range, ``2**(dac_bits-1)`` exactly 0.0 V, the top code +dac_range - lsb.
    Raises ValueError naming the component for a non-integer code or one outside
    ``[0, 2**dac_bits - 1]``.
    """
    c = _integer_array("code", code)
    top = (1 << params.dac_bits) - 1
    bad = (c < 0) | (c > top)
    if bad.any():
        idx = _first(bad)
        raise ValueError(f"code{_index(idx)} = {c[idx]} is outside [0, {top}] of a "
                         f"{params.dac_bits}-bit DAC")
    return (c - dac_zero_code(params)).astype(np.float64) * params.dac_lsb


def dac_output(params: DacSpec, volts: ArrayLike) -> NDArray[np.float64]:
    """Voltage [V] the DAC actually outputs for desired voltages ``volts`` [V].

    Saturation and quantisation: ``dac_code_to_volts(volts_to_dac_code(volts))``. Inside
    ``[-dac_range - lsb/2, dac_range - lsb/2]`` the error is at most lsb/2; beyond, the output
    stays at the end codes. Raises ValueError for NaN or inf like :func:`volts_to_dac_code`.
    Runs every control period: one command per channel (a 1-D array of up to 8 values) takes a
    plain-float path, larger arrays a vectorised one; both round half to even like ``np.rint``.
    """
    return _dac_steps(params, volts) * params.dac_lsb


def _dac_steps(params: DacSpec, volts: ArrayLike) -> NDArray[np.float64]:
    """``code - zero code`` of each voltage (:func:`dac_step`), float64 with the shape of
    ``volts``; ValueError naming the first non-finite component."""
    v = np.asarray(volts, dtype=np.float64)
    flat = np.ascontiguousarray(v.reshape(-1))
    steps = np.empty(flat.shape, dtype=np.float64)
    bad = dac_steps_into(params.dac_lsb, dac_zero_code(params), flat, steps)
    if bad >= 0:
        _finite_array("voltage", volts)  # raises, naming the component
    return steps.reshape(v.shape)


# --- the formulas, compiled: every path above and the step pipeline call these -----------------

def _channels(offset: NDArray[np.float64]) -> NDArray[np.float64]:
    """A per-slider offset (a scalar or shape (3,)) as a contiguous (3,) array."""
    return np.ascontiguousarray(np.broadcast_to(offset, (3,)), dtype=np.float64)


@jit
def count_of(x):  # pragma: no cover
    """The encoder count of a position ``x`` counts above homing (finite, below +-2**62):
    ``floor(x + guard)``, the count whose interval ``[n, n + 1)`` holds it."""
    return math.floor(x + _COUNT_GUARD)


@jit
def centre_of(origin, n, resolution):  # pragma: no cover
    """The position [m] the controller reads for count ``n``: the centre of its interval above
    ``origin`` [m], ``origin + (n + 0.5) resolution``."""
    return origin + (n + 0.5) * resolution


@jit
def dac_step(volts, lsb, zero_code):  # pragma: no cover
    """``code - zero_code`` of the PCI-1720 for a finite voltage [V]: ``rint(volts / lsb)``
    (round half to even), saturated at the end codes ``[-zero_code, zero_code - 1]`` as the
    card does."""
    n = np.rint(volts / lsb)
    if n < -zero_code:
        return -float(zero_code)
    if n > zero_code - 1:
        return float(zero_code - 1)
    return n


@jit
def count_since(q, homed, resolution):  # pragma: no cover
    """One channel's count (:func:`count_of`) of position ``q`` [m] since homing at ``homed``
    [m]: (True, count), or (False, 0) when it would be non-finite or beyond +-2**62."""
    x = (q - homed) / resolution
    if not abs(x) < _MAX_COUNT:
        return False, 0
    return True, count_of(x)


@jit
def counts_into(resolution, q, homed, counts):  # pragma: no cover
    """:func:`count_of` of positions ``q`` (N, 3) [m] since homing at ``homed`` (3,) [m] into
    ``counts`` (N, 3); -1, or the flat index of the first position whose count would be
    non-finite or beyond +-2**62 (``counts`` then unfinished)."""
    for i in range(q.shape[0]):
        for j in range(3):
            ok, n = count_since(q[i, j], homed[j], resolution)
            if not ok:
                return 3 * i + j
            counts[i, j] = n
    return -1


@jit
def positions_into(resolution, counts, origin, out):  # pragma: no cover
    """:func:`centre_of` of counts (N, 3) from ``origin`` (3,) [m] into ``out`` (N, 3)."""
    for i in range(counts.shape[0]):
        for j in range(3):
            out[i, j] = centre_of(origin[j], counts[i, j], resolution)


@jit
def encoder_rows_into(resolution, q, homed, origin, counts, out):  # pragma: no cover
    """The encoders of positions ``q`` (N, 3) [m]: the counts since homing at ``homed`` into
    ``counts``, their positions from ``origin`` into ``out`` (:func:`counts_into` then
    :func:`positions_into`); -1 or the first bad flat index as :func:`counts_into`."""
    bad = counts_into(resolution, q, homed, counts)
    if bad < 0:
        positions_into(resolution, counts, origin, out)
    return bad


@jit
def encoder_counts_into(resolution, q, homed, origin, counts, out):  # pragma: no cover
    """The encoders of three finite positions ``q`` (3,) [m], for the step pipeline: the counts
    since homing at ``homed`` [m] (:func:`count_of`) into ``counts``, and their positions from
    ``origin`` [m], what the controller takes count 0 for (:func:`centre_of`), into ``out``.
    Returns -1, or the first channel whose count would be non-finite or beyond +-2**62
    (``counts``, ``out`` then unfinished; the caller reports it with
    :func:`position_to_counts`'s message)."""
    for j in range(3):
        ok, n = count_since(q[j], homed[j], resolution)
        if not ok:
            return j
        counts[j] = n
        out[j] = centre_of(origin[j], n, resolution)
    return -1


@jit
def dac_steps_into(lsb, zero_code, volts, steps):  # pragma: no cover
    """:func:`dac_step` of voltages ``volts`` (flat) into ``steps``; -1, or the index of the
    first non-finite voltage (``steps`` then unfinished)."""
    for i in range(volts.shape[0]):
        if not math.isfinite(volts[i]):
            return i
        steps[i] = dac_step(volts[i], lsb, zero_code)
    return -1


@jit
def dac_output_into(lsb, zero_code, volts, out):  # pragma: no cover
    """:func:`dac_output` of three finite voltages [V] into ``out``, for the step pipeline;
    ``zero_code`` is :func:`dac_zero_code`. The caller checks that the voltages are finite."""
    for i in range(3):
        out[i] = lsb * dac_step(volts[i], lsb, zero_code)
