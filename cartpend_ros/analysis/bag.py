"""A recorder bag (rosbag2, MCAP storage) read back into the run table (interfaces.md).

:func:`read_bag` returns a :class:`BagData`: the experiment from the bag's own ``/experiment``
message and the run table, one row per control step k, aligned by header stamp
(t_k = k dt_ns, integer nanoseconds). :func:`analyze_bag` is ``cartpend analyze BAG``.

Columns (in the order of :func:`cartpend_ros.core.loop.table_columns`), and their sources:

==========================================  =================================================
t                                           k dt_ns / 1e9, from the integer stamp
x, theta, x_dot, theta_dot                  ``/joint_states`` position, velocity
x_ref, theta_ref, x_dot_ref, theta_dot_ref  ``/reference`` position, velocity
reference_input                             ``/reference`` effort[0]
effort_cmd                                  ``/effort_cmd`` effort[0] (no attacker: = effort)
effort                                      ``/effort`` effort[0]
attack, attack_active                       ``/attack/signal`` [sigma, active] (no attacker: 0)
sliding_surface, w_hat_i, delta_r_hat,      ``/ismc/state`` by label (S, w_hat_i, ...)
lambda_min_M, tau_1, tau_2, tau_3
latency, late, missing (realtime only)      ``/plant/status`` (see :func:`_realtime_columns`)
==========================================  =================================================

A step without a message on some topic gets NaN in that topic's cells and a warning that says
how many. A bag whose recorder died (no MCAP summary, no ``metadata.yaml``) is salvaged up to
its last complete chunk, with a warning.

Speed: the MCAP framing is read with ``mcap``'s :class:`~mcap.stream_reader.StreamReader`
(``emit_chunks=True``); the records inside each chunk are split here, and the JointStates of a
topic, which all share one CDR layout, are decoded together with one structured numpy dtype,
the layout checked against ``rosbags``' deserializer on the topic's first message. A message
that does not match the layout byte for byte (outside its stamp and values) goes through
``rosbags``. docs/bag_reading.md explains why, with the figures of bench/bench_bag.py.
"""

from __future__ import annotations

import functools
import math
import struct
import sys
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cartpend_ros.core.errors import BagError, ConfigError

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

EXPERIMENT_TOPIC = '/experiment'
JOINT_STATE = 'sensor_msgs/msg/JointState'
STRING = 'std_msgs/msg/String'
FIELDS = ('position', 'velocity', 'effort')
CART, PENDULUM = 'cart_slider', 'pendulum_joint'

# Run-table column -> (topic, JointState field, name or label). The names are looked up in
# each message's ``name`` list (a message without names: CART = index 0, PENDULUM = 1).
_SOURCES: dict[str, tuple[str, str, str]] = {
    'x': ('/joint_states', 'position', CART),
    'theta': ('/joint_states', 'position', PENDULUM),
    'x_dot': ('/joint_states', 'velocity', CART),
    'theta_dot': ('/joint_states', 'velocity', PENDULUM),
    'x_ref': ('/reference', 'position', CART),
    'theta_ref': ('/reference', 'position', PENDULUM),
    'x_dot_ref': ('/reference', 'velocity', CART),
    'theta_dot_ref': ('/reference', 'velocity', PENDULUM),
    'reference_input': ('/reference', 'effort', CART),
    'effort_cmd': ('/effort_cmd', 'effort', CART),
    'effort': ('/effort', 'effort', CART),
    'attack': ('/attack/signal', 'position', 'sigma'),
    'attack_active': ('/attack/signal', 'position', 'active'),
    'sliding_surface': ('/ismc/state', 'position', 'S'),
    'delta_r_hat': ('/ismc/state', 'position', 'delta_r_hat'),
    'lambda_min_M': ('/ismc/state', 'position', 'lambda_min_M'),
    'tau_1': ('/ismc/state', 'position', 'tau_1'),
    'tau_2': ('/ismc/state', 'position', 'tau_2'),
    'tau_3': ('/ismc/state', 'position', 'tau_3'),
}
_INDEX = {CART: 0, PENDULUM: 1}
STATUS = '/plant/status'
# Topics of the table (one message per step); /clock carries nothing the table needs.
TABLE_TOPICS = ('/joint_states', '/reference', '/effort_cmd', '/effort', '/attack/signal',
                '/ismc/state')
DECODED_TOPICS = (*TABLE_TOPICS, STATUS)
REALTIME_COLUMNS = ('latency', 'late', 'missing')

