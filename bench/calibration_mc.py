"""
Monte Carlo of the calibration on one true robot: bias, spread and reported spread.

    .venv/bin/python bench/calibration_mc.py [--robot-seed 0] [--realizations 100]
        [--samples 6000] [--out build/calibration_mc.json] [--kwargs '{"bias_rounds": 1}']

One true robot of bench/bench_calibration.py (``--robot-seed``) on its fixed
trajectory; only the sensor noise is drawn anew (``--realizations`` times).
For every parameter (in the calibration's gauge) it reports, in units of the
mean reported standard deviation:

* ``bias_ml``, ``sd_ml``: mean and spread of the plain joint ML estimate
  (``estimate + bias``);
* ``bias``, ``sd``: of the reported (bias-corrected) estimate;
* ``sd_correction``: spread of the correction itself;
* ``z_var``: mean of ``(error / reported sd)^2`` (1 for honest intervals).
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


def main(argv=None):
    """Command line entry point."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--robot-seed', type=int, default=0)
    p.add_argument('--realizations', type=int, default=100)
    p.add_argument('--samples', type=int, default=6000)
    p.add_argument('--kwargs', default='{}', help='JSON: extra arguments of calibrate')
    p.add_argument('--out', default='')
    args = p.parse_args(argv)
    nominal = Geometry.from_yaml(ROBOT)
    true = true_robot(nominal, np.random.default_rng(args.robot_seed))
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
