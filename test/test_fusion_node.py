"""
In-process topic tests of fusion_node: own context, domain and namespace per test.

A tester node publishes JointState built from ``Geometry.inverse_kinematics`` plus
seeded noise and asserts on the poses, stamps, frames, covariances and
diagnostics that come out.  Every wait is bounded (``wait_for``).
"""

import math
import time

from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk import Geometry  # noqa: E402
from cdpm_fk.ros.conversions import ns_to_stamp, quaternion_to_yaw, stamp_to_ns  # noqa: E402
from cdpm_fk.ros.fusion_node import FusionNode  # noqa: E402
from cdpm_fk.ros.fusion_params import ParameterError  # noqa: E402
from cdpm_fk.core.geometry import wrap_angle  # noqa: E402
from cdpm_fk.ros.qos import POSE_QOS, SENSOR_OUT_QOS  # noqa: E402

DEFAULT_YAML = REPO / 'config' / 'default_robot.yaml'
FOUR_YAML = REPO / 'config' / 'four_cable_robot.yaml'
MS = 1_000_000
OK, WARN, ERROR = 0, 1, 2          # DiagnosticStatus levels


def pose_of(msg):
    """(x, y, phi) and the (x, y, yaw) covariance block of a PoseWithCovariance(Stamped)."""
    p = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
    cov = np.array(msg.pose.covariance).reshape(6, 6)
    return (np.array([p.position.x, p.position.y, quaternion_to_yaw(p.orientation)]),
            cov[np.ix_([0, 1, 5], [0, 1, 5])], cov)


class Harness:
    """FusionNode + a tester node on one SingleThreadedExecutor in the test's context."""

    def __init__(self, context, ns, *, yaml=DEFAULT_YAML, **params):
        params.setdefault('geometry_file', str(yaml))
        params.setdefault('diagnostics_period_s', 0.2)
        params.setdefault('warn_period_s', 60.0)
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.geometry = Geometry.from_yaml(params['geometry_file'])
        self.node = FusionNode(context=context, namespace=ns, parameter_overrides=overrides,
                               diagnostics_topic=ns + '/diagnostics')
        self.tester = Node('tester', namespace=ns, context=context)
        self.pub = {
            'lengths': self.tester.create_publisher(JointState, 'cable_lengths',
                                                    SENSOR_OUT_QOS),
            'angles': self.tester.create_publisher(JointState, 'cable_angles', SENSOR_OUT_QOS),
        }
        self.poses, self.odoms, self.diags = [], [], []
        self.tester.create_subscription(PoseWithCovarianceStamped, 'pose', self.poses.append,
                                        POSE_QOS)
        self.tester.create_subscription(Odometry, 'odom', self.odoms.append, POSE_QOS)
        self.tester.create_subscription(DiagnosticArray, 'diagnostics', self.diags.append, 10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester)
        assert wait_for(lambda: all(p.get_subscription_count() for p in self.pub.values()),
                        5.0, spin=self.spin)

    def spin(self):
        self.executor.spin_once(timeout_sec=0.005)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.tester.destroy_node()

    def now_ns(self):
        return self.tester.get_clock().now().nanoseconds

    def publish(self, topic, stamp_ns, names, positions):
        m = JointState()
        ns_to_stamp(stamp_ns, m.header.stamp)
        m.name = list(names)
        m.position = [float(v) for v in positions]
        self.pub[topic].publish(m)

    def publish_pose(self, pose, stamp_ns, rng=None, *, skew_ns=0, lengths=True, angles=True):
        g = self.geometry
        L, T = g.inverse_kinematics(pose)
        if rng is not None:
            L = L + rng.normal(0.0, g.length_stddev)
            T = T + rng.normal(0.0, g.angle_stddev)
        if lengths:
            self.publish('lengths', stamp_ns, g.length_joints, L)
        if angles:
            self.publish('angles', stamp_ns + skew_ns, g.angle_joints, g.theta_to_arm(T))

    def wait_poses(self, count, timeout_s=5.0):
        return wait_for(lambda: len(self.poses) >= count, timeout_s, spin=self.spin)

    def last_diag(self, timeout_s=3.0):
        """Wait for the next /diagnostics status; return (level, message, values dict)."""
        start = len(self.diags)
        assert wait_for(lambda: len(self.diags) > start, timeout_s, spin=self.spin)
        s = self.diags[-1].status[0]
        return ord(s.level) if isinstance(s.level, bytes) else s.level, s.message, \
            {kv.key: kv.value for kv in s.values}


