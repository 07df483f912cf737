"""Registration (section II-C): the constellation's pose per frame, and the references' correction.

Each frame's pose is the weighted centroid and weighted ICP rotation of the particles it holds
against a model of the constellation built from all frames (each particle's position in the
body), so that every particle counts in the frames where it is found and a particle that leaves
does not shift the pose. Each particle is weighted by the inverse variance of its track's
precision (Cohen, Kim & Ober 2015), or equally (the paper's centroid). Reference particles are
registered the same way; by default only the translation of their centroid is removed from the
device, their rotation too when asked or when it is significant against its own noise. Each
frame's pose carries its standard uncertainty, the fits' standard errors propagated to first
order through the same estimator, the references' correction included.

Positions are in nm throughout; angles in radians inside, with the sign of ``atan2`` in image
coordinates (y down); the tables have micro-radians counter-clockwise as seen on screen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd

from ..errors import InputError
from .medians import nanmedian_columns, running_median_by_group
from .tracks import track_array

__all__ = [
    "POSE_COLUMNS",
    "Correction",
    "Registration",
    "correct_with_references",
    "device_poses",
    "particle_weights",
    "register",
    "remove_motion",
    "rigid_icp",
    "rotation_matrix",
    "stage_motion_at",
]

POSE_COLUMNS = [
    "frame",
    "x_nm",
    "y_nm",
    "theta_urad",
    "n_particles",
    "residual_nm",
    "drift_x_nm",
    "drift_y_nm",
    "drift_theta_urad",
    "x_se_nm",
    "y_se_nm",
    "theta_se_urad",
]


@numba.njit(nogil=True, cache=True)
def _nearest(rotated: np.ndarray, target: np.ndarray, matched: np.ndarray) -> None:
    """``matched[j]``: the row of ``rotated`` (m, 2) nearest to ``target[j]`` (n, 2), by brute force
    (the lowest row of equally near ones); a constellation has a few tens of points at most, for
    which this beats building a k-d tree."""
    n = target.shape[0]
    for j in range(n):
        best = np.inf
        best_i = 0
        for i in range(rotated.shape[0]):
            dx = rotated[i, 0] - target[j, 0]
            dy = rotated[i, 1] - target[j, 1]
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
                best_i = i
        matched[j] = best_i


@numba.njit(nogil=True, cache=True)
def _icp(
    source: np.ndarray,
    target: np.ndarray,
    w: np.ndarray,
    theta0: float,
    max_iterations: int,
    tolerance: float,
    matched: np.ndarray,
    rotated: np.ndarray,
    nearest: bool = True,
) -> float:
    """The ICP rotation (rad) of the centred ``source`` (m, 2) onto the centred ``target`` (n, 2)
    with the target points' weights ``w`` (n,), from ``theta0``; ``matched`` (n,) int64 holds the
    last correspondences (rows of ``source``) on return, ``rotated`` (m, 2) is scratch. See
    :func:`rigid_icp`. With ``nearest`` false the correspondences are given (row j of ``source``
    is row j of ``target``: the tracks say which particle is which), and the rotation is the
    closed form's, at any angle."""
    n = target.shape[0]
    theta = theta0
    if not nearest:
        for j in range(n):
            matched[j] = j
    for _ in range(max_iterations):
        c, s = np.cos(theta), np.sin(theta)
        for i in range(source.shape[0]):  # source @ [[c, s], [-s, c]]
            rotated[i, 0] = source[i, 0] * c - source[i, 1] * s
            rotated[i, 1] = source[i, 0] * s + source[i, 1] * c
        if nearest:
            _nearest(rotated, target, matched)
        cross = 0.0
        dot = 0.0
        for j in range(n):
            ax, ay = rotated[matched[j], 0], rotated[matched[j], 1]
            cross += w[j] * (ax * target[j, 1] - ay * target[j, 0])
            dot += w[j] * ax * target[j, 0] + w[j] * ay * target[j, 1]
        step = np.arctan2(cross, dot)
        theta += step
        if abs(step) < tolerance:
            break
    return theta


