"""The analysis state one viewer's widgets share: parameters, localizations, result.

Widgets observe ``changed`` (emitted with the part that changed: ``"parameters"``,
``"loaded"`` (parameters read from a file), ``"localizations"``, ``"exclusions"`` or
``"result"``). A result stays until the next analysis replaces it; after a refit or a change of
parameters it is :attr:`AnalysisModel.stale` (shown so, never exported as if current). The
parameters are one :class:`~napari_mems_kin.config.parameters.Parameters`, the same object
``napari-mems-kin analyze --params`` reads, so a saved file re-runs the session headless; the
fits excluded in the inspector are its ``excluded_fits``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import weakref
from pathlib import Path

import numpy as np
import pandas as pd
from psygnal import Signal

from ..config.parameters import Parameters, read_parameter_file
from ..errors import InputError
from ..io.transactions import atomic_write_text

# the analysis (pipeline, localize) is imported where it is used: opening a dock stays quick

_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _file_sha256(path: str) -> str:
    """The file's SHA-256, hashed once for each size and modification time (every Analyze and
    exclusion records it; a 0.7 GB stack takes seconds to hash)."""
    stat = Path(path).stat()
    return _sha256_of(str(path), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=8)
def _sha256_of(path: str, size: int, mtime_ns: int) -> str:
    from ..io.files import file_sha256

    return file_sha256(path)


class _Inputs(tuple):
    """(fits, parameters) an analysis was made from, with its number (``stamp``)."""

    def __new__(cls, values, stamp: int):
        self = super().__new__(cls, values)
        self.stamp = stamp
        return self


class AnalysisModel:
    """Shared state of the measurement in one viewer.

    Attributes
    ----------
    parameters : Parameters
        Every parameter of the measurement (replaced, never mutated).
    image_layer : str or None
        Name of the image layer analysed.
    n_frames : int
        Frames of that layer.
    localizations : DataFrame or None
        The localization table of the last fit.
    result : Result or None
        The last analysis (see :attr:`stale`).
    selected_body : str or None
        The body the plots and the Trajectory summary follow (:attr:`view`); None: the device.
    """

    changed = Signal(str)

    def __init__(self) -> None:
        self.parameters = Parameters()
        self.image_layer: str | None = None
        self.n_frames: int = 0
        self.localizations: pd.DataFrame | None = None
        self.frame_shape_px: tuple[int, int] | None = None  # (Y, X) of the fits' frames
        self.result = None
        self.provisional = False  # the result is a live acquisition's so far, not its final analysis
        self._result_inputs: tuple = (None, None)  # the fits and parameters the result was made from
        self.announced: frozenset = frozenset()  # the messages of the last analysis, shown as notifications
        self.table = None  # the LocalizationTable the fits came from (a ThunderSTORM or Picasso file), if any
        self.source_path: str | None = None  # the file the fitted image was opened from, if any
        self._stamp = 0  # analyses asked for, numbered
        self._shown_stamp = 0  # the number of the one shown
        self.selected_body: str | None = None  # the body the plots and the summary follow (None: the device)

    @property
    def pixel_size_nm(self) -> float | None:
        return self.parameters.pixel_size_nm

    def update_parameters(self, **changes) -> None:
        """Replace some parameters (checked; an InputError leaves the model as it was)."""
        self.parameters = dataclasses.replace(self.parameters, **changes)
        self.changed.emit("parameters")

    def set_localizations(
        self,
        table: pd.DataFrame,
        image_layer: str,
        n_frames: int,
        source_table=None,
        source_path=None,
        frame_shape_px: tuple[int, int] | None = None,
    ) -> None:
        """The fits to analyse: of ``image_layer`` (or the Points layer of ``source_table``, a
        :class:`~napari_mems_kin.io.tables.LocalizationTable`), which has ``n_frames`` frames of
        ``frame_shape_px`` ``(Y, X)`` (a grid calibration is checked against it); ``source_path``,
        the file the image was opened from (the summary's input and its SHA-256)."""
        self.frame_shape_px = tuple(frame_shape_px) if frame_shape_px is not None else None
        self.localizations = table.reset_index(drop=True)
        self.image_layer = image_layer
        self.source_path = str(source_path) if source_path else None
        self.n_frames = n_frames
        self.table = source_table
        self.changed.emit("localizations")

    def use_table(self, layer) -> bool:
        """Take a localization table's Points layer (as our reader opens a ThunderSTORM CSV or a
        Picasso HDF5) as the fits, with its pixel size; False if the layer holds none."""
        source = (getattr(layer, "metadata", None) or {}).get("localization_table")
        if source is None:
            return False
        if source.pixel_size_nm is not None and source.pixel_size_nm != self.parameters.pixel_size_nm:
            self.update_parameters(pixel_size_nm=source.pixel_size_nm)
        self.set_localizations(source.table, layer.name, source.n_frames, source)
        return True

    @property
    def excluded(self) -> set[int]:
        """Row labels of ``localizations`` whose fit is among the excluded fits."""
        if self.localizations is None or not self.parameters.excluded_fits:
            return set()
        from ..localization.schema import fit_key

        wanted = set(self.parameters.excluded_fits)
        return {label for label, key in zip(self.localizations.index, fit_key(self.localizations)) if key in wanted}

    def set_excluded(self, row: int, excluded: bool) -> None:
        """Exclude the fit in row ``row`` of ``localizations`` (or include it again)."""
        from ..localization.schema import fit_key

        key = fit_key(self.localizations.loc[[row]])[0]
        keys = set(self.parameters.excluded_fits)
        (keys.add if excluded else keys.discard)(key)
        self.parameters = dataclasses.replace(self.parameters, excluded_fits=tuple(keys))
        self.changed.emit("exclusions")

    def analysis(self, **overrides):
        """The analysis of the fits with the model's parameters and ``overrides``, as a job: checked
        here (on the main thread), run by calling the returned function (in a worker: it reads only
        what it was given, never the model).

        Returns
        -------
        callable() -> Result
            Its result goes to :meth:`set_result` with ``inputs=job.inputs`` (the fits and the
            model's parameters it was made from, so that a refit while it ran leaves it stale, and
            its number, so that an older analysis finishing later is not shown over it).

        Raises
        ------
        InputError
            For missing fits or pixel size, or for a table's pixel size changed.
        """
        from ..localization.localizer import frame_range

        if self.localizations is None:
            raise InputError("no fits yet: press Fit first")
        params = dataclasses.replace(self.parameters, **overrides)
        if params.pixel_size_nm is None:
            raise InputError("the pixel size is unknown: enter it under Calibration")
        fits, table, source = self.localizations, self.table, self.source_path or self.image_layer or "<layer>"
        path = self.source_path
        frame_index = np.asarray(frame_range(self.n_frames, params.frames))
        frame_shape = self.frame_shape_px
        if table is not None and params.pixel_size_nm != table.pixel_size_nm:
            raise InputError(
                f"these fits are a table's, whose positions are in nm at its pixel size, "
                f"{table.pixel_size_nm:g} nm "
                f"(from {table.provenance.get('pixel_size_source', 'its file')}); "
                f"set the pixel size back to {table.pixel_size_nm:g} under Calibration, or analyse "
                "the table on the command line with --pixel-size NM"
            )

        def run():
            from ..pipeline import analyze_localization_table, analyze_localizations

            if table is not None:  # a ThunderSTORM or Picasso table: its provenance in the summary
                return analyze_localization_table(dataclasses.replace(table, table=fits), params)
            sha256 = _file_sha256(path) if path and Path(path).is_file() else ""
            return analyze_localizations(
                fits, params, frame_index, source=source, source_sha256=sha256, frame_shape_px=frame_shape
            )

        self._stamp += 1
        run.inputs = _Inputs((fits, self.parameters), self._stamp)
        return run

    def set_result(self, result, inputs: tuple | None = None, provisional: bool = False) -> None:
        """The analysis of the fits and parameters ``inputs`` (an :meth:`analysis`'s ``inputs``;
        default: the current ones). An analysis asked for before the one shown (as :meth:`analysis`
        numbers them) is not shown over it. A ``provisional`` result (live mode's, of the frames so
        far) is shown but never exported (:meth:`current_result`)."""
        stamp = getattr(inputs, "stamp", None)
        if stamp is not None:
            if stamp < self._shown_stamp:
                return
            self._shown_stamp = stamp
        self.result = result
        self.provisional = provisional
        self._result_inputs = inputs if inputs is not None else (self.localizations, self.parameters)
        bodies = (result.summary.get("bodies") or {}) if result is not None else {}
        if self.selected_body not in bodies:
            self.selected_body = None
        self.changed.emit("result")

    def select_body(self, name: str | None) -> None:
        """Follow body ``name`` in the plots and the summary (None: the top-level one)."""
        if name != self.selected_body:
            self.selected_body = name
            self.changed.emit("body")

    @property
    def view(self):
        """The result as the selected body sees it (:func:`~napari_mems_kin.results.result.body_view`)."""
        from ..results.result import body_view

        if self.result is None:
            return None
        try:
            return body_view(self.result, self.selected_body)
        except KeyError:
            return self.result

    @property
    def stale(self) -> bool:
        """Whether the fits or the parameters changed since the result was analysed."""
        if self.result is None:
            return False
        fits, parameters = self._result_inputs
        return fits is not self.localizations or parameters != self.parameters

    @property
    def result_fits(self):
        """The fits the result was analysed from (None without a result)."""
        return self._result_inputs[0]

    def current_result(self):
        """The result, if it is of the current fits and parameters; else an InputError saying what to do."""
        if self.result is None:
            raise InputError("nothing to export yet: press Analyze first")
        if self.provisional:
            raise InputError(
                "this result is provisional, of the frames read while following an acquisition: export "
                "the final analysis once following stops (Stop), or press Analyze for one of these fits"
            )
        if self.stale:
            raise InputError("the fits or parameters changed since the last analysis: press Analyze first")
        return self.result

    def save_parameters(self, path: str | Path) -> None:
        """Write every parameter as JSON for ``napari-mems-kin analyze --params`` (atomically)."""
        atomic_write_text(path, json.dumps(self.parameters.to_dict(), indent=2) + "\n")

    def load_parameters(self, path: str | Path) -> None:
        """Read parameters saved by :meth:`save_parameters` (or a ``summary.json``).

        As ``--params`` does, the file's values replace the defaults; a file without a pixel
        size keeps the one in use. Everything is checked before anything is taken over.

        Raises
        ------
        InputError
            For an unreadable file, an unknown key, or a value of the wrong type or range.
        """
        values = read_parameter_file(path)
        if values.get("pixel_size_nm") is None:
            values["pixel_size_nm"] = self.parameters.pixel_size_nm
        self.parameters = Parameters.from_mapping(values, where=str(path))
        self.changed.emit("loaded")


def get_model(viewer) -> AnalysisModel:
    """The model of ``viewer``, made on first use."""
    model = _MODELS.get(viewer)
    if model is None:
        model = _MODELS[viewer] = AnalysisModel()
    return model
