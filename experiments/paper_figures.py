"""The figures of ``make paper`` (``experiments/paper.py``): Figs. 7-10 as PNG.

Each function draws measured data it is given (episode results, or the dicts of
``experiments/paper_runs.py``) and returns the file's path; :func:`draw_all` draws every figure
of the page from its runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.harness import EpisodeResult
from experiments.paper_runs import LABELS, MAINS_230_BUS_VOLTAGE, PaperRuns


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_joints(results: list[EpisodeResult], path: Path, title: str) -> Path:
    """Figs. 8 and 9: slider positions [m] and control actions [V] against time, per law."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    ref = results[0].trace
    assert ref is not None  # the paper's episodes keep their traces
    colors = ["tab:red", "k", "tab:blue", "tab:orange"]
    for i in range(3):
        axes[0, i].plot(ref.t, ref.q_ref[:, i], "g", lw=2.5, label="reference")
        for r, col in zip(results, colors, strict=False):
            tr = r.trace
            assert tr is not None
            axes[0, i].plot(tr.t, tr.q_measured[:, i], color=col, lw=1.0,
                            label=LABELS.get(r.policy, r.policy))
            axes[1, i].plot(tr.t, tr.volts[:, i], color=col, lw=0.8)
        axes[0, i].set_title(("q1", "q6", "q8")[i])
        axes[0, i].set_ylabel("slider position [m]")
        axes[1, i].set_ylabel("control action [V]")
        axes[1, i].set_xlabel("time [s]")
        for ax in axes[:, i]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=75)
    plt.close(fig)
    return path


def plot_task(result: EpisodeResult, path: Path) -> Path:
    """Fig. 7: heave [mm], roll and pitch [deg], reference and response."""
    plt = _pyplot()
    tr = result.trace
    assert tr is not None  # the paper's episodes keep their traces
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    scale = (1e3, np.degrees(1.0), np.degrees(1.0))
    for k, (ax, name, unit) in enumerate(zip(axes, ("heave", "roll", "pitch"),
                                             ("mm", "deg", "deg"), strict=True)):
        ax.plot(tr.t, tr.pose_ref[:, k] * scale[k], "g", lw=2.5, label="reference")
        ax.plot(tr.t, tr.pose[:, k] * scale[k], "b", lw=1.0, label="robot")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Heave, roll and pitch: reference and response ({LABELS[result.policy]})")
    fig.tight_layout()
    fig.savefig(path, dpi=75)
    plt.close(fig)
    return path


def plot_fig10(panels: list[tuple[str, dict]], path: Path) -> Path:
    """Fig. 10 panels ``(title, data of paper_runs.fig10)``: RMS error [mm] against frequency
    [Hz]; points whose reference the drives cannot follow (peak current or bus voltage
    exceeded) hollow, the fitted lines over the feasible points only."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.6), squeeze=False)
    for ax, (title, d) in zip(axes[0], panels, strict=True):
        f = np.array(d["frequency_hz"])
        ok = np.array(d["feasible"], dtype=bool)
        for name, col in (("pid", "k"), ("paden_panja", "tab:red")):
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
                     f"{int(ok.sum())} feasible points ({d['slope_ratio']:.1f} over all 10)",
                     fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Fig. 10: RMS error against heave-sine frequency (paper: a PID slope twice "
                 "Paden-Panja's)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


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
                     "Fig. 8: point to point (reference green)")
    f9 = plot_joints(runs.table6 + [runs.printed], out / "fig9_tracking.png",
                     "Fig. 9: tracking (reference green)")
    f7 = plot_task(next(r for r in runs.table6 if r.policy == "paden_panja"),
                   out / "fig7_task_space.png")
    f10 = plot_fig10([(f"{1e3 * runs.fig10['amplitude_m']:.0f} mm sines, {bus:.0f} V bus",
                       runs.fig10),
                      (f"{1e3 * large:.0f} mm sines, {bus:.0f} V bus", runs.sweep[large]),
                      (f"{1e3 * large:.0f} mm sines, {MAINS_230_BUS_VOLTAGE:.0f} V bus "
                       "(230 V mains)", runs.mains)], out / "fig10_frequency.png")
    return PaperFigures(f7, f8, f9, f10)


__all__ = ["PaperFigures", "draw_all", "plot_fig10", "plot_joints", "plot_task"]
