"""
Scalar fast path of the ``'fusion'`` estimator for one measurement set.

The same algorithm as the vectorised path in :mod:`cdpm_fk.core.estimators`
(weighted loop-closure global minimiser, then Gauss-Newton on the raw
residuals, same stopping rule), written with Python floats: for a handful of
cables, interpreter arithmetic is an order of magnitude cheaper than numpy's
per-call dispatch on tiny arrays, which is what a 1 kHz node needs.

It covers the common case only and returns ``None`` for anything else, so the
caller falls back to the vectorised path, which is the reference: angles only
with a guess (the guess is a start too), lengths only without a guess or with
a fit from the guess that fails the chi-square test (the global lengths-only
search), an undetermined or ambiguous loop closure, a non positive definite
information matrix, or any of these in one of the re-solves of fault
exclusion.  A cable with only its angle (two loop-closure passes), lengths
only from a guess that passes the test (the tracking case of a silent angle
topic), and the chi-square test with single-fault exclusion are covered, as in
the vectorised path.  Tests check both paths agree to 1e-10.
"""

import math

from .integrity import chi2_ppf

__all__ = ['fusion_single', 'refine_lengths_only', 'SINGULAR_THREE']

_TWO_PI = 2.0 * math.pi
_JOINED = 'joined'          # _refine: the start ran into the target fit's minimum
SINGULAR_THREE = 'singular three'   # fusion_single: three lengths only, no fit from the guess


def _wrap(a):
    """Wrap to (-pi, pi], the same formula as :func:`cdpm_fk.core.geometry.wrap_angle`."""
    return math.pi - (math.pi - a) % _TWO_PI


def _chol3(a00, a01, a02, a11, a12, a22):
    """Cholesky factor of a 3x3 SPD matrix, same pivot test as the vectorised path."""
    if not a00 > 0.0:
        return None
    l11 = math.sqrt(a00)
    l21, l31 = a01 / l11, a02 / l11
    p22 = a11 - l21 * l21
    if not p22 > 1e-10 * a11:
        return None
    l22 = math.sqrt(p22)
    l32 = (a12 - l31 * l21) / l22
    p33 = a22 - l31 * l31 - l32 * l32
    if not p33 > 1e-10 * a22:
        return None
    return l11, l21, l31, l22, l32, math.sqrt(p33)


def _solve3(chol, b0, b1, b2):
    """Solve ``L L^T d = b`` (forward then back substitution)."""
    l11, l21, l31, l22, l32, l33 = chol
    y1 = b0 / l11
    y2 = (b1 - l21 * y1) / l22
    y3 = (b2 - l31 * y1 - l32 * y2) / l33
    d3 = y3 / l33
    d2 = (y2 - l32 * d3) / l22
    return (y1 - l21 * d2 - l31 * d3) / l11, d2, d3


def _mahalanobis2(chol, a, b):
    """``d^T A d`` for ``d = a - b`` (poses) and the information factor ``A = L L^T``."""
    l11, l21, l31, l22, l32, l33 = chol
    d0, d1, d2 = a[0] - b[0], a[1] - b[1], _wrap(a[2] - b[2])
    e0 = l11 * d0 + l21 * d1 + l31 * d2
    e1 = l22 * d1 + l32 * d2
    e2 = l33 * d2
    return e0 * e0 + e1 * e1 + e2 * e2


def _guess_distance(pose, guess):
    """Distance used to pick the candidate nearest a guess (as ``_pick_nearest``)."""
    dphi = _wrap(pose[2] - guess[2])
    return (pose[0] - guess[0]) ** 2 + (pose[1] - guess[1]) ** 2 + (0.5 * dphi) ** 2


def _constants(geometry):
    """
    Return the per-geometry lists, cached on the frozen object.

    ``(bx, by, px, py, points, conj_squares)`` with ``points = [(px, py, bx, by)]``
    per cable and ``conj_squares = [(|p|^2, Re conj(p)^2, Im conj(p)^2)]`` of the
    attachments.
    """
    c = geometry.__dict__.get('_fast_constants')
    if c is None:
        bx, by = geometry.anchors[:, 0].tolist(), geometry.anchors[:, 1].tolist()
        px, py = geometry.attachments[:, 0].tolist(), geometry.attachments[:, 1].tolist()
        c = (bx, by, px, py, list(zip(px, py, bx, by)),
             [(x * x + y * y, x * x - y * y, -2.0 * x * y) for x, y in zip(px, py)])
        object.__setattr__(geometry, '_fast_constants', c)
    return c


