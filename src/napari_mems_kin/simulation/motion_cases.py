"""Ground-truth cases of what moves: localization tables of still stages, stepping, turning and
jumping devices, with the true rigid body of every point, without images.

Each case returns a :class:`MotionCase`: a localization table as
:func:`~napari_mems_kin.localization.localizer.localize` makes it (the columns of
:data:`~napari_mems_kin.localization.schema.LOCALIZATION_COLUMNS` then ``EXTRA_COLUMNS``, status
``converged``, one row per fit and a unique fit key: frame and ROI), plus the truth columns
``true_body`` (``"substrate"``, ``"device"``, ``"device2"``, ...; ``"none"`` for a spurious point),
``true_particle`` (-1 for a spurious point) and ``true_x_nm, true_y_nm`` (the noise-free place),
and the truth (:class:`BodyTruth` per body, the stage's shift, the excursion frames). The
Monte Carlo benchmark ``benchmarks/mc_decisions.py`` runs the analysis on them and scores its
calls: what it says moves, and which tracks it puts together.

The model, the same as :func:`~napari_mems_kin.simulation.stability.simulate_stability_table`'s
(a converged, unbiased fit is the true place plus Gaussian noise of the particle's precision):

- Bodies. Every particle belongs to one rigid body. The ``substrate`` (reference particles, or a
  whole still sample) never moves on the sample; a device body ``b`` at position ``k`` (frame
  ``t`` is at position ``k = t // frames_per_position``) is turned by ``angle_rad[k]`` about its
  centre ``c`` and moved by ``translation_nm[k]``, and in an excursion frame moved further by
  ``excursion_nm[t]``: a particle whose place at position 0 is ``p0`` is at
  ``c + translation_nm[k] + R(angle_rad[k]) (p0 - c) + excursion_nm[t]``.
- Stage. The stage (:class:`StageMotion`) shifts every particle alike in frame ``t`` by
  ``s(t) - s(0)``: linear drift, random walk, white jitter and an anisotropic, correlated (AR(1))
  jitter along an axis at any angle.
- Noise. Each particle has its own localization SE ``se`` (nm, the same on both axes,
  ``x_se_nm = y_se_nm = precision_nm = se``), and the noise added to each of its coordinates in
  each frame is Gaussian of exactly that SD.
- Missed fits and spurious points: a share ``drop_fraction`` of the particle fits is removed at
  random; spurious points (``spurious_fraction`` of the fits kept) are uniform in the field and
  over the frames; one whose fit key (frame and ROI) is taken is dropped.

Particles are placed at least :data:`MIN_SEPARATION_NM` apart (1 um, 10 px at 100 nm a pixel),
:data:`EDGE_NM` inside a field of 20 x 20 um; a device's particles lie in a disk of
``radius_nm`` about its centre, and the substrate's particles far enough outside every device's
swept disk that no device particle comes within 1 um of them.

This module imports only numpy, pandas and the localization schema, so that a benchmark may load
it by its file path next to another version of the package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from napari_mems_kin.localization.schema import EXTRA_COLUMNS, LOCALIZATION_COLUMNS

__all__ = [
    "EDGE_NM",
    "MIN_SEPARATION_NM",
    "TRUTH_COLUMNS",
    "BodyTruth",
    "MotionCase",
    "StageMotion",
    "actuator_case",
    "excursion_case",
    "pose_noise_ses",
    "rotating_device_case",
    "small_travel_case",
    "still_stage_case",
    "two_devices_case",
]

#: The truth columns after the localization table's.
TRUTH_COLUMNS = ["true_body", "true_particle", "true_x_nm", "true_y_nm"]
#: The least distance between two particles' places at position 0, nm.
MIN_SEPARATION_NM = 1000.0
#: The least distance of a particle's place at position 0 from the field's edge, nm.
EDGE_NM = 1000.0

_ROI_HALF_PX = 3
_SIGMA_NM = 150.0
_BACKGROUND_PHOTONS = 10.0


@dataclass(frozen=True)
class StageMotion:
    """The stage's motion, which moves every particle (substrate and devices) alike.

    In frame ``t`` the stage is at ``s(t) = drift_nm_per_frame * t + W(t) + j(t) + a(t)``, and
    the truth is ``s(t) - s(0)``:

    - ``drift_nm_per_frame`` : (float, float), a linear drift (dx, dy), nm/frame (y down);
    - ``W`` : a random walk of ``random_walk_nm`` SD per frame and axis, nm (``W(0) = 0``);
    - ``j`` : a white jitter of ``jitter_nm`` SD per frame and axis, nm;
    - ``a`` : an anisotropic, correlated jitter: along the unit vector at ``axis_rad`` (rad, from
      +x towards +y) and across it, two independent stationary AR(1) series
      ``a(t) = correlation * a(t - 1) + sqrt(1 - correlation^2) * sd * e(t)`` of SDs
      ``correlated_jitter_nm = (along, across)`` nm (e.g. 12.9 and 1.1 nm, a stage vibrating
      along one axis), ``e`` standard normal, ``a(0)`` drawn from the stationary law.
    """

    jitter_nm: float = 0.0
    drift_nm_per_frame: tuple[float, float] = (0.0, 0.0)
    random_walk_nm: float = 0.0
    correlated_jitter_nm: tuple[float, float] = (0.0, 0.0)
    correlation: float = 0.7
    axis_rad: float = 0.0

    def sample(self, n_frames: int, rng: np.random.Generator) -> np.ndarray:
        """The stage's shift relative to frame 0, (n_frames, 2) nm (x, y)."""
        if self.jitter_nm < 0 or self.random_walk_nm < 0 or min(self.correlated_jitter_nm) < 0:
            raise ValueError("jitter_nm, random_walk_nm and correlated_jitter_nm are standard deviations: 0 or more")
        if not -1 < self.correlation < 1:
            raise ValueError(f"correlation = {self.correlation}: an AR(1) coefficient, strictly between -1 and 1")
        frame = np.arange(n_frames, dtype=np.float64)
        stage = frame[:, None] * np.asarray(self.drift_nm_per_frame, np.float64)[None, :]
        if self.random_walk_nm:
            walk = np.zeros((n_frames, 2))
            walk[1:] = np.cumsum(rng.normal(0.0, self.random_walk_nm, (n_frames - 1, 2)), axis=0)
            stage = stage + walk
        if self.jitter_nm:
            stage = stage + rng.normal(0.0, self.jitter_nm, (n_frames, 2))
        if any(self.correlated_jitter_nm):
            sd = np.asarray(self.correlated_jitter_nm, np.float64)
            phi = float(self.correlation)
            shocks = rng.normal(0.0, 1.0, (n_frames, 2)) * sd
            series = np.empty((n_frames, 2))
            series[0] = shocks[0]
            scale = math.sqrt(1.0 - phi * phi)
            for t in range(1, n_frames):
                series[t] = phi * series[t - 1] + scale * shocks[t]
            along = np.array([math.cos(self.axis_rad), math.sin(self.axis_rad)])
            across = np.array([-along[1], along[0]])
            stage = stage + series[:, :1] * along + series[:, 1:] * across
        return stage - stage[0]


