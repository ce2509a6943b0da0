"""The shared wait on another process (tests/helpers.py ``wait_for``), in simulated time: its
guard against a hung machine fires after ``guard`` seconds of the injected clock and never
sooner, and a run that ends before the awaited event fails at once."""

from __future__ import annotations

import subprocess
import sys

import pytest
from helpers import wait_for


class FakeClock:
    """Simulated seconds: ``sleep`` advances them, nothing waits."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def test_the_guard_fires_after_its_simulated_seconds_and_not_before():
    clock = FakeClock()
    with pytest.raises(AssertionError, match="hung: the event did not happen within 10 s"):
        wait_for(lambda: False, "the event", guard=10.0, clock=clock, sleep=clock.sleep,
                 poll=0.5)
    assert 10.0 < clock.now <= 10.5 + 1e-9
    clock = FakeClock()
    wait_for(lambda: clock.now >= 9.9, "the event", guard=10.0, clock=clock, sleep=clock.sleep,
             poll=0.5)
    assert clock.now == pytest.approx(10.0)      # it came in time: no failure at 10 s


def test_a_run_that_ends_first_fails_at_once_naming_its_exit():
    proc = subprocess.Popen([sys.executable, "-c", "import sys; sys.exit(3)"],
                            stderr=subprocess.PIPE, text=True)
    proc.wait()
    clock = FakeClock()
    with pytest.raises(AssertionError, match=r"the run ended \(exit 3\) before the rows"):
        wait_for(lambda: False, "the rows", proc, clock=clock, sleep=clock.sleep)
    assert clock.now == 0.0                       # no waiting for the guard
