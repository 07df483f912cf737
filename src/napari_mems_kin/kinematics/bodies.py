"""Rigid bodies and what moves: the tracks segmented into every rigid body in the field, the
substrate chosen, and whether each body moves decided by tests with stated error rates.

**Rigidity.** Two particles on one rigid body keep their distance, whatever the body and the
stage do (translation, rotation, a full turn, a vibration along one axis). The distance between
two tracks is tested over their common frames against its propagated standard error: the
standardized deviations of the distance from its median, squared and clipped at
:data:`WINSOR` (a stray point in a track counts as at most ``WINSOR**2``, a body that moves counts
in every frame), summed, and compared with the sum's distribution under rigidity (a z-score). The
fits' standard errors are checked by the data: their scale is the median, over the pairs found
rigid, of the squared frame-to-frame changes of the distance against their variance (blind to a
body's slow motion), so a tool whose SEs are too small does not split a body. Bodies are the
clusters of an average-linkage clustering of the pairs' z-scores, cut at :data:`Z_SPLIT`: no
nm tolerance, no limit on the turn.

**The substrate** is the body that moves least in the camera frame (the references). With two
bodies about as mobile, the one that does not step (with two or more frames a position) is
taken, and the summary says so; otherwise the choice is called ambiguous and the option that
decides is named.

**What moves** is a test for each body, of its pose relative to the substrate (in the camera
frame without one), at the error rate :data:`ALPHA`:

- with two or more frames a position, the pairs at the step place against those at the rest
  places (:func:`~napari_mems_kin.kinematics.steps.place_mean_test`, blind to a drift or random walk
  that every place shares), Bonferroni over the phases;
- with one frame a position and a substrate, the relative pose's linear trend (a steady actuator)
  against its residual scatter;
- with one frame a position and no substrate, the mean frame-to-frame displacement against its
  variance under jitter plus random walk; a steady drift and a steady actuator cannot be told
  apart then, so a body that moves is called ambiguous and ``--mode`` must say;
- a body that is not the substrate also has its relative pose's scatter tested against its SEs
  (the motion test): a body that moves otherwise than by steps is moving too.

Each test reports its p-value and the **minimum detectable step**: the step (nm, in the least
favourable direction) that the test finds with :data:`POWER` probability at this run's noise and
length.

Positions in nm; ``variance`` of a position is its variance along any one axis, nm^2.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from ..errors import InputError
from .medians import nanmedian_columns
from .registration import POSE_COLUMNS, device_poses, particle_weights, register, rotation_matrix
from .steps import classify_pairs, nonnegative_definite, place_mean_test
from .tracks import track_array, unlink_outliers

__all__ = [
    "ALPHA",
    "BODY_COLUMNS",
    "POWER",
    "BodyAnalysis",
    "BodyTest",
    "Segmentation",
    "analyze_bodies",
    "motion_test",
    "pair_rigidity",
    "relative_poses",
    "segment_bodies",
    "step_test",
    "track_variances",
    "unlink_body_outliers",
]

#: Standardized deviations of a distance are clipped at this (a stray point counts little).
WINSOR = 4.0
#: Bodies split where the average z-score of their pairs is above this.
Z_SPLIT = 5.0
#: The least factor the data may put on the fits' variances (SEs given too large are believed
#: down to half their variance).
MIN_SCALE = 0.5
#: Common frames two tracks need before their rigidity is judged.
MIN_COMMON = 5
#: False-call rate of each body's motion decision.
ALPHA = 0.01
#: Power at which the minimum detectable step is stated.
POWER = 0.95
#: A point leaves its track when it is this many of its SEs (radially) from its body's rigid fit
#: from the other particles.
OUTLIER_SE = 6.0
#: Registrations of a body while its outliers are taken out, one a frame a pass.
OUTLIER_PASSES = 4
#: Other frames per position tried for a lone body's steps, and the share of the error rate spent on them.
ALTERNATIVE_COUNTS = range(2, 9)
ALTERNATIVE_SHARE = 0.1
#: Bodies this many times as mobile as the least mobile one are not in question for the substrate.
SUBSTRATE_MARGIN = 2.0
#: Tracks present in this share of the frames found bodies; shorter ones join them.
MIN_PRESENCE = 0.5
MIN_TRACK_FRAMES = 5
#: Columns of ``bodies.csv``.
BODY_COLUMNS = [
    "body",
    "role",
    "particles",
    "travel_nm",
    "test",
    "p_value",
    "minimum_detectable_step_nm",
    "motion_p_value",
    "outliers",
]


def _clipped_moments(c: float) -> tuple[float, float]:
    """Mean and variance of ``min(Z^2, c^2)`` for a standard normal Z."""
    phi, tail = stats.norm.pdf(c), stats.norm.sf(c)
    inside = 1 - 2 * tail
    m1 = inside - 2 * c * phi + c**2 * 2 * tail
    m2 = 3 * inside - 2 * phi * (c**3 + 3 * c) + c**4 * 2 * tail
    return float(m1), float(m2 - m1**2)


_CLIP_MEAN, _CLIP_VARIANCE = _clipped_moments(WINSOR)
#: The rigid-fit check clips harder: strays (not yet taken out) count little, a track that moves
#: across the others misfits in most frames.
FIT_WINSOR = 2.0
#: A track leaves (and may join) a body by its rigid fit at this z-score: above the pairs' cut, as
#: the fit's residuals are over-dispersed by its own errors (the model, the weights), which the
#: leverage allows for only in part.
Z_MISFIT = 10.0
_FIT_CLIP_MEAN, _FIT_CLIP_VARIANCE = _clipped_moments(FIT_WINSOR)
#: A sum of squared deviations from the median falls short of n by about 2 - pi/2.
_MEDIAN_SHORTFALL = 2 - np.pi / 2
#: Median of chi^2 with one degree of freedom.
_CHI2_1_MEDIAN = float(stats.chi2.median(1))


def track_variances(fits: pd.DataFrame, frame_index: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(T, P) nm^2: each track's position variance per axis in each frame, from its precision
    (:func:`~napari_mems_kin.kinematics.registration.particle_weights`, a running median along the
    track); 1 throughout when the fits carry no precision (the data then set the scale)."""
    weights = particle_weights(fits, frame_index, ids)
    if weights is None:
        return np.ones((len(frame_index), len(ids)))
    with np.errstate(divide="ignore"):
        return np.where(weights > 0, 1.0 / weights, np.nan)


