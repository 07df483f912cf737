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
from scipy import ndimage

from .errors import InputError

__all__ = ["DetectionParameters", "FrameDetection", "detect_frame", "frame_levels"]


@dataclass(frozen=True)
class DetectionParameters:
    """Parameters of Step 1.

    Attributes
    ----------
    k : float
        Threshold constant, ``t = b + (m - b) / k`` (the paper's k = 4).
    min_area : int
        Area opening: keep connected components of at least this many pixels.
    connectivity : {4, 8}
        Neighbourhood of the connected components.
    background : {"median", "mean", "mode"}
        How the background ``b`` of a frame is estimated.
    absolute_threshold : float or None
        Use this threshold (in the frame's units) instead of ``b + (m - b) / k``.
    margin_px : int
        Pixels added around each bounding box (clipped at the frame edge).
    exclude_edge : bool
        Drop ROIs whose component touches the frame edge (otherwise they are kept and flagged).
    """

    k: float = 4.0
    min_area: int = 9
    connectivity: int = 8
    background: str = "median"
    absolute_threshold: float | None = None
    margin_px: int = 0
    exclude_edge: bool = False

    def __post_init__(self) -> None:
        if not self.k > 0:
            raise InputError(f"k = {self.k}: the threshold constant must be positive (the paper uses 4)")
        if self.min_area < 1:
            raise InputError(f"min_area = {self.min_area}: keep components of at least 1 pixel")
        if self.connectivity not in (4, 8):
            raise InputError(f"connectivity = {self.connectivity}: choose 4 or 8")
        if self.background not in ("median", "mean", "mode"):
            raise InputError(f"background = {self.background!r}: choose median, mean or mode")
        if self.margin_px < 0:
            raise InputError(f"margin_px = {self.margin_px}: must be 0 or more")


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
    mask : ndarray, (Y, X) bool
        The mask after the area opening.
    """

    background: float
    maximum: float
    threshold: float
    rois: np.ndarray
    areas: np.ndarray
    touches_edge: np.ndarray
    mask: np.ndarray

    @property
    def n_rois(self) -> int:
        return len(self.rois)


def _mode(frame: np.ndarray) -> float:
    values = frame[np.isfinite(frame)]
    low, high = np.percentile(values, [0.5, 99.5])
    if high <= low:
        return float(low)
    counts, edges = np.histogram(values, bins=256, range=(low, high))
    peak = int(np.argmax(counts))
    return float(0.5 * (edges[peak] + edges[peak + 1]))


def frame_levels(frame: np.ndarray, params: DetectionParameters = DetectionParameters()) -> tuple[float, float, float]:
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
    t = float(params.absolute_threshold) if params.absolute_threshold is not None else b + (m - b) / params.k
    return b, m, t


_STRUCTURE = {4: ndimage.generate_binary_structure(2, 1), 8: ndimage.generate_binary_structure(2, 2)}


def detect_frame(frame: np.ndarray, params: DetectionParameters = DetectionParameters()) -> FrameDetection:
    """Step 1 on one frame.

    Parameters
    ----------
    frame : ndarray, (Y, X)
        Pixel values, float64. Non-finite pixels never enter the mask.
    params : DetectionParameters

    Returns
    -------
    FrameDetection
        An all-constant frame, or one with nothing above threshold, gives no ROIs.
    """
    b, m, t = frame_levels(frame, params)
    height, width = frame.shape
    empty = FrameDetection(b, m, t, np.zeros((0, 4), np.int64), np.zeros(0, np.int64), np.zeros(0, bool),
                           np.zeros(frame.shape, bool))
    if not np.isfinite(t) or (params.absolute_threshold is None and m <= b):
        return empty
    with np.errstate(invalid="ignore"):
        mask = frame > t
    labels, n = ndimage.label(mask, structure=_STRUCTURE[params.connectivity])
    if n == 0:
        return empty
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    slices = ndimage.find_objects(labels)
    keep = np.flatnonzero(areas >= params.min_area)
    rois, kept_areas, edge = [], [], []
    for index in keep:
        ys, xs = slices[index]
        touches = ys.start == 0 or xs.start == 0 or ys.stop == height or xs.stop == width
        if touches and params.exclude_edge:
            continue
        g = params.margin_px
        rois.append((max(xs.start - g, 0), max(ys.start - g, 0), min(xs.stop + g, width), min(ys.stop + g, height)))
        kept_areas.append(areas[index])
        edge.append(touches)
    opened = np.isin(labels, keep + 1)
    if not rois:
        return FrameDetection(b, m, t, empty.rois, empty.areas, empty.touches_edge, opened)
    return FrameDetection(b, m, t, np.asarray(rois, np.int64), np.asarray(kept_areas, np.int64),
                          np.asarray(edge, bool), opened)
