"""How far to trust each identified base parameter: standard deviations that count the residuals'
correlation in time (a moving-block bootstrap over the log), and each parameter's error against
a known truth in those standard deviations.

The least-squares standard deviations of :func:`~prs3_env.identification.fit.least_squares`
assume residuals independent from sample to sample. A model's residuals are not: its structural
errors (the real friction's breakaway, the screw's losses, the geometry it does not know) follow
the motion and stay correlated over many samples, so the formal deviations come out too small
(on the bundled robot as built, some parameters miss the truth by 10 and more of them).
Two estimates that do not assume independence:

* :func:`block_bootstrap_std`: resampling whole blocks of consecutive samples of the one log
  keeps that correlation in each resample (Künsch 1989); it needs no new run, but a structural
  error that the whole log shares stays invisible to it.
* :func:`excitation_spread`: the same identification on several independent excitations (what a
  lab does by recording a few more runs): a structural error weighs differently on each, so
  their spread is the standard deviation of one run's estimate, structure included.

A parameter is *reliable* (:attr:`ParameterReliability.reliable`) when the truth lies within
:data:`RELIABLE_SIGMAS` of the across-excitation deviation and that deviation is at most
:data:`RELIABLE_RELATIVE_STD` of the value (the fit's own relevance threshold).

``python -m prs3_env.identification.reliability`` prints the bundled model's table (about 2 min).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from prs3_env.identification.errors import IdentificationError
from prs3_env.identification.fit import IdentificationData, IdentificationResult
from prs3_env.robot.dynamics import BaseParameters
from prs3_env.robot.params import RobotParams

#: A parameter is *reliable* when the truth lies within this many bootstrap standard
#: deviations of it and its bootstrap deviation is at most :data:`RELIABLE_RELATIVE_STD` of it.
RELIABLE_SIGMAS = 2.0
RELIABLE_RELATIVE_STD = 0.05


def _wls(w: NDArray, y: NDArray, axis_weights: NDArray, free: NDArray, prior: NDArray,
         n_axes: int = 3) -> NDArray:
    """Weighted least squares of the free parameters, the others held at the prior."""
    weights = np.tile(axis_weights, len(y) // n_axes)
    rhs = (y - w[:, ~free] @ prior[~free]) * weights
    est, *_ = np.linalg.lstsq(w[:, free] * weights[:, None], rhs, rcond=None)
    return est


def _block_rows(rng: np.random.Generator, idx: NDArray, n_all: int, length: int) -> NDArray:
    """The used samples (sorted positions ``idx`` among ``n_all``) of blocks of ``length``
    samples with random starts, drawn until there are ``len(idx)`` of them."""
    batches = []
    count = 0
    batch = 2 * int(math.ceil(n_all / length)) + 8
    while count < len(idx):
        starts = rng.integers(0, n_all - length + 1, size=batch)
        first = np.searchsorted(idx, starts)
        sizes = np.searchsorted(idx, starts + length) - first
        ends = np.cumsum(sizes)
        offsets = np.repeat(first - (ends - sizes), sizes) + np.arange(int(ends[-1]))
        batches.append(idx[offsets])
        count += len(offsets)
    return np.concatenate(batches)[:len(idx)]


def block_bootstrap_std(data: IdentificationData, base: BaseParameters,
                        result: IdentificationResult, block_s: float = 2.0,
                        resamples: int = 200, seed: int = 0) -> NDArray[np.float64]:
    """Standard deviations of the identified base parameters by a moving-block bootstrap.

    Blocks of ``block_s`` seconds of the log are drawn with replacement, each bringing the
    samples the fit used within it (``data.mask``), until as many samples as the fit used are
    drawn; the weighted
    fit of :func:`~prs3_env.identification.fit.least_squares` is repeated on each resample
    with the same free parameters, axis weights and held values; the deviations are the
    refits' spread. NaN for parameters held at their prior. Raises ``IdentificationError``
    when the log is shorter than two blocks."""
    if not (math.isfinite(block_s) and block_s > 0.0) or resamples < 2:
        raise ValueError(f"block_s must be a positive time [s] and resamples >= 2, got "
                         f"{block_s!r}, {resamples!r}")
    idx = np.flatnonzero(data.mask)
    n_all = len(data.mask)
    dt = float(np.median(np.diff(data.t)))
    length = max(int(round(block_s / dt)), 1)
    if n_all < 2 * length:
        raise IdentificationError(f"a log of {n_all * dt:.1f} s is shorter than two bootstrap "
                                  f"blocks of {block_s} s: record a longer run or shorten "
                                  "block_s")
    names = base.names
    free = np.array([n in result.metadata["identified"] for n in names])
    prior = result.values.copy()        # held parameters keep the values the fit held them at
    w_all = data.regressor.reshape(n_all, -1)           # (N, 3 rank): all samples, in time
    y_all = data.force
    res = (y_all[idx].reshape(-1) - data.regressor[idx].reshape(-1, base.rank)
           @ result.values).reshape(-1, 3)
    axis_weights = 1.0 / np.maximum(np.sqrt(np.mean(res**2, axis=0)), 1e-12)
    rng = np.random.default_rng(seed)
    fits = np.empty((resamples, int(free.sum())))
    for k in range(resamples):
        pick = _block_rows(rng, idx, n_all, length)
        fits[k] = _wls(w_all[pick].reshape(-1, base.rank), y_all[pick].reshape(-1),
                       axis_weights, free, prior)
    std = np.full(base.rank, np.nan)
    std[free] = np.std(fits, axis=0, ddof=1)
    return std


def excitation_spread(params: RobotParams, plant_params: RobotParams,
                      seeds: Sequence[int] = (0, 1, 2, 3, 4, 5), duration: float = 30.0,
                      compute_delay: float | None = None) -> NDArray[np.float64]:
    """The base parameters identified on one excitation per seed (``prs3 identify``'s: its
    design, amplitudes and tracker, on the simulated ``plant_params``), shape (seeds, rank):
    NaN where a fit held a parameter at its prior. About 17 s per seed."""
    from prs3_env.identification.excitation import design_excitation
    from prs3_env.identification.fit import least_squares, prepare
    from prs3_env.identification.recording import record_run
    from prs3_env.robot.dynamics import base_parameters

    if len(seeds) < 3:
        raise ValueError(f"excitation_spread needs at least 3 seeds for a spread, got {seeds}")
    base = base_parameters(params)
    out = []
    for seed in seeds:
        exc, _ = design_excitation(params, duration=duration, candidates=20, seed=seed,
                                   amplitude=(0.08, 0.25, 0.25), base=base)
        log = record_run(params, exc, plant_params, f"excitation seed {seed}", 0.0, seed,
                         compute_delay=compute_delay)
        result = least_squares(params, base, prepare(params, log, base))
        out.append(np.where(np.isnan(result.std), np.nan, result.values))
    return np.array(out)


def spread_std(values: NDArray[np.float64], min_fits: int = 3) -> NDArray[np.float64]:
    """Per parameter, the standard deviation (ddof 1) of the fits that identified it
    (``values`` from :func:`excitation_spread`); NaN where fewer than ``min_fits`` did."""
    values = np.asarray(values, dtype=float)
    count = np.sum(~np.isnan(values), axis=0)
    out = np.full(values.shape[1], np.nan)
    for j in np.flatnonzero(count >= min_fits):
        out[j] = float(np.std(values[~np.isnan(values[:, j]), j], ddof=1))
    return out


@dataclass(frozen=True)
class ParameterReliability:
    """One identified base parameter: value, formal and bootstrap standard deviations, the
    truth (SI units of the parameter) and its error in each standard deviation."""

    name: str
    unit: str
    value: float
    formal_std: float
    bootstrap_std: float
    truth: float
    spread_std: float = math.nan   # across independent excitations (NaN: not measured)

    @property
    def error(self) -> float:
        return self.value - self.truth

    @property
    def formal_sigmas(self) -> float:
        return abs(self.error) / self.formal_std

    @property
    def bootstrap_sigmas(self) -> float:
        return abs(self.error) / self.bootstrap_std

    @property
    def honest_std(self) -> float:
        """The across-excitation deviation if measured, else the block bootstrap's."""
        return self.bootstrap_std if math.isnan(self.spread_std) else self.spread_std

    @property
    def sigmas(self) -> float:
        """The error in honest standard deviations."""
        return abs(self.error) / self.honest_std

    @property
    def relative_std(self) -> float:
        return self.honest_std / abs(self.value)

    def reliable_at(self, sigmas: float) -> bool:
        """The truth within ``sigmas`` honest deviations, the deviation at most
        :data:`RELIABLE_RELATIVE_STD` of the value."""
        return self.sigmas <= sigmas and self.relative_std <= RELIABLE_RELATIVE_STD

    @property
    def reliable(self) -> bool:
        """:meth:`reliable_at` :data:`RELIABLE_SIGMAS`."""
        return self.reliable_at(RELIABLE_SIGMAS)


