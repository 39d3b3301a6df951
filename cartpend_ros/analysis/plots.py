"""Figures of a run (the paper's Figures 1-5 and the attack signal) and of a comparison.

matplotlib is imported inside the functions, with the Agg canvas and no pyplot, so the figures
need no display, leave no global state behind and the rest of the package stays light.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cartpend_ros.analysis.metrics import (
    error_matrix,
    sigma_estimate,
    weight_error_norm,
    weight_matrix,
    weights_comparable,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cartpend_ros.core.params import Experiment

PAPER_FIGURES: tuple[str, ...] = (
    'fig1_paths.png', 'fig2_errors.png', 'fig3_sliding_surface.png', 'fig4_weights.png',
    'fig5_forces.png', 'fig6_attack.png',
)
"""File names written by :func:`paper_figures`, in order."""

OVERLAY_FIGURES: tuple[str, ...] = (
    'compare_e_x.png', 'compare_e_theta.png', 'compare_effort.png', 'compare_w_error.png',
)
"""File names written by :func:`overlay_figures` (the last only if some run is comparable)."""

_DPI = 120


def _figure(nrows: int = 1, *, height: float = 3.6) -> tuple[Figure, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, height * nrows if nrows > 1 else height), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time t (s)')
    return fig, axes


def escape_mathtext(text: str) -> str:
    """``text`` with every ``$`` escaped, so matplotlib draws a user's name as written.

    A lone ``$`` would start mathtext and make matplotlib fail.
    """
    return text.replace('$', r'\$')


def _legend(ax: Any) -> None:
    # Outside the axes, on the right: never over the data.
    ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small', borderaxespad=0.0)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI)
    return path


def paper_figures(columns: Mapping[str, np.ndarray], exp: Experiment,
                  outdir: str | Path) -> list[Path]:
    """Write the run's figures as PNG files into ``outdir`` (created if needed).

    Parameters
    ----------
    columns : run table, column name -> (n,) array.
    exp : the experiment (name for titles, the attacker's W, the controller's Psi).
    outdir : directory for the files of :data:`PAPER_FIGURES`.

    Returns
    -------
    list of Path
        The files written, in the order of :data:`PAPER_FIGURES`.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    col = {k: np.asarray(v, dtype=np.float64) for k, v in columns.items()}
    t = col['t']
    name = escape_mathtext(exp.name)
    paths: list[Path] = []

    # Figure 1: paths, actual solid, reference dashed.
    fig, (ax1, ax2) = _figure(2, height=2.8)
    ax1.plot(t, col['x'], label=r'$x$ (cart)')
    ax1.plot(t, col['x_ref'], '--', label=r'$x_d$ (reference)')
    ax1.set_ylabel('cart position (m)')
    _legend(ax1)
    ax2.plot(t, col['theta'], label=r'$\theta$ (pendulum)')
    ax2.plot(t, col['theta_ref'], '--', label=r'$\theta_d$ (reference)')
    ax2.set_ylabel('pendulum angle (rad)')
    _legend(ax2)
    fig.suptitle(f'{name}: cart and pendulum paths against the reference')
    paths.append(_save(fig, outdir / PAPER_FIGURES[0]))

    # Figure 2: tracking errors e_1 ... e_4.
    E = error_matrix(col)
    labels = [(r'$e_1 = x - x_d$', 'm'), (r'$e_2 = \theta - \theta_d$', 'rad'),
              (r'$e_3 = \dot{x} - \dot{x}_d$', 'm/s'),
              (r'$e_4 = \dot{\theta} - \dot{\theta}_d$', 'rad/s')]
    fig, axes = _figure(4, height=1.9)
    for j, (ax, (lab, unit)) in enumerate(zip(axes, labels, strict=True)):
        ax.plot(t, E[:, j], color=f'C{j}', label=lab)
        ax.axhline(0.0, color='k', lw=0.6)
        ax.set_ylabel(f'$e_{j + 1}$ ({unit})')
        _legend(ax)
    fig.suptitle(f'{name}: tracking errors')
    paths.append(_save(fig, outdir / PAPER_FIGURES[1]))

    # Figure 3: sliding variable S (26).
    fig, (ax,) = _figure()
    ax.plot(t, col['sliding_surface'], label=r'$S(t)$')
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set_ylabel('sliding variable S (-)')
    _legend(ax)
    ax.set_title(f'{name}: sliding surface (26)')
    paths.append(_save(fig, outdir / PAPER_FIGURES[2]))

    # Figure 4: weight estimates against the attacker's weights.
    W_hat = weight_matrix(col)
    comparable = weights_comparable(exp, W_hat.shape[1])
    fig, (ax,) = _figure()
    for i in range(W_hat.shape[1]):
        ax.plot(t, W_hat[:, i], color=f'C{i}', label=rf'$\hat{{W}}_{i + 1}$')
        if comparable:
            W_i = exp.fdi_attacker.attack.W[i]
            ax.axhline(W_i, color=f'C{i}', ls='--', lw=1.0, label=rf'$W_{i + 1}$ = {W_i:g}')
    ax.set_ylabel('weight (N)')
    if W_hat.shape[1]:
        ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small',
                  borderaxespad=0.0, ncol=1 if W_hat.shape[1] <= 6 else 2)
    title = rf'{name}: weight estimates $\hat{{W}}$ (24)'
    title += ' against the attack weights W (dashed)' if comparable else (
        ' (not comparable with the attacker\'s W)')
    ax.set_title(title)
    paths.append(_save(fig, outdir / PAPER_FIGURES[3]))

    # Figure 5: commanded force, applied force and attack.
    fig, (ax1, ax2) = _figure(2, height=2.6)
    ax1.plot(t, col['effort'], lw=1.0, label=r'applied $\tilde{\tau} = \tau_{cmd} + \sigma$')
    ax1.plot(t, col['effort_cmd'], '--', lw=1.0, label=r'commanded $\tau_{cmd}$')
    ax1.set_ylabel('force on the cart (N)')
    _legend(ax1)
    ax2.plot(t, col['attack'], color='C2', lw=1.0, label=r'attack $\sigma$')
    ax2.axhline(0.0, color='k', lw=0.6)
    ax2.set_ylabel('attack (N)')
    _legend(ax2)
    fig.suptitle(f'{name}: control forces')
    paths.append(_save(fig, outdir / PAPER_FIGURES[4]))

    # Figure 6: the attack and the controller's estimate of it.
    sig_hat = sigma_estimate(col, exp)
    fig, (ax,) = _figure()
    ax.plot(t, col['attack'], label=r'attack $\sigma$')
    if sig_hat is not None:
        ax.plot(t, sig_hat, '--', label=r'estimate $\hat{\sigma} = \Psi(e)\,\hat{W}$')
    ax.set_ylabel('attack (N)')
    _legend(ax)
    ax.set_title(f'{name}: FDI attack signal and its estimate')
    paths.append(_save(fig, outdir / PAPER_FIGURES[5]))
    return paths


