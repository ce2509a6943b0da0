"""Time for the 10 ms loop: clocks that the loop and its backends take as arguments, and the
process settings a real-time loop asks the kernel for.

* :class:`MonotonicClock`: the wall clock; :meth:`~MonotonicClock.sleep_until` sleeps to
  ``spin`` seconds before an absolute deadline and busy-waits the rest (``docs/hardware.md``:
  median 0.2 us late, where a plain sleep is 56 us late);
* :class:`ManualClock`: a clock that moves only when told to: tests and simulated-time
  rehearsals inject it so that no verdict depends on how fast the host is;
* :func:`realtime_setup`: SCHED_FIFO, the loop pinned to one CPU (by default the highest the
  process may use), mlockall and a frozen garbage collector, each where allowed, reporting
  what could not be done. ``prs3 deploy`` calls it for every paced run;
* :func:`check_host_timing`: paces a few seconds of periods as the loop will, without the
  cards, and measures the missed deadlines and the sample-to-write latency
  (:class:`TimingCheck`): ``prs3 deploy --realtime`` refuses to move on a host that cannot
  hold the deadline (``prs3_cli.host_timing``).
"""

from __future__ import annotations

import gc
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.params import RobotParams

#: the longest [s] a cycle's computation may take in ``prs3 deploy --realtime``'s timing check
#: (its p99; ``--realtime-max-latency``): of the half period within which a DAC write counts as
#: on time (5 ms), 3 ms, leaving 2 ms for what the check does not time (card I/O: tens of
#: microseconds on the ports, 1.5 ms median on the emulator's card server; the policy worker's
#: round trip; the log)
MAX_LATENCY = 0.003

if TYPE_CHECKING:
    from prs3_env.policy import Policy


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


def schedule_thread(system: RealtimeSystem, priority: int, cpu: int | None) -> list[str]:
    """The calling thread at SCHED_FIFO ``priority``, pinned to ``cpu`` (default:
    :func:`default_loop_cpu`), each where allowed; returns what could not be done."""
    missing = []
    try:
        system.set_fifo(priority)
    except (PermissionError, OSError, AttributeError):
        missing.append("SCHED_FIFO (needs root or CAP_SYS_NICE)")
    target = default_loop_cpu(system) if cpu is None else cpu
    try:
        system.pin(target)
    except (OSError, ValueError):
        missing.append(f"CPU affinity to core {target}")
    return missing


def realtime_setup(priority: int = 80, cpu: int | None = None,
                   system: RealtimeSystem | None = None) -> list[str]:
    """SCHED_FIFO at ``priority``, pinned to ``cpu`` (default: :func:`default_loop_cpu`),
    mlockall and a frozen garbage collector, each where allowed; returns what could not be
    done (the loop runs anyway)."""
    sysm = system or LinuxSystem()
    missing = schedule_thread(sysm, priority, cpu)
    try:
        sysm.lock_memory()
    except (OSError, AttributeError):
        missing.append("mlockall (needs CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK)")
    gc.collect()
    gc.freeze()
    return missing


@dataclass(frozen=True)
class TimingCheck:
    """What :func:`check_host_timing` measured over ``periods`` periods of ``period`` [s].

    wake_late [s]: each wake-up's lateness against its deadline; latency [s]: from the sample
    (the wake-up) to the write (after ``work``); write_late [s]: the write against the
    deadline (what the loop's ``missed deadlines`` counts); missed: writes more than
    ``late_share`` periods late; longest_late_run: the most such periods in a row.
    """

    period: float
    late_share: float
    wake_late: NDArray[np.float64]
    latency: NDArray[np.float64]
    write_late: NDArray[np.float64]

    @property
    def periods(self) -> int:
        return len(self.write_late)

    @property
    def late(self) -> NDArray[np.bool_]:
        return self.write_late > self.late_share * self.period

    @property
    def missed(self) -> int:
        return int(np.sum(self.late))

    @property
    def missed_share(self) -> float:
        return self.missed / max(self.periods, 1)

    @property
    def longest_late_run(self) -> int:
        run = best = 0
        for late in self.late:
            run = run + 1 if late else 0
            best = max(best, run)
        return best

    def as_dict(self) -> dict[str, float]:
        """The figures (seconds, counts, shares)."""
        def q(values: NDArray, p: float) -> float:
            return float(np.percentile(values, p)) if len(values) else math.nan

        return {"periods": self.periods, "period_s": self.period, "missed": self.missed,
                "missed_share": self.missed_share, "longest_late_run": self.longest_late_run,
                "wake_median_s": q(self.wake_late, 50), "wake_worst_s": q(self.wake_late, 100),
                "latency_median_s": q(self.latency, 50), "latency_p99_s": q(self.latency, 99),
                "latency_worst_s": q(self.latency, 100),
                "write_median_s": q(self.write_late, 50), "write_p99_s": q(self.write_late, 99),
                "write_worst_s": q(self.write_late, 100)}

    def describe(self) -> str:
        """One line of the figures, in ms."""
        d = self.as_dict()
        return (f"{self.periods} periods of {1e3 * self.period:g} ms: {self.missed} missed "
                f"deadlines ({100 * self.missed_share:.1f} %, at most {self.longest_late_run} "
                f"in a row; a write more than {1e3 * self.late_share * self.period:g} ms late), "
                f"sample-to-write median {1e3 * d['latency_median_s']:.3f} ms, p99 "
                f"{1e3 * d['latency_p99_s']:.2f} ms, worst {1e3 * d['latency_worst_s']:.1f} ms; "
                f"wake-up worst {1e3 * d['wake_worst_s']:.1f} ms late")

    def problem(self, max_missed_share: float, max_late_run: int,
                max_latency: float = math.inf) -> str:
        """Why the deadline cannot be held ("" when it can): more than ``max_missed_share`` of
        the writes late, more than ``max_late_run`` late in a row (the loop stops a run on
        that many late cycles in a row), or a 99th percentile of the sample-to-write latency
        over ``max_latency`` [s] (what the work may take, leaving the rest of the deadline to
        what the check does not time)."""
        reasons = []
        p99 = float(np.percentile(self.latency, 99)) if self.periods else 0.0
        if p99 > max_latency:
            reasons.append(f"the cycle's computation took {1e3 * p99:.2f} ms (p99), more than "
                           f"the {1e3 * max_latency:g} ms it may take")
        if self.missed_share > max_missed_share:
            reasons.append(f"{100 * self.missed_share:.1f} % of the deadlines missed, more "
                           f"than the {100 * max_missed_share:g} % allowed")
        if self.longest_late_run > max_late_run:
            reasons.append(f"{self.longest_late_run} late periods in a row, more than the "
                           f"{max_late_run} a run survives")
        return "; ".join(reasons)


