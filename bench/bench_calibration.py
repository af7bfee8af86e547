"""
Self-calibration benchmark: time for 100 000 samples, interval coverage, accuracy after.

    .venv/bin/python bench/bench_calibration.py [--trials 200] [--samples 6000]
        [--time-samples 100000] [--out docs/calibration_bench.json]

The robot is config/four_cable_robot.yaml (nominal).  Each trial draws a true
robot from it with uniform errors up to +-5 cm length offsets, +-1 % length
scales, +-5 deg angle offsets and +-1 cm anchors and attachments, records a
varied trajectory (60 s at 100 Hz: a Lissajous in x, y with the platform
turning +-0.4 rad) with the file's sensor noise, and calibrates from it.

* coverage: the fraction of the identified parameters whose 95 % interval
  holds the truth (put in the calibration's gauge), pooled over the trials,
  per kind, and its spread over the parameters;
* after: a fresh recording of the same true robot (another stretch of the
  trajectory) estimated with :func:`cdpm_fk.estimate` on the calibrated file,
  on the true one and on the nominal one: position RMS against the true
  robot's Cramer-Rao bound, mean NEES;
* time: one calibration of ``--time-samples`` samples (compiled kernels loaded
  first), with and without the bias correction.
"""

import argparse
import json
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cdpm_fk import estimate  # noqa: E402
from cdpm_fk.core import calibration as cal  # noqa: E402
from cdpm_fk.core.bounds import cramer_rao_bound  # noqa: E402
from cdpm_fk.core.geometry import Geometry, wrap_angle  # noqa: E402
from cdpm_fk.sim.simulation import LissajousTrajectory  # noqa: E402

ROBOT = ROOT / 'config' / 'four_cable_robot.yaml'
RATE_HZ = 100.0
ERRORS = dict(anchor=0.01, attachment=0.01, offset=0.05, scale=0.01, angle=np.radians(5.0))
TRAJECTORY = LissajousTrajectory(center=(1.5, 1.0), amplitude_m=(0.7, 0.4),
                                 frequency_hz=(0.11, 0.17), phi_amplitude_rad=0.4,
                                 phi_frequency_hz=0.07)


def true_robot(nominal, rng):
    """Return the nominal robot with uniform errors up to :data:`ERRORS`."""
    from dataclasses import replace
    n, e = nominal.n, ERRORS
    return replace(
        nominal,
        anchors=nominal.anchors + rng.uniform(-e['anchor'], e['anchor'], (n, 2)),
        attachments=nominal.attachments + rng.uniform(-e['attachment'], e['attachment'],
                                                      (n, 2)),
        length_offset=rng.uniform(-e['offset'], e['offset'], n),
        length_scale=1.0 + rng.uniform(-e['scale'], e['scale'], n),
        angle_offset=wrap_angle(nominal.angle_offset + rng.uniform(-e['angle'], e['angle'],
                                                                   n)))


def record(true, N, rng, t0=0.0):
    """Poses (N, 3), reported lengths and raw arm angles (N, n) of the true robot."""
    X = TRAJECTORY(t0 + np.arange(N) / RATE_HZ)
    rho, theta = true.inverse_kinematics(X)
    L = true.reported_lengths(rho) + rng.standard_normal(rho.shape) * true.length_stddev
    A = true.theta_to_arm(theta + rng.standard_normal(theta.shape) * true.angle_stddev)
    return X, L, A


def errors(result, true, X):
    """Estimate minus the truth in the calibration's gauge, per candidate; aligned poses."""
    aligned, Xa = result.align(true, X)
    rows, _ = cal._candidates(aligned, tuple({p.kind for p in result.parameters}), None)
    d = np.array([p.estimate for p in result.parameters]) \
        - cal._values(cal.table(aligned), rows)
    ang = np.array([p.kind == 'angle_offset' for p in result.parameters])
    d[ang] = wrap_angle(d[ang])
    return d, Xa


def accuracy(geometry, L, A, X):
    """Position RMS [m] and mean NEES of the fusion estimate against the poses X."""
    e = estimate(geometry, lengths=L, angles=geometry.arm_to_theta(A))
    ok = e.valid
    d = e.pose[ok] - X[ok]
    d[:, 2] = wrap_angle(d[:, 2])
    nees = np.einsum('ki,kij,kj->k', d, np.linalg.inv(e.covariance[ok]), d)
    return float(np.sqrt(np.mean(np.sum(d[:, :2] ** 2, axis=1)))), float(nees.mean())


def trial(nominal, seed, N):
    rng = np.random.default_rng(seed)
    true = true_robot(nominal, rng)
    X, L, A = record(true, N, rng)
    t0 = time.perf_counter()
    r = cal.calibrate(nominal, lengths=L, arm_angles=A, seed=seed)
    seconds = time.perf_counter() - t0
    d, _ = errors(r, true, X)
    sd = np.array([p.stddev for p in r.parameters])
    ident = np.array([p.identified for p in r.parameters])
    z = np.where(ident, d / np.where(ident, sd, 1.0), np.nan)
    X2, L2, A2 = record(true, N, rng, t0=500.0)
    _, X2a = r.align(true, X2)
    crb = cramer_rao_bound(true, X2)
    out = dict(seed=seed, seconds=seconds, converged=bool(r.converged),
               iterations=int(r.iterations), rank=int(r.rank), gauge=list(r.gauge),
               z=[None if not np.isfinite(v) else float(v) for v in z],
               chi2_before=float(r.chi2_before.mean()), chi2_after=float(r.chi2_after.mean()),
               bound=float(np.sqrt(np.mean(crb[:, 0, 0] + crb[:, 1, 1]))))
    out['rms_true'], out['nees_true'] = accuracy(true, L2, A2, X2)
    out['rms_cal'], out['nees_cal'] = accuracy(r.geometry, L2, A2, X2a)
    out['rms_nominal'], out['nees_nominal'] = accuracy(nominal, L2, A2, X2)
    return out, [p.name for p in r.parameters], [p.kind for p in r.parameters]


