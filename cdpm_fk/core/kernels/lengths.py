r"""
Lengths-only forward kinematics, one row (Garant et al. 2017, Sect. 3; docs/math.md).

Three cables: the direct kinematics of the planar 3-RPR mechanism.  With
cable 1 as reference, ``u = P_1 - b_1``, ``v = (cos phi, sin phi)`` and
``e_k(v) = (b_k - b_1) - Q(phi)(p'_k - p'_1)``, the length equations
``|u|^2 = rho_1^2``, ``|u - e_k|^2 = rho_k^2`` (k = 2, 3) give the linear system
``A(v) u = c(v)`` with rows ``A_k = 2 e_k^T``, ``c_k = |e_k|^2 - rho_k^2 +
rho_1^2``, affine in ``v``.  With ``w = adj(A) c`` and ``D = det A``,

.. math::
    F(\phi) = w_1^2 + w_2^2 - \rho_1^2 D^2 = 0 ,

a trigonometric polynomial of degree 3 (its ``cos 4phi``, ``sin 4phi`` terms
cancel); ``z^3 F`` with ``z = exp(i phi)`` is the classic sextic, and its
unit-modulus roots are the real assembly modes.  Its coefficients are the
exact 7-point DFT of ``F`` sampled around the circle (:func:`_sextic`), its
roots found by Aberth-Ehrlich iteration (:func:`_aberth`; no LAPACK, so no
SciPy at run time).  Each candidate is polished by Newton steps on the three length
equations and kept only if it reproduces them (:func:`modes3_row`).

More cables, or three noisy lengths with no exact mode: weighted least
squares on the length residuals, multi-started from every assembly mode of
the cable triples and, where no triple has one, from a phi grid with a
linear estimate of ``t``; every start is refined by
:func:`cdpm_fk.core.kernels.newton.refine` (:func:`solve_lengths_row`).

Every function works on one row; :func:`modes3_batch` and
:func:`solve_lengths_batch` run it over rows with ``prange``,
:func:`solve_lengths_rows` serially (the single solve).  Tolerances are
relative: lengths and geometry are scaled to O(1) before the polynomial.
"""

import math

import numpy as np
from numba import njit, prange

from .linalg import wrap
from .newton import F_CHI2, F_X, FIT_SIZE, refine

MAX_ASSEMBLY_MODES = 6
ORIENTATION_WEIGHT_M = 0.5          # [m/rad], phi term of the distance to a guess
CHI2_MARGIN = 1.0                   # [-], minima this close to the best are ties
UNIT_CIRCLE_TOL = 1e-3              # | |z| - 1 | of a root kept as a candidate
RESIDUAL_TOL = 1e-9                 # max |rho_hat - rho| / scale of a valid mode
DUPLICATE_TOL = 1e-7                # modes closer than this (scaled) are one mode
SMALL_DET = 1e-6                    # |det A| / scale^2 below which circles are used too
TRIM_TOL = 1e-13                    # relative size of a vanishing leading coefficient
ABERTH_ITER = 60                    # sweeps of the polynomial root finder
ABERTH_TOL = 1e-14                  # ... until every root moves less than this (relative)
POLISH_STEPS = 4                    # Newton steps on the three length equations
POLISH_MU = 1e-13                   # (J^T J + mu I) of the polish
GRID_STARTS = 8                     # phi grid of the fallback starts
OUTSIDE_PENALTY = 10.0              # [rad], any mode inside the workspace beats outside
# least squares: newton.refine with both tolerances tight (a true minimum,
# gradient ~1e-12 of its scale); the quadratic-regime test then only labels
LS_MAX_ITER = 50
LS_REL_TOL = 1e-12
LS_NEWTON_TOL = 1e-12
LS_ABS_TOL = 1e-20
LS_CONTRACTION = 1e-2
LS_WELL_POSED = 1e-6


