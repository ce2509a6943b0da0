"""Summary statistics with bootstrap confidence intervals, for the robustness protocol.

A law's figures over the protocol's episodes of one reference (one episode per eval plant and
loop) are a sample of the distribution of plants and loops; their median and 90th percentile
are estimates, and :func:`bootstrap_interval` says how well the episodes pin them down.

Conventions (each one numpy's or scipy's, so that anyone can recompute a table):

* a failed episode counts as an **infinite** error;
* :func:`median` is ``numpy.median`` (the mean of the two middle values for an even count; a
  middle value that is infinite makes the median infinite);
* :func:`p90` is the 90th percentile with linear interpolation between order statistics
  (Hyndman and Fan's type 7, numpy's default), computed by ``scipy.stats.quantile``, which
  keeps an infinite value infinite where ``numpy.quantile`` would return NaN; on finite
  samples the two agree;
* intervals come from ``scipy.stats.bootstrap``: the bias-corrected and accelerated (BCa)
  interval where it is defined; the percentile interval where it is not (a sample with a
  failure, whose jackknife is infinite, or a BCa computation that returns NaN); none for a
  single value. :class:`Interval` names the method it used.
* a paired comparison of two policies on the same episodes (same plant, loop and reference) is
  the per-episode ratio of their errors (:func:`paired_ratios`), summarised like any sample.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.stats as st
from numpy.typing import ArrayLike, NDArray

#: Bootstrap resamples of every interval (scipy's default).
RESAMPLES = 9999
#: Confidence level of every interval.
LEVEL = 0.95


def fmt(value: float, scale: float = 1.0, digits: int = 2) -> str:
    """A number for a table, ``fail`` for infinity (a failed episode)."""
    return "fail" if not np.isfinite(value) else f"{value * scale:.{digits}f}"


def _sample(values: ArrayLike, what: str = "values") -> NDArray:
    x = np.asarray(values, dtype=float).ravel()
    if len(x) == 0:
        raise ValueError(f"{what}: an empty sample has no statistic")
    if np.isnan(x).any():
        raise ValueError(f"{what}: NaN in the sample (a failed episode is +inf, not NaN)")
    return x


def median(x: ArrayLike, axis: int = -1) -> NDArray | float:
    """``numpy.median`` along ``axis`` (a float for a 1-D sample)."""
    m = np.median(np.asarray(x, dtype=float), axis=axis)
    return float(m) if np.ndim(m) == 0 else m


def p90(x: ArrayLike, axis: int = -1) -> NDArray | float:
    """The 90th percentile, linear interpolation (numpy's default method), infinities kept."""
    q = st.quantile(np.asarray(x, dtype=float), 0.9, axis=axis)
    return float(q) if np.ndim(q) == 0 else np.asarray(q)


@dataclass(frozen=True)
class Interval:
    """A confidence interval and how it was computed: ``"BCa"``, ``"percentile"`` (with the
    reason BCa was not used) or ``"none"`` (one value: no resampling)."""

    low: float
    high: float
    method: str
    level: float = LEVEL

    def to_dict(self) -> dict:
        return {"low": to_json(self.low), "high": to_json(self.high), "method": self.method,
                "level": self.level}


def to_json(v: float) -> float | str:
    """A float for JSON; infinity as the string ``"inf"`` (JSON has no infinity)."""
    return "inf" if v == math.inf else float(v)


def from_json(v: float | str | None) -> float:
    """Inverse of the JSON encoding: ``"inf"`` (or None, a failure) is +inf."""
    return math.inf if v is None or v == "inf" else float(v)


def bootstrap_interval(values: ArrayLike, statistic: Callable[..., NDArray | float],
                       seed: int = 0, level: float = LEVEL,
                       resamples: int = RESAMPLES) -> Interval:
    """``scipy.stats.bootstrap`` interval of ``statistic`` (vectorised: it takes ``axis``)
    over the sample ``values`` at confidence ``level``, seeded for reproducible tables: BCa
    for a finite, non-degenerate sample, else the percentile interval (see the module)."""
    x = _sample(values)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if len(x) == 1:
        return Interval(float(x[0]), float(x[0]), "none (one value)", level)
    if np.all(x == x[0]):
        return Interval(float(x[0]), float(x[0]), "none (all values equal)", level)
    finite = bool(np.isfinite(x).all())
    method = "BCa" if finite else "percentile"
    for attempt in (method, "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = st.bootstrap((x,), statistic, n_resamples=resamples, confidence_level=level,
                               method=attempt, vectorized=True, axis=-1,
                               rng=np.random.default_rng(seed))
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if not (math.isnan(lo) or math.isnan(hi)):
            break
    label = ("BCa" if attempt == "BCa" else
             "percentile (failures in the sample)" if not finite else
             "percentile (BCa undefined)")
    return Interval(lo, hi, label, level)


@dataclass(frozen=True)
class Spread:
    """Median, 90th percentile (each with its bootstrap interval) and worst of a sample."""

    median: float
    median_ci: Interval
    p90: float
    p90_ci: Interval
    worst: float
    n: int
    failures: int

    @classmethod
    def of(cls, values: ArrayLike, seed: int = 0) -> Spread:
        x = _sample(values)
        return cls(float(median(x)), bootstrap_interval(x, median, seed=seed),
                   float(p90(x)), bootstrap_interval(x, p90, seed=seed + 1),
                   float(np.max(x)), len(x), int(np.sum(~np.isfinite(x))))

    def text(self, scale: float = 1.0, digits: int = 2) -> str:
        """``median [low, high]`` for tables, the values times ``scale`` (``fail`` for an
        infinite value: a failed episode counts as the worst); a ``*`` after the bracket
        marks a percentile interval, a ``°`` no interval (one value or all equal)."""
        ci = self.median_ci
        mark = "" if ci.method == "BCa" else "*" if ci.method.startswith("percentile") else "°"
        return (f"{fmt(self.median, scale, digits)} [{fmt(ci.low, scale, digits)}, "
                f"{fmt(ci.high, scale, digits)}]{mark}")

    def to_dict(self) -> dict:
        return {"median": to_json(self.median), "median_ci95": self.median_ci.to_dict(),
                "p90": to_json(self.p90), "p90_ci95": self.p90_ci.to_dict(),
                "worst": to_json(self.worst), "n": self.n, "failures": self.failures}


#: The legend of :meth:`Spread.text`'s marks, for the pages.
INTERVAL_LEGEND = ("95 % intervals: `scipy.stats.bootstrap`, BCa, 9999 resamples; `*`: the "
                   "percentile interval (the sample has a failure, or BCa is undefined); `°`: "
                   "no interval (one value, or all values equal)")


def paired_ratios(a: ArrayLike, b: ArrayLike) -> NDArray:
    """Per episode, ``a``'s error over ``b``'s on the same episode: +inf where ``a`` failed
    (whether or not ``b`` did: the comparison counts it against ``a``), 0 where only ``b``
    failed."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"paired samples must have the same episodes: {x.shape} against "
                         f"{y.shape}")
    out = np.empty_like(x)
    both = np.isfinite(x) & np.isfinite(y)
    out[both] = x[both] / y[both]
    out[~np.isfinite(x)] = math.inf
    out[np.isfinite(x) & ~np.isfinite(y)] = 0.0
    return out


def verdict(ratio: Spread) -> str:
    """What a paired ratio's median interval says: ``"lower"`` (entirely below 1),
    ``"higher"`` (entirely above) or ``"indistinguishable"``."""
    ci = ratio.median_ci
    return "lower" if ci.high < 1.0 else "higher" if ci.low > 1.0 else "indistinguishable"
