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
