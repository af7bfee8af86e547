"""
The ROS side of a spatial (6-DOF) robot: messages, fusion node, filter, lifecycle.

* The covariance convention of the published pose: the estimator's 6x6
  covariance is over rotations about the fixed X, Y, Z axes; it is checked
  against numerical perturbations of the *published* quaternion (linearised:
  the inverse Fisher information of the measurements predicted from the
  perturbed message; and Monte Carlo: NEES of fixed-axis errors of the
  published quaternions), and a body-axis perturbation is shown to differ.
* fusion_node in process (own context, domain, namespace; test/conftest.py)
  on config/spatial_frame_8.yaml: NEES ~ 6, lengths-only and angles-only
  fall-back, a faulty length excluded and named, garbage never published.
* The 6-DOF filter's Odometry and the lifecycle node on a spatial robot.
"""

import math

from conftest import REPO, wait_for
import numpy as np
import pytest

from cdpm_fk import estimate, Geometry
from cdpm_fk.core.spatial_geometry import quat_multiply, rotation_error, rotvec_to_quat

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from cdpm_fk.ros.conversions import (ANGLES, fill_odometry_msg, fill_pose_msg,  # noqa: E402
                                     JointStateParser, LENGTHS, stamp_to_ns)
from cdpm_fk.ros.fusion_params import ParameterError  # noqa: E402
from test_fusion_node import Harness, OK, WARN  # noqa: E402

FRAME8 = REPO / 'config' / 'spatial_frame_8.yaml'
G = Geometry.from_yaml(FRAME8)
# a pose with a large yaw and tilt: fixed and body axes differ a lot
POSE = np.concatenate([[0.3, -0.2, 1.6], quat_multiply(rotvec_to_quat([0.0, 0.0, 1.2]),
                                                       rotvec_to_quat([0.5, -0.3, 0.0]))])


def msg_pose(msg):
    """``[x, y, z, qx, qy, qz, qw]`` and the 6x6 covariance of a pose message."""
    p = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
    o = p.orientation
    return (np.array([p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w]),
            np.array(msg.pose.covariance).reshape(6, 6))


# ------------------------------------------------------------------ conversions
def test_parser_maps_two_angle_joints_per_cable_by_name():
    parser = JointStateParser(G.length_joints, G.angle_joints, max_length_m=50.0)
    names = list(reversed(G.angle_joints)) + ['extra']
    values = list(np.linspace(-1.0, 1.0, 2 * G.n)[::-1]) + [7.0]
    r = parser.parse(names, values, ANGLES)
    assert r.reject is None and r.lengths is None
    np.testing.assert_allclose(r.arm_angles, np.linspace(-1.0, 1.0, 2 * G.n))
    r = parser.parse([G.angle_joints[3], G.length_joints[0]], [0.25, 2.0], LENGTHS)
    assert r.combined and r.lengths[0] == 2.0 and np.isnan(r.lengths[1:]).all()
    assert r.arm_angles[3] == 0.25 and np.isnan(np.delete(r.arm_angles, 3)).all()
    assert parser.parse(list(G.angle_joints[:2]) * 2, [0.0] * 4, ANGLES).reject == \
        'duplicate_name'
    with pytest.raises(ValueError, match='angle_joints'):
        JointStateParser(G.length_joints, G.angle_joints[:5])


def _information_of_message_perturbation(msg, perturb):
    """
    Fisher information of the measurements, the Jacobian from the published pose.

    Central differences of the published position and of the published
    quaternion rotated by ``perturb(q, dtheta)``.
    """
    x0, _ = msg_pose(msg)
    h = 1e-6
    J = np.empty((3 * G.n, 6))
    for k in range(6):
        cols = []
        for sgn in (1.0, -1.0):
            x = x0.copy()
            d = np.zeros(3)
            if k < 3:
                x[k] += sgn * h
            else:
                d[k - 3] = sgn * h
                x[3:] = perturb(x0[3:], d)
            rho, ang = G.inverse_kinematics(x)
            cols.append(np.concatenate([rho, ang]))
        J[:, k] = (cols[0] - cols[1]) / (2 * h)
    w = 1.0 / np.concatenate([G.length_stddev, G.angle_stddev]) ** 2
    return J.T @ (w[:, None] * J)


