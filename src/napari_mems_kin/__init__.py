"""napari-mems-kin: MEMS kinematics by super-resolution fluorescence microscopy.

The public API (see the project's interface contract): :func:`simulate`, :func:`localize`,
:func:`fit_rois` and :func:`localization_precision`; the analysis arrives with a later release.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("napari-mems-kin")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from .errors import InputError
from .fit import fit_rois
from .localize import localize
from .precision import displacement_precision, localization_precision
from .simulate import simulate

__all__ = [
    "InputError",
    "__version__",
    "displacement_precision",
    "fit_rois",
    "localize",
    "localization_precision",
    "simulate",
]
