"""Step 2 of the method: the analytic estimate of eq. (4) that seeds the fit of eq. (3).

For a ROI of ``w x h`` pixels in a frame with background ``b`` and threshold ``t``::

    A1 = max(ROI) - b
    sigma1 = (w + h + 2) / (4 sqrt(4 ln((A1 + C1) / (t - C1))))
    (x1, y1) = the first maximum pixel in raster order (ROI-local, pixel centres at integers)
    C1 = b

:func:`eq4` computes it, compiled, for one ROI; every seed of the package comes from it:
:func:`initial_estimate` (one ROI, from Python), ``localize`` (each ROI as it is cut out of its
frame, with the frame's ``b`` and ``t``) and :func:`default_initial` (ROIs given without a
frame: ``b`` the median of each ROI's border pixels, ``t = b + (max - b) / k``).

Seeds are ordered ``(A, sigma, x0, y0, C)`` like the fit's parameters; amplitudes and offsets
are in the data's units (photons, or ADU), positions and widths in pixels.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .detection import median_in_place

__all__ = ["default_initial", "eq4", "eq4_sigma", "initial_estimate"]


@numba.njit(nogil=True, cache=True)
def eq4_sigma(a1, background, threshold, w, h):
    """sigma1 of eq. (4).

    Parameters
    ----------
    a1 : float
        ``A1 = max(ROI) - b``, data units.
    background, threshold : float
        The frame's ``b`` and ``t``, data units.
    w, h : int
        The ROI box, pixels.

    Returns
    -------
    float
        ``(w + h + 2) / (4 sqrt(4 ln((A1 + b) / (t - b))))`` in pixels, or the box-size guess
        ``(w + h + 2) / 8`` where the log is undefined or not positive (``t <= b``, or
        ``A1 + b <= t - b``).
    """
    if threshold > background:
        ratio = (a1 + background) / (threshold - background)
        if ratio > 1.0:
            return (w + h + 2) / (4.0 * math.sqrt(4.0 * math.log(ratio)))
    return (w + h + 2) / 8.0


@numba.njit(nogil=True, cache=True)
def _first_maximum(z):
    """Value and index of the first maximum of the 1-D array ``z`` (NaN never counts).

    ``(-inf, 0)`` if ``z`` is empty or holds no number above ``-inf``.
    """
    peak = -np.inf
    at = 0
    for i in range(z.size):
        if z[i] > peak:
            peak = z[i]
            at = i
    return peak, at


@numba.njit(nogil=True, cache=True)
def eq4(z, h, w, background, threshold, out):
    """Eq. (4) for one ROI, written into ``out``.

    Parameters
    ----------
    z : ndarray, (h * w,) float64
        The ROI's pixels, row-major, data units.
    h, w : int
        The ROI box, pixels.
    background, threshold : float
        ``b`` and ``t``, data units.
    out : ndarray, (5,) float64
        Receives ``(A1, sigma1, x1, y1, C1)``: data units, px, ROI-local px, ROI-local px,
        data units.
    """
    peak, at = _first_maximum(z)
    _eq4_at(peak, at, h, w, background, threshold, out)


@numba.njit(nogil=True, cache=True)
def _eq4_at(peak, at, h, w, background, threshold, out):
    """:func:`eq4` given the ROI's first maximum ``peak`` at raster index ``at``."""
    a1 = peak - background
    out[0] = a1
    out[1] = eq4_sigma(a1, background, threshold, w, h)
    out[2] = at % w
    out[3] = at // w
    out[4] = background


def initial_estimate(roi: np.ndarray, background: float, threshold: float) -> np.ndarray:
    """Eq. (4): the analytic estimate ``(A1, sigma1, x1, y1, C1)`` of one ROI.

    Parameters
    ----------
    roi : ndarray, (h, w)
        Pixel values (converted to float64), data units; NaN pixels never count as the maximum.
    background, threshold : float
        The frame's background ``b`` and threshold ``t``, data units.

    Returns
    -------
    ndarray, (5,) float64
        ``A1`` (the ROI's maximum minus ``b``, data units), ``sigma1`` (px), ``(x1, y1)`` (the
        first maximum pixel in raster order, ROI-local px) and ``C1 = b`` (data units); computed
        by the same compiled :func:`eq4` as the seeds of ``localize`` and ``fit_rois``.
    """
    pixels = np.asarray(roi, dtype=np.float64)
    if pixels.ndim != 2:
        raise ValueError(f"roi has shape {pixels.shape}; give one ROI of shape (h, w)")
    h, w = pixels.shape
    out = np.empty(5)
    eq4(np.ascontiguousarray(pixels).reshape(-1), h, w, float(background), float(threshold), out)
    return out


@numba.njit(parallel=True, nogil=True, cache=True)
def _border_seeds(rois, h, w, k, out, n_threads):
    """Eq. (4) seeds of equal-sized ROIs from their own borders, in parallel.

    Parameters
    ----------
    rois : ndarray, (n, h * w) float64
        One ROI a row, row-major, data units.
    h, w : int
        The ROI box, pixels.
    k : float
        ``t = b + (max - b) / k``, with ``b`` the median of the ROI's border pixels (all its
        pixels if ``h < 3`` or ``w < 3``).
    out : ndarray, (n, 5) float64
        Receives each ROI's ``(A1, sigma1, x1, y1, C1)`` (see :func:`eq4`).
    n_threads : int
        Work is split into ``8 * n_threads`` chunks.
    """
    n = rois.shape[0]
    n_chunks = min(n, 8 * n_threads)
    n_border = h * w if (h < 3 or w < 3) else 2 * w + 2 * (h - 2)
    for chunk in numba.prange(n_chunks):
        border = np.empty(n_border)  # scratch, once per chunk
        for i in range(chunk * n // n_chunks, (chunk + 1) * n // n_chunks):
            z = rois[i]
            if h < 3 or w < 3:
                for m in range(h * w):
                    border[m] = z[m]
            else:  # the top and bottom rows, then the first and last pixels of the rows between
                last = (h - 1) * w
                for x in range(w):
                    border[x] = z[x]
                    border[w + x] = z[last + x]
                m = 2 * w
                for y in range(1, h - 1):
                    border[m] = z[y * w]
                    border[m + 1] = z[y * w + w - 1]
                    m += 2
            b = median_in_place(border)
            peak, at = _first_maximum(z)
            _eq4_at(peak, at, h, w, b, b + (peak - b) / k, out[i])


def default_initial(rois: np.ndarray, k: float = 4.0) -> np.ndarray:
    """Eq. (4) seeds for equal-sized ROIs given without a frame.

    Parameters
    ----------
    rois : ndarray, (n, h, w)
        Pixel values (converted to float64), data units.
    k : float
        ``b`` is the median of each ROI's border pixels and ``t = b + (max - b) / k``; the box is
        the whole ROI.

    Returns
    -------
    ndarray, (n, 5) float64
        ``(A1, sigma1, x1, y1, C1)`` per ROI (see :func:`eq4`).
    """
    stack = np.ascontiguousarray(rois, dtype=np.float64)
    n, h, w = stack.shape
    out = np.empty((n, 5))
    if n:
        _border_seeds(stack.reshape(n, h * w), h, w, float(k), out, numba.get_num_threads())
    return out
