"""Per-episode tracking metrics and bootstrap confidence intervals (pure numpy).

Definitions (used by the benchmark, the paper reproduction and the tests):

* **position RMSE**: ``sqrt(mean_t |p(t) - p_ref(t)|^2)`` over the evaluated window
  (default: after the first ``skip`` seconds, 5 s for the paper's scenario B);
* **max position error**: ``max_t |p(t) - p_ref(t)|`` over the same window;
* **attitude RMSE** (``attitude_rmse_deg``, every entrant): RMS over the window of the
  geodesic angle (degrees) between the vehicle's attitude and the attitude its *reference
  trajectory* implies by differential flatness: thrust axis along ``a_ref + g e_z``,
  heading ``psi_ref`` (:func:`reference_attitude`). The same target for every
  controller and learned policy;
* **commanded-attitude RMSE** (``attitude_cmd_rmse_deg``, controllers): the same angle
  against the attitude the controller's inner loop was commanded (after its filters),
  i.e. how well the inner loop tracks what it was asked;
* **control effort**: mean over time of ``mean_i (omega_i / omega_hover)^2``, i.e. thrust
  relative to hover (1.0 = hovering);
* **saturation**: fraction of steps where any rotor command is within 0.1 % of a limit;
* **chatter**: mean over time of ``mean_i |omega_i(t) - omega_i(t - dt)|`` in rad/s, over
  the whole episode (``chatter_steady``: only after ``steady_after`` seconds);
* **success**: no termination before the end and max position error below ``bound``;
* **waypoints reached** (:func:`waypoints_reached`): closest approach to each waypoint
  during its hold window below a tolerance.

Rows with a NaN (a command not computed at an episode's last state) are left out.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wrap_angle", "episode_metrics", "bootstrap_ci", "wilson_ci", "rate_ci", "rmse", "attitude_angle", "euler_to_quaternion",
           "reference_attitude", "waypoints_reached", "WAYPOINT_TOLERANCE"]

#: A waypoint counts as reached when the vehicle comes this close (m) during its hold.
WAYPOINT_TOLERANCE = 0.25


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


def euler_to_quaternion(euler) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` (..., 4) of Z-Y-X Euler angles (..., 3) (phi, theta, psi)."""
    e = 0.5 * np.asarray(euler, dtype=np.float64)
    cr, sr = np.cos(e[..., 0]), np.sin(e[..., 0])
    cp, sp = np.cos(e[..., 1]), np.sin(e[..., 1])
    cy, sy = np.cos(e[..., 2]), np.sin(e[..., 2])
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def _rotmat_to_quaternion(R) -> np.ndarray:
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3) (Shepperd: largest pivot)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    piv = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], axis=-1)
    k = np.argmax(piv, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    for case in range(4):
        sel = k == case
        if not sel.any():
            continue
        r = R[sel]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2])
            qc = [0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s]
        elif case == 1:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])
            qc = [(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s]
        elif case == 2:
            s = 2.0 * np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2])
            qc = [(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1])
            qc = [(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s, (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s]
        q[sel] = np.stack(qc, axis=-1)
    return q


def reference_attitude(reference, g: float = 9.81) -> np.ndarray:
    """The attitude (unit quaternions (T, 4)) a reference (T, 12) implies by differential
    flatness: body z along ``a_ref + g e_z`` (the thrust the reference needs), heading
    ``psi_ref`` (body x in the plane spanned by ``(cos psi, sin psi, 0)`` and z)."""
    ref = np.asarray(reference, dtype=np.float64)
    zx, zy, zz = ref[..., 6], ref[..., 7], ref[..., 8] + g
    n = np.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    cpsi, spsi = np.cos(ref[..., 9]), np.sin(ref[..., 9])
    yx, yy, yz = -zz * spsi, zz * cpsi, zx * spsi - zy * cpsi  # z x (cos psi, sin psi, 0)
    n = np.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # y x z
    R = np.empty(ref.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 1, 0], R[..., 2, 0] = xx, xy, xz
    R[..., 0, 1], R[..., 1, 1], R[..., 2, 1] = yx, yy, yz
    R[..., 0, 2], R[..., 1, 2], R[..., 2, 2] = zx, zy, zz
    return _rotmat_to_quaternion(R)


def attitude_angle(q, q_target) -> np.ndarray:
    """Geodesic angle (rad, in [0, pi]) between unit quaternions ``q`` and ``q_target``
    (..., 4): the rotation angle of ``q_target^-1 q``, computed with ``atan2`` so that
    angles down to 1e-9 rad keep their precision."""
    q = np.asarray(q, dtype=np.float64)
    p = np.asarray(q_target, dtype=np.float64)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    w = pw * qw + px * qx + py * qy + pz * qz  # conj(p) * q
    vx = pw * qx - qw * px - (py * qz - pz * qy)
    vy = pw * qy - qw * py - (pz * qx - px * qz)
    vz = pw * qz - qw * pz - (px * qy - py * qx)
    return 2.0 * np.arctan2(np.sqrt(vx * vx + vy * vy + vz * vz), np.abs(w))


def episode_metrics(t, position, reference_position, attitude=None, omega=None, omega_limits=None,
                    omega_hover=None, terminated=False, skip=0.0, bound=1.0, reference=None, attitude_command=None,
                    g: float = 9.81, steady_after: float | None = None) -> dict:
    """Metrics of one episode from its time series (see the module docstring).

    ``attitude``: Z-Y-X Euler angles (T, 3); with ``reference`` (T, 12) it gives
    ``attitude_rmse_deg``, with ``attitude_command`` (T, 3, Euler) ``attitude_cmd_rmse_deg``
    (NaN when the command is all NaN: a learned policy commands no attitude).
    ``steady_after`` (s) adds ``chatter_steady``: the chatter over ``t >= steady_after``
    only, without the start transient."""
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
    if attitude is not None:
        q = euler_to_quaternion(np.asarray(attitude)[window])
        if reference is not None:
            q_ref = reference_attitude(np.asarray(reference)[window], g)
            out["attitude_rmse_deg"] = float(np.degrees(rmse(attitude_angle(q, q_ref))))
        if attitude_command is not None:
            q_cmd = euler_to_quaternion(np.asarray(attitude_command)[window])
            out["attitude_cmd_rmse_deg"] = float(np.degrees(rmse(attitude_angle(q, q_cmd))))
    if omega is not None:
        omega = np.asarray(omega, dtype=np.float64)
        finite = np.all(np.isfinite(omega), axis=-1)
        if steady_after is not None:
            late = omega[finite & (t >= steady_after)]
            out["chatter_steady"] = float(np.mean(np.abs(np.diff(late, axis=0)))) if len(late) > 1 else float("nan")
        omega = omega[finite]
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


def waypoints_reached(t, position, task="waypoints", tolerance=WAYPOINT_TOLERANCE) -> tuple:
    """``(reached, total, closest)``: for each waypoint of ``task`` (a task name or spec) the
    closest approach (m) during its hold window ``[t_arrive, t_leave]``; reached when below
    ``tolerance``. A waypoint whose window the episode did not reach (it ended early) is
    not reached (closest = inf)."""
    from .tasks import waypoint_schedule

    t = np.asarray(t, dtype=np.float64)
    position = np.asarray(position, dtype=np.float64)
    closest = []
    for wp, t_in, t_out in waypoint_schedule(task):
        sel = (t >= t_in - 1e-9) & (t <= t_out + 1e-9) & np.all(np.isfinite(position), axis=1)
        if sel.any():
            closest.append(float(np.min(np.linalg.norm(position[sel] - np.asarray(wp), axis=1))))
        else:
            closest.append(float("inf"))
    reached = sum(c < tolerance for c in closest)
    return reached, len(closest), closest


def wilson_ci(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` of a proportion ``k / n`` (95 % by default; NaNs for n = 0).

    For rates (success, crashes): unlike a bootstrap of 0/1 outcomes it does not collapse to
    a zero-width interval at 0/n or n/n (32/32 gives [0.89, 1], not [1, 1]).
    """
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = p + z * z / (2 * n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, (c - h) / d), min(1.0, (c + h) / d))


def rate_ci(outcomes, z: float = 1.96) -> tuple[float, float, float]:
    """``(rate, lo, hi)`` of boolean ``outcomes`` with the :func:`wilson_ci` interval (NaNs when empty)."""
    k, n = int(sum(bool(x) for x in outcomes)), len(outcomes)
    if n == 0:
        return (float("nan"),) * 3
    return (k / n, *wilson_ci(k, n, z))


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
