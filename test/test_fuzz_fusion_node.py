"""
Seeded fuzz of the running fusion node (its own process, ``python -m cdpm_fk.ros.fusion_node``).

At least 10,000 random malformed ``sensor_msgs/JointState`` messages go to both
inputs through best-effort and reliable publishers: random, duplicate, empty and
unknown names, ``position`` shorter or longer than ``name`` or empty, NaN, inf,
huge and denormal values, zero, negative, future, too old and backward stamps,
and now and then thousands of joints.  Then good traffic.  The node must stay
alive, publish no non-finite value and no non-SPD covariance, count the rejects
by reason in its diagnostics (nothing caught as an internal or estimator
error), and be back to correct poses within one second of good data.

The publisher is bounded: it waits (bounded) whenever the node's
``messages_received`` in diagnostics lags more than ``MAX_IN_FLIGHT`` messages
behind, so the node's best-effort queues are not simply overrun.
"""

import math
import sys
import time

from conftest import REPO, wait_for
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cdpm_fk import Geometry  # noqa: E402
from cdpm_fk.ros.conversions import (MESSAGE_REJECT_REASONS, quaternion_to_yaw,  # noqa: E402
                                     stamp_to_ns)
from cdpm_fk.ros.qos import POSE_QOS, SENSOR_IN_QOS, SENSOR_OUT_QOS  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

YAML = REPO / 'config' / 'four_cable_robot.yaml'
N_MESSAGES = 10_000
MAX_IN_FLIGHT = 300
SEED = 20261213
NS_PER_S = 1_000_000_000
SPECIALS = [math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e308, -1e308,
            1.7976931348623157e308, 5e-324, -5e-324, 1e-310, 2.2250738585072014e-308,
            1e-6, 1e6, 7.0, -7.0, 1.0, 2.0, 6.3, -6.3]


def random_message(rng, known, now_ns, last_ns):
    """
    One malformed (or, by chance, valid) JointState.

    Returns
    -------
    JointState

    """
    m = JointState()
    shape = rng.random()
    if shape < 0.01:
        n = int(rng.integers(1000, 4000))                  # thousands of joints
    elif shape < 0.08:
        n = 0
    else:
        n = int(rng.integers(1, 2 * len(known) + 2))
    kinds = rng.random(n)
    names = []
    for k in range(n):
        if kinds[k] < 0.6:
            names.append(known[int(rng.integers(len(known)))])   # known (maybe duplicate)
        elif kinds[k] < 0.7:
            names.append('')
        elif kinds[k] < 0.8 and names:
            names.append(names[-1])                              # duplicate
        else:
            names.append(''.join(chr(int(c)) for c in rng.integers(33, 0x2FF,
                                                                   rng.integers(1, 12))))
    m.name = names
    size = n if rng.random() < 0.7 else int(rng.choice([0, max(n - 1, 0), n + 1,
                                                        int(rng.integers(0, 3 * n + 2))]))
    vals = rng.uniform(-10.0, 10.0, size)
    special = rng.random(size) < 0.4
    picks = rng.integers(len(SPECIALS), size=size)
    m.position = [SPECIALS[int(p)] if s else float(v) for v, s, p in zip(vals, special, picks)]
    if rng.random() < 0.1:
        m.velocity = [float(v) for v in rng.normal(size=int(rng.integers(0, 5)))]
        m.effort = [math.nan] * int(rng.integers(0, 5))
    r = rng.random()
    if r < 0.1:
        stamp = 0
    elif r < 0.15:
        stamp = -int(rng.integers(1, 10 ** 12))                # negative seconds
    elif r < 0.3:
        stamp = now_ns + int(rng.integers(2, 10 ** 4)) * 10 ** 8   # future (>= 0.2 s)
    elif r < 0.4:
        stamp = now_ns - int(rng.integers(2, 100)) * NS_PER_S    # too old
    elif r < 0.5:
        stamp = last_ns - int(rng.integers(0, 10 ** 6))          # backward / repeated
    elif r < 0.53:
        stamp = int(rng.integers(2 ** 31 - 2, 2 ** 31)) * NS_PER_S   # end of int32 time
    else:
        stamp = now_ns + int(rng.integers(-2 * 10 ** 6, 10 ** 6))   # about now
    sec, nsec = divmod(stamp, NS_PER_S)
    sec = max(min(sec, 2 ** 31 - 1), -2 ** 31)
    if rng.random() < 0.02:
        nsec = int(rng.integers(NS_PER_S, 2 ** 32))            # nanosec out of range
    m.header.stamp.sec, m.header.stamp.nanosec = int(sec), int(nsec)
    if rng.random() < 0.05:
        m.header.frame_id = 'x' * int(rng.integers(0, 300))
    return m


def values_of(diag):
    return {kv.key: kv.value for kv in diag.status[0].values}


