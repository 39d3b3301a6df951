"""Figures of a run (the paper's Figures 1-5 and the attack signal) and of a comparison.

matplotlib is imported inside the functions, with the Agg canvas and no pyplot, so the figures
need no display, leave no global state behind and the rest of the package stays light.

Each figure is titled by its caption (:data:`FIGURE_CAPTIONS`) and a short description of the
run (controller, attack), and drawn in the style ``cartpend.mplstyle`` beside this module.
Three environment variables choose the output: ``CARTPEND_MPLSTYLE`` (a matplotlib style name
or a ``.mplstyle`` file, instead of ours), ``CARTPEND_FIGURE_FORMATS`` (comma-separated, of
png, pdf, svg; default png; the first is the one the report embeds) and ``CARTPEND_FIGURE_DPI``
(the raster resolution, default 120). ``scripts/reproduce_paper.py`` writes PNG at 300 dpi and
PDF.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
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
from cartpend_ros.core.errors import InputError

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

FIGURE_CAPTIONS: dict[str, str] = {
    'fig1_paths': 'Figure 1: cart position and pendulum angle against the reference',
    'fig2_errors': 'Figure 2: tracking errors e₁ … e₄',
    'fig3_sliding_surface': 'Figure 3: sliding variable S (26)',
    'fig4_weights': 'Figure 4: weight estimates Ŵ against the attack weights W',
    'fig5_forces': 'Figure 5: commanded force, applied force and attack',
    'fig6_attack': 'Attack signal σ and its estimate σ̂ = Ψ(e)Ŵ',
    'fig7_detection': 'Detection: each test\'s statistic against its threshold, the attack '
                      'window shaded, alarms marked',
}
"""Caption of each figure (by file stem), the title of the figure and of its report entry."""

STYLE_FILE = Path(__file__).with_name('cartpend.mplstyle')
FORMATS = ('png', 'pdf', 'svg')
DEFAULT_DPI = 120


@dataclass(frozen=True)
class FigureOptions:
    """Output formats (the first is embedded in reports), raster dpi and matplotlib style."""

    formats: tuple[str, ...] = ('png',)
    dpi: int = DEFAULT_DPI
    style: str = str(STYLE_FILE)


def figure_options(env: Mapping[str, str] | None = None) -> FigureOptions:
    """The options chosen by ``CARTPEND_FIGURE_FORMATS``, ``CARTPEND_FIGURE_DPI`` and
    ``CARTPEND_MPLSTYLE`` (see the module docstring).

    Raises
    ------
    InputError
        A value that is not one of the formats, not an integer dpi in 50 ... 1200, or a style
        that is neither a file nor one of matplotlib's style names.
    """
    e = os.environ if env is None else env
    formats = tuple(f.strip().lower() for f in e.get('CARTPEND_FIGURE_FORMATS', 'png').split(',')
                    if f.strip())
    bad = [f for f in formats if f not in FORMATS]
    if not formats or bad:
        msg = (f'CARTPEND_FIGURE_FORMATS={e.get("CARTPEND_FIGURE_FORMATS")!r}: expected a '
               f'comma-separated list of {", ".join(FORMATS)}')
        raise InputError(msg)
    text = e.get('CARTPEND_FIGURE_DPI', str(DEFAULT_DPI)).strip()
    if not re.fullmatch(r'[0-9]{2,4}', text) or not 50 <= int(text) <= 1200:
        msg = f'CARTPEND_FIGURE_DPI={text!r}: expected an integer from 50 to 1200'
        raise InputError(msg)
    style = e.get('CARTPEND_MPLSTYLE', '') or str(STYLE_FILE)
    if not Path(style).is_file():
        import matplotlib.style

        if style not in matplotlib.style.available:
            msg = (f'CARTPEND_MPLSTYLE={style!r}: neither a style file nor one of '
                   "matplotlib's styles (matplotlib.style.available)")
            raise InputError(msg)
    return FigureOptions(formats, int(text), style)


@contextlib.contextmanager
def styled(opts: FigureOptions) -> Iterator[None]:
    import matplotlib.style

    with matplotlib.style.context(opts.style):
        yield


def run_label(exp: Experiment) -> str:
    """What ran, in a few words: the controller and the attack (for figure titles)."""
    names = {'ismc': 'ISMC', 'state_feedback': 'state feedback', 'lqr': 'LQR (baseline)',
             'smc': 'conventional SMC (baseline)'}
    c = exp.ismc_controller
    ctrl = names.get(c.control, c.control)
    if c.control == 'ismc' and not c.compensation:
        ctrl += ' without compensation'
    att = exp.fdi_attacker.attack.type
    return f'{ctrl}; {"no attack" if att == "none" else f"attack {att}"}'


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


def save_figure(fig: Figure, path: Path, opts: FigureOptions = FigureOptions()) -> Path:
    """Write ``fig`` as ``path`` in every format of ``opts``; the path of the first format."""
    out = [path.with_suffix(f'.{f}') for f in opts.formats]
    for p in out:
        fig.savefig(p, dpi=opts.dpi)
    return out[0]


def _title(fig: Figure, stem: str, exp: Experiment) -> None:
    fig.suptitle(f'{FIGURE_CAPTIONS[stem]}\n{escape_mathtext(run_label(exp))}',
                 fontsize='medium')


def paper_figures(columns: Mapping[str, np.ndarray], exp: Experiment,
                  outdir: str | Path, *, options: FigureOptions | None = None,
                  reference: Mapping[str, np.ndarray] | None = None) -> list[Path]:
    """Write the run's figures as PNG files into ``outdir`` (created if needed).

    Parameters
    ----------
    columns : run table, column name -> (n,) array.
    exp : the experiment (name for titles, the attacker's W, the controller's Psi).
    outdir : directory for the files of :data:`PAPER_FIGURES`.
    options : formats, dpi and style (default: :func:`figure_options` from the environment).
    reference : the run table of the same experiment without the attack (same rows), drawn
        dotted in the error figure (grey) and the weight figure (each weight's colour); None
        for none.

    Returns
    -------
    list of Path
        The files written in the first format, in the order of :data:`PAPER_FIGURES` (the
        other formats beside them, same stem).
    """
    opts = figure_options() if options is None else options
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    col = {k: np.asarray(v, dtype=np.float64) for k, v in columns.items()}
    ref = None
    if reference is not None and len(reference.get('t', ())) == len(col['t']):
        ref = {k: np.asarray(v, dtype=np.float64) for k, v in reference.items()}
    with styled(opts):
        return _paper_figures(col, exp, outdir, opts, ref)


REFERENCE_STYLE: dict[str, Any] = {'color': '0.55', 'lw': 0.9, 'ls': ':'}
"""How the attack-free reference run is drawn."""


def _paper_figures(col: dict[str, np.ndarray], exp: Experiment, outdir: Path,
                   opts: FigureOptions, ref: dict[str, np.ndarray] | None = None) -> list[Path]:
    t = col['t']
    paths: list[Path] = []

    def save(fig: Figure, i: int) -> None:
        stem = Path(PAPER_FIGURES[i]).stem
        _title(fig, stem, exp)
        paths.append(save_figure(fig, outdir / PAPER_FIGURES[i], opts))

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
    save(fig, 0)

    # Figure 2: tracking errors e_1 ... e_4.
    E = error_matrix(col)
    labels = [(r'$e_1 = x - x_d$', 'm'), (r'$e_2 = \theta - \theta_d$', 'rad'),
              (r'$e_3 = \dot{x} - \dot{x}_d$', 'm/s'),
              (r'$e_4 = \dot{\theta} - \dot{\theta}_d$', 'rad/s')]
    fig, axes = _figure(4, height=1.9)
    E_ref = error_matrix(ref) if ref is not None else None
    for j, (ax, (lab, unit)) in enumerate(zip(axes, labels, strict=True)):
        if E_ref is not None:
            ax.plot(t, E_ref[:, j], **REFERENCE_STYLE, label='without the attack')
        ax.plot(t, E[:, j], color=f'C{j}', label=lab)
        ax.axhline(0.0, color='k', lw=0.6)
        ax.set_ylabel(f'$e_{j + 1}$ ({unit})')
        _legend(ax)
    save(fig, 1)

    # Figure 3: sliding variable S (26).
    fig, (ax,) = _figure()
    ax.plot(t, col['sliding_surface'], label=r'$S(t)$')
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set_ylabel('sliding variable S (-)')
    _legend(ax)
    save(fig, 2)

    # Figure 4: weight estimates against the attacker's weights.
    W_hat = weight_matrix(col)
    comparable = weights_comparable(exp, W_hat.shape[1])
    fig, (ax,) = _figure()
    W_ref = weight_matrix(ref) if ref is not None else None
    if W_ref is not None and W_ref.shape == W_hat.shape:
        for i in range(W_ref.shape[1]):  # each in its weight's colour, faint and dotted
            ax.plot(t, W_ref[:, i], color=f'C{i}', lw=1.2, ls=':', alpha=0.6,
                    label=rf'$\hat{{W}}_{i + 1}$ without the attack')
    for i in range(W_hat.shape[1]):
        ax.plot(t, W_hat[:, i], color=f'C{i}', label=rf'$\hat{{W}}_{i + 1}$')
        if comparable:
            W_i = exp.fdi_attacker.attack.W[i]
            ax.axhline(W_i, color=f'C{i}', ls='--', lw=1.0, label=rf'$W_{i + 1}$ = {W_i:g}')
    ax.set_ylabel('weight (N)')
    if W_hat.shape[1]:
        ax.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize='small',
                  borderaxespad=0.0, ncol=1 if W_hat.shape[1] <= 6 else 2)
    ax.set_title('attack weights W dashed' if comparable else
                 'not comparable with the attacker\'s W', fontsize='small')
    save(fig, 3)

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
    _zoom_inset(ax1, t, col['effort'], col['effort_cmd'])
    save(fig, 4)

    # Figure 6: the attack and the controller's estimate of it.
    sig_hat = sigma_estimate(col, exp)
    fig, (ax,) = _figure()
    ax.plot(t, col['attack'], label=r'attack $\sigma$')
    if sig_hat is not None:
        ax.plot(t, sig_hat, '--', label=r'estimate $\hat{\sigma} = \Psi(e)\,\hat{W}$')
    ax.set_ylabel('attack (N)')
    _legend(ax)
    save(fig, 5)
    return paths


def _zoom_inset(ax: Any, t: np.ndarray, applied: np.ndarray, commanded: np.ndarray) -> None:
    """Where the force chatters (over its last 20 control periods it swings by more than a
    twentieth of its whole range), an inset of those periods shows commanded and applied force
    apart."""
    if len(t) < 50:
        return
    dt = float(t[1] - t[0])
    band = float(np.ptp(commanded[-20:]))
    span = float(np.ptp(commanded)) or 1.0
    if not band > 0.05 * span:
        return
    k = max(len(t) - 20, 0)
    ins = ax.inset_axes((0.58, 0.08, 0.38, 0.38))
    ins.plot(t[k:], applied[k:], lw=1.0, marker='.', ms=3)
    ins.plot(t[k:], commanded[k:], '--', lw=1.0, marker='.', ms=3)
    ins.set_title(f'last {len(t) - k} steps (dt = {dt * 1e3:g} ms)', fontsize='x-small')
    ins.tick_params(labelsize='x-small')
    ins.grid(True, alpha=0.3)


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
    opts = figure_options()
    with styled(opts):
        return _overlay_figures(tables, exps, outdir, opts)


def _overlay_figures(tables: list[tuple[str, dict[str, np.ndarray]]],
                     exps: list[Experiment | None], outdir: Path, opts: FigureOptions
                     ) -> list[Path]:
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
        paths.append(save_figure(fig, outdir / fname, opts))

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
        paths.append(save_figure(fig, outdir / OVERLAY_FIGURES[3], opts))
    return paths
