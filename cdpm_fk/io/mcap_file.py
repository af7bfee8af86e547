"""
MCAP files as rosbag2's storage plugin writes them, and a reader that survives truncation.

Writing (:func:`write_mcap`) follows rosbag2's defaults (Jazzy): profile
``ros2``, chunks of 768 KiB without compression and without chunk CRC, a
channel's Schema (once per type) and Channel records in the chunk just before
its first message (as mcap's C++ writer does), a MessageIndex per channel after
each chunk, a ``rosbag2`` Metadata record holding ``ROS_DISTRO``,
and a summary that repeats schemas and channels and holds the Statistics, the
chunk and metadata indexes, summary offsets and the summary CRC.  Each channel
carries ``offered_qos_profiles`` and ``topic_type_hash`` in its metadata;
Message records have sequence 0 and ``publish_time = log_time`` unless given.
The small records are serialised with the ``mcap`` library's record classes;
the message records (the bulk) by a compiled kernel (:mod:`._kernels`).

Reading (:func:`scan_mcap`) walks the records from the file's start (not
the summary), so a file cut anywhere, even inside a chunk, yields every whole
message before the cut, and says where it was cut.
"""

from dataclasses import dataclass, field
from io import BytesIO
import struct
import zlib

import numpy as np

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

from . import _kernels as K

__all__ = ['MAGIC', 'ChannelSpec', 'McapWriter', 'write_mcap', 'McapContents', 'scan_mcap',
           'ROSBAG2_CHUNK_SIZE']

MAGIC = b'\x89MCAP0\r\n'
#: mcap's C++ writer's default chunk size, which rosbag2 keeps.
ROSBAG2_CHUNK_SIZE = 768 * 1024
_COMPRESSIONS = ('', 'zstd', 'lz4')


@dataclass(frozen=True)
class ChannelSpec:
    """
    One topic of a bag.

    Parameters
    ----------
    topic : str
        Fully qualified topic name (``/cable_lengths``).
    type_name : str
        ``pkg/msg/Type``.
    schema_text : str
        The ``ros2msg`` schema text (:func:`cdpm_fk.io.msgdefs.full_text`).
    qos_yaml : str
        ``offered_qos_profiles`` as YAML text.
    type_hash : str
        ``RIHS01_...``.

    """

    topic: str
    type_name: str
    schema_text: str
    qos_yaml: str
    type_hash: str


def _record_bytes(record):
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _message_index(channel_id, log_times, offsets):
    pairs = np.empty(len(log_times), dtype=[('t', '<u8'), ('o', '<u8')])
    pairs['t'], pairs['o'] = log_times, offsets
    body = pairs.tobytes()
    return (struct.pack('<BQHI', Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id,
                        len(body)) + body)


def _compress(data, compression):
    if compression == 'zstd':
        import zstandard
        return zstandard.ZstdCompressor(level=1).compress(data)
    if compression == 'lz4':
        import lz4.frame
        return lz4.frame.compress(data)
    return data


