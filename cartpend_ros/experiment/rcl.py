"""Scalars as rcl types them, and text that rcl and PyYAML both read back as the same value.

rcl (``rcl_yaml_param_parser/src/parse.c``, ``get_value``) types an unquoted scalar as a bool if
it is one of its words, an integer if ``strtol(text, &end, 0)`` consumes it, a double if
``strtod`` does, else a string; PyYAML's safe loader follows YAML 1.1's implicit resolvers. The
two disagree on ``1e-3``, ``y``, ``010``, ``0x1F``, ``1_000``, ``.inf`` ...: :func:`plain_value`
refuses every disagreement with the fix, and :func:`yaml_scalar` writes only text they agree on.
"""

from __future__ import annotations

import json
import math
import re
import sys
from functools import cache

import yaml

from cartpend_ros.experiment.errors import Where
from cartpend_ros.experiment.schema import Scalar

__all__ = [
    'format_float',
    'plain_value',
    'rcl_scalar',
    'yaml_scalar',
    'yaml_value',
]

# --------------------------------------------------------------------------------------------
# rcl's reading

_RCL_TRUE = frozenset({'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'})
_RCL_FALSE = frozenset({'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off',
                        'OFF'})
_RCL_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan} | {
    sign + word: value
    for sign, value in (('', math.inf), ('+', math.inf), ('-', -math.inf))
    for word in ('.inf', '.Inf', '.INF')}
