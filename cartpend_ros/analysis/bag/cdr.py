"""``sensor_msgs/JointState`` in little-endian CDR: its byte layout, and batch decoding.

Every JointState of one of our topics has the same layout (fixed names, fixed array lengths),
so :func:`joint_state_layout` computes where the stamp and every double lie, and
:class:`JointStateDecoder` decodes a chunk's messages of a topic at once with one structured
numpy dtype. A message that does not match the layout byte for byte (outside its stamp and
values) goes through rosbags' deserializer instead. docs/bag_reading.md has the figures.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

JOINT_STATE = 'sensor_msgs/msg/JointState'
FIELDS = ('position', 'velocity', 'effort')

_U32 = struct.Struct('<I')
_CDR_LE = b'\x00\x01'


@dataclass(frozen=True)
class JointStateLayout:
    """Byte layout of one little-endian CDR JointState (offsets from the payload start)."""

    size: int  # bytes of the serialized message, encapsulation header included
    names: tuple[str, ...]
    arrays: dict[str, tuple[int, int]]  # field -> (offset of the first double, count)


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) & -n


def joint_state_layout(data: bytes | memoryview) -> JointStateLayout | None:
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
    return JointStateLayout(len(data), tuple(names), arrays)


class JointStateDecoder:
    """Decodes the JointStates of one topic into (stamps, cells) arrays.

    The first message fixes the layout; it is checked against rosbags' deserializer. Later
    messages of the same size are decoded in bulk through a structured dtype; the bytes outside
    the stamp and the doubles (encapsulation, frame_id, names, counts, padding) must equal the
    first message's, otherwise (and for every other size) the message goes through rosbags.

    Parameters
    ----------
    topic : the topic, for messages.
    first : the template message (CDR bytes).
    typestore : a rosbags typestore that knows ``sensor_msgs/msg/JointState``.

    Raises
    ------
    rosbags.serde.SerdeError
        ``first`` cannot be deserialized.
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
        """All stamps (n,), ns, and cells (n, n_cells), in file order."""
        if not self.stamps:
            return np.zeros(0, dtype=np.int64), np.zeros((0, len(self.cells)))
        if len(self.stamps) > 1:  # keep one copy only: the pieces are dropped
            self.stamps = [np.concatenate(self.stamps)]
            self.values = [np.concatenate(self.values)]
        return self.stamps[0], self.values[0]

    def cell(self, fld: str, name: str, index: int | None = None) -> int | None:
        """Index of the cell (field, name) in :meth:`result`'s columns, or None.

        ``index``: the value's index in ``fld`` when the messages do not name it (no ``name``
        list, or one without ``name``): a joint's position in the graph's layout, as the nodes
        read a command that does not name ``cart_slider`` (``effort[0]``).
        """
        if name in self.names:
            i = self.names.index(name)
        elif index is not None:
            i = index
        else:
            return None
        return self.cells.index((fld, i)) if (fld, i) in self.cells else None
