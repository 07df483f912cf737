"""The dock widgets driven as a user would, in a real napari viewer under Xvfb."""

import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import analyze, localize, simulate
from napari_mems_kin._widgets import (
    CalibrationWidget,
    ConstellationWidget,
    DetectWidget,
    FitWidget,
    InspectorWidget,
    PlotsWidget,
    TrajectoryWidget,
    get_model,
)
from napari_mems_kin._widgets._common import idle
from napari_mems_kin.localization.detection import detect_frame

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


@pytest.fixture
def viewer_with_stack(make_napari_viewer):
    stack, truth = simulate("small", n_positions=12, seed=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    return viewer, stack, truth


def test_detect_previews_mask_and_rois_of_the_shown_frame(qtbot, viewer_with_stack):
    viewer, stack, truth = viewer_with_stack
    calibration = CalibrationWidget(viewer)
    qtbot.addWidget(calibration)
    assert float(calibration.parameters["pixel_size_nm"].value) == pytest.approx(PIXEL_NM)
    assert calibration.model.parameters.pixel_size_nm == pytest.approx(PIXEL_NM)
    assert "read from the file" in calibration.state.value
    widget = DetectWidget(viewer)
    qtbot.addWidget(widget)
    viewer.dims.set_current_step(0, 5)
    qtbot.waitUntil(
        lambda: "detection ROIs" in viewer.layers and len(viewer.layers["detection ROIs"].data) > 0, timeout=5000
    )
    found = detect_frame(stack[5])
    assert len(viewer.layers["detection ROIs"].data) == found.n_rois == 6
    np.testing.assert_array_equal(viewer.layers["detection mask"].data > 0, found.mask)
    assert f"{found.n_rois} ROI(s)" in widget.status.value
    # a parameter change re-runs the preview: a huge minimum area leaves no ROI
    widget.parameters.set("min_area", 5000)
    qtbot.waitUntil(lambda: len(viewer.layers["detection ROIs"].data) == 0, timeout=5000)
    assert widget.model.parameters.min_area == 5000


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
    # every fit's ROI outlined (four edges) on its own frame: napari shows frame 3's on frame 3
    qtbot.waitUntil(idle, timeout=5000)  # drawn at a turn of its own
    rois = viewer.layers["fit ROIs"].data
    assert len(rois) == 4 * len(expected) and (rois[:, 0, 0] == 3).sum() == 4 * (expected["frame"] == 3).sum()
    first = expected.iloc[0]
    corners = rois[rois[:, 0, 0] == first["frame"]][:, 0, 1:] + 0.5  # (y, x) starts of the edges, in pixels
    assert [first["roi_y0"], first["roi_x0"]] in corners.tolist() and [
        first["roi_y1"],
        first["roi_x1"],
    ] in corners.tolist()
    # the writer saves the Points layer with every fit column
    saved = points.save(str(tmp_path / "fits.csv"), plugin="napari-mems-kin")
    pd.testing.assert_frame_equal(
        pd.read_csv(saved[0]), pd.read_csv(pd.io.common.StringIO(expected.to_csv(index=False)))
    )

    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    result = trajectory.model.result
    assert result is not None and "step mean" in trajectory.summary.value
    # the uncertainty budget: a row per component and a combined row per measurand
    budgets = result.summary["uncertainty_budget"]
    assert trajectory.budget.rowCount() == sum(len(b["components"]) + 1 for b in budgets.values())
    combined = [r for r in range(trajectory.budget.rowCount()) if "combined" in trajectory.budget.item(r, 1).text()]
    assert len(combined) == 3
    u_c = budgets["step_mean"]["combined_standard_uncertainty"]
    assert trajectory.budget.item(combined[0], 3).text() == f"{u_c:.3g}"
    assert f"± {result.summary['step_mean_combined_uncertainty_nm']:.2g}" in trajectory.summary.value
    assert result.summary["n_steps"] < 100 and "approximate intervals (step mean" in trajectory.summary.value
    assert "tracks" in viewer.layers
    # Plan: from the run analysed, then from a described design, as the command line gives them
    from napari_mems_kin.plan import Design, plan_design, plan_from_summary

    trajectory.plan.source.value = "the run analysed"
    assert not trajectory.plan.design_box.visible
    trajectory.plan.target_step.value = 0.5
    plan = trajectory.plan.predict()
    assert json.dumps(plan) == json.dumps(plan_from_summary(result.summary, target_step_se_nm=0.5))  # NaN too
    assert "positions for a mean step SE of 0.5 nm" in trajectory.plan.output.value
    trajectory.plan.source.value = "a described design"
    trajectory.plan.controls["n_particles"].value = 4
    trajectory.plan.controls["jitter_nm"].value = 2.0
    plan = trajectory.plan.predict()
    assert json.dumps(plan) == json.dumps(plan_design(Design(n_particles=4, jitter_nm=2.0), target_step_se_nm=0.5))
    assert "dominant: translation stage jitter" in trajectory.plan.output.value
    # the plots hold the data: the step series shows every step
    plots = PlotsWidget(viewer)
    qtbot.addWidget(plots)
    assert len(plots.scatters["steps"].data) == result.summary["n_steps"]
    headless = analyze(stack, pixel_size_nm=PIXEL_NM)
    for name in ("poses", "steps"):  # to the fit's tolerance (see test_batch), in nm and urad
        pd.testing.assert_frame_equal(getattr(result, name), getattr(headless, name), rtol=1e-6, atol=1e-3)
    for key in ("step_mean_nm", "sigma_x_nm", "curvature_rad_per_mm", "displacement_uncertainty_nm"):
        assert result.summary[key] == pytest.approx(headless.summary[key], rel=1e-6)

    out = tmp_path / "export"
    trajectory.folder.value = out
    trajectory.export_button.native.click()
    # theta's rest pairs scatter beyond the fits' errors (chi2/dof 2.3 over 12): flagged, so it asks first
    assert "press Export again" in trajectory.status.value and not out.exists()
    trajectory.export_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    for name in ("localizations.csv", "poses.csv", "steps.csv", "summary.json"):
        assert (out / name).is_file()
    headless.save(tmp_path / "headless")
    for name in ("localizations.csv", "poses.csv", "steps.csv"):
        pd.testing.assert_frame_equal(
            pd.read_csv(out / name), pd.read_csv(tmp_path / "headless" / name), rtol=1e-6, atol=1e-6
        )
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(
        p.name for p in (tmp_path / "headless" / "figures").iterdir()
    )
    # parameters round-trip through a file
    trajectory.parameter_file.value = tmp_path / "session.json"
    trajectory.save_button.native.click()
    saved_parameters = json.loads((tmp_path / "session.json").read_text())
    assert saved_parameters["frames_per_position"] == 2 and saved_parameters["pixel_size_nm"] == PIXEL_NM
    trajectory.parameters.set("frames_per_position", 5)
    assert trajectory.model.parameters.frames_per_position == 5
    trajectory.load_button.native.click()
    assert trajectory.parameters["frames_per_position"].value == 2 == trajectory.model.parameters.frames_per_position
    # a second export does not overwrite without the box ticked
    before = (out / "summary.json").stat().st_mtime_ns
    trajectory.export_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "already holds" in trajectory.status.value
    assert (out / "summary.json").stat().st_mtime_ns == before
    # the report: report.html in the export folder, never over an earlier one without the box
    trajectory.report_button.native.click()
    assert "press Export report again" in trajectory.status.value  # asked once for this result
    trajectory.report_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "report written" in trajectory.status.value, trajectory.status.value
    text = (out / "report.html").read_text(encoding="utf-8")
    assert "<title>" in text and text.count("data:image/png;base64,") == 6  # the contract's five and the PSF
    written = (out / "report.html").stat().st_mtime_ns
    trajectory.report_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "already holds report.html" in trajectory.status.value and "--force" not in trajectory.status.value
    assert (out / "report.html").stat().st_mtime_ns == written
    trajectory.overwrite.value = True
    trajectory.report_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "report written" in trajectory.status.value
    assert (out / "report.html").stat().st_mtime_ns != written and (out / "summary.json").stat().st_mtime_ns == before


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
    qtbot.waitUntil(idle, timeout=60000)
    assert "press Fit first" in trajectory.status.value
    trajectory.export_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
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


def run_fit(qtbot, viewer, layer="stack"):
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.layer.value = layer
    with qtbot.waitSignal(fit.model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        fit.run_button.native.click()
    return fit


def test_constellation_from_a_drawn_rectangle_and_selected_points(qtbot, make_napari_viewer, tmp_path):
    stack, truth = simulate("small", n_positions=12, seed=5, n_reference=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": PIXEL_NM})
    run_fit(qtbot, viewer)
    widget = ConstellationWidget(viewer)
    qtbot.addWidget(widget)
    first = truth.particles[truth.particles["frame"] == 0]
    device = first[first["role"] == "device"]
    corners = np.array(
        [[device["y_px"].min() - 8, device["x_px"].min() - 8], [device["y_px"].max() + 8, device["x_px"].max() + 8]]
    )
    widget.selection_layer().add_rectangles(corners)
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    region = widget.model.parameters.device_roi
    assert len(region) == 4 and widget.model.result.summary["n_device_particles"] == 6
    assert len(widget.selection_layer().data) == 0
    # references: the fits of frame 0 that are not in the device, selected as points
    fits = viewer.layers["fits"]
    features = fits.features
    in_frame = features.index[(features["frame"] == 0)].to_numpy()
    references = [
        i
        for i in in_frame
        if not (
            corners[0, 1] <= features.loc[i, "x_px"] <= corners[1, 1]
            and corners[0, 0] <= features.loc[i, "y_px"] <= corners[1, 0]
        )
    ]
    assert len(references) == 3
    fits.selected_data = set(references)
    widget.reference_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    summary = widget.model.result.summary
    assert summary["n_reference_particles"] == 3 and summary["drift_corrected"]
    assert "tracks" in viewer.layers
    roles = set(viewer.layers["tracks"].features["role"])
    assert roles == {0.0, 1.0}
    headless = analyze(
        stack, pixel_size_nm=PIXEL_NM, device_roi=region, reference_rois=widget.model.parameters.reference_rois
    )
    pd.testing.assert_frame_equal(widget.model.result.poses, headless.poses, rtol=1e-6, atol=1e-3)
    # the parameters saved for a headless re-run give the same numbers through the CLI
    from napari_mems_kin.cli import main

    widget.model.save_parameters(tmp_path / "params.json")
    tifffile.imwrite(tmp_path / "stack.tif", stack)  # a plain TIFF: the pitch comes from the parameters
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "stack.tif"),
                "--out",
                str(tmp_path / "out"),
                "--params",
                str(tmp_path / "params.json"),
                "--no-figures",
            ]
        )
        == 0
    )
    rerun = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert rerun["n_reference_particles"] == 3
    assert rerun["step_mean_nm"] == pytest.approx(summary["step_mean_nm"])