def pair_rigidity(
    positions: np.ndarray, variance: np.ndarray, scale: float = 1.0, min_common: int = MIN_COMMON
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How rigidly each pair of tracks keeps its distance.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Track positions, nm, NaN where missing.
    variance : ndarray, (T, P)
        Each position's variance per axis, nm^2.
    scale : float
        Factor on the variances (the data's check of the SEs).
    min_common : int
        Pairs with fewer common frames get NaN.

    Returns
    -------
    z : ndarray, (P, P)
        The pair's z-score of rigidity (about N(0, 1) for a rigid pair; large for one that is
        not), NaN on the diagonal and where unknown.
    noise_ratio : ndarray, (P, P)
        The squared frame-to-frame changes of the distance against their variance as given (not
        times ``scale``; median, over that of chi^2_1): about 1 for a rigid pair whose SEs are right.
    common : ndarray, (P, P) int
        Frames the pair shares.
    """
    n_tracks = positions.shape[1]
    z = np.full((n_tracks, n_tracks), np.nan)
    ratio = np.full((n_tracks, n_tracks), np.nan)
    common = np.zeros((n_tracks, n_tracks), np.int64)
    for i in range(n_tracks - 1):
        d = np.hypot(*np.moveaxis(positions[:, i : i + 1] - positions[:, i + 1 :], -1, 0))  # (T, K)
        v = scale * (variance[:, i : i + 1] + variance[:, i + 1 :])
        ok = np.isfinite(d) & np.isfinite(v) & (v > 0)
        n = ok.sum(axis=0)
        with np.errstate(all="ignore"):  # pairs without common frames
            centre = nanmedian_columns(np.where(ok, d, np.nan))
            r2 = np.where(ok, (d - centre) ** 2 / v, 0.0)
            clipped = np.minimum(r2, WINSOR**2).sum(axis=0)
            expected = np.maximum(n - _MEDIAN_SHORTFALL, 1) * _CLIP_MEAN
            score = (clipped - expected) / np.sqrt(np.maximum(n, 1) * _CLIP_VARIANCE)
            # frame-to-frame changes: blind to a slow relative motion, they check the SEs
            both = ok[1:] & ok[:-1]
            q = np.where(both, (d[1:] - d[:-1]) ** 2 / (v[1:] + v[:-1]) * scale, np.nan)
            noise = nanmedian_columns(q) / _CHI2_1_MEDIAN
        known = n >= min_common
        z[i, i + 1 :] = np.where(known, score, np.nan)
        ratio[i, i + 1 :] = np.where(known & (both.sum(axis=0) >= min_common), noise, np.nan)
        common[i, i + 1 :] = n
    lower = np.tril_indices(n_tracks, -1)
    z[lower], ratio[lower], common[lower] = z.T[lower], ratio.T[lower], common.T[lower]
    return z, ratio, common


def _cluster(z: np.ndarray) -> np.ndarray:
    """Average-linkage clusters of the pairs' z-scores cut at :data:`Z_SPLIT` (unknown pairs count
    as the cut itself: neither joining nor splitting), labels 0, 1, ... by size."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    n = len(z)
    if n == 0:
        return np.zeros(0, np.int64)
    if n == 1:
        return np.zeros(1, np.int64)
    shift = 50.0  # linkage wants non-negative dissimilarities; a shift keeps the averages' order
    dissimilarity = np.clip(np.where(np.isfinite(z), z, Z_SPLIT), -shift, 1e6) + shift
    np.fill_diagonal(dissimilarity, 0.0)
    tree = linkage(squareform(dissimilarity, checks=False), method="average")
    raw = fcluster(tree, t=Z_SPLIT + shift, criterion="distance")
    sizes = np.bincount(raw)
    order = sorted(np.unique(raw), key=lambda label: (-sizes[label], np.flatnonzero(raw == label)[0]))
    relabel = {label: k for k, label in enumerate(order)}
    return np.array([relabel[label] for label in raw], np.int64)


@dataclass(frozen=True)
class Segmentation:
    """Tracks grouped into rigid bodies.

    Attributes
    ----------
    labels : ndarray, (P,) int64
        Body of each track (0 the largest), -1 for a track in none.
    scale : float
        Factor the data put on the fits' variances (1: the SEs are right).
    z : ndarray, (P, P)
        The pairs' z-scores at that scale.
    """

    labels: np.ndarray
    scale: float
    z: np.ndarray


