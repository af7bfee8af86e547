#!/usr/bin/env python3
"""
Benchmark of fusion_node against a bare rclpy relay, in one run.

Three processes per measurement: a publisher of ``cable_lengths`` /
``cable_angles`` pairs at a fixed rate (stamped with the publish time), the node
under test, and this script as the subscriber of ``pose`` in another process.
Measured per subject: stamp-to-received latency at the subscriber (p50, p99),
pairs lost (sent minus poses received), the subject's CPU use (psutil, % of one
core) and the highest rate it sustains (>= 99 % of the pairs out, p99 latency
under 5 ms).  The relay receives both JointState topics and publishes one
PoseWithCovarianceStamped per angles message with the same stamp and the same
executor; it is the floor that rclpy itself costs here.  A last pair of runs
publishes the lengths only (the angle topic silent, as when the angle sensors
fail), on the default and the 4-cable robot: the node estimates from lengths
alone once ``stale_timeout_s`` has passed without angles.

DDS stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) on a private
domain (``--domain-id``, default 230), logs under a temporary folder.

``--spatial`` runs only the spatial comparison instead: fusion_node at 1 kHz
pairs on the planar 4-cable robot and on the 8-cable spatial robot
(config/spatial_frame_8.yaml: 8 lengths + 16 gimbal joints per pair, 6-DOF
pose with its 6x6 covariance), back to back; pairs lost and the CPU of the
spatial case relative to the planar one (target: 0 lost, within 1.3x).

Usage::

    .venv/bin/python bench/bench_node.py [--duration-s 10] [--quick] [--out docs/bench_node.md]
    .venv/bin/python bench/bench_node.py --spatial [--duration-s 10] \
        [--out docs/bench_spatial_node.md]
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

from _isolation import isolate   # bench/ is on sys.path: scripts run from there

REPO = Path(__file__).resolve().parent.parent
NS = '/bench'


def _isolate(domain_id, tmp):
    """Loopback-only DDS on a private domain, logs under ``tmp``, before rclpy loads."""
    isolate(domain_id, tmp)


# --------------------------------------------------------------------- child roles
def run_publisher(rate_hz, duration_s, geometry_file=None, lengths_only=False,
                  stamps_file=None):
    """Publish lengths/angles pairs of a moving platform; print the count sent."""
    import numpy as np
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from cdpm_fk import default_geometry_file, Geometry
    from cdpm_fk.ros.qos import SENSOR_OUT_QOS

    rclpy.init()
    node = Node('bench_publisher', namespace=NS)
    pub_l = node.create_publisher(JointState, 'cable_lengths', SENSOR_OUT_QOS)
    pub_a = node.create_publisher(JointState, 'cable_angles', SENSOR_OUT_QOS)
    deadline = time.monotonic() + 20.0
    while (pub_l.get_subscription_count() < 1 or pub_a.get_subscription_count() < 1) \
            and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)                # let the subject's pose connection settle too
    g = Geometry.from_yaml(geometry_file or default_geometry_file())
    rng = np.random.default_rng(0)
    count = int(rate_hz * duration_s)
    k_t = np.arange(count) / rate_hz
    if g.anchors.shape[1] == 3:         # spatial: the simulator's default 6-DOF Lissajous
        from cdpm_fk.sim.simulation import parse_trajectory
        poses = parse_trajectory('lissajous', g)(k_t)
        L, T = g.inverse_kinematics(poses)
        L = L + rng.normal(0.0, g.length_stddev, L.shape)
        A = g.angles_to_joints(T + rng.normal(0.0, g.angle_stddev, T.shape))
    else:
        cx, cy = (np.mean(w) for w in g.workspace)
        poses = np.column_stack([cx + 0.3 * np.cos(k_t), cy + 0.3 * np.sin(k_t),
                                 0.2 * np.sin(0.5 * k_t)])
        L, T = g.inverse_kinematics(poses)
        L = L + rng.normal(0.0, g.length_stddev, L.shape)
        A = g.theta_to_arm(T + rng.normal(0.0, g.angle_stddev, T.shape))
    ml, ma = JointState(), JointState()
    ml.name, ma.name = list(g.length_joints), list(g.angle_joints)
    clock = node.get_clock()
    sent_ns = np.zeros(count, dtype=np.int64)
    t0 = time.perf_counter()
    for k in range(count):
        wait = t0 + k / rate_hz - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        now = clock.now()
        sent_ns[k] = now.nanoseconds
        stamp = now.to_msg()
        ml.header.stamp = stamp
        ma.header.stamp = stamp
        ml.position = L[k].tolist()
        ma.position = A[k].tolist()
        pub_l.publish(ml)
        if not lengths_only:
            pub_a.publish(ma)
    achieved = count / (time.perf_counter() - t0)
    if stamps_file:
        np.save(stamps_file, sent_ns)
    print(f'SENT {count} {achieved:.1f}', flush=True)
    time.sleep(0.5)                # keep the writers alive while reliable data drains
    node.destroy_node()
    rclpy.try_shutdown()


def run_relay():
    """Bare rclpy relay: both JointState topics in, one pose per angles message out."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from cdpm_fk.ros.fusion_node import make_executor, spin
    from cdpm_fk.ros.qos import POSE_QOS, sensor_in_qos

    rclpy.init()
    node = Node('bench_relay', namespace=NS)
    pub = node.create_publisher(PoseWithCovarianceStamped, 'pose', POSE_QOS)
    out = PoseWithCovarianceStamped()
    out.header.frame_id = 'cdpm_base'

    def on_angles(msg):
        out.header.stamp = msg.header.stamp
        out.pose.pose.position.x = msg.position[0]
        pub.publish(out)

    node.create_subscription(JointState, 'cable_lengths', lambda m: None, sensor_in_qos(10))
    node.create_subscription(JointState, 'cable_angles', on_angles, sensor_in_qos(10))
    executor = make_executor()
    executor.add_node(node)
    try:
        spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# --------------------------------------------------------------------- measurement
