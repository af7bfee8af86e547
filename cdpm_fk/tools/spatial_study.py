r"""
The spatial (6-DOF) part of the simulation study (``make eval``, docs/eval_spatial.md).

For each example robot (``config/spatial_frame_8.yaml``, fully constrained;
``config/spatial_crane_8.yaml``, suspended), three studies:

1. **Accuracy** over a grid of workspace positions and orientations (tilts of
   0 to 45 deg about four horizontal axes, six yaws 60 deg apart): the
   estimators ``'lengths'`` (lengths only, multi-start), ``'angles'`` (angles
   only) and ``'fusion'`` against the Cramer-Rao bound of the measurements
   each uses: RMS error over RMS bound in position and orientation, NEES of
   the estimate's own covariance (6 dof), coverage of its 95 % ellipsoid.
2. **Other minima** (assembly modes, mirror poses): how often an estimate lies
   more than 5 standard deviations of the bound from the truth, whether that
   is another minimum fitting at least as well as the truth's own, the truth's
   minimum itself, or a better minimum the search missed; its status; whether
   its covariance covers the truth; what tracking (the true pose as
   ``initial_guess``, ``guess_margin=9``) and the fusion of the same samples do.
3. **Faults**, simulated by :class:`cdpm_fk.sim.simulation.SensorSimulator`
   along a Lissajous trajectory (tilts to about 43 deg, any yaw): one stuck
   gimbal joint, one length biased by 5, 10, 20 standard deviations, a slack
   cable (the simulator's: its length reads long; and with the sag of the
   cable seen by its gimbal, :func:`slack_sag_angles`).  Detection and
   exclusion rates beside the rate the linearised model predicts (a
   noncentral chi-square), accuracy after exclusion, and the false-alarm rate
   of fault-free data beside the chi-square test's design rate.

Errors are ``e = (t_hat - t, log(R_hat R^T))`` over fixed axes
(docs/spatial.md, sect. 1); "distance in sigma" is ``sqrt(e^T B^-1 e)`` with
``B`` the bound.  The study functions return plain dicts of numpy arrays;
:func:`run` writes ``eval_spatial.md``, ``eval_spatial.json`` and
``figures/spatial_*.png``.  ``bench/bench_spatial.py`` uses
:func:`random_poses` and :func:`accuracy` from here.  No rclpy here.
"""

import json
import math
from pathlib import Path
import time

import numpy as np

from ..core.bounds import cramer_rao_bound
from ..core.estimators import estimate
from ..core.geometry import Geometry, wrap_angle
from ..core.integrity import chi2_cdf, chi2_ppf
from ..core.spatial_geometry import quat_multiply, rotation_error, rotvec_to_quat
from ..sim.simulation import Fault, SensorModel, SensorSimulator
from ..sim.spatial_trajectories import SpatialLissajousTrajectory

__all__ = ['ROBOTS', 'METHODS', 'random_poses', 'tilt_deg', 'orientation_grid', 'grid_poses',
           'pose_error', 'accuracy', 'summary', 'accuracy_study', 'summarise_accuracy',
           'minima_study', 'slack_sag_angles', 'fault_study', 'run']

#: The example robots, relative to the package root.
ROBOTS = ('config/spatial_frame_8.yaml', 'config/spatial_crane_8.yaml')
#: The estimators compared (``estimate(method=...)``).
METHODS = ('lengths', 'angles', 'fusion')
#: An estimate farther than this from the truth, in standard deviations of the bound,
#: is "distant" (another minimum or a breakdown of the bound).
DISTANT_SIGMA = 5.0
#: Probability of a distance beyond DISTANT_SIGMA under the Gaussian law of the bound.
DISTANT_GAUSSIAN = 1.0 - chi2_cdf(DISTANT_SIGMA ** 2, 6)
CHI2_6_95 = chi2_ppf(0.95, 6)
CHI2_6_999 = chi2_ppf(0.999, 6)
FALSE_ALARM_RATE = 1e-3                 # estimate()'s default, the test's design rate
GUESS_MARGIN = 9.0                      # the nodes' tracking margin
_LABEL = {'lengths': 'lengths only', 'angles': 'angles only', 'fusion': 'fusion'}
_COLOURS = {'lengths': 'tab:blue', 'angles': 'tab:orange', 'fusion': 'tab:red'}
_MARKERS = {'lengths': 'o', 'angles': 's', 'fusion': '^'}
_ROOT = Path(__file__).resolve().parent.parent.parent


# ------------------------------------------------------------------- poses
def random_poses(g, rng, N, tilt_deg=45.0):
    """Poses (N, 7) uniform over the workspace, tilts up to ``tilt_deg``, any yaw."""
    ws = np.array(g.workspace)
    t = rng.uniform(ws[:, 0], ws[:, 1], size=(N, 3))
    tilt = rng.uniform(0.0, np.radians(tilt_deg), N)
    az = rng.uniform(0.0, 2 * np.pi, N)
    yaw = rng.uniform(-np.pi, np.pi, N)
    axis = np.stack([np.cos(az), np.sin(az), np.zeros(N)], 1)
    q = quat_multiply(rotvec_to_quat(axis * tilt[:, None]),
                      rotvec_to_quat(np.stack([0 * yaw, 0 * yaw, yaw], 1)))
    return np.concatenate([t, q], 1)


def tilt_deg(poses):
    """Tilt of the platform z axis from the base z axis [deg], (N,)."""
    x, y = poses[:, 3], poses[:, 4]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def orientation_grid(tilts_deg, axes_deg, yaws_deg):
    """
    Grid of orientations: a yaw, then a tilt about a horizontal base axis.

    Parameters
    ----------
    tilts_deg : sequence of float [deg]
        Tilts; a zero tilt is taken once (no axis).
    axes_deg : sequence of float [deg]
        Azimuths of the horizontal tilt axes from the base X axis.
    yaws_deg : sequence of float [deg]
        Yaws about the base Z axis, applied first.

    Returns
    -------
    quaternions : ndarray, shape (K, 4), (x, y, z, w)
    tilt, yaw : ndarray, shape (K,) [deg]

    """
    rows = []
    for tilt in tilts_deg:
        for axis in ((0.0,) if tilt == 0 else axes_deg):
            for yaw in yaws_deg:
                rows.append((tilt, axis, yaw))
    tilt, axis, yaw = (np.radians(np.array(c, dtype=float)) for c in zip(*rows))
    a = np.stack([np.cos(axis), np.sin(axis), np.zeros_like(axis)], 1)
    q = quat_multiply(rotvec_to_quat(a * tilt[:, None]),
                      rotvec_to_quat(np.stack([0 * yaw, 0 * yaw, yaw], 1)))
    return q, np.degrees(tilt), np.degrees(yaw)


def grid_poses(g, shape, orientations):
    """
    Every grid position of the workspace at every orientation.

    Parameters
    ----------
    g : SpatialGeometry
        With a ``workspace``.
    shape : (int, int, int)
        Grid points along x, y, z (edges included).
    orientations : ndarray, shape (K, 4)

    Returns
    -------
    poses : ndarray, shape (M * K, 7), position-major
    position : ndarray of int, shape (M * K,)
        Index of the grid position of each pose.
    positions : ndarray, shape (M, 3) [m]

    """
    ws = np.array(g.workspace, dtype=float)
    axes = [np.linspace(ws[k, 0], ws[k, 1], shape[k]) for k in range(3)]
    gx, gy, gz = np.meshgrid(*axes, indexing='ij')
    positions = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1)
    K = len(orientations)
    poses = np.concatenate([np.repeat(positions, K, axis=0),
                            np.tile(np.asarray(orientations, dtype=float), (len(positions), 1))],
                           1)
    return poses, np.repeat(np.arange(len(positions)), K), positions


def pose_error(pose, truth):
    """Error ``(t_hat - t, log(R_hat R^T))`` (..., 6) [m, rad], fixed axes."""
    return np.concatenate([pose[..., :3] - truth[..., :3],
                           rotation_error(pose[..., 3:], truth[..., 3:])], -1)


def _quadratic(err, cov):
    """``e^T C^-1 e`` per row, NaN where ``C`` is not finite or not positive definite."""
    out = np.full(err.shape[0], np.nan)
    ok = np.all(np.isfinite(err), 1) & np.all(np.isfinite(cov), (1, 2))
    if np.any(ok):
        with np.errstate(all='ignore'):
            L = np.linalg.cholesky(cov[ok])
        good = np.all(np.isfinite(L), (1, 2))
        y = np.linalg.solve(L[good], err[ok][good][..., None])[..., 0]
        rows = np.flatnonzero(ok)[good]
        out[rows] = np.einsum('ki,ki->k', y, y)
    return out


def _bound(g, poses, method):
    """Return the Cramer-Rao bound (P, 6, 6) of the measurements a method uses."""
    return cramer_rao_bound(g, poses,
                            use_lengths=np.zeros(g.n) if method == 'angles' else None,
                            use_angles=np.zeros(2 * g.n) if method == 'lengths' else None)


