#!/usr/bin/env python3
"""
Independent randomized harness: ``cdpm_fk.estimate`` against a multi-start ML solver.

Issue 13 asks for a harness, independent of the package internals, that checks
on thousands of seeded random problems that the estimator is never confidently
wrong.  Each problem (:func:`draw_problem`) has 3-8 cables, anchors scattered
around a rectangular frame of random size and aspect, random platform
attachment points, a random true pose (any orientation), per-cable standard
deviations from 0.2x to 5x nominal, and in part of the problems missing
measurements (NaN) or a mix of lengths-only / angles-only cables.

The reference is the global maximum-likelihood pose found here by
:func:`solve_ml`: ``scipy.optimize.least_squares`` (MINPACK Levenberg-Marquardt,
analytic Jacobian) on the whitened residuals

    (rho_meas - rho(x)) / s_rho,   wrap(theta_meas - theta(x)) / s_theta,
    rho_i = |t + Q(phi) p'_i - b_i|,   theta_i = atan2 of that vector,

multi-started over a grid of orientations and positions (and from the truth and
the estimates, so that the reference is never worse than a local polish of what
is being tested).  The measurement model is written out below with numpy; from
cdpm_fk only ``Geometry`` (to build the problem for ``estimate``) and
``estimate`` itself are used.

Each problem is estimated three ways (``single``: (n,) input; ``batch``: a
(1, n) batch, the vectorised path; ``guess``: single with the truth as
``initial_guess``) and classified (:data:`CLASSES`):

``chi2_mismatch``
    the reported ``est.chi2`` differs from the chi-square recomputed here at
    the returned pose over the measurements it reports as used (relative 1e-6),
    or is negative;
``worse_covered``, ``worse_flagged``, ``worse_ok_uncovered``
    the returned pose's cost over all present measurements exceeds the optimum
    by more than 1e-6 relative (to max(optimum, 1)); then the optimum lies
    inside the returned covariance's 99.9 % ellipsoid (Mahalanobis^2 below the
    chi2_3 quantile), or it does not and the status is not ``'ok'``, or it does
    not and the status is ``'ok'``: the confident wrong answer;
``false_unobservable``
    ``valid`` is False although the Fisher information at the optimum is
    regular (condition number < 1e10);
``exception``
    ``estimate`` raised.

Targets (issue 13): ``worse_*`` in at most 0.1 % of the problems and
``worse_ok_uncovered`` nowhere, ``chi2_mismatch`` and ``false_unobservable``
nowhere.

Usage::

    python bench/harness.py --problems 3000 --out docs/harness.md    # make bench
    python bench/harness.py --problems 200                            # summary only
"""

import argparse
import json
import math
from pathlib import Path
import sys
import time

import numpy as np
from scipy import stats
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CLASSES = ('chi2_mismatch', 'worse_covered', 'worse_flagged', 'worse_ok_uncovered',
           'false_unobservable', 'exception')
VARIANTS = ('single', 'batch', 'guess')
NOMINAL_LENGTH_STDDEV = 0.0075     # per metre of frame size (1.5 cm on a 2 m frame)
NOMINAL_ANGLE_STDDEV = 0.02        # rad
WORSE_REL = 1e-6
CHI2_RTOL, CHI2_ATOL = 1e-6, 1e-9
COVER_CHI2 = float(stats.chi2.ppf(0.999, 3))      # 16.27
REGULAR_COND = 1e10


