"""Aggregate statistics over training runs and episodes (Agarwal et al., NeurIPS 2021).

A learned entrant is a *set* of independently seeded training runs; each run flies the same
held-out episodes. Its scores for one scenario and one metric form a matrix ``scores[run,
episode]``. This module computes, from that matrix, what "Deep RL at the edge of the
statistical precipice" recommends and the ``rliable`` package implements:

* :func:`iqm`: the interquartile mean of all run x episode scores (the mean of the middle
  50 %: ``scipy.stats.trim_mean(x, 0.25)``, which ``rliable.metrics.aggregate_iqm`` calls);
  robust to a few outlier runs or episodes, more efficient than the median;
* :func:`stratified_bootstrap` and :func:`interval_estimate`: 95 % percentile confidence
  intervals by the stratified bootstrap. Each replicate resamples, *within every episode
  (the stratum)*, the runs with replacement (``rliable.library.StratifiedBootstrap`` with
  episodes as its "tasks"); with ``resample_episodes=True`` (the default here) the episodes
  themselves are also resampled, so the interval covers both sources of variation, runs
  and episodes. A single run (a controller, or N = 1) then reduces to the ordinary
  bootstrap over episodes;
* :func:`performance_profile`: the fraction of run x episode scores at or below each error
  level tau (for errors, lower is better), with the same bootstrap bands: the score
  distribution plot of the paper, turned around for errors;
* :func:`run_spread`: the per-run means (min, median, max, standard deviation across runs).

``rliable`` itself is not used: on this project's pinned stack (pandas 3) its ``arch``
dependency fails to import, so the published estimators are implemented here (numpy only)
and tested against hand-computed cases (``tests/test_aggregate.py``).

Non-finite scores (NaN: an episode with no evaluated window, e.g. it crashed during the
skipped start) are treated as ``+inf`` (the worst error), so they count against an entrant
instead of silently dropping out: they never fall below any tau of a profile, sit in the
trimmed upper quartile of the IQM as long as they are fewer than 25 %, and make the mean
infinite.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["iqm", "trimmed_mean", "stratified_bootstrap", "interval_estimate", "performance_profile",
           "run_spread", "aggregate", "score_matrix", "plot_performance_profiles"]

DEFAULT_REPS = 2000
DEFAULT_CONFIDENCE = 0.95


def _matrix(scores) -> np.ndarray:
    x = np.asarray(scores, dtype=np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.size == 0:
        raise ValueError(f"scores must be a non-empty (runs, episodes) matrix, got shape {np.shape(scores)}")
    return np.where(np.isnan(x), np.inf, x)


def trimmed_mean(x, proportion: float = 0.25, axis=None) -> np.ndarray:
    """Mean after cutting ``int(proportion * n)`` of the lowest and of the highest values
    (``scipy.stats.trim_mean``'s definition; over all entries when ``axis`` is None, else
    along the last axis)."""
    a = np.asarray(x, dtype=np.float64)
    if axis is None:
        a = a.ravel()
    n = a.shape[-1]
    cut = int(proportion * n)
    s = np.sort(a, axis=-1)[..., cut:n - cut]
    with np.errstate(invalid="ignore"):
        return s.mean(axis=-1)


def iqm(scores) -> float:
    """Interquartile mean of all entries of ``scores`` (runs x episodes)."""
    return float(trimmed_mean(_matrix(scores), 0.25))


def _mean(a: np.ndarray) -> np.ndarray:
    return a.mean(axis=-1)


def _iqm_last(a: np.ndarray) -> np.ndarray:
    return trimmed_mean(a, 0.25, axis=-1)


STATISTICS = {"mean": _mean, "iqm": _iqm_last}


def stratified_bootstrap(scores, reps: int = DEFAULT_REPS, seed: int = 0, resample_episodes: bool = True) -> np.ndarray:
    """Bootstrap replicates of a (runs R, episodes E) matrix: an array (reps, R * E).

    Replicate b takes, for each of E episodes (the strata; themselves drawn with replacement
    when ``resample_episodes``), R runs drawn with replacement within that episode.
    """
    x = _matrix(scores)
    if not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps must be an integer >= 1, got {reps!r}")
    r, e = x.shape
    rng = np.random.default_rng(seed)
    cols = rng.integers(0, e, size=(reps, 1, e)) if resample_episodes else np.broadcast_to(np.arange(e), (reps, 1, e))
    rows = rng.integers(0, r, size=(reps, r, e))
    return x[rows, cols].reshape(reps, r * e)


def interval_estimate(scores, statistic: str = "iqm", reps: int = DEFAULT_REPS, confidence: float = DEFAULT_CONFIDENCE,
                      seed: int = 0, resample_episodes: bool = True) -> tuple[float, float, float]:
    """``(point, lo, hi)``: the statistic (``"iqm"`` or ``"mean"``) of all scores and its
    percentile confidence interval from :func:`stratified_bootstrap`."""
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {sorted(STATISTICS)}, got {statistic!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = _matrix(scores)
    f = STATISTICS[statistic]
    point = float(f(x.ravel()[None, :])[0])
    boot = f(stratified_bootstrap(x, reps, seed, resample_episodes))
    return point, *_percentiles(boot, confidence)


def _percentiles(boot: np.ndarray, confidence: float) -> tuple[float, float]:
    a = (1.0 - confidence) / 2.0
    if np.isinf(boot).any():  # np.quantile interpolates inf into NaN; take order statistics
        s = np.sort(boot)
        n = len(s)
        return float(s[int(math.floor(a * (n - 1)))]), float(s[int(math.ceil((1 - a) * (n - 1)))])
    lo, hi = np.quantile(boot, [a, 1.0 - a])
    return float(lo), float(hi)


def performance_profile(scores, taus, reps: int = DEFAULT_REPS, confidence: float = DEFAULT_CONFIDENCE, seed: int = 0,
                        resample_episodes: bool = True) -> dict:
    """Fraction of run x episode scores ``<= tau`` for each tau, with bootstrap bands.

    Returns ``{"tau": [...], "fraction": [...], "lo": [...], "hi": [...]}``.
    """
    x = _matrix(scores)
    taus = np.asarray(taus, dtype=np.float64).ravel()
    frac = (x.ravel()[:, None] <= taus[None, :]).mean(axis=0)
    boot = stratified_bootstrap(x, reps, seed, resample_episodes)  # (reps, R*E)
    bfrac = np.stack([(boot <= t).mean(axis=1) for t in taus], axis=1)  # (reps, T)
    a = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(bfrac, [a, 1.0 - a], axis=0)
    return {"tau": taus.tolist(), "fraction": frac.tolist(), "lo": lo.tolist(), "hi": hi.tolist()}


def run_spread(scores) -> dict:
    """Per-run means over episodes and their spread across runs."""
    x = _matrix(scores)
    per_run = x.mean(axis=1)
    return {"runs": int(x.shape[0]), "per_run_mean": per_run.tolist(), "min": float(per_run.min()),
            "median": float(np.median(per_run)), "max": float(per_run.max()),
            "std": float(per_run.std(ddof=1)) if x.shape[0] > 1 else 0.0}


def aggregate(scores, reps: int = DEFAULT_REPS, seed: int = 0) -> dict:
    """IQM and mean with 95 % CIs (runs and episodes resampled) and the spread across runs."""
    x = _matrix(scores)
    out = {"runs": int(x.shape[0]), "episodes": int(x.shape[1])}
    for stat in ("iqm", "mean"):
        p, lo, hi = interval_estimate(x, stat, reps=reps, seed=seed)
        out[stat] = p
        out[stat + "_ci95"] = [lo, hi]
    out["spread"] = run_spread(x)
    return out


def score_matrix(rows, metric: str, runs: list[str], scenario: str) -> tuple[np.ndarray, list[int]]:
    """``(scores[run, episode], episodes)`` of ``metric`` from benchmark result rows
    (``row["entrant"]`` in ``runs``, ``row["scenario"] == scenario``), on the episodes that
    every run flew (so the strata are the same episodes for every run)."""
    by_run: dict[str, dict[int, float]] = {r: {} for r in runs}
    for row in rows:
        if row.get("scenario") == scenario and row.get("entrant") in by_run:
            v = (row.get("metrics") or {}).get(metric)
            by_run[row["entrant"]][int(row["episode"])] = float("nan") if v is None else float(v)
    common = sorted(set.intersection(*(set(d) for d in by_run.values()))) if by_run else []
    if not common:
        raise ValueError(f"no episode of scenario {scenario!r} was flown by every run of {runs}")
    return np.array([[by_run[r][e] for e in common] for r in runs], dtype=np.float64), common


def plot_performance_profiles(profiles: dict, path, title: str = "", xlabel: str = "position RMSE (m)",
                              colors: dict | None = None) -> None:
    """One plot: ``profiles = {entrant: performance_profile(...)}``, log x axis, CI bands;
    ``colors``: ``{entrant: colour}`` (default: matplotlib's cycle in order)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for k, (name, p) in enumerate(profiles.items()):
        color = (colors or {}).get(name, f"C{k}")
        ax.plot(p["tau"], p["fraction"], color=color, label=name, lw=1.6)
        ax.fill_between(p["tau"], p["lo"], p["hi"], color=color, alpha=0.2, lw=0)
    ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of episodes <= error")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
