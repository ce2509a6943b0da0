"""The loop's time base and process settings, with the kernel and the clock injected."""

from __future__ import annotations

import gc

import numpy as np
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


class LateClock(ManualClock):
    """A clock whose sleeps wake ``late`` seconds after the deadline on the periods named in
    ``stalls`` (period index -> lateness [s]); ``work`` advances it by ``compute`` seconds."""

    def __init__(self, stalls=None, compute=0.0):
        super().__init__(100.0)
        self.stalls = dict(stalls or {})
        self.compute = compute
        self.sleeps = 0

    def sleep_until(self, deadline):
        late = self.stalls.get(self.sleeps, 0.0)
        self.sleeps += 1
        self.t = max(self.t, deadline) + late
        return self.t - deadline

    def work(self):
        self.advance(self.compute)


def test_the_timing_check_measures_missed_deadlines_and_latency_on_an_injected_clock():
    from hw_bridge.realtime import check_host_timing

    # a host that computes a cycle in 1.2 ms and wakes 7 ms late on 3 of 300 periods
    clock = LateClock({10: 0.007, 11: 0.007, 200: 0.007}, compute=0.0012)
    result = check_host_timing(clock, 0.01, 300, clock.work)
    assert result.periods == 300 and clock.sleeps == 300
    assert result.missed == 3 and result.longest_late_run == 2
    assert result.missed_share == pytest.approx(0.01)
    assert np.allclose(result.latency, 0.0012)                     # sample to write
    assert result.write_late[10] == pytest.approx(0.0082)          # 7 ms + the computation
    assert np.median(result.write_late) == pytest.approx(0.0012)
    # the verdict: a 1 % share passes a 2 % threshold, not a 0.5 % one; 2 in a row pass 3
    assert result.problem(0.02, 3) == ""
    assert "1.0 % of the deadlines missed, more than the 0.5 % allowed" in \
        result.problem(0.005, 3)
    assert "2 late periods in a row, more than the 1" in result.problem(0.02, 1)
    # the computation's p99 against what it may take: 1.2 ms passes 3 ms, not 1 ms
    assert result.problem(0.02, 3, 0.003) == ""
    assert "the cycle's computation took 1.20 ms (p99), more than the 1 ms it may take" in \
        result.problem(0.02, 3, 0.001)
    # woken on time, but a 6 ms cycle: every write misses its deadline
    slow = LateClock(compute=0.006)
    result = check_host_timing(slow, 0.01, 10, slow.work)
    assert result.wake_late.max() == 0.0 and result.missed == 10
    assert result.longest_late_run == 10
    # a stall of whole periods goes on from the next period boundary, as the loop does
    stalled = LateClock({5: 0.035})
    check_host_timing(stalled, 0.01, 20)
    # the first deadline one period on, 19 more, and the 3 whole periods the stall took
    assert stalled.t == pytest.approx(100.0 + 0.01 * (1 + 19 + 3))
    with pytest.raises(ValueError, match="periods >= 1"):
        check_host_timing(ManualClock(), 0.01, 0)


def test_the_timing_check_runs_in_a_thread_scheduled_as_the_loop():
    from hw_bridge.realtime import check_in_realtime_thread

    system = FakeSystem(refuse={"fifo"}, cpus=(0, 1))
    clock = LateClock(compute=0.004)
    result, missing = check_in_realtime_thread(clock, 0.01, 50, clock.work, cpu=1,
                                               system=system)
    assert system.calls == [("fifo", 80), ("pin", 1)]
    assert missing == ["SCHED_FIFO (needs root or CAP_SYS_NICE)"]
    assert result.missed == 0 and np.allclose(result.latency, 0.004)


