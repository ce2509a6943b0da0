"""Backends of the control loop: the card drivers on the emulator or on the real cards.

Both run the same driver code (:mod:`hw_bridge.cards`): only the I/O port underneath differs.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hw_bridge.cards import PCI1720, PCL833, CardError
from hw_bridge.ports import PortIO
from hw_bridge.prediction import check_delay
from hw_bridge.realtime import Clock, MonotonicClock
from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams

#: The longest computation delay [s] (encoders' sample to DAC write) the bridge's predictions
#: count on, by default: twice the paper's "under 4 ms". A write measured later than that is
#: taken at this bound (it is a late cycle anyway: past half the period is a missed deadline).
MAX_DAC_DELAY = 0.008


class DacDriver(Protocol):
    """The amplifier-command card, by register or through comedi."""

    def safe_start(self) -> object: ...

    def resume(self) -> None: ...

    def write_codes(self, codes: ArrayLike) -> None: ...

    def zero(self) -> None: ...


class CardBackend:
    """The two cards' drivers on any I/O port, with a time base ``clock``.

    ``dac``: a DAC driver other than the PCI-1720's registers at ``pci_base`` (the comedi
    driver, :class:`hw_bridge.comedi.ComediDAC`). ``max_dac_delay`` [s]: the bound of
    :meth:`dac_delay` (0 <= bound < the control period).
    """

    paced: bool = True

    def __init__(self, params: RobotParams, io: PortIO, pci_base: int, pcl_base: int,
                 clock: Clock | None = None, dac: DacDriver | None = None,
                 max_dac_delay: float = MAX_DAC_DELAY) -> None:
        self.params = params
        self.io = io
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.dac: DacDriver = dac if dac is not None else PCI1720(io, pci_base, params)
        self.encoders = PCL833(io, pcl_base, params)
        self._counts = np.zeros(3, dtype=np.int64)
        try:
            self.max_dac_delay = check_delay(max_dac_delay, params.control_period)
        except ValueError as exc:
            raise ValueError(f"max_dac_delay: {exc}") from None
        self._delay = self.max_dac_delay  # [s] until a write is measured

    def dac_delay(self) -> float:
        """Time [s] from the encoders' sample to the DAC write of the last cycle, within
        ``[0, max_dac_delay]`` (before any write: the bound)."""
        return self._delay

    def _bounded(self, delay: float) -> float:
        return min(max(float(delay), 0.0), self.max_dac_delay)

    def start(self, q_home: NDArray) -> None:
        """Safe start (0x800 on every channel, then the bipolar range), counters in x4 mode,
        reset, homed at the known pose ``q_home`` [m] (the lower stops, or the first pose).
        Raises :class:`~hw_bridge.cards.CardError` when the PCL-833 is not at its base (all 16
        ports read 0xFF)."""
        if all(b == 0xFF for b in self.encoders.probe()):
            raise CardError(f"no PCL-833 at 0x{self.encoders.base:X}: all 16 ports read 0xFF "
                            "(a wrong base address: check the card's switches and --pcl-base)")
        self.dac.safe_start()
        self.encoders.configure()
        self.encoders.home(np.asarray(q_home, dtype=float))  # resets the counters to 0

    def resume(self, raw: ArrayLike, counts: ArrayLike, q_offset: ArrayLike) -> None:
        """Take over cards another process started and homed (the supervisor)."""
        self.dac.resume()
        self.encoders.resume(raw, counts, q_offset)

    def read(self) -> tuple[NDArray, NDArray]:
        counts = self.encoders.read_counts()
        self._counts = counts
        q_offset = self.encoders.q_offset
        assert q_offset is not None  # start() homed the encoders
        return counts, sensors.counts_to_position(self.params, counts, q_offset)

    def encoder_state(self) -> tuple[NDArray, NDArray, NDArray]:
        """(register values, continuous counts) of the last read and the homing origin [m]."""
        raw = self.encoders.last_raw
        q_offset = self.encoders.q_offset
        assert raw is not None and q_offset is not None
        return raw.copy(), self._counts.copy(), q_offset.copy()

    def write(self, volts: NDArray) -> NDArray:
        codes = sensors.volts_to_dac_code(self.params, volts)
        self.dac.write_codes(codes)
        return codes

    def zero(self) -> None:
        self.dac.zero()

    def now(self) -> float:
        """The deadlines' time base [s] (each kind of cards has its own)."""
        raise NotImplementedError

    def wait_until(self, deadline: float) -> float:
        """Wait for ``deadline`` [s] on :meth:`now`'s time base; returns the lateness [s]."""
        raise NotImplementedError

    def close(self) -> None:
        for part in (self.dac, self.io):
            close = getattr(part, "close", None)
            if close is not None and not (part is self.dac and isinstance(part, PCI1720)):
                close()


