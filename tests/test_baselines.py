"""Tests of the PID and SE(3) baselines (baselines/pid.py, baselines/se3.py) and the mixer.

Closed loops fly through the project's runner (``baselines.rollout.run_episodes``: the env
at 500 Hz physics, control at 100 Hz); open-loop batching checks step ``dynamics.simulate``
directly. Bounds were measured (numbers in the comments) and carry a margin of about 2x.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import FrozenInstanceError, fields

import numpy as np
import pytest

from quad_gym.baselines.mixer import mix_one
from quad_gym.baselines.pid import PID, PIDGains
from quad_gym.baselines.se3 import SE3, SE3Gains
from quad_gym.baselines.base import TUNED_DIR as OUT_DIR
from quad_gym.baselines.rollout import run_episodes
from quad_gym.dynamics import make_state, simulate, states_to_measured
from quad_gym.randomization import make_randomization
from quad_gym.tasks import make_task, reference
from quad_gym.vehicle import X4_FLYER
from quad_gym.envs import layout as L

CONTROLLERS = [PID, SE3]
IDS = ["pid", "se3"]
V = X4_FLYER
HOVER = math.sqrt(V.mass * V.g / (4 * V.b))


def _realised_wrench(omega, vehicle=V):
    return vehicle.mixer @ (np.asarray(omega) ** 2)


def _euler_tilt_deg(euler):
    return np.degrees(np.arccos(np.clip(np.cos(euler[..., 0]) * np.cos(euler[..., 1]), -1.0, 1.0)))


def _hover(c, start, euler_deg=(0, 0, 0), yaw_rad=0.0, target=(0, 0, 5), target_yaw=0.0, seconds=10.0,
           pos_fail=10.0, max_tilt_deg=90.0):
    """One hover episode of controller ``c`` through the runner, nominal plant, no wind,
    starting at rest at ``start`` with the given attitude; returns (record, measured (T, 12))."""
    euler = (math.radians(euler_deg[0]), math.radians(euler_deg[1]), yaw_rad)
    env = dict(task="hover", task_options={"position": tuple(target), "yaw": target_yaw}, wind="none",
               randomize="none", episode_length=seconds, max_position_error=pos_fail, max_tilt_deg=max_tilt_deg)
    res = run_episodes(c, env, [0], initial_state={"position": start, "euler": euler, "velocity": (0, 0, 0)},
                       traces=True)
    r = res.rollout
    return res.records[0], r.measured[r.alive[:, 0], 0]


_HELIX = make_task("helix").sample_params(0)


def helix_reference(t: float, out: np.ndarray) -> np.ndarray:
    """Every row of ``out`` (N, 12): the helix task's reference at time ``t``."""
    row = np.empty(12)
    reference(_HELIX, t, row)
    out[:] = row
    return out


def perturbed_vehicles(rng, count, error=0.15):
    rnd = make_randomization({0.15: "uniform15", 0.3: "uniform30"}[error])
    return [rnd.sample(V, rng) for _ in range(count)]


