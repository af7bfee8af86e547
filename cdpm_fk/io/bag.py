"""
rosbag2 directories (``metadata.yaml`` + ``.mcap``) of cdpm_fk's topics, without ROS.

A bag is what ``ros2 bag record -s mcap`` leaves: a directory ``NAME/`` with
``NAME_0.mcap`` and a ``metadata.yaml`` in rosbag2's format version 9 (Jazzy).
:func:`write_bag` writes one from encoded messages, :func:`read_bag` reads one
back (every whole message of a truncated file, with a warning), and
:func:`read_recording` / :func:`write_recording` turn the sensor topics into a
:class:`Recording`, the arrays the estimators take:

* ``cable_lengths``, ``cable_angles``: sensor_msgs/JointState, joints matched
  by name (the robot YAML's ``length_joint`` / ``angle_joint``), in any order;
  unknown names are ignored, an absent or non-finite value is a missing
  measurement (NaN), a message with ``len(position) != len(name)`` or a joint
  twice is dropped, as the fusion node does.
* ``ground_truth`` (optional): geometry_msgs/PoseStamped.

Lengths and angles are paired by header stamp like the fusion node pairs them
(:mod:`cdpm_fk.ros.pairing`): partners are each other's nearest stamp within
``slop_ns``; the row's stamp is the later of the two; an unpaired message makes
a row of its own with the other kind missing.

Errors are ``ValueError`` naming the bag and what is wrong.  No rclpy here.
"""

from dataclasses import dataclass
from pathlib import Path
import warnings as _warnings

import numpy as np
import yaml

from . import _kernels as K
from . import msgdefs
from .mcap_file import ChannelSpec, McapWriter, scan_mcap

__all__ = ['Recording', 'read_recording', 'write_recording', 'BagTopic', 'Bag', 'read_bag',
           'write_bag', 'BagWriter', 'TopicMessages', 'joint_state_messages', 'pose_messages',
           'decode_joint_states', 'decode_poses', 'find_topic', 'METADATA_VERSION',
           'DEFAULT_SLOP_NS']

METADATA_VERSION = 9
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)     # libyaml's when present
#: Pairing tolerance of lengths and angles (the fusion node's default slop_s).
DEFAULT_SLOP_NS = 500_000
_TOPIC_KEYS = ('name', 'type', 'serialization_format', 'offered_qos_profiles',
               'type_description_hash')


# --------------------------------------------------------------------- encoding
def _name_table(names):
    encoded = [str(n).encode() for n in names]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(e) for e in encoded])
    table = np.frombuffer(b''.join(encoded), dtype=np.uint8) if encoded else np.zeros(
        0, np.uint8)
    return np.ascontiguousarray(table), offsets


def _frame(frame_id):
    return np.frombuffer(str(frame_id).encode(), dtype=np.uint8).copy()


def joint_state_messages(stamps_ns, values, names, *, present=None, frame_id=''):
    """
    Serialise sensor_msgs/JointState messages (CDR), one per row.

    Parameters
    ----------
    stamps_ns : array_like of int, shape (M,) [ns]
        ``header.stamp``.
    values : array_like, shape (M, k)
        ``position`` of each joint (NaN is written as NaN).
    names : sequence of str, length k
        Joint names.
    present : array_like of bool, shape (M, k), optional
        Which joints each message carries (default all).
    frame_id : str

    Returns
    -------
    data : ndarray of uint8
    offsets, lengths : ndarray of int64, shape (M,)

    """
    stamps = np.ascontiguousarray(stamps_ns, dtype=np.int64)
    values = np.ascontiguousarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape != (len(stamps), len(names)):
        raise ValueError(f'values: expected shape ({len(stamps)}, {len(names)}), '
                         f'got {values.shape}')
    present = (np.ones(values.shape, dtype=bool) if present is None
               else np.ascontiguousarray(present, dtype=bool))
    table, offsets = _name_table(names)
    frame = _frame(frame_id)
    lengths = K.joint_state_sizes(present, offsets, len(frame))
    starts = np.zeros(len(stamps), dtype=np.int64)
    if len(stamps):
        starts[1:] = np.cumsum(lengths)[:-1]
    data = np.empty(int(lengths.sum()), dtype=np.uint8)
    K.encode_joint_states(data, starts, stamps, values, present, table, offsets, frame)
    return data, starts, lengths


