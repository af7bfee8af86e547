"""
Record cdpm_fk's sensor topics and ground truth as a rosbag2 MCAP directory.

Two modes (``python -m cdpm_fk.record MODE OUT ...``; docs/recording.md):

``sim``
    Offline, from the simulator (:mod:`cdpm_fk.sim.simulation`), without ROS:
    the messages ``sim_sensor_node`` would publish at ``--rate-hz`` for
    ``--duration`` seconds, with its stamps (tick ``k`` at ``start + k / rate``,
    angles stamped ``+ angle_stamp_skew_s``), its QoS, and log times as a
    recorder would see them (a message delayed by a latency is received at the
    first tick at or after its due time).  Deterministic for a seed.
``live``
    Subscribes with rclpy to ``cable_lengths``, ``cable_angles`` and
    ``ground_truth`` (relative names, remappable with ``--ros-args -r``; the
    sensor-data QoS of the fusion node, deep history) and writes every message
    as received (its CDR bytes untouched, log time = reception on the node
    clock, publish time the same: rclpy's EventsExecutor passes no message info)
    until Ctrl-C or ``--duration``.  Full chunks are written as they fill (every
    0.5 s), so the stop only writes the last chunk, the summary and
    ``metadata.yaml`` (a recorder killed hard leaves its full chunks in the
    .mcap, without summary and without metadata.yaml, as rosbag2 does).

Exit codes: 0 on success, 2 on a bad argument, robot file or output path.
"""

import argparse
import math
import sys

import numpy as np

__all__ = ['record_sim', 'main']

EXIT_USAGE = 2


def record_sim(out, *, geometry, duration_s, rate_hz=200.0, trajectory='lissajous', faults='',
               seed=0, start_ns=1_000_000_000, overwrite=False, compression='',
               lengths_topic='cable_lengths', angles_topic='cable_angles',
               truth_topic='ground_truth', **sensor_options):
    """
    Simulate and record a bag; return its path and the number of ticks.

    Parameters
    ----------
    out : path-like
        The bag directory to create.
    geometry : Geometry
    duration_s : float [s]
        Ticks at ``k / rate_hz`` for ``0 <= k / rate_hz < duration_s``.
    rate_hz : float [Hz]
    trajectory : str
        As the sim node's ``trajectory`` parameter.
    faults : str or sequence of str
        As the sim node's ``faults`` parameter.
    seed : int
    start_ns : int [ns]
        Stamp of the first tick (> 0: the fusion node rejects stamp 0).
    **sensor_options
        Keyword arguments of :meth:`SensorModel.from_geometry` (noise, quantum,
        backlash, latencies, stamp skew).

    Returns
    -------
    path : Path
    ticks : int

    """
    from ..io import bag as B
    from ..io import msgdefs
    from ..sim.simulation import (_number, parse_faults, parse_trajectory, SensorModel,
                                  SensorSimulator)
    g = geometry
    rate_hz = _number(rate_hz, 'rate_hz', positive=True)
    duration_s = _number(duration_s, 'duration', positive=True)
    if start_ns <= 0:
        raise ValueError(f'start_ns must be > 0, got {start_ns}')
    model = SensorModel.from_geometry(g, **sensor_options)
    sim = SensorSimulator(g, trajectory=parse_trajectory(trajectory, g), sensor_model=model,
                          faults=parse_faults(faults, g), seed=seed)
    ticks = int(math.ceil(duration_s * rate_hz - 1e-9))
    tick_ns = start_ns + np.round(np.arange(ticks) * (1e9 / rate_hz)).astype(np.int64)
    n = g.n
    L = np.empty((ticks, n))
    A = np.empty((ticks, n))
    Lp = np.empty((ticks, n), bool)
    Ap = np.empty((ticks, n), bool)
    pub = np.empty((ticks, 2), bool)
    truth = np.empty((ticks, 3))
    for k in range(ticks):
        s = sim.sample((tick_ns[k] - tick_ns[0]) * 1e-9)
        L[k], A[k], Lp[k], Ap[k] = s.lengths, s.arm_angles, s.length_present, s.angle_present
        pub[k] = s.lengths_published, s.angles_published
        truth[k] = s.pose
    skew_ns = int(round(model.angle_stamp_skew_s * 1e9))
    qos = msgdefs.qos_profiles(reliability='reliable', durability='volatile')
    topics = []
    for topic, values, present, published, stamp_shift, latency, joints in (
            (lengths_topic, L, Lp, pub[:, 0], 0, model.length_latency_s, g.length_joints),
            (angles_topic, A, Ap, pub[:, 1], skew_ns, model.angle_latency_s, g.angle_joints)):
        due = tick_ns + int(round(latency * 1e9))
        at = np.searchsorted(tick_ns, due, side='left')    # first tick at or after due
        keep = published & (at < ticks)
        data, offs, lens = B.joint_state_messages(tick_ns[keep] + stamp_shift, values[keep],
                                                  list(joints), present=present[keep])
        topics.append(B.TopicMessages(topic=topic, type_name=msgdefs.JOINT_STATE,
                                      log_time_ns=tick_ns[at[keep]], data=data, offsets=offs,
                                      lengths=lens, qos_profiles=qos))
    data, offs, lens = B.pose_messages(tick_ns, truth, frame_id=g.frame_id)
    topics.append(B.TopicMessages(topic=truth_topic, type_name=msgdefs.POSE_STAMPED,
                                  log_time_ns=tick_ns, data=data, offsets=offs, lengths=lens,
                                  qos_profiles=qos))
    return B.write_bag(out, topics, overwrite=overwrite, compression=compression), ticks


