#!/usr/bin/env python3
r"""
Double-SIGINT shutdown benchmark (not a test): N runs of the three nodes on a loaded CPU.

Each run (``test/shutdown_harness.py``) starts sim_sensor_node, fusion_node and
accuracy_monitor, waits for data end to end, sends each two SIGINTs ``gap``
apart (``timeout -s INT ros2 launch`` does this: the group signal plus the one
launch forwards) and checks exit 0, no traceback, abort or ``[FATAL]``, and the
monitor's summary.  The gap cycles through 0.5, 2, 5 and 20 ms; ``--hogs`` busy
loops run throughout.  Prints a per-node table of clean shutdowns.

Usage::

    .venv/bin/python bench/double_sigint.py [--runs 50] [--hogs 2] [--domain-id 193]
"""

import argparse
import collections
from pathlib import Path
import sys
import tempfile

from _isolation import isolate, REPO   # bench/ is on sys.path: scripts run from there

sys.path.insert(0, str(REPO / 'test'))
import shutdown_harness as harness  # noqa: E402

GAPS_S = (0.0005, 0.002, 0.005, 0.02)


def main():
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', type=int, default=50)
    ap.add_argument('--hogs', type=int, default=2)
    ap.add_argument('--domain-id', type=int, default=193)
    a = ap.parse_args()
    import os
    clean = collections.Counter()
    forced = collections.Counter()
    failures = []
    with tempfile.TemporaryDirectory(prefix='cdpm_sigint_') as tmp:
        isolate(a.domain_id, tmp)
        env = dict(os.environ)
        hogs = harness.start_hogs(a.hogs)
        try:
            for k in range(a.runs):
                work = Path(tmp) / f'run{k}'
                work.mkdir()
                res = harness.run_once(env, work, f'/sigint{k}', gap_s=GAPS_S[k % len(GAPS_S)])
                for name, r in res.items():
                    if r['problems']:
                        failures.append((k, name, r['problems'], r['output'][-1500:]))
                        keep = REPO / 'build' / 'double_sigint' / f'run{k}_{name}.log'
                        keep.parent.mkdir(parents=True, exist_ok=True)
                        keep.write_text(r['output'])
                    else:
                        clean[name] += 1
                    forced[name] += bool(r['forced'])
                print(f'run {k + 1}/{a.runs}: ' + ', '.join(
                    f'{n} {"ok" if not r["problems"] else "; ".join(r["problems"])}'
                    for n, r in res.items()), flush=True)
        finally:
            harness.stop_hogs(hogs)
    print(f'\n{a.runs} runs, {a.hogs} CPU hogs, gaps {", ".join(f"{g * 1e3:g}" for g in GAPS_S)}'
          ' ms:')
    for name in harness.NODES:
        print(f'  {name:18s} {clean[name]} of {a.runs} clean '
              f'({forced[name]} ended by the shutdown watchdog)')
    for k, name, problems, tail in failures[:5]:
        print(f'\n--- run {k} {name}: {problems}\n{tail}')
    return 0 if not failures else 1


if __name__ == '__main__':
    sys.exit(main())