def reliability(result: IdentificationResult, data: IdentificationData, base: BaseParameters,
                truth: NDArray, block_s: float = 2.0, resamples: int = 200,
                seed: int = 0, spread: NDArray | None = None) -> list[ParameterReliability]:
    """Every identified (not held) base parameter of ``result`` against ``truth`` (the base
    parameters of the robot the log came from, in the model's units); ``spread``: the
    across-excitation deviations (:func:`spread_std`), if measured."""
    boot = block_bootstrap_std(data, base, result, block_s, resamples, seed)
    across = np.full(base.rank, np.nan) if spread is None else np.asarray(spread, float)
    out = []
    for i, name in enumerate(base.names):
        if name in result.metadata["identified"]:
            out.append(ParameterReliability(name, base.units[i], float(result.values[i]),
                                            float(result.std[i]), float(boot[i]),
                                            float(truth[i]), float(across[i])))
    return out


def table(rows: list[ParameterReliability]) -> str:
    """Markdown: each parameter's error in formal and in bootstrap standard deviations."""
    lines = ["| base parameter | unit | identified | truth | error | error / formal std | "
             "error / block-bootstrap std | across-excitation std | error / it | reliable |",
             "| --- | --- |" + " ---: |" * 7 + " --- |"]
    for r in rows:
        spread = "not measured" if math.isnan(r.spread_std) else \
            f"{r.spread_std:.3g} ({100 * r.spread_std / abs(r.value):.1f} %)"
        lines.append(
            f"| `{r.name.split(' ')[0]}` | {r.unit} | {r.value:.5g} | {r.truth:.5g} | "
            f"{100 * r.error / abs(r.truth):+.1f} % | {r.formal_sigmas:.1f} | "
            f"{r.bootstrap_sigmas:.1f} | {spread} | {r.sigmas:.1f} | "
            f"{'yes' if r.reliable else 'no'} |")
    return "\n".join(lines)