_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x03, 0x04, 0x05
_U64 = struct.Struct('<Q')
_U32 = struct.Struct('<I')
_MESSAGE_HEAD = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64
_CDR_LE = b'\x00\x01'


@dataclass
class BagData:
    """What :func:`read_bag` found in a bag.

    Attributes
    ----------
    experiment : the resolved experiment of the run, from the bag's ``/experiment`` message.
    columns : run-table column -> float64 array (rows,), in the order of
        ``core.loop.table_columns(n)``, then ``latency``, ``late``, ``missing`` for realtime.
    warnings : one line each: missing steps, salvage, inconsistencies.
    n_messages : messages read, on every topic.
    salvaged : the bag was not closed (truncated MCAP); read up to its last complete chunk.
    path : the bag: its directory (also when one of its ``.mcap`` files was given), or a
        ``.mcap`` file that is not part of a rosbag2 directory.
    """

    experiment: Experiment
    columns: dict[str, F64] = field(repr=False)
    warnings: list[str] = field(default_factory=list)
    n_messages: int = 0
    salvaged: bool = False
    path: Path = field(default_factory=Path)

    @property
    def n_rows(self) -> int:
        """Number of table rows (control steps)."""
        return len(self.columns['t']) if 't' in self.columns else 0


# -- CDR layout of a JointState --------------------------------------------------------------
@dataclass(frozen=True)
class _Layout:
    """Byte layout of one little-endian CDR JointState (offsets from the payload start)."""

    size: int
    names: tuple[str, ...]
    arrays: dict[str, tuple[int, int]]  # field -> (offset of the first double, count)


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) & -n


def joint_state_layout(data: bytes | memoryview) -> _Layout | None:
    """The layout of a CDR ``sensor_msgs/JointState``, or None if it is not little-endian CDR.

    XCDR1 rules, as rclpy (Fast CDR) writes them and rosbags reads them: alignment relative to
    the end of the 4-byte encapsulation header; a string is a uint32 length (with the NUL) and
    its bytes; a sequence a uint32 count, then (when not empty) its elements at their own
    alignment (8 for float64).
    """
    if len(data) < 4 or bytes(data[:2]) != _CDR_LE:
        return None
    body = memoryview(data)[4:]
    try:
        pos = 8 + 4 + _U32.unpack_from(body, 8)[0]  # stamp, then frame_id
        pos = _align(pos, 4)
        count = _U32.unpack_from(body, pos)[0]
        pos += 4
        names = []
        for _ in range(count):
            pos = _align(pos, 4)
            n = _U32.unpack_from(body, pos)[0]
            if n < 1 or pos + 4 + n > len(body):
                return None
            names.append(bytes(body[pos + 4:pos + 3 + n]).decode())
            pos += 4 + n
        arrays = {}
        for f in FIELDS:
            pos = _align(pos, 4)
            m = _U32.unpack_from(body, pos)[0]
            pos += 4
            if m:
                pos = _align(pos, 8)
            arrays[f] = (pos + 4, m)
            pos += 8 * m
    except (struct.error, UnicodeDecodeError):
        return None
    if pos + 4 != len(data):
        return None
    return _Layout(len(data), tuple(names), arrays)


