"""Register-level drivers of the PCI-1720 DAC card and the PCL-833 encoder counter card.

They talk only to a :class:`~hw_bridge.ports.PortIO` (``/dev/port``, ``ioperm``, a sysfs PCI
resource, or the :class:`~hw_bridge.emulator.CardEmulator`) and convert with
:mod:`prs3_env.robot.sensors`; register maps in ``docs/hardware.md``.

PCI-1720: immediate mode only (each channel's output follows its high-byte write), as the
mainline comedi driver uses it; the synchronized strobe, which no published driver uses, is not
relied on. PCL-833: counters read top, low, middle byte (the order of Advantech's DOS driver),
each twice, so that a read torn by a count changing between the byte reads is caught whether
or not the card latches the count.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.ports import JournalEntry, PortIO, check_port
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams

__all__ = ["ISA_PORTS", "PCI1720", "PCL833", "CardError", "TornReadError", "check_isa_base"]

#: the I/O ports an ISA card may decode: 10 address bits, above the motherboard's own block
ISA_PORTS = (0x100, 0x3FF)


class CardError(RuntimeError):
    """A card does not answer as its register map says."""


class TornReadError(CardError):
    """A counter gave inconsistent values on successive reads (count changing between byte
    reads, or a card that is not there)."""


def check_isa_base(base: int, size: int = 0x10) -> int:
    """``base`` of an ISA card's ``size``-byte block: inside 0x100-0x3FF and aligned to the
    block; ValueError naming it otherwise."""
    b = check_port(base)
    lo, hi = ISA_PORTS
    if not lo <= b <= hi + 1 - size:
        raise ValueError(f"PCL-833 base 0x{b:X} is outside the ISA I/O range 0x{lo:X}-0x"
                         f"{hi + 1 - size:X} (its switches set a 16-byte block there)")
    if b % size:
        raise ValueError(f"PCL-833 base 0x{b:X} is not a multiple of 0x{size:X} (the switches "
                         "set whole 16-byte blocks)")
    return b


@dataclass(frozen=True)
class StartReport:
    """What :meth:`PCI1720.safe_start` found and left: the range register before and after."""

    range_before: int
    range_after: int


def checked_codes(codes: ArrayLike, channels: int, max_code: int) -> list[int]:
    """``codes`` as ``channels`` DAC codes, each an integer in ``[0, max_code]``; a
    ``ValueError`` naming the entry otherwise (every DAC driver checks before it writes any)."""
    c = np.asarray(codes)
    if c.shape != (channels,):
        raise ValueError(f"codes must have shape ({channels},), got {c.shape}")
    values = c.tolist()
    for n, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= max_code:
            raise ValueError(f"codes[{n}] = {v!r} is not an integer in [0, {max_code}]")
    return values


class PCI1720:
    """Advantech PCI-1720: four 12-bit analog outputs, used in immediate mode.

    Channels 0-2 drive the three amplifiers; channel 3 is kept at 0 V (code 0x800).
    Construction writes nothing; call :meth:`safe_start` before the first command (or
    :meth:`resume` to take over cards another process started), and end with :meth:`zero`.
    """

    N_CHANNELS = 4
    N_USED = 3
    RANGE = 0x08
    STROBE = 0x09
    SYNC = 0x0F
    BOARD_ID = 0x14
    BIPOLAR_10V = 3
    ALL_BIPOLAR_10V = 0xFF
    SIZE = 0x20

    def __init__(self, io: PortIO, base: int, params: RobotParams) -> None:
        self.io = io
        self.base = check_port(base, 0xFFFF - self.SIZE + 1)
        self.params = params
        self.zero_code = sensors.dac_zero_code(params)
        self.max_code = (1 << params.dac_bits) - 1
        self.started = False

    def _write_channel(self, n: int, code: int) -> None:
        # low byte first: in immediate mode the output follows the high-byte write
        self.io.write8(self.base + 2 * n, code & 0xFF)
        self.io.write8(self.base + 2 * n + 1, (code >> 8) & 0x0F)

    def read_range(self) -> int:
        """The range register (2 bits per channel; comedi's driver reads it back too)."""
        return self.io.read8(self.base + self.RANGE)

    def board_id(self) -> int:
        """The board-ID switch (4 bits)."""
        return self.io.read8(self.base + self.BOARD_ID) & 0x0F

    def zero(self) -> None:
        """0x800 (0 V on the bipolar ranges) to all four channels; on a card not started yet,
        :meth:`safe_start` (0x800 on the power-on 0-5 V range would be +2.5 V)."""
        if not self.started:
            self.safe_start()
            return
        for n in range(self.N_CHANNELS):
            self._write_channel(n, self.zero_code)

    def safe_start(self) -> StartReport:
        """Bring every channel to 0 V on +-10 V, with the least output on the way.

        Immediate mode; each channel's low byte 0x00; then per channel its high byte 0x08
        (code 0x800) and at once its range bits to +-10 V. From the card's power-on state (all
        channels 0-5 V at code 0, i.e. 0 V) no order of writes avoids an intermediate output:
        the register map sets a channel's code and its range in separate writes. Writing the
        code first (+2.5 V on 0-5 V) for one register write per channel is the shortest and
        smallest of them (the range first would give -10 V until the code is written). A card
        whose hot reset kept +-10 V (jumper JP5) goes straight to 0 V. Raises
        :class:`CardError` if the range register does not read back +-10 V.
        """
        before = self.read_range()
        self.io.write8(self.base + self.SYNC, 0x00)
        for n in range(self.N_CHANNELS):
            self.io.write8(self.base + 2 * n, self.zero_code & 0xFF)
        value = before
        for n in range(self.N_CHANNELS):
            self.io.write8(self.base + 2 * n + 1, (self.zero_code >> 8) & 0x0F)
            value = (value & ~(0x3 << (2 * n))) | (self.BIPOLAR_10V << (2 * n))
            self.io.write8(self.base + self.RANGE, value)
        after = self.read_range()
        if after != self.ALL_BIPOLAR_10V:
            raise CardError(f"PCI-1720 range register reads 0x{after:02X} after writing 0x"
                            f"{self.ALL_BIPOLAR_10V:02X}: the card did not take the +-10 V range"
                            " (wrong resource file, or not a PCI-1720)")
        self.started = True
        return StartReport(before, after)

    def resume(self) -> None:
        """Take over a card another process started: immediate mode, and +-10 V checked (a
        card not yet started gets :meth:`safe_start`)."""
        if self.read_range() != self.ALL_BIPOLAR_10V:
            self.safe_start()
            return
        self.io.write8(self.base + self.SYNC, 0x00)
        self.started = True

    def write_codes(self, codes: ArrayLike) -> None:
        """Write the three amplifier channels' 12-bit codes (each output updates at once)."""
        if not self.started:
            raise RuntimeError("PCI1720.write_codes() before safe_start(): the output range is "
                               "not selected yet")
        for n, v in enumerate(checked_codes(codes, self.N_USED, self.max_code)):
            self._write_channel(n, v)

    def write_volts(self, volts: ArrayLike) -> NDArray[np.int64]:
        """Command amplifier voltages [V] (saturated and quantised); returns the codes."""
        codes = sensors.volts_to_dac_code(self.params, volts)
        self.write_codes(codes)
        return codes


def last_dac_codes(journal: Iterable[JournalEntry], card: str = "pci1720") -> dict[int, int]:
    """The last 12-bit code written to each PCI-1720 channel, from a register-write journal
    (channel n's low byte at offset 2n, its high nibble at 2n + 1, as
    :meth:`PCI1720._write_channel` writes them); channels never written are left out."""
    low: dict[int, int] = {}
    high: dict[int, int] = {}
    for entry in journal:
        if entry.card == card and entry.offset < 2 * PCI1720.N_CHANNELS:
            (low if entry.offset % 2 == 0 else high)[entry.offset // 2] = entry.value
    return {n: high[n] << 8 | low[n] for n in sorted(low.keys() & high.keys())}


class PCL833:
    """Advantech PCL-833: three 24-bit quadrature counters, read as continuous counts or metres.

    :meth:`configure` once, then :meth:`home` (or :meth:`reset_counters` / :meth:`attach` /
    :meth:`resume`) before reading. ``tear_tolerance`` [counts]: the largest difference between
    two successive reads of one counter taken as motion (at the motors' 0.33 m/s, 64 counts is
    the travel of half a millisecond; a torn read is off by 192 counts or more); ``max_reads``:
    reads of one counter before it is declared torn.
    """

    N_CHANNELS = 3
    MODE_X4 = 3
    RESET = 0x07
    SIZE = 0x10

    def __init__(self, io: PortIO, base: int, params: RobotParams, tear_tolerance: int = 64,
                 max_reads: int = 4) -> None:
        self.io = io
        self.base = check_port(base, 0xFFFF - self.SIZE + 1)
        self.params = params
        self.tear_tolerance = tear_tolerance
        self.max_reads = max_reads
        self.bits = params.encoder_counter_bits
        self.unwrapper = sensors.CounterUnwrapper(self.bits, self.N_CHANNELS)
        self.q_offset: NDArray[np.float64] | None = None
        self.last_raw: NDArray[np.int64] | None = None
        self.torn_reads = 0   # reads repeated because two values disagreed

    def probe(self) -> list[int]:
        """The 16 bytes read at the card's ports (an absent card reads 0xFF on all)."""
        return [self.io.read8(self.base + off) for off in range(self.SIZE)]

    def configure(self) -> None:
        """x4 quadrature, software latch, latch-on-overflow off, 24-bit cascade."""
        b, w = self.base, self.io.write8
        for c in range(self.N_CHANNELS):
            w(b + c, self.MODE_X4)
        for c in range(self.N_CHANNELS):
            w(b + 3 + c, 0x00)
        w(b + 6, 0x07)
        w(b + 8, 0x00)

    def _ports(self, channels: list[int]) -> list[int]:
        """The counters' byte ports in reading order: top, low, middle (Advantech's order)."""
        return [self.base + 4 * c + off for c in channels for off in (2, 0, 1)]

    def _read_counters(self, channels: list[int]) -> list[int]:
        """One 24-bit value per counter, its bytes read top, low, middle. A port that offers
        ``read_many`` (the emulator, the card server's client) does the reads, in that
        order, at once."""
        ports = self._ports(channels)
        many = getattr(self.io, "read_many", None)
        data = many(ports) if many is not None else [self.io.read8(p) for p in ports]
        return [data[3 * i] << 16 | data[3 * i + 2] << 8 | data[3 * i + 1]
                for i in range(len(channels))]

    def read_counter(self, channel: int) -> int:
        """One 24-bit value of a counter, bytes read top, low, middle (Advantech's order)."""
        return self._read_counters([channel])[0]

    def _difference(self, a: int, b: int) -> int:
        """b - a on the counter's circle, in [-2**(bits-1), 2**(bits-1))."""
        half = 1 << (self.bits - 1)
        return (b - a + half) % (1 << self.bits) - half

    def read_raw(self) -> NDArray[np.int64]:
        """The three 24-bit register values, each confirmed by a second read within
        ``tear_tolerance`` counts; :class:`TornReadError` after ``max_reads`` disagreeing
        reads."""
        channels = list(range(self.N_CHANNELS))
        both = self._read_counters(channels * 2)  # each counter, then each again
        first, second = both[:self.N_CHANNELS], both[self.N_CHANNELS:]
        out = []
        for c in channels:
            previous, value = first[c], second[c]
            values = [previous, value]
            while abs(self._difference(previous, value)) > self.tear_tolerance:
                self.torn_reads += 1
                if len(values) >= self.max_reads:
                    raise TornReadError(
                        f"PCL-833 counter {c} gave {len(values)} disagreeing values "
                        f"{', '.join(f'0x{v:06X}' for v in values)}: torn reads or a failing "
                        "card")
                previous, value = value, self.read_counter(c)
                values.append(value)
            out.append(value)
        raw = np.array(out, dtype=np.int64)
        self.last_raw = raw
        return raw

    def attach(self, counts: ArrayLike = 0) -> None:
        """Take the present register values as continuous ``counts`` (no card reset)."""
        self.unwrapper.reset(self.read_raw(), counts)

    def resume(self, raw: ArrayLike, counts: ArrayLike, q_offset: ArrayLike) -> None:
        """Take over counters another process homed: register values ``raw`` were continuous
        ``counts`` when last read there, and ``q_offset`` [m] is their origin."""
        self.unwrapper.reset(raw, counts)
        self.last_raw = np.array(raw, dtype=np.int64)
        self.q_offset = np.array(q_offset, dtype=np.float64)

    def reset_counters(self) -> None:
        """Pulse the counter-reset register (all channels) and start counting from 0."""
        self.io.write8(self.base + self.RESET, 0x07)
        self.io.write8(self.base + self.RESET, 0x00)
        self.attach(0)

    def home(self, q_offset: ArrayLike, reset: bool = True) -> None:
        """The sliders are at ``q_offset`` [m] now: reset the counters there (unless
        ``reset=False``, when the counters were already reset at those positions) and use it
        as the origin of :meth:`read_positions`."""
        off = np.array(q_offset, dtype=np.float64)
        if off.shape != (self.N_CHANNELS,) or not np.isfinite(off).all():
            raise ValueError(f"q_offset must be three finite positions [m], got {off!r}")
        if reset:
            self.reset_counters()
        elif self.unwrapper.counts is None:
            raise RuntimeError("home(reset=False) before reset_counters() or attach()")
        self.q_offset = off

    def read_counts(self) -> NDArray[np.int64]:
        """Continuous counts since the reset, int64 (3,)."""
        if self.unwrapper.counts is None:
            raise RuntimeError("PCL833.read_counts() before reset_counters(), attach() or home()")
        return self.unwrapper.update(self.read_raw())

    def read_positions(self) -> NDArray[np.float64]:
        """Slider positions [m] (centre of the count interval, see sensors.counts_to_position)."""
        if self.q_offset is None:
            raise RuntimeError("PCL833.read_positions() before home(q_offset)")
        return sensors.counts_to_position(self.params, self.read_counts(), self.q_offset)
