"""Every parameter set in the widgets, saved, and re-run headless: the same analysis."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from napari_mems_kin import Parameters, simulate
from napari_mems_kin._widgets import (
    CalibrationWidget,
    ConstellationWidget,
    DetectWidget,
    FitWidget,
    InspectorWidget,
    TrajectoryWidget,
    get_model,
)
from napari_mems_kin._widgets._common import idle
from napari_mems_kin.cli import main

PIXEL_NM = 46.82
FIELDS = [f.name for f in dataclasses.fields(Parameters)]


def test_every_field_of_the_model_has_a_widget(qtbot, make_napari_viewer):
    viewer = make_napari_viewer()
    widgets = [
        cls(viewer)
        for cls in (CalibrationWidget, DetectWidget, FitWidget, ConstellationWidget, InspectorWidget, TrajectoryWidget)
    ]
    shown = []
    for widget in widgets:
        qtbot.addWidget(widget)
        controls = getattr(widget, "parameters", None)
        names = list(controls.widgets) if controls is not None else list(widget.parameter_names)
        shown += names
    assert sorted(shown) == sorted(FIELDS)  # each field in exactly one widget


def test_every_parameter_set_in_the_gui_re_runs_headless_identically(qtbot, make_napari_viewer, tmp_path):
    stack, truth = simulate(
        "small",
        n_positions=20,
        seed=9,
        frames_per_position=3,
        n_reference=3,
        jitter_nm=0.0,
        rotation_jitter_urad=0.0,
        device_rocking_urad=0.0,
        n_transients=0,
    )
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": PIXEL_NM})
    first = truth.particles[truth.particles["frame"] == 3]
    device, reference = first[first["role"] == "device"], first[first["role"] == "reference"]

    def box(points, pad=10):
        return (
            float(np.floor(points["x_px"].min() - pad)),
            float(np.floor(points["y_px"].min() - pad)),
            float(np.ceil(points["x_px"].max() + pad)),
            float(np.ceil(points["y_px"].max() + pad)),
        )

    values = {
        # Calibration, and Detect: Step 1
        "pixel_size_nm": 46.8,
        "pixel_size_uncertainty_nm": 0.2,
        "camera_offset_adu": 1.5,
        "camera_gain_adu_per_photon": 1.1,
        "calibration": None,  # a grid calibration sets the pixel size: its round trip is test_grid_calibration's
        "channel": "gray",
        "threshold": "global",
        "significance": 7.0,
        "background_tile_px": 24,
        "k": 4.5,
        "min_area": 8,
        "connectivity": 4,
        "background": "mean",
        "absolute_threshold": 700.0,
        "margin_px": 3,
        "exclude_edge": True,
        "hot_pixel_factor": None,
        # Fit: Steps 2-3
        "estimator": "wlsq",
        "psf": "integrated",
        "xtol": 2e-6,
        "ftol": 2e-6,
        "max_iterations": 80,
        "frames": (3, 57),
        "saturation_adu": 60000.0,
        "sigma_tolerance": 0.6,
        "merged_area_factor": 2.5,
        "batch_frames": 7,
        # Constellation
        "device_roi": box(device),
        "reference_rois": (box(reference, pad=4),),
        "roi_frame": 3,
        "bodies": (("nowhere", (0.0, 0.0, 2.0, 2.0)),),  # a named body drawn over no particle: left out, noted
        "substrate": "substrate",  # the references drawn
        "relative": (("substrate", "device"),),
        "registration": "icp",
        # Trajectory
        "frames_per_position": 3,
        "phase": 0,
        "reference_correction": "rigid",
        "weighting": "none",
        "max_link_distance_nm": 450.0,
        "mode": "actuator",
        "frame_interval_s": 0.25,
        "first_n": 12,
        "transient_fraction": 0.4,
        "transient_min_steps": 3,
    }
    calibration = CalibrationWidget(viewer)
    detect = DetectWidget(viewer)
    fit = FitWidget(viewer)
    constellation = ConstellationWidget(viewer)
    trajectory = TrajectoryWidget(viewer)
    inspector = InspectorWidget(viewer)
    for widget in (calibration, detect, fit, constellation, trajectory, inspector):
        qtbot.addWidget(widget)
    calibration.layer.value = detect.layer.value = fit.layer.value = "stack"
    for widget in (calibration, detect, fit, constellation, trajectory):
        for name in widget.parameters.widgets:
            widget.parameters.set(name, values[name])
    model = get_model(viewer)
    for name, value in values.items():
        assert getattr(model.parameters, name) == Parameters(**{name: value}).__getattribute__(name), name
    with qtbot.waitSignal(model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        fit.run_button.native.click()
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert model.result is not None, trajectory.status.value
    # two fits excluded in the inspector
    inspector.flagged_only.value = False
    excluded = []
    for row in (0, 7):
        inspector.table.selectRow(row)
        excluded.append(inspector.selected_label())
        inspector.exclude_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)  # the analysis reruns in a worker
    assert model.excluded == set(excluded) and len(model.parameters.excluded_fits) == 2
    assert (model.result.localizations["status"] == "excluded").sum() == 2
    # every field now differs from its default (but the grid calibration, round-tripped in test_grid_calibration)
    assert set(model.parameters.changed()) == set(FIELDS) - {"calibration"}

    trajectory.folder.value = tmp_path / "gui"
    trajectory.export_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    trajectory.parameter_file.value = tmp_path / "session.json"
    trajectory.save_button.native.click()
    saved = json.loads((tmp_path / "session.json").read_text())
    assert set(saved) == set(FIELDS)

    tifffile.imwrite(tmp_path / "stack.tif", stack)  # a plain TIFF: the pitch comes from the parameters
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "stack.tif"),
                "--out",
                str(tmp_path / "headless"),
                "--params",
                str(tmp_path / "session.json"),
                "--no-figures",
            ]
        )
        == 0
    )
    for name in ("localizations.csv", "poses.csv", "steps.csv"):
        gui, headless = pd.read_csv(tmp_path / "gui" / name), pd.read_csv(tmp_path / "headless" / name)
        pd.testing.assert_frame_equal(gui, headless, rtol=1e-6, atol=1e-3)  # the fit's tolerance, see test_regression
    gui_summary = json.loads((tmp_path / "gui" / "summary.json").read_text())
    headless_summary = json.loads((tmp_path / "headless" / "summary.json").read_text())
    assert gui_summary["parameters"] == headless_summary["parameters"]
    assert set(FIELDS) <= set(headless_summary["parameters"])
    assert headless_summary["n_device_particles"] == 6 and headless_summary["n_reference_particles"] == 3
    for key in ("step_mean_nm", "sigma_x_nm", "displacement_uncertainty_nm"):
        assert gui_summary[key] == pytest.approx(headless_summary[key], rel=1e-4)

    # loading the file again, after changes, shows it in every widget and in the preview
    detect.parameters.set("absolute_threshold", None)
    detect.parameters.set("k", 7.0)
    trajectory.parameters.set("first_n", 50)
    trajectory.load_button.native.click()
    assert model.parameters == Parameters.from_mapping(saved)
    assert detect.parameters["k"].value == "4.5" and detect.parameters["absolute_threshold"].value == "700.0"
    assert trajectory.parameters["first_n"].value == 12 and detect.parameters["connectivity"].value == 4
    qtbot.waitUntil(lambda: "t = 700" in detect.status.value, timeout=5000)
