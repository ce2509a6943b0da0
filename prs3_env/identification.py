"""Identification of the dynamic model's base parameters from recorded runs (paper, eq. 12).

The pipeline, the same for the virtual and the real robot:

1. an excitation: a finite Fourier series in task space about the home pose, faded in and out so
   that it starts and ends at rest, scaled into the workspace and chosen (random search over
   the coefficients) for the conditioning of the stacked base regressor;
2. a run under a tracking loop, recorded as the hardware records it: encoder counts and DAC
   codes every 10 ms (:class:`~prs3_env.run_log.RunLog`);
3. zero-phase filtered differentiation of the encoder positions, the same low-pass on the
   forces (slider force = ``force_per_volt`` x DAC voltage, the amplifier's calibrated gain);
   samples near zero velocity (where Coulomb friction is undetermined) and with a saturated
   amplifier are left out;
4. ordinary, then weighted (per-axis residual variance) least squares on the base regressor,
   with each parameter's standard deviation and the regressor's condition number;
5. validation on another run: predicted against measured voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from prs3_env import sensors
from prs3_env.dynamics import BaseParameters, DynamicModel, base_parameters, robot_hash
from prs3_env.observation import VelocityEstimator
from prs3_env.params import RobotParams
from prs3_env.plant import Plant
from prs3_env.references import Reference, sample_reference
from prs3_env.run_log import RunLog, differentiate, trim


class IdentificationError(ValueError):
    """The data cannot identify the model (too short, rank-deficient, bad log, ...)."""


# --- excitation ---------------------------------------------------------------------------------

def _fade(t: NDArray, duration: float, ramp: float) -> tuple[NDArray, NDArray, NDArray]:
    """Envelope rising from 0 to 1 over ``ramp`` s and back over the last ``ramp`` s (quintic),
    with its first and second derivatives."""
    def quintic(u):
        u = np.clip(u, 0.0, 1.0)
        return (10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4,
                60 * u - 180 * u**2 + 120 * u**3)

    s1, d1, dd1 = quintic(t / ramp)
    s2, d2, dd2 = quintic((duration - t) / ramp)
    e = s1 * s2
    de = d1 / ramp * s2 - s1 * d2 / ramp
    dde = dd1 / ramp**2 * s2 - 2 * d1 * d2 / ramp**2 + s1 * dd2 / ramp**2
    return e, de, dde


@dataclass(frozen=True)
class FourierExcitation(Reference):
    """Task-space excitation ``x(t) = c + e(t) sum_k (a_jk sin(2 pi k f t) + b_jk cos(...))``.

    center: pose (z [m], roll [rad], pitch [rad]); base_frequency f [Hz]; sin_coeffs,
    cos_coeffs: (3, K) amplitudes [m, rad, rad] of harmonics 1..K per coordinate; duration [s];
    ramp [s]: quintic fade-in and fade-out of the envelope e(t), so the motion starts and ends
    at rest at the centre.
    """

    center: tuple[float, float, float]
    base_frequency: float
    sin_coeffs: tuple[tuple[float, ...], ...]
    cos_coeffs: tuple[tuple[float, ...], ...]
    duration: float
    ramp: float = 1.0

    def __post_init__(self) -> None:
        a, b = np.asarray(self.sin_coeffs, float), np.asarray(self.cos_coeffs, float)
        if a.ndim != 2 or a.shape[0] != 3 or a.shape != b.shape:
            raise ValueError("FourierExcitation coefficients must both have shape (3, K)")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("FourierExcitation coefficients must be finite")
        if not (self.base_frequency > 0 and self.duration > 2 * self.ramp > 0):
            raise ValueError("FourierExcitation needs base_frequency > 0 and "
                             "duration > 2 ramp > 0")

    def evaluate(self, t: ArrayLike):
        ts, scalar = self._times(t)
        a = np.asarray(self.sin_coeffs, float)
        b = np.asarray(self.cos_coeffs, float)
        k = np.arange(1, a.shape[1] + 1)
        w = 2 * math.pi * self.base_frequency * k                      # (K,)
        ph = ts[:, None] * w[None, :]                                   # (N, K)
        s, c = np.sin(ph), np.cos(ph)
        d = s @ a.T + c @ b.T                                           # (N, 3)
        dd = (c * w) @ a.T - (s * w) @ b.T
        ddd = -(s * w**2) @ a.T - (c * w**2) @ b.T
        e, de, dde = (x[:, None] for x in _fade(ts, self.duration, self.ramp))
        pose = np.asarray(self.center) + e * d
        vel = de * d + e * dd
        acc = dde * d + 2 * de * dd + e * ddd
        return self._shaped(scalar, pose, vel, acc)


def design_excitation(params: RobotParams, duration: float = 30.0, base_frequency: float = 0.1,
                      harmonics: int = 15, candidates: int = 30, seed: int = 0,
                      amplitude: tuple[float, float, float] = (0.06, 0.2, 0.2),
                      base: BaseParameters | None = None) -> tuple[FourierExcitation, float]:
    """An excitation chosen for the conditioning of the stacked base regressor.

    ``candidates`` random coefficient sets (harmonic amplitudes falling as 1/k), each scaled
    so that its peak deviation per coordinate is ``amplitude`` [m, rad, rad] and kept only if
    the whole motion stays inside the workspace; the one with the smallest condition number of
    the column-normalised base regressor (sampled at 10 Hz, velocities and accelerations of the
    reference) wins. Returns the excitation and that condition number.
    """
    base = base or base_parameters(params)
    rng = np.random.default_rng(seed)
    home = tuple(params.home_pose)
    times = np.arange(0.0, duration, 0.01)
    coarse = times[::10]
    best, best_cond = None, math.inf
    for _ in range(candidates):
        a = rng.normal(size=(3, harmonics)) / np.arange(1, harmonics + 1)
        b = rng.normal(size=(3, harmonics)) / np.arange(1, harmonics + 1)
        raw = FourierExcitation(home, base_frequency, tuple(map(tuple, a)), tuple(map(tuple, b)),
                                duration)
        peak = np.max(np.abs(raw.evaluate(times)[0] - np.asarray(home)), axis=0)
        scale = np.asarray(amplitude) / np.maximum(peak, 1e-12)
        exc = FourierExcitation(home, base_frequency, tuple(map(tuple, a * scale[:, None])),
                                tuple(map(tuple, b * scale[:, None])), duration)
        try:
            samples = sample_reference(params, exc, coarse)
        except ValueError:
            continue
        cond = regressor_condition(params, base, samples.q, samples.qd, samples.qdd)
        if cond < best_cond:
            best, best_cond = exc, cond
    if best is None:
        raise IdentificationError(f"no excitation candidate stayed inside the workspace with "
                                  f"amplitude {amplitude}: lower it")
    return best, best_cond


def regressor_condition(params: RobotParams, base: BaseParameters, q: NDArray, qd: NDArray,
                        qdd: NDArray) -> float:
    """Condition number of the column-normalised stacked base regressor."""
    from prs3_env.dynamics import regressor

    w = base.reduce(regressor(params, q, qd, qdd)).reshape(-1, base.rank)
    norms = np.linalg.norm(w, axis=0)
    if np.any(norms == 0.0):
        return math.inf
    return float(np.linalg.cond(w / norms))


# --- running an excitation on the virtual robot -------------------------------------------------

def record_run(params: RobotParams, reference: Reference, plant_params: RobotParams | None = None,
               description: str = "", noise_counts: float = 0.0, seed: int = 0,
               bandwidth: float = 30.0) -> RunLog:
    """Run a reference on the simulated robot under a tracking loop; log what the cards see.

    The loop is what the real robot would run: encoder counts -> positions -> filtered-difference
    velocities -> feed-forward from the robot file's nominal model at the reference
    (``DynamicModel.from_params(params)``) plus joint PD (bandwidth ``bandwidth`` rad/s,
    critically damped on the slider's effective mass) -> 12-bit DAC. The plant is
    ``plant_params`` (default ``params``): a different robot file plays "the real robot whose
    true parameters we do not know". ``noise_counts``: encoder noise (std, counts).
    """
    truth = plant_params or params
    plant = Plant(truth)
    dt = params.control_period
    n = int(math.floor(reference.duration / dt + 1e-9))
    samples = sample_reference(params, reference, np.arange(n + 1) * dt)
    nominal = DynamicModel.from_params(params)
    ff = nominal.force_to_volts(nominal.inverse_dynamics(samples.q, samples.qd, samples.qdd))
    m_eff = params.reflected_inertia + params.carriage_mass + params.rod_mass \
        + params.platform_mass / 3.0
    kp = m_eff * bandwidth**2 / params.force_per_volt
    kd = max(2.0 * bandwidth * m_eff - params.viscous_friction, 0.0) / params.force_per_volt
    rng = np.random.default_rng(seed)
    plant.reset(samples.pose[0])
    q_offset = plant.q
    est = VelocityEstimator(dt)

    def read() -> NDArray:
        q = plant.q
        if noise_counts:
            q = q + rng.normal(0.0, noise_counts, 3) * params.encoder_resolution
        return sensors.position_to_counts(params, q, q_offset)

    counts = [read()]
    q_meas = sensors.counts_to_position(params, counts[0], q_offset)
    est.reset(q_meas)
    codes = []
    qd_est = np.zeros(3)
    for k in range(n):
        volts = ff[k] - kp * (q_meas - samples.q[k]) - kd * (qd_est - samples.qd[k])
        code = sensors.volts_to_dac_code(params, volts)
        codes.append(code)
        plant.step(sensors.dac_output(params, volts))
        counts.append(read())
        q_meas = sensors.counts_to_position(params, counts[-1], q_offset)
        qd_est = est.update(q_meas)
    codes.append(codes[-1])  # the last row's codes: held after the run (not used)
    return RunLog.from_signals(params, q_offset, np.array(counts), np.array(codes),
                               robot_hash(params), "simulation", description,
                               extra={"plant_robot_hash": robot_hash(truth),
                                      "encoder_noise_counts": float(noise_counts)})


# --- least squares ------------------------------------------------------------------------------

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
    The DAC voltage held over [t_k, t_{k+1}) is placed at t_k + period/2; averaging each pair of
    neighbours puts it at the sample times. ``edge`` seconds at both ends are dropped (filter
    transients); samples with a slider slower than ``min_speed`` [m/s] (stiction: the friction
    force is undetermined there), within ``reversal_guard`` seconds (default 1.5 / cutoff) of a
    slider's velocity reversal (where the real friction step and the model's ``sign(qd)`` step,
    both smeared by the filter, do not coincide) or near a saturated amplifier are masked out.
    """
    from prs3_env.dynamics import regressor

    log.check_period(params.control_period)
    log.require_duration(min_duration)
    if log.robot_hash != robot_hash(params):
        raise IdentificationError("the log was recorded with another robot file (hash "
                                  f"{log.robot_hash[:12]}... differs from "
                                  f"{robot_hash(params)[:12]}...): geometry and drive "
                                  "constants must match")
    dt = log.period
    q, qd, qdd = differentiate(log.positions(), dt, cutoff_hz)
    volts = log.voltages()
    v_mid = volts.copy()
    v_mid[1:] = 0.5 * (volts[1:] + volts[:-1])                       # at the sample times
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
                  prior: NDArray | None = None) -> IdentificationResult:
    """OLS, then WLS (axes weighted by their OLS residual variance) on the base regressor,
    keeping only the relevant parameters, as the paper's methodology does.

    Some base parameters act too little on the forces to be identified ("small or even
    insignificant contributions ... prone to noise", paper sec. 2.4). Repeatedly, the parameter
    with the largest relative standard deviation ``std / |value|`` is fixed at its ``prior``
    value (default: the robot file's, ``base.of(standard_parameters(params))``) and the rest
    re-fitted, until every identified one has ``std / |value| <= relevance``.
    """
    from prs3_env.dynamics import standard_parameters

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
    free = np.ones(base.rank, dtype=bool)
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
    meta = {"robot_hash": robot_hash(params), "condition_number": cond,
            "samples_used": int(len(idx)), "relevance": relevance,
            "identified": [n for n, f in zip(base.names, free, strict=True) if f],
            "fixed_at_prior": [n for n, f in zip(base.names, free, strict=True) if not f]}
    model = DynamicModel(params, base, values, std, source="identified", metadata=meta)
    return IdentificationResult(model, values, std, ols, cond,
                                np.sqrt(np.mean(residual**2, axis=0)), int(len(idx)), meta)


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
        """PNG of measured and predicted voltages per slider."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        for i, ax in enumerate(axes):
            ax.plot(self.t, self.measured[:, i], label="measured (filtered)", lw=1.2)
            ax.plot(self.t, self.predicted[:, i], "--", label="identified model", lw=1.0)
            ax.set_ylabel(f"slider {i} [V]")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right")
        axes[0].set_title(f"Validation: RMS error {100 * self.relative_rms_error:.2f} % of the "
                          f"measured voltage's RMS ({100 * self.relative_rms_error_moving:.2f} %"
                          " away from velocity reversals)", fontsize=10)
        axes[-1].set_xlabel("time [s]")
        fig.tight_layout()
        path = Path(path)
        fig.savefig(path, dpi=80)
        plt.close(fig)
        return path


def validate(model: DynamicModel, data: IdentificationData) -> Validation:
    """Voltage the model predicts from the measured motion, against the applied voltage (both
    through the same low-pass; prepare ``data`` with the model's own base parameters)."""
    pred = model.force_to_volts(data.regressor @ model.values)
    err = pred - data.volts
    rms = np.sqrt(np.mean(err**2, axis=0))
    rel = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(data.volts**2)))
    m = data.mask
    rel_moving = float(np.sqrt(np.mean(err[m] ** 2)) / np.sqrt(np.mean(data.volts[m] ** 2)))
    return Validation(data.t, data.volts, pred, rms, rel, rel_moving)


