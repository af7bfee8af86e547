r"""
Estimators of a spatial (6-DOF) CDPM: maximum-likelihood fusion of any subset.

:func:`cdpm_fk.core.estimators.estimate` dispatches here for a
:class:`~cdpm_fk.core.spatial_geometry.SpatialGeometry`.  One compiled kernel
(:mod:`cdpm_fk.core.kernels.spatial`) serves every method: ``'fusion'`` uses
every present measurement, ``'lengths'`` only the lengths (n >= 6), ``'angles'``
only the angles; each is the maximum-likelihood estimate of that subset
(docs/spatial.md).  No rclpy here.
"""

import numpy as np

from . import integrity
from .estimators import _lane_estimate, Estimate
from .inputs import guess_margin_value
from .kernels import spatial as ks
from .spatial_geometry import SpatialGeometry

__all__ = ['estimate_spatial', 'fisher_information_spatial', 'cramer_rao_bound_spatial',
           'SPATIAL_METHODS', 'warmup']

SPATIAL_METHODS = ('fusion', 'lengths', 'angles')
STATUSES = np.array(('ok', 'excluded', 'inconsistent', 'unobservable', 'unconverged'))
_STATUS_NAMES = tuple(str(s) for s in STATUSES)

_MAX_ITER = 50
_TOL = 1e-10              # stop when the step has delta^T H delta <= _TOL (1 + chi2)
_EXPLAIN_MARGIN = 9.0     # a rival exclusion within this of the best: inconsistent
_PIVOT = 1e-10
_SAME_POSE = integrity.chi2_ppf(0.999, 6)
_AMBIGUITY = 9.0          # a distinct minimum within this of the estimate's chi2 is covered

_CONSTANTS = {}


def _constants(n, fault_exclusion, false_alarm_rate, guess_margin=0.0):
    key = (n, bool(fault_exclusion), float(false_alarm_rate), float(guess_margin))
    C = _CONSTANTS.get(key)
    if C is None:
        P = np.zeros(ks.N_PARAMS)
        P[ks.P_MAX_ITER], P[ks.P_TOL] = _MAX_ITER, _TOL
        P[ks.P_FAULT_EXCLUSION] = 1.0 if fault_exclusion else 0.0
        P[ks.P_EXPLAIN_MARGIN], P[ks.P_SAME_POSE] = _EXPLAIN_MARGIN, _SAME_POSE
        P[ks.P_PIVOT] = _PIVOT
        P[ks.P_GUESS_MARGIN], P[ks.P_AMBIGUITY] = guess_margin, _AMBIGUITY
        thr = integrity.chi2_threshold(np.arange(3 * n + 1), false_alarm_rate)
        C = _CONSTANTS[key] = ks.constants(P, thr)
        C.setflags(write=False)
    return C


def _table(g, sl, sa):
    """Return the kernel's per-cable table (n, G_COLUMNS), cached for the robot's stddevs."""
    if sl is None and sa is None:
        T = g.__dict__.get('_kernel_table')
        if T is not None:
            return T
    T = np.empty((g.n, ks.G_COLUMNS))
    T[:, ks.G_ANCHOR:ks.G_ANCHOR + 3] = g.anchors
    T[:, ks.G_ATTACH:ks.G_ATTACH + 3] = g.attachments
    T[:, ks.G_MOUNT:ks.G_MOUNT + 9] = g.mounts.reshape(g.n, 9)
    T[:, ks.G_SL] = g.length_stddev if sl is None else sl
    s = (g.angle_stddev if sa is None else sa).reshape(g.n, 2)
    T[:, ks.G_SAZ], T[:, ks.G_SEL] = s[:, 0], s[:, 1]
    T[:, ks.G_SWIVEL] = g.is_swivel
    T[:, ks.G_RADIUS] = g.swivel_radius
    T.setflags(write=False)
    if sl is None and sa is None:
        object.__setattr__(g, '_kernel_table', T)
    return T


