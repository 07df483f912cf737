"""Steps 1–3 on every frame of a stack: the localization table.

Frames are read one at a time (from a memory map where the file allows), converted to float64
photons (``(ADU - offset) / gain``), detected (Step 1) and seeded by eq. (4) (Step 2) in a pool of
``numba.get_num_threads()`` threads, frame by frame in order, and fitted in batches of many frames
(Step 3). Fits that go wrong are kept and flagged, never dropped.
"""

from __future__ import annotations

import itertools
import math
import mmap
import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import wait as wait_for
from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd
from scipy.special import erf

from .. import interrupt
from ..config.parameters import LOCALIZE_GROUPS, Parameters
from ..errors import InputError
from .detection import Workspace, clear_used, detect_frame, local_arguments, local_regions, native_frame
from .fit import STATUS_NAMES, fit_ragged, model_image, standard_errors
from .precision import unchecked_precision
from .schema import concat_localizations
from .seed import eq4

__all__ = [
    "DetectionThreads",
    "as_frames",
    "at_pixel_size",
    "fit_images",
    "frame_range",
    "frames_per_batch",
    "iter_batches",
    "localize",
    "localize_parameters",
    "localize_stack",
]


_CHANNELS = {"red": 0, "green": 1, "blue": 2}


def as_frames(stack: np.ndarray, channel: str = "auto") -> np.ndarray:
    """A view of ``stack`` as (T, Y, X) grey frames, choosing the channel of RGB data.

    Parameters
    ----------
    stack : ndarray
        ``(Y, X)``, ``(T, Y, X)``, ``(Y, X, 3)`` or ``(T, Y, X, 3|4)``; not copied.
    channel : {"auto", "gray", "red", "green", "blue"}
        ``auto`` takes green from RGB stacks (the paper's choice) and the data itself otherwise.

    Raises
    ------
    InputError
        For 1-D or more than 4-D arrays, or a colour channel asked of grey data.
    """
    array = stack
    if array.ndim < 2 or array.ndim > 4:
        raise InputError(
            f"the image has {array.ndim} dimension(s) {tuple(array.shape)}; give a frame (Y, X), a stack "
            "(T, Y, X) or an RGB stack (T, Y, X, 3)"
        )
    rgb = array.ndim == 4 or (array.ndim == 3 and array.shape[-1] in (3, 4) and channel not in ("gray",))
    if array.ndim == 4 and array.shape[-1] not in (3, 4):
        raise InputError(f"a 4-D image must be RGB (T, Y, X, 3); this one is {tuple(array.shape)}")
    if rgb:
        if channel == "gray":
            raise InputError("this stack is RGB; choose {channel} red, green or blue (auto takes green)")
        index = _CHANNELS["green" if channel == "auto" else channel]
        array = array[..., index]
    elif channel in _CHANNELS:
        raise InputError(f"{{channel}} {channel}: the stack is not RGB; use {{channel}} auto or gray")
    if array.ndim == 2:
        array = array[None]
    return array


def _saturation_level(dtype: np.dtype, explicit: float | None) -> float:
    if explicit is not None:
        return float(explicit)
    if np.issubdtype(dtype, np.integer):
        return float(np.iinfo(dtype).max)
    return math.inf


@numba.njit(nogil=True, cache=True)
def _full_scale(value):
    """Whether ``value`` is a camera's full scale, 2^bits - 1 for 8 to 16 bits."""
    return value >= 255 and value <= 65535 and ((int(value) + 1) & int(value)) == 0


@numba.njit(nogil=True, cache=True)
def _cut_rois(
    raw,
    offset,
    gain,
    rois,
    backgrounds,
    thresholds,
    saturation,
    integer,
    frame_peak,
    pixel_offsets,
    pixels,
    initial,
    saturated,
    nonfinite,
):
    """Cut each ROI out of a raw frame as float64 ``(raw - offset) / gain`` (non-finite pixels
    replaced by the background), seed it by eq. (4) with its own ``backgrounds[r]`` and
    ``thresholds[r]``, and note saturation and non-finite pixels.

    A ROI is saturated if a pixel reaches ``saturation`` or, for integer data, if two or more
    pixels sit on a flat top at a full scale 2^bits - 1 (8 to 16 bits) that is also the frame's
    maximum ``frame_peak`` (raw units): this catches 12- or 14-bit cameras stored in uint16,
    whose clipping level is not the type's, without flagging a dim spot whose peak is 255.
    """
    for r in range(rois.shape[0]):
        x0, y0, x1, y1 = rois[r, 0], rois[r, 1], rois[r, 2], rois[r, 3]
        w = x1 - x0
        at = pixel_offsets[r]
        raw_peak = raw[y0, x0]
        raw_peak_count = 0
        hit = False
        bad = False
        background = backgrounds[r]
        for y in range(y0, y1):
            for x in range(x0, x1):
                value = raw[y, x]
                converted = (value - offset) / gain
                if not np.isfinite(converted):
                    bad = True
                    converted = background
                elif value >= saturation:
                    hit = True
                if integer:
                    if value > raw_peak:
                        raw_peak = value
                        raw_peak_count = 1
                    elif value == raw_peak:
                        raw_peak_count += 1
                pixels[at] = converted
                at += 1
        if integer and raw_peak_count >= 2 and raw_peak >= frame_peak and _full_scale(raw_peak):
            hit = True
        eq4(pixels[pixel_offsets[r] : at], y1 - y0, w, background, thresholds[r], initial[r])
        saturated[r] = hit
        nonfinite[r] = bad


