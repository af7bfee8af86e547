#!/usr/bin/env python3
"""
Benchmark of the lengths-only kernels against the numpy code they replace.

Run ``python bench/bench_lengths_kernel.py [--rows N] [--ref-rows M] [--out FILE]``
from the repository root.  Prints a markdown report (written to ``--out`` only
when given).  Measured on the 4-cable robot (``config/four_cable_robot.yaml``),
noisy lengths (1 sigma), no angles:

- ``solve_lengths`` single call, with and without the previous pose as guess:
  median of many calls, kernel and numpy (the numpy ``cdpm_fk/core/lengths.py``
  of the commit before the kernels, read from git);
- ``estimate(method='lengths')`` single call (the kernel);
- batch per row at ``--rows`` (default 100000) for the kernel and ``--ref-rows``
  (default 20000) for numpy;
- the lengths-only profile growth, one row: kernel and
  ``estimators._profile_inflation`` (while it exists);
- compile time of the kernels in a fresh process with an empty cache, and the
  load time of the cached code in a second fresh process.
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
import types

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

NUMPY_COMMIT = 'aadbb24'            # the last commit with the numpy lengths.py

_COMPILE_SNIPPET = r'''
import sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
import numpy as np
import cdpm_fk.core.kernels
from cdpm_fk.core.kernels import lengths as kl, profile as kp
from cdpm_fk.core.geometry import Geometry
t1 = time.perf_counter()
g = Geometry.from_yaml({root!r} + '/config/four_cable_robot.yaml')
x = np.array([[1.5, 1.0, 0.1]])
rho = g.inverse_kinematics(x)[0]
N = 1
args = (g.anchors, g.attachments, rho, np.ones((N, 4), bool), g.length_stddev, x.copy(),
        np.ones(N, bool), np.zeros(N, bool), np.array(g.workspace, float).reshape(4))
for run in (kl.solve_lengths_rows, kl.solve_lengths_batch):
    run(*args, np.empty((N, 3)), np.empty(N, bool))
for run in (kl.modes3_rows, kl.modes3_batch):
    run(g.anchors[:3].copy(), g.attachments[:3].copy(), rho[:, :3].copy(), np.empty((N, 6, 3)),
        np.empty(N, np.int64))
cov = np.diag([1e-5, 1e-5, 1e-3])[None]
wl = np.full((N, 4), 200.0)
for run in (kp.profile_growth_rows, kp.profile_growth_batch):
    run(g.anchors, g.attachments, x, cov, rho, wl, np.zeros(N), np.empty((N, 3, 3)))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
'''


def numpy_reference():
    """Load the numpy lengths module of ``NUMPY_COMMIT`` (None outside a git checkout)."""
    try:
        src = subprocess.run(['git', '-C', str(ROOT), 'show',
                              f'{NUMPY_COMMIT}:cdpm_fk/core/lengths.py'],
                             capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    mod = types.ModuleType('numpy_lengths_reference')
    mod.__dict__['__package__'] = 'cdpm_fk.core'
    exec(compile(src, 'numpy_lengths_reference', 'exec'), mod.__dict__)
    return mod


def per_call_us(fn, repeat):
    """Median over ``repeat`` calls [us] (after a warm-up call)."""
    fn()
    times = np.empty(repeat)
    for k in range(repeat):
        t0 = time.perf_counter()
        fn()
        times[k] = time.perf_counter() - t0
    return 1e6 * float(np.median(times))


def compile_times():
    """Seconds (import, compile-or-load) in a cold and then a cached fresh process."""
    out = []
    with tempfile.TemporaryDirectory(prefix='cdpm_numba_') as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):
            res = subprocess.run([sys.executable, '-c', _COMPILE_SNIPPET.format(root=str(ROOT))],
                                 env=env, capture_output=True, text=True, check=True)
            out.append(tuple(float(v) for v in res.stdout.split()))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rows', type=int, default=100000)
    parser.add_argument('--ref-rows', type=int, default=20000)
    parser.add_argument('--repeat', type=int, default=300)
    parser.add_argument('--out', type=Path, default=None)
    a = parser.parse_args()

    from cdpm_fk import estimate, Geometry
    from cdpm_fk.core.lengths import solve_lengths
    from cdpm_fk.core.kernels import profile as kprof
    g = Geometry.from_yaml(ROOT / 'config' / 'four_cable_robot.yaml')
    ref = numpy_reference()
    rng = np.random.default_rng(7)
    (x0, x1), (y0, y1) = g.workspace

    def problem(N):
        X = np.column_stack([rng.uniform(x0, x1, N), rng.uniform(y0, y1, N),
                             rng.uniform(-0.5, 0.5, N)])
        return X, g.inverse_kinematics(X)[0] + g.length_stddev * rng.standard_normal((N, 4))

    X, rho = problem(64)
    sl = g.length_stddev
    nan = np.full(4, np.nan)
    lines = ['# Lengths-only kernels: speed', '',
             f'4-cable robot, noisy lengths, numpy reference = `{NUMPY_COMMIT}`. '
             f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the start.', '',
             '| figure | kernel | numpy |', '|---|---|---|']

    def row(label, kernel, numpy_fn, unit='us'):
        k = kernel()
        r = numpy_fn() if (numpy_fn is not None and ref is not None) else None
        lines.append(f'| {label} | {k:.1f} {unit} | '
                     + ('-' if r is None else f'{r:.1f} {unit}') + ' |')
        print(lines[-1], flush=True)

    it = iter(range(10 ** 9))

    def pick():
        return next(it) % X.shape[0]

    row('`solve_lengths` single, no guess',
        lambda: per_call_us(lambda: solve_lengths(g, rho[pick()], length_stddev=sl), a.repeat),
        lambda: per_call_us(lambda: ref.solve_lengths(g, rho[pick()], length_stddev=sl),
                            a.repeat // 10))
    row('`solve_lengths` single, previous pose as guess',
        lambda: per_call_us(lambda: solve_lengths(g, rho[(k := pick())], length_stddev=sl,
                                                  initial_guess=X[k]), a.repeat),
        lambda: per_call_us(lambda: ref.solve_lengths(g, rho[(k := pick())], length_stddev=sl,
                                                      initial_guess=X[k]), a.repeat // 10))
    row("`estimate(method='lengths')` single, no guess",
        lambda: per_call_us(lambda: estimate(g, rho[pick()], nan, method='lengths'),
                            a.repeat), None)
    row("`estimate(method='lengths')` single, guess",
        lambda: per_call_us(lambda: estimate(g, rho[(k := pick())], nan, method='lengths',
                                             initial_guess=X[k]), a.repeat), None)

    def batch_per_row(fn, N, guess, clock):
        Xb, rb = problem(N)
        t0 = clock()
        fn(g, rb, length_stddev=sl, initial_guess=Xb if guess else None)
        return 1e6 * (clock() - t0) / N

    solve_lengths(g, rho, length_stddev=sl)
    for guess in (False, True):
        for clock, what in ((time.perf_counter, 'wall'), (time.process_time, 'CPU, all threads')):
            row(f'`solve_lengths` batch per row, {"guess" if guess else "no guess"}, {what} '
                f'(kernel N = {a.rows}, numpy N = {a.ref_rows})',
                lambda: batch_per_row(solve_lengths, a.rows, guess, clock),
                lambda: batch_per_row(ref.solve_lengths, a.ref_rows, guess, clock))

    # profile growth, one row
    from cdpm_fk.core import estimators
    x, ok = solve_lengths(g, rho, length_stddev=sl, initial_guess=X)
    wl = np.full((64, 4), 1.0 / sl)
    Jw = g.measurement_jacobians(x)[0] * wl[..., None]
    cov = np.linalg.inv(np.einsum('nki,nkj->nij', Jw, Jw))
    chi2 = np.sum(((rho - g.inverse_kinematics(x)[0]) * wl) ** 2, axis=1)
    out = np.empty((3, 3))

    def kernel_profile():
        k = pick()
        kprof.profile_growth_row(g.anchors, g.attachments, x[k], cov[k], rho[k], wl[k],
                                 chi2[k], out)

    def numpy_profile():
        k = pick()
        with np.errstate(all='ignore'):
            estimators._profile_inflation(g, x[k:k + 1], cov[k:k + 1], rho[k:k + 1],
                                          wl[k:k + 1], chi2[k:k + 1])

    has_np = hasattr(estimators, '_profile_inflation')
    k_us = per_call_us(kernel_profile, a.repeat)
    n_us = per_call_us(numpy_profile, a.repeat // 10) if has_np else None
    lines.append(f'| profile growth, one row | {k_us:.1f} us | '
                 + ('-' if n_us is None else f'{n_us:.1f} us') + ' |')
    print(lines[-1], flush=True)

    (imp0, cold), (imp1, warm) = compile_times()
    lines += ['', '| kernels (lengths + profile, serial and prange drivers) | seconds |',
              '|---|---|',
              f'| cold: compile in a fresh process, empty cache | {cold:.2f} |',
              f'| cached: load in a second fresh process | {warm:.2f} |',
              f'| (import of numpy + numba + the modules: cold / cached) '
              f'| {imp0:.2f} / {imp1:.2f} |']
    print('\n'.join(lines[-5:]))
    if a.out is not None:
        a.out.write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
