"""QuadAGDIVectorEnv: same-step autoreset, seeding, and bit-for-bit agreement with N single envs."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import quad_gym  # noqa: F401  (registers QuadAGDI-v0)
from quad_gym.envs.kernel import REASONS
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.vehicle import PARAM_NAMES, X4_FLYER

# Vector info key -> single env info key (same numbers, batch first).
KEYS = {
    "position": "position", "velocity": "velocity", "euler": "euler", "body_rates": "body_rates",
    "rotor_speeds": "rotor_speeds", "wind": "wind", "time": "time", "tilt": "tilt", "measured": "measured",
    "reference_vector": "reference_vector",
}
HOVER = 2.0 * (X4_FLYER.hover_omega - X4_FLYER.omega_min) / (X4_FLYER.omega_max - X4_FLYER.omega_min) - 1.0


def _vec(n, **kw):
    return gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point",
                       **{"autoreset_mode": AutoresetMode.SAME_STEP, **kw})


def _actions(rng, n):
    """Hover plus noise, and now and then a hard push that ends the episode early."""
    a = HOVER + rng.normal(0.0, 0.08, (n, 4))
    crash = rng.random(n) < 0.05
    a[crash] = rng.choice([-1.0, 1.0], (crash.sum(), 4)) * 1.5
    return a


def _params_vector(info):
    return np.array([info["params"]["true"][k] for k in PARAM_NAMES])


def test_make_vec_returns_the_native_vector_env():
    env = _vec(3)
    assert isinstance(env.unwrapped, QuadAGDIVectorEnv)
    assert env.num_envs == 3
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.single_action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert env.action_space.shape == (3, 4) and env.observation_space.shape == (3, 30)
    obs, infos = env.reset(seed=0)
    assert obs.shape == (3, 30) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert infos["position"].shape == (3, 3) and infos["params_true"].shape == (3, len(PARAM_NAMES))


CASES = [
    pytest.param(dict(task="hover", wind="moderate_turbulence", randomize="uniform15", initial_noise=0.3,
                      episode_length=0.25), id="hover-moderate_turbulence"),
    pytest.param(dict(task="random", wind="paper", randomize="uniform30", initial_noise=0.2, episode_length=0.3),
                 id="random-paper"),
    pytest.param(dict(task="random", wind="paper", randomize="paper", episode_length=0.2, action_mode="wrench"),
                 id="random-paper-wrench"),
    pytest.param(dict(task="random", wind="paper", randomize="uniform30", episode_length=0.3, action_mode="rates"),
                 id="random-paper-rates"),
    # Residual mode: the final observation's last 4 entries (the reference controller's
    # command) must be the ones the single env returns at its last step.
    pytest.param(dict(task="hover", wind="paper", randomize="uniform15", episode_length=0.2, action_mode="residual"),
                 id="residual-hover-paper"),
    # The acceleration residual (its controller runs inside step(); AGDI's states must reset
    # with each episode), through the action low-pass.
    pytest.param(dict(task="random", wind="paper", randomize="uniform15", episode_length=0.2,
                      action_mode="residual_accel", action_time_constant=0.03), id="residual_accel-random-paper"),
    pytest.param(dict(task="hover", wind="moderate_turbulence", randomize="uniform15", episode_length=0.2,
                      action_time_constant=0.05, action_filter_order=2), id="two-stage-low-pass"),
]


def _case_kwargs(case, stub_controller):
    kw = dict(case)
    if kw.get("action_mode") == "residual":
        kw["reference_controller"] = stub_controller
    return kw


@pytest.mark.parametrize("case", CASES)
def test_batched_equals_sequential_single_envs_bit_for_bit(case, stub_controller):
    kw = _case_kwargs(case, stub_controller)
    n, seed, steps = 4, 100, 90
    venv = _vec(n, **kw)
    singles = [gym.make("QuadAGDI-v0", **kw) for _ in range(n)]
    obs, infos = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=seed + i)
        assert np.array_equal(obs[i], o)
        assert np.array_equal(infos["params_true"][i], _params_vector(info))
        for vk, sk in KEYS.items():
            assert np.array_equal(infos[vk][i], info[sk]), vk
    rng = np.random.default_rng(7)
    resets = 0
    for _ in range(steps):
        a = _actions(rng, n)
        obs, rew, term, trunc, infos = venv.step(a)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(a[i])
            assert r == rew[i] and te == term[i] and tr == trunc[i]
            if te or tr:
                resets += 1
                assert infos["_final_obs"][i] and infos["_final_info"][i]
                assert np.array_equal(infos["final_obs"][i], o), "final_obs"
                for vk, sk in KEYS.items():
                    assert np.array_equal(infos["final_info"][vk][i], info[sk]), vk
                assert infos["final_info"]["termination"][i] == info["termination"]
                o, info = env.reset()
            else:
                if "_final_obs" in infos:
                    assert not infos["_final_obs"][i] and not infos["_final_info"][i]
                assert infos["termination"][i] == info["termination"]
            assert np.array_equal(obs[i], o), "obs"
            for vk, sk in KEYS.items():
                assert np.array_equal(infos[vk][i], info[sk]), vk
        assert np.array_equal(venv.unwrapped.batch.params, np.stack([e.unwrapped.batch.params[0] for e in singles]))
    assert resets >= 2 * n  # several autoresets of every kind happened


def _sync(n, kw):
    return SyncVectorEnv([lambda: gym.make("QuadAGDI-v0", **kw) for _ in range(n)], autoreset_mode=AutoresetMode.SAME_STEP)


@pytest.mark.parametrize("case", [c.values[0] for c in CASES[:2]], ids=[c.id for c in CASES[:2]])
def test_same_step_autoreset_agrees_with_gymnasium_sync_vector_env(case):
    n, seed = 3, 17
    venv, sync = _vec(n, **case), _sync(n, case)
    assert sync.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    o1, i1 = venv.reset(seed=seed)
    o2, i2 = sync.reset(seed=seed)
    assert np.array_equal(o1, o2)
    rng = np.random.default_rng(3)
    done_steps = 0
    for _ in range(120):
        a = _actions(rng, n)
        o1, r1, te1, tr1, i1 = venv.step(a)
        o2, r2, te2, tr2, i2 = sync.step(a)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        done = te1 | tr1
        # Top level: the returned obs/info of a finished env are those of its new episode.
        for key in ("position", "velocity", "rotor_speeds", "time", "wind"):
            assert np.array_equal(i1[key], i2[key]), key
        assert list(i1["termination"]) == list(i2["termination"])
        assert [REASONS[c] for c in i1["termination_code"]] == list(i2["termination"])
        assert ("final_obs" in i1) == ("final_obs" in i2) == done.any()
        if done.any():
            done_steps += 1
            assert np.array_equal(i1["_final_obs"], i2["_final_obs"])
            assert np.array_equal(i1["_final_info"], i2["_final_info"])
            for i in np.flatnonzero(done):
                assert np.array_equal(i1["final_obs"][i], i2["final_obs"][i])
                f2 = i2["final_info"]
                assert f2["_position"][i]
                for key in ("position", "velocity", "euler", "time", "tilt"):
                    assert np.array_equal(i1["final_info"][key][i], f2[key][i]), key
                assert i1["final_info"]["termination"][i] == f2["termination"][i]
                assert i1["time"][i] == 0.0  # new episode
            for i in np.flatnonzero(~done):
                assert i1["final_obs"][i] is None and i2["final_obs"][i] is None
    assert done_steps >= 3


def test_autoreset_reports_the_new_episodes_params_like_sync_vector_env():
    """SyncVectorEnv gives the new episode's reset info (with ``params``) at an autoreset; the
    native env documents ``params_true`` as each env's plant parameters, so after an
    autoreset it must hold the new episode's plant, not be missing or stale."""
    kw = dict(task="hover", wind="none", randomize="uniform30", episode_length=0.05)
    n = 3
    venv, sync = _vec(n, **kw), _sync(n, kw)
    venv.reset(seed=1)
    sync.reset(seed=1)
    a = np.full((n, 4), HOVER)
    for _ in range(5):
        _, _, te, tr, i1 = venv.step(a)
        _, _, _, _, i2 = sync.step(a)
        if (te | tr).any():
            break
    assert (te | tr).all()
    expected = np.stack([[i2["params"]["true"][k][i] for k in PARAM_NAMES] for i in range(n)])
    assert np.array_equal(expected, venv.unwrapped.batch.params[:, :len(PARAM_NAMES)])  # the new episodes' plants
    assert "params_true" in i1, "params of the new episodes are not reported at an autoreset"
    assert np.array_equal(i1["params_true"], expected)


