"""Experiment files: round trips, rcl's typing, and every class of bad input (no ROS graph).

Where the real ``librcl_yaml_param_parser`` can be loaded (it ships with the venv's ROS wheels)
the loader's typing is checked against it through ctypes; elsewhere those tests are skipped.
"""

from __future__ import annotations

import array
import ctypes
import dataclasses
import glob
import math
import os
import sys
from pathlib import Path
from typing import Any

import pytest

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.core.params import NODE_NAMES, Experiment
from cartpend_ros.experiment import (
    SHARED,
    dump_experiment,
    experiment_from_dict,
    experiment_from_node_parameters,
    experiment_from_text,
    load_experiment,
    node_parameters,
    parameter_specs,
    parameter_table,
    parse_override,
    rcl_scalar,
    render_parameter_docs,
    to_flat,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'


def section(node: str, body: str) -> str:
    """A one-section experiment file; ``body`` is the YAML under ros__parameters."""
    lines = ''.join(f'    {line}\n' for line in body.splitlines())
    return f'{node}:\n  ros__parameters:\n{lines}'


def varied() -> Experiment:
    """An experiment that differs from the paper in every section (and uses RBF features)."""
    return experiment_from_dict({
        'dt': 0.0005, 'duration': 12.5, 'mode': 'realtime', 'seed': 2**40, 'e0': [0.1] * 4,
        'robot.m_c': 20.0, 'reference.type': 'multisine', 'reference.amplitudes': [1.0, 1e-05],
        'reference.frequencies': [0.5, 123456789.125],
        'plant.model': 'nonlinear', 'plant.substeps': 4, 'plant.disturbance.type': 'noise',
        'plant.disturbance.amplitude': 1e-300,
        'ismc_controller.psi': 'rbf', 'ismc_controller.rbf_centers': [0.0] * 4 + [1.0] * 4,
        'ismc_controller.C': [-1.0, 2.0, -3.0, 4.5e-17], 'ismc_controller.compensation': False,
        'fdi_attacker.attack.type': 'replay', 'fdi_attacker.attack.psi': 'rbf',
        'fdi_attacker.attack.rbf_centers': [0.5] * 12, 'fdi_attacker.attack.W': [1.0, 2.0, 3.0],
        'fdi_attacker.attack.start': 1.0, 'fdi_attacker.attack.stop': 2.5,
        'recorder.output': 'runs/my bag: yes', 'recorder.chunk_size': 1 << 20,
    }, name='varied')


# --------------------------------------------------------------------------------------------
# The shipped files and round trips


def test_paper_yaml_is_the_default_experiment() -> None:
    assert load_experiment(PAPER) == Experiment(name='paper')


def test_designed_yaml_loads() -> None:
    exp = load_experiment(ROOT / 'config' / 'designed.yaml')
    assert exp.name == 'designed'
    assert 'L = B⁺ (LB = 1)' in (ROOT / 'config' / 'designed.yaml').read_text(encoding='utf-8')


@pytest.mark.parametrize('exp', [Experiment(name='paper'), varied()], ids=['paper', 'varied'])
@pytest.mark.parametrize('docs', [False, True])
def test_dump_loads_back_equal(exp: Experiment, docs: bool) -> None:
    text = dump_experiment(exp, docs=docs)
    assert experiment_from_text(text, exp.name) == exp
    assert experiment_from_text(dump_experiment(experiment_from_text(text, exp.name)),
                                exp.name) == exp


def test_dump_round_trips_through_a_file(tmp_path: Path) -> None:
    path = tmp_path / 'varied.yaml'
    path.write_text(dump_experiment(varied()), encoding='utf-8')
    assert load_experiment(path) == varied()
    assert load_experiment(path, name='other').name == 'other'


def test_dump_format() -> None:
    text = dump_experiment(varied())
    assert text.startswith('#')
    assert '\n/**:\n  ros__parameters:\n    dt: 0.0005  # s\n' in text
    for node in NODE_NAMES:
        assert f'\n{node}:\n  ros__parameters:\n' in text
    assert '    disturbance:\n      type: noise' in text
    assert '    attack:\n      type: replay' in text
    assert 'amplitudes: [1.0, 1.0e-05]' in text  # repr, with a '.' in the mantissa
    assert 'frequencies: [0.5, 123456789.125]' in text
    assert 'amplitude: 1.0e-300' in text
    assert 'C: [-1.0, 2.0, -3.0, 4.5e-17]' in text
    assert 'seed: 1099511627776' in text
    assert 'substeps: 4' in text
    assert 'compensation: false' in text
    assert 'output: "runs/my bag: yes"' in text  # quoted only because ': ' needs it
    assert 'mode: realtime' in text
    paper = dump_experiment(Experiment())
    assert 'output: ""' in paper


def test_dump_writes_exponents_with_a_point() -> None:
    exp = dataclasses.replace(
        Experiment(), ismc_controller=dataclasses.replace(Experiment().ismc_controller, xi=1e-05))
    text = dump_experiment(exp)
    assert 'xi: 1.0e-05' in text
    assert experiment_from_text(text) == exp


def test_strings_quoted_only_when_needed() -> None:
    def dumped(output: str) -> str:
        exp = experiment_from_dict({'recorder.output': output})
        line = next(x for x in dump_experiment(exp).splitlines() if 'output:' in x)
        assert experiment_from_text(dump_experiment(exp)).recorder.output == output
        return line.split('output: ', 1)[1].split('  #')[0]

    assert dumped('runs/bag') == 'runs/bag'
    assert dumped('/tmp/a b') == '/tmp/a b'
    assert dumped("it's") == "it's"
    for needs_quotes in ('', 'yes', 'y', '1.0', '60', '1e-3', 'null', '~', 'a, b', '[x]', '#x',
                         ' lead', 'a #b', '*a', '&a', '!x', 'line\nbreak', 'é:', '"q"'):
        assert dumped(needs_quotes).startswith('"'), needs_quotes


def test_to_flat_and_from_dict_are_inverse() -> None:
    flat = to_flat(varied())
    assert experiment_from_dict(flat, name='varied') == varied()
    assert flat['fdi_attacker.attack.W'] == [1.0, 2.0, 3.0]
    assert set(flat) == {s.name for s in parameter_specs()}


def test_contract_parameter_names_exist() -> None:
    flat = to_flat(Experiment())
    for name in ('plant.model', 'fdi_attacker.attack.type', 'fdi_attacker.attack.W',
                 'ismc_controller.compensation', 'ismc_controller.feedforward',
                 'ismc_controller.switching', 'ismc_controller.weight_law',
                 'ismc_controller.boundary_layer', 'ismc_controller.C', 'ismc_controller.L',
                 'dt', 'duration', 'seed', 'plant.disturbance.type', 'robot.m_c'):
        assert name in flat
    specs = {s.name: s for s in parameter_specs()}
    assert specs['plant.model'].choices == ('linear', 'nonlinear')
    assert {'nn', 'none'} <= set(specs['fdi_attacker.attack.type'].choices or ())
    assert specs['ismc_controller.switching'].choices == ('fixed', 'adaptive')
    assert specs['ismc_controller.weight_law'].choices == ('filtered', 'gradient')
    assert specs['ismc_controller.compensation'].kind == 'bool'
    assert 'name' not in flat  # internal


def test_no_shared_name_starts_with_a_node_name() -> None:
    for spec in parameter_specs():
        if spec.section == SHARED:
            assert spec.name.split('.')[0] not in NODE_NAMES
        else:
            assert spec.name == f'{spec.section}.{spec.local}'


@pytest.mark.parametrize('node', NODE_NAMES)
def test_node_parameters_round_trip(node: str) -> None:
    exp = varied()
    params = node_parameters(exp, node)
    assert not any(k.startswith(f'{node}.') for k in params)
    back = experiment_from_node_parameters(node, params, name='varied')
    default = Experiment(name='varied')
    for f in dataclasses.fields(Experiment):
        if f.name in NODE_NAMES and f.name != node:
            assert getattr(back, f.name) == getattr(default, f.name)
        else:
            assert getattr(back, f.name) == getattr(exp, f.name), f.name


def test_node_parameters_are_ros_friendly() -> None:
    params = node_parameters(Experiment(), 'fdi_attacker')
    assert params['dt'] == 0.001 and params['robot.m_c'] == 18.04
    assert params['attack.type'] == 'nn'
    assert params['attack.W'] == [-0.2, -0.5, -0.07, 0.1]
    assert isinstance(params['e0'], list)
    assert 'model' not in params and 'C' not in params
    assert isinstance(node_parameters(Experiment(), 'recorder')['chunk_size'], int)
    with pytest.raises(ConfigError, match="unknown node 'plnt' — did you mean 'plant'"):
        node_parameters(Experiment(), 'plnt')


def test_node_parameters_as_rclpy_gives_them() -> None:
    params: dict[str, object] = dict(node_parameters(Experiment(), 'ismc_controller'))
    params['C'] = array.array('d', [1.0, 2.0, 3.0, 4.0])  # rclpy's double_array_value
    params['use_sim_time'] = True
    params['qos_overrides./clock.subscription.depth'] = 10
    params['duration'] = 30  # an integer from -p duration:=30 is unambiguous here
    exp = experiment_from_node_parameters('ismc_controller', params)
    assert exp.ismc_controller.C == (1.0, 2.0, 3.0, 4.0) and exp.duration == 30.0
    with pytest.raises(ConfigError, match="unknown parameter 'eat' of node ismc_controller — "
                                          "did you mean 'eta'"):
        experiment_from_node_parameters('ismc_controller', {'eat': 1.0})
    with pytest.raises(ConfigError, match=r'ismc_controller.eta: expected a number >= 0'):
        experiment_from_node_parameters('ismc_controller', {'eta': -1.0})


# --------------------------------------------------------------------------------------------
# Overrides


def test_overrides_are_applied_and_typed() -> None:
    exp = load_experiment(PAPER, overrides={
        'fdi_attacker.attack.type': 'none',  # a str for a string parameter is taken as is
        'dt': '0.0005',  # a str for a number is parsed by the file's rules
        'duration': 30,  # an int for a double is unambiguous from Python
        'ismc_controller.C[1]': 17.0,
        'ismc_controller.L': (1.0, 2.0, 3.0, 4.0),
        'plant.disturbance.type': 'none',
        'ismc_controller.compensation': 'false',
    })
    assert exp.name == 'paper'
    assert exp.fdi_attacker.attack.type == 'none'
    assert exp.dt == 0.0005 and exp.duration == 30.0 and isinstance(exp.duration, float)
    assert exp.ismc_controller.C == (-1.3575, 17.0, -4.5989, 0.0090)
    assert exp.ismc_controller.L == (1.0, 2.0, 3.0, 4.0)
    assert exp.plant.disturbance.type == 'none'
    assert exp.ismc_controller.compensation is False


def test_overrides_apply_in_order_and_elements_see_earlier_ones() -> None:
    overrides = {'ismc_controller.psi': 'rbf', 'ismc_controller.rbf_centers': [0.0] * 8,
                 'ismc_controller.Phi[1]': 5.0}
    # Phi and W_hat0 not given: their defaults follow the feature count, and Phi[1] sees it
    exp = experiment_from_text(section(SHARED, 'seed: 1'), overrides=overrides)
    assert exp.ismc_controller.Phi == (25.0, 5.0)
    assert exp.ismc_controller.W_hat0 == (0.0, 0.0)
    # paper.yaml spells out four of each, so two features need them set as well
    with pytest.raises(ConfigError, match=r'ismc_controller.Phi: expected 2 values, one per '
                                          r'feature \(2 rbf centres\), got 4'):
        load_experiment(PAPER, overrides=overrides)
    exp = load_experiment(PAPER, overrides={**overrides, 'ismc_controller.Phi': [1.0, 2.0],
                                            'ismc_controller.W_hat0': [0.0, 0.0]})
    assert exp.ismc_controller.Phi == (1.0, 2.0)


@pytest.mark.parametrize(('item', 'expected'), [
    ('dt=0.0005', ('dt', 0.0005)),
    ('duration=60', ('duration', 60)),
    ('duration=60.0', ('duration', 60.0)),
    ('fdi_attacker.attack.type=none', ('fdi_attacker.attack.type', 'none')),
    ('ismc_controller.C=[1.0, 2.0, 3.0, 4.0]', ('ismc_controller.C', [1.0, 2.0, 3.0, 4.0])),
    ('ismc_controller.C[1]=16.0', ('ismc_controller.C[1]', 16.0)),
    ('ismc_controller.compensation=false', ('ismc_controller.compensation', False)),
    ("recorder.output='yes'", ('recorder.output', 'yes')),
    ("recorder.output=''", ('recorder.output', '')),
    ('recorder.output=runs/a=b', ('recorder.output', 'runs/a=b')),
    (' seed = 7 ', ('seed', 7)),
])
def test_parse_override(item: str, expected: tuple[str, object]) -> None:
    name, value = parse_override(item)
    assert (name, value) == expected
    assert type(value) is type(expected[1])


def test_set_strings_work_end_to_end() -> None:
    overrides = dict(parse_override(s) for s in (
        'duration=60', 'dt=0.002', 'fdi_attacker.attack.type=bias',
        'ismc_controller.C[3]=1.0e-3', 'plant.substeps=2'))
    exp = load_experiment(PAPER, overrides=overrides)
    assert exp.duration == 60.0 and exp.dt == 0.002 and exp.plant.substeps == 2
    assert exp.ismc_controller.C[3] == 0.001
    assert exp.fdi_attacker.attack.type == 'bias'


@pytest.mark.parametrize(('item', 'match'), [
    ('dt', r"--set 'dt': expected NAME=VALUE"),
    ('=1.0', r"--set '=1.0': expected NAME=VALUE"),
    ('ismc_controller.C[x]=1.0', r'expected NAME=VALUE'),
    ('dt=1e-3', r'^dt: .*write 1\.0e-3'),
    ('dt=', r'^dt: no value'),
    ('ismc_controller.C=[[1.0]]', r'^ismc_controller.C: nested lists'),
    ('ismc_controller.C=[1, 2.0]', r'^ismc_controller.C: mixed-type list'),
    ('dt=!!float 1', r'^dt: tag'),
    ('dt=.nan', r'^dt: non-finite'),
])
def test_bad_override_syntax(item: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_override(item)


@pytest.mark.parametrize(('overrides', 'match'), [
    ({'ismc_controller.C[4]': 1.0},
     r'^ismc_controller.C\[4\]: index out of range: ismc_controller.C has 4 elements'),
    ({'ismc_controller.eat': 1.0},
     r"^unknown parameter 'ismc_controller.eat' — did you mean 'ismc_controller.eta'\?"),
    ({'plant.model[0]': 'linear'}, r'^plant.model\[0\]: plant.model is not a list'),
    ({'plant.substeps': 2.5}, r'^plant.substeps: expected an integer'),
    ({'plant.substeps': True}, r'^plant.substeps: expected an integer'),
    ({'dt': True}, r'^dt: expected a number'),
    ({'dt': float('inf')}, r'^dt: expected a finite number'),
    ({'recorder.output': 3}, r'^recorder.output: expected a string'),
    ({'plant.model': 'linar'}, r"^plant.model: expected one of .* did you mean 'linear'"),
    ({'ismc_controller.C': [1.0, 2.0]}, r'^ismc_controller.C: expected a list of 4 values'),
    ({'ismc_controller.C': 1.0}, r'^ismc_controller.C: expected a list'),
    ({'ismc_controller.C[1]': 'x'}, r'^ismc_controller.C\[1\]: expected a number'),
    ({'dt': '1e-3'}, r'^dt: .*write 1\.0e-3'),
    ({'bad key!': 1}, r"'bad key!': not a parameter name"),
    ({'dt': 0.0007}, r'paper.yaml: duration: 60\.0 s is not a whole multiple of dt'),
])
def test_bad_overrides(overrides: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_experiment(PAPER, overrides=overrides)


# --------------------------------------------------------------------------------------------
# Bad files: one test per class of bad value


BAD_FILES = [
    # rcl and PyYAML read it differently
    ('exp-no-point', section(SHARED, 'dt: 1e-3'), r'dt: .*write 1\.0e-3'),
    ('exp-upper', section(SHARED, 'duration: 1E2'), r'duration: .*write 1\.0E\+2'),
    ('exp-no-sign', section(SHARED, 'duration: 1.0e2'), r'duration: .*write 1\.0e\+2'),
    ('point-first', section(SHARED, 'dt: -.5'), r'dt: .*write -0\.5'),
    ('y-is-bool', section('recorder', 'output: y'), r"recorder.output: 'y' is read "
                                                    r'differently by rcl \(the bool true\)'),
    ('hex-int', section('recorder', 'chunk_size: 0x10000'),
     r'recorder.chunk_size: .*not a base-10 integer.*write 65536'),
    ('octal-int', section('plant', 'substeps: 010'), r'plant.substeps: .*write 8'),
    ('underscore', section('plant', 'substeps: 1_0'), r'plant.substeps: .*PyYAML \(an integer'),
    ('sexagesimal', section('recorder', 'output: 1:30'), r'recorder.output: .*quote it'),
    ('timestamp', section('recorder', 'output: 2001-12-14'), r'recorder.output: .*timestamp'),
    ('int64-overflow', section(SHARED, 'seed: 99999999999999999999'),
     r'seed: .*64-bit integer range'),
    ('block-scalar', section(SHARED, 'dt: |-\n  0.001'), r'dt: block scalar'),
    # non-finite
    ('inf', section(SHARED, 'duration: .inf'), r'duration: non-finite'),
    ('bare-inf', section(SHARED, 'duration: inf'), r'duration: non-finite'),
    ('nan', section(SHARED, 'duration: nan'), r'duration: non-finite'),
    ('overflow', section(SHARED, 'duration: 1.0e+400'), r'duration: '),
    # integer for double, double for integer
    ('int-for-float', section(SHARED, 'duration: 60'), r'duration: expected a double, got the '
                                                       r'integer 60: write 60\.0'),
    ('int-list-for-float', section('ismc_controller', 'C: [1, 2, 3, 4]'),
     r'ismc_controller.C: expected doubles.*write \[1\.0, 2\.0, 3\.0, 4\.0\]'),
    ('float-for-int', section('plant', 'substeps: 2.0'), r'plant.substeps: expected an integer'
                                                         r'.*got 2\.0: write 2'),
    # null and empty
    ('null', section('plant', 'substeps: null'), r'plant.substeps: null value'),
    ('tilde', section('plant', 'substeps: ~'), r'plant.substeps: null value'),
    ('empty', section('plant', 'substeps:'), r'plant.substeps: no value'),
    # lists
    ('nested-list', section('ismc_controller', 'rbf_centers: [[0.0, 0.0, 0.0, 0.0]]'),
     r'ismc_controller.rbf_centers: nested lists'),
    ('mixed-list', section('ismc_controller', 'C: [1, 2.0, 3.0, 4.0]'),
     r'ismc_controller.C: mixed-type list .*\[1\.0, 2\.0, 3\.0, 4\.0\]'),
    ('mixed-str-list', section('ismc_controller', 'C: [1.0, a, 3.0, 4.0]'),
     r'ismc_controller.C: mixed-type list'),
    ('empty-list', section('ismc_controller', 'C: []'), r'ismc_controller.C: empty list'),
    ('list-of-maps', section('ismc_controller', 'C: [{a: 1.0}]'), r'ismc_controller.C: a list'),
    ('map-value', section('ismc_controller', 'C: {a: 1.0}'), r"unknown parameter "
                                                             r"'ismc_controller.C.a'"),
    ('wrong-length', section('ismc_controller', 'C: [1.0, 2.0, 3.0]'),
     r'ismc_controller.C: expected a list of 4 values, got 3'),
    ('rbf-length', section('ismc_controller', 'rbf_centers: [0.0, 0.0, 0.0]'),
     r'ismc_controller.rbf_centers: expected 4 numbers per centre'),
    ('n-ctrl-length', section('ismc_controller', 'Phi: [1.0, 2.0, 3.0]'),
     r'ismc_controller.Phi: expected 4 values, one per feature'),
    ('n-att-length', section('fdi_attacker', 'attack:\n  psi: rbf\n  rbf_centers: [0.0, 0.0, '
                                             '0.0, 0.0, 1.0, 1.0, 1.0, 1.0]'),
     r'fdi_attacker.attack.W: fdi_attacker.attack.psi is rbf with 2 centres'),
    ('multisine-length', section(SHARED, 'reference:\n  amplitudes: [1.0]'),
     r'reference.frequencies: expected as many values as reference.amplitudes \(1\), got 3'),
    # tags, anchors and aliases
    ('tag', section(SHARED, 'dt: !!float 0.001'), r"tag 'tag:yaml.org,2002:float' refused"),
    ('local-tag', section(SHARED, 'dt: !x 0.001'), r"tag '!x' refused"),
    ('python-tag', section(SHARED, "mode: !!python/object/apply:os.system ['echo pwned']"),
     r'tag .*python/object/apply:os.system.* refused'),
    ('anchor', section('ismc_controller', 'c1: &a 0.5'), r'anchor &a refused'),
    ('alias', section('ismc_controller', 'C: &c [1.0, 2.0, 3.0, 4.0]\nL: *c'),
     r'anchor &c refused'),
    ('alias-only', '/**:\n  ros__parameters:\n    dt: *a\n', r'alias \*a refused'),
    ('anchored-section', '/**: &s\n  ros__parameters: {}\n', r'anchor &s refused'),
    # names and sections
    ('unknown', section('ismc_controller', 'eat: 1.6'),
     r"unknown parameter 'ismc_controller.eat' — did you mean 'ismc_controller.eta'\?"),
    ('unknown-shared', section(SHARED, 'robot:\n  m_cart: 18.0'),
     r"unknown parameter 'robot.m_cart' — did you mean 'robot.m_c'\?"),
    ('other-nodes-param', section('plant', 'attack:\n  type: none'),
     r"unknown parameter 'plant.attack.type'.*did you mean 'fdi_attacker.attack.type'"),
    ('shared-in-node', section('plant', 'dt: 0.001'),
     r'dt: a shared parameter redefined under plant'),
    ('nested-shared-in-node', section('plant', 'robot:\n  m_c: 18.04'),
     r'robot.m_c: a shared parameter redefined under plant'),
    ('node-param-shared', section(SHARED, 'model: linear'),
     r"model: not a shared parameter but plant's"),
    ('node-prefix-in-shared', section(SHARED, 'plant.model: linear'),
     r"plant.model: a shared name may not start with the node name 'plant'"),
    ('outside-section', 'dt: 0.001\n', r"'dt' is outside any section"),
    ('outside-ros-parameters', 'plant:\n  model: linear\n',
     r"plant: 'model' is outside ros__parameters"),
    ('beside-ros-parameters', 'plant:\n  ros__parameters: {}\n  model: linear\n',
     r"plant: 'model' is outside ros__parameters"),
    ('unknown-section', section('plnt', 'model: linear'),
     r"unknown section 'plnt' — did you mean 'plant'\?"),
    ('wildcard-section', section('/*', 'dt: 0.001'), r"unknown section '/\*'"),
    ('twice', section('plant', 'model: linear') + section('/plant', 'model: linear'),
     r'plant.model: set twice \(lines 3 and 6\)'),
    ('twice-dotted', section('plant', 'disturbance.type: none\ndisturbance:\n  type: none'),
     r'plant.disturbance.type: set twice'),
    ('not-a-mapping', '[1.0, 2.0]\n', r'expected a mapping of sections'),
    ('empty-file', '', r'empty file'),
    ('two-documents', '/**:\n  ros__parameters: {}\n---\n/**:\n  ros__parameters: {}\n',
     r'more than one YAML document'),
    ('not-yaml', '/**:\n  ros__parameters:\n    dt: [0.001\n', r'not valid YAML'),
    ('ros-parameters-scalar', '/**:\n  ros__parameters: 1.0\n',
     r'ros__parameters must be a mapping'),
    # values: choices, ranges, types
    ('bad-choice', section('plant', 'model: linar'),
     r"plant.model: expected one of 'linear', 'nonlinear', got 'linar' — did you mean "
     r"'linear'\?"),
    ('bad-nested-choice', section('fdi_attacker', 'attack:\n  type: nnn'),
     r'fdi_attacker.attack.type: expected one of'),
    ('out-of-range', section('plant', 'substeps: 0'),
     r'plant.substeps: expected an integer in \[1, 1000\], got 0'),
    ('open-bound', section(SHARED, 'robot:\n  m_c: 0.0'), r'robot.m_c: expected a number > 0'),
    ('list-element-range', section('ismc_controller', 'Phi: [25.0, -1.0, 25.0, 25.0]'),
     r'ismc_controller.Phi\[1\]: expected a number >= 0, got -1\.0'),
    ('bool-for-number', section(SHARED, 'dt: true'), r'dt: expected a number .*the bool true'),
    ('number-for-bool', section('ismc_controller', 'compensation: 1'),
     r'ismc_controller.compensation: expected true or false, got the integer 1'),
    ('string-for-number', section(SHARED, 'dt: fast'), r"dt: expected a number .*'fast'"),
    ('quoted-number', section(SHARED, "dt: '0.001'"), r"dt: expected a number .*'0.001'"),
    ('number-for-string', section(SHARED, 'mode: 1.0'), r'mode: expected one of .*got 1\.0'),
    # cross-field rules
    ('duration-not-multiple', section(SHARED, 'duration: 60.0005'),
     r'duration: 60\.0005 s is not a whole multiple of dt = 0\.001 s'),
    ('dt-not-whole-ns', section(SHARED, 'dt: 1.5e-9'),
     r'dt: 1\.5e-09 s is not a whole number of nanoseconds'),
    ('dt-too-large', section(SHARED, 'dt: 2.0'), r'dt: expected a number in \(0, 1\]'),
    ('stop-before-start', section('fdi_attacker', 'attack:\n  start: 2.0\n  stop: 1.0'),
     r'fdi_attacker.attack.stop: expected -1 \(until the end\) or a time after'),
    ('start-not-multiple', section('fdi_attacker', 'attack:\n  start: 0.0005'),
     r'fdi_attacker.attack.start: .* not a whole multiple of dt'),
    ('shift-not-multiple', section('fdi_attacker', 'attack:\n  shift: 0.0015001'),
     r'fdi_attacker.attack.shift: .* not a whole multiple of dt'),
    ('step-time-negative', section(SHARED, 'reference:\n  step_time: -1.0'),
     r'reference.step_time: expected a number >= 0'),
]


@pytest.mark.parametrize(('text', 'match'), [(t, m) for _, t, m in BAD_FILES],
                         ids=[i for i, _, _ in BAD_FILES])
def test_bad_file(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        experiment_from_text(text, source='config/x.yaml')
    message = str(info.value)
    assert message.startswith('config/x.yaml: ')
    assert '\n' not in message


def test_bad_file_names_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / 'x.yaml'
    path.write_text(section('plant', 'model: linear\nsubsteps: 0'), encoding='utf-8')
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert str(info.value) == (f'{path}: plant.substeps: expected an integer in [1, 1000], got 0 '
                               '(line 4)')


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match=r'nope.yaml: cannot read the experiment file'):
        load_experiment('nope.yaml')


def test_python_tags_are_never_constructed(tmp_path: Path) -> None:
    marker = tmp_path / 'pwned'
    text = section(SHARED, f"mode: !!python/object/apply:os.system ['touch {marker}']")
    with pytest.raises(ConfigError, match='tag'):
        experiment_from_text(text)
    assert not marker.exists()


def test_accepted_spellings() -> None:
    text = ('"/**":\n  ros__parameters:\n    dt: 1.0e-3\n    duration: 6.0e+1\n'
            '/plant:\n  ros__parameters:\n    disturbance.type: none\n    model: nonlinear\n'
            'ismc_controller:\n  ros__parameters:\n    compensation: False\n    feedforward: off\n'
            '    c1: .5\n    c2: 2.\n    C:\n      - 1.0\n      - -2.0\n      - 3.0\n'
            '      - 4.0\n'
            'recorder:\n  ros__parameters:\n    output: "1.0"\n')
    exp = experiment_from_text(text)
    assert exp.dt == 0.001 and exp.duration == 60.0
    assert exp.plant.disturbance.type == 'none' and exp.plant.model == 'nonlinear'
    assert exp.ismc_controller.compensation is False and exp.ismc_controller.feedforward is False
    assert exp.ismc_controller.c1 == 0.5 and exp.ismc_controller.c2 == 2.0
    assert exp.ismc_controller.C == (1.0, -2.0, 3.0, 4.0)
    assert exp.recorder.output == '1.0'


def test_per_feature_defaults_adapt_to_rbf_centres() -> None:
    text = section('ismc_controller', 'psi: rbf\nrbf_centers: [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, '
                                      '1.0, 1.0, 2.0, 2.0, 2.0, 2.0]')
    exp = experiment_from_text(text)
    assert exp.ismc_controller.Phi == (25.0, 25.0, 25.0)
    assert exp.ismc_controller.W_hat0 == (0.0, 0.0, 0.0)
    # centres given but psi tanh: 4 features, the centres are unused
    exp = experiment_from_text(section('ismc_controller', 'rbf_centers: [0.0, 0.0, 0.0, 0.0, '
                                                          '1.0, 1.0, 1.0, 1.0]'))
    assert exp.ismc_controller.Phi == (25.0,) * 4
    # one rbf centre: 1 feature, attack.W must then be given explicitly
    text = section('fdi_attacker', 'attack:\n  psi: rbf\n  W: [0.3]')
    assert experiment_from_text(text).fdi_attacker.attack.W == (0.3,)


# --------------------------------------------------------------------------------------------
# rcl's typing of scalars


RCL_TYPING: list[tuple[str, object]] = [
    ('true', True), ('True', True), ('TRUE', True), ('yes', True), ('on', True), ('Y', True),
    ('y', True), ('false', False), ('no', False), ('Off', False), ('n', False), ('N', False),
    ('tRUE', 'tRUE'),
    ('60', 60), ('-3', -3), ('+5', 5), ('0', 0), ('0x1F', 31), ('010', 8),
    ('9223372036854775807', 2**63 - 1), ('-9223372036854775808', -(2**63)),
    ('9223372036854775808', 9223372036854775808.0), ('08', 8.0),
    ('60.0', 60.0), ('1e-3', 0.001), ('1E5', 1e5), ('1.0e-05', 1e-05), ('1.', 1.0),
    ('.5', 0.5), ('-.5', -0.5), ('0x1p3', 8.0),
    ('.inf', math.inf), ('-.Inf', -math.inf), ('inf', math.inf), ('Infinity', math.inf),
    ('1e400', '1e400'), ('1.0e-400', '1.0e-400'), ('4.9e-324', '4.9e-324'), ('0e-400', 0.0),
    ('1_000', '1_000'), ('1:30', '1:30'), ('0x', '0x'), ('1e', '1e'), ('0b101', '0b101'),
    ('~', '~'), ('null', 'null'), ('linear', 'linear'), ('', ''),
]


@pytest.mark.parametrize(('text', 'expected'), RCL_TYPING, ids=[repr(t) for t, _ in RCL_TYPING])
def test_rcl_scalar(text: str, expected: object) -> None:
    got = rcl_scalar(text)
    assert type(got) is type(expected)
    assert got == expected


def test_nan_and_quoted() -> None:
    for text in ('.nan', '.NaN', 'nan', 'NAN'):
        value = rcl_scalar(text)
        assert isinstance(value, float) and math.isnan(value)
    assert rcl_scalar('+.nan') == '+.nan'
    assert rcl_scalar('60', quoted=True) == '60'


# --------------------------------------------------------------------------------------------
# Against the real rcl_yaml_param_parser (ctypes; skipped where it cannot be loaded)


class _Alloc(ctypes.Structure):
    _fields_ = [(n, ctypes.c_void_p)
                for n in ('allocate', 'deallocate', 'reallocate', 'zero_allocate', 'state')]


class _Array(ctypes.Structure):
    _fields_ = [('values', ctypes.c_void_p), ('size', ctypes.c_size_t)]


class _StringArray(ctypes.Structure):
    _fields_ = [('size', ctypes.c_size_t), ('data', ctypes.POINTER(ctypes.c_char_p)),
                ('allocator', _Alloc)]


_VARIANT_FIELDS = ('bool', 'integer', 'double', 'string', 'byte[]', 'bool[]', 'integer[]',
                   'double[]', 'string[]')


class _Variant(ctypes.Structure):
    _fields_ = [(n, ctypes.c_void_p) for n in _VARIANT_FIELDS]


class _NodeParams(ctypes.Structure):
    _fields_ = [('names', ctypes.POINTER(ctypes.c_char_p)),
                ('values', ctypes.POINTER(_Variant)),
                ('num', ctypes.c_size_t), ('capacity', ctypes.c_size_t)]


class _Params(ctypes.Structure):
    _fields_ = [('node_names', ctypes.POINTER(ctypes.c_char_p)),
                ('params', ctypes.POINTER(_NodeParams)),
                ('num_nodes', ctypes.c_size_t), ('capacity_nodes', ctypes.c_size_t),
                ('allocator', _Alloc)]


class Rcl:
    """The parts of librcl_yaml_param_parser the tests use."""

    def __init__(self) -> None:
        lib = Path(sys.prefix) / 'lib'
        for name in ('librcutils.so', 'librosidl_runtime_c.so',
                     'librosidl_dynamic_typesupport.so', 'librmw.so'):
            ctypes.CDLL(str(lib / name), mode=ctypes.RTLD_GLOBAL)
        for yaml_lib in glob.glob(str(lib / 'python3*' / 'site-packages'
                                      / 'ros_rcl_yaml_param_parser.libs' / 'libyaml*')):
            ctypes.CDLL(yaml_lib, mode=ctypes.RTLD_GLOBAL)
        rcutils = ctypes.CDLL(str(lib / 'librcutils.so'))
        rcutils.rcutils_get_default_allocator.restype = _Alloc
        rcutils.rcutils_get_default_allocator.argtypes = []
        self.allocator = rcutils.rcutils_get_default_allocator()
        p = ctypes.CDLL(str(lib / 'librcl_yaml_param_parser.so'))
        p.rcl_yaml_node_struct_init.restype = ctypes.POINTER(_Params)
        p.rcl_yaml_node_struct_init.argtypes = [_Alloc]
        p.rcl_yaml_node_struct_fini.restype = None
        p.rcl_yaml_node_struct_fini.argtypes = [ctypes.POINTER(_Params)]
        p.rcl_parse_yaml_file.restype = ctypes.c_bool
        p.rcl_parse_yaml_file.argtypes = [ctypes.c_char_p, ctypes.POINTER(_Params)]
        p.rcl_parse_yaml_value.restype = ctypes.c_bool
        p.rcl_parse_yaml_value.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p,
                                           ctypes.POINTER(_Params)]
        self.lib = p

    @staticmethod
    def _variant(v: _Variant) -> tuple[str, Any]:
        for kind in _VARIANT_FIELDS:
            ptr = getattr(v, kind)
            if not ptr:
                continue
            scalar: dict[str, Any] = {'bool': ctypes.c_bool, 'integer': ctypes.c_int64,
                                      'double': ctypes.c_double}
            if kind in scalar:
                return kind, ctypes.cast(ptr, ctypes.POINTER(scalar[kind]))[0]
            if kind == 'string':
                return kind, (ctypes.cast(ptr, ctypes.c_char_p).value or b'').decode()
            if kind == 'string[]':
                sa = ctypes.cast(ptr, ctypes.POINTER(_StringArray))[0]
                return kind, [sa.data[i].decode() for i in range(sa.size)]
            arr = ctypes.cast(ptr, ctypes.POINTER(_Array))[0]
            elem = scalar[kind[:-2]]
            return kind, [ctypes.cast(arr.values, ctypes.POINTER(elem))[i]
                          for i in range(arr.size)]
        return 'none', None

    def value(self, text: str) -> tuple[str, Any] | None:
        """rcl's reading of a parameter value given as YAML text, or None if rcl refuses it."""
        st = self.lib.rcl_yaml_node_struct_init(self.allocator)
        try:
            if not self.lib.rcl_parse_yaml_value(b'/n', b'p', text.encode(), st):
                return None
            node = st[0].params[0]
            return self._variant(node.values[0]) if node.num else ('none', None)
        finally:
            self.lib.rcl_yaml_node_struct_fini(st)

    def file(self, path: Path) -> dict[str, dict[str, tuple[str, Any]]] | None:
        """node name -> parameter name -> (type, value), or None if rcl refuses the file."""
        st = self.lib.rcl_yaml_node_struct_init(self.allocator)
        try:
            if not self.lib.rcl_parse_yaml_file(str(path).encode(), st):
                return None
            out: dict[str, dict[str, tuple[str, Any]]] = {}
            for i in range(st[0].num_nodes):
                node = st[0].params[i]
                name = st[0].node_names[i].decode()
                out[name] = {node.names[j].decode(): self._variant(node.values[j])
                             for j in range(node.num)}
            return out
        finally:
            self.lib.rcl_yaml_node_struct_fini(st)


@pytest.fixture(scope='module')
def rcl() -> Rcl:
    try:
        return Rcl()
    except (OSError, AttributeError) as exc:
        pytest.skip(f'librcl_yaml_param_parser not loadable: {exc}')


@pytest.mark.parametrize(('text', 'expected'), [x for x in RCL_TYPING if x[0]],
                         ids=[repr(t) for t, _ in RCL_TYPING if t])
def test_rcl_scalar_matches_real_rcl(rcl: Rcl, text: str, expected: object) -> None:
    got = rcl.value(text)
    assert got is not None
    kind, value = got
    mine = rcl_scalar(text)
    assert kind == {bool: 'bool', int: 'integer', float: 'double', str: 'string'}[type(mine)]
    assert value == mine or (isinstance(mine, float) and math.isnan(mine) and math.isnan(value))


def test_real_rcl_refuses_what_we_refuse(rcl: Rcl) -> None:
    assert rcl.value('[1, 2.0]') is None  # mixed-type list
    assert rcl.value('') is None  # no value


@pytest.mark.parametrize('which', ['paper.yaml', 'designed.yaml', 'dump-varied'])
def test_real_rcl_reads_our_files_as_we_do(rcl: Rcl, tmp_path: Path, which: str) -> None:
    if which == 'dump-varied':
        exp = varied()
        path = tmp_path / 'varied.yaml'
        path.write_text(dump_experiment(exp, docs=True), encoding='utf-8')
    else:
        path = ROOT / 'config' / which
        exp = load_experiment(path)
    parsed = rcl.file(path)
    assert parsed is not None
    assert set(parsed) == {SHARED, *NODE_NAMES}
    types = {s.local: s.ros_type for s in parameter_specs()}
    for node in NODE_NAMES:
        expected = node_parameters(exp, node)
        got = {**parsed[SHARED], **parsed[node]}
        assert set(got) == set(expected)
        for name, (kind, value) in got.items():
            assert kind == types[name], name
            assert value == expected[name], name


# --------------------------------------------------------------------------------------------
# The parameter table


def test_parameter_docs_are_up_to_date() -> None:
    current = (ROOT / 'docs' / 'parameters.md').read_text(encoding='utf-8')
    assert current == render_parameter_docs(), (
        'docs/parameters.md is out of date: run python -m cartpend_ros.experiment '
        'docs/parameters.md')


def test_parameter_table_lists_every_parameter() -> None:
    rows = parameter_table()
    assert [r['name'] for r in rows] == [s.name for s in parameter_specs()]
    for row in rows:
        assert set(row) == {'name', 'section', 'type', 'unit', 'default', 'range', 'doc'}
        assert row['doc'] and row['unit'] and row['type']
    by_name = {r['name']: r for r in rows}
    assert by_name['plant.substeps']['range'] == 'in [1, 1000]'
    assert by_name['dt']['range'] == 'in (0, 1]'
    assert by_name['plant.model']['range'] == 'linear | nonlinear'
    assert by_name['ismc_controller.C']['type'] == 'double[]'
    doc = render_parameter_docs()
    for spec in parameter_specs():
        assert f'| `{spec.name}` |' in doc


def test_main_writes_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from cartpend_ros.experiment import main

    out = tmp_path / 'parameters.md'
    assert main([str(out), '--check']) == 1
    assert main([str(out)]) == 0
    assert main([str(out), '--check']) == 0
    assert out.read_text(encoding='utf-8') == render_parameter_docs()
    assert os.path.getsize(out) > 1000
