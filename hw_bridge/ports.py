"""Byte-wide I/O-port access for the card drivers: the real ports, a PCI resource file, a journal.

The drivers in :mod:`hw_bridge.cards` talk only to a :class:`PortIO`. Three sources implement it:

- :class:`DevPortIO`: ``/dev/port``, where the file offset is the I/O-port number (root or
  CAP_SYS_RAWIO; refused under kernel lockdown). This is how the PCL-833 (ISA, no Linux driver)
  is reached when ``ioperm`` is not available.
- :class:`IopermPortIO`: the ``in`` and ``out`` instructions on a block of ports the kernel
  granted with ``ioperm`` (x86-64 Linux, CAP_SYS_RAWIO): no system call per byte.
  :func:`open_isa_ports` takes it where it can and falls back to ``/dev/port``.
- :class:`SysfsResourceIO`: a PCI BAR exposed by sysfs (``/sys/bus/pci/devices/<bdf>/resourceN``),
  where the file offset is the register offset inside the BAR (the PCI-1720's BAR2).
- :class:`hw_bridge.emulator.CardEmulator`: both cards emulated at register level on the
  simulated plant.

:class:`RecordingPortIO` wraps any of them and keeps a journal of every write.
"""

from __future__ import annotations

import csv
import errno
import os
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple, Protocol, Self, runtime_checkable

__all__ = [
    "DevPortIO",
    "IopermPortIO",
    "JournalEntry",
    "PortIO",
    "PortOpenError",
    "RecordingPortIO",
    "SysfsResourceIO",
    "check_port",
    "check_value",
    "journal_from_csv",
    "journal_to_csv",
    "open_isa_ports",
]

MAX_PORT = 0xFFFF
LOCKDOWN_FILE = "/sys/kernel/security/lockdown"


@runtime_checkable
class PortIO(Protocol):
    """Byte-wide access to I/O ports (or to the registers of one PCI resource)."""

    def read8(self, port: int) -> int:
        """The byte (0..255) read from ``port``."""
        ...

    def write8(self, port: int, value: int) -> None:
        """Write the byte ``value`` (0..255) to ``port``."""
        ...

    def close(self) -> None:
        """Release the underlying file (idempotent)."""
        ...


def check_port(port: int, limit: int = MAX_PORT) -> int:
    """``port`` as an int in [0, limit]; ValueError naming it otherwise."""
    if isinstance(port, bool) or not hasattr(port, "__index__"):
        raise ValueError(f"port must be an integer, got {port!r}")
    p = int(port)
    if not 0 <= p <= limit:
        raise ValueError(f"port 0x{p:X} ({p}) is outside [0, 0x{limit:X}]")
    return p


def check_value(value: int) -> int:
    """``value`` as an int in [0, 255]; ValueError naming it otherwise."""
    if isinstance(value, bool) or not hasattr(value, "__index__"):
        raise ValueError(f"value must be an integer byte, got {value!r}")
    v = int(value)
    if not 0 <= v <= 0xFF:
        raise ValueError(f"value {v} is outside [0, 255]: ports are written one byte at a time")
    return v


class PortOpenError(OSError):
    """A port file could not be opened; the message says what to do about it."""


def kernel_locked_down(lockdown_file: str = LOCKDOWN_FILE) -> bool:
    """True when the kernel lockdown (Secure Boot) mode is integrity or confidentiality."""
    try:
        text = Path(lockdown_file).read_text()
    except OSError:
        return False
    return "[none]" not in text and "[" in text