class _Decoder:
    """Decodes the JointStates of one topic into (stamps, cells) arrays.

    The first message fixes the layout; it is checked against rosbags' deserializer. Later
    messages of the same size are decoded in bulk through a structured dtype; the bytes outside
    the stamp and the doubles (encapsulation, frame_id, names, counts, padding) must equal the
    first message's, otherwise (and for every other size) the message goes through rosbags.
    """

    def __init__(self, topic: str, first: bytes, typestore: Any) -> None:
        self.topic = topic
        self.typestore = typestore
        self.layout = joint_state_layout(first)
        msg = typestore.deserialize_cdr(first, JOINT_STATE)
        self.names = tuple(msg.name)
        self.cells = [(f, i) for f in FIELDS for i in range(len(getattr(msg, f)))]
        if self.layout is not None and not self._layout_agrees(first, msg):
            self.layout = None
        self.stamps: list[I64] = []
        self.values: list[F64] = []
        self.slow = 0  # messages decoded one by one
        self.failed = 0  # of which could not be decoded
        if self.layout is not None:
            lay = self.layout
            offsets = [lay.arrays[f][0] + 8 * i for f, i in self.cells]
            self.dtype = np.dtype({
                'names': ['sec', 'nanosec', *(f'v{j}' for j in range(len(offsets)))],
                'formats': ['<i4', '<u4', *(['<f8'] * len(offsets))],
                'offsets': [4, 8, *offsets],
                'itemsize': lay.size,
            })
            mask = np.ones(lay.size, dtype=bool)
            mask[4:12] = False
            for off, m in lay.arrays.values():
                mask[off:off + 8 * m] = False
            self.fixed = np.flatnonzero(mask)
            self.template = np.frombuffer(first, dtype=np.uint8)[self.fixed].copy()

    def _layout_agrees(self, first: bytes, msg: Any) -> bool:
        lay = self.layout
        assert lay is not None
        if lay.names != self.names:
            return False
        for f in FIELDS:
            off, m = lay.arrays[f]
            ours = np.frombuffer(first, dtype='<f8', count=m, offset=off)
            if ours.tobytes() != np.asarray(getattr(msg, f), dtype='<f8').tobytes():
                return False
        return True

    def add(self, data: bytes, starts: I64, size: int) -> None:
        """Messages of ``size`` bytes at ``starts`` in ``data`` (one chunk's worth)."""
        lay = self.layout
        if lay is not None and size == lay.size:
            mv = memoryview(data)  # joining slices beats a fancy-index gather by 2.5x
            rows = np.frombuffer(b''.join([mv[s:s + size] for s in starts.tolist()]),
                                 dtype=np.uint8).reshape(len(starts), size)
            bad = (rows[:, self.fixed] != self.template).any(axis=1)
            good = rows[~bad] if bad.any() else rows
            rec = good.view(self.dtype)[:, 0]
            self.stamps.append(rec['sec'].astype(np.int64) * 1_000_000_000
                               + rec['nanosec'].astype(np.int64))
            vals = np.empty((len(rec), len(self.cells)))
            for j in range(len(self.cells)):
                vals[:, j] = rec[f'v{j}']
            self.values.append(vals)
            starts = starts[bad]
        for s in starts.tolist():
            self._add_slow(data[s:s + size])

    def _add_slow(self, raw: bytes) -> None:
        from rosbags.serde import SerdeError

        self.slow += 1
        try:
            msg = self.typestore.deserialize_cdr(raw, JOINT_STATE)
        except SerdeError:
            self.failed += 1  # the step shows up as missing
            return
        names = list(msg.name)
        row = np.full((1, len(self.cells)), math.nan)
        for j, (f, i) in enumerate(self.cells):
            arr = getattr(msg, f)
            if i < len(self.names):  # by name, the order may differ
                label = self.names[i]
                if label not in names:
                    continue
                idx = names.index(label)
            else:
                idx = i
            if idx < len(arr):
                row[0, j] = float(arr[idx])
        st = msg.header.stamp
        self.stamps.append(np.array([int(st.sec) * 1_000_000_000 + int(st.nanosec)]))
        self.values.append(row)

    def result(self) -> tuple[I64, F64]:
        """All stamps (n,) and cells (n, n_cells), in file order."""
        if not self.stamps:
            return np.zeros(0, dtype=np.int64), np.zeros((0, len(self.cells)))
        if len(self.stamps) > 1:  # keep one copy only: the pieces are dropped
            self.stamps = [np.concatenate(self.stamps)]
            self.values = [np.concatenate(self.values)]
        return self.stamps[0], self.values[0]

    def cell(self, fld: str, name: str) -> int | None:
        """Index of the cell (field, name) in :meth:`result`'s columns, or None."""
        if name in self.names:
            i = self.names.index(name)
        elif not self.names and name in _INDEX:
            i = _INDEX[name]
        else:
            return None
        return self.cells.index((fld, i)) if (fld, i) in self.cells else None


# -- reading the MCAP --------------------------------------------------------------------------
@dataclass
class _Scan:
    """What one pass over the MCAP file(s) collected."""

    typestore: Any
    experiment_raw: bytes | None = None
    channel_topics: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic -> type
    counts: dict[str, int] = field(default_factory=dict)
    decoders: dict[str, _Decoder] = field(default_factory=dict)
    bad_topics: dict[str, str] = field(default_factory=dict)
    custom_data: dict[str, str] = field(default_factory=dict)
    n_messages: int = 0
    last_time_ns: int = 0
    chunks: int = 0  # complete chunks read
    truncated: str = ''  # why the reading stopped early, '' if the file is complete