# ------------------------------------------------------------- 3-RPR modes
@njit(cache=True, error_model='numpy')
def _trig(c, s, Bx0, By0, Bx1, By1, dx0, dy0, dx1, dy1, r02, r12, r22):
    """``F = |adj(A) c|^2 - rho_1^2 det(A)^2`` at ``(cos phi, sin phi) = (c, s)``."""
    ex0 = Bx0 - c * dx0 + s * dy0                   # e_k = B_k - Q d_k
    ey0 = By0 - s * dx0 - c * dy0
    ex1 = Bx1 - c * dx1 + s * dy1
    ey1 = By1 - s * dx1 - c * dy1
    ck0 = ex0 * ex0 + ey0 * ey0 + (r02 - r12)       # c_k = |e_k|^2 + rho_1^2 - rho_k^2
    ck1 = ex1 * ex1 + ey1 * ey1 + (r02 - r22)
    D = 4.0 * (ex0 * ey1 - ey0 * ex1)               # det A, A_k = 2 e_k^T
    w0 = 2.0 * (ey1 * ck0 - ey0 * ck1)              # w = adj(A) c
    w1 = 2.0 * (ex0 * ck1 - ex1 * ck0)
    return w0 * w0 + w1 * w1 - r02 * D * D


_DFT_N = 7                                          # samples: exact for degree <= 3
_DFT_C = np.cos(2.0 * np.pi * np.arange(_DFT_N) / _DFT_N)
_DFT_S = np.sin(2.0 * np.pi * np.arange(_DFT_N) / _DFT_N)


@njit(cache=True, error_model='numpy', _nrt=True)
def _sextic(Bx0, By0, Bx1, By1, dx0, dy0, dx1, dy1, r0, r1, r2):
    """
    Coefficients of ``F`` as a Laurent polynomial in ``z``, powers z^-3 .. z^3 (7,).

    ``B_k = b_k - b_1`` and ``d_k = p'_k - p'_1`` (k = 2, 3 as 0, 1) and the
    three lengths, all scaled.  ``F`` is a real trigonometric polynomial of
    degree 3, so its seven samples at ``phi_m = 2 pi m / 7`` give its
    coefficients exactly (a 7-point DFT, ``c_-j = conj(c_j)``).
    """
    r02, r12, r22 = r0 * r0, r1 * r1, r2 * r2
    f = np.empty(_DFT_N)
    for m in range(_DFT_N):
        f[m] = _trig(_DFT_C[m], _DFT_S[m], Bx0, By0, Bx1, By1, dx0, dy0, dx1, dy1,
                     r02, r12, r22)
    out = np.empty(7, np.complex128)
    for j in range(4):                              # c_j = mean_m f_m exp(-i j phi_m)
        re = im = 0.0
        for m in range(_DFT_N):
            q = (j * m) % _DFT_N
            re += f[m] * _DFT_C[q]
            im -= f[m] * _DFT_S[q]
        out[3 + j] = complex(re / _DFT_N, im / _DFT_N)
        out[3 - j] = complex(re / _DFT_N, -im / _DFT_N)
    return out


@njit(cache=True, error_model='numpy')
def _aberth(coef, z, radius, offset):
    """
    All roots of the monic polynomial ``coef`` (lowest power first) into ``z``.

    Aberth-Ehrlich simultaneous iteration (cubic convergence for simple roots,
    linear for clustered ones) from points on a circle of ``radius`` near the
    unit circle, where the roots of a self-inversive polynomial cluster,
    until every root moves by less than ``ABERTH_TOL`` (relative) or for
    ``ABERTH_ITER`` sweeps (clustered roots, known only to their conditioning:
    the iterates are kept; the polish and the residual test decide).  Returns
    False where an iterate became non-finite.
    """
    m = z.size
    for k in range(m):
        a = 2.0 * math.pi * k / m + offset
        z[k] = radius * complex(math.cos(a), math.sin(a))
    for _ in range(ABERTH_ITER):
        worst = 0.0
        for k in range(m):
            zk = z[k]
            p = coef[m]
            dp = 0.0j
            for i in range(m - 1, -1, -1):  # Horner: p and p'
                dp = dp * zk + p
                p = p * zk + coef[i]
            if p == 0.0:
                continue
            ratio = p / dp
            sr = si = 0.0                   # s = sum_j 1 / (z_k - z_j)
            for j in range(m):
                if j != k:
                    dr, di = zk.real - z[j].real, zk.imag - z[j].imag
                    q = 1.0 / (dr * dr + di * di)
                    sr += dr * q
                    si -= di * q
            w = ratio / (1.0 - ratio * complex(sr, si))
            if not (math.isfinite(w.real) and math.isfinite(w.imag)):
                return False
            z[k] = zk - w
            # |w| / max(|z_k|, 1) in squares: no hypot (a quarter of a lengths-only solve)
            worst = max(worst, (w.real * w.real + w.imag * w.imag)
                        / max(zk.real * zk.real + zk.imag * zk.imag, 1.0))
        if worst <= ABERTH_TOL * ABERTH_TOL:
            break
    return True


