"""Experiment files: load, validate, override, dump, document (interfaces.md, "Experiment files").

One file is one experiment and, at the same time, a valid ROS 2 parameters file for every node:
the shared values (``dt``, ``duration``, ``mode``, ``seed``, ``e0``, ``robot.*``, ``reference.*``)
under ``/**: ros__parameters:``, each node's own under ``<node>: ros__parameters:``. Nested
mappings are how a parameters file spells dotted names, so ``plant: ros__parameters: disturbance:
type: none`` is the parameter ``plant.disturbance.type`` (the plant node's ``disturbance.type``).

The schema is not written here: it is derived from the fields and metadata of the frozen
dataclasses of :mod:`cartpend_ros.core.params` (a nested dataclass becomes a dotted prefix), so a
parameter is declared exactly once.

Typing follows rcl (``rcl_yaml_param_parser``), which is what ``--ros-args --params-file`` uses,
and everything that rcl and PyYAML would read differently is refused with the fix: ``1e-3`` (rcl:
a double, PyYAML: a string; write ``1.0e-3``), ``y`` and ``n`` (rcl: bools), ``010`` and ``0x1F``
(integers in bases other than 10), ``1_000``, non-finite numbers. The file is strict about
integers and doubles because rcl types ``60`` as an integer, which a double parameter rejects:
write ``60.0``. Overrides given from Python, ``--set`` and node parameters are values rather than
rcl text, so there an integer is accepted for a double (``--set duration=60`` means 60.0).

The YAML is read as an event stream (``yaml.parse`` with the safe loader) and never composed or
constructed: tags, anchors and aliases are refused before any value exists, and nothing is
evaluated.
"""

from __future__ import annotations

import argparse
import array
import dataclasses
import difflib
import json
import math
import numbers
import re
import sys
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Literal, TypeAlias

import yaml

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.core.params import NODE_NAMES, Experiment, n_features

__all__ = [
    'OVERRIDE_NAME',
    'SHARED',
    'ExperimentTemplate',
    'ParamSpec',
    'dump_experiment',
    'experiment_from_dict',
    'experiment_from_node_parameters',
    'experiment_from_text',
    'format_float',
    'load_experiment',
    'node_parameters',
    'parameter_specs',
    'parameter_table',
    'parse_override',
    'rcl_scalar',
    'render_parameter_docs',
    'to_flat',
]

#: The section of the values every node reads.
SHARED = '/**'

Kind: TypeAlias = Literal['double', 'integer', 'bool', 'string']
Scalar: TypeAlias = bool | int | float | str

_KINDS: dict[object, Kind] = {float: 'double', int: 'integer', bool: 'bool', str: 'string'}
_NOUNS: dict[Kind, str] = {'double': 'a number', 'integer': 'an integer', 'bool': 'a bool',
                           'string': 'a string'}
# List-length rules across fields: the activation and centres that fix the number of features.
_FEATURE_RULES = {'n_ctrl': 'ismc_controller', 'n_att': 'fdi_attacker.attack'}
# Parameters rclpy declares on every node by itself; a node's parameter dump may include them.
_ROS_OWN = frozenset({'use_sim_time', 'start_type_description_service'})