def pose_messages(stamps_ns, poses, *, frame_id, covariances=None):
    """
    Serialise geometry_msgs/PoseStamped (or PoseWithCovarianceStamped) messages (CDR).

    Parameters
    ----------
    stamps_ns : array_like of int, shape (M,) [ns]
    poses : array_like, shape (M, 3) [m, m, rad], frame ``frame_id``
        ``(x, y, phi)``: position ``(x, y, 0)``, orientation about +Z.
    frame_id : str
    covariances : array_like, shape (M, 36), optional
        Row-major 6x6 over ``(x, y, z, rot x, rot y, rot z)``: given, the
        messages are PoseWithCovarianceStamped.

    Returns
    -------
    data : ndarray of uint8
    offsets, lengths : ndarray of int64, shape (M,)

    """
    stamps = np.ascontiguousarray(stamps_ns, dtype=np.int64)
    M = len(stamps)
    poses = np.asarray(poses, dtype=np.float64).reshape(M, 3)
    frame = str(frame_id).encode()
    # every message has the same layout: a packed record type with the CDR offsets
    head = 8 + 4 + len(frame) + 1                   # stamp, frame_id length, bytes, NUL
    body = 4 + ((head + 7) & ~7)                    # doubles 8-aligned after the 4-byte header
    fields = {'encapsulation': ('<u4', 0), 'sec': ('<u4', 4), 'nanosec': ('<u4', 8),
              'frame_len': ('<u4', 12), 'frame': (('u1', (len(frame),)), 16),
              'position': (('<f8', (3,)), body), 'orientation': (('<f8', (4,)), body + 24)}
    size = body + 56
    if covariances is not None:
        fields['covariance'] = (('<f8', (36,)), size)
        size += 8 * 36
    dtype = np.dtype({'names': list(fields), 'formats': [f for f, _ in fields.values()],
                      'offsets': [o for _, o in fields.values()], 'itemsize': size})
    rec = np.zeros(M, dtype=dtype)                  # zero padding, zero NUL, z = 0
    rec['encapsulation'] = 0x100                    # 00 01 00 00: CDR little endian
    sec = stamps // 1_000_000_000
    rec['sec'] = sec & 0xFFFFFFFF
    rec['nanosec'] = stamps - sec * 1_000_000_000
    rec['frame_len'] = len(frame) + 1
    if frame:
        rec['frame'] = np.frombuffer(frame, dtype=np.uint8)
    rec['position'][:, :2] = poses[:, :2]
    half = 0.5 * poses[:, 2]
    rec['orientation'][:, 2] = np.sin(half)
    rec['orientation'][:, 3] = np.cos(half)
    if covariances is not None:
        rec['covariance'] = np.asarray(covariances, dtype=np.float64).reshape(M, 36)
    data = rec.view(np.uint8).reshape(-1)
    return data, np.arange(M, dtype=np.int64) * size, np.full(M, size, dtype=np.int64)


# ------------------------------------------------------------------ bag writing
@dataclass(frozen=True)
class TopicMessages:
    """
    The messages of one topic to write.

    Parameters
    ----------
    topic : str
        Topic name; a leading ``/`` is added when missing (rosbag2 stores
        fully qualified names).
    type_name : str
        ``pkg/msg/Type`` (one of :data:`cdpm_fk.io.msgdefs.TYPE_HASHES`).
    log_time_ns : ndarray of int64, shape (M,) [ns]
        Receive times (the bag's time axis).
    data, offsets, lengths
        As returned by :func:`joint_state_messages` / :func:`pose_messages`.
    qos_profiles : list of dict, optional
        ``offered_qos_profiles``; default :func:`cdpm_fk.io.msgdefs.qos_profiles`.
    publish_time_ns : ndarray of int64, shape (M,), optional
        Default ``log_time_ns``.

    """

    topic: str
    type_name: str
    log_time_ns: np.ndarray
    data: np.ndarray
    offsets: np.ndarray
    lengths: np.ndarray
    qos_profiles: tuple = None
    publish_time_ns: np.ndarray = None


def _qualified(topic):
    return topic if topic.startswith('/') else '/' + topic


def _check_new_dir(path, overwrite):
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise ValueError(f'{path}: exists and is not a directory')
        if any(path.iterdir()):
            if not overwrite:
                raise ValueError(f'{path}: the bag directory exists and is not empty '
                                 '(choose a new name, as ros2 bag record requires)')
            for child in path.iterdir():
                if child.is_file() and (child.suffix == '.mcap' or child.name == 'metadata.yaml'):
                    child.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path


def _spec(topic, type_name, qos):
    if type_name not in msgdefs.TYPE_HASHES:
        raise ValueError(f'topic {topic!r}: no definition of type {type_name!r}')
    return ChannelSpec(topic=_qualified(topic), type_name=type_name,
                       schema_text=msgdefs.full_text(type_name), qos_yaml=msgdefs.qos_yaml(qos),
                       type_hash=msgdefs.TYPE_HASHES[type_name])


