"""
Simulator, faults and accuracy monitor of a spatial (6-DOF) robot.

Pure parts first (trajectories, sensor model, faults on a length or a single
gimbal joint, the 6-DOF NEES of the monitor's statistics on a short run),
then the ROS chain in process: sim_sensor_node -> fusion_node ->
accuracy_monitor on config/spatial_frame_8.yaml (own context, domain and
namespace from test/conftest.py).
"""

import math

from conftest import REPO, wait_for
import numpy as np
import pytest

from cdpm_fk import cramer_rao_bound, estimate, Geometry
from cdpm_fk.core.spatial_geometry import quat_to_matrix, rotation_error
from cdpm_fk.ros.accuracy_monitor import AccuracyStats, format_summary, pose_error
from cdpm_fk.sim.simulation import parse_faults, parse_trajectory, SensorModel, SensorSimulator

FRAME8 = REPO / 'config' / 'spatial_frame_8.yaml'
CRANE8 = REPO / 'config' / 'spatial_crane_8.yaml'
G = Geometry.from_yaml(FRAME8)


def _rpy(q):
    """Roll, pitch, yaw of ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    R = quat_to_matrix(q)
    return (math.atan2(R[2, 1], R[2, 2]), -math.asin(R[2, 0]), math.atan2(R[1, 0], R[0, 0]))


# --------------------------------------------------------------- trajectories
def test_spatial_trajectories_reach_their_tilts_and_waypoints():
    t = np.linspace(0.0, 40.0, 4001)
    tr = parse_trajectory('lissajous roll_amplitude_rad=0.785 pitch_amplitude_rad=0.6 '
                          'yaw_amplitude_rad=1.5', G)
    x = tr(t)
    assert x.shape == (t.size, 7)
    np.testing.assert_allclose(np.linalg.norm(x[:, 3:], axis=1), 1.0, atol=1e-12)
    assert np.all(x[:, 6] >= 0)
    rpy = np.array([_rpy(q) for q in x[:, 3:]])
    np.testing.assert_allclose(np.abs(rpy).max(axis=0), [0.785, 0.6, 1.5], atol=2e-3)
    ws = np.array(G.workspace)
    assert np.all(x[:, :3] >= ws[:, 0]) and np.all(x[:, :3] <= ws[:, 1])
    wp = parse_trajectory('waypoints points=0,0,1.5,0,0,0;0.4,0.2,1.7,0.6,-0.4,2.5 '
                          'speed_m_s=0.2 angular_speed_rad_s=0.5 loop=false', G)
    end = wp(100.0)
    np.testing.assert_allclose(end[:3], [0.4, 0.2, 1.7], atol=1e-12)
    np.testing.assert_allclose(_rpy(end[3:]), [0.6, -0.4, 2.5], atol=1e-9)
    # the rotation goes along the geodesic at the angular speed limit
    mid = wp(0.5 * wp.period_s)
    step = np.linalg.norm(rotation_error(wp(1.01)[3:], wp(1.0)[3:])) / 0.01
    assert step <= 0.5 + 1e-6
    assert np.linalg.norm(rotation_error(mid[3:], wp(0.0)[3:])) == pytest.approx(
        np.linalg.norm(rotation_error(end[3:], mid[3:])), rel=1e-6)
    s = parse_trajectory('static z=1.2 roll=0.3 yaw=-2', G)(np.zeros(2))
    np.testing.assert_allclose(_rpy(s[0, 3:]), [0.3, 0.0, -2.0], atol=1e-12)
    c = parse_trajectory('circle radius_m=0.3 tilt_amplitude_rad=0.785', G)(t)
    np.testing.assert_allclose(np.hypot(c[:, 0], c[:, 1]), 0.3, atol=1e-12)
    for spec, match in (('static phi=1', "unknown key 'phi'"),
                        ('lissajous center=0,0', "key 'center'"),
                        ('waypoints points=0,0,1,0,0', "key 'points'")):
        with pytest.raises(ValueError, match=match):
            parse_trajectory(spec, G)


# ---------------------------------------------------------------- sensor model
def test_spatial_readings_are_ik_of_the_truth_through_the_joint_map():
    g = Geometry.from_yaml(CRANE8)
    model = SensorModel.from_geometry(g, length_stddev_m=0, angle_stddev_rad=0)
    sim = SensorSimulator(g, sensor_model=model, trajectory=parse_trajectory('lissajous', g))
    out = sim.run(np.linspace(0, 5, 11))
    rho, ang = g.inverse_kinematics(out['pose'])
    np.testing.assert_allclose(out['lengths'], rho, atol=1e-12)
    np.testing.assert_allclose(out['angles'], ang, atol=1e-12)
    np.testing.assert_allclose(g.joints_to_angles(out['arm_angles']), ang, atol=1e-12)
    assert out['arm_angles'].shape == (11, 2 * g.n)


def test_spatial_noise_has_the_yaml_stddev_per_joint():
    sim = SensorSimulator(G, trajectory=parse_trajectory('static', G), seed=4)
    out = sim.run(np.arange(3000) * 0.01)
    rho, ang = G.inverse_kinematics(out['pose'])
    sd_l = np.std(out['lengths'] - rho, axis=0)
    sd_a = np.std(out['angles'] - ang, axis=0)
    # 3000 samples: the sample sd is within 4 % (3 sigma = 3.9 %)
    np.testing.assert_allclose(sd_l, G.length_stddev, rtol=0.04)
    np.testing.assert_allclose(sd_a, G.angle_stddev, rtol=0.04)
    m = SensorModel.from_geometry(G, angle_stddev_rad=0.01)
    assert m.angle_stddev_rad.shape == (2 * G.n,) and np.all(m.angle_stddev_rad == 0.01)


def test_spatial_faults_on_a_length_and_on_one_gimbal_joint():
    spec = ('stuck angles cable_2_elevation start_s=1; bias lengths cable_3 value=0.2 '
            'start_s=1; dropout angles cable_5 start_s=1; dropout angles cable_7_azimuth '
            'mode=nan start_s=1')
    faults = parse_faults(spec, G)
    assert faults[0].cables == (3,) and faults[2].cables == (8, 9)
    t = np.arange(0, 3, 0.05)
    clean = SensorSimulator(G, seed=3).run(t)
    bad = SensorSimulator(G, seed=3, faults=faults).run(t)
    on = t >= 1
    held = bad['angles'][on, 3]
    assert np.all(held == held[0]) and np.std(clean['angles'][on, 3]) > 0.01
    np.testing.assert_allclose(bad['lengths'][on, 2] - clean['lengths'][on, 2], 0.2)
    assert np.all(~bad['angle_present'][on][:, [8, 9]]) and np.all(bad['angle_present'][~on])
    assert np.all(np.isnan(bad['angles'][on, 12])) and np.all(np.isfinite(bad['angles'][on, 13]))
    # every other reading is unchanged, sample by sample
    other = np.ones(2 * G.n, bool)
    other[[3, 8, 9, 12]] = False
    np.testing.assert_array_equal(bad['angles'][:, other], clean['angles'][:, other])
    np.testing.assert_array_equal(np.delete(bad['lengths'], 2, axis=1),
                                  np.delete(clean['lengths'], 2, axis=1))
    with pytest.raises(ValueError, match="unknown cable 'cable_2_tilt'"):
        parse_faults('stuck angles cable_2_tilt', G)


# ------------------------------------------------------- monitor statistics
def test_monitor_statistics_nees_6dof_on_a_short_simulated_run():
    sim = SensorSimulator(G, seed=12, trajectory=parse_trajectory(
        'lissajous roll_amplitude_rad=0.5 pitch_amplitude_rad=0.5', G))
    out = sim.run(np.arange(400) * 0.05)
    stats = AccuracyStats()
    guess = None
    for k in range(400):
        est = estimate(G, lengths=out['lengths'][k], angles=out['angles'][k],
                       initial_guess=guess)
        guess = est.pose
        stats.add(est.pose, out['pose'][k], est.covariance,
                  bound=cramer_rao_bound(G, out['pose'][k]))
    s = stats.summary()
    assert s['dof'] == 6 and s['n'] == 400 and s['nees_n'] == 400
    # 400 chi-square(6) samples: mean sd 0.17, coverage sd 1.1 %
    assert 5.3 < s['nees_mean'] < 6.9, s['nees_mean']
    assert 0.91 < s['coverage95'] < 0.98, s['coverage95']
    # the estimator attains the bound: RMS within 15 % of the bound's
    assert s['position_rms_m'] == pytest.approx(s['bound_position_rms_m'], rel=0.15)
    assert s['orientation_rms_rad'] == pytest.approx(s['bound_orientation_rms_rad'], rel=0.15)
    table = format_summary({'fused': s, 'baselines': {}})
    assert 'rot RMS [deg]' in table and 'NEES expected 6.00' in table


def test_pose_error_is_the_fixed_axis_rotation_vector():
    from cdpm_fk.core.spatial_geometry import quat_multiply, rotvec_to_quat
    truth = np.array([[0.1, 0.2, 1.5, *rotvec_to_quat([0.3, -0.2, 1.0])]])
    d = np.array([0.01, -0.02, 0.03])
    est = truth.copy()
    est[0, 3:] = quat_multiply(rotvec_to_quat(d), truth[0, 3:])
    est[0, :3] += [0.001, 0.002, -0.003]
    np.testing.assert_allclose(pose_error(est, truth)[0], [0.001, 0.002, -0.003, *d],
                               atol=1e-12)
    body = truth.copy()
    body[0, 3:] = quat_multiply(truth[0, 3:], rotvec_to_quat(d))
    assert np.max(np.abs(pose_error(body, truth)[0, 3:] - d)) > 0.005
    s = AccuracyStats()
    s.add(est, truth, np.eye(6) * 1e-4)
    with pytest.raises(ValueError, match='columns'):
        s.add(np.zeros((1, 3)), np.zeros((1, 3)))


# ------------------------------------------------------------ the ROS chain
rclpy = pytest.importorskip('rclpy')


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_sim_fusion_monitor_chain_in_3d(ros_context, ros_namespace):
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from cdpm_fk.ros.accuracy_monitor import AccuracyMonitor
    from cdpm_fk.ros.fusion_node import FusionNode
    from cdpm_fk.ros.qos import SENSOR_OUT_QOS
    from cdpm_fk.ros.sim_sensor_node import SimSensorNode

    def params(**kw):
        return [Parameter(k, value=v) for k, v in kw.items()]

    f = str(FRAME8)
    fusion = FusionNode(context=ros_context, namespace=ros_namespace,
                        diagnostics_topic=ros_namespace + '/diagnostics',
                        parameter_overrides=params(geometry_file=f, warn_period_s=60.0))
    monitor = AccuracyMonitor(context=ros_context, namespace=ros_namespace,
                              parameter_overrides=params(geometry_file=f, print_period_s=0.0))
    sim = SimSensorNode(context=ros_context, namespace=ros_namespace,
                        parameter_overrides=params(
                            geometry_file=f, rate_hz=100.0, seed=5, publish_markers=True,
                            marker_rate_hz=5.0,
                            trajectory='lissajous roll_amplitude_rad=0.4 '
                                       'pitch_amplitude_rad=0.4',
                            faults='stuck angles cable_4_azimuth start_s=0'))
    probe = rclpy.create_node('probe', namespace=ros_namespace, context=ros_context)
    got = {'truth': [], 'angles': [], 'markers': []}
    probe.create_subscription(PoseStamped, 'ground_truth', got['truth'].append, SENSOR_OUT_QOS)
    probe.create_subscription(JointState, 'cable_angles', got['angles'].append, SENSOR_OUT_QOS)
    probe.create_subscription(MarkerArray, 'markers', got['markers'].append, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (fusion, monitor, sim, probe):
        ex.add_node(n)
    try:
        assert wait_for(lambda: monitor.stats['fused'].n + len(monitor._rows_fused) >= 250,
                        60.0, spin=lambda: ex.spin_once(timeout_sec=0.01))
        summary = monitor.finish()
    finally:
        ex.shutdown()
        for n in (fusion, monitor, sim, probe):
            n.destroy_node()
    # ground truth in 3D, the gimbal joints by name, the stuck joint constant
    q = got['truth'][-1].pose
    assert q.position.z > 0.5 and abs(q.orientation.x) + abs(q.orientation.y) > 0.0
    a = got['angles'][-1]
    assert list(a.name) == list(G.angle_joints)
    stuck = [m.position[6] for m in got['angles'][-50:]]
    assert len(set(stuck)) == 1 and len({m.position[7] for m in got['angles'][-50:]}) > 1
    # markers: cables as lines from the anchors to the platform points, in 3D
    cables = got['markers'][-1].markers[1]
    zs = [p.z for p in cables.points]
    assert len(cables.points) == 2 * G.n and max(zs) > 2.5 and min(zs) < 0.5
    assert len(got['markers'][-1].markers[2].points) == 24          # 12 cube edges
    fused = summary['fused']
    assert fused['dof'] == 6 and fused['n'] >= 250
    # a stuck azimuth (held from t = 0 while the platform moves) is a fault the core
    # excludes where it can; the NEES of what is published stays near 6
    assert 4.0 < fused['nees_mean'] < 9.0, fused
    assert fused['position_rms_m'] < 0.05 and fused['orientation_rms_rad'] < 0.1
    for m in ('lengths', 'angles'):
        b = summary['baselines'][m]
        assert b['n'] > 100 and b['dof'] == 6 and b['bound_position_rms_m'] > 0
    assert fusion.counters.internal_errors == 0 and fusion.counters.published >= 250
    assert 'rot RMS [deg]' in format_summary(summary)
