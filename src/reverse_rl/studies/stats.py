"""Aggregate statistics of final scores: interquartile mean with bootstrap intervals.

Scores are ``[runs, episodes]`` arrays (a run is one seed of one task). The
interquartile mean (IQM) averages the middle 50% of all scores; its 95%
interval comes from a stratified bootstrap that resamples runs within each
task, as recommended for few-seed RL results (Agarwal et al., 2021). Small
enough to check by hand; ``rliable`` computes the same quantities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def iqm(scores: np.ndarray | Sequence[float]) -> float:
    """Mean of the middle half of the scores: a quarter (rounded down) of them is cut
    from each end of the sorted scores, as ``scipy.stats.trim_mean(x, 0.25)`` and
    rliable do."""
    x = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    if x.size == 0:
        raise ValueError("iqm of no scores")
    cut = x.size // 4
    return float(np.mean(x[cut : x.size - cut]))


def stratified_bootstrap_ci(
    tasks: Sequence[np.ndarray],
    statistic=iqm,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``(point, low, high)``: the statistic of all scores and its percentile interval.

    ``tasks`` holds one ``[runs, episodes]`` (or ``[runs]``) array per task;
    each replicate resamples runs with replacement within every task, then
    pools the resampled scores. Seeded, so the interval is reproducible.
    """
    arrays = [np.atleast_2d(np.asarray(t, dtype=np.float64).T).T for t in tasks]
    if not arrays or any(a.shape[0] == 0 for a in arrays):
        raise ValueError("every task needs at least one run")
    point = statistic(np.concatenate([a.ravel() for a in arrays]))
    rng = np.random.default_rng(seed)
    stats = np.empty(reps)
    for r in range(reps):
        pooled = [a[rng.integers(0, a.shape[0], size=a.shape[0])].ravel() for a in arrays]
        stats[r] = statistic(np.concatenate(pooled))
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(stats, [tail, 1.0 - tail])
    return point, float(low), float(high)


def iqm_band(
    curves: np.ndarray, reps: int = 1000, confidence: float = 0.95, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(iqm, low, high)``, each ``[T]``: at every point of ``[runs, T]`` curves, the IQM
    over runs and its percentile bootstrap interval (runs resampled with replacement,
    the same resamples at every point, so the band is smooth). A point where some runs
    are NaN (no episode had ended yet) uses the others; where all are, it is NaN."""
    y = np.asarray(curves, dtype=np.float64)
    if y.ndim != 2 or y.shape[0] == 0:
        raise ValueError(f"curves must be [runs, points] with a run, got shape {y.shape}")
    runs, points = y.shape
    picks = np.random.default_rng(seed).integers(0, runs, size=(reps, runs))
    point, low, high = (np.full(points, np.nan) for _ in range(3))
    tail = (1.0 - confidence) / 2.0
    finite = np.isfinite(y)
    for pattern in {tuple(col) for col in finite.T}:  # one pass per pattern of missing runs
        rows = np.array(pattern, dtype=bool)
        keep = np.flatnonzero(rows)
        cols = np.flatnonzero(np.equal(finite.T, rows).all(axis=1))
        if keep.size == 0:
            continue
        sub = y[np.ix_(keep, cols)]
        resampled = np.sort(sub[picks[:, : keep.size] % keep.size], axis=1)  # [reps, k, c]
        cut = keep.size // 4
        stats = resampled[:, cut : keep.size - cut].mean(axis=1)
        ordered = np.sort(sub, axis=0)
        point[cols] = ordered[cut : keep.size - cut].mean(axis=0)
        low[cols], high[cols] = np.quantile(stats, [tail, 1.0 - tail], axis=0)
    return point, low, high


def fisher_exact(a: int, n: int, b: int, m: int) -> float:
    """Two-sided p-value of Fisher's exact test that ``a`` successes of ``n`` and ``b`` of
    ``m`` come from one success rate: the probability, given ``a + b`` successes in all,
    of a split at most as likely as the one seen (as ``scipy.stats.fisher_exact``)."""
    total = a + b

    def p(k: int) -> float:
        return math.comb(n, k) * math.comb(m, total - k) / math.comb(n + m, total)

    seen = p(a)
    ks = range(max(0, total - m), min(n, total) + 1)
    return min(1.0, sum(p(k) for k in ks if p(k) <= seen * (1 + 1e-7)))


def bricks_short(returns: np.ndarray, n_bricks: int) -> list[int]:
    """For every seed that did not finish (mean normalized return below 1), how many
    placements or removals it was short: ``round((1 - return) (N - 1))``."""
    per_seed = np.asarray(returns, dtype=np.float64).reshape(len(returns), -1).mean(axis=1)
    return [int(np.rint((1.0 - r) * (n_bricks - 1))) for r in per_seed if r < 1.0 - 1e-6]
