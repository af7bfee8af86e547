r"""
Forward-kinematics estimators of a planar CDPM: the paper's and the project's best.

``estimate`` is the one entry point (API fixed in DESIGN.md).  Methods:

``'lengths'``
    Sect. 3: cable lengths only (all 3-RPR assembly modes for three cables,
    weighted nonlinear least squares for more); see :mod:`cdpm_fk.core.lengths`.
``'angles'``
    Sect. 4: the closed-form angle-only least squares of Eq. (5)-(7), unweighted
    as published, solved exactly on the unit circle (least-cost real root).
``'three_components'``
    Sect. 5.1: X and Y loop-closure components of one cable and the better
    conditioned component of a second one; three equations, closed form.
``'paper'``
    Sect. 5.2 as published (Eq. 10b sign fixed): weighted loop closure in the
    half-angle ``T = tan(phi/2)``, propagation-of-variance weights.  Kept as
    the comparison point: it minimises ``(1 + T^2)^2`` times the weighted cost,
    which biases phi toward 0 and breaks down near +-180 deg (NOTES.md).
``'fusion'`` (default)
    Maximum likelihood under Gaussian length and angle noise with per-cable
    standard deviations, from every present measurement:

    .. math::
        \hat x = \arg\min_x \sum_i \frac{(\rho_i - \rho_i(x))^2}{\sigma_{\rho,i}^2}
        + \frac{\mathrm{wrap}(\theta_i - \theta_i(x))^2}{\sigma_{\theta,i}^2}

    started from the exact global minimiser of the propagation-of-variance
    weighted loop closure (no half-angle: :mod:`cdpm_fk.core.loop_closure`), then
    Gauss-Newton on the raw residuals.  Its covariance is the inverse Fisher
    information at the estimate (the Cramer-Rao bound, which it attains), and a
    chi-square test with single-fault exclusion guards it (:mod:`cdpm_fk.core.integrity`).

Every method accepts (n,) or (N, n) inputs, NaN = missing, and is vectorised
over N.  No rclpy here.
"""

from dataclasses import dataclass
import math

import numpy as np

from . import integrity
from .fastpath import fusion_single, refine_lengths_only, SINGULAR_THREE
from .geometry import wrap_angle
from .loop_closure import (minimise_on_circle, paper_half_angle_minimiser, pose_from_v,
                           reduce_weighted)

__all__ = ['Estimate', 'estimate', 'METHODS', 'STATUSES']

METHODS = ('lengths', 'angles', 'three_components', 'paper', 'fusion')
#: ``ok``: consistent; ``excluded``: one gross fault found and excluded;
#: ``inconsistent``: chi-square test failed and no single exclusion explains it
#: (covariance inflated by chi2/dof); ``unobservable``: no pose (NaN), the
#: information is singular or the measurements too few; ``unconverged``: no
#: pose (NaN), no start led Newton to a minimum (e.g. every solution of three
#: angles has a ray pointing away from its platform point).
STATUSES = ('ok', 'excluded', 'inconsistent', 'unobservable', 'unconverged')

# Stop when the applied step has dx^T H dx <= tol * chi2 + _ABS_TOL: a full Newton
# step that small, in the quadratic regime, leaves ~K * 1e-6 chi2 sigma (K ~ 0.2 on
# the 4-cable robot); any other step (Gauss-Newton, or slow convergence near a
# singular optimum) must be smaller.  The regime is quadratic where the step is at
# most _CONTRACTION times the one before it.
_NEWTON_TOL, _REL_TOL, _ABS_TOL = 1e-6, 1e-12, 1e-20
_CONTRACTION = 1e-2
_WELL_POSED = 1e-6        # ... and where the information's pivots keep this of their diagonal
_MAX_ITER = 60
_CHUNK_ROWS = 8192        # batch rows per vectorised pass
_NEWTON_BLOCK = 2048      # ... and per Newton iteration (fits the L2 cache)
_MIRROR_MARGIN = 25.0     # refine the mirror candidate too when it is this close
_SAME_POSE_CHI2 = 16.27   # chi2_3(0.999): two exclusions giving poses this close agree
_GUESS_MARGIN = 9.0       # a fit away from the guess must be better by this to win
_EXPLAIN_MARGIN = 9.0     # a rival exclusion fitting worse by this (likelihood 1:90) loses
_AMBIGUITY = 9.0          # a second minimum this close in chi2 is covered by the covariance
_SAME_MINIMUM = 1e-6      # two fits this close (d^T A d, i.e. 1e-3 sigma) are one minimum
_JOIN = 0.01              # a second start this close (0.1 sigma) to the first fit joins it
_PROFILE_K = np.arange(-8.0, 9.0)   # lengths only: profile at phi_hat + k sigma_phi
_PROFILE_ITER = 4
_PROFILE_STEP = np.radians(5.0)     # ... and every 5 deg around the circle beyond that
_PROFILE_FAR = np.arange(_PROFILE_STEP, np.pi, _PROFILE_STEP)
_PROFILE_FAR = np.concatenate([-_PROFILE_FAR[::-1], _PROFILE_FAR])   # offsets around the circle
_SCALAR_ROWS = 4          # twin minima refined on the scalar path up to this many rows


@dataclass(frozen=True, eq=False)
class Estimate:
    """
    Result of :func:`estimate`; arrays have a leading N axis for batch input.

    Attributes
    ----------
    pose : ndarray, shape (3,) or (N, 3) [m, m, rad], base frame
        ``(x, y, phi)``, phi in (-pi, pi]; NaN where not valid.
    covariance : ndarray, shape (3, 3) or (N, 3, 3) [m^2, m^2 rad, rad^2]
        Symmetric positive definite where valid; NaN elsewhere.
    valid : bool or ndarray of bool, shape (N,)
    status : str or ndarray of str, shape (N,)
        One of :data:`STATUSES`.
    chi2 : float or ndarray, shape (N,)
        Sum of squared whitened residuals of the used measurements at the pose.
    dof : int or ndarray, shape (N,)
        Used measurements minus 3.
    excluded_lengths, excluded_angles : ndarray of bool, shape (n,) or (N, n)
        Measurements excluded by the fault test.
    used_lengths, used_angles : ndarray of bool, shape (n,) or (N, n)
        Measurements the estimate is computed from.
    method : str

    """

    pose: np.ndarray
    covariance: np.ndarray
    valid: np.ndarray
    status: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    excluded_lengths: np.ndarray
    excluded_angles: np.ndarray
    used_lengths: np.ndarray
    used_angles: np.ndarray
    method: str

    def excluded_names(self, geometry):
        """Names of the excluded measurements (single estimate), e.g. ``'cable_2/angle'``."""
        if np.ndim(self.valid) != 0:
            raise ValueError('excluded_names is for a single estimate; index the batch first')
        return ([f'{nm}/length' for nm, e in zip(geometry.names, self.excluded_lengths) if e]
                + [f'{nm}/angle' for nm, e in zip(geometry.names, self.excluded_angles) if e])


# ----------------------------------------------------------------------- input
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


# ----------------------------------------------------------- linear algebra 3x3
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


def _chol3_solve(Lf, b):
    """Solve ``L L^T x = b`` for factors (6, N) and right-hand sides b (3, N)."""
    l11, l21, l31, l22, l32, l33 = Lf
    with np.errstate(invalid='ignore', divide='ignore'):
        y1 = b[0] / l11                                # L y = b
        y2 = (b[1] - l21 * y1) / l22
        y3 = (b[2] - l31 * y1 - l32 * y2) / l33
        x3 = y3 / l33                                  # L^T x = y
        x2 = (y2 - l32 * x3) / l22
        x1 = (y1 - l21 * x2 - l31 * x3) / l11
    return np.stack([x1, x2, x3])


def _sym3(A6):
    """Symmetric (N, 3, 3) matrices from their upper entries (6, N) (00 01 02 11 12 22)."""
    return A6[[0, 1, 2, 1, 3, 4, 2, 4, 5]].T.reshape(-1, 3, 3)


