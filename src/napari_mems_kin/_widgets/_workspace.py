"""The MEMS Kinematics workspace: one dock whose tabs follow the method.

Calibration → Detect → Fit → Constellation → Inspect → Trajectory, each tab scrolling on its own
so that the dock never asks for more height than the screen has; the calibration's state sits
above the tabs, always in sight. The plots are their own dock (:class:`PlotsWidget`), opened at
the bottom of the window with the first analysis, and can be undocked and enlarged.

Opening is quick: a tab's widget is made when the tab is first shown (each shows the shared
analysis when made), and what loads numba's kernels (the Detect preview, the fit) runs in a
worker thread. (Warming the kernels in a worker as soon as the dock opens was tried: imports
and numba's cache loading hold the GIL, and the GUI froze for a second instead.)
"""

from __future__ import annotations

import importlib

from qtpy.QtCore import Qt, QTimer
from qtpy.QtWidgets import QFrame, QPushButton, QScrollArea, QTabWidget, QVBoxLayout, QWidget

from ._calibration import calibration_state
from ._common import Redraw, in_gui_words, preload_glyphs, thaw_heap, warm_up, wrapping_label
from ._model import get_model

PLUGIN = "napari-mems-kin"
PLOTS_WIDGET = "Kinematics plots"
#: the plots dock's least height when first opened, px: two plots and their axes stay legible
PLOTS_MIN_HEIGHT = 300
#: how long after the dock opens the warm-up starts, ms
WARM_UP_DELAY_MS = 1000
#: the tabs, in the method's order, and the widget (module, class) each holds
TABS = {
    "Calibration": ("._calibration", "CalibrationWidget"),
    "Detect": ("._detect", "DetectWidget"),
    "Fit": ("._fit", "FitWidget"),
    "Constellation": ("._constellation", "ConstellationWidget"),
    "Inspect": ("._inspector", "InspectorWidget"),
    "Trajectory": ("._trajectory", "TrajectoryWidget"),
}
#: the preview's layers (see _detect), shown only on the Detect tab
PREVIEW_LAYERS = ("detection mask", "detection ROIs")


def _scrolling(widget: QWidget) -> QScrollArea:
    """``widget`` in a vertical scroll area: its height never becomes the dock's minimum."""
    area = QScrollArea()
    area.setWidgetResizable(True)
    area.setFrameShape(QFrame.Shape.NoFrame)
    area.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
    area.setWidget(widget)
    return area


