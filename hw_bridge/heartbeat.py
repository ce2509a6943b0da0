"""The loop's heartbeat: a small shared-memory record the supervisor reads from another process.

Every cycle, after its DAC write, the loop writes its mode, cycle, the time of the encoders'
sample (on the backend's clock: simulated time on the emulator not paced by the clock), the
time from that sample to the DAC write, the encoders' register values and continuous counts
with their homing origin, the slider positions, the velocity estimate at the sample, the
voltages the DAC holds and those it held before the write: everything the supervisor needs to
predict where the sliders are when it takes the cards over, and to land the platform from
there. The record lives in a memory-mapped file (``/dev/shm`` where it
exists), in two slots written in turn, each under a sequence lock (odd while a write is in
progress): a reader takes the newest complete slot, so it never sees half a beat, not even
when the loop was killed in the middle of writing one.
"""

from __future__ import annotations

import mmap
import os
import struct
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: the loop's modes as the heartbeat stores them
MODES = ("starting", "rise", "run", "stop", "done", "abandoned")
_FORMAT = "<QBxxxxxxxqdqdd" + "3q3q3d3d3d3d3d"
_SLOT = struct.calcsize(_FORMAT)
_SIZE = 2 * _SLOT


@dataclass(frozen=True)
class Beat:
    """One heartbeat: seq (increments every beat), mode, cycle, wall [s] (``time.monotonic``
    when the beat was written, just after the DAC write), pid of the loop, t [s] (the sample's
    time on the loop's backend clock), delay [s] (sample to DAC write), raw (register values),
    counts (continuous), q_offset [m], q [m] (measured at the sample), qd [m/s] (the loop's
    estimate at the sample), volts [V] (what the DAC holds since the write), volts_before [V]
    (what it held before)."""

    seq: int
    mode: str
    cycle: int
    wall: float
    pid: int
    t: float
    delay: float
    raw: NDArray[np.int64]
    counts: NDArray[np.int64]
    q_offset: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    volts: NDArray[np.float64]
    volts_before: NDArray[np.float64]


def heartbeat_path() -> Path:
    """A fresh file for a heartbeat (in /dev/shm when it exists)."""
    folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
    fd, name = tempfile.mkstemp(prefix="prs3-heartbeat-", dir=folder)
    os.close(fd)
    return Path(name)


class Heartbeat:
    """The shared record at ``path`` (created at its size if needed)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            if os.fstat(fd).st_size < _SIZE:
                os.ftruncate(fd, _SIZE)
            self._map = mmap.mmap(fd, _SIZE)
        finally:
            os.close(fd)
        self._seq = max(self._raw_seq(0), self._raw_seq(1)) + 1 | 1
        self._seq += 1
        self._last = (0, 0, 0.0, 0.0, np.zeros(3, np.int64), np.zeros(3, np.int64),
                      np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))

    def _raw_seq(self, slot: int) -> int:
        return struct.unpack_from("<Q", self._map, slot * _SLOT)[0]

    # --- the loop's side -----------------------------------------------------------------
    def beat(self, mode: str, cycle: int, raw: ArrayLike, counts: ArrayLike,
             q_offset: ArrayLike, q: ArrayLike, qd: ArrayLike, volts: ArrayLike,
             volts_before: ArrayLike | None = None, t: float = 0.0,
             delay: float = 0.0) -> None:
        """Write one beat (the loop, after each DAC write); ``volts_before`` defaults to
        ``volts`` (see :class:`Beat` for the fields)."""
        held = volts if volts_before is None else volts_before
        values = (np.asarray(raw, dtype=np.int64), np.asarray(counts, dtype=np.int64),
                  np.asarray(q_offset, dtype=float), np.asarray(q, dtype=float),
                  np.asarray(qd, dtype=float), np.asarray(volts, dtype=float),
                  np.asarray(held, dtype=float))
        self._last = (MODES.index(mode), int(cycle), float(t), float(delay), *values)
        self._write(*self._last)

    def _write(self, mode: int, cycle: int, t: float, delay: float, raw: NDArray,
               counts: NDArray, q_offset: NDArray, q: NDArray, qd: NDArray, volts: NDArray,
               volts_before: NDArray) -> None:
        seq = self._seq + 1 | 1                         # odd: a write is in progress
        offset = (seq // 2 % 2) * _SLOT                 # the two slots in turn
        struct.pack_into("<Q", self._map, offset, seq)
        struct.pack_into(_FORMAT, self._map, offset, seq, mode, cycle, time.monotonic(),
                         os.getpid(), t, delay, *raw.tolist(), *counts.tolist(),
                         *q_offset.tolist(), *q.tolist(), *qd.tolist(), *volts.tolist(),
                         *volts_before.tolist())
        self._seq = seq + 1                             # even: complete
        struct.pack_into("<Q", self._map, offset, self._seq)

    def set_mode(self, mode: str) -> None:
        """Beat again with the last values and a new mode ("done", "abandoned")."""
        self._last = (MODES.index(mode), *self._last[1:])
        self._write(*self._last)

    # --- the supervisor's side -----------------------------------------------------------
    def _slot(self, slot: int) -> tuple | None:
        """The slot's fields if it holds a complete beat now, else None."""
        seq0 = self._raw_seq(slot)
        if seq0 == 0 or seq0 % 2:
            return None
        fields = struct.unpack_from(_FORMAT, self._map, slot * _SLOT)
        return fields if self._raw_seq(slot) == seq0 else None

    def read(self) -> Beat | None:
        """The newest complete beat (None before the first one)."""
        slots = [f for f in (self._slot(0), self._slot(1)) if f is not None]
        if not slots:
            return None
        seq, mode, cycle, wall, pid, t, delay, *rest = max(slots, key=lambda f: f[0])
        arr = [np.array(rest[i:i + 3]) for i in range(0, 21, 3)]
        return Beat(seq, MODES[mode], cycle, wall, pid, t, delay, arr[0].astype(np.int64),
                    arr[1].astype(np.int64), arr[2], arr[3], arr[4], arr[5], arr[6])

    def close(self) -> None:
        self._map.close()