def test_published_covariance_is_over_fixed_axes_of_the_published_quaternion():
    rho, ang = G.inverse_kinematics(POSE)
    est = estimate(G, lengths=rho, angles=ang)
    assert est.status == 'ok'
    msg = fill_pose_msg(PoseWithCovarianceStamped(), stamp_ns=5, frame_id='cdpm_base',
                        pose=est.pose, covariance=est.covariance, fixed_variance=1e-6)
    x, C = msg_pose(msg)
    np.testing.assert_allclose(x, est.pose, atol=1e-15)
    np.testing.assert_allclose(C, C.T, atol=0)
    assert np.all(np.linalg.eigvalsh(C) > 0)

    def fixed(q, d):
        return quat_multiply(rotvec_to_quat(d), q)          # R <- exp([d]x) R

    def body(q, d):
        return quat_multiply(q, rotvec_to_quat(d))          # R <- R exp([d]x)

    C_fixed = np.linalg.inv(_information_of_message_perturbation(msg, fixed))
    C_body = np.linalg.inv(_information_of_message_perturbation(msg, body))
    np.testing.assert_allclose(C, C_fixed, rtol=1e-4, atol=1e-12)
    # the body-axis covariance differs in its rotation block by far more than that
    rot = np.s_[3:, 3:]
    assert np.max(np.abs(C_body[rot] - C[rot])) > 0.2 * np.max(np.abs(C[rot]))
    # and body = Ad fixed Ad^T with Ad = blockdiag(I, R^T): the relation of docs/spatial.md
    from cdpm_fk.core.spatial_geometry import quat_to_matrix
    Ad = np.eye(6)
    Ad[3:, 3:] = quat_to_matrix(x[3:]).T
    np.testing.assert_allclose(C_body, Ad @ C @ Ad.T, rtol=1e-4, atol=1e-12)


def test_monte_carlo_errors_of_published_quaternions_match_the_covariance():
    rng = np.random.default_rng(7)
    N = 600
    rho, ang = G.inverse_kinematics(POSE)
    L = rho + rng.normal(0.0, G.length_stddev, (N, G.n))
    A = ang + rng.normal(0.0, G.angle_stddev, (N, 2 * G.n))
    est = estimate(G, lengths=L, angles=A, fault_exclusion=False)
    nees_fixed, errs, errs_body = [], [], []
    for k in range(N):
        msg = fill_pose_msg(PoseWithCovarianceStamped(), stamp_ns=1, frame_id='b',
                            pose=est.pose[k], covariance=est.covariance[k],
                            fixed_variance=1e-6)
        x, C = msg_pose(msg)
        e = np.concatenate([x[:3] - POSE[:3], rotation_error(x[3:], POSE[3:])])
        # body-axis error: log(R^T R_hat)
        qt_inv = POSE[3:] * [-1, -1, -1, 1]
        eb = np.concatenate([x[:3] - POSE[:3],
                             rotation_error(quat_multiply(qt_inv, x[3:]), [0, 0, 0, 1.0])])
        nees_fixed.append(e @ np.linalg.solve(C, e))
        errs.append(e)
        errs_body.append(eb)
    # mean of 600 chi-square(6) (sd 0.14): 6 within 4.5 sd
    assert abs(np.mean(nees_fixed) - 6.0) < 0.65, np.mean(nees_fixed)
    C_mean = np.mean(est.covariance, axis=0)
    sd = np.sqrt(np.diag(C_mean))
    # the sample covariance of the fixed-axis errors agrees with the estimator's within
    # the Monte Carlo error (normalised entries: sd about 1/sqrt(600) = 0.04) ...
    fixed = np.cov(np.array(errs).T) / np.outer(sd, sd)
    np.testing.assert_allclose(fixed, C_mean / np.outer(sd, sd), atol=0.15)
    # ... that of the body-axis errors does not
    body = np.cov(np.array(errs_body).T) / np.outer(sd, sd)
    assert np.max(np.abs(body - C_mean / np.outer(sd, sd))) > 0.5


