"""The policy behind a deadline the loop enforces: a hung policy cannot block the loop.

* :class:`ProcessRunner` runs the policy in a worker process of its own (a pure-Python hang
  holds the interpreter lock, so a thread would not do): each cycle the loop sends the
  observation and waits for the answer at most until its deadline, never longer; a worker
  that misses it is killed and the loop lands the platform. The worker ignores the terminal's
  signals SIGINT, SIGHUP and SIGQUIT (the loop handles them), ends on SIGTERM, and dies with
  the loop (``PR_SET_PDEATHSIG`` on Linux, and end of file on its pipe).
* :class:`InlineRunner` calls the policy in the loop's own thread and measures its compute time
  on the loop's clock: for trusted policies and for tests whose policies "compute" on a
  :class:`~hw_bridge.realtime.ManualClock`. It cannot survive a policy that never returns.

Both give a :class:`PolicyAnswer` per observation: the action [V] or what went wrong, and the
compute time [s] on the loop's clock.
"""

from __future__ import annotations

import ctypes
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hw_bridge.processes import helper_context
from hw_bridge.realtime import Clock
from prs3_env.observation import ObsLayout
from prs3_env.policy import Policy
from prs3_env.robot.params import RobotParams

PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class PolicyAnswer:
    """The policy's answer to one observation: ``action`` [V] (None when it failed), ``error``
    ("" or what went wrong: an exception, no answer in time, a dead worker) and ``spent``
    [s], the compute time on the loop's clock."""

    action: NDArray | None
    error: str
    spent: float


class PolicyRunner(Protocol):
    """What the loop asks a policy through."""

    obs_layout: ObsLayout

    def start(self, obs: NDArray) -> None: ...        # warm-up on a first observation, reset

    def ask(self, obs: NDArray, budget: float | None) -> PolicyAnswer: ...

    def close(self) -> None: ...


class InlineRunner:
    """The policy called in the loop's thread; compute time measured on ``clock``."""

    def __init__(self, policy: Policy, clock: Clock) -> None:
        self.policy = policy
        self.clock = clock
        self.obs_layout = policy.obs_layout

    def start(self, obs: NDArray) -> None:
        # the first call of a policy may compile or load kernels (hundreds of ms): do it
        # before the clock starts, then forget its state
        self.policy.predict(obs, deterministic=True)
        reset = getattr(self.policy, "reset", None)
        if reset is not None:
            reset()

    def ask(self, obs: NDArray, budget: float | None) -> PolicyAnswer:  # noqa: ARG002
        start = self.clock.now()
        try:
            action, _ = self.policy.predict(obs, deterministic=True)
            answer = PolicyAnswer(np.asarray(action), "", self.clock.now() - start)
        except Exception as exc:  # the policy's own failure stops the run safely
            answer = PolicyAnswer(None, f"policy raised {type(exc).__name__}: {exc}",
                                  self.clock.now() - start)
        return answer

    def close(self) -> None:
        pass


PolicyFactory = Callable[[], Policy]


