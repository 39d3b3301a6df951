"""Bad input, everywhere: every case exits 2 with one ``error:`` line naming the culprit.

A corpus of bad experiment files, ``--set`` values, command-line arguments, bags and output
paths goes through ``cartpend`` as a subprocess (no traceback, nothing written or overwritten,
nothing executed from YAML); the node executables get bad parameters files; and a Hypothesis
property drives random overrides through the loader and the offline loop: a valid run, a
ConfigError (exit 2), or a clean non-finite failure (exit 1), never an unhandled exception.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from cartpend_ros.core.errors import CartpendError, InputError, SimulationError
from cartpend_ros.experiment import (
    ParamSpec,
    load_experiment,
    parameter_specs,
    parameter_table,
    parse_override,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
CLI = [sys.executable, '-m', 'cartpend_ros.cli']
BIN = Path(sys.executable).parent


def _shared(body: str) -> str:
    return f'/**:\n  ros__parameters:\n{body}'


GOOD = _shared('    dt: 0.001  # s\n    duration: 1.0  # s\n')


@dataclass
class Case:
    """One bad input: files to create in the scratch directory, the argv, the culprit."""

    id: str
    argv: list[str]
    culprit: str
    files: dict[str, str | bytes] = field(default_factory=dict)
    needs: str | None = None  # a module the case needs (written in parallel)


def _yaml_case(id_: str, text: str, culprit: str, cmd: str = 'sim') -> Case:
    return Case(id_, [cmd, 'bad.yaml', '--out', 'out'], culprit, {'bad.yaml': text})


CASES = [
    # -- experiment files ----------------------------------------------------------------------
    _yaml_case('yaml-python-tag', _shared(
        '    dt: !!python/object/apply:os.system ["touch PWNED"]\n'), 'tag'),
    _yaml_case('yaml-python-tag-run', _shared(
        '    seed: !!python/object/apply:os.system ["touch PWNED"]\n'), 'tag', cmd='run'),
    _yaml_case('yaml-anchor-alias', _shared('    dt: &p 0.001\n    duration: *p\n'), 'alias'),
    _yaml_case('yaml-1e-3', _shared('    dt: 1e-3\n'), 'dt'),
    _yaml_case('yaml-int-for-float', _shared('    duration: 60\n'), 'duration'),
    _yaml_case('yaml-unknown-name', _shared('    dtt: 0.001\n'), 'dtt'),
    _yaml_case('yaml-node-typo', 'ismc_controler:\n  ros__parameters:\n    c1: 0.25\n',
               'ismc_controler'),
    _yaml_case('yaml-bad-choice', 'plant:\n  ros__parameters:\n    model: linearr\n',
               'linearr'),
    _yaml_case('yaml-negative-dt', _shared('    dt: -0.001\n'), 'dt'),
    _yaml_case('yaml-duration-not-multiple', _shared('    dt: 0.001\n    duration: 1.0005\n'),
               'duration'),
    _yaml_case('yaml-null', _shared('    dt: null\n'), 'dt'),
    _yaml_case('yaml-nan', _shared('    dt: .nan\n'), 'dt'),
    _yaml_case('yaml-bool-for-float', _shared('    dt: true\n'), 'dt'),
    _yaml_case('yaml-nested-list',
               'ismc_controller:\n  ros__parameters:\n    C: [[1.0, 2.0], [3.0, 4.0]]\n', 'C'),
    _yaml_case('yaml-mixed-list',
               'ismc_controller:\n  ros__parameters:\n    C: [1.0, abc, 2.0, 3.0]\n', 'C'),
    _yaml_case('yaml-empty-list', 'ismc_controller:\n  ros__parameters:\n    C: []\n', 'C'),
    _yaml_case('yaml-wrong-length',
               'ismc_controller:\n  ros__parameters:\n    C: [1.0, 2.0]\n', 'C'),
    _yaml_case('yaml-key-outside-section', 'dt: 0.001\n', 'dt'),
    _yaml_case('yaml-shared-key-in-node', 'plant:\n  ros__parameters:\n    dt: 0.002\n', 'dt'),
    _yaml_case('yaml-syntax', _shared('    dt: [0.001\n'), 'bad.yaml'),
    Case('yaml-not-utf8', ['sim', 'bad.yaml', '--out', 'out'], 'bad.yaml',
         {'bad.yaml': b'\xff\xfe\x00dt: \x81\x82\n'}),
    # -- CONFIG and --out ---------------------------------------------------------------
    Case('config-is-directory', ['sim', 'adir', '--out', 'out'], 'adir', {'adir/keep': ''}),
    Case('config-missing', ['sim', 'nosuch.yaml', '--out', 'out'], 'nosuch.yaml'),
    Case('config-missing-run', ['run', 'nosuch.yaml'], 'nosuch.yaml'),
    Case('out-not-empty', ['sim', 'good.yaml', '--out', 'full'], 'full',
         {'good.yaml': GOOD, 'full/precious.txt': 'keep me'}),
    Case('out-not-empty-run', ['run', 'good.yaml', '--out', 'full'], 'full',
         {'good.yaml': GOOD, 'full/precious.txt': 'keep me'}),
    Case('out-is-a-file', ['sim', 'good.yaml', '--out', 'afile'], 'afile',
         {'good.yaml': GOOD, 'afile': 'keep me'}),
    # -- --set -----------------------------------------------------------------------------------
    Case('set-no-equals', ['sim', 'good.yaml', '--set', 'dt', '--out', 'out'], 'dt',
         {'good.yaml': GOOD}),
    Case('set-bad-name-syntax', ['sim', 'good.yaml', '--set', '1dt=0.001', '--out', 'out'],
         '1dt', {'good.yaml': GOOD}),
    Case('set-unknown', ['sim', 'good.yaml', '--set', 'nosuch=1.0', '--out', 'out'], 'nosuch',
         {'good.yaml': GOOD}),
    Case('set-unknown-node-param',
         ['sim', 'good.yaml', '--set', 'plant.c1=1.0', '--out', 'out'], 'plant.c1',
         {'good.yaml': GOOD}),
    Case('set-bad-value', ['sim', 'good.yaml', '--set', 'dt=abc', '--out', 'out'], 'dt',
         {'good.yaml': GOOD}),
    Case('set-1e-3', ['sim', 'good.yaml', '--set', 'dt=1e-3', '--out', 'out'], 'dt',
         {'good.yaml': GOOD}),
    Case('set-bad-choice', ['run', 'good.yaml', '--set', 'fdi_attacker.attack.type=evil'],
         'evil', {'good.yaml': GOOD}),
    Case('set-index-out-of-range',
         ['sim', 'good.yaml', '--set', 'ismc_controller.C[7]=1.0', '--out', 'out'],
         'ismc_controller.C[7]', {'good.yaml': GOOD}),
    Case('set-twice', ['sim', 'good.yaml', '--set', 'seed=1', '--set', 'seed=2', '--out', 'o'],
         'seed', {'good.yaml': GOOD}),
    Case('set-yaml-tag',
         ['sim', 'good.yaml', '--set', 'seed=!!python/object/apply:os.system [touch PWNED]',
          '--out', 'out'], 'tag', {'good.yaml': GOOD}),
    # -- other arguments -------------------------------------------------------------------------
    # -- the sensor channel and the covert attack (issue 14) ------------------------------------
    Case('sensor-attack-bad-type', ['sim', 'good.yaml', '--set',
                                    'fdi_attacker.sensor_attack.type=evil', '--out', 'o'],
         'fdi_attacker.sensor_attack.type', {'good.yaml': GOOD}),
    Case('covert-on-the-actuator', ['sim', 'good.yaml', '--set', 'fdi_attacker.attack.type=covert',
                                    '--out', 'o'], 'fdi_attacker.attack.type',
         {'good.yaml': GOOD}),
    Case('covert-without-an-actuator-attack',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.type=covert', '--set',
          'fdi_attacker.attack.type=none', '--out', 'o'], 'fdi_attacker.sensor_attack.type',
         {'good.yaml': GOOD}),
    Case('sensor-attack-channels-length',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.channels=[1.0, 0.0]',
          '--out', 'o'], 'fdi_attacker.sensor_attack.channels', {'good.yaml': GOOD}),
    Case('sensor-attack-channels-nan',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.channels=[1.0, .nan, 0.0, 0.0]',
          '--out', 'o'], 'fdi_attacker.sensor_attack.channels', {'good.yaml': GOOD}),
    Case('sensor-attack-start-not-multiple',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.type=bias', '--set',
          'fdi_attacker.sensor_attack.start=0.0005', '--out', 'o'],
         'fdi_attacker.sensor_attack.start', {'good.yaml': GOOD}),
    Case('sensor-attack-stop-before-start',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.start=0.5', '--set',
          'fdi_attacker.sensor_attack.stop=0.2', '--out', 'o'],
         'fdi_attacker.sensor_attack.stop', {'good.yaml': GOOD}),
    Case('sensor-attack-weights-length',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.W=[0.1, 0.2]', '--out', 'o'],
         'fdi_attacker.sensor_attack.W', {'good.yaml': GOOD}),
    Case('sensor-attack-on-a-plain-mitm',
         ['sim', 'good.yaml', '--set', 'fdi_attacker.sensor_attack.type=bias', '--set',
          'fdi_attacker.interface=float64', '--out', 'o'], 'fdi_attacker.sensor_attack.type',
         {'good.yaml': GOOD}),
    Case('unknown-subcommand', ['frobnicate', 'good.yaml'], 'frobnicate'),
    Case('bad-mode', ['run', 'good.yaml', '--mode', 'fast'], 'fast', {'good.yaml': GOOD}),
    Case('negative-duration', ['sim', 'good.yaml', '--duration', '-1.0'], '-1.0',
         {'good.yaml': GOOD}),
    Case('nan-duration', ['run', 'good.yaml', '--duration', 'nan'], 'nan', {'good.yaml': GOOD}),
    Case('duration-not-multiple', ['sim', 'good.yaml', '--duration', '0.0005', '--out', 'out'],
         'duration', {'good.yaml': GOOD}),
    Case('unknown-option', ['sim', 'good.yaml', '--frobnicate'], '--frobnicate',
         {'good.yaml': GOOD}),
    Case('bad-vary', ['sweep', 'good.yaml', '--vary', 'dt'], 'dt', {'good.yaml': GOOD}),
    Case('bad-samples', ['sweep', 'good.yaml', '--vary', 'seed=[1, 2]', '--samples', '0'], '0',
         {'good.yaml': GOOD}),
    Case('design-negative-decay', ['design', 'good.yaml', '--decay', '-1.0'], '-1.0',
         {'good.yaml': GOOD}),
    Case('compare-one-run', ['compare', 'r1'], 'compare', {'r1/table.csv': 't\n0.0\n'}),
    # -- sizes (issue 18; the bounded probes are in test_bad_input_files.py and _bags.py) -----
    Case('duration-below-one-step', ['sim', 'good.yaml', '--duration', '1e-16', '--out', 'o'],
         'duration', {'good.yaml': GOOD}),
    Case('duration-1e308', ['sim', 'good.yaml', '--duration', '1e308', '--out', 'o'],
         'CARTPEND_MAX_TABLE_BYTES', {'good.yaml': GOOD}),
    Case('table-of-175-tib', ['sim', 'good.yaml', '--set', 'dt=1.0e-9', '--duration', '1000.0',
                              '--out', 'o'], 'CARTPEND_MAX_TABLE_BYTES', {'good.yaml': GOOD}),
    _yaml_case('yaml-nested-1000-deep', _shared('    e0: ' + '[' * 1000 + '1.0' + ']' * 1000
                                                + '\n'), 'CARTPEND_MAX_YAML_DEPTH'),
    Case('set-nested-1000-deep', ['sim', 'good.yaml', '--set', 'e0=' + '[' * 1000 + '1.0'
                                  + ']' * 1000, '--out', 'o'], 'CARTPEND_MAX_YAML_DEPTH',
         {'good.yaml': GOOD}),
    Case('design-decay-1e308', ['design', 'good.yaml', '--decay', '1e308'], 'decay',
         {'good.yaml': GOOD}),
    # -- bags ------------------------------------------------------------------------------------
    Case('bag-missing', ['analyze', 'nosuch_bag'], 'nosuch_bag'),
    Case('bag-corrupt', ['analyze', 'bag'], 'bag',
         {'bag/bag.mcap': b'\x89MCAP0\r\n' + b'garbage' * 100, 'bag/metadata.yaml': ': [\n'},
         needs='cartpend_ros.analysis.bag'),
    Case('bag-not-a-bag', ['analyze', 'bag'], 'bag', {'bag/readme.txt': 'hello'},
         needs='cartpend_ros.analysis.bag'),
]


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in root.rglob('*')}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


def test_the_corpus_is_large_and_distinct() -> None:
    assert len(CASES) >= 25
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize('case', CASES, ids=[c.id for c in CASES])
def test_bad_input_exits_2_with_one_line(tmp_path: Path, case: Case) -> None:
    if case.needs:
        pytest.importorskip(case.needs)
    for name, content in case.files.items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
    before = _tree(tmp_path)
    proc = subprocess.run([*CLI, *case.argv], cwd=tmp_path, env=_env(), capture_output=True,
                          text=True, timeout=120, check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith('error: '), proc.stderr
    assert case.culprit in lines[0], f'{case.culprit!r} not named in {lines[0]!r}'
    assert proc.stdout == ''
    assert _tree(tmp_path) == before, 'a file was written, changed or deleted'
    assert not (tmp_path / 'PWNED').exists()


# -- the node executables ----------------------------------------------------------------------
NODE_CASES = {
    'unknown-name': (_shared('    dtt: 0.001\n'), 'dtt'),
    'python-tag': (_shared('    dt: !!python/object/apply:os.system ["touch PWNED"]\n'), 'tag'),
    'yaml-syntax': (_shared('    dt: [0.001\n'), 'bad.yaml'),
    'node-typo': ('ismc_controler:\n  ros__parameters:\n    c1: 0.25\n', 'ismc_controler'),
    'int-for-float': (_shared('    duration: 60\n'), 'duration'),
    'missing-file': (None, 'bad.yaml'),
}


NODE_RUNS = [('plant', c) for c in sorted(NODE_CASES)] + [
    (n, c) for n in ('ismc_controller', 'fdi_attacker', 'attack_detector', 'recorder')
    for c in ('unknown-name', 'python-tag')]


@pytest.mark.ros
@pytest.mark.parametrize(('node', 'case'), NODE_RUNS)
def test_node_with_a_bad_params_file_exits_2(tmp_path: Path, node: str, case: str) -> None:
    text, culprit = NODE_CASES[case]
    if text is not None:
        (tmp_path / 'bad.yaml').write_text(text)
    before = _tree(tmp_path)
    proc = subprocess.run([str(BIN / node), '--ros-args', '--params-file', 'bad.yaml'],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60,
                          check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith('error: '), proc.stderr
    assert culprit in lines[0]
    assert _tree(tmp_path) == before
    assert not (tmp_path / 'PWNED').exists()


SENSOR_ATTACK = 'fdi_attacker:\n  ros__parameters:\n    sensor_attack.type: bias\n'


@pytest.mark.ros
@pytest.mark.parametrize(('files', 'remap', 'culprit'), [
    ((SENSOR_ATTACK,), [], '-r joint_states:=joint_states_attacked'),
    ((), ['-r', 'joint_states:=joint_states_attacked'], 'drop the remap'),
], ids=['sensor-attack-without-the-remap', 'remap-without-a-sensor-attack'])
def test_controller_whose_remap_and_sensor_attack_disagree_exits_2(
        tmp_path: Path, files: tuple[str, ...], remap: list[str], culprit: str) -> None:
    args = ['--params-file', str(PAPER)]
    for i, text in enumerate(files):
        (tmp_path / f'extra{i}.yaml').write_text(text)
        args += ['--params-file', f'extra{i}.yaml']
    before = _tree(tmp_path)
    proc = subprocess.run([str(BIN / 'ismc_controller'), '--ros-args', *args, *remap],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=120,
                          check=False)
    lines = [ln for ln in proc.stderr.strip().splitlines() if 'compiling' not in ln]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith('error: '), proc.stderr
    assert culprit in lines[0]
    assert _tree(tmp_path) == before


@pytest.mark.ros
@pytest.mark.parametrize(('ros_args', 'culprit'), [
    (['-r', 'effort_cmd'], 'effort_cmd'),
    (['-p', 'dt'], 'dt'),
    (['-p'], '-p'),
])
def test_node_with_malformed_ros_args_exits_2_with_one_line(tmp_path: Path, ros_args: list[str],
                                                            culprit: str) -> None:
    proc = subprocess.run([str(BIN / 'plant'), '--ros-args', *ros_args], cwd=tmp_path,
                          env=_env(), capture_output=True, text=True, timeout=60, check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith('error: bad ROS arguments'), proc.stderr
    assert culprit in lines[0]
    assert 'Traceback' not in proc.stderr
    assert list(tmp_path.iterdir()) == []


# -- property: random overrides ----------------------------------------------------------------
PARAMS = parameter_table()
NAMES = [row['name'] for row in PARAMS]
SPECS = [s for s in parameter_specs() if s.name not in ('recorder.output', 'duration')]
_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_scalar = st.one_of(
    _finite, st.floats(min_value=-10.0, max_value=10.0), st.sampled_from(
        [0.0, -0.0, 1e-12, 1e300, -1e300, math.inf, -math.inf, math.nan, 1e-3, 0.05]),
    st.integers(min_value=-10**20, max_value=10**20), st.booleans(),
    st.text(max_size=12), st.sampled_from(['linear', 'nonlinear', 'none', 'nn', 'zero', 'hold',
                                           'realtime', 'lockstep', 'rbf', 'tanh', '']),
)
_value = st.one_of(_scalar, st.lists(_scalar, max_size=9), st.lists(_finite, min_size=4,
                                                                   max_size=4))
_text = st.one_of(
    st.text(max_size=20),
    st.sampled_from(['1e-3', '60', '0.5', '-1.0', '[1.0, 2.0, 3.0, 4.0]', '[[1.0]]', 'null',
                     '~', '&a 1.0', '*a', '!!python/object/apply:os.system [true]', 'true',
                     '.inf', '.nan', '[]', '[1.0, a]', '1.0e+400', "'1.0'", '{a: 1}']),
)


def _typed(spec: ParamSpec) -> st.SearchStrategy[object]:
    """Values of the parameter's own type, mostly in range (valid runs and divergences)."""
    elem: st.SearchStrategy[object]
    if spec.choices is not None:
        elem = st.sampled_from(spec.choices)
    elif spec.kind == 'bool':
        elem = st.booleans()
    elif spec.kind == 'string':
        elem = st.text(max_size=8)
    elif spec.kind == 'integer':
        lo = int(spec.lo) if spec.lo is not None else -5
        elem = st.integers(lo, min(int(spec.hi), lo + 200) if spec.hi is not None else lo + 200)
    else:
        lo = 0.0 if spec.lo is not None else -1e3
        hi = 1.0 if spec.hi == 1.0 else 1e3
        elem = st.one_of(st.integers(0, 3000).map(lambda k: k / 1000),  # on the dt grid
                         st.floats(lo, hi), st.floats(-1e300, 1e300),
                         st.sampled_from([1e-9, 1e250, -1e250]))
    if not spec.is_list:
        return elem
    n = spec.length if isinstance(spec.length, int) else 4
    return st.lists(elem, min_size=n, max_size=n)


