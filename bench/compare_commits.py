#!/usr/bin/env python3
"""
Core speed of this tree beside another commit, measured side by side in one run.

Run ``python bench/compare_commits.py REV [--rounds 3] [--out FILE]`` from the
repository root.  REV is checked out into a temporary git worktree; each round
runs the measurement once in a child process per tree (alternating, so drift of
the machine's speed hits both), and the table gives the best of the rounds for
each figure and the ratio old / new.  Timings on this VM drift by up to ~1.5x
within minutes: only the ratios of one run compare.

Figures (``estimate`` calls, seeded, random poses over the workspace and random
orientations, the robots' own noise, the truth as ``initial_guess`` where noted):

- ``batch``: 4-cable robot, one call of N = 100 000 rows, us per row;
- ``single``: 4-cable robot, one measurement set solved 300 times, us per call;
- ``random``: 4-cable robot, 2000 different measurement sets, us per call;
- ``node pattern``: default (3-cable) robot with the guess, 2000 sets;
- ``stuck angle`` / ``slack cable``: a 10 deg angle or 10 cm length fault on every
  set (single-fault exclusion runs), with the guess, 300 sets;
- ``missing length``: one length joint NaN, 4-cable robot, with the guess;
- ``lengths only``: every angle NaN (the angle topic silent), 4-cable robot, with
  the guess, 300 sets; the library default ``guess_margin=0`` (the assembly modes of
  every length triple are searched) and the nodes' ``guess_margin=9`` (the fit from
  the guess is kept where it passes the test);
- the paper's methods ``'lengths'``, ``'angles'``, ``'three_components'``, ``'paper'``:
  300 random sets each, single calls;
- ``scipy trf``: ``scipy.optimize.least_squares`` on the ``single`` problem, analytic
  Jacobian, started at the truth (the same in both trees: the ratio to this tree's
  single fusion call is printed below the table).

``--spatial``: the spatial (6-DOF) ``'fusion'`` instead, for each 8-cable example robot
(``spatial_frame_8``, ``spatial_crane_8``, ``spatial_swivel_8``; seeded random poses
and the robot's noise): a single ``estimate()`` call and the kernel alone
(``fuse_serial`` of one row), per pose the best of 7 loops of 300 calls, the median
over 5 poses [us]; a batch of N = 100 000 rows, wall time and CPU time (every thread,
``time.process_time``) per row [us].
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

FIGURES = (('batch_us', 'batch, 4 cables, N = 100 000 [us/row]'),
           ('single_us', 'single, 4 cables, one set x 300 [us]'),
           ('random_us', 'single, 4 cables, 2000 random sets [us]'),
           ('node_pattern_us', 'node pattern, 3 cables, guess [us]'),
           ('stuck_angle_3_us', 'stuck angle (10 deg), 3 cables [us]'),
           ('stuck_angle_4_us', 'stuck angle (10 deg), 4 cables [us]'),
           ('slack_4_us', 'slack cable (10 cm), 4 cables [us]'),
           ('missing_length_4_us', 'missing length joint, 4 cables [us]'),
           ('lengths_only_4_us', 'lengths only, 4 cables, guess [us]'),
           ('lengths_only_4_node_us', 'lengths only, 4 cables, guess, guess_margin 9 (the '
            "nodes' call) [us]"),
           ('method_lengths_us', "'lengths' single, 4 cables [us]"),
           ('method_angles_us', "'angles' single, 4 cables [us]"),
           ('method_three_components_us', "'three_components' single, 4 cables [us]"),
           ('method_paper_us', "'paper' single, 4 cables [us]"),
           ('scipy_trf_us', 'scipy trf, same problem as single, from the truth [us]'))


def measure(config_dir):
    """Run every figure once in this process (the tree on ``sys.path``); return a dict."""
    import time

    import numpy as np

    from cdpm_fk import estimate, Geometry, wrap_angle
    g4 = Geometry.from_yaml(Path(config_dir) / 'four_cable_robot.yaml')
    g3 = Geometry.from_yaml(Path(config_dir) / 'default_robot.yaml')
    rng = np.random.default_rng(7)

    def noisy(g, poses):
        rho, th = g.inverse_kinematics(poses)
        return (rho + g.length_stddev * rng.standard_normal(rho.shape),
                wrap_angle(th + g.angle_stddev * rng.standard_normal(rho.shape)))

    def poses(g, N):
        return np.column_stack([rng.uniform(*g.workspace[0], N),
                                rng.uniform(*g.workspace[1], N),
                                rng.uniform(-np.pi, np.pi, N)])

    def per_call(g, Ls, Ts, guesses=None, reps=3, **kw):
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            for k in range(len(Ls)):
                estimate(g, Ls[k], Ts[k], initial_guess=None if guesses is None else guesses[k],
                         **kw)
            best = min(best, (time.perf_counter() - t0) / len(Ls))
        return 1e6 * best

    out = {}
    L, T = noisy(g4, poses(g4, 100000))
    estimate(g4, L[:1000], T[:1000])                       # warm-up (tables, caches)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        estimate(g4, L, T)
        best = min(best, time.perf_counter() - t0)
    out['batch_us'] = 1e6 * best / len(L)
    L1, T1 = noisy(g4, np.array([np.mean(g4.workspace[0]), np.mean(g4.workspace[1]), 0.2]))
    out['single_us'] = per_call(g4, [L1] * 300, [T1] * 300, reps=5)
    L, T = noisy(g4, poses(g4, 2000))
    out['random_us'] = per_call(g4, L, T)
    P = poses(g3, 2000)
    L, T = noisy(g3, P)
    out['node_pattern_us'] = per_call(g3, L, T, P)
    Tf = T[:300].copy()
    Tf[:, 0] += np.radians(10.0)
    out['stuck_angle_3_us'] = per_call(g3, L[:300], Tf, P[:300])
    P = poses(g4, 300)
    L, T = noisy(g4, P)
    Tf = T.copy()
    Tf[:, 2] += np.radians(10.0)
    out['stuck_angle_4_us'] = per_call(g4, L, Tf, P)
    Lf = L.copy()
    Lf[:, 1] += 0.1
    out['slack_4_us'] = per_call(g4, Lf, T, P)
    Lf = L.copy()
    Lf[:, 0] = np.nan
    out['missing_length_4_us'] = per_call(g4, Lf, T, P)
    out['lengths_only_4_us'] = per_call(g4, L, np.full_like(T, np.nan), P)
    try:                                 # a tree before guess_margin: not measured (NaN)
        out['lengths_only_4_node_us'] = per_call(g4, L, np.full_like(T, np.nan), P,
                                                 guess_margin=9.0)
    except TypeError:
        out['lengths_only_4_node_us'] = float('nan')
    L, T = noisy(g4, poses(g4, 300))
    for method in ('lengths', 'angles', 'three_components', 'paper'):
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for k in range(len(L)):
                estimate(g4, L[k], T[k], method=method)
            best = min(best, (time.perf_counter() - t0) / len(L))
        out[f'method_{method}_us'] = 1e6 * best
    out['scipy_trf_us'] = _scipy_trf_us(g4, L1, T1, np.array(
        [np.mean(g4.workspace[0]), np.mean(g4.workspace[1]), 0.2]))
    return out


SPATIAL_ROBOTS = ('spatial_frame_8', 'spatial_crane_8', 'spatial_swivel_8')
SPATIAL_FIGURES = tuple(
    (f'{r}_{k}', f'{r}: {label}') for r in SPATIAL_ROBOTS
    for k, label in (('estimate_us', 'single estimate() [us]'),
                     ('kernel_us', 'kernel alone, one row [us]'),
                     ('batch_us', 'batch N = 100 000, wall [us/row]'),
                     ('batch_cpu_us', 'batch N = 100 000, CPU [us/row]')))


def measure_spatial(config_dir):
    """Run the spatial figures once in this process (the tree on ``sys.path``); return a dict."""
    import time

    import numpy as np

    from cdpm_fk import estimate, Geometry
    from cdpm_fk.core import spatial_estimators as se
    from cdpm_fk.core.kernels import spatial as ks
    from cdpm_fk.tools.spatial_study import random_poses

    def best_us(fn, calls=300, rounds=7):
        best = np.inf
        for _ in range(rounds):
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            best = min(best, (time.perf_counter() - t0) / calls)
        return 1e6 * best

    out = {}
    for name in SPATIAL_ROBOTS:
        g = Geometry.from_yaml(Path(config_dir) / f'{name}.yaml')
        rng = np.random.default_rng(5)
        P = random_poses(g, rng, 100000)
        R, A = g.inverse_kinematics(P)
        R = R + g.length_stddev * rng.standard_normal(R.shape)
        A = A + g.angle_stddev * rng.standard_normal(A.shape)
        C = se._constants(g.n, True, 1e-3)
        G, W = se._table(g, None, None), se._workspace(g)
        single, kernel = [], []
        for k in range(5):
            estimate(g, lengths=R[k], angles=A[k])
            Z = np.full((1, 3 * g.n + 7), np.nan)
            Z[0, :g.n], Z[0, g.n:3 * g.n] = R[k], A[k]
            o = np.empty((1, ks.out_columns(g.n)))
            single.append(best_us(lambda: estimate(g, lengths=R[k], angles=A[k])))
            kernel.append(best_us(lambda: ks.fuse_serial(G, W, Z, C, o)))
        out[f'{name}_estimate_us'] = float(np.median(single))
        out[f'{name}_kernel_us'] = float(np.median(kernel))
        estimate(g, lengths=R[:1000], angles=A[:1000])
        t0, c0 = time.perf_counter(), time.process_time()
        estimate(g, lengths=R, angles=A)
        out[f'{name}_batch_us'] = 1e6 * (time.perf_counter() - t0) / len(R)
        out[f'{name}_batch_cpu_us'] = 1e6 * (time.process_time() - c0) / len(R)
    return out


def _scipy_trf_us(g, L, T, x0, reps=200):
    """Seconds [us] of ``scipy.optimize.least_squares`` (trf, analytic Jacobian) per solve."""
    import time

    import numpy as np
    from scipy.optimize import least_squares
    b, p = np.asarray(g.anchors), np.asarray(g.attachments)
    sl, st = np.asarray(g.length_stddev), np.asarray(g.angle_stddev)

    def fun(x):
        c, s = np.cos(x[2]), np.sin(x[2])
        q = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
        d = x[:2] + q - b
        rho = np.hypot(d[:, 0], d[:, 1])
        th = np.arctan2(d[:, 1], d[:, 0])
        return np.concatenate([(L - rho) / sl, np.angle(np.exp(1j * (T - th))) / st])

    def jac(x):
        c, s = np.cos(x[2]), np.sin(x[2])
        q = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
        d = x[:2] + q - b
        rho = np.hypot(d[:, 0], d[:, 1])
        u = d / rho[:, None]
        eq = np.column_stack([-q[:, 1], q[:, 0]])                   # d q / d phi
        Jr = -np.column_stack([u, (u * eq).sum(1)]) / sl[:, None]
        up = np.column_stack([-u[:, 1], u[:, 0]])
        Jt = -np.column_stack([up, (up * eq).sum(1)]) / (rho * st)[:, None]
        return np.vstack([Jr, Jt])

    least_squares(fun, x0, jac=jac, method='trf')
    t0 = time.perf_counter()
    for _ in range(reps):
        least_squares(fun, x0, jac=jac, method='trf')
    return 1e6 * (time.perf_counter() - t0) / reps


def _run(tree, spatial=False):
    fn = 'measure_spatial' if spatial else 'measure'
    code = (f'import sys, json; sys.path.insert(0, {str(tree)!r}); '
            f'sys.path.insert(0, {str(ROOT / "bench")!r}); import compare_commits as c; '
            f'print(json.dumps(c.{fn}({str(ROOT / "config")!r})))')
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE='1')
    res = subprocess.run([sys.executable, '-c', code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('rev', help='the other commit (e.g. a tag or a hash)')
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--out', default=None, help='also write the markdown table here')
    ap.add_argument('--spatial', action='store_true',
                    help="the spatial 'fusion' figures (8-cable robots) instead")
    args = ap.parse_args(argv)
    rev = subprocess.run(['git', 'rev-parse', '--short', args.rev], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        old_tree = Path(tmp) / 'old'
        subprocess.run(['git', 'worktree', 'add', '--detach', '-q', str(old_tree), rev],
                       cwd=ROOT, check=True)
        try:
            old, new = [], []
            if args.spatial:          # compile (or load) each tree's kernels before timing
                for tree in (old_tree, ROOT):
                    subprocess.run([sys.executable, '-c', 'from cdpm_fk.core import kernels; '
                                    "kernels.warmup(('spatial',))"], cwd=tree, check=True,
                                   capture_output=True)
            for _ in range(args.rounds):
                old.append(_run(old_tree, args.spatial))
                new.append(_run(ROOT, args.spatial))
        finally:
            subprocess.run(['git', 'worktree', 'remove', '--force', str(old_tree)], cwd=ROOT,
                           check=False)
    lines = [f'Command: `python bench/compare_commits.py {args.rev} --rounds {args.rounds}'
             + (' --spatial' if args.spatial else '')
             + (f' --out {args.out}' if args.out else '') + '` '
             f'({rev} beside the working tree at {head}; best of {args.rounds} alternating '
             'rounds; load average ' + ' / '.join(f'{v:.1f}' for v in os.getloadavg())
             + ')', '', f'| figure | {rev} | this tree | ratio |', '|---|---|---|---|']
    if args.spatial:
        for key, label in SPATIAL_FIGURES:
            a, b = min(r[key] for r in old), min(r[key] for r in new)
            lines.append(f'| {label} | {a:.2f} | {b:.2f} | {a / b:.2f}x |')
        _emit(lines, args.out)
        return
    scipy_new = min(r['scipy_trf_us'] for r in new)
    for key, label in FIGURES:
        a, b = min(r[key] for r in old), min(r[key] for r in new)
        old_s, ratio = (f'{a:.2f}', f'{a / b:.2f}x') if a == a else ('-', '-')   # NaN: none
        lines.append(f'| {label} | {old_s} | {b:.2f} | {ratio} |')
    single_new = min(r['single_us'] for r in new)
    lines += ['', f'scipy trf / this tree\'s single fusion call: {scipy_new / single_new:.0f}x '
              '(the same 4-cable problem; scipy started at the truth).']
    _emit(lines, args.out)


def _emit(lines, out):
    md = '\n'.join(lines)
    print(md)
    if out:
        Path(out).write_text(md + '\n')


if __name__ == '__main__':
    main()
