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
_EXPORTS = {
    "localization.fit": ("fit_rois",),
    "localization.localizer": ("localize",),
    "config.parameters": ("Parameters",),
    "pipeline": ("analyze",),
    "localization.precision": ("displacement_precision", "localization_precision"),
    "results.result": ("Result",),
    "simulation.simulator": ("simulate",),
    "kinematics.compare": ("compare_devices",),
}

__getattr__, __dir__, _ = lazy_exports(__name__, _EXPORTS)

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
