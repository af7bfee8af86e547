"""
rosbag2 MCAP bags (cdpm_fk/io) checked against libraries that did not write them.

* ``rosbags`` (an independent pure-Python rosbag2 implementation) reads our bags
  and writes bags that we read;
* ``mcap`` / ``mcap_ros2`` (the MCAP project's reader and ROS 2 decoder) read our
  files message for message;
* rclpy's own serialisation (the rmw's CDR) gives the same bytes as our encoder;
* the installed ROS .msg files and type hashes match the embedded definitions.
"""

from pathlib import Path
import shutil

import numpy as np
import pytest
import yaml

from cdpm_fk.core.geometry import Geometry
from cdpm_fk.io import bag as B
from cdpm_fk.io import msgdefs
from cdpm_fk.io import _kernels as K
from cdpm_fk.io.mcap_file import scan_mcap

CONFIG = Path(__file__).resolve().parent.parent / 'config'
G4 = Geometry.from_yaml(CONFIG / 'four_cable_robot.yaml')
T0 = 1_700_000_000_123_456_789


def _recording(N=300, seed=0, missing=0.1):
    rng = np.random.default_rng(seed)
    stamps = T0 + np.cumsum(rng.integers(1_000_000, 9_000_000, N))
    L = rng.uniform(0.5, 2.5, (N, 4))
    A = rng.uniform(-3.0, 3.0, (N, 4))
    L[rng.random((N, 4)) < missing] = np.nan
    A[rng.random((N, 4)) < missing] = np.nan
    truth = np.column_stack([rng.uniform(0.6, 2.4, N), rng.uniform(0.5, 1.5, N),
                             rng.uniform(-3.1, 3.1, N)])
    return B.Recording(stamps_ns=stamps, lengths=L, arm_angles=A, truth=truth)


def _mcap(path):
    return next(Path(path).glob('*.mcap'))


def _rows_with_values(values):
    return np.isfinite(values).any(axis=1)


# ------------------------------------------------------------------ round trip
def test_recording_round_trip_is_exact(tmp_path):
    rec = _recording()
    B.write_recording(tmp_path / 'bag', rec, geometry=G4)
    back = B.read_recording(tmp_path / 'bag', geometry=G4)
    keep = _rows_with_values(rec.lengths) | _rows_with_values(rec.arm_angles)
    assert np.array_equal(back.stamps_ns, rec.stamps_ns[keep])
    np.testing.assert_array_equal(back.lengths, rec.lengths[keep])
    np.testing.assert_array_equal(back.arm_angles, rec.arm_angles[keep])
    np.testing.assert_allclose(back.truth, rec.truth[keep], rtol=0, atol=1e-12)
    assert back.source == str(tmp_path / 'bag')


def test_directory_layout_and_metadata_as_rosbag2_writes_them(tmp_path):
    rec = _recording(N=200, missing=0.0)
    path = B.write_recording(tmp_path / 'run1', rec, geometry=G4)
    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['message_count'] == 600
    assert info['starting_time']['nanoseconds_since_epoch'] == rec.stamps_ns[0]
    assert info['duration']['nanoseconds'] == rec.stamps_ns[-1] - rec.stamps_ns[0]
    assert info['files'] == [{'path': 'run1_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': int(rec.stamps_ns[0])},
                              'duration': {'nanoseconds': int(rec.stamps_ns[-1]
                                                              - rec.stamps_ns[0])},
                              'message_count': 600}]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['custom_data'] is None and info['ros_distro'] == 'jazzy'
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == {'/cable_lengths', '/cable_angles', '/ground_truth'}
    for name, t in topics.items():
        tm = t['topic_metadata']
        assert t['message_count'] == 200
        assert tm['serialization_format'] == 'cdr'
        assert tm['type_description_hash'] == msgdefs.TYPE_HASHES[tm['type']]
        (qos,) = tm['offered_qos_profiles']
        assert set(qos) == {'history', 'depth', 'reliability', 'durability', 'deadline',
                            'lifespan', 'liveliness', 'liveliness_lease_duration',
                            'avoid_ros_namespace_conventions'}
        assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert topics['/ground_truth']['topic_metadata']['type'] == 'geometry_msgs/msg/PoseStamped'


