r"""
The paper's non-fusion methods, one row each, and the evaluation of a non-fusion row.

``'angles'`` (Sect. 4)
    Unweighted least squares of Eq. (4b), ``u_perp,i^T (b_i - Q p'_i - t) = 0``,
    solved exactly on the unit circle (:func:`.loop_closure.minimise_on_circle`);
    where two poses fit equally (three angles: two exact solutions, or the hard
    case) the guess picks the nearer, else the one with every measured cable
    in front of its anchor, then the smaller ``|phi|``.
``'three_components'`` (Sect. 5.1)
    Both loop-closure components of the first cable with a length and an
    angle, the better conditioned component of the second: closed form, two
    candidates, the unused component (or the guess) picks.
``'paper'`` (Sect. 5.2, Eq. 10b sign fixed)
    Propagation-of-variance weighted loop closure in ``T = tan(phi/2)``: the
    quartic ``(1 + T^2)^2 C(v(T))``, the real roots of its cubic derivative in
    closed form, the one of least cost kept (docs/math.md).

Covariances: first-order (sandwich) ``A^-1 Fx^T Fz S_z Fz^T Fx A^-1`` with
``A = Fx^T Fx`` for ``'angles'`` and ``'three_components'``; the inverse Fisher
information of the used measurements at the pose for ``'paper'``.

Every method is one row function; :func:`solve_serial` (a single solve, no
thread start) and :func:`solve_parallel` (``prange`` over blocks of rows) call the same
:func:`solve_row`, so a batch row equals the single solve bit for bit.
"""

import math

from numba import njit, prange
import numpy as np

from .lane import output_key
from .lengths import solve_lengths_row
from .linalg import chol3, inverse3, wrap
from .loop_closure import minimise_on_circle, pose_from_v, reduce_weighted
from .newton import evaluate

__all__ = ['ANGLES', 'THREE_COMPONENTS', 'PAPER', 'LENGTHS', 'METHOD_CODES', 'solve', 'solve_row',
           'solve_serial', 'solve_parallel', 'solve_one', 'pack', 'finish_row',
           'half_angle_minimiser', 'warmup']

ANGLES, THREE_COMPONENTS, PAPER, LENGTHS = 0, 1, 2, 3
#: method name -> code of :func:`solve_serial` / :func:`solve_parallel`
METHOD_CODES = {'angles': ANGLES, 'three_components': THREE_COMPONENTS, 'paper': PAPER,
                'lengths': LENGTHS}
_BLOCK = 256               # rows per prange iteration (one scratch array each)


# --------------------------------------------------------------- candidates
@njit(cache=True, error_model='numpy')
def _nearest(x0, y0, p0, x1, y1, p1, guess):
    """Index (0 or 1) of the candidate pose nearer the guess (0.5 m per rad); ties: 0."""
    d0 = (x0 - guess[0]) ** 2 + (y0 - guess[1]) ** 2 + (0.5 * wrap(p0 - guess[2])) ** 2
    d1 = (x1 - guess[0]) ** 2 + (y1 - guess[1]) ** 2 + (0.5 * wrap(p1 - guess[2])) ** 2
    if not math.isfinite(d0):
        d0 = math.inf
    if not math.isfinite(d1):
        d1 = math.inf
    return 1 if d1 < d0 else 0


@njit(cache=True, error_model='numpy')
def _argmin2(a, b):
    """``np.argmin((a, b))``: the first NaN, else the first minimum."""
    if a != a:
        return 0
    if b != b:
        return 1
    return 1 if b < a else 0


@njit(cache=True, error_model='numpy')
def _behind(anchors, attachments, cos_t, sin_t, ma, x, y, phi):
    """Measured cables whose platform point lies behind the anchor, ``u_i^T (P_i - b_i) <= 0``."""
    c, s = math.cos(phi), math.sin(phi)
    count = 0
    for i in range(anchors.shape[0]):
        if ma[i]:
            px, py = attachments[i, 0], attachments[i, 1]
            dx = x + c * px - s * py - anchors[i, 0]
            dy = y + s * px + c * py - anchors[i, 1]
            if cos_t[i] * dx + sin_t[i] * dy <= 0.0:
                count += 1
    return count


