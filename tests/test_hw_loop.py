"""The real-time loop with the real drivers on the card emulator: tracking, and every way out
ending with the platform landed on its lower stops and 0x800 on all four DAC channels."""

from __future__ import annotations

import csv
import dataclasses
import functools
import os
import signal

import gymnasium as gym
import numpy as np
import pytest

import baselines
import prs3_env  # noqa: F401
from experiments.harness import Task, evaluate
from experiments.standard import tracking_reference
from hw_bridge.backends import EmulatedBackend
from hw_bridge.cards import last_dac_codes
from hw_bridge.emulator import CardEmulator
from hw_bridge.loop import START_POSE, START_REST, run
from hw_bridge.motion import MotionConfig, rest_pose
from hw_bridge.realtime import ManualClock
from hw_bridge.safety import SafetyConfig
from hw_bridge.stopping import largest_speed
from prs3_env.robot.params import RobotParams
from prs3_env.sim.plant import Plant

P = RobotParams.default()
BUILT = RobotParams.default_as_built()  # the emulated robot: the drawing, built
REF = dataclasses.replace(tracking_reference(P), duration=3.0)
# the Fig. 7-like motion asks the sliders for up to 0.3 m/s, the default speed limit
LOOSE = SafetyConfig(max_volts=10.0, max_slew=1e4, max_speed=0.34)
LANDING_SPEED = 0.03  # [m/s]: the bound on any slider once the brake is over
# [s] from the encoders' sample to the DAC write: none, the emulator's default (the
# environments' computation delay), twice the paper's "under 4 ms"
DELAYS = (0.0, 0.005, 0.008)


def emulated(reference=REF, realtime=False, clock=None, start=START_POSE, **emulator_options):
    plant = Plant(BUILT)
    plant.reset(rest_pose(P) if start == START_REST else reference.initial_pose())
    emulator = CardEmulator(plant, **emulator_options)
    return emulator, EmulatedBackend(P, emulator, realtime=realtime, clock=clock)


