r"""
Exact global minimisers of the weighted loop closure, one row (docs/math.md).

The loop-closure residual of cable i,
``r_i = b_i + rho_i u_i - Q(phi) p'_i - t`` with ``u_i = (cos theta_i, sin theta_i)``,
is linear in ``t`` and in ``v = (cos phi, sin phi)`` (``Q(phi) p'_i = P_i v``,
``P_i = [[p'_x, -p'_y], [p'_y, p'_x]]``).  Its two scalar rows per cable, along
``u_i`` (weight ``w_along``: needs rho and theta) and along ``u_perp`` (weight
``w_perp``: theta only, Eq. 4b), make a quadratic in ``z = (t, v)``; with ``t``
eliminated,

.. math::
    C(v) = v^T H v - 2 g^T v + c_0, \qquad \|v\| = 1,

whose global minimum on the unit circle solves the trust-region secular
equation (:func:`minimise_on_circle`).  No half-angle: no singularity at
phi = +-pi and no pull toward phi = 0.

Over a pulley (docs/pulleys.md) the measured angle fixes the exit point
``T_i(theta_i)`` and the wrapped arc: the loop closure holds exactly with
``b_i -> T_i(theta_i)`` and ``rho_i -> l_i - r_i psi_i(theta_i)`` (the free length).
"""

import math

from numba import njit

from .cable_model import exit_point

TINY = 1e-300
SECULAR_ITERATIONS = 60


@njit(cache=True, error_model='numpy', _nrt=False)
def reduce_weighted(anchors, attachments, L, cos_t, sin_t, a_along, a_perp):
    """
    Reduce the weighted loop closure to the unit circle (``t`` eliminated).

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) or (n, 5), (n, 2) [m]
        ``b_i`` (base frame; or the cable table ``(x, y, radius, side,
        entry)``, docs/pulleys.md) and ``p'_i`` (platform frame).
    L : ndarray, shape (n,) [m]
        Measured ``rho_i`` (read only where ``a_along > 0``).
    cos_t, sin_t : ndarray, shape (n,)
        Cosine and sine of the measured ``theta_i``.
    a_along, a_perp : ndarray, shape (n,) [1/m^2]
        Weights (squared) of the ``u`` and ``u_perp`` rows; 0 drops a row.

    Returns
    -------
    tuple
        ``(ok, rows, H00, H01, H11, g0, g1, c0, i00, i01, i11, n02, n03, n12,
        n13, h0, h1)``: ``ok`` where ``Ntt`` is well conditioned (``t`` can be
        eliminated), ``rows`` the number of scalar rows, the reduced ``H``,
        ``g``, ``c0``, and ``Ntt^-1``, ``Ntv``, ``ht`` for the back substitution
        ``t = Ntt^-1 (ht - Ntv v)`` (:func:`pose_from_v`).

    """
    n00 = n01 = n11 = n02 = n03 = n12 = n13 = n22 = n23 = n33 = 0.0
    h0 = h1 = h2 = h3 = dd = 0.0
    rows = 0
    pulleys = anchors.shape[1] > 2
    for i in range(anchors.shape[0]):
        wa2, wb2 = a_along[i], a_perp[i]
        if wa2 == 0.0 and wb2 == 0.0:
            continue
        rows += (wa2 > 0.0) + (wb2 > 0.0)
        c, s = cos_t[i], sin_t[i]
        px, py = attachments[i, 0], attachments[i, 1]
        bx, by = anchors[i, 0], anchors[i, 1]
        arc = 0.0
        if pulleys and anchors[i, 2] != 0.0:        # the exit point the angle fixes
            bx, by, arc = exit_point(bx, by, anchors[i, 2], anchors[i, 3], anchors[i, 4], c, s)
        cc, ss, cs = c * c, s * s, c * s
        W00 = wa2 * cc + wb2 * ss                  # W = a u u^T + c u_perp u_perp^T
        W01 = (wa2 - wb2) * cs
        W11 = wa2 * ss + wb2 * cc
        WP00, WP01 = W00 * px + W01 * py, W01 * px - W00 * py      # W P_i
        WP10, WP11 = W01 * px + W11 * py, W11 * px - W01 * py
        du = c * bx + s * by + (L[i] - arc if wa2 > 0.0 else 0.0)  # u^T b + rho
        dp = c * by - s * bx                                       # u_perp^T b
        au, bp = wa2 * du, wb2 * dp
        ht0, ht1 = c * au - s * bp, s * au + c * bp                # W-weighted rhs
        n00 += W00
        n01 += W01
        n11 += W11
        n02 += WP00
        n03 += WP01
        n12 += WP10
        n13 += WP11
        n22 += px * WP00 + py * WP10                               # P^T W P
        n23 += px * WP01 + py * WP11
        n33 += px * WP11 - py * WP01
        h0 += ht0
        h1 += ht1
        h2 += px * ht0 + py * ht1
        h3 += px * ht1 - py * ht0
        dd += au * du + bp * dp
    det = n00 * n11 - n01 * n01
    ok = det > 1e-12 * (n00 + n11) ** 2
    if not ok:
        det = 1.0
    i00, i11, i01 = n11 / det, n00 / det, -n01 / det
    k00, k01 = i00 * n02 + i01 * n12, i00 * n03 + i01 * n13       # K = Ntt^-1 Ntv
    k10, k11 = i01 * n02 + i11 * n12, i01 * n03 + i11 * n13
    kt0, kt1 = i00 * h0 + i01 * h1, i01 * h0 + i11 * h1           # Ntt^-1 ht
    H00 = n22 - (n02 * k00 + n12 * k10)                           # Nvv - Nvt Ntt^-1 Ntv
    H01 = n23 - (n02 * k01 + n12 * k11)
    H11 = n33 - (n03 * k01 + n13 * k11)
    g0 = h2 - (n02 * kt0 + n12 * kt1)                             # hv - Nvt Ntt^-1 ht
    g1 = h3 - (n03 * kt0 + n13 * kt1)
    c0 = dd - (h0 * kt0 + h1 * kt1)
    return (ok, rows, H00, H01, H11, g0, g1, c0, i00, i01, i11, n02, n03, n12, n13, h0, h1)


