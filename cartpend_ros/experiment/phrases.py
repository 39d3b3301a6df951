"""A parameter's allowed values and a given value in words, for error messages and the table.

``expected(spec)`` reads 'an integer in [1, 1000]', 'a number > 0' or "one of 'a', 'b'";
``describe(value)`` reads 'the string 'x'', 'the integer 60', '[1.0, 2.0]'.
"""

from __future__ import annotations

import numbers

from cartpend_ros.experiment.rcl import yaml_scalar
from cartpend_ros.experiment.schema import Kind, ParamSpec

__all__ = ['describe', 'expected', 'range_text']

_NOUNS: dict[Kind, str] = {'double': 'a number', 'integer': 'an integer', 'bool': 'a bool',
                           'string': 'a string'}


def _fmt_bound(x: float, kind: Kind) -> str:
    if kind == 'integer' or (float(x).is_integer() and abs(x) < 1e16):
        return str(int(x))
    return repr(float(x))


def expected(spec: ParamSpec) -> str:
    """'an integer in [1, 1000]', 'a number > 0', "one of 'a', 'b'" ..."""
    if spec.choices is not None:
        return 'one of ' + ', '.join(repr(c) for c in spec.choices)
    return f'{_NOUNS[spec.kind]}{range_text(spec, leading=" ")}'


def range_text(spec: ParamSpec, leading: str = '') -> str:
    """The range of a number, ``'in [0, 1)'``, ``'> 0'``, ``'<= 5'``; ``''`` if unbounded."""
    lo, hi = spec.lo, spec.hi
    if lo is not None and hi is not None:
        left = '(' if spec.lo_open else '['
        right = ')' if spec.hi_open else ']'
        return f'{leading}in {left}{_fmt_bound(lo, spec.kind)}, {_fmt_bound(hi, spec.kind)}{right}'
    if lo is not None:
        return f'{leading}{">" if spec.lo_open else ">="} {_fmt_bound(lo, spec.kind)}'
    if hi is not None:
        return f'{leading}{"<" if spec.hi_open else "<="} {_fmt_bound(hi, spec.kind)}'
    return ''


def describe(v: object) -> str:
    """A value as an error message names it: 'the bool true', 'the integer 60', '[1.0, 2]'."""
    if isinstance(v, bool):
        return f'the bool {str(v).lower()}'
    if isinstance(v, str):
        return f'the string {v!r}'
    if isinstance(v, numbers.Integral):
        return f'the integer {int(v)}'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(yaml_scalar(x) if isinstance(x, (bool, int, float, str))
                               else repr(x) for x in v) + ']'
    if v is None:
        return 'null'
    return f'{type(v).__name__} {v!r}'
