"""One owner per card set: an exclusive ``flock`` on a lock file named after each card.

A second ``prs3 deploy`` or ``prs3 commission`` on cards that a run holds is refused with the
holder's PID, before it writes a register: two bridges on one set of cards fight over the DAC
and reset each other's counters (the first one then sees an encoder jump and lands open loop).

* the names: the PCI-1720 by its PCI address (its sysfs resource file, or the comedi device's
  PCI device), the PCL-833 by its ISA base, the emulated cards by their emulator's state file
  (or, without one, the card server's socket): :func:`card_names`;
* the files: ``/run/lock/prs3-<name>.lock`` (the system's lock folder, where it is writable,
  else the temporary folder: every process of one user on one machine finds the same file);
* the lock belongs to the open file, not to the process: a :class:`CardLock` handed to a
  process the loop starts (the supervisor, in its :class:`~hw_bridge.access.CardAccess`) is
  the same lock, co-held, so the cards stay held while the supervisor lands the platform after
  a SIGKILL of the loop, and are free once both are gone (the kernel releases a lock with its
  last file descriptor; a crash leaves no stale lock).

The file says who holds it: one line per holder, ``<pid> <role>``.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import re
import tempfile
from pathlib import Path
from typing import Any

#: the system's lock folder (FHS), where it can be written
SYSTEM_LOCK_FOLDER = "/run/lock"


class CardsBusy(RuntimeError):
    """The cards are held by another run (the message names it)."""


#: the environment variable that names another lock folder (every run on one PC must agree:
#: the test suite gives each of its processes one of its own)
LOCK_FOLDER_VARIABLE = "PRS3_LOCK_FOLDER"


def lock_folder() -> Path:
    """Where the lock files live: ``$PRS3_LOCK_FOLDER`` if set, else
    :data:`SYSTEM_LOCK_FOLDER` if writable, else the temporary folder."""
    chosen = os.environ.get(LOCK_FOLDER_VARIABLE)
    if chosen:
        return Path(chosen)
    if os.path.isdir(SYSTEM_LOCK_FOLDER) and os.access(SYSTEM_LOCK_FOLDER, os.W_OK):
        return Path(SYSTEM_LOCK_FOLDER)
    return Path(tempfile.gettempdir())


def lock_file_of(name: str, folder: str | Path | None = None) -> Path:
    """The lock file of the card called ``name`` (readable, with a hash against clashes)."""
    readable = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")[-80:]
    digest = hashlib.sha256(name.encode()).hexdigest()[:10]
    return Path(folder or lock_folder()) / f"prs3-{readable}-{digest}.lock"


def _comedi_pci(device: str) -> str:
    """The comedi device's PCI address where sysfs tells it, else the device's path."""
    link = Path("/sys/class/comedi") / Path(device).name / "device"
    try:
        return "pci-" + Path(os.path.realpath(link)).name if link.exists() else \
            "comedi-" + os.path.realpath(device)
    except OSError:
        return "comedi-" + os.path.realpath(device)


def _resource_pci(resource: str) -> str:
    """The PCI address of a sysfs resource file (``.../0000:03:00.0/resource2``), else its
    path."""
    real = Path(os.path.realpath(resource))
    if re.fullmatch(r"[0-9a-fA-F]{4}:[0-9a-fA-F]{2}:[0-9a-fA-F]{2}\.[0-7]", real.parent.name):
        return "pci-" + real.parent.name
    return "pci1720-" + str(real)


def card_names(*, pci_resource: str | None = None, comedi_device: str | None = None,
               pcl_base: int | None = None, emulator_state: str | None = None,
               card_server: str | None = None) -> list[str]:
    """The lock names of one card set: the real PCI-1720 (by ``pci_resource`` or
    ``comedi_device``) and PCL-833 (``pcl_base``), or the emulated cards (``emulator_state``:
    their state file; else ``card_server``: the server's socket)."""
    names: list[str] = []
    if emulator_state is not None:
        names.append("emulator-" + os.path.realpath(emulator_state))
    if card_server is not None:
        names.append("card-server-" + os.path.realpath(card_server))
    if pci_resource is not None:
        names.append(_resource_pci(pci_resource))
    if comedi_device is not None:
        names.append(_comedi_pci(comedi_device))
    if pcl_base is not None and emulator_state is None and card_server is None:
        names.append(f"pcl833-0x{pcl_base:03X}")
    return names


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def holders(path: str | Path) -> list[tuple[int, str]]:
    """(pid, role) of the processes a lock file names that are alive."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        pid, _, role = line.partition(" ")
        if pid.isdigit() and _alive(int(pid)):
            out.append((int(pid), role))
    return out


class CardLock:
    """Exclusive locks on the cards called ``names`` (all or none), held until :meth:`release`
    or the end of every process that holds them. Raises :class:`CardsBusy` naming the holder
    when another run has one of them. ``role``: how this process is named in the file."""

    def __init__(self, names: list[str], role: str = "prs3 deploy",
                 folder: str | Path | None = None) -> None:
        self.names: list[str] = []
        self.files: list[Path] = []
        self.role, self.folder = role, folder
        self._fds: list[int] = []
        self.add(names)

    def add(self, names: list[str]) -> None:
        """Take the locks of more cards too (all of them, or :class:`CardsBusy` and none of
        them): e.g. an emulator's card server once it is started."""
        role, kept = self.role, len(self._fds)
        files = [lock_file_of(n, self.folder) for n in names]
        try:
            for name, path in zip(names, files, strict=True):
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(fd)
                    who = ", ".join(f"PID {pid} ({what})" for pid, what in holders(path))
                    raise CardsBusy(f"the cards {name} are held by {who or 'another process'} "
                                    f"(lock {path}); wait for that run to land, or end it "
                                    "(a second bridge on the same cards would fight it for "
                                    "the DAC)") from None
                self._fds.append(fd)
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()} {role}\n".encode(), 0)
        except BaseException:
            for fd in self._fds[kept:]:
                os.close(fd)
            del self._fds[kept:]
            raise
        self.names += list(names)
        self.files += files

    @property
    def held(self) -> bool:
        return bool(self._fds)

    def add_holder(self, role: str) -> None:
        """Name this process as a co-holder in the files (the supervisor, after a hand-over)."""
        for fd in self._fds:
            try:
                os.lseek(fd, 0, os.SEEK_END)
                os.write(fd, f"{os.getpid()} {role}\n".encode())
            except OSError:
                pass  # the lock holds without its note

    def release(self) -> None:
        """Close this process's hold (the lock is free once no process holds it)."""
        fds, self._fds = getattr(self, "_fds", []), []
        for fd in fds:
            try:
                os.close(fd)
            except OSError:
                pass

    def __del__(self) -> None:
        self.release()

    def __reduce__(self) -> tuple[Any, ...]:
        # handed to a child process (multiprocessing): the same open files, so the same locks
        from multiprocessing import reduction

        return (_rebuilt, (self.names, self.files, [reduction.DupFd(fd) for fd in self._fds]))

    def __repr__(self) -> str:
        return f"CardLock({self.names!r}, held={self.held})"


def _rebuilt(names: list[str], files: list[Path], duplicates: list[Any]) -> CardLock:
    lock = CardLock.__new__(CardLock)
    lock.names, lock.files = list(names), list(files)
    lock.role, lock.folder = "supervisor", None
    lock._fds = [d.detach() for d in duplicates]
    lock.add_holder("supervisor")
    return lock