def _symmetric(C):
    """``(C + C^T) / 2`` over the last two axes."""
    return 0.5 * (C + np.swapaxes(C, -1, -2))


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


# ------------------------------------------------------------ ML machinery
class _Fit:
    """Pose, information (6, N upper entries) and its Cholesky factor, chi-square (batch)."""

    __slots__ = ('x', 'A', 'chol', 'pd', 'chi2', 'm', 'joined')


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


def _newton_terms(geometry, x, Lt, cos_t, sin_t, wlt, wat, alt=None, aat=None, sal=None):
    r"""
    Chi-square, gradient, information and full Hessian at poses x (3, N) in one pass.

    Measurements come cable-major (n, N): lengths ``Lt``, the cosine ``cos_t`` and
    sine ``sin_t`` of the angles, and weights ``wlt``, ``wat`` equal to ``1/sigma``
    where used and 0 elsewhere (``alt``, ``aat``, ``sal``: ``wlt**2``, ``wat**2``
    and ``alt.sum(0)``, computed when not given).  With the whitened residuals
    ``e`` and Jacobian ``J`` of :func:`_evaluate` this returns ``chi2 = e^T e``,
    ``b = J^T e`` (3, N), and the upper entries (6, N) of the Fisher information
    ``A = J^T J`` and of the Hessian ``A - S`` of ``chi2 / 2``, where
    ``S = sum_k e_k w_k d^2 h_k / dx^2`` from

    .. math::
        \nabla^2 \rho_i = \rho_i j_\theta j_\theta^T - (u_i \cdot q_i) e_\phi e_\phi^T,
        \quad
        \nabla^2 \theta_i = -(j_\theta j_\rho^T + j_\rho j_\theta^T) / \rho_i
        - (u_{\perp i} \cdot q_i / \rho_i) e_\phi e_\phi^T

    (``q_i = Q p'_i``; ``j_rho = w = (u, u_perp . E q)``, ``j_theta = v / rho``,
    ``v = (u_perp, u . q)``).  Per cable, with ``a = w_l^2``, ``b = w_a^2 / rho^2``,
    the length and angle residuals over their variances ``f_l`` and ``f_a``
    (the angle one over rho too), these regroup as

    .. math::
        A_i = a w w^T + b v v^T, \quad
        A_i - S_i = a w w^T + (b - f_l / \rho) v v^T + (f_a / \rho)(v w^T + w v^T)
        + (f_l\, u \cdot q - f_a\, j_{\rho\phi}) e_\phi e_\phi^T,

    and as the xy blocks of ``w w^T`` and ``v v^T`` are ``u u^T`` and
    ``I - u u^T``, the 11 entries follow from the 00 entries and the traces.
    Entry order of the 6-vectors: 00, 01, 02, 11, 12, 22 (views of one array).
    """
    if alt is None:
        alt, aat = wlt * wlt, wat * wat
        sal = alt.sum(0)
    c, s = np.cos(x[2]), np.sin(x[2])
    px, py = geometry.attachments[:, 0:1], geometry.attachments[:, 1:2]    # (n, 1)
    qx = c * px - s * py                                   # Q p'_i, (n, N)
    qy = s * px + c * py
    dx = qx + (x[0] - geometry.anchors[:, 0:1])
    dy = qy + (x[1] - geometry.anchors[:, 1:2])
    ir = dx * dx
    ir += dy * dy
    np.sqrt(ir, out=ir)                                    # rho (np.hypot is 10x slower)
    el = (Lt - ir) * wlt                                   # whitened length residuals
    np.divide(1.0, ir, out=ir)                             # 1 / rho
    ux, uy = dx * ir, dy * ir
    jr = uy * qx - ux * qy                                 # d rho / d phi
    jt = ux * qx + uy * qy                                 # rho d theta / d phi = u . q
    # wrap(theta_meas - theta) as the angle from u to u_meas: no wrap, one atan2
    ea = np.arctan2(sin_t * ux - cos_t * uy, cos_t * ux + sin_t * uy) * wat
    terms = np.empty((16,) + Lt.shape)                     # per-cable summands
    np.multiply(el, el, out=terms[0])
    terms[0] += ea * ea
    fl = el * wlt                                          # (z - h) / sigma^2, lengths
    fa = ea * wat * ir                                     # ... angles, over rho
    np.multiply(fl, ux, out=terms[1])                      # b = f_l w + f_a v
    terms[1] -= fa * uy
    np.multiply(fl, uy, out=terms[2])
    terms[2] += fa * ux
    np.multiply(fl, jr, out=terms[3])
    terms[3] += fa * jt
    be = aat * ir * ir                                     # angle information weight
    ka = fa * ir
    c1 = be - fl * ir                                      # v v^T weight of A - S
    uxx, uxy = ux * ux, ux * uy
    d = alt - be
    np.multiply(d, uxx, out=terms[4])                      # A: xy block
    terms[4] += be
    np.multiply(d, uxy, out=terms[5])
    terms[7] = be                                          # (trace part, fixed below)
    aj, bj = alt * jr, be * jt
    np.multiply(aj, ux, out=terms[6])                      # A: phi column
    terms[6] -= bj * uy
    np.multiply(aj, uy, out=terms[8])
    terms[8] += bj * ux
    np.multiply(aj, jr, out=terms[9])
    terms[9] += bj * jt
    d = alt - c1
    np.multiply(d, uxx, out=terms[10])                     # A - S: xy block
    terms[10] += c1
    terms[10] -= 2.0 * ka * uxy
    np.multiply(d, uxy, out=terms[11])
    terms[11] += ka * (2.0 * uxx - 1.0)
    terms[13] = c1
    aj += ka * jt                                          # A - S: phi column
    bj = c1 * jt + ka * jr
    np.multiply(aj, ux, out=terms[12])
    terms[12] -= bj * uy
    np.multiply(aj, uy, out=terms[14])
    terms[14] += bj * ux
    np.multiply(aj, jr, out=terms[15])
    terms[15] += bj * jt + fl * jt - fa * jr
    out = terms.sum(1)                                     # (16, N)
    out[7] += sal - out[4]                                 # 11 = trace - 00
    out[13] += sal - out[10]
    return out[0], out[1:4], out[4:10], out[10:16]


