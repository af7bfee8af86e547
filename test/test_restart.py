"""
Restarts: ``kill -9`` of the fusion node or of the sim mid-stream, then start it again.

sim_sensor_node and fusion_node run as their own processes (``python -m``), a
collector in the test process subscribes to ``pose``, ``ground_truth`` and the
fusion node's diagnostics.  After a restart the node must publish correct poses
(matched to ground truth by stamp: position error < 5 cm and NEES < 16.27)
within one second of data flowing again (its first pose is correct, and no
pose after the restart contradicts the ground truth).  The time from the
restarted process appearing in the ROS graph (a new endpoint GID of the
fusion node's ``pose`` publisher or of the sim's ``cable_lengths`` publisher)
to the first correct pose is DDS discovery between the two processes: bounded
by ``DISCOVERY_S`` and printed, as is the time from the spawn (Python and rclpy
start-up).  The process that was not killed must
be unaffected: it keeps running, the sim keeps publishing ground truth without
a gap, the fusion node reports no internal error, and the collector keeps its
subscriptions (nothing is recreated on the subscriber side).
"""

import sys
import time

from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

from cdpm_fk.ros.conversions import quaternion_to_yaw, stamp_to_ns  # noqa: E402
from cdpm_fk.core.geometry import wrap_angle  # noqa: E402
from cdpm_fk.core.integrity import chi2_ppf  # noqa: E402
from cdpm_fk.ros.qos import POSE_QOS  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

YAML = REPO / 'config' / 'default_robot.yaml'
RATE_HZ = 100
NEES_BOUND = chi2_ppf(0.999, 3)          # 16.27
#: Bound on the time from a restarted node being in the graph to data flowing between
#: the sim and the fusion node.  That is DDS discovery (Fast DDS, loopback), measured
#: 0.01-2.2 s here; the 1 s target of issue 7 holds from the first pose on.
DISCOVERY_S = 5.0