class _FileScan:
    """One MCAP file: channels and schemas by id, messages handed to the topic decoders."""

    def __init__(self, scan: _Scan, path: Path) -> None:
        self.scan = scan
        self.path = path
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, int, str]] = {}  # id -> topic, schema id, encoding

    def channel(self, rec: Any) -> None:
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
                dec = _Decoder(topic, data[s:s + common], scan.typestore)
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

        mcap's own ``breakup_chunk`` builds a Python object per message (a stream read and a
        struct.unpack per field, about 2 us). Here the Python loop only steps from record to
        record; opcodes, lengths and channel ids are then read with numpy for all at once.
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
            raise _CorruptError('a record header runs past the end of its chunk') from None
        if pos != end:
            raise _CorruptError('a record runs past the end of its chunk')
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
            raise _CorruptError('a message record is too short')
        ch = buf[m_offs[:, None] + np.array([9, 10])].view('<u2')[:, 0]
        starts, sizes = m_offs + 9 + _MESSAGE_HEAD, m_len - _MESSAGE_HEAD
        for c in np.unique(ch).tolist():
            sel = ch == c
            self.messages(data, int(c), starts[sel], sizes[sel])


class _CorruptError(Exception):
    """The data section is damaged from here on."""


def _decompress(chunk: Any) -> bytes:
    comp = chunk.compression
    try:
        if comp == '':
            data: bytes = chunk.data
        elif comp == 'zstd':
            import zstandard

            try:
                data = zstandard.ZstdDecompressor().decompress(
                    chunk.data, max_output_size=chunk.uncompressed_size)
            except zstandard.ZstdError as exc:
                raise ValueError(str(exc)) from None
        elif comp == 'lz4':
            import lz4.frame

            data = lz4.frame.decompress(chunk.data)
        else:
            msg = f'unsupported chunk compression {comp!r}'
            raise _CorruptError(msg)
    except ImportError as exc:
        msg = f'chunk compression {comp!r} needs the {exc.name} package'
        raise _CorruptError(msg) from None
    except (RuntimeError, ValueError) as exc:  # zstd (above), lz4: RuntimeError
        msg = f'a {comp} chunk cannot be decompressed ({exc})'
        raise _CorruptError(msg) from None
    if len(data) != chunk.uncompressed_size:
        raise _CorruptError('a chunk is shorter than its declared size')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _CorruptError('a chunk fails its CRC')
    return data


@functools.cache
def _reader_class() -> Any:
    from mcap.opcode import Opcode
    from mcap.stream_reader import StreamReader

    class IndexSkippingReader(StreamReader):
        """mcap's StreamReader, skipping MessageIndex records unread.

        StreamReader parses every MessageIndex entry with two stream reads (about 1.5 us per
        message, more than all the rest of read_bag); the table does not need them. Returning
        None makes StreamReader skip the record body as padding. If a later mcap stops calling
        ``_read_record``, the override is simply not used: slower, still correct.
        """

        def _read_record(self, opcode: int, length: int) -> Any:
            if opcode == Opcode.MESSAGE_INDEX:
                return None
            return super()._read_record(opcode, length)

    return IndexSkippingReader


def _scan_file(scan: _Scan, path: Path) -> None:
    """Read one MCAP file's data section (the summary is not needed: channels are in chunks)."""
    import yaml
    from mcap.exceptions import (
        EndOfFile,
        InvalidMagic,
        McapError,
        RecordLengthLimitExceeded,
    )
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema

    fs = _FileScan(scan, path)
    try:
        size = path.stat().st_size
        f = path.open('rb')
    except OSError as exc:
        msg = f'bag {path}: cannot read: {exc.strerror or exc}'
        raise BagError(msg) from None
    records: Iterator[Any] = _reader_class()(f, emit_chunks=True,
                                             record_size_limit=max(size, 1)).records
    seen_header = data_end = footer = False
    with f:
        try:
            for rec in records:
                if not seen_header:
                    if not isinstance(rec, Header):
                        msg = (f'bag {path}: corrupt MCAP header (the first record is a '
                               f'{type(rec).__name__})')
                        raise BagError(msg)
                    seen_header = True
                elif isinstance(rec, Chunk):
                    fs.chunk_records(_decompress(rec))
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
                    scan.custom_data.update(_custom_data(
                        yaml.safe_load(rec.metadata.get('serialized_metadata', '')) or {}))
                elif isinstance(rec, DataEnd):
                    data_end = True
                elif isinstance(rec, Footer):
                    footer = True
        except InvalidMagic:
            if not seen_header:
                msg = f'bag {path}: not an MCAP file (bad magic)'
                raise BagError(msg) from None
            scan.truncated = 'its closing magic is damaged'
        except (McapError, _CorruptError, struct.error, UnicodeDecodeError, yaml.YAMLError,
                OSError) as exc:
            if not seen_header:
                if size < 8 + 9 + 4:  # magic, a record header, an empty Header record
                    msg = f'bag {path}: not an MCAP file ({size} bytes)'
                else:
                    msg = f'bag {path}: corrupt MCAP header ({type(exc).__name__}: {exc})'
                raise BagError(msg.replace(': )', ')')) from None
            # the size limit is the file's: a longer record is one the file cuts short
            ended = isinstance(exc, (EndOfFile, struct.error, RecordLengthLimitExceeded))
            scan.truncated = (
                ('it ends in its summary' if footer or data_end else
                 'it ends after its last complete chunk' if scan.chunks else
                 'it ends before its first complete chunk') if ended else
                f'{exc}' if isinstance(exc, _CorruptError) else f'{type(exc).__name__}: {exc}')
    if not footer and not scan.truncated:
        scan.truncated = 'it ends before its footer'


