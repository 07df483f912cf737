"""The napari dock widgets; Qt lives here and nowhere else in the package."""

from ._constellation import ConstellationWidget
from ._detect import DetectWidget
from ._fit import FitWidget
from ._inspector import InspectorWidget
from ._model import AnalysisModel, get_model
from ._trajectory import TrajectoryWidget

__all__ = ["AnalysisModel", "ConstellationWidget", "DetectWidget", "FitWidget", "InspectorWidget", "TrajectoryWidget",
           "get_model"]
