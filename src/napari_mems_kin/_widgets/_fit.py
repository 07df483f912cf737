"""Fit: Steps 2-3 on every frame (or a range) in a worker thread, shown as a Points layer."""

from __future__ import annotations

import numpy as np
import pandas as pd
from magicgui.widgets import Container, PushButton
from napari.layers import Points, Vectors
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..config.parameters import Parameters
from ..errors import InputError
from ..localization.localizer import frame_range, frames_per_batch, iter_batches
from ..localization.schema import concat_localizations
from ._common import (
    Redraw,
    chosen_layer,
    image_placement,
    layer_chooser,
    layer_frames,
    layer_pixel_size_nm,
    leave_a_core,
    place_layer,
    report,
    succeeded,
    wrapping_label,
)
from ._controls import ParameterControls
from ._detect import roi_edges
from ._live import FollowControls
from ._model import get_model

POINTS_LAYER = "fits"
FIT_ROI_LAYER = "fit ROIs"
#: the parameters this widget shows: Steps 2-3
PARAMETER_NAMES = tuple(Parameters.names_for_widget("fit"))
STATUS_COLOURS = {"converged": (0.2, 0.9, 0.3, 1.0), "flagged": (1.0, 0.65, 0.0, 1.0), "failed": (1.0, 0.2, 0.2, 1.0)}


def status_colours(status: pd.Series) -> np.ndarray:
    """RGBA per fit: green converged, orange flagged, red not converged or excluded."""
    kind = np.where(status == "converged", "converged", np.where(status.str.startswith("flagged"), "flagged", "failed"))
    return np.array([STATUS_COLOURS[k] for k in kind]).reshape(-1, 4)


def _batches(*args):
    """``iter_batches`` for a worker: a RuntimeError would be taken by the worker for its own
    deletion and swallowed (the widget would wait for ever), so it travels as another type."""
    leave_a_core()
    try:
        yield from iter_batches(*args)
    except RuntimeError as error:
        raise ValueError(str(error)) from error


def fits_text(table: pd.DataFrame) -> str:
    """How many fits, in how many frames, and how many of them are flagged or failed."""
    flagged = int((table["status"] != "converged").sum())
    return f"{len(table)} fits in {table['frame'].nunique()} frames ({flagged} flagged or failed)"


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
        self.status = wrapping_label("")
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.run_button = PushButton(text="Fit")
        self.cancel_button = PushButton(text="Cancel", enabled=False)
        self.follow = FollowControls(napari_viewer, self.model, self.show_fits)
        self.controls = Container(
            widgets=[  # the buttons, the status and Follow acquisition first: in view above the parameters
                self.layer,
                Container(widgets=[self.run_button, self.cancel_button], layout="horizontal", labels=False),
                self.status,
                self.follow.container,
                self.parameters.container,
            ]
        )
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addStretch()
        self.worker = None
        self._tables: list[pd.DataFrame] = []
        self._rois_of: pd.DataFrame | None = None  # the fits whose ROIs are to be drawn
        self._source_path: str | None = None
        self._redraw_rois = Redraw(self, lambda: self._rois_of is not None and self.show_rois(self._rois_of))
        self.run_button.changed.connect(self.start)
        self.cancel_button.changed.connect(self.cancel)
        if self.model.localizations is not None:  # reopened: the fits in use
            self.status.value = fits_text(self.model.localizations)

    def start(self, *_) -> None:
        """Start the fit in a worker thread; layers are touched only when it reports back."""
        from napari.qt.threading import create_worker

        if self.worker is not None:
            return
        try:
            layer = chosen_layer(self.viewer, self.layer)
            params = self.model.parameters
            if params.pixel_size_nm is None and layer_pixel_size_nm(layer):
                self.model.update_parameters(pixel_size_nm=layer_pixel_size_nm(layer))
                params = self.model.parameters
            frames = layer_frames(layer, params.channel)
            indices = frame_range(frames.shape[0], params.frames)
        except InputError as error:
            report(self.status, error)
            return
        n_batches = -(-len(indices) // frames_per_batch(params, frames.shape))
        self._tables = []
        self._layer_name, self._n_frames, self._frame_shape = layer.name, frames.shape[0], frames.shape[1:]
        self._source_path = getattr(getattr(layer, "source", None), "path", None)  # the file it was opened from
        self._failed = False
        self.worker = create_worker(
            _batches,
            frames,
            indices,
            params,
            _progress={"total": n_batches, "desc": "fitting"},
            _connect={"yielded": self._tables.append, "errored": self._errored, "finished": self._finished},
        )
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
        if not self._tables:
            report(self.status, "no particles were found in these frames; lower k or the minimum area (Detect)")
            return
        table = concat_localizations(self._tables)
        self.model.set_localizations(
            table, self._layer_name, self._n_frames, source_path=self._source_path, frame_shape_px=self._frame_shape
        )
        self.show_points(table)
        stale = "; the analysis is stale now: press Analyze (Trajectory)" if self.model.stale else ""
        succeeded(self.status, fits_text(table) + stale)

    def show_fits(self, table: pd.DataFrame, layer_name: str) -> None:
        """Show ``table``'s fits over the image layer ``layer_name`` (the Follow controls: the
        live layer's fits)."""
        self._layer_name = layer_name
        self.show_points(table)

    def show_points(self, table: pd.DataFrame) -> None:
        """The fits as the Points layer ``fits`` (our earlier one updated in place: a layer removed
        costs napari a garbage collection, some 0.3 s, on every live update)."""
        placement = image_placement(self.viewer, self._layer_name, with_time=True)
        existing = self.viewer.layers[POINTS_LAYER] if POINTS_LAYER in self.viewer.layers else None
        if isinstance(existing, Points):
            existing.data = points_data(table)
            existing.features = table.reset_index(drop=True)
            existing.face_color = status_colours(table["status"])
            place_layer(existing, placement)
        else:
            self.viewer.add_points(
                points_data(table),
                features=table.reset_index(drop=True),
                name=POINTS_LAYER,
                size=3,
                face_color=status_colours(table["status"]),
                border_width=0,
                **placement,
            )
        self._rois_of = table
        self._redraw_rois()  # at a turn of its own: each layer costs napari some 0.1 s

    def show_rois(self, table: pd.DataFrame) -> None:
        """Every fit's ROI outlined on its own frame, as the Vectors layer ``fit ROIs`` (napari shows
        the shown frame's without a redraw of ours as the frames go by: a Shapes layer rebuilt a
        frame was a freeze of some 0.2 s at each step of the slider)."""
        name = self._layer_name
        columns = ["roi_x0", "roi_y0", "roi_x1", "roi_y1"]
        if name not in self.viewer.layers or not set(columns) <= set(table.columns):
            return
        with_time = self.viewer.layers[name].ndim >= 3
        rois = table[columns].to_numpy()
        edges = roi_edges(rois, table["frame"].to_numpy() if with_time else None)
        placement = image_placement(self.viewer, name, with_time=with_time)
        existing = self.viewer.layers[FIT_ROI_LAYER] if FIT_ROI_LAYER in self.viewer.layers else None
        if isinstance(existing, Vectors) and existing.data.shape[2:] == edges.shape[2:]:
            existing.data = edges
            place_layer(existing, placement)
            return
        if existing is not None:
            self.viewer.layers.remove(FIT_ROI_LAYER)
        self.viewer.add_vectors(
            edges, name=FIT_ROI_LAYER, edge_color="magenta", edge_width=0.5, vector_style="line", **placement
        )