def test_reset_with_a_list_of_seeds():
    kw = dict(task="random", wind="moderate_turbulence", randomize="uniform15")
    seeds = [5, 912, 31, 5]
    venv = _vec(4, **kw)
    obs, infos = venv.reset(seed=seeds)
    for i, s in enumerate(seeds):
        o, info = gym.make("QuadAGDI-v0", **kw).reset(seed=s)
        assert np.array_equal(obs[i], o)
        assert np.array_equal(infos["params_true"][i], _params_vector(info))
    b = venv.unwrapped.batch
    assert np.array_equal(b.params[0], b.params[3]) and np.array_equal(b.task_params[0], b.task_params[3])
    assert not np.array_equal(b.params[0], b.params[1]) and not np.array_equal(b.task_params[0], b.task_params[2])
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2, 3])
    # An int seed s means s, s+1, ...
    _, i_int = venv.reset(seed=40)
    _, i_list = venv.reset(seed=[40, 41, 42, 43])
    assert np.array_equal(i_int["params_true"], i_list["params_true"])
    assert np.array_equal(i_int["wind"], i_list["wind"])


def test_per_env_draws_differ_across_envs():
    venv = _vec(6, task="random", wind=dict(preset="moderate_turbulence", random_direction=True),
                randomize="uniform30", initial_noise=0.5)
    obs, infos = venv.reset(seed=0)
    b = venv.unwrapped.batch
    for arr in (b.params, b.task_params, b.wind_params, b.state, infos["wind"], obs):
        rows = {tuple(np.asarray(r).ravel()) for r in arr}
        assert len(rows) == 6
    assert len(set(b.noise_keys.tolist())) == 6
    # The nominal (controller-facing) parameters are the same for all.
    assert np.all(b.nominal == X4_FLYER.to_array())


