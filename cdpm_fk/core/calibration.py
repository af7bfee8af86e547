r"""
Self-calibration of a planar CDPM from a recording: robot parameters and every pose.

:func:`calibrate` estimates, by maximum likelihood, the per-cable length
offsets and scales, angle offsets, pulley radii and, where the motion makes
them identifiable, anchor (pulley centre) and attachment positions, jointly
with the pose of every recorded sample.  The measurement model is the one of
the estimator (:func:`cdpm_fk.core.kernels.cable_model.cable_predict`):

.. math::
    L_i = s_i\, l_i(x) + c_i + e_L, \qquad
    \sigma_i a_i + o_i = \vartheta_i(x) + e_T

(``L`` reported length, ``a`` raw arm angle, ``sigma_i`` the angle sign).
Every sample's pose is eliminated from the normal equations (a 3x3 Schur
complement per sample, :mod:`cdpm_fk.core.kernels.calibration`), so memory
and time grow linearly in the number of samples.

The measurements do not change under a rigid motion of the base frame (with
the angle offsets turning along), a rigid motion of the platform frame, and,
when every length scale is free, a common scaling of the geometry: these are
the gauge.  It is fixed explicitly by holding the calibrated parameters, in
the tolerance-weighted least-squares sense, at the nominal ones along the
gauge directions (e.g. the weighted mean of the anchors stays the nominal
one).  Parameters the recording does not determine to better than
``identified_ratio`` times their tolerance are left at nominal and reported
as such.  Derivation and figures: docs/calibration.md.  No rclpy here.
"""

from dataclasses import dataclass, field, replace
import math
from typing import Tuple

import numpy as np

from .geometry import wrap_angle
from .kernels import calibration as kc

__all__ = ['calibrate', 'CalibrationResult', 'ParameterEstimate', 'PARAMETERS',
           'DEFAULT_PARAMETERS', 'DEFAULT_TOLERANCE', 'GAUGES', 'warmup']

#: Parameter kinds, each per cable (anchor and attachment: x and y).
PARAMETERS = ('anchor', 'attachment', 'pulley_radius', 'length_offset', 'length_scale',
              'angle_offset')
DEFAULT_PARAMETERS = ('length_offset', 'length_scale', 'angle_offset', 'anchor', 'attachment')
#: Tolerances [m, m, m, m, -, rad] that scale the parameters where the robot file
#: gives no ``uncertainty``: the gauge's weights and the identifiability threshold.
DEFAULT_TOLERANCE = {'anchor': 0.01, 'attachment': 0.01, 'pulley_radius': 0.005,
                     'length_offset': 0.05, 'length_scale': 0.01,
                     'angle_offset': math.radians(5.0)}
#: Candidate gauge directions (each one used only where it leaves the data unchanged).
GAUGES = ('base x', 'base y', 'base rotation', 'platform x', 'platform y',
          'platform rotation', 'scale')

_KINDS = {'anchor': ((kc.K_AX, 'x'), (kc.K_AY, 'y')),
          'attachment': ((kc.K_PX, 'x'), (kc.K_PY, 'y')),
          'pulley_radius': ((kc.K_R, ''),), 'length_offset': ((kc.K_OFFSET, ''),),
          'length_scale': ((kc.K_SCALE, ''),), 'angle_offset': ((kc.K_ANGLE_OFFSET, ''),)}
_COLUMN = {kc.K_AX: kc.T_AX, kc.K_AY: kc.T_AY, kc.K_PX: kc.T_PX, kc.K_PY: kc.T_PY,
           kc.K_R: kc.T_R, kc.K_OFFSET: kc.T_OFFSET, kc.K_SCALE: kc.T_SCALE,
           kc.K_ANGLE_OFFSET: kc.T_ANGLE_OFFSET}
_GAUGE_NULL = 1e-7        # |S g| <= this |S| |g| (tolerance-scaled): g is a gauge direction
_RANK_TOL = 1e-10         # eigenvalues below this of the largest: not in the rank
_Z95 = 1.959963984540054
_STEP_TOL = 1e-4          # converged: the last step's length in the information metric


