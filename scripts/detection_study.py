#!/usr/bin/env python3
"""The detection study behind the README's "Attack detection" section (issue 15): ROC curves,
thresholds calibrated for a false-alarm rate, detection delays per attack class, and a
held-out check of the calibration. Every number from ``cartpend sweep --detection``.

    python scripts/detection_study.py [--out docs] [--runs N] [--duration S]

Setting: config/paper.yaml with measurement noise on every channel (``plant.sensor_noise``
below, seeded per run) and the disturbance as seeded Gaussian noise; each run lasts
``--duration`` s and its attack opens at half of it. One sweep crosses the attack classes
(``none`` gives the negatives) with ``--runs`` seeds (each seed its own noise); its
``--calibrate`` picks each test's threshold for :data:`TARGET` false alarms per hour on the
attack-free runs. A second sweep, attack-free with other seeds, checks that the calibrated
thresholds keep their rate out of sample. Outputs: ``<out>/detection.md`` (README block
``detection``), ``<out>/detection/{roc.csv, detection.json, heldout.json}``,
``<out>/figures/detection_roc.png`` and ``detection_delay.png``. Seeded: rerunning gives the
same numbers.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

NOISE = (2.0e-6, 2.0e-6, 2.0e-4, 2.0e-4)  # m, rad, m/s, rad/s
DISTURBANCE = 0.02  # N, std of the seeded disturbance noise
TARGET = 10.0  # false alarms per hour
MAGNITUDE = 5.0  # bias N, ramp N/s, resonant amplitude N, stealthy final bias N
CLASSES = ('none', 'bias', 'ramp', 'resonant', 'stealthy', 'nn', 'worst_case', 'covert')
"""Attack classes in the order of the tables (those the installed attacker knows)."""
HELDOUT_SEED0 = 100_000


def _classes() -> list[str]:
    from cartpend_ros.core.params import ATTACK_TYPES

    return [c for c in CLASSES if c in ATTACK_TYPES]


def _f(v: object) -> float:
    return float(v)  # type: ignore[arg-type]


def _fmt(v: object, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    if isinstance(v, float):
        return '0' if abs(v) < 1e-12 else f'{v:.{digits}g}'
    return str(v)


def base_args(duration: float) -> list[str]:
    noise = ', '.join(f'{v:.1e}' for v in NOISE)
    return ['--set', f'plant.sensor_noise=[{noise}]', '--set', 'plant.disturbance.type=noise',
            '--set', f'plant.disturbance.amplitude={DISTURBANCE}', '--set',
            f'fdi_attacker.attack.magnitude={MAGNITUDE}', '--set',
            f'fdi_attacker.attack.start={duration / 2:.1f}', '--duration', f'{duration:g}']


def sweep(args: list[str], out: Path) -> tuple[list[str], float]:
    cmd = [sys.executable, '-m', 'cartpend_ros.cli', 'sweep', 'config/paper.yaml', *args,
           '--out', str(out)]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=REPO, check=True)
    return cmd, time.perf_counter() - t0


def shown(cmd: list[str]) -> str:
    parts = ['cartpend sweep config/paper.yaml']
    args = cmd[cmd.index('config/paper.yaml') + 1:cmd.index('--out')]
    i = 0
    while i < len(args):
        a = args[i]
        if a.startswith('--') and i + 1 < len(args) and not args[i + 1].startswith('--'):
            parts.append(f"{a} '{args[i + 1]}'" if any(c in args[i + 1] for c in ' [(,')
                         else f'{a} {args[i + 1]}')
            i += 2
        else:
            parts.append(a)
            i += 1
    return ' \\\n    '.join(parts)


def nearest(rows: list[dict[str, object]], test: str, label: str, h: float
            ) -> dict[str, object]:
    mine = [r for r in rows if r['test'] == test and r['label'] == label]
    return min(mine, key=lambda r: abs(math.log(float(r['threshold']) / h)))  # type: ignore


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--out', default=str(REPO / 'docs'))
    p.add_argument('--runs', type=int, default=100, help='seeds per attack class')
    p.add_argument('--duration', type=float, default=30.0)
    a = p.parse_args()
    out = Path(a.out)
    classes = _classes()
    with tempfile.TemporaryDirectory() as tmp:
        roc_dir, held_dir = Path(tmp) / 'roc', Path(tmp) / 'heldout'
        cmd, wall = sweep(['--vary', f'fdi_attacker.attack.type=[{", ".join(classes)}]',
                           '--vary', f'seed=lin(0, {a.runs - 1}, {a.runs})',
                           *base_args(a.duration), '--detection', '--calibrate', f'{TARGET:g}',
                           '--no-lambda'], roc_dir)
        doc = json.loads((roc_dir / 'detection.json').read_text())
        cal = doc['calibration']
        held_cmd, held_wall = sweep(
            ['--vary', f'seed=lin({HELDOUT_SEED0}, {HELDOUT_SEED0 + a.runs - 1}, {a.runs})',
             *base_args(a.duration), '--set', 'fdi_attacker.attack.type=none', '--detection',
             '--no-lambda'], held_dir)
        held = _heldout(held_dir, cal)
        (out / 'detection').mkdir(parents=True, exist_ok=True)
        (out / 'figures').mkdir(parents=True, exist_ok=True)
        shutil.copy(roc_dir / 'detection.json', out / 'detection' / 'detection.json')
        (out / 'detection' / 'heldout.json').write_text(json.dumps(held, indent=2) + '\n')
        with (roc_dir / 'roc.csv').open() as f:
            rows: list[dict[str, object]] = list(csv.DictReader(f))
    t0 = time.perf_counter()
    covert = covert_rows(a) if _has_covert() else []
    rows += covert
    if covert:
        classes = [*classes, COVERT_LABEL]
    wall += time.perf_counter() - t0
    _write_rows(out / 'detection' / 'roc.csv', rows)
    from cartpend_ros.analysis.roc_plots import delay_figure, roc_figure

    calibrated = {t: c['threshold'] for t, c in cal.items()}
    roc_figure(rows, out / 'figures' / 'detection_roc.png', None,
               calibrated=calibrated)
    delay_figure(rows, out / 'figures' / 'detection_delay.png', None)
    text = render(rows, doc, held, classes, a, cmd, held_cmd, wall + held_wall)
    (out / 'detection.md').write_text(text)
    print(f'wrote {out / "detection.md"} ({wall + held_wall:.0f} s)', file=sys.stderr)
    return 0


COVERT_LABEL = 'bias + covert'


def _has_covert() -> bool:
    try:
        from cartpend_ros.core.params import SENSOR_ATTACK_TYPES  # type: ignore[attr-defined]
    except ImportError:
        return False
    return 'covert' in SENSOR_ATTACK_TYPES


def covert_rows(a: argparse.Namespace) -> list[dict[str, object]]:
    """The covert attack (a bias of MAGNITUDE N on the actuator, the nominal model's response
    to it subtracted from the measurements) against the same attack-free runs as the sweep
    (seeds 0 ... runs-1, the same setting), through the sweep's own chunks."""
    from cartpend_ros.analysis.roc import roc_rows
    from cartpend_ros.experiment import load_experiment
    from cartpend_ros.sweep.backends import run_samples

    base = {'plant.sensor_noise': list(NOISE), 'plant.disturbance.type': 'noise',
            'plant.disturbance.amplitude': DISTURBANCE,
            'fdi_attacker.attack.magnitude': MAGNITUDE,
            'fdi_attacker.attack.start': a.duration / 2, 'duration': a.duration}
    free = [load_experiment(REPO / 'config' / 'paper.yaml',
                            overrides={**base, 'seed': s, 'fdi_attacker.attack.type': 'none'})
            for s in range(a.runs)]
    cov = [load_experiment(REPO / 'config' / 'paper.yaml',
                           overrides={**base, 'seed': s, 'fdi_attacker.attack.type': 'bias',
                                      'fdi_attacker.sensor_attack.type': 'covert'})
           for s in range(a.runs)]
    neg, _ = run_samples(list(enumerate(free)), with_lambda=False, detection=True)
    pos, _ = run_samples(list(enumerate(cov)), with_lambda=False, detection=True)
    return roc_rows([r.detection for r in neg if r.detection is not None],
                    [r.detection for r in pos if r.detection is not None], COVERT_LABEL)


