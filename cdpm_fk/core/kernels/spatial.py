r"""
The spatial (6-DOF) ``'fusion'`` estimator, compiled: one row, and batches.

For each measurement set (docs/spatial.md):

1. **Global start** (:func:`loop_closure_start`): the weighted linear least
   squares of the loop closure in ``(t, vec R)``, then the nearest rotation
   (orthogonal Procrustes, by the polar iteration; SVD where the relaxed
   matrix has a non-positive determinant) and the position refitted with it.
   Where that system is singular (too few angles, a flat platform): the guess
   and a fixed set of :data:`N_STARTS` starts, the least chi-square wins.
2. **Newton on SO(3)** (:func:`newton`): Gauss-Newton with Levenberg-Marquardt
   damping over ``(dt, dtheta)``, ``q <- q(dtheta) * q`` (fixed axes).
   Tracking (``guess_margin`` > 0 and a guess): the minimum reached from the
   guess is kept unless another fits better by more than ``guess_margin``.
3. **Covariance**: the inverse of the information ``J^T J`` at the estimate;
   where the multi-start found other distinct minima within ``ambiguity``
   of the estimate's chi-square, grown to cover them (:func:`cover_minima`).
4. **Integrity**: chi-square test; on failure each measurement group (a
   cable's length, a cable's two angles) is excluded in turn and the problem
   solved from scratch; the best passing exclusion is kept unless a rival
   explains the data too; else ``inconsistent`` with the covariance scaled by
   ``chi2 / dof``.

Rows are independent: :func:`fuse_batch` runs blocks of rows in parallel
(``prange``); :func:`fuse_serial` is the same code on one thread.
"""

import math

from numba import njit, prange
import numpy as np

from .lane import output_key
from .linalg import atan2_small, copy_into, wrap
from .swivel import add_swivel_hessian, exit_point, S_LAM, swivel_measurement, swivel_state

# geometry table columns (one row per cable); a swivel cable (G_SWIVEL 1) keeps its
# swivel frame in G_MOUNT and its stddevs (length, swivel, wrap) in G_SL, G_SAZ, G_SEL
G_ANCHOR, G_ATTACH, G_MOUNT, G_SL, G_SAZ, G_SEL, G_SWIVEL, G_RADIUS = 0, 3, 6, 15, 16, 17, 18, 19
G_COLUMNS = 20

# parameter vector
(P_MAX_ITER, P_TOL, P_FAULT_EXCLUSION, P_EXPLAIN_MARGIN, P_SAME_POSE, P_PIVOT,
 P_GUESS_MARGIN, P_AMBIGUITY) = range(8)
N_PARAMS = 8

# status codes (cdpm_fk.core.estimators.STATUSES in this order)
OK, EXCLUDED, INCONSISTENT, UNOBSERVABLE, UNCONVERGED = 0, 1, 2, 3, 4

# fit record: pose (7), chi2, converged, information factor ok, measurements used,
# information (36, row-major)
F_T, F_Q, F_CHI2, F_CONV, F_OK, F_M, F_H = 0, 3, 7, 8, 9, 10, 11
FIT_SIZE = 47

# output columns
O_POSE, O_COV, O_STATUS, O_CHI2, O_DOF, O_EXCLUDED, O_CONV, O_USED = 0, 7, 43, 44, 45, 46, 47, 48

BLOCK = 64
N_STARTS = 40                  # 8 yaws x (untilted, 30 deg about +-X, +-Y)
START_TILT = math.radians(30.0)
MIN_COS_ELEVATION = 0.05       # azimuth weight of the start: cos(beta) clamped here
COVER_SIGMA = 3.0              # another minimum is covered within 3 sigma
MAX_MINIMA = 6                 # distinct minima of a row's multi-start remembered
QUADRATIC_TOL = 1e-6           # Newton stops at steps this small (delta^T H delta / chi2)
# scratch of :func:`_scratch` beyond the model's and the loop closure's: a pose (7,), a
# pose difference (9,: 6, then 3 for a rotation), a position (3,), a 6-vector
WS_POSE, WS_D, WS_C, WS_U = 21, 22, 23, 24


def out_columns(n):
    """Return the output columns of an n-cable robot (``O_USED`` + 3n used flags)."""
    return O_USED + 3 * n


def constants(P, thr):
    """Pack the parameters and the chi-square threshold table (by dof) into one array."""
    return np.concatenate([P, thr])


# ------------------------------------------------------------------ rotations
@njit(cache=True, error_model='numpy', _nrt=False)
def quat_to_matrix(q, R):
    """Fill ``R`` (3, 3) with the rotation of the unit quaternion ``q`` (x, y, z, w)."""
    x, y, z, w = q[0], q[1], q[2], q[3]
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - z * w)
    R[0, 2] = 2.0 * (x * z + y * w)
    R[1, 0] = 2.0 * (x * y + z * w)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - x * w)
    R[2, 0] = 2.0 * (x * z - y * w)
    R[2, 1] = 2.0 * (y * z + x * w)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, error_model='numpy', _nrt=False)
