"""Localization precision: eq. (1) and (2) of the method's paper, in Mortensen's form.

The paper prints the background term of eq. (1) with ``(sigma^2 + a^2/12)`` to the first power;
Mortensen et al. (Nat. Methods 7, 377, 2010), whom it cites, have it squared, which is the form
whose units work out. We implement Mortensen's form; for the paper's numbers both give 0.42 nm.

With ``s2 = sigma^2 + a^2/12`` (nm^2), ``N`` detected photons and ``b2`` background photons per
pixel, the least-squares precision is

    L_P = sqrt(16 s2 / (9 N) + 8 pi s2^2 b2 / (a^2 N^2))            (1)

and the centroid of ``eta`` particles has ``L_c = L_P / sqrt(eta)`` (2); a displacement, the
difference of two centroids, has ``sqrt(2) L_c``. The maximum-likelihood bound is Mortensen's
``s2 / N / (1 + integral_0^1 ln t / (1 + t / tau) dt)`` with ``tau = 2 pi s2 b2 / (N a^2)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import integrate

from ..errors import InputError

__all__ = ["localization_precision", "displacement_precision", "unchecked_precision"]


def _mle_variance(s2: float, a: float, n: float, b2: float) -> float:
    if b2 <= 0:
        return s2 / n
    tau = 2 * math.pi * s2 * b2 / (n * a * a)
    value, _ = integrate.quad(lambda t: math.log(t) / (1 + t / tau), 0.0, 1.0, limit=200)
    return s2 / n / (1 + value)


def localization_precision(
    sigma_nm,
    pixel_nm,
    photons,
    background_photons,
    n_particles=1,
    estimator: str = "lsq",
):
    """Localization precision of one particle (eq. 1) or of a constellation's centroid (eq. 2).

    Parameters
    ----------
    sigma_nm : float or array
        Standard deviation of the Gaussian PSF, nm.
    pixel_nm : float or array
        Pixel pitch in the object plane, nm.
    photons : float or array
        Detected photons per particle per frame, N.
    background_photons : float or array
        Expected background photons per pixel, the paper's b^2.
    n_particles : int or array
        Particles averaged into the centroid, eta (1: a single particle).
    estimator : {"lsq", "mle"}
        Least squares (eq. 1, Mortensen's form) or the maximum-likelihood Cramer-Rao bound.

    Returns
    -------
    float or ndarray
        Standard deviation per axis, nm (same shape as the broadcast inputs).

    Raises
    ------
    InputError
        For a value that is not a finite number in its range (named, with its unit), or inputs
        whose shapes do not broadcast.
    """
    values = []
    for name, value, low, open_low, unit in _inputs(sigma_nm, pixel_nm, photons, background_photons, n_particles):
        values.append(_checked(name, value, low, open_low, unit))
    if estimator not in ("lsq", "mle"):
        raise InputError(f"estimator = {estimator!r}: choose 'lsq' or 'mle'")
    try:
        np.broadcast_shapes(*(v.shape for v in values))
    except ValueError:
        raise InputError(
            "sigma_nm, pixel_nm, photons, background_photons and n_particles have shapes "
            f"{', '.join(str(v.shape) for v in values)} that do not broadcast"
        ) from None
    return unchecked_precision(*values, estimator=estimator)


def _inputs(sigma_nm, pixel_nm, photons, background_photons, n_particles):
    """Each input of eq. (1) and (2) with its name, lower bound, whether it is open, and unit."""
    return (
        ("sigma_nm", sigma_nm, 0.0, True, "nm"),
        ("pixel_nm", pixel_nm, 0.0, True, "nm"),
        ("photons", photons, 0.0, True, "photons"),
        ("background_photons", background_photons, 0.0, False, "photons per pixel"),
        ("n_particles", n_particles, 1.0, False, "particles"),
    )


def _checked(name: str, value, low: float, open_low: bool, unit: str) -> np.ndarray:
    """``value`` as a float64 array, every element finite and above ``low``, or an InputError."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        raw = np.asarray(None)
    if raw.dtype.kind not in "iuf":  # no strings, bools, complex numbers or ragged lists
        shown = repr(value) if len(repr(value)) < 60 else type(value).__name__
        raise InputError(f"{name} = {shown}: expected a real number or an array of them ({unit})")
    array = raw.astype(np.float64)
    bad = ~np.isfinite(array) | (array <= low if open_low else array < low)
    if np.any(bad):
        first = float(array[bad].flat[0])
        relation = ">" if open_low else ">="
        raise InputError(f"{name} = {first!r}: expected a finite number {relation} {low:g} {unit}")
    return array


def unchecked_precision(sigma_nm, pixel_nm, photons, background_photons, n_particles=1, estimator: str = "lsq"):
    """:func:`localization_precision` without its checks: NaN in, NaN out (the pipeline's missing fits)."""
    sigma, a, n, b2, eta = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (sigma_nm, pixel_nm, photons, background_photons, n_particles))
    )
    s2 = sigma**2 + a**2 / 12.0
    if estimator == "lsq":
        variance = 16.0 * s2 / (9.0 * n) + 8.0 * np.pi * s2**2 * b2 / (a**2 * n**2)
    elif estimator == "mle":
        variance = np.vectorize(_mle_variance, otypes=[float])(s2, a, n, b2)
    else:
        raise InputError(f"estimator = {estimator!r}: choose 'lsq' or 'mle'")
    result = np.sqrt(variance / eta)
    return float(result) if result.ndim == 0 else result


def displacement_precision(sigma_nm, pixel_nm, photons, background_photons, n_particles=1, estimator="lsq"):
    """Precision of a displacement between two frames: sqrt(2) times eq. (2), nm per axis."""
    return math.sqrt(2.0) * localization_precision(
        sigma_nm, pixel_nm, photons, background_photons, n_particles, estimator
    )
