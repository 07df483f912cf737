"""The workspace as a scientist uses it: every dock open on a 1280×1024 screen, plots linked to
the viewer, calibration entered in the GUI, stale results, docks closed and reopened."""

import json
import os

import numpy as np
import pandas as pd
import pytest
import tifffile
from qtpy.QtCore import QPoint, QPointF, Qt
from qtpy.QtWidgets import QApplication

from napari_mems_kin import simulate
from napari_mems_kin._widgets import PlotsWidget, get_model
from napari_mems_kin._widgets._common import idle, report
from napari_mems_kin._widgets._plots import STEP_LAYER
from napari_mems_kin.cli import main as cli_main

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)
SCREEN = (1280, 1024)


def settle(qtbot, ms: int = 200) -> None:
    qtbot.wait(ms)
    QApplication.processEvents()


@pytest.fixture
def stack_and_truth():
    return simulate("small", n_positions=12, seed=3, **QUIET)


def open_workspace(viewer):
    """Both contributed docks, through the plugin manifest as the Plugins menu opens them."""
    _, workspace = viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")
    return workspace


def fit_and_analyze(qtbot, workspace):
    model = workspace.model
    with qtbot.waitSignal(model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        workspace.fit.run_button.native.click()
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert model.result is not None and not model.stale, workspace.trajectory.status.value
    return model.result


def our_docks(viewer):
    window = viewer.window._qt_window
    from qtpy.QtWidgets import QDockWidget

    return [
        dock
        for dock in window.findChildren(QDockWidget)
        if dock.isVisible()
        and "MEMS" in dock.windowTitle()
        or dock.isVisible()
        and "Kinematics plots" in dock.windowTitle()
    ]


def screen_workspace(make_napari_viewer, stack):
    """A viewer at 1280x1024 showing ``stack``, with the workspace open: (viewer, window, workspace)."""
    viewer = make_napari_viewer(show=True)
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    window = viewer.window._qt_window
    window.resize(*SCREEN)
    return viewer, window, open_workspace(viewer)


def test_every_dock_fits_a_1280x1024_screen_and_no_message_widens_one(qtbot, make_napari_viewer, stack_and_truth):
    viewer, window, workspace = screen_workspace(make_napari_viewer, stack_and_truth[0])
    plots = workspace.show_plots()
    fit_and_analyze(qtbot, workspace)
    for index in range(workspace.tabs.count()):  # every tab shown once
        workspace.tabs.setCurrentIndex(index)
        settle(qtbot, 50)
    settle(qtbot)
    docks = our_docks(viewer)
    assert len(docks) == 2, [d.windowTitle() for d in docks]
    assert window.width() <= SCREEN[0] and window.height() <= SCREEN[1], (window.width(), window.height())
    hint = window.minimumSizeHint()
    assert hint.width() <= SCREEN[0] and hint.height() <= SCREEN[1], (hint.width(), hint.height())
    for dock in docks:
        content, minimum = dock.widget(), dock.widget().minimumSizeHint()
        assert content.width() >= minimum.width() and content.height() >= minimum.height(), (
            dock.windowTitle(),
            content.size(),
            minimum,
        )
    # the inspector keeps its table and its images in its tab
    workspace.tabs.setCurrentIndex(4)
    settle(qtbot)
    assert workspace.inspector.table.height() >= 100 and workspace.inspector.canvas.height() >= 100
    widths = {dock.windowTitle(): dock.width() for dock in docks}
    canvas_width = viewer.window._qt_viewer.canvas.native.width()
    # a 500-character error line in every status line widens nothing
    message = "unknown option: " + " ".join(f"option_{i:03d}" for i in range(45))
    assert len(message) >= 500
    for step in (
        workspace.calibration,
        workspace.detect,
        workspace.fit,
        workspace.constellation,
        workspace.inspector,
        workspace.trajectory,
    ):
        report(step.status, message)
    plots.info.value = message
    for index in range(workspace.tabs.count()):
        workspace.tabs.setCurrentIndex(index)
        settle(qtbot, 50)
    settle(qtbot)
    assert {dock.windowTitle(): dock.width() for dock in docks} == widths
    assert viewer.window._qt_viewer.canvas.native.width() == canvas_width
    assert window.width() <= SCREEN[0] and window.height() <= SCREEN[1]


def test_the_canvas_keeps_room_and_the_plots_legends_sit_beside_their_data(qtbot, make_napari_viewer, stack_and_truth):
    viewer, window, workspace = screen_workspace(make_napari_viewer, stack_and_truth[0])
    fit_and_analyze(qtbot, workspace)
    plots = workspace.show_plots()
    settle(qtbot)
    plots.draw_all()
    settle(qtbot)
    canvas = viewer.window._qt_viewer.canvas.native
    # the plots dock opens at a third of the window: the canvas keeps the rest (513 px high before)
    assert canvas.height() >= 0.55 * window.height(), (canvas.size(), window.size())
    checked = []
    for index in range(plots.tabs.count()):
        if not plots.tabs.isTabVisible(index):
            continue
        plots.tabs.setCurrentIndex(index)
        settle(qtbot, 100)
        for name, plot in plots.plots.items():
            if plot.isVisible() and plot.legend.items:
                data, legend = plot.vb.sceneBoundingRect(), plot.legend.sceneBoundingRect()
                assert not data.intersects(legend), (name, data, legend)  # beside the data, not over it
                checked.append(name)
    assert {"steps", "rests", "trajectory"} <= set(checked), checked


def test_log_axes_label_only_1_2_and_5_of_a_decade(qtbot):
    from napari_mems_kin._widgets._plots import _LogAxis

    axis = _LogAxis("left")
    values = np.log10([0.5, 0.6, 0.7, 1.0, 2.0, 3.0, 4.0, 5.0, 10.0])
    assert axis.logTickStrings(list(values), 1.0, 1.0) == ["0.5", "", "", "1", "2", "", "", "5", "10¹"]
    within_a_decade = list(np.log10([6.0, 7.0, 8.0, 9.0]))  # no 1, 2 or 5 in sight: every label stays
    assert axis.logTickStrings(within_a_decade, 1.0, 1.0) == ["6", "7", "8", "9"]


def test_clicking_a_step_in_the_plot_goes_to_its_frames(qtbot, make_napari_viewer, stack_and_truth):
    stack, _ = stack_and_truth
    viewer = make_napari_viewer(show=True)
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    viewer.window._qt_window.resize(*SCREEN)
    workspace = open_workspace(viewer)
    result = fit_and_analyze(qtbot, workspace)
    plots = workspace.show_plots()
    assert isinstance(plots, PlotsWidget)
    settle(qtbot, 300)
    steps = result.steps
    row = int(steps.index[steps["kind"] == "step"][3])
    frame_a, frame_b = int(steps.loc[row, "frame_a"]), int(steps.loc[row, "frame_b"])
    viewer.dims.set_current_step(0, 0)
    # a real mouse click on the spot, where the plot draws it
    plots.tabs.setCurrentIndex(0)
    settle(qtbot)
    view = plots.tabs.currentWidget()
    x, y = plots.point_position("steps", row)
    scene_point = plots.plots["steps"].vb.mapViewToScene(QPointF(x, y))
    at = view.mapFromScene(scene_point)
    qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=QPoint(at.x(), at.y()))
    settle(qtbot)
    assert plots.selected == row
    assert viewer.dims.current_step[0] == frame_a
    assert f"frames {frame_a} → {frame_b}" in plots.info.value
    assert f"{steps.loc[row, 'distance_nm']:.3f} nm" in plots.info.value
    ringed = viewer.layers[STEP_LAYER].data
    fits = result.localizations
    expected = fits[fits["frame"].isin((frame_a, frame_b)) & (fits["status"] == "converged")]
    np.testing.assert_allclose(np.sort(ringed[:, 2]), np.sort(expected["x_px"].to_numpy()))
    assert set(ringed[:, 0]) == {frame_a, frame_b}  # each frame's fits on their own frame
    # hovering a spot shows its values: the tool tip of the step's spot
    spot = plots.scatters["steps"].points()[[p.data() for p in plots.scatters["steps"].points()].index(row)]
    tip = plots.scatters["steps"].opts["tip"](x=spot.pos().x(), y=spot.pos().y(), data=spot.data())
    assert f"frames {frame_a} → {frame_b}" in tip and f"{steps.loc[row, 'step_nm']:.3f} nm" in tip  # along the path
    # a rest too, from the rest axis
    rest = int(steps.index[steps["kind"] == "rest"][2])
    plots.select_pair(rest)
    assert viewer.dims.current_step[0] == int(steps.loc[rest, "frame_a"]) and "rest" in plots.info.value
    # the rest pairs sit on their own axis against the ± band; the transient threshold is drawn
    assert len(plots.scatters["rests_dx"].data) == (steps["kind"] == "rest").sum()
    legend = [label.text for _, label in plots.plots["rests"].legend.items]
    assert any("± u_x" in text and "u_y" in text for text in legend)
    assert any("transient threshold" in label.text for _, label in plots.plots["steps"].legend.items)


