"""The bridge's record of a run: every cycle to CSV while it runs, and the run in the
identification's log format (:class:`~prs3_env.robot.run_log.RunLog`) at the end.

:class:`CycleLog` writes the per-cycle CSV in chunks (a crash loses at most one chunk) and keeps
the counts and codes for :meth:`CycleLog.save_run_log`; :func:`plot_run` plots a CSV.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from prs3_env.robot.params import RobotParams
from prs3_env.robot.run_log import RunLog


class CycleLog:
    """Every cycle to CSV, flushed in chunks of ``chunk`` cycles (a crash loses at most that).

    Columns: k (cycle), t [s] (when the encoders were read, from the first cycle), counts,
    DAC codes, slider positions q [m], velocity estimate qd [m/s], reference q_ref [m] (the
    policy's reference row, or the rise's and the stop's own reference; empty when there is
    none), desired and applied volts [V], lateness_s (of the wake-up), write_late_s (of the
    DAC write against the cycle's deadline), compute_s (the policy's), mode (rise, run, stop)
    and phase (e.g. ``stop:lower``)."""

    COLUMNS = (["k", "t"] + [f"count{i}" for i in range(3)] + [f"code{i}" for i in range(3)]
               + [f"q{i}" for i in range(3)] + [f"qd{i}" for i in range(3)]
               + [f"q_ref{i}" for i in range(3)] + [f"v_desired{i}" for i in range(3)]
               + [f"v_applied{i}" for i in range(3)]
               + ["lateness_s", "write_late_s", "compute_s", "mode", "phase"])

    def __init__(self, path: str | Path | None, chunk: int = 100) -> None:
        self.path = None if path is None else Path(path)
        self.chunk = chunk
        self.rows: list[list[Any]] = []
        self.counts: list[NDArray] = []
        self.codes: list[NDArray] = []
        self.dac_delays: list[float] = []
        self._fh = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", newline="")
            self._writer = csv.writer(self._fh)
            self._writer.writerow(self.COLUMNS)
        self._pending: list[list[Any]] = []

    def add(self, row: list[Any], counts: NDArray, codes: NDArray,
            dac_delay: float | None = None) -> None:
        """One cycle: its CSV ``row`` (:attr:`COLUMNS`), counts, DAC codes and, where the
        backend knows it, the time [s] from the encoders' sample to the DAC write."""
        self.counts.append(counts)
        self.codes.append(codes)
        if dac_delay is not None:
            self.dac_delays.append(float(dac_delay))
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

    def save_run_log(self, params: RobotParams, q_home: NDArray, path: str | Path) -> bool:
        """Write the run's counts and codes in the identification's format (``.npz``); False
        when fewer than two cycles ran (nothing to identify from). Its ``extra`` records the
        loop's DAC delay [s] (sample to write; median and largest over the cycles) where the
        backend measured it: a model identified from the log must simulate the same timing."""
        if len(self.counts) < 2:
            return False
        extra: dict[str, str | float | int] = {}
        if self.dac_delays:
            extra = {"dac_delay_s": float(np.median(self.dac_delays)),
                     "dac_delay_max_s": float(np.max(self.dac_delays))}
        RunLog.from_signals(params, q_home, np.array(self.counts), np.array(self.codes),
                            params.file_hash(), "bridge", "prs3 deploy run",
                            extra=extra).save(path)
        return True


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

