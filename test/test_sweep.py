"""``cartpend sweep`` (cartpend_ros.sweep): grammar, design, seeds, validation, outputs, CLI."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import re
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cartpend_ros.analysis.metrics import compute_metrics
from cartpend_ros.analysis.table import read_table
from cartpend_ros.cli import main
from cartpend_ros.core.errors import ConfigError, InputError
from cartpend_ros.core.loop import simulate
from cartpend_ros.experiment import load_experiment
from cartpend_ros.sweep import (
    build_design,
    compare_columns,
    graph_indices,
    parse_spec,
    parse_vary,
    run_samples,
    validate,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / 'config' / 'paper.yaml')
W1 = 'fdi_attacker.attack.W[1]'
SHORT = 0.3  # s per sample: the metrics are what is tested, not the physics


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


def sweep(tmp_path: Path, *argv: str, name: str = 'out') -> tuple[int, Path]:
    out = tmp_path / name
    code = main(['sweep', PAPER, *argv, '--out', str(out)])
    return code, out


def same(a: float, b: float, tol: float = 0.0) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol


# --- the SPEC grammar --------------------------------------------------------------------------


def test_list_specs_are_typed_by_the_loader() -> None:
    assert parse_spec('ismc_controller.c2', '[0.5, 1.0, 2.5]').values == (0.5, 1.0, 2.5)
    assert parse_spec('ismc_controller.compensation', '[true, false]').values == (True, False)
    assert parse_spec('plant.model', '[linear, nonlinear]').values == ('linear', 'nonlinear')
    a = parse_spec(W1, '[-0.5]')
    assert (a.kind, a.values, a.param, a.unit, a.is_random) == ('list', (-0.5,), 'fdi_attacker'
                                                                '.attack.W', 'N', False)


def test_range_specs() -> None:
    a = parse_spec(W1, 'lin(-2.0, 2.0, 5)')
    assert a.kind == 'lin'
    assert a.values == (-2.0, -1.0, 0.0, 1.0, 2.0)
    b = parse_spec('ismc_controller.c2', ' log(0.1,10,3) ')
    assert b.values is not None
    np.testing.assert_allclose(b.values, [0.1, 1.0, 10.0], rtol=1e-15)
    c = parse_spec('seed', 'lin(0, 6, 4)')  # an integer parameter: whole values become ints
    assert c.values == (0, 2, 4, 6)
    assert all(type(v) is int for v in c.values)
    assert parse_spec('ismc_controller.c2', 'lin(1e-1, 2.5E0, 2)').values == (0.1, 2.5)


def test_distribution_specs() -> None:
    u = parse_spec(W1, 'uniform(-1.0, 1.0)')
    assert (u.kind, u.args, u.values, u.is_random) == ('uniform', (-1.0, 1.0), None, True)
    n = parse_vary('ismc_controller.c2=normal(1.7, 0.1)')
    assert (n.name, n.kind, n.args) == ('ismc_controller.c2', 'normal', (1.7, 0.1))


@pytest.mark.parametrize(('name', 'spec', 'match'), [
    (W1, 'lin(1.0, 2.0)', r'lin\(a, b, n\) takes 3 arguments, got 2'),
    (W1, 'lin(1.0, 2.0, 1)', 'n must be a whole number >= 2'),
    (W1, 'lin(1.0, 2.0, 2.5)', 'n must be a whole number >= 2'),
    (W1, 'lin(x, 2.0, 3)', "a must be a decimal number, got 'x'"),
    (W1, 'lim(1.0, 2.0, 3)', "unknown function 'lim' — did you mean 'lin'"),
    (W1, '__import__("os").system("true")', "unknown function '__import__'"),
    (W1, 'log(0.0, 1.0, 3)', 'needs a > 0 and b > 0'),
    (W1, 'uniform(2.0, 1.0)', 'needs a < b'),
    (W1, 'normal(0.0, 0.0)', 'needs sigma > 0'),
    (W1, 'uniform(1.0, inf)', "b must be a decimal number, got 'inf'"),
    (W1, '0.5', r'expected \[a, b, \.\.\.\], lin'),
    (W1, '', 'no SPEC'),
    (W1, '[]', 'empty list'),
    (W1, '[0.1, [0.2]]', 'nested lists are not allowed'),
    (W1, '[1, 2.5]', 'mixed-type list'),
    (W1, '[1e-3]', 'read differently by rcl'),
    ('seed', 'uniform(0.0, 5.0)', 'seed is a integer parameter'),
    ('seed', 'lin(0, 5, 4)', 'non-integer values for an integer parameter'),
    ('plant.model', 'lin(0.0, 1.0, 3)', 'a range gives numbers but this is a string parameter'),
    ('ismc_controller.C', '[1.0, 2.0]', r'list parameter; vary one element .*C\[0\]'),
    ('ismc_controller.c2[1]', '[1.0]', 'is not a list'),
    ('ismc_controller.c3', '[1.0]', "unknown parameter 'ismc_controller.c3' — did you mean"),
])
def test_bad_specs_are_one_line_config_errors(name: str, spec: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        parse_spec(name, spec)
    assert '\n' not in str(info.value)
    assert str(info.value).startswith(f'--vary {name}=')


def test_vary_needs_name_and_spec() -> None:
    with pytest.raises(ConfigError, match='expected NAME=SPEC'):
        parse_vary('lin(1.0, 2.0, 3)')


# --- the design ----------------------------------------------------------------------------------


def test_grid_size_and_order() -> None:
    d = build_design(PAPER, [f'{W1}=lin(-1.0, 1.0, 3)', 'ismc_controller.compensation=[true, '
                             'false]'])
    assert (d.grid_shape, d.size, d.n_random) == ((3, 2), 6, 1)
    got = [tuple(d.values(i).values()) for i in range(d.size)]
    # the first --vary is the slowest axis (C order)
    assert got == [(-1.0, True), (-1.0, False), (0.0, True), (0.0, False), (1.0, True),
                   (1.0, False)]
    with pytest.raises(InputError, match='outside the design'):
        d.values(6)


def test_random_points_cross_the_grid_with_spawned_seeds() -> None:
    d = build_design(PAPER, [f'{W1}=uniform(-1.0, 1.0)', 'ismc_controller.compensation=[true, '
                             'false]', 'ismc_controller.c2=normal(1.7, 0.1)'], samples=4,
                     seed=123)
    assert (d.grid_shape, d.n_random, d.size) == ((2,), 4, 8)
    children = np.random.SeedSequence(123).spawn(4)
    for i in range(d.size):
        g, r = divmod(i, 4)
        rng = np.random.default_rng(children[r])
        want = (float(rng.uniform(-1.0, 1.0)), (True, False)[g], float(rng.normal(1.7, 0.1)))
        assert tuple(d.values(i).values()) == want
    # the same random point in both grid cells: a paired comparison
    assert d.values(1)[W1] == d.values(5)[W1]
    assert d.values(0)[W1] != d.values(1)[W1]


def test_seed_defaults_to_the_experiments() -> None:
    d = build_design(PAPER, [f'{W1}=uniform(-1.0, 1.0)'], samples=2, sets={'seed': 7})
    assert d.seed == 7


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'vary': [f'{W1}=uniform(-1.0, 1.0)']}, 'a distribution needs --samples N'),
    ({'vary': [f'{W1}=[0.1, 0.2]'], 'samples': 3}, 'no --vary gives a distribution'),
    ({'vary': [f'{W1}=[0.1]', f'{W1}=[0.2]']}, 'varied twice'),
    ({'vary': [f'{W1}=[0.1]'], 'sets': {W1: 0.3}}, r'--set fixes the same parameter'),
    ({'vary': ['duration=[1.0]'], 'duration': 2.0}, r'--duration fixes the same parameter'),
    ({'vary': []}, 'at least one --vary'),
    ({'vary': [f'{W1}=[0.1]'], 'sets': {'ismc_controller.xi': -1.0}}, 'ismc_controller.xi'),
])
def test_bad_designs(kwargs: dict[str, Any], match: str) -> None:
    vary = kwargs.pop('vary')
    with pytest.raises(ConfigError, match=match):
        build_design(PAPER, vary, **kwargs)


def test_samples_are_built_as_load_experiment_builds_them() -> None:
    d = build_design(PAPER, [f'{W1}=lin(-1.0, 1.0, 3)', 'ismc_controller.C[2]=[-4.0, -5.0]'],
                     sets={'ismc_controller.c2': 2.0}, duration=1.0)
    for i in range(d.size):
        want = load_experiment(PAPER, d.overrides(i))
        assert d.experiment(i) == want.replace(name=f'paper-{i}')


def test_a_bad_sample_is_named_with_its_index_and_parameter() -> None:
    d = build_design(PAPER, ['ismc_controller.xi=[0.01, 0.02, 0.03, -1.0, 0.04]'])
    validate(d, [0, 1, 2, 4])
    with pytest.raises(ConfigError, match=r'^sample 3 \(ismc_controller.xi=-1.0\): '
                       r'ismc_controller.xi: expected a number > 0') as info:
        validate(d)
    assert '\n' not in str(info.value)


# --- running and the outputs ---------------------------------------------------------------------


def test_results_equal_simulate_and_compute_metrics() -> None:
    d = build_design(PAPER, [f'{W1}=[-1.0, 1.0]', 'ismc_controller.C[3]=[0.009, 1.0e+6]'],
                     duration=SHORT)
    exps = validate(d)
    results, facts = run_samples(list(enumerate(exps)), progress=False, size=3)
    assert facts['chunks'] == 2
    for exp, r in zip(exps, results, strict=True):
        res = simulate(exp)
        assert r.failed == res.failed
        want = compute_metrics(res.columns, exp)
        assert list(r.metrics) == list(want)
        # streamed (test_streaming.py): sums to a few ulps, the rest (and a failed run) exact
        assert all(same(r.metrics[k], want[k], 1e-12 * abs(want[k])) for k in want)
        if res.failed:
            assert all(same(r.metrics[k], want[k]) for k in want)
    assert [r.failed for r in results] == [False, True, False, True]  # C[3] = 1e6 diverges


def test_in_process_chunks_hold_a_kernel_tile_per_thread(monkeypatch: Any) -> None:
    # one chunk at a time in-process: it gets at least threads x loop.LANES samples (a full
    # tile per thread), fewer only when there are fewer samples; a cluster's chunks keep 4 per
    # worker for the balance
    import numba

    from cartpend_ros.core import loop
    from cartpend_ros.sweep import chunk_size

    monkeypatch.setattr(loop, 'LANES', 2)
    threads = int(numba.get_num_threads())
    d = build_design(PAPER, [f'{W1}=uniform(-1, 1)'], samples=4 * threads + 1, seed=3,
                     duration=0.01)
    items = list(enumerate(validate(d)))
    _, facts = run_samples(items, progress=False)
    assert facts['chunk_size'] == 2 * threads and facts['chunks'] == 3
    exps = [e for _, e in items]
    assert chunk_size(exps, workers=2) == math.ceil(len(exps) / 8)
    assert chunk_size(exps, workers=2, least=5) == 5
    assert chunk_size(exps[:3], least=512) == 3  # never more than there are samples


@pytest.mark.parametrize('sets', [
    {},
    {'fdi_attacker.attack.type': 'noise'},
    {'plant.disturbance.type': 'noise'},
    {'plant.sensor_noise': [0.0, 1.0e-3, 0.0, 0.0]},
    {'fdi_attacker.sensor_attack.type': 'noise',
     'fdi_attacker.sensor_attack.channels': [1.0, 0.0, 0.0, 0.0]},
    {'fdi_attacker.attack.type': 'noise', 'plant.disturbance.type': 'noise',
     'plant.sensor_noise': [1.0e-3, 1.0e-3, 0.0, 0.0], 'fdi_attacker.sensor_attack.type': 'noise',
     'fdi_attacker.sensor_attack.channels': [1.0, 0.0, 0.0, 0.0]},
])
def test_draws_per_step_are_the_draws_the_loop_holds(sets: dict[str, object]) -> None:
    # the chunk's memory budget counts exactly the per-step arrays simulate_batch builds
    from cartpend_ros.core.loop import _Prepared
    from cartpend_ros.sweep import chunk_size
    from cartpend_ros.sweep.backends import CHUNK_BYTES, draws_per_step

    exp = load_experiment(PAPER, overrides={**sets, 'duration': 0.5})
    prep = _Prepared(exp, exp.n_steps(), False)
    held = sum(getattr(prep, a).size for a in ('na', 'nd', 'ns', 'sn'))
    assert held == draws_per_step(exp) * exp.n_steps()
    if held:  # the budget binds once a chunk's draws would exceed it
        long = dataclasses.replace(exp, duration=600.0)
        per = long.n_steps() * draws_per_step(long) * 8
        assert chunk_size([long] * 4000, least=512) == min(512, CHUNK_BYTES // per)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


_BAR = (r'  sweep \[(#*)\.*\] (\d)/2 samples +([0-9.]+) %  +[0-9.]+ s, ETA +[0-9.]+ s, +'
        r'([0-9]+|nan|inf) sim s/s')


@pytest.mark.parametrize('tty', [False, True])
def test_progress_bar(monkeypatch: Any, tty: bool) -> None:
    d = build_design(PAPER, [f'{W1}=[-1.0, 1.0]'], duration=SHORT)
    items = list(enumerate(validate(d)))
    stream = _Terminal() if tty else io.StringIO()
    monkeypatch.setattr(sys, 'stderr', stream)
    run_samples(items, size=1)
    text = stream.getvalue()
    # the first chunk is drawn (nothing was drawn before), the last one always
    if tty:  # redrawn in place; the line is ended once every sample is done
        assert text.startswith('\r') and text.endswith('\n') and text.count('\n') == 1
        lines = text[1:-1].split('\r')
    else:
        assert '\r' not in text
        lines = text.splitlines()
    got = [re.fullmatch(_BAR, line) for line in lines]
    assert all(got), lines
    assert [(len(m[1]), m[2], m[3]) for m in got if m] == [(15, '1', '50.0'), (30, '2', '100.0')]
    stream.truncate(0)
    run_samples(items, size=1, progress=False)
    assert stream.getvalue() == ''


def test_cli_writes_csv_json_summary_and_1d_plot(tmp_path: Path, capsys: Any) -> None:
    code, out = sweep(tmp_path, '--vary', f'{W1}=lin(-1.0, 1.0, 3)', '--duration', str(SHORT))
    assert code == 0
    rows = read_csv(out / 'samples.csv')
    assert len(rows) == 3
    assert list(rows[0])[:4] == ['index', W1, 'failed', 'n_steps']
    assert 'e_x_rms_settled' in rows[0]
    assert [r[W1] for r in rows] == ['-1.0', '0.0', '1.0']
    exp = load_experiment(PAPER, {W1: 0.0, 'duration': SHORT})
    want = compute_metrics(simulate(exp).columns, exp)
    assert float(rows[1]['e_x_rms_settled']) == want['e_x_rms_settled']
    assert rows[1]['failed'] == '0'
    assert (out / 'figures' / 'sweep_fdi_attacker.attack.W_1.png').stat().st_size > 1000
    doc = json.loads((out / 'sweep.json').read_text())
    assert doc['design']['seed'] == 0
    assert doc['design']['vary'][0]['values'] == [-1.0, 0.0, 1.0]
    assert doc['versions']['numpy'] == np.__version__
    assert doc['run']['backend'] == 'local in-process'
    assert doc['run']['peak_rss_mb'] > 0
    text = (out / 'summary.md').read_text()
    assert '| `fdi_attacker.attack.W[1]` | `lin(-1.0, 1.0, 3)` | N |' in text
    assert 'sweep [' in capsys.readouterr().err  # the progress bar


def test_cli_2d_grid_heat_maps(tmp_path: Path) -> None:
    code, out = sweep(tmp_path, '--vary', f'{W1}=[-1.0, 0.0, 1.0]', '--vary',
                      'ismc_controller.compensation=[true, false]', '--duration', str(SHORT))
    assert code == 0
    assert len(read_csv(out / 'samples.csv')) == 6
    assert (out / 'figures' / 'heatmap_e_x_rms_settled.png').exists()
    assert (out / 'figures' / 'sweep_fdi_attacker.attack.W_1.png').exists()  # one line each


def test_cli_random_design_histograms_and_only(tmp_path: Path) -> None:
    args = ['--vary', f'{W1}=uniform(-2.0, 2.0)', '--vary', 'ismc_controller.c2=normal(1.7, 0.2)',
            '--samples', '6', '--seed', '42', '--duration', str(SHORT)]
    code, out = sweep(tmp_path, *args)
    assert code == 0
    rows = read_csv(out / 'samples.csv')
    assert len(rows) == 6
    assert (out / 'figures' / 'histograms.png').exists()
    assert (out / 'figures' / 'scatter_e_x_rms_settled.png').exists()
    # sample 3 alone (the --only of run_sweep) is sample 3 of the whole sweep
    from cartpend_ros.cli import build_parser
    from cartpend_ros.sweep import run_sweep

    ns = build_parser().parse_args(['sweep', PAPER, *args, '--out', str(tmp_path / 'one')])
    ns.only = [3]
    assert run_sweep(ns) == 0
    alone = read_csv(tmp_path / 'one' / 'samples.csv')
    assert alone == [rows[3]]


def test_keep_tables(tmp_path: Path) -> None:
    code, out = sweep(tmp_path, '--vary', f'{W1}=[0.5, 0.7]', '--duration', str(SHORT),
                      '--keep-tables')
    assert code == 0
    table = read_table(out / 'tables' / 'sample_000001.csv')
    res = simulate(load_experiment(PAPER, {W1: 0.7, 'duration': SHORT}))
    assert list(table) == list(res.columns)
    for k, v in res.columns.items():
        np.testing.assert_array_equal(table[k], v)


def test_keep_tables_gives_the_same_samples_csv(tmp_path: Path) -> None:
    """The metrics are streamed with or without the tables (a diverged sample's come from its
    table either way): samples.csv is the same file."""
    args = ('--vary', f'{W1}=uniform(-2.0, 2.0)', '--vary', 'ismc_controller.C[3]=[0.009, 1.0e+6]',
            '--samples', '5', '--seed', '3', '--duration', str(SHORT))
    code_a, a = sweep(tmp_path, *args, name='bare')
    code_b, b = sweep(tmp_path, *args, '--keep-tables', name='kept')
    assert code_a == code_b == 0
    assert (a / 'samples.csv').read_bytes() == (b / 'samples.csv').read_bytes()
    assert len(list((b / 'tables').iterdir())) == 10
    rows = read_csv(a / 'samples.csv')
    assert [r['failed'] for r in rows] == ['0'] * 5 + ['1'] * 5


def test_cli_validates_every_sample_before_any_work(tmp_path: Path, capsys: Any) -> None:
    code, out = sweep(tmp_path, '--vary', 'ismc_controller.xi=[0.01, 0.02, 0.03, -1.0]')
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith('error: sample 3 (ismc_controller.xi=-1.0): ismc_controller.xi')
    assert not out.exists()


@pytest.mark.parametrize(('argv', 'match'), [
    (['--vary', f'{W1}=lin(1.0, 2.0)'], 'takes 3 arguments'),
    (['--vary', f'{W1}=uniform(-1.0, 1.0)'], 'needs --samples N'),
    (['--vary', f'{W1}=[0.1, 0.2]', '--samples', '3'], 'no --vary gives a distribution'),
    (['--vary', f'{W1}=[0.1]', '--scheduler', 'localhost:8786'], 'tcp://HOST:PORT'),
    (['--vary', f'{W1}=[0.1]', '--set', 'ismc_controller.nope=1.0'], 'unknown parameter'),
    (['--vary', f'{W1}=[0.1]', '--graph', '2'], 'only 1 sample'),
    (['--vary', 'nope=[0.1]'], "unknown parameter 'nope'"),
])
def test_cli_bad_input_exits_2(tmp_path: Path, capsys: Any, argv: list[str], match: str) -> None:
    code, out = sweep(tmp_path, *argv, '--duration', str(SHORT))
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('error: ')
    assert match in err[0]
    assert not out.exists()


def test_cli_never_overwrites_out(tmp_path: Path, capsys: Any) -> None:
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'keep.txt').write_text('x')
    code, _ = sweep(tmp_path, '--vary', f'{W1}=[0.1]', '--duration', str(SHORT))
    assert code == 2
    assert 'never overwritten' in capsys.readouterr().err


def test_diverging_samples_are_rows_not_errors(tmp_path: Path) -> None:
    code, out = sweep(tmp_path, '--vary', 'ismc_controller.C[3]=[0.009, 1.0e+6]',
                      '--duration', '1.0')
    assert code == 0
    rows = read_csv(out / 'samples.csv')
    assert [r['failed'] for r in rows] == ['0', '1']
    assert rows[1]['e_x_rms'] == 'nan'
    assert json.loads((out / 'sweep.json').read_text())['failed'][0]['index'] == 1


# --- --graph: comparing the bag with the offline run ---------------------------------------------


def test_graph_indices() -> None:
    assert graph_indices(10, 0) == []
    assert graph_indices(10, 1) == [0]
    assert graph_indices(10, 3) == [0, 4, 9]  # round half to even: 4.5 -> 4
    assert graph_indices(3, 3) == [0, 1, 2]


@pytest.fixture(scope='module')
def short_run() -> dict[str, np.ndarray]:
    return dict(simulate(load_experiment(PAPER, {'duration': SHORT})).columns)


def test_compare_columns(short_run: dict[str, np.ndarray]) -> None:
    cols = {k: v.copy() for k, v in short_run.items()}
    assert compare_columns(cols, short_run)[0]
    shifted = {**cols, 'x': cols['x'] + 2e-9}
    ok, diff, col, msg = compare_columns(shifted, short_run)
    assert not ok and col == 'x' and diff == pytest.approx(2e-9, rel=1e-3)
    assert 'differ by more than 1e-09: x' in msg
    ok, _, col, msg = compare_columns({k: v for k, v in cols.items() if k != 'w_hat_2'},
                                      short_run)
    assert not ok and 'lacks column(s) w_hat_2' in msg
    extras_missing = {k: v for k, v in cols.items() if k != 'tau_1'}
    ok, _, _, msg = compare_columns(extras_missing, short_run)
    assert ok and 'not in the bag: tau_1' in msg


@pytest.mark.parametrize('column', ['theta', 'w_hat_1', 'effort'])
@pytest.mark.parametrize(('delta', 'match'), [(0.0, True), (5e-10, True), (2e-9, False),
                                              (1e-3, False), (math.nan, False)])
def test_compare_columns_one_cell(short_run: dict[str, np.ndarray], column: str, delta: float,
                                  match: bool) -> None:
    bag = {k: v.copy() for k, v in short_run.items()}
    bag[column][17] += delta
    ok, diff, worst, msg = compare_columns(bag, short_run)
    assert ok is match, msg
    if delta == 0.0:
        assert diff == 0.0 and msg.startswith(f'{len(short_run)} columns match')
    elif math.isnan(delta):
        assert (diff, worst) == (math.inf, column)
        assert msg.endswith(f': {column}')
    else:
        assert worst == column and diff == pytest.approx(delta, rel=1e-3)
        assert (f'differ by more than 1e-09: {column}' in msg) is not match


def _mock_graph(monkeypatch: Any, perturb: float) -> list[Path]:
    """run_experiment_graph and read_bag replaced: the bag is the offline run of the sample's
    W[1], its theta shifted by ``perturb``."""
    import cartpend_ros.analysis.bag as bag
    import cartpend_ros.graph as graph

    calls: list[Path] = []

    def run_experiment_graph(exp: Any, rundir: Path, *, attacker: bool = True,
                             quiet: bool = False) -> Any:
        assert quiet and exp.mode == 'lockstep'
        calls.append(rundir)
        (rundir / 'bag').mkdir(parents=True)
        (rundir / 'exp.json').write_text(json.dumps({'W1': exp.fdi_attacker.attack.W[1]}))
        return graph.GraphRun(rundir, rundir / 'bag', 0, 'ok')

    def read_bag(path: Path) -> Any:
        w1 = json.loads((Path(path).parent / 'exp.json').read_text())['W1']
        cols = dict(simulate(load_experiment(PAPER, {W1: w1, 'duration': SHORT})).columns)
        cols['theta'] = cols['theta'] + perturb
        return types.SimpleNamespace(columns=cols)

    monkeypatch.setattr(graph, 'run_experiment_graph', run_experiment_graph)
    monkeypatch.setattr(bag, 'read_bag', read_bag)
    return calls


def test_graph_replay_mismatch_exits_1(tmp_path: Path, monkeypatch: Any, capsys: Any) -> None:
    calls = _mock_graph(monkeypatch, 1e-6)
    code, out = sweep(tmp_path, '--vary', f'{W1}=[-1.0, 0.0, 1.0]', '--duration', str(SHORT),
                      '--graph', '2')
    assert code == 1
    assert [p.name for p in calls] == ['sample_000000', 'sample_000002']
    assert 'replay of sample(s) 0, 2 did not match' in capsys.readouterr().err
    checks = json.loads((out / 'sweep.json').read_text())['graph_checks']
    assert [(c['index'], c['ok'], c['worst_column']) for c in checks] == [
        (0, False, 'theta'), (2, False, 'theta')]
    assert checks[0]['max_abs_diff'] == pytest.approx(1e-6, rel=1e-6)
    assert '## ROS 2 graph replays' in (out / 'summary.md').read_text()
    assert (out / 'samples.csv').exists()


@pytest.mark.ros
@pytest.mark.slow
def test_graph_replay_matches_the_offline_run(tmp_path: Path, monkeypatch: Any) -> None:
    """The real replay: the graph's bag of samples 0 and 2 against their offline runs."""
    pytest.importorskip('rclpy')
    from cartpend_ros.analysis.bag import read_bag

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    code, out = sweep(tmp_path, '--vary', f'{W1}=[-1.0, 0.0, 1.0]', '--duration', '0.3',
                      '--graph', '2')
    checks = json.loads((out / 'sweep.json').read_text())['graph_checks']
    assert code == 0, checks
    assert [(c['index'], c['ok']) for c in checks] == [(0, True), (2, True)], checks
    assert all(c['max_abs_diff'] <= 1e-9 for c in checks)
    assert sorted(p.name for p in (out / 'graph').iterdir()) == ['sample_000000',
                                                                  'sample_000002']
    # the comparison sees the sample: sample 0's bag does not match sample 2's offline run
    bag = read_bag(out / 'graph' / 'sample_000000' / 'bag').columns
    other = simulate(load_experiment(PAPER, {W1: 1.0, 'duration': 0.3})).columns
    ok, _, _, msg = compare_columns(bag, other)
    assert not ok, msg