_WEIGHTS = {}


def _weights(sl, st):
    """``1/sl``, ``1/st`` and their squares, as lists (cached by value: the node's are fixed)."""
    key = (tuple(sl), tuple(st))
    w = _WEIGHTS.get(key)
    if w is None:
        if len(_WEIGHTS) > 64:
            _WEIGHTS.clear()
        wl, wa = [1.0 / v for v in sl], [1.0 / v for v in st]
        w = _WEIGHTS[key] = (wl, wa, [v * v for v in wl], [v * v for v in wa])
    return w


def _refine(x, y, phi, cables, sum_al, rel_tol, abs_tol, max_iter, target=None, join=0.01,
            newton_tol=None, contraction=1e-2, well_posed=1e-6, why=None):
    r"""
    Newton / Gauss-Newton on the raw residuals from one start (as ``_gauss_newton``).

    ``cables`` holds one tuple per cable, ``(px, py, bx, by, L, cos T, sin T, w_l,
    w_a, w_l^2, w_a^2)`` with the weights ``1/sigma`` (0, and L = cos T = sin T = 0,
    where a measurement is missing); ``sum_al`` is the sum of the ``w_l^2``.
    Returns ``((x, y, phi), chi2, cholesky factor of the information)`` or None;
    the information is that of the last evaluation, before the last (small)
    step, and chi2 the quadratic model's at the returned pose, as in the
    vectorised path.  A full Newton step at most ``contraction`` times the one
    before it, with the information's Cholesky pivots above ``well_posed`` of
    their diagonal, stops at ``newton_tol`` (default ``rel_tol``), any other
    step at ``rel_tol``.  With ``target``, a fit
    ``(pose, chi2, chol)`` found already, it returns ``_JOINED`` as soon as a
    step lands within ``join`` (``d^T A d``) of the target's pose.  A list
    ``why`` gets ``'singular'`` appended where None comes from a singular
    information after the first evaluation (where the vectorised path stops
    the row with ``pd = False``), ``'iterations'`` where it runs out of them.

    Per cable, with ``w = j_rho = (u, u_perp . E q)`` and ``v = rho j_theta =
    (u_perp, u . q)``, the information is ``a w w^T + b v v^T`` (``a = w_l^2``,
    ``b = w_a^2 / rho^2``) and the Hessian of chi2 / 2 (the terms of
    ``estimators._newton_terms`` regrouped)

    .. math::
        a w w^T + (b - f_l/\rho) v v^T + (f_a/\rho) (v w^T + w v^T)
        + (f_l\, u \cdot q - f_a\, j_\rho{}_\phi) e_\phi e_\phi^T

    (``f_l``, ``f_a`` the residuals over the variances, the angle one over rho
    too).  The xy blocks of ``w w^T`` and ``v v^T`` add up to the identity, so
    the 11 entries come from the 00 entries and the traces.
    """
    chi2_ref = math.inf
    xp = yp = pp = dxp = dyp = dpp = 0.0
    halvings = 0
    info = False           # the first evaluation skips the information (rarely final)
    step_prev = 0.0        # the last step's dx^T H dx (0: none yet)
    for _ in range(max_iter):
        c, s = math.cos(phi), math.sin(phi)
        A00 = A01 = A02 = A12 = A22 = Btr = 0.0
        H00 = H01 = H02 = H12 = H22 = Ctr = 0.0
        b0 = b1 = b2 = chi2 = 0.0
        for pxi, pyi, bxi, byi, Li, cTi, sTi, wli, wai, ali, aai in cables:
            qx = c * pxi - s * pyi
            qy = s * pxi + c * pyi
            dx = x + qx - bxi
            dy = y + qy - byi
            rho = math.sqrt(dx * dx + dy * dy)
            ir = 1.0 / rho
            ux, uy = dx * ir, dy * ir
            jr = uy * qx - ux * qy                  # d rho / d phi
            jt = ux * qx + uy * qy                  # rho d theta / d phi = u . q
            el = (Li - rho) * wli
            # wrap(theta_meas - theta): the angle from u to u_meas
            ea = math.atan2(sTi * ux - cTi * uy, cTi * ux + sTi * uy) * wai
            chi2 += el * el + ea * ea
            fl = el * wli
            fa = ea * wai * ir
            b0 += fl * ux - fa * uy
            b1 += fl * uy + fa * ux
            b2 += fl * jr + fa * jt
            be = aai * ir * ir
            ka = fa * ir
            c1 = be - fl * ir
            uxx, uxy = ux * ux, ux * uy
            e = ali - c1
            H00 += c1 + e * uxx - 2.0 * ka * uxy
            H01 += e * uxy + ka * (2.0 * uxx - 1.0)
            Ctr += c1
            aj = ali * jr
            if info:
                d = ali - be
                A00 += be + d * uxx
                A01 += d * uxy
                Btr += be
                bj = be * jt
                A02 += aj * ux - bj * uy
                A12 += aj * uy + bj * ux
                A22 += aj * jr + bj * jt
            aj += ka * jt
            bj = c1 * jt + ka * jr
            H02 += aj * ux - bj * uy
            H12 += aj * uy + bj * ux
            H22 += aj * jr + bj * jt + fl * jt - fa * jr
        if chi2 > chi2_ref * (1.0 + 1e-9) + 1e-20 and halvings < 30:
            halvings += 1                        # cost went up: halve the previous step
            step_prev = 0.0                      # (no quadratic regime there)
            f = 0.5 ** halvings
            x, y, phi = xp + dxp * f, yp + dyp * f, _wrap(pp + dpp * f)
            continue
        fisher = _chol3(A00, A01, A02, sum_al + Btr - A00, A12, A22) if info else False
        if fisher is None:
            if why is not None:
                why.append('singular')
            return None
        # Newton step on the full Hessian: _chol3 and _solve3 inline (the hot path),
        # Gauss-Newton on the information where the Hessian is not PD
        newton = False
        H11 = sum_al + Ctr - H00
        if H00 > 0.0:
            l11 = math.sqrt(H00)
            l21, l31 = H01 / l11, H02 / l11
            p22 = H11 - l21 * l21
            if p22 > 1e-10 * H11:
                l22 = math.sqrt(p22)
                l32 = (H12 - l31 * l21) / l22
                p33 = H22 - l31 * l31 - l32 * l32
                if p33 > 1e-10 * H22:
                    l33 = math.sqrt(p33)
                    y1 = b0 / l11
                    y2 = (b1 - l21 * y1) / l22
                    d3 = (b2 - l31 * y1 - l32 * y2) / l33 / l33
                    d2 = (y2 - l32 * d3) / l22
                    d1 = (y1 - l21 * d2 - l31 * d3) / l11
                    newton = True
        if not newton:
            if fisher is False:
                fisher = _information(x, y, phi, cables, sum_al)
                if fisher is None:
                    return None
            d1, d2, d3 = _solve3(fisher, b0, b1, b2)
        step = d1 * b0 + d2 * b1 + d3 * b2
        xp, yp, pp, dxp, dyp, dpp, halvings = x, y, phi, d1, d2, d3, 0
        x, y, phi = x + d1, y + d2, math.pi - (math.pi - (phi + d3)) % _TWO_PI   # _wrap
        if target is not None and _mahalanobis2(target[2], (x, y, phi), target[0]) <= join:
            return _JOINED
        quad = newton and newton_tol is not None and step <= contraction * step_prev \
            and fisher and fisher[3] ** 2 > well_posed * (sum_al + Btr - A00) \
            and fisher[5] ** 2 > well_posed * A22
        step_prev = step
        if step <= (newton_tol if quad else rel_tol) * chi2 + abs_tol:
            if fisher is False:                # converged at the first evaluation
                fisher = _information(xp, yp, pp, cables, sum_al)
                if fisher is None:
                    return None
            return (x, y, phi), chi2 - step, fisher
        chi2_ref = chi2
        info = True
    if why is not None:
        why.append('iterations')
    return None                                # no convergence: let the reference decide


