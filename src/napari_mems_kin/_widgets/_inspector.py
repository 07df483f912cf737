"""Fit inspector: the fits in a sortable table; a row shows its ROI, the fitted model and the residual.

The images are pyqtgraph's (as the plots dock's): it is imported in a few tens of milliseconds
where matplotlib's first import froze the GUI for about half a second on the tab's first showing.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from magicgui.widgets import CheckBox, Container, PushButton
from qtpy.QtCore import Qt
from qtpy.QtWidgets import (
    QAbstractItemView,
    QHeaderView,
    QSizePolicy,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from ._common import image_placement, layer_frames, napari_colours, report, wrapping_label
from ._model import get_model

#: the table's columns, the verdicts first (a narrow dock shows them without scrolling)
COLUMNS = ["status", "excluded", "frame", "x_px", "y_px", "sigma_px", "photons", "rms", "iterations"]
#: the layer that rings the selected fit in the canvas
SELECTED_LAYER = "selected fit"
#: the view shows the ROI padded to this many times its size
ZOOM_PADDING = 4.0
_RING_COLOUR = "#ff00ff"
_MIN_TABLE_ROWS = 5
_MIN_FIGURE_HEIGHT = 160
#: data and model: grey; the residual: blue - white - red (matplotlib's RdBu_r), 0 white
GREYS = pg.ColorMap([0.0, 1.0], [(0, 0, 0), (255, 255, 255)], name="gray")
RESIDUAL = pg.ColorMap([0.0, 0.5, 1.0], [(33, 102, 172), (247, 247, 247), (178, 24, 43)], name="RdBu_r")
TITLES = ("data", "model", "residual")


class _NumberItem(QTableWidgetItem):
    """A table cell that sorts by its number, not its text."""

    def __lt__(self, other) -> bool:
        return self.data(Qt.ItemDataRole.UserRole) < other.data(Qt.ItemDataRole.UserRole)


def _canvas_size(viewer) -> tuple[float, float]:
    """The (height, width) of the viewer's canvas (of one view box in grid mode), in screen pixels."""
    canvas = getattr(viewer, "canvas", None)  # the canvas model from napari 0.6
    try:
        size = canvas.viewbox_size(viewer.layers)
    except Exception:
        size = getattr(canvas, "size", None) or getattr(viewer, "_canvas_size", None) or (600, 800)
    height, width = (float(v) for v in tuple(size)[-2:])
    return max(height, 1.0), max(width, 1.0)


def _limit(*images: np.ndarray) -> tuple[float, float]:
    """The finite range of the images (0, 1 if they have no finite pixel; widened if flat)."""
    values = np.concatenate([np.ravel(image) for image in images])
    values = values[np.isfinite(values)]
    if not len(values):
        return 0.0, 1.0
    low, high = float(values.min()), float(values.max())
    return (low, high) if high > low else (low - 0.5, high + 0.5)


