r"""
Lengths-only forward kinematics of a planar CDPM (Garant et al. 2017, Sect. 3).

Model (Eq. 1), pose ``x = (x, y, phi)`` of the platform origin O' in the base
frame:

.. math::
    P_i = t + Q(\phi) p'_i, \qquad \rho_i = \lVert P_i - b_i \rVert_2 .

* Three cables: the direct kinematics of the planar 3-RPR mechanism (Gosselin,
  Sefrioui and Richard 1992), up to six real assembly modes, all returned by
  :func:`assembly_modes`.
* More than three cables: weighted nonlinear least squares on the length
  residuals, :func:`solve_lengths`.

Derivation used by :func:`assembly_modes` (no ``tan(phi/2)``, so no singularity
at ``phi = +-pi``).  Take cable 1 as reference: ``u = P_1 - b_1`` and, with
``v = (cos phi, sin phi)``,

.. math::
    e_k(v) = (b_k - b_1) - Q(\phi)(p'_k - p'_1), \qquad
    \lVert u \rVert^2 = \rho_1^2, \quad \lVert u - e_k \rVert^2 = \rho_k^2 .

Subtracting gives the linear system ``A(v) u = c(v)`` with rows
``A_k = 2 e_k^T`` and ``c_k = |e_k|^2 - rho_k^2 + rho_1^2`` (k = 2, 3), all affine
in ``v``.  With ``w = adj(A) c`` and ``D = det A``, ``u = w / D`` and

.. math::
    F(\phi) = w_1^2 + w_2^2 - \rho_1^2 D^2 = 0 ,

a trigonometric polynomial of degree 4 whose ``cos 4phi``, ``sin 4phi`` terms
cancel identically (so ``D`` has degree 1 and ``F`` degree 3).  With
``z = exp(i phi)``, ``z^3 F`` is the classic sextic; its unit-modulus roots are
the real assembly modes.  Every candidate is polished by Newton steps on the
three length equations and kept only if it reproduces the lengths.

Nothing here imports rclpy or scipy.

"""

import itertools

import numpy as np

from .geometry import wrap_angle

__all__ = ['assembly_modes', 'solve_lengths', 'MAX_ASSEMBLY_MODES']

MAX_ASSEMBLY_MODES = 6
ORIENTATION_WEIGHT_M = 0.5          # [m/rad], phi term of the distance to a guess
CHI2_MARGIN = 1.0                   # [-], minima this close to the best are ties

_UNIT_CIRCLE_TOL = 1e-3             # | |z| - 1 | of a root kept as a candidate
_RESIDUAL_TOL = 1e-9                # max |rho_hat - rho| / scale of a valid mode
_DUPLICATE_TOL = 1e-7               # modes closer than this (scaled) are one mode
_SMALL_DET = 1e-6                   # |det A| / scale^2 below which circles are used too
_TRIM_TOL = 1e-13                   # relative size of a vanishing leading coefficient
_NEWTON_STEPS = 4
_GN_MAX_ITER = 50
_GN_STEP_TOL = 1e-13                # relative step below which Gauss-Newton stops
_LINE_SEARCH = (1.0, 0.5, 0.25, 0.125, 0.0625)
_GRID_STARTS = 8                    # phi grid of the fallback starts


# ------------------------------------------------------------------ helpers
def _lengths_and_jacobian(pose, anchors, attachments, *, hessian=False):
    """
    Cable lengths, their Jacobian and optionally their Hessians, for per-row cables.

    Parameters
    ----------
    pose : ndarray, shape (M, 3) [m, m, rad]
        One pose a row.
    anchors : ndarray, shape (M, k, 2) [m], base frame
        Anchors ``b_i`` of the row's cables.
    attachments : ndarray, shape (M, k, 2) [m], platform frame
        Attachments ``p'_i`` of the row's cables.
    hessian : bool
        Also return the second derivatives.

    Returns
    -------
    rho : ndarray, shape (M, k) [m]
    J : ndarray, shape (M, k, 3) [m/m, m/m, m/rad]
        ``d rho_i / d(x, y, phi) = u_i^T [I, E Q p'_i]``.
    H : ndarray, shape (M, k, 3, 3), only if ``hessian``
        ``d^2 rho_i = g_i g_i^T / rho_i - (u_i . Q p'_i) e_phi e_phi^T`` with
        ``g_i = u_perp_i^T [I, E Q p'_i]``.

    """
    c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])                # (M, 1)
    px, py = attachments[..., 0], attachments[..., 1]
    qx, qy = c * px - s * py, s * px + c * py                         # Q p'_i
    dx = pose[:, 0:1] + qx - anchors[..., 0]                          # P_i - b_i
    dy = pose[:, 1:2] + qy - anchors[..., 1]
    rho = np.hypot(dx, dy)                                            # rho_i = |P_i - b_i|
    safe = np.where(rho > 0.0, rho, 1.0)
    ux, uy = dx / safe, dy / safe
    J = np.stack([ux, uy, -ux * qy + uy * qx], axis=-1)
    if not hessian:
        return rho, J
    g = np.stack([-uy, ux, uy * qy + ux * qx], axis=-1)               # u_perp^T [I, E Q p']
    H = g[..., :, None] * g[..., None, :] / safe[..., None, None]
    H[..., 2, 2] -= ux * qx + uy * qy                                 # u . d^2 P / d phi^2
    return rho, J, H


