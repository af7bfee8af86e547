"""
Reproduce the paper's simulation study (Garant et al. 2017, Sect. 6) and extend it.

Run ``python -m cdpm_fk.tools.evaluate [--quick] [--out DIR]``.  It writes
``<out>/eval_results.md``, ``<out>/eval_results.json`` and PNG figures under
``<out>/figures/``, and prints the tables; then the spatial (6-DOF) study of
:mod:`cdpm_fk.tools.spatial_study`: ``<out>/eval_spatial.md``,
``<out>/eval_spatial.json``, ``<out>/figures/spatial_*.png``, with a summary
section in ``eval_results.md``.  ``<out>`` is ``build/eval`` (ignored by git)
unless given: a quick or trial run never overwrites the committed results;
``make eval`` runs the full study with ``--out docs``.

Protocol (Sect. 6, Fig. 4-5, Tables 1-2)
----------------------------------------
- Robot: the default 3-cable robot (``config/default_robot.yaml``), a grid of
  true positions over its ``workspace``, true orientation 0 as in the paper,
  then other orientations.
- Noise: independent Gaussian, standard deviation 1.5 cm on every cable length
  and 1.15 deg on every cable angle (the paper writes "+-1.5 cm, +-1.15 deg";
  we read these as standard deviations), 150 samples per position.
- Methods: ``lengths`` (Sect. 3), ``angles`` (Sect. 4), ``paper`` (Sect. 5.2,
  propagation-of-variance weights), ``fusion`` (the project's ML estimator) and
  ``crlb``, the Cramer-Rao bound: the RMS error an efficient unbiased
  estimator would have, ``sqrt(trace)`` of the position block.
- ``initial_guess``: the true pose is passed to every method.  It only picks
  between exact solutions of equal cost (the 3-RPR assembly modes of
  ``lengths``, the two solutions of three angles); a running robot passes its
  previous estimate, which is within a few cm of the truth.
- Statistics as in the paper: the RMS error is computed per position, then
  averaged over the positions; "max" is the largest error of any sample.
  Samples a method cannot solve (``valid = False``) are left out of its RMS and
  counted in the ``valid`` column.  Near a singular configuration of a single
  sensor type (three cable lines nearly concurrent) the lengths-only or
  angles-only problem may have no real solution; this is physics, not a bug,
  and the ``median`` column and the per-position CRLB of that method show it.

No rclpy here (core layer).

"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..core.bounds import cramer_rao_bound
from ..core.estimators import estimate, METHODS as CORE_METHODS
from ..core.integrity import chi2_ppf
from ..core.geometry import default_geometry_file, Geometry, wrap_angle
from . import spatial_study

__all__ = ['PAPER_TABLE1', 'PAPER_TABLE2', 'grid_positions', 'simulate', 'run_study',
           'summarise', 'orientation_sweep', 'fault_study', 'main']

#: Table 1 of the paper: position error [cm], (average RMS, max).
PAPER_TABLE1 = {'lengths': (2.73, 11.58), 'angles': (2.75, 13.86), 'paper': (1.05, 3.67)}
#: Table 2 of the paper: orientation error [deg], (average RMS, max).
PAPER_TABLE2 = {'lengths': (5.30, 19.43), 'angles': (4.89, 29.88), 'paper': (2.09, 7.82)}
#: The methods of the study: the core's, less Sect. 5.1 (the paper's Sect. 6 leaves it out).
METHODS = tuple(m for m in CORE_METHODS if m != 'three_components')
LENGTH_STDDEV_M = 0.015
ANGLE_STDDEV_RAD = np.deg2rad(1.15)
CHI2_3_95 = chi2_ppf(0.95, 3)            # 95 % quantile of chi-square with 3 dof


# --------------------------------------------------------------------- the study
def grid_positions(geometry, *, nx, ny, margin=0.0):
    """
    Grid of true positions over the geometry's workspace.

    Parameters
    ----------
    geometry : Geometry
        Must have a ``workspace`` ((xmin, xmax), (ymin, ymax)) [m].
    nx, ny : int
        Grid points along x and y.
    margin : float
        Fraction of the workspace size left out on every side.

    Returns
    -------
    ndarray, shape (nx * ny, 2) [m], base frame

    """
    (x0, x1), (y0, y1) = geometry.workspace
    mx, my = margin * (x1 - x0), margin * (y1 - y0)
    gx, gy = np.meshgrid(np.linspace(x0 + mx, x1 - mx, nx), np.linspace(y0 + my, y1 - my, ny))
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def simulate(geometry, poses, *, samples, length_stddev, angle_stddev, rng):
    """
    Noisy measurements of every true pose.

    Parameters
    ----------
    geometry : Geometry
        The robot.
    poses : ndarray, shape (P, 3) [m, m, rad]
        True poses, base frame.
    samples : int
        Noisy samples per pose, S.
    length_stddev : float [m]
        Standard deviation of the cable-length noise.
    angle_stddev : float [rad]
        Standard deviation of the cable-angle noise.
    rng : numpy.random.Generator
        Source of the noise.

    Returns
    -------
    lengths, angles : ndarray, shape (P, S, n) [m], [rad]

    """
    rho, theta = geometry.inverse_kinematics(poses)                 # (P, n)
    shape = (poses.shape[0], samples, geometry.n)
    lengths = rho[:, None, :] + length_stddev * rng.standard_normal(shape)
    angles = wrap_angle(theta[:, None, :] + angle_stddev * rng.standard_normal(shape))
    return lengths, angles


def _errors(est_pose, true_pose):
    """Position error norm [m] and wrapped orientation error [rad], shape (P, S)."""
    d = est_pose[..., :2] - true_pose[:, None, :2]
    return np.hypot(d[..., 0], d[..., 1]), wrap_angle(est_pose[..., 2] - true_pose[:, None, 2])


def _nees(est, true_pose):
    """Normalised estimation error squared ``e^T C^-1 e`` per sample, NaN where invalid."""
    e = est.pose - true_pose
    e[..., 2] = wrap_angle(e[..., 2])
    out = np.full(e.shape[:-1], np.nan)
    ok = est.valid & np.all(np.isfinite(est.covariance), axis=(-2, -1))
    if np.any(ok):
        ew = np.linalg.solve(est.covariance[ok], e[ok][..., None])[..., 0]   # C^-1 e
        out[ok] = np.einsum('ki,ki->k', e[ok], ew)
    return out


def run_study(geometry, *, positions, orientations_deg=(0.0,), samples=150,
              length_stddev=LENGTH_STDDEV_M, angle_stddev=ANGLE_STDDEV_RAD,
              methods=METHODS, seed=0, angle_faults=None):
    """
    Monte-Carlo study of the estimators over positions and orientations.

    Parameters
    ----------
    geometry : Geometry
        The robot.
    positions : array_like, shape (P0, 2) [m]
        True positions, base frame.
    orientations_deg : sequence of float [deg]
        True orientations; every position is run at every orientation
        (P = P0 * len(orientations_deg) true poses).
    samples : int
        Noisy samples per pose.
    length_stddev, angle_stddev : float [m], [rad]
        Simulated noise, also given to the estimators.
    methods : sequence of str
        Methods of :func:`cdpm_fk.estimate`; ``'fusion_noexcl'`` is ``'fusion'``
        with ``fault_exclusion=False``.
    seed : int
        Seed of ``numpy.random.default_rng``.
    angle_faults : ndarray, shape (P, S, n) [rad], optional
        Added to the simulated angles (fault study).

    Returns
    -------
    dict
        ``poses`` (P, 3), ``orientation_deg`` (P,), ``crlb`` (P, 3, 3) of the
        fused measurements, ``crlb_lengths`` / ``crlb_angles`` (P, 3, 3) of one
        sensor type (NaN where singular), and per method a dict with
        ``pos_err`` [m] and ``phi_err`` [rad] (P, S), ``valid`` (P, S),
        ``nees`` (P, S), ``pose`` (P, S, 3) and ``status`` (P, S).

    """
    rng = np.random.default_rng(seed)
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    phis = np.deg2rad(np.asarray(orientations_deg, dtype=float))
    poses = np.concatenate([np.column_stack([positions, np.full(len(positions), p)])
                            for p in phis])
    L, T = simulate(geometry, poses, samples=samples, length_stddev=length_stddev,
                    angle_stddev=angle_stddev, rng=rng)
    if angle_faults is not None:
        T = wrap_angle(T + angle_faults)
    P, S, n = L.shape
    guess = np.repeat(poses, S, axis=0)                    # (P*S, 3): the true pose
    out = {'poses': poses, 'orientation_deg': np.rad2deg(poses[:, 2]), 'samples': S,
           'length_stddev': length_stddev, 'angle_stddev': angle_stddev,
           'crlb': cramer_rao_bound(geometry, poses, length_stddev=length_stddev,
                                    angle_stddev=angle_stddev),
           'crlb_lengths': cramer_rao_bound(geometry, poses, length_stddev=length_stddev,
                                            angle_stddev=np.inf),
           'crlb_angles': cramer_rao_bound(geometry, poses, length_stddev=np.inf,
                                           angle_stddev=angle_stddev),
           'methods': {}}
    for m in methods:
        kw = dict(method='fusion', fault_exclusion=False) if m == 'fusion_noexcl' else \
            dict(method=m)
        with np.errstate(all='ignore'):
            t0 = time.perf_counter()
            est = estimate(geometry, lengths=L.reshape(P * S, n), angles=T.reshape(P * S, n),
                           length_stddev=length_stddev, angle_stddev=angle_stddev,
                           initial_guess=guess, **kw)
            dt = time.perf_counter() - t0
        pose = est.pose.reshape(P, S, 3)
        pos_err, phi_err = _errors(pose, poses)
        out['methods'][m] = {
            'pose': pose, 'pos_err': pos_err, 'phi_err': phi_err,
            'valid': est.valid.reshape(P, S), 'status': est.status.reshape(P, S),
            'nees': _nees(est, guess).reshape(P, S), 'time_s': dt,
            'excluded_angles': est.excluded_angles.reshape(P, S, n),
            'excluded_lengths': est.excluded_lengths.reshape(P, S, n)}
    return out


def _rms(err, valid):
    """RMS over the valid samples of each pose, shape (P,)."""
    with np.errstate(all='ignore'):
        return np.sqrt(np.nanmean(np.where(valid, err ** 2, np.nan), axis=-1))


def summarise(study, rows=None):
    """
    Table 1 / Table 2 numbers, efficiency and consistency of a study.

    Parameters
    ----------
    study : dict
        From :func:`run_study`.
    rows : ndarray of bool, shape (P,), optional
        Poses to include (default all).

    Returns
    -------
    dict
        Per method: ``pos_rms_cm`` (average over poses of the per-pose RMS),
        ``pos_median_cm`` (median over poses of the per-pose RMS), ``pos_max_cm``,
        ``phi_rms_deg``, ``phi_median_deg``, ``phi_max_deg``, ``valid`` (fraction),
        ``pos_eff`` / ``phi_eff`` (average over poses of RMS / CRLB std),
        ``nees_mean``, ``nees_median``, ``coverage95``; and ``crlb`` with the bound's
        ``pos_rms_cm`` (average of ``sqrt(trace)``) and ``phi_rms_deg``.

    """
    P = study['poses'].shape[0]
    rows = np.ones(P, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
    C = study['crlb'][rows]
    crlb_pos = np.sqrt(C[:, 0, 0] + C[:, 1, 1])
    crlb_phi = np.sqrt(C[:, 2, 2])
    res = {'crlb': {'pos_rms_cm': 100 * float(np.mean(crlb_pos)),
                    'pos_median_cm': 100 * float(np.median(crlb_pos)),
                    'pos_max_cm': None,
                    'phi_rms_deg': float(np.rad2deg(np.mean(crlb_phi))),
                    'phi_median_deg': float(np.rad2deg(np.median(crlb_phi))),
                    'phi_max_deg': None, 'valid': 1.0, 'pos_eff': 1.0, 'phi_eff': 1.0,
                    'nees_mean': None, 'nees_median': None, 'coverage95': None}}
    for m, d in study['methods'].items():
        v = d['valid'][rows]
        pe, fe = d['pos_err'][rows], np.abs(d['phi_err'][rows])
        prms, frms = _rms(pe, v), _rms(fe, v)
        nees = d['nees'][rows][v & np.isfinite(d['nees'][rows])]
        with np.errstate(all='ignore'):
            res[m] = {
                'pos_rms_cm': 100 * float(np.nanmean(prms)),
                'pos_median_cm': 100 * float(np.nanmedian(prms)),
                'pos_max_cm': 100 * float(np.max(pe[v])) if np.any(v) else None,
                'phi_rms_deg': float(np.rad2deg(np.nanmean(frms))),
                'phi_median_deg': float(np.rad2deg(np.nanmedian(frms))),
                'phi_max_deg': float(np.rad2deg(np.max(fe[v]))) if np.any(v) else None,
                'valid': float(np.mean(v)),
                'pos_eff': float(np.nanmean(prms / crlb_pos)),
                'phi_eff': float(np.nanmean(frms / crlb_phi)),
                'nees_mean': float(np.mean(nees)) if nees.size else None,
                'nees_median': float(np.median(nees)) if nees.size else None,
                'coverage95': float(np.mean(nees <= CHI2_3_95)) if nees.size else None}
    return res


def reductions(summary, fused='fusion'):
    """
    Error reductions ``1 - fused / single`` [%], beside the paper's.

    Returns
    -------
    dict
        ``{quantity: {'vs_lengths': ours, 'vs_angles': ours, 'paper_vs_lengths': ...,
        'paper_vs_angles': ...}}`` for the four table entries.

    """
    out = {}
    paper = {'pos_rms_cm': PAPER_TABLE1, 'pos_max_cm': PAPER_TABLE1,
             'phi_rms_deg': PAPER_TABLE2, 'phi_max_deg': PAPER_TABLE2}
    for q, tab in paper.items():
        k = 0 if 'rms' in q else 1
        f = summary[fused][q]
        out[q] = {f'vs_{s}': (100.0 * (1.0 - f / summary[s][q])
                              if f is not None and summary[s][q] else None)
                  for s in ('lengths', 'angles')}
        for s in ('lengths', 'angles'):
            out[q][f'paper_vs_{s}'] = 100.0 * (1.0 - tab['paper'][k] / tab[s][k])
    return out


def orientation_sweep(geometry, *, positions, orientations_deg, samples=100,
                      length_stddev=LENGTH_STDDEV_M, angle_stddev=ANGLE_STDDEV_RAD,
                      methods=('paper', 'fusion'), seed=1):
    """
    Bias and RMS of the orientation versus the true orientation.

    Returns
    -------
    dict
        ``orientation_deg`` (K,), ``crlb_phi_deg`` (K,) (average over positions) and
        per method ``bias_deg`` (K,) (signed mean wrapped error over all samples),
        ``rms_deg`` (K,), ``pos_rms_cm`` (K,), ``valid`` (K,), ``gross`` (K,)
        (fraction of samples off by more than 10 CRLB standard deviations or
        not valid).

    """
    study = run_study(geometry, positions=positions, orientations_deg=orientations_deg,
                      samples=samples, length_stddev=length_stddev,
                      angle_stddev=angle_stddev, methods=methods, seed=seed)
    K, P0 = len(orientations_deg), len(positions)
    crlb_phi = np.sqrt(study['crlb'][:, 2, 2]).reshape(K, P0)
    out = {'orientation_deg': np.asarray(orientations_deg, dtype=float),
           'crlb_phi_deg': np.rad2deg(crlb_phi.mean(axis=1)),
           'crlb_pos_cm': 100 * np.sqrt(study['crlb'][:, 0, 0]
                                        + study['crlb'][:, 1, 1]).reshape(K, P0).mean(axis=1)}
    for m in methods:
        d = study['methods'][m]
        v = d['valid'].reshape(K, -1)
        fe = d['phi_err'].reshape(K, -1)
        pe = d['pos_err'].reshape(K, -1)
        sigma = np.sqrt(study['crlb'][:, 2, 2])[:, None]
        gross = ~d['valid'] | (np.abs(d['phi_err']) > 10 * sigma)
        with np.errstate(all='ignore'):
            out[m] = {'bias_deg': np.rad2deg(np.nanmean(np.where(v, fe, np.nan), axis=1)),
                      'rms_deg': np.rad2deg(np.sqrt(np.nanmean(np.where(v, fe ** 2, np.nan),
                                                               axis=1))),
                      'pos_rms_cm': 100 * np.sqrt(np.nanmean(np.where(v, pe ** 2, np.nan),
                                                             axis=1)),
                      'valid': v.mean(axis=1),
                      'gross': gross.reshape(K, -1).mean(axis=1)}
    return out


def fault_study(geometry, *, positions, samples=100, fault_deg=10.0,
                length_stddev=LENGTH_STDDEV_M, angle_stddev=ANGLE_STDDEV_RAD, seed=2):
    """
    One angle outlier per sample (cable cycling over the samples).

    Returns
    -------
    dict
        ``study`` (from :func:`run_study` with methods ``fusion_noexcl``,
        ``fusion``, ``paper``), ``clean`` (the same without the fault, fusion
        only), ``faulty_cable`` (P, S) and per method ``summary``,
        ``detected`` (status not ``ok``) and ``correct`` (the faulty angle was
        the one excluded) fractions.

    """
    positions = np.asarray(positions, dtype=float)
    P, n = len(positions), geometry.n
    cable = np.arange(P * samples).reshape(P, samples) % n
    faults = np.zeros((P, samples, n))
    np.put_along_axis(faults, cable[..., None], np.deg2rad(fault_deg), axis=-1)
    study = run_study(geometry, positions=positions, samples=samples,
                      length_stddev=length_stddev, angle_stddev=angle_stddev,
                      methods=('paper', 'fusion_noexcl', 'fusion'), seed=seed,
                      angle_faults=faults)
    clean = run_study(geometry, positions=positions, samples=samples,
                      length_stddev=length_stddev, angle_stddev=angle_stddev,
                      methods=('fusion',), seed=seed)
    out = {'study': study, 'clean': clean, 'faulty_cable': cable, 'fault_deg': fault_deg,
           'summary': summarise(study), 'clean_summary': summarise(clean)}
    for m in ('fusion_noexcl', 'fusion'):
        d = study['methods'][m]
        hit = np.take_along_axis(d['excluded_angles'], cable[..., None], axis=-1)[..., 0]
        accepted = d['valid'] & np.isin(d['status'], ('ok', 'excluded'))
        out[m] = {'detected': float(np.mean(d['status'] != 'ok')),
                  'excluded': float(np.mean(d['status'] == 'excluded')),
                  'inconsistent': float(np.mean(d['status'] == 'inconsistent')),
                  'correct': float(np.mean(hit & (d['status'] == 'excluded'))),
                  'accepted': float(np.mean(accepted)),
                  'accepted_pos_rms_cm': 100 * float(np.nanmean(_rms(d['pos_err'], accepted))),
                  'accepted_pos_max_cm': 100 * float(np.max(d['pos_err'][accepted]))
                  if np.any(accepted) else None}
    d = clean['methods']['fusion']
    out['clean_false_alarm'] = float(np.mean(d['status'] != 'ok'))
    return out


# ------------------------------------------------------------------- the figures
def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, dpi, title, fontsize=10):
    """Title, lay out, save as PNG (quantised to 128 colours to keep files small), close."""
    fig.suptitle(title, fontsize=fontsize)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    _plt().close(fig)
    try:
        from PIL import Image
        with Image.open(path) as im:
            small = im.convert('RGB').quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        small.save(path, optimize=True)
    except Exception:  # noqa: BLE001 - Pillow missing or old: keep the full-colour PNG
        pass


def _workspace_axes(ax, geometry, margin_m=0.25):
    """Set equal-aspect axes spanning the workspace plus a margin [m]."""
    ax.set_aspect('equal')
    (x0, x1), (y0, y1) = geometry.workspace
    ax.set_xlim(x0 - margin_m, x1 + margin_m)
    ax.set_ylim(y0 - margin_m, y1 + margin_m)


def _scatter_panel(ax, geometry, true, pose, valid, zoom, colour):
    """Plot estimated positions around their true ones, errors magnified ``zoom`` times."""
    shown = true[:, None, :2] + zoom * (pose[..., :2] - true[:, None, :2])
    ax.scatter(shown[valid][:, 0], shown[valid][:, 1], s=1.0, c=colour, alpha=0.35,
               linewidths=0, rasterized=True)
    ax.plot(true[:, 0], true[:, 1], 'k+', ms=7, mew=1.2)
    _robot(ax, geometry)


def _robot(ax, geometry):
    b = geometry.anchors
    ax.plot(b[:, 0], b[:, 1], 'ks', ms=5)
    if geometry.workspace is not None:
        (x0, x1), (y0, y1) = geometry.workspace
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], 'k:', lw=0.6)


_COLOURS = {'lengths': 'tab:blue', 'angles': 'tab:orange', 'paper': 'tab:green',
            'fusion': 'tab:red', 'fusion_noexcl': 'tab:purple'}


def figure_positions(study, geometry, path, zoom=3.0):
    """
    Fig. 4 equivalent: estimated positions per method around the true ones.

    Errors are magnified by ``zoom`` around each true position (stated in the title).
    """
    plt = _plt()
    sel = np.abs(study['orientation_deg']) < 1e-9
    true = study['poses'][sel]
    fig, axes = plt.subplots(2, 2, figsize=(8.4, 8.0), sharex=True, sharey=True)
    for ax, m in zip(axes.ravel(), METHODS):
        d = study['methods'][m]
        p = d['pose'][sel]
        v = d['valid'][sel]
        _scatter_panel(ax, geometry, true, p, v, zoom, _COLOURS[m])
        r = summarise(study, sel)[m]
        ax.set_title(f'{m}: avg RMS {r["pos_rms_cm"]:.2f} cm, valid {100 * r["valid"]:.0f}%',
                     fontsize=9)
        _workspace_axes(ax, geometry)
    _save(fig, path, 90,
          f'Estimated positions, 150 samples/position, phi = 0, '
          f'1.5 cm / 1.15 deg; errors x{zoom:g}')


def figure_orientation_spread(study, geometry, path, radius=None):
    """
    Fig. 5 equivalent: sector of the orientation estimates at every position.

    A wedge from the lowest to the highest orientation estimate (valid samples)
    is drawn around each true position, 0 deg pointing up as in the paper.
    """
    plt = _plt()
    from matplotlib.patches import Wedge
    sel = np.abs(study['orientation_deg']) < 1e-9
    true = study['poses'][sel]
    if radius is None:                                     # 45 % of the grid spacing
        steps = [np.diff(np.unique(true[:, k])) for k in (0, 1)]
        radius = 0.45 * min(float(np.min(s)) for s in steps if s.size)
    fig, axes = plt.subplots(2, 2, figsize=(8.4, 8.0), sharex=True, sharey=True)
    for ax, m in zip(axes.ravel(), METHODS):
        d = study['methods'][m]
        fe = np.rad2deg(np.where(d['valid'][sel], d['phi_err'][sel], np.nan))
        for k, (x, y, _) in enumerate(true):
            if not np.any(np.isfinite(fe[k])):
                continue
            lo, hi = np.nanmin(fe[k]), np.nanmax(fe[k])
            ax.add_patch(Wedge((x, y), radius, 90 + lo, 90 + hi, color=_COLOURS[m],
                               alpha=0.6, lw=0))
            ax.plot([x, x], [y, y + radius], 'k-', lw=0.5)
        _robot(ax, geometry)
        r = summarise(study, sel)[m]
        ax.set_title(f'{m}: avg RMS {r["phi_rms_deg"]:.2f} deg, max {r["phi_max_deg"]:.1f} deg',
                     fontsize=9)
        ax.set_aspect('equal')
        (x0, x1), (y0, y1) = geometry.workspace
        ax.set_xlim(x0 - 0.1, x1 + 0.1)
        ax.set_ylim(y0 - 0.1, y1 + 0.1)
    _save(fig, path, 90,
          'Orientation estimates: sector from min to max over 150 samples, '
          'true phi = 0 (up)')


def crlb_maps(geometry, *, nx=70, ny=60, phi=0.0, length_stddev=LENGTH_STDDEV_M,
              angle_stddev=ANGLE_STDDEV_RAD):
    """
    Cramer-Rao bound standard deviations on a fine workspace grid.

    Returns
    -------
    dict
        ``x`` (nx,), ``y`` (ny,) [m] and ``fused_pos_cm``, ``fused_phi_deg``,
        ``lengths_pos_cm``, ``angles_pos_cm``, shape (ny, nx); NaN where singular.

    """
    (x0, x1), (y0, y1) = geometry.workspace
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    gx, gy = np.meshgrid(xs, ys)
    poses = np.stack([gx, gy, np.full_like(gx, phi)], axis=-1).reshape(-1, 3)
    out = {'x': xs, 'y': ys}
    for key, kw in (('fused', {}), ('lengths', {'angle_stddev': np.inf}),
                    ('angles', {'length_stddev': np.inf})):
        args = dict(length_stddev=length_stddev, angle_stddev=angle_stddev)
        args.update(kw)
        C = cramer_rao_bound(geometry, poses, **args)
        out[f'{key}_pos_cm'] = (100 * np.sqrt(C[:, 0, 0] + C[:, 1, 1])).reshape(ny, nx)
        out[f'{key}_phi_deg'] = np.rad2deg(np.sqrt(C[:, 2, 2])).reshape(ny, nx)
    return out


def figure_crlb(maps, geometry, path):
    """Workspace maps of the bound: fused position / orientation std, single sensors."""
    plt = _plt()
    from matplotlib.colors import LogNorm
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 7.6), sharex=True, sharey=True)
    panels = (('fused_pos_cm', 'CRLB position std, lengths + angles [cm]', None),
              ('fused_phi_deg', 'CRLB orientation std, lengths + angles [deg]', None),
              ('lengths_pos_cm', 'CRLB position std, lengths only [cm] (log)', 'log'),
              ('angles_pos_cm', 'CRLB position std, angles only [cm] (log)', 'log'))
    for ax, (key, title, scale) in zip(axes.ravel(), panels):
        z = maps[key]
        norm = LogNorm(vmin=np.nanmin(z), vmax=min(np.nanmax(z), 50 * np.nanmin(z))) \
            if scale else None
        im = ax.pcolormesh(maps['x'], maps['y'], z, shading='auto', norm=norm,
                           cmap='viridis', rasterized=True)
        fig.colorbar(im, ax=ax, shrink=0.85)
        ax.set_title(title, fontsize=9)
        ax.set_aspect('equal')
    _save(fig, path, 80,
          'Cramer-Rao bound over the workspace, phi = 0, 1.5 cm / 1.15 deg')


def figure_efficiency(study, nx, ny, path):
    """Fusion efficiency map: per-position RMS / CRLB std (position and orientation)."""
    plt = _plt()
    sel = np.abs(study['orientation_deg']) < 1e-9
    d = study['methods']['fusion']
    C = study['crlb'][sel]
    v = d['valid'][sel]
    eff_pos = _rms(d['pos_err'][sel], v) / np.sqrt(C[:, 0, 0] + C[:, 1, 1])
    eff_phi = _rms(np.abs(d['phi_err'][sel]), v) / np.sqrt(C[:, 2, 2])
    xy = study['poses'][sel, :2]
    xs, ys = np.unique(xy[:, 0]), np.unique(xy[:, 1])
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.9), sharey=True)
    for ax, eff, title in ((axes[0], eff_pos, 'position'), (axes[1], eff_phi, 'orientation')):
        z = eff.reshape(ny, nx)
        im = ax.pcolormesh(xs, ys, z, shading='nearest', cmap='coolwarm', vmin=0.85, vmax=1.15)
        for k in range(len(eff)):
            ax.text(xy[k, 0], xy[k, 1], f'{eff[k]:.2f}', ha='center', va='center', fontsize=6)
        fig.colorbar(im, ax=ax, shrink=0.85)
        ax.set_title(f'fusion {title} RMS / CRLB (mean {np.nanmean(eff):.3f})', fontsize=9)
        ax.set_aspect('equal')
    _save(fig, path, 90,
          f'Fusion efficiency per position, {study["samples"]} samples, phi = 0 '
          '(1.0 = the bound; Monte-Carlo spread ~ +-6%)', fontsize=9)


def figure_sweep(sweep, path):
    """Orientation sweep: bias, RMS and gross-error rate of 'paper' vs 'fusion'."""
    plt = _plt()
    phi = sweep['orientation_deg']
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.6), sharex=True)
    for m in ('paper', 'fusion'):
        d = sweep[m]
        axes[0].plot(phi, d['bias_deg'], '.-', color=_COLOURS[m], label=m)
        axes[1].semilogy(phi, d['rms_deg'], '.-', color=_COLOURS[m], label=m)
        axes[2].plot(phi, 100 * d['gross'], '.-', color=_COLOURS[m], label=m)
    axes[1].semilogy(phi, sweep['crlb_phi_deg'], 'k--', lw=1, label='CRLB')
    axes[0].axhline(0, color='k', lw=0.5)
    axes[0].set_yscale('symlog', linthresh=0.5)
    axes[0].set_ylabel('orientation bias [deg]')
    axes[1].set_ylabel('orientation RMS [deg]')
    axes[2].set_ylabel('invalid or > 10 sigma [%]')
    axes[2].set_xlabel('true orientation phi [deg]')
    axes[2].set_xticks(np.arange(-180, 181, 45))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(fig, path, 90,
          "Orientation sweep: 'paper' (tan(phi/2), pull to 0) vs 'fusion'")


def figure_fault(fault, geometry, path, zoom=3.0):
    """Fault study: estimates with one 10 deg angle outlier, without / with exclusion."""
    plt = _plt()
    study = fault['study']
    true = study['poses']
    panels = (('fusion', fault['clean']['methods']['fusion'], 'fusion, no fault'),
              ('paper', study['methods']['paper'], 'paper, one angle +10 deg'),
              ('fusion_noexcl', study['methods']['fusion_noexcl'],
               'fusion without exclusion'),
              ('fusion', study['methods']['fusion'], 'fusion with exclusion'))
    fig, axes = plt.subplots(2, 2, figsize=(8.4, 8.0), sharex=True, sharey=True)
    for ax, (m, d, title) in zip(axes.ravel(), panels):
        v = d['valid']
        _scatter_panel(ax, geometry, true, d['pose'], v, zoom, _COLOURS[m])
        rms = 100 * np.nanmean(_rms(d['pos_err'], v))
        ax.set_title(f'{title}: avg RMS {rms:.2f} cm', fontsize=9)
        _workspace_axes(ax, geometry)
    _save(fig, path, 90,
          f'Fault study: one cable angle off by {fault["fault_deg"]:g} deg per sample; '
          f'errors x{zoom:g}')


# --------------------------------------------------------------------- reporting
def _f(v, fmt='{:.2f}'):
    return '—' if v is None or not np.isfinite(v) else fmt.format(v)


_LABEL = {'fusion_noexcl': 'fusion, `fault_exclusion=False`'}


def table_markdown(summary, *, kind):
    """Markdown table of Table 1 (``kind='pos'``) or Table 2 (``kind='phi'``)."""
    unit = 'cm' if kind == 'pos' else 'deg'
    paper = PAPER_TABLE1 if kind == 'pos' else PAPER_TABLE2
    lines = [f'| method | avg RMS [{unit}] | median RMS [{unit}] | max [{unit}] | '
             f'RMS / CRLB | valid | paper avg RMS | paper max |',
             '|---|---|---|---|---|---|---|---|']
    for m in ('lengths', 'angles', 'paper', 'fusion', 'fusion_noexcl', 'crlb'):
        r = summary.get(m)
        if r is None:
            continue
        p = paper.get(m, (None, None))
        lines.append(f'| {_LABEL.get(m, m)} | {_f(r[f"{kind}_rms_{unit}"])} '
                     f'| {_f(r[f"{kind}_median_{unit}"])} '
                     f'| {_f(r[f"{kind}_max_{unit}"])} | {_f(r[f"{kind}_eff"], "{:.3f}")} '
                     f'| {100 * r["valid"]:.1f}% | {_f(p[0])} | {_f(p[1])} |')
    return '\n'.join(lines)


def consistency_markdown(summary):
    """Markdown table of NEES mean / median and 95 % coverage per method."""
    lines = ['| method | NEES mean (3) | NEES median (2.37) | 95% coverage |',
             '|---|---|---|---|']
    for m in ('lengths', 'angles', 'paper', 'fusion', 'fusion_noexcl'):
        r = summary.get(m)
        if r is None:
            continue
        cov = None if r['coverage95'] is None else 100 * r['coverage95']
        lines.append(f'| {_LABEL.get(m, m)} | {_f(r["nees_mean"])} | {_f(r["nees_median"])} '
                     f'| {_f(cov, "{:.1f}%")} |')
    return '\n'.join(lines)


def reductions_markdown(red, label):
    """Markdown table of the error reductions beside the paper's."""
    names = {'pos_rms_cm': 'position avg RMS', 'pos_max_cm': 'position max',
             'phi_rms_deg': 'orientation avg RMS', 'phi_max_deg': 'orientation max'}
    lines = [f'| quantity | {label} vs lengths | {label} vs angles | paper vs lengths '
             '| paper vs angles |', '|---|---|---|---|---|']
    for q, nm in names.items():
        r = red[q]
        lines.append(f'| {nm} | {_f(r["vs_lengths"], "{:.0f}%")} '
                     f'| {_f(r["vs_angles"], "{:.0f}%")} '
                     f'| {r["paper_vs_lengths"]:.0f}% | {r["paper_vs_angles"]:.0f}% |')
    return '\n'.join(lines)


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    return o


