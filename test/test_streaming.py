"""Metrics accumulated while stepping (core.streaming, sweep.streamed) against compute_metrics of
the full run table: every key, every controller variant, every attack class."""

from __future__ import annotations

import math
import pickle
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cartpend_ros.analysis.metrics import compute_metrics
from cartpend_ros.core import loop
from cartpend_ros.core.loop import simulate, simulate_batch
from cartpend_ros.core.metric_rules import default_settle_time, first_settled_row
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.streaming import row_sum
from cartpend_ros.experiment import load_experiment
from cartpend_ros.sweep.backends import run_chunk
from cartpend_ros.sweep.streamed import MetricRow, first_keys, streamed_metrics

ROOT = Path(__file__).resolve().parents[1]
PAPER = Experiment(name='paper')
SHORT = PAPER.replace(duration=1.5)
RBF9 = tuple(float(v) for v in np.linspace(-1.0, 1.0, 36))

# Keys that come from a sum over rows: numpy sums pairwise, the loop with compensation, so
# they agree to a few ulps, not to the bit. Every other key must be equal.
SUMMED = ('_rms', '_iae', '_energy', 'chattering', 'sigma_est_', 'lambda_min_M_mean')
REL = 1e-12


def ctrl(exp: Experiment, **kw: Any) -> Experiment:
    return replace(exp, ismc_controller=replace(exp.ismc_controller, **kw))


def attack(exp: Experiment, **kw: Any) -> Experiment:
    atk = replace(exp.fdi_attacker.attack, **kw)
    return replace(exp, fdi_attacker=replace(exp.fdi_attacker, attack=atk))


def plant(exp: Experiment, **kw: Any) -> Experiment:
    return replace(exp, plant=replace(exp.plant, **kw))


CONTROLLER_VARIANTS: list[dict[str, Any]] = [
    {'control': 'ismc'}, {'control': 'state_feedback'},
    {'compensation': False}, {'feedforward': False},
    {'switching': 'adaptive'}, {'switching': 'adaptive', 'boundary_layer': 1e-4},
    {'weight_law': 'gradient'}, {'discretization': 'euler'},
    {'psi': 'logistic'},
    {'psi': 'rbf', 'rbf_centers': RBF9, 'rbf_width': 0.6, 'Phi': (25.0,) * 9,
     'W_hat0': (0.0,) * 9},
    {'eta': 2e4},  # eta lambda_min(M) > 1/4 on some rows: theorem1_fraction > 0
]

ATTACKS: list[dict[str, Any]] = [
    {'type': 'nn'}, {'type': 'nn', 'delta_f': 0.1, 'start': 0.4, 'stop': 1.0},
    {'type': 'nn', 'psi': 'logistic'},
    {'type': 'nn', 'psi': 'rbf', 'rbf_centers': RBF9, 'rbf_width': 0.6, 'W': (0.1,) * 9},
    {'type': 'bias', 'magnitude': 0.5, 'start': 0.5, 'stop': 1.2},
    {'type': 'ramp', 'magnitude': 0.4}, {'type': 'sine', 'magnitude': 0.3, 'frequency': 3.0},
    {'type': 'scale', 'magnitude': 1.5}, {'type': 'noise', 'magnitude': 0.2, 'start': 0.2},
    {'type': 'replay', 'shift': 0.3, 'start': 0.6},
    {'type': 'dos', 'dos_mode': 'hold', 'start': 0.5, 'stop': 0.9},
    {'type': 'dos', 'dos_mode': 'zero', 'start': 0.5},
    {'type': 'none'},
]


def _cases() -> list[tuple[str, Experiment]]:
    out = [(f'ctrl-{i}', ctrl(SHORT, **v)) for i, v in enumerate(CONTROLLER_VARIANTS)]
    out += [(f'attack-{a["type"]}-{i}', attack(SHORT, **a)) for i, a in enumerate(ATTACKS)]
    out += [('nonlinear', plant(SHORT, model='nonlinear', substeps=2)),
            ('at-rest', SHORT.replace(e0=(0.0, 0.0, 0.0, 0.0))),
            ('long', PAPER.replace(duration=12.0)),  # settled window at 10 s, not T/2
            ('odd-length', SHORT.replace(duration=1.503)),  # the last fifth: rows 1202 ...
            ('designed', load_experiment(ROOT / 'config' / 'designed.yaml',
                                         {'duration': 6.0}))]  # settles within the run
    return out


CASES = _cases()


def _metrics(res: Any, exp: Experiment, settle: float, with_lambda: bool = True
             ) -> dict[str, float] | None:
    n = exp.n_steps()
    return streamed_metrics(res.sums, exp, n, settle,
                            first_settled_row(n, exp.dt_ns, float(exp.dt), settle),
                            with_lambda=with_lambda)


def assert_metrics_equal(got: dict[str, float], want: dict[str, float]) -> None:
    assert list(got) == list(want)
    for k, w in want.items():
        g = got[k]
        if math.isnan(w):
            assert math.isnan(g), (k, g, w)
        elif any(s in k for s in SUMMED):
            assert abs(g - w) <= REL * abs(w), (k, g, w, abs(g - w) / abs(w))
        else:
            assert g == w, (k, g, w)


@pytest.fixture(scope='module')
def batch() -> list[Any]:
    exps = [e for _, e in CASES]
    settle = [default_settle_time(e.n_steps() * e.dt) for e in exps]
    return list(zip(exps, settle, simulate_batch(exps, settle_times=settle), strict=True))


@pytest.mark.parametrize('case', range(len(CASES)), ids=[c for c, _ in CASES])
def test_streamed_metrics_equal_compute_metrics(batch: list[Any], case: int) -> None:
    exp, settle, res = batch[case]
    assert not res.failed, res.message
    got = _metrics(res, exp, settle)
    assert got is not None
    assert_metrics_equal(got, compute_metrics(res.columns, exp))