def _gauss_newton(geometry, x0, L, T, wl, wa, max_iter=_MAX_ITER, target=None, cos_sin=None):
    """
    Minimise the raw-residual chi-square from x0 (N, 3); batch, masked.

    Newton steps on the full Hessian ``A - S`` (quadratic convergence: two
    evaluations from the loop-closure start for most rows), Gauss-Newton steps
    on the Fisher information ``A = J^T J`` where the full Hessian is not
    positive definite, and step halving where the cost went up.  A row stops
    once its step is small, ``dx^T (A - S) dx <= _NEWTON_TOL chi2 + _ABS_TOL``
    for a Newton step taken where convergence is seen to be quadratic (the step
    at most ``_CONTRACTION`` times the last one: what is left is then ~1e-6 of
    the step's own size, in standard deviations) and the information well posed
    (Cholesky pivots above ``_WELL_POSED`` of their diagonal), and
    ``_REL_TOL`` otherwise (Gauss-Newton, the first step, a singular optimum;
    invariant to a common scaling of the standard deviations).  That last step
    is applied; the information reported is that of the last evaluation, one
    step (of at most ``1e-3 sqrt(chi2)`` standard deviations) before the
    returned pose, and the chi-square the quadratic
    model's at the returned pose, ``chi2 - dx^T b`` (a row that runs out of
    iterations keeps its last evaluated one).  Rows are processed cable-major
    ``(n, N)`` and the finished ones dropped each iteration (in blocks of
    ``_NEWTON_BLOCK`` rows when there is no target).

    With ``target = (x, chol)``, a fit already found for each row (pose and
    information factor), a row that steps to within ``_JOIN`` (``d^T A d``)
    of it stops and is flagged ``joined``: it is running into the same minimum.
    ``cos_sin``, optional: the cosines and sines of T transposed, (n, N) each.
    """
    N, n = L.shape
    if N > _NEWTON_BLOCK and target is None:
        # rows are independent: blocks whose working set stays in the L2 cache
        # (the Newton kernel is memory bound: 2x faster per row at 2048 rows than
        # at 8192).  Not for second starts: few of their rows need many
        # iterations, and one such tail costs less than one per block.
        parts = [_gauss_newton(geometry, x0[k:k + _NEWTON_BLOCK], L[k:k + _NEWTON_BLOCK],
                               T[k:k + _NEWTON_BLOCK], wl[k:k + _NEWTON_BLOCK],
                               wa[k:k + _NEWTON_BLOCK], max_iter, None,
                               None if cos_sin is None else (
                                   cos_sin[0][:, k:k + _NEWTON_BLOCK],
                                   cos_sin[1][:, k:k + _NEWTON_BLOCK]))
                 for k in range(0, N, _NEWTON_BLOCK)]
        fit = _Fit()
        for f in _Fit.__slots__:
            setattr(fit, f, np.concatenate([getattr(p, f) for p in parts],
                                           axis=-1 if f in ('A', 'chol') else 0))
        return fit
    x = np.array(x0, dtype=float)
    live = np.all(np.isfinite(x), axis=-1)
    x[~live] = 0.0
    fit = _Fit()
    fit.x = x
    fit.A, fit.chol = np.zeros((6, N)), np.full((6, N), np.nan)
    fit.pd = np.zeros(N, dtype=bool)
    fit.chi2 = np.full(N, np.inf)
    fit.m = (wl > 0.0).sum(-1) + (wa > 0.0).sum(-1)
    fit.joined = np.zeros(N, dtype=bool)
    idx = np.flatnonzero(live)                             # rows still iterating
    # state is pose-major (3, k) and measurements cable-major (n, k)
    tx, tchol = (None, None) if target is None else (target[0][idx].T, target[1][:, idx])
    xa = x[idx].T.copy()
    Lt, wlt, wat = (np.ascontiguousarray(a[idx].T) for a in (L, wl, wa))
    if cos_sin is None:
        Tt = np.ascontiguousarray(T[idx].T)
        cos_t, sin_t = np.cos(Tt), np.sin(Tt)
    elif idx.size == N:
        cos_t, sin_t = (np.ascontiguousarray(a) for a in cos_sin)
    else:
        cos_t, sin_t = (a[:, idx] for a in cos_sin)
    alt, aat = wlt * wlt, wat * wat
    sal = alt.sum(0)
    ref = np.full(idx.size, np.inf)                        # chi2 before the last step
    sprev = np.zeros(idx.size)                             # the last step's dx^T H dx (0: none)
    xp, dxp = xa.copy(), np.zeros_like(xa)
    halvings = np.zeros(idx.size, dtype=int)
    for _ in range(max_iter):
        if idx.size == 0:
            break
        chi2, b, A, Hs = _newton_terms(geometry, xa, Lt, cos_t, sin_t, wlt, wat, alt, aat, sal)
        # cost went up: halve the previous step and evaluate again
        up = (chi2 > ref * (1.0 + 1e-9) + 1e-20) & (halvings < 30)
        chol, pd = _chol3_entries(*A)
        hess_chol, hess_pd = _chol3_entries(*Hs)           # full Hessian of chi2 / 2
        dx = _chol3_solve(hess_chol, b)
        if not np.all(hess_pd):
            gn = ~hess_pd                                  # Gauss-Newton where not PD
            dx[:, gn] = _chol3_solve(chol[:, gn], b[:, gn])
        step = (dx * b).sum(0)                             # dx^T H dx
        ok = ~up & pd & np.all(np.isfinite(dx), axis=0)
        # the loose tolerance only where Newton is seen converging fast (this step a
        # hundredth of the last or less) and the information is far from singular
        # (Cholesky pivots above 1e-6 of their diagonal): near a singular optimum,
        # e.g. three lengths on concurrent cable lines, iterate to the end, where
        # the information decides whether the pose is observable
        quad = hess_pd & (step <= _CONTRACTION * sprev) & (chol[3] ** 2 > _WELL_POSED * A[3]) \
            & (chol[5] ** 2 > _WELL_POSED * A[5])
        done = ok & (step <= np.where(quad, _NEWTON_TOL, _REL_TOL) * chi2 + _ABS_TOL)
        # converged: the chi-square at the stepped pose from the quadratic model (the
        # fit's information stays that of this evaluation, one small step before);
        # otherwise the evaluated one (the model is no good far from the minimum)
        chi2m = np.where(done, chi2 - step, chi2)
        if np.any(up):
            halvings[up] += 1
            sprev[up] = 0.0                                # (no quadratic regime there)
            xa[:, up] = xp[:, up] + dxp[:, up] * 0.5 ** halvings[up]
            xa[2, up] = wrap_angle(xa[2, up])
            new = ~up
            rows = idx[new]                                # evaluated: record the fit
            fit.A[:, rows], fit.chol[:, rows] = A[:, new], chol[:, new]
            fit.pd[rows], fit.chi2[rows] = pd[new], chi2m[new]
        else:                                              # (the common case: no masks)
            fit.A[:, idx], fit.chol[:, idx], fit.pd[idx], fit.chi2[idx] = A, chol, pd, chi2m
        if np.all(ok):
            xp, dxp, ref, sprev = xa, dx, chi2, step
            halvings[:] = 0
            xa = xa + dx
            xa[2] = wrap_angle(xa[2])
        elif np.any(ok):
            xp[:, ok], dxp[:, ok], halvings[ok], ref[ok] = xa[:, ok], dx[:, ok], 0, chi2[ok]
            sprev[ok] = step[ok]
            xa[:, ok] += dx[:, ok]
            xa[2, ok] = wrap_angle(xa[2, ok])
        go = ok & ~done
        if tx is not None:
            d = xa - tx
            d[2] = wrap_angle(d[2])
            near = ok & (_mahalanobis2(tchol, d.T) <= _JOIN)
            fit.joined[idx[near]] = True
            go &= ~near
        stay = up | go
        if not np.all(stay):
            leave = ~stay
            x[idx[leave]] = xa[:, leave].T
            idx, xa, xp, dxp, halvings, ref, sprev = (
                idx[stay], xa[:, stay], xp[:, stay], dxp[:, stay], halvings[stay], ref[stay],
                sprev[stay])
            Lt, cos_t, sin_t, wlt, wat, alt, aat = (
                a[:, stay] for a in (Lt, cos_t, sin_t, wlt, wat, alt, aat))
            sal = sal[stay]
            if tx is not None:
                tx, tchol = tx[:, stay], tchol[:, stay]
    x[idx] = xa.T
    return fit


def _weights(ml, ma, sl, st):
    return np.where(ml, 1.0 / sl, 0.0), np.where(ma, 1.0 / st, 0.0)


