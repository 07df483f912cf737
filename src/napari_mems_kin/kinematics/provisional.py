"""Provisional poses: the frames that arrived after an analysis, registered as it would register them.

Live mode (:mod:`napari_mems_kin.watch`) recomputes the whole analysis on all frames at each full
update, and that costs more as the frames grow. Between two full updates, the frames that arrived
since the last one get a provisional pose here, at a cost that does not grow with the run:

1. their fits are linked to the analysis's tracks as its linking would have continued them
   (:func:`~napari_mems_kin.kinematics.tracks.continue_tracks`, from each track's last position
   in the analysis, :func:`track_ends`: every track, so that a fit near a track of no role is
   not taken by a device's), and take their track's role (device, reference, stage);
2. the last :data:`WINDOW_FRAMES` analysed frames and the new ones are registered together by
   :func:`~napari_mems_kin.kinematics.registration.device_poses`, with the analysis's weighting,
   registration and reference correction (the one it chose under ``auto``);
3. that registration's model is the window's, so its poses differ from the analysis's by a
   near-constant offset (the models' reference frames); the offset is the mean difference over
   the window's analysed frames, and the new frames' poses are shifted by it.

The next full update replaces them. How far they are from it is measured in
``benchmarks/bench_watch.py`` (in units of the poses' standard errors) and tested in
``tests/faces/test_watch.py``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import InputError
from .registration import POSE_COLUMNS, device_poses
from .tracks import continue_tracks

__all__ = ["WINDOW_FRAMES", "provisional_poses", "track_ends"]

#: Analysed frames registered beside the new ones (the model's and the offset's frames): the
#: offset's noise is the poses' over about this many frames, far below one frame's.
WINDOW_FRAMES = 64

#: The pose columns shifted by the window's offset (the others are the frame's own).
_OFFSET_COLUMNS = ["x_nm", "y_nm", "theta_urad", "drift_x_nm", "drift_y_nm", "drift_theta_urad"]
#: The localization columns the registration reads.
_COLUMNS = ["frame", "particle", "role", "status", "x_nm", "y_nm", "x_se_nm", "y_se_nm", "precision_nm"]


def track_ends(localizations: pd.DataFrame) -> pd.DataFrame:
    """Each track's last position and its role: ``x_nm, y_nm, role`` indexed by ``particle``, of
    the linked, converged fits of an analysis's ``localizations`` (the tracks the linking would
    continue from)."""
    linked = localizations[
        (localizations["particle"].to_numpy() >= 0) & (localizations["status"] == "converged").to_numpy()
    ]
    columns = ["x_nm", "y_nm", "role"] if "role" in linked.columns else ["x_nm", "y_nm"]
    ends = linked.sort_values("frame", kind="stable").groupby("particle")[columns].last()
    return ends if "role" in ends.columns else ends.assign(role="unassigned")


def provisional_poses(
    localizations: pd.DataFrame,
    poses: pd.DataFrame,
    new_fits: pd.DataFrame,
    new_frames: np.ndarray,
    max_link_distance_nm: float,
    reference_correction: str,
    weighting: str,
    registration: str,
    role: str = "device",
    window_frames: int = WINDOW_FRAMES,
    ends: pd.DataFrame | None = None,
) -> pd.DataFrame | None:
    """The poses of ``new_frames``, registered against an analysis of the frames before them.

    Parameters
    ----------
    localizations : DataFrame
        The analysis's localizations, with their ``particle`` and ``role``.
    poses : DataFrame
        Its poses (:data:`~napari_mems_kin.kinematics.registration.POSE_COLUMNS`), one row per frame analysed.
    new_fits : DataFrame
        The fits of ``new_frames`` as the analysis takes its fits (at its pixel size, calibrated,
        exclusions marked): ``frame, status, x_nm, y_nm`` and the standard errors.
    new_frames : ndarray, (N,) int
        The frames to pose, all after the analysis's last.
    max_link_distance_nm : float
        The linking's reach (``max_link_distance_nm``).
    reference_correction : {"none", "translation", "rigid"}
        The correction the analysis used (its ``summary["reference_correction"]``).
    weighting, registration : str
        As the analysis's parameters.
    role : str
        The body posed: ``device``, or ``stage`` in stability mode.
    window_frames : int
        Analysed frames registered with the new ones.
    ends : DataFrame, optional
        :func:`track_ends` of ``localizations``, made once for many calls.

    Returns
    -------
    DataFrame or None
        ``POSE_COLUMNS``, one row per frame of ``new_frames`` (NaN where the body is not found);
        None where the window holds no pose to align to, or the registration finds no body.
    """
    new_frames = np.asarray(new_frames, np.int64)
    analysed = poses["frame"].to_numpy(np.int64)
    if not len(new_frames) or not len(analysed):
        return None
    window = analysed[-window_frames:]
    frames = localizations["frame"].to_numpy()
    kept = (
        (frames >= window[0])
        & (localizations["particle"].to_numpy() >= 0)
        & (localizations["status"] == "converged").to_numpy()
        & localizations["role"].isin([role, "reference"]).to_numpy()
    )
    before = localizations.loc[kept, [c for c in _COLUMNS if c in localizations.columns]]
    if before.empty:
        return None
    last = track_ends(localizations) if ends is None else ends
    converged = new_fits[(new_fits["status"] == "converged").to_numpy()]
    particle = continue_tracks(
        converged["frame"].to_numpy(),
        converged["x_nm"].to_numpy(),
        converged["y_nm"].to_numpy(),
        max_link_distance_nm,
        last[["x_nm", "y_nm"]].to_numpy(),
        last.index.to_numpy(),
    )
    joined = converged.assign(particle=particle)[particle >= 0]
    joined = joined.assign(role=last["role"].reindex(joined["particle"]).to_numpy())
    joined = joined[joined["role"].isin([role, "reference"]).to_numpy()]  # (a track of no role: left out)
    table = pd.concat([before, joined[[c for c in before.columns if c in joined.columns]]], ignore_index=True)
    frame_index = np.concatenate([window, new_frames])
    mode = "rigid" if reference_correction == "rigid" else "translation"
    try:
        registered, _ = device_poses(table, frame_index, [], mode, weighting, role=role, registration=registration)
    except InputError:
        return None
    overlap = registered.iloc[: len(window)].set_index("frame")[_OFFSET_COLUMNS]
    full = poses.set_index("frame").loc[window, _OFFSET_COLUMNS]
    offset = (full - overlap).mean()  # NaN rows (a frame without the body) drop out
    if not np.isfinite(offset[["x_nm", "y_nm"]]).all():
        return None
    new = registered.iloc[len(window) :].reset_index(drop=True)
    for column in _OFFSET_COLUMNS:
        if np.isfinite(offset[column]):
            new[column] = new[column] + offset[column]
    return new[POSE_COLUMNS]