@dataclass
class BodyTruth:
    """One rigid body's truth.

    Attributes
    ----------
    name : str
        ``"substrate"``, ``"device"``, ``"device2"``, ...
    particles : ndarray, (n,) int
        Its particles' ``true_particle`` ids.
    se_nm : ndarray, (n,) float
        Its particles' localization SEs (per axis), nm.
    pose_noise_nm : float
        The SD per axis and frame of its translation estimated by the inverse-variance weighted
        mean of its particles, ``1 / sqrt(sum(1 / se_nm**2))``, nm (before stage motion).
    centroid_pose_noise_nm : float
        The same for the plain centroid, ``sqrt(sum(se_nm**2)) / n``, nm.
    moving : bool
        Whether it moves on the sample (steps, turns or excursions); the substrate never does.
    step_nm : float
        The nominal step, nm per position change (0 for a body that does not step).
    direction_rad : float
        The direction of its steps (from +x towards +y), rad.
    steps_nm : ndarray, (n_positions - 1,) float
        The true signed step at each position change along ``direction_rad``, nm.
    translation_nm : ndarray, (n_positions, 2) float
        Its centre's displacement at each position from position 0, nm.
    angle_rad : ndarray, (n_positions,) float
        Its turn at each position from position 0, rad (about ``center_nm``).
    total_rotation_rad : float
        ``angle_rad[-1]``.
    center_nm : (float, float)
        The point it turns about (at position 0), nm.
    """

    name: str
    particles: np.ndarray
    se_nm: np.ndarray
    pose_noise_nm: float
    centroid_pose_noise_nm: float
    moving: bool = False
    step_nm: float = 0.0
    direction_rad: float = 0.0
    steps_nm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    translation_nm: np.ndarray = field(default_factory=lambda: np.zeros((1, 2)))
    angle_rad: np.ndarray = field(default_factory=lambda: np.zeros(1))
    total_rotation_rad: float = 0.0
    center_nm: tuple[float, float] = (0.0, 0.0)


@dataclass
class MotionCase:
    """A simulated localization table and its truth.

    Attributes
    ----------
    table : DataFrame
        One row per fit, sorted by frame: ``LOCALIZATION_COLUMNS + EXTRA_COLUMNS`` then
        :data:`TRUTH_COLUMNS`.
    frame_index : ndarray, (T,) int
        The frames, ``0 .. T - 1``.
    pixel_size_nm : float
    frames_per_position : int
        Frames at each position (for a still stage only a label).
    truth : dict
        ``"bodies"``: {name: :class:`BodyTruth`} (the substrate first); ``"moving"``: tuple of the
        names of the bodies that move; ``"stage_nm"``: (T, 2) the stage's shift relative to frame 0,
        nm; ``"excursion_frames"``: (E,) int the frames of the device's excursions (empty when
        none); ``"excursion_nm"``: the excursion's length, nm (0 when none).
    """

    table: pd.DataFrame
    frame_index: np.ndarray
    pixel_size_nm: float
    frames_per_position: int
    truth: dict


