"""The attack on the measurement path and the covert attack (issue 14, items 2 and 3).

- the sensor channel, per attack type: what the controller received (``x_ctrl`` ...) is what
  the sensors measured (``x_meas`` ...) plus the attack, computed here from its definition
  (core/sensor_attacks.py), per component and weighted by ``channels``; outside the window, and
  without a sensor attack, the two are equal bit for bit, and the controller acts on what it
  received;
- the covert attack (Smith 2011) on the linear plant: the controller's measurements equal the
  attack-free closed loop's to <= 1e-9 while the true state drifts by metres, and the drift is
  exactly the attacker's nominal-model response; on the nonlinear plant the correction is
  approximate (numbers: docs/covert.md, ``python scripts/covert.py``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.core.attacks import natural_frequency
from cartpend_ros.core.loop import simulate, simulate_batch
from cartpend_ros.core.model import error_system
from cartpend_ros.core.sensor_attacks import STREAM_SENSOR_ATTACK
from cartpend_ros.core.signals import noise_sequence
from cartpend_ros.experiment import load_experiment
from cartpend_ros.experiment.variants import attack_free

CONFIG = Path(__file__).resolve().parents[1] / 'config'
STATE = ('x', 'theta', 'x_dot', 'theta_dot')
CHANNELS = (1.0, 0.0, 0.5, -2.0)
START, STOP = 0.2, 0.6  # s: the window; 1 s runs of dt = 1 ms
K0, K1 = 200, 600


def _run(kind: str, **extra: object) -> dict[str, np.ndarray]:
    over: dict[str, object] = {'duration': 1.0, 'fdi_attacker.sensor_attack.type': kind,
                               'fdi_attacker.sensor_attack.channels': CHANNELS,
                               'fdi_attacker.sensor_attack.start': START,
                               'fdi_attacker.sensor_attack.stop': STOP, 'seed': 3}
    over.update({f'fdi_attacker.sensor_attack.{k}': v for k, v in extra.items()})
    res = simulate(load_experiment(CONFIG / 'paper.yaml', over))
    assert not res.failed, res.message
    return res.columns


def _expected(kind: str, cols: dict[str, np.ndarray], i: int, m: float) -> np.ndarray:
    """s_k,i of the attack on component i over the window, from its definition."""
    y = cols[f'{STATE[i]}_meas']
    k = np.arange(K0, K1)
    t_rel = (k - K0) * 1e-3
    if kind == 'bias':
        return np.full(k.shape, m)
    if kind == 'ramp':
        return m * t_rel
    if kind == 'sine':
        return m * np.sin(2.0 * t_rel)
    if kind == 'scale':
        return (m - 1.0) * y[k]
    if kind == 'noise':
        draws = noise_sequence(3, STREAM_SENSOR_ATTACK, 4 * 1000).reshape(1000, 4)
        return m * draws[k, i]
    if kind == 'replay':
        return y[k - 100] - y[k]
    if kind == 'dos':
        return y[K0 - 1] - y[k]
    if kind == 'stealthy':
        return np.minimum(m, 0.5 * t_rel)
    if kind == 'resonant':
        A, _ = error_system(load_experiment(CONFIG / 'paper.yaml').robot)
        return m * np.sin(natural_frequency(A) * t_rel + 0.3)
    if kind == 'nn':
        e = np.stack([cols[f'{c}_meas'][k] - cols[f'{c}_ref'][k] for c in STATE])
        W = np.array([0.01, -0.02, 0.005, 0.03])
        return np.tanh(e).T @ W
    raise AssertionError(kind)


KINDS = {'bias': {'magnitude': 0.05}, 'ramp': {'magnitude': 0.2},
         'sine': {'magnitude': 0.04, 'frequency': 2.0}, 'scale': {'magnitude': 1.3},
         'noise': {'magnitude': 0.01}, 'replay': {'shift': 0.1}, 'dos': {},
         'stealthy': {'magnitude': 0.08, 'rate': 0.5},
         'resonant': {'magnitude': 0.03, 'phase': 0.3},
         'nn': {'W': (0.01, -0.02, 0.005, 0.03)}}


@pytest.mark.parametrize('kind', list(KINDS))
def test_the_controller_receives_the_measurement_plus_the_attack(kind: str) -> None:
    cols = _run(kind, **KINDS[kind])
    m = float(KINDS[kind].get('magnitude', 1.0))  # type: ignore[arg-type]
    outside = np.r_[0:K0, K1:1000]
    for i, c in enumerate(STATE):
        got, meas = cols[f'{c}_ctrl'], cols[f'{c}_meas']
        assert np.array_equal(got[outside], meas[outside]), (kind, c)
        if CHANNELS[i] == 0.0:
            assert np.array_equal(got, meas), (kind, c)
            continue
        want = meas[K0:K1] + CHANNELS[i] * _expected(kind, cols, i, m)
        np.testing.assert_allclose(got[K0:K1], want, rtol=1e-12, atol=1e-15,
                                   err_msg=f'{kind} {c}')
        assert np.any(got[K0:K1] != meas[K0:K1]), (kind, c)


def test_the_worst_case_on_a_sensor_is_its_bound_in_size() -> None:
    cols = _run('worst_case', magnitude=0.02)
    d = cols['x_ctrl'][K0:K1] - cols['x_meas'][K0:K1]
    assert set(np.round(np.abs(d), 12)) <= {0.02, 0.0}
    assert np.count_nonzero(d) > 0.9 * (K1 - K0)


def test_without_a_sensor_attack_the_controller_reads_the_sensors() -> None:
    exp = load_experiment(CONFIG / 'paper.yaml', {
        'duration': 1.0, 'plant.sensor_noise': (1e-3, 0.0, 0.0, 0.0), 'seed': 2})
    sens = replace(exp.fdi_attacker.sensor_attack, type='bias', magnitude=0.05)
    attacked = exp.replace(fdi_attacker=replace(exp.fdi_attacker, sensor_attack=sens))
    plain, hit = simulate_batch([exp, attacked])
    for c in STATE:
        assert np.array_equal(plain.columns[f'{c}_ctrl'], plain.columns[f'{c}_meas'])
        assert np.array_equal(hit.columns[f'{c}_meas'][0:1], plain.columns[f'{c}_meas'][0:1])
    # the controller acts on what it received: a 5 cm offset on x moves the command at once
    assert hit.columns['effort_cmd'][0] != plain.columns['effort_cmd'][0]
    assert np.array_equal(hit.columns['x_ctrl'], hit.columns['x_meas'] + 0.05)


# -- the covert attack -------------------------------------------------------------------------
COVERT = {'duration': 60.0, 'plant.disturbance.type': 'none',
          'fdi_attacker.attack.type': 'bias', 'fdi_attacker.attack.magnitude': 5.0,
          'fdi_attacker.attack.start': 20.0}


def _covert_runs(model: str) -> tuple[dict[str, np.ndarray], ...]:
    base = {**COVERT, 'plant.model': model}
    covert = load_experiment(CONFIG / 'paper.yaml',
                             {**base, 'fdi_attacker.sensor_attack.type': 'covert'})
    plain = load_experiment(CONFIG / 'paper.yaml', base)
    runs = simulate_batch([covert, plain, attack_free(covert)])
    assert not any(r.failed for r in runs)
    return tuple(r.columns for r in runs)


def test_the_covert_attack_hides_a_drift_of_metres_on_the_linear_plant() -> None:
    covert, plain, nominal = _covert_runs('linear')
    visible = max(np.max(np.abs(covert[f'{c}_ctrl'] - nominal[f'{c}_meas'])) for c in STATE)
    assert visible <= 1e-9  # measured: 3.4e-14 (docs/covert.md, first row)
    # the true state: the cart 4.4 m away from the attack-free run's (5 N against 44.84 N s/m
    # of friction for 40 s), the pendulum 0.028 rad
    drift = {c: np.max(np.abs(covert[c] - nominal[c])) for c in STATE}
    assert 4.3 < drift['x'] < 4.5
    assert 0.02 < drift['theta'] < 0.04
    # ... which is the attacker's nominal-model response dx = y - y_c, to rounding
    for c in STATE:
        dx = covert[f'{c}_meas'] - covert[f'{c}_ctrl']
        assert np.max(np.abs((covert[c] - nominal[c]) - dx)) <= 1e-9, c
    # the same bias without the correction shows: 0.22 m on x
    shown = np.max(np.abs(plain['x_meas'] - nominal['x_meas']))
    assert shown > 0.2
    # before the attack the three runs are one
    assert np.array_equal(covert['x_ctrl'][:20000], nominal['x_meas'][:20000])


def test_the_covert_attack_is_approximate_on_the_nonlinear_plant() -> None:
    covert, plain, nominal = _covert_runs('nonlinear')
    visible = np.max(np.abs(covert['x_ctrl'] - nominal['x_meas']))
    shown = np.max(np.abs(plain['x_meas'] - nominal['x_meas']))
    drift = np.max(np.abs(covert['x'] - nominal['x']))
    assert 1e-6 < visible < 0.02 * shown  # measured: 1.8e-3 m against 0.24 m
    assert drift > 4.3
