"""A watchdog outside the loop: a supervisor process that lands the platform when the loop
stops beating (it hangs, crashes or is killed with SIGKILL), and that the loop watches in turn.

:class:`Supervisor` is the loop's side (:class:`hw_bridge.loop.Watchdog`): it starts the
supervisor process, writes the loop's heartbeat (:mod:`hw_bridge.heartbeat`) every cycle and
holds one end of a socket pair whose other end the supervisor watches. The supervisor takes
over (:class:`Liveness` judges)

* at once when that socket reaches end of file: the loop's process is gone (a crash, SIGKILL);
* when the loop itself gives the cards up ("abandoned": an error it could not land from);
* when the loop's process is stopped (SIGSTOP, SIGTSTP: the kernel's process state ``T``)
  for ``STOPPED_GRACE`` seconds;
* paced (wall-clock deadlines): when the heartbeat has not changed for ``timeout`` seconds of
  the wall clock (a hang). In simulated time nothing moves while the loop does not advance the
  plant, so a loop that is merely slow (a loaded host) is never taken for a hung one there: only
  a ``timeout`` given explicitly sets a wall-clock deadline in simulated time.

On a hang it first kills the loop (SIGKILL), so that only one process ever writes the DAC.

Taking over has no blind period: the supervisor opens the cards when it starts, so it is ready
when the loop dies; it takes its first sample at the first period boundary of the loop's own
schedule after it saw the loop die (paced: it sleeps until then; in simulated time, where the
plant only moves when a process advances it, it advances the plant to that boundary under the
DAC's last output, as the real robot would have gone on). It predicts the sliders' state there
from the last beat through the commands the DAC held (:class:`~hw_bridge.observer.SliderObserver`:
the command before the loop's last write until that write, then the last one), corrects the
prediction with the positions it reads, and brakes from that state: the same
:class:`~hw_bridge.stopping.ControlledStop` as the loop, whose first command reaches the DAC a
computation after the sample as the loop's would have (a sensing stop from the predicted state if
the encoders disagree with the prediction by more than an encoder jump, or fail it later). It
logs every cycle to ``<log>.supervisor.csv``, then writes 0x800 on all four channels and a report
(``<log>.supervisor.json``: why, the takeover's timing and the landing's speeds). It ignores the
terminal's signals (a session of its own) and exits once the loop reports "done" or its own
landing is over.

The loop watches the supervisor through the same socket pair (:meth:`Supervisor.lost`): when it
reaches end of file the supervisor is gone, and the loop lands the platform itself and says why.
That a software watchdog exists does not make a hardware one optional: docs/hardware.md has the
relay on the amplifiers' enable chain it needs.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw_bridge.access import CardAccess
from hw_bridge.backends import CardBackend, EmulatedBackend
from hw_bridge.card_server import RemoteCards, write_atomically
from hw_bridge.cycle_log import CycleLog
from hw_bridge.heartbeat import Beat, Heartbeat, heartbeat_path
from hw_bridge.motion import MotionConfig, ServoMotion, model_for
from hw_bridge.observer import SliderObserver
from hw_bridge.processes import helper_context
from hw_bridge.realtime import Clock, MonotonicClock, realtime_setup
from hw_bridge.safety import SafetyConfig, SafetyLayer
from hw_bridge.stopping import CONTROLLED, ControlledStop, SensingStop, largest_speed
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.dynamics import DynamicModel
from prs3_env.robot.params import RobotParams

#: paced runs: wall-clock seconds without a beat before the supervisor takes over
PACED_TIMEOUT = 0.05
#: wall-clock seconds the loop's process must be seen stopped (SIGSTOP) before a takeover
STOPPED_GRACE = 0.2
#: how often the supervisor looks at the loop [s]
POLL = 0.002


@dataclass(frozen=True)
class SupervisorSettings:
    """What the supervisor process needs besides the cards: the robot file (TOML text), the
    landing's settings, the run's clamp, where to log, how long a silent heartbeat may last
    [s] of the wall clock (None: no such deadline, simulated time), the CPU to run on (None:
    any) and the loop's process ID (0: none known)."""

    robot_toml: str
    motion: MotionConfig
    safety: SafetyConfig
    log_path: str | None
    timeout: float | None
    cpu: int | None = None
    loop_pid: int = 0