@njit(cache=True, error_model='numpy', _nrt=False)
def minimise_on_circle(H00, H01, H11, g0, g1):
    r"""
    Global minimiser of ``v^T H v - 2 g^T v`` subject to ``||v|| = 1``.

    In the eigenbasis of ``H`` (``h1 <= h2``, ``gamma = E^T g``) the minimiser is
    ``v_k = gamma_k / (h_k - lambda)``, ``lambda <= h1`` the root of the secular
    equation

    .. math::
        \frac{\gamma_1^2}{\mu^2} + \frac{\gamma_2^2}{(\mu + \delta)^2} = 1,
        \qquad \mu = h_1 - \lambda \in [|\gamma_1|, \|\gamma\|],
        \quad \delta = h_2 - h_1,

    solved by Newton's method on ``1/||v(mu)|| - 1`` (nearly linear in ``mu``),
    safeguarded by bisection inside the bracket, until ``|psi| <= 1e-9`` (the
    update then leaves ~1e-18).  In the hard case (``gamma_1 = 0``,
    ``|gamma_2| < delta``) both ``(+-sqrt(1 - v_2^2), v_2)`` are minimisers.

    Returns
    -------
    tuple
        ``(va0, va1, vb0, vb1, two, margin)``: the global minimiser ``va``, its
        mirror ``vb`` across the second eigenvector (the other minimiser in the
        hard case, else the start of a second, local minimum where one exists),
        whether there are two equal minima, and ``C(vb) - C(va) = 4 |gamma_1 v_1|``.

    """
    half_tr, half_diff = 0.5 * (H00 + H11), 0.5 * (H00 - H11)
    r = math.sqrt(half_diff * half_diff + H01 * H01)
    h1 = half_tr - r                                   # eigenvalues h1 <= h2
    delta = 2.0 * r
    ea1, eb0 = h1 - H00, h1 - H11                      # eigenvector of h1: the better
    if H01 * H01 + ea1 * ea1 >= eb0 * eb0 + H01 * H01:  # conditioned of two forms
        e10, e11 = H01, ea1
    else:
        e10, e11 = eb0, H01
    ne = math.sqrt(e10 * e10 + e11 * e11)
    if ne <= TINY:                                     # H = h I: any basis will do
        e10, e11 = 1.0, 0.0
    else:
        e10, e11 = e10 / ne, e11 / ne
    q1 = e10 * g0 + e11 * g1                           # gamma
    q2 = e10 * g1 - e11 * g0
    gn = math.sqrt(q1 * q1 + q2 * q2)
    a1, a2 = abs(q1), abs(q2)
    lo, hi = a1, gn
    mu = min(max(h1, lo), hi)                          # consistent data: lambda ~ 0
    for _ in range(SECULAR_ITERATIONS):
        m1 = mu if mu > TINY else TINY
        m2 = mu + delta
        m2 = m2 if m2 > TINY else TINY
        r1, r2 = a1 / m1, a2 / m2                      # |v_k(mu)|: no underflow
        p1, p2 = r1 * r1, r2 * r2
        sq = p1 + p2
        sq = sq if sq > TINY else TINY
        rs = 1.0 / math.sqrt(sq)
        psi = rs - 1.0                                 # increasing in mu
        dpsi = (p1 / m1 + p2 / m2) * rs / sq
        if psi < 0.0:
            lo = mu
        if psi > 0.0:
            hi = mu
        new = mu - psi / dpsi if dpsi > 0.0 else mu
        mu = new if lo < new < hi else 0.5 * (lo + hi)
        if not abs(psi) > 1e-9:
            break
    v1 = q1 / mu if mu > TINY else 0.0
    v2 = q2 / max(mu + delta, TINY)
    rest = 1.0 - v1 * v1 - v2 * v2
    two = rest > 1e-12 or (abs(q1) <= 1e-10 * max(gn, TINY) and v2 * v2 < 1.0)
    va1 = v1
    if two:                                            # complete along e1
        va1 = math.sqrt(max(1.0 - v2 * v2, 0.0))
        if q1 < 0.0:
            va1 = -va1
    vb1 = -va1
    va0, va_1 = va1 * e10 - v2 * e11, va1 * e11 + v2 * e10
    vb0, vb_1 = vb1 * e10 - v2 * e11, vb1 * e11 + v2 * e10
    na, nb = math.sqrt(va0 * va0 + va_1 * va_1), math.sqrt(vb0 * vb0 + vb_1 * vb_1)
    if na > TINY:
        va0, va_1 = va0 / na, va_1 / na
    else:
        va0, va_1 = 1.0, 0.0
    if nb > TINY:
        vb0, vb_1 = vb0 / nb, vb_1 / nb
    else:
        vb0, vb_1 = 1.0, 0.0
    margin = 0.0 if two else 4.0 * abs(q1 * v1)
    return va0, va_1, vb0, vb_1, two, margin


@njit(cache=True, error_model='numpy', _nrt=False)
def pose_from_v(i00, i01, i11, n02, n03, n12, n13, h0, h1, v0, v1):
    """Back-substitute ``t = Ntt^-1 (ht - Ntv v)``; return the pose ``(x, y, phi)``."""
    a0 = h0 - (n02 * v0 + n03 * v1)
    a1 = h1 - (n12 * v0 + n13 * v1)
    return i00 * a0 + i01 * a1, i01 * a0 + i11 * a1, math.atan2(v1, v0)


@njit(cache=True, error_model='numpy', _nrt=False)
def circle_cost(H00, H01, H11, g0, g1, c0, v0, v1):
    """Reduced cost ``C(v) = v^T H v - 2 g^T v + c0``."""
    return H00 * v0 * v0 + 2.0 * H01 * v0 * v1 + H11 * v1 * v1 - 2.0 * (g0 * v0 + g1 * v1) + c0
