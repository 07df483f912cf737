"""The napari dock widgets; Qt lives here and nowhere else in the package.

The manifest contributes two docks: the workspace (:class:`WorkspaceWidget`, one tab per step)
and the plots (:class:`PlotsWidget`); the steps' widgets are importable on their own too. Each is
imported when first asked for, so that opening one dock does not wait for the others' imports.
"""

import importlib

_WHERE = {
    "AnalysisModel": "_model",
    "get_model": "_model",
    "CalibrationWidget": "_calibration",
    "ConstellationWidget": "_constellation",
    "DetectWidget": "_detect",
    "FitWidget": "_fit",
    "InspectorWidget": "_inspector",
    "PlotsWidget": "_plots",
    "TrajectoryWidget": "_trajectory",
    "WorkspaceWidget": "_workspace",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
