"""From the device's poses to the paper's analyses (sections III-A and III-B).

Successive frames form pairs; a pair is a ``step`` if the actuator was pulsed between them and a
``rest`` otherwise, from the frames per position and the phase. Rest pairs measure the
uncertainty (pooled standard deviations over the frames at each position); steps give the step
sizes, their statistics and time series, rotation per step, the path's curvature and transients.
Everything here is computed from the tables alone, so reading the CSVs back reproduces it.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats

from .errors import InputError

__all__ = ["STEP_COLUMNS", "classify_pairs", "compare_devices", "curvature", "find_phase", "pooled_sd",
           "check_frames_per_position", "path_length_nm", "steps_table", "summarize", "transients", "uncertainty"]

STEP_COLUMNS = ["interval", "frame_a", "frame_b", "kind", "dx_nm", "dy_nm", "distance_nm", "along_nm",
                "dtheta_urad"]


def classify_pairs(frames: np.ndarray, frames_per_position: int, phase: int) -> np.ndarray:
    """``True`` where the pair (frames[i], frames[i + 1]) straddles an actuator step.

    Frame ``f`` belongs to position ``floor((f - phase) / frames_per_position)``; frames before
    ``phase`` form a partial first position.
    """
    position = np.floor_divide(np.asarray(frames) - phase, frames_per_position)
    return np.diff(position) != 0


def _pair_distances(poses: pd.DataFrame) -> np.ndarray:
    xy = poses[["x_nm", "y_nm"]].to_numpy()
    return np.hypot(*np.diff(xy, axis=0).T)


def find_phase(poses: pd.DataFrame, frames_per_position: int) -> int:
    """The phase whose rest pairs move least (mean of the smaller-moving pairs); 0 with one frame a
    position.

    Raises
    ------
    InputError
        If the frames per position do not fit the data (see :func:`check_frames_per_position`).
    """
    if frames_per_position == 1:
        check_frames_per_position(poses, 1, 0)
        return 0
    distance = _pair_distances(poses)
    frames = poses["frame"].to_numpy()
    best, best_score = 0, np.inf
    for phase in range(frames_per_position):
        rest = ~classify_pairs(frames, frames_per_position, phase)
        score = np.nanmean(distance[rest]) if rest.any() else np.inf
        if score < best_score:
            best, best_score = phase, score
    check_frames_per_position(poses, frames_per_position, best)
    return best


def _mismatch(distance: np.ndarray, step: np.ndarray) -> float | None:
    """How badly a step/rest labelling fits bimodal pair distances, or None if they are not bimodal.

    The split between rests and steps lies halfway between the 10th and 90th percentiles; the
    mismatch is the larger of the fraction of rests above it and (less strictly, for transients
    of short steps) half the fraction of steps below it.
    """
    finite = np.isfinite(distance)
    if finite.sum() < 4:
        return None
    low, high = np.percentile(distance[finite], [10, 90])
    if not high > 3 * low:
        return None  # not bimodal: the device barely moves, nothing to check
    split = 0.5 * (low + high)
    rest, step = ~step & finite, step & finite
    rest_above = np.mean(distance[rest] > split) if rest.any() else 0.0
    step_below = np.mean(distance[step] < split) if step.any() else 0.0
    return max(rest_above, 0.5 * step_below)


def check_frames_per_position(poses: pd.DataFrame, frames_per_position: int, phase: int) -> None:
    """Refuse a frames-per-position under which many 'rests' move like steps (or 'steps' like rests).

    Raises
    ------
    InputError
        Naming the frames per position the data look like, when one fits.
    """
    distance = _pair_distances(poses)
    frames = poses["frame"].to_numpy()
    mismatch = _mismatch(distance, classify_pairs(frames, frames_per_position, phase))
    if mismatch is None or mismatch <= 0.15:
        return
    fits = {ph: _mismatch(distance, classify_pairs(frames, frames_per_position, ph)) for ph in range(frames_per_position)}
    right_phase = [ph for ph, f in fits.items() if f is not None and f <= 0.15]
    if right_phase:  # the count is right, the phase is not
        raise InputError(f"--phase {phase} does not match the data: its rests move like steps; the data look like "
                         f"--phase {right_phase[0]} (or use --phase auto)")
    hint = None
    for n in range(1, 9):
        fits_n = [_mismatch(distance, classify_pairs(frames, n, ph)) for ph in range(n)]
        if min((f for f in fits_n if f is not None), default=1.0) <= 0.15:
            hint = n
            break
    raise InputError(
        f"--frames-per-position {frames_per_position} does not match the data: {mismatch:.0%} of the pairs it "
        "calls rests move like steps (or steps like rests)"
        + (f"; the data look like {hint} frames per position" if hint else "")
        + "; give the number of images taken at each actuator position"
    )


def steps_table(poses: pd.DataFrame, frames_per_position: int, phase: int) -> pd.DataFrame:
    """One row per pair of successive frames (see :data:`STEP_COLUMNS`).

    ``along_nm`` projects each displacement on the mean direction of the steps.
    """
    frames = poses["frame"].to_numpy()
    xy = poses[["x_nm", "y_nm"]].to_numpy()
    theta = poses["theta_urad"].to_numpy()
    d = np.diff(xy, axis=0)
    step = classify_pairs(frames, frames_per_position, phase)
    mean_step = np.nanmean(d[step], axis=0) if step.any() else np.array([np.nan, np.nan])
    norm = np.hypot(*mean_step)
    direction = mean_step / norm if norm > 0 else np.array([1.0, 0.0])
    return pd.DataFrame({
        "interval": np.arange(len(d)),
        "frame_a": frames[:-1],
        "frame_b": frames[1:],
        "kind": np.where(step, "step", "rest"),
        "dx_nm": d[:, 0],
        "dy_nm": d[:, 1],
        "distance_nm": np.hypot(d[:, 0], d[:, 1]),
        "along_nm": d @ direction,
        "dtheta_urad": np.diff(theta),
    })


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


def path_length_nm(poses: pd.DataFrame, steps: pd.DataFrame) -> np.ndarray:
    """Distance travelled along the path up to each frame, nm (NaN where the pose is missing).

    Successive frames with a pose add their displacement when a step lies between them; a frame
    without a pose is bridged, so a missing frame does not drop its step from the path.
    """
    xy = poses[["x_nm", "y_nm"]].to_numpy()
    position = np.concatenate([[0], np.cumsum((steps["kind"] == "step").to_numpy())])
    valid = np.flatnonzero(np.isfinite(xy).all(axis=1))
    travelled = np.full(len(xy), np.nan)
    if not len(valid):
        return travelled
    moved = position[valid[1:]] != position[valid[:-1]]
    hops = np.hypot(*np.diff(xy[valid], axis=0).T) * moved
    travelled[valid] = np.concatenate([[0.0], np.cumsum(hops)])
    return travelled


def curvature(poses: pd.DataFrame, steps: pd.DataFrame) -> tuple[float, float]:
    """Slope of orientation on path length, rad/mm, and its standard error (linear regression)."""
    travelled = path_length_nm(poses, steps)
    theta = poses["theta_urad"].to_numpy()
    ok = np.isfinite(theta) & np.isfinite(travelled)
    if ok.sum() < 3 or np.ptp(travelled[ok]) == 0:
        return float("nan"), float("nan")
    fit = stats.linregress(travelled[ok] * 1e-6, theta[ok] * 1e-6)  # mm, rad
    return float(fit.slope), float(fit.stderr)


def transients(step_distance_nm: np.ndarray, threshold_nm: float, min_steps: int = 2) -> pd.DataFrame:
    """Runs of at least ``min_steps`` consecutive steps below ``threshold_nm``.

    Returns ``start_step, length_steps, min_nm`` (``start_step`` counts steps from 0).
    """
    below = np.asarray(step_distance_nm) < threshold_nm
    runs, start = [], None
    for index, flag in enumerate(np.append(below, False)):
        if flag and start is None:
            start = index
        elif not flag and start is not None:
            if index - start >= min_steps:
                runs.append((start, index - start, float(np.min(step_distance_nm[start:index]))))
            start = None
    return pd.DataFrame(runs, columns=["start_step", "length_steps", "min_nm"])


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


def summarize(localizations: pd.DataFrame, poses: pd.DataFrame, steps: pd.DataFrame, settings: dict) -> dict:
    """The numbers of ``summary.json`` from the three tables and the analysis settings.

    ``settings`` holds ``pixel_size_nm``, ``pixel_size_uncertainty_nm``, ``frames_per_position``,
    ``phase``, ``first_n``, ``transient_fraction``, ``transient_min_steps``.
    """
    role = localizations.groupby("particle")["role"].first() if len(localizations) else pd.Series(dtype=object)
    n_device = int((role == "device").sum())
    n_reference = int((role == "reference").sum())
    fpp = int(settings["frames_per_position"])
    position = np.floor_divide(poses["frame"].to_numpy() - int(settings["phase"]), fpp)
    sigma_x = pooled_sd(poses["x_nm"].to_numpy(), position)
    sigma_y = pooled_sd(poses["y_nm"].to_numpy(), position)
    sigma_theta = pooled_sd(poses["theta_urad"].to_numpy(), position)
    displacement_u, rotation_u = uncertainty(sigma_x, sigma_y, sigma_theta)
    device_fits = localizations[(localizations["role"] == "device") & (localizations["status"] == "converged")]
    loc_precision = float(np.nanmedian(device_fits["precision_nm"])) if len(device_fits) else float("nan")
    centroid = loc_precision / math.sqrt(n_device) if n_device else float("nan")
    is_step = (steps["kind"] == "step").to_numpy()
    step_distance = steps["distance_nm"].to_numpy()[is_step]
    first_n = int(settings["first_n"])
    slope, slope_se = curvature(poses, steps)
    pixel = float(settings["pixel_size_nm"])
    relative_scale = float(settings.get("pixel_size_uncertainty_nm", 0.0)) / pixel
    median_step = float(np.nanmedian(step_distance)) if len(step_distance) else float("nan")
    threshold = float(settings["transient_fraction"]) * median_step
    found = transients(step_distance, threshold, int(settings["transient_min_steps"]))
    finite_steps = step_distance[np.isfinite(step_distance)]
    rotations = steps["dtheta_urad"].to_numpy()[is_step]
    rotations = rotations[np.isfinite(rotations)]
    rotation_stats = {"mean": float(rotations.mean()) if len(rotations) else float("nan"),
                      "sd": float(rotations.std(ddof=1)) if len(rotations) > 1 else float("nan")}
    summary = {
        "n_frames": int(len(poses)),
        "n_device_particles": n_device,
        "n_reference_particles": n_reference,
        "drift_corrected": bool(n_reference > 0),
        "n_steps": int(is_step.sum()),
        "n_rests": int((~is_step).sum()),
        "n_frames_without_pose": int(poses["x_nm"].isna().sum()),
        "sigma_x_nm": sigma_x,
        "sigma_y_nm": sigma_y,
        "displacement_uncertainty_nm": displacement_u,
        "orientation_sd_urad": sigma_theta,
        "rotation_uncertainty_urad": rotation_u,
        "localization_precision_nm": loc_precision,
        "centroid_precision_nm": centroid,
        "displacement_precision_nm": centroid * math.sqrt(2),
        "rotation_precision_urad": _rotation_precision(localizations, loc_precision, n_device),
        **_stats(step_distance, "step"),
        "first_n": first_n,
        **_stats(step_distance[:first_n], "step_first_n"),
        "step_mean_scale_uncertainty_nm": float(finite_steps.mean() * relative_scale) if len(finite_steps) else float("nan"),
        "rotation_per_step_mean_urad": rotation_stats["mean"],
        "rotation_per_step_sd_urad": rotation_stats["sd"],
        "curvature_rad_per_mm": slope,
        "curvature_se_rad_per_mm": slope_se,
        "transient_threshold_nm": threshold,
        "fraction_steps_above_threshold": float(np.mean(finite_steps >= threshold)) if len(finite_steps) else float("nan"),
        "transients": found.to_dict(orient="records"),
    }
    return summary


def _rotation_precision(localizations: pd.DataFrame, loc_precision: float, n_device: int) -> float:
    """sigma_loc / (sqrt(eta) r_rms): the orientation precision the localizations allow, urad."""
    device = localizations[localizations["role"] == "device"]
    if n_device < 2 or device.empty:
        return float("nan")
    first = device[device["frame"] == device["frame"].min()]
    xy = first[["x_nm", "y_nm"]].to_numpy()
    r_rms = float(np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1))))
    return loc_precision / (math.sqrt(len(xy)) * r_rms) * 1e6 if r_rms > 0 else float("nan")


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
