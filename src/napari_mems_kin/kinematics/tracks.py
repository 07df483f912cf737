"""Tracks: localizations linked frame to frame, and the tracks of a still sample's stage.

Localizations are linked into particle tracks frame to frame (the motion between frames is far
below the particle spacing). Which tracks form which rigid body, and which body moves, is
:mod:`~napari_mems_kin.kinematics.bodies`; here are the regions' positions of the tracks and
the stage of stability mode (:func:`stage_roles`).

Positions are in nm throughout (pixels where a name says ``_px``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from ..errors import InputError

__all__ = [
    "continue_tracks",
    "in_region",
    "link_tracks",
    "region_positions",
    "rigid_groups",
    "stage_roles",
    "track_array",
    "unlink_outliers",
]

#: A point leaves its track when both of its links (to the track's points before and after it) are
#: this many times longer than the link that skips it, and than the track's median link.
OUTLIER_SKIP_RATIO = 4.0
OUTLIER_MEDIAN_RATIO = 6.0
#: Links a track needs before its ends are judged.
MIN_END_LINKS = 5


def link_tracks(
    frames: np.ndarray, x: np.ndarray, y: np.ndarray, max_distance: float, unlink: bool = True
) -> np.ndarray:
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
    unlink : bool
        Take the points a track took while its particle was missing out of it by their jumps
        (:func:`unlink_outliers`); without, they are left for their body to judge
        (:func:`~napari_mems_kin.kinematics.bodies.unlink_body_outliers`).

    Returns
    -------
    ndarray, (n,) int64
        Track id of each point, numbered 0, 1, ... in order of first appearance. Non-finite
        points get -1.
    """
    ids, _ = _link_frames(frames, x, y, max_distance, np.zeros((0, 2)), new_tracks=True)
    return unlink_outliers(ids, frames, np.asarray(x, np.float64), np.asarray(y, np.float64)) if unlink else ids


def continue_tracks(
    frames: np.ndarray, x: np.ndarray, y: np.ndarray, max_distance: float, last_xy: np.ndarray, last_ids: np.ndarray
) -> np.ndarray:
    """Link the points of later frames to tracks already made, as :func:`link_tracks` would have
    linked them on: optimal assignment, frame by frame, to each track's last position.

    Parameters
    ----------
    frames, x, y : ndarray, (n,)
        The new points, as :func:`link_tracks` takes them (frames after the tracks' last).
    max_distance : float
        As :func:`link_tracks`.
    last_xy : ndarray, (K, 2)
        Each track's last position.
    last_ids : ndarray, (K,) int
        Their track ids.

    Returns
    -------
    ndarray, (n,) int64
        The track id each point joins; -1 for a point that joins none (a new track is not started).
    """
    last_ids = np.append(np.asarray(last_ids, np.int64), -1)  # row -1: no track
    rows, _ = _link_frames(frames, x, y, max_distance, np.asarray(last_xy, np.float64).reshape(-1, 2), new_tracks=False)
    return last_ids[rows]