def test_inspector_shows_a_flagged_fit_and_excluding_it_updates_the_analysis(qtbot, viewer_with_stack):
    viewer, stack, truth = viewer_with_stack
    row = truth.particles.iloc[20]
    data = stack.astype(np.float64)
    data[row.frame, int(round(row.y_px)), int(round(row.x_px))] = np.inf  # one fit is flagged nonfinite
    viewer.layers["stack"].data = data
    run_fit(qtbot, viewer)
    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    inspector = InspectorWidget(viewer)
    qtbot.addWidget(inspector)
    assert inspector.table.rowCount() == 1
    inspector.table.selectRow(0)
    assert viewer.dims.current_step[0] == row.frame
    assert set(inspector.images) == {"data", "model", "residual"}
    np.testing.assert_allclose(inspector.images["residual"], inspector.images["data"] - inspector.images["model"])
    inspector.flagged_only.value = False
    assert inspector.table.rowCount() == len(truth.particles)
    # exclude a converged fit: the analysis reruns without it
    inspector.table.sortItems(0)
    inspector.table.selectRow(0)
    label = inspector.selected_label()
    inspector.exclude_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)  # the analysis reruns in a worker
    assert label in get_model(viewer).excluded
    assert trajectory.model.result.localizations.loc[label, "status"] == "excluded"
    assert inspector.select_fit(label)
    inspector.exclude_button.native.click()  # and included again
    qtbot.waitUntil(idle, timeout=60000)
    assert label not in get_model(viewer).excluded
    assert trajectory.model.result.localizations.loc[label, "status"] == "converged"


