"""One pass over a bag's MCAP files: chunks split into records, messages to their decoders.

The file framing (magic, top-level records, the size limit) is mcap's ``StreamReader``, through
:func:`cartpend_ros.thirdparty.mcap_records`. The records inside each chunk are split here:
mcap's ``breakup_chunk`` builds a Python object per message, about 2 µs each, where this loop
only steps from record to record and numpy reads the opcodes, lengths and channel ids of a
whole chunk at once. The summary is not read (the channels are in the chunks), so a bag whose
recorder died is read up to its last complete chunk: see :attr:`Scan.truncated`.
"""

from __future__ import annotations

import re
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.analysis.bag.cdr import JOINT_STATE, JointStateDecoder
from cartpend_ros.analysis.bag.locate import custom_data, safe_yaml
from cartpend_ros.analysis.bag.sources import DECODED_TOPICS, EXPERIMENT_TOPIC
from cartpend_ros.core.errors import BagError

I64 = NDArray[np.int64]

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_U64 = struct.Struct('<Q')
_MESSAGE_HEAD = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64


@dataclass
class Scan:
    """What one pass over the MCAP file(s) of a bag collected."""

    typestore: Any  # rosbags typestore, for the messages decoded one by one
    experiment_raw: bytes | None = None  # the first /experiment message (CDR)
    channel_topics: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic -> type
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic
    decoders: dict[str, JointStateDecoder] = field(default_factory=dict)
    bad_topics: dict[str, str] = field(default_factory=dict)  # topic -> why it is ignored
    custom_data: dict[str, str] = field(default_factory=dict)  # from the rosbag2 record
    n_messages: int = 0
    last_time_ns: int = 0  # latest log time of the messages read
    chunks: int = 0  # complete chunks read
    truncated: str = ''  # why the reading stopped early, '' if the file is complete


class CorruptError(Exception):
    """The data section is damaged from here on."""


class FileScan:
    """One MCAP file: channels and schemas by id, messages handed to the topic decoders."""

    def __init__(self, scan: Scan, path: Path) -> None:
        self.scan = scan
        self.path = path
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, int, str]] = {}  # id -> topic, schema id, encoding

    def channel(self, rec: Any) -> None:
        """An mcap ``Channel`` record."""
        self.channels[rec.id] = (rec.topic, rec.schema_id, rec.message_encoding)
        self.scan.channel_topics.setdefault(rec.topic, (self.schemas.get(rec.schema_id, ''),
                                                        rec.message_encoding))

    def messages(self, data: bytes, channel_id: int, starts: I64, sizes: I64) -> None:
        """Messages of one channel at ``starts`` (payload offsets) in ``data``."""
        scan = self.scan
        info = self.channels.get(channel_id)
        if info is None:
            scan.bad_topics.setdefault(f'channel {channel_id}',
                                       'messages on a channel that was never declared')
            return
        topic, schema_id, encoding = info
        scan.counts[topic] = scan.counts.get(topic, 0) + len(starts)
        scan.n_messages += len(starts)
        if topic == EXPERIMENT_TOPIC:
            if scan.experiment_raw is None:
                s = int(starts[0])
                scan.experiment_raw = data[s:s + int(sizes[0])]
            return
        if topic not in DECODED_TOPICS or topic in scan.bad_topics:
            return
        values, counts = np.unique(sizes, return_counts=True)
        dec = scan.decoders.get(topic)
        if dec is None:
            from rosbags.serde import SerdeError

            schema = self.schemas.get(schema_id, '')
            if encoding != 'cdr' or schema != JOINT_STATE:
                scan.bad_topics[topic] = (f'type {schema or "?"} ({encoding}), expected '
                                          f'{JOINT_STATE} (cdr)')
                return
            # the template: the first message of the most common size (a stray first
            # message of another layout would send every other one down the slow path)
            common = int(values[np.argmax(counts)])
            s = int(starts[np.flatnonzero(sizes == common)[0]])
            try:
                dec = JointStateDecoder(topic, data[s:s + common], scan.typestore)
            except SerdeError as exc:
                scan.bad_topics[topic] = f'its first message cannot be decoded ({exc})'
                return
            scan.decoders[topic] = dec
        if len(values) == 1:
            dec.add(data, starts, int(values[0]))
        else:
            for size in values.tolist():
                dec.add(data, starts[sizes == size], int(size))

    def chunk_records(self, data: bytes) -> None:
        """Split the records of one (uncompressed) chunk; messages grouped by channel.

        Raises
        ------
        CorruptError
            A record runs past the end of the chunk, or a message record is too short.
        """
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        unpack = _U64.unpack_from
        end = len(data)
        offsets: list[int] = []
        append = offsets.append
        pos = 0
        try:
            while pos < end:
                append(pos)
                pos += 9 + unpack(data, pos + 1)[0]
        except struct.error:
            raise CorruptError('a record header runs past the end of its chunk') from None
        if pos != end:
            raise CorruptError('a record runs past the end of its chunk')
        if not offsets:
            return
        buf = np.frombuffer(data, dtype=np.uint8)
        offs = np.asarray(offsets, dtype=np.int64)
        ops = buf[offs]
        lengths = buf[offs[:, None] + np.arange(1, 9)].view('<u8')[:, 0].astype(np.int64)
        is_msg = ops == _OP_MESSAGE
        for i in np.flatnonzero(~is_msg).tolist():  # schemas and channels, before messages
            body = offsets[i] + 9
            stream = ReadDataStream(BytesIO(data[body:body + int(lengths[i])]))
            if ops[i] == _OP_CHANNEL:
                self.channel(Channel.read(stream))
            elif ops[i] == _OP_SCHEMA:
                rec = Schema.read(stream)
                self.schemas[rec.id] = rec.name
        if not is_msg.any():
            return
        m_offs, m_len = offs[is_msg], lengths[is_msg]
        if (m_len < _MESSAGE_HEAD).any():
            raise CorruptError('a message record is too short')
        ch = buf[m_offs[:, None] + np.array([9, 10])].view('<u2')[:, 0]
        starts, sizes = m_offs + 9 + _MESSAGE_HEAD, m_len - _MESSAGE_HEAD
        for c in np.unique(ch).tolist():
            sel = ch == c
            self.messages(data, int(c), starts[sel], sizes[sel])


