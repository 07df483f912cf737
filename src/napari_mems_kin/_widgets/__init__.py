"""The napari dock widgets; Qt lives here and nowhere else in the package."""

from ._detect import DetectWidget
from ._fit import FitWidget
from ._model import AnalysisModel, get_model
from ._trajectory import TrajectoryWidget

__all__ = ["AnalysisModel", "DetectWidget", "FitWidget", "TrajectoryWidget", "get_model"]