def read_log(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def assert_landed(emulator, rows, summary):
    """The done-when of issue 12, from the run log's t and q0..q2 and the emulated cards."""
    stop = [r for r in rows if r["mode"] == "stop"]
    assert stop, "no stop phase in the log"
    t = [float(r["t"]) for r in stop]
    q = [[float(r[f"q{i}"]) for i in range(3)] for r in stop]
    # the stop's first two logged periods are the brake (its first command reaches the DAC a
    # computation after the stop's first sample; a zero-order hold stops a slider within one
    # period of acting); from their end on, no slider is faster than 0.03 m/s
    assert largest_speed(t[2:], q[2:]) < LANDING_SPEED
    assert summary.stop_max_speed_m_s < LANDING_SPEED and summary.landed
    # resting on the lower stops, in the log and in the simulated robot
    assert max(q[-1]) < P.slider_min + 0.5e-3
    assert emulator.plant.q.max() < P.slider_min + 1e-4
    assert last_dac_codes(emulator.journal) == {0: 0x800, 1: 0x800, 2: 0x800, 3: 0x800}
    assert np.array_equal(emulator.dac_codes, [0x800] * 4)
    q_end = emulator.plant.q
    emulator.advance(0.5)  # at 0 V it stays where it is: on its stops
    assert np.abs(emulator.plant.q - q_end).max() < 1e-5


def policy_for(name):
    env = gym.make("PRS3-Track-v0")
    return baselines.make(name, env=env)


@pytest.mark.slow
def test_loop_tracks_like_the_environment_with_a_baseline_and_an_agent(tmp_path):
    import agents
    from agents.policy import PRETRAINED

    for name, make in (("paden_panja", lambda: policy_for("paden_panja")),
                       ("agent", agents.load)):
        emulator, backend = emulated()
        summary = run(make(), backend, REF, safety=LOOSE, log_path=tmp_path / f"{name}.csv",
                      start=START_POSE)
        assert summary.ended == "completed" and summary.run_cycles == 300
        # the emulator's plant: the drawing, its DAC written 5 ms into the period, as the
        # environment's
        same = {"robot": P}
        env_result = evaluate(str(PRETRAINED) if name == "agent" else name,
                              Task("t", "PRS3-Track-v0", REF, env_kwargs=same), keep_trace=False)
        bridge = np.sqrt(np.mean(np.square(summary.rms_error_m)))
        sim = np.sqrt(np.mean(np.square(env_result.metrics["rms_error_m"])))
        assert bridge == pytest.approx(sim, rel=0.1, abs=2e-5), name
        rows = read_log(tmp_path / f"{name}.csv")
        assert_landed(emulator, rows, summary)
        assert all(e.writes == 1 and e.held_s == 0.0 for e in emulator.unsafe_events)
        run_rows = [r for r in rows if r["mode"] == "run"]
        assert len(run_rows) == 300 and float(run_rows[-1]["t"]) == pytest.approx(2.99)
        assert len(rows) == summary.cycles  # the log goes on until the platform rests
        # the encoders wrapped below their homing position and the loop did not notice
        assert any(int(r["count0"]) < 0 for r in rows)
        # the identification's format, beside the CSV, and a plot
        from hw_bridge.cycle_log import plot_run
        from prs3_env.robot.run_log import RunLog

        log = RunLog.load(tmp_path / f"{name}.npz", P.control_period)
        assert log.n_samples == summary.cycles and log.source == "bridge"
        # the loop's timing goes with the data: the emulator's DAC delay, in simulated time
        assert log.extra["dac_delay_s"] == pytest.approx(emulator.dac_delay)
        assert log.extra["dac_delay_max_s"] == pytest.approx(emulator.dac_delay)
        assert plot_run(tmp_path / f"{name}.csv").stat().st_size > 10_000


@pytest.mark.slow
def test_a_run_from_the_lower_stops_rises_runs_and_lands(tmp_path):
    emulator, backend = emulated(start=START_REST)
    phases: list[str] = []
    summary = run(policy_for("paden_panja"), backend, dataclasses.replace(REF, duration=1.0),
                  safety=LOOSE, log_path=tmp_path / "run.csv", start=START_REST,
                  motion=MotionConfig(rise_speed=0.02), on_phase=phases.append)
    rows = read_log(tmp_path / "run.csv")
    assert summary.ended == "completed" and summary.run_cycles == 100
    # the operator hears of each phase once, in order, the run's start at its first cycle
    assert [p.split(":")[0] for p in phases] == ["start-up", "rise", "run", "landing", "landed"]
    first_run = next(float(r["t"]) for r in rows if r["mode"] == "run")
    said = float(phases[2].split("from t = ")[1].split(" s")[0])
    assert said == pytest.approx(first_run, abs=0.006) and "(100 cycles)" in phases[2]
    assert "controlled stop" in phases[3] and "0x800 on every DAC channel" in phases[4]
    rise = [r for r in rows if r["mode"] == "rise"]
    assert rise[0]["phase"] == "rise:liftoff" and len(rise) > 600
    # homed on the stops, lifted at the rise's speed to the reference's first pose
    assert float(rise[0]["q0"]) == pytest.approx(P.slider_min, abs=3e-6)
    t = [float(r["t"]) for r in rise]
    q = [[float(r[f"q{i}"]) for i in range(3)] for r in rise]
    assert largest_speed(t, q) < 0.02 * 1.2
    first = [r for r in rows if r["mode"] == "run"][0]
    q_start = REF.initial_pose()
    assert abs(float(first["q0"]) - float(first["q_ref0"])) < 0.5e-3, q_start
    assert_landed(emulator, rows, summary)


class Faulty:
    """A policy that misbehaves after ``after`` calls; "slow" computes 8 ms on ``clock``."""

    def __init__(self, kind: str, after: int = 50, clock: ManualClock | None = None) -> None:
        self.inner = policy_for("paden_panja")
        self.obs_layout = self.inner.obs_layout
        self.kind, self.after, self.calls, self.clock = kind, after, 0, clock

    def reset(self):
        self.inner.reset()
        self.calls = 0

    def predict(self, obs, **kwargs):
        self.calls += 1
        if self.calls > self.after:
            if self.kind == "raise":
                raise RuntimeError("boom")
            if self.kind == "nan":
                return np.array([np.nan, 0.0, 0.0], dtype=np.float32), None
            if self.kind == "slow":
                self.clock.advance(0.008)
            if self.kind == "up":  # drives every slider up hard (a runaway policy)
                return np.full(3, 10.0, dtype=np.float32), None
            if self.kind.startswith("sig") and self.calls == self.after + 1:
                os.kill(os.getpid(), getattr(signal, self.kind.upper()))
        return self.inner.predict(obs)


@pytest.mark.parametrize("kind, reason", [("raise", "policy raised RuntimeError"),
                                          ("nan", "non-finite"), ("slow", "overran"),
                                          ("sigint", "signal SIGINT"),
                                          ("sigterm", "signal SIGTERM"),
                                          ("sighup", "signal SIGHUP"),
                                          ("sigquit", "signal SIGQUIT")])
@pytest.mark.slow
def test_every_fault_lands_the_platform_then_writes_0x800(kind, reason, tmp_path):
    # an overrun is a fault only against a paced clock: pace that run by a manual clock, on
    # which the slow policy spends 8 ms (no verdict depends on how fast the host is)
    clock = ManualClock() if kind == "slow" else None
    emulator, backend = emulated(realtime=kind == "slow", clock=clock)
    log = tmp_path / "run.csv"
    summary = run(Faulty(kind, clock=clock), backend, REF, safety=LOOSE, log_path=log,
                  start=START_POSE)
    assert reason in summary.ended and summary.stop_kind == "controlled"
    assert 50 <= summary.run_cycles <= 52
    rows = read_log(log)
    assert len(rows) == summary.cycles  # every cycle up to the rest is in the log
    assert_landed(emulator, rows, summary)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [DELAYS[0], DELAYS[2]])
