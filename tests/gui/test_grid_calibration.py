"""The Calibration tab's grid calibration (issue 27), driven as a user would in a real viewer: a grid
stack fitted in a worker, its residual vectors over the grid, calib.json saved and then in use
(pixel size, uncertainty, the analysis's distortion), and a bad file refused."""

import json

import numpy as np
import pytest

from napari_mems_kin import localize
from napari_mems_kin._widgets import CalibrationWidget, get_model
from napari_mems_kin._widgets._calibration import RESIDUALS_LAYER
from napari_mems_kin.calibration.correction import calibrated_positions_nm, read_calibration
from napari_mems_kin.simulation.grid import simulate_grid
from napari_mems_kin.simulation.simulator import simulate


@pytest.fixture
def viewer_with_grid(make_napari_viewer):
    grid, truth = simulate_grid(k1=1e-3, seed=2)
    viewer = make_napari_viewer()
    viewer.add_image(grid, name="grid", scale=(1, 47.0, 47.0), metadata={"pixel_size_nm": 47.0})
    return viewer, grid, truth


def test_calibrate_from_a_grid_shows_its_residuals_and_saved_it_is_used(qtbot, viewer_with_grid, tmp_path):
    viewer, grid, truth = viewer_with_grid
    widget = CalibrationWidget(viewer)
    qtbot.addWidget(widget)
    model = get_model(viewer)
    model.update_parameters(camera_offset_adu=100.0, camera_gain_adu_per_photon=2.0)
    panel = widget.grid
    panel.grid.value = "grid"
    panel.pitch.value = "2000"
    assert panel.start()
    assert not panel.run_button.enabled  # busy while the worker fits
    qtbot.waitUntil(lambda: panel.record is not None, timeout=120_000)
    record = panel.record
    assert record["pixel_size_nm"] == pytest.approx(46.82, abs=4 * record["pixel_size_uncertainty_nm"])
    assert record["distortion_model"] != "none" and "pixel size 46.8" in panel.status.value
    vectors = viewer.layers[RESIDUALS_LAYER]
    assert len(vectors.data) == 2 * record["n_points"]  # before and after, one a point
    assert panel.save_button.enabled
    path = tmp_path / "calib.json"
    panel.save_to(path)
    assert json.loads(path.read_text()) == json.loads(json.dumps(record))
    assert (tmp_path / "calib_residuals.png").stat().st_size > 1000
    params = model.parameters
    assert params.calibration == str(path) and params.pixel_size_nm == record["pixel_size_nm"]
    assert params.pixel_size_uncertainty_nm == record["pixel_size_uncertainty_nm"]
    assert "grid calibration calib.json" in widget.state.value and "from the grid calibration" in widget.state.value

    # a device imaged through the same optics: its analysis is the calibration's
    stack, _ = simulate("small", n_positions=12, field_shape_px=(400, 400), distortion_k1=1e-3, seed=6)
    table = localize(stack, pixel_size_nm=params.pixel_size_nm)
    model.set_localizations(table, "grid", len(stack), frame_shape_px=stack.shape[1:])
    result = model.analysis()()
    assert result.summary["calibration"]["file_sha256"] and result.summary["calibration"]["file"] == str(path)
    x_nm, y_nm = calibrated_positions_nm(read_calibration(path), table["x_px"], table["y_px"])
    np.testing.assert_allclose(result.localizations["x_nm"], x_nm, rtol=1e-12)  # undistorted and scaled
    np.testing.assert_allclose(result.localizations["y_nm"], y_nm, rtol=1e-12)
    model.set_localizations(table, "grid", len(stack), frame_shape_px=(300, 300))
    with pytest.raises(Exception, match="made on 400x400 px frames"):
        model.analysis()()
    # a pixel size typed while the calibration gives it is put back; cleared, the one before returns
    widget.parameters.set("pixel_size_nm", 50.0)
    assert model.parameters.pixel_size_nm == record["pixel_size_nm"]
    assert "grid calibration gives the pixel size" in panel.status.value
    widget.parameters.set("calibration", "none")
    assert model.parameters.calibration is None
    assert model.parameters.pixel_size_nm == 47.0 and model.parameters.pixel_size_uncertainty_nm == 0.0
    assert "read from the file" in widget.state.value
    # typed in (not saved here): taken with its pixel size and uncertainty
    widget.parameters.set("calibration", str(path))
    assert model.parameters.pixel_size_nm == record["pixel_size_nm"] and "from the grid" in widget.state.value
    # saving again beside an existing residual figure asks first: not replaced unasked
    assert not panel.save_to(path)
    assert "exists: not saved" in panel.status.value
    # a calibration made again and saved under the same name (replacing its figure): its numbers in use
    panel.record = {**panel.record, "pixel_size_uncertainty_nm": 2 * record["pixel_size_uncertainty_nm"]}
    assert panel.save_to(path, replace_figure=True)
    assert model.parameters.pixel_size_uncertainty_nm == 2 * record["pixel_size_uncertainty_nm"]


def test_a_bad_pitch_or_calibration_file_is_refused_and_the_one_before_kept(qtbot, viewer_with_grid, tmp_path):
    viewer, _, _ = viewer_with_grid
    widget = CalibrationWidget(viewer)
    qtbot.addWidget(widget)
    model = get_model(viewer)
    panel = widget.grid
    panel.pitch.value = "-3"
    assert not panel.start()
    assert "grid pitch '-3': give a positive number of nm" in panel.status.value
    bad = tmp_path / "not_a_calibration.json"
    bad.write_text(json.dumps({"kind": "something"}))
    size_before = model.parameters.pixel_size_nm
    widget.parameters.set("calibration", str(bad))
    assert model.parameters.calibration is None and model.parameters.pixel_size_nm == size_before
    assert "not a grid calibration" in panel.status.value
    assert np.isfinite(size_before)
