"""Attack detection (issue 15): the defender's model, the tests on the residual, the metrics.

Fast and without ROS: the discretization against scipy, the statistics against hand-computed
values, the alarm steps on a constructed residual, and the detector on short simulated runs of
config/paper.yaml (numbers measured on them in the comments).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.signal import cont2discrete

from cartpend_ros.analysis.detection import (
    DETECTION_METRICS,
    alarm_onsets,
    attack_window,
    detection_metrics,
    detection_table,
)
from cartpend_ros.core.columns import (
    DETECTOR_COLUMNS,
    REFERENCE_COLUMNS,
    STATE_COLUMNS,
    table_columns,
    w_hat_name,
)
from cartpend_ros.core.detection import (
    TESTS,
    Detector,
    DetectorConfig,
    detect,
    detector_columns,
    discrete_model,
    recorded_detection,
    residual_covariance,
    window_statistics,
    zoh,
)
from cartpend_ros.core.errors import InputError
from cartpend_ros.core.model import error_system, linear_matrices
from cartpend_ros.core.params import Experiment, PlantParams
from cartpend_ros.experiment import load_experiment

F64 = NDArray[np.float64]
PAPER = Path(__file__).resolve().parents[1] / 'config' / 'paper.yaml'


@pytest.fixture(scope='module')
def paper() -> Experiment:
    return load_experiment(PAPER)


# ---------------------------------------------------------------- the defender's model

@pytest.mark.parametrize('dt', [0.001, 0.0005, 0.01])
def test_zoh_matches_scipy_cont2discrete(paper: Experiment, dt: float) -> None:
    A, B = error_system(paper.robot)
    Phi, Gamma = zoh(A, B, dt)
    Ad, Bd, *_ = cont2discrete((A, B[:, None], np.eye(4), np.zeros((4, 1))), dt, method='zoh')
    np.testing.assert_allclose(Phi, Ad, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(Gamma, Bd[:, 0], rtol=0.0, atol=1e-12)
    assert Gamma.shape == (4,)


def test_discrete_model_is_the_zoh_of_2_with_its_disturbance_input(paper: Experiment) -> None:
    m = discrete_model(paper)
    A, B = error_system(paper.robot)
    b_w = np.array([0.0, 0.0, -1.0, -1.0]) / linear_matrices(paper.robot).D
    Ad, Bd, *_ = cont2discrete((A, np.column_stack([B, b_w]), np.eye(4), np.zeros((4, 2))),
                               paper.dt, method='zoh')
    np.testing.assert_allclose(m.Phi, Ad, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(m.Gamma, Bd[:, 0], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(m.Gamma_w, Bd[:, 1], rtol=0.0, atol=1e-12)
    assert m.dt == paper.dt


def test_covariance_is_built_from_the_disturbance_noise_and_floor(paper: Experiment) -> None:
    m = discrete_model(paper)
    cfg = DetectorConfig()
    S = residual_covariance(paper, m, cfg)
    a = paper.plant.disturbance.amplitude  # paper disturbance: its bound, 0.02
    f = np.asarray(cfg.floor)
    expect = a * a * np.outer(m.Gamma_w, m.Gamma_w) + np.diag(f * f)
    if hasattr(paper.plant, 'sensor_noise'):
        assert not any(paper.plant.sensor_noise)  # the paper has no sensor noise
    np.testing.assert_allclose(S, expect, rtol=1e-15, atol=0.0)
    none = paper.replace(plant=dataclasses.replace(
        paper.plant, disturbance=dataclasses.replace(paper.plant.disturbance, type='none')))
    np.testing.assert_allclose(residual_covariance(none, m, cfg), np.diag(f * f), rtol=1e-15)
    over = DetectorConfig(covariance=tuple(np.diag([1.0, 2.0, 3.0, 4.0]).ravel()))
    np.testing.assert_array_equal(residual_covariance(paper, m, over),
                                  np.diag([1.0, 2.0, 3.0, 4.0]))


@pytest.mark.skipif('sensor_noise' not in {f.name for f in dataclasses.fields(PlantParams)},
                    reason='plant.sensor_noise not in this tree yet')
def test_covariance_with_sensor_noise_normalizes_z_to_mean_4(paper: Experiment) -> None:
    from cartpend_ros.core.loop import simulate

    s = (1e-4, 1e-4, 1e-3, 1e-3)
    exp = load_experiment(PAPER, overrides={
        'fdi_attacker.attack.type': 'none', 'plant.disturbance.type': 'none',
        'plant.sensor_noise': list(s)})
    m = discrete_model(exp)
    R = np.diag(np.square(s))
    f = np.asarray(DetectorConfig().floor)
    np.testing.assert_allclose(residual_covariance(exp, m),
                               R + m.Phi @ R @ m.Phi.T + np.diag(f * f), rtol=1e-15)
    d = detect(simulate(exp, duration=5.0).columns, exp)
    # z_k is chi-square(4) per row if Sigma is right; 4999 rows, MA(1): mean 4 +- ~0.06
    assert abs(float(np.mean(d.z[1:])) - 4.0) < 0.25


# ---------------------------------------------------------------- the statistics by hand

def _statistics(z: list[float], window: int, drift: float) -> tuple[list[float], list[float]]:
    out = np.empty((len(z), 2))
    window_statistics(np.array(z, dtype=np.float64), window, drift, out)
    return out[:, 0].tolist(), out[:, 1].tolist()


def test_chi2_window_and_cusum_equal_hand_computed_values() -> None:
    z = [1.0, 2.0, 3.0, 4.0, 5.0, 0.5, 0.0]
    s, g = _statistics(z, 3, 2.0)  # the compiled updates detector_step makes
    # windows {1}, {1,2}, {1,2,3}, {2,3,4}, {3,4,5}, {4,5,.5}, {5,.5,0}
    assert s == [1.0, 3.0, 6.0, 9.0, 12.0, 9.5, 5.5]
    # g = max(0, g + z - 2): 0, 0, 1, 3, 6, 4.5, 2.5
    assert g == [0.0, 0.0, 1.0, 3.0, 6.0, 4.5, 2.5]


def test_the_running_window_sum_stays_the_exact_sum(paper: Experiment) -> None:
    """The running sum (summed afresh at each wrap) against math.fsum of the window, over
    spikes of 1e6 among values of 1e-3: within a few ulps of the spike, and exact at a wrap."""
    rng = np.random.default_rng(3)
    z = rng.exponential(1e-3, 2000)
    z[rng.integers(0, 2000, 20)] = 1e6
    for window in (1, 7, 50):
        s, _ = _statistics(z.tolist(), window, 1.0)
        exact = [math.fsum(z[max(0, k - window + 1):k + 1]) for k in range(z.size)]
        assert np.max(np.abs(np.array(s) - exact)) < 1e-9
        wraps = np.arange(window - 1, z.size, window)
        np.testing.assert_allclose(np.array(s)[wraps], np.array(exact)[wraps], rtol=1e-14)


def test_z_is_the_residual_normalized_by_sigma(paper: Experiment) -> None:
    m = discrete_model(paper)
    cfg = DetectorConfig(covariance=tuple(np.diag([4.0, 1.0, 0.25, 1.0]).ravel()))
    det = Detector(paper, cfg)
    y0 = np.array([0.1, -0.2, 0.3, 0.05])
    s0 = det.step(y0, y0, np.zeros(4), 2.0)
    assert np.all(s0.residual == 0.0) and s0.z == 0.0
    y1 = m.Phi @ y0 + m.Gamma * 2.0 + np.array([2.0, 1.0, 0.5, -3.0])
    s1 = det.step(y1, y1, np.zeros(4), 0.0)
    np.testing.assert_allclose(s1.residual, [2.0, 1.0, 0.5, -3.0], rtol=0.0, atol=1e-14)
    assert s1.z == pytest.approx(4.0 / 4.0 + 1.0 + 0.25 / 0.25 + 9.0, rel=1e-12)


def test_a_nonfinite_measurement_never_alarms(paper: Experiment) -> None:
    s, g = _statistics([math.nan, 10.0, 10.0, 0.0], 2, 1.0)
    assert math.isnan(s[0]) and math.isnan(s[1]) and s[2:] == [20.0, 10.0]  # left the window
    assert all(math.isnan(v) for v in g)  # the CUSUM stays NaN
    det = Detector(paper, DetectorConfig(chi2_threshold=1e-30, cusum_threshold=1e-30))
    det.step(np.zeros(4), np.zeros(4), np.zeros(4), 0.0)
    st = det.step(np.full(4, math.nan), np.zeros(4), np.zeros(4), 0.0)
    assert st.alarms == (False, False, False) and math.isnan(st.z)
    assert det.first_alarms == {'chi2': None, 'cusum': None, 'sigma_hat': None}


# ---------------------------------------------------------------- alarm steps, exactly

K_FALSE, K_ATTACK, K_SIGMA, N_ROWS = 40, 120, 150, 200
S_STD = 1e-6


def _constructed_table(exp: Experiment) -> dict[str, F64]:
    """A run table whose residual is 0 except z = 100 at row K_FALSE and z = 10 from row
    K_ATTACK + 1 on (the attack of step K_ATTACK seen one row later), and whose sigma_hat
    jumps from 0 to tanh(0.5) at row K_SIGMA."""
    m = discrete_model(exp)
    u = np.array([1.0, -2.0, 0.5, 3.0]) / math.sqrt(1.0 + 4.0 + 0.25 + 9.0)
    k = np.arange(N_ROWS)
    tau = 3.0 * np.sin(0.05 * k)
    Y = np.empty((N_ROWS, 4))
    Y[0] = [0.2, -0.1, 0.05, 0.3]
    for j in range(1, N_ROWS):
        delta = np.zeros(4)
        if j == K_FALSE:
            delta = 10.0 * S_STD * u
        elif j > K_ATTACK:
            delta = math.sqrt(10.0) * S_STD * u
        Y[j] = (m.Phi @ Y[j - 1] + m.Gamma * tau[j - 1]) + delta
    cols = {c: Y[:, i] for i, c in enumerate(STATE_COLUMNS)}
    cols.update({c: Y[:, i] - (0.5 if i == 0 else 0.0) for i, c in enumerate(REFERENCE_COLUMNS)})
    cols['effort_cmd'] = tau
    for i in range(4):
        cols[w_hat_name(i + 1)] = np.where(k >= K_SIGMA, 1.0, 0.0) if i == 0 else np.zeros(N_ROWS)
    cols['attack_active'] = (k >= K_ATTACK).astype(np.float64)
    cols['t'] = k.astype(np.float64) * exp.dt
    return cols


def test_alarm_times_are_exact_to_the_step_on_a_constructed_residual(paper: Experiment) -> None:
    cfg = DetectorConfig(window=5, chi2_threshold=25.0, cusum_drift=4.0, cusum_threshold=11.0,
                         sigma_threshold=0.3, covariance=tuple((S_STD**2 * np.eye(4)).ravel()))
    cols = _constructed_table(paper)
    d = detect(cols, paper, cfg)
    assert d.z[K_FALSE] == pytest.approx(100.0, rel=1e-6)
    assert np.all(d.z[K_ATTACK + 1:] == pytest.approx(10.0, rel=1e-6))
    quiet = np.r_[0:K_FALSE, K_FALSE + 1:K_ATTACK + 1]
    assert np.max(d.z[quiet]) < 1e-6
    # chi2 (N = 5, 25): the spike holds it at 100 for rows K_FALSE ... K_FALSE + 4; then
    # 10, 20, 30 from K_ATTACK + 1: alarm at K_ATTACK + 3
    chi2 = d.alarms['chi2']
    assert np.flatnonzero(chi2[:K_ATTACK]).tolist() == list(range(K_FALSE, K_FALSE + 5))
    assert np.flatnonzero(chi2[K_ATTACK:])[0] + K_ATTACK == K_ATTACK + 3
    # cusum (drift 4, 11): 96 at the spike, -4 per row down to 0; then 6, 12: K_ATTACK + 2
    cusum = d.alarms['cusum']
    assert np.flatnonzero(cusum[:K_ATTACK]).tolist() == list(range(K_FALSE, K_FALSE + 22))
    assert np.flatnonzero(cusum[K_ATTACK:])[0] + K_ATTACK == K_ATTACK + 2
    assert d.first_alarm == {'chi2': K_FALSE, 'cusum': K_FALSE, 'sigma_hat': K_SIGMA}
    np.testing.assert_array_equal(d.alarms['sigma_hat'], np.arange(N_ROWS) >= K_SIGMA)
    assert d.sigma_hat[K_SIGMA] == pytest.approx(math.tanh(0.5), rel=1e-15)

    m = detection_metrics(d, cols, paper)
    assert list(m) == list(DETECTION_METRICS)
    dt = paper.dt
    assert m['chi2_first_alarm'] == K_FALSE * dt
    assert m['chi2_delay'] == 3 * dt and m['cusum_delay'] == 2 * dt
    assert m['sigma_hat_delay'] == (K_SIGMA - K_ATTACK) * dt
    assert m['chi2_missed'] == m['cusum_missed'] == m['sigma_hat_missed'] == 0.0
    assert m['chi2_false_alarms'] == m['cusum_false_alarms'] == 1.0
    assert m['sigma_hat_false_alarms'] == 0.0
    assert m['chi2_false_rate'] == pytest.approx(3600.0 / (K_ATTACK * dt), rel=1e-12)
    lines = detection_table(m)
    assert len(lines) == 2 + len(TESTS) and lines[2].startswith('| `chi2` |')


def test_missed_and_no_window(paper: Experiment) -> None:
    cols = _constructed_table(paper)
    cfg = DetectorConfig(covariance=tuple((S_STD**2 * np.eye(4)).ravel()), chi2_threshold=1e9,
                         cusum_threshold=1e9, sigma_threshold=10.0)
    d = detect(cols, paper, cfg)
    m = detection_metrics(d, cols, paper)
    assert all(m[f'{t}_missed'] == 1.0 for t in TESTS)
    assert all(math.isnan(m[f'{t}_delay']) for t in TESTS)
    cols['attack_active'] = np.zeros(N_ROWS)
    m = detection_metrics(detect(cols, paper, DetectorConfig(
        window=5, chi2_threshold=25.0, covariance=cfg.covariance)), cols, paper)
    assert math.isnan(m['chi2_missed']) and math.isnan(m['chi2_delay'])
    assert m['chi2_false_alarms'] == 2.0  # the spike and the 'attack', both false now
    assert m['chi2_false_rate'] == pytest.approx(2.0 / (N_ROWS * paper.dt / 3600.0))


def test_attack_window_from_the_parameters_without_the_column(paper: Experiment) -> None:
    exp = load_experiment(PAPER, overrides={'fdi_attacker.attack.start': 0.05,
                                            'fdi_attacker.attack.stop': 0.1})
    assert attack_window({}, exp, 200) == (50, 100)
    assert attack_window({}, exp, 70) == (50, 70)
    none = load_experiment(PAPER, overrides={'fdi_attacker.attack.type': 'none'})
    assert attack_window({}, none, 200) is None
    assert alarm_onsets(np.array([True, True, False, True])).tolist() == [0, 3]


def test_bad_configuration_and_tables_are_input_errors(paper: Experiment) -> None:
    with pytest.raises(InputError, match=r'attack_detector\.window = 0'):
        DetectorConfig(window=0)
    with pytest.raises(InputError, match='covariance'):
        DetectorConfig(covariance=(1.0, 2.0))
    with pytest.raises(InputError, match='not positive definite'):
        Detector(paper, DetectorConfig(floor=(0.0, 0.0, 0.0, 0.0)))
    with pytest.raises(InputError, match='lacks the detector column'):
        recorded_detection({'t': np.zeros(3)}, paper)
    cols = _constructed_table(paper)
    del cols['effort_cmd']
    with pytest.raises(InputError, match=r'lacks column.*effort_cmd'):
        detect(cols, paper)


# ---------------------------------------------------------------- on simulated runs

def _run(overrides: dict[str, object], duration: float = 12.0
         ) -> tuple[Experiment, dict[str, F64]]:
    from cartpend_ros.core.loop import simulate

    exp = load_experiment(PAPER, overrides=overrides)
    res = simulate(exp, duration=duration)
    assert not res.failed
    return exp, res.columns


def test_attack_free_paper_run_has_a_small_residual_and_no_alarm() -> None:
    exp, cols = _run({'fdi_attacker.attack.type': 'none'})
    d = detect(cols, exp)
    # measured (12 s, linear plant, paper disturbance |w_d| <= 0.02): max z 0.965, max chi2
    # window sum 48.2, max |r| 1.7e-9 (m, rad), 3.3e-6 (m/s, rad/s), max |sigma_hat| 0.277 N
    assert float(np.max(d.z)) < 1.0  # the disturbance's bound is Sigma's: z <= 1 plus ~1e-7
    assert float(np.max(np.abs(d.residual[:, :2]))) < 2e-9
    assert float(np.max(np.abs(d.residual[:, 2:]))) < 4e-6
    assert d.first_alarm['chi2'] is None and d.first_alarm['cusum'] is None
    m = detection_metrics(d, cols, exp)
    assert m['chi2_false_alarms'] == m['cusum_false_alarms'] == 0.0
    assert math.isnan(m['chi2_missed'])


@pytest.mark.parametrize(('magnitude', 'chi2_steps', 'cusum_steps'), [
    (1.0, 1, 1),  # measured: 1 and 1 step (z about 2e4 from the first attacked row)
    (0.05, 10, 3),  # measured: 6 and 2 steps
])
def test_bias_attack_is_detected_within_a_few_steps(magnitude: float, chi2_steps: int,
                                                    cusum_steps: int) -> None:
    exp, cols = _run({'fdi_attacker.attack.type': 'bias',
                      'fdi_attacker.attack.magnitude': magnitude,
                      'fdi_attacker.attack.start': 10.0})
    d = detect(cols, exp)
    m = detection_metrics(d, cols, exp)
    dt = exp.dt
    assert m['chi2_missed'] == m['cusum_missed'] == 0.0
    assert m['chi2_false_alarms'] == m['cusum_false_alarms'] == 0.0
    assert dt <= m['chi2_delay'] <= chi2_steps * dt * (1 + 1e-9)
    assert dt <= m['cusum_delay'] <= cusum_steps * dt * (1 + 1e-9)


def test_the_stepwise_detector_equals_the_offline_pass_bit_for_bit() -> None:
    exp, cols = _run({'fdi_attacker.attack.start': 1.0}, duration=2.0)
    d = detect(cols, exp)
    det = Detector(exp)
    ycols = [f'{c}_meas' for c in STATE_COLUMNS] if 'x_meas' in cols else list(STATE_COLUMNS)
    for k in range(len(cols['t'])):
        s = det.step(np.array([cols[c][k] for c in ycols]),
                     np.array([cols[c][k] for c in REFERENCE_COLUMNS]),
                     np.array([cols[w_hat_name(i + 1)][k] for i in range(4)]),
                     float(cols['effort_cmd'][k]))
        assert np.array_equal(s.residual, d.residual[k])
        assert (s.z, s.chi2, s.cusum, s.sigma_hat) == (d.z[k], d.chi2[k], d.cusum[k],
                                                        d.sigma_hat[k])
        assert s.alarms == tuple(bool(d.alarms[t][k]) for t in TESTS)
    assert det.first_alarms == d.first_alarm


def test_the_experiment_section_is_the_detector_configuration() -> None:
    exp = load_experiment(PAPER, overrides={'attack_detector.window': 7,
                                            'attack_detector.cusum_drift': 3.5})
    cfg = DetectorConfig.of(exp)
    assert (cfg.window, cfg.cusum_drift, cfg.covariance) == (7, 3.5, ())
    assert DetectorConfig.of(load_experiment(PAPER)) == DetectorConfig()  # the defaults
    assert Detector(exp).config == cfg


def test_the_run_table_has_the_detector_columns_of_its_own_inputs() -> None:
    """simulate's table ends with the detector's columns, computed by the kernel at each step
    (the detector observes only): equal to detect() on the table, to the stepwise detector
    (test above), unchanged by attack_detector.enabled, and kept with ``record``."""
    from cartpend_ros.core.loop import simulate

    exp = load_experiment(PAPER, overrides={'fdi_attacker.attack.type': 'bias',
                                            'fdi_attacker.attack.start': 0.5})
    res = simulate(exp, duration=1.0)
    assert tuple(res.columns) == table_columns(4)
    assert tuple(res.columns)[-len(DETECTOR_COLUMNS):] == DETECTOR_COLUMNS
    d = detect(res.columns, exp)
    recorded = recorded_detection(res.columns, exp)
    for a, b in ((d.z, recorded.z), (d.chi2, recorded.chi2), (d.cusum, recorded.cusum),
                 (d.sigma_hat, recorded.sigma_hat), (d.residual, recorded.residual)):
        assert np.array_equal(a, b)
    assert d.first_alarm == recorded.first_alarm and d.first_alarm['cusum'] == 501
    off = simulate(exp.replace(attack_detector=dataclasses.replace(exp.attack_detector,
                                                                   enabled=False)), 1.0)
    assert all(np.array_equal(off.columns[c], res.columns[c]) for c in res.columns)
    part = simulate(exp, duration=1.0, record=('x', 'detector_cusum', 'alarm_cusum'))
    assert list(part.columns) == ['x', 'detector_cusum', 'alarm_cusum']
    assert np.array_equal(part.columns['detector_cusum'], res.columns['detector_cusum'])
    own = detector_columns(res.columns, exp)
    assert all(np.array_equal(own[c], res.columns[c]) for c in DETECTOR_COLUMNS)


@pytest.mark.parametrize(('where', 'culprit'), [
    ('--set', 'attack_detector.window'), ('file', 'attack_detector.cusum_drift'),
    ('--set-floor', 'attack_detector.floor')])
def test_a_bad_detector_parameter_exits_2_with_one_line_and_writes_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str, culprit: str) -> None:
    from cartpend_ros import cli

    out = tmp_path / 'out'
    config = str(PAPER)
    extra: list[str] = []
    if where == '--set':
        extra = ['--set', 'attack_detector.window=0']
    elif where == '--set-floor':
        extra = ['--set', 'attack_detector.floor=[1.0e-9, 1.0e-9, 1.0e-6]']
    else:
        bad = tmp_path / 'bad.yaml'
        bad.write_text(PAPER.read_text().replace('cusum_drift: 8.0', 'cusum_drift: -1.0'))
        config = str(bad)
    assert cli.main(['sim', config, '--duration', '0.01', '--out', str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('error: ') and culprit in err[0], err
    assert not out.exists()


_VARIANTS = {
    'sensor noise and noisy disturbance': {
        'plant.sensor_noise': [2e-6, 2e-6, 2e-4, 2e-4], 'plant.disturbance.type': 'noise',
        'plant.disturbance.amplitude': 0.02},
    'covert sensor attack': {'plant.sensor_noise': [2e-6, 2e-6, 2e-4, 2e-4],
                             'fdi_attacker.sensor_attack.type': 'covert'},
    'sensor bias attack': {'fdi_attacker.sensor_attack.type': 'bias',
                           'fdi_attacker.sensor_attack.magnitude': 0.01,
                           'fdi_attacker.sensor_attack.start': 0.3},
    'rbf Psi, 2 centres': {'ismc_controller.psi': 'rbf',
                           'ismc_controller.rbf_centers': [0.0, 0.0, 0.0, 0.0,
                                                           0.1, 0.1, 0.0, 0.0],
                           'ismc_controller.Phi': [25.0, 25.0],
                           'ismc_controller.W_hat0': [0.0, 0.0]},
    'logistic Psi, euler': {'ismc_controller.psi': 'logistic',
                            'ismc_controller.discretization': 'euler'},
    'window 7, drift 3': {'attack_detector.window': 7, 'attack_detector.cusum_drift': 3.0,
                          'fdi_attacker.attack.type': 'bias'},
    'a diverging run': {'ismc_controller.c1': 1e300},  # non-finite from step 2
}


def test_the_kernels_detector_equals_the_stepwise_detector_on_every_variant() -> None:
    """The kernel steps each lane's detector with the controller's own Psi(e_k) W_hat_k; that
    is bit for bit the detector recomputed over the table (detector_step, as the node calls
    it), for sensor models and attacks, other Psi, other windows, in a batch of mixed
    variants and alone, and NaN from the step a run diverges at."""
    from cartpend_ros.core.loop import simulate, simulate_batch

    exps = []
    for over in _VARIANTS.values():
        try:
            exps.append(load_experiment(PAPER, overrides=over))
        except InputError as err:  # a variant the experiment file does not know: say which
            raise AssertionError(f'{over}: {err}') from None
    batch = simulate_batch(exps, duration=1.0)
    for name, exp, res in zip(_VARIANTS, exps, batch, strict=True):
        alone = simulate(exp, duration=1.0)
        own = detector_columns(res.columns, exp)
        for c in DETECTOR_COLUMNS:
            assert np.array_equal(res.columns[c], alone.columns[c], equal_nan=True), (name, c)
            if res.failed:
                f = int(res.failed_step or 0)
                assert np.isnan(res.columns[c][f:]).all(), (name, c)
                assert np.array_equal(res.columns[c][:f], own[c][:f], equal_nan=True), (name, c)
            else:
                assert np.array_equal(res.columns[c], own[c], equal_nan=True), (name, c)
    assert [r.failed for r in batch] == [False] * (len(exps) - 1) + [True]


def test_the_packed_detector_is_shared_only_between_experiments_it_fits(
        paper: Experiment) -> None:
    """pack_detector keeps dp of the experiments it has seen (a sweep's samples share it): the
    same numbers as computed afresh, its own state array each time, and a change of anything
    dp depends on (noise, dt, the robot, the configuration) gives that change's dp."""
    from cartpend_ros.core import detection

    dp1, ds1, _ = detection.pack_detector(paper)
    detection._PACKED.clear()
    dp2, ds2, _ = detection.pack_detector(paper)
    assert np.array_equal(dp1, dp2) and dp1 is not dp2 and ds1 is not ds2
    dp1[0] = 7.0  # a caller's copy: the cache keeps its own
    assert detection.pack_detector(paper)[0][0] == dp2[0]
    changed = [
        paper.replace(plant=dataclasses.replace(paper.plant, sensor_noise=(1e-4,) * 4)),
        paper.replace(dt=0.002),
        paper.replace(robot=dataclasses.replace(paper.robot, m_c=paper.robot.m_c * 2.0)),
        paper.replace(attack_detector=dataclasses.replace(paper.attack_detector,
                                                          chi2_threshold=1.0)),
    ]
    for exp in changed:
        detection._PACKED.clear()
        fresh = detection.pack_detector(exp)[0]
        assert not np.array_equal(fresh, dp2)
        detection._PACKED.clear()
        detection.pack_detector(paper)
        assert np.array_equal(detection.pack_detector(exp)[0], fresh)