# ----------------------------------------------------------------- the model
def wrap(a):
    """Wrap angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def model(x, anchors, attachments):
    """
    Cable lengths and angles of pose ``x`` and their Jacobians, written out here.

    Returns rho (n,), theta (n,), d rho / d x (n, 3), d theta / d x (n, 3).
    """
    c, s = math.cos(x[2]), math.sin(x[2])
    qx = c * attachments[:, 0] - s * attachments[:, 1]          # Q(phi) p'_i
    qy = s * attachments[:, 0] + c * attachments[:, 1]
    dx = x[0] + qx - anchors[:, 0]
    dy = x[1] + qy - anchors[:, 1]
    rho = np.hypot(dx, dy)
    theta = np.arctan2(dy, dx)
    ux, uy = dx / rho, dy / rho
    # d(dx, dy)/dphi = (-qy, qx)
    j_rho = np.column_stack([ux, uy, -ux * qy + uy * qx])
    j_theta = np.column_stack([-uy, ux, uy * qy + ux * qx]) / rho[:, None]
    return rho, theta, j_rho, j_theta


def whitened(x, p, use_l=None, use_a=None):
    """Whitened residuals and their Jacobian at ``x`` over the measurements in use."""
    use_l = p['has_l'] if use_l is None else use_l
    use_a = p['has_a'] if use_a is None else use_a
    rho, theta, jr, jt = model(x, p['anchors'], p['attachments'])
    r = np.concatenate([(p['L'][use_l] - rho[use_l]) / p['sl'][use_l],
                        wrap(p['T'][use_a] - theta[use_a]) / p['st'][use_a]])
    J = -np.concatenate([jr[use_l] / p['sl'][use_l, None], jt[use_a] / p['st'][use_a, None]])
    return r, J


def chi2_at(x, p, use_l=None, use_a=None):
    """Chi-square (sum of squared whitened residuals) at pose ``x``."""
    if not np.all(np.isfinite(x)):
        return math.nan
    with np.errstate(invalid='ignore', divide='ignore'):
        r, _ = whitened(np.asarray(x, dtype=float), p, use_l, use_a)
    return float(r @ r)


def information(x, p):
    """Return the Fisher information J^T J at ``x`` from every present measurement, (3, 3)."""
    with np.errstate(invalid='ignore', divide='ignore'):
        _, J = whitened(np.asarray(x, dtype=float), p)
    return J.T @ J


# ------------------------------------------------------------------ problems
def draw_problem(seed, index, *, noise_free=False, missing=True):
    """
    Draw problem ``index`` of stream ``seed`` (reproducible one by one).

    Returns a dict of numpy arrays: anchors (n, 2), attachments (n, 2), sl, st
    (n,), truth (3,), L, T (n,) with NaN = missing, has_l, has_a (n,) bool, and
    ``kind`` (how the measurements were thinned).
    """
    rng = np.random.default_rng([seed, index])
    n = int(rng.integers(3, 9))
    width = float(np.exp(rng.uniform(np.log(0.5), np.log(20.0))))
    height = width * float(np.exp(rng.uniform(np.log(0.4), np.log(2.5))))
    while True:
        # anchors on the frame's perimeter, jittered in and out of it
        u = np.sort(rng.uniform(0.0, 2.0 * (width + height), n))
        b = np.empty((n, 2))
        for i, s in enumerate(u):
            if s < width:
                b[i] = (s, 0.0)
            elif s < width + height:
                b[i] = (width, s - width)
            elif s < 2 * width + height:
                b[i] = (2 * width + height - s, height)
            else:
                b[i] = (0.0, 2 * (width + height) - s)
        b += rng.normal(0.0, 0.05 * min(width, height), (n, 2))
        d = np.hypot(*(b[:, None, :] - b[None, :, :]).transpose(2, 0, 1))
        if np.min(d[np.triu_indices(n, 1)]) > 0.02 * min(width, height):
            break
    radius = min(width, height) * float(rng.uniform(0.03, 0.2))
    ang = rng.uniform(-np.pi, np.pi, n)
    rad = radius * np.sqrt(rng.uniform(0.05, 1.0, n))
    attachments = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    truth = np.array([rng.uniform(0.2, 0.8) * width, rng.uniform(0.2, 0.8) * height,
                      rng.uniform(-np.pi, np.pi)])
    scale = np.exp(rng.uniform(np.log(0.2), np.log(5.0), 2))       # 0.2x .. 5x nominal
    sl = NOMINAL_LENGTH_STDDEV * width * scale[0] * rng.uniform(0.7, 1.4, n)
    st = NOMINAL_ANGLE_STDDEV * scale[1] * rng.uniform(0.7, 1.4, n)
    rho, theta, _, _ = model(truth, b, attachments)
    if noise_free:
        L, T = rho.copy(), wrap(theta)
    else:
        L = rho + rng.normal(0.0, sl)
        T = wrap(theta + rng.normal(0.0, st))
    has_l = np.ones(n, bool)
    has_a = np.ones(n, bool)
    kind = 'full'
    if missing:
        draw = rng.uniform()
        for _ in range(100):
            if draw < 0.30:                     # random missing measurements
                kind = 'missing'
                has_l = rng.uniform(size=n) > 0.3
                has_a = rng.uniform(size=n) > 0.3
            elif draw < 0.42:                   # each cable: both, length only or angle only
                kind = 'mixed'
                which = rng.integers(0, 3, n)
                has_l, has_a = which != 2, which != 1
            elif draw < 0.47:
                kind = 'lengths_only'
                has_l, has_a = np.ones(n, bool), np.zeros(n, bool)
            elif draw < 0.52:
                kind = 'angles_only'
                has_l, has_a = np.zeros(n, bool), np.ones(n, bool)
            if has_l.sum() + has_a.sum() >= 3:
                break
    has_l &= L > 0.0                            # a non-positive length is missing
    L = np.where(has_l, L, np.nan)
    T = np.where(has_a, T, np.nan)
    return dict(seed=seed, index=index, kind=kind, anchors=b, attachments=attachments,
                sl=sl, st=st, truth=truth, L=L, T=T, has_l=has_l, has_a=has_a)


# --------------------------------------------------- the independent solver
def _local(x0, p):
    def fun(x):
        return whitened(x, p)[0]

    def jac(x):
        return whitened(x, p)[1]

    m = int(p['has_l'].sum() + p['has_a'].sum())
    with np.errstate(invalid='ignore', divide='ignore'):
        try:
            sol = least_squares(fun, x0, jac=jac, method='lm' if m >= 3 else 'trf',
                                xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=400)
        except (ValueError, np.linalg.LinAlgError):
            return None
    if not np.all(np.isfinite(sol.x)):
        return None
    x = np.array([sol.x[0], sol.x[1], wrap(sol.x[2])])
    c = chi2_at(x, p)
    return (c, x) if math.isfinite(c) else None


def solve_ml(p, extra_starts=(), n_phi=12, n_pos=4, rng=None):
    """
    Global ML pose of problem ``p``: multi-started least squares.

    Starts: ``n_phi`` orientations evenly spaced (random offset) times ``n_pos``
    positions (the anchors' centroid and random points in their bounding box),
    plus ``extra_starts`` (e.g. the truth and the estimates).  Returns
    ``(chi2, pose)`` of the best fit, or ``(inf, NaN)``.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    lo, hi = p['anchors'].min(axis=0), p['anchors'].max(axis=0)
    positions = [p['anchors'].mean(axis=0)] + [rng.uniform(lo, hi) for _ in range(n_pos - 1)]
    phis = rng.uniform(-np.pi, np.pi) + np.arange(n_phi) * 2 * np.pi / n_phi
    starts = [np.r_[pos, phi] for phi in phis for pos in positions]
    starts += [np.asarray(s, dtype=float) for s in extra_starts if np.all(np.isfinite(s))]
    best = (math.inf, np.full(3, np.nan))
    for x0 in starts:
        fit = _local(x0, p)
        if fit is not None and fit[0] < best[0]:
            best = fit
    return best


# ---------------------------------------------------------------- comparison
def _geometry(p):
    from cdpm_fk import Geometry
    return Geometry(anchors=p['anchors'], attachments=p['attachments'],
                    length_stddev=p['sl'], angle_stddev=p['st'])


def _run_estimate(g, p, variant):
    from cdpm_fk import estimate
    if variant == 'batch':
        est = estimate(g, p['L'][None], p['T'][None])
        return dict(pose=est.pose[0], cov=est.covariance[0], valid=bool(est.valid[0]),
                    status=str(est.status[0]), chi2=float(est.chi2[0]),
                    used_l=np.asarray(est.used_lengths[0]), used_a=np.asarray(est.used_angles[0]))
    guess = p['truth'] if variant == 'guess' else None
    est = estimate(g, p['L'], p['T'], initial_guess=guess)
    return dict(pose=np.asarray(est.pose), cov=np.asarray(est.covariance), valid=bool(est.valid),
                status=str(est.status), chi2=float(est.chi2),
                used_l=np.asarray(est.used_lengths), used_a=np.asarray(est.used_angles))


def _regular(info):
    return bool(np.all(np.isfinite(info)) and np.linalg.cond(info) < REGULAR_COND)


def check_problem(p, rng=None):
    """
    Estimate problem ``p`` three ways and classify each against the global optimum.

    Returns a dict: the optimum's chi2 and pose, and per variant the estimate's
    pose, status, reported and recomputed chi2, its full-data cost, the
    relative excess over the optimum, the Mahalanobis^2 of the optimum and the
    list of failure classes.
    """
    g = _geometry(p)
    ests = {}
    for v in VARIANTS:
        try:
            ests[v] = _run_estimate(g, p, v)
        except Exception as e:   # noqa: BLE001 - a raise is a finding, recorded
            ests[v] = dict(error=f'{type(e).__name__}: {e}'[:300])
    seeds = [p['truth']] + [e['pose'] for e in ests.values()
                            if 'pose' in e and np.all(np.isfinite(e['pose']))]
    opt_chi2, opt = solve_ml(p, extra_starts=seeds, rng=rng)
    regular = math.isfinite(opt_chi2) and _regular(information(opt, p))
    out = dict(opt_chi2=opt_chi2, opt=opt, regular=regular, variants={})
    for v, e in ests.items():
        r = dict(classes=[])
        out['variants'][v] = r
        if 'error' in e:
            r.update(error=e['error'], classes=['exception'])
            continue
        r.update(status=e['status'], valid=e['valid'], pose=e['pose'], chi2=e['chi2'])
        if not e['valid']:
            if regular:
                r['classes'].append('false_unobservable')
            continue
        recomputed = chi2_at(e['pose'], p, e['used_l'], e['used_a'])
        r['chi2_recomputed'] = recomputed
        if not abs(recomputed - e['chi2']) <= CHI2_ATOL + CHI2_RTOL * abs(recomputed) \
                or e['chi2'] < 0.0:        # a sum of squares (issue 13: -1.8e-43 was seen)
            r['classes'].append('chi2_mismatch')
        cost = chi2_at(e['pose'], p)
        excess = (cost - opt_chi2) / max(opt_chi2, 1.0)
        r.update(cost=cost, excess=excess)
        if excess > WORSE_REL:
            d = opt - e['pose']
            d[2] = wrap(d[2])
            try:
                maha = float(d @ np.linalg.solve(e['cov'], d))
            except np.linalg.LinAlgError:
                maha = math.inf
            r['mahalanobis2'] = maha
            if maha < COVER_CHI2:
                r['classes'].append('worse_covered')
            elif e['status'] != 'ok':
                r['classes'].append('worse_flagged')
            else:
                r['classes'].append('worse_ok_uncovered')
    return out


def _severity(cls, r):
    if cls == 'chi2_mismatch':
        return abs(r['chi2_recomputed'] - r['chi2'])
    if cls.startswith('worse'):
        return r['excess']
    return 0.0


def run(problems, seed=0, worst=3, progress=False):
    """
    Run ``problems`` random problems; return the summary.

    Summary: ``counts[variant][class]``, ``problems_with[class]`` (any
    variant), ``kinds`` (measurement thinning counts), ``worst[class]`` (up to
    ``worst`` cases per variant with their full inputs), ``seconds``.
    """
    t0 = time.perf_counter()
    counts = {v: {c: 0 for c in CLASSES} for v in VARIANTS}
    any_counts = {c: 0 for c in CLASSES}
    kinds = {}
    cases = {(c, v): [] for c in CLASSES for v in VARIANTS}
    for i in range(problems):
        p = draw_problem(seed, i)
        kinds[p['kind']] = kinds.get(p['kind'], 0) + 1
        res = check_problem(p, rng=np.random.default_rng([seed, i, 1]))
        seen = set()
        for v, r in res['variants'].items():
            for c in r['classes']:
                counts[v][c] += 1
                seen.add(c)
                cases[c, v].append((_severity(c, r), i, v, p, res, r))
        for c in seen:
            any_counts[c] += 1
        for key in cases:                    # keep the worst few only
            cases[key] = sorted(cases[key], key=lambda t: -t[0])[:worst]
        if progress and (i + 1) % 100 == 0:
            print(f'{i + 1}/{problems} problems, {time.perf_counter() - t0:.0f} s, '
                  f'{any_counts}', file=sys.stderr, flush=True)
    return dict(problems=problems, seed=seed, counts=counts, problems_with=any_counts,
                kinds=kinds, worst={c: [_case(*t[1:]) for v in VARIANTS for t in cases[c, v]]
                                    for c in CLASSES},
                seconds=time.perf_counter() - t0)


def _case(index, variant, p, res, r):
    """Return one finding as plain lists: enough to rebuild it as a regression test."""
    def f(a):
        return [None if not math.isfinite(v) else float(v) for v in np.ravel(a)]

    return dict(
        index=index, variant=variant, kind=p['kind'], classes=r['classes'],
        anchors=p['anchors'].tolist(), attachments=p['attachments'].tolist(),
        length_stddev=p['sl'].tolist(), angle_stddev=p['st'].tolist(),
        lengths=f(p['L']), angles=f(p['T']), truth=p['truth'].tolist(),
        initial_guess=p['truth'].tolist() if variant == 'guess' else None,
        optimum=f(res['opt']), optimum_chi2=res['opt_chi2'],
        pose=f(r.get('pose', [math.nan] * 3)), status=r.get('status'),
        chi2=r.get('chi2'), chi2_recomputed=r.get('chi2_recomputed'), cost=r.get('cost'),
        excess=r.get('excess'), mahalanobis2=r.get('mahalanobis2'), error=r.get('error'))


# -------------------------------------------------------------------- report
def report(summary, command):
    """Return the Markdown report of a :func:`run` summary."""
    n = summary['problems']
    lines = [
        '# Independent randomized harness (issue 13)', '',
        f'`{command}` ({summary["seconds"]:.0f} s). Written by `bench/harness.py`; the '
        'method, the problem mix and the failure classes are in its docstring. Every problem '
        'is solved three ways (`single`, `batch` = (1, n) input, `guess` = the truth as '
        '`initial_guess`) and compared with the global maximum-likelihood pose of an '
        'independent multi-started `scipy.optimize.least_squares` solver.', '',
        f'Problems: {n} (seed {summary["seed"]}); measurement mix: '
        + ', '.join(f'{k} {v}' for k, v in sorted(summary['kinds'].items())) + '.', '',
        '| class | ' + ' | '.join(VARIANTS) + ' | problems (any variant) | target |',
        '|---|' + '---|' * (len(VARIANTS) + 2)]
    targets = {'chi2_mismatch': '0', 'worse_ok_uncovered': '0', 'false_unobservable': '0',
               'exception': '0', 'worse_covered': 'worse_*: <= 0.1 %',
               'worse_flagged': 'worse_*: <= 0.1 %'}
    for c in CLASSES:
        k = summary['problems_with'][c]
        lines.append(f'| `{c}` | ' + ' | '.join(str(summary['counts'][v][c]) for v in VARIANTS)
                     + f' | {k} ({100.0 * k / max(n, 1):.2f} %) | {targets[c]} |')
    worse = sum(summary['counts'][v][c] for v in VARIANTS for c in CLASSES
                if c.startswith('worse'))
    lines += ['', f'Estimates worse than the optimum by more than {WORSE_REL:g} relative: '
              f'{worse} of {len(VARIANTS) * n} ({100.0 * worse / max(3 * n, 1):.2f} %).', '',
              '## Worst cases', '',
              'Each as JSON with everything needed for a regression test (`lengths`/`angles` '
              'null = missing).', '']
    for c in CLASSES:
        if not summary['worst'][c]:
            continue
        lines += [f'### `{c}`', '']
        for case in summary['worst'][c]:
            lines += [f'problem {case["index"]} ({case["variant"]}, {case["kind"]}): status '
                      f'{case["status"]}, reported chi2 {case["chi2"]}, recomputed '
                      f'{case["chi2_recomputed"]}, optimum chi2 {case["optimum_chi2"]:.6g}',
                      '', '```json', json.dumps(case), '```', '']
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--problems', type=int, default=3000)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--worst', type=int, default=3,
                    help='worst cases kept per class and variant')
    ap.add_argument('--out', help='write the Markdown report here')
    args = ap.parse_args(argv)
    summary = run(args.problems, args.seed, args.worst, progress=True)
    command = f'python bench/harness.py --problems {args.problems} --seed {args.seed}' + (
        f' --out {args.out}' if args.out else '')
    text = report(summary, command)
    if args.out:
        Path(args.out).write_text(text)
    print(json.dumps({'problems': summary['problems'], 'problems_with': summary['problems_with'],
                      'counts': summary['counts'], 'seconds': round(summary['seconds'], 1)}))
    return 0


if __name__ == '__main__':
    sys.exit(main())
