"""
Monte Carlo of the calibration on one true robot: bias, spread and reported spread.

    .venv/bin/python bench/calibration_mc.py [--robot-seed 0] [--realizations 100]
        [--samples 6000] [--out build/calibration_mc.json] [--kwargs '{"bias_rounds": 1}']
    .venv/bin/python bench/calibration_mc.py --bootstrap 60 [--robot-seed 0] [--samples 6000]

One true robot of bench/bench_calibration.py (``--robot-seed``) on its fixed
trajectory; only the sensor noise is drawn anew (``--realizations`` times).
For every parameter (in the calibration's gauge) it reports, in units of the
mean reported standard deviation:

* ``bias_ml``, ``sd_ml``: mean and spread of the plain joint ML estimate
  (``estimate + bias``);
* ``bias``, ``sd``: of the reported (bias-corrected) estimate;
* ``sd_correction``: spread of the correction itself;
* ``z_var``: mean of ``(error / reported sd)^2`` (1 for honest intervals).

With ``--bootstrap K`` it instead takes one recording and draws ``K``
antithetic pairs of the bias correction's simulation (at the plain ML estimate
and its smoothed poses, as :func:`cdpm_fk.core.calibration.calibrate` does),
each refitted, and compares, in units of the inverse information ``S^-1``:
the variance of the pairs' even part (their mean minus the simulation's
parameters) with its prediction ``S^-1 V S^-1`` from the per-sample even scores
(and with the one-step ``S^-1 sum w``), and the variance of the odd part with
``S^-1`` and with the sandwich of the per-sample odd scores.
"""

import argparse
import json
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from bench_calibration import errors, record, ROBOT, true_robot  # noqa: E402
from cdpm_fk.core import calibration as cal  # noqa: E402
from cdpm_fk.core.geometry import Geometry  # noqa: E402


def bootstrap(nominal, true, seed, samples, draws):
    """Draw ``draws`` antithetic pairs at the plain ML estimate; print and return the table."""
    from cdpm_fk.core.geometry import wrap_angle
    from cdpm_fk.core.kernels import calibration as kc
    X, L, A = record(true, samples, np.random.default_rng([seed, 1000]))
    r = cal.calibrate(nominal, lengths=L, arm_angles=A, bias_correction=False)
    fix = r._gauge_fix
    rows, tol = fix['rows'], fix['tol']
    theta = np.array([q.estimate for q in r.parameters])
    C = np.column_stack([fix['generators'][cal.GAUGES.index(g)]
                         / np.linalg.norm(fix['generators'][cal.GAUGES.index(g)])
                         for g in r.gauge])
    Q = cal._section(C, np.array([not q.identified for q in r.parameters]))
    Tq = tol[:, None] * Q
    P = Tq @ np.linalg.solve(Q.T @ (tol[:, None] * r.information * tol[None, :]) @ Q, Tq.T)
    pc = r.pose_covariance
    X_sim, _w = cal._smoothed(r.poses, np.stack([pc[:, 0, 0], pc[:, 0, 1], pc[:, 0, 2],
                                                 pc[:, 1, 1], pc[:, 1, 2], pc[:, 2, 2]], 1))
    G = cal._set_values(fix['G0'], rows, theta)
    Lp, Ap = np.empty_like(L), np.empty_like(A)
    kc.predict(G, np.ascontiguousarray(X_sim), Lp, Ap)
    sl, st, sign = G[:, kc.T_SL], G[:, kc.T_ST], G[:, kc.T_SIGN]
    K = np.full((samples, 3), np.nan)
    mask = np.ones(samples, dtype=bool)
    rng = np.random.default_rng([seed, 2000])
    even, odd, one, pred, sand = [], [], [], [], []
    for _d in range(draws):
        zL, zA = rng.standard_normal(L.shape), rng.standard_normal(A.shape)
        fits, scores = [], []
        for sgn in (1.0, -1.0):
            sim = cal._Problem(fix['G0'], rows, np.ascontiguousarray(Lp + sgn * zL * sl),
                               np.ascontiguousarray(wrap_angle(Ap + sgn * zA * st * sign)),
                               K, np.zeros(3))
            out = cal._solve(sim, theta, r.poses, tol, Q, mask, 50, start_scores=True)
            fits.append(out[0])
            scores.append(out[5])
        even.append(0.5 * (fits[0] + fits[1]) - theta)
        odd.append(0.5 * (fits[0] - fits[1]))
        one.append(P @ (0.5 * (scores[0][0] + scores[1][0])).sum(axis=0))
        pred.append(np.diag(P @ cal._even_score_variance(scores) @ P))
        o = 0.5 * (scores[0][0] - scores[1][0])
        sand.append(np.diag(P @ (o.T @ o) @ P))
    even, odd, one, pred, sand = map(np.array, (even, odd, one, pred, sand))
    lin = np.diag(P)
    rows_out = {}
    for j, q in enumerate(r.parameters):
        rows_out[q.name] = dict(
            kind=q.kind, bias=float(even[:, j].mean() / np.sqrt(lin[j])),
            even_var=float(even[:, j].var(ddof=1) / lin[j]),
            even_pred=float(pred[:, j].mean() / lin[j]),
            one_step_var=float(one[:, j].var(ddof=1) / lin[j]),
            corr=float(np.corrcoef(even[:, j], one[:, j])[0, 1]),
            sd_even_minus_one=float((even[:, j] - one[:, j]).std(ddof=1) / np.sqrt(lin[j])),
            odd_var=float(odd[:, j].var(ddof=1) / lin[j]),
            odd_sandwich=float(sand[:, j].mean() / lin[j]))
    keys = ('bias', 'even_var', 'even_pred', 'one_step_var', 'corr', 'sd_even_minus_one',
            'odd_var', 'odd_sandwich')
    print(f'{draws} antithetic pairs, {samples} samples (units of S^-1):')
    print(f'{"parameter":28s} ' + ' '.join(f'{k[:10]:>10s}' for k in keys))
    for name, v in rows_out.items():
        print(f'{name:28s} ' + ' '.join(f'{v[k]:10.3f}' for k in keys))
    for kind in dict.fromkeys(q.kind for q in r.parameters):
        sel = [v for v in rows_out.values() if v['kind'] == kind]
        print(f'{kind:28s} ' + ' '.join(f'{np.mean([v[k] for v in sel]):10.3f}' for k in keys))
    return rows_out


