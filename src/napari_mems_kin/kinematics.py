"""From localizations to the device's trajectory: tracks, roles and registration (section II-C).

Localizations are linked into particle tracks frame to frame (the motion between frames is far
below the particle spacing). Tracks that move together are the ``device`` constellation; tracks
that stay put are ``reference`` particles on the substrate. Per frame, the device pose relative
to its first frame is the centroid (translation) and an ICP rotation of the centred point
clouds, using only particles present in both frames so that a missing particle does not shift
the centroid. Reference particles, when there are any, are registered the same way and their
rigid motion (stage drift and vibration) is removed from the device's positions first.

Positions are in nm throughout; angles in radians inside, micro-radians in the tables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from .errors import InputError

__all__ = ["POSE_COLUMNS", "assign_roles", "link_tracks", "register", "rigid_groups", "rigid_icp", "track_array"]

POSE_COLUMNS = ["frame", "x_nm", "y_nm", "theta_urad", "n_particles", "residual_nm", "drift_x_nm",
                "drift_y_nm", "drift_theta_urad"]


def link_tracks(frames: np.ndarray, x: np.ndarray, y: np.ndarray, max_distance: float) -> np.ndarray:
    """Link points into tracks, frame by frame, by optimal assignment to the tracks' last positions.

    Parameters
    ----------
    frames : ndarray, (n,) int
        Frame of each point.
    x, y : ndarray, (n,) float
        Positions (any one length unit).
    max_distance : float
        Furthest a point may be from a track's last position and still join it (same unit). A
        track missing for some frames keeps its last position and is picked up again.

    Returns
    -------
    ndarray, (n,) int64
        Track id of each point, numbered 0, 1, ... in order of first appearance. Non-finite
        points get -1.
    """
    frames = np.asarray(frames)
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ids = np.full(len(frames), -1, np.int64)
    if not max_distance > 0:
        raise InputError(f"max link distance {max_distance}: must be positive")
    last = np.zeros((0, 2))
    order = np.argsort(frames, kind="stable")
    boundaries = np.flatnonzero(np.diff(frames[order])) + 1
    for rows in np.split(order, boundaries):
        rows = rows[np.isfinite(x[rows]) & np.isfinite(y[rows])]
        if not len(rows):
            continue
        points = np.column_stack([x[rows], y[rows]])
        assigned = np.full(len(rows), -1, np.int64)
        if len(last):
            distance = np.hypot(points[:, None, 0] - last[None, :, 0], points[:, None, 1] - last[None, :, 1])
            cost = np.where(distance <= max_distance, distance, 1e6 * max_distance + distance)
            point_index, track_index = linear_sum_assignment(cost)
            ok = distance[point_index, track_index] <= max_distance
            assigned[point_index[ok]] = track_index[ok]
        new = assigned < 0
        assigned[new] = len(last) + np.arange(new.sum())
        last = np.concatenate([last, points[new]]) if new.any() else last
        last[assigned] = points
        ids[rows] = assigned
    return ids


def _in_region(x_px: np.ndarray, y_px: np.ndarray, region) -> np.ndarray:
    """Whether points lie in a region: a rectangle ``(x0, y0, x1, y1)`` or a polygon
    ``[(x, y), ...]`` of three or more vertices (pixels of the first frame)."""
    x_px, y_px = np.asarray(x_px, np.float64), np.asarray(y_px, np.float64)
    if len(region) == 4 and np.ndim(region[0]) == 0:
        x0, y0, x1, y1 = region
        return (x_px >= min(x0, x1)) & (x_px < max(x0, x1)) & (y_px >= min(y0, y1)) & (y_px < max(y0, y1))
    from matplotlib.path import Path

    vertices = np.asarray(region, np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 2 or len(vertices) < 3:
        raise InputError(f"region {region!r}: give X0,Y0,X1,Y1 or a polygon of three or more (x, y) vertices")
    return Path(vertices).contains_points(np.column_stack([x_px, y_px]))


def rigid_groups(positions: np.ndarray, tolerance: float, min_common: int = 3) -> np.ndarray:
    """Group tracks that keep their mutual distances: the particles of one rigid body.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Track positions, NaN where a track is missing.
    tolerance : float
        Two tracks are rigidly linked if their separation varies (5th to 95th percentile over
        the frames they share) by less than this; groups are the connected components.
    min_common : int
        Tracks sharing fewer frames are not linked.

    Returns
    -------
    ndarray, (P,) int64
        Group label of each track, 0, 1, ... in order of first track.
    """
    n = positions.shape[1]
    parent = np.arange(n)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            separation = np.hypot(*(positions[:, i] - positions[:, j]).T)
            separation = separation[np.isfinite(separation)]
            if len(separation) >= min_common:
                low, high = np.percentile(separation, [5, 95])
                if high - low < tolerance:
                    parent[root(j)] = root(i)
    roots = np.array([root(i) for i in range(n)])
    _, labels = np.unique(roots, return_inverse=True)
    order = {label: k for k, label in enumerate(dict.fromkeys(labels))}
    return np.array([order[label] for label in labels], np.int64)


def _net_motion(positions: np.ndarray) -> np.ndarray:
    """Distance (P,) each track moves between the medians of the first and last tenth of its frames."""
    out = np.zeros(positions.shape[1])
    for k in range(positions.shape[1]):
        track = positions[:, k][np.isfinite(positions[:, k]).all(axis=1)]
        if len(track):
            m = max(1, len(track) // 10)
            out[k] = np.hypot(*(np.median(track[-m:], axis=0) - np.median(track[:m], axis=0)))
    return out


def assign_roles(tracks: pd.DataFrame, n_frames: int, pixel_size_nm: float, device_roi=None,
                 reference_rois=(), min_presence: float = 0.5, still_nm: float = 50.0) -> pd.Series:
    """The role of each track: ``device``, ``reference`` or ``unassigned``.

    Automatically, tracks present in at least ``min_presence`` of the frames are grouped into
    rigid bodies (:func:`rigid_groups`, tolerance ``still_nm``): the device's particles keep their
    mutual distances, and so do the reference particles on the substrate, while device-to-
    substrate distances change as the device moves. The group that moves furthest is the device;
    groups that move less than half as far are references (stage drift moves them alike). If no
    track moves more than ``still_nm``, all are device particles: a device at rest cannot be told
    from the substrate.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, frame, x_px, y_px`` of the usable localizations.
    n_frames : int
        Frames analysed (for the presence fraction).
    pixel_size_nm : float
    device_roi, reference_rois : region, optional
        Rectangles ``(x0, y0, x1, y1)`` or polygons ``[(x, y), ...]`` in pixels of the first
        frame: a track whose first position lies in one takes its role; what the regions leave
        open is decided automatically.
    min_presence : float
    still_nm : float

    Returns
    -------
    Series indexed by particle id, of role names.
    """
    if tracks.empty:
        return pd.Series(dtype=object)
    ordered = tracks.sort_values("frame")
    first = ordered.groupby("particle")[["x_px", "y_px"]].first()
    ids = first.index.to_numpy()
    eligible = (ordered.groupby("particle")["frame"].nunique() / max(n_frames, 1) >= min_presence).to_numpy()
    roles = pd.Series("unassigned", index=first.index, dtype=object)
    if device_roi is not None:
        roles[_in_region(first["x_px"], first["y_px"], device_roi)] = "device"
    for rectangle in reference_rois:
        roles[_in_region(first["x_px"], first["y_px"], rectangle) & (roles == "unassigned")] = "reference"
    if device_roi is not None and len(reference_rois):
        return roles
    frame_index = np.unique(ordered["frame"].to_numpy())
    positions = track_array(ordered["frame"].to_numpy(), ordered["particle"].to_numpy(),
                            ordered["x_px"].to_numpy() * pixel_size_nm, ordered["y_px"].to_numpy() * pixel_size_nm,
                            frame_index, ids)
    motion = _net_motion(positions)
    free = eligible & (roles == "unassigned").to_numpy()
    if not eligible.any():
        return roles
    if motion[eligible].max() <= still_nm:  # nothing moves: everything is the device
        if device_roi is None:
            roles[free] = "device"
        return roles
    groups = np.full(len(ids), -1)
    groups[eligible] = rigid_groups(positions[:, eligible], still_nm)
    group_motion = {g: float(np.median(motion[groups == g])) for g in np.unique(groups[eligible])}
    if device_roi is None:
        candidates = {g: m for g, m in group_motion.items() if (free & (groups == g)).any()}
        if not candidates:
            return roles
        device_group = max(candidates, key=lambda g: (candidates[g], (groups == g).sum()))
        roles[free & (groups == device_group)] = "device"
        device_motion = candidates[device_group]
    else:
        device_motion = float(np.median(motion[(roles == "device").to_numpy()])) if (roles == "device").any() else 0.0
    if not len(reference_rois):
        for g, m in group_motion.items():
            if m < 0.5 * device_motion:
                roles[free & (groups == g) & (roles == "unassigned").to_numpy()] = "reference"
    return roles


def track_array(frames: np.ndarray, particles: np.ndarray, x: np.ndarray, y: np.ndarray,
                frame_index: np.ndarray, particle_ids: np.ndarray) -> np.ndarray:
    """Positions as a dense (T, P, 2) array, NaN where a particle was not found in a frame."""
    out = np.full((len(frame_index), len(particle_ids), 2), np.nan)
    row = np.searchsorted(frame_index, frames)
    col = np.searchsorted(particle_ids, particles)
    out[row, col, 0] = x
    out[row, col, 1] = y
    return out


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