def segment_bodies(
    positions: np.ndarray,
    variance: np.ndarray,
    eligible: np.ndarray,
    joinable: np.ndarray,
    fixed: np.ndarray | None = None,
) -> Segmentation:
    """Every rigid body among the tracks.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
        Track positions, nm (NaN where missing).
    variance : ndarray, (T, P)
        Their variances per axis, nm^2.
    eligible : ndarray, (P,) bool
        Tracks long enough to found a body.
    joinable : ndarray, (P,) bool
        Shorter tracks that join the body they keep rigid with (average z below :data:`Z_SPLIT`
        over its members they share frames with), if any.
    fixed : ndarray, (P,) int, optional
        Bodies given (drawn regions): labels 0, 1, ... for the tracks in them, -1 for the free
        tracks, which alone are segmented (their bodies numbered after the given ones).

    Returns
    -------
    Segmentation
    """
    n_tracks = positions.shape[1]
    fixed = np.full(n_tracks, -1, np.int64) if fixed is None else np.asarray(fixed, np.int64)
    n_fixed = int(fixed.max()) + 1 if (fixed >= 0).any() else 0
    labels = fixed.copy()
    z, ratio, _ = pair_rigidity(positions, variance)
    founders = np.flatnonzero(eligible & (fixed < 0))
    known = ratio[np.ix_(np.flatnonzero(eligible), np.flatnonzero(eligible))]
    # first from every pair (a moving pair's steps only raise it: conservative), at least the SEs given
    scale = float(max(MIN_SCALE, np.nanmedian(known))) if np.isfinite(known).any() else 1.0
    for _ in range(2):  # the scale from all pairs, then from the pairs found rigid
        z, ratio, _ = pair_rigidity(positions, variance, scale)
        labels[founders] = _cluster(z[np.ix_(founders, founders)]) + n_fixed
        same = (labels[:, None] == labels[None, :]) & (labels[:, None] >= 0)
        np.fill_diagonal(same, False)
        within = ratio[same & np.isfinite(ratio)]  # against the variances as given (blind to the scale)
        if len(within) < 3:
            break
        new_scale = float(np.clip(np.median(within), MIN_SCALE, None))
        if abs(new_scale - scale) < 0.05 * scale:
            break
        scale = new_scale
    labels = _verify_bodies(positions, variance, labels, founders, scale)
    bodies = np.unique(labels[labels >= 0])
    for k in np.flatnonzero(joinable & ~eligible & (fixed < 0)):
        best, best_z = -1, Z_SPLIT
        for body in bodies:
            members = np.flatnonzero((labels == body) & (eligible | (fixed >= 0)))
            values = z[k, members][np.isfinite(z[k, members])]
            if len(values) and values.mean() < best_z:
                best, best_z = int(body), float(values.mean())
        labels[k] = best
    return Segmentation(labels, scale, z)


def _rigid_residuals(points: np.ndarray, variance: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point's residual (T, P, 2) nm from the inverse-variance weighted rigid fit of ``points``
    (T, P, 2) with ``variance`` (T, P); the weights (T, P), 0 where a point is missing or has no
    variance; and the leverage factor ``1 - w / W`` (T, P), its share of the frame's weight taken
    out (at least 0.05)."""
    weights = np.where(np.isfinite(variance) & (variance > 0) & np.isfinite(points).all(axis=2), 1.0 / variance, 0.0)
    motion = register(points, weights)
    centre = motion.reference_centroid
    posed = np.einsum("tij,pj->tpi", rotation_matrix(np.nan_to_num(motion.theta)), motion.model - centre) + centre
    with np.errstate(all="ignore"):
        leverage = np.clip(1 - weights / weights.sum(axis=1, keepdims=True), 0.05, 1)
    return points - (posed + motion.translation[:, None, :]), weights, leverage


def _track_misfit(positions: np.ndarray, variance: np.ndarray, members: np.ndarray, scale: float) -> np.ndarray:
    """Each member's z-score (as :func:`pair_rigidity`'s, 2 terms a frame) of its distance from
    where the members' common rigid fit puts it: a track that moves across its separation from the
    others, which their distances barely show, does not fit."""
    points, var = positions[:, members], scale * variance[:, members]
    residual, weights, leverage = _rigid_residuals(points, var)
    with np.errstate(all="ignore"):
        r2 = residual**2 / (var * leverage)[..., None]
    ok = np.isfinite(r2).all(axis=2) & (weights > 0)
    n = 2 * ok.sum(axis=0)
    clipped = np.where(ok[..., None], np.minimum(r2, FIT_WINSOR**2), 0.0).sum(axis=(0, 2))
    with np.errstate(all="ignore"):
        return (clipped - n * _FIT_CLIP_MEAN) / np.sqrt(np.maximum(n, 1) * _FIT_CLIP_VARIANCE)


def _verify_bodies(
    positions: np.ndarray, variance: np.ndarray, labels: np.ndarray, founders: np.ndarray, scale: float
) -> np.ndarray:
    """The clusters of the free tracks checked by a rigid fit: in a cluster of three or more, the
    track that fits worst (:func:`_track_misfit` above :data:`Z_MISFIT`) leaves, until all fit;
    each track that left then joins the body it fits best (its misfit in that body's fit below
    :data:`Z_MISFIT`), or founds one of its own; so does each track of a body of one or two, whose
    distances alone judged it."""
    labels = labels.copy()
    left = []
    for body in np.unique(labels[founders]):
        while True:
            members = founders[labels[founders] == body]
            if len(members) < 3:
                break
            misfit = _track_misfit(positions, variance, members, scale)
            worst = int(np.nanargmax(np.where(np.isfinite(misfit), misfit, -np.inf)))
            if not misfit[worst] > Z_MISFIT:
                break
            labels[members[worst]] = -1
            left.append(members[worst])
    small = [t for t in founders if labels[t] >= 0 and (labels == labels[t]).sum() <= 2]
    for track in [*left, *(t for t in small if t not in left)]:  # a pair's distance may hide motion too
        labels[track] = -1 if track in small else labels[track]
        best, best_misfit = -1, Z_MISFIT
        for body in np.unique(labels[labels >= 0]):
            members = np.append(np.flatnonzero(labels == body), track)
            if len(members) < 3:  # beside one other track: its distance, as the clustering judged it
                continue
            misfit = _track_misfit(positions, variance, members, scale)[-1]
            if misfit < best_misfit:
                best, best_misfit = int(body), float(misfit)
        labels[track] = best if best >= 0 else labels.max() + 1
    # a pair split up by the above may leave its partner alone; number the bodies without gaps
    _, labels[labels >= 0] = np.unique(labels[labels >= 0], return_inverse=True)
    return labels


def unlink_body_outliers(
    positions: np.ndarray, variance: np.ndarray, labels: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Which points disagree with their own body's rigid fit.

    For each body of three or more tracks, the body is registered (weighted by the points'
    inverse variances) and each point's distance from where the fit puts its particle is taken
    against its SE (scaled by ``scale``) and its leverage (``1 - w / W``, its share of the frame's
    weight): in each frame the worst point, if further than :data:`OUTLIER_SE` SEs (radially),
    leaves its track, and the body is registered again without it, until no frame has one
    (:data:`OUTLIER_PASSES` passes at most). So one stray point cannot drag the fit and take its
    body's good points with it, and a body that jumps as a whole fits itself and loses nothing:
    its jump is motion.

    Parameters
    ----------
    positions : ndarray, (T, P, 2)
    variance : ndarray, (T, P)
    labels : ndarray, (P,)
        Body of each track, -1 for none.
    scale : float

    Returns
    -------
    outlier : ndarray, (T, P) bool
        The points that leave their track.
    judged : ndarray, (P,) bool
        Tracks judged so (in a body of three or more).
    """
    outlier = np.zeros(positions.shape[:2], bool)
    judged = np.zeros(positions.shape[1], bool)
    for body in np.unique(labels[labels >= 0]):
        members = np.flatnonzero(labels == body)
        if len(members) < 3:
            continue
        judged[members] = True
        points, var = positions[:, members], variance[:, members]
        mask = np.zeros(points.shape[:2], bool)
        frames = np.arange(len(points))
        for _ in range(OUTLIER_PASSES):
            residual, weights, leverage = _rigid_residuals(np.where(mask[..., None], np.nan, points), var)
            with np.errstate(all="ignore"):
                r2 = np.sum(residual**2, axis=2) / (scale * var) / leverage
            r2 = np.where(np.isfinite(r2) & (weights > 0), r2, -np.inf)
            worst = np.argmax(r2, axis=1)
            new = r2[frames, worst] > OUTLIER_SE**2
            if not new.any():
                break
            mask[frames[new], worst[new]] = True
        outlier[:, members] = mask
    return outlier, judged


