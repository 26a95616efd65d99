"""Aggregate scores that can rank methods from a handful of seeds (rliable's recipe, numpy only).

Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice": with 3-5 seeds a
mean ± std over seeds hides how uncertain a ranking is. Instead, every statistic here is taken
over a score matrix of shape ``(seeds, houses)`` — one score per seed and test house — and
comes with a 95 % percentile interval from a *stratified* bootstrap: each replicate resamples
the seeds with replacement independently within each house (the stratum), so a score never
moves to another house and hard houses stay hard.

* IQM, the interquartile mean: the mean of the middle 50 % of all scores pooled (robust to a
  single outlier seed, less noisy than the median).
* P(X > Y), the probability of improvement: per house, the Mann-Whitney U statistic over seed
  pairs (``P(x > y) + 0.5 P(x = y)``), averaged over houses.

Every draw comes from ``np.random.default_rng(seed)``, so an interval is the same on every run.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

REPLICATES = 2_000
CONFIDENCE = 0.95
SEED = 0

Statistic = Callable[[np.ndarray], np.ndarray]


def _as_matrix(scores) -> np.ndarray:
    """``scores`` as a float (seeds, houses) matrix; a flat list is one house."""
    m = np.asarray(scores, float)
    m = m[:, None] if m.ndim == 1 else m
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"scores must be a non-empty (seeds, houses) matrix, got shape {np.shape(scores)}")
    return m


def iqm(scores) -> np.ndarray:
    """Interquartile mean of the scores pooled over their last two axes (seeds, houses).

    Exactly ``scipy.stats.trim_mean(x.ravel(), 0.25)`` (rliable's ``aggregate_iqm``): drop
    ``int(0.25 n)`` scores at each end, average the rest. Leading axes are kept, so a stack of
    bootstrap replicates is reduced in one call."""
    x = np.asarray(scores, float)
    pooled = np.sort(x.reshape(*x.shape[:-2], -1), axis=-1)
    cut = int(0.25 * pooled.shape[-1])
    return pooled[..., cut : pooled.shape[-1] - cut].mean(-1)


def mean(scores) -> np.ndarray:
    """Mean of the scores over their last two axes (seeds, houses)."""
    return np.asarray(scores, float).mean((-2, -1))


def stratified_resample(scores, rng: np.random.Generator, replicates: int = REPLICATES) -> np.ndarray:
    """``replicates`` bootstrap copies of a (seeds, houses) matrix, shape (replicates, seeds, houses).

    Column ``h`` of every copy holds seeds of house ``h`` only, drawn with replacement and
    independently of the other houses: the stratified bootstrap."""
    m = _as_matrix(scores)
    seeds, houses = m.shape
    rows = rng.integers(0, seeds, size=(replicates, seeds, houses))
    return m[rows, np.arange(houses)]


def percentile_interval(samples: np.ndarray, confidence: float = CONFIDENCE) -> list[float]:
    """The ``confidence`` percentile interval of bootstrap replicates (rliable's default method)."""
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(samples, [tail, 100 - tail])
    return [float(low), float(high)]


def interval_estimate(
    scores, statistic: Statistic = iqm, replicates: int = REPLICATES, seed: int = SEED, confidence: float = CONFIDENCE
) -> tuple[float, list[float]]:
    """A statistic of a (seeds, houses) matrix and its stratified-bootstrap percentile interval."""
    m = _as_matrix(scores)
    rng = np.random.default_rng(seed)
    return float(statistic(m)), percentile_interval(statistic(stratified_resample(m, rng, replicates)), confidence)


def grouped_mean_estimate(
    groups: list, replicates: int = REPLICATES, seed: int = SEED, confidence: float = CONFIDENCE
) -> tuple[float, list[float]]:
    """The mean of every value pooled, with a bootstrap interval that resamples each group (a scene's
    episodes, of any count) within itself: the stratified bootstrap for groups of unequal sizes."""
    arrays = [np.asarray(g, float).ravel() for g in groups if np.size(g)]
    if not arrays:
        raise ValueError("grouped_mean_estimate needs at least one value")
    rng = np.random.default_rng(seed)
    total = np.zeros(replicates)
    for a in arrays:
        total += a[rng.integers(0, a.size, size=(replicates, a.size))].sum(1)
    pooled = np.concatenate(arrays)
    return float(pooled.mean()), percentile_interval(total / pooled.size, confidence)


def probability_of_improvement(x, y) -> np.ndarray:
    """P(X > Y): per house, the share of (x seed, y seed) pairs where x wins, ties counting a half
    (the Mann-Whitney U over ``seeds_x * seeds_y``), averaged over houses.

    ``x`` (..., seeds_x, houses) and ``y`` (..., seeds_y, houses); leading axes are kept."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    a, b = x[..., :, None, :], y[..., None, :, :]
    wins = (a > b) + 0.5 * (a == b)
    return wins.mean((-3, -2)).mean(-1)


def improvement_estimate(
    x, y, replicates: int = REPLICATES, seed: int = SEED, confidence: float = CONFIDENCE
) -> tuple[float, list[float]]:
    """P(X > Y) and its interval; X's and Y's seeds are resampled independently within each house."""
    mx, my = _as_matrix(x), _as_matrix(y)
    if mx.shape[1] != my.shape[1]:
        raise ValueError(f"X and Y must be scored on the same houses, got {mx.shape[1]} and {my.shape[1]}")
    rng = np.random.default_rng(seed)
    samples = probability_of_improvement(
        stratified_resample(mx, rng, replicates), stratified_resample(my, rng, replicates)
    )
    return float(probability_of_improvement(mx, my)), percentile_interval(samples, confidence)