def decompress(chunk: Any, where: str = 'bag') -> bytes:
    """The records of an mcap ``Chunk``, uncompressed (``zstd``, ``lz4`` or none), checked.

    ``zstandard`` and ``lz4.frame`` are called directly: mcap's ``get_chunk_data_stream``
    wraps the result in a stream, and the bytes are what is needed. The declared size is
    bounded (``CARTPEND_MAX_CHUNK_BYTES``) before anything is allocated, and no decompressor
    is allowed more output than the chunk declares.

    Raises
    ------
    BagError
        The chunk declares more than ``CARTPEND_MAX_CHUNK_BYTES`` uncompressed (``where``
        starts the message).
    CorruptError
        Unknown compression, its package missing, data that does not decompress, or a size or
        CRC that does not match the chunk's.
    """
    from cartpend_ros.experiment.limits import CHUNK_BYTES

    comp = chunk.compression
    size = int(chunk.uncompressed_size)
    if size > CHUNK_BYTES.value:
        raise BagError(f'{where}: {CHUNK_BYTES.exceeded("a chunk (uncompressed)", size)}')
    try:
        if comp == '':
            data: bytes = chunk.data
        elif comp == 'zstd':
            import zstandard

            try:
                declared = zstandard.frame_content_size(chunk.data)
                if declared > size:  # -1: not in the frame header
                    raise ValueError(f'its frame declares {declared} bytes, the chunk {size}')
                data = zstandard.ZstdDecompressor().decompress(chunk.data,
                                                               max_output_size=size)
            except zstandard.ZstdError as exc:
                raise ValueError(str(exc)) from None
        elif comp == 'lz4':
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size)
        else:
            msg = f'unsupported chunk compression {comp!r}'
            raise CorruptError(msg)
    except ImportError as exc:
        msg = f'chunk compression {comp!r} needs the {exc.name} package'
        raise CorruptError(msg) from None
    except (RuntimeError, ValueError) as exc:  # zstd (above), lz4: RuntimeError
        msg = f'a {comp} chunk cannot be decompressed ({exc})'
        raise CorruptError(msg) from None
    if len(data) != size:
        raise CorruptError('a chunk is shorter than its declared size')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CorruptError('a chunk fails its CRC')
    return data


