"""The one closed-loop runner (baselines.rollout): entrants, batching, scenarios side by side,
the episode's last row, and traces on/off giving the same records."""

import json

import numpy as np
import pytest

from quad_gym.baselines.rollout import controller_class, rollout, run_episodes

SHORT = dict(task="helix", wind="paper", randomize="paper", episode_length=1.0)


def _same(a, b):
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_batched_records_equal_one_episode_at_a_time_and_traces_do_not_change_them():
    seeds = [11, 12, 13]
    batch = run_episodes("pid", SHORT, seeds, skip=0.5)
    alone = [run_episodes("pid", SHORT, [s], skip=0.5).records[0] for s in seeds]
    assert batch.seeds == seeds
    assert all(_same(a, b) for a, b in zip(batch.records, alone))
    traced = run_episodes("pid", SHORT, seeds, skip=0.5, traces=True)
    assert traced.rollout is not None and batch.rollout is None
    assert all(_same(a, b) for a, b in zip(batch.records, traced.records))
    m = batch.records[0]
    for key in ("position_rmse", "position_max", "attitude_rmse_deg", "attitude_cmd_rmse_deg", "effort", "saturation",
                "chatter", "success", "terminated", "termination", "steps", "return"):
        assert key in m, key
    assert m["steps"] == 100 and not m["terminated"] and m["attitude_rmse_deg"] > m["attitude_cmd_rmse_deg"] > 0


def test_scenarios_flown_side_by_side_equal_each_flown_alone():
    hover = dict(task="hover", wind="gusts", randomize="none", episode_length=0.6)
    waypoints = dict(task="waypoints", wind="none", randomize="uniform15", episode_length=1.2)
    both = run_episodes("agdi", [hover, waypoints], [[1, 2], [3]], waypoint_tolerance=0.25)
    first = run_episodes("agdi", hover, [1, 2], waypoint_tolerance=0.25).records
    second = run_episodes("agdi", waypoints, [3], waypoint_tolerance=0.25).records
    assert both.seeds == [1, 2, 3]
    assert all(_same(a, b) for a, b in zip(both.records, first + second))
    assert [r["steps"] for r in both.records] == [60, 60, 120]


def test_a_built_controller_with_per_env_gains_is_flown_as_given():
    cls = controller_class("pid")
    base = cls.Gains()
    from dataclasses import replace

    from quad_gym import X4_FLYER

    soft = replace(base, kp_xy=0.5 * base.kp_xy)
    ctrl = cls(X4_FLYER, 0.01, 2)
    ctrl.set_env_gains(soft, np.array([1]))
    res = run_episodes(ctrl, SHORT, [5, 5])
    alone = run_episodes("pid", SHORT, [5], controller_kwargs={"gains": soft}).records[0]
    assert _same(res.records[1], alone) and not _same(res.records[0], alone)
    with pytest.raises(ValueError, match="num_envs=2"):
        run_episodes(ctrl, SHORT, [5, 6, 7])


def test_initial_state_starts_every_episode_at_rest_on_the_reference():
    res = run_episodes("se3", SHORT, [0, 1], initial_state={"velocity": (0.0, 0.0, 0.0)}, traces=True)
    r = res.rollout
    np.testing.assert_array_equal(r.measured[0, :, 3:6], 0.0)
    np.testing.assert_allclose(r.measured[0, :, 0:3], r.reference[0, :, 0:3], atol=1e-12)
    moving = run_episodes("se3", SHORT, [0], traces=True).rollout
    assert np.linalg.norm(moving.measured[0, 0, 3:6]) > 3.0  # by default the helix starts at speed


def test_the_last_row_of_an_episode_holds_nothing_of_the_next_one():
    """When an episode ends, the command-side rows computed from the next episode's first
    state (rotor command, attitude commands, controller internals) are NaN, not data."""
    r = rollout("agdi", num_envs=2, seed=3, **SHORT)
    last = int(np.flatnonzero(r.alive[:, 0]).max())
    assert last == 100
    diag = r.extras["diag"]
    assert np.all(np.isfinite(diag[:last])) and np.all(np.isnan(diag[last:]))
    assert np.all(np.isnan(r.omega_cmd[last])) and np.all(np.isnan(r.attitude_command[last]))
    assert np.all(np.isfinite(r.measured[last]))  # the final state of this episode
    ep = r.episode(0)
    assert ep["diag"].shape[0] == last + 1


