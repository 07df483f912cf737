"""Registration (section II-C): the constellation's pose per frame, and the references' correction.

Per frame, the device pose relative to its first frame is the centroid (translation) and an ICP
rotation of the centred point clouds, using only particles present in both frames so that a
missing particle does not shift the centroid. Reference particles, when there are any, are
registered the same way and their rigid motion (stage drift and vibration) is removed from the
device's positions first.

Positions are in nm throughout; angles in radians inside, micro-radians in the tables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from .errors import InputError
from .tracks import track_array

__all__ = ["POSE_COLUMNS", "Registration", "correct_with_references", "device_poses", "register", "remove_motion",
           "rigid_icp", "stage_motion_at"]

POSE_COLUMNS = ["frame", "x_nm", "y_nm", "theta_urad", "n_particles", "residual_nm", "drift_x_nm",
                "drift_y_nm", "drift_theta_urad"]

def rigid_icp(source: np.ndarray, target: np.ndarray, theta0: float = 0.0, max_iterations: int = 50,
              tolerance: float = 1e-12) -> tuple[float, float]:
    """Rotation of the centred point cloud ``source`` onto the centred ``target`` by ICP.

    Nearest-neighbour correspondences (target point to rotated source point), the closed-form
    2-D rotation ``atan2(sum a x b, sum a . b)`` of the matched pairs, iterated until the
    rotation changes by less than ``tolerance``.

    Parameters
    ----------
    source, target : ndarray, (n, 2)
        Centred clouds (their means subtracted), nm.
    theta0 : float
        Starting rotation, rad (the previous frame's, when tracking).

    Returns
    -------
    theta : float
        Rotation taking ``source`` onto ``target``, rad, counter-clockwise as ``atan2(dy, dx)``.
    residual : float
        RMS distance between matched pairs after the rotation, nm.
    """
    theta = float(theta0)
    matched = np.arange(len(target))
    for _ in range(max_iterations):
        c, s = np.cos(theta), np.sin(theta)
        rotated = source @ np.array([[c, s], [-s, c]])
        matched = cKDTree(rotated).query(target)[1]
        a, b = rotated[matched], target
        step = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
        theta += step
        if abs(step) < tolerance:
            break
    c, s = np.cos(theta), np.sin(theta)
    residual = np.sqrt(np.mean(np.sum((source[matched] @ np.array([[c, s], [-s, c]]) - target) ** 2, axis=1)))
    return theta, float(residual)


@dataclass(frozen=True)
class Registration:
    """Rigid motion of a constellation relative to its reference frame.

    Attributes
    ----------
    theta : ndarray, (T,)
        Rotation about the reference centroid, rad (NaN where unavailable).
    translation : ndarray, (T, 2)
        Translation of the reference centroid, nm.
    centroid : ndarray, (T, 2)
        Where the full constellation's centroid is in each frame, nm.
    reference_centroid : ndarray, (2,)
        Centroid of the constellation in its reference frame, nm.
    n_particles : ndarray, (T,)
        Particles used (present in both frames).
    residual : ndarray, (T,)
        ICP RMS residual, nm.
    reference_frame : int
        Row of the reference frame.
    """

    theta: np.ndarray
    translation: np.ndarray
    centroid: np.ndarray
    reference_centroid: np.ndarray
    n_particles: np.ndarray
    residual: np.ndarray
    reference_frame: int


def register(positions: np.ndarray) -> Registration:
    """Register a constellation, frame by frame, against its first well-populated frame.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Particle positions in nm, NaN where a particle is missing.

    Returns
    -------
    Registration
        With one particle only, rotation is NaN (translation only); frames sharing no particle
        with the reference frame are NaN throughout.
    """
    n_frames, n_particles, _ = positions.shape
    present = np.isfinite(positions).all(axis=2)
    counts = present.sum(axis=1)
    theta = np.full(n_frames, np.nan)
    translation = np.full((n_frames, 2), np.nan)
    used = np.zeros(n_frames, np.int64)
    residual = np.full(n_frames, np.nan)
    if n_particles == 0 or counts.max() == 0:
        return Registration(theta, translation, translation.copy(), np.full(2, np.nan), used, residual, 0)
    # the first frame holding at least half of the most any frame holds
    reference = int(np.flatnonzero(counts >= max(1, (counts.max() + 1) // 2))[0])
    c0 = positions[reference, present[reference]].mean(axis=0)
    previous = 0.0
    for f in range(n_frames):
        common = present[reference] & present[f]
        n = int(common.sum())
        used[f] = n
        if n == 0:
            continue
        mean_r = positions[reference, common].mean(axis=0)
        mean_f = positions[f, common].mean(axis=0)
        if n >= 2:
            angle, residual[f] = rigid_icp(positions[reference, common] - mean_r, positions[f, common] - mean_f,
                                           previous)
            previous = angle
            theta[f] = angle
        else:
            angle, residual[f] = 0.0, 0.0
        c, s = np.cos(angle), np.sin(angle)
        rotation = np.array([[c, -s], [s, c]])
        translation[f] = mean_f - rotation @ (mean_r - c0) - c0
    return Registration(theta, translation, c0 + translation, c0, used, residual, reference)


def remove_motion(positions: np.ndarray, motion: Registration) -> np.ndarray:
    """Positions (T, P, 2) with a registered rigid motion (e.g. of the references) undone."""
    theta = np.nan_to_num(motion.theta, nan=0.0)
    c, s = np.cos(theta), np.sin(theta)
    centred = positions - (motion.reference_centroid + motion.translation)[:, None, :]
    # inverse rotation, frame by frame
    x = c[:, None] * centred[..., 0] + s[:, None] * centred[..., 1]
    y = -s[:, None] * centred[..., 0] + c[:, None] * centred[..., 1]
    return np.stack([x, y], axis=-1) + motion.reference_centroid


def stage_motion_at(point: np.ndarray, motion: Registration) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (T, 2) nm that the registered rigid motion gives a fixed ``point``, and its
    rotation (T,) rad."""
    theta = np.nan_to_num(motion.theta, nan=0.0)
    c, s = np.cos(theta), np.sin(theta)
    d = point - motion.reference_centroid
    moved = np.column_stack([c * d[0] - s * d[1], s * d[0] + c * d[1]]) + motion.reference_centroid + motion.translation
    return moved - point, theta


def _refuse_missing_device(usable: pd.DataFrame, localizations: pd.DataFrame, n_frames: int) -> None:
    """Say why no device was found: clipped particles, tracks too short, or nothing found.

    Raises
    ------
    InputError
        Always.
    """
    seen = usable.groupby("particle")["frame"].nunique()
    saturated = localizations["flags"].str.contains("saturated", na=False) if "flags" in localizations else None
    if saturated is not None and saturated.any() and saturated.groupby(localizations["frame"]).all().mean() > 0.5:
        raise InputError(
            "in most frames the only particles found are saturated: a clipped particle sets the maximum, "
            "so t = b + (m - b)/k lies above the others; lower the exposure or give --absolute-threshold")
    if len(seen):
        raise InputError(
            f"no particle track lasts long enough to be the device: the longest is found in {seen.max()} of "
            f"{n_frames} frames (half are needed); restrict --frames or give --device-roi")
    raise InputError("no device particles were found; check the threshold (--k, --min-area) or give --device-roi")


def _positions(fits: pd.DataFrame, frame_index: np.ndarray) -> np.ndarray:
    """(T, P, 2) nm positions of the tracks among ``fits``, NaN where a track is not found."""
    ids = np.unique(fits["particle"].to_numpy())
    return track_array(fits["frame"].to_numpy(), fits["particle"].to_numpy(), fits["x_nm"].to_numpy(),
                       fits["y_nm"].to_numpy(), frame_index, ids)


def correct_with_references(positions: np.ndarray, reference: pd.DataFrame, frame_index: np.ndarray,
                            messages: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The device's positions with the references' rigid motion removed.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Device particle positions, nm.
    reference : DataFrame
        The reference particles' usable fits (``frame, particle, x_nm, y_nm``).
    frame_index : ndarray, (T,)
    messages : list of str
        Notes are appended.

    Returns
    -------
    positions : ndarray, (T, P, 2)
        Corrected, NaN where the stage motion is unknown.
    drift_xy_nm : ndarray, (T, 2)
        The stage motion at the device's first position.
    drift_theta_rad : ndarray, (T,)

    Raises
    ------
    InputError
        If the device and the references never share a frame.
    """
    stage = register(_positions(reference, frame_index))
    if reference["particle"].nunique() < 2:
        messages.append("one reference particle: drift is corrected in translation only")
    positions = remove_motion(positions, stage)  # NaN where the stage motion is unknown
    found = np.isfinite(positions).all(axis=2).any(axis=1)
    if not found.any():
        raise InputError("the device and the reference particles are never found in the same frame; "
                         "check --device-roi and --reference-roi")
    device_start = np.nanmean(positions[np.flatnonzero(found)[0]], axis=0)
    drift_xy, drift_theta = stage_motion_at(device_start, stage)
    missing = ~np.isfinite(stage.translation).all(axis=1)
    if missing.any():
        messages.append(f"{int(missing.sum())} frame(s) without reference particles: no pose there")
    return positions, drift_xy, drift_theta


def device_poses(localizations: pd.DataFrame, frame_index: np.ndarray, messages: list[str]) -> pd.DataFrame:
    """The device constellation's pose per frame (the table of ``poses.csv``).

    Parameters
    ----------
    localizations : DataFrame
        Fits with their ``particle`` and ``role``; converged, linked fits are used.
    frame_index : ndarray, (T,) int
        The frames analysed (a frame without the device keeps a NaN pose).
    messages : list of str
        Notes are appended.

    Returns
    -------
    DataFrame
        :data:`POSE_COLUMNS`, one row per frame of ``frame_index``.

    Raises
    ------
    InputError
        If there is no device, saying why.
    """
    usable = localizations[(localizations["particle"] >= 0) & (localizations["status"] == "converged")]
    device = usable[usable["role"] == "device"]
    reference = usable[usable["role"] == "reference"]
    n_device = device["particle"].nunique()
    if n_device == 0:
        _refuse_missing_device(usable, localizations, len(frame_index))
    positions = _positions(device, frame_index)
    drift_xy = np.zeros((len(frame_index), 2))
    drift_theta = np.zeros(len(frame_index))
    if len(reference):
        positions, drift_xy, drift_theta = correct_with_references(positions, reference, frame_index, messages)
    motion = register(positions)
    if n_device < 2:
        messages.append("one device particle: translation only, rotation is unavailable")
    poses = pd.DataFrame({
        "frame": frame_index,
        "x_nm": motion.centroid[:, 0],
        "y_nm": motion.centroid[:, 1],
        "theta_urad": motion.theta * 1e6,
        "n_particles": motion.n_particles,
        "residual_nm": motion.residual,
        "drift_x_nm": drift_xy[:, 0],
        "drift_y_nm": drift_xy[:, 1],
        "drift_theta_urad": drift_theta * 1e6,
    })
    lost = int(poses["x_nm"].isna().sum())
    if lost:
        messages.append(f"{lost} frame(s) where the device was not found: their pose is NaN, the rest is analysed")
    return poses[POSE_COLUMNS]
