"""napari-mems-kin: MEMS kinematics by super-resolution fluorescence microscopy.

The public API (see the project's interface contract): :func:`simulate`, :func:`localize`,
:func:`fit_rois`, :func:`analyze` (returning a :class:`Result`), :func:`compare_devices` and
:func:`localization_precision`; every option is a field of :class:`Parameters`.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# The fit's and the seeds' parallel kernels run on numba's OpenMP threads, which by default spin
# for a while after each kernel: CPU taken from the detection threads between batches, and from
# an acquisition's writer in live mode (~2 ms a 2048² page, and 0.65 -> 0.58 ms a 388×882 frame
# in ``localize`` when they sleep instead). Read when OpenMP loads; a value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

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