def _log_uniform(low: float, high: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) values log-uniform on [low, high]."""
    if not (0 < low <= high and math.isfinite(high)):
        raise ValueError(f"se_nm = ({low}, {high}): positive, finite, low <= high")
    return np.exp(rng.uniform(math.log(low), math.log(high), n))


def pose_noise_ses(
    n: int, rng: np.random.Generator, se_nm: tuple[float, float] = (0.5, 3.0), pose_noise_nm: float | None = None
) -> np.ndarray:
    """Localization SEs (n,) nm of a body's particles, unequal.

    Each is drawn log-uniform on ``se_nm = (low, high)``; given ``pose_noise_nm``, all are then
    scaled by one factor so that the inverse-variance weighted mean of the body's particles has
    exactly that SD per axis, ``1 / sqrt(sum(1 / se**2)) = pose_noise_nm``: the SEs keep the drawn
    spread (their ratios) but not the range. (For 6 particles drawn on (0.5, 3) nm and a pose noise
    of 0.9 nm, the SEs are then about 1.2 to 7 nm.)
    """
    se = _log_uniform(float(se_nm[0]), float(se_nm[1]), n, rng)
    if pose_noise_nm is not None:
        if not pose_noise_nm > 0:
            raise ValueError(f"pose_noise_nm = {pose_noise_nm}: positive, nm")
        se = se * (pose_noise_nm * math.sqrt(float(np.sum(1.0 / se**2))))
    return se


def _place(
    rng: np.random.Generator,
    n: int,
    taken: np.ndarray,
    field_nm: tuple[float, float],
    center_nm: tuple[float, float] | None = None,
    radius_nm: float = 0.0,
    keep_out: tuple[tuple[tuple[float, float], float], ...] = (),
) -> np.ndarray:
    """(n, 2) nm places at least MIN_SEPARATION_NM from each other and from ``taken``, EDGE_NM
    inside the field, in the disk (``center_nm``, ``radius_nm``) if given, and outside every
    disk ``(centre, radius)`` of ``keep_out`` (rejection sampling)."""
    width, height = (float(v) for v in field_nm)
    points = [tuple(p) for p in np.asarray(taken, np.float64).reshape(-1, 2)]
    out = []
    for _ in range(n):
        for _attempt in range(20000):
            if center_nm is None:
                p = rng.uniform((EDGE_NM, EDGE_NM), (width - EDGE_NM, height - EDGE_NM))
            else:
                r = radius_nm * math.sqrt(rng.uniform())
                a = rng.uniform(0.0, 2 * math.pi)
                p = np.array([center_nm[0] + r * math.cos(a), center_nm[1] + r * math.sin(a)])
                if not (EDGE_NM <= p[0] <= width - EDGE_NM and EDGE_NM <= p[1] <= height - EDGE_NM):
                    continue
            if any(math.hypot(p[0] - c[0], p[1] - c[1]) < r_out for c, r_out in keep_out):
                continue
            if all(math.hypot(p[0] - q[0], p[1] - q[1]) >= MIN_SEPARATION_NM for q in points):
                points.append((float(p[0]), float(p[1])))
                out.append(points[-1])
                break
        else:
            raise ValueError(f"could not place {n} particles {MIN_SEPARATION_NM:g} nm apart: a larger field or region")
    return np.array(out, np.float64).reshape(-1, 2)


@dataclass
class _Body:
    """A body to simulate: its particles' places at position 0 and SEs, and its motion."""

    truth: BodyTruth
    places_nm: np.ndarray  # (n, 2)
    excursion_nm: np.ndarray | None = None  # (T, 2) or None


