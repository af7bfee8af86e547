"""Tests of the accuracy monitor: statistics on synthetic data, then the node itself."""

import json
import math
from pathlib import Path
import sys

import numpy as np
import pytest

from cdpm_fk.ros.accuracy_monitor import (AccuracyStats, CHI2_95_3DOF, format_live,
                                          format_summary, StampMatcher)
from cdpm_fk.core.geometry import Geometry

from conftest import wait_for

CONFIG = Path(__file__).resolve().parent.parent / 'config'
P = np.array([[4e-4, 1e-4, 2e-4],
              [1e-4, 9e-4, -1e-4],
              [2e-4, -1e-4, 2.5e-3]])          # [m^2, m rad, rad^2], positive definite


# ---------------------------------------------------------------- statistics
def test_rms_and_max_of_known_errors():
    truth = np.zeros((10, 3))
    est = truth + [0.03, 0.04, 0.1]
    s = AccuracyStats()
    s.add(est, truth)
    out = s.summary()
    assert out['n'] == 10
    assert out['position_rms_m'] == pytest.approx(0.05)
    assert out['position_max_m'] == pytest.approx(0.05)
    assert out['orientation_rms_rad'] == pytest.approx(0.1)
    assert math.isnan(out['nees_mean']) and math.isnan(out['bound_position_rms_m'])


def test_orientation_error_is_wrapped():
    s = AccuracyStats()
    s.add([0.0, 0.0, math.pi - 0.01], [0.0, 0.0, -math.pi + 0.01])
    assert s.summary()['orientation_rms_rad'] == pytest.approx(0.02)


@pytest.mark.parametrize('scale, nees, coverage', [
    (1.0, 3.0, 0.95),             # honest covariance
    (0.25, 12.0, None),           # 4x overconfident: NEES x4, far fewer inside
    (4.0, 0.75, None),            # 4x pessimistic
])
def test_nees_and_coverage_of_gaussian_errors(scale, nees, coverage):
    rng = np.random.default_rng(5)
    N = 20000
    e = rng.multivariate_normal(np.zeros(3), P, size=N)
    truth = np.column_stack([rng.uniform(0.5, 1.5, N), rng.uniform(0.4, 1.3, N),
                             rng.uniform(-0.3, 0.3, N)])
    s = AccuracyStats()
    s.add(truth + e, truth, np.broadcast_to(scale * P, (N, 3, 3)))
    out = s.summary()
    # NEES ~ chi2(3)/scale: sd of the mean sqrt(6)/sqrt(N)/scale
    assert out['nees_mean'] == pytest.approx(nees, abs=5 * math.sqrt(6 / N) / scale)
    if coverage is not None:
        assert out['coverage95'] == pytest.approx(coverage, abs=4 * math.sqrt(0.95 * 0.05 / N))
    elif scale < 1:
        assert out['coverage95'] < 0.5
    else:
        assert out['coverage95'] > 0.999
    assert out['position_rms_m'] == pytest.approx(math.sqrt(P[0, 0] + P[1, 1]), rel=0.03)
    assert out['orientation_rms_rad'] == pytest.approx(math.sqrt(P[2, 2]), rel=0.03)


def test_batches_and_single_samples_give_the_same_figures():
    rng = np.random.default_rng(9)
    truth = rng.normal(size=(50, 3))
    est = truth + rng.normal(scale=0.01, size=(50, 3))
    cov = np.broadcast_to(np.diag([1e-4, 1e-4, 1e-4]), (50, 3, 3))
    a, b = AccuracyStats(), AccuracyStats()
    a.add(est, truth, cov, bound=cov, latency_s=np.linspace(0, 1, 50))
    for i in range(50):
        b.add(est[i], truth[i], cov[i], bound=cov[i], latency_s=i / 49)
    sa, sb = a.summary(), b.summary()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k] == pytest.approx(sb[k], rel=1e-12), k


