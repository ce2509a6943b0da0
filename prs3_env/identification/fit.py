"""Least squares on the base regressor: from a run log to identified base parameters.

:func:`prepare` turns a log into filtered motion, base regressor and forces (zero-phase
differentiation, "parallel filtering", masking of samples at rest, near velocity reversals and
near saturation); :func:`least_squares` fits OLS then WLS and keeps only the relevant
parameters, as the paper's methodology does; :func:`identify` does both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from prs3_env.identification.errors import IdentificationError
from prs3_env.identification.signals import differentiate, trim
from prs3_env.robot.dynamics import (
    BaseParameters,
    DynamicModel,
    base_parameters,
    regressor,
    standard_parameters,
)
from prs3_env.robot.params import RobotParams
from prs3_env.robot.run_log import RunLog


@dataclass(frozen=True)
class IdentificationData:
    """Samples of a run ready for the regression (SI units, times in s).

    ``regressor`` (N, 3, n_base) and ``force`` (N, 3) went through the same zero-phase
    low-pass ("parallel filtering"): as the parameters are constant,
    ``filter(K Phi) = filter(K) Phi`` holds exactly, even across the Coulomb-friction steps at
    velocity reversals, which a filtered force paired with an unfiltered regressor would smear.
    """

    t: NDArray
    q: NDArray
    qd: NDArray
    qdd: NDArray
    regressor: NDArray
    force: NDArray
    volts: NDArray
    mask: NDArray  # samples used (moving, not saturated)


def prepare(params: RobotParams, log: RunLog, base: BaseParameters, cutoff_hz: float = 15.0,
            edge: float = 1.0, min_speed: float = 0.005, reversal_guard: float | None = None,
            min_duration: float = 5.0) -> IdentificationData:
    """Filtered motion, base regressor and forces of a log, ready for least squares.

    Positions from the encoder counts are differentiated with a zero-phase low-pass at
    ``cutoff_hz``; the base regressor is evaluated on them and low-passed again with the force.
    The DAC voltage of row k is written a computation delay d after the sample t_k (the log's
    ``extra["dac_delay_s"]``, 0 if absent) and held for a period: its centre is at
    ``t_k + d + period/2``. Interpolating between neighbouring centres puts the voltage at the
    sample times: ``v(t_k) = (1 - a) V_{k-1} + a V_k`` with ``a = 1/2 - d/period``. ``edge``
    seconds at both ends are dropped (filter transients); samples with a slider slower than
    ``min_speed`` [m/s] (stiction: the friction force is undetermined there), within
    ``reversal_guard`` seconds (default 1.5 / cutoff) of a slider's velocity reversal (where
    the real friction step and the model's ``sign(qd)`` step, both smeared by the filter, do
    not coincide) or near a saturated amplifier are masked out.
    """
    log.check_period(params.control_period)
    log.require_duration(min_duration)
    if log.robot_hash != params.file_hash():
        raise IdentificationError("the log was recorded with another robot file (hash "
                                  f"{log.robot_hash[:12]}... differs from "
                                  f"{params.file_hash()[:12]}...): geometry and drive "
                                  "constants must match")
    dt = log.period
    q, qd, qdd = differentiate(log.positions(), dt, cutoff_hz)
    volts = log.voltages()
    delay = float(log.extra.get("dac_delay_s", 0.0))
    if not 0.0 <= delay < dt:
        raise IdentificationError(f"the log's DAC delay {delay} s must lie in [0, {dt}) s")
    weight = 0.5 - delay / dt
    v_mid = volts.copy()
    v_mid[1:] = (1.0 - weight) * volts[:-1] + weight * volts[1:]     # at the sample times
    sos = signal.butter(4, cutoff_hz, output="sos", fs=1.0 / dt)
    v_filt = signal.sosfiltfilt(sos, v_mid, axis=0)
    force = v_filt * params.force_per_volt
    k_base = base.reduce(regressor(params, q, qd, qdd))
    k_filt = signal.sosfiltfilt(sos, k_base, axis=0)
    limit = params.amplifier_peak_current / params.amplifier_gain
    saturated = np.any(np.abs(volts) >= min(limit, params.dac_range) - params.dac_lsb, axis=1)
    sat_near = np.convolve(saturated.astype(float), np.ones(21), "same") > 0
    t, q, qd, qdd, k_filt, force, v_filt, sat_near = trim(
        log.times, q, qd, qdd, k_filt, force, v_filt, sat_near, period=dt, edge=edge)
    guard = round((1.5 / cutoff_hz if reversal_guard is None else reversal_guard) / dt)
    reversal = np.zeros(len(t), dtype=bool)
    for i in range(3):
        flips = np.flatnonzero(np.diff(np.sign(qd[:, i])) != 0)
        for f in flips:
            reversal[max(f - guard, 0):f + guard + 2] = True
    mask = np.all(np.abs(qd) > min_speed, axis=1) & ~sat_near & ~reversal
    return IdentificationData(t, q, qd, qdd, k_filt, force, v_filt, mask)


@dataclass(frozen=True)
class IdentificationResult:
    """Identified base parameters, their standard deviations and the fit's figures."""

    model: DynamicModel
    values: NDArray
    std: NDArray
    ols_values: NDArray
    condition: float
    residual_rms: NDArray            # N, per axis, after WLS
    samples_used: int
    metadata: dict = field(default_factory=dict)


