"""The whole identification procedure, as ``prs3 identify`` runs it: excitation, recorded runs
(or the user's logs), fit, validation, report."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from numpy.typing import NDArray

from prs3_env.identification.excitation import design_excitation
from prs3_env.identification.fit import IdentificationResult, least_squares, prepare
from prs3_env.identification.physical import (
    PhysicalFit,
    linear_equivalent,
    physical_fit,
    validate_robot,
)
from prs3_env.identification.recording import record_run
from prs3_env.identification.validation import Validation, validate
from prs3_env.robot.dynamics import DynamicModel, base_parameters
from prs3_env.robot.params import RobotParams
from prs3_env.robot.run_log import RunLog
from prs3_env.sim.mjcf import SimOptions


@dataclass(frozen=True)
class IdentificationReport:
    """Everything ``prs3 identify`` produces: the result, the validation and the logs."""

    result: IdentificationResult
    validation: Validation          # of ``model``
    log: RunLog
    validation_log: RunLog
    truth: NDArray | None  # the simulated plant's base parameters in model units, when known
    model: DynamicModel             # the identified model (base or physical fit)
    physical: PhysicalFit | None = None       # the "model"-structure physical fit, if asked
    robot_fit: PhysicalFit | None = None      # the "drive"-structure fit (a robot file)
    robot_validation: Validation | None = None  # of ``robot_fit`` on the validation run

    def table(self) -> str:
        """Markdown table: base parameter, identified value, std, truth (if known), status.

        The truth is the simulated robot's in the model's units (its screw's losses and
        force scales folded as :func:`~prs3_env.identification.physical.linear_equivalent`
        does)."""
        base = self.model.base
        lines = ["| base parameter | unit | identified | std | truth | error |",
                 "| --- | --- | --- | --- | --- | --- |"]
        fixed = set() if self.physical else set(self.result.metadata.get("fixed_at_prior", []))
        known = [math.nan] * base.rank if self.truth is None else list(self.truth)
        stds = [math.nan] * base.rank if self.model.std is None else list(self.model.std)
        for i, (name, unit) in enumerate(zip(base.names, base.units, strict=True)):
            v, s = self.model.values[i], stds[i]
            truth = "" if self.truth is None else f"{known[i]:.6g}"
            if name in fixed:
                std_txt, err = "fixed (not relevant)", ""
            else:
                std_txt = "physical fit" if math.isnan(s) else \
                    f"{s:.3g} ({100 * s / abs(v):.2f} %)"
                err = "" if self.truth is None else \
                    f"{100 * (v - known[i]) / abs(known[i]):+.2f} %"
            lines.append(f"| `{name}` | {unit} | {v:.6g} | {std_txt} | {truth} | {err} |")
        return "\n".join(lines)


def hold_out(log: RunLog, fraction: float = 0.3) -> tuple[RunLog, RunLog]:
    """Split a log in time: the first part to fit, the last ``fraction`` to validate."""
    n = log.n_samples
    cut = int(round(n * (1.0 - fraction)))
    parts = []
    for a, b in ((0, cut), (cut, n)):
        parts.append(RunLog(period=log.period, counts=log.counts[a:b],
                            dac_codes=log.dac_codes[a:b], q_offset=log.q_offset,
                            encoder_resolution=log.encoder_resolution, dac_lsb=log.dac_lsb,
                            dac_bits=log.dac_bits, robot_hash=log.robot_hash, source=log.source,
                            description=f"{log.description} [samples {a}-{b - 1}]",
                            extra=dict(log.extra)))
    return parts[0], parts[1]


def run_identification(params: RobotParams, log: RunLog | None = None,
                       validation_log: RunLog | None = None,
                       plant_params: RobotParams | None = None, seed: int = 0,
                       noise_counts: float = 0.0, duration: float = 30.0,
                       candidates: int = 20, compute_delay: float | None = None,
                       sim_options: SimOptions | None = None, physical: bool = False,
                       fit_robot: bool = False,
                       on_step: Callable[[str], None] | None = None) -> IdentificationReport:
    """Identify the robot ``params`` from a log, or from runs on the virtual robot.

    Without ``log``: design an excitation (``seed``), run it on the simulated robot
    (``plant_params``, default ``params``; ``compute_delay`` and ``sim_options`` as in
    :func:`~prs3_env.identification.recording.record_run`) and identify; validate on a second
    excitation run (``seed + 1``). With ``log``: identify from it and validate on
    ``validation_log``, or on the last 30 % of ``log`` held out from the fit.

    The report's model is the base-parameter fit's, or with ``physical`` the physically
    consistent fit's (:mod:`~prs3_env.identification.physical`, ``structure="model"``);
    ``fit_robot`` adds the ``"drive"``-structure fit: an identified robot file. ``on_step``:
    told of each step as it begins (one line each: the design, the runs, the fits).
    """
    def step(text: str) -> None:
        if on_step is not None:
            on_step(text)

    base = base_parameters(params)
    truth = None
    if log is None:
        step(f"designing the excitation ({candidates} candidates, {duration:g} s)")
        exc, cond = design_excitation(params, duration=duration, candidates=candidates,
                                      seed=seed, amplitude=(0.08, 0.25, 0.25), base=base)
        desc = (f"FourierExcitation seed {seed}: f0 {exc.base_frequency} Hz, "
                f"{len(exc.sin_coeffs[0])} harmonics, {exc.duration} s, design condition "
                f"{cond:.1f}")
        step(f"running it on the virtual robot ({duration:g} s simulated)")
        log = record_run(params, exc, plant_params, desc, noise_counts, seed,
                         compute_delay=compute_delay, sim_options=sim_options)
        step(f"designing and running the validation excitation ({duration:g} s)")
        val_exc, _ = design_excitation(params, duration=duration, candidates=3, seed=seed + 1,
                                       amplitude=(0.06, 0.2, 0.2), base=base)
        validation_log = record_run(params, val_exc, plant_params,
                                    f"validation excitation seed {seed + 1}", noise_counts,
                                    seed + 1, compute_delay=compute_delay,
                                    sim_options=sim_options)
        truth = base.of(linear_equivalent(plant_params or params, params))
    elif validation_log is None:
        log, validation_log = hold_out(log)
    step("fitting the base parameters (least squares)")
    data = prepare(params, log, base)
    val_data = prepare(params, validation_log, base)
    result = least_squares(params, base, data)
    if physical:
        step("fitting the robot file's values (physically consistent)")
    phys = physical_fit(params, data, base, "model") if physical else None
    if fit_robot:
        step("fitting the simulator's drive (the identified robot file)")
    robot_fit = physical_fit(params, data, base, "drive") if fit_robot else None
    fitted = result.model if phys is None else phys.model(base, params)
    validation = validate(fitted, val_data)
    meta = dict(fitted.metadata or {})
    if phys is not None:
        meta.update(condition_number=result.condition, fixed_at_prior=[])
    meta.update(excitation=log.description, log_source=log.source,
                validation_relative_rms_error=validation.relative_rms_error,
                validation_relative_rms_error_moving=validation.relative_rms_error_moving)
    source = "identified" if phys is None else "identified (physical)"
    model = DynamicModel(params, base, fitted.values, fitted.std, source, meta)
    result = IdentificationResult(result.model if phys is None else model, result.values,
                                  result.std, result.ols_values, result.condition,
                                  result.residual_rms, result.samples_used,
                                  meta if phys is None else result.metadata)
    robot_validation = None if robot_fit is None else validate_robot(robot_fit, params,
                                                                     val_data)
    return IdentificationReport(result, validation, log, validation_log, truth, model, phys,
                                robot_fit, robot_validation)
