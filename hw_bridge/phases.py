"""The operator hears of each phase of a run as the loop enters it: start-up, the rise from
the lower stops, the policy's run, the landing and its end.

The loop must never wait on its output (a terminal that scrolls slowly, a pipe nobody reads,
an SSH session that dropped): :class:`PhaseReporter` takes each message with a call that does
not block (one record into an unbounded queue, a handful per run) and prints it from a daemon
thread of its own, which alone may wait on the stream.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable


class PhaseReporter:
    """Passes the loop's phase messages to ``say`` from a thread of its own (see the module).

    Call the reporter with a message (:meth:`__call__`, never blocks); :meth:`close` lets the
    thread print what is queued, waiting at most ``timeout`` seconds for it."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self._say = say
        self._queue: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._drain, name="prs3-phases", daemon=True)
        self._thread.start()

    def __call__(self, message: str) -> None:
        self._queue.put_nowait(message)

    def _drain(self) -> None:
        while (message := self._queue.get()) is not None:
            try:
                self._say(message)
            except Exception:  # noqa: BLE001 - a broken stream must not end the reporter
                pass

    def close(self, timeout: float = 1.0) -> None:
        """Print what is queued (at most ``timeout`` s of waiting on a stalled stream: the
        thread is a daemon, and is left behind then)."""
        self._queue.put_nowait(None)
        self._thread.join(timeout)
