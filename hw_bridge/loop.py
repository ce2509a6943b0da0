"""The 10 ms control loop: encoders -> observation -> policy -> safety -> DAC, from the lower
stops and back onto them.

One process, one loop (TriFinger's robot_interfaces in spirit: driver, real-time backend,
safety and logging as separate pieces, the simulated driver behind the same interface as the
real one):

* a :class:`Backend` gives encoder counts and positions, takes volts, keeps time and waits for
  the next deadline (:mod:`hw_bridge.backends`: the real card drivers on the register-level
  emulator, or on the real cards);
* a run has three parts, all in one schedule of 10 ms cycles: ``rise`` (the platform rests on
  its lower stops, where the encoders are homed, and is lifted to the reference's first pose:
  :mod:`hw_bridge.rise`), ``run`` (the policy) and ``stop`` (every way out lands the
  platform: :mod:`hw_bridge.stopping`; a controlled stop for a completed run, SIGINT,
  SIGTERM, SIGHUP, SIGQUIT, a policy that raises, returns NaN, overruns or hangs, a soft
  limit, late cycles; a sensing stop for encoder faults). 0x800 goes to all four DAC channels
  only once the platform rests;
* the policy is asked through a runner (:mod:`hw_bridge.policy_worker`): in a worker process
  with a deadline the loop enforces, so a hung policy cannot block it; its observation comes
  from :class:`prs3_env.observation.ObservationBuilder` with the layout the policy carries;
* every policy command passes through :class:`hw_bridge.safety.SafetyLayer`;
* every cycle, stop included, goes to :class:`hw_bridge.cycle_log.CycleLog`;
* a watchdog (:mod:`hw_bridge.supervisor`) gets a heartbeat every cycle and lands the platform
  itself if the loop stops beating (a hang, a crash, SIGKILL); a loop whose watchdog is gone
  lands the platform itself.

Time comes from the backend's clock (:mod:`hw_bridge.realtime`), so a test can inject a
:class:`~hw_bridge.realtime.ManualClock`; the motions count periods, not seconds of the host.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hw_bridge.backends import EmulatedBackend
from hw_bridge.cards import CardError
from hw_bridge.cycle_log import CycleLog
from hw_bridge.motion import (
    MotionConfig,
    ServoMotion,
    brake_deceleration,
    model_for,
    rest_pose,
    rest_positions,
)
from hw_bridge.observer import SliderObserver
from hw_bridge.policy_worker import InlineRunner, PolicyAnswer, PolicyRunner
from hw_bridge.realtime import Clock
from hw_bridge.rise import Rise
from hw_bridge.safety import SafetyConfig, SafetyLayer, floor_for
from hw_bridge.stopping import CONTROLLED, SENSING, ControlledStop, SensingStop, largest_speed
from prs3_env.observation import ObservationBuilder
from prs3_env.policy import Policy
from prs3_env.references import Reference, periods_in, sample_reference
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

#: where a run starts: resting on the lower stops (the real robot), or at the reference's
#: first pose (a platform held there, e.g. on the emulator)
START_REST, START_POSE = "rest", "pose"
#: the signals that end a run with a controlled stop
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


class Backend(Protocol):
    """What the loop runs on: the cards (or their emulator) and a time base.

    ``paced``: the loop has wall-clock deadlines (the real cards, or the emulator paced by the
    clock); only then is a policy's overrun a fault. ``clock``: the time base of deadlines and
    compute times. ``dac_delay()``: the time [s] from the encoders' sample to the DAC write of
    the last cycle (in simulated time the emulator's setting; paced, what was measured, within
    a configured bound), which the loop's predictions also take for the coming write.
    """

    params: RobotParams
    paced: bool
    clock: Clock

    def start(self, q_home: NDArray) -> None: ...     # safe start, configure, home encoders

    def read(self) -> tuple[NDArray, NDArray]: ...     # (continuous counts, positions [m])

    def write(self, volts: NDArray) -> NDArray: ...    # returns the DAC codes written

    def dac_delay(self) -> float: ...                  # [s] sample to DAC write, last cycle

    def zero(self) -> None: ...                        # 0x800 on all four channels

    def now(self) -> float: ...                        # [s], the deadlines' time base

    def elapsed(self) -> float: ...                    # [s] on the pacing clock, same base

    def wait_until(self, deadline: float) -> float: ...  # returns lateness [s]

    def encoder_state(self) -> tuple[NDArray, NDArray, NDArray]: ...  # raw, counts, origin

    def close(self) -> None: ...


class Watchdog(Protocol):
    """What the loop tells the process that watches it (:mod:`hw_bridge.supervisor`), and
    asks it: ``beat`` after every DAC write (the sample's time ``t`` [s] on the backend's
    clock, the velocity estimate at it, what the DAC holds and held before, the sample-to-write
    ``delay`` [s]); ``lost`` says why the watchdog no longer watches ("" while it does)."""

    def beat(self, mode: str, cycle: int, raw: NDArray, counts: NDArray, q_offset: NDArray,
             q: NDArray, qd: NDArray, volts: NDArray, volts_before: NDArray | None = None,
             t: float = 0.0, delay: float = 0.0) -> None: ...

    def lost(self) -> str: ...

    def abandon(self) -> None: ...     # the loop gives the cards up: take over now

    def finish(self) -> None: ...      # the platform rests, 0 V written: nothing to do


@dataclass
class RunSummary:
    """The end of a run: why it ended, how it was stopped, and the loop's timing statistics.

    cycles: every cycle, rise and stop included; run_cycles: the policy's; ended: "completed"
    or the reason of the stop; stop_kind: "controlled" or "sensing"; landed: the stop saw the
    platform come to rest on its stops; brake_speed_m_s: largest slider speed over the stop's
    first two periods (the brake: its first command reaches the DAC a computation after the
    stop's first sample, and a zero-order hold stops a slider within one period of acting,
    over which it covers half its speed); stop_max_speed_m_s: largest slider speed from the end
    of the brake until the platform rests (both from the logged positions); lateness_ms: of the
    wake-ups; write_lateness_ms: of the DAC writes against their cycle's deadline;
    missed_deadlines: cycles whose DAC write came more than ``late_threshold`` periods after
    its deadline; late_cycles: policy cycles that woke that late (and held the last command);
    skipped_periods: whole periods a stall took, after which the schedule went on from the next
    period boundary.
    """

    cycles: int
    run_cycles: int
    duration_s: float
    ended: str
    stop_kind: str = ""
    landed: bool = False
    brake_speed_m_s: float = 0.0
    stop_max_speed_m_s: float = 0.0
    lateness_ms: dict[str, float] = field(default_factory=dict)
    write_lateness_ms: dict[str, float] = field(default_factory=dict)
    compute_ms: dict[str, float] = field(default_factory=dict)
    missed_deadlines: int = 0
    late_cycles: int = 0
    skipped_periods: int = 0
    rms_error_m: list[float] = field(default_factory=list)
    ignored_signals: list[str] = field(default_factory=list)
    log_path: str | None = None
    log_lost: str = ""


def _stats(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {}
    v = np.array(values_s) * 1e3
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())}


def _one(slider: int | None) -> tuple[int, ...]:
    return () if slider is None else (slider,)


def _runner_of(policy: Policy | PolicyRunner, clock: Clock) -> PolicyRunner:
    if isinstance(policy, Policy):
        return InlineRunner(policy, clock)
    return policy


def _mm(q: NDArray) -> str:
    """Slider positions [m] as millimetres for a message."""
    return ", ".join(f"{1e3 * x:.1f}" for x in q)


class _Run:
    """The state of one run (see :func:`run`)."""

    def __init__(self, policy: Policy | PolicyRunner, backend: Backend, reference: Reference,
                 duration: float | None, safety: SafetyConfig | None,
                 motion: MotionConfig | None, model: DynamicModel | None,
                 log_path: str | Path | None, dry_run: bool, start: str, max_late_cycles: int,
                 late_threshold: float, watchdog: Watchdog | None,
                 timing_stops: bool = True, log: CycleLog | None = None,
                 on_phase: Callable[[str], None] | None = None) -> None:
        if start not in (START_REST, START_POSE):
            raise ValueError(f"start must be {START_REST!r} or {START_POSE!r}, got {start!r}")
        self.backend = backend
        self.params = params = backend.params
        self.dt = dt = params.control_period
        self.duration = reference.duration if duration is None else min(duration,
                                                                        reference.duration)
        self.n = periods_in(self.duration, dt)
        self.samples = sample_reference(params, reference, np.arange(self.n + 1) * dt)
        self.model = model_for(params, model)
        motion = motion or MotionConfig()
        limit = (safety or SafetyConfig()).max_volts
        # the operator's clamp holds for the bridge's own rise and landing too (not the brake)
        self.motion_config = dataclasses.replace(
            motion, motion_volts=min(motion.motion_volts, limit))
        self.runner = _runner_of(policy, backend.clock)
        self.builder = ObservationBuilder(params, self.runner.obs_layout)
        s = self.samples
        self.builder.set_reference(s.q, s.qd, s.qdd, s.pose)
        self.guard = SafetyLayer(params, safety, self.model,
                                 brake_deceleration(self.model, self.motion_config),
                                 floor_for(params, safety or SafetyConfig(), start == START_REST,
                                           self.motion_config.max_overtravel))
        self.logger = log if log is not None else CycleLog(log_path)
        #: told of each phase as the loop enters it (a call that must not block:
        #: hw_bridge.phases.PhaseReporter)
        self.on_phase = on_phase
        self._announced = ""
        self.log_path = log_path
        self.tracker = SliderObserver(self.model, self.motion_config.observer_alpha,
                                      self.motion_config.observer_beta)
        self.forward = kinematics.ForwardSolver(params)
        self.dry_run, self.start = dry_run, start
        self.max_late_cycles, self.late_threshold = max_late_cycles, late_threshold
        self.watchdog = watchdog
        self.watchdog_lost = ""          # why the watchdog no longer watches ("": it does)
        self.timing_stops = timing_stops
        self.signals: list[str] = []
        self.ignored: list[str] = []
        self.mode = "run"
        self.mover: ServoMotion | None = None
        self.stop: ServoMotion | None = None
        self.suspect: tuple[int, ...] = ()  # sliders whose encoders a sensing stop suspects
        self.ended = ""
        self.k = 0                       # reference row of the policy's next cycle
        self.cycle = 0
        self.applied = np.zeros(3)       # what the DAC holds [V]
        self.applied_before = np.zeros(3)  # what it held before the last write [V]
        self.delay = 0.0                 # [s] sample to DAC write (see Backend.dac_delay)
        self.late_row = 0
        self.missed = 0
        self.skipped = 0
        self.late = 0
        self.lateness: list[float] = []
        self.write_late: list[float] = []
        self.compute: list[float] = []
        self.errors: list[NDArray] = []
        self.stop_rows: list[tuple[float, NDArray]] = []
        self.gravity = np.zeros(3)
        self.pose = np.array(params.home_pose)

    # --- signals ---------------------------------------------------------------------------
    def _on_signal(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        name = signal.Signals(signum).name
        if self.mode == "stop":
            self.ignored.append(name)  # a stop is under way: it lands the platform anyway
        else:
            self.signals.append(name)

    def install_signals(self) -> dict[int, Any]:
        previous: dict[int, Any] = {}
        for sig in STOP_SIGNALS:
            try:
                previous[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread: signals stay with the caller
                pass
        return previous

    def watch_watchdog(self) -> None:
        """The watchdog watches the loop, the loop the watchdog: once it is gone (a SIGKILL of
        the supervisor) nothing would land the platform if the loop died too, so the loop lands
        it now (a controlled stop from the next cycle on) and says why on stderr."""
        assert self.watchdog is not None
        if self.watchdog_lost:
            return
        lost = self.watchdog.lost()
        if not lost:
            return
        self.watchdog_lost = lost
        landing = self.mode == "stop"
        try:
            print(f"prs3: {lost}: {'the landing goes on' if landing else 'landing the platform'}"
                  " without a watchdog", file=sys.stderr, flush=True)
        except OSError:  # the terminal is gone
            pass
        if landing:
            self.ended = f"{self.ended}; {lost} during the landing"

    # --- the stop --------------------------------------------------------------------------
    def begin_stop(self, kind: str, reason: str, q: NDArray, qd_good: NDArray,
                   suspect: tuple[int, ...] = ()) -> None:
        cfg, model = self.motion_config, self.model
        self.ended = self.ended or reason
        if kind == SENSING:
            q_good = self.guard.q_good if self.guard.q_good is not None else q
            self.stop = SensingStop(model, cfg, q_good, self.guard.qd_good, self.applied,
                                    reason, suspect)
            self.suspect = suspect
        else:
            self.stop = ControlledStop(model, cfg, q, self.tracker.qd, self.applied, reason)
        self.mode = "stop"

    def _switch_to_sensing(self, reason: str, q: NDArray, qd_good: NDArray,
                           suspect: tuple[int, ...] = ()) -> None:
        assert self.stop is not None
        self.ended = f"{self.ended}; then {reason}"
        q_good = self.guard.q_good if self.guard.q_good is not None else q
        self.stop = SensingStop(self.model, self.motion_config, q_good, self.guard.qd_good,
                                self.applied, reason, suspect)
        self.suspect = suspect

    # --- one cycle -------------------------------------------------------------------------
    def read(self, q_last: NDArray) -> tuple[NDArray, NDArray, str]:
        try:
            counts, q = self.backend.read()
            return counts, q, ""
        except CardError as exc:
            return self.backend.encoder_state()[1], q_last, f"encoder read failed: {exc}"

    def estimate(self, q: NDArray) -> tuple[NDArray | None, NDArray]:
        """Forward kinematics (None when it fails) and the observer's update; returns the
        pose and the velocity estimate of before this update (the last good one)."""
        qd_before = self.tracker.qd.copy()
        try:
            pose: NDArray | None = self.forward.solve(q)
        except kinematics.KinematicsError:
            pose = None
        if self.cycle > 0:
            self.tracker.update(q, self.applied, self.gravity, self.applied_before, self.delay)
        if pose is not None:
            self.pose = pose
        self.gravity = self.model.gravity(q, self.pose)
        return pose, qd_before

    def policy_cycle(self, q: NDArray, pose: NDArray | None) -> tuple[NDArray, NDArray, float]:
        """The policy's command through the safety layer: (volts, desired, compute time)."""
        b, guard = self.builder, self.guard
        try:
            obs = b.observe(q, self.k, self.applied,
                            first=self.start == START_POSE and self.cycle == 0)
            pose = b.pose
        except kinematics.KinematicsError:
            pose = None
        if self.late_row:
            # the last cycle came late: hold the last safe command instead of computing a new
            # one from a stale measurement (bounded by max_late_cycles)
            desired = guard.last.copy()
            verdict = guard.check(q, b.qd, pose, desired, self.delay)
            spent = 0.0
        else:
            budget = (self.dt * self.late_threshold if self.backend.paced and self.timing_stops
                      else None)
            answer: PolicyAnswer = self.runner.ask(obs, budget)
            spent = answer.spent
            if answer.action is None:
                desired = np.full(3, np.nan)
                verdict = guard.stop(CONTROLLED, answer.error)
            else:
                desired = np.asarray(answer.action, dtype=float)
                verdict = guard.check(q, b.qd, pose, desired, self.delay)
                # a deadline exists only when the loop is paced by the wall clock; in
                # simulated time the host's stalls are not the robot's
                if (self.backend.paced and self.timing_stops
                        and spent > self.dt * self.late_threshold and verdict.running):
                    verdict = guard.stop(CONTROLLED, f"policy overran: {spent * 1e3:.1f} ms of "
                                                     f"the {self.dt * 1e3:.0f} ms period")
        self.compute.append(spent)
        if not verdict.running:
            return np.zeros(3), desired, spent
        self.errors.append(q - self.samples.q[self.k])
        return verdict.volts, desired, spent

    def command(self, q: NDArray, pose: NDArray | None,
                qd_good: NDArray) -> tuple[NDArray, NDArray, NDArray, float, str]:
        """This cycle's volts, desired volts, reference, compute time and phase label."""
        nan3 = np.full(3, np.nan)
        if self.mode in ("rise", "run"):
            if self.signals:
                self.begin_stop(CONTROLLED, f"signal {self.signals[0]}", q, qd_good)
            elif self.watchdog_lost:
                self.begin_stop(CONTROLLED, f"{self.watchdog_lost}: no watchdog", q, qd_good)
            elif self.late_row > self.max_late_cycles:
                self.begin_stop(CONTROLLED, f"{self.late_row} late cycles in a row", q, qd_good)
            elif self.logger.lost:
                # the record is gone: land rather than run unrecorded (the landing goes on
                # whatever the disk does)
                self.begin_stop(CONTROLLED, f"the log was lost: {self.logger.lost}", q, qd_good)
            elif self.mode == "run" and self.k >= self.n:
                self.begin_stop(CONTROLLED, "completed", q, qd_good)
        if self.mode == "rise":
            assert self.mover is not None
            fault = self.guard.sensors(q, self.tracker.qd, pose, self.delay)
            if fault is not None:
                self.begin_stop(SENSING, fault.reason, q, qd_good, fault.suspect)
            else:
                volts = self.mover.step(q, self.delay)
                self.guard.last = volts
                if self.mover.failed:
                    self.guard.qd_good = np.zeros(3)  # the sensors or the drive are suspect
                    self.begin_stop(SENSING, f"rise failed: {self.mover.failed}", q, qd_good,
                                    _one(self.mover.failed_slider))
                else:
                    if self.mover.done:
                        self.mode = "run"
                        self.guard.start(q, volts, self.applied)
                        self.builder.reset(q, self.pose)
                    return volts, volts, nan3, 0.0, f"rise:{self.mover.phase}"
        if self.mode == "run":
            volts, desired, spent = self.policy_cycle(q, pose)
            if self.guard.verdict is None:
                row = self.samples.q[self.k]
                self.k += 1
                return volts, desired, row, spent, "run:hold" if self.late_row else "run"
            verdict = self.guard.verdict
            self.begin_stop(verdict.stop, verdict.reason, q, qd_good, verdict.suspect)
            return self.stop_command(q, pose, qd_good, desired, spent)
        return self.stop_command(q, pose, qd_good, nan3, 0.0)

    def stop_command(self, q: NDArray, pose: NDArray | None, qd_good: NDArray,
                     desired: NDArray, spent: float) -> tuple[NDArray, NDArray, NDArray, float,
                                                             str]:
        assert self.stop is not None
        if self.stop.kind == CONTROLLED:
            fault = self.guard.sensors(q, self.tracker.qd, pose, self.delay)
            if fault is not None:
                self._switch_to_sensing(fault.reason, q, qd_good, fault.suspect)
        volts = self.stop.step(q, self.delay)
        if self.stop.failed and self.stop.kind == CONTROLLED:
            self.guard.qd_good = np.zeros(3)
            self._switch_to_sensing(f"controlled stop failed: {self.stop.failed}", q, qd_good,
                                    _one(self.stop.failed_slider))
            volts = self.stop.step(q, self.delay)
        self.guard.last = volts
        ref = getattr(self.stop, "q_ref", np.full(3, np.nan))
        return volts, desired if np.isfinite(desired).any() else volts, np.asarray(ref), \
            spent, f"stop:{self.stop.phase}"

    def execute(self) -> None:
        backend, params, dt = self.backend, self.params, self.dt
        home = rest_positions(params) if self.start == START_REST else self.samples.q[0]
        backend.start(home)
        counts, q = backend.read()
        guess = rest_pose(params) if self.start == START_REST else self.samples.pose[0]
        self.forward.reset(guess)
        self.builder.reset(q, guess)
        self.runner.start(self.builder.observe(q, 0, np.zeros(3), first=True))
        self.tracker.reset(q)
        if self.dry_run or self.start == START_POSE:
            self.mode = "run"
            self.guard.start(q)
        else:
            self.mode = "rise"
            self.mover = Rise(self.model, self.motion_config, q, self.samples.q[0])
        self.builder.reset(q, guess)
        self._announce(f"start-up: encoders read, sliders at {_mm(q)} mm; "
                       + ("dry run: 0 V throughout" if self.dry_run else
                          "starting at the reference's first pose" if self.mode == "run" else
                          "rising from the lower stops"))
        t0 = backend.now()
        schedule = t0       # the deadlines' origin; moved on after a stall of whole periods
        wake_late, t = 0.0, 0.0
        while True:
            if self.cycle > 0:
                # when the encoders are read: the backend's time (the emulator's simulated one,
                # in step with its plant; the wall clock on the real cards)
                t = backend.now() - t0
                counts, q, read_fault = self.read(q)
            else:
                read_fault = ""
            # the last write's delay: how long the command before it acted in the period that
            # just ended, and the loop's expectation for this cycle's write
            self.delay = backend.dac_delay()
            pose, qd_good = self.estimate(q)
            if read_fault and not (self.stop is not None and self.stop.kind == SENSING):
                self.guard.missed_read(self.delay)
            if read_fault and self.mode != "stop":
                self.begin_stop(SENSING, read_fault, q, qd_good)
            elif read_fault and self.stop is not None and self.stop.kind == CONTROLLED:
                self._switch_to_sensing(read_fault, q, qd_good)
            volts, desired, ref, spent, phase = self.command(q, pose, qd_good)
            mode = phase.partition(":")[0]  # this cycle's mode, as the log records it
            if mode != self._announced:
                self._announce_mode(mode, t)
            out = np.zeros(3) if self.dry_run else volts
            codes = backend.write(out)
            self.write_late.append(backend.elapsed() - (schedule + self.cycle * dt))
            if self.write_late[-1] > dt * self.late_threshold:
                self.missed += 1
            self.applied_before = self.applied
            self.applied = sensors.dac_output(params, out)
            qd_log = self.builder.qd if self.mode == "run" else self.tracker.qd
            self.logger.add([self.cycle, t, *counts.tolist(), *np.asarray(codes).tolist(),
                             *q.tolist(), *qd_log.tolist(), *ref.tolist(), *desired.tolist(),
                             *self.applied.tolist(), wake_late, self.write_late[-1], spent,
                             mode, phase], counts, np.asarray(codes),
                            backend.dac_delay())
            if self.mode == "stop":
                self.stop_rows.append((t, q.copy()))
            if self.watchdog is not None:
                raw, cts, origin = backend.encoder_state()
                self.watchdog.beat(self.mode, self.cycle, raw, cts, origin, q,
                                   self.tracker.qd, self.applied, self.applied_before, t0 + t,
                                   backend.dac_delay())
                self.watch_watchdog()
            if self.stop is not None and self.stop.done:
                break
            self.cycle += 1
            wake_late = backend.wait_until(schedule + self.cycle * dt)
            self.lateness.append(wake_late)
            if self.mode == "run" and wake_late > dt * self.late_threshold:
                self.late += 1
                self.late_row += 1
            else:
                self.late_row = 0
            if wake_late >= dt:
                # a stall of whole periods: go on from the next period boundary rather than
                # run the missed cycles back to back (the motions count periods)
                skip = int(wake_late // dt)
                schedule += skip * dt
                self.skipped += skip
        backend.zero()  # the platform rests on its stops: 0x800 on all four channels
        self._announce(f"landed: at t = {t:.2f} s, sliders at {_mm(q)} mm; 0x800 on every "
                       "DAC channel")
        if self.watchdog is not None:
            self.watchdog.finish()

    def _announce(self, message: str) -> None:
        if self.on_phase is not None:
            self.on_phase(message)

    def _announce_mode(self, mode: str, t: float) -> None:
        """Tell of the mode (rise, run, stop) of the cycle at ``t`` [s], the first in it."""
        self._announced = mode
        if mode == "rise":
            self._announce("rise: to the reference's first pose")
        elif mode == "run":
            self._announce(f"run: the policy along the reference from t = {t:.2f} s "
                           f"({self.n} cycles)")
        elif mode == "stop" and self.stop is not None:
            self._announce(f"landing: {self.stop.kind} stop at t = {t:.2f} s ({self.ended})")

    def summary(self) -> RunSummary:
        stop = self.stop
        rows = self.stop_rows
        brake = largest_speed([r[0] for r in rows[:3]], [r[1] for r in rows[:3]])
        after = largest_speed([r[0] for r in rows[2:]], [r[1] for r in rows[2:]])
        err = np.array(self.errors) if self.errors else np.zeros((1, 3))
        return RunSummary(
            cycles=self.cycle + 1, run_cycles=len(self.errors),
            duration_s=(self.cycle + 1) * self.dt, ended=self.ended,
            stop_kind="" if stop is None else stop.kind,
            landed=bool(getattr(stop, "rest_detected", False)),
            brake_speed_m_s=brake, stop_max_speed_m_s=after,
            lateness_ms=_stats(self.lateness), write_lateness_ms=_stats(self.write_late),
            compute_ms=_stats(self.compute), missed_deadlines=self.missed,
            late_cycles=self.late, skipped_periods=self.skipped,
            rms_error_m=np.sqrt(np.mean(err**2, axis=0)).tolist(),
            ignored_signals=list(self.ignored),
            log_path=None if self.log_path is None else str(self.log_path),
            log_lost=self.logger.lost)


def run(policy: Policy | PolicyRunner, backend: Backend, reference: Reference, *,
        duration: float | None = None, safety: SafetyConfig | None = None,
        motion: MotionConfig | None = None, model: DynamicModel | None = None,
        log_path: str | Path | None = None, dry_run: bool = False, start: str = START_REST,
        max_late_cycles: int = 3, late_threshold: float = 0.5,
        watchdog: Watchdog | None = None, timing_stops: bool = True,
        log: CycleLog | None = None, on_phase: Callable[[str], None] | None = None
        ) -> RunSummary:
    """Run ``policy`` on ``backend`` along ``reference`` for ``duration`` s (default: all of it).

    ``start``: "rest" (the platform rests on its lower stops, where the encoders are homed; it
    rises to the reference's first pose first) or "pose" (it is at the reference's first pose,
    homed there). ``policy``: a :class:`~prs3_env.policy.Policy` (called in this thread) or a
    runner (:class:`hw_bridge.policy_worker.ProcessRunner`: in a worker, behind a deadline).
    A cycle later than ``late_threshold`` periods repeats the last safe command; after
    ``max_late_cycles`` late cycles in a row the run stops; on a paced backend, a policy that
    computes longer than ``late_threshold`` periods stops the run too. Every stop lands the
    platform (``motion``: its settings; ``model``: the dynamic model of the hold, default
    :func:`hw_bridge.motion.model_for`), then writes 0x800 on all four channels. ``dry_run``:
    everything but the DAC, which receives 0 V throughout (the amplifiers must be disabled:
    0 V lets the platform fall); no rise and no landing, and no deadline on the policy (its
    compute times are reported). ``watchdog``: gets a heartbeat every cycle.
    ``timing_stops=False`` (a timing benchmark on the emulator only): overruns and late cycles
    are counted, held, and the run goes on; the policy is waited for without a deadline.
    ``log``: the cycle log to write (default: a :class:`~hw_bridge.cycle_log.CycleLog` at
    ``log_path``); a log lost to the disk ends the run with a controlled stop. ``on_phase``:
    told of each phase as the loop enters it (start-up, rise, run, landing, landed), one line
    each; a call that must return at once (:class:`hw_bridge.phases.PhaseReporter`).
    """
    if not timing_stops and not isinstance(backend, EmulatedBackend):
        raise ValueError("timing_stops=False is for timing the emulator, never the real cards")
    state = _Run(policy, backend, reference, duration, safety, motion, model, log_path, dry_run,
                 start, 10**9 if not timing_stops else max_late_cycles, late_threshold,
                 watchdog, timing_stops, log, on_phase)
    if dry_run:
        return _dry_run(state)
    previous = state.install_signals()
    try:
        state.execute()
    except BaseException:
        # the loop cannot go on: the watchdog lands the platform; without one, 0 V is all
        # that is left
        if watchdog is not None:
            watchdog.abandon()
        else:
            try:
                backend.zero()
            except Exception:  # noqa: BLE001 - the original error matters more
                pass
        raise
    finally:
        _close_run(state, previous, log_path)
    return state.summary()


def _close_run(state: _Run, previous: dict[int, Any], log_path: str | Path | None) -> None:
    """After the run, each step whatever the others do: the log (which never raises), the
    signal handlers, the policy runner and the backend."""
    state.logger.close()
    if log_path is not None:
        home = rest_positions(state.params) if state.start == START_REST else state.samples.q[0]
        state.logger.save_run_log(state.params, home, Path(log_path).with_suffix(".npz"))
    for sig, handler in previous.items():
        signal.signal(sig, handler)
    errors: list[BaseException] = []
    for close in (state.runner.close, state.backend.close):
        try:
            close()
        except Exception as exc:  # noqa: BLE001 - close the others, then say it
            errors.append(exc)
    if errors and sys.exc_info()[1] is None:  # an error in flight matters more
        raise errors[0]


def _dry_run(state: _Run) -> RunSummary:
    """The policy on the encoders of a platform resting with its amplifiers disabled, 0 V to
    the DAC every cycle."""
    backend, dt = state.backend, state.dt
    previous = state.install_signals()
    try:
        backend.start(rest_positions(state.params))
        counts, q = backend.read()
        state.builder.reset(q, rest_pose(state.params))
        state.runner.start(state.builder.observe(q, 0, np.zeros(3), first=True))
        state.guard.start(q)
        t0 = backend.now()
        for k in range(state.n):
            if state.signals:
                state.ended = f"signal {state.signals[0]}"
                break
            if state.logger.lost:
                state.ended = f"the log was lost: {state.logger.lost}"
                break
            if k > 0:
                counts, q = backend.read()
            state.k = k
            obs = state.builder.observe(q, k, np.zeros(3), first=k == 0)
            # no deadline: with the amplifiers disabled a slow policy endangers nothing, and the
            # dry run reports its compute times instead
            answer = state.runner.ask(obs, None)
            state.compute.append(answer.spent)
            desired = np.full(3, np.nan) if answer.action is None else np.asarray(answer.action,
                                                                                  dtype=float)
            codes = backend.write(np.zeros(3))
            state.write_late.append(backend.elapsed() - (t0 + k * dt))
            state.logger.add([k, k * dt, *counts.tolist(), *codes.tolist(), *q.tolist(),
                              *state.builder.qd.tolist(), *state.samples.q[k].tolist(),
                              *desired.tolist(), 0.0, 0.0, 0.0, 0.0, state.write_late[-1],
                              answer.spent, "dry_run", "dry_run"], counts, codes)
            if answer.action is None:
                state.ended = answer.error
                break
            state.cycle = k
            state.lateness.append(backend.wait_until(t0 + (k + 1) * dt))
        state.ended = state.ended or "completed"
    finally:
        try:
            backend.zero()
        finally:
            _close_run(state, previous, None)
    return state.summary()
