"""napari-mems-kin: MEMS kinematics by super-resolution fluorescence microscopy.

The public API (see the project's interface contract): :func:`simulate`, :func:`localize`,
:func:`fit_rois`, :func:`analyze` (returning a :class:`Result`), :func:`compare_devices` and
:func:`localization_precision`; every option is a field of :class:`Parameters`.
"""

import sys
import types
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("napari-mems-kin")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from .errors import InputError

# The rest of the API is imported when first used, so the command line starts (and takes a
# Ctrl-C) before numba, scipy and pandas are loaded.
_LAZY = {
    "fit_rois": "fit",
    "localize": "localize",
    "Parameters": "parameters",
    "analyze": "pipeline",
    "displacement_precision": "precision",
    "localization_precision": "precision",
    "Result": "results",
    "simulate": "simulate",
    "compare_devices": "uncertainty",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """This package, whose ``localize`` and ``simulate`` stay the functions of the API when their
    submodules of the same name are imported (the import system sets the module otherwise)."""

    def __setattr__(self, name: str, value) -> None:
        if name in _LAZY and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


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
