"""The fold statistics (``models/stats.py``) on constructed numbers with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from forestdata.models.stats import (
    fold_means,
    max_coverage,
    mean_interval,
    paired_difference,
    paired_ratio,
    tail_probability,
    verdict,
)


def test_seeds_are_averaged_inside_a_fold():
    np.testing.assert_allclose(fold_means([[1.0, 3.0], [2.0], [4.0, 5.0, 6.0]]), [2.0, 2.0, 5.0])
    est = mean_interval([[1.0, 3.0], [2.0], [4.0, 5.0, 6.0]])
    assert est.value == pytest.approx(3.0) and est.folds == 3
    assert est.low <= 2.0 + 1e-12 and est.high >= 4.0 - 1e-12  # wide: 3 folds


def test_identical_inputs_are_a_tie_with_zero_difference():
    a = {f: [0.1 + 0.01 * f, 0.11 + 0.01 * f] for f in range(6)}
    est = paired_difference(a, a)
    assert est.value == 0.0 and est.low == 0.0 and est.high == 0.0
    assert est.verdict == "tie"


def test_a_constant_shift_is_that_shift_with_a_zero_width_interval():
    rng = np.random.default_rng(3)
    b = {f: list(rng.uniform(0.05, 0.2, 2)) for f in range(8)}
    a = {f: [x + 0.004 for x in v] for f, v in b.items()}
    worse = paired_difference(a, b)
    assert worse.value == pytest.approx(0.004)
    assert worse.low == pytest.approx(0.004) and worse.high == pytest.approx(0.004)
    assert worse.verdict == "worse"
    better = paired_difference(b, a)
    assert better.value == pytest.approx(-0.004) and better.verdict == "better"
    # only the folds both have are paired
    c = {**a, 99: [10.0]}
    assert paired_difference(c, b).value == pytest.approx(0.004)


def test_a_ratio_against_a_threshold():
    b = {f: [0.2] for f in range(5)}
    a = {f: [0.08 + 0.002 * f] for f in range(5)}  # mean 0.084: 0.42x
    est = paired_ratio(a, b, threshold=0.45)
    assert est.value == pytest.approx(0.42)
    assert est.low >= 0.40 - 1e-12 and est.high <= 0.44 + 1e-12
    assert est.verdict == "better"
    assert paired_ratio(a, b, threshold=0.42).verdict == "tie"
    assert paired_ratio(a, b, threshold=0.3).verdict == "worse"


def test_verdict_and_too_few_folds():
    assert verdict(-2.0, -1.0) == "better" and verdict(1.0, 2.0) == "worse"
    assert verdict(-1.0, 1.0) == "tie" and verdict(0.0, 1.0) == "tie"
    one = mean_interval([[0.3, 0.5]])
    assert one.value == pytest.approx(0.4) and np.isnan(one.low) and one.verdict == "-"


def test_the_same_numbers_give_the_same_interval():
    a = [[0.1, 0.12], [0.09, 0.1], [0.15, 0.13], [0.11, 0.1]]
    assert mean_interval(a) == mean_interval(a)


def _coverage(folds: int, reps: int = 400) -> dict[str, float]:
    """How often each interval holds the known mean of normal folds (two seeds each)."""
    rng = np.random.default_rng(folds)
    mu = 0.1
    hits = {"expanded": 0, "percentile": 0}
    for _ in range(reps):
        data = rng.normal(mu, 0.02, size=(folds, 2))
        for method in hits:
            est = mean_interval(data.tolist(), method=method, resamples=2000)
            hits[method] += est.low <= mu <= est.high
    return {m: h / reps for m, h in hits.items()}


def test_coverage_of_a_known_mean():
    """8 folds: the expanded interval holds the mean about 95 % of the time, the plain
    percentile one about 89 %. 4 folds: no bootstrap interval lies outside the folds' range,
    which holds the mean with probability 1 - 2 (1/2)^4 = 87.5 %: the expanded interval is
    near that ceiling (``max_coverage``)."""
    eight = _coverage(8)
    assert 0.91 <= eight["expanded"] <= 0.99, eight
    assert eight["percentile"] < eight["expanded"] - 0.03, eight
    four = _coverage(4)
    assert max_coverage(4) == 0.875 and 0.80 <= four["expanded"] <= 0.875 + 0.03, four
    assert four["percentile"] < four["expanded"], four


def test_tail_probability():
    assert tail_probability(8, method="percentile") == pytest.approx(0.025)
    assert tail_probability(8) < 0.025  # expanded: further into the tails
    assert tail_probability(1000) == pytest.approx(0.025, rel=0.02)  # many folds: the same