def _workspace(g):
    W = g.__dict__.get('_kernel_workspace')
    if W is None:
        W = np.full(6, np.nan) if g.workspace is None else \
            np.array(g.workspace, dtype=float).reshape(6)
        W.setflags(write=False)
        object.__setattr__(g, '_kernel_workspace', W)
    return W


def _stddev(value, size, key):
    if value is None:
        return None
    a = np.array(value, dtype=float)
    if a.ndim == 0:
        a = np.full(size, float(a))
    if a.shape != (size,):
        raise ValueError(f'{key}: expected a number or {size} numbers, got shape {a.shape}')
    if not np.all(a > 0) or not np.all(np.isfinite(a)):
        raise ValueError(f'{key}: must be finite and > 0, got {a.tolist()}')
    return a


def _rows(value, width, key):
    """Return ``(rows (N, width), single)``; None -> one NaN row (shape from the others)."""
    a = np.array(value, dtype=float)
    if a.ndim == 1 and a.shape[0] == width:
        return a[None, :], True
    if a.ndim == 2 and a.shape[1] == width:
        return a, False
    raise ValueError(f'{key}: expected shape ({width},) or (N, {width}), got {a.shape}')


def estimate_spatial(geometry, lengths=None, angles=None, *, length_stddev=None,
                     angle_stddev=None, method='fusion', initial_guess=None,
                     fault_exclusion=True, false_alarm_rate=1e-3, guess_margin=0.0):
    """
    Estimate the 6-DOF pose of a spatial CDPM (see :func:`cdpm_fk.estimate`).

    Parameters
    ----------
    geometry : SpatialGeometry
    lengths : array_like, shape (n,) or (N, n) [m], optional
        NaN (or <= 0) = missing.
    angles : array_like, shape (2n,) or (N, 2n) [rad], optional
        (azimuth, elevation) of each cable in its gimbal's mount frame, or
        (swivel, wrap) of a swivel pulley, already mapped from the joints
        (:meth:`SpatialGeometry.joints_to_angles`); NaN = missing.
    length_stddev : float or array_like, shape (n,) [m], optional
    angle_stddev : float or array_like, shape (2n,) [rad], optional
    method : {'fusion', 'lengths', 'angles'}
    initial_guess : array_like, shape (7,) or (N, 7), optional
        ``[x, y, z, qx, qy, qz, qw]``; used where the loop-closure start does
        not exist (lengths only), beside the fixed starts.
    fault_exclusion : bool
    false_alarm_rate : float, in (0, 1)
    guess_margin : float, >= 0 [chi-square units]
        With ``initial_guess`` (tracking): the minimum reached from the guess is
        kept unless another fits better by more than this (the nodes pass 9).
        0 (default): the best fit wins.  Either way a second distinct minimum
        of the multi-start within 9 of the estimate's chi-square is covered by
        its covariance (docs/spatial.md, sect. 5).

    Returns
    -------
    Estimate
        ``pose`` (7,) or (N, 7) ``[x, y, z, qx, qy, qz, qw]`` (``qw >= 0``),
        ``covariance`` (6, 6) or (N, 6, 6) over ``(x, y, z, rot X, rot Y, rot Z)``
        (fixed axes) [m^2, m rad, rad^2], ``excluded_lengths``/``used_lengths``
        (n,), ``excluded_angles``/``used_angles`` (2n,).

    Raises
    ------
    ValueError
        On wrong shapes, non-positive standard deviations, an unknown method.

    """
    g = geometry
    guess_margin = guess_margin_value(guess_margin)
    if (method == 'fusion' and length_stddev is None and angle_stddev is None
            and type(fault_exclusion) is bool and type(false_alarm_rate) is float):
        est = _single_fusion(g, lengths, angles, initial_guess, fault_exclusion,
                             false_alarm_rate, guess_margin)
        if est is not None:
            return est
    if not isinstance(g, SpatialGeometry):
        raise ValueError('estimate_spatial: geometry must be a SpatialGeometry')
    if method not in SPATIAL_METHODS:
        raise ValueError(f'method: {method!r} is not a spatial method; expected one of '
                         f'{", ".join(SPATIAL_METHODS)}')
    if not (isinstance(false_alarm_rate, (int, float)) and 0.0 < false_alarm_rate < 1.0):
        raise ValueError(f'false_alarm_rate: must be in (0, 1), got {false_alarm_rate!r}')
    n = g.n
    parts = []
    for value, width, key in ((lengths, n, 'lengths'), (angles, 2 * n, 'angles'),
                              (initial_guess, 7, 'initial_guess')):
        parts.append(None if value is None else _rows(value, width, key))
    given = [p for p in parts if p is not None]
    N = max((p[0].shape[0] for p in given), default=1)
    single = all(p[1] for p in given) if given else True
    for p, key in zip(parts, ('lengths', 'angles', 'initial_guess')):
        if p is not None and p[0].shape[0] not in (1, N):
            raise ValueError(f'{key}: {p[0].shape[0]} rows, the other inputs have {N}')
    Z = np.full((N, 3 * n + 7), np.nan)
    if parts[0] is not None and method != 'angles':
        Z[:, :n] = parts[0][0]
    if parts[1] is not None and method != 'lengths':
        Z[:, n:3 * n] = parts[1][0]
    if parts[2] is not None:
        Z[:, 3 * n:] = parts[2][0]
    sl = _stddev(length_stddev, n, 'length_stddev')
    sa = _stddev(angle_stddev, 2 * n, 'angle_stddev')
    C = _constants(n, fault_exclusion, false_alarm_rate, guess_margin)
    out = np.empty((N, ks.out_columns(n)))
    run = ks.fuse_batch if N > 1 else ks.fuse_serial
    run(_table(g, sl, sa), _workspace(g), Z, C, out)
    return _unpack(out, n, method, single)