def least_squares(params: RobotParams, base: BaseParameters, data: IdentificationData,
                  max_condition: float = 1e4, relevance: float = 0.05,
                  prior: NDArray | None = None,
                  held: tuple[str, ...] = ()) -> IdentificationResult:
    """OLS, then WLS (axes weighted by their OLS residual variance) on the base regressor,
    keeping only the relevant parameters, as the paper's methodology does.

    Some base parameters act too little on the forces to be identified ("small or even
    insignificant contributions ... prone to noise", paper sec. 2.4). Repeatedly, the parameter
    with the largest relative standard deviation ``std / |value|`` is fixed at its ``prior``
    value (default: the robot file's, ``base.of(standard_parameters(params))``) and the rest
    re-fitted, until every identified one has ``std / |value| <= relevance``.

    ``held``: names of base parameters held at their ``prior`` from the start, whatever the
    data say: a model structure without them (e.g. the drive parameters, for a rigid-body
    model such as the paper's Eqs. 11-12, whose fit absorbs what it can of their forces).
    """
    idx = np.flatnonzero(data.mask)
    if len(idx) < 3 * base.rank:
        raise IdentificationError(f"only {len(idx)} usable samples (moving, unsaturated) for "
                                  f"{base.rank} base parameters: record a longer or livelier run")
    w = data.regressor[idx].reshape(-1, base.rank)
    y = data.force[idx].reshape(-1)
    norms = np.linalg.norm(w, axis=0)
    if np.any(norms == 0.0):
        dead = [base.names[i] for i in np.flatnonzero(norms == 0.0)]
        raise IdentificationError(f"the excitation does not excite {dead}: regressor is "
                                  "rank-deficient")
    cond = float(np.linalg.cond(w / norms))
    if not cond < max_condition:
        raise IdentificationError(f"the excitation leaves the base regressor ill-conditioned: "
                                  f"condition number {cond:.3g} > {max_condition:.3g}; use a "
                                  "richer excitation (design_excitation)")
    prior = base.of(standard_parameters(params)) if prior is None else np.asarray(prior, float)
    ols, *_ = np.linalg.lstsq(w, y, rcond=None)
    res = (y - w @ ols).reshape(-1, 3)
    sigma_axis = np.maximum(np.sqrt(np.mean(res**2, axis=0)), 1e-12)
    weights = np.tile(1.0 / sigma_axis, len(idx))
    unknown = sorted(set(held) - set(base.names))
    if unknown:
        raise IdentificationError(f"held names no base parameter: {unknown}; the base "
                                  f"parameters are {list(base.names)}")
    free = np.array([n not in held for n in base.names])
    if not free.any():
        raise IdentificationError("held holds every base parameter: nothing left to fit")
    while True:
        fixed_force = w[:, ~free] @ prior[~free]
        ww = w[:, free] * weights[:, None]
        est, *_ = np.linalg.lstsq(ww, (y - fixed_force) * weights, rcond=None)
        res_w = (y - fixed_force - w[:, free] @ est) * weights
        dof = max(len(y) - int(free.sum()), 1)
        cov = float(res_w @ res_w / dof) * np.linalg.inv(ww.T @ ww)
        std_free = np.sqrt(np.diag(cov))
        rel = std_free / np.maximum(np.abs(est), 1e-300)
        worst = int(np.argmax(rel))
        if rel[worst] <= relevance or free.sum() == 1:
            break
        free[np.flatnonzero(free)[worst]] = False
    values = prior.copy()
    values[free] = est
    std = np.full(base.rank, np.nan)
    std[free] = std_free
    residual = (y - w @ values).reshape(-1, 3)
    meta = {"robot_hash": params.file_hash(), "condition_number": cond,
            "samples_used": int(len(idx)), "relevance": relevance,
            "identified": [n for n, f in zip(base.names, free, strict=True) if f],
            "fixed_at_prior": [n for n, f in zip(base.names, free, strict=True) if not f]}
    if held:
        meta["held"] = list(held)
    model = DynamicModel(params, base, values, std, source="identified", metadata=meta)
    return IdentificationResult(model, values, std, ols, cond,
                                np.sqrt(np.mean(residual**2, axis=0)), int(len(idx)), meta)


def identify(params: RobotParams, log: RunLog, base: BaseParameters | None = None,
             cutoff_hz: float = 15.0) -> IdentificationResult:
    """Base parameters of the robot from one logged run (see :func:`prepare`)."""
    base = base or base_parameters(params)
    data = prepare(params, log, base, cutoff_hz=cutoff_hz)
    return least_squares(params, base, data)



def drive_parameter_names(base: BaseParameters) -> tuple[str, ...]:
    """The base parameters of the drives (reflected rotor inertia, viscous and Coulomb
    friction): what a rigid-body model such as the paper's Eqs. 11-12 does not have."""
    return tuple(n for n in base.names if n.startswith("drive"))


def rigid_body_least_squares(params: RobotParams, base: BaseParameters,
                             data: IdentificationData) -> IdentificationResult:
    """:func:`least_squares` with the model structure of the paper's Eqs. 11-12: rigid bodies
    only, the drive parameters (:func:`drive_parameter_names`) held at zero. The rotor's
    inertia force and the friction stay in the measured forces; the fit puts what it can of
    them into the bodies' parameters (on the as-built logs: a lighter moving mass and a gravity
    about 16 % below the truth's, ``docs/simulation.md``)."""
    held = drive_parameter_names(base)
    prior = base.of(standard_parameters(params))
    prior[[base.names.index(n) for n in held]] = 0.0
    result = least_squares(params, base, data, prior=prior, held=held)
    model = DynamicModel(params, base, result.values, result.std,
                         source="identified (rigid bodies only)", metadata=result.metadata)
    return IdentificationResult(model, result.values, result.std, result.ols_values,
                                result.condition, result.residual_rms, result.samples_used,
                                result.metadata)
