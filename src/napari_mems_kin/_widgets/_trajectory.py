"""Trajectory: registration and kinematics on the fits, summarised with their uncertainties, exported as files.

The plots of the analysis are the Kinematics plots dock's (:mod:`._plots`).
"""

from __future__ import annotations

from pathlib import Path

from magicgui.widgets import CheckBox, Container, FileEdit, PushButton
from qtpy.QtWidgets import QAbstractItemView, QHeaderView, QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget

from ..config.parameters import Parameters
from ..errors import InputError
from ..kinematics.budget import budget_table
from ._common import Job, Redraw, announce, in_gui_words, report, show_tracks, succeeded, wrapping_label
from ._controls import ParameterControls
from ._model import get_model
from ._plan import PlanPanel

#: the parameters this widget shows: tracks, steps and statistics
PARAMETER_NAMES = tuple(Parameters.names_for_widget("trajectory"))

#: (key, label, unit, key of its standard uncertainty or of its theoretical counterpart)
SUMMARY_LINES = [
    ("step_mean_nm", "step mean", "nm", "step_mean_combined_uncertainty_nm"),
    ("step_sd_nm", "step SD", "nm", "step_sd_se_nm"),
    ("curvature_rad_per_mm", "curvature (+: turning counter-clockwise on screen)", "rad/mm", "curvature_se_rad_per_mm"),
    ("rotation_per_step_mean_urad", "rotation per step", "µrad", "rotation_per_step_mean_se_urad"),
    ("n_steps", "steps", "", None),
    ("sigma_x_nm", "σx per frame (theory)", "nm", "centroid_precision_x_nm"),
    ("sigma_y_nm", "σy per frame (theory)", "nm", "centroid_precision_y_nm"),
    ("displacement_uncertainty_nm", "2-D step error (theory)", "nm", "displacement_precision_nm"),
    ("step_distance_uncertainty_nm", "step distance unc. (theory)", "nm", "step_distance_precision_nm"),
    ("rotation_uncertainty_urad", "rotation unc. per step (theory)", "µrad", "rotation_precision_urad"),
]
#: the same in stability mode: the stage's drift, jitter and precision
STAGE_SUMMARY_LINES = [
    ("mode", "mode", "", None),
    ("stage_drift_x_nm_per_frame", "drift x", "nm/frame", "stage_drift_x_se_nm_per_frame"),
    ("stage_drift_y_nm_per_frame", "drift y", "nm/frame", "stage_drift_y_se_nm_per_frame"),
    ("stage_drift_nm_per_min", "drift", "nm/min", "stage_drift_se_nm_per_min"),
    ("stage_net_drift_nm", "net drift", "nm", "stage_net_drift_se_nm"),
    ("stage_jitter_x_nm", "jitter x", "nm", "stage_jitter_x_se_nm"),
    ("stage_jitter_y_nm", "jitter y", "nm", "stage_jitter_y_se_nm"),
    ("stage_precision_x_nm", "precision x (propagated)", "nm", None),
    ("stage_precision_y_nm", "precision y (propagated)", "nm", None),
    ("n_stage_particles", "stage particles", "", None),
]
BUDGET_COLUMNS = ["measurand", "component", "type", "u", "unit", "sensitivity", "contribution", "dof"]


def summary_text(summary: dict, messages=()) -> str:
    """The Trajectory widget's summary: each statistic with its standard uncertainty (±) or its
    theoretical counterpart (in brackets), the rest pairs' chi^2 verdict, then the analysis's messages."""
    lines = []
    stability = summary.get("mode") == "stability"
    for key, label, unit, partner in STAGE_SUMMARY_LINES if stability else SUMMARY_LINES:
        value = summary.get(key)
        if value is None:
            continue
        if not isinstance(value, float):
            lines.append(f"{label}: {value}")
            continue
        other = summary.get(partner) if partner else None
        other = float("nan") if other is None else other  # a body's summary carries NaN as None (JSON)
        if partner and partner.endswith(
            ("_se_nm", "_se_urad", "_se_rad_per_mm", "uncertainty_nm", "_per_frame", "_per_min")
        ):
            lines.append(f"{label}: {value:.4g} ± {other:.2g} {unit}")
        elif partner and other == other:
            lines.append(f"{label}: {value:.4g} ({other:.3g}) {unit}")
        else:
            lines.append(f"{label}: {value:.4g} {unit}")
    chi2 = {k: (float("nan") if v is None else v) for k, v in (summary.get("rest_pair_chi2_ratio") or {}).items()}
    if any(isinstance(v, float) and v == v for v in chi2.values()):
        lines.append("rest-pair χ²/dof: " + ", ".join(f"{k} {v:.3g}" for k, v in chi2.items()))
    if summary.get("rest_pair_consistency"):
        lines.append(summary["rest_pair_consistency"])
    approximate = [
        name
        for key, name in (
            ("step_approximate", "step mean"),
            ("step_sd_approximate", "step SD"),
            ("curvature_approximate", "curvature"),
        )
        if summary.get(key)
    ]
    if approximate and not stability:
        lines.append(
            "approximate intervals (" + ", ".join(approximate) + "): fewer than 100 steps, or 30 effective ones, "
            "cannot show how persistent the steps are; their 95 % intervals may cover only 70-90 %"
        )
    lines.extend(f"⚠ {message}" for message in messages)
    return "\n".join(lines)


