r"""
Maximum-likelihood refinement on the raw residuals: one start, one row (docs/math.md).

The cost is the chi-square of the whitened residuals of the used measurements,

.. math::
    \chi^2(x) = \sum_i w_{l,i}^2 (\rho_i - \rho_i(x))^2
    + w_{a,i}^2\, \mathrm{wrap}(\theta_i - \theta_i(x))^2,

with ``w = 1/sigma`` (0 where a measurement is missing).  Per cable, with
``q = Q p'_i``, ``u`` the unit vector from the anchor to the platform point,
``w = j_rho = (u, u_perp . E q)`` and ``v = rho j_theta = (u_perp, u . q)``,
the Fisher information is ``A_i = a w w^T + b v v^T`` (``a = w_l^2``,
``b = w_a^2 / rho^2``) and the Hessian of ``chi2 / 2``

.. math::
    A_i - S_i = a w w^T + (b - f_l/\rho) v v^T + (f_a/\rho)(v w^T + w v^T)
    + (f_l\, u \cdot q - f_a\, j_{\rho\phi}) e_\phi e_\phi^T

(``f_l``, ``f_a``: the length and angle residuals over their variances, the
angle one over rho too).  The xy blocks of ``w w^T`` and ``v v^T`` add up to
the identity, so the 11 entries follow from the 00 entries and the traces.

``anchors`` is ``(n, 2)`` (point anchors) or the geometry's ``(n, 5)`` cable
table ``(x, y, radius, side, entry)``: a cable over a pulley
(docs/pulleys.md) has the same terms with ``rho`` the free length ``lambda``,
``u`` the free segment's direction and ``l`` (free segment plus arc) the
predicted length, and one more: the angle's Hessian adds
``(s r / lambda^3) v v^T``, i.e. ``- f_a s r / lambda^2`` in the ``v v^T`` weight.
"""

import math

from numba import njit, prange
import numpy as np

from .cable_model import free_segment
from .linalg import atan2_small, chol3, mahalanobis2, quad3, solve3, wrap

# fit record: one float64 array per fit, so that a fit is copied in one slice
F_X, F_CHI2, F_A, F_L, F_PD, F_JOINED, F_CONV, F_M = 0, 3, 4, 10, 16, 17, 18, 19
FIT_SIZE = 20
NEWTON_ZONE = 1.0                # a Newton step larger than this (d^T A d) is checked


@njit(cache=True, error_model='numpy', _nrt=False)
def evaluate(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa):
    """
    Chi-square, gradient ``b = J^T e``, information ``A`` and Hessian ``A - S`` at a pose.

    Returns ``(chi2, b0, b1, b2, A00, A01, A02, A11, A12, A22, H00, H01, H02,
    H11, H12, H22)``; a platform point on an anchor (rho = 0) or inside its
    pulley gives NaN.
    """
    c, s = math.cos(phi), math.sin(phi)
    pulleys = anchors.shape[1] > 2
    A00 = A01 = A02 = A12 = A22 = Btr = 0.0
    H00 = H01 = H02 = H12 = H22 = Ctr = 0.0
    b0 = b1 = b2 = chi2 = sal = 0.0
    for i in range(anchors.shape[0]):
        wli, wai = wl[i], wa[i]
        if wli == 0.0 and wai == 0.0:
            continue
        pxi, pyi = attachments[i, 0], attachments[i, 1]
        qx = c * pxi - s * pyi                      # q = Q p'_i
        qy = s * pxi + c * pyi
        dx = x + qx - anchors[i, 0]
        dy = y + qy - anchors[i, 1]
        r = anchors[i, 2] if pulleys else 0.0
        if r == 0.0:
            rho = math.sqrt(dx * dx + dy * dy)
            ir = 1.0 / rho if rho > 0.0 else math.nan
            ux, uy = dx * ir, dy * ir
        else:                                       # rho: the geometric length l
            ux, uy, lam, rho, _ = free_segment(r, anchors[i, 3], anchors[i, 4], dx, dy)
            ir = 1.0 / lam
        jr = uy * qx - ux * qy                      # d rho / d phi
        jt = ux * qx + uy * qy                      # rho d theta / d phi = u . q
        ali, aai = wli * wli, wai * wai
        sal += ali
        el = (L[i] - rho) * wli if wli != 0.0 else 0.0
        ea = 0.0
        if wai != 0.0:                              # wrap(theta_meas - theta): u to u_meas
            ea = atan2_small(sin_t[i] * ux - cos_t[i] * uy, cos_t[i] * ux + sin_t[i] * uy) * wai
        chi2 += el * el + ea * ea
        fl = el * wli
        fa = ea * wai * ir
        b0 += fl * ux - fa * uy                     # b = f_l w + f_a v
        b1 += fl * uy + fa * ux
        b2 += fl * jr + fa * jt
        be = aai * ir * ir                          # angle information weight
        ka = fa * ir
        c1 = be - fl * ir                           # v v^T weight of A - S
        if r != 0.0:
            c1 -= fa * anchors[i, 3] * r * ir * ir      # the sliding tangent point
        uxx, uxy = ux * ux, ux * uy
        d = ali - be
        A00 += be + d * uxx                         # A = a w w^T + b v v^T
        A01 += d * uxy
        Btr += be
        aj, bj = ali * jr, be * jt
        A02 += aj * ux - bj * uy
        A12 += aj * uy + bj * ux
        A22 += aj * jr + bj * jt
        e = ali - c1
        H00 += c1 + e * uxx - 2.0 * ka * uxy        # A - S
        H01 += e * uxy + ka * (2.0 * uxx - 1.0)
        Ctr += c1
        aj += ka * jt
        bj = c1 * jt + ka * jr
        H02 += aj * ux - bj * uy
        H12 += aj * uy + bj * ux
        H22 += aj * jr + bj * jt + fl * jt - fa * jr
    A11 = sal + Btr - A00                           # trace of the xy block minus 00
    H11 = sal + Ctr - H00
    return (chi2, b0, b1, b2, A00, A01, A02, A11, A12, A22, H00, H01, H02, H11, H12, H22)