def _write_rows(path: Path, rows: list[dict[str, object]]) -> None:
    from cartpend_ros.analysis.roc import ROC_COLUMNS

    with path.open('w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(ROC_COLUMNS), lineterminator='\n')
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def _heldout(held_dir: Path, cal: dict[str, dict[str, object]]) -> dict[str, object]:
    """The false-alarm rate of the calibrated thresholds on the held-out attack-free runs."""
    from cartpend_ros.analysis.roc import GRIDS

    with (held_dir / 'roc.csv').open() as f:
        rows = list(csv.DictReader(f))
    out: dict[str, object] = {}
    for test, c in cal.items():
        h = c.get('threshold')
        if h is None:
            out[test] = None
            continue
        mine = [r for r in rows if r['test'] == test]
        j = min(range(len(mine)), key=lambda i: abs(math.log(float(mine[i]['threshold'])
                                                             / float(h))))  # type: ignore
        assert abs(float(mine[j]['threshold']) / float(h) - 1.0) < 1e-9, GRIDS[test][j]  # type: ignore
        r = mine[j]
        rate = float(r['false_rate'])
        out[test] = {'threshold': h, 'rate': rate, 'false_alarms': int(r['false_alarms']),
                     'hours': float(r['hours']),
                     'inside_calibration_interval': bool(
                         float(c['rate_lo']) <= rate <= float(c['rate_hi']))}  # type: ignore
    return out


def render(rows: list[dict[str, object]], doc: dict[str, object], held: dict[str, object],
           classes: list[str], a: argparse.Namespace, cmd: list[str], held_cmd: list[str],
           wall: float) -> str:
    cal: dict[str, dict[str, object]] = doc['calibration']  # type: ignore[assignment]
    attacked = [c for c in classes if c != 'none']
    lines = ['# Attack detection: ROC, delays, and what the defender cannot see', '',
             '| test | threshold for 10 false alarms/h | rate on the calibration runs [95 %] | '
             'rate on held-out runs | inside |', '|---|---:|---|---:|---|']
    for test, c in cal.items():
        h = held.get(test) or {}
        lines.append(f'| `{test}` | {_fmt(c["threshold"], 4)} | {_fmt(c["rate"])} '
                     f'[{_fmt(c["rate_lo"])}, {_fmt(c["rate_hi"])}] | '
                     f'{_fmt(h.get("rate"))} ({h.get("false_alarms", "—")} in '  # type: ignore
                     f'{_fmt(h.get("hours"))} h) | '  # type: ignore
                     f'{"yes" if h.get("inside_calibration_interval") else "no"} |')  # type: ignore
    lines += ['', f'Detection at the calibrated thresholds, per attack class ({a.runs} runs '
              'each; rate with its 95 % Wilson interval; "by chance": the share a test alarms '
              'inside the window from false alarms alone, 1 - exp(-rate T_window); delays in s '
              'among the detected runs):',
              '', '| attack | test | detected | by chance | median delay | 90th pct | mean delay '
              '[95 %] |', '|---|---|---|---:|---:|---:|---|']
    window_h = a.duration / 2 / 3600.0
    for label in attacked:
        for test, c in cal.items():
            if c['threshold'] is None:
                continue
            r = nearest(rows, test, label, float(c['threshold']))  # type: ignore[arg-type]
            chance = 1.0 - math.exp(-float(c['rate']) * window_h)  # type: ignore[arg-type]
            lines.append(
                f'| {label} | `{test}` | {_fmt(_f(r["detection_rate"]))} '
                f'[{_fmt(_f(r["detection_rate_lo"]))}, '
                f'{_fmt(_f(r["detection_rate_hi"]))}] | {_fmt(chance, 2)} | '
                f'{_fmt(_f(r["delay_median"]))} | '
                f'{_fmt(_f(r["delay_p90"]))} | {_fmt(_f(r["delay_mean"]))} '
                f'[{_fmt(_f(r["delay_mean_lo"]))}, {_fmt(_f(r["delay_mean_hi"]))}] |')
    noise = ', '.join(f'{v:g}' for v in NOISE)
    lines += ['', f'Setting: config/paper.yaml, sensor noise std [{noise}] (m, rad, m/s, '
              f'rad/s), disturbance seeded noise of std {DISTURBANCE} N, runs of '
              f'{a.duration:g} s with the attack from {a.duration / 2:g} s, attack magnitude '
              f'{MAGNITUDE:g} (bias N, ramp N/s, resonant amplitude N, stealthy final bias N, '
              'worst-case bound N; nn: the paper\'s W). Negatives: the '
              f'{doc["negatives"]} attack-free runs ({_fmt(doc["negative_hours"])} h). '
              f'Thresholds on a grid of 40 per decade. Wall time {wall:.0f} s.', '',
              'Reproduce:', '', '    python scripts/detection_study.py', '',
              'which runs', '', *('    ' + ln for ln in shown(cmd).splitlines()), '',
              'and the held-out check', '', *('    ' + ln for ln in shown(held_cmd).splitlines()),
              '', '![ROC](figures/detection_roc.png)', '',
              '![delays](figures/detection_delay.png)', '']
    return '\n'.join(lines)


if __name__ == '__main__':
    raise SystemExit(main())