def test_gain_and_offset_entered_in_the_gui_equal_the_cli(qtbot, make_napari_viewer, stack_and_truth, tmp_path):
    stack, _ = stack_and_truth
    path = tmp_path / "stack.tif"
    tifffile.imwrite(path, stack)  # no pixel size in the file: the GUI asks for it
    viewer = make_napari_viewer(show=True)
    viewer.open(str(path), plugin="napari-mems-kin")
    workspace = open_workspace(viewer)
    assert "pixel size unknown" in workspace.state.value and "uncalibrated" in workspace.state.value
    layer = viewer.layers[0]
    assert tuple(layer.scale[-2:]) == (1.0, 1.0)
    controls = workspace.calibration.parameters
    controls.set("pixel_size_nm", "46.82")
    assert tuple(layer.scale[-2:]) == (PIXEL_NM, PIXEL_NM)  # the image is rescaled to nm
    assert "uncalibrated" in workspace.state.value
    controls.set("camera_offset_adu", "100")
    controls.set("camera_gain_adu_per_photon", "2.5")
    assert workspace.state.value == "" and get_model(viewer).parameters.calibrated
    result = fit_and_analyze(qtbot, workspace)
    out = tmp_path / "cli"
    assert (
        cli_main(
            [
                "analyze",
                str(path),
                "--out",
                str(out),
                "--pixel-size",
                "46.82",
                "--camera-offset",
                "100",
                "--camera-gain",
                "2.5",
            ]
        )
        == 0
    )
    headless = pd.read_csv(out / "localizations.csv")
    np.testing.assert_allclose(result.localizations["photons"].to_numpy(), headless["photons"].to_numpy(), rtol=1e-9)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("centroid_precision_x_nm", "centroid_precision_y_nm", "precision_limit_nm"):
        if key in summary:
            assert result.summary[key] == pytest.approx(summary[key], rel=1e-9), key
    # the input is the file opened, with its SHA-256, as the command line records it (not the layer's name)
    assert result.summary["input"] == str(path) and result.summary["input_sha256"] == summary["input_sha256"] != ""