@njit(cache=True, error_model='numpy', _nrt=False)
def chi2_at(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa):
    """Chi-square of the whitened residuals at a pose (no derivatives)."""
    return chi2_cs(anchors, attachments, x, y, math.cos(phi), math.sin(phi), L, cos_t, sin_t,
                   wl, wa)


@njit(cache=True, error_model='numpy', _nrt=False)
def chi2_cs(anchors, attachments, x, y, c, s, L, cos_t, sin_t, wl, wa):
    """:func:`chi2_at` with the orientation given by its cosine and sine."""
    chi2 = 0.0
    pulleys = anchors.shape[1] > 2
    for i in range(anchors.shape[0]):
        wli, wai = wl[i], wa[i]
        if wli == 0.0 and wai == 0.0:
            continue
        dx = x + c * attachments[i, 0] - s * attachments[i, 1] - anchors[i, 0]
        dy = y + s * attachments[i, 0] + c * attachments[i, 1] - anchors[i, 1]
        r = anchors[i, 2] if pulleys else 0.0
        length = 0.0
        if r != 0.0:                                # the free segment's direction and l
            dx, dy, _, length, _ = free_segment(r, anchors[i, 3], anchors[i, 4], dx, dy)
        elif wli != 0.0:
            length = math.sqrt(dx * dx + dy * dy)
        if wli != 0.0:
            el = (L[i] - length) * wli
            chi2 += el * el
        if wai != 0.0:
            ea = atan2_small(sin_t[i] * dx - cos_t[i] * dy, cos_t[i] * dx + sin_t[i] * dy) * wai
            chi2 += ea * ea
    return chi2


@njit(cache=True, error_model='numpy', _nrt=False)
def record(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa, fit):
    """Fill ``fit`` with the pose, its chi-square, information and factor (``pd``)."""
    ev = evaluate(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa)
    fit[F_X], fit[F_X + 1], fit[F_X + 2] = x, y, wrap(phi)
    fit[F_CHI2] = ev[0]
    for k in range(6):
        fit[F_A + k] = ev[4 + k]
    f = chol3(ev[4], ev[5], ev[6], ev[7], ev[8], ev[9])
    fit[F_L], fit[F_L + 1], fit[F_L + 2] = f[1], f[2], f[3]
    fit[F_L + 3], fit[F_L + 4], fit[F_L + 5] = f[4], f[5], f[6]
    fit[F_PD] = 1.0 if (f[0] and math.isfinite(ev[0])) else 0.0