def _information(x, y, phi, cables, sum_al):
    """Cholesky factor of the information at a pose (as in :func:`_refine`), or None."""
    c, s = math.cos(phi), math.sin(phi)
    A00 = A01 = A02 = A12 = A22 = Btr = 0.0
    for pxi, pyi, bxi, byi, _, _, _, _, _, ali, aai in cables:
        qx = c * pxi - s * pyi
        qy = s * pxi + c * pyi
        dx = x + qx - bxi
        dy = y + qy - byi
        ir = 1.0 / math.sqrt(dx * dx + dy * dy)
        ux, uy = dx * ir, dy * ir
        jr = uy * qx - ux * qy
        jt = ux * qx + uy * qy
        be = aai * ir * ir
        d = ali - be
        A00 += be + d * ux * ux
        A01 += d * ux * uy
        Btr += be
        aj, bj = ali * jr, be * jt
        A02 += aj * ux - bj * uy
        A12 += aj * uy + bj * ux
        A22 += aj * jr + bj * jt
    return _chol3(A00, A01, A02, sum_al + Btr - A00, A12, A22)


def _loop_closure(cables, rho_w, pc, mirror_margin, newton_iterations, first_pass=False):
    r"""
    Start poses from the weighted loop closure (as ``estimators._loop_closure_init``).

    ``cables`` as for :func:`_refine`; ``rho_w`` holds the range each angle's
    u_perp row is weighted with (the length, or for an angle-only cable an
    estimate); ``pc`` the per-cable ``(|p|^2, Re, Im of conj(p)^2)`` of the
    attachment ``p = px + i py``.  Returns ``[(x, y, phi)]``, with the mirror
    candidate second where the loop closure barely prefers its minimum (not on
    a first pass), or None where the vectorised path must decide.

    The normal equations of ``z = (t, v)`` are summed in complex form: the rows
    of cable i are ``r = (u, conj(p) u)`` and ``i r`` (weights ``a = 1/s_rho^2``
    and ``b = 1/(rho s_theta)^2``), so each 2x2 block of ``N`` is
    ``(a + b)/2`` times a rotation-scaling ``[[Re, Im], [-Im, Re]]`` of
    ``conj(x) y`` plus ``(a - b)/2`` times a reflection ``[[Re, Im], [Im, -Re]]``
    of ``x y`` (``x, y`` in ``u, conj(p) u``), and the right-hand side is
    ``omega = u (a (u . b + rho) + i b (u_perp . b))`` and ``conj(p) omega``.
    """
    # -- 1. weighted loop-closure normal equations, z = (tx, ty, c, s) ------------
    sA = sDr = sDi = tAr = tAi = tDr = tDi = vA = vDr = vDi = h0 = h1 = h2 = h3 = 0.0
    rows = 0
    for (pxi, pyi, bxi, byi, rho, c, s, wli, wai, ali, _), (pp, p2r, p2i), rw in zip(
            cables, pc, rho_w):
        if not wai:
            continue                                  # no angle: no row
        rows += 2 if wli else 1                       # angle only: no u row (ali = 0)
        wb = wai / (rw if rw > 1e-3 else 1e-3)
        wb2 = wb * wb
        As, Ds = ali + wb2, ali - wb2
        dr = Ds * (c * c - s * s)                     # D u^2
        di = Ds * 2.0 * c * s
        sA += As
        sDr += dr
        sDi += di
        tAr += As * pxi                               # A conj(p)
        tAi -= As * pyi
        tDr += pxi * dr + pyi * di                    # D conj(p) u^2
        tDi += pxi * di - pyi * dr
        vA += As * pp                                 # A |p|^2
        vDr += p2r * dr - p2i * di                    # D conj(p)^2 u^2
        vDi += p2r * di + p2i * dr
        a = ali * (c * bxi + s * byi + rho)
        b = wb2 * (c * byi - s * bxi)
        w0, w1 = c * a - s * b, s * a + c * b         # omega
        h0 += w0
        h1 += w1
        h2 += pxi * w0 + pyi * w1                     # conj(p) omega
        h3 += pxi * w1 - pyi * w0
    n00, n11, n01 = 0.5 * (sA + sDr), 0.5 * (sA - sDr), 0.5 * sDi
    n02, n13 = 0.5 * (tAr + tDr), 0.5 * (tAr - tDr)
    n03, n12 = 0.5 * (tAi + tDi), 0.5 * (tDi - tAi)
    n22, n33, n23 = 0.5 * (vA + vDr), 0.5 * (vA - vDr), 0.5 * vDi
    if rows < 4:
        return None
    det = n00 * n11 - n01 * n01
    if not det > 1e-12 * (n00 + n11) ** 2:
        return None
    # -- 2. eliminate t: H = Nvv - Nvt Ntt^-1 Ntv, g = hv - Nvt Ntt^-1 ht ------
    i00, i11, i01 = n11 / det, n00 / det, -n01 / det
    k00 = i00 * n02 + i01 * n12                # K = Ntt^-1 Ntv
    k01 = i00 * n03 + i01 * n13
    k10 = i01 * n02 + i11 * n12
    k11 = i01 * n03 + i11 * n13
    H00 = n22 - (n02 * k00 + n12 * k10)
    H01 = n23 - (n02 * k01 + n12 * k11)
    H11 = n33 - (n03 * k01 + n13 * k11)
    kt0 = i00 * h0 + i01 * h1                  # Ntt^-1 ht
    kt1 = i01 * h0 + i11 * h1
    g0 = h2 - (n02 * kt0 + n12 * kt1)
    g1 = h3 - (n03 * kt0 + n13 * kt1)
    # -- 3. global minimum on the unit circle (secular equation) -------------------
    half_tr, half_diff = 0.5 * (H00 + H11), 0.5 * (H00 - H11)   # eigen-decomposition of H
    r = math.sqrt(half_diff * half_diff + H01 * H01)
    e_h1 = half_tr - r
    delta = 2.0 * r
    ea1, eb0 = e_h1 - H00, e_h1 - H11
    if ea1 * ea1 >= eb0 * eb0:                 # the better conditioned eigenvector
        e0, e1 = H01, ea1
    else:
        e0, e1 = eb0, H01
    ne = math.sqrt(e0 * e0 + e1 * e1)
    if ne <= 1e-300:
        e0, e1 = 1.0, 0.0
    else:
        e0, e1 = e0 / ne, e1 / ne
    q1 = e0 * g0 + e1 * g1                     # gamma in the eigenbasis
    q2 = -e1 * g0 + e0 * g1
    gn = math.sqrt(q1 * q1 + q2 * q2)
    a1, a2 = abs(q1), abs(q2)
    lo, hi = a1, gn
    tiny = 1e-300
    mu = min(max(e_h1, lo), hi)
    for _ in range(newton_iterations):
        m1 = mu if mu > tiny else tiny
        m2 = mu + delta
        m2 = m2 if m2 > tiny else tiny
        r1, r2 = a1 / m1, a2 / m2                  # |v_k(mu)|: no underflow
        p1, p2 = r1 * r1, r2 * r2
        sq = p1 + p2
        sq = sq if sq > tiny else tiny
        rs = 1.0 / math.sqrt(sq)
        psi = rs - 1.0
        dpsi = (p1 / m1 + p2 / m2) * rs / sq
        if psi < 0.0:
            lo = mu
        if psi > 0.0:
            hi = mu
        new = mu - psi / dpsi if dpsi > 0.0 else mu
        mu = new if lo < new < hi else 0.5 * (lo + hi)
        if not abs(psi) > 1e-9:                # (the update just made leaves ~psi^2)
            break
    v1 = q1 / max(mu, tiny) if mu > tiny else 0.0
    v2 = q2 / max(mu + delta, tiny)
    if 1.0 - v1 * v1 - v2 * v2 > 1e-12 or (abs(q1) <= 1e-10 * max(gn, tiny) and v2 * v2 < 1.0):
        return None                            # hard case: two equal minima
    starts = []
    # the global minimiser, and its mirror where the loop closure barely prefers it
    mirror = 4.0 * abs(q1 * v1) < mirror_margin and not first_pass
    for sign in ((1.0, -1.0) if mirror else (1.0,)):
        c_phi = sign * v1 * e0 - v2 * e1
        s_phi = sign * v1 * e1 + v2 * e0
        nv = math.hypot(c_phi, s_phi)
        c_phi, s_phi = c_phi / nv, s_phi / nv
        a0 = h0 - (n02 * c_phi + n03 * s_phi)      # t = Ntt^-1 (ht - Ntv v)
        a1 = h1 - (n12 * c_phi + n13 * s_phi)
        starts.append((i00 * a0 + i01 * a1, i01 * a0 + i11 * a1, math.atan2(s_phi, c_phi)))
    return starts