# -------------------------------------------- one batch against the bound (bench)
def summary(valid, err, crb, nees):
    """Pooled RMS error and RMS bound, NEES mean and 95 % coverage of the rows given."""
    return dict(
        valid=float(np.mean(valid)) if np.size(valid) else float('nan'), poses=int(len(nees)),
        rms_position_mm=1e3 * float(np.sqrt(np.mean(np.sum(err[:, :3] ** 2, 1)))),
        bound_position_mm=1e3 * float(np.sqrt(np.mean(np.trace(crb[:, :3, :3], axis1=1,
                                                               axis2=2)))),
        rms_rotation_deg=float(np.degrees(np.sqrt(np.mean(np.sum(err[:, 3:] ** 2, 1))))),
        bound_rotation_deg=float(np.degrees(np.sqrt(np.mean(np.trace(crb[:, 3:, 3:],
                                                                     axis1=1, axis2=2))))),
        nees=float(np.mean(nees)),
        coverage95=float(np.mean(nees <= CHI2_6_95)))


def accuracy(g, poses, rho, ang, bins=None, fault_exclusion=False):
    """
    Accuracy of one batch of noisy measurements (None: that sensor type not used).

    Returns :func:`summary` of the valid rows and, with ``bins`` (pairs of tilt
    limits [deg]), ``by_tilt``.  ``bench/bench_spatial.py`` calls this.
    """
    e = estimate(g, lengths=rho, angles=ang, fault_exclusion=fault_exclusion)
    ok = e.valid
    err = pose_error(e.pose[ok], poses[ok])
    crb = cramer_rao_bound(g, poses[ok], use_lengths=None if rho is not None else np.zeros(g.n),
                           use_angles=None if ang is not None else np.zeros(2 * g.n))
    nees = _quadratic(err, e.covariance[ok])
    out = summary(ok, err, crb, nees)
    if bins is not None:
        tilt = tilt_deg(poses[ok])
        out['by_tilt'] = {f'{lo:g}-{min(hi, 45):g}': summary(ok, err[sel], crb[sel], nees[sel])
                          for lo, hi in bins
                          for sel in [(tilt >= lo) & (tilt < hi)]}
    return out


# ------------------------------------------------------------ 1. accuracy
def _noisy(g, poses, samples, rng):
    """Noisy lengths (P, S, n) and angles (P, S, 2n) with the robot file's noise."""
    rho, ang = g.inverse_kinematics(poses)
    P, n = poses.shape[0], g.n
    R = rho[:, None, :] + g.length_stddev * rng.standard_normal((P, samples, n))
    A = wrap_angle(ang[:, None, :] + g.angle_stddev * rng.standard_normal((P, samples, 2 * n)))
    return R, A


def _inputs(g, method, R, A):
    return dict(lengths=None if method == 'angles' else R.reshape(-1, g.n),
                angles=None if method == 'lengths' else A.reshape(-1, 2 * g.n))


def _rows(g, est, truth, bound):
    """Per-row arrays of an estimate against the truth and the bound."""
    err = pose_error(est.pose, truth)
    return {'err': err, 'valid': np.asarray(est.valid), 'status': np.asarray(est.status),
            'chi2': np.asarray(est.chi2), 'pose': est.pose,
            'distance2': _quadratic(err, bound), 'nees': _quadratic(err, est.covariance)}


def accuracy_study(g, poses, *, samples, single_samples, rng, track=True):
    """
    Monte-Carlo run of the three estimators over given true poses.

    Parameters
    ----------
    g : SpatialGeometry
    poses : ndarray, shape (P, 7)
    samples : int
        Noisy measurement sets per pose for ``'fusion'``.
    single_samples : int
        The first ``single_samples`` of them are also solved by ``'lengths'``
        and ``'angles'`` (slower: multi-start).
    rng : numpy.random.Generator
    track : bool
        Also solve the single-sensor rows with the true pose as
        ``initial_guess`` and ``guess_margin=9`` (tracking).

    Returns
    -------
    dict
        ``poses``, ``tilt_deg`` (P,), ``measured_lengths``/``measured_angles``
        (P, S, n / 2n), and
        per method (``'lengths'``, ``'angles'``, ``'fusion'``): ``bound``
        (P, 6, 6), ``samples``, and row arrays of shape (P * S_m, ...): ``err``,
        ``valid``, ``status``, ``chi2``, ``pose``, ``distance2`` (``e^T B^-1
        e``), ``nees`` (``e^T C^-1 e``), ``time_s``; ``track`` likewise.

    """
    R, A = _noisy(g, poses, samples, rng)
    out = {'poses': poses, 'tilt_deg': tilt_deg(poses), 'measured_lengths': R,
           'measured_angles': A}
    for m in METHODS:
        S = samples if m == 'fusion' else min(single_samples, samples)
        truth = np.repeat(poses, S, axis=0)
        bound = _bound(g, poses, m)
        Bn = np.repeat(bound, S, axis=0)
        kw = _inputs(g, m, R[:, :S], A[:, :S])
        t0 = time.perf_counter()
        est = estimate(g, method=m, **kw)
        d = {'bound': bound, 'samples': S, 'time_s': time.perf_counter() - t0}
        d.update(_rows(g, est, truth, Bn))
        if track and m != 'fusion':
            d['track'] = _rows(g, estimate(g, method=m, initial_guess=truth,
                                           guess_margin=GUESS_MARGIN, **kw), truth, Bn)
        out[m] = d
    return out


def _pose_rows(d, mask):
    """Row selector (P * S,) of the poses in ``mask`` (P,)."""
    return np.repeat(np.asarray(mask, bool), d['samples'])


def _stats(d, rows, bound):
    """Summary of the valid rows ``rows`` of a method's row arrays (bound per row)."""
    v = rows & d['valid'] & np.isfinite(d['distance2'])
    n_rows = int(rows.sum())
    if not np.any(v):
        return {'rows': n_rows, 'valid': 0.0}
    err, B = d['err'][v], bound[v]
    s = summary(d['valid'][rows], err, B, d['nees'][v])
    far = d['distance2'][v] > DISTANT_SIGMA ** 2
    near = ~far
    s.update(rows=n_rows, valid=float(np.mean(d['valid'][rows])),
             ratio_position=s['rms_position_mm'] / s['bound_position_mm'],
             ratio_rotation=s['rms_rotation_deg'] / s['bound_rotation_deg'],
             nees_median=float(np.median(d['nees'][v])),
             distant=float(np.mean(far)), distant_rows=int(far.sum()),
             outside999=float(np.mean(d['nees'][v] > CHI2_6_999)),
             alarm=float(np.mean(d['status'][rows] != 'ok')))
    if np.any(near):
        sn = summary(near, err[near], B[near], d['nees'][v][near])
        s['ratio_position_near'] = sn['rms_position_mm'] / sn['bound_position_mm']
        s['ratio_rotation_near'] = sn['rms_rotation_deg'] / sn['bound_rotation_deg']
    names, counts = np.unique(d['status'][rows], return_counts=True)
    s['status'] = {str(k): int(c) for k, c in zip(names, counts)}
    return s


def summarise_accuracy(study, mask=None):
    """
    Pooled accuracy of each method over the poses in ``mask`` (default all).

    Returns
    -------
    dict
        Per method: :func:`summary` keys plus ``rows``, ``ratio_position``,
        ``ratio_rotation`` (RMS / RMS bound), ``ratio_*_near`` (the same
        without the distant rows), ``nees_median``, ``distant`` (fraction
        beyond :data:`DISTANT_SIGMA`), ``alarm`` (status not ``ok``) and
        ``status`` counts.

    """
    P = study['poses'].shape[0]
    mask = np.ones(P, bool) if mask is None else np.asarray(mask, bool)
    out = {}
    for m in METHODS:
        d = study[m]
        out[m] = _stats(d, _pose_rows(d, mask), np.repeat(d['bound'], d['samples'], axis=0))
    return out


def by_value(study, values):
    """:func:`summarise_accuracy` for each distinct value of a per-pose array (P,)."""
    return {float(v): summarise_accuracy(study, np.isclose(values, v))
            for v in np.unique(np.round(values, 6))}