@pytest.mark.parametrize("kind, reason", [("none", "completed"), ("sigint", "signal SIGINT"),
                                          ("raise", "policy raised RuntimeError")])
def test_landings_hold_whatever_the_computation_delay(kind, reason, delay, tmp_path):
    """The emulator's DAC applies each write ``delay`` into its period (the default 5 ms is
    the test above): the bridge predicts the state at the write from the backend's delay."""
    emulator, backend = emulated(dac_delay=delay)
    assert backend.dac_delay() == delay
    log = tmp_path / "run.csv"
    summary = run(Faulty(kind), backend, REF, safety=LOOSE, log_path=log, start=START_POSE)
    assert summary.ended == reason if kind == "none" else reason in summary.ended
    assert summary.stop_kind == "controlled"
    assert_landed(emulator, read_log(log), summary)


@pytest.mark.slow
def test_a_hung_policy_in_its_worker_cannot_block_the_loop(tmp_path):
    """The policy spins forever (holding its interpreter's lock) after 50 answers: the loop,
    in simulated time, gives up on it after the hang timeout and lands the platform."""
    from agents.resolve import make_policy
    from hw_bridge.policy_worker import ProcessRunner

    emulator, backend = emulated()
    runner = ProcessRunner(functools.partial(make_policy, "hw_test_policies:hang_after_50", P),
                           P, backend.clock, hang_timeout=2.0)
    worker = runner.process
    log = tmp_path / "run.csv"
    summary = run(runner, backend, REF, safety=LOOSE, log_path=log, start=START_POSE)
    assert "policy did not answer" in summary.ended and summary.run_cycles == 50
    assert not worker.is_alive()  # killed, not waited for
    assert_landed(emulator, read_log(log), summary)


@pytest.mark.slow
def test_a_policy_raising_in_its_worker_is_a_controlled_stop(tmp_path):
    from agents.resolve import make_policy
    from hw_bridge.policy_worker import ProcessRunner

    emulator, backend = emulated()
    runner = ProcessRunner(functools.partial(make_policy, "hw_test_policies:raise_after_50", P),
                           P, backend.clock)
    summary = run(runner, backend, REF, safety=LOOSE, log_path=tmp_path / "run.csv",
                  start=START_POSE)
    assert "boom in the worker" in summary.ended and summary.run_cycles == 50
    assert_landed(emulator, read_log(tmp_path / "run.csv"), summary)


@pytest.mark.parametrize("delay", DELAYS)
@pytest.mark.slow
def test_a_runaway_policy_trips_the_soft_limit_early_enough_and_brakes_unslowed(tmp_path,
                                                                               delay):
    # without the prediction of the state at the write, the brake of a slider at 0.3 m/s
    # overshoots when the write comes 5 ms or more into the period, and the hold rings
    emulator, backend = emulated(dac_delay=delay)
    slow_slew = SafetyConfig(max_volts=10.0, max_slew=100.0)  # 1 V per period for the policy
    top = []
    original = emulator.advance

    def advance(dt=None):
        original(dt)
        top.append(emulator.plant.q.max())

    emulator.advance = advance
    summary = run(Faulty("up", after=20), backend, REF, safety=slow_slew,
                  log_path=tmp_path / "run.csv", start=START_POSE)
    assert "upper end stop" in summary.ended or "m/s" in summary.ended
    # never within the 10 mm margin of the upper stop
    assert max(top) < P.slider_max - 0.01
    rows = read_log(tmp_path / "run.csv")
    first = next(i for i, r in enumerate(rows) if r["mode"] == "stop")
    v0 = [float(rows[first - 1][f"v_applied{i}"]) for i in range(3)]
    v1 = [float(rows[first][f"v_applied{i}"]) for i in range(3)]
    # the brake is not slowed by the 1 V-per-period slew limit
    assert max(abs(a - b) for a, b in zip(v0, v1, strict=True)) > 2.0
    assert_landed(emulator, rows, summary)


