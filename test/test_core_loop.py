"""The compiled closed loop (model.md section 6): determinism, batch = single, failures."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from cartpend_ros.core import columns
from cartpend_ros.core.columns import table_columns
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.loop import SimResult, batch_groups, simulate, simulate_batch
from cartpend_ros.core.params import Experiment

PAPER = Experiment(name='paper')
SHORT = PAPER.replace(duration=2.0)
RBF9 = tuple(float(v) for v in np.linspace(-1.0, 1.0, 36))


def ctrl(exp: Experiment, **kw: Any) -> Experiment:
    return replace(exp, ismc_controller=replace(exp.ismc_controller, **kw))


def attack(exp: Experiment, **kw: Any) -> Experiment:
    atk = replace(exp.fdi_attacker.attack, **kw)
    return replace(exp, fdi_attacker=replace(exp.fdi_attacker, attack=atk))


def plant(exp: Experiment, **kw: Any) -> Experiment:
    return replace(exp, plant=replace(exp.plant, **kw))


def disturbance(exp: Experiment, **kw: Any) -> Experiment:
    return plant(exp, disturbance=replace(exp.plant.disturbance, **kw))


def assert_same(a: SimResult, b: SimResult) -> None:
    assert list(a.columns) == list(b.columns)
    for name in a.columns:
        assert np.array_equal(a.columns[name], b.columns[name], equal_nan=True), name
    assert (a.failed, a.failed_step) == (b.failed, b.failed_step)


def test_determinism_bit_for_bit() -> None:
    a = simulate(SHORT)
    b = simulate(SHORT)
    assert_same(a, b)
    assert not a.failed
    assert a.message == ''


def test_columns_and_shape() -> None:
    res = simulate(SHORT)
    assert tuple(res.columns) == table_columns(4)
    assert res.n_steps == 2000
    assert all(v.shape == (2000,) for v in res.columns.values())
    assert table_columns(9)[13:22] == tuple(f'w_hat_{i}' for i in range(1, 10))


@pytest.mark.parametrize('n', [1, 4, 9])
def test_row_positions_name_their_columns(n: int) -> None:
    """The positions the compiled loop writes its rows with are those of the names (the run
    table continues with the detector's columns, computed after the loop)."""
    names = columns.loop_columns(n)
    assert table_columns(n) == names + columns.DETECTOR_COLUMNS
    assert len(names) == columns.COL_W_HAT + n + columns.N_EXTRA
    assert names[columns.COL_T] == 't'
    assert [names[i] for i in columns.COL_STATE] == ['x', 'theta', 'x_dot', 'theta_dot']
    assert [names[i] for i in columns.COL_REFERENCE] == [
        'x_ref', 'theta_ref', 'x_dot_ref', 'theta_dot_ref']
    assert names[columns.COL_EFFORT_CMD] == 'effort_cmd'
    assert names[columns.COL_EFFORT] == 'effort'
    assert names[columns.COL_ATTACK] == 'attack'
    assert names[columns.COL_SLIDING_SURFACE] == 'sliding_surface'
    assert names[columns.COL_W_HAT:columns.COL_W_HAT + n] == tuple(
        f'w_hat_{i + 1}' for i in range(n))
    after = columns.COL_W_HAT + n
    for name, i in [('reference_input', columns.EXTRA_REFERENCE_INPUT),
                    ('attack_active', columns.EXTRA_ATTACK_ACTIVE),
                    ('delta_r_hat', columns.EXTRA_DELTA_R_HAT),
                    ('lambda_min_M', columns.EXTRA_LAMBDA_MIN), ('tau_1', columns.EXTRA_TAU_1),
                    ('tau_2', columns.EXTRA_TAU_2), ('tau_3', columns.EXTRA_TAU_3)]:
        assert names[after + i] == name


def test_time_column_from_integer_steps() -> None:
    for dt in (1e-3, 3e-4, 0.01):
        exp = SHORT.replace(dt=dt)
        res = simulate(exp, record=['t'])
        k = np.arange(exp.n_steps())
        assert np.array_equal(res.columns['t'], k * exp.dt_ns / 1e9)
    assert SHORT.replace(dt=3e-4).dt_ns == 300_000


def test_row_zero_holds_e0_and_zero_reference() -> None:
    exp = SHORT.replace(e0=(0.1, -0.2, 0.05, 0.3))
    c = simulate(exp).columns
    np.testing.assert_array_equal([c['x'][0], c['theta'][0], c['x_dot'][0], c['theta_dot'][0]],
                                  exp.e0)
    for name in ('x_ref', 'theta_ref', 'x_dot_ref', 'theta_dot_ref', 'sliding_surface'):
        assert c[name][0] == 0.0
    assert c['w_hat_1'][0] == 0.0


def test_effort_is_command_plus_attack() -> None:
    c = simulate(SHORT).columns
    assert np.array_equal(c['effort'], c['effort_cmd'] + c['attack'])
    assert np.all(c['attack_active'] == 1.0)
    # tau_cmd = T + u, u = tau_1 + tau_2 + tau_3 (feed-forward)
    assert np.array_equal(c['effort_cmd'],
                          c['reference_input'] + (c['tau_1'] + c['tau_2'] + c['tau_3']))
    np.testing.assert_allclose(c['reference_input'], 5.0 * np.sin(c['t']), rtol=1e-15,
                               atol=1e-15)


def test_attack_none() -> None:
    c = simulate(attack(SHORT, type='none')).columns
    assert np.all(c['attack'] == 0.0)
    assert np.array_equal(c['effort'], c['effort_cmd'])


def test_feedforward_false_drops_T() -> None:
    exp = replace(SHORT, reference=replace(SHORT.reference, phase=1.0))  # T(0) = 5 sin 1
    on = simulate(exp).columns
    off = simulate(ctrl(exp, feedforward=False)).columns
    assert on['effort_cmd'][0] == off['effort_cmd'][0] + on['reference_input'][0]
    assert on['reference_input'][0] == pytest.approx(5.0 * np.sin(1.0))
    assert np.array_equal(off['effort_cmd'], off['tau_1'] + off['tau_2'] + off['tau_3'])
    # the reference model is still driven by T
    assert np.array_equal(off['x_ref'], on['x_ref'])


def test_state_feedback_loop() -> None:
    c = simulate(ctrl(SHORT, control='state_feedback')).columns
    assert np.array_equal(c['effort_cmd'], c['reference_input'] + c['tau_1'])
    assert np.all(c['tau_2'] == 0.0)
    assert np.all(c['tau_3'] == 0.0)


def test_record_subset_equals_full_columns() -> None:
    full = simulate(SHORT)
    part = simulate(SHORT, record=['theta', 't', 'w_hat_3', 'lambda_min_M'])
    assert list(part.columns) == ['theta', 't', 'w_hat_3', 'lambda_min_M']
    for name, v in part.columns.items():
        assert np.array_equal(v, full.columns[name])
    with pytest.raises(InputError, match="unknown run-table column 'w_hat_5'"):
        simulate(SHORT, record=['t', 'w_hat_5'])


def test_without_lambda_only_the_lambda_column_changes() -> None:
    a = simulate(SHORT)
    b = simulate(SHORT, with_lambda=False)
    assert np.all(np.isnan(b.columns['lambda_min_M']))
    for name in a.columns:
        if name != 'lambda_min_M':
            assert np.array_equal(a.columns[name], b.columns[name]), name


def test_duration_override() -> None:
    a = simulate(SHORT, 0.5)
    b = simulate(SHORT)
    assert a.n_steps == 500
    for name in a.columns:
        assert np.array_equal(a.columns[name], b.columns[name][:500])


def _mixed() -> list[Experiment]:
    base = SHORT
    return [
        base,
        attack(base, W=(0.3, 0.1, -0.2, 0.05)),
        attack(base, W=(-1.0, 0.0, 0.5, 0.2), delta_f=0.1),
        attack(base, type='bias', magnitude=0.5, start=0.5, stop=1.5),
        attack(base, type='noise', magnitude=0.2, start=0.2),
        attack(base, type='replay', shift=0.3, start=1.0),
        attack(base, type='dos', dos_mode='zero', start=1.0, stop=1.2),
        attack(base, type='nn', psi='logistic'),
        attack(base, type='nn', psi='rbf', rbf_centers=RBF9, rbf_width=0.6, W=(0.1,) * 9),
        ctrl(base, psi='rbf', rbf_centers=RBF9, rbf_width=0.6, Phi=(25.0,) * 9,
             W_hat0=(0.0,) * 9),
        plant(base, model='nonlinear'),
        plant(base, model='nonlinear', substeps=3, delta_cm=2.0, delta_cM=0.001),
        ctrl(base, discretization='euler'),
        ctrl(base, switching='adaptive', boundary_layer=1e-5),
        ctrl(base, weight_law='gradient', compensation=False),
        disturbance(base, type='noise', amplitude=0.05).replace(seed=11),
        disturbance(base, type='sine', amplitude=0.1, frequency=2.0),
        replace(base, reference=replace(base.reference, type='multisine')),
        replace(base, reference=replace(base.reference, type='chirp')),
        base.replace(e0=(0.0, 0.1, 0.0, 0.0)),
    ]


def test_batch_equals_simulate_bit_for_bit() -> None:
    exps = _mixed()
    batch = simulate_batch(exps)
    assert len(batch) == len(exps)
    for exp, got in zip(exps, batch, strict=True):
        assert got.experiment is exp
        assert not got.failed, got.message
        assert_same(got, simulate(exp))
    # the variants really differ from the base run
    effort = [r.columns['effort'] for r in batch]
    for i in range(1, len(effort)):
        assert not np.array_equal(effort[i], effort[0]), i


def test_tiles_spread_a_group_evenly_over_the_threads() -> None:
    """A group is cut into one tile per thread when it fits in ``LANES`` lanes, else into as
    few more as it needs, all about the same width."""
    from cartpend_ros.core.loop import LANES, tile_lanes

    assert tile_lanes(1, 2) == 1
    assert tile_lanes(250, 2) == 125
    assert tile_lanes(251, 2) == 126  # 126 + 125
    assert tile_lanes(2 * LANES, 2) == LANES
    assert tile_lanes(2 * LANES + 2, 2) == (LANES + 1 + 1) // 2  # 2 tiles a thread
    assert tile_lanes(7, 1, most=3) == 3  # 3 + 3 + 1
    for n in range(1, 70):
        for threads in (1, 2, 3):
            lanes = tile_lanes(n, threads, most=8)
            assert 1 <= lanes <= 8
            tiles = -(-n // lanes)
            per_thread = -(-n // threads)
            assert tiles <= threads * -(-per_thread // 8)  # no more tiles than needed


def test_lanes_of_a_batch_equal_the_experiments_run_alone(monkeypatch: pytest.MonkeyPatch
                                                          ) -> None:
    """More experiments of one group than a thread steps together (loop.LANES, 8 here): full
    tiles, a partial one, per-lane gains, weights, initial errors, attack types and
    activations, a lane that diverges mid-tile; every lane equals its experiment run alone,
    bit for bit."""
    from cartpend_ros.core import loop

    monkeypatch.setattr(loop, 'LANES', 8)
    rng = np.random.default_rng(5)
    exps = []
    for i in range(4 * 8 + 6):  # on 2 threads: five tiles of 7 and one of 3
        e = ctrl(SHORT, c1=float(rng.uniform(5, 20)), c2=float(rng.uniform(0.5, 2.0)),
                 eta=float(rng.uniform(0.5, 3.0)),
                 Phi=tuple(float(v) for v in rng.uniform(5, 40, 4)))
        e = attack(e, W=tuple(float(v) for v in rng.uniform(-1, 1, 4)),
                   type=('nn', 'bias', 'sine', 'nn')[i % 4], magnitude=0.3, frequency=3.0,
                   psi='logistic' if i % 5 == 0 else 'tanh')
        exps.append(e.replace(e0=tuple(float(v) for v in rng.uniform(-0.5, 0.5, 4))))
    exps[11] = ctrl(exps[11], C=(1e6, 1e6, 1e6, 1e6))  # diverges, in the second tile
    assert batch_groups(exps, 1.0) == [list(range(len(exps)))]  # one group, several tiles
    batch = simulate_batch(exps, 1.0)
    assert batch[11].failed
    assert sum(r.failed for r in batch) == 1
    for exp, got in zip(exps, batch, strict=True):
        assert_same(got, simulate(exp, 1.0))


def test_batch_record_subset_and_without_lambda() -> None:
    exps = _mixed()[:5]
    rec = ['t', 'x', 'theta', 'effort']
    batch = simulate_batch(exps, 1.0, record=rec, with_lambda=False)
    for exp, got in zip(exps, batch, strict=True):
        assert list(got.columns) == rec
        assert_same(got, simulate(exp, 1.0, record=rec, with_lambda=False))


def test_diverging_experiment_is_marked_failed_others_fine() -> None:
    good = [SHORT, attack(SHORT, W=(0.1, 0.2, 0.3, 0.4))]
    bad = ctrl(SHORT, C=(1e6, 1e6, 1e6, 1e6))
    res = simulate_batch([good[0], bad, good[1]])
    f = res[1]
    assert f.failed
    assert f.failed_step is not None
    assert 0 < f.failed_step < 2000
    assert 'non-finite values at step' in f.message
    for name, v in f.columns.items():
        assert np.all(np.isnan(v[f.failed_step:])), name
        # the detector's statistics (z ~ r^2 / 1e-18) overflow before the loop's values do
        assert (np.all(np.isfinite(v[:f.failed_step])) or name == 'lambda_min_M'
                or name in columns.DETECTOR_COLUMNS), name
    assert_same(f, simulate(bad))
    for exp, r in zip(good, (res[0], res[2]), strict=True):
        assert not r.failed
        assert_same(r, simulate(exp))


def test_large_dt_diverges() -> None:
    # dt = 1 s is a hundred times the filters' xi = 0.01 s: the sampled loop blows up
    res = simulate(SHORT.replace(dt=1.0, duration=400.0))
    assert res.failed
    assert res.failed_step is not None
    assert np.all(np.isfinite(res.columns['x'][:res.failed_step]))
    assert np.isnan(res.columns['x'][-1])


def test_every_controller_variant_runs() -> None:
    """Each value of each ismc_controller choice, through the compiled loop."""
    variants = [
        {'control': 'ismc'}, {'control': 'state_feedback'},
        {'compensation': True}, {'compensation': False},
        {'feedforward': True}, {'feedforward': False},
        {'switching': 'fixed'}, {'switching': 'adaptive'},
        {'weight_law': 'filtered'}, {'weight_law': 'gradient'},
        {'boundary_layer': 0.0}, {'boundary_layer': 1e-4},
        {'discretization': 'trapezoid'}, {'discretization': 'euler'},
        {'psi': 'tanh'}, {'psi': 'logistic'},
        {'psi': 'rbf', 'rbf_centers': RBF9, 'Phi': (25.0,) * 9, 'W_hat0': (0.0,) * 9},
    ]
    exps = [ctrl(SHORT, **v) for v in variants]
    for exp, res in zip(exps, simulate_batch(exps), strict=True):
        assert not res.failed, exp.ismc_controller
        assert np.all(np.isfinite(res.columns['x']))
        assert np.abs(res.columns['x']).max() < 10.0


@pytest.mark.slow
def test_paper_run_tracks() -> None:
    """The paper preset over 60 s: finite, and the tracking error settles well below e(0)."""
    c = simulate(PAPER).columns
    e1 = c['x'] - c['x_ref']
    assert np.all(np.isfinite(e1))
    assert np.abs(e1[-5000:]).max() < 0.1


def test_shared_reference_is_computed_once_with_the_same_bits() -> None:
    """A group whose lanes share the reference (and the nominal model) computes T(t_k) and the
    reference model once per step; one whose lanes differ in them does not. Either way, with
    the first lane diverging, every lane equals its experiment alone."""
    rng = np.random.default_rng(8)
    shared = [attack(SHORT, W=tuple(float(v) for v in rng.uniform(-1, 1, 4))) for _ in range(5)]
    shared[0] = ctrl(shared[0], C=(1e6, 1e6, 1e6, 1e6))  # lane 0 diverges
    own = [replace(e, reference=replace(e.reference, amplitude=float(a)))
           for e, a in zip(shared, rng.uniform(1.0, 6.0, 5), strict=True)]
    own.append(replace(SHORT, robot=replace(SHORT.robot, m_c=1.5)))
    for exps in (shared, own):
        assert len(batch_groups(exps)) == 1
        batch = simulate_batch(exps)
        assert batch[0].failed and not any(r.failed for r in batch[1:])
        for exp, got in zip(exps, batch, strict=True):
            assert_same(got, simulate(exp))
