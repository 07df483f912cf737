"""Fit inspector: the fits in a sortable table; a row shows its ROI, the fitted model and the residual."""

from __future__ import annotations

from magicgui.widgets import CheckBox, Container, PushButton
from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
from matplotlib.figure import Figure
from qtpy.QtCore import Qt
from qtpy.QtWidgets import QAbstractItemView, QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget

from ..localize import fit_images
from ._common import image_placement, layer_frames, report, wrapping_label
from ._model import get_model

COLUMNS = ["frame", "x_px", "y_px", "sigma_px", "photons", "rms", "iterations", "status"]


class _NumberItem(QTableWidgetItem):
    """A table cell that sorts by its number, not its text."""

    def __lt__(self, other) -> bool:
        return self.data(Qt.ItemDataRole.UserRole) < other.data(Qt.ItemDataRole.UserRole)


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
        self.table = QTableWidget(0, len(COLUMNS) + 1)
        self.table.setHorizontalHeaderLabels(COLUMNS + ["excluded"])
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSortingEnabled(True)
        self.figure = Figure(figsize=(5, 1.8), layout="constrained")
        self.canvas = FigureCanvasQTAgg(self.figure)
        self.axes = self.figure.subplots(1, 3)
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addWidget(self.table)
        layout.addWidget(self.canvas)
        self.flagged_only.changed.connect(self.refresh)
        self.exclude_button.changed.connect(self.toggle_excluded)
        self.table.itemSelectionChanged.connect(self.show_selected)
        self.model.changed.connect(lambda part: self.refresh() if part in ("localizations", "exclusions") else None)
        self.refresh()

    def refresh(self, *_) -> None:
        """Fill the table from the model's localizations."""
        table = self.model.localizations
        self.table.setSortingEnabled(False)
        self.table.setRowCount(0)
        if table is None:
            self.status.value = "no fits yet: run the Fit widget"
            self.table.setSortingEnabled(True)
            return
        shown = table[table["status"] != "converged"] if self.flagged_only.value else table
        self.table.setRowCount(len(shown))
        for row, (label, fit) in enumerate(shown.iterrows()):
            for column, name in enumerate(COLUMNS):
                value = fit[name]
                if isinstance(value, str):
                    item = QTableWidgetItem(value)
                else:
                    item = _NumberItem(f"{value:.6g}" if isinstance(value, float) else str(value))
                    item.setData(Qt.ItemDataRole.UserRole, float(value))
                if column == 0:
                    item.setData(Qt.ItemDataRole.UserRole + 1, int(label))  # the fit's row in the model
                self.table.setItem(row, column, item)
            self.table.setItem(row, len(COLUMNS), QTableWidgetItem("yes" if label in self.model.excluded else ""))
        self.table.setSortingEnabled(True)
        self.status.value = f"{len(shown)} of {len(table)} fits shown"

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
        """Move to the fit's frame, centre its ROI, and draw data, model and residual."""
        label = self.selected_label()
        if label is None:
            return
        fit = self.model.localizations.loc[label]
        name = self.model.image_layer
        if name is None or name not in self.viewer.layers:
            report(self.status, "the image layer of these fits is gone; its ROIs cannot be shown")
            return
        layer = self.viewer.layers[name]
        frames = layer_frames(layer, self.model.parameters.channel)
        frame = int(fit["frame"])
        if layer.data.ndim > (3 if layer.rgb else 2):
            self.viewer.dims.set_current_step(0, frame)
        placement = image_placement(self.viewer, name)
        (sy, sx), (ty, tx) = placement["scale"], placement["translate"]
        camera = self.viewer.scene.camera if hasattr(self.viewer, "scene") else self.viewer.camera
        camera.center = (0.0, (fit["roi_y0"] + fit["roi_y1"] - 1) / 2 * sy + ty,
                         (fit["roi_x0"] + fit["roi_x1"] - 1) / 2 * sx + tx)
        self.images = fit_images(frames[frame], fit, self.model.parameters)
        for axes, (title, image) in zip(self.axes, self.images.items()):
            axes.clear()
            axes.imshow(image, cmap="gray" if title != "residual" else "RdBu_r")
            axes.set_title(title, fontsize=8)
            axes.set_xticks([])
            axes.set_yticks([])
        self.canvas.draw_idle()
        self.status.value = f"frame {frame}: {fit['status']}"

    def toggle_excluded(self, *_) -> None:
        label = self.selected_label()
        if label is None:
            report(self.status, "select a fit in the table first")
            return
        self.model.set_excluded(label, label not in self.model.excluded)
        self.select_fit(label)  # the table was refilled: keep the fit selected
