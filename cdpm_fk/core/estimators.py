r"""
Forward-kinematics estimators of a planar CDPM: the paper's and the project's best.

``estimate`` is the one entry point (its contract: docs/estimators.md).  Methods:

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
    which biases phi toward 0 and breaks down near +-180 deg (docs/math.md, sect. 6).
``'fusion'`` (default)
    Maximum likelihood under Gaussian length and angle noise with per-cable
    standard deviations, from every present measurement:

    .. math::
        \hat x = \arg\min_x \sum_i \frac{(\rho_i - \rho_i(x))^2}{\sigma_{\rho,i}^2}
        + \frac{\mathrm{wrap}(\theta_i - \theta_i(x))^2}{\sigma_{\theta,i}^2}

    started from the exact global minimiser of the propagation-of-variance
    weighted loop closure (no half-angle), then Newton on the raw residuals; an
    orientation scan where the loop closure is undetermined or its fit fails
    the chi-square test.  Its covariance is the inverse Fisher information at
    the estimate (the Cramer-Rao bound, which it attains), and a chi-square
    test with single-fault exclusion guards it (:mod:`cdpm_fk.core.kernels.fusion`).

Every method runs in a compiled kernel (:mod:`cdpm_fk.core.kernels`), the same
code for one row and, on every core, for a batch: inputs are (n,) or (N, n),
NaN = missing.  No rclpy here.
"""

from dataclasses import dataclass
import math

import numpy as np

from . import integrity
from .inputs import prepare_inputs
from .kernels import fusion as kf
from .geometry import wrap_angle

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
_MIRROR_MARGIN = 25.0     # refine the mirror candidate too when it is this close
_SAME_POSE_CHI2 = 16.27   # chi2_3(0.999): two exclusions giving poses this close agree
_EXPLAIN_MARGIN = 9.0     # a rival exclusion fitting worse by this (likelihood 1:90) loses
_AMBIGUITY = 9.0          # a second minimum this close in chi2 is covered by the covariance
_SAME_MINIMUM = 1e-6      # two fits this close (d^T A d, i.e. 1e-3 sigma) are one minimum
_JOIN = 0.01              # a second start this close (0.1 sigma) to the first fit joins it
_PROFILE_K = np.arange(-8.0, 9.0)   # lengths only: profile at phi_hat + k sigma_phi
_PROFILE_ITER = 4
_PROFILE_STEP = np.radians(5.0)     # ... and every 5 deg around the circle beyond that
_PROFILE_FAR = np.arange(_PROFILE_STEP, np.pi, _PROFILE_STEP)
_PROFILE_FAR = np.concatenate([-_PROFILE_FAR[::-1], _PROFILE_FAR])   # offsets around the circle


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
    from .kernels import newton as kn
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


_FLAGS = {}        # read-only flag arrays of single estimates, by their kernel output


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
    single, L, T, ml, ma, sl, st, guess = prepare_inputs(
        geometry, lengths=lengths, angles=angles, length_stddev=length_stddev,
        angle_stddev=angle_stddev, initial_guess=initial_guess, method=method,
        fault_exclusion=fault_exclusion, false_alarm_rate=false_alarm_rate).as_prepare()
    if method == 'fusion':
        return _fusion_estimate(geometry, np.where(ml, L, np.nan), np.where(ma, T, np.nan),
                                sl, st, guess, bool(fault_exclusion), float(false_alarm_rate),
                                single)
    N, n = L.shape
    if method == 'lengths':
        from .lengths import solve_lengths
        x, ok = solve_lengths(geometry, np.where(ml, L, np.nan), length_stddev=sl,
                              initial_guess=guess)
        x = np.array(x, dtype=float).reshape(N, 3)
        ok = np.asarray(ok, dtype=bool).reshape(N)
        used_l, used_a = ml & ok[:, None], np.zeros_like(ma)
        x = np.where(ok[:, None], x, 0.0)
        wl, wa = _weights(used_l, used_a, sl, st)
        r, J = _evaluate(geometry, x, L, T, wl, wa)
        chol, pd = _chol3(np.einsum('...mi,...mj->...ij', J, J))
        cov = _chol3_inverse(chol)                         # first-order covariance of ML
        chi2 = np.einsum('...m,...m->...', r, r)
        dof = np.count_nonzero(wl, axis=-1) + np.count_nonzero(wa, axis=-1) - 3
        valid = ok & pd & np.all(np.isfinite(x), axis=-1) & np.all(np.isfinite(cov),
                                                                   axis=(-2, -1))
        x = np.where(valid[:, None], x, np.nan)
        x[:, 2] = wrap_angle(x[:, 2])
        cov = _symmetric(cov)
        cov[~valid] = np.nan
        chi2 = np.where(valid, chi2, np.nan)
        dof = np.where(valid, dof, 0)
        used_l, used_a = used_l & valid[:, None], used_a & valid[:, None]
    else:                                  # the paper's other methods, compiled
        from .kernels import methods as km
        x, cov, valid, chi2, dof, used_l, used_a = km.solve(
            method, geometry.anchors, geometry.attachments, L, T, ml, ma, sl, st,
            guess=guess)
    status = np.where(valid, 'ok', 'unobservable').astype('<U12')
    excl = np.zeros((N, 2 * n), dtype=bool)
    out = dict(pose=x, covariance=cov, valid=valid, status=status, chi2=chi2,
               dof=dof, excluded_lengths=excl[:, :n],
               excluded_angles=excl[:, n:], used_lengths=used_l, used_angles=used_a)
    if single:
        out = {k: (v[0] if k not in ('valid', 'status', 'chi2', 'dof') else v[0].item())
               for k, v in out.items()}
    return Estimate(method=method, **out)


