"""
Numpy reference of the loop-closure minimisers and the paper's non-fusion methods.

A frozen copy of the vectorised numpy implementation the package had before its
estimators became compiled kernels (``cdpm_fk/core/kernels``).  It is not part
of the package: tests use it as an oracle written apart from the kernels
(another implementation of the same equations, vectorised over rows instead of
one row at a time), so a kernel cannot agree with itself only.
"""

import math

import numpy as np

from cdpm_fk.core.geometry import wrap_angle

# the lengths-only profile's constants and the Newton tolerances of its twin fits
_NEWTON_TOL, _REL_TOL, _ABS_TOL = 1e-6, 1e-12, 1e-20
_CONTRACTION = 1e-2
_WELL_POSED = 1e-6        # ... and where the information's pivots keep this of their diagonal
_MAX_ITER = 60
_SAME_POSE_CHI2 = 16.27   # chi2_3(0.999): two exclusions giving poses this close agree
_PROFILE_K = np.arange(-8.0, 9.0)   # lengths only: profile at phi_hat + k sigma_phi
_PROFILE_ITER = 4
_PROFILE_STEP = np.radians(5.0)     # ... and every 5 deg around the circle beyond that
_PROFILE_FAR = np.arange(_PROFILE_STEP, np.pi, _PROFILE_STEP)
_PROFILE_FAR = np.concatenate([-_PROFILE_FAR[::-1], _PROFILE_FAR])   # offsets around the circle


class LinearSystem:
    """
    Normal equations of a loop-closure least-squares problem, ``t`` eliminated.

    Attributes
    ----------
    H : ndarray, shape (N, 2, 2)
    g : ndarray, shape (N, 2)
    c0 : ndarray, shape (N,)
        Reduced cost ``C(v) = v^T H v - 2 g^T v + c0``.
    Ntt_inv : ndarray, shape (N, 2, 2)
    Ntv : ndarray, shape (N, 2, 2)
    ht : ndarray, shape (N, 2)
        For back-substitution ``t = Ntt^-1 (ht - Ntv v)``.
    rows : ndarray, shape (N,)
        Number of non-zero rows (scalar equations) in each problem.
    ok : ndarray of bool, shape (N,)
        ``Ntt`` is well conditioned (``t`` can be eliminated).  Callers also
        check ``rows``: 3 rows give finitely many exact solutions, at least 4 a
        least-squares minimum.

    """

    __slots__ = ('H', 'g', 'c0', 'Ntt_inv', 'Ntv', 'ht', 'rows', 'ok')


def build_rows(geometry, *, lengths, angles, w_along, w_perp):
    """
    Weighted scalar loop-closure rows ``M z = d`` for every cable.

    Parameters
    ----------
    geometry : Geometry
    lengths : ndarray, shape (N, n) [m]
        Measured ``rho_i``; only used where ``w_along > 0`` (may hold 0 there).
    angles : ndarray, shape (N, n) [rad]
        Measured ``theta_i``; rows of a cable are used only where its weights
        are > 0 (entries may hold 0 where both weights are 0).
    w_along, w_perp : ndarray, shape (N, n) [1/m]
        Square roots of the weights of the ``u`` row (needs rho and theta) and of
        the ``u_perp`` row (needs theta only); 0 drops the row.

    Returns
    -------
    M : ndarray, shape (N, n, 2, 4)
        Rows ``w a^T [I, P_i]`` with ``a`` in (``u``, ``u_perp``).
    d : ndarray, shape (N, n, 2)
        ``w a^T (b_i + rho_i u_i)``, the residual is ``d - M z``.

    """
    b = geometry.anchors                                   # (n, 2)
    px, py = geometry.attachments[:, 0], geometry.attachments[:, 1]
    ux, uy = np.cos(angles), np.sin(angles)                # (N, n)
    # a^T P_i for a = u and a = u_perp, P_i = [[px, -py], [py, px]]
    uP = (ux * px + uy * py, -ux * py + uy * px)
    nP = (-uy * px + ux * py, uy * py + ux * px)
    M = np.empty(angles.shape + (2, 4))
    M[..., 0, 0], M[..., 0, 1], M[..., 0, 2], M[..., 0, 3] = ux, uy, uP[0], uP[1]
    M[..., 1, 0], M[..., 1, 1], M[..., 1, 2], M[..., 1, 3] = -uy, ux, nP[0], nP[1]
    d = np.empty(angles.shape + (2,))
    d[..., 0] = ux * b[:, 0] + uy * b[:, 1] + lengths      # u^T b + rho   (u^T u = 1)
    d[..., 1] = -uy * b[:, 0] + ux * b[:, 1]               # u_perp^T b    (u_perp^T u = 0)
    w = np.stack([w_along, w_perp], axis=-1)               # (N, n, 2)
    return M * w[..., None], d * w


def reduce_to_circle(M, d):
    """
    Eliminate ``t`` from ``||M z - d||^2`` (block Gaussian elimination).

    Parameters
    ----------
    M : ndarray, shape (N, n, 2, 4)
    d : ndarray, shape (N, n, 2)

    Returns
    -------
    LinearSystem

    """
    N4 = np.einsum('...kri,...krj->...ij', M, M)           # M^T M, (N, 4, 4)
    h = np.einsum('...kri,...kr->...i', M, d)              # M^T d, (N, 4)
    dd = np.einsum('...kr,...kr->...', d, d)
    Ntt, Ntv, Nvv = N4[..., :2, :2], N4[..., :2, 2:], N4[..., 2:, 2:]
    ht, hv = h[..., :2], h[..., 2:]
    det = Ntt[..., 0, 0] * Ntt[..., 1, 1] - Ntt[..., 0, 1] ** 2
    scale = (Ntt[..., 0, 0] + Ntt[..., 1, 1]) ** 2
    ok = det > 1e-12 * scale
    det_safe = np.where(ok, det, 1.0)
    Ntt_inv = np.empty_like(Ntt)
    Ntt_inv[..., 0, 0] = Ntt[..., 1, 1] / det_safe
    Ntt_inv[..., 1, 1] = Ntt[..., 0, 0] / det_safe
    Ntt_inv[..., 0, 1] = Ntt_inv[..., 1, 0] = -Ntt[..., 0, 1] / det_safe
    K = Ntt_inv @ Ntv                                      # Ntt^-1 Ntv, (N, 2, 2)
    kt = np.einsum('...ij,...j->...i', Ntt_inv, ht)        # Ntt^-1 ht
    sysm = LinearSystem()
    sysm.H = Nvv - np.swapaxes(Ntv, -1, -2) @ K            # Nvv - Nvt Ntt^-1 Ntv
    sysm.g = hv - np.einsum('...ji,...j->...i', Ntv, kt)   # hv - Nvt Ntt^-1 ht
    sysm.c0 = dd - np.einsum('...i,...i->...', ht, kt)     # d^T d - ht^T Ntt^-1 ht
    sysm.Ntt_inv, sysm.Ntv, sysm.ht = Ntt_inv, Ntv, ht
    sysm.rows = np.count_nonzero(np.any(M != 0.0, axis=-1), axis=(-2, -1))
    sysm.ok = ok
    return sysm


