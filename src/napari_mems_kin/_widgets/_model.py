"""The analysis state one viewer's widgets share: parameters, localizations, exclusions, result.

Widgets observe ``changed`` (emitted with the part that changed: ``"parameters"``,
``"loaded"`` (parameters read from a file), ``"localizations"``, ``"exclusions"`` or ``"result"``). Parameters use the names of
``napari-mems-kin analyze --params``, so a saved file re-runs the session headless.
"""

from __future__ import annotations

import json
import weakref
from pathlib import Path

import numpy as np
import pandas as pd
from psygnal import Signal

from ..errors import InputError

_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class AnalysisModel:
    """Shared state of the measurement in one viewer.

    Attributes
    ----------
    parameters : dict
        Localization and analysis options by their Python names (see ``analyze``).
    pixel_size_nm : float or None
    image_layer : str or None
        Name of the image layer analysed.
    n_frames : int
        Frames of that layer.
    localizations : DataFrame or None
        The localization table of the last fit.
    excluded : set of int
        Row labels of ``localizations`` the user excluded.
    result : Result or None
        The last analysis.
    """

    changed = Signal(str)

    def __init__(self) -> None:
        self.parameters: dict = {}
        self.pixel_size_nm: float | None = None
        self.image_layer: str | None = None
        self.n_frames: int = 0
        self.localizations: pd.DataFrame | None = None
        self.excluded: set[int] = set()
        self.result = None

    def update_parameters(self, **values) -> None:
        self.parameters.update(values)
        self.changed.emit("parameters")

    def set_localizations(self, table: pd.DataFrame, image_layer: str, n_frames: int) -> None:
        self.localizations = table.reset_index(drop=True)
        self.image_layer = image_layer
        self.n_frames = n_frames
        self.excluded = set()
        self.result = None
        self.changed.emit("localizations")

    def set_excluded(self, row: int, excluded: bool) -> None:
        (self.excluded.add if excluded else self.excluded.discard)(int(row))
        self.changed.emit("exclusions")

    def table_for_analysis(self) -> pd.DataFrame:
        """The localizations with excluded fits marked ``excluded`` (kept, never dropped)."""
        if self.localizations is None:
            raise InputError("no localizations yet: run the Fit widget first")
        table = self.localizations.copy()
        if self.excluded:
            rows = table.index.isin(list(self.excluded))
            table.loc[rows, "status"] = "excluded"
        return table

    def analyze(self, **overrides):
        """The kinematics of ``analyze`` on the fits, with the model's parameters and ``overrides``.

        Returns the Result and the options used. Raises InputError for missing fits or pixel
        size, or for what ``analyze`` refuses.
        """
        from ..analyze import analyze_localizations, option_names

        table = self.table_for_analysis()
        if not self.pixel_size_nm:
            raise InputError("the pixel size is unknown: set it in the Detect widget")
        known = option_names()
        options = {k: v for k, v in {**self.parameters, **overrides}.items() if k in known}
        frames = options.get("frames") or (0, self.n_frames)
        result = analyze_localizations(table, self.pixel_size_nm, np.arange(*frames),
                                       source=self.image_layer or "<layer>", **options)
        return result, options

    def set_result(self, result) -> None:
        self.result = result
        self.changed.emit("result")

    def save_parameters(self, path: str | Path) -> None:
        """Write the parameters as JSON for ``napari-mems-kin analyze --params``."""
        values = {**self.parameters}
        if self.pixel_size_nm:
            values["pixel_size_nm"] = self.pixel_size_nm
        Path(path).write_text(json.dumps(_plain(values), indent=2) + "\n")

    def load_parameters(self, path: str | Path) -> None:
        """Read parameters saved by :meth:`save_parameters` (or a ``summary.json``).

        Everything is checked as ``analyze`` checks it before anything is taken over.

        Raises
        ------
        InputError
            For an unreadable file or a value ``analyze`` would refuse.
        """
        from ..analyze import _split, read_parameter_file

        values = read_parameter_file(path)
        pixel = values.pop("pixel_size_nm", None)
        try:
            pixel = None if pixel is None else float(pixel)
        except (TypeError, ValueError):
            raise InputError(f"{path}: pixel_size_nm {pixel!r} is not a number") from None
        if pixel is not None and not pixel > 0:
            raise InputError(f"{path}: pixel_size_nm must be a positive number of nm")
        try:
            _split(dict(values))
        except (TypeError, ValueError) as error:  # InputError is a ValueError
            raise InputError(f"{path}: {error}") from None
        if pixel:
            self.pixel_size_nm = pixel
        self.parameters.update(values)
        self.changed.emit("loaded")


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def get_model(viewer) -> AnalysisModel:
    """The model of ``viewer``, made on first use."""
    model = _MODELS.get(viewer)
    if model is None:
        model = _MODELS[viewer] = AnalysisModel()
    return model
