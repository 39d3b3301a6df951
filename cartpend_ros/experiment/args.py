"""A node's experiment from its ROS arguments: ``--params-file`` files and ``-p`` values.

rcl merges a node's parameters itself, but with a precedence a user does not expect: a bare
``-p NAME:=VALUE`` is a ``/**`` value, which a node's own section in a parameters file beats
(so ``recorder --ros-args --params-file config/paper.yaml -p output:=DIR`` would record into
the file's ``recorder.output``), and rclpy declares whatever it is given without checking it.
:func:`experiment_from_ros_args` reads the same arguments the way the command line reads: the
parameters files in the order given (a later file's value beats an earlier one's, ROS order),
then every ``-p`` in order on top of them, each checked exactly like the same value in a file
(rcl's typing, the parameter's type, choices and range; one line naming the argument
otherwise). ``-p NAME:=VALUE`` and ``-p NODE:NAME:=VALUE`` for this node both name the node's
own parameter or a shared one; ``-p OTHER:NAME:=VALUE`` for another node is that node's and is
left alone, as rcl does.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator, Sequence
from pathlib import Path

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.core.params import Experiment
from cartpend_ros.experiment.build import build_experiment
from cartpend_ros.experiment.check import check_value
from cartpend_ros.experiment.errors import Where, check_node, suggest
from cartpend_ros.experiment.load import experiment_file_values
from cartpend_ros.experiment.overrides import value_from_text
from cartpend_ros.experiment.schema import SHARED, node_locals, parameter_specs, spec_by_name

__all__ = ['experiment_from_ros_args', 'ros_arguments']

# rcl's options that take a value (rcl/arguments.h), and the end of a --ros-args section.
_WITH_VALUE = frozenset({'-r', '--remap', '-p', '--param', '--params-file', '-e', '--enclave',
                         '--log-level', '--log-file-name', '--log-config-file'})
# Parameters rclpy declares on every node by itself.
_ROS_OWN = frozenset({'use_sim_time', 'start_type_description_service'})


def ros_arguments(argv: Sequence[str]) -> Iterator[tuple[str, str]]:
    """(option, value) of every option with a value inside the ``--ros-args`` sections of
    ``argv``, in order: ``('--params-file', 'config/paper.yaml')``, ``('-p', 'dt:=0.001')``."""
    inside = False
    it = iter(argv)
    for a in it:
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a in _WITH_VALUE:
            value = next(it, None)
            if value is None:
                return
            yield ('-p' if a == '--param' else a), value


def _split_param(text: str) -> tuple[str, str, str] | None:
    """``[NODE:]NAME:=VALUE`` -> (node or '', name, value text); None if not that shape."""
    head, sep, value = text.partition(':=')
    if not sep:
        return None
    node, colon, name = head.rpartition(':')
    return (node if colon else ''), name, value


def _is_this_node(prefix: str, node: str) -> bool:
    bare = prefix.lstrip('/')
    return prefix == '' or bare == node or prefix in ('/**', '**', '*', '/*')


def _param_value(node: str, name: str, text: str, item: str) -> tuple[str, object]:
    """(dotted name, checked value) of ``-p NAME:=VALUE`` on ``node``."""
    where = Where(suffix=f' (-p {item})')
    by_name = spec_by_name()
    spec = by_name.get(name)
    if spec is None or spec.section != SHARED:
        spec = by_name.get(f'{node}.{name}')
    if spec is None:
        owners = [o for o in node_locals().get(name, []) if o != node]
        if owners:
            msg = (f"-p {item}: '{name}' is a parameter of {owners[0]}, not of {node}: give it "
                   f'to {owners[0]}, or write -p {owners[0]}:{name}:=...')
            raise ConfigError(msg)
        cands = [s.local for s in parameter_specs() if s.section in (SHARED, node)]
        msg = f"-p {item}: unknown parameter '{name}' of node {node}{suggest(name, cands)}"
        raise ConfigError(msg)
    value = value_from_text(text, spec.name, where)
    return spec.name, check_value(spec, value, spec.name, where, strict=True)


def experiment_from_ros_args(node: str, argv: Sequence[str], *,
                             runtime_files: Collection[str] = (),
                             runtime: Collection[str] = (),
                             name: str | None = None) -> Experiment:
    """The experiment ``node`` runs, given its command line ``argv`` (see the module docstring).

    ``runtime_files``: parameters files of runtime parameters (the supervisor's), of which
    only the experiment's parameters count (its ``recorder.output``); ``runtime``: parameter
    names that are not part of the experiment (also every ``graph.*`` and ``qos_overrides.*``
    name). The name is ``name``, else the last file's stem,
    else ``'experiment'``.

    Raises
    ------
    ConfigError
        A file or a ``-p`` value that is invalid, a ``-p`` parameter this node does not have,
        or a rule across parameters the values break; one line naming the culprit.
    """
    check_node(node)
    given: dict[str, object] = {}
    stem = 'experiment'
    options = list(ros_arguments(argv))
    for option, value in options:  # the files first, in order
        if option != '--params-file':
            continue
        if value in runtime_files:
            skip = ('graph.', 'qos_overrides.', *runtime, *_ROS_OWN)
            given.update(experiment_file_values(value, skip=skip))
            continue
        given.update(experiment_file_values(value))
        stem = Path(value).stem
    for option, value in options:  # then every -p on top, in order
        parts = _split_param(value) if option == '-p' else None
        if parts is None:
            continue  # not -p, or not NAME:=VALUE (rcl refuses that before the node exists)
        prefix, pname, text = parts
        if (not _is_this_node(prefix, node) or pname in runtime or pname in _ROS_OWN
                or pname.startswith(('graph.', 'qos_overrides.'))):
            continue
        key, checked = _param_value(node, pname, text, value)
        given[key] = checked
    return build_experiment(given, name or stem, Where())
