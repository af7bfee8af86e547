r"""
Lengths-only covariance growth along the phi profile, one row (docs/math.md).

With lengths only (four cables or more, no angle), the cost can be far from
quadratic in phi: a 4-cable robot barely fixes it, and a platform close to
similar to its base has a twin minimum at another phi.  Along the profile
``chi2_p(phi) = min_t chi2(t, phi)``, ``t`` re-fitted (Gauss-Newton in ``t``,
phi fixed) at ``phi_hat + k sigma_phi`` (``k = -8 .. 8``, started from the
conditional mean) and every ``PROFILE_STEP`` around the circle beyond that
(started by trilateration), the points ``x_k`` and likelihood weights
``w_k = exp(-(chi2_p - chi2) / 2)`` give the second moment
``M = sum q_k w_k d_k d_k^T / sum q_k w_k`` about the estimate (``d_k = x_k -
x_hat``, ``q_k`` the phi spacing).  Where the peak is narrower than the step
(``sqrt(2 pi) sigma_phi < PROFILE_STEP``) the far points only locate twin
minima: the two lowest local minima of the far profile are refined by
:func:`cdpm_fk.core.kernels.newton.refine`, and each one outside the
estimate's ``SAME_POSE_CHI2`` ellipsoid counts as a point mass
``sqrt(2 pi) sigma_phi,twin exp(-(chi2_twin - chi2) / 2)``.  The covariance
keeps its spread across the valley, ``C - sigma_phi^2 c c^T`` with
``c = C e_phi / sigma_phi^2``, and takes ``M`` along it: the growth is
``M - sigma_phi^2 c c^T`` where that enlarges the phi variance, else 0.

:func:`profile_growth_row` is the row; :func:`profile_growth_batch` runs it
with ``prange``, :func:`profile_growth_rows` serially.
"""

import math

import numpy as np
from numba import njit, prange

from .cable_model import free_segment
from .linalg import inverse3, quad3, wrap
from .newton import F_A, F_CHI2, F_L, F_PD, F_X, FIT_SIZE, refine

PROFILE_K = np.arange(-8.0, 9.0)               # local points: phi_hat + k sigma_phi
PROFILE_ITER = 4                                # Gauss-Newton steps in t, phi fixed
PROFILE_STEP = np.radians(5.0)                  # far points around the circle
_FAR = np.arange(PROFILE_STEP, np.pi, PROFILE_STEP)
PROFILE_FAR = np.concatenate((-_FAR[::-1], _FAR))
SAME_POSE_CHI2 = 16.27     # chi2_3(0.999): a twin this close (d^T A d) is the estimate
# the twins' refinement: the tolerances of the fusion's Newton (estimators.py)
TWIN_MAX_ITER = 12
TWIN_REL_TOL, TWIN_NEWTON_TOL, TWIN_ABS_TOL = 1e-12, 1e-6, 1e-20
TWIN_CONTRACTION = 1e-2
TWIN_WELL_POSED = 1e-6
_SQRT_2PI = math.sqrt(2.0 * math.pi)


