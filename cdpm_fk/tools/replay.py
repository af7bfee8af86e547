"""
Replay a bag through an estimator at batch speed: poses as a bag and CSV, plots, summary.

``python -m cdpm_fk.replay BAG --robot YAML [--method fusion] --out DIR``
(docs/recording.md):

1. reads the bag's ``cable_lengths`` / ``cable_angles`` (and ``ground_truth``
   when present) and pairs them by stamp (:func:`cdpm_fk.io.read_recording`);
2. maps the arm angles to cable angles and runs :func:`cdpm_fk.estimate` once
   over every row (the compiled batch kernel, on every core);
3. writes ``DIR/poses/`` (a rosbag2 MCAP bag of
   geometry_msgs/PoseWithCovarianceStamped on ``/pose``, the valid estimates,
   stamped like the fusion node stamps them, covariance in the fusion node's
   6x6 convention), ``DIR/poses.csv`` (every row), ``DIR/summary.json`` and
   PNG plots: trajectory, error against ground truth, NEES, chi-square and
   exclusions over time;
4. prints a summary (RMS error, mean NEES, samples/s).

Exit codes: 0, or 2 for a bad argument, robot file or bag (one line naming it).
"""

import argparse
import json
import os
from pathlib import Path
import sys
import time

import numpy as np

__all__ = ['replay', 'main', 'solve', 'write_poses', 'solve_and_write', 'nees', 'POSE_TOPIC',
           'FIXED_AXIS_VARIANCE']

EXIT_USAGE = 2
POSE_TOPIC = 'pose'
#: The fusion node's default ``fixed_axis_variance`` (z, roll, pitch).
FIXED_AXIS_VARIANCE = 1.0e-6
_CSV_COV = ('cov_xx', 'cov_xy', 'cov_xphi', 'cov_yy', 'cov_yphi', 'cov_phiphi')
_MAX_PLOT_POINTS = 20000


def _wrap(a):
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def nees(pose, covariance, truth):
    """
    Normalised estimation error squared per row, ``e^T P^-1 e``.

    Parameters
    ----------
    pose, truth : ndarray, shape (N, 3) [m, m, rad]
    covariance : ndarray, shape (N, 3, 3)

    Returns
    -------
    ndarray, shape (N,)
        NaN where the estimate, its covariance or the truth is missing.

    """
    e = pose - truth
    e[:, 2] = _wrap(e[:, 2])
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(covariance), axis=(1, 2))
    out = np.full(len(e), np.nan)
    if ok.any():
        sol = np.linalg.solve(covariance[ok], e[ok][:, :, None])[:, :, 0]
        out[ok] = np.einsum('ij,ij->i', e[ok], sol)
    return out


def write_poses(out_bag, recording, est, *, geometry, fixed_axis_variance,
                overwrite=False, pose_topic=POSE_TOPIC):
    """
    Write the valid estimates as a bag of PoseWithCovarianceStamped on ``pose_topic``.

    Stamped (and logged) at the row's stamp, frame the robot's ``frame_id``,
    covariance embedded as the fusion node does
    (:func:`cdpm_fk.ros.conversions.covariance_6x6`).

    Returns
    -------
    Path

    """
    from ..io import bag as B
    from ..io import msgdefs
    from ..ros.conversions import covariance_6x6
    valid = np.asarray(est.valid)
    stamps = recording.stamps_ns[valid]
    cov6 = covariance_6x6(est.covariance[valid], fixed_axis_variance)
    data, offs, lens = B.pose_messages(stamps, est.pose[valid], frame_id=geometry.frame_id,
                                       covariances=cov6)
    return B.write_bag(out_bag, [B.TopicMessages(
        topic=pose_topic, type_name=msgdefs.POSE_WITH_COVARIANCE_STAMPED, log_time_ns=stamps,
        data=data, offsets=offs, lengths=lens)], overwrite=overwrite)


def solve(recording, *, geometry, method):
    """Run ``estimate`` once over every row (arm angles mapped to cable angles)."""
    from ..core.estimators import estimate
    theta = geometry.arm_to_theta(recording.arm_angles)
    return estimate(geometry, recording.lengths, theta, method=method)


