#!/usr/bin/env python3
"""
Benchmark of fusion_node beside a bare rclpy relay, both on one stream.

A publisher of ``cable_lengths`` / ``cable_angles`` pairs at a fixed rate
(stamped with the publish time), the subjects, and this script as the subscriber
of their poses, each in its own process.  Measured per subject: stamp-to-received
latency at the subscriber (p50, p99), pairs lost (sent minus poses received),
the subject's CPU use (psutil, % of one core) and the highest rate it sustains
(>= 99 % of the pairs out, p99 latency under 5 ms).  The relay receives both
JointState topics and publishes one PoseWithCovarianceStamped per angles message
with the same stamp, executor and input QoS (history 50, the node's
``qos_depth``); it is the floor that rclpy itself costs here.

The machine is shared, so the 1 kHz comparison runs the node and the relay at
the same time on one stream (same messages, same load, CPU over the same
window), ``--repeat`` times (default 3), and reports every run and the median
of the node/relay ratios.  The rate sweep runs each subject alone.  The
silent-angle case (the angle sensors failed) also runs two nodes on one stream:
one reading both topics, one whose angle topic is remapped to a topic nobody
publishes, which estimates from the lengths alone once ``stale_timeout_s`` has
passed without angles; on the 4-cable and the default robot.

DDS stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) on a private
domain (``--domain-id``, default 230), logs under a temporary folder.

``--spatial`` runs only the spatial comparison instead: fusion_node at 1 kHz
pairs on the planar 4-cable robot and on the 8-cable spatial robot
(config/spatial_frame_8.yaml: 8 lengths + 16 gimbal joints per pair, 6-DOF
pose with its 6x6 covariance), back to back; pairs lost and the CPU of the
spatial case relative to the planar one (target: 0 lost, within 1.3x).

Usage::

    .venv/bin/python bench/bench_node.py [--duration-s 10] [--repeat 3] [--quick] \
        [--out docs/bench_node.md]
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
#: The fusion node's default input history (parameter ``qos_depth``), for the relay too.
NODE_QOS_DEPTH = 50


def _isolate(domain_id, tmp):
    """Loopback-only DDS on a private domain, logs under ``tmp``, before rclpy loads."""
    isolate(domain_id, tmp)


# --------------------------------------------------------------------- child roles
def run_publisher(rate_hz, duration_s, geometry_file=None, stamps_file=None):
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
        pub_a.publish(ma)
    achieved = count / (time.perf_counter() - t0)
    if stamps_file:
        np.save(stamps_file, sent_ns)
    print(f'SENT {count} {achieved:.1f}', flush=True)
    time.sleep(0.5)                # keep the writers alive while reliable data drains
    node.destroy_node()
    rclpy.try_shutdown()


def run_relay(pose_topic='pose', depth=None):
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
    pub = node.create_publisher(PoseWithCovarianceStamped, pose_topic, POSE_QOS)
    out = PoseWithCovarianceStamped()
    out.header.frame_id = 'cdpm_base'

    def on_angles(msg):
        out.header.stamp = msg.header.stamp
        out.pose.pose.position.x = msg.position[0]
        pub.publish(out)

    # the input history of the node (its qos_depth default): a subscriber that falls
    # behind keeps as many messages queued, so both see the same backlog (with depth 10
    # against the node's 50 the relay's latency was capped at ~10 ms, the node's at ~50)
    qos = sensor_in_qos(NODE_QOS_DEPTH if depth is None else depth)
    node.create_subscription(JointState, 'cable_lengths', lambda m: None, qos)
    node.create_subscription(JointState, 'cable_angles', on_angles, qos)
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
#: What each subject runs: the node on both topics, the relay, the node with its
#: angle topic remapped to one nobody publishes (the angle sensors silent), or the node
#: of another checkout (``--base``) on both topics.
SUBJECTS = ('fusion_node', 'relay', 'fusion_node_silent', 'fusion_node_base')


def _subject_argv(subject, geometry_file):
    py = sys.executable
    pose = f'pose_{subject}'
    if subject == 'relay':
        return [py, str(Path(__file__).resolve()), '--role', 'relay', '--pose-topic', pose]
    argv = [py, '-m', 'cdpm_fk.ros.fusion_node', '--ros-args', '-r', f'__ns:={NS}',
            '-r', f'__node:={subject}', '-r', f'pose:={pose}',
            '-r', f'/diagnostics:={NS}/diagnostics_{subject}', '-p', 'warn_period_s:=60.0']
    if subject == 'fusion_node_silent':
        argv += ['-r', 'cable_angles:=cable_angles_silent']
    if geometry_file:
        argv += ['-p', f'geometry_file:={geometry_file}']
    return argv


def _stamp_reader():
    """Return ``f(data) -> stamp [ns]`` of a serialised PoseWithCovarianceStamped."""
    import struct

    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.serialization import deserialize_message

    head = struct.Struct('<iI').unpack_from        # header.stamp after the 4-byte CDR header

    def stamp_ns(data):
        if data[:2] == b'\x00\x01':               # little-endian CDR (what Fast DDS writes)
            sec, nanosec = head(data, 4)
        else:                                     # anything else: rclpy's message
            st = deserialize_message(data, PoseWithCovarianceStamped).header.stamp
            sec, nanosec = st.sec, st.nanosec
        return sec * 1_000_000_000 + nanosec
    return stamp_ns


def measure_group(subjects, rate_hz, duration_s, tmp, *, geometry_file=None, base=None,
                  argv=None, samples=False):
    """
    Run ``subjects`` at once on one stream of pairs at ``rate_hz``; return their figures.

    Every subject reads the same messages; its CPU (psutil, % of one core) is read
    over the same window (from the first pose of every subject to the end of the
    stream), so load from elsewhere on the machine hits all of them alike.  The
    poses are taken as bytes and only their stamp is read (a cheap subscriber that
    keeps up with several streams).  A silent-angle subject counts the pairs sent
    from its first pose on (it estimates from lengths alone once
    ``stale_timeout_s`` has passed without angles).  ``base``: the checkout whose
    node ``fusion_node_base`` runs (its kernels compiled).  ``argv``: the command
    of a subject of another name (``{name: argv}``; it publishes ``pose_<name>``).
    ``samples``: also return the stamps and receipt times of the poses [ns].
    """
    import numpy as np
    import psutil
    from geometry_msgs.msg import PoseWithCovarianceStamped
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from cdpm_fk.ros.fusion_node import make_executor

    py = sys.executable
    tag = f'{"+".join(subjects)}_{rate_hz:g}_{time.monotonic_ns()}'
    stamps_file = Path(tmp) / f'{tag}_sent.npy'
    log = open(Path(tmp) / f'{tag}.log', 'w')

    def start(s):
        tree = Path(base) if s == 'fusion_node_base' else REPO
        env = dict(os.environ, PYTHONPATH=str(tree))
        cmd = (argv or {}).get(s) or _subject_argv(s, geometry_file)
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=str(tree),
                                env=env)

    procs = {s: start(s) for s in subjects}
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = Node('bench_subscriber', context=ctx)
    topics = {s: f'{NS}/pose_{s}' for s in subjects}
    rx = {s: ([], []) for s in subjects}           # stamps, receipt times [ns]
    stamp_ns = _stamp_reader()

    def receiver(s):
        stamps, times = rx[s]

        def on_pose(data):
            times.append(time.time_ns())
            stamps.append(stamp_ns(data))
        return on_pose

    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                     reliability=ReliabilityPolicy.RELIABLE)
    for s in subjects:
        node.create_subscription(PoseWithCovarianceStamped, topics[s], receiver(s), qos,
                                 raw=True)
    executor = make_executor(context=ctx)
    executor.add_node(node)
    pub = None
    try:
        deadline = time.monotonic() + 60.0
        while min(node.count_publishers(t) for t in topics.values()) < 1 \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        pub = subprocess.Popen([py, str(Path(__file__).resolve()), '--role', 'publisher',
                                '--rate-hz', str(rate_hz), '--duration-s', str(duration_s),
                                '--stamps-file', str(stamps_file)]
                               + (['--geometry-file', str(geometry_file)] if geometry_file
                                  else []),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ps = {s: psutil.Process(p.pid) for s, p in procs.items()}
        cpu0, wall0 = None, None
        t_end = time.monotonic() + duration_s + 30.0
        while pub.poll() is None and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.01)
            if cpu0 is None and all(rx[s][0] for s in subjects):   # every stream started
                cpu0 = {s: sum(p.cpu_times()[:2]) for s, p in ps.items()}
                wall0 = time.monotonic()
        cpu1 = {s: sum(p.cpu_times()[:2]) for s, p in ps.items()}
        wall1 = time.monotonic()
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
        for proc in procs.values():
            proc.send_signal(2)
        for proc in procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    sent_ns = np.load(stamps_file) if stamps_file.exists() else np.zeros(0, np.int64)
    results = {}
    for s in subjects:
        stamps = np.array(rx[s][0], dtype=np.int64)
        lat_ms = (np.array(rx[s][1], dtype=np.int64) - stamps) / 1e6
        n_sent = sent
        if s == 'fusion_node_silent' and stamps.size:
            n_sent = int(np.count_nonzero(sent_ns >= stamps.min()))
        received = int(np.unique(stamps).size)
        results[s] = dict(
            subject=s, rate_hz=rate_hz, sent=n_sent, achieved_hz=achieved, received=received,
            lost=max(n_sent - received, 0), lengths_only=s == 'fusion_node_silent',
            robot=Path(geometry_file).stem if geometry_file else 'default_robot',
            p50_ms=float(np.percentile(lat_ms, 50)) if lat_ms.size else float('nan'),
            p99_ms=float(np.percentile(lat_ms, 99)) if lat_ms.size else float('nan'),
            cpu_pct=(100.0 * (cpu1[s] - cpu0[s]) / (wall1 - wall0)) if cpu0 is not None
            else float('nan'),
            load=os.getloadavg()[0], base=str(base) if s == 'fusion_node_base' else None)
        if samples:
            results[s].update(stamps_ns=stamps, received_ns=np.array(rx[s][1], dtype=np.int64))
    return results


def measure(subject, rate_hz, duration_s, tmp, *, geometry_file=None):
    """Run one subject alone at one rate; return a dict of figures."""
    return measure_group((subject,), rate_hz, duration_s, tmp,
                         geometry_file=geometry_file)[subject]


def sustained(r):
    """Whether a run kept up: >= 99 % of the pairs out and p99 latency under 5 ms."""
    return r['sent'] > 0 and r['received'] >= 0.99 * r['sent'] and r['p99_ms'] < 5.0


def _ratio(a, b):
    return a / b if b else float('nan')


def _median(values):
    import numpy as np
    return float(np.median(values)) if len(values) else float('nan')


def report(base, sweep, duration_s, silent=()):
    """
    Markdown tables: node beside relay per run, the rate sweep, the silent-angle runs.

    ``base``: one ``{'fusion_node': r, 'relay': r}`` per run (one stream each);
    ``silent``: one ``{'fusion_node': r, 'fusion_node_silent': r}`` per run and robot.
    """
    n = len(base)
    node_p99 = [_ratio(b['fusion_node']['p99_ms'], b['relay']['p99_ms']) for b in base]
    node_p50 = [_ratio(b['fusion_node']['p50_ms'], b['relay']['p50_ms']) for b in base]
    node_cpu = [_ratio(b['fusion_node']['cpu_pct'], b['relay']['cpu_pct']) for b in base]
    max_rate = {}
    for subj in ('fusion_node', 'relay'):
        ok = [r['rate_hz'] for r in [b[subj] for b in base] + sweep
              if r['subject'] == subj and sustained(r)]
        max_rate[subj] = max(ok) if ok else 0

    def med(subj, key):
        return _median([b[subj][key] for b in base])
    lines = [
        f'### fusion_node beside a bare rclpy relay ({n} runs of {duration_s:g} s at 1 kHz '
        f'pairs, both on the same stream in each run, {os.cpu_count()} cores)',
        '',
        '| run | load average | p50 node / relay [ms] | p99 node / relay [ms] | '
        'p99 ratio | CPU node / relay [% of one core] | CPU ratio | lost node / relay |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for k, b in enumerate(base):
        f, r = b['fusion_node'], b['relay']
        lines.append(f"| {k + 1} | {f['load']:.1f} | {f['p50_ms']:.3f} / {r['p50_ms']:.3f} | "
                     f"{f['p99_ms']:.3f} / {r['p99_ms']:.3f} | {node_p99[k]:.2f} | "
                     f"{f['cpu_pct']:.1f} / {r['cpu_pct']:.1f} | {node_cpu[k]:.2f} | "
                     f"{f['lost']} / {r['lost']} of {f['sent']} |")
    lines += [
        '',
        '| figure (median over the runs) | fusion_node | bare relay | median ratio '
        'node/relay | target |',
        '|---|---|---|---|---|',
        f"| latency p50 [ms] | {med('fusion_node', 'p50_ms'):.3f} | "
        f"{med('relay', 'p50_ms'):.3f} | {_median(node_p50):.2f} | <= 0.3 |",
        f"| latency p99 [ms] | {med('fusion_node', 'p99_ms'):.3f} | "
        f"{med('relay', 'p99_ms'):.3f} | {_median(node_p99):.2f} | ratio <= 1.5 |",
        f"| pairs lost (all runs) | {sum(b['fusion_node']['lost'] for b in base)} of "
        f"{sum(b['fusion_node']['sent'] for b in base)} | "
        f"{sum(b['relay']['lost'] for b in base)} of "
        f"{sum(b['relay']['sent'] for b in base)} | - | 0 |",
        f"| CPU [% of one core] | {med('fusion_node', 'cpu_pct'):.1f} | "
        f"{med('relay', 'cpu_pct'):.1f} | {_median(node_cpu):.2f} | ratio <= 1.5 |",
        f"| max sustained rate [Hz] | {max_rate['fusion_node']} | {max_rate['relay']} | "
        f"{_ratio(max_rate['fusion_node'], max_rate['relay']):.2f} | >= 5000 |",
    ]
    if base and 'fusion_node_base' in base[0]:
        lines += [
            '',
            f'The node of another checkout (`--base`) on the same stream in each run: '
            f'{base[0]["fusion_node_base"]["base"]}',
            '',
            '| run | p99 base / this / relay [ms] | p99 this / base | '
            'CPU base / this / relay [%] | CPU this / base | lost base / this / relay |',
            '|---|---|---|---|---|---|',
        ]
        for k, b in enumerate(base):
            o, f, r = b['fusion_node_base'], b['fusion_node'], b['relay']
            lines.append(f"| {k + 1} | {o['p99_ms']:.3f} / {f['p99_ms']:.3f} / "
                         f"{r['p99_ms']:.3f} | {_ratio(f['p99_ms'], o['p99_ms']):.2f} | "
                         f"{o['cpu_pct']:.1f} / {f['cpu_pct']:.1f} / {r['cpu_pct']:.1f} | "
                         f"{_ratio(f['cpu_pct'], o['cpu_pct']):.2f} | "
                         f"{o['lost']} / {f['lost']} / {r['lost']} |")
        this_base = {key: _median([_ratio(b['fusion_node'][key], b['fusion_node_base'][key])
                                   for b in base]) for key in ('cpu_pct', 'p99_ms')}
        lines += ['', f"Median CPU this / base: {this_base['cpu_pct']:.2f}, median p99 "
                      f"this / base: {this_base['p99_ms']:.2f}."]
    if sweep:
        lines += [
            '',
            'Rate sweep (each subject alone on its stream; sustained: >= 99 % of pairs out '
            'and p99 < 5 ms):',
            '',
            '| subject | rate [Hz] | achieved by publisher [Hz] | sent | received | '
            'p50 [ms] | p99 [ms] | CPU [%] | load average | sustained |',
            '|---|---|---|---|---|---|---|---|---|---|',
        ]
        for r in sweep:
            lines.append(f"| {r['subject']} | {r['rate_hz']} | {r['achieved_hz']:.0f} | "
                         f"{r['sent']} | {r['received']} | {r['p50_ms']:.3f} | "
                         f"{r['p99_ms']:.3f} | {r['cpu_pct']:.1f} | {r['load']:.1f} | "
                         f"{'yes' if sustained(r) else 'no'} |")
    if silent:
        lines += [
            '',
            'Angle topic silent (1 kHz): in each run two fusion_nodes read the same stream, '
            'one both topics, one the lengths only (its angle topic remapped to one nobody '
            'publishes); the silent one\'s pairs are counted from its first pose on, which '
            'comes `stale_timeout_s` after the first lengths:',
            '',
            '| robot | run | load average | lost silent / both | p50 silent / both [ms] | '
            'p99 silent / both [ms] | p99 ratio | CPU silent / both [%] |',
            '|---|---|---|---|---|---|---|---|',
        ]
        runs = {}
        for s in silent:
            runs.setdefault(s['fusion_node']['robot'], []).append(s)
        for robot, rs in runs.items():
            for k, s in enumerate(rs):
                a, b = s['fusion_node_silent'], s['fusion_node']
                lines.append(f"| {robot} | {k + 1} | {a['load']:.1f} | {a['lost']} of "
                             f"{a['sent']} / {b['lost']} of {b['sent']} | {a['p50_ms']:.3f} / "
                             f"{b['p50_ms']:.3f} | {a['p99_ms']:.3f} / {b['p99_ms']:.3f} | "
                             f"{_ratio(a['p99_ms'], b['p99_ms']):.2f} | {a['cpu_pct']:.1f} / "
                             f"{b['cpu_pct']:.1f} |")
        medians = {robot: _median([_ratio(s['fusion_node_silent']['p99_ms'],
                                          s['fusion_node']['p99_ms']) for s in rs])
                   for robot, rs in runs.items()}
        lines += ['', 'Median p99 ratio silent / both: '
                  + ', '.join(f'{robot} {m:.2f}' for robot, m in medians.items())
                  + ' (target for the 4-cable robot: 0 lost, ratio <= 2).']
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
                        help='3 s per measurement, one run, no rate sweep')
    parser.add_argument('--spatial', action='store_true',
                        help='only the planar 4-cable vs spatial 8-cable comparison at 1 kHz')
    parser.add_argument('--repeat', type=int, default=3,
                        help='runs of the node beside the relay and of the silent-angle pairs '
                             '(with --spatial: alternate the two robots this many times)')
    parser.add_argument('--base', help='another checkout (its kernels compiled) whose node '
                                       'runs beside this one and the relay at 1 kHz')
    parser.add_argument('--only-base', action='store_true',
                        help='with --base: only the 1 kHz runs (no sweep, no silent angles)')
    parser.add_argument('--geometry-file', help=argparse.SUPPRESS)     # publisher role
    parser.add_argument('--stamps-file', help=argparse.SUPPRESS)
    parser.add_argument('--pose-topic', default='pose', help=argparse.SUPPRESS)  # relay
    parser.add_argument('--depth', type=int, help=argparse.SUPPRESS)             # relay
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        return run_publisher(args.rate_hz, args.duration_s, args.geometry_file,
                             args.stamps_file)
    if args.role == 'relay':
        return run_relay(args.pose_topic, args.depth)
    if args.spatial:
        return main_spatial(args)
    if args.quick:
        args.duration_s, args.rates, args.repeat = 3.0, '', 1
    with tempfile.TemporaryDirectory(prefix='bench_node_') as tmp:
        _isolate(args.domain_id, tmp)
        base, silent = [], []
        if args.base:
            args.base = str(Path(args.base).resolve())
        group = ('fusion_node', 'relay') + (('fusion_node_base',) if args.base else ())
        for _ in range(args.repeat):
            base.append(measure_group(group, 1000, args.duration_s, tmp, base=args.base))
        sweep = []
        for rate in [int(r) for r in args.rates.split(',') if r and not args.only_base]:
            for s in ('fusion_node', 'relay'):
                sweep.append(measure(s, rate, max(args.duration_s / 3.0, 2.0), tmp))
        for _ in range(0 if args.only_base else args.repeat):
            for yaml in ('four_cable_robot.yaml', 'default_robot.yaml'):
                silent.append(measure_group(('fusion_node', 'fusion_node_silent'), 1000,
                                            args.duration_s, tmp,
                                            geometry_file=REPO / 'config' / yaml))
    text = report(base, sweep, args.duration_s, silent)
    sys.stdout.write(text)
    if args.out:
        opts = (' --quick' if args.quick else
                (f' --duration-s {args.duration_s:g}' if args.duration_s != 10 else '')
                + (f' --repeat {args.repeat}' if args.repeat != 3 else '')
                + (f' --rates {args.rates}' if args.rates != '2000,5000' else '')
                + (f' --base {args.base}' if args.base else '')
                + (' --only-base' if args.only_base else ''))
        Path(args.out).write_text('# fusion_node benchmark\n\nCommand: `.venv/bin/python '
                                  f'bench/bench_node.py{opts} --out {args.out}`\n\n' + text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