def main(argv=None):
    """Command line entry point."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--robot-seed', type=int, default=0)
    p.add_argument('--realizations', type=int, default=100)
    p.add_argument('--samples', type=int, default=6000)
    p.add_argument('--kwargs', default='{}', help='JSON: extra arguments of calibrate')
    p.add_argument('--bootstrap', type=int, default=0,
                   help='draws of the correction\'s simulation on one recording instead')
    p.add_argument('--out', default='')
    args = p.parse_args(argv)
    nominal = Geometry.from_yaml(ROBOT)
    true = true_robot(nominal, np.random.default_rng(args.robot_seed))
    if args.bootstrap > 0:
        rows = bootstrap(nominal, true, args.robot_seed, args.samples, args.bootstrap)
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(json.dumps(rows, indent=1) + '\n')
        return 0
    kw = json.loads(args.kwargs)
    D, B, SD = [], [], []
    names = kinds = None
    t0 = time.perf_counter()
    for r in range(args.realizations):
        rng = np.random.default_rng([args.robot_seed, 1000 + r])
        X, L, A = record(true, args.samples, rng)
        res = cal.calibrate(nominal, lengths=L, arm_angles=A, seed=r, **kw)
        d, _ = errors(res, true, X)
        D.append(d)
        B.append(res.bias)
        SD.append([q.stddev for q in res.parameters])
        names = [q.name for q in res.parameters]
        kinds = [q.kind for q in res.parameters]
        if r % 10 == 9:
            print(f'{r + 1} realizations, {time.perf_counter() - t0:.0f} s', flush=True)
    D, B, SD = np.array(D), np.array(B), np.array(SD)
    s = np.mean(SD, axis=0)
    D_ml = D + B
    out = dict(robot_seed=args.robot_seed, realizations=args.realizations,
               samples=args.samples, kwargs=kw, names=names, kinds=kinds,
               errors=D.tolist(), bias_correction=B.tolist(), stddev=SD.tolist())
    rows = {}
    for j, name in enumerate(names):
        rows[name] = dict(bias_ml=float(D_ml[:, j].mean() / s[j]),
                          sd_ml=float(D_ml[:, j].std(ddof=1) / s[j]),
                          bias=float(D[:, j].mean() / s[j]),
                          sd=float(D[:, j].std(ddof=1) / s[j]),
                          sd_correction=float(B[:, j].std(ddof=1) / s[j]),
                          z_var=float(np.mean((D[:, j] / SD[:, j]) ** 2)))
    out['summary'] = rows
    print(f'{"parameter":28s} {"bias_ml":>8s} {"sd_ml":>6s} {"bias":>6s} {"sd":>6s} '
          f'{"sd_cor":>6s} {"z_var":>6s}')
    for name, v in rows.items():
        print(f'{name:28s} {v["bias_ml"]:+8.3f} {v["sd_ml"]:6.3f} {v["bias"]:+6.3f} '
              f'{v["sd"]:6.3f} {v["sd_correction"]:6.3f} {v["z_var"]:6.3f}')
    for k in dict.fromkeys(kinds):
        sel = [j for j, q in enumerate(kinds) if q == k]
        print(f'{k:14s} z_var {np.mean([rows[names[j]]["z_var"] for j in sel]):.3f}  '
              f'sd_ml^2 {np.mean([rows[names[j]]["sd_ml"] ** 2 for j in sel]):.3f}  '
              f'sd^2 {np.mean([rows[names[j]]["sd"] ** 2 for j in sel]):.3f}  '
              f'bias^2 {np.mean([rows[names[j]]["bias"] ** 2 for j in sel]):.3f}')
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
