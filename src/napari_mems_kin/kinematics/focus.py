"""Focus drift seen in the PSF: the fitted width of the device's particles over the frames.

The paper focuses once, by the narrowest PSF. Over a long run focus drifts, the PSF widens and
every localization gets less precise. Each frame's median fitted σ of the device's particles
(``sigma_nm``; the integrated PSF's and the MLE's own width alike) is a series whose least-squares
slope on the frame number is the trend, with a HAC standard error
(:func:`~napari_mems_kin.kinematics.hac.slope_estimate`). The PSF is said to widen when the
slope is positive at the one-sided 1 % level *and* the fitted line rises by at least
:data:`MIN_WIDENING` of its start from the first frame to the last: a statistically clear but
smaller change is reported in the numbers, not as a message. The precision lost is then the rise
of the fits' median standard error (``hypot(x_se_nm, y_se_nm)``) from the first tenth of the
frames to the last.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from .hac import slope_estimate

__all__ = ["FOCUS_LEVEL", "MIN_WIDENING", "body_localizations", "focus_message", "focus_summary", "psf_width_series"]

#: The one-sided level of the widening test.
FOCUS_LEVEL = 0.01
#: The least rise of the fitted σ over the run, as a fraction of its start, that is a message.
MIN_WIDENING = 0.02
#: The fraction of the frames at each end whose fits' SEs give the precision lost.
END_FRACTION = 0.1


def _device_and_reference(localizations: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The converged fits with a width of the device's particles (the stage's in stability
    mode; every fit without roles) and of the substrate's."""
    rows = localizations
    if "sigma_nm" not in rows:  # a table without widths: no PSF to follow
        return rows.iloc[:0].assign(sigma_nm=[], x_se_nm=[], y_se_nm=[]), rows.iloc[:0].assign(sigma_nm=[])
    if "status" in rows:
        rows = rows[rows["status"] == "converged"]
    rows = rows[np.isfinite(rows["sigma_nm"].to_numpy(np.float64))]
    if "role" not in rows:
        return rows, rows.iloc[:0]
    return rows[rows["role"].isin(["device", "stage"]).to_numpy()], rows[(rows["role"] == "reference").to_numpy()]


def body_localizations(localizations: pd.DataFrame, body: str | None) -> pd.DataFrame:
    """The fits as body ``body`` sees them: its particles the ``device``'s (the others keep the
    substrate's ``reference`` or become ``unassigned``), for its own PSF series; the fits
    themselves for None or without a ``body`` column."""
    if body is None or "body" not in localizations:
        return localizations
    role = np.where(
        localizations["body"].to_numpy() == body,
        "device",
        np.where(localizations["role"].to_numpy() == "reference", "reference", "unassigned"),
    )
    return localizations.assign(role=role)


def psf_width_series(localizations: pd.DataFrame) -> pd.DataFrame:
    """Each frame's median fitted PSF σ, of the device's particles and of the substrate's.

    Parameters
    ----------
    localizations : DataFrame
        ``frame, sigma_nm, status`` and ``role`` (``device``, ``reference`` or ``stage``; without
        roles every fit counts as the device's), and ``x_se_nm, y_se_nm``.

    Returns
    -------
    DataFrame
        One row a frame with a device fit: ``frame``, ``device_sigma_nm``, ``reference_sigma_nm``
        (NaN without one), ``device_se_nm`` (median of ``hypot(x_se_nm, y_se_nm)``),
        ``n_device``.
    """
    device, reference = _device_and_reference(localizations)
    se = np.hypot(device["x_se_nm"].to_numpy(np.float64), device["y_se_nm"].to_numpy(np.float64))
    grouped = device.assign(se=se).groupby("frame")
    out = pd.DataFrame(
        {
            "device_sigma_nm": grouped["sigma_nm"].median(),
            "device_se_nm": grouped["se"].median(),
            "n_device": grouped.size(),
        }
    )
    out["reference_sigma_nm"] = reference.groupby("frame")["sigma_nm"].median().reindex(out.index)
    out = out.reset_index()
    return out[["frame", "device_sigma_nm", "reference_sigma_nm", "device_se_nm", "n_device"]]