def _config(quick):
    if quick:
        return dict(nx=4, ny=3, samples=150, orientations=(-90.0, 90.0, 180.0),
                    sweep=np.arange(-180.0, 180.1, 20.0), sweep_grid=(2, 2),
                    sweep_samples=60, fault_grid=(3, 2), fault_samples=60)
    return dict(nx=7, ny=6, samples=150,
                orientations=(-150.0, -90.0, -30.0, 30.0, 90.0, 150.0, 180.0),
                sweep=np.arange(-180.0, 180.1, 5.0), sweep_grid=(3, 3), sweep_samples=150,
                fault_grid=(4, 3), fault_samples=150)


#: Where a run writes unless told (``--out``): not docs/, which holds the full results.
DEFAULT_OUT = os.path.join('build', 'eval')


def parse_args(argv=None):
    """Parse the command line of :func:`main`."""
    ap = argparse.ArgumentParser(prog='python -m cdpm_fk.tools.evaluate',
                                 description=__doc__.strip().split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='reduced study (< 1 min)')
    ap.add_argument('--out', default=DEFAULT_OUT,
                    help='output folder (default: %(default)s, ignored by git; the '
                         'committed results: --out docs, as make eval does)')
    ap.add_argument('--geometry-file', default=str(default_geometry_file()),
                    help='robot YAML (default: the package default robot)')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--no-figures', action='store_true')
    return ap.parse_args(argv)