# ------------------------------------------------------------------ sandwich
@njit(cache=True, error_model='numpy')
def _sandwich(a0, a1, a2, a3, a4, a5, m0, m1, m2, m3, m4, m5, cov):
    """
    ``cov = A^-1 M A^-1`` (not symmetrised) into (3, 3) ``cov``; False where A is singular.

    ``a*``, ``m*``: upper entries (00 01 02 11 12 22) of ``A = Fx^T Fx`` and of
    ``M = Fx^T Fz S_z Fz^T Fx``.  No array is allocated.
    """
    f = chol3(a0, a1, a2, a3, a4, a5)
    if not f[0]:
        return False
    i00, i01, i02, i11, i12, i22 = inverse3(f[1], f[2], f[3], f[4], f[5], f[6])
    t00 = i00 * m0 + i01 * m1 + i02 * m2               # (A^-1 M) A^-1, as numpy's product
    t01 = i00 * m1 + i01 * m3 + i02 * m4
    t02 = i00 * m2 + i01 * m4 + i02 * m5
    t10 = i01 * m0 + i11 * m1 + i12 * m2
    t11 = i01 * m1 + i11 * m3 + i12 * m4
    t12 = i01 * m2 + i11 * m4 + i12 * m5
    t20 = i02 * m0 + i12 * m1 + i22 * m2
    t21 = i02 * m1 + i12 * m3 + i22 * m4
    t22 = i02 * m2 + i12 * m4 + i22 * m5
    cov[0, 0] = t00 * i00 + t01 * i01 + t02 * i02
    cov[0, 1] = t00 * i01 + t01 * i11 + t02 * i12
    cov[0, 2] = t00 * i02 + t01 * i12 + t02 * i22
    cov[1, 0] = t10 * i00 + t11 * i01 + t12 * i02
    cov[1, 1] = t10 * i01 + t11 * i11 + t12 * i12
    cov[1, 2] = t10 * i02 + t11 * i12 + t12 * i22
    cov[2, 0] = t20 * i00 + t21 * i01 + t22 * i02
    cov[2, 1] = t20 * i01 + t21 * i11 + t22 * i12
    cov[2, 2] = t20 * i02 + t21 * i12 + t22 * i22
    return True


# -------------------------------------------------------------------- methods
@njit(cache=True, error_model='numpy')
def angles_row(anchors, attachments, L, cos_t, sin_t, ma, st, guess, use_guess,
               pose, cov, used_l, used_a, work):
    """
    Sect. 4 on one row; writes the pose, the sandwich covariance and the used flags.

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) [m]
    L : ndarray, shape (n,) [m]
        Not read (the angles method uses no lengths).
    cos_t, sin_t : ndarray, shape (n,)
        Cosine and sine of the measured angles.
    ma : ndarray of bool, shape (n,)
        Angle present.
    st : ndarray, shape (n,) [rad]
        Angle standard deviations.
    guess : ndarray, shape (3,) [m, m, rad]
        Read where ``use_guess``.
    use_guess : bool
    pose : ndarray, shape (3,) [m, m, rad], output
    cov : ndarray, shape (3, 3), output
    used_l, used_a : ndarray of bool, shape (n,), output
    work : ndarray, shape (>= 2, n), scratch

    Returns
    -------
    bool
        ``ok``: determined (>= 3 angles, ``t`` eliminable) and ``A = Fx^T Fx``
        positive definite.

    """
    n = anchors.shape[0]
    zero, ones = work[0], work[1]
    for i in range(n):
        zero[i] = 0.0
        ones[i] = 1.0 if ma[i] else 0.0
        used_l[i] = False
        used_a[i] = ma[i]
    red = reduce_weighted(anchors, attachments, L, cos_t, sin_t, zero, ones)
    ok, rows = red[0], red[1]
    va0, va1, vb0, vb1, two, _ = minimise_on_circle(red[2], red[3], red[4], red[5], red[6])
    xa, ya, pa = pose_from_v(red[8], red[9], red[10], red[11], red[12], red[13], red[14],
                             red[15], red[16], va0, va1)
    xb, yb, pb = pose_from_v(red[8], red[9], red[10], red[11], red[12], red[13], red[14],
                             red[15], red[16], vb0, vb1)
    pick = 0
    if two or rows == 3:           # two exact / equal minima: the guess, else in front
        if use_guess:
            pick = _nearest(xa, ya, pa, xb, yb, pb, guess)
        else:
            pick = _argmin2(
                _behind(anchors, attachments, cos_t, sin_t, ma, xa, ya, pa) * 10.0
                + abs(wrap(pa)),
                _behind(anchors, attachments, cos_t, sin_t, ma, xb, yb, pb) * 10.0
                + abs(wrap(pb)))
    if pick == 1:
        xa, ya, pa = xb, yb, pb
    pose[0], pose[1], pose[2] = xa, ya, pa
    if not (ok and rows >= 3):
        return False
    # f_i = u_perp^T (b_i - Q p'_i - t): df/dx = -u_perp^T [I, E Q p'],
    # df_i/dtheta_i = -u_i^T (b_i - Q p'_i - t) = u_i^T (P_i - b_i)
    c, s = math.cos(pa), math.sin(pa)
    a0 = a1 = a2 = a3 = a4 = a5 = 0.0                 # A = sum f f^T
    m0 = m1 = m2 = m3 = m4 = m5 = 0.0                 # M = sum s_theta^2 (df/dtheta)^2 f f^T
    for i in range(n):
        if ma[i]:
            ux, uy = cos_t[i], sin_t[i]
            px, py = attachments[i, 0], attachments[i, 1]
            qx, qy = c * px - s * py, s * px + c * py
            f0, f1, f2 = uy, -ux, -(uy * qy + ux * qx)
            fz = ux * (xa + qx - anchors[i, 0]) + uy * (ya + qy - anchors[i, 1])
            w = st[i] * st[i] * fz * fz
            a0 += f0 * f0
            a1 += f0 * f1
            a2 += f0 * f2
            a3 += f1 * f1
            a4 += f1 * f2
            a5 += f2 * f2
            m0 += w * f0 * f0
            m1 += w * f0 * f1
            m2 += w * f0 * f2
            m3 += w * f1 * f1
            m4 += w * f1 * f2
            m5 += w * f2 * f2
    return _sandwich(a0, a1, a2, a3, a4, a5, m0, m1, m2, m3, m4, m5, cov)


