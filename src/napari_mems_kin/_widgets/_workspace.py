"""The MEMS Kinematics workspace: one dock whose tabs follow the method.

Calibration → Detect → Fit → Constellation → Inspect → Trajectory, each tab scrolling on its own
so that the dock never asks for more height than the screen has; the calibration's state sits
above the tabs, always in sight. The plots are their own dock (:class:`PlotsWidget`), opened at
the bottom of the window with the first analysis, and can be undocked and enlarged.
"""

from __future__ import annotations

from qtpy.QtCore import Qt
from qtpy.QtWidgets import QFrame, QPushButton, QScrollArea, QTabWidget, QVBoxLayout, QWidget

from ._calibration import CalibrationWidget, calibration_state
from ._constellation import ConstellationWidget
from ._detect import MASK_LAYER, ROI_LAYER, DetectWidget
from ._fit import FitWidget
from ._inspector import InspectorWidget
from ._model import get_model
from ._common import wrapping_label
from ._trajectory import TrajectoryWidget

PLUGIN = "napari-mems-kin"
PLOTS_WIDGET = "Kinematics plots"
#: the tabs, in the method's order
TABS = ("Calibration", "Detect", "Fit", "Constellation", "Inspect", "Trajectory")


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
        The steps' widgets, one per tab.
    tabs : QTabWidget
    state : magicgui Label
        The calibration's state (pixel size, uncalibrated camera), above the tabs.
    """

    def __init__(self, napari_viewer) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.model = get_model(napari_viewer)
        self.calibration = CalibrationWidget(napari_viewer)
        self.detect = DetectWidget(napari_viewer)
        self.fit = FitWidget(napari_viewer)
        self.constellation = ConstellationWidget(napari_viewer)
        self.inspector = InspectorWidget(napari_viewer)
        self.trajectory = TrajectoryWidget(napari_viewer)
        for step in (self.detect, self.fit):  # one image for every step: the Calibration tab's
            step.layer.visible = False
        self.calibration.layer.changed.connect(self._image_chosen)
        self._image_chosen()
        self.state = wrapping_label("")
        self.tabs = QTabWidget()
        self.tabs.setUsesScrollButtons(True)
        for title, widget in zip(TABS, (self.calibration, self.detect, self.fit, self.constellation,
                                        self.inspector, self.trajectory)):
            self.tabs.addTab(_scrolling(widget), title)
        self.plots_button = QPushButton("Show plots")
        self.plots_button.setToolTip("open the Kinematics plots dock (it can be undocked and enlarged)")
        self.plots_button.clicked.connect(lambda *_: self.show_plots())
        layout = QVBoxLayout(self)
        layout.setContentsMargins(4, 4, 4, 4)
        layout.addWidget(self.state.native)
        layout.addWidget(self.tabs, stretch=1)
        layout.addWidget(self.plots_button)
        self.setMinimumSize(340, 300)
        self.tabs.currentChanged.connect(self._tab_changed)
        self.model.changed.connect(self._model_changed)
        self.destroyed.connect(lambda *_: self.model.changed.disconnect(self._model_changed))
        self._plots_opened = False
        self._tab_changed(self.tabs.currentIndex())
        self.show_state()

    def _image_chosen(self, *_) -> None:
        name = self.calibration.layer.value
        for step in (self.detect, self.fit):
            step.layer.reset_choices()
            if name is not None and step.layer.value != name:
                step.layer.value = name

    def _tab_changed(self, index: int) -> None:
        """The live preview and its layers only while the Detect tab is shown."""
        detecting = TABS[index] == "Detect"
        self.detect.previewing = detecting
        for name in (MASK_LAYER, ROI_LAYER):
            if name in self.viewer.layers:
                self.viewer.layers[name].visible = detecting
        if detecting:
            self.detect.schedule_preview()

    def _model_changed(self, part: str) -> None:
        self.show_state()
        if part == "result" and not self._plots_opened:
            self.show_plots()

    def show_state(self) -> None:
        text, warning = calibration_state(self.model.parameters, self.calibration._pixel_source)
        shown = text if warning else ""
        self.state.value = shown
        self.state.native.setStyleSheet("color: #ffb347;")
        self.state.native.setVisible(bool(shown))

    def show_plots(self):
        """Open (or bring forward) the Kinematics plots dock, at the bottom of the window."""
        self._plots_opened = True
        window = self.viewer.window
        try:
            dock, widget = window.add_plugin_dock_widget(PLUGIN, PLOTS_WIDGET)
        except Exception:  # no plugin manifest (a bare widget in a test): a plain dock
            from ._plots import PlotsWidget

            widget = PlotsWidget(self.viewer)
            dock = window.add_dock_widget(widget, name=PLOTS_WIDGET, area="bottom")
            return widget
        main_window = dock.parentWidget()  # the QMainWindow the dock sits in
        if hasattr(main_window, "dockWidgetArea") and \
                main_window.dockWidgetArea(dock) != Qt.DockWidgetArea.BottomDockWidgetArea:
            main_window.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        dock.show()
        dock.raise_()
        return widget
