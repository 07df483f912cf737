"""A grid calibration applied to a measurement: ``calib.json`` read and checked, and
localizations undistorted and scaled with it.

A localization at ``o`` (px, as fitted) is undistorted by inverting the radial model of
:mod:`.lattice` about its centre ``c``: the ideal point ``q = c + (o - c) r / |o - c|``, with ``r``
the root of ``r (1 + k1 (r/R)^2 + k2 (r/R)^4) = |o - c|`` (Newton's method from ``|o - c|``).
Its position in the object plane, in the camera's axes, is then ``x_nm = a_x q_x``,
``y_nm = a_y q_y``: the lattice's own rotation and origin describe the grid, not the optics,
and do not enter.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from .lattice import CALIBRATION_KIND, radial_distortion_px

__all__ = [
    "DISTANCE_PARAMETERS",
    "Calibration",
    "apply_calibration",
    "calibrated_positions_nm",
    "check_frame_shape",
    "distort_px",
    "read_calibration",
    "undistort_px",
]

#: The fitted parameters a distance depends on (the lattice's rotation and origin do not).
DISTANCE_PARAMETERS = ("a_nm", "a_x_nm", "a_y_nm", "k1", "k2", "c_x_px", "c_y_px")
#: Newton steps of the undistortion at most (it converges in 3 to 5 for distortions of a few %).
MAX_NEWTON_STEPS = 30
#: The largest calib.json read, bytes.
_LIMIT_BYTES = 1 << 20


@dataclass(frozen=True)
class Calibration:
    """A grid calibration as ``calib.json`` holds it.

    Attributes
    ----------
    path : str
        The file it was read from.
    file_sha256 : str
        SHA-256 of the file's bytes.
    record : dict
        The file's content.
    names : tuple of str
        The fitted parameters, in the covariance's order.
    values : ndarray, (p,)
    covariance : ndarray, (p, p)
        Of ``values`` (the fit's, scaled by chi^2/dof; the pitch's Type B is not in it).
    frame_shape_px : (int, int)
        ``(Y, X)`` of the grid's frames: the frames it applies to.
    """

    path: str
    file_sha256: str
    record: dict
    names: tuple
    values: np.ndarray
    covariance: np.ndarray
    frame_shape_px: tuple

    @property
    def pixel_size_nm(self) -> float:
        """One pixel size (the geometric mean of x and y when they differ), nm."""
        return float(self.record["pixel_size_nm"])

    @property
    def pixel_size_uncertainty_nm(self) -> float:
        """Its standard uncertainty, nm: the fit's, the model choice's and the pitch's."""
        return float(self.record["pixel_size_uncertainty_nm"])

    @property
    def pitch_relative_uncertainty(self) -> float:
        """The grid pitch's relative standard uncertainty (Type B): it scales every distance."""
        return float(self.record.get("pitch_uncertainty_nm", 0.0)) / float(self.record["pitch_nm"])

    @property
    def model_relative_uncertainty(self) -> float:
        """The distortion model choice's relative share of the pixel size's uncertainty (see
        :class:`~napari_mems_kin.calibration.lattice.GridFit`): it scales every distance."""
        return float(self.record.get("pixel_size_model_uncertainty_nm", 0.0)) / self.pixel_size_nm

    @property
    def model(self) -> str:
        """``none``, ``k1``, ``k1k2`` or ``k1k2c`` (:data:`~napari_mems_kin.calibration.lattice.MODELS`)."""
        return str(self.record["distortion_model"])

    @property
    def middle_px(self) -> np.ndarray:
        """The field's middle ``(x, y)``, px: the fixed distortion centre of ``none`` and ``k1``."""
        height, width = self.frame_shape_px
        return np.array([(width - 1) / 2.0, (height - 1) / 2.0])

    @property
    def radius_px(self) -> float:
        """The field's half-diagonal, px: the distortion's unit radius."""
        height, width = self.frame_shape_px
        return math.hypot(width, height) / 2.0

    def terms(self, values: np.ndarray | None = None) -> dict:
        """``a_x_nm, a_y_nm, k1, k2, c_x_px, c_y_px`` of ``values`` (the calibration's by default),
        with the model's fixed ones filled in."""
        p = dict(zip(self.names, self.values if values is None else values, strict=True))
        if "a_nm" in p:
            p["a_x_nm"] = p["a_y_nm"] = p["a_nm"]
        p.setdefault("k1", 0.0)
        p.setdefault("k2", 0.0)
        p.setdefault("c_x_px", float(self.middle_px[0]))
        p.setdefault("c_y_px", float(self.middle_px[1]))
        return {k: float(p[k]) for k in ("a_x_nm", "a_y_nm", "k1", "k2", "c_x_px", "c_y_px")}

    def summary(self) -> dict:
        """What ``summary.json`` records of it (``calibration``): the file, its hash, the grid it
        came from, the pixel sizes, the distortion model and its terms with their SEs."""
        se = np.sqrt(np.clip(np.diag(self.covariance), 0, None))
        r = self.record
        return {
            "file": self.path,
            "file_sha256": self.file_sha256,
            "grid_input": r.get("input"),
            "grid_input_sha256": r.get("input_sha256"),
            "version": r.get("version"),
            "frame_shape_px": list(self.frame_shape_px),
            "pitch_nm": r["pitch_nm"],
            "pitch_uncertainty_nm": r.get("pitch_uncertainty_nm", 0.0),
            "pixel_size_nm": self.pixel_size_nm,
            "pixel_size_uncertainty_nm": self.pixel_size_uncertainty_nm,
            "pixel_size_model_uncertainty_nm": r.get("pixel_size_model_uncertainty_nm", 0.0),
            "pixel_size_x_nm": r["pixel_size_x_nm"],
            "pixel_size_y_nm": r["pixel_size_y_nm"],
            "anisotropic": r["anisotropic"],
            "distortion_model": self.model,
            "terms": {n: float(v) for n, v in zip(self.names, self.values, strict=True)},
            "terms_se": {n: float(s) for n, s in zip(self.names, se, strict=True)},
            "residual_rms_nm": r.get("residual_rms_nm"),
            "n_points": r.get("n_points"),
        }


