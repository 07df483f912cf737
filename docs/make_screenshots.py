"""Screenshots of each dock widget beside the sample data, from a real viewer.

Run: ``xvfb-run -a .venv/bin/python docs/make_screenshots.py`` (writes ``docs/images/*.png``).
"""

from __future__ import annotations

from pathlib import Path

import napari
from qtpy.QtWidgets import QApplication

from napari_mems_kin._widgets import (ConstellationWidget, DetectWidget, FitWidget, InspectorWidget,
                                      TrajectoryWidget)

IMAGES = Path(__file__).parent / "images"


def settle(seconds: float = 0.5) -> None:
    import time

    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        QApplication.processEvents()


def main() -> None:
    IMAGES.mkdir(parents=True, exist_ok=True)
    viewer = napari.Viewer(show=True)
    viewer.window.resize(1500, 950)
    viewer.open_sample("napari-mems-kin", "scratch_drive")
    name = viewer.layers[0].name
    shots = []

    detect = DetectWidget(viewer)
    detect.layer.value = name
    viewer.window.add_dock_widget(detect, name="Detect", area="right")
    viewer.dims.set_current_step(0, 10)
    detect.update_preview()
    shots.append(("detect", "Detect"))

    fit = FitWidget(viewer)
    fit.layer.value = name
    dock = viewer.window.add_dock_widget(fit, name="Fit", area="right")
    fit.start()
    while fit.worker is not None:
        settle(0.1)
    shots.append(("fit", "Fit"))

    constellation = ConstellationWidget(viewer)
    viewer.window.add_dock_widget(constellation, name="Constellation", area="right")
    constellation.automatic()
    shots.append(("constellation", "Constellation"))

    inspector = InspectorWidget(viewer)
    viewer.window.add_dock_widget(inspector, name="Fit inspector", area="right")
    inspector.flagged_only.value = False
    inspector.table.selectRow(0)
    shots.append(("inspector", "Fit inspector"))

    trajectory = TrajectoryWidget(viewer)
    viewer.window.add_dock_widget(trajectory, name="Trajectory", area="right")
    trajectory.run()
    shots.append(("trajectory", "Trajectory"))
    del dock

    docks = {name: widget.parent() for name, widget in viewer.window.dock_widgets.items()}
    for shot, dock_name in shots:
        for name, dock_widget in docks.items():  # one widget docked at a time, beside the data
            dock_widget.setVisible(name == dock_name)
        settle(0.8)
        viewer.screenshot(str(IMAGES / f"{shot}.png"), canvas_only=False)
        print(f"wrote {IMAGES / f'{shot}.png'}")
    viewer.close()


if __name__ == "__main__":
    main()