def measure(subject, rate_hz, duration_s, tmp, *, geometry_file=None, lengths_only=False):
    """Run one subject at one rate; return a dict of figures."""
    import numpy as np
    import psutil
    from geometry_msgs.msg import PoseWithCovarianceStamped
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from cdpm_fk.ros.conversions import stamp_to_ns
    from cdpm_fk.ros.fusion_node import make_executor

    py = sys.executable
    if subject == 'fusion_node':
        argv = [py, '-m', 'cdpm_fk.ros.fusion_node', '--ros-args', '-r', f'__ns:={NS}',
                '-r', f'/diagnostics:={NS}/diagnostics', '-p', 'warn_period_s:=60.0']
        if geometry_file:
            argv += ['-p', f'geometry_file:={geometry_file}']
    else:
        argv = [py, str(Path(__file__).resolve()), '--role', 'relay']
    tag = f'{subject}_{rate_hz}' + ('_lengths_only' if lengths_only else '')
    stamps_file = Path(tmp) / f'{tag}_sent.npy'
    log = open(Path(tmp) / f'{tag}.log', 'w')
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = Node('bench_subscriber', context=ctx)
    stamps, latencies = [], []

    def on_pose(msg):
        now = time.time_ns()
        t = stamp_to_ns(msg.header.stamp)
        stamps.append(t)
        latencies.append(now - t)

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                     reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(PoseWithCovarianceStamped, f'{NS}/pose', on_pose, qos)
    executor = make_executor(context=ctx)
    executor.add_node(node)
    pub = None
    try:
        deadline = time.monotonic() + 30.0
        while node.count_publishers(f'{NS}/pose') < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        pub = subprocess.Popen([py, str(Path(__file__).resolve()), '--role', 'publisher',
                                '--rate-hz', str(rate_hz), '--duration-s', str(duration_s)]
                               + (['--geometry-file', str(geometry_file)] if geometry_file
                                  else [])
                               + (['--lengths-only', '--stamps-file', str(stamps_file)]
                                  if lengths_only else []),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ps = psutil.Process(proc.pid)
        cpu0, wall0 = None, None
        t_end = time.monotonic() + duration_s + 30.0
        while pub.poll() is None and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.01)
            if cpu0 is None and stamps:                  # the stream has started
                c = ps.cpu_times()
                cpu0, wall0 = c.user + c.system, time.monotonic()
        c = ps.cpu_times()
        cpu1, wall1 = c.user + c.system, time.monotonic()
        drain = time.monotonic() + 1.0
        while time.monotonic() < drain:
            executor.spin_once(timeout_sec=0.01)
        out = pub.communicate(timeout=10)[0]
        sent_line = [ln for ln in out.splitlines() if ln.startswith('SENT')]
        sent, achieved = (int(sent_line[0].split()[1]), float(sent_line[0].split()[2])) \
            if sent_line else (0, 0.0)
    finally:
        if pub is not None and pub.poll() is None:
            pub.kill()
        proc.send_signal(2)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    lat_ms = np.array(latencies) / 1e6
    received = len(set(stamps))
    if lengths_only and stamps:
        # the node waits stale_timeout_s for angles before it estimates from lengths
        # alone: count what was sent from the first pose on
        sent = int(np.count_nonzero(np.load(stamps_file) >= min(stamps)))
    return dict(
        subject=subject, rate_hz=rate_hz, sent=sent, achieved_hz=achieved, received=received,
        lost=max(sent - received, 0), lengths_only=lengths_only,
        robot=Path(geometry_file).stem if geometry_file else 'default_robot',
        p50_ms=float(np.percentile(lat_ms, 50)) if lat_ms.size else float('nan'),
        p99_ms=float(np.percentile(lat_ms, 99)) if lat_ms.size else float('nan'),
        cpu_pct=(100.0 * (cpu1 - cpu0) / (wall1 - wall0)) if cpu0 is not None else float('nan'),
    )


