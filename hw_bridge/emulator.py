"""Register-level emulator of the PCI-1720 and PCL-833 cards, driving the simulated plant.

:class:`CardEmulator` is a :class:`~hw_bridge.ports.PortIO`: the drivers of
:mod:`hw_bridge.cards` talk to it exactly as to ``/dev/port``. :meth:`CardEmulator.advance`
runs the :class:`~prs3_env.sim.Plant` for a control period with the amplifier inputs as they
were over it: the previous period's until the DAC was written, the new ones after. When a write
falls within the period is ``dac_delay`` seconds after the period's start in simulated time
(the loop's computation takes none there; default the environments' 5 ms, so that a rehearsal
sees the timing the environments simulate), or the time a paced backend measured and passed to
:meth:`CardEmulator.set_write_time`.

Its register behaviour follows the cards' documentation (``docs/hardware.md``), not what the
drivers assume:

* PCI-1720 (default base 0xE000, 32 bytes): power-on state as Advantech documents it and
  comedi's driver notes: every channel on the 0-5 V range at code 0 (0 V out), immediate
  mode. In immediate mode a channel's output follows the write of its high byte (with the low
  byte written before); in synchronized mode (+0x0F bit 0) the codes wait for a write to the
  strobe register +0x09. The range register +0x08 reads back; +0x14 reads the 4-bit board-ID
  switch. A hot reset with jumper JP5 set keeps the last state (``power_on_codes``,
  ``power_on_range``).
* PCL-833 (default base 0x300, 16 bytes): a counter counts only in a quadrature mode selected
  by its mode register (1, 2, 3 = x1, x2, x4; the power-on mode is not documented: the
  emulator assumes 0, not counting, so a driver that forgets to configure the card fails).
  The register map documents a software latch but not which byte read latches, so by default
  nothing latches (``latch="none"``: every byte read returns that byte of the live count);
  ``latch="top"`` makes a read of the top byte latch the count for the other two.
  ``drift_per_read`` moves a count between byte reads (a slider moving during the read).
* Ports of neither card read 0xFF (a floating ISA bus) and ignore writes (journaled as
  "unmapped"): a driver with a wrong base address reads 0xFF everywhere.

Wiring faults for rehearsals and commissioning: ``encoder_sign`` (an encoder counting the wrong
way), ``encoder_map`` (encoder channel c reads slider ``encoder_map[c]``), ``encoder_scale``
(counts per metre off by that factor), ``dac_map`` (DAC channel n drives the amplifier of
slider ``dac_map[n]``), ``motor_sign`` (a drive wired the wrong way), ``amplifiers_enabled``
(the enable chain: open, the amplifiers get 0 V whatever the DAC outputs).

:attr:`CardEmulator.unsafe_events` records every output of more than 10 mV a channel gives
before the driver's first command to it on the +-10 V range (a start-up transient), with how
many register writes and how much simulated time it lasted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.ports import JournalEntry, PortIO, check_port, check_value
from prs3_env.robot import sensors
from prs3_env.sim.plant import DEFAULT_COMPUTE_DELAY, Plant

__all__ = ["LATCH_MODES", "RANGES", "CardEmulator", "UnsafeEvent"]

#: PCI-1720 range-register value -> (low, high) output voltage [V].
RANGES = {0: (0.0, 5.0), 1: (0.0, 10.0), 2: (-5.0, 5.0), 3: (-10.0, 10.0)}
UNSAFE_VOLTS = 0.01
BIPOLAR_10V = 3
#: PCL-833 mode register value (bits 0-2) -> counts per x4 quadrature count
COUNT_FACTOR = {1: 0.25, 2: 0.5, 3: 1.0}
LATCH_MODES = ("none", "top")


@dataclass
class UnsafeEvent:
    """A start-up transient: channel ``channel`` output ``volts`` [V] (more than 10 mV) from
    simulated time ``time_s`` for ``writes`` register writes and ``held_s`` seconds (None
    while it lasts), before the driver's first command to it on the +-10 V range."""

    time_s: float
    channel: int
    volts: float
    writes: int | None = None
    held_s: float | None = None