@njit(cache=True, error_model='numpy')
def three_components_row(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, guess,
                         use_guess, pose, cov, used_l, used_a):
    """
    Sect. 5.1 on one row; writes the pose, the sandwich covariance and the used flags.

    Cable ``i`` is the first with a length and an angle, ``j`` the second.
    ``w = b_j - b_i + rho_j u_j - rho_i u_i = Q(phi) (p'_j - p'_i)``; its better
    conditioned component gives ``phi = base +- spread``, the other component
    (or the guess) picks, and ``t`` follows from cable ``i``.

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) [m]
    L : ndarray, shape (n,) [m]
    cos_t, sin_t : ndarray, shape (n,)
    ml, ma : ndarray of bool, shape (n,)
    sl, st : ndarray, shape (n,) [m], [rad]
    guess : ndarray, shape (3,) [m, m, rad]
    use_guess : bool
    pose : ndarray, shape (3,) [m, m, rad], output
    cov : ndarray, shape (3, 3), output
    used_l, used_a : ndarray of bool, shape (n,), output

    Returns
    -------
    bool
        ``ok``: two cables with both measurements, ``p'_i != p'_j`` and the
        sandwich's ``A`` positive definite.

    """
    n = anchors.shape[0]
    i = j = -1
    for k in range(n):
        used_l[k] = used_a[k] = False
        if ml[k] and ma[k]:
            if i < 0:
                i = k
            elif j < 0:
                j = k
    pose[0] = pose[1] = pose[2] = math.nan
    if j < 0:
        return False
    used_l[i] = used_a[i] = used_l[j] = used_a[j] = True
    uix, uiy, ujx, ujy = cos_t[i], sin_t[i], cos_t[j], sin_t[j]
    w0 = anchors[j, 0] - anchors[i, 0] + L[j] * ujx - L[i] * uix
    w1 = anchors[j, 1] - anchors[i, 1] + L[j] * ujy - L[i] * uiy
    dpx = attachments[j, 0] - attachments[i, 0]
    dpy = attachments[j, 1] - attachments[i, 1]
    R = math.hypot(dpx, dpy)
    Rs = R if R > 0.0 else 1.0
    r0, r1 = w0 / Rs, w1 / Rs
    k = 1 if abs(r1) < abs(r0) else 0                  # better conditioned component
    # component x: dpx c - dpy s = w_x ; component y: dpy c + dpx s = w_y
    if k == 0:
        base, ratio, w_other = math.atan2(-dpy, dpx), r0, w1
    else:
        base, ratio, w_other = math.atan2(dpx, dpy), r1, w0
    spread = math.acos(min(max(ratio, -1.0), 1.0))
    c0, s0 = math.cos(base + spread), math.sin(base + spread)
    c1, s1 = math.cos(base - spread), math.sin(base - spread)
    pix, piy = attachments[i, 0], attachments[i, 1]
    qx0, qy0, qx1, qy1 = c0 * pix - s0 * piy, s0 * pix + c0 * piy, c1 * pix - s1 * piy, \
        s1 * pix + c1 * piy
    # t from cable i (Eq. 2); the unused component decides, unless there is a guess
    x0, y0 = anchors[i, 0] + L[i] * uix - qx0, anchors[i, 1] + L[i] * uiy - qy0
    x1, y1 = anchors[i, 0] + L[i] * uix - qx1, anchors[i, 1] + L[i] * uiy - qy1
    if use_guess:
        best = _nearest(x0, y0, base + spread, x1, y1, base - spread, guess)
    elif k == 0:
        best = _argmin2(abs(dpy * c0 + dpx * s0 - w_other), abs(dpy * c1 + dpx * s1 - w_other))
    else:
        best = _argmin2(abs(dpx * c0 - dpy * s0 - w_other), abs(dpx * c1 - dpy * s1 - w_other))
    if best == 0:
        x, y, phi = x0, y0, wrap(base + spread)
    else:
        x, y, phi = x1, y1, wrap(base - spread)
    pose[0], pose[1], pose[2] = x, y, phi
    if not R > 1e-9:
        return False
    # F = [r_i (2); (r_j)_k] = 0, r = b + rho u - Q p' - t: dr/dt = -I,
    # dr/dphi = -E Q p' = (qy, -qx), dr/drho = u, dr/dtheta = rho u_perp.
    # Rows of Fx: (-1, 0, q_iy), (0, -1, -q_ix), cable j's component k.
    qix, qiy, qjx, qjy = _rotated(attachments[i, 0], attachments[i, 1], attachments[j, 0],
                                  attachments[j, 1], phi)
    f20, f21, f22 = (-1.0, 0.0, qjy) if k == 0 else (0.0, -1.0, -qjx)
    a0, a1, a2 = 1.0 + f20 * f20, f20 * f21, -qiy + f20 * f22     # A = Fx^T Fx
    a3, a4, a5 = 1.0 + f21 * f21, qix + f21 * f22, qiy * qiy + qix * qix + f22 * f22
    # columns of B = Fx^T Fz: rho_i, theta_i (rows 0, 1), rho_j, theta_j (row 2)
    zj_rho = ujx if k == 0 else ujy
    zj_theta = -L[j] * ujy if k == 0 else L[j] * ujx
    m0 = m1 = m2 = m3 = m4 = m5 = 0.0
    for z in range(4):
        if z < 2:
            z0, z1 = (uix, uiy) if z == 0 else (-L[i] * uiy, L[i] * uix)
            b0, b1, b2 = -z0, -z1, qiy * z0 - qix * z1
            var = sl[i] * sl[i] if z == 0 else st[i] * st[i]
        else:
            z2 = zj_rho if z == 2 else zj_theta
            b0, b1, b2 = f20 * z2, f21 * z2, f22 * z2
            var = sl[j] * sl[j] if z == 2 else st[j] * st[j]
        m0 += var * b0 * b0
        m1 += var * b0 * b1
        m2 += var * b0 * b2
        m3 += var * b1 * b1
        m4 += var * b1 * b2
        m5 += var * b2 * b2
    return _sandwich(a0, a1, a2, a3, a4, a5, m0, m1, m2, m3, m4, m5, cov)


