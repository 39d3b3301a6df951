"""Figures: formats (PNG at a chosen dpi, PDF, SVG), captions as titles, 1-based names, style."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cartpend_ros.analysis.plots import (
    FIGURE_CAPTIONS,
    PAPER_FIGURES,
    STYLE_FILE,
    FigureOptions,
    figure_options,
    paper_figures,
)
from cartpend_ros.analysis.sweep_plots import one_based
from cartpend_ros.core.errors import InputError
from cartpend_ros.experiment import load_experiment

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def run() -> tuple[object, dict[str, np.ndarray]]:
    from cartpend_ros.core.loop import simulate

    exp = load_experiment(ROOT / 'config' / 'designed.yaml', {'duration': 1.0}, name='designed')
    return exp, simulate(exp).columns


@pytest.mark.slow
def test_every_figure_is_written_in_every_format(run, tmp_path: Path) -> None:
    from PIL import Image

    exp, columns = run
    opts = FigureOptions(formats=('png', 'pdf', 'svg'), dpi=300)
    paths = paper_figures(columns, exp, tmp_path, options=opts)
    assert [p.name for p in paths] == list(PAPER_FIGURES)
    for name in PAPER_FIGURES:
        stem = Path(name).stem
        png, pdf, svg = (tmp_path / f'{stem}.{ext}' for ext in ('png', 'pdf', 'svg'))
        assert pdf.read_bytes().startswith(b'%PDF')
        text = svg.read_text()
        assert '<svg' in text
        with Image.open(png) as im:
            assert round(im.info['dpi'][0]) == 300
        # the caption is the title (svg.fonttype none keeps text as text), not the config name
        assert FIGURE_CAPTIONS[stem].split(':')[0] in text
        assert 'designed:' not in text


def test_the_first_format_is_the_one_returned(run, tmp_path: Path) -> None:
    exp, columns = run
    paths = paper_figures(columns, exp, tmp_path, options=FigureOptions(formats=('svg',)))
    assert all(p.suffix == '.svg' for p in paths)
    assert not list(tmp_path.glob('*.png'))


def test_figure_options_from_the_environment() -> None:
    assert figure_options({}) == FigureOptions(('png',), 120, str(STYLE_FILE))
    o = figure_options({'CARTPEND_FIGURE_FORMATS': 'png, PDF', 'CARTPEND_FIGURE_DPI': '300',
                        'CARTPEND_MPLSTYLE': 'ggplot'})
    assert o == FigureOptions(('png', 'pdf'), 300, 'ggplot')
    for env, culprit in [({'CARTPEND_FIGURE_FORMATS': 'png,gif'}, 'CARTPEND_FIGURE_FORMATS'),
                         ({'CARTPEND_FIGURE_FORMATS': ''}, 'CARTPEND_FIGURE_FORMATS'),
                         ({'CARTPEND_FIGURE_DPI': '3e2'}, 'CARTPEND_FIGURE_DPI'),
                         ({'CARTPEND_FIGURE_DPI': '20'}, 'CARTPEND_FIGURE_DPI'),
                         ({'CARTPEND_MPLSTYLE': 'no-such-style'}, 'CARTPEND_MPLSTYLE')]:
        with pytest.raises(InputError, match=culprit):
            figure_options(env)


def test_parameter_names_in_figures_are_one_based() -> None:
    assert one_based('fdi_attacker.attack.W[1]') == 'fdi_attacker.attack.W₂'
    assert one_based('ismc_controller.C[0]') == 'ismc_controller.C₁'
    assert one_based('a.b[10]') == 'a.b₁₁'
    assert one_based('ismc_controller.c2') == 'ismc_controller.c2'


def test_the_packaged_style_is_a_valid_matplotlib_style() -> None:
    import matplotlib.style

    with matplotlib.style.context(str(STYLE_FILE)):
        import matplotlib

        assert matplotlib.rcParams['pdf.fonttype'] == 42


def _texts_overlap(a: object, b: object) -> bool:
    return bool(a.x0 < b.x1 - 1 and b.x0 < a.x1 - 1 and a.y0 < b.y1 - 1 and b.y0 < a.y1 - 1)


def test_the_distribution_figures_fixed_layout_keeps_every_text_inside_and_apart(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The histograms and the scatter of a random sweep are placed at fixed margins instead of
    by the constrained layout: every text (titles, labels, ticks, offsets, the non-finite
    note) stays on the canvas and no two overlap, with metrics of very different scales."""
    from dataclasses import dataclass, field

    from matplotlib.text import Text

    from cartpend_ros.analysis import sweep_plots

    @dataclass
    class Axis:
        name: str
        kind: str = 'uniform'
        values: None = None
        texts: tuple[str, ...] = ()
        size: int = 0
        numeric: bool = True

        def label(self) -> str:
            return f'{self.name} (N)'

    @dataclass
    class Design:
        config: str = 'config/paper.yaml'
        size: int = 400
        grid_axes: tuple[Axis, ...] = ()
        random_axes: tuple[Axis, ...] = field(default_factory=lambda: (
            Axis('fdi_attacker.attack.W[1]'), Axis('ismc_controller.c2')))

        def values(self, i: int) -> dict[str, float]:
            return {'fdi_attacker.attack.W[1]': -2.0 + 0.01 * i,
                    'ismc_controller.c2': 1e-5 * (i % 17)}

    @dataclass
    class Result:
        index: int
        metrics: dict[str, float]

    rng = np.random.default_rng(3)
    scales = [1e-5, 0.3, 1e4, 250.0, 1e6, 1.2]
    results = [Result(i, {m: float(s * rng.lognormal()) for m, s in
                          zip(sweep_plots.PLOT_METRICS, scales, strict=True)})
               for i in range(400)]
    results[7].metrics['e_x_max'] = float('nan')  # the "non-finite left out" note
    figures: list[object] = []
    make = sweep_plots._figure

    def keep(*args: object, **kw: object) -> tuple[object, object]:
        fig, axes = make(*args, **kw)  # type: ignore[arg-type]
        figures.append(fig)
        return fig, axes

    monkeypatch.setattr(sweep_plots, '_figure', keep)
    files = sweep_plots.write_figures(Design(), results, tmp_path)  # type: ignore[arg-type]
    assert [f.name for f in files] == ['histograms.png', 'scatter_e_x_rms_settled.png']
    assert len(figures) == 2
    notes = []
    for fig in figures:
        assert fig.get_layout_engine() is None  # type: ignore[attr-defined]
        fig.canvas.draw()  # type: ignore[attr-defined]  # at the figure's own dpi
        renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
        canvas = fig.bbox  # type: ignore[attr-defined]
        texts = [fig._suptitle]  # type: ignore[attr-defined]
        for ax in fig.axes:  # type: ignore[attr-defined]
            if not ax.get_visible():
                continue
            texts += [ax.title, ax._left_title, ax._right_title]
            for axis in (ax.xaxis, ax.yaxis):
                texts += [axis.label, axis.get_offset_text()]
                low, high = sorted(axis.get_view_interval())
                pad = 1e-9 * (high - low)
                texts += [tick.label1 for tick in axis.get_major_ticks()
                          if low - pad <= tick.get_loc() <= high + pad]
        texts = [t for t in texts if isinstance(t, Text) and t.get_visible()
                 and t.get_text().strip()]
        boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in texts]
        notes += [s for s, _ in boxes if 'non-finite' in s]
        for s, b in boxes:
            assert canvas.x0 - 1 <= b.x0 and b.x1 <= canvas.x1 + 1, s
            assert canvas.y0 - 1 <= b.y0 and b.y1 <= canvas.y1 + 1, s
        for i, (s, a) in enumerate(boxes):
            for r, b in boxes[i + 1:]:
                assert not _texts_overlap(a, b), (s, r)
    assert notes == ['1 non-finite left out']
