"""The optional aerodynamic models beside the default ones, against closed forms derived here:
the multirotor ground effect of Sanchez-Cuevas et al. (2017), per rotor, and RotorPy's rotor drag
at each hub (rotation-induced airspeed, the moments r_i x H_i, blade flapping)."""

import json
import math

import numpy as np
import pytest
from test_action_filter import flown_rows
from test_aero import fly_one_by_one_and_in_blocks

from quad_gym.dynamics import STATE_SIZE, derivative, make_state, quat_to_rotmat, simulate
from quad_gym.randomization import make_randomization
from quad_gym.vehicle import (CRAZYFLIE2, HUMMINGBIRD, P_OMEGA_MAX, VEHICLE_PRESETS, X4_FLYER, X_LAYOUT, Vehicle,
                              make_vehicle, rotorpy_rotor_drag, vehicle_to_json, with_aero)

BARE = dict(drag_lin=0.0, drag_quad=0.0)
DEFAULTS = dict(ground_effect_model="single", ground_effect_body=2.0, rotor_drag_model="com", rotor_flapping=0.0)


def _sanchez_cuevas(z, R, d, b, k_body):
    """T_IGE / T_OGE of Sanchez-Cuevas, Heredia & Ollero 2017 (eqs 3-4), written out."""
    return 1.0 / (1.0 - (R / (4 * z)) ** 2 - R**2 * z / math.sqrt((d**2 + 4 * z**2) ** 3)
                  - (R**2 / 2) * z / math.sqrt((2 * d**2 + 4 * z**2) ** 3)
                  - 2 * R**2 * z * k_body / math.sqrt((b**2 + 4 * z**2) ** 3))


def _wrench(vehicle, state, omega, wind=(0.0, 0.0, 0.0)):
    """(body force / m minus gravity-free part, body torque) recovered from the derivative:
    world acceleration + g e_z times m, and J dOmega + Omega x J Omega."""
    d = derivative(state, omega, np.asarray(wind, float), vehicle.to_array())
    force = vehicle.mass * (d[3:6] + np.array([0.0, 0.0, vehicle.g]))
    w, J = state[10:13], np.array([vehicle.Jx, vehicle.Jy, vehicle.Jz])
    torque = J * d[10:13] + np.cross(w, J * w)
    return force, torque


# --- multirotor ground effect -----------------------------------------------------------


@pytest.mark.parametrize("base", [CRAZYFLIE2, X4_FLYER], ids=["X layout", "plus layout"])
@pytest.mark.parametrize("z_over_r", [0.6, 1.0, 2.0, 3.5, 6.0])
def test_multirotor_ground_effect_is_sanchez_cuevas_at_several_heights(base, z_over_r):
    v = base.replace(ground_effect=1.0, ground_effect_model="multirotor", **BARE)
    R, a = v.rotor_radius, v.arm
    assert v.rotor_spacings == pytest.approx((math.sqrt(2) * a, 2 * a), rel=1e-12)  # neighbours, diagonal
    w = np.full(4, v.hover_omega)
    d = derivative(make_state(position=(0, 0, z_over_r * R)), w, np.zeros(3), v.to_array())
    expected = _sanchez_cuevas(z_over_r * R, R, math.sqrt(2) * a, 2 * a, 2.0)
    assert (d[5] + v.g) / v.g == pytest.approx(expected, rel=1e-12)
    assert d[10:13] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)  # level: every rotor gains alike
    # The neighbours and the body add to the single rotor's increment (A1 of the physics review).
    assert expected > 1.0 / (1.0 - (1.0 / (4 * z_over_r)) ** 2)


def test_multirotor_ground_effect_tends_to_cheeseman_bennett_when_the_rotors_are_far_apart():
    for k_body in (0.0, 2.0):
        v = CRAZYFLIE2.replace(arm=60.0, ground_effect=1.0, ground_effect_model="multirotor",
                               ground_effect_body=k_body, **BARE)
        single = v.replace(ground_effect_model="single")
        w = np.full(4, v.hover_omega)
        for z_over_r in (0.6, 1.0, 2.0):
            x = make_state(position=(0, 0, z_over_r * v.rotor_radius))
            a = derivative(x, w, np.zeros(3), v.to_array())[5]
            b = derivative(x, w, np.zeros(3), single.to_array())[5]
            assert a + v.g == pytest.approx(b + v.g, rel=1e-9)
            assert b + v.g == pytest.approx(v.g / (1.0 - (1.0 / (4 * z_over_r)) ** 2), rel=1e-12)


