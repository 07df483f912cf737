"""The Bodies table of the Constellation tab (issue 23): every rigid body listed with its colour,
role, particles, travel, p-value and minimum detectable step; a row rings its tracks and the
plots and the Trajectory summary follow it; a body can be named, merged, made the substrate, or
drawn anew; the tracks are coloured by body. A real viewer, fits from a simulated table of two
devices beside references."""

import numpy as np
from qtpy.QtWidgets import QApplication

from napari_mems_kin._widgets._common import body_colours, idle, text_overlay
from napari_mems_kin._widgets._constellation import BODY_LAYER
from napari_mems_kin.simulation import motion_cases as mc


def settle(qtbot, ms: int = 200) -> None:
    qtbot.wait(ms)
    QApplication.processEvents()


def _workspace(qtbot, table_workspace):
    case = mc.two_devices_case(step_nm=(3.0, 2.0), seed=7)
    viewer, workspace = table_workspace(case, size_px=200)
    settle(qtbot)
    return viewer, workspace, case


def _select(widget, name: str) -> None:
    rows = [widget.table.item(r, 1).text() for r in range(widget.table.rowCount())]
    widget.table.clearSelection()
    widget.table.selectRow(rows.index(name))


def test_the_bodies_table_follows_and_renames(qtbot, table_workspace):
    viewer, workspace, case = _workspace(qtbot, table_workspace)
    widget = workspace.constellation
    widget.automatic_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    result = workspace.model.result
    names = [widget.table.item(r, 1).text() for r in range(widget.table.rowCount())]
    assert names == ["substrate", "device", "body2"], widget.status.value
    assert [widget.table.item(r, 2).text() for r in range(3)] == ["substrate", "moving", "moving"]
    assert widget.table.item(2, 6).text() != ""  # its minimum detectable step
    colours = body_colours(result)
    assert len({colour for _, colour in colours.values()}) == 3  # one colour a body
    tracks = viewer.layers["tracks"]
    assert len(np.unique(np.asarray(tracks.track_colors).round(4), axis=0)) == 3
    assert "body2 magenta" in text_overlay(viewer).text
    # a row selects the body: its fits ringed, the plots and the summary follow it
    plots = workspace.show_plots()
    settle(qtbot)
    _select(widget, "body2")
    settle(qtbot)
    assert workspace.model.selected_body == "body2"
    ringed = viewer.layers[BODY_LAYER].data
    body2 = result.localizations[(result.localizations["body"] == "body2") & (result.localizations["particle"] >= 0)]
    assert len(ringed) == len(body2)
    assert workspace.trajectory.summary.value.startswith("body body2 (relative to substrate)")
    view = workspace.model.view
    assert plots.result.summary["body"] == "body2" and len(plots.result.steps) == len(view.steps)
    along = view.steps[view.steps["kind"] == "step"]["along_nm"].mean()
    assert abs(along - 2.0) < 0.7  # body2 steps 2 nm, the device 3 nm
    # named: drawn as a region under the new name, and analysed again
    widget.body_name.value = "shuttle"
    widget.rename_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    params = workspace.model.parameters
    assert [name for name, _ in params.bodies] == ["shuttle"]
    bodies = workspace.model.result.bodies.set_index("body")
    assert bodies.loc["shuttle", "particles"] == 5 and bodies.loc["shuttle", "role"] == "moving"
    assert workspace.model.selected_body == "shuttle"


def test_make_substrate_and_merge(qtbot, table_workspace):
    viewer, workspace, case = _workspace(qtbot, table_workspace)
    widget = workspace.constellation
    widget.automatic_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    _select(widget, "body2")
    widget.substrate_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    assert workspace.model.parameters.substrate == "body2"
    bodies = workspace.model.result.bodies.set_index("body")
    assert bodies.loc["body2", "role"] == "substrate"
    # merge without a selection of two: a status, nothing changed
    widget.table.clearSelection()
    widget.merge_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    assert "select two or more bodies" in widget.status.value
    widget.automatic_button.native.click()
    qtbot.waitUntil(idle, timeout=60000)
    settle(qtbot)
    assert workspace.model.parameters.bodies == () and workspace.model.parameters.substrate is None