def test_spatial_odometry_twist_in_the_platform_frame():
    R = np.eye(12) * 1e-4
    R[6:9, 6:9] = np.diag([1e-2, 2e-2, 3e-2])
    v = np.array([0.1, -0.2, 0.3, 0.4, 0.5, -0.6])
    msg = fill_odometry_msg(Odometry(), stamp_ns=3, frame_id='cdpm_base',
                            child_frame_id='platform', pose=POSE, velocity=v, covariance=R,
                            fixed_variance=1e-6)
    from cdpm_fk.core.spatial_geometry import quat_to_matrix
    Rm = quat_to_matrix(POSE[3:])
    t = msg.twist.twist
    np.testing.assert_allclose([t.linear.x, t.linear.y, t.linear.z], Rm.T @ v[:3])
    np.testing.assert_allclose([t.angular.x, t.angular.y, t.angular.z], Rm.T @ v[3:])
    Ct = np.array(msg.twist.covariance).reshape(6, 6)
    np.testing.assert_allclose(Ct[:3, :3], Rm.T @ R[6:9, 6:9] @ Rm, atol=1e-15)
    x, C = msg_pose(msg)
    np.testing.assert_allclose(x, POSE)
    np.testing.assert_allclose(C, R[:6, :6])
    with pytest.raises(ValueError, match='spatial pose needs a .6, 6. covariance'):
        fill_pose_msg(PoseWithCovarianceStamped(), stamp_ns=1, frame_id='b', pose=POSE,
                      covariance=np.eye(3), fixed_variance=1e-6)


# ------------------------------------------------------------------ fusion node
class SpatialHarness(Harness):
    """The fusion node harness publishing a spatial robot's 2n gimbal joints."""

    def publish_pose(self, pose, stamp_ns, rng=None, *, skew_ns=0, lengths=True, angles=True):
        g = self.geometry
        L, A = g.inverse_kinematics(pose)
        if rng is not None:
            L = L + rng.normal(0.0, g.length_stddev)
            A = A + rng.normal(0.0, g.angle_stddev)
        if lengths:
            self.publish('lengths', stamp_ns, g.length_joints, L)
        if angles:
            self.publish('angles', stamp_ns + skew_ns, g.angle_joints, g.angles_to_joints(A))


@pytest.fixture
def spatial(ros_context, ros_namespace):
    made = []

    def make(**kwargs):
        kwargs.setdefault('yaml', FRAME8)
        h = SpatialHarness(ros_context, ros_namespace, **kwargs)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def random_poses(rng, count, tilt=0.5):
    ws = np.array(G.workspace)
    out = []
    for _ in range(count):
        t = rng.uniform(ws[:, 0], ws[:, 1])
        q = quat_multiply(rotvec_to_quat([0, 0, rng.uniform(-0.8, 0.8)]),
                          rotvec_to_quat(np.append(rng.uniform(-tilt, tilt, 2), 0.0)))
        out.append(np.concatenate([t, q]))
    return np.array(out)