def test_multirotor_ground_effect_scales_with_c_and_without_the_body_term_is_the_image_model():
    R, a = CRAZYFLIE2.rotor_radius, CRAZYFLIE2.arm
    v = CRAZYFLIE2.replace(ground_effect=0.5, ground_effect_model="multirotor", ground_effect_body=0.0, **BARE)
    w = np.full(4, v.hover_omega)
    z = 1.5 * R
    s = 1.0 - 1.0 / _sanchez_cuevas(z, R, math.sqrt(2) * a, 2 * a, 0.0)  # the sum of the image terms
    d = derivative(make_state(position=(0, 0, z)), w, np.zeros(3), v.to_array())
    assert (d[5] + v.g) / v.g == pytest.approx(1.0 / (1.0 - 0.5 * s), rel=1e-12)


def test_multirotor_ground_effect_acts_per_rotor_at_its_own_height_and_levels_a_tilted_vehicle():
    v = CRAZYFLIE2.replace(ground_effect=1.0, ground_effect_model="multirotor", **BARE)
    R, a = v.rotor_radius, v.arm
    w = np.array([1500.0, 1520.0, 1490.0, 1510.0])
    x = make_state(position=(0, 0, 1.2 * R), euler=(0.25, -0.1, 0.4))
    force, torque = _wrench(v, x, w)
    rot = quat_to_rotmat(x[6:10])
    r_body = np.column_stack([a * np.asarray(v.rotor_xy), np.zeros(4)])
    heights = x[2] + r_body @ rot[2]
    ratio = np.array([_sanchez_cuevas(max(h, R / 2), R, math.sqrt(2) * a, 2 * a, 2.0) for h in heights])
    thrust = v.b * w**2 * ratio
    assert force == pytest.approx(rot @ np.array([0.0, 0.0, thrust.sum()]), rel=1e-12)
    moment = np.cross(r_body, np.column_stack([np.zeros(4), np.zeros(4), thrust])).sum(axis=0)
    moment[2] = v.k * np.dot(v.rotor_spin, w**2)
    assert torque == pytest.approx(moment, rel=1e-9, abs=1e-15)
    # Rolled right-side-down (phi > 0 raises the +y rotors): the lower side gains more, which rolls it back.
    level = np.full(4, v.hover_omega)
    _, t_roll = _wrench(v, make_state(position=(0, 0, 1.2 * R), euler=(0.2, 0, 0)), level)
    assert t_roll[0] < 0.0


# --- RotorPy's rotor drag -----------------------------------------------------------------


def _rotorpy_wrench(vehicle, state, omega, wind=(0.0, 0.0, 0.0)):
    """RotorPy's ``Multirotor.compute_body_wrench`` (rotorpy/vehicles/multirotor.py), transcribed:
    local airspeed v_B + hat(Omega) r_i, thrust T_i = k_eta w_i^2 e_z, rotor drag
    H_i = -w_i diag(k_d, k_d, k_z) v_i, flapping -k_flap w_i hat(v_i) e_z, moments
    r_i x (T_i + H_i) + spin_i k_m w_i^2 e_z; returned as (world force, body torque)."""
    rot = quat_to_rotmat(state[6:10])
    v_body = rot.T @ (state[3:6] - np.asarray(wind, float))
    r = np.column_stack([vehicle.arm * np.asarray(vehicle.rotor_xy), np.zeros(4)])
    local = v_body[None, :] + np.cross(state[10:13], r)
    thrust = np.column_stack([np.zeros(4), np.zeros(4), vehicle.b * omega**2])
    drag = -omega[:, None] * local * np.array([vehicle.rotor_drag_xy, vehicle.rotor_drag_xy, vehicle.rotor_drag_z])
    flap = -vehicle.rotor_flapping * omega[:, None] * np.cross(local, [0.0, 0.0, 1.0])
    yaw = np.column_stack([np.zeros(4), np.zeros(4), np.asarray(vehicle.rotor_spin) * vehicle.k * omega**2])
    force_b = (thrust + drag).sum(axis=0)
    torque_b = np.cross(r, thrust + drag).sum(axis=0) + (yaw + flap).sum(axis=0)
    return rot @ force_b, torque_b


