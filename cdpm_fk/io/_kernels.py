"""
Compiled (numba) scanning of MCAP records and CDR coding of the bag's messages.

A bag of a 1 kHz robot holds hundreds of thousands of small messages; a Python
loop per message (the ``mcap`` reader, ``mcap_ros2``'s dynamic decoder) runs at
about 10^5 messages/s, so the record layer and the CDR of the few message types
cdpm_fk reads and writes are coded here, over whole byte buffers at once.

Layouts (all little endian):

* MCAP record: ``opcode u8, length u64, content[length]``; a Message record's
  content is ``channel_id u16, sequence u32, log_time u64, publish_time u64,
  data``.
* CDR (XCDR1, ``CDR_LE`` encapsulation ``00 01 00 00``): every primitive is
  aligned to its size relative to the first byte after the 4-byte
  encapsulation header; a string is ``u32 length`` (with the NUL) and the bytes
  with the NUL; a sequence is ``u32 count`` and the elements (an empty sequence
  of doubles adds no alignment padding).

Every kernel is self-contained in this file (numba invalidates a cached
function when its own file changes).
"""

import numpy as np
from numba import njit

from ..core import kernels as _kernels  # noqa: F401  (points numba's cache folder)

OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
MESSAGE_HEADER = 31          # opcode 1 + length 8 + channel 2 + sequence 4 + two times 16

# flags of a decoded message (bit field)
F_MALFORMED = 1              # the CDR runs past the message or is not CDR_LE
F_SIZE_MISMATCH = 2          # len(position) != len(name)
F_UNKNOWN_NAME = 4           # a joint name that is not in the table (ignored)
F_DUPLICATE = 8              # a known joint name twice
F_NONFINITE = 16             # a known joint with a NaN / inf value
F_NO_KNOWN = 32              # not one joint name is in the table


@njit(cache=True)
def _u16(b, p):
    return np.int64(b[p]) | (np.int64(b[p + 1]) << 8)


@njit(cache=True)
def _u32(b, p):
    return (np.int64(b[p]) | (np.int64(b[p + 1]) << 8) | (np.int64(b[p + 2]) << 16)
            | (np.int64(b[p + 3]) << 24))


@njit(cache=True)
def _u64(b, p):
    # stamps and lengths stay below 2^63 (year 2262); the top bit would wrap
    lo = _u32(b, p)
    hi = _u32(b, p + 4)
    return lo | (hi << 32)


@njit(cache=True)
def _put_u16(b, p, v):
    b[p] = v & 0xFF
    b[p + 1] = (v >> 8) & 0xFF


@njit(cache=True)
def _put_u32(b, p, v):
    for k in range(4):
        b[p + k] = (v >> (8 * k)) & 0xFF


@njit(cache=True)
def _put_u64(b, p, v):
    for k in range(8):
        b[p + k] = (v >> (8 * k)) & 0xFF


@njit(cache=True)
def scan_records(buf, start, end, messages, others):
    """
    Split ``buf[start:end]`` into MCAP records.

    Parameters
    ----------
    buf : ndarray of uint8
    start, end : int
        Byte range holding whole records (a chunk's records, or the data section).
    messages : ndarray of int64, shape (M, 4)
        Filled per Message record: channel id, log time [ns], data offset, data length.
    others : ndarray of int64, shape (K, 3)
        Filled per other record: opcode, content offset, content length.

    Returns
    -------
    n_messages, n_others, stop : int
        ``stop`` is the offset scanning ended at: ``end`` when every record was
        whole, else the start of the first record that runs past ``end``
        (a truncated file), or of a record that is not MCAP (length past the end).

    """
    p = start
    nm = 0
    no = 0
    while p + 9 <= end:
        op = np.int64(buf[p])
        length = _u64(buf, p + 1)
        c = p + 9
        if length < 0 or c + length > end:
            return nm, no, p
        if op == OP_MESSAGE:
            if length < 22 or nm >= messages.shape[0]:
                return nm, no, p
            messages[nm, 0] = _u16(buf, c)
            messages[nm, 1] = _u64(buf, c + 6)
            messages[nm, 2] = c + 22
            messages[nm, 3] = length - 22
            nm += 1
        else:
            if no >= others.shape[0]:
                return nm, no, p
            others[no, 0] = op
            others[no, 1] = c
            others[no, 2] = length
            no += 1
        p = c + length
    return nm, no, p


@njit(cache=True)
def _match_name(buf, p, n, table, offsets):
    """Index of the name ``buf[p:p+n]`` in the table, or -1."""
    for k in range(offsets.shape[0] - 1):
        a = offsets[k]
        if offsets[k + 1] - a != n:
            continue
        same = True
        for j in range(n):
            if table[a + j] != buf[p + j]:
                same = False
                break
        if same:
            return k
    return -1


