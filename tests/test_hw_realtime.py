"""The loop's time base and process settings, with the kernel and the clock injected."""

from __future__ import annotations

import gc

import pytest

from hw_bridge.realtime import ManualClock, default_loop_cpu, realtime_setup, sleep_then_spin


class FakeSystem:
    """Stands for the kernel: records what is asked, refuses what ``refuse`` names."""

    def __init__(self, refuse=(), cpus=(0, 1)):
        self.refuse = set(refuse)
        self.available = set(cpus)
        self.calls: list[tuple] = []

    def _maybe(self, what, *args):
        self.calls.append((what, *args))
        if what in self.refuse:
            raise PermissionError(1, "Operation not permitted")

    def set_fifo(self, priority):
        self._maybe("fifo", priority)

    def pin(self, cpu):
        if cpu not in self.available:
            raise OSError(22, "Invalid argument")
        self._maybe("pin", cpu)

    def lock_memory(self):
        self._maybe("mlock")

    def cpus(self):
        return set(self.available)


def test_realtime_setup_asks_for_everything_and_pins_the_last_cpu():
    system = FakeSystem(cpus=(0, 1, 2, 3))
    assert realtime_setup(priority=70, system=system) == []
    assert system.calls == [("fifo", 70), ("pin", 3), ("mlock",)]
    assert default_loop_cpu(system) == 3
    assert gc.get_freeze_count() > 0
    gc.unfreeze()


def test_realtime_setup_reports_what_it_could_not_do():
    system = FakeSystem(refuse={"fifo", "mlock"})
    missing = realtime_setup(cpu=5, system=system)
    assert missing == ["SCHED_FIFO (needs root or CAP_SYS_NICE)", "CPU affinity to core 5",
                       "mlockall (needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK)"]
    gc.unfreeze()


def test_sleep_then_spin_sleeps_to_the_spin_margin_then_polls_to_the_deadline():
    clock = ManualClock(1.0)
    slept: list[float] = []

    def sleep(seconds):
        slept.append(seconds)
        clock.advance(seconds + 0.0002)  # the kernel wakes us 0.2 ms late

    def now():
        clock.advance(0.0001)  # every poll costs 0.1 ms
        return clock.now()

    late = sleep_then_spin(1.010, now, spin=0.0015, sleep=sleep)
    assert slept == [pytest.approx(0.010 - 0.0001 - 0.0015)]
    assert 0.0 <= late < 0.0001 + 1e-12   # polled up to the deadline: late by one poll at most
    # a deadline already past: no sleep, lateness reported
    slept.clear()
    late = sleep_then_spin(1.0, now, spin=0.0015, sleep=sleep)
    assert slept == [] and late == pytest.approx(clock.now() - 1.0)