class BagWriter:
    """
    Write a rosbag2 directory (MCAP storage, metadata version 9) incrementally.

    The directory and its ``NAME_0.mcap`` are created at once, as
    ``ros2 bag record`` does; :meth:`write` adds messages (full chunks go to
    disk as they fill); :meth:`close` finishes the .mcap and writes
    ``metadata.yaml``.

    Parameters
    ----------
    path : path-like
        The bag directory (created; must not hold files unless ``overwrite``).
    topics : sequence of (topic, type_name, qos_profiles or None)
        ``qos_profiles`` default :func:`cdpm_fk.io.msgdefs.qos_profiles`.
    compression : {'', 'zstd', 'lz4'}
        MCAP chunk compression (rosbag2's storage preset ``zstd_fast`` uses zstd).

    """

    def __init__(self, path, topics, *, overwrite=False, compression='', library='cdpm_fk',
                 ros_distro='jazzy'):
        self.path = _check_new_dir(path, overwrite)
        self.mcap_name = f'{self.path.name}_0.mcap'
        self.ros_distro = ros_distro
        self.topics = []
        specs = []
        for topic, type_name, qos in topics:
            qos = list(qos) if qos is not None else msgdefs.qos_profiles()
            specs.append(_spec(topic, type_name, qos))
            self.topics.append([specs[-1].topic, type_name, qos])
        self._mcap = McapWriter(self.path / self.mcap_name, specs, library=library,
                                ros_distro=ros_distro, compression=compression)

    def set_qos(self, index, profiles):
        """Set the ``offered_qos_profiles`` of topic ``index`` before its first message."""
        name, type_name, _ = self.topics[index]
        self._mcap.set_channel(index, _spec(name, type_name, list(profiles)))
        self.topics[index][2] = list(profiles)

    def write(self, topic_index, log_time_ns, data, offsets, lengths, publish_time_ns=None):
        """Add messages of topics ``topic_index`` (M,), in log-time order across calls."""
        self._mcap.write(topic_index, log_time_ns, data, offsets, lengths,
                         publish_time=publish_time_ns)

    def close(self):
        """Finish the .mcap, write metadata.yaml; return the bag directory."""
        info = self._mcap.close()
        start = info['message_start_time']
        duration = info['message_end_time'] - start
        topics_meta = []
        for ci, (name, type_name, qos) in enumerate(self.topics):
            topics_meta.append({
                'topic_metadata': {'name': name, 'type': type_name,
                                   'serialization_format': 'cdr', 'offered_qos_profiles': qos,
                                   'type_description_hash': msgdefs.TYPE_HASHES[type_name]},
                'message_count': info['channel_message_counts'][ci]})
        meta = {'rosbag2_bagfile_information': {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': int(duration)},
            'starting_time': {'nanoseconds_since_epoch': int(start)},
            'message_count': info['message_count'],
            'topics_with_message_count': topics_meta,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.mcap_name],
            'files': [{'path': self.mcap_name,
                       'starting_time': {'nanoseconds_since_epoch': int(start)},
                       'duration': {'nanoseconds': int(duration)},
                       'message_count': info['message_count']}],
            'custom_data': None,
            'ros_distro': self.ros_distro,
        }}
        (self.path / 'metadata.yaml').write_text(
            yaml.safe_dump(meta, default_flow_style=False, sort_keys=False))
        return self.path


def write_bag(path, topics, *, overwrite=False, compression='', library='cdpm_fk',
              ros_distro='jazzy'):
    """
    Write a rosbag2 directory (MCAP storage, metadata version 9) from whole topics.

    Parameters
    ----------
    path : path-like
        The bag directory (created; must not hold files unless ``overwrite``).
    topics : sequence of TopicMessages
    compression : {'', 'zstd', 'lz4'}
        MCAP chunk compression (rosbag2's storage preset ``zstd_fast`` uses zstd).

    Returns
    -------
    Path
        The bag directory.

    """
    for t in topics:
        _spec(t.topic, t.type_name, [])           # an unknown type fails before any file
    writer = BagWriter(path, [(t.topic, t.type_name, t.qos_profiles) for t in topics],
                       overwrite=overwrite, compression=compression, library=library,
                       ros_distro=ros_distro)
    parts, chan, logt, pubt, offs, lens = [], [], [], [], [], []
    base = 0
    for ci, t in enumerate(topics):
        log = np.asarray(t.log_time_ns, dtype=np.int64)
        parts.append(np.asarray(t.data, dtype=np.uint8))
        chan.append(np.full(len(log), ci, dtype=np.int64))
        logt.append(log)
        pubt.append(log if t.publish_time_ns is None
                    else np.asarray(t.publish_time_ns, dtype=np.int64))
        offs.append(np.asarray(t.offsets, dtype=np.int64) + base)
        lens.append(np.asarray(t.lengths, dtype=np.int64))
        base += len(parts[-1])

    def cat(xs, dt):
        if len(xs) == 1:
            return xs[0]
        return np.concatenate(xs) if xs else np.zeros(0, dt)

    log = cat(logt, np.int64)
    order = np.argsort(log, kind='stable')
    if len(order) and np.all(order[1:] > order[:-1]):
        order = slice(None)                         # already in time order
    writer.write(cat(chan, np.int64)[order], log[order], cat(parts, np.uint8),
                 cat(offs, np.int64)[order], cat(lens, np.int64)[order],
                 publish_time_ns=cat(pubt, np.int64)[order])
    return writer.close()