@njit(cache=True, error_model='numpy', _nrt=True)
def _unit_roots(F, phi):
    """Angles of the unit-modulus roots of ``z^3 F(z)`` into ``phi`` (6,), NaN-padded."""
    phi[:] = np.nan
    scale = 0.0
    for j in range(7):
        scale = max(scale, abs(F[j]))
    if not scale > 0.0:
        scale = 1.0
    k = 0                                   # degree 2k after trimming vanishing z^+-3, ...
    for j in range(1, 4):
        if abs(F[3 + j]) > TRIM_TOL * scale:
            k = j
    if k == 0:
        return
    m = 2 * k
    lead = F[3 + k]
    coef = np.empty(m + 1, np.complex128)   # z^0 .. z^2k, monic
    for i in range(m + 1):
        coef[i] = F[3 - k + i] / lead
    z = np.empty(m, np.complex128)
    if not (_aberth(coef, z, 0.9, 0.4) or _aberth(coef, z, 1.2, 1.3)):
        return                              # (two iterates met twice: no candidates)
    for i in range(m):
        if abs(abs(z[i]) - 1.0) < UNIT_CIRCLE_TOL:
            phi[i] = math.atan2(z[i].imag, z[i].real)


@njit(cache=True, error_model='numpy')
def _solve3_general(M, b):
    """Solve a 3x3 system in place by Gaussian elimination with partial pivoting."""
    for c in range(3):
        p = c
        for r in range(c + 1, 3):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if p != c:
            for j in range(3):
                M[c, j], M[p, j] = M[p, j], M[c, j]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, 3):
            f = M[r, c] / M[c, c]
            for j in range(c, 3):
                M[r, j] -= f * M[c, j]
            b[r] -= f * b[c]
    for c in range(2, -1, -1):
        s = b[c]
        for j in range(c + 1, 3):
            s -= M[c, j] * b[j]
        b[c] = s / M[c, c]


@njit(cache=True, error_model='numpy')
def _polish(B, P, r, X, J, M, f, g):
    """
    Newton steps on the three length equations; returns ``max |rho_hat - rho|``.

    ``B``, ``P`` (3, 2) anchors and attachments, ``r`` (3,) lengths (all
    scaled), ``X`` (3,) the candidate, updated in place (phi not wrapped);
    ``J``, ``M`` (3, 3) and ``f``, ``g`` (3,) scratch.  Non-finite residuals
    give inf.
    """
    for step in range(POLISH_STEPS + 1):
        c, s = math.cos(X[2]), math.sin(X[2])
        for i in range(3):
            qx = c * P[i, 0] - s * P[i, 1]
            qy = s * P[i, 0] + c * P[i, 1]
            dx = X[0] + qx - B[i, 0]
            dy = X[1] + qy - B[i, 1]
            rho = math.hypot(dx, dy)
            safe = rho if rho > 0.0 else 1.0
            ux, uy = dx / safe, dy / safe
            J[i, 0], J[i, 1], J[i, 2] = ux, uy, -ux * qy + uy * qx
            f[i] = rho - r[i]
        if step == POLISH_STEPS:
            break
        for a in range(3):                  # (J^T J + mu I) dx = J^T f
            g[a] = J[0, a] * f[0] + J[1, a] * f[1] + J[2, a] * f[2]
            for b in range(3):
                M[a, b] = J[0, a] * J[0, b] + J[1, a] * J[1, b] + J[2, a] * J[2, b]
            M[a, a] += POLISH_MU
        _solve3_general(M, g)
        for a in range(3):
            X[a] -= g[a]
    res = 0.0
    for i in range(3):
        e = abs(f[i])
        if not e <= res:                    # NaN -> inf
            res = e if math.isfinite(e) else math.inf
    return res


