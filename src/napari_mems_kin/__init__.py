"""napari-mems-kin: MEMS kinematics by super-resolution fluorescence microscopy.

The public API (see the project's interface contract): :func:`simulate`, :func:`localize`,
:func:`fit_rois`, :func:`analyze` (returning a :class:`Result`), :func:`compare_devices` and
:func:`localization_precision`; every option is a field of :class:`Parameters`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("napari-mems-kin")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from .errors import InputError
from .fit import fit_rois
from .localize import localize
from .parameters import Parameters
from .pipeline import analyze
from .precision import displacement_precision, localization_precision
from .results import Result
from .simulate import simulate
from .uncertainty import compare_devices

__all__ = [
    "InputError",
    "Parameters",
    "Result",
    "analyze",
    "compare_devices",
    "__version__",
    "displacement_precision",
    "fit_rois",
    "localize",
    "localization_precision",
    "simulate",
]
