"""The YAML of an experiment file as a small tree whose scalars keep their text and style.

The text is read as an event stream (``yaml.parse`` with the safe loader) and never composed or
constructed: tags, anchors and aliases are refused before any value exists, and nothing is
evaluated. :func:`node_value` then types a value (a scalar or a flat list) by rcl's rules.

The events come from libyaml when PyYAML has it (about 8 times less CPU than its pure-Python
parser: 0.6 s against 5.1 s for a list of 200,000 numbers). Text libyaml refuses is parsed again
by the pure-Python parser, which says why in PyYAML's words (and refuses nesting over
``CARTPEND_MAX_YAML_DEPTH`` where it crosses it: libyaml scans a flow of ``[`` ahead, up to its own
limit of 1,000, before the first event).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal, TypeAlias

import yaml

from cartpend_ros.experiment.errors import Where
from cartpend_ros.experiment.limits import EXPERIMENT_BYTES, LIST_LENGTH, YAML_DEPTH
from cartpend_ros.experiment.phrases import describe
from cartpend_ros.experiment.rcl import format_float, plain_value, rcl_scalar
from cartpend_ros.experiment.schema import Kind, Scalar

__all__ = ['YamlMap', 'YamlNode', 'YamlScalar', 'YamlSeq', 'node_value', 'parse_yaml']


@dataclass(frozen=True)
class YamlScalar:
    """A scalar's text as written, how it was written, and its line (1-based)."""

    text: str
    style: Literal['plain', 'quoted', 'block']
    line: int


@dataclass(frozen=True)
class YamlSeq:
    """A sequence (block or flow) and the line it starts on."""

    items: tuple[YamlNode, ...]
    line: int


@dataclass(frozen=True)
class YamlMap:
    """A mapping, its keys in file order, and the line it starts on."""

    items: tuple[tuple[YamlScalar, YamlNode], ...]
    line: int


YamlNode: TypeAlias = YamlScalar | YamlSeq | YamlMap


def parse_yaml(text: str, where: Where) -> YamlNode | None:
    """One YAML document as a tree; tags, anchors, aliases and a second document refused.

    The events are consumed as the parser makes them, so a list longer than
    ``CARTPEND_MAX_LIST_LENGTH`` or nesting deeper than ``CARTPEND_MAX_YAML_DEPTH``
    (:mod:`~cartpend_ros.experiment.limits`) is refused where it crosses the limit, before
    the rest of the text is parsed.
    """
    size = len(text.encode('utf-8', 'surrogatepass'))
    if size > EXPERIMENT_BYTES.value:
        raise where.bare(EXPERIMENT_BYTES.exceeded('the text', size))
    if _FAST is not None:
        try:
            return _tree(text, where, _FAST)
        except _LibyamlError:
            pass
    return _tree(text, where, yaml.SafeLoader)


class _LibyamlError(Exception):
    """libyaml refused the text (the pure-Python parser then says why)."""


def _tree(text: str, where: Where, loader: type) -> YamlNode | None:
    bounds = _Bounds(YAML_DEPTH.value, LIST_LENGTH.value)
    it = _events(text, where, loader)
    root: YamlNode | None = None
    seen = False
    for ev in it:
        if isinstance(ev, yaml.DocumentStartEvent):
            if seen:
                raise where.at(_line(ev)).bare(
                    'more than one YAML document: one file is one experiment')
            seen = True
            root = _node(next(it), it, where, bounds, 1)
    return root


@dataclass(frozen=True)
class _Bounds:
    depth: int
    length: int


_FAST: type | None = getattr(yaml, 'CSafeLoader', None)  # libyaml's, if PyYAML was built with it