def test_single_frame_rgb_stack_and_a_layer_removed_mid_fit(qtbot, make_napari_viewer):
    viewer = make_napari_viewer()
    stack, truth = simulate("small", n_positions=3, seed=7, rgb=True, **QUIET)
    viewer.add_image(stack, name="rgb", rgb=True, metadata={"pixel_size_nm": PIXEL_NM})
    fit = run_fit(qtbot, viewer, "rgb")
    assert len(viewer.layers["fits"].data) == len(truth.particles)  # green channel by default
    # a single grey frame
    viewer.add_image(stack[0, ..., 1], name="frame")
    fit = run_fit(qtbot, viewer, "frame")
    assert set(viewer.layers["fits"].features["frame"]) == {0}
    # the image layer removed while the fit runs: the fit finishes on its data, nothing breaks
    long_stack, _ = simulate("small", n_positions=60, seed=8, **QUIET)
    viewer.add_image(long_stack, name="long", metadata={"pixel_size_nm": PIXEL_NM})
    fit.layer.value = "long"
    fit.run_button.native.click()
    viewer.layers.remove("long")
    qtbot.waitUntil(lambda: fit.worker is None, timeout=60000)
    assert len(viewer.layers["fits"].data) == len(long_stack) * 6
    inspector = InspectorWidget(viewer)
    qtbot.addWidget(inspector)
    inspector.flagged_only.value = False
    inspector.table.selectRow(0)
    assert "gone" in inspector.status.value