def _rotation(angle: np.ndarray) -> np.ndarray:
    """(..., 2, 2) rotation matrices."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _check_common(n_frames: int, frames_per_position: int, drop_fraction: float, spurious_fraction: float) -> None:
    if n_frames < 1 or frames_per_position < 1:
        raise ValueError("n_frames and frames_per_position must be at least 1")
    for name, value in (("drop_fraction", drop_fraction), ("spurious_fraction", spurious_fraction)):
        if not 0 <= value <= 1:
            raise ValueError(f"{name} = {value}: a fraction, 0 to 1")


def _build(
    bodies: list[_Body],
    n_frames: int,
    frames_per_position: int,
    stage: StageMotion | None,
    drop_fraction: float,
    spurious_fraction: float,
    field_nm: tuple[float, float],
    pixel_size_nm: float,
    rng: np.random.Generator,
    extra_truth: dict | None = None,
) -> MotionCase:
    """The table and truth of ``bodies`` moving as their truths say on ``stage``."""
    _check_common(n_frames, frames_per_position, drop_fraction, spurious_fraction)
    stage_nm = (stage or StageMotion()).sample(n_frames, rng)
    frame = np.arange(n_frames)
    position = frame // frames_per_position
    columns: dict[str, list] = {k: [] for k in ("t", "xy", "true", "se", "body", "particle")}
    for body in bodies:
        bt = body.truth
        k = np.minimum(position, len(bt.translation_nm) - 1)
        center = np.asarray(bt.center_nm, np.float64)
        turn = _rotation(np.asarray(bt.angle_rad, np.float64)[k])  # (T, 2, 2)
        relative = body.places_nm - center  # (n, 2)
        true = center + bt.translation_nm[k][:, None, :] + np.einsum("tij,nj->tni", turn, relative)
        if body.excursion_nm is not None:
            true = true + body.excursion_nm[:, None, :]
        true = true + stage_nm[:, None, :]  # (T, n, 2)
        kept = rng.random(true.shape[:2]) >= drop_fraction
        t, j = np.nonzero(kept)
        exact = true[t, j]
        columns["t"].append(t)
        columns["true"].append(exact)
        columns["xy"].append(exact + rng.normal(0.0, 1.0, exact.shape) * bt.se_nm[j, None])
        columns["se"].append(bt.se_nm[j])
        columns["body"].append(np.full(len(t), bt.name, dtype=object))
        columns["particle"].append(bt.particles[j])
    t = np.concatenate(columns["t"])
    xy = np.concatenate(columns["xy"])
    exact = np.concatenate(columns["true"])
    se = np.concatenate(columns["se"])
    body = np.concatenate(columns["body"])
    particle = np.concatenate(columns["particle"]).astype(np.int64)
    n_spurious = int(round(spurious_fraction * len(t)))
    if n_spurious:
        width, height = (float(v) for v in field_nm)
        all_se = np.concatenate([b.truth.se_nm for b in bodies])
        spot = rng.uniform((0.0, 0.0), (width, height), (n_spurious, 2))
        t = np.concatenate([t, rng.integers(0, n_frames, n_spurious)])
        xy = np.concatenate([xy, spot])
        exact = np.concatenate([exact, spot])
        se = np.concatenate([se, rng.choice(all_se, n_spurious)])
        body = np.concatenate([body, np.full(n_spurious, "none", dtype=object)])
        particle = np.concatenate([particle, np.full(n_spurious, -1, np.int64)])
    table = _table(t, xy, se, pixel_size_nm)
    table["true_body"] = body
    table["true_particle"] = particle
    table["true_x_nm"] = exact[:, 0]
    table["true_y_nm"] = exact[:, 1]
    # particles first within a frame, so that a spurious point whose fit key is taken is the one dropped
    table = table.iloc[np.lexsort((particle < 0, t))]
    table = table.drop_duplicates(["frame", "roi_x0", "roi_y0", "roi_x1", "roi_y1"]).reset_index(drop=True)
    names = [b.truth.name for b in bodies]
    truth = {
        "bodies": {b.truth.name: b.truth for b in bodies},
        "moving": tuple(n for n, b in zip(names, bodies) if b.truth.moving),
        "stage_nm": stage_nm,
        "excursion_frames": np.zeros(0, np.int64),
        "excursion_nm": 0.0,
    }
    truth.update(extra_truth or {})
    return MotionCase(table, frame, float(pixel_size_nm), int(frames_per_position), truth)


def _table(t: np.ndarray, xy: np.ndarray, se: np.ndarray, pixel_size_nm: float) -> pd.DataFrame:
    """The localization table's columns of fits at ``xy`` (nm) in frames ``t`` with SEs ``se`` (nm),
    as :func:`~napari_mems_kin.simulation.stability.simulate_stability_table` writes them."""
    n = len(t)
    x_px, y_px = xy[:, 0] / pixel_size_nm, xy[:, 1] / pixel_size_nm
    sigma_px = _SIGMA_NM / pixel_size_nm
    photons = (_SIGMA_NM / se) ** 2
    x0 = np.rint(x_px).astype(np.int64) - _ROI_HALF_PX
    y0 = np.rint(y_px).astype(np.int64) - _ROI_HALF_PX
    side = 2 * _ROI_HALF_PX + 1
    table = pd.DataFrame(
        {
            "frame": t.astype(np.int64),
            "x_px": x_px,
            "y_px": y_px,
            "amplitude": photons / (2 * math.pi * sigma_px**2),
            "sigma_px": np.full(n, sigma_px),
            "offset": np.full(n, _BACKGROUND_PHOTONS),
            "ssr": np.full(n, float(side * side)),
            "rms": np.ones(n),
            "iterations": np.full(n, 4, np.int64),
            "status": np.full(n, "converged", dtype=object),
            "x_nm": xy[:, 0],
            "y_nm": xy[:, 1],
            "photons": photons,
            "background_photons": np.full(n, _BACKGROUND_PHOTONS),
            "precision_nm": se,
            "roi_x0": x0,
            "roi_y0": y0,
            "roi_x1": x0 + side,
            "roi_y1": y0 + side,
            "x_se_px": se / pixel_size_nm,
            "y_se_px": se / pixel_size_nm,
            "x_se_nm": se,
            "y_se_nm": se,
            "sigma_nm": np.full(n, _SIGMA_NM),
            "frame_background": np.full(n, _BACKGROUND_PHOTONS),
            "frame_threshold": np.full(n, 3.0 * math.sqrt(_BACKGROUND_PHOTONS)),
            "area_px": np.full(n, side * side, np.int64),
            "noise_scale": np.full(n, 1.0),
            "flags": np.full(n, "", dtype=object),
        }
    )
    return table[LOCALIZATION_COLUMNS + EXTRA_COLUMNS]


def _body_truth(name: str, first_id: int, se: np.ndarray, **motion) -> BodyTruth:
    weighted = 1.0 / math.sqrt(float(np.sum(1.0 / se**2)))
    centroid = math.sqrt(float(np.sum(se**2))) / len(se)
    particles = np.arange(first_id, first_id + len(se), dtype=np.int64)
    return BodyTruth(name, particles, se, weighted, centroid, **motion)


def _stepping(
    n_positions: int, step_nm: float, step_sd_nm: float, direction_rad: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The signed steps (n_positions - 1,) nm and the translation (n_positions, 2) nm from position 0."""
    if n_positions < 1:
        raise ValueError("n_positions must be at least 1")
    if step_sd_nm < 0:
        raise ValueError("step_sd_nm is a standard deviation: 0 or more")
    steps = np.full(n_positions - 1, float(step_nm))
    if step_sd_nm:
        steps = steps + rng.normal(0.0, step_sd_nm, n_positions - 1)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    unit = np.array([math.cos(direction_rad), math.sin(direction_rad)])
    return steps, along[:, None] * unit[None, :]


