"""The error-state EKF's covariance work (:mod:`quad_gym.estimator`), blocked across envs.

Propagation ``P = F P F^T + Q`` with the block-sparse transition F of the 15-state error
``(dp, dv, dtheta, db_g, db_a)`` and the six scalar measurement updates (position, attitude),
each on ``_BLOCK`` envs at once with the env innermost, so that the same per-env arithmetic runs
in every SIMD lane (a batch equals its single envs bit for bit). The kernels of
:mod:`quad_gym.estimator` inline these helpers (numba IR inlining, with its fast-math flags: why, at its kernels).
"""

from __future__ import annotations

from numba import njit

__all__ = ["M_ACCEL", "M_GYRO", "M_GYRO_WALK", "M_ACCEL_WALK", "M_POS", "M_ATT", "M_P0_AT", "MODEL_SIZE"]

# Filter model vector (Estimator.model): densities, walks, measurement stds, initial stds.
M_ACCEL, M_GYRO, M_GYRO_WALK, M_ACCEL_WALK, M_POS, M_ATT = range(6)
M_P0_AT = 6  # 6-10: initial std of p, v, theta, b_g, b_a
MODEL_SIZE = 11


@njit(cache=True, inline="always")
def _rot(q, r):
    """Rotation matrix (body to world) of the quaternion ``q`` into ``r`` (3, 3)."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    r[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    r[0, 1] = 2.0 * (qx * qy - qw * qz)
    r[0, 2] = 2.0 * (qx * qz + qw * qy)
    r[1, 0] = 2.0 * (qx * qy + qw * qz)
    r[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    r[1, 2] = 2.0 * (qy * qz - qw * qx)
    r[2, 0] = 2.0 * (qx * qz - qw * qy)
    r[2, 1] = 2.0 * (qy * qz + qw * qx)
    r[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)


#: Envs per block of the covariance work (16: fastest of 16-128 here, AVX2; the physics uses 16 too).
#: Each array of it has the env innermost, (15, 15, _BLOCK) (the covariances are copied in and
#: out: every estimator array keeps the env as its leading axis, which the bench's fused
#: scenario batches concatenate and slice by env): the 15 x 15 arithmetic runs as SIMD across envs (the same per-env
#: arithmetic in every lane, so a batch still equals its single envs bit for bit; a short last
#: block is padded). The kernels get the lane count at run time (``EstimatorSettings.lanes``):
#: with a compile-time 16, LLVM unrolls the lane loops fully and then cannot vectorise them (it
#: cannot prove the block arrays apart), so they ran scalar; with a run-time count it
#: vectorises them behind run-time alias checks (the filter 1.7-2.4 -> 1.1-1.2 us per env and
#: step, measured with a blocked store since undone). The row loops around them run to ``size`` (ERROR_SIZE, read from the store's shape at
#: run time) for the same reason: unrolled, each copy of a vectorised loop compiled again (the
#: kernel's compile 35 s -> 57 s); as loops, 29 s, for 10 % of the filter's speed.
_BLOCK = 16


@njit(cache=True, inline="always")
def _linearise(x, u, r, b, rb, avb, wb):
    """Env ``b`` of the block: the error-state transition's data at the nominal state ``x``
    with the IMU period output ``u``: R, -R [f]x and the rate w (``r`` scratch 3x3)."""
    _rot(x[6:10], r)
    fx, fy, fz = u[3] - x[13], u[4] - x[14], u[5] - x[15]
    for i in range(3):
        for j in range(3):
            rb[i, j, b] = r[i, j]
        avb[i, 0, b] = -(r[i, 1] * fz - r[i, 2] * fy)
        avb[i, 1, b] = -(r[i, 2] * fx - r[i, 0] * fz)
        avb[i, 2, b] = -(r[i, 0] * fy - r[i, 1] * fx)
    wb[0, b], wb[1, b], wb[2, b] = u[0] - x[10], u[1] - x[11], u[2] - x[12]


@njit(cache=True, inline="always")
def _block_apply_f(src, out, hb, avb, rb, wb, upper, size):
    """``out = F src^T`` per env of the block, F = I + h A the error-state transition
    (block-sparse: about 40 multiply-adds per column instead of 225). ``F P F^T = F (F P^T)^T``
    for a symmetric P: two calls, the second with ``upper`` (only the row blocks that reach
    the upper triangle)."""
    for c in range(size):
        for i in range(3):
            for b in range(hb.shape[0]):
                out[i, c, b] = src[c, i, b] + hb[b] * src[c, 3 + i, b]
        if not upper or c >= 3:
            for i in range(3):
                for b in range(hb.shape[0]):
                    out[3 + i, c, b] = src[c, 3 + i, b] + hb[b] * (
                        avb[i, 0, b] * src[c, 6, b] + avb[i, 1, b] * src[c, 7, b] + avb[i, 2, b] * src[c, 8, b]
                        - rb[i, 0, b] * src[c, 12, b] - rb[i, 1, b] * src[c, 13, b] - rb[i, 2, b] * src[c, 14, b])
        if not upper or c >= 6:  # dtheta' = dtheta - h (w x dtheta) - h db_g
            for b in range(hb.shape[0]):
                s6, s7, s8 = src[c, 6, b], src[c, 7, b], src[c, 8, b]
                out[6, c, b] = s6 - hb[b] * (wb[1, b] * s8 - wb[2, b] * s7 + src[c, 9, b])
                out[7, c, b] = s7 - hb[b] * (wb[2, b] * s6 - wb[0, b] * s8 + src[c, 10, b])
                out[8, c, b] = s8 - hb[b] * (wb[0, b] * s7 - wb[1, b] * s6 + src[c, 11, b])
        for i in range(9, size):
            if not upper or c >= i:
                for b in range(hb.shape[0]):
                    out[i, c, b] = src[c, i, b]


@njit(cache=True, inline="always")
def _block_propagate(pb, mb, hb, avb, rb, wb, model, dt, size):
    """The covariances of the block over each env's ``h`` (``h = 0``: unchanged), plus the
    IMU's noise over h: the period mean's noise (variance s^2 / (2 dt)) held for h."""
    _block_apply_f(pb, mb, hb, avb, rb, wb, False, size)
    _block_apply_f(mb, pb, hb, avb, rb, wb, True, size)
    for i in range(size):  # the lower triangle from the upper (P stays exactly symmetric)
        for j in range(i):
            for b in range(hb.shape[0]):
                pb[i, j, b] = pb[j, i, b]
    ca = model[M_ACCEL] * model[M_ACCEL] / (2.0 * dt)
    cg = model[M_GYRO] * model[M_GYRO] / (2.0 * dt)
    wg, wa = model[M_GYRO_WALK] * model[M_GYRO_WALK], model[M_ACCEL_WALK] * model[M_ACCEL_WALK]
    for b in range(hb.shape[0]):
        h = hb[b]
        qa = ca * h * h
        qg = cg * h * h
        for i in range(3):
            pb[i, i, b] += 0.25 * qa * h * h
            pb[i, 3 + i, b] += 0.5 * qa * h
            pb[3 + i, i, b] += 0.5 * qa * h
            pb[3 + i, 3 + i, b] += qa
            pb[6 + i, 6 + i, b] += qg
            pb[9 + i, 9 + i, b] += wg * h
            pb[12 + i, 12 + i, b] += wa * h


@njit(cache=True, inline="always")
def _block_fuse(pb, dxb, yb, model, rowb, kb, sb, ib, size):
    """The six scalar measurements (position, attitude) of every env of the block, in
    sequence: error state ``dxb`` (15, B) from 0, covariance ``pb`` updated on its upper
    triangle (``P -= K P[idx]``) and mirrored at the end."""
    vp = model[M_POS] * model[M_POS]
    va = model[M_ATT] * model[M_ATT]
    for i in range(size):
        for b in range(sb.shape[0]):
            dxb[i, b] = 0.0
    for mi in range(6):
        idx = mi if mi < 3 else mi + 3
        var = vp if mi < 3 else va
        for b in range(sb.shape[0]):
            sb[b] = 1.0 / (pb[idx, idx, b] + var)
            ib[b] = yb[mi, b] - dxb[idx, b]
        for j in range(idx):  # row idx, read from the upper triangle (the one kept up to date)
            for b in range(sb.shape[0]):
                rowb[j, b] = pb[j, idx, b]
        for j in range(idx, size):
            for b in range(sb.shape[0]):
                rowb[j, b] = pb[idx, j, b]
        for i in range(size):
            for b in range(sb.shape[0]):
                kb[b] = rowb[i, b] * sb[b]
                dxb[i, b] += kb[b] * ib[b]
            for j in range(i, size):
                for b in range(sb.shape[0]):
                    pb[i, j, b] -= kb[b] * rowb[j, b]
    for i in range(size):
        for j in range(i):
            for b in range(sb.shape[0]):
                pb[i, j, b] = pb[j, i, b]