# --- open loop ---------------------------------------------------------------------


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_zero_error_hover_gives_hover_rotor_speeds(cls):
    assert HOVER == pytest.approx(861.1, abs=0.05)  # sqrt(m g / 4 b)
    c = cls(V, 0.01, 3)
    meas = np.zeros((3, 12))
    meas[:, L.MEAS_POS] = (1.0, -2.0, 5.0)
    meas[:, 8] = 0.3  # any heading
    ref = np.zeros((3, 12))
    ref[:, L.REF_POS] = meas[:, L.MEAS_POS]
    ref[:, 9] = 0.3
    for _ in range(3):  # stays there: integrators and filters see zero error
        omega = c.compute(meas, ref).copy()
        np.testing.assert_allclose(omega, HOVER, rtol=1e-9)
        np.testing.assert_allclose(c.wrench[:, 0], V.mass * V.g, rtol=1e-12)
        np.testing.assert_allclose(c.wrench[:, 1:], 0.0, atol=1e-9)
        assert not c.saturated.any()
        np.testing.assert_allclose(c.attitude_desired, [[0.0, 0.0, 0.3]] * 3, atol=1e-12)


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_attitude_command_is_the_unfiltered_set_point(cls):
    """PID's attitude P loop and SE(3)'s R_d act on the set-point without a filter, so the
    attitude their inner loops track (``attitude_command``) is ``attitude_desired``."""
    c = cls(V, 0.01, 2)
    meas = np.zeros((2, 12))
    meas[:, 2] = 5.0
    meas[1, 0] = 0.3  # 30 cm off in x: a pitch command
    ref = np.zeros((2, 12))
    ref[:, 2] = 5.0
    ref[:, 9] = 0.2
    c.compute(meas, ref)
    assert c.attitude_command is c.attitude_desired
    assert abs(c.attitude_command[1, 1]) > 1e-3 and c.attitude_command[0, 2] == pytest.approx(0.2)


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_input_shape_checked(cls):
    c = cls(V, 0.01, 2)
    with pytest.raises(ValueError, match="shape"):
        c.compute(np.zeros((3, 12)), np.zeros((3, 12)))
    with pytest.raises(ValueError, match="shape"):
        c.compute(np.zeros((2, 12)), np.zeros((2, 11)))


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_outputs_within_rotor_limits(cls):
    rng = np.random.default_rng(3)
    n = 64
    c = cls(V, 0.01, n)
    meas = np.zeros((n, 12))
    meas[:, L.MEAS_POS] = rng.uniform(-5, 5, (n, 3))
    meas[:, L.MEAS_VEL] = rng.uniform(-5, 5, (n, 3))
    meas[:, L.MEAS_EULER] = rng.uniform(-1.5, 1.5, (n, 3))
    meas[:, L.MEAS_RATES] = rng.uniform(-5, 5, (n, 3))
    ref = np.zeros((n, 12))
    ref[:, L.REF_POS] = rng.uniform(-5, 5, (n, 3))
    ref[:, 9] = rng.uniform(-3, 3, n)
    omega = c.compute(meas, ref)
    assert np.isfinite(omega).all()
    assert (omega >= V.omega_min - 1e-9).all() and (omega <= V.omega_max + 1e-9).all()


# --- mixer priority -----------------------------------------------------------------


def test_mixer_huge_yaw_keeps_thrust_roll_pitch():
    p = V.to_array()
    out = np.zeros(4)
    T, tx, ty = V.mass * V.g, 0.8, -0.5
    sat = mix_one(T, tx, ty, 100.0, p, out)
    assert sat
    w = _realised_wrench(out)
    np.testing.assert_allclose(w[:3], [T, tx, ty], rtol=1e-9)
    assert 0.0 < w[3] < 100.0  # yaw clipped, sign kept ...
    # ... to the most the rotor limits allow: some rotor sits on a limit.
    assert np.isclose(out, V.omega_max, rtol=1e-9).any() or np.isclose(out, V.omega_min, rtol=1e-9).any()
    # Negative yaw alike.
    mix_one(T, tx, ty, -100.0, p, out)
    w = _realised_wrench(out)
    np.testing.assert_allclose(w[:3], [T, tx, ty], rtol=1e-9)
    assert -100.0 < w[3] < 0.0
    # Naive per-rotor clipping of the same request would have lost roll/pitch entirely.
    naive = np.sqrt(np.clip(np.linalg.solve(V.mixer, [T, tx, ty, 100.0]), V.omega_min**2, V.omega_max**2))
    wn = _realised_wrench(naive)
    assert abs(wn[1] - tx) > 0.5 * abs(tx) or abs(wn[2] - ty) > 0.5 * abs(ty)


def test_mixer_huge_roll_pitch_keeps_direction_and_thrust():
    p = V.to_array()
    out = np.zeros(4)
    T = V.mass * V.g
    for tx, ty in [(100.0, 40.0), (-30.0, 90.0), (0.0, -50.0)]:
        assert mix_one(T, tx, ty, 0.2, p, out)
        w = _realised_wrench(out)
        assert w[0] == pytest.approx(T, rel=1e-9)
        # torque direction preserved: realised (tx, ty) parallel to the request
        assert w[1] * ty - w[2] * tx == pytest.approx(0.0, abs=1e-9 * (abs(tx) + abs(ty)))
        assert w[1] * tx + w[2] * ty > 0
        assert (out >= V.omega_min - 1e-9).all() and (out <= V.omega_max + 1e-9).all()