@pytest.mark.timeout(120)
def test_fuzzed_inputs_then_good_traffic(start_process, ros_context, ros_namespace):
    ns = ros_namespace
    proc = start_process([sys.executable, '-m', 'cdpm_fk.ros.fusion_node',
                          '--ros-args', '-r', f'__ns:={ns}', '-p', f'geometry_file:={YAML}',
                          '-p', 'diagnostics_period_s:=0.1', '-p', 'qos_depth:=1000',
                          '-r', f'/diagnostics:={ns}/diagnostics'], name='fusion_node')
    g = Geometry.from_yaml(YAML)
    known = list(g.length_joints) + list(g.angle_joints)
    node = Node('fuzzer', namespace=ns, context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        pubs = [node.create_publisher(JointState, topic, qos)
                for topic in ('cable_lengths', 'cable_angles')
                for qos in (SENSOR_IN_QOS, SENSOR_OUT_QOS)]
        poses, diags = [], []
        node.create_subscription(PoseWithCovarianceStamped, 'pose', poses.append, POSE_QOS)
        node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)

        def spin():
            executor.spin_once(timeout_sec=0.002)
            assert proc.alive(), proc.output()

        assert wait_for(lambda: all(p.get_subscription_count() for p in pubs) and diags,
                        30.0, spin=spin), proc.output()

        def received():
            return sum(int(v) for v in values_of(diags[-1])['messages_received'].split())

        rng = np.random.default_rng(SEED)
        now = node.get_clock().now().nanoseconds
        last = now
        t_fuzz = time.monotonic()
        for k in range(N_MESSAGES):
            if k % 200 == 0:
                now = node.get_clock().now().nanoseconds
                assert wait_for(lambda: k - received() <= MAX_IN_FLIGHT, 10.0, spin=spin), \
                    f'node stuck at {received()} of {k} messages'
            m = random_message(rng, known, now, last)
            last = max(last, stamp_to_ns(m.header.stamp) if m.header.stamp.sec < 2 ** 30
                       else last)
            pubs[int(rng.integers(len(pubs)))].publish(m)
            if k % 20 == 0:
                spin()
        # everything delivered (best effort may still lose a few): bounded wait
        wait_for(lambda: received() >= N_MESSAGES, 10.0, spin=spin)
        fuzz_s = time.monotonic() - t_fuzz
        got = received()
        n_fuzz_poses = len(poses)           # checked below, with the good ones
        v = values_of(diags[-1])
        rejected = {r: int(v[f'rejected.{r}']) for r in MESSAGE_REJECT_REASONS}
        assert v['internal_errors'] == '0' and v['estimator_errors'] == '0', v
        assert got >= 0.98 * N_MESSAGES, (got, v)
        for reason in MESSAGE_REJECT_REASONS:          # every kind of garbage was seen
            assert rejected[reason] > 0, (reason, rejected)
        assert sum(rejected.values()) >= 0.8 * got, rejected
        assert int(v['rejected_values.nonfinite']) > 0

        # good traffic: correct poses within one second of the first good pair
        truth = np.array([1.5, 1.0, 0.1])
        L, T = g.inverse_kinematics(truth)
        good_rng = np.random.default_rng(SEED + 1)

        def send_good():
            stamp = node.get_clock().now().to_msg()
            for pub, names, values in (
                    (pubs[1], g.length_joints, L + good_rng.normal(0, g.length_stddev)),
                    (pubs[3], g.angle_joints,
                     g.theta_to_arm(T + good_rng.normal(0, g.angle_stddev)))):
                m = JointState()
                m.header.stamp = stamp
                m.name = list(names)
                m.position = [float(x) for x in values]
                pub.publish(m)

        def correct():
            if len(poses) <= n_fuzz_poses:
                return False
            pp = poses[-1].pose.pose
            est = [pp.position.x, pp.position.y, quaternion_to_yaw(pp.orientation)]
            return np.allclose(est, truth, atol=[0.03, 0.03, 0.1])

        t_good = time.monotonic()
        assert wait_for(correct, 1.0,
                        spin=lambda: (send_good(), spin(), time.sleep(0.005))), \
            (len(poses), n_fuzz_poses)
        recovery_s = time.monotonic() - t_good
        # every pose published, from the fuzz and after it: never an empty check
        assert len(poses) > n_fuzz_poses
        for p in poses:
            cov = np.array(p.pose.covariance).reshape(6, 6)
            pp = p.pose.pose
            vals = [pp.position.x, pp.position.y, pp.position.z, pp.orientation.x,
                    pp.orientation.y, pp.orientation.z, pp.orientation.w]
            assert np.all(np.isfinite(vals)) and np.all(np.isfinite(cov)), p
            assert np.all(np.linalg.eigvalsh(cov) > 0), cov
        print(f'fuzz: {N_MESSAGES} sent in {fuzz_s:.1f} s, {got} received, rejected '
              f'{sum(rejected.values())} {rejected}, values {v["rejected_values.nonfinite"]} '
              f'nonfinite {v["rejected_values.length_out_of_range"]} length '
              f'{v["rejected_values.angle_out_of_range"]} angle, resets {v["resets"]}, '
              f'{n_fuzz_poses} poses from fuzz (all finite, SPD), correct again after '
              f'{recovery_s * 1e3:.0f} ms')
    finally:
        executor.shutdown()
        node.destroy_node()
    assert proc.alive(), proc.output()
    proc.stop_cleanly()
