"""The supervisor's takeover without a blind period, the loop and the supervisor watching each
other, and a liveness judgement that does not depend on the host's speed in simulated time.

The takeover's physics is tested in this process (the loop's death stands in as an exception
from its heartbeat, right after its DAC write: the cards hold its last command, as after a
SIGKILL there), in simulated time and paced on a manual clock; the processes themselves (a
SIGKILL of the loop at 20 moments of a run, a SIGKILL of the supervisor, a loop stalled in wall
time) with the emulated cards served by a card server. Every verdict is on the emulated plant,
in simulated time; wall clocks only bound how long a test may wait.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import baselines
from experiments.kill_sweep import SAFETY, kill_cycles, low_tracking, sweep
from hw_bridge.access import CardAccess
from hw_bridge.backends import EmulatedBackend
from hw_bridge.card_server import EmulatorSpec, RemoteCards, start_card_server
from hw_bridge.emulator import CardEmulator
from hw_bridge.heartbeat import Beat
from hw_bridge.loop import START_POSE, run
from hw_bridge.motion import MotionConfig, model_for
from hw_bridge.realtime import ManualClock
from hw_bridge.supervisor import (
    PACED_TIMEOUT,
    Liveness,
    Supervisor,
    SupervisorSettings,
    first_sample,
    predicted,
    take_over,
)
from prs3_env.references import Reference
from prs3_env.references.presets import fig7_tracking
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import Plant

P = RobotParams.default()
BUILT = RobotParams.default_as_built()
REF = low_tracking(P)
TRACKING = dataclasses.replace(fig7_tracking(P), duration=8.0)
SETTINGS = SupervisorSettings(P.to_toml_string(), MotionConfig(), SAFETY, None, None)


# --- the liveness judgement -----------------------------------------------------------------
def beat(seq: int, mode: str = "run") -> Beat:
    z = np.zeros(3)
    return Beat(seq, mode, seq, 0.0, 1, 0.0, 0.0, z.astype(np.int64), z.astype(np.int64), z, z,
                z, z, z)


def test_in_simulated_time_a_silent_but_living_loop_is_never_taken_over():
    # a loaded host: a beat, then no other for a day of wall clock; the process runs or sleeps
    states = iter(["R", "S", "D", "S"] * 10)
    judge = Liveness(timeout=None, loop_pid=4242, state_of=lambda pid: next(states))
    assert judge.judge(beat(2), False, 0.0) == ""
    for now in (1.0, 5.1, 60.0, 86400.0):
        assert judge.judge(beat(2), False, now) == ""
    assert "ended without landing" in judge.judge(beat(2), True, 86400.1)


def test_a_stopped_loop_is_taken_over_after_the_grace_and_paced_a_silent_one_after_the_timeout():
    stopped = Liveness(timeout=None, loop_pid=4242, stopped_grace=0.2, state_of=lambda pid: "T")
    assert stopped.judge(beat(2), False, 0.0) == ""
    assert stopped.judge(beat(2), False, 0.19) == ""
    assert not stopped.hung
    assert "stopped (state T)" in stopped.judge(beat(2), False, 0.2) and stopped.hung
    paced = Liveness(timeout=PACED_TIMEOUT, loop_pid=4242, state_of=lambda pid: "R")
    assert paced.judge(None, False, 0.0) == ""       # no deadline before the first beat
    assert paced.judge(None, False, 10.0) == ""
    assert paced.judge(beat(1), False, 10.0) == ""
    assert paced.judge(beat(2), False, 10.04) == ""  # a new beat: the deadline moves on
    assert paced.judge(beat(2), False, 10.089) == ""
    assert "no heartbeat for 0.05" in paced.judge(beat(2), False, 10.0905) and paced.hung
    assert "gave the cards up" in paced.judge(beat(3, "abandoned"), False, 10.1)


# --- the takeover, in this process ------------------------------------------------------------
class _Died(Exception):
    """The loop's death right after its DAC write and heartbeat."""


class Recorder:
    """A watchdog that keeps the beats (on ``clock``'s time) and ends the loop after the beat of
    ``cycle``, or reports itself lost from ``lost_at`` on."""

    def __init__(self, cycle: int | None = None, clock: ManualClock | None = None,
                 lost_at: int | None = None) -> None:
        self.cycle, self.clock, self.lost_at = cycle, clock, lost_at
        self.beats: list[Beat] = []

    def beat(self, mode, cycle, raw, counts, q_offset, q, qd, volts, volts_before=None,
             t=0.0, delay=0.0):  # noqa: ANN001, ANN201
        wall = self.clock.now() if self.clock is not None else 0.0
        self.beats.append(Beat(len(self.beats) * 2 + 2, mode, cycle, wall, os.getpid(), t, delay,
                               raw, counts, q_offset, np.array(q), np.array(qd), np.array(volts),
                               np.array(volts if volts_before is None else volts_before)))
        if cycle == self.cycle:
            raise _Died

    def lost(self) -> str:
        if self.lost_at is not None and self.beats and self.beats[-1].cycle >= self.lost_at:
            return "the supervisor (pid 1) was killed by SIGKILL"
        return ""

    def abandon(self) -> None:
        pass

    def finish(self) -> None:
        pass