def test_mixer_unsaturated_is_exact_inverse():
    p = V.to_array()
    out = np.zeros(4)
    req = np.array([V.mass * V.g * 1.1, 0.3, -0.2, 0.05])
    assert not mix_one(*req, p, out)
    np.testing.assert_allclose(_realised_wrench(out), req, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_huge_yaw_request_does_not_upset_roll_pitch(cls):
    """Tilted 20 deg with a 3 rad yaw error: the yaw request saturates, tilt still recovers."""
    c = cls(V, 0.01, 1)
    m, x = _hover(c, (0, 0, 5), euler_deg=(20, 0, 0), target_yaw=3.0, seconds=10.0)
    assert not m["terminated"]
    # measured: max position error 0.07 m (PID) / 0.47 m (SE3, e_R ~ sin of the yaw error)
    assert np.linalg.norm(x[:, :3] - (0, 0, 5), axis=1).max() < 1.0
    assert _euler_tilt_deg(x[100:, 6:9]).max() < 20.0  # measured 2.5 / 9.7 deg
    assert np.linalg.norm(x[-1, :3] - (0, 0, 5)) < 0.1


# --- closed loop --------------------------------------------------------------------

# Helix position RMSE (t >= 5 s, 15 s run), measured with the tuned gains: PID 0.026 m
# nominal, <= 0.034 m over 20 plants at +-15 %; SE(3) 0.021 / <= 0.027 m. Attitude RMSE
# (desired vs true): PID 0.18-0.19 deg, SE(3) 0.009-0.018 deg.
HELIX_POS_BOUND = {"pid": 0.07, "se3": 0.06}
HELIX_ATT_BOUND = {"pid": 0.4, "se3": 0.05}


@pytest.mark.parametrize("motor_tau", [0.0, 0.05], ids=["ideal-motors", "lag-50ms"])
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_helix_tracking(cls, motor_tau):
    """The tuners' helix from rest: the nominal plant and 3 at +-15 % (all with ``motor_tau``)."""
    groups = [(dict(randomize="none"), [0]), (dict(randomize="uniform15"), [2024, 2025, 2026])]
    over = {"plant_overrides": {"motor_tau": motor_tau}} if motor_tau else {}
    envs = [dict(task="helix", wind="none", episode_length=15.0, max_position_error=20.0, **kw, **over)
            for kw, _ in groups]
    res = run_episodes(cls(V, 0.01, 4), envs, [ss for _, ss in groups], initial_state={"velocity": (0, 0, 0)},
                       skip=5.0)
    pos = np.array([m["position_rmse"] for m in res.records])
    att = np.array([m["attitude_cmd_rmse_deg"] for m in res.records])
    assert not any(m["terminated"] for m in res.records)
    assert pos.max() < HELIX_POS_BOUND[cls.name], pos
    assert att.max() < HELIX_ATT_BOUND[cls.name], att


@pytest.mark.parametrize("euler", [(20, 0, 0), (0, -20, 0.5), (14, 14, 0)], ids=["roll", "pitch+yaw", "both"])
@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_hover_recovers_from_offset_and_tilt(cls, euler):
    c = cls(V, 0.01, 1)
    m, s = _hover(c, (1.0, 0.0, 5.0), euler_deg=euler[:2], yaw_rad=euler[2], seconds=6.0)
    assert not m["terminated"]
    err = np.linalg.norm(s[:, :3] - (0, 0, 5), axis=1)
    assert err[-1] < 0.05  # measured < 0.02 m at 5 s
    assert err.max() < 1.2
    assert _euler_tilt_deg(s[-1, 6:9]) < 1.0
    assert s[:, 0].min() > -0.2  # overshoot past the target < 20 % of the 1 m offset


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_tilt_limit(cls):
    """A target 50 m away: the desired and the actual tilt stay near the 30 deg limit."""
    c = cls(V, 0.01, 1)
    m, x = _hover(c, (0, 0, 5), target=(50, 0, 5), seconds=6.0, pos_fail=100.0)
    assert not m["terminated"]
    assert _euler_tilt_deg(x[:, L.MEAS_EULER]).max() < 32.0  # measured 30.3 / 30.0 deg
    assert abs(x[-1, 2] - 5.0) < 0.5


@pytest.mark.parametrize("euler", [(90, 0, 0), (-90, 30, 0), (90, 0, 1.0)], ids=["roll90", "roll-90+pitch30", "roll90+yaw"])
def test_se3_survives_90deg_roll(euler):
    c = SE3(V, 0.01, 1)
    m, s = _hover(c, (0, 0, 5), euler_deg=euler[:2], yaw_rad=euler[2], seconds=8.0, max_tilt_deg=180.0)
    assert not m["terminated"]
    assert s[:, 2].min() > 1.0  # measured lowest 2.2-2.7 m (from 5 m)
    assert np.linalg.norm(s[-1, :3] - (0, 0, 5)) < 0.05
    assert _euler_tilt_deg(s[-1, 6:9]) < 1.0


# --- batching and reset ---------------------------------------------------------------


def _initial_states(n):
    rng = np.random.default_rng(11)
    return np.stack([make_state(rng.uniform(-1, 1, 3) + (0, 10, 2), rng.uniform(-1, 1, 3),
                                rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 3), (HOVER,) * 4)
                     for _ in range(n)])


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_batched_equals_single_bit_for_bit(cls):
    n, steps = 5, 120
    rng = np.random.default_rng(5)
    plants = [V] + perturbed_vehicles(rng, n - 1, 0.15)
    params = np.stack([v.to_array() for v in plants])
    wind = np.zeros((n, 3))
    xb = _initial_states(n)
    xs = [xb[i : i + 1].copy() for i in range(n)]
    batch = cls(V, 0.01, n)
    singles = [cls(V, 0.01, 1) for _ in range(n)]
    mb, ms, ref = np.empty((n, 12)), np.empty((1, 12)), np.empty((n, 12))
    contact = np.zeros(n, dtype=bool)
    for k in range(steps):
        helix_reference(k * 0.01, ref)
        states_to_measured(xb, mb)
        ob = batch.compute(mb, ref).copy()
        for i in range(n):
            states_to_measured(xs[i], ms)
            oi = singles[i].compute(ms, ref[i : i + 1].copy())
            assert np.array_equal(oi[0], ob[i])
            assert np.array_equal(singles[i].wrench[0], batch.wrench[i])
            assert singles[i].saturated[0] == batch.saturated[i]
            assert np.array_equal(singles[i].attitude_desired[0], batch.attitude_desired[i])
            simulate(xs[i], oi, wind[i : i + 1], params[i : i + 1], 0.002, 5, contact[i : i + 1])
        simulate(xb, ob, wind, params, 0.002, 5, contact)
    for i in range(n):
        assert np.array_equal(xs[i][0], xb[i])


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_reset_mask_resets_only_those_envs(cls):
    n = 4
    x = _initial_states(n)
    meas, ref = np.empty((n, 12)), np.empty((n, 12))
    c = cls(V, 0.01, n)
    fresh = cls(V, 0.01, n)
    twin = cls(V, 0.01, n)  # same history, never reset
    for k in range(30):
        helix_reference(k * 0.01, ref)
        states_to_measured(x, meas)
        c.compute(meas, ref)
        twin.compute(meas, ref)
        x[:, 0] += 0.01  # drift so the integrators fill
    assert np.abs(c._state).sum() > 0
    mask = np.array([True, False, True, False])
    before = c._state.copy()
    c.reset(mask)
    assert (c._state[mask] == 0).all()
    assert np.array_equal(c._state[~mask], before[~mask])
    helix_reference(0.3, ref)
    states_to_measured(x, meas)
    out = c.compute(meas, ref).copy()
    out_fresh = fresh.compute(meas, ref).copy()
    out_twin = twin.compute(meas, ref).copy()
    assert np.array_equal(out[mask], out_fresh[mask])
    assert np.array_equal(out[~mask], out_twin[~mask])
    assert not np.array_equal(out_fresh[~mask], out_twin[~mask])  # the history mattered
    c.reset()
    assert (c._state == 0).all()
    with pytest.raises(ValueError, match="mask"):
        c.reset(np.ones(3, dtype=bool))


