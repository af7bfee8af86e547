#!/usr/bin/env python3
r"""
Soak benchmark: sim_sensor_node + fusion_node at 1 kHz for 10 minutes (not a test).

Two child processes (``python -m cdpm_fk.ros.sim_sensor_node`` at ``--rate-hz``,
``python -m cdpm_fk.ros.fusion_node``) on the default robot, and this script as the
subscriber of ``pose``, ``ground_truth`` and the fusion node's diagnostics.
Measured:

* resident memory (RSS, psutil) of the fusion node every 10 s; the growth is
  the last sample minus the one at 60 s (after imports, DDS discovery and the
  first allocations have settled), and the last minus the first;
* stamp-to-received latency of ``pose`` at this subscriber (the pose stamp is
  the measurement time, the sim's clock at the sample), p50 / p99 per minute;
* lost pairs: ground-truth samples (one per sim tick, the same stamp as both
  sensor messages) from the first pose on with no pose of that stamp; the fusion
  node's own ``unpaired_dropped_*`` and ``late_dropped`` counters; CPU of both
  children per minute.

DDS stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) on a private
domain (``--domain-id``, default 191), set here before rclpy loads; ROS logs in
a temporary folder.

Usage::

    .venv/bin/python bench/soak.py [--duration-s 600] [--rate-hz 1000] \\
        [--out docs/soak.md]
"""

import argparse
import os
from pathlib import Path
import platform
import signal
import subprocess
import sys
import tempfile
import time

from _isolation import isolate   # bench/ is on sys.path: scripts run from there

REPO = Path(__file__).resolve().parent.parent
NS = '/soak'


def _isolate(domain_id, tmp):
    """Loopback-only DDS on a private domain, logs under ``tmp``, before rclpy loads."""
    isolate(domain_id, tmp)


def _percentile(values, q):
    import numpy as np
    return float(np.percentile(values, q)) if len(values) else float('nan')


def _start(module, args, log):
    return subprocess.Popen([sys.executable, '-m', module, '--ros-args', '-r',
                             f'__ns:={NS}'] + args, stdout=log, stderr=subprocess.STDOUT,
                            env=dict(os.environ))


def _stop(proc, timeout_s=10.0):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
    return proc.returncode


