"""``report.md`` of a run directory: the experiment, its metrics, its figures, and Theorem 1."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from cartpend_ros.analysis.metrics import METRICS, THEOREM1_BOUND
from cartpend_ros.analysis.plots import FIGURE_CAPTIONS

if TYPE_CHECKING:
    from cartpend_ros.core.params import Experiment

_MODEL_NAMES = {'linear': 'linearized model (2)', 'nonlinear': 'nonlinear model (1)'}


def fmt(value: float) -> str:
    """A metric for a table: 4 significant digits, integers as such, NaN as an em dash."""
    if math.isnan(value):
        return '—'
    if math.isinf(value):
        return str(value)
    if value == int(value) and abs(value) < 1e15:
        return str(int(value))
    return f'{value:.4g}'


def _vec(values: Iterable[float]) -> str:
    return '[' + ', '.join(f'{v:g}' for v in values) + ']'


def describe_experiment(exp: Experiment) -> list[str]:
    """The experiment in a few Markdown bullet lines (model, attack, controller, timing)."""
    att = exp.fdi_attacker.attack
    ctrl = exp.ismc_controller
    dist = exp.plant.disturbance
    if att.type == 'nn':
        attack = (f'`nn` (paper (3)-(4)): σ = Ψ(e) W + δ_f, Ψ = {att.psi}, W = {_vec(att.W)} N, '
                  f'δ_f = {att.delta_f:g} N')
    elif att.type == 'none':
        attack = '`none` (the command is forwarded unchanged)'
    else:
        attack = f'`{att.type}`, magnitude {att.magnitude:g}'
    if att.type != 'none' and (att.start > 0.0 or att.stop >= 0.0):
        stop = 'the end' if att.stop < 0.0 else f'{att.stop:g} s'
        attack += f', active from {att.start:g} s to {stop}'
    sens = exp.fdi_attacker.sensor_attack
    if sens.type == 'covert':
        attack += ('; on the sensors: `covert` (the nominal model\'s response to σ '
                   'subtracted from what the controller receives)')
    elif sens.type != 'none':
        attack += (f'; on the sensors: `{sens.type}`, magnitude {sens.magnitude:g}, channels '
                   f'{_vec(sens.channels)}')
    if ctrl.control == 'state_feedback':
        controller = f'plain state feedback τ_cmd = T + C e, C = {_vec(ctrl.C)}'
    elif ctrl.control == 'lqr':
        controller = (f'LQR with integral action (baseline), u = -K [e; ∫e₁], Q = '
                      f'diag({_vec(ctrl.lqr_Q)}), R = {ctrl.lqr_R:g}')
    else:
        head = ('conventional SMC (baseline): S = L e, τ₁ = -(L B)⁻¹ L A e; '
                if ctrl.control == 'smc' else 'ISMC (25): ')
        controller = (f'{head}switching `{ctrl.switching}`, weight law `{ctrl.weight_law}`, '
                      f'compensation {"on" if ctrl.compensation else "off"}, '
                      f'feed-forward {"on" if ctrl.feedforward else "off"}, Ψ = {ctrl.psi}, '
                      f'boundary layer β = {ctrl.boundary_layer:g}')
        controller += f'; C = {_vec(ctrl.C)}, L = {_vec(ctrl.L)}, η = {ctrl.eta:g}'
        if ctrl.control == 'smc':
            controller += ' (C unused)'
    ref = exp.reference
    return [
        f'- Plant: {_MODEL_NAMES.get(exp.plant.model, exp.plant.model)}, '
        f'disturbance `{dist.type}`, mode `{exp.mode}`',
        f'- Reference input T(t): `{ref.type}`, amplitude {ref.amplitude:g} N',
        f'- Attack: {attack}',
        f'- Controller: {controller}',
        f'- dt = {exp.dt:g} s, duration {exp.duration:g} s ({exp.n_steps()} steps), '
        f'seed {exp.seed}, e(0) = {_vec(exp.e0)}',
    ]


def lambda_bound(exp: Experiment) -> float:
    """Upper bound ||B||^2 / chi of lambda_min(M) (model.md section 4); inf when chi = 0.

    Y = B Psi has rank one and |Psi_i| <= 1, so lambda_min(M) <= tr(M)/n <= ||B||^2 / chi.
    """
    import numpy as np

    from cartpend_ros.core.model import error_system

    _, B = error_system(exp.robot)
    chi = float(exp.ismc_controller.chi)
    return float(np.dot(B, B)) / chi if chi > 0.0 else math.inf


def theorem1_sentence(exp: Experiment, metrics: Mapping[str, float]) -> str:
    """One plain sentence on Theorem 1's condition eta lambda_min(M) > 1/4 in this run."""
    frac = metrics.get('theorem1_fraction', math.nan)
    eta = float(exp.ismc_controller.eta)
    if math.isnan(frac):
        return ('Theorem 1 needs η·λ_min(M) > 1/4; λ_min(M) was not recorded in this run, so '
                'whether the condition held is unknown.')
    peak = eta * metrics.get('lambda_min_M_max', math.nan)
    bound = lambda_bound(exp)
    if frac == 0.0:
        text = (f'Theorem 1 needs η·λ_min(M) > 1/4; in this run it **never held** (fraction of '
                f'time 0): η·λ_min(M) peaked at {fmt(peak)}.')
        if eta * bound <= THEOREM1_BOUND:
            text += (f' It cannot hold with these parameters: Y = BΨ has rank one and '
                     f'|Ψᵢ| ≤ 1, so λ_min(M) ≤ ‖B‖²/χ = {bound:.3g} and η·λ_min(M) ≤ '
                     f'{eta * bound:.3g} < 1/4. The theorem\'s convergence guarantee does not '
                     f'apply; λ_min(M) is reported as the excitation level.')
        return text
    return (f'Theorem 1 needs η·λ_min(M) > 1/4; it held for {100.0 * frac:.3g} % of the run '
            f'(η·λ_min(M) peaked at {fmt(peak)}).')