def reduce_weighted(geometry, *, lengths, angles, w_along, w_perp, cos_sin=None):
    """
    Build the reduced system of ``reduce_to_circle(*build_rows(...))`` by sums over cables.

    Per cable, the two weighted rows add ``[[W, W P_i], [P_i^T W, P_i^T W P_i]]``
    to ``M^T M`` with ``W = a u u^T + c u_perp u_perp^T`` (``a = w_along^2``,
    ``c = w_perp^2``); the arrays are cable-major and no (N, n, 2, 4) row stack
    is formed (four times faster).  Arguments as :func:`build_rows`; ``cos_sin``,
    optional, the cosines and sines of the angles transposed, (n, N) each (a
    caller that has them already).

    Returns
    -------
    LinearSystem

    """
    if cos_sin is None:
        T = np.ascontiguousarray(angles.T)                 # (n, N), rows contiguous
        c, s = np.cos(T), np.sin(T)
    else:
        c, s = cos_sin
    wa2, wb2 = np.ascontiguousarray(w_along.T) ** 2, np.ascontiguousarray(w_perp.T) ** 2
    px, py = geometry.attachments[:, 0:1], geometry.attachments[:, 1:2]    # (n, 1)
    bx, by = geometry.anchors[:, 0:1], geometry.anchors[:, 1:2]
    cc, ss, cs = c * c, s * s, c * s
    W00 = wa2 * cc + wb2 * ss
    W01 = (wa2 - wb2) * cs
    W11 = wa2 * ss + wb2 * cc
    WP00, WP01 = W00 * px + W01 * py, W01 * px - W00 * py    # W P, P = [[px, -py], [py, px]]
    WP10, WP11 = W01 * px + W11 * py, W11 * px - W01 * py
    du = c * bx + s * by + np.ascontiguousarray(lengths.T)                      # u^T b + rho
    dp = c * by - s * bx                                   # u_perp^T b
    au, bp = wa2 * du, wb2 * dp
    ht0, ht1 = c * au - s * bp, s * au + c * bp            # W-weighted right-hand side
    n00, n01, n11 = W00.sum(0), W01.sum(0), W11.sum(0)
    n02, n03, n12, n13 = WP00.sum(0), WP01.sum(0), WP10.sum(0), WP11.sum(0)
    n22 = (px * WP00 + py * WP10).sum(0)                   # P^T W P
    n23 = (px * WP01 + py * WP11).sum(0)
    n33 = (px * WP11 - py * WP01).sum(0)
    h0, h1 = ht0.sum(0), ht1.sum(0)
    h2, h3 = (px * ht0 + py * ht1).sum(0), (px * ht1 - py * ht0).sum(0)
    dd = (au * du + bp * dp).sum(0)
    det = n00 * n11 - n01 * n01
    ok = det > 1e-12 * (n00 + n11) ** 2
    det = np.where(ok, det, 1.0)
    i00, i11, i01 = n11 / det, n00 / det, -n01 / det
    k00, k01 = i00 * n02 + i01 * n12, i00 * n03 + i01 * n13    # K = Ntt^-1 Ntv
    k10, k11 = i01 * n02 + i11 * n12, i01 * n03 + i11 * n13
    kt0, kt1 = i00 * h0 + i01 * h1, i01 * h0 + i11 * h1        # Ntt^-1 ht
    H01 = n23 - (n02 * k01 + n12 * k11)
    sysm = LinearSystem()
    sysm.H = np.stack([n22 - (n02 * k00 + n12 * k10), H01,
                       H01, n33 - (n03 * k01 + n13 * k11)], axis=-1).reshape(-1, 2, 2)
    sysm.g = np.stack([h2 - (n02 * kt0 + n12 * kt1), h3 - (n03 * kt0 + n13 * kt1)], axis=-1)
    sysm.c0 = dd - (h0 * kt0 + h1 * kt1)
    sysm.Ntt_inv = np.stack([i00, i01, i01, i11], axis=-1).reshape(-1, 2, 2)
    sysm.Ntv = np.stack([n02, n03, n12, n13], axis=-1).reshape(-1, 2, 2)
    sysm.ht = np.stack([h0, h1], axis=-1)
    sysm.rows = (wa2 > 0.0).sum(0) + (wb2 > 0.0).sum(0)
    sysm.ok = ok
    return sysm