_good = st.sampled_from(SPECS).flatmap(lambda spec: st.tuples(st.just(spec.name), _typed(spec)))
_name = st.one_of(st.sampled_from(NAMES), st.sampled_from(NAMES).map(lambda n: n + 'x'),
                  st.sampled_from(NAMES).map(lambda n: f'{n}[{len(n) % 5}]'))


def _outcome(overrides: dict[str, object], texts: list[str]) -> int:
    """What ``cartpend sim`` exits with: 0 run, 1 non-finite failure, 2 bad input."""
    from cartpend_ros.core.loop import simulate

    try:
        ov = dict(overrides)
        for item in texts:
            name, value = parse_override(item)
            ov[name] = value
        exp = load_experiment(PAPER, ov)
    except InputError:
        return 2
    res = simulate(exp, duration=exp.dt_ns * min(exp.n_steps(), 40) / 1e9)
    if res.failed:
        return 1
    assert all(len(v) == len(res.columns['t']) for v in res.columns.values())
    return 0


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(overrides=st.one_of(st.dictionaries(_name, _value, max_size=3),
                          st.lists(_good, min_size=1, max_size=4).map(dict)),
       texts=st.lists(st.tuples(_name, _text).map(lambda nt: f'{nt[0]}={nt[1]}'), max_size=2))
