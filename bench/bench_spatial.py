#!/usr/bin/env python3
"""
Spatial (6-DOF) study and timing: fusion accuracy against the Cramer-Rao bound.

Run ``python bench/bench_spatial.py [--poses N] [--rows M] [--out FILE]`` from
the repository root.  For each example robot (``config/spatial_frame_8.yaml``,
``config/spatial_crane_8.yaml``): ``--poses`` (default 20000) poses uniform over
the workspace, tilted up to 45 deg about a random horizontal axis, any yaw; one
noisy measurement set per pose (the robot file's noise), fused by
``estimate()`` (batch, no fault exclusion: fault-free data).  Reported:

- RMS position / orientation error over RMS of the bound,
  ``sqrt(mean |e|^2) / sqrt(mean trace CRB)`` (position block, rotation block);
- NEES mean (6 dof) and the coverage of the 95 % ellipsoid;
- the same for angles only on ``--poses / 4`` poses and lengths only (the
  multi-start, slower) on ``--poses / 40``;
- a single solve through ``estimate()`` (median of 2000 calls) and the kernel
  alone, and the batch per-solve time at ``--rows`` (default 100000), wall
  clock and CPU (all threads), with the thread count and the load average
  (the machine may be shared).

Prints a markdown report (written to ``--out`` only when given) and the numbers
as JSON (``--json``).  The poses and the accuracy numbers come from
:mod:`cdpm_fk.tools.spatial_study` (the study of ``make eval``, which also
covers lengths only and angles only over a grid, the other minima and faults:
docs/eval_spatial.md); this script adds the timing.
"""

import argparse
import json
import os
from pathlib import Path
import sys
import time

import numba
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdpm_fk import estimate, Geometry  # noqa: E402
from cdpm_fk.core import spatial_estimators as se  # noqa: E402
from cdpm_fk.core.kernels import spatial as ks  # noqa: E402
# the poses and the accuracy against the bound are the study's (make eval), not a copy
from cdpm_fk.tools.spatial_study import accuracy, random_poses, ROBOTS  # noqa: E402

TILT_BINS = ((0, 15), (15, 30), (30, 45.01))


def timing(g, rng, rows):
    """Single-solve and batch per-solve times [us]."""
    pose = random_poses(g, rng, 1)[0]
    rho, ang = g.inverse_kinematics(pose)
    rho = rho + g.length_stddev * rng.standard_normal(g.n)
    ang = ang + g.angle_stddev * rng.standard_normal(2 * g.n)
    estimate(g, lengths=rho, angles=ang)
    calls = []
    for _ in range(2000):
        t0 = time.perf_counter()
        estimate(g, lengths=rho, angles=ang)
        calls.append(time.perf_counter() - t0)
    Z = np.full((1, 3 * g.n + 7), np.nan)
    Z[0, :g.n], Z[0, g.n:3 * g.n] = rho, ang
    C = se._constants(g.n, True, 1e-3)
    G, W = se._table(g, None, None), se._workspace(g)
    out = np.empty((1, ks.out_columns(g.n)))
    kern = []
    for _ in range(2000):
        t0 = time.perf_counter()
        ks.fuse_serial(G, W, Z, C, out)
        kern.append(time.perf_counter() - t0)
    poses = random_poses(g, rng, rows)
    R, A = g.inverse_kinematics(poses)
    R = R + g.length_stddev * rng.standard_normal(R.shape)
    A = A + g.angle_stddev * rng.standard_normal(A.shape)
    estimate(g, lengths=R[:1000], angles=A[:1000])
    t0, c0 = time.perf_counter(), time.process_time()
    estimate(g, lengths=R, angles=A)
    batch = (time.perf_counter() - t0) / rows
    cpu = (time.process_time() - c0) / rows
    return dict(single_estimate_us=1e6 * float(np.median(calls)),
                single_kernel_us=1e6 * float(np.median(kern)),
                batch_per_solve_us=1e6 * batch, batch_cpu_per_solve_us=1e6 * cpu,
                batch_rows=rows, threads=numba.get_num_threads(),
                load_average=os.getloadavg()[0])


