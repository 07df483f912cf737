"""Step 1 of the method: each particle's region of interest (section IV-F).

By default (``threshold="local"``) each particle gets its own threshold: the background and its
noise are followed tile by tile, candidates are pixels whose 3 x 3 mean stands ``significance``
noise SDs above the local background, and a particle's ROI is the box of the pixels connected to
its peak above ``b + (peak - b) / k``, with ``b`` the local background: the paper's quarter-
height box, relative to its own peak, so that particles of unequal brightness under uneven
illumination are all found. The boxes grow by a margin scaled to the PSF (``margin_px`` None).

The paper's own Step 1 (``threshold="global"``): per frame the background ``b`` (the median by
default: the frames are sparse), the maximum ``m``, the threshold ``t = b + (m - b) / k``. The
paper prints ``t = k(m - b) + b`` with k = 4, which lies above the image maximum; we read it as a
quarter of the way from background to peak. Pixels above ``t`` form a mask; an area opening
keeps connected components (8-connected by default) of at least ``min_area`` pixels; their
bounding boxes are the ROIs.

ROIs are half-open pixel rectangles ``[x0, x1) x [y0, y1)`` in full-frame pixel indices, so the
box is ``w = x1 - x0`` by ``h = y1 - y0`` pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..config.parameters import Parameters
from ..errors import InputError

__all__ = [
    "FrameDetection",
    "Workspace",
    "detect_frame",
    "frame_levels",
    "median_in_place",
    "native_frame",
    "threshold",
]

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
    roi_background, roi_threshold : ndarray, (n,) float64
        Each ROI's ``b`` and ``t`` (the frame's with the global threshold; the local background
        at its peak and ``b + (peak - b) / k`` with the local one).
    noise : float
        The background noise SD (median over the frame), in the frame's units; NaN with the
        global threshold.
    boxes : ndarray, (n, 4) int64
        The components' own boxes, before the margin (``rois`` without the margin).
    """

    background: float
    maximum: float
    threshold: float
    rois: np.ndarray
    areas: np.ndarray
    touches_edge: np.ndarray
    labels: np.ndarray
    opened_labels: np.ndarray
    roi_background: np.ndarray
    roi_threshold: np.ndarray
    noise: float = float("nan")
    boxes: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.boxes is None:
            object.__setattr__(self, "boxes", self.rois)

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
def _label_above(raw, offset, gain, threshold, eight, labels):
    """Connected components of ``(raw - offset) / gain > threshold``: one raster pass with
    union-find, then a pass that numbers the components in raster order of their first pixel
    (as ``scipy.ndimage.label`` does) and gathers their areas and bounding boxes.

    Fills ``labels`` (Y, X) int32, zeros on entry (0 = background); returns, per component, area,
    x0, y0, x1, y1 (half-open boxes), and the flat indices of the components' pixels in raster
    order (``np.flatnonzero(labels)``).
    """
    h, w = raw.shape
    return _label_spans(raw, offset, gain, threshold, eight, labels, np.zeros(h, np.int64), np.full(h, w - 1, np.int64))


@numba.njit(nogil=True, cache=True)
def _label_spans(raw, offset, gain, threshold, eight, labels, span_first, span_last):
    """:func:`_label_above`, told that each row ``y``'s pixels above the threshold lie in
    ``span_first[y] .. span_last[y]`` (none if ``span_last[y] < span_first[y]``): only those are
    visited, the same pixels in the same order, so the same components, numbers and lists."""
    h, w = raw.shape
    flat = np.empty(1024, np.int64)
    n = 0
    unit = gain == 1.0  # x / 1.0 is x: skip the division
    for y in range(h):
        lo, hi = max(span_first[y], 0), min(span_last[y], w - 1) + 1
        if n + hi - lo > flat.size:
            grown = np.empty(max(2 * flat.size, n + hi - lo), np.int64)
            grown[:n] = flat[:n]
            flat = grown
        start = y * w
        for x in range(lo, hi):  # each pixel written, kept if above: no branch to mispredict
            value = raw[y, x] - offset if unit else (raw[y, x] - offset) / gain
            flat[n] = start + x
            n += value > threshold
    return _label_listed(flat[:n], eight, labels)


@numba.njit(nogil=True, cache=True)
def _label_listed(flat, eight, labels):
    """:func:`_label_above`'s components of the pixels of flat indices ``flat`` (raster order),
    visiting only those: a row's runs of pixels are joined to the labels above them (each run once,
    not each pixel: several times faster on a PSF's disc), then each pixel gets its component's
    number in raster order of the components' first pixels."""
    h, w = labels.shape
    parent = np.empty(flat.size + 2, np.int32)  # at most a provisional label a run
    parent[0] = 0
    n = 0
    reach = 1 if eight else 0  # the row above's columns that touch a run x0 .. x1 - 1
    y = row_start = i = 0
    while i < flat.size:
        while flat[i] >= row_start + w:
            y += 1
            row_start += w
        x0 = flat[i] - row_start
        j = i + 1
        while j < flat.size and flat[j] == flat[j - 1] + 1 and flat[j] - row_start < w:
            j += 1
        x1 = x0 + j - i
        label = 0
        if y > 0:
            above = labels[y - 1]
            for x in range(max(x0 - reach, 0), min(x1 + reach, w)):
                other = above[x]
                if other > 0 and other != label:
                    label = other if label == 0 else _join(parent, label, other)
        if label == 0:
            n += 1
            parent[n] = n
            label = n
        here = labels[y]
        for x in range(x0, x1):
            here[x] = label
        i = j
    compact = np.zeros(n + 1, np.int32)
    area = np.zeros(n + 1, np.int64)
    x0s = np.full(n + 1, w, np.int64)
    y0s = np.full(n + 1, h, np.int64)
    x1s = np.zeros(n + 1, np.int64)
    y1s = np.zeros(n + 1, np.int64)
    count = 0
    y = row_start = 0
    for i in range(flat.size):
        while flat[i] >= row_start + w:
            y += 1
            row_start += w
        x = flat[i] - row_start
        root = _root(parent, labels[y, x])
        if compact[root] == 0:
            count += 1
            compact[root] = count
        c = compact[root]
        labels[y, x] = c
        area[c] += 1
        x0s[c] = min(x0s[c], x)
        y0s[c] = min(y0s[c], y)
        x1s[c] = max(x1s[c], x + 1)
        y1s[c] = max(y1s[c], y + 1)
    return (area[1 : count + 1], x0s[1 : count + 1], y0s[1 : count + 1], x1s[1 : count + 1], y1s[1 : count + 1], flat)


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


def _raw_levels(raw: np.ndarray, offset: float, gain: float, params: Parameters) -> tuple[float, float, float]:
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