@njit(cache=True, error_model='numpy', _nrt=True)
def modes3_row(anchors, attachments, i0, i1, i2, rho, out):
    """
    Every real assembly mode of cables ``i0, i1, i2`` (planar 3-RPR direct kinematics).

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) [m]
        ``b_i`` (base frame) and ``p'_i`` (platform frame).
    i0, i1, i2 : int
        Three distinct cable indices.
    rho : ndarray, shape (n,) [m]
        Lengths, read at ``i0, i1, i2`` (a non-finite one: no mode).
    out : ndarray, shape (6, 3) [m, m, rad]
        The modes, phi in (-pi, pi], sorted by phi, NaN-padded.

    Returns
    -------
    int
        Number of modes (0 .. 6).

    """
    out[:] = np.nan
    cab = (i0, i1, i2)
    B = np.empty((3, 2))
    P = np.empty((3, 2))
    r = np.empty(3)
    # scale to O(1) numbers: polynomial coefficients and tolerances are relative
    L = 0.0
    for k in range(3):
        i = cab[k]
        r[k] = rho[i]
        if not math.isfinite(r[k]):
            return 0
        L = max(L, r[k], abs(attachments[i, 0]), abs(attachments[i, 1]),
                abs(anchors[i, 0] - anchors[i0, 0]), abs(anchors[i, 1] - anchors[i0, 1]))
    if not L > 0.0:
        L = 1.0
    for k in range(3):
        i = cab[k]
        B[k, 0], B[k, 1] = anchors[i, 0] / L, anchors[i, 1] / L
        P[k, 0], P[k, 1] = attachments[i, 0] / L, attachments[i, 1] / L
        r[k] /= L
    Bs = np.empty((2, 2))                    # b_k - b_1, p'_k - p'_1 (scaled)
    ds = np.empty((2, 2))
    for k in range(2):
        for a in range(2):
            Bs[k, a] = (anchors[cab[k + 1], a] - anchors[i0, a]) / L
            ds[k, a] = (attachments[cab[k + 1], a] - attachments[i0, a]) / L
    phis = np.empty(MAX_ASSEMBLY_MODES)
    _unit_roots(_sextic(Bs[0, 0], Bs[0, 1], Bs[1, 0], Bs[1, 1], ds[0, 0], ds[0, 1],
                        ds[1, 0], ds[1, 1], r[0], r[1], r[2]), phis)
    # candidates u = P_1 - b_1: slot 0 adj(A) c / det A; where det A is small, slots
    # 1, 2 the intersections of the circles of cable 1 and of the better one of 2, 3
    K = 3 * MAX_ASSEMBLY_MODES
    J = np.empty((3, 3))                     # polish scratch
    M = np.empty((3, 3))
    f = np.empty(3)
    g = np.empty(3)
    cand = np.full((K, 3), np.nan)
    res = np.full(K, np.inf)
    r02 = r[0] * r[0]
    for j in range(MAX_ASSEMBLY_MODES):
        ph = phis[j]
        if not math.isfinite(ph):
            continue
        c, s = math.cos(ph), math.sin(ph)
        ex0 = Bs[0, 0] - c * ds[0, 0] + s * ds[0, 1]            # e_k = B_k - Q d_k
        ey0 = Bs[0, 1] - s * ds[0, 0] - c * ds[0, 1]
        ex1 = Bs[1, 0] - c * ds[1, 0] + s * ds[1, 1]
        ey1 = Bs[1, 1] - s * ds[1, 0] - c * ds[1, 1]
        ck0 = ex0 ** 2 + ey0 ** 2 + (r02 - r[1] ** 2)
        ck1 = ex1 ** 2 + ey1 ** 2 + (r02 - r[2] ** 2)
        D = 4.0 * (ex0 * ey1 - ey0 * ex1)                       # det A
        w0 = 2.0 * (ey1 * ck0 - ey0 * ck1)                      # adj(A) c
        w1 = 2.0 * (ex0 * ck1 - ex1 * ck0)
        cand[3 * j, 0], cand[3 * j, 1] = w0 / D if D != 0.0 else np.nan, \
            w1 / D if D != 0.0 else np.nan
        if abs(D) < SMALL_DET:
            n0, n1 = ex0 ** 2 + ey0 ** 2, ex1 ** 2 + ey1 ** 2
            exk, eyk, ckk, n2k = (ex0, ey0, ck0, n0) if n0 >= n1 else (ex1, ey1, ck1, n1)
            along = 0.5 * ckk / n2k
            across = math.sqrt(max(r02 / n2k - along ** 2, 0.0))
            for slot in (1, 2):
                sign = 1.0 if slot == 1 else -1.0
                cand[3 * j + slot, 0] = along * exk - sign * across * eyk
                cand[3 * j + slot, 1] = along * eyk + sign * across * exk
        for slot in range(3):
            row = 3 * j + slot
            cand[row, 2] = ph
            if not (math.isfinite(cand[row, 0]) and math.isfinite(cand[row, 1])):
                cand[row, :] = np.nan
                continue
            # back to the platform origin: t = b_1 + u - Q p'_1 (scaled)
            cp, sp = math.cos(ph), math.sin(ph)
            cand[row, 0] += B[0, 0] - (cp * P[0, 0] - sp * P[0, 1])
            cand[row, 1] += B[0, 1] - (sp * P[0, 0] + cp * P[0, 1])
            res[row] = _polish(B, P, r, cand[row], J, M, f, g)
            cand[row, 2] = wrap(cand[row, 2])
    # valid ones, duplicates of an earlier valid one removed
    ok = np.zeros(K, np.bool_)
    for a in range(K):
        ok[a] = res[a] < RESIDUAL_TOL
    keep = ok.copy()
    for a in range(K):
        if not ok[a]:
            continue
        for b in range(a):
            if ok[b]:
                dp = abs(cand[a, 2] - cand[b, 2])
                dp = min(dp, 2.0 * math.pi - dp)
                if max(abs(cand[a, 0] - cand[b, 0]), abs(cand[a, 1] - cand[b, 1]),
                       dp) < DUPLICATE_TOL:
                    keep[a] = False
                    break
    # at most six genuine modes: the six best residuals (stable), then sorted by phi
    pick = np.empty(MAX_ASSEMBLY_MODES, np.int64)
    count = 0
    while count < MAX_ASSEMBLY_MODES:
        best = -1
        for a in range(K):
            if keep[a] and (best < 0 or res[a] < res[best]):
                best = a
        if best < 0:
            break
        keep[best] = False
        pick[count] = best
        count += 1
    for a in range(1, count):               # stable insertion sort by phi
        v = pick[a]
        b = a - 1
        while b >= 0 and cand[pick[b], 2] > cand[v, 2]:
            pick[b + 1] = pick[b]
            b -= 1
        pick[b + 1] = v
    for a in range(count):
        out[a, 0] = cand[pick[a], 0] * L
        out[a, 1] = cand[pick[a], 1] * L
        out[a, 2] = cand[pick[a], 2]
    return count


