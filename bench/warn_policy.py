#!/usr/bin/env python3
r"""
WARN policy benchmark (not a test): WARN lines of fusion_node in a long fault-free run.

sim_sensor_node (``--rate-hz``, default 200) and fusion_node run as child
processes on the default robot for ``--duration-s`` (default 300); this script
subscribes to the fusion node's diagnostics.  Reported: the WARN / ERROR lines
fusion_node logged, and from its last diagnostics the estimates, the
exclusions and failed chi-square tests (at the 1e-3 false-alarm rate: DEBUG,
not WARN) and the integrity alarms.  With ``--stuck-at-s T`` the angle sensor
of cable_2 sticks at T s instead: the delay from T to the first integrity WARN
is reported (log time of the WARN minus the sim's first sample plus T).

Usage::

    .venv/bin/python bench/warn_policy.py [--duration-s 300] [--rate-hz 200]
        [--stuck-at-s 10] [--domain-id 194]
"""

import argparse
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

from _isolation import isolate   # bench/ is on sys.path: scripts run from there

LOG_TIME = re.compile(r'^\[(\w+)\] \[(\d+\.\d+)\] \[[^\]]*\]: (.*)$')


def main():
    """Run and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration-s', type=float, default=300.0)
    ap.add_argument('--rate-hz', type=float, default=200.0)
    ap.add_argument('--stuck-at-s', type=float, default=None)
    ap.add_argument('--domain-id', type=int, default=194)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix='cdpm_warn_') as tmp:
        isolate(a.domain_id, tmp)
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        ns = '/warn_bench'
        common = ['--ros-args', '-r', f'__ns:={ns}', '-r', f'/diagnostics:={ns}/diagnostics']
        logs = {n: Path(tmp) / f'{n}.log' for n in ('fusion', 'sim')}
        faults = ([] if a.stuck_at_s is None else
                  ['-p', f'faults:=stuck angles cable_2 start_s={a.stuck_at_s}'])
        procs = {}
        with open(logs['fusion'], 'w') as log:
            procs['fusion'] = subprocess.Popen(
                [sys.executable, '-m', 'cdpm_fk.ros.fusion_node'] + common,
                stdout=log, stderr=subprocess.STDOUT)
        rclpy.init()
        node = rclpy.create_node('warn_bench', namespace=ns)
        last = {}

        def on_diag(msg):
            for s in msg.status:
                if s.name.endswith('fusion_node: pose estimate'):
                    last.update({kv.key: kv.value for kv in s.values})
        node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 10)
        time.sleep(2.0)                                   # fusion up before the data
        with open(logs['sim'], 'w') as log:
            procs['sim'] = subprocess.Popen(
                [sys.executable, '-m', 'cdpm_fk.ros.sim_sensor_node'] + common
                + ['-p', f'rate_hz:={a.rate_hz}', '-p', 'seed:=11'] + faults,
                stdout=log, stderr=subprocess.STDOUT)
        t_end = time.monotonic() + a.duration_s + 3.0
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.1)
        for p in (procs['sim'], procs['fusion']):
            p.send_signal(2)
            p.wait(timeout=20)
        node.destroy_node()
        rclpy.shutdown()
        fusion = logs['fusion'].read_text(errors='replace').splitlines()
        sim = logs['sim'].read_text(errors='replace').splitlines()
    parsed = [m.groups() for m in map(LOG_TIME.match, fusion) if m]
    warns = [(float(t), text) for lvl, t, text in parsed if lvl == 'WARN']
    errors = [(float(t), text) for lvl, t, text in parsed if lvl in ('ERROR', 'FATAL')]
    what = ('fault-free' if a.stuck_at_s is None
            else f'cable_2 angle stuck at {a.stuck_at_s:g} s')
    print(f'{a.duration_s:g} s at {a.rate_hz:g} Hz, {what}:')
    print(f'  fusion_node WARN lines: {len(warns)}, ERROR/FATAL lines: {len(errors)}')
    for key in ('poses_published', 'excluded_estimates', 'inconsistent_estimates',
                'integrity_alarms', 'integrity_window'):
        print(f'  {key}: {last.get(key, "?")}')
    for t, text in warns[:5]:
        print(f'  WARN: {text}')
    if a.stuck_at_s is not None:
        start = next(float(m.group(2)) for m in map(LOG_TIME.match, sim)
                     if m and 'simulating' in m.group(3))
        alarm = [t for t, text in warns if 'excluded as a gross fault' in text
                 or 'failed the integrity test' in text]
        if alarm:
            print(f'  first integrity WARN {alarm[0] - start - a.stuck_at_s:.2f} s after the '
                  f'fault onset (sim start logged at its first sample, +-10 ms)')
        else:
            print('  no integrity WARN')
    return 0


if __name__ == '__main__':
    sys.exit(main())
