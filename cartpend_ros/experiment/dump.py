"""An experiment as flat values, as a node's ROS parameters, and as an experiment file."""

from __future__ import annotations

from cartpend_ros.core.params import NODE_NAMES, Experiment
from cartpend_ros.experiment.errors import check_node
from cartpend_ros.experiment.rcl import yaml_value
from cartpend_ros.experiment.schema import SHARED, ParamSpec, parameter_specs

__all__ = ['dump_experiment', 'node_parameters', 'to_flat']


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
    check_node(node)
    return {s.local: _ros_value(_get(exp, s.path)) for s in parameter_specs()
            if s.section in (SHARED, node)}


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
            value = yaml_value(_get(exp, spec.path))
            lines.append(f'{indent}{leaf}: {value}  # {_comment(spec)}')
    return '\n'.join(lines) + '\n'
