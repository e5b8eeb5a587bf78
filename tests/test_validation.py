"""Bad input to the env layer is a ValueError naming the argument, at construction (issue 10)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import quad_gym  # noqa: F401
from quad_gym.envs import kernel as K
from quad_gym.envs.batch import EnvConfig, UnknownArgumentError
from quad_gym.envs.quad_env import QuadAGDIEnv
from quad_gym.envs.vector_env import QuadAGDIVectorEnv
from quad_gym.randomization import make_randomization

ENVS = [QuadAGDIEnv, lambda **kw: QuadAGDIVectorEnv(2, **kw)]
ENV_IDS = ["env", "vector_env"]


@pytest.mark.parametrize("make", ENVS, ids=ENV_IDS)
@pytest.mark.parametrize("kw, names", [
    (dict(randomize=0.45), ["mass", "b"]),
    (dict(randomize={"mass": (0.9, 0.95)}), ["mass"]),
    (dict(randomize="uniform30", plant_overrides={"omega_max": 950}), ["mass", "b"]),
    (dict(randomize={"b": (-0.5, 0.0)}), ["b"]),
])
def test_ranges_that_can_draw_a_plant_that_cannot_hover_are_refused_at_construction(make, kw, names):
    with pytest.raises(ValueError, match="randomize") as e:
        make(**kw)
    assert f"{names}" in str(e.value) and "hover" in str(e.value)


def test_feasible_extremes_pass_and_are_exact_at_the_edge():
    EnvConfig(randomize="uniform30")  # the hard benchmark case is valid
    # mass * (1 + u) hovers below 1200 rad/s exactly while (1 + u) < (1200 / 861.1)^2.
    edge = (1200.0 / quad_gym.X4_FLYER.hover_omega) ** 2 - 1.0
    make_randomization({"mass": (0.0, edge - 1e-6)}).check_extremes(quad_gym.X4_FLYER)
    with pytest.raises(ValueError, match="mass"):
        make_randomization({"mass": (0.0, edge + 1e-6)}).check_extremes(quad_gym.X4_FLYER)


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_a_reset_that_fails_inside_a_vector_step_leaves_every_env_consistent(mode, monkeypatch):
    kw = dict(task="hover", wind="paper", randomize="uniform15", episode_length=0.02)
    env = QuadAGDIVectorEnv(3, autoreset_mode=mode, **kw)
    env.reset(seed=0)

    class Failing:  # env 1's generator: every draw from it fails
        def __getattr__(self, name):
            raise ValueError("injected failure")

    env._rngs[1] = Failing()  # reset(seed=...) below gives every env a new generator
    hover = np.zeros((3, 4))
    with pytest.raises(RuntimeError, match="env 1"):
        for _ in range(4):
            env.step(hover)
    # No env goes on half reset: the vector env wants a reset first ...
    with pytest.raises(RuntimeError, match="reset"):
        env.step(hover)
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([False, True, False])})
    monkeypatch.undo()
    # ... after which every env replays a fresh vector env bit for bit.
    fresh = QuadAGDIVectorEnv(3, autoreset_mode=mode, **kw)
    o1, _ = env.reset(seed=7)
    o2, _ = fresh.reset(seed=7)
    assert np.array_equal(o1, o2)
    for _ in range(5):
        a = np.random.default_rng(0).uniform(-0.1, 0.1, (3, 4))
        s1, s2 = env.step(a), fresh.step(a)
        for x, y in zip(s1[:4], s2[:4]):
            assert np.array_equal(x, y)


def test_vector_step_before_reset_raises_like_the_single_env():
    with pytest.raises(RuntimeError, match="reset"):
        QuadAGDIEnv().step(np.zeros(4))
    with pytest.raises(RuntimeError, match="reset"):
        QuadAGDIVectorEnv(2).step(np.zeros((2, 4)))


@pytest.mark.parametrize("seed", [-1, [None, 1], [0], [0, 1, 2], "7", 1.5, [0, -3], True])
def test_vector_env_seeds_are_validated(seed):
    env = QuadAGDIVectorEnv(2)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)


def test_huge_unsigned_seeds_do_not_wrap_around():
    # Seeds are documented as [0, 2**63) (issue 27): a uint64 past it is refused, never wrapped;
    # the largest seeds in range replay the single env's.
    env = QuadAGDIVectorEnv(2, task="hover", randomize="uniform15")
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*63 - 2\]"):
        env.reset(seed=np.uint64(2**64 - 1))
    big = np.uint64(2**63 - 2)
    env.reset(seed=big)
    single = QuadAGDIEnv(task="hover", randomize="uniform15")
    for i in range(2):
        single.reset(seed=int(big) + i)
        assert np.array_equal(env.batch.params[i], single.batch.params[0])
        assert env.batch.noise_keys[i] == single.batch.noise_keys[0]
    single.reset(seed=0)
    assert env.batch.noise_keys[1] != single.batch.noise_keys[0]  # env 1 got 2**63 - 1, not 0


@pytest.mark.parametrize("make", ENVS, ids=ENV_IDS)
@pytest.mark.parametrize("kw, name", [
    (dict(physics_rate=1e12), "physics_rate"),
    (dict(control_rate=1e-300), "control_rate"),
    (dict(control_rate=1e5, physics_rate=1e5), "control_rate"),
    (dict(task="waypoints", task_options={"hold": 1e308}), "duration"),
    (dict(episode_length=1e300), "episode_length"),
    (dict(initial_noise=1e308), "initial_noise"),
    (dict(initial_noise=1e3), "initial_noise"),
    (dict(foo=1), "foo"),
    (dict(world_box=5), "world_box"),
    (dict(world_box="ab"), "world_box"),
    (dict(task_options=5), "task_options"),
    (dict(plant_overrides=[1]), "plant_overrides"),
    (dict(action_mode="residual", reference_controller=5), "reference_controller"),
    (dict(action_mode="residual", reference_controller="nomodule"), "reference_controller"),
    (dict(action_mode="residual", reference_controller=lambda **kw: None), "reference_controller"),
    (dict(action_mode="residual", reference_controller=lambda vehicle: None), "reference_controller"),
])
def test_out_of_range_and_wrong_type_arguments_are_named_value_errors(make, kw, name):
    with pytest.raises(ValueError, match=name) as e:
        make(**kw)
    assert not isinstance(e.value, OverflowError)


class _WrongShape:
    def __init__(self, vehicle, dt, num_envs):
        self.n = num_envs

    def reset(self, mask=None):
        pass

    def compute(self, measured, reference):
        return np.zeros(self.n)  # one number per env, not four rotor speeds


class _NaN(_WrongShape):
    def compute(self, measured, reference):
        return np.full((self.n, 4), np.nan)


@pytest.mark.parametrize("make", ENVS, ids=ENV_IDS)
@pytest.mark.parametrize("factory", [_WrongShape, _NaN])
def test_a_reference_controller_giving_no_rotor_speeds_is_caught_at_construction(make, factory):
    with pytest.raises(ValueError, match="reference_controller"):
        make(action_mode="residual", reference_controller=factory)


def test_numpy_scalars_are_accepted_and_normalised_without_a_recompile():
    e1 = QuadAGDIEnv(randomize=np.float32(0.2), control_rate=np.float32(100), physics_rate=np.float32(500),
                     initial_noise=np.float32(0.1), episode_length=np.float32(1.0))
    e2 = QuadAGDIEnv(randomize=float(np.float32(0.2)), control_rate=100.0, physics_rate=500.0, initial_noise=np.float64(np.float32(0.1)),
                     episode_length=1.0)
    for k in ("control_rate", "physics_rate", "initial_noise", "episode_length"):
        assert type(getattr(e1.config, k)) is float, k
    assert e1.config.randomize == e2.config.randomize
    assert make_randomization({"mass": np.float32(0.25)}).ranges["mass"] == (-0.25, 0.25)
    e2.reset(seed=1), e2.step(np.zeros(4))  # compile the float64 signatures once
    compiled = len(K.STEP_KERNELS[K.kernel_case(e2.batch.settings)].signatures)
    o1, _ = e1.reset(seed=1)
    o2, _ = e2.reset(seed=1)
    assert np.array_equal(o1, o2)
    for _ in range(20):
        assert np.array_equal(e1.step(np.zeros(4))[0], e2.step(np.zeros(4))[0])
    assert len(K.STEP_KERNELS[K.kernel_case(e2.batch.settings)].signatures) == compiled


def test_task_options_apply_to_a_task_spec_too():
    spec = quad_gym.make_task("waypoints")
    cfg = EnvConfig(task=spec, task_options={"hold": 5.0})
    assert cfg.task.hold == 5.0
    with pytest.raises(ValueError, match="hold"):
        EnvConfig(task=spec, task_options={"hold": -1.0})


def test_make_passes_unknown_kwargs_as_a_named_value_error():
    with pytest.raises(ValueError, match="nonsense"):
        gym.make("QuadAGDI-v0", nonsense=3)


def test_the_soak_input_fuzzer_finds_no_unnamed_silent_or_late_failure():
    """benchmarks/soak.py's hostile-input phase, a short run: every invalid input is a named
    ValueError at construction, every valid one runs (the oracle is independent)."""
    import importlib.util
    from pathlib import Path

    from quad_gym.randomization import RANDOMIZABLE

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "soak.py"
    spec = importlib.util.spec_from_file_location("soak_for_test", path)
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    out = soak.fuzz_inputs(np.random.default_rng(3), 60, 20.0, quad_gym.X4_FLYER, list(RANDOMIZABLE), QuadAGDIVectorEnv)
    assert out["named_errors"] > 20 and out["accepted_valid"] > 5
    for kind in ("unnamed_errors", "silent_acceptances", "late_failures", "false_rejections", "hangs"):
        assert out[kind] == 0, (kind, out["examples"].get(kind))


@pytest.mark.parametrize("make", [lambda **kw: gym.make("QuadAGDI-v0", **kw),
                                  lambda **kw: gym.make_vec("QuadAGDI-v0", num_envs=2,
                                                            vectorization_mode="vector_entry_point", **kw)])
def test_an_unknown_keyword_is_both_a_value_error_and_a_python_style_type_error(make):
    # TorchRL's GymEnv passes frameskip= and drops it only on a TypeError worded like Python's.
    for error in (ValueError, TypeError, UnknownArgumentError):
        with pytest.raises(error, match=r"unexpected keyword argument 'frameskip'.*allowed: \[.*'task'"):
            make(frameskip=4)
    with pytest.raises(ValueError, match="unexpected keyword argument 'a', unexpected keyword argument 'b'"):
        make(b=1, a=2)
    make(task="hover").close()  # known keywords still pass
