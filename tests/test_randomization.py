"""Per-episode parameter randomization (quad_gym.randomization) and its use by the env."""

import math
from types import MappingProxyType

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401
from quad_gym.randomization import RANDOMIZABLE, RANDOMIZATION_PRESETS, Randomization, make_randomization
from quad_gym.vehicle import PARAM_NAMES, X4_FLYER, P, Vehicle, with_battery

PAPER_SEVEN = ("mass", "Jx", "Jy", "Jz", "b", "k", "arm")
UNIFORM_SET = ("mass", "Jx", "Jy", "Jz", "b", "k", "arm", "drag_lin", "drag_quad")


def _draws(rand, n, seed=0, nominal=X4_FLYER):
    rng = np.random.default_rng(seed)
    return np.stack([rand.sample(nominal, rng).to_array() for _ in range(n)])


@pytest.mark.parametrize("preset, f", [("uniform15", 0.15), ("uniform30", 0.30)])
def test_uniform_presets_stay_in_range_and_vary(preset, f):
    rand = make_randomization(preset)
    nom = X4_FLYER.to_array()
    draws = _draws(rand, 2000)
    with np.errstate(invalid="ignore"):  # motor_tau is 0
        rel = draws / nom - 1.0
    for j, name in enumerate(PARAM_NAMES):
        if name in UNIFORM_SET:
            assert rel[:, j].min() >= -f - 1e-12 and rel[:, j].max() <= f + 1e-12, name
            # Uniform over the whole range: close to both ends, mean near 0, variance f^2/3.
            assert rel[:, j].min() < -0.95 * f and rel[:, j].max() > 0.95 * f, name
            assert abs(rel[:, j].mean()) < 0.1 * f, name
            assert rel[:, j].var() == pytest.approx(f * f / 3.0, rel=0.1), name
        else:
            assert np.all(draws[:, j] == nom[j]), name
    # Independent draws per parameter.
    c = np.corrcoef(rel[:, [PARAM_NAMES.index(n) for n in UNIFORM_SET]].T)
    assert np.max(np.abs(c - np.eye(len(UNIFORM_SET)))) < 0.1


def test_dict_ranges_stay_within_bounds_over_many_draws():
    rand = make_randomization({"mass": (-0.2, 0.05), "motor_tau": (0.0, 0.5), "Jz": 0.1})
    nominal = X4_FLYER.replace(motor_tau=0.02)
    draws = _draws(rand, 3000, seed=3, nominal=nominal)
    mass = draws[:, PARAM_NAMES.index("mass")] / nominal.mass - 1
    tau = draws[:, PARAM_NAMES.index("motor_tau")] / nominal.motor_tau - 1
    jz = draws[:, PARAM_NAMES.index("Jz")] / nominal.Jz - 1
    for x, lo, hi in ((mass, -0.2, 0.05), (tau, 0.0, 0.5), (jz, -0.1, 0.1)):
        assert x.min() >= lo - 1e-12 and x.max() <= hi + 1e-12
        assert x.min() < lo + 0.02 * (hi - lo) and x.max() > hi - 0.02 * (hi - lo)
    assert len(np.unique(mass)) == 3000


def test_paper_preset_is_exactly_minus_ten_percent_on_seven_parameters():
    rand = RANDOMIZATION_PRESETS["paper"]
    assert make_randomization("paper") is rand
    assert set(rand.ranges) == set(PAPER_SEVEN)
    assert not rand.is_random
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    for _ in range(3):
        plant = rand.sample(X4_FLYER, rng)
        for name in PARAM_NAMES:
            expected = getattr(X4_FLYER, name) * 0.9 if name in PAPER_SEVEN else getattr(X4_FLYER, name)
            assert getattr(plant, name) == expected, name
    # A fixed perturbation draws nothing from the generator.
    assert rng.bit_generator.state == state
    # b/m unchanged: the plant's hover speed equals the nominal one.
    assert plant.hover_omega == pytest.approx(X4_FLYER.hover_omega, rel=1e-14)


def test_heavy_preset_values():
    plant = make_randomization("heavy").sample(X4_FLYER, np.random.default_rng(0))
    assert plant.mass == X4_FLYER.mass * 1.15
    assert plant.Jx == X4_FLYER.Jx * 1.2 and plant.Jz == X4_FLYER.Jz * 1.2
    assert plant.b == X4_FLYER.b * 0.9 and plant.k == X4_FLYER.k * 0.9
    assert plant.arm == X4_FLYER.arm