class McapWriter:
    """
    Write an MCAP file of ``ros2`` profile incrementally, chunk by chunk.

    Messages given to :meth:`write` (in log-time order across calls) are kept
    until they fill a chunk, which is then written; :meth:`close` writes the
    last chunk, the Metadata record and the summary.  A process that dies
    before :meth:`close` leaves every full chunk readable (:func:`scan_mcap`).

    Parameters
    ----------
    path : path-like
    channels : sequence of ChannelSpec
        Channel ids are 1, 2, ... in this order; schema ids likewise per distinct
        type.  A channel's spec may be replaced (:meth:`set_channel`) until its
        first message is written.
    library, ros_distro : str
    chunk_size : int [bytes]
    compression : {'', 'zstd', 'lz4'}

    """

    def __init__(self, path, channels, *, library='cdpm_fk', ros_distro='jazzy',
                 chunk_size=ROSBAG2_CHUNK_SIZE, compression=''):
        if compression not in _COMPRESSIONS:
            raise ValueError(f'compression must be one of {_COMPRESSIONS}, '
                             f'got {compression!r}')
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.ros_distro = ros_distro
        self._specs = list(channels)
        self._schema_ids, self._schemas = {}, []
        for spec in self._specs:
            if spec.type_name not in self._schema_ids:
                self._schema_ids[spec.type_name] = len(self._schemas) + 1
                self._schemas.append(Schema(id=len(self._schemas) + 1, name=spec.type_name,
                                            encoding='ros2msg',
                                            data=spec.schema_text.encode()))
        self._written_channels = set()
        self._written_schemas = set()
        self.counts = np.zeros(len(self._specs), dtype=np.int64)
        self.t_start = self.t_end = None
        self._chunk_indexes = []
        self._pending = None
        self._fh = open(path, 'wb')
        self._fh.write(MAGIC)
        self._fh.write(_record_bytes(Header(profile='ros2', library=library)))

    def set_channel(self, index, spec):
        """Replace the spec of channel ``index`` (0-based) before its first message."""
        if index in self._written_channels:
            raise ValueError(f'channel {spec.topic!r} is already written')
        if spec.type_name != self._specs[index].type_name:
            raise ValueError(f'channel {spec.topic!r}: the type cannot change')
        self._specs[index] = spec

    def _channel_record(self, ci):
        spec = self._specs[ci]
        return Channel(id=ci + 1, topic=spec.topic, message_encoding='cdr',
                       schema_id=self._schema_ids[spec.type_name],
                       metadata={'offered_qos_profiles': spec.qos_yaml,
                                 'topic_type_hash': spec.type_hash})

    def write(self, channel, log_time, data, data_offsets, data_lengths, publish_time=None):
        """
        Add messages (0-based ``channel`` indices, log times [ns], serialised data).

        Arrays of shape (M,); message m is ``data[data_offsets[m]:][:data_lengths[m]]``.
        Full chunks are written at once; the rest waits for more or :meth:`close`.
        """
        channel = np.asarray(channel, dtype=np.int64)
        log_time = np.asarray(log_time, dtype=np.int64)
        publish_time = (log_time if publish_time is None
                        else np.asarray(publish_time, dtype=np.int64))
        if len(channel) == 0:
            return
        if log_time.min() < 0 or publish_time.min() < 0:
            raise ValueError('message times must be >= 0 ns')
        batch = (channel, log_time, publish_time, np.ascontiguousarray(data, dtype=np.uint8),
                 np.asarray(data_offsets, dtype=np.int64),
                 np.asarray(data_lengths, dtype=np.int64))
        if self._pending is not None:
            old = self._pending
            shift = len(old[3])
            batch = (np.concatenate([old[0], batch[0]]), np.concatenate([old[1], batch[1]]),
                     np.concatenate([old[2], batch[2]]), np.concatenate([old[3], batch[3]]),
                     np.concatenate([old[4], batch[4] + shift]),
                     np.concatenate([old[5], batch[5]]))
        self._pending = batch
        self._emit(final=False)

    def _emit(self, final):
        if self._pending is None:
            return
        channel, log_time, publish_time, data, data_offsets, data_lengths = self._pending
        M = len(channel)
        ids = channel + 1                               # MCAP channel ids
        cum = np.cumsum(K.MESSAGE_HEADER + data_lengths)
        # as mcap's C++ writer in rosbag2: a channel's Schema (once) and Channel records
        # go into the data just before the channel's first message
        inserts = {}
        for ci in range(len(self._specs)):
            if ci in self._written_channels:
                continue
            hit = np.flatnonzero(channel == ci)
            if len(hit):
                inserts[int(hit[0])] = ci
        i = 0
        while i < M:
            base = cum[i - 1] if i else 0
            # messages are added until the chunk holds at least chunk_size bytes
            j = int(np.searchsorted(cum, base + max(self.chunk_size, 1), side='left'))
            if j >= M and not final:
                break                                   # not full: wait for more
            i1 = min(j, M - 1) + 1
            sel = np.arange(i, i1)
            here = sorted(p for p in inserts if i <= p < i1)
            extras = {}
            for p in here:
                ci = inserts[p]
                rec = self._channel_record(ci)
                extra = b''
                if rec.schema_id not in self._written_schemas:
                    self._written_schemas.add(rec.schema_id)
                    extra = _record_bytes(self._schemas[rec.schema_id - 1])
                extras[p] = extra + _record_bytes(rec)
                self._written_channels.add(ci)
            buf = np.empty(sum(len(e) for e in extras.values()) + int(cum[i1 - 1] - base),
                           dtype=np.uint8)
            rec_off = np.empty(len(sel), dtype=np.int64)
            pos, start = 0, i
            for p in here + [i1]:
                seg = slice(start - i, p - i)
                pos = K.write_message_records(buf, pos, sel[seg], ids, log_time, publish_time,
                                              data, data_offsets, data_lengths, rec_off[seg])
                if p < i1:
                    extra = np.frombuffer(extras[p], dtype=np.uint8)
                    buf[pos:pos + len(extra)] = extra
                    pos += len(extra)
                start = p
            self._write_chunk(buf, ids[sel], log_time[sel], rec_off)
            self.counts += np.bincount(channel[sel], minlength=len(self._specs))
            i = i1
        if i >= M:
            self._pending = None
        else:                                            # keep the rest, rebased
            keep = slice(i, M)
            a = int(data_offsets[i:].min())
            self._pending = (channel[keep], log_time[keep], publish_time[keep], data[a:],
                             data_offsets[keep] - a, data_lengths[keep])

    def _write_chunk(self, buf, chan_ids, t, rec_off):
        fh = self._fh
        compression = self.compression
        stored = buf if compression == '' else _compress(buf.tobytes(), compression)
        t_lo, t_hi = int(t.min()), int(t.max())
        self.t_start = t_lo if self.t_start is None else min(self.t_start, t_lo)
        self.t_end = t_hi if self.t_end is None else max(self.t_end, t_hi)
        chunk_start = fh.tell()
        # the Chunk record (mcap.records.Chunk's layout) written without copying the data
        comp = compression.encode()
        head_fields = struct.pack('<QQQII', t_lo, t_hi, len(buf), 0, len(comp)) + comp
        body_length = len(head_fields) + 8 + len(stored)
        fh.write(struct.pack('<BQ', Opcode.CHUNK, body_length) + head_fields
                 + struct.pack('<Q', len(stored)))
        fh.write(stored)
        index_start = fh.tell()
        offsets = {}
        parts = []
        pos = index_start
        for cid in sorted(set(chan_ids.tolist())):
            hit = chan_ids == cid
            rec = _message_index(cid, t[hit], rec_off[hit])
            offsets[cid] = pos
            pos += len(rec)
            parts.append(rec)
        fh.write(b''.join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t_lo, message_end_time=t_hi, chunk_start_offset=chunk_start,
            chunk_length=9 + body_length, message_index_offsets=offsets,
            message_index_length=pos - index_start, compression=compression,
            compressed_size=len(stored), uncompressed_size=len(buf)))

    def flush(self):
        """Write the file's buffered bytes to the OS (full chunks only)."""
        self._fh.flush()

    def close(self):
        """
        Write the last chunk, the metadata record and the summary; close the file.

        Returns
        -------
        dict
            ``channel_message_counts`` (list per channel), ``message_count``,
            ``message_start_time``, ``message_end_time`` [ns] (0 without messages).

        """
        self._emit(final=True)
        fh = self._fh
        meta_start = fh.tell()
        meta = _record_bytes(Metadata(name='rosbag2', metadata={'ROS_DISTRO': self.ros_distro}))
        fh.write(meta)
        fh.write(_record_bytes(DataEnd(data_section_crc=0)))
        M = int(self.counts.sum())
        t_start = self.t_start or 0
        t_end = self.t_end or 0
        chan_records = [self._channel_record(ci) for ci in range(len(self._specs))]
        stats = Statistics(
            message_count=M, schema_count=len(self._schemas), channel_count=len(chan_records),
            attachment_count=0, metadata_count=1, chunk_count=len(self._chunk_indexes),
            message_start_time=t_start, message_end_time=t_end,
            channel_message_counts={ci + 1: int(c) for ci, c in enumerate(self.counts) if c})
        summary_start = fh.tell()
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, chan_records),
                  (Opcode.STATISTICS, [stats]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.METADATA_INDEX, [MetadataIndex(offset=meta_start, length=len(meta),
                                                         name='rosbag2')])]
        summary = b''
        summary_offsets = []
        for opcode, records in groups:
            if not records:
                continue
            body = b''.join(_record_bytes(r) for r in records)
            summary_offsets.append(SummaryOffset(group_opcode=opcode,
                                                 group_start=summary_start + len(summary),
                                                 group_length=len(body)))
            summary += body
        offsets_start = summary_start + len(summary)
        summary += b''.join(_record_bytes(r) for r in summary_offsets)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 20, summary_start, offsets_start),
                         crc)
        fh.write(summary)
        fh.write(_record_bytes(Footer(summary_start=summary_start,
                                      summary_offset_start=offsets_start, summary_crc=crc)))
        fh.write(MAGIC)
        fh.close()
        return {'channel_message_counts': [int(c) for c in self.counts], 'message_count': M,
                'message_start_time': t_start, 'message_end_time': t_end}


