"""scripts/waypoint_error_split.py: the error split on synthetic signals with closed-form answers."""

import numpy as np
import pytest


def _signal(freq, offset=0.02, amp=0.01, dt=0.01, length=20.0, episodes=2):
    t = np.arange(1, int(round(length / dt)) + 1) * dt
    err = np.zeros((t.size, episodes, 3))
    err[:, :, 0] = offset + amp * np.sin(2 * np.pi * freq * t)[:, None]
    return t, err


def test_offset_fluctuation_and_band_power_match_closed_forms(load_script):
    ws = load_script("waypoint_error_split")
    t, err = _signal(0.25)  # 0.25 Hz: whole periods in every 4 s window
    hold = t > 12.0  # 8 s: two whole periods
    s = ws.split(err, t, hold, skip=4.0, last_hold=(12.0, 20.0))
    assert s["hold_mean"] == pytest.approx([0.02, 0.0, 0.0], abs=1e-4)
    assert s["hold_std"] == pytest.approx([0.01 / np.sqrt(2), 0.0, 0.0], abs=1e-4)
    assert s["rmse"] == pytest.approx(np.sqrt(0.02 ** 2 + 0.01 ** 2 / 2), rel=1e-2)
    assert s["power_below_0.5hz"] > 0.99 and s["power_below_1hz"] > 0.99
    fast = ws.split(_signal(5.0)[1], t, hold, skip=4.0, last_hold=(12.0, 20.0))
    assert fast["power_below_1hz"] < 0.01  # a 5 Hz jitter has no slow power
    assert fast["episode_rmse"] == pytest.approx([s["episode_rmse"][0]] * 2, rel=1e-2)  # same amplitude, same RMSE