def bundled_reliability(seed: int = 0, block_s: float = 2.0, resamples: int = 200,
                        seeds: Sequence[int] = (0, 1, 2, 3, 4, 5)
                        ) -> list[ParameterReliability]:
    """The bundled model's identification (``prs3 identify --seed 0`` on the bundled robot as
    built) with each parameter's reliability against the as-built truth, its spread measured
    over the excitations of ``seeds``."""
    from prs3_env.identification.fit import prepare
    from prs3_env.identification.procedure import run_identification

    params = RobotParams.default()
    report = run_identification(params, plant_params=RobotParams.default_as_built(), seed=seed)
    assert report.truth is not None   # a simulated plant: its truth is known
    base = report.model.base
    data = prepare(params, report.log, base)
    spread = spread_std(excitation_spread(params, RobotParams.default_as_built(), seeds))
    return reliability(report.result, data, base, report.truth, block_s, resamples,
                       spread=spread)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="the bundled model's parameter reliability")
    parser.add_argument("--block", type=float, default=2.0, help="bootstrap block [s]")
    parser.add_argument("--resamples", type=int, default=200)
    args = parser.parse_args(argv)
    rows = bundled_reliability(block_s=args.block, resamples=args.resamples)
    print(table(rows))
    n_ok = sum(r.reliable for r in rows)
    n_3 = sum(r.reliable_at(3.0) for r in rows)
    print(f"\nreliable: {n_ok} of {len(rows)} identified ({n_3} within 3 standard "
          f"deviations); block bootstrap {args.block} s, {args.resamples} resamples; spread "
          "over the excitations of seeds 0-5")
    return 0


__all__ = ["RELIABLE_RELATIVE_STD", "RELIABLE_SIGMAS", "ParameterReliability",
           "block_bootstrap_std", "bundled_reliability", "excitation_spread", "reliability",
           "spread_std", "table"]


if __name__ == "__main__":
    sys.exit(main())
