"""Trajectory: registration and kinematics on the fits, plotted in the dock, exported as files."""

from __future__ import annotations

from pathlib import Path

from magicgui.widgets import CheckBox, Container, FileEdit, Label, PushButton
from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
from matplotlib.figure import Figure
from qtpy.QtWidgets import QVBoxLayout, QWidget

from ..errors import InputError
from ..figures import draw_orientation, draw_step_histogram, draw_step_series, draw_trajectory
from ..parameters import Parameters
from ._common import report, show_tracks
from ._controls import ParameterControls
from ._model import get_model

#: the parameters this widget shows: tracks, steps and statistics
PARAMETER_NAMES = tuple(Parameters.names_for_widget("trajectory"))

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
        self.status = Label(value="")
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.run_button = PushButton(text="Analyze")
        self.folder = FileEdit(label="export to", mode="d")
        self.overwrite = CheckBox(text="replace earlier results there", value=False)
        self.export_button = PushButton(text="Export CSVs, summary and figures")
        self.parameter_file = FileEdit(label="parameters", mode="w", filter="*.json")  # "w": a new file is allowed
        self.save_button = PushButton(text="Save parameters")
        self.load_button = PushButton(text="Load parameters")
        self.summary = Label(value="")
        self.controls = Container(widgets=[self.parameters.container, self.run_button,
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
        if part == "exclusions" and self.model.result is not None:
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

    def run(self, *_) -> None:
        try:
            result = self.model.analyze()
        except InputError as error:
            report(self.status, str(error))
            return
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
        """The trajectory, orientation, step sizes and step series, drawn as the saved figures are."""
        for axes in self.axes.flat:
            axes.clear()
        self._style()
        for axes, draw in zip(self.axes.flat, (draw_trajectory, draw_orientation, draw_step_histogram,
                                               draw_step_series)):
            draw(axes, result)
            axes.title.set_fontsize(8)
            axes.xaxis.label.set_fontsize(7)
            axes.yaxis.label.set_fontsize(7)
            if axes.get_legend() is not None:
                axes.legend(fontsize=6, loc="best")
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
