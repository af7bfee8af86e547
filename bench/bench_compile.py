#!/usr/bin/env python3
"""
Cold compile and cached load of the estimation kernels, each in a fresh process.

``python bench/bench_compile.py [--rounds 2] [--out FILE]``: per round, an empty
cache folder (``CDPM_FK_CACHE_DIR``), then ``python -m cdpm_fk.core.kernels``
twice: the first run compiles every kernel and writes the cache (a robot PC's
first start of a node), the second loads it (every later start).  Each line is
the wall time of the whole process (interpreter, imports, warm-up) and the
warm-up time the kernels report.
"""

import argparse
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parent.parent


def _one(cache):
    env = dict(os.environ, CDPM_FK_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, '-m', 'cdpm_fk.core.kernels'], env=env, check=True,
                         capture_output=True, text=True, cwd=ROOT).stdout
    wall = time.perf_counter() - t0
    return wall, float(re.search(r'ready in ([0-9.]+) s', out).group(1))


def main(argv=None):
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--rounds', type=int, default=2)
    ap.add_argument('--out', type=Path, default=None, help='also write the table here')
    args = ap.parse_args(argv)
    rows = []
    for _ in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            cold = _one(Path(tmp))
            warm = _one(Path(tmp))
        rows.append((cold, warm))
    load = os.getloadavg()[0]
    lines = [f'Command: `python bench/bench_compile.py --rounds {args.rounds}'
             + (f' --out {args.out}' if args.out else '') + f'` (load average {load:.1f})', '',
             '| round | cold: process [s] | cold: warm-up [s] | cached: process [s] | '
             'cached: warm-up [s] |', '|---|---|---|---|---|']
    for k, ((cw, ck), (ww, wk)) in enumerate(rows, 1):
        lines.append(f'| {k} | {cw:.1f} | {ck:.1f} | {ww:.2f} | {wk:.2f} |')
    md = '\n'.join(lines)
    print(md)
    if args.out:
        args.out.write_text(md + '\n')


if __name__ == '__main__':
    main()