@njit(cache=True, error_model='numpy')
def _rotated(pix, piy, pjx, pjy, phi):
    """``Q(phi) p'_i`` and ``Q(phi) p'_j``."""
    c, s = math.cos(phi), math.sin(phi)
    return c * pix - s * piy, s * pix + c * piy, c * pjx - s * pjy, s * pjx + c * pjy


@njit(cache=True, error_model='numpy')
def _cubic_value(a, b, c, d, t):
    return ((a * t + b) * t + c) * t + d


@njit(cache=True, error_model='numpy')
def _polish(a, b, c, d, t):
    """Newton steps on the cubic from a closed-form root; keep the best residual."""
    best, fb = t, abs(_cubic_value(a, b, c, d, t))
    for _ in range(3):
        df = (3.0 * a * t + 2.0 * b) * t + c
        if not (df != 0.0 and fb > 0.0):
            break
        t = t - _cubic_value(a, b, c, d, t) / df
        f = abs(_cubic_value(a, b, c, d, t))
        if not f < fb:
            break
        best, fb = t, f
    return best


@njit(cache=True, error_model='numpy')
def _cbrt(x):
    return math.copysign(abs(x) ** (1.0 / 3.0), x)


@njit(cache=True, error_model='numpy')
def half_angle_minimiser(H00, H01, H11, g0, g1, c0):
    r"""
    Sect. 5.2: ``T = tan(phi/2)`` minimising ``K(T) = (1 + T^2)^2 C(v(T))``; NaN if none.

    .. math::
        K(T) = q^T H q - 2 (1 + T^2) g^T q + c_0 (1 + T^2)^2,
        \qquad q = (1 - T^2, 2 T),

    a quartic with leading coefficient ``C(-1, 0) >= 0``.  The real roots of
    ``K'`` (a cubic: trigonometric form for three real roots, Cardano for one,
    each polished by Newton steps) are the candidates; the one of least ``K``
    is kept.  A near-double pair of roots (which an eigenvalue solver may call
    real) is a local maximum and a shallow minimum beside it, never the least.
    """
    k4 = H00 + 2.0 * g0 + c0
    k3 = -4.0 * H01 - 4.0 * g1
    k2 = -2.0 * H00 + 4.0 * H11 + 2.0 * c0
    k1 = 4.0 * H01 - 4.0 * g1
    k0 = H00 - 2.0 * g0 + c0
    a, b, c, d = 4.0 * k4, 3.0 * k3, 2.0 * k2, k1
    if not abs(a) > 0.0:
        return math.nan
    B, C, D = b / a, c / a, d / a
    p = C - B * B / 3.0                                # t^3 + p t + q, T = t - B/3
    q = 2.0 * B * B * B / 27.0 - B * C / 3.0 + D
    disc = 0.25 * q * q + p * p * p / 27.0
    count = 1
    if disc > 0.0 or p >= 0.0:                         # one real root (Cardano)
        A = -math.copysign(_cbrt(0.5 * abs(q) + math.sqrt(max(disc, 0.0))), q)
        r0 = (A - p / (3.0 * A) if A != 0.0 else 0.0) - B / 3.0
        r1 = r2 = r0
    else:                                              # three real roots
        r = 2.0 * math.sqrt(-p / 3.0)
        th = math.acos(min(max(3.0 * q / (p * r), -1.0), 1.0)) / 3.0
        r0 = r * math.cos(th) - B / 3.0
        r1 = r * math.cos(th - 2.0 * math.pi / 3.0) - B / 3.0
        r2 = r * math.cos(th - 4.0 * math.pi / 3.0) - B / 3.0
        count = 3
    best, cost = math.nan, math.inf
    for k in range(count):
        t = _polish(a, b, c, d, r0 if k == 0 else (r1 if k == 1 else r2))
        K = (((k4 * t + k3) * t + k2) * t + k1) * t + k0
        if K < cost:
            best, cost = t, K
    return best