# ------------------------------------------------------------------ bag reading
@dataclass(frozen=True)
class BagTopic:
    """
    One topic of a read bag: its messages' serialised bytes, in receive order.

    Attributes
    ----------
    name, type_name : str
    log_time_ns : ndarray of int64, shape (M,) [ns]
    buffer : ndarray of uint8
        Holds message m at ``buffer[offsets[m]:][:lengths[m]]``.
    offsets, lengths : ndarray of int64, shape (M,)
    expected_count : int or None
        ``message_count`` in metadata.yaml.

    """

    name: str
    type_name: str
    log_time_ns: np.ndarray
    buffer: np.ndarray
    offsets: np.ndarray
    lengths: np.ndarray
    expected_count: int = None

    def message(self, m):
        """Bytes of message ``m`` (CDR, with its encapsulation header)."""
        a = int(self.offsets[m])
        return self.buffer[a:a + int(self.lengths[m])].tobytes()


@dataclass(frozen=True)
class Bag:
    """
    A read rosbag2 directory.

    Attributes
    ----------
    path : Path
    metadata : dict
        ``rosbag2_bagfile_information`` of metadata.yaml.
    topics : dict str -> BagTopic
    warnings : tuple of str

    """

    path: Path
    metadata: dict
    topics: dict
    warnings: tuple = ()


def _require(mapping, key, where, kind=None):
    if not isinstance(mapping, dict) or key not in mapping:
        raise ValueError(f'{where}: missing key {key!r}')
    value = mapping[key]
    if kind is not None and not isinstance(value, kind):
        raise ValueError(f'{where}: {key!r} must be {kind.__name__}, got {value!r}')
    return value


def _read_metadata(path):
    meta_path = path / 'metadata.yaml'
    if not path.exists():
        raise ValueError(f'{path}: no such bag directory')
    if not path.is_dir():
        raise ValueError(f'{path}: expected a rosbag2 directory (metadata.yaml beside the '
                         '.mcap), got a file')
    if not meta_path.is_file():
        raise ValueError(f'{path}: no metadata.yaml: not a rosbag2 directory (a recording '
                         'that was killed can be repaired with `ros2 bag reindex`)')
    try:
        doc = yaml.load(meta_path.read_text(), Loader=_LOADER)
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f'{meta_path}: not valid YAML ({first})') from None
    where = str(meta_path)
    info = _require(doc, 'rosbag2_bagfile_information', where, dict)
    version = _require(info, 'version', where, int)
    if version > METADATA_VERSION:
        _warnings.warn(f'{meta_path}: metadata version {version} is newer than '
                       f'{METADATA_VERSION}; reading it as {METADATA_VERSION}')
    storage = _require(info, 'storage_identifier', where, str)
    if storage != 'mcap':
        raise ValueError(f'{where}: storage_identifier {storage!r}: only MCAP bags are '
                         "read (convert with `ros2 bag convert` to storage 'mcap')")
    files = _require(info, 'relative_file_paths', where, list)
    if not files or not all(isinstance(f, str) for f in files):
        raise ValueError(f'{where}: relative_file_paths must list the .mcap files')
    compression = info.get('compression_mode') or ''
    if compression:
        raise ValueError(f'{where}: compression_mode {compression!r} (whole-file or '
                         'per-message compression) is not read; decompress the bag first')
    topics = _require(info, 'topics_with_message_count', where, list)
    expected = {}
    for k, item in enumerate(topics):
        tm = _require(item, 'topic_metadata', f'{where}: topics_with_message_count[{k}]',
                      dict)
        name = _require(tm, 'name', f'{where}: topics_with_message_count[{k}]', str)
        expected[name] = (tm.get('type'), item.get('message_count'))
    return info, files, expected


