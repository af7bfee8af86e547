"""
Self-calibration from a recording: ``python -m cdpm_fk.calibrate BAG --robot YAML --out YAML``.

1. reads the bag's ``cable_lengths`` / ``cable_angles`` (and, with
   ``--known-poses``, the ``ground_truth`` topic: a laser tracker or motion
   capture) with :func:`cdpm_fk.io.bag.read_recording`;
2. runs :func:`cdpm_fk.core.calibration.calibrate` from the nominal robot file;
3. prints the report: samples, residual chi-square before and after, the gauge
   fixed, the rank and condition of the information, and per parameter the
   nominal value, the estimate, its 95 % interval and whether the recording
   identifies it (docs/calibration.md);
4. writes the calibrated robot file (``uncertainty`` filled for the estimated
   parameters), which :meth:`cdpm_fk.Geometry.from_yaml` reads back.

Exit codes: 0, or 2 for a bad argument, robot file or bag (one line naming it).
"""

import argparse
from pathlib import Path
import sys
import time

import numpy as np

__all__ = ['main', 'calibrate_bag', 'write_robot_file']

EXIT_USAGE = 2


def _floats(text, what, count):
    try:
        values = [float(v) for v in str(text).split(',')]
    except ValueError:
        raise ValueError(f'{what}: expected {count} comma-separated numbers, got {text!r}') \
            from None
    if len(values) == 1:
        values = values * count
    if len(values) != count or not all(np.isfinite(values)) or min(values) <= 0:
        raise ValueError(f'{what}: expected 1 or {count} positive numbers, got {text!r}')
    return np.array(values)


def write_robot_file(path, geometry, *, header=''):
    """
    Write ``geometry`` as a robot YAML (``Geometry.to_dict`` through ``yaml.safe_dump``).

    Parameters
    ----------
    path : path-like
    geometry : Geometry
    header : str
        Comment lines written above the mapping.

    """
    import yaml
    text = yaml.safe_dump(geometry.to_dict(), sort_keys=False, default_flow_style=None)
    lines = ''.join(f'# {line}\n' if line else '#\n' for line in header.splitlines())
    try:
        Path(path).write_text(lines + text)
    except OSError as e:
        raise ValueError(f'{path}: cannot write the calibrated robot file: '
                         f'{e.strerror or e}') from None


def calibrate_bag(bag, *, geometry, known_poses=False, known_pose_stddev=None,
                  lengths_topic='cable_lengths', angles_topic='cable_angles',
                  truth_topic='ground_truth', **options):
    """
    Read a bag and calibrate; return ``(recording, result)``.

    Parameters
    ----------
    bag : path-like
        rosbag2 directory.
    geometry : Geometry
        The nominal robot.
    known_poses : bool
        Use the bag's ground-truth topic as known poses.
    known_pose_stddev : ndarray, shape (3,) [m, m, rad]
    lengths_topic, angles_topic, truth_topic : str
    **options
        Passed to :func:`cdpm_fk.core.calibration.calibrate`.

    Raises
    ------
    ValueError
        Bad bag, or ``known_poses`` without a ground-truth topic in it.

    """
    from ..core.calibration import calibrate
    from ..io.bag import read_recording
    rec = read_recording(bag, geometry=geometry, lengths_topic=lengths_topic,
                         angles_topic=angles_topic, truth_topic=truth_topic)
    if rec.lengths.shape[0] == 0:
        raise ValueError(f'{bag}: no paired length/angle sample to calibrate from')
    K = None
    if known_poses:
        if rec.truth is None or not np.isfinite(rec.truth).all(axis=1).any():
            raise ValueError(f'{bag}: --known-poses given but the bag has no pose on the '
                             f'{truth_topic!r} topic')
        K = rec.truth
    result = calibrate(geometry, lengths=rec.lengths, arm_angles=rec.arm_angles,
                       known_poses=K, known_pose_stddev=known_pose_stddev, **options)
    return rec, result


