"""Step 1: threshold, area opening and bounding boxes, against scipy.ndimage as the reference."""

import numpy as np
import pytest
from scipy import ndimage

from napari_mems_kin.config.parameters import Parameters
from napari_mems_kin.errors import InputError
from napari_mems_kin.localization.detection import detect_frame, frame_levels

#: the paper's Step 1: one global threshold and its tight quarter-height boxes
PAPER = dict(threshold="global", margin_px=0)


def paper(**changes) -> Parameters:
    return Parameters(**{**PAPER, **changes})


def reference_detection(frame, params):
    """The method written the plain way: median, t = b + (m - b) / k, scipy label, find_objects."""
    b, m = np.median(frame), frame.max()
    t = b + (m - b) / params.k
    structure = ndimage.generate_binary_structure(2, 2 if params.connectivity == 8 else 1)
    labels, n = ndimage.label(frame > t, structure=structure)
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    boxes = []
    for index, (ys, xs) in enumerate(ndimage.find_objects(labels)):
        if areas[index] >= params.min_area:
            boxes.append((xs.start, ys.start, xs.stop, ys.stop, areas[index]))
    return b, t, np.array(boxes, np.int64).reshape(-1, 5)


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.int16, np.float32, np.float64])
def test_components_and_boxes_match_scipy(connectivity, dtype):
    rng = np.random.default_rng(connectivity)
    # blobs of every shape: smoothed noise thresholded at a quarter of the way to its peak
    frame = ndimage.gaussian_filter(rng.random((97, 131)), 1.5) * 200
    frame = frame.astype(dtype)
    params = paper(connectivity=connectivity, min_area=4)
    found = detect_frame(frame, params)
    b, t, boxes = reference_detection(frame.astype(np.float64), params)
    assert found.background == pytest.approx(b, abs=1e-9)
    assert found.threshold == pytest.approx(t, abs=1e-9)
    assert len(boxes) > 5
    np.testing.assert_array_equal(found.rois, boxes[:, :4])
    np.testing.assert_array_equal(found.areas, boxes[:, 4])
    structure = ndimage.generate_binary_structure(2, 2 if connectivity == 8 else 1)
    reference_mask = ndimage.label(frame.astype(np.float64) > t, structure=structure)[0]
    keep = np.flatnonzero(np.bincount(reference_mask.ravel())[1:] >= 4) + 1
    np.testing.assert_array_equal(found.mask, np.isin(reference_mask, keep))


@pytest.mark.parametrize("shape", [(10, 10), (9, 11), (1, 7)])
def test_histogram_median_is_numpy_median(shape):
    rng = np.random.default_rng(3)
    for dtype, high in [(np.uint8, 255), (np.uint16, 65535), (np.int16, 3000)]:
        frame = rng.integers(-3000 if dtype == np.int16 else 0, high, size=shape).astype(dtype)
        found = detect_frame(
            frame, paper(hot_pixel_factor=None, camera_offset_adu=100.0, camera_gain_adu_per_photon=2.5)
        )
        b, m, t = frame_levels((frame.astype(np.float64) - 100.0) / 2.5)
        assert (found.background, found.maximum, found.threshold) == pytest.approx((b, m, t), abs=1e-9)


def test_threshold_is_a_quarter_of_the_way_to_the_peak_and_area_opening_keeps_nine():
    frame = np.zeros((40, 40))
    frame[5:8, 5:8] = 100.0  # 9 px: kept
    frame[20:22, 20:24] = 100.0  # 8 px: opened away
    frame[30, 30] = 26.0  # above t = 0 + 100 / 4 = 25 but alone
    found = detect_frame(frame, paper())
    assert found.threshold == 25.0
    np.testing.assert_array_equal(found.rois, [[5, 5, 8, 8]])
    assert found.mask.sum() == 9
    # 8-connected: a diagonal chain of 9 pixels is one component, 4-connected it is nine
    chain = np.zeros((20, 20))
    chain[np.arange(9) + 2, np.arange(9) + 2] = 100.0
    assert detect_frame(chain, paper()).n_rois == 1
    assert detect_frame(chain, paper(connectivity=4)).n_rois == 0


def test_margin_edge_and_absolute_threshold():
    frame = np.zeros((30, 30))
    frame[0:3, 10:13] = 100.0  # touches the top edge
    frame[14:17, 14:17] = 100.0
    found = detect_frame(frame, paper(margin_px=4))
    np.testing.assert_array_equal(found.rois, [[6, 0, 17, 7], [10, 10, 21, 21]])
    np.testing.assert_array_equal(found.touches_edge, [True, False])
    kept = detect_frame(frame, paper(exclude_edge=True))
    np.testing.assert_array_equal(kept.rois, [[14, 14, 17, 17]])
    assert detect_frame(frame, paper(absolute_threshold=150.0)).n_rois == 0


