"""Validation of an identified model on a run the fit did not see: predicted against measured
voltage."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from prs3_env.identification.fit import IdentificationData
from prs3_env.robot.dynamics import DynamicModel


@dataclass(frozen=True)
class Validation:
    """Predicted against measured voltage on a run the fit did not see."""

    t: NDArray
    measured: NDArray       # V, filtered like the fit's forces
    predicted: NDArray      # V
    rms_error: NDArray      # V per axis, all samples
    relative_rms_error: float  # RMS error / RMS of the measured voltage, all samples and axes
    relative_rms_error_moving: float  # the same on the samples a fit would use (no reversals)

    def plot(self, path: str | Path) -> Path:
        """Measured and predicted voltages per slider, and their difference under them: PNG
        at ``path``, PDF and SVG beside it (:mod:`prs3_env.figures`)."""
        from prs3_env import figures

        with figures.style():
            fig, axes = figures.subplots(4, 1, figsize=(9, 8.5), sharex=True)
            for i in range(3):
                axes[i].plot(self.t, self.measured[:, i], label="measured (filtered)", lw=1.2)
                axes[i].plot(self.t, self.predicted[:, i], "--", label="identified model",
                             lw=1.0)
                axes[i].set_ylabel(f"slider {i} [V]")
                axes[3].plot(self.t, self.predicted[:, i] - self.measured[:, i], lw=0.8,
                             label=f"slider {i}")
            axes[3].set_ylabel("model - measured [V]")
            figures.legend_right(axes[0])
            figures.legend_right(axes[3])
            axes[0].set_title(f"Validation: RMS error {100 * self.relative_rms_error:.2f} % of "
                              "the measured voltage's RMS "
                              f"({100 * self.relative_rms_error_moving:.2f} % away from "
                              "velocity reversals)")
            axes[-1].set_xlabel("time [s]")
            return figures.save(fig, path)


def validate(model: DynamicModel, data: IdentificationData) -> Validation:
    """Voltage the model predicts from the measured motion, against the applied voltage (both
    through the same low-pass; prepare ``data`` with the model's own base parameters)."""
    return compare(model.force_to_volts(data.regressor @ model.values), data)


def compare(predicted: NDArray, data: IdentificationData) -> Validation:
    """A prediction of the voltages [V] (N, 3) of ``data``'s samples against the applied ones."""
    err = predicted - data.volts
    rms = np.sqrt(np.mean(err**2, axis=0))
    rel = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(data.volts**2)))
    m = data.mask
    rel_moving = float(np.sqrt(np.mean(err[m] ** 2)) / np.sqrt(np.mean(data.volts[m] ** 2)))
    return Validation(data.t, data.volts, predicted, rms, rel, rel_moving)