def sensing_run(fault, delay, safety):
    """A tracking run on the emulator whose encoders ``fault`` ("glitch": slider 1's jumps
    50 mm at the 40th policy call; "freeze": slider 0's stops counting at the 30th) with the
    DAC written ``delay`` [s] into each period: the summary, the log, and the true slider
    positions [m] and largest speed [m/s] at the end of every period."""
    emulator, backend = emulated(dac_delay=delay)
    truth: list[tuple[np.ndarray, float]] = []
    original = emulator.advance

    def advance(dt=None):
        original(dt)
        truth.append((emulator.plant.q.copy(), float(np.abs(emulator.plant.qd).max())))

    emulator.advance = advance

    class Failing(Faulty):
        def predict(self, obs, **kw):
            self.calls += 1
            if fault == "glitch" and self.calls == 40:
                emulator.glitch_encoder(1, 20_000)  # 50 mm in one period
            if fault == "freeze" and self.calls == 30:
                emulator.freeze_encoder(0)
            return self.inner.predict(obs)

    log = None
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        log = f"{folder}/r.csv"
        summary = run(Failing("none"), backend, REF, safety=safety, log_path=log,
                      start=START_POSE)
        rows = read_log(log)
    return emulator, summary, rows, truth


def assert_landed_open_loop(emulator, summary, rows, truth):
    """A sensing stop's landing, from the true speeds (an encoder it did not trust may show
    anything): the open-loop brake takes off most of the speed the stop began with (its
    velocity is the model's, not measured), and from the hold's end on, the steps down and the
    release, no slider is faster than 0.03 m/s; then the platform rests on its stops and the
    DAC holds 0x800."""
    stop = [i for i, r in enumerate(rows) if r["mode"] == "stop"]
    first = stop[0]
    # truth[k]: the end of row k's period
    began = truth[first - 1][1]
    assert max(t[1] for t in truth[first + 2:]) < max(0.5 * began, 0.1)
    descent = [i for i in stop if rows[i]["phase"] in ("stop:step", "stop:release")]
    assert descent, "no descent in the log"
    assert max(truth[i][1] for i in descent) < LANDING_SPEED
    assert emulator.plant.q.max() < P.slider_min + 1e-4
    assert last_dac_codes(emulator.journal) == {0: 0x800, 1: 0x800, 2: 0x800, 3: 0x800}
    q_end = emulator.plant.q
    emulator.advance(0.5)  # at 0 V it stays on its stops
    assert np.abs(emulator.plant.q - q_end).max() < 1e-5


@pytest.mark.slow
def test_encoder_glitch_is_a_sensing_stop_open_loop():
    emulator, summary, rows, truth = sensing_run("glitch", DELAYS[1], LOOSE)
    assert "encoder jump: slider 1" in summary.ended and summary.stop_kind == "sensing"
    # open loop from the last good pose: held, then stepped down slowly; how slowly depends
    # on how well the robot file knows the friction (docs/hardware.md)
    assert_landed_open_loop(emulator, summary, rows, truth)


@pytest.mark.slow
def test_a_frozen_encoder_under_a_one_volt_clamp_is_found_within_millimetres():
    emulator, summary, rows, truth = sensing_run("freeze", DELAYS[1], SafetyConfig(max_volts=1.0))
    assert "stuck encoder: slider 0" in summary.ended and summary.stop_kind == "sensing"
    frozen_at = truth[28][0][0]
    travel = max(abs(q[0] - frozen_at) for q, _ in truth[29:summary.run_cycles + 1])
    assert travel < 0.01  # the old check (2 V for 50 periods) let it run 143 mm
    assert_landed_open_loop(emulator, summary, rows, truth)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [DELAYS[0], DELAYS[2]])
@pytest.mark.parametrize("fault, words", [("glitch", "encoder jump: slider 1"),
                                          ("freeze", "stuck encoder: slider 0")])