def _conv(a, b):
    """Product of batched Laurent polynomials (convolution over the last axis)."""
    la, lb = a.shape[-1], b.shape[-1]
    out = np.zeros(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]) + (la + lb - 1,),
                   dtype=complex)
    for j in range(la):                       # small fixed loop over the degree
        out[..., j:j + lb] += a[..., j:j + 1] * b
    return out


def _affine(k, alpha, beta):
    """Laurent coefficients (z^-1, z^0, z^1) of ``k + alpha cos(phi) + beta sin(phi)``."""
    # cos = (z + 1/z) / 2, sin = (z - 1/z) / (2i)
    return np.stack([(alpha + 1j * beta) / 2, k + 0j, (alpha - 1j * beta) / 2], axis=-1)


def _sextic(B, d, rho):
    """
    Coefficients of ``F`` as a Laurent polynomial, powers z^-3 .. z^3.

    Parameters
    ----------
    B : ndarray, shape (M, 2, 2)
        ``b_k - b_1`` for k = 2, 3 (scaled, base frame).
    d : ndarray, shape (M, 2, 2)
        ``p'_k - p'_1`` for k = 2, 3 (scaled, platform frame).
    rho : ndarray, shape (M, 3)
        Scaled lengths.

    """
    Bx, By, dx, dy = B[..., 0], B[..., 1], d[..., 0], d[..., 1]       # (M, 2)
    # e_k = B_k - Q d_k:  x = Bx - c dx + s dy,  y = By - s dx - c dy
    ex = _affine(Bx, -dx, dy)
    ey = _affine(By, -dy, -dx)
    # |e_k|^2 = |B_k|^2 + |d_k|^2 - 2 B_k . Q d_k   (affine in v on |v| = 1)
    e2 = _affine(Bx**2 + By**2 + dx**2 + dy**2,
                 -2.0 * (Bx * dx + By * dy), -2.0 * (By * dx - Bx * dy))
    A00, A01, A10, A11 = 2 * ex[:, 0], 2 * ey[:, 0], 2 * ex[:, 1], 2 * ey[:, 1]  # A_k = 2 e_k^T
    c = e2 + (rho[:, 0:1]**2 - rho[:, 1:]**2)[..., None] * np.array([0, 1, 0])  # c_k
    D = _conv(A00, A11) - _conv(A01, A10)                             # D = det A
    w0 = _conv(A11, c[:, 0]) - _conv(A01, c[:, 1])                    # w = adj(A) c
    w1 = _conv(A00, c[:, 1]) - _conv(A10, c[:, 0])
    F = _conv(w0, w0) + _conv(w1, w1) - rho[:, 0:1]**2 * _conv(D, D)  # |w|^2 - rho_1^2 D^2
    F = 0.5 * (F + np.conj(F[:, ::-1]))                               # F is real on |z| = 1
    return F[:, 1:-1]                                                 # z^+-4 vanish exactly