def write_report(rundir: str | Path, exp: Experiment, metrics: Mapping[str, float],
                 figures: Sequence[str | Path], *, notes: Iterable[str] = (),
                 sections: Sequence[str] = ()) -> Path:
    """Write ``report.md`` into ``rundir``.

    Parameters
    ----------
    rundir : the run directory; figure links are made relative to it.
    exp : the experiment of the run.
    metrics : from :func:`cartpend_ros.analysis.metrics.compute_metrics`.
    figures : PNG files to embed (absolute, or relative to ``rundir``).
    notes : extra lines for a Notes section (warnings, provenance).
    sections : further Markdown lines after the metrics (e.g. the detection's section).

    Returns
    -------
    Path
        The report file.
    """
    rundir = Path(rundir)
    lines = [f'# Run report: {exp.name}', '', '## Experiment', '', *describe_experiment(exp), '']
    lines += ['## Theorem 1', '', theorem1_sentence(exp, metrics), '']
    notes = list(notes)
    if notes:
        lines += ['## Notes', '', *(f'- {n}' for n in notes), '']
    lines += ['## Metrics', '', 'Definitions and formulas: docs/metrics.md. '
              '"—" marks a metric that does not apply (NaN, `null` in metrics.json).', '',
              '| metric | value | unit | meaning |', '|---|---:|---|---|']
    for key, value in metrics.items():
        unit, meaning = METRICS.get(key, ('N', 'final weight estimate')
                                    if key.startswith('w_hat_') else ('', ''))
        meaning = meaning.replace('|', '\\|')  # a bare | would end the Markdown cell
        lines.append(f'| `{key}` | {fmt(value)} | {unit} | {meaning} |')
    if sections:
        lines += ['', *sections]
    lines += ['', '## Figures', '']
    for fig in figures:
        p = Path(fig)
        try:
            rel = p.resolve().relative_to(rundir.resolve())
        except ValueError:
            rel = p  # already relative to the run directory
        caption = FIGURE_CAPTIONS.get(p.stem, p.stem)
        lines += [f'![{caption}]({rel.as_posix()})', '', f'*{caption}*', '']
    path = rundir / 'report.md'
    path.write_text('\n'.join(lines), encoding='utf-8')
    return path