def rigid_icp(
    source: np.ndarray,
    target: np.ndarray,
    theta0: float = 0.0,
    max_iterations: int = 50,
    tolerance: float = 1e-12,
    weights: np.ndarray | None = None,
) -> tuple[float, float]:
    """Rotation of the centred point cloud ``source`` onto the centred ``target`` by ICP.

    Nearest-neighbour correspondences (to each target point the nearest rotated source point,
    the first of equally near ones), the closed-form 2-D rotation ``atan2(sum w a x b, sum w a . b)``
    of the matched pairs, iterated until the rotation changes by less than ``tolerance``.

    Parameters
    ----------
    source, target : ndarray, (n, 2)
        Centred clouds (their (weighted) means subtracted), nm.
    theta0 : float
        Starting rotation, rad (the previous frame's, when tracking).
    weights : ndarray, (n,), optional
        Weight of each target point (inverse variance); equal if None.

    Returns
    -------
    theta : float
        Rotation taking ``source`` onto ``target``, rad, the sign of ``atan2(dy, dx)`` in the
        clouds' coordinates.
    residual : float
        RMS distance between matched pairs after the rotation, nm.
    """
    source = np.ascontiguousarray(source, np.float64)
    target = np.ascontiguousarray(target, np.float64)
    w = np.ones(len(target)) if weights is None else np.ascontiguousarray(weights, np.float64)
    matched = np.arange(len(target))
    theta = _icp(
        source, target, w, float(theta0), int(max_iterations), float(tolerance), matched, np.empty_like(source)
    )
    c, s = np.cos(theta), np.sin(theta)
    residual = np.sqrt(np.mean(np.sum((source[matched] @ np.array([[c, s], [-s, c]]) - target) ** 2, axis=1)))
    return theta, float(residual)


@dataclass(frozen=True)
class Registration:
    """Rigid motion of a constellation: frame ``f`` shows model point ``m`` at
    ``R(theta[f]) (m - reference_centroid) + reference_centroid + translation[f]``.

    Attributes
    ----------
    theta : ndarray, (T,)
        Rotation about the model's centroid relative to the reference frame, rad, the sign of
        ``atan2`` in image coordinates (NaN where unavailable: one particle, or none).
    translation : ndarray, (T, 2)
        Translation of the model's centroid, nm.
    centroid : ndarray, (T, 2)
        Where the full constellation's plain (unweighted) centroid is in each frame, nm: the same
        point of the body whatever the weights.
    reference_centroid : ndarray, (2,)
        The model's weighted centroid (the centre of rotation), nm.
    n_particles : ndarray, (T,)
        Particles used in each frame.
    residual : ndarray, (T,)
        RMS distance of the used particles from the registered model, nm.
    reference_frame : int
        Row of the frame the model starts from (its rotation is 0).
    model : ndarray, (P, 2)
        Each particle's position in the model (the reference frame's coordinates), nm.
    weights : ndarray, (P,)
        Each particle's weight for the model (its median weight where seen; inverse variance,
        1/nm^2, or 1 if equal).
    used_weights : ndarray, (T, P)
        Each particle's weight in each frame's fit (1/nm^2, or 1 if equal), 0 where it was not
        used (missing, or without a weight or a model position).
    """

    theta: np.ndarray
    translation: np.ndarray
    centroid: np.ndarray
    reference_centroid: np.ndarray
    n_particles: np.ndarray
    residual: np.ndarray
    reference_frame: int
    model: np.ndarray
    weights: np.ndarray
    used_weights: np.ndarray


