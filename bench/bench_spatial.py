#!/usr/bin/env python3
"""
Spatial (6-DOF) study and timing: fusion accuracy against the Cramer-Rao bound.

Run ``python bench/bench_spatial.py [--poses N] [--rows M] [--out FILE]`` from
the repository root.  For each example robot (``config/spatial_frame_8.yaml``,
``config/spatial_crane_8.yaml``, ``config/spatial_swivel_8.yaml`` with swivel
pulleys): ``--poses`` (default 20000) poses uniform over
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
  (the machine may be shared);
- the single solve of the swivel robot against the gimbal frame robot
  (``estimate()`` and the kernel alone), measured in alternating rounds in
  the same run, and their ratio.

``--swivel-only`` runs the swivel robot's part alone: the Monte Carlo of
``test/test_swivel.py`` (the same poses and noise; ``--poses`` poses, default
20000, seed ``--seed``) with the swivel model and with the same file at
radius 0 (point anchors on the swivel axes), then the timing against the
gimbal robot.

Prints a markdown report (written to ``--out`` only when given) and the numbers
as JSON (``--json``).  The poses and the accuracy numbers come from
:mod:`cdpm_fk.tools.spatial_study` (the study of ``make eval``, which also
covers lengths only and angles only over a grid, the other minima and faults:
docs/eval_spatial.md); this script adds the timing.
"""

import argparse
import dataclasses
import json
import os
from pathlib import Path
import sys
import time

import numba
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdpm_fk import cramer_rao_bound, estimate, Geometry  # noqa: E402
from cdpm_fk.core import integrity  # noqa: E402
from cdpm_fk.core import spatial_estimators as se  # noqa: E402
from cdpm_fk.core.kernels import spatial as ks  # noqa: E402
from cdpm_fk.core.spatial_geometry import SpatialGeometry  # noqa: E402
# the poses and the accuracy against the bound are the study's (make eval), not a copy
from cdpm_fk.tools.spatial_study import accuracy, pose_error  # noqa: E402
from cdpm_fk.tools.spatial_study import random_poses, summary  # noqa: E402

ROBOTS = ('config/spatial_frame_8.yaml', 'config/spatial_crane_8.yaml',
          'config/spatial_swivel_8.yaml')
GIMBAL, SWIVEL = 'config/spatial_frame_8.yaml', 'config/spatial_swivel_8.yaml'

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


def _single_call(g, rng):
    """Two timers of one solve at a random pose: ``estimate()`` and the kernel alone."""
    pose = random_poses(g, rng, 1)[0]
    rho, ang = g.inverse_kinematics(pose)
    rho = rho + g.length_stddev * rng.standard_normal(g.n)
    ang = ang + g.angle_stddev * rng.standard_normal(2 * g.n)
    Z = np.full((1, 3 * g.n + 7), np.nan)
    Z[0, :g.n], Z[0, g.n:3 * g.n] = rho, ang
    C = se._constants(g.n, True, 1e-3)
    estimate(g, lengths=rho, angles=ang)
    T, W = se._table(g, None, None), se._workspace(g)
    out = np.empty((1, ks.out_columns(g.n)))
    return (lambda: estimate(g, lengths=rho, angles=ang),
            lambda: ks.fuse_serial(T, W, Z, C, out))


def swivel_vs_gimbal(rng, poses=20, rounds=10, calls=100):
    """
    Single-solve times [us] of the swivel and the gimbal robot and their ratio, same run.

    ``poses`` random poses per robot; per round and pose ``calls`` calls of
    each timer, the robots alternating, so both see the same machine load.
    Per robot the median over its poses of the per-pose minimum over rounds.
    """
    robots = {path: Geometry.from_yaml(ROOT / path) for path in (GIMBAL, SWIVEL)}
    timers = {path: [_single_call(g, rng) for _ in range(poses)] for path, g in robots.items()}
    best = {path: np.full((poses, 2), np.inf) for path in robots}
    for _ in range(rounds):
        for k in range(poses):
            for path in robots:
                for j, fn in enumerate(timers[path][k]):
                    t0 = time.perf_counter()
                    for _ in range(calls):
                        fn()
                    best[path][k, j] = min(best[path][k, j], (time.perf_counter() - t0) / calls)
    med = {path: 1e6 * np.median(b, axis=0) for path, b in best.items()}
    return dict(gimbal_estimate_us=float(med[GIMBAL][0]), gimbal_kernel_us=float(med[GIMBAL][1]),
                swivel_estimate_us=float(med[SWIVEL][0]), swivel_kernel_us=float(med[SWIVEL][1]),
                ratio_estimate=float(med[SWIVEL][0] / med[GIMBAL][0]),
                ratio_kernel=float(med[SWIVEL][1] / med[GIMBAL][1]), poses=poses,
                rounds=rounds, calls=calls, load_average=os.getloadavg()[0])


