#!/usr/bin/env python3
"""
Compiled 'angles' / 'three_components' / 'paper' (kernels/methods.py) beside today's numpy.

Run ``python bench/bench_methods_kernel.py [--quick] [--out FILE.md]`` from the
repository root.  Prints a markdown report (and writes it only to ``--out``).

Measured, 4-cable robot (``config/four_cable_robot.yaml``), in one run:

- Single solve: median time of one call with (n,) lengths and angles
  (``time.perf_counter``), three ways: the serial driver alone (inputs and
  outputs prepared once), the serial driver with the Python-side preparation
  an ``estimate()`` front end does for one row (masks, zeroed and wrapped
  readings, output arrays: :func:`single`), and today's numpy
  ``estimate(method=...)`` [kernel <= 100 us].
- Batch time per row at N = 100 000: the parallel driver (every core) and
  the serial one, against numpy ``estimate(method=...)``.
- Compilation: import and first call of both drivers for every method in a
  fresh process with an empty numba cache folder (cold: compiles), then in a
  second fresh process on that folder (cached: loads).
"""

import argparse
import json
import os
from pathlib import Path
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METHODS = ('angles', 'three_components', 'paper')

_FIRST_CALLS = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np
sys.path.insert(0, {root!r})
from cdpm_fk import Geometry
from cdpm_fk.core.kernels import methods
t1 = time.perf_counter()
g = Geometry.from_yaml({robot!r})
L, T = g.inverse_kinematics(np.array([[1.5, 1.0, 0.2]]))
args = (g.anchors, g.attachments, L, T, np.ones_like(L, bool), np.ones_like(T, bool),
        g.length_stddev, g.angle_stddev)
for m in {methods!r}:
    for parallel in (False, True):
        methods.solve(m, *args, parallel=parallel)