def test_invalid_estimates_and_bad_rows_are_counted_not_averaged():
    s = AccuracyStats()
    est = np.array([[1.0, 1.0, 0.0], [np.nan, np.nan, np.nan], [1.0, 1.1, 0.0]])
    bound = np.array([np.diag([1e-4, 4e-4, 1e-2]), np.full((3, 3), np.nan),
                      np.diag([1e-4, 4e-4, 1e-2])])
    s.add(est, np.ones((3, 3)) * [1.0, 1.0, 0.0], bound=bound)
    out = s.summary()
    assert out['n'] == 2 and out['invalid'] == 1
    assert out['position_rms_m'] == pytest.approx(math.sqrt(0.01 / 2))
    assert out['bound_position_rms_m'] == pytest.approx(math.sqrt(5e-4))
    assert out['bound_orientation_rms_rad'] == pytest.approx(0.1)


def test_latency_percentiles():
    s = AccuracyStats()
    s.add(np.zeros((101, 3)), np.zeros((101, 3)), latency_s=np.arange(101) * 1e-3)
    out = s.summary()
    assert out['latency_p50_s'] == pytest.approx(0.050)
    assert out['latency_p95_s'] == pytest.approx(0.095)
    assert out['latency_max_s'] == pytest.approx(0.100)


def test_chi2_quantile_constant():
    scipy_stats = pytest.importorskip('scipy.stats')
    assert CHI2_95_3DOF == pytest.approx(scipy_stats.chi2.ppf(0.95, 3), rel=1e-12)


# ------------------------------------------------------------------- matching
def test_stamp_matcher_pairs_in_either_order_nearest_within_tolerance():
    m = StampMatcher(tolerance_ns=1000, max_age_ns=10**6)
    assert m.add_a(5000, 'a5') is None
    assert m.add_b(5400, 'b5') == ('a5', 'b5')           # b after a
    assert m.add_b(9000, 'b9') is None
    assert m.add_b(9600, 'b9.6') is None
    assert m.add_a(9500, 'a9.5') == ('a9.5', 'b9.6')      # nearest, not first
    assert m.add_a(20000, 'a20') is None                   # 2000 ns from b19 is too far
    assert m.add_b(22001, 'b22') is None
    assert m.pending('a') == 1 and m.pending('b') == 2
    m.add_b(2_000_000, 'late')                             # everything older than 1 ms expires
    assert m.dropped == {'a': 1, 'b': 2}
    assert m.pending('a') == 0 and m.pending('b') == 1


def test_format_summary_lists_every_estimator():
    s = AccuracyStats()
    cov = np.broadcast_to(np.eye(3) * 1e-4, (4, 3, 3))
    s.add(np.zeros((4, 3)) + 0.01, np.zeros((4, 3)), cov, bound=cov, latency_s=[1e-3] * 4)
    summary = {'fused': s.summary(), 'baselines': {'lengths': s.summary()},
               'unmatched_poses': 0}
    table = format_summary(summary)
    assert 'fused (fusion_node)' in table and 'lengths only (core)' in table
    assert ' 1.41 ' in table                               # pos RMS [cm] = sqrt(2) cm
    assert 'pos RMS 1.41 cm' in format_live(3.0, summary)
    assert 'waiting' in format_live(0.0, {'fused': AccuracyStats().summary()})


# ------------------------------------------------------------------- the node
rclpy = pytest.importorskip('rclpy')