def test_random_overrides_end_cleanly(overrides: dict[str, object], texts: list[str]) -> None:
    try:
        code = _outcome(overrides, texts)
    except CartpendError as exc:  # a typed error is fine; only exit 1 or 2 may follow
        assert isinstance(exc, (InputError, SimulationError)), repr(exc)
        code = 2 if isinstance(exc, InputError) else 1
    assert code in (0, 1, 2)
    event(f'exit {code}')


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(texts=st.lists(st.tuples(st.sampled_from(NAMES), _text).map(
    lambda nt: f'{nt[0]}={nt[1]}'), min_size=1, max_size=2))
def test_random_sets_through_the_cli(tmp_path_factory: pytest.TempPathFactory,
                                     texts: list[str]) -> None:
    """The same through ``cartpend sim`` in-process: 0, 1 or 2, one error line for 1 and 2."""
    import contextlib
    import io

    from cartpend_ros.cli import main

    out = tmp_path_factory.mktemp('sim') / 'run'
    argv = ['sim', str(PAPER), '--duration', '0.05', '--out', str(out)]
    for t in texts:
        argv += ['--set', t]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(argv)
    assert code in (0, 1, 2), err.getvalue()
    if code == 2:
        lines = err.getvalue().strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('error: '), err.getvalue()
        assert not out.exists()
