"""The bridge's record of a run: every cycle to CSV while it runs, and the run in the
identification's log format (:class:`~prs3_env.robot.run_log.RunLog`) at the end.

:class:`CycleLog` hands each cycle's row to a bounded ring in memory that a writer of its own
empties to the CSV (:mod:`hw_bridge.log_writer`): adding a row never blocks and never raises,
so no disk can stop a landing. A write error of the disk (ENOSPC, EIO, EROFS, ...) or a writer
that falls a whole ring behind marks the log as lost (:attr:`CycleLog.lost`): the loop then
lands the platform and says so. With ``survives_the_loop`` the writer is a process that writes
every published row even after a SIGKILL of the loop.

:func:`log_space_needed` estimates the bytes a run's logs take, :func:`check_log_target`
refuses a log that would overwrite another run's or that its folder cannot hold;
:func:`plot_run` plots a CSV.
"""

from __future__ import annotations

import csv
import io
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw_bridge.log_writer import NUMBERS, FileFault, RowWriter, open_log_file
from prs3_env import figures
from prs3_env.robot.params import RobotParams
from prs3_env.robot.run_log import RunLog

#: the files a run with ``--log run.csv`` writes beside it (suffixes replacing ``.csv``)
LOG_FAMILY = (".csv", ".npz", ".supervisor.csv", ".supervisor.json")


class LogError(RuntimeError):
    """The log cannot be written where asked (said before the cards are touched)."""


