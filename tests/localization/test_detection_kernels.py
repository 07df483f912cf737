"""The local threshold's fast kernels (issue 28) against the plain computations they replace, to the
bit: tile levels sampled row by row and summed four tiles at a time, the score computed only where
a bound on the raw sums lets it exceed ``z``, and the regions visited from the candidates that can
start one."""

import numba
import numpy as np
import pytest

from napari_mems_kin.localization import detection as d


def _frame(rng, shape, dtype, hot=True):
    """Poisson counts over a sloping background with a few spots of unequal brightness and width, a
    close pair, and (``hot``) some hot pixels."""
    h, w = shape
    yy, xx = np.mgrid[:h, :w]
    rate = np.clip(rng.uniform(0, 150) + rng.uniform(-1, 1) * xx + rng.uniform(-1, 1) * yy, 0, None)
    for _ in range(int(rng.integers(0, 8))):
        cy, cx, sigma, amplitude = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(0.7, 4), rng.uniform(5, 6000)
        rate = rate + amplitude * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma**2))
        if rng.random() < 0.3:
            dy, dx = rng.uniform(1, 4, 2)
            rate = rate + 0.6 * amplitude * np.exp(-((yy - cy - dy) ** 2 + (xx - cx - dx) ** 2) / (2 * sigma**2))
    counts = rng.poisson(rate).astype(np.float64)
    if hot:
        n = int(rng.integers(1, 12))
        counts[rng.integers(0, h, n), rng.integers(0, w, n)] = rng.integers(200, 60000, n)
    if np.dtype(dtype).kind == "f":
        counts[rng.random(shape) < 0.01] = np.nan
        return counts.astype(dtype)
    info = np.iinfo(dtype)
    return np.clip(counts, info.min, info.max).astype(dtype)


@numba.njit(cache=True)
def _clipped_median_sd(values, n, deviations):
    """The plain computation, one tile at a time (what the tile statistics were before issue 28):
    the median of ``values[:n]``, the clipping window 3 SD from the MAD, and the SD of the values
    within it (divided by 0.9866), summed in their order; reorders ``values``."""
    median = d._median_of(values[:n])
    for i in range(n):
        deviations[i] = abs(values[i] - median)
    window = 3 * 1.4826 * d._median_of(deviations[:n])
    if not window > 0:  # more than half the values equal: no clipping (the SD of them all)
        window = np.inf
    m = 0
    total = 0.0
    for i in range(n):
        if abs(values[i] - median) <= window:
            values[m] = values[i]
            total += values[i]
            m += 1
    if m < 2:
        return median, 0.0
    mean = total / m
    squares = 0.0
    for i in range(m):
        squares += (values[i] - mean) ** 2
    return median, np.sqrt(squares / (m - 1)) / 0.9866