def _substrate(
    n: int,
    rng: np.random.Generator,
    taken: np.ndarray,
    field_nm: tuple[float, float],
    se_nm: tuple[float, float],
    pose_noise_nm: float | None,
    keep_out: tuple = (),
    first_id: int = 0,
) -> _Body:
    places = _place(rng, n, taken, field_nm, keep_out=keep_out)
    se = pose_noise_ses(n, rng, se_nm, pose_noise_nm)
    centre = tuple(places.mean(axis=0)) if n else (0.0, 0.0)
    return _Body(_body_truth("substrate", first_id, se, center_nm=centre), places)


def still_stage_case(
    n_particles: int = 20,
    n_frames: int = 240,
    frames_per_position: int = 2,
    stage: StageMotion | None = None,
    se_nm: tuple[float, float] = (0.5, 3.0),
    drop_fraction: float = 0.0,
    spurious_fraction: float = 0.0,
    field_nm: tuple[float, float] = (20000.0, 20000.0),
    pixel_size_nm: float = 100.0,
    seed: int = 0,
) -> MotionCase:
    """Still particles on a moving stage: one rigid body, nothing actuated.

    Truth: every particle is on the ``substrate`` (``truth["moving"] == ()``), which only the stage
    moves (``truth["stage_nm"]``); nothing steps, turns or jumps, whatever the stage does.

    Parameters
    ----------
    n_particles : int
        Particles, uniform in the field, at least 1 um apart.
    n_frames : int
        Frames 0 .. n_frames - 1 (e.g. 40 to 1000).
    frames_per_position : int
        Only a label here (1 to 3): there are no positions.
    stage : StageMotion, optional
        The stage's motion (none: still).
    se_nm : (float, float)
        Each particle's localization SE (per axis) is drawn log-uniform on this range, nm, and
        the noise of its fits is Gaussian of exactly that SD.
    drop_fraction, spurious_fraction : float
        Share of the fits missed; spurious points as a share of the fits kept.
    field_nm : (float, float)
        The field (width, height), nm.
    pixel_size_nm : float
    seed : int

    Returns
    -------
    MotionCase
    """
    rng = np.random.default_rng(seed)
    body = _substrate(n_particles, rng, np.zeros((0, 2)), field_nm, se_nm, None)
    return _build(
        [body], n_frames, frames_per_position, stage, drop_fraction, spurious_fraction, field_nm, pixel_size_nm, rng
    )


def _device_center(field_nm: tuple[float, float], fraction: tuple[float, float] = (0.5, 0.5)) -> tuple[float, float]:
    return (float(field_nm[0]) * fraction[0], float(field_nm[1]) * fraction[1])