@dataclass(frozen=True)
class ParameterEstimate:
    """
    One calibration parameter.

    Attributes
    ----------
    name : str
        ``'<cable>.<kind>[.x|.y]'``, e.g. ``'cable_2.anchor.x'``.
    cable : int
    kind : str
        One of :data:`PARAMETERS`.
    nominal, estimate, stddev : float
        Units of the kind ([m], [-] for the scale, [rad] for the angle offset);
        ``stddev`` is NaN where not identified (the estimate is the nominal).
    tolerance : float
        The scale used for the gauge weights and the identifiability test.
    identified : bool

    """

    name: str
    cable: int
    kind: str
    nominal: float
    estimate: float
    stddev: float
    tolerance: float
    identified: bool

    @property
    def interval95(self):
        """Two-sided 95 % interval ``(lo, hi)`` (NaN where not identified)."""
        h = _Z95 * self.stddev
        return self.estimate - h, self.estimate + h


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """
    Result of :func:`calibrate`.

    Attributes
    ----------
    geometry : Geometry
        The calibrated robot, ``parameter_stddev`` filled for the estimated kinds.
    parameters : tuple of ParameterEstimate
        Every candidate parameter, in the order of the information's rows.
    covariance : ndarray, shape (M, M)
        Of the candidates (units of each); zero rows and columns where not
        identified.  Relative to the gauge fixed (see ``gauge``); it includes
        the effect of the parameters kept at nominal, each uncertain by its
        tolerance (as 1 sigma), and ``even_covariance``.
    information : ndarray, shape (M, M)
        The reduced (poses eliminated) Fisher information of the candidates at
        the estimate, before the gauge is removed.
    spectrum_all : ndarray, shape (M,)
        Eigenvalues of ``information`` in tolerance units (``T I T``, T the
        tolerances), descending: the gauge shows as zeros.
    spectrum : ndarray, shape (rank,)
        Eigenvalues of the information over the identified parameters with the
        gauge removed, in tolerance units, descending.
    rank : int
        Number of identified parameter directions (``len(spectrum)``).
    condition : float
        ``sqrt(spectrum[0] / spectrum[-1])``.
    gauge : tuple of str
        The gauge directions found in the data and fixed (names from :data:`GAUGES`).
    gauge_residual : dict
        Per candidate gauge direction ``|S g| / (|S| |g|)``: ~1e-16 for a gauge.
    poses : ndarray, shape (N, 3) [m, m, rad]
        Maximum-likelihood pose of every sample on the calibrated robot (NaN where
        not determined), in the calibrated (gauge) frame.
    pose_covariance : ndarray, shape (N, 3, 3)
        Of each pose for the calibrated parameters.
    chi2_before, chi2_after : ndarray, shape (N,)
        Whitened residual chi-square of each sample at its ML pose on the
        nominal and on the calibrated robot.
    dof_samples : ndarray of int, shape (N,)
        Measurements of each sample minus 3.
    dof : int
        All measurements of the used samples minus 3 per sample minus ``rank``.
    used : ndarray of bool, shape (N,)
        Samples that entered the fit.
    bias : ndarray, shape (M,)
        The bias correction subtracted from the joint ML estimate (parameter
        units; zero without ``bias_correction``).
    even_covariance : ndarray, shape (M, M)
        The part of ``covariance`` from the error's part even in the noise
        (second order, not in the inverse information): the recording's own
        and the bias correction's, ``(1 + 1/bias_pairs) S^-1 V S^-1``
        (docs/calibration.md, section 5); zero without ``bias_correction``.
    iterations : int
    converged : bool

    """

    geometry: object
    parameters: Tuple[ParameterEstimate, ...]
    covariance: np.ndarray
    information: np.ndarray
    spectrum_all: np.ndarray
    spectrum: np.ndarray
    rank: int
    condition: float
    gauge: Tuple[str, ...]
    gauge_residual: dict
    poses: np.ndarray
    pose_covariance: np.ndarray
    chi2_before: np.ndarray
    chi2_after: np.ndarray
    dof_samples: np.ndarray
    dof: int
    used: np.ndarray
    bias: np.ndarray
    even_covariance: np.ndarray
    iterations: int
    converged: bool
    _gauge_fix: dict = field(default=None, repr=False)

    def report(self):
        """Return the human-readable report: residuals, gauge, rank and the parameter table."""
        lines = []
        used = self.used
        n_used = int(used.sum())
        before, after = self.chi2_before[used], self.chi2_after[used]
        dofs = self.dof_samples[used].sum()
        lines.append(f'samples used: {n_used} of {used.size}; iterations: {self.iterations}'
                     f' ({"converged" if self.converged else "NOT converged"})')
        lines.append(f'residual chi2 per sample: before {np.mean(before):.4g}, after '
                     f'{np.mean(after):.4g} (expected about {dofs / max(n_used, 1):.4g}); '
                     f'total after {after.sum():.6g} on {self.dof} dof')
        lines.append('gauge fixed: ' + (', '.join(self.gauge) + ' (held at nominal in the '
                                        'tolerance-weighted mean)' if self.gauge else
                                        'none (the data fix every frame)'))
        lines.append(f'identified directions (rank): {self.rank} of {len(self.parameters)}; '
                     f'condition {self.condition:.4g}')
        head = f'{"parameter":<28} {"nominal":>12} {"estimate":>12} {"95 % interval":>27}  ' \
               f'identified'
        lines.append(head)
        lines.append('-' * len(head))
        for p in self.parameters:
            if p.identified:
                lo, hi = p.interval95
                iv = f'[{lo:.6g}, {hi:.6g}]'
            else:
                iv = '-'
            lines.append(f'{p.name:<28} {p.nominal:>12.6g} {p.estimate:>12.6g} {iv:>27}  '
                         f'{"yes" if p.identified else "no (nominal kept)"}')
        return '\n'.join(lines)

    def align(self, geometry, poses=None):
        """
        Express another description of the robot in this calibration's gauge.

        The calibrated parameters are defined up to the gauge (e.g. where the base
        frame is); to compare them with a known truth (a simulation's true robot,
        a survey) the truth is moved by the gauge transformation that makes it
        satisfy the same constraints as the estimate.

        Parameters
        ----------
        geometry : Geometry
            Same cables as the calibrated one.
        poses : array_like, shape (N, 3), optional
            Poses in ``geometry``'s frames, transformed along.

        Returns
        -------
        geometry : Geometry
        poses : ndarray, shape (N, 3) or None

        """
        fix = self._gauge_fix
        if not fix or not fix['gauges']:
            return geometry, (None if poses is None else np.array(poses, dtype=float))
        return _align(geometry, poses, fix)


# ------------------------------------------------------------------ parameters
def table(geometry):
    """
    Per-cable table the calibration kernels read, shape (n, N_TABLE).

    Parameters
    ----------
    geometry : Geometry

    Returns
    -------
    ndarray, shape (n, 13)
        Columns ``T_*`` of :mod:`cdpm_fk.core.kernels.calibration`.

    """
    G = np.empty((geometry.n, kc.N_TABLE))
    G[:, kc.T_AX:kc.T_AY + 1] = geometry.anchors
    G[:, kc.T_PX:kc.T_PY + 1] = geometry.attachments
    G[:, kc.T_R] = geometry.pulley_radius
    G[:, kc.T_SIDE] = geometry.pulley_side
    G[:, kc.T_ENTRY] = geometry.pulley_entry_angle
    G[:, kc.T_OFFSET] = geometry.length_offset
    G[:, kc.T_SCALE] = geometry.length_scale
    G[:, kc.T_ANGLE_OFFSET] = geometry.angle_offset
    G[:, kc.T_SIGN] = geometry.angle_sign
    G[:, kc.T_SL] = geometry.length_stddev
    G[:, kc.T_ST] = geometry.angle_stddev
    return G


