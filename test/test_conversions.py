"""Tests of cdpm_fk.ros.conversions: JointState <-> arrays, pose/odometry messages."""

import math
import struct

import numpy as np
import pytest

from cdpm_fk.ros.conversions import (ANGLES, covariance_6x6, fill_odometry_msg, fill_pose_msg,
                                     JointStateParser, LENGTHS, ns_to_stamp, quaternion_to_yaw,
                                     stamp_to_ns, yaw_to_quaternion)

NAMES = ('c1', 'c2', 'c3')


@pytest.fixture
def shared():
    """Parser of a robot whose length and angle joints share the cable names."""
    return JointStateParser(NAMES, NAMES, max_length_m=50.0)


@pytest.fixture
def distinct():
    """Parser of a robot with separate reel_i / arm_i joint names."""
    return JointStateParser(('reel_1', 'reel_2', 'reel_3'), ('arm_1', 'arm_2', 'arm_3'),
                            max_length_m=50.0)


def test_any_order_extra_joints_ignored(shared):
    r = shared.parse(['extra', 'c3', 'c1', 'c2'], [9.0, 3.0, 1.0, 2.0], LENGTHS)
    assert r.reject is None and r.arm_angles is None and not r.combined
    np.testing.assert_array_equal(r.lengths, [1.0, 2.0, 3.0])
    r = shared.parse(['c2'], [0.5], ANGLES)          # same names: the topic decides
    assert r.lengths is None
    np.testing.assert_array_equal(r.arm_angles, [np.nan, 0.5, np.nan])


@pytest.mark.parametrize('names, positions, reason', [
    ([], [], 'empty'),
    ([], [1.0], 'empty'),
    (['c1', 'c2'], [1.0], 'size_mismatch'),          # position shorter than name
    (['c1'], [1.0, 2.0], 'size_mismatch'),
    (['c1', 'c2', 'c1'], [1.0, 2.0, 3.0], 'duplicate_name'),
    (['x', 'y', ''], [1.0, 2.0, 3.0], 'no_known_joint'),
    (['c1', 'c2'], [math.nan, -1.0], 'no_valid_value'),
])
def test_message_rejects(shared, names, positions, reason):
    assert shared.parse(names, positions, LENGTHS).reject == reason


@pytest.mark.parametrize('topic, values, reason', [
    (LENGTHS, [math.nan, 1.0, 1.0], 'nonfinite'),
    (LENGTHS, [math.inf, 1.0, 1.0], 'nonfinite'),
    (LENGTHS, [0.0, 1.0, 1.0], 'length_out_of_range'),
    (LENGTHS, [-0.5, 1.0, 1.0], 'length_out_of_range'),
    (LENGTHS, [5e-324, 1.0, 1.0], 'length_out_of_range'),   # denormal
    (LENGTHS, [1e300, 1.0, 1.0], 'length_out_of_range'),
    (ANGLES, [-math.inf, 0.1, 0.1], 'nonfinite'),
    (ANGLES, [7.0, 0.1, 0.1], 'angle_out_of_range'),
])
def test_invalid_values_become_missing(shared, topic, values, reason):
    r = shared.parse(list(NAMES), values, topic)
    assert r.reject is None and r.value_rejects == {reason: 1}
    arr = r.lengths if topic == LENGTHS else r.arm_angles
    assert math.isnan(arr[0]) and np.all(np.isfinite(arr[1:]))