@njit(cache=True, error_model='numpy')
def paper_row(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, pose, used_l, used_a,
              work):
    """
    Sect. 5.2 on one row; writes the pose and the used flags (cables with both readings).

    Weights (squared) per cable with both readings: ``1 / s_rho^2`` along ``u``,
    ``1 / (rho s_theta)^2`` along ``u_perp`` (propagation of variance; the
    paper's common ``(1 + T^2)^2`` factor does not move the minimiser).
    Arguments as :func:`three_components_row`; ``work`` (>= 2, n) scratch.

    Returns
    -------
    bool
        ``ok``: ``t`` eliminable, >= 4 scalar rows, a finite ``T``.  The
        covariance is the inverse information (:func:`finish_row`).

    """
    n = anchors.shape[0]
    a_along, a_perp = work[0], work[1]
    for i in range(n):
        both = ml[i] and ma[i]
        used_l[i] = used_a[i] = both
        if both:
            wa, wp = 1.0 / sl[i], 1.0 / (L[i] * st[i])
            a_along[i], a_perp[i] = wa * wa, wp * wp
        else:
            a_along[i] = a_perp[i] = 0.0
    red = reduce_weighted(anchors, attachments, L, cos_t, sin_t, a_along, a_perp)
    T = half_angle_minimiser(red[2], red[3], red[4], red[5], red[6], red[7])
    den = 1.0 + T * T
    v0, v1 = (1.0 - T * T) / den, 2.0 * T / den        # Eq. (9)
    x, y, phi = pose_from_v(red[8], red[9], red[10], red[11], red[12], red[13], red[14],
                            red[15], red[16], v0, v1)
    pose[0], pose[1], pose[2] = x, y, phi
    return red[0] and red[1] >= 4 and math.isfinite(T)


# ---------------------------------------------------------------- evaluation
@njit(cache=True, error_model='numpy')
def finish_row(anchors, attachments, L, cos_t, sin_t, sl, st, ok, has_cov, singular_ok,
               pose, cov, used_l, used_a, work):
    """
    Finish a non-fusion row from its method's pose: chi2, information, validity.

    In place on one row (as ``_estimate`` does for every non-fusion method):
    the chi-square of the used measurements (``used_l``, ``used_a``, weights
    ``1/sigma``) at ``pose`` and the Fisher information ``A`` there (positive
    definite: ``pd``); the covariance is the method's (``has_cov``: read from
    ``cov``) or ``A^-1``.  ``valid = ok & finite pose & finite covariance &
    (pd | singular_ok)``.  Where valid: phi wrapped, the covariance
    symmetrised; elsewhere pose, covariance NaN and the used flags False.

    Parameters
    ----------
    anchors, attachments : ndarray, shape (n, 2) [m]
    L : ndarray, shape (n,) [m]
    cos_t, sin_t : ndarray, shape (n,)
    sl, st : ndarray, shape (n,) [m], [rad]
    ok : bool
        The method's own success flag.
    has_cov : bool
    singular_ok : bool
        Valid without a positive definite information (``'three_components'``).
    pose : ndarray, shape (3,) [m, m, rad], in/out
    cov : ndarray, shape (3, 3), in/out
    used_l, used_a : ndarray of bool, shape (n,), in/out
    work : ndarray, shape (>= 2, n), scratch

    Returns
    -------
    tuple
        ``(valid, chi2, dof)``: chi2 NaN and dof 0 where not valid; dof the
        used measurements minus 3.

    """
    n = anchors.shape[0]
    valid = ok and math.isfinite(pose[0]) and math.isfinite(pose[1]) and math.isfinite(pose[2])
    chi2 = math.nan
    dof = -3
    if valid:
        wl, wa = work[0], work[1]
        for i in range(n):
            wl[i] = 1.0 / sl[i] if used_l[i] else 0.0
            wa[i] = 1.0 / st[i] if used_a[i] else 0.0
            dof += used_l[i] + used_a[i]
        ev = evaluate(anchors, attachments, pose[0], pose[1], pose[2], L, cos_t, sin_t, wl, wa)
        chi2 = ev[0]
        f = chol3(ev[4], ev[5], ev[6], ev[7], ev[8], ev[9])
        valid = f[0] or singular_ok
        if not has_cov and f[0]:
            c = inverse3(f[1], f[2], f[3], f[4], f[5], f[6])
            cov[0, 0], cov[0, 1], cov[0, 2] = c[0], c[1], c[2]
            cov[1, 1], cov[1, 2], cov[2, 2] = c[3], c[4], c[5]
            cov[1, 0], cov[2, 0], cov[2, 1] = c[1], c[2], c[4]
        for r in range(3):
            for q in range(r, 3):
                v = 0.5 * (cov[r, q] + cov[q, r])
                cov[r, q] = cov[q, r] = v
                valid = valid and math.isfinite(v)
    if valid:
        pose[2] = wrap(pose[2])
        return True, chi2, dof
    pose[0] = pose[1] = pose[2] = math.nan
    for r in range(3):
        for q in range(3):
            cov[r, q] = math.nan
    for i in range(n):
        used_l[i] = used_a[i] = False
    return False, math.nan, 0


