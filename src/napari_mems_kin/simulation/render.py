"""Rendering: the expected photons of each particle's PSF over the pixels, shot and read noise,
the camera's gain, offset and bit depth, frame after frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
from scipy.special import erf

from .parameters import SimulationParameters
from .scene import SimulationTruth, background_photons

__all__ = ["pixel_fractions", "render_frames", "stack_dtype", "stack_shape"]


def pixel_fractions(centre_px: float, sigma_px: float, first: int, count: int) -> np.ndarray:
    """Fractions (count,) of a unit 1-D Gaussian of ``sigma_px`` about ``centre_px`` that fall in pixels
    ``first .. first + count - 1`` (a pixel spans its index +-0.5)."""
    edges = np.arange(first, first + count + 1, dtype=np.float64) - 0.5
    cdf = 0.5 * erf((edges - centre_px) / (math.sqrt(2.0) * sigma_px))
    return np.diff(cdf)


def _expected_photons(truth: SimulationTruth, frame: int, image: np.ndarray) -> None:
    """Add each particle's expected photon counts to ``image`` (Y, X), in place."""
    p = truth.parameters
    height, width = image.shape
    n_all = p.n_particles + p.n_reference
    rows = truth.particles.iloc[frame * n_all : (frame + 1) * n_all]
    columns = (rows[name].to_numpy() for name in ("x_px", "y_px", "photons", "sigma_nm"))
    for x_px, y_px, n_photons, sigma_nm in zip(*columns):
        sigma_px = sigma_nm / p.pixel_size_nm
        half = int(math.ceil(7.0 * sigma_px)) + 1
        x0 = max(int(round(x_px)) - half, 0)
        x1 = min(int(round(x_px)) + half + 1, width)
        y0 = max(int(round(y_px)) - half, 0)
        y1 = min(int(round(y_px)) + half + 1, height)
        if x1 <= x0 or y1 <= y0:
            continue
        fx = pixel_fractions(x_px, sigma_px, x0, x1 - x0)
        fy = pixel_fractions(y_px, sigma_px, y0, y1 - y0)
        image[y0:y1, x0:x1] += n_photons * np.outer(fy, fx)


def _camera_readout(
    expected: np.ndarray, p: SimulationParameters, rng: np.random.Generator, dtype: np.dtype
) -> np.ndarray:
    """What the camera reads of expected photons (..., Y, X): shot noise, then :func:`_to_adu`.

    The noise is drawn from the field's bottom row up, the raster of the scene's y-up
    coordinates, as the simulator drew it when its image was the scene unflipped: a stack is
    bit for bit the upside-down image of the one drawn then for the mirrored scene.
    """
    bottom_up = expected[..., ::-1, :]
    return np.ascontiguousarray(_to_adu(rng.poisson(bottom_up), p, rng, dtype)[..., ::-1, :])


def _to_adu(
    photo_electrons: np.ndarray, p: SimulationParameters, rng: np.random.Generator, dtype: np.dtype
) -> np.ndarray:
    signal = photo_electrons.astype(np.float64)
    if p.read_noise_e:
        signal += rng.normal(0.0, p.read_noise_e, signal.shape)
    adu = np.rint(p.gain_adu_per_photon * signal + p.offset_adu)
    return np.clip(adu, 0, 2**p.bit_depth - 1).astype(dtype)


def stack_dtype(params: SimulationParameters) -> np.dtype:
    """uint8 for up to 8 bits, else uint16."""
    return np.dtype(np.uint8 if params.bit_depth <= 8 else np.uint16)


def stack_shape(truth: SimulationTruth) -> tuple[int, ...]:
    """(T, Y, X) or (T, Y, X, 3) of the rendered stack."""
    p = truth.parameters
    shape = (p.n_frames, *truth.field_shape_px)
    return (*shape, 3) if p.rgb else shape


def render_frames(truth: SimulationTruth) -> Iterator[np.ndarray]:
    """Render the frames one at a time, in order.

    Yields
    ------
    frame : ndarray, (Y, X) or (Y, X, 3), uint8 or uint16
        ADU after shot noise, read noise, gain, offset and clipping. The same truth always
        yields the same frames.
    """
    p = truth.parameters
    noise_rng = np.random.default_rng(np.random.SeedSequence(p.seed).spawn(4)[3])
    dtype = stack_dtype(p)
    height, width = truth.field_shape_px
    background = np.repeat(background_photons(p, height)[:, None], width, axis=1)
    for frame in range(p.n_frames):
        expected = background.copy()
        _expected_photons(truth, frame, expected)
        green = _camera_readout(expected, p, noise_rng, dtype)
        if not p.rgb:
            yield green
            continue
        red, blue = _camera_readout(np.stack([background, background]), p, noise_rng, dtype)
        yield np.stack([red, green, blue], axis=-1)
