"""The dock widgets driven as a user would, in a real napari viewer under Xvfb."""

import numpy as np
import pandas as pd
import pytest

from napari_mems_kin import analyze, localize, simulate
from napari_mems_kin._widgets import DetectWidget, FitWidget, TrajectoryWidget, get_model
from napari_mems_kin.detect import detect_frame

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, n_transients=0)


@pytest.fixture
def viewer_with_stack(make_napari_viewer):
    stack, truth = simulate("small", n_positions=12, seed=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    return viewer, stack, truth


def test_detect_previews_mask_and_rois_of_the_shown_frame(qtbot, viewer_with_stack):
    viewer, stack, truth = viewer_with_stack
    widget = DetectWidget(viewer)
    qtbot.addWidget(widget)
    assert widget.pixel_size.value == pytest.approx(PIXEL_NM)
    viewer.dims.set_current_step(0, 5)
    qtbot.waitUntil(lambda: "detection ROIs" in viewer.layers and len(viewer.layers["detection ROIs"].data) > 0,
                    timeout=5000)
    found = detect_frame(stack[5])
    assert len(viewer.layers["detection ROIs"].data) == found.n_rois == 6
    np.testing.assert_array_equal(viewer.layers["detection mask"].data > 0, found.mask)
    assert f"{found.n_rois} ROI(s)" in widget.status.value
    # a parameter change re-runs the preview: a huge minimum area leaves no ROI
    widget.min_area.value = 5000
    qtbot.waitUntil(lambda: len(viewer.layers["detection ROIs"].data) == 0, timeout=5000)
    assert widget.model.parameters["min_area"] == 5000


def test_fit_trajectory_and_export_equal_the_headless_analysis(qtbot, viewer_with_stack, tmp_path):
    viewer, stack, truth = viewer_with_stack
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.layer.value = "stack"
    with qtbot.waitSignal(fit.model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        fit.run_button.native.click()
    points = viewer.layers["fits"]
    expected = localize(stack, pixel_size_nm=PIXEL_NM)
    assert len(points.data) == len(expected) == len(truth.particles)
    pd.testing.assert_frame_equal(points.features.reset_index(drop=True), expected, check_dtype=False)
    np.testing.assert_allclose(points.data[:, 1:], expected[["y_px", "x_px"]].to_numpy())

    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    trajectory.run_button.native.click()
    result = trajectory.model.result
    assert result is not None and "step mean" in trajectory.summary.value
    assert "tracks" in viewer.layers
    # the plots hold the data: the step series shows every step
    series = trajectory.axes.flat[3].lines[0]
    assert len(series.get_xdata()) == result.summary["n_steps"]
    headless = analyze(stack, pixel_size_nm=PIXEL_NM)
    for name in ("poses", "steps"):
        pd.testing.assert_frame_equal(getattr(result, name), getattr(headless, name))
    for key in ("step_mean_nm", "sigma_x_nm", "curvature_rad_per_mm", "displacement_uncertainty_nm"):
        assert result.summary[key] == pytest.approx(headless.summary[key], rel=1e-12)

    out = tmp_path / "export"
    trajectory.folder.value = out
    trajectory.export_button.native.click()
    for name in ("localizations.csv", "poses.csv", "steps.csv", "summary.json"):
        assert (out / name).is_file()
    headless.save(tmp_path / "headless")
    for name in ("localizations.csv", "poses.csv", "steps.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(out / name), pd.read_csv(tmp_path / "headless" / name))
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(
        p.name for p in (tmp_path / "headless" / "figures").iterdir())
    # a second export does not overwrite without the box ticked
    before = (out / "summary.json").stat().st_mtime_ns
    trajectory.export_button.native.click()
    assert "already holds" in trajectory.status.value
    assert (out / "summary.json").stat().st_mtime_ns == before


def test_cancel_keeps_the_gui_responsive_and_changes_nothing(qtbot, make_napari_viewer):
    stack, _ = simulate("small", n_positions=300, seed=1, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": PIXEL_NM})
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.layer.value = "stack"
    fit.run_button.native.click()
    assert fit.worker is not None and fit.cancel_button.enabled
    ticks = []
    from qtpy.QtCore import QTimer

    timer = QTimer()
    timer.timeout.connect(lambda: ticks.append(1))
    timer.start(5)
    qtbot.waitUntil(lambda: len(ticks) >= 3, timeout=5000)  # the event loop runs while the worker works
    fit.cancel_button.native.click()
    qtbot.waitUntil(lambda: fit.worker is None, timeout=30000)
    timer.stop()
    assert "cancelled" in fit.status.value
    assert "fits" not in viewer.layers and get_model(viewer).localizations is None
    assert fit.run_button.enabled


def test_bad_input_is_a_notification_not_a_traceback(qtbot, make_napari_viewer):
    viewer = make_napari_viewer()
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.run_button.native.click()
    assert "no image layer" in fit.status.value
    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    trajectory.run_button.native.click()
    assert "run the Fit widget first" in trajectory.status.value
    trajectory.export_button.native.click()
    assert "nothing to export" in trajectory.status.value
    detect = DetectWidget(viewer)
    qtbot.addWidget(detect)
    detect.update_preview()
    assert "no image layer" in detect.status.value
    # a single RGB frame, then the layer removed while the widget uses it
    stack, _ = simulate("small", n_positions=1, seed=2, rgb=True, **QUIET)
    viewer.add_image(stack[0], name="rgb frame", rgb=True)
    detect.layer.value = "rgb frame"
    detect.update_preview()
    assert "ROI(s)" in detect.status.value
    viewer.layers.remove("rgb frame")
    detect.update_preview()
    assert "no image layer" in detect.status.value or "gone" in detect.status.value