def test_none_forms_give_the_nominal_plant():
    for form in (None, False, "none", {}, 0.0, Randomization()):
        rand = make_randomization(form)
        assert rand.ranges == {} or all(v == (0.0, 0.0) for v in rand.ranges.values())
        assert rand.sample(X4_FLYER, np.random.default_rng(1)) == X4_FLYER


def test_float_form_is_symmetric_on_the_uniform_set():
    rand = make_randomization(0.2)
    assert dict(rand.ranges) == {n: (-0.2, 0.2) for n in UNIFORM_SET}
    assert rand.is_random


def test_dict_forms():
    rand = make_randomization({"mass": 0.1, "Jx": (-0.05, 0.2), "b": (-0.1, -0.1)})
    assert dict(rand.ranges) == {"mass": (-0.1, 0.1), "Jx": (-0.05, 0.2), "b": (-0.1, -0.1)}
    assert rand.as_dict() == {"mass": [-0.1, 0.1], "Jx": [-0.05, 0.2], "b": [-0.1, -0.1]}
    # Round trip through as_dict, and a Randomization passes through unchanged.
    assert make_randomization(rand.as_dict()) == rand
    assert make_randomization(rand) is rand
    assert Randomization(MappingProxyType({"mass": 0.1})).ranges["mass"] == (-0.1, 0.1)


def test_draws_are_deterministic_given_the_generator():
    rand = make_randomization("uniform30")
    assert np.array_equal(_draws(rand, 20, seed=5), _draws(rand, 20, seed=5))
    assert not np.array_equal(_draws(rand, 20, seed=5), _draws(rand, 20, seed=6))


@pytest.mark.parametrize(
    "form, name",
    [
        ({"weight": 0.1}, "weight"),
        ({"omega_max": 0.1}, "omega_max"),
        ({"g": 0.1}, "'g'"),
        ({"mass": (0.2, 0.1)}, "mass"),
        ({"Jx": (-1.0, 0.0)}, "Jx"),
        ({"Jy": (-1.5, 0.0)}, "Jy"),
        ({"b": 1.0}, "'b'"),
        ({"k": (float("nan"), 0.1)}, "'k'"),
        ({"arm": (0.0, float("inf"))}, "arm"),
        ({"mass": "big"}, "mass"),
        ({"mass": (0.1,)}, "mass"),
        ("uniform50", "uniform50"),
        (1.0, "1.0"),
        (-0.1, "-0.1"),
        (float("nan"), "nan"),
        ([0.1], "list"),
    ],
)
def test_bad_randomization_raises_value_error_naming_it(form, name):
    with pytest.raises(ValueError, match=name):
        make_randomization(form)


def test_bad_randomization_through_the_env_raises():
    with pytest.raises(ValueError, match="randomize"):
        gym.make("QuadAGDI-v0", randomize={"mass": (0.3, 0.1)})
    with pytest.raises(ValueError, match="randomize"):
        gym.make("QuadAGDI-v0", randomize="unknown_preset")


def test_invalid_perturbed_plant_raises_value_error():
    # +30 % mass with -30 % thrust factor cannot hover below omega_max = 900 rad/s.
    rand = make_randomization({"mass": (0.3, 0.3), "b": (-0.3, -0.3)})
    with pytest.raises(ValueError, match="randomize"):
        rand.sample(X4_FLYER.replace(omega_max=900.0), np.random.default_rng(0))


def test_all_randomizable_parameters_can_be_perturbed():
    nominal = with_battery("crazyflie2", 0.5).replace(motor_tau=0.02, ground_effect=0.5, rotor_drag_xy=1e-5,
                                                        rotor_drag_z=2e-5, rot_damping=1e-3)  # a battery: its three too
    rand = make_randomization({n: (0.05, 0.05) for n in RANDOMIZABLE})
    plant = rand.sample(nominal, np.random.default_rng(0)).as_dict()
    for n in PARAM_NAMES:
        factor = 1.05 if n in RANDOMIZABLE else 1.0
        assert plant[n] == nominal.as_dict()[n] * factor, n


