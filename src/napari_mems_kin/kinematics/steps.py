"""Steps and rests (section III-A): successive frames paired, and each pair labelled.

Successive frames form pairs; a pair is a ``step`` if the actuator was pulsed between them and a
``rest`` otherwise, from the frames per position and the phase. Steps give the step sizes and
their time series, the path travelled and the transients.

The frames per position is the user's statement of how the data were recorded and is trusted:
it is refused only when another count explains the pair distances decisively better, judged
against the noise of the rest pairs (never against the step sizes, which the paper reports from
66 nm down to 1.6 nm in one run). See :func:`check_frames_per_position` for the rules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import InputError

__all__ = [
    "STEP_COLUMNS",
    "PlaceTest",
    "check_frames_per_position",
    "classify_pairs",
    "find_phase",
    "nonnegative_definite",
    "path_length_nm",
    "place_mean_test",
    "position_of",
    "step_sizes",
    "steps_table",
    "transients",
    "travel_direction",
]

STEP_COLUMNS = [
    "interval",
    "frame_a",
    "frame_b",
    "kind",
    "dx_nm",
    "dy_nm",
    "distance_nm",
    "along_nm",
    "step_nm",
    "dtheta_urad",
]

#: Positions on each side of a pair whose mean poses give its local direction of travel.
DIRECTION_REACH = 8
#: ``sum (j - mean j)^2`` of a full window of :func:`travel_direction` about a step between
#: positions 0 and 1 (positions -REACH..-1 and 2..REACH+1): the slope's variance is the mean pose's
#: over it.
_WINDOW = np.concatenate([np.arange(-DIRECTION_REACH, 0), np.arange(2, DIRECTION_REACH + 2)]).astype(float)
DIRECTION_SJJ = float(np.sum((_WINDOW - _WINDOW.mean()) ** 2))

#: The place test's F takes the rest pairs less this many as degrees of freedom (J is estimated too:
#: calibrated by Monte Carlo to 1 % at 40 frames with white jitter, a random walk and drift).
PLACE_DOF_LOSS = 8
#: Counts tried as alternatives to the user's frames per position.
ALTERNATIVE_COUNTS = range(1, 9)
#: Finite rest (and step) pairs an alternative labelling needs before it can win.
MIN_PAIRS = 8
#: How many times stiller an alternative's rests must be (upper quartile against upper quartile).
STILLER = 3.0
#: A pair "does not move" when its distance is at most this many times the upper-quartile rest
#: distance of the labelling it is judged by.
STILL_FACTOR = 3.0
#: Share of the given count's steps that must not move, and how much more than the alternative's.
STILL_STEPS = 0.25
STILL_STEPS_EXCESS = 0.2
#: An alternative whose steps move may have rests at most this much less still than the given's.
AS_STILL = 1.5
#: One frame a position fits when the given count's rests (lower quartile) are above this fraction
#: of its median step and this many times the label-free noise.
REST_LIKE_STEP = 0.5
ABOVE_NOISE = 3.0


def classify_pairs(frames: np.ndarray, frames_per_position: int, phase: int) -> np.ndarray:
    """``True`` where the pair (frames[i], frames[i + 1]) straddles an actuator step.

    Frame ``f`` belongs to position ``floor((f - phase) / frames_per_position)``; frames before
    ``phase`` form a partial first position.
    """
    return np.diff(position_of(frames, frames_per_position, phase)) != 0


def position_of(frames: np.ndarray, frames_per_position: int, phase: int) -> np.ndarray:
    """The actuator position (same shape as ``frames``) each frame shows:
    ``floor((f - phase) / frames_per_position)``; frames before ``phase`` form position -1."""
    return np.floor_divide(np.asarray(frames) - phase, frames_per_position)


def _pair_distances(poses: pd.DataFrame) -> np.ndarray:
    """Distance between successive poses, nm (NaN where either pose is missing)."""
    xy = poses[["x_nm", "y_nm"]].to_numpy(dtype=float)
    return np.hypot(*np.diff(xy, axis=0).T)


#: A pose is an excursion when both its pairs are this many times the distance that skips it
#: and the median pair distance (the device went out and came back within a frame).
EXCURSION_SKIP_RATIO = 4.0
EXCURSION_MEDIAN_RATIO = 6.0


def _without_excursions(poses: pd.DataFrame) -> pd.DataFrame:
    """``poses`` with the excursions' ``x_nm, y_nm`` NaN: frames far from both neighbours, which
    are close to each other. A device that jumps out and back within a frame moved, but not by a
    step: its two pairs would pass for a step and a rest of any labelling, and mislead the
    judgement of the frames per position."""
    xy = poses[["x_nm", "y_nm"]].to_numpy(dtype=float)
    if len(xy) < 3:
        return poses
    link = np.hypot(*np.diff(xy, axis=0).T)
    skip = np.hypot(*(xy[2:] - xy[:-2]).T)
    median = np.nanmedian(link) if np.isfinite(link).any() else np.nan
    with np.errstate(invalid="ignore"):
        shortest = np.fmin(link[:-1], link[1:])
        excursion = (shortest > EXCURSION_SKIP_RATIO * skip) & (shortest > EXCURSION_MEDIAN_RATIO * median)
    if not excursion.any():
        return poses
    out = poses.copy()
    rows = np.flatnonzero(excursion) + 1
    out.iloc[rows, out.columns.get_indexer(["x_nm", "y_nm"])] = np.nan
    return out


def _quantile(values: np.ndarray, q: float, minimum: int = 1) -> float:
    """The ``q`` quantile of ``values`` (finite ones already), NaN with fewer than ``minimum``."""
    return float(np.quantile(values, q)) if len(values) >= max(minimum, 1) else np.nan


@dataclass(frozen=True)
class _Labelling:
    """Pair distances (nm) split into rests and steps by one frames-per-position and phase.

    ``rests`` and ``steps`` hold the finite distances only, so missing poses drop out.
    """

    count: int
    phase: int
    rests: np.ndarray
    steps: np.ndarray

    @classmethod
    def of(cls, distance: np.ndarray, frames: np.ndarray, count: int, phase: int) -> _Labelling:
        step = classify_pairs(frames, count, phase)
        finite = np.isfinite(distance)
        return cls(count, phase, distance[~step & finite], distance[step & finite])

    @property
    def step_upper(self) -> float:
        """Upper quartile of the step distances, nm (``-inf`` without steps: phases are ranked by it)."""
        return _quantile(self.steps, 0.75) if len(self.steps) else -np.inf

    def rest_upper(self, minimum: int = 1) -> float:
        """Upper quartile of the rest distances, nm: how far the moving quarter of the rests goes."""
        return _quantile(self.rests, 0.75, minimum)

    def still_share(self, threshold_nm: float) -> float:
        """Share of the steps that move no more than ``threshold_nm``."""
        return float(np.mean(self.steps <= threshold_nm)) if len(self.steps) else np.nan


def _best_phase(distance: np.ndarray, frames: np.ndarray, count: int) -> _Labelling:
    """The labelling of ``count`` frames a position whose rests move least.

    Each phase calls the pairs at one place in the position (first pair, second, ...) steps and
    the other places rests; the phase chosen puts the step at the place whose pairs move most, so
    that every place it calls rest moves less. How much a place moves is the upper quartile of its
    pair distances: a robust statistic, blind to odd poses in up to a quarter of the pairs and
    still sharp when transients bring up to three quarters of the steps down to the noise (a
    median is not, past half). Judging place by place keeps the choice sharp with many frames a
    position, where a phase one frame off turns only one rest in ``count - 1`` into a step.
    First phase on ties.
    """
    labellings = [_Labelling.of(distance, frames, count, phase) for phase in range(count)]
    return max(labellings, key=lambda labelling: labelling.step_upper)


def _noise_nm(poses: pd.DataFrame) -> float:
    """Label-free noise of a pair distance, nm: what a pair that did not move typically shows.

    The pair displacements' scatter across the direction of motion (their principal axis; the
    device steps along it, so steps and rests scatter alike across it), as a robust standard
    deviation per axis (1.4826 MAD) times ``sqrt(2 ln 2)``, the median distance of an isotropic
    Gaussian displacement with that deviation. NaN with fewer than 4 pairs. A path that curves
    much within the run inflates it, which only makes :func:`_one_frame_fits` more trusting.
    """
    xy = poses[["x_nm", "y_nm"]].to_numpy(dtype=float)
    d = np.diff(xy, axis=0)
    d = d[np.isfinite(d).all(axis=1)]
    if len(d) < 4:
        return np.nan
    along = np.linalg.svd(d, full_matrices=False)[2][0]
    across = d @ np.array([-along[1], along[0]])
    sd = 1.4826 * np.median(np.abs(across - np.median(across)))
    return float(sd * np.sqrt(2 * np.log(2)))


def _count_text(count: int) -> str:
    return f"{count} frame{'' if count == 1 else 's'} per position"


def _beats(alternative: _Labelling, given: _Labelling, name: str) -> str | None:
    """Why ``alternative`` (called ``name`` in the reason) explains the pair distances decisively
    better than ``given``, or None.

    Both rules judge against the alternative's rest noise (the upper quartile of its rest
    distances, which must come from at least :data:`MIN_PAIRS` pairs):

    1. its rests are :data:`STILLER` times stiller than the given labelling's (upper quartile
       against upper quartile: at least a quarter of the given 'rests' move beyond that);
    2. its rests are about as still (within :data:`AS_STILL`) but at least :data:`STILL_STEPS`
       of the given labelling's steps do not move beyond :data:`STILL_FACTOR` times its rest noise,
       :data:`STILL_STEPS_EXCESS` more than of its own steps (the given count is too small, e.g.
       2 on 4-frame data, or 1 on data that have rests).
    """
    noise = alternative.rest_upper(MIN_PAIRS)
    if not np.isfinite(noise) or len(alternative.steps) < MIN_PAIRS:
        return None
    given_rest = given.rest_upper(4)
    if np.isfinite(given_rest) and given_rest > STILLER * noise:
        ratio = given_rest / noise if noise > 0 else np.inf
        return (
            f"a quarter of the pairs it calls rests move {given_rest:.1f} nm or more, {ratio:.0f}x the "
            f"{noise:.1f} nm of the rests at {name}"
        )
    if np.isfinite(given_rest) and noise > AS_STILL * given_rest:
        return None
    if len(given.steps) < 4:
        return None
    threshold = STILL_FACTOR * noise
    given_still, alternative_still = given.still_share(threshold), alternative.still_share(threshold)
    if given_still >= STILL_STEPS and given_still - alternative_still >= STILL_STEPS_EXCESS:
        return (
            f"{given_still:.0%} of the pairs it calls steps move no more than {threshold:.1f} nm "
            f"({STILL_FACTOR:g}x the rest noise), against {alternative_still:.0%} at {name}"
        )
    return None


def _one_frame_fits(given: _Labelling, noise_nm: float) -> str | None:
    """Why one frame a position explains the data better than ``given``, or None.

    One frame a position has no rests to compare, so the given labelling is judged on its own:
    its 'rests' must move like its steps (even their lower quartile above :data:`REST_LIKE_STEP`
    of the median step distance, so that 'rests' half of which are steps do not count) and far
    above the label-free noise (:data:`ABOVE_NOISE` times :func:`_noise_nm`), so that a device
    that barely moves is never sent to one frame a position.
    """
    if given.count == 1 or len(given.rests) < 4 or len(given.steps) < 4 or not np.isfinite(noise_nm):
        return None
    rest, step = _quantile(given.rests, 0.25), float(np.median(given.steps))
    if rest > REST_LIKE_STEP * step and rest > ABOVE_NOISE * noise_nm:
        return (
            f"the pairs it calls rests move like its steps (three quarters of them {rest:.1f} nm or more, "
            f"against a median step of {step:.1f} nm; the noise is {noise_nm:.1f} nm)"
        )
    return None


@dataclass(frozen=True)
class PlaceTest:
    """The test of :func:`place_mean_test`: do the pairs at the step place move otherwise than
    those at the rest places?

    Attributes
    ----------
    p_value : float
        1 when it cannot be computed.
    difference_nm : ndarray, (2,)
        Mean displacement at the step place less that at the rest places, nm.
    covariance_nm2 : ndarray, (2, 2)
        Its covariance, nm^2 (NaN when it cannot be computed).
    dof : int
        Degrees of freedom of the covariance (pairs at the sparser place less one; 0: none).
    """

    p_value: float
    difference_nm: np.ndarray
    covariance_nm2: np.ndarray
    dof: int


def place_mean_test(pairs: np.ndarray, step: np.ndarray) -> PlaceTest:
    """Whether the pairs at the step place (``step``) and at the rest places have the same mean
    displacement vector.

    The statistic is the difference of the two means, D = sum c_t d_t (c = 1/n at a step place,
    -1/m at a rest place): a stage's drift and random walk, the same at every place, cancel. Its
    covariance is that of a stage that jitters and random-walks: a pair is ``d_t = w_t + j_t -
    j_(t-1)``, so its autocovariance is ``W + 2J`` at lag 0 and ``-J`` at lag 1 and nothing beyond,
    with the random walk's covariance W and the jitter's J read off the rest pairs' covariance
    about their mean (``W + 2J``: steps of varying size do not inflate it) and every pair's lag-1
    covariance about its place's mean (``-J``; a jitter enters two successive pairs with opposite
    signs, which an independent-pairs test misses). Two matrices, not a lag sum from the few pairs
    at a place: the test keeps its level in short runs (40 frames), and a jitter correlated over a
    few frames (a stage's vibration) has less power at the steps' frequency than the model gives
    it, which only makes the test conservative. T² = D' V^-1 D is taken as Hotelling's, an F with 2
    and k - 1 degrees of freedom, k half the rest pairs and one.

    Parameters
    ----------
    pairs : ndarray, (n, 2)
        Successive pose displacements, nm (NaN where a pose is missing).
    step : ndarray, (n,) bool
        The pairs at the step place.
    """
    from scipy.stats import f as f_distribution

    none = PlaceTest(1.0, np.full(2, np.nan), np.full((2, 2), np.nan), 0)
    ok = np.isfinite(pairs).all(axis=1)
    n, m = int((step & ok).sum()), int((~step & ok).sum())
    if n < 3 or m < 3:
        return none
    d = np.where(ok[:, None], pairs, 0.0)
    c = np.where(ok, np.where(step, 1.0 / n, -1.0 / m), 0.0)
    difference = c @ d
    means = np.where(step[:, None], d[step & ok].mean(axis=0), d[~step & ok].mean(axis=0))
    r = np.where(ok[:, None], d - means, 0.0)
    both = ok[1:] & ok[:-1]
    rest = ~step & ok  # under the null every place moves alike: the rests' spread, which steps of
    gamma0 = r[rest].T @ r[rest] / m  # varying size do not inflate (the lag-1 term is blind to them)
    lag1 = r[:-1][both].T @ r[1:][both] / max(int(both.sum()), 1)
    jitter = nonnegative_definite(-(lag1 + lag1.T) / 2)
    walk = nonnegative_definite(gamma0 - 2 * jitter)
    covariance = float(c @ c) * (walk + 2 * jitter) - 2 * float(c[:-1] @ c[1:]) * jitter
    try:
        t2 = float(difference @ np.linalg.solve(covariance, difference))
    except np.linalg.LinAlgError:
        return none
    dof = max(m - PLACE_DOF_LOSS, 0)  # W + 2J from the m rest pairs, J from every successive pair
    if not (np.isfinite(t2) and t2 >= 0) or dof < 3:
        return none
    p = float(f_distribution.sf(t2 * (dof - 1) / (2 * dof), 2, dof - 1))
    return PlaceTest(p, difference, covariance, dof)


def nonnegative_definite(matrix: np.ndarray) -> np.ndarray:
    """The symmetric matrix with its negative eigenvalues set to 0."""
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.clip(values, 0, None)) @ vectors.T


def find_phase(poses: pd.DataFrame, frames_per_position: int) -> int:
    """The phase whose rest pairs move least (see :func:`_best_phase`); 0 with one frame a position.

    Parameters
    ----------
    poses : DataFrame
        ``frame``, ``x_nm`` and ``y_nm`` (nm; NaN where the device was not found), one row a frame.
    frames_per_position : int
        Images taken at each actuator position, as recorded.

    Returns
    -------
    int
        The index of the first frame of the first whole position, 0 to ``frames_per_position - 1``.

    Raises
    ------
    InputError
        If the frames per position do not fit the data (see :func:`check_frames_per_position`).
    """
    if frames_per_position == 1:
        check_frames_per_position(poses, 1, 0)
        return 0
    best = _best_phase(_pair_distances(_without_excursions(poses)), poses["frame"].to_numpy(), frames_per_position)
    check_frames_per_position(poses, frames_per_position, best.phase)
    return best.phase


def check_frames_per_position(poses: pd.DataFrame, frames_per_position: int, phase: int) -> None:
    """Refuse a frames per position (or phase) only when another explains the data decisively better.

    The given count is judged at its best phase (see :func:`find_phase`) against every count of
    :data:`ALTERNATIVE_COUNTS` at its own best phase. Another count with rests wins when
    (see :func:`_beats`) its rests are 3x stiller than the given count's, at the upper quartile,
    or when they are as still but a quarter of the given count's steps do not move; one frame a
    position wins when the given count's rests move like its steps, far above the noise (see
    :func:`_one_frame_fits`). Of several winners the one with the stillest rests is named. The
    count passing (at the best phase, or at the given one), the given phase is refused when the
    best phase beats it by the same rules.
    Missing poses (NaN) drop out of every comparison; with too few pairs nothing is refused.

    Parameters
    ----------
    poses : DataFrame
        ``frame``, ``x_nm`` and ``y_nm`` (nm; NaN where the device was not found), one row a frame.
    frames_per_position : int
        Images taken at each actuator position, as the user states it.
    phase : int
        Index of the first frame of the first whole position.

    Raises
    ------
    InputError
        Naming the frames per position (or the phase) the data look like.
    """
    poses = _without_excursions(poses)
    distance = _pair_distances(poses)
    frames = poses["frame"].to_numpy()
    given = _best_phase(distance, frames, frames_per_position)
    stated = _Labelling.of(distance, frames, frames_per_position, phase)
    refusal = _count_refusal(distance, frames, given, poses)
    if refusal and phase != given.phase and _count_refusal(distance, frames, stated, poses) is None:
        refusal = None  # the count fits at the phase given: the phase is for the next check
    if refusal:
        count, reason = refusal
        raise InputError(
            f"{{frames_per_position}} {frames_per_position} does not match the data: {reason}; the data "
            f"look like {_count_text(count)}; give the number of images taken at each actuator position"
        )
    if phase != given.phase:
        reason = _beats(given, stated, f"{{phase}} {given.phase}")
        if reason:
            raise InputError(
                f"{{phase}} {phase} does not match the data: {reason}; the data look like "
                f"{{phase}} {given.phase} (or use {{phase}} auto)"
            )


def _count_refusal(
    distance: np.ndarray, frames: np.ndarray, given: _Labelling, poses: pd.DataFrame
) -> tuple[int, str] | None:
    """The count that explains the data decisively better than ``given``, and why; or None."""
    winners, reasons = [], {}
    for count in ALTERNATIVE_COUNTS:
        if count in (1, given.count):
            continue
        alternative = _best_phase(distance, frames, count)
        reasons[count] = _beats(alternative, given, _count_text(count))
        if reasons[count]:
            winners.append(alternative)
    if winners:  # the stillest rests; the smaller count on ties
        count = min(winners, key=lambda labelling: (labelling.rest_upper(), labelling.count)).count
        return count, reasons[count]
    reason = _one_frame_fits(given, _noise_nm(poses))
    return (1, reason) if reason else None


def travel_direction(
    position: np.ndarray,
    xy_nm: np.ndarray,
    position_a: np.ndarray,
    position_b: np.ndarray,
    reach: int = DIRECTION_REACH,
) -> np.ndarray:
    """The local direction of travel (n, 2), a unit vector, between positions ``position_a`` and
    ``position_b`` (n,): the least-squares slope of the mean pose on the position number over the
    positions within ``reach`` of them, the two positions themselves left out.

    Leaving them out keeps the direction's noise independent of the displacement projected on it
    (the frames of a pair belong to its two positions), so the projection's noise is symmetric
    and its mean unbiased; the direction's own error shortens a projection only by the cosine of
    that error (second order: 0.04 % at 1 nm steps with 0.9 nm of noise per axis). Where no
    slope is defined (fewer than two other positions with a pose, or a standstill) the direction
    of the mean displacement over the whole run is used, and (1, 0) if that is undefined too.

    Parameters
    ----------
    position : ndarray, (T,) int
        Each frame's position (:func:`position_of`).
    xy_nm : ndarray, (T, 2)
        Each frame's pose, nm (NaN where missing).
    position_a, position_b : ndarray, (n,) int
        The positions of each pair's two frames (equal for a rest).
    reach : int
        Positions on each side.
    """
    position = np.asarray(position, np.int64)
    xy_nm = np.asarray(xy_nm, np.float64)
    finite = np.isfinite(xy_nm).all(axis=1)
    out = np.tile([1.0, 0.0], (len(position_a), 1))
    if not finite.any():
        return out
    low = int(position.min())
    index = position[finite] - low
    n_positions = int(index.max()) + 1
    count = np.bincount(index, minlength=n_positions).astype(np.float64)
    total = np.column_stack([np.bincount(index, xy_nm[finite, k], n_positions) for k in range(2)])
    have = count > 0
    mean = np.where(have[:, None], total / np.where(have, count, 1.0)[:, None], 0.0)
    j = np.arange(n_positions, dtype=np.float64)
    w = have.astype(np.float64)
    # window sums of 1, j, j^2, m, j m by cumulative sums (index 0 is the empty prefix)
    columns = np.column_stack([w, w * j, w * j * j, mean * w[:, None], mean * (w * j)[:, None]])
    prefix = np.vstack([np.zeros(columns.shape[1]), np.cumsum(columns, axis=0)])
    a = np.asarray(position_a, np.int64) - low
    b = np.asarray(position_b, np.int64) - low
    first = np.clip(np.minimum(a, b) - reach, 0, n_positions)
    last = np.clip(np.maximum(a, b) + reach + 1, 0, n_positions)
    sums = prefix[last] - prefix[first]
    for own in (a, np.where(b != a, b, -1)):  # the pair's own positions left out
        inside = (own >= 0) & (own < n_positions)
        sums[inside] -= columns[own[inside]]
    n, sj, sjj = sums[:, 0], sums[:, 1], sums[:, 2]
    sm, sjm = sums[:, 3:5], sums[:, 5:7]
    with np.errstate(invalid="ignore", divide="ignore"):
        sxx = sjj - sj * sj / n
        slope = (sjm - sj[:, None] * sm / n[:, None]) / sxx[:, None]
        norm = np.hypot(slope[:, 0], slope[:, 1])
    defined = (n >= 2) & (sxx > 1e-9) & np.isfinite(norm) & (norm > 0)
    pairs = np.flatnonzero(finite[:-1] & finite[1:] & (np.diff(position) != 0))
    overall = (xy_nm[pairs + 1] - xy_nm[pairs]).sum(axis=0) if len(pairs) else np.zeros(2)
    overall_norm = float(np.hypot(*overall))
    fallback = overall / overall_norm if overall_norm > 0 else np.array([1.0, 0.0])
    out[:] = fallback
    out[defined] = slope[defined] / norm[defined, None]
    return out


def steps_table(poses: pd.DataFrame, frames_per_position: int, phase: int) -> pd.DataFrame:
    """One row per pair of successive frames (see :data:`STEP_COLUMNS`).

    ``distance_nm`` is the displacement's magnitude, ``hypot(dx, dy)``: never negative, so the
    noise adds to it (a 1.6 nm step under 0.9 nm of noise per axis reads 2.2 nm on average).
    ``step_nm``, the step size the statistics use, is the signed displacement along the local
    direction of travel (:func:`travel_direction`): linear in the noise, so its mean is unbiased
    at any step size, and a rest or a transient can read negative. ``along_nm`` projects each
    displacement on the mean direction of the steps (the whole run's).
    """
    frames = poses["frame"].to_numpy()
    xy = poses[["x_nm", "y_nm"]].to_numpy()
    theta = poses["theta_urad"].to_numpy()
    d = np.diff(xy, axis=0)
    step = classify_pairs(frames, frames_per_position, phase)
    mean_step = np.nanmean(d[step], axis=0) if step.any() else np.array([np.nan, np.nan])
    norm = np.hypot(*mean_step)
    direction = mean_step / norm if norm > 0 else np.array([1.0, 0.0])
    position = position_of(frames, frames_per_position, phase)
    local = travel_direction(position, xy, position[:-1], position[1:])
    return pd.DataFrame(
        {
            "interval": np.arange(len(d)),
            "frame_a": frames[:-1],
            "frame_b": frames[1:],
            "kind": np.where(step, "step", "rest"),
            "dx_nm": d[:, 0],
            "dy_nm": d[:, 1],
            "distance_nm": np.hypot(d[:, 0], d[:, 1]),
            "along_nm": d @ direction,
            "step_nm": np.einsum("ij,ij->i", d, local),
            "dtheta_urad": np.diff(theta),
        }
    )


def step_sizes(steps: pd.DataFrame, kind: str | None = "step") -> np.ndarray:
    """The step sizes of a steps table (nm, NaN kept): its ``step_nm`` (signed, unbiased), or its
    ``distance_nm`` for a table written before ``step_nm`` existed; the ``kind`` rows only (all
    rows for None)."""
    rows = steps if kind is None else steps[steps["kind"] == kind]
    column = "step_nm" if "step_nm" in steps.columns else "distance_nm"
    return rows[column].to_numpy(np.float64)


def path_length_nm(poses: pd.DataFrame, steps: pd.DataFrame) -> np.ndarray:
    """Distance travelled along the path up to each frame, nm (NaN where the pose is missing).

    Successive frames with a pose add their displacement along the local direction of travel
    (:func:`travel_direction`, so that noise does not lengthen the path as magnitudes would) when
    a step lies between them; a frame without a pose is bridged, so a missing frame does not
    drop its step from the path.
    """
    xy = poses[["x_nm", "y_nm"]].to_numpy()
    position = np.concatenate([[0], np.cumsum((steps["kind"] == "step").to_numpy())])
    valid = np.flatnonzero(np.isfinite(xy).all(axis=1))
    travelled = np.full(len(xy), np.nan)
    if not len(valid):
        return travelled
    moved = position[valid[1:]] != position[valid[:-1]]
    direction = travel_direction(position, xy, position[valid[:-1]], position[valid[1:]])
    hops = np.einsum("ij,ij->i", np.diff(xy[valid], axis=0), direction) * moved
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