def _unit_roots(F):
    """Angles of the unit-modulus roots of ``z^3 F(z)``, NaN-padded, shape (M, 6)."""
    M = F.shape[0]
    out = np.full((M, 6), np.nan)
    mag = np.abs(F)
    scale = mag.max(axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    # degree 2k after trimming vanishing outer coefficients z^+-3, z^+-2, ...
    keep = mag > _TRIM_TOL * scale[:, None]
    k_row = np.zeros(M, dtype=int)
    for k in (1, 2, 3):
        k_row[keep[:, 3 + k]] = k
    for k in (1, 2, 3):                      # small fixed loop over the degree
        rows = np.flatnonzero(k_row == k)
        if rows.size == 0:
            continue
        coef = F[rows, 3 - k:3 + k + 1]      # powers z^-k .. z^k -> z^0 .. z^2k
        m = 2 * k
        C = np.zeros((rows.size, m, m), dtype=complex)
        C[:, 1:, :-1] = np.eye(m - 1)
        C[:, :, -1] = -coef[:, :m] / coef[:, m:m + 1]                 # companion matrix
        z = np.linalg.eigvals(C)
        phi = np.where(np.abs(np.abs(z) - 1.0) < _UNIT_CIRCLE_TOL, np.angle(z), np.nan)
        out[rows, :m] = phi
    return out


def _candidates(phi, B, d, rho):
    """
    Platform points ``u = P_1 - b_1`` for candidate angles, shape (M, 6, 3, 2).

    Slot 0 is ``u = adj(A) c / det A``; where ``det A`` is small, slots 1 and 2
    hold the two intersections of the circles of cable 1 and of the better
    conditioned of cables 2, 3.

    """
    c, s = np.cos(phi), np.sin(phi)                                   # (M, 6)
    Bx, By = B[:, None, :, 0], B[:, None, :, 1]                       # (M, 1, 2)
    dx, dy = d[:, None, :, 0], d[:, None, :, 1]
    ex = Bx - c[..., None] * dx + s[..., None] * dy                   # e_k = B_k - Q d_k
    ey = By - s[..., None] * dx - c[..., None] * dy
    ck = ex**2 + ey**2 + (rho[:, None, 0:1]**2 - rho[:, None, 1:]**2)  # c_k
    D = 4.0 * (ex[..., 0] * ey[..., 1] - ey[..., 0] * ex[..., 1])     # det A
    w0 = 2.0 * (ey[..., 1] * ck[..., 0] - ey[..., 0] * ck[..., 1])    # adj(A) c
    w1 = 2.0 * (ex[..., 0] * ck[..., 1] - ex[..., 1] * ck[..., 0])
    out = np.full(phi.shape + (3, 2), np.nan)
    small = np.abs(D) < _SMALL_DET
    with np.errstate(divide='ignore', invalid='ignore'):
        out[..., 0, 0] = w0 / D                                       # u = adj(A) c / D
        out[..., 0, 1] = w1 / D
        # circle pair (1, k):  u . e_k = c_k / 2,  |u| = rho_1
        n2 = ex**2 + ey**2
        k = np.argmax(n2, axis=-1)[..., None]
        exk, eyk = (np.take_along_axis(a, k, axis=-1)[..., 0] for a in (ex, ey))
        ckk, n2k = (np.take_along_axis(a, k, axis=-1)[..., 0] for a in (ck, n2))
        along = 0.5 * ckk / n2k
        across = np.sqrt(np.maximum(rho[:, None, 0]**2 / n2k - along**2, 0.0))
        for slot, sign in ((1, 1.0), (2, -1.0)):
            out[..., slot, 0] = np.where(small, along * exk - sign * across * eyk, np.nan)
            out[..., slot, 1] = np.where(small, along * eyk + sign * across * exk, np.nan)
    out[~np.isfinite(out).all(axis=-1)] = np.nan
    return out


def _modes3(anchors, attachments, rho):
    """
    All real assembly modes of three cables given per row.

    Parameters
    ----------
    anchors : ndarray, shape (M, 3, 2) [m], base frame
        Anchors ``b_i`` of the three cables of each row.
    attachments : ndarray, shape (M, 3, 2) [m], platform frame
        Attachments ``p'_i`` of the three cables of each row.
    rho : ndarray, shape (M, 3) [m], finite, >= 0
        Their lengths.

    Returns
    -------
    poses : ndarray, shape (M, 6, 3) [m, m, rad], NaN-padded, sorted by phi
    count : ndarray, shape (M,), int

    """
    M = rho.shape[0]
    # scale to O(1) numbers: polynomial coefficients and tolerances are relative
    L = np.maximum.reduce([rho.max(axis=1),
                           np.abs(anchors - anchors[:, :1]).max(axis=(1, 2)),
                           np.abs(attachments).max(axis=(1, 2))])
    L = np.where(L > 0, L, 1.0)
    Bs = (anchors[:, 1:] - anchors[:, :1]) / L[:, None, None]          # b_k - b_1
    ds = (attachments[:, 1:] - attachments[:, :1]) / L[:, None, None]  # p'_k - p'_1
    rs = rho / L[:, None]
    phi = _unit_roots(_sextic(Bs, ds, rs))                            # (M, 6)
    u = _candidates(phi, Bs, ds, rs)                                  # (M, 6, 3, 2)
    K = 6 * 3
    cand = np.concatenate([u.reshape(M, K, 2),
                           np.repeat(phi, 3, axis=1)[..., None]], axis=-1)
    # back to the platform origin, scaled units: t = b_1 + u - Q p'_1
    p1 = attachments[:, None, 0] / L[:, None, None]                   # (M, 1, 2)
    cphi, sphi = np.cos(cand[..., 2]), np.sin(cand[..., 2])
    cand[..., 0] += anchors[:, None, 0, 0] / L[:, None] - (cphi * p1[..., 0] - sphi * p1[..., 1])
    cand[..., 1] += anchors[:, None, 0, 1] / L[:, None] - (sphi * p1[..., 0] + cphi * p1[..., 1])
    live = np.isfinite(cand).all(axis=-1)                             # (M, K)
    rows = np.nonzero(live)[0]
    X = cand[live]                                                    # (m, 3), scaled
    Ba = anchors[rows] / L[rows, None, None]
    Pa = attachments[rows] / L[rows, None, None]
    r_target = rs[rows]
    eye_mu = 1e-13 * np.eye(3)
    for _ in range(_NEWTON_STEPS):           # Newton on rho_hat(x) = rho
        r_hat, J = _lengths_and_jacobian(X, Ba, Pa)
        f = r_hat - r_target
        JT = np.swapaxes(J, -1, -2)
        X = X - np.linalg.solve(JT @ J + eye_mu, (JT @ f[..., None]))[..., 0]
    r_hat, _ = _lengths_and_jacobian(X, Ba, Pa)
    res = np.full((M, K), np.inf)
    res[live] = np.abs(r_hat - r_target).max(axis=1)
    cand[live] = X
    cand[live, 2] = wrap_angle(X[:, 2])
    ok = res < _RESIDUAL_TOL
    # compact to the valid candidates (usually <= 6 a row) before the pairwise test
    first = np.argsort(~ok, axis=1, kind='stable')[:, :max(int(ok.sum(axis=1).max()), 1)]
    ok = np.take_along_axis(ok, first, axis=1)
    res = np.take_along_axis(res, first, axis=1)
    cand = np.take_along_axis(cand, first[..., None], axis=1)
    # remove duplicates: keep a candidate unless an earlier valid one is the same mode
    K = cand.shape[1]
    diff = np.abs(cand[:, :, None, :] - cand[:, None, :, :])          # (M, K, K, 3)
    diff[..., 2] = np.minimum(diff[..., 2], 2.0 * np.pi - diff[..., 2])
    with np.errstate(invalid='ignore'):
        same = diff.max(axis=-1) < _DUPLICATE_TOL
    earlier = np.tril(np.ones((K, K), dtype=bool), -1)
    ok &= ~(same & earlier & ok[:, None, :]).any(axis=-1)
    # at most six genuine modes: keep the six best residuals, then sort by phi
    res = np.where(ok, res, np.inf)
    best = np.argsort(res, axis=1, kind='stable')[:, :MAX_ASSEMBLY_MODES]
    ok = np.take_along_axis(ok, best, axis=1)
    poses = np.full((M, MAX_ASSEMBLY_MODES, 3), np.nan)
    poses[:, :best.shape[1]] = np.take_along_axis(cand, best[..., None], axis=1)
    ok = np.pad(ok, ((0, 0), (0, MAX_ASSEMBLY_MODES - ok.shape[1])))
    poses[~ok] = np.nan
    order = np.argsort(np.where(ok, poses[..., 2], np.inf), axis=1, kind='stable')
    poses = np.take_along_axis(poses, order[..., None], axis=1)
    poses[..., :2] *= L[:, None, None]
    return poses, ok.sum(axis=1)


def _as_lengths(lengths, n, name='lengths'):
    """Validate a (k,) or (N, k) lengths array; NaN allowed, negative or inf not."""
    a = np.asarray(lengths, dtype=float)
    if a.ndim not in (1, 2) or a.shape[-1] != n:
        raise ValueError(f'{name}: expected shape ({n},) or (N, {n}), got {a.shape}')
    if np.isinf(a).any() or (a < 0).any():
        raise ValueError(f'{name}: cable lengths must be finite and >= 0 (NaN = missing)')
    return a


# ---------------------------------------------------------------- public API
def assembly_modes(geometry, lengths, *, cables=None):
    """
    Compute every real assembly mode of three cables (planar 3-RPR direct kinematics).

    Solves Eq. (1) for three cables exactly: ``rho_i = |t + Q(phi) p'_i - b_i|``,
    ``i`` in ``cables``.  The problem reduces to a sextic in ``z = exp(i phi)``
    (Gosselin, Sefrioui and Richard 1992), see the module docstring; each root on
    the unit circle gives a candidate, polished by Newton steps and kept only if
    it reproduces the three lengths to ``1e-9`` times the size of the robot.

    Parameters
    ----------
    geometry : Geometry
        The robot.
    lengths : array_like, shape (3,), (N, 3), (n,) or (N, n) [m]
        Cable lengths, >= 0.  If the last axis has ``geometry.n`` entries, column
        ``j`` is the length of cable ``j`` and ``cables`` selects three columns
        (this reading wins when ``geometry.n == 3``).  Otherwise the last axis
        has 3 entries, the lengths of cables ``cables[0], cables[1],
        cables[2]`` in that order.  A row with a NaN among the three used
        lengths has no mode.
    cables : sequence of 3 int, optional
        Distinct cable indices into ``geometry`` (default ``(0, 1, 2)``).

    Returns
    -------
    poses : ndarray, shape (N, 6, 3) or (6, 3) [m, m, rad], base frame
        The assembly modes ``(x, y, phi)``, phi in (-pi, pi], sorted by phi,
        padded with NaN rows.
    count : ndarray, shape (N,), int, or int
        Number of modes found (0 .. 6).

    Raises
    ------
    ValueError
        On a bad shape, bad cable indices, or negative / infinite lengths.

    Notes
    -----
    An architecturally singular robot (e.g. coincident attachment points, where
    ``phi`` is undetermined) has no isolated modes: count 0.

    Examples
    --------
    >>> g = Geometry.from_yaml('config/default_robot.yaml')      # doctest: +SKIP
    >>> rho, _ = g.inverse_kinematics([1.0, 1.0, 0.1])            # doctest: +SKIP
    >>> poses, count = assembly_modes(g, rho)                     # doctest: +SKIP

    """
    n = geometry.n
    idx = np.arange(3) if cables is None else np.asarray(cables)
    if idx.shape != (3,) or not np.issubdtype(idx.dtype, np.integer) \
            or len(set(idx.tolist())) != 3 or idx.min() < 0 or idx.max() >= n:
        raise ValueError(f'cables: expected 3 distinct cable indices in [0, {n}), got {cables!r}')
    a = np.asarray(lengths, dtype=float)
    if a.ndim in (1, 2) and a.shape[-1] == n:
        a = _as_lengths(a, n)[..., idx]
    else:
        a = _as_lengths(a, 3)
    single = a.ndim == 1
    rho = np.atleast_2d(a)
    N = rho.shape[0]
    poses = np.full((N, MAX_ASSEMBLY_MODES, 3), np.nan)
    count = np.zeros(N, dtype=int)
    good = np.isfinite(rho).all(axis=1)
    if good.any():
        M = int(good.sum())
        B = np.broadcast_to(geometry.anchors[idx], (M, 3, 2))
        P = np.broadcast_to(geometry.attachments[idx], (M, 3, 2))
        poses[good], count[good] = _modes3(B, P, rho[good])
    if single:
        return poses[0], int(count[0])
    return poses, count


def _default_mode_score(geometry, poses):
    """Rank modes without a guess: inside the workspace first, then smallest |phi|."""
    score = np.abs(poses[..., 2])                                     # [rad]
    if geometry.workspace is not None:
        (x0, x1), (y0, y1) = geometry.workspace
        inside = (poses[..., 0] >= x0) & (poses[..., 0] <= x1) \
            & (poses[..., 1] >= y0) & (poses[..., 1] <= y1)
        score = score + np.where(inside, 0.0, 10.0)                   # any inside beats outside
    return np.where(np.isfinite(score), score, np.inf)


def _guess_distance(poses, guess):
    """Squared distance ``|dt|^2 + (ORIENTATION_WEIGHT_M * dphi)^2`` [m^2] to a guess."""
    d = poses - guess[:, None, :]
    dphi = wrap_angle(d[..., 2])
    dist = d[..., 0]**2 + d[..., 1]**2 + (ORIENTATION_WEIGHT_M * dphi)**2
    return np.where(np.isfinite(dist), dist, np.inf)


def _pick(poses, score):
    """Row-wise pose of least score (inf = absent), shape (N, 3), and whether any."""
    k = np.argmin(score, axis=1)
    ok = np.isfinite(np.take_along_axis(score, k[:, None], axis=1)[:, 0])
    pose = np.take_along_axis(poses, k[:, None, None], axis=1)[:, 0]
    pose[~ok] = np.nan
    return pose, ok


def solve_lengths(geometry, lengths, *, length_stddev, initial_guess=None, exact_three=False):
    r"""
    Estimate the pose from cable lengths alone (Sect. 3).

    With exactly three lengths present in a row, the pose is one of the exact
    assembly modes (:func:`assembly_modes`).  With more, it minimises the
    weighted least-squares cost

    .. math::
        \chi^2(x) = \sum_{i\ \mathrm{present}}
            \left(\frac{\lVert t + Q(\phi) p'_i - b_i \rVert - \rho_i}
                        {\sigma_i}\right)^2

    by Newton / Gauss-Newton with a backtracking line search, started from every
    assembly mode of the first three and of the last three present cables (or,
    where noise leaves neither triple an exact mode, from a grid of phi with a
    linear estimate of t), and from ``initial_guess``.

    Branch choice, where several modes or minima exist:

    * with a guess, the candidate nearest to it in
      ``|dt|^2 + (0.5 m * wrap(dphi))^2``; for more than three cables only among
      minima whose cost is within ``CHI2_MARGIN`` (1.0) of the least cost;
    * without a guess (or a NaN guess row): for three cables the mode inside
      ``geometry.workspace`` (when set) of smallest ``|phi|``, i.e. the platform
      closest to its reference orientation, which excludes the flipped and
      crossed-cable modes of a working robot; for more cables the least cost.

    Parameters
    ----------
    geometry : Geometry
        The robot, n cables.
    lengths : array_like, shape (n,) or (N, n) [m]
        Measured lengths, NaN = missing; rows may differ in what is missing.
    length_stddev : ndarray, shape (n,) [m]
        Standard deviation per cable, > 0 (validated by the caller).
    initial_guess : array_like, shape (3,) or (N, 3) [m, m, rad], optional
        Pose used to choose the branch; NaN rows count as no guess.
    exact_three : bool or array_like of bool, shape (N,)
        Rows with exactly three lengths and no exact assembly mode (noise took
        the platform beyond a fold): False (default) gives their least-squares
        pose, True gives ``ok = False`` without searching.  That pose has a
        singular Jacobian (``J^T W f = 0`` with ``f != 0`` and J square), so a
        caller that needs an observable pose (the fusion) skips the search.

    Returns
    -------
    pose : ndarray, shape (N, 3) or (3,) [m, m, rad], base frame
        Estimate, phi in (-pi, pi]; NaN where not ``ok``.
    ok : ndarray, shape (N,), bool, or bool
        False where fewer than three lengths are present or no solution exists
        (inconsistent lengths).

    Raises
    ------
    ValueError
        On bad shapes or negative / infinite lengths.

    """
    n = geometry.n
    a = _as_lengths(lengths, n)
    single = a.ndim == 1
    rho = np.atleast_2d(a)
    N = rho.shape[0]
    sigma = np.broadcast_to(np.asarray(length_stddev, dtype=float), (n,))
    guess = None
    if initial_guess is not None:
        g = np.asarray(initial_guess, dtype=float)
        if g.shape not in ((3,), (N, 3)):
            raise ValueError(f'initial_guess: expected shape (3,) or ({N}, 3), got {g.shape}')
        guess = np.broadcast_to(g, (N, 3)).copy()
        guess[~np.isfinite(guess).all(axis=1)] = np.nan
    present = np.isfinite(rho)
    n_present = present.sum(axis=1)
    pose = np.full((N, 3), np.nan)
    ok = np.zeros(N, dtype=bool)
    if n >= 3:
        # per row, the first three and the last three present cables
        order = np.argsort(~present, axis=1, kind='stable')           # present first
        first3 = order[:, :3]
        last3 = np.take_along_axis(order, np.clip(n_present[:, None] - 3 + np.arange(3),
                                                  0, n - 1), axis=1)
        three = n_present == 3
        if three.any():
            r = np.flatnonzero(three)
            modes, _ = _modes3(geometry.anchors[first3[r]], geometry.attachments[first3[r]],
                               np.take_along_axis(rho[r], first3[r], axis=1))
            score = _default_mode_score(geometry, modes)
            if guess is not None:
                has = np.isfinite(guess[r]).all(axis=1)
                score[has] = _guess_distance(modes[has], guess[r][has])
            pose[r], ok[r] = _pick(modes, score)
        # Noise can leave three lengths with no exact assembly mode (circles that
        # no longer meet): fall back to the least-squares pose of those three
        # (unless exact_three: that pose is singular).
        more = (n_present > 3) | (three & ~ok & ~np.broadcast_to(exact_three, (N,)))
        if more.any():
            r = np.flatnonzero(more)
            if n <= 5:
                # every triple of cables (<= 10): the multi-start does not depend on
                # the cable order; a triple with a missing cable gives no mode
                triples = _all_triples(n, r.size)
            else:
                triples = [first3[r], last3[r]]
            pose[r], ok[r] = _solve_redundant(geometry, rho[r], present[r], sigma, triples,
                                              None if guess is None else guess[r])
    pose[ok, 2] = wrap_angle(pose[ok, 2])
    if single:
        return pose[0], bool(ok[0])
    return pose, ok


def _solve_redundant(geometry, rho, present, sigma, triples, guess):
    """Multi-start weighted Gauss-Newton for rows with more than three lengths."""
    X_all, cost = _redundant_minima(geometry, rho, present, sigma, triples, guess)
    score = cost
    if guess is not None:
        has = np.isfinite(guess).all(axis=1)
        best = cost.min(axis=1, keepdims=True)
        near = np.where(cost <= best + CHI2_MARGIN, _guess_distance(X_all, guess), np.inf)
        score = np.where(has[:, None], near, cost)
    return _pick(X_all, score)


def _all_triples(n, rows):
    return [np.broadcast_to(np.array(c), (rows, 3)) for c in itertools.combinations(range(n), 3)]


def _redundant_minima(geometry, rho, present, sigma, triples, guess):
    """Refined multi-start poses (N, S, 3) and their chi-square (N, S)."""
    N, n = rho.shape
    starts = []
    for tri in triples:
        modes, _ = _modes3(geometry.anchors[tri], geometry.attachments[tri],
                           np.take_along_axis(rho, tri, axis=1))
        starts.append(modes)
    # grid starts only where no triple gave an exact mode (noisy, inconsistent triples)
    no_mode = ~np.isfinite(np.concatenate(starts, axis=1)).all(axis=-1).any(axis=1)
    grid = np.full((N, _GRID_STARTS, 3), np.nan)
    if no_mode.any():
        grid[no_mode] = _grid_starts(geometry, rho[no_mode], present[no_mode])
    starts.append(grid)
    if guess is not None:
        starts.append(guess[:, None, :])
    X0 = np.concatenate(starts, axis=1)                               # (N, S, 3)
    S = X0.shape[1]
    live = np.isfinite(X0).all(axis=-1)
    rows = np.nonzero(live)[0]
    W = np.where(present, 1.0 / sigma, 0.0)[rows]                     # (m, n), 0 = missing
    target = np.where(present, rho, 0.0)[rows]
    B = np.broadcast_to(geometry.anchors, (rows.size, n, 2))
    P = np.broadcast_to(geometry.attachments, (rows.size, n, 2))
    X = _gauss_newton(X0[live], B, P, target, W)
    r_hat, _ = _lengths_and_jacobian(X, B, P)
    cost = np.full((N, S), np.inf)
    cost[live] = np.sum((W * (r_hat - target))**2, axis=1)            # chi^2 = sum (r / s)^2
    cost[~np.isfinite(cost)] = np.inf
    X_all = np.full((N, S, 3), np.nan)
    X_all[live] = X
    X_all[..., 2] = wrap_angle(X_all[..., 2])
    return X_all, cost


def _grid_starts(geometry, rho, present, n_phi=_GRID_STARTS):
    """
    Build starts for noisy lengths without an exact mode: phi on a grid, t linear.

    For a fixed ``phi`` with ``e_i = b_i - Q p'_i``, subtracting the mean (over
    the present cables) of ``|t|^2 - 2 e_i . t + |e_i|^2 = rho_i^2`` leaves the
    linear least-squares problem ``-2 (e_i - e_bar) . t = rho_i^2 - |e_i|^2 - mean``.

    Returns
    -------
    ndarray, shape (N, n_phi, 3) [m, m, rad]

    """
    N = rho.shape[0]
    phi = np.linspace(-np.pi, np.pi, n_phi, endpoint=False)           # (G,)
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]                 # (G, 1)
    px, py = geometry.attachments[:, 0], geometry.attachments[:, 1]
    ex = geometry.anchors[:, 0] - (c * px - s * py)                   # e_i = b_i - Q p'_i
    ey = geometry.anchors[:, 1] - (s * px + c * py)                   # (G, n)
    m = present[:, None, :].astype(float)                             # (N, 1, n)
    cnt = m.sum(axis=-1, keepdims=True)
    rhs = np.where(present, rho, 0.0)[:, None, :]**2 - (ex**2 + ey**2)
    rhs = (rhs - (m * rhs).sum(-1, keepdims=True) / cnt) * m
    ax = -2.0 * (ex - (m * ex).sum(-1, keepdims=True) / cnt) * m      # (N, G, n)
    ay = -2.0 * (ey - (m * ey).sum(-1, keepdims=True) / cnt) * m
    H = np.stack([np.stack([(ax * ax).sum(-1), (ax * ay).sum(-1)], -1),
                  np.stack([(ax * ay).sum(-1), (ay * ay).sum(-1)], -1)], -2)
    g = np.stack([(ax * rhs).sum(-1), (ay * rhs).sum(-1)], -1)[..., None]
    H = H + 1e-12 * (np.trace(H, axis1=-2, axis2=-1)[..., None, None] + 1.0) * np.eye(2)
    t = np.linalg.solve(H, g)[..., 0]                                 # normal equations
    return np.concatenate([t, np.broadcast_to(phi[None, :, None], (N, n_phi, 1))], axis=-1)