def _custom_data(meta: Any) -> dict[str, str]:
    info = meta.get('rosbag2_bagfile_information', meta) if isinstance(meta, dict) else {}
    custom = info.get('custom_data') if isinstance(info, dict) else None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


@dataclass
class _BagFiles:
    """Where the bag's data is: its MCAP files, metadata.yaml and the name of the bag."""

    path: Path  # as given
    root: Path  # the bag: its directory, or a lone .mcap file
    files: list[Path]
    stem: str  # the bag's name
    metadata: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def locate_bag(path: str | Path) -> _BagFiles:
    """The MCAP files of a bag directory (per its metadata.yaml, else every ``*.mcap``), or
    the ``.mcap`` file given itself.

    Raises
    ------
    BagError
        The path does not exist, or holds no ``.mcap`` file.
    """
    import yaml

    p = Path(path)
    if not p.exists():
        msg = f'bag {p} does not exist'
        raise BagError(msg)
    if p.is_file():
        try:
            meta = _read_metadata(p.parent / 'metadata.yaml')
        except (yaml.YAMLError, OSError, UnicodeDecodeError):
            meta = {}
        listed = meta.get('relative_file_paths') or []
        if p.name in listed:  # one file of a rosbag2 bag: the bag's name is its directory's
            return _BagFiles(p, p.parent, [p], p.parent.name, meta)
        return _BagFiles(p, p, [p], p.stem)
    if not p.is_dir():
        msg = f'bag {p} is neither a directory nor a file'
        raise BagError(msg)
    warnings: list[str] = []
    meta = {}
    try:
        meta = _read_metadata(p / 'metadata.yaml')
    except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
        warnings.append(f'{p / "metadata.yaml"} is unreadable ({type(exc).__name__}); '
                        'reading the .mcap files without it')
    listed = [p / str(r) for r in (meta.get('relative_file_paths') or [])]
    files = [f for f in listed if f.is_file()]
    if listed and len(files) < len(listed):
        gone = ', '.join(str(f.name) for f in listed if not f.is_file())
        warnings.append(f'metadata.yaml lists file(s) that are missing: {gone}')
    if not files:
        files = sorted(f for f in p.glob('*.mcap') if f.is_file())
    if not files:
        what = 'an empty directory' if not any(p.iterdir()) else 'a directory without .mcap files'
        msg = f'bag {p}: {what}, not a rosbag2 bag in MCAP storage'
        raise BagError(msg)
    root = p if p.name else p.resolve()
    return _BagFiles(p, root, files, root.name, meta, warnings)


def _read_metadata(path: Path) -> dict[str, Any]:
    import yaml

    if not path.is_file():
        return {}
    meta = yaml.safe_load(path.read_text(encoding='utf-8'))
    info = meta.get('rosbag2_bagfile_information') if isinstance(meta, dict) else None
    return info if isinstance(info, dict) else {}