@pytest.fixture
def harness(ros_context, ros_namespace):
    made = []

    def make(**kwargs):
        h = Harness(ros_context, ros_namespace, **kwargs)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def random_poses(rng, geometry, count):
    (x0, x1), (y0, y1) = geometry.workspace
    return np.column_stack([rng.uniform(x0, x1, count), rng.uniform(y0, y1, count),
                            rng.uniform(-0.5, 0.5, count)])


@pytest.mark.timeout(60)
@pytest.mark.parametrize('yaml', [DEFAULT_YAML, FOUR_YAML])
def test_known_poses_with_noise_nees(harness, yaml):
    """Poses, stamps, frame and covariance out; NEES ~ 3 over 300 samples."""
    h = harness(yaml=yaml)
    rng = np.random.default_rng(11)
    truths = random_poses(rng, h.geometry, 300)
    sent = {}
    for k, pose in enumerate(truths):
        stamp = h.now_ns()
        sent[stamp] = pose
        h.publish_pose(pose, stamp, rng)
        assert h.wait_poses(k + 1), f'no pose for sample {k}'
    assert len(h.poses) == 300
    nees, errors = [], []
    for msg in h.poses:
        assert msg.header.frame_id == 'cdpm_base'
        truth = sent[stamp_to_ns(msg.header.stamp)]          # stamped with measurement time
        est, cov3, cov6 = pose_of(msg)
        assert np.all(np.isfinite(cov6))
        np.testing.assert_array_equal(np.diag(cov6)[2:5], [1e-6] * 3)
        np.testing.assert_allclose(cov6, cov6.T)
        assert np.all(np.linalg.eigvalsh(cov3) > 0)
        e = est - truth
        e[2] = wrap_angle(e[2])
        errors.append(e)
        nees.append(e @ np.linalg.solve(cov3, e))
    # mean of 300 chi-square(3): sd 0.14; the bound leaves room for the exclusion test
    assert 2.5 < np.mean(nees) < 3.6, np.mean(nees)
    assert np.sqrt(np.mean(np.square(errors)[:, 0])) < 0.05
    c = h.node.counters
    assert c.published == 300 and c.pairs_formed == 300 and sum(c.rejected.values()) == 0


@pytest.mark.timeout(30)
@pytest.mark.parametrize('names, positions, stamp, reason', [
    ([], [], 'now', 'empty'),
    (['cable_1', 'cable_2', 'cable_3'], [1.0, 1.0], 'now', 'size_mismatch'),
    (['cable_1', 'cable_1', 'cable_3'], [1.0, 1.0, 1.0], 'now', 'duplicate_name'),
    (['foo', 'bar', ''], [1.0, 1.0, 1.0], 'now', 'no_known_joint'),
    (['cable_1', 'cable_2', 'cable_3'], [math.nan, math.inf, -math.inf], 'now', 'no_valid_value'),
    (['cable_1', 'cable_2', 'cable_3'], [1.0, 1.0, 1.0], 'zero', 'zero_stamp'),
    (['cable_1', 'cable_2', 'cable_3'], [1.0, 1.0, 1.0], 'future', 'future_stamp'),
    (['cable_1', 'cable_2', 'cable_3'], [1.0, 1.0, 1.0], 'old', 'too_old'),
    (['cable_1', 'cable_2', 'cable_3'], [1.0, 1.0, 1.0], 'repeat', 'out_of_order'),
])
def test_malformed_input_is_rejected_by_reason(harness, names, positions, stamp, reason):
    h = harness()
    rng = np.random.default_rng(5)
    pose = np.array([1.0, 0.8, 0.1])
    t0 = h.now_ns()
    h.publish_pose(pose, t0, rng)
    assert h.wait_poses(1)
    stamp_ns = {'now': h.now_ns(), 'zero': 0, 'future': h.now_ns() + 10 ** 10,
                'old': h.now_ns() - 5 * 10 ** 9, 'repeat': t0}[stamp]
    for topic in ('lengths', 'angles'):
        h.publish(topic, stamp_ns, names, positions)
    assert wait_for(lambda: h.node.counters.rejected[reason] == 2, 3.0, spin=h.spin), \
        h.node.counters.rejected
    assert len(h.poses) == 1
    level, message, values = h.last_diag()
    assert level == WARN and 'rejected' in message
    assert values[f'rejected.{reason}'] == '2'
    h.publish_pose(pose, h.now_ns(), rng)                      # good data: back at once
    assert h.wait_poses(2)
    np.testing.assert_allclose(pose_of(h.poses[-1])[0], pose, atol=0.1)


