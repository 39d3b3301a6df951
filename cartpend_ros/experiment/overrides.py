"""Overrides: ``NAME`` or ``NAME[i]`` -> value, from Python, ``--set`` or a sweep.

An override is a value rather than rcl text, so an integer is accepted for a double
(``--set duration=60`` means 60.0); a ``str`` given for a non-string parameter is parsed by the
file's rules (``'1.0e-3'`` is a double, ``'1e-3'`` is refused with the fix).
"""

from __future__ import annotations

import re
import typing
from collections.abc import Mapping

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.experiment.build import feature_default, with_defaults
from cartpend_ros.experiment.check import check_value
from cartpend_ros.experiment.errors import Where, unknown_parameter
from cartpend_ros.experiment.schema import Scalar, spec_by_name
from cartpend_ros.experiment.tree import node_value, parse_yaml

__all__ = ['OVERRIDE_NAME', 'apply_overrides', 'parse_override', 'value_from_text']

#: An override's key: a dotted parameter name, optionally one element of a list (``NAME[i]``);
#: the groups are ``name`` and ``index``.
OVERRIDE_NAME = re.compile(
    r'(?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)(?:\[(?P<index>[0-9]+)\])?')


def value_from_text(text: str, label: str, where: Where) -> Scalar | list[Scalar]:
    """A value written as YAML text (``--set`` or a str override), typed as in the file."""
    root = parse_yaml(text, Where(f'{label}: '))
    if root is None:
        raise where.err(label, "no value: write NAME=VALUE with a value (NAME='' for an empty "
                        'string)')
    return node_value(root, label, where)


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
    return name, value_from_text(text.strip(), name, Where())


def apply_overrides(given: dict[str, object], overrides: Mapping[str, object],
                    where: Where) -> None:
    """Apply overrides (``NAME`` or ``NAME[i]`` -> value) to the given values, in order.

    ``given`` holds checked values (dotted name -> value) and is updated in place; an element
    override of a list not given starts from that list's default.
    """
    for key, raw in overrides.items():
        m = OVERRIDE_NAME.fullmatch(key.strip()) if isinstance(key, str) else None
        if m is None:
            raise where.bare(f'{key!r}: not a parameter name (expected NAME or NAME[i], e.g. '
                             'ismc_controller.C[1])')
        name = m.group('name')
        spec = spec_by_name().get(name)
        if spec is None:
            raise unknown_parameter(name, where)
        index = m.group('index')
        element = index is not None
        label = f'{name}[{index}]' if element else name
        if element and not spec.is_list:
            raise where.err(label, f'{name} is not a list: write {name}=VALUE')
        value: object = raw
        if isinstance(raw, str) and not (spec.kind == 'string' and (element or not spec.is_list)):
            value = value_from_text(raw, label, where)
        checked = check_value(spec, value, label, where, strict=False, element=element)
        if not element:
            given[name] = checked
            continue
        current = given.get(name)
        if current is None:
            current = feature_default(spec, with_defaults(given, where, features=False), where)
        assert isinstance(current, tuple)
        i = int(typing.cast(str, index))
        if i >= len(current):
            raise where.err(label, f'index out of range: {name} has {len(current)} elements '
                            f'(0 to {len(current) - 1})')
        given[name] = (*current[:i], checked, *current[i + 1:])