# --- gains ------------------------------------------------------------------------------

GAIN_CASES = [(g, f.name) for g in (PIDGains, SE3Gains) for f in fields(g)]


@pytest.mark.parametrize("gcls,name", GAIN_CASES, ids=[f"{g.__name__}.{n}" for g, n in GAIN_CASES])
def test_bad_gains_raise_naming_the_gain(gcls, name):
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match=name):
            gcls(**{name: bad})
    if name in gcls._nonneg:
        gcls(**{name: 0.0})
    else:
        with pytest.raises(ValueError, match=name):
            gcls(**{name: 0.0})


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_gain_consistency_checks(cls):
    g = cls.Gains
    with pytest.raises(ValueError, match="tilt_max_deg"):
        g(tilt_max_deg=90.0)
    with pytest.raises(ValueError, match="thrust_min_ratio"):
        g(thrust_min_ratio=1.0)
    with pytest.raises(ValueError, match="acc_z_max"):
        cls(V, 0.01, 1, gains=g(acc_z_max=10.0))
    with pytest.raises(TypeError):
        cls(V, 0.01, 1, gains=(PIDGains() if cls is SE3 else SE3Gains()))
    gains = g(tilt_max_deg=20.0)
    assert cls(V, 0.01, 2, gains=gains).gain_array[1, [f.name for f in fields(g)].index("tilt_max_deg")] == 20.0
    with pytest.raises(FrozenInstanceError):
        gains.tilt_max_deg = 10.0


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_defaults_are_the_tuned_gains(cls):
    path = OUT_DIR / f"{cls.name}.json"
    data = json.loads(path.read_text())
    assert cls.Gains() == cls.Gains.from_json(path)
    assert cls.Gains().as_dict() == data["gains"]
    assert data["metrics_tuning_plants"]["crashed"] == 0


