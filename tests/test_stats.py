"""Interquartile mean and its stratified-bootstrap interval."""

import numpy as np
import pytest

from reverse_rl.studies.stats import iqm, stratified_bootstrap_ci


def test_iqm_by_hand():
    # Eight scores: a quarter (2) cut from each end leaves 3, 4, 5, 6.
    assert iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)
    # Outliers do not move it: the middle half of [0, 0, 0, 10] is [0, 0].
    assert iqm([0, 0, 10, 0]) == 0.0
    # Fewer than four scores: nothing is cut, it is the mean.
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)
    # Any array shape is pooled.
    assert iqm(np.array([[1, 2], [3, 4]])) == pytest.approx(2.5)


def test_iqm_of_nothing_is_an_error():
    with pytest.raises(ValueError):
        iqm([])


def test_bootstrap_is_seeded_and_contains_the_point():
    rng = np.random.default_rng(3)
    tasks = [rng.uniform(size=(8, 10)), rng.uniform(size=(8, 10)) ** 2]
    first = stratified_bootstrap_ci(tasks, reps=500, seed=7)
    again = stratified_bootstrap_ci(tasks, reps=500, seed=7)
    other = stratified_bootstrap_ci(tasks, reps=500, seed=8)
    assert first == again
    assert first[1:] != other[1:]
    point, low, high = first
    assert point == pytest.approx(iqm(np.concatenate([t.ravel() for t in tasks])))
    assert low < point < high


def test_bootstrap_resamples_runs_within_each_task():
    # One task whose runs are all identical: every replicate is the same, so the
    # interval collapses onto the point.
    runs = np.tile(np.arange(10.0), (5, 1))
    point, low, high = stratified_bootstrap_ci([runs], reps=200, seed=0)
    assert low == pytest.approx(point) and high == pytest.approx(point)


def test_fisher_exact_matches_known_values() -> None:
    from reverse_rl.studies.stats import fisher_exact

    # scipy.stats.fisher_exact([[2, 6], [8, 0]]) and [[3, 6], [0, 8]], two-sided.
    assert fisher_exact(2, 8, 8, 8) == pytest.approx(0.006993, abs=1e-6)
    assert fisher_exact(3, 9, 0, 8) == pytest.approx(0.205882, abs=1e-6)
    assert fisher_exact(6, 8, 6, 8) == pytest.approx(1.0)


def test_bricks_short_counts_each_failed_seed() -> None:
    from reverse_rl.studies.stats import bricks_short

    returns = np.array([[1.0, 1.0], [0.75, 0.75], [0.5, 0.5], [1.0, 1.0]])
    assert bricks_short(returns, 5) == [1, 2]
    assert bricks_short(np.ones((3, 10)), 10) == []


def test_iqm_band_is_the_bootstrap_of_each_point() -> None:
    from reverse_rl.studies.stats import iqm_band, stratified_bootstrap_ci

    y = np.random.default_rng(3).random((8, 6))
    y[2, 0] = np.nan  # one run had no finished episode yet at the first point
    y[:, 5] = np.nan  # nobody had
    point, low, high = iqm_band(y, reps=500)
    for j in range(1, 5):  # the same resamples as the pooled bootstrap of one task
        assert (point[j], low[j], high[j]) == pytest.approx(
            stratified_bootstrap_ci([y[:, j]], reps=500)
        )
    assert point[0] == pytest.approx(iqm(np.delete(y[:, 0], 2)))
    assert low[0] <= point[0] <= high[0]
    assert np.isnan([point[5], low[5], high[5]]).all()
    assert (low[:5] >= 0).all() and (high[:5] <= 1).all()