class EmulatedBackend(CardBackend):
    """The drivers on :class:`hw_bridge.emulator.CardEmulator` (in this process, or served by
    :mod:`hw_bridge.card_server`): simulated time (each wait advances the plant by one control
    period), or paced by ``clock`` (``realtime``: a hardware-in-the-loop rehearsal of the
    timing; a :class:`~hw_bridge.realtime.ManualClock` makes that rehearsal deterministic).
    ``pcl_base``: where the driver looks for the PCL-833 (default: where the emulator has it;
    another base rehearses a wrong address)."""

    def __init__(self, params: RobotParams, emulator, realtime: bool = False,
                 clock: Clock | None = None, pcl_base: int | None = None,
                 max_dac_delay: float = MAX_DAC_DELAY) -> None:
        super().__init__(params, emulator, emulator.pci_base,
                         emulator.pcl_base if pcl_base is None else pcl_base, clock,
                         max_dac_delay=max_dac_delay)
        self.emulator = emulator
        self.paced = realtime
        self._clock0: float | None = None
        self._period_start = 0.0     # the present period's deadline, backend time [s]
        self._delay = self._bounded(emulator.dac_delay)

    def dac_delay(self) -> float:
        """Time [s] from the sample to the DAC write of the last cycle: in simulated time the
        emulator's ``dac_delay`` (the loop's computation takes none there: the emulator's
        setting stands for it); paced, the write's measured offset into its period, which the
        emulator applies, within ``[0, max_dac_delay]``."""
        if not self.paced:
            return self.emulator.dac_delay
        return self._delay

    def now(self) -> float:
        """Simulated time [s]; when paced, the first call also fixes the clock's origin
        (the loop calls it just before its first cycle)."""
        t = self.emulator.clock()
        if self.paced and self._clock0 is None:
            self._clock0 = self.clock.now() - t
            self._period_start = t
        return t

    def elapsed(self) -> float:
        """Time [s] on the pacing clock since the origin (simulated time when not paced)."""
        if not self.paced:
            return self.emulator.clock()
        if self._clock0 is None:
            self.now()
        assert self._clock0 is not None
        return self.clock.now() - self._clock0

    def write(self, volts: NDArray) -> NDArray:
        """Write the DAC (at once, also through a card server); when paced, tell the emulator
        when within the period it happened (the clock's time since the period's deadline), so
        that its plant sees the DAC change then."""
        if self.paced:
            offset = self.elapsed() - self._period_start
            self.emulator.set_write_time(offset)
            self._delay = self._bounded(offset)
        codes = super().write(volts)
        # a card server's client batches writes: send them now, so that the DAC holds them from
        # the write on, as the real card does (a loop killed right after its write leaves them)
        flush = getattr(self.emulator, "flush", None)
        if flush is not None:
            flush()
        return codes

    def wait_until(self, deadline: float) -> float:
        self.emulator.advance(self.params.control_period)
        self._period_start = deadline
        if self.paced:
            if self._clock0 is None:
                self.now()
            assert self._clock0 is not None
            return self.clock.sleep_until(self._clock0 + deadline)
        return 0.0

    def zero(self) -> None:
        super().zero()
        flush = getattr(self.emulator, "flush", None)  # a card server's client batches writes
        if flush is not None:
            flush()

    def close(self) -> None:
        """The emulator stays open (its journal is read after the run)."""


class PortBackend(CardBackend):
    """The real cards: absolute deadlines on the clock (the monotonic clock, sleep then spin).

    :meth:`dac_delay` is measured: from the start of the last encoder read (the counters are
    sampled during it) to the end of the DAC write that followed, bounded by
    ``max_dac_delay``."""

    _read_at: float | None = None

    def read(self) -> tuple[NDArray, NDArray]:
        self._read_at = self.clock.now()
        return super().read()

    def write(self, volts: NDArray) -> NDArray:
        codes = super().write(volts)
        if self._read_at is not None:
            self._delay = self._bounded(self.clock.now() - self._read_at)
        return codes

    def now(self) -> float:
        return self.clock.now()

    def elapsed(self) -> float:
        return self.clock.now()

    def wait_until(self, deadline: float) -> float:
        return self.clock.sleep_until(deadline)


class SplitPortIO:
    """The real robot's two access paths behind one port interface: the PCL-833's 16 ports at
    ``pcl_base`` through one I/O object (``/dev/port`` or ``ioperm``), everything else (the
    PCI-1720's registers, offsets from 0) through another (its sysfs resource file)."""

    def __init__(self, pci_io: PortIO, pcl_io: PortIO, pcl_base: int) -> None:
        self.pci_io, self.pcl_io, self.pcl_base = pci_io, pcl_io, pcl_base

    def _route(self, port: int) -> PortIO:
        return self.pcl_io if self.pcl_base <= port < self.pcl_base + 16 else self.pci_io

    def read8(self, port: int) -> int:
        return self._route(port).read8(port)

    def write8(self, port: int, value: int) -> None:
        self._route(port).write8(port, value)

    def close(self) -> None:
        for io in (self.pci_io, self.pcl_io):
            io.close()