@njit(cache=True)
def decode_joint_states(buf, offsets, lengths, table, table_offsets, stamps, values, flags):
    """
    Decode sensor_msgs/JointState messages: header stamp and name -> position.

    Parameters
    ----------
    buf : ndarray of uint8
    offsets, lengths : ndarray of int64, shape (M,)
        Where each message's CDR bytes are in ``buf``.
    table : ndarray of uint8
        Concatenated UTF-8 joint names to look for, ``table_offsets`` (K + 1,) bounds.
    stamps : ndarray of int64, shape (M,) [ns]
        Filled with ``header.stamp`` (``sec * 1e9 + nanosec``).
    values : ndarray of float64, shape (M, K)
        Filled with the position of each known joint; NaN where absent.
    flags : ndarray of int64, shape (M,)
        Bit field of ``F_*`` per message.

    """
    K = table_offsets.shape[0] - 1
    scratch = np.zeros(8, dtype=np.uint8)
    as_f64 = scratch.view(np.float64)
    index = np.empty(0, dtype=np.int64)
    seen = np.zeros(K, dtype=np.bool_)
    for m in range(offsets.shape[0]):
        for k in range(K):
            values[m, k] = np.nan
        stamps[m] = 0
        f = 0
        s = offsets[m]
        L = lengths[m]
        if L < 12 or buf[s + 1] != 1:
            flags[m] = F_MALFORMED
            continue
        b = s + 4                       # CDR alignment origin
        end = L - 4                     # bytes after the encapsulation header
        o = 0
        sec = _u32(buf, b)
        if sec >= 2 ** 31:
            sec -= 2 ** 32
        stamps[m] = sec * 1_000_000_000 + _u32(buf, b + 4)
        o = 8
        if o + 4 > end:
            flags[m] = F_MALFORMED
            continue
        o += 4 + _u32(buf, b + o)       # frame_id
        o = (o + 3) & ~3
        if o + 4 > end:
            flags[m] = F_MALFORMED
            continue
        count = _u32(buf, b + o)
        o += 4
        if count > (end - o) // 4:
            flags[m] = F_MALFORMED
            continue
        if index.shape[0] < count:
            index = np.empty(count, dtype=np.int64)
        bad = False
        nknown = 0
        for j in range(count):
            o = (o + 3) & ~3
            if o + 4 > end:
                bad = True
                break
            n = _u32(buf, b + o)
            o += 4
            if n > end - o:
                bad = True
                break
            chars = n - 1 if n > 0 else 0
            k = _match_name(buf, b + o, chars, table, table_offsets)
            if k < 0:
                f |= F_UNKNOWN_NAME
            else:
                nknown += 1
            index[j] = k
            o += n
        if bad:
            flags[m] = F_MALFORMED
            continue
        if nknown == 0:
            f |= F_NO_KNOWN
        o = (o + 3) & ~3
        if o + 4 > end:
            flags[m] = F_MALFORMED
            continue
        npos = _u32(buf, b + o)
        o += 4
        if npos > 0:
            o = (o + 7) & ~7
        if npos > (end - o) // 8:
            flags[m] = F_MALFORMED
            continue
        pos0 = o
        o += 8 * npos
        # velocity and effort: only checked to lie inside the message
        for _ in range(2):
            o = (o + 3) & ~3
            if o + 4 > end:
                bad = True
                break
            nv = _u32(buf, b + o)
            o += 4
            if nv > 0:
                o = (o + 7) & ~7
            if nv > (end - o) // 8:
                bad = True
                break
            o += 8 * nv
        if bad:
            flags[m] = F_MALFORMED
            continue
        if npos != count:
            flags[m] = f | F_SIZE_MISMATCH
            continue
        for k in range(K):
            seen[k] = False
        for j in range(count):
            k = index[j]
            if k < 0:
                continue
            q = b + pos0 + 8 * j
            for t in range(8):
                scratch[t] = buf[q + t]
            v = as_f64[0]
            if seen[k]:
                # second occurrence of a known joint: the message is ambiguous
                f |= F_DUPLICATE
            seen[k] = True
            if not np.isfinite(v):
                f |= F_NONFINITE
            values[m, k] = v
        if (f & F_DUPLICATE) != 0:
            for k in range(K):
                values[m, k] = np.nan
        flags[m] = f


