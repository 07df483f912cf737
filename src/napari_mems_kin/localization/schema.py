"""The localization table's schema: its columns, the empty table, the join of its batches, the fit key.

The localization table (one row per fit, ``localizations.csv``) is made batch by batch
(:func:`~napari_mems_kin.localization.localizer.iter_batches`) and joined where a run ends:
:func:`~napari_mems_kin.localization.localizer.localize`, the live analysis
(:class:`~napari_mems_kin.watch.LiveAnalysis`) and the Fit widget all join with
:func:`concat_localizations`, so their tables have the same columns, in the same order, with the
same dtypes, also when no frame held a fit.

The join also pools the fits' noise scale. Each ``lsq`` (or ``wlsq``) fit's sandwich standard
error scales with the pixel variance per model count that its own residuals show
(``noise_scale``: the camera's ADU per photon, 1 for photons); a fit whose model does not hold (a
neighbour's tail in its ROI, a blend of two particles, a PSF unlike a Gaussian) shows a larger one,
although misfit of a steady scene repeats from frame to frame and adds no scatter between them.
So the standard errors are taken at the run's median noise scale, the camera's, not each fit's:
``x_se = x_se_own * sqrt(median noise_scale / noise_scale)``. On a cluster of three references
2 um across, two of them blended, this took the blended fits' SEs from 4x and 9x their scatter
to 1.2x and 1.1x (``noise_scale`` 11 and 78 against a median of 1.02).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

__all__ = [
    "EXTRA_COLUMNS",
    "FIT_KEY_COLUMNS",
    "LOCALIZATION_COLUMNS",
    "RESULT_LOCALIZATION_COLUMNS",
    "concat_localizations",
    "empty_localizations",
    "fit_key",
    "pool_noise_scale",
    "pooled_noise_scale",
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
    "noise_scale",
    "flags",
]
#: The standard-error columns that :func:`pool_noise_scale` rescales.
SE_COLUMNS = ("x_se_px", "y_se_px", "x_se_nm", "y_se_nm")
#: Fewer converged fits with a noise scale than this are not pooled (their median is no camera's).
MIN_POOLED_FITS = 5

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


def concat_localizations(tables: Sequence[pd.DataFrame], pool: bool = True) -> pd.DataFrame:
    """The localization table of batches ``tables`` (as ``iter_batches`` yields them), joined in
    their order and indexed from 0: :data:`LOCALIZATION_COLUMNS` then :data:`EXTRA_COLUMNS`
    (other columns dropped); :func:`empty_localizations` without a batch. ``pool``: the standard
    errors at the joined fits' pooled noise scale (:func:`pool_noise_scale`); without it the fits
    stay as fitted, to be joined again (pooling twice would rescale twice)."""
    if not len(tables):
        return empty_localizations()
    joined = pd.concat(tables, ignore_index=True)[LOCALIZATION_COLUMNS + EXTRA_COLUMNS]
    return pool_noise_scale(joined) if pool else joined


def pooled_noise_scale(table: pd.DataFrame) -> float:
    """The median ``noise_scale`` of ``table``'s converged fits; NaN without a ``noise_scale``
    column or with fewer than :data:`MIN_POOLED_FITS` such fits."""
    if "noise_scale" not in table.columns or not len(table):
        return float("nan")
    scale = table["noise_scale"].to_numpy(np.float64)
    usable = (table["status"] == "converged").to_numpy() & np.isfinite(scale) & (scale > 0)
    return float(np.median(scale[usable])) if usable.sum() >= MIN_POOLED_FITS else float("nan")


def pool_noise_scale(table: pd.DataFrame, pooled: float | None = None) -> pd.DataFrame:
    """``table`` with its standard errors (:data:`SE_COLUMNS`) at the median ``noise_scale`` of its
    converged fits instead of each fit's own (see the module's text); unchanged without a
    ``noise_scale`` column or with fewer than :data:`MIN_POOLED_FITS` such fits. Apply it once,
    to the fits as the fit gave them (``concat_localizations`` does). ``pooled``: the scale to
    put them at instead (:func:`pooled_noise_scale` of a larger table they belong to)."""
    pooled = pooled_noise_scale(table) if pooled is None else pooled
    if not np.isfinite(pooled) or "noise_scale" not in table.columns or not len(table):
        return table
    scale = table["noise_scale"].to_numpy(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.sqrt(pooled / scale)
    factor = np.where(np.isfinite(factor) & (factor > 0), factor, 1.0)
    out = table.copy()
    for column in SE_COLUMNS:
        if column in out.columns:
            out[column] = out[column].to_numpy(np.float64) * factor
    return out


def fit_key(table: pd.DataFrame) -> list[tuple[int, int, int, int, int]]:
    """Each fit's key ``(frame, roi_x0, roi_y0, roi_x1, roi_y1)`` (:data:`FIT_KEY_COLUMNS`), as
    ``excluded_fits`` names it."""
    return [tuple(int(v) for v in row) for row in table[FIT_KEY_COLUMNS].to_numpy()]