def sustained(r):
    """Whether a run kept up: >= 99 % of the pairs out and p99 latency under 5 ms."""
    return r['sent'] > 0 and r['received'] >= 0.99 * r['sent'] and r['p99_ms'] < 5.0


def _ratio(a, b):
    return f'{a / b:.2f}' if b else 'n/a'


def report(base, sweep, duration_s, silent=()):
    """Markdown tables of the 1 kHz figures, the rate sweep and the lengths-only runs."""
    node, relay = base['fusion_node'], base['relay']
    max_rate = {}
    for subj in ('fusion_node', 'relay'):
        ok = [r['rate_hz'] for r in list(base.values()) + sweep
              if r['subject'] == subj and sustained(r)]
        max_rate[subj] = max(ok) if ok else 0
    lines = [
        f'### fusion_node vs bare rclpy relay ({duration_s:g} s at 1 kHz pairs, '
        f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end)',
        '',
        '| figure | fusion_node | bare relay | ratio node/relay | target |',
        '|---|---|---|---|---|',
        f"| latency p50 [ms] | {node['p50_ms']:.3f} | {relay['p50_ms']:.3f} | "
        f"{_ratio(node['p50_ms'], relay['p50_ms'])} | <= 0.3 |",
        f"| latency p99 [ms] | {node['p99_ms']:.3f} | {relay['p99_ms']:.3f} | "
        f"{_ratio(node['p99_ms'], relay['p99_ms'])} | <= 1 |",
        f"| pairs lost | {node['lost']} of {node['sent']} | {relay['lost']} of "
        f"{relay['sent']} | - | 0 |",
        f"| CPU [% of one core] | {node['cpu_pct']:.1f} | {relay['cpu_pct']:.1f} | "
        f"{_ratio(node['cpu_pct'], relay['cpu_pct'])} | <= 30 |",
        f"| max sustained rate [Hz] | {max_rate['fusion_node']} | {max_rate['relay']} | "
        f"{_ratio(max_rate['fusion_node'], max_rate['relay'])} | >= 5000 |",
        '',
        'Rate sweep (sustained: >= 99 % of pairs out and p99 < 5 ms):',
        '',
        '| subject | rate [Hz] | achieved by publisher [Hz] | sent | received | '
        'p50 [ms] | p99 [ms] | CPU [%] | sustained |',
        '|---|---|---|---|---|---|---|---|---|',
    ]
    for r in list(base.values()) + sweep:
        lines.append(f"| {r['subject']} | {r['rate_hz']} | {r['achieved_hz']:.0f} | "
                     f"{r['sent']} | {r['received']} | {r['p50_ms']:.3f} | "
                     f"{r['p99_ms']:.3f} | {r['cpu_pct']:.1f} | "
                     f"{'yes' if sustained(r) else 'no'} |")
    if silent:
        lines += ['', 'Angle topic silent (lengths only, 1 kHz; pairs counted from the first '
                  'pose on, which comes `stale_timeout_s` after the first lengths):', '',
                  '| robot | sent | received | lost | p50 [ms] | p99 [ms] | CPU [%] | '
                  'sustained |', '|---|---|---|---|---|---|---|---|']
        for r in silent:
            lines.append(f"| {r['robot']} | {r['sent']} | {r['received']} | {r['lost']} | "
                         f"{r['p50_ms']:.3f} | {r['p99_ms']:.3f} | {r['cpu_pct']:.1f} | "
                         f"{'yes' if sustained(r) else 'no'} |")
    return '\n'.join(lines) + '\n'