def test_empty_and_failing_fits_keep_the_earlier_fits(qtbot, viewer_with_stack, tmp_path):
    viewer, stack, truth = viewer_with_stack
    fit = run_fit(qtbot, viewer)
    before = get_model(viewer).localizations
    viewer.add_image(np.full((3, 40, 40), 100, np.uint16), name="blank")
    fit.layer.value = "blank"
    fit.run_button.native.click()
    qtbot.waitUntil(lambda: fit.worker is None, timeout=30000)
    assert "no particles were found" in fit.status.value
    assert get_model(viewer).localizations is before and len(viewer.layers["fits"].data) == len(before)
    # a stack whose pages fail to read half way (as a truncated, lazily read file does)
    import dask
    import dask.array as da

    def page(index):
        if index == 70:
            raise OSError("page 70 is truncated")
        return stack[index % len(stack)]

    lazy = da.stack([da.from_delayed(dask.delayed(page)(i), stack.shape[1:], stack.dtype) for i in range(100)])
    viewer.add_image(lazy, name="truncated", metadata={"pixel_size_nm": PIXEL_NM})
    fit.layer.value = "truncated"
    fit.run_button.native.click()
    qtbot.waitUntil(lambda: fit.worker is None, timeout=60000)
    assert "the fit failed" in fit.status.value and "truncated" in fit.status.value
    assert get_model(viewer).localizations is before and fit.run_button.enabled
    # a parameter file with nonsense in it is refused whole
    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    (tmp_path / "bad.json").write_text(json.dumps({"frames_per_position": "x", "k": 3.0}))
    trajectory.parameter_file.value = tmp_path / "bad.json"
    trajectory.load_button.native.click()
    assert "whole number" in trajectory.status.value and get_model(viewer).parameters.k != 3.0


def test_overlays_follow_the_image_scale_and_translate_also_for_rgb(qtbot, make_napari_viewer):
    stack, truth = simulate("small", n_positions=2, seed=2, rgb=True, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="rgb", rgb=True, scale=(1, 2, 3), translate=(0, 10, 20))
    detect = DetectWidget(viewer)
    qtbot.addWidget(detect)
    detect.layer.value = "rgb"
    detect.update_preview()
    for name in ("detection mask", "detection ROIs"):
        np.testing.assert_allclose(viewer.layers[name].scale, (2, 3))
        np.testing.assert_allclose(viewer.layers[name].translate, (10, 20))
    get_model(viewer).update_parameters(pixel_size_nm=PIXEL_NM)
    run_fit(qtbot, viewer, "rgb")
    np.testing.assert_allclose(viewer.layers["fits"].scale, (1, 2, 3))
    np.testing.assert_allclose(viewer.layers["fits"].translate, (0, 10, 20))


def test_calibration_says_uncalibrated_until_gain_and_offset_are_given(qtbot, viewer_with_stack):
    viewer, stack, truth = viewer_with_stack
    widget = CalibrationWidget(viewer)
    qtbot.addWidget(widget)
    assert "uncalibrated" in widget.state.value
    widget.parameters.set("camera_gain_adu_per_photon", 1.0)
    assert "uncalibrated" in widget.state.value  # the offset is still unknown
    widget.parameters.set("camera_offset_adu", 0.0)
    assert "uncalibrated" not in widget.state.value and get_model(viewer).parameters.calibrated
    assert "gain 1 ADU/photon" in widget.state.value