def focus_summary(localizations: pd.DataFrame) -> dict:
    """The summary's focus numbers (see the module).

    Returns
    -------
    dict
        ``psf_sigma_nm`` (the median of the device's fits), ``psf_sigma_reference_nm``,
        ``psf_sigma_trend_nm_per_frame`` and its ``_se_``, ``psf_sigma_trend_p_value`` (one-sided,
        for a widening), ``psf_sigma_start_nm``, ``psf_sigma_end_nm`` (the line at the first and
        last frame), ``psf_widening`` (their ratio less 1), ``fit_se_start_nm``,
        ``fit_se_end_nm`` (the fits' median SE in the first and last tenth of the frames),
        ``psf_widens`` (the test and the least widening both passed). NaN (and False) with
        fewer than 3 frames.
    """
    device, reference = _device_and_reference(localizations)
    series = psf_width_series(localizations)
    nan = math.nan
    out = {
        "psf_sigma_nm": float(device["sigma_nm"].median()) if len(device) else nan,
        "psf_sigma_reference_nm": float(reference["sigma_nm"].median()) if len(reference) else nan,
        "psf_sigma_trend_nm_per_frame": nan,
        "psf_sigma_trend_se_nm_per_frame": nan,
        "psf_sigma_trend_p_value": nan,
        "psf_sigma_start_nm": nan,
        "psf_sigma_end_nm": nan,
        "psf_widening": nan,
        "fit_se_start_nm": nan,
        "fit_se_end_nm": nan,
        "psf_widens": False,
    }
    frames = series["frame"].to_numpy(np.float64)
    widths = series["device_sigma_nm"].to_numpy(np.float64)
    trend = slope_estimate(frames, widths)
    if not np.isfinite(trend.se) or trend.se <= 0:
        return out
    start = float(np.mean(widths) + trend.value * (frames[0] - frames.mean()))
    end = start + trend.value * (frames[-1] - frames[0])
    p_value = float(stats.t.sf(trend.value / trend.se, max(trend.dof, 1.0)))
    edge = max(1, int(round(END_FRACTION * len(series))))
    widening = end / start - 1 if start > 0 else nan
    out.update(
        psf_sigma_trend_nm_per_frame=trend.value,
        psf_sigma_trend_se_nm_per_frame=trend.se,
        psf_sigma_trend_p_value=p_value,
        psf_sigma_start_nm=start,
        psf_sigma_end_nm=end,
        psf_widening=widening,
        fit_se_start_nm=float(series["device_se_nm"].iloc[:edge].median()),
        fit_se_end_nm=float(series["device_se_nm"].iloc[-edge:].median()),
        psf_widens=bool(p_value < FOCUS_LEVEL and widening >= MIN_WIDENING),
    )
    return out


def focus_message(summary: dict) -> str:
    """What the summary says when the PSF widens (``summary["psf_widens"]``)."""
    start, end = summary["fit_se_start_nm"], summary["fit_se_end_nm"]
    lost = f"{100 * (end / start - 1):.0f} %" if start > 0 and np.isfinite(end) else "an unknown amount"
    p_value = summary["psf_sigma_trend_p_value"]
    p_text = "p < 1e-10" if p_value < 1e-10 else f"p = {p_value:.1g}"
    return (
        f"focus drifts: the PSF widens from {summary['psf_sigma_start_nm']:.0f} to {summary['psf_sigma_end_nm']:.0f} "
        f"nm sigma over the frames ({summary['psf_sigma_trend_nm_per_frame']:.3g} ± "
        f"{summary['psf_sigma_trend_se_nm_per_frame']:.2g} nm a frame, {p_text}), "
        f"and the fits' median standard error rose from {start:.2g} to {end:.2g} nm ({lost}) from the first "
        "tenth of the frames to the last; refocus (or use a focus lock), or analyze the frames before it "
        "({frames})"
    )
