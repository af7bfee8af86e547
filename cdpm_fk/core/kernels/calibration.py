r"""
Compiled per-sample work of the self-calibration (:mod:`cdpm_fk.core.calibration`).

The calibration unknowns are the pose ``x_k = (x, y, phi)`` of every sample k
and the robot parameters ``theta`` (per cable: anchor or pulley centre,
attachment, pulley radius, length offset and scale, angle offset).  The
whitened residuals of sample k are

.. math::
    e_{L,i} = (L_i - s_i l_i(x_k) - c_i) / \sigma_{L,i}, \quad
    e_{T,i} = \mathrm{wrap}(\sigma_i a_i + o_i - \vartheta_i(x_k)) / \sigma_{T,i},
    \quad e_K = (x^{known}_k - x_k) / \sigma_K

(``l``, ``vartheta`` from :func:`cable_model.cable_predict`, ``a`` the raw arm
angle, ``sigma_i`` the angle sign).  They depend on ``x_k`` and on the
parameters of their own cable only, so the Gauss-Newton normal equations are a
block arrow: a 3x3 block ``H_xx`` per sample, its coupling ``H_x theta``, and
``H_theta theta``.  Each sample's pose is eliminated (Schur complement, as in
bundle adjustment):

.. math::
    S = \sum_k H_{\theta\theta,k} - H_{\theta x,k} H_{xx,k}^{-1} H_{x\theta,k},
    \quad b = \sum_k g_{\theta,k} - H_{\theta x,k} H_{xx,k}^{-1} g_{x,k}

with ``g = -J^T e``.  :func:`accumulate` sums them over blocks of samples in
parallel (one accumulator per block, summed afterwards: no shared writes);
:func:`refine_poses` solves every pose for fixed parameters (Gauss-Newton with
step halving), which makes the outer iteration a variable projection.  The
derivation is in docs/calibration.md.
"""

import math

from numba import njit, prange
import numpy as np

from .cable_model import cable_predict, OUT_SIZE
from .linalg import chol3, inverse3, solve3, wrap

__all__ = ['accumulate', 'refine_poses', 'residuals', 'N_LOCAL', 'N_TABLE']

#: Columns of the per-cable table ``G`` (n, N_TABLE).
T_AX, T_AY, T_PX, T_PY, T_R, T_SIDE, T_ENTRY = 0, 1, 2, 3, 4, 5, 6
T_OFFSET, T_SCALE, T_ANGLE_OFFSET, T_SIGN, T_SL, T_ST = 7, 8, 9, 10, 11, 12
N_TABLE = 13
#: Local parameter kinds of one cable (columns of the index map ``P`` (n, N_LOCAL)).
K_AX, K_AY, K_PX, K_PY, K_R, K_OFFSET, K_SCALE, K_ANGLE_OFFSET = 0, 1, 2, 3, 4, 5, 6, 7
N_LOCAL = 8
BLOCK = 256                      # samples per parallel work item (one accumulator each)


