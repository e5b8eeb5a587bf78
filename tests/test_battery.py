"""The battery (quad_gym.battery): its numbers against their sources, its equations against their
closed forms, and the env flying it (charge, sag, thrust ceiling, the compensation's filter)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import quad_gym  # noqa: F401  (registers the env)
from quad_gym import battery as B
from quad_gym import vehicle_data as D
from quad_gym.vehicle import CRAZYFLIE2, X4_FLYER, Vehicle, with_battery

OCV = B.open_circuit_voltage.py_func
TERMINAL = B.terminal_voltage.py_func
INVERSE = B.motor_voltage_for.py_func
HOVER = 2.0 * CRAZYFLIE2.hover_omega / CRAZYFLIE2.omega_max - 1.0  # the rotors action that hovers (omega_min 0)


def thrust_of(v, c=D.CF_THRUST_OF_VOLTAGE):
    return c[0] + c[1] * v + c[2] * v * v + c[3] * v ** 3


def test_the_charge_curve_is_the_firmwares_with_a_full_cell_at_4_2_volts():
    # pm_stm32f4.c, LiPoTypicalChargeCurve (0-90 %), and a LiPo's 4.2 V when charged.
    firmware = (3.00, 3.78, 3.83, 3.87, 3.89, 3.92, 3.96, 4.00, 4.04, 4.10)
    assert B.LIPO_OCV == firmware + (4.20,)
    for k, v in enumerate(B.LIPO_OCV):
        assert OCV(k / 10.0, 1) == pytest.approx(v, abs=1e-12)
        assert OCV(k / 10.0, 3) == pytest.approx(3 * v, abs=1e-12)
    assert OCV(0.55, 1) == pytest.approx(0.5 * (3.92 + 3.96))
    assert OCV(-0.1, 1) == 3.00 and OCV(1.3, 1) == 4.20  # clipped to the curve


def test_the_crazyflie_maps_are_the_cited_numbers_and_reproduce_the_2015_thrust_stand():
    # platform_defaults_cf2.h, CONFIG_CRAZYFLIE_LEGACY_PROPELLERS.
    assert CRAZYFLIE2.thrust_of_voltage == (-0.014830744918356092, 0.04724465241828281, -0.01847364358025878,
                                            0.005960923942142)
    assert CRAZYFLIE2.battery_capacity == 0.0  # off unless asked for
    assert with_battery("crazyflie2").battery_capacity == 0.250  # Bitcraze's 250 mAh battery
    assert CRAZYFLIE2.battery_filter_tau == pytest.approx(0.0995, abs=1e-4)  # b = 0.01 at 1 kHz
    assert with_battery("crazyflie2").battery_thrust_cap == 0.12  # THRUST_MAX, legacy propellers
    assert thrust_of(2.98) == pytest.approx(0.12, abs=5e-4)  # the lowest voltage that still gives it
    amps, grams, volts = (np.array(c) for c in zip(*D.CF_THRUST_STAND_2015))
    assert len(amps) == 16 and grams[-1] == 57.9 and amps[-1] == 4.44
    # Power against thrust, within 0.16 W of every row (Bitcraze: linear); the rows above 10 g within 5 %.
    idle, per_newton = CRAZYFLIE2.motor_power
    model = idle + per_newton * grams * 9.80665e-3
    assert np.max(np.abs(model - volts * amps)) < 0.16
    assert np.all(np.abs(model / (volts * amps) - 1.0)[grams > 10.0] < 0.05)
    # The supply's sag: one resistance for every row, within 27 mV.
    r = CRAZYFLIE2.battery_resistance
    assert r == pytest.approx(0.163, abs=5e-4)
    emf = np.mean(volts + r * amps)
    assert np.max(np.abs(emf - r * amps - volts)) < 0.027


def test_a_full_battery_keeps_the_crazyflie_hovering_about_bitcrazes_seven_minutes():
    # The model's own hover endurance (the drain equation at hover power, integrated to empty) against
    # Bitcraze's "Flight time with stock battery: 7 minutes" (Crazyflie 2.0 datasheet).
    v = with_battery("crazyflie2")
    power = v.motor_power[0] + v.motor_power[1] * v.mass * v.g
    q, t, dt = 1.0, 0.0, 0.1
    while q > 0.0:
        volts = TERMINAL(OCV(q, 1), v.battery_resistance, power)
        q -= power / volts * dt / (3600.0 * v.battery_capacity)
        t += dt
    assert 6.0 * 60 < t < 8.5 * 60, t / 60


@pytest.mark.parametrize("emf, r, p", [(4.2, 0.163, 7.7), (3.7, 0.28, 12.0), (11.1, 0.05, 200.0), (3.9, 0.0, 5.0)])
def test_the_terminal_voltage_delivers_the_power_through_the_resistance(emf, r, p):
    v = TERMINAL(emf, r, p)
    i = p / v
    assert v == pytest.approx(emf - r * i, abs=1e-12)
    assert v > emf / 2  # the upper root: the pack's normal operating point


def test_a_load_beyond_the_packs_maximum_power_leaves_it_at_half_its_voltage():
    emf, r = 3.0, 0.5
    assert TERMINAL(emf, r, emf * emf / (4 * r) * 1.01) == emf / 2


@pytest.mark.parametrize("thrust", [0.0, 0.005, 0.05, 0.0687, 0.12, 0.16, 0.25])
def test_the_compensations_inverse_is_the_cubics_root(thrust):
    v = INVERSE(thrust, *D.CF_THRUST_OF_VOLTAGE)
    assert thrust_of(v) == pytest.approx(thrust, abs=1e-12)


def _env(charge=1.0, **vehicle_changes):
    v = with_battery("crazyflie2", charge).replace(**vehicle_changes)
    return gym.make("QuadAGDI-v0", vehicle=v, task="hover", randomize="none", wind="none", disable_env_checker=True)


def test_info_carries_the_charge_and_the_initial_loads_voltage_at_reset_and_only_with_a_battery():
    env = _env(0.55)
    v = env.unwrapped.config.vehicle
    _, info = env.reset(seed=0)
    w = info["rotor_speeds"]
    assert info["battery_charge"] == 0.55
    power = v.motor_power[0] + v.motor_power[1] * v.b * np.sum(w * w)
    assert info["battery_voltage"] == pytest.approx(TERMINAL(0.5 * (3.92 + 3.96), v.battery_resistance, power))
    _, info = gym.make("QuadAGDI-v0", vehicle="crazyflie2").reset(seed=0)
    assert "battery_charge" not in info and "battery_voltage" not in info


def test_each_step_drains_the_charge_of_the_loads_current_and_sags_by_its_resistance():
    env = _env(0.8)
    v = env.unwrapped.config.vehicle
    _, info = env.reset(seed=0)
    dt = env.unwrapped.config.dt
    for action in ([0.2] * 4, [0.9] * 4, [-0.5] * 4, [0.3, 0.6, -0.2, 0.1]):
        q, w = info["battery_charge"], info["rotor_speeds"].copy()
        _, _, term, _, info = env.step(np.array(action))
        assert not term
        power = v.motor_power[0] + v.motor_power[1] * v.b * np.sum(w * w)  # the rotors at the step's start
        volts = TERMINAL(OCV(q, 1), v.battery_resistance, power)
        assert info["battery_voltage"] == pytest.approx(volts, rel=1e-12)
        assert info["battery_charge"] == pytest.approx(q - power / volts * dt / (3600 * v.battery_capacity), rel=1e-12)


def _settled_full_thrust(charge, steps=120, **changes):
    env = _env(charge, **changes)
    env.reset(seed=0)
    for _ in range(steps):
        _, _, term, _, info = env.step(np.ones(4))
        assert not term
    return env.unwrapped.config.vehicle, info


@pytest.mark.parametrize("charge", [0.05, 0.3, 0.6])
def test_a_sagging_pack_caps_the_rotors_at_the_speed_its_voltage_gives(charge):
    v, info = _settled_full_thrust(charge, battery_filter_tau=0.0, battery_thrust_cap=0.0)
    w = info["rotor_speeds"]
    ceiling = math.sqrt(thrust_of(info["battery_voltage"]) / v.b)
    assert ceiling < v.omega_max  # the sag binds: below the 3.35 V at which the cubic reaches omega_max
    np.testing.assert_allclose(w, ceiling, rtol=2e-3)  # the motor lag has settled on it (to the voltage's drift)


def test_a_full_cell_under_the_same_load_does_not_cap_the_rotors():
    v, info = _settled_full_thrust(1.0, battery_filter_tau=0.0, battery_thrust_cap=0.0, motor_tau=0.0, steps=20)
    assert info["battery_voltage"] > 3.4
    np.testing.assert_allclose(info["rotor_speeds"], v.omega_max, rtol=1e-6)


@pytest.mark.parametrize("charge", [1.0, 0.3])
def test_the_firmwares_thrust_cap_holds_full_command_at_0_12_newton_per_motor(charge):
    # THRUST_MAX (platform_defaults_cf2.h): the compensation never asks a motor for more; the cubic
    # delivers it at any voltage above 2.98 V, so the cap, not the sag, binds down to low charge.
    v, info = _settled_full_thrust(charge, battery_filter_tau=0.0, motor_tau=0.0, steps=20)
    assert v.battery_thrust_cap == 0.12 and info["battery_voltage"] > 2.98
    np.testing.assert_allclose(v.b * info["rotor_speeds"] ** 2, 0.12, rtol=1e-12)


def test_after_a_sudden_sag_the_filtered_compensation_falls_short_and_recovers():
    # From hover, command full thrust: the voltage drops at once, the firmware's filtered estimate of it
    # lags (99.5 ms), so the duty it computes is too small until it catches up.
    def first_steps(tau):
        env = _env(1.0, battery_filter_tau=tau, battery_thrust_cap=0.0, motor_tau=0.0)
        env.reset(seed=0)  # in hover, the compensation settled on the hover voltage
        return np.array([env.step(np.ones(4))[4]["rotor_speeds"][0] for _ in range(60)])
    exact, filtered = first_steps(0.0), first_steps(CRAZYFLIE2.battery_filter_tau)
    assert filtered[0] == exact[0]  # the step that raises the load still flies on the hover voltage
    assert filtered[1] < exact[1] * 0.95  # the next, after the sag: the duty computed for a higher voltage
    # Catching up: the filter's lag and the load it keeps low hold each other back, so the shortfall
    # shrinks more slowly than exp(-t / tau) alone, but after 0.6 s it is under 5 % of its first value.
    assert 0.0 < exact[-1] - filtered[-1] < 0.05 * (exact[1] - filtered[1])


def test_a_full_battery_with_exact_compensation_flies_as_the_ideal_supply():
    # Below the ceiling the compensated motor gives the commanded thrust: the rotor speeds match the
    # battery-free vehicle's to rounding (the cubic's inverse and back).
    def fly(vehicle):
        env = gym.make("QuadAGDI-v0", vehicle=vehicle, task="hover", randomize="none", wind="none")
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        return np.array([env.step(HOVER + rng.uniform(-0.1, 0.1, 4))[4]["rotor_speeds"] for _ in range(200)])
    off = fly(CRAZYFLIE2.replace(battery_filter_tau=0.0))
    on = fly(with_battery("crazyflie2").replace(battery_filter_tau=0.0))
    np.testing.assert_allclose(on, off, rtol=1e-9)


def test_the_vector_env_flies_each_battery_as_the_single_env_bit_for_bit():
    kw = dict(vehicle=with_battery("crazyflie2"), task="hover", wind="gusts",
              randomize={"battery_charge": ("abs", 0.05, 1.0), "battery_resistance": ("abs", 0.163, 0.28)})
    n, steps = 3, 80
    venv = gym.make_vec("QuadAGDI-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw)
    venv.reset(seed=11)
    actions = HOVER + np.random.default_rng(1).uniform(-0.15, 0.15, (steps, n, 4))
    vec = np.array([venv.step(a)[4]["battery_voltage"] for a in actions])
    for i in range(n):
        env = gym.make("QuadAGDI-v0", **kw)
        env.reset(seed=11 + i)
        single = np.array([env.step(actions[k, i])[4]["battery_voltage"] for k in range(steps)])
        np.testing.assert_array_equal(single, vec[:, i])
    assert len({float(vec[0, i]) for i in range(n)}) == n  # each env its own draw


@pytest.mark.parametrize("make, match", [
    (lambda: X4_FLYER.replace(battery_capacity=1.0), "needs the motors' thrust_of_voltage"),
    (lambda: with_battery("crazyflie2", 1.5), "battery_charge must be in"),
    (lambda: with_battery("crazyflie2").replace(battery_resistance=-0.1), "battery_resistance must be"),
    (lambda: with_battery("crazyflie2").replace(battery_cells=0), "battery_cells must be"),
    (lambda: with_battery("crazyflie2").replace(thrust_of_voltage=(0.0, -1.0, 0.0, 0.1)), "must increase"),
    (lambda: with_battery("x4_flyer"), "only \\['crazyflie2'\\]"),
])
def test_bad_batteries_are_one_line_errors_naming_the_field(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("vehicle, randomize, match", [
    ("crazyflie2", {"battery_charge": ("abs", 0.2, 1.0)}, "the vehicle has no battery"),
    (with_battery("crazyflie2"), {"battery_capacity": ("abs", 0.0, 0.25)}, "must stay above 0 Ah"),
    (with_battery("crazyflie2"), {"battery_charge": ("abs", 0.2, 1.2)}, "battery_charge"),
])
def test_bad_battery_ranges_are_errors_at_construction(vehicle, randomize, match):
    with pytest.raises(ValueError, match=match):
        gym.make("QuadAGDI-v0", vehicle=vehicle, randomize=randomize)


def test_the_battery_fields_round_trip_through_the_parameter_row():
    v = with_battery("crazyflie2", 0.4).replace(battery_cells=2, battery_resistance=0.3)
    assert Vehicle.from_array(v.to_array()) == v
    assert Vehicle.from_array(X4_FLYER.to_array()) == X4_FLYER


def test_the_battery_env_passes_gymnasiums_checker_and_both_info_formats_carry_it():
    from gymnasium.utils.env_checker import check_env

    check_env(_env(0.7).unwrapped, skip_render_check=True)
    _, info = gym.make("QuadAGDI-v0", vehicle=with_battery("crazyflie2"), info_format="numeric").reset(seed=0)
    assert isinstance(info["battery_charge"], np.floating) and info["battery_charge"] == 1.0
    venv = gym.make_vec("QuadAGDI-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        vehicle=with_battery("crazyflie2", 0.5))
    _, infos = venv.reset(seed=0)
    assert infos["battery_charge"].tolist() == [0.5, 0.5] and infos["_battery_voltage"].all()