@numba.njit(nogil=True, cache=True)
def _register_frames(
    model: np.ndarray,
    positions: np.ndarray,
    weights: np.ndarray,
    usable: np.ndarray,
    centre: np.ndarray,
    theta: np.ndarray,
    translation: np.ndarray,
    residual: np.ndarray,
    applied: np.ndarray,
    max_iterations: int = 50,
    tolerance: float = 1e-12,
    nearest: bool = True,
) -> None:
    """Each frame's weighted rigid pose taking the ``model`` (P, 2) nm onto its ``positions``
    (T, P, 2) nm, on the particles ``usable`` (T, P) bool with their ``weights`` (T, P).

    The weighted centroids of the frame's particles and of their model positions, and the ICP
    rotation (:func:`rigid_icp`) of the centred clouds about them, started from the last
    rotation measured (0 at first). Fills, per frame: ``theta`` (T,) the rotation about
    ``centre`` (2,) rad, NaN with one particle; ``translation`` (T, 2) of ``centre``, nm;
    ``residual`` (T,) the RMS distance of the particles from the posed model, nm; ``applied``
    (T,) the rotation the translation was computed with (the last measured one for a single
    particle). A frame without a usable particle is NaN throughout. ``nearest``: ICP's
    nearest-neighbour correspondences (the paper's), else each particle its own model point.
    """
    n_frames, n_particles = usable.shape
    source = np.empty((n_particles, 2))
    target = np.empty((n_particles, 2))
    w = np.empty(n_particles)
    matched = np.empty(n_particles, np.int64)
    rotated = np.empty((n_particles, 2))
    previous = 0.0
    for f in range(n_frames):
        k = 0
        total = 0.0
        for p in range(n_particles):
            if usable[f, p]:
                source[k, 0], source[k, 1] = model[p, 0], model[p, 1]
                target[k, 0], target[k, 1] = positions[f, p, 0], positions[f, p, 1]
                w[k] = weights[f, p]
                total += w[k]
                k += 1
        if k == 0:
            theta[f] = applied[f] = residual[f] = np.nan
            translation[f, 0] = translation[f, 1] = np.nan
            continue
        mx = my = ox = oy = 0.0  # the weighted means of the model and of the observed points
        for i in range(k):
            mx += w[i] / total * source[i, 0]
            my += w[i] / total * source[i, 1]
            ox += w[i] / total * target[i, 0]
            oy += w[i] / total * target[i, 1]
        if k >= 2:
            for i in range(k):
                source[i, 0] -= mx
                source[i, 1] -= my
                target[i, 0] -= ox
                target[i, 1] -= oy
            angle = _icp(
                source[:k], target[:k], w[:k], previous, max_iterations, tolerance, matched[:k], rotated[:k], nearest
            )
            for i in range(k):  # back to the clouds as given
                source[i, 0] += mx
                source[i, 1] += my
                target[i, 0] += ox
                target[i, 1] += oy
            theta[f] = angle
        else:
            theta[f] = np.nan
            angle = previous
        c, s = np.cos(angle), np.sin(angle)
        # translation = mean_observed - R (mean_model - centre) - centre
        dx, dy = mx - centre[0], my - centre[1]
        tx = ox - (c * dx - s * dy) - centre[0]
        ty = oy - (s * dx + c * dy) - centre[1]
        translation[f, 0], translation[f, 1] = tx, ty
        squares = 0.0
        for i in range(k):
            dx, dy = source[i, 0] - centre[0], source[i, 1] - centre[1]
            ex = c * dx - s * dy + centre[0] + tx - target[i, 0]
            ey = s * dx + c * dy + centre[1] + ty - target[i, 1]
            squares += ex * ex + ey * ey
        residual[f] = np.sqrt(squares / k)
        if k >= 2:
            previous = angle
        applied[f] = previous  # one particle: translation under the last measured rotation


def rotation_matrix(theta) -> np.ndarray:
    """Rotation matrices of shape (..., 2, 2) for angles ``theta`` in rad (one angle: (2, 2)).

    Counter-clockwise in (x, y) with y up (the simulator's scene: counter-clockwise on screen);
    in the image's coordinates (y down) the same turn is ``rotation_matrix(-theta)``.
    """
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _model_from_poses(
    positions: np.ndarray,
    present: np.ndarray,
    theta: np.ndarray,
    translation: np.ndarray,
    centre: np.ndarray,
    fallback: np.ndarray,
) -> np.ndarray:
    """Each particle's model position: its positions with each frame's pose undone, averaged over
    the frames where both are known and the frame's rotation was measured (two or more particles;
    ``fallback`` for a particle never seen in such a frame)."""
    model = fallback.copy()
    known = np.isfinite(translation).all(axis=1) & np.isfinite(theta)  # frames with a rotation of their own
    c, s = np.cos(np.where(known, theta, 0.0)), np.sin(np.where(known, theta, 0.0))
    for p in range(positions.shape[1]):
        rows = np.flatnonzero(present[:, p] & known)
        if not len(rows):
            continue
        d = positions[rows, p] - centre - translation[rows]
        undone = np.column_stack([c[rows] * d[:, 0] + s[rows] * d[:, 1], -s[rows] * d[:, 0] + c[rows] * d[:, 1]])
        model[p] = undone.mean(axis=0) + centre
    return model