@pytest.mark.timeout(30)
def test_missing_and_invalid_joints_degrade_not_fail(harness):
    """A NaN angle and a missing length: pose from the rest, covariance larger."""
    h = harness(yaml=FOUR_YAML)
    g = h.geometry
    pose = np.array([1.5, 1.0, 0.2])
    L, T = g.inverse_kinematics(pose)
    A = g.theta_to_arm(T)
    h.publish('lengths', h.now_ns() - MS, g.length_joints, L)
    h.publish('angles', h.now_ns() - MS, g.angle_joints, A)
    assert h.wait_poses(1)
    t = h.now_ns()
    h.publish('lengths', t, g.length_joints[1:][::-1], L[1:][::-1])        # any order
    h.publish('angles', t, list(g.angle_joints) + ['extra'], list(A[:2]) + [math.nan, A[3], 9])
    assert h.wait_poses(2)
    full, degraded = pose_of(h.poses[0]), pose_of(h.poses[1])
    np.testing.assert_allclose(degraded[0], pose, atol=1e-6)
    assert np.all(np.diag(degraded[1]) >= np.diag(full[1]) * (1 - 1e-9))
    assert h.node.counters.rejected_values['nonfinite'] == 1


@pytest.mark.timeout(30)
@pytest.mark.parametrize('skew_ms, slop_s, paired', [
    (0.3, 0.0005, True), (-0.45, 0.0005, True), (2.0, 0.0005, False), (2.0, 0.005, True)])
def test_pairing_with_skewed_stamps(harness, skew_ms, slop_s, paired):
    h = harness(slop_s=slop_s)
    rng = np.random.default_rng(2)
    pose = np.array([0.9, 0.7, -0.2])
    stamps = []
    for k in range(20):
        t = h.now_ns()
        stamps.append(max(t, t + round(skew_ms * MS)))
        h.publish_pose(pose, t, rng, skew_ns=round(skew_ms * MS))
        h.wait_poses(k + 1, timeout_s=0.5 if paired else 0.05)
    if paired:
        assert h.wait_poses(20)
        assert [stamp_to_ns(m.header.stamp) for m in h.poses] == stamps   # the later stamp
    else:
        assert h.poses == []
        level, message, values = h.last_diag()
        assert level == ERROR and 'no pose' in message.lower()
        assert int(values['unpaired_dropped_lengths']) + \
            int(values['unpaired_dropped_angles']) >= 19


@pytest.mark.timeout(30)
@pytest.mark.parametrize('topic', ['lengths', 'angles'])
def test_combined_joint_state_on_either_topic(harness, topic):
    h = harness(yaml=FOUR_YAML)
    g = h.geometry
    rng = np.random.default_rng(9)
    truths = random_poses(rng, g, 20)
    for k, pose in enumerate(truths):
        L, T = g.inverse_kinematics(pose)
        names = list(g.angle_joints) + list(g.length_joints)
        h.publish(topic, h.now_ns(), names, list(g.theta_to_arm(T)) + list(L))
        assert h.wait_poses(k + 1)
    for msg, pose in zip(h.poses, truths):
        np.testing.assert_allclose(pose_of(msg)[0], pose, atol=1e-6)
    assert h.node.counters.combined == 20 and h.node.counters.pairs_formed == 0


@pytest.mark.timeout(30)
def test_stale_angles_fall_back_to_lengths_then_error_when_all_silent(harness):
    h = harness(stale_timeout_s=0.2)
    rng = np.random.default_rng(4)
    pose = np.array([1.0, 0.9, 0.05])
    h.publish_pose(pose, h.now_ns(), rng)
    assert h.wait_poses(1)
    fused_cov = pose_of(h.poses[0])[1]
    # angles go silent; lengths keep coming: paired until stale, then lengths only
    assert wait_for(lambda: h.node._stale(1, time.monotonic()), 2.0,
                    spin=lambda: (h.publish_pose(pose, h.now_ns(), rng, angles=False),
                                  h.spin()))
    n = len(h.poses)
    for k in range(5):
        h.publish_pose(pose, h.now_ns(), rng, angles=False)
        assert h.wait_poses(n + k + 1)
    est, cov3, _ = pose_of(h.poses[-1])
    np.testing.assert_allclose(est[:2], pose[:2], atol=0.1)
    assert cov3[2, 2] > fused_cov[2, 2]              # lengths only: honestly less certain
    level, message, values = h.last_diag()
    assert level == WARN and values['mode'] == 'lengths_only'
    assert 'cable_angles silent' in message
    # everything silent: ERROR, and nothing is published
    n = len(h.poses)
    assert wait_for(lambda: h.last_diag()[0] == ERROR, 3.0)
    level, message, values = h.last_diag()
    assert level == ERROR and values['mode'] == 'none'
    assert len(h.poses) == n