def soak(*, duration_s, rate_hz, geometry_file, tmp):
    """
    Run the soak and return its measurements.

    Returns
    -------
    dict
        ``minutes`` (list of per-minute rows), ``rss`` (list of (t_s, MB)),
        ``totals`` and the fusion node's last diagnostics values.

    """
    import numpy as np
    import psutil
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cdpm_fk.ros.conversions import stamp_to_ns

    logs = {k: open(Path(tmp) / f'{k}.log', 'w') for k in ('fusion', 'sim')}
    rclpy.init()
    node = Node('soak_monitor', namespace=NS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # receive time [ns] per pose stamp; truth stamps; last diagnostics
    pose_rx, truth = {}, []
    diag = {}
    # reliable, depth 1000: a briefly busy monitor must not lose samples and count
    # them as lost pairs
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(
        PoseWithCovarianceStamped, 'pose',
        lambda m: pose_rx.__setitem__(stamp_to_ns(m.header.stamp), time.time_ns()), qos)
    node.create_subscription(
        PoseStamped, 'ground_truth',
        lambda m: truth.append(stamp_to_ns(m.header.stamp)),
        qos)
    node.create_subscription(
        DiagnosticArray, 'diagnostics',
        lambda m: diag.update({kv.key: kv.value for kv in m.status[0].values}), 10)
    fusion_args = ['-p', f'geometry_file:={geometry_file}', '-p', 'qos_depth:=100',
                   '-r', f'/diagnostics:={NS}/diagnostics']
    fusion = _start('cdpm_fk.ros.fusion_node', fusion_args, logs['fusion'])
    sim = None
    try:
        deadline = time.monotonic() + 60.0
        while node.count_publishers(f'{NS}/pose') < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        sim = _start('cdpm_fk.ros.sim_sensor_node', ['-p', f'geometry_file:={geometry_file}',
                                                     '-p', f'rate_hz:={float(rate_hz)}',
                                                     '-p', 'seed:=1'], logs['sim'])
        deadline = time.monotonic() + 60.0
        while not pose_rx and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not pose_rx:
            raise RuntimeError('no pose within 60 s; see ' + str(Path(tmp) / 'fusion.log'))
        p_fusion, p_sim = psutil.Process(fusion.pid), psutil.Process(sim.pid)
        p_fusion.cpu_percent(None)
        p_sim.cpu_percent(None)
        t0 = time.monotonic()
        rss = [(0.0, p_fusion.memory_info().rss / 2 ** 20)]
        minutes = []
        next_rss, next_minute = 10.0, 60.0
        minute_start_truth = len(truth)
        diag_at_minute = dict(diag)

        def close_minute():
            nonlocal minute_start_truth, diag_at_minute
            minutes.append(dict(
                minute=len(minutes) + 1, truth_from=minute_start_truth,
                truth_to=len(truth), diag_before=diag_at_minute, diag_after=dict(diag),
                cpu_fusion=p_fusion.cpu_percent(None), cpu_sim=p_sim.cpu_percent(None),
                rss_mb=p_fusion.memory_info().rss / 2 ** 20, load=os.getloadavg()[0]))
            minute_start_truth = len(truth)
            diag_at_minute = dict(diag)

        while True:
            now = time.monotonic() - t0
            if now >= duration_s:
                break
            executor.spin_once(timeout_sec=0.01)
            if fusion.poll() is not None or sim.poll() is not None:
                raise RuntimeError('a child exited during the soak; logs in ' + str(tmp))
            if now >= next_rss:
                rss.append((round(next_rss), p_fusion.memory_info().rss / 2 ** 20))
                next_rss += 10.0
            if now >= next_minute:
                close_minute()
                next_minute += 60.0
        # let the last poses arrive, then stop the sim first and the fusion after it
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        if duration_s - (next_minute - 60.0) > 1.0:          # a last partial minute
            close_minute()
        if rss[-1][0] < round(duration_s):
            rss.append((round(duration_s), p_fusion.memory_info().rss / 2 ** 20))
    finally:
        rc_sim = _stop(sim) if sim is not None else None
        rc_fusion = _stop(fusion)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        for f in logs.values():
            f.close()

    first_pose = min(pose_rx)
    last_truth_ok = truth[-1] - 200_000_000 if truth else 0      # the last 0.2 s may be in flight
    rows = []
    for m in minutes:
        stamps = [s for s in truth[m['truth_from']:m['truth_to']]
                  if first_pose <= s <= last_truth_ok]
        lat = np.array([pose_rx[s] - s for s in stamps if s in pose_rx]) * 1e-6
        lost = sum(1 for s in stamps if s not in pose_rx)
        d0, d1 = m['diag_before'], m['diag_after']

        def delta(key, d0=d0, d1=d1):
            return int(d1.get(key, 0)) - int(d0.get(key, 0))
        rows.append(dict(minute=m['minute'], samples=len(stamps), poses=len(lat), lost=lost,
                         p50_ms=_percentile(lat, 50), p99_ms=_percentile(lat, 99),
                         max_ms=float(lat.max()) if lat.size else float('nan'),
                         unpaired=delta('unpaired_dropped_lengths')
                         + delta('unpaired_dropped_angles'), late=delta('late_dropped'),
                         received=sum(int(x) for x in d1.get('messages_received', '0').split())
                         - sum(int(x) for x in d0.get('messages_received', '0').split()),
                         cpu_fusion=m['cpu_fusion'], cpu_sim=m['cpu_sim'], rss_mb=m['rss_mb'],
                         load=m['load']))
    return dict(minutes=rows, rss=rss, diag=diag, rc=(rc_sim, rc_fusion),
                truth_rate_hz=len(truth) / max((truth[-1] - truth[0]) * 1e-9, 1e-9))


def report(result, *, command, duration_s, rate_hz, geometry_file):
    """Format the soak result as markdown."""
    rows, rss = result['minutes'], result['rss']
    rss_at = dict(rss)
    base_t = 60 if 60 in rss_at else rss[0][0]
    growth_settled = rss[-1][1] - rss_at[base_t]
    growth_all = rss[-1][1] - rss[0][1]
    lost = sum(r['lost'] for r in rows)
    samples = sum(r['samples'] for r in rows)
    d = result['diag']
    lines = [
        '# Soak: sim_sensor_node + fusion_node',
        '',
        f'Command: `{command}`',
        '',
        f'{duration_s:g} s at {rate_hz:g} Hz (sim achieved {result["truth_rate_hz"]:.0f} Hz '
        f'of ground truth), robot `{Path(geometry_file).relative_to(REPO)}`; '
        f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, {platform.node()}, '
        f'{os.cpu_count()} cores shared with other work (load average at the end '
        f'{os.getloadavg()[0]:.2f}); Python {platform.python_version()}.',
        '',
        f'- fusion node RSS: {rss[0][1]:.1f} MB at the first pose, {rss_at[base_t]:.1f} MB at '
        f'{base_t} s, {rss[-1][1]:.1f} MB at the end: growth **{growth_settled:+.2f} MB** '
        f'after {base_t} s ({growth_all:+.2f} MB in all; target < 5 MB)',
        f'- latency (pose stamp to receipt here): p99 first minute '
        f'{rows[0]["p99_ms"]:.2f} ms, last minute {rows[-1]["p99_ms"]:.2f} ms',
        f'- lost pairs: **{lost}** of {samples} ground-truth samples without a pose; fusion '
        f'node counters at the end: unpaired_dropped '
        f'{d.get("unpaired_dropped_lengths", "?")} lengths / '
        f'{d.get("unpaired_dropped_angles", "?")} angles, late_dropped '
        f'{d.get("late_dropped", "?")}, poses_published {d.get("poses_published", "?")}, '
        f'internal_errors {d.get("internal_errors", "?")}, '
        f'estimator_errors {d.get("estimator_errors", "?")}',
        f'- exit codes after SIGINT: sim {result["rc"][0]}, fusion {result["rc"][1]}',
        '',
        'Per minute: ground-truth samples, poses matched to them, lost (samples without a '
        'pose), latency, JointState messages the fusion node received (both topics), its '
        'unpaired and late drops, CPU (% of one core), RSS, and the 1-minute load average '
        'of the machine.',
        '',
        '| minute | samples | poses | lost | p50 [ms] | p99 [ms] | max [ms] | received '
        '| unpaired | late | CPU fusion [%] | CPU sim [%] | RSS fusion [MB] | load |',
        '|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for r in rows:
        lines.append(f'| {r["minute"]} | {r["samples"]} | {r["poses"]} | {r["lost"]} | '
                     f'{r["p50_ms"]:.2f} | {r["p99_ms"]:.2f} | {r["max_ms"]:.1f} | '
                     f'{r["received"]} | {r["unpaired"]} | {r["late"]} | '
                     f'{r["cpu_fusion"]:.0f} | {r["cpu_sim"]:.0f} | {r["rss_mb"]:.1f} | '
                     f'{r["load"]:.1f} |')
    lines += ['', 'RSS of the fusion node every 10 s [MB]:', '',
              '| t [s] | ' + ' | '.join(f'{t:g}' for t, _ in rss) + ' |',
              '|---' * (len(rss) + 1) + '|',
              '| RSS | ' + ' | '.join(f'{m:.1f}' for _, m in rss) + ' |', '']
    return '\n'.join(lines)


def main(argv=None):
    """Run the soak; print the markdown table and write it to ``--out`` if given."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration-s', type=float, default=600.0)
    ap.add_argument('--rate-hz', type=float, default=1000.0)
    ap.add_argument('--geometry-file', default=str(REPO / 'config' / 'default_robot.yaml'))
    ap.add_argument('--domain-id', type=int, default=191, help='ROS_DOMAIN_ID (190-199)')
    ap.add_argument('--out', help='also write the markdown here (e.g. docs/soak.md)')
    args = ap.parse_args(argv)
    if args.duration_s < 60:
        ap.error('--duration-s: at least 60 (one row per minute)')
    with tempfile.TemporaryDirectory(prefix='cdpm_soak_') as tmp:
        _isolate(args.domain_id, tmp)
        result = soak(duration_s=args.duration_s, rate_hz=args.rate_hz,
                      geometry_file=args.geometry_file, tmp=tmp)
    command = '.venv/bin/python bench/soak.py ' + ' '.join(argv if argv is not None
                                                           else sys.argv[1:])
    text = report(result, command=command.strip(), duration_s=args.duration_s,
                  rate_hz=args.rate_hz, geometry_file=args.geometry_file)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
