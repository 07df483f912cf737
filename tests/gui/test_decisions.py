"""What the analysis decided, in sight above the workspace's tabs (issue 25): the mode and why, the
bodies, the substrate, and in orange what the tool finds implausible, with the control that decides
it; an Export of a flagged result asks to be pressed again. A real viewer, fits from the motion
cases' tables (a still stage, a turning device, two devices)."""

from qtpy.QtWidgets import QApplication

from napari_mems_kin._widgets._common import idle
from napari_mems_kin.results.decisions import decisions, implausible
from napari_mems_kin.simulation import motion_cases as mc


def _analysed(qtbot, table_workspace, case):
    viewer, workspace = table_workspace(case)
    workspace.tabs.setCurrentIndex(5)
    workspace.trajectory.run_button.native.click()
    qtbot.waitUntil(lambda: idle() and workspace.model.result is not None, timeout=60000)
    QApplication.processEvents()
    return viewer, workspace


def _lines(workspace) -> str:
    return workspace.decided.native.text()


def test_a_still_stage_says_stability_and_why(qtbot, table_workspace):
    viewer, workspace = _analysed(qtbot, table_workspace, mc.still_stage_case(seed=3))
    result = workspace.model.result
    assert result.summary["mode"] == "stability"
    assert result.summary["mode_reason"].startswith("auto: nothing moves as a device")
    text = _lines(workspace)
    assert workspace.decided.native.isVisible()
    assert "mode: stability (auto: nothing moves as a device" in text
    assert "'mode' (Trajectory) decides" in text  # named by its control
    assert "{" not in text  # no key of the parameter model in the GUI's words


def test_a_turning_device_is_an_actuator_with_its_bodies_and_substrate(qtbot, table_workspace):
    case = mc.rotating_device_case(total_rotation_rad=0.34, step_nm=2.0, n_positions=40, seed=6)
    viewer, workspace = _analysed(qtbot, table_workspace, case)
    result = workspace.model.result
    text = _lines(workspace)
    assert result.summary["mode"] == "actuator" and "mode: actuator (auto: a body moves" in text
    assert "rigid bodies: " in text and "device: moving" in text
    assert f"substrate: {result.summary['substrate']}" in text
    assert not implausible(result), implausible(result)
    # the summary and every column of the budget, wide, in the plots dock's Summary tab
    plots = workspace.show_plots()
    qtbot.waitUntil(idle, timeout=20000)
    titles = [plots.tabs.tabText(i) for i in range(plots.tabs.count())]
    plots.tabs.setCurrentIndex(titles.index("Summary"))
    shown = plots.summary_view.toPlainText()
    assert "step mean" in shown and "counter-clockwise" in shown
    for column in ("measurand", "component", "type", "u", "unit", "sensitivity", "contribution", "dof"):
        assert column in shown


def test_two_devices_flag_the_second_and_export_asks_first(qtbot, table_workspace, tmp_path):
    viewer, workspace = _analysed(qtbot, table_workspace, mc.two_devices_case(step_nm=(3.0, 2.0), seed=7))
    result = workspace.model.result
    flags = implausible(result)
    assert any(flag.startswith("a second body moves: body2") for flag in flags), flags
    text = _lines(workspace)
    assert "⚠ a second body moves: body2" in text and "#ffb347" in text  # in orange
    assert "Bodies table" in text and "'named bodies (px)' (Constellation)" in text  # the control that decides it
    assert [line.text for line in decisions(result) if line.implausible] == flags
    from napari_mems_kin._widgets._common import text_overlay, tracks_legend

    entries = tracks_legend(result, lines=False).removeprefix("tracks: ").split(", ")
    legend = text_overlay(viewer).text
    assert len(entries) >= 3 and legend.splitlines() == ["tracks:", *entries]  # one a line: the canvas is narrow
    trajectory = workspace.trajectory
    trajectory.folder.value = tmp_path / "out"
    trajectory.export_button.native.click()  # flagged: the first press asks
    qtbot.waitUntil(idle, timeout=60000)
    assert "press Export again" in trajectory.status.value and not (tmp_path / "out").exists()
    trajectory.export_button.native.click()  # confirmed
    qtbot.waitUntil(idle, timeout=60000)
    assert (tmp_path / "out" / "summary.json").is_file(), trajectory.status.value


def test_cancel_drops_the_analysis_and_a_newer_analyze_replaces_one_running(qtbot, table_workspace):
    viewer, workspace = table_workspace(mc.two_devices_case(step_nm=(3.0, 2.0), seed=7))
    trajectory = workspace.trajectory
    trajectory.run_button.native.click()
    assert trajectory.busy and trajectory.cancel_button.enabled  # running in a worker, the GUI free
    trajectory.cancel_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert workspace.model.result is None and "cancelled" in trajectory.status.value
    assert not trajectory.cancel_button.enabled
    # two presses: the second replaces the first, whose result is dropped; one result is shown
    shown = []
    workspace.model.changed.connect(lambda part: part == "result" and shown.append(workspace.model.result))
    trajectory.run_button.native.click()
    trajectory.run_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert len(shown) == 1 and workspace.model.result is shown[0] and not workspace.model.stale


def test_a_redraw_that_fails_does_not_stall_the_others(qtbot):
    from qtpy.QtWidgets import QWidget

    from napari_mems_kin._widgets._common import Redraw

    parent = QWidget()
    qtbot.addWidget(parent)
    drawn = []

    def broken():
        raise ValueError("a redraw that fails")

    with qtbot.capture_exceptions() as raised:
        Redraw(parent, broken)()
        Redraw(parent, lambda: drawn.append(1))()
        qtbot.waitUntil(idle, timeout=5000)
    assert drawn == [1] and len(raised) == 1