def report_spatial(runs, duration_s):
    """Markdown table of the planar 4-cable vs spatial 8-cable runs at 1 kHz."""
    planar = [r for r in runs if r['robot'] == 'four_cable_robot']
    lines = [
        f'### fusion_node at 1 kHz pairs: planar 4-cable vs spatial 8-cable '
        f'({duration_s:g} s each, {os.cpu_count()} cores, load average '
        f'{os.getloadavg()[0]:.1f} at the end)',
        '',
        '| robot | DOF | joints per pair | sent | received | lost | p50 [ms] | p99 [ms] | '
        'CPU [% of one core] | CPU / planar 4-cable | target |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    ratios = []
    for k, r in enumerate(runs):
        spatial = r['robot'] != 'four_cable_robot'
        # each spatial run against the planar run just before it (same load)
        base = [p for p in runs[:k] if p['robot'] == 'four_cable_robot']
        ratio = r['cpu_pct'] / base[-1]['cpu_pct'] if base and spatial else None
        if ratio is not None:
            ratios.append(ratio)
        lines.append(f"| {r['robot']} | {6 if spatial else 3} | {r['joints']} | {r['sent']} | "
                     f"{r['received']} | {r['lost']} | {r['p50_ms']:.3f} | "
                     f"{r['p99_ms']:.3f} | {r['cpu_pct']:.1f} | "
                     f"{f'{ratio:.2f}' if ratio is not None else '-'} | "
                     f"{'0 lost, <= 1.3' if spatial else '-'} |")
    if ratios and planar:
        lost = {rb: sum(r['lost'] for r in runs if r['robot'] == rb)
                for rb in dict.fromkeys(r['robot'] for r in runs)}
        lines += ['', f'Median CPU ratio spatial / planar over {len(ratios)} pair(s) of runs: '
                  f'{sorted(ratios)[len(ratios) // 2]:.2f}; pairs lost in all: '
                  + ', '.join(f'{rb} {n}' for rb, n in lost.items()) + '.']
    return '\n'.join(lines) + '\n'


def main_spatial(args):
    """``--spatial``: the planar 4-cable and the spatial 8-cable robot at 1 kHz."""
    from cdpm_fk import Geometry
    runs = []
    with tempfile.TemporaryDirectory(prefix='bench_node_') as tmp:
        _isolate(args.domain_id, tmp)
        for yaml in ('four_cable_robot.yaml', 'spatial_frame_8.yaml') * args.repeat:
            path = REPO / 'config' / yaml
            g = Geometry.from_yaml(path)
            r = measure('fusion_node', 1000, args.duration_s, tmp, geometry_file=path)
            r['joints'] = len(g.length_joints) + len(g.angle_joints)
            runs.append(r)
    text = report_spatial(runs, args.duration_s)
    sys.stdout.write(text)
    if args.out:
        Path(args.out).write_text(
            '# fusion_node benchmark: spatial 8-cable robot\n\nCommand: `.venv/bin/python '
            f'bench/bench_node.py --spatial --duration-s {args.duration_s:g} '
            f'--repeat {args.repeat} --out '
            f'{args.out}`\n\n' + text)
    return 0


def main(argv=None):
    """Command line: run the benchmark (or one child role)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--role', choices=('bench', 'publisher', 'relay'), default='bench')
    parser.add_argument('--rate-hz', type=float, default=1000.0)
    parser.add_argument('--duration-s', type=float, default=10.0,
                        help='seconds per 1 kHz measurement (the sweep uses a third)')
    parser.add_argument('--rates', default='2000,5000',
                        help='rates of the sustained-rate sweep [Hz]')
    parser.add_argument('--domain-id', type=int, default=230)
    parser.add_argument('--out', help='also write the markdown to this file')
    parser.add_argument('--quick', action='store_true',
                        help='3 s per measurement and no rate sweep (make bench uses neither)')
    parser.add_argument('--spatial', action='store_true',
                        help='only the planar 4-cable vs spatial 8-cable comparison at 1 kHz')
    parser.add_argument('--repeat', type=int, default=1,
                        help='with --spatial: alternate the two robots this many times')
    parser.add_argument('--geometry-file', help=argparse.SUPPRESS)     # publisher role
    parser.add_argument('--lengths-only', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--stamps-file', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        return run_publisher(args.rate_hz, args.duration_s, args.geometry_file,
                             args.lengths_only, args.stamps_file)
    if args.role == 'relay':
        return run_relay()
    if args.spatial:
        return main_spatial(args)
    if args.quick:
        args.duration_s, args.rates = 3.0, ''
    with tempfile.TemporaryDirectory(prefix='bench_node_') as tmp:
        _isolate(args.domain_id, tmp)
        base = {s: measure(s, 1000, args.duration_s, tmp) for s in ('fusion_node', 'relay')}
        sweep = []
        for rate in [int(r) for r in args.rates.split(',') if r]:
            for s in ('fusion_node', 'relay'):
                sweep.append(measure(s, rate, max(args.duration_s / 3.0, 2.0), tmp))
        silent = [measure('fusion_node', 1000, max(args.duration_s / 2.0, 3.0), tmp,
                          geometry_file=REPO / 'config' / yaml, lengths_only=True)
                  for yaml in ('default_robot.yaml', 'four_cable_robot.yaml')]
    text = report(base, sweep, args.duration_s, silent)
    sys.stdout.write(text)
    if args.out:
        opts = (' --quick' if args.quick else
                f' --duration-s {args.duration_s:g}' if args.duration_s != 10 else '')
        Path(args.out).write_text('# fusion_node benchmark\n\nCommand: `.venv/bin/python '
                                  f'bench/bench_node.py{opts} --out {args.out}`\n\n' + text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