def matrix_to_quat(R, q):
    """Fill ``q`` (x, y, z, w), ``w >= 0``, with the quaternion of the rotation ``R``."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr >= R[0, 0] and tr >= R[1, 1] and tr >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q[0] = (R[2, 1] - R[1, 2]) / s
        q[1] = (R[0, 2] - R[2, 0]) / s
        q[2] = (R[1, 0] - R[0, 1]) / s
        q[3] = 0.25 * s
    else:
        i = 0
        if R[1, 1] > R[i, i]:
            i = 1
        if R[2, 2] > R[i, i]:
            i = 2
        a, b = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[a, a] - R[b, b], 0.0))
        q[i] = 0.25 * s
        q[a] = (R[a, i] + R[i, a]) / s
        q[b] = (R[b, i] + R[i, b]) / s
        q[3] = (R[b, a] - R[a, b]) / s
    _normalise(q)


@njit(cache=True, error_model='numpy', _nrt=False)
def _normalise(q):
    s = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[3] < 0.0:
        s = -s
    for k in range(4):
        q[k] /= s


@njit(cache=True, error_model='numpy', _nrt=False)
def rotate_left(q, d0, d1, d2, out):
    """``out = q(dtheta) * q``: ``q`` rotated by the rotation vector ``dtheta`` (fixed axes)."""
    a = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    k = 0.5 if a < 1e-12 else math.sin(0.5 * a) / a
    bx, by, bz, bw = k * d0, k * d1, k * d2, math.cos(0.5 * a)
    x, y, z, w = q[0], q[1], q[2], q[3]
    out[0] = bw * x + bx * w + by * z - bz * y
    out[1] = bw * y - bx * z + by * w + bz * x
    out[2] = bw * z + bx * y - by * x + bz * w
    out[3] = bw * w - bx * x - by * y - bz * z
    _normalise(out)


@njit(cache=True, error_model='numpy', _nrt=False)
def rotation_difference(qa, qb, out):
    """``out = log(R_a R_b^T)`` [rad] (3,): the fixed-axis rotation from ``qb`` to ``qa``."""
    # d = qa * conj(qb)
    x, y, z, w = qa[0], qa[1], qa[2], qa[3]
    bx, by, bz, bw = -qb[0], -qb[1], -qb[2], qb[3]
    dx = w * bx + x * bw + y * bz - z * by
    dy = w * by - x * bz + y * bw + z * bx
    dz = w * bz + x * by - y * bx + z * bw
    dw = w * bw - x * bx - y * by - z * bz
    if dw < 0.0:
        dx, dy, dz, dw = -dx, -dy, -dz, -dw
    s = math.sqrt(dx * dx + dy * dy + dz * dz)
    k = 2.0 if s < 1e-12 else 2.0 * math.atan2(s, dw) / s
    out[0], out[1], out[2] = k * dx, k * dy, k * dz


# ------------------------------------------------------------- linear algebra
@njit(cache=True, error_model='numpy', _nrt=False)
def cholesky(A, Lf, k, pivot):
    """
    Cholesky factor ``Lf`` of the leading k x k block of symmetric ``A``; success.

    Fails unless every pivot keeps more than ``pivot`` of its diagonal entry.
    """
    for j in range(k):
        s = A[j, j]
        for m in range(j):
            s -= Lf[j, m] * Lf[j, m]
        if not s > pivot * A[j, j] or not A[j, j] > 0.0:
            return False
        d = math.sqrt(s)
        Lf[j, j] = d
        for i in range(j + 1, k):
            s = A[i, j]
            for m in range(j):
                s -= Lf[i, m] * Lf[j, m]
            Lf[i, j] = s / d
    return True


@njit(cache=True, error_model='numpy', _nrt=False)
def cholesky_solve(Lf, b, x, k):
    """Solve ``Lf Lf^T x = b`` (leading k entries)."""
    for i in range(k):
        s = b[i]
        for m in range(i):
            s -= Lf[i, m] * x[m]
        x[i] = s / Lf[i, i]
    for i in range(k - 1, -1, -1):
        s = x[i]
        for m in range(i + 1, k):
            s -= Lf[m, i] * x[m]
        x[i] = s / Lf[i, i]


@njit(cache=True, error_model='numpy', _nrt=False)
def cholesky6(A, Lf, pivot):
    """:func:`cholesky` of a 6 x 6 matrix (the bound a constant the compiler unrolls by)."""
    return cholesky(A, Lf, 6, pivot)


@njit(cache=True, error_model='numpy', _nrt=False)
def cholesky_solve6(Lf, b, x):
    """:func:`cholesky_solve` of a 6 x 6 factor (the bound a constant)."""
    cholesky_solve(Lf, b, x, 6)


@njit(cache=True, error_model='numpy', _nrt=False)
def cholesky_inverse(Lf, C, e, x, k):
    """``C = (Lf Lf^T)^-1`` (k x k), column by column; ``e``, ``x``: scratch (k,)."""
    for j in range(k):
        for i in range(k):
            e[i] = 0.0
        e[j] = 1.0
        cholesky_solve(Lf, e, x, k)
        for i in range(k):
            C[i, j] = x[i]
    for i in range(k):                       # exactly symmetric
        for j in range(i + 1, k):
            s = 0.5 * (C[i, j] + C[j, i])
            C[i, j] = s
            C[j, i] = s


@njit(cache=True, error_model='numpy', _nrt=False)
def _det3(M):
    return (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
            - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
            + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


@njit(cache=True, error_model='numpy', _nrt=True)
def _nearest_rotation_svd(M, R):
    """``R``: the nearest rotation to ``M`` (``det M < 0``) by the SVD (allocates)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.eye(3)
    D[2, 2] = 1.0 if _det3(U) * _det3(Vt) > 0.0 else -1.0
    R[:, :] = U @ D @ Vt


@njit(cache=True, error_model='numpy', _nrt=False)
def nearest_rotation(M, R, X):
    """
    ``R = argmin |R - M|_F`` over SO(3) (orthogonal Procrustes); success.

    The polar iteration ``X <- (X + X^-T) / 2`` (scaled, quadratic) where
    ``det M > 0``; the SVD with the smallest singular direction flipped
    otherwise.  ``X`` is scratch (3, 3).
    """
    det = _det3(M)
    if not math.isfinite(det) or det == 0.0:
        return False
    if det < 0.0:
        _nearest_rotation_svd(M, R)
        return True
    for i in range(3):
        for j in range(3):
            X[i, j] = M[i, j]
    for _ in range(30):
        d = _det3(X)
        if not d > 0.0:
            return False
        # X^-T = cof(X) / det
        c00 = X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1]
        c01 = X[1, 2] * X[2, 0] - X[1, 0] * X[2, 2]
        c02 = X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0]
        c10 = X[0, 2] * X[2, 1] - X[0, 1] * X[2, 2]
        c11 = X[0, 0] * X[2, 2] - X[0, 2] * X[2, 0]
        c12 = X[0, 1] * X[2, 0] - X[0, 0] * X[2, 1]
        c20 = X[0, 1] * X[1, 2] - X[0, 2] * X[1, 1]
        c21 = X[0, 2] * X[1, 0] - X[0, 0] * X[1, 2]
        c22 = X[0, 0] * X[1, 1] - X[0, 1] * X[1, 0]
        R[0, 0], R[0, 1], R[0, 2] = c00, c01, c02
        R[1, 0], R[1, 1], R[1, 2] = c10, c11, c12
        R[2, 0], R[2, 1], R[2, 2] = c20, c21, c22
        g = abs(d) ** (-1.0 / 3.0)           # determinant scaling: fewer iterations
        a, b = 0.5 * g, 0.5 / (g * d)
        change = 0.0
        for i in range(3):
            for j in range(3):
                v = a * X[i, j] + b * R[i, j]
                change = max(change, abs(v - X[i, j]))
                X[i, j] = v
        for i in range(3):
            for j in range(3):
                R[i, j] = X[i, j]
        if change < 1e-13:
            return True
    return True