def minimise_on_circle(H, g, *, iterations=60):
    r"""
    Global minimiser of ``v^T H v - 2 g^T v`` subject to ``||v|| = 1``.

    In the eigenbasis of ``H`` (``h1 <= h2``, ``gamma = E^T g``) the minimiser is
    ``v_k = gamma_k / (h_k - lambda)`` with the unique ``lambda <= h1`` solving the
    secular equation

    .. math::
        \frac{\gamma_1^2}{\mu^2} + \frac{\gamma_2^2}{(\mu + \delta)^2} = 1,
        \qquad \mu = h_1 - \lambda \in [|\gamma_1|, \|\gamma\|],
        \quad \delta = h_2 - h_1 .

    It is solved by Newton's method on ``1/||v(mu)|| - 1`` (nearly linear in
    ``mu``), safeguarded by bisection inside the bracket.  In the *hard case*
    (``gamma_1 = 0`` and ``|gamma_2| < delta``) both ``v = (+-sqrt(1 - v_2^2), v_2)``
    are minimisers; both are returned.

    Parameters
    ----------
    H : ndarray, shape (N, 2, 2), symmetric
    g : ndarray, shape (N, 2)

    Returns
    -------
    v : ndarray, shape (N, 2, 2)
        ``v[:, 0]`` the global minimiser (unit norm); ``v[:, 1]`` its mirror
        ``(-v_1, v_2)`` in the eigenbasis: the second minimiser in the hard
        case, and otherwise the start from which a second, local minimum is
        reached when one exists (weakly determined ``e1`` component).
    two : ndarray of bool, shape (N,)
        Whether the problem has two equal minima (hard case).
    margin : ndarray, shape (N,)
        ``C(mirror) - C(v) = 4 |gamma_1 v_1|`` (0 in the hard case): how much
        better the global minimum is than its mirror, in cost units.

    """
    a, b, c = H[..., 0, 0], H[..., 0, 1], H[..., 1, 1]
    half_tr, half_diff = 0.5 * (a + c), 0.5 * (a - c)
    r = np.sqrt(half_diff * half_diff + b * b)             # (np.hypot is 10x slower)
    h1 = half_tr - r                                       # eigenvalues h1 <= h2
    delta = 2.0 * r
    # eigenvector of h1: (b, h1 - a) or (h1 - c, b); pick the better conditioned
    ea1, eb0 = h1 - a, h1 - c
    use_a = b * b + ea1 * ea1 >= eb0 * eb0 + b * b
    e10, e11 = np.where(use_a, b, eb0), np.where(use_a, ea1, b)
    n1 = np.sqrt(e10 * e10 + e11 * e11)
    iso = n1 <= 1e-300                                     # H = h I: any basis will do
    n1 = np.where(iso, 1.0, n1)
    e10, e11 = np.where(iso, 1.0, e10 / n1), np.where(iso, 0.0, e11 / n1)
    e1 = np.stack([e10, e11], axis=-1)
    e2 = np.stack([-e11, e10], axis=-1)
    g1 = e10 * g[..., 0] + e11 * g[..., 1]
    g2 = e10 * g[..., 1] - e11 * g[..., 0]
    G1, G2 = g1 * g1, g2 * g2
    gn = np.sqrt(G1 + G2)
    tiny = 1e-300
    # Consistent data make the constraint nearly inactive (lambda ~ 0, the free
    # minimiser H^-1 g has unit norm already): start Newton at mu = h1.
    mu = np.clip(h1, np.abs(g1), gn)
    # Newton iterations on the rows not yet converged (a row is done after the
    # update in which |psi| <= 1e-9, as in the scalar path: Newton's quadratic
    # convergence, psi_next ~ psi^2, leaves ~1e-18)
    idx = np.arange(mu.size)
    a1, a2, da, lo, hi, mua = np.abs(g1).ravel(), np.abs(g2).ravel(), delta.ravel(), \
        np.abs(g1).ravel(), gn.ravel(), mu.ravel().copy()
    mu_flat = mu.reshape(-1).copy()
    for _ in range(iterations):
        if idx.size == 0:
            break
        m1 = np.maximum(mua, tiny)
        m2 = np.maximum(mua + da, tiny)
        r1, r2 = a1 / m1, a2 / m2                          # |v_k(mu)|: no underflow
        q1, q2 = r1 * r1, r2 * r2
        sq = np.maximum(q1 + q2, tiny)                     # ||v(mu)||^2
        rs = 1.0 / np.sqrt(sq)
        psi = rs - 1.0                                     # increasing in mu
        dpsi = (q1 / m1 + q2 / m2) * rs / sq
        lo = np.where(psi < 0.0, mua, lo)
        hi = np.where(psi > 0.0, mua, hi)
        new = mua - np.where(dpsi > 0.0, psi / np.where(dpsi > 0.0, dpsi, 1.0), 0.0)
        mua = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
        mu_flat[idx] = mua
        more = ~(np.abs(psi) <= 1e-9)                      # the update leaves ~psi^2
        if np.count_nonzero(more) < 0.75 * more.size:
            # drop the converged rows once a quarter of them are (until then they
            # go on taking negligible Newton steps: cheaper than copying)
            idx, a1, a2, da, lo, hi, mua = (
                t[more] for t in (idx, a1, a2, da, lo, hi, mua))
    mu = mu_flat.reshape(mu.shape)
    v1 = np.where(mu > tiny, g1 / np.maximum(mu, tiny), 0.0)
    v2 = g2 / np.maximum(mu + delta, tiny)
    # hard case: the secular solution leaves ||v|| < 1; complete along e1.
    # (gamma_1 is exactly 0 when H has rank 1, e.g. three rows only: two exact
    # solutions; numerically it is then ~1e-16 |gamma|.)
    rest = np.sqrt(np.clip(1.0 - v1 * v1 - v2 * v2, 0.0, None))
    two = (rest > 1e-6) | ((np.abs(g1) <= 1e-10 * np.maximum(gn, tiny)) & (v2 * v2 < 1.0))
    sign = np.where(g1 < 0.0, -1.0, 1.0)
    va1 = np.where(two, sign * np.sqrt(np.clip(1.0 - v2 * v2, 0.0, None)), v1)
    vb1 = -va1          # the mirror across e2: the other local minimum when one exists
    va = va1[..., None] * e1 + v2[..., None] * e2
    vb = vb1[..., None] * e1 + v2[..., None] * e2
    v = np.stack([va, vb], axis=-2)
    nv = np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2)
    v = np.where(nv[..., None] > tiny, v / np.maximum(nv, tiny)[..., None],
                 np.array([1.0, 0.0]))
    margin = np.where(two, 0.0, 4.0 * np.abs(g1 * v1))
    return v, two, margin


def pose_from_v(sysm, v):
    """
    Back-substitute ``t = Ntt^-1 (ht - Ntv v)``; return poses (..., 3).

    ``v`` is (N, 2) or (N, K, 2) for K candidates per problem.
    """
    extra = v.ndim - sysm.ht.ndim
    Ntt_inv, Ntv, ht = (a.reshape(a.shape[:1] + (1,) * extra + a.shape[1:])
                        for a in (sysm.Ntt_inv, sysm.Ntv, sysm.ht))
    v0, v1 = v[..., 0], v[..., 1]
    a0 = ht[..., 0] - (Ntv[..., 0, 0] * v0 + Ntv[..., 0, 1] * v1)
    a1 = ht[..., 1] - (Ntv[..., 1, 0] * v0 + Ntv[..., 1, 1] * v1)
    out = np.empty(v.shape[:-1] + (3,))
    out[..., 0] = Ntt_inv[..., 0, 0] * a0 + Ntt_inv[..., 0, 1] * a1
    out[..., 1] = Ntt_inv[..., 1, 0] * a0 + Ntt_inv[..., 1, 1] * a1
    out[..., 2] = np.arctan2(v1, v0)
    return out


