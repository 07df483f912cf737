"""The localization table's schema: its columns, the empty table, the join of its batches, the fit key.

The localization table (one row per fit, ``localizations.csv``) is made batch by batch
(:func:`~napari_mems_kin.localization.localizer.iter_batches`) and joined where a run ends:
:func:`~napari_mems_kin.localization.localizer.localize`, the live analysis
(:class:`~napari_mems_kin.watch.LiveAnalysis`) and the Fit widget all join with
:func:`concat_localizations`, so their tables have the same columns, in the same order, with the
same dtypes, also when no frame held a fit.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

__all__ = [
    "EXTRA_COLUMNS",
    "FIT_KEY_COLUMNS",
    "LOCALIZATION_COLUMNS",
    "RESULT_LOCALIZATION_COLUMNS",
    "concat_localizations",
    "empty_localizations",
    "fit_key",
]

#: The columns of ``localizations.csv`` that exist before linking, in the contract's order.
LOCALIZATION_COLUMNS = [
    "frame",
    "x_px",
    "y_px",
    "amplitude",
    "sigma_px",
    "offset",
    "ssr",
    "rms",
    "iterations",
    "status",
    "x_nm",
    "y_nm",
    "photons",
    "background_photons",
    "precision_nm",
    "roi_x0",
    "roi_y0",
    "roi_x1",
    "roi_y1",
]
#: Further columns of ours, after the contract's.
EXTRA_COLUMNS = [
    "x_se_px",
    "y_se_px",
    "x_se_nm",
    "y_se_nm",
    "sigma_nm",
    "frame_background",
    "frame_threshold",
    "area_px",
    "flags",
]

#: localizations.csv of a result: the contract's columns with the linking's ``particle`` and
#: ``role`` before the ROI, then ours.
_ROI_AT = LOCALIZATION_COLUMNS.index("roi_x0")
RESULT_LOCALIZATION_COLUMNS = LOCALIZATION_COLUMNS[:_ROI_AT] + ["particle", "role"] + LOCALIZATION_COLUMNS[_ROI_AT:]

#: The columns that identify a fit: its frame and its ROI.
FIT_KEY_COLUMNS = ["frame", "roi_x0", "roi_y0", "roi_x1", "roi_y1"]


def empty_localizations() -> pd.DataFrame:
    """The localization table without a fit: :data:`LOCALIZATION_COLUMNS` then
    :data:`EXTRA_COLUMNS`, every column float64 but ``status`` (object)."""
    empty = pd.DataFrame({name: pd.Series(dtype=float) for name in LOCALIZATION_COLUMNS + EXTRA_COLUMNS})
    empty["status"] = empty["status"].astype(object)
    return empty


def concat_localizations(tables: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """The localization table of batches ``tables`` (as ``iter_batches`` yields them), joined in
    their order and indexed from 0: :data:`LOCALIZATION_COLUMNS` then :data:`EXTRA_COLUMNS`
    (other columns dropped); :func:`empty_localizations` without a batch."""
    if not len(tables):
        return empty_localizations()
    return pd.concat(tables, ignore_index=True)[LOCALIZATION_COLUMNS + EXTRA_COLUMNS]


def fit_key(table: pd.DataFrame) -> list[tuple[int, int, int, int, int]]:
    """Each fit's key ``(frame, roi_x0, roi_y0, roi_x1, roi_y1)`` (:data:`FIT_KEY_COLUMNS`), as
    ``excluded_fits`` names it."""
    return [tuple(int(v) for v in row) for row in table[FIT_KEY_COLUMNS].to_numpy()]
