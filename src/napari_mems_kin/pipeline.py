"""The whole measurement, step by step: localize, link, roles, register, steps, uncertainties.

:func:`analyze_stack` runs Steps 1-3 on every frame and then :func:`analyze_localizations`,
which the GUI and the live mode call on their own fits; both take one checked
:class:`~napari_mems_kin.config.parameters.Parameters` and return a
:class:`~napari_mems_kin.results.result.Result`. :func:`analyze` is the public API's door: the
parameters as keywords, checked once into that object.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from .config.parameters import Parameters
from .errors import InputError, worded
from .io.tables import PICASSO, THUNDERSTORM, LocalizationTable
from .kinematics.regions import check_regions_in_image, check_roi_frame, refuse_empty_device_region
from .kinematics.registration import device_poses
from .kinematics.steps import STEP_COLUMNS, actuation_evidence, check_frames_per_position, find_phase, steps_table
from .kinematics.tracks import assign_roles, link_tracks, stage_roles
from .localization.localizer import as_frames, frame_range, localize_stack
from .localization.schema import FIT_KEY_COLUMNS, RESULT_LOCALIZATION_COLUMNS
from .results.result import Result, build_summary, stack_sha256

__all__ = [
    "analysis_parameters",
    "analyze",
    "analyze_localization_table",
    "analyze_localizations",
    "analyze_stack",
    "analyze_table",
    "apply_exclusions",
]

#: What the summary, the CLI and the GUI say when the camera's gain and offset are not given.
UNCALIBRATED = (
    "uncalibrated camera: the camera gain and offset are not both given, so photons and backgrounds "
    "are in ADU and the precision of eq. (1) is not reported (NaN); give both"
)

#: What an analysis without a pixel size is refused with.
PIXEL_SIZE_UNKNOWN = "the pixel size is unknown; give {pixel_size_nm} NM (the camera pixel pitch in the object plane)"


def analysis_parameters(pixel_size_nm: float | None, options: dict) -> Parameters:
    """The :class:`Parameters` of an ``analyze`` call, its pixel size required.

    Raises
    ------
    InputError
        For an unknown option, a value out of range, or no pixel size.
    """
    if pixel_size_nm is None:
        raise InputError(PIXEL_SIZE_UNKNOWN)
    return Parameters.from_mapping({**options, "pixel_size_nm": pixel_size_nm})


def analyze(
    stack: np.ndarray,
    pixel_size_nm: float | None = None,
    source: str | None = None,
    source_sha256: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    **options,
) -> Result:
    """The whole measurement on one stack.

    Parameters
    ----------
    stack : ndarray
        ``(T, Y, X)`` or RGB ``(T, Y, X, 3)``, any numeric dtype; read frame by frame.
    pixel_size_nm : float
        Pixel pitch in the object plane, nm (required).
    source, source_sha256 : str, optional
        The input's name and SHA-256 for the summary (the pixels' SHA-256 if not given).
    progress : callable(done, total), optional
        Called as frames are localized.
    **options
        Fields of :class:`~napari_mems_kin.config.parameters.Parameters`.

    Returns
    -------
    Result
    """
    return analyze_stack(stack, analysis_parameters(pixel_size_nm, options), source, source_sha256, progress)


def analyze_stack(
    stack: np.ndarray,
    params: Parameters,
    source: str | None = None,
    source_sha256: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Result:
    """The whole measurement on one stack, with checked parameters (their pixel size set).

    Parameters
    ----------
    stack : ndarray
        As for :func:`analyze`.
    params : Parameters
        Every parameter of the analysis (:func:`analysis_parameters`).
    source, source_sha256, progress
        As for :func:`analyze`.
    """
    if hasattr(stack, "ndim"):  # the frames' shape, before any is read
        frames = as_frames(stack, params.channel)
        check_regions_in_image(params, tuple(frames.shape[1:]))
        if params.roi_frame is not None:  # refused before any frame is fitted
            check_roi_frame(params, np.asarray(frame_range(frames.shape[0], params.frames)))
    table = localize_stack(stack, params, progress)
    n_stack_frames = as_frames(stack, params.channel).shape[0]
    frame_index = np.asarray(frame_range(n_stack_frames, params.frames))
    return analyze_localizations(
        table,
        params,
        frame_index,
        source=source if source is not None else "<array>",
        source_sha256=source_sha256 if source_sha256 is not None else stack_sha256(stack),
    )


def apply_exclusions(table: pd.DataFrame, excluded_fits: tuple, messages: list[str]) -> pd.DataFrame:
    """``table`` with the excluded fits' status set to ``excluded`` (kept, never dropped).

    A key that matches no fit is noted in ``messages``.
    """
    if not excluded_fits:
        return table
    keys = pd.MultiIndex.from_frame(table[FIT_KEY_COLUMNS].astype(np.int64))
    wanted = pd.MultiIndex.from_tuples(list(excluded_fits), names=FIT_KEY_COLUMNS)
    hit = keys.isin(wanted)
    table.loc[hit, "status"] = "excluded"
    unmatched = len(set(excluded_fits) - set(keys[hit]))
    if unmatched:
        messages.append(f"{unmatched} excluded fit(s) match no fit of this analysis (frame and ROI) and are ignored")
    return table


def _link_and_assign_roles(table: pd.DataFrame, params: Parameters, n_frames: int) -> pd.DataFrame:
    """``table`` with ``particle`` (track id, -1 if unlinked) and ``role`` columns."""
    usable = (table["status"] == "converged").to_numpy()
    particle = np.full(len(table), -1, np.int64)
    particle[usable] = link_tracks(
        table["frame"].to_numpy()[usable],
        table["x_nm"].to_numpy()[usable],
        table["y_nm"].to_numpy()[usable],
        params.max_link_distance_nm,
    )
    table["particle"] = particle
    roles = assign_roles(
        table.loc[usable, ["particle", "frame", "x_px", "y_px"]],
        n_frames,
        params.pixel_size_nm,
        params.device_roi,
        params.reference_rois,
        roi_frame=params.roi_frame,
    )
    table["role"] = table["particle"].map(roles).astype(object).fillna("unassigned")
    refuse_empty_device_region(table, params)
    return table


def _label_steps(poses: pd.DataFrame, params: Parameters, messages: list[str]) -> tuple[pd.DataFrame, int]:
    """The steps table and the phase used (found when ``params.phase`` is ``auto``)."""
    if params.phase == "auto":
        phase = find_phase(poses, params.frames_per_position)
    else:
        phase = int(params.phase)
        check_frames_per_position(poses, params.frames_per_position, phase)
    steps = steps_table(poses, params.frames_per_position, phase)[STEP_COLUMNS]
    scale = params.pixel_size_uncertainty_nm / params.pixel_size_nm
    steps["distance_scale_uncertainty_nm"] = steps["distance_nm"] * scale  # the pitch's share, per pair
    if not (steps["kind"] == "rest").any():
        messages.append(
            f"no rest pairs ({params.frames_per_position} frame(s) per position): the measured "
            "uncertainties need 2 or more images at each position and are left empty"
        )
    if not (steps["kind"] == "step").any():
        messages.append("no steps between the frames analysed: step statistics are left empty")
    return steps, phase


#: What stability mode says when ``--mode auto`` chose it.
STABILITY_CHOSEN = (
    "stability mode: nothing moves as a device (the tracks form one rigid body and its frame pairs show "
    "no actuator steps), so the stage's drift, jitter and Allan deviation are reported (stage.csv) and "
    "no step or rest is labelled; give {mode} actuator to label steps and rests all the same"
)
#: Added to a refused step labelling when the tracks form one body: the sample may be still.
STABILITY_HINT = "; if nothing was actuated (a still sample, beads for stage stability), give {mode} stability"


def _single_body(table: pd.DataFrame, params: Parameters) -> bool:
    """Whether ``--mode auto`` may choose stability: no region drawn, no reference found (every
    track with a role moves with one body), and a device found."""
    roles = table["role"]
    return (
        params.device_roi is None
        and not params.reference_rois
        and not (roles == "reference").any()
        and (roles == "device").any()
    )


def _stage_result(table: pd.DataFrame, params: Parameters, frame_index: np.ndarray, messages: list[str]):
    """Stability mode: the table with ``stage`` roles, the stage's poses, no steps, the stage table."""
    from .kinematics.stability import stage_table

    usable = (table["status"] == "converged").to_numpy() & (table["particle"] >= 0).to_numpy()
    regions = ([params.device_roi] if params.device_roi is not None else []) + list(params.reference_rois)
    roles = stage_roles(
        table.loc[usable, ["particle", "frame", "x_px", "y_px"]],
        len(frame_index),
        params.pixel_size_nm,
        regions,
        roi_frame=params.roi_frame,
    )
    table["role"] = table["particle"].map(roles).astype(object).fillna("unassigned")
    if not (table["role"] == "stage").any():
        seen = table.loc[usable].groupby("particle")["frame"].nunique()
        longest = int(seen.max()) if len(seen) else 0
        where = (
            "in the regions drawn" if regions else f"(the longest is found in {longest} of {len(frame_index)} frames)"
        )
        raise InputError(
            f"stability mode: no particle track lasts long enough to register the stage {where}; half "
            "of the frames are needed: restrict {frames}, or find more beads (an image: lower {k})"
        )
    poses, correction = device_poses(
        table, frame_index, messages, params.reference_correction, params.weighting, role="stage"
    )
    steps = pd.DataFrame({c: pd.Series(dtype=object if c == "kind" else float) for c in STEP_COLUMNS})
    steps["distance_scale_uncertainty_nm"] = pd.Series(dtype=float)
    for c in ("interval", "frame_a", "frame_b"):
        steps[c] = steps[c].astype(np.int64)
    return table, poses, correction, steps, stage_table(poses)