def emulated(clock: ManualClock | None = None,
             reference: Reference = REF) -> tuple[CardEmulator, EmulatedBackend]:
    plant = Plant(BUILT)
    plant.reset(reference.initial_pose())
    emulator = CardEmulator(plant)
    return emulator, EmulatedBackend(P, emulator, realtime=clock is not None, clock=clock)


def die_at(cycle: int, clock: ManualClock | None = None,
           reference: Reference = REF) -> tuple[CardEmulator, Beat]:
    """A run from the reference's first pose whose loop dies after the write of ``cycle``."""
    emulator, backend = emulated(clock, reference)
    recorder = Recorder(cycle, clock)
    with pytest.raises(_Died):
        run(baselines.make("paden_panja", params=P), backend, reference, safety=SAFETY,
            start=START_POSE, watchdog=recorder)
    return emulator, recorder.beats[-1]


def assert_landed(emulator: CardEmulator, report: dict) -> None:
    assert report["stop_kind"] == "controlled" and report["landed"], report
    assert report["stop_max_speed_m_s"] <= 0.03               # after the brake's two periods
    assert emulator.plant.q.max() < P.slider_min + 1e-4       # on the lower stops
    assert np.abs(emulator.plant.qd).max() < 1e-3
    assert emulator.dac_codes.tolist() == [0x800] * 4


@pytest.mark.slow
def test_the_supervisor_brakes_from_the_state_predicted_at_the_next_period():
    emulator, last = die_at(96)   # the sliders at their fastest, 0.1 m/s
    speed = np.abs(last.qd).max()
    assert speed > 0.06                                       # the platform moves fast
    # the takeover's first sample is the loop's next one: the plant runs out the last
    # command's period, no more
    backend = EmulatedBackend(P, emulator)
    backend.resume(last.raw, last.counts, last.q_offset)
    assert first_sample(P, backend, False, last, False, ManualClock()) == 1
    assert emulator.clock() == pytest.approx(last.t + P.control_period)
    counts, q = backend.read()
    qd, q_pred, _ = predicted(model_for(P), MotionConfig(), last, q, 1)
    truth = emulator.plant.qd
    # the prediction through the commands the DAC held knows the speed within a few mm/s
    assert np.abs(qd - truth).max() < 0.004
    assert np.abs(q_pred - q).max() < 0.5e-3
    report = take_over(P, SETTINGS, backend, False, last)
    assert report["takeover"]["periods_after_beat"] == 1
    # the brake: its first command acts a computation into the period, the second stops it
    assert report["brake_speed_m_s"] <= speed + 0.03
    assert_landed(emulator, report)


@pytest.mark.slow
@pytest.mark.parametrize("cycle", [150, 180])
def test_after_a_death_in_the_tracking_run_the_supervisor_lands_as_slowly_as_the_loop(cycle):
    # the case: the tracking reference about home, the loop dead at 1.5 s (and 1.8 s).
    # Braking from 5 periods of blind running with the velocity of the last beat left 27.5
    # to 28.5 mm/s after the brake here; the loop's own landings stay under 1.5 times their
    # 10 mm/s descent after it
    emulator, last = die_at(cycle, reference=TRACKING)
    report = take_over(P, SETTINGS, EmulatedBackend(P, emulator), False, last)
    assert report["takeover"]["periods_after_beat"] == 1
    assert report["stop_max_speed_m_s"] <= 1.5 * MotionConfig().lower_speed
    assert_landed(emulator, report)


@pytest.mark.slow
def test_paced_the_supervisor_samples_at_the_first_boundary_after_it_saw_the_loop_die():
    clock = ManualClock(100.0)
    emulator, last = die_at(60, clock)
    assert np.abs(last.qd).max() > 0.05
    clock.advance(0.013)     # the supervisor sees the death 13 ms after the beat
    backend = EmulatedBackend(P, emulator, realtime=True, clock=clock)
    report = take_over(P, SETTINGS, backend, True, last, clock=clock)
    # the beat's sample was a write's delay before it: the next boundary but one
    assert report["takeover"]["periods_after_beat"] == 2
    assert report["takeover"]["seen_after_beat_s"] == pytest.approx(0.013)
    assert_landed(emulator, report)


