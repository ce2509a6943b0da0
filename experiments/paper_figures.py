"""The figures of ``make paper`` (``experiments/paper.py``): Figs. 7-10 as PNG.

Each function draws measured data it is given (episode results, or the dicts of
``experiments/paper_runs.py``) and returns the file's path; :func:`draw_all` draws every figure
of the page from its runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.harness import EpisodeResult
from experiments.paper_runs import LABELS, MAINS_230_BUS_VOLTAGE, PaperRuns
from prs3_env import figures


def plot_joints(results: list[EpisodeResult], path: Path, title: str) -> Path:
    """Figs. 8 and 9: per slider and law, the position against the reference [m], under it
    the error ``q - q_d`` [mm] and the command [V], against time (the harness's
    joint-response figure, :func:`experiments.outputs.plot_joint_responses`, with the paper's
    names of the laws)."""
    from experiments.outputs import plot_joint_responses

    assert results and results[0].trace is not None  # the paper's episodes keep their traces
    return plot_joint_responses(results, results[0].task, path, title=title, labels=LABELS)


def plot_task(result: EpisodeResult, path: Path) -> Path:
    """Fig. 7: heave [mm], roll and pitch [deg], reference and response, each with its error
    (response minus reference) beside it."""
    tr = result.trace
    assert tr is not None  # the paper's episodes keep their traces
    scale = (1e3, np.degrees(1.0), np.degrees(1.0))
    with figures.style():
        fig, axes = figures.subplots(3, 2, figsize=(11, 7), sharex=True,
                                     gridspec_kw={"width_ratios": [2, 1]})
        for k, (name, unit) in enumerate(zip(("heave", "roll", "pitch"), ("mm", "deg", "deg"),
                                             strict=True)):
            figures.reference_line(axes[k, 0], tr.t, tr.pose_ref[:, k] * scale[k])
            axes[k, 0].plot(tr.t, tr.pose[:, k] * scale[k], lw=1.0, label="robot")
            axes[k, 0].set_ylabel(f"{name} [{unit}]")
            axes[k, 1].plot(tr.t, (tr.pose[:, k] - tr.pose_ref[:, k]) * scale[k], lw=0.8)
            axes[k, 1].set_ylabel(f"{name} error [{unit}]")
        figures.legend_above(axes[0, 0], ncols=2)
        axes[-1, 0].set_xlabel("time [s]")
        axes[-1, 1].set_xlabel("time [s]")
        fig.suptitle(f"Heave, roll and pitch: reference and response ({LABELS[result.policy]})")
        return figures.save(fig, path)


def plot_fig10(panels: list[tuple[str, dict]], path: Path) -> Path:
    """Fig. 10 panels ``(title, data of paper_runs.fig10)``: RMS error [mm] against frequency
    [Hz]; points whose reference the drives cannot follow (peak current or bus voltage
    exceeded) hollow, the fitted lines over the feasible points only."""
    with figures.style():
        fig, axes = figures.subplots(1, len(panels), figsize=(6.2 * len(panels), 5.6),
                                     squeeze=False)
        _fig10_panels(axes[0], panels)
        fig.suptitle("Fig. 10: RMS error against heave-sine frequency (paper: a PID slope "
                     "twice Paden-Panja's)")
        return figures.save(fig, path)


def _fig10_panels(axes: Any, panels: list[tuple[str, dict]]) -> None:
    for ax, (title, d) in zip(axes, panels, strict=True):
        f = np.array(d["frequency_hz"])
        ok = np.array(d["feasible"], dtype=bool)
        for name, col in (("pid", figures.SERIES[0]), ("paden_panja", figures.SERIES[1])):
            rms = np.array(d[name]["rms_m"]) * 1e3
            ax.plot(f[ok], rms[ok], "o", color=col, label=LABELS[name])
            if (~ok).any():
                ax.plot(f[~ok], rms[~ok], "o", mfc="none", color=col,
                        label=f"{LABELS[name]}: beyond the drives")
            slope = d[name]["feasible_slope_m_per_hz"]
            if np.isfinite(slope):
                ax.plot(f[ok], (d[name]["feasible_intercept_m"] + slope * f[ok]) * 1e3, "-",
                        color=col, lw=0.8, label=f"slope {slope * 1e3:.2f} mm/Hz (feasible)")
        ratio = d["feasible_slope_ratio"]
        ax.set_xlabel("heave sine frequency [Hz]")
        ax.set_ylabel("RMS slider error [mm]")
        ax.set_title(f"{title}\nslope ratio PID / Paden-Panja: {ratio:.1f} over "
                     f"{int(ok.sum())} feasible points ({d['slope_ratio']:.1f} over all 10)")
        figures.legend_below(ax, ncols=2)


@dataclass(frozen=True)
class PaperFigures:
    """The page's figure files: Figs. 7 (task space), 8 (point to point), 9 (tracking) and 10
    (error against frequency)."""

    fig7: Path
    fig8: Path
    fig9: Path
    fig10: Path


def draw_all(runs: PaperRuns, out: Path) -> PaperFigures:
    """Draw Figs. 7-10 of ``runs`` into the folder ``out``."""
    bus = runs.params.amplifier_bus_voltage
    large = runs.largest_amplitude
    f8 = plot_joints(runs.table5, out / "fig8_point_to_point.png",
                     "Fig. 8: point to point (reference dashed)")
    f9 = plot_joints(runs.table6 + [runs.printed], out / "fig9_tracking.png",
                     "Fig. 9: tracking (reference dashed)")
    f7 = plot_task(next(r for r in runs.table6 if r.policy == "paden_panja"),
                   out / "fig7_task_space.png")
    f10 = plot_fig10([(f"{1e3 * runs.fig10['amplitude_m']:.0f} mm sines, {bus:.0f} V bus",
                       runs.fig10),
                      (f"{1e3 * large:.0f} mm sines, {bus:.0f} V bus", runs.sweep[large]),
                      (f"{1e3 * large:.0f} mm sines, {MAINS_230_BUS_VOLTAGE:.0f} V bus "
                       "(230 V mains)", runs.mains)], out / "fig10_frequency.png")
    return PaperFigures(f7, f8, f9, f10)


__all__ = ["PaperFigures", "draw_all", "plot_fig10", "plot_joints", "plot_task"]