def main(argv=None):
    """Run the study and the timing; print (and write) the markdown report."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--poses', type=int, default=20000)
    ap.add_argument('--rows', type=int, default=100000)
    ap.add_argument('--seed', type=int, default=2026)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--json', type=Path)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    results = {}
    for path in ROBOTS:
        g = Geometry.from_yaml(ROOT / path)
        poses = random_poses(g, rng, args.poses)
        rho, ang = g.inverse_kinematics(poses)
        rho = rho + g.length_stddev * rng.standard_normal(rho.shape)
        ang = ang + g.angle_stddev * rng.standard_normal(ang.shape)
        k = max(args.poses // 4, 1)
        m = max(args.poses // 40, 1)
        results[path] = dict(fusion=accuracy(g, poses, rho, ang, bins=TILT_BINS),
                             angles_only=accuracy(g, poses[:k], None, ang[:k]),
                             lengths_only=accuracy(g, poses[:m], rho[:m], None),
                             timing=timing(g, rng, args.rows))
    lines = [f'`python bench/bench_spatial.py --poses {args.poses} --rows {args.rows} '
             f'--seed {args.seed}`', '',
             '| robot | measurements | valid | RMS pos / bound [mm] | ratio | '
             'RMS rot / bound [deg] | ratio | NEES (6) | 95 % coverage |',
             '|---|---|---|---|---|---|---|---|---|']
    for path, r in results.items():
        for key, label in (('fusion', 'lengths + angles'), ('angles_only', 'angles only'),
                           ('lengths_only', 'lengths only')):
            a = r[key]
            lines.append(
                f'| {Path(path).stem} | {label} | {a["valid"]:.4f} | '
                f'{a["rms_position_mm"]:.3f} / {a["bound_position_mm"]:.3f} | '
                f'{a["rms_position_mm"] / a["bound_position_mm"]:.3f} | '
                f'{a["rms_rotation_deg"]:.4f} / {a["bound_rotation_deg"]:.4f} | '
                f'{a["rms_rotation_deg"] / a["bound_rotation_deg"]:.3f} | {a["nees"]:.3f} | '
                f'{100 * a["coverage95"]:.2f} % |')
    lines += ['', 'Fusion by tilt:', '',
              '| robot | tilt [deg] | poses | ratio pos | ratio rot | NEES | 95 % coverage |',
              '|---|---|---|---|---|---|---|']
    for path, r in results.items():
        for label, a in r['fusion']['by_tilt'].items():
            lines.append(f'| {Path(path).stem} | {label} | {a["poses"]} | '
                         f'{a["rms_position_mm"] / a["bound_position_mm"]:.3f} | '
                         f'{a["rms_rotation_deg"] / a["bound_rotation_deg"]:.3f} | '
                         f'{a["nees"]:.3f} | {100 * a["coverage95"]:.2f} % |')
    lines += ['', '| robot | single estimate() [us] | kernel alone [us] | '
              'batch per solve, wall [us] | batch per solve, CPU [us] | N, threads, load |',
              '|---|---|---|---|---|---|']
    for path, r in results.items():
        t = r['timing']
        lines.append(f'| {Path(path).stem} | {t["single_estimate_us"]:.1f} | '
                     f'{t["single_kernel_us"]:.1f} | {t["batch_per_solve_us"]:.2f} | '
                     f'{t["batch_cpu_per_solve_us"]:.2f} | {t["batch_rows"]}, {t["threads"]}, '
                     f'{t["load_average"]:.1f} |')
    text = '\n'.join(lines) + '\n'
    print(text)
    if args.out:
        args.out.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + '\n')


if __name__ == '__main__':
    main()
