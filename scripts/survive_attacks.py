#!/usr/bin/env python3
"""The controller options of issue 14 under long attacks, with the designed gains (README,
"Surviving saturation and long attacks").

    python scripts/survive_attacks.py [--out docs/survive_attacks.md] [--duration 60]

Runs config/designed.yaml offline (the compiled core; the graph gives the same numbers) under
``dos`` (hold and zero) and ``replay`` (shift 5 s) active from 20 s to 30 s, with the paper's
law and with each option alone and together: the actuator's force limit on the plant
(``plant.force_limit``), the controller told of it (``ismc_controller.force_limit``:
saturated command and anti-windup of the integral of (26)), W_hat's projection
(``w_bound``) and leakage (``w_leakage``), and delta_r_hat's bound (``delta_r_max``, with the
adaptive switching it bounds). Prints and writes a Markdown table: peak applied force, the peak
of ||W_hat||, and the tracking error from the attack's start to the end of the run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cartpend_ros.core.loop import simulate_batch
from cartpend_ros.experiment import load_experiment

REPO = Path(__file__).resolve().parents[1]
F_MAX = 50.0  # N: the actuator's force limit of the study
ATTACKS: list[tuple[str, dict[str, object]]] = [
    ('dos (hold)', {'fdi_attacker.attack.type': 'dos', 'fdi_attacker.attack.dos_mode': 'hold'}),
    ('dos (zero)', {'fdi_attacker.attack.type': 'dos', 'fdi_attacker.attack.dos_mode': 'zero'}),
    ('replay (5 s)', {'fdi_attacker.attack.type': 'replay', 'fdi_attacker.attack.shift': 5.0}),
    ('resonant 5 N', {'fdi_attacker.attack.type': 'resonant',
                      'fdi_attacker.attack.magnitude': 5.0}),
    ('worst case 5 N', {'fdi_attacker.attack.type': 'worst_case',
                        'fdi_attacker.attack.magnitude': 5.0}),
]
WINDOW: dict[str, object] = {'fdi_attacker.attack.start': 20.0, 'fdi_attacker.attack.stop': 30.0}
LIMIT: dict[str, object] = {'plant.force_limit': F_MAX}
AW = {**LIMIT, 'ismc_controller.force_limit': F_MAX}
PROJ: dict[str, object] = {'ismc_controller.w_bound': 2.0}
LEAK: dict[str, object] = {'ismc_controller.w_leakage': 0.05}
ADAPT: dict[str, object] = {'ismc_controller.switching': 'adaptive', 'ismc_controller.r': 5.0}
OPTIONS: list[tuple[str, dict[str, object]]] = [
    ('paper law', {}),
    (f'force limit {F_MAX:g} N (plant only)', LIMIT),
    ('+ anti-windup (controller knows the limit)', AW),
    ('projection ‖Ŵ‖ ≤ 2 N', PROJ),
    ('leakage σ = 0.05 /s', LEAK),
    ('limit + anti-windup + projection + leakage', {**AW, **PROJ, **LEAK}),
    ('adaptive switching (36)-(37), r = 5', ADAPT),
    ('adaptive switching, δ̂_r ≤ 5 N', {**ADAPT, 'ismc_controller.delta_r_max': 5.0}),
]


def row_metrics(cols: dict[str, np.ndarray], start: float) -> dict[str, float]:
    t = cols['t']
    after = t >= start
    w = np.sqrt(sum(cols[c] ** 2 for c in cols if c.startswith('w_hat_')))
    ex = cols['x'] - cols['x_ref']
    eth = cols['theta'] - cols['theta_ref']
    return {'peak_force': float(np.max(np.abs(cols['effort_applied']))),
            'peak_cmd': float(np.max(np.abs(cols['effort_cmd']))),
            'peak_w': float(np.max(w)),
            'peak_dr': float(np.max(cols['delta_r_hat'])),
            'rms_ex': float(np.sqrt(np.mean(ex[after] ** 2))),
            'max_ex': float(np.max(np.abs(ex[after]))),
            'rms_eth': float(np.sqrt(np.mean(eth[after] ** 2))),
            'sat': float(np.mean(cols['saturated']))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--out', default=str(REPO / 'docs' / 'survive_attacks.md'))
    ap.add_argument('--duration', type=float, default=60.0)
    args = ap.parse_args()
    base = REPO / 'config' / 'designed.yaml'
    exps, labels = [], []
    for a_name, a in ATTACKS:
        for o_name, o in OPTIONS:
            exps.append(load_experiment(base, {**a, **WINDOW, **o,
                                               'duration': args.duration}))
            labels.append((a_name, o_name))
    results = simulate_batch(exps)
    lines = ['| attack (20-30 s) | controller / actuator | peak applied force (N) | '
             'peak \\|τ_cmd\\| (N) | peak ‖Ŵ‖ (N) | peak δ̂_r (N) | RMS e_x from 20 s (m) | '
             'max \\|e_x\\| from 20 s (m) | RMS e_θ from 20 s (rad) | saturated steps |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for (a_name, o_name), res in zip(labels, results, strict=True):
        if res.failed:
            lines.append(f'| {a_name} | {o_name} | diverged: {res.message} | | | | | | | |')
            continue
        m = row_metrics(res.columns, 20.0)
        lines.append(f"| {a_name} | {o_name} | {m['peak_force']:.4g} | {m['peak_cmd']:.4g} | "
                     f"{m['peak_w']:.3g} | {m['peak_dr']:.3g} | {m['rms_ex']:.3g} | "
                     f"{m['max_ex']:.3g} | {m['rms_eth']:.3g} | {100 * m['sat']:.1f} % |")
    table = '\n'.join(lines) + '\n'
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text('# Surviving saturation and long attacks\n\n'
                   'Generated by `python scripts/survive_attacks.py` (config/designed.yaml, '
                   f'{args.duration:g} s, attacks active 20-30 s, force limit {F_MAX:g} N '
                   'where set).\n\n' + table, encoding='utf-8')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