def frame_range(n_frames: int, frames: tuple[int, int | None] | None) -> range:
    """The frames ``frames = (first, last)`` selects (Python-style, negative from the end; None: all).

    Raises
    ------
    InputError
        If the range is empty or outside the stack's ``n_frames`` frames.
    """
    if frames is None:
        return range(n_frames)
    first, last = frames
    first = n_frames + first if first < 0 else first
    last = n_frames if last is None else (n_frames + last if last < 0 else last)
    if not (0 <= first < last <= n_frames):
        raise InputError(
            f"{{frames}} {frames[0]}:{frames[1]} is outside the stack's {n_frames} frames; "
            f"give FIRST:LAST with 0 <= FIRST < LAST <= {n_frames}"
        )
    return range(first, last)


@dataclass
class _Batch:
    """ROIs gathered from several frames, waiting to be fitted; one array of each per frame."""

    pixels: list
    rows: list  # (n, 13) per frame: frame, x0, y0, x1, y1, area, touches_edge, saturated, nonfinite, b, t,
    # box width, box height
    initial: list

    @classmethod
    def empty(cls) -> _Batch:
        return cls([], [], [])


def _add(batch: _Batch, cut) -> None:
    if cut is not None:
        pixels, initial, rows = cut
        batch.pixels.append(pixels)
        batch.initial.append(initial)
        batch.rows.append(rows)


def _cut(frame_index: int, raw: np.ndarray, params: Parameters, saturation: float, workspace: Workspace | None = None):
    """Steps 1 and 2 on one frame: its ROIs' pixels, seeds and rows (see :class:`_Batch`), or
    None without a ROI. Runs in any thread (the kernels release the GIL)."""
    raw = native_frame(raw)
    found = detect_frame(raw, params, workspace)
    n = found.n_rois
    if not n:
        return None
    rois = found.rois
    sizes = (rois[:, 2] - rois[:, 0]) * (rois[:, 3] - rois[:, 1])
    pixel_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    pixels = np.empty(pixel_offsets[-1])
    initial = np.empty((n, 5))
    saturated = np.empty(n, bool)
    nonfinite = np.empty(n, bool)
    offset, gain = params.offset_adu, params.gain_adu_per_photon
    frame_peak_adu = found.maximum * gain + offset - 0.5  # back to raw units, with room for rounding
    _cut_rois(
        raw,
        offset,
        gain,
        rois,
        found.roi_background,
        found.roi_threshold,
        float(saturation),
        np.issubdtype(raw.dtype, np.integer),
        frame_peak_adu,
        pixel_offsets,
        pixels,
        initial,
        saturated,
        nonfinite,
    )
    rows = np.empty((n, 13))
    rows[:, 0] = frame_index
    rows[:, 1:5] = rois
    rows[:, 5] = found.areas
    rows[:, 6] = found.touches_edge
    rows[:, 7] = saturated
    rows[:, 8] = nonfinite
    rows[:, 9] = found.roi_background
    rows[:, 10] = found.roi_threshold
    rows[:, 11] = found.boxes[:, 2] - found.boxes[:, 0]  # the component's box, before the margin
    rows[:, 12] = found.boxes[:, 3] - found.boxes[:, 1]
    return pixels, initial, rows