def read_bag(path):
    """
    Read a rosbag2 MCAP directory.

    Returns
    -------
    Bag

    Raises
    ------
    ValueError
        Naming the bag: no directory, no or bad metadata.yaml, storage not MCAP,
        a listed .mcap missing or not MCAP, a channel that is not CDR.  A
        truncated .mcap is read up to the cut and reported in ``warnings``.

    """
    path = Path(path)
    info, files, expected = _read_metadata(path)
    warns = []
    per_topic = {}
    for rel in files:
        fpath = path / rel
        if not fpath.is_file():
            raise ValueError(f'{path}: metadata.yaml lists {rel!r}, which does not exist')
        contents = scan_mcap(fpath)
        if contents.profile and contents.profile != 'ros2':
            warns.append(f'{fpath}: MCAP profile {contents.profile!r}, not ros2')
        if contents.truncated:
            warns.append(f'{fpath}: truncated: {contents.truncated}; read the '
                         f'{len(contents.channel)} whole messages before the cut')
        for cid, ch in contents.channels.items():
            schema = contents.schemas.get(ch.schema_id)
            type_name = schema.name if schema is not None else ''
            if ch.message_encoding != 'cdr':
                raise ValueError(f'{fpath}: topic {ch.topic!r} is encoded '
                                 f'{ch.message_encoding!r}, not cdr')
            hit = contents.channel == cid
            entry = per_topic.setdefault(ch.topic, {'type': type_name, 'parts': []})
            if entry['type'] != type_name:
                raise ValueError(f'{path}: topic {ch.topic!r} has two types, '
                                 f'{entry["type"]!r} and {type_name!r}')
            entry['parts'].append((contents.buffer, contents.log_time[hit],
                                   contents.data_offsets[hit], contents.data_lengths[hit]))
        unknown = np.setdiff1d(np.unique(contents.channel), list(contents.channels))
        if len(unknown):
            warns.append(f'{fpath}: {int(np.isin(contents.channel, unknown).sum())} messages '
                         f'on channels without a Channel record ignored')
    topics = {}
    for name, entry in per_topic.items():
        buffers = [p[0] for p in entry['parts']]
        if len(buffers) == 1:
            buffer, offsets = buffers[0], entry['parts'][0][2]
        else:      # split bags: one buffer, offsets shifted
            shifts = np.cumsum([0] + [len(b) for b in buffers[:-1]])
            buffer = np.concatenate(buffers)
            offsets = np.concatenate([p[2] + s for p, s in zip(entry['parts'], shifts)])
        log = np.concatenate([p[1] for p in entry['parts']])
        lengths = np.concatenate([p[3] for p in entry['parts']])
        exp_type, exp_count = expected.get(name, (None, None))
        if exp_type is not None and exp_type != entry['type']:
            warns.append(f'{path}: topic {name!r} is {entry["type"]!r} in the .mcap but '
                         f'{exp_type!r} in metadata.yaml')
        if isinstance(exp_count, int) and exp_count != len(log):
            warns.append(f'{path}: topic {name!r}: read {len(log)} of the {exp_count} '
                         'messages metadata.yaml counts')
        topics[name] = BagTopic(name=name, type_name=entry['type'], log_time_ns=log,
                                buffer=buffer, offsets=offsets, lengths=lengths,
                                expected_count=exp_count if isinstance(exp_count, int)
                                else None)
    for name, (_, count) in expected.items():
        if name not in topics and count:
            warns.append(f'{path}: topic {name!r}: metadata.yaml counts {count} messages, '
                         'none were read')
    return Bag(path=path, metadata=info, topics=topics, warnings=tuple(warns))


def find_topic(bag, name):
    """
    Find the bag's topic called ``name``, with or without namespace or leading slash.

    An exact (fully qualified) match wins; else the one topic whose last
    components are ``name``.

    Raises
    ------
    ValueError
        When no topic or several match (naming the bag and its topics).

    """
    want = name.strip('/')
    if not want:
        raise ValueError(f'{bag.path}: empty topic name')
    if '/' + want in bag.topics:
        return bag.topics['/' + want]
    hits = [t for t in bag.topics if t.endswith('/' + want)]
    if len(hits) == 1:
        return bag.topics[hits[0]]
    listed = ', '.join(sorted(bag.topics)) or 'none'
    if not hits:
        raise ValueError(f'{bag.path}: no topic {name!r} (topics: {listed})')
    raise ValueError(f'{bag.path}: topic {name!r} is ambiguous: {", ".join(sorted(hits))}')


def _check_type(bag, topic, *types):
    if topic.type_name not in types:
        raise ValueError(f'{bag.path}: topic {topic.name!r} has type {topic.type_name!r}, '
                         f'expected {" or ".join(types)}')


