"""Fit: Steps 2-3 on every frame (or a range) in a worker thread, shown as a Points layer."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pandas as pd
from magicgui.widgets import ComboBox, Container, Label, PushButton, SpinBox
from napari.layers import Points, Shapes
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..errors import InputError
from ..detect import DetectionParameters
from ..localize import EXTRA_COLUMNS, LOCALIZATION_COLUMNS, LocalizeParameters, _split_options, iter_batches
from ._common import (chosen_layer, current_frame, image_placement, layer_chooser, layer_frames,
                      layer_pixel_size_nm, report)
from ._detect import roi_rectangles
from ._model import get_model

POINTS_LAYER = "fits"
FIT_ROI_LAYER = "fit ROIs"
STATUS_COLOURS = {"converged": (0.2, 0.9, 0.3, 1.0), "flagged": (1.0, 0.65, 0.0, 1.0), "failed": (1.0, 0.2, 0.2, 1.0)}


def status_colours(status: pd.Series) -> np.ndarray:
    """RGBA per fit: green converged, orange flagged, red not converged or excluded."""
    kind = np.where(status == "converged", "converged", np.where(status.str.startswith("flagged"), "flagged", "failed"))
    return np.array([STATUS_COLOURS[k] for k in kind]).reshape(-1, 4)


def _batches(*args):
    """``iter_batches`` for a worker: a RuntimeError would be taken by the worker for its own
    deletion and swallowed (the widget would wait for ever), so it travels as another type."""
    try:
        yield from iter_batches(*args)
    except RuntimeError as error:
        raise ValueError(str(error)) from error


def points_data(table: pd.DataFrame) -> np.ndarray:
    """(frame, y, x) per fit, in the image's data coordinates (pixels)."""
    return table[["frame", "y_px", "x_px"]].to_numpy(np.float64)


