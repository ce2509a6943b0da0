"""The 10 ms control loop: encoders -> observation -> policy -> safety -> DAC, and its backends.

One process, one loop (TriFinger's robot_interfaces in spirit: driver, real-time backend,
safety and logging as separate pieces, the simulated driver behind the same interface as the
real one):

* a :class:`Backend` gives encoder counts and positions, takes volts, keeps time and waits for
  the next deadline: :class:`EmulatedBackend` (the real card drivers on the register-level
  emulator, simulated time or paced by the wall clock) or :class:`PortBackend` (the real cards);
* the observation comes from :class:`prs3_env.observation.ObservationBuilder`, the very builder
  of the environments;
* every command passes through :class:`hw_bridge.safety.SafetyLayer`;
* every exit path (normal end, exception, SIGINT, SIGTERM) writes 0 V to all channels.

A crash of the interpreter or a SIGKILL leaves the DAC at its last output: a hardware emergency
stop on the amplifiers' enable chain is required on the real robot.
"""

from __future__ import annotations

import csv
import gc
import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hw_bridge.safety import SafetyConfig, SafetyLayer
from prs3_env import kinematics, sensors
from prs3_env.observation import ObservationBuilder, ObsLayout
from prs3_env.params import RobotParams
from prs3_env.references import Reference, sample_reference


class Backend(Protocol):
    params: RobotParams

    def start(self, q_home: NDArray) -> None: ...     # safe start, configure, home encoders

    def read(self) -> tuple[NDArray, NDArray]: ...     # (continuous counts, positions [m])

    def write(self, volts: NDArray) -> NDArray: ...    # returns the DAC codes written

    def zero(self) -> None: ...                        # 0 V on every channel

    def now(self) -> float: ...                        # [s]

    def wait_until(self, deadline: float) -> float: ...  # returns lateness [s]

    def close(self) -> None: ...


def sleep_then_spin(deadline: float, clock: Callable[[], float] = time.monotonic,
                    spin: float = 0.0015) -> float:
    """Sleep to ``spin`` seconds before an absolute deadline, then busy-wait; lateness [s]."""
    remaining = deadline - clock() - spin
    if remaining > 0.0:
        time.sleep(remaining)
    while clock() < deadline:
        pass
    return clock() - deadline


@dataclass
class RunSummary:
    """The end of a run: why it ended, how long, and the loop's timing statistics."""

    cycles: int
    duration_s: float
    ended: str                      # "completed", or the reason it stopped
    lateness_ms: dict[str, float] = field(default_factory=dict)
    compute_ms: dict[str, float] = field(default_factory=dict)
    missed_deadlines: int = 0
    rms_error_m: list[float] = field(default_factory=list)
    log_path: str | None = None


def _stats(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {}
    v = np.array(values_s) * 1e3
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())}


def realtime_setup(priority: int = 80, cpu: int | None = None) -> list[str]:
    """SCHED_FIFO, CPU affinity, mlockall and a frozen garbage collector, each where allowed;
    returns what could not be done (the loop runs anyway)."""
    missing = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError):
        missing.append("SCHED_FIFO (needs root or CAP_SYS_NICE)")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            missing.append(f"CPU affinity to core {cpu}")
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
            missing.append("mlockall (needs CAP_IPC_LOCK)")
    except OSError:
        missing.append("mlockall")
    gc.collect()
    gc.freeze()
    return missing


class RunLogger:
    """Every cycle to CSV, flushed in chunks of ``chunk`` cycles (a crash loses at most that):
    time, counts, positions, velocity estimate, reference, desired and applied volts, codes,
    lateness, compute time, mode."""

    COLUMNS = (["k", "t"] + [f"count{i}" for i in range(3)] + [f"code{i}" for i in range(3)]
               + [f"q{i}" for i in range(3)] + [f"qd{i}" for i in range(3)]
               + [f"q_ref{i}" for i in range(3)] + [f"v_desired{i}" for i in range(3)]
               + [f"v_applied{i}" for i in range(3)] + ["lateness_s", "compute_s", "mode"])

    def __init__(self, path: str | Path | None, chunk: int = 100) -> None:
        self.path = None if path is None else Path(path)
        self.chunk = chunk
        self.rows: list[list[Any]] = []
        self.counts: list[NDArray] = []
        self.codes: list[NDArray] = []
        self._fh = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", newline="")
            self._writer = csv.writer(self._fh)
            self._writer.writerow(self.COLUMNS)
        self._pending: list[list[Any]] = []

    def add(self, row: list[Any], counts: NDArray, codes: NDArray) -> None:
        self.counts.append(counts)
        self.codes.append(codes)
        self._pending.append(row)
        if len(self._pending) >= self.chunk:
            self.flush()

    def flush(self) -> None:
        if self._fh is not None and self._pending:
            self._writer.writerows(self._pending)
            self._fh.flush()
        self._pending = []

    def close(self) -> None:
        self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def _save_run_log(params: RobotParams, logger: RunLogger, q_home: NDArray, path: Path) -> None:
    """The run in the identification's format (:class:`prs3_env.run_log.RunLog`)."""
    from prs3_env.dynamics import robot_hash
    from prs3_env.run_log import RunLog

    if len(logger.counts) < 2:
        return
    RunLog.from_signals(params, q_home, np.array(logger.counts), np.array(logger.codes),
                        robot_hash(params), "bridge", "prs3 deploy run").save(path)


