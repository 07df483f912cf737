"""Steps and rests (section III-A): successive frames paired, and each pair labelled.

Successive frames form pairs; a pair is a ``step`` if the actuator was pulsed between them and a
``rest`` otherwise, from the frames per position and the phase. Steps give the step sizes and
their time series, the path travelled and the transients.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .errors import InputError

__all__ = ["STEP_COLUMNS", "check_frames_per_position", "classify_pairs", "find_phase", "path_length_nm",
           "steps_table", "transients"]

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