def _link_frames(
    frames: np.ndarray, x: np.ndarray, y: np.ndarray, max_distance: float, last: np.ndarray, new_tracks: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The linking of :func:`link_tracks`: each point's row of ``last`` (K, 2), the tracks' last
    positions, which the points update frame by frame; a point that joins no track starts one
    (``new_tracks``, a row appended) or gets -1. Returns the rows and the last positions."""
    frames = np.asarray(frames)
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ids = np.full(len(frames), -1, np.int64)
    if not max_distance > 0:
        raise InputError(f"max link distance {max_distance}: must be positive")
    last = last.copy()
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
            # one cost for every pair beyond reach: which track a point out of reach is given must
            # not matter, or the assignment trades a near point's track for a far point's distance
            cost = np.where(distance <= max_distance, distance, 1e6 * max_distance)
            point_index, track_index = linear_sum_assignment(cost)
            ok = distance[point_index, track_index] <= max_distance
            assigned[point_index[ok]] = track_index[ok]
        new = assigned < 0
        if new_tracks:
            assigned[new] = len(last) + np.arange(new.sum())
            last = np.concatenate([last, points[new]]) if new.any() else last
        joined = assigned >= 0
        last[assigned[joined]] = points[joined]
        ids[rows] = assigned
    return ids, last


def unlink_outliers(ids: np.ndarray, frames: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Take out of their tracks the points that a track took while its own particle was missing.

    When a particle is missed in a frame (or blinks off), a spurious detection near it joins its
    track, and the track comes back to the particle in the next frame it is found: the track
    jumps out and back. Such a point lies far from both its neighbours along the track while
    they lie close to each other: both its links are :data:`OUTLIER_SKIP_RATIO` times the link
    that skips it and :data:`OUTLIER_MEDIAN_RATIO` times the track's median link. A device that
    steps keeps its points: one of the two links of a point is a rest, or both are steps that
    the skipping link adds up. A track's first or last point, with one link only, leaves if that
    link is :data:`OUTLIER_MEDIAN_RATIO` times the longest of the track's links away from its ends
    (of at least :data:`MIN_END_LINKS`): longer than anything the track does elsewhere, its largest
    steps included. In a frame where most of the tracks' points would leave, none does: the body
    moved (a kick of the stage), which is data, not strays.

    Parameters
    ----------
    ids : ndarray, (n,) int64
        Track of each point (-1: none).
    frames, x, y : ndarray, (n,)

    Returns
    -------
    ndarray, (n,) int64
        ``ids`` with the outliers set to -1; the tracks keep their numbers.
    """
    ids = np.asarray(ids, np.int64).copy()
    linked = np.flatnonzero(ids >= 0)
    if len(linked) < 3:
        return ids
    order = linked[np.lexsort((np.asarray(frames)[linked], ids[linked]))]
    track = ids[order]
    xy = np.column_stack([np.asarray(x, np.float64)[order], np.asarray(y, np.float64)[order]])
    same = track[1:] == track[:-1]
    link = np.hypot(*(xy[1:] - xy[:-1]).T)  # link k joins points k and k + 1 (of one track where same)
    links = pd.Series(link[same]).groupby(track[1:][same])
    median = links.median().reindex(track).to_numpy()
    before = np.concatenate([[np.nan], np.where(same, link, np.nan)])  # the link into each point
    after = np.concatenate([np.where(same, link, np.nan), [np.nan]])  # the link out of it
    # a track's longest link away from its ends: what the track does, its largest steps included
    inner = same.copy()
    inner[:-1] &= same[1:]
    inner[1:] &= same[:-1]
    inner_links = pd.Series(link[inner]).groupby(track[1:][inner])
    longest = inner_links.max().where(inner_links.size() >= MIN_END_LINKS).reindex(track).to_numpy()
    skip = np.full(len(order), np.nan)
    skip[1:-1] = np.where(same[:-1] & same[1:], np.hypot(*(xy[2:] - xy[:-2]).T), np.nan)
    with np.errstate(invalid="ignore"):
        shortest = np.fmin(before, after)
        interior = (shortest > OUTLIER_SKIP_RATIO * skip) & (shortest > OUTLIER_MEDIAN_RATIO * median)
        only = np.isfinite(before) != np.isfinite(after)
        end = only & (np.fmax(before, after) > OUTLIER_MEDIAN_RATIO * longest)
    outlier = interior | end
    # a frame where most tracks jump together is the body moving (a kick of the stage), not strays
    frame_of = np.asarray(frames)[order]
    shared = pd.Series(outlier).groupby(frame_of).transform("mean").to_numpy() > 0.5
    outlier &= ~(shared & (pd.Series(outlier).groupby(frame_of).transform("sum").to_numpy() >= 2))
    ids[order[outlier]] = -1
    return ids


def in_region(x_px: np.ndarray, y_px: np.ndarray, region) -> np.ndarray:
    """Whether points lie in a region: a rectangle ``(x0, y0, x1, y1)`` or a polygon
    ``[(x, y), ...]`` of three or more vertices, in pixels."""
    x_px, y_px = np.asarray(x_px, np.float64), np.asarray(y_px, np.float64)
    if len(region) == 4 and np.ndim(region[0]) == 0:
        x0, y0, x1, y1 = region
        return (x_px >= min(x0, x1)) & (x_px < max(x0, x1)) & (y_px >= min(y0, y1)) & (y_px < max(y0, y1))
    from matplotlib.path import Path

    vertices = np.asarray(region, np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 2 or len(vertices) < 3:
        raise InputError(f"region {region!r}: give X0,Y0,X1,Y1 or a polygon of three or more (x, y) vertices")
    return Path(vertices).contains_points(np.column_stack([x_px, y_px]))


def _distance(positions: np.ndarray, i: int, j: int) -> float:
    """Median distance between tracks ``i`` and ``j`` over their common frames, nm."""
    separation = np.hypot(*(positions[:, i] - positions[:, j]).T)
    separation = separation[np.isfinite(separation)]
    return float(np.median(separation)) if len(separation) else float("inf")


def _offset_spread(positions: np.ndarray, i: int, j: int, min_common: int = 3) -> float:
    """How much the vector from track ``j`` to track ``i`` varies (the 5th to 95th percentile
    range of each component, combined), nm; inf with fewer than ``min_common`` common frames."""
    offset = positions[:, i] - positions[:, j]
    offset = offset[np.isfinite(offset).all(axis=1)]
    if len(offset) < min_common:
        return float("inf")
    low, high = np.percentile(offset, [5, 95], axis=0)
    return float(np.hypot(*(high - low)))


def rigid_groups(positions: np.ndarray, tolerance: float, min_common: int = 3, max_turn_rad: float = 0.1) -> np.ndarray:
    """Group tracks that keep their mutual distances: the particles of one rigid body.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Track positions, NaN where a track is missing.
    tolerance : float
        Two tracks are rigidly linked if their separation varies (5th to 95th percentile over
        the frames they share) by less than this, and the vector between them by less than
        this plus ``max_turn_rad`` times their distance; groups are the connected components.
        The second test tells a device passing close by a reference (their distance barely
        changes, its direction does) from a body that turns.
    max_turn_rad : float
        The most a body may turn over the run and still be grouped (a scratch drive turns
        ~0.05 rad over 500 steps); give the regions by hand for a device that turns more.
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
            if _separation_spread(positions, i, j, min_common) < tolerance and _offset_spread(
                positions, i, j, min_common
            ) < tolerance + max_turn_rad * _distance(positions, i, j):
                parent[root(j)] = root(i)
    roots = np.array([root(i) for i in range(n)])
    _, labels = np.unique(roots, return_inverse=True)
    labels = _split_by_motion(positions, labels, tolerance)
    order = {label: k for k, label in enumerate(dict.fromkeys(labels))}
    return np.array([order[label] for label in labels], np.int64)


def _end_offsets(positions: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The vector from track ``b`` to ``a`` (nm) in the first and in the last tenth of their
    common frames (medians), or None without common frames."""
    offset = positions[:, a] - positions[:, b]
    offset = offset[np.isfinite(offset).all(axis=1)]
    if not len(offset):
        return None
    m = max(1, len(offset) // 10)
    return np.median(offset[:m], axis=0), np.median(offset[-m:], axis=0)


def _turn(first: np.ndarray, last: np.ndarray) -> float:
    """Angle (rad) from vector ``first`` to ``last``."""
    return float(np.arctan2(first[0] * last[1] - first[1] * last[0], first @ last))


def _split_by_motion(positions: np.ndarray, labels: np.ndarray, tolerance: float) -> np.ndarray:
    """Split groups whose members moved apart by more than 4 ``tolerance`` over their common
    frames, once the group's own turn is allowed for: pairs linked by a distance that barely
    changed (a device passing by a reference in a short run) do not make one body of tracks
    that moved apart, while a body that turns keeps every pair. A rigid body turns every vector
    between its members by the same angle, so the group's turn is the median of its pairs'
    turns from the first to the last tenth of their common frames, and each pair must end where
    that turn takes it. Members are chained (single linkage)."""
    labels = np.asarray(labels).copy()
    next_label = labels.max() + 1 if len(labels) else 0
    for label in np.unique(labels):
        members = [int(m) for m in np.flatnonzero(labels == label)]
        if len(members) < 2:
            continue
        ends = {(a, b): _end_offsets(positions, a, b) for a in members for b in members if a < b}
        turns = [_turn(*pair) for pair in ends.values() if pair is not None and np.hypot(*pair[0]) > 0]
        turn = float(np.median(turns)) if turns else 0.0
        rotation = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
        parent = {m: m for m in members}

        def root(i: int, parent: dict = parent) -> int:
            while parent[i] != i:
                i = parent[i]
            return i

        for (a, b), pair in ends.items():
            if pair is not None and np.hypot(*(pair[1] - rotation @ pair[0])) < 4 * tolerance:
                parent[root(b)] = root(a)
        clusters = {}
        for m in members:
            clusters.setdefault(root(m), []).append(m)
        for extra in list(clusters.values())[1:]:
            labels[extra] = next_label
            next_label += 1
    return labels


def region_positions(tracks: pd.DataFrame, roi_frame: int | None = None) -> pd.DataFrame:
    """Each track's position for the drawn regions: ``x_px, y_px`` indexed by particle.

    With ``roi_frame`` None, its first position; otherwise its localization on frame
    ``roi_frame`` or, for a track not found there, on its nearest frame (ties: the earlier).
    """
    ordered = tracks.sort_values("frame")
    if roi_frame is None:
        return ordered.groupby("particle")[["x_px", "y_px"]].first()
    distance = (ordered["frame"] - roi_frame).abs()
    nearest = ordered.assign(_distance=distance).sort_values(["_distance", "frame"], kind="stable")
    return nearest.groupby("particle")[["x_px", "y_px"]].first().sort_index()


def _separation_spread(positions: np.ndarray, i: int, j: int, min_common: int = 3) -> float:
    """How much the distance between tracks ``i`` and ``j`` varies (5th to 95th percentile over
    their common frames), nm; inf with fewer than ``min_common`` common frames."""
    separation = np.hypot(*(positions[:, i] - positions[:, j]).T)
    separation = separation[np.isfinite(separation)]
    if len(separation) < min_common:
        return float("inf")
    low, high = np.percentile(separation, [5, 95])
    return float(high - low)


def _join_partial_tracks(roles: pd.Series, positions: np.ndarray, partial: np.ndarray, tolerance: float) -> None:
    """Give each partial track (present in too few frames to found a body: bleached, blinking,
    arriving late) the role of the body it moves rigidly with, in place.

    A partial track joins the role whose members keep their distance to it best (the median of
    :func:`_separation_spread` over the members whose vector to it also stays within
    ``tolerance``: over a part of the run a body barely turns), if that is within ``tolerance``.
    """
    members = {role: np.flatnonzero((roles == role).to_numpy()) for role in ("device", "reference", "stage")}
    for k in np.flatnonzero(partial):
        best, best_spread = None, tolerance
        for role, ids in members.items():
            spreads = [
                _separation_spread(positions, k, j) if _offset_spread(positions, k, j) < tolerance else float("inf")
                for j in ids
            ]
            spread = float(np.median(spreads)) if spreads else float("inf")
            if spread < best_spread:
                best, best_spread = role, spread
        if best is not None:
            roles.iloc[k] = best


def _positions_nm(ordered: pd.DataFrame, ids: np.ndarray, pixel_size_nm: float) -> np.ndarray:
    """(T, P, 2) nm positions of the tracks ``ids`` over the frames they are found in (from
    ``x_px, y_px``), NaN where a track is missing."""
    return track_array(
        ordered["frame"].to_numpy(),
        ordered["particle"].to_numpy(),
        ordered["x_px"].to_numpy() * pixel_size_nm,
        ordered["y_px"].to_numpy() * pixel_size_nm,
        np.unique(ordered["frame"].to_numpy()),
        ids,
    )


def stage_roles(
    tracks: pd.DataFrame,
    n_frames: int,
    pixel_size_nm: float,
    regions=(),
    min_presence: float = 0.5,
    still_nm: float = 50.0,
    min_track_frames: int = 5,
    roi_frame: int | None = None,
) -> pd.Series:
    """The roles of a still sample's tracks (stability mode): ``stage`` or ``unassigned``.

    The stage is the sample itself: the largest rigid body (:func:`rigid_groups`, tolerance
    ``still_nm``) among the tracks present in at least ``min_presence`` of the frames (with
    ``regions`` drawn, among those whose position, :func:`region_positions`, lies in one), so that
    a particle floating in the medium, or a spurious detection, does not move the stage. Shorter
    tracks (at least ``min_track_frames``) then join it if they move rigidly with it.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, frame, x_px, y_px`` of the usable localizations.
    n_frames : int
    pixel_size_nm : float
    regions : sequence of regions
        Rectangles ``(x0, y0, x1, y1)`` or polygons in pixels of frame ``roi_frame``.

    Returns
    -------
    Series indexed by particle id, of role names.
    """
    if tracks.empty:
        return pd.Series(dtype=object)
    ordered = tracks.sort_values("frame")
    first = region_positions(ordered, roi_frame)
    roles = pd.Series("unassigned", index=first.index, dtype=object)
    candidate = np.ones(len(first), bool)
    if len(regions):
        candidate = np.zeros(len(first), bool)
        for region in regions:
            candidate |= np.asarray(in_region(first["x_px"], first["y_px"], region))
    ids = first.index.to_numpy()
    seen = ordered.groupby("particle")["frame"].nunique().to_numpy()
    eligible = (seen / max(n_frames, 1) >= min_presence) & candidate
    positions = _positions_nm(ordered, ids, pixel_size_nm)
    if eligible.any():
        groups = rigid_groups(positions[:, eligible], still_nm)
        largest = np.bincount(groups).argmax()
        roles.iloc[np.flatnonzero(eligible)[groups == largest]] = "stage"
    partial = ~eligible & candidate & (seen >= min_track_frames)
    _join_partial_tracks(roles, positions, partial, still_nm)
    return roles


def track_array(
    frames: np.ndarray,
    particles: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    frame_index: np.ndarray,
    particle_ids: np.ndarray,
) -> np.ndarray:
    """Positions as a dense (T, P, 2) array, NaN where a particle was not found in a frame."""
    out = np.full((len(frame_index), len(particle_ids), 2), np.nan)
    row = np.searchsorted(frame_index, frames)
    col = np.searchsorted(particle_ids, particles)
    out[row, col, 0] = x
    out[row, col, 1] = y
    return out
