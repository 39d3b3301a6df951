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

The modules, from the bottom up:

==============  ==================================================================================
``schema``      :class:`ParamSpec` of every parameter, derived from the dataclasses
``errors``      where a value came from (file, line, override), "did you mean"
``rcl``         rcl's typing of a scalar, what PyYAML reads differently, text both read back
``phrases``     a parameter's allowed values and a given value in words
``tree``        the YAML event stream as a small tree; a node's value typed by rcl's rules
``check``       one value against its parameter: type, choices, range, length
``layout``      sections and ``ros__parameters`` -> flat, checked values
``build``       defaults, the rules across parameters, the frozen :class:`Experiment`
``overrides``   ``NAME`` / ``NAME[i]`` -> value, ``--set NAME=VALUE``
``load``        :func:`load_experiment`, :class:`ExperimentTemplate` and the other entry points
``args``        a node's experiment from its ROS arguments (``--params-file`` ..., ``-p`` ...)
``dump``        an experiment as flat values, node parameters, an experiment file
``docs``        the parameter table and docs/parameters.md
``variants``    the same experiment without the attack (the analysis's reference)
==============  ==================================================================================
"""

from __future__ import annotations

from cartpend_ros.experiment.args import experiment_from_ros_args, ros_arguments
from cartpend_ros.experiment.docs import main, parameter_table, render_parameter_docs
from cartpend_ros.experiment.dump import dump_experiment, node_parameters, to_flat
from cartpend_ros.experiment.load import (
    ExperimentTemplate,
    experiment_file_values,
    experiment_from_dict,
    experiment_from_node_parameters,
    experiment_from_text,
    load_experiment,
)
from cartpend_ros.experiment.overrides import OVERRIDE_NAME, parse_override
from cartpend_ros.experiment.rcl import format_float, rcl_scalar
from cartpend_ros.experiment.schema import SHARED, Kind, ParamSpec, Scalar, parameter_specs
from cartpend_ros.experiment.variants import attack_free

__all__ = [
    'OVERRIDE_NAME',
    'SHARED',
    'ExperimentTemplate',
    'Kind',
    'ParamSpec',
    'Scalar',
    'attack_free',
    'dump_experiment',
    'experiment_file_values',
    'experiment_from_dict',
    'experiment_from_node_parameters',
    'experiment_from_ros_args',
    'experiment_from_text',
    'format_float',
    'load_experiment',
    'main',
    'node_parameters',
    'parameter_specs',
    'parameter_table',
    'parse_override',
    'rcl_scalar',
    'render_parameter_docs',
    'ros_arguments',
    'to_flat',
]