def decode_joint_states(bag, topic, names):
    """
    Decode a JointState topic into stamps and the positions of ``names``.

    Returns
    -------
    stamps_ns : ndarray of int64, shape (M,) [ns]
        ``header.stamp`` of each message.
    values : ndarray, shape (M, k)
        Position of ``names[j]``; NaN where absent (inf stays inf).
    flags : ndarray of int64, shape (M,)
        ``F_*`` bit field of :mod:`cdpm_fk.io._kernels`.

    """
    _check_type(bag, topic, msgdefs.JOINT_STATE)
    table, offsets = _name_table(names)
    M = len(topic.offsets)
    stamps = np.empty(M, dtype=np.int64)
    values = np.empty((M, len(names)))
    flags = np.empty(M, dtype=np.int64)
    K.decode_joint_states(topic.buffer, topic.offsets, topic.lengths, table, offsets, stamps,
                          values, flags)
    return stamps, values, flags


def decode_poses(bag, topic):
    """Decode PoseStamped / PoseWithCovarianceStamped: stamps (M,), poses (M, 3), flags (M,)."""
    _check_type(bag, topic, msgdefs.POSE_STAMPED, msgdefs.POSE_WITH_COVARIANCE_STAMPED)
    M = len(topic.offsets)
    stamps = np.empty(M, dtype=np.int64)
    poses = np.empty((M, 3))
    flags = np.empty(M, dtype=np.int64)
    K.decode_pose_stamped(topic.buffer, topic.offsets, topic.lengths, stamps, poses, flags)
    return stamps, poses, flags


# ------------------------------------------------------------------- recordings
@dataclass(frozen=True)
class Recording:
    """
    The sensor topics of a bag as arrays, one row per (paired) measurement.

    Attributes
    ----------
    stamps_ns : ndarray of int64, shape (N,) [ns]
        Measurement stamps (of a pair: the later of its two), increasing.
    lengths : ndarray, shape (N, n) [m]
        Cable lengths as reported on the topic, geometry cable order, NaN missing.
    arm_angles : ndarray, shape (N, n) [rad]
        Raw sensor-arm angles as on the topic (map with ``Geometry.arm_to_theta``).
    truth : ndarray, shape (N, 3) [m, m, rad] or None
        Ground-truth pose at the row's measurement time (NaN where none), None
        when the bag has no ground-truth topic.
    source : str
        The bag's path.
    warnings : tuple of str

    """

    stamps_ns: np.ndarray
    lengths: np.ndarray
    arm_angles: np.ndarray
    truth: np.ndarray = None
    source: str = ''
    warnings: tuple = ()


def _sensor_topic(bag, name, joints, kind, warns):
    """Decode and clean one sensor topic: stamps (M,), values (M, n)."""
    n = len(joints)
    if not name:
        return np.zeros(0, np.int64), np.zeros((0, n))
    topic = find_topic(bag, name)
    stamps, values, flags = decode_joint_states(bag, topic, joints)
    M = len(stamps)
    where = f'{bag.path}: topic {topic.name!r}'
    if M == 0:
        warns.append(f'{where}: no messages')
        return stamps, values
    dropped = {}
    for bit, reason in ((K.F_MALFORMED, 'malformed CDR'),
                        (K.F_SIZE_MISMATCH, 'len(position) != len(name)'),
                        (K.F_DUPLICATE, 'a joint name twice')):
        c = int(np.count_nonzero(flags & bit))
        if c:
            dropped[reason] = c
    zero = (stamps == 0) & ((flags & K.F_MALFORMED) == 0)
    if zero.any():
        dropped['stamp 0 (unstamped; the fusion node rejects them too)'] = int(zero.sum())
    bad = ((flags & (K.F_MALFORMED | K.F_SIZE_MISMATCH | K.F_DUPLICATE)) != 0) | zero
    if bad.all():
        raise ValueError(f'{where}: every one of the {M} messages is unusable ('
                         + ', '.join(f'{c} {r}' for r, c in dropped.items()) + ')')
    n_nonfinite = int(np.count_nonzero(flags[~bad] & K.F_NONFINITE))
    values = np.where(np.isfinite(values), values, np.nan)
    if np.all(flags[~bad] & K.F_NO_KNOWN):
        raise ValueError(f'{where}: none of its joint names is a {kind} joint of this robot '
                         f'({", ".join(joints)}): wrong robot YAML, or a message type '
                         'with other joints')
    if dropped:
        warns.append(f'{where}: dropped ' + ', '.join(f'{c} messages with {r}'
                                                      for r, c in dropped.items()))
    if n_nonfinite:
        warns.append(f'{where}: {n_nonfinite} messages carry non-finite {kind} values '
                     '(taken as missing)')
    unknown = int(np.count_nonzero(flags[~bad] & K.F_UNKNOWN_NAME))
    if unknown:
        warns.append(f'{where}: {unknown} messages carry joint names this robot does not '
                     'have (ignored)')
    never = [j for j, seen in zip(joints, np.isfinite(values[~bad]).any(axis=0)) if not seen]
    if never:
        warns.append(f'{where}: joint(s) {", ".join(never)} never have a value')
    if bad.any():
        stamps, values = stamps[~bad], values[~bad]
    if len(stamps) > 1 and not np.all(stamps[1:] >= stamps[:-1]):
        order = np.argsort(stamps, kind='stable')
        stamps, values = stamps[order], values[order]
    dup = np.zeros(len(stamps), dtype=bool)
    dup[1:] = stamps[1:] == stamps[:-1]
    if dup.any():
        warns.append(f'{where}: {int(dup.sum())} messages repeat a stamp (the first kept)')
        stamps, values = stamps[~dup], values[~dup]
    return stamps, values