def main(argv=None):
    """Entry point of ``python -m cdpm_fk.calibrate``; returns the exit code."""
    from ..core.calibration import DEFAULT_PARAMETERS, PARAMETERS
    p = argparse.ArgumentParser(
        prog='python -m cdpm_fk.calibrate',
        description='Calibrate the robot parameters (length offsets and scales, angle '
                    'offsets, anchors, attachments, pulley radii) jointly with every pose '
                    'of a recording, by maximum likelihood (docs/calibration.md).')
    p.add_argument('bag', help='rosbag2 directory (metadata.yaml + .mcap)')
    p.add_argument('--robot', required=True, help='nominal robot YAML')
    p.add_argument('--out', required=True, help='calibrated robot YAML to write')
    p.add_argument('--parameters', default=','.join(DEFAULT_PARAMETERS),
                   help=f'comma-separated kinds to estimate, from {",".join(PARAMETERS)} '
                        f'(default %(default)s)')
    p.add_argument('--known-poses', action='store_true',
                   help='use the ground-truth topic as known poses (tracker, motion capture)')
    p.add_argument('--known-pose-stddev', default='0.001,0.001,0.002',
                   help='their 1-sigma x,y,phi [m,m,rad] (default %(default)s)')
    p.add_argument('--lengths-topic', default='cable_lengths')
    p.add_argument('--angles-topic', default='cable_angles')
    p.add_argument('--truth-topic', default='ground_truth')
    p.add_argument('--identified-ratio', type=float, default=1.0,
                   help='identified: stddev <= this times the tolerance (default %(default)s)')
    p.add_argument('--max-iterations', type=int, default=50)
    p.add_argument('--no-bias-correction', action='store_true',
                   help='skip the bootstrap bias correction (plain joint ML)')
    p.add_argument('--seed', type=int, default=0, help='seed of the bias correction')
    p.add_argument('--quiet', action='store_true', help='no warnings on stderr')
    args = p.parse_args(argv)
    try:
        from ..core.geometry import Geometry
        kinds = tuple(k.strip() for k in args.parameters.split(',') if k.strip())
        bad = [k for k in kinds if k not in PARAMETERS]
        if bad or not kinds:
            raise ValueError(f'--parameters: unknown kind {bad[0] if bad else "(none)"!r}; '
                             f'choose from {",".join(PARAMETERS)}')
        if not args.identified_ratio > 0:
            raise ValueError(f'--identified-ratio must be > 0, got {args.identified_ratio}')
        if args.max_iterations < 1:
            raise ValueError(f'--max-iterations must be >= 1, got {args.max_iterations}')
        sk = _floats(args.known_pose_stddev, '--known-pose-stddev', 3)
        g = Geometry.from_yaml(args.robot)
        t0 = time.perf_counter()
        rec, result = calibrate_bag(
            args.bag, geometry=g, known_poses=args.known_poses, known_pose_stddev=sk,
            lengths_topic=args.lengths_topic, angles_topic=args.angles_topic,
            truth_topic=args.truth_topic, parameters=kinds,
            identified_ratio=args.identified_ratio, max_iterations=args.max_iterations,
            bias_correction=not args.no_bias_correction, seed=args.seed)
        seconds = time.perf_counter() - t0
        header = (f'Calibrated by python -m cdpm_fk.calibrate from {args.bag}\n'
                  f'nominal robot: {args.robot}; {int(result.used.sum())} samples; '
                  f'gauge fixed: {", ".join(result.gauge) or "none"}\n'
                  f'uncertainty: 1-sigma of the estimates (the gauge fixed); parameters '
                  f'the recording does not identify keep the nominal value and uncertainty')
        write_robot_file(args.out, result.geometry, header=header)
    except ValueError as e:
        print(f'calibrate: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    if not args.quiet:
        for w in rec.warnings:
            print(f'calibrate: warning: {w}', file=sys.stderr)
    print(f'calibrate: {args.bag}: {rec.lengths.shape[0]} samples in {seconds:.1f} s')
    print(result.report())
    print(f'  wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