# ------------------------------------------------------- 'fusion': the kernel
_KERNEL_STATUS = np.array(STATUSES)


def _kernel_params(fault_exclusion):
    P = np.zeros(kf.N_PARAMS)
    P[kf.P_MAX_ITER] = _MAX_ITER
    P[kf.P_REL_TOL], P[kf.P_NEWTON_TOL], P[kf.P_ABS_TOL] = _REL_TOL, _NEWTON_TOL, _ABS_TOL
    P[kf.P_CONTRACTION], P[kf.P_WELL_POSED] = _CONTRACTION, _WELL_POSED
    P[kf.P_MIRROR_MARGIN] = _MIRROR_MARGIN
    P[kf.P_SAME_MINIMUM], P[kf.P_JOIN] = _SAME_MINIMUM, _JOIN
    P[kf.P_SAME_POSE], P[kf.P_EXPLAIN_MARGIN] = _SAME_POSE_CHI2, _EXPLAIN_MARGIN
    P[kf.P_FAULT_EXCLUSION] = 1.0 if fault_exclusion else 0.0
    P[kf.P_AMBIGUITY] = _AMBIGUITY
    P.setflags(write=False)
    return P


_PARAMS = {}


def _fusion_constants(n, fault_exclusion, false_alarm_rate):
    """Return the kernel's constants (parameters and thresholds), cached by their key."""
    key = (fault_exclusion, false_alarm_rate, n)
    C = _PARAMS.get(key)
    if C is None:
        dof = np.arange(2 * n + 1)
        C = _PARAMS[key] = kf.constants(_kernel_params(fault_exclusion),
                                        integrity.chi2_threshold(dof, false_alarm_rate))
        C.setflags(write=False)
    return C


def _fusion_kernel(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate):
    """Run the compiled fusion over rows; return the output array (N, columns)."""
    n = geometry.n
    N = L.shape[0]
    C = _fusion_constants(n, fault_exclusion, false_alarm_rate)
    Z = np.empty((N, 2 * n + 3))
    Z[:, :n], Z[:, n:2 * n] = L, T
    Z[:, 2 * n:] = np.nan if guess is None else guess
    out = np.empty((N, kf.out_columns(n)))
    (kf.fuse_batch if N > 1 else kf.fuse_serial)(_geometry_table(geometry, sl, st), Z, C, out)
    return out


def _fusion_estimate(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate, single):
    """``'fusion'`` through the compiled kernel; the Estimate."""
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
    C = _PARAMS.get((fault_exclusion, false_alarm_rate, n))
    if C is None:
        return None
    Z = np.empty((1, 2 * n + 3))
    z = Z[0]
    z[:n] = np.nan if lengths is None else lengths
    z[n:2 * n] = np.nan if angles is None else angles
    z[2 * n:] = np.nan if initial_guess is None else initial_guess
    out = np.empty((1, kf.out_columns(n)))
    kf.fuse_serial(_geometry_table(geometry, None, None), Z, C, out)
    o = out[0]
    code = int(o[kf.O_STATUS])
    if o[kf.O_N_ANGLES] == 0.0 and o[kf.O_N_LENGTHS] >= 4.0:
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
