"""Nothing silent, nothing that widens the window: messages, status lines and the tracks layer."""

import numpy as np
import pytest
from napari.utils.notifications import NotificationSeverity, notification_manager

from napari_mems_kin import simulate
from napari_mems_kin._widgets import ConstellationWidget, FitWidget, TrajectoryWidget
from napari_mems_kin._widgets._common import ROLE_CODES, idle, in_gui_words, report, text_overlay, tracks_legend
from napari_mems_kin.config.parameters import spec_of

PIXEL_NM = 46.82
QUIET = dict(jitter_nm=0.0, rotation_jitter_urad=0.0, device_rocking_urad=0.0, n_transients=0)


@pytest.fixture
def viewer_with_references(make_napari_viewer):
    stack, truth = simulate("small", n_positions=12, seed=5, n_reference=3, **QUIET)
    viewer = make_napari_viewer()
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": PIXEL_NM})
    return viewer, stack, truth


def run_fit(qtbot, viewer):
    fit = FitWidget(viewer)
    qtbot.addWidget(fit)
    fit.layer.value = "stack"
    with qtbot.waitSignal(fit.model.changed, timeout=60000, check_params_cb=lambda part: part == "localizations"):
        fit.run_button.native.click()
    return fit


@pytest.mark.parametrize(
    "message",
    [
        "unknown option; choose one of " + ", ".join(f"option_name_{i}" for i in range(31)),
        "x" * 500,  # nothing to break at
    ],
)
def test_a_long_message_does_not_widen_the_dock(qtbot, make_napari_viewer, message):
    from qtpy.QtWidgets import QApplication

    viewer = make_napari_viewer(show=True)
    widgets = [TrajectoryWidget(viewer), ConstellationWidget(viewer)]
    docks = [viewer.window.add_dock_widget(widget, area="right") for widget in widgets]
    QApplication.processEvents()
    before = [dock.width() for dock in docks]
    window = viewer.window._qt_window.width()
    assert len(message) >= 500
    for widget in widgets:
        report(widget.status, message)
    widgets[0].summary.value = message
    for _ in range(5):
        QApplication.processEvents()
    assert all(dock.width() <= width + 5 for dock, width in zip(docks, before))
    assert viewer.window._qt_window.width() <= window + 5
    assert widgets[0].status.native.wordWrap() and widgets[0].summary.native.wordWrap()


def test_an_error_is_cleared_by_a_later_success(qtbot, viewer_with_references):
    viewer, stack, truth = viewer_with_references
    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "press Fit first" in trajectory.status.value
    run_fit(qtbot, viewer)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert trajectory.model.result is not None
    assert "press Fit" not in trajectory.status.value and "analysed" in trajectory.status.value
    # a refused parameter, then one taken: the refusal goes
    trajectory.parameters.set("max_link_distance_nm", "far")
    refusal = trajectory.status.value
    assert refusal.startswith(f"'{spec_of('max_link_distance_nm').label}' (Trajectory) = 'far':")  # the control's words
    trajectory.parameters.set("max_link_distance_nm", "150")
    assert trajectory.model.parameters.max_link_distance_nm == 150
    assert trajectory.status.value == ""


def test_analysis_messages_are_notifications_and_sit_in_the_summary(qtbot, viewer_with_references):
    viewer, stack, truth = viewer_with_references
    run_fit(qtbot, viewer)
    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    seen = len(notification_manager.records)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    messages = trajectory.model.result.messages
    assert any("uncalibrated" in message for message in messages)  # no gain or offset given
    records = notification_manager.records[seen:]
    for message in map(in_gui_words, messages):
        assert any(r.message == message and r.severity == NotificationSeverity.WARNING for r in records)
        assert message in trajectory.summary.value
    assert "step mean" in trajectory.summary.value
    # the same analysis again: its messages stay in the summary, without a second round of notifications
    seen = len(notification_manager.records)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert not [r for r in notification_manager.records[seen:] if r.severity == NotificationSeverity.WARNING]
    assert all(in_gui_words(message) in trajectory.summary.value for message in messages)


def test_tracks_show_the_whole_path_coloured_by_role_with_a_legend(qtbot, viewer_with_references):
    viewer, stack, truth = viewer_with_references
    run_fit(qtbot, viewer)
    trajectory = TrajectoryWidget(viewer)
    qtbot.addWidget(trajectory)
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    tracks = viewer.layers["tracks"]
    assert tracks.tail_length >= len(stack) and tracks.head_length >= len(stack)
    roles = tracks.features["role"].to_numpy()
    colours = np.asarray(tracks.track_colors)
    assert set(roles) == {ROLE_CODES["device"], ROLE_CODES["reference"]}
    by_role = {role: np.unique(colours[roles == role].round(4), axis=0) for role in set(roles)}
    assert all(len(unique) == 1 for unique in by_role.values())  # one colour per role
    assert not np.allclose(by_role[ROLE_CODES["device"]], by_role[ROLE_CODES["reference"]])
    legend = text_overlay(viewer)
    assert legend.visible and legend.text == tracks_legend(trajectory.model.result)
    assert "device orange" in legend.text and "substrate (references) cyan" in legend.text