# -------------------------------------------------------------------- live mode
def _qos_dicts(infos):
    """rosbag2's offered_qos_profiles of the publishers ``infos`` (TopicEndpointInfo)."""
    from ..io import msgdefs
    out = []
    for info in infos:
        q = info.qos_profile

        def dur(d):
            ns = d.nanoseconds
            if ns >= 2 ** 63 - 1:             # RMW_DURATION_INFINITE
                return dict(msgdefs.INFINITE_DURATION)
            return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}
        out.append({
            'history': 'unknown', 'depth': 0,
            'reliability': q.reliability.name.lower(),
            'durability': q.durability.name.lower(),
            'deadline': dur(q.deadline), 'lifespan': dur(q.lifespan),
            'liveliness': q.liveliness.name.lower(),
            'liveliness_lease_duration': dur(q.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions)})
    return out


def _make_recorder(out, *, duration_s, qos_depth, overwrite, compression,
                   flush_period_s=0.5):
    from geometry_msgs.msg import PoseStamped
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from ..io import bag as B
    from ..io import msgdefs
    from ..ros.qos import sensor_in_qos

    class BagRecorder(Node):
        """Subscribes (raw) to the three topics; streams their bytes into the bag."""

        def __init__(self):
            super().__init__('cdpm_fk_record')
            self.streams = []
            qos = sensor_in_qos(qos_depth)
            for key, msg_type, type_name in (('cable_lengths', JointState, msgdefs.JOINT_STATE),
                                             ('cable_angles', JointState, msgdefs.JOINT_STATE),
                                             ('ground_truth', PoseStamped,
                                              msgdefs.POSE_STAMPED)):
                index = len(self.streams)
                sub = self.create_subscription(msg_type, key, self._callback(index), qos,
                                               raw=True)
                self.streams.append({'topic': sub.topic_name, 'type': type_name, 'log': [],
                                     'data': [], 'qos': False, 'count': 0})
            # the bag exists from the start (as ros2 bag record's): full chunks reach the
            # disk every flush_period_s; the stop has little left to write
            self.writer = B.BagWriter(out, [(s['topic'], s['type'], None) for s in self.streams],
                                      overwrite=overwrite, compression=compression)
            self.t_start = self.get_clock().now().nanoseconds
            self.create_timer(flush_period_s, self._flush)
            if duration_s is not None:
                self.create_timer(0.05, self._check_duration)
            self.get_logger().info(
                'recording ' + ', '.join(s['topic'] for s in self.streams)
                + f' to {out}' + (f' for {duration_s:g} s' if duration_s else ' until Ctrl-C'))

        def _callback(self, index):
            stream = None

            def cb(data):
                nonlocal stream
                if stream is None:
                    stream = self.streams[index]
                stream['log'].append(self.get_clock().now().nanoseconds)
                stream['data'].append(data)
                if not stream['qos']:
                    stream['qos'] = True
                    profiles = _qos_dicts(self.get_publishers_info_by_topic(stream['topic']))
                    if profiles:
                        self.writer.set_qos(index, profiles)
            return cb

        def _flush(self):
            logs, blobs, chans = [], [], []
            for index, s in enumerate(self.streams):
                if s['log']:
                    logs += s['log']
                    blobs += s['data']
                    chans += [index] * len(s['log'])
                    s['count'] += len(s['log'])
                    s['log'], s['data'] = [], []
            if not logs:
                return
            log = np.array(logs, dtype=np.int64)
            sizes = np.array([len(d) for d in blobs], dtype=np.int64)
            offs = np.zeros(len(sizes), dtype=np.int64)
            offs[1:] = np.cumsum(sizes)[:-1]
            order = np.argsort(log, kind='stable')
            self.writer.write(np.array(chans, dtype=np.int64)[order], log[order],
                              np.frombuffer(b''.join(blobs), dtype=np.uint8), offs[order],
                              sizes[order])

        def _check_duration(self):
            if (self.get_clock().now().nanoseconds - self.t_start) * 1e-9 >= duration_s:
                self.get_logger().info(f'{duration_s:g} s recorded')
                self.context.try_shutdown()

        def write(self):
            self._flush()
            path = self.writer.close()
            counts = ', '.join(f'{s["count"]} on {s["topic"]}' for s in self.streams)
            print(f'record: wrote {path} ({counts})', flush=True)
            return path

    return BagRecorder


