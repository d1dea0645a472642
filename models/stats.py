"""Intervals and paired comparisons over leave-one-trajectory-out folds, with training seeds
inside each fold (issue 24). Pure functions of numbers: no file, no model.

The data of one model, condition and horizon: per fold ``f`` (``F`` folds) the values
``x[f][s]`` of its training seeds ``s`` (a fold's median final translation error, m). The fold's
value is the mean over its seeds, ``m_f = mean_s x[f][s]``; the headline is ``mean_f m_f``.

Interval (``mean_interval``): a bootstrap over folds with the seeds inside. ``RESAMPLES``
resamples of the ``F`` folds drawn with replacement (a drawn fold brings its seeds' mean),
from a generator seeded with ``RNG_SEED`` (the same numbers give the same interval), the
statistic recomputed on each. The interval is the *expanded* percentile interval (Hesterberg
2015): the resamples' quantiles at ``a/2`` and ``1 - a/2`` where
``Phi^-1(1 - a/2) = sqrt(F / (F - 1)) * t_{F-1}(1 - (1 - LEVEL) / 2)``. With 4-8 folds the
plain percentile interval is too narrow (for a mean of 8 normal folds it covers about 89 %
of the time at a nominal 95 %); the expansion corrects the bootstrap's ``(F - 1) / F``
variance and the ``t`` tail, so it covers the nominal 95 % for normal folds
(``method="percentile"``: the plain one). Fewer than 2 folds: no interval (NaN). With few
folds no bootstrap interval can cover 95 %: it never leaves the range of the fold values,
which holds a symmetric fold distribution's mean with probability ``1 - 2^(1-F)``
(``max_coverage``: 87.5 % for 4 folds, 96.9 % for 6, 99.2 % for 8).

Paired comparison of A and B (``paired_difference``): the folds both have, ``d_f = m^A_f -
m^B_f``, the difference ``mean_f d_f`` and its interval by the same bootstrap of the ``d_f``.
Verdict (``verdict``): ``better`` where the interval lies below 0 (A's error lower), ``worse``
where it lies above, ``tie`` where it holds 0. Ratio of A to B (``paired_ratio``):
``mean_f m^A_f / mean_f m^B_f``, the folds resampled in pairs; against a threshold (the paper's
0.45x ``control``) the same verdict with the threshold in place of 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import stats as sps

LEVEL = 0.95
RESAMPLES = 10_000
RNG_SEED = 0
Method = Literal["expanded", "percentile"]
Verdict = Literal["better", "worse", "tie", "-"]


@dataclass(frozen=True)
class Estimate:
    """A statistic (m, or a ratio) with its interval ``[low, high]`` over ``folds`` folds and
    the verdict of its interval against ``threshold`` (0 for a difference)."""

    value: float
    low: float
    high: float
    folds: int
    threshold: float = 0.0

    @property
    def verdict(self) -> Verdict:
        return verdict(self.low, self.high, self.threshold)

    def to_dict(self) -> dict[str, float | int | str]:
        return {"value": self.value, "interval": [self.low, self.high], "folds": self.folds,
                "verdict": self.verdict}  # fmt: skip


def verdict(low: float, high: float, threshold: float = 0.0) -> Verdict:
    """``better`` (the interval below ``threshold``), ``worse`` (above it), ``tie`` (it holds
    ``threshold``); ``-`` without an interval."""
    if math.isnan(low) or math.isnan(high):
        return "-"
    if high < threshold:
        return "better"
    if low > threshold:
        return "worse"
    return "tie"


def fold_means(values: Sequence[Sequence[float]]) -> np.ndarray:
    """``m_f``: per fold, the mean over its seeds' values (NaN seeds left out)."""
    return np.array([np.nanmean(np.asarray(v, dtype=float)) for v in values])


def max_coverage(folds: int) -> float:
    """The most a bootstrap interval over ``folds`` folds can cover the mean of a symmetric
    fold distribution: the chance that the folds are not all on one side of it."""
    return 1.0 - 2.0 ** (1 - folds)


def tail_probability(folds: int, level: float = LEVEL, method: Method = "expanded") -> float:
    """The ``a/2`` of the interval's quantiles (module docstring)."""
    if method == "percentile":
        return (1 - level) / 2
    t = sps.t.ppf(1 - (1 - level) / 2, folds - 1)
    return float(sps.norm.sf(math.sqrt(folds / (folds - 1)) * t))


def bootstrap(
    statistic: Callable[..., np.ndarray],
    *columns: np.ndarray,
    threshold: float = 0.0,
    level: float = LEVEL,
    method: Method = "expanded",
    resamples: int = RESAMPLES,
    seed: int = RNG_SEED,
) -> Estimate:
    """``statistic(*columns)`` and its bootstrap interval over folds: each column ``(F,)``
    holds one value per fold, resampled together (paired); ``statistic`` maps columns of
    shape ``(..., F)`` to ``(...)`` (a mean over the last axis)."""
    cols = [np.asarray(c, dtype=float) for c in columns]
    n = len(cols[0])
    value = float(statistic(*cols)) if n else math.nan
    if n < 2:
        return Estimate(value, math.nan, math.nan, n, threshold)
    idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    draws = statistic(*(c[idx] for c in cols))
    p = tail_probability(n, level, method)
    low, high = np.quantile(draws, [p, 1 - p])
    return Estimate(value, float(low), float(high), n, threshold)


def _mean(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=-1)


def _ratio(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a.mean(axis=-1) / b.mean(axis=-1)


def mean_interval(values: Sequence[Sequence[float]], **kw) -> Estimate:
    """The headline ``mean_f m_f`` of per-fold seed values and its interval."""
    return bootstrap(_mean, fold_means(values), **kw)


def _paired(a: dict[int, Sequence[float]], b: dict[int, Sequence[float]]):
    folds = sorted(set(a) & set(b))
    return fold_means([a[f] for f in folds]), fold_means([b[f] for f in folds])


def paired_difference(
    a: dict[int, Sequence[float]], b: dict[int, Sequence[float]], **kw
) -> Estimate:
    """``mean_f (m^A_f - m^B_f)`` over the folds both have (``{fold: seed values}``), its
    interval and verdict (``better``: A lower)."""
    ma, mb = _paired(a, b)
    return bootstrap(_mean, ma - mb, **kw)


def paired_ratio(
    a: dict[int, Sequence[float]], b: dict[int, Sequence[float]], threshold: float = 1.0, **kw
) -> Estimate:
    """``mean_f m^A_f / mean_f m^B_f`` over the folds both have, its interval, and its verdict
    against ``threshold`` (``better``: the interval below it)."""
    ma, mb = _paired(a, b)
    return bootstrap(_ratio, ma, mb, threshold=threshold, **kw)
