"""Per-episode tracking metrics and bootstrap confidence intervals (numpy; the streamed sums compiled).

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
computes the same quantities for a batch of episodes row by row as it flies (running sums,
no full time series kept; compiled in :mod:`quad_gym.metric_kernels` with numpy's
expressions for each step's terms): only the order of the sums differs (results equal to
~1e-15 relative; the tests hold it to 1e-12).
"""

from __future__ import annotations

import math

import numpy as np

from .envs import layout as L

__all__ = ["wrap_angle", "episode_metrics", "rmse", "attitude_angle", "euler_to_quaternion",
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
    """:func:`episode_metrics` of ``N`` episodes at once, fed one time step (:meth:`add_row`)
    or a block of steps (:meth:`add`) at a time.

    Each env's episode is the rows where ``alive`` is True (a prefix of the run: rows
    ``0 .. steps``). ``omega_limits`` = ``(lo (N,), hi (N,))``, ``omega_hover`` and ``g``
    are per env (the plant's); the rotor commands are clipped to those limits (what the env
    applies), NaN where no command was computed. Only running sums are kept, so memory does
    not grow with the episode length; the sums are compiled (:mod:`quad_gym.metric_kernels`,
    the per-step terms in numpy's order) and gathered per block of rows (``block`` rows of
    :meth:`add_row`, or one :meth:`add` call) before they join the totals. :meth:`result`
    gives env ``n``'s dict with the keys and meaning of :func:`episode_metrics` called with
    ``attitude``, ``reference``, ``attitude_command``, ``omega`` and ``steady_after``, plus
    ``steps`` and ``return`` (sum of the rewards of rows 1 .. steps).
    """

    #: What a record holds; ``keys`` may leave out the optional ones (their terms are then not computed).
    KEYS = ("position_rmse", "position_max", "terminated", "duration", "attitude_rmse_deg", "attitude_cmd_rmse_deg",
            "chatter_steady", "effort", "saturation", "chatter", "success", "steps", "return")

    def __init__(self, num_envs: int, dt: float, omega_limits, omega_hover, g, *, skip: float = 0.0,
                 bound: float = math.inf, steady_after: float | None = None, keys=None, block: int = 64):
        from . import metric_kernels as MK

        n = int(num_envs)
        optional = {"attitude_rmse_deg", "attitude_cmd_rmse_deg", "effort", "saturation"}
        if keys is not None and not set(keys) <= set(self.KEYS):
            raise ValueError(f"keys must be a subset of {sorted(self.KEYS)}, got {sorted(set(keys) - set(self.KEYS))}")
        if int(block) < 1:
            raise ValueError(f"block must be an integer >= 1, got {block!r}")
        self.skipped = set() if keys is None else optional - set(keys)
        self.dt, self.skip, self.bound, self.steady_after = float(dt), float(skip), float(bound), steady_after
        self._mk = MK
        self.plant = np.zeros((n, MK.PLANT_COLS))
        lo, hi = omega_limits
        for col, value in ((MK.PL_LO, lo), (MK.PL_HI, hi), (MK.PL_HOVER, omega_hover), (MK.PL_G, g)):
            self.plant[:, col] = np.asarray(value, dtype=np.float64).reshape(n)
        self.opt = np.zeros(MK.OPT_SIZE)
        self.opt[MK.OPT_DT], self.opt[MK.OPT_SKIP] = self.dt, self.skip
        self.opt[MK.OPT_STEADY] = math.nan if steady_after is None else float(steady_after)
        for col, key in ((MK.OPT_ATT, "attitude_rmse_deg"), (MK.OPT_CMD, "attitude_cmd_rmse_deg"),
                         (MK.OPT_EFFORT, "effort"), (MK.OPT_SAT, "saturation")):
            self.opt[col] = key not in self.skipped
        self.acc = MK.new_accumulator(n)
        self.prev_w = np.zeros((n, 4))
        self.block = int(block)
        self._grow(self.block)
        self._rows = 0  # rows of the current block not yet folded into the totals
        self._all_ok = np.ones(n, dtype=np.bool_)
        self.prev_row = -1

    def _grow(self, rows: int) -> None:
        n = self.plant.shape[0]
        self._buf = np.full((2, 2, rows, n), np.nan)  # (target, arctan2 argument, row, env)
        self._sel = np.zeros((rows, n), dtype=np.int8)

    def add_row(self, k: int, alive, position, reference, attitude, attitude_command, omega, reward,
                command_ok=None) -> None:
        """Row ``k`` of every env (rows must follow each other from 0): ``alive`` (N,) bool,
        ``position`` (N, 3), ``reference`` (N, 12), ``attitude`` and ``attitude_command``
        (N, 3) Euler, ``omega`` (N, 4) rotor commands, ``reward`` (N,) (the reward of the
        step that led to row ``k``); ``command_ok`` (N,) bool, False where no command was
        computed (its commands are then ignored; None: all computed)."""
        if k != self.prev_row + 1:
            raise ValueError(f"k: rows must follow each other, expected row {self.prev_row + 1}, got {k}")
        self._mk.stream_row(self._rows, k, alive, position, reference, attitude, attitude_command, omega, reward,
                            self._all_ok if command_ok is None else command_ok, self.plant, self.opt, self.acc,
                            self.prev_w, self._buf, self._sel)
        self._rows += 1
        self.prev_row = k
        if self._rows == self._sel.shape[0]:
            self._fold()

    def add(self, k0: int, alive, position, reference, attitude, attitude_command, omega, reward) -> None:
        """Rows ``k0 .. k0 + B - 1`` of every env as one block: ``alive`` (B, N) bool,
        ``position`` (B, N, 3), ``reference`` (B, N, 12), ``attitude`` and
        ``attitude_command`` (B, N, 3) Euler, ``omega`` (B, N, 4) rotor commands, ``reward`` (B, N)."""
        B = alive.shape[0]
        if k0 != self.prev_row + 1:
            raise ValueError(f"k0: blocks must follow each other, expected row {self.prev_row + 1}, got {k0}")
        self._fold()
        if B > self._sel.shape[0]:
            self._grow(B)
        as_f = lambda x: np.ascontiguousarray(x, dtype=np.float64)  # noqa: E731
        alive = np.ascontiguousarray(alive, dtype=np.bool_)
        position, reference, attitude, attitude_command, omega, reward = map(
            as_f, (position, reference, attitude, attitude_command, omega, reward))
        for r in range(B):
            self._mk.stream_row(r, k0 + r, alive[r], position[r], reference[r], attitude[r], attitude_command[r],
                                omega[r], reward[r], self._all_ok, self.plant, self.opt, self.acc, self.prev_w,
                                self._buf, self._sel)
        self._rows = B
        self.prev_row = k0 + B - 1
        self._fold()

    def _fold(self) -> None:
        """The current block's sums into the totals. The attitude angles' ``arctan2`` is
        numpy's (as in :func:`attitude_angle`), on the block's contiguous arguments."""
        b = self._rows
        if b == 0:
            return
        MK, opt = self._mk, self.opt
        angles = np.empty((2,) + self._sel[:b].shape)
        for target, col in ((0, MK.OPT_ATT), (1, MK.OPT_CMD)):
            if opt[col]:
                angles[target] = 2.0 * np.arctan2(self._buf[target, 0, :b], self._buf[target, 1, :b])
        MK.stream_fold(b, self._sel, angles, bool(opt[MK.OPT_ATT]), bool(opt[MK.OPT_CMD]), self.acc)
        self._rows = 0

    def result(self, n: int, terminated: bool) -> dict:
        """The metrics of env ``n`` (see the class docstring)."""
        self._fold()
        MK, acc = self._mk, self.acc
        last = int(acc[MK.LAST_ROW, n])
        t_last, t1 = last * self.dt, (1 * self.dt if last >= 1 else 0.0)
        use_win = self.skip <= t_last  # some row of the episode is in the window
        pos_sq, pos_n, att_sq, att_n, cmd_sq, cmd_n, pmax, nan = (
            (MK.POS_W, MK.POS_NW, MK.ATT_W, MK.ATT_NW, MK.CMD_W, MK.CMD_NW, MK.MAX_W, MK.NAN_W) if use_win else
            (MK.POS_A, MK.POS_NA, MK.ATT_A, MK.ATT_NA, MK.CMD_A, MK.CMD_NA, MK.MAX_A, MK.NAN_A))
        pmax = math.nan if acc[nan, n] else acc[pmax, n]

        def root_mean(sq, cnt):
            cnt = acc[cnt, n]
            return float(np.sqrt(acc[sq, n] / cnt)) if cnt else float("nan")

        out = {
            "position_rmse": root_mean(pos_sq, pos_n),
            "position_max": float(pmax) if acc[pos_n, n] or math.isnan(pmax) else float("nan"),
            "terminated": bool(terminated),
            "duration": float(t_last - 0.0 + t1),
            "attitude_rmse_deg": float(np.degrees(root_mean(att_sq, att_n))),
            "attitude_cmd_rmse_deg": float(np.degrees(root_mean(cmd_sq, cmd_n))),
        }
        if self.steady_after is not None:
            rows = acc[MK.STEADY_ROWS, n]
            out["chatter_steady"] = float(acc[MK.STEADY, n] / acc[MK.STEADY_N, n]) if rows > 1 else float("nan")
        cnt = acc[MK.OMEGA_N, n]
        out["effort"] = float(acc[MK.EFFORT, n] / (4 * cnt)) if cnt else float("nan")
        out["saturation"] = float(acc[MK.SAT, n] / cnt) if cnt else float("nan")
        out["chatter"] = float(acc[MK.CHAT, n] / acc[MK.CHAT_N, n]) if cnt > 1 else 0.0
        out["success"] = bool((not terminated) and out["position_max"] <= self.bound)
        for key in self.skipped:
            del out[key]
        out["steps"] = last
        out["return"] = float(acc[MK.RET, n])
        return out


def _position_sq(position, reference):
    """Squared position error per row: ``|p - p_ref|^2`` (``reference`` (..., >= 3))."""
    e = np.asarray(position, dtype=np.float64) - np.asarray(reference, dtype=np.float64)[..., L.REF_POS]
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