def _record_live(args, ros_args):
    from pathlib import Path

    from ..io.bag import _check_new_dir
    from ..ros.spinning import run_node
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        _check_new_dir(out, False)     # raises the error naming the path
    recorder = _make_recorder(out, duration_s=args.duration, qos_depth=args.qos_depth,
                              overwrite=args.overwrite, compression=args.compression)
    return run_node(recorder, name='record', args=ros_args, on_exit=lambda node: node.write())


# -------------------------------------------------------------------- the CLI
def _parser():
    p = argparse.ArgumentParser(
        prog='python -m cdpm_fk.record',
        description='Record cable_lengths, cable_angles and ground_truth as a rosbag2 '
                    'directory with MCAP storage (docs/recording.md).')
    sub = p.add_subparsers(dest='mode', required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument('out', help='bag directory to create')
    common.add_argument('--overwrite', action='store_true',
                        help='replace the .mcap and metadata.yaml of an existing bag')
    common.add_argument('--compression', choices=('', 'zstd', 'lz4'), default='',
                        help="MCAP chunk compression (default none, as rosbag2's)")
    s = sub.add_parser('sim', parents=[common], help='offline, from the simulator (no ROS)')
    s.add_argument('--robot', default='', help="robot YAML (default: the package's)")
    s.add_argument('--duration', type=float, required=True, help='simulated time [s]')
    s.add_argument('--rate-hz', type=float, default=200.0, help='sample rate [Hz]')
    s.add_argument('--trajectory', default='lissajous', help='as sim_sensor_node')
    s.add_argument('--faults', default='', help='as sim_sensor_node, separated by ";"')
    s.add_argument('--seed', type=int, default=0, help='noise and fault seed')
    s.add_argument('--start-s', type=float, default=1.0, help='stamp of the first sample [s]')
    for name, text in (('length-stddev-m', 'length noise [m]; < 0: the YAML\'s'),
                       ('angle-stddev-rad', 'angle noise [rad]; < 0: the YAML\'s')):
        s.add_argument('--' + name, type=float, default=-1.0, help=text)
    for name in ('length-quantum-m', 'angle-quantum-rad', 'angle-backlash-rad',
                 'length-latency-s', 'angle-latency-s', 'angle-stamp-skew-s'):
        s.add_argument('--' + name, type=float, default=0.0, help='as sim_sensor_node')
    live = sub.add_parser('live', parents=[common],
                          help='subscribe with rclpy (remap with --ros-args -r FROM:=TO)')
    live.add_argument('--duration', type=float, default=None,
                      help='stop after this many seconds (default: Ctrl-C)')
    live.add_argument('--qos-depth', type=int, default=1000,
                      help='history depth of the best-effort subscriptions')
    return p


def main(argv=None):
    """Entry point of ``python -m cdpm_fk.record``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = None
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], ['record'] + argv[i:]
    args = _parser().parse_args(argv)
    try:
        if args.mode == 'live':
            if args.duration is not None and not args.duration > 0:
                raise ValueError('--duration must be > 0')
            return _record_live(args, ros_args)
        from ..core.geometry import default_geometry_file, Geometry
        g = Geometry.from_yaml(args.robot or default_geometry_file())
        path, ticks = record_sim(
            args.out, geometry=g, duration_s=args.duration, rate_hz=args.rate_hz,
            trajectory=args.trajectory, faults=args.faults, seed=args.seed,
            start_ns=int(round(args.start_s * 1e9)), overwrite=args.overwrite,
            compression=args.compression,
            length_stddev_m=args.length_stddev_m, angle_stddev_rad=args.angle_stddev_rad,
            length_quantum_m=args.length_quantum_m, angle_quantum_rad=args.angle_quantum_rad,
            angle_backlash_rad=args.angle_backlash_rad,
            length_latency_s=args.length_latency_s, angle_latency_s=args.angle_latency_s,
            angle_stamp_skew_s=args.angle_stamp_skew_s)
    except ValueError as e:
        print(f'record: error: {e}', file=sys.stderr)
        return EXIT_USAGE
    print(f'record: wrote {path} ({ticks} samples at {args.rate_hz:g} Hz)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