# ---------------------------------------------------------------- rosbags
def test_rosbags_reads_our_bag_with_identical_messages(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores
    rec = _recording(N=150)
    path = B.write_recording(tmp_path / 'bag', rec, geometry=G4)
    seen = {'/cable_lengths': [], '/cable_angles': [], '/ground_truth': []}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert reader.duration == rec.stamps_ns[-1] - rec.stamps_ns[0] + 1
        for conn in reader.connections:
            assert conn.digest == msgdefs.TYPE_HASHES[conn.msgtype]
        for conn, t, raw in reader.messages():
            seen[conn.topic].append((t, reader.deserialize(raw, conn.msgtype)))
    for topic, values, joints in (('/cable_lengths', rec.lengths, G4.length_joints),
                                  ('/cable_angles', rec.arm_angles, G4.angle_joints)):
        rows = np.flatnonzero(_rows_with_values(values))
        assert len(seen[topic]) == len(rows)
        for (t, msg), k in zip(seen[topic], rows):
            assert t == rec.stamps_ns[k]
            assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == t
            want = [(j, v) for j, v in zip(joints, values[k]) if np.isfinite(v)]
            assert list(msg.name) == [j for j, _ in want]
            assert list(msg.position) == [v for _, v in want]
            assert len(msg.velocity) == 0 and len(msg.effort) == 0
    for (t, msg), k in zip(seen['/ground_truth'], range(len(rec.stamps_ns))):
        assert msg.header.frame_id == G4.frame_id
        p, q = msg.pose.position, msg.pose.orientation
        assert (p.x, p.y, p.z) == (rec.truth[k, 0], rec.truth[k, 1], 0.0)
        np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, np.sin(rec.truth[k, 2] / 2),
                                                          np.cos(rec.truth[k, 2] / 2)],
                                   atol=1e-15)