def _gauss_newton(X, B, P, target, W):
    """
    Weighted Newton / Gauss-Newton with a vectorised backtracking line search.

    Minimises ``sum_i (W_i (rho_i(x) - target_i))^2`` per row.  The full Newton
    Hessian (with the residual-curvature term) is used where it is positive
    definite: near ``phi = 0`` of robots with a platform similar to the base,
    ``phi`` is weakly observable and plain Gauss-Newton converges slowly there.

    Parameters
    ----------
    X : ndarray, shape (m, 3) [m, m, rad]
        Starts.
    B, P : ndarray, shape (m, n, 2) [m]
        Anchors (base frame) and attachments (platform frame).
    target : ndarray, shape (m, n) [m]
        Measured lengths (any finite value where missing).
    W : ndarray, shape (m, n) [1/m]
        Weights ``1 / sigma_i``, 0 for missing cables.

    Returns
    -------
    ndarray, shape (m, 3), the local minima (phi not wrapped)

    """
    X = X.copy()
    scale = np.maximum(np.abs(B).max(axis=(1, 2)), 1.0)               # [m]
    active = np.ones(X.shape[0], dtype=bool)
    for _ in range(_GN_MAX_ITER):
        if not active.any():
            break
        a = np.flatnonzero(active)
        Xa, Ba, Pa, Ta, Wa = X[a], B[a], P[a], target[a], W[a]
        r_hat, J, Hr = _lengths_and_jacobian(Xa, Ba, Pa, hessian=True)
        f = Wa * (r_hat - Ta)                                         # weighted residual
        Jw = Wa[..., None] * J
        JT = np.swapaxes(Jw, -1, -2)
        H_gn = JT @ Jw                                                # J^T W J
        H = H_gn + np.einsum('mk,mkij->mij', Wa * f, Hr)              # + sum w r d^2 rho
        # Newton where its Hessian is positive definite, Gauss-Newton elsewhere
        tr = np.trace(H_gn, axis1=-2, axis2=-1)
        pd = np.linalg.eigvalsh(H)[:, 0] > 1e-10 * tr
        H = np.where(pd[:, None, None], H, H_gn)
        mu = 1e-14 * tr[:, None, None] * np.eye(3)
        dX = -np.linalg.solve(H + mu, JT @ f[..., None])[..., 0]      # H dx = -J^T W f
        cost0 = np.sum(f**2, axis=1)
        # first step length that does not increase the cost beyond rounding
        slack = cost0 + 1e-12 * cost0 + 1e-300
        best_alpha = np.zeros(a.size)
        for alpha in _LINE_SEARCH:           # small fixed loop over step lengths
            r_try, _ = _lengths_and_jacobian(Xa + alpha * dX, Ba, Pa)
            c_try = np.sum((Wa * (r_try - Ta))**2, axis=1)
            take = (best_alpha == 0.0) & (c_try <= slack)
            best_alpha[take] = alpha
        step = best_alpha[:, None] * dX
        X[a] = Xa + step
        small = np.abs(dX[:, :2]).max(axis=1) <= _GN_STEP_TOL * scale[a]
        small &= np.abs(dX[:, 2]) <= _GN_STEP_TOL
        stuck = best_alpha == 0.0
        active[a[small | stuck]] = False
    return X
