"""Detect: Step 1 with a live preview of the mask and the ROIs on the current frame."""

from __future__ import annotations

import numpy as np
from magicgui.widgets import ComboBox, Container, FloatSpinBox, Label, SpinBox
from napari.layers import Labels, Shapes
from qtpy.QtCore import QTimer
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..detect import DetectionParameters, detect_frame
from ..errors import InputError
from ._common import (chosen_layer, current_frame, image_placement, layer_chooser, layer_frames,
                      layer_pixel_size_nm, report)
from ._model import get_model

MASK_LAYER = "detection mask"
ROI_LAYER = "detection ROIs"


def roi_rectangles(rois: np.ndarray) -> list[np.ndarray]:
    """Shapes-layer rectangles (corners in (y, x) data coordinates) of half-open pixel boxes."""
    return [np.array([[y0 - 0.5, x0 - 0.5], [y1 - 0.5, x1 - 0.5]]) for x0, y0, x1, y1 in rois]


class DetectWidget(QWidget):
    """Threshold ``t = b + (m - b) / k``, area opening and bounding boxes, previewed live."""

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.layer = layer_chooser(napari_viewer)
        self.channel = ComboBox(label="channel", choices=["auto", "gray", "red", "green", "blue"], value="auto")
        self.k = FloatSpinBox(label="k", value=4.0, min=0.1, max=100.0, step=0.5)
        self.background = ComboBox(label="background", choices=["median", "mean", "mode"], value="median")
        self.min_area = SpinBox(label="min area (px)", value=9, min=1, max=10000)
        self.connectivity = ComboBox(label="connectivity", choices=[8, 4], value=8)
        self.margin = SpinBox(label="margin (px)", value=0, min=0, max=50)
        self.pixel_size = FloatSpinBox(label="pixel size (nm)", value=0.0, min=0.0, max=1e5, step=0.01)
        self.status = Label(value="")
        self.controls = Container(widgets=[self.layer, self.channel, self.k, self.background, self.min_area,
                                           self.connectivity, self.margin, self.pixel_size, self.status])
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addStretch()
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(80)  # debounce slider drags and typing
        self._timer.timeout.connect(self.update_preview)
        for widget in (self.channel, self.k, self.background, self.min_area, self.connectivity, self.margin):
            widget.changed.connect(self.schedule_preview)
        self.layer.changed.connect(self._layer_changed)
        self.pixel_size.changed.connect(lambda value: setattr(self.model, "pixel_size_nm", value or None))
        napari_viewer.dims.events.current_step.connect(self.schedule_preview)
        self.model.changed.connect(self._model_changed)
        self._layer_changed()

    def _model_changed(self, part: str) -> None:
        """Loaded parameters show in the controls (and are not written back over)."""
        if part != "loaded":
            return
        values = self.model.parameters
        for name, widget in (("k", self.k), ("background", self.background), ("min_area", self.min_area),
                             ("connectivity", self.connectivity), ("margin_px", self.margin), ("channel", self.channel)):
            if name in values:
                widget.value = values[name]
        if self.model.pixel_size_nm:
            self.pixel_size.value = self.model.pixel_size_nm

    def parameters(self) -> dict:
        return {"k": self.k.value, "background": self.background.value, "min_area": self.min_area.value,
                "connectivity": int(self.connectivity.value), "margin_px": self.margin.value,
                "channel": self.channel.value}

    def _layer_changed(self, *_) -> None:
        name = self.layer.value
        if name is not None and name in self.viewer.layers:
            size = layer_pixel_size_nm(self.viewer.layers[name])
            if size:
                self.pixel_size.value = size
            self.model.pixel_size_nm = size or self.model.pixel_size_nm
            self.channel.value = "auto"
        self.schedule_preview()

    def schedule_preview(self, *_) -> None:
        self._timer.start()

    def update_preview(self) -> None:
        """Detect on the shown frame and draw the mask and the ROIs."""
        try:
            layer = chosen_layer(self.viewer, self.layer)
            frames = layer_frames(layer, self.channel.value)
            options = self.parameters()
            channel = options.pop("channel")
            found = detect_frame(np.asarray(frames[min(current_frame(self.viewer, layer), len(frames) - 1)]),
                                 DetectionParameters(**options))
        except InputError as error:
            report(self.status, str(error))
            return
        self.model.update_parameters(**options, channel=channel)
        placement = image_placement(self.viewer, layer.name)
        mask = found.mask.astype(np.uint8)
        existing = self.viewer.layers[MASK_LAYER] if MASK_LAYER in self.viewer.layers else None
        if isinstance(existing, Labels):
            existing.data = mask
            existing.scale, existing.translate = placement["scale"], placement["translate"]
        else:
            self.viewer.add_labels(mask, name=MASK_LAYER, opacity=0.4, **placement)
        rectangles = roi_rectangles(found.rois)
        existing = self.viewer.layers[ROI_LAYER] if ROI_LAYER in self.viewer.layers else None
        if isinstance(existing, Shapes):
            existing.data = []
            existing.scale, existing.translate = placement["scale"], placement["translate"]
            if rectangles:
                existing.add_rectangles(rectangles, edge_color="yellow", face_color="transparent", edge_width=0.5)
        else:
            self.viewer.add_shapes(rectangles or None, shape_type="rectangle", name=ROI_LAYER, edge_color="yellow",
                                   face_color="transparent", edge_width=0.5, **placement)
        self.status.value = (f"b = {found.background:.4g}, m = {found.maximum:.4g}, t = {found.threshold:.4g}: "
                             f"{found.n_rois} ROI(s)")
