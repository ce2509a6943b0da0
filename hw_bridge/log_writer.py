"""The cycle log's writer: rows pass through a bounded ring in memory and reach the disk from a
thread or a process of their own, so that a slow, full or read-only disk never blocks the loop.

* :class:`RowRing`: a fixed number of fixed-size slots in shared memory (a file in ``/dev/shm``
  for a writer process, anonymous memory for a thread). The loop publishes a row by filling the
  next slot and only then moving the ring's head; the writer turns the rows between its tail
  and the head into CSV and moves its tail. A row killed half-written (SIGKILL of the loop) has
  not moved the head: it is never read. (That the head's store is seen after the row's relies
  on the processor keeping stores in order, as x86, the only PC with the robot's ISA slot,
  does.)
* the writer (:func:`drain`) stops writing at the first error of the disk (ENOSPC, EIO, EROFS,
  ...) and records it in the ring's header, where the loop reads it without a system call: the
  loop then lands the platform (a controlled stop) and says the log was lost.
* a writer process outlives a SIGKILL of the loop: it sees its pipe reach end of file, writes
  every row the loop published, and exits. A thread dies with its process.

:class:`FileFault` stands in for a disk that fails (a rehearsal, as the emulator's faults):
the writer's file raises the given errno once it holds ``after_bytes`` bytes.
"""

from __future__ import annotations

import csv
import errno as errno_codes
import mmap
import os
import signal
import struct
import tempfile
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import IO, Any

from hw_bridge.processes import helper_context

#: ring header: head (rows published), tail (rows on disk), errno of the failure (0: none),
#: then the failure's message (UTF-8, NUL padded)
_HEADER = struct.Struct("<QQq")
_MESSAGE_BYTES = 200
_HEADER_BYTES = 256
#: numbers per row, and the two text columns' widths [bytes]
NUMBERS = 26
_SLOT = struct.Struct(f"<Q{NUMBERS}d16s32s")


@dataclass(frozen=True)
class FileFault:
    """A disk that fails: writes raise ``OSError(errno)`` once the file would hold more than
    ``after_bytes`` bytes (0: opening the file fails)."""

    errno: int = errno_codes.ENOSPC
    after_bytes: int = 0


class _FaultyFile:
    """A text file that raises :class:`FileFault`'s error past its size (test rehearsals)."""

    def __init__(self, path: Path, fault: FileFault) -> None:
        if fault.after_bytes <= 0:
            raise OSError(fault.errno, os.strerror(fault.errno), str(path))
        self._fh = path.open("w", newline="")
        self._fault, self._size, self._path = fault, 0, path

    def write(self, text: str) -> int:
        size = len(text.encode())
        if self._size + size > self._fault.after_bytes:
            raise OSError(self._fault.errno, os.strerror(self._fault.errno), str(self._path))
        self._size += size
        return self._fh.write(text)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def open_log_file(path: str | Path, fault: FileFault | None = None) -> IO[str]:
    """``path`` opened for writing (its folder made if needed), or ``fault``'s stand-in."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    if fault is not None:
        return _FaultyFile(target, fault)  # type: ignore[return-value]
    return target.open("w", newline="")


class RowRing:
    """``slots`` rows in shared memory: anonymous (``path`` None) or the file at ``path``."""

    def __init__(self, slots: int, path: str | None = None) -> None:
        self.slots = slots
        size = _HEADER_BYTES + slots * _SLOT.size
        if path is None:
            self._map = mmap.mmap(-1, size)
        else:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
            try:
                if os.fstat(fd).st_size < size:
                    os.ftruncate(fd, size)
                self._map = mmap.mmap(fd, size)
            finally:
                os.close(fd)
        self.path = path

    # the header
    def _header(self) -> tuple[int, int, int]:
        return _HEADER.unpack_from(self._map, 0)

    @property
    def head(self) -> int:
        return self._header()[0]

    @property
    def tail(self) -> int:
        return self._header()[1]

    def set_tail(self, tail: int) -> None:
        struct.pack_into("<Q", self._map, 8, tail)

    def failure(self) -> str:
        """"" while the writer writes, else why it stopped."""
        if self._header()[2] == 0:
            return ""
        start = _HEADER.size
        return bytes(self._map[start:start + _MESSAGE_BYTES]).rstrip(b"\0").decode(
            errors="replace")

    def fail(self, code: int, message: str) -> None:
        data = message.encode()[:_MESSAGE_BYTES].ljust(_MESSAGE_BYTES, b"\0")
        self._map[_HEADER.size:_HEADER.size + _MESSAGE_BYTES] = data
        struct.pack_into("<q", self._map, 16, code or -1)

    # the rows
    def publish(self, numbers: list[float], mode: str, phase: str) -> bool:
        """Add one row; False (nothing added) when the writer is ``slots`` rows behind."""
        head, tail, _ = self._header()
        if head - tail >= self.slots:
            return False
        _SLOT.pack_into(self._map, _HEADER_BYTES + (head % self.slots) * _SLOT.size, head + 1,
                        *numbers, mode.encode()[:16], phase.encode()[:32])
        struct.pack_into("<Q", self._map, 0, head + 1)  # only now is the row there
        return True

    def row(self, index: int) -> tuple[list[float], str, str]:
        fields = _SLOT.unpack_from(self._map, _HEADER_BYTES + (index % self.slots) * _SLOT.size)
        return (list(fields[1:1 + NUMBERS]), fields[-2].rstrip(b"\0").decode(),
                fields[-1].rstrip(b"\0").decode())

    def close(self) -> None:
        try:
            self._map.close()
        except (BufferError, ValueError):
            pass


def _csv_row(numbers: list[float], mode: str, phase: str, int_columns: frozenset[int]
             ) -> list[Any]:
    return [int(x) if i in int_columns else x for i, x in enumerate(numbers)] + [mode, phase]


def drain(ring: RowRing, path: str, columns: list[str], int_columns: frozenset[int],
          stop_requested: Any, fault: FileFault | None = None) -> int:
    """The writer: open ``path``, write ``columns``, then every row of ``ring`` as it comes,
    until ``stop_requested(timeout)`` returns True; then the rows still published, and close.
    The first error of the disk is recorded in the ring (:meth:`RowRing.fail`); later rows are
    passed over. Returns the rows written."""
    written = 0
    fh: IO[str] | None = None
    try:
        fh = open_log_file(path, fault)
        writer = csv.writer(fh)
        writer.writerow(columns)
        fh.flush()
    except OSError as exc:
        ring.fail(exc.errno or -1, f"{path}: {exc.strerror or exc}")
        fh = None
    while True:
        stopping = stop_requested(0.01)
        head = ring.head
        tail = ring.tail
        if head > tail:
            if fh is not None and not ring.failure():
                try:
                    writer.writerows(_csv_row(*ring.row(i), int_columns)
                                     for i in range(tail, head))
                    fh.flush()
                    written = head
                except OSError as exc:
                    ring.fail(exc.errno or -1, f"{path}: {exc.strerror or exc} (after "
                                               f"{written} rows)")
            ring.set_tail(head)
        if stopping:
            break
    if fh is not None:
        try:
            fh.close()
        except OSError as exc:
            if not ring.failure():
                ring.fail(exc.errno or -1, f"{path}: {exc.strerror or exc} (on closing)")
    return written


def _writer_process(conn: Connection, ring_path: str, slots: int, path: str,
                    columns: list[str], int_columns: frozenset[int],
                    fault: FileFault | None, cpu: int | None) -> None:
    """The writer process: the terminal's signals are the loop's; it ends when told to or when
    the loop's process is gone (its pipe at end of file), after the last published row."""
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_IGN)
    if cpu is not None:  # off the loop's CPU in a paced run
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass
    ring = RowRing(slots, ring_path)
    conn.send("ready")

    def stop_requested(timeout: float) -> bool:
        try:
            if conn.poll(timeout):
                conn.recv()
                return True
        except (EOFError, OSError):
            return True
        return False

    written = drain(ring, path, columns, int_columns, stop_requested, fault)
    try:
        conn.send(("closed", written))
    except OSError:
        pass
    ring.close()