@dataclass(frozen=True)
class BodyTest:
    """A body's step test: its name, p-value and minimum detectable step.

    Attributes
    ----------
    test : str
        ``place means`` (two or more frames a position), ``trend`` (one, relative to a
        substrate) or ``mean displacement`` (one, no substrate).
    p_value : float
        Bonferroni-corrected over the phases tried; NaN when it cannot be computed.
    minimum_detectable_step_nm : float
        Step found with :data:`POWER` probability at :data:`ALPHA`, nm (worst direction).
    phase : int or None
        The phase of the smallest p (place means).
    """

    test: str
    p_value: float
    minimum_detectable_step_nm: float
    phase: int | None = None


def _detectable(noncentrality_per_nm2: float, critical, power_of) -> float:
    """The step (nm) whose noncentrality ``s^2 * noncentrality_per_nm2`` the test finds with
    :data:`POWER`: ``power_of(critical, noncentrality)`` is the rejection probability."""
    from scipy.optimize import brentq

    if not (np.isfinite(noncentrality_per_nm2) and noncentrality_per_nm2 > 0):
        return float("nan")
    f = lambda lam: power_of(critical, lam) - POWER  # noqa: E731
    high = 1.0
    while f(high) < 0 and high < 1e12:
        high *= 4
    if high >= 1e12:
        return float("nan")
    lam = brentq(f, 0.0, high)
    return float(np.sqrt(lam / noncentrality_per_nm2))


def _place_step_test(frames: np.ndarray, pairs: np.ndarray, frames_per_position: int) -> BodyTest:
    results = [
        place_mean_test(pairs, classify_pairs(frames, frames_per_position, phase))
        for phase in range(frames_per_position)
    ]
    best = int(np.argmin([r.p_value for r in results]))
    test = results[best]
    p = min(1.0, test.p_value * frames_per_position) if test.dof else float("nan")
    if p >= ALPHA and not all(r.dof for r in results):  # a phase that may hold the steps is untested
        p = float("nan")
    mds = float("nan")
    if test.dof >= 2 and np.isfinite(test.covariance_nm2).all():
        dof = test.dof
        critical = stats.f.isf(ALPHA / frames_per_position, 2, dof - 1)
        worst = float(np.linalg.eigvalsh(test.covariance_nm2)[-1])
        # T^2 (dof - 1) / (2 dof) is F(2, dof - 1) with the noncentrality D' V^-1 D
        mds = _detectable(1.0 / worst, critical, lambda c, lam: stats.ncf.sf(c, 2, dof - 1, lam))
    return BodyTest("place means", p, mds, best)


