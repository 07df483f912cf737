"""Uncertainty and statistics (sections III-A and III-B), from the tables alone.

Rest pairs measure the uncertainty (pooled standard deviations over the frames at each
position); steps give the step statistics, the rotation per step and the path's curvature.
Everything here is computed from the tables alone, so reading the CSVs back reproduces it.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..config.parameters import Parameters
from .budget import Component, gum_budget
from .focus import focus_summary
from .hac import METHOD, SeriesEstimate, mean_estimate, ratio_estimate, sd_estimate
from .steps import DIRECTION_SJJ, position_of, step_sizes, steps_table, transients, travel_direction

__all__ = [
    "calibration_uncertainties",
    "curvature",
    "pooled_covariance",
    "pooled_sd",
    "summarize",
    "uncertainty",
    "uncertainty_budget",
]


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


def _stats(values: np.ndarray, prefix: str, noise_nm: float = float("nan"), noise_dof: float = 0.0) -> dict:
    """Mean, SD, min and max of ``values`` with the mean's and the SD's standard errors (HAC).

    ``_sd_nm`` is the sample SD (the histogram's, the paper's). ``_sd_corrected_nm`` is the
    actuator's own SD: corrected for the downward bias that autocorrelated steps give a sample SD
    (:func:`.hac.sd_estimate`) and with the measurement noise every step carries, ``noise_nm``
    (one step's noise along the path, from the rests, with ``noise_dof`` degrees of freedom),
    removed in quadrature; ``_sd_se_nm`` is its standard error, the noise estimate's own
    uncertainty included. ``_mean_dof`` are the mean's degrees of freedom; ``_approximate`` says
    that too few effective steps remain for the interval's coverage to hold (:data:`.hac.MIN_EFFECTIVE`),
    ``_sd_approximate`` the same of the SD's (judged on the squared deviations, which persist more).
    """
    values = values[np.isfinite(values)]
    mean = mean_estimate(values)
    sd = sd_estimate(values, mean)
    sd_value, sd_se = _without_noise(sd, noise_nm, noise_dof)
    return {
        f"{prefix}_mean_nm": mean.value,
        f"{prefix}_mean_se_nm": mean.se,
        f"{prefix}_mean_dof": mean.dof,
        f"{prefix}_sd_nm": float(values.std(ddof=1)) if len(values) > 1 else float("nan"),
        f"{prefix}_sd_se_nm": sd_se,
        f"{prefix}_sd_corrected_nm": sd_value,
        f"{prefix}_min_nm": float(values.min()) if len(values) else float("nan"),
        f"{prefix}_max_nm": float(values.max()) if len(values) else float("nan"),
        f"{prefix}_n_effective": mean.n_effective,
        f"{prefix}_autocorrelation": mean.autocorrelation,
        f"{prefix}_approximate": bool(mean.approximate),
        f"{prefix}_sd_approximate": bool(sd.approximate),
    }


def _without_noise(sd: SeriesEstimate, noise_nm: float, noise_dof: float) -> tuple[float, float]:
    """The SD ``sd`` (with its SE) less white noise of SD ``noise_nm`` in quadrature, and the SE
    of the result by the delta method (the noise variance's own variance ``2 u^4 / dof`` added);
    0 when the noise explains the whole scatter. Unchanged without a finite noise."""
    if not (np.isfinite(noise_nm) and noise_dof > 0 and np.isfinite(sd.value)):
        return sd.value, sd.se
    variance = sd.value**2 - noise_nm**2
    variance_se = math.sqrt((2 * sd.value * sd.se) ** 2 + 2 * noise_nm**4 / noise_dof)
    if variance <= 0:
        return 0.0, math.sqrt(variance_se)
    value = math.sqrt(variance)
    return value, min(variance_se / (2 * value), math.sqrt(variance_se))


def _position_of(poses: pd.DataFrame, frames_per_position: int, phase: int | None) -> np.ndarray:
    """The actuator position (T,) of each frame, from the frames per position and the phase; with
    no phase (stability mode: no positions) each frame is a position of its own."""
    if phase is None:
        return position_of(poses["frame"].to_numpy(), 1, 0)
    return position_of(poses["frame"].to_numpy(), int(frames_per_position), int(phase))


def pooled_covariance(values: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pooled within-group covariance of the columns of ``values``, pairwise over finite rows.

    Parameters
    ----------
    values : ndarray, (n, k)
    groups : ndarray, (n,)

    Returns
    -------
    covariance : ndarray, (k, k)
        ``sum_groups sum (v - mean_g)(w - mean_g) / sum_groups (n_g - 1)`` for each pair of
        columns, over the rows where both are finite (NaN without a group of two).
    dof : ndarray, (k, k) int
        The pooled degrees of freedom of each entry.
    """
    values = np.asarray(values, np.float64)
    k = values.shape[1]
    covariance, dof = np.full((k, k), np.nan), np.zeros((k, k), np.int64)
    for i in range(k):
        for j in range(i, k):
            ok = np.isfinite(values[:, i]) & np.isfinite(values[:, j])
            frame = pd.DataFrame({"a": values[ok, i], "b": values[ok, j], "g": np.asarray(groups)[ok]})
            grouped = frame.groupby("g")
            count = grouped["a"].transform("count")
            keep = count > 1
            da = frame["a"] - grouped["a"].transform("mean")
            db = frame["b"] - grouped["b"].transform("mean")
            total = int((grouped["a"].count() - 1).clip(lower=0).sum())
            dof[i, j] = dof[j, i] = total
            if total > 0:
                covariance[i, j] = covariance[j, i] = float((da * db)[keep].sum() / total)
    return covariance, dof


def _rest_uncertainties(poses: pd.DataFrame, position: np.ndarray) -> dict:
    """Section III-B: pooled SDs over the frames at each position, the step uncertainties
    (the paper's 2-D figure, per axis, along and across the path) and the covariance of a
    rest pair's difference in (x, y, theta)."""
    x, y, theta = (poses[c].to_numpy(np.float64) for c in ("x_nm", "y_nm", "theta_urad"))
    sigma_x, sigma_y, sigma_theta = (pooled_sd(v, position) for v in (x, y, theta))
    displacement_u, rotation_u = uncertainty(sigma_x, sigma_y, sigma_theta)
    direction = travel_direction(position, np.column_stack([x, y]), position, position)
    along = x * direction[:, 0] + y * direction[:, 1]
    across = -x * direction[:, 1] + y * direction[:, 0]
    sigma_along, sigma_across = pooled_sd(along, position), pooled_sd(across, position)
    covariance, dof = pooled_covariance(np.column_stack([x, y, theta]), position)
    pair_covariance = 2 * covariance  # the difference of two frames at one position
    sd = np.sqrt(np.diag(pair_covariance))
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = pair_covariance / np.outer(sd, sd)
    return {
        "sigma_x_nm": sigma_x,
        "sigma_y_nm": sigma_y,
        "displacement_uncertainty_nm": displacement_u,
        "step_uncertainty_x_nm": math.sqrt(2) * sigma_x,
        "step_uncertainty_y_nm": math.sqrt(2) * sigma_y,
        "sigma_along_nm": sigma_along,
        "sigma_across_nm": sigma_across,
        "step_distance_uncertainty_nm": math.sqrt(2) * sigma_along,
        "step_across_uncertainty_nm": math.sqrt(2) * sigma_across,
        "orientation_sd_urad": sigma_theta,
        "rotation_uncertainty_urad": rotation_u,
        "rest_dof": int(dof[0, 0]),
        "rest_pair_covariance": {
            "components": ["dx_nm", "dy_nm", "dtheta_urad"],
            "covariance": pair_covariance.tolist(),
            "correlation": correlation.tolist(),
            "dof": int(dof[0, 0]),
        },
        **_rest_chi2(poses, position),
    }


#: Rest-pair chi^2 / dof above ``1 + CHI2_SIGMAS sqrt(2 / dof)`` says the scatter exceeds the
#: localization error, below ``1 - CHI2_SIGMAS sqrt(2 / dof)`` that the errors overstate it.
CHI2_SIGMAS = 3.0


def _rest_chi2(poses: pd.DataFrame, position: np.ndarray) -> dict:
    """chi^2 / dof of the frames at each position about their weighted mean, against the poses'
    propagated standard errors, per component (x, y, theta); for two frames a position, each
    rest pair's ``d^2 / (se_a^2 + se_b^2)``. Near 1 when the fits' errors explain the scatter."""
    ratios, dofs = {}, {}
    for name, value, se in (
        ("x", "x_nm", "x_se_nm"),
        ("y", "y_nm", "y_se_nm"),
        ("theta", "theta_urad", "theta_se_urad"),
    ):
        if se not in poses.columns:
            ratios[name], dofs[name] = float("nan"), 0
            continue
        v, s = poses[value].to_numpy(np.float64), poses[se].to_numpy(np.float64)
        ok = np.isfinite(v) & np.isfinite(s) & (s > 0)
        frame = pd.DataFrame({"v": v[ok], "w": 1 / s[ok] ** 2, "g": position[ok]})
        grouped = frame.groupby("g")
        mean = (frame["v"] * frame["w"]).groupby(frame["g"]).transform("sum") / grouped["w"].transform("sum")
        chi2 = float((frame["w"] * (frame["v"] - mean) ** 2).sum())
        dof = int((grouped["v"].count() - 1).sum())
        ratios[name], dofs[name] = (chi2 / dof if dof else float("nan")), dof
    finite = [r for r in ratios.values() if np.isfinite(r)]

    def beyond(sign: float) -> list[str]:
        """The components whose chi^2 / dof lies CHI2_SIGMAS of its SD above (+1) or below (-1) 1."""
        return [
            name
            for name, r in ratios.items()
            if np.isfinite(r) and dofs[name] and sign * (r - 1) > CHI2_SIGMAS * math.sqrt(2 / dofs[name])
        ]

    def listed(names: list[str]) -> str:
        return ", ".join(names) + " (chi2/dof " + ", ".join(f"{ratios[n]:.3g}" for n in names) + ")"

    excess, deficit = beyond(1.0), beyond(-1.0)
    if not finite:
        verdict = "not evaluated: the poses carry no standard errors"
    elif excess or deficit:
        parts = []
        if excess:
            parts.append(
                "the rest-pair scatter exceeds the localization error in "
                + listed(excess)
                + ": something moves between frames at one position (stage jitter, vibration, rocking) beyond "
                "what the fits' errors explain"
            )
        if deficit:
            parts.append(
                "the rest-pair scatter is below the localization error in "
                + listed(deficit)
                + ": the poses' standard errors overstate the noise (and weight the registration by it); the "
                "measured uncertainties (sigma_x_nm, ...) are the ones to use"
            )
        verdict = "; ".join(parts)
    else:
        verdict = "consistent: the fits' standard errors explain the rest-pair scatter"
    return {"rest_pair_chi2_ratio": ratios, "rest_pair_chi2_dof": dofs, "rest_pair_consistency": verdict}


def _centroid_variance(sigma_nm: np.ndarray, weighted: bool) -> float:
    """Variance per axis (nm^2) of a centroid of particles of precisions ``sigma_nm``: inverse-
    variance weighted, ``1 / sum(1 / sigma^2)``, or plain, ``sum(sigma^2) / n^2``."""
    sigma_nm = sigma_nm[np.isfinite(sigma_nm) & (sigma_nm > 0)]
    if not len(sigma_nm):
        return float("nan")
    if weighted:
        return float(1.0 / np.sum(1.0 / sigma_nm**2))
    return float(np.sum(sigma_nm**2) / len(sigma_nm) ** 2)


def _particle_precisions(localizations: pd.DataFrame, poses: pd.DataFrame, role: str) -> pd.DataFrame:
    """Per particle of ``role``: the median eq. (1) precision of its converged fits (nm) and its
    position in the body (nm): each fit with its frame's pose undone (drift, centroid, rotation),
    the median over frames; so that particles first seen in different frames share one geometry.
    For references (which do not move with the device) their median position."""
    fits = localizations[
        (localizations["role"] == role) & (localizations["status"] == "converged") & (localizations["particle"] >= 0)
    ]
    xy = fits[["x_nm", "y_nm"]].to_numpy(np.float64)
    if role == "device" and len(fits) and len(poses):
        pose = poses.set_index("frame").reindex(fits["frame"].to_numpy())
        drift = np.column_stack(
            [
                pose.get("drift_x_nm", 0.0 * pose["x_nm"]).to_numpy(),
                pose.get("drift_y_nm", 0.0 * pose["x_nm"]).to_numpy(),
            ]
        )
        relative = xy - np.nan_to_num(drift) - pose[["x_nm", "y_nm"]].to_numpy()
        turn = pose["theta_urad"].fillna(0.0).to_numpy() * 1e-6  # counter-clockwise on screen: undo it
        c, s = np.cos(turn), np.sin(turn)
        xy = np.column_stack([c * relative[:, 0] - s * relative[:, 1], s * relative[:, 0] + c * relative[:, 1]])
    body = pd.DataFrame(
        {
            "particle": fits["particle"].to_numpy(),
            "x_nm": xy[:, 0],
            "y_nm": xy[:, 1],
            "precision_nm": fits.get("precision_nm", pd.Series(np.nan, index=fits.index)).to_numpy(),
        }
    )
    grouped = body.groupby("particle")
    return pd.DataFrame(
        {
            "sigma_nm": grouped["precision_nm"].median(),
            "x_nm": grouped["x_nm"].median(),
            "y_nm": grouped["y_nm"].median(),
        }
    )


def _precision_limits(
    localizations: pd.DataFrame, poses: pd.DataFrame, weighting: str, reference_correction_used: str
) -> dict:
    """Eq. (1)-(2): the precision the localizations allow, stated in the same quantities as the
    measured uncertainties (per axis per frame, per axis per step, the 2-D step error, along the
    path, orientation per frame and rotation per step), with the registration's weighting and
    what the references' correction adds (their centroid's noise; their rotation's, carried over
    the lever to the device, when it is removed too)."""
    weighted = weighting == "inverse_variance"
    correction = reference_correction_used
    device_fits = localizations[(localizations["role"] == "device") & (localizations["status"] == "converged")]
    precisions = device_fits.get("precision_nm", pd.Series(np.nan, index=device_fits.index)).to_numpy(np.float64)
    loc_precision = (
        float(np.median(precisions[np.isfinite(precisions)])) if np.isfinite(precisions).any() else float("nan")
    )  # none: an uncalibrated camera
    device = _particle_precisions(localizations, poses, "device")
    orientation = _rotation_precision(device, weighted)  # urad
    isotropic = _centroid_variance(device["sigma_nm"].to_numpy(), weighted)
    lever = np.zeros(2)
    if weighted:  # the plain centroid is reached through the rotation, over the lever
        lever = _lever(device)
    covariance = isotropic * np.eye(2) + _turn_covariance(lever, orientation)
    orientation_variance = orientation**2
    if correction != "none":
        reference = _particle_precisions(localizations, poses, "reference")
        covariance = covariance + _centroid_variance(reference["sigma_nm"].to_numpy(), weighted) * np.eye(2)
        if correction == "rigid" and len(reference) >= 2:
            reference_rotation = _rotation_precision(reference, weighted)
            w = _weights(reference, weighted)
            centre = (w @ reference[["x_nm", "y_nm"]].to_numpy()) / w.sum()
            device_start = _first_centroid(poses)
            covariance = covariance + _turn_covariance(device_start - centre, reference_rotation)
            orientation_variance = orientation_variance + reference_rotation**2
    per_axis = np.sqrt(np.diag(covariance))
    direction = _mean_direction(poses)
    along = float(np.sqrt(direction @ covariance @ direction))
    orientation_total = math.sqrt(orientation_variance) if np.isfinite(orientation_variance) else float("nan")
    return {
        "localization_precision_nm": loc_precision,
        "centroid_precision_nm": float(np.sqrt(np.trace(covariance) / 2)),
        "centroid_precision_x_nm": float(per_axis[0]),
        "centroid_precision_y_nm": float(per_axis[1]),
        "step_precision_x_nm": math.sqrt(2) * float(per_axis[0]),
        "step_precision_y_nm": math.sqrt(2) * float(per_axis[1]),
        "displacement_precision_nm": float(np.sqrt(2 * np.trace(covariance))),
        "step_distance_precision_nm": math.sqrt(2) * along,
        "orientation_precision_urad": orientation_total,
        "rotation_precision_urad": math.sqrt(2) * orientation_total,
    }


def _turn_covariance(lever_nm: np.ndarray, rotation_sd_urad: float) -> np.ndarray:
    """(2, 2) nm^2: what a rotation error of SD ``rotation_sd_urad`` about a point does to a
    point ``lever_nm`` away from it (a shift perpendicular to the lever)."""
    if not np.isfinite(rotation_sd_urad):
        return np.zeros((2, 2))
    perpendicular = np.array([-lever_nm[1], lever_nm[0]])
    return np.outer(perpendicular, perpendicular) * (rotation_sd_urad * 1e-6) ** 2


def _first_centroid(poses: pd.DataFrame) -> np.ndarray:
    """The device's first measured centroid plus the drift there (its place in the raw frame), nm."""
    found = poses.dropna(subset=["x_nm", "y_nm"])
    if not len(found):
        return np.zeros(2)
    row = found.iloc[0]
    return np.array([row["x_nm"] + row.get("drift_x_nm", 0.0), row["y_nm"] + row.get("drift_y_nm", 0.0)])


def _mean_direction(poses: pd.DataFrame) -> np.ndarray:
    """Unit vector from the first to the last measured centroid ((1, 0) if they coincide)."""
    found = poses.dropna(subset=["x_nm", "y_nm"])[["x_nm", "y_nm"]].to_numpy()
    if len(found) < 2:
        return np.array([1.0, 0.0])
    chord = found[-1] - found[0]
    norm = np.hypot(*chord)
    return chord / norm if norm > 0 else np.array([1.0, 0.0])


def _measured_over_theory(summary: dict) -> dict:
    """Each measured uncertainty over its theoretical counterpart (the same quantity): 1 when
    registration and the instrument add nothing to the localizations' shot noise."""
    pairs = {
        "sigma_x_nm": "centroid_precision_x_nm",
        "sigma_y_nm": "centroid_precision_y_nm",
        "displacement_uncertainty_nm": "displacement_precision_nm",
        "step_distance_uncertainty_nm": "step_distance_precision_nm",
        "rotation_uncertainty_urad": "rotation_precision_urad",
    }
    ratios = {}
    for measured, theory in pairs.items():
        m, t = summary.get(measured, float("nan")), summary.get(theory, float("nan"))
        ratios[measured] = float(m / t) if np.isfinite(m) and np.isfinite(t) and t > 0 else float("nan")
    return ratios


def _step_statistics(
    steps: pd.DataFrame, params: Parameters, noise_nm: float = float("nan"), noise_dof: float = 0.0
) -> dict:
    """Section III-A: step sizes (all and the first N), rotation per step and the curvature, each
    with a standard error that accounts for the steps' autocorrelation (:mod:`.hac`)."""
    is_step = (steps["kind"] == "step").to_numpy()
    step_distance = step_sizes(steps)
    noise = dict(noise_nm=noise_nm, noise_dof=noise_dof)
    first_n = params.first_n
    relative_scale = params.pixel_size_uncertainty_nm / float(params.pixel_size_nm)
    finite_steps = step_distance[np.isfinite(step_distance)]
    rotations = steps["dtheta_urad"].to_numpy()[is_step]
    rotation_mean = mean_estimate(rotations)
    rotation_sd = sd_estimate(rotations, rotation_mean)
    curvature_estimate = _curvature_estimate(steps)
    return {
        **_stats(step_distance, "step", **noise),
        "first_n": first_n,
        **_stats(step_distance[:first_n], "step_first_n", **noise),
        "step_mean_scale_uncertainty_nm": float(finite_steps.mean() * relative_scale)
        if len(finite_steps)
        else float("nan"),
        "rotation_per_step_mean_urad": rotation_mean.value,
        "rotation_per_step_mean_se_urad": rotation_mean.se,
        "rotation_per_step_sd_urad": rotation_sd.value,
        "rotation_per_step_sd_se_urad": rotation_sd.se,
        "curvature_rad_per_mm": curvature_estimate.value,
        "curvature_se_rad_per_mm": curvature_estimate.se,
        "curvature_n_effective": curvature_estimate.n_effective,
        "curvature_dof": curvature_estimate.dof,
        "curvature_approximate": bool(curvature_estimate.approximate),
        "statistics_method": METHOD,
    }


def _curvature_estimate(steps: pd.DataFrame) -> SeriesEstimate:
    """Curvature from the per-step increments, ``sum dtheta / sum distance`` over the steps, rad/mm,
    with the HAC standard error of a ratio (the orientation's random walk and the steps'
    autocorrelation included; frames at rest, pseudo-replicates, left out)."""
    is_step = (steps["kind"] == "step").to_numpy()
    return ratio_estimate(steps["dtheta_urad"].to_numpy()[is_step] * 1e-6, step_sizes(steps) * 1e-6)


def curvature(poses: pd.DataFrame, steps: pd.DataFrame) -> tuple[float, float]:
    """Curvature of the path, rad/mm, and its standard error: the ratio of the steps' summed
    rotation to their summed length, with HAC errors (see :func:`_curvature_estimate`).

    ``poses`` is accepted for the older signature and not needed: the steps hold the increments.
    """
    estimate = _curvature_estimate(steps)
    return estimate.value, estimate.se


def _transient_summary(steps: pd.DataFrame, params: Parameters) -> dict:
    """Runs of steps below ``transient_fraction`` of the median step."""
    step_distance = step_sizes(steps)
    median_step = float(np.nanmedian(step_distance)) if len(step_distance) else float("nan")
    threshold = params.transient_fraction * median_step
    found = transients(step_distance, threshold, params.transient_min_steps)
    finite_steps = step_distance[np.isfinite(step_distance)]
    return {
        "transient_threshold_nm": threshold,
        "fraction_steps_above_threshold": float(np.mean(finite_steps >= threshold))
        if len(finite_steps)
        else float("nan"),
        "transients": found.to_dict(orient="records"),
    }


def summarize(
    localizations: pd.DataFrame,
    poses: pd.DataFrame,
    steps: pd.DataFrame,
    params: Parameters,
    phase: int | None = 0,
    reference_correction_used: str = "none",
    calibration_terms: dict | None = None,
) -> dict:
    """The numbers of ``summary.json`` from the three tables and the analysis's parameters.

    Parameters
    ----------
    localizations, poses, steps : DataFrame
        The result's tables (``localizations.csv``, ``poses.csv``, ``steps.csv``).
    params : Parameters
        What the analysis ran with, its pixel size set (the pixel size and its uncertainty,
        the frames per position, ``first_n``, the transients' parameters and the weighting are
        used).
    phase : int or None
        The phase used (the index of the first frame of the first position); None when the
        frames are no positions (stability mode: each frame is a position of its own, so
        there are no rest pairs).
    reference_correction_used : str
        How the references' motion was removed (``none``, ``translation`` or ``rigid``).
    calibration_terms : dict, optional
        A grid calibration's shares (:func:`calibration_uncertainties`): they take the pixel
        size's place in the budget.
    """
    role = localizations.groupby("particle")["role"].first() if len(localizations) else pd.Series(dtype=object)
    n_device = int((role == "device").sum())
    n_reference = int((role == "reference").sum())
    is_step = (steps["kind"] == "step").to_numpy()
    rest = _rest_uncertainties(poses, _position_of(poses, params.frames_per_position, phase))
    summary = {
        "n_frames": int(len(poses)),
        "n_device_particles": n_device,
        "n_reference_particles": n_reference,
        **({"n_stage_particles": int((role == "stage").sum())} if (role == "stage").any() else {}),
        "drift_corrected": bool(n_reference > 0),
        "n_steps": int(is_step.sum()),
        "n_rests": int((~is_step).sum()),
        "n_frames_without_pose": int(poses["x_nm"].isna().sum()),
        **rest,
        **_precision_limits(localizations, poses, params.weighting, reference_correction_used),
        **_step_statistics(steps, params, rest["step_distance_uncertainty_nm"], rest["rest_dof"]),
        **_transient_summary(steps, params),
        **focus_summary(localizations),
    }
    summary["measured_over_theory"] = _measured_over_theory(summary)
    summary["uncertainty_budget"] = uncertainty_budget(
        summary,
        steps,
        float(params.pixel_size_nm),
        params.pixel_size_uncertainty_nm,
        params.frames_per_position,
        calibration_terms,
    )
    summary["step_mean_combined_uncertainty_nm"] = summary["uncertainty_budget"]["step_mean"][
        "combined_standard_uncertainty"
    ]
    return summary


def _direction_bias_nm(summary: dict, mean_step_nm: float, frames_per_position: int) -> float:
    """The bias (nm) that the direction of travel's noise leaves in the mean step along the path:
    ``var(slope across) / (2 |slope|)``, the slope fitted to the mean poses of a full window of
    :func:`.steps.travel_direction` (its ``S_jj``, :data:`.steps.DIRECTION_SJJ`), each a mean of
    the frames per position, with the rests' across-path SD per frame. NaN without rests."""
    sigma = summary.get("sigma_across_nm", float("nan"))
    fpp = max(int(frames_per_position), 1)
    if not (np.isfinite(sigma) and np.isfinite(mean_step_nm) and abs(mean_step_nm) > 0):
        return float("nan")
    return float(sigma**2 / fpp / DIRECTION_SJJ / (2 * abs(mean_step_nm)))


def _split_type_a(total_se: float, noise_se: float) -> float:
    """The part of a Type A standard error beyond the measurement noise it holds:
    ``sqrt(max(total^2 - noise^2, 0))`` (the noise is listed as its own component)."""
    if not np.isfinite(total_se):
        return float("nan")
    if not np.isfinite(noise_se):
        return total_se
    return math.sqrt(max(total_se**2 - noise_se**2, 0.0))


def uncertainty_budget(
    summary: dict,
    steps: pd.DataFrame,
    pixel_size_nm: float,
    pixel_size_uncertainty_nm: float = 0.0,
    frames_per_position: int = 2,
    calibration_terms: dict | None = None,
) -> dict:
    """GUM budgets (JCGM 100) of the mean step, the curvature and one step's distance.

    Type A: the rest-pair scatter (the measurement noise every step carries, from the frames
    at rest) and the step-to-step variability (the actuator's own scatter beyond that noise,
    from the HAC standard error of the statistic less the noise's share, with the effective
    degrees of freedom ``n_eff - 1``). Type B: the pixel size, whose standard uncertainty
    (``pixel_size_uncertainty_nm``) scales every distance: sensitivity ``d/p`` for a distance
    ``d`` and ``-kappa/p`` for the curvature. The camera's gain enters only the theoretical
    precision (the photon counts), not any measured distance or angle, so it has no row here.

    With a grid calibration (``calibration_terms``, :func:`calibration_uncertainties`), two Type
    B rows take the pixel size's place: the grid fit's scale and distortion, propagated through
    their covariance, and the grid's pitch.

    Returns
    -------
    dict
        ``step_mean``, ``curvature``, ``step_distance``: each a :func:`.budget.gum_budget`.
    """
    pixel_nm = float(pixel_size_nm)
    u_pixel = float(pixel_size_uncertainty_nm or 0.0)
    distance = step_sizes(steps)
    n_steps = int(np.isfinite(distance).sum())
    rest_dof = float(summary.get("rest_dof", 0)) or math.nan
    mean_nm, mean_se = summary["step_mean_nm"], summary["step_mean_se_nm"]
    mean_dof = summary.get("step_mean_dof", max(summary["step_n_effective"] - 1, 1.0))
    mean_dof = mean_dof if np.isfinite(mean_dof) else math.nan
    step_noise = summary["step_distance_uncertainty_nm"]
    pixel_note = "pixel pitch's calibration (pixel_size_uncertainty_nm); scales every distance"

    def scale_rows(measurand: str, sensitivity: float, sensitivity_unit: str) -> list[Component]:
        if calibration_terms is None:
            return [Component("pixel size", "B", u_pixel, "nm", sensitivity, sensitivity_unit, note=pixel_note)]
        fit_u, pitch_u, unit = calibration_terms[measurand]
        return [
            Component(
                "grid calibration: scale and distortion",
                "B",
                fit_u,
                unit,
                note="the grid fit's pixel size and distortion terms (calibration), propagated through their "
                "covariance (the measurand recomputed from the poses with each term moved by its SE), and the "
                "distortion model choice's share of the pixel size",
            ),
            Component(
                "grid pitch",
                "B",
                pitch_u,
                unit,
                note="the grid's pitch uncertainty (its maker's, Type B), relative: scales every distance",
            ),
        ]

    mean_noise = step_noise / math.sqrt(n_steps) if n_steps else math.nan
    step_mean = gum_budget(
        "mean step size",
        mean_nm,
        "nm",
        [
            Component(
                "rest-pair scatter",
                "A",
                mean_noise,
                "nm",
                dof=rest_dof,
                required=False,
                note=f"each step's measurement noise along the path, sqrt(2) sigma_along / sqrt({n_steps}); "
                "without rests it stays inside the step-to-step variability",
            ),
            Component(
                "step-to-step variability",
                "A",
                _split_type_a(mean_se, mean_noise),
                "nm",
                dof=mean_dof,
                note="the actuator's scatter of step sizes beyond the noise: HAC standard error of the mean "
                "less the noise's share",
            ),
            *scale_rows("step_mean", mean_nm / pixel_nm, "nm/nm"),
            Component(
                "direction of travel",
                "B",
                _direction_bias_nm(summary, mean_nm, frames_per_position),
                "nm",
                required=False,
                note="each step is projected on a direction fitted to the neighbouring positions; the "
                "direction's own noise shortens the projection by E[1 - cos(error)]: bounded here by "
                "sigma_across^2 / (2 S_jj mean step)",
            ),
        ],
    )
    kappa, kappa_se = summary["curvature_rad_per_mm"], summary["curvature_se_rad_per_mm"]
    kappa_dof = summary.get("curvature_dof", max(summary["curvature_n_effective"] - 1, 1.0))
    kappa_dof = kappa_dof if np.isfinite(kappa_dof) else math.nan
    path_mm = float(np.nansum(distance)) * 1e-6
    rotation_noise = (
        summary["rotation_uncertainty_urad"] * 1e-6 * math.sqrt(n_steps) / path_mm if path_mm > 0 else math.nan
    )
    curvature_budget = gum_budget(
        "curvature",
        kappa,
        "rad/mm",
        [
            Component(
                "rest-pair scatter",
                "A",
                rotation_noise,
                "rad/mm",
                dof=rest_dof,
                required=False,
                note="each step's orientation noise, sqrt(2) sigma_theta sqrt(n) / path length; without rests "
                "it stays inside the variability",
            ),
            Component(
                "orientation random walk and step variability",
                "A",
                _split_type_a(kappa_se, rotation_noise),
                "rad/mm",
                dof=kappa_dof,
                note="HAC standard error of sum(dtheta) / sum(distance) over the steps less the noise's share",
            ),
            *scale_rows("curvature", -kappa / pixel_nm, "rad/mm per nm"),
        ],
    )
    step_distance = gum_budget(
        "distance of one step (of the mean size)",
        mean_nm,
        "nm",
        [
            Component(
                "rest-pair scatter",
                "A",
                step_noise,
                "nm",
                dof=rest_dof,
                note="sqrt(2) times the pooled SD along the path of the frames at rest",
            ),
            *scale_rows("step_distance", mean_nm / pixel_nm, "nm/nm"),
        ],
    )
    return {"step_mean": step_mean, "curvature": curvature_budget, "step_distance": step_distance}


def _weights(particles: pd.DataFrame, weighted: bool) -> np.ndarray:
    """Each particle's registration weight: ``1 / sigma^2`` or 1."""
    return 1 / particles["sigma_nm"].to_numpy() ** 2 if weighted else np.ones(len(particles))


def _lever(device: pd.DataFrame) -> np.ndarray:
    """Vector (2,) nm from the weighted centroid (1 / sigma^2) to the plain centroid of the particles."""
    device = device[np.isfinite(device["sigma_nm"]) & (device["sigma_nm"] > 0)]
    if len(device) < 2:
        return np.zeros(2)
    xy = device[["x_nm", "y_nm"]].to_numpy()
    w = _weights(device, True)
    return xy.mean(axis=0) - (w @ xy) / w.sum()


def _rotation_precision(device: pd.DataFrame, weighted: bool) -> float:
    """The orientation precision the localizations allow, urad: ``1 / sqrt(sum r^2 / sigma^2)``
    (weighted) or ``sqrt(sum sigma^2 r^2) / sum r^2`` (plain), r from the centroid; with equal
    precisions both are ``sigma / (sqrt(eta) r_rms)``."""
    device = device[np.isfinite(device["sigma_nm"]) & (device["sigma_nm"] > 0)]
    if len(device) < 2:
        return float("nan")
    sigma = device["sigma_nm"].to_numpy()
    xy = device[["x_nm", "y_nm"]].to_numpy()
    w = _weights(device, weighted)
    r2 = np.sum((xy - (w @ xy) / w.sum()) ** 2, axis=1)
    if not r2.sum() > 0:
        return float("nan")
    if weighted:
        return float(1e6 / np.sqrt(np.sum(r2 / sigma**2)))
    return float(1e6 * np.sqrt(np.sum(sigma**2 * r2)) / np.sum(r2))


def calibration_uncertainties(
    calibration, poses: pd.DataFrame, frames_per_position: int, phase: int | None
) -> dict[str, tuple[float, float, str]]:
    """A grid calibration's share of the uncertainty of the mean step, the curvature, one step's
    distance and the path length: ``(fit, pitch, unit)`` each.

    ``fit`` propagates the grid fit's covariance of the terms a distance depends on (the pixel
    sizes and the distortion, :data:`~napari_mems_kin.calibration.correction.DISTANCE_PARAMETERS`):
    the poses' positions are taken back to the image (distorted px), undistorted again with each
    term moved by +- its standard error, and the statistic recomputed from the steps they give;
    ``u = sqrt(g' C g)`` with ``g`` the central differences, and the model choice's relative share
    of the pixel size (a scale) in quadrature. ``pitch`` is the grid pitch's relative
    uncertainty times the statistic (it scales every distance and so every length; the curvature,
    a rotation per length, inversely). NaN without steps.

    Parameters
    ----------
    calibration : Calibration
    poses : DataFrame
        ``frame, x_nm, y_nm, theta_urad`` (poses.csv), in the calibration's object plane.
    frames_per_position, phase
        As the steps were labelled.
    """
    from ..calibration.correction import DISTANCE_PARAMETERS, calibrated_positions_nm, distort_px

    units = {"step_mean": "nm", "curvature": "rad/mm", "step_distance": "nm", "path_length": "nm"}
    nan = {name: (math.nan, math.nan, unit) for name, unit in units.items()}
    if phase is None or len(poses) < 2:
        return nan
    p0 = calibration.terms()
    xy = poses[["x_nm", "y_nm"]].to_numpy(np.float64)
    image_x, image_y = distort_px(calibration, xy[:, 0] / p0["a_x_nm"], xy[:, 1] / p0["a_y_nm"])

    def statistics(values: np.ndarray) -> np.ndarray:
        x, y = calibrated_positions_nm(calibration, image_x, image_y, values)
        steps = steps_table(poses.assign(x_nm=x, y_nm=y), frames_per_position, phase)
        size = step_sizes(steps)
        dtheta = steps["dtheta_urad"].to_numpy()[(steps["kind"] == "step").to_numpy()]
        both = np.isfinite(size) & np.isfinite(dtheta)
        path = float(np.nansum(size))
        kappa = float(np.sum(dtheta[both]) / np.sum(size[both])) if both.any() else math.nan  # urad/nm = rad/mm
        return np.array([np.nanmean(size) if np.isfinite(size).any() else math.nan, kappa, path])

    base = statistics(calibration.values)
    if not np.isfinite(base[0]):
        return nan
    moved = [i for i, name in enumerate(calibration.names) if name in DISTANCE_PARAMETERS]
    gradient = np.zeros((len(moved), 3))
    for row, i in enumerate(moved):
        h = math.sqrt(max(calibration.covariance[i, i], 0.0)) or 1e-9 * max(abs(calibration.values[i]), 1.0)
        up, down = calibration.values.copy(), calibration.values.copy()
        up[i] += h
        down[i] -= h
        gradient[row] = (statistics(up) - statistics(down)) / (2 * h)
    covariance = calibration.covariance[np.ix_(moved, moved)]
    propagated = np.clip(np.einsum("is,ij,js->s", gradient, covariance, gradient), 0, None)
    fit = np.sqrt(propagated + (base * calibration.model_relative_uncertainty) ** 2)
    pitch = np.abs(base) * calibration.pitch_relative_uncertainty
    mean, kappa, path = range(3)
    return {
        "step_mean": (float(fit[mean]), float(pitch[mean]), "nm"),
        "curvature": (float(fit[kappa]), float(pitch[kappa]), "rad/mm"),
        "step_distance": (float(fit[mean]), float(pitch[mean]), "nm"),
        "path_length": (float(fit[path]), float(pitch[path]), "nm"),
    }