@numba.njit(nogil=True, cache=True)
def median_in_place(values):
    """Median of a 1-D float array by quickselect (reorders ``values``; no allocation).

    Parameters
    ----------
    values : ndarray, (n,) float64, n >= 1
        Overwritten with a permutation of itself.

    Returns
    -------
    float
        Equal to ``np.median`` of the original values (for NaN-free data).
    """
    n = values.size
    target = (n - 1) // 2
    low, high = 0, n - 1
    while low < high:
        pivot = values[(low + high) // 2]
        i, j = low, high
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                values[i], values[j] = values[j], values[i]
                i += 1
                j -= 1
        if target <= j:
            high = j
        elif target >= i:
            low = i
        else:
            break
    lower = values[target]
    if n % 2:
        return lower
    upper = values[target + 1]
    for m in range(target + 2, n):  # the next order statistic: the least value above the target
        upper = min(upper, values[m])
    return 0.5 * (lower + upper)


@numba.njit(nogil=True, cache=True)
def _median_in_place(values, ups, downs):
    """:func:`median_in_place`, the same median and the same reordering of ``values``, with its
    scans made branch-free: each partition lists, in one pass, the positions where the scan up
    stops (not below the pivot) and where the scan down stops (not above it); the partition's
    swaps pair them in order until they cross, as the scans would. ``ups`` and ``downs``: int64
    scratch of at least ``values.size`` each.
    """
    n = values.size
    target = (n - 1) // 2
    low, high = 0, n - 1
    while low < high:
        pivot = values[(low + high) // 2]
        n_up = n_down = 0
        for t in range(high - low + 1):
            up, down = low + t, high - t
            ups[n_up] = up
            n_up += not (values[up] < pivot)
            downs[n_down] = down
            n_down += not (values[down] > pivot)
        p = 0
        while True:
            if p == 0:  # the pivot stops both scans: both lists hold it
                i, j = ups[0], downs[0]
            else:  # a scan also stops at the other's last swap
                i = ups[p] if p < n_up and ups[p] < downs[p - 1] else downs[p - 1]
                j = downs[p] if p < n_down and downs[p] > ups[p - 1] else ups[p - 1]
            if i > j:
                break
            values[i], values[j] = values[j], values[i]
            i += 1
            j -= 1
            p += 1
            if i > j:
                break
        if target <= j:
            high = j
        elif target >= i:
            low = i
        else:
            break
    lower = values[target]
    if n % 2:
        return lower
    upper = values[target + 1]
    for m in range(target + 2, n):  # the next order statistic: the least value above the target
        upper = min(upper, values[m])
    return 0.5 * (lower + upper)


@numba.njit(nogil=True, cache=True)
def _median_of(values):
    """Median of a 1-D float array without NaN, equal to :func:`median_in_place`'s (the same order
    statistics), without moving the values: a pivot's rank comes from counting the values below
    it and equal to it (a pass that does not branch on the data), which narrows the interval that
    holds the median until a pivot is it. Fast on the many ties of integer counts; after 16 pivots
    (values in an order that keeps giving poor ones, sorted say) it leaves them to
    :func:`median_in_place`. Reorders ``values`` only then.
    """
    n = values.size
    rank = (n - 1) // 2  # of the median (the lower one for n even)
    low = high = 0.0  # the median lies in (low, high), bounds that are set once has_low, has_high
    has_low = has_high = False
    stride = max(1, (n * 5) // 8) | 1  # the pivots' search starts hop through the values
    start = 0
    for attempt in range(17):
        if attempt == 16:
            return median_in_place(values)
        i = start
        for _ in range(n):  # a pivot within the interval (the median itself is there)
            v = values[i]
            if (not has_low or v > low) and (not has_high or v < high):
                break
            i += 1
            if i == n:
                i = 0
        else:
            return np.nan  # none: NaN (never, from deviations of finite values)
        pivot = values[i]
        start = (i + stride) % n
        n_less = n_equal = 0
        for j in range(n):
            v = values[j]
            n_less += v < pivot
            n_equal += v == pivot
        if rank < n_less:
            high, has_high = pivot, True
        elif rank < n_less + n_equal:
            break
        else:
            low, has_low = pivot, True
    lower = pivot
    if n % 2:
        return lower
    if rank + 1 < n_less + n_equal:
        return lower
    upper = np.inf  # the next order statistic: the least value above the median
    for j in range(n):
        v = values[j]
        upper = min(upper, v) if v > lower else upper
    return 0.5 * (lower + upper)


@numba.njit(nogil=True, cache=True)
def _interpolation(n_pixels, n_tiles):
    """Lower tile index, upper tile index and weight of the upper one, per pixel along one axis,
    for bilinear interpolation between the tiles' centres (constant beyond the outer centres)."""
    low = np.empty(n_pixels, np.int64)
    high = np.empty(n_pixels, np.int64)
    weight = np.empty(n_pixels)
    for i in range(n_pixels):
        f = (i + 0.5) * n_tiles / n_pixels - 0.5
        j = min(max(int(np.floor(f)), 0), n_tiles - 1)
        low[i] = j
        high[i] = min(j + 1, n_tiles - 1)
        weight[i] = min(max(f - j, 0.0), 1.0)
    return low, high, weight


def finite_photons(raw: np.ndarray, offset: float, gain: float) -> bool:
    """Whether every pixel of ``raw`` is finite in photons, ``(raw - offset) / gain``, without looking:
    integer pixels of up to 16 bits (the kernels' fast paths take them)."""
    return (
        raw.dtype.kind in "iu"
        and raw.dtype.itemsize <= 2
        and bool(np.isfinite(offset))
        and bool(np.isfinite((65536.0 + abs(offset)) / gain))
    )


def tile_levels(raw: np.ndarray, offset: float, gain: float, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """The clipped median and SD (photons) of each ``tile`` x ``tile`` tile of a raw frame.

    Parameters
    ----------
    raw : ndarray, (Y, X)
        A native-endian frame, any numeric dtype.
    offset, gain : float
        ``photons = (raw - offset) / gain``.
    tile : int
        Tile side, px.

    Returns
    -------
    medians, sds : ndarray, (Y // tile, X // tile) float64 each (at least 1 x 1)
        NaN for a tile without a finite pixel.
    """
    return _tile_levels(raw, offset, gain, tile, finite_photons(raw, offset, gain))


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _tile_samples(raw, offset, gain, ya, yb, xa, xb, step, finite, out):
    """The samples of the tile ``[ya, yb) x [xa, xb)`` on its grid of ``step`` px, row by row, in
    photons, into ``out``, the finite ones; returns how many. ``finite``: all pixels are finite
    (:func:`finite_photons`), so the rows are copied in loops that vectorize (a stride of 1 or 2
    px, known when compiled), with the same operations, to the bit."""
    n = 0
    if finite and step <= 2:
        k = (xb - xa + step - 1) // step
        for y in range(ya, yb, step):
            row = raw[y, xa:xb]
            if gain == 1.0:  # x / 1.0 is x: skip the division
                if step == 2:
                    for i in range(k):
                        out[n + i] = row[2 * i] - offset
                else:
                    for i in range(k):
                        out[n + i] = row[i] - offset
            elif step == 2:
                for i in range(k):
                    out[n + i] = (row[2 * i] - offset) / gain
            else:
                for i in range(k):
                    out[n + i] = (row[i] - offset) / gain
            n += k
        return n
    for y in range(ya, yb, step):
        for x in range(xa, xb, step):
            value = (raw[y, x] - offset) / gain
            out[n] = value
            n += np.isfinite(value)
    return n


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _median_window(values, deviations):
    """The median of ``values`` (:func:`_median_of`'s; it may reorder them) and the clipping window
    about it, 3 SD from the MAD (inf when more than half the values equal the median: no clipping).
    ``deviations``: scratch of at least ``values.size``."""
    n = values.size
    median = _median_of(values)
    for i in range(n):
        deviations[i] = abs(values[i] - median)
    window = 3 * 1.4826 * _median_of(deviations[:n])
    return median, (window if window > 0 else np.inf)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _clipped_sd(values, median, window):
    """The SD of the ``values`` within ``window`` of ``median`` (divided by 0.9866, a clipped
    Gaussian's), their sums taken in the values' order; 0 for fewer than 2 of them."""
    total = 0.0
    m = 0
    for i in range(values.size):
        keep = abs(values[i] - median) <= window
        total += values[i] if keep else 0.0  # (+0.0 leaves a sum that started at +0.0 as it was)
        m += keep
    if m < 2:
        return 0.0
    mean = total / m
    squares = 0.0
    for i in range(values.size):
        squares += (values[i] - mean) ** 2 if abs(values[i] - median) <= window else 0.0
    return np.sqrt(squares / (m - 1)) / 0.9866


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _clipped_sds4(v0, v1, v2, v3, c0, c1, c2, c3, w0, w1, w2, w3, out):
    """:func:`_clipped_sd` of four tiles of as many values into ``out[:4]``, each its own sums in its
    own order, the four side by side: a sum's additions wait on each other, four sums' do not."""
    t0 = t1 = t2 = t3 = 0.0
    m0 = m1 = m2 = m3 = 0
    for i in range(v0.size):
        a, b, c, d = v0[i], v1[i], v2[i], v3[i]
        k0, k1, k2, k3 = abs(a - c0) <= w0, abs(b - c1) <= w1, abs(c - c2) <= w2, abs(d - c3) <= w3
        t0 += a if k0 else 0.0
        t1 += b if k1 else 0.0
        t2 += c if k2 else 0.0
        t3 += d if k3 else 0.0
        m0 += k0
        m1 += k1
        m2 += k2
        m3 += k3
    u0, u1, u2, u3 = t0 / max(m0, 1), t1 / max(m1, 1), t2 / max(m2, 1), t3 / max(m3, 1)
    s0 = s1 = s2 = s3 = 0.0
    for i in range(v0.size):
        a, b, c, d = v0[i], v1[i], v2[i], v3[i]
        s0 += (a - u0) ** 2 if abs(a - c0) <= w0 else 0.0
        s1 += (b - u1) ** 2 if abs(b - c1) <= w1 else 0.0
        s2 += (c - u2) ** 2 if abs(c - c2) <= w2 else 0.0
        s3 += (d - u3) ** 2 if abs(d - c3) <= w3 else 0.0
    out[0] = np.sqrt(s0 / (m0 - 1)) / 0.9866 if m0 >= 2 else 0.0
    out[1] = np.sqrt(s1 / (m1 - 1)) / 0.9866 if m1 >= 2 else 0.0
    out[2] = np.sqrt(s2 / (m2 - 1)) / 0.9866 if m2 >= 2 else 0.0
    out[3] = np.sqrt(s3 / (m3 - 1)) / 0.9866 if m3 >= 2 else 0.0


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _tile_levels(raw, offset, gain, tile, finite=False):
    """The clipped median and SD (photons) of each ``tile`` x ``tile`` tile of a raw frame,
    (ny, nx) each.

    Sparse particles leave a tile's median on the background, so a gradient of illumination or
    background across the frame is followed tile by tile. A tile is sampled on a grid of at most
    16 x 16 pixels: the median of 256 background pixels is within ~2 % of the noise SD of the
    full tile's, and it only seeds the fit and sets the candidates' threshold. The median is
    :func:`_median_of`'s, the SD :func:`_clipped_sd`'s (the clipped values' SD, its sums in the
    samples' order), four tiles at a time where a row of tiles allows. ``finite``: see
    :func:`_tile_samples`.
    """
    h, w = raw.shape
    ny, nx = max(1, h // tile), max(1, w // tile)
    medians = np.empty((ny, nx))
    sds = np.empty((ny, nx))
    step = max(1, min(h // ny, w // nx) // 16)  # the tiles' real size: a tile may exceed the frame
    capacity = (-(-(h // ny + 1) // step)) * (-(-(w // nx + 1) // step))  # the most samples a tile has
    values = np.empty((nx, capacity))  # a row of tiles' samples
    counts = np.empty(nx, np.int64)
    windows = np.empty(nx)
    deviations = np.empty(capacity)
    four = np.empty(4)
    for ty in range(ny):
        ya, yb = ty * h // ny, (ty + 1) * h // ny
        for tx in range(nx):
            xa, xb = tx * w // nx, (tx + 1) * w // nx
            n = _tile_samples(raw, offset, gain, ya, yb, xa, xb, step, finite, values[tx])
            counts[tx] = n
            if n == 0:
                medians[ty, tx] = sds[ty, tx] = np.nan
            else:
                medians[ty, tx], windows[tx] = _median_window(values[tx, :n], deviations)
        tx = 0
        while tx < nx:
            n = counts[tx]
            if n > 0 and tx + 4 <= nx and counts[tx + 1] == n and counts[tx + 2] == n and counts[tx + 3] == n:
                m = medians[ty]
                _clipped_sds4(
                    values[tx, :n],
                    values[tx + 1, :n],
                    values[tx + 2, :n],
                    values[tx + 3, :n],
                    m[tx],
                    m[tx + 1],
                    m[tx + 2],
                    m[tx + 3],
                    windows[tx],
                    windows[tx + 1],
                    windows[tx + 2],
                    windows[tx + 3],
                    four,
                )
                sds[ty, tx : tx + 4] = four
                tx += 4
            else:
                if n > 0:
                    sds[ty, tx] = _clipped_sd(values[tx, :n], medians[ty, tx], windows[tx])
                tx += 1
    return medians, sds


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _row_sums(cleaned, out):
    """``out[x] = cleaned[x - 1] + cleaned[x] + cleaned[x + 1]`` (0 beyond the ends), summed left
    to right."""
    w = cleaned.size
    if w == 1:
        out[0] = (0.0 + cleaned[0]) + 0.0
        return
    out[0] = (0.0 + cleaned[0]) + cleaned[1]
    for x in range(1, w - 1):
        out[x] = (cleaned[x - 1] + cleaned[x]) + cleaned[x + 1]
    out[w - 1] = (cleaned[w - 2] + cleaned[w - 1]) + 0.0


@numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
def _scored(total, noise, root):
    """``total`` in units of the SD of a sum of ``root ** 2`` pixels of SD ``noise`` (0 without one)."""
    sd = noise * root  # the SD of the sum of root**2 pixels
    return total / sd if sd > 0 else 0.0


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _score_row(above, here, below, n_rows, noise, out):
    """One row of :func:`_local_maps`' score from the row sums of its ``n_rows`` (1 to 3) rows
    (``above``, ``here``, ``below``, the first ``n_rows`` of them used), summed top to bottom."""
    w = out.size
    if w == 1:
        total = (
            ((0.0 + above[0]) + here[0]) + below[0]
            if n_rows == 3
            else ((0.0 + above[0]) + here[0] if n_rows == 2 else 0.0 + above[0])
        )
        out[0] = _scored(total, noise[0], np.sqrt(n_rows * 1))
        return
    inner, edge = np.sqrt(n_rows * 3), np.sqrt(n_rows * 2)  # 3 pixels a row, 2 at its ends
    if n_rows == 3:
        out[0] = _scored(((0.0 + above[0]) + here[0]) + below[0], noise[0], edge)
        for x in range(1, w - 1):
            out[x] = _scored(((0.0 + above[x]) + here[x]) + below[x], noise[x], inner)
        out[w - 1] = _scored(((0.0 + above[w - 1]) + here[w - 1]) + below[w - 1], noise[w - 1], edge)
    elif n_rows == 2:
        out[0] = _scored((0.0 + above[0]) + here[0], noise[0], edge)
        for x in range(1, w - 1):
            out[x] = _scored((0.0 + above[x]) + here[x], noise[x], inner)
        out[w - 1] = _scored((0.0 + above[w - 1]) + here[w - 1], noise[w - 1], edge)
    else:
        out[0] = _scored(0.0 + above[0], noise[0], edge)
        for x in range(1, w - 1):
            out[x] = _scored(0.0 + above[x], noise[x], inner)
        out[w - 1] = _scored(0.0 + above[w - 1], noise[w - 1], edge)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _interpolated(levels, y, x, y_axis, x_axis):
    """The tiles' ``levels`` (ny, nx) at pixel (y, x), interpolated bilinearly between the tiles'
    centres (``y_axis``, ``x_axis``: :func:`_interpolation`'s, per axis) with the operations of
    :func:`_local_maps`, in its order: the same value, to the bit."""
    a, b, ay = y_axis[0][y], y_axis[1][y], y_axis[2][y]
    c, d, ax = x_axis[0][x], x_axis[1][x], x_axis[2][x]
    along_a = (1 - ax) * levels[a, c] + ax * levels[a, d]
    along_b = (1 - ax) * levels[b, c] + ax * levels[b, d]
    return (1 - ay) * along_a + ay * along_b


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _excess_at(raw, offset, gain, medians, y, x, y_axis, x_axis):
    """The excess over the background of pixel (y, x), photons (NaN where it is not finite), as
    :func:`_local_maps` computes it."""
    value = (raw[y, x] - offset) / gain
    level = _interpolated(medians, y, x, y_axis, x_axis)
    return value - level if np.isfinite(value) else np.nan


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _excess_of(raw, offset, gain, medians, y_axis, x_axis, flat):
    """:func:`_excess_at` of the pixels of flat indices ``flat``."""
    w = raw.shape[1]
    out = np.empty(flat.size)
    for i in range(flat.size):
        out[i] = _excess_at(raw, offset, gain, medians, flat[i] // w, flat[i] % w, y_axis, x_axis)
    return out


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _local_maps(raw, offset, gain, medians, sds, y_axis, x_axis, score):
    """:func:`_local_maps_spans` without the spans."""
    h = raw.shape[0]
    return _local_maps_spans(
        raw, offset, gain, medians, sds, y_axis, x_axis, score, -np.inf, np.empty(h, np.int64), np.empty(h, np.int64)
    )


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _span(row, z, first, last, y, score):
    """The first and last index of ``row`` above ``z`` into ``first[y]``, ``last[y]`` (w, -1 for
    none), and that span of ``row`` into ``score[y]``."""
    w = row.size
    above = 0
    for x in range(w):  # a count that vectorizes: most rows have no pixel above z
        above += row[x] > z
    lo, hi = w, -1
    if above:
        for x in range(w):
            if row[x] > z:
                lo = x
                break
        for x in range(w - 1, lo - 1, -1):
            if row[x] > z:
                hi = x
                break
        out = score[y]
        for x in range(lo, hi + 1):
            out[x] = row[x]
    first[y], last[y] = lo, hi


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _local_maps_spans(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last):
    """Fills ``score`` (Y, X): the 3 x 3 mean of the excess over the background in units of its
    noise SD (``noise / 3`` for a 3 x 3 mean of independent pixels; fewer pixels at the edges;
    pixels that are not finite, holes, count as 0); the background and its noise SD (photons) are
    the tiles' levels interpolated bilinearly between their centres (see :func:`_interpolated`).
    One pass over the rows that keeps only the last rows' excess sums and noise (no full-frame map
    but ``score``); returns whether any excess is finite. The sums run in a fixed order, left to
    right, then top to bottom from +0.0, so each value is the plain computation's to the bit.
    Each row's first and last pixel of score above ``z`` go into ``first`` and ``last`` (h,)
    (w and -1 for none: :func:`_label_spans`' spans), and only those spans into ``score`` (the
    rest left as it was: zeros, for a workspace's; ``z = -inf`` fills it whole). The regions need
    no more: a pixel they start from is above ``z`` and they compare it only with higher ones.
    """
    h, w = raw.shape
    y_low, y_high, y_weight = y_axis
    x_low, x_high, x_weight = x_axis
    # the interpolation along x within the rows of tiles a and b, for the rows between their centres
    level_a, level_b, sd_a, sd_b = np.empty(w), np.empty(w), np.empty(w), np.empty(w)
    cleaned = np.empty(w)  # the excess of a row, non-finite as 0
    noise = np.empty((2, w))  # the noise SD of the last two rows (row y in noise[y % 2])
    sums = np.empty((3, w))  # 3-wide sums along x of the last three rows (row y in sums[y % 3])
    row = np.empty(w)  # a row of score, before its span is kept
    any_finite = False
    unit = gain == 1.0  # x / 1.0 is x: skip the division
    a_row = b_row = -1
    for y in range(h):
        a, b, ay = y_low[y], y_high[y], y_weight[y]
        if a != a_row or b != b_row:
            a_row, b_row = a, b
            for x in range(w):
                c, d, ax = x_low[x], x_high[x], x_weight[x]
                level_a[x] = (1 - ax) * medians[a, c] + ax * medians[a, d]
                level_b[x] = (1 - ax) * medians[b, c] + ax * medians[b, d]
                sd_a[x] = (1 - ax) * sds[a, c] + ax * sds[a, d]
                sd_b[x] = (1 - ax) * sds[b, c] + ax * sds[b, d]
        wa = 1 - ay
        noise_row = noise[y % 2]
        for x in range(w):
            noise_row[x] = wa * sd_a[x] + ay * sd_b[x]
        if unit:
            for x in range(w):
                value = raw[y, x] - offset
                e = value - (wa * level_a[x] + ay * level_b[x]) if np.isfinite(value) else np.nan
                cleaned[x] = e if np.isfinite(e) else 0.0
        else:
            for x in range(w):
                value = (raw[y, x] - offset) / gain
                e = value - (wa * level_a[x] + ay * level_b[x]) if np.isfinite(value) else np.nan
                cleaned[x] = e if np.isfinite(e) else 0.0
        if not any_finite:  # (until a finite excess turns up: the first row, as a rule)
            for x in range(w):
                value = (raw[y, x] - offset) / gain
                e = value - (wa * level_a[x] + ay * level_b[x]) if np.isfinite(value) else np.nan
                if np.isfinite(e):
                    any_finite = True
                    break
        if w == 0:
            first[y], last[y] = 0, -1
            continue
        _row_sums(cleaned, sums[y % 3])
        if y >= 1:  # row y - 1's score: rows y - 2 (if any), y - 1 and y
            if y >= 2:
                _score_row(sums[(y - 2) % 3], sums[(y - 1) % 3], sums[y % 3], 3, noise[(y - 1) % 2], row)
            else:
                _score_row(sums[0], sums[1], sums[1], 2, noise[0], row)
            _span(row, z, first, last, y - 1, score)
    if h >= 1 and w >= 1:  # the last row: rows h - 2 (if any) and h - 1
        if h >= 2:
            _score_row(sums[(h - 2) % 3], sums[(h - 1) % 3], sums[(h - 1) % 3], 2, noise[(h - 1) % 2], row)
        else:
            _score_row(sums[0], sums[0], sums[0], 1, noise[0], row)
        _span(row, z, first, last, h - 1, score)
    return any_finite


#: the columns of a row that :func:`_sparse_maps_spans` bounds together
CHUNK_PX = 32


@numba.njit(nogil=True, cache=True)
def _tile_index(n_pixels, n_tiles):
    """The tile of each pixel along one axis, (n_pixels,) int64, tiles as :func:`_tile_levels` cuts them."""
    out = np.empty(n_pixels, np.int64)
    for t in range(n_tiles):
        for i in range(t * n_pixels // n_tiles, (t + 1) * n_pixels // n_tiles):
            out[i] = t
    return out


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _row_sums_within(cleaned, out, xa, xb):
    """:func:`_row_sums` at ``xa <= x < xb`` alone (``cleaned`` used at ``xa - 1 .. xb``)."""
    w = cleaned.size
    if xa >= xb:
        return
    if w == 1:
        out[0] = (0.0 + cleaned[0]) + 0.0
        return
    if xa == 0:
        out[0] = (0.0 + cleaned[0]) + cleaned[1]
    for x in range(max(xa, 1), min(xb, w - 1)):
        out[x] = (cleaned[x - 1] + cleaned[x]) + cleaned[x + 1]
    if xb == w:
        out[w - 1] = (cleaned[w - 2] + cleaned[w - 1]) + 0.0


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _score_within(above, here, below, n_rows, noise, out, xa, xb):
    """:func:`_score_row` at ``xa <= x < xb`` alone (``w >= 2``)."""
    w = out.size
    inner, edge = np.sqrt(n_rows * 3), np.sqrt(n_rows * 2)
    for x in (xa, xb - 1):  # the frame's first and last column, if in the range
        if (x == 0 or x == w - 1) and xa <= x < xb:
            if n_rows == 3:
                total = ((0.0 + above[x]) + here[x]) + below[x]
            else:
                total = (0.0 + above[x]) + here[x]
            out[x] = _scored(total, noise[x], edge)
    if n_rows == 3:
        for x in range(max(xa, 1), min(xb, w - 1)):
            out[x] = _scored(((0.0 + above[x]) + here[x]) + below[x], noise[x], inner)
    else:
        for x in range(max(xa, 1), min(xb, w - 1)):
            out[x] = _scored((0.0 + above[x]) + here[x], noise[x], inner)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _bounded_chunks(raw, y, limit, columns, box, hits):
    """Into ``hits`` (n_chunks,): whether a pixel of each chunk of row ``y`` (``0 < y < h - 1``) has
    a 3 x 3 sum of raw values above its ``limit``; returns the row's maximum, raw units."""
    w = raw.shape[1]
    above, here, below = raw[y - 1], raw[y], raw[y + 1]
    top = here[0]
    for x in range(w):
        columns[x] = np.int32(above[x]) + np.int32(here[x]) + np.int32(below[x])
        top = max(top, here[x])
    for x in range(1, w - 1):
        box[x] = ((columns[x - 1] + columns[x]) + columns[x + 1]) - limit[x]
    box[0] = (columns[0] + columns[1]) - limit[0]
    box[w - 1] = (columns[w - 2] + columns[w - 1]) - limit[w - 1]
    for j in range(hits.size):
        most = np.int32(0)
        for x in range(j * CHUNK_PX, min((j + 1) * CHUNK_PX, w)):
            most = max(most, box[x])
        hits[j] = most > 0
    return top


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _sparse_maps_spans(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last):
    """:func:`_local_maps_spans` for frames of integer pixels (up to 16 bits, :func:`finite_photons`),
    finite tile levels, ``z >= 0`` and at least 3 x 3 pixels, computing the score only where it may
    exceed ``z``. Returns the frame's maximum, raw units.

    A pass over the raw integers bounds each pixel's score from above: its 3 x 3 sum of raw values
    against the sum at which the score would reach 0.999 ``z`` if the background were the lowest
    tile median around it and the noise the lowest tile SD (the interpolated levels lie between
    the tiles'), less a margin for rounding. Only chunks of :data:`CHUNK_PX` columns with a pixel
    over that bound (and the first and last rows) are scored, from the excess of the rows and
    columns around them, each computed once, with :func:`_local_maps_spans`' operations in its
    order. ``first``, ``last`` and the scores above ``z`` are its own, to the bit; inside a span,
    pixels of chunks left unscored keep the 0 they had (theirs is not above ``z``): the labels and
    regions, which compare only scores above ``z``, come out the same.
    """
    h, w = raw.shape
    ny, nx = medians.shape
    y_low, y_high, y_weight = y_axis
    x_low, x_high, x_weight = x_axis
    low_level = np.empty((ny, nx))  # the least tile level, and noise, over each tile's neighbours:
    low_noise = np.empty((ny, nx))  # the levels interpolated in a 3 x 3 box lie above them
    for ty in range(ny):
        for tx in range(nx):
            level, noise = np.inf, np.inf
            for j in range(max(ty - 1, 0), min(ty + 2, ny)):
                for i in range(max(tx - 1, 0), min(tx + 2, nx)):
                    level, noise = min(level, medians[j, i]), min(noise, sds[j, i])
            low_level[ty, tx], low_noise[ty, tx] = level, noise
    tile_y, tile_x = _tile_index(h, ny), _tile_index(w, nx)
    n_chunks = (w + CHUNK_PX - 1) // CHUNK_PX
    limit = np.empty(w, np.int32)  # a 3 x 3 sum of raw values above this may score above z
    band_limit = np.empty((2, nx), np.int32)  # inner pixels', and the first and last columns'
    columns = np.empty(w, np.int32)  # 3 rows' sums of raw values
    box = np.empty(w, np.int32)
    hits = np.zeros((3, n_chunks), np.bool_)  # rows y - 1, y, y + 1 in hits[(row) % 3]
    summed = np.empty(n_chunks, np.bool_)  # the chunks whose row sums are needed
    level_a, level_b, sd_a, sd_b = np.empty(w), np.empty(w), np.empty(w), np.empty(w)
    cleaned = np.empty(w)
    noise = np.empty((2, w))
    sums = np.empty((3, w))
    row = np.empty(w)
    peak = raw[0, 0]
    for y in (0, h - 1):
        for x in range(w):
            peak = max(peak, raw[y, x])
    band = -1
    a_row = b_row = -1
    hits[0, :] = True  # the first row, scored whole
    for y in range(h):
        following = y + 1
        if following == h - 1:
            hits[following % 3, :] = True
        elif following < h - 1:
            if tile_y[following] != band:
                band = tile_y[following]
                for tx in range(nx):
                    for k in range(2):
                        n_pixels = 9 if k == 0 else 6
                        level, spread = low_level[band, tx], low_noise[band, tx]
                        slack = 1e-9 * n_pixels * (abs(level) + (65536.0 + abs(offset)) / gain)
                        bound = gain * (n_pixels * level + 0.999 * z * np.sqrt(n_pixels) * spread - slack)
                        bound += n_pixels * offset
                        bound -= 1e-6 * (abs(bound) + 1.0)
                        band_limit[k, tx] = np.int32(np.floor(max(min(bound, 2.0e9), -2.0e9)))
                for x in range(w):
                    limit[x] = band_limit[0, tile_x[x]]
                limit[0], limit[w - 1] = band_limit[1, tile_x[0]], band_limit[1, tile_x[w - 1]]
            peak = max(peak, _bounded_chunks(raw, following, limit, columns, box, hits[following % 3]))
        # row y's excess where the scores of rows y - 1 .. y + 1 need its row sums
        current, previous, next_ = hits[y % 3], hits[(y - 1) % 3], hits[(y + 1) % 3]
        for j in range(n_chunks):
            summed[j] = current[j] or (y >= 1 and previous[j]) or (y + 1 < h and next_[j])
        a, b, ay = y_low[y], y_high[y], y_weight[y]
        wa = 1 - ay
        if a != a_row or b != b_row:
            a_row, b_row = a, b
            for x in range(w):
                c, d, ax = x_low[x], x_high[x], x_weight[x]
                level_a[x] = (1 - ax) * medians[a, c] + ax * medians[a, d]
                level_b[x] = (1 - ax) * medians[b, c] + ax * medians[b, d]
                sd_a[x] = (1 - ax) * sds[a, c] + ax * sds[a, d]
                sd_b[x] = (1 - ax) * sds[b, c] + ax * sds[b, d]
        noise_row = noise[y % 2]
        j = 0
        while j < n_chunks:  # runs of chunks
            if not summed[j]:
                j += 1
                continue
            k = j
            while k < n_chunks and summed[k]:
                k += 1
            xa, xb = j * CHUNK_PX, min(k * CHUNK_PX, w)
            for x in range(max(xa - 1, 0), min(xb + 1, w)):
                value = (raw[y, x] - offset) / gain
                e = value - (wa * level_a[x] + ay * level_b[x]) if np.isfinite(value) else np.nan
                cleaned[x] = e if np.isfinite(e) else 0.0
            for x in range(xa, xb):
                noise_row[x] = wa * sd_a[x] + ay * sd_b[x]
            _row_sums_within(cleaned, sums[y % 3], xa, xb)
            j = k
        if y >= 1:  # row y - 1's score: rows y - 2 (if any), y - 1 and y
            _score_chunks(sums, noise, previous, y - 1, h, z, row, score, first, last)
    _score_chunks(sums, noise, hits[(h - 1) % 3], h - 1, h, z, row, score, first, last)
    return peak


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _score_chunks(sums, noise, chunks, y, h, z, row, score, first, last):
    """Row ``y``'s score in the ``chunks`` marked, from the row sums of rows ``y - 1 .. y + 1``
    (``sums[row % 3]``); its span above ``z`` into ``first[y]``, ``last[y]`` and ``score[y]``."""
    w = row.size
    lo, hi = w, -1
    if y == 0:
        above, here, below, n_rows = sums[0], sums[1], sums[1], 2
    elif y == h - 1:
        above, here, below, n_rows = sums[(y - 1) % 3], sums[y % 3], sums[y % 3], 2
    else:
        above, here, below, n_rows = sums[(y - 1) % 3], sums[y % 3], sums[(y + 1) % 3], 3
    j = 0
    while j < chunks.size:
        if not chunks[j]:
            j += 1
            continue
        k = j
        while k < chunks.size and chunks[k]:
            k += 1
        xa, xb = j * CHUNK_PX, min(k * CHUNK_PX, w)
        _score_within(above, here, below, n_rows, noise[y % 2], row, xa, xb)
        for x in range(xa, xb):
            if row[x] > z:
                lo = min(lo, x)
                hi = x
        j = k
    first[y], last[y] = lo, hi
    if hi >= 0:
        out = score[y]
        for j in range(lo // CHUNK_PX, hi // CHUNK_PX + 1):
            if chunks[j]:
                for x in range(max(j * CHUNK_PX, lo), min((j + 1) * CHUNK_PX, hi + 1)):
                    out[x] = row[x]


@numba.njit(nogil=True, cache=True)
def _claim_region(
    raw,
    offset,
    gain,
    medians,
    sds,
    y_axis,
    x_axis,
    score,
    components,
    component_areas,
    flat,
    z,
    k,
    min_area,
    eight,
    claimed,
    stack,
    done,
    found,
    n_found,
):
    """:func:`_quarter_height_regions`' step for one candidate pixel (flat index ``flat``): its region,
    if it starts one, into ``found[n_found]`` (grown when full); returns ``found, n_found``."""
    h, w = score.shape
    y, x = flat // w, flat % w
    c = components[y, x]
    if c == 0 or claimed[y, x] != 0 or not (score[y, x] > z) or component_areas[c - 1] < min_area:
        return found, n_found
    peak = _excess_at(raw, offset, gain, medians, y, x, y_axis, x_axis)
    if not (peak > 0):
        return found, n_found
    if done[c] > 0:  # a further particle in this component must be a local maximum
        local_max = True
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = y + dy, x + dx
                if (dy or dx) and 0 <= yy < h and 0 <= xx < w and score[yy, xx] > score[y, x]:
                    local_max = False
        if not local_max:
            return found, n_found
    level = max(peak / k, _interpolated(sds, y, x, y_axis, x_axis))
    label = n_found + 1
    stack[0] = flat
    top = 1
    claimed[y, x] = label
    area = 0
    x0, y0, x1, y1 = x, y, x + 1, y + 1
    touches_other = False
    while top > 0:
        top -= 1
        here = stack[top]
        cy, cx = here // w, here % w
        area += 1
        x0, y0 = min(x0, cx), min(y0, cy)
        x1, y1 = max(x1, cx + 1), max(y1, cy + 1)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if not (dy or dx) or (not eight and dy and dx):
                    continue
                yy, xx = cy + dy, cx + dx
                if not (0 <= yy < h and 0 <= xx < w) or claimed[yy, xx] == label:
                    continue
                if not (_excess_at(raw, offset, gain, medians, yy, xx, y_axis, x_axis) > level):
                    continue
                other = claimed[yy, xx]
                if other == 0:
                    claimed[yy, xx] = label
                    stack[top] = yy * w + xx
                    top += 1
                elif other != label:
                    touches_other = True
    if (touches_other and done[c] > 0) or area < min_area:
        for yy in range(y0, y1):  # not a particle of its own (a hot pixel, a tail): release it
            for xx in range(x0, x1):
                if claimed[yy, xx] == label:
                    claimed[yy, xx] = 0
        return found, n_found
    done[c] += 1
    if n_found == found.shape[0]:
        grown = np.zeros((2 * found.shape[0], 8))
        grown[:n_found] = found
        found = grown
    row = found[n_found]
    row[0], row[1], row[2], row[3] = y, x, peak, area
    row[4], row[5], row[6], row[7] = x0, y0, x1, y1
    n_found += 1
    return found, n_found


@numba.njit(nogil=True, cache=True)
def _before(excess, i, j):
    """Whether candidate ``i`` comes before ``j``: higher excess first, NaN last, ties by index
    (the order of a stable sort of ``-excess``)."""
    a, b = excess[i], excess[j]
    if np.isnan(a) != np.isnan(b):
        return np.isnan(b)
    if not np.isnan(a) and a != b:
        return a > b
    return i < j


@numba.njit(nogil=True, cache=True)
def _sorted_candidates(excess, chosen):
    """``chosen`` (candidate indices, increasing) in :func:`_before`'s order, by a merge sort."""
    n = chosen.size
    items, spare = chosen.copy(), np.empty(n, np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid, hi = min(lo + width, n), min(lo + 2 * width, n)
            i, j, at = lo, mid, lo
            while i < mid and j < hi:
                if _before(excess, items[j], items[i]):
                    spare[at] = items[j]
                    j += 1
                else:
                    spare[at] = items[i]
                    i += 1
                at += 1
            spare[at : at + mid - i] = items[i:mid]
            at += mid - i
            spare[at : at + hi - j] = items[j:hi]
        items, spare = spare, items
        width *= 2
    return items


@numba.njit(nogil=True, cache=True)
def _heap_push(heap, size, excess, item):
    heap[size] = item
    at = size
    while at > 0:
        parent = (at - 1) // 2
        if not _before(excess, heap[at], heap[parent]):
            break
        heap[at], heap[parent] = heap[parent], heap[at]
        at = parent
    return size + 1


@numba.njit(nogil=True, cache=True)
def _heap_pop(heap, size, excess):
    item = heap[0]
    size -= 1
    heap[0] = heap[size]
    at = 0
    while True:
        left, right, least = 2 * at + 1, 2 * at + 2, at
        if left < size and _before(excess, heap[left], heap[least]):
            least = left
        if right < size and _before(excess, heap[right], heap[least]):
            least = right
        if least == at:
            return item, size
        heap[at], heap[least] = heap[least], heap[at]
        at = least


@numba.njit(nogil=True, cache=True)
def _quarter_height_regions(
    raw,
    offset,
    gain,
    medians,
    sds,
    y_axis,
    x_axis,
    score,
    components,
    component_areas,
    candidates,
    excess,
    z,
    k,
    min_area,
    eight,
    claimed,
    stack,
):
    """Each particle's own region: from the highest unclaimed pixel of each significant component
    of at least ``min_area`` pixels, the pixels connected to it whose excess exceeds ``peak / k``
    (and the noise SD, so that a faint region does not spread through the noise).

    A further maximum in a component (significant, a 3 x 3 maximum of ``score``) starts another
    particle unless its region runs into one already claimed (then it is the same blob).
    The candidates are taken highest excess first (ties in the order of ``candidates``, the
    components' pixels in raster order, with ``excess`` theirs: :func:`_excess_of`), but only those
    that can start a region are visited: each component's first, the 3 x 3 maxima of ``score``,
    and the rest of a component's only while it has no region (its first did not make one). The
    others would be passed over (a component with a region takes only maxima), so the regions are
    those of visiting them all, to the bit. The excess
    and the noise SD come from the raw frame and the tiles' levels (``medians``, ``sds``), as
    :func:`_local_maps` computes them (:func:`_excess_at`, :func:`_interpolated`).

    Returns, per region kept (area >= ``min_area``): peak row and column, peak excess, area,
    x0, y0, x1, y1 (half-open), in an (n, 8) float64 array; ``claimed`` (Y, X) int32 holds the
    region number (from 1) of each pixel (0 for none; a dropped region's pixels are released, so
    that a particle beside a hot pixel still claims them). Each pixel starts a region at most once.
    """
    h, w = score.shape
    n_components = component_areas.size
    found = np.zeros((4 * n_components + 8, 8))
    n_found = 0
    done = np.zeros(n_components + 1, np.int64)  # regions kept per component
    n = candidates.size
    first_of = np.full(n_components + 1, -1, np.int64)  # each component's first candidate
    primary = np.zeros(n, np.bool_)
    for i in range(n):
        flat = candidates[i]
        y, x = flat // w, flat % w
        c = components[y, x]
        if first_of[c] < 0 or _before(excess, i, first_of[c]):
            first_of[c] = i
        local_max = True
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = y + dy, x + dx
                if (dy or dx) and 0 <= yy < h and 0 <= xx < w and score[yy, xx] > score[y, x]:
                    local_max = False
        primary[i] = local_max
    for c in range(1, n_components + 1):
        if first_of[c] >= 0:
            primary[first_of[c]] = True
    # the other candidates, by component, for a component whose first makes no region
    others_start = np.zeros(n_components + 2, np.int64)
    for i in range(n):
        if not primary[i]:
            others_start[components[candidates[i] // w, candidates[i] % w] + 1] += 1
    for c in range(n_components + 1):
        others_start[c + 1] += others_start[c]
    others = np.empty(others_start[-1], np.int64)
    filled = others_start[:-1].copy()
    for i in range(n):
        if not primary[i]:
            c = components[candidates[i] // w, candidates[i] % w]
            others[filled[c]] = i
            filled[c] += 1
    queue = _sorted_candidates(excess, np.flatnonzero(primary))
    heap = np.empty(max(others.size, 1), np.int64)
    size = 0
    at = 0
    while at < queue.size or size > 0:
        if size > 0 and (at == queue.size or _before(excess, heap[0], queue[at])):
            i, size = _heap_pop(heap, size, excess)
        else:
            i = queue[at]
            at += 1
        flat = candidates[i]
        c = components[flat // w, flat % w]
        found, n_found = _claim_region(
            raw,
            offset,
            gain,
            medians,
            sds,
            y_axis,
            x_axis,
            score,
            components,
            component_areas,
            flat,
            z,
            k,
            min_area,
            eight,
            claimed,
            stack,
            done,
            found,
            n_found,
        )
        if i == first_of[c] and done[c] == 0 and component_areas[c - 1] >= min_area:
            for j in others[others_start[c] : others_start[c + 1]]:
                size = _heap_push(heap, size, excess, j)
    return found[:n_found]


class Workspace:
    """The full-frame scratch arrays of :func:`detect_frame`'s local threshold, kept from frame to
    frame of one shape (a 2048 x 2048 frame's cost 80 MB of fresh pages each time, faulted in at
    several ms). One per thread. The maps that must start at zero are cleared where the last frame
    wrote them (its candidates, its regions' boxes) when the next frame takes them, so that the
    last frame's ``labels`` stay valid until then.
    """

    def __init__(self) -> None:
        self.shape = None
        self.done = False

    def take(self, shape: tuple[int, int]):
        """score (zeros), components (zeros), claimed (zeros), stack, and the rows' spans (first,
        last) for a frame of ``shape``."""
        if self.shape != shape or not self.done:  # (a frame left unfinished: fresh arrays)
            height, width = shape
            # allocated by NumPy (huge pages where the system gives them: fewer page faults)
            self.score = np.zeros((height, width))  # only the spans above z are written
            self.components = np.zeros((height, width), np.int32)
            self.claimed = np.zeros((height, width), np.int32)
            self.stack = np.empty(height * width, np.int64)
            self.shape = shape
        else:
            clear_used(self.components, self.candidates, self.claimed, self.boxes, self.score, self.first, self.last)
        self.candidates = np.zeros(0, np.int64)
        self.boxes = np.zeros((0, 8))
        self.first, self.last = np.full(shape[0], shape[1], np.int64), np.full(shape[0], -1, np.int64)
        self.done = False  # until the frame's detection has noted all it wrote
        return self.score, self.components, self.claimed, self.stack, self.first, self.last


@numba.njit(nogil=True, cache=True)
def clear_used(components, candidates, claimed, found, score, first, last):
    """Zero ``components`` at the flat indices ``candidates``, ``claimed`` in the boxes of
    ``found`` (:func:`_quarter_height_regions`' rows) and ``score`` in the rows' spans
    ``first[y] .. last[y]``: all that a frame set in them."""
    w = components.shape[1]
    for y in range(first.size):
        for x in range(first[y], last[y] + 1):
            score[y, x] = 0.0
    for i in range(candidates.size):
        components[candidates[i] // w, candidates[i] % w] = 0
    for r in range(found.shape[0]):
        for y in range(int(found[r, 5]), int(found[r, 7])):
            for x in range(int(found[r, 4]), int(found[r, 6])):
                claimed[y, x] = 0


def local_arguments(raw: np.ndarray, params: Parameters) -> tuple:
    """The settings :func:`local_regions` takes after ``raw`` (a frame or frames of its type):
    ``offset, gain, tile, finite, z, k, min_area, eight, margin_px, exclude_edge``."""
    offset, gain = params.offset_adu, params.gain_adu_per_photon
    return (
        offset,
        gain,
        int(params.background_tile_px),
        finite_photons(raw, offset, gain),
        float(params.significance),
        float(params.k),
        int(params.min_area),
        params.connectivity == 8,
        -1 if params.margin_px is None else int(params.margin_px),
        bool(params.exclude_edge),
    )


@numba.njit(nogil=True, cache=True)
def local_regions(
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
):
    """:func:`_local_detection`'s steps in one compiled call (no Python between them): the tile
    levels, the score and its spans, the components, the regions and their ROIs.

    ``score``, ``components``, ``claimed``, ``stack``, ``first``, ``last``: a :class:`Workspace`'s
    maps (zeros where read). Returns :func:`_finish_regions`' arrays, whether any excess is finite,
    and the candidates and regions found (what :func:`clear_used` clears).
    """
    height, width = raw.shape
    medians, sds = _tile_levels(raw, offset, gain, tile, finite)
    y_axis, x_axis = _interpolation(height, medians.shape[0]), _interpolation(width, medians.shape[1])
    if finite and z >= 0 and min(height, width) >= 3 and np.isfinite(medians).all() and np.isfinite(sds).all():
        peak_raw = float(_sparse_maps_spans(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last))
        any_finite = True
    else:  # (the peak: found by _finish_regions)
        peak_raw = np.nan
        any_finite = _local_maps_spans(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last)
    # only the rows' spans above z are labelled (a few pixels around each particle), not the frame
    areas, _, _, _, _, candidates = _label_spans(score, 0.0, 1.0, z, eight, components, first, last)
    excess = _excess_of(raw, offset, gain, medians, y_axis, x_axis, candidates)
    found = _quarter_height_regions(
        raw,
        offset,
        gain,
        medians,
        sds,
        y_axis,
        x_axis,
        score,
        components,
        areas,
        candidates,
        excess,
        z,
        k,
        min_area,
        eight,
        claimed,
        stack,
    )
    regions = _finish_regions(raw, offset, gain, found, k, margin_px, exclude_edge, medians, sds, peak_raw)
    return regions, any_finite, candidates, found


def _local_detection(raw: np.ndarray, params: Parameters, workspace: Workspace | None = None) -> FrameDetection:
    """Step 1 with a threshold of each particle's own: see :func:`detect_frame`."""
    if workspace is None:
        workspace = Workspace()
    score, components, claimed, stack, first, last = workspace.take(raw.shape)
    regions, any_finite, workspace.candidates, workspace.boxes = local_regions(
        raw, *local_arguments(raw, params), score, components, claimed, stack, first, last
    )
    workspace.done = True
    rois, boxes, areas, touches, keep, roi_background, roi_threshold, levels = regions
    return FrameDetection(
        float(levels[0]),
        float(levels[2]) if any_finite else np.nan,
        float("nan"),
        rois,
        areas,
        touches,
        claimed,  # the labels: >= 0, int32
        (keep + 1).astype(np.int32),
        roi_background,
        roi_threshold,
        float(levels[1]),
        boxes,
    )


@numba.njit(nogil=True, cache=True)
def _finite_median(values):
    """The median of the finite entries of ``values`` (any shape), NaN if there are none."""
    flat = values.ravel()
    kept = flat[np.isfinite(flat)]
    if kept.size == 0:
        return np.nan
    return np.median(kept)


@numba.njit(nogil=True, cache=True)
def _finish_regions(raw, offset, gain, found, k, margin_px, exclude_edge, tile_medians, tile_sds, peak=np.nan):
    """The ROIs of :func:`_quarter_height_regions`' ``found`` rows, in one pass.

    Returns the kept regions' ROIs (grown by :func:`_grown_boxes`' margin, ``margin_px < 0`` for
    the PSF-scaled one) and own boxes, (n, 4) int64 ``x0, y0, x1, y1``; their areas, whether they
    touch the frame's edge, their row in ``found``, their background (the pixel at the peak less
    its excess, as the local maps interpolated it) and threshold ``b + excess / k``; and the
    frame's levels ``(median tile median, median tile SD, finite maximum)`` in photons. ``peak``:
    the frame's finite maximum in raw units when it is known (NaN: found here).
    """
    height, width = raw.shape
    n = found.shape[0]
    touches_all = np.empty(n, np.bool_)
    n_kept = 0
    for r in range(n):
        x0, y0, x1, y1 = int(found[r, 4]), int(found[r, 5]), int(found[r, 6]), int(found[r, 7])
        touches_all[r] = x0 == 0 or y0 == 0 or x1 == width or y1 == height
        if not (exclude_edge and touches_all[r]):
            n_kept += 1
    rois = np.empty((n_kept, 4), np.int64)
    boxes = np.empty((n_kept, 4), np.int64)
    areas = np.empty(n_kept, np.int64)
    touches = np.empty(n_kept, np.bool_)
    keep = np.empty(n_kept, np.int64)
    roi_background = np.empty(n_kept)
    roi_threshold = np.empty(n_kept)
    area_scale = np.pi * 2 * np.log(k)
    at = 0
    for r in range(n):
        if exclude_edge and touches_all[r]:
            continue
        x0, y0, x1, y1 = int(found[r, 4]), int(found[r, 5]), int(found[r, 6]), int(found[r, 7])
        if margin_px >= 0:
            g = margin_px
        else:
            g = max(int(np.rint(1.2 * np.sqrt(found[r, 3] / area_scale))), 1)
        rois[at, 0], rois[at, 1] = max(x0 - g, 0), max(y0 - g, 0)
        rois[at, 2], rois[at, 3] = min(x1 + g, width), min(y1 + g, height)
        boxes[at, 0], boxes[at, 1], boxes[at, 2], boxes[at, 3] = x0, y0, x1, y1
        areas[at] = int(found[r, 3])
        touches[at] = touches_all[r]
        keep[at] = r
        background = (raw[int(found[r, 0]), int(found[r, 1])] - offset) / gain - found[r, 2]
        roi_background[at] = background
        roi_threshold[at] = background + found[r, 2] / k
        at += 1
    if np.isnan(peak):  # not known yet
        peak = -np.inf
        for y in range(height):
            for x in range(width):
                value = raw[y, x]
                if np.isfinite(value) and value > peak:
                    peak = value
    levels = np.empty(3)
    levels[0] = _finite_median(tile_medians)
    levels[1] = _finite_median(tile_sds)
    levels[2] = (peak - offset) / gain if peak > -np.inf else np.nan
    return rois, boxes, areas, touches, keep, roi_background, roi_threshold, levels


def _grown_boxes(x0, y0, x1, y1, areas, params: Parameters, width: int, height: int) -> np.ndarray:
    """The boxes grown by the margin, clipped at the frame: ``margin_px`` pixels, or (None) a
    margin of 1.2 sigma, with sigma from each region's area (a Gaussian's ``peak / k`` contour
    encloses ``pi sigma^2 2 ln k``), which takes the box from about +-1.7 sigma to +-2.9 sigma."""
    if params.margin_px is not None:
        g = np.full(len(x0), params.margin_px, np.int64)
    else:
        sigma_px = np.sqrt(np.asarray(areas, np.float64) / (np.pi * 2 * np.log(params.k)))
        g = np.maximum(np.rint(1.2 * sigma_px), 1).astype(np.int64)
    return (
        np.column_stack(
            [np.maximum(x0 - g, 0), np.maximum(y0 - g, 0), np.minimum(x1 + g, width), np.minimum(y1 + g, height)]
        )
        .astype(np.int64)
        .reshape(-1, 4)
    )


def detect_frame(
    frame: np.ndarray, params: Parameters = DEFAULTS, workspace: Workspace | None = None
) -> FrameDetection:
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

    Notes
    -----
    ``params.threshold = "local"`` (the default) gives each particle its own quarter-height ROI:
    the background and its noise are followed tile by tile (``background_tile_px``), candidates
    are pixels whose 3 x 3 mean stands ``significance`` noise SDs above the local background,
    and each particle's ROI is the box of the pixels connected to its peak above
    ``b + (peak - b) / k``, with ``b`` the local background. ``"global"`` (or an absolute
    threshold) is the paper's: one ``t = b + (m - b) / k`` for the whole frame. The boxes grow by
    ``margin_px``, or by a margin scaled to the PSF when it is None.

    A :class:`Workspace` (one per thread) keeps the local threshold's full-frame scratch arrays
    from one call to the next; the ``labels`` of a detection made with it are valid only until
    the workspace's next frame.
    """
    raw = native_frame(frame)
    if raw.ndim != 2:
        raise InputError(f"detect_frame takes one frame (Y, X); this array has shape {raw.shape}")
    if params.threshold == "local" and params.absolute_threshold is None:
        return _local_detection(raw, params, workspace)
    offset, gain = params.offset_adu, params.gain_adu_per_photon
    b, m, t = _raw_levels(raw, offset, gain, params)
    if params.hot_pixel_factor is not None and np.isfinite(m) and m > b:
        m_clean = _maximum_without_hot_pixels(raw, offset, gain, b, params.hot_pixel_factor)
        if m_clean < m:
            m = m_clean
            t = threshold(b, m, params)
    height, width = raw.shape
    empty_labels = np.zeros(raw.shape, np.int32)
    empty = FrameDetection(
        b,
        m,
        t,
        np.zeros((0, 4), np.int64),
        np.zeros(0, np.int64),
        np.zeros(0, bool),
        empty_labels,
        np.zeros(0, np.int32),
        np.zeros(0),
        np.zeros(0),
    )
    if not np.isfinite(t) or (params.absolute_threshold is None and m <= b):
        return empty
    labels = np.zeros(raw.shape, np.int32)
    areas, x0, y0, x1, y1, _ = _label_above(raw, offset, gain, t, params.connectivity == 8, labels)
    keep = np.flatnonzero(areas >= params.min_area)
    opened_labels = (keep + 1).astype(np.int32)
    touches = (x0[keep] == 0) | (y0[keep] == 0) | (x1[keep] == width) | (y1[keep] == height)
    if params.exclude_edge:
        keep, touches = keep[~touches], touches[~touches]
    rois = _grown_boxes(x0[keep], y0[keep], x1[keep], y1[keep], areas[keep], params, width, height)
    n = len(rois)
    boxes = np.column_stack([x0[keep], y0[keep], x1[keep], y1[keep]]).astype(np.int64).reshape(-1, 4)
    return FrameDetection(
        b,
        m,
        t,
        rois,
        areas[keep].astype(np.int64),
        touches.astype(bool),
        labels,
        opened_labels,
        np.full(n, b),
        np.full(n, t),
        boxes=boxes,
    )