@njit(cache=True, error_model='numpy')
def _rows(G, L, A, K, kw, k, x, y, phi, pred, e, jx, jp, use):
    """
    Whitened residuals and Jacobians of sample ``k`` at the pose (x, y, phi).

    Fills ``e`` (2n + 3,), ``jx`` (2n + 3, 3) and ``jp`` (2n, N_LOCAL): row 2i is
    cable i's length, 2i + 1 its angle, 2n .. 2n + 2 the known pose; ``use`` marks
    the rows present.  Returns the chi-square of the present rows.
    """
    n = G.shape[0]
    c, s = math.cos(phi), math.sin(phi)
    chi2 = 0.0
    for i in range(n):
        cable_predict(G[i, T_AX], G[i, T_AY], G[i, T_PX], G[i, T_PY], G[i, T_R],
                      G[i, T_SIDE], G[i, T_ENTRY], x, y, phi, pred)
        l, th = pred[0], pred[1]
        ok = math.isfinite(l) and math.isfinite(th)
        rl, ra = 2 * i, 2 * i + 1
        use[rl] = ok and math.isfinite(L[k, i])
        use[ra] = ok and math.isfinite(A[k, i])
        for q in range(3):
            jx[rl, q] = 0.0
            jx[ra, q] = 0.0
        for q in range(N_LOCAL):
            jp[rl, q] = 0.0
            jp[ra, q] = 0.0
        e[rl] = 0.0
        e[ra] = 0.0
        if use[rl]:
            sc = G[i, T_SCALE]
            w = 1.0 / G[i, T_SL]
            e[rl] = (L[k, i] - sc * l - G[i, T_OFFSET]) * w
            f = -sc * w
            jx[rl, 0], jx[rl, 1], jx[rl, 2] = f * pred[2], f * pred[3], f * pred[4]
            jp[rl, K_AX], jp[rl, K_AY] = f * pred[8], f * pred[9]
            # d/dp' = R(phi)^T d/d(x, y)
            jp[rl, K_PX] = f * (c * pred[2] + s * pred[3])
            jp[rl, K_PY] = f * (-s * pred[2] + c * pred[3])
            jp[rl, K_R] = f * pred[12]
            jp[rl, K_OFFSET] = -w
            jp[rl, K_SCALE] = -l * w
            chi2 += e[rl] * e[rl]
        if use[ra]:
            w = 1.0 / G[i, T_ST]
            e[ra] = wrap(G[i, T_SIGN] * A[k, i] + G[i, T_ANGLE_OFFSET] - th) * w
            f = -w
            jx[ra, 0], jx[ra, 1], jx[ra, 2] = f * pred[5], f * pred[6], f * pred[7]
            jp[ra, K_AX], jp[ra, K_AY] = f * pred[10], f * pred[11]
            jp[ra, K_PX] = f * (c * pred[5] + s * pred[6])
            jp[ra, K_PY] = f * (-s * pred[5] + c * pred[6])
            jp[ra, K_R] = f * pred[13]
            jp[ra, K_ANGLE_OFFSET] = w
            chi2 += e[ra] * e[ra]
    known = (math.isfinite(K[k, 0]) and math.isfinite(K[k, 1]) and math.isfinite(K[k, 2]))
    for q in range(3):
        r = 2 * n + q
        use[r] = known
        e[r] = 0.0
        jx[r, 0], jx[r, 1], jx[r, 2] = 0.0, 0.0, 0.0
        if known:
            w = math.sqrt(kw[q])
            d = K[k, q] - (x, y, phi)[q]
            e[r] = (wrap(d) if q == 2 else d) * w
            jx[r, q] = -w
            chi2 += e[r] * e[r]
    return chi2


@njit(cache=True, error_model='numpy')
def _normal3(e, jx, use):
    """Upper entries of ``H_xx = Jx^T Jx`` and ``g_x = -Jx^T e`` of the present rows."""
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    g0 = g1 = g2 = 0.0
    for r in range(e.shape[0]):
        if use[r]:
            a0, a1, a2 = jx[r, 0], jx[r, 1], jx[r, 2]
            h00 += a0 * a0
            h01 += a0 * a1
            h02 += a0 * a2
            h11 += a1 * a1
            h12 += a1 * a2
            h22 += a2 * a2
            g0 -= a0 * e[r]
            g1 -= a1 * e[r]
            g2 -= a2 * e[r]
    return h00, h01, h02, h11, h12, h22, g0, g1, g2


@njit(cache=True, error_model='numpy')
def _accumulate_block(G, P, L, A, X, K, kw, k0, k1, S, b, chi2, used, scores):
    n = G.shape[0]
    m_rows = 2 * n + 3
    pred = np.empty(OUT_SIZE)
    e = np.empty(m_rows)
    jx = np.empty((m_rows, 3))
    jp = np.empty((2 * n, N_LOCAL))
    use = np.zeros(m_rows, dtype=np.bool_)
    cols = np.empty(n * N_LOCAL, dtype=np.int64)      # global index of compact column
    cable = np.empty(n * N_LOCAL, dtype=np.int64)
    kind = np.empty(n * N_LOCAL, dtype=np.int64)
    B = np.empty((3, n * N_LOCAL))                     # H_x theta (compact columns)
    C = np.empty((3, n * N_LOCAL))                     # H_xx^-1 H_x theta
    gp = np.empty(n * N_LOCAL)
    per_sample = scores.shape[0] > 0
    for k in range(k0, k1):
        if per_sample:
            scores[k, :] = 0.0
        chi2[k] = _rows(G, L, A, K, kw, k, X[k, 0], X[k, 1], X[k, 2], pred, e, jx, jp, use)
        h00, h01, h02, h11, h12, h22, g0, g1, g2 = _normal3(e, jx, use)
        ok, l11, l21, l31, l22, l32, l33 = chol3(h00, h01, h02, h11, h12, h22)
        used[k] = ok and math.isfinite(chi2[k])
        if not used[k]:
            continue
        m = 0
        for i in range(n):
            for a in range(N_LOCAL):
                if P[i, a] < 0:
                    continue
                cols[m], cable[m], kind[m] = P[i, a], i, a
                rl, ra = 2 * i, 2 * i + 1
                for q in range(3):
                    B[q, m] = jx[rl, q] * jp[rl, a] + jx[ra, q] * jp[ra, a]
                gp[m] = -(jp[rl, a] * e[rl] + jp[ra, a] * e[ra])
                C[0, m], C[1, m], C[2, m] = solve3(l11, l21, l31, l22, l32, l33,
                                                   B[0, m], B[1, m], B[2, m])
                m += 1
        d0, d1, d2 = solve3(l11, l21, l31, l22, l32, l33, g0, g1, g2)
        for p in range(m):
            ip = cols[p]
            bk = gp[p] - (B[0, p] * d0 + B[1, p] * d1 + B[2, p] * d2)
            b[ip] += bk
            if per_sample:
                scores[k, ip] += bk
            for q in range(p, m):              # one triangle; the caller adds the mirror
                iq = cols[q]
                v = -(B[0, p] * C[0, q] + B[1, p] * C[1, q] + B[2, p] * C[2, q])
                if cable[p] == cable[q]:
                    i = cable[p]
                    v += (jp[2 * i, kind[p]] * jp[2 * i, kind[q]]
                          + jp[2 * i + 1, kind[p]] * jp[2 * i + 1, kind[q]])
                S[ip, iq] += v