def fusion_single(geometry, L, T, sl, st, *, rel_tol, abs_tol, max_iter, false_alarm_rate,
                  mirror_margin, newton_tol=None, contraction=1e-2, well_posed=1e-6,
                  guess=None, guess_margin=9.0, same_minimum=1e-6,
                  join=0.01, newton_iterations=60, test=True, same_pose=16.27,
                  explain_margin=9.0):
    """
    Fuse one set of lengths and angles (lists of floats, NaN = missing).

    Parameters
    ----------
    geometry : Geometry
    L, T : list of float, length n [m], [rad]
        Lengths and cable angles; a non-finite value (or a length <= 0) is
        missing.  Angles need not be wrapped (only their cosine and sine are used).
    sl, st : list of float, length n [m], [rad]
        Standard deviations.
    rel_tol, abs_tol, max_iter, false_alarm_rate, mirror_margin, newton_tol, contraction,
    well_posed
        As in the vectorised path (``newton_tol`` None: ``rel_tol`` for every step).
    guess : sequence of 3 float or None
        Initial guess (previous pose): of the global minimiser and its mirror,
        the one nearer the guess wins unless the other fits better by
        ``guess_margin`` in chi-square (as the vectorised path).
    same_minimum : float
        Two fits closer than this (``d^T A d``) are one minimum: the first is kept.
    join : float
        A second start whose iterate comes this close (``d^T A d``) to the first
        fit is stopped: it runs into the same minimum.
    test : bool
        Run the chi-square test and single-fault exclusion (False: return the
        fit itself, ``((pose, chi2, cholesky factor), m, used_l, used_a)``).
    same_pose, explain_margin : float
        As ``_SAME_POSE_CHI2`` and ``_EXPLAIN_MARGIN`` of the vectorised path.

    Returns
    -------
    tuple or None
        ``(values, chi2, m, used_l, used_a, status, excluded)`` with values
        the pose and the covariance's rows, a 12-list, status ``'ok'``,
        ``'excluded'`` (``excluded`` the measurement's index, lengths first) or
        ``'inconsistent'``; ``SINGULAR_THREE`` for three lengths only whose fit
        from the guess is singular (see :func:`_lengths_only`); or None when
        the vectorised path must decide (see the module docstring).

    """
    bx, by, px, py, points, conj_squares = _constants(geometry)
    n = len(bx)
    wl_all, wa_all, al_all, aa_all = _weights(sl, st)
    used_l, used_a, cables = [], [], []
    angle_only = False
    sum_al = 0.0
    m = 0
    for (pxi, pyi, bxi, byi), th, rho, wl, wa, al, aa in zip(
            points, T, L, wl_all, wa_all, al_all, aa_all):
        if th - th == 0.0:                     # finite
            ct, st_ = math.cos(th), math.sin(th)
            used_a.append(True)
            m += 1
        else:
            ct = st_ = wa = aa = 0.0
            used_a.append(False)
        if rho > 0.0 and rho - rho == 0.0:     # finite and > 0
            used_l.append(True)
            sum_al += al
            m += 1
        else:
            rho = wl = al = 0.0
            used_l.append(False)
            angle_only = angle_only or wa != 0.0
        cables.append((pxi, pyi, bxi, byi, rho, ct, st_, wl, wa, al, aa))
    if guess is not None and not any(used_l):
        return None                  # one kind only with a guess: the guess is a start too
    if not any(used_a):
        return _lengths_only(cables, sum_al, m, used_l, used_a, guess, test, false_alarm_rate,
                             rel_tol=rel_tol, abs_tol=abs_tol, max_iter=max_iter,
                             newton_tol=newton_tol, contraction=contraction,
                             well_posed=well_posed)
    rho_w = L
    if angle_only:
        rho_w = list(L)
        # an angle-only cable's u_perp row is weighted with a range: from the guess
        # (or the anchors' spread), then from a first pass (as the vectorised path)
        if guess is not None:
            c, s = math.cos(guess[2]), math.sin(guess[2])
            r0 = [math.hypot(guess[0] + c * px[i] - s * py[i] - bx[i],
                             guess[1] + s * px[i] + c * py[i] - by[i]) for i in range(n)]
        else:
            mx, my = sum(bx) / n, sum(by) / n
            r0 = [math.hypot(bx[i] - mx, by[i] - my) for i in range(n)]
        for i in range(n):
            if used_a[i] and not used_l[i]:
                rho_w[i] = r0[i]
        first = _loop_closure(cables, rho_w, conj_squares, mirror_margin,
                              newton_iterations, first_pass=True)
        if first is None:
            return None
        x, y, phi = first[0]
        c, s = math.cos(phi), math.sin(phi)
        for i in range(n):
            if used_a[i] and not used_l[i]:
                rho_w[i] = math.hypot(x + c * px[i] - s * py[i] - bx[i],
                                      y + s * px[i] + c * py[i] - by[i])
    starts = _loop_closure(cables, rho_w, conj_squares, mirror_margin,
                           newton_iterations)
    if starts is None:
        return None
    best = None
    for x, y, phi in starts:
        fit = _refine(x, y, phi, cables, sum_al, rel_tol, abs_tol, max_iter, target=best,
                      join=join, newton_tol=newton_tol, contraction=contraction,
                      well_posed=well_posed)
        if fit is None:
            return None                        # let the reference decide
        if fit is _JOINED:
            continue
        if best is None:
            best = fit
        elif _mahalanobis2(best[2], best[0], fit[0]) <= same_minimum:
            pass                               # the same minimum twice: keep the first
        elif guess is None:
            if fit[1] < best[1] - 1e-9 * (1.0 + best[1]):
                best = fit
        else:                                  # continuity, as estimators._fusion
            nearer = _guess_distance(fit[0], guess) < _guess_distance(best[0], guess)
            if fit[1] < best[1] + (guess_margin if nearer else -guess_margin):
                best = fit
    (x, y, phi), chi2, fisher = best
    if not test:
        return best, m, used_l, used_a
    dof = m - 3
    if dof >= 1 and chi2 > chi2_ppf(1.0 - false_alarm_rate, dof):
        if dof < 2:                            # detected, nothing to exclude: inflate
            cov = _scaled(_covariance(fisher), chi2 / dof)
            return [x, y, phi, *cov], chi2, m, used_l, used_a, 'inconsistent', None
        return _exclude(geometry, L, T, sl, st, best, m, used_l, used_a, false_alarm_rate,
                        dict(rel_tol=rel_tol, abs_tol=abs_tol, max_iter=max_iter,
                             newton_tol=newton_tol, contraction=contraction,
                             well_posed=well_posed,
                             false_alarm_rate=false_alarm_rate, mirror_margin=mirror_margin,
                             guess=guess, guess_margin=guess_margin, same_minimum=same_minimum,
                             join=join, newton_iterations=newton_iterations, test=False),
                        same_pose, explain_margin)
    return [x, y, phi, *_covariance(fisher)], chi2, m, used_l, used_a, 'ok', None