def solve_and_write(recording, *, geometry, method, out_bag, fixed_axis_variance,
                    overwrite=False, pose_topic=POSE_TOPIC):
    """
    Estimate every row of a recording and write the valid poses as a bag.

    Returns
    -------
    Estimate
        The batch estimate (arrays of N rows).

    """
    est = solve(recording, geometry=geometry, method=method)
    write_poses(out_bag, recording, est, geometry=geometry,
                fixed_axis_variance=fixed_axis_variance, overwrite=overwrite,
                pose_topic=pose_topic)
    return est


def _excluded_names(est, geometry):
    names = np.array([f'{nm}/length' for nm in geometry.names]
                     + [f'{nm}/angle' for nm in geometry.names] + [''])
    ex = np.concatenate([est.excluded_lengths, est.excluded_angles], axis=1)
    idx = np.where(ex.any(axis=1), np.argmax(ex, axis=1), ex.shape[1])
    return names[idx]


def write_csv(path, recording, est, geometry):
    """Write ``poses.csv``: one line per row (stamp, pose, covariance, status, truth)."""
    N = len(recording.stamps_ns)
    cov = est.covariance.reshape(N, 9)[:, [0, 1, 2, 4, 5, 8]]
    cols = ['stamp_ns', 'x', 'y', 'phi', *_CSV_COV, 'status', 'chi2', 'dof', 'excluded']
    truth = recording.truth
    if truth is not None:
        cols += ['truth_x', 'truth_y', 'truth_phi']
    num = np.column_stack([est.pose, cov])
    text_num = np.char.mod('%.17g', num)
    fields = [recording.stamps_ns.astype(str)]
    fields += [text_num[:, j] for j in range(num.shape[1])]
    fields += [np.asarray(est.status).astype(str), np.char.mod('%.9g', est.chi2),
               np.asarray(est.dof).astype(str), _excluded_names(est, geometry)]
    if truth is not None:
        t = np.char.mod('%.17g', truth)
        fields += [t[:, 0], t[:, 1], t[:, 2]]
    lines = fields[0]
    for f in fields[1:]:
        lines = np.char.add(np.char.add(lines, ','), f)
    with open(path, 'w') as fh:
        fh.write(','.join(cols) + '\n')
        if N:
            fh.write('\n'.join(lines.tolist()) + '\n')


def _decimate(N):
    step = max(1, int(np.ceil(N / _MAX_PLOT_POINTS)))
    return slice(None, None, step)


