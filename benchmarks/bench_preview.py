"""Time of the Detect widget's live preview on a 512 x 512 frame, in a real viewer.

Run: ``xvfb-run -a .venv/bin/python benchmarks/bench_preview.py``. Prints the median and the
worst of 30 previews (detection, the mask Labels layer and the ROI Shapes layer updated) beside
detection alone, so the share of the layer updates shows.
"""

from __future__ import annotations

import time

import napari
import numpy as np

from napari_mems_kin import simulate
from napari_mems_kin._widgets import DetectWidget
from napari_mems_kin.detection import detect_frame


def main() -> None:
    stack, _ = simulate("paper", n_positions=15, field_shape_px=(512, 512), constellation_diameter_nm=15000.0,
                        n_transients=0)
    viewer = napari.Viewer(show=False)
    viewer.add_image(stack, name="stack", metadata={"pixel_size_nm": 46.82})
    widget = DetectWidget(viewer)
    widget.update_preview()  # first call: layers are created, numba loads its cache
    preview, detection = [], []
    for frame in range(30):
        viewer.dims.set_current_step(0, frame % stack.shape[0])
        widget._timer.stop()
        started = time.perf_counter()
        widget.update_preview()
        preview.append(time.perf_counter() - started)
        started = time.perf_counter()
        detect_frame(stack[frame % stack.shape[0]])
        detection.append(time.perf_counter() - started)
    print(f"512 x 512 frame, {widget.status.value}")
    print(f"preview (detect + layers): median {1e3 * np.median(preview):.1f} ms, worst {1e3 * max(preview):.1f} ms")
    print(f"detection alone:           median {1e3 * np.median(detection):.2f} ms")
    print("debounce before a preview: 80 ms")
    viewer.close()


if __name__ == "__main__":
    main()