def _plain(values, size):
    """
    Whether ``values`` is a float64 vector of ``size`` the lean lane passes to its kernel.

    Native byte order, C-contiguous, aligned and writeable (``flags.carray``):
    the one array type the kernel is compiled (and cached) for, so that no
    input makes numba compile at run time; any other goes the general path.
    """
    return (type(values) is np.ndarray and values.shape == (size,)
            and values.dtype is _F64 and values.flags.carray)


_F64 = np.dtype(np.float64)       # native float64 (a byte-swapped one is another dtype)
_ndarray = np.ndarray


# the lean lane's "no guess": writeable like a caller's guess (one kernel signature for
# both); the kernel only reads it
_NO_GUESS = np.full(7, np.nan)


def _single_fusion(g, lengths, angles, initial_guess, fault_exclusion, false_alarm_rate,
                   guess_margin):
    """
    One ``'fusion'`` estimate of plain float vectors (the node's call), or None.

    The same kernel as the general path (:func:`.kernels.spatial.fuse_parts`:
    the row assembled in the kernel, one packed table per parameter set,
    cached on the geometry); only the input checks and the output packing are
    leaner (views of one output row, the flag arrays shared between estimates
    with the same output flags).
    """
    key = (fault_exclusion, false_alarm_rate, guess_margin)
    lane = g.__dict__.get('_kernel_packed', _NO_PACKED).get(key)
    if lane is None:                       # (K, the output fields by key, n, output size)
        n = g.n
        C = _CONSTANTS.get((n, fault_exclusion, false_alarm_rate, guess_margin))
        T = g.__dict__.get('_kernel_table')
        if C is None or T is None:
            return None
        K = ks.pack(C, _workspace(g), T)
        K.setflags(write=False)
        packed = dict(g.__dict__.get('_kernel_packed', _NO_PACKED))
        lane = packed[key] = (K, {}, n, (n,), (2 * n,), ks.O_USED + 3 * n)
        object.__setattr__(g, '_kernel_packed', packed)
    # plain vectors only (_plain, inline: this is the 1 kHz call)
    if not (type(lengths) is _ndarray and lengths.dtype is _F64 and lengths.shape == lane[3]
            and lengths.flags.carray and type(angles) is _ndarray and angles.dtype is _F64
            and angles.shape == lane[4] and angles.flags.carray):
        return None
    if initial_guess is None:
        initial_guess = _NO_GUESS
    elif not _plain(initial_guess, 7):
        return None
    o = np.empty(lane[5])
    chi2, fkey = ks.fuse_parts(lane[0], lengths, angles, initial_guess, o)
    return _lane_estimate(o, o[_POSE], o[_COV].reshape(6, 6), chi2, fkey, lane[1], _fields,
                          lane[2], 'fusion')


