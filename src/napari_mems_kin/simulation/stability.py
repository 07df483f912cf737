"""A still bead sample on a drifting stage, simulated at the level of the localization table.

The image simulator (:func:`napari_mems_kin.simulation.simulator.simulate`) makes a still sample too: with
``step_mean_nm=0, step_sd_nm=0, curvature_rad_per_mm=0`` its constellation never moves and the
stage's ``jitter_nm``, ``drift_nm_per_frame`` and ``drift_random_walk_nm`` are all that move the
beads. Localizing its frames takes seconds per hundred frames, too slow for Monte Carlo over
hundreds of seeds; :func:`simulate_stability_table` skips the images and draws the fits directly:
each bead's localization is its true place plus the stage's shift plus Gaussian noise of that
bead's precision, which is what a converged, unbiased fit is to first order.

The stage moves every bead alike in frame ``t`` by ``s(t) = drift * t + W(t) + j(t)``: a linear
drift (nm/frame), a random walk ``W`` of ``random_walk_nm`` SD per frame (``W(0) = 0``) and a
white jitter ``j`` of ``jitter_nm`` SD per axis. The truth is ``s(t) - s(0)``, the stage relative
to frame 0, which is what a registration measures.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..errors import InputError
from ..localization.schema import EXTRA_COLUMNS, LOCALIZATION_COLUMNS

__all__ = ["TRUTH_STAGE_COLUMNS", "simulate_stability_table"]

#: Columns of the true stage trajectory.
TRUTH_STAGE_COLUMNS = ["frame", "x_nm", "y_nm"]

_ROI_HALF_PX = 3


def _bead_precisions(precision_nm, n_beads: int, rng: np.random.Generator) -> np.ndarray:
    """(n_beads,) nm: one value for all, or log-spaced over a (low, high) range in random order."""
    if np.ndim(precision_nm) == 0:
        low = high = float(precision_nm)
    else:
        if len(precision_nm) != 2:
            raise InputError("precision_nm is one value or a (low, high) pair, nm")
        low, high = (float(v) for v in precision_nm)
    if not (0 < low <= high and math.isfinite(high)):
        raise InputError(f"precision_nm = {precision_nm}: positive, finite, low <= high")
    values = np.geomspace(low, high, n_beads) if n_beads > 1 else np.array([low])
    return rng.permutation(values)


def _blinking(rng: np.random.Generator, n_frames: int, n_beads: int, blink: float, blink_off_frames: int) -> np.ndarray:
    """(n_frames, n_beads) bool, True where a bead is on: each frame a bead that is on goes off
    with probability ``blink`` and stays off for ``blink_off_frames`` frames."""
    on = np.ones((n_frames, n_beads), bool)
    if blink <= 0:
        return on
    starts = rng.random((n_frames, n_beads)) < blink
    for bead in range(n_beads):
        frame = 0
        while frame < n_frames:
            if starts[frame, bead]:
                on[frame : frame + blink_off_frames, bead] = False
                frame += blink_off_frames
            else:
                frame += 1
    return on


def simulate_stability_table(
    n_beads: int = 20,
    n_frames: int = 240,
    drift_nm_per_frame: tuple[float, float] = (0.0, 0.0),
    random_walk_nm: float = 0.0,
    jitter_nm: float = 0.0,
    precision_nm: float | tuple[float, float] = (1.0, 4.0),
    drop_fraction: float = 0.0,
    spurious_fraction: float = 0.0,
    blink: float = 0.0,
    blink_off_frames: int = 3,
    field_nm: tuple[float, float] = (20000.0, 20000.0),
    pixel_size_nm: float = 100.0,
    sigma_nm: float = 150.0,
    background_photons: float = 10.0,
    seed: int = 0,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Localizations of still beads on a drifting, jittering stage, without images.

    Parameters
    ----------
    n_beads : int
        Beads, placed uniformly at random in the field.
    n_frames : int
        Frames 0 .. n_frames - 1.
    drift_nm_per_frame : (float, float)
        Linear drift of the stage (dx, dy), nm/frame (y down, as the image).
    random_walk_nm : float
        SD of the stage's random-walk increment per frame and axis, nm.
    jitter_nm : float
        SD of the stage's white jitter per frame and axis, nm (real motion, in the truth).
    precision_nm : float or (float, float)
        Each bead's localization precision (SD per axis), nm: one value, or log-spaced over
        (low, high) so that the beads are unequal.
    drop_fraction : float
        Share of the bead detections removed at random (missed fits), 0 to 1.
    spurious_fraction : float
        Spurious detections added, as a share of the bead detections kept: uniform in the field
        and over the frames, ``bead = -1``.
    blink : float
        Per-frame probability that a bead that is on goes off (blinks), 0 to 1.
    blink_off_frames : int
        Frames a blinking bead stays off.
    field_nm : (float, float)
        Field (width, height), nm.
    pixel_size_nm, sigma_nm, background_photons : float
        The optics, for the table's pixel columns and photons (the PSF SD and background per
        pixel); a bead's ``photons`` are ``(sigma_nm / precision_nm)^2``, the shot-noise
        relation its precision would have.
    seed : int

    Returns
    -------
    table : DataFrame
        One row per detection, :data:`~napari_mems_kin.localization.schema.LOCALIZATION_COLUMNS` then
        ``EXTRA_COLUMNS``, then ``bead`` (the true bead id, -1 for a spurious point), sorted by
        frame; ``status`` "converged", ``x_se_nm = y_se_nm = precision_nm`` the bead's true
        precision, ``roi_*`` the integer box (end exclusive) of 7 x 7 px about the point.
    truth_stage : DataFrame
        ``frame, x_nm, y_nm``, (n_frames,) rows: the stage's shift relative to frame 0, nm.

    Raises
    ------
    InputError
        For parameters out of range.
    """
    if n_beads < 1 or n_frames < 1:
        raise InputError("n_beads and n_frames must be at least 1")
    if len(drift_nm_per_frame) != 2:
        raise InputError("drift_nm_per_frame is a pair (dx, dy), nm/frame")
    if random_walk_nm < 0 or jitter_nm < 0:
        raise InputError("random_walk_nm and jitter_nm are standard deviations: 0 or more")
    for name, value in (("drop_fraction", drop_fraction), ("spurious_fraction", spurious_fraction), ("blink", blink)):
        if not 0 <= value <= 1:
            raise InputError(f"{name} = {value}: a fraction, 0 to 1")
    if blink_off_frames < 1:
        raise InputError("blink_off_frames must be at least 1")
    rng = np.random.default_rng(seed)
    width, height = (float(v) for v in field_nm)
    beads_nm = rng.uniform((0.0, 0.0), (width, height), (n_beads, 2))
    precision = _bead_precisions(precision_nm, n_beads, rng)
    frame = np.arange(n_frames)
    walk = np.zeros((n_frames, 2))
    if random_walk_nm:
        walk[1:] = np.cumsum(rng.normal(0.0, random_walk_nm, (n_frames - 1, 2)), axis=0)
    jitter = rng.normal(0.0, jitter_nm, (n_frames, 2)) if jitter_nm else np.zeros((n_frames, 2))
    stage = frame[:, None] * np.asarray(drift_nm_per_frame, np.float64)[None, :] + walk + jitter
    stage -= stage[0]
    on = _blinking(rng, n_frames, n_beads, blink, blink_off_frames)
    on &= rng.random((n_frames, n_beads)) >= drop_fraction
    t, b = np.nonzero(on)
    xy = beads_nm[b] + stage[t] + rng.normal(0.0, 1.0, (len(t), 2)) * precision[b, None]
    bead = b.astype(np.int64)
    prec = precision[b]
    n_spurious = int(round(spurious_fraction * len(t)))
    if n_spurious:
        t = np.concatenate([t, rng.integers(0, n_frames, n_spurious)])
        xy = np.concatenate([xy, rng.uniform((0.0, 0.0), (width, height), (n_spurious, 2))])
        bead = np.concatenate([bead, np.full(n_spurious, -1, np.int64)])
        prec = np.concatenate([prec, rng.choice(precision, n_spurious)])
    order = np.lexsort((bead, t))
    t, xy, bead, prec = t[order], xy[order], bead[order], prec[order]
    x_px, y_px = xy[:, 0] / pixel_size_nm, xy[:, 1] / pixel_size_nm
    sigma_px = sigma_nm / pixel_size_nm
    photons = (sigma_nm / prec) ** 2
    x0 = np.rint(x_px).astype(np.int64) - _ROI_HALF_PX
    y0 = np.rint(y_px).astype(np.int64) - _ROI_HALF_PX
    side = 2 * _ROI_HALF_PX + 1
    table = pd.DataFrame(
        {
            "frame": t.astype(np.int64),
            "x_px": x_px,
            "y_px": y_px,
            "amplitude": photons / (2 * math.pi * sigma_px**2),
            "sigma_px": np.full(len(t), sigma_px),
            "offset": np.full(len(t), float(background_photons)),
            "ssr": np.full(len(t), float(side * side)),
            "rms": np.ones(len(t)),
            "iterations": np.full(len(t), 4, np.int64),
            "status": np.full(len(t), "converged", dtype=object),
            "x_nm": xy[:, 0],
            "y_nm": xy[:, 1],
            "photons": photons,
            "background_photons": np.full(len(t), float(background_photons)),
            "precision_nm": prec,
            "roi_x0": x0,
            "roi_y0": y0,
            "roi_x1": x0 + side,
            "roi_y1": y0 + side,
            "x_se_px": prec / pixel_size_nm,
            "y_se_px": prec / pixel_size_nm,
            "x_se_nm": prec,
            "y_se_nm": prec,
            "sigma_nm": np.full(len(t), float(sigma_nm)),
            "frame_background": np.full(len(t), float(background_photons)),
            "frame_threshold": np.full(len(t), 3.0 * math.sqrt(background_photons)),
            "area_px": np.full(len(t), side * side, np.int64),
            "noise_scale": np.full(len(t), 1.0),
            "flags": np.full(len(t), "", dtype=object),
            "bead": bead,
        }
    )
    table = table[LOCALIZATION_COLUMNS + EXTRA_COLUMNS + ["bead"]]
    truth = pd.DataFrame({"frame": frame, "x_nm": stage[:, 0], "y_nm": stage[:, 1]})
    return table, truth
