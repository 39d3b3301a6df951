"""The schema of an experiment file, derived from the dataclasses of core.params.

Every leaf field of :class:`~cartpend_ros.core.params.Experiment` is one parameter (a nested
dataclass becomes a dotted prefix); its type hint gives the rcl kind, its ``param`` metadata the
unit, meaning, range, choices and length rule. Nothing here is declared twice.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal, TypeAlias

from cartpend_ros.core.params import NODE_NAMES, Experiment

__all__ = [
    'SHARED',
    'Kind',
    'ParamSpec',
    'Scalar',
    'is_dataclass_type',
    'node_locals',
    'parameter_specs',
    'spec_by_name',
    'type_hints',
]

#: The section of the values every node reads.
SHARED = '/**'

#: The ROS 2 type of a parameter's value (of each element, for a list).
Kind: TypeAlias = Literal['double', 'integer', 'bool', 'string']
#: One parameter value as Python holds it.
Scalar: TypeAlias = bool | int | float | str

_KINDS: dict[object, Kind] = {float: 'double', int: 'integer', bool: 'bool', str: 'string'}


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
def type_hints(cls: type) -> dict[str, Any]:
    """The resolved type hints of a dataclass's fields (cached: the schema asks often)."""
    return typing.get_type_hints(cls)


def is_dataclass_type(hint: object) -> bool:
    """Whether a type hint is a dataclass, i.e. a group of parameters rather than one."""
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def _walk(cls: type, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], Any, Any]]:
    """Yield (path, field, type hint) of every leaf field, nested dataclasses flattened."""
    hints = type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get('internal'):
            continue
        hint = hints[f.name]
        if is_dataclass_type(hint):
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
def spec_by_name() -> dict[str, ParamSpec]:
    """Dotted name -> its :class:`ParamSpec`."""
    return {s.name: s for s in parameter_specs()}


@cache
def node_locals() -> dict[str, tuple[str, ...]]:
    """Local name -> the nodes that have a parameter of that name."""
    out: dict[str, list[str]] = {}
    for s in parameter_specs():
        if s.section != SHARED:
            out.setdefault(s.local, []).append(s.section)
    return {k: tuple(v) for k, v in out.items()}
