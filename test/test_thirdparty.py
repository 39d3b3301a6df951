"""The library internals of cartpend_ros.thirdparty, checked against the installed versions.

Each test writes or reads a small bag through the adapter and compares it with what the
libraries' public readers see. A failure names the internal that changed and the installed
version: update cartpend_ros/thirdparty.py (and its pins in requirements.txt) before anything
else, since the recorder and the bag reader depend on it.
"""

from __future__ import annotations

import inspect
import shutil
from importlib.metadata import version
from pathlib import Path
from typing import Any

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cartpend_ros.thirdparty import ChunkedMcapWriter, ThirdPartyError, mcap_records

TS = get_typestore(Stores.ROS2_JAZZY)
STRING = 'std_msgs/msg/String'
ROSBAGS = f'rosbags {version("rosbags")}'
MCAP = f'mcap {version("mcap")}'
CHUNK = 4096


def relied_on(lib: str, what: str) -> str:
    return f'{lib}: {what}; cartpend_ros.thirdparty relies on it (update the adapter)'


def string(i: int) -> bytes:
    """A String message whose size varies with i (37 ... 436 bytes of text)."""
    return bytes(TS.serialize_cdr(TS.types[STRING](data='x' * (37 + 37 * i % 400)), STRING))


def write_bag(path: Path, n: int = 300, chunk_size: int = CHUNK,
              close_after: int | None = None) -> tuple[Path, list[tuple[str, int, bytes]]]:
    """A bag written through the adapter; its messages (topic, log time ns, data)."""
    written = []
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    bag = ChunkedMcapWriter(writer, chunk_size)
    conns = {t: writer.add_connection(t, STRING, typestore=TS) for t in ('/a', '/b')}
    for i in range(n):
        topic = '/a' if i % 3 else '/b'
        data = string(i)
        bag.write(conns[topic], 1000 * i, data)
        written.append((topic, 1000 * i, data))
        if close_after is not None and i + 1 == close_after:
            bag.close_chunk()
    writer.close()
    return path, written


# -- rosbags -----------------------------------------------------------------------------------
def test_rosbags_mcap_writer_has_the_internals(tmp_path: Path) -> None:
    writer = Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    storage: Any = writer.storage  # type: ignore[attr-defined]
    for what in ('chunk.bio.tell', 'close_chunk', 'bio.flush'):
        obj = storage
        for name in what.split('.'):
            obj = getattr(obj, name, None)
        assert callable(obj), relied_on(ROSBAGS, f'Writer.storage.{what} is gone')
    assert isinstance(storage.chunk.bio.tell(), int)
    params = list(inspect.signature(storage.close_chunk).parameters)
    assert params == [], relied_on(ROSBAGS, f'Writer.storage.close_chunk{tuple(params)} '
                                   'takes arguments')
    writer.close()


def test_chunked_writer_round_trip_through_public_readers(tmp_path: Path) -> None:
    path, written = write_bag(tmp_path / 'bag')
    with AnyReader([path], default_typestore=TS) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    assert got == written, relied_on(ROSBAGS, 'a bag written with Writer.storage.close_chunk() '
                                     'reads back differently through AnyReader')
    with (path / 'bag.mcap').open('rb') as f:
        reader = make_reader(f)
        got = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
        summary = reader.get_summary()
    assert got == written, relied_on(ROSBAGS, 'mcap reads the messages back differently')
    assert summary is not None
    sizes = [c.uncompressed_size for c in summary.chunk_indexes]
    largest = max(9 + 22 + len(d) for _, _, d in written)  # one message record
    assert len(sizes) > 5
    assert all(CHUNK <= s < CHUNK + largest for s in sizes[:-1]), relied_on(
        ROSBAGS, f'chunk.bio.tell() does not measure the open chunk: chunk sizes {sizes}')


def test_close_chunk_puts_a_chunk_boundary_where_asked(tmp_path: Path) -> None:
    path, _ = write_bag(tmp_path / 'bag', n=40, chunk_size=1 << 20, close_after=25)
    with (path / 'bag.mcap').open('rb') as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    per_chunk = [sum(isinstance(r, Message) for r in breakup_chunk(c)) for c in chunks]
    assert per_chunk == [25, 15], relied_on(
        ROSBAGS, f'McapWriter.close_chunk() did not end the chunk there: {per_chunk}')