def write_mcap(path, *, channels, channel, log_time, data, data_offsets, data_lengths,
               publish_time=None, library='cdpm_fk', ros_distro='jazzy',
               chunk_size=ROSBAG2_CHUNK_SIZE, compression=''):
    """
    Write an MCAP file of ``ros2`` profile from all its messages at once.

    Parameters
    ----------
    path : path-like
    channels : sequence of ChannelSpec
    channel : ndarray of int, shape (M,)
        Index into ``channels`` of each message.
    log_time : ndarray of int64, shape (M,) [ns]
        Receive time of each message (the bag's time axis); the messages are
        written in log-time order (stable).
    data : ndarray of uint8
        Serialised messages, message m at ``data[data_offsets[m]:][:data_lengths[m]]``.
    publish_time : ndarray of int64, shape (M,) [ns], optional
        Default ``log_time`` (as rosbag2 Jazzy writes it).
    compression : {'', 'zstd', 'lz4'}
        Chunk compression; rosbag2's default is none.

    Returns
    -------
    dict
        See :meth:`McapWriter.close`.

    """
    log_time = np.asarray(log_time, dtype=np.int64)
    publish_time = log_time if publish_time is None else np.asarray(publish_time, np.int64)
    order = np.argsort(log_time, kind='stable')
    if len(order) and np.all(order[1:] > order[:-1]):
        order = None                                    # already in time order
    pick = (lambda a: a) if order is None else (lambda a: np.asarray(a)[order])
    writer = McapWriter(path, channels, library=library, ros_distro=ros_distro,
                        chunk_size=chunk_size, compression=compression)
    try:
        writer.write(pick(channel), pick(log_time), data, pick(data_offsets),
                     pick(data_lengths), publish_time=pick(publish_time))
    except BaseException:
        writer._fh.close()
        raise
    return writer.close()