def main(argv=None):
    """Command line: run the study, print the tables, write docs and figures."""
    args = parse_args(argv)
    t_start = time.perf_counter()
    cfg = _config(args.quick)
    g = Geometry.from_yaml(args.geometry_file)
    if g.workspace is None:
        raise SystemExit(f'{args.geometry_file}: needs a workspace for the evaluation grid')
    out = Path(args.out)
    figs = out / 'figures'
    figs.mkdir(parents=True, exist_ok=True)
    positions = grid_positions(g, nx=cfg['nx'], ny=cfg['ny'])
    study = run_study(g, positions=positions, orientations_deg=(0.0,) + cfg['orientations'],
                      samples=cfg['samples'], seed=args.seed,
                      methods=METHODS + ('fusion_noexcl',))
    zero = np.abs(study['orientation_deg']) < 1e-9
    s0 = summarise(study, zero)
    s_other = summarise(study, ~zero)
    per_orientation = {}
    for o in (0.0,) + cfg['orientations']:
        sel = np.abs(study['orientation_deg'] - o) < 1e-9
        per_orientation[o] = summarise(study, sel)
    red0 = reductions(s0)
    red0_paper = reductions(s0, fused='paper')
    sweep = orientation_sweep(g, positions=grid_positions(g, nx=cfg['sweep_grid'][0],
                                                          ny=cfg['sweep_grid'][1], margin=0.1),
                              orientations_deg=cfg['sweep'], samples=cfg['sweep_samples'],
                              seed=args.seed + 1)
    fault = fault_study(g, positions=grid_positions(g, nx=cfg['fault_grid'][0],
                                                    ny=cfg['fault_grid'][1]),
                        samples=cfg['fault_samples'], seed=args.seed + 2)
    g4 = Geometry.from_yaml(Path(args.geometry_file).parent / 'four_cable_robot.yaml') \
        if (Path(args.geometry_file).parent / 'four_cable_robot.yaml').is_file() else None
    fault4 = None if g4 is None else fault_study(
        g4, positions=grid_positions(g4, nx=cfg['fault_grid'][0], ny=cfg['fault_grid'][1]),
        samples=cfg['fault_samples'], seed=args.seed + 3)
    maps = crlb_maps(g)
    if not args.no_figures:
        figure_positions(study, g, figs / 'fig4_positions.png')
        figure_orientation_spread(study, g, figs / 'fig5_orientation.png')
        figure_crlb(maps, g, figs / 'crlb_map.png')
        figure_efficiency(study, cfg['nx'], cfg['ny'], figs / 'fusion_efficiency.png')
        figure_sweep(sweep, figs / 'orientation_sweep.png')
        figure_fault(fault, g, figs / 'fault_study.png')
    elapsed = time.perf_counter() - t_start
    cmd = 'python -m cdpm_fk.tools.evaluate' + (' --quick' if args.quick else '') + \
        f' --out {args.out}'
    md = _report(g, args, cfg, study, s0, s_other, per_orientation, red0, red0_paper, sweep,
                 {'default robot (3 cables)': fault, 'four_cable_robot.yaml': fault4}, maps,
                 cmd, elapsed)
    sweep_near = _sweep_extremes(sweep)
    results = {'command': cmd, 'elapsed_s': elapsed, 'config': cfg,
               'geometry_file': os.path.relpath(args.geometry_file),
               'noise': {'length_stddev_m': LENGTH_STDDEV_M,
                         'angle_stddev_deg': float(np.rad2deg(ANGLE_STDDEV_RAD))},
               'table_phi0': s0, 'table_other_orientations': s_other,
               'per_orientation': {f'{k:g}': v for k, v in per_orientation.items()},
               'reductions_fusion': red0, 'reductions_paper_method': red0_paper,
               'sweep': sweep, 'sweep_extremes': sweep_near,
               'fault': {k: v for k, v in fault.items() if k not in ('study', 'clean',
                                                                     'faulty_cable')},
               'fault_four_cable': None if fault4 is None else {
                   k: v for k, v in fault4.items() if k not in ('study', 'clean',
                                                                'faulty_cable')},
               'crlb_map_range': {k: [float(np.nanmin(v)), float(np.nanmax(v))]
                                  for k, v in maps.items() if k not in ('x', 'y')},
               'paper_table1': PAPER_TABLE1, 'paper_table2': PAPER_TABLE2}
    t_spatial = time.perf_counter()
    spatial = spatial_study.run(out, quick=args.quick, seed=args.seed,
                                figures=not args.no_figures, cmd=cmd)
    elapsed_spatial = time.perf_counter() - t_spatial
    md += '\n\n' + _spatial_section(spatial, elapsed_spatial)
    print(md)
    (out / 'eval_results.md').write_text(md + '\n')
    results['spatial'] = {
        'details': 'eval_spatial.json', 'elapsed_s': elapsed_spatial,
        'accuracy': {p: r['accuracy'] for p, (_, r) in spatial['results'].items()}}
    (out / 'eval_results.json').write_text(json.dumps(_jsonable(results), indent=1) + '\n')
    print(f'wrote {out / "eval_results.md"}, {out / "eval_results.json"}, '
          f'{out / "eval_spatial.md"}, {out / "eval_spatial.json"}'
          + ('' if args.no_figures else f' and {figs}/*.png'), file=sys.stderr)
    return 0