def write_plots(out, recording, est, geometry, nees_values, threshold):
    """Write trajectory, error, NEES, chi-square and exclusions PNGs into ``out``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from ..core.integrity import chi2_ppf
    t = (recording.stamps_ns - (recording.stamps_ns[0] if len(recording.stamps_ns) else 0)) * 1e-9
    sl = _decimate(len(t))
    truth = recording.truth
    files = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        files.append(name)

    fig, ax = plt.subplots(figsize=(6, 5))
    if truth is not None:
        ax.plot(truth[sl, 0], truth[sl, 1], '-', color='0.6', lw=2, label='ground truth')
    ax.plot(est.pose[sl, 0], est.pose[sl, 1], '.', ms=1.5, label=f'{est.method} estimate')
    ax.plot(geometry.anchors[:, 0], geometry.anchors[:, 1], 'ks', label='anchors')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_aspect('equal', adjustable='datalim')
    ax.legend(loc='best', fontsize=8)
    ax.set_title('trajectory (base frame)')
    save(fig, 'trajectory.png')

    if truth is not None:
        e = est.pose - truth
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        a1.plot(t[sl], 1e3 * np.hypot(e[sl, 0], e[sl, 1]), lw=0.6)
        a1.set_ylabel('position error [mm]')
        a2.plot(t[sl], np.degrees(_wrap(e[sl, 2])), lw=0.6)
        a2.set_ylabel('phi error [deg]')
        a2.set_xlabel('time [s]')
        a1.set_title('error against ground truth')
        save(fig, 'error.png')

        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.semilogy(t[sl], nees_values[sl], '.', ms=1.5, label='NEES')
        ax.axhline(3.0, color='k', lw=1, label='expected (3)')
        ax.axhline(chi2_ppf(0.99, 3), color='r', lw=1, ls='--', label='99 % of chi2(3)')
        ax.set_xlabel('time [s]')
        ax.set_ylabel('NEES')
        ax.legend(loc='upper right', fontsize=8)
        ax.set_title(f'NEES (mean {np.nanmean(nees_values):.2f})'
                     if np.isfinite(nees_values).any() else 'NEES')
        save(fig, 'nees.png')

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.semilogy(t[sl], np.maximum(est.chi2[sl], 1e-6), '.', ms=1.5, label='chi-square')
    ax.semilogy(t[sl], np.maximum(threshold[sl], 1e-6), '-', color='r', lw=1,
                label='test threshold')
    ax.set_xlabel('time [s]')
    ax.set_ylabel('chi-square')
    ax.legend(loc='upper right', fontsize=8)
    ax.set_title('residual chi-square of the used measurements')
    save(fig, 'chi2.png')

    fig, ax = plt.subplots(figsize=(8, 3.5))
    labels = ([f'{nm} length' for nm in geometry.names]
              + [f'{nm} angle' for nm in geometry.names])
    ex = np.concatenate([est.excluded_lengths, est.excluded_angles], axis=1)
    rows, cols = np.nonzero(ex)
    ax.plot(t[rows], cols, '|', ms=8)
    bad = ~np.asarray(est.valid)
    if bad.any():
        ax.plot(t[bad], np.full(int(bad.sum()), len(labels)), '|', color='r', ms=8)
    ax.set_yticks(range(len(labels) + 1))
    ax.set_yticklabels(labels + ['no estimate'], fontsize=7)
    ax.set_ylim(-0.5, len(labels) + 0.5)
    ax.set_xlim(t[0] if len(t) else 0, t[-1] if len(t) else 1)
    ax.set_xlabel('time [s]')
    ax.set_title(f'excluded measurements ({len(rows)}) and rows without estimate '
                 f'({int(bad.sum())})')
    save(fig, 'exclusions.png')
    return files


def replay(bag, *, geometry, out, method='fusion', lengths_topic='cable_lengths',
           angles_topic='cable_angles', truth_topic='ground_truth', slop_ns=500_000,
           fixed_axis_variance=FIXED_AXIS_VARIANCE, plots=True, overwrite=False):
    """
    Replay ``bag`` through ``method``; write the outputs into ``out``; return the summary.

    Returns
    -------
    dict
        Counts, statuses, RMS errors [m, rad] and mean NEES (with ground
        truth), timings [s] and samples/s, warnings, files written.

    """
    from ..core import integrity
    from ..io import read_recording
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rec = read_recording(bag, geometry=geometry, lengths_topic=lengths_topic,
                         angles_topic=angles_topic, truth_topic=truth_topic, slop_ns=slop_ns)
    t1 = time.perf_counter()
    est = solve_and_write(rec, geometry=geometry, method=method, out_bag=out / 'poses',
                          fixed_axis_variance=fixed_axis_variance, overwrite=True)
    t2 = time.perf_counter()
    N = len(rec.stamps_ns)
    valid = np.asarray(est.valid)
    statuses, counts = np.unique(np.asarray(est.status), return_counts=True)
    summary = {
        'bag': str(bag), 'method': method, 'rows': N, 'valid': int(valid.sum()),
        'statuses': {str(s): int(c) for s, c in zip(statuses, counts)},
        'excluded': int(np.count_nonzero(est.excluded_lengths)
                        + np.count_nonzero(est.excluded_angles)),
        'warnings': list(rec.warnings),
    }
    nees_values = np.full(N, np.nan)
    if rec.truth is not None:
        e = est.pose - rec.truth
        e[:, 2] = _wrap(e[:, 2])
        ok = valid & np.all(np.isfinite(e), axis=1)
        nees_values = nees(est.pose, est.covariance, rec.truth)
        summary.update({
            'with_truth': int(ok.sum()),
            'rms_position_m': float(np.sqrt(np.mean(np.sum(e[ok, :2] ** 2, axis=1))))
            if ok.any() else None,
            'rms_phi_rad': float(np.sqrt(np.mean(e[ok, 2] ** 2))) if ok.any() else None,
            'nees_mean': float(np.nanmean(nees_values[ok])) if ok.any() else None,
        })
    write_csv(out / 'poses.csv', rec, est, geometry)
    t3 = time.perf_counter()
    files = ['poses/', 'poses.csv']
    if plots and N:
        dof = np.asarray(est.dof)
        threshold = np.where(dof > 0, integrity.chi2_threshold(np.maximum(dof, 0), 1e-3),
                             np.nan) if method == 'fusion' else np.full(N, np.nan)
        files += write_plots(out, rec, est, geometry, nees_values, threshold)
    t4 = time.perf_counter()
    summary['seconds'] = {'read': t1 - t0, 'solve_and_write_bag': t2 - t1, 'csv': t3 - t2,
                          'plots': t4 - t3, 'total': t4 - t0}
    summary['samples_per_s'] = N / (t2 - t0) if t2 > t0 else None
    summary['files'] = files + ['summary.json']
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def _print_summary(s):
    print(f'replay: {s["bag"]}: {s["rows"]} rows, {s["valid"]} estimates ({s["method"]}); '
          + ', '.join(f'{k} {v}' for k, v in s['statuses'].items()))
    if s.get('rms_position_m') is not None:
        print(f'  against ground truth ({s["with_truth"]} rows): RMS position '
              f'{1e3 * s["rms_position_m"]:.3f} mm, RMS phi '
              f'{np.degrees(s["rms_phi_rad"]):.4f} deg, mean NEES {s["nees_mean"]:.3f} '
              '(3 when the covariance is right)')
    sec = s['seconds']
    print(f'  read {sec["read"]:.3f} s + solve and write {sec["solve_and_write_bag"]:.3f} s'
          f' = {s["samples_per_s"]:.0f} samples/s; csv {sec["csv"]:.3f} s, plots '
          f'{sec["plots"]:.3f} s')


def main(argv=None):
    """Entry point of ``python -m cdpm_fk.replay``; returns the exit code."""
    from ..core.estimators import METHODS
    p = argparse.ArgumentParser(
        prog='python -m cdpm_fk.replay',
        description='Run an estimator over a rosbag2 MCAP bag at batch speed; write the '
                    'poses (bag + CSV), plots and a summary (docs/recording.md).')
    p.add_argument('bag', help='rosbag2 directory (metadata.yaml + .mcap)')
    p.add_argument('--robot', default='', help="robot YAML (default: the package's)")
    p.add_argument('--method', choices=METHODS, default='fusion')
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--lengths-topic', default='cable_lengths', help="'' to ignore lengths")
    p.add_argument('--angles-topic', default='cable_angles', help="'' to ignore angles")
    p.add_argument('--truth-topic', default='ground_truth', help="'' for none")
    p.add_argument('--slop-s', type=float, default=0.0005,
                   help='largest stamp difference of a lengths/angles pair [s]')
    p.add_argument('--fixed-axis-variance', type=float, default=FIXED_AXIS_VARIANCE,
                   help='variance of z, roll, pitch in the output covariance')
    p.add_argument('--no-plots', action='store_true', help='skip the PNG plots')
    p.add_argument('--quiet', action='store_true', help='no warnings on stderr')
    args = p.parse_args(argv)
    try:
        if not args.slop_s >= 0:
            raise ValueError(f'--slop-s must be >= 0, got {args.slop_s}')
        from ..core.geometry import default_geometry_file, Geometry
        g = Geometry.from_yaml(args.robot or default_geometry_file())
        summary = replay(args.bag, geometry=g, out=args.out, method=args.method,
                         lengths_topic=args.lengths_topic, angles_topic=args.angles_topic,
                         truth_topic=args.truth_topic, slop_ns=int(round(args.slop_s * 1e9)),
                         fixed_axis_variance=args.fixed_axis_variance,
                         plots=not args.no_plots)
    except ValueError as e:
        print(f'replay: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    if not args.quiet:
        for w in summary['warnings']:
            print(f'replay: warning: {w}', file=sys.stderr)
    _print_summary(summary)
    print(f'  wrote {os.path.join(args.out, "")}{{{",".join(summary["files"])}}}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