@njit(parallel=True, cache=True, error_model='numpy')
def modes3_batch(anchors, attachments, rho, out, count):
    """:func:`modes3_row` of cables 0, 1, 2 over the rows of ``rho`` (N, n): ``prange``."""
    for k in prange(rho.shape[0]):
        count[k] = modes3_row(anchors, attachments, 0, 1, 2, rho[k], out[k])


@njit(cache=True, error_model='numpy')
def modes3_rows(anchors, attachments, rho, out, count):
    """:func:`modes3_row` of cables 0, 1, 2 over the rows of ``rho``, serially."""
    for k in range(rho.shape[0]):
        count[k] = modes3_row(anchors, attachments, 0, 1, 2, rho[k], out[k])


# ------------------------------------------------------- branch choice
@njit(cache=True, error_model='numpy')
def _guess_distance(pose, guess):
    """``|dt|^2 + (ORIENTATION_WEIGHT_M * wrap(dphi))^2`` [m^2]; inf if not finite."""
    dphi = wrap(pose[2] - guess[2])
    d = (pose[0] - guess[0]) ** 2 + (pose[1] - guess[1]) ** 2 \
        + (ORIENTATION_WEIGHT_M * dphi) ** 2
    return d if math.isfinite(d) else math.inf


@njit(cache=True, error_model='numpy')
def _mode_score(pose, workspace):
    """Rank of a mode without a guess: inside the workspace first, then least |phi|."""
    score = abs(pose[2])
    if math.isfinite(workspace[0]):
        inside = (workspace[0] <= pose[0] <= workspace[1]
                  and workspace[2] <= pose[1] <= workspace[3])
        score += 0.0 if inside else OUTSIDE_PENALTY
    return score if math.isfinite(score) else math.inf