@pytest.mark.slow
def test_a_hung_loop_is_taken_over_after_the_paced_timeout_in_simulated_time_too():
    emulator, last = die_at(60)
    backend = EmulatedBackend(P, emulator)
    report = take_over(P, SETTINGS, backend, False, last, hang=True)
    # a hang is seen only after PACED_TIMEOUT: the plant runs under the last command meanwhile
    assert report["takeover"]["periods_after_beat"] == 1 + round(PACED_TIMEOUT / P.control_period)
    assert_landed(emulator, report)


@pytest.mark.slow
def test_a_loop_whose_watchdog_is_gone_lands_the_platform_and_says_why(capsys):
    emulator, backend = emulated()
    summary = run(baselines.make("paden_panja", params=P), backend, REF, safety=SAFETY,
                  start=START_POSE, watchdog=Recorder(lost_at=40))
    assert summary.ended == "the supervisor (pid 1) was killed by SIGKILL: no watchdog"
    assert summary.run_cycles == 41           # stopped at the next cycle
    assert summary.stop_kind == "controlled" and summary.landed
    assert summary.stop_max_speed_m_s <= 0.03
    assert "prs3: the supervisor (pid 1) was killed by SIGKILL: landing the platform" in \
        capsys.readouterr().err
    assert emulator.plant.q.max() < P.slider_min + 1e-4
    assert emulator.dac_codes.tolist() == [0x800] * 4


# --- the processes ----------------------------------------------------------------------------
def served(tmp_path: Path):  # noqa: ANN201
    spec = EmulatorSpec(BUILT.to_toml_string(), tuple(float(x) for x in REF.initial_pose()), {})
    server, address = start_card_server(spec, None, str(tmp_path / "state.json"))
    return server, address, RemoteCards(address)


def test_a_client_that_drives_the_plant_knows_its_clock_one_that_watches_asks(tmp_path):
    """The card server's answers carry the emulator's clock: the client that advanced the
    plant reads it without a request of its own, and a client that only watched (the
    supervisor until it takes over) asks, so it never sees a time older than the plant's."""
    server, address, loop = served(tmp_path)
    watcher = RemoteCards(address)
    try:
        period = P.control_period
        assert watcher.clock() == loop.clock() == 0.0
        for k in range(1, 6):
            loop.advance()
            assert loop.clock() == pytest.approx(k * period, abs=1e-12)
        assert watcher.clock() == loop.clock()     # asked: the loop's five periods are seen
        watcher.advance(2 * period)                # the watcher drives now (a takeover)
        assert watcher.clock() == pytest.approx(7 * period, abs=1e-12)
        loop.read8(address.pcl_base)               # any answer brings the clock up to date
        assert loop.clock() == watcher.clock()
    finally:
        watcher.close()
        loop.shutdown()
        server.join(30)


class KillsItsSupervisor:
    """The supervisor's heartbeat; after the beat of ``cycle`` the supervisor gets SIGKILL (and
    is waited for: its end of the socket pair is closed when the next cycle looks)."""

    def __init__(self, inner: Supervisor, cycle: int) -> None:
        self.inner, self.cycle = inner, cycle

    def beat(self, mode, cycle, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN201
        self.inner.beat(mode, cycle, *args, **kwargs)
        if cycle == self.cycle:
            os.kill(self.inner.process.pid, signal.SIGKILL)
            self.inner.process.join(60.0)

    def lost(self) -> str:
        return self.inner.lost()

    def abandon(self) -> None:
        self.inner.abandon()

    def finish(self) -> None:
        self.inner.finish()


@pytest.mark.slow
def test_sigkill_of_the_supervisor_makes_the_loop_land(tmp_path, capsys):
    server, address, cards = served(tmp_path)
    supervisor = Supervisor(P, CardAccess(False, server=address), MotionConfig(), SAFETY,
                            tmp_path / "run.csv")
    try:
        summary = run(baselines.make("paden_panja", params=P), EmulatedBackend(P, cards), REF,
                      safety=SAFETY, start=START_POSE, log_path=tmp_path / "run.csv",
                      watchdog=KillsItsSupervisor(supervisor, 40))
    finally:
        supervisor.close()
        cards.shutdown()
        server.join(60.0)
    pid = supervisor.process.pid
    assert summary.ended == f"the supervisor (pid {pid}) was killed by SIGKILL: no watchdog"
    assert summary.run_cycles == 41
    assert summary.stop_kind == "controlled" and summary.landed
    assert summary.stop_max_speed_m_s <= 0.03
    assert f"prs3: the supervisor (pid {pid}) was killed by SIGKILL" in capsys.readouterr().err
    assert not (tmp_path / "run.supervisor.json").exists()
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["dac_codes"] == [0x800] * 4 and max(state["q"]) < P.slider_min + 1e-4


class StallsOnce:
    """The Paden-Panja controller, stalled ``seconds`` of wall clock at its ``at``-th call (a
    host so loaded that the loop beats nothing for that long)."""

    def __init__(self, seconds: float, at: int = 30) -> None:
        self.inner = baselines.make("paden_panja", params=P)
        self.obs_layout = self.inner.obs_layout
        self.seconds, self.at, self.calls = seconds, at, 0

    def reset(self) -> None:
        self.inner.reset()
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):  # noqa: ANN001, ANN201, ARG002
        self.calls += 1
        if self.calls == self.at:
            time.sleep(self.seconds)
        return self.inner.predict(obs)


