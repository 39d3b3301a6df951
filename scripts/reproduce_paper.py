#!/usr/bin/env python3
"""Reproduce the paper's Section 4 and examine its claims (README, "Reproducing the paper").

    python scripts/reproduce_paper.py [--out docs] [--no-study]

Runs, offline through the compiled core (the same numbers as the graph in lockstep mode), the
paper experiment and the designed one (L = B+, LMI gain with decay 0.5) in the variants of the
comparison table, writes the figures of the paper preset and of the designed one (PNG at 300 dpi
and PDF) to ``<out>/figures/`` and the table to ``<out>/paper_study.md``; then the Monte-Carlo
study of ``scripts/study.py`` (``<out>/study.md``, ``<out>/study/``) unless ``--no-study``. About
a minute for the first part and 15 for the study here (most of it the first compile of the
core); it prints how long each part took.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from cartpend_ros.analysis.metrics import compute_metrics
from cartpend_ros.analysis.plots import FigureOptions, paper_figures
from cartpend_ros.analysis.rundir import attack_free_reference
from cartpend_ros.core.loop import simulate_batch
from cartpend_ros.experiment import load_experiment

REPO = Path(__file__).resolve().parents[1]
VARIANTS = [
    ('no attack', {'fdi_attacker.attack.type': 'none'}),
    ('attack, ISMC (paper)', {}),
    ('attack, ISMC without compensation', {'ismc_controller.compensation': False}),
    ('attack, state feedback only', {'ismc_controller.control': 'state_feedback'}),
    ('attack, LQR with integral action (baseline)', {'ismc_controller.control': 'lqr'}),
    ('attack, conventional SMC (baseline)', {'ismc_controller.control': 'smc'}),
    ('attack, ISMC, no disturbance', {'plant.disturbance.type': 'none'}),
    ('attack, ISMC, multisine reference', {'reference.type': 'multisine',
                                           'reference.amplitudes': [4.0, 4.0, 4.0]}),
    ('attack, ISMC, boundary layer 0.01', {'ismc_controller.boundary_layer': 0.01}),
    ('attack, ISMC, nonlinear plant (1)', {'plant.model': 'nonlinear'}),
]
COLUMNS = [
    ('e_x_rms_settled', 'RMS e_x after 10 s (m)'),
    ('e_theta_rms_settled', 'RMS e_θ after 10 s (rad)'),
    ('effort_max', 'max |τ̃| (N)'),
    ('chattering', 'chattering (N/s)'),
    ('w_rel_err_final', '‖Ŵ−W‖/‖W‖ at 60 s'),
    ('sigma_est_rel_rms_err_settled', 'rel. RMS σ̂−σ after 10 s'),
    ('lambda_min_M_max', 'max λ_min(M)'),
]


def fmt(v: float) -> str:
    if v != v:  # NaN
        return '—'
    return f'{v:.3g}'


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--out', default=str(REPO / 'docs'))
    ap.add_argument('--no-study', action='store_true', help='skip the Monte-Carlo study')
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    (out / 'figures').mkdir(parents=True, exist_ok=True)
    configs = [('paper', REPO / 'config' / 'paper.yaml'),
               ('designed', REPO / 'config' / 'designed.yaml')]
    exps, labels = [], []
    for cname, path in configs:
        for vname, ov in VARIANTS:
            exps.append(load_experiment(path, ov, name=cname))
            labels.append((cname, vname))
    results = simulate_batch(exps)
    lines = ['| experiment | variant | ' + ' | '.join(h for _, h in COLUMNS) + ' |',
             '|---|---|' + '---:|' * len(COLUMNS)]
    for (cname, vname), res in zip(labels, results, strict=True):
        m = compute_metrics(res.columns, res.experiment)
        failed = ' (diverged)' if res.failed else ''
        lines.append(f'| {cname} | {vname}{failed} | '
                     + ' | '.join(fmt(m.get(k, float('nan'))) for k, _ in COLUMNS) + ' |')
    table = '\n'.join(lines) + '\n'
    (out / 'paper_study.md').write_text(
        '<!-- written by scripts/reproduce_paper.py; do not edit by hand -->\n' + table)
    print(table)
    # the paper's figures, from the paper preset, and the designed run's for comparison
    for (cname, vname), res in zip(labels, results, strict=True):
        if vname != 'attack, ISMC (paper)':
            continue
        with tempfile.TemporaryDirectory() as tmp:
            figdir = Path(tmp) / 'figures'
            paper_figures(res.columns, res.experiment, figdir,
                          options=FigureOptions(formats=('png', 'pdf'), dpi=300),
                          reference=attack_free_reference(res.experiment, res.columns))
            for f in sorted(figdir.iterdir()):
                shutil.copy(f, out / 'figures' / f'{cname}_{f.name}')
    print(f'paper table and figures: {time.perf_counter() - t0:.0f} s', file=sys.stderr)
    if args.no_study:
        return 0
    sys.path.insert(0, str(REPO / 'scripts'))
    import study

    t1 = time.perf_counter()
    code = study.main(['--out', str(out)])
    print(f'study: {time.perf_counter() - t1:.0f} s; all: {time.perf_counter() - t0:.0f} s',
          file=sys.stderr)
    return code


if __name__ == '__main__':
    raise SystemExit(main())