def test_constant_nan_and_wrong_shapes():
    assert detect_frame(np.full((20, 20), 7, np.uint16), paper()).n_rois == 0
    frame = np.zeros((20, 20))
    frame[5:8, 5:8] = 100.0
    frame[0, 0] = np.nan
    frame[15, 15] = np.inf
    found = detect_frame(frame, paper())
    np.testing.assert_array_equal(found.rois, [[5, 5, 8, 8]])
    assert detect_frame(np.full((5, 5), np.nan), paper()).n_rois == 0
    with pytest.raises(InputError, match="one frame"):
        detect_frame(np.zeros((2, 5, 5)), paper())
    # a big-endian frame as TIFF readers may give
    assert detect_frame(frame[None].astype(">f8")[0], paper()).n_rois == 1


def test_a_hot_pixel_does_not_set_the_maximum():
    y, x = np.mgrid[0:40, 0:40]
    frame = 15 + 3000 * np.exp(-((x - 20) ** 2 + (y - 20) ** 2) / (2 * 3.4**2))
    frame[5, 5] = 60000.0  # a hot pixel
    found = detect_frame(frame, paper())
    assert found.maximum == pytest.approx(frame[20, 20]) and found.n_rois == 1
    assert detect_frame(frame, paper(hot_pixel_factor=None)).n_rois == 0  # the paper's plain max
    # a real PSF's peak is never taken for a hot pixel, even at sigma = 1 px
    narrow = 15 + 3000 * np.exp(-((x - 20) ** 2 + (y - 20) ** 2) / 2.0)
    assert detect_frame(narrow, paper(min_area=4)).maximum == narrow.max()


def gaussian_frame(particles, shape=(200, 260), background=None, sigma_px=3.4, seed=0):
    """A Poisson frame of Gaussian spots: particles is [(x, y, photons)], background (Y, X) or a number."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    expected = np.full(shape, 15.0) if background is None else np.broadcast_to(background, shape).astype(float)
    expected = expected.copy()
    for x, y, photons in particles:
        expected += photons / (2 * np.pi * sigma_px**2) * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma_px**2))
    return rng.poisson(expected).astype(np.uint16), expected


def test_local_threshold_finds_unequal_particles_under_gradients():
    """Brightness over 20x, illumination +-30 % and background +-50 % across the frame: every
    particle gets its own quarter-height ROI, while the paper's global threshold loses the dim ones."""
    shape = (200, 260)
    xs = np.linspace(30, 230, 8)
    photons = 257000 * 20.0 ** np.linspace(-1, 0, 8)  # 12 850 to 257 000 photons
    illumination = 1 + 0.3 * (2 * xs / shape[1] - 1)
    particles = [(x, 60 + 80 * (i % 2), n * g) for i, (x, n, g) in enumerate(zip(xs, photons, illumination))]
    yy = np.mgrid[: shape[0], : shape[1]][0]
    background = 15.0 * (1 + 0.5 * (2 * yy / shape[0] - 1))
    frame, expected = gaussian_frame(particles, shape, background)
    found = detect_frame(frame, Parameters(margin_px=0))
    assert found.n_rois == len(particles)
    centres = np.column_stack(
        [(found.rois[:, 0] + found.rois[:, 2] - 1) / 2, (found.rois[:, 1] + found.rois[:, 3] - 1) / 2]
    )
    for x, y, _ in particles:
        assert np.min(np.hypot(centres[:, 0] - x, centres[:, 1] - y)) < 1.5
    # each box is the particle's own quarter-height contour: the same size for dim and bright
    sizes = found.rois[:, 2] - found.rois[:, 0]
    assert sizes.max() - sizes.min() <= 2
    # the local background at each peak follows the gradient
    for (_, y0, _, y1), b in zip(found.rois, found.roi_background):
        y = (y0 + y1) // 2
        assert b == pytest.approx(background[y, 0], abs=1.5)
    assert detect_frame(frame, paper()).n_rois < len(particles)  # the global threshold loses the dim ones


def test_local_threshold_on_noise_only_and_bad_pixels():
    rng = np.random.default_rng(1)
    blank = rng.poisson(15, (50, 400, 400)).astype(np.uint16)
    assert sum(detect_frame(f).n_rois for f in blank) == 0  # no false particle in 8 Mpx of noise
    frame, _ = gaussian_frame([(60, 50, 50000.0), (150, 120, 50000.0)])
    bad = frame.astype(np.float64)
    bad[50, 60] = np.nan  # a bad pixel at a peak: the particle is still found
    bad[10, 10] = 1e6  # a hot pixel is too small to be a particle
    found = detect_frame(bad)
    assert found.n_rois == 2
    assert detect_frame(np.full((40, 40), 7, np.uint16)).n_rois == 0
    assert detect_frame(np.full((40, 40), np.nan)).n_rois == 0


def test_margin_scales_with_the_psf():
    for sigma_px in (1.0, 3.4):
        frame, _ = gaussian_frame([(100, 100, 100000.0)], sigma_px=sigma_px)
        found = detect_frame(frame)
        half_width = (found.rois[0, 2] - found.rois[0, 0]) / 2
        assert 2.4 * sigma_px <= half_width <= 3.6 * sigma_px + 1


