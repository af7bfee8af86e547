"""Node-level tests of sim_sensor_node: its own process, a private domain and namespace."""

import math
from pathlib import Path
import sys
import time

import numpy as np
import pytest

from cdpm_fk.core.geometry import Geometry, wrap_angle

from conftest import wait_for

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk.ros.conversions import stamp_to_ns as _ns  # noqa: E402
from cdpm_fk.ros.qos import SENSOR_OUT_QOS  # noqa: E402

pytestmark = pytest.mark.ros

CONFIG = Path(__file__).resolve().parent.parent / 'config'
MODULE = 'cdpm_fk.ros.sim_sensor_node'


class Collector:
    """In-process subscriber to the sim's three topics (own node and executor)."""

    def __init__(self, context, namespace):
        self.node = rclpy.create_node('sim_test_collector', namespace=namespace,
                                      context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.msgs = {'lengths': [], 'angles': [], 'truth': []}
        for key, topic, mtype in (('lengths', 'cable_lengths', JointState),
                                  ('angles', 'cable_angles', JointState),
                                  ('truth', 'ground_truth', PoseStamped)):
            self.node.create_subscription(
                mtype, topic, lambda m, k=key: self.msgs[k].append((time.time_ns(), m)),
                SENSOR_OUT_QOS)

    def spin(self):
        self.executor.spin_once(timeout_sec=0.02)

    def by_stamp(self, key):
        return {_ns(m.header.stamp): m for _, m in self.msgs[key]}

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def collector(ros_context, ros_namespace):
    c = Collector(ros_context, ros_namespace)
    yield c
    c.close()


def _args(namespace, **params):
    argv = ['--ros-args', '-r', f'__ns:={namespace}']
    for k, v in params.items():
        argv += ['-p', f'{k}:={v}']
    return argv


def _start(start_process, namespace, **params):
    return start_process([sys.executable, '-m', MODULE] + _args(namespace, **params),
                         name='sim')


def test_publishes_ik_of_ground_truth_with_one_stamp(start_process, collector, ros_namespace):
    path = CONFIG / 'four_cable_robot.yaml'
    g = Geometry.from_yaml(path)
    proc = _start(start_process, ros_namespace, geometry_file=path, rate_hz=100,
                  length_stddev_m=0, angle_stddev_rad=0, seed=3)
    assert wait_for(lambda: min(len(v) for v in collector.msgs.values()) >= 40, 20.0,
                    spin=collector.spin), proc.output()
    lengths, angles, truth = (collector.by_stamp(k) for k in ('lengths', 'angles', 'truth'))
    common = sorted(set(lengths) & set(angles) & set(truth))
    assert len(common) >= 30
    for t in common:
        L, A, P = lengths[t], angles[t], truth[t]
        assert list(L.name) == list(g.length_joints)           # reel_1 .. reel_4
        assert list(A.name) == list(g.angle_joints)            # arm_1 .. arm_4
        assert P.header.frame_id == g.frame_id
        q = P.pose.orientation
        pose = [P.pose.position.x, P.pose.position.y, 2.0 * math.atan2(q.z, q.w)]
        rho, theta = g.inverse_kinematics(pose)
        np.testing.assert_allclose(L.position, rho, atol=1e-9)
        np.testing.assert_allclose(wrap_angle(np.array(A.position) - g.theta_to_arm(theta)),
                                   0.0, atol=1e-9)
    period_s = np.median(np.diff(common)) * 1e-9
    assert period_s == pytest.approx(0.01, rel=0.2)
    proc.stop_cleanly()                                         # SIGINT: clean exit


def test_faults_latency_and_skew_reach_the_topics(start_process, collector, ros_namespace):
    faults = ("['dropout angles cable_2', 'dropout lengths cable_3 mode=nan', "
              "'silent lengths start_s=1.5']")
    proc = _start(start_process, ros_namespace, rate_hz=100, faults=faults,
                  angle_stamp_skew_s=0.003, angle_latency_s=0.05)

    # wait until the length topic has gone silent for half a second of ground truth
    def silent_long_enough():
        if not collector.msgs['lengths'] or not collector.msgs['truth']:
            return False
        last_len = max(_ns(m.header.stamp) for _, m in collector.msgs['lengths'])
        last_truth = _ns(collector.msgs['truth'][-1][1].header.stamp)
        return last_truth - last_len > 0.5e9
    # (bounded: a loaded machine delays the start-up and discovery, not the check)
    assert wait_for(silent_long_enough, 60.0, spin=collector.spin), proc.output()
    lengths, angles, truth = (collector.by_stamp(k) for k in ('lengths', 'angles', 'truth'))
    first_truth = min(truth)
    # silent from 1.5 s after the node's first sample (received truth starts later)
    assert max(lengths) - first_truth < 1.5e9 + 0.02e9
    assert max(angles) > max(lengths) + 0.4e9                   # angles keep coming
    for m in lengths.values():                                  # NaN dropout of cable_3
        assert list(m.name) == ['cable_1', 'cable_2', 'cable_3']
        assert math.isnan(m.position[2]) and math.isfinite(m.position[0])
    for m in angles.values():                                   # cable_2 missing
        assert list(m.name) == ['cable_1', 'cable_3']
    # angle stamps are the truth stamps + 3 ms; lengths carry the truth stamps
    after = first_truth + 3_000_000                             # all published after discovery
    assert any(t > after for t in angles) and any(t > after for t in lengths)
    assert {t - 3_000_000 for t in angles if t > after} <= set(truth)
    assert {t for t in lengths if t > after} <= set(truth)
    # angles published 50 ms after their measurement, lengths without delay
    delay_angles = np.median([rx - _ns(m.header.stamp) + 3_000_000
                              for rx, m in collector.msgs['angles']]) * 1e-9
    delay_lengths = np.median([rx - _ns(m.header.stamp)
                               for rx, m in collector.msgs['lengths']]) * 1e-9
    assert 0.05 <= delay_angles < 0.09
    assert delay_lengths < 0.03


def test_true_robot_differs_from_the_estimators_file(start_process, collector, ros_namespace):
    """true_geometry_file and seeded robot errors make the readings; the truth stays the pose."""
    from cdpm_fk.sim.simulation import perturbed_geometry
    path, true_path = CONFIG / 'four_cable_robot.yaml', CONFIG / 'four_cable_pulleys.yaml'
    g = Geometry.from_yaml(path)
    sizes = dict(anchor_m=0.004, length_offset_m=0.02, length_scale=0.002,
                 angle_offset_rad=0.03, pulley_radius_m=0.002)
    true = perturbed_geometry(Geometry.from_yaml(true_path), seed=7, **sizes)
    params = {f'robot_error_{k}': v for k, v in sizes.items()}
    proc = _start(start_process, ros_namespace, geometry_file=path, rate_hz=100,
                  true_geometry_file=true_path, robot_error_seed=7, length_stddev_m=0,
                  angle_stddev_rad=0, **params)
    assert wait_for(lambda: min(len(v) for v in collector.msgs.values()) >= 20, 20.0,
                    spin=collector.spin), proc.output()
    lengths, angles, truth = (collector.by_stamp(k) for k in ('lengths', 'angles', 'truth'))
    common = sorted(set(lengths) & set(angles) & set(truth))
    assert len(common) >= 10
    for t in common:
        L, A, P = lengths[t], angles[t], truth[t]
        assert list(L.name) == list(g.length_joints)           # the estimator's file's names
        q = P.pose.orientation
        pose = [P.pose.position.x, P.pose.position.y, 2.0 * math.atan2(q.z, q.w)]
        rho, theta = true.inverse_kinematics(pose)
        np.testing.assert_allclose(L.position, true.reported_lengths(rho), atol=1e-9)
        np.testing.assert_allclose(wrap_angle(np.array(A.position) - true.theta_to_arm(theta)),
                                   0.0, atol=1e-9)
        assert np.max(np.abs(np.array(L.position) - g.inverse_kinematics(pose)[0])) > 1e-3
    proc.stop_cleanly()


@pytest.mark.parametrize('params, match', [
    ({'robot_error_anchor_m': -1.0, 'robot_error_seed': 1},
     'parameter robot_error_anchor_m: must be >= 0'),
    ({'robot_error_anchor_m': 0.01}, 'parameter robot_error_seed: robot_error_* sizes are set'),
    ({'rate_hz': 'fast'}, 'parameter rate_hz: expected a number'),
    ({'trajectory': 'spiral'}, "unknown kind 'spiral'"),
    ({'faults': "'stuck angles cable_7'"}, "unknown cable 'cable_7'"),
    ({'geometry_file': '/nonexistent/robot.yaml'}, 'cannot read robot geometry file'),
])
def test_bad_parameters_give_one_error_line(start_process, ros_namespace, params, match):
    proc = _start(start_process, ros_namespace, **params)
    assert wait_for(lambda: not proc.alive(), 20.0)
    out = proc.output().strip()
    assert proc.popen.returncode == 2
    assert len(out.splitlines()) == 1 and 'Traceback' not in out
    assert out.startswith('sim_sensor_node: error:') and match in out