@pytest.mark.ros
def test_monitor_node_matches_by_stamp_and_writes_the_summary(
        start_process, ros_context, ros_namespace, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from cdpm_fk.ros.qos import DIAGNOSTICS_QOS

    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    g = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
    N, W = 200, 20                                         # measured, warm-up samples
    summary_file = tmp_path / 'summary.json'
    proc = start_process([sys.executable, '-m', 'cdpm_fk.ros.accuracy_monitor', '--ros-args',
                          '-r', f'__ns:={ros_namespace}', '-p', f'summary_file:={summary_file}',
                          '-p', 'diagnostics_period_s:=0.2', '-p', 'print_period_s:=0.5'],
                         name='monitor')
    node = rclpy.create_node('monitor_test_feeder', namespace=ros_namespace,
                             context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        # Reliable writers that keep every sample.  On this loopback Fast DDS sometimes
        # completes the reader side of a match late (the monitor idles while the first
        # samples go missing and the rest trickle in): the first W samples are a
        # warm-up with the same constant error, so the figures below are exact for
        # whichever of them arrive, and at least the N after them must all match.
        keep_all = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=N + W + 10,
                              reliability=ReliabilityPolicy.RELIABLE)
        pubs = {'truth': node.create_publisher(PoseStamped, 'ground_truth', keep_all),
                'pose': node.create_publisher(PoseWithCovarianceStamped, 'pose', keep_all),
                'lengths': node.create_publisher(JointState, 'cable_lengths', keep_all),
                'angles': node.create_publisher(JointState, 'cable_angles', keep_all)}
        diags = []
        node.create_subscription(DiagnosticArray, '/diagnostics', diags.append,
                                 DIAGNOSTICS_QOS)

        def spin():
            ex.spin_once(timeout_sec=0.02)
        assert wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                        20.0, spin=spin), proc.output()
        rng = np.random.default_rng(2)
        err = np.array([0.006, -0.008, 0.02])              # a constant error: 1 cm, 0.02 rad
        cov = np.diag([1e-4, 1e-4, 4e-4])
        t0 = node.get_clock().now().nanoseconds
        for k in range(W + N):
            # paced at 200 Hz like the simulator (the monitor's QoS keeps 5-10 messages)
            t = t0 + k * 5_000_000
            wait_for(lambda: node.get_clock().now().nanoseconds >= t, 1.0, spin=spin)
            stamp = rclpy.time.Time(nanoseconds=t).to_msg()
            pose = np.array([rng.uniform(0.6, 1.4), rng.uniform(0.5, 1.2),
                             rng.uniform(-0.3, 0.3)])
            truth = PoseStamped()
            truth.header.stamp = stamp
            truth.pose.position.x, truth.pose.position.y = pose[:2]
            truth.pose.orientation.z = math.sin(pose[2] / 2)
            truth.pose.orientation.w = math.cos(pose[2] / 2)
            est = PoseWithCovarianceStamped()
            est.header.stamp = stamp
            est.pose.pose.position.x, est.pose.pose.position.y = pose[:2] + err[:2]
            est.pose.pose.orientation.z = math.sin((pose[2] + err[2]) / 2)
            est.pose.pose.orientation.w = math.cos((pose[2] + err[2]) / 2)
            c6 = np.diag([0.0, 0.0, 1e-6, 1e-6, 1e-6, 0.0])
            c6[np.ix_([0, 1, 5], [0, 1, 5])] = cov
            est.pose.covariance = c6.ravel().tolist()
            rho, theta = g.inverse_kinematics(pose)        # exact readings
            L = JointState(name=list(g.length_joints), position=rho.tolist())
            A = JointState(name=list(g.angle_joints),
                           position=g.theta_to_arm(theta).tolist())
            L.header.stamp = A.header.stamp = stamp
            # pose before truth for half of them: the matcher takes either order
            order = ['pose', 'truth'] if k % 2 else ['truth', 'pose']
            for key in order + ['lengths', 'angles']:
                pubs[key].publish({'truth': truth, 'pose': est, 'lengths': L,
                                   'angles': A}[key])

        def matched():
            for d in diags:
                for st in d.status:
                    if st.name.endswith('fused pose vs ground truth'):
                        vals = {kv.key: kv.value for kv in st.values}
                        if int(vals.get('n', 0)) >= N:
                            return True
            return False
        assert wait_for(matched, 20.0, spin=spin), proc.output()
    finally:
        ex.shutdown()
        node.destroy_node()
    proc.stop_cleanly()
    summary = json.loads(summary_file.read_text())
    fused = summary['fused']
    assert N <= fused['n'] <= N + W and summary['unmatched_poses'] == 0
    assert fused['position_rms_m'] == pytest.approx(0.01, rel=1e-6)
    assert fused['orientation_rms_rad'] == pytest.approx(0.02, rel=1e-6)
    assert fused['nees_mean'] == pytest.approx(0.36 + 0.64 + 1.0, rel=1e-6)
    assert fused['latency_p50_s'] >= 0.0
    bound = fused['bound_position_rms_m']
    assert 0.001 < bound < 0.05                            # cm-level at the YAML noise
    for method in ('lengths', 'angles'):                   # exact readings: exact poses
        # the sensor subscriptions are best effort (README: topics and QoS): a few may be lost
        assert summary['baselines'][method]['n'] >= 0.9 * N
        assert summary['baselines'][method]['position_rms_m'] < 1e-6
    out = proc.output()
    assert 'fused (fusion_node)' in out and 'lengths only (core)' in out