# ------------------------------------------------------------ measurement model
@njit(cache=True, error_model='numpy', _nrt=False)
def evaluate(G, t, q, R, L, A, CS, ml, ma, H, g, row, S, K, T, curvature):
    """
    Whitened chi-square, information ``H = J^T J``, ``g = J^T e`` and the curvature term.

    ``S = sum_k (e_k / s_k) Hess h_k`` (6, 6): the Hessian of ``chi2 / 2`` over
    ``(dt, dtheta)`` (fixed axes, second order in ``exp([dtheta]x)``) is ``H - S``.
    The curvature is gathered per cable over the cable vector ``d`` (its
    measurements share ``d``) and mapped to the pose once per cable.

    Parameters
    ----------
    G : ndarray, shape (n, G_COLUMNS)
        Per cable: anchor [m], attachment [m], mount rotation (row-major),
        stddevs (length [m], azimuth, elevation [rad]), swivel flag, pulley
        radius [m] (a swivel cable: its frame, its swivel and wrap angles;
        :mod:`.swivel`).
    t : ndarray, shape (3,) [m]; q : ndarray, shape (4,); R : scratch (3, 3)
    L : ndarray, shape (n,) [m]; A : ndarray, shape (2n,) [rad]
    CS : ndarray, shape (4n,)
        ``cos A[k], sin A[k]`` at ``2 k, 2 k + 1`` where ``ma[k]``
        (:func:`angle_cosines`): a gimbal angle's residual is the angle of the
        predicted direction seen from the measured one (:func:`.linalg.atan2_small`).
    ml, ma : ndarray of bool, shape (n,), (2n,)
        Measurements in use.
    H, g, row, S, K, T : scratch (6, 6), (6,), (6,), (6, 6), (3, 3), (3, 3)
        ``H``, ``g`` and ``S`` filled (``row`` unused).
    curvature : bool
        False: ``S`` is left zero (the second derivatives are not computed);
        chi2, ``H`` and ``g`` are the same, bit for bit.

    Returns
    -------
    float
        chi2; NaN where a used cable has no direction (zero length, or along
        its gimbal's mount z axis while an angle is used; a swivel cable on
        its swivel axis or inside its pulley).

    """
    n = G.shape[0]
    quat_to_matrix(q, R)
    for a in range(6):
        g[a] = 0.0
        for b in range(6):
            H[a, b] = 0.0
            S[a, b] = 0.0
    chi2 = 0.0
    # g and the upper triangle of H accumulate in locals (registers; the arrays could
    # alias for the compiler, so each += on them was a load and a store): the same sums
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    h00 = h01 = h02 = h03 = h04 = h05 = h11 = h12 = h13 = h14 = h15 = 0.0
    h22 = h23 = h24 = h25 = h33 = h34 = h35 = h44 = h45 = h55 = 0.0
    for i in range(n):
        use_l, use_az, use_el = ml[i], ma[2 * i], ma[2 * i + 1]
        if not (use_l or use_az or use_el):
            continue
        px, py, pz = G[i, G_ATTACH], G[i, G_ATTACH + 1], G[i, G_ATTACH + 2]
        qx = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz          # R p_i
        qy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz
        qz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz
        dx = t[0] + qx - G[i, G_ANCHOR]
        dy = t[1] + qy - G[i, G_ANCHOR + 1]
        dz = t[2] + qz - G[i, G_ANCHOR + 2]
        rho = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not rho > 0.0:
            return math.nan
        cx = cy = cz = 0.0                       # sum of (e/s) * gradient over d
        if curvature:
            for a in range(3):
                for b in range(3):
                    K[a, b] = 0.0                # sum of (e/s) * Hessian over d (base)
                    T[a, b] = 0.0                # ... of the angles, mount frame
        swivel = G[i, G_SWIVEL] > 0.0
        if swivel:                               # length, swivel and wrap angle (.swivel)
            st = swivel_state(G[i, G_MOUNT:G_MOUNT + 9], G[i, G_RADIUS], dx, dy, dz)
            if not st[S_LAM] > 0.0:
                return math.nan
        elif use_az or use_el:
            M = G[i, G_MOUNT:G_MOUNT + 9]
            vx = M[0] * dx + M[3] * dy + M[6] * dz                   # M^T d
            vy = M[1] * dx + M[4] * dy + M[7] * dz
            vz = M[2] * dx + M[5] * dy + M[8] * dz
            h2 = vx * vx + vy * vy
            h = math.sqrt(h2)
            if not h > 0.0:
                return math.nan
        for k in range(3):
            if swivel:
                if not (use_l if k == 0 else ma[2 * i + k - 1]):
                    continue
                s = G[i, G_SL + k]
                h_k, wx, wy, wz = swivel_measurement(st, k)
                e = (L[i] - h_k if k == 0 else wrap(A[2 * i + k - 1] - h_k)) / s
                c = e / s
                if curvature:
                    add_swivel_hessian(K, st, k, c)
            elif k == 0:
                if not use_l:
                    continue
                s = G[i, G_SL]
                inv_rho = 1.0 / rho
                wx, wy, wz = dx * inv_rho, dy * inv_rho, dz * inv_rho
                e = (L[i] - rho) / s
                c = e / s
                if curvature:
                    u = (wx, wy, wz)
                    cr = c * inv_rho
                    for a in range(3):
                        for b in range(3):
                            K[a, b] += cr * ((1.0 if a == b else 0.0) - u[a] * u[b])
            else:
                if not ma[2 * i + k - 1]:
                    continue
                if k == 1:
                    s = G[i, G_SAZ]
                    inv_h2 = 1.0 / h2
                    gx, gy, gz = -vy * inv_h2, vx * inv_h2, 0.0
                    ca, sa = CS[4 * i], CS[4 * i + 1]         # wrap(A - atan2(vy, vx))
                    e = atan2_small(sa * vx - ca * vy, ca * vx + sa * vy) / s
                    c = e / s
                    if curvature:
                        ch4 = c * inv_h2 * inv_h2                    # Hess_v atan2(vy, vx)
                        T[0, 0] += ch4 * 2.0 * vx * vy
                        T[1, 1] -= ch4 * 2.0 * vx * vy
                        T[0, 1] += ch4 * (vy * vy - vx * vx)
                else:
                    s = G[i, G_SEL]
                    r2 = rho * rho
                    inv_r2 = 1.0 / r2
                    inv_hr2 = inv_r2 / h
                    gx, gy, gz = -vx * vz * inv_hr2, -vy * vz * inv_hr2, h * inv_r2
                    ce, se = CS[4 * i + 2], CS[4 * i + 3]     # wrap(A - atan2(vz, h))
                    e = atan2_small(se * h - ce * vz, ce * h + se * vz) / s
                    c = e / s
                    if curvature:
                        cc3 = c * inv_hr2 * inv_r2 / h2              # Hess_v atan2(vz, h)
                        f = r2 + 2.0 * h2
                        m = r2 - 2.0 * vz * vz
                        T[0, 0] -= cc3 * vz * (h2 * r2 - vx * vx * f)
                        T[1, 1] -= cc3 * vz * (h2 * r2 - vy * vy * f)
                        T[0, 1] += cc3 * vx * vy * vz * f
                        T[2, 2] -= c * 2.0 * h * vz * inv_r2 * inv_r2
                        T[0, 2] -= c * vx * m * inv_hr2 * inv_r2
                        T[1, 2] -= c * vy * m * inv_hr2 * inv_r2
                wx = M[0] * gx + M[1] * gy + M[2] * gz               # w = M g
                wy = M[3] * gx + M[4] * gy + M[5] * gz
                wz = M[6] * gx + M[7] * gy + M[8] * gz
            inv_s = 1.0 / s
            r0, r1, r2 = wx * inv_s, wy * inv_s, wz * inv_s          # the row of J
            r3 = (qy * wz - qz * wy) * inv_s                         # (R p) x w
            r4 = (qz * wx - qx * wz) * inv_s
            r5 = (qx * wy - qy * wx) * inv_s
            chi2 += e * e
            g0 += r0 * e
            g1 += r1 * e
            g2 += r2 * e
            g3 += r3 * e
            g4 += r4 * e
            g5 += r5 * e
            h00 += r0 * r0
            h01 += r0 * r1
            h02 += r0 * r2
            h03 += r0 * r3
            h04 += r0 * r4
            h05 += r0 * r5
            h11 += r1 * r1
            h12 += r1 * r2
            h13 += r1 * r3
            h14 += r1 * r4
            h15 += r1 * r5
            h22 += r2 * r2
            h23 += r2 * r3
            h24 += r2 * r4
            h25 += r2 * r5
            h33 += r3 * r3
            h34 += r3 * r4
            h35 += r3 * r5
            h44 += r4 * r4
            h45 += r4 * r5
            h55 += r5 * r5
            cx += c * wx
            cy += c * wy
            cz += c * wz
        if not curvature:
            continue
        if (use_az or use_el) and not swivel:
            T[1, 0], T[2, 0], T[2, 1] = T[0, 1], T[0, 2], T[1, 2]
            _add_mount_curvature(K, T, M)
        _add_curvature(S, K, cx, cy, cz, qx, qy, qz)
    g[0], g[1], g[2], g[3], g[4], g[5] = g0, g1, g2, g3, g4, g5
    H[0, 0], H[0, 1], H[0, 2], H[0, 3], H[0, 4], H[0, 5] = h00, h01, h02, h03, h04, h05
    H[1, 1], H[1, 2], H[1, 3], H[1, 4], H[1, 5] = h11, h12, h13, h14, h15
    H[2, 2], H[2, 3], H[2, 4], H[2, 5] = h22, h23, h24, h25
    H[3, 3], H[3, 4], H[3, 5] = h33, h34, h35
    H[4, 4], H[4, 5] = h44, h45
    H[5, 5] = h55
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
            S[a, b] = S[b, a]
    return chi2


