"""The baselines of ``ismc_controller.control``: LQR with integral action and conventional SMC.

Each is checked against an independent computation: the LQR gain against the Hamiltonian
eigenvectors of the Riccati equation (not scipy's solver), the control laws against the run
table computed by hand, and the graph against ``simulate`` bit for bit.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core.errors import DesignError
from cartpend_ros.core.lqr import augmented_system, lqr_integral
from cartpend_ros.core.model import error_system
from cartpend_ros.experiment import load_experiment

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
DESIGNED = ROOT / 'config' / 'designed.yaml'


def _hamiltonian_gain(Aa: np.ndarray, Ba: np.ndarray, Q: np.ndarray, R: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """K and the closed-loop poles from the stable invariant subspace of the Hamiltonian."""
    n = Aa.shape[0]
    G = np.outer(Ba, Ba) / R
    H = np.block([[Aa, -G], [-Q, -Aa.T]])
    w, V = np.linalg.eig(H)
    stable = V[:, w.real < 0.0]
    assert stable.shape[1] == n
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return (Ba @ P) / R, np.sort_complex(w[w.real < 0.0])


@pytest.mark.parametrize(('Q', 'R'), [((400.0, 400.0, 4.0, 4.0, 400.0), 0.01),
                                      ((1.0, 1.0, 1.0, 1.0, 1.0), 1.0),
                                      ((10.0, 0.0, 0.0, 0.0, 1.0), 0.1)])
def test_lqr_gain_and_poles_equal_the_hamiltonian_solution(Q, R) -> None:
    A, B = error_system(load_experiment(PAPER).robot)
    d = lqr_integral(A, B, Q, R)
    Aa, Ba = augmented_system(A, B)
    K, poles = _hamiltonian_gain(Aa, Ba, np.diag(Q), R)
    np.testing.assert_allclose(d.K, K, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.sort_complex(d.poles), poles, rtol=1e-7, atol=1e-9)
    assert np.all(d.poles.real < 0.0)
    # the Riccati residual of scipy's solution
    res = Aa.T @ d.P + d.P @ Aa - np.outer(d.P @ Ba, Ba @ d.P) / R + np.diag(Q)
    assert np.max(np.abs(res)) < 1e-8 * max(1.0, np.max(np.abs(d.P)))


def test_lqr_without_a_stabilizing_solution_is_a_design_error() -> None:
    A, B = error_system(load_experiment(PAPER).robot)
    with pytest.raises(DesignError, match='LQR'):
        lqr_integral(A, B, (0.0, 0.0, 0.0, 0.0, 0.0), 1.0)  # q's mode is undetectable


def _run(overrides: dict[str, object], config: Path = PAPER, duration: float = 2.0
         ) -> tuple[object, dict[str, np.ndarray]]:
    from cartpend_ros.core.loop import simulate

    exp = load_experiment(config, {'duration': duration, **overrides})
    return exp, simulate(exp).columns


def _errors(c: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([c['x'] - c['x_ref'], c['theta'] - c['theta_ref'],
                     c['x_dot'] - c['x_dot_ref'], c['theta_dot'] - c['theta_dot_ref']])


def test_the_lqr_law_is_minus_K_times_e_and_the_integral_of_e1() -> None:
    exp, c = _run({'ismc_controller.control': 'lqr'})
    ctrl = exp.ismc_controller  # type: ignore[attr-defined]
    A, B = error_system(exp.robot)  # type: ignore[attr-defined]
    K = lqr_integral(A, B, ctrl.lqr_Q, ctrl.lqr_R).K
    e = _errors(c)
    dt = exp.dt  # type: ignore[attr-defined]
    q = np.concatenate([[0.0], np.cumsum(0.5 * dt * (e[0, 1:] + e[0, :-1]))])
    u = -(K[:4] @ e) - K[4] * q
    np.testing.assert_allclose(c['tau_1'], u, rtol=1e-12, atol=1e-12)
    assert np.all(c['tau_2'] == 0.0) and np.all(c['tau_3'] == 0.0)
    np.testing.assert_allclose(c['effort_cmd'], c['reference_input'] + u, rtol=1e-12,
                               atol=1e-12)


def test_the_smc_surface_has_no_integral_and_tau_1_is_the_equivalent_control() -> None:
    exp, c = _run({'ismc_controller.control': 'smc'})
    ctrl = exp.ismc_controller  # type: ignore[attr-defined]
    A, B = error_system(exp.robot)  # type: ignore[attr-defined]
    L = np.asarray(ctrl.L)
    e = _errors(c)
    np.testing.assert_allclose(c['sliding_surface'], L @ e, rtol=1e-12, atol=1e-14)
    LB = float(L @ B)
    np.testing.assert_allclose(c['tau_1'], -(L @ A) @ e / LB, rtol=1e-12, atol=1e-12)
    z = LB * c['sliding_surface']
    np.testing.assert_allclose(c['tau_3'], -ctrl.c1 * z - ctrl.c2 * np.sign(z), rtol=1e-12,
                               atol=1e-12)
    # the ISMC's S starts at 0 (the e(t0) term); the conventional one does not
    _, ismc = _run({})
    assert ismc['sliding_surface'][0] == 0.0 and c['sliding_surface'][0] != 0.0


@pytest.mark.parametrize('control', ['lqr', 'smc'])
def test_a_baseline_lane_of_a_batch_equals_it_alone(control) -> None:
    from cartpend_ros.core.loop import simulate, simulate_batch

    exps = [load_experiment(PAPER, {'duration': 1.0, 'ismc_controller.control': control,
                                    'fdi_attacker.attack.W[1]': w}) for w in (-0.5, 0.0, 0.7)]
    for exp, res in zip(exps, simulate_batch(exps), strict=True):
        alone = simulate(exp).columns
        for k, v in alone.items():
            assert np.array_equal(res.columns[k], v, equal_nan=True), (control, k)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('control', ['lqr', 'smc'])
def test_the_graph_equals_simulate_for_each_baseline(control, tmp_path: Path) -> None:
    from cartpend_ros.analysis.bag import read_bag
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.graph import run_experiment_graph

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    exp = load_experiment(DESIGNED, {'duration': 1.0, 'ismc_controller.control': control},
                          name='designed')
    rundir = tmp_path / 'run'
    rundir.mkdir()
    res = run_experiment_graph(exp, rundir, quiet=True)
    assert res.exit_code == 0, res.message
    data = read_bag(res.bag)
    assert data.warnings == []
    want = simulate(data.experiment).columns
    differ = [c for c in want if not np.array_equal(data.columns[c], want[c], equal_nan=True)]
    assert not differ, differ