@njit(cache=True, error_model='numpy')
def _trilaterate(anchors, attachments, L, wl, phi):
    """
    Least-squares ``t`` for a fixed ``phi`` from the present lengths; NaN if undetermined.

    ``|t - c_i| = rho_i`` with ``c_i = b_i - Q(phi) p'_i``: subtracting the mean
    of the squared equations leaves ``sum a_i a_i^T t = sum a_i r_i`` with
    ``a_i = 2 (c_i - mean c)``, solved as a symmetric 2x2 system (NaN where its
    determinant is below ``1e-12 tr^2``).
    """
    n = anchors.shape[0]
    c, s = math.cos(phi), math.sin(phi)
    k = mx = my = me = 0.0
    for i in range(n):
        if wl[i] > 0.0:
            cx = anchors[i, 0] - (c * attachments[i, 0] - s * attachments[i, 1])
            cy = anchors[i, 1] - (s * attachments[i, 0] + c * attachments[i, 1])
            k += 1.0
            mx += cx
            my += cy
            me += cx * cx + cy * cy - L[i] * L[i]
    k = max(k, 1.0)
    mx, my, me = mx / k, my / k, me / k
    a00 = a01 = a11 = b0 = b1 = 0.0
    for i in range(n):
        if wl[i] > 0.0:
            cx = anchors[i, 0] - (c * attachments[i, 0] - s * attachments[i, 1])
            cy = anchors[i, 1] - (s * attachments[i, 0] + c * attachments[i, 1])
            ax, ay = 2.0 * (cx - mx), 2.0 * (cy - my)
            r = cx * cx + cy * cy - L[i] * L[i] - me
            a00 += ax * ax
            a01 += ax * ay
            a11 += ay * ay
            b0 += ax * r
            b1 += ay * r
    tr = a00 + a11
    det = a00 * a11 - a01 * a01
    if not det > 1e-12 * tr * tr:
        return math.nan, math.nan
    return (a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det


@njit(cache=True, error_model='numpy')
def _refit_t(anchors, attachments, L, wl, phi, tx, ty):
    """
    ``PROFILE_ITER`` Gauss-Newton steps in ``t`` (phi fixed); ``(tx, ty, chi2)``.

    The length rows of the Jacobian in ``t`` are the unit vectors ``u_i`` (of
    the free segment over a pulley, ``anchors`` the (n, 5) cable table: the
    lengths are then the geometric ones, docs/pulleys.md); a step is skipped
    where the information ``sum w^2 u u^T`` is singular.
    """
    n = anchors.shape[0]
    c, s = math.cos(phi), math.sin(phi)
    pulleys = anchors.shape[1] > 2
    for _ in range(PROFILE_ITER):
        a00 = a01 = a11 = b0 = b1 = 0.0
        for i in range(n):
            w2 = wl[i] * wl[i]
            if w2 == 0.0:
                continue
            dx = tx - anchors[i, 0] + c * attachments[i, 0] - s * attachments[i, 1]
            dy = ty - anchors[i, 1] + s * attachments[i, 0] + c * attachments[i, 1]
            if pulleys and anchors[i, 2] != 0.0:
                ux, uy, _, rho, _ = free_segment(anchors[i, 2], anchors[i, 3], anchors[i, 4],
                                                 dx, dy)
            else:                                   # a point anchor: no hypot, no atan2
                rho = math.sqrt(dx * dx + dy * dy)
                ux, uy = dx / rho, dy / rho
            a00 += w2 * ux * ux
            a01 += w2 * ux * uy
            a11 += w2 * uy * uy
            e = (L[i] - rho) * w2
            b0 += e * ux
            b1 += e * uy
        det = a00 * a11 - a01 * a01
        if det > 0.0:
            tx += (a11 * b0 - a01 * b1) / det
            ty += (a00 * b1 - a01 * b0) / det
        elif not (math.isfinite(det) and math.isfinite(b0) and math.isfinite(b1)):
            tx = ty = math.nan
    chi2 = 0.0
    for i in range(n):
        if wl[i] != 0.0:
            dx = tx - anchors[i, 0] + c * attachments[i, 0] - s * attachments[i, 1]
            dy = ty - anchors[i, 1] + s * attachments[i, 0] + c * attachments[i, 1]
            if pulleys and anchors[i, 2] != 0.0:
                length = free_segment(anchors[i, 2], anchors[i, 3], anchors[i, 4], dx, dy)[3]
            else:
                length = math.sqrt(dx * dx + dy * dy)
            e = (L[i] - length) * wl[i]
            chi2 += e * e
    return tx, ty, chi2


@njit(cache=True, error_model='numpy')
def _add_moment(S, w, d0, d1, d2):
    """``S += w d d^T`` (3x3)."""
    d = (d0, d1, d2)
    for a in range(3):
        for b in range(3):
            S[a, b] += w * d[a] * d[b]


@njit(cache=True, error_model='numpy', _nrt=True)
def profile_growth_row(anchors, attachments, x, cov, L, wl, chi2, out):
    """
    Covariance growth of a lengths-only estimate along its phi profile, one row.

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) [m]
        ``b_i`` (base frame) and ``p'_i`` (platform frame).
    x : ndarray, shape (3,) [m, m, rad]
        The lengths-only estimate (a minimum of the cost below).
    cov : ndarray, shape (3, 3)
        Its covariance (inverse information), positive definite.
    L : ndarray, shape (n,) [m]
        Lengths, read where ``wl > 0``.
    wl : ndarray, shape (n,) [1/m]
        ``1/sigma`` of the used lengths, 0 elsewhere; the cost is
        ``sum (wl_i (L_i - rho_i(x)))^2``.
    chi2 : float
        The cost at ``x``.
    out : ndarray, shape (3, 3)
        The growth (add it to ``cov``); zeros where the profile is quadratic.

    """
    out[:] = 0.0
    n = anchors.shape[0]
    sphi2 = cov[2, 2]
    sphi = math.sqrt(sphi2)
    c0, c1, c2 = cov[0, 2] / sphi2, cov[1, 2] / sphi2, cov[2, 2] / sphi2   # d x / d phi
    narrow = _SQRT_2PI * sphi < PROFILE_STEP
    reach = (np.abs(PROFILE_K).max() + 0.5) * sphi
    S = np.zeros((3, 3))
    W = 0.0
    for k in range(PROFILE_K.size):         # local points: from the conditional mean
        dphi = PROFILE_K[k] * sphi
        phi = x[2] + dphi * c2
        tx, ty, c = _refit_t(anchors, attachments, L, wl, phi, x[0] + dphi * c0,
                             x[1] + dphi * c1)
        delta = c - chi2
        if not math.isfinite(delta):
            continue
        w = sphi * math.exp(-0.5 * max(delta, 0.0))
        W += w
        d0, d1 = tx - x[0], ty - x[1]
        _add_moment(S, w, d0 if math.isfinite(d0) else 0.0,
                    d1 if math.isfinite(d1) else 0.0, dphi)
    G = PROFILE_FAR.size
    dg = np.full(G, math.inf)               # far profile (chi2_p - chi2), inf: no fit
    tg = np.empty((G, 2))
    for j in range(G):                      # far points: from trilateration
        phi = x[2] + PROFILE_FAR[j]
        tx, ty = _trilaterate(anchors, attachments, L, wl, phi)
        tx, ty, c = _refit_t(anchors, attachments, L, wl, phi, tx, ty)
        tg[j, 0], tg[j, 1] = tx, ty
        delta = c - chi2
        if math.isfinite(delta):
            dg[j] = delta
        if narrow or not abs(PROFILE_FAR[j]) > reach or not math.isfinite(delta):
            continue
        w = PROFILE_STEP * math.exp(-0.5 * max(delta, 0.0))
        W += w
        d0, d1 = tx - x[0], ty - x[1]
        _add_moment(S, w, d0 if math.isfinite(d0) else 0.0,
                    d1 if math.isfinite(d1) else 0.0, PROFILE_FAR[j])
    if narrow:                              # twins: refined, point masses
        first = second = -1
        for j in range(G):
            if not (abs(PROFILE_FAR[j]) > reach and math.isfinite(dg[j])):
                continue
            if (j > 0 and dg[j] > dg[j - 1]) or (j < G - 1 and dg[j] > dg[j + 1]):
                continue                    # not a local minimum of the far profile
            if first < 0 or dg[j] < dg[first]:
                first, second = j, first
            elif second < 0 or dg[j] < dg[second]:
                second = j
        zero = np.zeros(n)
        target = np.zeros(FIT_SIZE)
        fit = np.empty(FIT_SIZE)
        p0 = p1 = p2 = 0.0
        kept_first = False
        for rank in range(2):
            j = first if rank == 0 else second
            if j < 0:
                break
            refine(anchors, attachments, tg[j, 0], tg[j, 1], x[2] + PROFILE_FAR[j], L,
                   zero, zero, wl, zero, fit, TWIN_MAX_ITER, TWIN_REL_TOL, TWIN_NEWTON_TOL,
                   TWIN_ABS_TOL, TWIN_CONTRACTION, TWIN_WELL_POSED, target, 0.0)
            if not fit[F_PD] > 0.0:
                continue
            d0, d1 = fit[F_X] - x[0], fit[F_X + 1] - x[1]
            d2 = wrap(fit[F_X + 2] - x[2])
            A = fit[F_A:F_A + 6]
            keep = quad3(A[0], A[1], A[2], A[3], A[4], A[5], d0, d1, d2) > SAME_POSE_CHI2
            if rank == 0:
                kept_first = keep
                p0, p1, p2 = d0, d1, d2
            elif kept_first and quad3(A[0], A[1], A[2], A[3], A[4], A[5], d0 - p0, d1 - p1,
                                      wrap(d2 - p2)) <= SAME_POSE_CHI2:
                keep = False                # the same twin as the first
            if not keep:
                continue
            ci = inverse3(fit[F_L], fit[F_L + 1], fit[F_L + 2], fit[F_L + 3], fit[F_L + 4],
                          fit[F_L + 5])
            mass = _SQRT_2PI * math.sqrt(ci[5]) * math.exp(
                -0.5 * max(fit[F_CHI2] - chi2, 0.0))
            if math.isfinite(mass):
                _add_moment(S, mass, d0, d1, d2)
                W += mass
    _finish(S, W, sphi2, c0, c1, c2, out)


@njit(cache=True, error_model='numpy')
def _finish(S, W, sphi2, c0, c1, c2, out):
    """``M = S / W``, growth ``M - sphi2 c c^T`` where finite and ``M_22 > sphi2``."""
    c = (c0, c1, c2)
    if not S[2, 2] / W > sphi2:
        return
    for a in range(3):
        for b in range(3):
            g = S[a, b] / W - sphi2 * c[a] * c[b]
            if not math.isfinite(g):
                out[:] = 0.0
                return
            out[a, b] = g


@njit(parallel=True, cache=True, error_model='numpy')
def profile_growth_batch(anchors, attachments, x, cov, L, wl, chi2, out):
    """:func:`profile_growth_row` over rows (N, ...) of every per-row argument: ``prange``."""
    for k in prange(x.shape[0]):
        profile_growth_row(anchors, attachments, x[k], cov[k], L[k], wl[k], chi2[k], out[k])


@njit(cache=True, error_model='numpy', _nrt=True)
def profile_growth_rows(anchors, attachments, x, cov, L, wl, chi2, out):
    """:func:`profile_growth_row` over rows, serially."""
    for k in range(x.shape[0]):
        profile_growth_row(anchors, attachments, x[k], cov[k], L[k], wl[k], chi2[k], out[k])


def warmup(anchors, attachments):
    """Compile (first run) or load (cached) the profile kernels for these geometry arrays."""
    n = anchors.shape[0]
    x = np.zeros((1, 3))
    cov = np.eye(3)[None] * 1e-4
    L, wl = np.ones((1, n)), np.ones((1, n))
    out = np.empty((1, 3, 3))
    profile_growth_rows(anchors, attachments, x, cov, L, wl, np.zeros(1), out)
    profile_growth_batch(anchors, attachments, x, cov, L, wl, np.zeros(1), out)