@njit(cache=True, error_model='numpy', _nrt=False)
def _add_mount_curvature(K, T, M):
    """``K += M T M^T`` (``M`` row-major (9,), ``T`` symmetric (3, 3))."""
    for a in range(3):
        t0 = T[0, 0] * M[3 * a] + T[0, 1] * M[3 * a + 1] + T[0, 2] * M[3 * a + 2]   # (T M^T)_:a
        t1 = T[1, 0] * M[3 * a] + T[1, 1] * M[3 * a + 1] + T[1, 2] * M[3 * a + 2]
        t2 = T[2, 0] * M[3 * a] + T[2, 1] * M[3 * a + 1] + T[2, 2] * M[3 * a + 2]
        for b in range(3):
            K[b, a] += M[3 * b] * t0 + M[3 * b + 1] * t1 + M[3 * b + 2] * t2


@njit(cache=True, error_model='numpy', _nrt=False)
def _add_curvature(S, K, wx, wy, wz, qx, qy, qz):
    """
    Add the Hessian over ``(dt, dtheta)`` of a cable's weighted measurements to ``S``.

    ``K``: their weighted Hessian over the cable vector d, ``w``: their weighted
    gradient over d, ``q = R p``; ``d = t + exp([dtheta]x) q - b``, so with
    ``D = [I, -[q]x]`` the Hessian is ``D^T K D`` plus ``(w q^T + q w^T) / 2 -
    (w . q) I`` in the rotation block (the second-order term of the
    exponential).  Upper triangle only.
    """
    # B = K [q]x: row a is K_a x q
    b00 = K[0, 1] * qz - K[0, 2] * qy
    b01 = K[0, 2] * qx - K[0, 0] * qz
    b02 = K[0, 0] * qy - K[0, 1] * qx
    b10 = K[1, 1] * qz - K[1, 2] * qy
    b11 = K[1, 2] * qx - K[1, 0] * qz
    b12 = K[1, 0] * qy - K[1, 1] * qx
    b20 = K[2, 1] * qz - K[2, 2] * qy
    b21 = K[2, 2] * qx - K[2, 0] * qz
    b22 = K[2, 0] * qy - K[2, 1] * qx
    for a in range(3):
        for b in range(a, 3):
            S[a, b] += K[a, b]
    # translation-rotation block: -K [q]x = -B
    S[0, 3] -= b00
    S[0, 4] -= b01
    S[0, 5] -= b02
    S[1, 3] -= b10
    S[1, 4] -= b11
    S[1, 5] -= b12
    S[2, 3] -= b20
    S[2, 4] -= b21
    S[2, 5] -= b22
    # rotation block: -[q]x B, column j is -q x B_:j
    for j, (c0, c1, c2) in enumerate(((b00, b10, b20), (b01, b11, b21), (b02, b12, b22))):
        r0 = -(qy * c2 - qz * c1)
        r1 = -(qz * c0 - qx * c2)
        r2 = -(qx * c1 - qy * c0)
        if j >= 0:
            S[3, 3 + j] += r0
        if j >= 1:
            S[4, 3 + j] += r1
        if j >= 2:
            S[5, 3 + j] += r2
    wq = wx * qx + wy * qy + wz * qz
    S[3, 3] += wx * qx - wq
    S[4, 4] += wy * qy - wq
    S[5, 5] += wz * qz - wq
    S[3, 4] += 0.5 * (wx * qy + qx * wy)
    S[3, 5] += 0.5 * (wx * qz + qx * wz)
    S[4, 5] += 0.5 * (wy * qz + qy * wz)


@njit(cache=True, error_model='numpy', _nrt=False)
def angle_cosines(A, ma, CS):
    """``CS[2 k], CS[2 k + 1] = cos A[k], sin A[k]`` where ``ma[k]``, 0 elsewhere (per solve)."""
    for k in range(A.shape[0]):
        c = s = 0.0
        if ma[k]:
            c, s = math.cos(A[k]), math.sin(A[k])
        CS[2 * k], CS[2 * k + 1] = c, s


# ------------------------------------------------------------------- Newton
@njit(cache=True, error_model='numpy', _nrt=False)
def newton(G, L, A, ml, ma, pose, fit, ws, P):
    """
    Newton on SO(3) from ``pose`` (7,), Gauss-Newton/Levenberg-Marquardt as the fallback.

    The full Hessian ``J^T J - S`` where it is positive definite and its step
    lowers the cost, else ``J^T J + mu diag(J^T J)`` with ``mu`` raised tenfold
    per refused step.  ``fit``: pose, chi2, converged flag, factor ok,
    measurements used and the information ``J^T J`` at the returned pose (``F_*``).
    """
    R, H, g, Ht, gt, Lf, delta, trial, row = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], \
        ws[6], ws[7], ws[15]
    S, St, K, T = ws[17], ws[18], ws[19], ws[20]
    for k in range(7):
        trial[k] = pose[k]
    CS = ws[25]
    angle_cosines(A, ma, CS)
    chi2 = evaluate(G, trial[0:3], trial[3:7], R, L, A, CS, ml, ma, H, g, row, S, K, T, True)
    fit[F_CONV] = 0.0
    fit[F_OK] = 0.0
    if not math.isfinite(chi2):
        fit[F_CHI2] = math.nan
        return
    for k in range(7):
        fit[k] = pose[k]
    tol = P[P_TOL]
    pivot = P[P_PIVOT]
    mu = 0.0
    conv = False
    last = math.inf                       # the previous accepted step's delta^T H delta
    for _ in range(int(P[P_MAX_ITER])):
        full = False
        if mu == 0.0:
            for a in range(6):
                for b in range(6):
                    Ht[a, b] = H[a, b] - S[a, b]
            full = cholesky6(Ht, Lf, pivot)
        if not full:
            for a in range(6):
                for b in range(6):
                    Ht[a, b] = H[a, b]
                Ht[a, a] = H[a, a] * (1.0 + mu)
            if not cholesky6(Ht, Lf, pivot):
                mu = 1e-3 if mu == 0.0 else 10.0 * mu
                if mu > 1e10:
                    break
                continue
        cholesky_solve6(Lf, g, delta)
        dHd = 0.0
        for a in range(6):
            for b in range(6):
                dHd += delta[a] * H[a, b] * delta[b]
        small = dHd <= tol * (1.0 + chi2)
        # a full Newton step in the quadratic regime (at most 1e-2 of the last one)
        # leaves ~ K |delta|^2: 1e-3 sqrt(chi2) sigma steps suffice there
        quadratic = full and dHd <= QUADRATIC_TOL * (1.0 + chi2) and dHd <= 1e-4 * last
        for k in range(3):
            trial[k] = fit[F_T + k] + delta[k]
        rotate_left(fit[F_Q:F_Q + 4], delta[3], delta[4], delta[5], trial[3:7])
        # a step that ends the iteration once taken (small or quadratic) and, refused,
        # either ends it too or is followed by damped steps (which use no curvature):
        # the curvature at its pose is never used
        chi2_t = evaluate(G, trial[0:3], trial[3:7], R, L, A, CS, ml, ma, Ht, gt, row, St, K,
                          T, not (small or quadratic))
        if chi2_t <= chi2:
            chi2 = chi2_t
            for k in range(7):
                fit[k] = trial[k]
            for a in range(6):
                g[a] = gt[a]
                for b in range(6):
                    H[a, b] = Ht[a, b]
                    S[a, b] = St[a, b]
            mu = 0.0 if mu <= 1e-3 else 0.1 * mu
            last = dHd
            if small or quadratic:
                conv = True
                break
        else:
            if small and (full or mu == 0.0):     # rounding at the minimum
                conv = True
                break
            mu = 1e-3 if mu == 0.0 else 10.0 * mu
            if mu > 1e10:
                break
    fit[F_CHI2] = chi2
    fit[F_CONV] = 1.0 if conv else 0.0
    fit[F_OK] = 1.0 if cholesky6(H, Lf, pivot) else 0.0
    for a in range(6):
        for b in range(6):
            fit[F_H + 6 * a + b] = H[a, b]