def test_we_read_a_bag_written_by_rosbags(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    ts = get_typestore(Stores.ROS2_JAZZY)
    JS = ts.types['sensor_msgs/msg/JointState']
    PS = ts.types['geometry_msgs/msg/PoseStamped']
    H = ts.types['std_msgs/msg/Header']
    Time = ts.types['builtin_interfaces/msg/Time']
    Pose, Point, Quat = (ts.types[f'geometry_msgs/msg/{t}'] for t in
                         ('Pose', 'Point', 'Quaternion'))
    rng = np.random.default_rng(4)
    N = 120
    stamps = T0 + np.arange(N) * 5_000_000
    L = rng.uniform(0.5, 2.5, (N, 4))
    A = rng.uniform(-3, 3, (N, 4))
    truth = np.column_stack([rng.uniform(1, 2, N), rng.uniform(0.6, 1.4, N),
                             rng.uniform(-3, 3, N)])
    path = tmp_path / 'by_rosbags'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_l = w.add_connection('/robot/cable_lengths', JS.__msgtype__, typestore=ts)
        c_a = w.add_connection('/robot/cable_angles', JS.__msgtype__, typestore=ts)
        c_t = w.add_connection('/robot/ground_truth', PS.__msgtype__, typestore=ts)
        for k in range(N):
            st = Time(sec=int(stamps[k] // 10 ** 9), nanosec=int(stamps[k] % 10 ** 9))
            order = rng.permutation(4)             # any joint order, plus a foreign joint
            names = [G4.length_joints[i] for i in order] + ['gripper']
            msg = JS(header=H(stamp=st, frame_id=''), name=names,
                     position=np.r_[L[k, order], 9.0], velocity=np.zeros(0),
                     effort=np.zeros(0))
            w.write(c_l, int(stamps[k]), ts.serialize_cdr(msg, JS.__msgtype__))
            msg = JS(header=H(stamp=st, frame_id='arms'), name=list(G4.angle_joints),
                     position=A[k], velocity=np.zeros(4), effort=np.zeros(0))
            w.write(c_a, int(stamps[k]) + 1000, ts.serialize_cdr(msg, JS.__msgtype__))
            ph = truth[k, 2] / 2
            msg = PS(header=H(stamp=st, frame_id='cdpm_base'),
                     pose=Pose(position=Point(x=truth[k, 0], y=truth[k, 1], z=0.0),
                               orientation=Quat(x=0.0, y=0.0, z=np.sin(ph), w=np.cos(ph))))
            w.write(c_t, int(stamps[k]), ts.serialize_cdr(msg, PS.__msgtype__))
    rec = B.read_recording(path, geometry=G4)
    assert np.array_equal(rec.stamps_ns, stamps)
    np.testing.assert_array_equal(rec.lengths, L)
    np.testing.assert_array_equal(rec.arm_angles, A)
    np.testing.assert_allclose(rec.truth, truth, atol=1e-12)
    assert any('names this robot does not have' in w for w in rec.warnings)


# ----------------------------------------------------------- mcap / mcap_ros2
def test_mcap_and_mcap_ros2_read_our_file(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    rec = _recording(N=100, missing=0.0)
    path = B.write_recording(tmp_path / 'bag', rec, geometry=G4)
    with open(_mcap(path), 'rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == 'ros2'
        assert summary.statistics.message_count == 300
        assert summary.statistics.channel_message_counts == {1: 100, 2: 100, 3: 100}
        assert [m.metadata for m in reader.iter_metadata()] == [{'ROS_DISTRO': 'jazzy'}]
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
            assert schema.data.decode() == msgdefs.full_text(schema.name)
            assert ch.metadata['topic_type_hash'] == msgdefs.TYPE_HASHES[schema.name]
            assert yaml.safe_load(ch.metadata['offered_qos_profiles']) == \
                msgdefs.qos_profiles()
        # the message index of every chunk points at its messages (time order)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(times) and len(times) == 300
    # record order as mcap's C++ writer (rosbag2) has it: Schema once, then each Channel
    # right before its first Message, all inside the chunks; the summary repeats them
    from mcap.records import Channel, DataEnd, Message, Schema
    from mcap.stream_reader import StreamReader
    seq = []
    for r in StreamReader(str(_mcap(path))).records:
        if isinstance(r, DataEnd):
            break
        if isinstance(r, (Schema, Channel)):
            seq.append((type(r).__name__, r.id))
        elif isinstance(r, Message) and ('first', r.channel_id) not in seq:
            seq.append(('first', r.channel_id))
    assert seq == [('Schema', 1), ('Channel', 1), ('first', 1), ('Channel', 2), ('first', 2),
                   ('Schema', 2), ('Channel', 3), ('first', 3)]
    with open(_mcap(path), 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages(topics=['/cable_lengths']))
    assert len(decoded) == 100
    for k, (_, _, m, ros_msg) in enumerate(decoded):
        assert list(ros_msg.name) == list(G4.length_joints)
        assert list(ros_msg.position) == list(rec.lengths[k])
        assert m.log_time == m.publish_time == rec.stamps_ns[k] and m.sequence == 0


def test_joint_state_decoder_agrees_with_mcap_ros2(tmp_path):
    """Our compiled decoder and mcap_ros2's dynamic one on the same bytes (rosbags-encoded)."""
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.typesys import get_typestore, Stores
    ts = get_typestore(Stores.ROS2_JAZZY)
    JS, H, Time = (ts.types[t] for t in ('sensor_msgs/msg/JointState', 'std_msgs/msg/Header',
                                         'builtin_interfaces/msg/Time'))
    rng = np.random.default_rng(7)
    pool = list(G4.length_joints) + ['x', 'a_longer_joint_name', 'j']
    blobs = []
    for k in range(200):
        names = list(rng.choice(pool, size=rng.integers(0, 7), replace=False))
        pos = rng.normal(size=len(names))
        vel = rng.normal(size=rng.integers(0, 3))
        frame = 'f' * int(rng.integers(0, 11))
        msg = JS(header=H(stamp=Time(sec=int(rng.integers(0, 2 ** 31)),
                                     nanosec=int(rng.integers(0, 10 ** 9))), frame_id=frame),
                 name=names, position=pos, velocity=vel, effort=np.zeros(0))
        blobs.append(bytes(ts.serialize_cdr(msg, JS.__msgtype__)))
    data = np.frombuffer(b''.join(blobs), dtype=np.uint8)
    lengths = np.array([len(b) for b in blobs], dtype=np.int64)
    offsets = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
    table, toff = B._name_table(G4.length_joints)
    stamps = np.empty(len(blobs), np.int64)
    values = np.empty((len(blobs), 4))
    flags = np.empty(len(blobs), np.int64)
    K.decode_joint_states(data, offsets, lengths, table, toff, stamps, values, flags)

    from mcap.records import Schema
    schema = Schema(id=1, name=msgdefs.JOINT_STATE, encoding='ros2msg',
                    data=msgdefs.full_text(msgdefs.JOINT_STATE).encode())
    decode = DecoderFactory().decoder_for('cdr', schema)
    for k, blob in enumerate(blobs):
        ref = decode(blob)
        assert stamps[k] == ref.header.stamp.sec * 10 ** 9 + ref.header.stamp.nanosec
        want = np.full(4, np.nan)
        for nm, v in zip(ref.name, ref.position):
            if nm in G4.length_joints:
                want[G4.length_joints.index(nm)] = v
        np.testing.assert_array_equal(values[k], want)
        assert flags[k] & K.F_MALFORMED == 0
        unknown = any(n not in G4.length_joints for n in ref.name)
        assert bool(flags[k] & K.F_UNKNOWN_NAME) == unknown


def test_encoder_agrees_with_rosbags_bytes_and_rclpy_deserialisation():
    """
    Our CDR is rosbags' byte for byte and the rmw reads it back as encoded.

    rosbags zeroes the padding; rclpy.deserialize_message reads our bytes.
    (rclpy's own serialize_message leaves its padding bytes uninitialised and appends
    8 bytes, so its bytes are compared through decoding instead.)
    """
    pytest.importorskip('rclpy')
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.serialization import deserialize_message, serialize_message
    from rosbags.typesys import get_typestore, Stores
    from sensor_msgs.msg import JointState
    from cdpm_fk.ros.conversions import covariance_6x6, fill_pose_msg
    ts = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(11)
    for frame in ('', 'a', 'cdpm_base', 'frame_of_nine'):
        stamp = int(rng.integers(1, 2 ** 62))
        present = rng.random((1, 4)) < 0.7
        values = rng.normal(size=(1, 4))
        data, _, _ = B.joint_state_messages([stamp], values, list(G4.length_joints),
                                            present=present, frame_id=frame)
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10 ** 9)
        msg.header.frame_id = frame
        msg.name = [n for n, p in zip(G4.length_joints, present[0]) if p]
        msg.position = [float(v) for v, p in zip(values[0], present[0]) if p]
        assert deserialize_message(data.tobytes(), JointState) == msg
        name = 'sensor_msgs/msg/JointState'
        ref = ts.deserialize_cdr(data.tobytes(), name)
        assert list(ref.name) == list(msg.name) and list(ref.position) == list(msg.position)
        assert data.tobytes() == bytes(ts.serialize_cdr(ref, name))
        pose = np.array([rng.normal(), rng.normal(), rng.uniform(-3, 3)])
        P = rng.normal(size=(3, 3))
        cov = P @ P.T
        data, _, _ = B.pose_messages([stamp], pose[None], frame_id=frame,
                                     covariances=covariance_6x6(cov[None], 1e-6))
        pm = fill_pose_msg(PoseWithCovarianceStamped(), stamp_ns=stamp, frame_id=frame,
                           pose=pose, covariance=cov, fixed_variance=1e-6)
        assert deserialize_message(data.tobytes(), PoseWithCovarianceStamped) == pm
        name = 'geometry_msgs/msg/PoseWithCovarianceStamped'
        ref = ts.deserialize_cdr(data.tobytes(), name)
        assert list(ref.pose.covariance) == list(pm.pose.covariance)
        assert data.tobytes() == bytes(ts.serialize_cdr(ref, name))
        # rclpy's bytes decode (ours) to the same values
        stamps, poses, flags = np.empty(1, np.int64), np.empty((1, 3)), np.empty(1, np.int64)
        raw = np.frombuffer(serialize_message(pm), np.uint8)
        K.decode_pose_stamped(raw, np.zeros(1, np.int64), np.array([len(raw)]), stamps,
                              poses, flags)
        assert flags[0] == 0 and stamps[0] == stamp
        np.testing.assert_allclose(poses[0], pose, atol=1e-12)
        data, _, _ = B.pose_messages([stamp], pose[None], frame_id=frame)
        ps = PoseStamped(header=pm.header, pose=pm.pose.pose)
        assert deserialize_message(data.tobytes(), PoseStamped) == ps


def test_message_definitions_match_the_installed_ros_files():
    """Embedded field lines == the installed Jazzy .msg files without comments; hashes too."""
    import json
    import os
    import sys
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)              # the venv's ros-jazzy-* wheels install here
    share = {}
    for pkg in ('sensor_msgs', 'std_msgs', 'builtin_interfaces', 'geometry_msgs'):
        found = [Path(p) / 'share' / pkg for p in prefixes
                 if (Path(p) / 'share' / pkg / 'msg').is_dir()]
        if not found:
            pytest.skip(f'ROS message package {pkg} not installed')
        share[pkg] = found[0]

    def strip(text):
        lines = (ln.split('#', 1)[0].strip() for ln in text.splitlines())
        return [' '.join(ln.split()) for ln in lines if ln]

    installed = {}
    for name in msgdefs.DEFINITIONS:
        pkg, typ = name.split('/')
        installed[name] = (share[pkg] / 'msg' / f'{typ}.msg').read_text()
        assert strip(installed[name]) == strip(msgdefs.DEFINITIONS[name]), name
    for full in msgdefs.TYPE_HASHES:
        # rosbag2's composition over the real files, comments and all, equals ours stripped
        text_real = msgdefs.full_text(full, installed)
        assert strip(text_real) == strip(msgdefs.full_text(full))
        pkg, _, typ = full.split('/')
        desc = json.loads((share[pkg] / 'msg' / f'{typ}.json').read_text())
        (h,) = [t['hash_string'] for t in desc['type_hashes'] if t['type_name'] == full]
        assert h == msgdefs.TYPE_HASHES[full]
    # the dependency order rosbag2 uses: sorted names, depth first, each once
    text = msgdefs.full_text(msgdefs.POSE_WITH_COVARIANCE_STAMPED)
    order = [ln[5:] for ln in text.splitlines() if ln.startswith('MSG: ')]
    assert order == ['geometry_msgs/PoseWithCovariance', 'geometry_msgs/Pose',
                     'geometry_msgs/Point', 'geometry_msgs/Quaternion', 'std_msgs/Header',
                     'builtin_interfaces/Time']


# ------------------------------------------------------------ compression
@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_compressed_chunks_round_trip(tmp_path, compression):
    from mcap.reader import make_reader
    rec = _recording(N=3000, missing=0.0)
    path = B.write_recording(tmp_path / 'bag', rec, geometry=G4, compression=compression)
    back = B.read_recording(path, geometry=G4)
    np.testing.assert_array_equal(back.lengths, rec.lengths)
    with open(_mcap(path), 'rb') as fh:
        r = make_reader(fh)
        assert {c.compression for c in r.get_summary().chunk_indexes} == {compression}
        assert sum(1 for _ in r.iter_messages()) == 9000


# ----------------------------------------------------------------- errors
def test_truncated_file_keeps_every_whole_message_before_the_cut(tmp_path):
    rec = _recording(N=6000, missing=0.0)           # several chunks of 768 KiB
    path = B.write_recording(tmp_path / 'bag', rec, geometry=G4)
    f = _mcap(path)
    whole = f.read_bytes()
    contents = scan_mcap(f)
    assert contents.truncated is None
    # cut in the middle of the second chunk
    from mcap.reader import make_reader
    with open(f, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 3
    cut = chunks[1].chunk_start_offset + chunks[1].chunk_length // 2
    f.write_bytes(whole[:cut])
    back = B.read_recording(path, geometry=G4)
    (w,) = [w for w in back.warnings if 'mcap: truncated:' in w]
    assert str(f) in w and f'byte {chunks[1].chunk_start_offset}' in w
    assert any('read' in w and 'of the 6000' in w for w in back.warnings)
    # what was read is exactly the start of the recording, whole rows paired as written
    k = len(back.stamps_ns)
    assert 6000 // 8 < k < 6000 // 2
    paired = np.isfinite(back.lengths).all(1) & np.isfinite(back.arm_angles).all(1)
    n_pair = int(paired.sum())
    assert n_pair >= k - 2
    np.testing.assert_array_equal(back.stamps_ns[:n_pair], rec.stamps_ns[:n_pair])
    np.testing.assert_array_equal(back.lengths[:n_pair], rec.lengths[:n_pair])
    # the replay CLI uses it too, exit 0 with the warning
    from cdpm_fk.tools.replay import main
    assert main([str(path), '--robot', str(CONFIG / 'four_cable_robot.yaml'), '--out',
                 str(tmp_path / 'out'), '--no-plots', '--quiet']) == 0


def test_cut_inside_a_message_record_of_a_zstd_chunk(tmp_path):
    rec = _recording(N=2000, missing=0.0)
    path = B.write_recording(tmp_path / 'bag', rec, geometry=G4, compression='zstd')
    f = _mcap(path)
    whole = f.read_bytes()
    f.write_bytes(whole[:len(whole) // 2])
    back = B.read_recording(path, geometry=G4)
    assert any('mcap: truncated:' in w for w in back.warnings)
    k = len(back.stamps_ns)
    assert 0 < k < 2000
    np.testing.assert_array_equal(back.lengths[:k - 1], rec.lengths[:k - 1])


def _expect(match, fn, *args, **kw):
    with pytest.raises(ValueError, match=match) as info:
        fn(*args, **kw)
    assert '\n' not in str(info.value)
    return str(info.value)


def test_errors_name_the_bag_and_the_problem(tmp_path):
    rec = _recording(N=50)
    path = B.write_recording(tmp_path / 'bag', rec, geometry=G4)
    # missing topic, wrong type
    msg = _expect("no topic 'wrist_angles'", B.read_recording, path, geometry=G4,
                  angles_topic='wrist_angles')
    assert str(path) in msg and '/cable_angles' in msg
    _expect("topic '/ground_truth' has type 'geometry_msgs/msg/PoseStamped', expected "
            "sensor_msgs/msg/JointState", B.read_recording, path, geometry=G4,
            lengths_topic='ground_truth')
    # a robot whose joint names are not on the topic
    g3 = Geometry.from_yaml(CONFIG / 'default_robot.yaml')
    _expect('none of its joint names is a length joint', B.read_recording, path,
            geometry=g3)
    # not a bag: no metadata.yaml, a file, nothing
    (path / 'metadata.yaml').rename(tmp_path / 'meta.yaml')
    _expect('no metadata.yaml', B.read_recording, path, geometry=G4)
    _expect('expected a rosbag2 directory', B.read_recording, _mcap(path), geometry=G4)
    _expect('no such bag directory', B.read_recording, tmp_path / 'nope', geometry=G4)
    # a metadata.yaml that is not rosbag2's, or lists another storage
    (path / 'metadata.yaml').write_text('a: [1,\n')
    _expect('not valid YAML', B.read_recording, path, geometry=G4)
    (path / 'metadata.yaml').write_text('other: 1\n')
    _expect("missing key 'rosbag2_bagfile_information'", B.read_recording, path, geometry=G4)
    meta = yaml.safe_load((tmp_path / 'meta.yaml').read_text())
    meta['rosbag2_bagfile_information']['storage_identifier'] = 'sqlite3'
    (path / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    _expect("storage_identifier 'sqlite3'", B.read_recording, path, geometry=G4)
    # a .mcap that is not MCAP
    shutil.copy(tmp_path / 'meta.yaml', path / 'metadata.yaml')
    _mcap(path).write_bytes(b'not an mcap file at all')
    _expect('not an MCAP file', B.read_recording, path, geometry=G4)
    # writing over an existing bag
    _expect('exists and is not empty', B.write_recording, path, rec, geometry=G4)


def test_bad_messages_are_dropped_or_missing_with_warnings(tmp_path):
    N = 40
    stamps = T0 + np.arange(N) * 10_000_000
    rng = np.random.default_rng(2)
    L = rng.uniform(1, 2, (N, 4))
    A = rng.uniform(-1, 1, (N, 4))
    L[3, 1] = np.inf
    L[4, 2] = np.nan
    stamps[8] = 0            # an unstamped message on both topics: dropped
    Ld, Lo, Ll = B.joint_state_messages(stamps, L, list(G4.length_joints))
    Ad, Ao, Al = B.joint_state_messages(stamps, A, list(G4.angle_joints))
    blobs_l = [Ld[Lo[k]:Lo[k] + Ll[k]].tobytes() for k in range(N)]
    blobs_a = [Ad[Ao[k]:Ao[k] + Al[k]].tobytes() for k in range(N)]
    # message 5 on lengths: 4 names, 3 positions (rosbags' encoder); 6 on angles: cut short
    from rosbags.typesys import get_typestore, Stores
    ts = get_typestore(Stores.ROS2_JAZZY)
    JS, H, Time = (ts.types[t] for t in ('sensor_msgs/msg/JointState', 'std_msgs/msg/Header',
                                         'builtin_interfaces/msg/Time'))
    sec, nsec = divmod(int(stamps[5]), 10 ** 9)
    blobs_l[5] = bytes(ts.serialize_cdr(JS(header=H(stamp=Time(sec=sec, nanosec=nsec),
                                                    frame_id=''),
                                           name=list(G4.length_joints), position=L[5, :3],
                                           velocity=np.zeros(0), effort=np.zeros(0)),
                                        JS.__msgtype__))
    blobs_a[6] = blobs_a[6][:20]

    def topic(name, blobs):
        lens = np.array([len(b) for b in blobs], dtype=np.int64)
        return B.TopicMessages(topic=name, type_name=msgdefs.JOINT_STATE, log_time_ns=stamps,
                               data=np.frombuffer(b''.join(blobs), np.uint8),
                               offsets=np.r_[0, np.cumsum(lens)[:-1]], lengths=lens)
    path = B.write_bag(tmp_path / 'bag', [topic('cable_lengths', blobs_l),
                                          topic('cable_angles', blobs_a)])
    rec = B.read_recording(path, geometry=G4)
    text = ' | '.join(rec.warnings)
    assert 'non-finite length values' in text
    assert '1 messages with len(position) != len(name)' in text
    assert 'malformed CDR' in text
    assert rec.truth is None
    k3 = np.flatnonzero(rec.stamps_ns == stamps[3])[0]
    assert np.isnan(rec.lengths[k3, 1]) and np.isfinite(rec.lengths[k3, [0, 2, 3]]).all()
    k5 = np.flatnonzero(rec.stamps_ns == stamps[5])[0]
    assert np.isnan(rec.lengths[k5]).all() and np.isfinite(rec.arm_angles[k5]).all()
    k6 = np.flatnonzero(rec.stamps_ns == stamps[6])[0]
    assert np.isnan(rec.arm_angles[k6]).all() and np.isfinite(rec.lengths[k6]).all()
    assert len(rec.stamps_ns) == N - 1 and 0 not in rec.stamps_ns
    assert '1 messages with stamp 0' in text


def test_pairing_with_skew_and_lost_messages():
    t = T0 + np.arange(10) * 1_000_000
    tl = np.delete(t, [2, 7])
    ta = np.delete(t + 200_000, [4])
    il, ia, stamps = B.pair_stamps(tl, ta, 500_000)
    assert len(stamps) == 10 and np.all(np.diff(stamps) > 0)     # 7 pairs + 3 alone
    both = (il >= 0) & (ia >= 0)
    assert both.sum() == 7
    np.testing.assert_array_equal(stamps[both], ta[ia[both]])        # the later stamp
    assert np.all(np.abs(tl[il[both]] - ta[ia[both]]) == 200_000)
    # a tolerance below the skew pairs nothing
    il, ia, _ = B.pair_stamps(tl, ta, 100_000)
    assert not ((il >= 0) & (ia >= 0)).any()


def test_incremental_writer_gives_the_bytes_of_one_write(tmp_path):
    """Messages given in many small batches make the same file as one call."""
    rec = _recording(N=5000, missing=0.0)
    whole = B.write_recording(tmp_path / 'whole', rec, geometry=G4)
    L = B.joint_state_messages(rec.stamps_ns, rec.lengths, list(G4.length_joints))
    A = B.joint_state_messages(rec.stamps_ns, rec.arm_angles, list(G4.angle_joints))
    T = B.pose_messages(rec.stamps_ns, rec.truth, frame_id=G4.frame_id)
    w = B.BagWriter(tmp_path / 'parts', [
        ('cable_lengths', msgdefs.JOINT_STATE, None), ('cable_angles', msgdefs.JOINT_STATE, None),
        ('ground_truth', msgdefs.POSE_STAMPED, None)])
    rng = np.random.default_rng(3)
    k = 0
    while k < len(rec.stamps_ns):
        j = min(k + int(rng.integers(1, 400)), len(rec.stamps_ns))
        chans = np.repeat(np.arange(3)[None], j - k, axis=0).reshape(-1)
        rows = np.repeat(np.arange(k, j), 3)
        blobs = [(L, A, T)[c][0][(L, A, T)[c][1][r]:][:(L, A, T)[c][2][r]].tobytes()
                 for c, r in zip(chans, rows)]
        sizes = np.array([len(b) for b in blobs])
        w.write(chans, rec.stamps_ns[rows], np.frombuffer(b''.join(blobs), np.uint8),
                np.r_[0, np.cumsum(sizes)[:-1]], sizes)
        k = j
    path = w.close()
    assert (path / 'parts_0.mcap').read_bytes() == (whole / 'whole_0.mcap').read_bytes()
    meta = [yaml.safe_load((p / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
            for p in (path, whole)]
    meta[0]['relative_file_paths'] = meta[1]['relative_file_paths']
    meta[0]['files'][0]['path'] = meta[1]['files'][0]['path']
    assert meta[0] == meta[1]


def test_an_unclosed_writer_leaves_its_full_chunks_readable(tmp_path):
    rec = _recording(N=6000, missing=0.0)
    L = B.joint_state_messages(rec.stamps_ns, rec.lengths, list(G4.length_joints))
    w = B.BagWriter(tmp_path / 'open', [('cable_lengths', msgdefs.JOINT_STATE, None)])
    w.write(np.zeros(6000, np.int64), rec.stamps_ns, *L)
    w._mcap.flush()                         # the process dies here: no close()
    contents = scan_mcap(tmp_path / 'open' / 'open_0.mcap')
    assert 'no footer' in contents.truncated
    k = len(contents.log_time)
    assert 0 < k < 6000
    np.testing.assert_array_equal(contents.log_time, rec.stamps_ns[:k])
    w.close()
