"""Kinematics plots: the analysis drawn with pyqtgraph, linked to the viewer.

pyqtgraph rather than napari-matplotlib's ``NapariMPLWidget``: its plots pan and zoom with the
mouse (a right click offers "View All" and "Export..." to PNG, SVG or CSV), its scatter items
report the clicked and hovered point natively, and it redraws a thousand points in
milliseconds, which the live analysis of a running acquisition needs. Its colours are set from
napari's theme here.

A click on a step or a rest (in the step series, the rest pairs, the trajectory or the
orientation plot) takes the viewer to that frame pair, rings both frames' fits in a
``selected step`` Points layer (white on the first frame, magenta on the second) and shows the step's
numbers; hovering shows a point's values.
After a refit or a change of parameters the plots say "stale" until the next analysis.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pyqtgraph as pg
from napari.layers import Points
from qtpy.QtCore import Qt
from qtpy.QtWidgets import QHBoxLayout, QPushButton, QSizePolicy, QTabWidget, QTextBrowser, QVBoxLayout, QWidget

from ..kinematics.stability import allan_white_noise
from ..kinematics.steps import path_length_nm, step_sizes
from ..results.figures import curvature_line, step_size_histogram
from ._common import Redraw, image_placement, napari_colours, place_layer, wrapping_label
from ._model import get_model

STEP_LAYER = "selected step"
#: the tab of stability mode's plots (the stage's drift and Allan deviation), and the tabs it hides
STAGE_TAB = "Stage stability"
SUMMARY_TAB = "Summary"
#: the tab of the fitted PSF width over the frames (focus drift), shown in both modes
FOCUS_TAB = "Focus"
STALE = "stale: the fits or parameters changed since this analysis; press Analyze"
#: the colours of steps, rests, transients, the selection and the uncertainty bands
COLOURS = {
    "step": "#4f9dff",
    "rest": "#b0b0b0",
    "dx": "#ff9f1c",
    "dy": "#2ee6e6",
    "transient": "#ff4d4d",
    "selected": "#ffffff",
    "second": "#ff5cf4",
}
_SYMBOL_SIZE = 7


def _band_brush(colour: str, alpha: int = 60):
    brush = pg.mkColor(colour)
    brush.setAlpha(alpha)
    return pg.mkBrush(brush)


class _LogAxis(pg.AxisItem):
    """A log axis labelled at 1, 2 and 5 of each decade only (pyqtgraph labels every minor tick of a
    short decade, and the labels run into each other); the other minor ticks keep their grid lines."""

    def logTickStrings(self, values, scale, spacing):
        strings = super().logTickStrings(values, scale, spacing)
        mantissa = [round(10 ** (v % 1.0), 3) for v in values]
        kept = [text if m in (1.0, 2.0, 5.0, 10.0) else "" for text, m in zip(strings, mantissa, strict=True)]
        return kept if sum(map(bool, kept)) >= 2 else strings  # less than a decade in sight: all of them


def angle_unit(theta_urad: np.ndarray) -> tuple[str, float]:
    """The unit an axis of angles ``theta_urad`` (µrad) reads best in, and the factor from µrad:
    µrad below 10 mrad of range, mrad below 10 rad, rad above (a turning device spans radians)."""
    finite = np.abs(np.asarray(theta_urad, float))
    finite = finite[np.isfinite(finite)]
    top = float(finite.max()) if len(finite) else 0.0
    if top < 1e4:
        return "µrad", 1.0
    if top < 1e7:
        return "mrad", 1e-3
    return "rad", 1e-6


def step_text(row: pd.Series, summary: dict) -> str:
    """One frame pair's numbers: kind, frames, distance, components, rotation and the 1-sigma
    uncertainties of a single step (the rest pairs' pooled SD)."""
    u_x, u_y = summary.get("step_uncertainty_x_nm", math.nan), summary.get("step_uncertainty_y_nm", math.nan)
    u_theta = summary.get("rotation_uncertainty_urad", math.nan)
    kind = "step" if row["kind"] == "step" else "rest (no pulse)"
    return (
        f"{kind} at frame pair {int(row['interval'])}: frames {int(row['frame_a'])} → {int(row['frame_b'])}; "
        f"step {row.get('step_nm', row['distance_nm']):.3f} nm along the path, "
        f"distance {row['distance_nm']:.3f} nm (dx {row['dx_nm']:.3f} ± {u_x:.2g}, dy {row['dy_nm']:.3f} ± "
        f"{u_y:.2g} nm), dθ {row['dtheta_urad']:.1f} ± {u_theta:.2g} µrad"
    )


def summary_html(result, model) -> str:
    """The Trajectory summary and the GUM budget of ``result`` as HTML for the plots dock's Summary
    tab: every column of the budget in sight, at the dock's width."""
    import html

    from ..kinematics.budget import budget_table
    from ._common import in_gui_words
    from ._trajectory import BUDGET_COLUMNS, STALE, budget_cell, summary_text

    text = summary_text(result.summary, [in_gui_words(m) for m in result.messages])
    if model.stale:
        text = f"⚠ {STALE}\n{text}"
    parts = ["<p>" + html.escape(text).replace("\n", "<br>") + "</p>"]
    table = budget_table(result.summary.get("uncertainty_budget") or {})
    if len(table):
        head = "".join(f"<th>{html.escape(c)}</th>" for c in BUDGET_COLUMNS)
        rows = "".join(
            "<tr>" + "".join(f"<td>{html.escape(budget_cell(v))}</td>" for v in row) + "</tr>"
            for row in table.itertuples(index=False)
        )
        parts.append(
            f"<h4>Uncertainty budget (GUM)</h4><table border='1' cellpadding='3'><tr>{head}</tr>{rows}</table>"
        )
    return "".join(parts)


class PlotsWidget(QWidget):
    """Steps, rests, trajectory, orientation and step sizes of the shared analysis, interactive.

    Attributes
    ----------
    plots : dict of str to pyqtgraph PlotItem
        ``steps``, ``rests``, ``trajectory``, ``orientation``, ``histogram``; in stability mode
        (the tabs of the steps hidden) ``stage_drift`` and ``stage_allan``.
    scatters : dict of str to ScatterPlotItem
        The clickable points; each spot's data is its row of the steps table (a frame pair).
    selected : int or None
        Row of the steps table last selected.
    """

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.background, self.foreground = napari_colours()
        self.banner = wrapping_label("no analysis yet: press Analyze (Trajectory)")
        self.banner.native.setStyleSheet("color: #ffb347;")
        self.info = wrapping_label(
            "click a step or a rest to see its frames and numbers; drag to pan, wheel to zoom, right click to export"
        )
        self.tabs = QTabWidget()
        self.plots: dict[str, pg.PlotItem] = {}
        self.scatters: dict[str, pg.ScatterPlotItem] = {}
        self.selected: int | None = None
        self.result = None
        self._drawn: set[str] = set()  # the tabs drawn from the result shown
        self._steps = None
        self._layout("Steps and rests", ("steps", "rests"))
        self.plots["rests"].setXLink(self.plots["steps"])
        self._layout("Trajectory", ("trajectory",))
        self._layout("Orientation", ("orientation",))
        self._layout("Step sizes", ("histogram",))
        self._layout(STAGE_TAB, ("stage_drift", "stage_allan"), log_axes=("stage_allan",))
        self._layout(FOCUS_TAB, ("psf_width",))
        # the summary and the GUM budget, wide: the dock spans the window, no nested scrolling
        self.summary_view = QTextBrowser()
        self.summary_view.setOpenLinks(False)
        self.tabs.addTab(self.summary_view, SUMMARY_TAB)
        self.tabs.currentChanged.connect(self._draw_tab)
        self.view_all = QPushButton("View all")
        self.view_all.setToolTip("fit every plot to its data again after zooming")
        self.view_all.clicked.connect(lambda *_: [plot.autoRange() for plot in self.plots.values()])
        layout = QVBoxLayout(self)
        layout.addWidget(self.banner.native)
        layout.addWidget(self.tabs, stretch=1)
        below = QHBoxLayout()  # one row: the plots keep the dock's height
        below.addWidget(self.info.native, stretch=1)
        below.addWidget(self.view_all)
        layout.addLayout(below)
        self.setMinimumSize(320, 260)
        self._redraw = Redraw(self, lambda: self.model.result is not None and self.draw(self.model.view))
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        if self.model.result is not None:  # reopened: the current analysis
            self.draw(self.model.view)

    # -- layout --------------------------------------------------------------------------------

    def _layout(self, title: str, names, log_axes: tuple[str, ...] = ()) -> pg.GraphicsLayoutWidget:
        """A tab of plots ``names``, one per row, each with its legend to its right; the plots in
        ``log_axes`` on log-log axes."""
        view = pg.GraphicsLayoutWidget()
        view.setBackground(self.background)
        view.setMinimumSize(200, 160)
        for row, name in enumerate(names):
            axes = {side: _LogAxis(side) for side in ("left", "bottom")} if name in log_axes else None
            plot = view.addPlot(row=row, col=0, axisItems=axes)
            if name in log_axes:
                plot.setLogMode(x=True, y=True)
            for side in ("left", "bottom"):
                axis = plot.getAxis(side)
                axis.setPen(self.foreground)
                axis.setTextPen(self.foreground)
                axis.enableAutoSIPrefix(False)
            plot.showGrid(x=True, y=True, alpha=0.15)
            # the legend beside the plot, not over its data: the dock is wide and short
            plot.legend = pg.LegendItem(labelTextColor=self.foreground, frame=False, verSpacing=-4)
            plot.legend.setSizePolicy(QSizePolicy.Policy.Fixed, QSizePolicy.Policy.Fixed)
            plot.legend.mouseDragEvent = lambda event: event.ignore()  # it stays in its cell
            view.addItem(plot.legend, row=row, col=1)
            view.ci.layout.setAlignment(plot.legend, Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
            self.plots[name] = plot
        view.ci.layout.setColumnStretchFactor(0, 1)
        self.tabs.addTab(view, title)
        return view

    def _scatter(
        self,
        plot_name: str,
        key: str,
        x,
        y,
        rows,
        colour,
        tip: str,
        symbol="o",
        size=_SYMBOL_SIZE,
        brushes=None,
        name=None,
    ) -> pg.ScatterPlotItem:
        """A clickable, hoverable scatter whose spots carry their steps-table rows."""
        scatter = pg.ScatterPlotItem(
            x=np.asarray(x, float),
            y=np.asarray(y, float),
            data=np.asarray(rows),
            pen=None,
            brush=brushes if brushes is not None else pg.mkBrush(colour),
            symbol=symbol,
            size=size,
            hoverable=True,
            hoverSize=size + 4,
            hoverPen=pg.mkPen(COLOURS["selected"], width=1.5),
            name=name,
            tip=lambda x, y, data: tip.format(x=x, y=y, row=data, frames=self._frames(data)),
        )
        scatter.sigClicked.connect(self._clicked)
        self.plots[plot_name].addItem(scatter)
        self.scatters[key] = scatter
        return scatter

    def _frames(self, row) -> str:
        steps = self.result.steps if self.result is not None else None
        if steps is None or row is None or not 0 <= int(row) < len(steps):
            return ""
        return f"frames {int(steps['frame_a'].iloc[int(row)])} → {int(steps['frame_b'].iloc[int(row)])}"

    # -- drawing -------------------------------------------------------------------------------

    def _model_changed(self, part: str) -> None:
        if part in ("result", "body") and self.model.result is not None:
            self._redraw()  # at the next turn of the event loop, apart from the other widgets' redraws
        else:
            self.show_stale()

    def show_stale(self) -> None:
        """Say "stale" (and dim the plots) while the result is not of the current fits and parameters."""
        if self.model.result is None:
            self.banner.value = "no analysis yet: press Analyze (Trajectory)"
        else:
            self.banner.value = STALE if self.model.stale else ""
        self.banner.native.setVisible(bool(self.banner.value))
        for plot in self.plots.values():
            plot.setOpacity(0.35 if self.model.stale else 1.0)
            plot.legend.setOpacity(0.35 if self.model.stale else 1.0)

    @property
    def stale(self) -> bool:
        return self.banner.value == STALE

    def draw(self, result) -> None:
        """Show ``result`` (replacing what was drawn): the tab in sight is drawn now, each other tab
        when it is first shown (a result drawn whole is a freeze of some 0.2 s; live mode draws one
        a second)."""
        self.result = result
        self.selected = None
        self.scatters = {}
        self._drawn: set[str] = set()
        for plot in self.plots.values():
            plot.clear()
            if plot.legend is not None:
                plot.legend.clear()
        self._steps = result.steps.reset_index(drop=True)
        stage = getattr(result, "stage", None)
        for index in range(self.tabs.count()):
            title = self.tabs.tabText(index)
            self.tabs.setTabVisible(
                index, (title == STAGE_TAB) == (stage is not None) or title in ("Trajectory", FOCUS_TAB, SUMMARY_TAB)
            )
        if stage is not None and not self.tabs.isTabVisible(self.tabs.currentIndex()):
            self.tabs.setCurrentIndex([self.tabs.tabText(i) for i in range(self.tabs.count())].index(STAGE_TAB))
        self._draw_tab(self.tabs.currentIndex())
        self.show_stale()

    def _draw_tab(self, index: int) -> None:
        """Draw tab ``index`` from the result shown, once."""
        title = self.tabs.tabText(index)
        result = self.result
        if result is None or title in self._drawn or index < 0 or not self.tabs.isTabVisible(index):
            return  # a hidden tab (the stage's for an actuator run) has nothing to draw
        self._drawn.add(title)
        steps, summary = self._steps, result.summary
        if title == "Trajectory":
            self._draw_trajectory(result.poses, steps, getattr(result, "stage", None) is not None)
        elif title == "Steps and rests":
            self._draw_steps(steps, summary)
            self._draw_rests(steps, summary)
        elif title == "Orientation":
            self._draw_orientation(result, steps)
        elif title == "Step sizes":
            self._draw_histogram(steps, summary)
        elif title == SUMMARY_TAB:
            self.summary_view.setHtml(summary_html(result, self.model))
        elif title == FOCUS_TAB:
            self._draw_psf_width(result.localizations, summary)
        elif title == STAGE_TAB:
            frame_interval_s = result.parameters.frame_interval_s if result.parameters is not None else None
            self._draw_stage_drift(result.stage, frame_interval_s)
            self._draw_allan(summary.get("stage_allan_deviation") or [], frame_interval_s)
        if self.selected is not None:
            self._ring_plots(self.selected)

    def draw_all(self) -> None:
        """Draw every tab of the result shown now (as a screenshot or an export wants them)."""
        for index in range(self.tabs.count()):
            if self.tabs.isTabVisible(index):
                self._draw_tab(index)

    def _draw_stage_drift(self, stage: pd.DataFrame, frame_interval_s: float | None) -> None:
        """The stage's x and y from its first pose against the frame (or time), with ±1 SE bands
        (:func:`~napari_mems_kin.kinematics.stability.displacement_se_nm`, as ``stage_drift.png``)."""
        from ..kinematics.stability import displacement_se_nm

        plot = self.plots["stage_drift"]
        plot.setTitle("Stage drift (from its first pose), ± 1 SE", color=self.foreground)
        plot.setLabel("left", "displacement (nm)")
        t = stage["frame"].to_numpy(float)
        unit = "frame"
        if frame_interval_s is not None:
            t, unit = t * frame_interval_s, "time (s)"
        plot.setLabel("bottom", unit)
        rows = np.full(len(t), -1)
        for axis in ("x", "y"):
            value, se = stage[f"{axis}_nm"].to_numpy(float), displacement_se_nm(stage, axis)
            ok = np.isfinite(value) & np.isfinite(se)
            low = pg.PlotDataItem(t[ok], value[ok] - se[ok], pen=pg.mkPen(None))
            high = pg.PlotDataItem(t[ok], value[ok] + se[ok], pen=pg.mkPen(None))
            plot.addItem(low)
            plot.addItem(high)
            plot.addItem(pg.FillBetweenItem(low, high, brush=_band_brush(COLOURS[f"d{axis}"], 60)))
            plot.plot(t, value, pen=pg.mkPen(COLOURS[f"d{axis}"], width=1))
            self._scatter(
                "stage_drift",
                f"stage_{axis}",
                t,
                value,
                rows,
                COLOURS[f"d{axis}"],
                f"{unit} {{x:.4g}}: {axis} {{y:.3f}} nm",
                size=4,
                name=f"{axis}",
            )

    def _draw_allan(self, allan: list, frame_interval_s: float | None) -> None:
        """The overlapping Allan deviation of x and y on log-log axes, its confidence intervals, and
        the white-noise slope tau^-1/2 through the tau = 1 frame point (as ``stage_allan.png``:
        :func:`~napari_mems_kin.kinematics.stability.allan_white_noise`)."""
        plot = self.plots["stage_allan"]
        plot.setTitle("Stage Allan deviation (bars: confidence interval)", color=self.foreground)
        plot.setLabel("left", "Allan deviation (nm)")
        plot.setLabel("bottom", "τ (s)" if frame_interval_s is not None else "τ (frames)")
        if not allan:
            return
        table = pd.DataFrame(allan)
        tau = table["tau_s"].to_numpy(float) if frame_interval_s is not None else table["tau_frames"].to_numpy(float)
        for axis in ("x", "y"):
            colour = COLOURS[f"d{axis}"]
            value = table[f"{axis}_nm"].to_numpy(float)
            plot.plot(
                tau,
                value,
                pen=pg.mkPen(colour, width=1.5),
                symbol="o",
                symbolSize=6,
                symbolBrush=colour,
                symbolPen=None,
                name=f"{axis}",
            )
            bars_x = np.repeat(tau, 2)
            bars_y = np.column_stack([table[f"{axis}_low_nm"], table[f"{axis}_high_nm"]]).ravel()
            plot.plot(bars_x, bars_y, pen=pg.mkPen(colour, width=1), connect="pairs")
            white = allan_white_noise(allan, axis)
            if white is not None:
                plot.plot(
                    tau,
                    white,
                    pen=pg.mkPen(colour, width=1, style=pg.QtCore.Qt.PenStyle.DotLine),
                    name=f"{axis} white noise, τ^-1/2",
                )

    def _draw_steps(self, steps: pd.DataFrame, summary: dict) -> None:
        plot = self.plots["steps"]
        plot.setTitle("Steps: displacement along the path per frame pair", color=self.foreground)
        plot.setLabel("left", "step (nm)")  # x: the rests' axis below names it (linked)
        step = steps[steps["kind"] == "step"]
        transient = np.zeros(len(step), bool)
        for run in summary.get("transients") or []:
            transient[int(run["start_step"]) : int(run["start_step"]) + int(run["length_steps"])] = True
        brushes = [pg.mkBrush(COLOURS["transient"] if t else COLOURS["step"]) for t in transient]
        self._scatter(
            "steps",
            "steps",
            step["interval"],
            step_sizes(steps),
            step.index,
            COLOURS["step"],
            "step {x:.0f} ({frames}): {y:.3f} nm",
            brushes=brushes,
            name="steps",
        )
        threshold = summary.get("transient_threshold_nm")
        if threshold is not None and np.isfinite(threshold):
            line = pg.InfiniteLine(
                pos=threshold,
                angle=0,
                pen=pg.mkPen(COLOURS["transient"], width=1, style=pg.QtCore.Qt.PenStyle.DashLine),
            )
            plot.addItem(line)
            plot.legend.addItem(
                pg.PlotDataItem(pen=pg.mkPen(COLOURS["transient"], width=1, style=pg.QtCore.Qt.PenStyle.DashLine)),
                f"transient threshold {threshold:.3g} nm",
            )
        if transient.any():
            plot.legend.addItem(
                pg.ScatterPlotItem(brush=pg.mkBrush(COLOURS["transient"]), pen=None, size=_SYMBOL_SIZE),
                f"transient steps ({len(summary.get('transients') or [])} runs)",
            )

    def _draw_rests(self, steps: pd.DataFrame, summary: dict) -> None:
        """The rest pairs' dx and dy against the ±1 sigma band of a single step's error, per axis."""
        plot = self.plots["rests"]
        plot.setTitle("Rests (no pulse): displacement against ± uncertainty", color=self.foreground)
        plot.setLabel("left", "rest (nm)")
        plot.setLabel("bottom", "frame pair (interval)")
        rest = steps[steps["kind"] == "rest"]
        for axis in ("x", "y"):
            self._scatter(
                "rests",
                f"rests_d{axis}",
                rest["interval"],
                rest[f"d{axis}_nm"],
                rest.index,
                COLOURS[f"d{axis}"],
                f"rest {{x:.0f}} ({{frames}}): d{axis} {{y:.3f}} nm",
                symbol="o" if axis == "x" else "t",
                name=f"rest d{axis}",
            )
        bands = []
        for axis in ("x", "y"):
            u = summary.get(f"step_uncertainty_{axis}_nm", math.nan)
            if u is not None and np.isfinite(u):
                band = pg.LinearRegionItem(
                    values=(-u, u),
                    orientation="horizontal",
                    movable=False,
                    brush=_band_brush(COLOURS[f"d{axis}"], 45),
                    pen=pg.mkPen(None),
                )
                band.setZValue(-10)
                plot.addItem(band)
                bands.append(f"u_{axis} {u:.3g}")
        if bands:  # one legend line for both bands: the plot is short
            plot.legend.addItem(
                pg.ScatterPlotItem(symbol="s", brush=_band_brush(COLOURS["dx"], 90), pen=None, size=10),
                f"± {', '.join(bands)} nm (1σ of a pair)",
            )

    def _draw_trajectory(self, poses: pd.DataFrame, steps: pd.DataFrame, stage: bool = False) -> None:
        plot = self.plots["trajectory"]
        body = "Stage (the still sample's centroid)" if stage else "Device trajectory (centroid)"
        plot.setTitle(f"{body}, y down as in the image", color=self.foreground)
        plot.setLabel("left", "y (µm)")
        plot.setLabel("bottom", "x (µm)")
        plot.invertY(True)
        plot.setAspectLocked(True)
        x_um, y_um = poses["x_nm"].to_numpy() / 1000, poses["y_nm"].to_numpy() / 1000
        plot.plot(x_um, y_um, pen=pg.mkPen("#777777", width=1))
        rows = self._row_of_frames(poses["frame"].to_numpy(), steps)
        frames = poses["frame"].to_numpy(float)
        span = max(frames.max() - frames.min(), 1.0) if len(frames) else 1.0
        colours = pg.colormap.get("viridis").map((frames - (frames.min() if len(frames) else 0)) / span, mode="qcolor")
        self._scatter(
            "trajectory",
            "trajectory",
            x_um,
            y_um,
            rows,
            COLOURS["step"],
            "x {x:.4f} µm, y {y:.4f} µm ({frames})",
            brushes=[pg.mkBrush(c) for c in colours],
            size=5,
            name="pose per frame (colour: frame)",
        )

    def _draw_orientation(self, result, steps: pd.DataFrame) -> None:
        plot = self.plots["orientation"]
        poses, summary = result.poses, result.summary
        plot.setTitle("Orientation along the path", color=self.foreground)
        path_um = np.asarray(path_length_nm(poses, steps), float) / 1000
        theta_urad = poses["theta_urad"].to_numpy(float)
        unit, per_urad = angle_unit(theta_urad)
        plot.setLabel("left", f"orientation θ ({unit})")
        plot.setLabel("bottom", "path length (µm)")
        theta = theta_urad * per_urad
        rows = self._row_of_frames(poses["frame"].to_numpy(), steps)
        self._scatter(
            "orientation",
            "orientation",
            path_um,
            theta,
            rows,
            COLOURS["step"],
            "path {x:.4f} µm, θ {y:.4g} " + unit + " ({frames})",
            size=5,
            name="θ per frame",
        )
        slope = summary.get("curvature_rad_per_mm")
        line = curvature_line(path_um, theta_urad, slope)  # as orientation.png's
        line = line * per_urad if line is not None else None
        if line is not None:
            drawn = np.isfinite(line)
            se = summary.get("curvature_se_rad_per_mm", math.nan)
            plot.plot(
                path_um[drawn],
                line[drawn],
                pen=pg.mkPen(COLOURS["transient"], width=2),
                name=f"κ = Σdθ / Σs: {slope:.3g} ± {se:.2g} rad/mm",
            )

    def _draw_psf_width(self, localizations: pd.DataFrame, summary: dict) -> None:
        """Each frame's median fitted PSF σ of the device (and the substrate) with the summary's
        trend line, as ``psf_width.png``."""
        from ..kinematics.focus import body_localizations, psf_width_series

        plot = self.plots["psf_width"]
        widens = " — the PSF widens (see the notes)" if summary.get("psf_widens") else ""
        plot.setTitle(f"Focus: fitted PSF width{widens}", color=self.foreground)
        plot.setLabel("left", "PSF σ (nm)")
        plot.setLabel("bottom", "frame")
        series = self.result.psf_width if summary.get("body") is None else None  # made with the analysis
        if series is None:  # a body's own (or a result made otherwise)
            series = psf_width_series(body_localizations(localizations, summary.get("body")))
        frame = series["frame"].to_numpy(float)
        for column, colour, name in (
            ("device_sigma_nm", COLOURS["step"], "device (median)"),
            ("reference_sigma_nm", COLOURS["rest"], "substrate (median)"),
        ):
            values = series[column].to_numpy(float)
            if np.isfinite(values).any():
                brush = pg.mkBrush(colour)
                plot.plot(
                    frame, values, pen=None, symbol="o", symbolSize=3, symbolPen=None, symbolBrush=brush, name=name
                )
        slope, start = summary.get("psf_sigma_trend_nm_per_frame"), summary.get("psf_sigma_start_nm")
        if len(frame) and slope is not None and start is not None and np.isfinite(slope) and np.isfinite(start):
            se = summary.get("psf_sigma_trend_se_nm_per_frame", math.nan)
            plot.plot(
                frame,
                start + slope * (frame - frame[0]),
                pen=pg.mkPen(COLOURS["transient"], width=2),
                name=f"trend {slope:.3g} ± {se:.2g} nm/frame",
            )

    def _draw_histogram(self, steps: pd.DataFrame, summary: dict) -> None:
        plot = self.plots["histogram"]
        sizes, bins = step_size_histogram(steps)  # as step_histogram.png's
        plot.setTitle(f"Step sizes ({len(sizes)} steps)", color=self.foreground)
        plot.setLabel("left", "steps (count)")
        plot.setLabel("bottom", "step size (nm)")
        if len(sizes):
            counts, edges = np.histogram(sizes, bins=bins)
            plot.plot(
                edges,
                counts,
                stepMode="center",
                fillLevel=0,
                brush=_band_brush(COLOURS["step"], 160),
                pen=pg.mkPen(COLOURS["step"]),
                name="steps",
            )
        mean = summary.get("step_mean_nm")
        if mean is not None and np.isfinite(mean):
            u = summary.get("step_mean_combined_uncertainty_nm", math.nan)
            if np.isfinite(u):
                band = pg.LinearRegionItem(
                    values=(mean - u, mean + u),
                    orientation="vertical",
                    movable=False,
                    brush=_band_brush(COLOURS["selected"], 50),
                    pen=pg.mkPen(None),
                )
                plot.addItem(band)
            plot.addItem(pg.InfiniteLine(pos=mean, angle=90, pen=pg.mkPen(COLOURS["selected"], width=1.5)))
            plot.legend.addItem(
                pg.PlotDataItem(pen=pg.mkPen(COLOURS["selected"], width=1.5)),
                f"mean {mean:.2f} ± {u:.2g} nm, SD {summary.get('step_sd_nm', math.nan):.2f} nm",
            )

    @staticmethod
    def _row_of_frames(frames: np.ndarray, steps: pd.DataFrame) -> np.ndarray:
        """For each frame, the steps-table row of the pair that ends on it (the first pair for the first frame)."""
        ends = pd.Series(np.arange(len(steps)), index=steps["frame_b"].to_numpy())
        starts = pd.Series(np.arange(len(steps)), index=steps["frame_a"].to_numpy())
        rows = ends.reindex(frames).to_numpy(float, copy=True)
        missing = ~np.isfinite(rows)
        rows[missing] = starts.reindex(frames[missing]).to_numpy(float)
        return np.where(np.isfinite(rows), rows, -1).astype(int)

    # -- linking to the viewer -----------------------------------------------------------------

    def _clicked(self, scatter, points, *_) -> None:
        if len(points):
            self.select_pair(int(points[0].data()))

    def point_position(self, key: str, row: int) -> tuple[float, float]:
        """The (x, y) data position of the spot of steps-table row ``row`` in scatter ``key``."""
        scatter = self.scatters[key]
        index = int(np.flatnonzero(scatter.data["data"] == row)[0])
        return float(scatter.data["x"][index]), float(scatter.data["y"][index])

    def select_pair(self, row: int) -> None:
        """Go to frame pair ``row`` of the steps table: the viewer's first frame of it, both
        frames' fits ringed, the pair ringed in every plot, and its numbers shown."""
        result = self.result
        if result is None or not 0 <= row < len(result.steps):
            return
        pair = result.steps.iloc[row]
        self.selected = row
        frame_a, frame_b = int(pair["frame_a"]), int(pair["frame_b"])
        name = self.model.image_layer
        if name is not None and name in self.viewer.layers and self.viewer.layers[name].ndim >= 3:
            self.viewer.dims.set_current_step(0, frame_a)
        self._ring_fits(result.localizations, frame_a, frame_b)
        self._ring_plots(row)
        self.info.value = step_text(pair, result.summary)

    def _ring_fits(self, table: pd.DataFrame, frame_a: int, frame_b: int) -> None:
        """The two frames' fits in the ``selected step`` layer, each on its own frame: white rings
        on the first, magenta on the second."""
        pair = table[table["frame"].isin((frame_a, frame_b)) & (table["status"] == "converged")]
        data = pair[["frame", "y_px", "x_px"]].to_numpy(np.float64)
        colours = np.where(
            (pair["frame"].to_numpy() == frame_a)[:, None],
            pg.mkColor(COLOURS["selected"]).getRgbF(),
            pg.mkColor(COLOURS["second"]).getRgbF(),
        )
        active = self.viewer.layers.selection.active
        existing = self.viewer.layers[STEP_LAYER] if STEP_LAYER in self.viewer.layers else None
        if isinstance(existing, Points):  # updated in place: a layer removed costs napari a garbage collection
            existing.data = data
            existing.face_color = colours if len(data) else "white"
            place_layer(existing, image_placement(self.viewer, self.model.image_layer, with_time=True))
        elif len(data):
            self.viewer.add_points(
                data,
                name=STEP_LAYER,
                symbol="ring",
                size=7,
                face_color=colours,
                border_width=0,
                **image_placement(self.viewer, self.model.image_layer, with_time=True),
            )
            self.viewer.layers.selection.active = active

    def _ring_plots(self, row: int) -> None:
        for plot in self.plots.values():
            for item in list(plot.items):
                if getattr(item, "_is_selection", False):
                    plot.removeItem(item)
        for key, scatter in self.scatters.items():
            plot = self.plots[key.split("_")[0]]
            hit = np.flatnonzero(scatter.data["data"] == row)
            if not len(hit):
                continue
            ring = pg.ScatterPlotItem(
                x=scatter.data["x"][hit],
                y=scatter.data["y"][hit],
                symbol="o",
                size=16,
                pen=pg.mkPen(COLOURS["selected"], width=2),
                brush=None,
            )
            ring._is_selection = True
            plot.addItem(ring)