@pytest.mark.parametrize("base", [HUMMINGBIRD, CRAZYFLIE2, X4_FLYER])
def test_per_rotor_drag_and_flapping_equal_rotorpys_wrench_at_random_states(base):
    rng = np.random.default_rng(5)
    v = base.replace(rotor_drag_model="rotorpy", rotor_drag_xy=2e-5, rotor_drag_z=3e-5, rotor_flapping=4e-6, **BARE)
    for _ in range(8):
        x = make_state(position=(0, 0, 3), velocity=rng.uniform(-4, 4, 3), euler=rng.uniform(-1, 1, 3),
                       rates=rng.uniform(-6, 6, 3))
        w = v.hover_omega * rng.uniform(0.6, 1.4, 4)
        wind = rng.uniform(-3, 3, 3)
        force, torque = _wrench(v, x, w, wind)
        f_ref, t_ref = _rotorpy_wrench(v, x, w, wind)
        assert force == pytest.approx(f_ref, rel=1e-10, abs=1e-12 * v.mass * v.g)
        assert torque == pytest.approx(t_ref, rel=1e-9, abs=1e-10 * v.arm * v.mass * v.g)


@pytest.mark.parametrize("base", [X4_FLYER, CRAZYFLIE2], ids=["plus layout", "X layout"])
def test_translating_without_rotation_gives_the_hand_derived_drag_moments(base):
    """No rotation: v_i = v_B, so sum H_i is Förster's force and the moment is
    (-kz v_z sum w_i y_i, kz v_z sum w_i x_i, kxy sum w_i (y_i v_x - x_i v_y))."""
    kxy, kz = 2e-5, 3e-5
    v = base.replace(rotor_drag_model="rotorpy", rotor_drag_xy=kxy, rotor_drag_z=kz, **BARE)
    com = v.replace(rotor_drag_model="com")
    w = v.hover_omega * np.array([0.9, 1.1, 1.0, 0.95])
    vel = np.array([1.5, -2.0, 0.7])
    x = make_state(position=(0, 0, 3), velocity=vel)
    force, torque = _wrench(v, x, w)
    f_com, t_com = _wrench(com, x, w)
    assert force == pytest.approx(f_com, rel=1e-12)
    px, py = v.arm * np.asarray(v.rotor_xy).T
    drag_moment = np.array([-kz * vel[2] * np.dot(w, py), kz * vel[2] * np.dot(w, px),
                            kxy * np.dot(w, py * vel[0] - px * vel[1])])
    assert torque - t_com == pytest.approx(drag_moment, rel=1e-9)
    assert np.abs(drag_moment).min() > 0.0
    # Equal rotor speeds: the moments cancel in both layouts.
    _, t_eq = _wrench(v, x, np.full(4, v.hover_omega))
    _, t_eq_com = _wrench(com, x, np.full(4, v.hover_omega))
    assert t_eq - t_eq_com == pytest.approx([0.0, 0.0, 0.0], abs=1e-15)


@pytest.mark.parametrize("base", [X4_FLYER, CRAZYFLIE2], ids=["plus layout", "X layout"])
def test_spinning_in_still_air_gives_rotation_damping_moments_and_no_net_force(base):
    """Yaw rate r: v_i = r (-y_i, x_i, 0), the in-plane forces cancel and M_z = -4 w kxy r arm^2;
    roll rate p: v_i = (0, 0, p y_i), M_x = -kz w p sum y_i^2 = -2 w kz p arm^2 (both layouts)."""
    kxy, kz = 2e-5, 3e-5
    v = base.replace(rotor_drag_model="rotorpy", rotor_drag_xy=kxy, rotor_drag_z=kz, **BARE)
    om = v.hover_omega
    w = np.full(4, om)
    base_force, base_torque = _wrench(v.replace(rotor_drag_xy=0.0, rotor_drag_z=0.0),
                                      make_state(position=(0, 0, 3)), w)
    r = 7.0
    force, torque = _wrench(v, make_state(position=(0, 0, 3), rates=(0, 0, r)), w)
    assert force - base_force == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert torque[2] == pytest.approx(-4 * om * kxy * r * v.arm**2, rel=1e-12)
    assert torque[:2] == pytest.approx([0.0, 0.0], abs=1e-15)
    p = 5.0
    _, torque = _wrench(v, make_state(position=(0, 0, 3), rates=(p, 0, 0)), w)
    assert torque[0] == pytest.approx(-2 * om * kz * p * v.arm**2, rel=1e-12)
    assert torque[1:] - base_torque[1:] == pytest.approx([0.0, 0.0], abs=1e-15)
    # The centre-of-mass model has neither moment.
    _, t_com = _wrench(v.replace(rotor_drag_model="com"), make_state(position=(0, 0, 3), rates=(p, 0, r)), w)
    assert t_com == pytest.approx(base_torque, abs=1e-15)