class InspectorWidget(QWidget):
    """Browse fits (flagged ones by default), look at one, exclude it or include it again.

    The excluded fits are the parameter ``excluded_fits`` (by frame and ROI), saved with the
    others and re-applied by ``analyze --params``.
    """

    #: the parameters this widget sets
    parameter_names = ("excluded_fits",)

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.flagged_only = CheckBox(text="flagged and failed fits only", value=True)
        self.exclude_button = PushButton(text="Exclude / include the selected fit")
        self.status = wrapping_label("")
        self.controls = Container(widgets=[self.flagged_only, self.exclude_button, self.status])
        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setHorizontalHeaderLabels(COLUMNS)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSortingEnabled(True)
        self.table.sortItems(COLUMNS.index("frame"))  # at first by frame, not by the status in column 0
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Interactive)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.table.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAsNeeded)
        self.table.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Expanding)  # no width from its columns
        self.table.setMinimumWidth(120)
        rows = self.table.verticalHeader().defaultSectionSize() * _MIN_TABLE_ROWS
        header = self.table.horizontalHeader().sizeHint().height()
        self.table.setMinimumHeight(
            rows + header + 2 * self.table.frameWidth() + self.table.horizontalScrollBar().sizeHint().height()
        )
        background, self._text = napari_colours()
        self.canvas = pg.GraphicsLayoutWidget()
        self.canvas.setBackground(background)
        self.canvas.setMinimumHeight(_MIN_FIGURE_HEIGHT)
        self.canvas.setMinimumWidth(120)
        self.canvas.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Expanding)
        self.titles, self.views, self._pictures = [], [], []
        for column, title in enumerate(TITLES):
            self.titles.append(self.canvas.addLabel(title, row=0, col=column, color=self._text, size="8pt"))
            view = self.canvas.addViewBox(row=1, col=column, lockAspect=True, enableMouse=False, invertY=True)
            picture = pg.ImageItem(axisOrder="row-major")
            view.addItem(picture)
            self.views.append(view)
            self._pictures.append(picture)
        # below the images: a narrow dock keeps its width for them; data and model share one bar
        self._colourbars = [
            pg.ColorBarItem(colorMap=GREYS, interactive=False, orientation="horizontal", width=10),
            pg.ColorBarItem(colorMap=RESIDUAL, interactive=False, orientation="horizontal", width=10),
        ]
        self._colourbars[0].setImageItem(self._pictures[:2])
        self._colourbars[1].setImageItem(self._pictures[2])
        self.canvas.addItem(self._colourbars[0], row=2, col=0, colspan=2)
        self.canvas.addItem(self._colourbars[1], row=2, col=2)
        for bar in self._colourbars:
            for axis in bar.axis if isinstance(bar.axis, (list, tuple)) else [bar.axis]:
                axis.setTextPen(self._text)
                axis.setPen(self._text)
        self.images: dict = {}
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addWidget(self.table, 1)
        layout.addWidget(self.canvas, 1)
        self.flagged_only.changed.connect(self.refresh)
        self.exclude_button.changed.connect(self.toggle_excluded)
        self.table.itemSelectionChanged.connect(self.show_selected)
        self.model.changed.connect(lambda part: self._model_changed(part))
        self.refresh()

    def _model_changed(self, part: str) -> None:
        if part == "localizations":  # new fits: the ring of an old one would mislead
            ring = self.viewer.layers[SELECTED_LAYER] if SELECTED_LAYER in self.viewer.layers else None
            if ring is not None and len(ring.data):
                ring.data = np.empty((0, ring.ndim))
        if part in ("localizations", "exclusions"):
            self.refresh()

    def refresh(self, *_) -> None:
        """Fill the table from the model's localizations.

        With "flagged and failed fits only" ticked the table shows the fits not converged, or
        excluded; when there is none it shows every fit and the status line says so.
        """
        table = self.model.localizations
        self.table.setSortingEnabled(False)
        self.table.setRowCount(0)
        if table is None:
            self.status.value = "no fits yet: run the Fit widget"
            self.table.setSortingEnabled(True)
            return
        excluded = self.model.excluded
        note = ""
        shown = table
        if self.flagged_only.value:
            wanted = (table["status"] != "converged").to_numpy() | table.index.isin(list(excluded))
            if wanted.any():
                shown = table[wanted]
            else:
                note = f"no fit is flagged, failed or excluded: showing all {len(table)} fits"
        self.table.setRowCount(len(shown))
        for row, (label, fit) in enumerate(shown.iterrows()):
            for column, name in enumerate(COLUMNS):
                if name == "excluded":
                    item = QTableWidgetItem("yes" if label in excluded else "")
                else:
                    value = fit[name]
                    if isinstance(value, str):
                        item = QTableWidgetItem(value)
                    else:
                        item = _NumberItem(f"{value:.6g}" if isinstance(value, float) else str(value))
                        item.setData(Qt.ItemDataRole.UserRole, float(value))
                if column == 0:
                    item.setData(Qt.ItemDataRole.UserRole + 1, int(label))  # the fit's row in the model
                self.table.setItem(row, column, item)
        self.table.setSortingEnabled(True)
        self.table.resizeColumnsToContents()
        self.status.value = note or f"{len(shown)} of {len(table)} fits shown"

    def selected_label(self) -> int | None:
        rows = self.table.selectionModel().selectedRows() if self.table.selectionModel() else []
        if not rows:
            return None
        return int(self.table.item(rows[0].row(), 0).data(Qt.ItemDataRole.UserRole + 1))

    def select_fit(self, label: int) -> bool:
        """Select the table row of the fit with this row label; False if it is not shown."""
        for row in range(self.table.rowCount()):
            if int(self.table.item(row, 0).data(Qt.ItemDataRole.UserRole + 1)) == label:
                self.table.selectRow(row)
                return True
        return False

    def show_selected(self) -> None:
        """Move to the fit's frame, zoom to its ROI, ring it, and draw data, model and residual."""
        label = self.selected_label()
        if label is None:
            return
        fit = self.model.localizations.loc[label]
        name = self.model.image_layer
        if name is None or name not in self.viewer.layers:
            report(self.status, "the image layer of these fits is gone; its ROIs cannot be shown")
            return
        layer = self.viewer.layers[name]
        frame = int(fit["frame"])
        if not hasattr(layer, "rgb"):  # a localization table's Points: positions without pixels
            if layer.ndim >= 3:
                self.viewer.dims.set_current_step(0, frame)
            self._ring(fit, name)
            self._zoom_to(fit, name)
            for picture in self._pictures:
                picture.clear()
            self.status.value = (
                f"frame {frame}: {fit['status']}, x {fit['x_px']:.2f} px, y {fit['y_px']:.2f} px, "
                f"precision {fit['precision_nm']:.2f} nm (from a localization table: no pixels to "
                "show)"
            )
            return
        frames = layer_frames(layer, self.model.parameters.channel)
        if layer.data.ndim > (3 if layer.rgb else 2):
            self.viewer.dims.set_current_step(0, frame)
        self._ring(fit, name)
        self._zoom_to(fit, name)
        from ..localization.localizer import fit_images

        self.images = fit_images(frames[frame], fit, self.model.parameters)
        self._draw()
        self.status.value = f"frame {frame}: {fit['status']}"

    def _zoom_to(self, fit, name: str) -> None:
        """Centre the camera on the fit's ROI and zoom so that the ROI, padded to ZOOM_PADDING
        times its size, fills the canvas."""
        placement = image_placement(self.viewer, name)
        (sy, sx), (ty, tx) = placement["scale"], placement["translate"]
        camera = self.viewer.scene.camera if hasattr(self.viewer, "scene") else self.viewer.camera
        camera.center = (
            0.0,
            (fit["roi_y0"] + fit["roi_y1"] - 1) / 2 * sy + ty,
            (fit["roi_x0"] + fit["roi_x1"] - 1) / 2 * sx + tx,
        )
        box_h = max(float(fit["roi_y1"] - fit["roi_y0"]), 1.0) * abs(sy) * ZOOM_PADDING  # world units
        box_w = max(float(fit["roi_x1"] - fit["roi_x0"]), 1.0) * abs(sx) * ZOOM_PADDING
        height, width = _canvas_size(self.viewer)
        camera.zoom = min(height / box_h, width / box_w)

    def _ring(self, fit, name: str) -> None:
        """The "selected fit" Points layer: a ring at the fit, on the image's placement; updated,
        or made (the layer selection then stays as it was)."""
        from napari.layers import Points

        image = self.viewer.layers[name]
        with_time = image.ndim >= 3
        position = [float(fit["y_px"]), float(fit["x_px"])]
        if with_time:
            position.insert(0, float(fit["frame"]))
        data = np.array([position]) if np.all(np.isfinite(position)) else np.empty((0, len(position)))
        size = float(max(fit["roi_y1"] - fit["roi_y0"], fit["roi_x1"] - fit["roi_x0"], 1))
        placement = image_placement(self.viewer, name, with_time=with_time)
        existing = self.viewer.layers[SELECTED_LAYER] if SELECTED_LAYER in self.viewer.layers else None
        if isinstance(existing, Points) and existing.ndim == data.shape[1]:
            existing.scale, existing.translate = placement["scale"], placement["translate"]
            existing.data = data
            existing.size = size
            existing.face_color = "transparent"
            existing.border_color = _RING_COLOUR
            return
        selection = self.viewer.layers.selection
        active, selected = selection.active, set(selection)
        if existing is not None:  # not ours, or of other dimensions: replaced
            self.viewer.layers.remove(existing)
        self.viewer.add_points(
            data,
            name=SELECTED_LAYER,
            size=size,
            face_color="transparent",
            border_color=_RING_COLOUR,
            border_width=0.12,
            border_width_is_relative=True,
            **placement,
        )
        if selection.active is not active or set(selection) != selected:
            selection.clear()
            selection.update(layer for layer in selected if layer in self.viewer.layers)
            if active is not None and active in self.viewer.layers:
                selection.active = active

    def _draw(self) -> None:
        """Data and model on one colour scale with a colour bar, the residual on a symmetric
        diverging one with its own."""
        # fit_images divides by the camera gain, when there is one: then photons (above the offset, if given)
        unit = "ADU" if self.model.parameters.camera_gain_adu_per_photon is None else "photons"
        data, fitted, residual = self.images["data"], self.images["model"], self.images["residual"]
        low, high = _limit(data, fitted)
        finite = np.abs(residual[np.isfinite(residual)])
        spread = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
        for picture, image in zip(self._pictures, (data, fitted, residual)):
            picture.setImage(np.nan_to_num(np.asarray(image, np.float64), nan=low), autoLevels=False)
        self._colourbars[0].setLevels((low, high))
        self._colourbars[1].setLevels((-spread, spread))
        for view in self.views:
            view.autoRange(padding=0)
        for label, title in zip(self.titles, TITLES):
            label.setText(f"{title} ({unit})", color=self._text, size="8pt")

    def toggle_excluded(self, *_) -> None:
        label = self.selected_label()
        if label is None:
            report(self.status, "select a fit in the table first")
            return
        self.model.set_excluded(label, label not in self.model.excluded)
        self.select_fit(label)  # the table was refilled: keep the fit selected
