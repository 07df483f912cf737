"""Constellation: which particles are the device and which are stationary references."""

from __future__ import annotations

import numpy as np
from magicgui.widgets import Container, PushButton
from qtpy.QtWidgets import QVBoxLayout, QWidget
from scipy.spatial import ConvexHull, QhullError

from ..errors import InputError
from ..parameters import Parameters
from ._common import TRACKS_LEGEND, announce, image_placement, report, show_tracks, wrapping_label
from ._controls import ParameterControls
from ._model import get_model

SELECTION_LAYER = "constellation selection"
#: the parameters this widget shows and sets: the device and reference regions
PARAMETER_NAMES = tuple(Parameters.names_for_widget("constellation"))


def shape_regions(layer) -> list[list[tuple[float, float]]]:
    """The shapes of a Shapes layer as polygons of (x, y) pixel vertices (their last two axes)."""
    return [[(float(v[-1]), float(v[-2])) for v in shape] for shape in layer.data]


def points_region(xy_px: np.ndarray, pad_px: float = 3.0) -> list[tuple[float, float]]:
    """A polygon around selected points: their convex hull grown by ``pad_px`` (a box for 1-2 points)."""
    xy = np.asarray(xy_px, np.float64).reshape(-1, 2)
    try:
        hull = xy[ConvexHull(xy).vertices]
        centre = hull.mean(axis=0)
        direction = hull - centre
        length = np.linalg.norm(direction, axis=1, keepdims=True)
        grown = hull + direction / np.where(length > 0, length, 1) * pad_px
        return [tuple(v) for v in grown]
    except (QhullError, ValueError):
        (x0, y0), (x1, y1) = xy.min(axis=0) - pad_px, xy.max(axis=0) + pad_px
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


class ConstellationWidget(QWidget):
    """Draw (rectangle or polygon) or select fit points, then mark them device or reference."""

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.help = wrapping_label("Draw on the first frame in 'constellation selection',\nor select points of 'fits'.")
        self.device_button = PushButton(text="Selection is the device")
        self.reference_button = PushButton(text="Selection holds references")
        self.automatic_button = PushButton(text="Automatic roles")
        self.status = wrapping_label("")
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.controls = Container(widgets=[self.help, self.device_button, self.reference_button,
                                           self.automatic_button, self.parameters.container, self.status])
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addStretch()
        self.device_button.changed.connect(lambda *_: self.mark("device"))
        self.reference_button.changed.connect(lambda *_: self.mark("reference"))
        self.automatic_button.changed.connect(self.automatic)
        self.model.changed.connect(self._model_changed)
        self.selection_layer()

    def _model_changed(self, part: str) -> None:
        if part == "localizations":  # draw in the pixels of the image that was fitted
            layer = self.selection_layer()
            placement = image_placement(self.viewer, self.model.image_layer)
            layer.scale, layer.translate = placement["scale"], placement["translate"]

    def selection_layer(self):
        """The Shapes layer to draw in (made, with the fitted image's placement, if missing)."""
        if SELECTION_LAYER not in self.viewer.layers:
            self.viewer.add_shapes(name=SELECTION_LAYER, ndim=2, edge_color="cyan", face_color="transparent",
                                   edge_width=1, **image_placement(self.viewer, self.model.image_layer))
        return self.viewer.layers[SELECTION_LAYER]

    def selected_regions(self) -> list:
        """Drawn shapes, else the selected fit points, as polygons in pixels."""
        shapes = self.selection_layer()
        if len(shapes.data):
            return shape_regions(shapes)
        if "fits" in self.viewer.layers and self.viewer.layers["fits"].selected_data:
            points = self.viewer.layers["fits"]
            chosen = np.array(sorted(points.selected_data))
            return [points_region(points.features.iloc[chosen][["x_px", "y_px"]].to_numpy())]
        raise InputError("nothing selected: draw a rectangle or polygon in 'constellation selection', "
                         "or select points of 'fits'")

    def mark(self, role: str) -> None:
        try:
            regions = self.selected_regions()
        except InputError as error:
            report(self.status, str(error))
            return
        previous = {key: getattr(self.model.parameters, key) for key in ("device_roi", "reference_rois")}
        try:
            if role == "device":
                if len(regions) > 1:
                    report(self.status, "draw one region for the device; the first one is used", error=False)
                self.model.update_parameters(device_roi=regions[0])
            else:
                self.model.update_parameters(reference_rois=regions)
        except InputError as error:
            report(self.status, str(error))
            return
        if self.apply():
            self.selection_layer().data = []  # used: clear it for the next selection
        else:  # keep the drawing and the earlier choice
            self.model.update_parameters(**previous)

    def automatic(self, *_) -> None:
        self.model.update_parameters(device_roi=None, reference_rois=())
        self.apply()

    def apply(self) -> bool:
        """Link and assign roles as the analysis will, and show the tracks coloured by role."""
        try:
            result = self.model.analyze()
        except InputError as error:
            report(self.status, str(error))
            return False
        announce(result.messages)
        self.model.set_result(result)
        show_tracks(self.viewer, result, self.model.image_layer)
        summary = result.summary
        self.status.value = (f"{summary['n_device_particles']} device and {summary['n_reference_particles']} "
                             f"reference particles; {TRACKS_LEGEND}")
        return True