def test_deploy_realtime_refuses_to_move_on_a_host_that_misses_its_deadlines(monkeypatch,
                                                                             capsys):
    """`prs3 deploy --realtime` checks the host's timing before any card opens: on a clock
    that wakes 6 ms late on every fifth period it prints the figures and refuses (20 % of the
    deadlines missed, more than the 2 % allowed); --realtime-max-missed 0.25 accepts it."""
    import hw_bridge.realtime as realtime
    from prs3_cli.main import main

    clocks = []

    def late_clock():
        clocks.append(LateClock({k: 0.006 for k in range(0, 300, 5)}, compute=0.0005))
        return clocks[-1]

    monkeypatch.setattr(realtime, "MonotonicClock", late_clock)
    monkeypatch.setattr(realtime, "cycle_work",
                        lambda params, policy=None: lambda: clocks[-1].work())
    started = []
    monkeypatch.setattr("hw_bridge.card_server.start_card_server",
                        lambda *a, **k: started.append(a) or (_ for _ in ()).throw(
                            RuntimeError("the cards were opened")))
    args = ["deploy", "--policy", "pd_g", "--backend", "emulated", "--realtime", "--duration",
            "1", "--reference", "hold"]
    assert main(args) == 2
    captured = capsys.readouterr()
    assert "300 periods of 10 ms: 60 missed deadlines (20.0 %" in captured.out
    assert "sample-to-write median 0.500 ms" in captured.out
    assert "not started: this host cannot hold the 10 ms deadline now: 20.0 % of the " \
           "deadlines missed, more than the 2 % allowed" in captured.err
    assert started == []                                   # refused before any card opened
    # accepted: the run goes on to the cards (here a card server that fails to start, which
    # deploy reports in one line with the run-failed exit code)
    assert main([*args, "--realtime-max-missed", "0.25"]) == 5
    assert "the cards were opened" in capsys.readouterr().err
    assert "--realtime-check must be" in (main([*args, "--realtime-check", "-1"]) == 2
                                          and capsys.readouterr().err)


def test_deploy_realtime_refuses_a_host_too_slow_for_the_cycles_computation(monkeypatch,
                                                                            capsys):
    """Woken on time, but the cycle's computation takes 3.5 ms, more than the 3 ms that leave
    the card I/O, the policy's round trip and the log their 2 ms of the half period: refused
    with the figure, no deadline missed in the check itself; a dry run is not checked."""
    import hw_bridge.realtime as realtime
    from prs3_cli.main import main

    clock = LateClock(compute=0.0035)
    monkeypatch.setattr(realtime, "MonotonicClock", lambda: clock)
    monkeypatch.setattr(realtime, "cycle_work", lambda params, policy=None: clock.work)
    monkeypatch.setattr("hw_bridge.card_server.start_card_server",
                        lambda *a, **k: (_ for _ in ()).throw(RuntimeError("cards opened")))
    args = ["deploy", "--policy", "pd_g", "--backend", "emulated", "--realtime", "--duration",
            "1", "--reference", "hold"]
    assert main(args) == 2
    captured = capsys.readouterr()
    assert "0 missed deadlines" in captured.out and "median 3.500 ms" in captured.out
    assert "the cycle's computation took 3.50 ms (p99), more than the 3 ms it may take" in \
        captured.err
    sleeps = clock.sleeps
    assert main([*args, "--realtime-max-latency", "0.004"]) == 5
    assert "cards opened" in capsys.readouterr().err
    assert main([*args, "--dry-run", "--amplifiers-disabled"]) == 5
    assert "cards opened" in capsys.readouterr().err
    assert clock.sleeps == sleeps + 300            # the dry run: no check


def test_a_stalled_output_stream_never_holds_the_phase_reports_caller():
    """The loop's phase messages go through a queue to a thread of their own: with the
    operator's stream stalled (a write that never returns), every report returns at once and
    close() gives up after its timeout; the messages reach the stream in order once it
    flows."""
    import threading

    from hw_bridge.phases import PhaseReporter

    flowing, printed = threading.Event(), []

    def say(text):
        flowing.wait()
        printed.append(text)

    reporter = PhaseReporter(say)

    def loop():  # the caller: 200 reports, then the end of the run
        for k in range(200):
            reporter(f"phase {k}")
        reporter.close(timeout=0.05)

    caller = threading.Thread(target=loop)
    caller.start()
    caller.join(30.0)   # with a blocking report it would wait for the stream for ever
    assert not caller.is_alive() and not printed
    flowing.set()
    reporter._thread.join(5.0)
    assert printed == [f"phase {k}" for k in range(200)]

    def broken(text):
        raise OSError("the terminal is gone")

    reporter = PhaseReporter(broken)
    reporter("start-up")
    reporter.close()
    assert not reporter._thread.is_alive()            # a broken stream ends nothing
