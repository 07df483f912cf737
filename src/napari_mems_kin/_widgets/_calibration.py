"""Calibration: the image analysed, its pixel size, and the camera's offset and gain, up front; and
the grid calibration (Calibrate from grid), whose calib.json then gives the pixel size."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np
from magicgui.widgets import ComboBox, Container, LineEdit, PushButton
from qtpy.QtWidgets import QFileDialog, QMessageBox, QVBoxLayout, QWidget

from ..config.parameters import Parameters
from ..errors import InputError
from ._common import (
    Job,
    chosen_layer,
    image_placement,
    layer_chooser,
    layer_frames,
    layer_pixel_size_nm,
    place_layer,
    place_overlays,
    report,
    succeeded,
    wrapping_label,
)
from ._controls import ParameterControls
from ._model import get_model

#: the parameters this widget shows: pixel size, its uncertainty, camera offset and gain, channel
PARAMETER_NAMES = tuple(Parameters.names_for_widget("calibration"))
UNCALIBRATED = "uncalibrated: photons and precision in ADU until camera gain and offset are given"
#: the state line's colour when something is missing
_WARNING_STYLE = "color: #ffb347;"


#: the Vectors layer of a grid calibration's residuals
RESIDUALS_LAYER = "grid residuals"
#: before (without distortion) and after (the model chosen): the residual vectors' colours
RESIDUAL_COLOURS = ("#ff9f1c", "#4f9dff")


def residual_vectors(fit) -> tuple[np.ndarray, np.ndarray, float]:
    """A grid fit's residual vectors for a napari Vectors layer: ``(n, 2, 2)`` data in the image's
    (y, x) pixels, before (without distortion) then after, their colours, and the arrows' scale
    (px of arrow a nm): the longest 0.8 of a lattice cell."""
    from ..results.figures import grid_residual_arrows

    where, before, after, px_per_nm = grid_residual_arrows(fit)
    yx = where[:, ::-1]  # napari's order
    arrows = [np.stack([yx, vectors[:, ::-1] * px_per_nm], 1) for vectors in (before, after)]
    data = np.concatenate(arrows)
    colours = np.array([RESIDUAL_COLOURS[0]] * len(where) + [RESIDUAL_COLOURS[1]] * len(where))
    return data, colours, px_per_nm


def _number_text(text: str, what: str, positive: bool) -> float:
    try:
        value = float(str(text).strip())
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        need = "a positive number" if positive else "0 or more"
        raise InputError(f"{what} {text!r}: give {need} of nm")
    return value


class GridCalibrationPanel:
    """Calibrate from a grid: a stack of a grid of known pitch fitted as a lattice
    (:func:`~napari_mems_kin.calibration.lattice.fit_grid`, in a worker), its residual vectors
    over the grid (before and after the distortion model), and Save calib.json, which then gives
    the analysis its pixel size, uncertainty and distortion (the ``calibration`` parameter).
    """

    def __init__(self, viewer, model) -> None:
        from ..calibration.lattice import LATTICES

        self.viewer, self.model = viewer, model
        self.grid = layer_chooser(viewer, label="grid stack")
        self.grid.tooltip = "a stack of a still calibration grid (apertures or beads on a lattice of known pitch)"
        self.pitch = LineEdit(label="grid pitch (nm)")
        self.pitch.tooltip = "the grid's pitch in the object plane, nm (its maker's)"
        self.pitch_uncertainty = LineEdit(label="pitch unc. (nm)", value="0")
        self.pitch_uncertainty.tooltip = "the pitch's standard uncertainty, nm (Type B, its maker's)"
        self.lattice = ComboBox(label="lattice", choices=["auto", *LATTICES])
        self.run_button = PushButton(text="Calibrate from grid")
        self.save_button = PushButton(text="Save calib.json...", enabled=False)
        self.status = wrapping_label("")
        self.container = Container(
            widgets=[
                self.grid,
                self.pitch,
                self.pitch_uncertainty,
                self.lattice,
                Container(widgets=[self.run_button, self.save_button], layout="horizontal", labels=False),
                self.status,
            ]
        )
        self.job = Job(self.status, [self.run_button])
        self.fit = None
        self.record: dict | None = None
        self.figure_png: bytes | None = None
        self.run_button.changed.connect(self.start)
        self.save_button.changed.connect(self.save)

    def start(self, *_) -> bool:
        """Fit the chosen grid stack in a worker; whether it started."""
        from ..calibration.lattice import calibration_record, fit_grid
        from ..io.files import file_sha256
        from ..localization.localizer import localize_stack
        from ..results.figures import grid_residuals_png
        from ..results.result import stack_sha256

        try:
            layer = chosen_layer(self.viewer, self.grid)
            pitch_nm = _number_text(self.pitch.value, "grid pitch", positive=True)
            pitch_u = _number_text(self.pitch_uncertainty.value, "pitch uncertainty", positive=False)
            params = dataclasses.replace(self.model.parameters, frames=None, calibration=None)
            frames = layer_frames(layer, params.channel)
        except InputError as error:
            report(self.status, error)
            return False
        nominal = layer_pixel_size_nm(layer) or params.pixel_size_nm  # a check only
        lattice, shape = self.lattice.value, tuple(frames.shape[1:])
        path = getattr(getattr(layer, "source", None), "path", None)
        layer_name = layer.name  # read here: the worker touches no layer
        source = str(path) if path else layer_name

        def work():
            table = localize_stack(frames, params)
            fit = fit_grid(table, pitch_nm, shape, lattice, pitch_u, nominal)
            digest = file_sha256(path) if path and Path(path).is_file() else stack_sha256(frames)
            return fit, calibration_record(fit, source, digest, shape), grid_residuals_png(fit), layer_name

        self.fit = self.record = self.figure_png = None  # a failed run offers no earlier fit to save
        self.save_button.enabled = False
        return self.job.start(work, self._done, desc="calibrating from the grid")

    def _done(self, value) -> None:
        self.fit, self.record, self.figure_png, layer_name = value
        fit = self.fit
        self.show_residuals(layer_name)
        x_rms, y_rms = fit.residual_rms_nm
        x0, y0 = fit.residual_rms_before_nm
        self.save_button.enabled = True
        succeeded(
            self.status,
            f"pixel size {fit.pixel_size_nm:.5g} ± {fit.pixel_size_uncertainty_nm:.2g} nm, distortion {fit.model}, "
            f"from {fit.n_points} points of a {fit.lattice} grid; residual RMS {x_rms:.2g}, {y_rms:.2g} nm "
            f"(without distortion {x0:.2g}, {y0:.2g}); Save calib.json to use it",
        )

    def show_residuals(self, layer_name: str) -> None:
        """The fit's residual vectors over the grid layer (orange: without distortion; blue: after)."""
        from napari.layers import Vectors

        data, colours, _ = residual_vectors(self.fit)
        placement = image_placement(self.viewer, layer_name)
        existing = self.viewer.layers[RESIDUALS_LAYER] if RESIDUALS_LAYER in self.viewer.layers else None
        if isinstance(existing, Vectors):
            existing.data = data
            existing.edge_color = colours
            place_layer(existing, placement)
        else:
            self.viewer.add_vectors(
                data, name=RESIDUALS_LAYER, edge_color=colours, edge_width=1.5, vector_style="arrow", **placement
            )

    def save(self, *_) -> None:
        """Ask where to save calib.json (the dialog asks before replacing a file), then :meth:`save_to`."""
        if self.record is None:
            return
        from ..calibration.lattice import residuals_figure_path

        path, _ = QFileDialog.getSaveFileName(
            self.container.native, "Save the grid calibration", "calib.json", "JSON (*.json)"
        )
        if not path:
            return
        figure = residuals_figure_path(path)
        replace = False
        if figure.exists():  # the dialog asked about calib.json only
            answer = QMessageBox.question(
                self.container.native,
                "Replace the residual figure?",
                f"{figure.name} exists beside {Path(path).name}. Replace it?",
                QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
                QMessageBox.StandardButton.No,
            )
            if answer != QMessageBox.StandardButton.Yes:
                kept = f"not saved: {figure.name} is kept; save calib.json under another name"
                report(self.status, kept, error=False)
                return
            replace = True
        self.save_to(path, replace_figure=replace)

    def save_to(self, path, replace_figure: bool = False) -> bool:
        """Write calib.json (the caller asked before replacing it) and its residual figure beside
        it (an existing one only with ``replace_figure``), and use it: the ``calibration``
        parameter, with its pixel size and uncertainty. Whether it was saved."""
        from ..calibration.lattice import residuals_figure_path
        from ..io.transactions import atomic_write_bytes, atomic_write_text

        path = Path(path)
        figure = residuals_figure_path(path)
        if figure.exists() and not replace_figure:
            report(self.status, f"{figure} exists: not saved; save calib.json under another name, or replace it")
            return False
        try:
            atomic_write_text(path, json.dumps(self.record, indent=2) + "\n")
            atomic_write_bytes(figure, self.figure_png)
            self.model.update_parameters(
                calibration=str(path),
                pixel_size_nm=self.record["pixel_size_nm"],
                pixel_size_uncertainty_nm=self.record["pixel_size_uncertainty_nm"],
            )
        except (OSError, InputError) as error:
            report(self.status, f"{path}: not saved ({getattr(error, 'strerror', None) or error})")
            return False
        succeeded(self.status, f"saved {path} (and {figure.name}); the analysis uses it")
        return True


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
        origin = {"file": "read from the file", "entered": "entered here", "grid": "from the grid calibration"}.get(
            pixel_source, "in use"
        )
        lines.append(f"pixel size {size:.6g} nm ({origin})")
    if parameters.calibration is not None:
        lines.append(
            f"grid calibration {Path(parameters.calibration).name}: pixel size and distortion from it "
            f"(± {parameters.pixel_size_uncertainty_nm:.2g} nm)"
        )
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
        self.grid = GridCalibrationPanel(napari_viewer, self.model)
        self.controls = Container(
            widgets=[self.layer, self.parameters.container, self.state, self.status, self.grid.container]
        )
        self._calibration_seen: str | None = None  # the calibration file last taken
        self._calibration_values: tuple[float, float] | None = None  # its pixel size and uncertainty
        self._before_calibration: tuple | None = None  # (pixel size, uncertainty, source) before it
        self._plain: tuple = (self.model.parameters.pixel_size_nm, self.model.parameters.pixel_size_uncertainty_nm, "")
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.controls.native)
        self._pixel_source = ""
        self.layer.changed.connect(self._layer_changed)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        if self.model.parameters.calibration is not None:  # reopened: the calibration in use
            self._take_calibration()
        self._layer_changed()

    def _layer_changed(self, *_) -> None:
        """A newly chosen image: its pixel size if the file gives one (unless a grid calibration
        gives it), else the one in use applied to it."""
        name = self.layer.value
        if name is None or name not in self.viewer.layers:
            self.show_state()
            return
        size = layer_pixel_size_nm(self.viewer.layers[name])
        if self._calibration_values is not None:
            size = None  # the grid calibration's stays in use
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
        self._remember_plain()
        self.show_state()

    def _model_changed(self, part: str) -> None:
        if part not in ("parameters", "loaded"):
            return
        params = self.model.parameters
        if params.calibration != self._calibration_seen:
            if not self._take_calibration(part):
                return  # the change it made shows itself
        elif self._calibration_values is not None and self._calibration_values != (
            params.pixel_size_nm,
            params.pixel_size_uncertainty_nm,
        ):
            from ..calibration.correction import read_calibration

            try:  # the file again: saved anew under the same name, its numbers are the ones now in use
                again = read_calibration(params.calibration)
                self._calibration_values = (again.pixel_size_nm, again.pixel_size_uncertainty_nm)
            except InputError:
                pass
            if self._calibration_values != (params.pixel_size_nm, params.pixel_size_uncertainty_nm):
                report(
                    self.grid.status,
                    "the grid calibration gives the pixel size and its uncertainty; clear the grid calibration to "
                    "enter them",
                )
                size, uncertainty = self._calibration_values
                self.model.update_parameters(pixel_size_nm=size, pixel_size_uncertainty_nm=uncertainty)
                return
        size = self.model.parameters.pixel_size_nm
        layer = self._layer()
        if size is not None and layer is not None and not _same(layer_pixel_size_nm(layer), size):
            if self._calibration_values is None and self._pixel_source != "grid":
                self._pixel_source = "entered" if part == "parameters" else "file"
            self.rescale()
        self._remember_plain()
        self.show_state()

    def _remember_plain(self) -> None:
        """Keep the pixel size, uncertainty and source in use while no grid calibration is: what
        clearing one brings back."""
        if self._calibration_values is None:
            params = self.model.parameters
            source = "" if self._pixel_source == "grid" else self._pixel_source
            self._plain = (params.pixel_size_nm, params.pixel_size_uncertainty_nm, source)

    def _take_calibration(self, part: str = "parameters") -> bool:
        """A calibration file newly given (typed, loaded or saved): its pixel size and uncertainty
        put in use, or it is refused and the one before kept; cleared, the pixel size and
        uncertainty from before it come back. Whether the change is done (False: another change
        of the parameters follows and shows itself)."""
        from ..calibration.correction import read_calibration

        params, previous = self.model.parameters, self._calibration_seen
        absolute = os.path.abspath(os.path.expanduser(params.calibration)) if params.calibration else None
        if absolute != params.calibration:  # the summary names the file wherever it is read
            self.model.update_parameters(calibration=absolute)
            return False  # taken as that change
        self._calibration_seen = params.calibration
        if params.calibration is None:  # cleared (or a parameter file without one loaded)
            self._calibration_values = None
            before, self._before_calibration = self._before_calibration, None
            if part == "loaded":  # the file's pixel size stands
                self._pixel_source = "file"
                self._remember_plain()
                return True
            restore = before is not None and before[:2] != (params.pixel_size_nm, params.pixel_size_uncertainty_nm)
            if restore:
                self.model.update_parameters(pixel_size_nm=before[0], pixel_size_uncertainty_nm=before[1])
            self._pixel_source = before[2] if before is not None else "entered"  # not "grid", nor the change's
            self._remember_plain()
            if restore:
                self.show_state()
                return False
            return True
        try:
            calibration = read_calibration(params.calibration)
        except InputError as error:
            report(self.grid.status, error)  # the controls' own line is cleared once their change is taken
            self._calibration_seen = previous
            self.model.update_parameters(calibration=previous)
            return False
        if self._before_calibration is None:
            self._before_calibration = self._plain  # as they were before this change
        self._pixel_source = "grid"
        self._calibration_values = (calibration.pixel_size_nm, calibration.pixel_size_uncertainty_nm)
        if self._calibration_values != (params.pixel_size_nm, params.pixel_size_uncertainty_nm):
            size, uncertainty = self._calibration_values
            self.model.update_parameters(pixel_size_nm=size, pixel_size_uncertainty_nm=uncertainty)
            return False
        return True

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
