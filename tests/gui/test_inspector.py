"""The Fit inspector: what the table shows, where a row takes the canvas, and the figure's look."""

import numpy as np
import pyqtgraph as pg
import pytest

from napari_mems_kin import simulate
from napari_mems_kin._widgets import FitWidget, InspectorWidget
from napari_mems_kin._widgets._common import napari_colours
from napari_mems_kin._widgets._inspector import COLUMNS, SELECTED_LAYER, ZOOM_PADDING, _canvas_size

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


@pytest.fixture
def fitted(qtbot, make_napari_viewer):
    """A viewer with a small fitted stack (scaled in nm) and an inspector on it."""
    stack, truth = simulate("small", n_positions=4, seed=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.layer.value = "stack"
    with qtbot.waitSignal(fit.model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        fit.run_button.native.click()
    inspector = InspectorWidget(viewer)
    qtbot.addWidget(inspector)
    return viewer, inspector


def test_with_no_flagged_fit_the_table_shows_all_fits_and_says_so(fitted):
    viewer, inspector = fitted
    table = inspector.model.localizations
    assert (table["status"] == "converged").all() and not inspector.model.excluded
    assert inspector.flagged_only.value  # the box stays ticked
    assert inspector.table.rowCount() == len(table)
    assert f"no fit is flagged, failed or excluded: showing all {len(table)} fits" in inspector.status.value
    inspector.flagged_only.value = False
    assert inspector.table.rowCount() == len(table)
    assert inspector.status.value == f"{len(table)} of {len(table)} fits shown"


def test_an_excluded_fit_is_shown_alone_under_flagged_only(fitted):
    viewer, inspector = fitted
    inspector.table.selectRow(0)
    label = inspector.selected_label()
    inspector.exclude_button.native.click()
    assert inspector.table.rowCount() == 1 and inspector.selected_label() == label
    excluded = COLUMNS.index("excluded")
    assert inspector.table.item(0, excluded).text() == "yes"


def test_status_and_excluded_come_first(fitted):
    viewer, inspector = fitted
    headers = [inspector.table.horizontalHeaderItem(i).text() for i in range(inspector.table.columnCount())]
    assert headers[:2] == ["status", "excluded"]
    assert headers == ["status", "excluded", "frame", "x_px", "y_px", "sigma_px", "photons", "rms", "iterations"]
    assert inspector.table.item(0, 0).text() == "converged"
    # neither the table nor the figure collapses in a short, narrow dock
    inspector.resize(380, 200)
    assert inspector.table.minimumHeight() >= 5 * inspector.table.verticalHeader().defaultSectionSize()
    assert inspector.canvas.minimumHeight() >= 160
    assert inspector.minimumSizeHint().width() <= 380


def test_a_row_goes_to_its_frame_zooms_to_its_roi_and_rings_the_fit(fitted):
    viewer, inspector = fitted
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera
    zoom_before = camera.zoom
    active = viewer.layers.selection.active
    table = inspector.model.localizations
    for label in (int(table.index[table["frame"] == 2][0]), int(table.index[-1])):
        assert inspector.select_fit(label)
        fit = table.loc[label]
        assert viewer.dims.current_step[0] == fit["frame"]
        centre = (
            (fit["roi_y0"] + fit["roi_y1"] - 1) / 2 * PIXEL_NM,
            (fit["roi_x0"] + fit["roi_x1"] - 1) / 2 * PIXEL_NM,
        )
        np.testing.assert_allclose(camera.center[-2:], centre)
        assert camera.zoom > zoom_before
        box = np.array([fit["roi_y1"] - fit["roi_y0"], fit["roi_x1"] - fit["roi_x0"]]) * PIXEL_NM * ZOOM_PADDING
        on_screen = box * camera.zoom
        canvas = np.array(_canvas_size(viewer))
        assert np.all(on_screen <= canvas * (1 + 1e-9))
        assert np.isclose(on_screen / canvas, 1.0).any()  # and fills it
        ring = viewer.layers[SELECTED_LAYER]
        np.testing.assert_allclose(ring.data, [[fit["frame"], fit["y_px"], fit["x_px"]]])
        np.testing.assert_allclose(ring.scale, (1, PIXEL_NM, PIXEL_NM))
        assert ring.size[0] == pytest.approx(max(fit["roi_y1"] - fit["roi_y0"], fit["roi_x1"] - fit["roi_x0"]))
        assert ring.face_color[0, 3] == 0  # a ring: transparent inside
        assert viewer.layers.selection.active is active  # the ring took no layer selection
    assert [layer.name for layer in viewer.layers].count(SELECTED_LAYER) == 1
    # new fits: the ring of an old one goes
    inspector.model.set_localizations(table, "stack", inspector.model.n_frames)
    assert len(viewer.layers[SELECTED_LAYER].data) == 0


def test_the_figure_follows_the_theme_and_keeps_its_colour_bars(fitted):
    viewer, inspector = fitted
    from napari.settings import get_settings
    from napari.utils.theme import get_theme

    theme = get_theme(get_settings().appearance.theme)
    background, text = theme.canvas.as_hex(), theme.text.as_hex()
    assert (background, text) == napari_colours()
    assert inspector.canvas.backgroundBrush().color() == pg.mkColor(background)
    items = None
    for row in range(3):
        inspector.table.selectRow(row)
        now = len(inspector.canvas.ci.items)
        items = now if items is None else items
        assert now == items == 8  # three titles, three images, two colour bars: none added on reselection
    data, fitted_model, residual = inspector._pictures
    assert tuple(data.levels) == tuple(fitted_model.levels)  # one scale for data and model
    assert tuple(inspector._colourbars[0].levels()) == tuple(data.levels)
    low, high = residual.levels
    assert low == -high == pytest.approx(-np.nanmax(np.abs(inspector.images["residual"])))
    assert inspector._colourbars[1].colorMap().name == "RdBu_r"
    np.testing.assert_array_equal(residual.image, inspector.images["residual"])
    assert [label.text for label in inspector.titles] == ["data (ADU)", "model (ADU)", "residual (ADU)"]
    inspector.model.update_parameters(camera_gain_adu_per_photon=2.0, camera_offset_adu=100.0)
    inspector.table.selectRow(3)
    assert inspector.titles[2].text == "residual (photons)"
    assert len(inspector.canvas.ci.items) == items
