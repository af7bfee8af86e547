"""
Conversions between ROS messages and the arrays of the numpy core.

Inbound: :class:`JointStateParser` turns the ``name`` / ``position`` fields of a
``sensor_msgs/JointState`` into per-cable arrays (NaN = missing), matching joints
by name in any order, ignoring extra joints and rejecting malformed messages by
reason.  It works on plain sequences, so it is tested without rclpy.

Outbound: :func:`covariance_6x6`, :func:`yaw_to_quaternion`,
:func:`fill_pose_msg` and :func:`fill_odometry_msg` build the published
messages.  Covariance layout (docs/fusion_node.md): 6x6 row-major over
``(x, y, z, rot x, rot y, rot z)``; the ``(x, y, yaw)`` block comes from the
estimator, ``z``, roll and pitch get a small fixed variance on the diagonal
(robot_localization's two_d_mode uses 1e-6), all their cross terms are 0.

A spatial robot (docs/ros_spatial.md) publishes its 7-vector pose
``[x, y, z, qx, qy, qz, qw]`` and the estimator's full 6x6 covariance as it
is: both are over ``(x, y, z, rotation about the fixed X, Y, Z axes)``, the
convention of ``geometry_msgs/PoseWithCovariance`` (a perturbation
``R <- exp([dtheta]x) R``), so nothing is padded or reordered.  The spatial
JointState carries two angle joints per cable (azimuth, elevation), each
matched by its own name.
"""

from dataclasses import dataclass
import math
import struct
from typing import Optional

import numpy as np

__all__ = [
    'LENGTHS', 'ANGLES', 'MESSAGE_REJECT_REASONS', 'VALUE_REJECT_REASONS',
    'ParsedJoints', 'JointStateParser', 'stamp_to_ns', 'ns_to_stamp',
    'covariance_6x6', 'yaw_to_quaternion', 'quaternion_to_yaw', 'fill_pose_msg',
    'fill_odometry_msg', 'POSE_INDEX', 'PoseMsgWriter', 'SerializedJointStateReader',
]

#: Measurement kinds (also the stream index used by :mod:`cdpm_fk.ros.pairing`).
LENGTHS = 0
ANGLES = 1

#: Reasons a whole message is rejected (diagnostics key ``rejected.<reason>``).
MESSAGE_REJECT_REASONS = (
    'empty',            # no joint names
    'size_mismatch',    # len(position) != len(name)
    'duplicate_name',   # a known joint appears twice
    'no_known_joint',   # none of the names belongs to this robot
    'no_valid_value',   # every known joint carried an invalid value
    'zero_stamp',       # header.stamp == 0
    'future_stamp',     # stamp later than now + future_tolerance_s
    'too_old',          # stamp older than now - max_stamp_age_s
    'out_of_order',     # stamp not newer than the previous one on the topic
)

#: Reasons a single joint value is discarded (it becomes a missing measurement;
#: diagnostics key ``rejected_values.<reason>``).
VALUE_REJECT_REASONS = (
    'nonfinite',            # NaN or +-inf
    'length_out_of_range',  # length <= min_length_m or > max_length_m
    'angle_out_of_range',   # |arm angle| > 2 pi
)

#: Indices of x, y, yaw in the 6x6 ROS covariance (x, y, z, rot x, rot y, rot z).
POSE_INDEX = (0, 1, 5)

_TWO_PI = 2.0 * math.pi
# row-major flat indices of the (x, y, yaw) block and of the z, roll, pitch diagonal
_FLAT_POSE = np.array([6 * i + j for i in POSE_INDEX for j in POSE_INDEX])
_FLAT_FIXED = np.array([6 * 2 + 2, 6 * 3 + 3, 6 * 4 + 4])


