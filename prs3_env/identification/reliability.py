"""How far to trust each identified base parameter: standard deviations that count the residuals'
correlation in time (a moving-block bootstrap over the log), and each parameter's error against
a known truth in those standard deviations.

The least-squares standard deviations of :func:`~prs3_env.identification.fit.least_squares`
assume residuals independent from sample to sample. A model's residuals are not: its structural
errors (the real friction's breakaway, the screw's losses, the geometry it does not know) follow
the motion and stay correlated over many samples, so the formal deviations come out too small
(on the bundled robot as built, some parameters miss the truth by 10 and more of them).
Resampling whole blocks of consecutive samples keeps that correlation in each resample
(Künsch 1989): the spread of the refits is an honest standard deviation for data of this kind.

``python -m prs3_env.identification.reliability`` prints the bundled model's table (about 20 s).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from prs3_env.identification.errors import IdentificationError
from prs3_env.identification.fit import IdentificationData, IdentificationResult
from prs3_env.robot.dynamics import BaseParameters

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
        rows: list[NDArray] = []
        count = 0
        while count < len(idx):          # blocks of time, each with the samples it used
            start = int(rng.integers(0, n_all - length + 1))
            block = np.flatnonzero(data.mask[start:start + length]) + start
            rows.append(block)
            count += len(block)
        pick = np.concatenate(rows)[:len(idx)]
        fits[k] = _wls(w_all[pick].reshape(-1, base.rank), y_all[pick].reshape(-1),
                       axis_weights, free, prior)
    std = np.full(base.rank, np.nan)
    std[free] = np.std(fits, axis=0, ddof=1)
    return std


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
    def relative_std(self) -> float:
        return self.bootstrap_std / abs(self.value)

    @property
    def reliable(self) -> bool:
        """The truth within :data:`RELIABLE_SIGMAS` bootstrap deviations, and the deviation at
        most :data:`RELIABLE_RELATIVE_STD` of the value."""
        return (self.bootstrap_sigmas <= RELIABLE_SIGMAS
                and self.relative_std <= RELIABLE_RELATIVE_STD)


def reliability(result: IdentificationResult, data: IdentificationData, base: BaseParameters,
                truth: NDArray, block_s: float = 2.0, resamples: int = 200,
                seed: int = 0) -> list[ParameterReliability]:
    """Every identified (not held) base parameter of ``result`` against ``truth`` (the base
    parameters of the robot the log came from, in the model's units)."""
    boot = block_bootstrap_std(data, base, result, block_s, resamples, seed)
    out = []
    for i, name in enumerate(base.names):
        if name in result.metadata["identified"]:
            out.append(ParameterReliability(name, base.units[i], float(result.values[i]),
                                            float(result.std[i]), float(boot[i]),
                                            float(truth[i])))
    return out


def table(rows: list[ParameterReliability]) -> str:
    """Markdown: each parameter's error in formal and in bootstrap standard deviations."""
    lines = ["| base parameter | unit | identified | truth | error | formal std | error / "
             "formal std | bootstrap std | error / bootstrap std | reliable |",
             "| --- | --- |" + " ---: |" * 7 + " --- |"]
    for r in rows:
        lines.append(
            f"| `{r.name}` | {r.unit} | {r.value:.5g} | {r.truth:.5g} | "
            f"{100 * r.error / abs(r.truth):+.1f} % | {r.formal_std:.3g} | "
            f"{r.formal_sigmas:.1f} | {r.bootstrap_std:.3g} ({100 * r.relative_std:.1f} %) | "
            f"{r.bootstrap_sigmas:.1f} | {'yes' if r.reliable else 'no'} |")
    return "\n".join(lines)


def bundled_reliability(seed: int = 0, block_s: float = 2.0,
                        resamples: int = 200) -> list[ParameterReliability]:
    """The bundled model's identification (``prs3 identify --seed 0`` on the bundled robot as
    built) with each parameter's reliability against the as-built truth."""
    from prs3_env.identification.fit import prepare
    from prs3_env.identification.procedure import run_identification
    from prs3_env.robot.params import RobotParams

    params = RobotParams.default()
    report = run_identification(params, plant_params=RobotParams.default_as_built(), seed=seed)
    assert report.truth is not None   # a simulated plant: its truth is known
    base = report.model.base
    data = prepare(params, report.log, base)
    return reliability(report.result, data, base, report.truth, block_s, resamples)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="the bundled model's parameter reliability")
    parser.add_argument("--block", type=float, default=2.0, help="bootstrap block [s]")
    parser.add_argument("--resamples", type=int, default=200)
    args = parser.parse_args(argv)
    rows = bundled_reliability(block_s=args.block, resamples=args.resamples)
    print(table(rows))
    n_ok = sum(r.reliable for r in rows)
    print(f"\nreliable: {n_ok} of {len(rows)} identified (block {args.block} s, "
          f"{args.resamples} resamples)")
    return 0


__all__ = ["RELIABLE_RELATIVE_STD", "RELIABLE_SIGMAS", "ParameterReliability",
           "block_bootstrap_std", "bundled_reliability", "reliability", "table"]


if __name__ == "__main__":
    sys.exit(main())