def process_state(pid: int) -> str:
    """The kernel's one-letter state of process ``pid`` (``R`` running, ``S`` sleeping, ``T``
    stopped, ``t`` traced, ``Z`` zombie, ...) from ``/proc/<pid>/stat``; "" where that cannot
    be read (no such process, no ``/proc``)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    end = text.rfind(")")   # the command name may hold spaces and parentheses
    return text[end + 2] if 0 <= end < len(text) - 2 else ""


@dataclass
class Liveness:
    """The supervisor's judgement of the loop, poll by poll (:meth:`judge`).

    ``timeout`` [s]: wall-clock seconds a heartbeat may stay unchanged once beats have begun
    (None: no such deadline; simulated time, where the host's speed is not the robot's);
    ``loop_pid``: the loop's process, whose kernel state ``state_of`` reads (a stopped loop,
    SIGSTOP, is a hang whatever the clock: after ``stopped_grace`` seconds). ``hung``: the
    last verdict found a living loop that does not beat (to be killed before a takeover)."""

    timeout: float | None
    loop_pid: int
    stopped_grace: float = STOPPED_GRACE
    state_of: Callable[[int], str] = field(default=process_state)
    last_seq: int = -1
    last_change: float | None = None
    stopped_since: float | None = None
    hung: bool = False

    def judge(self, beat: Beat | None, dead: bool, now: float) -> str:
        """Why the supervisor must take over now ("" while the loop is alive): ``beat`` the
        newest heartbeat (None before the first), ``dead`` the loop's end of the socket pair
        closed, ``now`` [s] the wall clock."""
        if dead:
            return "the loop's process ended without landing the platform"
        if beat is not None and beat.mode == "abandoned":
            return "the loop gave the cards up"
        if self.last_change is None or (beat is not None and beat.seq != self.last_seq):
            self.last_change = now
            if beat is not None:
                self.last_seq = beat.seq
        silent = now - self.last_change
        if self.timeout is not None and beat is not None and silent > self.timeout:
            self.hung = True
            return f"no heartbeat for {silent:.3f} s: the loop hangs or stalls"
        state = self.state_of(self.loop_pid) if self.loop_pid > 0 else ""
        if state in ("T", "t"):
            if self.stopped_since is None:
                self.stopped_since = now
            if now - self.stopped_since >= self.stopped_grace:
                self.hung = True
                return (f"the loop's process is stopped (state {state}) for "
                        f"{now - self.stopped_since:.2f} s: the loop hangs")
        else:
            self.stopped_since = None
        return ""


def _ignore_terminal() -> None:
    try:
        os.setsid()
    except OSError:
        pass
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def first_sample(params: RobotParams, backend: CardBackend, paced: bool, beat: Beat,
                 hang: bool, clock: Clock) -> int:
    """Wait for the first period boundary of the loop's schedule after now and return how many
    periods it lies after the last beat's sample (at least 1).

    Paced, the boundary is on the wall clock (the beat's sample was ``beat.delay`` before its
    write). In simulated time the boundary after the beat is the next: a dead loop is seen at
    once, and a hung one after ``PACED_TIMEOUT`` as a paced supervisor would see it. On the
    emulator nothing moves while no process advances the plant, so it is advanced to that
    boundary under the DAC's output, as the real robot would have gone on. ``clock``: the
    clock of the beats' ``wall`` times (``time.monotonic``)."""
    dt = params.control_period
    if paced:
        sample_wall = beat.wall - beat.delay
        n = max(math.ceil((clock.now() - sample_wall) / dt - 1e-6), 1)
        clock.sleep_until(sample_wall + n * dt)
    else:
        n = 1 + (max(math.ceil(PACED_TIMEOUT / dt - 1e-9), 1) if hang else 0)
    if isinstance(backend, EmulatedBackend):
        # the emulator's own clock: a paced backend's now() would fix its origin here
        emulator = backend.emulator
        behind = round((beat.t + n * dt - emulator.clock()) / dt)
        if behind > 0:
            emulator.advance(behind * dt)
        # the loop advances its plant only after its beat: never more than a period ahead
        n = max(round((emulator.clock() - beat.t) / dt), 1)
    return n