@pytest.mark.parametrize("n", [0, -1, 1.5, True])
def test_num_envs_must_be_a_positive_integer(n):
    with pytest.raises(ValueError, match="num_envs"):
        QuadAGDIVectorEnv(num_envs=n)


def test_make_vec_with_zero_envs_raises():
    with pytest.raises(ValueError, match="num_envs"):
        _vec(0)


@pytest.mark.parametrize("shape", [(2, 4), (3, 3), (4,), (3, 4, 1), (1, 4)])
def test_mismatched_action_batch_shape_raises(shape):
    venv = _vec(3)
    venv.reset(seed=0)
    before = venv.unwrapped.batch.state.copy()
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros(shape))
    assert np.array_equal(venv.unwrapped.batch.state, before)


@pytest.mark.parametrize("bad_env, value", [(0, np.nan), (2, np.inf), (3, -np.inf)])
def test_non_finite_action_names_the_env_and_moves_no_env(bad_env, value):
    venv = _vec(4, wind="paper", randomize="uniform15")
    venv.reset(seed=0)
    venv.step(np.full((4, 4), HOVER))
    b = venv.unwrapped.batch
    names = ("state", "t", "steps", "wind_state", "prev_action", "obs", "info", "airborne", "reward", "terminated", "params")
    before = {k: getattr(b, k).copy() for k in names}
    a = np.full((4, 4), HOVER)
    a[bad_env, 1] = value
    with pytest.raises(ValueError, match=rf"actions\[{bad_env}\]"):
        venv.step(a)
    for k in names:
        assert np.array_equal(getattr(b, k), before[k]), k
    # The episode goes on exactly as if the bad call never happened.
    ref = _vec(4, wind="paper", randomize="uniform15")
    ref.reset(seed=0)
    ref.step(np.full((4, 4), HOVER))
    o1 = venv.step(np.full((4, 4), HOVER))[0]
    o2 = ref.step(np.full((4, 4), HOVER))[0]
    assert np.array_equal(o1, o2)