t2 = time.perf_counter()
print(json.dumps(dict(import_s=t1 - t0, first_calls_s=t2 - t1, total_s=t2 - t0)))
"""


def _median_time(fn, repeats, max_time_s=5.0):
    fn()
    times = []
    t_end = time.perf_counter() + max_time_s
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and len(times) >= 5:
            break
    return float(np.median(times))


def single(code, geometry, lengths, angles, guess=None):
    """
    One row through the serial driver from raw (n,) readings (NaN = missing).

    The Python side a thin ``estimate()`` front end needs: masks, readings
    zeroed where missing (angles wrapped), the guess, the output arrays.
    """
    from cdpm_fk.core.kernels.methods import solve_serial
    n = geometry.n
    L = np.asarray(lengths, dtype=float).reshape(1, n)
    T = np.asarray(angles, dtype=float).reshape(1, n)
    ml = np.isfinite(L) & (L > 0.0)
    ma = np.isfinite(T)
    L = np.where(ml, L, 0.0)
    T = np.where(ma, np.pi - np.mod(np.pi - np.where(ma, T, 0.0), 2.0 * np.pi), 0.0)
    if guess is None:
        g, has = np.zeros((1, 3)), np.zeros(1, dtype=np.bool_)
    else:
        g = np.asarray(guess, dtype=float).reshape(1, 3)
        has = np.isfinite(g).all(axis=1)
    pose, cov = np.empty((1, 3)), np.empty((1, 3, 3))
    valid, chi2, dof = np.empty(1, np.bool_), np.empty(1), np.empty(1, np.int64)
    used_l, used_a = np.empty((1, n), np.bool_), np.empty((1, n), np.bool_)
    solve_serial(code, geometry.anchors, geometry.attachments, L, T, ml, ma,
                 geometry.length_stddev, geometry.angle_stddev, g, has, pose, cov, valid, chi2,
                 dof, used_l, used_a)
    return pose[0], cov[0], bool(valid[0]), float(chi2[0]), int(dof[0])


def bench_single(g, rng, repeats):
    from cdpm_fk import estimate
    from cdpm_fk.core.kernels.methods import METHOD_CODES, solve_serial
    pose = np.array([1.5, 1.0, 0.2])
    L0, T0 = g.inverse_kinematics(pose)
    L1 = L0 + g.length_stddev * rng.standard_normal(g.n)
    T1 = T0 + g.angle_stddev * rng.standard_normal(g.n)
    rows = {}
    for m in METHODS:
        code = METHOD_CODES[m]
        n = g.n
        args = (code, g.anchors, g.attachments, L1[None].copy(), T1[None].copy(),
                np.ones((1, n), bool), np.ones((1, n), bool), g.length_stddev,
                g.angle_stddev, np.zeros((1, 3)), np.zeros(1, bool), np.empty((1, 3)),
                np.empty((1, 3, 3)), np.empty(1, bool), np.empty(1), np.empty(1, np.int64),
                np.empty((1, n), bool), np.empty((1, n), bool))
        t_driver = _median_time(lambda: solve_serial(*args), repeats)
        t_single = _median_time(lambda: single(code, g, L1, T1), repeats)
        t_numpy = _median_time(lambda: estimate(g, L1, T1, method=m), max(repeats // 10, 20))
        ref = estimate(g, L1, T1, method=m)
        got = single(code, g, L1, T1)
        assert got[2] == ref.valid and np.allclose(got[0], ref.pose, atol=1e-9)
        rows[m] = dict(driver_us=1e6 * t_driver, single_us=1e6 * t_single,
                       numpy_us=1e6 * t_numpy, speedup=t_numpy / t_single)
    return rows


def bench_batch(g, rng, N):
    from cdpm_fk import estimate
    from cdpm_fk.core import estimators
    from cdpm_fk.core.kernels import methods
    (x0, x1), (y0, y1) = g.workspace
    poses = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                             rng.uniform(-np.pi, np.pi, N)])
    L, T = g.inverse_kinematics(poses)
    L += g.length_stddev * rng.standard_normal(L.shape)
    T += g.angle_stddev * rng.standard_normal(T.shape)
    _, Lp, Tp, ml, ma, sl, st, _ = estimators._prepare(g, L, T, None, None, None)
    rows = {}
    for m in METHODS:
        kw = dict(method=m)
        t_par = _median_time(lambda: methods.solve(m, g.anchors, g.attachments, Lp, Tp, ml, ma,
                                                   sl, st, parallel=True), 5)
        t_ser = _median_time(lambda: methods.solve(m, g.anchors, g.attachments, Lp, Tp, ml, ma,
                                                   sl, st, parallel=False), 3)
        t0 = time.perf_counter()
        estimate(g, L, T, **kw)
        t_np = time.perf_counter() - t0
        rows[m] = dict(parallel_us=1e6 * t_par / N, serial_us=1e6 * t_ser / N,
                       numpy_us=1e6 * t_np / N, speedup=t_np / t_par)
    return rows


def bench_compile(robot):
    """Cold (empty cache folder) and cached first-call times in two fresh processes."""
    code = _FIRST_CALLS.format(root=str(ROOT), robot=str(robot), methods=METHODS)
    out = {}
    with tempfile.TemporaryDirectory(prefix='cdpm_numba_') as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ('cold', 'cached'):
            res = subprocess.run([sys.executable, '-c', code], env=env, check=True,
                                 capture_output=True, text=True)
            out[label] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def report(single_rows, batch_rows, N, compile_times):
    import numba
    lines = ['# Compiled non-fusion methods (kernels/methods.py) vs numpy estimate()', '',
             f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
             f'numpy {np.__version__}, numba {numba.__version__}, '
             f'{numba.config.NUMBA_NUM_THREADS} numba threads; 4-cable robot.', '',
             '## Single solve [us] (median)', '',
             '| method | driver only | driver + Python prep | numpy estimate() | speed-up |',
             '|---|---|---|---|---|']
    for m, r in single_rows.items():
        lines.append(f"| {m} | {r['driver_us']:.1f} | {r['single_us']:.1f} | "
                     f"{r['numpy_us']:.0f} | {r['speedup']:.0f}x |")
    lines += ['', f'## Batch, N = {N}: time per row [us]', '',
              '| method | parallel driver | serial driver | numpy estimate() | speed-up |',
              '|---|---|---|---|---|']
    for m, r in batch_rows.items():
        lines.append(f"| {m} | {r['parallel_us']:.3f} | {r['serial_us']:.3f} | "
                     f"{r['numpy_us']:.2f} | {r['speedup']:.0f}x |")
    lines += ['', '## Compilation (fresh processes, import + first call of both drivers for '
              'the three methods) [s]', '', '| | import | first calls | total |',
              '|---|---|---|---|']
    for label, r in compile_times.items():
        lines.append(f"| {label} | {r['import_s']:.2f} | {r['first_calls_s']:.2f} | "
                     f"{r['total_s']:.2f} |")
    return '\n'.join(lines) + '\n'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='fewer repeats, N = 20000')
    parser.add_argument('--out', type=Path, help='write the markdown report (and a JSON) here')
    args = parser.parse_args(argv)
    import cdpm_fk.core.kernels  # noqa: F401  (cache folder first)
    from cdpm_fk import Geometry
    robot = ROOT / 'config' / 'four_cable_robot.yaml'
    g = Geometry.from_yaml(robot)
    rng = np.random.default_rng(0)
    N = 20000 if args.quick else 100000
    compile_times = bench_compile(robot)
    single_rows = bench_single(g, rng, 200 if args.quick else 2000)
    batch_rows = bench_batch(g, rng, N)
    text = report(single_rows, batch_rows, N, compile_times)
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix('.json').write_text(json.dumps(dict(
            single=single_rows, batch=batch_rows, N=N, compile=compile_times), indent=1))


if __name__ == '__main__':
    main()
