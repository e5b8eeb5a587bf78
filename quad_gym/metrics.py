"""Per-episode tracking metrics and bootstrap confidence intervals (pure numpy).

Definitions (used by the benchmark, the paper reproduction and the tests):

* **position RMSE**: ``sqrt(mean_t |p(t) - p_ref(t)|^2)`` over the evaluated window
  (default: after the first ``skip`` seconds, 5 s for the paper's scenario B);
* **max position error**: ``max_t |p(t) - p_ref(t)|`` over the same window;
* **attitude RMSE**: ``sqrt(mean_t |wrap(theta(t) - theta_d(t))|^2)`` over roll, pitch and
  yaw, in degrees, where ``theta_d`` is the attitude the controller commanded to its
  inner loop (the paper's Fig. 4c compares exactly these);
* **control effort**: mean over time of ``mean_i (omega_i / omega_hover)^2``, i.e. thrust
  relative to hover (1.0 = hovering);
* **saturation**: fraction of steps where any rotor command is within 0.1 % of a limit;
* **chatter**: mean over time of ``mean_i |omega_i(t) - omega_i(t - dt)|`` in rad/s;
* **success**: no termination before the end and max position error below ``bound``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["wrap_angle", "episode_metrics", "bootstrap_ci", "rmse"]


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)


def rmse(err) -> float:
    """Root mean square of the norms of the rows of ``err`` (T, k) (or of a 1-D array)."""
    err = np.asarray(err, dtype=np.float64)
    # Rows with a NaN (e.g. a command not computed at an episode's last state) are skipped.
    err = err[np.isfinite(err)] if err.ndim == 1 else err[np.all(np.isfinite(err), axis=-1)]
    if err.size == 0:
        return float("nan")
    sq = err**2 if err.ndim == 1 else np.sum(err**2, axis=-1)
    return float(np.sqrt(np.mean(sq)))


def episode_metrics(t, position, reference_position, attitude=None, attitude_desired=None, omega=None,
                    omega_limits=None, omega_hover=None, terminated=False, skip=0.0, bound=1.0) -> dict:
    """Metrics of one episode from its time series (see the module docstring)."""
    t = np.asarray(t, dtype=np.float64)
    window = t >= skip
    if not window.any():
        window = np.ones_like(t, dtype=bool)
    pos_err = np.asarray(position)[window] - np.asarray(reference_position)[window]
    norms = np.linalg.norm(pos_err, axis=-1)
    out = {
        "position_rmse": rmse(pos_err),
        "position_max": float(norms.max()) if norms.size else float("nan"),
        "terminated": bool(terminated),
        "duration": float(t[-1] - t[0] + (t[1] - t[0] if len(t) > 1 else 0.0)) if len(t) else 0.0,
    }
    if attitude is not None and attitude_desired is not None:
        att_err = wrap_angle(np.asarray(attitude)[window] - np.asarray(attitude_desired)[window])
        out["attitude_rmse_deg"] = float(np.degrees(rmse(att_err)))
    if omega is not None:
        omega = np.asarray(omega, dtype=np.float64)
        omega = omega[np.all(np.isfinite(omega), axis=-1)]
        if omega_hover is not None:
            out["effort"] = float(np.mean((omega / omega_hover) ** 2))
        if omega_limits is not None:
            lo, hi = omega_limits
            tol = 1e-3 * (hi - lo)
            sat = np.any((omega <= lo + tol) | (omega >= hi - tol), axis=-1)
            out["saturation"] = float(np.mean(sat))
        out["chatter"] = float(np.mean(np.abs(np.diff(omega, axis=0)))) if len(omega) > 1 else 0.0
    out["success"] = bool((not terminated) and out["position_max"] <= bound)
    return out


def bootstrap_ci(values, level: float = 0.95, n_boot: int = 2000, seed: int = 0):
    """Mean and percentile-bootstrap confidence interval ``(mean, lo, hi)`` of ``values``.

    NaNs are dropped; a single value gives ``(v, v, v)``; none gives NaNs.
    Deterministic for a given ``seed``.
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (float("nan"),) * 3
    mean = float(v.mean())
    if v.size == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(n_boot, v.size))
    means = v[idx].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return mean, float(lo), float(hi)
