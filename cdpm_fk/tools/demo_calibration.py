"""
``make demo-calibration``: an imperfect robot recorded, calibrated, and run again.

    python -m cdpm_fk.tools.demo_calibration [--robot YAML] [--duration 60] [--rate 100]
        [--seed 1] [--out build/demo_calibration]

1. the true robot differs from the nominal file (``--robot``, default the
   4-cable frame with pulleys): relative reel encoders (unknown length
   offsets up to +-5 cm), drum radii (scales up to +-1 %), angle-sensor mounts
   (offsets up to +-5 deg), anchor and attachment mounting errors up to
   +-1 cm; where the file states an ``uncertainty`` the error is drawn with
   that standard deviation instead;
2. it runs a varied trajectory (``--duration`` s at ``--rate`` Hz) through the
   simulated sensors, recorded as a rosbag2 MCAP bag (``OUT/recording``);
3. ``python -m cdpm_fk.calibrate``'s path calibrates the nominal file from
   that bag and writes ``OUT/calibrated.yaml``;
4. the robot runs again (another stretch of the trajectory, fresh noise) and
   the fusion estimates on the nominal file, on the calibrated file (read back
   from disk) and on the true robot are compared with the ground truth and
   with the true robot's Cramer-Rao bound.

Prints the calibration report and the accuracy table; exit code 0, or 2 on a
bad argument (one line).
"""

import argparse
from dataclasses import replace
import math
from pathlib import Path
import sys
import time

import numpy as np

__all__ = ['imperfect_robot', 'run', 'main']

EXIT_USAGE = 2
#: Half-widths of the uniform errors where the robot file states no uncertainty.
ERRORS = {'anchor': 0.01, 'attachment': 0.01, 'length_offset': 0.05, 'length_scale': 0.01,
          'angle_offset': math.radians(5.0), 'pulley_radius': 0.0}


def imperfect_robot(nominal, *, seed):
    """
    Return the true robot: the nominal with seeded errors (uniform, or the file's).

    Parameters
    ----------
    nominal : Geometry
    seed : int

    Returns
    -------
    Geometry

    """
    rng = np.random.default_rng(seed)
    n = nominal.n
    sd = nominal.parameter_stddev

    def err(kind, shape):
        u = rng.uniform(-ERRORS[kind], ERRORS[kind], shape)
        g = rng.standard_normal(shape) * (sd[kind][:, None] if len(shape) == 2 else sd[kind])
        given = (sd[kind] > 0)[:, None] if len(shape) == 2 else sd[kind] > 0
        return np.where(given, g, u)

    radius = nominal.pulley_radius + np.where(nominal.pulley_radius > 0,
                                              err('pulley_radius', (n,)), 0.0)
    return replace(nominal, anchors=nominal.anchors + err('anchor', (n, 2)),
                   attachments=nominal.attachments + err('attachment', (n, 2)),
                   length_offset=nominal.length_offset + err('length_offset', (n,)),
                   length_scale=nominal.length_scale + err('length_scale', (n,)),
                   angle_offset=nominal.angle_offset + err('angle_offset', (n,)),
                   pulley_radius=np.maximum(radius, 1e-4 * (nominal.pulley_radius > 0)),
                   parameter_stddev=None, source='true robot (demo)')


def _trajectory(nominal):
    from ..sim.simulation import LissajousTrajectory
    (x0, x1), (y0, y1) = nominal.workspace or ((0.6, 2.4), (0.5, 1.5))
    return LissajousTrajectory(center=((x0 + x1) / 2, (y0 + y1) / 2),
                               amplitude_m=(0.39 * (x1 - x0), 0.39 * (y1 - y0)),
                               frequency_hz=(0.11, 0.17), phi_amplitude_rad=0.4,
                               phi_frequency_hz=0.07)


def _simulate(nominal, true, times, seed):
    from ..sim.simulation import SensorSimulator
    sim = SensorSimulator(nominal, true_geometry=true, trajectory=_trajectory(nominal),
                          seed=seed)
    return sim.run(times)


def _accuracy(geometry, data, truth):
    from ..core.estimators import estimate
    from ..core.geometry import wrap_angle
    e = estimate(geometry, lengths=data['lengths'], angles=geometry.arm_to_theta(
        data['arm_angles']))
    ok = e.valid
    d = e.pose[ok] - truth[ok]
    d[:, 2] = wrap_angle(d[:, 2])
    nees = np.einsum('ki,kij,kj->k', d, np.linalg.inv(e.covariance[ok]), d)
    return dict(position_rms=float(np.sqrt(np.mean(np.sum(d[:, :2] ** 2, axis=1)))),
                phi_rms=float(np.sqrt(np.mean(d[:, 2] ** 2))), nees=float(nees.mean()),
                valid=float(ok.mean()))


