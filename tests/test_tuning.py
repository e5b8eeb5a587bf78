"""The tuners on the shared runner: objective terms, per-candidate batching, the search engines."""

import math

import numpy as np
import pytest

from quad_gym.baselines.agdi import AGDIGains
from quad_gym.baselines.tuning import agdi as TA
from quad_gym.baselines.tuning import pid_se3 as TP
from quad_gym.baselines.tuning.objective import Weights, run_score
from quad_gym.baselines.tuning.search import evolution_strategy, random_search

SHORT = [TA.Scenario("hover", "hover", "moderate_turbulence", "uniform15", 0.0, 1.0, 0.5),
         TA.Scenario("helix", "helix", "paper", "paper", 0.0, 1.5, 2.0, 2e-4)]  # with attitude-sensor noise


def test_run_score_weighs_the_terms_and_penalises_crashes():
    r = {"terminated": False, "position_rmse": 0.1, "attitude_cmd_rmse_deg": 2.0, "chatter": 1.0,
         "chatter_steady": 0.5}
    assert run_score(r, Weights(chatter_steady=0.0)) == pytest.approx(0.1 + 0.2 * 2.0 + 0.03 * 1.0)
    # The steady-state chatter term (default 0.1 per rad/s, after 5 s: no start transient).
    assert Weights().chatter_steady == 0.1 and Weights().steady_after == 5.0
    assert run_score(r, Weights()) == pytest.approx(0.1 + 0.4 + 0.03 + 0.1 * 0.5)
    assert run_score(dict(r, chatter_steady=math.nan), Weights(chatter_steady=0.4)) == pytest.approx(0.53)
    assert run_score(dict(r, terminated=True), Weights()) == 100.0
    assert run_score(dict(r, position_rmse=math.nan), Weights(crash_penalty=7.0)) == 7.0
    assert run_score(dict(r, position_rmse=1e9), Weights()) == 100.0  # capped


def test_each_candidate_scores_as_if_flown_alone():
    """Per-env gains, scenarios side by side and the sensor-noise streams (one per scenario
    and seed, shared by the candidates) make a candidate's score independent of the others."""
    g0 = AGDIGains()
    g1 = g0.replace(c1=0.5 * g0.c1, c3=0.5 * g0.c3)
    both, records, labels, cand = TA.evaluate([g0, g1], SHORT, [0, 1])
    assert [lab[0] for lab in labels] == ["hover"] * 4 + ["helix"] * 4 and list(cand) == [0, 0, 1, 1] * 2
    alone = [TA.evaluate([g], SHORT, [0, 1])[0][0] for g in (g0, g1)]
    np.testing.assert_array_equal(both, alone)
    assert both[0] != both[1] and np.all(np.isfinite(both))
    s = TA.summarize(records, labels, cand, gi=1)
    assert set(s) == {"hover", "helix"} and s["helix"]["runs"] == 2 and s["helix"]["crashes"] == 0


def test_random_search_keeps_the_incumbent_unless_a_candidate_is_better():
    target = np.array([0.3, -0.2])
    evals = []

    def evaluate(cands):
        evals.append(len(cands))
        return np.array([float(np.sum((c - target) ** 2)) for c in cands])

    def perturb(x, rng, step):
        return x + step * rng.standard_normal(2)

    best, obj = random_search(np.zeros(2), evaluate, perturb, iters=40, pop=6, step=0.3,
                              rng=np.random.default_rng(0), log=lambda m: None)
    assert obj < 0.13 * 0.5 and obj == pytest.approx(float(np.sum((best - target) ** 2)))
    assert evals == [1] + [6] * 40
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)
    vec, obj2, trace = evolution_strategy(np.zeros(2), lo, hi, lambda p: np.sum((p - target) ** 2, axis=1), 16, 30,
                                          0.3, 0.95, np.random.default_rng(0), log=lambda m: None)
    assert obj2 < 1e-3 and len(trace) == 30 and np.all((vec >= lo) & (vec <= hi))
    assert all(b["best"] >= a["best"] for a, b in zip(trace[1:], trace))  # elitism: never worse


def test_pid_objective_flags_a_slow_loop_and_counts_the_lag_plants():
    from quad_gym.baselines.pid import PIDGains

    groups = TP.plant_groups(0, 2, 2, 0.15, 0.05)
    assert [len(g[1]) for g in groups] == [2, 1, 1] and [g[2] for g in groups] == [False, True, True]
    good = PIDGains().to_array()
    names = [f for f in PIDGains.__dataclass_fields__]
    weak = good.copy()
    weak[names.index("kp_xy")] *= 0.05  # a position loop 20x too soft: the helix is not followed
    ev = TP.evaluate("pid", np.stack([good, weak]), groups, duration=6.0, recovery=False)
    assert ev["pos_rmse"].shape == (2, 4) and ev["is_lag"].tolist() == [False, False, True, True]
    assert ev["objective"][0] < 0.2 < ev["objective"][1]
    assert not ev["crashed"][0].any()