@njit(parallel=True, cache=True, error_model='numpy')
def accumulate(G, P, L, A, X, K, kw, S_parts, b_parts, chi2, used, scores):
    """
    Reduced normal equations over the parameters, every pose eliminated.

    Parameters
    ----------
    G : ndarray, shape (n, N_TABLE)
        Per-cable model constants and current parameter values (T_* columns).
    P : ndarray of int64, shape (n, N_LOCAL)
        Global index of each cable's local parameter (K_* columns); -1 = fixed.
    L, A : ndarray, shape (N, n) [m], [rad]
        Reported lengths and raw arm angles; NaN = missing.
    X : ndarray, shape (N, 3) [m, m, rad]
        Current poses.
    K : ndarray, shape (N, 3)
        Known poses; a row with NaN = none.
    kw : ndarray, shape (3,)
        Known-pose weights ``1 / sigma_K^2`` [1/m^2, 1/m^2, 1/rad^2].
    S_parts : ndarray, shape (ceil(N / BLOCK), M, M), zeroed here
    b_parts : ndarray, shape (ceil(N / BLOCK), M), zeroed here
        Per-block Schur complements ``S`` and reduced gradients ``b``; the
        caller sums them over the first axis.  Each pair of parameters is
        summed once, into ``[i, j]`` or ``[j, i]``: ``S = T + T^T - diag(T)``
        of the sum ``T``.
    chi2 : ndarray, shape (N,)
        Whitened residual chi-square of each sample at (X, parameters).
    used : ndarray of bool, shape (N,)
        False where the sample's pose is not determined (``H_xx`` singular).
    scores : ndarray, shape (N, M) or (0, M)
        With N rows: each sample's own term of ``b`` (its reduced score; zero
        where not used), whose sum over the samples is ``b``; with none: not
        written.

    """
    N = L.shape[0]
    for blk in prange(S_parts.shape[0]):
        S_parts[blk, :, :] = 0.0
        b_parts[blk, :] = 0.0
        k0 = blk * BLOCK
        _accumulate_block(G, P, L, A, X, K, kw, k0, min(k0 + BLOCK, N),
                          S_parts[blk], b_parts[blk], chi2, used, scores)