def _fields(o, n, method):
    """Return the lean lane's key-fixed fields of one output (``_lane_estimate``)."""
    code, ex = int(o[ks.O_STATUS]), int(o[ks.O_EXCLUDED])
    b = np.zeros(6 * n, dtype=bool)             # used l, used a, excluded l, excluded a
    b[:3 * n] = o[ks.O_USED:ks.O_USED + 3 * n] > 0.0
    if 0 <= ex < n:
        b[3 * n + ex] = True
    elif ex >= n:                                   # a cable's angle pair
        b[4 * n + 2 * (ex - n):4 * n + 2 * (ex - n) + 2] = True
    b.setflags(write=False)
    return {'valid': code < ks.UNOBSERVABLE, 'status': _STATUS_NAMES[code],
            'dof': int(o[ks.O_DOF]), 'excluded_lengths': b[3 * n:4 * n],
            'excluded_angles': b[4 * n:], 'used_lengths': b[:n], 'used_angles': b[n:3 * n],
            'method': method}


_POSE, _COV = slice(ks.O_POSE, ks.O_POSE + 7), slice(ks.O_COV, ks.O_COV + 36)
_NO_PACKED = {}


def _unpack(out, n, method, single):
    N = out.shape[0]
    code = out[:, ks.O_STATUS].astype(int)
    ex = out[:, ks.O_EXCLUDED].astype(int)
    excl_l = np.zeros((N, n), dtype=bool)
    excl_a = np.zeros((N, n, 2), dtype=bool)
    rows = np.flatnonzero((ex >= 0) & (ex < n))
    excl_l[rows, ex[rows]] = True
    rows = np.flatnonzero(ex >= n)
    excl_a[rows, ex[rows] - n, :] = True
    used = out[:, ks.O_USED:ks.O_USED + 3 * n] > 0.0
    fields = dict(pose=out[:, ks.O_POSE:ks.O_POSE + 7],
                  covariance=out[:, ks.O_COV:ks.O_COV + 36].reshape(N, 6, 6),
                  valid=code < ks.UNOBSERVABLE, status=STATUSES[code],
                  chi2=out[:, ks.O_CHI2], dof=out[:, ks.O_DOF].astype(int),
                  excluded_lengths=excl_l, excluded_angles=excl_a.reshape(N, 2 * n),
                  used_lengths=used[:, :n], used_angles=used[:, n:])
    if single:
        fields = {k: (v[0] if k not in ('valid', 'status', 'chi2', 'dof') else v[0].item())
                  for k, v in fields.items()}
    return Estimate(method=method, **fields)


