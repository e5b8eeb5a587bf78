"""Compiled accumulation behind :class:`quad_gym.metrics.MetricStream`.

:func:`stream_row` books one time step of every env into running sums, with the same
per-step terms, in the same floating-point order, as :func:`quad_gym.metrics.episode_metrics`'
numpy expressions (squared position error, Euler -> quaternion, the flatness attitude of
the reference, the quaternion difference, clipped rotor commands, chatter pairs). The
order-dependent sums go into a block's partial sums first, which :func:`stream_fold` adds
to the totals at the end of each block of rows (as numpy's per-block ``sum(axis=0)`` did),
so a stream of rows gives the same bits as blocks of them. The attitude angles'
``arctan2`` stays numpy's (``MetricStream._fold``): numba's (libm) differs from it in the
last bit, and the published figures come from numpy's.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._jit import inlined

# Rows of the accumulator ``acc`` (ACC_ROWS, N): totals over the window (t >= skip, ``_W``)
# and over the whole episode (``_A``), counts, flags, and the current block's partial sums.
(POS_W, POS_A, POS_NW, POS_NA, ATT_W, ATT_A, ATT_NW, ATT_NA, CMD_W, CMD_A, CMD_NW, CMD_NA,
 MAX_W, MAX_A, NAN_W, NAN_A, OMEGA_N, EFFORT, SAT, CHAT, CHAT_N, STEADY, STEADY_N, STEADY_ROWS, RET,
 LAST_ROW, PREV_HAS, P_POS_W, P_POS_A, P_EFFORT, P_CHAT, P_STEADY, P_RET, ACC_ROWS) = range(34)
#: Block partial -> the total it is added to.
PARTIALS = ((P_POS_W, POS_W), (P_POS_A, POS_A), (P_EFFORT, EFFORT), (P_CHAT, CHAT), (P_STEADY, STEADY), (P_RET, RET))
# The per-env plant columns (N, PLANT_COLS): rotor limits, hover speed, gravity.
PL_LO, PL_HI, PL_HOVER, PL_G, PLANT_COLS = range(5)
# The options vector: control period, skip, steady_after (NaN: none), and which optional terms.
OPT_DT, OPT_SKIP, OPT_STEADY, OPT_ATT, OPT_CMD, OPT_EFFORT, OPT_SAT, OPT_SIZE = range(8)
# Row codes in ``sel`` (block, N): not alive, alive before the window, alive in the window.
SEL_DEAD, SEL_ALIVE, SEL_WINDOW = 0, 1, 2


def new_accumulator(n: int) -> np.ndarray:
    acc = np.zeros((ACC_ROWS, n))
    acc[MAX_W] = acc[MAX_A] = -np.inf
    acc[LAST_ROW] = -1.0
    return acc


@inlined
def _euler_quat(phi, theta, psi):
    """``metrics.euler_to_quaternion`` of one attitude (the same expressions)."""
    cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
    cp, sp = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cy, sy = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


@inlined
def _reference_quat(ref, g):
    """``metrics.reference_attitude`` of one reference row (flatness frame, then Shepperd)."""
    zx, zy, zz = ref[6], ref[7], ref[8] + g
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    cpsi, spsi = math.cos(ref[9]), math.sin(ref[9])
    yx, yy, yz = -zz * spsi, zz * cpsi, zx * spsi - zy * cpsi
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    r00, r01, r02 = xx, yx, zx
    r10, r11, r12 = xy, yy, zy
    r20, r21, r22 = xz, yz, zz
    tr = r00 + r11 + r22
    # np.argmax over (tr, r00, r11, r22): the first maximum, a NaN counting as the maximum.
    case, best = 0, tr
    if best == best:
        for i, v in enumerate((r00, r11, r22)):
            if v != v:
                case = i + 1
                break
            if v > best:
                case, best = i + 1, v
    if case == 0:
        s = 2.0 * math.sqrt(1.0 + r00 + r11 + r22)
        return 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    if case == 1:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        return (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    if case == 2:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        return (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
    return (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s


@inlined
def _clip(v, lo, hi):
    """``np.clip`` of one value (NaN stays NaN)."""
    v = lo if v < lo else v
    return hi if v > hi else v


@inlined
def _angle_args(q, p, buf, target, r, n):
    """The two ``arctan2`` arguments of ``metrics.attitude_angle(q, p)`` into ``buf``."""
    qw, qx, qy, qz = q
    pw, px, py, pz = p
    w = pw * qw + px * qx + py * qy + pz * qz
    vx = pw * qx - qw * px - (py * qz - pz * qy)
    vy = pw * qy - qw * py - (pz * qx - px * qz)
    vz = pw * qz - qw * pz - (px * qy - py * qx)
    buf[target, 0, r, n] = math.sqrt(vx * vx + vy * vy + vz * vz)
    buf[target, 1, r, n] = abs(w)


@njit(cache=True)
def stream_row(r, k, alive, position, reference, attitude, command, omega, reward, command_ok, plant, opt, acc,
               prev_w, buf, sel):
    """Book row ``k`` (``r``-th of the current block) of every env: ``alive`` (N,) bool,
    ``position`` (N, 3), ``reference`` (N, 12), ``attitude`` / ``command`` (N, 3) Euler,
    ``omega`` (N, 4) rotor commands (clipped here to ``plant``'s limits, what the env
    applies), ``reward`` (N,), ``command_ok`` (N,) False where no command was computed."""
    dt, skip, steady_after = opt[OPT_DT], opt[OPT_SKIP], opt[OPT_STEADY]
    t = k * dt
    steady = steady_after == steady_after
    late = steady and t >= steady_after
    late_prev = steady and (k - 1) * dt >= steady_after  # the previous row's time, as episode_metrics sees it
    for n in range(alive.shape[0]):
        if not alive[n]:
            sel[r, n] = SEL_DEAD
            acc[PREV_HAS, n] = 0.0
            continue
        in_win = t >= skip
        sel[r, n] = SEL_WINDOW if in_win else SEL_ALIVE
        acc[LAST_ROW, n] = k
        if k >= 1:
            acc[P_RET, n] += reward[n]
        e0 = position[n, 0] - reference[n, 0]
        e1 = position[n, 1] - reference[n, 1]
        e2 = position[n, 2] - reference[n, 2]
        sq = e0 * e0 + e1 * e1 + e2 * e2
        if math.isfinite(sq):
            norm = math.sqrt(sq)
            acc[P_POS_A, n] += sq
            acc[POS_NA, n] += 1.0
            acc[MAX_A, n] = max(acc[MAX_A, n], norm)
            if in_win:
                acc[P_POS_W, n] += sq
                acc[POS_NW, n] += 1.0
                acc[MAX_W, n] = max(acc[MAX_W, n], norm)
        else:
            acc[NAN_A, n] = 1.0
            if in_win:
                acc[NAN_W, n] = 1.0
        q = _euler_quat(attitude[n, 0], attitude[n, 1], attitude[n, 2])
        if opt[OPT_ATT]:
            _angle_args(q, _reference_quat(reference[n], plant[n, PL_G]), buf, 0, r, n)
        if opt[OPT_CMD]:
            if command_ok[n]:
                _angle_args(q, _euler_quat(command[n, 0], command[n, 1], command[n, 2]), buf, 1, r, n)
            else:
                buf[1, 0, r, n] = np.nan
                buf[1, 1, r, n] = np.nan
        # Rotor commands: rows with a (finite, clipped) command of a live env.
        lo, hi = plant[n, PL_LO], plant[n, PL_HI]
        has = bool(command_ok[n])
        w0 = _clip(omega[n, 0], lo, hi)
        w1 = _clip(omega[n, 1], lo, hi)
        w2 = _clip(omega[n, 2], lo, hi)
        w3 = _clip(omega[n, 3], lo, hi)
        if not (math.isfinite(w0) and math.isfinite(w1) and math.isfinite(w2) and math.isfinite(w3)):
            has = False
        if not has:
            acc[PREV_HAS, n] = 0.0
            continue
        acc[OMEGA_N, n] += 1.0
        if opt[OPT_EFFORT]:
            h = plant[n, PL_HOVER]
            a0, a1, a2, a3 = w0 / h, w1 / h, w2 / h, w3 / h
            acc[P_EFFORT, n] += a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3
        if opt[OPT_SAT]:
            tol = 1e-3 * (hi - lo)
            lo_t, hi_t = lo + tol, hi - tol
            if (w0 <= lo_t or w0 >= hi_t or w1 <= lo_t or w1 >= hi_t or w2 <= lo_t or w2 >= hi_t
                    or w3 <= lo_t or w3 >= hi_t):
                acc[SAT, n] += 1.0
        if acc[PREV_HAS, n]:  # a chatter pair with the previous row's command
            d = (abs(w0 - prev_w[n, 0]) + abs(w1 - prev_w[n, 1]) + abs(w2 - prev_w[n, 2])
                 + abs(w3 - prev_w[n, 3]))
            acc[P_CHAT, n] += d
            acc[CHAT_N, n] += 4.0
            if late and late_prev:
                acc[P_STEADY, n] += d
                acc[STEADY_N, n] += 4.0
        if late:
            acc[STEADY_ROWS, n] += 1.0
        prev_w[n, 0], prev_w[n, 1], prev_w[n, 2], prev_w[n, 3] = w0, w1, w2, w3
        acc[PREV_HAS, n] = 1.0


@njit(cache=True)
def stream_fold(b, sel, angles, has_att, has_cmd, acc):
    """End of a block of ``b`` rows: the partial sums into the totals, and the attitude
    angles ``angles`` (2, b, N) (reference, command; NaN: none) into their sums."""
    for n in range(acc.shape[1]):
        for target, on, sw, sa, nw, na in ((0, has_att, ATT_W, ATT_A, ATT_NW, ATT_NA),
                                           (1, has_cmd, CMD_W, CMD_A, CMD_NW, CMD_NA)):
            if not on:
                continue
            pw = 0.0
            pa = 0.0
            for r in range(b):
                code = sel[r, n]
                a = angles[target, r, n]
                if code == SEL_DEAD or not math.isfinite(a):
                    continue
                a2 = a * a
                pa += a2
                acc[na, n] += 1.0
                if code == SEL_WINDOW:
                    pw += a2
                    acc[nw, n] += 1.0
            acc[sw, n] += pw
            acc[sa, n] += pa
        acc[POS_W, n] += acc[P_POS_W, n]
        acc[POS_A, n] += acc[P_POS_A, n]
        acc[EFFORT, n] += acc[P_EFFORT, n]
        acc[CHAT, n] += acc[P_CHAT, n]
        acc[STEADY, n] += acc[P_STEADY, n]
        acc[RET, n] += acc[P_RET, n]
        acc[P_POS_W, n] = acc[P_POS_A, n] = acc[P_EFFORT, n] = 0.0
        acc[P_CHAT, n] = acc[P_STEADY, n] = acc[P_RET, n] = 0.0