def test_sensing_stops_land_slowly_whatever_the_computation_delay(fault, words, delay):
    safety = LOOSE if fault == "glitch" else SafetyConfig(max_volts=1.0)
    emulator, summary, rows, truth = sensing_run(fault, delay, safety)
    assert words in summary.ended and summary.stop_kind == "sensing"
    assert_landed_open_loop(emulator, summary, rows, truth)


@pytest.mark.parametrize("delay", DELAYS)
def test_an_inverted_encoder_is_found_on_the_rise_within_millimetres(tmp_path, delay):
    emulator, backend = emulated(start=START_REST, encoder_sign=(-1, 1, 1), dac_delay=delay)
    top = []
    original = emulator.advance

    def advance(dt=None):
        original(dt)
        top.append(emulator.plant.q[0])

    emulator.advance = advance
    summary = run(policy_for("paden_panja"), backend, REF, safety=SafetyConfig(max_volts=1.0),
                  log_path=tmp_path / "r.csv", start=START_REST)
    assert summary.stop_kind == "sensing" and summary.run_cycles == 0
    # homed on the lower stops, the encoder reads below them as soon as its slider rises:
    # found within a millimetre and a half of real travel (the old loop let it run 101 mm;
    # the servo's tracking error alone found it 13 mm up without the computation delay, 35
    # mm with it)
    assert "encoder 0 reads" in summary.ended and "inverted" in summary.ended
    assert max(top) - P.slider_min < 0.003
    assert last_dac_codes(emulator.journal) == {0: 0x800, 1: 0x800, 2: 0x800, 3: 0x800}
    assert emulator.plant.q.max() < P.slider_min + 1e-4


def test_a_pcl833_at_another_base_stops_the_start_before_any_motion():
    from hw_bridge.cards import CardError

    plant = Plant(BUILT)
    plant.reset(REF.initial_pose())
    emulator = CardEmulator(plant)
    backend = EmulatedBackend(P, emulator, pcl_base=0x2A0)
    with pytest.raises(CardError, match="no PCL-833 at 0x2A0: all 16 ports read 0xFF"):
        run(policy_for("paden_panja"), backend, REF, start=START_POSE)
    # nothing moved, and the DAC was left at 0 V on +-10 V (not 0x800 on the power-on 0-5 V
    # range, which is +2.5 V)
    assert np.array_equal(emulator.output_volts, np.zeros(4))
    assert [emulator.channel_range(n) for n in range(4)] == [3, 3, 3, 3]
    assert all(e.writes == 1 for e in emulator.unsafe_events)


def test_dry_run_writes_zero_volts_throughout():
    emulator, backend = emulated(dataclasses.replace(REF, duration=0.5), start=START_REST,
                                 amplifiers_enabled=False)
    summary = run(policy_for("paden_panja"), backend, dataclasses.replace(REF, duration=0.5),
                  dry_run=True)
    writes = [e for e in emulator.journal if e.card == "pci1720" and e.offset < 8]
    assert {(e.offset, e.value) for e in writes} <= {(2 * n, 0x00) for n in range(4)} | {
        (2 * n + 1, 0x08) for n in range(4)}
    assert summary.ended == "completed" and summary.cycles == 50


class Counting(Faulty):
    def __init__(self):
        super().__init__("none")

    def predict(self, obs, **kw):
        self.calls += 1
        return self.inner.predict(obs)


@pytest.mark.slow
def test_late_cycles_hold_the_last_command_then_land():
    emulator, backend = emulated()
    late_from, late_to = 60, 63  # the 60th to 63rd waits (ending cycles 59..62) come back late

    class LateBackend(EmulatedBackend):
        cycle = 0

        def wait_until(self, deadline):
            super().wait_until(deadline)
            LateBackend.cycle += 1
            if late_from <= LateBackend.cycle <= late_to or LateBackend.cycle in (30, 31):
                return 0.008
            return 0.0

    late = LateBackend(P, emulator)
    policy = Counting()
    codes = []
    original = late.write

    def write(volts):
        c = original(volts)
        codes.append(c.copy())
        return c

    late.write = write
    summary = run(policy, late, REF, safety=LOOSE, max_late_cycles=3, start=START_POSE)
    assert summary.ended == "4 late cycles in a row" and summary.late_cycles == 6
    # the cycles after a late wake hold the last command: identical codes, no policy call
    for k in (30, 31, 60, 61, 62):
        assert np.array_equal(codes[k], codes[k - 1]), k
    assert not np.array_equal(codes[29], codes[28])
    assert summary.run_cycles == 63 and policy.calls == summary.run_cycles - 5
    assert np.array_equal(emulator.dac_codes, [0x800] * 4)