# ------------------------------------------------------- 2. other minima
def minima_study(g, study):
    """
    Distant estimates of each method: what they are, their status, their covariance.

    A distant row (``e^T B^-1 e > 25``) is compared with the minimum reached
    from the truth (``initial_guess`` = truth, an unbeatable margin, no
    exclusion) on the same measurements: ``other_better`` (a different
    minimum with a chi-square no higher: the data cannot prefer the truth's),
    ``truth_minimum`` (it is the truth's own minimum: the bound is not
    reached locally), ``missed`` (a different minimum fitting worse: the
    search missed the better one), ``excluded`` (the estimate dropped a
    measurement, its chi-square is not comparable).

    Returns
    -------
    dict
        Per method: ``rows``, ``distant``, ``distant_rate``, ``expected``
        (Gaussian), the classes above, ``status`` counts of the distant rows,
        ``covered95`` (NEES within the 95 % ellipsoid), ``covered999``,
        ``nees_median``, ``distance_median``/``distance_max`` [sigma],
        ``by_tilt`` (distant rate per tilt); ``row_index``/``row_class`` (the
        distant rows and their class); ``track_distant``/``track_distant_rate`` (with the
        guess), ``fusion_distant`` and ``fusion_covered95`` of the fusion of the
        same samples; ``points`` (distance, own-covariance distance) of the
        distant rows for the figure.

    """
    out = {}
    poses = study['poses']
    R, A = study['measured_lengths'], study['measured_angles']
    fus = study['fusion']
    for m in METHODS:
        d = study[m]
        S = d['samples']
        far = d['valid'] & (d['distance2'] > DISTANT_SIGMA ** 2)
        rows = int(d['valid'].size)
        r = {'rows': rows, 'distant': int(far.sum()), 'distant_rate': float(far.mean()),
             'expected': DISTANT_GAUSSIAN}
        idx = np.flatnonzero(far)
        names, counts = np.unique(d['status'][idx], return_counts=True)
        r['status'] = {str(k): int(c) for k, c in zip(names, counts)}
        nees = d['nees'][idx]
        r['covered95'] = int(np.sum(nees <= CHI2_6_95))
        r['covered999'] = int(np.sum(nees <= CHI2_6_999))
        r['nees_median'] = float(np.median(nees)) if idx.size else None
        dist = np.sqrt(d['distance2'][idx])
        r['distance_median'] = float(np.median(dist)) if idx.size else None
        r['distance_max'] = float(np.max(dist)) if idx.size else None
        tilt = np.repeat(study['tilt_deg'], S)
        r['by_tilt'] = {float(t): float(np.mean(far[np.isclose(tilt, t)]))
                        for t in np.unique(np.round(study['tilt_deg'], 6))}
        r['points'] = np.stack([np.sqrt(d['distance2'][idx]), np.sqrt(nees)], 1)
        classes = dict(other_better=0, truth_minimum=0, missed=0, excluded=0)
        if idx.size:
            p, s = np.divmod(idx, S)
            kw = _inputs(g, m, R[p, s][:, None], A[p, s][:, None])
            ref = estimate(g, method=m, initial_guess=poses[p], guess_margin=1e9,
                           fault_exclusion=False, **kw)
            # one minimum: the two fits within 0.01 sigma (of the bound) of each other
            same = _quadratic(pose_error(d['pose'][idx], ref.pose), d['bound'][p]) < 1e-4
            excl = d['status'][idx] == 'excluded'
            better = d['chi2'][idx] <= ref.chi2 + 1e-6 * (1.0 + ref.chi2)
            label = np.where(excl, 'excluded', np.where(same, 'truth_minimum', np.where(
                better, 'other_better', 'missed')))
            classes = {k: int(np.sum(label == k)) for k in classes}
            r['row_index'], r['row_class'] = idx, label
            if m != 'fusion':
                f_rows = p * fus['samples'] + s           # the fusion of the same samples
                r['fusion_distant'] = int(np.sum(fus['distance2'][f_rows] > DISTANT_SIGMA ** 2))
                r['fusion_covered95'] = int(np.sum(fus['nees'][f_rows] <= CHI2_6_95))
                r['fusion_distance_max'] = float(np.sqrt(np.nanmax(fus['distance2'][f_rows])))
        r.update(classes)
        if 'track' in d:
            t = d['track']
            t_far = t['valid'] & (t['distance2'] > DISTANT_SIGMA ** 2)
            r['track_distant'] = int(t_far.sum())
            r['track_distant_rate'] = float(t_far.mean())
            r['track_covered95'] = int(np.sum(t['nees'][t_far] <= CHI2_6_95))
        out[m] = r
    return out


# ----------------------------------------------------------------- 3. faults
def slack_sag_angles(g, pose, cable, excess_m):
    r"""
    Gimbal angles of a slack cable that sags under its own weight.

    A uniform cable of length ``S = L + s`` hung between its anchor and its
    platform point ``L`` apart takes a catenary in the vertical plane through
    the chord: with ``h`` the horizontal span and ``v`` the rise from the anchor,
    ``y(x) = a cosh((x - x0) / a) + c``, where ``2 a sinh(h / 2a) = sqrt(S^2 - v^2)``
    (solved for ``z = h / 2a`` by bisection on ``sinh(z) / z``) and
    ``x0 = h / 2 - a asinh(v / (2 a sinh(h / 2a)))``.  The gimbal reads the
    cable's direction where it leaves the anchor, ``(e_h + y'(0) e_z)`` normalised
    with ``y'(0) = sinh(-x0 / a)``: below the chord by ``eps``, which for a small
    excess is ``sqrt(6 s / L)`` at any inclination (a parabola of vertical
    sag ``D``: ``s = 8 (D cos g)^2 / 3L``, ``eps = 4 D cos g / L``).  A vertical
    chord is left unchanged.

    Parameters
    ----------
    g : SpatialGeometry
    pose : ndarray, shape (N, 7)
    cable : ndarray of int, shape (N,)
        The slack cable of each pose.
    excess_m : float [m]
        Cable length beyond the chord, ``s``.

    Returns
    -------
    angles : ndarray, shape (N, 2) [rad]
        Noise-free (azimuth, elevation) of that cable's gimbal.
    eps : ndarray, shape (N,) [rad]
        The angle between the chord and the cable at the anchor.

    """
    P = g.platform_points(pose)                                    # (N, n, 3)
    rows = np.arange(len(pose))
    d = P[rows, cable] - g.anchors[cable]
    L = np.linalg.norm(d, axis=1)
    h = np.hypot(d[:, 0], d[:, 1])
    v = d[:, 2]
    S = L + excess_m
    k = np.sqrt(S * S - v * v) / np.where(h > 0, h, 1.0)          # sinh(z) / z = k >= 1
    lo, hi = np.zeros_like(k), np.full_like(k, 40.0)
    for _ in range(200):
        z = 0.5 * (lo + hi)
        big = np.sinh(z) / z > k
        hi, lo = np.where(big, z, hi), np.where(big, lo, z)
    z = 0.5 * (lo + hi)
    slope = np.sinh(np.arcsinh(v / np.where(h > 0, h, 1.0) * z / np.sinh(z)) - z)
    flat = h > 1e-9 * L
    e_h = d[:, :2] / np.where(flat, h, 1.0)[:, None]
    w = np.where(flat[:, None], np.concatenate([e_h, slope[:, None]], 1), d)
    w = w / np.linalg.norm(w, axis=1, keepdims=True)
    eps = np.arccos(np.clip(np.einsum('ni,ni->n', w, d) / L, -1.0, 1.0))
    m = np.einsum('nba,nb->na', g.mounts[cable], w)                # M^T w, mount frame
    return np.stack([np.arctan2(m[:, 1], m[:, 0]),
                     np.arctan2(m[:, 2], np.hypot(m[:, 0], m[:, 1]))], 1), eps


def fault_trajectory(g):
    """Lissajous over 80 % of the workspace, roll and pitch to 0.55 rad, yaw over +-pi."""
    ws = np.array(g.workspace, dtype=float)
    c, h = ws.mean(axis=1), (ws[:, 1] - ws[:, 0]) / 2.0
    return SpatialLissajousTrajectory(center=tuple(c), amplitude_m=tuple(0.8 * h),
                                      roll_amplitude_rad=0.55, pitch_amplitude_rad=0.55,
                                      yaw_amplitude_rad=math.pi)