# --- Dask and the real graph (slow) --------------------------------------------------------------


@pytest.fixture(scope='module')
def cluster() -> Any:
    distributed = pytest.importorskip('distributed')
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host='127.0.0.1', dashboard_address=None) as c:
        yield c


def _rows_equal(a: list[dict[str, str]], b: list[dict[str, str]], tol: float = 1e-12) -> None:
    assert len(a) == len(b)
    assert list(a[0]) == list(b[0])
    for ra, rb in zip(a, b, strict=True):
        for k in ra:
            try:
                x, y = float(ra[k]), float(rb[k])
            except ValueError:
                assert ra[k] == rb[k], k
                continue
            assert same(x, y, tol * max(1.0, abs(x))), (ra['index'], k, x, y)


@pytest.mark.slow
def test_local_and_local_cluster_agree(tmp_path: Path, cluster: Any) -> None:
    """Acceptance: a 2-D grid and a 1,000-sample random design, locally and on a LocalCluster."""
    designs = {
        'grid': ['--vary', f'{W1}=lin(-2.0, 2.0, 5)', '--vary',
                 'ismc_controller.compensation=[true, false]', '--duration', '1.0'],
        'random': ['--vary', f'{W1}=uniform(-2.0, 2.0)', '--vary',
                   'ismc_controller.c2=normal(1.7, 0.2)', '--samples', '1000', '--seed', '5',
                   '--duration', '0.2'],
    }
    for name, argv in designs.items():
        code, local = sweep(tmp_path, *argv, name=f'{name}-local')
        assert code == 0
        code, remote = sweep(tmp_path, *argv, '--scheduler', cluster.scheduler_address,
                             name=f'{name}-dask')
        assert code == 0
        _rows_equal(read_csv(local / 'samples.csv'), read_csv(remote / 'samples.csv'))
        assert json.loads((remote / 'sweep.json').read_text())['run']['backend'].startswith(
            'dask tcp://127.0.0.1:')
        figs = sorted(p.name for p in (local / 'figures').iterdir())
        assert figs == sorted(p.name for p in (remote / 'figures').iterdir())
        assert figs


