"""The two places where cartpend_ros uses a library's internals, fenced in one module.

- rosbags (pinned 0.11.9): its ``Writer`` has no option for the MCAP chunk size (its storage
  closes a chunk past 1 MiB) and never flushes before ``close()``. The recorder closes a chunk
  every ``recorder.chunk_size`` bytes and flushes it, so that a killed recorder loses at most
  one chunk (docs/bag_reading.md, "Incomplete bags"). :class:`ChunkedMcapWriter` does that
  through the MCAP storage's ``chunk.bio``, ``close_chunk()`` and ``bio``.
- mcap (pinned 1.6.0): its ``StreamReader`` parses every ``MessageIndex`` entry, which the
  run table does not need: 0.8 µs per message, as much as all the rest of ``read_bag``
  (measured warm, docs/bag_reading.md). :func:`mcap_records` overrides the private
  ``StreamReader._read_record`` to skip those records unread.

test/test_thirdparty.py checks, for the installed versions, every attribute and behaviour
relied on here; a later rosbags or mcap that changes them fails those tests by name.
Heavy imports happen on first use.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mcap.records import McapRecord
    from rosbags.interfaces import Connection
    from rosbags.rosbag2 import Writer


class ThirdPartyError(RuntimeError):
    """An installed library lacks an internal this module relies on."""


# -- rosbags: MCAP chunks closed at a chosen size ----------------------------------------------
class ChunkedMcapWriter:
    """Messages written through a rosbags ``Writer`` (MCAP storage), chunk by chunk.

    A chunk is closed as soon as it holds ``chunk_size`` bytes or more, and the file is then
    flushed to disk: everything written before the last closed chunk survives a crash.

    Parameters
    ----------
    writer : an open ``rosbags.rosbag2.Writer`` with ``storage_plugin=StoragePlugin.MCAP``
        (its connections are added, and the bag closed, through the writer itself).
    chunk_size : bytes of message records after which a chunk is closed, > 0. rosbags closes a
        chunk past 1 MiB on its own (unflushed), so sizes above that act as 1 MiB.

    Raises
    ------
    ThirdPartyError
        The writer is not open, or its storage is not rosbags' MCAP writer with the attributes
        used here (the message names the installed rosbags version).
    """

    def __init__(self, writer: Writer, chunk_size: int) -> None:
        if chunk_size <= 0:
            msg = f'chunk_size must be > 0, got {chunk_size}'
            raise ValueError(msg)
        storage = getattr(writer, 'storage', None)
        missing = [a for a in ('chunk', 'close_chunk', 'bio') if not hasattr(storage, a)]
        if storage is None or missing or not hasattr(storage.chunk, 'bio'):
            from importlib.metadata import version

            what = ('no open storage' if storage is None else
                    f'a {type(storage).__name__} without {", ".join(missing) or "chunk.bio"}')
            msg = (f'rosbags {version("rosbags")}: Writer.storage is {what}; '
                   'cartpend_ros.thirdparty.ChunkedMcapWriter needs an open MCAP writer '
                   '(storage.chunk.bio, storage.close_chunk(), storage.bio)')
            raise ThirdPartyError(msg)
        self.writer = writer
        self.chunk_size = chunk_size
        self._storage: Any = storage
        self._write = writer.write

    @property
    def open_chunk_bytes(self) -> int:
        """Bytes of records in the chunk not yet closed (0 right after a close)."""
        return int(self._storage.chunk.bio.tell())

    def write(self, connection: Connection, timestamp_ns: int, data: bytes | memoryview
              ) -> None:
        """Write one message (``Writer.write``); close the chunk if it has grown full."""
        self._write(connection, timestamp_ns, data)
        if self._storage.chunk.bio.tell() >= self.chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Close the open chunk, if it holds anything, and flush the file to disk."""
        storage = self._storage
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()


# -- mcap: the records of a file, MessageIndex records skipped ---------------------------------
def mcap_records(stream: IO[bytes], *, record_size_limit: int) -> Iterator[McapRecord]:
    """The top-level records of an MCAP stream in file order, without ``MessageIndex`` records.

    What ``mcap.stream_reader.StreamReader(stream, emit_chunks=True,
    record_size_limit=record_size_limit).records`` yields (chunks unsplit, magic checked),
    the ``MessageIndex`` records skipped without being parsed.

    Raises
    ------
    mcap.exceptions.McapError, struct.error
        As ``StreamReader`` does: bad magic, a record longer than the limit, the end of the
        stream inside a record.
    """
    reader = _index_skipping_reader()(stream, emit_chunks=True,
                                      record_size_limit=record_size_limit)
    records: Iterator[McapRecord] = reader.records
    return records


@functools.cache
def _index_skipping_reader() -> Any:
    from mcap.opcode import Opcode
    from mcap.stream_reader import StreamReader

    class IndexSkippingReader(StreamReader):
        """StreamReader whose ``_read_record`` returns None for a MessageIndex record, which
        ``StreamReader.records`` then skips as the record's padding."""

        def _read_record(self, opcode: int, length: int) -> Any:
            if opcode == Opcode.MESSAGE_INDEX:
                return None
            return super()._read_record(opcode, length)

    return IndexSkippingReader