# -------------------------------------------------------------------- drivers
@njit(cache=True, error_model='numpy')
def solve_row(method, anchors, attachments, L, T, ml, ma, sl, st, guess, has_guess,
              workspace, pose, cov, used_l, used_a, work):
    """
    One row of :func:`solve_serial` / :func:`solve_parallel`; returns ``(valid, chi2, dof)``.

    Arguments are the drivers' rows (``L[k]``, ..., ``used_a[k]``) and ``work``,
    a (4, n) scratch array.
    """
    n = anchors.shape[0]
    cos_t, sin_t = work[2], work[3]
    for i in range(n):
        if ma[i]:
            cos_t[i], sin_t[i] = math.cos(T[i]), math.sin(T[i])
        else:
            cos_t[i], sin_t[i] = 1.0, 0.0                 # (cos, sin of the 0 there)
    use_guess = (has_guess and math.isfinite(guess[0]) and math.isfinite(guess[1])
                 and math.isfinite(guess[2]))
    if method == ANGLES:
        ok = angles_row(anchors, attachments, L, cos_t, sin_t, ma, st, guess, use_guess,
                        pose, cov, used_l, used_a, work)
    elif method == THREE_COMPONENTS:
        ok = three_components_row(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st,
                                  guess, use_guess, pose, cov, used_l, used_a)
    elif method == PAPER:
        ok = paper_row(anchors, attachments, L, cos_t, sin_t, ml, ma, sl, st, pose,
                       used_l, used_a, work)
    elif method == LENGTHS:                  # Sect. 3: the lengths alone (kernels/lengths)
        ok = solve_lengths_row(anchors, attachments, L, ml, sl, guess, use_guess, False,
                               workspace, pose)
        for i in range(n):
            used_l[i] = ml[i] and ok
            used_a[i] = False
    else:
        ok = False
        pose[0] = pose[1] = pose[2] = math.nan
    return finish_row(anchors, attachments, L, cos_t, sin_t, sl, st, ok,
                      method == ANGLES or method == THREE_COMPONENTS,
                      method == THREE_COMPONENTS, pose, cov, used_l, used_a, work)