def circle_cost(sysm, v):
    """Reduced cost ``C(v)`` for unit vectors ``v`` (..., 2)."""
    Hv = np.einsum('...ij,...j->...i', sysm.H, v)
    return np.einsum('...i,...i->...', v, Hv) - 2.0 * np.einsum(
        '...i,...i->...', sysm.g, v) + sysm.c0


def paper_half_angle_minimiser(sysm):
    r"""
    Sect. 5.2 as published: minimise ``(1 + T^2)^2 C(v(T))`` over ``T = tan(phi/2)``.

    The paper's residual is ``f_i = (1 + T^2) r_i`` (Eq. 10-11, with the sign of
    ``2 P'_x T`` in Eq. 10b corrected, docs/math.md section 6), so its cost is
    ``(1 + T^2)^2`` times the loop-closure cost.  With ``x, y`` eliminated this is
    the quartic

    .. math::
        K(T) = q^T H q - 2 (1 + T^2) g^T q + c_0 (1 + T^2)^2,
        \qquad q = (1 - T^2, 2 T),

    whose derivative is the cubic the paper's quintic (Eq. 19) contains times
    ``(1 + T^2)``.  Every real root of the cubic is a candidate; the one of least
    cost is kept (the problem is not convex in T).

    Returns
    -------
    T : ndarray, shape (N,)
        NaN where no real root exists.

    """
    H, g, c0 = sysm.H, sysm.g, sysm.c0
    H11, H12, H22, g1, g2 = H[..., 0, 0], H[..., 0, 1], H[..., 1, 1], g[..., 0], g[..., 1]
    # q^T H q = H11 (1 - T^2)^2 + 4 H12 T (1 - T^2) + 4 H22 T^2
    # (1 + T^2) g^T q = (1 + T^2) (g1 (1 - T^2) + 2 g2 T)
    # coefficients of K(T), highest power first
    k4 = H11 + 2.0 * g1 + c0
    k3 = -4.0 * H12 - 4.0 * g2
    k2 = -2.0 * H11 + 4.0 * H22 + 2.0 * c0
    k1 = 4.0 * H12 - 4.0 * g2
    k0 = H11 - 2.0 * g1 + c0
    K = np.stack([k4, k3, k2, k1, k0], axis=-1)           # (N, 5)
    dK = K[..., :4] * np.array([4.0, 3.0, 2.0, 1.0])     # cubic, (N, 4)
    lead = dK[..., 0]
    safe = np.where(np.abs(lead) > 0, lead, 1.0)
    comp = np.zeros(lead.shape + (3, 3))
    comp[..., 0, :] = -dK[..., 1:] / safe[..., None]
    comp[..., 1, 0] = comp[..., 2, 1] = 1.0
    roots = np.linalg.eigvals(comp)                      # (N, 3) complex
    real = np.abs(roots.imag) <= 1e-7 * (1.0 + np.abs(roots.real))
    Tr = np.where(real, roots.real, np.nan)
    cost = np.zeros_like(Tr)
    for k in range(5):                                   # Horner: K(T) at each root
        cost = cost * Tr + K[..., k:k + 1]
    cost = np.where(np.isfinite(cost), cost, np.inf)
    best = np.argmin(cost, axis=-1)
    T = np.take_along_axis(Tr, best[..., None], axis=-1)[..., 0]
    return np.where(np.abs(lead) > 0, T, np.nan)


def _per_cable_stddev(value, default, n, key):
    if value is None:
        return np.asarray(default, dtype=float)
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f'{key}: expected a scalar or shape ({n},), got shape {a.shape}')
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
        raise ValueError(f'{key}: standard deviations must be finite and > 0, got {a.tolist()}')
    return a


def _measurements(values, n, key, single):
    if values is None:
        return None
    a = np.asarray(values, dtype=float)
    if a.ndim not in (1, 2) or a.shape[-1] != n:
        raise ValueError(f'{key}: expected shape ({n},) or (N, {n}) for a {n}-cable robot, '
                         f'got shape {a.shape}')
    return a


def _prepare(geometry, lengths, angles, length_stddev, angle_stddev, initial_guess):
    n = geometry.n
    L = _measurements(lengths, n, 'lengths', None)
    T = _measurements(angles, n, 'angles', None)
    shapes = {a.shape for a in (L, T) if a is not None}
    if len(shapes) > 1:
        raise ValueError(f'lengths and angles must have the same shape, got {sorted(shapes)}')
    shape = shapes.pop() if shapes else (n,)
    single = len(shape) == 1
    N = 1 if single else shape[0]
    L = np.full((N, n), np.nan) if L is None else L.reshape(N, n)
    T = np.full((N, n), np.nan) if T is None else T.reshape(N, n)
    ml = np.isfinite(L) & (L > 0.0)                     # zero/negative lengths are missing
    ma = np.isfinite(T)
    sl = _per_cable_stddev(length_stddev, geometry.length_stddev, n, 'length_stddev')
    st = _per_cable_stddev(angle_stddev, geometry.angle_stddev, n, 'angle_stddev')
    guess = None
    if initial_guess is not None:
        guess = np.asarray(initial_guess, dtype=float)
        if guess.shape not in ((3,), (N, 3)):
            raise ValueError(f'initial_guess: expected shape (3,) or ({N}, 3), '
                             f'got {guess.shape}')
        guess = np.broadcast_to(guess, (N, 3)).copy()
    return single, np.where(ml, L, 0.0), np.where(ma, wrap_angle(np.where(ma, T, 0.0)), 0.0), \
        ml, ma, sl, st, guess


def _chol3_entries(a00, a01, a02, a11, a12, a22):
    """Cholesky factor (6, N) of SPD matrices given by their upper entries, and a PD flag."""
    with np.errstate(invalid='ignore', divide='ignore'):
        l11 = np.sqrt(a00)
        l21, l31 = a01 / l11, a02 / l11
        p22 = a11 - l21 * l21
        l22 = np.sqrt(p22)
        l32 = (a12 - l31 * l21) / l22
        p33 = a22 - l31 * l31 - l32 * l32
        l33 = np.sqrt(p33)
        ok = (a00 > 0) & (p22 > 1e-10 * a11) & (p33 > 1e-10 * a22)
    return np.stack([l11, l21, l31, l22, l32, l33]), ok