def _loop_closure_init(geometry, L, T, ml, ma, sl, st, guess, cos_sin=None):
    """
    Global minimiser of the propagation-of-variance weighted loop closure.

    Per cable (NOTES.md) ``Sigma_i = s_rho^2 u u^T + rho^2 s_theta^2 u_perp u_perp^T``:
    the ``u`` row gets weight ``1/s_rho`` (needs rho and theta), the ``u_perp``
    row ``1/(rho s_theta)`` (needs theta; for an angle-only cable rho is taken
    from a first pass).  Returns candidate poses (N, 2, 3), a flag (N,) for rows
    whose second candidate must be refined too, and whether the problem was
    determined (N,).  ``cos_sin``: as :func:`reduce_weighted`'s.
    """
    both = ml & ma
    angle_only = ma & ~ml
    rho_w = np.where(ml, L, np.nan)
    if np.any(angle_only):
        centre = geometry.anchors.mean(axis=0)
        rho_g = np.broadcast_to(np.hypot(*(geometry.anchors - centre).T), L.shape)
        if guess is not None:
            rho_ig = geometry.inverse_kinematics(np.where(np.isfinite(guess), guess, 0.0))[0]
            rho_g = np.where(np.all(np.isfinite(guess), axis=-1)[:, None], rho_ig, rho_g)
        rho_w = np.where(ml, L, np.where(np.isfinite(rho_g), rho_g, 1.0))
    w_along = np.where(both, 1.0 / sl, 0.0)
    for _pass in range(2 if np.any(angle_only) else 1):
        w_perp = np.where(ma, 1.0 / (np.maximum(rho_w, 1e-3) * st), 0.0)
        sysm = reduce_weighted(geometry, lengths=L, angles=T, w_along=w_along, w_perp=w_perp,
                               cos_sin=cos_sin)
        ok = sysm.ok & (sysm.rows >= 3)                    # 3 rows: two exact solutions
        if np.all(ok):
            v, two, margin = minimise_on_circle(sysm.H, sysm.g)
        else:         # (undetermined rows, e.g. lengths only: no secular iterations)
            N = L.shape[0]
            v, two, margin = np.full((N, 2, 2), np.nan), np.zeros(N, bool), np.full(N, np.inf)
            r = np.flatnonzero(ok)
            if r.size:
                v[r], two[r], margin[r] = minimise_on_circle(sysm.H[r], sysm.g[r])
        cand = pose_from_v(sysm, v)                        # (N, 2, 3)
        if _pass == 0 and np.any(angle_only):
            rho1 = geometry.inverse_kinematics(cand[:, 0])[0]
            rho_w = np.where(ml, L, np.where(ok[:, None] & np.isfinite(rho1), rho1, rho_w))
    # The loop closure is only a first-order model of the likelihood: where its
    # minimum beats the mirror orientation by less than _MIRROR_MARGIN (chi-square
    # units), refine both and let the likelihood decide.
    return cand, two | (margin < _MIRROR_MARGIN) | (sysm.rows == 3), ok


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


def _fusion(geometry, L, T, ml, ma, sl, st, guess):
    first = _fusion_first(geometry, L, T, ml, ma, sl, st, guess)
    return _fusion_more_starts(geometry, L, T, ml, ma, sl, st, guess, *first)


def _fusion_first(geometry, L, T, ml, ma, sl, st, guess):
    """Weights, loop-closure candidates and the fit from the global minimiser."""
    wl, wa = _weights(ml, ma, sl, st)
    Tt = np.ascontiguousarray(T.T)                         # cable-major, shared
    cos_sin = np.cos(Tt), np.sin(Tt)
    cand, two, ok = _loop_closure_init(geometry, L, T, ml, ma, sl, st, guess, cos_sin)
    x0 = cand[:, 0].copy()
    x0[~ok] = np.nan
    fit = _gauss_newton(geometry, x0, L, T, wl, wa, cos_sin=cos_sin)
    return fit, wl, wa, cand, two, ok


def _fusion_more_starts(geometry, L, T, ml, ma, sl, st, guess, fit, wl, wa, cand, two, ok):
    """Refine the other starts where one is not enough; keep the better fits."""
    # More starts where one is not enough, each refined and compared below:
    # - two equal or nearly equal loop-closure minima (three angles only, or the
    #   mirror orientation): the other one;
    # - one kind of measurement only, with a guess: the guess (twin poses);
    # - undetermined loop closure (too few angles): the guess, and where the fit
    #   from it fails the chi-square test, the global lengths-only solution.
    alt_rows = np.flatnonzero(ok & two)
    redo = np.flatnonzero(~ok | ~fit.pd)
    starts = []
    if alt_rows.size:
        starts.append((alt_rows, cand[alt_rows, 1]))
    hg = None if guess is None else np.all(np.isfinite(guess), axis=-1)   # rows with one
    if guess is not None:
        # one kind only (e.g. a topic silent): a twin pose may fit about as well as
        # the one the guess (the previous pose) is in; refine from the guess too
        one_kind = ~np.any(ml, axis=-1) | ~np.any(ma, axis=-1)
        rows = np.flatnonzero(one_kind & ok & fit.pd & hg)
        if rows.size:
            starts.append((rows, guess[rows]))
    if redo.size and guess is not None and np.any(hg[redo]):
        # tracking: a fit from the guess (the previous pose) that passes the
        # chi-square test is kept without the global lengths-only search
        rg = redo[hg[redo]]
        near = _gauss_newton(geometry, guess[rg], L[rg], T[rg], wl[rg], wa[rg])
        took = np.flatnonzero(near.pd)               # these rows had no fit at all
        _replace(fit, rg[took], near, took)
        fine = near.pd & (near.chi2 <= integrity.chi2_threshold(near.m - 3, 1e-3))
        redo = np.setdiff1d(redo, rg[fine])
    if redo.size and np.any(np.count_nonzero(ml[redo], axis=-1) >= 3):
        from .lengths import solve_lengths
        # three lengths and nothing else: only an exact assembly mode can be an
        # observable fit (any other stationary point has a singular Jacobian)
        xl, okl = solve_lengths(geometry, np.where(ml[redo], L[redo], np.nan),
                                length_stddev=sl,
                                initial_guess=None if guess is None else guess[redo],
                                exact_three=~np.any(ma[redo], axis=-1))
        starts.append((redo, np.where(okl[:, None], xl, np.nan)))
    for rows, xs in starts:
        alt = _gauss_newton(geometry, xs, L[rows], T[rows], wl[rows], wa[rows],
                            target=(fit.x[rows], fit.chol[:, rows]))
        better = alt.pd & (~fit.pd[rows] | (alt.chi2 < fit.chi2[rows] - 1e-9
                                            * (1.0 + fit.chi2[rows])))
        if guess is not None:
            # continuity: of two local fits, the one nearer the guess wins unless the
            # other fits better by more than _GUESS_MARGIN (likelihood ratio 1:90)
            nearer = _pick_nearest(np.stack([fit.x[rows], alt.x], axis=1), guess[rows]) == 1
            margin = np.where(nearer, _GUESS_MARGIN, -_GUESS_MARGIN)
            better = np.where(hg[rows], alt.pd & (~fit.pd[rows] | (
                alt.chi2 < fit.chi2[rows] + margin)), better)
        if rows is alt_rows:      # equal fits (exactly determined): guess, else the rule
            tie = alt.pd & fit.pd[rows] & ~better & (
                np.abs(alt.chi2 - fit.chi2[rows]) <= 1e-9 * (1.0 + fit.chi2[rows]))
            t = np.flatnonzero(tie)
            if t.size:
                rt = rows[t]
                both = np.stack([fit.x[rt], alt.x[t]], axis=1)
                pick = _preferred_mode(geometry, both, T[rt], ma[rt])
                if guess is not None:
                    pick = np.where(hg[rt], _pick_nearest(both, guess[rt]), pick)
                better[t] |= pick == 1
        # the same minimum reached twice (within 1e-3 sigma, or the second run went
        # within 0.1 sigma of the first fit): keep the first fit
        d = alt.x - fit.x[rows]
        d[:, 2] = wrap_angle(d[:, 2])
        same = fit.pd[rows] & (_mahalanobis2(fit.chol[:, rows], d) <= _SAME_MINIMUM)
        better &= ~(same | alt.joined)
        _replace(fit, rows[better], alt, np.flatnonzero(better))
    return fit, wl, wa


def _mahalanobis2(chol, d):
    """``d^T A d`` for information factors ``A = L L^T`` (6, N) and offsets d (N, 3)."""
    l11, l21, l31, l22, l32, l33 = chol
    e0 = l11 * d[:, 0] + l21 * d[:, 1] + l31 * d[:, 2]        # L^T d
    e1 = l22 * d[:, 1] + l32 * d[:, 2]
    e2 = l33 * d[:, 2]
    return e0 * e0 + e1 * e1 + e2 * e2


def _usable_guess(guess):
    """Return the guess (N, 3), or None when no row is finite (a NaN row = no guess)."""
    if guess is not None and not np.any(np.all(np.isfinite(guess), axis=-1)):
        return None
    return guess