@njit(cache=True, error_model='numpy')
def _refine_block(G, L, A, K, kw, max_iter, k0, k1, X, chi2, cov, status):
    n = G.shape[0]
    m_rows = 2 * n + 3
    pred = np.empty(OUT_SIZE)
    e = np.empty(m_rows)
    jx = np.empty((m_rows, 3))
    jp = np.empty((2 * n, N_LOCAL))
    use = np.zeros(m_rows, dtype=np.bool_)
    for k in range(k0, k1):
        x, y, phi = X[k, 0], X[k, 1], X[k, 2]
        f = _rows(G, L, A, K, kw, k, x, y, phi, pred, e, jx, jp, use)
        status[k] = 1                       # 0 converged, 1 not converged, 2 singular
        ok = False
        l11 = l21 = l31 = l22 = l32 = l33 = math.nan
        if not math.isfinite(f):
            status[k] = 2
        for _ in range(max_iter + 1):
            if status[k] == 2:
                break
            h00, h01, h02, h11, h12, h22, g0, g1, g2 = _normal3(e, jx, use)
            ok, l11, l21, l31, l22, l32, l33 = chol3(h00, h01, h02, h11, h12, h22)
            if not ok:
                status[k] = 2
                break
            d0, d1, d2 = solve3(l11, l21, l31, l22, l32, l33, g0, g1, g2)
            dec = d0 * g0 + d1 * g1 + d2 * g2       # predicted decrease x 2
            if dec <= 1e-12 * (1.0 + f):
                status[k] = 0
                break
            if _ == max_iter:
                break
            t = 1.0
            accepted = False
            for _h in range(30):
                xt, yt, pt = x + t * d0, y + t * d1, wrap(phi + t * d2)
                ft = _rows(G, L, A, K, kw, k, xt, yt, pt, pred, e, jx, jp, use)
                if math.isfinite(ft) and ft <= f:
                    x, y, phi, f = xt, yt, pt, ft
                    accepted = True
                    break
                t *= 0.5
            if not accepted:
                f = _rows(G, L, A, K, kw, k, x, y, phi, pred, e, jx, jp, use)
                status[k] = 0                        # no descent left: a minimum
                h00, h01, h02, h11, h12, h22, g0, g1, g2 = _normal3(e, jx, use)
                ok, l11, l21, l31, l22, l32, l33 = chol3(h00, h01, h02, h11, h12, h22)
                if not ok:
                    status[k] = 2
                break
        X[k, 0], X[k, 1], X[k, 2] = x, y, phi
        chi2[k] = f
        if ok and status[k] != 2:
            c = inverse3(l11, l21, l31, l22, l32, l33)
            for q in range(6):
                cov[k, q] = c[q]
        else:
            for q in range(6):
                cov[k, q] = math.nan


@njit(parallel=True, cache=True, error_model='numpy')
def refine_poses(G, L, A, K, kw, max_iter, X, chi2, cov, status):
    """
    Maximum-likelihood pose of every sample for fixed parameters, in place.

    Gauss-Newton from ``X`` with step halving (the cost never rises), until the
    predicted decrease is below 1e-12 (1 + chi2) or after ``max_iter`` steps.

    Parameters
    ----------
    G, L, A, K, kw
        As in :func:`accumulate`.
    max_iter : int
    X : ndarray, shape (N, 3) [m, m, rad], in/out
    chi2 : ndarray, shape (N,), out
        Chi-square of each sample at its pose.
    cov : ndarray, shape (N, 6), out
        Upper entries ``(c00, c01, c02, c11, c12, c22)`` of ``H_xx^-1`` (the
        pose covariance for the given parameters); NaN where singular.
    status : ndarray of int64, shape (N,), out
        0 converged, 1 ``max_iter`` reached, 2 pose not determined.

    """
    N = L.shape[0]
    for blk in prange((N + BLOCK - 1) // BLOCK):
        k0 = blk * BLOCK
        _refine_block(G, L, A, K, kw, max_iter, k0, min(k0 + BLOCK, N), X, chi2, cov, status)


@njit(cache=True, error_model='numpy')
def residuals(G, L, A, X, K, kw, E, U):
    """
    Whitened residuals of every sample: ``E`` (N, 2n + 3), ``U`` (N, 2n + 3) present.

    Column order as in :func:`_rows`: cable i's length at 2i, its angle at
    2i + 1, the known pose at 2n .. 2n + 2 (0 where absent).
    """
    n = G.shape[0]
    m_rows = 2 * n + 3
    pred = np.empty(OUT_SIZE)
    jx = np.empty((m_rows, 3))
    jp = np.empty((2 * n, N_LOCAL))
    for k in range(L.shape[0]):
        _rows(G, L, A, K, kw, k, X[k, 0], X[k, 1], X[k, 2], pred, E[k], jx, jp, U[k])


@njit(cache=True, error_model='numpy')
def predict(G, X, Lout, Aout):
    """
    Noise-free reported lengths and raw arm angles of the poses ``X`` (N, 3).

    ``Lout = s l(x) + c`` [m] and ``Aout = sigma wrap(theta(x) - o)`` [rad],
    (N, n) each; NaN where the model is undefined (platform point inside a pulley).
    """
    n = G.shape[0]
    pred = np.empty(OUT_SIZE)
    for k in range(X.shape[0]):
        for i in range(n):
            cable_predict(G[i, T_AX], G[i, T_AY], G[i, T_PX], G[i, T_PY], G[i, T_R],
                          G[i, T_SIDE], G[i, T_ENTRY], X[k, 0], X[k, 1], X[k, 2], pred)
            Lout[k, i] = G[i, T_SCALE] * pred[0] + G[i, T_OFFSET]
            Aout[k, i] = G[i, T_SIGN] * wrap(pred[1] - G[i, T_ANGLE_OFFSET])
