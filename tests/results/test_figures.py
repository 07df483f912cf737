"""Figures: the drawing functions take an axes, so the GUI and the saved figures share them."""

import pytest
from matplotlib.figure import Figure

from napari_mems_kin import analyze, simulate
from napari_mems_kin.results.figures import DRAWERS, draw_figures, draw_step_series


@pytest.fixture(scope="module")
def result():
    stack, _ = simulate("small", n_positions=10, seed=3)
    return analyze(stack, pixel_size_nm=46.82)


def test_every_figure_draws_on_a_given_axes(result):
    for name, draw in DRAWERS.items():
        axes = Figure().add_subplot()
        draw(axes, result)
        assert axes.has_data() and axes.get_xlabel() and axes.get_ylabel(), name


def test_step_series_shows_every_step_and_rest(result):
    axes = Figure().add_subplot()
    draw_step_series(axes, result)
    steps, rests = axes.lines[0], axes.lines[1]
    assert len(steps.get_xdata()) == result.summary["n_steps"] and len(rests.get_xdata()) == result.summary["n_rests"]
    assert any("uncertainty" in text.get_text() for text in axes.get_legend().get_texts())


def test_draw_figures_gives_the_contract_files(result):
    assert list(draw_figures(result)) == [
        "trajectory.png",
        "orientation.png",
        "step_histogram.png",
        "step_series.png",
        "step_scatter.png",
        "psf_width.png",
    ]