# -- the table -------------------------------------------------------------------------------
def read_bag(path: str | Path) -> BagData:
    """Read a bag the recorder wrote into the run table.

    Parameters
    ----------
    path : the bag directory (rosbag2, MCAP storage), or one of its ``.mcap`` files. A bag
        without ``metadata.yaml`` or MCAP summary (the recorder was killed) is salvaged up to
        its last complete chunk.

    Returns
    -------
    BagData
        The experiment, the table (rows k = 0 ... rows-1 with t_k = k dt_ns / 1e9), warnings.

    Raises
    ------
    BagError
        The path is missing or empty, the file is not MCAP or its header is corrupt, the bag has
        no ``/experiment`` message (or one that is not a valid experiment), or no
        ``/joint_states`` message. One line, naming the path.
    """
    from rosbags.typesys import Stores, get_typestore

    loc = locate_bag(path)
    warnings = list(loc.warnings)
    scan = _Scan(get_typestore(Stores.ROS2_JAZZY))
    for f in loc.files:
        _scan_file(scan, f)
    where = loc.path
    salvaged = bool(scan.truncated)
    if scan.experiment_raw is None:
        why = (f'the bag was not closed and {scan.truncated}' if salvaged else
               'not a bag written by the cartpend recorder')
        msg = f'bag {where}: no {EXPERIMENT_TOPIC} message; {why}'
        raise BagError(msg)
    exp = _experiment(scan, loc)
    for topic, why in scan.bad_topics.items():
        warnings.append(f'{topic}: ignored, {why}')
    if '/joint_states' not in scan.decoders or not scan.counts.get('/joint_states'):
        bad = scan.bad_topics.get('/joint_states')
        msg = (f'bag {where}: /joint_states unreadable: {bad}' if bad else
               f'bag {where}: no /joint_states message; nothing to tabulate')
        raise BagError(msg)
    if salvaged:
        warnings.insert(0, f'salvaged {scan.n_messages} messages up to t = '
                           f'{scan.last_time_ns / 1e9:.9g} s; the bag was not closed '
                           f'({scan.truncated})')
    listed = loc.metadata.get('message_count')
    if isinstance(listed, int) and not salvaged and listed != scan.n_messages:
        warnings.append(f'metadata.yaml counts {listed} messages, the MCAP holds '
                        f'{scan.n_messages}')
    columns = _table(exp, scan, salvaged, warnings)
    return BagData(exp, columns, warnings, scan.n_messages, salvaged, loc.root)


def _experiment(scan: _Scan, loc: _BagFiles) -> Experiment:
    from cartpend_ros.experiment import experiment_from_text

    custom = {**scan.custom_data, **_custom_data({'custom_data':
                                                   loc.metadata.get('custom_data')})}
    name = custom.get('cartpend_ros.experiment') or loc.stem
    from rosbags.serde import SerdeError

    try:
        text = scan.typestore.deserialize_cdr(scan.experiment_raw, STRING).data
    except SerdeError as exc:
        msg = f'bag {loc.path}: its {EXPERIMENT_TOPIC} message cannot be decoded ({exc})'
        raise BagError(msg) from None
    try:
        return experiment_from_text(text, name=name)
    except ConfigError as exc:
        msg = f'bag {loc.path}: its {EXPERIMENT_TOPIC} message is not a valid experiment: {exc}'
        raise BagError(' '.join(msg.split())) from None


@dataclass
class _Aligned:
    """One topic's messages placed on the step grid."""

    steps: I64  # step k of each kept message
    rows: I64  # index of each kept message in the decoded arrays
    last: int  # last step seen (in [0, n_steps)), -1 if none


def _align_steps(stamps: I64, dt_ns: int, n_steps: int, topic: str, warnings: list[str],
                 *, beyond_ok: bool = False) -> _Aligned:
    k, rem = np.divmod(stamps, dt_ns)
    on_grid = rem == 0
    inside = on_grid & (k >= 0) & (k < n_steps)
    off = int(np.count_nonzero(~on_grid))
    beyond = int(np.count_nonzero(on_grid & ~inside))
    if off:
        warnings.append(f'{topic}: {off} message(s) stamped between steps (not a multiple of '
                        f'dt = {dt_ns} ns), ignored')
    if beyond and not beyond_ok:
        warnings.append(f'{topic}: {beyond} message(s) stamped outside steps 0 ... '
                        f'{n_steps - 1}, ignored')
    idx = np.flatnonzero(inside)
    steps, first = np.unique(k[idx], return_index=True)
    dup = len(idx) - len(steps)
    if dup:
        warnings.append(f'{topic}: {dup} duplicate message(s) for a step; the first is kept')
    return _Aligned(steps, idx[first], int(steps[-1]) if len(steps) else -1)


