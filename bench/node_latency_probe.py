#!/usr/bin/env python3
"""
Where fusion_node's latency at 1 kHz goes: an instrumented node beside two relays.

One stream of 1 kHz lengths/angles pairs (the publisher of ``bench_node.py``)
feeds, at the same time, three subjects: fusion_node with probes, the relay of
``bench_node.py`` with the node's input history (50) and the same relay with
the history the benchmark used before (10).  Per subject: pairs lost, latency
p50 / p99 / max at the subscriber.  For the node, from probes inside it
(``time.time_ns`` around each input callback, ``gc.callbacks``, the
diagnostics timer callback):

- the latency of its poses split into stamp -> input callback entry (transport
  and the time the message waits in the node's queue), callback work
  (parse, estimate, publish) and callback exit -> receipt, for all poses and
  for the slowest 1 %;
- garbage collections during the stream per generation (count, longest);
- the diagnostics timer callback (count, mean, longest).

Usage::

    .venv/bin/python bench/node_latency_probe.py [--duration-s 10] [--runs 3] [--domain-id 232]
"""

import argparse
import os
from pathlib import Path
import sys
import tempfile

from _isolation import isolate   # bench/ is on sys.path: scripts run from there

import bench_node

HERE = Path(__file__).resolve()


def run_probed_node(out_file, ros_args):
    """fusion_node with probes; write them to ``out_file`` (npz) at exit."""
    import atexit
    import gc
    import struct
    import time

    import numpy as np

    from cdpm_fk.ros import fusion_node as fn

    calls, collections, diags, started = [], [], [], [0]
    stamp = struct.Struct('<iI').unpack_from

    def on_gc(phase, info):
        if phase == 'start':
            started[0] = time.time_ns()
        else:
            collections.append((started[0], time.time_ns(), info['generation']))

    gc.callbacks.append(on_gc)
    on_serialized, publish_diagnostics = (fn.FusionLogic._on_serialized,
                                          fn.FusionLogic._publish_diagnostics)

    def probed_input(self, data, topic):
        t0 = time.time_ns()
        on_serialized(self, data, topic)
        sec, nanosec = stamp(data, 4)
        calls.append((t0, sec * 1_000_000_000 + nanosec, time.time_ns(), topic))

    def probed_diagnostics(self):
        t0 = time.time_ns()
        publish_diagnostics(self)
        diags.append((t0, time.time_ns()))

    fn.FusionLogic._on_serialized = probed_input
    fn.FusionLogic._publish_diagnostics = probed_diagnostics

    def dump():
        np.savez(out_file, calls=np.array(calls, dtype=np.int64).reshape(-1, 4),
                 gc=np.array(collections, dtype=np.int64).reshape(-1, 3),
                 diag=np.array(diags, dtype=np.int64).reshape(-1, 2))
    atexit.register(dump)
    return fn.main(['--ros-args'] + ros_args)


def _pct(x, q):
    import numpy as np
    return float(np.percentile(x, q)) if len(x) else float('nan')