@numba.njit(nogil=True, cache=True)
def _cut_frames(
    raws,
    first_index,
    offset,
    gain,
    tile,
    finite,
    z,
    k,
    min_area,
    eight,
    margin_px,
    exclude_edge,
    saturation,
    integer,
    score,
    components,
    claimed,
    stack,
    first,
    last,
):
    """:func:`_cut` of each frame of ``raws`` (T, Y, X), numbered from ``first_index``, with the local
    threshold, in one compiled call: no Python between frames (a 12 x 12 px frame took ~0.1 ms of
    it). Returns the ROIs' pixels, seeds and rows (:class:`_Batch`'s) of all the frames, in order.

    ``score`` ... ``last``: a :class:`~napari_mems_kin.localization.detection.Workspace`'s maps,
    taken; each frame's marks are cleared after it (:func:`clear_used`), so they are all zeros,
    and the spans empty, on return.
    """
    n_frames, height, width = raws.shape
    pixels = np.empty(4096)
    initial = np.empty((64, 5))
    rows = np.empty((64, 13))
    n_pixels = n_rois = 0
    for f in range(n_frames):
        raw = raws[f]
        regions, any_finite, candidates, found = local_regions(
            raw,
            offset,
            gain,
            tile,
            finite,
            z,
            k,
            min_area,
            eight,
            margin_px,
            exclude_edge,
            score,
            components,
            claimed,
            stack,
            first,
            last,
        )
        rois, boxes, areas, touches, _, roi_background, roi_threshold, levels = regions
        n = rois.shape[0]
        if n:
            pixel_offsets = np.empty(n + 1, np.int64)
            pixel_offsets[0] = n_pixels
            for r in range(n):
                pixel_offsets[r + 1] = pixel_offsets[r] + (rois[r, 2] - rois[r, 0]) * (rois[r, 3] - rois[r, 1])
            if pixel_offsets[n] > pixels.size:
                grown = np.empty(max(2 * pixels.size, pixel_offsets[n]))
                grown[:n_pixels] = pixels[:n_pixels]
                pixels = grown
            if n_rois + n > rows.shape[0]:
                size = max(2 * rows.shape[0], n_rois + n)
                grown_initial, grown_rows = np.empty((size, 5)), np.empty((size, 13))
                grown_initial[:n_rois], grown_rows[:n_rois] = initial[:n_rois], rows[:n_rois]
                initial, rows = grown_initial, grown_rows
            maximum = levels[2] if any_finite else np.nan
            saturated, nonfinite = np.empty(n, np.bool_), np.empty(n, np.bool_)
            _cut_rois(
                raw,
                offset,
                gain,
                rois,
                roi_background,
                roi_threshold,
                saturation,
                integer,
                maximum * gain + offset - 0.5,  # back to raw units, with room for rounding
                pixel_offsets,
                pixels,
                initial[n_rois : n_rois + n],
                saturated,
                nonfinite,
            )
            for r in range(n):
                row = rows[n_rois + r]
                row[0] = first_index + f
                row[1], row[2], row[3], row[4] = rois[r, 0], rois[r, 1], rois[r, 2], rois[r, 3]
                row[5], row[6], row[7], row[8] = areas[r], touches[r], saturated[r], nonfinite[r]
                row[9], row[10] = roi_background[r], roi_threshold[r]
                row[11], row[12] = boxes[r, 2] - boxes[r, 0], boxes[r, 3] - boxes[r, 1]
            n_pixels, n_rois = pixel_offsets[n], n_rois + n
        clear_used(components, candidates, claimed, found, score, first, last)
        first[:] = width
        last[:] = -1
    return pixels[:n_pixels], initial[:n_rois], rows[:n_rois]


def _compiled_cuts(params: Parameters) -> bool:
    """Whether :func:`_cut_frames` takes these settings (the local threshold, the default)."""
    return params.threshold == "local" and params.absolute_threshold is None


def _cut_block(first_index: int, raws: np.ndarray, params: Parameters, saturation: float, workspace: Workspace):
    """:func:`_cut_frames` of the frames ``raws`` (T, Y, X): one :func:`_cut`-like cut for them all,
    or None without a ROI. Runs in any thread."""
    raws = native_frame(raws)
    maps = workspace.take(tuple(raws.shape[1:]))
    integer = np.issubdtype(raws.dtype, np.integer)
    pixels, initial, rows = _cut_frames(
        raws, first_index, *local_arguments(raws, params), float(saturation), integer, *maps
    )
    workspace.done = True  # (all its marks cleared)
    return (pixels, initial, rows) if len(rows) else None