def _chol3(A):
    """
    Cholesky factor entries of SPD (N, 3, 3) matrices and a positive-definite flag.

    The flag also requires every pivot to keep a fraction > 1e-10 of its diagonal
    (the information in that direction is not all explained by the others).
    """
    return _chol3_entries(A[..., 0, 0], A[..., 1, 0], A[..., 2, 0], A[..., 1, 1],
                          A[..., 2, 1], A[..., 2, 2])


def _chol3_inverse(Lf):
    """``A^-1 = L^-T L^-1`` from the Cholesky factor (covariance from information)."""
    l11, l21, l31, l22, l32, l33 = Lf
    with np.errstate(invalid='ignore', divide='ignore'):
        m11, m22, m33 = 1.0 / l11, 1.0 / l22, 1.0 / l33  # M = L^-1 (lower)
        m21 = -l21 * m11 * m22
        m32 = -l32 * m22 * m33
        m31 = -(l31 * m11 + l32 * m21) * m33
    C = np.empty(l11.shape + (3, 3))
    C[..., 0, 0] = m11 * m11 + m21 * m21 + m31 * m31     # (M^T M)_ij = sum_k M_ki M_kj
    C[..., 1, 1] = m22 * m22 + m32 * m32
    C[..., 2, 2] = m33 * m33
    C[..., 0, 1] = C[..., 1, 0] = m21 * m22 + m31 * m32
    C[..., 0, 2] = C[..., 2, 0] = m31 * m33
    C[..., 1, 2] = C[..., 2, 1] = m32 * m33
    return C


def _symmetric(C):
    """``(C + C^T) / 2`` over the last two axes."""
    return 0.5 * (C + np.swapaxes(C, -1, -2))


def _evaluate(geometry, x, L, T, wl, wa):
    """
    Whitened residuals ``r = W^1/2 (z - h(x))`` and Jacobian at poses x (N, 3).

    ``wl``, ``wa`` (N, n) are ``1/sigma`` where used and 0 elsewhere.  (The
    Newton iteration of ``'fusion'`` uses :func:`_newton_terms` instead.)
    """
    rho, theta, J_rho, J_theta = geometry.measurement_model(x)
    r = np.concatenate([(L - rho) * wl, wrap_angle(T - theta) * wa], axis=-1)
    J = np.concatenate([J_rho * wl[..., None], J_theta * wa[..., None]], axis=-2)
    return r, J


def _weights(ml, ma, sl, st):
    return np.where(ml, 1.0 / sl, 0.0), np.where(ma, 1.0 / st, 0.0)


def _pick_nearest(cand, guess):
    """Index of the candidate pose (N, K, 3) nearest the guess (N, 3)."""
    d = cand[..., :2] - guess[:, None, :2]
    dphi = wrap_angle(cand[..., 2] - guess[:, None, 2])
    cost = np.einsum('...i,...i->...', d, d) + (0.5 * dphi) ** 2   # 0.5 m per rad
    return np.argmin(np.where(np.isfinite(cost), cost, np.inf), axis=-1)


def _preferred_mode(geometry, cand, T, ma):
    """
    Index of the candidate (N, K, 3) to keep among exact solutions, without a guess.

    Eq. (4b) only puts P_i on the line through b_i while theta_i is the direction
    of a ray: prefer a solution with ``rho_i = u_i^T (P_i - b_i) > 0`` for every
    measured angle (Eq. 4a), then the one with the smaller ``|phi|``.
    """
    d = geometry.platform_points(cand) - geometry.anchors  # (N, K, n, 2)
    rho = np.cos(T)[:, None] * d[..., 0] + np.sin(T)[:, None] * d[..., 1]
    behind = np.count_nonzero((rho <= 0.0) & ma[:, None], axis=-1)   # (N, K)
    return np.argmin(behind * 10.0 + np.abs(wrap_angle(cand[..., 2])), axis=-1)


def _usable_guess(guess):
    """Return the guess (N, 3), or None when no row is finite (a NaN row = no guess)."""
    if guess is not None and not np.any(np.all(np.isfinite(guess), axis=-1)):
        return None
    return guess


def _sandwich(Fx, Fz, var_z):
    """
    Covariance of a least-squares / exactly determined estimator (first order).

    For ``min ||F(x, z)||^2``: ``C = A^-1 Fx^T Fz S_z Fz^T Fx A^-1``, ``A = Fx^T Fx``.
    """
    A = np.einsum('...mi,...mj->...ij', Fx, Fx)
    B = np.einsum('...mi,...mk->...ik', Fx, Fz)            # Fx^T Fz
    mid = np.einsum('...ik,...k,...jk->...ij', B, var_z, B)
    chol, pd = _chol3(A)
    A_inv = _chol3_inverse(chol)
    return A_inv @ mid @ A_inv, pd


def _angles_method(geometry, L, T, ml, ma, sl, st, guess):
    """Sect. 4: unweighted least squares of Eq. (4b), exact global minimum."""
    zero = np.zeros_like(L)
    sysm = reduce_weighted(geometry, lengths=zero, angles=T, w_along=zero,
                           w_perp=ma.astype(float))
    v, two, _ = minimise_on_circle(sysm.H, sysm.g)
    cand = pose_from_v(sysm, v)                            # (N, 2, 3)
    # Three angles give two exact solutions (two equal minima): the guess picks,
    # else _preferred_mode.
    pick = _preferred_mode(geometry, cand, T, ma)
    if guess is not None:
        pick = np.where(np.all(np.isfinite(guess), axis=-1), _pick_nearest(cand, guess), pick)
    # (three rows are exactly determined: both are exact even where rounding leaves
    # gamma_1 just above the hard-case test)
    pick = np.where(two | (sysm.rows == 3), pick, 0)
    x = np.take_along_axis(cand, pick[:, None, None], axis=1)[:, 0]
    ok = sysm.ok & (sysm.rows >= 3)
    # covariance: f_i = u_perp(theta_i)^T (b_i - Q p'_i - t); df/dx = -u_perp^T [I, E Q p']
    # and df_i/dtheta_i = -u_i^T (b_i - Q p'_i - t) = rho_i at the solution.
    P = geometry.platform_points(x)                        # (N, n, 2)
    ux, uy = np.cos(T), np.sin(T)
    c, s = np.cos(x[:, 2:3]), np.sin(x[:, 2:3])
    px, py = geometry.attachments[:, 0], geometry.attachments[:, 1]
    qx, qy = c * px - s * py, s * px + c * py
    m = ma.astype(float)
    Fx = -np.stack([-uy, ux, uy * qy + ux * qx], axis=-1) * m[..., None]
    dd = P - geometry.anchors
    Fz = np.einsum('...k,kl->...kl', (ux * dd[..., 0] + uy * dd[..., 1]) * m, np.eye(L.shape[1]))
    cov, pd = _sandwich(Fx, Fz, np.broadcast_to(st ** 2, L.shape))
    return x, cov, ok & pd, np.zeros_like(ml), ma


