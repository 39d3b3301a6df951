"""Bounds on every size read from a file or a bag, checked before anything is allocated.

A limit is a named constant with a default; an environment variable of the same name raises
(or lowers) it for a user who legitimately needs more. The message of a refusal names what was
refused, the value, the limit and the variable (docs/faults.md, "Bad input").

==================================  ==========  ==================================================
environment variable                default     what it bounds
==================================  ==========  ==================================================
``CARTPEND_MAX_EXPERIMENT_BYTES``   1 MiB       an experiment file, a ``--set`` value, a run's
                                                ``config.yaml``, a bag's ``/experiment``
``CARTPEND_MAX_YAML_DEPTH``         32          nesting of an experiment file's mappings and lists
``CARTPEND_MAX_LIST_LENGTH``        10000       elements of one list in an experiment file
``CARTPEND_MAX_TABLE_BYTES``        1 GiB       a run table in memory (steps x columns x 8 bytes),
                                                checked when the experiment is validated
``CARTPEND_MAX_TABLE_FILE_BYTES``   4 GiB       a ``table.csv`` read back (compare)
``CARTPEND_MAX_CSV_HEADER_BYTES``   64 KiB      the header line of a ``table.csv``
``CARTPEND_MAX_JSON_BYTES``         1 MiB       a ``metrics.json``
``CARTPEND_MAX_JSON_DEPTH``         32          nesting of a ``metrics.json``
``CARTPEND_MAX_JSON_DIGITS``        100         digits of one integer in a ``metrics.json``
``CARTPEND_MAX_METADATA_BYTES``     1 MiB       a bag's ``metadata.yaml`` and its MCAP rosbag2
                                                metadata record
``CARTPEND_MAX_CHUNK_BYTES``        256 MiB     an MCAP record, and a chunk once decompressed
==================================  ==========  ==================================================
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from cartpend_ros.core.errors import ConfigError, InputError

__all__ = [
    'CHUNK_BYTES',
    'CSV_HEADER_BYTES',
    'EXPERIMENT_BYTES',
    'JSON_BYTES',
    'JSON_DEPTH',
    'JSON_DIGITS',
    'LIMITS',
    'LIST_LENGTH',
    'METADATA_BYTES',
    'TABLE_BYTES',
    'TABLE_FILE_BYTES',
    'YAML_DEPTH',
    'Limit',
    'human_bytes',
    'read_limited',
]


def human_bytes(n: float) -> str:
    """``n`` bytes in binary units: 1048576 -> '1 MiB', 1.9e14 -> '175 TiB'."""
    for unit in ('B', 'KiB', 'MiB', 'GiB', 'TiB', 'PiB'):
        if abs(n) < 1024.0 or unit == 'PiB':
            return f'{n:.3g} {unit}' if unit != 'B' else f'{int(n)} B'
        n /= 1024.0
    raise AssertionError  # pragma: no cover


@dataclass(frozen=True)
class Limit:
    """One bound: its environment variable, default and unit (``bytes`` or a count)."""

    env: str  # the environment variable that sets it
    default: int
    unit: str  # 'bytes', or what is counted ('levels', 'elements', 'digits')
    doc: str

    @property
    def value(self) -> int:
        """The limit in force: the environment variable if set, else the default.

        Raises
        ------
        ConfigError
            The variable is set but is not a positive integer.
        """
        text = os.environ.get(self.env)
        if text is None or not text.strip():
            return self.default
        try:
            value = int(text.strip())
        except ValueError:
            value = 0
        if value <= 0:
            msg = f'environment variable {self.env}={text!r}: expected a positive integer'
            raise ConfigError(msg)
        return value

    def show(self, n: float) -> str:
        """``n`` in this limit's unit."""
        if self.unit == 'bytes':
            return human_bytes(n)
        return f'{int(n)} {self.unit}' if n == int(n) else f'{n:.4g} {self.unit}'

    def exceeded(self, what: str, got: float) -> str:
        """The refusal: ``<what> is <got>, above the limit <limit> (<env>; set it to allow
        more)``, for the caller to raise with its own prefix and error type."""
        return (f'{what} is {self.show(got)}, above the limit of {self.show(self.value)} '
                f'({self.env}; set it to allow more)')


EXPERIMENT_BYTES = Limit('CARTPEND_MAX_EXPERIMENT_BYTES', 1 << 20, 'bytes',
                         'an experiment file, a --set value, a bag\'s experiment message')
YAML_DEPTH = Limit('CARTPEND_MAX_YAML_DEPTH', 32, 'levels',
                   'nesting of mappings and lists in an experiment file')
LIST_LENGTH = Limit('CARTPEND_MAX_LIST_LENGTH', 10_000, 'elements',
                    'elements of one list in an experiment file')
TABLE_BYTES = Limit('CARTPEND_MAX_TABLE_BYTES', 1 << 30, 'bytes',
                    'a run table in memory: steps x columns x 8 bytes')
TABLE_FILE_BYTES = Limit('CARTPEND_MAX_TABLE_FILE_BYTES', 4 << 30, 'bytes',
                         'a table.csv read back')
CSV_HEADER_BYTES = Limit('CARTPEND_MAX_CSV_HEADER_BYTES', 64 << 10, 'bytes',
                         'the header line of a table.csv')
JSON_BYTES = Limit('CARTPEND_MAX_JSON_BYTES', 1 << 20, 'bytes', 'a metrics.json')
JSON_DEPTH = Limit('CARTPEND_MAX_JSON_DEPTH', 32, 'levels', 'nesting of a metrics.json')
JSON_DIGITS = Limit('CARTPEND_MAX_JSON_DIGITS', 100, 'digits',
                    'digits of one integer in a metrics.json')
METADATA_BYTES = Limit('CARTPEND_MAX_METADATA_BYTES', 1 << 20, 'bytes',
                       'a bag\'s metadata.yaml and its MCAP rosbag2 metadata record')
CHUNK_BYTES = Limit('CARTPEND_MAX_CHUNK_BYTES', 256 << 20, 'bytes',
                    'an MCAP record, and a chunk once decompressed')

LIMITS: tuple[Limit, ...] = (
    EXPERIMENT_BYTES, YAML_DEPTH, LIST_LENGTH, TABLE_BYTES, TABLE_FILE_BYTES, CSV_HEADER_BYTES,
    JSON_BYTES, JSON_DEPTH, JSON_DIGITS, METADATA_BYTES, CHUNK_BYTES)
"""Every limit, in the order of the module's table."""


def read_limited(path: str | os.PathLike[str], limit: Limit, what: str,
                 error: type[InputError] = ConfigError) -> bytes:
    """The bytes of a file, refused above ``limit`` before they are read.

    The size is checked with ``fstat`` first (a 2 GB sparse file is refused without reading
    it) and the read stops one byte past the limit (a FIFO or a file that grows).

    Raises
    ------
    InputError
        (of type ``error``) ``path: <what> is N, above the limit ...``.
    OSError
        The file cannot be opened or read.
    """
    cap = limit.value
    with open(path, 'rb') as f:
        size = os.fstat(f.fileno()).st_size
        if size > cap:
            raise error(f'{os.fspath(path)}: {limit.exceeded(what, size)}')
        data = f.read(cap + 1)
    if len(data) > cap:
        raise error(f'{os.fspath(path)}: {limit.exceeded(what, len(data))}')
    return data
