"""The Detect preview on a 2048 x 2048 frame (a modern sCMOS camera), and the workspace's first opening.

Run: ``xvfb-run -a .venv/bin/python benchmarks/bench_preview.py``.

1. In a real viewer, the preview of 20 frames of a 2048 x 2048 stack: detection and the mask
   and ROI layers updated (the time after the 80 ms debounce), beside detection alone and beside
   the paper's literal Step 1 done with scikit-image (one global threshold
   ``t = b + (m - b) / k``, ``area_opening``, ``label`` and ``regionprops`` boxes), in one run,
   with the ratio. Target: under 50 ms.
2. In fresh processes (three: the first may fill numba's cache, the worst of the others is
   reported, as a user's later session would see it): the time to open the MEMS Kinematics
   dock, from showing the Detect tab to its first preview, and to show each other tab for the
   first time, each with the GUI thread's longest freeze meanwhile (the largest gap between
   ticks of a 5 ms timer). Target: no freeze over 0.5 s.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

FIELD = (2048, 2048)

FIRST_OPENING = r"""
import time
import numpy as np
import napari
from qtpy.QtCore import QTimer
from qtpy.QtWidgets import QApplication
from napari_mems_kin import simulate

stack, _ = simulate("small", n_positions=2, seed=1, field_shape_px=(2048, 2048), constellation_diameter_nm=30000.0)
viewer = napari.Viewer(show=True)
viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": 46.82})
app = QApplication.instance()
ticks = []
timer = QTimer()
timer.setInterval(5)
timer.timeout.connect(lambda: ticks.append(time.perf_counter()))
timer.start()

def spin(seconds):
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        app.processEvents()

def longest_freeze(started):
    spin(0.3)
    moments = [started] + [t for t in ticks if t >= started] + [time.perf_counter()]
    return float(np.diff(moments).max())

spin(0.5)
started = time.perf_counter()
dock, workspace = viewer.window.add_plugin_dock_widget("napari-mems-kin", "MEMS Kinematics")
opened = time.perf_counter() - started
rows = [("open the dock", opened, longest_freeze(started))]
spin(1.0)
started = time.perf_counter()
workspace.tabs.setCurrentIndex(1)
while "detection ROIs" not in viewer.layers:
    app.processEvents()
rows.append(("Detect tab to its first preview", time.perf_counter() - started, longest_freeze(started)))
for index in range(2, workspace.tabs.count()):
    started = time.perf_counter()
    workspace.tabs.setCurrentIndex(index)
    shown = time.perf_counter() - started
    rows.append((workspace.tabs.tabText(index) + " tab shown", shown, longest_freeze(started)))
for name, seconds, freeze in rows:
    print(f"RESULT {name}|{seconds:.4f}|{freeze:.4f}")
viewer.close()
"""


def scikit_image_step1(frame: np.ndarray, k: float = 4.0, min_area: int = 9) -> list:
    """The paper's literal Step 1 with scikit-image: global threshold, area opening, boxes."""
    from skimage.measure import label, regionprops
    from skimage.morphology import area_opening

    background, maximum = float(np.median(frame)), float(frame.max())
    mask = frame > background + (maximum - background) / k
    mask = area_opening(mask.astype(np.uint8), area_threshold=min_area).astype(bool)
    return [region.bbox for region in regionprops(label(mask, connectivity=2))]


def preview_benchmark() -> None:
    import napari

    from napari_mems_kin import simulate
    from napari_mems_kin._widgets import DetectWidget
    from napari_mems_kin.localization.detection import detect_frame

    stack, _ = simulate(
        "paper", n_positions=10, field_shape_px=FIELD, constellation_diameter_nm=30000.0, n_transients=0
    )
    viewer = napari.Viewer(show=False)
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": 46.82})
    widget = DetectWidget(viewer)
    widget.update_preview()  # first call: layers are made, numba loads its cache
    preview, detection, reference = [], [], []
    for frame in range(20):
        viewer.dims.set_current_step(0, frame % stack.shape[0])
        widget._timer.stop()
        started = time.perf_counter()
        widget.update_preview()
        preview.append(time.perf_counter() - started)
        pixels = np.asarray(stack[frame % stack.shape[0]], np.float64)
        started = time.perf_counter()
        detect_frame(pixels)
        detection.append(time.perf_counter() - started)
        started = time.perf_counter()
        scikit_image_step1(pixels)
        reference.append(time.perf_counter() - started)
    ours, theirs = np.median(preview), np.median(reference)
    print(f"{FIELD[0]} x {FIELD[1]} frame: {widget.status.value}")
    print(
        f"  preview (detect + mask + ROI layers): median {1e3 * ours:.1f} ms, worst {1e3 * max(preview):.1f} ms "
        f"(target < 50 ms after the 80 ms debounce)"
    )
    print(f"  detection alone:                      median {1e3 * np.median(detection):.1f} ms")
    print(f"  scikit-image, the paper's Step 1:     median {1e3 * theirs:.1f} ms")
    print(f"  ratio scikit-image / our preview:     {theirs / ours:.1f}x")
    viewer.close()


def first_opening_benchmark() -> None:
    runs = []
    for _ in range(3):  # the first run may fill numba's cache; the later ones are measured
        done = subprocess.run([sys.executable, "-c", FIRST_OPENING], capture_output=True, text=True, timeout=600)
        rows = [row[len("RESULT ") :].split("|") for row in done.stdout.splitlines() if row.startswith("RESULT ")]
        if not rows:
            print(done.stdout[-2000:], done.stderr[-2000:])
            raise SystemExit("the first-opening run failed")
        runs.append(rows)
    print("first use, warm cache (worst of 2 fresh processes): time until shown, and the GUI's longest freeze")
    for index, (name, _, _) in enumerate(runs[1]):
        seconds = max(float(run[index][1]) for run in runs[1:])
        freeze = max(float(run[index][2]) for run in runs[1:])
        print(f"  {name + ':':38s} {seconds:6.3f} s   longest freeze {freeze:.3f} s")
    print("  target: no freeze over 0.5 s")


if __name__ == "__main__":
    preview_benchmark()
    first_opening_benchmark()