def test_a_policy_flies_in_its_action_mode_and_has_the_reference_attitude_error():
    hover = dict(task="hover", wind="none", randomize="none", episode_length=0.5, action_mode="rotors")
    from quad_gym import X4_FLYER

    a_hover = 2.0 * (X4_FLYER.hover_omega - X4_FLYER.omega_min) / (X4_FLYER.omega_max - X4_FLYER.omega_min) - 1.0
    res = run_episodes(lambda obs: np.full((obs.shape[0], 4), a_hover), hover, [0], traces=True)
    m = res.records[0]
    np.testing.assert_allclose(res.rollout.omega_cmd[:-1, 0], X4_FLYER.hover_omega, rtol=1e-12)
    assert m["position_max"] < 1e-6 and m["attitude_rmse_deg"] < 1e-6  # hovering exactly at the reference
    assert np.isnan(m["attitude_cmd_rmse_deg"]) and m["chatter"] == pytest.approx(0.0, abs=1e-9)


def test_rollout_takes_a_controller_factory_and_run_episodes_a_class():
    from functools import partial

    from quad_gym.baselines.pid import PID

    factory = partial(PID, gains=PID.Gains())
    a = rollout(factory, num_envs=1, seed=4, **SHORT)
    b = run_episodes(PID, SHORT, [4], traces=True).rollout
    np.testing.assert_array_equal(a.omega_cmd, b.omega_cmd)


def _close_records(a, b, rtol=1e-12):
    """Same keys in the same order; floats equal to ``rtol`` relative (NaN == NaN), the rest equal."""
    assert list(a) == list(b)
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, float):
            assert (np.isnan(x) and np.isnan(y)) or x == pytest.approx(y, rel=rtol, abs=0.0), (key, x, y)
        else:
            assert x == y, (key, x, y)


def test_streamed_metrics_equal_the_per_episode_ones():
    """run_episodes(streaming=True) sums the metrics over blocks of steps as the batch flies
    (quad_gym.metrics.MetricStream); every record equals episode_metrics' on the full time
    series: episodes of different lengths side by side (a hover that ends first, runs
    terminated before ``skip``, blocks of 64 steps crossed), with the steady-state chatter."""
    from quad_gym.baselines.pid import PID
    from quad_gym.vehicle import X4_FLYER

    hover = dict(task="hover", wind="gusts", randomize="uniform15", episode_length=0.7)
    helix = dict(task="helix", wind="paper", randomize="paper", episode_length=1.6)
    tight = dict(helix, max_position_error=0.02)  # ends early: out of bounds before skip
    groups, seeds = [hover, helix, tight], [[1, 2], [3, 4, 5], [6, 7]]
    kw = dict(skip=0.5, steady_after=0.3, initial_state={"velocity": (0.0, 0.0, 0.0)})
    full = run_episodes(PID(X4_FLYER, 0.01, 7), groups, seeds, **kw).records
    streamed = run_episodes(PID(X4_FLYER, 0.01, 7), groups, seeds, streaming=True, **kw).records
    assert [r["terminated"] for r in full] == [False] * 5 + [True] * 2
    assert all(r["steps"] < 50 for r in full[5:]) and full[2]["steps"] == 160 > 64
    for a, b in zip(full, streamed):
        _close_records(a, b)
    # Asked for fewer metrics, the stream leaves the others out and computes the same values.
    keys = ("position_rmse", "terminated", "attitude_cmd_rmse_deg", "chatter")
    few = run_episodes(PID(X4_FLYER, 0.01, 7), groups, seeds, streaming=True, metrics=keys, **kw).records
    assert "attitude_rmse_deg" not in few[0] and "effort" not in few[0] and "saturation" not in few[0]
    for a, b in zip(full, few):
        for key in keys:
            assert a[key] == pytest.approx(b[key], rel=1e-12, abs=0.0)
    with pytest.raises(ValueError, match="keys"):
        run_episodes("pid", helix, [3], streaming=True, metrics=("no_such_metric",))


def test_scenarios_with_different_kernel_settings_fly_in_one_batch_as_each_alone():
    """The runner fuses a controller's scenarios into one batch, one kernel call per run of
    consecutive scenarios with equal settings: here two settings (tilt limits: the first
    three scenarios share one batch, the last has its own), with a scenario that ends first
    in the middle (then the scenarios around it are stepped apart); every streamed record is
    bit-identical to its scenario flown alone."""
    from quad_gym.baselines.pid import PID
    from quad_gym.vehicle import X4_FLYER

    a = dict(task="helix", wind="paper", randomize="uniform15", episode_length=0.9, max_tilt_deg=80.0)
    short = dict(task="hover", wind="gusts", randomize="uniform15", episode_length=0.3, max_tilt_deg=80.0)
    b = dict(a, max_tilt_deg=60.0)
    groups, seeds = [a, short, a, b], [[1, 2], [3], [4], [5, 6]]
    kw = dict(skip=0.2, steady_after=0.1, initial_state={"velocity": (0.0, 0.0, 0.0)}, streaming=True)
    together = run_episodes(PID(X4_FLYER, 0.01, 6), groups, seeds, **kw).records
    alone = [r for g, ss in zip(groups, seeds) for r in run_episodes(PID(X4_FLYER, 0.01, len(ss)), g, ss, **kw).records]
    assert [r["steps"] for r in together] == [90, 90, 30, 90, 90, 90]
    assert all(_same(x, y) for x, y in zip(together, alone))