class CycleLog:
    """Every cycle to CSV through a bounded ring emptied by a writer of its own.

    Columns: k (cycle), t [s] (when the encoders were read, from the first cycle), counts,
    DAC codes, slider positions q [m], velocity estimate qd [m/s], reference q_ref [m] (the
    policy's reference row, or the rise's and the stop's own reference; empty when there is
    none), desired and applied volts [V], lateness_s (of the wake-up), write_late_s (of the
    DAC write against the cycle's deadline), compute_s (the policy's), mode (rise, run, stop)
    and phase (e.g. ``stop:lower``).

    ``slots``: rows the ring holds (8192: 82 s of cycles); ``survives_the_loop``: the writer is
    a process (it writes every published row after a SIGKILL of the loop), else a thread;
    ``fault``: a disk that fails (rehearsals, :class:`~hw_bridge.log_writer.FileFault`);
    ``cpu``: the writer process's CPU (a paced run keeps it off the loop's).
    """

    COLUMNS = (["k", "t"] + [f"count{i}" for i in range(3)] + [f"code{i}" for i in range(3)]
               + [f"q{i}" for i in range(3)] + [f"qd{i}" for i in range(3)]
               + [f"q_ref{i}" for i in range(3)] + [f"v_desired{i}" for i in range(3)]
               + [f"v_applied{i}" for i in range(3)]
               + ["lateness_s", "write_late_s", "compute_s", "mode", "phase"])
    #: columns written as integers (cycle, counts, codes)
    INT_COLUMNS = frozenset({0, 2, 3, 4, 5, 6, 7})

    def __init__(self, path: str | Path | None, slots: int = 8192,
                 survives_the_loop: bool = False, fault: FileFault | None = None,
                 cpu: int | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.counts: list[NDArray] = []
        self.codes: list[NDArray] = []
        self.dac_delays: list[float] = []
        self.rows_added = 0
        self._lost = ""
        self._writer: RowWriter | None = None
        if self.path is not None:
            self._writer = RowWriter(self.path, list(self.COLUMNS), self.INT_COLUMNS, slots,
                                     survives_the_loop, fault, cpu)

    @property
    def lost(self) -> str:
        """"" while every row reaches the disk, else why the log stopped being written."""
        if not self._lost and self._writer is not None:
            failure = self._writer.ring.failure()
            if failure:
                self._lost = failure
        return self._lost

    @property
    def rows_written(self) -> int:
        """Rows the writer has taken from the ring (on disk, unless :attr:`lost`)."""
        return 0 if self._writer is None else self._writer.ring.tail

    def add(self, row: list[Any], counts: NDArray, codes: NDArray,
            dac_delay: float | None = None) -> None:
        """One cycle: its CSV ``row`` (:attr:`COLUMNS`), counts, DAC codes and, where the
        backend knows it, the time [s] from the encoders' sample to the DAC write. Never
        blocks and never raises: a disk that fails, a ring that is full or a malformed row
        marks the log as :attr:`lost`."""
        self.counts.append(counts)
        self.codes.append(codes)
        if dac_delay is not None:
            self.dac_delays.append(float(dac_delay))
        self.rows_added += 1
        if self._writer is None or self._lost:
            return
        try:
            if len(row) != NUMBERS + 2:
                raise ValueError(f"{NUMBERS + 2} columns expected, got {len(row)}")
            numbers = [float(x) for x in row[:NUMBERS]]
        except (TypeError, ValueError) as exc:  # a caller's bug must not stop a landing either
            self._lost = f"{self.path}: a row of cycle {row[0] if row else '?'} is malformed " \
                         f"({exc}); rows from it on are not written"
            return
        if not self._writer.ring.publish(numbers, str(row[-2]), str(row[-1])):
            ring = self._writer.ring
            self._lost = (f"{self.path}: the log writer fell {ring.slots} rows behind the loop "
                          "(a disk too slow); rows from cycle "
                          f"{int(numbers[0])} on are not written")

    def flush(self) -> None:
        """Rows reach the disk from the writer, as it goes (nothing to do here)."""

    def close(self, timeout: float = 10.0) -> None:
        """Let the writer write every row added, and end it (at most ``timeout`` [s]); never
        raises."""
        if self._writer is not None:
            self._writer.close(timeout)
            self.lost  # noqa: B018 - takes the writer's last word

    def save_run_log(self, params: RobotParams, q_home: NDArray, path: str | Path) -> bool:
        """Write the run's counts and codes in the identification's format (``.npz``); False
        when fewer than two cycles ran (nothing to identify from) or the disk refused it
        (then :attr:`lost` says why). Its ``extra`` records the loop's DAC delay [s] (sample
        to write; median and largest over the cycles) where the backend measured it: a model
        identified from the log must simulate the same timing."""
        if len(self.counts) < 2:
            return False
        extra: dict[str, str | float | int] = {}
        if self.dac_delays:
            extra = {"dac_delay_s": float(np.median(self.dac_delays)),
                     "dac_delay_max_s": float(np.max(self.dac_delays))}
        try:
            RunLog.from_signals(params, q_home, np.array(self.counts), np.array(self.codes),
                                params.file_hash(), "bridge", "prs3 deploy run",
                                extra=extra).save(path)
        except OSError as exc:
            self._lost = self._lost or f"{path}: {exc.strerror or exc}"
            return False
        return True


def _worst_row_bytes() -> int:
    """Bytes of a CSV row whose every number takes its longest form."""
    longest = -1.2345678901234567e-100
    row = [longest] * NUMBERS
    row[0] = 10**9
    for i in CycleLog.INT_COLUMNS - {0}:
        row[i] = -(2**62)
    text = io.StringIO()
    csv.writer(text).writerow([*row, "x" * 16, "x" * 32])
    return len(text.getvalue().encode())


#: an upper bound of one logged cycle [bytes]: the CSV row at its longest, and the ``.npz``'s
#: counts and codes (six 64-bit integers, before compression)
CYCLE_BYTES = _worst_row_bytes() + 6 * 8


@dataclass(frozen=True)
class LogSpace:
    """A run's logs: ``cycles`` (loop and supervisor), ``needed`` and ``free`` [bytes]."""

    cycles: int
    needed: int
    free: int


def log_space_needed(cycles: int, margin: float = 1.5, fixed: int = 256 * 1024) -> int:
    """Bytes the logs of ``cycles`` cycles may take: :data:`CYCLE_BYTES` a cycle, times
    ``margin``, plus ``fixed`` (headers, the ``.npz``'s own, the supervisor's report)."""
    return int(cycles * CYCLE_BYTES * margin) + fixed


def check_log_target(path: str | Path, cycles: int, overwrite: bool = False,
                     fault: FileFault | None = None) -> LogSpace:
    """Refuse (:class:`LogError`, naming the file and the figures) a log that would overwrite
    another run's (unless ``overwrite``: then its family, :data:`LOG_FAMILY`, is removed), a
    folder that cannot be written, or one with less free space than ``cycles`` logged cycles
    need (:func:`log_space_needed`). The log file is created empty (it is this run's)."""
    target = Path(path)
    if target.suffix != ".csv":
        raise LogError(f"--log {target}: the cycle log is a CSV file (name it *.csv)")
    family = [target.with_suffix(s) for s in LOG_FAMILY]
    existing = [p for p in family if p.exists()]
    if existing and not overwrite:
        raise LogError(f"--log {target}: {existing[0]} exists (another run's log); choose "
                       "another name or pass --overwrite")
    folder = target.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for p in existing:
            p.unlink()
        probe = open_log_file(target, fault)  # the writable check is the write itself
        probe.write(",".join(CycleLog.COLUMNS) + "\r\n")
        probe.flush()
        probe.close()
    except OSError as exc:
        raise LogError(f"--log {target}: the folder {folder} cannot be written "
                       f"({exc.strerror or exc}); choose a writable folder") from exc
    free = shutil.disk_usage(folder).free
    needed = log_space_needed(cycles)
    if free < needed:
        try:
            target.unlink()
        except OSError:
            pass
        raise LogError(f"--log {target}: {free / 1e6:.3f} MB free in {folder}, the run's logs "
                       f"need up to {needed / 1e6:.3f} MB ({cycles} cycles of at most "
                       f"{CYCLE_BYTES} bytes, x1.5); free space or log elsewhere")
    return LogSpace(cycles, needed, free)


def plot_run(csv_path: str | Path, png_path: str | Path | None = None) -> Path:
    """PNG of a logged run (``png_path``, default the CSV's name with ``.png``): slider
    positions against the reference, the error ``q - q_ref`` [mm] where there is a reference,
    and the applied voltages, against time; the policy's cycles (mode ``run``) shaded, the rise
    and the stop on either side of them (:mod:`prs3_env.figures`: PDF and SVG beside the
    PNG)."""
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{csv_path}: a cycle log with no cycles")
    t = np.array([float(r["t"]) for r in rows])
    run = np.array([r["mode"] == "run" for r in rows])
    with figures.style():
        fig, axes = figures.subplots(3, 1, figsize=(9, 7.5), sharex=True,
                                     gridspec_kw={"height_ratios": [2, 1, 1]})
        _draw_run(axes, rows, t, run)
        out = Path(png_path) if png_path else Path(csv_path).with_suffix(".png")
        return figures.save(fig, out)


def _draw_run(axes: Any, rows: list[dict[str, str]], t: np.ndarray, run: np.ndarray) -> None:
    for i in range(3):
        q = np.array([float(r[f"q{i}"]) for r in rows])
        ref = np.array([float(r[f"q_ref{i}"]) for r in rows])
        axes[0].plot(t, q, lw=1.0, label=f"slider {i}")
        figures.reference_line(axes[0], t, ref, label="reference" if i == 0 else None,
                               lw=0.8)
        axes[1].plot(t, 1e3 * (q - ref), lw=0.8)
        axes[2].plot(t, [float(r[f"v_applied{i}"]) for r in rows], lw=0.8)
    axes[0].set_ylabel("slider position [m]")
    axes[1].set_ylabel("error q - q_ref [mm]")
    axes[2].set_ylabel("applied [V]")
    axes[2].set_xlabel("time [s]")
    if run.any():
        start, end = t[np.argmax(run)], t[len(run) - 1 - np.argmax(run[::-1])]
        for ax in axes:
            ax.axvspan(start, end, color="0.9", zorder=0)
        axes[0].text(start, 1.01, " policy", transform=axes[0].get_xaxis_transform(),
                     fontsize=8, va="bottom")
    figures.legend_right(axes[0])