def _die_with_parent() -> None:
    """Ask Linux to kill this process when its parent dies (no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _worker_main(conn: Connection, factory: PolicyFactory,
                 realtime: tuple[int, int] | None = None) -> None:
    """The worker process: build the policy, then answer observations until told to stop."""
    _die_with_parent()
    # the terminal's signals are the loop's (it lands the platform on them); SIGTERM keeps its
    # default: whoever sends it to the worker itself means it to end, even blocked in recv
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_IGN)
    if realtime is not None:
        from hw_bridge.realtime import realtime_setup

        realtime_setup(priority=realtime[0], cpu=realtime[1])
    try:
        policy = factory()
    except Exception as exc:
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("layout", policy.obs_layout.to_dict()))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        kind = message[0]
        if kind == "exit":
            return
        if kind == "warmup":
            policy.predict(message[1], deterministic=True)
            reset = getattr(policy, "reset", None)
            if reset is not None:
                reset()
            conn.send(("ready",))
            continue
        seq, obs = message[1], message[2]
        try:
            action, _ = policy.predict(obs, deterministic=True)
            conn.send(("action", seq, np.asarray(action, dtype=np.float64)))
        except Exception as exc:
            conn.send(("error", seq, f"policy raised {type(exc).__name__}: {exc}"))


class WorkerError(RuntimeError):
    """The policy worker could not be started."""


class ProcessRunner:
    """The policy in a worker process, asked with a deadline.

    ``factory``: builds the policy in the worker (it must pickle: e.g.
    ``functools.partial(agents.make_policy, spec, params)``); ``params``: the robot (for the
    layout the worker reports); ``clock``: the loop's clock for compute times; ``hang_timeout``
    [s]: how long a simulated-time run (no deadline) waits before it calls the policy hung;
    ``start_timeout`` [s]: for the worker to build and warm up its policy (a first numba
    compilation takes tens of seconds); ``realtime``: (SCHED_FIFO priority, CPU) for the
    worker of a paced run (on the loop's CPU, just below the loop's priority: it runs while
    the loop waits for it).
    """

    def __init__(self, factory: PolicyFactory, params: RobotParams, clock: Clock,
                 hang_timeout: float = 2.0, start_timeout: float = 300.0,
                 realtime: tuple[int, int] | None = None) -> None:
        self.clock = clock
        self.hang_timeout = hang_timeout
        self.start_timeout = start_timeout
        ctx = helper_context()
        self._conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_worker_main, args=(child, factory, realtime),
                                   name="prs3-policy", daemon=True)
        self.process.start()
        child.close()
        self._seq = 0
        self._alive = True
        message = self._receive(start_timeout, "build its policy")
        if message[0] != "layout":
            self.close()
            raise WorkerError(f"the policy worker could not build the policy: {message[1]}")
        self.obs_layout = ObsLayout.from_dict(params, message[1])

    @property
    def pid(self) -> int | None:
        return self.process.pid

    def _receive(self, timeout: float, what: str) -> Any:
        if not self._conn.poll(timeout):
            self.close()
            raise WorkerError(f"the policy worker did not {what} within {timeout:.0f} s")
        try:
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            self.close()
            raise WorkerError(f"the policy worker died before it could {what}") from exc

    def start(self, obs: NDArray) -> None:
        self._conn.send(("warmup", obs))
        message = self._receive(self.start_timeout, "warm up its policy")
        if message[0] != "ready":
            raise WorkerError(f"unexpected message from the policy worker: {message[0]!r}")

    def ask(self, obs: NDArray, budget: float | None) -> PolicyAnswer:
        """The action for ``obs`` if it comes within ``budget`` seconds of wall-clock time
        (None: ``hang_timeout``); otherwise the worker is killed and the answer says why."""
        start = self.clock.now()
        if not self._alive:
            return PolicyAnswer(None, "the policy worker is gone", 0.0)
        self._seq += 1
        timeout = self.hang_timeout if budget is None else max(budget, 0.0)
        wall0 = time.monotonic()
        try:
            self._conn.send(("obs", self._seq, obs))
            while True:
                left = timeout - (time.monotonic() - wall0)
                if not self._conn.poll(max(left, 0.0)):
                    self.kill()
                    return PolicyAnswer(None, f"policy did not answer within "
                                              f"{timeout * 1e3:.1f} ms (hung or too slow)",
                                        self.clock.now() - start)
                message = self._conn.recv()
                if message[1] == self._seq:
                    break  # an answer to an older observation is stale: wait for this one
        except (EOFError, OSError, BrokenPipeError):
            self.kill()
            return PolicyAnswer(None, "the policy worker died", self.clock.now() - start)
        spent = self.clock.now() - start
        if message[0] == "error":
            return PolicyAnswer(None, message[2], spent)
        return PolicyAnswer(message[2], "", spent)

    def kill(self) -> None:
        """End the worker at once (SIGKILL), without waiting for it."""
        self._alive = False
        if self.process.is_alive():
            self.process.kill()

    def close(self) -> None:
        """Stop the worker (politely, then by SIGKILL) and reap it."""
        if self._alive and self.process.is_alive():
            try:
                self._conn.send(("exit",))
            except (OSError, BrokenPipeError):
                pass
            self.process.join(1.0)
        self.kill()
        self.process.join(5.0)
        self._conn.close()