def _multi_device_case(
    devices: list[dict],
    n_reference: int,
    n_positions: int,
    frames_per_position: int,
    pose_noise_nm: float | None,
    se_nm: tuple[float, float],
    stage: StageMotion | None,
    drop_fraction: float,
    spurious_fraction: float,
    field_nm: tuple[float, float],
    pixel_size_nm: float,
    rng: np.random.Generator,
    n_frames: int | None = None,
    excursion: dict | None = None,
) -> MotionCase:
    """Devices (dicts of name, n, center_nm, radius_nm, step_nm, step_sd_nm, direction_rad,
    total_rotation_rad) and ``n_reference`` substrate particles outside their swept disks."""
    if n_positions < 1:
        raise ValueError("n_positions must be at least 1")
    n_frames = n_positions * frames_per_position if n_frames is None else n_frames
    bodies, taken, keep_out, next_id = [], np.zeros((0, 2)), [], 0
    for spec in devices:
        if spec["n"] < 1:
            raise ValueError(f"{spec['name']}: at least 1 particle")
        places = _place(rng, spec["n"], taken, field_nm, spec["center_nm"], spec["radius_nm"])
        taken = np.concatenate([taken, places])
        se = pose_noise_ses(spec["n"], rng, se_nm, pose_noise_nm)
        steps, translation = _stepping(n_positions, spec["step_nm"], spec["step_sd_nm"], spec["direction_rad"], rng)
        total = float(spec["total_rotation_rad"])
        angle = total * np.arange(n_positions) / max(n_positions - 1, 1)
        center = spec.get("rotation_center_nm") or tuple(places.mean(axis=0))
        excursion_nm = None
        if excursion is not None and spec["name"] == "device":
            excursion_nm = np.zeros((n_frames, 2))
            excursion_nm[excursion["frames"]] = excursion["vector_nm"]
        moving = bool(np.any(steps != 0) or total != 0 or excursion_nm is not None)
        truth = _body_truth(
            spec["name"],
            next_id,
            se,
            moving=moving,
            step_nm=float(spec["step_nm"]),
            direction_rad=float(spec["direction_rad"]),
            steps_nm=steps,
            translation_nm=translation,
            angle_rad=angle,
            total_rotation_rad=float(angle[-1]),
            center_nm=(float(center[0]), float(center[1])),
        )
        bodies.append(_Body(truth, places, excursion_nm))
        next_id += spec["n"]
        # the disk the body sweeps (its particles' reach about the centre, plus its travel), and 1 um
        reach = float(np.max(np.hypot(*(places - np.asarray(center)).T)))
        travel = float(np.max(np.hypot(*translation.T))) + (excursion["length_nm"] if excursion_nm is not None else 0)
        keep_out.append(((float(center[0]), float(center[1])), reach + travel + MIN_SEPARATION_NM))
    if n_reference:
        bodies.insert(0, _substrate(n_reference, rng, taken, field_nm, se_nm, pose_noise_nm, tuple(keep_out), next_id))
    extra = {}
    if excursion is not None:
        extra = {"excursion_frames": np.asarray(excursion["frames"], np.int64), "excursion_nm": excursion["length_nm"]}
    return _build(
        bodies,
        n_frames,
        frames_per_position,
        stage,
        drop_fraction,
        spurious_fraction,
        field_nm,
        pixel_size_nm,
        rng,
        extra,
    )


def actuator_case(
    step_nm: float = 1.6,
    n_positions: int = 40,
    frames_per_position: int = 2,
    n_device: int = 6,
    n_reference: int = 6,
    direction_rad: float = 0.0,
    step_sd_nm: float = 0.0,
    pose_noise_nm: float | None = 0.9,
    se_nm: tuple[float, float] = (0.5, 3.0),
    stage: StageMotion | None = None,
    radius_nm: float = 2000.0,
    drop_fraction: float = 0.0,
    spurious_fraction: float = 0.0,
    field_nm: tuple[float, float] = (20000.0, 20000.0),
    pixel_size_nm: float = 100.0,
    seed: int = 0,
) -> MotionCase:
    """A slow actuator: a device body stepping once per position, with references or not.

    Truth: the ``device`` (``n_device`` particles in a disk of ``radius_nm`` about the field's
    centre) is at position ``k = frame // frames_per_position`` moved by the sum of the first ``k``
    steps along ``direction_rad`` (``truth["bodies"]["device"].steps_nm``, each ``step_nm`` plus
    Gaussian noise of ``step_sd_nm``; ``translation_nm``), and never turns; it rests within a
    position. The ``substrate`` (``n_reference`` reference particles, none when 0) never moves.
    The stage moves both alike. ``truth["moving"] == ("device",)`` when ``step_nm != 0``.

    Parameters
    ----------
    step_nm : float
        The step at each position change, nm (e.g. 1, 1.6, 2, 3, 5).
    n_positions : int
        Positions; the run has ``n_positions * frames_per_position`` frames.
    frames_per_position : int
        Frames at each position.
    n_device, n_reference : int
        Particles of the device and of the substrate.
    direction_rad : float
        Direction of the steps (from +x towards +y), rad.
    step_sd_nm : float
        SD of the steps about ``step_nm``, nm.
    pose_noise_nm : float or None
        The SD per axis and frame of each body's translation from its particles' fits (the
        inverse-variance weighted mean), nm: the SEs of its particles are drawn log-uniform on
        ``se_nm`` and scaled by one factor to give exactly that (:func:`pose_noise_ses`); the
        references' the same way, so that the device's pose relative to them has about
        ``sqrt(2)`` times it. None: the SEs drawn on ``se_nm``, unscaled.
    se_nm : (float, float)
        The range the SEs are drawn on (their spread), nm.
    stage : StageMotion, optional
    radius_nm : float
        The device's particles lie within this distance of its centre, nm.
    drop_fraction, spurious_fraction : float
    field_nm : (float, float)
    pixel_size_nm : float
    seed : int

    Returns
    -------
    MotionCase
    """
    rng = np.random.default_rng(seed)
    device = dict(
        name="device",
        n=n_device,
        center_nm=_device_center(field_nm),
        radius_nm=radius_nm,
        step_nm=step_nm,
        step_sd_nm=step_sd_nm,
        direction_rad=direction_rad,
        total_rotation_rad=0.0,
    )
    return _multi_device_case(
        [device],
        n_reference,
        n_positions,
        frames_per_position,
        pose_noise_nm,
        se_nm,
        stage,
        drop_fraction,
        spurious_fraction,
        field_nm,
        pixel_size_nm,
        rng,
    )


