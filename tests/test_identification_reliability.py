"""Honest standard deviations of identified parameters: the block bootstrap counts correlated
residuals that the least-squares formula ignores; a parameter's reliability is its error in
those deviations."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from prs3_env.identification.fit import IdentificationData
from prs3_env.identification.reliability import (
    ParameterReliability,
    block_bootstrap_std,
    spread_std,
)

DT = 0.01
N = 3000
THETA = np.array([2.0, -1.0])


def _regressor(t: np.ndarray) -> np.ndarray:
    """(N, 3, 2): two smooth columns per axis, as a motion's regressor is."""
    base = np.stack([np.sin(2 * np.pi * 0.23 * t) + 1.5, np.cos(2 * np.pi * 0.11 * t)], axis=1)
    return np.repeat(base[:, None, :], 3, axis=1) * np.array([1.0, 0.8, 1.2])[None, :, None]


def _residual(rng: np.random.Generator, phi: float = 0.98) -> np.ndarray:
    """AR(1) residuals per axis (correlation time about 0.5 s), unit variance."""
    e = np.zeros((N, 3))
    w = rng.normal(size=(N, 3)) * math.sqrt(1 - phi * phi)
    for k in range(1, N):
        e[k] = phi * e[k - 1] + w[k]
    return e


def _data(seed: int) -> IdentificationData:
    t = np.arange(N) * DT
    k = _regressor(t)
    force = k @ THETA + _residual(np.random.default_rng(seed))
    z = np.zeros((N, 3))
    return IdentificationData(t, z, z, z, k, force, z, np.ones(N, dtype=bool))


def _ols(d: IdentificationData) -> tuple[np.ndarray, np.ndarray]:
    w, y = d.regressor.reshape(-1, 2), d.force.reshape(-1)
    est, *_ = np.linalg.lstsq(w, y, rcond=None)
    res = y - w @ est
    cov = res @ res / (len(y) - 2) * np.linalg.inv(w.T @ w)
    return est, np.sqrt(np.diag(cov))


def test_block_bootstrap_sees_the_correlation_the_formula_misses():
    base = SimpleNamespace(names=("a", "b"), rank=2)
    repeats = np.array([_ols(_data(s))[0] for s in range(1, 41)])
    true_std = repeats.std(axis=0, ddof=1)           # what one fit's estimate really scatters by
    d = _data(0)
    est, formal = _ols(d)
    result = SimpleNamespace(values=est, std=formal, metadata={"identified": ["a", "b"]})
    boot = block_bootstrap_std(d, base, result, block_s=3.0, resamples=100, seed=0)
    assert np.all(formal < true_std / 3)               # independent-sample formula: too small
    assert np.all(boot > 2 * formal)
    assert np.all((boot > true_std / 2) & (boot < true_std * 2)), (boot, true_std)
    # blocks of one sample are the plain bootstrap: as blind to the correlation as the formula
    plain = block_bootstrap_std(d, base, result, block_s=DT, resamples=60, seed=0)
    assert np.all(plain < 2 * formal)
    with pytest.raises(ValueError, match="block_s"):
        block_bootstrap_std(d, base, result, block_s=0.0)


def test_reliability_counts_errors_in_honest_deviations():
    values = np.array([[1.0, np.nan, 5.0], [1.1, 2.0, 5.2], [0.9, np.nan, 4.8],
                       [1.0, 2.1, 5.0]])
    spread = spread_std(values)
    assert spread[0] == pytest.approx(np.std([1.0, 1.1, 0.9, 1.0], ddof=1))
    assert math.isnan(spread[1])                       # identified by two fits only
    near = ParameterReliability("p", "kg", 10.0, 0.01, 0.1, 10.15, spread_std=0.1)
    far = ParameterReliability("q", "kg", 10.0, 0.01, 0.1, 10.5, spread_std=0.1)
    vague = ParameterReliability("r", "kg", 10.0, 0.01, 0.1, 10.5, spread_std=1.0)
    assert near.formal_sigmas == pytest.approx(15.0) and near.sigmas == pytest.approx(1.5)
    assert near.reliable and not far.reliable
    assert not vague.reliable                          # truth within 1 std, but 10 % vague
    unmeasured = ParameterReliability("s", "kg", 10.0, 0.01, 0.2, 10.3)
    assert unmeasured.honest_std == 0.2 and unmeasured.reliable