@njit(cache=True)
def decode_pose_stamped(buf, offsets, lengths, stamps, poses, flags):
    """
    Decode geometry_msgs/PoseStamped (or the pose of PoseWithCovarianceStamped).

    Fills ``stamps`` (M,) [ns], ``poses`` (M, 3) ``(x, y, yaw)`` [m, m, rad]
    (yaw of the quaternion about +Z) and ``flags`` (M,) (``F_MALFORMED``).
    """
    scratch = np.zeros(8, dtype=np.uint8)
    as_f64 = scratch.view(np.float64)
    vals = np.empty(7)
    for m in range(offsets.shape[0]):
        s = offsets[m]
        L = lengths[m]
        poses[m, 0] = poses[m, 1] = poses[m, 2] = np.nan
        stamps[m] = 0
        if L < 16 or buf[s + 1] != 1:
            flags[m] = F_MALFORMED
            continue
        b = s + 4
        end = L - 4
        sec = _u32(buf, b)
        if sec >= 2 ** 31:
            sec -= 2 ** 32
        stamps[m] = sec * 1_000_000_000 + _u32(buf, b + 4)
        o = 12 + _u32(buf, b + 8)
        o = (o + 7) & ~7
        if o < 12 or o + 56 > end:
            flags[m] = F_MALFORMED
            continue
        for j in range(7):
            q = b + o + 8 * j
            for t in range(8):
                scratch[t] = buf[q + t]
            vals[j] = as_f64[0]
        qx, qy, qz, qw = vals[3], vals[4], vals[5], vals[6]
        poses[m, 0] = vals[0]
        poses[m, 1] = vals[1]
        poses[m, 2] = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        flags[m] = 0


@njit(cache=True)
def joint_state_sizes(present, table_offsets, frame_len):
    """CDR size [bytes] of each JointState of :func:`encode_joint_states` (M,)."""
    M, K = present.shape
    out = np.empty(M, dtype=np.int64)
    for m in range(M):
        o = 8 + 4 + frame_len + 1
        o = (o + 3) & ~3
        o += 4
        count = 0
        for k in range(K):
            if present[m, k]:
                o = (o + 3) & ~3
                o += 4 + (table_offsets[k + 1] - table_offsets[k]) + 1
                count += 1
        o = (o + 3) & ~3
        o += 4
        if count > 0:
            o = (o + 7) & ~7
        o += 8 * count
        o = (o + 3) & ~3
        o += 8                               # empty velocity and effort
        out[m] = 4 + o
    return out


@njit(cache=True)
def encode_joint_states(out, offsets, stamps, values, present, table, table_offsets, frame):
    """
    Write sensor_msgs/JointState CDR: stamp, frame_id, present joints' names and positions.

    ``out`` (uint8) receives message m at ``offsets[m]`` (sizes from
    :func:`joint_state_sizes`); velocity and effort are empty.
    """
    M, K = present.shape
    scratch = np.zeros(8, dtype=np.uint8)
    as_f64 = scratch.view(np.float64)
    for m in range(M):
        s = offsets[m]
        out[s] = 0
        out[s + 1] = 1
        out[s + 2] = 0
        out[s + 3] = 0
        b = s + 4
        sec = stamps[m] // 1_000_000_000
        _put_u32(out, b, sec & 0xFFFFFFFF)
        _put_u32(out, b + 4, stamps[m] - sec * 1_000_000_000)
        o = 8
        _put_u32(out, b + o, frame.shape[0] + 1)
        o += 4
        for j in range(frame.shape[0]):
            out[b + o + j] = frame[j]
        o += frame.shape[0]
        out[b + o] = 0
        o += 1
        count = 0
        for k in range(K):
            if present[m, k]:
                count += 1
        while o & 3:
            out[b + o] = 0
            o += 1
        _put_u32(out, b + o, count)
        o += 4
        for k in range(K):
            if not present[m, k]:
                continue
            while o & 3:
                out[b + o] = 0
                o += 1
            a = table_offsets[k]
            n = table_offsets[k + 1] - a
            _put_u32(out, b + o, n + 1)
            o += 4
            for j in range(n):
                out[b + o + j] = table[a + j]
            o += n
            out[b + o] = 0
            o += 1
        while o & 3:
            out[b + o] = 0
            o += 1
        _put_u32(out, b + o, count)
        o += 4
        if count > 0:
            while o & 7:
                out[b + o] = 0
                o += 1
        for k in range(K):
            if not present[m, k]:
                continue
            as_f64[0] = values[m, k]
            for t in range(8):
                out[b + o + t] = scratch[t]
            o += 8
        while o & 3:
            out[b + o] = 0
            o += 1
        _put_u32(out, b + o, 0)
        _put_u32(out, b + o + 4, 0)


@njit(cache=True)
def write_message_records(out, start, order, channel, log_time, publish_time, data,
                          data_offsets, data_lengths, record_offsets):
    """
    Write MCAP Message records (sequence 0) of messages ``order`` into ``out`` from ``start``.

    ``record_offsets`` (len(order),) receives each record's offset in ``out``
    (in a chunk's buffer: what a MessageIndex stores).  Returns the end offset.
    """
    p = start
    for i in range(order.shape[0]):
        m = order[i]
        n = data_lengths[m]
        record_offsets[i] = p
        out[p] = OP_MESSAGE
        _put_u64(out, p + 1, 22 + n)
        _put_u16(out, p + 9, channel[m])
        _put_u32(out, p + 11, 0)
        _put_u64(out, p + 15, log_time[m])
        _put_u64(out, p + 23, publish_time[m])
        a = data_offsets[m]
        out[p + MESSAGE_HEADER:p + MESSAGE_HEADER + n] = data[a:a + n]
        p += MESSAGE_HEADER + n
    return p