def small_travel_case(
    step_nm: float = 3.0,
    n_positions: int = 40,
    frames_per_position: int = 2,
    n_device: int = 6,
    n_reference: int = 6,
    seed: int = 0,
    **options,
) -> MotionCase:
    """A device that travels little: 6 device and 6 reference particles, 3 nm steps for 40
    positions at 2 frames a position (117 nm in all): :func:`actuator_case` with these defaults
    (``options`` are its other parameters).

    Truth: as :func:`actuator_case`'s.
    """
    return actuator_case(step_nm, n_positions, frames_per_position, n_device, n_reference, seed=seed, **options)


def two_devices_case(
    step_nm: tuple[float, float] = (3.0, 2.0),
    direction_rad: tuple[float, float] = (0.0, math.pi / 2),
    n_device: tuple[int, int] = (5, 5),
    n_reference: int = 6,
    n_positions: int = 40,
    frames_per_position: int = 2,
    pose_noise_nm: float | None = 0.9,
    se_nm: tuple[float, float] = (0.5, 3.0),
    stage: StageMotion | None = None,
    radius_nm: float = 1800.0,
    drop_fraction: float = 0.0,
    spurious_fraction: float = 0.0,
    field_nm: tuple[float, float] = (20000.0, 20000.0),
    pixel_size_nm: float = 100.0,
    seed: int = 0,
) -> MotionCase:
    """Two devices stepping in different directions by different steps, and references.

    Truth: ``device`` (centred at 30 % of the field's width) and ``device2`` (at 70 %) step once
    per position by ``step_nm[i]`` along ``direction_rad[i]`` (as in :func:`actuator_case`, without
    step noise) and never turn; the ``substrate`` (``n_reference`` particles) never moves;
    ``truth["moving"] == ("device", "device2")``.

    Parameters
    ----------
    step_nm : (float, float)
        The two devices' steps, nm.
    direction_rad : (float, float)
        Their directions, rad.
    n_device : (int, int)
        Their particles.
    n_reference, n_positions, frames_per_position, pose_noise_nm, se_nm, stage
        As for :func:`actuator_case` (``pose_noise_nm`` holds for each body).
    drop_fraction, spurious_fraction, field_nm, pixel_size_nm, seed
        As for :func:`actuator_case`.
    radius_nm : float
        Each device's particles lie within this distance of its centre, nm.

    Returns
    -------
    MotionCase
    """
    rng = np.random.default_rng(seed)
    devices = [
        dict(
            name=name,
            n=n,
            center_nm=_device_center(field_nm, (fx, 0.5)),
            radius_nm=radius_nm,
            step_nm=s,
            step_sd_nm=0.0,
            direction_rad=d,
            total_rotation_rad=0.0,
        )
        for name, n, fx, s, d in zip(("device", "device2"), n_device, (0.3, 0.7), step_nm, direction_rad)
    ]
    return _multi_device_case(
        devices,
        n_reference,
        n_positions,
        frames_per_position,
        pose_noise_nm,
        se_nm,
        stage,
        drop_fraction,
        spurious_fraction,
        field_nm,
        pixel_size_nm,
        rng,
    )