# ----------------------------------------------------------------------- reading
@dataclass
class McapContents:
    """
    What :func:`scan_mcap` found.

    Attributes
    ----------
    buffer : ndarray of uint8
        The file (and after it any decompressed chunks); message data lives here.
    schemas : dict int -> mcap.records.Schema
    channels : dict int -> mcap.records.Channel
    channel, log_time, data_offsets, data_lengths : ndarray of int64, shape (M,)
        Every whole Message record in file order.
    profile, library : str
        From the Header record.
    truncated : str or None
        Where and how the file was found cut (None when it ends with a footer).
    bytes_read, file_size : int

    """

    buffer: np.ndarray
    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    channel: np.ndarray = None
    log_time: np.ndarray = None
    data_offsets: np.ndarray = None
    data_lengths: np.ndarray = None
    profile: str = ''
    library: str = ''
    truncated: str = None
    bytes_read: int = 0
    file_size: int = 0


def _scan(buf, start, end):
    cap = max((end - start) // K.MESSAGE_HEADER + 1, 1)
    messages = np.empty((cap, 4), dtype=np.int64)
    others = np.empty((max((end - start) // 9 + 1, 1), 3), dtype=np.int64)
    nm, no, stop = K.scan_records(buf, start, end, messages, others)
    return messages[:nm], others[:no], int(stop)


def _content(buf, offset, length):
    return ReadDataStream(BytesIO(buf[offset:offset + length].tobytes()))


def _chunk_header(buf, c, available):
    """Chunk fields: (compression, records_start, records_length, uncompressed_size)."""
    if available < 8 * 3 + 4 + 4:
        return None
    raw = buf[c:c + min(available, 4096)].tobytes()
    n = struct.unpack_from('<I', raw, 28)[0]
    if 32 + n + 8 > len(raw):
        return None
    compression = raw[32:32 + n].decode(errors='replace')
    records_length = struct.unpack_from('<Q', raw, 32 + n)[0]
    size = struct.unpack_from('<Q', raw, 16)[0]
    return compression, c + 32 + n + 8, records_length, size


def _decompress(data, compression, size, partial):
    if compression == '':
        return data
    if compression == 'zstd':
        import zstandard
        if partial:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == 'lz4':
        import lz4.frame
        if partial:
            return lz4.frame.LZ4FrameDecompressor().decompress(data)
        return lz4.frame.decompress(data)
    raise ValueError(f'unsupported chunk compression {compression!r}')


def _schemas_channels(buf, others, out):
    for op, c, length in others.tolist():
        if op == Opcode.SCHEMA:
            s = Schema.read(_content(buf, c, length))
            out.schemas.setdefault(s.id, s)
        elif op == Opcode.CHANNEL:
            ch = Channel.read(_content(buf, c, length))
            out.channels.setdefault(ch.id, ch)


def scan_mcap(path):
    """
    Read every record of an MCAP file from its start, keeping what precedes a cut.

    Raises
    ------
    ValueError
        When the file is not MCAP (bad magic) or a chunk cannot be decompressed;
        the message names the file.  A truncated file is not an error:
        :attr:`McapContents.truncated` says where it ends.

    """
    buf = np.fromfile(path, dtype=np.uint8)
    size = len(buf)
    if size < 8 or buf[:8].tobytes() != MAGIC:
        raise ValueError(f'{path}: not an MCAP file (no MCAP magic at its start)')
    whole = size >= 16 and buf[-8:].tobytes() == MAGIC
    end = size - 8 if whole else size
    msgs, others, stop = _scan(buf, 8, end)
    out = McapContents(buffer=buf, file_size=size)
    parts = [msgs]
    extra = []                       # decompressed chunk buffers, placed after the file
    extra_size = 0
    seen_footer = False
    cut = None
    # a record the scan stopped at: a cut inside it (most often a chunk)
    if stop < end:
        cut = stop
    for op, c, length in others.tolist() + ([[int(buf[cut]), cut + 9, None]]
                                            if cut is not None and cut + 9 <= size else []):
        partial = length is None
        if partial:
            length = size - c
        if op == Opcode.HEADER and not partial:
            h = Header.read(_content(buf, c, length))
            out.profile, out.library = h.profile, h.library
        elif op == Opcode.SCHEMA and not partial:
            s = Schema.read(_content(buf, c, length))
            out.schemas.setdefault(s.id, s)
        elif op == Opcode.CHANNEL and not partial:
            ch = Channel.read(_content(buf, c, length))
            out.channels.setdefault(ch.id, ch)
        elif op == Opcode.FOOTER:
            seen_footer = True
        elif op == Opcode.CHUNK:
            head = _chunk_header(buf, c, length)
            if head is None:
                continue
            compression, r0, rlen, usize = head
            avail = min(rlen, c + length - r0)
            if avail < rlen:
                partial = True
            if compression == '':
                m2, o2, _ = _scan(buf, r0, r0 + avail)
                _schemas_channels(buf, o2, out)
            else:
                raw = buf[r0:r0 + avail].tobytes()
                try:
                    plain = _decompress(raw, compression, usize, partial)
                except Exception as exc:     # corrupt compressed data
                    if not partial:
                        raise ValueError(f'{path}: chunk at byte {c - 9}: cannot decompress '
                                         f'{compression!r} data ({exc})') from None
                    plain = b''
                arr = np.frombuffer(plain, dtype=np.uint8)
                m2, o2, _ = _scan(arr, 0, len(arr))
                _schemas_channels(arr, o2, out)
                m2[:, 2] += size + extra_size
                extra.append(arr)
                extra_size += len(arr)
            parts.append(m2)
    if extra:
        out.buffer = np.concatenate([buf] + extra)
    allm = np.concatenate(parts) if parts else np.empty((0, 4), np.int64)
    out.channel, out.log_time = allm[:, 0].copy(), allm[:, 1].copy()
    out.data_offsets, out.data_lengths = allm[:, 2].copy(), allm[:, 3].copy()
    out.bytes_read = stop + (8 if whole and stop == end else 0)
    if cut is not None:
        out.truncated = (f'the file ends inside a record at byte {cut} of {size} '
                         '(cut short: an interrupted recording or a partial copy)')
    elif not seen_footer:
        out.truncated = f'the file has no footer ({size} bytes: cut short after a record)'
    return out
