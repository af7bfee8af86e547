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
from .inputs import guess_margin_value, prepare_inputs
from .kernels import fusion as kf
from .kernels import methods as km
from .spatial_geometry import SpatialGeometry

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
_SAME_POSE_CHI2 = integrity.chi2_ppf(0.999, 3)   # two exclusions giving poses this close agree
_EXPLAIN_MARGIN = 9.0     # a rival exclusion fitting worse by this (likelihood 1:90) loses
_AMBIGUITY = 9.0          # a second minimum this close in chi2 is covered by the covariance
_SAME_MINIMUM = 1e-6      # two fits this close (d^T A d, i.e. 1e-3 sigma) are one minimum
_JOIN = 0.01              # a second start this close (0.1 sigma) to the first fit joins it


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
        """
        Names of the excluded measurements (single estimate), e.g. ``'cable_2/angle'``.

        For a spatial robot a gimbal's two angles are one item, ``'cable_2/angles'``.
        """
        if np.ndim(self.valid) != 0:
            raise ValueError('excluded_names is for a single estimate; index the batch first')
        if len(self.excluded_angles) == 2 * len(geometry.names):     # spatial: gimbal pairs
            pairs = np.asarray(self.excluded_angles).reshape(-1, 2).any(axis=1)
            return ([f'{nm}/length' for nm, e in zip(geometry.names, self.excluded_lengths)
                     if e] + [f'{nm}/angles' for nm, e in zip(geometry.names, pairs) if e])
        return ([f'{nm}/length' for nm, e in zip(geometry.names, self.excluded_lengths) if e]
                + [f'{nm}/angle' for nm, e in zip(geometry.names, self.excluded_angles) if e])


_SPATIAL = []      # the spatial estimators' module, imported at the first spatial call


# ------------------------------------------------------------------- entry point
def estimate(geometry, lengths=None, angles=None, *, length_stddev=None, angle_stddev=None,
             method='fusion', initial_guess=None, fault_exclusion=True,
             false_alarm_rate=1e-3, guess_margin=0.0):
    """
    Estimate the platform pose from cable lengths and/or cable angles.

    Parameters
    ----------
    geometry : Geometry
    lengths : array_like, shape (n,) or (N, n) [m], optional
        Cable lengths as the reels report them, ``length_scale * l_i +
        length_offset`` of the geometric lengths ``l_i`` (docs/pulleys.md;
        ``rho_i`` itself by default); NaN (or non-finite, or a geometric
        length <= 0) = missing.
    angles : array_like, shape (n,) or (N, n) [rad], optional
        Cable angles ``theta_i`` (base frame, already mapped from the sensor arm
        angles with :meth:`Geometry.arm_to_theta`); NaN = missing.
    length_stddev, angle_stddev : float or array_like, shape (n,) [m], [rad], optional
        Per-cable standard deviations (lengths: of the reported ones); default
        the geometry's (robot YAML).
    method : {'fusion', 'lengths', 'angles', 'three_components', 'paper'}
        Every method takes the lengths' offset and scale into account; a
        robot with pulleys has ``'fusion'`` only (the others refuse it).
    initial_guess : array_like, shape (3,) or (N, 3), optional
        Picks the assembly mode where several solutions fit the data equally
        (three lengths only, three angles only); e.g. the previous estimate.
    fault_exclusion : bool
        ``'fusion'`` only: test the residual chi-square and exclude one gross
        fault where redundancy allows.
    false_alarm_rate : float
        Probability of the chi-square test failing on fault-free data.
    guess_margin : float
        ``'fusion'`` with ``initial_guess`` (tracking): of two local fits the
        one nearer the guess is kept unless the other fits better by this much
        in chi-square (the nodes pass 9: a twin pose of one sensor kind must
        not capture the track on noise).  0 (default): the better fit wins.
        Either way a second minimum within 9 of the estimate's chi-square is
        covered by its covariance.  The same for a spatial robot (its
        multi-start minima, lengths only).

    A :class:`~cdpm_fk.core.spatial_geometry.SpatialGeometry` is estimated by
    :func:`cdpm_fk.core.spatial_estimators.estimate_spatial` (angles (2n,),
    pose (7,), covariance (6, 6); methods ``'fusion'``, ``'lengths'``,
    ``'angles'``).

    Returns
    -------
    Estimate

    Raises
    ------
    ValueError
        On wrong shapes, non-positive standard deviations, an unknown method or
        a method other than ``'fusion'`` on a robot with pulleys.
        Missing or non-finite measurement values never raise: unobservable
        rows come back with ``valid = False`` and NaN.

    """
    if type(geometry) is SpatialGeometry:          # 6-DOF: docs/spatial.md
        if not _SPATIAL:
            from . import spatial_estimators
            _SPATIAL.append(spatial_estimators)
        se = _SPATIAL[0]
        if (method == 'fusion' and length_stddev is None and angle_stddev is None
                and type(fault_exclusion) is bool and type(false_alarm_rate) is float
                and type(guess_margin) is float and 0.0 <= guess_margin < math.inf):
            est = se._single_fusion(geometry, lengths, angles, initial_guess, fault_exclusion,
                                    false_alarm_rate, guess_margin)      # the node's call
            if est is not None:
                return est
        return se.estimate_spatial(geometry, lengths, angles, length_stddev=length_stddev,
                                   angle_stddev=angle_stddev, method=method,
                                   initial_guess=initial_guess, fault_exclusion=fault_exclusion,
                                   false_alarm_rate=false_alarm_rate,
                                   guess_margin=guess_margin)
    if (method == 'fusion' and length_stddev is None and angle_stddev is None
            and type(fault_exclusion) is bool and type(false_alarm_rate) is float
            and type(guess_margin) is float):
        est = _single_fusion(geometry, lengths, angles, initial_guess, fault_exclusion,
                             false_alarm_rate, guess_margin)
        if est is not None:
            return est
    elif (method in km.METHOD_CODES and length_stddev is None and angle_stddev is None
            and type(fault_exclusion) is bool and type(false_alarm_rate) is float
            and 0.0 < false_alarm_rate < 1.0 and type(guess_margin) is float
            and 0.0 <= guess_margin < np.inf):
        est = _single_method(geometry, method, lengths, angles, initial_guess)
        if est is not None:
            return est
    # Missing rows carry NaN through the vectorised arithmetic by design (they are
    # masked at the end): keep numpy's floating-point warnings out of callers' logs.
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        return _estimate(geometry, lengths, angles, length_stddev, angle_stddev, method,
                         initial_guess, fault_exclusion, false_alarm_rate,
                         guess_margin_value(guess_margin))