def _fit_gathered(batch: _Batch, params: Parameters) -> pd.DataFrame:
    rows = np.concatenate(batch.rows)
    heights = (rows[:, 4] - rows[:, 2]).astype(np.int64)
    widths = (rows[:, 3] - rows[:, 1]).astype(np.int64)
    sizes = heights * widths
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    data = np.concatenate(batch.pixels) if batch.pixels else np.zeros(0)
    result = fit_ragged(
        data,
        offsets,
        heights,
        widths,
        np.concatenate(batch.initial),
        params.estimator,
        params.psf,
        params.xtol,
        params.ftol,
        params.max_iterations,
    )
    estimates = result["params"]
    se = standard_errors(result["covariance"])
    amplitude, sigma, x_local, y_local, offset = estimates.T
    noise_scale = _noise_scale(result, heights, widths, params.estimator)
    x_px, y_px = x_local + rows[:, 1], y_local + rows[:, 2]  # ROI-local to frame pixels
    ssr = result["ssr"]
    a = np.nan if params.pixel_size_nm is None else float(params.pixel_size_nm)
    photons = 2 * np.pi * amplitude * sigma**2
    precision = _precision_nm(sigma, photons, offset, a, params)
    table = pd.DataFrame(
        {
            "frame": rows[:, 0].astype(np.int64),
            "x_px": x_px,
            "y_px": y_px,
            "amplitude": amplitude,
            "sigma_px": sigma,
            "offset": offset,
            "ssr": ssr,
            "rms": np.sqrt(np.clip(ssr, 0.0, None) / sizes),  # an exact fit's SSR can round below 0
            "iterations": result["iterations"],
            "status": STATUS_NAMES[result["status"]],
            "x_nm": x_px * a,
            "y_nm": y_px * a,
            "photons": photons,
            "background_photons": offset,
            "precision_nm": precision,
            "roi_x0": rows[:, 1].astype(np.int64),
            "roi_y0": rows[:, 2].astype(np.int64),
            "roi_x1": rows[:, 3].astype(np.int64),
            "roi_y1": rows[:, 4].astype(np.int64),
            "x_se_px": se[:, 2],
            "y_se_px": se[:, 3],
            "x_se_nm": se[:, 2] * a,
            "y_se_nm": se[:, 3] * a,
            "sigma_nm": sigma * a,
            "frame_background": rows[:, 9],
            "frame_threshold": rows[:, 10],
            "area_px": rows[:, 5].astype(np.int64),
            "noise_scale": noise_scale,
        }
    )
    table["_edge"] = rows[:, 6].astype(bool)
    table["_saturated"] = rows[:, 7].astype(bool)
    table["_nonfinite"] = rows[:, 8].astype(bool)
    table["_box_width"] = rows[:, 11].astype(np.int64)
    table["_box_height"] = rows[:, 12].astype(np.int64)
    return table


