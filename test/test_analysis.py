"""Analysis of run tables: table round trip, metrics with known answers, figures, report,
run directories and compare (fast, no ROS)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.analysis import metrics as M  # noqa: N812
from cartpend_ros.analysis.compare import compare_runs
from cartpend_ros.analysis.plots import (
    OVERLAY_FIGURES,
    PAPER_FIGURES,
    overlay_figures,
    paper_figures,
)
from cartpend_ros.analysis.report import lambda_bound, write_report
from cartpend_ros.analysis.rundir import new_run_dir, write_run_dir
from cartpend_ros.analysis.table import (
    EXTRA_COLUMNS,
    column_order,
    n_weights,
    read_table,
    write_table,
)
from cartpend_ros.core.columns import BASE_COLUMNS
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.params import Experiment

DOCS = Path(__file__).resolve().parents[1] / 'docs' / 'metrics.md'


def _experiment_module():
    """cartpend_ros.experiment with dump/load, or skip (it is written in parallel)."""
    mod = pytest.importorskip('cartpend_ros.experiment')
    if not (hasattr(mod, 'dump_experiment') and hasattr(mod, 'load_experiment')):
        pytest.skip('cartpend_ros.experiment lacks dump_experiment/load_experiment')
    return mod


def make_exp(duration: float = 2.0, dt: float = 0.001, **kw) -> Experiment:
    return Experiment(name='t').replace(duration=duration, dt=dt, **kw)


def make_table(n: int = 2000, dt: float = 0.001, n_w: int = 4,
               e: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """A synthetic run table: zero reference, plant state = e (default decaying), zero forces."""
    t = np.arange(n) * dt
    if e is None:
        e = np.column_stack([0.5 * np.exp(-t), 0.7 * np.exp(-2 * t), 0.3 * np.exp(-t),
                             -0.1 * np.exp(-t)])
    cols: dict[str, np.ndarray] = {'t': t}
    for j, s in enumerate(('x', 'theta', 'x_dot', 'theta_dot')):
        cols[s] = e[:, j].copy()
        cols[f'{s}_ref'] = np.zeros(n)
    for c in ('effort_cmd', 'effort', 'attack', 'sliding_surface'):
        cols[c] = np.zeros(n)
    for i in range(1, n_w + 1):
        cols[f'w_hat_{i}'] = np.zeros(n)
    return cols


# --- table ---------------------------------------------------------------------------------


def test_column_order() -> None:
    cols = column_order(2, ['zzz', 'late', 'reference_input'])
    assert cols[:13] == list(BASE_COLUMNS)
    assert cols[13:] == ['w_hat_1', 'w_hat_2', 'reference_input', 'late', 'zzz']
    assert n_weights(cols) == 2
    assert n_weights(['w_hat_1', 'w_hat_3']) == 1


def test_table_round_trip_bit_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 500
    names = column_order(4, EXTRA_COLUMNS)
    cols = {c: rng.standard_normal(n) * 10.0 ** rng.integers(-320, 300, n) for c in names}
    cols['x'][:8] = [5e-324, -5e-324, 2.2250738585072014e-308 / 3, -0.0, 0.0,
                     1.7976931348623157e308, math.pi, 0.1]
    cols['theta'][:3] = [np.nan, np.inf, -np.inf]
    cols['late'] = (rng.random(n) < 0.5).astype(bool)
    shuffled = dict(reversed(list(cols.items())))  # order given must not matter
    path = write_table(tmp_path / 'table.csv', shuffled)
    back = read_table(path)
    assert list(back) == names
    for c in names:
        a = np.asarray(cols[c], dtype=np.float64)
        b = back[c]
        assert b.dtype == np.float64
        nan = np.isnan(a)
        assert np.array_equal(nan, np.isnan(b)), c
        assert np.array_equal(a[~nan].view(np.uint64), b[~nan].view(np.uint64)), c
    assert math.copysign(1.0, back['x'][3]) == -1.0


def test_table_other_columns_keep_given_order(tmp_path: Path) -> None:
    cols = make_table(5, n_w=2)
    cols['b_extra'] = np.ones(5)
    cols['a_extra'] = np.ones(5)
    cols['lambda_min_M'] = np.ones(5)
    header = write_table(tmp_path / 't.csv', cols).read_text().splitlines()[0].split(',')
    assert header[13:] == ['w_hat_1', 'w_hat_2', 'lambda_min_M', 'b_extra', 'a_extra']


@pytest.mark.parametrize(('text', 'match'), [
    ('', 'empty file'),
    ('a,b\n1,2\n', 'lacks column'),
    (','.join(reversed(BASE_COLUMNS)) + '\n' + ','.join(['0'] * 13) + '\n', 'out of order'),
    (','.join(BASE_COLUMNS) + '\n', 'no rows'),
    (','.join(BASE_COLUMNS) + '\n' + ','.join(['0'] * 12) + ',abc\n', 'malformed'),
    (','.join(BASE_COLUMNS) + '\n' + ','.join(['0'] * 12) + '\n', 'malformed|rows have'),
    (','.join([*BASE_COLUMNS, 't']) + '\n' + ','.join(['0'] * 14) + '\n', 'duplicate'),
])
def test_read_table_rejects_malformed(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_table(path)
    assert 'bad.csv' in str(info.value)


def test_read_table_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r'nope\.csv'):
        read_table(tmp_path / 'nope.csv')


def test_write_table_rejects(tmp_path: Path) -> None:
    cols = make_table(5)
    del cols['attack']
    with pytest.raises(InputError, match='attack'):
        write_table(tmp_path / 't.csv', cols)
    cols = make_table(5)
    cols['x'] = np.zeros(4)
    with pytest.raises(InputError, match='column x'):
        write_table(tmp_path / 't.csv', cols)
    cols = make_table(5, n_w=0)
    cols['w_hat_2'] = np.zeros(5)
    with pytest.raises(InputError, match='w_hat_1'):
        write_table(tmp_path / 't.csv', cols)


# --- metrics -------------------------------------------------------------------------------


def test_constant_error_rms_iae_max() -> None:
    n, dt, a = 1000, 0.002, -0.3
    e = np.full((n, 4), a)
    m = M.compute_metrics(make_table(n, dt, e=e), make_exp(n * dt, dt))
    T = n * dt
    for name in M.ERROR_NAMES:
        assert m[f'{name}_rms'] == pytest.approx(abs(a), rel=1e-12)
        assert m[f'{name}_iae'] == pytest.approx(abs(a) * T, rel=1e-12)
        assert m[f'{name}_max'] == pytest.approx(abs(a), rel=1e-12)
        assert m[f'{name}_iae_settled'] == pytest.approx(abs(a) * T / 2, rel=1e-12)
    assert m['duration'] == pytest.approx(T)
    assert m['settle_time'] == pytest.approx(T / 2)  # min(10 s, T/2)
    assert math.isnan(m['e_x_settling_time'])  # never enters its band (2 % of the peak)


def test_sine_error_rms() -> None:
    n, dt, A = 20000, 0.001, 0.8
    t = np.arange(n) * dt
    e = np.column_stack([A * np.sin(2 * np.pi * t)] * 4)  # 20 whole periods
    m = M.compute_metrics(make_table(n, dt, e=e), make_exp(n * dt, dt))
    assert m['e_x_rms'] == pytest.approx(A / math.sqrt(2), rel=1e-6)
    assert m['e_theta_iae'] == pytest.approx(2 * A / math.pi * n * dt, rel=1e-4)
    assert m['settle_time'] == 10.0
    assert m['e_x_rms_settled'] == pytest.approx(A / math.sqrt(2), rel=1e-6)
    # A sine never settles; this one ends at -0.005, inside the band, for its last 3 rows.
    assert m['e_x_settling_time'] == pytest.approx(n * dt - 3 * dt)
    m = M.compute_metrics(make_table(n, dt, e=np.cos(2 * np.pi * t)[:, None] * np.ones(4)),
                          make_exp(n * dt, dt))
    assert math.isnan(m['e_x_settling_time'])  # still outside the band at the last row


def test_settling_time_of_exponential() -> None:
    n, dt, tau = 20000, 0.001, 1.5
    t = np.arange(n) * dt
    e = np.column_stack([0.5 * np.exp(-t / tau), 0.2 * np.exp(-t / tau), 0 * t, 0 * t])
    m = M.compute_metrics(make_table(n, dt, e=e), make_exp(n * dt, dt))
    expected = tau * math.log(1 / M.SETTLE_FRACTION)  # |e| = 2 % of its peak
    assert m['e_x_settling_time'] == pytest.approx(expected, abs=dt)
    assert m['e_theta_settling_time'] == pytest.approx(expected, abs=dt)
    # The floor: a tiny error never leaves max(2 %, 1e-3) -> settled from the start.
    assert M.settling_time(t, 5e-4 * np.exp(-t)) == 0.0


def test_forces_energy_and_chattering() -> None:
    n, dt = 1000, 0.001
    cols = make_table(n, dt)
    cols['effort_cmd'] = np.full(n, 2.0)
    square = np.where((np.arange(n) // 10) % 2 == 0, 1.0, -1.0)  # switches every 10 steps
    cols['attack'] = square - 2.0
    cols['effort'] = cols['effort_cmd'] + cols['attack']
    m = M.compute_metrics(cols, make_exp(n * dt, dt))
    T = n * dt
    assert m['effort_cmd_energy'] == pytest.approx(4.0 * T, rel=1e-12)
    assert m['effort_energy'] == pytest.approx(1.0 * T, rel=1e-12)
    assert m['attack_energy'] == pytest.approx(np.sum((square - 2.0) ** 2) * dt, rel=1e-12)
    switches = n // 10 - 1
    assert m['chattering'] == pytest.approx(2.0 * switches / T, rel=1e-12)
    assert m['chattering_cmd'] == 0.0
    assert m['effort_max'] == 1.0


def test_weights_comparable_and_sigma_estimate() -> None:
    n, dt = 1000, 0.001
    exp = make_exp(n * dt, dt)
    W = np.asarray(exp.fdi_attacker.attack.W)
    cols = make_table(n, dt)
    E = M.error_matrix(cols)
    sigma = np.tanh(E) @ W
    cols['attack'] = sigma
    for i in range(4):
        cols[f'w_hat_{i + 1}'] = np.full(n, W[i])
    m = M.compute_metrics(cols, exp)
    assert m['w_comparable'] == 1.0
    assert m['w_err_final'] == 0.0
    assert m['w_rel_err_final'] == 0.0
    assert m['sigma_est_rms_err'] == pytest.approx(0.0, abs=1e-15)
    assert m['sigma_est_rel_rms_err'] == pytest.approx(0.0, abs=1e-12)
    assert m['w_hat_2_final'] == W[1]
    # Estimate zero: ||W_hat - W|| = ||W||, sigma_hat = 0 -> relative error 1.
    for i in range(4):
        cols[f'w_hat_{i + 1}'] = np.zeros(n)
    m = M.compute_metrics(cols, exp)
    assert m['w_err_final'] == pytest.approx(np.linalg.norm(W))
    assert m['w_err_rms'] == pytest.approx(np.linalg.norm(W))
    assert m['w_rel_err_final'] == pytest.approx(1.0)
    assert m['sigma_est_rel_rms_err'] == pytest.approx(1.0)


def test_weights_not_comparable() -> None:
    base = make_exp()
    att = base.fdi_attacker.attack
    import dataclasses

    logistic = base.replace(fdi_attacker=dataclasses.replace(
        base.fdi_attacker, attack=dataclasses.replace(att, psi='logistic')))
    none = base.replace(fdi_attacker=dataclasses.replace(
        base.fdi_attacker, attack=dataclasses.replace(att, type='none')))
    for exp, n_w in ((logistic, 4), (none, 4), (base, 3)):
        m = M.compute_metrics(make_table(n_w=n_w), exp)
        assert m['w_comparable'] == 0.0
        for k in ('w_err_final', 'w_err_rms', 'w_err_rms_settled', 'w_rel_err_final'):
            assert math.isnan(m[k])
    # 3 weights against the controller's 4 tanh features: no sigma estimate either.
    m = M.compute_metrics(make_table(n_w=3), base)
    assert math.isnan(m['sigma_est_rms_err'])


def test_lambda_min_and_theorem1_fraction() -> None:
    n = 1000
    exp = make_exp(1.0)  # eta = 1.6: the condition is lambda_min > 0.15625
    cols = make_table(n)
    cols['lambda_min_M'] = np.where(np.arange(n) < 250, 0.2, 0.1)
    m = M.compute_metrics(cols, exp)
    assert m['theorem1_fraction'] == pytest.approx(0.25)
    assert m['lambda_min_M_min'] == 0.1
    assert m['lambda_min_M_max'] == 0.2
    assert m['lambda_min_M_mean'] == pytest.approx(0.125)
    assert math.isnan(M.compute_metrics(make_table(n), exp)['theorem1_fraction'])


def test_realtime_metrics() -> None:
    n = 1000
    cols = make_table(n)
    lat = np.linspace(0.0, 0.01, n)
    lat[-10:] = np.nan
    cols['latency'] = lat
    cols['late'] = (np.arange(n) < 5).astype(float)
    cols['missing'] = np.isnan(lat).astype(float)
    m = M.compute_metrics(cols, make_exp(1.0))
    ok = lat[np.isfinite(lat)]
    assert m['latency_p50'] == pytest.approx(np.median(ok))
    assert m['latency_p99'] == pytest.approx(np.percentile(ok, 99))
    assert m['latency_max'] == pytest.approx(ok.max())
    assert m['late_count'] == 5.0
    assert m['missing_count'] == 10.0
    assert m['on_time_share'] == pytest.approx(0.985)
    lockstep = M.compute_metrics(make_table(n), make_exp(1.0))
    for k in ('latency_p50', 'late_count', 'missing_count', 'on_time_share'):
        assert math.isnan(lockstep[k])


def test_nan_propagates_and_json_null() -> None:
    cols = make_table()
    cols['x'][100] = np.nan
    cols['effort'][5] = np.inf
    m = M.compute_metrics(cols, make_exp())
    assert m['nonfinite_rows'] == 2.0
    assert math.isnan(m['e_x_rms']) and math.isnan(m['e_x_settling_time'])
    assert math.isnan(m['effort_energy'])  # inf is reported as NaN
    assert math.isfinite(m['e_theta_rms'])
    assert all(isinstance(v, float) and (math.isfinite(v) or math.isnan(v)) for v in m.values())
    text = M.metrics_json(m)
    raw = json.loads(text)
    assert raw['e_x_rms'] is None and raw['effort_energy'] is None
    assert 'NaN' not in text and 'Infinity' not in text
    assert list(raw) == list(m)


def test_metrics_json_round_trip(tmp_path: Path) -> None:
    m = M.compute_metrics(make_table(), make_exp())
    path = tmp_path / 'metrics.json'
    path.write_text(M.metrics_json(m))
    back = M.load_metrics(path)
    assert list(back) == list(m)
    for k, v in m.items():
        assert (math.isnan(v) and math.isnan(back[k])) or v == back[k], k
    path.write_text('[1, 2]')
    with pytest.raises(InputError, match='object'):
        M.load_metrics(path)


def test_compute_metrics_rejects() -> None:
    cols = make_table()
    del cols['sliding_surface']
    with pytest.raises(InputError, match='sliding_surface'):
        M.compute_metrics(cols, make_exp())


def test_every_metric_key_documented() -> None:
    text = DOCS.read_text()
    keys = list(M.compute_metrics(make_table(), make_exp()))
    for key in [*M.METRICS, *keys]:
        doc_key = 'w_hat_<i>_final' if key.startswith('w_hat_') else key
        assert f'`{doc_key}`' in text, key


# --- figures, report -----------------------------------------------------------------------


def test_paper_figures_written(tmp_path: Path) -> None:
    cols = make_table(500)
    paths = paper_figures(cols, make_exp(0.5), tmp_path / 'figures')
    assert [p.name for p in paths] == list(PAPER_FIGURES)
    for p in paths:
        assert p.is_file() and p.stat().st_size > 1000
        assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_overlay_figures_written(tmp_path: Path) -> None:
    exp = make_exp(0.5)
    runs = [('a', make_table(500)), ('b$', make_table(400))]
    paths = overlay_figures(runs, tmp_path, experiments=[exp, exp])
    assert [p.name for p in paths] == list(OVERLAY_FIGURES)
    assert all(p.stat().st_size > 1000 for p in paths)
    # Without experiments there is no ||W_hat - W|| figure.
    assert len(overlay_figures(runs, tmp_path / 'x')) == 3


def test_report_theorem1_sentence(tmp_path: Path) -> None:
    exp = make_exp()
    cols = make_table()
    cols['lambda_min_M'] = np.full(len(cols['t']), 0.01)
    m = M.compute_metrics(cols, exp)
    assert m['theorem1_fraction'] == 0.0
    figs = paper_figures(cols, exp, tmp_path / 'figures')
    text = write_report(tmp_path, exp, m, figs, notes=['a note']).read_text()
    assert 'never held' in text and 'cannot hold' in text
    assert f'{lambda_bound(exp):.3g}' in text  # ||B||^2 / chi of the paper preset, ~0.0207
    assert 'η·λ_min(M) > 1/4' in text
    assert '](figures/fig1_paths.png)' in text
    assert '- a note' in text
    assert 'W = [-0.2, -0.5, -0.07, 0.1] N' in text
    assert '`e_x_rms`' in text
    assert 'integral of \\|e_x\\|' in text  # pipes escaped inside the Markdown table
    cols['lambda_min_M'][:500] = 0.5
    m = M.compute_metrics(cols, exp)
    text = write_report(tmp_path, exp, m, figs).read_text()
    assert 'held for 25 % of the run' in text
    text = write_report(tmp_path, exp, M.compute_metrics(make_table(), exp), figs).read_text()
    assert 'not recorded' in text


def test_lambda_bound_paper_preset() -> None:
    exp = Experiment(name='t')
    assert exp.ismc_controller.eta * lambda_bound(exp) < M.THEOREM1_BOUND


# --- run directories -----------------------------------------------------------------------


def test_new_run_dir_default_and_suffix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cartpend_ros.analysis import rundir

    monkeypatch.setattr(rundir, 'utc_stamp', lambda now=None: '20250101T000000Z')
    a = new_run_dir(None, 'paper', base=tmp_path / 'runs')
    b = new_run_dir(None, 'paper', base=tmp_path / 'runs')
    c = new_run_dir(None, 'pa per/x', base=tmp_path / 'runs')
    assert a.name == '20250101T000000Z-paper'
    assert b.name == '20250101T000000Z-paper-2'
    assert c.name == '20250101T000000Z-pa_per_x'
    assert a.is_dir() and b.is_dir()


def test_utc_stamp_format() -> None:
    import re

    from cartpend_ros.analysis.rundir import utc_stamp

    assert re.fullmatch(r'\d{8}T\d{6}Z', utc_stamp())


def test_new_run_dir_never_overwrites(tmp_path: Path) -> None:
    out = tmp_path / 'out'
    assert new_run_dir(str(out), 'x') == out  # created
    assert new_run_dir(str(out), 'x') == out  # exists but empty: fine
    (out / 'table.csv').write_text('keep me')
    with pytest.raises(InputError, match='not empty'):
        new_run_dir(str(out), 'x')
    assert (out / 'table.csv').read_text() == 'keep me'
    with pytest.raises(InputError, match='not a directory'):
        new_run_dir(str(out / 'table.csv'), 'x')


def _write_run(tmp_path: Path, name: str, scale: float) -> Path:
    _experiment_module()
    exp = make_exp(1.0).replace(name=name)
    t = np.arange(1000) * 0.001
    e = np.column_stack([scale * np.sin(3 * t) + scale, scale * np.cos(t), 0 * t, 0 * t])
    cols = make_table(1000, e=e)
    cols['lambda_min_M'] = np.full(1000, 0.01)
    rundir = new_run_dir(str(tmp_path / name), name)
    write_run_dir(rundir, exp, cols, extra_notes=['synthetic'])
    return rundir


def test_write_run_dir(tmp_path: Path) -> None:
    rundir = _write_run(tmp_path, 'one', 1.0)
    for f in ('config.yaml', 'table.csv', 'metrics.json', 'report.md'):
        assert (rundir / f).is_file(), f
    from cartpend_ros.analysis.roc_plots import DETECTION_FIGURE

    assert sorted(p.name for p in (rundir / 'figures').iterdir()) == sorted(
        [*PAPER_FIGURES, DETECTION_FIGURE])
    assert 'never held' in (rundir / 'report.md').read_text()
    mod = _experiment_module()
    exp = mod.load_experiment(rundir / 'config.yaml')
    assert exp.duration == 1.0


def test_compare_two_runs(tmp_path: Path) -> None:
    a = _write_run(tmp_path, 'first', 1.0)
    b = _write_run(tmp_path, 'second', 2.0)
    out = tmp_path / 'cmp'
    assert compare_runs(argparse.Namespace(runs=[str(a), str(b)], out=str(out))) == 0
    import csv

    rows = list(csv.DictReader((out / 'comparison.csv').open()))
    assert [r['label'] for r in rows] == ['first', 'second']
    assert float(rows[0]['e_x_rms_settled_ratio']) == 1.0
    assert float(rows[0]['e_theta_rms_settled_ratio']) == 1.0
    assert float(rows[1]['e_x_rms_settled_ratio']) == pytest.approx(2.0)
    md = (out / 'comparison.md').read_text()
    assert '`first`' in md and 'figures/compare_e_x.png' in md
    assert all((out / 'figures' / f).is_file() for f in OVERLAY_FIGURES)
    # Never overwrites.
    with pytest.raises(InputError, match='not empty'):
        compare_runs(argparse.Namespace(runs=[str(a), str(b)], out=str(out)))


def test_compare_rejects_bad_run_dir(tmp_path: Path) -> None:
    (tmp_path / 'empty').mkdir()
    with pytest.raises(InputError, match=r'empty.*table\.csv'):
        compare_runs(argparse.Namespace(runs=[str(tmp_path / 'empty')] * 2, out=None))
    with pytest.raises(InputError, match='missing'):
        compare_runs(argparse.Namespace(runs=[str(tmp_path / 'missing')] * 2, out=None))
    with pytest.raises(InputError, match='at least two'):
        compare_runs(argparse.Namespace(runs=[str(tmp_path)], out=None))