@pytest.mark.timeout(30)
def test_stamps_jumping_back_reset_cleanly(harness):
    h = harness(max_stamp_age_s=0.0)          # stamps from another clock (bag replay)
    rng = np.random.default_rng(8)
    pose = np.array([1.2, 0.6, 0.3])
    base = h.now_ns()
    for k in range(5):
        h.publish_pose(pose, base + k * MS, rng)
        assert h.wait_poses(k + 1)
    h.publish_pose(pose, base + 2 * MS, rng)   # slightly older: out of order, rejected
    assert wait_for(lambda: h.node.counters.rejected['out_of_order'] == 2, 2.0, spin=h.spin)
    back = base - 30 * 10 ** 9                   # 30 s back: a time jump, reset
    for k in range(5):
        h.publish_pose(pose, back + k * MS, rng)
        assert h.wait_poses(6 + k)
    assert h.node.counters.resets >= 1
    assert [stamp_to_ns(m.header.stamp) for m in h.poses[5:]] == \
        [back + k * MS for k in range(5)]


@pytest.mark.timeout(60)
def test_filter_pose_and_odometry_are_consistent(harness):
    """Constant-velocity motion through the filter: NEES of the filtered pose, odom twist."""
    h = harness(use_filter=True, filter_linear_accel_psd=1e-3, filter_angular_accel_psd=1e-3,
                future_tolerance_s=10.0)         # simulated time runs ahead of the clock
    rng = np.random.default_rng(21)
    v = np.array([0.1, -0.05, 0.2])               # [m/s, m/s, rad/s]
    p0 = np.array([0.8, 0.9, -0.3])
    t0 = h.now_ns()
    dt_ns = 10 * MS
    nees = []
    for k in range(300):
        t = t0 + k * dt_ns
        truth = p0 + v * (k * dt_ns * 1e-9)
        h.publish_pose(truth, t, rng)
        assert h.wait_poses(k + 1) and wait_for(lambda: len(h.odoms) >= k + 1, 2.0,
                                                spin=h.spin)
        if k >= 50:
            est, cov3, _ = pose_of(h.poses[-1])
            e = est - truth
            e[2] = wrap_angle(e[2])
            nees.append(e @ np.linalg.solve(cov3, e))
    # 250 strongly time-correlated samples: a wide but meaningful band around 3
    assert 1.5 < np.mean(nees) < 5.0, np.mean(nees)
    odom = h.odoms[-1]
    assert odom.header.frame_id == 'cdpm_base' and odom.child_frame_id == 'cdpm_platform'
    assert stamp_to_ns(odom.header.stamp) == stamp_to_ns(h.poses[-1].header.stamp)
    phi = quaternion_to_yaw(odom.pose.pose.orientation)
    c, s = math.cos(phi), math.sin(phi)
    v_body = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])
    tw = odom.twist.twist
    np.testing.assert_allclose([tw.linear.x, tw.linear.y], v_body, atol=0.05)
    assert abs(tw.angular.z - v[2]) < 0.1
    tcov = np.array(odom.twist.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(tcov) > 0)