@njit(cache=True, error_model='numpy', _nrt=False)
def refine(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa, fit, max_iter,
           rel_tol, newton_tol, abs_tol, contraction, well_posed, target, join):
    r"""
    Newton / Gauss-Newton from one start; the fit goes into ``fit`` (``FIT_SIZE``).

    Newton steps on the full Hessian ``A - S`` (quadratic convergence, even
    where the residuals are large); a Newton step longer than ``NEWTON_ZONE``
    (``dx^T A dx``) is compared with the Gauss-Newton step on the information
    ``A`` and the one reaching the lower chi-square is taken (far from the
    minimum the residuals' curvature can send a Newton step into another
    basin, e.g. the other exact solution of three measurements); Gauss-Newton
    where ``A - S`` is not positive definite; step halving where the cost
    went up.  A step ``dx``
    with ``dx^T H dx <= tol chi2 + abs_tol`` ends the iteration: ``tol =
    newton_tol`` for a Newton step seen in the quadratic regime (at most
    ``contraction`` times the step before) with the information well posed
    (its pivots above ``well_posed`` of their diagonal), ``rel_tol`` for any
    other step (the first, a Gauss-Newton step, a singular optimum).

    The fit is then evaluated at the pose returned: its chi-square is the one
    at that pose, and so is its information (``F_PD`` where positive
    definite).  ``F_CONV`` is 0 where ``max_iter`` evaluations did not
    converge; the fit is then the last pose reached, evaluated there.  With a
    ``target`` fit (``target[F_PD] > 0``), a step landing within ``join``
    (``d^T A d``) of the target's pose sets ``F_JOINED`` and stops: this start
    runs into the same minimum.
    """
    ref = math.inf
    xp = yp = pp = dxp = dyp = dpp = 0.0
    halvings = 0
    sprev = 0.0                                     # the last step's dx^T H dx (0: none)
    converged = False
    has_target = target[F_PD] > 0.0
    fit[F_JOINED] = 0.0
    for _ in range(max_iter):
        ev = evaluate(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa)
        chi2 = ev[0]
        if chi2 > ref * (1.0 + 1e-9) + 1e-20 and halvings < 30:
            halvings += 1                           # cost went up: halve the last step
            sprev = 0.0                             # (no quadratic regime there)
            f = 0.5 ** halvings
            x, y, phi = xp + dxp * f, yp + dyp * f, wrap(pp + dpp * f)
            continue
        if not math.isfinite(chi2):
            break
        b0, b1, b2 = ev[1], ev[2], ev[3]
        info = chol3(ev[4], ev[5], ev[6], ev[7], ev[8], ev[9])
        hess = chol3(ev[10], ev[11], ev[12], ev[13], ev[14], ev[15])
        newton = hess[0]
        if newton:                                  # Newton on the full Hessian
            d = solve3(hess[1], hess[2], hess[3], hess[4], hess[5], hess[6], b0, b1, b2)
            if info[0] and quad3(ev[4], ev[5], ev[6], ev[7], ev[8], ev[9], d[0], d[1],
                                 d[2]) > NEWTON_ZONE:
                # far from the minimum the residuals' curvature can send a Newton step
                # into another basin: the Gauss-Newton step instead where it fits better
                g = solve3(info[1], info[2], info[3], info[4], info[5], info[6], b0, b1, b2)
                if chi2_at(anchors, attachments, x + g[0], y + g[1], phi + g[2], L, cos_t,
                           sin_t, wl, wa) < chi2_at(anchors, attachments, x + d[0], y + d[1],
                                                    phi + d[2], L, cos_t, sin_t, wl, wa):
                    d = g
                    newton = False
        elif info[0]:                               # Gauss-Newton on the information
            d = solve3(info[1], info[2], info[3], info[4], info[5], info[6], b0, b1, b2)
        else:
            break                                   # singular: evaluated below as is
        step = d[0] * b0 + d[1] * b1 + d[2] * b2    # dx^T H dx
        if not (math.isfinite(step) and step >= 0.0):
            break
        quad = (newton and info[0] and step <= contraction * sprev
                and info[4] * info[4] > well_posed * ev[7]
                and info[6] * info[6] > well_posed * ev[9])
        done = step <= (newton_tol if quad else rel_tol) * chi2 + abs_tol
        xp, yp, pp, dxp, dyp, dpp, halvings = x, y, phi, d[0], d[1], d[2], 0
        x, y, phi = x + d[0], y + d[1], wrap(phi + d[2])
        if has_target and mahalanobis2(
                target[F_L], target[F_L + 1], target[F_L + 2], target[F_L + 3],
                target[F_L + 4], target[F_L + 5], x - target[F_X], y - target[F_X + 1],
                wrap(phi - target[F_X + 2])) <= join:
            fit[F_JOINED] = 1.0
            converged = True
            break
        if done:
            converged = True
            break
        ref, sprev = chi2, step
    record(anchors, attachments, x, y, phi, L, cos_t, sin_t, wl, wa, fit)
    fit[F_CONV] = 1.0 if converged else 0.0
    m = 0
    for i in range(anchors.shape[0]):
        m += (wl[i] != 0.0) + (wa[i] != 0.0)
    fit[F_M] = m


@njit(parallel=True, cache=True, error_model='numpy')
def refine_rows(anchors, attachments, X0, L, T, wl, wa, max_iter, rel_tol, newton_tol, abs_tol,
                contraction, well_posed, out):
    """
    :func:`refine` from the starts ``X0`` (R, 3), one row each, on every core.

    ``L``, ``T`` (R, n) measurements (read where the weights ``wl``, ``wa``
    (R, n), ``1/sigma``, are non-zero); fits into ``out`` (R, FIT_SIZE).
    """
    target = np.zeros(FIT_SIZE)
    for r in prange(X0.shape[0]):
        n = L.shape[1]
        c = np.empty(n)
        s = np.empty(n)
        for i in range(n):
            c[i] = math.cos(T[r, i]) if wa[r, i] != 0.0 else 0.0
            s[i] = math.sin(T[r, i]) if wa[r, i] != 0.0 else 0.0
        refine(anchors, attachments, X0[r, 0], X0[r, 1], X0[r, 2], L[r], c, s, wl[r], wa[r],
               out[r], max_iter, rel_tol, newton_tol, abs_tol, contraction, well_posed, target,
               0.0)