def _refuse(path, why: str) -> None:
    raise InputError(f"{path}: {why}; give a calib.json written by 'napari-mems-kin calibrate'")


def read_calibration(path: str | Path) -> Calibration:
    """``calib.json`` read and checked.

    Raises
    ------
    InputError
        A missing or unreadable file, one that is not a calibration, or one whose numbers do not
        hold together (a covariance of the wrong size, a pixel size that is not positive).
    """
    from ..io.files import file_sha256
    from ..untrusted import read_text_file

    text = read_text_file(path, "calibration", limit_bytes=_LIMIT_BYTES)
    try:
        record = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        _refuse(path, "not JSON")
    if not isinstance(record, dict) or record.get("kind") != CALIBRATION_KIND:
        _refuse(path, "not a grid calibration")
    try:
        names = tuple(str(n) for n in record["parameter_names"])
        values = np.asarray(record["parameters"], np.float64)
        covariance = np.asarray(record["covariance"], np.float64)
        shape = tuple(int(v) for v in record["frame_shape_px"])
        pixel = float(record["pixel_size_nm"])
        float(record["pixel_size_uncertainty_nm"]), float(record["pitch_nm"])
        float(record["pixel_size_x_nm"]), float(record["pixel_size_y_nm"])
        str(record["distortion_model"])
    except (KeyError, TypeError, ValueError):
        _refuse(path, "a field is missing or not a number")
    known = {"theta_rad", "t_x_px", "t_y_px", *DISTANCE_PARAMETERS}
    numbers = [
        float(record[key]) for key in ("pixel_size_uncertainty_nm", "pitch_nm", "pixel_size_x_nm", "pixel_size_y_nm")
    ] + [float(record.get(key, 0.0)) for key in ("pitch_uncertainty_nm", "pixel_size_model_uncertainty_nm")]
    if not all(math.isfinite(v) and v >= 0 for v in numbers) or min(numbers[1:4]) <= 0:
        _refuse(path, "a pixel size, the pitch or an uncertainty is not a positive number")
    if (
        values.shape != (len(names),)
        or covariance.shape != (len(names), len(names))
        or not set(names) <= known
        or not ({"a_nm"} <= set(names) or {"a_x_nm", "a_y_nm"} <= set(names))
        or len(shape) != 2
        or min(shape) < 1
        or not (0.1 <= pixel <= 1e5 and np.isfinite(values).all() and np.isfinite(covariance).all())
        or not numbers[0] <= 1e4  # the range of --pixel-size and --pixel-size-uncertainty
        or (np.diag(covariance) < 0).any()
    ):
        _refuse(path, "its fitted terms do not hold together")
    calibration = Calibration(
        path=str(path),
        file_sha256=file_sha256(path),
        record=record,
        names=names,
        values=values,
        covariance=covariance,
        frame_shape_px=shape,
    )
    if not _invertible(calibration):
        _refuse(path, "its distortion folds the field over (it cannot be undone inside the frame)")
    return calibration


def _invertible(calibration: Calibration) -> bool:
    """Whether the radial model grows with the radius out to the frame's farthest corner (and a
    half beyond), so that each image point has one ideal point."""
    p = calibration.terms()
    height, width = calibration.frame_shape_px
    corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], np.float64)
    farthest = np.max(np.hypot(corners[:, 0] - p["c_x_px"], corners[:, 1] - p["c_y_px"])) / calibration.radius_px
    rho2 = np.linspace(0.0, 1.5 * farthest, 256) ** 2
    return bool(np.all(1.0 + 3.0 * p["k1"] * rho2 + 5.0 * p["k2"] * rho2**2 > 0))