# ------------------------------------------------------- least squares
@njit(cache=True, error_model='numpy', _nrt=True)
def _grid_start(anchors, attachments, rho, present, phi, out):
    """
    Start for noisy lengths with no exact mode: ``phi`` given, ``t`` linear.

    With ``e_i = b_i - Q p'_i``, subtracting the mean (over the present cables)
    of ``|t|^2 - 2 e_i . t + |e_i|^2 = rho_i^2`` leaves the linear least squares
    ``-2 (e_i - e_bar) . t = rho_i^2 - |e_i|^2 - mean``.
    """
    n = anchors.shape[0]
    c, s = math.cos(phi), math.sin(phi)
    ex = np.empty(n)
    ey = np.empty(n)
    rhs = np.empty(n)
    cnt = mx = my = mr = 0.0
    for i in range(n):
        ex[i] = anchors[i, 0] - (c * attachments[i, 0] - s * attachments[i, 1])
        ey[i] = anchors[i, 1] - (s * attachments[i, 0] + c * attachments[i, 1])
        rhs[i] = (rho[i] if present[i] else 0.0) ** 2 - (ex[i] ** 2 + ey[i] ** 2)
        if present[i]:
            cnt += 1.0
            mx += ex[i]
            my += ey[i]
            mr += rhs[i]
    mx, my, mr = mx / cnt, my / cnt, mr / cnt
    h00 = h01 = h11 = g0 = g1 = 0.0
    for i in range(n):
        if present[i]:
            ax = -2.0 * (ex[i] - mx)
            ay = -2.0 * (ey[i] - my)
            ri = rhs[i] - mr
            h00 += ax * ax
            h01 += ax * ay
            h11 += ay * ay
            g0 += ax * ri
            g1 += ay * ri
    mu = 1e-12 * (h00 + h11 + 1.0)
    h00 += mu
    h11 += mu
    det = h00 * h11 - h01 * h01
    out[0] = (h11 * g0 - h01 * g1) / det
    out[1] = (h00 * g1 - h01 * g0) / det
    out[2] = phi