def _open_error(path: str, exc: OSError, what: str) -> PortOpenError:
    if isinstance(exc, FileNotFoundError):
        msg = (f"{path} does not exist: cannot reach the {what}; check the path (for a PCI card "
               "see `lspci -D` and /sys/bus/pci/devices/<bdf>/resourceN)")
    elif exc.errno == errno.EPERM and kernel_locked_down():
        msg = (f"{path}: the kernel is locked down (Secure Boot / lockdown, see {LOCKDOWN_FILE}),"
               " which blocks raw port I/O even for root; disable Secure Boot or lockdown to "
               f"reach the {what}")
    elif isinstance(exc, PermissionError):
        msg = (f"{path}: permission denied ({exc.strerror}): run as root or grant "
               "CAP_SYS_RAWIO (setcap cap_sys_rawio+ep <python executable>) and read/write "
               "access to the file")
    else:
        msg = f"{path}: cannot open for the {what}: {exc.strerror or exc}"
    return PortOpenError(exc.errno or 0, msg)


class _FilePortIO:
    """Byte access by ``os.pread``/``os.pwrite`` at offset = port (or register) number."""

    _what = "I/O ports"

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        try:
            self._fd: int | None = os.open(self.path, os.O_RDWR | getattr(os, "O_CLOEXEC", 0))
        except OSError as exc:
            raise _open_error(self.path, exc, self._what) from exc

    def _fileno(self) -> int:
        if self._fd is None:
            raise ValueError(f"{self.path} is closed")
        return self._fd

    def read8(self, port: int) -> int:
        p = check_port(port)
        data = os.pread(self._fileno(), 1, p)
        if len(data) != 1:
            raise OSError(f"{self.path}: reading port 0x{p:X} returned {len(data)} bytes")
        return data[0]

    def write8(self, port: int, value: int) -> None:
        p = check_port(port)
        v = check_value(value)
        n = os.pwrite(self._fileno(), bytes((v,)), p)
        if n != 1:
            raise OSError(f"{self.path}: writing port 0x{p:X} wrote {n} bytes")

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.path!r})"


class DevPortIO(_FilePortIO):
    """Raw I/O ports through ``/dev/port`` (offset = port number; root or CAP_SYS_RAWIO)."""

    _what = "I/O ports"

    def __init__(self, path: str | os.PathLike[str] = "/dev/port") -> None:
        super().__init__(path)


#: x86-64 machine code: ``uint8 inb(uint16 port)`` (System V: port in edi) and
#: ``void outb(uint16 port, uint8 value)`` (port in edi, value in esi)
_INB = bytes([0x89, 0xFA,              # mov edx, edi
              0xEC,                    # in al, dx
              0x0F, 0xB6, 0xC0,        # movzx eax, al
              0xC3])                   # ret
_OUTB = bytes([0x89, 0xF0,             # mov eax, esi
               0x89, 0xFA,             # mov edx, edi
               0xEE,                   # out dx, al
               0xC3])                  # ret


