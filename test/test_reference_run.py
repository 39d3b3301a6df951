"""The attack-free reference the run directory's figures draw (issue 16: "attack-free
reference curves where they help"): the same experiment without the attack, from the core."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cartpend_ros.analysis.rundir import attack_free_reference, write_run_dir
from cartpend_ros.core.loop import simulate
from cartpend_ros.experiment import attack_free, load_experiment

ROOT = Path(__file__).resolve().parents[1]


def test_attack_free_changes_the_attack_only() -> None:
    exp = load_experiment(ROOT / 'config' / 'paper.yaml')
    free = attack_free(exp)
    assert free.fdi_attacker.attack.type == 'none'
    assert free.fdi_attacker.attack.W == exp.fdi_attacker.attack.W
    assert (free.e0, free.plant, free.ismc_controller) == (exp.e0, exp.plant,
                                                            exp.ismc_controller)


def test_the_reference_is_the_attack_free_twin_bit_for_bit() -> None:
    exp = load_experiment(ROOT / 'config' / 'paper.yaml', {'duration': 2.0})
    run = simulate(exp).columns
    ref = attack_free_reference(exp, run)
    assert ref is not None
    twin = simulate(attack_free(exp)).columns
    for name in ('x', 'theta', 'w_hat_1', 'effort'):
        assert np.array_equal(ref[name], twin[name])
    assert not np.array_equal(ref['w_hat_1'], run['w_hat_1'])  # the attack moved Ŵ
    assert np.all(ref['attack'] == 0.0)


def test_no_reference_without_an_attack_or_without_our_controller() -> None:
    exp = load_experiment(ROOT / 'config' / 'paper.yaml', {'duration': 1.0})
    none = attack_free(exp)
    assert attack_free_reference(none, simulate(none).columns) is None
    run = dict(simulate(exp).columns)
    run['sliding_surface'] = np.full_like(run['sliding_surface'], np.nan)  # an outside seat
    assert attack_free_reference(exp, run) is None


def test_a_run_directory_with_the_reference_writes_its_figures(tmp_path: Path) -> None:
    exp = load_experiment(ROOT / 'config' / 'paper.yaml', {'duration': 1.0})
    write_run_dir(tmp_path, exp, simulate(exp).columns)
    assert (tmp_path / 'figures' / 'fig4_weights.png').stat().st_size > 0
    assert (tmp_path / 'figures' / 'fig2_errors.png').stat().st_size > 0