def _candidates(geometry, parameters, tolerance):
    """Candidate parameters: (cable, kind, local kind, label) rows and their tolerances."""
    radius = geometry.pulley_radius
    stddev = geometry.parameter_stddev
    rows, tol = [], []
    for kind in PARAMETERS:
        if kind not in parameters:
            continue
        for i in range(geometry.n):
            if kind == 'pulley_radius' and not radius[i] > 0.0:
                continue                        # a point anchor has no radius to estimate
            for local, axis in _KINDS[kind]:
                rows.append((i, kind, local, axis))
                given = tolerance.get(kind) if tolerance else None
                if given is None:
                    s = stddev.get(kind)
                    given = float(s[i]) if s is not None and float(s[i]) > 0.0 \
                        else DEFAULT_TOLERANCE[kind]
                tol.append(float(given))
    return rows, np.array(tol)


def _index_map(n, rows, free):
    P = np.full((n, kc.N_LOCAL), -1, dtype=np.int64)
    for j, (i, _kind, local, _axis) in enumerate(rows):
        if free[j]:
            P[i, local] = j
    return P


def _values(G, rows):
    return np.array([G[i, _COLUMN[local]] for i, _k, local, _a in rows])


def _set_values(G0, rows, theta):
    G = G0.copy()
    for j, (i, _k, local, _a) in enumerate(rows):
        G[i, _COLUMN[local]] = theta[j]
    return G


# ----------------------------------------------------------------------- gauge
def _generators(G, rows):
    """
    Candidate gauge directions at the table ``G``, shape (len(GAUGES), M), parameter units.

    Base frame: translation moves every anchor; a rotation (about the anchors'
    centroid) turns the anchors and adds to every angle offset (and, on a
    pulley whose reel direction stays put, changes the wrapped arc, which the
    length offset takes up).  Platform frame: translation and rotation of
    every attachment.  Scale: anchors (about their centroid), attachments and
    radii grow, the length scales shrink.
    """
    M = len(rows)
    g = np.zeros((len(GAUGES), M))
    a = G[:, kc.T_AX:kc.T_AY + 1]
    centre = a.mean(axis=0)
    arc = _arc_per_entry(G)
    for j, (i, kind, local, _axis) in enumerate(rows):
        ax, ay = a[i] - centre
        px, py = G[i, kc.T_PX], G[i, kc.T_PY]
        if local == kc.K_AX:
            g[0, j], g[2, j], g[6, j] = 1.0, -ay, ax
        elif local == kc.K_AY:
            g[1, j], g[2, j], g[6, j] = 1.0, ax, ay
        elif local == kc.K_ANGLE_OFFSET:
            g[2, j] = 1.0
        elif local == kc.K_OFFSET:
            g[2, j] = G[i, kc.T_SCALE] * arc[i]
        elif local == kc.K_PX:
            g[3, j], g[5, j], g[6, j] = -1.0, py, px
        elif local == kc.K_PY:
            g[4, j], g[5, j], g[6, j] = -1.0, -px, py
        elif local == kc.K_R:
            g[6, j] = G[i, kc.T_R]
        elif local == kc.K_SCALE:
            g[6, j] = -G[i, kc.T_SCALE]
    return g


def _arc_per_entry(G):
    """``dl / d entry_angle`` of each cable, through the model kernel (central difference)."""
    from .kernels.cable_model import OUT_SIZE, cable_predict
    out = np.empty(OUT_SIZE)
    d = np.zeros(G.shape[0])
    h = 1e-6
    for i in range(G.shape[0]):
        if not G[i, kc.T_R] > 0.0:
            continue
        # a platform point 3 radii (at least 0.5 m) away below the pulley: the arc's
        # derivative in the entry angle does not depend on where the platform is
        off = max(3.0 * G[i, kc.T_R], 0.5)
        x, y = G[i, kc.T_AX] - G[i, kc.T_PX], G[i, kc.T_AY] - G[i, kc.T_PY] - off
        v = []
        for e in (G[i, kc.T_ENTRY] + h, G[i, kc.T_ENTRY] - h):
            cable_predict(G[i, kc.T_AX], G[i, kc.T_AY], G[i, kc.T_PX], G[i, kc.T_PY],
                          G[i, kc.T_R], G[i, kc.T_SIDE], e, x, y, 0.0, out)
            v.append(out[0])
        d[i] = (v[0] - v[1]) / (2.0 * h)
    return d


def _null_space(A, M):
    """Orthonormal basis (M, k) of the vectors orthogonal to the columns of ``A`` (M, c)."""
    if A.shape[1] == 0:
        return np.eye(M)
    U, s, _ = np.linalg.svd(A, full_matrices=True)
    r = int(np.sum(s > 1e-12 * max(s.max(), 1.0)))
    return U[:, r:]


def _gauge(Ss, gs_all):
    """
    Return the candidate directions the data leave unchanged: ``(names, residuals, C)``.

    ``C`` (M, k) holds the unit gauge directions (tolerance-scaled); a candidate
    is a gauge when ``|S g| <= 1e-7 |S| |g|``.
    """
    names, res, cols = [], {}, []
    norm = np.linalg.norm(Ss, 2)
    for name, g in zip(GAUGES, gs_all):
        gn = np.linalg.norm(g)
        if gn == 0.0:
            continue                        # it moves no parameter being estimated
        r = float(np.linalg.norm(Ss @ g) / (norm * gn)) if norm > 0 else 0.0
        res[name] = r
        if r <= _GAUGE_NULL:
            names.append(name)
            cols.append(g / gn)
    M = Ss.shape[0]
    return tuple(names), res, (np.column_stack(cols) if cols else np.zeros((M, 0)))