def _lengths_only(cables, sum_al, m, used_l, used_a, guess, test, false_alarm_rate, **kw):
    """
    Lengths only, tracking: the fit from the guess, as ``estimators._fusion_more_starts``.

    The vectorised path keeps the fit from the guess (the previous pose) when
    it passes the chi-square test at 1e-3 and searches globally otherwise; only
    the first case is covered here, and only with the test passed at
    ``false_alarm_rate`` too (no exclusion).  The caller adds the phi-profile
    growth of the covariance (4 lengths or more).  With three lengths, a
    singular information at the guess or on the way from it (the vectorised
    fit ends with ``pd = False`` there) gives ``SINGULAR_THREE``: the caller
    then checks for an exact assembly mode, without which the estimate is
    unobservable.  None for anything else: no guess, fewer than 3 lengths,
    the global search, a fault, and the re-solves of fault exclusion (``test``
    False).
    """
    if guess is None or m < 3 or not test:
        return None
    why = []
    # the vectorised path checks the information at its first evaluation too
    fit = None if _information(guess[0], guess[1], guess[2], cables, sum_al) is None else \
        _refine(guess[0], guess[1], guess[2], cables, sum_al, why=why, **kw)
    if fit is None:
        return SINGULAR_THREE if m == 3 and why != ['iterations'] else None
    (x, y, phi), chi2, fisher = fit
    dof = m - 3
    if dof >= 1 and (chi2 > chi2_ppf(1.0 - 1e-3, dof)
                     or chi2 > chi2_ppf(1.0 - false_alarm_rate, dof)):
        return None
    return [x, y, phi, *_covariance(fisher)], chi2, m, used_l, used_a, 'ok', None


