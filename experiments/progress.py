"""Feedback on a long run: episodes and simulated steps done of their total, the time elapsed
and an estimate of the time left.

On a terminal it is a live bar (rich's); anywhere else (a pipe, a CI log, ``make run > log``)
one line at the start and then one line every :data:`LINE_EVERY_S` seconds of the clock and
at the end, so that a long command is never silent for long. The clock is injected, so a
test checks the cadence without waiting.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import IO, Any

#: Seconds between two progress lines when the output is not a terminal.
LINE_EVERY_S = 5.0


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = max(0.0, seconds)
    return f"{seconds:.0f} s" if seconds < 100 else f"{seconds / 60:.1f} min"


class Progress:
    """One phase of a long run: ``total_steps`` simulated control periods in
    ``total_episodes`` episodes, reported under ``label`` to ``stream`` (default stderr).

    :meth:`advance` adds the steps and episodes done since the last call; :meth:`close` ends
    the phase with its last line. ``live``: draw rich's live bar (default: when ``stream`` is
    a terminal and rich is installed); else lines every ``every_s`` seconds of ``clock``.
    The time left is the elapsed time scaled by the steps still to run."""

    def __init__(self, label: str, total_steps: int, total_episodes: int,
                 stream: IO[str] | None = None, every_s: float = LINE_EVERY_S,
                 clock: Callable[[], float] = time.monotonic, live: bool | None = None) -> None:
        if total_steps < 0 or total_episodes < 0:
            raise ValueError(f"progress of {label!r}: totals must not be negative, got "
                             f"{total_steps} steps and {total_episodes} episodes")
        self.label, self.total_steps, self.total_episodes = label, total_steps, total_episodes
        self.stream = stream if stream is not None else sys.stderr
        self.every_s, self.clock = every_s, clock
        self.steps = self.episodes = 0
        self.start = self.last_line = clock()
        self._bar: Any = None
        self._task: Any = None
        if live is None:
            live = bool(getattr(self.stream, "isatty", lambda: False)())
        if live:
            try:
                from rich.console import Console
                from rich.progress import (
                    BarColumn,
                    MofNCompleteColumn,
                    TimeElapsedColumn,
                    TimeRemainingColumn,
                )
                from rich.progress import Progress as RichProgress
            except ImportError:
                live = False
            else:
                self._bar = RichProgress(
                    "[progress.description]{task.description}", BarColumn(),
                    MofNCompleteColumn(), "steps", TimeElapsedColumn(), "elapsed,",
                    TimeRemainingColumn(), "left", console=Console(file=self.stream),
                    transient=False)
                self._task = self._bar.add_task(label, total=max(total_steps, 1))
                self._bar.start()
        if not live:
            self._line()

    @property
    def fraction(self) -> float:
        """The share of the steps done, in [0, 1]."""
        return min(1.0, self.steps / self.total_steps) if self.total_steps else 1.0

    def text(self) -> str:
        """The progress as one line."""
        elapsed = self.clock() - self.start
        left = elapsed * (1.0 - self.fraction) / self.fraction if self.fraction > 0 else math.inf
        return (f"{self.label}: {self.episodes}/{self.total_episodes} episodes, "
                f"{100 * self.fraction:.0f} % of {self.total_steps} steps, "
                f"{_duration(elapsed)} elapsed, about {_duration(left)} left")

    def _line(self) -> None:
        print(self.text(), file=self.stream, flush=True)
        self.last_line = self.clock()

    def advance(self, steps: int = 0, episodes: int = 0) -> None:
        """Add ``steps`` simulated steps and ``episodes`` finished episodes."""
        self.steps += steps
        self.episodes += episodes
        if self._bar is not None:
            self._bar.update(self._task, completed=self.steps,
                             description=f"{self.label} ({self.episodes}/"
                                         f"{self.total_episodes} episodes)")
        elif self.clock() - self.last_line >= self.every_s:
            self._line()

    def close(self) -> None:
        """End the phase: the bar stops, or the last line is printed."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        else:
            self._line()


__all__ = ["LINE_EVERY_S", "Progress"]


@contextmanager
def heartbeat(label: str, stream: IO[str] | None = None,
              every_s: float = LINE_EVERY_S) -> Iterator[None]:
    """Feedback on a step whose size is not known in advance (a report's statistics and
    figures): a line ``label: N s`` every ``every_s`` seconds while the block runs (from a
    thread of its own), and ``label: done in N s`` after it."""
    out = stream if stream is not None else sys.stderr
    stop = threading.Event()
    start = time.monotonic()

    def beat() -> None:
        while not stop.wait(every_s):
            print(f"{label}: {_duration(time.monotonic() - start)}", file=out, flush=True)

    print(f"{label} ...", file=out, flush=True)
    thread = threading.Thread(target=beat, name="prs3-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
    print(f"{label}: done in {_duration(time.monotonic() - start)}", file=out, flush=True)
