"""Step 1 of the method: threshold, area opening and bounding boxes (section IV-F).

Per frame: the background ``b`` (the median by default: the frames are sparse), the maximum
``m``, the threshold ``t = b + (m - b) / k``. The paper prints ``t = k(m - b) + b`` with k = 4,
which lies above the image maximum; we read it as a quarter of the way from background to peak.
Pixels above ``t`` form a mask; an area opening keeps connected components (8-connected by
default) of at least ``min_area`` pixels; their bounding boxes are the ROIs.

ROIs are half-open pixel rectangles ``[x0, x1) x [y0, y1)`` in full-frame pixel indices, so the
box is ``w = x1 - x0`` by ``h = y1 - y0`` pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numba

from .errors import InputError
from .parameters import Parameters

__all__ = ["FrameDetection", "detect_frame", "frame_levels", "native_frame", "threshold"]

DEFAULTS = Parameters()


@dataclass(frozen=True)
class FrameDetection:
    """What Step 1 found in one frame.

    Attributes
    ----------
    background, maximum, threshold : float
        ``b``, ``m`` and ``t`` of the frame, in its units.
    rois : ndarray, (n, 4) int64
        ``x0, y0, x1, y1`` of each ROI, half-open, full-frame pixels.
    areas : ndarray, (n,) int64
        Pixels in each ROI's component.
    touches_edge : ndarray, (n,) bool
        Whether the component touches the frame edge.
    labels : ndarray, (Y, X) int32
        Connected components of the thresholded frame, numbered from 1 (0: below threshold).
    opened_labels : ndarray, (k,) int32
        The labels that survive the area opening.
    """

    background: float
    maximum: float
    threshold: float
    rois: np.ndarray
    areas: np.ndarray
    touches_edge: np.ndarray
    labels: np.ndarray
    opened_labels: np.ndarray

    @property
    def n_rois(self) -> int:
        return len(self.rois)

    @property
    def mask(self) -> np.ndarray:
        """(Y, X) bool: the mask after the area opening."""
        return np.isin(self.labels, self.opened_labels)


def _mode(frame: np.ndarray) -> float:
    values = frame[np.isfinite(frame)]
    low, high = np.percentile(values, [0.5, 99.5])
    if high <= low:
        return float(low)
    counts, edges = np.histogram(values, bins=256, range=(low, high))
    peak = int(np.argmax(counts))
    return float(0.5 * (edges[peak] + edges[peak + 1]))


def threshold(background: float, maximum: float, params: Parameters) -> float:
    """The threshold ``t = b + (m - b) / k`` (or the absolute threshold, when one is given).

    The paper prints ``t = k(m - b) + b`` with k = 4, which lies above the image maximum; we read
    it as a quarter of the way from the background ``b`` to the peak ``m``.
    """
    if params.absolute_threshold is not None:
        return float(params.absolute_threshold)
    return background + (maximum - background) / params.k


def frame_levels(frame: np.ndarray, params: Parameters = DEFAULTS) -> tuple[float, float, float]:
    """Background ``b``, maximum ``m`` and threshold ``t`` of a frame (Y, X), float64."""
    finite = frame[np.isfinite(frame)] if not np.all(np.isfinite(frame)) else frame
    if finite.size == 0:
        return float("nan"), float("nan"), float("nan")
    if params.background == "median":
        b = float(np.median(finite))
    elif params.background == "mean":
        b = float(np.mean(finite))
    else:
        b = _mode(finite)
    m = float(np.max(finite))
    return b, m, threshold(b, m, params)


@numba.njit(nogil=True, cache=True)
def _root(parent, label):
    while parent[label] != label:
        parent[label] = parent[parent[label]]
        label = parent[label]
    return label


@numba.njit(nogil=True, cache=True)
def _join(parent, a, b):
    a = _root(parent, a)
    b = _root(parent, b)
    if a < b:
        parent[b] = a
        return a
    if b < a:
        parent[a] = b
    return b


@numba.njit(nogil=True, cache=True)
def _label_above(raw, offset, gain, threshold, eight):
    """Connected components of ``(raw - offset) / gain > threshold``: one raster pass with
    union-find, then a pass that numbers the components in raster order of their first pixel
    (as ``scipy.ndimage.label`` does) and gathers their areas and bounding boxes.

    Returns labels (Y, X) int32 (0 = background) and, per component, area, x0, y0, x1, y1
    (half-open boxes).
    """
    h, w = raw.shape
    labels = np.zeros((h, w), np.int32)
    parent = np.empty(h * w // 2 + 2, np.int32)
    parent[0] = 0
    n = 0
    for y in range(h):
        for x in range(w):
            if not ((raw[y, x] - offset) / gain > threshold):
                continue
            label = 0
            if x > 0 and labels[y, x - 1] > 0:
                label = labels[y, x - 1]
            if y > 0:
                for dx in (-1, 0, 1):
                    if dx != 0 and not eight:
                        continue
                    xx = x + dx
                    if 0 <= xx < w and labels[y - 1, xx] > 0:
                        other = labels[y - 1, xx]
                        label = other if label == 0 else _join(parent, label, other)
            if label == 0:
                n += 1
                if n >= parent.size:  # only a pathological mask needs more; grow the table
                    grown = np.empty(parent.size * 2, np.int32)
                    grown[: parent.size] = parent
                    parent = grown
                parent[n] = n
                label = n
            labels[y, x] = label
    compact = np.zeros(n + 1, np.int32)
    area = np.zeros(n + 1, np.int64)
    x0 = np.full(n + 1, w, np.int64)
    y0 = np.full(n + 1, h, np.int64)
    x1 = np.zeros(n + 1, np.int64)
    y1 = np.zeros(n + 1, np.int64)
    count = 0
    for y in range(h):
        for x in range(w):
            label = labels[y, x]
            if label == 0:
                continue
            root = _root(parent, label)
            if compact[root] == 0:
                count += 1
                compact[root] = count
            c = compact[root]
            labels[y, x] = c
            area[c] += 1
            x0[c] = min(x0[c], x)
            y0[c] = min(y0[c], y)
            x1[c] = max(x1[c], x + 1)
            y1[c] = max(y1[c], y + 1)
    return labels, area[1 : count + 1], x0[1 : count + 1], y0[1 : count + 1], x1[1 : count + 1], y1[1 : count + 1]


@numba.njit(nogil=True, cache=True)
def _histogram_median_max(raw, lowest, n_bins):
    """Exact median and maximum of an integer frame from a histogram of ``raw - lowest``."""
    counts = np.zeros(n_bins, np.int64)
    h, w = raw.shape
    for y in range(h):
        for x in range(w):
            counts[raw[y, x] - lowest] += 1
    total = h * w
    low_rank = (total - 1) // 2
    high_rank = total // 2
    seen = 0
    low = high = -1
    top = 0
    for value in range(n_bins):
        c = counts[value]
        if c == 0:
            continue
        if low < 0 and seen + c > low_rank:
            low = value
        if high < 0 and seen + c > high_rank:
            high = value
        seen += c
        top = value
    return 0.5 * (low + high) + lowest, float(top + lowest)


@numba.njit(nogil=True, cache=True)
def _maximum_without_hot_pixels(raw, offset, gain, background, factor):
    """The frame's maximum (converted units) over pixels that are not hot (see
    ``Parameters.hot_pixel_factor``); one pass, checking neighbours only of pixels
    above the running maximum."""
    h, w = raw.shape
    best = -np.inf
    for y in range(h):
        for x in range(w):
            value = (raw[y, x] - offset) / gain
            if not (value > best):
                continue
            neighbour = -np.inf
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    yy, xx = y + dy, x + dx
                    if (dy or dx) and 0 <= yy < h and 0 <= xx < w:
                        neighbour = max(neighbour, (raw[yy, xx] - offset) / gain)
            if value - background > factor * max(neighbour - background, 0.0) and neighbour < value:
                continue  # hot pixel
            best = value
    return best


def native_frame(raw: np.ndarray) -> np.ndarray:
    """``raw`` as an array numba compiles for: native byte order, no bool or float16."""
    frame = np.asarray(raw)
    if frame.dtype == bool:
        return frame.view(np.uint8)
    if frame.dtype == np.float16:
        return frame.astype(np.float32)
    if not frame.dtype.isnative:
        return frame.astype(frame.dtype.newbyteorder("="))
    return frame


def _raw_levels(raw: np.ndarray, offset: float, gain: float,
                params: Parameters) -> tuple[float, float, float]:
    """``frame_levels`` of ``(raw - offset) / gain`` without converting the whole frame.

    The median of an integer frame of modest range comes from a histogram (exact, and several
    times faster than a partition); anything else goes through :func:`frame_levels`.
    """
    if params.background == "median" and np.issubdtype(raw.dtype, np.integer) and raw.size:
        lowest, highest = int(raw.min()), int(raw.max())
        if highest - lowest < 1 << 20:
            b_raw, m_raw = _histogram_median_max(raw, lowest, highest - lowest + 1)
            b, m = (b_raw - offset) / gain, (m_raw - offset) / gain
            return b, m, threshold(b, m, params)
    return frame_levels((np.asarray(raw, dtype=np.float64) - offset) / gain, params)


def detect_frame(frame: np.ndarray, params: Parameters = DEFAULTS) -> FrameDetection:
    """Step 1 on one frame.

    Parameters
    ----------
    frame : ndarray, (Y, X)
        Pixel values, any numeric dtype; detection runs on the frame in photons, float64.
        Non-finite pixels never enter the mask.
    params : Parameters
        Its detection fields, and the camera offset and gain: the levels ``b, m, t`` are
        reported in photons, ``(ADU - camera_offset_adu) / camera_gain_adu_per_photon``.

    Returns
    -------
    FrameDetection
        An all-constant frame, or one with nothing above threshold, gives no ROIs.
    """
    raw = native_frame(frame)
    if raw.ndim != 2:
        raise InputError(f"detect_frame takes one frame (Y, X); this array has shape {raw.shape}")
    offset, gain = params.camera_offset_adu, params.camera_gain_adu_per_photon
    b, m, t = _raw_levels(raw, offset, gain, params)
    if params.hot_pixel_factor is not None and np.isfinite(m) and m > b:
        m_clean = _maximum_without_hot_pixels(raw, offset, gain, b, params.hot_pixel_factor)
        if m_clean < m:
            m = m_clean
            t = threshold(b, m, params)
    height, width = raw.shape
    empty_labels = np.zeros(raw.shape, np.int32)
    empty = FrameDetection(b, m, t, np.zeros((0, 4), np.int64), np.zeros(0, np.int64), np.zeros(0, bool),
                           empty_labels, np.zeros(0, np.int32))
    if not np.isfinite(t) or (params.absolute_threshold is None and m <= b):
        return empty
    labels, areas, x0, y0, x1, y1 = _label_above(raw, offset, gain, t, params.connectivity == 8)
    keep = np.flatnonzero(areas >= params.min_area)
    opened_labels = (keep + 1).astype(np.int32)
    touches = (x0[keep] == 0) | (y0[keep] == 0) | (x1[keep] == width) | (y1[keep] == height)
    if params.exclude_edge:
        keep, touches = keep[~touches], touches[~touches]
    g = params.margin_px
    rois = np.column_stack([np.maximum(x0[keep] - g, 0), np.maximum(y0[keep] - g, 0),
                            np.minimum(x1[keep] + g, width), np.minimum(y1[keep] + g, height)]).astype(np.int64)
    return FrameDetection(b, m, t, rois.reshape(-1, 4), areas[keep].astype(np.int64), touches.astype(bool),
                          labels, opened_labels)