def _estimate(geometry, lengths, angles, length_stddev, angle_stddev, method, initial_guess,
              fault_exclusion, false_alarm_rate, guess_margin):
    single, L, T, ml, ma, sl, st, guess = prepare_inputs(
        geometry, lengths=lengths, angles=angles, length_stddev=length_stddev,
        angle_stddev=angle_stddev, initial_guess=initial_guess, method=method,
        fault_exclusion=fault_exclusion, false_alarm_rate=false_alarm_rate).as_prepare()
    if method == 'fusion':
        return _fusion_estimate(geometry, np.where(ml, L, np.nan), np.where(ma, T, np.nan),
                                sl, st, guess, bool(fault_exclusion), float(false_alarm_rate),
                                guess_margin, single)
    N, n = L.shape
    if geometry.has_pulleys:
        raise ValueError(f'method {method!r}: the paper\'s closed forms have point anchors; '
                         f'this robot has pulleys ({geometry.source or "geometry"}): use '
                         f'method=\'fusion\'')
    L = np.where(ml, geometry.geometric_lengths(L), 0.0)      # reported -> geometric
    sl = sl / geometry.length_scale
    x, cov, valid, chi2, dof, used_l, used_a = km.solve(      # the paper's methods, compiled
        method, geometry.anchors, geometry.attachments, L, T, ml, ma, sl, st, guess=guess,
        workspace=_workspace(geometry))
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


def _kernel_params(fault_exclusion, guess_margin):
    P = np.zeros(kf.N_PARAMS)
    P[kf.P_MAX_ITER] = _MAX_ITER
    P[kf.P_REL_TOL], P[kf.P_NEWTON_TOL], P[kf.P_ABS_TOL] = _REL_TOL, _NEWTON_TOL, _ABS_TOL
    P[kf.P_CONTRACTION], P[kf.P_WELL_POSED] = _CONTRACTION, _WELL_POSED
    P[kf.P_MIRROR_MARGIN], P[kf.P_GUESS_MARGIN] = _MIRROR_MARGIN, guess_margin
    P[kf.P_SAME_MINIMUM], P[kf.P_JOIN] = _SAME_MINIMUM, _JOIN
    P[kf.P_SAME_POSE], P[kf.P_EXPLAIN_MARGIN] = _SAME_POSE_CHI2, _EXPLAIN_MARGIN
    P[kf.P_FAULT_EXCLUSION] = 1.0 if fault_exclusion else 0.0
    P[kf.P_AMBIGUITY] = _AMBIGUITY
    P.setflags(write=False)
    return P