# --------------------------------------------------------------------------------------------
# The schema, derived from the dataclasses


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of an experiment, derived from a field of :mod:`cartpend_ros.core.params`.

    ``name`` is the dotted name used in overrides and tables (``ismc_controller.C``, ``dt``);
    ``section`` is ``/**`` or the node name; ``local`` is the name the node declares
    (``C``, ``dt``, ``attack.type``); ``path`` is the attribute path in :class:`Experiment`.
    """

    name: str
    section: str
    local: str
    path: tuple[str, ...]
    kind: Kind
    is_list: bool
    default: Scalar | tuple[Scalar, ...]
    unit: str
    doc: str
    lo: float | None
    hi: float | None
    lo_open: bool
    hi_open: bool
    choices: tuple[str, ...] | None
    length: int | str | None

    @property
    def ros_type(self) -> str:
        """The ROS 2 parameter type: ``double``, ``integer``, ``bool``, ``string`` or ``...[]``."""
        return f'{self.kind}[]' if self.is_list else self.kind


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_dataclass_type(hint: object) -> bool:
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _walk(cls: type, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], Any, Any]]:
    """Yield (path, field, type hint) of every leaf field, nested dataclasses flattened."""
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get('internal'):
            continue
        hint = hints[f.name]
        if _is_dataclass_type(hint):
            yield from _walk(hint, (*path, f.name))
        else:
            yield (*path, f.name), f, hint


@cache
def parameter_specs() -> tuple[ParamSpec, ...]:
    """Every parameter of an experiment, in file order (shared first, then node by node)."""
    specs: list[ParamSpec] = []
    for path, f, hint in _walk(Experiment, ()):
        name = '.'.join(path)
        if hint in _KINDS:
            kind, is_list = _KINDS[hint], False
        elif typing.get_origin(hint) is tuple and len(typing.get_args(hint)) == 2 \
                and typing.get_args(hint)[1] is Ellipsis and typing.get_args(hint)[0] in _KINDS:
            kind, is_list = _KINDS[typing.get_args(hint)[0]], True
        else:
            msg = f'{name}: unsupported parameter type {hint!r}'
            raise RuntimeError(msg)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        section = path[0] if path[0] in NODE_NAMES else SHARED
        local = '.'.join(path[1:]) if section != SHARED else name
        m = f.metadata
        specs.append(ParamSpec(
            name=name, section=section, local=local, path=path, kind=kind, is_list=is_list,
            default=tuple(default) if is_list else default, unit=m['unit'], doc=m['doc'],
            lo=m['lo'], hi=m['hi'], lo_open=m['lo_open'], hi_open=m['hi_open'],
            choices=m['choices'], length=m['length']))
    shared = {s.local for s in specs if s.section == SHARED}
    for s in specs:
        if s.section != SHARED and s.local in shared:
            msg = f'{s.name}: node parameter {s.local!r} collides with the shared one'
            raise RuntimeError(msg)
    return tuple(specs)


@cache
def _by_name() -> dict[str, ParamSpec]:
    return {s.name: s for s in parameter_specs()}


@cache
def _node_locals() -> dict[str, tuple[str, ...]]:
    """Local name -> the nodes that have a parameter of that name."""
    out: dict[str, list[str]] = {}
    for s in parameter_specs():
        if s.section != SHARED:
            out.setdefault(s.local, []).append(s.section)
    return {k: tuple(v) for k, v in out.items()}


# --------------------------------------------------------------------------------------------
# Error messages


@dataclass(frozen=True)
class _Where:
    """Where a value came from: a prefix (the file) and a suffix (its line, or 'override')."""

    prefix: str = ''
    suffix: str = ''

    def err(self, label: str, msg: str) -> ConfigError:
        return ConfigError(f'{self.prefix}{label}: {msg}{self.suffix}')

    def at(self, line: int) -> _Where:
        return _Where(self.prefix, f' (line {line})')

    def bare(self, msg: str) -> ConfigError:
        return ConfigError(f'{self.prefix}{msg}{self.suffix}')


def _suggest(name: str, candidates: Sequence[str]) -> str:
    match = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    return f" — did you mean '{match[0]}'?" if match else ''


def _unknown(name: str, where: _Where) -> ConfigError:
    hint = _suggest(name, list(_by_name()))
    if not hint:
        hint = ' (docs/parameters.md lists every parameter)'
    return where.bare(f"unknown parameter '{name}'{hint}")


def _fmt_bound(x: float, kind: Kind) -> str:
    if kind == 'integer' or (float(x).is_integer() and abs(x) < 1e16):
        return str(int(x))
    return repr(float(x))


def _expected(spec: ParamSpec) -> str:
    """'an integer in [1, 1000]', 'a number > 0', "one of 'a', 'b'" ..."""
    if spec.choices is not None:
        return 'one of ' + ', '.join(repr(c) for c in spec.choices)
    return f'{_NOUNS[spec.kind]}{_range_text(spec, leading=" ")}'


def _range_text(spec: ParamSpec, leading: str = '') -> str:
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


def _describe(v: object) -> str:
    if isinstance(v, bool):
        return f'the bool {str(v).lower()}'
    if isinstance(v, str):
        return f'the string {v!r}'
    if isinstance(v, numbers.Integral):
        return f'the integer {int(v)}'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_yaml_scalar(x) if isinstance(x, (bool, int, float, str))
                               else repr(x) for x in v) + ']'
    if v is None:
        return 'null'
    return f'{type(v).__name__} {v!r}'


# --------------------------------------------------------------------------------------------
# rcl's scalar typing (rcl_yaml_param_parser/src/parse.c, get_value)

_RCL_TRUE = frozenset({'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'})
_RCL_FALSE = frozenset({'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off',
                        'OFF'})
_RCL_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan}
for _sign, _val in (('', math.inf), ('+', math.inf), ('-', -math.inf)):
    for _w in ('.inf', '.Inf', '.INF'):
        _RCL_SPECIAL[_sign + _w] = _val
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


def _plain_value(text: str, label: str, where: _Where) -> Scalar:
    """Type a plain scalar by rcl's rules; refuse what PyYAML would read differently."""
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
# The YAML event stream -> a small tree (scalars keep their text and style)


@dataclass(frozen=True)
class _Scalar:
    text: str
    style: Literal['plain', 'quoted', 'block']
    line: int


@dataclass(frozen=True)
class _Seq:
    items: tuple[_Node, ...]
    line: int


@dataclass(frozen=True)
class _Map:
    items: tuple[tuple[_Scalar, _Node], ...]
    line: int


_Node: TypeAlias = _Scalar | _Seq | _Map


def _parse_yaml(text: str, where: _Where) -> _Node | None:
    """One YAML document as a tree; tags, anchors, aliases and a second document refused."""
    try:
        events = list(yaml.parse(text, Loader=yaml.SafeLoader))
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        line = f' (line {mark.line + 1})' if mark is not None else ''
        problem = getattr(exc, 'problem', None) or type(exc).__name__
        raise where.bare(f'not valid YAML: {problem}{line}') from None
    it = iter(events)
    root: _Node | None = None
    seen = False
    for ev in it:
        if isinstance(ev, yaml.DocumentStartEvent):
            if seen:
                raise where.at(_line(ev)).bare(
                    'more than one YAML document: one file is one experiment')
            seen = True
            root = _node(next(it), it, where)
    return root


def _line(ev: yaml.Event) -> int:
    mark = ev.start_mark
    return mark.line + 1 if mark is not None else 0


def _node(ev: yaml.Event, it: Iterator[yaml.Event], where: _Where) -> _Node:
    line = _line(ev)
    here = where.at(line)
    if isinstance(ev, yaml.AliasEvent):
        raise here.bare(f'alias *{ev.anchor} refused: anchors and aliases are not allowed, '
                        'write the value out')
    anchor = getattr(ev, 'anchor', None)
    if anchor is not None:
        raise here.bare(f'anchor &{anchor} refused: anchors and aliases are not allowed, write '
                        'the value out')
    tag = getattr(ev, 'tag', None)
    if tag is not None:
        raise here.bare(f'tag {tag!r} refused: tags are not allowed, values are typed by rcl\'s '
                        'rules (remove the tag)')
    if isinstance(ev, yaml.ScalarEvent):
        style: Literal['plain', 'quoted', 'block']
        if not ev.style:
            style = 'plain'
        elif ev.style in ('"', "'"):
            style = 'quoted'
        else:
            style = 'block'
        return _Scalar(ev.value, style, line)
    if isinstance(ev, yaml.SequenceStartEvent):
        items: list[_Node] = []
        for item in it:
            if isinstance(item, yaml.SequenceEndEvent):
                break
            items.append(_node(item, it, where))
        return _Seq(tuple(items), line)
    if isinstance(ev, yaml.MappingStartEvent):
        pairs: list[tuple[_Scalar, _Node]] = []
        for kev in it:
            if isinstance(kev, yaml.MappingEndEvent):
                break
            key = _node(kev, it, where)
            if not isinstance(key, _Scalar) or not key.text:
                raise here.bare('a key must be a non-empty name')
            pairs.append((key, _node(next(it), it, where)))
        return _Map(tuple(pairs), line)
    raise here.bare(f'unexpected YAML event {type(ev).__name__}')


def _scalar_value(s: _Scalar, label: str, where: _Where) -> Scalar:
    if s.style == 'quoted':
        return s.text
    if s.style == 'block':
        value = rcl_scalar(s.text)
        if not isinstance(value, str):
            raise where.err(label, f'block scalar {s.text!r} is read differently by rcl (the '
                            f'{_kind_of(value)} {value!r}) and PyYAML (a string): write it '
                            'plainly')
        return value
    if s.text == '':
        raise where.err(label, 'no value: write one (null and empty values are not allowed)')
    return _plain_value(s.text, label, where)


def _kind_of(v: Scalar) -> Kind:
    if isinstance(v, bool):
        return 'bool'
    if isinstance(v, int):
        return 'integer'
    if isinstance(v, float):
        return 'double'
    return 'string'


def _node_value(node: _Node, label: str, where: _Where) -> Scalar | list[Scalar]:
    """A parameter value from a scalar or a flat, one-type list, typed by rcl's rules."""
    if isinstance(node, _Scalar):
        return _scalar_value(node, label, where)
    if isinstance(node, _Map):
        raise where.err(label, 'expected a value or a flat list, got a mapping')
    if not node.items:
        raise where.err(label, 'empty list: give at least one value (rcl cannot type an empty '
                        'list)')
    values: list[Scalar] = []
    for item in node.items:
        if isinstance(item, _Seq):
            raise where.err(label, 'nested lists are not allowed: write a matrix as one flat '
                            'list (e.g. rbf_centers: 4 numbers per centre, one after another)')
        if isinstance(item, _Map):
            raise where.err(label, 'a list may hold only values, not mappings')
        values.append(_scalar_value(item, label, where))
    kinds = {_kind_of(v) for v in values}
    if len(kinds) > 1:
        if kinds == {'integer', 'double'}:
            fix = [format_float(float(v)) for v in values]
            how = f"write every number with a decimal point: [{', '.join(fix)}]"
        else:
            how = 'make every element the same type'
        raise where.err(label, f'mixed-type list {_describe(values)} (rcl needs one type per '
                        f'list): {how}')
    return values


# --------------------------------------------------------------------------------------------
# Checking values against the schema


def _check(spec: ParamSpec, value: object, label: str, where: _Where, *, strict: bool,
           element: bool = False) -> Scalar | tuple[Scalar, ...]:
    """Type, choices, range and fixed length of one value; returns it as stored."""
    if not spec.is_list or element:
        return _check_scalar(spec, value, label, where, strict=strict)
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, array.array)):
        raise where.err(label, f'expected a list of {spec.kind}s, got {_describe(value)}')
    items = list(value)
    if not items:
        raise where.err(label, 'empty list: give at least one value (rcl cannot type an empty '
                        'list)')
    if strict and spec.kind == 'double' and any(
            isinstance(v, int) and not isinstance(v, bool) for v in items):
        fix = ', '.join(format_float(float(v)) if isinstance(v, (int, float)) else repr(v)
                        for v in items)
        raise where.err(label, f'expected doubles, got {_describe(items)} (rcl types it as a '
                        f'list of integers): write [{fix}]')
    if isinstance(spec.length, int) and len(items) != spec.length:
        raise where.err(label, f'expected a list of {spec.length} values, got {len(items)}')
    if spec.length == 'rbf' and len(items) % 4:
        raise where.err(label, f'expected 4 numbers per centre (a whole multiple of 4), got '
                        f'{len(items)}')
    return tuple(_check_scalar(spec, v, f'{label}[{i}]', where, strict=strict)
                 for i, v in enumerate(items))


def _check_scalar(spec: ParamSpec, v: object, label: str, where: _Where, *,
                  strict: bool) -> Scalar:
    kind = spec.kind
    if kind == 'bool':
        if not isinstance(v, bool):
            raise where.err(label, f'expected true or false, got {_describe(v)}')
        return v
    if kind == 'string':
        if not isinstance(v, str):
            raise where.err(label, f'expected {_expected(spec)}, got {_describe(v)} (quote it '
                            'to make it a string)')
        if spec.choices is not None and v not in spec.choices:
            hint = _suggest(v, spec.choices)
            raise where.err(label, f'expected {_expected(spec)}, got {v!r}{hint}')
        return v
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise where.err(label, f'expected {_expected(spec)}, got {_describe(v)}')
    if kind == 'integer':
        if not isinstance(v, numbers.Integral):
            fix = f': write {int(v)}' if isinstance(v, float) and v.is_integer() else ''
            raise where.err(label, f'expected {_expected(spec)}, got {_describe(v)}{fix}')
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
        raise where.err(label, f'expected {_expected(spec)}, got {_fmt_value(x, kind)}')
    return x


def _fmt_value(x: float, kind: Kind) -> str:
    return str(int(x)) if kind == 'integer' else format_float(float(x))


# --------------------------------------------------------------------------------------------
# Files -> flat values


def _section_of(key: _Scalar, where: _Where) -> str:
    text = key.text
    if text == SHARED:
        return SHARED
    bare = text[1:] if text.startswith('/') else text
    if bare in NODE_NAMES:
        return bare
    here = where.at(key.line)
    if text in _by_name() or text.split('.')[0] in ('robot', 'reference'):
        raise here.bare(f"'{text}' is outside any section: put shared values under "
                        "'/**: ros__parameters:' and node values under '<node>: "
                        "ros__parameters:'")
    sections = (SHARED, *NODE_NAMES)
    hint = _suggest(bare, NODE_NAMES)
    raise here.bare(f"unknown section '{text}'{hint} (sections: {', '.join(sections)})")


def _leaves(m: _Map, prefix: str) -> Iterator[tuple[str, _Node, int]]:
    for key, val in m.items:
        name = f'{prefix}.{key.text}' if prefix else key.text
        if isinstance(val, _Map):
            yield from _leaves(val, name)
        else:
            yield name, val, key.line


def _resolve(section: str, local: str, where: _Where) -> ParamSpec:
    """The spec a key of a section names, or the error that says where it belongs."""
    by_name = _by_name()
    if section == SHARED:
        spec = by_name.get(local)
        if spec is not None and spec.section == SHARED:
            return spec
        first, _, rest = local.partition('.')
        if first in NODE_NAMES:
            raise where.err(local, f'a shared name may not start with the node name {first!r}: '
                            f"write '{rest}' under '{first}: ros__parameters:'")
        owners = _node_locals().get(local)
        if owners:
            raise where.err(local, f"not a shared parameter but {owners[0]}'s: write it under "
                            f"'{owners[0]}: ros__parameters:'")
        raise _unknown(local, where)
    full = f'{section}.{local}'
    spec = by_name.get(full)
    if spec is not None and spec.section == section:
        return spec
    spec = by_name.get(local)
    if spec is not None and spec.section == SHARED:
        raise where.err(local, f'a shared parameter redefined under {section}: set it once, '
                        "under '/**: ros__parameters:'")
    owners = _node_locals().get(local)
    if owners:
        raise where.bare(f"unknown parameter '{full}' ({local!r} is a parameter of "
                         f"{owners[0]}) — did you mean '{owners[0]}.{local}'?")
    raise _unknown(full, where)


def _file_values(root: _Node | None, where: _Where) -> dict[str, Scalar | tuple[Scalar, ...]]:
    """Flat, checked values (dotted name -> value) of a parsed experiment file."""
    if root is None:
        raise where.bare("empty file: an experiment file has at least '/**: ros__parameters:'")
    if not isinstance(root, _Map):
        raise where.at(root.line).bare(
            "expected a mapping of sections ('/**', 'plant', 'ismc_controller', ...)")
    given: dict[str, Scalar | tuple[Scalar, ...]] = {}
    lines: dict[str, int] = {}
    for key, body in root.items:
        section = _section_of(key, where)
        if not isinstance(body, _Map):
            raise where.at(key.line).bare(f"{key.text}: expected 'ros__parameters:' and a "
                                          'mapping of parameters under it')
        for sub, params in body.items:
            if sub.text != 'ros__parameters':
                raise where.at(sub.line).bare(
                    f"{key.text}: '{sub.text}' is outside ros__parameters: move it under "
                    f"'{key.text}: ros__parameters:'")
            if not isinstance(params, _Map):
                raise where.at(sub.line).bare(
                    f'{key.text}: ros__parameters must be a mapping of parameters')
            for local, node, line in _leaves(params, ''):
                here = where.at(line)
                spec = _resolve(section, local, here)
                if spec.name in given:
                    raise where.err(spec.name, f'set twice (lines {lines[spec.name]} and '
                                    f'{line}): keep one')
                value = _node_value(node, spec.name, here)
                given[spec.name] = _check(spec, value, spec.name, here, strict=True)
                lines[spec.name] = line
    return given


# --------------------------------------------------------------------------------------------
# Overrides


#: An override's key: a dotted parameter name, optionally one element of a list (``NAME[i]``).
OVERRIDE_NAME = re.compile(
    r'(?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)(?:\[(?P<index>[0-9]+)\])?')


def _value_text(text: str, label: str, where: _Where) -> Scalar | list[Scalar]:
    """A value written as YAML text (``--set`` or a str override), typed as in the file."""
    root = _parse_yaml(text, _Where(f'{label}: '))
    if root is None:
        raise where.err(label, "no value: write NAME=VALUE with a value (NAME='' for an empty "
                        'string)')
    return _node_value(root, label, where)


def parse_override(item: str) -> tuple[str, object]:
    """Split a ``--set NAME=VALUE`` argument; VALUE is typed by the file's (rcl's) rules.

    ``'dt=0.0005'`` -> ``('dt', 0.0005)``; ``'ismc_controller.C=[1.0, 2.0, 3.0, 4.0]'`` -> a
    list; ``'ismc_controller.C[1]=16.0'`` -> ``('ismc_controller.C[1]', 16.0)`` (one element);
    ``'duration=60'`` -> ``('duration', 60)``, which an override accepts for a double. The name is
    checked when the override is applied.

    Raises
    ------
    ConfigError
        Not ``NAME=VALUE``, or VALUE is something rcl and PyYAML read differently.
    """
    name, sep, text = item.partition('=')
    name = name.strip()
    if not sep or not OVERRIDE_NAME.fullmatch(name):
        msg = (f'--set {item!r}: expected NAME=VALUE, e.g. --set fdi_attacker.attack.type=none '
               'or --set ismc_controller.C[1]=16.0')
        raise ConfigError(msg)
    return name, _value_text(text.strip(), name, _Where())


def _default(spec: ParamSpec, values: Mapping[str, object], where: _Where) -> object:
    """The default of a parameter not given; a per-feature list adapts to the feature count."""
    if not isinstance(spec.length, str) or spec.length not in _FEATURE_RULES:
        return spec.default
    prefix = _FEATURE_RULES[spec.length]
    psi = values[f'{prefix}.psi']
    centres = values[f'{prefix}.rbf_centers']
    assert isinstance(psi, str) and isinstance(centres, tuple)
    n = n_features(psi, centres)
    default = spec.default
    assert isinstance(default, tuple)
    if len(default) == n:
        return default
    if spec.length == 'n_ctrl' and len(set(default)) == 1:
        return (default[0],) * n
    raise where.err(spec.name, f'{prefix}.psi is rbf with {n} centres, so {spec.name} needs '
                    f'{n} values: set it (its default has {len(default)})')


def _apply(given: dict[str, object], overrides: Mapping[str, object], where: _Where) -> None:
    """Apply overrides (``NAME`` or ``NAME[i]`` -> value) to the given values, in order."""
    for key, raw in overrides.items():
        m = OVERRIDE_NAME.fullmatch(key.strip()) if isinstance(key, str) else None
        if m is None:
            raise where.bare(f'{key!r}: not a parameter name (expected NAME or NAME[i], e.g. '
                             'ismc_controller.C[1])')
        name = m.group('name')
        spec = _by_name().get(name)
        if spec is None:
            raise _unknown(name, where)
        index = m.group('index')
        element = index is not None
        label = f'{name}[{index}]' if element else name
        if element and not spec.is_list:
            raise where.err(label, f'{name} is not a list: write {name}=VALUE')
        value: object = raw
        if isinstance(raw, str) and not (spec.kind == 'string' and (element or not spec.is_list)):
            value = _value_text(raw, label, where)
        checked = _check(spec, value, label, where, strict=False, element=element)
        if not element:
            given[name] = checked
            continue
        current = given.get(name)
        if current is None:
            current = _default(spec, _with_defaults(given, where, features=False), where)
        assert isinstance(current, tuple)
        i = int(typing.cast(str, index))
        if i >= len(current):
            raise where.err(label, f'index out of range: {name} has {len(current)} elements '
                            f'(0 to {len(current) - 1})')
        given[name] = (*current[:i], checked, *current[i + 1:])


# --------------------------------------------------------------------------------------------
# Flat values -> Experiment


def _with_defaults(given: Mapping[str, object], where: _Where, *,
                   features: bool = True) -> dict[str, object]:
    values = dict(given)
    specs = parameter_specs()
    for spec in specs:
        if spec.name not in values and spec.length not in _FEATURE_RULES:
            values[spec.name] = spec.default
    if features:
        for spec in specs:
            if spec.name not in values:
                values[spec.name] = _default(spec, values, where)
    return values


def _seconds_ns(x: float) -> int | None:
    """``x`` s in integer nanoseconds, or None if it is not a whole number of them."""
    ns = round(x * 1e9)
    return ns if math.isclose(ns / 1e9, x, rel_tol=1e-9, abs_tol=1e-15) else None


def _cross_check(values: Mapping[str, object], where: _Where) -> None:
    """The rules that involve more than one parameter (interfaces.md, model.md section 6)."""
    for rule, prefix in _FEATURE_RULES.items():
        psi = typing.cast(str, values[f'{prefix}.psi'])
        centres = typing.cast(tuple[float, ...], values[f'{prefix}.rbf_centers'])
        n = n_features(psi, centres)
        for spec in parameter_specs():
            if spec.length == rule:
                got = len(typing.cast(tuple[float, ...], values[spec.name]))
                if got != n:
                    what = f'{len(centres) // 4} rbf centres' if psi == 'rbf' else f'psi {psi}'
                    raise where.err(spec.name, f'expected {n} values, one per feature ({what}), '
                                    f'got {got}')
    amplitudes = typing.cast(tuple[float, ...], values['reference.amplitudes'])
    frequencies = typing.cast(tuple[float, ...], values['reference.frequencies'])
    if len(amplitudes) != len(frequencies):
        raise where.err('reference.frequencies', f'expected as many values as '
                        f'reference.amplitudes ({len(amplitudes)}), got {len(frequencies)}')
    dt = typing.cast(float, values['dt'])
    dt_ns = _seconds_ns(dt)
    if not dt_ns:
        raise where.err('dt', f'{dt!r} s is not a whole number of nanoseconds: write e.g. '
                        f'{format_float(max(1, round(dt * 1e9)) / 1e9)}')

    def multiple(name: str, x: float) -> None:
        ns = _seconds_ns(x)
        if ns is None or ns % dt_ns:
            k = round(x / dt)
            raise where.err(name, f'{x!r} s is not a whole multiple of dt = {dt!r} s: write '
                            f'e.g. {format_float(k * dt_ns / 1e9)}')

    multiple('duration', typing.cast(float, values['duration']))
    start = typing.cast(float, values['fdi_attacker.attack.start'])
    stop = typing.cast(float, values['fdi_attacker.attack.stop'])
    multiple('fdi_attacker.attack.start', start)
    if stop != -1.0:
        if not stop > start:
            raise where.err('fdi_attacker.attack.stop', f'expected -1 (until the end) or a time '
                            f'after fdi_attacker.attack.start = {start!r} s, got {stop!r}')
        multiple('fdi_attacker.attack.stop', stop)
    multiple('fdi_attacker.attack.shift', typing.cast(float, values['fdi_attacker.attack.shift']))
    if typing.cast(float, values['reference.step_time']) < 0.0:
        raise where.err('reference.step_time', 'expected a time >= 0')


def _construct(cls: type, path: tuple[str, ...], values: Mapping[str, object]) -> Any:
    kwargs: dict[str, object] = {}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get('internal'):
            continue
        hint = hints[f.name]
        p = (*path, f.name)
        kwargs[f.name] = _construct(hint, p, values) if _is_dataclass_type(hint) \
            else values['.'.join(p)]
    return cls(**kwargs)


def _build(given: Mapping[str, object], name: str, where: _Where) -> Experiment:
    values = _with_defaults(given, where)
    _cross_check(values, where)
    exp = _construct(Experiment, (), values)
    assert isinstance(exp, Experiment)
    return dataclasses.replace(exp, name=name)


# --------------------------------------------------------------------------------------------
# Public API: loading


def experiment_from_text(text: str, name: str = 'experiment',
                         overrides: Mapping[str, object] | None = None, *,
                         source: str | None = None) -> Experiment:
    """An experiment from the text of an experiment file.

    Parameters
    ----------
    text : the YAML text (a ROS 2 parameters file, see the module docstring).
    name : the experiment's name (``load_experiment`` uses the file stem).
    overrides : dotted name (``'fdi_attacker.attack.type'``, ``'dt'``) or element
        (``'ismc_controller.C[1]'``) -> value, applied after the file and checked the same way;
        a ``str`` value of a non-string parameter is parsed by the file's rules.
    source : the file name that starts every error message.

    Raises
    ------
    ConfigError
        One line naming the parameter (or the file and line) and saying how to fix it.
    """
    where = _Where(f'{source}: ' if source else '')
    given: dict[str, object] = dict(_file_values(_parse_yaml(text, where), where))
    if overrides:
        _apply(given, overrides, _Where(suffix=' (override)'))
    return _build(given, name, where)


def _read_file(path: str | Path) -> str:
    """The text of an experiment file; ConfigError naming the file if it cannot be read."""
    try:
        return Path(path).read_text(encoding='utf-8')
    except OSError as exc:
        msg = f'{path}: cannot read the experiment file: {exc.strerror or exc}'
        raise ConfigError(msg) from None
    except UnicodeDecodeError:
        msg = f'{path}: not a UTF-8 text file'
        raise ConfigError(msg) from None


def load_experiment(path: str | Path, overrides: Mapping[str, object] | None = None, *,
                    name: str | None = None) -> Experiment:
    """Load an experiment file; its name is the file stem (``config/paper.yaml`` -> ``paper``)
    unless ``name`` is given (a run directory's ``config.yaml`` knows its name only from the
    directory).

    See :func:`experiment_from_text` for ``overrides`` and the errors.
    """
    text = _read_file(path)
    return experiment_from_text(text, name or Path(path).stem, overrides, source=str(path))


class ExperimentTemplate:
    """An experiment file read, parsed and checked once; experiments with overrides built from
    it without re-reading the YAML (about 0.2 ms a sample against 6 ms for load_experiment).

    ``ExperimentTemplate(path, name=name).build(overrides)`` equals
    ``load_experiment(path, overrides, name=name)`` and raises the same errors: an unreadable
    file, bad YAML or a bad value in the file when the template is made; a bad override, or a
    rule across parameters (feature counts, multiples of ``dt``) broken, at :meth:`build`,
    since overrides take part in those rules.
    """

    path: Path
    name: str

    def __init__(self, path: str | Path, *, name: str | None = None) -> None:
        self.path = Path(path)
        self.name = name or self.path.stem
        text = _read_file(path)
        self._where = _Where(f'{path}: ')
        self._given: dict[str, object] = dict(_file_values(_parse_yaml(text, self._where),
                                                           self._where))

    def build(self, overrides: Mapping[str, object] | None = None) -> Experiment:
        """The file's experiment with ``overrides`` applied (see :func:`experiment_from_text`).

        Raises
        ------
        ConfigError
            A bad override, or a rule across parameters the overrides break.
        """
        given = dict(self._given)
        if overrides:
            _apply(given, overrides, _Where(suffix=' (override)'))
        return _build(given, self.name, self._where)

    def __repr__(self) -> str:
        return f'ExperimentTemplate({str(self.path)!r}, name={self.name!r})'


def experiment_from_dict(flat: Mapping[str, object], name: str = 'experiment') -> Experiment:
    """An experiment from dotted names -> Python values (e.g. :func:`to_flat` output).

    Missing names take their defaults; values are checked as overrides are (an int is accepted
    for a double; a str for a non-string parameter is parsed by the file's rules).
    """
    given: dict[str, object] = {}
    _apply(given, flat, _Where())
    return _build(given, name, _Where())


def experiment_from_node_parameters(node: str, values: Mapping[str, object],
                                    name: str = 'experiment') -> Experiment:
    """The experiment a node was given through its ROS parameters (the inverse of
    :func:`node_parameters`).

    ``values`` maps the node's parameter names (``dt``, ``robot.m_c``, ``attack.type``, no node
    prefix) to their values (array.array, list or tuple for arrays); other nodes' sections take
    their defaults, and rclpy's own parameters (``use_sim_time``, ``qos_overrides.*``) are
    ignored. A parameter the node does not have is an error naming it.
    """
    _check_node(node)
    by_name = _by_name()
    given: dict[str, object] = {}
    where = _Where()
    for local, value in values.items():
        if local in _ROS_OWN or local.startswith('qos_overrides.'):
            continue
        spec = by_name.get(local)
        if spec is None or spec.section != SHARED:
            spec = by_name.get(f'{node}.{local}')
        if spec is None:
            cands = [s.local for s in parameter_specs() if s.section in (SHARED, node)]
            hint = _suggest(local, cands)
            msg = f"unknown parameter '{local}' of node {node}{hint}"
            raise ConfigError(msg)
        if isinstance(value, str) and spec.kind != 'string':
            value = _value_text(value, spec.name, where)
        given[spec.name] = _check(spec, value, spec.name, where, strict=False)
    return _build(given, name, where)


def _check_node(node: str) -> None:
    if node not in NODE_NAMES:
        msg = f"unknown node '{node}'{_suggest(node, NODE_NAMES)} (nodes: {', '.join(NODE_NAMES)})"
        raise ConfigError(msg)


# --------------------------------------------------------------------------------------------
# Public API: flat views and dumping


def _get(exp: Experiment, path: tuple[str, ...]) -> object:
    obj: object = exp
    for part in path:
        obj = getattr(obj, part)
    return obj


def _ros_value(v: object) -> object:
    return list(v) if isinstance(v, tuple) else v


def to_flat(exp: Experiment) -> dict[str, object]:
    """Dotted name -> value of every parameter (lists as lists): ``'dt'``, ``'plant.model'``,
    ``'fdi_attacker.attack.type'`` ... :func:`experiment_from_dict` is the inverse."""
    return {s.name: _ros_value(_get(exp, s.path)) for s in parameter_specs()}


def node_parameters(exp: Experiment, node: str) -> dict[str, object]:
    """The ROS parameters a node declares: the shared ones and its own, without the node prefix
    (``dt``, ``robot.m_c``, ..., ``attack.type`` for ``fdi_attacker``); lists as lists."""
    _check_node(node)
    return {s.local: _ros_value(_get(exp, s.path)) for s in parameter_specs()
            if s.section in (SHARED, node)}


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


def _yaml_scalar(v: Scalar) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return format_float(v)
    return v if _plain_ok(v) else json.dumps(v, ensure_ascii=False)


def _yaml_value(v: object) -> str:
    if isinstance(v, (tuple, list)):
        return '[' + ', '.join(_yaml_scalar(x) for x in v) + ']'
    assert isinstance(v, (bool, int, float, str))
    return _yaml_scalar(v)


def _comment(spec: ParamSpec) -> str:
    if spec.unit != '-':
        return spec.unit
    if spec.choices is not None:
        return ' | '.join(spec.choices)
    return '-'


def dump_experiment(exp: Experiment, *, header: str | None = None, docs: bool = False) -> str:
    """The experiment as an experiment file: it loads back to an equal :class:`Experiment`.

    Shared values under ``/**: ros__parameters:``, each node's under its name, sub-dataclasses as
    nested mappings; the unit of every value in a comment beside it (``docs``: each parameter's
    meaning in a comment line above it). Doubles are written with ``repr`` (exact round trip)
    and always with a ``.``, ``1.0e-05`` rather than ``1e-05``.
    """
    if header is None:
        header = (f"Experiment '{exp.name}' (cartpend_ros): a ROS 2 parameters file for every "
                  'node.')
    lines = [f'# {h}'.rstrip() for h in header.splitlines()]
    specs = parameter_specs()
    for section in (SHARED, *NODE_NAMES):
        if lines:
            lines.append('')
        lines += [f'{section}:', '  ros__parameters:']
        prev: list[str] = []
        for spec in specs:
            if spec.section != section:
                continue
            *groups, leaf = spec.local.split('.')
            common = 0
            while common < min(len(prev), len(groups)) and prev[common] == groups[common]:
                common += 1
            for j in range(common, len(groups)):
                lines.append(f'{"  " * (2 + j)}{groups[j]}:')
            prev = groups
            indent = '  ' * (2 + len(groups))
            if docs:
                lines.append(f'{indent}# {spec.doc}')
            value = _yaml_value(_get(exp, spec.path))
            lines.append(f'{indent}{leaf}: {value}  # {_comment(spec)}')
    return '\n'.join(lines) + '\n'


# --------------------------------------------------------------------------------------------
# Public API: the parameter table (docs/parameters.md)


def _length_text(spec: ParamSpec) -> str:
    if isinstance(spec.length, int):
        return f'{spec.length} values'
    return {'n_ctrl': 'one per controller feature (psi, rbf_centers)',
            'n_att': 'one per attacker feature (attack.psi, attack.rbf_centers)',
            'rbf': '4 per centre', 'multisine': 'amplitudes and frequencies equally long',
            'any': 'at least one'}.get(str(spec.length), '') if spec.length else ''


def parameter_table() -> list[dict[str, str]]:
    """One row per parameter: name, section, type, unit, default, range (or choices), doc."""
    rows = []
    for spec in parameter_specs():
        if spec.choices is not None:
            allowed = ' | '.join(spec.choices)
        else:
            allowed = _range_text(spec)
            if spec.is_list and allowed:
                allowed = f'each {allowed}'
        length = _length_text(spec)
        if length:
            allowed = f'{allowed}; {length}' if allowed else length
        rows.append({'name': spec.name, 'section': spec.section, 'type': spec.ros_type,
                     'unit': spec.unit, 'default': _yaml_value(spec.default),
                     'range': allowed or '-', 'doc': spec.doc})
    return rows


def render_parameter_docs() -> str:
    """The Markdown text of docs/parameters.md (regenerate: python -m cartpend_ros.experiment)."""
    def cell(s: str) -> str:
        return s.replace('|', '\\|')

    out = [
        '# Experiment parameters',
        '',
        '<!-- Generated by `python -m cartpend_ros.experiment docs/parameters.md` from',
        '     cartpend_ros/core/params.py; do not edit by hand. -->',
        '',
        'Every parameter of an experiment file. Shared values (no node prefix) go under',
        '`/**: ros__parameters:`; a name `plant.model` is the parameter `model` under',
        '`plant: ros__parameters:` (and `fdi_attacker.attack.type` is `attack: type:` there).',
        'The same dotted names work with `--set NAME=VALUE`, and `--set NAME[i]=VALUE` sets one',
        'element of a list.',
        '',
        'Values are typed by rcl\'s rules: write doubles with a decimal point (`0.001`,',
        '`1.0e-3`, `60.0`), integers in base 10, lists flat and of one type. Per-feature lists',
        '(`ismc_controller.Phi`, `ismc_controller.W_hat0`) default to one value per feature;',
        '`fdi_attacker.attack.W` must be given when the attacker has other than 4 features.',
        '`dt` is a whole number of nanoseconds; `duration` and `fdi_attacker.attack.start`,',
        '`stop` and `shift` are whole multiples of `dt`.',
        '',
        '| name | type | unit | default | range / choices | meaning |',
        '|---|---|---|---|---|---|',
    ]
    for row in parameter_table():
        out.append(f"| `{row['name']}` | {row['type']} | {cell(row['unit'])} | "
                   f"`{cell(row['default'])}` | {cell(row['range'])} | {cell(row['doc'])} |")
    return '\n'.join(out) + '\n'


def main(argv: Sequence[str] | None = None) -> int:
    """Write docs/parameters.md (or print it); ``--check`` exits 1 if the file is out of date."""
    parser = argparse.ArgumentParser(prog='python -m cartpend_ros.experiment',
                                     description='Generate the parameter table.')
    parser.add_argument('output', nargs='?', help='file to write (default: standard output)')
    parser.add_argument('--check', action='store_true',
                        help='only check that OUTPUT is up to date')
    args = parser.parse_args(argv)
    text = render_parameter_docs()
    if args.output is None:
        sys.stdout.write(text)
        return 0
    out = Path(args.output)
    if args.check:
        current = out.read_text(encoding='utf-8') if out.exists() else ''
        if current != text:
            print(f'{out} is out of date: run python -m cartpend_ros.experiment {out}',
                  file=sys.stderr)
            return 1
        return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding='utf-8', newline='\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
