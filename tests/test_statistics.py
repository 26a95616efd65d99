"""The benchmark's statistics against exact values: IQM, stratified-bootstrap intervals, P(X > Y)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import trim_mean

from eme_nav.jobs.statistics import (
    improvement_estimate,
    interval_estimate,
    iqm,
    mean,
    probability_of_improvement,
    stratified_resample,
)


def test_iqm_is_the_mean_of_the_middle_half_of_the_pooled_scores():
    scores = np.array([[0.0, 1.0, 2.0, 3.0], [4.0, 5.0, 6.0, 100.0]])  # 8 scores: drop 2 at each end
    assert iqm(scores) == pytest.approx(np.mean([2, 3, 4, 5]))
    rng = np.random.default_rng(3)
    for shape in [(5, 3), (3, 7), (1, 1), (10, 10)]:
        x = rng.random(shape)
        assert iqm(x) == pytest.approx(trim_mean(x.ravel(), 0.25))  # rliable's aggregate_iqm
    stack = rng.random((4, 5, 3))
    assert np.allclose(iqm(stack), [iqm(m) for m in stack])  # bootstrap replicates reduced at once


def test_the_interval_holds_the_estimate_and_narrows_with_more_seeds():
    rng = np.random.default_rng(0)
    widths = []
    for seeds in (3, 10, 40):
        scores = rng.normal(0.5, 0.1, (seeds, 4))
        for statistic in (iqm, mean):
            value, (low, high) = interval_estimate(scores, statistic)
            assert low <= value <= high and value == pytest.approx(statistic(scores))
        widths.append(high - low)
    assert widths[0] > widths[1] > widths[2]


def test_the_bootstrap_is_stratified_by_house():
    scores = np.arange(5)[:, None] + 10 * np.arange(3)  # house h holds 10h .. 10h+4
    copies = stratified_resample(scores, np.random.default_rng(1), replicates=500)
    assert copies.shape == (500, 5, 3)
    for h in range(3):
        assert set(np.unique(copies[:, :, h])) <= set(scores[:, h])  # never a score of another house
    assert len(np.unique(copies[:, :, 0])) == 5  # but every seed of a house gets drawn


def test_the_seeded_bootstrap_is_reproducible():
    scores = np.random.default_rng(2).random((5, 3))
    assert interval_estimate(scores) == interval_estimate(scores)
    assert improvement_estimate(scores, scores[::-1] * 0.9) == improvement_estimate(scores, scores[::-1] * 0.9)
    assert interval_estimate(scores, seed=1) != interval_estimate(scores, seed=2)


def test_probability_of_improvement_is_the_mann_whitney_u_averaged_over_houses():
    rng = np.random.default_rng(4)
    y = rng.random((5, 3))
    better = y.max(0) + 0.1 + rng.random((4, 3))  # beats every seed of y on every house
    assert improvement_estimate(better, y) == (1.0, [1.0, 1.0])
    assert improvement_estimate(y, better) == (0.0, [0.0, 0.0])
    p, (low, high) = improvement_estimate(y, y)
    assert p == 0.5 and low < 0.5 < high
    # house 0: x wins 3 of 4 pairs; house 1: one tie and one win of 2 pairs
    x, z = np.array([[2.0, 1.0], [4.0, 3.0]]), np.array([[1.0, 1.0], [3.0, 0.0]])
    assert probability_of_improvement(x, z) == pytest.approx(np.mean([3 / 4, (1 + 0.5 + 1 + 1) / 4]))
    with pytest.raises(ValueError, match="same houses"):
        improvement_estimate(x, z[:, :1])
