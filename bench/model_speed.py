#!/usr/bin/env python3
"""
Speed of one 'fusion' estimate and of a batch, for the checkout at ROOT (default this one).

Run ``python bench/model_speed.py [ROOT] [--robot config/four_cable_robot.yaml]`` from
the repository root; run it on two checkouts alternately to compare them on a shared
machine (the minimum over repetitions is the figure: the machine's load only adds).
Single: 200 different noisy measurement sets, ``estimate(g, lengths, angles)`` one at
a time, 15 repetitions; batch: 20000 rows in one call, 5 repetitions.
"""

import argparse
from pathlib import Path
import sys
import time

import numpy as np


def main(argv=None):
    """Print the single-estimate and batch times [us] of ROOT's package."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('root', nargs='?', default=str(Path(__file__).resolve().parent.parent))
    ap.add_argument('--robot', default='config/four_cable_robot.yaml')
    a = ap.parse_args(argv)
    sys.path.insert(0, a.root)
    from cdpm_fk import estimate, Geometry
    g = Geometry.from_yaml(Path(a.root) / a.robot)
    rng = np.random.default_rng(0)

    def rows(n):
        P = np.column_stack([rng.uniform(0.8, 2.2, n), rng.uniform(0.6, 1.4, n),
                             rng.uniform(-0.5, 0.5, n)])
        L, T = g.inverse_kinematics(P)
        return (L + rng.normal(0, g.length_stddev, L.shape),
                T + rng.normal(0, g.angle_stddev, T.shape))
    L, T = rows(200)
    Ls, Ts = [np.ascontiguousarray(r) for r in L], [np.ascontiguousarray(r) for r in T]
    for k in range(200):
        estimate(g, Ls[k], Ts[k])
    single = []
    for _ in range(15):
        t0 = time.perf_counter()
        for k in range(200):
            estimate(g, Ls[k], Ts[k])
        single.append((time.perf_counter() - t0) / 200)
    Lb, Tb = rows(20000)
    estimate(g, Lb[:100], Tb[:100])
    batch = []
    for _ in range(5):
        t0 = time.perf_counter()
        estimate(g, Lb, Tb)
        batch.append((time.perf_counter() - t0) / len(Lb))
    print(f'{a.root} {a.robot}: single fusion min {1e6 * min(single):.2f} us '
          f'(median {1e6 * np.median(single):.2f}), batch min {1e6 * min(batch):.3f} us/solve')


if __name__ == '__main__':
    main()