def _nearest(sorted_t, t):
    """Index of the nearest element of ``sorted_t`` to each ``t`` (ties: the older)."""
    j = np.searchsorted(sorted_t, t)
    j0 = np.clip(j - 1, 0, len(sorted_t) - 1)
    j1 = np.clip(j, 0, len(sorted_t) - 1)
    take1 = np.abs(sorted_t[j1] - t) < np.abs(t - sorted_t[j0])
    return np.where(take1, j1, j0)


def pair_stamps(t_lengths, t_angles, slop_ns):
    """
    Pair two increasing stamp arrays: mutual nearest neighbours within ``slop_ns``.

    Returns
    -------
    il, ia : ndarray of int64
        Row index into each input (-1 where the row has no message of that kind).
    stamps : ndarray of int64
        Row stamps (of a pair the later), increasing.

    """
    nl, na = len(t_lengths), len(t_angles)
    paired_l = np.zeros(nl, dtype=bool)
    paired_a = np.zeros(na, dtype=bool)
    if nl and na:
        ja = _nearest(t_angles, t_lengths)
        back = _nearest(t_lengths, t_angles[ja])
        ok = (back == np.arange(nl)) & (np.abs(t_angles[ja] - t_lengths) <= slop_ns)
        li = np.flatnonzero(ok)
        ai = ja[ok]
        paired_l[li] = True
        paired_a[ai] = True
    else:
        li = ai = np.zeros(0, dtype=np.int64)
    if paired_l.all() and paired_a.all():
        stamps = np.maximum(t_lengths[li], t_angles[ai])
        if len(stamps) < 2 or np.all(stamps[1:] > stamps[:-1]):
            return li, ai, stamps          # the common case: every message paired, in order
    lone_l = np.flatnonzero(~paired_l)
    lone_a = np.flatnonzero(~paired_a)
    il = np.concatenate([li, lone_l, np.full(len(lone_a), -1)]).astype(np.int64)
    ia = np.concatenate([ai, np.full(len(lone_l), -1), lone_a]).astype(np.int64)
    stamps = np.concatenate([np.maximum(t_lengths[li], t_angles[ai]), t_lengths[lone_l],
                             t_angles[lone_a]]).astype(np.int64)
    order = np.argsort(stamps, kind='stable')
    return il[order], ia[order], stamps[order]


def _rows(values, index, has, N, n):
    """Rows ``values[index]``, NaN where ``index`` is -1 (no copy when it is 0..N-1)."""
    if len(values) == N and has.all() and np.array_equal(index, np.arange(N)):
        return values
    out = np.full((N, n), np.nan)
    out[has] = values[index[has]]
    return out


