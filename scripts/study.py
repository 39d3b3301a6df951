#!/usr/bin/env python3
"""The Monte-Carlo study behind the README's conclusions (issue 16): every claim from many runs.

    python scripts/study.py [--out docs] [--samples N] [--only ID ...]

Each study is one ``cartpend sweep`` command (printed in docs/study.md beside its table, so any
row can be re-run alone): random initial errors e(0), uniform in ±|e(0)| of the paper's
[0.5, 0.7, 0.3, −0.1] per component, and random model uncertainties δ_cm, δ_cM (±10 % of c_m
and c_M, in the plant only), crossed with the grid the claim is about. Every grid cell sees
the same random points (a paired comparison). The tables give, per group, the number of runs n
and the mean with its 95 % Student t interval (``cartpend_ros/sweep/stats.py``); with
``--attack-free`` a metric is also divided by the same metric of the same sample without the
attack. The statistics of each study go to ``<out>/study/<id>.csv`` and the tables to
``<out>/study.md`` (README block ``study``). Seeded: rerunning gives the same numbers.
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PAPER_E0 = (0.5, 0.7, 0.3, 0.1)  # |e(0)| of the paper, per component
C_M, C_BIG_M = 44.84, 0.0015  # the paper's friction coefficients (config/paper.yaml)
SAMPLES = 50
SEED = 2026


def random_design() -> list[str]:
    """The random part of every study: e(0) and the plant's uncertainties."""
    out = [f'e0[{i}]=uniform({-a}, {a})' for i, a in enumerate(PAPER_E0)]
    out += [f'plant.delta_cm=uniform({-0.1 * C_M:.4g}, {0.1 * C_M:.4g})',
            f'plant.delta_cM=uniform({-0.1 * C_BIG_M:.4g}, {0.1 * C_BIG_M:.4g})']
    return out


def scaled_w(scale: float) -> str:
    w = (-0.2, -0.5, -0.07, 0.1)
    return 'fdi_attacker.attack.W=[' + ', '.join(repr(round(scale * x, 12)) for x in w) + ']'


@dataclass(frozen=True)
class Study:
    """One sweep: its id, what it asks, its grid, and the metrics its table shows."""

    id: str
    title: str
    config: str
    grid: tuple[str, ...]
    metrics: tuple[str, ...]
    sets: tuple[str, ...] = ()
    duration: float | None = None
    attack_free: bool = False
    samples: int | None = None
    group_by: tuple[str, ...] = field(default=())
    random: tuple[str, ...] = ()  # random axes beyond e(0) and the uncertainties

    def argv(self, samples: int, out: Path) -> list[str]:
        args = ['sweep', self.config]
        for g in self.grid:
            args += ['--vary', g]
        for r in (*random_design(), *self.random):
            args += ['--vary', r]
        for s in self.sets:
            args += ['--set', s]
        if self.duration is not None:
            args += ['--duration', repr(self.duration)]
        if self.attack_free:
            args.append('--attack-free')
        for g in self.group_by:
            args += ['--group-by', g]
        args += ['--samples', str(self.samples or samples), '--seed', str(SEED),
                 '--out', str(out)]
        return args

    def command(self, samples: int) -> str:
        import shlex

        return 'cartpend ' + ' '.join(shlex.quote(a) for a in self.argv(samples, Path('OUT')))


CONTROLS = 'ismc_controller.control=[ismc, state_feedback, lqr, smc]'
TRACKING = ('e_x_rms_settled', 'e_x_ultimate_bound', 'e_theta_ultimate_bound', 'effort_max',
            'chattering')