def test_a_hot_pixel_beside_a_particle_does_not_hide_it():
    for offset_px in (0, 1, 3, 5):
        frame, _ = gaussian_frame([(30, 30, 100000.0)], shape=(60, 60))
        frame = frame.astype(np.float64)
        frame[30, 30 + offset_px] += 5000  # a hot pixel or a cosmic ray, on or beside the peak
        found = detect_frame(frame)
        assert found.n_rois == 1, offset_px
        x0, y0, x1, y1 = found.rois[0]
        assert x0 < 30 < x1 and y0 < 30 < y1


def test_tiles_larger_than_the_frame_and_frames_in_any_units():
    frame, _ = gaussian_frame([(30, 30, 100000.0)], shape=(64, 64))
    for tile in (32, 1024):
        assert detect_frame(frame, Parameters(background_tile_px=tile)).n_rois == 1, tile
    scaled = frame / 65535.0  # a float frame in [0, 1]: the noise and the threshold scale along
    found = detect_frame(scaled)
    assert found.n_rois == 1 and found.noise == pytest.approx(detect_frame(frame).noise / 65535.0, rel=1e-6)


def _plain_score(raw, offset, gain, medians, sds):
    """The local threshold's score written the plain NumPy way: the tiles' levels interpolated
    bilinearly, the excess, its 3 x 3 sums (non-finite as 0) over the noise of the sum."""
    from napari_mems_kin.localization.detection import _interpolation

    h, w = raw.shape
    a, b, ay = _interpolation(h, medians.shape[0])
    c, d, ax = _interpolation(w, medians.shape[1])
    ay = ay[:, None]

    def interpolated(m):
        return (1 - ay) * ((1 - ax) * m[a][:, c] + ax * m[a][:, d]) + ay * ((1 - ax) * m[b][:, c] + ax * m[b][:, d])

    value = (raw - offset) / gain
    with np.errstate(invalid="ignore", divide="ignore"):
        excess = np.where(np.isfinite(value), value - interpolated(medians), np.nan)
        padded = np.pad(np.where(np.isfinite(excess), excess, 0.0), 1)
        rows = padded[:, :-2] + padded[:, 1:-1] + padded[:, 2:]
        total = 0.0 + rows[:-2] + rows[1:-1] + rows[2:]  # the sums start from +0.0, as the kernel's
        counts = np.minimum(np.arange(h) + 2, h) - np.maximum(np.arange(h) - 1, 0)
        widths = np.minimum(np.arange(w) + 2, w) - np.maximum(np.arange(w) - 1, 0)
        sd = interpolated(sds) * np.sqrt(counts[:, None] * widths[None, :])
        return excess, np.where(sd > 0, total / sd, 0.0)


@pytest.mark.parametrize("shape", [(70, 90), (1, 40), (40, 1), (3, 3), (2, 2)])
def test_local_score_is_the_plain_computation_to_the_bit(shape):
    """The one-pass score kernel and the excess it takes at the candidates reproduce the plain
    computation exactly (the regression pins rest on this)."""
    from napari_mems_kin.localization.detection import _excess_of, _interpolation, _local_maps, _tile_levels

    rng = np.random.default_rng(sum(shape))
    raw = rng.poisson(20 + 30 * np.linspace(0, 1, shape[1]), shape).astype(np.float64)
    raw[rng.random(shape) < 0.05] = np.nan
    raw.flat[rng.integers(0, raw.size)] += 500.0
    for offset, gain in ((0.0, 1.0), (3.5, 2.3)):
        medians, sds = _tile_levels(raw, offset, gain, 16)
        excess, expected = _plain_score(raw, offset, gain, medians, sds)
        y_axis, x_axis = _interpolation(shape[0], medians.shape[0]), _interpolation(shape[1], medians.shape[1])
        score = np.empty(shape)
        assert _local_maps(raw, offset, gain, medians, sds, y_axis, x_axis, score) == bool(np.isfinite(excess).any())
        assert np.array_equal(score.view(np.int64), expected.view(np.int64))
        flat = np.arange(raw.size)
        mine = _excess_of(raw, offset, gain, medians, y_axis, x_axis, flat)
        assert np.array_equal(mine, excess.ravel(), equal_nan=True)


def test_tile_medians_are_median_in_place_to_the_bit():
    """The tile levels' selections give median_in_place's medians, and the values' median leaves
    them in its order (the clipped SD sums in that order)."""
    from napari_mems_kin.localization.detection import _median_in_place, _median_of, median_in_place

    rng = np.random.default_rng(5)
    for t in range(600):
        n = int(rng.integers(1, 300))
        values = [
            rng.normal(size=n),
            rng.poisson(4, n) + 1000.0 * (rng.random(n) < 0.05),
            rng.integers(0, 3, n).astype(float),
            np.sort(rng.poisson(9, n)).astype(float),
        ][t % 4]
        expected = values.copy()
        median = median_in_place(expected)
        mine = values.copy()
        assert _median_in_place(mine, np.empty(n, np.int64), np.empty(n, np.int64)) == median
        np.testing.assert_array_equal(mine, expected)
        assert _median_of(values.copy()) == median