def run(*, robot, duration_s=60.0, rate_hz=100.0, seed=1, out='build/demo_calibration'):
    """
    Run the demo; return a dict of the numbers (also printed).

    Raises
    ------
    ValueError
        On a bad robot file or argument.

    """
    from ..core.bounds import cramer_rao_bound
    from ..core.geometry import Geometry
    from ..io.bag import Recording, write_recording
    from .calibrate import calibrate_bag, write_robot_file
    if not (duration_s > 0 and rate_hz > 0) or duration_s * rate_hz < 100:
        raise ValueError(f'--duration and --rate must give at least 100 samples, got '
                         f'{duration_s} s at {rate_hz} Hz')
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    nominal = Geometry.from_yaml(robot)
    true = imperfect_robot(nominal, seed=seed)
    N = int(round(duration_s * rate_hz))
    t = np.arange(N) / rate_hz
    data = _simulate(nominal, true, t, seed)
    stamps = (1_000_000_000 + np.round(t * 1e9)).astype(np.int64)
    bag = out / 'recording'
    write_recording(bag, Recording(stamps_ns=stamps, lengths=data['lengths'],
                                   arm_angles=data['arm_angles'], truth=data['pose']),
                    geometry=nominal, overwrite=True)
    print(f'demo-calibration: {N} samples ({duration_s:g} s at {rate_hz:g} Hz) of an '
          f'imperfect {nominal.n}-cable robot recorded to {bag}')
    t0 = time.perf_counter()
    _rec, result = calibrate_bag(bag, geometry=nominal, seed=seed)
    seconds = time.perf_counter() - t0
    write_robot_file(out / 'calibrated.yaml', result.geometry,
                     header=f'calibrated by the demo from {bag} (seed {seed})')
    print(f'calibrated in {seconds:.1f} s -> {out / "calibrated.yaml"}')
    print(result.report())
    # run again: another stretch of the trajectory, fresh noise, the calibrated file
    calibrated = Geometry.from_yaml(out / 'calibrated.yaml')
    again = _simulate(nominal, true, t + duration_s + 7.0, seed + 1000)
    truth = again['pose']
    _, truth_gauge = result.align(true, truth)
    crb = cramer_rao_bound(true, truth)
    bound = dict(position_rms=float(np.sqrt(np.nanmean(crb[:, 0, 0] + crb[:, 1, 1]))),
                 phi_rms=float(np.sqrt(np.nanmean(crb[:, 2, 2]))), nees=3.0, valid=1.0)
    rows = {'nominal file': _accuracy(nominal, again, truth),
            'calibrated file': _accuracy(calibrated, again, truth_gauge),
            'true robot': _accuracy(true, again, truth),
            'bound (true robot)': bound}
    print('\nrun again on a fresh stretch (truth in the calibration\'s gauge frame for the '
          'calibrated file):')
    print(f'  {"robot file":<20} {"position RMS":>13} {"vs bound":>9} {"phi RMS":>10} '
          f'{"NEES":>7}')
    for name, r in rows.items():
        print(f'  {name:<20} {1000 * r["position_rms"]:>10.2f} mm '
              f'{r["position_rms"] / bound["position_rms"]:>8.3f}x '
              f'{math.degrees(r["phi_rms"]):>7.2f} deg {r["nees"]:>7.2f}')
    return dict(samples=N, calibration_seconds=seconds, accuracy=rows,
                identified=int(sum(p.identified for p in result.parameters)),
                parameters=len(result.parameters), gauge=list(result.gauge))


def main(argv=None):
    """Entry point; returns the exit code."""
    from ..core.geometry import default_geometry_file
    default_robot = Path(default_geometry_file()).with_name('four_cable_pulleys.yaml')
    p = argparse.ArgumentParser(prog='python -m cdpm_fk.tools.demo_calibration',
                                description=__doc__.split('\n')[1])
    p.add_argument('--robot', default=str(default_robot), help='nominal robot YAML')
    p.add_argument('--duration', type=float, default=60.0, help='[s] (default %(default)s)')
    p.add_argument('--rate', type=float, default=100.0, help='[Hz] (default %(default)s)')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--out', default='build/demo_calibration', help='output directory')
    args = p.parse_args(argv)
    try:
        run(robot=args.robot, duration_s=args.duration, rate_hz=args.rate, seed=args.seed,
            out=args.out)
    except ValueError as e:
        print(f'demo-calibration: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    return 0


if __name__ == '__main__':
    sys.exit(main())