def swivel_monte_carlo(seed, N):
    """
    Run the Monte Carlo of ``test/test_swivel.py`` on the swivel robot, and at radius 0.

    The same readings are estimated with the file and with the file at radius
    0 (point anchors on the swivel axes, the same angles).
    """
    g = Geometry.from_yaml(ROOT / SWIVEL)
    point = SpatialGeometry(
        anchors=g.anchors, attachments=g.attachments, names=g.names,
        length_stddev=g.length_stddev, angle_stddev=g.angle_stddev,
        swivels=[dataclasses.replace(sv, radius=0.0) for sv in g.swivels],
        workspace=g.workspace)
    rng = np.random.default_rng(seed)
    poses = random_poses(g, rng, N)
    rho, ang = g.inverse_kinematics(poses)
    rho = rho + g.length_stddev * rng.standard_normal(rho.shape)
    ang = ang + g.angle_stddev * rng.standard_normal(ang.shape)
    crb = cramer_rao_bound(g, poses)
    L, A = g.inverse_kinematics(poses)
    d = g.platform_points(poses) - g.anchors
    axis = g.mounts[:, :, 2]
    beta = np.degrees(np.mod(A[:, 1::2], 2 * np.pi))
    out = {'geometry': dict(
        exit_from_anchor_mm=[1e3 * float(v) for v in np.quantile(
            np.linalg.norm(g.exit_points(poses) - g.anchors, axis=-1), [0, 1])],
        length_minus_distance_mm=[1e3 * float(v) for v in np.quantile(
            L - np.linalg.norm(d, axis=-1), [0, 1])],
        wrap_deg=[float(beta.min()), float(beta.max())],
        swivel_abs_max_deg=float(np.degrees(np.abs(A[:, 0::2]).max())),
        distance_from_axis_min_m=float(np.linalg.norm(
            d - np.einsum('pnk,nk->pn', d, axis)[..., None] * axis, axis=-1).min()))}
    for key, model in (('swivel model', g), ('radius 0', point)):
        e = estimate(model, lengths=rho, angles=ang, fault_exclusion=False)
        err = pose_error(e.pose, poses)
        nees = np.einsum('ni,nij,nj->n', err, np.linalg.inv(e.covariance), err)
        out[key] = dict(summary(e.valid, err, crb, nees), chi2_mean=float(e.chi2.mean()),
                        rejected=float(np.mean(e.chi2 > integrity.chi2_threshold(
                            e.dof[0], 1e-3))))
    return out


def _monte_carlo_lines(mc, seed, N):
    s = mc['geometry']
    lines = ['', f'Swivel robot over those poses: exit point {s["exit_from_anchor_mm"][0]:.1f}-'
             f'{s["exit_from_anchor_mm"][1]:.1f} mm from the anchor, length minus |P - b| '
             f'{s["length_minus_distance_mm"][0]:.1f}-{s["length_minus_distance_mm"][1]:.1f} mm, '
             f'wrap {s["wrap_deg"][0]:.1f}-{s["wrap_deg"][1]:.1f} deg, swivel within '
             f'+-{s["swivel_abs_max_deg"]:.1f} deg, platform points at least '
             f'{s["distance_from_axis_min_m"]:.3f} m from the swivel axes.',
             '', f'Swivel robot, the Monte Carlo of test/test_swivel.py ({N} poses, seed '
             f'{seed}); the same readings with the file at radius 0:', '',
             '| model | RMS pos / bound [mm] | ratio | RMS rot / bound [deg] | ratio | NEES (6) '
             '| 95 % coverage | mean chi2 (18) | rejected (1e-3) |',
             '|---|---|---|---|---|---|---|---|---|']
    for key, a in mc.items():
        if key == 'geometry':
            continue
        lines.append(
            f'| {key} | {a["rms_position_mm"]:.3f} / {a["bound_position_mm"]:.3f} | '
            f'{a["rms_position_mm"] / a["bound_position_mm"]:.3f} | '
            f'{a["rms_rotation_deg"]:.4f} / {a["bound_rotation_deg"]:.4f} | '
            f'{a["rms_rotation_deg"] / a["bound_rotation_deg"]:.3f} | {a["nees"]:.3f} | '
            f'{100 * a["coverage95"]:.2f} % | {a["chi2_mean"]:.2f} | '
            f'{100 * a["rejected"]:.3f} % |')
    return lines


def _swivel_lines(c):
    return ['', 'Single solve, swivel pulleys against gimbals (alternating rounds, same run; '
            f'{c["poses"]} poses per robot, per pose the fastest of {c["rounds"]} rounds of '
            f'{c["calls"]} calls, median over the poses; load {c["load_average"]:.1f}):', '',
            '| robot | single estimate() [us] | kernel alone [us] |', '|---|---|---|',
            f'| {Path(GIMBAL).stem} (gimbals) | {c["gimbal_estimate_us"]:.1f} | '
            f'{c["gimbal_kernel_us"]:.1f} |',
            f'| {Path(SWIVEL).stem} (swivel pulleys) | {c["swivel_estimate_us"]:.1f} | '
            f'{c["swivel_kernel_us"]:.1f} |',
            f'| ratio swivel / gimbal | {c["ratio_estimate"]:.3f} | {c["ratio_kernel"]:.3f} |']


def main(argv=None):
    """Run the study and the timing; print (and write) the markdown report."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    ap.add_argument('--poses', type=int, default=20000)
    ap.add_argument('--rows', type=int, default=100000)
    ap.add_argument('--seed', type=int, default=2026)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--json', type=Path)
    ap.add_argument('--swivel-only', action='store_true',
                    help="only the swivel robot: test_swivel.py's Monte Carlo against radius 0, "
                         'and the single solve against the gimbal robot')
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    if args.swivel_only:
        mc = swivel_monte_carlo(args.seed, args.poses)
        c = swivel_vs_gimbal(rng)
        text = '\n'.join([f'`python bench/bench_spatial.py --swivel-only --poses {args.poses} '
                          f'--seed {args.seed}`'] + _monte_carlo_lines(mc, args.seed, args.poses)
                         + _swivel_lines(c)) + '\n'
        print(text)
        if args.out:
            args.out.write_text(text)
        if args.json:
            args.json.write_text(json.dumps({'swivel_monte_carlo': mc, 'swivel_vs_gimbal': c},
                                            indent=1) + '\n')
        return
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
    c = swivel_vs_gimbal(rng)
    lines += _swivel_lines(c)
    text = '\n'.join(lines) + '\n'
    print(text)
    if args.out:
        args.out.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(dict(results, swivel_vs_gimbal=c), indent=1) + '\n')


if __name__ == '__main__':
    main()