@pytest.mark.timeout(30)
def test_diagnostics_content(harness):
    h = harness()
    rng = np.random.default_rng(6)
    level, message, values = h.last_diag()
    assert level == ERROR          # nothing received yet
    for k in range(30):
        h.publish_pose(np.array([1.0, 0.8, 0.0]), h.now_ns(), rng)
        assert h.wait_poses(k + 1)
    level, message, values = h.last_diag()
    for key in ('lengths_rate_hz', 'angles_rate_hz', 'pose_rate_hz', 'pairs_formed',
                'unpaired_dropped_lengths', 'unpaired_dropped_angles', 'chi2', 'dof',
                'solve_time_ms_mean', 'solve_time_ms_max', 'excluded_estimates',
                'excluded_angles.cable_1', 'rejected.duplicate_name',
                'rejected_values.nonfinite', 'mode', 'last_status'):
        assert key in values, key
    assert int(values['pairs_formed']) == 30 and int(values['poses_published']) == 30
    assert values['mode'] == 'fusion' and values['dof'] == '3'
    assert float(values['solve_time_ms_max']) > 0


@pytest.mark.parametrize('params, match', [
    (dict(slop_s=-1.0), "'slop_s': must be in"),
    (dict(qos_depth='ten'), "'qos_depth': expected an integer"),
    (dict(geometry_file='/nonexistent/robot.yaml'), 'cannot read robot geometry file'),
    (dict(geometry_file=str(REPO / 'config' / 'four_cable_pulleys.yaml'), method='lengths'),
     "parameter method: 'lengths' has point anchors only.*has pulleys"),
])
def test_bad_parameters_raise_one_clear_error(ros_context, ros_namespace, params, match):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    with pytest.raises(ParameterError, match=match):
        FusionNode(context=ros_context, namespace=ros_namespace,
                   parameter_overrides=overrides)


@pytest.mark.timeout(60)
@pytest.mark.parametrize('path', ['message', 'bytes'])
def test_seeded_garbage_never_crashes_or_publishes_non_finite(harness, path):
    """
    1000 random malformed messages straight into the callback, then good data.

    ``bytes``: serialised, into the raw subscription's callback (what DDS hands over).
    """
    from rclpy.serialization import serialize_message
    h = harness(yaml=FOUR_YAML)
    take = (h.node._on_joint_state if path == 'message' else
            lambda m, topic: h.node._on_serialized(serialize_message(m), topic))
    g = h.geometry
    rng = np.random.default_rng(1234)
    known = list(g.length_joints) + list(g.angle_joints)
    specials = [math.nan, math.inf, -math.inf, 0.0, -1.0, 1e308, 5e-324, -5e-324, 1e-310,
                7.0, -7.0, 1.0, 2.0]
    now = h.now_ns()
    for k in range(1000):
        m = JointState()
        n = int(rng.choice([0, 1, 4, 8, 9, 3000]))
        names = [known[i] if i < len(known) else f'junk{i}'
                 for i in rng.integers(0, len(known) + 3, n)]
        m.name = names
        size = n if rng.random() < 0.8 else int(rng.integers(0, n + 3))
        m.position = [float(rng.choice(specials)) if rng.random() < 0.5
                      else float(rng.uniform(-5, 5)) for _ in range(size)]
        stamp = int(rng.choice([0, now, now + k * MS, now - 10 ** 10, now + 10 ** 11,
                                h.now_ns()]))
        ns_to_stamp(max(stamp, 0), m.header.stamp)
        take(m, int(rng.integers(0, 2)))
    c = h.node.counters
    assert c.internal_errors == 0 and c.estimator_errors == 0
    assert sum(c.rejected.values()) > 500
    wait_for(lambda: False, 0.05, spin=h.spin)   # deliver what was published (checked below)
    n = len(h.poses)
    truth = np.array([1.5, 1.0, 0.1])
    t_good = time.monotonic()
    assert wait_for(lambda: len(h.poses) > n and np.allclose(
        pose_of(h.poses[-1])[0], truth, atol=0.05), 1.0,
        spin=lambda: (h.publish_pose(truth, h.now_ns(), rng), h.spin()))
    assert time.monotonic() - t_good < 1.0
    # every pose published, from the garbage and after it (so never an empty check)
    assert len(h.poses) > n
    for msg in h.poses:
        est, cov3, cov6 = pose_of(msg)
        assert np.all(np.isfinite(est)) and np.all(np.isfinite(cov6))
        assert np.all(np.linalg.eigvalsh(cov3) > 0)


