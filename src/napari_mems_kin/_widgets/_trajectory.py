"""Trajectory: registration and kinematics on the fits, plotted in the dock, exported as files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from magicgui.widgets import CheckBox, ComboBox, Container, FileEdit, FloatSpinBox, Label, PushButton, SpinBox
from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
from matplotlib.figure import Figure
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..analysis import path_length_nm
from ..analyze import check_output_folder
from ..errors import InputError
from ._common import report, show_tracks
from ._model import get_model

SUMMARY_LINES = [
    ("sigma_x_nm", "σx", "nm"), ("sigma_y_nm", "σy", "nm"), ("displacement_uncertainty_nm", "displacement unc.", "nm"),
    ("rotation_uncertainty_urad", "rotation unc.", "µrad"), ("localization_precision_nm", "localization precision", "nm"),
    ("displacement_precision_nm", "displacement precision", "nm"), ("curvature_rad_per_mm", "curvature", "rad/mm"),
    ("step_mean_nm", "step mean", "nm"), ("step_sd_nm", "step SD", "nm"), ("n_steps", "steps", ""),
]


def _napari_colours() -> tuple[str, str]:
    try:
        from napari.utils.theme import get_theme

        theme = get_theme("dark")
        return theme.canvas.as_hex(), theme.text.as_hex()
    except Exception:  # a theme API change must not break the plots
        return "#262930", "#f0f1f2"


class TrajectoryWidget(QWidget):
    """Runs the kinematics of ``analyze`` on the Fit widget's table; plots, summary and export."""

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.frames_per_position = SpinBox(label="frames per position", value=2, min=1, max=100)
        self.phase = ComboBox(label="phase", choices=["auto", "0", "1", "2", "3"], value="auto")
        self.max_link = FloatSpinBox(label="max link distance (nm)", value=500.0, min=1.0, max=1e5)
        self.run_button = PushButton(text="Analyze")
        self.folder = FileEdit(label="export to", mode="d")
        self.overwrite = CheckBox(text="replace earlier results there", value=False)
        self.export_button = PushButton(text="Export CSVs, summary and figures")
        self.parameter_file = FileEdit(label="parameters", mode="w", filter="*.json")  # "w": a new file is allowed
        self.save_button = PushButton(text="Save parameters")
        self.load_button = PushButton(text="Load parameters")
        self.summary = Label(value="")
        self.status = Label(value="")
        self.controls = Container(widgets=[self.frames_per_position, self.phase, self.max_link, self.run_button,
                                           self.summary, self.folder, self.overwrite, self.export_button,
                                           self.parameter_file, self.save_button, self.load_button, self.status])
        self.colours = _napari_colours()
        self.figure = Figure(figsize=(5, 6), facecolor=self.colours[0], layout="constrained")
        self.canvas = FigureCanvasQTAgg(self.figure)
        self.canvas.setMinimumHeight(420)
        self.axes = self.figure.subplots(2, 2)
        self._style()
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addWidget(self.canvas)
        self.run_button.changed.connect(self.run)
        self.export_button.changed.connect(self.export)
        self.save_button.changed.connect(self.save_parameters)
        self.load_button.changed.connect(self.load_parameters)
        self.model.changed.connect(self._model_changed)

    def _model_changed(self, part: str) -> None:
        if part == "loaded":
            values = self.model.parameters
            self.frames_per_position.value = int(values.get("frames_per_position", self.frames_per_position.value))
            phase = str(values.get("phase", "auto"))
            self.phase.value = phase if phase in self.phase.choices else "auto"
            self.max_link.value = float(values.get("max_link_distance_nm", self.max_link.value))
        elif part == "exclusions" and self.model.result is not None:
            self.run()  # an excluded or re-included fit updates the analysis
        elif part == "result" and self.model.result is not None:
            self.show(self.model.result)

    def _style(self) -> None:
        """napari's canvas and text colours on every plot (``clear`` resets them)."""
        background, text = self.colours
        for axes in self.axes.flat:
            axes.set_facecolor(background)
            axes.tick_params(colors=text, labelsize=7)
            for spine in axes.spines.values():
                spine.set_color(text)
            axes.xaxis.label.set_color(text)
            axes.yaxis.label.set_color(text)
            axes.title.set_color(text)

    def options(self) -> dict:
        """The analysis settings of this widget's controls."""
        phase = self.phase.value
        return {"frames_per_position": self.frames_per_position.value,
                "phase": "auto" if phase == "auto" else int(phase), "max_link_distance_nm": self.max_link.value}

    def run(self, *_) -> None:
        try:
            result, _ = self.model.analyze(**self.options())
        except InputError as error:
            report(self.status, str(error))
            return
        self.model.update_parameters(**self.options())
        for message in result.messages:
            report(self.status, message, error=False)
        self.model.set_result(result)  # shown by _model_changed, here and in every other widget

    def show(self, result) -> None:
        summary = result.summary
        self.summary.value = "\n".join(
            f"{label}: {summary[key]:.4g} {unit}" if isinstance(summary.get(key), float) else f"{label}: {summary.get(key)}"
            for key, label, unit in SUMMARY_LINES)
        self.plot(result)
        show_tracks(self.viewer, result, self.model.image_layer)

    def plot(self, result) -> None:
        poses, steps = result.poses, result.steps
        step, rest = steps[steps["kind"] == "step"], steps[steps["kind"] == "rest"]
        trajectory, orientation, histogram, series = self.axes.flat
        for axes in self.axes.flat:
            axes.clear()
        self._style()
        at_step = np.isin(poses["frame"], step["frame_b"])
        trajectory.plot(poses["x_nm"] / 1000, poses["y_nm"] / 1000, "-", lw=0.5, color="0.6")
        trajectory.plot(poses["x_nm"][at_step] / 1000, poses["y_nm"][at_step] / 1000, ".", ms=3, label="after a step")
        trajectory.plot(poses["x_nm"][~at_step] / 1000, poses["y_nm"][~at_step] / 1000, ".", ms=2, label="rest")
        trajectory.invert_yaxis()
        trajectory.set(xlabel="x (µm)", ylabel="y (µm)", title="trajectory")
        orientation.plot(path_length_nm(poses, steps) / 1000, poses["theta_urad"], ".", ms=2)
        orientation.set(xlabel="path (µm)", ylabel="θ (µrad)", title="orientation")
        histogram.hist(step["distance_nm"].dropna(), bins=30)
        histogram.set(xlabel="step (nm)", ylabel="count", title="step sizes")
        series.plot(step["interval"], step["distance_nm"], ".", ms=2, label="steps")
        series.plot(rest["interval"], rest["distance_nm"], ".", ms=2, color="0.6", label="rests")
        band = result.summary.get("displacement_uncertainty_nm")
        if band is not None and np.isfinite(band):
            series.axhspan(0, band, alpha=0.3, color="tab:orange")
        series.set(xlabel="interval", ylabel="displacement (nm)", title="step series")
        for axes in self.axes.flat:
            axes.title.set_fontsize(8)
            axes.xaxis.label.set_fontsize(7)
            axes.yaxis.label.set_fontsize(7)
        self.canvas.draw_idle()

    def export(self, *_) -> None:
        """Write the contract's files and figures into the chosen folder (never over results unasked)."""
        result = self.model.result
        if result is None:
            report(self.status, "nothing to export yet: press Analyze first")
            return
        folder = Path(self.folder.value) if self.folder.value else None
        if folder is None or str(folder) in ("", "."):
            report(self.status, "choose a folder to export to first")
            return
        try:
            check_output_folder(folder, self.overwrite.value)
            result.save(folder, force=self.overwrite.value)
        except (InputError, OSError) as error:
            report(self.status, str(error))
            return
        report(self.status, f"exported to {folder}", error=False)

    def _parameter_path(self) -> Path | None:
        path = Path(self.parameter_file.value) if self.parameter_file.value else None
        if path is None or str(path) in ("", ".") or path.is_dir():
            report(self.status, "choose a parameter file (.json) first")
            return None
        return path

    def save_parameters(self, *_) -> None:
        """Write the session's parameters for ``napari-mems-kin analyze --params FILE``."""
        path = self._parameter_path()
        if path is None:
            return
        if path.exists() and not self.overwrite.value:
            report(self.status, f"{path} exists; tick 'replace earlier results' to overwrite it")
            return
        self.model.update_parameters(**self.options())
        try:
            self.model.save_parameters(path)
        except OSError as error:
            report(self.status, f"{path}: {error.strerror or error}")
            return
        report(self.status, f"parameters saved to {path}; re-run headless with "
                            f"napari-mems-kin analyze STACK --params {path}", error=False)

    def load_parameters(self, *_) -> None:
        path = self._parameter_path()
        if path is None:
            return
        try:
            self.model.load_parameters(path)
        except InputError as error:
            report(self.status, str(error))
            return
        report(self.status, f"parameters loaded from {path}", error=False)