def _fusion_chunked(geometry, L, T, ml, ma, sl, st, guess):
    """
    :func:`_fusion` with its first fit in chunks of ``_CHUNK_ROWS`` rows.

    The loop closure and the first Newton run go chunk by chunk (working set);
    the other starts (about one row in eight) are then refined over the whole
    batch at once, and so are the fault test and exclusion: the few rows of
    every chunk together rather than a handful at a time (numpy's per-call
    overhead).
    """
    N = L.shape[0]
    if N <= _CHUNK_ROWS:
        return _fusion(geometry, L, T, ml, ma, sl, st, guess)
    fit = _Fit()
    fit.x, fit.A, fit.chol = np.empty((N, 3)), np.empty((6, N)), np.empty((6, N))
    fit.pd, fit.chi2, fit.m = np.empty(N, bool), np.empty(N), np.empty(N, int)
    wl, wa = np.empty(L.shape), np.empty(L.shape)
    cand, two, ok = np.empty((N, 2, 3)), np.empty(N, bool), np.empty(N, bool)
    for k in range(0, N, _CHUNK_ROWS):
        c = slice(k, k + _CHUNK_ROWS)
        part, wl[c], wa[c], cand[c], two[c], ok[c] = _fusion_first(
            geometry, L[c], T[c], ml[c], ma[c], sl, st,
            None if guess is None else _usable_guess(guess[c]))
        fit.x[c], fit.pd[c], fit.chi2[c], fit.m[c] = part.x, part.pd, part.chi2, part.m
        fit.A[:, c], fit.chol[:, c] = part.A, part.chol
    return _fusion_more_starts(geometry, L, T, ml, ma, sl, st, _usable_guess(guess), fit, wl,
                               wa, cand, two, ok)


def _replace(fit, rows, alt, idx):
    """Overwrite rows ``rows`` of ``fit`` with rows ``idx`` of ``alt``."""
    for k in ('x', 'pd', 'chi2', 'm'):
        getattr(fit, k)[rows] = getattr(alt, k)[idx]
    fit.A[:, rows], fit.chol[:, rows] = alt.A[:, idx], alt.chol[:, idx]


def _exclude_single_faults(geometry, fit, L, T, wl, wa, sl, st, guess, false_alarm_rate):
    """
    Chi-square test; on failure find the one exclusion that explains it.

    Every used, redundant measurement is excluded in turn and the estimate
    re-solved (vectorised over rows and candidates).  The exclusion with the least
    chi-square is kept when it passes the test with one degree of freedom less
    and no rival does: a rival passes too, gives another pose (outside the best's
    ``_SAME_POSE_CHI2`` ellipsoid) and fits within ``_EXPLAIN_MARGIN`` of the
    best.  Otherwise the row is ``'inconsistent'``: its
    covariance is scaled by chi2/dof and grows by the outer products of the
    separations from the estimate of the candidates that pass (or of all of
    them when none passes).
    (Largest normalised residual alone picks the wrong measurement about 15 % of
    the time on the 4-cable example at a 10 deg fault.)
    """
    n = L.shape[-1]
    N = L.shape[0]
    dof = fit.m - 3
    thr = integrity.chi2_threshold(dof, false_alarm_rate)
    status = np.where(fit.pd, 'ok', 'unobservable').astype('<U12')
    excl = np.zeros((N, 2 * n), dtype=bool)
    spread = np.zeros((N, 3, 3))
    fail = fit.pd & (fit.chi2 > thr)
    rows = np.flatnonzero(fail & (dof >= 2))
    if rows.size:
        R, M = rows.size, 2 * n
        A_inv = _chol3_inverse(fit.chol[:, rows])
        J = _evaluate(geometry, fit.x[rows], L[rows], T[rows], wl[rows], wa[rows])[1]
        Sjj = 1.0 - np.einsum('rmi,rij,rmj->rm', J, A_inv, J)
        cand = np.any(J != 0.0, axis=-1) & (Sjj > 1e-6)    # used and redundant
        # every candidate is solved from scratch without its measurement (the
        # global loop-closure start, as any estimate with that value missing):
        # a local re-solve from the faulty estimate can stay in the wrong basin
        eye = np.eye(M, dtype=bool)
        ml2 = (wl[rows] > 0)[:, None, :] & ~eye[None, :, :n]
        ma2 = (wa[rows] > 0)[:, None, :] & ~eye[None, :, n:]
        idx = np.repeat(rows, M)
        ml2, ma2 = ml2.reshape(R * M, n), ma2.reshape(R * M, n)
        alt, wl2, wa2 = _fusion(geometry, L[idx], T[idx], ml2, ma2, sl, st,
                                None if guess is None else guess[idx])
        chi2 = np.where(alt.pd & cand.ravel(), alt.chi2, np.inf).reshape(R, M)
        j = np.argmin(chi2, axis=-1)                       # the exclusion that fits best
        pick = np.arange(R) * M + j
        thr2 = integrity.chi2_threshold(dof[rows] - 1, false_alarm_rate)
        passing = chi2 <= thr2[:, None]                    # (R, M)
        # identifiable: the best exclusion passes and every other one that passes
        # gives the same pose (within the best's chi2_3(0.999) ellipsoid).  When
        # explanations disagree the fault cannot be told apart: no exclusion, and
        # the covariance grows to cover every explanation (solution separation).
        xa = alt.x.reshape(R, M, 3)
        d = xa - xa[np.arange(R), j][:, None, :]
        d[..., 2] = wrap_angle(d[..., 2])
        best_info = _sym3(alt.A[:, pick])                  # (R, 3, 3)
        agree = np.einsum('rmi,rij,rmj->rm', d, best_info, d) <= _SAME_POSE_CHI2
        # (a disagreeing explanation that fits much worse, by more than
        # _EXPLAIN_MARGIN in chi-square, does not count)
        rival = passing & ~agree & (chi2 <= chi2[np.arange(R), j][:, None] + _EXPLAIN_MARGIN)
        good = passing[np.arange(R), j] & ~np.any(rival, axis=-1)
        sep = alt.x.reshape(R, M, 3) - fit.x[rows, None, :]
        sep[..., 2] = wrap_angle(sep[..., 2])
        # several explanations: cover those that pass; none: cover every candidate
        cover = np.where(np.any(passing, axis=-1)[:, None], passing, np.isfinite(chi2))
        sep = np.where(cover[..., None], sep, 0.0)
        spread[rows] = np.einsum('rmi,rmj->rij', sep, sep)
        keep = np.flatnonzero(good)
        spread[rows[keep]] = 0.0
        _replace(fit, rows[keep], alt, pick[keep])
        excl[rows[keep], j[keep]] = True
        status[rows[keep]] = 'excluded'
        wl[rows[keep]], wa[rows[keep]] = wl2[pick[keep]], wa2[pick[keep]]
    inconsistent = fail & (status != 'excluded')
    status[inconsistent] = 'inconsistent'
    return status, excl, inconsistent, spread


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
    fit = _refine_lengths_only(geometry, xg[rows, k], L[rows], wl[rows])
    cov = _chol3_inverse(fit.chol)
    d = fit.x - x[rows]
    d[:, 2] = wrap_angle(d[:, 2])
    info = _sym3(fit.A)                                    # information at the twin
    keep = fit.pd & (np.einsum('ri,rij,rj->r', d, info, d) > _SAME_POSE_CHI2)
    # the two candidates of a row may be one twin: keep the first of a pair
    second = np.r_[False, (rows[1:] == rows[:-1])]
    dd = d - np.roll(d, 1, axis=0)
    dd[:, 2] = wrap_angle(dd[:, 2])
    dup = second & (np.einsum('ri,rij,rj->r', dd, info, dd) <= _SAME_POSE_CHI2) \
        & np.roll(keep, 1)
    keep &= ~dup
    mass = math.sqrt(2.0 * math.pi) * np.sqrt(cov[:, 2, 2]) * np.exp(
        -0.5 * np.clip(fit.chi2 - chi2[rows], 0.0, None))
    keep &= np.isfinite(mass)
    return rows[keep], d[keep], mass[keep]


