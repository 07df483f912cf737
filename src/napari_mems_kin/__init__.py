"""napari-mems-kin: MEMS kinematics by super-resolution fluorescence microscopy.

The public API (see the project's interface contract): :func:`simulate` and
:func:`localization_precision`; localization and analysis arrive with later releases.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("napari-mems-kin")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from .errors import InputError
from .precision import displacement_precision, localization_precision
from .simulate import simulate

__all__ = [
    "InputError",
    "__version__",
    "displacement_precision",
    "localization_precision",
    "simulate",
]
