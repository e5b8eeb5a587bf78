"""``quad-gym bench`` with no flags (issue 29 item 2): the quick suite, its progress, one bar per entrant."""

import io
import json

import numpy as np
import pytest

import quad_gym.bench as B
import quad_gym.bench.cli as C
from quad_gym.baselines.rollout import controller_names
from quad_gym.bench.progress import JobProgress, format_seconds
from quad_gym.bench.scenarios import DEFAULT_SCENARIOS, FULL_EPISODES, QUICK_EPISODES, SUITES

QUIET = dict(progress=False, plots=False, shipped=False, log=lambda m: None)


def _spy(monkeypatch):
    """The keyword arguments ``quad-gym bench`` hands to ``run_bench``, which is stopped before it flies."""
    seen = {}

    def spy(out, **kw):
        seen.update(kw)
        raise KeyboardInterrupt  # stop before flying anything

    monkeypatch.setattr(C, "run_bench", spy)
    monkeypatch.setattr("sys.stdout", io.StringIO())
    return seen


def test_no_flags_is_the_quick_suite_of_everything(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    seen = _spy(monkeypatch)
    assert C.main([]) == 130
    assert seen["episodes"] == QUICK_EPISODES == SUITES["quick"].episodes < FULL_EPISODES
    assert seen["scenarios"] == list(DEFAULT_SCENARIOS) and seen["controllers"] == list(controller_names())
    assert seen["shipped"] is True and seen["full"] is False
    assert seen["job_lines"] is True and seen["progress"] is False  # no terminal: one line per job


def test_suite_full_is_the_readme_protocol_and_episodes_overrides(monkeypatch):
    seen = _spy(monkeypatch)
    C.main(["--suite", "full"])
    assert seen["episodes"] == FULL_EPISODES == B.plan.DEFAULT_EPISODES == 32
    C.main(["--suite", "full", "--episodes", "7"])
    assert seen["episodes"] == 7
    C.main(["--no-progress"])
    assert seen["job_lines"] is False and seen["progress"] is False


def _metrics(rows):
    return {(r["scenario"], r["entrant"], r["seed"]): json.dumps(r["metrics"], sort_keys=True) for r in rows}


def test_quick_rows_are_the_first_rows_of_a_longer_run_bit_for_bit(tmp_path):
    kw = dict(scenarios=("hover_gusts", "hard"), controllers=("agdi",), length_cap=0.6, workers=1, report=False, **QUIET)
    quick = _metrics(B.run_bench(tmp_path / "q", episodes=2, chunk=2, **kw)["rows"])
    full = _metrics(B.run_bench(tmp_path / "f", episodes=3, chunk=3, **kw)["rows"])
    assert len(quick) == 4 and len(full) == 6
    assert quick == {k: full[k] for k in quick}


class _Job:
    def __init__(self, n, cost, name="agdi"):
        self.seeds, self.cost, self.scenario = tuple(range(n)), cost, "hover_gusts"
        self.label, self.episode_count = name, n


def test_job_lines_count_jobs_and_episodes_and_weigh_the_eta_by_cost():
    lines = []
    p = JobProgress([_Job(4, 3.0), _Job(4, 1.0), _Job(4, 1.0)], lines=True, log=lines.append)
    assert p.eta() is None  # nothing back yet
    p.t0 -= 60.0  # as if the first job came back after 60 s (the kernels loading)
    p.update(_Job(4, 3.0))
    assert p.eta() == pytest.approx(40.0, rel=0.05)  # 3 of 5 cost units in 60 s: 2 units left, 40 s
    p.t_first -= 4.0  # the next job, 1 unit, 4 s after the first: the rate since then
    p.update(_Job(4, 1.0, "pid"), ok=False)
    assert p.eta() == pytest.approx(4.0, rel=0.05)  # 1 unit left at 1 unit per 4 s
    p.update(_Job(4, 1.0))
    p.close()
    assert len(lines) == 3
    assert lines[0].startswith("bench: job 1/3 done: hover_gusts / agdi, 4 episodes; 4/12 episodes, 60 s elapsed")
    assert lines[1].startswith("bench: job 2/3 FAILED: hover_gusts / pid") and "4/12 episodes" in lines[1]
    assert format_seconds(42.4) == "42 s" and format_seconds(125) == "2 min 05 s"


def test_the_bar_is_redrawn_every_second_before_any_job_is_back(monkeypatch):
    pytest.importorskip("tqdm")
    import tqdm.auto

    texts = []
    real = tqdm.auto.tqdm

    class Recording(real):
        def set_postfix_str(self, s="", refresh=True):
            texts.append(s)
            return super().set_postfix_str(s, refresh)

    monkeypatch.setattr(tqdm.auto, "tqdm", Recording)
    p = JobProgress([_Job(4, 1.0)] * 3, bar=True, refresh_s=0.05)
    import time

    time.sleep(0.3)
    n_before = len(texts)
    p.update(_Job(4, 1.0))
    p.close()
    assert n_before >= 3 and "jobs 0/3" in texts[0] and "load the kernels" in texts[0]
    assert "jobs 1/3; ETA" in texts[-1] and p._bar.n == 4 and p._bar.total == 12


def test_every_entrant_keeps_one_colour_and_a_set_shares_it():
    from quad_gym.bench.report import group_colors

    plan = type("P", (), {})()
    plan.entrants = [type("E", (), {"name": n})() for n in ("agdi", "pid", "s.seed0", "s.seed1", "mine")]
    plan.sets = {"s": ["s.seed0", "s.seed1"]}
    c = group_colors(plan)
    assert c["s.seed0"] == c["s.seed1"] == c["s"]
    assert len({c["agdi"], c["pid"], c["s"], c["mine"]}) == 4
    plan.entrants = plan.entrants[1:]  # another run without agdi: the others keep theirs
    assert group_colors(plan)["pid"] == c["pid"]


def test_bars_are_one_per_entrant_with_the_aggregate_iqm_and_runs_as_dots(tmp_path):
    pytest.importorskip("matplotlib")
    from quad_gym.bench.aggregate import aggregate_rows
    from quad_gym.bench.plots import _group_values, _plt, plot_bars
    from quad_gym.bench.report import group_colors

    res = B.run_bench(tmp_path, scenarios=("hover_gusts",), controllers=("agdi", "pid"), episodes=4, length_cap=0.6,
                      workers=1, report=False, **QUIET)
    rows, plan = res["rows"], res["plan"]
    agg = aggregate_rows(rows, plan)["hover_gusts"]
    for name in ("agdi", "pid"):
        v, (lo, hi), per_run = _group_values(rows, [name], "hover_gusts", "position_rmse", False)
        assert v == agg[name]["position_rmse"]["iqm"] and [lo, hi] == agg[name]["position_rmse"]["iqm_ci95"]
        mine = sorted(r["metrics"]["position_rmse"] for r in rows if r["entrant"] == name)
        assert per_run == [pytest.approx(np.mean(mine[1:3]))]  # one run: its IQM over 4 episodes
    plt = _plt()
    drawn = {}
    real_savefig = plt.Figure.savefig

    def keep(fig, path, *a, **k):
        ax = fig.axes[0]
        drawn["bars"] = [(p.get_x() + p.get_width() / 2, p.get_height(), p.get_facecolor()) for p in ax.patches]
        from matplotlib.collections import PathCollection  # the scatter of runs, not the error bars

        drawn["dots"] = sum(len(c.get_offsets()) for c in ax.collections if isinstance(c, PathCollection))
        return real_savefig(fig, path, *a, **k)

    plt.Figure.savefig = keep
    try:
        plot_bars(plt, "position_rmse", "pos RMSE", "m", 1.0, True, rows, plan, group_colors(plan), tmp_path / "b.png")
    finally:
        plt.Figure.savefig = real_savefig
    assert [round(x) for x, _, _ in drawn["bars"]] == [0, 1] and drawn["dots"] == 2
    assert [h for _, h, _ in drawn["bars"]] == [agg[n]["position_rmse"]["iqm"] for n in ("agdi", "pid")]
    assert (tmp_path / "b.png").stat().st_size > 0


def test_error_band_is_the_percentile_bootstrap_of_the_mean_with_ended_episodes():
    """plots._bootstrap_band: the vectorised quantile equals numpy's nanquantile of the resampled
    means (to rounding), NaN where every resampled episode had ended."""
    import warnings

    from quad_gym.bench.plots import _bootstrap_band

    rng = np.random.default_rng(1)
    E = rng.random((6, 300))
    E[2, 200:] = np.nan  # one episode ended at 2 s
    E[:, 290:] = np.nan  # all of them at 2.9 s
    mean, lo, hi = _bootstrap_band(E)
    idx = np.random.default_rng(0).integers(0, 6, size=(400, 6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        means = np.nanmean(E[idx], axis=1)
        ref = np.nanquantile(means, [0.025, 0.975], axis=0)
    np.testing.assert_allclose(np.vstack([lo, hi]), ref, rtol=0, atol=1e-12)
    assert np.isnan(lo[290:]).all() and np.isfinite(lo[:290]).all()
    assert np.all(lo[:290] <= mean[:290]) and np.all(mean[:290] <= hi[:290])