def test_close_chunk_flushes_to_disk(tmp_path: Path) -> None:
    writer = Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    bag = ChunkedMcapWriter(writer, 1 << 20)
    conn = writer.add_connection('/a', STRING, typestore=TS)
    assert bag.open_chunk_bytes > 0  # the schema and channel records
    for i in range(5):  # a chunk smaller than the file's buffer: only a flush writes it
        bag.write(conn, i, string(i))
    bag.close_chunk()
    assert bag.open_chunk_bytes == 0, relied_on(ROSBAGS, 'close_chunk() left chunk.bio open')
    copy = tmp_path / 'copy.mcap'
    shutil.copyfile(tmp_path / 'bag' / 'bag.mcap', copy)  # what a crash would leave
    writer.close()
    messages = 0
    with copy.open('rb') as f, pytest.raises(McapError):
        for rec in StreamReader(f).records:
            messages += isinstance(rec, Message)
    assert messages == 5, relied_on(
        ROSBAGS, f'after close_chunk() and bio.flush() the file holds {messages} of 5 messages')


def test_chunked_writer_refuses_a_writer_not_open(tmp_path: Path) -> None:
    writer = Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
    with pytest.raises(ThirdPartyError, match=rf'rosbags {version("rosbags")}: .*no open'):
        ChunkedMcapWriter(writer, CHUNK)
    with pytest.raises(ValueError, match='chunk_size'):
        ChunkedMcapWriter(writer, 0)


# -- mcap --------------------------------------------------------------------------------------
def test_stream_reader_reads_through_read_record() -> None:
    hook = getattr(StreamReader, '_read_record', None)
    assert callable(hook), relied_on(MCAP, 'StreamReader._read_record is gone')
    params = list(inspect.signature(hook).parameters)
    assert params == ['self', 'opcode', 'length'], relied_on(
        MCAP, f'StreamReader._read_record{tuple(params)} changed its signature')


def test_mcap_records_equal_stream_reader_without_indexes(tmp_path: Path) -> None:
    path, written = write_bag(tmp_path / 'bag')
    mcap = path / 'bag.mcap'
    size = mcap.stat().st_size
    with mcap.open('rb') as f:
        public = list(StreamReader(f, emit_chunks=True, record_size_limit=size).records)
    with mcap.open('rb') as f:
        ours = list(mcap_records(f, record_size_limit=size))
    assert any(isinstance(r, MessageIndex) for r in public)
    assert not any(isinstance(r, MessageIndex) for r in ours), relied_on(
        MCAP, 'StreamReader no longer calls _read_record: MessageIndex records are parsed')
    assert ours == [r for r in public if not isinstance(r, MessageIndex)], relied_on(
        MCAP, 'StreamReader skipping a record whose _read_record returned None')
    got = [m for c in ours if isinstance(c, Chunk) for m in breakup_chunk(c)
           if isinstance(m, Message)]
    assert [(m.log_time, m.data) for m in got] == [(t, d) for _, t, d in written]


@pytest.mark.parametrize('cut', [0.5, 0.9, 0.999])
def test_mcap_records_stop_as_stream_reader_does(tmp_path: Path, cut: float) -> None:
    path, _ = write_bag(tmp_path / 'bag')
    raw = (path / 'bag.mcap').read_bytes()
    short = tmp_path / 'short.mcap'
    short.write_bytes(raw[:int(len(raw) * cut)])

    def read(records: Any) -> tuple[list[Any], type[BaseException] | None]:
        out = []
        try:
            for r in records:
                out.append(r)
        except Exception as exc:
            return out, type(exc)
        return out, None

    with short.open('rb') as f:
        public, public_exc = read(StreamReader(f, emit_chunks=True,
                                               record_size_limit=len(raw)).records)
    with short.open('rb') as f:
        ours, our_exc = read(mcap_records(f, record_size_limit=len(raw)))
    assert public_exc is not None
    assert our_exc is public_exc, relied_on(MCAP, f'a cut file raises {our_exc}, not '
                                            f'{public_exc}, through the adapter')
    assert ours == [r for r in public if not isinstance(r, MessageIndex)], relied_on(
        MCAP, 'a cut file yields other records through the adapter than through StreamReader')