def _table(exp: Experiment, scan: _Scan, salvaged: bool, warnings: list[str]
           ) -> dict[str, F64]:
    from cartpend_ros.analysis.table import EXTRA_COLUMNS, table_columns
    from cartpend_ros.core.params import n_features

    dt_ns, n_steps = exp.dt_ns, exp.n_steps()
    c = exp.ismc_controller
    n_w = n_features(c.psi, c.rbf_centers)
    # the order of core.loop.table_columns(n_w), without importing numba
    names = table_columns(n_w, [c for c in EXTRA_COLUMNS if c not in REALTIME_COLUMNS])
    sources = dict(_SOURCES)
    for i in range(n_w):
        sources[f'w_hat_{i + 1}'] = ('/ismc/state', 'position', f'w_hat_{i + 1}')
    attacker = '/effort_cmd' in scan.channel_topics
    decoded = {t: d.result() for t, d in scan.decoders.items()}
    aligned = {t: _align_steps(decoded[t][0], dt_ns, n_steps, t, warnings,
                               beyond_ok=t == STATUS) for t in decoded}
    for t, d in scan.decoders.items():
        if d.slow and d.layout is not None:
            warnings.append(f'{t}: {d.slow} message(s) with another layout, decoded one by one')
        if d.failed:
            warnings.append(f'{t}: {d.failed} message(s) cannot be decoded, ignored')
    # Rows: up to the last plant state recorded; a salvaged bag only up to the last step
    # that every table topic reached (the chunk that would complete it is lost).
    rows = min(n_steps, aligned['/joint_states'].last + 1)
    expected = [t for t in TABLE_TOPICS if attacker or t not in ('/effort_cmd', '/attack/signal')]
    if salvaged:
        rows = min([rows, *(aligned[t].last + 1 if t in aligned else 0 for t in expected)])
        rows = max(rows, 0)
    if rows < n_steps and not salvaged:
        warnings.append(f'the bag ends at step {rows - 1} (t = {(rows - 1) * dt_ns / 1e9:.9g} '
                        f's) of {n_steps}: the table has {rows} rows')
    elif salvaged and rows < n_steps:
        warnings.append(f'the table has the {rows} complete steps of {n_steps} '
                        f'(t < {rows * dt_ns / 1e9:.9g} s)')
    columns: dict[str, F64] = {'t': np.arange(rows, dtype=np.int64) * dt_ns / 1e9}
    present: dict[str, NDArray[np.bool_]] = {}
    unfilled: dict[str, list[str]] = {}
    for col in names[1:]:
        topic, fld, label = sources[col]
        if not attacker and topic in ('/effort_cmd', '/attack/signal'):
            continue  # filled below from /effort
        out = np.full(rows, math.nan)
        columns[col] = out
        if topic not in decoded:
            unfilled.setdefault(topic, []).append(col)
            continue
        j = scan.decoders[topic].cell(fld, label)
        if j is None:
            warnings.append(f'{topic}: no {fld} value named {label!r}; {col} is NaN')
            continue
        al = aligned[topic]
        keep = al.steps < rows
        out[al.steps[keep]] = decoded[topic][1][al.rows[keep], j]
        if topic not in present:
            mask = np.zeros(rows, dtype=bool)
            mask[al.steps[keep]] = True
            present[topic] = mask
    for topic, cols in unfilled.items():
        why = scan.bad_topics.get(topic, 'no message' if topic in scan.channel_topics
                                  else 'not recorded')
        warnings.append(f'{topic}: {why}; {", ".join(cols)} NaN in all {rows} rows')
    for topic, mask in present.items():
        gaps = rows - int(np.count_nonzero(mask))
        if gaps:
            first = int(np.flatnonzero(~mask)[0])
            cols = [c for c in names if c in sources and sources[c][0] == topic]
            warnings.append(f'{topic}: {gaps} of {rows} steps have no message (first at t = '
                            f'{first * dt_ns / 1e9:.9g} s); NaN in {", ".join(cols)}')
    if not attacker:  # interfaces.md: without an attacker effort_cmd = effort, attack = 0
        columns['effort_cmd'] = columns['effort'].copy()
        columns['attack'] = np.zeros(rows)
        columns['attack_active'] = np.zeros(rows)
    ordered = {c: columns[c] for c in names}
    _status_notes(scan, decoded, aligned, dt_ns, salvaged, warnings)
    if exp.mode == 'realtime':
        ordered.update(_realtime_columns(scan, decoded, aligned, rows, dt_ns, warnings))
    return ordered


def _status_notes(scan: _Scan, decoded: dict[str, tuple[I64, F64]],
                  aligned: dict[str, _Aligned], dt_ns: int, salvaged: bool,
                  warnings: list[str]) -> None:
    """Warnings from /plant/status: an error flagged, no ``done`` in a closed bag."""
    dec = scan.decoders.get(STATUS)
    if dec is None:
        return
    stamps, vals = decoded[STATUS]
    j_err, j_done = dec.cell('position', 'error'), dec.cell('position', 'done')
    if j_err is not None:
        bad = np.flatnonzero(vals[:, j_err] != 0.0)
        if len(bad):
            warnings.append(f'the plant reported an error at t = '
                            f'{stamps[bad[0]] / 1e9:.9g} s')
    if j_done is not None and not salvaged and not (vals[:, j_done] != 0.0).any():
        warnings.append('the plant never announced done: the run did not finish')


