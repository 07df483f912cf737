"""A calibration grid's localizations fitted as a lattice of known pitch: the pixel size in x and y,
the lattice's rotation, and a radial distortion chosen by a test.

The model is the inverse of :mod:`napari_mems_kin.simulation.grid`'s. Lattice point ``(i, j)`` of
pitch ``P`` is imaged at ``q = m + D^-1 R(theta) P (i e1 + j e2) + t`` before distortion, with ``m``
the field's middle, ``D = diag(a_x, a_y)`` nm a pixel, then moved along its radius about ``c`` to
``c + d (1 + k1 rho^2 + k2 rho^4)``, ``d = q - c``, ``rho = |d| / R`` (``R`` the half-diagonal).

The steps:

1. **Points.** Each grid point is the mean of its fits over the frames (fits within a quarter of
   the neighbour distance of a first frame's fit), its standard error the scatter's over the
   frames, shrunk towards the points' median (:func:`_shrunk_se`): the weights of the fit.
2. **Indices.** The lattice vectors come from the neighbours of the point nearest the middle, the
   indices from rounding each point's coordinates in that basis, refined by an affine fit. A point
   further than 0.2 of a cell from its site is no lattice point: more than a tenth of them, and the
   grid is refused.
3. **Models, nested, chosen by F-tests at 1 %** (:data:`MODELS`): no distortion (5 parameters:
   theta, a_x, a_y, t); + k1 about the field's middle; + k2 about it; + a fitted centre. Each is
   tested against the model chosen before it (so a k2 without a k1 is found), the centre only
   once a k1 is taken (without a radial term it is not determined, and its F-test called a
   distortion on 8 % of undistorted grids at 1 %). Then the anisotropy ``a_x - a_y`` is tested
   at 1 %; without it one pixel size is fitted.
4. **Uncertainties.** The covariance of the weighted least squares, scaled by chi^2/dof (so the
   points' scatter about the model sets it, not only their SEs). The pixel size's standard
   uncertainty adds, in quadrature, the model choice's (the next larger model's pixel size less
   the chosen one's, beyond their noise: a distortion the test missed would bias it) and the
   pitch's own (``pitch_uncertainty_nm``, Type B), relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from ..errors import InputError

__all__ = [
    "CALIBRATION_KIND",
    "LATTICES",
    "MIN_POINTS",
    "MODELS",
    "GridFit",
    "calibration_record",
    "fit_grid",
    "grid_image_px",
    "grid_points",
    "lattice_basis",
    "radial_distortion_px",
    "residuals_figure_path",
]

#: the fewest grid points a fit takes (9 parameters at most, each point 2 equations)
MIN_POINTS = 16
#: the F-test's and the anisotropy test's level
TEST_LEVEL = 0.01
#: a point further than this fraction of a cell from its lattice site is not on the lattice
SITE_TOLERANCE = 0.2

#: The distortion models, nested: none; k1 about the field's middle; k1 and k2 about it; k1 and k2
#: about a fitted centre.
MODELS = ("none", "k1", "k1k2", "k1k2c")

#: The ``kind`` of a ``calib.json``.
CALIBRATION_KIND = "napari-mems-kin grid calibration"

#: the lattices a grid may be
LATTICES = ("square", "hexagonal")


def lattice_basis(lattice: str) -> np.ndarray:
    """The unit lattice vectors (2, 2), one a row, of ``"square"`` or ``"hexagonal"``."""
    if lattice == "square":
        return np.array([[1.0, 0.0], [0.0, 1.0]])
    if lattice == "hexagonal":
        return np.array([[1.0, 0.0], [0.5, math.sqrt(3.0) / 2.0]])
    raise InputError(f"lattice {lattice!r}: give square or hexagonal")


def grid_image_px(
    uv_nm: np.ndarray,
    rotation_rad: float,
    pixel_size_nm: tuple[float, float],
    shift_px: tuple[float, float],
    middle_px: np.ndarray,
    centre_px: tuple[float, float],
    radius_px: float,
    k1: float,
    k2: float,
) -> np.ndarray:
    """The model's image (n, 2) px of lattice points ``uv_nm`` (n, 2) in the object plane:
    ``m + D^-1 R(theta) u + t``, then moved along its radius about ``c`` (see the module). The
    simulator draws grids with it and the fit fits it."""
    cos, sin = math.cos(rotation_rad), math.sin(rotation_rad)
    rotated = np.asarray(uv_nm, np.float64) @ np.array([[cos, sin], [-sin, cos]])  # R(theta) u, as rows
    ideal = middle_px + rotated / np.asarray(pixel_size_nm, np.float64) + np.asarray(shift_px, np.float64)
    return radial_distortion_px(ideal, centre_px, radius_px, k1, k2)


def radial_distortion_px(
    ideal_px: np.ndarray, centre_px: tuple[float, float], radius_px: float, k1: float, k2: float
) -> np.ndarray:
    """Ideal image points (n, 2) px moved along their radius about ``centre_px``:
    ``c + d (1 + k1 rho^2 + k2 rho^4)``, ``d = q - c``, ``rho = |d| / radius_px``."""
    centre = np.asarray(centre_px, np.float64)
    d = np.asarray(ideal_px, np.float64) - centre
    rho2 = np.sum(d**2, axis=-1, keepdims=True) / radius_px**2
    return centre + d * (1.0 + k1 * rho2 + k2 * rho2**2)


@dataclass(frozen=True)
class GridFit:
    """A grid's fit.

    Attributes
    ----------
    pixel_size_nm : float
        One pixel size (isotropic), or the geometric mean of the two (anisotropic).
    pixel_size_uncertainty_nm : float
        Its standard uncertainty: the fit's, the model choice's and the pitch's (Type B) in
        quadrature.
    model_uncertainty_nm : float
        The model choice's share: how far the pixel size of the next larger model is from the
        chosen one's, beyond their noise (0 for ``k1k2c``). A distortion the test missed biases the
        pixel size; this term states it.
    pixel_size_x_nm, pixel_size_y_nm : float
    anisotropic : bool
        Whether ``a_x != a_y`` passed the test (then both are fitted).
    anisotropy_p_value : float
    rotation_rad, rotation_se_rad : float
    model : str
        One of :data:`MODELS`: ``"none"``, ``"k1"``, ``"k1k2"`` (about the field's middle) or
        ``"k1k2c"`` (about a fitted centre).
    parameters : dict
        Every fitted parameter by name (``theta_rad, a_x_nm, a_y_nm`` or ``a_nm, t_x_px, t_y_px``
        and ``k1, k2, c_x_px, c_y_px`` as the model has them).
    covariance : ndarray, (p, p)
        Of :attr:`parameters`, in their order.
    residual_rms_nm : tuple of float
        ``(x, y)`` RMS of the points about the fitted model, nm.
    residual_rms_before_nm : tuple of float
        The same about the model without distortion.
    n_points, n_frames : int
    lattice : str
    pitch_nm, pitch_uncertainty_nm : float
    tests : list of str
        What was tested and chosen, in words.
    points : DataFrame
        The grid points: ``i, j, x_px, y_px, x_se_px, y_se_px, n_fits`` and the residuals
        ``dx_px, dy_px`` (after) and ``dx0_px, dy0_px`` (without distortion).
    """

    pixel_size_nm: float
    pixel_size_uncertainty_nm: float
    model_uncertainty_nm: float
    pixel_size_x_nm: float
    pixel_size_y_nm: float
    anisotropic: bool
    anisotropy_p_value: float
    rotation_rad: float
    rotation_se_rad: float
    model: str
    parameters: dict
    covariance: np.ndarray
    residual_rms_nm: tuple[float, float]
    residual_rms_before_nm: tuple[float, float]
    n_points: int
    n_frames: int
    lattice: str
    pitch_nm: float
    pitch_uncertainty_nm: float
    tests: list = field(default_factory=list)
    points: pd.DataFrame | None = None


def calibration_record(fit: GridFit, source: str, source_sha256: str, frame_shape_px: tuple[int, int]) -> dict:
    """What ``calib.json`` holds of a fit: every number of :class:`GridFit` but its points, with
    the input it came from (name, SHA-256, frame size) and the package's version."""
    from .. import __version__

    names = list(fit.parameters)
    return {
        "kind": CALIBRATION_KIND,
        "version": __version__,
        "input": source,
        "input_sha256": source_sha256,
        "frame_shape_px": [int(v) for v in frame_shape_px],
        "lattice": fit.lattice,
        "pitch_nm": fit.pitch_nm,
        "pitch_uncertainty_nm": fit.pitch_uncertainty_nm,
        "pixel_size_nm": fit.pixel_size_nm,
        "pixel_size_uncertainty_nm": fit.pixel_size_uncertainty_nm,
        "pixel_size_model_uncertainty_nm": fit.model_uncertainty_nm,
        "pixel_size_x_nm": fit.pixel_size_x_nm,
        "pixel_size_y_nm": fit.pixel_size_y_nm,
        "anisotropic": fit.anisotropic,
        "anisotropy_p_value": fit.anisotropy_p_value,
        "rotation_rad": fit.rotation_rad,
        "rotation_se_rad": fit.rotation_se_rad,
        "distortion_model": fit.model,
        "parameter_names": names,
        "parameters": [fit.parameters[name] for name in names],
        "covariance": np.asarray(fit.covariance).tolist(),
        "residual_rms_nm": {"x": fit.residual_rms_nm[0], "y": fit.residual_rms_nm[1]},
        "residual_rms_without_distortion_nm": {"x": fit.residual_rms_before_nm[0], "y": fit.residual_rms_before_nm[1]},
        "n_points": fit.n_points,
        "n_frames": fit.n_frames,
        "tests": list(fit.tests),
    }


def residuals_figure_path(calibration_path) -> Path:
    """Where the residual-vector figure of a calibration goes: ``calib.json`` ->
    ``calib_residuals.png`` beside it."""
    path = Path(calibration_path)
    return path.with_name(f"{path.stem}_residuals.png")


def grid_points(localizations: pd.DataFrame) -> pd.DataFrame:
    """Each grid point's mean position over the frames.

    Parameters
    ----------
    localizations : DataFrame
        ``frame, x_px, y_px`` (a localization table of a still grid).

    Returns
    -------
    DataFrame
        ``x_px, y_px`` (mean), ``x_se_px, y_se_px`` (scatter over the frames / sqrt(n), NaN with
        fewer than 3 fits) and ``n_fits``, one row a point seen in at least half the frames.
    """
    table = localizations[np.isfinite(localizations["x_px"]) & np.isfinite(localizations["y_px"])]
    if "status" in table:
        table = table[table["status"] == "converged"]
    if table.empty:
        raise InputError("the grid stack gave no converged fits; check the focus and the exposure")
    counts = table["frame"].value_counts()
    anchors = table[table["frame"] == counts.idxmax()][["x_px", "y_px"]].to_numpy()
    if len(anchors) < 2:
        raise InputError(f"too few grid points: {len(anchors)} found, at least {MIN_POINTS} are needed")
    spacing = float(np.median(cKDTree(anchors).query(anchors, k=2)[0][:, 1]))
    distance, nearest = cKDTree(anchors).query(table[["x_px", "y_px"]].to_numpy(), distance_upper_bound=spacing / 4)
    table = table.assign(point=np.where(np.isfinite(distance), nearest, -1))
    table = table[table["point"] >= 0]
    grouped = table.groupby("point")
    points = pd.DataFrame(
        {
            "x_px": grouped["x_px"].mean(),
            "y_px": grouped["y_px"].mean(),
            "x_se_px": grouped["x_px"].std(ddof=1) / np.sqrt(grouped.size()),
            "y_se_px": grouped["y_px"].std(ddof=1) / np.sqrt(grouped.size()),
            "n_fits": grouped.size(),
        }
    )
    few = points["n_fits"] < 3
    points.loc[few, ["x_se_px", "y_se_px"]] = np.nan
    n_frames = table["frame"].nunique()
    return points[points["n_fits"] >= max(1, n_frames / 2)].reset_index(drop=True)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The z component of the cross product of 2-D vectors (..., 2)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _basis_from_neighbours(xy: np.ndarray, lattice: str) -> tuple[np.ndarray, str]:
    """Two lattice vectors (rows, px) from the neighbours of the point nearest the middle, and the
    lattice their angle shows (``lattice`` ``"auto"``) or the one given."""
    tree = cKDTree(xy)
    spacing = float(np.median(tree.query(xy, k=2)[0][:, 1]))
    middle = xy[np.argmin(np.sum((xy - np.median(xy, axis=0)) ** 2, axis=1))]
    near = [i for i in tree.query_ball_point(middle, 1.3 * spacing) if np.any(xy[i] != middle)]
    vectors = xy[near] - middle
    if len(vectors) < 2:
        raise InputError("the grid's middle point has fewer than two neighbours: not a lattice; check the grid")
    angles = np.mod(np.arctan2(vectors[:, 1], vectors[:, 0]), np.pi)
    first = vectors[np.argmin(np.minimum(angles, np.pi - angles))]  # the one nearest the x axis
    first = first if first[0] >= 0 else -first
    between = np.degrees(np.abs(np.arctan2(_cross(first, vectors), vectors @ first)))
    candidates = np.flatnonzero((between > 30) & (between < 150))
    if not len(candidates):
        raise InputError("the grid's points lie on one line: not a lattice; check the grid")
    second = vectors[candidates[np.argmin(between[candidates])]]
    angle = float(np.degrees(abs(math.atan2(_cross(first, second), first @ second))))
    seen = (
        "square" if abs(angle - 90) < 12 else ("hexagonal" if abs(angle - 60) < 12 or abs(angle - 120) < 12 else None)
    )
    if seen is None:
        raise InputError(f"the grid's neighbours meet at {angle:.0f}°: neither a square nor a hexagonal lattice")
    if lattice not in ("auto", seen):
        raise InputError(
            f"the grid is {seen} (its neighbours meet at {angle:.0f}°), not {lattice}; give --lattice {seen}"
        )
    if _cross(first, second) < 0:  # a proper basis, counter-clockwise in the image's x, y
        second = -second
    if seen == "hexagonal" and first @ second < 0:  # the 120° neighbour: the 60° one is first + it
        second = second + first
    return np.vstack([first, second]), seen


def _indices(xy: np.ndarray, basis_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lattice indices (n, 2) of the points, the origin (2,) and basis (2, 2) refined by an affine
    fit, and each point's distance from its site in cells."""
    origin = xy[np.argmin(np.sum((xy - np.median(xy, axis=0)) ** 2, axis=1))]
    for _ in range(3):
        coordinates = np.linalg.solve(basis_px.T, (xy - origin).T).T
        indices = np.rint(coordinates)
        design = np.column_stack([np.ones(len(xy)), indices])
        solution, *_ = np.linalg.lstsq(design, xy, rcond=None)
        origin, basis_px = solution[0], solution[1:]
    coordinates = np.linalg.solve(basis_px.T, (xy - origin).T).T
    off = np.sqrt(np.sum((coordinates - np.rint(coordinates)) ** 2, axis=1))
    return np.rint(coordinates).astype(np.int64), origin, off


def _unpack(values: np.ndarray, model: str, isotropic: bool, fixed_centre: np.ndarray) -> dict:
    names = _names(model, isotropic)
    p = dict(zip(names, values, strict=True))
    if isotropic:
        p["a_x_nm"] = p["a_y_nm"] = p["a_nm"]
    p.setdefault("k1", 0.0)
    p.setdefault("k2", 0.0)
    p.setdefault("c_x_px", fixed_centre[0])
    p.setdefault("c_y_px", fixed_centre[1])
    return p


def _names(model: str, isotropic: bool) -> list[str]:
    names = ["theta_rad", *(("a_nm",) if isotropic else ("a_x_nm", "a_y_nm")), "t_x_px", "t_y_px"]
    if model in ("k1", "k1k2", "k1k2c"):
        names.append("k1")
    if model in ("k1k2", "k1k2c"):
        names.append("k2")
    if model == "k1k2c":
        names += ["c_x_px", "c_y_px"]
    return names


def _predict(p: dict, uv_nm: np.ndarray, middle: np.ndarray, radius: float) -> np.ndarray:
    return grid_image_px(
        uv_nm,
        p["theta_rad"],
        (p["a_x_nm"], p["a_y_nm"]),
        (p["t_x_px"], p["t_y_px"]),
        middle,
        (p["c_x_px"], p["c_y_px"]),
        radius,
        p["k1"],
        p["k2"],
    )


def _fit(model, isotropic, start, uv_nm, xy, weights, middle, radius):
    names = _names(model, isotropic)
    x0 = np.array([start.get(name, 0.0) if name not in ("c_x_px", "c_y_px") else start[name] for name in names])

    def residuals(values):
        p = _unpack(values, model, isotropic, middle)
        return ((_predict(p, uv_nm, middle, radius) - xy) * weights).ravel()

    scale = np.array([1e-3 if n == "theta_rad" else (0.1 if n.startswith("a") else 1.0) for n in names])
    found = least_squares(residuals, x0, method="lm", x_scale=scale, xtol=1e-14, ftol=1e-14, max_nfev=2000)
    chi2 = float(found.fun @ found.fun)
    dof = max(found.fun.size - len(names), 1)
    jtj = found.jac.T @ found.jac
    covariance = np.linalg.pinv(jtj) * (chi2 / dof)
    return dict(zip(names, found.x, strict=True)), covariance, chi2, dof


def fit_grid(
    localizations: pd.DataFrame,
    pitch_nm: float,
    field_shape_px: tuple[int, int],
    lattice: str = "auto",
    pitch_uncertainty_nm: float = 0.0,
    nominal_pixel_size_nm: float | None = None,
) -> GridFit:
    """Fit a calibration grid's localizations (see the module).

    Parameters
    ----------
    localizations : DataFrame
        ``frame, x_px, y_px`` (and ``status``) of every frame of the grid stack.
    pitch_nm : float
        The grid's pitch in the object plane.
    field_shape_px : (int, int)
        ``(Y, X)`` of the frames: the distortion's radius and the middle.
    lattice : {"auto", "square", "hexagonal"}
    pitch_uncertainty_nm : float
        The pitch's standard uncertainty (Type B).
    nominal_pixel_size_nm : float, optional
        The pixel size expected (the objective's nominal): a grid whose pitch implies one more than
        20 % away is refused (a wrong pitch, or another grid).

    Raises
    ------
    InputError
        Too few points, points that are not a lattice, points missing in patches, or a pitch that
        does not match the nominal pixel size.
    """
    if not pitch_nm > 0 or not math.isfinite(pitch_nm):
        raise InputError(f"pitch {pitch_nm!r} nm: give the grid's pitch, a positive number of nm")
    if lattice not in ("auto", *LATTICES):
        raise InputError(f"lattice {lattice!r}: give auto, square or hexagonal")
    points = grid_points(localizations)
    if len(points) < MIN_POINTS:
        raise InputError(
            f"too few grid points: {len(points)} found in at least half the frames, at least {MIN_POINTS} are needed"
        )
    xy = points[["x_px", "y_px"]].to_numpy()
    basis_px, lattice = _basis_from_neighbours(xy, lattice)
    indices, origin, off = _indices(xy, basis_px)
    stray = off > SITE_TOLERANCE
    if stray.mean() > 0.1:
        raise InputError(
            f"{int(stray.sum())} of {len(xy)} points lie more than {SITE_TOLERANCE:g} of a cell from a lattice "
            "site: the points are not a lattice (a grid of another pitch, or not a grid)"
        )
    keep = ~stray
    points, xy, indices = points[keep].reset_index(drop=True), xy[keep], indices[keep]
    if len({tuple(ij) for ij in indices}) < len(indices):
        raise InputError("two points fall on one lattice site: the points are not a lattice; check the grid")
    sites = _sites_inside(indices)
    if len(indices) < 0.8 * sites:
        raise InputError(
            f"points are missing in patches: {len(indices)} of the {sites} lattice sites inside the grid's outline "
            "hold one; image a part of the grid without holes"
        )
    cell_px = float(np.mean(np.linalg.norm(basis_px, axis=1)))
    implied = pitch_nm / cell_px
    if nominal_pixel_size_nm is not None and abs(implied / nominal_pixel_size_nm - 1) > 0.2:
        raise InputError(
            f"a pitch of {pitch_nm:g} nm implies {implied:.4g} nm a pixel, not the nominal {nominal_pixel_size_nm:g}: "
            "check the pitch (or the grid imaged)"
        )
    height, width = field_shape_px
    middle = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    radius = math.hypot(width, height) / 2.0
    uv_nm = indices @ (lattice_basis(lattice) * pitch_nm)
    weights = 1.0 / _shrunk_se(points)
    theta0 = math.atan2(basis_px[0, 1], basis_px[0, 0])
    start = {
        "theta_rad": theta0,
        "a_nm": implied,
        "a_x_nm": implied,
        "a_y_nm": implied,
        "t_x_px": origin[0] - middle[0],
        "t_y_px": origin[1] - middle[1],
        "c_x_px": middle[0],
        "c_y_px": middle[1],
    }
    tests = []
    fits = {}
    for model in MODELS:
        fits[model] = _fit(
            model,
            False,
            {**start, **(fits[_previous(model)][0] if model != "none" else {})},
            uv_nm,
            xy,
            weights,
            middle,
            radius,
        )
    chosen = "none"
    for larger in MODELS[1:]:  # each against the model chosen so far: a k2 without a k1 is found too
        smaller = chosen
        if larger == "k1k2c" and "k1" not in _names(chosen, False):
            break  # without a radial term its centre is not determined: no test
        (_, _, chi_small, _), (_, _, chi_large, dof_large) = fits[smaller], fits[larger]
        extra = len(_names(larger, False)) - len(_names(smaller, False))
        f = ((chi_small - chi_large) / extra) / (chi_large / dof_large)
        p_value = float(stats.f.sf(f, extra, dof_large))
        taken = p_value < TEST_LEVEL
        verdict = "taken" if taken else "not taken"
        tests.append(f"distortion {larger} against {smaller}: F = {f:.3g}, p = {p_value:.2g}, {verdict}")
        if taken:
            chosen = larger
    values, covariance, chi2, dof = fits[chosen]
    names = _names(chosen, False)
    ix, iy = names.index("a_x_nm"), names.index("a_y_nm")
    difference = values["a_x_nm"] - values["a_y_nm"]
    variance = covariance[ix, ix] + covariance[iy, iy] - 2 * covariance[ix, iy]
    anisotropy_p = float(2 * stats.norm.sf(abs(difference) / math.sqrt(variance))) if variance > 0 else 0.0
    anisotropic = anisotropy_p < TEST_LEVEL
    tests.append(
        f"anisotropy a_x - a_y = {difference:.3g} nm (SE {math.sqrt(max(variance, 0)):.2g}): p = {anisotropy_p:.2g}, "
        f"{'two pixel sizes fitted' if anisotropic else 'one pixel size fitted'}"
    )
    if not anisotropic:
        values, covariance, chi2, dof = _fit(
            chosen,
            True,
            {**start, **values, "a_nm": math.sqrt(values["a_x_nm"] * values["a_y_nm"])},
            uv_nm,
            xy,
            weights,
            middle,
            radius,
        )
        names = _names(chosen, True)
        ia = names.index("a_nm")
        a, var_a = values["a_nm"], covariance[ia, ia]
        a_x = a_y = a
    else:
        a_x, a_y = values["a_x_nm"], values["a_y_nm"]
        a = math.sqrt(a_x * a_y)
        gradient = np.zeros(len(names))
        gradient[ix], gradient[iy] = 0.5 * a / a_x, 0.5 * a / a_y
        var_a = float(gradient @ covariance @ gradient)
    relative_pitch = pitch_uncertainty_nm / pitch_nm
    larger = {"none": "k1", "k1": "k1k2", "k1k2": "k1k2c"}.get(chosen)
    model_u = _model_choice_uncertainty(fits[larger], larger, a, var_a) if larger else 0.0
    uncertainty = math.sqrt(var_a + model_u**2 + (a * relative_pitch) ** 2)
    p_all = _unpack(np.array([values[n] for n in names]), chosen, not anisotropic, middle)
    residual = xy - _predict(p_all, uv_nm, middle, radius)
    p_none = _unpack(np.array([fits["none"][0][n] for n in _names("none", False)]), "none", False, middle)
    residual0 = xy - _predict(p_none, uv_nm, middle, radius)
    scale = np.array([a_x, a_y])
    points = points.assign(
        i=indices[:, 0],
        j=indices[:, 1],
        dx_px=residual[:, 0],
        dy_px=residual[:, 1],
        dx0_px=residual0[:, 0],
        dy0_px=residual0[:, 1],
    )
    it = names.index("theta_rad")
    return GridFit(
        pixel_size_nm=float(a),
        pixel_size_uncertainty_nm=float(uncertainty),
        model_uncertainty_nm=float(model_u),
        pixel_size_x_nm=float(a_x),
        pixel_size_y_nm=float(a_y),
        anisotropic=bool(anisotropic),
        anisotropy_p_value=anisotropy_p,
        rotation_rad=float(values["theta_rad"]),
        rotation_se_rad=float(math.sqrt(covariance[it, it])),
        model=chosen,
        parameters={n: float(values[n]) for n in names},
        covariance=covariance,
        residual_rms_nm=tuple(float(v) for v in np.sqrt(np.mean(residual**2, axis=0)) * scale),
        residual_rms_before_nm=tuple(float(v) for v in np.sqrt(np.mean(residual0**2, axis=0)) * scale),
        n_points=len(points),
        n_frames=int(localizations["frame"].nunique()),
        lattice=lattice,
        pitch_nm=float(pitch_nm),
        pitch_uncertainty_nm=float(pitch_uncertainty_nm),
        tests=tests,
        points=points,
    )


#: The degrees of freedom of the pooled SE in :func:`_shrunk_se`: a point's own scatter counts as
#: much as the pool's once it has this many frames beyond its first.
POOLED_DOF = 10


def _shrunk_se(points: pd.DataFrame) -> np.ndarray:
    """Each point's standard error (n, 2) px for the fit's weights: its own scatter over the frames
    shrunk towards the points' median, ``s^2 = (nu s_own^2 + nu0 s_pool^2) / (nu + nu0)`` with
    ``nu = n_fits - 1`` and ``nu0`` :data:`POOLED_DOF`. Weights from a few frames' scatter alone
    are erratic: on 4-frame grids they called a distortion on 10 % of undistorted ones, with the
    pixel size's |z| of RMS 1.6."""
    own = points[["x_se_px", "y_se_px"]].to_numpy(np.float64)
    finite = np.isfinite(own) & (own > 0)
    pooled = np.array([np.median(own[finite[:, k], k]) if finite[:, k].any() else 1.0 for k in range(2)])
    nu = np.clip(points["n_fits"].to_numpy(np.float64)[:, None] - 1, 0, None) * finite
    own = np.where(finite, own, 0.0)
    return np.sqrt((nu * own**2 + POOLED_DOF * pooled**2) / (nu + POOLED_DOF))


def _model_choice_uncertainty(larger: tuple, model: str, a: float, var_a: float) -> float:
    """The model choice's share of the pixel size's uncertainty: the bias a missed distortion term
    leaves, ``sqrt(max(d^2 - (var_larger - var_chosen), 0))`` with ``d`` the next larger model's
    pixel size less the chosen one's. For nested models the difference's variance is the
    difference of their variances, so a right choice adds little, and a wrong one its bias. (The
    largest model is no reference for ``none``: without a k1 its free centre is not determined.)"""
    values, covariance = larger[0], larger[1]
    names = _names(model, False)
    ix, iy = names.index("a_x_nm"), names.index("a_y_nm")
    a_full = math.sqrt(values["a_x_nm"] * values["a_y_nm"])
    gradient = np.zeros(len(names))
    gradient[ix], gradient[iy] = 0.5 * a_full / values["a_x_nm"], 0.5 * a_full / values["a_y_nm"]
    var_full = float(gradient @ covariance @ gradient)
    return math.sqrt(max((a_full - a) ** 2 - max(var_full - var_a, 0.0), 0.0))


def _sites_inside(indices: np.ndarray) -> int:
    """How many lattice sites (integer index pairs) lie in the convex hull of ``indices`` (n, 2),
    its boundary included: where the points found should all be, holes or not."""
    from scipy.spatial import Delaunay

    low, high = indices.min(axis=0), indices.max(axis=0)
    grid = np.stack(np.meshgrid(np.arange(low[0], high[0] + 1), np.arange(low[1], high[1] + 1)), -1).reshape(-1, 2)
    try:
        hull = Delaunay(indices.astype(np.float64))
    except Exception:  # noqa: BLE001 - collinear indices (one row of points): every site of the line
        return len(grid)
    return int(np.sum(hull.find_simplex(grid.astype(np.float64), tol=1e-9) >= 0))


def _previous(model: str) -> str:
    return MODELS[MODELS.index(model) - 1]