def _note_loose_tracks(table: pd.DataFrame, n_frames: int, messages: list[str]) -> None:
    """Note tracks present in most frames that got no role."""
    usable = table["status"] == "converged"
    roles_seen = table.loc[usable].groupby("particle").agg(role=("role", "first"), frames=("frame", "nunique"))
    loose = int(((roles_seen["role"] == "unassigned") & (roles_seen["frames"] >= 0.5 * n_frames)).sum())
    if loose:
        messages.append(
            f"{loose} particle track(s) present in most frames move neither with the device nor with the "
            "substrate and are left out; give {device_roi} / {reference_rois} to decide"
        )


def analyze_localizations(
    table: pd.DataFrame, params: Parameters, frame_index: np.ndarray, source: str = "<table>", source_sha256: str = ""
) -> Result:
    """Everything after localization: exclusions, links, roles, poses, steps, uncertainties, summary.

    Parameters
    ----------
    table : DataFrame
        A localization table as :func:`~napari_mems_kin.localization.localizer.localize` returns it.
    params : Parameters
        Every parameter of the analysis, its pixel size set (all are recorded in the summary;
        ``excluded_fits`` are marked ``excluded`` and left out).
    frame_index : ndarray, (T,) int
        The frames analysed (frames without fits keep a NaN pose).
    source, source_sha256 : str
        The input's name and SHA-256 for the summary.
    """
    if params.pixel_size_nm is None:
        raise InputError(PIXEL_SIZE_UNKNOWN)
    messages: list[str] = []
    if not params.calibrated:
        messages.append(UNCALIBRATED)
    if table.empty:
        raise InputError("no particles were found in any frame; lower {k} or {min_area}, or check the stack")
    table = table.drop(columns=[c for c in ("particle", "role") if c in table.columns]).copy()
    frame_index = np.asarray(frame_index)
    check_roi_frame(params, frame_index)
    table = apply_exclusions(table, params.excluded_fits, messages)
    table = _link_and_assign_roles(table, params, len(frame_index))
    mode, stage, single = params.mode, None, _single_body(table, params)
    poses = correction = None
    if mode == "auto":
        mode = "actuator"
        if single:
            trial: list[str] = []  # the device's notes, kept only if it stays a device
            poses, correction = device_poses(table, frame_index, trial, params.reference_correction, params.weighting)
            if actuation_evidence(poses, params.frames_per_position) is None:
                mode = "stability"
                messages.append(STABILITY_CHOSEN)
            else:
                messages.extend(trial)
    if mode == "stability":
        table, poses, correction, steps, stage = _stage_result(table, params, frame_index, messages)
        phase = None
    else:
        if poses is None:
            poses, correction = device_poses(
                table, frame_index, messages, params.reference_correction, params.weighting
            )
        try:
            steps, phase = _label_steps(poses, params, messages)
        except InputError as error:
            if not single or params.mode != "auto":
                raise
            raise InputError(f"{error.template}{STABILITY_HINT}", error.parameter) from None
        _note_loose_tracks(table, len(frame_index), messages)
    localizations = table[
        RESULT_LOCALIZATION_COLUMNS + [c for c in table.columns if c not in RESULT_LOCALIZATION_COLUMNS]
    ]
    summary = build_summary(
        localizations, poses, steps, params, phase, correction, source, source_sha256, messages, mode=mode, stage=stage
    )
    return Result(localizations, poses, steps, summary, messages, params, stage=stage)