STALE = "stale: the fits or parameters changed since this analysis; press Analyze"


def budget_cell(value) -> str:
    """A cell of the GUM budget as the GUI shows it: numbers to 3 digits, ∞ dof, blank NaN."""
    text = f"{value:.3g}" if isinstance(value, float) else str(value)
    return "∞" if text == "inf" else "" if text == "nan" else text


class TrajectoryWidget(QWidget):
    """Runs the kinematics of ``analyze`` on the Fit widget's table; summary, budget and export."""

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.status = wrapping_label("")
        self.parameters = ParameterControls(self.model, PARAMETER_NAMES, self.status)
        self.run_button = PushButton(text="Analyze")
        self.cancel_button = PushButton(text="Cancel")
        self.cancel_button.tooltip = "drop the analysis running (the one shown stays)"
        self.folder = FileEdit(label="export to", mode="d")
        self.overwrite = CheckBox(text="replace earlier results there", value=False)
        self.export_button = PushButton(text="Export CSVs, summary and figures")
        self.report_button = PushButton(text="Export report")
        self.report_button.tooltip = (
            "write report.html into the export folder: summary, uncertainty budget, "
            "parameters and figures in one self-contained file"
        )
        self.parameter_file = FileEdit(label="parameters", mode="w", filter="*.json")  # "w": a new file is allowed
        self.save_button = PushButton(text="Save parameters")
        self.load_button = PushButton(text="Load parameters")
        self.summary = wrapping_label("")
        self.budget = QTableWidget(0, len(BUDGET_COLUMNS))
        self.budget.setHorizontalHeaderLabels(BUDGET_COLUMNS)
        self.budget.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.budget.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        self.budget.setMinimumHeight(160)
        self.budget.setMaximumHeight(260)
        self.budget.setToolTip(
            "uncertainty budget (GUM): u standard uncertainty, sensitivity coefficient, "
            "contribution |c| u, degrees of freedom; the combined row gives u_c and U (95 %)"
        )
        self.controls = Container(
            widgets=[
                self.parameters.container,
                Container(widgets=[self.run_button, self.cancel_button], layout="horizontal", labels=False),
                self.summary,
                self.folder,
                self.overwrite,
                Container(widgets=[self.export_button, self.report_button], layout="horizontal", labels=False),
                self.parameter_file,
                self.save_button,
                self.load_button,
                self.status,
            ]
        )
        self.plan = PlanPanel(self.model)
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls.native)
        layout.addWidget(self.budget)
        layout.addWidget(self.plan.container.native)
        layout.addStretch()
        self.analysis_job = Job(self.status, [], self.cancel_button)
        self.export_job = Job(self.status, [self.export_button, self.report_button])
        self._redraw = Redraw(self, self._draw_result)
        self._redraw_tracks = Redraw(self, self._draw_tracks)
        self._asked: tuple = (None, set())  # the result flagged implausible and the exports asked for it
        self.run_button.changed.connect(self.run)
        self.export_button.changed.connect(self.export)
        self.report_button.changed.connect(self.export_report)
        self.save_button.changed.connect(self.save_parameters)
        self.load_button.changed.connect(self.load_parameters)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        if self.model.result is not None:  # reopened: the current analysis
            self.show(self.model.result)

    @property
    def busy(self) -> bool:
        """Whether an analysis or an export is running."""
        return self.analysis_job.busy or self.export_job.busy

    def _model_changed(self, part: str) -> None:
        if part == "exclusions" and self.model.result is not None:
            self.run()  # an excluded or re-included fit updates the analysis
        elif part in ("result", "body") and self.model.result is not None:
            self._redraw()  # drawn at the next turn of the event loop, apart from the other widgets
        elif self.model.result is not None:
            self.show_summary(self.model.view)

    def _draw_result(self) -> None:
        if self.model.result is not None:
            self.show(self.model.result)

    def run(self, *_) -> None:
        """Analyse the fits in a worker (a newer Analyze, or an exclusion, replaces one running)."""
        try:
            job = self.model.analysis()
        except InputError as error:
            report(self.status, error)
            return
        self.analysis_job.start(job, lambda result: self._analysed(result, job.inputs), desc="analysing", replace=True)

    def _analysed(self, result, inputs) -> None:
        announce(result.messages, self.model)
        notes = len(result.messages)
        done = (
            "stability (no steps)"
            if result.summary.get("mode") == "stability"
            else f"{result.summary.get('n_steps')} steps"
        )
        succeeded(self.status, f"analysed: {done}" + (f"; {notes} message(s), see the summary" if notes else ""))
        self.model.set_result(result, inputs)  # shown by _model_changed, here and in every other widget

    def _draw_tracks(self) -> None:
        if self.model.result is not None:
            show_tracks(self.viewer, self.model.result, self.model.image_layer)

    def show(self, result) -> None:
        """The summary and the budget of ``result`` now, its tracks at a turn of their own."""
        view = self.model.view if result is self.model.result else result
        self.show_summary(view)
        self.show_budget(view.summary.get("uncertainty_budget", {}))
        if result is self.model.result:
            self._redraw_tracks()
        else:
            show_tracks(self.viewer, result, self.model.image_layer)

    def show_summary(self, result) -> None:
        """The summary with its uncertainties and messages, marked stale after a refit or a change."""
        text = summary_text(result.summary, [in_gui_words(m) for m in result.messages])
        if result.summary.get("body"):
            text = f"body {result.summary['body']} (relative to {result.summary.get('substrate')})\n{text}"
        self.summary.value = f"⚠ {STALE}\n{text}" if self.model.stale else text

    def show_budget(self, budgets: dict) -> None:
        """The GUM budgets of the mean step, the curvature and one step's distance, as a table."""
        table = budget_table(budgets)
        self.budget.setRowCount(len(table))
        for row, values in enumerate(table.itertuples(index=False)):
            for column, value in enumerate(values):
                self.budget.setItem(row, column, QTableWidgetItem(budget_cell(value)))

    def _export_folder(self, action: str) -> Path | None:
        """The chosen export folder, once there is a result to export and, if the analysis finds
        it implausible, ``action`` was pressed twice for it; None (with a status) otherwise."""
        from ..results.decisions import implausible

        try:
            result = self.model.current_result()
        except InputError as error:
            report(self.status, error)
            return None
        folder = Path(self.folder.value) if self.folder.value else None
        if folder is None or str(folder) in ("", "."):
            report(self.status, "choose a folder to export to first")
            return None
        flags = implausible(result)
        if self._asked[0] is not result:
            self._asked = (result, set())
        asked = self._asked[1]
        if flags and action not in asked:  # asked once for each result and action
            asked.add(action)
            more = f" (and {len(flags) - 1} more, above the tabs)" if len(flags) > 1 else ""
            report(
                self.status,
                f"this result is flagged: {in_gui_words(flags[0])}{more}; press {action} again to export it as it is",
                error=False,
            )
            return None
        return folder

    def export(self, *_) -> None:
        """Write the contract's files and figures into the chosen folder, in a worker (never over
        results unasked)."""
        result = self.model.result
        folder = self._export_folder("Export")
        if folder is None:
            return
        from ..results.apart import save_apart

        force = self.overwrite.value
        self.export_job.start(  # in a process of its own: matplotlib in a thread would slow the GUI
            lambda: save_apart(result, folder, force=force),
            lambda _: report(self.status, f"exported to {folder}", error=False),
            desc="exporting",
        )

    def export_report(self, *_) -> None:
        """Write ``report.html`` into the chosen folder, in a worker (never over an earlier report unasked)."""
        from ..results.apart import report_apart

        result = self.model.result
        folder = self._export_folder("Export report")
        if folder is None:
            return
        force = self.overwrite.value
        self.export_job.start(
            lambda: report_apart(result, folder, force=force),
            lambda path: report(self.status, f"report written to {path}", error=False),
            desc="writing the report",
        )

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
        report(
            self.status,
            f"parameters saved to {path}; re-run headless with napari-mems-kin analyze STACK --params {path}",
            error=False,
        )

    def load_parameters(self, *_) -> None:
        path = self._parameter_path()
        if path is None:
            return
        try:
            self.model.load_parameters(path)
        except InputError as error:
            report(self.status, error)
            return
        report(self.status, f"parameters loaded from {path}", error=False)