def predicted(model: DynamicModel, motion: MotionConfig, beat: Beat, q: NDArray,
               n: int) -> tuple[NDArray, NDArray, NDArray]:
    """The sliders' velocity [m/s] at the supervisor's first sample, ``n`` periods after the
    last beat's, predicted from the beat's state through the commands the DAC held (the one
    before the loop's last write until that write, ``beat.delay`` into the period, then the
    last one) and corrected by the positions ``q`` [m] read there, as the loop's observer
    would have; also the predicted positions [m] and velocities [m/s] before the correction."""
    params = model.params
    observer = SliderObserver(model, motion.observer_alpha, motion.observer_beta)
    observer.reset(beat.q, beat.qd)
    try:
        pose: NDArray | None = kinematics.forward(params, beat.q)
    except kinematics.KinematicsError:
        pose = None
    gravity = model.gravity(beat.q, pose)
    if n == 1:
        q_pred, qd_pred = observer.predict(beat.volts, gravity, beat.volts_before, beat.delay)
        observer.update(q, beat.volts, gravity, beat.volts_before, beat.delay)
    else:
        # over all but the last period by the model alone, then the observer's own step
        ahead = observer.predictor
        q1, v1 = ahead.period_ahead(beat.q, beat.qd, beat.volts, gravity, beat.volts_before,
                                    beat.delay)
        for _ in range(n - 2):
            q1, v1 = ahead.over(q1, v1, beat.volts, gravity, params.control_period)
        observer.q, observer.qd = q1, v1
        q_pred, qd_pred = observer.predict(beat.volts, gravity)
        observer.update(q, beat.volts, gravity)
    return observer.qd.copy(), q_pred, qd_pred


def take_over(params: RobotParams, settings: SupervisorSettings, backend: CardBackend,
              paced: bool, beat: Beat, hang: bool = False,
              clock: Clock | None = None) -> dict[str, Any]:
    """Take the cards over from the last ``beat`` and land the platform (``paced``: the
    loop's deadlines were on the wall clock ``clock``, default the monotonic one; ``hang``:
    the loop was found hung, not dead); returns the report's figures."""
    model = model_for(params)
    backend.resume(beat.raw, beat.counts, beat.q_offset)
    dt = params.control_period
    clock = clock if clock is not None else MonotonicClock()
    seen = clock.now()
    n = first_sample(params, backend, paced, beat, hang, clock)
    counts, q = backend.read()
    qd, q_pred, qd_pred = predicted(model, settings.motion, beat, q, n)
    guard = SafetyLayer(params, settings.safety, model)
    guard.start(q, beat.volts)
    guard.qd_good = qd.copy()
    miss = np.abs(q - q_pred)
    stop: ServoMotion
    switched = ""
    if np.any(miss > guard.config.max_jump):
        # the encoders disagree with where the commands took the sliders: open loop from there
        i = int(np.argmax(miss))
        switched = (f"encoder {i} reads {miss[i] * 1e3:.2f} mm from the position predicted at "
                    f"the takeover (limit {guard.config.max_jump * 1e3:.1f} mm)")
        stop = SensingStop(model, settings.motion, q_pred, qd_pred, beat.volts, switched, (i,))
    else:
        stop = ControlledStop(model, settings.motion, q, qd, beat.volts,
                              "the loop stopped beating")
    takeover = {"beat_cycle": beat.cycle, "beat_mode": beat.mode,
                "periods_after_beat": n, "seen_after_beat_s": seen - beat.wall,
                "speed_at_takeover_m_s": float(np.max(np.abs(qd)))}
    log = CycleLog(None if settings.log_path is None else
                   Path(settings.log_path).with_suffix(".supervisor.csv"))
    forward = kinematics.ForwardSolver(params)
    forward_guess: NDArray | None
    try:
        forward_guess = kinematics.forward(params, q)
        forward.reset(forward_guess)
    except kinematics.KinematicsError:
        forward_guess = None
    applied = sensors.dac_output(params, beat.volts)
    rows: list[tuple[float, NDArray]] = []
    t0 = backend.now()
    cycle = 0
    while True:
        if cycle > 0:
            try:
                counts, q = backend.read()
            except Exception as exc:  # noqa: BLE001 - whatever it is, go open loop
                if stop.kind == CONTROLLED:
                    switched = f"encoder read failed: {exc}"
                    q_good = guard.q_good if guard.q_good is not None else q
                    stop = SensingStop(model, settings.motion, q_good, np.zeros(3), applied,
                                       switched)
        delay = backend.dac_delay()  # sample to DAC write, as for the loop
        pose: NDArray | None
        try:
            pose = forward.solve(q)
        except kinematics.KinematicsError:
            pose = forward_guess
        if stop.kind == CONTROLLED:
            fault = guard.sensors(q, getattr(stop, "qd_hat", np.zeros(3)), pose, delay)
            if fault is not None or stop.failed:
                switched = fault.reason if fault is not None else stop.failed
                q_good = guard.q_good if guard.q_good is not None else q
                stop = SensingStop(model, settings.motion, q_good, guard.qd_good, applied,
                                   switched)
        volts = stop.step(q, delay)
        guard.last = volts
        codes = backend.write(volts)
        applied = sensors.dac_output(params, volts)
        t = cycle * dt
        log.add([cycle, t, *counts.tolist(), *np.asarray(codes).tolist(), *q.tolist(),
                 *stop.qd_hat.tolist(), *np.asarray(getattr(stop, "q_ref", np.full(3, np.nan))
                                                  ).tolist(), *volts.tolist(),
                 *applied.tolist(), 0.0, 0.0, 0.0, "stop", f"stop:{stop.phase}"],
                counts, np.asarray(codes))
        rows.append((t, q.copy()))
        if stop.done:
            break
        cycle += 1
        backend.wait_until(t0 + cycle * dt)
    backend.zero()
    log.close()
    return {"stop_kind": stop.kind, "switched": switched, "takeover": takeover,
            "landed": bool(getattr(stop, "rest_detected", False)), "cycles": cycle + 1,
            # as the loop's summary: the brake is the stop's first two periods (its first
            # command reaches the DAC a computation after the first sample)
            "brake_speed_m_s": largest_speed([r[0] for r in rows[:3]], [r[1] for r in rows[:3]]),
            "stop_max_speed_m_s": largest_speed([r[0] for r in rows[2:]],
                                                [r[1] for r in rows[2:]])}