def timing(nominal, N):
    rng = np.random.default_rng(12345)
    true = true_robot(nominal, rng)
    _X, L, A = record(true, N, rng)
    cal.calibrate(nominal, lengths=L[:300], arm_angles=A[:300])       # load the kernels
    out = {}
    for bc in (True, False):
        t0 = time.perf_counter()
        r = cal.calibrate(nominal, lengths=L, arm_angles=A, bias_correction=bc)
        out['seconds_bias_corrected' if bc else 'seconds_plain'] = time.perf_counter() - t0
        out['iterations_bias_corrected' if bc else 'iterations_plain'] = int(r.iterations)
    t0 = time.perf_counter()
    estimate(nominal, lengths=L, angles=nominal.arm_to_theta(A), fault_exclusion=False)
    out['seconds_start_poses'] = time.perf_counter() - t0
    out['samples'] = N
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--trials', type=int, default=200)
    p.add_argument('--samples', type=int, default=6000, help='per trial (60 s at 100 Hz)')
    p.add_argument('--time-samples', type=int, default=100000)
    p.add_argument('--first-seed', type=int, default=0)
    p.add_argument('--out', default='', help='JSON file for the results')
    args = p.parse_args(argv)
    nominal = Geometry.from_yaml(ROBOT)
    res = {'robot': str(ROBOT.relative_to(ROOT)), 'errors': ERRORS,
           'samples': args.samples, 'rate_hz': RATE_HZ}
    if args.time_samples > 0:
        res['timing'] = timing(nominal, args.time_samples)
        print(f'time: {args.time_samples} samples: {res["timing"]["seconds_bias_corrected"]:.1f}'
              f' s (bias-corrected), {res["timing"]["seconds_plain"]:.1f} s (plain ML), '
              f'of which start poses {res["timing"]["seconds_start_poses"]:.1f} s', flush=True)
    trials = []
    names = kinds = None
    for k in range(args.trials):
        t, names, kinds = trial(nominal, args.first_seed + k, args.samples)
        trials.append(t)
        zk = np.array([np.nan if v is None else v for v in t['z']])
        print(f'trial {k}: {t["seconds"]:.1f} s, inside {np.nanmean(np.abs(zk) < 1.96):.3f}, '
              f'rms cal/true {t["rms_cal"] / t["rms_true"]:.3f}, nees {t["nees_cal"]:.2f}',
              flush=True)
    if trials:
        Z = np.array([[np.nan if v is None else v for v in t['z']] for t in trials])
        inside = np.abs(Z) < 1.959964
        valid = np.isfinite(Z)
        per = np.array([inside[valid[:, j], j].mean() if valid[:, j].any() else np.nan
                        for j in range(Z.shape[1])])
        kinds_a = np.array(kinds)
        summary = {
            'trials': len(trials),
            'coverage_pooled': float(inside[valid].mean()),
            'coverage_per_kind': {k: float(inside[valid & (kinds_a == k)[None, :]].mean())
                                  for k in dict.fromkeys(kinds)},
            'coverage_per_parameter': dict(zip(names, [float(v) for v in per])),
            'coverage_parameter_min_max': [float(np.nanmin(per)), float(np.nanmax(per))],
            'identified_fraction': float(valid.mean()),
            'rms_cal_over_bound_median': float(np.median([t['rms_cal'] / t['bound']
                                                          for t in trials])),
            'rms_cal_over_true_median': float(np.median([t['rms_cal'] / t['rms_true']
                                                         for t in trials])),
            'rms_cal_over_bound_p95': float(np.percentile([t['rms_cal'] / t['bound']
                                                           for t in trials], 95)),
            'rms_true_over_bound_median': float(np.median([t['rms_true'] / t['bound']
                                                           for t in trials])),
            'rms_nominal_over_bound_median': float(np.median([t['rms_nominal'] / t['bound']
                                                              for t in trials])),
            'nees_cal_mean': float(np.mean([t['nees_cal'] for t in trials])),
            'nees_cal_p5_p95': [float(np.percentile([t['nees_cal'] for t in trials], q))
                                for q in (5, 95)],
            'nees_true_mean': float(np.mean([t['nees_true'] for t in trials])),
            'nees_nominal_median': float(np.median([t['nees_nominal'] for t in trials])),
            'seconds_per_trial_median': float(np.median([t['seconds'] for t in trials])),
            'converged_fraction': float(np.mean([t['converged'] for t in trials])),
        }
        res['summary'] = summary
        res['trials'] = trials
        print(json.dumps({k: v for k, v in summary.items()
                          if k != 'coverage_per_parameter'}, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1) + '\n')
        print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