def _refine_lengths_only(geometry, x0, L, wl):
    """
    Lengths-only fits from starts x0 (R, 3), as ``_gauss_newton`` with no angles.

    A few rows (a single estimate's twin candidates) go through the scalar
    :func:`cdpm_fk.core.fastpath.refine_lengths_only` (same iteration and stopping
    rule, ~20x cheaper per row than the vectorised one at this size); the rows
    it leaves undecided, and larger batches, through ``_gauss_newton``.
    """
    R = x0.shape[0]
    zero = np.zeros_like(L)
    if R > _SCALAR_ROWS:
        return _gauss_newton(geometry, x0, L, zero, wl, zero)
    fits = [refine_lengths_only(geometry, x0[r].tolist(), L[r].tolist(), wl[r].tolist(),
                                rel_tol=_REL_TOL, abs_tol=_ABS_TOL, max_iter=_MAX_ITER,
                                newton_tol=_NEWTON_TOL, contraction=_CONTRACTION,
                                well_posed=_WELL_POSED) for r in range(R)]
    fit = _Fit()
    fit.x, fit.chol, fit.pd = np.full((R, 3), np.nan), np.full((6, R), np.nan), np.zeros(R, bool)
    fit.chi2, fit.m = np.full(R, np.inf), (wl > 0.0).sum(-1)
    fit.joined = np.zeros(R, bool)
    for r, f in enumerate(fits):
        if f is not None:
            fit.x[r], fit.chi2[r], fit.chol[:, r], fit.pd[r] = f[0], f[1], f[2], True
    l11, l21, l31, l22, l32, l33 = fit.chol
    fit.A = np.stack([l11 * l11, l11 * l21, l11 * l31, l21 * l21 + l22 * l22,
                      l21 * l31 + l22 * l32, l31 * l31 + l32 * l32 + l33 * l33])
    rest = np.flatnonzero(~fit.pd)
    if rest.size:
        _replace(fit, rest, _gauss_newton(geometry, x0[rest], L[rest], zero[rest], wl[rest],
                                          zero[rest]), np.arange(rest.size))
    return fit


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


# ----------------------------------------------------------- the paper's methods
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


# ------------------------------------------------------------------- fast path
def _as_list(values, n):
    """Python floats of a 1-D (n,) input, or None (then the vectorised path decides)."""
    if values is None:
        return [math.nan] * n
    if isinstance(values, np.ndarray):
        if values.shape != (n,) or values.dtype.kind != 'f':
            return None
        return values.tolist()
    if isinstance(values, (list, tuple)) and len(values) == n and all(
            type(v) is float for v in values):
        return list(values)
    return None


def _fast_single(geometry, lengths, angles, length_stddev, angle_stddev, false_alarm_rate,
                 guess):
    """Single-measurement ``'fusion'`` via :mod:`cdpm_fk.core.fastpath`, or None."""
    n = geometry.n
    L, T = _as_list(lengths, n), _as_list(angles, n)
    if L is None or T is None or guess is False:
        return None
    default_sl, default_st = _stddev_lists(geometry)
    sl = (default_sl if length_stddev is None else _per_cable_stddev(
        length_stddev, geometry.length_stddev, n, 'length_stddev').tolist())
    st = (default_st if angle_stddev is None else _per_cable_stddev(
        angle_stddev, geometry.angle_stddev, n, 'angle_stddev').tolist())
    try:
        out = fusion_single(geometry, L, T, sl, st, rel_tol=_REL_TOL, abs_tol=_ABS_TOL,
                            max_iter=_MAX_ITER, false_alarm_rate=false_alarm_rate,
                            newton_tol=_NEWTON_TOL, contraction=_CONTRACTION,
                            well_posed=_WELL_POSED,
                            mirror_margin=_MIRROR_MARGIN, guess=guess,
                            guess_margin=_GUESS_MARGIN, same_minimum=_SAME_MINIMUM,
                            join=_JOIN, same_pose=_SAME_POSE_CHI2,
                            explain_margin=_EXPLAIN_MARGIN)
    except ArithmeticError:        # e.g. a platform point on an anchor: rho = 0
        return None
    if out is None:
        return None
    if out is SINGULAR_THREE:
        return _singular_three(geometry, L)
    values, chi2, m, used_l, used_a, status, excluded = out
    # built without the dataclass __init__ (this is the 1 kHz path): one float
    # array and views of it, and the flags from a cache (read-only arrays)
    f = np.array(values)
    if m >= 4 and not any(used_a):          # lengths only: the phi valley, as in _estimate
        x, cov = f[None, :3], f[None, 3:].reshape(1, 3, 3)
        wl = np.array([[1.0 / v if u else 0.0 for v, u in zip(sl, used_l)]])
        Lr = np.array([[v if u else 0.0 for v, u in zip(L, used_l)]])
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            grow = _profile_inflation(geometry, x, cov, Lr, wl, np.array([chi2]))
        f[3:] = _symmetric(cov + grow).reshape(9)
    key = (*used_l, *used_a, excluded)
    flags = _FLAGS.get(key)
    if flags is None:
        flags = _FLAGS[key] = _flag_arrays(used_l, used_a, excluded)
    est = object.__new__(Estimate)
    est.__dict__.update(
        pose=f[:3], covariance=f[3:].reshape(3, 3), valid=True, status=status, chi2=chi2,
        dof=m - 3, excluded_lengths=flags[0], excluded_angles=flags[1],
        used_lengths=flags[2], used_angles=flags[3], method='fusion')
    return est


_FLAGS = {}


def _flag_arrays(used_l, used_a, excluded):
    """Read-only (excluded lengths, excluded angles, used lengths, used angles)."""
    n = len(used_l)
    b = np.array(used_l + used_a + [False] * (2 * n))
    if excluded is not None:
        b[2 * n + excluded] = True
    b.setflags(write=False)
    if len(_FLAGS) > 256:                   # bounded: flags of n <= 16 cables are few
        _FLAGS.clear()
    return b[2 * n:3 * n], b[3 * n:], b[:n], b[n:2 * n]


def _singular_three(geometry, L):
    """
    Three lengths only, the fit from the guess singular: unobservable, or None.

    The vectorised path then searches the exact assembly modes of the three
    (``solve_lengths(..., exact_three=True)``); without one there is nothing to
    refine and the estimate is unobservable, built here as ``_estimate`` builds
    it.  With one (None) the vectorised path refines it.
    """
    from .lengths import assembly_modes
    present = [i for i, v in enumerate(L) if v > 0.0 and v - v == 0.0]
    if assembly_modes(geometry, [L[i] for i in present], cables=present)[1] > 0:
        return None
    off = np.zeros(geometry.n, dtype=bool)
    return Estimate(method='fusion', pose=np.full(3, np.nan), covariance=np.full((3, 3), np.nan),
                    valid=False, status='unobservable', chi2=math.nan, dof=0,
                    excluded_lengths=off, excluded_angles=off.copy(), used_lengths=off.copy(),
                    used_angles=off.copy())


def _stddev_lists(geometry):
    """Python lists of the geometry's standard deviations (cached on it)."""
    c = geometry.__dict__.get('_stddev_lists')
    if c is None:
        c = (geometry.length_stddev.tolist(), geometry.angle_stddev.tolist())
        object.__setattr__(geometry, '_stddev_lists', c)
    return c


def _guess_list(initial_guess):
    """Return a finite (3,) guess as floats; None when absent or not finite, else False."""
    if initial_guess is None:
        return None
    try:
        g = [float(v) for v in np.asarray(initial_guess, dtype=float).reshape(3)]
    except (TypeError, ValueError):
        return False                       # let the vectorised path raise or decide
    return g if all(math.isfinite(v) for v in g) else None


