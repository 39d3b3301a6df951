"""Detection in the outputs (issue 15 items 4-5): metrics.json, report.md and the figure of a
run directory; ``cartpend sweep --detection --attack-free --calibrate``: samples.csv, roc.csv,
detection.json and summary.md against the library functions. Fast, without ROS.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.analysis.detection import DETECTION_METRICS, detection_metrics
from cartpend_ros.analysis.roc import GRIDS, ROC_COLUMNS
from cartpend_ros.core.detection import TESTS, detect
from cartpend_ros.experiment import load_experiment

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'paper.yaml'
NOISE = ['--set', 'plant.sensor_noise=[2.0e-6, 2.0e-6, 2.0e-4, 2.0e-4]']


def _cartpend(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'cartpend_ros.cli', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, check=False)


def test_every_detection_metric_is_documented() -> None:
    text = (ROOT / 'docs' / 'metrics.md').read_text(encoding='utf-8')
    for key in DETECTION_METRICS:
        assert f'`{key}`' in text, key


def test_a_run_directory_reports_its_detection(tmp_path: Path) -> None:
    from cartpend_ros.analysis.rundir import write_run_dir
    from cartpend_ros.core.loop import simulate

    exp = load_experiment(PAPER, overrides={'fdi_attacker.attack.start': 2.0})
    cols = simulate(exp, duration=4.0).columns
    metrics = write_run_dir(tmp_path / 'run', exp, cols)
    expected = detection_metrics(detect(cols, exp), cols, exp)
    written = json.loads((tmp_path / 'run' / 'metrics.json').read_text(encoding='utf-8'))
    for key, value in expected.items():
        assert key in written and key in metrics
        assert (written[key] is None) if math.isnan(value) else written[key] == value, key
    # the paper's attack through the model residual, opening at 2 s: seen after 18 steps
    # (measured; sigma = Psi(e) W is small while e is)
    assert exp.dt <= written['chi2_delay'] <= 0.05 and written['chi2_missed'] == 0.0
    assert written['chi2_false_alarms'] == 0.0
    report = (tmp_path / 'run' / 'report.md').read_text(encoding='utf-8')
    assert '## Detection' in report and '| `cusum` |' in report
    assert '(figures/fig7_detection.png)' in report
    assert (tmp_path / 'run' / 'figures' / 'fig7_detection.png').stat().st_size > 10_000


def test_sweep_calibrates_and_writes_the_roc(tmp_path: Path) -> None:
    out = tmp_path / 'sw'
    p = _cartpend('sweep', str(PAPER), '--vary', 'seed=lin(0, 5, 6)', '--vary',
                  'fdi_attacker.attack.type=[bias, none]', *NOISE, '--set',
                  'fdi_attacker.attack.magnitude=5.0', '--set', 'fdi_attacker.attack.start=2.0',
                  '--duration', '4', '--detection', '--attack-free', '--calibrate', '1800',
                  '--out', str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    with (out / 'samples.csv').open(encoding='utf-8') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12
    for key in DETECTION_METRICS:
        assert key in rows[0]
    bias = [r for r in rows if r['fdi_attacker.attack.type'] == 'bias']
    # 5 N through the model residual: Gamma sigma adds about 6.5 to z per step (the velocity
    # noise of 2e-4 normalizes it), so the window sum (about 200 attack-free) crosses 310 in
    # about 17 steps, and the CUSUM (drift 8) gains 2.5 per step to 50 in about 20; measured
    # 11-21 steps for both. The bound: 50 steps.
    assert all(float(r['chi2_missed']) == 0.0 == float(r['cusum_missed']) for r in bias)
    assert all(float(r['chi2_delay']) <= 0.05 and float(r['cusum_delay']) <= 0.05
               for r in bias)
    doc = json.loads((out / 'detection.json').read_text(encoding='utf-8'))
    # negatives: the 6 attack-free samples and the 6 twins of the attacked ones, 4 s each
    assert doc['negatives'] == 12 and doc['positives'] == {'bias': 6}
    assert doc['negative_hours'] == pytest.approx(12 * 4.0 / 3600.0)
    cal = doc['calibration']
    assert set(cal) == set(TESTS)
    for test in TESTS:
        c = cal[test]
        if c['threshold'] is not None:
            assert c['rate'] <= 1800.0 and c['rate_lo'] <= c['rate'] <= c['rate_hi']
    with (out / 'roc.csv').open(encoding='utf-8') as f:
        roc = list(csv.DictReader(f))
    assert list(roc[0]) == list(ROC_COLUMNS)
    assert len(roc) == sum(g.size for g in GRIDS.values())  # one attack class
    chi2 = [r for r in roc if r['test'] == 'chi2']
    det = np.array([float(r['detection_rate']) for r in chi2])
    assert np.all(np.diff(det) <= 0.0) and det[0] == 1.0
    summary = (out / 'summary.md').read_text(encoding='utf-8')
    assert '## Detection' in summary and 'attack_detector.chi2_threshold=' in summary


def test_sweep_calibrate_without_attack_free_runs_is_refused_before_any_work(
        tmp_path: Path) -> None:
    out = tmp_path / 'sw'
    p = _cartpend('sweep', str(PAPER), '--vary', 'seed=lin(0, 1, 2)', '--duration', '1',
                  '--calibrate', '10', '--out', str(out), cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.count('\n') == 1 and 'no attack-free run' in p.stderr
    assert not out.exists()
    p = _cartpend('sweep', str(PAPER), '--vary', 'seed=lin(0, 1, 2)', '--calibrate', '0',
                  '--out', str(out), cwd=tmp_path)
    assert p.returncode == 2 and '--calibrate' in p.stderr and not out.exists()


def test_the_covert_attack_is_invisible_to_the_residual_tests() -> None:
    """The defender reads what the controller receives (x_ctrl): under the covert attack on the
    linear plant that is the attack-free run's, so every statistic and alarm is too, while the
    same bias without the correction is seen at once."""
    from cartpend_ros.core.loop import simulate_batch
    from cartpend_ros.sweep.detection import attack_label, detect_sample

    base = {'plant.sensor_noise': [2e-6, 2e-6, 2e-4, 2e-4], 'plant.disturbance.type': 'noise',
            'plant.disturbance.amplitude': 0.02, 'fdi_attacker.attack.type': 'bias',
            'fdi_attacker.attack.magnitude': 5.0, 'fdi_attacker.attack.start': 2.0}
    exps = [load_experiment(PAPER, overrides={**base, **extra}) for extra in (
        {'fdi_attacker.sensor_attack.type': 'covert'}, {},
        {'fdi_attacker.attack.type': 'none'})]
    covert, plain, free = (r.columns for r in simulate_batch(exps, duration=4.0))
    assert attack_label(exps[0]) == 'bias + covert'
    d_cov, d_free = detect(covert, exps[0]), detect(free, exps[2])
    # the true cart has drifted (measured 0.17 m in 2 s), what the controller and the defender
    # receive has not (measured 3.7e-15 m)
    assert float(np.max(np.abs(covert['x'] - free['x']))) > 0.1
    assert float(np.max(np.abs(covert['x_ctrl'] - free['x_ctrl']))) < 1e-9
    for test in TESTS:
        a, b = getattr(d_cov, test), getattr(d_free, test)
        assert float(np.max(np.abs(a - b))) <= 1e-6 * float(np.max(np.abs(b)))
        assert np.array_equal(d_cov.alarms[test], d_free.alarms[test])
    m_cov, _ = detect_sample(covert, exps[0])
    m_plain, _ = detect_sample(plain, exps[1])
    assert m_cov['chi2_missed'] == m_cov['cusum_missed'] == 1.0
    assert m_plain['chi2_missed'] == 0.0 and m_plain['chi2_delay'] <= 0.05