def refine_lengths_only(geometry, start, L, wl, **kw):
    """
    Fit the lengths only from one start (as ``estimators._gauss_newton`` with no angles).

    ``start`` (3 floats), ``L`` and ``wl`` (n floats each: the lengths, 0 where
    missing, and their weights ``1/sigma``, 0 where missing); ``kw`` the
    tolerances of :func:`_refine`.  Returns ``((x, y, phi), chi2, cholesky
    factor of the information)`` or None (no convergence, a singular
    information, a platform point on an anchor): the caller's vectorised path
    decides then.
    """
    cables, sum_al = [], 0.0
    for (pxi, pyi, bxi, byi), rho, w in zip(_constants(geometry)[4], L, wl):
        cables.append((pxi, pyi, bxi, byi, rho, 0.0, 0.0, w, 0.0, w * w, 0.0))
        sum_al += w * w
    try:
        if _information(start[0], start[1], start[2], cables, sum_al) is None:
            return None                        # (the vectorised path checks the start too)
        fit = _refine(start[0], start[1], start[2], cables, sum_al, **kw)
    except ArithmeticError:
        return None
    return None if fit is _JOINED else fit


def _covariance(fisher):
    """``A^-1 = L^-T L^-1`` from the Cholesky factor, as a 9-list (rows)."""
    l11, l21, l31, l22, l32, l33 = fisher
    i11_, i22_, i33_ = 1.0 / l11, 1.0 / l22, 1.0 / l33
    i21_ = -l21 * i11_ * i22_
    i32_ = -l32 * i22_ * i33_
    i31_ = -(l31 * i11_ + l32 * i21_) * i33_
    C00 = i11_ * i11_ + i21_ * i21_ + i31_ * i31_
    C11 = i22_ * i22_ + i32_ * i32_
    C22 = i33_ * i33_
    C01 = i21_ * i22_ + i31_ * i32_
    C02 = i31_ * i33_
    C12 = i32_ * i33_
    return [C00, C01, C02, C01, C11, C12, C02, C12, C22]