# --- references and speed ---------------------------------------------------------------


@pytest.mark.parametrize("cls", CONTROLLERS, ids=IDS)
def test_speed(cls):
    """Loose bounds (shared CI machine); measured ~1.6 us at N=1, ~0.75 ms at N=4096."""
    for n, reps, limit in ((1, 2000, 50e-6), (4096, 20, 16e-3)):
        c = cls(V, 0.01, n)
        meas = np.zeros((n, 12))
        meas[:, 2] = 5.0
        ref = np.zeros((n, 12))
        ref[:, 2] = 5.2
        c.compute(meas, ref)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(reps):
                c.compute(meas, ref)
            best = min(best, (time.perf_counter() - t0) / reps)
        assert best < limit, f"{cls.name} N={n}: {best * 1e6:.1f} us per call"


def test_gain_groups_are_disjoint_fields_of_every_controller():
    """The like-for-like gain-robustness sweeps (benchmarks/controller_targets.py) perturb a
    controller's ``feedback_gains`` in one sweep and its ``filter_constants`` in another:
    both must be fields of its gains dataclass, non-empty and disjoint; AGDI's command
    filter bandwidth is a filter constant, as PID's and SE(3)'s filter time constants are."""
    from quad_gym.baselines.rollout import controller_class, controller_names

    for name in controller_names():
        cls = controller_class(name)
        names = {f.name for f in fields(cls.default_gains())}
        fb, fc = set(cls.feedback_gains), set(cls.filter_constants)
        assert fb and fc and fb <= names and fc <= names and not fb & fc, name
    assert "filt_wn" in controller_class("agdi").filter_constants
    assert {"att_ff_tau", "d_filter_tau"} <= set(controller_class("pid").filter_constants)
    assert "ff_tau" in controller_class("se3").filter_constants