STUDIES = (
    Study('controllers-paper', 'Each controller with the paper gains, over e(0) and δ',
          'config/paper.yaml', (CONTROLS,), TRACKING),
    Study('controllers-designed', 'Each controller with the designed gains (L = B⁺, LMI C)',
          'config/designed.yaml', (CONTROLS,), TRACKING),
    Study('long-run', 'ISMC against plain state feedback over 300 s (paper gains): the '
          'ultimate bound is the max |e| over the last 60 s', 'config/paper.yaml',
          ('ismc_controller.control=[ismc, state_feedback]',),
          ('e_x_ultimate_bound', 'e_theta_ultimate_bound', 'e_x_rms_settled'),
          duration=300.0, samples=20),
    Study('switching', 'The switching term τ₃: c₂ = 1.7 N (paper) against c₂ = 0',
          'config/paper.yaml', ('ismc_controller.c2=[1.7, 0.0]',),
          ('e_x_rms_settled', 'e_x_ultimate_bound', 'chattering')),
    Study('disturbance', 'The disturbance and the chattering (paper gains)',
          'config/paper.yaml', ('plant.disturbance.type=[paper, none]',),
          ('e_x_rms_settled', 'chattering', 'effort_max')),
    Study('adaptation', 'The adaptive switching gain δ̂_r (Corollary 1) and the gradient law '
          'of Corollary 2, which switches with δ̂_r whatever `switching` says (paper gains)',
          'config/paper.yaml', ('ismc_controller.weight_law=[filtered, gradient]',
                                'ismc_controller.switching=[fixed, adaptive]'),
          ('e_x_rms_settled', 'e_x_ultimate_bound', 'chattering', 'w_rel_err_final')),
    Study('attack-classes', 'The attack classes of the threat model against the designed '
          'ISMC, with the controller\'s protections off and on; ratios to the attack-free '
          'run', 'config/designed.yaml',
          ('fdi_attacker.attack.type=[nn, bias, sine, dos, replay, resonant, worst_case]',
           'ismc_controller.force_limit=[0.0, 50.0]'),
          ('e_x_rms_settled', 'e_x_rms_settled_vs_attack_free', 'effort_max', 'chattering'),
          attack_free=True, samples=20),
    Study('noise', 'A random disturbance (Gaussian, std 0.02, a new seed per run) and random '
          'attack weights (each uniform in ±0.5 N), paper gains: 20 seeds × 5 random points per '
          'controller', 'config/paper.yaml',
          ('seed=lin(0, 19, 20)', 'ismc_controller.control=[ismc, state_feedback]'),
          ('e_x_rms_settled', 'e_x_ultimate_bound', 'chattering', 'w_rel_err_final'),
          sets=('plant.disturbance.type=noise',), samples=5,
          group_by=('ismc_controller.control',),
          random=tuple(f'fdi_attacker.attack.W[{i}]=uniform(-0.5, 0.5)' for i in range(4))),
    Study('compensation-paper-w', 'Compensation τ₂ against the paper\'s attack (designed '
          'gains); ratios to the attack-free run of the same sample', 'config/designed.yaml',
          ('ismc_controller.control=[ismc, state_feedback]',
           'ismc_controller.compensation=[true, false]'),
          ('e_x_rms_settled', 'e_x_rms_settled_vs_attack_free', 'chattering'),
          attack_free=True),
    Study('compensation-w-x-50', 'Compensation τ₂ against the attack scaled by −50 (paper '
          'gains)', 'config/paper.yaml',
          ('ismc_controller.control=[ismc, state_feedback]',
           'ismc_controller.compensation=[true, false]'),
          ('e_x_rms_settled', 'e_x_rms_settled_vs_attack_free', 'effort_max'),
          sets=(scaled_w(-50.0),), attack_free=True),
    Study('compensation-w-x-200', 'Compensation τ₂ against the attack scaled by −200 '
          '(designed gains)', 'config/designed.yaml',
          ('ismc_controller.control=[ismc, state_feedback]',
           'ismc_controller.compensation=[true, false]'),
          ('e_x_rms_settled', 'e_x_rms_settled_vs_attack_free', 'effort_max'),
          sets=(scaled_w(-200.0),), attack_free=True),
)


def _grid_size(study: Study) -> int:
    size = 1
    for g in study.grid:
        spec = g.split('=', 1)[1].strip()
        if spec.startswith(('lin(', 'log(')):
            size *= int(spec.rstrip(')').rsplit(',', 1)[1])
        else:
            size *= spec.count(',') + 1
    return size


def section(study: Study, rows: list[dict[str, str]], samples: int, wall: float) -> str:
    """The Markdown section of one study: its command, its table, its runs and time."""
    n_runs = (study.samples or samples) * _grid_size(study) * (2 if study.attack_free else 1)
    return (f'### {study.id}: {study.title}\n\n    {study.command(samples)}\n\n'
            f'{table(study, rows)}\n\n({n_runs} runs of {study.duration or 60.0:g} s in '
            f'{wall:.0f} s here)\n')


