"""Statistics of a sweep (issue 16): t intervals with known answers, groups, statistics.csv and
summary.md, and the ratios to the attack-free run of the same sample (--attack-free)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.cli import main
from cartpend_ros.core.errors import InputError
from cartpend_ros.experiment import attack_free, load_experiment
from cartpend_ros.sweep import SampleResult, build_design
from cartpend_ros.sweep.stats import (
    RATIO_METRICS,
    group_axes,
    group_label,
    ratios,
    statistics,
    statistics_csv,
    t_interval,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / 'config' / 'paper.yaml')
C2 = 'ismc_controller.c2'
E0 = 'e0[0]'

# Student t quantiles t(0.975, df) from a printed table (not from scipy)
T975 = {1: 12.7062047, 4: 2.7764451, 9: 2.2621572}


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


# -- the interval ------------------------------------------------------------------------------
def test_t_interval_of_a_fixed_sample() -> None:
    iv = t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    assert (iv.n, iv.mean) == (5, 3.0)
    assert iv.std == pytest.approx(math.sqrt(2.5), rel=1e-15)
    half = T975[4] * math.sqrt(2.5) / math.sqrt(5)  # 1.963243...
    assert iv.half_width == pytest.approx(half, rel=1e-7)
    assert (iv.low, iv.high) == pytest.approx((3.0 - half, 3.0 + half), rel=1e-7)
    two = t_interval([2.0, 4.0])  # s = sqrt(2): half = t(0.975, 1)
    assert (two.low, two.high) == pytest.approx((3.0 - T975[1], 3.0 + T975[1]), rel=1e-7)
    ten = t_interval(np.arange(10.0))  # mean 4.5, s^2 = 55/6
    assert ten.half_width == pytest.approx(T975[9] * math.sqrt(55 / 6) / math.sqrt(10),
                                           rel=1e-7)


def test_t_interval_leaves_non_finite_values_out() -> None:
    iv = t_interval([1.0, math.nan, 2.0, math.inf, 3.0, 4.0, 5.0])
    assert iv == t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    one = t_interval([7.0, math.nan])
    assert (one.n, one.mean) == (1, 7.0) and math.isnan(one.low) and math.isnan(one.std)
    none = t_interval([math.nan])
    assert none.n == 0 and math.isnan(none.mean)
    flat = t_interval([2.0, 2.0, 2.0])
    assert (flat.low, flat.mean, flat.high) == (2.0, 2.0, 2.0)


# -- groups ------------------------------------------------------------------------------------
def _design(*vary: str, samples: int | None = 3):
    return build_design(PAPER, list(vary), samples=samples, seed=5, sets={}, duration=0.3)


def _results(n: int, values: dict[str, list[float]], failed: tuple[int, ...] = ()
             ) -> list[SampleResult]:
    return [SampleResult(i, i in failed, '', {k: v[i] for k, v in values.items()})
            for i in range(n)]


def test_groups_are_the_grid_cells_of_a_random_design() -> None:
    design = _design(f'{C2}=[0.0, 1.7]', f'{E0}=uniform(-0.1, 0.1)')
    assert [a.name for a in group_axes(design)] == [C2]
    res = _results(6, {'a': [1.0, 2.0, 3.0, 10.0, 20.0, 30.0], 'b': [0.0] * 6})
    rows = statistics(design, res, ['a', 'b'])
    assert [(group_label(v), m) for v, m, _ in rows] == [
        (f'{C2}=0.0', 'a'), (f'{C2}=0.0', 'b'), (f'{C2}=1.7', 'a'), (f'{C2}=1.7', 'b')]
    assert rows[0][2] == t_interval([1.0, 2.0, 3.0])
    assert rows[2][2] == t_interval([10.0, 20.0, 30.0])
    text = statistics_csv(rows, group_axes(design))
    lines = text.splitlines()
    assert lines[0] == f'{C2},metric,n,mean,std,ci95_low,ci95_high'
    assert lines[3].startswith('1.7,a,3,20.0,10.0,')


def test_failed_samples_are_left_out_and_one_group_without_random_points() -> None:
    design = _design(f'{C2}=[0.0, 1.0, 1.7]', samples=None)
    assert group_axes(design) == ()
    res = _results(3, {'a': [1.0, 2.0, 100.0]}, failed=(2,))
    [(values, metric, iv)] = statistics(design, res, ['a'])
    assert group_label(values) == 'all' and metric == 'a'
    assert iv == t_interval([1.0, 2.0])
    # grouped by the grid axis instead: three groups of one
    rows = statistics(design, res, ['a'], group_by=[C2])
    assert [r[2].n for r in rows] == [1, 1, 0]


def test_group_by_must_name_a_grid_axis() -> None:
    design = _design(f'{C2}=[0.0, 1.7]', f'{E0}=uniform(-0.1, 0.1)')
    with pytest.raises(InputError, match='not a --vary name'):
        group_axes(design, ['dt'])
    with pytest.raises(InputError, match='distribution'):
        group_axes(design, [E0])
    assert group_axes(design, []) == ()  # explicitly none: one group


# -- relative to the attack-free run -----------------------------------------------------------
def test_ratios_and_the_attack_free_twin() -> None:
    m = dict.fromkeys(RATIO_METRICS, 2.0)
    free = dict.fromkeys(RATIO_METRICS, 4.0)
    free['chattering'] = 0.0
    del free['effort_energy']
    r = ratios(m, free, '_vs')
    assert r['e_x_rms_vs'] == 0.5
    assert math.isnan(r['chattering_vs']) and math.isnan(r['effort_energy_vs'])
    exp = load_experiment(PAPER, {'duration': 0.3})
    twin = attack_free(exp)
    assert exp.fdi_attacker.attack.type != 'none' and twin.fdi_attacker.attack.type == 'none'
    assert twin.fdi_attacker.attack.W == exp.fdi_attacker.attack.W
    assert (twin.e0, twin.seed, twin.ismc_controller) == (exp.e0, exp.seed, exp.ismc_controller)


@pytest.mark.slow
def test_cli_statistics_and_attack_free_ratios(tmp_path: Path) -> None:
    """A 2 x 3 design: attack none and nn, three random e(0); the 'none' cell is its own
    attack-free twin, so every ratio there is exactly 1."""
    out = tmp_path / 'out'
    code = main(['sweep', PAPER, '--vary', 'fdi_attacker.attack.type=[none, nn]',
                 '--vary', f'{E0}=uniform(-0.1, 0.1)', '--samples', '3', '--seed', '3',
                 '--duration', '0.3', '--attack-free', '--out', str(out)])
    assert code == 0
    samples = read_csv(out / 'samples.csv')
    assert len(samples) == 6
    for row in samples[:3]:
        assert all(float(row[f'{m}_vs_attack_free']) == 1.0 for m in RATIO_METRICS
                   if m != 'chattering' or float(row['chattering']) > 0.0)
    assert all(float(row['e_x_rms_vs_attack_free']) != 1.0 for row in samples[3:])
    stats = read_csv(out / 'statistics.csv')
    assert list(stats[0]) == ['fdi_attacker.attack.type', 'metric', 'n', 'mean', 'std',
                              'ci95_low', 'ci95_high']
    by = {(r['fdi_attacker.attack.type'], r['metric']): r for r in stats}
    nn = by[('nn', 'e_x_rms')]
    want = t_interval([float(r['e_x_rms']) for r in samples[3:]])
    assert (int(nn['n']), float(nn['mean']), float(nn['ci95_low'])) == (3, want.mean, want.low)
    assert float(by[('none', 'e_x_rms_vs_attack_free')]['mean']) == 1.0
    text = (out / 'summary.md').read_text()
    assert '## Mean and 95% confidence interval' in text
    assert '| fdi_attacker.attack.type=nn | `e_x_rms_vs_attack_free` | 3 |' in text