def _three_components_method(geometry, L, T, ml, ma, sl, st, guess):
    """Sect. 5.1: loop closure of cable i (x and y) and one component of cable j."""
    N, n = L.shape
    both = ml & ma
    order = np.argsort(~both, axis=-1, kind='stable')     # cables with both first
    i, j = order[:, 0], order[:, 1]
    ok = np.count_nonzero(both, axis=-1) >= 2
    rows = np.arange(N)
    b, p = geometry.anchors, geometry.attachments
    ui = np.stack([np.cos(T[rows, i]), np.sin(T[rows, i])], axis=-1)
    uj = np.stack([np.cos(T[rows, j]), np.sin(T[rows, j])], axis=-1)
    # w = b_j - b_i + rho_j u_j - rho_i u_i = Q (p'_j - p'_i)  (Eq. 2 of i minus j)
    w = b[j] - b[i] + L[rows, j, None] * uj - L[rows, i, None] * ui
    dp = p[j] - p[i]
    R = np.hypot(dp[:, 0], dp[:, 1])
    # component x: dpx c - dpy s = w_x ; component y: dpy c + dpx s = w_y
    alpha = np.stack([dp[:, 0], dp[:, 1]], axis=-1)
    beta = np.stack([-dp[:, 1], dp[:, 0]], axis=-1)
    ratio = w / np.where(R > 0, R, 1.0)[:, None]
    k = np.argmin(np.abs(ratio), axis=-1)                 # better conditioned component
    ok &= R > 1e-9
    base = np.arctan2(beta[rows, k], alpha[rows, k])
    spread = np.arccos(np.clip(ratio[rows, k], -1.0, 1.0))
    phis = np.stack([base + spread, base - spread], axis=-1)   # (N, 2)
    cand = np.empty((N, 2, 3))
    for a in range(2):
        c, s = np.cos(phis[:, a]), np.sin(phis[:, a])
        qi = np.stack([c * p[i, 0] - s * p[i, 1], s * p[i, 0] + c * p[i, 1]], axis=-1)
        cand[:, a, :2] = b[i] + L[rows, i, None] * ui - qi  # t from cable i, Eq. (2)
        cand[:, a, 2] = phis[:, a]
    other = 1 - k                                          # the unused component decides
    res = np.abs(np.stack([
        np.where(other == 0, dp[:, 0] * np.cos(phis[:, a]) - dp[:, 1] * np.sin(phis[:, a]),
                 dp[:, 1] * np.cos(phis[:, a]) + dp[:, 0] * np.sin(phis[:, a]))
        - w[rows, other] for a in range(2)], axis=-1))
    pick = np.argmin(res, axis=-1)
    if guess is not None:                                  # ... unless there is a guess
        pick = np.where(np.all(np.isfinite(guess), axis=-1), _pick_nearest(cand, guess), pick)
    x = cand[rows, pick]
    x[:, 2] = wrap_angle(x[:, 2])
    # covariance: F = [r_i (2); (r_j)_k] = 0, r = b + rho u - Q p' - t
    # dr/dt = -I, dr/dphi = -E Q p', dr/drho = u, dr/dtheta = rho u_perp
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    Fx = np.zeros((N, 3, 3))
    Fz = np.zeros((N, 3, 4))
    for row, (cab, comp, col) in enumerate(((i, 0, 0), (i, 1, 0), (j, k, 2))):
        q = np.stack([c * p[cab, 0] - s * p[cab, 1], s * p[cab, 0] + c * p[cab, 1]], axis=-1)
        eq = np.stack([-q[:, 1], q[:, 0]], axis=-1)        # E Q p'
        u = np.stack([np.cos(T[rows, cab]), np.sin(T[rows, cab])], axis=-1)
        uperp = np.stack([-u[:, 1], u[:, 0]], axis=-1)
        comp = np.broadcast_to(comp, (N,))
        Fx[rows, row, comp] = -1.0
        Fx[:, row, 2] = -eq[rows, comp]
        Fz[:, row, col] = u[rows, comp]
        Fz[:, row, col + 1] = L[rows, cab] * uperp[rows, comp]
    var_z = np.stack([sl[i] ** 2, st[i] ** 2, sl[j] ** 2, st[j] ** 2], axis=-1)
    cov, pd = _sandwich(Fx, Fz, var_z)
    used = np.zeros((N, n), dtype=bool)
    used[rows, i] = used[rows, j] = True
    return x, cov, ok & pd, used & ok[:, None], used & ok[:, None]


def _paper_method(geometry, L, T, ml, ma, sl, st, guess):
    """Sect. 5.2: half-angle weighted loop closure, propagation-of-variance weights."""
    both = ml & ma
    rho = np.where(both, L, 1.0)
    sysm = reduce_weighted(geometry, lengths=L, angles=T,
                           w_along=np.where(both, 1.0 / sl, 0.0),
                           w_perp=np.where(both, 1.0 / (rho * st), 0.0))
    Th = paper_half_angle_minimiser(sysm)                  # T = tan(phi / 2)
    v = np.stack([1.0 - Th ** 2, 2.0 * Th], axis=-1) / (1.0 + Th ** 2)[:, None]   # Eq. (9)
    x = pose_from_v(sysm, v)
    ok = sysm.ok & (sysm.rows >= 4) & np.isfinite(Th)
    return x, None, ok, both, both


