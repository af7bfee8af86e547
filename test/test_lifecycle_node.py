"""
fusion_lifecycle_node driven through its lifecycle services, as a lifecycle manager does.

The node runs as its own process (``python -m cdpm_fk.ros.fusion_lifecycle_node``)
in the test's domain and namespace; a manager node in the test's own context
calls ``<node>/change_state`` (lifecycle_msgs/srv/ChangeState) and
``<node>/get_state`` (GetState) and checks, at each state, what the node
subscribes to and publishes: nothing until active, poses while active, none
after deactivate, its subscriptions gone after deactivate, and a configure
with a bad robot file failing (the node stays unconfigured, the reason logged).
"""

import sys

from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk.core.geometry import Geometry  # noqa: E402
from cdpm_fk.ros.qos import POSE_QOS, SENSOR_OUT_QOS  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

YAML = REPO / 'config' / 'default_robot.yaml'
NAME = 'fusion_lifecycle_node'


class Manager:
    """A lifecycle manager of one node: ChangeState / GetState clients, plus a sensor."""

    def __init__(self, context, ns, proc):
        self.proc = proc
        self.ns = ns
        self.node = Node('manager', namespace=ns, context=context)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.change = self.node.create_client(ChangeState, f'{ns}/{NAME}/change_state')
        self.get = self.node.create_client(GetState, f'{ns}/{NAME}/get_state')
        self.pub_l = self.node.create_publisher(JointState, 'cable_lengths', SENSOR_OUT_QOS)
        self.pub_a = self.node.create_publisher(JointState, 'cable_angles', SENSOR_OUT_QOS)
        self.poses = []
        self.node.create_subscription(PoseWithCovarianceStamped, 'pose', self.poses.append,
                                      POSE_QOS)
        self.geometry = Geometry.from_yaml(YAML)
        assert wait_for(lambda: self.change.service_is_ready() and self.get.service_is_ready(),
                        30.0, spin=self.spin), proc.output()

    def spin(self):
        self.ex.spin_once(timeout_sec=0.01)
        assert self.proc.alive(), self.proc.output()

    def call(self, client, request, timeout_s=10.0):
        future = client.call_async(request)
        assert wait_for(future.done, timeout_s, spin=self.spin), 'no service response'
        return future.result()

    def state(self):
        return self.call(self.get, GetState.Request()).current_state.id

    def transition(self, transition_id):
        req = ChangeState.Request()
        req.transition = Transition(id=transition_id)
        return self.call(self.change, req).success

    def send(self, pose=(1.0, 0.8, 0.1)):
        g = self.geometry
        L, T = g.inverse_kinematics(np.array(pose))
        stamp = self.node.get_clock().now().to_msg()
        for pub, names, values in ((self.pub_l, g.length_joints, L),
                                   (self.pub_a, g.angle_joints, g.theta_to_arm(T))):
            m = JointState()
            m.header.stamp = stamp
            m.name, m.position = list(names), [float(v) for v in values]
            pub.publish(m)

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()


@pytest.fixture
def manager(start_process, ros_context, ros_namespace, tmp_path):
    made = []

    def make(geometry_file=YAML):
        proc = start_process([sys.executable, '-m', f'cdpm_fk.ros.{NAME}', '--ros-args',
                              '-r', f'__ns:={ros_namespace}',
                              '-p', f'geometry_file:={geometry_file}',
                              '-r', f'/diagnostics:={ros_namespace}/diagnostics'], name=NAME)
        m = Manager(ros_context, ros_namespace, proc)
        made.append(m)
        return m

    yield make
    for m in made:
        m.close()


@pytest.mark.timeout(120)
def test_lifecycle_through_the_services(manager):
    m = manager()
    assert m.state() == State.PRIMARY_STATE_UNCONFIGURED
    # unconfigured: no subscription, nothing published
    assert m.pub_l.get_subscription_count() == 0
    assert m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == State.PRIMARY_STATE_INACTIVE
    assert m.pub_l.get_subscription_count() == 0          # inactive: not subscribed yet
    assert m.transition(Transition.TRANSITION_ACTIVATE)
    assert m.state() == State.PRIMARY_STATE_ACTIVE
    assert wait_for(lambda: m.pub_l.get_subscription_count() == 1 and
                    m.pub_a.get_subscription_count() == 1, 20.0, spin=m.spin)
    assert wait_for(lambda: (m.send(), m.poses)[1], 20.0, spin=m.spin), m.proc.output()
    p = m.poses[-1].pose.pose.position
    assert abs(p.x - 1.0) < 1e-3 and abs(p.y - 0.8) < 1e-3
    assert m.transition(Transition.TRANSITION_DEACTIVATE)
    assert m.state() == State.PRIMARY_STATE_INACTIVE
    assert wait_for(lambda: m.pub_l.get_subscription_count() == 0, 20.0, spin=m.spin)
    n = len(m.poses)
    for _ in range(20):
        m.send()
        wait_for(lambda: False, 0.02, spin=m.spin)
    assert len(m.poses) == n                              # inactive: nothing published
    assert m.transition(Transition.TRANSITION_ACTIVATE)   # and back
    assert wait_for(lambda: (m.send(), len(m.poses) > n)[1], 20.0, spin=m.spin)
    assert m.transition(Transition.TRANSITION_DEACTIVATE)
    assert m.transition(Transition.TRANSITION_CLEANUP)
    assert m.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert wait_for(lambda: m.node.count_publishers(f'{m.ns}/pose') == 0, 20.0, spin=m.spin)
    assert m.transition(Transition.TRANSITION_CONFIGURE)  # configure again after cleanup
    assert m.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert m.state() == State.PRIMARY_STATE_FINALIZED
    m.proc.stop_cleanly()


@pytest.mark.timeout(120)
def test_configure_with_a_bad_robot_file_fails_and_stays_unconfigured(manager, tmp_path):
    bad = tmp_path / 'robot.yaml'
    bad.write_text('cables: [unclosed\n')
    m = manager(bad)
    assert not m.transition(Transition.TRANSITION_CONFIGURE)
    assert m.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert not m.transition(Transition.TRANSITION_ACTIVATE)   # not a valid transition
    errors = [ln for ln in m.proc.output().splitlines() if '[ERROR]' in ln]
    assert len(errors) == 1 and 'configure failed' in errors[0] and str(bad) in errors[0], \
        m.proc.output()
    assert any('[WARN]' in ln and 'refused' in ln for ln in m.proc.output().splitlines())
    assert m.proc.alive()                                     # a manager may retry
    m.proc.stop_cleanly()


@pytest.mark.timeout(60)
def test_in_process_transitions_reuse_the_fusion_logic(ros_context, ros_namespace):
    from cdpm_fk.ros.fusion_lifecycle_node import FusionLifecycleNode
    from cdpm_fk.ros.fusion_node import FusionLogic
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    node = FusionLifecycleNode(context=ros_context, namespace=ros_namespace,
                               parameter_overrides=[Parameter('geometry_file',
                                                              value=str(YAML))])
    try:
        assert isinstance(node, FusionLogic)
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert set(node.resolved_topics()) == {'lengths', 'angles', 'pose', 'diagnostics'}
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert set(node.resolved_topics()) == {'pose', 'diagnostics'}
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        assert node.resolved_topics() == {} and not node.configured
    finally:
        node.destroy_node()