def analyse(results, probe_file):
    """Markdown lines of one run: every subject, then the node's split and pauses."""
    import numpy as np
    lines = []
    for s, r in results.items():
        lat = (r['received_ns'] - r['stamps_ns']) / 1e6
        lines.append(f"| {s} | {r['load']:.1f} | {r['lost']} of {r['sent']} | "
                     f"{r['p50_ms']:.3f} | {r['p99_ms']:.3f} | "
                     f"{lat.max() if lat.size else float('nan'):.1f} | {r['cpu_pct']:.1f} |")
    p = np.load(probe_file)
    calls, gcs, diag = p['calls'], p['gc'], p['diag']
    node = results['fusion_node_probed']
    stamps, received = node['stamps_ns'], node['received_ns']
    t_first, t_last = stamps.min(), received.max()
    angles = calls[calls[:, 3] == 1]
    row = {int(s): k for k, s in enumerate(angles[:, 1])}
    k = np.array([row.get(int(s), -1) for s in stamps])
    ok = k >= 0
    a = angles[k[ok]]
    parts = {'stamp -> callback entry': (a[:, 0] - a[:, 1]) / 1e6,
             'callback work': (a[:, 2] - a[:, 0]) / 1e6,
             'callback exit -> receipt': (received[ok] - a[:, 2]) / 1e6}
    total = (received[ok] - stamps[ok]) / 1e6
    slow = total >= _pct(total, 99)
    split = ['', '| node latency part [ms] | p50 | p99 | mean over the slowest 1 % |',
             '|---|---|---|---|']
    for name, x in parts.items():
        split.append(f'| {name} | {_pct(x, 50):.3f} | {_pct(x, 99):.3f} | '
                     f'{x[slow].mean() if slow.any() else float("nan"):.3f} |')
    in_stream = (gcs[:, 0] >= t_first) & (gcs[:, 1] <= t_last)
    pauses = []
    for gen in range(3):
        during = gcs[in_stream & (gcs[:, 2] == gen)]
        before = gcs[(gcs[:, 1] < t_first) & (gcs[:, 2] == gen)]
        d, b = ((x[:, 1] - x[:, 0]) / 1e6 for x in (during, before))
        pauses.append(f'gen {gen}: {d.size} in the stream (longest '
                      f'{d.max() if d.size else 0.0:.2f} ms), {b.size} before it '
                      f'(longest {b.max() if b.size else 0.0:.1f} ms)')
    # per second of the stream: pairs lost and median latency of each subject (episodes
    # that hit every subject at once are the machine's)
    t0 = min(int(r['stamps_ns'].min()) for r in results.values() if r['stamps_ns'].size)
    seconds = range(int(max(r['duration_s'] for r in results.values()) + 0.5))
    split += ['', '| per second of the stream | ' + ' | '.join(str(k + 1) for k in seconds)
              + ' |', '|---|' + '---|' * len(seconds)]
    for s, r in results.items():
        t = (r['stamps_ns'] - t0) // 1_000_000_000
        lat = (r['received_ns'] - r['stamps_ns']) / 1e6
        got = [int(np.count_nonzero(t == k)) for k in seconds]
        med = [f'{np.median(lat[t == k]):.0f}' if n else '-' for k, n in zip(seconds, got)]
        split.append(f'| {s}: lost / p50 [ms] | '
                     + ' | '.join(f'{max(1000 - n, 0)} / {m}' for n, m in zip(got, med)) + ' |')
    dd = (diag[:, 1] - diag[:, 0]) / 1e6
    split += ['', 'Garbage collections of the node: ' + '; '.join(pauses) + '.',
              f'Diagnostics timer callbacks: {dd.size}, mean {dd.mean() if dd.size else 0:.2f} '
              f'ms, longest {dd.max() if dd.size else 0:.2f} ms.']
    return lines, split


def main(argv=None):
    """Command line: run the probe (or the probed node)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--role', choices=('probe', 'node'), default='probe')
    parser.add_argument('--probe-file', help=argparse.SUPPRESS)
    parser.add_argument('--duration-s', type=float, default=10.0)
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--domain-id', type=int, default=232)
    args, rest = parser.parse_known_args(argv)
    if args.role == 'node':
        return run_probed_node(args.probe_file, rest)
    py = sys.executable
    out = [f'{args.runs} runs of {args.duration_s:g} s at 1 kHz pairs, {os.cpu_count()} cores; '
           f'command: `.venv/bin/python bench/node_latency_probe.py --duration-s '
           f'{args.duration_s:g} --runs {args.runs}`', '']
    print(out[0], flush=True)
    with tempfile.TemporaryDirectory(prefix='node_latency_probe_') as tmp:
        isolate(args.domain_id, tmp)
        for run in range(args.runs):
            probe_file = str(Path(tmp) / f'probe_{run}.npz')
            ns = bench_node.NS
            commands = {
                'fusion_node_probed': [
                    py, str(HERE), '--role', 'node', '--probe-file', probe_file, '-r',
                    f'__ns:={ns}', '-r', '__node:=fusion_node_probed',
                    '-r', 'pose:=pose_fusion_node_probed',
                    '-r', f'/diagnostics:={ns}/diagnostics_probed', '-p', 'warn_period_s:=60.0'],
                'relay_depth10': [py, str(HERE.parent / 'bench_node.py'), '--role', 'relay',
                                  '--pose-topic', 'pose_relay_depth10', '--depth', '10'],
            }
            results = bench_node.measure_group(
                ('fusion_node_probed', 'relay', 'relay_depth10'), 1000, args.duration_s, tmp,
                argv=commands, samples=True)
            for r in results.values():
                r['duration_s'] = args.duration_s
            lines, split = analyse(results, probe_file)
            text = [f'Run {run + 1}:', '',
                    '| subject | load average | lost | p50 [ms] | p99 [ms] | max [ms] | '
                    'CPU [%] |', '|---|---|---|---|---|---|---|'] + lines + split + ['']
            print('\n'.join(text), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