def _section(C, fixed):
    """
    Return an orthonormal basis ``Q`` (M, m) of the gauge section.

    ``u = Q z`` is orthogonal to every gauge direction (columns of ``C``) and
    zero on the ``fixed`` parameters.
    """
    M = C.shape[0]
    A = np.column_stack([C] + [np.eye(M)[:, j:j + 1] for j in np.flatnonzero(fixed)])
    return _null_space(A, M)


def _section_covariance(Ss, Q):
    """Covariance (M, M) of the scaled parameters in the section; inf where undetermined."""
    F = Q.T @ Ss @ Q
    F = 0.5 * (F + F.T)
    lam, V = np.linalg.eigh(F)
    top = lam.max() if lam.size else 0.0
    good = lam > _RANK_TOL * top if top > 0 else np.zeros(lam.size, bool)
    QV = Q @ V
    cov = (QV[:, good] / lam[good]) @ QV[:, good].T
    var = np.diag(cov).copy()
    if (~good).any():
        weak = np.sum(QV[:, ~good] ** 2, axis=1) > 1e-12
        var[weak] = math.inf
    return cov, var, np.sort(lam[good])[::-1], F


def _select(Ss, C, ratio):
    """
    Fix, one at a time, the parameter worst determined until all others are within ``ratio``.

    Variances are those in the gauge section (tolerance units); the gauge
    constraints stay (a fixed parameter is held at nominal relative to the
    gauge frame, so the frame keeps its meaning).  Returns (fixed, Q).
    """
    fixed = np.zeros(Ss.shape[0], dtype=bool)
    while True:
        Q = _section(C, fixed)
        if Q.shape[1] == 0:
            return fixed, Q
        _cov, var, _spec, _F = _section_covariance(Ss, Q)
        var = np.where(fixed, -1.0, var)
        worst = int(np.argmax(var))
        if not var[worst] > ratio * ratio:
            return fixed, Q
        fixed[worst] = True