def fisher_information_spatial(geometry, pose, *, length_stddev=None, angle_stddev=None,
                               use_lengths=None, use_angles=None):
    """
    Fisher information of the 6-DOF pose (docs/spatial.md, sect. 6).

    Parameters
    ----------
    geometry : SpatialGeometry
    pose : array_like, shape (7,) or (N, 7)
    length_stddev : float or array_like, shape (n,), optional
    angle_stddev : float or array_like, shape (2n,), optional
    use_lengths : array_like of bool, shape (n,) or (N, n), optional
    use_angles : array_like of bool, shape (2n,) or (N, 2n), optional

    Returns
    -------
    ndarray, shape (6, 6) or (N, 6, 6), over ``(x, y, z, rot X, rot Y, rot Z)``

    """
    g = geometry
    sl = _stddev(length_stddev, g.n, 'length_stddev')
    sa = _stddev(angle_stddev, 2 * g.n, 'angle_stddev')
    sl = g.length_stddev if sl is None else sl
    sa = g.angle_stddev if sa is None else sa
    with np.errstate(invalid='ignore', divide='ignore'):
        _, _, J_rho, J_ang = g.measurement_model(pose)
    wl = 1.0 / sl ** 2 * (1.0 if use_lengths is None else np.asarray(use_lengths, float))
    wa = 1.0 / sa ** 2 * (1.0 if use_angles is None else np.asarray(use_angles, float))
    wl = np.broadcast_to(wl, J_rho.shape[:-1])
    wa = np.broadcast_to(wa, J_ang.shape[:-1])
    J_rho = np.where(wl[..., None] > 0, J_rho, 0.0)
    J_ang = np.where(wa[..., None] > 0, J_ang, 0.0)
    return (np.einsum('...ki,...k,...kj->...ij', J_rho, wl, J_rho)
            + np.einsum('...ki,...k,...kj->...ij', J_ang, wa, J_ang))


def cramer_rao_bound_spatial(geometry, pose, **kwargs):
    """Inverse of :func:`fisher_information_spatial` (6, 6); NaN where singular."""
    info = fisher_information_spatial(geometry, pose, **kwargs)
    out = np.full(info.shape, np.nan)
    finite = np.all(np.isfinite(info), axis=(-2, -1))
    ok = np.array(finite)
    if np.any(finite):
        ok[finite] = np.linalg.cond(info[finite]) < 1e12
    if np.any(ok):
        out[ok] = np.linalg.inv(info[ok])
    return out


def warmup():
    """
    Compile or load the spatial kernels: one single and one batch solve of a small robot.

    Also the swivel-pulley kinematics (a single solve of the same robot with
    swivel pulleys).

    Returns
    -------
    (Estimate, Estimate, ndarray)
        The single and the batch estimate and the true poses (2, 7).

    """
    corners = np.array([[x, y, z] for z in (0.0, 2.0) for x in (-1.0, 1.0) for y in (-1.0, 1.0)])
    g = SpatialGeometry(anchors=corners, attachments=0.1 * (corners - [0.0, 0.0, 1.0]),
                        length_stddev=0.005, angle_stddev=0.02)
    pose = np.array([[0.1, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], [0.0, 0.1, 1.1, 0.1, 0.0, 0.0, 1.0]])
    rho, ang = g.inverse_kinematics(pose)
    # the swivel-pulley model of the geometry (its kinematics kernel and exit points)
    swivels = [{'axis': [0.0, 0.0, 1.0 if c[2] == 0.0 else -1.0],
                'reference': [-c[0], -c[1], 0.0], 'radius': 0.03} for c in corners]
    gs = SpatialGeometry(anchors=corners, attachments=g.attachments, length_stddev=0.005,
                         angle_stddev=0.02, swivels=swivels)
    gs.exit_points(pose[0])
    rho_s, ang_s = gs.inverse_kinematics(pose)
    estimate_spatial(gs, lengths=rho_s[0], angles=ang_s[0])
    single = estimate_spatial(g, lengths=rho[0], angles=ang[0])
    # the lean single lane (its packed kernel entry), with a guess as the nodes call it
    estimate_spatial(g, lengths=rho[0], angles=ang[0], initial_guess=pose[0],
                     guess_margin=9.0)
    estimate_spatial(g, lengths=rho[0], angles=ang[0], initial_guess=pose[0],
                     guess_margin=9.0)
    estimate_spatial(g, lengths=rho[0], angles=ang[0])          # ... and without a guess
    return single, estimate_spatial(g, lengths=rho, angles=ang), pose.copy()