class System:
    """Sim + fusion processes and an in-process collector."""

    def __init__(self, start_process, context, ns):
        self.start_process = start_process
        self.ns = ns
        self.node = Node('collector', namespace=ns, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.poses, self.truth, self.diags = [], {}, []
        self.node.create_subscription(PoseWithCovarianceStamped, 'pose',
                                      lambda m: self.poses.append((time.monotonic(), m)),
                                      POSE_QOS)
        # a deep reader history: the "truth without a gap" check is about the sim,
        # not about this process pausing (a fork, a GC) for more than 10 samples
        self.node.create_subscription(PoseStamped, 'ground_truth', self._on_truth,
                                      QoSProfile(depth=2000,
                                                 reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self.diags.append, 10)
        self.fusion = self.sim = None

    def _on_truth(self, m):
        p = m.pose
        self.truth[stamp_to_ns(m.header.stamp)] = np.array(
            [p.position.x, p.position.y, quaternion_to_yaw(p.orientation)])

    def start_fusion(self):
        self.fusion = self.start_process(
            [sys.executable, '-m', 'cdpm_fk.ros.fusion_node', '--ros-args', '-r',
             f'__ns:={self.ns}', '-p', f'geometry_file:={YAML}', '-p', 'stale_timeout_s:=0.2',
             '-p', 'diagnostics_period_s:=0.1', '-r', f'/diagnostics:={self.ns}/diagnostics'],
            name='fusion_node')
        return time.monotonic()

    def start_sim(self, seed):
        self.sim = self.start_process(
            [sys.executable, '-m', 'cdpm_fk.ros.sim_sensor_node', '--ros-args', '-r',
             f'__ns:={self.ns}', '-p', f'geometry_file:={YAML}', '-p', f'rate_hz:={RATE_HZ}',
             '-p', f'seed:={seed}'], name='sim')
        return time.monotonic()

    def spin(self):
        self.executor.spin_once(timeout_sec=0.005)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()

    def correct(self, msg):
        """
        Whether a pose matches the ground truth of its stamp (error < 5 cm, NEES).

        None when that ground truth was not received (the collector's own
        subscription to a restarted sim may match later than the fusion node's).
        """
        truth = self.truth.get(stamp_to_ns(msg.header.stamp))
        if truth is None:
            return None
        pp = msg.pose.pose
        e = np.array([pp.position.x, pp.position.y, quaternion_to_yaw(pp.orientation)]) - truth
        e[2] = wrap_angle(e[2])
        cov = np.array(msg.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        return bool(np.hypot(e[0], e[1]) < 0.05 and e @ np.linalg.solve(cov, e) < NEES_BOUND)

    def describe(self, msg):
        """Position error [m], NEES and sigmas of a pose against its ground truth."""
        truth = self.truth[stamp_to_ns(msg.header.stamp)]
        pp = msg.pose.pose
        e = np.array([pp.position.x, pp.position.y, quaternion_to_yaw(pp.orientation)]) - truth
        e[2] = wrap_angle(e[2])
        cov = np.array(msg.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        return (float(np.hypot(e[0], e[1])), float(e @ np.linalg.solve(cov, e)),
                np.sqrt(np.diag(cov)).round(4).tolist())

    def first_correct_after(self, t_s):
        """Receive time of the first correct pose received after ``t_s``, or None."""
        for rx, m in self.poses:
            if rx > t_s and self.correct(m):
                return rx
        return None

    def wait_correct(self, after_s, timeout_s):
        assert wait_for(lambda: self.first_correct_after(after_s) is not None, timeout_s,
                        spin=self.spin), (self.fusion.output(), self.sim.output())
        return self.first_correct_after(after_s)

    def endpoints(self, what):
        """Return the endpoint GIDs of the publishers of ``what`` ('fusion' or 'sim')."""
        topic = f'{self.ns}/pose' if what == 'fusion' else f'{self.ns}/cable_lengths'
        return {bytes(i.endpoint_gid) for i in self.node.get_publishers_info_by_topic(topic)}

    def wait_up(self, what, old=frozenset(), timeout_s=30.0):
        """
        Wait until a publisher of ``what`` not in ``old`` is in the graph; return the time.

        A process killed with SIGKILL stays in the graph until its DDS lease
        expires, so *up* is a new endpoint, not any endpoint.
        """
        assert wait_for(lambda: self.endpoints(what) - set(old), timeout_s, spin=self.spin), \
            f'{what} not up: {self.fusion.output() if self.fusion else ""}'
        return time.monotonic()

    def start_streaming(self, seed):
        """Start the fusion node, then the sim; wait for the first correct pose."""
        self.start_fusion()
        self.wait_up('fusion')
        self.start_sim(seed=seed)
        self.wait_correct(0.0, 30.0)

    def check_restart(self, what, old, t_spawn):
        """After a restart of ``what``: correct poses from the first on, soon; return t_up."""
        t_up = self.wait_up(what, old)
        t_ok = self.wait_correct(t_up, 10.0)
        t_first = self.first_pose_after(t_up)
        print(f'{what} restart: first correct pose {t_ok - t_up:.3f} s after the new node was '
              f'in the graph ({t_ok - t_spawn:.3f} s after spawn); first pose '
              f'{t_first - t_up:.3f} s')
        assert t_ok - t_first < 1.0 and not self.wrong_after(t_up), \
            [self.describe(m) for m in self.wrong_after(t_up)]   # correct from the start
        assert t_ok - t_up < DISCOVERY_S
        return t_up

    def first_pose_after(self, t_s):
        return next((rx for rx, _ in self.poses if rx > t_s), None)

    def wrong_after(self, t_s):
        """Poses received after ``t_s`` that contradict their ground truth."""
        return [m for rx, m in self.poses if rx > t_s and self.correct(m) is False]

    def gap_location(self, t0_ns, t_ref_ns):
        """Start of the largest truth gap after ``t0_ns``, seconds from ``t_ref_ns``."""
        st = np.array(sorted(s for s in self.truth if s >= t0_ns))
        return float((st[np.argmax(np.diff(st))] - t_ref_ns) * 1e-9) if st.size > 1 else None

    def truth_gap_s(self, t0_ns, t1_ns):
        stamps = np.array(sorted(s for s in self.truth if t0_ns <= s <= t1_ns))
        return float(np.max(np.diff(stamps)) * 1e-9) if stamps.size > 1 else float('inf')


@pytest.fixture
def system(start_process, ros_context, ros_namespace):
    s = System(start_process, ros_context, ros_namespace)
    yield s
    s.close()


@pytest.mark.timeout(120)
def test_fusion_node_killed_and_restarted(system):
    s = system
    s.start_streaming(seed=1)
    assert s.wait_correct(time.monotonic() + 0.3, 5.0)           # streaming
    t_stream_ns = max(s.truth)
    wait_for(lambda: False, 0.3, spin=s.spin)
    t_kill_ns = max(s.truth)
    old = s.endpoints('fusion')
    s.fusion.popen.kill()                                        # kill -9 mid-stream
    assert s.fusion.popen.wait(timeout=10.0) == -9
    t_kill = time.monotonic()
    wait_for(lambda: False, 0.3, spin=s.spin)
    assert s.first_pose_after(t_kill + 0.05) is None            # nobody publishes pose now
    s.check_restart('fusion', old, s.start_fusion())
    # the sim and the collector were unaffected: truth without a gap, poses flowing again
    assert s.sim.alive()
    # (from when it streamed: the sim's own start-up can pause after its first
    # sample, which is not what this checks; under load a ~0.33 s pause of the
    # stream was seen about once in 20 runs while the new node joined DDS)
    t0 = max(t_kill_ns - 10 ** 9, t_stream_ns)
    assert s.truth_gap_s(t0, max(s.truth)) < 0.5, s.gap_location(t0, t_kill_ns)
    assert s.wait_correct(time.monotonic() + 0.3, 5.0)


@pytest.mark.timeout(120)
def test_sim_killed_and_restarted(system):
    s = system
    s.start_streaming(seed=2)
    old = s.endpoints('sim')
    s.sim.popen.kill()                                           # kill -9 mid-stream
    assert s.sim.popen.wait(timeout=10.0) == -9
    # fusion: no data -> ERROR within stale time + a diagnostics period, still running
    assert wait_for(lambda: s.diags and s.diags[-1].status[0].level in (2, b'\x02'), 5.0,
                    spin=s.spin)
    assert s.fusion.alive()
    s.check_restart('sim', old, s.start_sim(seed=3))
    values = {kv.key: kv.value for kv in s.diags[-1].status[0].values}
    assert values['internal_errors'] == '0' and values['estimator_errors'] == '0', values
    assert s.fusion.alive()
    s.fusion.stop_cleanly()