def _triple(name: str, value: ArrayLike, allowed: tuple | None = None) -> list:
    arr = list(np.broadcast_to(np.asarray(value), (3,)).tolist())
    if allowed is not None:
        for i, v in enumerate(arr):
            if v not in allowed:
                raise ValueError(f"{name}[{i}] = {v!r} must be one of {allowed}")
    return arr


class CardEmulator(PortIO):
    """Both cards at ``pci_base`` and ``pcl_base``, backed by ``plant`` (default: a new Plant).

    q_home: slider positions [m] that are the lower edge of count 0 before any counter reset
    (default: the plant's positions now); initial_counts: count(s) the counters hold at power-on
    (e.g. ``2**24 - 100`` to test the wrap). The other arguments: see the module's docstring.
    """

    PCI_NAME = "pci1720"
    PCL_NAME = "pcl833"
    PCI_SIZE = 0x20
    PCL_SIZE = 0x10

    def __init__(self, plant: Plant | None = None, pci_base: int = 0xE000,
                 pcl_base: int = 0x300, q_home: ArrayLike | None = None,
                 initial_counts: ArrayLike = 0, power_on_codes: ArrayLike = (0, 0, 0, 0),
                 power_on_range: int = 0, board_id: int = 0, latch: str = "none",
                 drift_per_read: ArrayLike = 0, encoder_sign: ArrayLike = 1,
                 encoder_map: ArrayLike = (0, 1, 2), encoder_scale: ArrayLike = 1.0,
                 dac_map: ArrayLike = (0, 1, 2), motor_sign: ArrayLike = 1,
                 amplifiers_enabled: bool = True,
                 dac_delay: float = DEFAULT_COMPUTE_DELAY) -> None:
        self.plant = plant if plant is not None else Plant()
        self.params = self.plant.params
        period = self.params.control_period
        if not (np.isfinite(dac_delay) and 0.0 <= dac_delay < period):
            raise ValueError(f"dac_delay must lie in [0, {period}) s (a write within the "
                             f"period), got {dac_delay}")
        self.dac_delay = float(dac_delay)
        self._write_time: float | None = None    # this period's DAC write, from its start [s]
        self.pci_base = check_port(pci_base)
        self.pcl_base = check_port(pcl_base)
        if abs(self.pci_base - self.pcl_base) < max(self.PCI_SIZE, self.PCL_SIZE):
            raise ValueError(f"pci_base 0x{pci_base:X} and pcl_base 0x{pcl_base:X} overlap")
        if latch not in LATCH_MODES:
            raise ValueError(f"latch must be one of {LATCH_MODES}, got {latch!r}")
        self.q_home = self.plant.q if q_home is None else np.array(q_home, dtype=np.float64)
        self.journal: list[JournalEntry] = []
        self.unsafe_events: list[UnsafeEvent] = []
        self.applied_volts = np.zeros(3)
        self._time = self.plant.time
        self._bits = self.params.dac_bits
        self._writes = 0
        # wiring
        self.encoder_sign = _triple("encoder_sign", encoder_sign, (1, -1))
        self.encoder_map = _triple("encoder_map", encoder_map, (0, 1, 2))
        self.encoder_scale = [float(x) for x in _triple("encoder_scale", encoder_scale)]
        self.dac_map = _triple("dac_map", dac_map, (0, 1, 2))
        if sorted(self.dac_map) != [0, 1, 2]:
            raise ValueError(f"dac_map must be a permutation of 0, 1, 2, got {self.dac_map}")
        self.motor_sign = _triple("motor_sign", motor_sign, (1, -1))
        self.amplifiers_enabled = bool(amplifiers_enabled)
        # PCI-1720
        codes = np.asarray(power_on_codes, dtype=np.int64)
        if codes.shape != (4,) or (codes < 0).any() or (codes >= 1 << self._bits).any():
            raise ValueError(f"power_on_codes must be four codes in [0, {(1 << self._bits) - 1}]")
        self._out_codes = [int(c) for c in codes]   # what the DACs output
        self._buf_codes = list(self._out_codes)      # written, not yet output
        self._range = check_value(power_on_range)
        self._sync = 0
        self._board_id = int(board_id) & 0x0F
        self._commanded = [False] * 4                # a code written on +-10 V: driver's now
        self._open_event: list[UnsafeEvent | None] = [None] * 4
        self._event_writes = [0] * 4
        # PCL-833
        self.latch = latch
        self.drift_per_read = [int(x) for x in _triple("drift_per_read", drift_per_read)]
        start = np.broadcast_to(np.asarray(initial_counts, dtype=np.int64), (3,))
        self._acc = [int(x) for x in start]          # count at the last reset / mode change
        self._ref = self._position_counts()          # x4 position count at that time
        self._mode = [0, 0, 0]
        self._frozen: list[int | None] = [None, None, None]
        self._reset_held = 0
        self._latch = [0, 0, 0]
        self._registers_of: tuple[tuple[Any, ...], list[int]] | None = None
        self.pcl_registers: dict[int, int] = {}
        self._check_unsafe()
        # what the amplifiers have been given since the present period began
        self._held_inputs = self.amplifier_inputs()

    # --- clock and plant --------------------------------------------------------------------
    def clock(self) -> float:
        """Simulated time [s]."""
        return self._time

    def amplifier_inputs(self) -> NDArray[np.float64]:
        """The three amplifiers' input voltages [V] now: the DAC outputs through the wiring
        (``dac_map``, ``motor_sign``) and the enable chain."""
        out = np.zeros(3)
        if self.amplifiers_enabled:
            dac = self.output_volts
            for n in range(3):
                out[self.dac_map[n]] = self.motor_sign[n] * dac[n]
        return out

    def advance(self, dt: float | None = None) -> None:
        """Hold the present amplifier inputs on the plant for ``dt`` [s] (default one control
        period; a whole number of control periods)."""
        period = self.params.control_period
        n = 1 if dt is None else round(dt / period)
        if n < 1 or abs(n * period - (period if dt is None else dt)) > 1e-9:
            raise ValueError(f"dt = {dt} s is not a whole number of control periods ({period} s)")
        v = self.amplifier_inputs()
        self.applied_volts = v
        changed = not np.array_equal(v, self._held_inputs)
        delay = self.dac_delay if self._write_time is None else self._write_time
        if changed and delay > 0.0:  # the old inputs until the write, the new ones after it
            self.plant.step(v, self._held_inputs, delay)
        else:
            self.plant.step(v)
        self._time += period
        for _ in range(n - 1):
            self.plant.step(v)
            self._time += period
        self._held_inputs = v
        self._write_time = None
        for event in self._open_event:
            if event is not None:
                event.held_s = self._time - event.time_s

    def set_write_time(self, offset: float) -> None:
        """The time [s] from this period's start at which its DAC writes happen (a paced
        backend measures it); a write later than the period takes effect at its end."""
        period = self.params.control_period
        self._write_time = float(min(max(offset, 0.0), period * (1.0 - 1e-9)))

    # --- DAC state --------------------------------------------------------------------------
    def channel_range(self, n: int) -> int:
        """Range index (0-3) of DAC channel n."""
        return (self._range >> (2 * n)) & 0x3

    def _volts(self, n: int) -> float:
        lo, hi = RANGES[self.channel_range(n)]
        return lo + self._out_codes[n] * (hi - lo) / (1 << self._bits)

    @property
    def output_volts(self) -> NDArray[np.float64]:
        """The four DAC output voltages [V] now."""
        return np.array([self._volts(n) for n in range(4)])

    @property
    def dac_codes(self) -> NDArray[np.int64]:
        """The four codes the DACs output now."""
        return np.array(self._out_codes, dtype=np.int64)

    def _output_channel(self, n: int) -> None:
        self._out_codes[n] = self._buf_codes[n]
        if self.channel_range(n) == BIPOLAR_10V:
            self._commanded[n] = True

    def _check_unsafe(self) -> None:
        """Open, extend or close each channel's start-up transient after a register write."""
        for n in range(4):
            event = self._open_event[n]
            v = self._volts(n)
            if event is not None:
                if self._commanded[n] or abs(v) <= UNSAFE_VOLTS:
                    event.writes = self._writes - self._event_writes[n]
                    event.held_s = self._time - event.time_s
                    self._open_event[n] = None
                continue
            if not self._commanded[n] and abs(v) > UNSAFE_VOLTS:
                event = UnsafeEvent(self._time, n, v)
                self.unsafe_events.append(event)
                self._open_event[n] = event
                self._event_writes[n] = self._writes

    def _write_pci(self, off: int, value: int) -> None:
        if off < 8:
            n = off // 2
            code = self._buf_codes[n]
            if off % 2 == 0:
                code = (code & 0xF00) | value
            else:
                code = (code & 0x0FF) | (value & 0x0F) << 8
            self._buf_codes[n] = code
            if off % 2 == 1 and not self._sync & 1:
                self._output_channel(n)  # immediate mode: the high byte updates the output
        elif off == 0x08:
            self._range = value
        elif off == 0x09:
            if self._sync & 1:
                for n in range(4):
                    self._output_channel(n)
        elif off == 0x0F:
            self._sync = value
        self._check_unsafe()

    def _read_pci(self, off: int) -> int:
        if off == 0x08:
            return self._range
        if off == 0x14:
            return self._board_id
        return 0x00

    # --- encoder state ----------------------------------------------------------------------
    def _position_counts(self) -> list[int]:
        """Each encoder channel's x4 count of its slider's motion from q_home (wiring in)."""
        res = self.params.encoder_resolution
        q = self.plant.q
        out = []
        for c in range(3):
            s = self.encoder_map[c]
            x = (q[s] - self.q_home[s]) / res * self.encoder_scale[c]
            out.append(self.encoder_sign[c] * int(sensors.count_of(x)))
        return out

    def counts(self) -> NDArray[np.int64]:
        """The counts the counters hold now (not wrapped), int64 (3,)."""
        pos = self._position_counts()
        c = np.zeros(3, dtype=np.int64)
        for ch in range(3):
            frozen = self._frozen[ch]
            factor = COUNT_FACTOR.get(self._mode[ch] & 0x07, 0.0)
            live = self._acc[ch] + int(np.floor((pos[ch] - self._ref[ch]) * factor))
            if self._reset_held >> ch & 1:
                c[ch] = 0
            elif frozen is not None:
                c[ch] = frozen
            else:
                c[ch] = live
        return c

    def _encoder_state(self) -> tuple[Any, ...]:
        """Everything the registers are a function of: the sliders' positions, the wiring and
        the counters' own state."""
        return (self.plant.q.tobytes(), self.q_home.tobytes(), tuple(self.encoder_sign),
                tuple(self.encoder_map), tuple(self.encoder_scale), tuple(self._acc),
                tuple(self._ref), tuple(self._mode), tuple(self._frozen), self._reset_held)

    def registers(self) -> NDArray[np.int64]:
        """The 24-bit register values now (wrapped counts), a new array. A driver reads them
        a byte at a time, a dozen reads per sample with the plant still: they are computed
        once per state (:meth:`_encoder_state`)."""
        return np.array(self._register_values(), dtype=np.int64)

    def _register_values(self) -> list[int]:
        """:meth:`registers` as a list of ints (the cached one: not to be changed)."""
        state = self._encoder_state()
        if self._registers_of is None or self._registers_of[0] != state:
            values = sensors.wrap_counts(self.params, self.counts())
            self._registers_of = (state, [int(v) for v in values])
        return self._registers_of[1]

    def _rebase(self, ch: int) -> None:
        """Keep channel ch's count where it is from now on (before its mode or origin changes)."""
        self._acc[ch] = int(self.counts()[ch])
        self._ref[ch] = self._position_counts()[ch]

    def glitch_encoder(self, channel: int, delta_counts: int) -> None:
        """Fault: channel's count jumps by ``delta_counts``."""
        self._acc[channel] += int(delta_counts)
        frozen = self._frozen[channel]
        if frozen is not None:
            self._frozen[channel] = frozen + int(delta_counts)

    def freeze_encoder(self, channel: int, frozen: bool = True) -> None:
        """Fault: the channel's count sticks at its present value (``frozen=False`` resumes from
        the true position)."""
        if frozen:
            self._frozen[channel] = int(self.counts()[channel])
        else:
            self._frozen[channel] = None

    def _write_pcl(self, off: int, value: int) -> None:
        self.pcl_registers[off] = value
        if off in (0, 1, 2):
            self._rebase(off)
            self._mode[off] = value
        elif off == 0x07:
            for ch in range(3):
                if value >> ch & 1 or self._reset_held >> ch & 1:
                    self._acc[ch] = 0
                    self._ref[ch] = self._position_counts()[ch]
                    if self._frozen[ch] is not None:
                        self._frozen[ch] = 0
            self._reset_held = value & 0x07

    def _read_pcl(self, off: int, registers: list[int] | None = None) -> int:
        """One byte of the PCL-833 at offset ``off``; ``registers``: the register values of a
        batch of reads that nothing changes between (None: computed for this read)."""
        if off in (0, 1, 2, 4, 5, 6, 8, 9, 10):
            ch, byte = off // 4, off % 4
            regs = self._register_values() if registers is None else registers
            if self.latch == "top":
                if byte == 2:
                    self._latch[ch] = regs[ch]
                value = self._latch[ch]
            else:
                value = regs[ch]
            if self.drift_per_read[ch]:
                self.glitch_encoder(ch, self.drift_per_read[ch])
            return value >> (8 * byte) & 0xFF
        return 0x00  # overflow and general status: nothing to report

    # --- PortIO -----------------------------------------------------------------------------
    def read8(self, port: int) -> int:
        return self._read(port, None)

    def read_many(self, ports: list[int]) -> list[int]:
        """The reads of ``ports``, in that order, exactly as as many :meth:`read8` (the
        registers found once for them: between byte reads only a drift, ``drift_per_read``,
        changes a count, and then each read finds them again)."""
        registers = None if any(self.drift_per_read) else self._register_values()
        return [self._read(port, registers) for port in ports]

    def _read(self, port: int, registers: list[int] | None) -> int:
        p = check_port(port)
        if self.pcl_base <= p < self.pcl_base + self.PCL_SIZE:
            return self._read_pcl(p - self.pcl_base, registers)
        if self.pci_base <= p < self.pci_base + self.PCI_SIZE:
            return self._read_pci(p - self.pci_base)
        return 0xFF

    def write8(self, port: int, value: int) -> None:
        p, v = check_port(port), check_value(value)
        self._writes += 1
        if self.pci_base <= p < self.pci_base + self.PCI_SIZE:
            self.journal.append(JournalEntry(self._time, self.PCI_NAME, p - self.pci_base, v))
            self._write_pci(p - self.pci_base, v)
        elif self.pcl_base <= p < self.pcl_base + self.PCL_SIZE:
            self.journal.append(JournalEntry(self._time, self.PCL_NAME, p - self.pcl_base, v))
            self._write_pcl(p - self.pcl_base, v)
        else:
            self.journal.append(JournalEntry(self._time, "unmapped", p, v))
            self._check_unsafe()

    def close(self) -> None:
        pass