# ------------------------------------------------------------------ the solver
class _Problem:
    """Arrays of one calibration run and the kernel calls on them."""

    def __init__(self, G0, rows, L, A, K, kw):
        self.G0, self.rows = G0, rows
        self.L, self.A, self.K, self.kw = L, A, K, kw
        self.N, self.n = L.shape
        self.M = len(rows)
        self.blocks = max((self.N + kc.BLOCK - 1) // kc.BLOCK, 1)

    def refine(self, theta, X, max_iter=30):
        G = _set_values(self.G0, self.rows, theta)
        X = X.copy()
        chi2 = np.empty(self.N)
        cov = np.empty((self.N, 6))
        status = np.empty(self.N, dtype=np.int64)
        kc.refine_poses(G, self.L, self.A, self.K, self.kw, max_iter, X, chi2, cov, status)
        return X, chi2, cov, status

    def normal(self, theta, X, per_sample=False):
        """
        Reduced normal equations ``(S, b, chi2, used)`` at (theta, X).

        With ``per_sample`` a fifth item: each sample's own term of ``b``, (N, M).
        """
        G = _set_values(self.G0, self.rows, theta)
        P = _index_map(self.n, self.rows, np.ones(self.M, dtype=bool))
        S_parts = np.empty((self.blocks, self.M, self.M))
        b_parts = np.empty((self.blocks, self.M))
        chi2 = np.empty(self.N)
        used = np.empty(self.N, dtype=np.bool_)
        scores = np.empty((self.N if per_sample else 0, self.M))
        kc.accumulate(G, P, self.L, self.A, self.X_or(X), self.K, self.kw, S_parts, b_parts,
                      chi2, used, scores)
        T = S_parts.sum(axis=0)
        out = (T + T.T - np.diag(np.diag(T)), b_parts.sum(axis=0), chi2, used)
        return out + (scores,) if per_sample else out

    @staticmethod
    def X_or(X):
        return np.ascontiguousarray(X, dtype=float)


def _solve(prob, theta0, X0, tol, Q, mask, max_iterations, start_scores=False):
    """
    Levenberg-Marquardt over the section ``theta = theta0 + T Q z``; poses re-solved.

    Returns ``(theta, X, cost, iterations, converged, scores)``: with
    ``start_scores`` ``scores`` is every sample's reduced score at the start
    (``theta0``, its poses solved) and whether the sample is used, ``(U, used)``;
    else None.
    """
    theta = theta0.copy()
    X, chi2, _cov, _st = prob.refine(theta, X0)
    cost = float(np.sum(chi2[mask]))
    mu = 1e-4
    converged = False
    it = 0
    scores = None
    prev = None
    for it in range(1, max_iterations + 1):
        if start_scores and scores is None:
            S, b, _c, used, U = prob.normal(theta, X, per_sample=True)
            scores = (U, used & mask)
        else:
            S, b, _c, used = prob.normal(theta, X)
        Fs = Q.T @ (tol[:, None] * S * tol[None, :]) @ Q
        h = Q.T @ (tol * b)
        accepted = False
        while mu < 1e12:
            Fd = Fs + mu * np.diag(np.maximum(np.diag(Fs), 1e-12 * np.trace(Fs) / len(Fs)))
            try:
                z = np.linalg.solve(Fd, h)
            except np.linalg.LinAlgError:
                mu *= 10.0
                continue
            theta_t = theta + tol * (Q @ z)
            X_t, chi2_t, _cov, _st = prob.refine(theta_t, X)
            if np.all(np.isfinite(chi2_t[mask])):
                cost_t = float(np.sum(chi2_t[mask]))
                if cost_t <= cost:
                    step = float(z @ Fs @ z)
                    theta, X, cost = theta_t, X_t, cost_t
                    mu = max(mu * 0.1, 1e-9)
                    accepted = True
                    break
            mu *= 10.0
        if not accepted:
            converged = True          # no step lowers the cost: at the minimum
            break
        # |z|_F^2: every direction moved < 0.01 sigma, or the next step would move it
        # < 0.003 sigma: the iteration converges linearly (the information leaves out
        # the poses' curvature), the next step about this one times its ratio to the last
        if step < _STEP_TOL or (prev is not None and step < prev
                                and step * step / prev < 0.1 * _STEP_TOL):
            converged = True
            break
        prev = step
    return theta, X, cost, it, converged, scores


_WINDOWS = (3, 5, 9, 15, 25, 41)


def _smoothed(X, cov6):
    """
    Return the poses smoothed along the recording as far as their own noise explains it.

    A centred moving average of the finite poses (orientation unwrapped), of
    the widest window in :data:`_WINDOWS` whose removed part ``x - x_w`` has a
    mean Mahalanobis square (under the poses' covariance) within 10 % of what
    white noise alone gives, ``3 (1 - 1/w)``: the motion itself is kept.
    Returns ``(poses, window)``; window 1 = unchanged.
    """
    ok = np.all(np.isfinite(X), axis=1) & np.all(np.isfinite(cov6), axis=1)
    idx = np.flatnonzero(ok)
    if idx.size < 2 * _WINDOWS[0]:
        return X, 1
    Y = X[idx].copy()
    Y[:, 2] = np.unwrap(Y[:, 2])
    c = cov6[idx]
    P = np.stack([c[:, [0, 1, 2]], c[:, [1, 3, 4]], c[:, [2, 4, 5]]], axis=1)
    Pinv = np.linalg.inv(P)
    best, window = Y, 1
    for w in _WINDOWS:
        if w > idx.size:
            break
        kernel = np.ones(w) / w
        Z = np.stack([np.convolve(np.pad(Y[:, j], w // 2, mode='edge'), kernel, mode='valid')
                      for j in range(3)], axis=-1)
        d = Y - Z
        if np.mean(np.einsum('ki,kij,kj->k', d, Pinv, d)) > 1.1 * 3.0 * (1.0 - 1.0 / w):
            break
        best, window = Z, w
    out = X.copy()
    out[idx] = best
    out[idx, 2] = wrap_angle(best[:, 2])
    return out, window


def _bootstrap_bias(prob, theta, X, pose_cov, tol, Q, mask, max_iterations, seed, pairs,
                    rounds):
    """
    Parametric-bootstrap bias correction of the ML estimate.

    Recordings are simulated from a candidate ``theta_c`` (at the ML poses
    smoothed along the recording, :func:`_smoothed`: a pose's own noise would
    otherwise enter the bias; the original pattern of missing values) with
    noise ``+e`` and ``-e``: the mean of the two refits cancels the part of
    the error linear in the noise and keeps its mean.  ``theta_c`` starts at
    the estimate and is moved by the difference between the estimate and that
    mean (``rounds`` times): the parameters whose ML estimate would, on
    average, be the one observed.

    Returns ``(corrected, poses, iterations, V)``.  ``V`` (M, M, parameter
    units) is the sum over the samples of the variance of a sample's reduced
    score even in the noise, ``w_k = (U_k(+e) + U_k(-e)) / 2`` at ``theta_c``
    (the last round; a mean over the pairs): ``S^-1 V S^-1`` is the covariance
    of the estimate's part even in the noise, in the recording (its own) and
    in each pair's mean (the correction's).  Estimated by successive
    differences along the recording, ``V = 1/2 sum (w_k+1 - w_k)(..)^T``,
    which leaves out how the mean of ``w_k`` changes along the motion
    (docs/calibration.md, section 5).
    """
    rng = np.random.default_rng(seed)
    known = np.all(np.isfinite(prob.K), axis=1)
    ks = np.where(prob.kw > 0, 1.0 / np.sqrt(np.where(prob.kw > 0, prob.kw, 1.0)), 0.0)
    n_pairs = max(int(pairs), 1)
    noise = [(rng.standard_normal(prob.L.shape), rng.standard_normal(prob.A.shape),
              rng.standard_normal(prob.K.shape)) for _p in range(n_pairs)]
    theta_c, X_c, cov_c = theta.copy(), X, pose_cov
    iterations = 0
    n_rounds = max(int(rounds), 1)
    V = np.zeros((theta.size, theta.size))
    for _r in range(n_rounds):
        last = _r == n_rounds - 1
        # the recording's poses for theta_c (its ML poses), smoothed: consistent with it
        X_sim, _window = _smoothed(X_c, cov_c)
        G = _set_values(prob.G0, prob.rows, theta_c)
        Xc = np.ascontiguousarray(np.where(np.isfinite(X_sim), X_sim, 0.0))
        Lp, Ap = np.empty_like(prob.L), np.empty_like(prob.A)
        kc.predict(G, Xc, Lp, Ap)
        gone = ~np.all(np.isfinite(X_c), axis=1)[:, None]
        Lp[~np.isfinite(prob.L) | gone] = np.nan
        Ap[~np.isfinite(prob.A) | gone] = np.nan
        sl, st, sign = G[:, kc.T_SL], G[:, kc.T_ST], G[:, kc.T_SIGN]
        mean = np.zeros_like(theta)
        for zL, zA, zK in noise:
            scores = []
            for sgn in (1.0, -1.0):
                Kb = np.where(known[:, None], Xc + sgn * zK * ks, np.nan)
                Kb[:, 2] = wrap_angle(Kb[:, 2])
                sim = _Problem(prob.G0, prob.rows,
                               np.ascontiguousarray(Lp + sgn * zL * sl),
                               np.ascontiguousarray(wrap_angle(Ap + sgn * zA * st * sign)),
                               np.ascontiguousarray(Kb), prob.kw)
                theta_b, _X, _cost, it, _conv, sc = _solve(sim, theta_c, X_c, tol, Q, mask,
                                                           max_iterations, start_scores=last)
                mean += theta_b / (2 * n_pairs)
                iterations += it
                scores.append(sc)
            if last:
                V += _even_score_variance(scores) / n_pairs
        theta_c = theta_c + (theta - mean)
        X_c, _chi2, cov_c, _st = prob.refine(theta_c, X_c)
    return theta_c, X_c, iterations, V


def _even_score_variance(scores):
    """
    Sum over the samples of the variance of the even score, by successive differences.

    ``scores`` holds ``(U, used)`` of the ``+e`` and the ``-e`` recording; with
    ``w_k = (U_k(+) + U_k(-)) / 2`` over the samples used in both, in recording
    order, ``n / (n - 1) * 1/2 sum_k (w_k+1 - w_k)(w_k+1 - w_k)^T`` (M, M).
    """
    (Up, usedp), (Um, usedm) = scores
    idx = np.flatnonzero(usedp & usedm)
    if idx.size < 2:
        return np.zeros((Up.shape[1], Up.shape[1]))
    w = 0.5 * (Up[idx] + Um[idx])
    d = np.diff(w, axis=0)
    return (0.5 * idx.size / (idx.size - 1)) * (d.T @ d)


def _known(known_poses, known_pose_stddev, N):
    K = np.full((N, 3), np.nan)
    kw = np.zeros(3)
    if known_poses is None:
        return K, kw
    K = np.array(known_poses, dtype=float)
    if K.shape != (N, 3):
        raise ValueError(f'known_poses: expected shape ({N}, 3), got {K.shape}')
    s = np.broadcast_to(np.asarray(known_pose_stddev if known_pose_stddev is not None
                                   else np.nan, dtype=float), (3,))
    if not np.all(s > 0) or not np.all(np.isfinite(s)):
        raise ValueError(f'known_pose_stddev: expected 1 or 3 finite numbers > 0 '
                         f'[m, m, rad], got {known_pose_stddev!r}')
    return K, 1.0 / s ** 2


def calibrate(geometry, *, lengths, arm_angles, known_poses=None, known_pose_stddev=None,
              parameters=DEFAULT_PARAMETERS, tolerance=None, identified_ratio=1.0,
              max_iterations=50, initial_poses=None, bias_correction=True, bias_pairs=1,
              bias_rounds=1, seed=0):
    """
    Calibrate the robot from a recording: ML parameters jointly with every pose.

    Parameters
    ----------
    geometry : Geometry
        The nominal robot (start point; its stddevs weight the measurements).
    lengths : array_like, shape (N, n) [m]
        Reported cable lengths as on the topic; NaN = missing.
    arm_angles : array_like, shape (N, n) [rad]
        Raw sensor-arm angles as on the topic; NaN = missing.
    known_poses : array_like, shape (N, 3) [m, m, rad], optional
        Independently measured poses (laser tracker, motion capture) in the
        base frame; rows with NaN = not measured.  They fix the frames (no gauge).
    known_pose_stddev : float or array_like, shape (3,) [m, m, rad]
        Their standard deviation; required with ``known_poses``.
    parameters : sequence of str
        Kinds to estimate, from :data:`PARAMETERS`.
    tolerance : dict, optional
        Kind -> tolerance overriding the robot file's ``uncertainty`` and
        :data:`DEFAULT_TOLERANCE` (the parameters' scale: gauge weights and the
        identifiability threshold).
    identified_ratio : float
        A parameter counts as identified when its standard deviation (the
        others estimated, the gauge fixed) is at most this times its tolerance.
    max_iterations : int
        Levenberg-Marquardt iterations.
    initial_poses : array_like, shape (N, 3), optional
        Start poses; default the fusion estimate on the nominal robot.
    bias_correction : bool
        Subtract the incidental-parameter bias of the joint ML estimate (each
        pose is a nuisance parameter; the bias is O(sigma^2) per sample and does
        not shrink with N), estimated by a parametric bootstrap at the estimate
        with antithetic noise pairs (docs/calibration.md).
    bias_pairs : int
        Antithetic pairs of simulated recordings (two fits each).
    bias_rounds : int
        Rounds of the correction (each one re-simulates at the corrected values).
    seed : int
        Seed of the bootstrap's noise (``np.random.default_rng``).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    ValueError
        On wrong shapes, unknown parameter kinds, or no usable sample.

    """
    n = geometry.n
    L = np.array(lengths, dtype=float)
    A = np.array(arm_angles, dtype=float)
    if L.ndim != 2 or L.shape[1] != n or A.shape != L.shape:
        raise ValueError(f'lengths and arm_angles: expected two arrays of shape (N, {n}), '
                         f'got {L.shape} and {A.shape}')
    if L.shape[0] < 1:
        raise ValueError('lengths: no sample to calibrate from')
    L = np.where(np.isfinite(L), L, np.nan)
    A = np.where(np.isfinite(A), A, np.nan)
    bad = [p for p in parameters if p not in PARAMETERS]
    if bad:
        raise ValueError(f'parameters: unknown kind {bad[0]!r} (known: {", ".join(PARAMETERS)})')
    if not identified_ratio > 0:
        raise ValueError(f'identified_ratio: must be > 0, got {identified_ratio!r}')
    N = L.shape[0]
    K, kw = _known(known_poses, known_pose_stddev, N)
    G0 = table(geometry)
    rows, tol = _candidates(geometry, tuple(parameters), tolerance)
    M = len(rows)
    prob = _Problem(G0, rows, np.ascontiguousarray(L), np.ascontiguousarray(A), K, kw)
    theta0 = _values(G0, rows)
    # residuals before: ML poses on the nominal robot
    if initial_poses is None:
        X_nom, chi2_before, _cov, status = _start_poses(geometry, prob, theta0, L, A)
    else:
        X_nom, chi2_before, _cov, status = prob.refine(
            theta0, np.array(initial_poses, dtype=float).reshape(N, 3))
    mask = status != 2
    if not mask.any():
        raise ValueError('calibrate: no sample has a determined pose on the nominal robot')
    gs_all = _generators(G0, rows) / tol[None, :]       # tolerance-scaled directions
    S, _b, _c, used = prob.normal(theta0, X_nom)
    Ss = tol[:, None] * S * tol[None, :]
    names, res, C = _gauge(Ss, gs_all)
    iterations, theta, X = 0, theta0, X_nom
    converged = True
    fixed = None
    for _round in range(3):
        # which parameters the recording identifies: at the start, then at the estimate
        fixed_new, Q = _select(Ss, C, identified_ratio)
        if fixed is not None and np.array_equal(fixed_new, fixed):
            break
        fixed = fixed_new
        if Q.shape[1]:
            start = theta0 + tol * (Q @ (Q.T @ ((theta - theta0) / tol)))   # on the section
            X_start = X_nom if _round == 0 else X
            theta, X, _cost, it, converged, _u = _solve(prob, start, X_start, tol, Q, mask,
                                                        max_iterations)
            iterations += it
        else:
            theta, X = theta0, X_nom
        X, chi2_after, pcov, status = prob.refine(theta, X)
        S, _b, _c, used = prob.normal(theta, X)
        Ss = tol[:, None] * S * tol[None, :]
    Q = _section(C, fixed)
    bias = np.zeros(M)
    V_even = np.zeros((M, M))
    if bias_correction and Q.shape[1]:
        theta_ml = theta
        theta, X, it, V_even = _bootstrap_bias(prob, theta, X, pcov, tol, Q, mask,
                                               max_iterations, seed, bias_pairs, bias_rounds)
        iterations += it
        bias = theta_ml - theta
        X, chi2_after, pcov, status = prob.refine(theta, X)
        S, _b, _c, used = prob.normal(theta, X)
        Ss = tol[:, None] * S * tol[None, :]
    theta = np.where(fixed, theta0, theta)       # exactly nominal (not to rounding)
    cov_s, var_s, spec, _F = _section_covariance(Ss, Q) if Q.shape[1] else \
        (np.zeros((M, M)), np.zeros(M), np.zeros(0), None)
    # the part of the error even in the noise (second order): the recording's own
    # and, independent of it, each antithetic pair's (the correction's), 1/pairs of it
    pairs = max(int(bias_pairs), 1)
    even_s = (1.0 + 1.0 / pairs) * (cov_s @ (tol[:, None] * V_even * tol[None, :]) @ cov_s)
    if fixed.any() and Q.shape[1]:
        # a parameter kept at nominal is uncertain by its tolerance (taken as 1 sigma):
        # its effect on the estimated ones, u = -P S e_f u_f, joins their covariance
        K_f = -cov_s @ Ss[:, fixed]
        cov_s = cov_s + K_f @ K_f.T
    cov_s = cov_s + even_s
    cov = tol[:, None] * cov_s * tol[None, :]
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    params = []
    for j, (i, kind, _local, axis) in enumerate(rows):
        name = f'{geometry.names[i]}.{kind}' + (f'.{axis}' if axis else '')
        est = theta[j]
        nom = theta0[j]
        if kind == 'angle_offset':
            est = float(wrap_angle(est))
        params.append(ParameterEstimate(
            name=name, cable=i, kind=kind, nominal=float(nom), estimate=float(est),
            stddev=float(std[j]) if not fixed[j] else math.nan, tolerance=float(tol[j]),
            identified=bool(not fixed[j])))
    poses = np.where((status != 2)[:, None], X, np.nan)
    poses[:, 2] = wrap_angle(poses[:, 2])
    pc = np.full((N, 3, 3), np.nan)
    iu = np.triu_indices(3)
    pc[:, iu[0], iu[1]] = pcov
    pc[:, iu[1], iu[0]] = pcov
    m_per = np.isfinite(L).sum(axis=1) + np.isfinite(A).sum(axis=1) \
        + 3 * np.all(np.isfinite(K), axis=1)
    dof_samples = (m_per - 3).astype(int)
    used_final = used & mask
    rank = int(spec.size)
    cal = _calibrated_geometry(geometry, rows, theta, std, fixed)
    return CalibrationResult(
        geometry=cal, parameters=tuple(params), covariance=cov, information=S,
        spectrum_all=np.sort(np.linalg.eigvalsh(Ss))[::-1] if M else np.zeros(0),
        spectrum=spec, rank=rank,
        condition=float(math.sqrt(spec[0] / spec[-1])) if rank else math.nan,
        gauge=names, gauge_residual=res, poses=poses, pose_covariance=pc,
        chi2_before=chi2_before, chi2_after=chi2_after, dof_samples=dof_samples,
        dof=int(dof_samples[used_final].sum() - rank), used=used_final,
        bias=np.where(fixed, 0.0, bias),
        even_covariance=tol[:, None] * even_s * tol[None, :],
        iterations=iterations, converged=converged,
        _gauge_fix=dict(gauges=names, rows=rows, tol=tol, theta0=theta0,
                        generators=gs_all, G0=G0))


def _start_poses(geometry, prob, theta0, L, A):
    """
    ML poses of every sample on the nominal robot (the solver's start) and their fit.

    The fusion estimate of every sample (:func:`cdpm_fk.estimate`, batch,
    without fault exclusion: the calibration fits every measurement), refined
    by :func:`kc.refine_poses`; returns ``(X, chi2, cov, status)`` of
    :meth:`_Problem.refine`.
    """
    from .estimators import estimate
    est = estimate(geometry, lengths=L, angles=geometry.arm_to_theta(A), method='fusion',
                   fault_exclusion=False)
    return prob.refine(theta0, np.where(np.asarray(est.valid)[:, None], est.pose, np.nan))


def _calibrated_geometry(geometry, rows, theta, std, fixed):
    """Return the nominal Geometry with the estimates (and their stddev) written in."""
    anchors = np.array(geometry.anchors, dtype=float)
    attachments = np.array(geometry.attachments, dtype=float)
    radius, offset, scale = (np.array(geometry.pulley_radius, dtype=float),
                             np.array(geometry.length_offset, dtype=float),
                             np.array(geometry.length_scale, dtype=float))
    angle_offset = np.array(geometry.angle_offset, dtype=float)
    sd = {k: np.array(v, dtype=float) for k, v in geometry.parameter_stddev.items()}
    for j, (i, kind, local, _axis) in enumerate(rows):
        if fixed[j]:
            continue
        v = theta[j]
        if local == kc.K_AX:
            anchors[i, 0] = v
        elif local == kc.K_AY:
            anchors[i, 1] = v
        elif local == kc.K_PX:
            attachments[i, 0] = v
        elif local == kc.K_PY:
            attachments[i, 1] = v
        elif local == kc.K_R:
            radius[i] = v
        elif local == kc.K_OFFSET:
            offset[i] = v
        elif local == kc.K_SCALE:
            scale[i] = v
        elif local == kc.K_ANGLE_OFFSET:
            angle_offset[i] = float(wrap_angle(v))
    # per coordinate stddev of a point: the larger of x and y
    point_sd = {}
    for j, (i, kind, _local, _axis) in enumerate(rows):
        if fixed[j]:
            continue
        if kind in ('anchor', 'attachment'):
            point_sd[(kind, i)] = max(point_sd.get((kind, i), 0.0), float(std[j]))
        else:
            sd[kind][i] = float(std[j])
    for (kind, i), v in point_sd.items():
        sd[kind][i] = v
    return replace(geometry, anchors=anchors, attachments=attachments,
                   angle_offset=angle_offset, pulley_radius=radius, length_offset=offset,
                   length_scale=scale, parameter_stddev=sd)


# -------------------------------------------------------------- gauge alignment
def _transform(G, poses, h, gauges):
    """
    Apply the gauge transformation ``h`` (one number per name in ``gauges``) to a table.

    Base (t, psi): anchors ``R a + t``, angle offsets and reel directions ``+ psi``,
    poses ``(R t_k + t, phi + psi)``.  Platform (d, beta): attachments
    ``R(beta)^T (p - d)``, poses ``(t_k + R(phi) d, phi + beta)``.  Scale k:
    anchors, attachments, radii and positions times k, length scales over k.
    """
    v = dict(zip(gauges, h))
    G = G.copy()
    X = None if poses is None else np.array(poses, dtype=float).copy()
    k = math.exp(v.get('scale', 0.0))
    G[:, kc.T_AX:kc.T_PY + 1] *= k
    G[:, kc.T_R] *= k
    G[:, kc.T_SCALE] /= k
    if X is not None:
        X[:, :2] *= k
    d = np.array([v.get('platform x', 0.0), v.get('platform y', 0.0)])
    beta = v.get('platform rotation', 0.0)
    if X is not None:
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        X[:, 0] += c * d[0] - s * d[1]
        X[:, 1] += s * d[0] + c * d[1]
        X[:, 2] = wrap_angle(X[:, 2] + beta)
    cb, sb = math.cos(beta), math.sin(beta)
    p = G[:, kc.T_PX:kc.T_PY + 1] - d
    G[:, kc.T_PX] = cb * p[:, 0] + sb * p[:, 1]
    G[:, kc.T_PY] = -sb * p[:, 0] + cb * p[:, 1]
    psi = v.get('base rotation', 0.0)
    t = np.array([v.get('base x', 0.0), v.get('base y', 0.0)])
    cp, sp = math.cos(psi), math.sin(psi)
    R = np.array([[cp, -sp], [sp, cp]])
    G[:, kc.T_AX:kc.T_AY + 1] = G[:, kc.T_AX:kc.T_AY + 1] @ R.T + t
    G[:, kc.T_ANGLE_OFFSET] = G[:, kc.T_ANGLE_OFFSET] + psi
    G[:, kc.T_ENTRY] = G[:, kc.T_ENTRY] + psi
    if X is not None:
        X[:, :2] = X[:, :2] @ R.T + t
        X[:, 2] = wrap_angle(X[:, 2] + psi)
    return G, X


def _align(geometry, poses, fix):
    """Solve for the gauge transformation putting ``geometry`` on the calibration's section."""
    from scipy.optimize import least_squares
    rows, tol, theta0 = fix['rows'], fix['tol'], fix['theta0']
    gauges = fix['gauges']
    C = np.array([fix['generators'][GAUGES.index(g)] for g in gauges])   # (k, M) scaled
    G = table(geometry)

    def constraint(h):
        Gt, _ = _transform(G, None, h, gauges)
        d = (_values(Gt, rows) - theta0) / tol
        for j, (_i, kind, _l, _a) in enumerate(rows):
            if kind == 'angle_offset':
                d[j] = wrap_angle(d[j] * tol[j]) / tol[j]
        return C @ d

    sol = least_squares(constraint, np.zeros(len(gauges)), xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    Gt, X = _transform(G, poses, sol.x, gauges)
    return replace(geometry, anchors=Gt[:, kc.T_AX:kc.T_AY + 1],
                   attachments=Gt[:, kc.T_PX:kc.T_PY + 1],
                   angle_offset=wrap_angle(Gt[:, kc.T_ANGLE_OFFSET]),
                   pulley_radius=Gt[:, kc.T_R], length_scale=Gt[:, kc.T_SCALE],
                   pulley_entry_angle=wrap_angle(Gt[:, kc.T_ENTRY])), X


def warmup():
    """
    Compile or load the calibration kernels: one short calibration of a small robot.

    Returns
    -------
    CalibrationResult

    """
    from .geometry import Geometry
    g = Geometry(anchors=[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]],
                 attachments=[[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]],
                 length_stddev=0.005, angle_stddev=0.02)
    k = np.arange(40.0)
    poses = np.column_stack([1.0 + 0.3 * np.cos(0.3 * k), 1.0 + 0.3 * np.sin(0.2 * k),
                             0.2 * np.sin(0.1 * k)])
    rho, theta = g.inverse_kinematics(poses)
    return calibrate(g, lengths=g.reported_lengths(rho), arm_angles=g.theta_to_arm(theta),
                     max_iterations=2, bias_correction=True)