@pytest.mark.slow
def test_process_pool_backend_agrees() -> None:
    d = build_design(PAPER, [f'{W1}=uniform(-2.0, 2.0)'], samples=8, duration=SHORT)
    items = list(enumerate(validate(d)))
    a, _ = run_samples(items, progress=False)
    b, facts = run_samples(items, local='processes', progress=False)
    assert facts['backend'] == 'local processes (2)'
    for ra, rb in zip(a, b, strict=True):
        assert all(same(ra.metrics[k], rb.metrics[k]) for k in ra.metrics)


def test_unreachable_scheduler_exits_2(tmp_path: Path, capsys: Any) -> None:
    pytest.importorskip('distributed')
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    from cartpend_ros import sweep as sw

    monkey_timeout = pytest.MonkeyPatch()
    import distributed

    real = distributed.Client
    monkey_timeout.setattr(distributed, 'Client',
                           lambda address, timeout: real(address, timeout='1s'))
    try:
        code, out = sweep(tmp_path, '--vary', f'{W1}=[0.1]', '--duration', str(SHORT),
                          '--scheduler', f'tcp://127.0.0.1:{port}')
    finally:
        monkey_timeout.undo()
    assert code == 2
    assert 'cannot connect to the Dask scheduler' in capsys.readouterr().err
    assert sw.check_scheduler(f'tcp://127.0.0.1:{port}')
    # the scheduler is checked before any work, but the run directory exists by then
    assert not (out / 'samples.csv').exists()
