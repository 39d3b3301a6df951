"""The layout of an experiment file: sections, ``ros__parameters`` and nested names.

Shared values go under ``/**: ros__parameters:``, each node's own under ``<node>:
ros__parameters:``; a nested mapping is how a parameters file spells a dotted name, so ``plant:
ros__parameters: disturbance: type: none`` is the parameter ``plant.disturbance.type``.
:func:`file_values` turns a parsed file into flat, checked values and says where a misplaced key
belongs.
"""

from __future__ import annotations

from collections.abc import Iterator

from cartpend_ros.core.params import NODE_NAMES
from cartpend_ros.experiment.check import check_value
from cartpend_ros.experiment.errors import Where, suggest, unknown_parameter
from cartpend_ros.experiment.schema import SHARED, ParamSpec, Scalar, node_locals, spec_by_name
from cartpend_ros.experiment.tree import YamlMap, YamlNode, YamlScalar, node_value

__all__ = ['file_values']


def _section_of(key: YamlScalar, where: Where) -> str:
    text = key.text
    if text == SHARED:
        return SHARED
    bare = text[1:] if text.startswith('/') else text
    if bare in NODE_NAMES:
        return bare
    here = where.at(key.line)
    if text in spec_by_name() or text.split('.')[0] in ('robot', 'reference'):
        raise here.bare(f"'{text}' is outside any section: put shared values under "
                        "'/**: ros__parameters:' and node values under '<node>: "
                        "ros__parameters:'")
    sections = (SHARED, *NODE_NAMES)
    hint = suggest(bare, NODE_NAMES)
    raise here.bare(f"unknown section '{text}'{hint} (sections: {', '.join(sections)})")


def _leaves(m: YamlMap, prefix: str) -> Iterator[tuple[str, YamlNode, int]]:
    for key, val in m.items:
        name = f'{prefix}.{key.text}' if prefix else key.text
        if isinstance(val, YamlMap):
            yield from _leaves(val, name)
        else:
            yield name, val, key.line


def _resolve(section: str, local: str, where: Where) -> ParamSpec:
    """The spec a key of a section names, or the error that says where it belongs."""
    by_name = spec_by_name()
    if section == SHARED:
        spec = by_name.get(local)
        if spec is not None and spec.section == SHARED:
            return spec
        first, _, rest = local.partition('.')
        if first in NODE_NAMES:
            raise where.err(local, f'a shared name may not start with the node name {first!r}: '
                            f"write '{rest}' under '{first}: ros__parameters:'")
        owners = node_locals().get(local)
        if owners:
            raise where.err(local, f"not a shared parameter but {owners[0]}'s: write it under "
                            f"'{owners[0]}: ros__parameters:'")
        raise unknown_parameter(local, where)
    full = f'{section}.{local}'
    spec = by_name.get(full)
    if spec is not None and spec.section == section:
        return spec
    spec = by_name.get(local)
    if spec is not None and spec.section == SHARED:
        raise where.err(local, f'a shared parameter redefined under {section}: set it once, '
                        "under '/**: ros__parameters:'")
    owners = node_locals().get(local)
    if owners:
        raise where.bare(f"unknown parameter '{full}' ({local!r} is a parameter of "
                         f"{owners[0]}) — did you mean '{owners[0]}.{local}'?")
    raise unknown_parameter(full, where)


def file_values(root: YamlNode | None, where: Where, *, skip: tuple[str, ...] = ()
                ) -> dict[str, Scalar | tuple[Scalar, ...]]:
    """Flat, checked values (dotted name -> value) of a parsed experiment file; keys that
    start with one of ``skip`` (a runtime parameters file's ``graph.``) are left out."""
    if root is None:
        raise where.bare("empty file: an experiment file has at least '/**: ros__parameters:'")
    if not isinstance(root, YamlMap):
        raise where.at(root.line).bare(
            "expected a mapping of sections ('/**', 'plant', 'ismc_controller', ...)")
    given: dict[str, Scalar | tuple[Scalar, ...]] = {}
    lines: dict[str, int] = {}
    for key, body in root.items:
        section = _section_of(key, where)
        if not isinstance(body, YamlMap):
            raise where.at(key.line).bare(f"{key.text}: expected 'ros__parameters:' and a "
                                          'mapping of parameters under it')
        for sub, params in body.items:
            if sub.text != 'ros__parameters':
                raise where.at(sub.line).bare(
                    f"{key.text}: '{sub.text}' is outside ros__parameters: move it under "
                    f"'{key.text}: ros__parameters:'")
            if not isinstance(params, YamlMap):
                raise where.at(sub.line).bare(
                    f'{key.text}: ros__parameters must be a mapping of parameters')
            for local, node, line in _leaves(params, ''):
                if skip and local.startswith(skip):
                    continue
                here = where.at(line)
                spec = _resolve(section, local, here)
                if spec.name in given:
                    raise where.err(spec.name, f'set twice (lines {lines[spec.name]} and '
                                    f'{line}): keep one')
                value = node_value(node, spec.name, here)
                given[spec.name] = check_value(spec, value, spec.name, here, strict=True)
                lines[spec.name] = line
    return given