def test_the_cases_exercise_the_metrics(batch: list[Any]) -> None:
    """The variants reach the branches: comparable and not, theorem 1 met on some rows, a
    settling time inside the run, an attack window open only part of the time."""
    ms = [compute_metrics(r.columns, e) for e, _, r in batch]
    assert {m['w_comparable'] for m in ms} == {0.0, 1.0}
    assert any(m['theorem1_fraction'] > 0.0 for m in ms)
    assert any(0.0 < m['attack_active_share'] < 1.0 for m in ms)
    assert any(0.0 < m['e_x_settling_time'] < m['duration'] for m in ms)
    assert any(m['e_theta_settling_time'] == 0.0 for m in ms)
    assert any(math.isnan(m['e_x_settling_time']) for m in ms)
    assert any(0.0 < m['e_x_tube_time'] < m['duration'] for m in ms)
    assert any(m['e_theta_tube_time'] == 0.0 for m in ms)
    assert any(math.isnan(m['e_x_tube_time']) for m in ms)
    # the ultimate bound is not the settled max: the window differs
    assert any(m['e_x_ultimate_bound'] < m['e_x_max_settled'] for m in ms)


def test_no_table_gives_the_same_sums(batch: list[Any]) -> None:
    """record=() keeps no column and accumulates the same bits; a lane in a batch the same as
    alone."""
    exps = [e for e, _, _ in batch]
    settle = [s for _, s, _ in batch]
    bare = simulate_batch(exps, record=(), with_lambda=True, settle_times=settle)
    for (_, _, full), r in zip(batch, bare, strict=True):
        assert r.columns == {}
        assert np.array_equal(full.sums, r.sums)
    alone = simulate_batch([exps[3]], record=(), with_lambda=True, settle_times=[settle[3]])[0]
    assert np.array_equal(alone.sums, bare[3].sums)


def test_many_lanes_one_group(monkeypatch: pytest.MonkeyPatch) -> None:
    """Full and partial tiles of one group (at most 8 lanes a tile here), per-lane W, gains
    and initial errors."""
    monkeypatch.setattr(loop, 'LANES', 8)
    rng = np.random.default_rng(3)
    exps = []
    for _ in range(2 * 8 + 5):  # on 2 threads: tiles of 6, 6, 6 and 3
        e = ctrl(SHORT, c2=float(rng.uniform(0.5, 3.0)), eta=float(rng.uniform(0.5, 3.0)))
        e = attack(e, W=tuple(float(v) for v in rng.uniform(-2, 2, 4)))
        exps.append(e.replace(e0=tuple(float(v) for v in rng.uniform(-0.3, 0.3, 4))))
    settle = [0.75] * len(exps)
    for exp, res in zip(exps, simulate_batch(exps, settle_times=settle), strict=True):
        got = _metrics(res, exp, 0.75)
        assert got is not None
        assert_metrics_equal(got, compute_metrics(res.columns, exp, settle_time=0.75))


def test_without_lambda() -> None:
    res = simulate_batch([SHORT], with_lambda=False, settle_times=[0.75])[0]
    got = _metrics(res, SHORT, 0.75, with_lambda=False)
    want = compute_metrics({k: v for k, v in res.columns.items() if k != 'lambda_min_M'},
                           SHORT)
    assert got is not None
    assert_metrics_equal(got, want)


def test_non_finite_runs_are_left_to_the_table() -> None:
    """A diverged run (or one with a non-finite value in a row) streams nothing; run_chunk
    gives it compute_metrics of its table, bit for bit."""
    bad = ctrl(SHORT, C=(1e6, 1e6, 1e6, 1e6))
    exps = [SHORT, bad]
    res = simulate_batch(exps, record=(), settle_times=[0.75, 0.75])
    assert res[1].failed
    out = run_chunk(list(enumerate(exps)))
    with np.errstate(all='ignore'):  # the diverged run's huge values before its NaN rows
        want = compute_metrics(simulate(bad).columns, bad)
    assert out[1].failed
    assert list(out[1].metrics) == list(want)
    assert all(out[1].metrics[k] == want[k] or (math.isnan(out[1].metrics[k])
                                                and math.isnan(want[k])) for k in want)
    sums = res[0].sums
    assert sums is not None
    from cartpend_ros.core.streaming import A_N_BAD

    poisoned = sums.copy()
    poisoned[A_N_BAD] = 1.0
    n = SHORT.n_steps()
    assert streamed_metrics(poisoned, SHORT, n, 0.75, n // 2, with_lambda=True) is None


@pytest.mark.parametrize('n', [1, 3, 4, 7, 8, 9, 15, 16, 17, 36])
def test_row_sum_is_numpys_order(n: int) -> None:
    rng = np.random.default_rng(n)
    A = rng.standard_normal((500, n)) * np.exp(5 * rng.standard_normal((500, n)))
    want = np.sum(A, axis=1)
    assert all(row_sum(A[i], n) == want[i] for i in range(500))


def test_metric_row_is_a_mapping_that_pickles() -> None:
    m = {'a': 1.0, 'b': math.nan, 'c': -2.5}
    r = MetricRow(m)
    assert list(r) == ['a', 'b', 'c'] and r['c'] == -2.5 and r.get('z', 7.0) == 7.0
    back = pickle.loads(pickle.dumps(r))
    assert list(back) == list(r) and back['a'] == 1.0 and math.isnan(back['b'])
    assert MetricRow(m)._keys is r._keys  # one key tuple for every row with these keys
    assert first_keys([r, MetricRow({'a': 0.0, 'd': 1.0}), {'e': 1.0}]) == ['a', 'b', 'c', 'd',
                                                                            'e']