class IopermPortIO:
    """Ports ``base`` .. ``base + size - 1`` by the ``in``/``out`` instructions, after the kernel
    granted them with ``ioperm`` (x86-64 Linux only; root or CAP_SYS_RAWIO).

    ``libc``: the C library (injected in tests). Ports outside the granted block raise
    ValueError naming them (the processor would fault on them). Raises :class:`PortOpenError`
    when ``ioperm`` is refused or the machine is not x86-64.
    """

    def __init__(self, base: int, size: int = 16, libc: Any = None,
                 machine: str | None = None) -> None:
        import ctypes
        import mmap
        import platform

        self.base, self.size = check_port(base), size
        arch = machine or platform.machine()
        if arch not in ("x86_64", "AMD64"):
            raise PortOpenError(errno.ENOSYS, f"ioperm: the in/out instructions need x86-64, "
                                              f"this machine is {arch}")
        lib = libc if libc is not None else ctypes.CDLL(None, use_errno=True)
        if lib.ioperm(ctypes.c_ulong(self.base), ctypes.c_ulong(size), 1) != 0:
            err = ctypes.get_errno()
            raise PortOpenError(err, f"ioperm(0x{self.base:X}, {size}) refused: "
                                     f"{os.strerror(err)} (needs root or CAP_SYS_RAWIO)")
        self._libc = lib
        self._code = mmap.mmap(-1, mmap.PAGESIZE,
                               prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
        self._code.write(_INB + _OUTB)
        address = ctypes.addressof(ctypes.c_char.from_buffer(self._code))
        self._inb = ctypes.CFUNCTYPE(ctypes.c_uint8, ctypes.c_uint16)(address)
        self._outb = ctypes.CFUNCTYPE(None, ctypes.c_uint16, ctypes.c_uint8)(address + len(_INB))

    def _check(self, port: int) -> int:
        p = check_port(port)
        if not self.base <= p < self.base + self.size:
            raise ValueError(f"port 0x{p:X} is outside the ports ioperm granted (0x{self.base:X}"
                             f"-0x{self.base + self.size - 1:X})")
        return p

    def read8(self, port: int) -> int:
        return int(self._inb(self._check(port)))

    def write8(self, port: int, value: int) -> None:
        self._outb(self._check(port), check_value(value))

    def close(self) -> None:
        import ctypes

        if self._libc is not None:
            self._libc.ioperm(ctypes.c_ulong(self.base), ctypes.c_ulong(self.size), 0)
            self._libc = None


def open_isa_ports(base: int, size: int = 16, dev_port: str = "/dev/port",
                   libc: Any = None) -> PortIO:
    """The ISA card's ports: ``ioperm`` where the kernel grants it, ``/dev/port`` otherwise
    (both need root or CAP_SYS_RAWIO; the second also works on other architectures)."""
    try:
        return IopermPortIO(base, size, libc)
    except PortOpenError:
        return DevPortIO(dev_port)


class SysfsResourceIO(_FilePortIO):
    """Registers of a PCI I/O BAR through its sysfs resource file (offset = register offset).

    e.g. ``SysfsResourceIO("/sys/bus/pci/devices/0000:05:00.0/resource2")`` for the PCI-1720,
    whose driver then uses ``base=0``.
    """

    _what = "PCI resource"


class JournalEntry(NamedTuple):
    """One register write: time [s], card name, register offset, byte value."""

    time_s: float
    card: str
    offset: int
    value: int


class RecordingPortIO:
    """Forwards to another :class:`PortIO` and journals every write.

    ``clock`` gives the time stamp [s] (default ``time.monotonic``; the emulator passes its
    simulated clock). ``cards`` maps a card name to ``(base, size)``: a write inside that block
    is journaled as (name, port - base); any other write as ("port", port).
    """

    def __init__(self, inner: PortIO, clock: Callable[[], float] = time.monotonic,
                 cards: Mapping[str, tuple[int, int]] | None = None) -> None:
        self.inner = inner
        self.clock = clock
        self.cards = dict(cards or {})
        self.journal: list[JournalEntry] = []

    def _locate(self, port: int) -> tuple[str, int]:
        for name, (base, size) in self.cards.items():
            if base <= port < base + size:
                return name, port - base
        return "port", port

    def read8(self, port: int) -> int:
        return self.inner.read8(port)

    def write8(self, port: int, value: int) -> None:
        p, v = check_port(port), check_value(value)
        self.inner.write8(p, v)
        card, offset = self._locate(p)
        self.journal.append(JournalEntry(float(self.clock()), card, offset, v))

    def close(self) -> None:
        self.inner.close()


_CSV_HEADER = ("time_s", "card", "offset", "value")


def journal_to_csv(journal: Iterable[tuple[float, str, int, int]],
                   path: str | os.PathLike[str]) -> None:
    """Write a journal as CSV (time_s, card, offset, value); times round-trip exactly."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(_CSV_HEADER)
        for t, card, offset, value in journal:
            w.writerow((repr(float(t)), card, int(offset), int(value)))


def journal_from_csv(path: str | os.PathLike[str]) -> list[JournalEntry]:
    """Read a journal written by :func:`journal_to_csv`."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != _CSV_HEADER:
        raise ValueError(f"{path}: not a journal CSV (expected header {','.join(_CSV_HEADER)})")
    return [JournalEntry(float(t), card, int(o), int(v)) for t, card, o, v in rows[1:]]