def _scaled(cov, factor):
    f = factor if factor > 1.0 else 1.0
    return [v * f for v in cov]


def _exclude(geometry, L, T, sl, st, best, m, used_l, used_a, false_alarm_rate, kw,
             same_pose, explain_margin):
    """
    Single-fault exclusion, as ``estimators._exclude_single_faults`` for one row.

    Every used, redundant measurement is excluded in turn and the problem solved
    from scratch; returns the result tuple of :func:`fusion_single` (status
    ``'excluded'`` with the measurement's index, lengths first, or
    ``'inconsistent'``), or None where a re-solve needs the vectorised path.
    """
    (x, y, phi), chi2, fisher = best
    bx, by, px, py = _constants(geometry)[:4]
    n = len(bx)
    cov = _covariance(fisher)
    c, s = math.cos(phi), math.sin(phi)
    rows = []                                  # whitened Jacobian rows, lengths then angles
    for i in range(n):
        qx, qy = c * px[i] - s * py[i], s * px[i] + c * py[i]
        dx, dy = x + qx - bx[i], y + qy - by[i]
        rho = math.hypot(dx, dy)
        ux, uy = dx / rho, dy / rho
        w = 1.0 / sl[i] if used_l[i] else 0.0
        rows.append((w * ux, w * uy, w * (uy * qx - ux * qy)))
    for i in range(n):
        qx, qy = c * px[i] - s * py[i], s * px[i] + c * py[i]
        dx, dy = x + qx - bx[i], y + qy - by[i]
        rho = math.hypot(dx, dy)
        ux, uy = dx / rho, dy / rho
        w = 1.0 / (st[i] * rho) if used_a[i] else 0.0
        rows.append((-w * uy, w * ux, w * (uy * qy + ux * qx)))
    fits = [None] * (2 * n)
    chi2s = [math.inf] * (2 * n)
    for k, j in enumerate(rows):
        if not (j[0] or j[1] or j[2]):
            continue                           # unused measurement
        cj = [cov[3 * a] * j[0] + cov[3 * a + 1] * j[1] + cov[3 * a + 2] * j[2]
              for a in range(3)]
        if not 1.0 - (j[0] * cj[0] + j[1] * cj[1] + j[2] * cj[2]) > 1e-6:
            continue                           # not redundant: cannot be tested
        L2, T2 = list(L), list(T)
        if k < n:
            L2[k] = math.nan
        else:
            T2[k - n] = math.nan
        sub = fusion_single(geometry, L2, T2, sl, st, **kw)
        if sub is None:
            return None
        fits[k] = sub
        chi2s[k] = sub[0][1]
    jbest = min(range(2 * n), key=lambda k: (chi2s[k], k))
    if chi2s[jbest] == math.inf:
        return None
    thr2 = chi2_ppf(1.0 - false_alarm_rate, m - 4)
    passing = [c2 <= thr2 for c2 in chi2s]
    (pj, c2j, fj), mj, ulj, uaj = fits[jbest]
    rival = any(passing[k] and _mahalanobis2(fj, fits[k][0][0], pj) > same_pose
                and chi2s[k] <= c2j + explain_margin for k in range(2 * n))
    if passing[jbest] and not rival:
        return [*pj, *_covariance(fj)], c2j, mj, ulj, uaj, 'excluded', jbest
    # no single exclusion explains it: inflate and cover the explanations
    cover = passing if any(passing) else [c2 < math.inf for c2 in chi2s]
    spread = [[0.0] * 3 for _ in range(3)]
    for k in range(2 * n):
        if cover[k]:
            xk = fits[k][0][0]
            d = (xk[0] - x, xk[1] - y, _wrap(xk[2] - phi))
            for a in range(3):
                for b in range(3):
                    spread[a][b] += d[a] * d[b]
    cov = _scaled(cov, chi2 / (m - 3))
    cov = [cov[3 * a + b] + spread[a][b] for a in range(3) for b in range(3)]
    return [x, y, phi, *cov], chi2, m, used_l, used_a, 'inconsistent', None