@pytest.mark.parametrize('topic', [LENGTHS, ANGLES])
def test_combined_message_on_either_topic(distinct, topic):
    names = ['arm_2', 'reel_1', 'reel_2', 'reel_3', 'arm_1', 'arm_3']
    r = distinct.parse(names, [0.2, 1.0, 2.0, 3.0, 0.1, 0.3], topic)
    assert r.combined
    np.testing.assert_array_equal(r.lengths, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(r.arm_angles, [0.1, 0.2, 0.3])
    # a message of the other kind on a topic is read by its names
    r = distinct.parse(['arm_1'], [0.1], LENGTHS)
    assert r.lengths is None and r.arm_angles[0] == 0.1


def test_thousands_of_joints_are_fast_and_ignored(shared):
    names = [f'j{k}' for k in range(5000)] + ['c1']
    r = shared.parse(names, [1.0] * 5001, LENGTHS)
    assert r.reject is None and r.lengths[0] == 1.0


def test_stamp_round_trip():
    from builtin_interfaces.msg import Time
    t_ns = 1_700_000_000_123_456_789
    assert stamp_to_ns(ns_to_stamp(t_ns, Time())) == t_ns


def test_covariance_layout():
    cov3 = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    c = covariance_6x6(cov3, 1e-6).reshape(6, 6)
    np.testing.assert_array_equal(c[np.ix_([0, 1, 5], [0, 1, 5])], cov3)
    np.testing.assert_array_equal(np.diag(c)[2:5], [1e-6] * 3)
    off = c.copy()
    off[np.ix_([0, 1, 5], [0, 1, 5])] = 0
    np.fill_diagonal(off, 0)
    assert not off.any()
    assert np.all(np.linalg.eigvalsh(c) > 0)


@pytest.mark.parametrize('phi', [0.0, 0.5, -2.0, math.pi, -math.pi + 1e-9, 3.0])
def test_quaternion_round_trip(phi):
    from geometry_msgs.msg import Quaternion
    q = Quaternion()
    q.x, q.y, q.z, q.w = yaw_to_quaternion(phi)
    assert math.isclose(math.hypot(q.z, q.w), 1.0)
    d = quaternion_to_yaw(q) - phi
    assert abs(math.atan2(math.sin(d), math.cos(d))) < 1e-12


def test_fill_pose_and_odometry():
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    cov3 = np.diag([1e-4, 2e-4, 3e-3])
    m = fill_pose_msg(PoseWithCovarianceStamped(), stamp_ns=5_000_000_001, frame_id='base',
                      pose=[1.0, 2.0, 0.5], covariance=cov3, fixed_variance=1e-6)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (5, 1)
    assert m.header.frame_id == 'base' and m.pose.pose.position.x == 1.0
    assert math.isclose(quaternion_to_yaw(m.pose.pose.orientation), 0.5)
    assert m.pose.covariance[35] == 3e-3 and m.pose.covariance[14] == 1e-6
    P = np.diag([1e-4, 2e-4, 3e-3, 0.01, 0.04, 0.09])
    o = fill_odometry_msg(Odometry(), stamp_ns=1, frame_id='base', child_frame_id='plat',
                          pose=[0.0, 0.0, math.pi / 2], velocity=[1.0, 0.0, 0.2],
                          covariance=P, fixed_variance=1e-6)
    assert o.child_frame_id == 'plat'
    # base-frame +X velocity is platform -Y when the platform is turned by +90 deg
    assert math.isclose(o.twist.twist.linear.x, 0.0, abs_tol=1e-12)
    assert math.isclose(o.twist.twist.linear.y, -1.0)
    assert o.twist.twist.angular.z == 0.2
    tc = np.array(o.twist.covariance).reshape(6, 6)
    np.testing.assert_allclose(np.diag(tc)[[0, 1, 5]], [0.04, 0.01, 0.09], atol=1e-15)


def test_pose_writer_reused_matches_fresh_messages():
    """One reused message carries exactly what a fresh one would, whatever came before."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from cdpm_fk.ros.conversions import PoseMsgWriter
    rng = np.random.default_rng(3)
    writer = PoseMsgWriter(PoseWithCovarianceStamped(), frame_id='base', fixed_variance=2e-6)
    for k, kind in enumerate(['planar', 'planar', 'spatial', 'planar', 'spatial', 'spatial']):
        stamp_ns = 1_700_000_000_000_000_000 + 7919 * k
        A = rng.normal(size=(6, 6))
        if kind == 'planar':
            pose = np.array([rng.normal(), rng.normal(), rng.uniform(-3.0, 3.0)])
            cov = A[:3, :3] @ A[:3, :3].T
            want_cov = covariance_6x6(cov, 2e-6)
            want_pos = (pose[0], pose[1], 0.0)
            want_q = yaw_to_quaternion(pose[2])
        else:
            q = rng.normal(size=4)
            pose = np.concatenate([rng.normal(size=3), q / np.linalg.norm(q)])
            cov = A @ A.T + 1e-9 * A               # slightly asymmetric: published symmetrised
            want_cov = (0.5 * (cov + cov.T)).reshape(36)
            want_pos, want_q = tuple(pose[:3]), tuple(pose[3:])
        m = writer.write(stamp_ns, pose, cov)
        assert m is writer.msg and m.header.frame_id == 'base'
        assert stamp_to_ns(m.header.stamp) == stamp_ns
        p, o = m.pose.pose.position, m.pose.pose.orientation
        assert (p.x, p.y, p.z) == want_pos and (o.x, o.y, o.z, o.w) == want_q
        np.testing.assert_array_equal(m.pose.covariance, want_cov)
        fresh = fill_pose_msg(PoseWithCovarianceStamped(), stamp_ns=stamp_ns, frame_id='base',
                              pose=pose, covariance=cov, fixed_variance=2e-6)
        np.testing.assert_array_equal(fresh.pose.covariance, want_cov)
        assert fresh.pose.pose == m.pose.pose and fresh.header == m.header


def test_parser_values_cached_per_name_list(shared):
    """The per-name-list plan follows a topic's names when they change."""
    a = shared.values(['c1', 'c2', 'c3'], [1.0, 2.0, 3.0], LENGTHS)
    np.testing.assert_array_equal(a[1], [1.0, 2.0, 3.0])
    b = shared.values(['c3', 'c1'], [3.5, 1.5], LENGTHS)           # new order, one missing
    np.testing.assert_array_equal(b[1], [1.5, np.nan, 3.5])
    assert shared.values(['c3', 'c3'], [1.0, 1.0], LENGTHS)[0] == 'duplicate_name'
    assert shared.values(['c3', 'c3'], [1.0], LENGTHS)[0] == 'size_mismatch'
    c = shared.values(['c1', 'c2', 'c3'], [1.0, math.nan, 99.0], LENGTHS)
    np.testing.assert_array_equal(c[1], [1.0, np.nan, np.nan])
    assert c[3] == {'nonfinite': 1, 'length_out_of_range': 1}
    d = shared.values(['c2'], [0.25], ANGLES)                       # the other topic: angles
    assert d[1] is None
    np.testing.assert_array_equal(d[2], [np.nan, 0.25, np.nan])


def _reference_parse(parser, names, positions, topic):
    """Apply the parser's rules joint by joint, as first written (the fast paths' oracle)."""
    m = len(names)
    if m == 0:
        return 'empty', None, None, None
    if len(positions) != m:
        return 'size_mismatch', None, None, None
    lookup, n = parser._maps[topic], parser.n
    values, seen = [math.nan] * (n + parser.m), set()
    has, rejects = [False, False], {}
    for name, v in zip(names, positions):
        slot = lookup.get(name)
        if slot is None:
            continue
        if slot in seen:
            return 'duplicate_name', None, None, None
        seen.add(slot)
        if not math.isfinite(v):
            reason = 'nonfinite'
        elif slot < n:
            reason = None if parser.min_length_m < v <= parser.max_length_m \
                else 'length_out_of_range'
        else:
            reason = None if abs(v) <= parser.max_abs_angle_rad else 'angle_out_of_range'
        if reason is None:
            values[slot] = v
            has[slot >= n] = True
        else:
            rejects[reason] = rejects.get(reason, 0) + 1
    if not seen:
        return 'no_known_joint', None, None, None
    if not any(has):
        return 'no_valid_value', None, None, rejects or None
    arr = np.array(values)
    return (None, arr[:n] if has[0] else None, arr[n:] if has[1] else None, rejects or None)


@pytest.mark.parametrize('layout', ['shared', 'distinct', 'two_per_cable'])
def test_parser_values_equal_the_joint_by_joint_rules(layout):
    """Random messages (orders, subsets, extras, repeats, bad values) against the oracle."""
    rng = np.random.default_rng(11)
    lengths = ['c1', 'c2', 'c3', 'c4']
    angles = {'shared': lengths, 'distinct': ['a1', 'a2', 'a3', 'a4'],
              'two_per_cable': [f'{c}_{k}' for c in lengths for k in ('az', 'el')]}[layout]
    parser = JointStateParser(lengths, angles, max_length_m=5.0)
    pool = list(dict.fromkeys(lengths + angles)) + ['x', 'y']
    special = [math.nan, math.inf, -math.inf, 0.0, -1.0, 5.0, 5.5, 7.0, -7.0, 1e308]
    for trial in range(3000):
        topic = trial % 2
        kind = rng.integers(4)
        if kind == 0:                       # the usual message: one kind, in cable order
            names = list(lengths if topic == LENGTHS else angles)
        elif kind == 1:                     # a permutation or a subset
            src = lengths if rng.random() < 0.5 else angles
            names = list(rng.permutation(src)[:rng.integers(1, len(src) + 1)])
        else:                               # anything from the pool, repeats possible
            names = list(rng.choice(pool, rng.integers(0, 9)))
        values = rng.uniform(-3.0, 4.0, len(names))
        if rng.random() < 0.3 and len(names):
            values[rng.integers(len(names))] = special[rng.integers(len(special))]
        positions = [float(v) for v in values]
        if rng.random() < 0.05:
            positions = positions[:-1] + [1.0, 2.0]          # size mismatch
        got = parser.values(names, positions, topic)
        want = _reference_parse(parser, names, positions, topic)
        assert got[0] == want[0] and got[3] == want[3], (names, positions, got, want)
        for g, w in zip(got[1:3], want[1:3]):
            assert (g is None) == (w is None)
            if g is not None:
                np.testing.assert_array_equal(g, w)
        # the same message again takes the cached plan: the same result
        again = parser.values(list(names), positions, topic)
        assert again[0] == got[0] and again[3] == got[3]


def test_serialized_joint_state_reader_reads_what_rclpy_deserialises():
    """Stamp, names and positions of random JointState bytes equal rclpy's message."""
    pytest.importorskip('rclpy')
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from cdpm_fk.ros.conversions import SerializedJointStateReader
    rng = np.random.default_rng(21)
    reader = SerializedJointStateReader()
    alphabet = list('abcxyz_0129') + ['ä', 'é', '√']
    pool = [''.join(rng.choice(alphabet, rng.integers(0, 12))) for _ in range(8)]
    names = list(pool[:3])
    for trial in range(600):
        if rng.random() < 0.2:                      # the name list changes now and then
            names = list(rng.choice(pool, rng.integers(0, 7)))
        m = JointState()
        m.header.stamp.sec = int(rng.integers(-2**31, 2**31))
        m.header.stamp.nanosec = int(rng.integers(0, 2**32))
        m.header.frame_id = ''.join(rng.choice(alphabet, rng.integers(0, 9)))
        m.name = names
        count = len(names) if rng.random() < 0.8 else int(rng.integers(0, 9))
        m.position = [float(v) for v in rng.normal(size=count) * 10.0 ** rng.integers(-3, 4)]
        if count and rng.random() < 0.2:
            m.position[int(rng.integers(count))] = float(rng.choice([np.nan, np.inf, -np.inf]))
        m.velocity = [float(v) for v in rng.normal(size=rng.integers(0, 4))]
        m.effort = [float(v) for v in rng.normal(size=rng.integers(0, 4))]
        sec, nanosec, got_names, positions = reader.read(serialize_message(m))
        assert (sec, nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)
        assert got_names == list(m.name)
        np.testing.assert_array_equal(np.array(positions), np.array(m.position))
    assert reader.read(b'\x00\x00\x00\x00' + bytes(40)) is None      # big-endian: not read
    with pytest.raises((ValueError, struct.error)):
        reader.read(serialize_message(m)[:30])                      # cut short


def test_serialized_joint_state_reader_on_cut_and_corrupted_bytes():
    """Cut or corrupted bytes: the reader raises a parse error or reads what rclpy reads."""
    pytest.importorskip('rclpy')
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    from cdpm_fk.ros.conversions import SerializedJointStateReader
    rng = np.random.default_rng(22)
    parse_errors = (ValueError, struct.error, UnicodeDecodeError)
    refused = agreed = 0
    for trial in range(60):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = int(rng.integers(0, 2**31)), 7
        m.header.frame_id = 'base'[:int(rng.integers(0, 5))]
        m.name = [f'j{k}' * int(rng.integers(1, 4)) for k in range(int(rng.integers(0, 6)))]
        m.position = [float(v) for v in rng.normal(size=len(m.name))]
        data = serialize_message(m)
        variants = [data[:cut] for cut in range(len(data))]
        for _ in range(30):                        # one to four bytes overwritten
            b = bytearray(data)
            for at in rng.integers(4, len(b), int(rng.integers(1, 5))):
                b[at] = int(rng.integers(0, 256))
            variants.append(bytes(b))
        for v in variants:
            reader = SerializedJointStateReader()   # no name cache from the good message
            try:
                got = reader.read(v)
            except parse_errors:
                refused += 1
                continue
            # what the reader reads, rclpy reads alike (fields it skips may still fail there)
            try:
                ref = deserialize_message(v, JointState)
            except Exception:  # noqa: BLE001 - rclpy refuses what the node then drops too
                continue
            agreed += 1
            assert got[:2] == (ref.header.stamp.sec, ref.header.stamp.nanosec)
            assert got[2] == list(ref.name)
            np.testing.assert_array_equal(np.array(got[3]), np.array(ref.position))
    assert refused > 1000 and agreed > 100         # both branches exercised