def read_recording(path, *, geometry, lengths_topic='cable_lengths',
                   angles_topic='cable_angles', truth_topic='ground_truth',
                   slop_ns=DEFAULT_SLOP_NS):
    """
    Read the sensor topics (and ground truth) of a bag as a :class:`Recording`.

    Parameters
    ----------
    path : path-like
        The rosbag2 directory.
    geometry : Geometry
        Gives the joint names and the cable order.
    lengths_topic, angles_topic : str
        Topic names (with or without namespace / leading slash); '' or None:
        not read (that kind is all NaN).
    truth_topic : str
        Optional: when the bag has no such topic, ``truth`` is None.
    slop_ns : int [ns]
        Largest stamp difference of a lengths/angles pair, and of a row and its
        ground truth.

    Returns
    -------
    Recording

    Raises
    ------
    ValueError
        Naming the bag and the problem: see :func:`read_bag`, a missing sensor
        topic, a topic of another type, a topic none of whose joint names
        belongs to the robot, a topic whose every message is malformed.

    """
    bag = read_bag(path)
    warns = list(bag.warnings)
    n = geometry.n
    if not lengths_topic and not angles_topic:
        raise ValueError(f'{bag.path}: neither a lengths nor an angles topic to read')
    tl, L = _sensor_topic(bag, lengths_topic, list(geometry.length_joints), 'length', warns)
    ta, A = _sensor_topic(bag, angles_topic, list(geometry.angle_joints), 'angle', warns)
    il, ia, stamps = pair_stamps(tl, ta, int(slop_ns))
    N = len(stamps)
    hl, ha = il >= 0, ia >= 0
    lengths = _rows(L, il, hl, N, n)
    arms = _rows(A, ia, ha, N, n)
    unpaired = int(np.count_nonzero(~(hl & ha)))
    if unpaired and len(tl) and len(ta):
        warns.append(f'{bag.path}: {unpaired} of {N} measurement rows have only lengths or '
                     f'only angles (no partner within {slop_ns * 1e-6:g} ms)')
    truth = None
    if truth_topic:
        try:
            ttopic = find_topic(bag, truth_topic)
        except ValueError:
            ttopic = None
        if ttopic is not None:
            t_truth, poses, flags = decode_poses(bag, ttopic)
            good = (flags == 0) & np.all(np.isfinite(poses), axis=1)
            if not good.all():
                warns.append(f'{bag.path}: topic {ttopic.name!r}: {int((~good).sum())} '
                             'malformed or non-finite ground-truth messages dropped')
            t_truth, poses = t_truth[good], poses[good]
            order = np.argsort(t_truth, kind='stable')
            t_truth, poses = t_truth[order], poses[order]
            truth = np.full((N, 3), np.nan)
            t_meas = np.where(hl, tl[np.maximum(il, 0)] if len(tl) else stamps, stamps)
            if np.array_equal(t_truth, t_meas):
                truth = poses                  # the simulator's case: one truth per row
            elif len(t_truth) and N:
                # the measurement time: the lengths' stamp where there is one
                j = _nearest(t_truth, t_meas)
                ok = np.abs(t_truth[j] - t_meas) <= slop_ns
                truth[ok] = poses[j[ok]]
    return Recording(stamps_ns=stamps, lengths=lengths, arm_angles=arms, truth=truth,
                     source=str(bag.path), warnings=tuple(warns))


def write_recording(path, recording, *, geometry, lengths_topic='cable_lengths',
                    angles_topic='cable_angles', truth_topic='ground_truth', frame_id=None,
                    overwrite=False, compression=''):
    """
    Write a :class:`Recording` as a rosbag2 MCAP directory.

    Each row becomes a lengths and an angles JointState stamped (and logged) at
    ``stamps_ns``, carrying the row's finite values (NaN = joint absent; a row
    without any value of a kind writes no message of that kind), and a
    PoseStamped of the ground truth where it is finite.

    Returns
    -------
    Path

    """
    stamps = np.asarray(recording.stamps_ns, dtype=np.int64)
    N, n = len(stamps), geometry.n
    frame = geometry.frame_id if frame_id is None else frame_id
    topics = []
    for topic, values, joints in ((lengths_topic, recording.lengths, geometry.length_joints),
                                  (angles_topic, recording.arm_angles, geometry.angle_joints)):
        values = np.asarray(values, dtype=float)
        if values.shape != (N, n):
            raise ValueError(f'recording: {topic} values of shape {values.shape}, expected '
                             f'({N}, {n})')
        present = np.isfinite(values)
        rows = present.any(axis=1)
        data, offs, lens = joint_state_messages(stamps[rows], values[rows], list(joints),
                                                present=present[rows])
        topics.append(TopicMessages(topic=topic, type_name=msgdefs.JOINT_STATE,
                                    log_time_ns=stamps[rows], data=data, offsets=offs,
                                    lengths=lens))
    if recording.truth is not None and truth_topic:
        truth = np.asarray(recording.truth, dtype=float).reshape(N, 3)
        rows = np.all(np.isfinite(truth), axis=1)
        data, offs, lens = pose_messages(stamps[rows], truth[rows], frame_id=frame)
        topics.append(TopicMessages(topic=truth_topic, type_name=msgdefs.POSE_STAMPED,
                                    log_time_ns=stamps[rows], data=data, offsets=offs,
                                    lengths=lens))
    return write_bag(path, topics, overwrite=overwrite, compression=compression)
