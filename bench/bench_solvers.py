#!/usr/bin/env python3
"""
Solver benchmark: speed per method, 'fusion' beside scipy, accuracy vs the bound, memory.

Run ``python bench/bench_solvers.py [--quick] [--out docs/bench_solvers.md]`` from the
repository root (``make bench`` runs it through ``bench/run_all.py``).  Prints a
markdown report and writes it to ``--out`` (and a JSON beside it).

Measured (issue 3 targets in brackets):

- Single-solve time of every method on the 4-cable robot
  (``config/four_cable_robot.yaml``): median of many ``estimate`` calls with one
  (n,) measurement, ``time.perf_counter`` [fusion <= 30 us].
- Batch time per solve at N = 1000 and N = 100000 [fusion <= 3 us at 100000].
- ``scipy.optimize.least_squares`` on the same maximum-likelihood problem
  (whitened length residuals, wrapped whitened angle residuals, analytic
  Jacobian, the same start as the fusion: the exact propagation-of-variance
  weighted loop-closure minimiser), in the same run; ratio of times
  [fusion >= 20x faster].
- Accuracy: 'fusion' (and 'paper') RMS position / orientation error over the
  Cramer-Rao bound for n = 3..8 cables (anchors on a circle), orientations
  -180..180 deg, paper noise 1.5 cm / 1.15 deg [fusion within 3 %].
- Memory: ``tracemalloc`` peak of one fusion batch.
"""

import argparse
import json
import os
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdpm_fk import cramer_rao_bound, estimate, Geometry, METHODS, wrap_angle  # noqa: E402
from cdpm_fk.core.kernels.loop_closure import (minimise_on_circle,  # noqa: E402
                                               pose_from_v, reduce_weighted)

PAPER_LENGTH_STDDEV_M = 0.015
PAPER_ANGLE_STDDEV_RAD = np.deg2rad(1.15)