def _trend_step_test(frames: np.ndarray, xy: np.ndarray) -> BodyTest:
    """The relative pose's linear trend, per frame, against the scatter about it."""
    ok = np.isfinite(xy).all(axis=1)
    t, v = frames[ok].astype(float), xy[ok]
    n = len(t)
    if n < 6:
        return BodyTest("trend", float("nan"), float("nan"))
    t = t - t.mean()
    sxx = float(t @ t)
    slope = (t @ (v - v.mean(axis=0))) / sxx
    residual = v - v.mean(axis=0) - np.outer(t, slope)
    covariance = residual.T @ residual / (n - 2) / sxx
    try:
        t2 = float(slope @ np.linalg.solve(covariance, slope))
    except np.linalg.LinAlgError:
        return BodyTest("trend", float("nan"), float("nan"))
    dof = n - 2
    p = float(stats.f.sf(t2 * (dof - 1) / (2 * dof), 2, dof - 1))
    critical = stats.f.isf(ALPHA, 2, dof - 1)
    worst = float(np.linalg.eigvalsh(covariance)[-1])  # of the slope (nm/frame)^2: a step per frame
    mds = _detectable(1.0 / worst, critical, lambda c, lam: stats.ncf.sf(c, 2, dof - 1, lam))
    return BodyTest("trend", p, mds)