_WS = r'[ \t\n\v\f\r]*'
# strtol(value, &end, 0): decimal, 0x hexadecimal or 0 octal, consumed to the end.
_STRTOL = re.compile(_WS + r'([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
# strtod: decimal, hexadecimal floating point, inf/infinity/nan (glibc, "C" locale).
_STRTOD_DEC = re.compile(_WS + r'[+-]?(?:([0-9]+)\.?([0-9]*)|\.([0-9]+))(?:[eE][+-]?[0-9]+)?')
_STRTOD_HEX = re.compile(
    _WS + r'[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?')
_STRTOD_WORD = re.compile(_WS + r'[+-]?(?:inf(?:inity)?|nan(?:\([0-9A-Za-z_]*\))?)', re.I)
_DECIMAL_INT = re.compile(r'[+-]?(?:0|[1-9][0-9]*)')


def _strtod(text: str) -> float | None:
    """strtod consuming all of ``text`` without ERANGE, else None."""
    if _STRTOD_DEC.fullmatch(text):
        value = float(text.strip(' \t\n\v\f\r'))
        mantissa = re.split('[eE]', text)[0]
        nonzero = any(c in '123456789' for c in mantissa)
        # glibc sets ERANGE on overflow and on underflow to zero or a subnormal.
        if math.isinf(value) or (nonzero and abs(value) < sys.float_info.min):
            return None
        return value
    if _STRTOD_HEX.fullmatch(text):
        value = float.fromhex(text.strip(' \t\n\v\f\r'))
        if math.isinf(value) or (value != 0.0 and abs(value) < sys.float_info.min):
            return None
        return value
    if _STRTOD_WORD.fullmatch(text):
        word = text.strip(' \t\n\v\f\r')
        value = math.nan if 'n' in word.lower().lstrip('+-')[:1] else math.inf
        return -value if word.startswith('-') else value
    return None


def rcl_scalar(text: str, *, quoted: bool = False) -> Scalar:
    """The value rcl gives a YAML scalar: bool, 64-bit integer, double or string.

    Mirrors ``get_value`` of rcl_yaml_param_parser: a quoted scalar is a string; otherwise a
    bool if it is one of rcl's words (``true``, ``yes``, ``on``, ``y`` ... in three cases), an
    integer if ``strtol(text, &end, 0)`` consumes it all (so ``0x1F`` and ``010`` are integers),
    a double if ``strtod`` does (so ``1e-3``, ``inf`` and ``0x1p3`` are doubles; out of range is
    a string), else a string.
    """
    if quoted:
        return text
    if text in _RCL_TRUE:
        return True
    if text in _RCL_FALSE:
        return False
    m = _STRTOL.fullmatch(text)
    if m:
        digits = m.group(2)
        if digits.lower().startswith('0x'):
            value = int(digits, 16)
        elif digits.startswith('0'):
            value = int(digits, 8)
        else:
            value = int(digits)
        value = -value if m.group(1) == '-' else value
        if -(2**63) <= value < 2**63:
            return value
    if text in _RCL_SPECIAL:
        return _RCL_SPECIAL[text]
    d = _strtod(text)
    return text if d is None else d


# --------------------------------------------------------------------------------------------
# PyYAML's reading of a plain scalar (YAML 1.1 implicit resolvers), to refuse disagreements


@cache
def _resolver() -> yaml.resolver.Resolver:
    return yaml.resolver.Resolver()


def _pyyaml_plain(text: str) -> tuple[str, object]:
    """(kind, value) PyYAML's safe loader gives a plain scalar: str, int, float, bool, null..."""
    tag: str = _resolver().resolve(  # type: ignore[no-untyped-call]
        yaml.ScalarNode, text, (True, False))
    kind = tag.rsplit(':', 1)[-1]
    node = yaml.ScalarNode(tag, text)
    constructor = yaml.constructor.SafeConstructor()
    if kind == 'int':
        return kind, constructor.construct_yaml_int(node)
    if kind == 'float':
        return kind, constructor.construct_yaml_float(node)
    if kind == 'bool':
        return kind, constructor.construct_yaml_bool(node)
    if kind == 'null':
        return kind, None
    return kind, text


_A_KIND = {'str': 'a string', 'int': 'an integer', 'float': 'a double', 'bool': 'a bool',
           'null': 'null', 'timestamp': 'a timestamp', 'merge': 'a merge key',
           'value': 'a value key'}


def _float_fix(text: str, value: float) -> str:
    """How to write a double so that rcl and PyYAML agree: 1e-3 -> 1.0e-3, -.5 -> -0.5."""
    m = re.fullmatch(r'([+-]?)([0-9]*)\.?([0-9]*)(?:([eE])([+-]?)([0-9]+))?', text)
    if m is None or not (m.group(2) or m.group(3)):
        return format_float(value)
    sign, whole, frac, e, esign, exp = m.groups()
    out = f'{"-" if sign == "-" else ""}{int(whole) if whole else 0}.{frac or "0"}'
    if e:
        out += f'{e}{esign or "+"}{exp}'
    return out


# A decimal double both read alike (PyYAML's float needs the point and a signed exponent; rcl's
# strtol stops at the point): the usual element of a long list, typed without the full rules.
_PLAIN_DOUBLE = re.compile(r'[+-]?[0-9]+\.[0-9]+(?:[eE][+-][0-9]+)?')


def plain_value(text: str, label: str, where: Where) -> Scalar:
    """Type a plain scalar by rcl's rules; refuse what PyYAML would read differently."""
    if _PLAIN_DOUBLE.fullmatch(text):
        x = float(text)
        if sys.float_info.min <= abs(x) < math.inf:  # else: zero, ERANGE, non-finite below
            return x
    value = rcl_scalar(text)
    pkind, pvalue = _pyyaml_plain(text)
    if pkind == 'null':
        raise where.err(label, f'null value {text!r}: write a value (null, ~ and empty values '
                        'are not allowed)')
    if isinstance(value, float) and not math.isfinite(value):
        raise where.err(label, f'non-finite value {text!r}: write a finite number')
    if isinstance(value, bool):
        if pkind != 'bool':
            word = 'true' if value else 'false'
            raise where.err(label, f'{text!r} is read differently by rcl (the bool {word}) and '
                            f'PyYAML (a string): write {word}, or quote it ({text!r}) for a '
                            'string')
        return value
    if isinstance(value, int):
        if not _DECIMAL_INT.fullmatch(text):
            raise where.err(label, f'{text!r} is not a base-10 integer (rcl reads {value}): '
                            f'write {value}')
        return value
    if isinstance(value, float):
        if pkind == 'float' and pvalue == value:
            return value
        if pkind == 'int':
            raise where.err(label, f'{text!r} is out of the 64-bit integer range (rcl reads the '
                            f'double {value!r})')
        fix = _float_fix(text, value)
        raise where.err(label, f'{text!r} is read differently by rcl (the double {value!r}) and '
                        f'PyYAML ({_A_KIND.get(pkind, pkind)}): write {fix}')
    if pkind == 'str':
        return value
    if pkind in ('int', 'float'):
        how = f'write {pvalue!r} if you mean the number, or quote it if you mean a string'
    else:
        how = 'quote it if you mean a string'
    raise where.err(label, f'{text!r} is read differently by rcl (a string) and PyYAML '
                    f'({_A_KIND.get(pkind, pkind)}): {how}')


# --------------------------------------------------------------------------------------------
# Writing values both read back as themselves


def format_float(x: float) -> str:
    """repr, with a '.' in the mantissa so rcl and PyYAML both read a double: 1e-05 -> 1.0e-05."""
    r = repr(float(x))
    if 'e' in r:
        mantissa, exp = r.split('e')
        if '.' not in mantissa:
            r = f'{mantissa}.0e{exp}'
    elif '.' not in r:
        r += '.0'
    return r


def _plain_ok(s: str) -> bool:
    """Whether ``s`` can be written unquoted (in a flow list too) and read back as itself."""
    if not s or s != s.strip() or not isinstance(rcl_scalar(s), str):
        return False
    if _pyyaml_plain(s)[0] != 'str':
        return False
    try:
        events = list(yaml.parse(f'[{s}]', Loader=yaml.SafeLoader))
    except yaml.YAMLError:
        return False
    scalars = [e for e in events if isinstance(e, yaml.ScalarEvent)]
    return (len(scalars) == 1 and scalars[0].value == s and not scalars[0].style
            and scalars[0].tag is None and scalars[0].anchor is None
            and not any(isinstance(e, yaml.AliasEvent) for e in events))


def yaml_scalar(v: Scalar) -> str:
    """A value as YAML text: plain where that reads back as itself, else a JSON string."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return format_float(v)
    return v if _plain_ok(v) else json.dumps(v, ensure_ascii=False)


def yaml_value(v: object) -> str:
    """A value or a list of values (a flow list ``[a, b]``) as YAML text."""
    if isinstance(v, (tuple, list)):
        return '[' + ', '.join(yaml_scalar(x) for x in v) + ']'
    assert isinstance(v, (bool, int, float, str))
    return yaml_scalar(v)