def test_streamed_records_can_keep_some_time_series():
    """traces=("measured",) with streaming: the streamed records, plus the true-state series
    equal to the full traces' (NaN after each episode's end)."""
    tight = dict(SHORT, max_position_error=0.02)  # ends early (from rest, the reference moves on)
    groups, seeds, rest = [SHORT, tight], [[1, 2], [3]], {"velocity": (0.0, 0.0, 0.0)}
    full = run_episodes("pid", groups, seeds, traces=True, initial_state=rest)
    some = run_episodes("pid", groups, seeds, traces=("measured",), streaming=True, initial_state=rest)
    streamed = run_episodes("pid", groups, seeds, streaming=True, initial_state=rest).records
    assert some.records[2]["terminated"] and all(_same(x, y) for x, y in zip(some.records, streamed))
    np.testing.assert_array_equal(some.rollout.alive, full.rollout.alive)
    np.testing.assert_array_equal(some.rollout.measured, full.rollout.measured)
    assert some.rollout.omega_cmd.shape[0] == 1  # not kept: a placeholder row
    with pytest.raises(ValueError, match="traces"):
        run_episodes("pid", SHORT, [1], traces=("no_such_series",), streaming=True)


def test_a_repeated_streamed_run_starts_from_its_kept_reset_and_flies_the_same():
    """A controller's streamed run keeps its batch just after the reset (keyed on the envs'
    configs, the seeds and the initial state); the same run again starts from a copy of it
    (no env reset) and gives the same records; another initial state is another reset."""
    from quad_gym.baselines import rollout as R

    R._RESET_CACHE.clear()
    groups, seeds, rest = [SHORT, dict(SHORT, randomize="uniform15")], [[1, 2], [3]], {"velocity": (0.0, 0.0, 0.0)}
    first = run_episodes("pid", groups, seeds, streaming=True, initial_state=rest).records
    assert len(R._RESET_CACHE) == 1
    kept = [x.copy() for x in R._RESET_CACHE[next(iter(R._RESET_CACHE))][4][0][2]]
    again = run_episodes("pid", groups, seeds, streaming=True, initial_state=rest).records
    assert len(R._RESET_CACHE) == 1 and all(_same(a, b) for a, b in zip(first, again))
    for a, b in zip(kept, R._RESET_CACHE[next(iter(R._RESET_CACHE))][4][0][2]):
        np.testing.assert_array_equal(a, b)  # flying did not touch the kept arrays
    other = run_episodes("pid", groups, seeds, streaming=True).records
    assert len(R._RESET_CACHE) == 2 and not _same(other[0], first[0])


def test_a_policy_and_a_controller_record_the_plants_their_seeds_drew():
    """``params_true`` is the plant each episode flew (drawn at its reset), for the vector envs
    a policy flies as for a controller's fused batch: the same seeds, the same plants."""
    from quad_gym.baselines.rollout import policy_rollout

    kw = dict(SHORT, randomize="uniform15", episode_length=0.05)
    flown = policy_rollout(lambda obs: np.zeros((obs.shape[0], 4)), [3, 4], dict(kw, action_mode="residual"))
    ctrl = rollout("pid", num_envs=2, seed=[3, 4], **kw)
    np.testing.assert_array_equal(flown.params_true, ctrl.params_true)
    assert not np.array_equal(flown.params_true[0], flown.params_true[1])


@pytest.mark.parametrize("mode", ["rotors", "wrench", "rates", "residual"])
def test_the_batched_action_map_is_the_per_env_map_row_by_row(mode):
    # quad_gym.envs.action_map.actions_to_omegas: what the runners call once per step for a policy's
    # recorded rotor commands; every row must be action_to_omega's, bit for bit
    from quad_gym.envs.action_map import action_to_omega, actions_to_omegas
    from quad_gym.envs.vector_env import QuadAGDIVectorEnv

    env = QuadAGDIVectorEnv(num_envs=37, randomize="uniform15", action_mode=mode)
    env.reset(seed=4)
    b = env.batch
    rng = np.random.default_rng(0)
    a, rates = rng.uniform(-1, 1, (37, 4)), rng.normal(0.0, 2.0, (37, 3))
    one, batched = np.zeros((37, 4)), np.zeros((37, 4))
    for n in range(37):
        action_to_omega(a[n], b.mode, b.base_cmd[n], b.limits, b.nominal[n], rates[n], one[n])
    actions_to_omegas(a, b.mode, b.base_cmd, b.limits, b.nominal, rates, batched)
    assert np.array_equal(one, batched)
    assert len(np.unique(batched)) > 37  # rows differ: per-env plants, actions and rates were used