def _mean_step_test(xy: np.ndarray) -> BodyTest:
    """The mean frame-to-frame displacement against its variance under jitter and random walk.

    The variance of ``x_T - x_0`` is ``2 s_j^2 + (T - 1) s_w^2`` for a jitter ``s_j`` about a
    random walk of increments ``s_w``; both are read off the variance of k-frame displacements
    (the mean displacement taken out, so that a steady motion does not count): ``V(k) = 2 s_j^2
    + k s_w^2``, at k = 1 and at a tenth of the run. A correlated jitter saturates V(k), which
    reads as a random walk: conservative.
    """
    ok = np.isfinite(xy).all(axis=1)
    v = xy[ok]
    n = len(v)
    if n < 10:
        return BodyTest("mean displacement", float("nan"), float("nan"))
    mean = (v[-1] - v[0]) / (n - 1)

    def spread(k: int) -> np.ndarray:
        d = v[k:] - v[:-k] - k * mean
        return d.T @ d / len(d)

    k = max(2, n // 10)
    v1, vk = spread(1), spread(k)
    walk = (vk - v1) / (k - 1)
    jitter = (v1 - walk) / 2
    # per axis, each part at least 0 (a matrix: clip the eigenvalues)
    walk = nonnegative_definite(walk)
    jitter = nonnegative_definite(jitter)
    covariance = (2 * jitter + (n - 1) * walk) / (n - 1) ** 2
    try:
        t2 = float(mean @ np.linalg.solve(covariance, mean))
    except np.linalg.LinAlgError:
        return BodyTest("mean displacement", float("nan"), float("nan"))
    dof = max(n // k, 3)  # the random walk's variance is known from about n / k blocks
    p = float(stats.f.sf(t2 * (dof - 1) / (2 * dof), 2, dof - 1))
    critical = stats.f.isf(ALPHA, 2, dof - 1)
    worst = float(np.linalg.eigvalsh(covariance)[-1])
    mds = _detectable(1.0 / worst, critical, lambda c, lam: stats.ncf.sf(c, 2, dof - 1, lam))
    return BodyTest("mean displacement", p, mds)


def step_test(poses: pd.DataFrame, frames_per_position: int, relative: bool, alternatives: bool = False) -> BodyTest:
    """Does the body step? The test for its frames per position and whether ``poses`` are relative
    to a substrate (see the module's notes).

    Parameters
    ----------
    poses : DataFrame
        ``frame, x_nm, y_nm`` (nm; NaN where missing), one row a frame.
    frames_per_position : int
    relative : bool
        The poses are relative to a substrate (stage motion removed).
    alternatives : bool
        With two or more frames a position, also test the other counts of
        :data:`ALTERNATIVE_COUNTS` (a count given wrong hides the steps from the place test at
        it): :data:`ALTERNATIVE_SHARE` of the error rate is spent on them, Bonferroni over their
        phases, the rest on the count given; the p-value is the smaller of the two, each over its
        share (below :data:`ALPHA` when either test is).
    """
    frames = poses["frame"].to_numpy()
    xy = poses[["x_nm", "y_nm"]].to_numpy(float)
    if frames_per_position > 1:
        given = _place_step_test(frames, np.diff(xy, axis=0), frames_per_position)
        if not alternatives:
            return given
        counts = [c for c in ALTERNATIVE_COUNTS if c != frames_per_position]
        tried = [
            (count, place_mean_test(np.diff(xy, axis=0), classify_pairs(frames, count, phase)))
            for count in counts
            for phase in range(count)
        ]
        tests = [(count, test.p_value) for count, test in tried if test.dof]  # those that could be computed
        if not tests:
            return given
        count, p_alt = min(tests, key=lambda t: t[1])
        p_alt = min(1.0, p_alt * len(tests) / ALTERNATIVE_SHARE)
        if not np.isfinite(given.p_value) and p_alt >= ALPHA:  # the count given cannot say still
            return given
        p_given = min(1.0, given.p_value / (1 - ALTERNATIVE_SHARE)) if np.isfinite(given.p_value) else np.nan
        if np.isfinite(p_given) and p_given <= p_alt:
            return BodyTest(given.test, p_given, given.minimum_detectable_step_nm, given.phase)
        return BodyTest(f"place means at {count} frames a position", p_alt, given.minimum_detectable_step_nm)
    if relative:
        return _trend_step_test(frames, xy)
    return _mean_step_test(xy)


def motion_test(poses: pd.DataFrame, scale: float) -> float:
    """p-value that a body holds still relative to the substrate: its relative pose's deviations
    (x, y and, where measured, theta) from their medians against the pose SEs (``x_se_nm, y_se_nm,
    theta_se_urad`` times ``sqrt(scale)``), clipped at :data:`WINSOR` and summed as in
    :func:`pair_rigidity`; NaN without SEs. A body that turns in place is moving too."""
    values = poses[["x_nm", "y_nm", "theta_urad"]].to_numpy(float)
    se = poses[["x_se_nm", "y_se_nm", "theta_se_urad"]].to_numpy(float) * np.sqrt(scale)
    ok = np.isfinite(values) & np.isfinite(se) & (se > 0)
    n = int(ok.sum())
    if n < MIN_COMMON:
        return float("nan")
    centre = nanmedian_columns(np.where(ok, values, np.nan))  # NaN for theta unmeasured (one particle)
    r2 = np.where(ok, (values - np.nan_to_num(centre)) ** 2 / np.where(ok, se, 1.0) ** 2, 0.0)
    clipped = float(np.minimum(r2, WINSOR**2).sum())
    columns = int(ok.any(axis=0).sum())
    score = (clipped - max(n - columns * _MEDIAN_SHORTFALL, 1) * _CLIP_MEAN) / np.sqrt(n * _CLIP_VARIANCE)
    return float(stats.norm.sf(score))


@dataclass
class BodyAnalysis:
    """The bodies of a run and the decisions about them.

    Attributes
    ----------
    table : DataFrame
        The localizations with ``particle`` (points taken out by their body set to -1),
        ``role`` (``device`` the primary moving body, ``reference`` the substrate, else
        ``unassigned``) and ``body`` (its name; empty for none).
    bodies : DataFrame
        ``bodies.csv``: :data:`BODY_COLUMNS`, one row a body.
    poses : dict of str to DataFrame
        Each non-substrate body's poses (relative to the substrate where there is one).
    primary : str or None
        The primary moving body (``device``), None when nothing moves.
    device : str or None
        The body whose poses are the top-level ones (the primary, or the first candidate when
        nothing moves).
    substrate : str or None
    verdict : str
        ``actuator`` (a body moves), ``stability`` (none does) or ``ambiguous`` (one frame a
        position, no substrate, and the body moves steadily: drift or actuator).
    notes : list of str
        What the summary says about the choices (with parameters in braces).
    scale : float
        The data's factor on the fits' variances.
    corrections : dict of str to str
        How the substrate's motion was removed from each body (``none``, ``translation``, ``rigid``).
    """

    table: pd.DataFrame
    bodies: pd.DataFrame
    poses: dict = field(default_factory=dict)
    primary: str | None = None
    device: str | None = None
    substrate: str | None = None
    verdict: str = "actuator"
    notes: list = field(default_factory=list)
    scale: float = 1.0
    corrections: dict = field(default_factory=dict)


def _camera_motion(positions: np.ndarray) -> tuple[float, float]:
    """How much a body's tracks (T, P, 2) move in the camera frame, nm: the RMS of their
    displacements from their mean places (a turn counts as much as a shift), and the net travel of
    their mean displacement from the first to the last tenth of the frames."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames without the body
        offsets = positions - np.nanmean(positions, axis=0)
        o = np.nanmean(offsets, axis=1)
    squares = np.sum(offsets**2, axis=2)
    rms = float(np.sqrt(np.nanmean(squares))) if np.isfinite(squares).any() else 0.0
    o = o[np.isfinite(o).all(axis=1)]
    if len(o) < 2:
        return rms, 0.0
    m = max(1, len(o) // 10)
    travel = float(np.hypot(*(np.median(o[-m:], axis=0) - np.median(o[:m], axis=0))))
    return rms, travel


def _net_travel(poses: pd.DataFrame) -> float:
    xy = poses[["x_nm", "y_nm"]].to_numpy(float)
    xy = xy[np.isfinite(xy).all(axis=1)]
    if len(xy) < 2:
        return 0.0
    m = max(1, len(xy) // 10)
    return float(np.hypot(*(np.median(xy[-m:], axis=0) - np.median(xy[:m], axis=0))))


def _tagged(table: pd.DataFrame, body_of: pd.Series, device: int, substrate: int | None) -> pd.DataFrame:
    """``table`` with ``role`` ``device`` for body ``device``'s tracks, ``reference`` for the
    substrate's, ``unassigned`` elsewhere (for :func:`device_poses`)."""
    body = table["particle"].map(body_of).fillna(-1).to_numpy()
    role = np.where(body == device, "device", np.where((body == substrate) & (substrate is not None), "reference", ""))
    return table.assign(role=np.where(role == "", "unassigned", role))


def analyze_bodies(
    table: pd.DataFrame,
    frame_index: np.ndarray,
    frames_per_position: int,
    reference_correction: str = "auto",
    weighting: str = "inverse_variance",
    registration: str = "tracks",
    drawn: dict | None = None,
    substrate_name: str | None = None,
) -> BodyAnalysis:
    """Segment the tracks into bodies, take out the points their body disagrees with, choose the
    substrate, and test each body for motion.

    Bodies drawn keep their tracks and names; the other tracks are segmented. The primary moving
    body is the one named ``device``, else the moving body that travels furthest (named
    ``device`` if it was not drawn); the others are named ``body2``, ``body3``, ... (by travel),
    the substrate ``substrate``.

    Parameters
    ----------
    table : DataFrame
        Localizations with ``particle`` (linked tracks, -1 unlinked) and ``status``; ``x_nm,
        y_nm`` and their SEs.
    frame_index : ndarray, (T,) int
    frames_per_position : int
    reference_correction, weighting, registration : str
        As for :func:`~napari_mems_kin.kinematics.registration.device_poses`.
    drawn : dict of str to array of int, optional
        Bodies drawn: their names and their tracks' particle ids.
    substrate_name : str, optional
        The drawn body that is the substrate (else ``substrate`` if drawn, else the least mobile).

    Returns
    -------
    BodyAnalysis
    """
    drawn = {name: np.asarray(members) for name, members in (drawn or {}).items()}
    if substrate_name is None and "substrate" in drawn:
        substrate_name = "substrate"
    table = table.copy()
    frame_index = np.asarray(frame_index)
    usable = (table["status"] == "converged").to_numpy() & (table["particle"] >= 0).to_numpy()
    fits = table.loc[usable]
    ids = np.unique(fits["particle"].to_numpy())
    positions = track_array(
        fits["frame"].to_numpy(), fits["particle"].to_numpy(), fits["x_nm"].to_numpy(), fits["y_nm"].to_numpy(),
        frame_index, ids,
    )  # fmt: skip
    variance = track_variances(fits, frame_index, ids)
    variance = np.where(np.isfinite(positions).all(axis=2), variance, np.nan)
    seen = np.isfinite(positions).all(axis=2).sum(axis=0)
    eligible = seen >= max(MIN_PRESENCE * len(frame_index), 1)
    joinable = seen >= MIN_TRACK_FRAMES
    fixed = np.full(len(ids), -1, np.int64)
    drawn_names = list(drawn)
    for label, name in enumerate(drawn_names):
        fixed[np.isin(ids, drawn[name]) & (fixed < 0)] = label
    segmentation = segment_bodies(positions, variance, eligible, joinable, fixed)
    labels = segmentation.labels
    # points their body's rigid fit rejects; tracks outside bodies of three by their jumps
    outlier, judged = unlink_body_outliers(positions, variance, labels, segmentation.scale)
    row = np.searchsorted(frame_index, fits["frame"].to_numpy())
    col = np.searchsorted(ids, fits["particle"].to_numpy())
    out = outlier[row, col]
    particle = fits["particle"].to_numpy().copy()
    loose = ~judged[col]
    if loose.any():
        particle[loose] = unlink_outliers(
            particle[loose], fits["frame"].to_numpy()[loose], fits["x_nm"].to_numpy()[loose],
            fits["y_nm"].to_numpy()[loose],
        )  # fmt: skip
    particle[out] = -1
    outliers_per_body = pd.Series(labels[col][particle < 0]).value_counts()
    table.loc[usable, "particle"] = particle
    body_of = pd.Series(labels, index=ids)

    bodies = [b for b in np.unique(labels) if b >= 0]
    analysis = BodyAnalysis(table, pd.DataFrame(columns=BODY_COLUMNS), scale=segmentation.scale)
    if not bodies:  # no track to decide on: the device's refusal says why
        table["role"], table["body"] = "unassigned", ""
        return analysis
    motion = {b: _camera_motion(positions[:, labels == b]) for b in bodies}
    given = {name: label for label, name in enumerate(drawn_names) if label in bodies}
    if substrate_name is not None:
        substrate = given[substrate_name]
    else:
        candidates = [b for b in bodies if b != given.get("device")]
        if len(candidates) == 1 and len(bodies) == 2:  # the device drawn: the other body
            substrate = candidates[0]
            analysis.notes.append("substrate: the one body besides the device drawn")
        else:
            substrate = _choose_substrate(
                candidates, motion, table, body_of, frame_index, frames_per_position, analysis
            )
    rows = []
    others = [b for b in bodies if b != substrate]
    poses_of, tests, motion_p, corrections = {}, {}, {}, {}
    for b in list(others):
        trial: list[str] = []
        try:
            poses, correction = device_poses(
                _tagged(table, body_of, b, substrate),
                frame_index,
                trial,
                reference_correction,
                weighting,
                registration=registration,
            )
        except InputError as error:  # a side body that cannot be posed (never beside the substrate): noted
            analysis.notes.append(f"a body of {int((labels == b).sum())} particle(s) is left out: {error.template}")
            others.remove(b)
            labels[labels == b] = -1
            continue
        poses_of[b], corrections[b] = poses, correction.mode
        tests[b] = step_test(poses, frames_per_position, relative=substrate is not None, alternatives=substrate is None)
        motion_p[b] = motion_test(poses, segmentation.scale) if substrate is not None else float("nan")
    level = ALPHA / max(len(others), 1) / 2  # two tests a body (steps, motion), Bonferroni
    moving = {
        b
        for b in others
        if (np.isfinite(tests[b].p_value) and tests[b].p_value < level)
        or (np.isfinite(motion_p[b]) and motion_p[b] < level)
    }
    travel = {b: (_net_travel(poses_of[b]) if substrate is not None else motion[b][1]) for b in others}
    ranked = sorted(
        others, key=lambda b: (b != given.get("device"), b not in moving, -travel[b], -int((labels == b).sum()))
    )
    first = ranked[0] if ranked else None  # the device, moving or not (--mode actuator)
    untested = {b for b in others if not np.isfinite(tests[b].p_value) and not np.isfinite(motion_p[b])}
    primary = first if first is not None and (first in moving or first == given.get("device")) else None
    if primary is None and first in untested:  # too short to test: a device, as before the tests
        primary = first
        analysis.notes.append(
            "too few frame pairs to test whether anything moves: analysed as a device; give {mode} stability "
            "if nothing was actuated"
        )
    names = {label: name for name, label in given.items()}
    taken = set(drawn_names)
    count = 2
    for b in ranked:
        if b in names:
            continue
        if b == first and "device" not in taken:
            names[b] = "device"
        else:
            while f"body{count}" in taken:
                count += 1
            names[b] = f"body{count}"
        taken.add(names[b])
    if substrate is not None and substrate not in names:
        names[substrate] = "substrate" if "substrate" not in taken else "substrate_auto"
    for b in ([substrate] if substrate is not None else []) + ranked:
        test = tests.get(b)
        role = "substrate" if b == substrate else "moving" if b in moving else "untested" if b in untested else "still"
        rows.append(
            {
                "body": names[b],
                "role": role,
                "particles": int((labels == b).sum()),
                "travel_nm": travel.get(b, motion[b][1]),
                "test": test.test if test else "",
                "p_value": test.p_value if test else np.nan,
                "minimum_detectable_step_nm": test.minimum_detectable_step_nm if test else np.nan,
                "motion_p_value": motion_p.get(b, np.nan),
                "outliers": int(outliers_per_body.get(b, 0)),
            }
        )
    analysis.bodies = pd.DataFrame(rows, columns=BODY_COLUMNS)
    analysis.poses = {names[b]: poses_of[b] for b in others}
    analysis.substrate = names.get(substrate) if substrate is not None else None
    analysis.primary = names[primary] if primary is not None else None
    analysis.device = names[first] if first is not None else None
    analysis.corrections = {names[b]: corrections[b] for b in others}
    body = table["particle"].map(body_of).fillna(-1).astype(int)
    table["body"] = body.map(lambda b: names.get(b, "")).astype(object)
    role = np.where(body == (first if first is not None else -2), "device", "unassigned")
    table["role"] = np.where(body == (substrate if substrate is not None else -2), "reference", role)
    table.loc[table["particle"] < 0, ["role", "body"]] = ["unassigned", ""]
    if primary is None:
        analysis.verdict = "stability"
        if substrate is None and frames_per_position > 1 and len(others) == 1:
            steady = _mean_step_test(poses_of[others[0]][["x_nm", "y_nm"]].to_numpy(float))
            if np.isfinite(steady.p_value) and steady.p_value < ALPHA:
                analysis.notes.append(
                    f"the tracks move steadily but not in steps of {frames_per_position} frames (mean displacement "
                    f"p = {steady.p_value:.2g}): a drift of the stage; if an actuator stepped at every frame, give "
                    "{frames_per_position} 1 and {mode} actuator"
                )
    elif substrate is None and frames_per_position == 1 and primary in moving:
        analysis.verdict = "ambiguous"
    analysis.table = table
    return analysis


def _choose_substrate(
    bodies: list, motion: dict, table: pd.DataFrame, body_of: pd.Series, frame_index, frames_per_position, analysis
) -> int | None:
    """The body that moves least in the camera frame (None with one body); where a second one
    moves less than :data:`SUBSTRATE_MARGIN` times as much, the one that does not step, if the
    frames per position tell; otherwise the least mobile all the same, with a note."""
    if len(bodies) < 2:
        return None
    ranked = sorted(bodies, key=lambda b: (motion[b][0], -int((body_of == b).sum())))
    least, second = ranked[0], ranked[1]
    if motion[second][0] >= SUBSTRATE_MARGIN * max(motion[least][0], 1e-12):
        analysis.notes.append(
            f"substrate: the body of {int((body_of == least).sum())} particle(s) that moves least in the camera "
            f"frame ({motion[least][0]:.3g} nm RMS, against {motion[second][0]:.3g} nm for the next)"
        )
        return least
    if frames_per_position > 1:
        p = {}
        for b in (least, second):
            poses, _ = device_poses(_tagged(table, body_of, b, None), frame_index, [], "auto", "inverse_variance")
            p[b] = step_test(poses, frames_per_position, relative=False).p_value
        still = [b for b in (least, second) if not (np.isfinite(p[b]) and p[b] < ALPHA)]
        if len(still) == 1:
            analysis.notes.append(
                f"substrate: of the two bodies that move about as much in the camera frame ({motion[least][0]:.3g} "
                f"and {motion[second][0]:.3g} nm RMS), the one that does not step (p = {p[still[0]]:.2g})"
            )
            return still[0]
    analysis.notes.append(
        f"the substrate is ambiguous: two bodies move about as much in the camera frame ({motion[least][0]:.3g} "
        f"and {motion[second][0]:.3g} nm RMS); the one moving less is taken; give {{substrate}} (a body drawn "
        "with {bodies}) or {reference_rois} to decide"
    )
    return least


def relative_poses(
    table: pd.DataFrame,
    frame_index: np.ndarray,
    pairs: tuple,
    weighting: str = "inverse_variance",
    registration: str = "tracks",
) -> pd.DataFrame:
    """Each pair's body B posed in body A's frame: A's motion, its rotation included, removed from
    B (``relative_poses.csv``).

    Parameters
    ----------
    table : DataFrame
        Localizations with their ``body`` (as :func:`analyze_bodies` names them).
    frame_index : ndarray, (T,) int
    pairs : tuple of (str, str)
        ``(A, B)`` body names.
    weighting, registration : str
        As for :func:`~napari_mems_kin.kinematics.registration.device_poses`.

    Returns
    -------
    DataFrame
        ``reference_body, body`` then the pose columns, one row a frame and pair; the pose SEs
        include A's registration.

    Raises
    ------
    InputError
        For a name that is no body of this run.
    """
    names = sorted(set(table["body"].dropna()) - {""})
    frames = []
    for a, b in pairs:
        for name in (a, b):
            if name not in names:
                known = ", ".join(names) or "none"
                raise InputError(
                    f"{{relative}} {a}:{b}: {name} is no body of this run (the bodies are {known}); "
                    "see bodies.csv, or name a body with {bodies}"
                )
        role = np.where(table["body"] == b, "device", np.where(table["body"] == a, "reference", "unassigned"))
        poses, _ = device_poses(table.assign(role=role), frame_index, [], "rigid", weighting, registration=registration)
        frames.append(poses.assign(reference_body=a, body=b)[["reference_body", "body", *POSE_COLUMNS]])
    return (
        pd.concat(frames, ignore_index=True)
        if frames
        else pd.DataFrame(columns=["reference_body", "body", *POSE_COLUMNS])
    )