def test_a_yaw_spin_decays_under_the_per_rotor_drag_at_the_closed_form_rate():
    """Hover speeds, yaw rate r: J_z r' = -4 w kxy arm^2 r, so r(t) = r0 exp(-4 w kxy arm^2 t / J_z)."""
    kxy = 2e-6
    v = CRAZYFLIE2.replace(rotor_drag_model="rotorpy", rotor_drag_xy=kxy, **BARE)
    om = v.hover_omega
    s = make_state(position=(0, 0, 50), rates=(0, 0, 20.0), rotors=(om,) * 4)[None].copy()
    contact = np.zeros(1, dtype=np.bool_)
    simulate(s, np.full((1, 4), om), np.zeros((1, 3)), v.to_array()[None], 0.002, 250, contact)
    assert s[0, 12] == pytest.approx(20.0 * math.exp(-4 * om * kxy * v.arm**2 * 0.5 / v.Jz), rel=1e-9)


# --- bit for bit ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(VEHICLE_PRESETS))
def test_explicit_defaults_fly_the_preset_bit_for_bit(name):
    actions = np.random.default_rng(3).uniform(-1.3, 1.3, (30, 3, 4))
    preset = VEHICLE_PRESETS[name]
    assert preset.replace(**DEFAULTS) == preset
    for x, y in zip(flown_rows(actions, vehicle=preset), flown_rows(actions, vehicle=preset.replace(**DEFAULTS))):
        assert np.array_equal(x, y)


def test_the_model_switches_without_coefficients_fly_the_plain_vehicle_bit_for_bit():
    actions = np.random.default_rng(4).uniform(-1.3, 1.3, (30, 3, 4))
    switched = CRAZYFLIE2.replace(ground_effect_model="multirotor", rotor_drag_model="rotorpy", ground_effect_body=1.0)
    assert not switched.has_aero
    for x, y in zip(flown_rows(actions, vehicle="crazyflie2"), flown_rows(actions, vehicle=switched)):
        assert np.array_equal(x, y)


def test_block_physics_with_the_new_models_equals_single_vehicle_physics_bit_for_bit():
    rng = np.random.default_rng(8)
    vs = [with_aero("crazyflie2", ground_effect_model="multirotor", rotor_drag_model="rotorpy"), CRAZYFLIE2,
          with_aero("hummingbird", rotor_drag_model="rotorpy").replace(rotor_flapping=1e-5),
          with_aero("x4_flyer", ground_effect_model="multirotor"), with_aero("crazyflie2")]
    n = 21
    params = np.stack([vs[i % len(vs)].to_array() for i in range(n)])
    state = np.stack([make_state(position=(0, 0, rng.uniform(0.01, 0.3)), velocity=rng.uniform(-2, 2, 3),
                                 euler=rng.uniform(-0.4, 0.4, 3), rates=rng.uniform(-3, 3, 3),
                                 rotors=(params[i, P_OMEGA_MAX] * 0.6,) * 4) for i in range(n)])
    cmd = params[:, P_OMEGA_MAX:P_OMEGA_MAX + 1] * rng.uniform(0.5, 0.8, (n, 4))
    wind = rng.uniform(-3, 3, (n, 3))
    a, contact, b, _ = fly_one_by_one_and_in_blocks(params, state, cmd, wind)
    assert np.array_equal(a, b)
    assert a.shape == (n, STATE_SIZE)
    # The new models moved the states (the comparison is not between two unchanged rollouts).
    plain = np.stack([vs[i % len(vs)].replace(**DEFAULTS).to_array() for i in range(n)])
    c = state.copy()
    simulate(c, cmd, wind, plain, 0.002, 5, contact)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[2], c[2]) and not np.array_equal(a[3], c[3])