def _precision_nm(sigma_px, photons, background, pixel_size_nm: float, params: Parameters) -> np.ndarray:
    """Eq. (1) of each fit, nm; NaN without photons (an uncalibrated camera: in ADU it would be
    wrong by the gain) or without a pixel size."""
    sigma_px = np.asarray(sigma_px, np.float64)
    if not (np.isfinite(pixel_size_nm) and params.calibrated and len(sigma_px)):
        return np.full(len(sigma_px), np.nan)
    photons = np.asarray(photons, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return unchecked_precision(  # NaN marks the fits without photons
            np.abs(sigma_px) * pixel_size_nm,
            pixel_size_nm,
            np.where(photons > 0, photons, np.nan),
            np.clip(np.asarray(background, np.float64), 0, None),
            estimator="mle" if params.estimator == "mle" else "lsq",
        )


def at_pixel_size(table: pd.DataFrame, params: Parameters) -> pd.DataFrame:
    """Our localization table with its nm columns (``x_nm, y_nm, x_se_nm, y_se_nm, sigma_nm,
    precision_nm``) at ``params.pixel_size_nm``, from its pixel columns: the fits as they would
    have been made at that pixel size (a pixel size entered, or a grid calibration taken, after
    Fit). A fit whose eq. (1) was unknown (no camera gain then) keeps it unknown. Another tool's
    table (without ``ssr`` and ``noise_scale``) has its own nm columns rescaled, not recomputed.
    The table itself when it is at that pixel size already, or has no pixel columns.
    """
    a = params.pixel_size_nm
    if a is None or table.empty or not {"sigma_px", "x_se_px", "photons"} <= set(table.columns):
        return table
    x_px, x_nm = table["x_px"].to_numpy(np.float64), table["x_nm"].to_numpy(np.float64)
    usable = np.isfinite(x_px) & np.isfinite(x_nm) & (np.abs(x_px) > 1e-9)
    if usable.any() and abs(float(np.median(x_nm[usable] / x_px[usable])) / a - 1) < 1e-12:
        return table
    out = table.copy()
    if not {"ssr", "noise_scale"} <= set(table.columns):  # another tool's table: its own numbers, rescaled
        ratio = a / float(np.median(x_nm[usable] / x_px[usable])) if usable.any() else np.nan
        for column in ("x_nm", "y_nm", "x_se_nm", "y_se_nm", "sigma_nm", "precision_nm"):
            if column in out:
                out[column] = out[column].to_numpy(np.float64) * ratio
        return out
    for column in ("x", "y"):
        out[f"{column}_nm"] = out[f"{column}_px"].to_numpy(np.float64) * a
        out[f"{column}_se_nm"] = out[f"{column}_se_px"].to_numpy(np.float64) * a
    out["sigma_nm"] = out["sigma_px"].to_numpy(np.float64) * a
    precision = _precision_nm(out["sigma_px"], out["photons"], out["background_photons"], float(a), params)
    # a fit made without the camera's gain has ADU, not photons: its eq. (1) stays unknown
    out["precision_nm"] = np.where(np.isfinite(out["precision_nm"].to_numpy(np.float64)), precision, np.nan)
    return out


def _noise_scale(result: dict, heights: np.ndarray, widths: np.ndarray, estimator: str) -> np.ndarray:
    """Each fit's pixel variance per model count, as its standard errors assumed it (n,): for
    ``lsq`` the sandwich's ``c = SSR / sum(mu) * n / (n - 5)`` (the ADU per photon of the camera
    where the model holds), for ``wlsq`` its ``chi2 / (n - 5)``; NaN for ``mle`` (the Cramér–Rao
    bound assumes photons) and where undefined.

    ``sum(mu)`` is the model's sum over the ROI, the Gaussian's integral over the ROI's extent
    plus the offset's: exact for ``psf="integrated"`` and within 1e-6 of the sampled Gaussian's
    pixel sum for sigma above 0.7 px.
    """
    n_pixels = (heights * widths).astype(np.float64)
    dof = n_pixels - 5
    if estimator == "wlsq":
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(dof > 0, result["objective"] / dof, np.nan)
    if estimator != "lsq":
        return np.full(len(heights), np.nan)
    amplitude, sigma, x_local, y_local, offset = result["params"].T
    sigma = np.abs(sigma)
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.sqrt(2.0) * sigma

        def extent(size, centre):
            return np.sqrt(np.pi / 2) * sigma * (erf((size - 0.5 - centre) / spread) - erf((-0.5 - centre) / spread))

        total = amplitude * extent(widths, x_local) * extent(heights, y_local) + offset * n_pixels
        scale = result["ssr"] / total * n_pixels / dof
    return np.where((dof > 0) & (total > 0) & np.isfinite(scale), scale, np.nan)


def _flag(table: pd.DataFrame, params: Parameters) -> pd.DataFrame:
    """Turn ``converged`` into ``flagged:<reasons>`` for fits that cannot be trusted.

    Every fit's reasons, whatever its status, also go into the ``flags`` column.
    """
    if table.empty:
        return table
    frame = table["frame"].to_numpy()
    column = {name: table[name].to_numpy() for name in table.columns}
    median_sigma, count = _frame_medians(frame, column["sigma_px"].astype(np.float64))
    area = column["area_px"].astype(np.float64)
    median_area, _ = _frame_medians(frame, area)
    edge = column["_edge"].astype(bool)
    x, y = column["x_px"], column["y_px"]
    with np.errstate(invalid="ignore", divide="ignore"):
        reasons = {
            "nonfinite": column["_nonfinite"].astype(bool),
            "saturated": column["_saturated"].astype(bool),
            "edge": edge,
            # two PSFs in one component: much larger than the frame's others, or an elongated box
            # (a single PSF's box is round; boxes under 5 px are too coarse to tell)
            "merged": ((count >= 3) & (area > params.merged_area_factor * median_area))
            | (_elongated(column["_box_width"], column["_box_height"]) & ~edge),
            "outside_roi": ~(
                (x >= column["roi_x0"] - 0.5)
                & (x <= column["roi_x1"] - 0.5)
                & (y >= column["roi_y0"] - 0.5)
                & (y <= column["roi_y1"] - 0.5)
            ),
            "amplitude": ~(column["amplitude"] > 0),
            "sigma": (count >= 3) & (np.abs(column["sigma_px"] / median_sigma - 1) > params.sigma_tolerance),
        }
    # each row's reasons as bits, and the few combinations that occur named once
    codes = np.zeros(len(table), np.int64)
    for bit, hit in enumerate(reasons.values()):
        codes |= np.asarray(hit, bool).astype(np.int64) << bit
    present = np.unique(codes)
    names = np.empty(present.size, object)
    for i, code in enumerate(present):
        names[i] = ",".join(name for bit, name in enumerate(reasons) if code >> bit & 1)
    labels = names[np.searchsorted(present, codes)]
    table["flags"] = pd.Series(labels, index=table.index, dtype=object)
    status = column["status"]
    flagged = (status == "converged") & (codes != 0)
    if flagged.any():
        renamed = status.astype(object)
        renamed[flagged] = "flagged:" + labels[flagged]
        table["status"] = pd.Series(renamed, index=table.index, dtype=table["status"].dtype)
    return table.drop(columns=["_edge", "_saturated", "_nonfinite", "_box_width", "_box_height"])


def _frame_medians(frame: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's frame median of ``values`` (NaN left out; NaN if all are) and its frame's row
    count, both (n,): ``groupby("frame").transform("median")`` and ``("size")``, without pandas'
    per-group cost (a batch holds thousands of small frames)."""
    missing = np.isnan(values)
    order = np.lexsort((values, missing, frame))  # by frame, the finite values first and sorted
    sorted_frame = frame[order]
    starts = np.flatnonzero(np.r_[True, sorted_frame[1:] != sorted_frame[:-1]])
    sizes = np.diff(np.r_[starts, len(frame)])
    finite = np.add.reduceat((~missing[order]).astype(np.int64), starts)
    ordered = values[order]
    low = starts + np.maximum(finite - 1, 0) // 2  # the middle pair (one value twice if odd)
    high = starts + finite // 2
    medians = np.where(finite > 0, (ordered[low] + ordered[high]) / 2, np.nan)
    group = np.repeat(np.arange(len(starts)), sizes)
    per_row_median = np.empty(len(frame))
    per_row_count = np.empty(len(frame), np.int64)
    per_row_median[order] = medians[group]
    per_row_count[order] = sizes[group]
    return per_row_median, per_row_count


def _elongated(width: np.ndarray, height: np.ndarray, aspect: float = 1.3, min_side_px: int = 5) -> np.ndarray:
    """Whether a component's box (before the margin, ``width`` x ``height`` px) is elongated: two
    PSFs side by side."""
    long, short = np.maximum(width, height), np.minimum(width, height)
    return (short >= min_side_px) & (long >= aspect * short)


#: the fewest pixels a batch of frames spans: small frames are gathered in more than
#: ``batch_frames`` a batch, so that the per-batch work (fit call, table, flags) is not paid per frame
MIN_BATCH_PIXELS = 2**20


def frames_per_batch(params: Parameters, frame_shape: tuple[int, ...]) -> int:
    """How many frames are fitted in one batch.

    Parameters
    ----------
    params : Parameters
        Its ``batch_frames``.
    frame_shape : tuple of int
        The frames' shape; its last two entries are (Y, X) px.

    Returns
    -------
    int
        ``params.batch_frames``, or as many frames as span :data:`MIN_BATCH_PIXELS` pixels when that
        is more (frames of 12 x 12 px go 7282 a batch).
    """
    return max(int(params.batch_frames), -(-MIN_BATCH_PIXELS // _frame_pixels(frame_shape)))


def _frame_pixels(shape: tuple[int, ...]) -> int:
    """The pixels of one frame of a (T, Y, X) stack (at least 1)."""
    return max(int(np.prod(shape[-2:])), 1)


class DetectionThreads:
    """The threads that detect frames, each with its own scratch maps
    (:class:`~napari_mems_kin.localization.detection.Workspace`), kept from one
    :func:`iter_batches` call to the next: a live poll's few frames would otherwise pay for new
    threads and a 2048² frame's ~100 MB of fresh scratch pages at each call.

    Parameters
    ----------
    n_threads : int, optional
        Threads; ``numba.get_num_threads()`` of the creating thread by default.
    """

    def __init__(self, n_threads: int | None = None) -> None:
        self.n_threads = int(numba.get_num_threads() if n_threads is None else n_threads)
        self._pool: ThreadPoolExecutor | None = None
        self._local = threading.local()

    def workspace(self) -> Workspace:
        """The calling thread's scratch maps."""
        workspace = getattr(self._local, "workspace", None)
        if workspace is None:
            workspace = self._local.workspace = Workspace()
        return workspace

    def submit(self, function: Callable, *args):
        """``function(*args, workspace)`` in one of the threads, with its scratch maps; a future."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.n_threads, thread_name_prefix="localize")
        return self._pool.submit(lambda: function(*args, self.workspace()))

    def close(self) -> None:
        """End the threads (their scratch maps go with them)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def iter_batches(
    frames: np.ndarray,
    indices: range,
    params: Parameters,
    progress: Callable[[int, int], None] | None = None,
    threads: DetectionThreads | None = None,
) -> Iterator[pd.DataFrame]:
    """Localize ``frames[indices]`` batch by batch; yields one table per batch of frames.

    ``frames`` is (T, Y, X) as :func:`as_frames` gives it; the ``_nm`` columns are NaN when
    ``params.pixel_size_nm`` is None. Frames are detected a few ahead in threads (see
    :func:`_cuts`; ``threads``: ones kept between calls, else this call's own); the tables are
    those of a frame-by-frame loop. A batch holds :func:`frames_per_batch` frames.
    """
    saturation = _saturation_level(frames.dtype, params.saturation_adu)
    per_batch = frames_per_batch(params, frames.shape)
    batch = _Batch.empty()
    count = gathered = 0
    for n_frames, cut in _cuts(frames, indices, params, saturation, threads, per_batch):
        _add(batch, cut)
        count += n_frames
        gathered += n_frames
        if gathered >= per_batch or count == len(indices):
            _release_mapped_pages(frames)
            if batch.rows:
                with interrupt.deferred():
                    table = _flag(_fit_gathered(batch, params), params)
                yield table
            batch = _Batch.empty()
            gathered = 0
            if progress is not None:
                progress(count, len(indices))


#: the pixels of the frames one thread's task detects: small frames go many to a task, so that a
#: frame does not pay a task's hand-over (a 12 x 12 px frame: 227 frames a task)
TASK_PIXELS = 2**15


def _cuts(
    frames: np.ndarray,
    indices: range,
    params: Parameters,
    saturation: float,
    threads: DetectionThreads | None = None,
    per_batch: int | None = None,
) -> Iterator:
    """:func:`_cut` of ``frames[indices]``, in their order, as ``(frames, cut)`` pairs: a task's
    frames in one cut (:func:`_cut_frames`, the local threshold) or a frame's (any other).

    Frames are detected in ``threads`` (a :class:`DetectionThreads` of ``numba.get_num_threads()``
    threads, this call's own if not given; the kernels release the GIL), a few tasks ahead of the
    one handed on; a task is one frame, or as many small frames as span :data:`TASK_PIXELS`. With
    one thread (``NUMBA_NUM_THREADS=1``, a dask worker), in this thread. Lazy frames (dask) are
    read here, memory-mapped ones in the threads (page faults in the kernels). No task crosses
    a multiple of ``per_batch`` frames (a batch of :func:`iter_batches` ends with a task).
    """
    if indices.step != 1:
        raise ValueError(f"frames {indices}: give consecutive frames (a range of step 1)")
    per_task = max(1, TASK_PIXELS // _frame_pixels(frames.shape))
    per_batch = len(indices) if per_batch is None else max(1, per_batch)
    tasks = [
        indices[start : min(start + per_task, first + per_batch)]
        for first in range(0, len(indices), per_batch)
        for start in range(first, min(first + per_batch, len(indices)), per_task)
    ]
    own = threads is None
    if own:
        threads = DetectionThreads()
    compiled = _compiled_cuts(params)

    def read(task):
        if isinstance(frames, np.ndarray):  # a view (a memory map's pages are read in the kernels)
            return frames[task.start : task.stop]
        if len(task) == 1:  # a large frame: its own array, not a copy
            return np.asarray(frames[task.start])[None]
        return np.stack([np.asarray(frames[index]) for index in task])

    def work(task, raws, workspace):
        if compiled:
            return [(len(task), _cut_block(task.start, raws, params, saturation, workspace))]
        return [(1, _cut(index, raw, params, saturation, workspace)) for index, raw in zip(task, raws)]

    if min(threads.n_threads, len(tasks)) <= 1:
        for task in tasks:
            with interrupt.deferred():  # a Ctrl-C is taken between tasks, never inside a kernel
                cuts = work(task, read(task), threads.workspace())
            yield from cuts
        return
    ahead = 2 * threads.n_threads  # tasks in flight: a thread never waits for the next
    pending = deque()
    try:
        queued = iter(tasks)
        for task in itertools.islice(queued, ahead):
            pending.append(threads.submit(work, task, read(task)))
        while pending:
            with interrupt.deferred():  # a Ctrl-C is taken between tasks
                cuts = pending.popleft().result()
                for task in itertools.islice(queued, 1):
                    pending.append(threads.submit(work, task, read(task)))
            yield from cuts
    finally:
        if own:
            threads.close()
        else:  # (kept threads: this call's tasks not begun are dropped, those begun end first)
            for future in pending:
                future.cancel()
            wait_for(pending)


def _release_mapped_pages(frames: np.ndarray) -> None:
    """Let the kernel drop the pages of a memory-mapped stack read so far.

    Pages of a read-only file mapping count as resident until the kernel reclaims them; without
    this, resident memory would grow with the stack (the data stay in the page cache).
    """
    mapping = getattr(frames, "_mmap", None)
    if mapping is not None and hasattr(mapping, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
        try:
            mapping.madvise(mmap.MADV_DONTNEED)
        except (OSError, ValueError):  # not every platform or mapping allows it
            pass


def localize_parameters(pixel_size_nm: float | None, options: dict) -> Parameters:
    """The :class:`Parameters` of a ``localize`` call: its pixel size and its keyword options.

    Raises
    ------
    InputError
        For an option that is not a localization parameter, or a value out of its range.
    """
    return Parameters.from_mapping({"pixel_size_nm": pixel_size_nm, **options}, LOCALIZE_GROUPS)


def localize(
    stack: np.ndarray, pixel_size_nm: float | None = None, progress: Callable[[int, int], None] | None = None, **options
) -> pd.DataFrame:
    """Steps 1–3 of the method on every frame.

    Parameters
    ----------
    stack : ndarray
        ``(T, Y, X)``, ``(Y, X)`` or RGB ``(T, Y, X, 3)``, any numeric dtype; a memory map or a
        lazy array (dask, as :func:`~napari_mems_kin.io.stacks.open_stack` gives for compressed files)
        is read frame by frame, never copied whole.
    pixel_size_nm : float, optional
        Pixel pitch in the object plane; without it the ``_nm`` columns are NaN.
    progress : callable(done, total), optional
        Called after each batch of frames.
    **options
        Fields of :class:`~napari_mems_kin.config.parameters.Parameters` in its calibration,
        detection and fit groups (``k``, ``min_area``, ``connectivity``, ``background``,
        ``margin_px``, ``estimator``, ``psf``, ``camera_offset_adu``, ``frames`` ...).

    Returns
    -------
    DataFrame
        One row per fit, the columns :data:`~napari_mems_kin.localization.schema.LOCALIZATION_COLUMNS`
        then :data:`~napari_mems_kin.localization.schema.EXTRA_COLUMNS`;
        ``amplitude``, ``offset`` and ``photons`` in photons (ADU if gain and offset are left
        at 1 and 0). A frame with no ROI adds no row.
    """
    return localize_stack(stack, localize_parameters(pixel_size_nm, options), progress)


def localize_stack(
    stack: np.ndarray, params: Parameters, progress: Callable[[int, int], None] | None = None
) -> pd.DataFrame:
    """Steps 1–3 of the method on every frame, with checked parameters.

    Parameters
    ----------
    stack : ndarray
        As for :func:`localize`.
    params : Parameters
        The parameters (those of the calibration, detection and fit groups are used; the
        ``_nm`` columns are NaN without a pixel size).
    progress : callable(done, total), optional
        Called after each batch of frames.

    Returns
    -------
    DataFrame
        As for :func:`localize`.
    """
    # arrays that read frames lazily (dask, zarr) are indexed frame by frame, never made whole
    lazy = all(hasattr(stack, name) for name in ("shape", "dtype", "ndim", "__getitem__"))
    array = stack if isinstance(stack, np.ndarray) or lazy else np.asarray(stack)
    if np.dtype(array.dtype).kind not in "iuf":  # a mask (bool), complex, text or objects: not a camera's pixels
        raise InputError(f"pixels of type {array.dtype} cannot be localized; give integer or float pixels")
    frames = as_frames(array, params.channel)
    indices = frame_range(frames.shape[0], params.frames)
    return concat_localizations(list(iter_batches(frames, indices, params, progress)))


def fit_images(frame: np.ndarray, fit: pd.Series, params: Parameters) -> dict[str, np.ndarray]:
    """What one fit saw and made: its ROI's pixels, the fitted model and the residual.

    Parameters
    ----------
    frame : ndarray, (Y, X)
        The fit's frame, raw (ADU).
    fit : Series
        A row of the localization table (``roi_*``, ``amplitude``, ``sigma_px``, ``x_px``,
        ``y_px``, ``offset``).
    params : Parameters
        The camera offset and gain, and the PSF model.

    Returns
    -------
    dict of (h, w) float64 arrays
        ``data`` (photons), ``model`` (NaN if the fit has no finite parameters) and
        ``residual`` = data - model.
    """
    x0, y0, x1, y1 = (int(fit[name]) for name in ("roi_x0", "roi_y0", "roi_x1", "roi_y1"))
    raw = np.asarray(frame[y0:y1, x0:x1], dtype=np.float64)
    data = (raw - params.offset_adu) / params.gain_adu_per_photon
    estimates = (fit["amplitude"], fit["sigma_px"], fit["x_px"] - x0, fit["y_px"] - y0, fit["offset"])
    fitted = (
        model_image(estimates, data.shape, params.psf)
        if np.all(np.isfinite(estimates))
        else np.full(data.shape, np.nan)
    )
    return {"data": data, "model": fitted, "residual": data - fitted}