def register(
    positions: np.ndarray, weights: np.ndarray | None = None, iterations: int = 2, nearest: bool = False
) -> Registration:
    """Register a constellation in every frame against a model of it built from all frames.

    The model starts as the first well-populated frame (the reference frame). Every frame is
    registered on the particles it shares with the model (weighted centroid and weighted ICP
    rotation), each particle's model position is then the mean of its positions with the poses
    undone, over every frame it is found in, and the frames are registered again. So every
    particle counts in the frames where it is found, and a particle that leaves (bleaches,
    blinks) neither shifts the pose nor takes its information from the other frames.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Particle positions in nm, NaN where a particle is missing.
    weights : ndarray, (P,) or (T, P), optional
        Inverse-variance weight of each particle (from its track's precision), or of each
        particle in each frame; equal weights (the paper's unweighted centroid) if None.
    iterations : int
        Model refinements after the first registration.
    nearest : bool
        Each frame's rotation by nearest-neighbour ICP (the paper's literal method), instead of
        from the tracks' correspondences (each particle to its own model point: right at any
        rotation, a full turn included).

    Returns
    -------
    Registration
        With one particle only, rotation is NaN (translation only); frames without a particle
        are NaN throughout.
    """
    n_frames, n_particles, _ = positions.shape
    present = np.isfinite(positions).all(axis=2)
    counts = present.sum(axis=1)
    per_frame = (
        np.ones((n_frames, n_particles))
        if weights is None
        else np.broadcast_to(np.where(np.isfinite(weights) & (weights > 0), weights, 0.0), (n_frames, n_particles))
    )
    if n_particles and not (per_frame > 0).any():
        per_frame = np.ones((n_frames, n_particles))
    with np.errstate(all="ignore"):  # a particle's weight for the model: its median where it is seen
        w = (
            np.nan_to_num(nanmedian_columns(np.where(present & (per_frame > 0), per_frame, np.nan)))
            if n_particles
            else np.zeros(0)
        )
    theta = np.full(n_frames, np.nan)
    applied = np.full(n_frames, np.nan)  # the rotation each frame's translation was computed with
    translation = np.full((n_frames, 2), np.nan)
    used = np.zeros(n_frames, np.int64)
    used_weights = np.zeros((n_frames, n_particles))
    positions = np.ascontiguousarray(positions, np.float64)
    per_frame = np.ascontiguousarray(per_frame, np.float64)
    residual = np.full(n_frames, np.nan)
    if n_particles == 0 or counts.max() == 0:
        return Registration(
            theta,
            translation,
            translation.copy(),
            np.full(2, np.nan),
            used,
            residual,
            0,
            np.full((n_particles, 2), np.nan),
            w,
            used_weights,
        )
    # the first frame holding at least half of the most any frame holds
    reference = int(np.flatnonzero(counts >= max(1, (counts.max() + 1) // 2))[0])
    model = np.where(present[reference][:, None], positions[reference], np.nan)
    first_seen = np.argmax(present, axis=0)
    fallback = positions[first_seen, np.arange(n_particles)]
    for iteration in range(iterations + 1):
        known = np.isfinite(model).all(axis=1)
        centre = (w[known] @ model[known]) / w[known].sum()
        usable = present & known & (per_frame > 0)
        used = usable.sum(axis=1)
        used_weights = np.where(usable, per_frame, 0.0)
        _register_frames(
            model, positions, per_frame, usable, centre, theta, translation, residual, applied, 50, 1e-12, nearest
        )
        if iteration < iterations:
            model = _model_from_poses(
                positions, present, theta, translation, centre, np.where(known[:, None], model, fallback)
            )
    if np.isfinite(theta[reference]):  # the reference frame's rotation is 0: turn the model to it
        model = (model - centre) @ rotation_matrix(theta[reference]).T + centre
        applied = applied - theta[reference]
        theta = theta - theta[reference]
    return Registration(
        theta,
        translation,
        _centroid_track(model, centre, applied, translation),
        centre,
        used,
        residual,
        reference,
        model,
        w,
        used_weights,
    )


def _centroid_track(model: np.ndarray, centre: np.ndarray, theta: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(T, 2) nm: where the constellation's plain centroid is in each frame.

    The same point of the body whatever the weights (the weighted centroid ``centre``, about
    which the pose turns, moves with the weights): the model's unweighted centroid carried by
    each frame's pose.
    """
    known = np.isfinite(model).all(axis=1)
    lever = model[known].mean(axis=0) - centre
    angle = np.where(np.isfinite(theta), theta, 0.0)
    c, s = np.cos(angle), np.sin(angle)
    turned = np.column_stack([c * lever[0] - s * lever[1], s * lever[0] + c * lever[1]])
    return centre + translation + turned


def _pose_covariance(
    positions: np.ndarray, weights: np.ndarray, point: np.ndarray, se_nm: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of each frame's weighted rigid fit at ``point``: of the point's position (x, y)
    carried by the pose and of the rotation, to first order in independent position errors.

    The fit (:func:`_register_frames`) is the weighted mean ``o_bar = sum w o / W`` of the observed
    positions and the weighted ICP rotation about it; with ``a_p = o_p - o_bar``,
    ``S = sum w |a|^2`` and ``L = point - o_bar``, an error ``d o_p`` of each position moves

        d theta = sum_p (w_p / S) (a_x,p d o_y,p - a_y,p d o_x,p)
        d point = sum_p (w_p / W) d o_p + d theta (-L_y, L_x)

    (a point of the body at ``L`` from the centre turns with the rotation). A frame with one
    particle has no rotation of its own: its point moves with the particle only. Left out, as
    common to many frames rather than scatter between them: the model's own noise (each
    particle's position averaged over all frames) and, in a one-particle frame, the error of the
    rotation carried over from the last frame that measured one.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        The positions the fits used, nm (anything where the weight is 0).
    weights : ndarray, (T, P)
        Each particle's weight in each frame's fit (:attr:`Registration.used_weights`), 0 where
        it was not used; any scale.
    point : ndarray, (T, 2)
        The point of the body whose position is wanted, in each frame's coordinates, nm.
    se_nm : ndarray, (T, P, 2)
        Standard errors of the positions' x and y, nm; independent (NaN where a used particle
        has none gives a NaN covariance).

    Returns
    -------
    covariance : ndarray, (T, 3, 3)
        Of (x nm, y nm, theta rad) in the image's coordinates and ``atan2``'s sign; NaN in a
        frame without a fit, the theta row and column 0 but the theta variance NaN where the
        rotation is not measured (fewer than two particles).
    rotated : ndarray, (T,) bool
        Frames whose rotation is measured.
    """
    w = np.where(weights > 0, weights, 0.0)
    used = w > 0
    rotated = used.sum(axis=1) >= 2
    with np.errstate(invalid="ignore", divide="ignore"):
        total = w.sum(axis=1)
        centred = np.where(used[..., None], positions, 0.0)
        mean = np.einsum("tp,tpk->tk", w, centred) / total[:, None]
        a = np.where(used[..., None], positions - mean[:, None, :], 0.0)
        s = np.einsum("tp,tpk,tpk->t", w, a, a)
        turn = np.where(
            rotated[:, None, None], w[..., None] * np.stack([-a[..., 1], a[..., 0]], axis=-1) / s[:, None, None], 0.0
        )  # d theta / d o_p, (T, P, 2)
        shift = w / total[:, None]  # d o_bar / d o_p, each axis
    lever = point - mean
    coefficients = np.empty(w.shape + (3, 2))  # d (x, y, theta) / d (o_x, o_y) of each particle
    coefficients[..., 0, 0] = shift - lever[:, None, 1] * turn[..., 0]
    coefficients[..., 0, 1] = -lever[:, None, 1] * turn[..., 1]
    coefficients[..., 1, 0] = lever[:, None, 0] * turn[..., 0]
    coefficients[..., 1, 1] = shift + lever[:, None, 0] * turn[..., 1]
    coefficients[..., 2, :] = turn
    variance = np.where(used[..., None], np.asarray(se_nm, np.float64) ** 2, 0.0)
    covariance = np.einsum("tpik,tpk,tpjk->tij", coefficients, variance, coefficients)
    covariance[~rotated, 2, 2] = np.nan
    return covariance, rotated


def remove_motion(positions: np.ndarray, motion: Registration, rotation: bool = True) -> np.ndarray:
    """Positions (T, P, 2) with a registered rigid motion (e.g. of the references) undone:
    translation and rotation, or the translation of the constellation's centroid only."""
    if not rotation:
        return positions - motion.translation[:, None, :]
    theta = np.nan_to_num(motion.theta, nan=0.0)
    c, s = np.cos(theta), np.sin(theta)
    centred = positions - (motion.reference_centroid + motion.translation)[:, None, :]
    # inverse rotation, frame by frame
    x = c[:, None] * centred[..., 0] + s[:, None] * centred[..., 1]
    y = -s[:, None] * centred[..., 0] + c[:, None] * centred[..., 1]
    return np.stack([x, y], axis=-1) + motion.reference_centroid


def stage_motion_at(point: np.ndarray, motion: Registration, rotation: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (T, 2) nm that the registered rigid motion gives a fixed ``point``, and its
    rotation (T,) rad (0 with ``rotation`` false: the translation of the centroid only)."""
    if not rotation:
        return motion.translation.copy(), np.zeros(len(motion.theta))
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
            "so t = b + (m - b)/k lies above the others; lower the exposure or give {absolute_threshold}"
        )
    if len(seen):
        raise InputError(
            f"no particle track lasts long enough to be the device: the longest is found in {seen.max()} of "
            f"{n_frames} frames (half are needed); restrict {{frames}} or give {{device_roi}}"
        )
    raise InputError("no device particles were found; check the threshold ({k}, {min_area}) or give {device_roi}")


def _positions(fits: pd.DataFrame, frame_index: np.ndarray) -> np.ndarray:
    """(T, P, 2) nm positions of the tracks among ``fits``, NaN where a track is not found."""
    ids = np.unique(fits["particle"].to_numpy())
    return track_array(
        fits["frame"].to_numpy(),
        fits["particle"].to_numpy(),
        fits["x_nm"].to_numpy(),
        fits["y_nm"].to_numpy(),
        frame_index,
        ids,
    )


def _standard_errors(fits: pd.DataFrame, frame_index: np.ndarray) -> np.ndarray:
    """(T, P, 2) nm: the fits' standard errors ``x_se_nm, y_se_nm`` laid out as :func:`_positions`
    lays out the positions; NaN where a track is not found, or throughout if the fits lack them."""
    ids = np.unique(fits["particle"].to_numpy())
    if not {"x_se_nm", "y_se_nm"} <= set(fits.columns):
        return np.full((len(frame_index), len(ids), 2), np.nan)
    return track_array(
        fits["frame"].to_numpy(),
        fits["particle"].to_numpy(),
        fits["x_se_nm"].to_numpy(float),
        fits["y_se_nm"].to_numpy(float),
        frame_index,
        ids,
    )


def particle_weights(
    fits: pd.DataFrame, frame_index: np.ndarray, ids: np.ndarray, window_frames: int = 9
) -> np.ndarray | None:
    """Inverse-variance weights (T, P), 1/nm^2, of the particles ``ids`` in the frames
    ``frame_index``, from their tracks' precision: eq. (1)'s ``precision_nm^2`` (or, for an
    uncalibrated camera, the fits' ``(x_se_nm^2 + y_se_nm^2) / 2``) smoothed along each track by a
    running median over ``window_frames`` frames.

    A track's typical precision, not each frame's own noisy standard error, so that a frame's
    weights do not follow its noise; but a running one, so that a particle that bleaches loses
    its weight as it dims. Eq. (1) before the sandwich standard error, which the tail of a
    neighbour inside a ROI inflates. None if the fits carry neither.
    """
    if fits.empty or not ({"x_se_nm", "y_se_nm"} <= set(fits.columns) or "precision_nm" in fits.columns):
        return None
    ordered = fits.sort_values(["particle", "frame"])
    variance = pd.Series(np.nan, index=ordered.index)
    if "precision_nm" in ordered.columns:  # eq. (1): not lifted by a neighbour's tail in the ROI
        variance = ordered["precision_nm"] ** 2
    if {"x_se_nm", "y_se_nm"} <= set(ordered.columns):  # uncalibrated: the fits' standard errors
        variance = variance.fillna((ordered["x_se_nm"] ** 2 + ordered["y_se_nm"] ** 2) / 2)
    variance = variance.where(variance > 0)
    smoothed = pd.Series(
        running_median_by_group(variance.to_numpy(float), ordered["particle"].to_numpy(), window_frames),
        index=ordered.index,
    )
    if not np.isfinite(smoothed).any():
        return None
    smoothed = smoothed.fillna(float(np.nanmedian(smoothed)))
    weights = track_array(
        ordered["frame"].to_numpy(),
        ordered["particle"].to_numpy(),
        1.0 / smoothed.to_numpy(),
        np.zeros(len(ordered)),
        frame_index,
        ids,
    )[..., 0]
    return weights


@dataclass(frozen=True)
class Correction:
    """How the references' motion was removed from the device.

    Attributes
    ----------
    mode : str
        ``none`` (no references), ``translation`` or ``rigid``.
    drift_xy_nm : ndarray, (T, 2)
        The stage motion at the device's first position, nm.
    drift_theta_rad : ndarray, (T,)
        The stage rotation removed, rad (0 for translation only).
    rotation_chi2_ratio : float
        chi^2 / dof of the references' rotation against its own expected noise (NaN without
        precisions or with fewer than two references); far above 1 when the stage turns.
    stage : Registration, optional
        The references' registration whose motion was removed (None without references).
    """

    mode: str
    drift_xy_nm: np.ndarray
    drift_theta_rad: np.ndarray
    rotation_chi2_ratio: float = float("nan")
    stage: Registration | None = None


def _rotation_chi2_ratio(stage: Registration, absolute: bool) -> float:
    """chi^2 / dof of the references' rotation series about its mean, against the rotation noise
    of a weighted fit, ``1 / sum w r^2``; NaN when the weights are not absolute."""
    theta = stage.theta[np.isfinite(stage.theta)]
    known = np.isfinite(stage.model).all(axis=1)
    if not absolute or len(theta) < 3 or known.sum() < 2:
        return float("nan")
    r2 = np.sum((stage.model[known] - stage.reference_centroid) ** 2, axis=1)
    variance = 1.0 / np.sum(stage.weights[known] * r2)
    return float(np.sum((theta - theta.mean()) ** 2) / variance / (len(theta) - 1))


def correct_with_references(
    positions: np.ndarray,
    reference: pd.DataFrame,
    frame_index: np.ndarray,
    mode: str,
    weighted: bool,
    messages: list[str],
    nearest: bool = False,
) -> tuple[np.ndarray, Correction]:
    """The device's positions with the references' motion removed.

    By default (``mode="auto"``) only the translation of the references' (weighted) centroid:
    their rotation comes from a few points a few um apart, and its lever arm to a distant device
    would carry its noise onto the device, while a stage barely turns. The rotation is removed
    too with ``mode="rigid"``, or under ``auto`` when the references' rotation is significant
    against its own noise (chi^2 / dof above ``1 + 5 sqrt(2 / dof)``).

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Device particle positions, nm.
    reference : DataFrame
        The reference particles' usable fits (``frame, particle, x_nm, y_nm``, and ``x_se_nm,
        y_se_nm`` for the weights).
    frame_index : ndarray, (T,)
    mode : {"auto", "translation", "rigid"}
    weighted : bool
        Inverse-variance weights from the tracks' precision (else equal weights).
    messages : list of str
        Notes are appended.
    nearest : bool
        Nearest-neighbour ICP rotations (see :func:`register`).

    Returns
    -------
    positions : ndarray, (T, P, 2)
        Corrected, NaN where the stage motion is unknown.
    correction : Correction

    Raises
    ------
    InputError
        If the device and the references never share a frame.
    """
    ids = np.unique(reference["particle"].to_numpy())
    weights = particle_weights(reference, frame_index, ids)
    reference_positions = _positions(reference, frame_index)
    stage = register(reference_positions, weights if weighted else None, nearest=nearest)
    # the test needs the weighted fit's rotation, whose noise the weights give
    tested = register(reference_positions, weights, nearest=nearest) if not weighted and weights is not None else stage
    chi2_ratio = _rotation_chi2_ratio(tested, weights is not None)
    dof = max(int(np.isfinite(stage.theta).sum()) - 1, 1)
    significant = np.isfinite(chi2_ratio) and chi2_ratio > 1 + 5 * np.sqrt(2 / dof)
    rigid = len(ids) >= 2 and (mode == "rigid" or (mode == "auto" and significant))
    if mode == "rigid" and len(ids) < 2:
        messages.append("one reference particle: drift is corrected in translation only")
    if rigid and mode == "auto":
        messages.append(
            f"the references turn significantly (chi2/dof {chi2_ratio:.3g} of their rotation noise): "
            "their rotation is removed too (rigid correction)"
        )
    corrected = remove_motion(positions, stage, rotation=rigid)  # NaN where the stage motion is unknown
    found = np.isfinite(corrected).all(axis=2).any(axis=1)
    if not found.any():
        raise InputError(
            "the device and the reference particles are never found in the same frame; "
            "check {device_roi} and {reference_rois}"
        )
    device_start = np.nanmean(corrected[np.flatnonzero(found)[0]], axis=0)
    drift_xy, drift_theta = stage_motion_at(device_start, stage, rotation=rigid)
    missing = ~np.isfinite(stage.translation).all(axis=1)
    if missing.any():
        messages.append(f"{int(missing.sum())} frame(s) without reference particles: no pose there")
    return corrected, Correction("rigid" if rigid else "translation", drift_xy, drift_theta, chi2_ratio, stage)


def _stage_covariance(
    correction: Correction, reference: pd.DataFrame, frame_index: np.ndarray, point: np.ndarray
) -> np.ndarray:
    """Covariance (T, 3, 3) of (x nm, y nm, theta rad) that removing the references' motion adds to
    the device's ``point`` (T, 2) nm (in the corrected coordinates) and rotation.

    The references' fit errs by a rigid motion (``d t``, ``d theta_ref``) and removing it moves
    every device position by its inverse: with the translation only, the device point by
    ``-d t`` (the references' centre's translation, to which their rotation contributes in a
    frame missing a reference) and the rotation not at all; with the rotation too, the device
    turns by ``-d theta_ref`` about the references' centre, so its point moves by the error of
    the references' pose at that point, lever and all. The references' particles are not the
    device's: the two fits' errors are independent and their covariances add.

    Parameters
    ----------
    correction : Correction
        With its ``stage`` (the references' registration) and ``mode``.
    reference : DataFrame
        The references' usable fits, as :func:`correct_with_references` registered them.
    frame_index : ndarray, (T,) int
    point : ndarray, (T, 2)
        The device's point (its plain centroid) in the corrected coordinates, nm.
    """
    stage = correction.stage
    positions = _positions(reference, frame_index)
    if correction.mode == "rigid":
        theta = np.nan_to_num(stage.theta, nan=0.0)  # as remove_motion turns
        c, s = np.cos(theta), np.sin(theta)
        d = point - stage.reference_centroid
        where = (
            np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])
            + stage.reference_centroid
            + stage.translation
        )  # the device point in the image
    else:
        where = stage.reference_centroid + stage.translation
    covariance, rotated = _pose_covariance(
        positions, stage.used_weights, where, _standard_errors(reference, frame_index)
    )
    covariance[~rotated, 2, 2] = 0.0  # a frame whose rotation is not measured turns by none
    if correction.mode != "rigid":
        covariance[:, 2, :] = covariance[:, :, 2] = 0.0
        return covariance
    undo = np.zeros((len(theta), 3, 3))  # back to the corrected coordinates (the sign drops out)
    undo[:, 0, 0] = undo[:, 1, 1] = c
    undo[:, 0, 1], undo[:, 1, 0] = s, -s
    undo[:, 2, 2] = 1.0
    return undo @ covariance @ undo.transpose(0, 2, 1)


def device_poses(
    localizations: pd.DataFrame,
    frame_index: np.ndarray,
    messages: list[str],
    reference_correction: str = "auto",
    weighting: str = "inverse_variance",
    role: str = "device",
    registration: str = "tracks",
) -> tuple[pd.DataFrame, Correction]:
    """The device constellation's pose per frame (the table of ``poses.csv``).

    Parameters
    ----------
    localizations : DataFrame
        Fits with their ``particle`` and ``role``; converged, linked fits are used.
    frame_index : ndarray, (T,) int
        The frames analysed (a frame without the device keeps a NaN pose).
    messages : list of str
        Notes are appended.
    reference_correction : {"auto", "translation", "rigid"}
        See :func:`correct_with_references`.
    weighting : {"inverse_variance", "none"}
        Each particle weighted by its track's precision (Cohen, Kim & Ober 2015), or equally
        (the paper's centroid).
    role : str
        The body registered: ``device``, or ``stage`` (stability mode: the still sample itself).
    registration : {"tracks", "icp"}
        Each frame's rotation from the tracks' correspondences, or by nearest-neighbour ICP (the
        paper's; see :func:`register`).

    Returns
    -------
    poses : DataFrame
        :data:`POSE_COLUMNS`, one row per frame of ``frame_index``; ``theta_urad`` and
        ``drift_theta_urad`` counter-clockwise as seen on screen (y down). ``x_se_nm, y_se_nm,
        theta_se_urad`` are the pose's standard uncertainties, the fits' standard errors
        (``x_se_nm, y_se_nm`` of the localizations) propagated to first order through the
        weighted registration and the references' correction (see :func:`_pose_covariance`);
        NaN where the fits carry none, and ``theta_se_urad`` NaN where the rotation is not
        measured (one device particle).
    correction : Correction

    Raises
    ------
    InputError
        If there is no device, saying why.
    """
    usable = localizations[(localizations["particle"] >= 0) & (localizations["status"] == "converged")]
    device = usable[usable["role"] == role]
    reference = usable[usable["role"] == "reference"]
    n_device = device["particle"].nunique()
    if n_device == 0:
        _refuse_missing_device(usable, localizations, len(frame_index))
    weighted = weighting == "inverse_variance"
    positions = _positions(device, frame_index)
    correction = Correction("none", np.zeros((len(frame_index), 2)), np.zeros(len(frame_index)))
    if len(reference):
        positions, correction = correct_with_references(
            positions, reference, frame_index, reference_correction, weighted, messages, registration == "icp"
        )
    weights = particle_weights(device, frame_index, np.unique(device["particle"].to_numpy())) if weighted else None
    motion = register(positions, weights, nearest=registration == "icp")
    covariance, _ = _pose_covariance(
        positions, motion.used_weights, motion.centroid, _standard_errors(device, frame_index)
    )
    if correction.stage is not None:
        covariance = covariance + _stage_covariance(correction, reference, frame_index, motion.centroid)
    if n_device < 2:
        messages.append(f"one {role} particle: translation only, rotation is unavailable")
    # image coordinates have y down: atan2's sign there turns clockwise on screen
    poses = pd.DataFrame(
        {
            "frame": frame_index,
            "x_nm": motion.centroid[:, 0],
            "y_nm": motion.centroid[:, 1],
            "theta_urad": 0.0 - motion.theta * 1e6,
            "n_particles": motion.n_particles,
            "residual_nm": motion.residual,
            "drift_x_nm": correction.drift_xy_nm[:, 0],
            "drift_y_nm": correction.drift_xy_nm[:, 1],
            "drift_theta_urad": 0.0 - correction.drift_theta_rad * 1e6,
            "x_se_nm": np.sqrt(covariance[:, 0, 0]),
            "y_se_nm": np.sqrt(covariance[:, 1, 1]),
            "theta_se_urad": np.sqrt(covariance[:, 2, 2]) * 1e6,
        }
    )
    lost = int(poses["x_nm"].isna().sum())
    if lost:
        messages.append(f"{lost} frame(s) where the {role} was not found: their pose is NaN, the rest is analysed")
    return poses[POSE_COLUMNS], correction