def _write_report(report: str, outcome: dict[str, Any]) -> None:
    """The report, or one line on stderr when the disk refuses it (the landing is done)."""
    try:
        write_atomically(report, json.dumps(outcome, indent=1) + "\n")
    except OSError as exc:
        try:
            print(f"prs3 supervisor: its report {report} could not be written "
                  f"({exc.strerror or exc}): {json.dumps(outcome)}", file=sys.stderr,
                  flush=True)
        except OSError:
            pass


def _supervise(alive: Connection, heartbeat_file: str, access: CardAccess,
               settings: SupervisorSettings, report: str) -> None:
    """The supervisor process."""
    _ignore_terminal()
    if settings.cpu is not None:
        realtime_setup(priority=85, cpu=settings.cpu)
    params = RobotParams.from_toml_string(settings.robot_toml, origin="supervisor",
                                         check_ranges=False)
    model_for(params).gravity(np.full(3, params.home_slider_position))  # compile before need
    heartbeat = Heartbeat(heartbeat_file)
    # the cards opened before the loop needs them (nothing is written until a takeover); a
    # comedi device is opened only then (its driver may lock the subdevice)
    backend = None if access.comedi_device is not None else access.open(params)
    alive.send("watching")
    clock = MonotonicClock()
    liveness = Liveness(settings.timeout, settings.loop_pid)
    why = ""
    beat: Beat | None = None
    while not why:
        dead = False
        if alive.poll(POLL):
            try:
                alive.recv()
            except (EOFError, OSError):
                dead = True
        beat = heartbeat.read()
        if beat is not None and beat.mode == "done":
            return
        why = liveness.judge(beat, dead, clock.now())
    hang = liveness.hung
    if hang:
        try:
            # one writer of the DAC only
            os.kill(beat.pid if beat is not None else settings.loop_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    beat = heartbeat.read()
    outcome: dict[str, Any]
    try:
        if backend is None:
            backend = access.open(params)
        if beat is None or beat.mode == "starting":
            # the loop died before it homed the encoders: the DAC can only be zeroed
            backend.dac.safe_start()
            backend.zero()
            outcome = {"stop_kind": "", "landed": False}
        else:
            outcome = take_over(params, settings, backend, access.paced, beat, hang)
    except Exception as exc:  # noqa: BLE001 - say why; 0 V is all that is left
        outcome = {"stop_kind": "", "landed": False,
                   "error": f"{type(exc).__name__}: {exc}"}
        try:
            access.open(params).zero()
        except Exception:  # noqa: BLE001
            pass
    outcome["why"] = why
    _write_report(report, outcome)
    if access.server is not None:
        RemoteCards(access.server).shutdown()


class Supervisor:
    """The loop's side of the watchdog: start it, beat every cycle, watch it, finish or abandon.

    ``report``: the JSON file the supervisor writes if it takes over (default: beside the log,
    ``<log>.supervisor.json``, else a temporary file). ``timeout`` [s]: wall-clock seconds
    without a beat before the supervisor takes the loop for hung (default ``PACED_TIMEOUT``
    when paced; in simulated time none, unless given: there only a dead, stopped or abandoning
    loop is taken over, see :class:`Liveness`).
    """

    def __init__(self, params: RobotParams, access: CardAccess, motion: MotionConfig,
                 safety: SafetyConfig, log_path: str | os.PathLike[str] | None = None,
                 timeout: float | None = None, cpu: int | None = None,
                 report: str | os.PathLike[str] | None = None) -> None:
        if timeout is not None and not (math.isfinite(timeout) and timeout > 0.0):
            raise ValueError(f"the watchdog's timeout must be a positive number of seconds, "
                             f"got {timeout!r}")
        self.heartbeat_file = heartbeat_path()
        self.heartbeat = Heartbeat(self.heartbeat_file)
        if report is None:
            report = (Path(log_path).with_suffix(".supervisor.json") if log_path is not None
                      else self.heartbeat_file.with_suffix(".json"))
        self.report = Path(report)
        if timeout is None and access.paced:
            timeout = PACED_TIMEOUT
        settings = SupervisorSettings(params.to_toml_string(), motion, safety,
                                      None if log_path is None else str(log_path), timeout, cpu,
                                      os.getpid())
        ctx = helper_context()
        # a socket pair: the supervisor's end reads end of file once this process is gone,
        # however it ends, and this end once the supervisor is; the supervisor says on it that
        # it watches
        watch, self._alive = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_supervise, name="prs3-supervisor",
                                   args=(watch, str(self.heartbeat_file), access, settings,
                                         str(self.report)))
        self.process.start()
        watch.close()
        try:
            started = self._alive.poll(300.0) and self._alive.recv() == "watching"
        except (EOFError, OSError):   # it died first (e.g. the cards could not be opened)
            started = False
        if not started:
            self.process.kill()
            self.process.join(10.0)
            raise RuntimeError(f"the supervisor process did not start (exit code "
                               f"{self.process.exitcode}); it cannot watch the loop")
        self._lost = ""

    def beat(self, mode: str, cycle: int, raw: NDArray, counts: NDArray, q_offset: NDArray,
             q: NDArray, qd: NDArray, volts: NDArray, volts_before: NDArray | None = None,
             t: float = 0.0, delay: float = 0.0) -> None:
        self.heartbeat.beat(mode, cycle, raw, counts, q_offset, q, qd, volts, volts_before,
                            t, delay)

    def lost(self) -> str:
        """Why the supervisor no longer watches ("" while it does): its end of the socket pair
        closed (it died: a SIGKILL, a crash)."""
        if self._lost:
            return self._lost
        try:
            if not self._alive.poll(0.0):
                return ""
            self._alive.recv()
            return ""   # nothing else is ever sent: ignore it
        except (EOFError, OSError):
            pass
        self.process.join(0.1)
        code = self.process.exitcode
        if code is None:
            how = "is gone"
        elif code < 0:
            try:
                how = f"was killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"was killed by signal {-code}"
        else:
            how = f"exited with status {code}"
        self._lost = f"the supervisor (pid {self.process.pid}) {how}"
        return self._lost

    def abandon(self) -> None:
        """The loop cannot land the platform itself: the supervisor takes over now."""
        self.heartbeat.set_mode("abandoned")
        self.process.join(600.0)

    def finish(self) -> None:
        """The platform rests and 0 V is written: the supervisor ends."""
        self.heartbeat.set_mode("done")
        self.process.join(10.0)
        if self.process.is_alive():
            self.process.kill()

    def close(self) -> None:
        self._alive.close()
        self.heartbeat.close()
        try:
            os.unlink(self.heartbeat_file)
        except OSError:
            pass