def _realtime_columns(scan: _Scan, decoded: dict[str, tuple[I64, F64]],
                      aligned: dict[str, _Aligned], rows: int, dt_ns: int,
                      warnings: list[str]) -> dict[str, F64]:
    """``latency``, ``late``, ``missing`` per step from the plant's per-step ``/plant/status``.

    The status of step k carries the latency of /effort k (NaN unless it arrived before step
    k+1 was due) and the plant's running counts of late and missing commands. A step with NaN
    latency missed its deadline; the late arrivals counted between two statuses are given to
    the oldest missed steps still open (the effort path is FIFO), and the rest stay missing,
    so the column sums equal the plant's final counts.
    """
    out = {c: np.full(rows, math.nan) for c in ('latency', 'late', 'missing')}
    dec = scan.decoders.get(STATUS)
    if dec is None or rows == 0:
        warnings.append(f'{STATUS}: no message; latency, late, missing NaN')
        return out
    stamps, vals = decoded[STATUS]
    j = {lab: dec.cell('position', lab) for lab in ('latency', 'late')}
    if any(v is None for v in j.values()):
        warnings.append(f'{STATUS}: lacks the latency or late label; latency, late, missing NaN')
        return out
    al = aligned[STATUS]
    keep = al.steps < rows
    steps, idx = al.steps[keep], al.rows[keep]
    have = np.zeros(rows, dtype=bool)
    have[steps] = True
    latency = out['latency']
    latency[steps] = vals[idx, j['latency']]
    missed = np.flatnonzero(have & np.isnan(latency))
    # running late count per status, in step order, and the final one (the `done` status)
    order = np.argsort(stamps, kind='stable')
    late_cum = vals[order, j['late']]
    k_of = stamps[order] // dt_ns
    late = np.zeros(rows)
    ptr = 0
    prev = 0.0
    for k, cum in zip(k_of.tolist(), late_cum.tolist(), strict=True):
        d = int(cum - prev) if math.isfinite(cum) else 0
        prev = cum if math.isfinite(cum) else prev
        while d > 0 and ptr < len(missed) and missed[ptr] < k:
            late[missed[ptr]] = 1.0
            ptr += 1
            d -= 1
    miss = np.zeros(rows)
    miss[missed] = 1.0
    miss[late != 0.0] = 0.0
    late[~have] = math.nan
    miss[~have] = math.nan
    out['late'], out['missing'] = late, miss
    gaps = rows - int(np.count_nonzero(have))
    if gaps:
        warnings.append(f'{STATUS}: {gaps} of {rows} steps have no status; NaN in latency, '
                        'late, missing')
    return out


# -- the command -----------------------------------------------------------------------------
def default_out(data: BagData) -> Path:
    """``<bag name>-analysis/`` beside the bag, with ``-2``, ``-3`` ... if taken (created)."""
    from cartpend_ros.analysis.rundir import safe_name

    p = data.path
    stem = safe_name(p.stem if p.is_file() else p.name)
    parent = p.parent
    for i in range(1, 1001):
        out = parent / (f'{stem}-analysis' if i == 1 else f'{stem}-analysis-{i}')
        try:
            out.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            msg = f'cannot create {out}: {exc.strerror or exc}'
            raise BagError(msg) from None
        return out
    msg = f'{parent}: more than 1000 directories named {stem}-analysis-*'
    raise BagError(msg)


def analyze_bag(args: Any) -> int:
    """``cartpend analyze BAG [--out DIR]``: the run table, metrics, figures and report.

    Writes to ``args.out`` (new or empty; never overwritten) or to ``<bag name>-analysis/``
    beside the bag. Warnings go to stderr as ``warning: ...`` and into the report's notes.
    """
    from cartpend_ros.analysis.rundir import new_run_dir, write_run_dir

    data = read_bag(args.bag)
    out = getattr(args, 'out', None)
    rundir = new_run_dir(out, data.experiment.name) if out is not None else default_out(data)
    for w in data.warnings:
        print(f'warning: {w}', file=sys.stderr)
    write_run_dir(rundir, data.experiment, data.columns, extra_notes=data.warnings)
    print(f'wrote {rundir}', file=sys.stderr)
    return 0

