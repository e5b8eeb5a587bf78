"""Aggregate statistics over runs and episodes (quad_gym/stats.py) against hand-computed cases."""

import math

import numpy as np
import pytest

from quad_gym import stats as A


def test_trimmed_mean_matches_scipy_definition_by_hand():
    assert A.trimmed_mean(np.arange(1, 9)) == pytest.approx(4.5)  # cut 2 each side: mean(3,4,5,6)
    assert A.trimmed_mean(np.arange(1, 11)) == pytest.approx(5.5)  # cut 2: mean(3..8)
    assert A.trimmed_mean([1, 2, 3, 4, 100]) == pytest.approx(3.0)  # cut int(1.25) = 1: mean(2,3,4)
    assert A.trimmed_mean([7.0, 1.0, 4.0]) == pytest.approx(4.0)  # cut 0: the plain mean


def test_iqm_pools_runs_and_episodes_and_ignores_an_outlier_run_entry():
    scores = [[1, 2, 3, 4], [5, 6, 7, 100]]
    assert A.iqm(scores) == pytest.approx(4.5)
    assert np.mean(scores) == pytest.approx(16.0)  # the mean is dragged by the outlier, the IQM not


def test_nan_counts_as_worst_error():
    assert A.iqm([[1, 2, 3, float("nan")]]) == pytest.approx(2.5)  # sorted 1,2,3,inf; cut 1: mean(2,3)
    p = A.performance_profile([[0.1, 0.2, 0.3, float("nan")]], [0.15, 0.25, 1.0], reps=10)
    assert p["fraction"] == pytest.approx([0.25, 0.5, 0.75])


def test_stratified_bootstrap_keeps_each_episode_in_its_stratum():
    scores = np.array([[0.0, 10.0, 20.0], [1.0, 11.0, 21.0], [2.0, 12.0, 22.0]])  # column e holds 10e + run
    boot = A.stratified_bootstrap(scores, reps=200, seed=3, resample_episodes=False).reshape(200, 3, 3)
    for e in range(3):
        assert set(np.unique(boot[:, :, e])) <= set(scores[:, e])
    # every run is drawn somewhere (with replacement): not a permutation in general
    assert any(len(set(boot[b, :, 0])) < 3 for b in range(200))


def test_bootstrap_ci_of_two_values_by_enumeration():
    # One episode, two runs a = 1, b = 3: the resampled mean is 1, 2, 3 with probabilities
    # 1/4, 1/2, 1/4, so the 95 % interval is [1, 3] and the 40 % interval (30th..70th percentile) is [2, 2].
    s = [[1.0], [3.0]]
    p, lo, hi = A.interval_estimate(s, "mean", reps=4000, resample_episodes=False)
    assert (p, lo, hi) == (2.0, 1.0, 3.0)
    p, lo, hi = A.interval_estimate(s, "mean", reps=4000, confidence=0.4, resample_episodes=False)
    assert (lo, hi) == (2.0, 2.0)


def test_single_run_reduces_to_the_episode_bootstrap():
    s = [[0.0, 1.0]]  # one run, two episodes: resampled mean 0, .5, 1 with 1/4, 1/2, 1/4
    _, lo, hi = A.interval_estimate(s, "mean", reps=4000)
    assert (lo, hi) == (0.0, 1.0)
    _, lo, hi = A.interval_estimate(s, "mean", reps=4000, confidence=0.4)
    assert (lo, hi) == (0.5, 0.5)
    # with the episodes held fixed, one run has no variation left
    assert A.interval_estimate(s, "mean", reps=100, resample_episodes=False) == (0.5, 0.5, 0.5)


def test_bootstrap_ci_widths_match_their_closed_forms():
    # iid N(0, 1) scores, R runs x E episodes. Runs resampled within fixed episodes (rliable's
    # stratified bootstrap): var = (R - 1) / R * sigma^2 / (R E). Episodes resampled too
    # (two-stage): var = (1 + (R - 1) / R) * sigma^2 / (R E), conservative when runs agree.
    rng = np.random.default_rng(0)
    r, e = 5, 200
    s = rng.normal(size=(r, e))
    se = s.std() / math.sqrt(s.size)
    _, lo, hi = A.interval_estimate(s, "mean", reps=4000, resample_episodes=False)
    assert hi - lo == pytest.approx(2 * 1.96 * se * math.sqrt((r - 1) / r), rel=0.1)
    _, lo, hi = A.interval_estimate(s, "mean", reps=4000)
    assert hi - lo == pytest.approx(2 * 1.96 * se * math.sqrt(1 + (r - 1) / r), rel=0.1)
    assert A.interval_estimate(s, "mean", reps=50, seed=1) == A.interval_estimate(s, "mean", reps=50, seed=1)


def test_performance_profile_and_spread():
    s = np.array([[0.1, 0.2, 0.4, 0.8], [0.1, 0.1, 0.2, 0.2]])
    p = A.performance_profile(s, [0.05, 0.1, 0.3, 1.0], reps=500)
    assert p["fraction"] == pytest.approx([0.0, 3 / 8, 6 / 8, 1.0])
    assert all(lo <= f <= hi for lo, f, hi in zip(p["lo"], p["fraction"], p["hi"]))
    assert p["lo"][0] == p["hi"][0] == 0.0 and p["lo"][-1] == p["hi"][-1] == 1.0
    sp = A.run_spread(s)
    assert sp["per_run_mean"] == pytest.approx([0.375, 0.15])
    assert (sp["min"], sp["max"], sp["median"]) == pytest.approx((0.15, 0.375, 0.2625))
    agg = A.aggregate(s, reps=200)
    assert agg["iqm"] == pytest.approx(0.175)  # sorted .1 .1 .1 .2 .2 .2 .4 .8, cut 2: mean(.1,.2,.2,.2)
    assert agg["iqm_ci95"][0] <= agg["iqm"] <= agg["iqm_ci95"][1]


def test_score_matrix_uses_the_episodes_every_run_flew():
    rows = [{"scenario": "hover", "entrant": r, "episode": e, "metrics": {"rmse": 10 * i + e}}
            for i, r in enumerate(["a", "b"]) for e in range(3)]
    rows.append({"scenario": "hover", "entrant": "a", "episode": 7, "metrics": {"rmse": 1.0}})  # only run a
    rows.append({"scenario": "hover", "entrant": "b", "episode": 2, "metrics": {"rmse": None}, "x": 0})  # later row wins
    m, eps = A.score_matrix(rows, "rmse", ["a", "b"], "hover")
    assert eps == [0, 1, 2]
    np.testing.assert_equal(m, [[0, 1, 2], [10, 11, np.nan]])
    with pytest.raises(ValueError, match="scenario 'waypoints'"):
        A.score_matrix(rows, "rmse", ["a", "b"], "waypoints")


def test_bad_arguments_raise_naming_them():
    with pytest.raises(ValueError, match="statistic"):
        A.interval_estimate([[1.0]], "median")
    with pytest.raises(ValueError, match="reps"):
        A.stratified_bootstrap([[1.0]], reps=0)
    with pytest.raises(ValueError, match="scores"):
        A.iqm([])