@pytest.mark.timeout(90)
def test_spatial_node_poses_with_full_covariance_nees(spatial):
    h = spatial()
    rng = np.random.default_rng(21)
    truths = random_poses(rng, 200)
    sent = {}
    for k, pose in enumerate(truths):
        stamp = h.now_ns()
        sent[stamp] = pose
        h.publish_pose(pose, stamp, rng)
        assert h.wait_poses(k + 1), f'no pose for sample {k}'
    nees = []
    for msg in h.poses:
        assert msg.header.frame_id == 'cdpm_base'
        truth = sent[stamp_to_ns(msg.header.stamp)]
        x, C = msg_pose(msg)
        assert np.all(np.isfinite(x)) and abs(np.linalg.norm(x[3:]) - 1) < 1e-9 and x[6] >= 0
        np.testing.assert_allclose(C, C.T)
        assert np.all(np.linalg.eigvalsh(C) > 0)
        assert np.all(np.diag(C) < 1e-2)          # no fixed-axis padding for spatial
        e = np.concatenate([x[:3] - truth[:3], rotation_error(x[3:], truth[3:])])
        nees.append(e @ np.linalg.solve(C, e))
    # mean of 200 chi-square(6): sd 0.24
    assert 5.0 < np.mean(nees) < 7.2, np.mean(nees)
    c = h.node.counters
    assert c.published == 200 and c.pairs_formed == 200 and sum(c.rejected.values()) == 0
    level, message, values = h.last_diag()
    assert level == OK and values['mode'] == 'fusion' and values['dof'] == str(3 * G.n - 6)


@pytest.mark.timeout(60)
def test_spatial_node_lengths_only_then_angles_only(spatial):
    h = spatial(stale_timeout_s=0.2)
    rng = np.random.default_rng(4)
    pose = random_poses(rng, 1)[0]
    h.publish_pose(pose, h.now_ns(), rng)
    assert h.wait_poses(1)
    for kind in ('lengths', 'angles'):
        t_start = h.now_ns()
        start, diag_start = len(h.poses), None
        while h.now_ns() < t_start + int(1.2e9):
            if diag_start is None and h.now_ns() > t_start + int(0.6e9):
                diag_start = len(h.diags)         # well after the other kind went stale
            h.publish_pose(pose, h.now_ns(), rng, lengths=kind == 'lengths',
                           angles=kind == 'angles')
            for _ in range(5):
                h.spin()
        assert len(h.poses) > start + 5, kind
        x, C = msg_pose(h.poses[-1])
        e = np.concatenate([x[:3] - pose[:3], rotation_error(x[3:], pose[3:])])
        assert e @ np.linalg.solve(C, e) < 30.0, (kind, e)
        assert len(h.diags) > diag_start
        st = h.diags[-1].status[0]
        values = {kv.key: kv.value for kv in st.values}
        level = ord(st.level) if isinstance(st.level, bytes) else st.level
        assert values['mode'] == f'{kind}_only', (kind, values['mode'], st.message)
        assert level == WARN and 'silent' in st.message


@pytest.mark.timeout(60)
def test_spatial_node_excludes_a_biased_length_and_names_it(spatial):
    h = spatial()
    rng = np.random.default_rng(8)
    for k, pose in enumerate(random_poses(rng, 30)):
        L, A = G.inverse_kinematics(pose)
        L = L + rng.normal(0.0, G.length_stddev)
        L[2] += 0.3                                   # 60 sigma on cable_3
        A = A + rng.normal(0.0, G.angle_stddev)
        stamp = h.now_ns()
        h.publish('lengths', stamp, G.length_joints, L)
        h.publish('angles', stamp, G.angle_joints, G.angles_to_joints(A))
        assert h.wait_poses(k + 1)
        x, C = msg_pose(h.poses[-1])
        e = np.concatenate([x[:3] - pose[:3], rotation_error(x[3:], pose[3:])])
        assert e @ np.linalg.solve(C, e) < 40.0
    c = h.node.counters
    assert c.excluded >= 28 and c.excluded_lengths[2] == c.excluded, c.excluded_lengths
    level, message, values = h.last_diag()
    assert values['excluded_last'] == 'cable_3 length'
    assert values['excluded_lengths.cable_3'] == str(c.excluded)