@pytest.mark.parametrize("preset", list(RANDOMIZATION_PRESETS))
def test_controller_facing_nominal_stays_unchanged(preset):
    vehicle = Vehicle(mass=3.5, omega_max=1150.0)
    env = gym.make("QuadAGDI-v0", randomize=preset, vehicle=vehicle, wind="none")
    b = env.unwrapped.batch
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert info["params"]["nominal"] == vehicle.as_dict()
        assert np.array_equal(b.nominal[0], vehicle.to_array())
        assert b.nominal_vehicle == vehicle
        assert info["params"]["true"] == Vehicle.from_array(b.params[0]).as_dict()
        for _ in range(3):
            env.step(np.zeros(4))
        assert np.array_equal(b.nominal[0], vehicle.to_array())
    if RANDOMIZATION_PRESETS[preset].ranges:
        assert info["params"]["true"] != info["params"]["nominal"]
    # The action mapping uses the nominal limits: +1 -> nominal omega_max on every plant.
    _, _, _, _, info = env.step(np.ones(4))
    assert np.allclose(info["rotor_speeds"], vehicle.omega_max, rtol=1e-14)


def test_env_draws_follow_the_ranges():
    env = gym.make("QuadAGDI-v0", randomize={"mass": (-0.25, 0.25), "drag_quad": (0.5, 0.9)}, wind="none", task="hover")
    masses, drags = [], []
    env.reset(seed=0)
    for _ in range(300):
        _, info = env.reset()
        masses.append(info["params"]["true"]["mass"])
        drags.append(info["params"]["true"]["drag_quad"])
        assert info["params"]["true"]["Jx"] == X4_FLYER.Jx
    masses, drags = np.array(masses) / X4_FLYER.mass - 1, np.array(drags) / X4_FLYER.drag_quad - 1
    assert masses.min() >= -0.25 and masses.max() <= 0.25 and masses.std() > 0.1
    assert drags.min() >= 0.5 - 1e-12 and drags.max() <= 0.9 + 1e-12 and drags.std() > 0.08
    assert math.isclose(np.mean(masses), 0.0, abs_tol=0.04)


# --- absolute ranges for parameters whose nominal can be 0 ---------------------------------


def test_absolute_range_randomizes_a_zero_nominal_parameter():
    assert X4_FLYER.motor_tau == 0.0
    rand = make_randomization({"motor_tau": ("abs", 0.0, 0.05), "mass": 0.1})
    assert rand.is_random and rand.ranges["motor_tau"] == ("abs", 0.0, 0.05)
    taus = [rand.sample(X4_FLYER, np.random.default_rng(s)).motor_tau for s in range(200)]
    assert 0.0 <= min(taus) < 0.005 and 0.045 < max(taus) <= 0.05
    assert make_randomization(rand.as_dict()) == rand
    # The env flies the drawn lag; the controller's nominal stays 0.
    env = gym.make("QuadAGDI-v0", randomize={"motor_tau": ("abs", 0.02, 0.03)})
    env.reset(seed=3)
    b = env.unwrapped.batch
    assert 0.02 <= b.params[0, P.MOTOR_TAU] <= 0.03 and b.nominal[0, P.MOTOR_TAU] == 0.0
    # lo == hi fixes the value (not random).
    fixed = make_randomization({"motor_tau": ("abs", 0.04, 0.04)})
    assert not fixed.is_random and fixed.sample(X4_FLYER, np.random.default_rng(0)).motor_tau == 0.04


def test_relative_range_on_a_zero_nominal_is_an_error_at_construction():
    with pytest.raises(ValueError, match=r"motor_tau.*nominal motor_tau is 0.*'abs'"):
        gym.make("QuadAGDI-v0", randomize={"motor_tau": 0.3})
    with pytest.raises(ValueError, match="motor_tau"):
        gym.make_vec("QuadAGDI-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     randomize={"motor_tau": (-0.2, 0.5)})
    # Presets are relative changes of whatever they cover: a zero nominal stays 0.
    from quad_gym.vehicle import VEHICLE_PRESETS

    cf = VEHICLE_PRESETS["crazyflie2"]
    assert cf.drag_quad == 0.0
    plant = make_randomization("uniform30").sample(cf, np.random.default_rng(0))
    assert plant.drag_quad == 0.0 and plant.mass != cf.mass


@pytest.mark.parametrize("bad", [("abs", -0.01, 0.05), ("abs", 0.05, 0.01), ("abs", 0.0, float("inf")),
                                 ("abs", "a", 0.1), ("rel", 0.0, 0.1), (0.1, 0.2, 0.3)])
def test_bad_absolute_ranges_are_value_errors_naming_the_parameter(bad):
    with pytest.raises(ValueError, match="motor_tau"):
        gym.make("QuadAGDI-v0", randomize={"motor_tau": bad})
