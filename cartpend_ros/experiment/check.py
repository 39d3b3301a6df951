"""One value against its parameter's schema: type, choices, range and fixed list length.

``strict`` is the file's rule (rcl types ``60`` as an integer, which a double parameter rejects);
overrides, ``--set`` and node parameters are values rather than rcl text, so there an integer is
accepted for a double.
"""

from __future__ import annotations

import array
import math
import numbers

from cartpend_ros.experiment.errors import Where, suggest
from cartpend_ros.experiment.phrases import describe, expected
from cartpend_ros.experiment.rcl import format_float
from cartpend_ros.experiment.schema import Kind, ParamSpec, Scalar

__all__ = ['check_value']


def check_value(spec: ParamSpec, value: object, label: str, where: Where, *, strict: bool,
                element: bool = False) -> Scalar | tuple[Scalar, ...]:
    """Type, choices, range and fixed length of one value (``element``: one element of a list);
    returns it as stored (a list as a tuple, an integer for a double as a float)."""
    if not spec.is_list or element:
        return _check_scalar(spec, value, label, where, strict=strict)
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, array.array)):
        raise where.err(label, f'expected a list of {spec.kind}s, got {describe(value)}')
    items = list(value)
    if not items:
        raise where.err(label, 'empty list: give at least one value (rcl cannot type an empty '
                        'list)')
    if strict and spec.kind == 'double' and any(
            isinstance(v, int) and not isinstance(v, bool) for v in items):
        fix = ', '.join(format_float(float(v)) if isinstance(v, (int, float)) else repr(v)
                        for v in items)
        raise where.err(label, f'expected doubles, got {describe(items)} (rcl types it as a '
                        f'list of integers): write [{fix}]')
    if isinstance(spec.length, int) and len(items) != spec.length:
        raise where.err(label, f'expected a list of {spec.length} values, got {len(items)}')
    if spec.length == 'rbf' and len(items) % 4:
        raise where.err(label, f'expected 4 numbers per centre (a whole multiple of 4), got '
                        f'{len(items)}')
    return tuple(_check_scalar(spec, v, f'{label}[{i}]', where, strict=strict)
                 for i, v in enumerate(items))


def _check_scalar(spec: ParamSpec, v: object, label: str, where: Where, *,
                  strict: bool) -> Scalar:
    kind = spec.kind
    if kind == 'bool':
        if not isinstance(v, bool):
            raise where.err(label, f'expected true or false, got {describe(v)}')
        return v
    if kind == 'string':
        if not isinstance(v, str):
            raise where.err(label, f'expected {expected(spec)}, got {describe(v)} (quote it '
                            'to make it a string)')
        if spec.choices is not None and v not in spec.choices:
            hint = suggest(v, spec.choices)
            raise where.err(label, f'expected {expected(spec)}, got {v!r}{hint}')
        return v
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise where.err(label, f'expected {expected(spec)}, got {describe(v)}')
    if kind == 'integer':
        if not isinstance(v, numbers.Integral):
            fix = f': write {int(v)}' if isinstance(v, float) and v.is_integer() else ''
            raise where.err(label, f'expected {expected(spec)}, got {describe(v)}{fix}')
        x: float = int(v)
    else:
        if isinstance(v, numbers.Integral) and strict:
            raise where.err(label, f'expected a double, got the integer {int(v)}: write '
                            f'{int(v)}.0 (rcl types {int(v)} as an integer, which a double '
                            'parameter rejects)')
        x = float(v)
        if not math.isfinite(x):
            raise where.err(label, f'expected a finite number, got {x!r}')
    lo, hi = spec.lo, spec.hi
    ok = (lo is None or (x > lo if spec.lo_open else x >= lo)) and \
         (hi is None or (x < hi if spec.hi_open else x <= hi))
    if not ok:
        raise where.err(label, f'expected {expected(spec)}, got {_fmt_value(x, kind)}')
    return x


def _fmt_value(x: float, kind: Kind) -> str:
    return str(int(x)) if kind == 'integer' else format_float(float(x))
