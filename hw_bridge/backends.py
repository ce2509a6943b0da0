"""Backends of the control loop: the card drivers on the emulator or on the real cards.

Both run the same driver code (:mod:`hw_bridge.cards`): only the I/O port underneath differs.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from hw_bridge.cards import PCI1720, PCL833
from hw_bridge.loop import sleep_then_spin
from prs3_env import sensors
from prs3_env.params import RobotParams


class CardBackend:
    """The two cards' drivers on any I/O port; ``clock`` and ``wait`` give the time base."""

    def __init__(self, params: RobotParams, io, pci_base: int, pcl_base: int) -> None:
        self.params = params
        self.io = io
        self.dac = PCI1720(io, pci_base, params)
        self.encoders = PCL833(io, pcl_base, params)

    def start(self, q_home: NDArray) -> None:
        """Safe start (0x800 on every channel before the bipolar range), counters in x4 mode,
        reset, homed at the known start pose ``q_home`` [m]."""
        self.dac.safe_start()
        self.encoders.configure()
        self.encoders.home(np.asarray(q_home, dtype=float))  # resets the counters to 0

    def read(self) -> tuple[NDArray, NDArray]:
        counts = self.encoders.read_counts()
        return counts, sensors.counts_to_position(self.params, counts,
                                                  self.encoders.q_offset)

    def write(self, volts: NDArray) -> NDArray:
        codes = sensors.volts_to_dac_code(self.params, volts)
        self.dac.write_codes(codes)
        return codes

    def zero(self) -> None:
        self.dac.zero()

    def close(self) -> None:
        close = getattr(self.io, "close", None)
        if close is not None:
            close()


class EmulatedBackend(CardBackend):
    """The drivers on :class:`hw_bridge.emulator.CardEmulator`: simulated time (each wait
    advances the plant by one control period), or paced by the wall clock (``realtime``)."""

    def __init__(self, params: RobotParams, emulator, realtime: bool = False) -> None:
        super().__init__(params, emulator, emulator.pci_base, emulator.pcl_base)
        self.emulator = emulator
        self.realtime = realtime
        self._wall0: float | None = None

    def now(self) -> float:
        """Simulated time [s]; in real time, the first call also fixes the wall-clock origin
        (the loop calls it just before its first cycle)."""
        t = self.emulator.clock()
        if self.realtime and self._wall0 is None:
            self._wall0 = time.monotonic() - t
        return t

    def wait_until(self, deadline: float) -> float:
        self.emulator.advance(self.params.control_period)
        if self.realtime:
            if self._wall0 is None:
                self.now()
            return sleep_then_spin(self._wall0 + deadline)
        return 0.0

    def close(self) -> None:
        """The emulator stays open (its journal is read after the run)."""


class PortBackend(CardBackend):
    """The real cards: absolute deadlines on the monotonic clock, sleep then spin."""

    realtime = True

    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, deadline: float) -> float:
        return sleep_then_spin(deadline)


class SplitPortIO:
    """The real robot's two access paths behind one port interface: the PCL-833's 16 ports at
    ``pcl_base`` through one I/O object (``/dev/port``), everything else (the PCI-1720's
    registers, offsets from 0) through another (its sysfs resource file)."""

    def __init__(self, pci_io, pcl_io, pcl_base: int) -> None:
        self.pci_io, self.pcl_io, self.pcl_base = pci_io, pcl_io, pcl_base

    def _route(self, port: int):
        return self.pcl_io if self.pcl_base <= port < self.pcl_base + 16 else self.pci_io

    def read8(self, port: int) -> int:
        return self._route(port).read8(port)

    def write8(self, port: int, value: int) -> None:
        self._route(port).write8(port, value)

    def close(self) -> None:
        for io in (self.pci_io, self.pcl_io):
            io.close()
