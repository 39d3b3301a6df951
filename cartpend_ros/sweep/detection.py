"""``cartpend sweep --detection`` and ``--calibrate RATE``: the detector over every sample, the
ROC curves and delay distributions per attack class, and thresholds for a false-alarm rate.

Per sample (in :func:`~cartpend_ros.sweep.backends.run_chunk`, beside the streamed metrics):
the chunk records the detector's columns (:data:`DETECTION_RECORD`: the kernel runs the
detector of the sample's ``attack_detector`` section at every step, the same per-step function
as the ``attack_detector`` node) and keeps only

- the detection metrics at the configured thresholds
  (:data:`~cartpend_ros.analysis.detection.DETECTION_METRICS`: first alarm, delay, missed,
  false alarms and their rate), which join the sample's row of samples.csv and statistics;
- the run reduced on the threshold grids (:class:`~cartpend_ros.analysis.roc.RunDetection`),
  a few kB, from which the curves come.

Negatives are the attack-free runs: the ``--attack-free`` twins, and samples whose attack
type is ``none``. Positives are the samples whose attack window opens, labelled by their
attack type. The outputs (:func:`write_detection`): ``roc.csv``
(:data:`~cartpend_ros.analysis.roc.ROC_COLUMNS`, one row per test, attack class and grid
threshold), ``detection.json`` (the negatives, the positives per class, the calibration),
``figures/roc.png`` and ``figures/detection_delay.png``, and a section of summary.md.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cartpend_ros.analysis.detection import detector_config
from cartpend_ros.analysis.roc import (
    ROC_COLUMNS,
    Calibration,
    RunDetection,
    calibrate,
    roc_rows,
    run_detection,
)
from cartpend_ros.core.columns import DETECTOR_COLUMNS
from cartpend_ros.core.detection import TESTS

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment
    from cartpend_ros.sweep.backends import SampleResult


DETECTION_RECORD: tuple[str, ...] = (*DETECTOR_COLUMNS, 'attack_active')
"""The run-table columns a sweep with ``--detection`` records: the detector's (computed in
the kernel, :func:`~cartpend_ros.core.loop.simulate_batch`) and ``attack_active`` (the
window)."""


def detect_sample(columns: Mapping[str, np.ndarray], exp: Experiment
                  ) -> tuple[dict[str, float], RunDetection]:
    """The detection metrics of one run at its configured thresholds, and the run reduced on
    the grids (labelled with its attack type)."""
    from cartpend_ros.analysis.detection import attack_window, detection_metrics
    from cartpend_ros.core.detection import recorded_detection

    d = recorded_detection(columns, exp)  # the detector's columns, computed in the kernel
    n = int(d.z.size)
    window = attack_window(columns, exp, n)
    stats = {t: getattr(d, t) for t in TESTS}
    return (detection_metrics(d, columns, exp),
            run_detection(stats, window, float(exp.dt), attack_label(exp)))


def _sensor_type(exp: Experiment) -> str:
    sensor = getattr(exp.fdi_attacker, 'sensor_attack', None)
    return 'none' if sensor is None else str(sensor.type)


def attack_label(exp: Experiment) -> str:
    """The attack class of a run: the actuator attack's type, ``+ sensor <type>`` when the
    measurements are attacked too (``bias + covert``)."""
    sensor = _sensor_type(exp)
    att = exp.fdi_attacker.attack.type
    if sensor == 'none':
        return att
    return f'{att} + {sensor}' if sensor == 'covert' else f'{att} + sensor {sensor}'


def attack_free_run(exp: Experiment) -> bool:
    """Neither the actuator nor the measurements attacked."""
    return exp.fdi_attacker.attack.type == 'none' and _sensor_type(exp) == 'none'


def write_detection(outdir: Path, exps: Sequence[Experiment], results: Sequence[SampleResult],
                    twins: Sequence[SampleResult] = (), *, calibrate_rate: float | None = None,
                    figures: bool = True) -> dict[str, Any]:
    """roc.csv, detection.json and the figures (module docstring); returns detection.json's
    document (``summary`` lines for summary.md under ``markdown``)."""
    # one negative per sample: the sample itself when it has no attack (its twin would be the
    # same run), else its attack-free twin when there is one
    pairs = zip(exps, results, [*twins] if twins else [None] * len(results), strict=True)
    negatives = [n.detection for e, r, tw in pairs
                 if (n := r if attack_free_run(e) else tw) is not None
                 and n.detection is not None and not n.failed]
    positives: dict[str, list[RunDetection]] = {}
    for r in results:
        if r.detection is not None and not r.failed and r.detection.has_window:
            positives.setdefault(r.detection.label, []).append(r.detection)
    rows: list[dict[str, object]] = []
    for label, pos in positives.items():
        rows += roc_rows(negatives, pos, label)
    if not positives and negatives:
        rows += roc_rows(negatives, [], '')
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(ROC_COLUMNS), lineterminator='\n')
    w.writeheader()
    for row in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    (outdir / 'roc.csv').write_text(buf.getvalue(), encoding='utf-8')
    cal: dict[str, Calibration] = {}
    if calibrate_rate is not None:
        cal = calibrate(negatives, calibrate_rate)
    configured = _configured(exps)
    doc: dict[str, Any] = {
        'negatives': len(negatives),
        'negative_hours': float(sum(n.hours for n in negatives)),
        'positives': {k: len(v) for k, v in positives.items()},
        'configured_thresholds': configured,
        'at_configured': _at_configured(rows, configured),
        'calibration': {t: c.as_dict() for t, c in cal.items()} or None,
        'roc': 'roc.csv',
    }
    figs: list[Path] = []
    if figures and rows and negatives:  # without negatives there is no false-alarm axis
        from cartpend_ros.analysis.roc_plots import delay_figure, roc_figure

        figs.append(roc_figure(rows, outdir / 'figures' / 'roc.png', configured,
                               calibrated={t: c.threshold for t, c in cal.items()}))
        if positives:
            figs.append(delay_figure(rows, outdir / 'figures' / 'detection_delay.png',
                                     configured))
    doc['figures'] = [f.relative_to(outdir).as_posix() for f in figs]
    doc['markdown'] = summary_lines(doc, cal)
    text = json.dumps(clean({k: v for k, v in doc.items() if k != 'markdown'}), indent=2,
                      allow_nan=False, default=_scalar)
    (outdir / 'detection.json').write_text(text + '\n', encoding='utf-8')
    return doc


_THRESHOLD_FIELD = {'chi2': 'chi2_threshold', 'cusum': 'cusum_threshold',
                    'sigma_hat': 'sigma_threshold'}


def _configured(exps: Sequence[Experiment]) -> dict[str, float | None]:
    """Each test's threshold when every sample has the same one, else None."""
    out: dict[str, float | None] = {}
    cfgs = [detector_config(e) for e in exps[:1000]]
    for test, name in _THRESHOLD_FIELD.items():
        values = {float(getattr(c, name)) for c in cfgs}
        out[test] = values.pop() if len(values) == 1 else None
    return out