def _events(text: str, where: Where, loader: type) -> Iterator[yaml.Event]:
    """The parser's events, one at a time; a syntax error as ConfigError (as :class:`_LibyamlError`
    from libyaml's parser)."""
    events = yaml.parse(text, Loader=loader)
    while True:
        try:
            ev = next(events)
        except StopIteration:
            return
        except yaml.YAMLError as exc:
            if loader is _FAST:
                raise _LibyamlError from None
            mark = getattr(exc, 'problem_mark', None)
            line = f' (line {mark.line + 1})' if mark is not None else ''
            problem = getattr(exc, 'problem', None) or type(exc).__name__
            raise where.bare(f'not valid YAML: {problem}{line}') from None
        yield ev


def _line(ev: yaml.Event) -> int:
    mark = ev.start_mark
    return mark.line + 1 if mark is not None else 0


def _node(ev: yaml.Event, it: Iterator[yaml.Event], where: Where, bounds: _Bounds,
          depth: int) -> YamlNode:
    line = _line(ev)
    here = where.at(line)
    if depth > bounds.depth and isinstance(ev, (yaml.SequenceStartEvent,
                                                yaml.MappingStartEvent)):
        raise here.bare(YAML_DEPTH.exceeded('the nesting', depth))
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
        return YamlScalar(ev.value, style, line)
    if isinstance(ev, yaml.SequenceStartEvent):
        items: list[YamlNode] = []
        for item in it:
            if isinstance(item, yaml.SequenceEndEvent):
                break
            if len(items) == bounds.length:
                raise here.bare(LIST_LENGTH.exceeded('a list', len(items) + 1))
            items.append(_node(item, it, where, bounds, depth + 1))
        return YamlSeq(tuple(items), line)
    if isinstance(ev, yaml.MappingStartEvent):
        pairs: list[tuple[YamlScalar, YamlNode]] = []
        for kev in it:
            if isinstance(kev, yaml.MappingEndEvent):
                break
            if len(pairs) == bounds.length:
                raise here.bare(LIST_LENGTH.exceeded('a mapping', len(pairs) + 1))
            key = _node(kev, it, where, bounds, depth + 1)
            if not isinstance(key, YamlScalar) or not key.text:
                raise here.bare('a key must be a non-empty name')
            pairs.append((key, _node(next(it), it, where, bounds, depth + 1)))
        return YamlMap(tuple(pairs), line)
    raise here.bare(f'unexpected YAML event {type(ev).__name__}')


def _kind_of(v: Scalar) -> Kind:
    if isinstance(v, bool):
        return 'bool'
    if isinstance(v, int):
        return 'integer'
    if isinstance(v, float):
        return 'double'
    return 'string'


def _scalar_value(s: YamlScalar, label: str, where: Where) -> Scalar:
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
    return plain_value(s.text, label, where)


def node_value(node: YamlNode, label: str, where: Where) -> Scalar | list[Scalar]:
    """A parameter value from a scalar or a flat, one-type list, typed by rcl's rules."""
    if isinstance(node, YamlScalar):
        return _scalar_value(node, label, where)
    if isinstance(node, YamlMap):
        raise where.err(label, 'expected a value or a flat list, got a mapping')
    if not node.items:
        raise where.err(label, 'empty list: give at least one value (rcl cannot type an empty '
                        'list)')
    values: list[Scalar] = []
    for item in node.items:
        if isinstance(item, YamlSeq):
            raise where.err(label, 'nested lists are not allowed: write a matrix as one flat '
                            'list (e.g. rbf_centers: 4 numbers per centre, one after another)')
        if isinstance(item, YamlMap):
            raise where.err(label, 'a list may hold only values, not mappings')
        values.append(_scalar_value(item, label, where))
    kinds = {_kind_of(v) for v in values}
    if len(kinds) > 1:
        if kinds == {'integer', 'double'}:
            fix = [format_float(float(v)) for v in values]
            how = f"write every number with a decimal point: [{', '.join(fix)}]"
        else:
            how = 'make every element the same type'
        raise where.err(label, f'mixed-type list {describe(values)} (rcl needs one type per '
                        f'list): {how}')
    return values