def _fault_schedule(g, case, windows, window_s):
    """Faults (one per window, cycling over cables) and the faulty cable/joint per window."""
    n = g.n
    faults, target = [], []
    kind, size = case
    for k in range(windows):
        cable = k % n
        t0, t1 = k * window_s, (k + 1) * window_s
        if kind == 'stuck':
            joint = 2 * cable + (k // n) % 2                       # azimuth, then elevation
            faults.append(Fault('stuck', 'angles', (joint,), start_s=t0, end_s=t1))
            target.append(joint)
        elif kind == 'bias':
            sign = 1.0 if (k // n) % 2 == 0 else -1.0
            value = sign * size * float(g.length_stddev[cable])
            faults.append(Fault('bias', 'lengths', (cable,), start_s=t0, end_s=t1, value=value))
            target.append(cable)
        elif kind in ('slack', 'slack_sag'):
            if kind == 'slack':
                faults.append(Fault('slack', 'lengths', (cable,), start_s=t0, end_s=t1,
                                    value=size))
            target.append(cable)
    return faults, np.array(target, dtype=int)


def _predicted_detection(g, poses, fault_w):
    """Return the chi-square test's detection probability, linearised model, (N,)."""
    from scipy.stats import ncx2
    _, _, J_rho, J_ang = g.measurement_model(poses)
    s = np.concatenate([g.length_stddev, g.angle_stddev])
    J = np.concatenate([J_rho, J_ang], 1) / s[:, None]             # whitened (N, 3n, 6)
    H = J @ np.linalg.solve(np.einsum('nki,nkj->nij', J, J), np.swapaxes(J, 1, 2))
    r = fault_w - np.einsum('nij,nj->ni', H, fault_w)              # (I - H) w
    lam = np.einsum('ni,ni->n', r, r)
    dof = 3 * g.n - 6
    return ncx2.sf(chi2_ppf(1.0 - FALSE_ALARM_RATE, dof), dof, lam)


def fault_study(g, *, duration_s, rate_hz=10.0, window_s=4.0, seed=0,
                biases_sigma=(5.0, 10.0, 20.0), slack_m=0.03):
    """
    Simulate faults along :func:`fault_trajectory`, one per window, cycling over cables.

    Every case uses the simulator with the same seed, so its noise is that of
    the fault-free run, sample by sample; the sagging slack cable is the
    fault-free run with that cable's length ``slack_m`` long and its gimbal on
    :func:`slack_sag_angles` (plus the same noise).

    Returns
    -------
    dict
        ``clean`` and per case (``'stuck'``, ``'bias_5'``, ..., ``'slack'``,
        ``'slack_sag'``): ``rows``, ``detected`` (status not ``ok``),
        ``predicted`` (the linearised model's detection rate), ``excluded``,
        ``excluded_correct`` (a group of the faulty cable), ``excluded_wrong``,
        ``inconsistent``, ``missed`` (``ok``), ``accepted`` (``ok`` or
        ``excluded``) with its ``ratio_position``/``ratio_rotation`` against the
        bound of the measurements used, ``nees`` and ``coverage95``;
        ``coverage95_all`` (every valid row, own covariance); the RMS errors
        with and without exclusion; for ``'stuck'`` the rates by the size of the
        stuck error (``by_size``).

    """
    times = np.arange(0.0, duration_s, 1.0 / rate_hz)
    windows = int(math.ceil(duration_s / window_s))
    traj = fault_trajectory(g)
    model = SensorModel.from_geometry(g)
    clean = SensorSimulator(g, trajectory=traj, sensor_model=model, seed=seed).run(times)
    truth = clean['pose']
    window = np.minimum((times // window_s).astype(int), windows - 1)
    sig = np.concatenate([g.length_stddev, g.angle_stddev])
    out = {'duration_s': duration_s, 'rate_hz': rate_hz, 'window_s': window_s,
           'slack_m': slack_m, 'tilt_max_deg': float(tilt_deg(truth).max())}
    e0 = estimate(g, lengths=clean['lengths'], angles=clean['angles'])
    err0 = pose_error(e0.pose, truth)
    out['clean'] = {'rows': len(times), 'alarm': float(np.mean(e0.status != 'ok')),
                    'rms_position_mm': 1e3 * float(np.sqrt(np.mean(np.sum(err0[:, :3] ** 2,
                                                                          1)))),
                    'rms_rotation_deg': float(np.degrees(np.sqrt(np.mean(
                        np.sum(err0[:, 3:] ** 2, 1)))))}
    cases = [('stuck', ('stuck', None))]
    cases += [(f'bias_{b:g}', ('bias', b)) for b in biases_sigma]
    cases += [('slack', ('slack', slack_m)), ('slack_sag', ('slack_sag', slack_m))]
    for name, case in cases:
        faults, target = _fault_schedule(g, case, windows, window_s)
        if case[0] == 'slack_sag':
            L = clean['lengths'].copy()
            Aa = clean['angles'].copy()
            cab = target[window]
            rows = np.arange(len(times))
            L[rows, cab] += slack_m
            sag, eps = slack_sag_angles(g, truth, cab, slack_m)
            for k in range(2):
                j = 2 * cab + k
                noise = wrap_angle(clean['angles'][rows, j] - clean['true_angles'][rows, j])
                Aa[rows, j] = wrap_angle(sag[:, k] + noise)
            data = {'lengths': L, 'angles': Aa}
            out_extra = {'sag_deg_median': float(np.degrees(np.median(eps)))}
        else:
            data = SensorSimulator(g, trajectory=traj, sensor_model=model, faults=faults,
                                   seed=seed).run(times)
            out_extra = {}
        f = target[window]
        w = np.concatenate([data['lengths'] - clean['lengths'],
                            wrap_angle(data['angles'] - clean['angles'])], 1) / sig
        est = estimate(g, lengths=data['lengths'], angles=data['angles'])
        noex = estimate(g, lengths=data['lengths'], angles=data['angles'],
                        fault_exclusion=False)
        rows = np.arange(len(times))
        if case[0] == 'stuck':
            hit = est.excluded_angles[rows, 2 * (f // 2)]
            size = np.abs(wrap_angle(data['angles'][rows, f] - clean['true_angles'][rows, f])) \
                / g.angle_stddev[f]
        elif case[0] == 'slack_sag':
            hit = est.excluded_lengths[rows, f] | est.excluded_angles[rows, 2 * f]
        else:
            hit = est.excluded_lengths[rows, f]
        r = _fault_rates(g, est, noex, truth, hit)
        r.update(out_extra)
        if case[0] == 'slack_sag':                  # which of the cable's two groups went
            ex = est.status == 'excluded'
            r['excluded_length'] = float(np.mean(ex & est.excluded_lengths[rows, f]))
            r['excluded_gimbal'] = float(np.mean(ex & est.excluded_angles[rows, 2 * f]))
        r['predicted'] = float(np.mean(_predicted_detection(g, truth, w)))
        if case[0] == 'stuck':
            r['by_size'] = {}
            for lo, hi in ((0, 3), (3, 6), (6, 10), (10, 20), (20, np.inf)):
                sel = (size >= lo) & (size < hi)
                if np.any(sel):
                    r['by_size'][f'{lo:g}-{hi:g}'] = {
                        'rows': int(sel.sum()),
                        'detected': float(np.mean(est.status[sel] != 'ok')),
                        'excluded_correct': float(np.mean(hit[sel] & (est.status[sel]
                                                                      == 'excluded'))),
                        'inconsistent': float(np.mean(est.status[sel] == 'inconsistent'))}
            r['size_sigma_median'] = float(np.median(size))
        out[name] = r
    return out


def _fault_rates(g, est, noex, truth, hit):
    """Count detections and exclusions of one fault case; its accuracy."""
    st = est.status
    err = pose_error(est.pose, truth)
    excluded = st == 'excluded'
    accepted = est.valid & ((st == 'ok') | excluded)
    r = {'rows': int(len(st)), 'detected': float(np.mean(st != 'ok')),
         'excluded': float(np.mean(excluded)),
         'excluded_correct': float(np.mean(excluded & hit)),
         'excluded_wrong': float(np.mean(excluded & ~hit)),
         'inconsistent': float(np.mean(st == 'inconsistent')),
         'missed': float(np.mean(st == 'ok')),
         'other_status': float(np.mean(~np.isin(st, ('ok', 'excluded', 'inconsistent')))),
         'accepted': float(np.mean(accepted))}
    B = cramer_rao_bound(g, truth, use_lengths=est.used_lengths, use_angles=est.used_angles)
    nees = _quadratic(err, est.covariance)
    for key, sel in (('accepted', accepted), ('excluded_correct', excluded & hit)):
        sel = sel & np.isfinite(nees)
        if np.any(sel):
            s = summary(sel[sel], err[sel], B[sel], nees[sel])
            r[f'{key}_ratio_position'] = s['rms_position_mm'] / s['bound_position_mm']
            r[f'{key}_ratio_rotation'] = s['rms_rotation_deg'] / s['bound_rotation_deg']
            r[f'{key}_nees'] = s['nees']
            r[f'{key}_coverage95'] = s['coverage95']
            r[f'{key}_rms_position_mm'] = s['rms_position_mm']
    v = est.valid & np.isfinite(nees)
    r['coverage95_all'] = float(np.mean(nees[v] <= CHI2_6_95))
    r['rms_position_mm'] = 1e3 * float(np.sqrt(np.mean(np.sum(err[v, :3] ** 2, 1))))
    r['rms_rotation_deg'] = float(np.degrees(np.sqrt(np.mean(np.sum(err[v, 3:] ** 2, 1)))))
    e2 = pose_error(noex.pose, truth)
    n2 = _quadratic(e2, noex.covariance)
    r['noexcl_rms_position_mm'] = 1e3 * float(np.sqrt(np.mean(np.sum(e2[:, :3] ** 2, 1))))
    r['noexcl_rms_rotation_deg'] = float(np.degrees(np.sqrt(np.mean(np.sum(e2[:, 3:] ** 2,
                                                                           1)))))
    r['noexcl_coverage95'] = float(np.mean(n2[np.isfinite(n2)] <= CHI2_6_95))
    return r


# ----------------------------------------------------------------- the run
def config(quick):
    """Grid sizes of the quick and the full study."""
    if quick:
        return dict(grid=(2, 2, 2), tilts=(0.0, 45.0), axes=(45.0, 225.0),
                    yaws=(10.0, 130.0, 250.0), samples=20, single_samples=4,
                    fault_duration_s=60.0)
    return dict(grid=(4, 3, 3), tilts=(0.0, 15.0, 30.0, 45.0), axes=(45.0, 135.0, 225.0, 315.0),
                yaws=tuple(10.0 + 60.0 * k for k in range(6)), samples=10, single_samples=4,
                fault_duration_s=240.0)


def study_robot(g, cfg, seed):
    """Run the three studies on one robot; the per-row data stays in the result."""
    q, tilts, yaws = orientation_grid(cfg['tilts'], cfg['axes'], cfg['yaws'])
    poses, position, positions = grid_poses(g, cfg['grid'], q)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    study = accuracy_study(g, poses, samples=cfg['samples'],
                           single_samples=cfg['single_samples'], rng=rng)
    res = {'positions': positions, 'position': position, 'study': study,
           'accuracy': summarise_accuracy(study),
           'by_tilt': by_value(study, study['tilt_deg']),
           'by_position': {int(k): summarise_accuracy(study, position == k)
                           for k in range(len(positions))},
           'minima': minima_study(g, study)}
    res['time_accuracy_s'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    res['faults'] = fault_study(g, duration_s=cfg['fault_duration_s'], seed=seed + 1)
    res['time_faults_s'] = time.perf_counter() - t0
    fus = study['fusion']
    alarms = int(np.sum(fus['status'] != 'ok'))
    res['false_alarm'] = {'rows': int(fus['status'].size), 'alarms': alarms,
                          'rate': alarms / fus['status'].size,
                          'interval95': _wilson(alarms, fus['status'].size),
                          'design': FALSE_ALARM_RATE}
    return res


def _wilson(k, n, z=1.96):
    """Wilson 95 % interval of a binomial proportion."""
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(c - h, 0.0), min(c + h, 1.0)]


def run(out, *, quick=False, seed=0, figures=True, cmd=''):
    """
    Run the spatial study on both example robots; write the report, JSON and figures.

    Parameters
    ----------
    out : pathlib.Path
        Folder of ``eval_spatial.md``, ``eval_spatial.json`` and ``figures/``.
    quick : bool
        The reduced grid (under a minute).
    seed : int
    figures : bool
    cmd : str
        The command line, quoted in the report.

    Returns
    -------
    dict
        The JSON written (per robot: ``accuracy``, ``by_tilt``, ``minima``,
        ``faults``, ``false_alarm``, ...), plus ``markdown`` (the report) and
        ``headline`` (the markdown table for eval_results.md).

    """
    t_start = time.perf_counter()
    cfg = config(quick)
    results = {}
    for k, path in enumerate(ROBOTS):
        g = Geometry.from_yaml(_ROOT / path)
        results[path] = (g, study_robot(g, cfg, seed + 10 * k))
    elapsed = time.perf_counter() - t_start
    figs = out / 'figures'
    if figures:
        figs.mkdir(parents=True, exist_ok=True)
        figure_tilt(results, figs / 'spatial_tilt.png')
        for path, (g, r) in results.items():
            figure_positions(g, r, cfg, figs / f'spatial_positions_{_short(path)}.png')
        figure_minima(results, figs / 'spatial_minima.png')
        figure_faults(results, figs / 'spatial_faults.png')
    md = report(results, cfg, cmd, elapsed, quick)
    (out / 'eval_spatial.md').write_text(md + '\n')
    data = {'command': cmd, 'elapsed_s': elapsed, 'config': cfg,
            'distant_sigma': DISTANT_SIGMA, 'distant_gaussian': DISTANT_GAUSSIAN,
            'robots': {path: {k: v for k, v in r.items()
                              if k not in ('study', 'position', 'positions')}
                       | {'positions': r['positions']}
                       for path, (g, r) in results.items()}}
    (out / 'eval_spatial.json').write_text(json.dumps(_jsonable(data), indent=1) + '\n')
    data['markdown'] = md
    data['headline'] = headline_markdown(results)
    data['results'] = results
    return data


def _short(path):
    return Path(path).stem.replace('spatial_', '')


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()
                if k not in ('points', 'row_index', 'row_class')}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    return o


# ------------------------------------------------------------------ figures
def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, title):
    from .evaluate import _save as save
    save(fig, path, 90, title, fontsize=10)


def figure_tilt(results, path):
    """Error / bound and NEES versus tilt, per robot and method."""
    plt = _plt()
    fig, axes = plt.subplots(len(results), 3, figsize=(11.0, 3.3 * len(results)), sharex=True,
                             squeeze=False)
    for row, (p, (g, r)) in zip(axes, results.items()):
        tilts = sorted(r['by_tilt'])
        for m in METHODS:
            get = (lambda key: [r['by_tilt'][t][m].get(key, np.nan) for t in tilts])
            row[0].semilogy(tilts, get('ratio_position'), 'o-', color=_COLOURS[m], label=_LABEL[m])
            row[0].semilogy(tilts, get('ratio_position_near'), 'x--', color=_COLOURS[m], lw=0.8)
            row[1].semilogy(tilts, get('ratio_rotation'), 'o-', color=_COLOURS[m], label=_LABEL[m])
            row[1].semilogy(tilts, get('ratio_rotation_near'), 'x--', color=_COLOURS[m], lw=0.8)
            row[2].semilogy(tilts, get('nees'), 'o-', color=_COLOURS[m], label=_LABEL[m])
        row[2].axhline(6.0, color='k', lw=0.8, ls=':')
        for ax in row[:2]:
            ax.axhline(1.0, color='k', lw=0.8, ls=':')
        row[0].set_ylabel(f'{_short(p)}\nposition RMS / bound')
        row[1].set_ylabel('orientation RMS / bound')
        row[2].set_ylabel('NEES (6 expected)')
        for ax in row:
            ax.grid(alpha=0.3, which='both')
        row[0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel('tilt [deg]')
    _save(fig, path, 'Spatial robots: RMS error / Cramer-Rao bound and NEES vs tilt '
                     '(dashed: without the rows > 5 sigma)')


def figure_positions(g, r, cfg, path):
    """Per-position maps (one panel per height and method): position RMS / bound."""
    plt = _plt()
    from matplotlib.colors import LogNorm
    nx, ny, nz = cfg['grid']
    P = r['positions']
    xs, ys, zs = (np.unique(P[:, k]) for k in range(3))
    fig, axes = plt.subplots(len(METHODS), nz, figsize=(3.2 * nz + 1.0, 2.6 * len(METHODS)),
                             squeeze=False)
    norm = LogNorm(vmin=0.25, vmax=4.0)                 # 1 (the bound) in the middle
    for i, m in enumerate(METHODS):
        for j, z in enumerate(zs):
            ax = axes[i, j]
            grid = np.full((ny, nx), np.nan)
            for k in range(len(P)):
                if np.isclose(P[k, 2], z):
                    s = r['by_position'][k][m]
                    ix, iy = np.argmin(np.abs(xs - P[k, 0])), np.argmin(np.abs(ys - P[k, 1]))
                    grid[iy, ix] = s.get('ratio_position', np.nan)
                    ax.text(P[k, 0], P[k, 1], f'{s.get("ratio_position", np.nan):.2f}\n'
                            f'{s.get("ratio_rotation", np.nan):.2f}', ha='center', va='center',
                            fontsize=6)
            im = ax.pcolormesh(xs, ys, grid, shading='nearest', cmap='coolwarm', norm=norm)
            ax.set_aspect('equal')
            ax.set_title(f'{_LABEL[m]}, z = {z:.2f} m', fontsize=8)
            ax.tick_params(labelsize=6)
    fig.colorbar(im, ax=axes, shrink=0.6, label='position RMS / bound')
    fig.suptitle(f'{Path(g.source).stem if g.source else ""}: RMS / bound per position, '
                 'pooled over orientations (text: position over rotation)', fontsize=9)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    _quantise(path)


def _quantise(path):
    try:
        from PIL import Image
        with Image.open(path) as im:
            small = im.convert('RGB').quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        small.save(path, optimize=True)
    except Exception:  # noqa: BLE001 - Pillow missing or old: keep the full-colour PNG
        pass


def figure_minima(results, path):
    """Distant estimates: distance from the truth in bound sigmas vs in their own sigmas."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 4.4), squeeze=False)
    for ax, (p, (g, r)) in zip(axes[0], results.items()):
        for m in METHODS:
            pts = r['minima'][m]['points']
            if len(pts):
                ax.loglog(pts[:, 0], pts[:, 1], _MARKERS[m], color=_COLOURS[m], ms=4, alpha=0.7,
                          label=f'{_LABEL[m]} ({len(pts)} of {r["minima"][m]["rows"]})')
        ax.axvline(DISTANT_SIGMA, color='k', lw=0.8, ls=':')
        ax.axhline(np.sqrt(CHI2_6_95), color='k', lw=0.8, ls='--',
                   label='own 95 % ellipsoid (below: covered)')
        ax.set_xlabel('distance from the truth [sigma of the bound]')
        ax.set_ylabel('distance from the truth [sigma of its own covariance]')
        ax.set_title(_short(p), fontsize=9)
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=7)
    _save(fig, path, 'Estimates more than 5 sigma from the truth (no initial guess)')


def figure_faults(results, path):
    """Outcome of each fault case (stacked) and the stuck joint's detection vs its size."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.8), gridspec_kw={'width_ratios': [1.4, 1]})
    ax = axes[0]
    width = 0.38
    parts = (('excluded_correct', 'excluded: the faulty cable', 'tab:green'),
             ('excluded_wrong', 'excluded: another', 'tab:purple'),
             ('inconsistent', 'inconsistent', 'tab:orange'),
             ('other_status', 'unconverged / unobservable', 'tab:red'),
             ('missed', 'ok (missed)', 'lightgray'))
    cases = []
    for i, (p, (g, r)) in enumerate(results.items()):
        cases = [k for k in r['faults'] if isinstance(r['faults'][k], dict)
                 and 'detected' in r['faults'][k]]
        x = np.arange(len(cases)) + (i - 0.5) * width
        bottom = np.zeros(len(cases))
        for key, label, colour in parts:
            h = np.array([100 * r['faults'][c][key] for c in cases])
            ax.bar(x, h, width, bottom=bottom, color=colour, hatch='//' if i else None,
                   label=label if i == 0 else None, edgecolor='k', lw=0.3)
            bottom += h
        ax.plot(x, [100 * r['faults'][c]['predicted'] for c in cases], 'k_', ms=14, mew=2,
                label='detection predicted by the linear model' if i == 0 else None)
    ax.set_xticks(np.arange(len(cases)))
    ax.set_xticklabels([c.replace('_', ' ') for c in cases], fontsize=8)
    ax.set_ylabel('% of faulty samples')
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7, loc='upper center', bbox_to_anchor=(0.5, -0.1), ncol=3)
    ax.set_title('fusion outcome per fault: left bars frame, hatched bars crane', fontsize=9)
    ax = axes[1]
    labels = []
    for (p, (g, r)), colour in zip(results.items(), ('tab:blue', 'tab:brown')):
        bs = r['faults']['stuck']['by_size']
        labels = list(bs)
        ax.plot(range(len(labels)), [100 * bs[k]['detected'] for k in labels], 'o-',
                color=colour, label=f'{_short(p)}: detected')
        ax.plot(range(len(labels)), [100 * bs[k]['excluded_correct'] for k in labels], 's--',
                color=colour, mfc='none', label=f'{_short(p)}: its gimbal excluded')
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels)
    ax.set_xlabel('error of the stuck joint [sigma]')
    ax.set_ylabel('% of the rows of that size')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title('one stuck gimbal joint', fontsize=9)
    _save(fig, path, 'Spatial robots: faults, detection and exclusion by the fusion')


# ------------------------------------------------------------------ reporting
def _f(v, fmt='{:.3f}'):
    return '—' if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)


def _pct(v, digits=1):
    return '—' if v is None else f'{100 * v:.{digits}f} %'


def accuracy_markdown(results, quantity='accuracy'):
    """Write the accuracy table: one row per robot and method."""
    lines = ['| robot | method | rows | valid | RMS pos / bound [mm] | ratio | ratio w/o '
             'distant | RMS rot / bound [deg] | ratio | ratio w/o distant | NEES (6) | '
             'NEES median (5.35) | 95 % coverage | outside own 99.9 % | > 5 sigma | '
             'status not `ok` |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for p, (g, r) in results.items():
        for m in METHODS:
            a = r[quantity][m]
            lines.append(
                f'| {_short(p)} | {_LABEL[m]} | {a["rows"]} | {_pct(a["valid"], 2)} | '
                f'{a["rms_position_mm"]:.2f} / {a["bound_position_mm"]:.2f} | '
                f'{a["ratio_position"]:.3f} | {_f(a.get("ratio_position_near"))} | '
                f'{a["rms_rotation_deg"]:.3f} / {a["bound_rotation_deg"]:.3f} | '
                f'{a["ratio_rotation"]:.3f} | {_f(a.get("ratio_rotation_near"))} | '
                f'{a["nees"]:.2f} | {a["nees_median"]:.2f} | {_pct(a["coverage95"])} | '
                f'{_pct(a["outside999"], 2)} | {_pct(a["distant"], 2)} | '
                f'{_pct(a["alarm"], 2)} |')
    return '\n'.join(lines)


def headline_markdown(results):
    """Short table for eval_results.md: ratio, NEES, coverage per robot and method."""
    lines = ['| robot | method | RMS / bound, position | RMS / bound, orientation | NEES (6) '
             '| 95 % coverage | > 5 sigma from the truth |', '|---|---|---|---|---|---|---|']
    for p, (g, r) in results.items():
        for m in METHODS:
            a = r['accuracy'][m]
            lines.append(f'| {_short(p)} | {_LABEL[m]} | {a["ratio_position"]:.3f} | '
                         f'{a["ratio_rotation"]:.3f} | {a["nees"]:.2f} | '
                         f'{_pct(a["coverage95"])} | {_pct(a["distant"], 2)} |')
    return '\n'.join(lines)


def tilt_markdown(results):
    """Ratios, NEES and coverage per tilt."""
    lines = ['| robot | method | tilt [deg] | rows | ratio pos | ratio rot | NEES | '
             '95 % coverage | > 5 sigma |', '|---|---|---|---|---|---|---|---|---|']
    for p, (g, r) in results.items():
        for m in METHODS:
            for t, s in r['by_tilt'].items():
                a = s[m]
                lines.append(f'| {_short(p)} | {_LABEL[m]} | {t:g} | {a["rows"]} | '
                             f'{a["ratio_position"]:.3f} | {a["ratio_rotation"]:.3f} | '
                             f'{a["nees"]:.2f} | {_pct(a["coverage95"])} | '
                             f'{_pct(a["distant"], 2)} |')
    return '\n'.join(lines)


def position_range_markdown(results):
    """Range over the grid positions of the per-position ratios."""
    lines = ['| robot | method | ratio pos, min-max over positions | ratio rot, min-max | '
             'worst position [m] |', '|---|---|---|---|---|']
    for p, (g, r) in results.items():
        for m in METHODS:
            rp = np.array([r['by_position'][k][m].get('ratio_position', np.nan)
                           for k in sorted(r['by_position'])])
            rr = np.array([r['by_position'][k][m].get('ratio_rotation', np.nan)
                           for k in sorted(r['by_position'])])
            worst = r['positions'][int(np.nanargmax(np.maximum(rp, rr)))]
            lines.append(f'| {_short(p)} | {_LABEL[m]} | {np.nanmin(rp):.3f}-{np.nanmax(rp):.3f}'
                         f' | {np.nanmin(rr):.3f}-{np.nanmax(rr):.3f} | '
                         f'({worst[0]:.2f}, {worst[1]:.2f}, {worst[2]:.2f}) |')
    return '\n'.join(lines)


def minima_markdown(results):
    """Write the table of the distant estimates."""
    lines = ['| robot | method | rows | > 5 sigma (Gaussian: '
             f'{100 * DISTANT_GAUSSIAN:.3f} %) | distance median / max [sigma] | another '
             "minimum, fits as well or better | the truth's own minimum | search missed a "
             'better one | after an exclusion | status | truth in own 95 % / outside own '
             '99.9 % | own NEES median | with the guess: > 5 sigma | fusion, same samples: '
             '> 5 sigma / truth in its 95 % |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for p, (g, r) in results.items():
        for m in METHODS:
            a = r['minima'][m]
            st = ', '.join(f'{k} {v}' for k, v in sorted(a['status'].items())) or '—'
            track = (f'{a["track_distant"]} ({_pct(a["track_distant_rate"], 2)})'
                     if 'track_distant' in a else '—')
            fus = (f'{a["fusion_distant"]} / {a["fusion_covered95"]}' if 'fusion_distant' in a
                   else '—')
            dist = (f'{a["distance_median"]:.1f} / {a["distance_max"]:.0f}'
                    if a['distant'] else '—')
            lines.append(
                f'| {_short(p)} | {_LABEL[m]} | {a["rows"]} | {a["distant"]} '
                f'({_pct(a["distant_rate"], 2)}) | {dist} | {a["other_better"]} | '
                f'{a["truth_minimum"]} | {a["missed"]} | {a["excluded"]} | {st} | '
                f'{a["covered95"]} / {a["distant"] - a["covered999"]} | '
                f'{_f(a["nees_median"], "{:.1f}")} | {track} | {fus} |')
    return '\n'.join(lines)


_CASE = {'stuck': 'one gimbal joint stuck', 'slack': 'slack cable: length {s} cm long',
         'slack_sag': 'slack cable {s} cm, gimbal sees the sag'}


def _case_label(name, r):
    if name.startswith('bias_'):
        return f'one length biased {name[5:]} sigma'
    s = f'{100 * r["slack_m"]:g}'
    return _CASE[name].format(s=s)


def fault_markdown(results):
    """Write the fault table."""
    lines = ['| robot | fault | rows | detected | predicted (linear model) | excluded: the '
             'faulty cable | excluded: another | inconsistent | ok (missed) | accepted: RMS '
             '/ bound pos, rot | accepted: NEES, 95 % cov. | all rows: 95 % cov. | RMS pos '
             '[mm]: with / without exclusion |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for p, (g, r) in results.items():
        F = r['faults']
        fa = r['false_alarm']
        lines.append(f'| {_short(p)} | none (accuracy grid) | {fa["rows"]} | '
                     f'{_pct(fa["rate"], 2)} | {_pct(fa["design"], 2)} (design) | — | — | — '
                     f'| — | — | — | — | — |')
        lines.append(f'| {_short(p)} | none (trajectory) | {F["clean"]["rows"]} | '
                     f'{_pct(F["clean"]["alarm"], 2)} | {_pct(FALSE_ALARM_RATE, 2)} | — | — '
                     f'| — | — | — | — | — | {F["clean"]["rms_position_mm"]:.2f} |')
        for name, c in F.items():
            if not (isinstance(c, dict) and 'detected' in c):
                continue
            lines.append(
                f'| {_short(p)} | {_case_label(name, F)} | {c["rows"]} | '
                f'{_pct(c["detected"])} | {_pct(c["predicted"])} | '
                f'{_pct(c["excluded_correct"])} | {_pct(c["excluded_wrong"])} | '
                f'{_pct(c["inconsistent"])} | {_pct(c["missed"])} | '
                f'{_f(c.get("accepted_ratio_position"), "{:.2f}")}, '
                f'{_f(c.get("accepted_ratio_rotation"), "{:.2f}")} | '
                f'{_f(c.get("accepted_nees"), "{:.1f}")}, '
                f'{_pct(c.get("accepted_coverage95"))} | {_pct(c["coverage95_all"])} | '
                f'{c["rms_position_mm"]:.2f} / {c["noexcl_rms_position_mm"]:.2f} |')
    return '\n'.join(lines)


def stuck_markdown(results):
    """Write the stuck joint's detection by the size of its error."""
    labels = list(next(iter(results.values()))[1]['faults']['stuck']['by_size'])
    lines = ['| robot | ' + ' | '.join(f'{k} sigma' for k in labels) + ' |',
             '|---|' + '---|' * len(labels)]
    for p, (g, r) in results.items():
        bs = r['faults']['stuck']['by_size']
        lines.append(f'| {_short(p)} | ' + ' | '.join(
            f'{_pct(bs[k]["detected"], 0)} / {_pct(bs[k]["excluded_correct"], 0)} '
            f'({bs[k]["rows"]})' if k in bs else '—' for k in labels) + ' |')
    return '\n'.join(lines)


def report(results, cfg, cmd, elapsed, quick):
    """Write eval_spatial.md's markdown (text around the tables, findings from the data)."""
    q, _, _ = orientation_grid(cfg['tilts'], cfg['axes'], cfg['yaws'])
    M = int(np.prod(cfg['grid']))
    first = next(iter(results.values()))[1]
    fd = cfg['fault_duration_s']
    lines = [
        '# Evaluation: spatial (6-DOF) robots', '',
        f'Command: `{cmd}` ({"quick" if quick else "full"} study, {elapsed:.0f} s; the '
        'planar study is [eval_results.md](eval_results.md)). Robots: '
        '`config/spatial_frame_8.yaml` (8 cables from the corners of a box, fully '
        'constrained) and `config/spatial_crane_8.yaml` (8 cables from above, suspended); '
        'noise of the robot files, 5 mm on every length and 1 deg on every gimbal angle, '
        'known to the estimators. Code: `cdpm_fk/tools/spatial_study.py`.', '',
        'Poses: a grid of '
        f'{cfg["grid"][0]} x {cfg["grid"][1]} x {cfg["grid"][2]} = {M} positions over each '
        f'workspace (edges included) times {len(q)} orientations: tilts '
        f'{", ".join(f"{t:g}" for t in cfg["tilts"])} deg about the horizontal axes at '
        f'{", ".join(f"{a:g}" for a in cfg["axes"])} deg from X, each at the yaws '
        f'{", ".join(f"{y:g}" for y in cfg["yaws"])} deg (none a multiple of 45 deg, the '
        f'yaws of the multi-start\'s fixed starts): {M * len(q)} poses. '
        f'`fusion`: {cfg["samples"]} noisy measurement sets per pose; `lengths` (lengths '
        f'only, multi-start) and `angles` (angles only): the first {cfg["single_samples"]} of '
        'them. `estimate()` as a user calls it: no `initial_guess`, fault exclusion on '
        '(false-alarm rate 1e-3). The bound is the Cramér-Rao bound of the measurements '
        'the method uses, at the true pose; *ratio* = RMS error / RMS bound, pooled '
        '(position: Euclidean; orientation: the fixed-axis rotation vector, '
        '[spatial.md](spatial.md#1-pose-and-perturbation-convention)); NEES uses the '
        "estimate's own covariance (6 dof: mean 6, median 5.35, 95 % within the "
        f'ellipsoid). *> 5 sigma*: `e^T B^-1 e > 25` with `B` the bound, '
        f'{100 * DISTANT_GAUSSIAN:.3f} % of a Gaussian estimate on the bound.', '',
        '## 1. Accuracy against the bound', '', accuracy_markdown(results), '',
        '*ratio w/o distant*: the same without the rows > 5 sigma (the efficiency where '
        'the estimate is in the truth\'s basin).', '',
        '### By tilt', '', tilt_markdown(results), '',
        '### Over the positions', '',
        'Per grid position, pooled over its orientations and samples '
        '(maps: [frame](figures/spatial_positions_frame_8.png), '
        '[crane](figures/spatial_positions_crane_8.png)):', '',
        position_range_markdown(results), '',
        '## 2. Other minima: assembly modes and mirror poses', '',
        'Rows more than 5 sigma (of the bound) from the truth, without an initial guess. '
        "Each is compared with the minimum reached from the truth on the same "
        'measurements (`initial_guess` = truth, an unbeatable `guess_margin`, no '
        'exclusion): *another minimum, fits as well or better* (the data cannot prefer '
        "the truth's: a twin), *the truth's own minimum* (the estimator is right, the "
        'bound is not reached locally: the likelihood is far from Gaussian there), '
        '*search missed a better one* (a different minimum with a higher chi-square). '
        "*covered*: the truth inside the estimate's own 95 % ellipsoid. *with the guess*: "
        f'the same rows solved with the true pose as `initial_guess` and `guess_margin='
        f'{GUESS_MARGIN:g}` (tracking, as the nodes do; the truth is an optimistic '
        'previous pose). *fusion, same samples*: the fusion of the same noisy sets '
        '(lengths and angles) on those rows.', '', minima_markdown(results), '',
        '![minima](figures/spatial_minima.png)', '',
        '## 3. Faults', '',
        f'Simulated by `cdpm_fk.sim.simulation.SensorSimulator` over {fd:g} s at 10 Hz '
        'along a Lissajous trajectory over 80 % of the workspace (roll and pitch to 0.55 '
        f'rad, up to {first["faults"]["tilt_max_deg"]:.0f} deg of tilt; yaw over +-180 '
        'deg), one fault per 4 s window cycling over the cables, every case on the noise '
        'of the fault-free run (the same seed). *one gimbal joint stuck*: the joint holds '
        'its reading from the start of the window while the platform moves (azimuth in '
        'the first pass over the cables, elevation in the second); *biased*: +-k sigma '
        '(5 mm) on one length, the sign alternating per pass; *slack*: the simulator\'s '
        'slack fault (the length reads long, the gimbal still sees the straight cable); '
        '*gimbal sees the sag*: the same length and the sagging cable\'s direction at the '
        'anchor (a catenary of that length, `spatial_study.slack_sag_angles`; median sag angle '
        f'{first["faults"]["slack_sag"].get("sag_deg_median", float("nan")):.1f} deg on the '
        'frame). *detected*: status not `ok`; *predicted*: the detection rate of the '
        'chi-square test under the linearised model, `P(chi2(18, lambda) > chi2_18(0.999))` '
        'with `lambda = |(I - H) w|^2`, `w` the whitened fault and `H` the hat matrix at '
        'the true pose. *accepted*: `ok` or `excluded` rows, against the bound of the '
        'measurements they used. *all rows: 95 % cov.*: every row, `inconsistent` ones with '
        'their inflated covariance. The fault-free alarm rate is counted on the fusion '
        'rows of the accuracy grid (design: the false-alarm rate 1e-3).', '',
        fault_markdown(results), '',
        '*one gimbal joint stuck*, by the size of the stuck joint\'s error (detected / '
        'its gimbal excluded, and rows):', '', stuck_markdown(results), '',
        '![faults](figures/spatial_faults.png)', '',
        '## Findings', '']
    lines += findings(results)
    lines += [
        '', '## Figures', '',
        '- RMS / bound and NEES versus tilt: ![tilt](figures/spatial_tilt.png)',
        '- Per-position maps (position RMS / bound in colour, position over rotation ratio '
        'in text): ![frame](figures/spatial_positions_frame_8.png) '
        '![crane](figures/spatial_positions_crane_8.png)',
        '- Distant estimates: ![minima](figures/spatial_minima.png)',
        '- Faults: ![faults](figures/spatial_faults.png)', '',
        '## Independent checks', '',
        '`test/test_evaluate.py` checks these numbers against what the study did not '
        'compute: the bound against the inverse of a Fisher information from central '
        'finite differences of the inverse kinematics; the fusion and the distant '
        'lengths-only estimates against `scipy.optimize.least_squares` multi-started '
        '(same chi-square, same pose, the same RMS ratio on those samples; no scipy '
        'minimum better than a row classified *another minimum*); the sagging cable\'s '
        'angle against an exact catenary; the detection rates of the biased lengths '
        'against the noncentral chi-square prediction.']
    return '\n'.join(lines)


def _worst_tilt(by_tilt):
    """(tilt, rate) of the tilt with the highest distant rate."""
    t = max(by_tilt, key=lambda k: by_tilt[k])
    return t, by_tilt[t]


def _poisson_sf(k, lam):
    """Return P(X >= k) for X Poisson with mean ``lam``."""
    term, below = math.exp(-lam), 0.0
    for j in range(int(k)):
        below += term
        term *= lam / (j + 1)
    return max(1.0 - below, 0.0)


def _fusion_tail(r):
    """Describe the fusion's rows beyond 5 sigma: the Gaussian tail, the single sensors'."""
    fm = r['minima']['fusion']
    expected = DISTANT_GAUSSIAN * fm['rows']
    txt = (f'{fm["distant"]} of {fm["rows"]} rows beyond 5 sigma (a Gaussian on the bound: '
           f'{expected:.1f})')
    if fm['distant']:
        txt += (f', at {fm["distance_median"]:.1f} sigma (median; max '
                f'{fm["distance_max"]:.1f}): {fm["truth_minimum"]} at the truth\'s own '
                f'minimum, {fm["other_better"]} in another minimum, {fm["missed"]} search '
                f'failures, {fm["excluded"]} after an exclusion')
    txt += ('. On the samples where a single sensor type lands beyond 5 sigma the fusion is '
            'beyond 5 sigma on '
            + ', '.join(f'{r["minima"][m].get("fusion_distant", 0)} of '
                        f'{r["minima"][m]["distant"]} ({_LABEL[m]})'
                        for m in ('lengths', 'angles')) + '.')
    if _poisson_sf(fm['distant'], expected) < 1e-3:
        txt += (' More than a Gaussian tail (as many or more by chance: P = '
                f'{_poisson_sf(fm["distant"], expected):.0e}), none of it another minimum')
        lo = r['minima']['lengths']
        overall = fm['distant'] / fm['rows']
        if lo['distant'] and lo.get('fusion_distant', 0) / lo['distant'] > 5 * overall:
            txt += (f', and concentrated where the lengths alone have another minimum '
                    f'({_pct(lo["fusion_distant"] / lo["distant"], 1)} of those samples, '
                    f'{_pct(overall, 2)} of all): there the fused likelihood is skewed')
        txt += ' (NEES and coverage hold).'
    return txt


def findings(results):
    """Bulleted findings, every number taken from the results (none written by hand)."""
    R = {_short(p).split('_')[0]: r for p, (g, r) in results.items()}
    out = ['What the estimators get wrong, first:', '']
    fr = R['frame']['minima']['lengths']
    t, rate = _worst_tilt(fr['by_tilt'])
    out.append(
        f'- **Lengths only on the frame lands in a twin**: {_pct(fr["distant_rate"], 1)} of the '
        f'rows without a guess are beyond 5 sigma (up to {_pct(rate, 0)} at {t:g} deg of '
        f'tilt), {fr["other_better"]} of {fr["distant"]} of them another minimum that fits '
        "the lengths as well as the truth's or better: eight lengths of this symmetric "
        'frame do not tell the assembly modes apart, and no estimator can. The covering of '
        'the other minima ([spatial.md, sect. 5](spatial.md#5-newton-on-so3)) brings the truth '
        f'to 3-4 sigma of most of them (own NEES median {fr["nees_median"]:.1f}): inside the '
        f'95 % ellipsoid for {fr["covered95"]} of {fr["distant"]}, but outside the 99.9 % one '
        f'for {fr["distant"] - fr["covered999"]} (confidently wrong). Tracking (the true '
        'pose as the guess, margin 9) '
        f'leaves {fr["track_distant"]} ({_pct(fr["track_distant_rate"], 2)}).')
    cr = R['crane']['minima']['lengths']
    out.append(
        f'- **Lengths only on the crane is far from Gaussian**: {_pct(cr["distant_rate"], 1)} '
        f"beyond 5 sigma, {cr['truth_minimum']} of {cr['distant']} of them at the truth's own "
        f'minimum, where tracking cannot help ({cr["track_distant"]} rows beyond 5 sigma with '
        'the guess): the likelihood is curved far beyond its quadratic approximation there, '
        'and the covariance (the inverse information at the estimate) misses the truth: '
        f'{cr["distant"] - cr["covered999"]} of the distant rows '
        f'are outside their own 99.9 % ellipsoid '
        f'({_pct(R["crane"]["accuracy"]["lengths"]["outside999"], 2)} of all rows, '
        'design 0.1 %).')
    ca = R['crane']['minima']['angles']
    t, rate = _worst_tilt(ca['by_tilt'])
    out.append(
        f'- **Angles only on the crane has distant minima**: {_pct(ca["distant_rate"], 1)} of '
        f'the rows (up to {_pct(rate, 1)} at {t:g} deg of tilt), {ca["other_better"]} of '
        f'{ca["distant"]} a better-fitting pose elsewhere (eight anchors in one plane above '
        'the platform see some poses alike); the truth is in the own 95 % ellipsoid of '
        f'{ca["covered95"]}; with the guess {ca["track_distant"]} rows remain.')
    for name in ('frame', 'crane'):
        b10, b20 = R[name]['faults']['bias_10'], R[name]['faults']['bias_20']
        out.append(
            f'- **A length bias on the {name}**: 10 sigma (5 cm) is missed in '
            f'{_pct(b10["missed"], 0)} of the rows (predicted detection '
            f'{_pct(b10["predicted"], 0)}, observed {_pct(b10["detected"], 0)}) and those '
            f'poses are biased beyond their covariance (accepted rows: NEES '
            f'{b10.get("accepted_nees", float("nan")):.0f}, '
            f'{_pct(b10.get("accepted_coverage95"), 0)} in the 95 % ellipsoid); 20 sigma is '
            f'detected ({_pct(b20["detected"], 1)}) but {_pct(b20["inconsistent"], 1)} of the '
            'rows come back `inconsistent` (a rival exclusion explains the data too), not '
            f'excluded: the fit of all the measurements with its covariance scaled, '
            f'{_pct(b20["coverage95_all"], 0)} of all rows covered.')
    sl, ss_ = R['frame']['faults']['slack_sag'], R['crane']['faults']['slack_sag']
    out.append(
        '- **A slack cable that sags corrupts two groups** (its length and its gimbal); '
        'the single-fault exclusion removes one and keeps the other: detected in '
        f'{_pct(sl["detected"], 0)} / {_pct(ss_["detected"], 0)} of the rows (frame / crane), '
        f'its gimbal excluded in {_pct(sl["excluded_gimbal"], 0)} / '
        f'{_pct(ss_["excluded_gimbal"], 0)}, its length in {_pct(sl["excluded_length"], 0)} / '
        f'{_pct(ss_["excluded_length"], 0)}, the rest `inconsistent`; after the gimbal\'s '
        f'exclusion the length is still {100 * R["frame"]["faults"]["slack_m"]:g} cm long: '
        'accepted NEES '
        f'{sl.get("accepted_nees", float("nan")):.0f} / '
        f'{ss_.get("accepted_nees", float("nan")):.0f} (frame / crane), '
        f'{_pct(sl["coverage95_all"], 0)} / {_pct(ss_["coverage95_all"], 0)} of the rows '
        'covered. Excluding a whole cable (length and gimbal) as one group would be the '
        'fix (not in the estimator).')
    out += ['', 'And what holds:', '']
    for name in ('frame', 'crane'):
        r = R[name]
        f = r['accuracy']['fusion']
        rp = [r['by_position'][k]['fusion']['ratio_position'] for k in r['by_position']]
        rr = [r['by_position'][k]['fusion']['ratio_rotation'] for k in r['by_position']]
        out.append(
            f'- **Fusion, {name}**: RMS / bound {f["ratio_position"]:.3f} (position), '
            f'{f["ratio_rotation"]:.3f} (orientation), NEES {f["nees"]:.2f}, '
            f'{_pct(f["coverage95"])} in the 95 % ellipsoid; per tilt '
            + _span([r['by_tilt'][t]['fusion'][k] for t in r['by_tilt']
                     for k in ('ratio_position', 'ratio_rotation')])
            + f', per position {_span(rp + rr)}. '
            + _fusion_tail(r))
    out.append('- **Single sensors where they are in the truth\'s basin**: '
               + '; '.join(f'{_LABEL[m_]} {n}: '
                           f'{_f(R[n]["accuracy"][m_].get("ratio_position_near"), "{:.2f}")} / '
                           f'{_f(R[n]["accuracy"][m_].get("ratio_rotation_near"), "{:.2f}")}'
                           for n in ('frame', 'crane') for m_ in ('lengths', 'angles'))
               + ' (RMS / bound, position / orientation, without the rows beyond 5 sigma; '
               'below 1 where the cut removes the tail of a non-Gaussian estimate). Angles '
               'only on the frame is on the bound '
               f'({R["frame"]["accuracy"]["angles"]["ratio_position"]:.3f} / '
               f'{R["frame"]["accuracy"]["angles"]["ratio_rotation"]:.3f}, NEES '
               f'{R["frame"]["accuracy"]["angles"]["nees"]:.2f}).')
    for name in ('frame', 'crane'):
        F = R[name]['faults']
        b = {k: F[k] for k in F if k.startswith('bias_')}
        s_ = F['stuck']
        bs = s_['by_size']
        out.append(
            f'- **Fault detection follows the theory, {name}**: detected / predicted by the '
            'linearised noncentral chi-square: '
            + ', '.join(f'{k[5:]} sigma {_pct(c["detected"], 0)} / {_pct(c["predicted"], 0)}'
                        for k, c in b.items())
            + f', stuck joint {_pct(s_["detected"], 0)} / {_pct(s_["predicted"], 0)}, slack '
            f'{_pct(F["slack"]["detected"], 0)} / {_pct(F["slack"]["predicted"], 0)}. The '
            'lengths carry most of the position information (5 mm against about 5 cm across '
            'a 3 m cable from 1 deg of angle), so the pose absorbs most of a length fault '
            'and the test sees only what the angles contradict: low power below 10 sigma is '
            'physics, not the test. A stuck joint is found once its error exceeds 6 sigma '
            '(' + ', '.join(f'{k} sigma: {_pct(v["detected"], 0)}' for k, v in bs.items())
            + f'), and then its gimbal is the one excluded ({_pct(s_["excluded_correct"], 0)} '
            f'of all rows, accepted RMS / bound '
            f'{_f(s_.get("accepted_ratio_position"), "{:.2f}")} / '
            f'{_f(s_.get("accepted_ratio_rotation"), "{:.2f}")}, NEES '
            f'{_f(s_.get("accepted_nees"), "{:.1f}")}).')
    fa = [(n, R[n]['false_alarm']) for n in ('frame', 'crane')]
    out.append('- **False alarms** on fault-free data: '
               + '; '.join(f'{n} {a["alarms"]} of {a["rows"]} ({_pct(a["rate"], 3)}, 95 % '
                           f'interval {_pct(a["interval95"][0], 3)}-'
                           f'{_pct(a["interval95"][1], 3)})' for n, a in fa)
               + f', the design rate {_pct(FALSE_ALARM_RATE, 1)}.')
    return out


def _span(values):
    v = np.array([x for x in values if x is not None and np.isfinite(x)])
    return f'{v.min():.3f}-{v.max():.3f}' if v.size else '—'