def test_rejected_reset_leaves_every_env_untouched():
    kw = dict(task="random", wind="paper", randomize="uniform15")
    venv, ref = _vec(3, **kw), _vec(3, **kw)
    venv.reset(seed=8)
    ref.reset(seed=8)
    b = venv.unwrapped.batch
    names = ("state", "params", "task_params", "wind_params", "wind_state", "noise_keys", "t", "steps", "obs", "info")
    before = {k: getattr(b, k).copy() for k in names}
    with pytest.raises(ValueError, match="position"):
        venv.reset(options={"initial_state": {"position": [0.0, 0.0, -1.0]}})
    changed = [k for k in names if not np.array_equal(getattr(b, k), before[k])]
    assert changed == [], f"a rejected reset changed {changed}"
    a = np.full((3, 4), HOVER)
    for _ in range(3):
        assert np.array_equal(venv.step(a)[0], ref.step(a)[0])


def test_vector_env_validates_like_the_single_env():
    for kw, name in ((dict(task="loop"), "task"), (dict(wind="storm"), "wind"), (dict(action_mode="x"), "action_mode"),
                     (dict(physics_rate=333.0), "physics_rate"), (dict(render_mode="rgb_array"), "render")):
        with pytest.raises(ValueError, match=name):
            QuadAGDIVectorEnv(num_envs=2, **kw)


def test_one_info_schema_for_the_native_and_the_gymnasium_vector_env():
    """Same keys, shapes, values and types as SyncVectorEnv over QuadAGDI-v0 (Gymnasium's own
    vector form of the single env's info), masks included; termination compares to names."""
    kw = dict(task="waypoints", wind="gusts", randomize="uniform15", max_tilt_deg=3, max_position_error=0.3)
    n = 4
    venv, sync = _vec(n, **kw), _sync(n, kw)
    venv.reset(seed=2)
    sync.reset(seed=2)
    rng = np.random.default_rng(0)
    crashed = False
    for _ in range(40):
        a = _actions(rng, n)
        *_, te, tr, i1 = venv.step(a)
        *_, i2 = sync.step(a)
        skip = {"final_obs", "_final_obs", "final_info", "_final_info", "params", "_params"}
        reset_only = {"params_true", "_params_true"}  # SyncVectorEnv: only when some env reset
        assert set(i1) - skip == (set(i2) - skip) | reset_only
        if "params_true" not in i2:
            assert not i1["_params_true"].any() and not i1["params_true"].any()
        for key in set(i2) - skip:
            if key == "reference":
                assert set(i1[key]) == set(i2[key])
                for sub in i2[key]:
                    assert np.array_equal(i1[key][sub], i2[key][sub]), sub
            elif key in ("params_true",):
                m = i1["_params_true"]
                assert np.array_equal(m, i2["_params_true"]) and np.array_equal(i1[key][m], i2[key][m])
            else:
                assert np.shape(i1[key]) == np.shape(i2[key]), key
                assert list(np.asarray(i1[key]).ravel()) == list(np.asarray(i2[key]).ravel()), key
        assert i1["termination"].dtype == np.asarray(i2["termination"]).dtype == object
        assert np.array_equal(i1["termination"] == "flip", np.asarray(i2["termination"]) == "flip")
        if te.any():
            crashed = True
            f1, f2 = i1["final_info"], i2["final_info"]
            assert np.array_equal(f1["termination"][te] == "none", np.asarray(f2["termination"])[te] == "none")
            assert list(f1["termination"][te]) == list(np.asarray(f2["termination"])[te])
            assert list(f1["termination_code"][te]) == [REASONS.index(r) for r in np.asarray(f2["termination"])[te]]
            # final_info's masks mark the envs that ended, as Gymnasium's do.
            for key in ("_position", "_termination", "_time"):
                assert np.array_equal(f1[key], f2[key]) and np.array_equal(f1[key], i1["_final_info"]), key
            # ... and hold zeros for the others, as Gymnasium's (every row compared).
            for key in ("position", "velocity", "rotor_speeds", "time", "termination_code"):
                assert np.array_equal(f1[key], f2[key]), key
    assert crashed
