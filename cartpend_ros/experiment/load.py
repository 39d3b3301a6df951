"""Experiments from experiment files, their text, flat values or a node's ROS parameters.

:class:`ExperimentTemplate` is the file read, parsed and checked once, for callers (the sweep)
that build many experiments from one file with different overrides.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.core.params import Experiment
from cartpend_ros.experiment.build import build_experiment
from cartpend_ros.experiment.check import check_value
from cartpend_ros.experiment.errors import Where, check_node, suggest
from cartpend_ros.experiment.layout import file_values
from cartpend_ros.experiment.limits import EXPERIMENT_BYTES, read_limited
from cartpend_ros.experiment.overrides import apply_overrides, value_from_text
from cartpend_ros.experiment.schema import SHARED, parameter_specs, spec_by_name
from cartpend_ros.experiment.tree import parse_yaml

__all__ = [
    'ExperimentTemplate',
    'experiment_file_values',
    'experiment_from_dict',
    'experiment_from_node_parameters',
    'experiment_from_text',
    'load_experiment',
]

# Parameters rclpy declares on every node by itself; a node's parameter dump may include them.
_ROS_OWN = frozenset({'use_sim_time', 'start_type_description_service'})
# Where an override's error points: no file, no line.
_OVERRIDE = Where(suffix=' (override)')


def experiment_from_text(text: str, name: str = 'experiment',
                         overrides: Mapping[str, object] | None = None, *,
                         source: str | None = None) -> Experiment:
    """An experiment from the text of an experiment file.

    Parameters
    ----------
    text : the YAML text (a ROS 2 parameters file, see :mod:`cartpend_ros.experiment`).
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
    where = Where(f'{source}: ' if source else '')
    given: dict[str, object] = dict(file_values(parse_yaml(text, where), where))
    if overrides:
        apply_overrides(given, overrides, _OVERRIDE)
    return build_experiment(given, name, where)


def _read_file(path: str | Path) -> str:
    """The text of an experiment file; ConfigError naming the file if it cannot be read or is
    larger than ``CARTPEND_MAX_EXPERIMENT_BYTES`` (refused before it is read)."""
    try:
        return read_limited(path, EXPERIMENT_BYTES, 'the experiment file').decode('utf-8')
    except OSError as exc:
        msg = f'{path}: cannot read the experiment file: {exc.strerror or exc}'
        raise ConfigError(msg) from None
    except UnicodeDecodeError:
        msg = f'{path}: not a UTF-8 text file'
        raise ConfigError(msg) from None


def experiment_file_values(path: str | Path, *, skip: tuple[str, ...] = ()
                           ) -> dict[str, object]:
    """The values an experiment file gives (dotted name -> checked value; no defaults, no rules
    across parameters, which a layered file may leave to the others): what
    ``--params-file path`` contributes to a node's experiment. Keys starting with one of
    ``skip`` are left out (a runtime parameters file's ``graph.*``)."""
    where = Where(f'{path}: ')
    return dict(file_values(parse_yaml(_read_file(path), where), where, skip=skip))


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
        # The same prefix as load_experiment's: the path as the caller spelled it.
        self._where = Where(f'{path}: ')
        self._given: dict[str, object] = dict(file_values(parse_yaml(text, self._where),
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
            apply_overrides(given, overrides, _OVERRIDE)
        return build_experiment(given, self.name, self._where)

    def __repr__(self) -> str:
        return f'ExperimentTemplate({str(self.path)!r}, name={self.name!r})'


def experiment_from_dict(flat: Mapping[str, object], name: str = 'experiment') -> Experiment:
    """An experiment from dotted names -> Python values (e.g. :func:`to_flat` output).

    Missing names take their defaults; values are checked as overrides are (an int is accepted
    for a double; a str for a non-string parameter is parsed by the file's rules).
    """
    given: dict[str, object] = {}
    apply_overrides(given, flat, Where())
    return build_experiment(given, name, Where())


def experiment_from_node_parameters(node: str, values: Mapping[str, object],
                                    name: str = 'experiment') -> Experiment:
    """The experiment a node was given through its ROS parameters (the inverse of
    :func:`node_parameters`).

    ``values`` maps the node's parameter names (``dt``, ``robot.m_c``, ``attack.type``, no node
    prefix) to their values (array.array, list or tuple for arrays); other nodes' sections take
    their defaults, and rclpy's own parameters (``use_sim_time``, ``qos_overrides.*``) are
    ignored. A parameter the node does not have is an error naming it.
    """
    check_node(node)
    by_name = spec_by_name()
    given: dict[str, object] = {}
    where = Where()
    for local, value in values.items():
        if local in _ROS_OWN or local.startswith('qos_overrides.'):
            continue
        spec = by_name.get(local)
        if spec is None or spec.section != SHARED:
            spec = by_name.get(f'{node}.{local}')
        if spec is None:
            cands = [s.local for s in parameter_specs() if s.section in (SHARED, node)]
            hint = suggest(local, cands)
            msg = f"unknown parameter '{local}' of node {node}{hint}"
            raise ConfigError(msg)
        if isinstance(value, str) and spec.kind != 'string':
            value = value_from_text(value, spec.name, where)
        given[spec.name] = check_value(spec, value, spec.name, where, strict=False)
    return build_experiment(given, name, where)
