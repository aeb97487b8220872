"""Aggregate statistics of final scores: interquartile mean with bootstrap intervals.

Scores are ``[runs, episodes]`` arrays (a run is one seed of one task). The
interquartile mean (IQM) averages the middle 50% of all scores; its 95%
interval comes from a stratified bootstrap that resamples runs within each
task, as recommended for few-seed RL results (Agarwal et al., 2021). Small
enough to check by hand; ``rliable`` computes the same quantities.
"""

from __future__ import annotations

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