def _at_configured(rows: Sequence[Mapping[str, object]], configured: Mapping[str, float | None]
                   ) -> list[dict[str, object]]:
    """The ROC rows nearest each test's configured threshold, per attack class."""
    out: list[dict[str, object]] = []
    for test, h in configured.items():
        if h is None:
            continue
        mine = [r for r in rows if r['test'] == test]
        for label in dict.fromkeys(str(r['label']) for r in mine):
            cand = [r for r in mine if r['label'] == label]
            best = min(cand, key=lambda r: abs(math.log(float(r['threshold'])  # type: ignore
                                                        / h)))
            out.append(dict(best))
    return out


def summary_lines(doc: Mapping[str, Any], cal: Mapping[str, Calibration]) -> list[str]:
    """summary.md's detection section."""
    from cartpend_ros.analysis.report import fmt

    pos = ', '.join(f'{k} {v}' for k, v in doc['positives'].items()) or 'none'
    lines = ['', '## Detection', '',
             f'Negatives (attack-free runs): {doc["negatives"]} '
             f'({fmt(doc["negative_hours"])} h); positives per attack class: {pos}. '
             'roc.csv has every test, class and grid threshold (40 per decade); '
             'detection.json the numbers below.', '']
    if not doc['negatives']:
        lines += ['No attack-free run: no false-alarm rates and no ROC (add --attack-free, or '
                  'samples with fdi_attacker.attack.type=none).', '']
    if doc['at_configured']:
        lines += ['At the configured thresholds (the grid value nearest; rates per hour, '
                  'delays in s, 95 % intervals):', '',
                  '| test | class | threshold | false alarms / h | detected | median delay '
                  '| p90 delay |', '|---|---|---:|---|---|---:|---:|']
        for r in doc['at_configured']:
            lines.append(
                f'| `{r["test"]}` | {r["label"] or "—"} | {fmt(float(r["threshold"]))} | '
                f'{fmt(float(r["false_rate"]))} [{fmt(float(r["false_rate_lo"]))}, '
                f'{fmt(float(r["false_rate_hi"]))}] | {fmt(float(r["detection_rate"]))} '
                f'[{fmt(float(r["detection_rate_lo"]))}, '
                f'{fmt(float(r["detection_rate_hi"]))}] | {fmt(float(r["delay_median"]))} | '
                f'{fmt(float(r["delay_p90"]))} |')
    if cal:
        target = next(iter(cal.values())).target
        lines += ['', f'Calibrated for {fmt(target)} false alarms per hour (the smallest grid '
                  'threshold from which the rate stays at or below it; conservative: its 95 % '
                  'upper bound does):', '',
                  '| test | threshold | rate / h [95 %] | conservative | set it with |',
                  '|---|---:|---|---:|---|']
        for t, c in cal.items():
            lines.append(f'| `{t}` | {fmt(c.threshold)} | {fmt(c.rate)} [{fmt(c.rate_lo)}, '
                         f'{fmt(c.rate_hi)}] | {fmt(c.conservative)} | '
                         f'`--set attack_detector.{_THRESHOLD_FIELD[t]}={c.threshold:.6g}` |')
    for f in doc.get('figures', []):
        lines += ['', f'![{Path(f).stem}]({f})']
    return lines


def _scalar(o: object) -> object:
    return o.item() if isinstance(o, np.generic) else str(o)


def clean(obj: Any) -> Any:
    """``obj`` with non-finite floats as None (JSON)."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    return obj
