"""The recipes of CONTRIBUTING.md, each with a minimal example: a controller registered by
an entry point, a learned entrant dropped in a folder, a task, a wind and a vehicle."""

import shutil
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from quad_gym.baselines.rollout import controller_names, run_episodes

ROOT = Path(__file__).resolve().parent.parent

ALTITUDE_HOLD = textwrap.dedent('''
    """Recipe 1's example: altitude hold with equal rotor speeds (no attitude control)."""
    import math
    from dataclasses import dataclass

    import numpy as np

    from quad_gym.baselines.base import Controller, Gains


    @dataclass(frozen=True)
    class AltitudeHoldGains(Gains):
        kp_z: float = 4.0  # 1/s^2
        kd_z: float = 3.0  # 1/s


    class AltitudeHold(Controller):
        """Collective thrust m (g + kp_z e_z + kd_z e_vz), the same speed on every rotor."""

        name = "altitude_hold"
        detail = "vertical PD, equal rotor speeds (CONTRIBUTING.md example)"
        feedback_gains = ("kp_z", "kd_z")
        Gains = AltitudeHoldGains

        def __init__(self, vehicle=None, dt=0.01, num_envs=1, gains=None):
            from quad_gym import X4_FLYER

            super().__init__(vehicle or X4_FLYER, dt, num_envs)
            self.gains = gains or AltitudeHoldGains()

        def reset(self, mask=None):
            pass

        def compute(self, measured, reference):
            self._check_inputs(measured, reference)
            v, g = self.vehicle, self.gains
            thrust = v.mass * (v.g + g.kp_z * (reference[:, 2] - measured[:, 2])
                               + g.kd_z * (reference[:, 5] - measured[:, 5]))
            w = np.sqrt(np.clip(thrust, 0.0, None) / (4.0 * v.b))
            self.omega[:] = np.clip(w, v.omega_min, v.omega_max)[:, None]
            self.wrench[:, 0] = thrust
            self.attitude_desired[:] = 0.0
            self.attitude_desired[:, 2] = reference[:, 9]
            return self.omega
''')


@pytest.fixture
def altitude_hold(tmp_path, monkeypatch):
    """Recipe 1 as a package would ship it: the module and one entry point."""
    (tmp_path / "my_controllers.py").write_text(ALTITUDE_HOLD)
    info = tmp_path / "my_controllers-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-controllers\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[quad_gym.controllers]\naltitude_hold = my_controllers:AltitudeHold\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "altitude_hold"
    sys.modules.pop("my_controllers", None)


def test_recipe_controller_one_module_and_one_entry_point(altitude_hold, tmp_path):
    import quad_gym.bench as bench
    from quad_gym.baselines.demo import main as demo

    assert altitude_hold in controller_names()
    hover = dict(task="hover", wind="none", randomize="none", episode_length=6.0)
    m = run_episodes(altitude_hold, hover, [0], initial_state={"position": (0.0, 0.0, 4.5)}, traces=True)
    z = m.rollout.measured[:, 0, 2]
    assert z[0] == pytest.approx(4.5) and abs(z[np.isfinite(z)][-1] - 5.0) < 0.02  # climbs to the target
    res = bench.run_bench(tmp_path / "bench", scenarios=("hover_gusts",), controllers=(altitude_hold,), episodes=1,
                          length_cap=0.5, progress=False, plots=False, shipped=False, log=lambda s: None)
    assert [e.name for e in res["plan"].entrants] == [altitude_hold]
    assert "vertical PD" in res["plan"].entrants[0].detail and len(res["rows"]) == 1
    assert demo(["--controllers", altitude_hold, "--seconds", "0.5", "--wind", "none"]) == 0


def test_recipe_learned_entrant_is_a_folder(tmp_path):
    pytest.importorskip("stable_baselines3")
    from quad_gym.bench.plan import SHIPPED_DIR, discover_policies, make_plan

    shipped = [s for s in discover_policies() if (s[0] / "policy.safetensors").exists()]  # a single run, not a set
    assert shipped, "no shipped policy under train/policies/"
    mine = tmp_path / "policies" / "my_policy"
    shutil.copytree(shipped[0][0], mine)
    plan = make_plan(["hover_gusts"], [], [], 1, 3_000_000_000, shipped=True, shipped_dir=mine.parent,
                     log=lambda s: None)
    assert [e.name for e in plan.entrants] == ["my_policy"] and plan.entrants[0].kind == "policy"
    assert SHIPPED_DIR == ROOT / "train" / "policies"


def test_recipe_task_from_options_and_the_kernel_switch():
    from quad_gym.tasks import TASK_NAMES, make_task, reference

    route = ((0.0, 0.0, 2.0), (2.0, 0.0, 2.0), (2.0, 2.0, 3.0))
    spec = make_task("waypoints", waypoints=route)
    assert spec.name in TASK_NAMES
    out = np.empty(12)
    reference(spec.sample_params(0), 0.0, out)
    np.testing.assert_allclose(out[0:3], route[0])
    env = dict(task="waypoints", task_options={"waypoints": route}, wind="none", randomize="none",
               episode_length=4.0)
    m = run_episodes("se3", env, [0]).records[0]
    assert not m["terminated"] and m["position_max"] < 0.5


def test_recipe_wind_preset_is_a_composition():
    from quad_gym.wind import WIND_PRESETS, WindSpec, make_wind

    mine = WindSpec(speed=3.0, direction_deg=90.0, gust_amplitude=1.0, gust_period=4.0)
    assert make_wind({"preset": "steady", "speed": 3.0, "direction_deg": 90.0, "gust_amplitude": 1.0,
                      "gust_period": 4.0}) == mine
    assert "steady" in WIND_PRESETS
    env = dict(task="hover", wind=mine, randomize="none", episode_length=3.0)
    r = run_episodes("pid", env, [0], traces=True).rollout
    w = r.wind[np.isfinite(r.wind[:, 0, 1]), 0]
    assert np.all(w[:, 1] > 1.5) and np.all(np.abs(w[:, 0]) < 1e-9)  # towards +y (90 deg), 3 +- 1 m/s


def test_recipe_vehicle_is_data():
    from quad_gym.vehicle import HUMMINGBIRD, VEHICLE_PRESETS, X_LAYOUT, make_vehicle

    mine = HUMMINGBIRD.replace(mass=0.6, rotor_xy=X_LAYOUT)
    assert make_vehicle({"preset": "hummingbird", "mass": 0.6, "rotor_xy": [list(xy) for xy in X_LAYOUT]}) == mine
    assert set(VEHICLE_PRESETS) >= {"x4_flyer", "crazyflie2", "hummingbird"}
    env = dict(task="hover", wind="none", randomize="none", vehicle=mine, episode_length=4.0)
    m = run_episodes("se3", env, [0], initial_state={"position": (0.3, -0.2, 4.8)}).records[0]
    assert not m["terminated"] and m["position_max"] < 0.5