def overlay_figures(runs: Sequence[tuple[str, Mapping[str, np.ndarray]]], outdir: str | Path,
                    *, experiments: Sequence[Experiment | None] | None = None) -> list[Path]:
    """Overlay several runs: e_x, e_theta, the applied force and ||W_hat - W||.

    Parameters
    ----------
    runs : (label, run table) per run.
    outdir : directory for the files of :data:`OVERLAY_FIGURES` (created if needed).
    experiments : the experiment of each run (same order), for ||W_hat - W||; runs without one,
        or whose W_hat is not comparable with their attacker's W, are left out of that figure,
        which is not written when no run is comparable.

    Returns
    -------
    list of Path
        The files written.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    exps: list[Experiment | None] = (list(experiments) if experiments is not None
                                     else [None] * len(runs))
    if len(exps) != len(runs):
        msg = f'{len(runs)} runs but {len(exps)} experiments'
        raise ValueError(msg)
    tables = [(label, {k: np.asarray(v, dtype=np.float64) for k, v in col.items()})
              for label, col in runs]
    paths: list[Path] = []
    specs = [
        (OVERLAY_FIGURES[0], r'cart error $e_1 = x - x_d$ (m)', 'cart position error'),
        (OVERLAY_FIGURES[1], r'angle error $e_2 = \theta - \theta_d$ (rad)',
         'pendulum angle error'),
        (OVERLAY_FIGURES[2], r'applied force $\tilde{\tau}$ (N)', 'applied force'),
    ]
    for j, (fname, ylabel, what) in enumerate(specs):
        fig, (ax,) = _figure()
        for label, col in tables:
            y = col['effort'] if j == 2 else error_matrix(col)[:, j]
            ax.plot(col['t'], y, lw=1.0, label=escape_mathtext(label))
        ax.set_ylabel(ylabel)
        _legend(ax)
        ax.set_title(f'comparison: {what}')
        paths.append(_save(fig, outdir / fname))

    werrs = [(label, col['t'], weight_error_norm(col, exp))
             for (label, col), exp in zip(tables, exps, strict=True) if exp is not None]
    werrs = [w for w in werrs if w[2] is not None]
    if werrs:
        fig, (ax,) = _figure()
        for label, t, w in werrs:
            ax.plot(t, w, lw=1.0, label=escape_mathtext(label))
        ax.set_ylabel(r'weight error $\|\hat{W} - W\|$ (N)')
        _legend(ax)
        ax.set_title('comparison: weight estimation error')
        paths.append(_save(fig, outdir / OVERLAY_FIGURES[3]))
    return paths
