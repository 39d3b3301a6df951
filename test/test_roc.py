"""Detection over many runs (issue 15 item 5): the threshold grid's reduction of a run against
the per-run detection metrics, the intervals against known values, and the calibration of a
threshold for a false-alarm rate held out of sample. Fast, without ROS.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from cartpend_ros.analysis.detection import attack_window, detection_metrics
from cartpend_ros.analysis.roc import (
    GRIDS,
    RunDetection,
    calibrate,
    first_exceedance,
    onset_counts,
    poisson_interval,
    rate_at,
    rate_interval,
    roc_rows,
    run_detection,
    wilson_interval,
)
from cartpend_ros.core.detection import TESTS, detect
from cartpend_ros.core.errors import InputError
from cartpend_ros.experiment import load_experiment

F64 = NDArray[np.float64]
PAPER = Path(__file__).resolve().parents[1] / 'config' / 'paper.yaml'

# encoder-like measurement noise, and the disturbance as seeded noise: the attack-free
# residual is then noise, and a threshold meets false alarms
NOISY = {'plant.sensor_noise': [2e-5, 2e-5, 2e-3, 2e-3],
         'plant.disturbance.type': 'noise', 'plant.disturbance.amplitude': 0.02}


def _stats(d: object) -> dict[str, F64]:
    return {t: getattr(d, t) for t in TESTS}


def test_onset_counts_and_first_exceedance_by_hand() -> None:
    s = np.array([0.0, 2.0, 1.0, 3.0, math.nan, 5.0, 0.0])
    grid = np.array([-1.0, 0.5, 1.5, 2.5, 4.0, 5.0])
    # alarmed rows (s > h; NaN never): h = -1: all but row 4 -> onsets rows 0, 5
    # h = 0.5: rows 1,2,3,5 -> 1, 5;  h = 1.5: rows 1,3,5 -> 3 onsets;  h = 2.5: rows 3, 5
    # h = 4: row 5;  h = 5: none
    assert onset_counts(s, grid).tolist() == [2, 2, 3, 2, 1, 0]
    assert first_exceedance(s, grid).tolist() == [0, 1, 1, 3, 5, -1]
    assert first_exceedance(np.empty(0), grid).tolist() == [-1] * 6


def test_intervals_equal_known_values() -> None:
    assert poisson_interval(0) == pytest.approx((0.0, 3.688879), rel=1e-6)
    assert poisson_interval(10) == pytest.approx((4.795389, 18.390356), rel=1e-6)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.277533), rel=1e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.236593, 0.763407), rel=1e-5)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    # alarms clustered in one run of ten: the run-level interval is wider than Poisson's
    counts = np.array([20.0] + [0.0] * 9)
    rate, lo, hi = rate_interval(counts, np.ones(10))
    assert rate == 2.0
    assert hi > poisson_interval(20)[1] / 10.0
    assert lo == 0.0


@pytest.fixture(scope='module')
def bias_run() -> tuple[object, dict[str, F64], object]:
    from cartpend_ros.core.loop import simulate

    exp = load_experiment(PAPER, overrides={
        **NOISY, 'fdi_attacker.attack.type': 'bias', 'fdi_attacker.attack.magnitude': 0.05,
        'fdi_attacker.attack.start': 3.0})
    cols = simulate(exp, duration=6.0).columns
    return exp, cols, detect(cols, exp)


def test_the_grid_reduction_equals_the_detection_metrics_at_each_threshold(
        bias_run: tuple[object, dict[str, F64], object]) -> None:
    exp, cols, d = bias_run
    window = attack_window(cols, exp, len(cols['t']))  # type: ignore[arg-type]
    assert window is not None
    r = run_detection(_stats(d), window, float(exp.dt))  # type: ignore[attr-defined]
    assert r.hours == pytest.approx(3.0 / 3600.0)
    checked = 0
    for test in TESTS:
        s = np.abs(getattr(d, test)) if test == 'sigma_hat' else getattr(d, test)
        lo, hi = np.nanquantile(s, 0.05), np.nanmax(s)
        for j in np.flatnonzero((GRIDS[test] > lo) & (GRIDS[test] < hi))[::7]:
            h = GRIDS[test][j]
            alarms = dict(d.alarms)  # type: ignore[attr-defined]
            alarms[test] = s > h
            m = detection_metrics(dataclasses.replace(d, alarms=alarms), cols, exp)  # type: ignore
            assert r.false_alarms[test][j] == m[f'{test}_false_alarms']
            if m[f'{test}_missed'] == 1.0:
                assert r.delay_steps[test][j] == -1
            else:
                assert r.delay_steps[test][j] * exp.dt == pytest.approx(  # type: ignore
                    m[f'{test}_delay'], abs=1e-12)
            checked += 1
    assert checked > 30


def _negatives(seeds: range, duration: float = 8.0) -> list[RunDetection]:
    from cartpend_ros.core.loop import simulate_batch

    exps = [load_experiment(PAPER, overrides={**NOISY, 'seed': s,
                                             'fdi_attacker.attack.type': 'none'})
            for s in seeds]
    out = []
    for exp, res in zip(exps, simulate_batch(exps, duration=duration), strict=True):
        out.append(run_detection(_stats(detect(res.columns, exp)), None, float(exp.dt)))
    return out


def test_a_calibrated_threshold_holds_its_false_alarm_rate_out_of_sample() -> None:
    target = 900.0  # per hour: 2 false alarms per 8 s run
    cal = calibrate(_negatives(range(0, 16)), target)
    fresh = _negatives(range(100, 116))
    for test in ('chi2', 'cusum'):
        c = cal[test]
        assert math.isfinite(c.threshold) and c.rate <= target
        assert c.rate_lo <= c.rate <= c.rate_hi
        assert c.false_alarms > 0  # the noise does meet the threshold: a real calibration
        rate, _, _ = rate_at(fresh, test, c.threshold)
        # the rate on 16 runs with other seeds lies in the calibration's 95 % interval
        assert c.rate_lo <= rate <= c.rate_hi, (test, c, rate)


def test_roc_is_monotone_and_complete(bias_run: tuple[object, dict[str, F64], object]
                                      ) -> None:
    exp, cols, d = bias_run
    window = attack_window(cols, exp, len(cols['t']))  # type: ignore[arg-type]
    pos = [run_detection(_stats(d), window, float(exp.dt))]  # type: ignore[attr-defined]
    neg = _negatives(range(3), duration=4.0)
    rows = roc_rows(neg, pos, 'bias')
    assert len(rows) == sum(g.size for g in GRIDS.values())
    for test in TESTS:
        mine = [r for r in rows if r['test'] == test]
        det = np.array([r['detection_rate'] for r in mine], dtype=float)
        assert np.all(np.diff(det) <= 0.0)  # a higher threshold never detects more
        assert det[0] == 1.0 and det[-1] == 0.0
        assert mine[-1]['false_rate'] == 0.0


def test_calibration_without_negatives_is_an_input_error() -> None:
    with pytest.raises(InputError, match='attack-free runs'):
        calibrate([], 1.0)