@njit(cache=True, error_model='numpy', _nrt=True)
def model_matrices(G, pose, L, A, ml, ma):
    """``(chi2, J^T J, J^T e, S)`` at ``pose`` (7,): :func:`evaluate` for tests and tools."""
    H, S = np.empty((6, 6)), np.empty((6, 6))
    g = np.empty(6)
    CS = np.empty(2 * A.shape[0])
    angle_cosines(A, ma, CS)
    chi2 = evaluate(G, pose[0:3].copy(), pose[3:7].copy(), np.empty((3, 3)), L, A, CS, ml,
                    ma, H, g, np.empty(6), S, np.empty((3, 3)), np.empty((3, 3)), True)
    return chi2, H, g, S


# --------------------------------------------------------------- global start
@njit(cache=True, error_model='numpy', _nrt=False)
def _add_row(N12, r12, a, c0, c1, c2, p, b, rhs, w):
    """Add ``w (a^T z - rhs')^2`` of ``c^T (t + R p - b) = rhs`` to the normal system."""
    a[0], a[1], a[2] = c0, c1, c2
    for i in range(3):
        for j in range(3):
            a[3 + 3 * i + j] = a[i] * p[j]
    rhs_ = rhs + c0 * b[0] + c1 * b[1] + c2 * b[2]
    for i in range(12):
        r12[i] += w * a[i] * rhs_
        for j in range(i, 12):
            N12[i, j] += w * a[i] * a[j]