def _stalled_loop(address, folder: str) -> None:  # noqa: ANN001
    """The loop's process (forked): a run whose policy stalls 6 s of wall clock once."""
    code = 1
    try:
        cards = RemoteCards(address)
        log = Path(folder) / "run.csv"
        supervisor = Supervisor(P, CardAccess(False, server=address), MotionConfig(), SAFETY,
                                log)
        try:
            summary = run(StallsOnce(6.0), EmulatedBackend(P, cards), REF, safety=SAFETY,
                          start=START_POSE, log_path=log, watchdog=supervisor)
        finally:
            supervisor.close()
        (Path(folder) / "summary.json").write_text(json.dumps(
            {"ended": summary.ended, "landed": summary.landed,
             "stop_max_speed_m_s": summary.stop_max_speed_m_s,
             "supervisor_exit": supervisor.process.exitcode}))
        cards.shutdown()
        code = 0
    finally:
        os._exit(code)


@pytest.mark.slow
def test_in_simulated_time_a_loop_stalled_in_wall_time_is_not_taken_over(tmp_path):
    # 6 s without a beat: longer than the 5 s wall-clock deadline a simulated-time run had.
    # The loop runs in a child process: a supervisor that took it for hung would kill it
    server, address, cards = served(tmp_path)
    cards.close()
    loop = mp.get_context("fork").Process(target=_stalled_loop, args=(address, str(tmp_path)))
    loop.start()
    loop.join(600.0)
    server.join(60.0)
    assert loop.exitcode == 0, f"the loop ended with {loop.exitcode}"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["ended"] == "completed" and summary["landed"]
    assert summary["stop_max_speed_m_s"] <= 0.03
    assert summary["supervisor_exit"] == 0            # it ended with the loop's "done"
    assert not (tmp_path / "run.supervisor.json").exists()


# --- SIGKILL of the loop over a whole run -----------------------------------------------------
def test_the_kill_moments_cover_the_rise_the_run_the_brake_and_the_landing():
    phases = ["rise:liftoff"] * 50 + ["rise:rise"] * 250 + ["run"] * 150 + \
        ["stop:hold"] * 30 + ["stop:lower"] * 300 + ["stop:settle"] * 30 + ["stop:release"] * 50
    kills = kill_cycles(phases, 20)
    assert len(kills) == 20
    hit = {phases[k.cycle].split(":")[0] for k in kills} | {phases[k.cycle] for k in kills}
    assert {"rise", "run", "stop:hold", "stop:lower", "stop:release"} <= hit
    # the stop's first cycle: its brake not yet written, and written
    assert {(k.cycle, k.where) for k in kills if k.cycle == 450} == {
        (450, "after write"), (450, "before write")}
    assert {k.where for k in kills} == {"after write", "before write"}
    assert len({(k.cycle, k.where) for k in kills}) == 20


@pytest.mark.slow
def test_sigkill_of_the_loop_at_20_moments_of_a_run_lands_every_time():
    phases, rows = sweep(20, parallel=2)   # each kill with its own cards and supervisor
    seen = {r["phase"].split(":")[0] for r in rows} | {r["phase"] for r in rows}
    assert {"rise", "run", "stop:brake", "stop:lower", "stop:release"} <= seen, seen
    for r in rows:
        where = f"SIGKILL at cycle {r['cycle']} ({r['phase']}, {r['where']}): {r}"
        assert "ended without landing" in r["why"] and not r["error"], where
        assert r["periods_after_beat"] == 1, where           # no blind period
        assert r["stop_kind"] == "controlled" and r["landed"], where
        assert r["after_brake"] <= 0.03, where
        assert r["on_stops"] and r["still"] and r["dac_0x800"], where