def plot_run(csv_path: str | Path, png_path: str | Path | None = None) -> Path:
    """PNG of a logged run: slider positions against the reference, and the voltages."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i in range(3):
        axes[0].plot(t, [float(r[f"q{i}"]) for r in rows], label=f"q{i}")
        axes[0].plot(t, [float(r[f"q_ref{i}"]) for r in rows], "k--", lw=0.7)
        axes[1].plot(t, [float(r[f"v_applied{i}"]) for r in rows], label=f"slider {i}")
    axes[0].set_ylabel("slider position [m]")
    axes[1].set_ylabel("applied [V]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(png_path) if png_path else Path(csv_path).with_suffix(".png")
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def run(policy: Any, backend: Backend, reference: Reference, *, duration: float | None = None,
        safety: SafetyConfig | None = None, log_path: str | Path | None = None,
        dry_run: bool = False, max_late_cycles: int = 3, late_threshold: float = 0.5,
        layout: ObsLayout | None = None) -> RunSummary:
    """Run ``policy`` on ``backend`` along ``reference`` for ``duration`` s (default: all of it).

    The robot must be at the reference's initial pose (homing). A cycle later than
    ``late_threshold`` periods repeats the last safe command; after ``max_late_cycles`` late
    cycles in a row the run stops; on a paced backend (``backend.realtime``), a policy that
    computes longer than ``late_threshold`` periods stops the run too. ``dry_run``: everything
    but the DAC, which receives 0 V.
    """
    params = backend.params
    dt = params.control_period
    duration = reference.duration if duration is None else min(duration, reference.duration)
    n = int(math.floor(duration / dt + 1e-9))
    samples = sample_reference(params, reference, np.arange(n + 1) * dt)
    builder = ObservationBuilder(params, layout)
    builder.set_reference(samples.q, samples.qd, samples.qdd, samples.pose)
    guard = SafetyLayer(params, safety)
    logger = RunLogger(log_path)
    stop_request: list[str] = []
    previous = {}

    def on_signal(signum, frame):  # noqa: ARG001
        stop_request.append(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: signals stay with the caller
            pass
    paced = bool(getattr(backend, "realtime", True))
    lateness, compute, errors = [], [], []
    ended, late_row, missed = "completed", 0, 0
    last_safe = np.zeros(3)
    k = 0
    try:
        backend.start(samples.q[0])
        counts, q = backend.read()
        builder.reset(q, samples.pose[0])
        obs = builder.observe(q, 0, last_safe, first=True)
        # warm-up: the first call of a policy may compile or load kernels (hundreds of ms);
        # do it before the clock starts, then forget its state
        policy.predict(obs, deterministic=True)
        if hasattr(policy, "reset"):
            policy.reset()
        t0 = backend.now()
        for k in range(n):
            if stop_request:
                guard.fault(f"signal {stop_request[0]}")
                ended = f"signal {stop_request[0]}"
                break
            if k > 0:
                counts, q = backend.read()
                try:
                    obs = builder.observe(q, k, last_safe)
                    pose = builder.pose
                except kinematics.KinematicsError:
                    pose = None
            else:
                pose = builder.pose
            start = time.perf_counter()
            if late_row:
                # the last cycle came late: hold the last safe command instead of computing a
                # new one from a stale measurement (bounded by max_late_cycles below)
                action = last_safe.copy()
                verdict = guard.check(q, builder.qd, pose, action)
            else:
                try:
                    action, _ = policy.predict(obs, deterministic=True)
                    verdict = guard.check(q, builder.qd, pose, action)
                except Exception as exc:  # the policy's own failure stops the run safely
                    action = np.full(3, np.nan)
                    verdict = guard.fault(f"policy raised {type(exc).__name__}: {exc}")
            spent = time.perf_counter() - start
            # a deadline exists only when the loop is paced by the wall clock (the real cards,
            # or the emulator with realtime=True); in simulated time the host's stalls are not
            # the robot's
            if paced and spent > dt * late_threshold and verdict.mode == "run":
                verdict = guard.fault(f"policy overran: {spent * 1e3:.1f} ms of the "
                                      f"{dt * 1e3:.0f} ms period")
            compute.append(spent)
            volts = np.zeros(3) if dry_run else verdict.volts
            codes = backend.write(volts)
            last_safe = sensors.dac_output(params, volts)
            errors.append(q - samples.q[k])
            logger.add([k, backend.now() - t0, *counts.tolist(), *np.asarray(codes).tolist(),
                        *q.tolist(), *builder.qd.tolist(), *samples.q[k].tolist(),
                        *np.asarray(action, dtype=float).tolist(), *last_safe.tolist(),
                        lateness[-1] if lateness else 0.0, spent, verdict.mode],
                       counts, np.asarray(codes))
            if verdict.mode == "stopped":
                ended = verdict.reason
                break
            late = backend.wait_until(t0 + (k + 1) * dt)
            lateness.append(late)
            if late > dt * late_threshold:
                missed += 1
                late_row += 1
                if late_row > max_late_cycles:
                    ended = f"{late_row} late cycles in a row"
                    break
            else:
                late_row = 0
    except Exception as exc:
        ended = f"error: {type(exc).__name__}: {exc}"
        raise
    finally:
        backend.zero()  # every exit path: 0 V on every channel
        logger.close()
        if log_path is not None and logger.counts:
            _save_run_log(params, logger, samples.q[0], Path(log_path).with_suffix(".npz"))
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        backend.close()
    err = np.array(errors) if errors else np.zeros((1, 3))
    return RunSummary(cycles=len(compute), duration_s=len(compute) * dt, ended=ended,
                      lateness_ms=_stats(lateness), compute_ms=_stats(compute),
                      missed_deadlines=missed,
                      rms_error_m=np.sqrt(np.mean(err**2, axis=0)).tolist(),
                      log_path=None if log_path is None else str(log_path))