class WorkspaceWidget(QWidget):
    """Every step of the measurement in one dock, on one shared analysis (:func:`get_model`).

    Attributes
    ----------
    calibration, detect, fit, constellation, inspector, trajectory : QWidget
        The steps' widgets, one per tab (made on first use).
    tabs : QTabWidget
    state : magicgui Label
        What the calibration still lacks (pixel size, camera gain and offset), above the tabs.
    """

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self._steps: dict[str, QWidget] = {}
        self._pending_tables: list = []  # ThunderSTORM tables waiting for a pixel size
        self._plots_opened = False
        # napari's first layer would load its units and thumbnails on the GUI thread; loaded in a worker
        # once the dock is drawn (beside its building, the two share the GIL and both slow down)
        self._warm_timer = QTimer(self)  # gone with the dock
        self._warm_timer.setSingleShot(True)
        self._warm_timer.timeout.connect(warm_up)
        self._warm_timer.timeout.connect(lambda: preload_glyphs(self.viewer, self))
        self._warm_timer.start(WARM_UP_DELAY_MS)
        self.destroyed.connect(lambda *_: thaw_heap())
        self.state = wrapping_label("")
        self.decided = wrapping_label("")  # what the analysis decided by itself (results.decisions)
        self.decided.native.setTextFormat(Qt.TextFormat.RichText)
        self.decided.native.setVisible(False)
        self.decided.tooltip = (
            "what the analysis chose by itself: the mode, the bodies, the substrate; in orange, what it finds "
            "implausible, with the control that decides it"
        )
        self._redraw_decided = Redraw(self, self.show_decisions)
        self.tabs = QTabWidget()
        self.tabs.setUsesScrollButtons(False)  # every step in sight: a narrow dock shortens the titles
        self.tabs.setElideMode(Qt.TextElideMode.ElideRight)
        for index, title in enumerate(TABS):
            page = QWidget()
            QVBoxLayout(page).setContentsMargins(0, 0, 0, 0)
            self.tabs.addTab(page, title)
            self.tabs.setTabToolTip(index, f"step {index}: {title}")
        self.plots_button = QPushButton("Show plots")
        self.plots_button.setToolTip("open the Kinematics plots dock (it can be undocked and enlarged)")
        self.plots_button.clicked.connect(lambda *_: self.show_plots())
        layout = QVBoxLayout(self)
        layout.setContentsMargins(4, 4, 4, 4)
        layout.addWidget(self.state.native)
        layout.addWidget(self.decided.native)
        layout.addWidget(self.tabs, stretch=1)
        layout.addWidget(self.plots_button)
        self.setMinimumSize(340, 300)
        self.tabs.currentChanged.connect(self._tab_changed)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        self.step("Calibration").layer.changed.connect(self._image_chosen)
        self._tab_changed(self.tabs.currentIndex())
        self.show_state()
        self.viewer.layers.events.inserted.connect(self._layer_added)
        self.destroyed.connect(lambda *_: self.viewer.layers.events.inserted.disconnect(self._layer_added))
        tables = [layer for layer in self.viewer.layers if (layer.metadata or {}).get("localization_table")]
        if tables and self.model.localizations is None:
            self.use_table(tables[-1])
        # a ThunderSTORM table opened before the dock, without a pixel size: it waits for one, as after
        self._pending_tables = [
            layer
            for layer in self.viewer.layers
            if (layer.metadata or {}).get("format") == "thunderstorm"
            and (layer.metadata or {}).get("path")
            and not (layer.metadata or {}).get("localization_table")
        ]
        if self._pending_tables and self.model.localizations is None:
            self._take_pending_tables()
        if self.model.result is not None:
            self.show_decisions()

    # -- localization tables (ThunderSTORM, Picasso) ---------------------------------------------

    def _layer_added(self, event) -> None:
        from qtpy.QtCore import QTimer  # each after the layer list's insertion has settled

        layer = event.value
        metadata = getattr(layer, "metadata", None) or {}
        if metadata.get("localization_table") is not None:
            QTimer.singleShot(0, lambda: self.use_table(layer))
        elif metadata.get("format") == "thunderstorm" and metadata.get("path"):  # no pixel size in the file
            self._pending_tables.append(layer)
            QTimer.singleShot(0, self._take_pending_tables)

    def _take_pending_tables(self) -> None:
        """A ThunderSTORM table opened without a pixel size becomes the fits once the Calibration
        tab has one: read again at that pixel size, its layer moved onto pixels, (frame, y_px, x_px)."""
        from napari.utils.notifications import show_error, show_info

        pixel_nm = self.model.pixel_size_nm
        waiting = [layer for layer in self._pending_tables if layer in self.viewer.layers]
        self._pending_tables = waiting
        if not waiting:
            return
        if pixel_nm is None:
            show_info(
                f"{waiting[-1].name}: a ThunderSTORM table carries no pixel size; enter it under Calibration "
                "and the table becomes the fits"
            )
            self.tabs.setCurrentIndex(TABS_ORDER.index("Calibration"))
            return
        from ..errors import InputError
        from ..io.tables import read_localization_table

        layer = waiting[-1]
        self._pending_tables = []
        try:
            source = read_localization_table(layer.metadata["path"], pixel_size_nm=pixel_nm)
        except InputError as error:
            show_error(in_gui_words(error))
            return
        layer.data = source.table[["frame", "y_px", "x_px"]].to_numpy(float)
        layer.scale = (1.0, pixel_nm, pixel_nm)
        layer.size = 4.0
        layer.features = source.table
        layer.metadata.update(pixel_size_nm=pixel_nm, localization_table=source, n_frames=source.n_frames)
        show_info(f"{layer.name}: read at the pixel size {pixel_nm:g} nm")
        self.use_table(layer)

    def use_table(self, layer) -> None:
        """Take a localization table's Points layer as the fits (no image needed): the
        Constellation, Inspect and Trajectory tabs then work on it."""
        from napari.utils.notifications import show_info

        if layer not in self.viewer.layers:
            return
        if self.model.localizations is not None and self.model.table is None:  # fits of an image: kept
            show_info(
                f"{layer.name} is shown beside the fits of {self.model.image_layer}, which stay the fits "
                "analysed; to analyse the table, open it in a new viewer (File > New Window)"
            )
            return
        if not self.model.use_table(layer):
            return
        source = self.model.table
        show_info(
            f"{layer.name}: {len(source.table)} localizations from {source.format} in {source.n_frames} "
            f"frames, pixel size {source.pixel_size_nm:g} nm, are the fits now; pick the constellation "
            "(Constellation) or press Analyze (Trajectory)"
        )
        self.tabs.setCurrentIndex(TABS_ORDER.index("Constellation"))

    # -- the steps' widgets, made on first use -------------------------------------------------

    def step(self, title: str) -> QWidget:
        """The widget of tab ``title``, made (in a scroll area on its tab) if it is not yet."""
        widget = self._steps.get(title)
        if widget is None:
            module, name = TABS[title]
            widget = getattr(importlib.import_module(module, __package__), name)(self.viewer)
            self._steps[title] = widget
            if title in ("Detect", "Fit"):  # one image for every step: the Calibration tab's
                widget.layer.visible = False
                self._image_chosen()
            if title == "Detect":
                widget.previewing = TABS_ORDER[self.tabs.currentIndex()] == "Detect"
            self.tabs.widget(TABS_ORDER.index(title)).layout().addWidget(_scrolling(widget))
        return widget

    calibration = property(lambda self: self.step("Calibration"))
    detect = property(lambda self: self.step("Detect"))
    fit = property(lambda self: self.step("Fit"))
    constellation = property(lambda self: self.step("Constellation"))
    inspector = property(lambda self: self.step("Inspect"))
    trajectory = property(lambda self: self.step("Trajectory"))

    def _image_chosen(self, *_) -> None:
        name = self._steps["Calibration"].layer.value if "Calibration" in self._steps else None
        for title in ("Detect", "Fit"):
            if title in self._steps:
                chooser = self._steps[title].layer
                chooser.reset_choices()
                if name is not None and chooser.value != name:
                    chooser.value = name

    def _tab_changed(self, index: int) -> None:
        """Make the tab's widget; the live preview and its layers only while the Detect tab is shown."""
        title = TABS_ORDER[index]
        self.step(title)
        detecting = title == "Detect"
        if "Detect" in self._steps:
            self._steps["Detect"].previewing = detecting
            if detecting:
                self._steps["Detect"].schedule_preview()
        for name in PREVIEW_LAYERS:
            if name in self.viewer.layers:
                self.viewer.layers[name].visible = detecting

    def _model_changed(self, part: str) -> None:
        self.show_state()
        if part in ("result", "body", "localizations", "parameters", "loaded", "exclusions"):
            self._redraw_decided()
        if part in ("parameters", "loaded") and self._pending_tables and self.model.pixel_size_nm is not None:
            self._take_pending_tables()
        if part == "exclusions" and self.model.result is not None and "Trajectory" not in self._steps:
            self.trajectory.run()  # the Trajectory tab re-analyses on an exclusion once it exists
        if part == "result" and not self._plots_opened:
            self.show_plots()

    def show_decisions(self) -> None:
        """What the analysis decided by itself, a line each, the implausible ones in orange; marked
        stale once the fits or the parameters changed."""
        import html

        from ..results.decisions import decisions

        view = self.model.result  # the whole analysis, as Export asks about it
        if view is None:
            self.decided.native.setVisible(False)
            return
        lines = []
        if self.model.stale:
            lines.append('<span style="color:#ffb347;">stale: press Analyze (Trajectory) for the current fits</span>')
        for line in decisions(view):
            text = html.escape(in_gui_words(line.text), quote=False)
            lines.append(f'<span style="color:#ffb347;">⚠ {text}</span>' if line.implausible else text)
        self.decided.value = "<br>".join(lines)
        self.decided.native.setVisible(True)

    def show_state(self) -> None:
        source = self._steps["Calibration"]._pixel_source if "Calibration" in self._steps else ""
        text, warning = calibration_state(self.model.parameters, source)
        shown = text if warning else ""
        self.state.value = shown
        self.state.native.setStyleSheet("color: #ffb347;")
        self.state.native.setVisible(bool(shown))

    def show_plots(self):
        """Open (or bring forward) the Kinematics plots dock, at the bottom of the window; opened the
        first time, it takes a third of the window's height (the canvas keeps the rest)."""
        self._plots_opened = True
        window = self.viewer.window
        # a plots dock the user has open keeps the size they gave it
        first = not any(
            PLOTS_WIDGET in name and getattr(inner, "isVisible", lambda: False)()
            for name, inner in window.dock_widgets.items()
        )
        try:
            dock, widget = window.add_plugin_dock_widget(PLUGIN, PLOTS_WIDGET)
        except Exception:  # no plugin manifest (a bare widget in a test): a plain dock
            from ._plots import PlotsWidget

            widget = PlotsWidget(self.viewer)
            window.add_dock_widget(widget, name=PLOTS_WIDGET, area="bottom")
            return widget
        main_window = dock.parentWidget()  # the QMainWindow the dock sits in
        if (
            hasattr(main_window, "dockWidgetArea")
            and main_window.dockWidgetArea(dock) != Qt.DockWidgetArea.BottomDockWidgetArea
        ):
            main_window.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        dock.show()
        dock.raise_()
        if first and not dock.isFloating() and hasattr(main_window, "resizeDocks"):
            main_window.resizeDocks([dock], [max(PLOTS_MIN_HEIGHT, main_window.height() // 3)], Qt.Orientation.Vertical)
        return widget


TABS_ORDER = tuple(TABS)
