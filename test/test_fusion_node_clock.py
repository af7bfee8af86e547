"""
fusion_node's clock: the wall clock, or simulated time with ``use_sim_time``.

The node reads its ROS clock once per message (stamp checks); it reads the
system clock directly while no time source drives the ROS clock.  These tests
pin that the reading is the node clock's in both cases.
"""

import time

from conftest import REPO, wait_for
import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk import Geometry  # noqa: E402
from cdpm_fk.ros.conversions import ns_to_stamp, stamp_to_ns  # noqa: E402
from cdpm_fk.ros.fusion_node import FusionNode  # noqa: E402
from cdpm_fk.ros.qos import POSE_QOS, SENSOR_OUT_QOS  # noqa: E402

YAML = REPO / 'config' / 'default_robot.yaml'
S = 1_000_000_000


def _make(context, ns, sim):
    node = FusionNode(context=context, namespace=ns, diagnostics_topic=ns + '/diagnostics',
                      parameter_overrides=[Parameter('geometry_file', value=str(YAML)),
                                           Parameter('use_sim_time', value=sim),
                                           Parameter('warn_period_s', value=60.0)])
    tester = Node('tester', namespace=ns, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(tester)
    return node, tester, executor


@pytest.mark.timeout(60)
def test_wall_clock_reading_is_the_node_clock(ros_context, ros_namespace):
    node, tester, executor = _make(ros_context, ros_namespace, False)
    try:
        for _ in range(50):
            a = node.get_clock().now().nanoseconds
            b = node._now_ns()
            c = node.get_clock().now().nanoseconds
            assert a <= b <= c
        assert abs(node._now_ns() - time.time_ns()) < S // 10
    finally:
        executor.shutdown()
        node.destroy_node()
        tester.destroy_node()


@pytest.mark.timeout(60)
def test_sim_time_drives_the_stamp_checks(ros_context, ros_namespace):
    """With use_sim_time, stamps near /clock pass and wall-clock stamps are 'future'."""
    node, tester, executor = _make(ros_context, ros_namespace, True)
    try:
        clock_pub = tester.create_publisher(Clock, '/clock', 10)
        pubs = {k: tester.create_publisher(JointState, t, SENSOR_OUT_QOS)
                for k, t in (('l', 'cable_lengths'), ('a', 'cable_angles'))}
        poses = []
        tester.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, POSE_QOS)

        def spin():
            executor.spin_once(timeout_sec=0.005)

        sim_ns = 1000 * S + 123

        def tick():
            m = Clock()
            ns_to_stamp(sim_ns, m.clock)
            clock_pub.publish(m)
            spin()
            return node._now_ns() == sim_ns

        assert wait_for(tick, 10.0, spin=spin), 'the node clock never took /clock'
        assert node.get_clock().now().nanoseconds == sim_ns
        g = Geometry.from_yaml(YAML)
        L, T = g.inverse_kinematics([sum(w) / 2 for w in g.workspace] + [0.1])
        assert wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 5.0,
                        spin=spin)

        def send(stamp_ns):
            for k, names, values in (('l', g.length_joints, L),
                                     ('a', g.angle_joints, g.theta_to_arm(T))):
                m = JointState()
                ns_to_stamp(stamp_ns, m.header.stamp)
                m.name, m.position = list(names), [float(v) for v in values]
                pubs[k].publish(m)

        send(sim_ns - S // 100)                            # 10 ms before the sim time: used
        assert wait_for(lambda: len(poses) >= 1, 5.0, spin=spin)
        assert stamp_to_ns(poses[0].header.stamp) == sim_ns - S // 100
        send(time.time_ns())                               # wall time: far in the sim future
        assert wait_for(lambda: node.counters.rejected['future_stamp'] >= 2, 5.0, spin=spin)
        assert len(poses) == 1
    finally:
        executor.shutdown()
        node.destroy_node()
        tester.destroy_node()
