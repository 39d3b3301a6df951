"""Issue 14, the threat model: L B = 0 refused, Corollary 2 as one choice, the actuator and the
sensors as hardware has them, and the controller options that survive saturation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cartpend_ros import cli
from cartpend_ros.core.design import lb_warning
from cartpend_ros.core.model import error_system
from cartpend_ros.core.params import RobotParams, sliding_gain

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / 'config' / 'paper.yaml'


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('error: ')
    return lines[0]


@pytest.mark.parametrize('L', [[1.0, 0.0, 0.0, 0.0], [1, 0, 0, 0], [0.5, -2.0, 0.0, 0.0]])
def test_cli_sim_refuses_l_with_lb_zero(L: list[float], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / 'run'
    code = cli.main(['sim', str(PAPER), '--set', f'ismc_controller.L={L}', '--duration',
                     '0.01', '--out', str(out)])
    assert code == 2
    line = one_error_line(capsys.readouterr().err)
    assert 'ismc_controller.L' in line and 'LB = 0' in line
    assert not out.exists()


def test_lb_zero_is_an_error_for_smc_but_not_for_state_feedback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ['sim', str(PAPER), '--set', 'ismc_controller.L=[1.0, 0.0, 0.0, 0.0]',
            '--duration', '0.01']
    assert cli.main([*base, '--set', 'ismc_controller.control=smc']) == 2
    assert 'LB = 0' in one_error_line(capsys.readouterr().err)
    assert cli.main([*base, '--set', 'ismc_controller.control=state_feedback', '--out',
                     str(tmp_path / 'sf')]) == 0


def test_near_zero_lb_stays_a_warning(tmp_path: Path) -> None:
    # the paper's L: L B ~ 2.6e-4 runs (and cartpend design warns about it)
    lb, _ = sliding_gain(RobotParams(), (4.635, 2.684, 0.271, 0.099))
    assert 0.0 < abs(lb) < 1e-3
    assert lb_warning(lb) is not None
    assert cli.main(['sim', str(PAPER), '--duration', '0.01', '--out',
                     str(tmp_path / 'paper')]) == 0


def test_sliding_gain_is_l_times_b() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        robot = RobotParams(m_c=float(rng.uniform(1, 30)), M_p=float(rng.uniform(0.5, 9)),
                            l=float(rng.uniform(0.05, 1.0)), I=float(rng.uniform(0.01, 1.0)))
        L = tuple(float(v) for v in rng.normal(size=4))
        _, B = error_system(robot)
        lb, scale = sliding_gain(robot, L)
        assert lb == pytest.approx(float(np.asarray(L) @ B), rel=1e-12)
        assert scale >= abs(lb)


# --------------------------------------------------------------------------------------------
# Corollary 2 as one choice (item 5)

CONFIG = REPO / 'config'


def sim(config: str, overrides: dict[str, object], duration: float = 2.0) -> dict[str, np.ndarray]:
    from cartpend_ros.core.loop import simulate
    from cartpend_ros.experiment import load_experiment

    res = simulate(load_experiment(CONFIG / f'{config}.yaml', {'duration': duration,
                                                                **overrides}))
    assert not res.failed, res.message
    return res.columns


def test_gradient_law_is_the_whole_of_corollary_2() -> None:
    """weight_law gradient alone gives (43), tau_3 of (36) and (44): delta_r_hat grows and
    replaces c_2, whatever switching says."""
    alone = sim('paper', {'ismc_controller.weight_law': 'gradient'})
    both = sim('paper', {'ismc_controller.weight_law': 'gradient',
                         'ismc_controller.switching': 'adaptive'})
    for c in alone:
        assert np.array_equal(alone[c], both[c]), c
    dr = alone['delta_r_hat']
    assert dr[0] == 0.0 and dr[-1] > 0.0 and np.all(np.diff(dr) >= 0.0)  # (44): r |z| >= 0
    _, B = error_system(RobotParams())
    z = float(np.array([4.635, 2.684, 0.271, 0.099]) @ B) * alone['sliding_surface']
    np.testing.assert_allclose(alone['tau_3'], -0.25 * z - dr * np.sign(z), rtol=1e-9,
                               atol=1e-12)  # (36) with delta_r_hat in place of c_2


def test_paper_preset_keeps_fixed_switching_and_the_filtered_law() -> None:
    cols = sim('paper', {})
    _, B = error_system(RobotParams())
    z = float(np.array([4.635, 2.684, 0.271, 0.099]) @ B) * cols['sliding_surface']
    np.testing.assert_allclose(cols['tau_3'], -0.25 * z - 1.7 * np.sign(z), rtol=1e-9,
                               atol=1e-12)  # (30) with c_2


# --------------------------------------------------------------------------------------------
# The actuator and the sensors (item 1)

def test_hardware_off_passes_everything_through() -> None:
    cols = sim('paper', {})
    assert np.array_equal(cols['effort_applied'], cols['effort'])
    assert np.all(cols['saturated'] == 0.0)
    for s in ('x', 'theta', 'x_dot', 'theta_dot'):
        assert np.array_equal(cols[f'{s}_meas'], cols[s])


def test_delay_applies_the_command_of_d_steps_before() -> None:
    cols = sim('designed', {'plant.delay_steps': 7})
    applied, tau = cols['effort_applied'], cols['effort']
    assert np.all(applied[:7] == 0.0)
    assert np.array_equal(applied[7:], tau[:-7])


def test_saturation_and_rate_limit_hold_at_every_step() -> None:
    F, R, dt = 3.0, 400.0, 0.001
    cols = sim('designed', {'plant.force_limit': F, 'plant.rate_limit': R,
                            'plant.delay_steps': 2, 'fdi_attacker.attack.type': 'bias',
                            'fdi_attacker.attack.magnitude': 8.0,
                            'fdi_attacker.attack.start': 1.0})
    applied, tau = cols['effort_applied'], cols['effort']
    assert np.all(np.abs(applied) <= F)
    steps = np.diff(np.concatenate([[0.0], applied]))
    assert np.all(np.abs(steps) <= R * dt * (1 + 1e-12))
    delayed = np.concatenate([[0.0, 0.0], tau[:-2]])
    np.testing.assert_array_equal(cols['saturated'], (np.abs(delayed) > F).astype(float))
    assert 0.2 < np.mean(cols['saturated']) < 1.0  # the bias saturates it for a while
    free = sim('designed', {'plant.force_limit': 1e9, 'fdi_attacker.attack.type': 'bias',
                            'fdi_attacker.attack.magnitude': 8.0,
                            'fdi_attacker.attack.start': 1.0})
    assert np.array_equal(free['effort_applied'], free['effort'])


def test_sensor_noise_is_seeded_per_channel_and_quantized() -> None:
    noise = (1e-3, 0.0, 2e-2, 5e-3)
    over = {'plant.sensor_noise': noise, 'seed': 5}
    a = sim('designed', over, 4.0)
    b = sim('designed', over, 4.0)
    for c in a:
        assert np.array_equal(a[c], b[c]), c
    other = sim('designed', {**over, 'seed': 6}, 4.0)
    assert not np.array_equal(a['x_meas'], other['x_meas'])
    for s, std in zip(('x', 'theta', 'x_dot', 'theta_dot'), noise, strict=True):
        d = a[f'{s}_meas'] - a[s]
        if std == 0.0:
            assert np.all(d == 0.0)
        else:
            assert abs(np.std(d) / std - 1.0) < 0.1  # 4,000 draws
            assert abs(np.mean(d)) < 5 * std / np.sqrt(d.size)
    q = (1e-3, 2 * np.pi / 4096, 0.0, 0.0)
    c = sim('designed', {'plant.sensor_resolution': q})
    for s, step in zip(('x', 'theta'), q[:2], strict=True):
        counts = c[f'{s}_meas'] / step
        np.testing.assert_allclose(counts, np.rint(counts), atol=1e-6)
        assert np.all(np.abs(c[f'{s}_meas'] - c[s]) <= step / 2 * (1 + 1e-9))
    assert np.array_equal(c['x_dot_meas'], c['x_dot'])
    # the plant runs on the true state: the measured one feeds the controller only
    assert not np.array_equal(c['x'], sim('designed', {})['x'])


def test_saturation_share_is_a_metric_of_the_table_and_of_the_stream() -> None:
    from cartpend_ros.analysis.metrics import compute_metrics
    from cartpend_ros.core.loop import simulate_batch
    from cartpend_ros.core.metric_rules import first_settled_row
    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.sweep.streamed import streamed_metrics

    exp = load_experiment(CONFIG / 'designed.yaml', {
        'duration': 2.0, 'plant.force_limit': 3.0, 'fdi_attacker.attack.type': 'bias',
        'fdi_attacker.attack.magnitude': 8.0, 'fdi_attacker.attack.start': 1.0})
    res = simulate_batch([exp], settle_times=[1.0])[0]
    table = compute_metrics(res.columns, exp, settle_time=1.0)
    assert table['saturation_share'] == pytest.approx(np.mean(res.columns['saturated']))
    assert 0.0 < table['saturation_share'] < 1.0
    assert res.sums is not None
    k_settle = first_settled_row(res.n_steps, exp.dt_ns, exp.dt, 1.0)
    stream = streamed_metrics(res.sums, exp, res.n_steps, 1.0, k_settle, with_lambda=True)
    assert stream is not None
    assert stream['saturation_share'] == table['saturation_share']


# --------------------------------------------------------------------------------------------
# Attacks that hurt or hide (item 3; the sensor channel and covert are not there yet)

def test_resonant_attack_is_at_the_models_natural_frequency() -> None:
    from cartpend_ros.core.attacks import Q_FREQ, natural_frequency, pack_attack
    from cartpend_ros.experiment import load_experiment

    exp = load_experiment(CONFIG / 'paper.yaml', {'fdi_attacker.attack.type': 'resonant'})
    A, _ = error_system(exp.robot)
    poles = np.linalg.eigvals(A)
    want = float(np.max(poles.imag))
    assert natural_frequency(A) == want
    assert pack_attack(exp).ap[Q_FREQ] == want
    assert want == pytest.approx(5.368, abs=1e-3)  # the paper's robot
    heavy = RobotParams(M_p=8.0)  # the frequency follows the model, not a constant
    assert natural_frequency(error_system(heavy)[0]) != pytest.approx(want, abs=1e-3)
    cols = sim('paper', {'fdi_attacker.attack.type': 'resonant',
                         'fdi_attacker.attack.magnitude': 2.0, 'fdi_attacker.attack.phase': 0.3,
                         'fdi_attacker.attack.start': 0.5})
    t, sigma = cols['t'], cols['attack']
    on = t >= 0.5 - 1e-12
    assert np.all(sigma[~on] == 0.0)
    np.testing.assert_allclose(sigma[on], 2.0 * np.sin(want * (t[on] - 0.5) + 0.3), atol=1e-12)


def test_worst_case_attack_is_bounded_and_works_against_the_sliding_variable() -> None:
    bound = 3.0
    cols = sim('designed', {'fdi_attacker.attack.type': 'worst_case',
                            'fdi_attacker.attack.magnitude': bound,
                            'fdi_attacker.attack.start': 0.2}, 3.0)
    sigma, S = cols['attack'], cols['sliding_surface']
    assert np.all(np.abs(sigma) <= bound)
    on = cols['attack_active'] == 1.0
    # designed L = B^+: L B = 1, so sign(z) = sign(S); the attacker's S is the controller's
    np.testing.assert_array_equal(sigma[on], bound * np.sign(S[on]))
    assert np.all(sigma[~on] == 0.0)
    # it hurts: the switching term c_2 = 1.7 < bound cannot hold the sliding variable
    calm = sim('designed', {'fdi_attacker.attack.type': 'none'}, 3.0)
    assert np.max(np.abs(S[on])) > 10 * np.max(np.abs(calm['sliding_surface'][on]))


def test_stealthy_attack_grows_no_faster_than_its_rate() -> None:
    rate, dt = 0.8, 0.001
    cols = sim('paper', {'fdi_attacker.attack.type': 'stealthy',
                         'fdi_attacker.attack.magnitude': -1.2, 'fdi_attacker.attack.rate': rate,
                         'fdi_attacker.attack.start': 0.1})
    sigma = cols['attack']
    steps = np.abs(np.diff(np.concatenate([[0.0], sigma])))
    assert np.all(steps <= rate * dt * (1 + 1e-9))
    assert np.all(np.abs(sigma) <= 1.2) and sigma[-1] == -1.2  # reached after 1.5 s
    assert np.all(sigma <= 0.0)


# --------------------------------------------------------------------------------------------
# The controller options under long attacks (item 4; README "A threat model beyond the paper")

ATTACK_WINDOW = {'fdi_attacker.attack.start': 20.0, 'fdi_attacker.attack.stop': 30.0}


@pytest.mark.parametrize('attack', [
    {'fdi_attacker.attack.type': 'dos', 'fdi_attacker.attack.dos_mode': 'hold'},
    {'fdi_attacker.attack.type': 'replay', 'fdi_attacker.attack.shift': 5.0}])
def test_options_bound_force_and_estimates_under_dos_and_replay(
        attack: dict[str, object]) -> None:
    F, wb = 50.0, 2.0
    paper = sim('designed', {**attack, **ATTACK_WINDOW}, 35.0)
    assert np.max(np.abs(paper['effort'])) > 5e3  # the windup the options are for
    w = {f'w_hat_{i}' for i in range(1, 5)}
    opts = {**attack, **ATTACK_WINDOW, 'plant.force_limit': F, 'ismc_controller.force_limit': F,
            'ismc_controller.w_bound': wb, 'ismc_controller.w_leakage': 0.05}
    got = sim('designed', opts, 35.0)
    assert np.all(np.abs(got['effort_cmd']) <= F)
    assert np.all(np.abs(got['effort_applied']) <= F)
    norm = np.sqrt(sum(got[c] ** 2 for c in w))
    assert np.all(norm <= wb * (1 + 1e-12)) and np.max(norm) > 0.5 * wb
    after = got['t'] >= 20.0
    e_theta = got['theta'] - got['theta_ref']
    paper_theta = paper['theta'] - paper['theta_ref']
    assert np.sqrt(np.mean(e_theta[after] ** 2)) < 0.2 * np.sqrt(np.mean(paper_theta[after] ** 2))


def test_anti_windup_keeps_the_integral_from_integrating_the_saturation() -> None:
    """With the limit known, S is the sliding variable of the force delivered: under a long
    dos the plant-only limit lets W_hat run away, the anti-windup does not."""
    base = {'fdi_attacker.attack.type': 'dos', **ATTACK_WINDOW, 'plant.force_limit': 50.0}
    plant_only = sim('designed', base, 35.0)
    known = sim('designed', {**base, 'ismc_controller.force_limit': 50.0}, 35.0)
    w = [f'w_hat_{i}' for i in range(1, 5)]
    peak = {name: float(np.max(np.sqrt(sum(cols[c] ** 2 for c in w))))
            for name, cols in (('plant_only', plant_only), ('known', known))}
    assert peak['known'] < 0.05 * peak['plant_only']
    assert np.mean(plant_only['saturated']) > 0.1 and np.all(known['saturated'] == 0.0)


def test_delta_r_hat_bound() -> None:
    cols = sim('designed', {'fdi_attacker.attack.type': 'replay', **ATTACK_WINDOW,
                            'ismc_controller.switching': 'adaptive', 'ismc_controller.r': 5.0,
                            'ismc_controller.delta_r_max': 5.0}, 35.0)
    dr = cols['delta_r_hat']
    assert np.all(dr <= 5.0) and np.max(dr) == 5.0


def test_options_off_are_the_paper_law() -> None:
    off = {'ismc_controller.w_bound': 0.0, 'ismc_controller.w_leakage': 0.0,
           'ismc_controller.force_limit': 0.0, 'ismc_controller.delta_r_max': 0.0,
           'plant.force_limit': 0.0, 'plant.rate_limit': 0.0, 'plant.delay_steps': 0}
    a, b = sim('designed', {}), sim('designed', off)
    for c in a:
        assert np.array_equal(a[c], b[c]), c
