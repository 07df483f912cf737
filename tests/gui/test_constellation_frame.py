"""A constellation drawn on a later frame is read on that frame (the issue: a device rectangle drawn
on frame 40 was read as first-frame coordinates: 1 device particle, rotation and curvature NaN)."""

import numpy as np
import pytest

from napari_mems_kin import simulate
from napari_mems_kin._widgets import ConstellationWidget, FitWidget
from napari_mems_kin._widgets._common import idle, in_gui_words
from napari_mems_kin._widgets._constellation import SELECTION_LAYER
from napari_mems_kin.errors import InputError
from napari_mems_kin.kinematics.tracks import in_region

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)
#: 42 frames; the device (3 um across) travels ~6 um by frame 40, so its frame-40 box is empty on frame 0
TRAVELLING = dict(
    n_positions=21, seed=3, step_mean_nm=300.0, constellation_diameter_nm=3000.0, min_separation_nm=800.0, **QUIET
)


@pytest.fixture
def fitted(qtbot, make_napari_viewer):
    stack, truth = simulate("small", **TRAVELLING)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    widget = ConstellationWidget(viewer)  # made before the fit: its selection layer is 2-D until then
    qtbot.addWidget(widget)
    assert widget.selection_layer().ndim == 2
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.layer.value = "stack"
    with qtbot.waitSignal(fit.model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        fit.run_button.native.click()
    qtbot.waitUntil(lambda: fit.worker is None, timeout=60000)
    return viewer, widget, truth


def device_box(truth, frame, pad=5.0):
    on = truth.particles[(truth.particles["frame"] == frame) & (truth.particles["role"] == "device")]
    return on, (on["y_px"].min() - pad, on["x_px"].min() - pad, on["y_px"].max() + pad, on["x_px"].max() + pad)


def rectangle(frame, box):
    y0, x0, y1, x1 = box
    return np.array([[frame, y0, x0], [frame, y0, x1], [frame, y1, x1], [frame, y1, x0]], np.float64)


def test_a_rectangle_drawn_on_frame_40_selects_the_particles_as_they_are_on_frame_40(qtbot, fitted):
    viewer, widget, truth = fitted
    layer = widget.selection_layer()
    assert layer.ndim == 3 and tuple(layer.scale) == (1.0, PIXEL_NM, PIXEL_NM)  # the fitted image's time axis
    device, box = device_box(truth, 40)
    start = truth.particles[truth.particles["frame"] == 0]
    inside_at_start = (
        (start["y_px"] >= box[0]) & (start["y_px"] <= box[2]) & (start["x_px"] >= box[1]) & (start["x_px"] <= box[3])
    )
    assert not inside_at_start.any()  # read on frame 0, the rectangle would hold nothing
    layer.add_rectangles(rectangle(40, box + np.array([0.123456789, 0, 0, 0])))
    layer.mode = "add_rectangle"
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    params = widget.model.parameters
    assert params.roi_frame == 40 and params.device_roi is not None, widget.status.value
    region = np.asarray(params.device_roi, np.float64)
    np.testing.assert_array_equal(region, np.round(region, 1))  # the region fields to 0.1 px
    # the selection layer and its tool stay chosen for the next region (the tracks drawn took them)
    assert (
        viewer.layers.selection.active is widget.selection_layer() and widget.selection_layer().mode == "add_rectangle"
    )
    summary = widget.model.result.summary
    assert summary["n_device_particles"] == len(device) == 6
    assert np.isfinite(summary["rotation_per_step_mean_urad"]) and np.isfinite(summary["curvature_rad_per_mm"])
    table = widget.model.result.localizations
    on_40 = table[(table["frame"] == 40) & (table["role"] == "device")]
    assert len(on_40) == 6
    assert len(widget.selection_layer().data) == 0  # used: cleared
    assert widget.parameters["roi_frame"].value == "40"
    # Automatic roles starts over: no region, no frame
    widget.automatic_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert widget.model.parameters.roi_frame is None and widget.model.parameters.device_roi is None


def test_shapes_on_two_frames_are_refused(qtbot, fitted):
    viewer, widget, truth = fitted
    layer = widget.selection_layer()
    _, box3 = device_box(truth, 3)
    _, box40 = device_box(truth, 40)
    layer.add_rectangles(rectangle(3, box3))
    layer.add_rectangles(rectangle(40, box40))
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert (
        "the shapes were drawn on frames 3 and 40: draw the device and reference regions on one frame"
        in widget.status.value
    )
    assert widget.model.parameters.device_roi is None and widget.model.parameters.roi_frame is None
    assert len(widget.selection_layer().data) == 2  # kept, to mend


def test_references_on_another_frame_than_the_device_are_refused(qtbot, fitted):
    viewer, widget, truth = fitted
    layer = widget.selection_layer()
    _, box = device_box(truth, 40)
    layer.add_rectangles(rectangle(40, box))
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert widget.model.parameters.roi_frame == 40
    # references selected as fit points of frame 3: not the frame of the device region
    fits = viewer.layers["fits"]
    fits.selected_data = set(np.flatnonzero(fits.features["frame"].to_numpy() == 3)[:2])
    widget.reference_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    message = widget.status.value
    assert "'device region (px)' is on frame 40 and this selection is on frame 3" in message, message
    assert "draw the reference regions on frame 40" in message and "Automatic roles" in message
    assert widget.model.parameters.reference_rois == () and widget.model.parameters.roi_frame == 40
    # selected points on two frames
    fits.selected_data = {int(np.flatnonzero(fits.features["frame"].to_numpy() == f)[0]) for f in (3, 40)}
    widget.reference_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "the selected points are on frames 3 and 40" in widget.status.value


def test_a_2d_selection_layer_becomes_3d_with_its_shapes_on_the_shown_frame(qtbot, make_napari_viewer):
    stack, truth = simulate("small", n_positions=3, seed=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": PIXEL_NM})
    widget = ConstellationWidget(viewer)
    qtbot.addWidget(widget)
    layer = widget.selection_layer()
    assert layer.ndim == 2
    layer.add_rectangles(np.array([[10.0, 20.0], [30.0, 40.0]]))
    viewer.dims.set_current_step(0, 4)
    table = truth.particles.assign(status="converged")  # stands in for a fit
    widget.model.set_localizations(table, "stack", stack.shape[0])
    layer = viewer.layers[SELECTION_LAYER]
    assert layer.ndim == 3 and len(layer.data) == 1
    np.testing.assert_array_equal(layer.data[0][:, 0], 4.0)
    np.testing.assert_allclose(np.sort(layer.data[0][:, 1:], axis=0)[[0, -1]], [[10.0, 20.0], [30.0, 40.0]])


@pytest.fixture
def one_frame(qtbot, make_napari_viewer):
    """A 2-D image (no time axis) whose fits are its particles as they are, and the widget."""
    stack, truth = simulate("small", n_positions=1, frames_per_position=1, seed=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack[0], name="frame", metadata={"pixel_size_nm": PIXEL_NM})
    widget = ConstellationWidget(viewer)
    qtbot.addWidget(widget)
    widget.model.set_localizations(truth.particles.assign(status="converged"), "frame", 1)
    return widget, truth


def test_a_2d_image_keeps_a_2d_layer_and_no_frame(one_frame):
    widget, truth = one_frame
    layer = widget.selection_layer()
    assert layer.ndim == 2
    on = truth.particles
    layer.add_rectangles(
        np.array([[on["y_px"].min() - 5, on["x_px"].min() - 5], [on["y_px"].max() + 5, on["x_px"].max() + 5]])
    )
    assert widget.selected_regions()[1] is None


def test_messages_in_the_gui_name_the_controls():
    """The core names parameters in braces; the GUI words them as its controls, the command line
    as its flags, the API as the names themselves."""
    error = InputError("{device_roi} 0,0,5,5 holds no particle; or widen {frames}; pass {force}")
    assert (
        in_gui_words(error)
        == in_gui_words(error.template)
        == (
            "'device region (px)' (Constellation) 0,0,5,5 holds no particle; or widen 'frames (first:last)' (Fit); "
            "tick 'replace earlier results there'"
        )
    )
    assert str(error) == "device_roi 0,0,5,5 holds no particle; or widen frames; pass force"
    assert error.parameter == "device_roi" and error.parameters == ("device_roi", "frames", "force")
    from napari_mems_kin.config.parameters import flag_words

    assert error.worded(flag_words) == "--device-roi 0,0,5,5 holds no particle; or widen --frames; pass --force"


def test_cancel_puts_the_earlier_regions_back(qtbot, fitted):
    viewer, widget, truth = fitted
    _, box = device_box(truth, 40)
    widget.selection_layer().add_rectangles(rectangle(40, box))
    before = widget.model.parameters
    widget.device_button.native.click()
    assert widget.model.parameters.device_roi is not None and widget.busy  # taken, analysing in a worker
    widget.cancel_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert widget.model.parameters == before and "cancelled" in widget.status.value
    assert len(widget.selection_layer().data) == 1  # the drawing stays for another try


def test_two_regions_drawn_for_the_device_are_joined_when_they_hold_only_its_particles(qtbot, fitted):
    viewer, widget, truth = fitted
    device, _ = device_box(truth, 40)
    halves = device.sort_values("x_px")
    layer = widget.selection_layer()
    for half in (halves.iloc[:3], halves.iloc[3:]):
        layer.add_rectangles(
            rectangle(
                40, (half["y_px"].min() - 4, half["x_px"].min() - 4, half["y_px"].max() + 4, half["x_px"].max() + 4)
            )
        )
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert widget.model.parameters.device_roi is not None, widget.status.value
    assert widget.model.result.summary["n_device_particles"] == 6  # both regions' particles, not the first's 3


def test_two_regions_whose_join_takes_in_other_particles_are_refused(qtbot, fitted):
    viewer, widget, truth = fitted
    device, _ = device_box(truth, 40)
    xy = device[["x_px", "y_px"]].to_numpy()

    def others_between(i, j):
        low, high = np.minimum(xy[i], xy[j]) - 3, np.maximum(xy[i], xy[j]) + 3
        return int(np.all((xy >= low) & (xy <= high), axis=1).sum()) - 2

    pairs = [(i, j) for i in range(len(xy)) for j in range(i + 1, len(xy))]
    i, j = max(pairs, key=lambda pair: others_between(*pair))
    assert others_between(i, j) > 0  # the two particles' box holds others of the device
    ends = device.iloc[[i, j]]
    layer = widget.selection_layer()
    for _, end in ends.iterrows():
        layer.add_rectangles(rectangle(40, (end["y_px"] - 3, end["x_px"] - 3, end["y_px"] + 3, end["x_px"] + 3)))
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "the 2 regions drawn for the device join into one that takes in" in widget.status.value
    assert widget.model.parameters.device_roi is None
    assert len(widget.selection_layer().data) == 2  # kept, to mend


def test_two_regions_without_fits_are_refused_with_what_to_do(qtbot, make_napari_viewer):
    stack, truth = simulate("small", **TRAVELLING)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    widget = ConstellationWidget(viewer)
    qtbot.addWidget(widget)
    _, box = device_box(truth, 0)
    y0, x0, y1, x1 = box
    layer = widget.selection_layer()
    layer.add_rectangles(np.array([[y0, x0], [y1, (x0 + x1) / 2]]))
    layer.add_rectangles(np.array([[y0, (x0 + x1) / 2], [y1, x1]]))
    widget.device_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "2 regions drawn for the device: draw one, or press Fit first to join them" in widget.status.value
    assert widget.model.parameters.device_roi is None and len(layer.data) == 2  # nothing taken, nothing lost


def test_two_regions_on_a_2d_image_are_joined_by_its_fits(one_frame):
    """Without a time axis the regions hold no frame: the particles are the fits as they are."""
    widget, truth = one_frame
    device = truth.particles[truth.particles["role"] == "device"].sort_values("x_px")
    layer = widget.selection_layer()
    for half in (device.iloc[: len(device) // 2], device.iloc[len(device) // 2 :]):
        layer.add_rectangles(
            np.array(
                [[half["y_px"].min() - 2, half["x_px"].min() - 2], [half["y_px"].max() + 2, half["x_px"].max() + 2]]
            )
        )
    regions, frame = widget.selected_regions()
    assert frame is None and len(regions) == 2
    joined = widget._one_region(regions, frame, "the device")
    inside = in_region(truth.particles["x_px"].to_numpy(), truth.particles["y_px"].to_numpy(), joined)
    assert set(truth.particles["role"][inside]) == {"device"} and inside.sum() == len(device)
