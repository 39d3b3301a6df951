"""The per-node steppers (core/runtime.py) driven as the ROS 2 nodes drive them, without ROS.

Each step goes the way of the lockstep graph: the plant publishes x_k (and the force it applied
over the previous step); the controller steps on x_k (``step(k, t, x)``), publishes
``/effort_cmd``, ``/ismc/state`` and ``/reference`` (r_k, T(t_k)), then advances its reference
model; the attacker answers x_k, r_k and tau_cmd,k with sigma_k; the plant integrates with
tau_cmd + sigma; the attack detector steps on what the controller saw and sent. Every
run-table column the steppers produce must equal the column of
:func:`~cartpend_ros.core.loop.simulate` bit for bit: this is the graph-equals-``simulate`` test
without processes, fast enough for every variant.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core.columns import (
    DETECTOR_COLUMNS,
    REFERENCE_COLUMNS,
    STATE_COLUMNS,
    table_columns,
)
from cartpend_ros.core.detection import Detector
from cartpend_ros.core.ismc import O_DR, O_LMIN, O_S, O_TAU1, O_TAU2, O_TAU3
from cartpend_ros.core.loop import simulate
from cartpend_ros.core.params import Experiment
from cartpend_ros.core.runtime import AttackerRuntime, ControllerRuntime, PlantSim
from cartpend_ros.experiment import load_experiment

CONFIG = Path(__file__).resolve().parents[1] / 'config'
RBF8 = (0.0, 0.0, 0.0, 0.0, 0.5, 0.7, 0.3, -0.1)

VARIANTS: dict[str, tuple[str, dict[str, object]]] = {
    'paper_nn': ('paper', {}),
    'designed': ('designed', {}),
    'noise_attack': ('paper', {'fdi_attacker.attack.type': 'noise',
                               'fdi_attacker.attack.magnitude': 0.4, 'seed': 5}),
    'replay': ('paper', {'fdi_attacker.attack.type': 'replay', 'fdi_attacker.attack.shift': 0.25,
                         'fdi_attacker.attack.start': 0.4}),
    'dos_hold': ('paper', {'fdi_attacker.attack.type': 'dos', 'fdi_attacker.attack.start': 0.3,
                           'fdi_attacker.attack.stop': 0.7}),
    'dos_zero': ('paper', {'fdi_attacker.attack.type': 'dos', 'fdi_attacker.attack.start': 0.3,
                           'fdi_attacker.attack.dos_mode': 'zero'}),
    'bias': ('paper', {'fdi_attacker.attack.type': 'bias', 'fdi_attacker.attack.magnitude': 0.8,
                       'fdi_attacker.attack.start': 0.2, 'fdi_attacker.attack.stop': 0.9}),
    'rbf_attacker': ('paper', {'fdi_attacker.attack.psi': 'rbf',
                               'fdi_attacker.attack.rbf_centers': RBF8,
                               'fdi_attacker.attack.W': (0.4, -0.3)}),
    'disturbance_noise': ('paper', {'plant.disturbance.type': 'noise',
                                    'plant.disturbance.amplitude': 0.05, 'seed': 9}),
    'nonlinear': ('paper', {'plant.model': 'nonlinear', 'plant.substeps': 3,
                            'plant.delta_cm': 2.0}),
    'linear_uncertain': ('paper', {'plant.model': 'linear', 'plant.delta_cM': 0.01}),
    'adaptive_switching': ('paper', {'ismc_controller.switching': 'adaptive',
                                     'ismc_controller.r': 50.0}),
    'gradient': ('paper', {'ismc_controller.weight_law': 'gradient'}),
    'no_compensation': ('paper', {'ismc_controller.compensation': False}),
    'state_feedback': ('paper', {'ismc_controller.control': 'state_feedback'}),
    'boundary_layer': ('paper', {'ismc_controller.boundary_layer': 2e-5}),
    'euler_rbf_no_ff': ('paper', {'ismc_controller.discretization': 'euler',
                                  'ismc_controller.psi': 'rbf',
                                  'ismc_controller.rbf_centers': RBF8,
                                  'ismc_controller.Phi': (25.0, 40.0),
                                  'ismc_controller.W_hat0': (0.0, 0.1),
                                  'ismc_controller.feedforward': False}),
    'worst_case': ('designed', {'fdi_attacker.attack.type': 'worst_case',
                                'fdi_attacker.attack.magnitude': 2.5,
                                'fdi_attacker.attack.start': 0.3}),
    'resonant_stealthy': ('paper', {'fdi_attacker.attack.type': 'resonant',
                                    'fdi_attacker.attack.phase': 1.0,
                                    'fdi_attacker.attack.start': 0.2}),
    'hardware': ('designed', {'plant.force_limit': 30.0, 'plant.rate_limit': 2000.0,
                              'plant.delay_steps': 3,
                              'plant.sensor_noise': (1e-3, 2e-3, 0.0, 0.01),
                              'plant.sensor_resolution': (1e-4, 0.0, 0.0, 1e-3), 'seed': 4,
                              'ismc_controller.force_limit': 30.0,
                              'ismc_controller.w_bound': 0.5, 'ismc_controller.w_leakage': 0.2,
                              'ismc_controller.delta_r_max': 1.0,
                              'ismc_controller.weight_law': 'gradient'}),
    'sensor_bias': ('paper', {'fdi_attacker.sensor_attack.type': 'bias',
                              'fdi_attacker.sensor_attack.magnitude': 0.05,
                              'fdi_attacker.sensor_attack.channels': (1.0, 0.0, 0.0, -2.0),
                              'fdi_attacker.sensor_attack.start': 0.2}),
    'sensor_replay_noise': ('paper', {'fdi_attacker.sensor_attack.type': 'replay',
                                      'fdi_attacker.sensor_attack.shift': 0.1,
                                      'fdi_attacker.sensor_attack.start': 0.3,
                                      'fdi_attacker.sensor_attack.channels': (1.0, 1.0, 1.0, 1.0),
                                      'plant.sensor_noise': (1e-3, 0.0, 0.0, 0.0), 'seed': 3}),
    'sensor_nn_rbf': ('paper', {'fdi_attacker.sensor_attack.type': 'nn',
                                'fdi_attacker.sensor_attack.psi': 'rbf',
                                'fdi_attacker.sensor_attack.rbf_centers': RBF8,
                                'fdi_attacker.sensor_attack.W': (0.01, -0.02),
                                'fdi_attacker.sensor_attack.channels': (1.0, 0.5, 0.0, 0.0),
                                'fdi_attacker.attack.type': 'worst_case'}),
    'sensor_noise_attack': ('paper', {'fdi_attacker.sensor_attack.type': 'noise',
                                      'fdi_attacker.sensor_attack.magnitude': 0.01,
                                      'fdi_attacker.sensor_attack.channels': (0.0, 1.0, 0.0, 1.0),
                                      'seed': 7}),
    'covert_hardware': ('designed', {'fdi_attacker.attack.type': 'sine',
                                     'fdi_attacker.attack.magnitude': 20.0,
                                     'fdi_attacker.attack.start': 0.2,
                                     'fdi_attacker.sensor_attack.type': 'covert',
                                     'plant.force_limit': 40.0, 'plant.delay_steps': 2,
                                     'plant.substeps': 2,
                                     'plant.sensor_noise': (1e-3, 1e-3, 0.0, 0.0), 'seed': 2}),
}


def run_steppers(exp: Experiment, n_steps: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The run table the graph would record, from the three steppers; and the force the plant
    reports having applied with each state (0 with x_0)."""
    plant = PlantSim(exp, n_steps)
    ctrl = ControllerRuntime(exp)
    att = AttackerRuntime(exp, n_steps)
    det = Detector(exp)
    cols = {name: np.empty(n_steps) for name in table_columns(ctrl.n)}
    applied = np.empty(n_steps)
    previous = 0.0
    for k in range(n_steps):
        t_ns = k * exp.dt_ns
        t = t_ns / 1e9
        # /joint_states k: y_k and the force applied over [t_(k-1), t_k)
        x = plant.x.copy()
        y = plant.measure(k).copy()
        applied[k] = previous
        # the sensor attack: /joint_states_attacked k (y_c,k), when there is one
        yc = att.sense(k, y).copy() if att.senses else y
        # controller: /effort_cmd k, /ismc/state k, /reference k (r_k and T(t_k))
        tau_cmd, T = ctrl.step(k, t, yc)
        r = ctrl.ref.r.copy()
        out = ctrl.out.copy()
        w_hat = ctrl.w_hat.copy()
        ctrl.advance_reference(T)
        # attacker: /effort k and /attack/signal k
        sigma, active = att.step(k, yc, r, tau_cmd)
        tau = tau_cmd + sigma
        # plant: integrate over [t_k, t_(k+1)) with tau_tilde_k held
        plant.advance(k, t, tau)
        previous = plant.applied
        # attack_detector: /detector/residual k and /detector/alarm k, from what the
        # controller saw (y_c,k, r_k) and sent (tau_cmd,k, W_hat_k)
        detected = det.advance(yc, r, w_hat, tau_cmd).tolist()

        row = {'t': t, 'effort_cmd': tau_cmd, 'effort': tau, 'attack': sigma,
               'sliding_surface': out[O_S], 'reference_input': T,
               'attack_active': float(active), 'delta_r_hat': out[O_DR],
               'lambda_min_M': out[O_LMIN], 'tau_1': out[O_TAU1], 'tau_2': out[O_TAU2],
               'tau_3': out[O_TAU3], 'effort_applied': plant.applied,
               'saturated': float(plant.saturated)}
        row.update({f'{c}_meas': v for c, v in zip(STATE_COLUMNS, y, strict=True)})
        row.update({f'{c}_ctrl': v for c, v in zip(STATE_COLUMNS, yc, strict=True)})
        row.update(zip(STATE_COLUMNS, x, strict=True))
        row.update(zip(REFERENCE_COLUMNS, r, strict=True))
        row.update({f'w_hat_{i + 1}': w for i, w in enumerate(w_hat)})
        row.update(zip(DETECTOR_COLUMNS, detected, strict=True))
        assert set(row) == set(cols)
        for name, v in row.items():
            cols[name][k] = v
    return cols, applied


