"""A policy observation predicted over the env's latency (``obs_predict_delay=True``).

With ``latency`` and no estimator, the observation's measured entries are ``D_m`` old when the
policy reads them and its action acts ``D_a`` later. A constant-rate prediction over ``D = D_m
+ D_a`` (the episode's drawn delays, on the physics grid) brings them to when the action acts:

    e_p <- e_p + D v              (v = the measured velocity, world frame)
    R   <- R exp(D [w]x)          (w = the measured body rates; R body to world)

the two-line predictor the project's control review proposed. Velocity error, body rates and yaw
error stay as measured (predicting the velocity error too moved the shipped residual's
``sensors_latency`` RMSE by under 1 %, docs/experiments.md). Only the policy observation
changes: ``info["measured"]`` and a residual's reference controller keep the raw measurement, so
AGDI under a residual flies exactly as alone. With ``estimator="ekf"`` the estimate is already at
the current time, and with no latency there is nothing to predict: then the option is a no-op
(the observation bit-identical).
"""

from __future__ import annotations

import numpy as np

from . import layout as L

__all__ = ["delay_seconds", "predict_observation"]


def delay_seconds(latency: np.ndarray, substeps: int, dt_phys: float) -> np.ndarray:
    """Each env's measurement plus actuation delay (s) from its latency record (N, LATENCY_SIZE)."""
    lat = np.asarray(latency, dtype=np.int64)
    steps = lat[:, L.LATENCY_MEAS_STEPS] + lat[:, L.LATENCY_ACT_STEPS]
    sub = lat[:, L.LATENCY_MEAS_SUBSTEPS] + lat[:, L.LATENCY_ACT_SUBSTEPS]
    return (steps * substeps + sub) * dt_phys


def predict_observation(obs: np.ndarray, delay: np.ndarray, rows=None) -> None:
    """Predict ``obs`` (N, D) float32 in place over ``delay`` (N,) s; only ``rows`` (indices or
    None: all) and only where the delay is > 0. Entries stay within the observation's +-OBS_LIMIT."""
    delay = np.asarray(delay, dtype=np.float64)
    idx = np.arange(obs.shape[0]) if rows is None else np.asarray(rows, dtype=np.int64)
    idx = idx[delay[idx] > 0.0]
    if idx.size == 0:
        return
    d = delay[idx]
    o = obs[idx].astype(np.float64)
    v = o[:, L.OBS_VEL_ERR] * L.OBS_VEL_SCALE + o[:, L.OBS_REF_VEL] * L.OBS_REF_SCALE
    pos = o[:, L.OBS_POS_ERR] + d[:, None] * v / L.OBS_POS_SCALE
    rot = o[:, L.OBS_ROTATION].reshape(-1, 3, 3) @ _exp_so3(o[:, L.OBS_RATES] * (L.OBS_RATE_SCALE * d[:, None]))
    lim = L.OBS_LIMIT
    obs[idx, L.OBS_POS_ERR_AT:L.OBS_POS_ERR_AT + 3] = np.clip(pos, -lim, lim)
    obs[idx, L.OBS_ROTATION_AT:L.OBS_ROTATION_AT + 9] = rot.reshape(-1, 9)


def _exp_so3(theta: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation matrices (N, 3, 3) of the rotation vectors ``theta`` (N, 3)."""
    a = np.linalg.norm(theta, axis=1)
    k = np.zeros((theta.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -theta[:, 2], theta[:, 1], -theta[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = theta[:, 2], -theta[:, 1], theta[:, 0]
    small = a < 1e-8  # the series' first terms there (exact to float64 at these angles)
    safe = np.where(small, 1.0, a)
    s = np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 - a * a / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + s[:, None, None] * k + c[:, None, None] * (k @ k)