def _reference_tile_levels(raw, offset, gain, tile):
    """Tile by tile: the samples on the grid, the finite ones, then the clipped median and SD."""
    h, w = raw.shape
    ny, nx = max(1, h // tile), max(1, w // tile)
    step = max(1, min(h // ny, w // nx) // 16)
    medians, sds = np.full((ny, nx), np.nan), np.full((ny, nx), np.nan)
    for ty in range(ny):
        for tx in range(nx):
            block = raw[ty * h // ny : (ty + 1) * h // ny : step, tx * w // nx : (tx + 1) * w // nx : step]
            values = (block.astype(np.float64) - offset) / gain
            values = values[np.isfinite(values)].ravel()
            if values.size:
                medians[ty, tx], sds[ty, tx] = _clipped_median_sd(values, values.size, np.empty(values.size))
    return medians, sds


CASES = [(np.uint16, 0.0, 1.0), (np.uint16, 100.0, 2.3), (np.uint8, 3.5, 0.45), (np.int16, -20.0, 1.0)]


@pytest.mark.parametrize("dtype, offset, gain", CASES + [(np.float32, 0.0, 1.0), (np.float64, 10.0, 2.3)])
def test_tile_levels_are_the_per_tile_computation_to_the_bit(dtype, offset, gain):
    rng = np.random.default_rng(11)
    for _ in range(40):
        shape = (int(rng.integers(3, 150)), int(rng.integers(3, 150)))
        raw = _frame(rng, shape, dtype)
        tile = int(rng.choice([4, 5, 8, 16, 32, 33, 48, 64]))
        medians, sds = d.tile_levels(raw, offset, gain, tile)
        expected_medians, expected_sds = _reference_tile_levels(raw, offset, gain, tile)
        np.testing.assert_array_equal(medians, expected_medians)
        np.testing.assert_array_equal(sds, expected_sds)


def _maps(kernel, raw, offset, gain, tile, z):
    h, w = raw.shape
    medians, sds = d.tile_levels(raw, offset, gain, tile)
    y_axis, x_axis = d._interpolation(h, medians.shape[0]), d._interpolation(w, medians.shape[1])
    score, first, last = np.zeros((h, w)), np.empty(h, np.int64), np.empty(h, np.int64)
    returned = kernel(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last)
    return returned, score, first, last


@pytest.mark.parametrize("dtype, offset, gain", CASES)
def test_sparse_score_gives_the_full_pass_spans_and_scores_to_the_bit(dtype, offset, gain):
    """The same spans and the same scores above z; inside a span a pixel is its score or 0 (a chunk
    left unscored), outside it 0; and the frame's maximum."""
    rng = np.random.default_rng(12)
    n_spans = 0
    for _ in range(60):
        shape = (int(rng.integers(3, 200)), int(rng.integers(3, 200)))
        raw = _frame(rng, shape, dtype)
        tile, z = int(rng.choice([4, 7, 16, 32])), float(rng.choice([1.0, 2.0, 6.0, 12.0]))
        _, full, first, last = _maps(d._local_maps_spans, raw, offset, gain, tile, z)
        peak, sparse, sparse_first, sparse_last = _maps(d._sparse_maps_spans, raw, offset, gain, tile, z)
        assert peak == raw.max()
        np.testing.assert_array_equal(sparse_first, first)
        np.testing.assert_array_equal(sparse_last, last)
        above = full > z
        np.testing.assert_array_equal(sparse > z, above)
        np.testing.assert_array_equal(sparse[above].view(np.int64), full[above].view(np.int64))
        assert np.all((sparse == 0) | (sparse == full))
        columns = np.arange(shape[1])
        inside = (columns >= first[:, None]) & (columns <= last[:, None])
        assert np.all(sparse[~inside] == 0)
        n_spans += int((last >= first).sum())
    assert n_spans > 500  # the frames had particles to find


def test_regions_from_the_candidates_that_can_start_one_are_those_of_visiting_all():
    """Visiting each component's first candidate, the score's maxima, and a component's others only
    while it has no region gives the regions and claims of visiting every candidate in order of
    excess (hot pixels and faint tails make regions that are dropped, pairs make second maxima)."""
    rng = np.random.default_rng(13)
    n_regions = 0
    for trial in range(80):
        shape = (int(rng.integers(3, 120)), int(rng.integers(3, 120)))
        raw = _frame(rng, shape, [np.uint16, np.float64][trial % 2])
        offset, gain, z, k = 0.0, 1.0, float(rng.choice([2.0, 4.0, 6.0])), 4.0
        min_area, eight = int(rng.choice([1, 3, 6])), bool(trial % 3)
        h, w = shape
        medians, sds = d.tile_levels(raw, offset, gain, 8)
        y_axis, x_axis = d._interpolation(h, medians.shape[0]), d._interpolation(w, medians.shape[1])
        score, first, last = np.zeros(shape), np.empty(h, np.int64), np.empty(h, np.int64)
        d._local_maps_spans(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last)
        components = np.zeros(shape, np.int32)
        areas, *_, candidates = d._label_spans(score, 0.0, 1.0, z, eight, components, first, last)
        excess = d._excess_of(raw, offset, gain, medians, y_axis, x_axis, candidates)
        common = (raw, offset, gain, medians, sds, y_axis, x_axis, score, components, areas)
        claimed, stack = np.zeros(shape, np.int32), np.empty(h * w, np.int64)
        found = d._quarter_height_regions(*common, candidates, excess, z, k, min_area, eight, claimed, stack)
        expected_claimed = np.zeros(shape, np.int32)
        done = np.zeros(areas.size + 1, np.int64)
        expected, n_found = np.zeros((4 * areas.size + 8, 8)), 0
        for flat in candidates[np.argsort(-excess, kind="stable")]:
            expected, n_found = d._claim_region(
                *common, flat, z, k, min_area, eight, expected_claimed, stack, done, expected, n_found
            )
        np.testing.assert_array_equal(found, expected[:n_found])
        np.testing.assert_array_equal(claimed, expected_claimed)
        n_regions += n_found
    assert n_regions > 100


@pytest.mark.parametrize("eight", [False, True])
def test_labels_of_runs_are_scipys(eight):
    """Labelling a row's runs at once gives scipy's components, numbered in raster order of their
    first pixel, with their areas and boxes: random masks of every density (runs that end at a row's
    end and go on at the next row's start, diagonal chains, U shapes joined late)."""
    from scipy import ndimage

    rng = np.random.default_rng(14)
    structure = ndimage.generate_binary_structure(2, 2 if eight else 1)
    n_components = 0
    for _ in range(120):
        shape = (int(rng.integers(1, 40)), int(rng.integers(1, 40)))
        mask = rng.random(shape) < rng.uniform(0.05, 0.8)
        expected, n = ndimage.label(mask, structure=structure)
        labels = np.zeros(shape, np.int32)
        area, x0, y0, x1, y1, flat = d._label_listed(np.flatnonzero(mask), eight, labels)
        np.testing.assert_array_equal(labels, expected)
        np.testing.assert_array_equal(area, np.bincount(expected.ravel(), minlength=n + 1)[1:])
        boxes = ndimage.find_objects(expected)
        np.testing.assert_array_equal(
            np.c_[x0, y0, x1, y1], [(b[1].start, b[0].start, b[1].stop, b[0].stop) for b in boxes] or np.zeros((0, 4))
        )
        score = np.where(mask, 2.0, 0.0)
        spans = np.zeros(shape, np.int32)
        first, last = np.zeros(shape[0], np.int64), np.full(shape[0], shape[1] - 1, np.int64)
        d._label_spans(score, 0.0, 1.0, 1.0, eight, spans, first, last)
        np.testing.assert_array_equal(spans, expected)
        n_components += n
    assert n_components > 1000
