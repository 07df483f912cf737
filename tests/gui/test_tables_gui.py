"""Localization tables in napari: a Picasso file opens as a Points layer, and the Constellation,
Inspect and Trajectory tabs work on it with no image; a still bead sample shows the stage's
stability plots."""

import numpy as np
import pytest
from qtpy.QtWidgets import QApplication

from napari_mems_kin import Parameters, localize, simulate
from napari_mems_kin._widgets._common import idle
from napari_mems_kin._widgets._plots import STAGE_TAB
from napari_mems_kin.io.tables import read_localization_table, write_picasso_hdf5
from napari_mems_kin.pipeline import analyze_localizations
from napari_mems_kin.simulation.stability import simulate_stability_table

PIXEL_NM = 46.82


def settle(qtbot, ms: int = 200) -> None:
    qtbot.wait(ms)
    QApplication.processEvents()


def open_workspace(viewer):
    _, workspace = viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")
    return workspace


@pytest.fixture
def device_table(tmp_path):
    stack, truth = simulate(
        "small",
        n_positions=12,
        seed=3,
        jitter_nm=0.0,
        rotation_jitter_urad=0.0,
        device_rocking_urad=0.0,
        n_transients=0,
    )
    fits = localize(stack, pixel_size_nm=PIXEL_NM)
    fits = fits[fits["status"] == "converged"]
    path = write_picasso_hdf5(fits, tmp_path / "device_locs.hdf5", PIXEL_NM, len(stack), dtype=np.float64)
    return path, fits, len(stack)


def tab_titles(plots, visible=True):
    return [plots.tabs.tabText(i) for i in range(plots.tabs.count()) if plots.tabs.isTabVisible(i) == visible]


def test_a_picasso_table_opens_as_points_and_the_docks_work_without_an_image(qtbot, make_napari_viewer, device_table):
    path, fits, n_frames = device_table
    # a viewer whose fits are an image's keeps them: the table is shown beside them, not taken
    viewer = make_napari_viewer(show=True)
    viewer.add_image(np.zeros((n_frames, 8, 8), np.uint16), name="other stack")
    workspace = open_workspace(viewer)
    workspace.model.set_localizations(fits, "other stack", n_frames)  # as the Fit tab sets them
    viewer.open(str(path), plugin="napari-mems-kin")
    settle(qtbot)
    assert workspace.model.table is None and workspace.model.image_layer == "other stack"
    viewer = make_napari_viewer(show=True)
    workspace = open_workspace(viewer)
    layers = viewer.open(str(path), plugin="napari-mems-kin")
    settle(qtbot)
    layer = layers[0]
    assert (
        layer._type_string == "points"
        and layer.ndim == 3
        and not any(other._type_string == "image" for other in viewer.layers)
    )
    np.testing.assert_allclose(layer.scale, (1.0, PIXEL_NM, PIXEL_NM))
    model = workspace.model
    # the table is the fits, with its pixel size; the workspace went on to the Constellation tab
    assert model.localizations is not None and len(model.localizations) == len(fits)
    assert model.image_layer == layer.name and model.n_frames == n_frames and model.pixel_size_nm == PIXEL_NM
    assert workspace.tabs.tabText(workspace.tabs.currentIndex()) == "Constellation"
    selection = workspace.constellation.selection_layer()
    assert selection.ndim == 3 and np.allclose(selection.scale, layer.scale)  # drawn in the table's frames and pixels
    # the inspector lists the fits and shows where one is, saying it has no pixels
    inspector = workspace.inspector
    inspector.select_fit(int(model.localizations.index[5]))
    settle(qtbot)
    assert "no pixels to show" in inspector.status.value
    assert viewer.dims.current_step[0] == int(model.localizations.loc[model.localizations.index[5], "frame"])
    # a pixel size the table's nm positions were not made with is refused, saying why
    model.update_parameters(pixel_size_nm=50.0)
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    assert model.result is None and "these fits are a table's" in workspace.trajectory.status.value
    model.update_parameters(pixel_size_nm=PIXEL_NM)
    # Analyze: the same kinematics as from our own fits, with the table's provenance
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    result = model.result
    assert result is not None, workspace.trajectory.status.value
    assert result.summary["input_format"] == "picasso" and result.summary["mode"] == "actuator"
    direct = analyze_localizations(
        read_localization_table(path).table, Parameters(pixel_size_nm=PIXEL_NM), np.arange(n_frames)
    )
    np.testing.assert_allclose(result.steps["distance_nm"], direct.steps["distance_nm"], atol=1e-9)
    plots = workspace.show_plots()
    settle(qtbot)
    assert STAGE_TAB in tab_titles(plots, visible=False) and "Steps and rests" in tab_titles(plots)
    assert len(plots.scatters["steps"].data) == result.summary["n_steps"]