@njit(cache=True, error_model='numpy', _nrt=False)
def _loop_closure_pass(G, L, A, ml, ma, rho, pose, ws, pivot):
    """One weighted linear loop closure with ``rho`` in the angle weights; success."""
    N12, r12, L12, z12, a12, M3, X3, Rr = ws[8], ws[9], ws[10], ws[11], ws[12], ws[13], \
        ws[14], ws[16]
    n = G.shape[0]
    for i in range(12):
        r12[i] = 0.0
        for j in range(12):
            N12[i, j] = 0.0
    for i in range(n):
        if not (ma[2 * i] and ma[2 * i + 1]):
            continue
        M = G[i, G_MOUNT:G_MOUNT + 9]
        p = G[i, G_ATTACH:G_ATTACH + 3]
        b = G[i, G_ANCHOR:G_ANCHOR + 3]
        ca, sa = math.cos(A[2 * i]), math.sin(A[2 * i])
        cb, sb = math.cos(A[2 * i + 1]), math.sin(A[2 * i + 1])
        swivel = G[i, G_SWIVEL] > 0.0
        if swivel:          # the rows hold at the exit point the angles fix (sect. 9)
            r = G[i, G_RADIUS]
            ox, oy, oz, _, _, _, arc = exit_point(M, r, A[2 * i], A[2 * i + 1])
            lam = max(rho[i] - arc if ml[i] else rho[i], 0.01)          # free length
            xs = max(lam * sb + r * (1.0 - cb), MIN_COS_ELEVATION * lam)  # from the axis
        for k in range(3):
            if swivel:
                if k == 0:
                    if not ml[i]:
                        continue
                    vx, vy, vz = sb * ca, sb * sa, cb                       # u
                    w = 1.0 / G[i, G_SL] ** 2
                    rhs = L[i] - arc
                elif k == 1:
                    vx, vy, vz = -sa, ca, 0.0                               # e_gamma
                    w = 1.0 / (xs * G[i, G_SAZ]) ** 2
                    rhs = 0.0
                else:
                    vx, vy, vz = cb * ca, cb * sa, -sb                      # e_beta
                    w = 1.0 / (lam * G[i, G_SEL]) ** 2
                    rhs = 0.0
            elif k == 0:
                if not ml[i]:
                    continue
                vx, vy, vz = cb * ca, cb * sa, sb
                w = 1.0 / G[i, G_SL] ** 2
                rhs = L[i]
            elif k == 1:
                vx, vy, vz = -sa, ca, 0.0
                w = 1.0 / (rho[i] * max(abs(cb), MIN_COS_ELEVATION) * G[i, G_SAZ]) ** 2
                rhs = 0.0
            else:
                vx, vy, vz = -sb * ca, -sb * sa, cb
                w = 1.0 / (rho[i] * G[i, G_SEL]) ** 2
                rhs = 0.0
            c0 = M[0] * vx + M[1] * vy + M[2] * vz
            c1 = M[3] * vx + M[4] * vy + M[5] * vz
            c2 = M[6] * vx + M[7] * vy + M[8] * vz
            if swivel:
                rhs += c0 * ox + c1 * oy + c2 * oz                          # c . (T - b)
            _add_row(N12, r12, a12, c0, c1, c2, p, b, rhs, w)
    for i in range(12):
        for j in range(i):
            N12[i, j] = N12[j, i]
    if not cholesky(N12, L12, 12, pivot):
        return False
    cholesky_solve(L12, r12, z12, 12)
    for i in range(3):
        for j in range(3):
            M3[i, j] = z12[3 + 3 * i + j]
    if not nearest_rotation(M3, Rr, X3):
        return False
    # position with R fixed: N_tt t = r_t - N_tR vec(R)
    for i in range(3):
        s = r12[i]
        for j in range(9):
            s -= N12[i, 3 + j] * Rr[j // 3, j % 3]
        z12[i] = s
    if not cholesky(N12, L12, 3, pivot):
        return False
    cholesky_solve(L12, z12, a12, 3)
    for k in range(3):
        pose[k] = a12[k]
    matrix_to_quat(Rr, pose[3:7])
    return True


@njit(cache=True, error_model='numpy', _nrt=False)
def loop_closure_start(G, W, L, A, ml, ma, guess, has_guess, pose, ws, pivot):
    """
    Global start (docs/spatial.md, sect. 4) into ``pose`` (7,); success.

    An angle-only cable's ``rho`` in its weights comes from the guess, else
    from the distance of its anchor to the workspace (or anchors') centre,
    then from a first pass's pose.  Where every cable with both angles has a
    length (the usual row) the pass reads ``rho`` only at cables with a
    length: the lengths serve as ``rho`` and nothing is allocated.
    """
    n = G.shape[0]
    for i in range(n):
        if not ml[i] and ma[2 * i] and ma[2 * i + 1]:
            return _loop_closure_start_distances(G, W, L, A, ml, ma, guess, has_guess, pose,
                                                 ws, pivot)
    return _loop_closure_pass(G, L, A, ml, ma, L, pose, ws, pivot)


@njit(cache=True, error_model='numpy', _nrt=True)
def _loop_closure_start_distances(G, W, L, A, ml, ma, guess, has_guess, pose, ws, pivot):
    """:func:`loop_closure_start` where a cable has both angles and no length (allocates)."""
    n = G.shape[0]
    rho = np.empty(n)
    need = False
    for i in range(n):
        if ml[i]:
            rho[i] = L[i]
        else:
            need = need or (ma[2 * i] and ma[2 * i + 1])
    if need:
        R = np.empty((3, 3))
        c = np.zeros(3)
        if has_guess:
            for k in range(3):
                c[k] = guess[k]
            g = guess[3:7].copy()
            _normalise(g)
            quat_to_matrix(g, R)
        else:
            _centre(G, W, c)
            R[:, :] = np.eye(3)
        _distances(G, c, R, ml, L, rho)
    if not _loop_closure_pass(G, L, A, ml, ma, rho, pose, ws, pivot):
        return False
    if need and not has_guess:
        R = np.empty((3, 3))
        quat_to_matrix(pose[3:7], R)
        _distances(G, pose[0:3], R, ml, L, rho)
        return _loop_closure_pass(G, L, A, ml, ma, rho, pose, ws, pivot)
    return True


@njit(cache=True, error_model='numpy', _nrt=False)
def _centre(G, W, c):
    """Centre of the workspace, else of the anchors [m]."""
    n = G.shape[0]
    if math.isfinite(W[0]):
        for k in range(3):
            c[k] = 0.5 * (W[2 * k] + W[2 * k + 1])
    else:
        for k in range(3):
            c[k] = 0.0
            for i in range(n):
                c[k] += G[i, G_ANCHOR + k] / n


@njit(cache=True, error_model='numpy', _nrt=False)
def _distances(G, t, R, ml, L, rho):
    """``rho_i`` of the cables without a length at the pose ``(t, R)`` (floored at 1 cm)."""
    for i in range(G.shape[0]):
        if ml[i]:
            continue
        s = 0.0
        for k in range(3):
            v = t[k] - G[i, G_ANCHOR + k]
            for j in range(3):
                v += R[k, j] * G[i, G_ATTACH + j]
            s += v * v
        rho[i] = max(math.sqrt(s), 0.01)


# -------------------------------------------------------------------- solving
@njit(cache=True, error_model='numpy', _nrt=False)
def _keep_better(fit, cand):
    """Copy ``cand`` into ``fit`` where it is the better fit (converged first, then chi2)."""
    if not math.isfinite(cand[F_CHI2]):
        return
    if not math.isfinite(fit[F_CHI2]):
        copy_into(fit, cand)
        return
    if cand[F_CONV] > fit[F_CONV] or (cand[F_CONV] == fit[F_CONV]
                                      and cand[F_CHI2] < fit[F_CHI2]):
        copy_into(fit, cand)


@njit(cache=True, error_model='numpy', _nrt=False)
def start_pose(k, c, pose):
    """Write the k-th of the :data:`N_STARTS` fixed starts (position ``c``) into ``pose``."""
    yaw = (k // 5) * (math.pi / 4.0)
    axis = k % 5                          # 0: none, 1: +X, 2: -X, 3: +Y, 4: -Y
    d0 = d1 = 0.0
    if axis > 0:
        tilt = START_TILT if axis % 2 == 1 else -START_TILT
        if axis <= 2:
            d0 = tilt
        else:
            d1 = tilt
    for j in range(3):
        pose[j] = c[j]
    q = pose[3:7]                         # the yaw, then tilted (rotate_left reads q first)
    q[0], q[1], q[2], q[3] = 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)
    rotate_left(q, d0, d1, 0.0, q)


@njit(cache=True, error_model='numpy', _nrt=False)
def solve(G, W, L, A, ml, ma, guess, has_guess, fit, cand, ws, P, thr, rescue, mins,
          gfit):
    """
    Maximum-likelihood fit of the measurements in use (steps 1-2) into ``fit``.

    The loop-closure start; where it does not exist, and (``rescue``, the
    row's own fit) where its fit does not converge, fails the chi-square test
    (a wrong basin is no fault) or no length is used (the start's weights
    then guess the distances), also the guess and the fixed starts, at the
    fit's position where there is one (the least chi-square wins).  An
    exclusion trial (not ``rescue``) is
    started from the loop closure and, where there is none, from ``guess``
    (the row's fit) only: that bounds the work of a row.

    ``rescue`` only: ``mins`` (MAX_MINIMA, FIT_SIZE) receives the distinct
    converged minima found (``F_CONV`` 0: empty); with ``P_GUESS_MARGIN`` > 0
    the guess's fit (``gfit``, scratch) is reported unless another fits better
    by more than the margin.
    """
    n = G.shape[0]
    m = 0
    n_lengths = 0
    for i in range(n):
        m += ml[i] + ma[2 * i] + ma[2 * i + 1]
        n_lengths += ml[i]
    pose, d6, c = ws[WS_POSE], ws[WS_D], ws[WS_C]
    fit[:] = math.nan
    fit[F_CONV] = 0.0
    fit[F_M] = m
    if rescue:
        for j in range(mins.shape[0]):
            mins[j, F_CONV] = 0.0
        gfit[F_CONV] = 0.0
    if loop_closure_start(G, W, L, A, ml, ma, guess, has_guess, pose, ws, P[P_PIVOT]):
        newton(G, L, A, ml, ma, pose, fit, ws, P)
        if rescue:
            _add_minimum(mins, fit, d6, P)
        passes = m <= 6 or (fit[F_CHI2] <= thr[m - 6] and n_lengths > 0)
        if not rescue or (fit[F_CONV] > 0.0 and passes):
            fit[F_M] = m                  # an exclusion trial: the loop-closure fit only
            return
    if has_guess:
        for k in range(7):
            pose[k] = guess[k]
        _normalise(pose[3:7])
        newton(G, L, A, ml, ma, pose, cand, ws, P)
        _keep_better(fit, cand)
        if rescue:
            copy_into(gfit, cand)
            _add_minimum(mins, cand, d6, P)
    if not rescue:
        fit[F_M] = m
        return
    _centre(G, W, c)
    if fit[F_CONV] > 0.0:
        for k in range(3):
            c[k] = fit[F_T + k]
    for k in range(N_STARTS):
        start_pose(k, c, pose)
        newton(G, L, A, ml, ma, pose, cand, ws, P)
        _keep_better(fit, cand)
        _add_minimum(mins, cand, d6, P)
    if (has_guess and P[P_GUESS_MARGIN] > 0.0 and _usable(gfit) and fit[F_CONV] > 0.0
            and not gfit[F_CHI2] > fit[F_CHI2] + P[P_GUESS_MARGIN]):
        copy_into(fit, gfit)    # tracking: the guess's minimum unless another is better by it
    fit[F_M] = m


@njit(cache=True, error_model='numpy', _nrt=False)
def _usable(f):
    """Whether the fit record ``f`` is a converged, observable minimum."""
    return f[F_CONV] > 0.0 and f[F_OK] > 0.0 and math.isfinite(f[F_CHI2])


@njit(cache=True, error_model='numpy', _nrt=False)
def _add_minimum(mins, cand, d6, P):
    """
    Remember ``cand`` among the distinct minima ``mins`` (MAX_MINIMA, FIT_SIZE).

    Two fits are one minimum where their pose difference is within
    ``P_SAME_POSE`` (``d^T H d``, H of the stored one): the better is kept.
    A full table drops its worst minimum for a better one.
    """
    if not _usable(cand):
        return
    worst = -1
    for j in range(mins.shape[0]):
        if not _usable(mins[j]):
            if worst < 0 or _usable(mins[worst]):
                worst = j
            continue
        if not _pose_distance2(mins[j], cand, d6) > P[P_SAME_POSE]:
            if cand[F_CHI2] < mins[j, F_CHI2]:
                copy_into(mins[j], cand)
            return
        if worst < 0 or (_usable(mins[worst]) and mins[j, F_CHI2] > mins[worst, F_CHI2]):
            worst = j
    if not _usable(mins[worst]) or cand[F_CHI2] < mins[worst, F_CHI2]:
        copy_into(mins[worst], cand)


@njit(cache=True, error_model='numpy', _nrt=False)
def cover_minima(fit, mins, cov, Hc, d6, u, P):
    r"""
    Grow ``cov`` (6, 6) to cover the other minima that explain the data almost as well.

    Each minimum of ``mins`` distinct from ``fit`` (``d^T H d`` >
    ``P_SAME_POSE``, ``d = (t_m - t, log(R_m R^T))``) within ``P_AMBIGUITY``
    of its chi-square: the data cannot tell them apart.  In turn,
    ``C <- C + kappa d d^T`` with the least ``kappa`` that puts the minimum
    within ``COVER_SIGMA`` standard deviations: for ``q = d^T C^{-1} d``,
    ``d^T (C + kappa d d^T)^{-1} d = q / (1 + kappa q)``; ``C^{-1}`` (``Hc``,
    scratch (6, 6)) follows by Sherman-Morrison; ``d6`` (9,), ``u`` (6,): scratch.
    Returns how many grew it.
    """
    for a in range(6):
        for b in range(6):
            Hc[a, b] = fit[F_H + 6 * a + b]
    grown = 0
    for j in range(mins.shape[0]):
        m = mins[j]
        if not _usable(m) or m[F_CHI2] > fit[F_CHI2] + P[P_AMBIGUITY]:
            continue
        if not _pose_distance2(fit, m, d6) > P[P_SAME_POSE]:
            continue
        q = 0.0
        for a in range(6):
            u[a] = 0.0
            for b in range(6):
                u[a] += Hc[a, b] * d6[b]
            q += d6[a] * u[a]
        if not q > COVER_SIGMA ** 2:
            continue
        kappa = 1.0 / COVER_SIGMA ** 2 - 1.0 / q
        f = kappa / (1.0 + kappa * q)
        for a in range(6):
            for b in range(6):
                cov[a, b] += kappa * d6[a] * d6[b]
                Hc[a, b] -= f * u[a] * u[b]
        grown += 1
    return grown


@njit(cache=True, error_model='numpy', _nrt=False)
def _pose_distance2(a, b, d):
    """``d^T H_a d`` of the pose difference ``d[:6] = (t_b - t_a, log(R_b R_a^T))``; d (9,)."""
    e = d[6:9]
    rotation_difference(b[F_Q:F_Q + 4], a[F_Q:F_Q + 4], e)
    for k in range(3):
        d[k] = b[F_T + k] - a[F_T + k]
        d[3 + k] = e[k]
    s = 0.0
    for i in range(6):
        for j in range(6):
            s += d[i] * a[F_H + 6 * i + j] * d[j]
    return s


@njit(cache=True, error_model='numpy', _nrt=False)
def fuse_row(G, W, L, A, ml, ma, guess, has_guess, P, thr, fit, cand, best, trial_fit, ml2,
             ma2, ws, mins, passed):
    """
    One row: fit, chi-square test and single-fault exclusion; ``(status, excluded)``.

    ``excluded``: -1 none, ``i`` the length of cable i, ``n + i`` its angle pair.
    On return ``fit`` holds the reported fit and ``ml``, ``ma`` the measurements
    it uses, ``mins`` the distinct minima of the row's multi-start (:func:`solve`).
    ``passed`` (2 n, FIT_SIZE): scratch, the exclusions that pass their test.
    """
    n = G.shape[0]
    m = 0
    for i in range(n):
        m += ml[i] + ma[2 * i] + ma[2 * i + 1]
    if m < 6:
        fit[:] = math.nan
        fit[F_M] = m
        return UNOBSERVABLE, -1
    solve(G, W, L, A, ml, ma, guess, has_guess, fit, cand, ws, P, thr, True, mins, best)
    if not math.isfinite(fit[F_CHI2]):
        return UNCONVERGED, -1
    if not fit[F_OK] > 0.0:
        return UNOBSERVABLE, -1
    if not fit[F_CONV] > 0.0:
        return UNCONVERGED, -1
    dof = m - 6
    if not fit[F_CHI2] > thr[dof]:
        return OK, -1
    if not P[P_FAULT_EXCLUSION] > 0.0:
        return INCONSISTENT, -1
    best[:] = math.nan
    best_g = -1
    d6 = ws[WS_D]
    n_passed = 0                                  # every exclusion that passes its test
    for grp in range(2 * n):
        for i in range(n):
            ml2[i] = ml[i]
            ma2[2 * i] = ma[2 * i]
            ma2[2 * i + 1] = ma[2 * i + 1]
        if grp < n:
            if not ml[grp]:
                continue
            ml2[grp] = False
            size = 1
        else:
            i = grp - n
            size = ma[2 * i] + ma[2 * i + 1]
            if size == 0:
                continue
            ma2[2 * i] = False
            ma2[2 * i + 1] = False
        if dof - size < 1:
            continue
        solve(G, W, L, A, ml2, ma2, fit[F_T:F_T + 7], True, trial_fit, cand, ws, P, thr,
              False, mins, best)
        if not (trial_fit[F_CONV] > 0.0 and trial_fit[F_OK] > 0.0):
            continue
        if trial_fit[F_CHI2] > thr[dof - size]:
            continue
        copy_into(passed[n_passed], trial_fit)
        n_passed += 1
        if best_g < 0 or trial_fit[F_CHI2] < best[F_CHI2]:
            copy_into(best, trial_fit)
            best_g = grp
    # a rival: another exclusion that passes, fits nearly as well as the best and puts
    # the platform elsewhere (checked against the final best, every candidate)
    rival = False
    for j in range(n_passed):
        if (passed[j, F_CHI2] <= best[F_CHI2] + P[P_EXPLAIN_MARGIN]
                and _pose_distance2(best, passed[j], d6) > P[P_SAME_POSE]):
            rival = True
    if best_g < 0 or rival:
        return INCONSISTENT, -1
    copy_into(fit, best)
    if best_g < n:
        ml[best_g] = False
    else:
        ma[2 * (best_g - n)] = False
        ma[2 * (best_g - n) + 1] = False
    return EXCLUDED, best_g


# ------------------------------------------------------------------- drivers
@njit(cache=True, error_model='numpy', _nrt=True)
def _scratch(n):
    return (np.empty((3, 3)), np.empty((6, 6)), np.empty(6), np.empty((6, 6)), np.empty(6),
            np.zeros((12, 12)), np.empty(6), np.empty(7), np.empty((12, 12)), np.empty(12),
            np.zeros((12, 12)), np.empty(12), np.empty(12), np.empty((3, 3)),
            np.empty((3, 3)), np.empty(6), np.empty((3, 3)), np.empty((6, 6)),
            np.empty((6, 6)), np.empty((3, 3)), np.zeros((3, 3)), np.empty(7), np.empty(9),
            np.empty(3), np.empty(6), np.empty(4 * n))


@njit(cache=True, error_model='numpy', _nrt=True)
def _block(lo, hi, G, W, Z, C, out):
    """Rows ``lo`` to ``hi`` (exclusive) of :func:`fuse_batch`, with one scratch set."""
    n = G.shape[0]
    P = C[:N_PARAMS]
    thr = C[N_PARAMS:N_PARAMS + 3 * n + 1]
    ws = _scratch(n)
    passed = np.empty((2 * n, FIT_SIZE))
    fit = np.empty(FIT_SIZE)
    cand = np.empty(FIT_SIZE)
    best = np.empty(FIT_SIZE)
    trial_fit = np.empty(FIT_SIZE)
    mins = np.zeros((MAX_MINIMA, FIT_SIZE))
    Hc = np.empty((6, 6))
    ml = np.zeros(n, dtype=np.bool_)
    ma = np.zeros(2 * n, dtype=np.bool_)
    ml2 = np.zeros(n, dtype=np.bool_)
    ma2 = np.zeros(2 * n, dtype=np.bool_)
    L = np.zeros(n)
    A = np.zeros(2 * n)
    guess = np.zeros(7)
    cov = np.empty((6, 6))
    Lf = np.zeros((6, 6))
    Hm = np.empty((6, 6))
    e6 = np.empty(6)
    x6 = np.empty(6)
    d9 = np.empty(9)
    for r in range(lo, hi):
        for i in range(n):
            rho = Z[r, i]
            ml[i] = math.isfinite(rho) and rho > 0.0
            L[i] = rho if ml[i] else 0.0
        for k in range(2 * n):
            a = Z[r, n + k]
            ma[k] = math.isfinite(a)
            A[k] = a if ma[k] else 0.0
        has_guess = True
        for k in range(7):
            guess[k] = Z[r, 3 * n + k]
            has_guess = has_guess and math.isfinite(guess[k])
        if has_guess:
            s = math.sqrt(guess[3] ** 2 + guess[4] ** 2 + guess[5] ** 2 + guess[6] ** 2)
            has_guess = s > 0.0
        st, ex = fuse_row(G, W, L, A, ml, ma, guess, has_guess, P, thr, fit, cand, best,
                          trial_fit, ml2, ma2, ws, mins, passed)
        o = out[r]
        valid = st < UNOBSERVABLE
        if valid:
            for a in range(6):
                for b in range(6):
                    Hm[a, b] = fit[F_H + 6 * a + b]
            valid = cholesky(Hm, Lf, 6, P[P_PIVOT])
            if not valid:
                st = UNOBSERVABLE
        dof = fit[F_M] - 6.0
        if valid:
            cholesky_inverse(Lf, cov, e6, x6, 6)
            if st == OK:
                cover_minima(fit, mins, cov, Hc, d9, e6, P)
            scale = fit[F_CHI2] / dof if (st == INCONSISTENT and dof > 0) else 1.0
            for k in range(7):
                o[O_POSE + k] = fit[k]
            for a in range(6):
                for b in range(6):
                    o[O_COV + 6 * a + b] = scale * cov[a, b]
            o[O_CHI2] = fit[F_CHI2]
            o[O_DOF] = dof
        else:
            for k in range(O_STATUS):
                o[k] = math.nan
            o[O_CHI2] = math.nan
            o[O_DOF] = 0.0
        o[O_STATUS] = st
        o[O_EXCLUDED] = ex
        o[O_CONV] = fit[F_CONV] if math.isfinite(fit[F_CONV]) else 0.0
        for i in range(n):
            o[O_USED + i] = 1.0 if (valid and ml[i]) else 0.0
        for k in range(2 * n):
            o[O_USED + n + k] = 1.0 if (valid and ma[k]) else 0.0


@njit(parallel=True, cache=True, error_model='numpy')
def fuse_batch(G, W, Z, C, out):
    """
    Fuse every row of ``Z``; blocks of rows on every core.

    Parameters
    ----------
    G : ndarray, shape (n, G_COLUMNS)
        Per cable: anchor ``b_i`` [m] (base frame), attachment ``p_i`` [m]
        (platform frame), gimbal mount rotation ``M_i`` (row-major), the
        length [m], azimuth and elevation [rad] standard deviations, the
        swivel flag and the pulley radius [m] (a swivel cable: its swivel
        frame and the stddevs of its swivel and wrap angles; :mod:`.swivel`).
    W : ndarray, shape (6,)
        Workspace ``(xmin, xmax, ymin, ymax, zmin, zmax)`` [m]; NaN: none.
    Z : ndarray, shape (N, 3 n + 7)
        Per row: lengths [m] (NaN or <= 0: missing), angles (azimuth,
        elevation per cable) [rad] (NaN: missing), the guess
        ``(x, y, z, qx, qy, qz, qw)`` (NaN: none).
    C : ndarray, shape (N_PARAMS + 3 n + 1,)
        :func:`constants`: the parameters (``P_*``), then the chi-square
        thresholds by dof (0 to 3 n).
    out : ndarray, shape (N, out_columns(n))
        Pose (7), covariance (36, row-major, over x, y, z and rotations about
        the fixed X, Y, Z), status, chi2, dof, excluded group (-1: none;
        ``i``: length i; ``n + i``: angle pair i), converged flag, used
        lengths (n), used angles (2n) (``O_*``).

    """
    N = Z.shape[0]
    for b in prange((N + BLOCK - 1) // BLOCK):
        _block(b * BLOCK, min(N, (b + 1) * BLOCK), G, W, Z, C, out)


@njit(cache=True, error_model='numpy')
def fuse_serial(G, W, Z, C, out):
    """:func:`fuse_batch` on one thread (a single solve: no thread pool to wake)."""
    _block(0, Z.shape[0], G, W, Z, C, out)


def pack(C, W, G):
    """One vector ``[C, W, G]`` for :func:`fuse_one` (numpy, not compiled)."""
    return np.concatenate((C, W, np.ascontiguousarray(G).reshape(-1)))


@njit(cache=True, error_model='numpy', _nrt=True)
def fuse_one(K, z, o):
    """
    One row of :func:`fuse_serial` with three arguments to unbox (the single call).

    ``K`` is :func:`pack` of the constants, workspace and cable table, ``z`` the
    row (3 n + 7,) and ``o`` its output (``out_columns(n)``,).
    """
    n = (z.shape[0] - 7) // 3
    nc = N_PARAMS + 3 * n + 1
    G = K[nc + 6:nc + 6 + G_COLUMNS * n].reshape((n, G_COLUMNS))
    Z = z.reshape((1, z.shape[0]))
    _block(0, Z.shape[0], G, K[nc:nc + 6], Z, K[:nc], o.reshape((1, o.shape[0])))


@njit(cache=True, error_model='numpy', _nrt=True)
def fuse_parts(K, lengths, angles, guess, o):
    """
    :func:`fuse_one` of the row ``[lengths, angles, guess]``, assembled here (the single call).

    ``lengths`` (n,), ``angles`` (2 n,) and ``guess`` (7,) as :func:`fuse_batch`
    reads a row of ``Z``; ``K`` is :func:`pack` of the same robot.  Returns
    ``(chi2, key)``, ``key`` the :func:`.lane.output_key` of the used and
    excluded measurements, the status and the dof.
    """
    n = lengths.shape[0]
    z = np.empty(3 * n + 7)
    for i in range(n):
        z[i] = lengths[i]
    for k in range(2 * n):
        z[n + k] = angles[k]
    for k in range(7):
        z[3 * n + k] = guess[k]
    fuse_one(K, z, o)
    return o[O_CHI2], output_key(o, O_USED, 3 * n, O_EXCLUDED, int(o[O_STATUS]), int(o[O_DOF]))