# --- validation, randomization, presets --------------------------------------------------


@pytest.mark.parametrize("field, bad, says", [
    ("ground_effect_model", "double", "'single', 'multirotor'"),
    ("rotor_drag_model", "hub", "'com', 'rotorpy'"),
    ("ground_effect_body", -0.1, ">= 0"),
    ("rotor_flapping", float("nan"), "finite"),
    ("ground_effect_body", "2", "finite"),
])
def test_new_fields_are_validated_with_a_one_line_error_naming_them(field, bad, says):
    with pytest.raises(ValueError, match=field) as e:
        CRAZYFLIE2.replace(**{field: bad})
    assert says in str(e.value) and "\n" not in str(e.value)


def test_a_body_coefficient_that_makes_the_ground_effect_diverge_is_refused():
    CRAZYFLIE2.replace(ground_effect=1.0, ground_effect_model="multirotor", ground_effect_body=4.0)
    with pytest.raises(ValueError, match="ground_effect_body.*diverge"):
        CRAZYFLIE2.replace(ground_effect=2.0, ground_effect_model="multirotor", ground_effect_body=20.0)
    CRAZYFLIE2.replace(ground_effect_body=20.0)  # unused by the single-rotor model


def test_parameter_rows_and_json_round_trip_the_models_and_reject_unknown_codes():
    v = with_aero("hummingbird", ground_effect_model="multirotor", rotor_drag_model="rotorpy").replace(
        rotor_flapping=1e-6, ground_effect_body=1.5)
    row = v.to_array()
    assert Vehicle.from_array(row) == v
    assert make_vehicle(json.loads(json.dumps(vehicle_to_json(v)))) == v
    row[list(v.as_dict()).index("rotor_drag_model")] = 2.0
    with pytest.raises(ValueError, match="rotor_drag_model"):
        Vehicle.from_array(row)


def test_the_new_coefficients_are_randomizable_with_absolute_ranges():
    nominal = with_aero("crazyflie2", ground_effect_model="multirotor", rotor_drag_model="rotorpy")
    rand = make_randomization({"ground_effect_body": ("abs", 0.5, 3.0), "rotor_flapping": ("abs", 0.0, 1e-6)})
    rand.check_extremes(nominal)
    draws = [rand.sample(nominal, np.random.default_rng(s)) for s in range(20)]
    kb = np.array([p.ground_effect_body for p in draws])
    flap = np.array([p.rotor_flapping for p in draws])
    assert kb.min() >= 0.5 and kb.max() <= 3.0 and np.unique(kb).size == 20
    assert flap.min() >= 0.0 and flap.max() <= 1e-6 and np.unique(flap).size == 20
    with pytest.raises(ValueError, match="ground_effect_body"):
        make_randomization({"ground_effect_body": ("abs", 0.0, 30.0)}).check_extremes(nominal.replace(ground_effect=2.0))


def test_rotorpy_coefficients_are_its_published_numbers():
    assert rotorpy_rotor_drag("hummingbird") == {"rotor_drag_xy": 1.19e-04, "rotor_drag_z": 2.32e-04,
                                                 "rotor_flapping": 0.0}
    assert rotorpy_rotor_drag("crazyflie2") == {"rotor_drag_xy": 10.2506e-07, "rotor_drag_z": 7.553e-07,
                                                "rotor_flapping": 0.0}
    with pytest.raises(ValueError, match="rotorpy_rotor_drag.*x4_flyer"):
        rotorpy_rotor_drag("x4_flyer")
    v = with_aero("hummingbird", rotor_drag_model="rotorpy").replace(**rotorpy_rotor_drag("hummingbird"))
    assert v.rotor_drag_model == "rotorpy" and v.rotor_drag_xy == 1.19e-04
    assert with_aero("crazyflie2").rotor_drag_model == "com"  # with_aero's default stays the Förster model
    assert X_LAYOUT == CRAZYFLIE2.rotor_xy
