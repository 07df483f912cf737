"""Eq. (4), the seed of every fit: one compiled function behind the three ways the package seeds."""

import importlib

import numpy as np
import pytest

from napari_mems_kin import simulate
from napari_mems_kin.localization.detection import median_in_place
from napari_mems_kin.localization.seed import default_initial, eq4_sigma, initial_estimate

localize_module = importlib.import_module(
    "napari_mems_kin.localization.localizer"
)  # the package's ``localize`` is the function


def spots(n_positions=3, box=15):
    """(n, box, box) float64 photons around simulated particles (no drift, no transients)."""
    stack, truth = simulate(
        "paper", n_positions=n_positions, seed=4, jitter_nm=0.0, rotation_jitter_urad=0.0, n_transients=0
    )
    half = box // 2
    out = []
    for row in truth.particles.itertuples():
        cx, cy = int(round(row.x_px)), int(round(row.y_px))
        out.append(stack[row.frame, cy - half : cy + half + 1, cx - half : cx + half + 1])
    return np.asarray(out, np.float64)


def border_median(roi):
    return np.median(np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]]))


def cut_seeds(frame, boxes, background, threshold, offset=0.0, gain=1.0):
    """Seeds and pixels as ``localize`` makes them while cutting ROIs out of a frame."""
    sizes = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    pixel_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n = len(boxes)
    seeds, pixels = np.empty((n, 5)), np.empty(pixel_offsets[-1])
    saturated, nonfinite = np.empty(n, bool), np.empty(n, bool)
    integer = np.issubdtype(frame.dtype, np.integer)
    backgrounds, thresholds = np.full(len(boxes), float(background)), np.full(len(boxes), float(threshold))
    localize_module._cut_rois(
        frame,
        offset,
        gain,
        boxes,
        backgrounds,
        thresholds,
        np.inf,
        integer,
        np.inf,
        pixel_offsets,
        pixels,
        seeds,
        saturated,
        nonfinite,
    )
    return seeds, pixels, pixel_offsets


def test_initial_estimate_is_eq_4():
    roi = np.full((9, 11), 10.0)
    roi[4, 6] = 110.0
    a1, sigma1, x1, y1, c1 = initial_estimate(roi, background=10.0, threshold=35.0)
    assert (a1, x1, y1, c1) == (100.0, 6.0, 4.0, 10.0)
    assert sigma1 == pytest.approx((11 + 9 + 2) / (4 * np.sqrt(4 * np.log(110.0 / 25.0))))


def test_eq4_sigma_falls_back_to_the_box_where_the_log_is_undefined():
    assert eq4_sigma(100.0, 10.0, 10.0, 11, 9) == (11 + 9 + 2) / 8  # t = b
    assert eq4_sigma(100.0, 10.0, 5.0, 11, 9) == (11 + 9 + 2) / 8  # t < b
    assert eq4_sigma(-20.0, 10.0, 15.0, 11, 9) == (11 + 9 + 2) / 8  # (A1 + b) / (t - b) <= 1


def test_the_first_maximum_in_raster_order_is_the_centre():
    roi = np.zeros((6, 7))
    roi[4, 1] = roi[2, 5] = 9.0  # a tie: (5, 2) comes first row by row
    roi[0, 0] = np.nan  # never counts as the maximum
    assert tuple(initial_estimate(roi, 1.0, 3.0)[2:4]) == (5.0, 2.0)
    assert tuple(default_initial(np.nan_to_num(roi)[None])[0, 2:4]) == (5.0, 2.0)


def test_initial_estimate_localize_and_border_seeds_agree_given_the_same_b_and_t():
    """The same ROI with the same b and t gets the same seed, bit for bit, on all three paths:
    :func:`initial_estimate`, ``localize`` (seeding while it cuts the ROI out of the frame) and
    :func:`default_initial` (b the border median, t = b + (max - b) / k)."""
    rois = spots()[:6]
    k = 4.0
    frame = np.zeros((20, 20 * len(rois)))
    boxes = np.array([[20 * i + 2, 3, 20 * i + 17, 18] for i in range(len(rois))], np.int64)
    for roi, (x0, y0, x1, y1) in zip(rois, boxes):
        frame[y0:y1, x0:x1] = roi
    border = default_initial(rois, k)
    for i, roi in enumerate(rois):
        b = border_median(roi)
        t = b + (roi.max() - b) / k
        python = initial_estimate(roi, b, t)
        localized, pixels, offsets = cut_seeds(frame, boxes[i : i + 1], b, t)
        np.testing.assert_array_equal(pixels, roi.ravel())
        np.testing.assert_array_equal(localized[0], python)
        np.testing.assert_array_equal(border[i], python)


def test_localize_seeds_the_converted_pixels():
    """``localize`` seeds from (raw - offset) / gain, with the frame's b and t, as initial_estimate does."""
    rois = spots()
    frame = np.zeros((40, 50), np.uint16)
    frame[3:18, 5:20] = rois[0]
    frame[20:35, 30:45] = rois[1]
    boxes = np.array([[5, 3, 20, 18], [30, 20, 45, 35]], np.int64)
    seeds, pixels, offsets = cut_seeds(frame, boxes, 3.0, 40.0, offset=100.0, gain=2.0)
    for r, (x0, y0, x1, y1) in enumerate(boxes):
        photons = (frame[y0:y1, x0:x1] - 100.0) / 2.0
        np.testing.assert_array_equal(seeds[r], initial_estimate(photons, 3.0, 40.0))
        np.testing.assert_array_equal(pixels[offsets[r] : offsets[r + 1]], photons.ravel())


def test_border_seeds_are_eq_4_with_the_border_median():
    rois = spots()
    for roi, seed in zip(rois, default_initial(rois)):
        b = border_median(roi)
        np.testing.assert_array_equal(seed, initial_estimate(roi, b, b + (roi.max() - b) / 4))
    small = spots(box=5)[:4, :2, :]  # under 3 rows: b is the median of all pixels
    for roi, seed in zip(small, default_initial(small)):
        b = np.median(roi)
        np.testing.assert_array_equal(seed, initial_estimate(roi, b, b + (roi.max() - b) / 4))
    assert default_initial(np.zeros((0, 7, 7))).shape == (0, 5)


def test_quickselect_median_is_numpy_median():
    rng = np.random.default_rng(0)
    for n in [*range(1, 40), 56, 101]:
        for trial in range(50):
            values = rng.integers(0, 5, n).astype(float) if trial % 2 else rng.random(n)
            assert median_in_place(values.copy()) == np.median(values)


def test_initial_estimate_wants_one_roi():
    with pytest.raises(ValueError, match=r"\(h, w\)"):
        initial_estimate(np.zeros((2, 7, 7)), 0.0, 1.0)