def _claimed_length(exc: Exception) -> int:
    """The length a record claimed, from mcap's RecordLengthLimitExceeded message (it keeps
    no attribute); 0 if the message has none (then it is read as a truncation)."""
    m = re.search(r'has length (\d+)', str(exc))
    return int(m.group(1)) if m else 0


def scan_file(scan: Scan, path: Path) -> None:
    """Read one MCAP file's data section into ``scan``.

    The first record cut short, or one that fails its size or CRC check, ends the reading;
    :attr:`Scan.truncated` then says where.

    Raises
    ------
    BagError
        The file cannot be opened, is not MCAP, or its header is corrupt.
    """
    import yaml
    from mcap.exceptions import (
        EndOfFile,
        InvalidMagic,
        McapError,
        RecordLengthLimitExceeded,
    )
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema

    from cartpend_ros.experiment.limits import CHUNK_BYTES
    from cartpend_ros.thirdparty import mcap_records

    fs = FileScan(scan, path)
    record_limit = CHUNK_BYTES.value
    try:
        size = path.stat().st_size
        f = path.open('rb')
    except OSError as exc:
        msg = f'bag {path}: cannot read: {exc.strerror or exc}'
        raise BagError(msg) from None
    seen_header = data_end = footer = False
    with f:
        try:
            for rec in mcap_records(f, record_size_limit=max(min(size, record_limit), 1)):
                if not seen_header:
                    if not isinstance(rec, Header):
                        msg = (f'bag {path}: corrupt MCAP header (the first record is a '
                               f'{type(rec).__name__})')
                        raise BagError(msg)
                    seen_header = True
                elif isinstance(rec, Chunk):
                    fs.chunk_records(decompress(rec, f'bag {path}'))
                    scan.chunks += 1
                    scan.last_time_ns = max(scan.last_time_ns, rec.message_end_time)
                elif isinstance(rec, Message):
                    fs.messages(rec.data, rec.channel_id, np.zeros(1, dtype=np.int64),
                                np.full(1, len(rec.data), dtype=np.int64))
                    scan.last_time_ns = max(scan.last_time_ns, rec.log_time)
                elif isinstance(rec, Channel):
                    fs.channel(rec)
                elif isinstance(rec, Schema):
                    fs.schemas[rec.id] = rec.name
                elif isinstance(rec, Metadata) and rec.name == 'rosbag2':
                    scan.custom_data.update(custom_data(safe_yaml(
                        rec.metadata.get('serialized_metadata', ''),
                        f'bag {path}: its rosbag2 metadata record') or {}))
                elif isinstance(rec, DataEnd):
                    data_end = True
                elif isinstance(rec, Footer):
                    footer = True
        except InvalidMagic:
            if not seen_header:
                msg = f'bag {path}: not an MCAP file (bad magic)'
                raise BagError(msg) from None
            scan.truncated = 'its closing magic is damaged'
        except (McapError, CorruptError, struct.error, UnicodeDecodeError, yaml.YAMLError,
                OSError) as exc:
            if not seen_header:
                if size < 8 + 9 + 4:  # magic, a record header, an empty Header record
                    msg = f'bag {path}: not an MCAP file ({size} bytes)'
                else:
                    msg = f'bag {path}: corrupt MCAP header ({type(exc).__name__}: {exc})'
                raise BagError(msg.replace(': )', ')')) from None
            if isinstance(exc, RecordLengthLimitExceeded) and size > record_limit \
                    and _claimed_length(exc) <= size:
                what = 'a record'
                raise BagError(f'bag {path}: '
                               f'{CHUNK_BYTES.exceeded(what, _claimed_length(exc))}') from None
            # below the limit, the file's size is the limit: a longer record is one the file
            # cuts short
            ended = isinstance(exc, (EndOfFile, struct.error, RecordLengthLimitExceeded))
            scan.truncated = (
                ('it ends in its summary' if footer or data_end else
                 'it ends after its last complete chunk' if scan.chunks else
                 'it ends before its first complete chunk') if ended else
                f'{exc}' if isinstance(exc, CorruptError) else f'{type(exc).__name__}: {exc}')
    if not footer and not scan.truncated:
        scan.truncated = 'it ends before its footer'