def identify(params: RobotParams, log: RunLog, base: BaseParameters | None = None,
             cutoff_hz: float = 15.0) -> IdentificationResult:
    """Base parameters of the robot from one logged run (see :func:`prepare`)."""
    base = base or base_parameters(params)
    data = prepare(params, log, base, cutoff_hz=cutoff_hz)
    return least_squares(params, base, data)


# --- the whole procedure, as `prs3 identify` runs it ---------------------------------------------

@dataclass(frozen=True)
class IdentificationReport:
    """Everything ``prs3 identify`` produces: the result, the validation and the logs."""

    result: IdentificationResult
    validation: Validation
    log: RunLog
    validation_log: RunLog
    truth: NDArray | None  # base parameters of the simulated plant, when known

    def table(self) -> str:
        """Markdown table: base parameter, identified value, std, truth (if known), status."""
        base = self.result.model.base
        lines = ["| base parameter | unit | identified | std | truth | error |",
                 "| --- | --- | --- | --- | --- | --- |"]
        fixed = set(self.result.metadata.get("fixed_at_prior", []))
        for i, (name, unit) in enumerate(zip(base.names, base.units, strict=True)):
            v, s = self.result.values[i], self.result.std[i]
            truth = "" if self.truth is None else f"{self.truth[i]:.6g}"
            if name in fixed:
                std_txt, err = "fixed (not relevant)", ""
            else:
                std_txt = f"{s:.3g} ({100 * s / abs(v):.2f} %)"
                err = "" if self.truth is None else \
                    f"{100 * (v - self.truth[i]) / abs(self.truth[i]):+.2f} %"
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
                       candidates: int = 20) -> IdentificationReport:
    """Identify the robot ``params`` from a log, or from runs on the virtual robot.

    Without ``log``: design an excitation (``seed``), run it on the simulated robot
    (``plant_params``, default ``params``) and identify; validate on a second excitation run
    (``seed + 1``). With ``log``: identify from it and validate on ``validation_log``, or on the
    last 30 % of ``log`` held out from the fit.
    """
    base = base_parameters(params)
    truth = None
    if log is None:
        exc, cond = design_excitation(params, duration=duration, candidates=candidates,
                                      seed=seed, amplitude=(0.08, 0.25, 0.25), base=base)
        desc = (f"FourierExcitation seed {seed}: f0 {exc.base_frequency} Hz, "
                f"{len(exc.sin_coeffs[0])} harmonics, {exc.duration} s, design condition "
                f"{cond:.1f}")
        log = record_run(params, exc, plant_params, desc, noise_counts, seed)
        val_exc, _ = design_excitation(params, duration=duration, candidates=3, seed=seed + 1,
                                       amplitude=(0.06, 0.2, 0.2), base=base)
        validation_log = record_run(params, val_exc, plant_params,
                                    f"validation excitation seed {seed + 1}", noise_counts,
                                    seed + 1)
        from prs3_env.dynamics import standard_parameters

        truth = base.of(standard_parameters(plant_params or params))
    elif validation_log is None:
        log, validation_log = hold_out(log)
    result = least_squares(params, base, prepare(params, log, base))
    validation = validate(result.model, prepare(params, validation_log, base))
    meta = dict(result.model.metadata or {})
    meta.update(excitation=log.description, log_source=log.source,
                validation_relative_rms_error=validation.relative_rms_error,
                validation_relative_rms_error_moving=validation.relative_rms_error_moving)
    model = DynamicModel(params, base, result.values, result.std, "identified", meta)
    result = IdentificationResult(model, result.values, result.std, result.ols_values,
                                  result.condition, result.residual_rms, result.samples_used,
                                  meta)
    return IdentificationReport(result, validation, log, validation_log, truth)
