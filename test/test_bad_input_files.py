"""Bad input that escaped as a traceback, ate the machine or wrote files (issue 18, items 8, 11).

Each case is a probe of the issue, run through ``cartpend`` in a bounded subprocess
(:mod:`test_bad_input_probe`): exit 2, one ``error:`` line naming the culprit (and the limit
and its environment variable where a limit refused it), nothing written, within 500 MB and
the timeout.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from test_bad_input_probe import probe, refused_cleanly

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
DEEP = '[' * 1000 + '1.0' + ']' * 1000  # 2 KB: a RecursionError before


def _mini(tmp: Path) -> Path:
    """``mini.yaml``: config/paper.yaml with ``duration: 2.0``."""
    text = PAPER.read_text().replace('duration: 60.0', 'duration: 2.0')
    assert 'duration: 2.0' in text
    (tmp / 'mini.yaml').write_text(text)
    return tmp / 'mini.yaml'


def _w_file(path: Path, n: int) -> Path:
    body = ', '.join(['0.1'] * n)
    path.write_text(f'fdi_attacker:\n  ros__parameters:\n    attack:\n      W: [{body}]\n')
    return path


# -- item 8: exit 2 and nothing written --------------------------------------------------------
@pytest.mark.parametrize('cmd', ['sim', 'run'])
def test_duration_below_one_step_is_refused(tmp_path: Path, cmd: str) -> None:
    _mini(tmp_path)
    line = refused_cleanly([cmd, 'mini.yaml', '--duration', '1e-16', '--out', 'out'], tmp_path,
                           ('duration', 'shorter than one step'))
    assert 'Traceback' not in line


# -- item 11: tracebacks and allocations --------------------------------------------------------
def test_deep_nesting_in_an_experiment_file(tmp_path: Path) -> None:
    (tmp_path / 'deep.yaml').write_text(f'/**:\n  ros__parameters:\n    e0: {DEEP}\n')
    refused_cleanly(['sim', 'deep.yaml', '--out', 'out'], tmp_path,
                    ('deep.yaml', 'CARTPEND_MAX_YAML_DEPTH'))


def test_deep_nesting_in_a_set_value(tmp_path: Path) -> None:
    _mini(tmp_path)
    refused_cleanly(['sim', 'mini.yaml', '--set', f'e0={DEEP}', '--out', 'out'], tmp_path,
                    ('e0', 'CARTPEND_MAX_YAML_DEPTH'))


def test_huge_duration_is_refused(tmp_path: Path) -> None:
    _mini(tmp_path)
    refused_cleanly(['sim', 'mini.yaml', '--duration', '1e308', '--out', 'out'], tmp_path,
                    ('duration', 'CARTPEND_MAX_TABLE_BYTES'))


def test_a_table_of_175_tib_is_refused_before_it_is_allocated(tmp_path: Path) -> None:
    _mini(tmp_path)
    refused_cleanly(['sim', 'mini.yaml', '--set', 'dt=1.0e-9', '--duration', '1000.0',
                     '--out', 'out'], tmp_path, ('duration', 'CARTPEND_MAX_TABLE_BYTES'))


def test_the_table_limit_is_configurable(tmp_path: Path) -> None:
    """2 s at 1 ms fits 1 GiB but not 100 kB; a bad value of the variable is named."""
    _mini(tmp_path)
    refused_cleanly(['sim', 'mini.yaml', '--out', 'out'], tmp_path,
                    ('duration', 'CARTPEND_MAX_TABLE_BYTES', '97.7 KiB'),
                    env={'CARTPEND_MAX_TABLE_BYTES': '100000'})
    refused_cleanly(['sim', 'mini.yaml', '--out', 'out'], tmp_path,
                    "CARTPEND_MAX_TABLE_BYTES='lots'",
                    env={'CARTPEND_MAX_TABLE_BYTES': 'lots'})


def test_design_decay_1e308(tmp_path: Path) -> None:
    _mini(tmp_path)
    refused_cleanly(['design', 'mini.yaml', '--decay', '1e308'], tmp_path, 'decay')


def test_a_5_mb_experiment_file_is_refused_unread(tmp_path: Path) -> None:
    _w_file(tmp_path / 'big.yaml', 10**6)
    refused_cleanly(['sim', 'big.yaml', '--out', 'out'], tmp_path,
                    ('big.yaml', 'CARTPEND_MAX_EXPERIMENT_BYTES', '4.77 MiB'))


def test_a_2_gb_sparse_file_is_refused_unread(tmp_path: Path) -> None:
    with (tmp_path / 'sparse.yaml').open('wb') as f:
        f.truncate(2 * 2**30)
    refused_cleanly(['sim', 'sparse.yaml', '--out', 'out'], tmp_path,
                    ('sparse.yaml', 'CARTPEND_MAX_EXPERIMENT_BYTES', '2 GiB'))


def test_a_list_over_the_length_limit_is_refused_where_it_crosses_it(tmp_path: Path) -> None:
    _w_file(tmp_path / 'long.yaml', 200_000)  # under 1 MiB
    refused_cleanly(['sim', 'long.yaml', '--out', 'out'], tmp_path,
                    ('long.yaml', 'CARTPEND_MAX_LIST_LENGTH', '10001 elements'))
    # raised, the limit lets the list through to the next check (one weight per feature)
    refused_cleanly(['sim', 'long.yaml', '--out', 'out'], tmp_path,
                    ('fdi_attacker.attack.W', 'expected 4 values'),
                    env={'CARTPEND_MAX_LIST_LENGTH': '300000'})


# -- compare of bad run directories ----------------------------------------------------------
@pytest.fixture(scope='module')
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp('runs')
    _mini(base)
    for name in ('a', 'b'):
        p = probe(['sim', 'mini.yaml', '--duration', '0.05', '--out', name], base,
                  timeout=300, bounded=False)
        assert p.code == 0, p.stderr
    return base


def _bad_run(tmp: Path, runs: Path, file: str, content: str) -> None:
    shutil.copytree(runs / 'a', tmp / 'a')
    shutil.copytree(runs / 'b', tmp / 'b')
    (tmp / 'b' / file).write_text(content)


@pytest.mark.parametrize(('case', 'file', 'content', 'culprit'), [
    ('config-deep', 'config.yaml', f'/**:\n  ros__parameters:\n    e0: {DEEP}\n',
     'CARTPEND_MAX_YAML_DEPTH'),
    ('metrics-deep', 'metrics.json', DEEP, 'CARTPEND_MAX_JSON_DEPTH'),
    ('metrics-400-digits', 'metrics.json', json.dumps({'duration': int('9' * 400)}),
     'CARTPEND_MAX_JSON_DIGITS'),
    ('metrics-5000-digits', 'metrics.json', '{"duration": ' + '9' * 5000 + '}',
     'CARTPEND_MAX_JSON_DIGITS'),
    ('table-200-kb-header', 'table.csv', 'x' * 200_000 + '\n0.0\n',
     'CARTPEND_MAX_CSV_HEADER_BYTES'),
])
def test_compare_refuses_a_bad_run_directory(tmp_path: Path, runs: Path, case: str, file: str,
                                            content: str, culprit: str) -> None:
    _bad_run(tmp_path, runs, file, content)
    refused_cleanly(['compare', 'a', 'b', '--out', 'cmp'], tmp_path, (f'b/{file}', culprit))


def test_compare_of_good_runs_writes_its_directory(tmp_path: Path, runs: Path) -> None:
    shutil.copytree(runs / 'a', tmp_path / 'a')
    shutil.copytree(runs / 'b', tmp_path / 'b')
    p = probe(['compare', 'a', 'b', '--out', 'cmp'], tmp_path, timeout=300, bounded=False)
    assert p.code == 0, p.stderr
    assert (tmp_path / 'cmp' / 'comparison.csv').is_file()
    assert not [q for q in tmp_path.iterdir() if q.name.startswith('.')]


# -- a node's --params-file -------------------------------------------------------------------
@pytest.mark.ros
def test_node_params_file_deep_nesting(tmp_path: Path) -> None:
    import subprocess
    import sys

    (tmp_path / 'deep.yaml').write_text(f'/**:\n  ros__parameters:\n    e0: {DEEP}\n')
    node = Path(sys.executable).parent / 'plant'
    proc = subprocess.run([str(node), '--ros-args', '--params-file', 'deep.yaml'],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60,
                          check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith('error: '), proc.stderr[-2000:]
    assert 'CARTPEND_MAX_YAML_DEPTH' in lines[0]
