"""The benchmark's statistics: IQM, stratified-bootstrap intervals and P(X > Y), against hand-computed values,
against rliable called directly, and by the coverage of their intervals on distributions with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from eme_nav.statistics import (
    CONFIDENCE,
    REPLICATES,
    SEED,
    improvement_estimate,
    interval_estimate,
    iqm,
    mean,
    probability_of_improvement,
    stratified_resample,
)

rly = pytest.importorskip("rliable.library")
metrics = pytest.importorskip("rliable.metrics")


def test_iqm_is_the_mean_of_the_middle_half_of_the_pooled_scores():
    scores = np.array([[0.0, 1.0, 2.0, 3.0], [4.0, 5.0, 6.0, 100.0]])  # 8 scores: drop 2 at each end
    assert iqm(scores) == pytest.approx(np.mean([2, 3, 4, 5]))
    scores = np.array([[9.0, 1.0, 5.0], [3.0, 7.0, 2.0], [8.0, 4.0, 6.0]])  # 1..9: drop 1, 2 and 8, 9
    assert iqm(scores) == pytest.approx(5.0)
    assert iqm([[0.2, 0.9, 0.4]]) == pytest.approx(0.5)  # 3 scores: int(0.75) = 0 dropped, the mean
    assert mean([[1.0, 2.0], [3.0, 6.0]]) == pytest.approx(3.0)
    # a stack of matrices (numpy) gives, per matrix, what rliable's metrics give
    stack = np.random.default_rng(3).random((4, 5, 3))
    assert np.allclose(iqm(stack), [metrics.aggregate_iqm(m) for m in stack], rtol=0, atol=1e-15)
    assert np.allclose(mean(stack), [metrics.aggregate_mean(m) for m in stack], rtol=0, atol=1e-15)
    assert iqm(stack).shape == mean(stack).shape == (4,)


def test_our_estimates_are_rliables_on_the_same_scores():
    """rliable (the reference) and our bootstrap agree: the same point estimates, and intervals
    that differ only by the two random streams (each bound within 0.02 at 2,000 replicates, the
    Monte-Carlo error of a 2.5 % quantile of these matrices; 0.05 for rliable's 300 for P)."""
    rng = np.random.default_rng(5)
    x, y = rng.random((5, 8)), rng.random((4, 8))
    for ours, theirs in [(iqm, metrics.aggregate_iqm), (mean, metrics.aggregate_mean)]:
        np.random.seed(SEED)  # rliable draws from NumPy's global generator
        points, intervals = rly.get_interval_estimates(
            {"x": x},
            lambda s: np.array([theirs(s)]),
            method="percentile",
            reps=REPLICATES,
            confidence_interval_size=CONFIDENCE,
        )
        value, ci = interval_estimate(x, ours)
        assert value == pytest.approx(points["x"][0], abs=1e-12)
        assert ci == pytest.approx(intervals["x"][:, 0], abs=0.02)
    # rliable's own P(X > Y) costs ~10 ms a replicate: compare on 3 houses and 300 replicates
    x, y = x[:, :3], y[:, :3]
    np.random.seed(SEED)
    points, intervals = rly.get_interval_estimates(
        {"xy": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=300
    )
    p, ci = improvement_estimate(x, y)
    assert p == pytest.approx(points["xy"][0], abs=1e-12)
    assert ci == pytest.approx(intervals["xy"][:, 0], abs=0.05)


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


def test_the_iqm_interval_covers_the_true_iqm_as_often_as_its_confidence():
    # the IQM of Exp(1): twice the integral of x e^-x between its quartiles ln 4/3 and ln 4
    a, b = np.log(4 / 3), np.log(4)
    true = 2 * ((a + 1) * 0.75 - (b + 1) * 0.25)
    rng = np.random.default_rng(7)
    draws = [rng.exponential(1.0, (5, 8)) for _ in range(60)]
    for confidence, (lowest, highest) in [(0.95, (0.88, 0.99)), (0.5, (0.3, 0.7))]:
        covered = [
            low <= true <= high
            for i, m in enumerate(draws)
            for low, high in [interval_estimate(m, replicates=300, seed=i, confidence=confidence)[1]]
        ]
        assert lowest <= np.mean(covered) <= highest


def test_the_improvement_interval_covers_the_true_probability():
    d = 0.5  # X ~ N(d, 1) against Y ~ N(0, 1) on every house: P(X > Y) = Phi(d / sqrt 2)
    true = norm.cdf(d / np.sqrt(2))
    rng = np.random.default_rng(8)
    covered = []
    for i in range(60):
        x, y = rng.normal(d, 1, (5, 8)), rng.normal(0, 1, (5, 8))
        low, high = improvement_estimate(x, y, replicates=400, seed=i)[1]
        covered.append(low <= true <= high)
    assert 0.85 <= np.mean(covered) <= 0.99


def test_a_single_seed_gives_a_point_interval():
    # rliable's bootstrap resamples seeds within a house: with one seed every replicate is the matrix itself
    assert interval_estimate([[0.2, 0.9, 0.4]]) == (pytest.approx(0.5), [pytest.approx(0.5)] * 2)
    assert interval_estimate([[0.7]], mean) == (0.7, [0.7, 0.7])
    assert improvement_estimate([[1.0, 0.0]], [[0.0, 0.0]]) == (0.75, [0.75, 0.75])  # a win and a tie


def test_the_bootstrap_is_stratified_by_house():
    scores = np.arange(5)[:, None] + 10 * np.arange(3)  # house h holds 10h .. 10h+4
    copies = stratified_resample(scores, np.random.default_rng(1), replicates=500)
    assert copies.shape == (500, 5, 3)
    for h in range(3):
        assert set(np.unique(copies[:, :, h])) <= set(scores[:, h])  # never a score of another house
    assert len(np.unique(copies[:, :, 0])) == 5  # but every seed of a house gets drawn
    assert len({tuple(c[:, 0]) for c in copies}) > 100  # and the houses' draws differ between copies
    assert not all((c[:, 0] == c[:, 1] - 10).all() for c in copies)  # and between houses


def test_the_seeded_bootstrap_is_reproducible_and_leaves_the_global_generator_alone():
    scores = np.random.default_rng(2).random((5, 3))
    np.random.seed(1)
    first = interval_estimate(scores), improvement_estimate(scores, scores[::-1] * 0.9)
    after = np.random.random()
    np.random.seed(1)
    np.random.random()  # a caller's own draws do not move the interval
    assert (interval_estimate(scores), improvement_estimate(scores, scores[::-1] * 0.9)) == first
    np.random.seed(1)
    interval_estimate(scores)
    assert np.random.random() == after  # and the interval does not move the caller's draws
    assert interval_estimate(scores, seed=1) != interval_estimate(scores, seed=2)


def test_probability_of_improvement_is_the_mann_whitney_u_averaged_over_houses():
    rng = np.random.default_rng(4)
    y = rng.random((5, 3))
    better = y.max(0) + 0.1 + rng.random((4, 3))  # beats every seed of y on every house
    assert improvement_estimate(better, y) == (1.0, [1.0, 1.0])
    assert improvement_estimate(y, better) == (0.0, [0.0, 0.0])
    p, (low, high) = improvement_estimate(y, y)
    assert p == 0.5 and low < 0.5 < high
    # house 0: x wins 3 of 4 pairs; house 1: one tie and three wins of 4 pairs
    x, z = np.array([[2.0, 1.0], [4.0, 3.0]]), np.array([[1.0, 1.0], [3.0, 0.0]])
    assert probability_of_improvement(x, z) == pytest.approx(np.mean([3 / 4, (1 + 0.5 + 1 + 1) / 4]))
    # a stack of pairs (numpy, as in the bootstrap) gives, per pair, what rliable's metric gives
    xs, ys = rng.random((6, 4, 3)).round(1), rng.random((6, 5, 3)).round(1)  # rounded: ties happen
    expected = [metrics.probability_of_improvement(a, b) for a, b in zip(xs, ys)]
    assert np.allclose(probability_of_improvement(xs, ys), expected, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="same houses"):
        improvement_estimate(x, z[:, :1])
    with pytest.raises(ValueError, match="non-empty"):
        interval_estimate(np.zeros((0, 3)))


def test_grouped_mean_resamples_each_group_within_itself():
    from eme_nav.statistics import grouped_mean_estimate

    constant = [np.full(3, 0.2), np.full(7, 0.9)]  # no spread inside a group: no spread in the replicates
    mean, (low, high) = grouped_mean_estimate(constant)
    assert (
        mean == pytest.approx((3 * 0.2 + 7 * 0.9) / 10) and low == pytest.approx(mean) and high == pytest.approx(mean)
    )
    spread = [np.array([0.0, 1.0, 0.0, 1.0, 1.0]), np.array([0.5, 0.7])]
    mean, (low, high) = grouped_mean_estimate(spread)
    assert low < mean < high and (low, high) == tuple(grouped_mean_estimate(spread)[1])  # seeded: the same again
    with pytest.raises(ValueError, match="at least one value"):
        grouped_mean_estimate([[]])