def _spatial_section(spatial, elapsed):
    """Write the section of eval_results.md that points to the spatial study."""
    return '\n'.join([
        '## Spatial robots (6 DOF)', '',
        f'The same study for the two 8-cable example robots, in {elapsed:.0f} s of the run: '
        'lengths only, angles only and the fusion against the Cramér-Rao bound over a grid of '
        'positions and orientations (tilts to 45 deg, any yaw), the other minima (assembly '
        'modes, mirror poses), and faults (a stuck gimbal joint, a length bias of 5, 10, 20 '
        'sigma, a slack cable). Tables, findings and figures: '
        '[eval_spatial.md](eval_spatial.md) (numbers: [eval_spatial.json](eval_spatial.json)).',
        '', spatial['headline']])


def _sweep_extremes(sweep):
    """Worst orientation bias / gross rate of 'paper' and 'fusion' near +-180 and elsewhere."""
    phi = sweep['orientation_deg']
    near = np.abs(phi) >= 160.0
    out = {}
    for m in ('paper', 'fusion'):
        d = sweep[m]
        out[m] = {'max_abs_bias_deg_near_180': float(np.nanmax(np.abs(d['bias_deg'][near]))),
                  'max_abs_bias_deg_elsewhere': float(np.nanmax(np.abs(d['bias_deg'][~near]))),
                  'max_rms_deg_near_180': float(np.nanmax(d['rms_deg'][near])),
                  'max_gross_near_180': float(np.nanmax(d['gross'][near])),
                  'mean_rms_over_crlb': float(np.nanmean(d['rms_deg'] / sweep['crlb_phi_deg']))}
    return out