def test_a_still_bead_table_shows_the_stage_stability(qtbot, make_napari_viewer, tmp_path):
    table, _ = simulate_stability_table(
        n_beads=15,
        n_frames=120,
        drift_nm_per_frame=(0.5, -0.3),
        random_walk_nm=0.5,
        jitter_nm=2.0,
        drop_fraction=0.1,
        spurious_fraction=0.05,
        seed=2,
    )
    path = write_picasso_hdf5(table.drop(columns="bead"), tmp_path / "beads_locs.hdf5", 100.0, 120, dtype=np.float64)
    viewer = make_napari_viewer(show=True)
    workspace = open_workspace(viewer)
    viewer.open(str(path), plugin="napari-mems-kin")
    settle(qtbot)
    workspace.model.update_parameters(frame_interval_s=0.5)
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    result = workspace.model.result
    assert result is not None and result.summary["mode"] == "stability", workspace.trajectory.status.value
    assert "stability (no steps)" in workspace.trajectory.status.value
    text = workspace.trajectory.summary.value
    assert "drift x" in text and "nm/min" in text and "jitter x: " in text and "precision x (propagated)" in text
    tracks = viewer.layers["tracks"]  # the stage's tracks drawn in their own colour, with the legend
    from napari_mems_kin._widgets._common import ROLE_CODES, text_overlay, tracks_legend

    stage = tracks.features["role"].to_numpy() == ROLE_CODES["stage"]
    assert stage.any() and (np.asarray(tracks.track_colors)[stage][:, 3] > 0).all()
    assert "stage lime" in text_overlay(viewer).text and text_overlay(viewer).text == tracks_legend(result)
    plots = workspace.show_plots()
    settle(qtbot)
    assert tab_titles(plots) == ["Trajectory", STAGE_TAB, "Focus", "Summary"]
    assert plots.tabs.tabText(plots.tabs.currentIndex()) in ("Trajectory", STAGE_TAB)
    titles = [plots.tabs.tabText(i) for i in range(plots.tabs.count())]
    plots.tabs.setCurrentIndex(titles.index(STAGE_TAB))  # a tab is drawn when first shown
    assert len(plots.scatters["stage_x"].data) == 120
    allan = plots.plots["stage_allan"]
    curves = [item for item in allan.listDataItems()]
    assert len(curves) >= 4  # x and y, their intervals, and the white-noise slopes
    tau = 10 ** curves[0].getData()[0]  # log axes: the items hold log10(tau)
    np.testing.assert_allclose(tau, [a["tau_s"] for a in result.summary["stage_allan_deviation"]])


def test_a_thunderstorm_table_without_pixel_size_is_taken_once_calibrated(
    qtbot, make_napari_viewer, tmp_path, device_table
):
    """A ThunderSTORM CSV has no pixel size: it opens in nm, the workspace asks for the pixel size
    (Calibration tab), and once it is entered the table is read on pixels and becomes the fits."""
    from napari_mems_kin.io.tables import write_thunderstorm_csv

    _, fits, n_frames = device_table
    path = write_thunderstorm_csv(fits, tmp_path / "device.csv", PIXEL_NM)
    viewer = make_napari_viewer(show=True)
    workspace = open_workspace(viewer)
    layer = viewer.open(str(path), plugin="napari-mems-kin")[0]
    settle(qtbot)
    assert workspace.model.localizations is None and layer.metadata["localization_table"] is None
    assert workspace.tabs.tabText(workspace.tabs.currentIndex()) == "Calibration"
    workspace.model.update_parameters(pixel_size_nm=PIXEL_NM)  # as the Calibration tab sets it
    settle(qtbot)
    model = workspace.model
    assert model.table is not None and model.image_layer == layer.name and len(model.localizations) == len(fits)
    np.testing.assert_allclose(layer.scale, (1.0, PIXEL_NM, PIXEL_NM))
    np.testing.assert_allclose(layer.data[:, 2], fits["x_px"], atol=1e-9)  # on pixels now, as an image's fits
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    assert model.result is not None and model.result.summary["input_format"] == "thunderstorm"


def test_a_thunderstorm_table_opened_before_the_dock_is_taken_once_calibrated(
    qtbot, make_napari_viewer, tmp_path, device_table
):
    """The table first, then the workspace, then the pixel size: the table becomes the fits all the same."""
    from napari_mems_kin.io.tables import write_thunderstorm_csv

    _, fits, _ = device_table
    path = write_thunderstorm_csv(fits, tmp_path / "device.csv", PIXEL_NM)
    viewer = make_napari_viewer(show=True)
    layer = viewer.open(str(path), plugin="napari-mems-kin")[0]
    settle(qtbot)
    workspace = open_workspace(viewer)
    settle(qtbot)
    assert workspace.model.localizations is None
    workspace.calibration.parameters.set("pixel_size_nm", str(PIXEL_NM))
    settle(qtbot)
    model = workspace.model
    assert model.table is not None and model.image_layer == layer.name and len(model.localizations) == len(fits)