# ------------------------------------------------------------------- entry point
def estimate(geometry, lengths=None, angles=None, *, length_stddev=None, angle_stddev=None,
             method='fusion', initial_guess=None, fault_exclusion=True,
             false_alarm_rate=1e-3):
    """
    Estimate the platform pose from cable lengths and/or cable angles.

    Parameters
    ----------
    geometry : Geometry
    lengths : array_like, shape (n,) or (N, n) [m], optional
        Cable lengths ``rho_i``; NaN (or non-finite, or <= 0) = missing.
    angles : array_like, shape (n,) or (N, n) [rad], optional
        Cable angles ``theta_i`` (base frame, already mapped from the sensor arm
        angles with :meth:`Geometry.arm_to_theta`); NaN = missing.
    length_stddev, angle_stddev : float or array_like, shape (n,) [m], [rad], optional
        Per-cable standard deviations; default the geometry's (robot YAML).
    method : {'fusion', 'lengths', 'angles', 'three_components', 'paper'}
    initial_guess : array_like, shape (3,) or (N, 3), optional
        Picks the assembly mode where several solutions fit the data equally
        (three lengths only, three angles only); e.g. the previous estimate.
    fault_exclusion : bool
        ``'fusion'`` only: test the residual chi-square and exclude one gross
        fault where redundancy allows.
    false_alarm_rate : float
        Probability of the chi-square test failing on fault-free data.

    Returns
    -------
    Estimate

    Raises
    ------
    ValueError
        On wrong shapes, non-positive standard deviations or an unknown method.
        Missing or non-finite measurement values never raise: unobservable
        rows come back with ``valid = False`` and NaN.

    """
    if (method == 'fusion' and length_stddev is None and angle_stddev is None
            and type(fault_exclusion) is bool and type(false_alarm_rate) is float):
        est = _single_fusion(geometry, lengths, angles, initial_guess, fault_exclusion,
                             false_alarm_rate)
        if est is not None:
            return est
    # Missing rows carry NaN through the vectorised arithmetic by design (they are
    # masked at the end): keep numpy's floating-point warnings out of callers' logs.
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        return _estimate(geometry, lengths, angles, length_stddev, angle_stddev, method,
                         initial_guess, fault_exclusion, false_alarm_rate)


def _estimate(geometry, lengths, angles, length_stddev, angle_stddev, method, initial_guess,
              fault_exclusion, false_alarm_rate):
    if method not in METHODS:
        raise ValueError(f'method: expected one of {METHODS}, got {method!r}')
    if not 0.0 < false_alarm_rate < 1.0:
        raise ValueError(f'false_alarm_rate: must be in (0, 1), got {false_alarm_rate!r}')
    single, L, T, ml, ma, sl, st, guess = _prepare(geometry, lengths, angles, length_stddev,
                                                   angle_stddev, initial_guess)
    if L.shape[0] > _CHUNK_ROWS and method != 'fusion':
        # Rows are independent: chunks bound the working set (smaller ones pay
        # numpy's per-call overhead more often, larger ones leave the cache) and
        # give the same numbers as one call.  ('fusion' chunks its solve only and
        # tests and excludes faults over the whole batch at once: _fusion_chunked.)
        parts = [estimate(geometry, np.where(ml, L, np.nan)[k:k + _CHUNK_ROWS],
                          np.where(ma, T, np.nan)[k:k + _CHUNK_ROWS],
                          length_stddev=sl, angle_stddev=st, method=method,
                          initial_guess=None if guess is None else guess[k:k + _CHUNK_ROWS],
                          fault_exclusion=fault_exclusion, false_alarm_rate=false_alarm_rate)
                 for k in range(0, L.shape[0], _CHUNK_ROWS)]
        return Estimate(method=method, **{
            f: np.concatenate([getattr(p, f) for p in parts])
            for f in ('pose', 'covariance', 'valid', 'status', 'chi2', 'dof',
                      'excluded_lengths', 'excluded_angles', 'used_lengths', 'used_angles')})
    if method == 'fusion':
        return _fusion_estimate(geometry, np.where(ml, L, np.nan), np.where(ma, T, np.nan),
                                sl, st, guess, fault_exclusion, false_alarm_rate, single)
    guess = _usable_guess(guess)
    N, n = L.shape
    excl = np.zeros((N, 2 * n), dtype=bool)
    if method == 'fusion':
        fit, wl, wa = _fusion_chunked(geometry, L, T, ml, ma, sl, st, guess)
        if fault_exclusion:
            status, excl, inconsistent, spread = _exclude_single_faults(
                geometry, fit, L, T, wl, wa, sl, st, guess, false_alarm_rate)
        else:
            status = np.where(fit.pd, 'ok', 'unobservable').astype('<U12')
            inconsistent = np.zeros(N, dtype=bool)
            spread = 0.0
        x, valid = fit.x, fit.pd & (fit.m >= 3)
        cov = _chol3_inverse(fit.chol)
        # lengths only (one redundant length or more): the cost can be far from
        # quadratic in phi (4 cables barely fix it); cover its valley
        rows = np.flatnonzero(fit.pd & ~np.any(wa > 0.0, axis=-1) & ((wl > 0.0).sum(-1) >= 4))
        if rows.size:
            cov[rows] = _symmetric(cov[rows] + _profile_inflation(
                geometry, fit.x[rows], cov[rows], L[rows], wl[rows], fit.chi2[rows]))
        dof = fit.m - 3
        rows = np.flatnonzero(inconsistent)                # honest when inconsistent
        if rows.size:
            scale = np.maximum(fit.chi2[rows] / np.maximum(dof[rows], 1), 1.0)
            cov[rows] = _symmetric(cov[rows] * scale[:, None, None] + spread[rows])
        chi2 = fit.chi2
        used_l, used_a = (wl > 0), (wa > 0)
    else:
        if method == 'lengths':
            from .lengths import solve_lengths
            x, ok = solve_lengths(geometry, np.where(ml, L, np.nan), length_stddev=sl,
                                  initial_guess=guess)
            x = np.array(x, dtype=float).reshape(N, 3)
            ok = np.asarray(ok, dtype=bool).reshape(N)
            used_l, used_a, cov = ml & ok[:, None], np.zeros_like(ma), None
        else:
            impl = {'angles': _angles_method, 'three_components': _three_components_method,
                    'paper': _paper_method}[method]
            x, cov, ok, used_l, used_a = impl(geometry, L, T, ml, ma, sl, st, guess)
        x = np.where(ok[:, None], x, 0.0)
        wl, wa = _weights(used_l, used_a, sl, st)
        r, J = _evaluate(geometry, x, L, T, wl, wa)
        A = np.einsum('...mi,...mj->...ij', J, J)
        chol, pd = _chol3(A)
        if cov is None:
            cov = _chol3_inverse(chol)                     # first-order covariance of ML
        chi2 = np.einsum('...m,...m->...', r, r)
        dof = np.count_nonzero(wl, axis=-1) + np.count_nonzero(wa, axis=-1) - 3
        valid = ok & np.all(np.isfinite(x), axis=-1) & np.all(
            np.isfinite(cov), axis=(-2, -1)) & (pd | (method == 'three_components'))
        status = np.where(valid, 'ok', 'unobservable').astype('<U12')
    valid = valid & np.all(np.isfinite(x), axis=-1) & np.all(np.isfinite(cov), axis=(-2, -1))
    x = np.where(valid[:, None], x, np.nan)
    x[:, 2] = wrap_angle(x[:, 2])
    if method != 'fusion':                 # ('fusion' builds its covariance symmetric)
        cov = _symmetric(cov)
    cov[~valid] = np.nan                   # (a fresh array either way)
    status = np.where(valid, status, 'unobservable')
    chi2 = np.where(valid, chi2, np.nan)
    used_l, used_a = used_l & valid[:, None], used_a & valid[:, None]
    out = dict(pose=x, covariance=cov, valid=valid, status=status, chi2=chi2,
               dof=np.where(valid, dof, 0), excluded_lengths=excl[:, :n],
               excluded_angles=excl[:, n:], used_lengths=used_l, used_angles=used_a)
    if single:
        out = {k: (v[0] if k not in ('valid', 'status', 'chi2', 'dof') else v[0].item())
               for k, v in out.items()}
    return Estimate(method=method, **out)


# ------------------------------------------------------- 'fusion': the kernel
_KERNEL_STATUS = np.array(STATUSES)