@njit(cache=True, error_model='numpy', _nrt=True)
def solve_lengths_row(anchors, attachments, rho, present, sigma, guess, has_guess,
                      exact_three, workspace, out_pose):
    r"""
    Pose from cable lengths alone, one row; returns ``ok``.

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) [m]
        ``b_i`` (base frame) and ``p'_i`` (platform frame), n >= 3.
    rho : ndarray, shape (n,) [m]
        Lengths, finite and >= 0 where ``present`` (read nowhere else).
    present : ndarray, shape (n,), bool
        The lengths to use.
    sigma : ndarray, shape (n,) [m]
        Their standard deviations, > 0 (read where present).
    guess : ndarray, shape (3,) [m, m, rad]
        Pose that chooses the branch, read only if ``has_guess``.
    has_guess : bool
        Use ``guess`` (the caller passes False for a non-finite one).
    exact_three : bool
        With exactly three lengths and no exact assembly mode: False, their
        least-squares pose; True, return False without searching.
    workspace : ndarray, shape (4,) [m]
        ``(xmin, xmax, ymin, ymax)`` ranking three-cable modes without a guess;
        NaN entries: no workspace.
    out_pose : ndarray, shape (3,) [m, m, rad]
        The estimate, phi in (-pi, pi]; NaN where not ok.

    Returns
    -------
    bool
        False where fewer than three lengths are present, or no solution.

    Notes
    -----
    Exactly three lengths present: the assembly mode nearest ``guess`` in
    ``|dt|^2 + (0.5 m wrap(dphi))^2``, or without a guess the mode of least
    ``|phi|`` among those inside the workspace (any inside beats outside).
    More lengths (or three beyond a fold and not ``exact_three``): the
    weighted least-squares cost ``sum ((|t + Q p'_i - b_i| - rho_i) / sigma_i)^2``
    minimised by :func:`newton.refine` from every assembly mode of every
    triple of present cables (n <= 5; for n > 5 the first and the last three
    present), from ``GRID_STARTS`` phi values with linear ``t`` where no triple
    has a mode, and from the guess.  The pick: without a guess the least
    chi-square; with one, the minimum nearest the guess among those within
    ``CHI2_MARGIN`` of the least.  A minimum must have a finite chi-square.

    """
    n = anchors.shape[0]
    out_pose[:] = np.nan
    idx = np.empty(n, np.int64)
    npres = 0
    for i in range(n):
        if present[i]:
            idx[npres] = i
            npres += 1
    if npres < 3:
        return False
    modes = np.empty((MAX_ASSEMBLY_MODES, 3))
    if npres == 3:
        cnt = modes3_row(anchors, attachments, idx[0], idx[1], idx[2], rho, modes)
        best, best_score = -1, math.inf
        for k in range(cnt):
            sc = _guess_distance(modes[k], guess) if has_guess \
                else _mode_score(modes[k], workspace)
            if sc < best_score:
                best, best_score = k, sc
        if best >= 0:
            out_pose[:] = modes[best]
            return True
        if exact_three:
            return False
    # ---- weighted least squares, multi-start
    if n <= 5:
        ntri = n * (n - 1) * (n - 2) // 6
    else:
        ntri = 2
    S = ntri * MAX_ASSEMBLY_MODES + GRID_STARTS + 1
    starts = np.full((S, 3), np.nan)
    ns = 0
    if n <= 5:                              # every triple: no dependence on cable order
        for a in range(n):
            for b in range(a + 1, n):
                for c in range(b + 1, n):
                    if present[a] and present[b] and present[c]:
                        cnt = modes3_row(anchors, attachments, a, b, c, rho, modes)
                        starts[ns:ns + cnt] = modes[:cnt]
                        ns += cnt
    else:
        cnt = modes3_row(anchors, attachments, idx[0], idx[1], idx[2], rho, modes)
        starts[ns:ns + cnt] = modes[:cnt]
        ns += cnt
        if npres > 3:
            cnt = modes3_row(anchors, attachments, idx[npres - 3], idx[npres - 2],
                             idx[npres - 1], rho, modes)
            starts[ns:ns + cnt] = modes[:cnt]
            ns += cnt
    if ns == 0:                             # noisy, inconsistent triples: a phi grid
        for g in range(GRID_STARTS):
            _grid_start(anchors, attachments, rho, present,
                        -math.pi + g * (2.0 * math.pi / GRID_STARTS), starts[ns])
            ns += 1
    if has_guess:
        starts[ns] = guess
        ns += 1
    L0 = np.zeros(n)
    wl = np.zeros(n)
    for i in range(n):
        if present[i]:
            L0[i] = rho[i]
            wl[i] = 1.0 / sigma[i]
    zero = np.zeros(n)
    target = np.zeros(FIT_SIZE)
    fit = np.empty(FIT_SIZE)
    poses = np.empty((ns, 3))
    cost = np.empty(ns)
    best_cost = math.inf
    for k in range(ns):
        refine(anchors, attachments, starts[k, 0], starts[k, 1], starts[k, 2], L0, zero, zero,
               wl, zero, fit, LS_MAX_ITER, LS_REL_TOL, LS_NEWTON_TOL, LS_ABS_TOL,
               LS_CONTRACTION, LS_WELL_POSED, target, 0.0)
        poses[k, 0], poses[k, 1], poses[k, 2] = fit[F_X], fit[F_X + 1], fit[F_X + 2]
        cost[k] = fit[F_CHI2] if math.isfinite(fit[F_CHI2]) else math.inf
        best_cost = min(best_cost, cost[k])
    if not math.isfinite(best_cost):
        return False
    best, best_score = -1, math.inf
    for k in range(ns):
        if has_guess:
            sc = _guess_distance(poses[k], guess) if cost[k] <= best_cost + CHI2_MARGIN \
                else math.inf
        else:
            sc = cost[k]
        if sc < best_score:
            best, best_score = k, sc
    if best < 0:
        return False
    out_pose[:] = poses[best]
    return True


@njit(parallel=True, cache=True, error_model='numpy')
def solve_lengths_batch(anchors, attachments, rho, present, sigma, guess, has_guess,
                        exact_three, workspace, out_pose, out_ok):
    """:func:`solve_lengths_row` over rows (N, ...) of every per-row argument: ``prange``."""
    for k in prange(rho.shape[0]):
        out_ok[k] = solve_lengths_row(anchors, attachments, rho[k], present[k], sigma, guess[k],
                                      has_guess[k], exact_three[k], workspace, out_pose[k])


@njit(cache=True, error_model='numpy')
def solve_lengths_rows(anchors, attachments, rho, present, sigma, guess, has_guess,
                       exact_three, workspace, out_pose, out_ok):
    """:func:`solve_lengths_row` over rows, serially (a single solve, small batches)."""
    for k in range(rho.shape[0]):
        out_ok[k] = solve_lengths_row(anchors, attachments, rho[k], present[k], sigma, guess[k],
                                      has_guess[k], exact_three[k], workspace, out_pose[k])