_PARAMS = {}


def _fusion_constants(n, fault_exclusion, false_alarm_rate, guess_margin):
    """Return the kernel's constants (parameters and thresholds), cached by their key."""
    key = (fault_exclusion, false_alarm_rate, n, guess_margin)
    C = _PARAMS.get(key)
    if C is None:
        dof = np.arange(2 * n + 1)
        C = _PARAMS[key] = kf.constants(_kernel_params(fault_exclusion, guess_margin),
                                        integrity.chi2_threshold(dof, false_alarm_rate))
        C.setflags(write=False)
    return C


def _fusion_kernel(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate,
                   guess_margin=0.0):
    """Run the compiled fusion over rows; return the output array (N, columns)."""
    n = geometry.n
    N = L.shape[0]
    C = _fusion_constants(n, fault_exclusion, false_alarm_rate, guess_margin)
    Z = np.empty((N, 2 * n + 3))
    Z[:, :n], Z[:, n:2 * n] = L, T
    Z[:, 2 * n:] = np.nan if guess is None else guess
    out = np.empty((N, kf.out_columns(n)))
    run = kf.fuse_batch if N > 1 else kf.fuse_serial
    run(_geometry_table(geometry, sl, st), _workspace(geometry), Z, C, out)
    return out


def _fusion_estimate(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate,
                     guess_margin, single):
    """``'fusion'`` through the compiled kernel; the Estimate."""
    n = geometry.n
    out = _fusion_kernel(geometry, L, T, sl, st, guess, fault_exclusion, false_alarm_rate,
                         guess_margin)
    N = out.shape[0]
    pose = out[:, kf.O_POSE:kf.O_POSE + 3]
    cov = out[:, kf.O_COV:kf.O_COV + 9].reshape(N, 3, 3)
    code = out[:, kf.O_STATUS].astype(int)
    used = out[:, kf.O_USED:kf.O_USED + 2 * n] > 0.0
    used_l, used_a = used[:, :n], used[:, n:]
    valid = code < kf.UNOBSERVABLE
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
    """Per-cable constants (n, 11) the kernel reads; cached on the geometry for its stddevs."""
    if sl is None and st is None:
        G = geometry.__dict__.get('_kernel_table')
        if G is not None:
            return G
    G = np.empty((geometry.n, 11))
    G[:, 0:2], G[:, 2:4] = geometry.anchors, geometry.attachments
    G[:, 4] = geometry.length_stddev if sl is None else sl
    G[:, 5] = geometry.angle_stddev if st is None else st
    G[:, 6], G[:, 7], G[:, 8] = (geometry.pulley_radius, geometry.pulley_side,
                                 geometry.pulley_entry_angle)
    G[:, 9], G[:, 10] = geometry.length_offset, geometry.length_scale
    G.setflags(write=False)
    if sl is None and st is None:
        object.__setattr__(geometry, '_kernel_table', G)
    return G


def _workspace(geometry):
    """``(xmin, xmax, ymin, ymax)`` [m] of the geometry's workspace (NaN: none), cached."""
    W = geometry.__dict__.get('_kernel_workspace')
    if W is None:
        W = np.full(4, np.nan) if geometry.workspace is None else \
            np.array(geometry.workspace, dtype=float).reshape(4)
        W.setflags(write=False)
        object.__setattr__(geometry, '_kernel_workspace', W)
    return W


_F64 = np.dtype(np.float64)
_ndarray = np.ndarray


def _lane_vector(values, n, nan):
    """
    ``values`` as the lean lane passes it to the kernel, or None (the general path).

    None gives ``nan`` (missing); a float64 vector (n,), C-contiguous and
    writeable, is passed as it is (any other array type would compile a new
    kernel specialisation at run time); another float vector (n,) or a list of
    floats is copied into one.
    """
    if values is None:
        return nan
    if type(values) is np.ndarray:
        if values.shape != (n,) or values.dtype.kind != 'f':
            return None
        if values.dtype is _F64 and values.flags.carray:
            return values
        return np.array(values, dtype=_F64)
    if type(values) in (list, tuple) and len(values) == n and \
            all(type(v) is float for v in values):
        return np.array(values, dtype=_F64)
    return None