class FitWidget(QWidget):
    """Runs ``localize`` over the chosen frames with napari's progress bar and a cancel button."""

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.layer = layer_chooser(napari_viewer)
        self.estimator = ComboBox(label="estimator", choices=["lsq", "wlsq", "mle"], value="lsq")
        self.psf = ComboBox(label="PSF", choices=["gaussian", "integrated"], value="gaussian")
        self.first = SpinBox(label="first frame", value=0, min=0, max=10**7)
        self.last = SpinBox(label="last frame (0: all)", value=0, min=0, max=10**7)
        self.run_button = PushButton(text="Fit")
        self.cancel_button = PushButton(text="Cancel", enabled=False)
        self.status = Label(value="")
        self.controls = Container(widgets=[self.layer, self.estimator, self.psf, self.first, self.last,
                                           self.run_button, self.cancel_button, self.status])
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addStretch()
        self.worker = None
        self._tables: list[pd.DataFrame] = []
        self.run_button.changed.connect(self.start)
        self.cancel_button.changed.connect(self.cancel)
        napari_viewer.dims.events.current_step.connect(self.show_frame_rois)
        self.model.changed.connect(self._model_changed)

    def _model_changed(self, part: str) -> None:
        if part == "loaded":  # loaded parameters show in the controls
            values = self.model.parameters
            self.estimator.value = values.get("estimator", self.estimator.value)
            self.psf.value = values.get("psf", self.psf.value)

    def _options(self, n_frames: int) -> dict:
        localize_names = {f.name for cls in (DetectionParameters, LocalizeParameters) for f in fields(cls)}
        options = {key: value for key, value in self.model.parameters.items() if key in localize_names}
        last = self.last.value or n_frames
        if not 0 <= self.first.value < last <= n_frames:
            raise InputError(f"frames {self.first.value} to {last}: give 0 <= first < last <= {n_frames}")
        return {**options, "estimator": self.estimator.value, "psf": self.psf.value, "frames": (self.first.value, last)}

    def start(self, *_) -> None:
        """Start the fit in a worker thread; layers are touched only when it reports back."""
        from napari.qt.threading import create_worker

        if self.worker is not None:
            return
        try:
            layer = chosen_layer(self.viewer, self.layer)
            frames = layer_frames(layer, self.model.parameters.get("channel", "auto"))
            options = self._options(frames.shape[0])
            detection, settings = _split_options(options)
        except InputError as error:
            report(self.status, str(error))
            return
        pixel = self.model.pixel_size_nm or layer_pixel_size_nm(layer)
        self.model.pixel_size_nm = pixel
        indices = range(*options["frames"])
        n_batches = -(-len(indices) // settings.batch_frames)
        self._tables = []
        self._layer_name, self._n_frames = layer.name, frames.shape[0]
        self.model.update_parameters(estimator=settings.estimator, psf=settings.psf, frames=list(options["frames"]))
        self._failed = False
        self.worker = create_worker(_batches, frames, indices, detection, settings, pixel,
                                    _progress={"total": n_batches, "desc": "fitting"},
                                    _connect={"yielded": self._tables.append, "errored": self._errored,
                                              "finished": self._finished})
        self.run_button.enabled, self.cancel_button.enabled = False, True
        self.status.value = f"fitting {len(indices)} frames..."

    def cancel(self, *_) -> None:
        if self.worker is not None:
            self.worker.quit()

    def _errored(self, error: Exception) -> None:
        self._failed = True
        report(self.status, f"the fit failed ({error}); the previous fits are kept")

    def _finished(self) -> None:
        cancelled = self.worker is not None and self.worker.abort_requested
        self.worker = None
        self.run_button.enabled, self.cancel_button.enabled = True, False
        if self._failed:
            return
        if cancelled:
            report(self.status, "fit cancelled: nothing was changed; the previous fits are kept", error=False)
            return
        columns = LOCALIZATION_COLUMNS + EXTRA_COLUMNS
        if not self._tables:
            report(self.status, "no particles were found in these frames; lower k or the minimum area (Detect)")
            return
        table = pd.concat(self._tables, ignore_index=True)[columns]
        self.model.set_localizations(table, self._layer_name, self._n_frames)
        self.show_points(table)
        flagged = int((table["status"] != "converged").sum())
        self.status.value = f"{len(table)} fits in {table['frame'].nunique()} frames ({flagged} flagged or failed)"

    def show_points(self, table: pd.DataFrame) -> None:
        if POINTS_LAYER in self.viewer.layers and isinstance(self.viewer.layers[POINTS_LAYER], Points):
            self.viewer.layers.remove(POINTS_LAYER)  # our earlier fits; the model holds the new ones
        self.viewer.add_points(points_data(table), features=table.reset_index(drop=True), name=POINTS_LAYER,
                               size=3, face_color=status_colours(table["status"]), border_width=0,
                               **image_placement(self.viewer, self._layer_name, with_time=True))
        self.show_frame_rois()

    def show_frame_rois(self, *_) -> None:
        """The ROIs of the fits in the shown frame, as a Shapes layer of rectangles."""
        table = self.model.localizations
        if table is None or self.model.image_layer not in self.viewer.layers:
            return
        layer = self.viewer.layers[self.model.image_layer]
        frame = current_frame(self.viewer, layer)
        rois = table.loc[table["frame"] == frame, ["roi_x0", "roi_y0", "roi_x1", "roi_y1"]].to_numpy()
        rectangles = roi_rectangles(rois)
        existing = self.viewer.layers[FIT_ROI_LAYER] if FIT_ROI_LAYER in self.viewer.layers else None
        if isinstance(existing, Shapes):
            existing.data = []
            if rectangles:
                existing.add_rectangles(rectangles, edge_color="magenta", face_color="transparent", edge_width=0.5)
        else:
            self.viewer.add_shapes(rectangles or None, shape_type="rectangle", name=FIT_ROI_LAYER,
                                   edge_color="magenta", face_color="transparent", edge_width=0.5,
                                   **image_placement(self.viewer, self.model.image_layer))