@pytest.mark.timeout(60)
def test_spatial_node_never_publishes_non_finite_on_garbage(spatial):
    h = spatial()
    rng = np.random.default_rng(99)
    sent = 0
    for _ in range(150):
        stamp = h.now_ns()
        L = rng.choice([np.nan, np.inf, -1.0, 0.0, 1e9, 2.5], G.n) * rng.uniform(0, 2, G.n)
        A = rng.choice([np.nan, 0.0, 3.0, -7.0, 1e3, 0.3], 2 * G.n)
        h.publish('lengths', stamp, G.length_joints, L)
        h.publish('angles', stamp, G.angle_joints, A)
        sent += 1
        for _ in range(3):
            h.spin()
    wait_for(lambda: sum(h.node.counters.received) >= 2 * sent, 5.0, spin=h.spin)
    for msg in h.poses:
        x, C = msg_pose(msg)
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(C))
        assert np.all(np.linalg.eigvalsh(0.5 * (C + C.T)) > 0)
    assert h.node.counters.internal_errors == 0 and h.node.counters.estimator_errors == 0


@pytest.mark.timeout(60)
def test_spatial_filter_publishes_odometry_with_twist(spatial):
    h = spatial(use_filter=True, publish_odom=True, filter_linear_accel_psd=0.005,
                filter_angular_accel_psd=0.005, max_stamp_age_s=0.0, future_tolerance_s=10.0)
    rng = np.random.default_rng(2)
    v = np.array([0.1, -0.05, 0.05])
    w = np.array([0.0, 0.0, 0.3])
    q0 = rotvec_to_quat([0.2, -0.1, 0.0])
    t0 = h.now_ns()
    truths = {}
    for k in range(150):
        stamp = t0 + k * 10_000_000                   # 100 Hz in stamp time
        dt = k * 0.01
        pose = np.concatenate([[0.0, 0.0, 1.5] + v * dt,
                               quat_multiply(rotvec_to_quat(w * dt), q0)])
        truths[stamp] = pose
        h.publish_pose(pose, stamp, rng)
        assert h.wait_poses(k + 1)
    assert wait_for(lambda: len(h.odoms) >= 150, 3.0, spin=h.spin)
    odom = h.odoms[-1]
    assert odom.child_frame_id and odom.header.frame_id == 'cdpm_base'
    x, C = msg_pose(odom)
    truth = truths[stamp_to_ns(odom.header.stamp)]
    e = np.concatenate([x[:3] - truth[:3], rotation_error(x[3:], truth[3:])])
    assert e @ np.linalg.solve(C, e) < 22.5           # chi-square(6) 99.9 %
    assert np.linalg.norm(e[:3]) < 0.01 and np.linalg.norm(e[3:]) < 0.03
    from cdpm_fk.core.spatial_geometry import quat_to_matrix
    Rm = quat_to_matrix(x[3:])
    tw = odom.twist.twist
    v_base = Rm @ [tw.linear.x, tw.linear.y, tw.linear.z]
    w_base = Rm @ [tw.angular.x, tw.angular.y, tw.angular.z]
    Ct = np.array(odom.twist.covariance).reshape(6, 6)
    assert np.all(np.linalg.eigvalsh(Ct) > 0)
    # the twist error within its covariance (in the platform frame, as published)
    ev = np.concatenate([Rm.T @ (v_base - v), Rm.T @ (w_base - w)])
    assert ev @ np.linalg.solve(Ct, ev) < 22.5, ev          # chi-square(6) 99.9 %
    assert np.linalg.norm(ev[:3]) < 0.1 and np.linalg.norm(ev[3:]) < 0.15
    # the filtered pose on 'pose' equals the odometry's pose
    xp, Cp = msg_pose(h.poses[-1])
    np.testing.assert_allclose(xp, x)
    np.testing.assert_allclose(Cp, C)
    assert math.isfinite(h.node.tracker.nis)


