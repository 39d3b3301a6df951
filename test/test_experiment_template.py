"""ExperimentTemplate: the file read once, experiments built from it equal to load_experiment's."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cartpend_ros.core.errors import ConfigError
from cartpend_ros.experiment import (
    OVERRIDE_NAME,
    ExperimentTemplate,
    format_float,
    load_experiment,
    parse_override,
    rcl_scalar,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
DESIGNED = ROOT / 'config' / 'designed.yaml'

OVERRIDE_SETS: list[dict[str, object]] = [
    {},
    {'dt': 0.0005, 'duration': 60},
    {'fdi_attacker.attack.type': 'none', 'plant.model': 'nonlinear'},
    {'ismc_controller.C[1]': 16.0},
    {'ismc_controller.C[1]': '16.0', 'seed': '12', 'duration': '2.5'},
    {'ismc_controller.C': '[1.0, 2.0, 3.0, 4.0]', 'ismc_controller.C[3]': -0.5},
    {'recorder.output': 'yes', 'mode': 'lockstep'},
    {'ismc_controller.psi': 'rbf', 'ismc_controller.rbf_centers': [0.0] * 8 + [1.0] * 8,
     'ismc_controller.Phi[1]': 2.5},
    {'fdi_attacker.attack.psi': 'rbf', 'fdi_attacker.attack.rbf_centers': [0.5] * 12,
     'fdi_attacker.attack.W': [1.0, 2.0, 3.0], 'fdi_attacker.attack.W[2]': '7.0'},
]

BAD_OVERRIDES: list[dict[str, object]] = [
    {'ismc_controler.C': [1.0]},
    {'dt': '1e-3'},
    {'dt': 'yes'},
    {'ismc_controller.C[9]': 1.0},
    {'dt[0]': 0.001},
    {'ismc_controller.C[x]': 1.0},
    {'duration': 0.00015},
    {'fdi_attacker.attack.stop': 0.5, 'fdi_attacker.attack.start': 1.0},
    {'plant.model': 'quadratic'},
    {'ismc_controller.psi': 'rbf', 'ismc_controller.rbf_centers': [0.0] * 8},
    {'ismc_controller.psi': 'rbf', 'ismc_controller.rbf_centers': [0.0] * 4 + [1.0] * 4,
     'ismc_controller.Phi[1]': 2.5},
]


def _error(call: object) -> str:
    assert callable(call)
    with pytest.raises(ConfigError) as info:
        call()
    return str(info.value)


@pytest.mark.parametrize('path', [PAPER, DESIGNED], ids=['paper', 'designed'])
@pytest.mark.parametrize('overrides', OVERRIDE_SETS, ids=range(len(OVERRIDE_SETS)))
def test_build_equals_load_experiment(path: Path, overrides: dict[str, object]) -> None:
    template = ExperimentTemplate(path)
    assert template.build(overrides) == load_experiment(path, overrides)


def test_builds_do_not_leak_into_each_other() -> None:
    template = ExperimentTemplate(PAPER)
    base = template.build()
    assert template.build({'ismc_controller.C[1]': 16.0}).ismc_controller.C[1] == 16.0
    assert template.build({'dt': 0.0005}).dt == 0.0005
    assert template.build() == base == template.build(None) == load_experiment(PAPER)


def test_path_and_name() -> None:
    template = ExperimentTemplate(str(PAPER))
    assert template.path == PAPER
    assert template.name == 'paper' == template.build().name
    named = ExperimentTemplate(PAPER, name='run-7')
    assert named.name == 'run-7'
    assert named.build({'seed': 3}) == load_experiment(PAPER, {'seed': 3}, name='run-7')


@pytest.mark.parametrize('overrides', BAD_OVERRIDES, ids=range(len(BAD_OVERRIDES)))
def test_bad_override_raises_the_loaders_error(overrides: dict[str, object]) -> None:
    template = ExperimentTemplate(PAPER)
    expected = _error(lambda: load_experiment(PAPER, overrides))
    assert _error(lambda: template.build(overrides)) == expected
    assert template.build() == load_experiment(PAPER)


BAD_FILES = {
    'yaml': '/**: [\n',
    'unknown': '/**:\n  ros__parameters:\n    dtt: 0.001\n',
    'double': '/**:\n  ros__parameters:\n    duration: 60\n',
    'empty': '',
    'alias': '/**:\n  ros__parameters:\n    dt: &a 0.001\n    duration: *a\n',
}


@pytest.mark.parametrize('text', list(BAD_FILES.values()), ids=list(BAD_FILES))
def test_bad_file_raises_the_loaders_error(tmp_path: Path, text: str) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text, encoding='utf-8')
    expected = _error(lambda: load_experiment(path))
    assert expected.startswith(f'{path}: ')
    assert _error(lambda: ExperimentTemplate(path)) == expected


def test_rules_across_parameters_are_checked_with_the_overrides(tmp_path: Path) -> None:
    # An override takes part in the cross-field rules, so a file that breaks one alone is
    # refused by build (as by load_experiment), and one that an override mends builds.
    path = tmp_path / 'cross.yaml'
    path.write_text('/**:\n  ros__parameters:\n    dt: 0.001\n    duration: 0.0015\n',
                    encoding='utf-8')
    template = ExperimentTemplate(path)
    expected = _error(lambda: load_experiment(path))
    assert 'duration: 0.0015 s is not a whole multiple of dt' in expected
    assert _error(template.build) == expected
    assert template.build({'duration': 0.002}) == load_experiment(path, {'duration': 0.002})


def test_unreadable_file_raises_the_loaders_error(tmp_path: Path) -> None:
    missing = tmp_path / 'missing.yaml'
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00')
    relative = os.path.relpath(PAPER.parent / 'nope.yaml')
    for path in (missing, str(missing), binary, tmp_path, relative):
        expected = _error(lambda p=path: load_experiment(p))
        assert _error(lambda p=path: ExperimentTemplate(p)) == expected


@pytest.mark.parametrize('key', ['dt', 'ismc_controller.C', 'fdi_attacker.attack.W[12]', '_a.b_1'])
def test_override_name_accepts(key: str) -> None:
    assert OVERRIDE_NAME.fullmatch(key)


@pytest.mark.parametrize('key', ['', '1dt', 'a..b', 'a.', 'C[]', 'C[-1]', 'C[1][2]', 'C [1]'])
def test_override_name_refuses(key: str) -> None:
    assert OVERRIDE_NAME.fullmatch(key) is None


def test_override_name_groups() -> None:
    m = OVERRIDE_NAME.fullmatch('ismc_controller.C[3]')
    assert m is not None
    assert (m.group('name'), m.group('index')) == ('ismc_controller.C', '3')


@given(st.floats(allow_nan=False, allow_infinity=False).filter(
    lambda x: x == 0.0 or abs(x) >= sys.float_info.min))
def test_format_float_is_read_back_as_the_same_double(x: float) -> None:
    # Subnormals are left out: rcl's strtod reports ERANGE for them, so rcl reads a string.
    text = format_float(x)
    assert rcl_scalar(text) == x
    assert isinstance(rcl_scalar(text), float)
    assert parse_override(f'dt={text}') == ('dt', x)
    assert parse_override(f'ismc_controller.C=[{text}, {text}]') == ('ismc_controller.C', [x, x])


@pytest.mark.parametrize(('x', 'text'), [
    (1e-05, '1.0e-05'), (1.5e+300, '1.5e+300'), (60.0, '60.0'), (-0.0, '-0.0'),
    (0.1, '0.1'), (-3, '-3.0'),
])
def test_format_float_text(x: float, text: str) -> None:
    assert format_float(x) == text