def _kernel_params(fault_exclusion):
    from .kernels import fusion as kf
    P = np.zeros(kf.N_PARAMS)
    P[kf.P_MAX_ITER] = _MAX_ITER
    P[kf.P_REL_TOL], P[kf.P_NEWTON_TOL], P[kf.P_ABS_TOL] = _REL_TOL, _NEWTON_TOL, _ABS_TOL
    P[kf.P_CONTRACTION], P[kf.P_WELL_POSED] = _CONTRACTION, _WELL_POSED
    P[kf.P_MIRROR_MARGIN], P[kf.P_GUESS_MARGIN] = _MIRROR_MARGIN, _GUESS_MARGIN
    P[kf.P_SAME_MINIMUM], P[kf.P_JOIN] = _SAME_MINIMUM, _JOIN
    P[kf.P_SAME_POSE], P[kf.P_EXPLAIN_MARGIN] = _SAME_POSE_CHI2, _EXPLAIN_MARGIN
    P[kf.P_FAULT_EXCLUSION] = 1.0 if fault_exclusion else 0.0
    P[kf.P_AMBIGUITY] = _AMBIGUITY
    P.setflags(write=False)
    return P


_PARAMS = {}


def _fusion_kernel(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate):
    """Run the compiled fusion over rows; return the output array (N, columns)."""
    from .kernels import fusion as kf
    n = geometry.n
    N = L.shape[0]
    key = (fault_exclusion, false_alarm_rate, n)
    consts = _PARAMS.get(key)
    if consts is None:
        dof = np.arange(2 * n + 1)
        consts = _PARAMS[key] = (_kernel_params(fault_exclusion),
                                 integrity.chi2_threshold(dof, false_alarm_rate),
                                 integrity.chi2_threshold(dof, 1e-3))
    G = _geometry_table(geometry, sl, st)
    Z = np.empty((N, 2 * n + 3))
    Z[:, :n], Z[:, n:2 * n] = L, T
    Z[:, 2 * n:] = np.nan if guess is None else guess
    out = np.empty((N, kf.out_columns(n)))
    (kf.fuse_batch if N > 1 else kf.fuse_serial)(G, Z, *consts, out)
    return out


def _fusion_estimate(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate, single):
    """``'fusion'`` through the compiled kernel; the Estimate."""
    from .kernels import fusion as kf
    n = geometry.n
    out = _fusion_kernel(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate)
    N = out.shape[0]
    pose = out[:, kf.O_POSE:kf.O_POSE + 3]
    cov = out[:, kf.O_COV:kf.O_COV + 9].reshape(N, 3, 3)
    code = out[:, kf.O_STATUS].astype(int)
    used = out[:, kf.O_USED:kf.O_USED + 2 * n] > 0.0
    used_l, used_a = used[:, :n], used[:, n:]
    # lengths only (one redundant length or more): the cost can be far from quadratic
    # in phi (4 cables barely fix it); cover its valley
    valid = code < kf.UNOBSERVABLE
    rows = np.flatnonzero(valid & ~used_a.any(-1)
                          & (used_l.sum(-1) >= 4))
    if rows.size:
        wl = np.where(used_l[rows], 1.0 / sl, 0.0)
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            cov[rows] = _symmetric(cov[rows] + _profile_inflation(
                geometry, pose[rows], cov[rows], np.where(used_l[rows], L[rows], 0.0), wl,
                out[rows, kf.O_CHI2]))
    ex = out[:, kf.O_EXCLUDED].astype(int)
    excl = np.zeros((N, 2 * n), dtype=bool)
    hit = np.flatnonzero(ex >= 0)
    excl[hit, ex[hit]] = True
    fields = dict(pose=pose, covariance=cov, valid=valid, status=_KERNEL_STATUS[code],
                  chi2=out[:, kf.O_CHI2], dof=out[:, kf.O_DOF].astype(int),
                  excluded_lengths=excl[:, :n], excluded_angles=excl[:, n:],
                  used_lengths=used_l, used_angles=used_a)
    if single:
        fields = {k: (v[0] if k not in ('valid', 'status', 'chi2', 'dof') else v[0].item())
                  for k, v in fields.items()}
    return Estimate(method='fusion', **fields)


def _geometry_table(geometry, sl, st):
    """Per-cable constants (n, 6) the kernel reads; cached on the geometry for its stddevs."""
    if sl is None and st is None:
        G = geometry.__dict__.get('_kernel_table')
        if G is not None:
            return G
    G = np.empty((geometry.n, 6))
    G[:, 0:2], G[:, 2:4] = geometry.anchors, geometry.attachments
    G[:, 4] = geometry.length_stddev if sl is None else sl
    G[:, 5] = geometry.angle_stddev if st is None else st
    G.setflags(write=False)
    if sl is None and st is None:
        object.__setattr__(geometry, '_kernel_table', G)
    return G


def _plain_vector(values, n):
    """Whether ``values`` is None or a plain float vector (n,) the single lane takes as is."""
    if values is None:
        return True
    if type(values) is np.ndarray:
        return values.shape == (n,) and values.dtype.kind == 'f'
    if type(values) in (list, tuple) and len(values) == n:
        return all(type(v) is float for v in values)
    return False


def _single_fusion(geometry, lengths, angles, initial_guess, fault_exclusion,
                   false_alarm_rate):
    """
    One ``'fusion'`` estimate on the lean lane (the 1 kHz node's call), or None.

    Takes plain float vectors and the geometry's own standard deviations; any
    other input goes through the general path (None), which validates it.
    """
    n = geometry.n
    if not (_plain_vector(lengths, n) and _plain_vector(angles, n)
            and _plain_vector(initial_guess, 3)):
        return None
    from .kernels import fusion as kf
    key = (fault_exclusion, false_alarm_rate, n)
    consts = _PARAMS.get(key)
    if consts is None:
        return None
    Z = np.empty((1, 2 * n + 3))
    z = Z[0]
    z[:n] = np.nan if lengths is None else lengths
    z[n:2 * n] = np.nan if angles is None else angles
    z[2 * n:] = np.nan if initial_guess is None else initial_guess
    out = np.empty((1, kf.out_columns(n)))
    kf.fuse_serial(_geometry_table(geometry, None, None), Z, *consts, out)
    o = out[0]
    code = int(o[kf.O_STATUS])
    if code < kf.UNOBSERVABLE and not o[kf.O_USED + n:kf.O_USED + 2 * n].any() \
            and o[kf.O_USED:kf.O_USED + n].sum() >= 4:
        return None                     # lengths only: the phi profile (general path)
    key = o[kf.O_EXCLUDED:].tobytes()
    flags = _FLAGS.get(key)
    if flags is None:
        if len(_FLAGS) > 256:           # bounded: flags of n <= 16 cables are few
            _FLAGS.clear()
        b = np.zeros(4 * n, dtype=bool)
        b[:2 * n] = o[kf.O_USED:kf.O_USED + 2 * n] > 0.0
        ex = int(o[kf.O_EXCLUDED])
        if ex >= 0:
            b[2 * n + ex] = True
        b.setflags(write=False)
        flags = _FLAGS[key] = (b[2 * n:3 * n], b[3 * n:], b[:n], b[n:2 * n])
    # built without the dataclass __init__ (this is the 1 kHz path): views of one array
    est = object.__new__(Estimate)
    est.__dict__.update(
        pose=o[kf.O_POSE:kf.O_POSE + 3], covariance=o[kf.O_COV:kf.O_COV + 9].reshape(3, 3),
        valid=code < kf.UNOBSERVABLE, status=_STATUS_NAMES[code], chi2=float(o[kf.O_CHI2]),
        dof=int(o[kf.O_DOF]), excluded_lengths=flags[0], excluded_angles=flags[1],
        used_lengths=flags[2], used_angles=flags[3], method='fusion')
    return est


_STATUS_NAMES = tuple(str(s) for s in _KERNEL_STATUS)


def warmup():
    """Compile or load the kernels behind :func:`estimate` (one call of each path)."""
    from .geometry import Geometry
    g = Geometry(anchors=[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]],
                 attachments=[[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    rho, theta = g.inverse_kinematics(np.array([[1.0, 1.0, 0.1], [0.9, 1.1, -0.2]]))
    estimate(g, lengths=rho[0], angles=theta[0])
    estimate(g, lengths=rho, angles=theta)