def read_statistics(path: Path) -> list[dict[str, str]]:
    with path.open(newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


def _num(x: str) -> float:
    try:
        return float(x)
    except ValueError:
        return math.nan


def fmt(x: float) -> str:
    if not math.isfinite(x):
        return '—'
    if x == 0.0:
        return '0'
    a = abs(x)
    return f'{x:.3g}' if 1e-3 <= a < 1e4 else f'{x:.2e}'


def table(study: Study, rows: list[dict[str, str]]) -> str:
    """Markdown: one row per group, mean [95 % CI] per metric, n."""
    fixed = {'metric', 'n', 'mean', 'std', 'ci95_low', 'ci95_high'}
    group_cols = [c for c in rows[0] if c not in fixed] if rows else []
    by_group: dict[tuple[str, ...], dict[str, dict[str, str]]] = {}
    for r in rows:
        by_group.setdefault(tuple(r[c] for c in group_cols), {})[r['metric']] = r
    head = [*(c.split('.')[-1] for c in group_cols), 'n',
            *(m for m in study.metrics)]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(group_cols) + '---:|'
             + '---:|' * len(study.metrics)]
    for key, metrics in by_group.items():
        ns = [int(_num(metrics[m]['n'])) for m in study.metrics if m in metrics
              and math.isfinite(_num(metrics[m]['n']))]
        n = min(ns) if ns else 0
        cells = [*key, str(n)]
        if n == 0:  # every run of the group failed (non-finite: diverged)
            lines.append('| ' + ' | '.join(cells + ['every run diverged']
                                            + [''] * (len(study.metrics) - 1)) + ' |')
            continue
        for m in study.metrics:
            got = metrics.get(m)
            if got is None:
                cells.append('—')
                continue
            mean, lo, hi = _num(got['mean']), _num(got['ci95_low']), _num(got['ci95_high'])
            cells.append(f'{fmt(mean)} [{fmt(lo)}, {fmt(hi)}]')
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    from cartpend_ros.cli import main as cartpend

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=REPO / 'docs')
    ap.add_argument('--samples', type=int, default=SAMPLES)
    ap.add_argument('--only', action='append', default=None, metavar='ID')
    ap.add_argument('--tables-only', action='store_true',
                    help='rewrite the sections from the statistics already in <out>/study/')
    args = ap.parse_args(argv)
    chosen = [s for s in STUDIES if not args.only or s.id in args.only]
    statdir = args.out / 'study'
    statdir.mkdir(parents=True, exist_ok=True)
    for s in chosen if not args.tables_only else ():
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / s.id
            t0 = time.perf_counter()
            code = cartpend(s.argv(args.samples, out))
            if code != 0:
                print(f'error: study {s.id}: cartpend sweep exited {code}', file=sys.stderr)
                return code
            shutil.copyfile(out / 'statistics.csv', statdir / f'{s.id}.csv')
            wall = time.perf_counter() - t0
        rows = read_statistics(statdir / f'{s.id}.csv')
        (statdir / f'{s.id}.md').write_text(section(s, rows, args.samples, wall),
                                            encoding='utf-8')
        print(f'study {s.id}: {wall:.0f} s', file=sys.stderr)
    if args.tables_only:
        import re

        for s in chosen:
            md, stats = statdir / f'{s.id}.md', statdir / f'{s.id}.csv'
            if not (md.exists() and stats.exists()):
                continue
            m = re.search(r' in (\d+) s here\)', md.read_text(encoding='utf-8'))
            md.write_text(section(s, read_statistics(stats), args.samples,
                                  float(m.group(1)) if m else math.nan), encoding='utf-8')
    sections = [(statdir / f'{s.id}.md').read_text(encoding='utf-8') for s in STUDIES
                if (statdir / f'{s.id}.md').exists()]
    text = ('# The Monte-Carlo study\n\nGenerated by `python scripts/study.py` (each section '
            'states its runs and how long they took on this 2-core machine; `--only ID` '
            'refreshes one). Each cell: the mean over the runs and its 95 % confidence '
            'interval for the mean; n runs per row. e(0) uniform in ±[0.5, 0.7, 0.3, 0.1] per '
            'component, δ_cm, δ_cM uniform in ±10 % of c_m, c_M, seed '
            f'{SEED}.\n\n' + '\n'.join(sections))
    (args.out / 'study.md').write_text(text, encoding='utf-8')
    print(f'wrote {args.out / "study.md"}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
