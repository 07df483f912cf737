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

from ._lazy import lazy_exports
from .errors import InputError

# The rest of the API is imported when first used, so the command line starts (and takes a
# Ctrl-C) before numba, scipy and pandas are loaded.
_LAZY = {
    "fit_rois": "localization.fit",
    "localize": "localization.localizer",
    "Parameters": "config.parameters",
    "analyze": "pipeline",
    "displacement_precision": "localization.precision",
    "localization_precision": "localization.precision",
    "Result": "results.result",
    "simulate": "simulation.simulator",
    "compare_devices": "kinematics.compare",
}

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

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