@njit(cache=True, error_model='numpy')
def solve_serial(method, anchors, attachments, L, T, ml, ma, sl, st, guess, has_guess,
                 workspace, pose, cov, valid, chi2, dof, used_l, used_a):
    """
    Estimate every row with a non-fusion method, one after the other (no threads).

    Parameters
    ----------
    method : int
        :data:`ANGLES`, :data:`THREE_COMPONENTS`, :data:`PAPER` or :data:`LENGTHS` (any other
        code: every row unobservable).
    anchors, attachments : ndarray, shape (n, 2), float64 [m]
        ``b_i`` (base frame), ``p'_i`` (platform frame).
    L : ndarray, shape (N, n), float64 [m]
        Cable lengths, 0 where missing (``ml`` False).
    T : ndarray, shape (N, n), float64 [rad]
        Cable angles (base frame), 0 where missing (``ma`` False); only their
        cosines and sines are used, so wrapping is optional.
    ml, ma : ndarray of bool, shape (N, n)
        Length / angle present (finite and, for lengths, > 0).
    sl, st : ndarray, shape (n,), float64 [m], [rad]
        Per-cable standard deviations, finite and > 0.
    guess : ndarray, shape (N, 3), float64 [m, m, rad]
        Read where ``has_guess`` and finite: picks between two equally good
        solutions (``'angles'``, ``'three_components'``).
    has_guess : ndarray of bool, shape (N,)
    pose : ndarray, shape (N, 3), float64 [m, m, rad], output
        phi in (-pi, pi]; NaN where not valid.
    cov : ndarray, shape (N, 3, 3), float64 [m^2, m^2 rad, rad^2], output
        Symmetric; NaN where not valid.
    valid : ndarray of bool, shape (N,), output
        Status ``'ok'`` where True, else ``'unobservable'``.
    chi2 : ndarray, shape (N,), float64, output
        Chi-square of the used measurements at the pose; NaN where not valid.
    dof : ndarray, shape (N,), int64, output
        Used measurements minus 3; 0 where not valid.
    used_l, used_a : ndarray of bool, shape (N, n), output
        Measurements the estimate is computed from; False where not valid.

    """
    work = np.empty((4, anchors.shape[0]))
    for k in range(L.shape[0]):
        valid[k], chi2[k], dof[k] = solve_row(
            method, anchors, attachments, L[k], T[k], ml[k], ma[k], sl, st, guess[k],
            has_guess[k], workspace, pose[k], cov[k], used_l[k], used_a[k], work)


