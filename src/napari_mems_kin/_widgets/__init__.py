"""The napari dock widgets; Qt lives here and nowhere else in the package.

The manifest contributes two docks: the workspace (:class:`WorkspaceWidget`, one tab per step)
and the plots (:class:`PlotsWidget`); the steps' widgets are importable on their own too.
"""

from ._calibration import CalibrationWidget
from ._constellation import ConstellationWidget
from ._detect import DetectWidget
from ._fit import FitWidget
from ._inspector import InspectorWidget
from ._model import AnalysisModel, get_model
from ._plots import PlotsWidget
from ._trajectory import TrajectoryWidget
from ._workspace import WorkspaceWidget

__all__ = ["AnalysisModel", "CalibrationWidget", "ConstellationWidget", "DetectWidget", "FitWidget", "InspectorWidget",
           "PlotsWidget", "TrajectoryWidget", "WorkspaceWidget", "get_model"]