class RowWriter:
    """A ring and its writer: a thread (``in_process=False``) or a process that outlives the
    loop's SIGKILL (``True``), on CPU ``cpu`` (None: any)."""

    def __init__(self, path: str | Path, columns: list[str], int_columns: frozenset[int],
                 slots: int = 8192, in_process: bool = False,
                 fault: FileFault | None = None, cpu: int | None = None) -> None:
        self.path = str(path)
        self._thread: threading.Thread | None = None
        self._process: Any = None
        self._conn: Connection | None = None
        if not in_process:
            self.ring = RowRing(slots)
            self._stop = threading.Event()
            self._thread = threading.Thread(
                target=drain, name="prs3-log-writer", daemon=True,
                args=(self.ring, self.path, columns, int_columns, self._stop.wait, fault))
            self._thread.start()
            return
        folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, ring_path = tempfile.mkstemp(prefix="prs3-log-ring-", dir=folder)
        os.close(fd)
        try:
            self.ring = RowRing(slots, ring_path)
            ctx = helper_context()
            self._conn, child = ctx.Pipe(duplex=True)
            self._process = ctx.Process(target=_writer_process, name="prs3-log-writer",
                                        daemon=True, args=(child, ring_path, slots, self.path,
                                                           columns, int_columns, fault,
                                                           cpu))
            self._process.start()
            child.close()
            try:
                ready = self._conn.poll(120.0) and self._conn.recv() == "ready"
            except (EOFError, OSError):
                ready = False
        finally:
            os.unlink(ring_path)  # both ends have it mapped
        if not ready:
            self._process.kill()
            self.ring.fail(-1, f"{self.path}: the log writer process did not start")

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def close(self, timeout: float = 10.0) -> None:
        """Write what is published, then end the writer (killed after ``timeout`` [s]: the
        rows it had not written are then lost, and said so). Never raises."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout)
            if self._thread.is_alive() and not self.ring.failure():
                self.ring.fail(-1, f"{self.path}: the writer did not finish within "
                                   f"{timeout:.0f} s (a hung disk)")
            return
        assert self._conn is not None
        try:
            self._conn.send("close")
            if self._conn.poll(timeout):
                self._conn.recv()
        except (EOFError, OSError):
            pass
        self._process.join(2.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(5.0)
            if not self.ring.failure():
                self.ring.fail(-1, f"{self.path}: the writer did not finish within "
                                   f"{timeout:.0f} s (a hung disk)")
        self._conn.close()
