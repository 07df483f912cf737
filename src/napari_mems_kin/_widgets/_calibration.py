"""Calibration: the image analysed, its pixel size, and the camera's offset and gain, up front."""

from __future__ import annotations

import math

from magicgui.widgets import Container
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..config.parameters import Parameters
from ..errors import InputError
from ._common import layer_chooser, layer_pixel_size_nm, place_overlays, report, wrapping_label
from ._controls import ParameterControls
from ._model import get_model

#: the parameters this widget shows: pixel size, its uncertainty, camera offset and gain, channel
PARAMETER_NAMES = tuple(Parameters.names_for_widget("calibration"))
UNCALIBRATED = "uncalibrated: photons and precision in ADU until camera gain and offset are given"
#: the state line's colour when something is missing
_WARNING_STYLE = "color: #ffb347;"


def calibration_state(parameters: Parameters, pixel_source: str) -> tuple[str, bool]:
    """What the state line says and whether it is a warning.

    Parameters
    ----------
    parameters : Parameters
    pixel_source : str
        Where the pixel size came from: ``"file"``, ``"entered"`` or ``""`` (none yet).
    """
    lines, warning = [], False
    size = parameters.pixel_size_nm
    if size is None:
        lines.append("pixel size unknown: the file does not give it; enter it (nm) - the image is in pixels until then")
        warning = True
    else:
        origin = {"file": "read from the file", "entered": "entered here"}.get(pixel_source, "in use")
        lines.append(f"pixel size {size:.6g} nm ({origin})")
    if parameters.calibrated:
        lines.append(
            f"camera: offset {parameters.offset_adu:.6g} ADU, gain {parameters.gain_adu_per_photon:.6g} "
            "ADU/photon: photons and precision in photons"
        )
    else:
        lines.append(UNCALIBRATED)
        warning = True
    return "\n".join(lines), warning


class CalibrationWidget(QWidget):
    """The image to analyse and its calibration, in one place.

    The pixel size is read from the file's metadata when it is there (the reader puts it in
    ``metadata["pixel_size_nm"]`` and the layer's scale); when it is not, the state line asks for
    it. Setting it rescales the image layer (and the plugin's layers over it) to nm, with a scale
    bar. Until camera gain and offset are given, the state line says that photons and the
    precision are in ADU.
    """

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.layer = layer_chooser(napari_viewer)
        self.layer.tooltip = "the image stack every step analyses"
        self.state = wrapping_label("")
        self.status = wrapping_label("")
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.controls = Container(widgets=[self.layer, self.parameters.container, self.state, self.status])
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.controls.native)
        self._pixel_source = ""
        self.layer.changed.connect(self._layer_changed)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        self._layer_changed()

    def _layer_changed(self, *_) -> None:
        """A newly chosen image: its pixel size if the file gives one, else the one in use applied to it."""
        name = self.layer.value
        if name is None or name not in self.viewer.layers:
            self.show_state()
            return
        size = layer_pixel_size_nm(self.viewer.layers[name])
        changes = {"channel": "auto"}
        if size:
            changes["pixel_size_nm"] = size
        try:
            self.model.update_parameters(**changes)
        except InputError as error:
            report(self.status, error)
        if size:
            self._pixel_source = "file"
        self.rescale()
        self.show_state()

    def _model_changed(self, part: str) -> None:
        if part in ("parameters", "loaded"):
            size = self.model.parameters.pixel_size_nm
            layer = self._layer()
            if size is not None and layer is not None and not _same(layer_pixel_size_nm(layer), size):
                self._pixel_source = "entered" if part == "parameters" else "file"
                self.rescale()
            self.show_state()

    def _layer(self):
        name = self.layer.value
        return self.viewer.layers[name] if name is not None and name in self.viewer.layers else None

    def rescale(self) -> None:
        """Give the image layer the pixel size in use as its (y, x) scale, in nm, and place the
        plugin's layers over it again."""
        layer, size = self._layer(), self.model.parameters.pixel_size_nm
        if layer is None or size is None:
            return
        scale = list(layer.scale)
        if _same(scale[-1], size) and _same(scale[-2], size):
            return
        scale[-2:] = [size, size]
        layer.scale = scale
        if hasattr(layer, "units"):  # the scale bar reads nm, not "5 kpixel"
            units = [str(u) for u in layer.units]
            units[-2:] = ["nm", "nm"]
            layer.units = units
        if isinstance(layer.metadata, dict):
            layer.metadata["pixel_size_nm"] = size
        place_overlays(self.viewer, layer.name)
        canvas_overlays = getattr(getattr(self.viewer, "canvas", None), "overlays", None)
        (canvas_overlays.scale_bar if canvas_overlays is not None else self.viewer.scale_bar).visible = True
        self.viewer.reset_view()

    def show_state(self) -> None:
        text, warning = calibration_state(self.model.parameters, self._pixel_source)
        self.state.value = text
        self.state.native.setStyleSheet(_WARNING_STYLE if warning else "")


def _same(a, b) -> bool:
    return a is not None and b is not None and math.isclose(float(a), float(b), rel_tol=1e-12)