def test_a_pose_publish_failing_during_shutdown_is_not_an_internal_error(harness,
                                                                         ros_context):
    # SIGINT shuts the context down from rclpy's signal thread; an input callback
    # running then fails to publish.  That is the shutdown, not a bug to report.
    h = harness()
    truth = np.array([1.5, 1.0, 0.1])
    h.publish_pose(truth, h.now_ns())
    assert h.wait_poses(1)
    c = h.node.counters
    published = c.published
    g = h.geometry
    L, T = g.inverse_kinematics(truth)
    msgs = []
    for names, values in ((g.length_joints, L), (g.angle_joints, g.theta_to_arm(T))):
        m = JointState()
        ns_to_stamp(h.now_ns() + 10 * MS, m.header.stamp)
        m.name, m.position = list(names), [float(v) for v in values]
        msgs.append(m)
    ros_context.shutdown()
    h.node._on_joint_state(msgs[0], 0)
    h.node._on_joint_state(msgs[1], 1)
    assert c.pairs_formed >= 2 and c.published == published
    assert c.internal_errors == 0


def test_same_counters_from_messages_and_from_their_bytes(harness, monkeypatch):
    """
    The raw path and the message path take the same decisions on the same messages.

    Both nodes read one stepped clock (the system and the steady time they stamp
    arrivals with), so that a pause of the machine between the two calls of a
    message cannot make one of them see it stale, too old or from the future.
    """
    from rclpy.serialization import serialize_message
    import cdpm_fk.ros.fusion_node as fusion_node
    rng = np.random.default_rng(77)
    a, b = harness(yaml=FOUR_YAML), harness(yaml=FOUR_YAML)
    g = a.geometry
    known = list(g.length_joints) + list(g.angle_joints)
    now = a.now_ns()
    clock = [now]
    monkeypatch.setattr(fusion_node, '_time_ns', lambda: clock[0])
    monkeypatch.setattr(fusion_node, '_monotonic', lambda: clock[0] / 1e9)
    truth = np.array([1.5, 1.0, 0.1])
    L, T = g.inverse_kinematics(truth)
    good = {0: (g.length_joints, L), 1: (g.angle_joints, g.theta_to_arm(T))}
    for k in range(600):
        clock[0] = now + (k // 2) * MS + MS // 2       # half a period after the stamp
        topic = k % 2
        m = JointState()
        if rng.random() < 0.6:                         # a good pair member
            names, values = good[topic]
            m.name, m.position = list(names), [float(v) for v in values]
            ns_to_stamp(now + (k // 2) * MS, m.header.stamp)
        else:                                          # garbage
            n = int(rng.integers(0, 9))
            m.name = [known[i] if i < len(known) else f'junk{i}'
                      for i in rng.integers(0, len(known) + 3, n)]
            m.position = [float(rng.choice([math.nan, 1.0, 2.0, -7.0]))
                          for _ in range(n if rng.random() < 0.8 else int(rng.integers(0, 9)))]
            ns_to_stamp(int(rng.choice([0, now + (k // 2) * MS, now + 10 ** 11])),
                        m.header.stamp)
        a.node._on_joint_state(m, topic)
        b.node._on_serialized(serialize_message(m), topic)
    ca, cb = vars(a.node.counters), vars(b.node.counters)
    for key in ('solve_time_s_sum', 'solve_time_s_max'):
        ca.pop(key), cb.pop(key)
    assert ca == cb
    assert ca['published'] > 50 and sum(ca['rejected'].values()) > 50


def test_unreadable_bytes_are_dropped_with_a_warning(harness):
    """Cut or junk bytes on a raw subscription: one WARN, no pose, no exception."""
    from rclpy.serialization import serialize_message
    h = harness()
    warned = []
    original = h.node._warn
    h.node._warn = lambda key, text: (warned.append(text), original(key, text))
    m = JointState()
    ns_to_stamp(h.now_ns(), m.header.stamp)
    m.name, m.position = list(h.geometry.length_joints), [1.0, 1.0, 1.0]
    data = serialize_message(m)
    rng = np.random.default_rng(5)
    junk = [data[:cut] for cut in (0, 3, 4, 9, 15, 21, 30)]
    junk += [b'\x00\x01\x00\x00' + bytes(rng.integers(0, 256, 40, dtype=np.uint8))
             for _ in range(20)]
    for v in junk:
        h.node._on_serialized(v, 0)
    c = h.node.counters
    assert c.internal_errors >= 7 and c.published == 0 and c.estimates == 0
    assert any('not readable as sensor_msgs/JointState' in t and 'cable_lengths' in t
               for t in warned), warned
    truth = np.array([1.5, 1.0, 0.1])                  # the node goes on
    h.publish_pose(truth, h.now_ns())
    assert h.wait_poses(1)
