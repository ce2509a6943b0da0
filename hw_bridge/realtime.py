"""Time for the 10 ms loop: clocks that the loop and its backends take as arguments, and the
process settings a real-time loop asks the kernel for.

* :class:`MonotonicClock`: the wall clock; :meth:`~MonotonicClock.sleep_until` sleeps to
  ``spin`` seconds before an absolute deadline and busy-waits the rest (``docs/hardware.md``:
  median 0.2 us late, where a plain sleep is 56 us late);
* :class:`ManualClock`: a clock that moves only when told to: tests and simulated-time
  rehearsals inject it so that no verdict depends on how fast the host is;
* :func:`realtime_setup`: SCHED_FIFO, the loop pinned to one CPU (by default the highest the
  process may use), mlockall and a frozen garbage collector, each where allowed, reporting
  what could not be done. ``prs3 deploy`` calls it for every paced run.
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """A time base [s]: ``now()`` and an absolute ``sleep_until(deadline)`` returning lateness."""

    def now(self) -> float: ...

    def sleep_until(self, deadline: float) -> float: ...


def sleep_then_spin(deadline: float, clock: Callable[[], float] = time.monotonic,
                    spin: float = 0.0015, sleep: Callable[[float], None] = time.sleep) -> float:
    """Sleep to ``spin`` seconds before an absolute deadline [s], then busy-wait; returns the
    lateness [s] (>= 0)."""
    remaining = deadline - clock() - spin
    if remaining > 0.0:
        sleep(remaining)
    now = clock()
    while now < deadline:
        now = clock()
    return now - deadline


class MonotonicClock:
    """``time.monotonic`` with sleep-then-spin waits (the real robot's time base)."""

    def __init__(self, spin: float = 0.0015) -> None:
        self.spin = spin

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline: float) -> float:
        return sleep_then_spin(deadline, time.monotonic, self.spin)


class ManualClock:
    """A clock that moves only by :meth:`advance` and :meth:`sleep_until` (never late)."""

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        """Let ``dt`` seconds pass (e.g. a policy that computes for that long)."""
        self.t += float(dt)

    def sleep_until(self, deadline: float) -> float:
        late = max(self.t - deadline, 0.0)
        self.t = max(self.t, deadline)
        return late


class RealtimeSystem(Protocol):
    """The kernel calls :func:`realtime_setup` makes (injected in tests)."""

    def set_fifo(self, priority: int) -> None: ...

    def pin(self, cpu: int) -> None: ...

    def lock_memory(self) -> None: ...

    def cpus(self) -> set[int]: ...


class LinuxSystem:
    """:class:`RealtimeSystem` of this process: ``sched_setscheduler``, ``sched_setaffinity``,
    ``mlockall`` through libc."""

    def set_fifo(self, priority: int) -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    def pin(self, cpu: int) -> None:
        os.sched_setaffinity(0, {cpu})

    def lock_memory(self) -> None:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
            raise OSError(ctypes.get_errno(), "mlockall failed")

    def cpus(self) -> set[int]:
        return set(os.sched_getaffinity(0))


def default_loop_cpu(system: RealtimeSystem | None = None) -> int:
    """The CPU the loop is pinned to by default: the highest this process may run on (the
    kernel puts most of its own work and interrupts on the low ones)."""
    return max((system or LinuxSystem()).cpus())


def realtime_setup(priority: int = 80, cpu: int | None = None,
                   system: RealtimeSystem | None = None) -> list[str]:
    """SCHED_FIFO at ``priority``, pinned to ``cpu`` (default: :func:`default_loop_cpu`),
    mlockall and a frozen garbage collector, each where allowed; returns what could not be
    done (the loop runs anyway)."""
    sysm = system or LinuxSystem()
    missing = []
    try:
        sysm.set_fifo(priority)
    except (PermissionError, OSError, AttributeError):
        missing.append("SCHED_FIFO (needs root or CAP_SYS_NICE)")
    target = default_loop_cpu(sysm) if cpu is None else cpu
    try:
        sysm.pin(target)
    except (OSError, ValueError):
        missing.append(f"CPU affinity to core {target}")
    try:
        sysm.lock_memory()
    except (OSError, AttributeError):
        missing.append("mlockall (needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK)")
    gc.collect()
    gc.freeze()
    return missing