def reference_estimate(geometry, lengths, angles, *, method, initial_guess=None,
                       length_stddev=None, angle_stddev=None):
    """
    ``estimate(..., method=method)`` for 'angles', 'three_components' and 'paper' (batch).

    Returns ``(pose, covariance, valid, chi2, dof, used_lengths, used_angles)``
    with a leading row axis, NaN where not valid.
    """
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        single, L, T, ml, ma, sl, st, guess = _prepare(geometry, lengths, angles, length_stddev,
                                                       angle_stddev, initial_guess)
        guess = _usable_guess(guess)
        impl = {'angles': _angles_method, 'three_components': _three_components_method,
                'paper': _paper_method}[method]
        x, cov, ok, used_l, used_a = impl(geometry, L, T, ml, ma, sl, st, guess)
        x = np.where(ok[:, None], x, 0.0)
        wl, wa = _weights(used_l, used_a, sl, st)
        r, J = _evaluate(geometry, x, L, T, wl, wa)
        A = np.einsum('...mi,...mj->...ij', J, J)
        chol, pd = _chol3(A)
        if cov is None:
            cov = _chol3_inverse(chol)
        chi2 = np.einsum('...m,...m->...', r, r)
        dof = np.count_nonzero(wl, axis=-1) + np.count_nonzero(wa, axis=-1) - 3
        valid = ok & np.all(np.isfinite(x), axis=-1) & np.all(
            np.isfinite(cov), axis=(-2, -1)) & (pd | (method == 'three_components'))
        x = np.where(valid[:, None], x, np.nan)
        x[:, 2] = wrap_angle(x[:, 2])
        cov = _symmetric(cov)
        cov[~valid] = np.nan
        chi2 = np.where(valid, chi2, np.nan)
        return (x, cov, valid, chi2, np.where(valid, dof, 0), used_l & valid[:, None],
                used_a & valid[:, None])


# ---------------------------------------------- the lengths-only phi profile
def _sym3(A6):
    """Symmetric (N, 3, 3) matrices from their upper entries (6, N) (00 01 02 11 12 22)."""
    return A6[[0, 1, 2, 1, 3, 4, 2, 4, 5]].T.reshape(-1, 3, 3)


def _trilaterate(cz, L, present):
    """
    Least-squares positions t (..., complex) for fixed orientations, from lengths.

    ``|t - c_i| = rho_i`` with ``c_i = b_i - Q(phi) p'_i`` (complex, cable-major
    (n, ...)); subtracting the mean of the squared equations over the present
    cables leaves a linear system ``sum a_i a_i^T t = sum a_i r_i`` with ``a_i =
    2 (c_i - mean c)``, solved in complex form (:func:`_solve_sym2`).  NaN where
    the present cables leave t undetermined.  ``L``, ``present`` broadcast to
    (n, ...).
    """
    m = present.astype(float)
    k = np.maximum(m.sum(0), 1.0)
    e = np.where(present, cz.real ** 2 + cz.imag ** 2 - np.where(present, L, 0.0) ** 2, 0.0)
    a = 2.0 * (cz - (m * cz).sum(0) / k) * m
    r = (e - (m * e).sum(0) / k) * m
    trace = (a.real ** 2 + a.imag ** 2).sum(0)
    return _solve_sym2(0.5 * trace, 0.5 * (a * a).sum(0), (a * r).sum(0), 1e-12 * trace ** 2)


def _solve_sym2(alpha, beta, B, floor):
    """
    Solve ``A t = b`` for symmetric 2x2 ``A = sum w a a^T`` (vectors as complex numbers).

    ``alpha = tr(A) / 2`` and ``beta = sum w a^2 / 2 = (A00 - A11) / 2 + i A01``
    give ``A t = alpha t + beta conj(t)``, so ``t = (alpha B - beta conj(B)) /
    det`` with ``det = alpha^2 - |beta|^2 = det(A)`` and ``B = b0 + i b1``; NaN
    where ``det <= floor``.
    """
    det = alpha * alpha - (beta.real ** 2 + beta.imag ** 2)
    return (alpha * B - beta * B.conj()) / np.where(det > floor, det, np.nan)


def _narrow_twins(geometry, x, L, wl, chi2, xg, dg, far, narrow):
    """
    Refine the far profile minima of rows whose phi peak is narrower than the step.

    The two lowest local minima of the coarse far profile ``dg`` (N, G) at points
    ``xg`` (N, G, 3) are refined by Gauss-Newton on the lengths-only cost; a
    refined minimum outside the estimate's ``_SAME_POSE_CHI2`` ellipsoid is a
    twin of mass ``sqrt(2 pi) sigma_phi exp(-(chi2_t - chi2) / 2)``.  Returns
    ``(rows, offsets (R, 3), masses (R,))`` or None.
    """
    if not narrow.any():
        return None
    cand = far & narrow[:, None] & np.isfinite(dg)
    lower = np.full_like(dg, np.inf)
    upper = np.full_like(dg, np.inf)
    lower[:, 1:], upper[:, :-1] = dg[:, :-1], dg[:, 1:]
    cand &= (dg <= lower) & (dg <= upper)
    score = np.where(cand, dg, np.inf)
    best = np.argsort(score, axis=-1)[:, :2]               # (N, 2)
    rows, j = np.nonzero(np.isfinite(np.take_along_axis(score, best, axis=-1)))
    if rows.size == 0:
        return None
    k = best[rows, j]
    fx, fchi2, fA, fchol, fpd = _refine_lengths_only(geometry, xg[rows, k], L[rows], wl[rows])
    cov = _chol3_inverse(fchol)
    d = fx - x[rows]
    d[:, 2] = wrap_angle(d[:, 2])
    info = _sym3(fA)                                       # information at the twin
    keep = fpd & (np.einsum('ri,rij,rj->r', d, info, d) > _SAME_POSE_CHI2)
    # the two candidates of a row may be one twin: keep the first of a pair
    second = np.r_[False, (rows[1:] == rows[:-1])]
    dd = d - np.roll(d, 1, axis=0)
    dd[:, 2] = wrap_angle(dd[:, 2])
    dup = second & (np.einsum('ri,rij,rj->r', dd, info, dd) <= _SAME_POSE_CHI2) \
        & np.roll(keep, 1)
    keep &= ~dup
    mass = math.sqrt(2.0 * math.pi) * np.sqrt(cov[:, 2, 2]) * np.exp(
        -0.5 * np.clip(fchi2 - chi2[rows], 0.0, None))
    keep &= np.isfinite(mass)
    return rows[keep], d[keep], mass[keep]