@njit(parallel=True, cache=True, error_model='numpy')
def solve_parallel(method, anchors, attachments, L, T, ml, ma, sl, st, guess, has_guess,
                   workspace, pose, cov, valid, chi2, dof, used_l, used_a):
    """:func:`solve_serial` with ``prange`` over blocks of rows (same arguments, same results)."""
    N = L.shape[0]
    for b in prange((N + _BLOCK - 1) // _BLOCK):
        work = np.empty((4, anchors.shape[0]))
        for k in range(b * _BLOCK, min(N, (b + 1) * _BLOCK)):
            valid[k], chi2[k], dof[k] = solve_row(
                method, anchors, attachments, L[k], T[k], ml[k], ma[k], sl, st, guess[k],
                has_guess[k], workspace, pose[k], cov[k], used_l[k], used_a[k], work)


def pack(anchors, attachments, sl, st, offset, scale, workspace):
    """
    One read-only-to-be vector for :func:`solve_one` (numpy, not compiled).

    ``[workspace (4,), anchors (2 n,), attachments (2 n,), sl / scale (n,), st (n,),
    offset (n,), scale (n,)]``: ``sl`` the reported lengths' standard
    deviations, ``offset``, ``scale`` map reported lengths to geometric ones.
    """
    n = len(sl)
    W = np.full(4, np.nan) if workspace is None else np.asarray(workspace, float).reshape(4)
    return np.concatenate((W, np.ascontiguousarray(anchors, float).reshape(2 * n),
                           np.ascontiguousarray(attachments, float).reshape(2 * n),
                           np.asarray(sl, float) / scale, np.asarray(st, float),
                           np.broadcast_to(np.asarray(offset, float), (n,)),
                           np.broadcast_to(np.asarray(scale, float), (n,))))


@njit(cache=True, error_model='numpy')
def solve_one(method, K, lengths, angles, guess, o):
    """
    One row of :func:`solve_serial` from the reported measurements (the single call).

    ``K`` is :func:`pack` (read-only); ``lengths``, ``angles`` (n,) reported
    lengths and cable angles (NaN, or a geometric length <= 0: missing),
    ``guess`` (3,) (NaN: none); ``o``, ``(rows, 3)`` with ``3 rows >= 15 +
    2 n``, receives the pose (row 0), the covariance (rows 1 to 3), then
    (flat) valid, chi2, dof and the used lengths and angles (1.0 / 0.0).
    Returns ``(chi2, key)``, ``key`` the :func:`.lane.output_key` of the used
    measurements, valid (status 1) and the dof.
    """
    n = lengths.shape[0]
    W = K[0:4]
    anchors = K[4:4 + 2 * n].reshape((n, 2))
    attachments = K[4 + 2 * n:4 + 4 * n].reshape((n, 2))
    sl = K[4 + 4 * n:4 + 5 * n]
    st = K[4 + 5 * n:4 + 6 * n]
    L = np.empty(n)
    T = np.empty(n)
    flags = np.zeros(4 * n, dtype=np.bool_)
    ml, ma, used_l, used_a = flags[:n], flags[n:2 * n], flags[2 * n:3 * n], flags[3 * n:]
    for i in range(n):
        rho = (lengths[i] - K[4 + 6 * n + i]) / K[4 + 7 * n + i]
        ml[i] = math.isfinite(rho) and rho > 0.0
        L[i] = rho if ml[i] else 0.0
        ma[i] = math.isfinite(angles[i])
        T[i] = angles[i] if ma[i] else 0.0
    g = np.empty(3)
    g[0], g[1], g[2] = guess[0], guess[1], guess[2]
    has_guess = math.isfinite(g[0]) and math.isfinite(g[1]) and math.isfinite(g[2])
    f = o.reshape(o.size)
    work = np.empty((4, n))
    valid, chi2, dof = solve_row(method, anchors, attachments, L, T, ml, ma, sl, st, g,
                                 has_guess, W, o[0], o[1:4], used_l, used_a, work)
    f[12], f[13], f[14] = 1.0 if valid else 0.0, chi2, dof
    for k in range(n):
        f[15 + k] = 1.0 if used_l[k] else 0.0
        f[15 + n + k] = 1.0 if used_a[k] else 0.0
    return chi2, output_key(f, 15, 2 * n, -1, 1 if valid else 0, dof)


def _frozen(a):
    """C-contiguous float64, read-only (the geometry's own arrays pass through)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a


def _plain(a, dtype):
    """C-contiguous ``dtype``, writable (copied only where it is not already)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    return a if a.flags.writeable else a.copy()


def solve(method, anchors, attachments, L, T, ml, ma, sl, st, guess=None, has_guess=None,
          parallel=None, workspace=None):
    """
    Allocate the outputs and run :func:`solve_serial` or :func:`solve_parallel`.

    The inputs are brought to the one signature the drivers are compiled for
    (numba compiles one more per other layout, dtype or writability, ~15 s):
    ``anchors``, ``attachments``, ``sl``, ``st`` C-contiguous float64 and
    read-only (as :class:`Geometry` holds them), everything else
    C-contiguous and writable, the masks bool.

    Parameters
    ----------
    method : str or int
        ``'angles'``, ``'three_components'``, ``'paper'`` or its code.
    anchors, attachments, L, T, ml, ma, sl, st : array_like
        As :func:`solve_serial`.
    guess : array_like, shape (N, 3) [m, m, rad], optional
    has_guess : array_like of bool, shape (N,), optional
        Default: the rows of ``guess`` that are finite.
    parallel : bool, optional
        Default: the parallel driver from 64 rows on.
    workspace : array_like, shape (2, 2) or (4,) [m], optional
        ``((xmin, xmax), (ymin, ymax))``: ``'lengths'`` ranks three-cable
        assembly modes by it without a guess.

    Returns
    -------
    tuple
        ``(pose (N, 3), cov (N, 3, 3), valid (N,), chi2 (N,), dof (N,),
        used_l (N, n), used_a (N, n))``.

    """
    code = METHOD_CODES[method] if isinstance(method, str) else method
    L, T = _plain(L, np.float64), _plain(T, np.float64)
    ml, ma = _plain(ml, np.bool_), _plain(ma, np.bool_)
    N, n = L.shape
    if guess is None:
        guess = np.zeros((N, 3))
        has_guess = np.zeros(N, dtype=np.bool_)
    else:
        guess = _plain(guess, np.float64)
        has_guess = _plain(np.isfinite(guess).all(axis=1) if has_guess is None else has_guess,
                           np.bool_)
    pose = np.empty((N, 3))
    cov = np.empty((N, 3, 3))
    valid = np.empty(N, dtype=np.bool_)
    chi2 = np.empty(N)
    dof = np.empty(N, dtype=np.int64)
    used_l = np.empty((N, n), dtype=np.bool_)
    used_a = np.empty((N, n), dtype=np.bool_)
    run = solve_parallel if (N >= 64 if parallel is None else parallel) else solve_serial
    W = np.full(4, np.nan) if workspace is None else np.asarray(workspace, float).reshape(4)
    run(code, _frozen(anchors), _frozen(attachments), L, T, ml, ma, _frozen(sl), _frozen(st),
        guess, has_guess, _frozen(W), pose, cov, valid, chi2, dof, used_l, used_a)
    return pose, cov, valid, chi2, dof, used_l, used_a


def warmup():
    """
    Compile (first run) or load (cached) both drivers; return the seconds it took.

    One call per method and driver on a small 3-cable problem, with the
    argument types of :func:`solve`.
    """
    import time
    t0 = time.perf_counter()
    anchors = np.array([[0.0, 2.0], [2.0, 2.0], [2.0, 0.0]])
    attachments = np.array([[-0.2, 0.1], [0.2, 0.1], [0.2, -0.1]])
    L = np.array([[1.3, 1.3, 1.2]])
    T = np.array([[-0.8, -2.3, 2.4]])
    ones = np.ones((1, 3), dtype=np.bool_)
    sd = np.full(3, 0.01)
    for code in (ANGLES, THREE_COMPONENTS, PAPER, LENGTHS):
        for parallel in (False, True):
            solve(code, anchors, attachments, L, T, ones, ones, sd, sd, np.zeros((1, 3)),
                  parallel=parallel)
    return time.perf_counter() - t0