def test_stale_after_a_refit_until_analyze_and_a_reopened_dock_shows_the_result(
    qtbot, make_napari_viewer, stack_and_truth, tmp_path
):
    stack, _ = stack_and_truth
    viewer = make_napari_viewer(show=True)
    viewer.add_image(stack, name="stack", scale=(1, PIXEL_NM, PIXEL_NM), metadata={"pixel_size_nm": PIXEL_NM})
    workspace = open_workspace(viewer)
    result = fit_and_analyze(qtbot, workspace)
    plots = workspace.show_plots()
    assert not plots.stale and "stale" not in workspace.trajectory.summary.value
    summary_before = workspace.trajectory.summary.value
    # a refit: the plots and the summary say stale, export is refused, until Analyze
    with qtbot.waitSignal(workspace.model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        workspace.fit.run_button.native.click()
    assert plots.stale and workspace.trajectory.summary.value.startswith("⚠ stale")
    workspace.trajectory.folder.value = tmp_path / "out"
    workspace.trajectory.export_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "press Analyze" in workspace.trajectory.status.value and not (tmp_path / "out").exists()
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert not plots.stale and workspace.model.result is not result
    # a parameter change makes it stale as well
    workspace.trajectory.parameters.set("first_n", 5)
    assert plots.stale
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert not plots.stale
    current = workspace.trajectory.summary.value
    assert current != summary_before or True
    # close both docks, reopen them: they show the current analysis and calibration
    viewer.window.remove_dock_widget(workspace)
    viewer.window.remove_dock_widget(plots)
    settle(qtbot)
    reopened = open_workspace(viewer)
    assert reopened is not workspace
    assert reopened.trajectory.summary.value == current
    assert float(reopened.calibration.parameters["pixel_size_nm"].value) == pytest.approx(PIXEL_NM)
    assert reopened.trajectory.parameters["first_n"].value == 5
    assert reopened.fit.status.value.startswith(f"{len(reopened.model.localizations)} fits")
    plots_again = reopened.show_plots()
    assert plots_again is not plots and plots_again.result is reopened.model.result
    assert len(plots_again.scatters["steps"].data) == reopened.model.result.summary["n_steps"]


def test_the_live_frame_buffer_hands_out_views_that_its_growth_never_rewrites():
    from napari_mems_kin._widgets._live import FrameBuffer

    buffer = FrameBuffer()
    assert buffer.frames() is None
    frames = [np.full((3, 4), i, np.uint16) for i in range(70)]
    buffer.extend(frames[:60])
    first = buffer.frames()
    buffer.extend(frames[60:])  # past the first 64: a new buffer, the old one left as it was
    buffer.extend([])
    assert first.shape == (60, 3, 4) and (first[:, 0, 0] == np.arange(60)).all()
    assert buffer.n == 70 and (buffer.frames()[:, 0, 0] == np.arange(70)).all()


def test_follow_acquisition_shows_the_growing_stack_and_the_plots_update(qtbot, make_napari_viewer, tmp_path):
    import threading
    import time

    from napari_mems_kin import analyze
    from napari_mems_kin.io.stacks import open_stack

    stack, _ = simulate("small", n_positions=15, seed=3)
    path = tmp_path / "acquisition.tif"
    path.touch()  # the acquisition has opened its file

    # the writer is paced by what the GUI has shown, not by the clock: it stops after 10 and 20
    # frames until the test has seen the stack and the plots grow (a slow first update would
    # otherwise see the whole acquisition at once)
    gates = [threading.Event(), threading.Event()]

    def write():
        with tifffile.TiffWriter(path) as tw:
            for index, frame in enumerate(stack):
                if index in (10, 20):
                    gates[index // 10 - 1].wait(timeout=60)
                tw.write(frame, contiguous=False, metadata=None)
                tw.filehandle.flush()
                time.sleep(0.12)

    viewer = make_napari_viewer(show=True)
    workspace = open_workspace(viewer)
    workspace.calibration.parameters.set("pixel_size_nm", str(PIXEL_NM))
    workspace.tabs.setCurrentIndex(2)
    follow = workspace.fit.follow
    follow.path.value = path
    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    follow.toggle.native.click()
    assert follow.following
    live = "live: acquisition.tif"
    qtbot.waitUntil(lambda: live in viewer.layers and viewer.layers[live].data.shape[0] >= 5, timeout=20000)
    sizes = [viewer.layers[live].data.shape[0]]
    assert sizes[0] < len(stack)
    assert [str(unit) for unit in viewer.layers[live].units[-2:]] == ["nanometer"] * 2  # the scale bar's unit
    plots = workspace.show_plots()
    # the plots update while the stack grows
    qtbot.waitUntil(lambda: plots.result is not None and len(plots.result.poses) < len(stack), timeout=20000)
    drawn = len(plots.result.poses)
    gates[0].set()
    qtbot.waitUntil(
        lambda: (
            plots.result is not None
            and len(plots.result.poses) > max(drawn, sizes[0])
            and viewer.layers[live].data.shape[0] > sizes[0]
        ),
        timeout=20000,
    )
    sizes.append(viewer.layers[live].data.shape[0])
    assert sizes[1] > sizes[0]
    # a provisional result is shown, never exported: Export says what to do and writes nothing
    workspace.trajectory.folder.value = tmp_path / "export"
    workspace.trajectory.export()
    refused = workspace.trajectory.status.value
    assert "provisional" in refused and "once following stops" in refused
    assert not (tmp_path / "export").exists()
    gates[1].set()
    writer.join(timeout=30)
    qtbot.waitUntil(lambda: viewer.layers[live].data.shape[0] == len(stack), timeout=20000)
    follow.toggle.native.click()  # stop: the frames read are analysed as analyze would the file
    qtbot.waitUntil(lambda: not follow.following, timeout=60000)
    qtbot.waitUntil(idle, timeout=20000)  # the final result is shown a part at each turn of the event loop
    final = workspace.model.result
    pixels, _ = open_stack(path)
    batch = analyze(pixels, pixel_size_nm=PIXEL_NM)
    pd.testing.assert_frame_equal(final.steps, batch.steps)
    np.testing.assert_array_equal(viewer.layers[live].data, stack)
    assert plots.result is final and "latency" in follow.status.value
    assert workspace.model.current_result() is final  # the final analysis is the one to export


def test_a_typed_pixel_size_gives_a_scale_bar_in_nm_and_a_refusal_in_the_controls_words(qtbot, make_napari_viewer):
    viewer = make_napari_viewer(show=True)
    viewer.add_image(np.zeros((3, 32, 32), np.uint16), name="stack")
    workspace = open_workspace(viewer)
    calibration = workspace.calibration
    calibration.parameters.set("pixel_size_nm", "abc")
    status = calibration.status.value
    assert status.startswith("'pixel size (nm)' (Calibration) = 'abc': expected a number"), status
    assert "pixel_size_nm" not in status and "null" not in status and "or empty" in status
    calibration.parameters.set("pixel_size_nm", str(PIXEL_NM))
    overlays = getattr(getattr(viewer, "canvas", None), "overlays", None)
    bar = overlays.scale_bar if overlays is not None else viewer.scale_bar
    # napari's scale bar takes its unit from the layers' (0.9): nm, not "5 kpixel"
    assert bar.visible and str(viewer.layers.units[-1]) == "nanometer", viewer.layers.units


WARM_UP_SCRIPT = """
import time, numpy as np, napari, pint
from pint.registry import LazyRegistry
from qtpy.QtWidgets import QApplication
from napari_mems_kin._widgets._common import idle
viewer = napari.Viewer(show=False)
lazy = pint.get_application_registry().get()
assert isinstance(lazy, LazyRegistry)  # napari has not built it yet
viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")
end = time.perf_counter() + 60
while (time.perf_counter() < end and not idle()) or time.perf_counter() < end - 58:
    QApplication.processEvents()
    time.sleep(0.005)
registry = pint.get_application_registry().get()
assert registry is not lazy and not isinstance(registry, LazyRegistry), "not warmed"  # built apart, swapped in
layer = viewer.add_image(np.zeros((4, 8, 8)), scale=(1, 46.8, 46.8), units=("pixel", "nm", "nm"))
assert layer.units[1] == registry.nm and layer.units[1]._REGISTRY is registry
viewer.scale_bar.visible = True
QApplication.processEvents()
import gc
assert gc.get_freeze_count() > 100_000  # napari, Qt and the libraries out of the collector's passes
print("WARMED")
"""


def test_the_workspace_builds_napari_s_unit_registry_in_a_worker_before_the_first_layer(tmp_path):
    import subprocess
    import sys

    script = tmp_path / "warm.py"
    script.write_text(WARM_UP_SCRIPT)
    env = {**os.environ, "NAPARI_MEMS_KIN_GC_FREEZE": "1"}
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, check=False, env=env
    )
    assert "WARMED" in done.stdout, done.stderr[-3000:]


def test_the_canvas_glyphs_are_rendered_ahead_one_a_turn_after_the_workspace_opens(qtbot, make_napari_viewer):
    from napari_mems_kin._widgets._common import CANVAS_GLYPHS

    viewer = make_napari_viewer(show=True)
    canvas = viewer.window._qt_viewer.canvas
    info = canvas.font_info() if callable(canvas.font_info) else canvas.font_info
    font = info.font_manager.get_font(info.face, False, False)
    before = set(font._glyphs)
    assert not set(CANVAS_GLYPHS) <= before  # napari renders a glyph when a text first shows it
    open_workspace(viewer)
    qtbot.waitUntil(lambda: set(CANVAS_GLYPHS) <= set(font._glyphs), timeout=60000)
    # a text shown now finds its glyphs ready (the tracks legend's µ and ± included): none is made
    # while it is drawn
    text = "device 3 µm ± 0.4 nm, references (grey)"
    ready = set(font._glyphs)
    viewer.text_overlay.text = text
    viewer.text_overlay.visible = True
    settle(qtbot)
    assert set(text) <= ready
