"""A watchdog outside the loop: a supervisor process that lands the platform when the loop
stops beating (it hangs, crashes or is killed with SIGKILL).

:class:`Supervisor` is the loop's side (:class:`hw_bridge.loop.Watchdog`): it starts the
supervisor process, writes the loop's heartbeat (:mod:`hw_bridge.heartbeat`) every cycle and
holds one end of a pipe whose other end the supervisor watches. The supervisor takes over

* at once when that pipe reaches end of file: the loop's process is gone (a crash, SIGKILL);
* when the heartbeat has not changed for ``timeout`` seconds of wall-clock time (a hang):
  it first kills the loop (SIGKILL), so that only one process ever writes the DAC;
* when the loop itself gives the cards up ("abandoned": an error it could not land from).

Taking over: it opens the cards itself (:class:`CardAccess`), reads the homed counters on
from the last beat, and runs the same :class:`~hw_bridge.stopping.ControlledStop` as the loop
(a sensing stop if the encoders fail it), logging every cycle to ``<log>.supervisor.csv``,
then writes 0x800 on all four channels. It ignores the terminal's signals (a session of its
own) and exits once the loop reports "done" or its own landing is over.

In simulated time (the emulator not paced by the clock) nothing moves while nobody advances
the plant, so before its first read the supervisor advances it by the periods its paced
detection would have taken (the DAC holding the loop's last output meanwhile), as the real
robot would have moved. That a software watchdog exists does not make a hardware one
optional: docs/hardware.md has the relay on the amplifiers' enable chain it needs.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import signal
import sys
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw_bridge.access import CardAccess
from hw_bridge.backends import EmulatedBackend
from hw_bridge.card_server import RemoteCards, write_atomically
from hw_bridge.cycle_log import CycleLog
from hw_bridge.heartbeat import Beat, Heartbeat, heartbeat_path
from hw_bridge.motion import MotionConfig, ServoMotion, model_for
from hw_bridge.realtime import MonotonicClock, realtime_setup
from hw_bridge.safety import SafetyConfig, SafetyLayer
from hw_bridge.stopping import CONTROLLED, ControlledStop, SensingStop, largest_speed
from prs3_env.robot import kinematics, sensors
from prs3_env.robot.params import RobotParams

#: paced runs: wall-clock seconds without a beat before the supervisor takes over
PACED_TIMEOUT = 0.05
#: simulated time: only a hang is timed (a dead loop is seen at once); generous
SIMULATED_TIMEOUT = 5.0


@dataclass(frozen=True)
class SupervisorSettings:
    """What the supervisor process needs besides the cards: the robot file (TOML text), the
    landing's settings, the run's clamp, where to log, how long a silent heartbeat may last
    [s], and the CPU to run on (None: any)."""

    robot_toml: str
    motion: MotionConfig
    safety: SafetyConfig
    log_path: str | None
    timeout: float
    cpu: int | None = None


def _ignore_terminal() -> None:
    try:
        os.setsid()
    except OSError:
        pass
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def _land(params: RobotParams, settings: SupervisorSettings, access: CardAccess,
          beat: Beat) -> dict[str, Any]:
    """Take the cards over from the last beat and land the platform; returns a summary."""
    model = model_for(params)
    backend = access.open(params)
    backend.resume(beat.raw, beat.counts, beat.q_offset)
    dt = params.control_period
    if isinstance(backend, EmulatedBackend) and not access.paced:
        # simulated time: the real robot would have gone on under the last output while a
        # paced supervisor noticed
        missed = max(int(math.ceil(PACED_TIMEOUT / dt)), 1)
        backend.emulator.advance(missed * dt)
    guard = SafetyLayer(params, settings.safety, model)
    guard.start(beat.q, beat.volts)
    counts, q = backend.read()
    stop: ServoMotion = ControlledStop(model, settings.motion, q, beat.qd, beat.volts,
                                       "the loop stopped beating")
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
    switched = ""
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
    return {"stop_kind": stop.kind, "switched": switched,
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
    params = RobotParams.from_toml_string(settings.robot_toml, origin="supervisor")
    model_for(params).gravity(np.full(3, params.home_slider_position))  # compile before need
    heartbeat = Heartbeat(heartbeat_file)
    alive.send("watching")
    clock = MonotonicClock()
    last_seq, last_change = -1, clock.now()
    why = ""
    while not why:
        dead = False
        if alive.poll(0.002):
            try:
                alive.recv()
            except (EOFError, OSError):
                dead = True
        beat = heartbeat.read()
        now = clock.now()
        if beat is not None and beat.mode == "done":
            return
        if beat is not None and beat.seq != last_seq:
            last_seq, last_change = beat.seq, now
        if dead:
            why = "the loop's process ended without landing the platform"
        elif beat is not None and beat.mode == "abandoned":
            why = "the loop gave the cards up"
        elif beat is not None and now - last_change > settings.timeout:
            why = f"no heartbeat for {now - last_change:.3f} s: the loop hangs or stalls"
            try:
                os.kill(beat.pid, signal.SIGKILL)  # one writer of the DAC only
            except ProcessLookupError:
                pass
    beat = heartbeat.read()
    outcome: dict[str, Any]
    try:
        if beat is None or beat.mode == "starting":
            # the loop died before it homed the encoders: the DAC can only be zeroed
            backend = access.open(params)
            backend.dac.safe_start()
            backend.zero()
            outcome = {"stop_kind": "", "landed": False}
        else:
            outcome = _land(params, settings, access, beat)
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
    """The loop's side of the watchdog: start it, beat every cycle, finish or abandon.

    ``report``: the JSON file the supervisor writes if it takes over (default: beside the log,
    ``<log>.supervisor.json``, else a temporary file).
    """

    def __init__(self, params: RobotParams, access: CardAccess, motion: MotionConfig,
                 safety: SafetyConfig, log_path: str | os.PathLike[str] | None = None,
                 timeout: float | None = None, cpu: int | None = None,
                 report: str | os.PathLike[str] | None = None) -> None:
        self.heartbeat_file = heartbeat_path()
        self.heartbeat = Heartbeat(self.heartbeat_file)
        if report is None:
            report = (Path(log_path).with_suffix(".supervisor.json") if log_path is not None
                      else self.heartbeat_file.with_suffix(".json"))
        self.report = Path(report)
        timeout = timeout if timeout is not None else (PACED_TIMEOUT if access.paced
                                                       else SIMULATED_TIMEOUT)
        settings = SupervisorSettings(params.to_toml_string(), motion, safety,
                                      None if log_path is None else str(log_path), timeout, cpu)
        ctx = mp.get_context("spawn")
        # a socket pair: the supervisor's end reads end of file once this process is gone,
        # however it ends; the supervisor says on it that it watches
        watch, self._alive = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_supervise, name="prs3-supervisor",
                                   args=(watch, str(self.heartbeat_file), access, settings,
                                         str(self.report)))
        self.process.start()
        watch.close()
        if not self._alive.poll(300.0) or self._alive.recv() != "watching":
            self.process.kill()
            raise RuntimeError("the supervisor process did not start")

    def beat(self, mode: str, cycle: int, raw: NDArray, counts: NDArray, q_offset: NDArray,
             q: NDArray, qd: NDArray, volts: NDArray) -> None:
        self.heartbeat.beat(mode, cycle, raw, counts, q_offset, q, qd, volts)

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
