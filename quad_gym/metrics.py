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

:func:`episode_metrics` computes them from one episode's time series; :class:`MetricStream`
computes the same quantities for a batch of episodes from blocks of time steps (running
sums, no full time series kept): the terms per step are the same functions
(:func:`_step_terms`), only the order of the sums differs (results equal to ~1e-15
relative; the tests hold it to 1e-12).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wrap_angle", "episode_metrics", "bootstrap_ci", "wilson_ci", "rate_ci", "rmse", "attitude_angle", "euler_to_quaternion",
           "reference_attitude", "waypoints_reached", "WAYPOINT_TOLERANCE", "MetricStream"]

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


def _saturated(omega, lo, hi):
    """True where any rotor command is within 0.1 % of a limit (rows of ``omega`` (..., 4))."""
    tol = 1e-3 * (hi - lo)
    return np.any((omega <= lo + tol) | (omega >= hi - tol), axis=-1)


class MetricStream:
    """:func:`episode_metrics` of ``N`` episodes at once, fed blocks of time steps.

    Each env's episode is the rows where ``alive`` is True (a prefix of the run: rows
    ``0 .. steps``). ``omega_limits`` = ``(lo (N,), hi (N,))``, ``omega_hover`` and ``g``
    are per env (the plant's); ``omega`` must be already clipped to them (what the env
    applies), NaN where no command was computed. Only running sums are kept, so memory does
    not grow with the episode length. :meth:`result` gives env ``n``'s dict with the keys
    and meaning of :func:`episode_metrics` called with ``attitude``, ``reference``,
    ``attitude_command``, ``omega`` and ``steady_after``, plus ``steps`` and ``return``
    (sum of the rewards of rows 1 .. steps).
    """

    _SUMS = ("pos_sq", "pos_n", "att_sq", "att_n", "cmd_sq", "cmd_n")
    #: What a record holds; ``keys`` may leave out the optional ones (their terms are then not computed).
    KEYS = ("position_rmse", "position_max", "terminated", "duration", "attitude_rmse_deg", "attitude_cmd_rmse_deg",
            "chatter_steady", "effort", "saturation", "chatter", "success", "steps", "return")

    def __init__(self, num_envs: int, dt: float, omega_limits, omega_hover, g, *, skip: float = 0.0,
                 bound: float = math.inf, steady_after: float | None = None, keys=None):
        n = int(num_envs)
        optional = {"attitude_rmse_deg", "attitude_cmd_rmse_deg", "effort", "saturation"}
        if keys is not None and not set(keys) <= set(self.KEYS):
            raise ValueError(f"keys must be a subset of {sorted(self.KEYS)}, got {sorted(set(keys) - set(self.KEYS))}")
        self.skipped = set() if keys is None else optional - set(keys)
        self.dt, self.skip, self.bound, self.steady_after = float(dt), float(skip), float(bound), steady_after
        self.lo, self.hi = (np.asarray(x, dtype=np.float64).reshape(n, 1) for x in omega_limits)
        self.hover = np.asarray(omega_hover, dtype=np.float64).reshape(n, 1)
        self.g = np.asarray(g, dtype=np.float64).reshape(n)
        # Sums over the window (t >= skip) and over the whole episode (the window of an
        # episode that ends before ``skip``, as in episode_metrics).
        self.win = {k: np.zeros(n) for k in self._SUMS}
        self.all = {k: np.zeros(n) for k in self._SUMS}
        self.pos_max_win, self.pos_max_all = np.full(n, -np.inf), np.full(n, -np.inf)
        self.pos_nan_win, self.pos_nan_all = np.zeros(n, bool), np.zeros(n, bool)
        self.omega_n, self.effort, self.sat = np.zeros(n), np.zeros(n), np.zeros(n)
        self.chat, self.chat_n, self.steady, self.steady_n = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self.steady_rows = np.zeros(n)
        self.ret = np.zeros(n)
        self.last_row = np.full(n, -1)
        self.prev_omega = np.full((n, 4), np.nan)  # the last row of the previous block
        self.prev_row = -2

    def add(self, k0: int, alive, position, reference, attitude, attitude_command, omega, reward) -> None:
        """Rows ``k0 .. k0 + B - 1`` of every env: ``alive`` (B, N) bool, ``position`` (B, N, 3),
        ``reference`` (B, N, 12), ``attitude`` and ``attitude_command`` (B, N, 3) Euler,
        ``omega`` (B, N, 4) clipped rotor commands, ``reward`` (B, N)."""
        B = alive.shape[0]
        if k0 != self.prev_row + 1 and self.prev_row != -2:
            raise ValueError(f"k0: blocks must follow each other, expected row {self.prev_row + 1}, got {k0}")
        t = (np.arange(k0, k0 + B) * self.dt)[:, None]
        rows = np.arange(k0, k0 + B)[:, None]
        in_win = alive & (t >= self.skip)
        self.last_row = np.where(alive.any(axis=0), np.max(np.where(alive, rows, -1), axis=0), self.last_row)
        self.ret += np.where(alive & (rows >= 1), reward, 0.0).sum(axis=0)
        # position
        sq = _position_sq(position, reference)
        fin = np.isfinite(sq)
        for sums, sel in ((self.win, in_win), (self.all, alive)):
            ok = sel & fin
            sums["pos_sq"] += np.where(ok, sq, 0.0).sum(axis=0)
            sums["pos_n"] += ok.sum(axis=0)
        norm = np.sqrt(sq)
        self.pos_max_win = np.maximum(self.pos_max_win, np.where(in_win & fin, norm, -np.inf).max(axis=0))
        self.pos_max_all = np.maximum(self.pos_max_all, np.where(alive & fin, norm, -np.inf).max(axis=0))
        self.pos_nan_win |= (in_win & ~fin).any(axis=0)
        self.pos_nan_all |= (alive & ~fin).any(axis=0)
        # attitude: against the reference's and against the commanded attitude
        q = euler_to_quaternion(attitude)
        g = np.broadcast_to(self.g, alive.shape)
        targets = []
        if "attitude_rmse_deg" not in self.skipped:
            targets.append(("att", reference_attitude(reference, g)))
        if "attitude_cmd_rmse_deg" not in self.skipped:
            targets.append(("cmd", euler_to_quaternion(attitude_command)))
        for key, target in targets:
            a = attitude_angle(q, target)
            fa = np.isfinite(a)
            a2 = a * a
            for sums, sel in ((self.win, in_win), (self.all, alive)):
                ok = sel & fa
                sums[key + "_sq"] += np.where(ok, a2, 0.0).sum(axis=0)
                sums[key + "_n"] += ok.sum(axis=0)
        # rotor commands: rows with a command (finite) of a live env
        has = alive & np.all(np.isfinite(omega), axis=-1)
        w = np.where(has[..., None], omega, 0.0)
        self.omega_n += has.sum(axis=0)
        if "effort" not in self.skipped:
            self.effort += np.where(has[..., None], (w / self.hover) ** 2, 0.0).sum(axis=(0, 2))
        if "saturation" not in self.skipped:
            self.sat += (has & _saturated(w, self.lo, self.hi)).sum(axis=0)
        prev = np.concatenate([self.prev_omega[None], omega[:-1]])
        prev_has = np.concatenate([np.all(np.isfinite(self.prev_omega), axis=-1)[None], has[:-1]])
        pair = has & prev_has
        d = np.where(pair[..., None], np.abs(np.where(has[..., None], omega, 0.0) - np.where(pair[..., None], prev, 0.0)),
                     0.0).sum(axis=-1)
        self.chat += d.sum(axis=0)
        self.chat_n += 4 * pair.sum(axis=0)
        if self.steady_after is not None:
            late = t >= self.steady_after
            late_prev = (t - self.dt) >= self.steady_after
            sp = pair & late & late_prev
            self.steady += np.where(sp, d, 0.0).sum(axis=0)
            self.steady_n += 4 * sp.sum(axis=0)
            self.steady_rows += (has & late).sum(axis=0)
        self.prev_omega = np.where(has[-1][:, None], omega[-1], np.nan)
        self.prev_row = k0 + B - 1

    def result(self, n: int, terminated: bool) -> dict:
        """The metrics of env ``n`` (see the class docstring)."""
        last = int(self.last_row[n])
        t_last, t1 = last * self.dt, (1 * self.dt if last >= 1 else 0.0)
        use_win = self.skip <= t_last  # some row of the episode is in the window
        sums = self.win if use_win else self.all
        pmax = (self.pos_max_win if use_win else self.pos_max_all)[n]
        if (self.pos_nan_win if use_win else self.pos_nan_all)[n]:
            pmax = math.nan

        def root_mean(key):
            cnt = sums[key + "_n"][n]
            return float(np.sqrt(sums[key + "_sq"][n] / cnt)) if cnt else float("nan")

        out = {
            "position_rmse": root_mean("pos"),
            "position_max": float(pmax) if sums["pos_n"][n] or math.isnan(pmax) else float("nan"),
            "terminated": bool(terminated),
            "duration": float(t_last - 0.0 + t1),
            "attitude_rmse_deg": float(np.degrees(root_mean("att"))),
            "attitude_cmd_rmse_deg": float(np.degrees(root_mean("cmd"))),
        }
        if self.steady_after is not None:
            rows = self.steady_rows[n]
            out["chatter_steady"] = float(self.steady[n] / self.steady_n[n]) if rows > 1 else float("nan")
        cnt = self.omega_n[n]
        out["effort"] = float(self.effort[n] / (4 * cnt)) if cnt else float("nan")
        out["saturation"] = float(self.sat[n] / cnt) if cnt else float("nan")
        out["chatter"] = float(self.chat[n] / self.chat_n[n]) if cnt > 1 else 0.0
        out["success"] = bool((not terminated) and out["position_max"] <= self.bound)
        for key in self.skipped:
            del out[key]
        out["steps"] = last
        out["return"] = float(self.ret[n])
        return out


def _position_sq(position, reference):
    """Squared position error per row: ``|p - p_ref|^2`` (``reference`` (..., >= 3))."""
    e = np.asarray(position, dtype=np.float64) - np.asarray(reference, dtype=np.float64)[..., 0:3]
    return np.sum(e**2, axis=-1)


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
            out["saturation"] = float(np.mean(_saturated(omega, lo, hi)))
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