def rotating_device_case(
    total_rotation_rad: float = 0.34,
    step_nm: float = 0.0,
    direction_rad: float = 0.0,
    n_device: int = 6,
    n_reference: int = 6,
    n_positions: int = 40,
    frames_per_position: int = 2,
    center_nm: tuple[float, float] | None = None,
    pose_noise_nm: float | None = 0.9,
    se_nm: tuple[float, float] = (0.5, 3.0),
    stage: StageMotion | None = None,
    radius_nm: float = 2000.0,
    drop_fraction: float = 0.0,
    spurious_fraction: float = 0.0,
    field_nm: tuple[float, float] = (20000.0, 20000.0),
    pixel_size_nm: float = 100.0,
    seed: int = 0,
) -> MotionCase:
    """A device turning about a point over the run (up to a full turn and more), optionally also
    stepping, and references.

    Truth: at position ``k`` the ``device`` is turned by ``total_rotation_rad * k / (n_positions -
    1)`` (``truth["bodies"]["device"].angle_rad``; the same turn at each position change, the last
    position at ``total_rotation_rad``) about ``center_nm`` (default: its particles' centroid at
    position 0), which itself moves by the steps (``translation_nm``, ``step_nm`` per position
    change along ``direction_rad``). The ``substrate`` never moves. With the default radius of
    2 um, a full turn over 40 positions moves a particle up to 0.32 um between positions.

    Parameters
    ----------
    total_rotation_rad : float
        The turn at the last position, rad (0.34; ``2 * pi`` a full turn).
    step_nm, direction_rad : float
        The steps of the centre, nm, and their direction, rad (0: it only turns).
    center_nm : (float, float), optional
        The point it turns about at position 0, nm.
    n_device, n_reference, n_positions, frames_per_position, pose_noise_nm, se_nm, stage, radius_nm
        As for :func:`actuator_case`.
    drop_fraction, spurious_fraction, field_nm, pixel_size_nm, seed
        As for :func:`actuator_case`.

    Returns
    -------
    MotionCase
    """
    rng = np.random.default_rng(seed)
    device = dict(
        name="device",
        n=n_device,
        center_nm=_device_center(field_nm),
        radius_nm=radius_nm,
        step_nm=step_nm,
        step_sd_nm=0.0,
        direction_rad=direction_rad,
        total_rotation_rad=total_rotation_rad,
        rotation_center_nm=center_nm,
    )
    return _multi_device_case(
        [device],
        n_reference,
        n_positions,
        frames_per_position,
        pose_noise_nm,
        se_nm,
        stage,
        drop_fraction,
        spurious_fraction,
        field_nm,
        pixel_size_nm,
        rng,
    )


def excursion_case(
    excursion_nm: float = 250.0,
    every_frames: int = 10,
    first_excursion_frame: int = 5,
    excursion_direction_rad: float = math.pi / 2,
    step_nm: float = 0.0,
    direction_rad: float = 0.0,
    n_device: int = 6,
    n_reference: int = 10,
    n_positions: int = 40,
    frames_per_position: int = 2,
    pose_noise_nm: float | None = 0.9,
    se_nm: tuple[float, float] = (0.5, 3.0),
    stage: StageMotion | None = None,
    radius_nm: float = 2000.0,
    drop_fraction: float = 0.0,
    spurious_fraction: float = 0.0,
    field_nm: tuple[float, float] = (20000.0, 20000.0),
    pixel_size_nm: float = 100.0,
    seed: int = 0,
) -> MotionCase:
    """A device that jumps out and back within one frame, every ``every_frames`` frames, and
    otherwise steps (``step_nm``) or rests (``step_nm = 0``), with references.

    Truth: in each frame of ``truth["excursion_frames"]`` (``first_excursion_frame``,
    ``first_excursion_frame + every_frames``, ...) the ``device`` is moved a further
    ``excursion_nm`` along ``excursion_direction_rad`` (``truth["excursion_nm"]``), and is back in
    the next frame; between them it steps as in :func:`actuator_case`. The ``substrate``
    (``n_reference`` particles) never moves. The device counts as moving
    (``truth["moving"] == ("device",)``) even when it does not step.

    Parameters
    ----------
    excursion_nm : float
        The jump, nm.
    every_frames, first_excursion_frame : int
        The excursion frames' period and first frame.
    excursion_direction_rad : float
        The jump's direction, rad.
    step_nm, direction_rad : float
        The steps between positions, nm, and their direction, rad.
    n_device, n_reference, n_positions, frames_per_position, pose_noise_nm, se_nm, stage, radius_nm
        As for :func:`actuator_case`.
    drop_fraction, spurious_fraction, field_nm, pixel_size_nm, seed
        As for :func:`actuator_case`.

    Returns
    -------
    MotionCase
    """
    if every_frames < 1 or first_excursion_frame < 0:
        raise ValueError("every_frames must be at least 1 and first_excursion_frame 0 or more")
    rng = np.random.default_rng(seed)
    n_frames = n_positions * frames_per_position
    frames = np.arange(first_excursion_frame, n_frames, every_frames)
    vector = excursion_nm * np.array([math.cos(excursion_direction_rad), math.sin(excursion_direction_rad)])
    excursion = {"frames": frames, "vector_nm": vector, "length_nm": abs(float(excursion_nm))}
    device = dict(
        name="device",
        n=n_device,
        center_nm=_device_center(field_nm),
        radius_nm=radius_nm,
        step_nm=step_nm,
        step_sd_nm=0.0,
        direction_rad=direction_rad,
        total_rotation_rad=0.0,
    )
    return _multi_device_case(
        [device],
        n_reference,
        n_positions,
        frames_per_position,
        pose_noise_nm,
        se_nm,
        stage,
        drop_fraction,
        spurious_fraction,
        field_nm,
        pixel_size_nm,
        rng,
        n_frames,
        excursion,
    )
