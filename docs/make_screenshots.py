"""Screenshots of the workspace at 1280 x 1024, from a real viewer on the sample data.

Run: ``xvfb-run -a -s "-screen 0 1280x1024x24" .venv/bin/python docs/make_screenshots.py``
(writes ``docs/images/*.png``):

- ``workspace.png``: the whole window, both docks open, after an analysis;
- ``plots_step_selected.png``: the plots with a step clicked, the viewer on its frames;
- ``inspector_flagged.png``: the inspector showing a flagged fit, zoomed and ringed;
- ``report.png``: the measurement report (``report.html``), as Qt's rich text draws it.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import napari
from qtpy.QtWidgets import QApplication

IMAGES = Path(__file__).parent / "images"
SCREEN = (1280, 1024)


def settle(seconds: float = 0.5) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        QApplication.processEvents()


def until_idle() -> None:
    """Until the widgets' workers and redraws are done (Analyze and the roles run off the GUI thread)."""
    from napari_mems_kin._widgets._common import idle

    while not idle():
        settle(0.1)


def window_shot(viewer, name: str) -> None:
    settle(0.8)
    viewer.window._qt_window.grab().save(str(IMAGES / name))
    print(f"wrote {IMAGES / name}")


def report_shot(result, name: str) -> None:
    """The report rendered by a QTextBrowser (no web engine needed) at the screen's size."""
    from qtpy.QtWidgets import QTextBrowser

    from napari_mems_kin.results.report import write_report

    with tempfile.TemporaryDirectory() as folder:
        path = write_report(result, folder)
        browser = QTextBrowser()
        browser.resize(*SCREEN)
        browser.setHtml(path.read_text(encoding="utf-8"))
        browser.show()
        settle(0.8)
        browser.grab().save(str(IMAGES / name))
        browser.close()
    print(f"wrote {IMAGES / name}")


def main() -> None:
    IMAGES.mkdir(parents=True, exist_ok=True)
    for old in ("detect.png", "fit.png", "constellation.png", "inspector.png", "trajectory.png"):
        (IMAGES / old).unlink(missing_ok=True)  # the five separate docks are one workspace now
    viewer = napari.Viewer(show=True)
    viewer.window._qt_window.resize(*SCREEN)
    viewer.open_sample("napari-mems-kin", "scratch_drive")
    _, workspace = viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")
    workspace.tabs.setCurrentIndex(1)  # Detect: the live preview
    settle(1.5)
    # a tight merged-area factor flags the larger ROIs as merged, for the inspector's picture
    workspace.fit.parameters.set("merged_area_factor", 1.02)
    workspace.tabs.setCurrentIndex(2)
    workspace.fit.start()
    while workspace.fit.worker is not None:
        settle(0.1)
    workspace.tabs.setCurrentIndex(3)
    workspace.constellation.automatic()
    until_idle()
    workspace.tabs.setCurrentIndex(5)
    workspace.trajectory.run()
    until_idle()
    plots = workspace.show_plots()
    window_shot(viewer, "workspace.png")

    steps = workspace.model.result.steps
    row = int(steps.index[steps["kind"] == "step"][len(steps) // 4])
    plots.tabs.setCurrentIndex(0)
    plots.select_pair(row)
    window_shot(viewer, "plots_step_selected.png")

    workspace.tabs.setCurrentIndex(4)
    inspector = workspace.inspector
    inspector.flagged_only.value = True
    inspector.table.selectRow(0)
    window_shot(viewer, "inspector_flagged.png")

    report_shot(workspace.model.result, "report.png")
    viewer.close()


if __name__ == "__main__":
    main()