def check_frame_shape(calibration: Calibration, frame_shape_px: tuple[int, int]) -> None:
    """Refuse frames of another size than the grid's (another camera region, binning or camera)."""
    shape = tuple(int(v) for v in frame_shape_px)
    if shape != tuple(calibration.frame_shape_px):
        grid = "x".join(str(v) for v in calibration.frame_shape_px)
        raise InputError(
            f"the calibration {calibration.path} was made on {grid} px frames (Y x X), these are "
            f"{'x'.join(str(v) for v in shape)}: another camera region or binning; calibrate with a grid imaged "
            "with this setup"
        )


def _radial(r: np.ndarray, k1: float, k2: float, radius: float) -> np.ndarray:
    rho2 = (r / radius) ** 2
    return r * (1.0 + k1 * rho2 + k2 * rho2**2)


def distort_px(calibration: Calibration, x_px, y_px, values: np.ndarray | None = None) -> tuple:
    """The image (px) of ideal points ``(x_px, y_px)``: the model's radial distortion applied."""
    p = calibration.terms(values)
    ideal = np.stack([np.asarray(x_px, np.float64), np.asarray(y_px, np.float64)], axis=-1)
    image = radial_distortion_px(ideal, (p["c_x_px"], p["c_y_px"]), calibration.radius_px, p["k1"], p["k2"])
    return image[..., 0], image[..., 1]


def undistort_px(calibration: Calibration, x_px, y_px, values: np.ndarray | None = None) -> tuple:
    """The ideal points (px) whose images are ``(x_px, y_px)``: the inverse of :func:`distort_px`
    (see the module), to machine precision for distortions under a few percent."""
    p = calibration.terms(values)
    dx, dy = np.asarray(x_px, np.float64) - p["c_x_px"], np.asarray(y_px, np.float64) - p["c_y_px"]
    observed = np.hypot(dx, dy)
    if p["k1"] == 0.0 and p["k2"] == 0.0:
        return p["c_x_px"] + dx, p["c_y_px"] + dy
    radius, k1, k2 = calibration.radius_px, p["k1"], p["k2"]
    r = observed.copy()
    for _ in range(MAX_NEWTON_STEPS):
        rho2 = (r / radius) ** 2
        slope = 1.0 + 3.0 * k1 * rho2 + 5.0 * k2 * rho2**2
        step = (_radial(r, k1, k2, radius) - observed) / slope
        r = r - step
        if not np.any(np.abs(step) > 1e-12 * np.maximum(r, 1.0)):
            break
    off = np.abs(_radial(r, k1, k2, radius) - observed)
    if np.any(off[np.isfinite(off)] > 1e-6):
        far = float(np.nanmax(np.where(off > 1e-6, observed, np.nan)))
        raise InputError(
            f"the calibration {calibration.path}'s distortion cannot be undone {far:.0f} px from its centre (a "
            "localization outside the field it was fitted on); crop the stack to the grid's field"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(observed > 0, r / observed, 1.0)
    return p["c_x_px"] + dx * ratio, p["c_y_px"] + dy * ratio


def calibrated_positions_nm(calibration: Calibration, x_px, y_px, values: np.ndarray | None = None) -> tuple:
    """Object-plane positions (nm, the camera's axes) of localizations at ``(x_px, y_px)``:
    undistorted, then scaled by ``a_x``, ``a_y``."""
    p = calibration.terms(values)
    x, y = undistort_px(calibration, x_px, y_px, values)
    return x * p["a_x_nm"], y * p["a_y_nm"]


def apply_calibration(table: pd.DataFrame, calibration: Calibration) -> pd.DataFrame:
    """A localization table in the calibration's object plane: ``x_nm, y_nm`` from ``x_px, y_px``
    (:func:`calibrated_positions_nm`), their standard errors scaled by ``a_x``, ``a_y``. The
    table's other nm columns (``sigma_nm``, ``precision_nm``) are to be at the calibration's
    pixel size already (:func:`~napari_mems_kin.localization.localizer.at_pixel_size`, as the
    analysis does); the pixel columns are kept as fitted, so that drawn regions and the image
    still match.
    """
    out = table.copy()
    p = calibration.terms()
    out["x_nm"], out["y_nm"] = calibrated_positions_nm(calibration, out["x_px"].to_numpy(), out["y_px"].to_numpy())
    for axis, scale in (("x", p["a_x_nm"]), ("y", p["a_y_nm"])):
        if f"{axis}_se_px" in out:
            out[f"{axis}_se_nm"] = out[f"{axis}_se_px"].to_numpy(np.float64) * scale
    return out
