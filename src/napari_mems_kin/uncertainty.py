"""Uncertainty and statistics (sections III-A and III-B), from the tables alone.

Rest pairs measure the uncertainty (pooled standard deviations over the frames at each
position); steps give the step statistics, the rotation per step and the path's curvature.
Everything here is computed from the tables alone, so reading the CSVs back reproduces it.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from .errors import InputError
from .steps import path_length_nm, transients

__all__ = ["compare_devices", "curvature", "pooled_sd", "summarize", "uncertainty"]


def pooled_sd(values: np.ndarray, groups: np.ndarray) -> float:
    """Pooled standard deviation over groups: sqrt(sum (n_i - 1) s_i^2 / sum (n_i - 1)), NaNs skipped."""
    frame = pd.DataFrame({"v": values, "g": groups}).dropna()
    grouped = frame.groupby("g")["v"]
    dof = grouped.count() - 1
    squares = grouped.var(ddof=1) * dof
    total = dof[dof > 0].sum()
    return float(np.sqrt(squares[dof > 0].sum() / total)) if total > 0 else float("nan")


def uncertainty(sigma_x_nm: float, sigma_y_nm: float, orientation_sd_urad: float) -> tuple[float, float]:
    """Section III-B: displacement uncertainty sqrt(2 sx^2 + 2 sy^2) and stepwise rotation sqrt(2) s_theta."""
    return math.sqrt(2 * sigma_x_nm**2 + 2 * sigma_y_nm**2), math.sqrt(2) * orientation_sd_urad


def curvature(poses: pd.DataFrame, steps: pd.DataFrame) -> tuple[float, float]:
    """Slope of orientation on path length, rad/mm, and its standard error (linear regression)."""
    travelled = path_length_nm(poses, steps)
    theta = poses["theta_urad"].to_numpy()
    ok = np.isfinite(theta) & np.isfinite(travelled)
    if ok.sum() < 3 or np.ptp(travelled[ok]) == 0:
        return float("nan"), float("nan")
    fit = stats.linregress(travelled[ok] * 1e-6, theta[ok] * 1e-6)  # mm, rad
    return float(fit.slope), float(fit.stderr)


def _stats(values: np.ndarray, prefix: str) -> dict[str, float]:
    values = values[np.isfinite(values)]
    if not len(values):
        return {f"{prefix}_{k}_nm": float("nan") for k in ("mean", "sd", "min", "max")}
    return {
        f"{prefix}_mean_nm": float(values.mean()),
        f"{prefix}_sd_nm": float(values.std(ddof=1)) if len(values) > 1 else float("nan"),
        f"{prefix}_min_nm": float(values.min()),
        f"{prefix}_max_nm": float(values.max()),
    }


def _rest_uncertainties(poses: pd.DataFrame, settings: dict) -> dict:
    """Section III-B: pooled SDs over the frames at each position and the step uncertainties."""
    fpp = int(settings["frames_per_position"])
    position = np.floor_divide(poses["frame"].to_numpy() - int(settings["phase"]), fpp)
    sigma_x = pooled_sd(poses["x_nm"].to_numpy(), position)
    sigma_y = pooled_sd(poses["y_nm"].to_numpy(), position)
    sigma_theta = pooled_sd(poses["theta_urad"].to_numpy(), position)
    displacement_u, rotation_u = uncertainty(sigma_x, sigma_y, sigma_theta)
    return {"sigma_x_nm": sigma_x, "sigma_y_nm": sigma_y, "displacement_uncertainty_nm": displacement_u,
            "orientation_sd_urad": sigma_theta, "rotation_uncertainty_urad": rotation_u}


def _centroid_variance(sigma_nm: np.ndarray, weighted: bool) -> float:
    """Variance per axis (nm^2) of a centroid of particles of precisions ``sigma_nm``: inverse-
    variance weighted, ``1 / sum(1 / sigma^2)``, or plain, ``sum(sigma^2) / n^2``."""
    sigma_nm = sigma_nm[np.isfinite(sigma_nm) & (sigma_nm > 0)]
    if not len(sigma_nm):
        return float("nan")
    if weighted:
        return float(1.0 / np.sum(1.0 / sigma_nm**2))
    return float(np.sum(sigma_nm**2) / len(sigma_nm) ** 2)


def _particle_precisions(localizations: pd.DataFrame, role: str) -> pd.DataFrame:
    """Per particle of ``role``: the median eq. (1) precision of its converged fits (nm) and its
    first position (nm)."""
    fits = localizations[(localizations["role"] == role) & (localizations["status"] == "converged")
                         & (localizations["particle"] >= 0)].sort_values("frame")
    grouped = fits.groupby("particle")
    return pd.DataFrame({"sigma_nm": grouped["precision_nm"].median(), "x_nm": grouped["x_nm"].first(),
                         "y_nm": grouped["y_nm"].first()})


def _precision_limits(localizations: pd.DataFrame, settings: dict) -> dict:
    """Eq. (1)-(2): the precision the localizations allow, per particle, centroid, displacement,
    rotation; with the registration's weighting, and with what the references' correction adds
    (their centroid's noise) so that it compares like with like with the measured uncertainty."""
    weighted = settings.get("weighting", "none") == "inverse_variance"
    device_fits = localizations[(localizations["role"] == "device") & (localizations["status"] == "converged")]
    precisions = device_fits["precision_nm"].to_numpy(np.float64)
    loc_precision = float(np.median(precisions[np.isfinite(precisions)])) if np.isfinite(precisions).any() \
        else float("nan")  # none: an uncalibrated camera
    device = _particle_precisions(localizations, "device")
    variance = _centroid_variance(device["sigma_nm"].to_numpy(), weighted)
    if weighted:  # the plain centroid is reached through the rotation, over the lever (half on each axis)
        variance += _lever(device) ** 2 / 2 * (_rotation_precision(device, weighted) * 1e-6) ** 2
    if settings.get("reference_correction_used", "none") != "none":
        variance += _centroid_variance(_particle_precisions(localizations, "reference")["sigma_nm"].to_numpy(),
                                       weighted)
    centroid = math.sqrt(variance) if np.isfinite(variance) else float("nan")
    return {"localization_precision_nm": loc_precision, "centroid_precision_nm": centroid,
            "displacement_precision_nm": centroid * math.sqrt(2),
            "rotation_precision_urad": _rotation_precision(device, weighted)}


def _step_statistics(steps: pd.DataFrame, settings: dict) -> dict:
    """Section III-A: step sizes (all and the first N), their scale uncertainty, rotation per step."""
    is_step = (steps["kind"] == "step").to_numpy()
    step_distance = steps["distance_nm"].to_numpy()[is_step]
    first_n = int(settings["first_n"])
    relative_scale = float(settings.get("pixel_size_uncertainty_nm", 0.0)) / float(settings["pixel_size_nm"])
    finite_steps = step_distance[np.isfinite(step_distance)]
    rotations = steps["dtheta_urad"].to_numpy()[is_step]
    rotations = rotations[np.isfinite(rotations)]
    return {
        **_stats(step_distance, "step"),
        "first_n": first_n,
        **_stats(step_distance[:first_n], "step_first_n"),
        "step_mean_scale_uncertainty_nm": float(finite_steps.mean() * relative_scale) if len(finite_steps) else float("nan"),
        "rotation_per_step_mean_urad": float(rotations.mean()) if len(rotations) else float("nan"),
        "rotation_per_step_sd_urad": float(rotations.std(ddof=1)) if len(rotations) > 1 else float("nan"),
    }


def _transient_summary(steps: pd.DataFrame, settings: dict) -> dict:
    """Runs of steps below ``transient_fraction`` of the median step."""
    step_distance = steps.loc[steps["kind"] == "step", "distance_nm"].to_numpy()
    median_step = float(np.nanmedian(step_distance)) if len(step_distance) else float("nan")
    threshold = float(settings["transient_fraction"]) * median_step
    found = transients(step_distance, threshold, int(settings["transient_min_steps"]))
    finite_steps = step_distance[np.isfinite(step_distance)]
    return {
        "transient_threshold_nm": threshold,
        "fraction_steps_above_threshold": float(np.mean(finite_steps >= threshold)) if len(finite_steps) else float("nan"),
        "transients": found.to_dict(orient="records"),
    }


def summarize(localizations: pd.DataFrame, poses: pd.DataFrame, steps: pd.DataFrame, settings: dict) -> dict:
    """The numbers of ``summary.json`` from the three tables and the analysis settings.

    ``settings`` holds ``pixel_size_nm``, ``pixel_size_uncertainty_nm``, ``frames_per_position``,
    ``phase``, ``first_n``, ``transient_fraction``, ``transient_min_steps``.
    """
    role = localizations.groupby("particle")["role"].first() if len(localizations) else pd.Series(dtype=object)
    n_device = int((role == "device").sum())
    n_reference = int((role == "reference").sum())
    is_step = (steps["kind"] == "step").to_numpy()
    slope, slope_se = curvature(poses, steps)
    summary = {
        "n_frames": int(len(poses)),
        "n_device_particles": n_device,
        "n_reference_particles": n_reference,
        "drift_corrected": bool(n_reference > 0),
        "n_steps": int(is_step.sum()),
        "n_rests": int((~is_step).sum()),
        "n_frames_without_pose": int(poses["x_nm"].isna().sum()),
        **_rest_uncertainties(poses, settings),
        **_precision_limits(localizations, settings),
        **_step_statistics(steps, settings),
        "curvature_rad_per_mm": slope,
        "curvature_se_rad_per_mm": slope_se,
        **_transient_summary(steps, settings),
    }
    return summary


def _lever(device: pd.DataFrame) -> float:
    """Distance (nm) from the weighted centroid (1 / sigma^2) to the plain centroid of the particles."""
    device = device[np.isfinite(device["sigma_nm"]) & (device["sigma_nm"] > 0)]
    if len(device) < 2:
        return 0.0
    xy = device[["x_nm", "y_nm"]].to_numpy()
    w = 1 / device["sigma_nm"].to_numpy() ** 2
    return float(np.hypot(*((w @ xy) / w.sum() - xy.mean(axis=0))))


def _rotation_precision(device: pd.DataFrame, weighted: bool) -> float:
    """The orientation precision the localizations allow, urad: ``1 / sqrt(sum r^2 / sigma^2)``
    (weighted) or ``sqrt(sum sigma^2 r^2) / sum r^2`` (plain), r from the centroid; with equal
    precisions both are ``sigma / (sqrt(eta) r_rms)``."""
    device = device[np.isfinite(device["sigma_nm"]) & (device["sigma_nm"] > 0)]
    if len(device) < 2:
        return float("nan")
    sigma = device["sigma_nm"].to_numpy()
    xy = device[["x_nm", "y_nm"]].to_numpy()
    w = 1 / sigma**2 if weighted else np.ones(len(sigma))
    r2 = np.sum((xy - (w @ xy) / w.sum()) ** 2, axis=1)
    if not r2.sum() > 0:
        return float("nan")
    if weighted:
        return float(1e6 / np.sqrt(np.sum(r2 / sigma**2)))
    return float(1e6 * np.sqrt(np.sum(sigma**2 * r2)) / np.sum(r2))


def compare_devices(steps_a: pd.DataFrame, steps_b: pd.DataFrame, first_n: int | None = None) -> dict:
    """Two devices' step sizes over their first ``first_n`` steps: means, SDs and Welch's t-test."""
    def sizes(steps: pd.DataFrame) -> np.ndarray:
        values = steps.loc[steps["kind"] == "step", "distance_nm"].to_numpy()
        values = values[:first_n] if first_n else values
        return values[np.isfinite(values)]

    a, b = sizes(steps_a), sizes(steps_b)
    if len(a) < 2 or len(b) < 2:
        raise InputError("each device needs at least 2 steps to compare; check the steps tables")
    test = stats.ttest_ind(a, b, equal_var=False)
    return {
        "n_a": int(len(a)), "n_b": int(len(b)),
        "mean_a_nm": float(a.mean()), "mean_b_nm": float(b.mean()),
        "sd_a_nm": float(a.std(ddof=1)), "sd_b_nm": float(b.std(ddof=1)),
        "difference_nm": float(a.mean() - b.mean()),
        "t_statistic": float(test.statistic), "p_value": float(test.pvalue),
    }