def _report(g, args, cfg, study, s0, s_other, per_orientation, red0, red0_paper, sweep, faults,
            maps, cmd, elapsed):
    P0 = cfg['nx'] * cfg['ny']
    ext = _sweep_extremes(sweep)
    fault0 = next(iter(faults.values()))
    lines = [
        '# Evaluation: the paper\'s simulation study (Garant et al. 2017, Sect. 6)', '',
        f'Command: `{cmd}` ({"quick" if args.quick else "full"} study, {elapsed:.0f} s). '
        f'Robot: `{os.path.relpath(args.geometry_file)}` ({g.n} cables), '
        f'{P0} positions on a {cfg["nx"]} x {cfg["ny"]} grid over the workspace '
        f'x {g.workspace[0]}, y {g.workspace[1]} m, {cfg["samples"]} samples per position, '
        'Gaussian noise with standard deviation 1.5 cm (lengths) and 1.15 deg (angles), '
        'known to every estimator.  The true pose is passed as `initial_guess` (it only '
        'picks between exact solutions of equal cost: 3-RPR assembly modes, the two '
        'solutions of three angles), as a tracking robot would pass its previous '
        'estimate.  RMS per position, then averaged over positions (the paper\'s '
        'definition); max over all samples; invalid samples (no solution) are left out '
        'of the RMS and counted under *valid*.  `crlb` is the Cramer-Rao bound '
        '(`sqrt(trace)` of the position block, the RMS an efficient estimator would '
        'reach).  The paper\'s fusion row is its Sect. 5.2 method, our `paper`.  '
        '`fusion` is the default (chi-square test with single-fault exclusion at a '
        'false-alarm rate of 1e-3); the extra row is the same maximum-likelihood '
        'estimator without the exclusion step.', '',
        '## Table 1 equivalent: position error, phi = 0', '', table_markdown(s0, kind='pos'),
        '', '## Table 2 equivalent: orientation error, phi = 0', '',
        table_markdown(s0, kind='phi'), '',
        '## Reductions versus single-sensor solutions, phi = 0', '',
        'Ours: `1 - fused / single` from the tables above; paper: from its Tables 1-2 '
        '(it quotes 62 % average RMS, 68 % / 75 % max vs lengths / angles for position, '
        '61 % / 57 % for orientation RMS).', '',
        reductions_markdown(red0, 'fusion'), '', reductions_markdown(red0_paper, '`paper`'), '',
        f'## Other orientations ({", ".join(f"{o:g}" for o in cfg["orientations"])} deg, '
        'pooled)', '', table_markdown(s_other, kind='pos'), '',
        table_markdown(s_other, kind='phi'), '',
        '### Average position RMS [cm] per true orientation', '',
        '| method | ' + ' | '.join(f'{o:g} deg' for o in per_orientation) + ' |',
        '|---|' + '---|' * len(per_orientation)]
    for m in ('lengths', 'angles', 'paper', 'fusion', 'crlb'):
        lines.append(f'| {m} | ' + ' | '.join(_f(r[m]['pos_rms_cm']) for r in
                                              per_orientation.values()) + ' |')
    lines += ['', '### Average orientation RMS [deg] per true orientation', '',
              '| method | ' + ' | '.join(f'{o:g} deg' for o in per_orientation) + ' |',
              '|---|' + '---|' * len(per_orientation)]
    for m in ('lengths', 'angles', 'paper', 'fusion', 'crlb'):
        lines.append(f'| {m} | ' + ' | '.join(_f(r[m]['phi_rms_deg']) for r in
                                              per_orientation.values()) + ' |')
    lines += [
        '', '## Consistency of the published covariance', '',
        'NEES `e^T C^-1 e` of each method\'s own `.covariance` over every valid sample '
        '(3 dof: mean 3, median 2.37, 95 % inside the chi-square ellipsoid when honest).', '',
        'phi = 0:', '', consistency_markdown(s0), '',
        'All orientations (0 and the others above):', '',
        consistency_markdown(summarise(study)), '',
        '## Orientation sweep -180..180 deg', '',
        f'{len(sweep["orientation_deg"])} orientations, {cfg["sweep_grid"][0]} x '
        f'{cfg["sweep_grid"][1]} positions, {cfg["sweep_samples"]} samples each.', '',
        '| method | max abs bias, abs(phi) >= 160 deg | max abs bias elsewhere | '
        'max RMS near 180 [deg] | gross/invalid near 180 | mean RMS / CRLB |',
        '|---|---|---|---|---|---|']
    for m in ('paper', 'fusion'):
        e = ext[m]
        lines.append(f'| {m} | {e["max_abs_bias_deg_near_180"]:.3f} deg '
                     f'| {e["max_abs_bias_deg_elsewhere"]:.3f} deg '
                     f'| {e["max_rms_deg_near_180"]:.2f} | {100 * e["max_gross_near_180"]:.1f}% '
                     f'| {e["mean_rms_over_crlb"]:.3f} |')
    lines += [
        '', f'## Fault study: one cable angle off by {fault0["fault_deg"]:g} deg', '',
        f'{cfg["fault_grid"][0] * cfg["fault_grid"][1]} positions at phi = 0, '
        f'{cfg["fault_samples"]} samples each, the faulty cable cycling over the samples, '
        'paper noise.  Fault exclusion: chi-square test at false-alarm rate 1e-3; '
        'every single exclusion re-solved, the best kept when no disagreeing rival '
        'explains the data too.  *accepted*: estimates with status `ok` or `excluded` '
        '(an `inconsistent` estimate is still returned, with its covariance inflated '
        'to cover the candidate explanations).', '',
        '| robot | case | avg RMS position [cm] | avg RMS orientation [deg] '
        '| max position [cm] | flagged | excluded the faulty angle | accepted '
        '| accepted: avg RMS / max [cm] |', '|---|---|---|---|---|---|---|---|---|']
    for name, fault in faults.items():
        if fault is None:
            continue
        fs, cs, cf = fault['summary'], fault['clean_summary'], fault['clean_false_alarm']
        lines += [
            f'| {name} | fusion, no fault | {cs["fusion"]["pos_rms_cm"]:.2f} '
            f'| {cs["fusion"]["phi_rms_deg"]:.2f} | {cs["fusion"]["pos_max_cm"]:.2f} '
            f'| {100 * cf:.1f}% (false alarms) | — | — | — |',
            f'| {name} | paper, fault | {fs["paper"]["pos_rms_cm"]:.2f} '
            f'| {fs["paper"]["phi_rms_deg"]:.2f} | {fs["paper"]["pos_max_cm"]:.2f} '
            '| — | — | — | — |']
        for m, label in (('fusion_noexcl', 'fusion without exclusion'),
                         ('fusion', 'fusion with exclusion')):
            f, r = fault[m], fs[m]
            lines.append(
                f'| {name} | {label}, fault | {r["pos_rms_cm"]:.2f} | {r["phi_rms_deg"]:.2f} '
                f'| {r["pos_max_cm"]:.2f} | {100 * f["detected"]:.1f}% '
                f'| {100 * f["correct"]:.1f}% | {100 * f["accepted"]:.1f}% '
                f'| {_f(f["accepted_pos_rms_cm"])} / {_f(f["accepted_pos_max_cm"])} |')
    lines += [
        '', '## Cramer-Rao bound over the workspace (phi = 0)', '',
        f'Fused position std {np.nanmin(maps["fused_pos_cm"]):.2f}-'
        f'{np.nanmax(maps["fused_pos_cm"]):.2f} cm, orientation std '
        f'{np.nanmin(maps["fused_phi_deg"]):.2f}-{np.nanmax(maps["fused_phi_deg"]):.2f} deg; '
        f'lengths only {np.nanmin(maps["lengths_pos_cm"]):.2f}-'
        f'{np.nanmax(maps["lengths_pos_cm"]):.1f} cm, angles only '
        f'{np.nanmin(maps["angles_pos_cm"]):.2f}-{np.nanmax(maps["angles_pos_cm"]):.1f} cm '
        '(large where the three cable lines are nearly concurrent).', '',
        '## Figures', '',
        f'Made by `{cmd}`.', '',
        '- Fig. 4 equivalent, estimated positions per method: '
        '![fig4](figures/fig4_positions.png)',
        '- Fig. 5 equivalent, orientation spread per position: '
        '![fig5](figures/fig5_orientation.png)',
        '- Cramer-Rao bound maps: ![crlb](figures/crlb_map.png)',
        '- Fusion efficiency (RMS / CRLB) per position: '
        '![efficiency](figures/fusion_efficiency.png)',
        "- Orientation sweep, 'paper' vs 'fusion': ![sweep](figures/orientation_sweep.png)",
        '- Fault study: ![fault](figures/fault_study.png)']
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