@pytest.mark.timeout(30)
def test_spatial_robot_refuses_a_planar_only_method(ros_context, ros_namespace):
    with pytest.raises(ParameterError, match='method.*spatial'):
        SpatialHarness(ros_context, ros_namespace, yaml=FRAME8, method='paper')


@pytest.mark.timeout(60)
def test_spatial_lifecycle_node_configures_and_publishes(ros_context, ros_namespace):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from cdpm_fk.ros.conversions import ns_to_stamp
    from cdpm_fk.ros.fusion_lifecycle_node import FusionLifecycleNode
    from cdpm_fk.ros.qos import POSE_QOS, SENSOR_OUT_QOS

    node = FusionLifecycleNode(context=ros_context, namespace=ros_namespace,
                               diagnostics_topic=ros_namespace + '/diagnostics',
                               parameter_overrides=[Parameter('geometry_file',
                                                              value=str(FRAME8))])
    tester = Node('tester', namespace=ros_namespace, context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(tester)
    poses = []
    tester.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, POSE_QOS)
    pub_l = tester.create_publisher(JointState, 'cable_lengths', SENSOR_OUT_QOS)
    pub_a = tester.create_publisher(JointState, 'cable_angles', SENSOR_OUT_QOS)
    from rclpy.lifecycle import TransitionCallbackReturn
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.last_error
        assert node.spatial and node.geometry.n == 8
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert wait_for(lambda: pub_l.get_subscription_count() and
                        pub_a.get_subscription_count(), 5.0,
                        spin=lambda: ex.spin_once(timeout_sec=0.01))
        rho, ang = G.inverse_kinematics(POSE)
        for k in range(5):
            ml, ma = JointState(), JointState()
            stamp = tester.get_clock().now().nanoseconds
            for m, names, vals in ((ml, G.length_joints, rho),
                                   (ma, G.angle_joints, G.angles_to_joints(ang))):
                ns_to_stamp(stamp, m.header.stamp)
                m.name, m.position = list(names), [float(v) for v in vals]
            pub_l.publish(ml)
            pub_a.publish(ma)
            assert wait_for(lambda: len(poses) > k, 5.0,
                            spin=lambda: ex.spin_once(timeout_sec=0.01))
        x, C = msg_pose(poses[-1])
        np.testing.assert_allclose(x[:3], POSE[:3], atol=1e-6)
        assert np.linalg.norm(rotation_error(x[3:], POSE[3:])) < 1e-6
        assert C.shape == (6, 6) and np.all(np.linalg.eigvalsh(C) > 0)
    finally:
        ex.shutdown()
        node.destroy_node()
        tester.destroy_node()


def test_spatial_output_guard_refuses_non_finite_non_unit_asymmetric_and_indefinite():
    from cdpm_fk.ros.fusion_node import _finite_spd
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    C = A @ A.T + 1e-6 * np.eye(6)
    assert _finite_spd(POSE, C)
    bad_pose = POSE.copy()
    bad_pose[0] = np.nan
    assert not _finite_spd(bad_pose, C)
    assert not _finite_spd(np.concatenate([POSE[:3], 1.01 * POSE[3:]]), C)
    for i, j, v in ((0, 1, C[0, 1] + 1e-3), (5, 5, -1.0), (2, 3, np.inf)):
        D = C.copy()
        D[i, j] = v
        assert not _finite_spd(POSE, D), (i, j, v)
    w, V = np.linalg.eigh(C)
    w[0] = -1e-9                                      # one negative eigenvalue
    assert not _finite_spd(POSE, (V * w) @ V.T)
    # the same verdict as numpy's Cholesky on random symmetric matrices
    for _ in range(200):
        B = rng.normal(size=(6, 6))
        S = B + B.T + rng.uniform(-2, 6) * np.eye(6)
        try:
            np.linalg.cholesky(S)
            expected = True
        except np.linalg.LinAlgError:
            expected = False
        assert _finite_spd(POSE, S) == expected