# -------------------------------------------------------------------- machine
def machine_details():
    """CPU model, core count, Python / numpy / scipy versions and BLAS threads env."""
    cpu = platform.processor() or 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import scipy
    env = {k: os.environ.get(k, '(unset)') for k in
           ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')}
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float('nan')
    return {'cpu': cpu, 'logical_cpus': os.cpu_count(),
            'affinity_cpus': len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity')
            else None, 'loadavg_1min': load,
            'python': platform.python_version(), 'numpy': np.__version__,
            'scipy': scipy.__version__, 'platform': platform.platform(), 'env': env}


# ------------------------------------------------------------------- timing
def _median_time(fn, *, repeats, min_time_s=0.0, max_time_s=5.0):
    """Median wall time of ``fn()`` over ``repeats`` calls (fewer if ``max_time_s`` runs out)."""
    fn()                                                   # warm-up
    times = []
    t_end = time.perf_counter() + max_time_s
    while len(times) < repeats or sum(times) < min_time_s:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() > t_end and len(times) >= 3:
            break
    return float(np.median(times)), len(times)


def noisy(geometry, pose, N, rng, *, length_stddev=None, angle_stddev=None):
    """Noisy lengths and angles at poses, shape (N, n) each (or (n,) for N = None)."""
    sl = geometry.length_stddev if length_stddev is None else length_stddev
    st = geometry.angle_stddev if angle_stddev is None else angle_stddev
    rho, theta = geometry.inverse_kinematics(pose)
    shape = rho.shape if N is None else (N,) + rho.shape[-1:]
    return (rho + sl * rng.standard_normal(shape),
            wrap_angle(theta + st * rng.standard_normal(shape)))


def loop_closure_start(geometry, L, T, sl, st):
    """
    Start the fusion does: exact minimiser of the propagation-of-variance loop closure.

    Parameters
    ----------
    geometry : Geometry
        The robot.
    L, T : ndarray, shape (N, n)
        Lengths [m] and angles [rad], all present.
    sl, st : ndarray, shape (n,)
        Standard deviations [m], [rad].

    Returns
    -------
    ndarray, shape (N, 3)

    """
    a_along = np.broadcast_to(1.0 / sl ** 2, L.shape)      # Sigma_i = s^2 u u' + ...
    a_perp = 1.0 / (L * st) ** 2                           # ... rho^2 s_theta^2 up up'
    out = np.empty((L.shape[0], 3))
    for k in range(L.shape[0]):                            # (one compiled call a row)
        red = reduce_weighted(geometry.anchors, geometry.attachments, L[k], np.cos(T[k]),
                              np.sin(T[k]), a_along[k], a_perp[k])
        v = minimise_on_circle(*red[2:7])                  # global minimiser first
        out[k] = pose_from_v(*red[8:17], v[0], v[1])
    return out


def scipy_ml(geometry, L, T, sl, st, x0, *, method='trf', jac=True):
    """
    Solve the same ML problem with ``scipy.optimize.least_squares`` (single).

    Residuals ``[(L - rho(x)) / sl, wrap(T - theta(x)) / st]``; Jacobian analytic
    (from :meth:`Geometry.measurement_model`) when ``jac`` else 2-point.
    """
    from scipy.optimize import least_squares
    wl, wa = 1.0 / sl, 1.0 / st

    def fun(x):
        rho, theta = geometry.inverse_kinematics(x)
        return np.concatenate([(L - rho) * wl, wrap_angle(T - theta) * wa])

    def jacobian(x):
        _, _, J_rho, J_theta = geometry.measurement_model(x)
        return -np.concatenate([J_rho * wl[:, None], J_theta * wa[:, None]])

    return least_squares(fun, x0, jac=jacobian if jac else '2-point', method=method,
                         x_scale='jac')


def bench_speed(geometry, rng, *, quick):
    """Single and batch times per method, and fusion vs scipy."""
    pose = np.array([np.mean(geometry.workspace[0]), np.mean(geometry.workspace[1]), 0.2])
    sl, st = np.asarray(geometry.length_stddev), np.asarray(geometry.angle_stddev)
    L1, T1 = noisy(geometry, pose, None, rng)
    res = {'pose': pose, 'single_us': {}, 'single_repeats': {}, 'batch_us': {}}
    reps = 50 if quick else 300
    for m in METHODS:
        t, k = _median_time(lambda: estimate(geometry, lengths=L1, angles=T1, method=m),
                            repeats=reps, max_time_s=1.0 if quick else 3.0)
        res['single_us'][m], res['single_repeats'][m] = 1e6 * t, k
    sizes = (1000, 10000) if quick else (1000, 100000)
    res['batch_sizes'] = sizes
    for N in sizes:
        poses = np.column_stack([rng.uniform(*geometry.workspace[0], N),
                                 rng.uniform(*geometry.workspace[1], N),
                                 rng.uniform(-np.pi, np.pi, N)])
        L, T = noisy(geometry, poses, N, rng)
        for m in METHODS:
            with np.errstate(all='ignore'):
                t, _ = _median_time(lambda: estimate(geometry, lengths=L, angles=T, method=m),
                                    repeats=3 if N <= 1000 else 1, max_time_s=2.0)
            res['batch_us'][f'{m}@{N}'] = 1e6 * t / N
    # fusion vs scipy on the same problem, same start, same measurements
    K = 20 if quick else 100
    poses = np.column_stack([rng.uniform(*geometry.workspace[0], K),
                             rng.uniform(*geometry.workspace[1], K),
                             rng.uniform(-np.pi, np.pi, K)])
    L, T = noisy(geometry, poses, K, rng)
    x0 = loop_closure_start(geometry, L, T, sl, st)
    t_fusion, t_start, t_scipy, t_lm, t_2pt, dx, nfev = [], [], [], [], [], [], []
    for k in range(K):
        tf, _ = _median_time(lambda: estimate(geometry, lengths=L[k], angles=T[k]),
                             repeats=5)
        ts, _ = _median_time(lambda: loop_closure_start(geometry, L[k:k + 1], T[k:k + 1],
                                                        sl, st), repeats=5)
        tq, _ = _median_time(lambda: scipy_ml(geometry, L[k], T[k], sl, st, x0[k]), repeats=5)
        tl, _ = _median_time(lambda: scipy_ml(geometry, L[k], T[k], sl, st, x0[k],
                                              method='lm'), repeats=5)
        t2, _ = _median_time(lambda: scipy_ml(geometry, L[k], T[k], sl, st, x0[k],
                                              jac=False), repeats=3)
        sol = scipy_ml(geometry, L[k], T[k], sl, st, x0[k])
        ours = estimate(geometry, lengths=L[k], angles=T[k], fault_exclusion=False).pose
        d = ours - sol.x
        d[2] = wrap_angle(d[2])
        t_fusion.append(tf)
        t_start.append(ts)
        t_scipy.append(tq)
        t_lm.append(tl)
        t_2pt.append(t2)
        dx.append(np.max(np.abs(d)))
        nfev.append(sol.nfev)
    med = {k: 1e6 * float(np.median(v)) for k, v in (
        ('fusion', t_fusion), ('start', t_start), ('scipy_trf', t_scipy), ('scipy_lm', t_lm),
        ('scipy_trf_2point', t_2pt))}
    res['vs_scipy'] = {
        'problems': K, 'median_us': med,
        'ratio_trf': med['scipy_trf'] / med['fusion'],
        'ratio_trf_with_start': (med['scipy_trf'] + med['start']) / med['fusion'],
        'ratio_lm': med['scipy_lm'] / med['fusion'],
        'ratio_trf_2point': med['scipy_trf_2point'] / med['fusion'],
        'ratio_batch100k_vs_trf': (med['scipy_trf'] / res['batch_us'][f'fusion@{sizes[-1]}']),
        'max_pose_difference': float(np.max(dx)), 'scipy_median_nfev': float(np.median(nfev))}
    return res


# ------------------------------------------------------------------ accuracy
def circle_robot(n, *, radius_m=2.0, platform_radius_m=0.25):
    """
    Build an n-cable robot: anchors on a circle, attachments on a smaller one, offset.

    Parameters
    ----------
    n : int
        Number of cables, >= 3.
    radius_m, platform_radius_m : float
        Radii of the anchor and attachment circles [m].

    Returns
    -------
    Geometry
        With the paper's noise and a workspace of +-0.35 radius around the centre.

    """
    a = 2 * np.pi * np.arange(n) / n + np.pi / 2
    b = 2 * np.pi * np.arange(n) / n + np.pi / 2 + np.pi / n
    w = 0.35 * radius_m
    return Geometry(anchors=radius_m * np.column_stack([np.cos(a), np.sin(a)]),
                    attachments=platform_radius_m * np.column_stack([np.cos(b), np.sin(b)]),
                    length_stddev=PAPER_LENGTH_STDDEV_M, angle_stddev=PAPER_ANGLE_STDDEV_RAD,
                    workspace=((-w, w), (-w, w)))


def bench_accuracy(rng, *, quick, ns=range(3, 9)):
    """RMS over CRLB of 'fusion' and 'paper' for n-cable robots over a grid and orientations."""
    grid = 3
    samples = 60 if quick else 300
    phis = np.deg2rad(np.linspace(-180.0, 180.0, 7 if quick else 13))
    out = {'grid': f'{grid} x {grid}', 'samples': samples,
           'orientations_deg': np.rad2deg(phis).tolist(), 'rows': []}
    for n in ns:
        g = circle_robot(n)
        (x0, x1), (y0, y1) = g.workspace
        gx, gy = np.meshgrid(np.linspace(x0, x1, grid), np.linspace(y0, y1, grid))
        poses = np.array([(x, y, p) for p in phis for x, y in zip(gx.ravel(), gy.ravel())])
        P = len(poses)
        L, T = noisy(g, poses[:, None, :].repeat(samples, axis=1), None, rng)
        L, T = L.reshape(P * samples, n), T.reshape(P * samples, n)
        truth = poses.repeat(samples, axis=0)
        C = cramer_rao_bound(g, poses)
        crlb_pos2 = C[:, 0, 0] + C[:, 1, 1]
        crlb_phi2 = C[:, 2, 2]
        row = {'n': n, 'poses': P, 'crlb_pos_cm': 100 * float(np.sqrt(crlb_pos2.mean())),
               'crlb_phi_deg': float(np.rad2deg(np.sqrt(crlb_phi2.mean())))}
        for m in ('fusion', 'paper'):
            with np.errstate(all='ignore'):
                est = estimate(g, lengths=L, angles=T, method=m, initial_guess=truth)
            e = est.pose - truth
            e[:, 2] = wrap_angle(e[:, 2])
            v = est.valid
            pos2 = np.where(v, e[:, 0] ** 2 + e[:, 1] ** 2, np.nan).reshape(P, samples)
            phi2 = np.where(v, e[:, 2] ** 2, np.nan).reshape(P, samples)
            with np.errstate(all='ignore'):
                row[m] = {
                    'valid': float(v.mean()),
                    'pos_ratio': float(np.sqrt(np.nanmean(pos2) / crlb_pos2.mean())),
                    'phi_ratio': float(np.sqrt(np.nanmean(phi2) / crlb_phi2.mean())),
                    'pos_ratio_per_pose_mean': float(np.nanmean(
                        np.sqrt(np.nanmean(pos2, axis=1) / crlb_pos2))),
                    'phi_ratio_per_pose_mean': float(np.nanmean(
                        np.sqrt(np.nanmean(phi2, axis=1) / crlb_phi2))),
                    'max_abs_phi_bias_deg': float(np.rad2deg(np.nanmax(np.abs(np.nanmean(
                        np.where(v, e[:, 2], np.nan).reshape(P, samples), axis=1)))))}
        out['rows'].append(row)
    return out


def bench_memory(geometry, rng, *, N):
    """Peak traced allocation of one fusion batch of N solves [bytes]."""
    poses = np.column_stack([rng.uniform(*geometry.workspace[0], N),
                             rng.uniform(*geometry.workspace[1], N),
                             rng.uniform(-np.pi, np.pi, N)])
    L, T = noisy(geometry, poses, N, rng)
    estimate(geometry, lengths=L[:10], angles=T[:10])
    tracemalloc.start()
    estimate(geometry, lengths=L, angles=T)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {'N': N, 'peak_bytes': peak, 'bytes_per_solve': peak / N,
            'input_bytes': L.nbytes + T.nbytes}


# ------------------------------------------------------------------ reporting
def report(machine, speed, acc, mem, cmd, elapsed_s):
    """Markdown report of the benchmark."""
    sizes = speed['batch_sizes']
    vs = speed['vs_scipy']
    med = vs['median_us']
    lines = [
        '# Solver benchmark', '',
        f'Command: `{cmd}` ({elapsed_s:.0f} s).  Robot for speed and memory: '
        '`config/four_cable_robot.yaml` (4 cables, its own sensor noise), pose '
        f'{np.round(speed["pose"], 3).tolist()} for single solves, random poses over '
        'the workspace at random orientations for batches.', '',
        f'Machine: {machine["cpu"]}, {machine["logical_cpus"]} logical CPUs '
        f'({machine["affinity_cpus"]} usable), 1-min load {machine["loadavg_1min"]:.2f} at '
        f'start; Python {machine["python"]}, numpy {machine["numpy"]}, scipy '
        f'{machine["scipy"]}; OPENBLAS_NUM_THREADS={machine["env"]["OPENBLAS_NUM_THREADS"]}, '
        f'OMP_NUM_THREADS={machine["env"]["OMP_NUM_THREADS"]}; {machine["platform"]}.  '
        'The machine is shared: absolute times are indicative; ratios measured in the same '
        'run are the comparison.', '',
        '## Time per solve [us]', '',
        '| method | single (median) | batch N = ' + f'{sizes[0]} | batch N = {sizes[1]} |',
        '|---|---|---|---|']
    for m in METHODS:
        lines.append(f'| {m} | {speed["single_us"][m]:.0f} '
                     f'(of {speed["single_repeats"][m]}) '
                     f'| {speed["batch_us"][f"{m}@{sizes[0]}"]:.2f} '
                     f'| {speed["batch_us"][f"{m}@{sizes[1]}"]:.2f} |')
    lines += [
        '', 'Targets (issue 3): fusion single <= 30 us, batch <= 3 us per solve at '
        'N = 100000.', '',
        "## 'fusion' beside scipy.optimize.least_squares (same ML problem, same start)", '',
        f'{vs["problems"]} random problems; per problem the median of repeated solves; the '
        'table gives the median over problems.  scipy gets the whitened residuals '
        '`[(L - rho(x)) / s_rho, wrap(T - theta(x)) / s_theta]`, the analytic Jacobian '
        '(except the 2-point row) and starts at the fusion\'s own start (the exact '
        'weighted loop-closure minimiser, whose time is listed separately and is *not* '
        'charged to scipy except in the "with start" ratio).  The fusion time is a whole '
        '`estimate(...)` call (start, Gauss-Newton, chi-square test, covariance).', '',
        '| solver | median time [us] | scipy / fusion |', '|---|---|---|',
        f'| fusion `estimate` (single) | {med["fusion"]:.0f} | 1 |',
        f'| (start alone: loop-closure minimiser) | {med["start"]:.0f} | — |',
        f'| scipy trf, analytic Jacobian | {med["scipy_trf"]:.0f} | {vs["ratio_trf"]:.2f} |',
        f'| scipy trf + the start | {med["scipy_trf"] + med["start"]:.0f} '
        f'| {vs["ratio_trf_with_start"]:.2f} |',
        f'| scipy lm, analytic Jacobian | {med["scipy_lm"]:.0f} | {vs["ratio_lm"]:.2f} |',
        f'| scipy trf, 2-point Jacobian | {med["scipy_trf_2point"]:.0f} '
        f'| {vs["ratio_trf_2point"]:.2f} |',
        f'| fusion batch, per solve at N = {sizes[1]} '
        f'| {speed["batch_us"][f"fusion@{sizes[1]}"]:.2f} '
        f'| {vs["ratio_batch100k_vs_trf"]:.0f} (scipy trf single / fusion batch) |', '',
        f'Largest difference between the two solutions: {vs["max_pose_difference"]:.1e} '
        f'(m or rad); scipy median function evaluations: {vs["scipy_median_nfev"]:.0f}.  '
        'Target (issue 3): fusion single >= 20x faster than scipy.', '',
        '## Accuracy against the Cramer-Rao bound, n = 3..8 cables', '',
        f'Anchors on a 2 m radius circle, attachments on a 0.25 m circle offset by half a '
        f'step; {acc["grid"]} positions over +-0.7 m, orientations '
        f'{acc["orientations_deg"][0]:g}..{acc["orientations_deg"][-1]:g} deg in '
        f'{len(acc["orientations_deg"])} steps (+-180 is the same pose), {acc["samples"]} '
        'samples per pose at 1.5 cm / 1.15 deg; true pose as `initial_guess`.  Ratio = '
        'RMS error over all samples / sqrt(mean CRLB variance) over the poses; the '
        '"per pose" column is the mean over poses of the per-pose ratio.  Target '
        '(issue 3): fusion within 3 % of the bound.', '',
        '| n | CRLB position [cm] | CRLB orientation [deg] | fusion position ratio '
        '| fusion orientation ratio | per pose (pos / phi) | paper position ratio '
        '| paper orientation ratio | paper max abs phi bias [deg] | fusion max abs phi bias '
        '[deg] |', '|---|---|---|---|---|---|---|---|---|---|']
    for r in acc['rows']:
        f, p = r['fusion'], r['paper']
        lines.append(f'| {r["n"]} | {r["crlb_pos_cm"]:.2f} | {r["crlb_phi_deg"]:.2f} '
                     f'| {f["pos_ratio"]:.3f} | {f["phi_ratio"]:.3f} '
                     f'| {f["pos_ratio_per_pose_mean"]:.3f} / {f["phi_ratio_per_pose_mean"]:.3f} '
                     f'| {p["pos_ratio"]:.3f} | {p["phi_ratio"]:.3f} '
                     f'| {p["max_abs_phi_bias_deg"]:.2f} | {f["max_abs_phi_bias_deg"]:.2f} |')
    lines += [
        '', '## Memory', '',
        f'`tracemalloc` peak during one fusion batch of N = {mem["N"]}: '
        f'{mem["peak_bytes"] / 2 ** 20:.1f} MiB ({mem["bytes_per_solve"]:.0f} bytes per solve; '
        f'the inputs themselves are {mem["input_bytes"] / 2 ** 20:.1f} MiB).']
    return '\n'.join(lines)


def main(argv=None):
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='smaller sizes (seconds)')
    ap.add_argument('--out', default=None, help='write the markdown report here (and .json)')
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    machine = machine_details()
    g4 = Geometry.from_yaml(ROOT / 'config' / 'four_cable_robot.yaml')
    speed = bench_speed(g4, rng, quick=args.quick)
    acc = bench_accuracy(rng, quick=args.quick)
    mem = bench_memory(g4, rng, N=10000 if args.quick else 100000)
    cmd = 'python bench/bench_solvers.py' + (' --quick' if args.quick else '') + \
        (f' --out {args.out}' if args.out else '')
    md = report(machine, speed, acc, mem, cmd, time.perf_counter() - t0)
    print(md)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(md + '\n')
        data = {'command': cmd, 'machine': machine, 'speed': speed, 'accuracy': acc,
                'memory': mem}
        out.with_suffix('.json').write_text(json.dumps(data, indent=1, default=_json) + '\n')
    return 0


def _json(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


if __name__ == '__main__':
    sys.exit(main())