def check_host_timing(clock: Clock, period: float, periods: int,
                      work: Callable[[], object] | None = None,
                      late_share: float = 0.5) -> TimingCheck:
    """Pace ``periods`` periods of ``period`` [s] on ``clock`` as the loop does (absolute
    deadlines, :meth:`Clock.sleep_until`), running ``work`` (the cycle's computation; nothing
    touches the cards) between each wake-up, which stands for the encoders' sample, and the
    moment that stands for the DAC write. A stall past whole periods goes on from the next
    period boundary, as the loop does. Measures what the loop would see; decides nothing."""
    if periods < 1 or not period > 0.0:
        raise ValueError(f"check_host_timing: need periods >= 1 and period > 0 s, got "
                         f"{periods} periods of {period} s")
    wake, latency, write = np.zeros(periods), np.zeros(periods), np.zeros(periods)
    schedule = clock.now() + period
    for k in range(periods):
        deadline = schedule + k * period
        wake[k] = clock.sleep_until(deadline)
        sample = clock.now()
        if work is not None:
            work()
        written = clock.now()
        latency[k], write[k] = written - sample, written - deadline
        if wake[k] >= period:
            schedule += (wake[k] // period) * period
    return TimingCheck(period, late_share, wake, latency, write)


def cycle_work(params: RobotParams, policy: Policy | None = None,
               periods: int = 100) -> Callable[[], object]:
    """The computation of one of the loop's cycles, for :func:`check_host_timing` on the
    cards' behalf (no card is touched): the observation of the home pose held (the
    environments' pipeline: the velocity estimate, forward kinematics, the reference and its
    preview), ``policy``'s action on it (when given: a policy of its own, not the run's; else
    the gravity hold), the safety layer's checks of the sensors and of the action, the slider
    observer's update and the dynamic model's gravity and volts. Cycles through ``periods``
    reference rows; compiled and run once before it is timed."""
    from hw_bridge.motion import MotionConfig, brake_deceleration, model_for, rest_pose
    from hw_bridge.observer import SliderObserver
    from hw_bridge.safety import SafetyConfig, SafetyLayer, floor_for
    from prs3_env.observation import ObservationBuilder, ObsLayout
    from prs3_env.references import sample_reference
    from prs3_env.references.presets import hold_home

    model = model_for(params)
    layout = policy.obs_layout if policy is not None else ObsLayout(params)
    builder = ObservationBuilder(params, layout)
    s = sample_reference(params, hold_home(params, duration=max(periods * params.control_period,
                                                                1.0)),
                         np.arange(periods + 1) * params.control_period)
    builder.set_reference(s.q, s.qd, s.qdd, s.pose)
    q = np.array(s.q[0], dtype=float)
    builder.reset(q, rest_pose(params))
    observer = SliderObserver(model)
    observer.reset(q)
    motion, safety = MotionConfig(), SafetyConfig()
    guard = SafetyLayer(params, safety, model, brake_deceleration(model, motion),
                        floor_for(params, safety, True, motion.max_overtravel))
    hold = model.force_to_volts(model.gravity(q))
    guard.start(q, hold, hold)
    still, delay = np.zeros(3), 0.005
    step = {"k": 0}

    def work() -> object:
        k = step["k"] % periods
        step["k"] += 1
        obs = builder.observe(q, k, hold, first=k == 0)
        action = hold if policy is None else policy.predict(obs, deterministic=True)[0]
        pose = builder.pose
        guard.check(q, still, pose, action, delay)    # the sensors' checks included
        gravity = model.gravity(q, pose)
        observer.update(q, hold, gravity, hold, delay)
        return model.force_to_volts(gravity)

    work()
    return work


def check_in_realtime_thread(clock: Clock, period: float, periods: int,
                             work: Callable[[], object] | None = None, priority: int = 80,
                             cpu: int | None = None, system: RealtimeSystem | None = None,
                             late_share: float = 0.5) -> tuple[TimingCheck, list[str]]:
    """:func:`check_host_timing` in a thread of its own scheduled as the loop will be
    (SCHED_FIFO at ``priority``, pinned to ``cpu``: on Linux both settings are the calling
    thread's, so the caller's own stay as they are); returns the check and what the kernel
    refused."""
    sysm = system or LinuxSystem()
    out: dict[str, Any] = {}

    def body() -> None:
        missing = schedule_thread(sysm, priority, cpu)
        try:
            out["check"] = check_host_timing(clock, period, periods, work, late_share)
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller
            out["error"] = exc
        out["missing"] = missing

    thread = threading.Thread(target=body, name="prs3-timing-check", daemon=True)
    thread.start()
    thread.join()
    if "error" in out:
        raise out["error"]
    return out["check"], out["missing"]
