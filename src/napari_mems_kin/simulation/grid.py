"""Calibration grids: a square or hexagonal array of point sources of known pitch, imaged through
optics whose pixel size (per axis), rotation and radial distortion are the truth to recover.

The geometry, from the object plane to the camera (pixels, x to the right, y down):

- the lattice point ``(i, j)`` sits at ``u = pitch (i e1 + j e2)`` nm, with ``e1 = (1, 0)`` and
  ``e2 = (0, 1)`` (square) or ``(1/2, sqrt(3)/2)`` (hexagonal), about the field's middle;
- the undistorted image is ``q = centre + D^-1 R(rotation) u + shift``, with ``D = diag(a_x, a_y)``
  the pixel size in nm per pixel;
- the radial distortion about ``centre`` (px) moves it to ``centre + d (1 + k1 rho^2 + k2 rho^4)``,
  ``d = q - centre``, ``rho = |d| / R`` and ``R`` the half-diagonal of the field: ``k1 = 1e-4``
  moves a corner by 1e-4 of its distance from the centre.

The geometry is :func:`~napari_mems_kin.calibration.lattice.grid_image_px`, the model the calibration
fits. Each frame is the expected photons of every point's Gaussian PSF, integrated over the pixels, on a
flat background, read through Poisson noise, Gaussian read noise, the gain and the offset (uint16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..calibration.lattice import grid_image_px, lattice_basis
from ..errors import InputError
from .render import pixel_fractions

__all__ = ["GridTruth", "simulate_grid"]


@dataclass(frozen=True)
class GridTruth:
    """What a simulated grid stack was made from.

    Attributes
    ----------
    points : DataFrame
        One row a lattice point in the field: ``i, j`` (lattice indices), ``u_nm, v_nm`` (object
        plane, nm), ``x_px, y_px`` (the image of its centre, distorted, px) and ``ideal_x_px,
        ideal_y_px`` (undistorted: the object plane's position over the pixel size, in px).
    pitch_nm : float
    lattice : str
    pixel_size_nm : tuple of float
        ``(a_x, a_y)``, nm per pixel in the object plane.
    rotation_rad : float
        The lattice's rotation relative to the camera's axes.
    k1, k2 : float
        Radial distortion (see the module).
    centre_px : tuple of float
        The distortion's centre ``(x, y)``, px.
    radius_px : float
        The half-diagonal ``R`` that normalises the radius.
    psf_sigma_nm, photons, background_photons : float
    """

    points: pd.DataFrame
    pitch_nm: float
    lattice: str
    pixel_size_nm: tuple[float, float]
    rotation_rad: float
    k1: float
    k2: float
    centre_px: tuple[float, float]
    radius_px: float
    psf_sigma_nm: float
    photons: float
    background_photons: float


def simulate_grid(
    pitch_nm: float = 2000.0,
    field_shape_px: tuple[int, int] = (400, 400),
    pixel_size_nm: float | tuple[float, float] = 46.82,
    rotation_rad: float = 0.01,
    k1: float = 0.0,
    k2: float = 0.0,
    centre_px: tuple[float, float] | None = None,
    shift_px: tuple[float, float] = (0.3, -0.2),
    lattice: str = "square",
    n_frames: int = 20,
    photons: float = 20000.0,
    background_photons: float = 20.0,
    psf_sigma_nm: float = 160.0,
    camera_offset_adu: float = 100.0,
    camera_gain_adu_per_photon: float = 2.0,
    read_noise_adu: float = 1.5,
    missing: np.ndarray | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, GridTruth]:
    """A stack of a calibration grid and its truth.

    Parameters
    ----------
    pitch_nm : float
        The lattice's pitch in the object plane.
    field_shape_px : (int, int)
        ``(Y, X)`` of each frame.
    pixel_size_nm : float or (float, float)
        The true pixel size, one for both axes or ``(a_x, a_y)``.
    rotation_rad, k1, k2, centre_px, shift_px, lattice
        The geometry (see the module); ``centre_px`` defaults to the field's middle.
    n_frames : int
        Frames of the same, still grid (their noise differs).
    photons, background_photons : float
        Photons a point and a frame, and background photons a pixel and a frame.
    psf_sigma_nm : float
    camera_offset_adu, camera_gain_adu_per_photon, read_noise_adu : float
    missing : ndarray of bool, optional
        One a lattice point (in the order of :attr:`GridTruth.points` without it), True to leave
        the point out (a grid with holes).
    seed : int

    Returns
    -------
    stack : ndarray, (n_frames, Y, X) uint16
    truth : GridTruth
    """
    if pitch_nm <= 0 or n_frames < 1:
        raise InputError("pitch_nm must be positive and n_frames at least 1")
    a_x, a_y = (float(pixel_size_nm),) * 2 if np.isscalar(pixel_size_nm) else map(float, pixel_size_nm)
    height, width = field_shape_px
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0]) if centre_px is None else np.asarray(centre_px, float)
    radius = math.hypot(width, height) / 2.0
    basis = lattice_basis(lattice) * pitch_nm
    span = int(math.ceil(math.hypot(width * a_x, height * a_y) / pitch_nm)) + 2
    i, j = (index.ravel() for index in np.meshgrid(np.arange(-span, span + 1), np.arange(-span, span + 1)))
    uv_nm = i[:, None] * basis[0] + j[:, None] * basis[1]
    middle = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    xy = grid_image_px(uv_nm, rotation_rad, (a_x, a_y), shift_px, middle, centre, radius, k1, k2)
    ideal = grid_image_px(uv_nm, rotation_rad, (a_x, a_y), shift_px, middle, centre, radius, 0.0, 0.0)
    margin = 4.0 * psf_sigma_nm / min(a_x, a_y) + 2.0
    inside = (
        (xy[:, 0] > margin) & (xy[:, 0] < width - 1 - margin) & (xy[:, 1] > margin) & (xy[:, 1] < height - 1 - margin)
    )
    points = pd.DataFrame(
        {
            "i": i[inside],
            "j": j[inside],
            "u_nm": uv_nm[inside, 0],
            "v_nm": uv_nm[inside, 1],
            "x_px": xy[inside, 0],
            "y_px": xy[inside, 1],
            "ideal_x_px": ideal[inside, 0],
            "ideal_y_px": ideal[inside, 1],
        }
    )
    if missing is not None:
        points = points[~np.asarray(missing, bool)].reset_index(drop=True)
    rng = np.random.default_rng(seed)
    expected = np.full((height, width), float(background_photons))
    sigma_x, sigma_y = psf_sigma_nm / a_x, psf_sigma_nm / a_y
    for x_px, y_px in points[["x_px", "y_px"]].to_numpy():
        half_x, half_y = int(math.ceil(7 * sigma_x)) + 1, int(math.ceil(7 * sigma_y)) + 1
        x0, y0 = max(int(round(x_px)) - half_x, 0), max(int(round(y_px)) - half_y, 0)
        x1, y1 = min(int(round(x_px)) + half_x + 1, width), min(int(round(y_px)) + half_y + 1, height)
        fx = pixel_fractions(x_px, sigma_x, x0, x1 - x0)
        fy = pixel_fractions(y_px, sigma_y, y0, y1 - y0)
        expected[y0:y1, x0:x1] += photons * np.outer(fy, fx)
    counts = rng.poisson(np.broadcast_to(expected, (n_frames, height, width)))
    adu = camera_offset_adu + camera_gain_adu_per_photon * counts + rng.normal(0.0, read_noise_adu, counts.shape)
    stack = np.clip(np.rint(adu), 0, 65535).astype(np.uint16)
    truth = GridTruth(
        points,
        float(pitch_nm),
        lattice,
        (a_x, a_y),
        float(rotation_rad),
        float(k1),
        float(k2),
        (float(centre[0]), float(centre[1])),
        float(radius),
        float(psf_sigma_nm),
        float(photons),
        float(background_photons),
    )
    return stack, truth
