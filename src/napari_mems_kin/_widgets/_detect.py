"""Detect: Step 1 with a live preview of the mask and the ROIs on the current frame."""

from __future__ import annotations

import numpy as np
from magicgui.widgets import Container
from napari.layers import Image, Shapes
from napari.utils.colormaps import Colormap
from qtpy.QtCore import QTimer
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..config.parameters import Parameters
from ..errors import InputError
from ..localization.detection import detect_frame
from ._common import (
    chosen_layer,
    current_frame,
    image_placement,
    layer_chooser,
    layer_frames,
    place_layer,
    report,
    succeeded,
    wrapping_label,
)
from ._controls import ParameterControls
from ._model import get_model

MASK_LAYER = "detection mask"
ROI_LAYER = "detection ROIs"
#: the parameters this widget shows: Step 1 (the calibration is the Calibration widget's)
PARAMETER_NAMES = tuple(Parameters.names_for_widget("detect"))
#: the mask's colours: transparent outside, yellow inside
MASK_COLOURS = Colormap([[0.0, 0.0, 0.0, 0.0], [1.0, 0.85, 0.0, 1.0]], name="detection mask")


def roi_edges(rois: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
    """Vectors-layer data of the outlines of half-open pixel boxes ``(x0, y0, x1, y1)`` (n, 4): each
    box's four edges as (start, direction) in (y, x) data coordinates, (4n, 2, 2); with ``frames``
    (n,), the frame first, (4n, 2, 3), so that napari shows each frame's boxes on its own frame
    without a redraw as the frames go by."""
    rois = np.asarray(rois, np.float64).reshape(-1, 4)
    x0, y0, x1, y1 = (rois[:, i] - 0.5 for i in range(4))
    zero = np.zeros(len(rois))
    starts = [(y0, x0), (y0, x1), (y1, x1), (y1, x0)]
    steps = [(zero, x1 - x0), (y1 - y0, zero), (zero, x0 - x1), (y0 - y1, zero)]
    edges = np.stack(
        [np.stack([np.column_stack(start), np.column_stack(step)], axis=1) for start, step in zip(starts, steps)]
    ).reshape(-1, 2, 2)
    if frames is None:
        return edges
    frame = np.tile(np.asarray(frames, np.float64), 4)
    return np.concatenate([np.stack([frame, np.zeros(len(frame))], axis=1)[:, :, None], edges], axis=2)


def roi_rectangles(rois: np.ndarray) -> list[np.ndarray]:
    """Shapes-layer rectangles (corners in (y, x) data coordinates) of half-open pixel boxes."""
    return [np.array([[y0 - 0.5, x0 - 0.5], [y1 - 0.5, x1 - 0.5]]) for x0, y0, x1, y1 in rois]


class DetectWidget(QWidget):
    """Threshold ``t = b + (m - b) / k``, area opening and bounding boxes, previewed live.

    The preview follows the shown frame and every change of a parameter while ``previewing``
    (the workspace turns it off while another step's tab is shown).
    """

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.layer = layer_chooser(napari_viewer)
        self.status = wrapping_label("")
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.controls = Container(widgets=[self.layer, self.parameters.container, self.status])
        self.previewing = True
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addStretch()
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(80)  # debounce slider drags and typing
        self._timer.timeout.connect(self._preview_in_worker)
        self._worker = None
        self._pending = False
        self.layer.changed.connect(self._layer_changed)
        napari_viewer.dims.events.current_step.connect(self.schedule_preview)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        self._layer_changed()

    def _model_changed(self, part: str) -> None:
        if part in ("parameters", "loaded"):
            self.schedule_preview()

    def _layer_changed(self, *_) -> None:
        self.schedule_preview()

    def schedule_preview(self, *_) -> None:
        if self.previewing:
            self._timer.start()

    def _preview_inputs(self):
        """(layer, frames, frame index, parameters) of the preview, or None after reporting why not."""
        try:
            layer = chosen_layer(self.viewer, self.layer)
            params = self.model.parameters
            frames = layer_frames(layer, params.channel)
        except InputError as error:
            report(self.status, error)
            return None
        return layer, frames, min(current_frame(self.viewer, layer), len(frames) - 1), params

    def update_preview(self) -> None:
        """Detect on the shown frame and draw the mask and the ROIs (here, on the calling thread)."""
        inputs = self._preview_inputs()
        if inputs is None:
            return
        layer, frames, index, params = inputs
        try:
            found = detect_frame(np.asarray(frames[index]), params)
        except InputError as error:
            report(self.status, error)
            return
        self.show_mask(found, layer.name)
        self.show_rois(found, layer.name)

    def _preview_in_worker(self) -> None:
        """The debounced preview: detection in a worker thread (the GUI never waits for it, even on
        a 2048 x 2048 frame or while numba loads its kernels), the layers drawn when it is done;
        a request while one runs is taken up when it ends."""
        from napari.qt.threading import create_worker

        if self._worker is not None:
            self._pending = True
            return
        inputs = self._preview_inputs()
        if inputs is None:
            return
        layer, frames, index, params = inputs
        self._pending = False
        name = layer.name
        self._worker = create_worker(
            _detect,
            frames,
            index,
            params,
            _connect={
                "returned": lambda found: self._show_found(found, name),
                "errored": self._preview_failed,
                "finished": self._preview_done,
            },
        )

    def _show_found(self, found, name: str) -> None:
        self.show_mask(found, name)
        QTimer.singleShot(0, lambda: self.show_rois(found, name))  # two shorter pauses than one long

    def _preview_failed(self, error: Exception) -> None:
        report(self.status, error)

    def _preview_done(self) -> None:
        self._worker = None
        if self._pending:
            self._pending = False
            self._timer.start()

    def show_mask(self, found, name: str) -> None:
        """The detection mask as an Image layer over the image ``name`` (transparent where 0)."""
        if name not in self.viewer.layers:
            return
        placement = image_placement(self.viewer, name)
        mask = found.mask.astype(np.uint8)
        existing = self.viewer.layers[MASK_LAYER] if MASK_LAYER in self.viewer.layers else None
        if isinstance(existing, Image) and existing.data.shape == mask.shape:
            existing.data[...] = mask  # in place: no new contrast range to compute, one refresh
            place_layer(existing, placement)
            existing.refresh()
        else:
            if existing is not None:
                self.viewer.layers.remove(existing)  # another frame size
            self.viewer.add_image(
                mask,
                name=MASK_LAYER,
                opacity=0.45,
                colormap=MASK_COLOURS,
                contrast_limits=(0, 1),
                interpolation2d="nearest",
                **placement,
            )

    def show_rois(self, found, name: str) -> None:
        """The ROIs as rectangles, and the threshold's numbers in the status line."""
        if name not in self.viewer.layers:
            return
        placement = image_placement(self.viewer, name)
        rectangles = roi_rectangles(found.rois)
        existing = self.viewer.layers[ROI_LAYER] if ROI_LAYER in self.viewer.layers else None
        if isinstance(existing, Shapes):
            place_layer(existing, placement)
            # one assignment, one refresh (clearing and adding would draw twice); new shapes take the
            # layer's current colours and an edge width of 1
            existing.data = [(rectangle, "rectangle") for rectangle in rectangles]
        else:
            self.viewer.add_shapes(
                rectangles or None,
                shape_type="rectangle",
                name=ROI_LAYER,
                edge_color="yellow",
                face_color="transparent",
                edge_width=1,
                **placement,
            )
        if np.isfinite(found.threshold):  # the paper's one threshold
            succeeded(
                self.status,
                f"b = {found.background:.4g}, m = {found.maximum:.4g}, t = {found.threshold:.4g}: "
                f"{found.n_rois} ROI(s)",
            )
        else:
            succeeded(
                self.status,
                f"local threshold: b ~ {found.background:.4g}, noise {found.noise:.3g}, "
                f"each ROI at a quarter of its own peak: {found.n_rois} ROI(s)",
            )


def _detect(frames, index: int, params):
    """Step 1 on frame ``index`` (read here: a lazy stack's frame is read in the worker too)."""
    return detect_frame(np.asarray(frames[index]), params)