def _refine_lengths_only(geometry, x0, L, wl):
    """
    Lengths-only fits from starts x0 (R, 3), through the compiled Newton refinement.

    Returns ``(x (R, 3), chi2 (R,), A (6, R), chol (6, R), pd (R,))``: the pose,
    its chi-square, information (upper entries) and Cholesky factor, and
    whether the fit converged to a positive definite information.
    """
    from cdpm_fk.core.kernels import newton as kn
    R = x0.shape[0]
    out = np.zeros((R, kn.FIT_SIZE))
    zero = np.zeros_like(L)
    kn.refine_rows(geometry.anchors, geometry.attachments, np.ascontiguousarray(x0, float),
                   np.ascontiguousarray(L, float), zero, np.ascontiguousarray(wl, float), zero,
                   _MAX_ITER, _REL_TOL, _NEWTON_TOL, _ABS_TOL, _CONTRACTION, _WELL_POSED, out)
    pd = (out[:, kn.F_PD] > 0.0) & (out[:, kn.F_CONV] > 0.0)
    return (out[:, kn.F_X:kn.F_X + 3], out[:, kn.F_CHI2], out[:, kn.F_A:kn.F_A + 6].T,
            out[:, kn.F_L:kn.F_L + 6].T, pd)


def _profile_inflation(geometry, x, cov, L, wl, chi2):
    r"""
    Covariance growth (N, 3, 3) for a lengths-only cost that is not quadratic in phi.

    Along the profile ``chi2_p(phi) = min_t chi2(t, phi)``, with ``t`` re-fitted
    by Gauss-Newton at ``phi_hat + k sigma_phi`` (k in ``_PROFILE_K``, started
    from the conditional mean) and, beyond that, every ``_PROFILE_STEP`` around
    the circle (started by trilateration), the points ``x_k`` and likelihood
    weights ``w_k = exp(-(chi2_p - chi2) / 2)`` give the second moment
    ``M = sum q_k w_k d_k d_k^T / sum q_k w_k`` about the estimate
    (``d_k = x_k - x_hat``, ``q_k`` the phi spacing, at most
    ``sqrt(2 pi) sigma_phi`` far out): curvature, flat stretches and a twin
    minimum anywhere in phi included.  The covariance keeps its
    spread across the valley, ``C - sigma_phi^2 c c^T`` with
    ``c = C e_phi / sigma_phi^2``, and takes ``M`` along it; the growth
    ``M - sigma_phi^2 c c^T`` is returned where it enlarges the phi variance
    (for a quadratic cost it is ~0).
    """
    N = x.shape[0]
    sphi2 = cov[:, 2, 2]
    sphi = np.sqrt(sphi2)
    col = cov[:, :, 2] / sphi2[:, None]                    # d x / d phi, conditional mean
    dl = _PROFILE_K[None, :] * sphi[:, None]               # (N, K) local offsets
    dg = np.broadcast_to(_PROFILE_FAR, (N, _PROFILE_FAR.size))     # (N, G) far ones
    far = np.abs(dg) > (np.abs(_PROFILE_K).max() + 0.5) * sphi[:, None]
    dphi = np.concatenate([dl, dg], axis=1)                # (N, K + G)
    # phi spacing as the quadrature weight; where the peak is narrower than the
    # step the far points only locate twin minima, refined below
    narrow = math.sqrt(2.0 * math.pi) * sphi < _PROFILE_STEP
    q = np.concatenate([np.broadcast_to(sphi[:, None], dl.shape),
                        np.where(far & ~narrow[:, None], _PROFILE_STEP, 0.0)], axis=1)
    xs = x[:, None, :] + dphi[..., None] * col[:, None, :]  # conditional mean ...
    K = dl.shape[1]
    xs[:, K:, 2] = x[:, None, 2] + dg                       # ... and trilateration far out
    # positions as complex numbers: the platform point minus the anchor is t - c_i
    # with c_i = b_i - Q(phi) p'_i, fixed while t is re-fitted; cable-major (n, N,
    # K + G), so that the sums over the few cables add whole arrays
    anchors, points = geometry.anchors, geometry.attachments
    cz = (anchors[:, 0] + 1j * anchors[:, 1])[:, None, None] \
        - np.exp(1j * xs[..., 2]) * (points[:, 0] + 1j * points[:, 1])[:, None, None]
    Lk, wk = L.T[:, :, None], wl.T[:, :, None]
    t = np.empty(xs.shape[:2], dtype=complex)               # (N, K + G)
    t[:, :K] = xs[:, :K, 0] + 1j * xs[:, :K, 1]
    t[:, K:] = _trilaterate(cz[:, :, K:], Lk, wk > 0.0)
    # Gauss-Newton in t, phi fixed: the length rows of J are the unit vectors u,
    # the information sum w^2 u u^T has the trace sum w^2
    w2 = wk * wk
    alpha = 0.5 * w2.sum(0)
    for _ in range(_PROFILE_ITER):                          # (as _solve_sym2, but no step
        z = t - cz                                          # where det <= 0)
        rho = np.abs(z)
        u = z / rho
        wu = w2 * u
        beta, B = 0.5 * (wu * u).sum(0), ((Lk - rho) * wu).sum(0)
        det = alpha * alpha - (beta.real ** 2 + beta.imag ** 2)
        t = t + (alpha * B - beta * B.conj()) / np.where(det > 0.0, det, np.inf)
    xs[..., 0], xs[..., 1] = t.real, t.imag
    delta = np.sum(((Lk - np.abs(t - cz)) * wk) ** 2, axis=0) - chi2[:, None]
    delta[np.isnan(delta)] = np.inf                       # no fit there
    w = q * np.exp(-0.5 * np.clip(delta, 0.0, None))
    d = xs - x[:, None, :]
    d[np.isnan(d)] = 0.0
    d[..., 2] = dphi
    S0 = np.einsum('nk,nki,nkj->nij', w, d, d)
    W0 = w.sum(axis=-1)
    tw = _narrow_twins(geometry, x, L, wl, chi2, xs[:, K:], delta[:, K:], far, narrow)
    if tw is not None:                                     # point masses of refined twins
        rows, dt, wt = tw
        np.add.at(S0, rows, wt[:, None, None] * np.einsum('ri,rj->rij', dt, dt))
        np.add.at(W0, rows, wt)
    M = S0 / W0[:, None, None]
    grow = M - sphi2[:, None, None] * np.einsum('ni,nj->nij', col, col)
    keep = np.isfinite(grow).all(axis=(-2, -1)) & (M[:, 2, 2] > sphi2)
    return np.where(keep[:, None, None], grow, 0.0)
