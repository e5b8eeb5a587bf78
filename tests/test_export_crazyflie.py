"""examples/crazyflie_app: an exported entrant called from the firmware's controller hook,
compiled on the host against stubs of the firmware API (examples/crazyflie_app/host/stubs) and
fed the firmware's state estimate and setpoint; its motor forces must be the Python entrant's."""

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from quad_gym.baselines.rollout import make_controller
from quad_gym.dynamics import euler_to_quat, quat_to_euler
from quad_gym.train.export import export
from quad_gym.train.export.build import compiler
from quad_gym.vehicle import make_vehicle

APP = Path(__file__).resolve().parent.parent / "examples" / "crazyflie_app"
#: The real Crazyflie's spin directions: its power distribution (power_distribution_quadrotor.c)
#: speeds M2 and M4 up for a +z torque, so theirs is the +z reaction torque (quad_gym's spin +1).
CF_VEHICLE = "crazyflie2"  # the preset has the firmware's spin directions (M1 and M3 counter-clockwise)
RATE = 500.0  # Hz, the firmware's ATTITUDE_RATE: 2 stabilizer ticks per step

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler (cc or $CC) on this host")


def _build(tmp_path, entrant="pid"):
    export(entrant, "c", tmp_path / "entrant", vehicle=CF_VEHICLE, control_rate=RATE)
    exe = tmp_path / "app"
    res = subprocess.run([compiler(), "-std=c11", "-Wall", "-Wextra", "-Werror", f"-I{APP / 'host' / 'stubs'}",
                          f"-I{tmp_path / 'entrant'}", f'-DQG_ENTRANT_SOURCE="qg_{entrant}.c"', "-DQG_PERIOD_TICKS=2",
                          str(APP / "src" / "quad_gym_controller.c"), str(APP / "host" / "drive.c"), "-o", str(exe),
                          "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return exe


def _flight(n=300):
    """Firmware-side inputs of a climbing circle with attitude and rate oscillations, and the
    contract's (measured, reference) the app should build from them."""
    rows, meas, ref = [], [], []
    for k in range(n):
        t = k / RATE
        p = np.array([0.3 * math.sin(t), 0.3 * math.cos(t) - 0.3, 1.0 + 0.1 * t])
        v = np.array([0.3 * math.cos(t), -0.3 * math.sin(t), 0.1])
        euler = np.array([0.1 * math.sin(7 * t), -0.08 * math.cos(5 * t), 0.4 + 0.2 * math.sin(t)])
        rates = np.array([0.7 * math.cos(7 * t), 0.4 * math.sin(5 * t), 0.2 * math.cos(t)])
        sp = p + np.array([0.02, -0.01, 0.03]) * math.cos(3 * t)
        sv, sa = v * 1.05, np.array([-0.3 * math.sin(t), -0.3 * math.cos(t), 0.0])
        yaw_deg, yaw_rate_deg = 30.0 * math.sin(0.5 * t), 15.0 * math.cos(0.5 * t)
        qw, qx, qy, qz = euler_to_quat(*euler)
        row = np.concatenate([p, v, [qx, qy, qz, qw], np.degrees(rates), sp, sv, sa, [yaw_deg, yaw_rate_deg]])
        row = row.astype(np.float32)  # what the firmware holds
        rows.append(row)
        q32 = row[6:10].astype(np.float64)
        m = np.concatenate([row[0:6], quat_to_euler(q32[3], q32[0], q32[1], q32[2]), np.radians(row[10:13])])
        yaw = math.remainder(math.radians(float(row[22])), 2 * math.pi)
        r = np.concatenate([row[13:22], [yaw, math.radians(float(row[23])), 0.0]])
        meas.append(m)
        ref.append(r)
    return np.array(rows), np.array(meas), np.array(ref)


def _run(exe, rows):
    text = "\n".join(" ".join(f"{x:.9g}" for x in row) for row in rows) + "\n"
    res = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    out = np.array([[float(x) for x in line.split()] for line in res.stdout.splitlines()])
    assert out.shape == (len(rows), 5) and np.all(out[:, 4] == 2)  # controlModeForce
    return out[:, :4]


def test_app_flies_the_export_like_the_python_entrant(tmp_path):
    exe = _build(tmp_path)
    rows, meas, ref = _flight()
    forces = _run(exe, rows)
    vehicle = make_vehicle(CF_VEHICLE)
    pid = make_controller("pid", vehicle, 1.0 / RATE, 1)
    omega = np.array([pid.compute(m[None], r[None])[0].copy() for m, r in zip(meas, ref, strict=True)])
    want = (omega / vehicle.omega_max) ** 2
    assert np.all((forces >= 0.0) & (forces <= 1.0))
    np.testing.assert_allclose(forces, want, rtol=0, atol=2e-5)


def test_app_hover_force_and_yaw_direction_match_the_firmware(tmp_path):
    exe = _build(tmp_path)
    hover = np.zeros(24, dtype=np.float32)
    hover[2] = hover[15] = 1.0  # at the set-point, level, at rest
    hover[9] = 1.0  # quaternion w
    spin = hover.copy()
    spin[12] = -60.0  # yawing clockwise at 60 deg/s: the controller asks for a +z torque
    f_hover, f_spin = _run(exe, [hover, spin])
    v = make_vehicle(CF_VEHICLE)
    np.testing.assert_allclose(f_hover, v.mass * v.g / 4.0 / (v.b * v.omega_max ** 2), rtol=1e-5)  # hover: mg/4 each
    # the firmware speeds M2 and M4 up for +torqueZ (power_distribution_quadrotor.c)
    assert f_spin[1] > f_hover[1] and f_spin[3] > f_hover[3] and f_spin[0] < f_hover[0] and f_spin[2] < f_hover[2]