@pytest.mark.parametrize('name', list(VARIANTS))
def test_steppers_equal_simulate_bit_for_bit(name: str) -> None:
    config, overrides = VARIANTS[name]
    duration = 2.0 if name in ('replay', 'paper_nn') else 1.0
    exp = load_experiment(CONFIG / f'{config}.yaml', {'duration': duration, **overrides})
    want = simulate(exp)
    assert not want.failed, want.message
    got, applied = run_steppers(exp, want.n_steps)
    assert list(got) == list(want.columns)
    for column, values in want.columns.items():
        assert np.array_equal(got[column], values), column
    assert applied[0] == 0.0
    assert np.array_equal(applied[1:], want.columns['effort_applied'][:-1])


def test_variants_exercise_what_they_name() -> None:
    """The variants above differ from the paper run where they should (else the comparison
    would check the same run many times)."""
    def run(name: str) -> dict[str, np.ndarray]:
        config, overrides = VARIANTS[name]
        return simulate(load_experiment(CONFIG / f'{config}.yaml',
                                        {'duration': 1.0, **overrides})).columns

    paper = run('paper_nn')
    for name in VARIANTS:
        if name != 'paper_nn':
            assert not np.array_equal(run(name)['effort'], paper['effort']), name
    replay = run('replay')
    k = np.flatnonzero(replay['attack_active'])
    assert k[0] == 400
    np.testing.assert_allclose(replay['effort'][k], replay['effort_cmd'][k - 250], rtol=1e-13,
                               atol=1e-14)
    dos = run('dos_zero')
    assert np.all(dos['effort'][dos['attack_active'] == 1.0] == 0.0)
    assert np.all(run('state_feedback')['tau_3'] == 0.0)
    assert np.all(run('no_compensation')['tau_2'] == 0.0)
    assert np.any(run('adaptive_switching')['delta_r_hat'] > 0.0)
