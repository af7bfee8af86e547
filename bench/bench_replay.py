#!/usr/bin/env python3
"""
Replay throughput: read + solve ('fusion') + write of a rosbag2 MCAP bag.

Run ``python bench/bench_replay.py [--samples N] [--rounds R] [--out FILE]`` from
the repository root.  Records ``--samples`` (default 100000) samples of the
4-cable robot (``config/four_cable_robot.yaml``, 1 kHz, the default trajectory,
the YAML's noise) with ``python -m cdpm_fk.record sim``'s code (not timed),
then times, best and median of ``--rounds``:

- ``read``: :func:`cdpm_fk.io.read_recording` (metadata.yaml, MCAP scan, CDR
  decode of 2N JointState + N PoseStamped messages, pairing);
- ``solve``: one batch ``estimate(method='fusion')`` call (the compiled kernel);
- ``write``: the valid poses as a PoseWithCovarianceStamped bag;
- ``replay`` = read + solve + write (what ``python -m cdpm_fk.replay`` does
  before its CSV and plots), in samples/s (a sample = one lengths + one angles
  message);
- for comparison, reading the same file with ``mcap``'s Python reader alone
  (no decoding) and decoding 5000 JointState messages with ``mcap_ros2``.

Prints a markdown report (written to ``--out`` when given).
"""

import argparse
import os
from pathlib import Path
import platform
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--samples', type=int, default=100_000)
    p.add_argument('--rounds', type=int, default=5)
    p.add_argument('--out', default=None)
    args = p.parse_args(argv)
    from cdpm_fk import Geometry
    from cdpm_fk.io import read_recording
    from cdpm_fk.tools.record import record_sim
    from cdpm_fk.tools.replay import FIXED_AXIS_VARIANCE, solve, solve_and_write, write_poses
    g = Geometry.from_yaml(ROOT / 'config' / 'four_cable_robot.yaml')
    rate = 1000.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        bag, _ = record_sim(tmp / 'in', geometry=g, duration_s=args.samples / rate,
                            rate_hz=rate, seed=1)
        t_record = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.iterdir())
        # warm-up: compile or load every kernel once
        rec = read_recording(bag, geometry=g)
        solve_and_write(rec, geometry=g, method='fusion', out_bag=tmp / 'warm',
                        fixed_axis_variance=FIXED_AXIS_VARIANCE)
        N = len(rec.stamps_ns)
        times = {'read': [], 'solve': [], 'write': [], 'replay': []}
        cpu = {'read': [], 'solve': [], 'write': [], 'replay': []}
        for r in range(args.rounds):
            t0, c0 = time.perf_counter(), time.process_time()
            rec = read_recording(bag, geometry=g)
            t1, c1 = time.perf_counter(), time.process_time()
            est = solve(rec, geometry=g, method='fusion')
            t2, c2 = time.perf_counter(), time.process_time()
            write_poses(tmp / f'out{r}', rec, est, geometry=g,
                        fixed_axis_variance=FIXED_AXIS_VARIANCE)
            t3, c3 = time.perf_counter(), time.process_time()
            for key, (a, b, ca, cb) in (('read', (t0, t1, c0, c1)), ('solve', (t1, t2, c1, c2)),
                                        ('write', (t2, t3, c2, c3)),
                                        ('replay', (t0, t3, c0, c3))):
                times[key].append(b - a)
                cpu[key].append(cb - ca)
        assert est.valid.sum() > 0.99 * N
        # the libraries' Python paths on the same data, for scale
        from mcap.reader import make_reader
        mcap_file = next(bag.glob('*.mcap'))
        t0 = time.perf_counter()
        with open(mcap_file, 'rb') as fh:
            count = sum(1 for _ in make_reader(fh).iter_messages())
        t_mcap = time.perf_counter() - t0
        from mcap_ros2.decoder import DecoderFactory
        t0 = time.perf_counter()
        decoded = 0
        with open(mcap_file, 'rb') as fh:
            for _, _, _, msg in make_reader(fh, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages(topics=['/cable_lengths']):
                decoded += 1
                if decoded == 5000:
                    break
        t_ros2 = time.perf_counter() - t0

    def row(name, key, per):
        v = np.array(times[key])
        c = np.median(cpu[key])
        return (f'| {name} | {1e3 * v.min():.1f} | {1e3 * np.median(v):.1f} | '
                f'{per / v.min():,.0f} | {per / np.median(v):,.0f} | {1e3 * c:.1f} |')

    cores = os.cpu_count()
    load = os.getloadavg()[0]
    idle = (np.median(cpu['read']) + np.median(cpu['solve']) / cores
            + np.median(cpu['write']))
    serial = np.median(cpu['read']) + np.median(cpu['solve']) + np.median(cpu['write'])
    lines = [
        '# Replay throughput', '',
        f'Command: `python bench/bench_replay.py --samples {args.samples} '
        f'--rounds {args.rounds}`', '',
        f'Machine: {platform.machine()}, {cores} cores (load average {load:.1f} at the end), '
        f'Python {platform.python_version()}; '
        f'bag of {N} samples ({3 * N} messages: lengths, angles, ground truth; '
        f'{size / 1e6:.1f} MB, recorded in {t_record:.1f} s, not timed).', '',
        '| step | best [ms] | median [ms] | best [samples/s] | median [samples/s] '
        '| median CPU [ms] |',
        '|---|---|---|---|---|---|',
        row('read (scan + decode + pair)', 'read', N),
        row("solve (estimate, 'fusion', batch)", 'solve', N),
        row('write (pose bag)', 'write', N),
        row('**replay = read + solve + write**', 'replay', N), '',
        'CPU = process time over all threads (the solve runs on every core, the read and '
        'the write on one).  On an idle machine the wall time of the replay lies between '
        f'the CPU time of the three steps (no gain from the cores: {N / serial:,.0f} '
        f'samples/s) and read + solve / {cores} + write (the solve on all {cores} cores: '
        f'{N / idle:,.0f} samples/s); under load the wall time above is longer than both.',
        '',
        f'For scale, on the same file: the `mcap` Python reader alone iterates '
        f'{count} records in {t_mcap:.2f} s ({count / t_mcap:,.0f} messages/s, no '
        f'decoding); `mcap_ros2` decodes JointState at {decoded / t_ros2:,.0f} messages/s.',
    ]
    text = '\n'.join(lines) + '\n'
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