def analyze_table(loc_table: LocalizationTable, **options) -> Result:
    """The analysis after localization on a table read from another tool (ThunderSTORM, Picasso).

    Parameters
    ----------
    loc_table : LocalizationTable
        As :func:`~napari_mems_kin.io.tables.read_localization_table` reads it.
    **options
        Fields of :class:`~napari_mems_kin.config.parameters.Parameters` (``pixel_size_nm`` excepted:
        it is the table's); ``frames=(first, last)`` analyses those frames only, as for a stack.
        The calibration, detection and fit options are recorded but have nothing to act on.

    Returns
    -------
    Result
    """
    options.pop("pixel_size_nm", None)
    return analyze_localization_table(loc_table, analysis_parameters(loc_table.pixel_size_nm, options))


def analyze_localization_table(loc_table: LocalizationTable, params: Parameters) -> Result:
    """:func:`analyze_localizations` of a table read from another tool, with checked parameters
    (their pixel size the table's), and ``summary["input_format"]``, ``summary["input_provenance"]``.

    The uncalibrated-camera note becomes one that says the tool's photons are its own.
    """
    table, frame_index = loc_table.table, loc_table.frame_index
    if params.frames is not None:  # frames FIRST:LAST: those frames only, as for a stack
        frame_index = np.asarray(frame_range(loc_table.n_frames, tuple(params.frames)), dtype=np.int64)
        table = table[table["frame"].isin(frame_index)].reset_index(drop=True)
    result = analyze_localizations(
        table, params, frame_index, source=str(loc_table.path), source_sha256=loc_table.sha256
    )
    for i, message in enumerate(result.messages):
        if message == UNCALIBRATED:
            tool = {THUNDERSTORM: "ThunderSTORM", PICASSO: "Picasso"}.get(loc_table.format, loc_table.format)
            result.messages[i] = (
                f"camera calibration: photons, backgrounds and uncertainties are {tool}'s own, as "
                "its camera was set up (no pixels are converted here)"
            )
            result.summary["messages"][i] = worded(result.messages[i])
    result.summary["input_format"] = loc_table.format
    result.summary["input_provenance"] = loc_table.provenance
    return result