_NO_PACKED = {}
_NAN_VECTORS = {}      # private, never handed out: writeable (one kernel specialisation)
_NAN3 = np.full(3, np.nan)
_out_columns = kf.out_columns
_fuse_one = kf.fuse_one
_new_estimate = object.__new__
_set_attribute = object.__setattr__
_USED = kf.O_USED
_UNOBSERVABLE = kf.UNOBSERVABLE
assert kf.O_POSE == 0 and kf.O_COV == 3      # the lean lane's (rows, 3) output views


def _packed_constants(geometry, fault_exclusion, false_alarm_rate, guess_margin):
    """
    Return the lean lane of a parameter set, ``(K, templates, n, shape, (n,))``, cached.

    ``K`` is :func:`.kernels.fusion.pack` of the geometry's table, ``templates``
    :func:`_lane_estimate`'s fields by output key, ``shape`` the output's
    (:func:`.kernels.fusion.fuse_one`).
    """
    C = _PARAMS.get((fault_exclusion, false_alarm_rate, geometry.n, guess_margin))
    if C is None:
        return None
    K = kf.pack(C, _workspace(geometry), _geometry_table(geometry, None, None))
    K.setflags(write=False)
    packed = dict(geometry.__dict__.get('_kernel_packed', _NO_PACKED))
    lane = packed[(fault_exclusion, false_alarm_rate, guess_margin)] = (
        K, {}, geometry.n, (-(-_out_columns(geometry.n) // 3), 3), (geometry.n,))
    object.__setattr__(geometry, '_kernel_packed', packed)
    return lane


def _lane_inputs(n, lengths, angles, initial_guess):
    """Return the three vectors as the lean lanes pass them to a kernel, or None."""
    nan = _NAN_VECTORS.get(n)
    if nan is None:
        nan = _NAN_VECTORS[n] = np.full(n, np.nan)
    lengths = _lane_vector(lengths, n, nan)
    angles = _lane_vector(angles, n, nan)
    initial_guess = _lane_vector(initial_guess, 3, _NAN3)
    if lengths is None or angles is None or initial_guess is None:
        return None
    return lengths, angles, initial_guess


def _lane_estimate(o, pose, covariance, chi2, key, templates, fields, n, method):
    """
    Build the ``Estimate`` of one single-call output ``o`` (a lean lane's last step).

    ``pose`` and ``covariance`` are views of ``o``, ``chi2`` a float and
    ``key`` the kernel's :func:`.kernels.lane.output_key`.  The other fields
    (valid, status, dof, the read-only flag arrays, the method) are fixed by
    the key: ``fields(o, n, method)`` builds them into a dict once per key,
    kept in ``templates`` (bounded), and each estimate gets a copy; key -1
    builds them anew.  The dataclass ``__init__`` is skipped: the fields are
    set as one dict.
    """
    t = templates.get(key)
    if t is None:
        t = fields(o, n, method)
        if key >= 0:
            if len(templates) > 256:        # bounded: a robot's flag patterns are few
                templates.clear()
            templates[key] = t
    d = t.copy()
    d['pose'] = pose
    d['covariance'] = covariance
    d['chi2'] = chi2
    est = _new_estimate(Estimate)
    _set_attribute(est, '__dict__', d)
    return est


def _fusion_fields(o, n, method):
    """:func:`_lane_estimate`'s fields of a planar ``'fusion'`` output (:mod:`.kernels.fusion`)."""
    o = o.reshape(-1)
    code, ex = int(o[kf.O_STATUS]), int(o[kf.O_EXCLUDED])
    b = np.zeros(4 * n, dtype=bool)
    b[:2 * n] = o[_USED:_USED + 2 * n] > 0.0
    if ex >= 0:
        b[2 * n + ex] = True
    b.setflags(write=False)
    return {'valid': code < _UNOBSERVABLE, 'status': _STATUS_NAMES[code],
            'dof': int(o[kf.O_DOF]), 'excluded_lengths': b[2 * n:3 * n],
            'excluded_angles': b[3 * n:], 'used_lengths': b[:n], 'used_angles': b[n:2 * n],
            'method': method}


def _method_fields(o, n, method):
    """:func:`_lane_estimate`'s fields of a paper's method (:func:`.kernels.methods.solve_one`)."""
    o = o.reshape(-1)
    valid = bool(o[12] > 0.0)
    b = np.zeros(4 * n, dtype=bool)
    b[:2 * n] = o[15:15 + 2 * n] > 0.0
    b.setflags(write=False)
    return {'valid': valid, 'status': 'ok' if valid else 'unobservable', 'dof': int(o[14]),
            'excluded_lengths': b[2 * n:3 * n], 'excluded_angles': b[3 * n:],
            'used_lengths': b[:n], 'used_angles': b[n:2 * n], 'method': method}


def _single_fusion(geometry, lengths, angles, initial_guess, fault_exclusion,
                   false_alarm_rate, guess_margin):
    """
    One ``'fusion'`` estimate on the lean lane (the 1 kHz node's call), or None.

    Takes float vectors and the geometry's own standard deviations; any
    other input goes through the general path (None), which validates it.
    The output is a ``(rows, 3)`` array: the pose its row 0 and the
    covariance its rows 1 to 3, views without a reshape.
    """
    lane = geometry.__dict__.get('_kernel_packed', _NO_PACKED).get(
        (fault_exclusion, false_alarm_rate, guess_margin))
    if lane is None:
        lane = _packed_constants(geometry, fault_exclusion, false_alarm_rate, guess_margin)
        if lane is None:
            return None
    # plain float64 vectors as they are (inline: the 1 kHz call), any other form copied
    if (type(lengths) is _ndarray and lengths.dtype is _F64 and lengths.shape == lane[4]
            and lengths.flags.carray and type(angles) is _ndarray and angles.dtype is _F64
            and angles.shape == lane[4] and angles.flags.carray):
        initial_guess = _NAN3 if initial_guess is None else \
            _lane_vector(initial_guess, 3, _NAN3)
        if initial_guess is None:
            return None
    else:
        inputs = _lane_inputs(lane[2], lengths, angles, initial_guess)
        if inputs is None:
            return None
        lengths, angles, initial_guess = inputs
    o = np.empty(lane[3])
    chi2, key = _fuse_one(lane[0], lengths, angles, initial_guess, o)
    return _lane_estimate(o, o[0], o[1:4], chi2, key, lane[1], _fusion_fields, lane[2],
                          'fusion')


def _single_method(geometry, method, lengths, angles, initial_guess):
    """
    One estimate of a paper's method on the lean lane (as :func:`_single_fusion`), or None.

    Float vectors and the geometry's own standard deviations only, on a robot
    without pulleys (the general path refuses one with them).
    """
    n = geometry.n
    lane = geometry.__dict__.get('_kernel_methods_packed')
    if lane is None:
        if geometry.has_pulleys:
            return None
        K = km.pack(geometry.anchors, geometry.attachments, geometry.length_stddev,
                    geometry.angle_stddev, geometry.length_offset, geometry.length_scale,
                    _workspace(geometry))
        K.setflags(write=False)
        lane = (K, {})
        object.__setattr__(geometry, '_kernel_methods_packed', lane)
    inputs = _lane_inputs(n, lengths, angles, initial_guess)
    if inputs is None:
        return None
    o = np.empty((-(-(15 + 2 * n) // 3), 3))    # methods.solve_one's output
    code = km.METHOD_CODES[method]
    chi2, key = _solve_one(code, lane[0], *inputs, o)
    return _lane_estimate(o, o[0], o[1:4], chi2, key * 8 + code, lane[1], _method_fields, n,
                          method)


_solve_one = km.solve_one


_STATUS_NAMES = tuple(str(s) for s in _KERNEL_STATUS)


def warmup():
    """Compile or load the kernels behind :func:`estimate` (one call of each path)."""
    from .geometry import Geometry
    g = Geometry(anchors=[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]],
                 attachments=[[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]])
    rho, theta = g.inverse_kinematics(np.array([[1.0, 1.0, 0.1], [0.9, 1.1, -0.2]]))
    estimate(g, lengths=rho[0], angles=theta[0])
    estimate(g, lengths=rho[0], angles=theta[0])     # the lean lane (packed kernel entry)
    estimate(g, lengths=rho[0], angles=theta[0], method='paper')    # the methods' lane
    estimate(g, lengths=rho, angles=theta)
    p = Geometry(anchors=g.anchors, attachments=g.attachments, pulley_radius=0.03,
                 pulley_side=[-1, 1, -1, 1], pulley_entry_angle=[-1.6, -1.6, 1.6, 1.6])
    rho, theta = p.inverse_kinematics(np.array([[1.0, 1.0, 0.1], [0.9, 1.1, -0.2]]))
    estimate(p, lengths=rho, angles=theta)