def stamp_to_ns(stamp) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` [ns]."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(t_ns: int, stamp):
    """Write ``t_ns`` [ns] (>= 0) into the ``builtin_interfaces/Time`` ``stamp``; return it."""
    stamp.sec, stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    return stamp


@dataclass
class ParsedJoints:
    """
    Result of :meth:`JointStateParser.parse`.

    Attributes
    ----------
    lengths : ndarray, shape (n,) [m] or None
        Cable lengths in the geometry's cable order, NaN where missing; None when
        the message carries no length joint.
    arm_angles : ndarray, shape (m,) [rad] or None
        Angle-joint values (not yet mapped to theta / gimbal angles), NaN where
        missing; ``m = n`` for a planar robot, ``2n`` (azimuth, elevation per
        cable) for a spatial one; None when the message carries no angle joint.
    reject : str or None
        One of :data:`MESSAGE_REJECT_REASONS` when the message is unusable.
    value_rejects : dict str -> int
        Counts of discarded joint values by :data:`VALUE_REJECT_REASONS`.

    """

    lengths: Optional[np.ndarray] = None
    arm_angles: Optional[np.ndarray] = None
    reject: Optional[str] = None
    value_rejects: Optional[dict] = None

    @property
    def combined(self) -> bool:
        """Tell whether the message holds both kinds of joint (no pairing needed)."""
        return self.lengths is not None and self.arm_angles is not None


class JointStateParser:
    """
    Map JointState names/positions to per-cable length and arm-angle arrays.

    Joints are matched by name (any order, unknown names ignored).  On the
    lengths topic a name that is a length joint is a length; a name that is
    only an angle joint is an angle (a combined message), and symmetrically on
    the angles topic.  When a cable's length and angle joints share one name
    (the default), the topic decides what it is.

    Parameters
    ----------
    length_joints : sequence of str, length n
        JointState names of each cable's length (``Geometry.length_joints``).
    angle_joints : sequence of str, length n or 2n
        JointState names of the angle joints: one per cable (planar
        ``Geometry.angle_joints``) or two, (azimuth, elevation) of each cable in
        cable order (``SpatialGeometry.angle_joints``).
    min_length_m, max_length_m : float [m]
        Plausible range of a cable length; values outside it (and non-finite
        values) are discarded and counted.
    max_abs_angle_rad : float [rad]
        Largest plausible magnitude of an arm angle.

    """

    def __init__(self, length_joints, angle_joints, *, min_length_m=1e-6,
                 max_length_m=math.inf, max_abs_angle_rad=_TWO_PI):
        self.n = len(length_joints)
        self.m = len(angle_joints)
        if self.m not in (self.n, 2 * self.n):
            raise ValueError(f'angle_joints: expected {self.n} (one per cable) or '
                             f'{2 * self.n} (two per cable) names, got {self.m}')
        self.min_length_m = float(min_length_m)
        self.max_length_m = float(max_length_m)
        self.max_abs_angle_rad = float(max_abs_angle_rad)
        lj = {name: i for i, name in enumerate(length_joints)}
        aj = {name: i for i, name in enumerate(angle_joints)}
        # name -> (slot, cable); slot = i for lengths, n + i for angles
        on_lengths = {name: i for name, i in lj.items()}
        on_lengths.update({name: self.n + i for name, i in aj.items() if name not in lj})
        on_angles = {name: self.n + i for name, i in aj.items()}
        on_angles.update({name: i for name, i in lj.items() if name not in aj})
        self._maps = {LENGTHS: on_lengths, ANGLES: on_angles}
        self._plans = [None, None]     # per topic: (names, plan) of the last name list

    def parse(self, names, positions, topic) -> ParsedJoints:
        """
        Parse one message received on ``topic`` (:data:`LENGTHS` or :data:`ANGLES`).

        Parameters
        ----------
        names : sequence of str
            ``JointState.name``.
        positions : sequence of float
            ``JointState.position`` (lengths [m] / arm angles [rad]).
        topic : int
            Which input topic the message came from.

        Returns
        -------
        ParsedJoints

        """
        reject, lengths, arm_angles, value_rejects = self.values(names, positions, topic)
        return ParsedJoints(lengths=lengths, arm_angles=arm_angles, reject=reject,
                            value_rejects=value_rejects)

    def values(self, names, positions, topic):
        """
        :meth:`parse` as a tuple ``(reject, lengths, arm_angles, value_rejects)``.

        The fields of :class:`ParsedJoints` in that order, without building one
        (the node's per-message call).  What depends on the names alone (which
        joint goes where, duplicate and unknown names) is worked out once per
        name list and reused while a topic sends the same names.
        """
        m = len(names)
        if m == 0:
            return 'empty', None, None, None
        if len(positions) != m:
            return 'size_mismatch', None, None, None
        cache = self._plans[topic]
        if cache is not None and names == cache[0]:
            plan = cache[1]
        else:
            plan = self._plan(names, topic)
            self._plans[topic] = (list(names), plan)
        if type(plan) is str:
            return plan, None, None, None
        items, width, kinds, in_order = plan
        n = self.n
        if in_order and math.isfinite(sum(positions)):
            # exactly one kind's joints in cable order, all finite (a finite sum has only
            # finite terms): one range check of the extremes instead of one per joint
            if kinds == LENGTHS:
                if self.min_length_m < min(positions) and max(positions) <= self.max_length_m:
                    return None, np.array(positions, dtype=float), None, None
            elif max(map(abs, positions)) <= self.max_abs_angle_rad:
                return None, None, np.array(positions, dtype=float), None
        values = [math.nan] * width
        has_lengths = has_angles = False
        value_rejects = None
        isfinite = math.isfinite
        lo, hi, amax = self.min_length_m, self.max_length_m, self.max_abs_angle_rad
        for k, slot in items:
            v = positions[k]
            if not isfinite(v):
                reason = 'nonfinite'
            elif slot < n:
                if lo < v <= hi:
                    values[slot] = v
                    has_lengths = True
                    continue
                reason = 'length_out_of_range'
            elif abs(v) > amax:
                reason = 'angle_out_of_range'
            else:
                values[slot] = v
                has_angles = True
                continue
            if value_rejects is None:
                value_rejects = {}
            value_rejects[reason] = value_rejects.get(reason, 0) + 1
        if not (has_lengths or has_angles):
            return 'no_valid_value', None, None, value_rejects
        if kinds == LENGTHS:             # lengths only: ``values`` holds the n lengths
            return None, np.array(values, dtype=float), None, value_rejects
        if kinds == ANGLES:              # angles only: in the slots from n on
            return None, None, np.array(values[n:], dtype=float), value_rejects
        arr = np.array(values, dtype=float)
        return (None, arr[:n] if has_lengths else None, arr[n:] if has_angles else None,
                value_rejects)

    def _plan(self, names, topic):
        """
        Where each joint of a name list goes: a reject reason, or the plan.

        The plan is ``(items, width, kinds, in_order)``: ``items`` the ``(index
        in the message, slot)`` of every known joint in message order, slot
        ``i`` the length of cable ``i`` and ``n + j`` angle joint ``j``;
        ``width`` how many slots :meth:`values` fills (``n`` when only lengths
        occur); ``kinds`` :data:`LENGTHS` or :data:`ANGLES` when only that
        kind occurs, else None; ``in_order`` whether the message holds exactly
        all joints of that kind in cable order (the usual message) and
        nothing else.
        """
        lookup = self._maps[topic]
        seen = set()
        items = []
        for k, name in enumerate(names):
            slot = lookup.get(name)
            if slot is None:
                continue
            if slot in seen:
                return 'duplicate_name'
            seen.add(slot)
            items.append((k, slot))
        if not items:
            return 'no_known_joint'
        n = self.n
        lengths = any(slot < n for _, slot in items)
        angles = any(slot >= n for _, slot in items)
        kinds = None if lengths and angles else LENGTHS if lengths else ANGLES
        first = 0 if kinds == LENGTHS else n
        in_order = kinds is not None and len(items) == len(names) == (
            n if kinds == LENGTHS else self.m) and all(
            slot == first + k for k, slot in items)
        return tuple(items), (n if kinds == LENGTHS else n + self.m), kinds, in_order


#: Encapsulation header of little-endian plain CDR (what ROS 2 serialises).
_CDR_LE = b'\x00\x01\x00\x00'


class SerializedJointStateReader:
    """
    Stamp, joint names and positions of a serialised ``sensor_msgs/JointState``.

    The fields the node needs, read from the CDR bytes a raw subscription
    hands over, instead of the full Python message that rclpy builds: the
    4-byte encapsulation header, ``header.stamp`` (int32 sec, uint32
    nanosec), ``header.frame_id`` (skipped), ``name`` (uint32 count, then
    each string as uint32 length with the NUL, the UTF-8 bytes, the NUL,
    aligned to 4) and ``position`` (uint32 count, then the doubles aligned to
    8; alignment counted from after the encapsulation header).  The bytes of
    the last name sequence are kept: a message whose name sequence is the
    same bytes gets the same names list without decoding.

    :meth:`read` returns None for what it does not read (another
    encapsulation); it raises ``struct.error``, ``ValueError`` or
    ``UnicodeDecodeError`` on bytes that do not parse.  Either way the caller
    deserialises the message with rclpy instead.
    """

    _HEAD = struct.Struct('<iII')          # stamp sec, nanosec, frame_id length
    _U32 = struct.Struct('<I')

    def __init__(self):
        self._block = None                 # bytes of the last name sequence
        self._names = None                 # its names
        self._doubles = {}                 # count -> Struct of that many doubles

    def read(self, data):
        """Return ``(sec, nanosec, names, positions)`` of one message, or None."""
        if not data.startswith(_CDR_LE):
            return None
        sec, nanosec, frame_len = self._HEAD.unpack_from(data, 4)
        start = (16 + frame_len + 3) & ~3    # the name count, aligned to 4
        block = self._block
        if block is not None and data.startswith(block, start):
            names = self._names
            end = start + len(block)
        else:
            names, end = self._read_names(data, start)
            if names != self._names:
                self._names = names
            else:
                names = self._names
            self._block = data[start:end]
        at = (end + 3) & ~3                  # the position count
        (count,) = self._U32.unpack_from(data, at)
        if not count:
            return sec, nanosec, names, ()
        unpack = self._doubles.get(count)
        if unpack is None:
            if count > (len(data) - at) // 8:
                raise ValueError('position count beyond the message')
            unpack = self._doubles[count] = struct.Struct(f'<{count}d').unpack_from
        return sec, nanosec, names, unpack(data, 4 + ((at + 7) & ~7))

    def _read_names(self, data, at):
        """Decode the name sequence at ``at``; return the names and the end offset."""
        u32 = self._U32.unpack_from
        (count,) = u32(data, at)
        if count > (len(data) - at) // 5:     # each string takes at least 5 bytes
            raise ValueError('name count beyond the message')
        at += 4
        names = []
        for _ in range(count):
            at = (at + 3) & ~3
            (size,) = u32(data, at)
            at += 4
            if size < 1 or at + size > len(data) or data[at + size - 1] != 0:
                raise ValueError('malformed string')
            text = data[at:at + size - 1]
            if 0 in text:                   # rclpy's string ends at its first NUL
                text = text[:text.index(0)]
            names.append(text.decode('utf-8'))
            at += size
        return names, at


def covariance_6x6(cov3, fixed_variance):
    """
    Embed an ``(x, y, phi)`` covariance in the ROS 6x6 pose covariance.

    Parameters
    ----------
    cov3 : array_like, shape (3, 3) or (N, 3, 3) [m^2, m^2 rad, rad^2]
        Covariance of ``(x, y, phi)`` (one, or a batch).
    fixed_variance : float [m^2 for z, rad^2 for roll/pitch]
        Diagonal entry of the axes fixed by construction (z, roll, pitch).

    Returns
    -------
    ndarray, shape (36,) or (N, 36)
        Row-major ``(x, y, z, rot x, rot y, rot z)`` covariance.

    """
    cov3 = np.asarray(cov3, dtype=float)
    lead = cov3.shape[:-2]
    c = np.zeros(lead + (36,))
    c[..., _FLAT_POSE] = cov3.reshape(lead + (9,))
    c[..., _FLAT_FIXED] = fixed_variance
    return c


def yaw_to_quaternion(phi):
    """Quaternion ``(x, y, z, w)`` of a rotation by ``phi`` [rad] about +Z."""
    half = 0.5 * phi
    return 0.0, 0.0, math.sin(half), math.cos(half)


def quaternion_to_yaw(q) -> float:
    """Yaw [rad] of a quaternion message (or any object with x, y, z, w)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _fill_pose(pose_msg, pose):
    """Write a planar ``(x, y, phi)`` or spatial ``[x, y, z, qx, qy, qz, qw]`` pose."""
    o = pose_msg.orientation
    if len(pose) == 7:
        p = pose_msg.position
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(v) for v in pose)
        return
    x, y, phi = (float(v) for v in pose)
    pose_msg.position.x = x
    pose_msg.position.y = y
    pose_msg.position.z = 0.0
    o.x, o.y, o.z, o.w = yaw_to_quaternion(phi)


def _pose_covariance(pose, covariance, fixed_variance):
    """Row-major 6x6 message covariance of a planar (padded) or spatial (as is) pose."""
    if len(pose) == 7:
        c = np.asarray(covariance, dtype=float)
        if c.shape != (6, 6):
            raise ValueError(f'covariance: a spatial pose needs a (6, 6) covariance over '
                             f'(x, y, z, rot X, rot Y, rot Z), got shape {c.shape}')
        return (0.5 * (c + c.T)).reshape(36)
    return covariance_6x6(covariance, fixed_variance)


def fill_pose_msg(msg, *, stamp_ns, frame_id, pose, covariance, fixed_variance):
    """
    Fill a ``geometry_msgs/PoseWithCovarianceStamped`` in place and return it.

    Parameters
    ----------
    msg : PoseWithCovarianceStamped
        Message to fill.
    stamp_ns : int [ns]
        Measurement time.
    frame_id : str
        Frame of the pose (the robot base frame).
    pose : array_like, shape (3,) [m, m, rad] or (7,) [m, quaternion (x, y, z, w)]
        ``(x, y, phi)`` of a planar platform, or ``[x, y, z, qx, qy, qz, qw]``
        of a spatial one, in ``frame_id``.
    covariance : array_like, shape (3, 3) or (6, 6)
        Covariance of ``pose``: over ``(x, y, phi)`` (planar, padded by
        :func:`covariance_6x6`), or over ``(x, y, z, rot X, rot Y, rot Z)``
        about the fixed axes of ``frame_id`` (spatial, published as is).
    fixed_variance : float
        Variance of z, roll and pitch of a planar pose (see
        :func:`covariance_6x6`); unused for a spatial pose.

    The message gets a covariance array of its own; :class:`PoseMsgWriter`
    fills one message again and again (the node's path).

    """
    return PoseMsgWriter(msg, frame_id=frame_id, fixed_variance=fixed_variance).write(
        stamp_ns, pose, covariance)


class PoseMsgWriter:
    """
    Fill one ``PoseWithCovarianceStamped`` again and again (the node's 1 kHz path).

    What :func:`fill_pose_msg` writes, in the same layout, into one message
    that is published after each :meth:`write` (rclpy serialises a message
    in ``publish``, so reusing it after that is safe): the frame, the planar
    pose's z, roll and pitch and the fixed entries of its covariance are
    written once; each :meth:`write` sets the stamp, the pose and the
    estimated covariance entries in place, in the message's own covariance
    array.

    Parameters
    ----------
    msg : PoseWithCovarianceStamped
        The message (owned by the writer from now on).
    frame_id : str
        Frame of the poses.
    fixed_variance : float
        Variance of z, roll and pitch of a planar pose.

    """

    def __init__(self, msg, *, frame_id, fixed_variance):
        self.msg = msg
        msg.header.frame_id = frame_id
        self._stamp = msg.header.stamp
        self._position = msg.pose.pose.position
        self._orientation = msg.pose.pose.orientation
        self._position.z = 0.0
        self._orientation.x = self._orientation.y = 0.0
        self._fixed_variance = float(fixed_variance)
        self._spatial = None                 # the kind of the last pose written
        msg.pose.covariance = np.zeros(36)
        self._cov = msg.pose.covariance      # the message's own array (the setter copies)
        self._cov_6x6 = self._cov.reshape(6, 6)

    def write(self, stamp_ns, pose, covariance):
        """
        Write one pose and its covariance (see :func:`fill_pose_msg`); return the message.

        ``pose`` (3,) ``(x, y, phi)`` with a (3, 3) covariance, or (7,)
        ``[x, y, z, qx, qy, qz, qw]`` with a (6, 6) covariance.
        """
        self._stamp.sec, self._stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        values = pose.tolist() if type(pose) is np.ndarray else [float(v) for v in pose]
        p, o = self._position, self._orientation
        if len(values) == 7:
            c = np.asarray(covariance, dtype=float)
            if c.shape != (6, 6):
                raise ValueError(f'covariance: a spatial pose needs a (6, 6) covariance over '
                                 f'(x, y, z, rot X, rot Y, rot Z), got shape {c.shape}')
            p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(v) for v in values)
            cov = self._cov_6x6
            np.add(c, c.T, out=cov)
            cov *= 0.5
            self._spatial = True
            return self.msg
        x, y, phi = values
        p.x, p.y = float(x), float(y)
        half = 0.5 * float(phi)
        o.z, o.w = math.sin(half), math.cos(half)
        cov = self._cov
        if self._spatial is not False:         # first planar pose, or one after a spatial
            cov.fill(0.0)
            cov[_FLAT_FIXED] = self._fixed_variance
            p.z = o.x = o.y = 0.0
            self._spatial = False
        c = covariance if type(covariance) is np.ndarray else np.asarray(covariance, dtype=float)
        if c.size != 9:
            raise ValueError(f'covariance: a planar pose needs a (3, 3) covariance over '
                             f'(x, y, phi), got shape {c.shape}')
        cov.put(_FLAT_POSE, c)                 # the row-major (x, y, phi) block
        return self.msg


def _quat_matrix(q):
    """Rotation matrix (platform -> base) of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = (float(v) for v in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def fill_odometry_msg(msg, *, stamp_ns, frame_id, child_frame_id, pose, velocity,
                      covariance, fixed_variance):
    """
    Fill a ``nav_msgs/Odometry`` in place and return it.

    The twist is expressed in ``child_frame_id`` (the platform), as REP-105 and
    nav_msgs/Odometry specify: ``v_body = R^T v_base`` (planar ``R = Q(phi)``;
    spatial: the rotation of the pose, applied to the linear and the angular
    velocity alike).

    Parameters
    ----------
    msg : nav_msgs.msg.Odometry
        Message to fill (reused between calls).
    stamp_ns : int [ns]
        Measurement time.
    frame_id : str
        Base frame (of the pose).
    child_frame_id : str
        Platform frame (of the twist).
    pose : array_like, shape (3,) [m, m, rad] or (7,), base frame
        ``(x, y, phi)``, or ``[x, y, z, qx, qy, qz, qw]`` of a spatial robot.
    velocity : array_like, shape (3,) or (6,), base frame
        ``(vx, vy, omega)`` [m/s, m/s, rad/s], or ``(vx, vy, vz, wx, wy, wz)``
        (angular velocity about the fixed base axes) of a spatial robot.
    covariance : array_like, shape (6, 6) or (12, 12)
        Covariance of the filter state: ``(x, y, phi, vx, vy, omega)``, or
        ``(x, y, z, rot X, rot Y, rot Z, vx, vy, vz, wx, wy, wz)`` (spatial), base
        frame.
    fixed_variance : float
        Variance of the fixed axes of a planar pose and twist (z, roll, pitch).

    """
    P = np.asarray(covariance, dtype=float)
    spatial = len(pose) == 7
    if spatial:
        R = _quat_matrix(pose[3:])
        T = np.zeros((6, 6))
        T[:3, :3] = T[3:, 3:] = R.T                   # base -> platform, both halves
        v_body = T @ np.asarray(velocity, dtype=float)
        cov_twist = T @ P[6:, 6:] @ T.T               # first order, R uncertainty neglected
        cov_pose = P[:6, :6]
    else:
        phi = float(pose[2])
        c, s = math.cos(phi), math.sin(phi)
        R_T = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])   # base -> platform
        v_body = R_T @ np.asarray(velocity, dtype=float)
        cov_twist = R_T @ P[3:, 3:] @ R_T.T       # first order, phi uncertainty neglected
        cov_pose = P[:3, :3]
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    _fill_pose(msg.pose.pose, pose)
    msg.pose.covariance = _pose_covariance(pose, cov_pose, fixed_variance)
    t = msg.twist.twist
    cov_twist = 0.5 * (cov_twist + cov_twist.T)
    if spatial:
        (t.linear.x, t.linear.y, t.linear.z,
         t.angular.x, t.angular.y, t.angular.z) = (float(v) for v in v_body)
        msg.twist.covariance = cov_twist.reshape(36)
    else:
        t.linear.x, t.linear.y, t.linear.z = float(v_body[0]), float(v_body[1]), 0.0
        t.angular.x, t.angular.y, t.angular.z = 0.0, 0.0, float(v_body[2])
        msg.twist.covariance = covariance_6x6(cov_twist, fixed_variance)
    return msg
