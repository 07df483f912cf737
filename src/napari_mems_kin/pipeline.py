"""The whole measurement, step by step: localize, link, roles, register, steps, uncertainties.

:func:`analyze_stack` runs Steps 1-3 on every frame and then :func:`analyze_localizations`,
which the GUI and the live mode call on their own fits; both take one checked
:class:`~napari_mems_kin.config.parameters.Parameters` and return a
:class:`~napari_mems_kin.results.result.Result`. :func:`analyze` is the public API's door: the
parameters as keywords, checked once into that object.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from .config.parameters import Parameters
from .config.spec import jsonable
from .errors import InputError, worded
from .io.tables import PICASSO, THUNDERSTORM, LocalizationTable
from .kinematics.bodies import BodyAnalysis, analyze_bodies, relative_poses
from .kinematics.focus import psf_width_series
from .kinematics.regions import check_regions_in_image, check_roi_frame, refuse_empty_device_region
from .kinematics.registration import device_poses
from .kinematics.steps import STEP_COLUMNS, check_frames_per_position, find_phase, steps_table
from .kinematics.tracks import in_region, link_tracks, region_positions, stage_roles
from .kinematics.uncertainties import calibration_uncertainties, summarize
from .localization.localizer import as_frames, at_pixel_size, frame_range, localize_stack
from .localization.schema import FIT_KEY_COLUMNS, RESULT_LOCALIZATION_COLUMNS
from .results.result import Result, build_summary, stack_sha256

if TYPE_CHECKING:
    from .calibration.correction import Calibration

__all__ = [
    "analysis_parameters",
    "analyze",
    "analyze_localization_table",
    "analyze_localizations",
    "analyze_stack",
    "analyze_table",
    "apply_exclusions",
    "calibrated_parameters",
    "prepare_localizations",
]

#: What the summary, the CLI and the GUI say when the camera's gain and offset are not given.
UNCALIBRATED = (
    "uncalibrated camera: the camera gain and offset are not both given, so photons and backgrounds "
    "are in ADU and the precision of eq. (1) is not reported (NaN); give both"
)

#: What an analysis without a pixel size is refused with.
PIXEL_SIZE_UNKNOWN = "the pixel size is unknown; give {pixel_size_nm} NM (the camera pixel pitch in the object plane)"


def analysis_parameters(pixel_size_nm: float | None, options: dict) -> Parameters:
    """The :class:`Parameters` of an ``analyze`` call, its pixel size required (or a
    ``calibration``, which gives it: :func:`calibrated_parameters`).

    Raises
    ------
    InputError
        For an unknown option, a value out of range, or no pixel size.
    """
    params = Parameters.from_mapping({**options, "pixel_size_nm": pixel_size_nm})
    params, _ = calibrated_parameters(params)
    if params.pixel_size_nm is None:
        raise InputError(PIXEL_SIZE_UNKNOWN)
    return params


#: How far a pixel size given beside a calibration (``--pixel-size``, the file's metadata) may be
#: from the calibration's: further, and the calibration is of other optics.
NOMINAL_TOLERANCE = 0.2


def calibrated_parameters(
    params: Parameters, calibration: Calibration | None = None
) -> tuple[Parameters, Calibration | None]:
    """``params`` with the pixel size and its uncertainty of its ``calibration`` file, and the
    calibration (read from the file unless given: one read per analysis, so that its numbers and
    its hash are one file's); None without one. Taking them again changes nothing.

    A pixel size given beside it (the objective's nominal, or the file's metadata) is a check: more
    than 20 % away, and the calibration is refused. The pixel size's uncertainty is the
    calibration's (the command line refuses ``--pixel-size-uncertainty`` beside it).

    Raises
    ------
    InputError
        The file is not a calibration, or disagrees with the pixel size given.
    """
    if params.calibration is None:
        return params, None
    if calibration is None:
        from .calibration.correction import read_calibration

        calibration = read_calibration(params.calibration)
    nominal = params.pixel_size_nm
    if nominal is not None and abs(calibration.pixel_size_nm / nominal - 1) > NOMINAL_TOLERANCE:
        raise InputError(
            f"{{calibration}} {calibration.path} gives {calibration.pixel_size_nm:.4g} nm a pixel, the pixel size "
            f"given (or the stack's metadata) {nominal:g} nm: the calibration is of other optics; give the one "
            "made with this objective and camera (or, if the metadata is wrong, {pixel_size_nm} near the "
            "calibration's)",
            "calibration",
        )
    resolved = dataclasses.replace(
        params,
        pixel_size_nm=calibration.pixel_size_nm,
        pixel_size_uncertainty_nm=calibration.pixel_size_uncertainty_nm,
    )
    return resolved, calibration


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
    params, calibration = calibrated_parameters(params)
    if hasattr(stack, "ndim"):  # the frames' shape, before any is read
        frames = as_frames(stack, params.channel)
        check_regions_in_image(params, tuple(frames.shape[1:]))
        if calibration is not None:
            from .calibration.correction import check_frame_shape

            check_frame_shape(calibration, tuple(frames.shape[1:]))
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
        frame_shape_px=tuple(as_frames(stack, params.channel).shape[1:]),
        calibration=calibration,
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


def _link(table: pd.DataFrame, params: Parameters, unlink: bool) -> pd.DataFrame:
    """``table`` with ``particle``: the track id of each converged fit, -1 if unlinked."""
    usable = (table["status"] == "converged").to_numpy()
    particle = np.full(len(table), -1, np.int64)
    particle[usable] = link_tracks(
        table["frame"].to_numpy()[usable],
        table["x_nm"].to_numpy()[usable],
        table["y_nm"].to_numpy()[usable],
        params.max_link_distance_nm,
        unlink=unlink,
    )
    table["particle"] = particle
    return table


def _drawn_bodies(table: pd.DataFrame, params: Parameters, notes: list[str]) -> dict[str, np.ndarray]:
    """The bodies drawn: ``device`` ({device_roi}), ``substrate`` ({reference_rois}) and the named
    ones ({bodies}), each the particle ids of the tracks whose position (on {roi_frame}, see
    :func:`~napari_mems_kin.kinematics.tracks.region_positions`) lies in it; a track in two goes
    to the first. Refuses a device region without a track, a {substrate} that names no body drawn
    (or the device), and a body drawn twice; a body drawn without a track is left out, noted in ``notes``."""
    usable = table[(table["particle"] >= 0) & (table["status"] == "converged")]
    named = [("device", [params.device_roi])] if params.device_roi is not None else []
    named += [("substrate", list(params.reference_rois))] if params.reference_rois else []
    for name, region in params.bodies:
        if name in {n for n, _ in named}:
            flag = "{device_roi}" if name == "device" else "{reference_rois}"
            raise InputError(
                f"{{bodies}} {name}=...: the {name} is drawn already ({flag}); draw it once, or name the body otherwise"
            )
        named.append((name, [region]))
    if params.substrate == "device":
        raise InputError(
            "{substrate} device: the device is the body measured, not the one it is measured against; name "
            "the substrate's body (drawn with {bodies} or {reference_rois})"
        )
    if params.substrate is not None and params.substrate not in {name for name, _ in named}:
        known = ", ".join(name for name, _ in named) or "none is drawn"
        raise InputError(
            f"{{substrate}} {params.substrate} names no body drawn ({known}); draw it with {{bodies}} "
            f"{params.substrate}=X0,Y0,X1,Y1, or give {{reference_rois}}"
        )
    if not named:
        return {}
    first = region_positions(usable[["particle", "frame", "x_px", "y_px"]], params.roi_frame)
    taken = np.zeros(len(first), bool)
    out = {}
    for name, regions in named:
        inside = np.zeros(len(first), bool)
        for region in regions:
            inside |= np.asarray(in_region(first["x_px"], first["y_px"], region))
        inside &= ~taken
        taken |= inside
        out[name] = first.index.to_numpy()[inside]
    if params.device_roi is not None and not len(out["device"]):
        refuse_empty_device_region(table.assign(role="unassigned"), params)
    if params.substrate is not None and not len(out[params.substrate]):
        raise InputError(
            f"{{substrate}} {params.substrate}: its region holds no particle track; draw it over the substrate's "
            "particles"
        )
    for name in [name for name, members in out.items() if not len(members)]:
        notes.append(f"the body {name} drawn holds no particle track and is left out; draw it over its particles")
    return {name: members for name, members in out.items() if len(members)}


def _link_and_find_bodies(
    table: pd.DataFrame, params: Parameters, frame_index: np.ndarray, messages: list[str]
) -> BodyAnalysis:
    """Tracks, their rigid bodies (those drawn, and the others found) and the decisions about them."""
    table = _link(table, params, unlink=False)
    drawn = _drawn_bodies(table, params, messages)
    return analyze_bodies(
        table,
        frame_index,
        params.frames_per_position,
        params.reference_correction,
        params.weighting,
        params.registration,
        drawn=drawn,
        substrate_name=params.substrate,
    )


def _body_steps(analysis: BodyAnalysis, params: Parameters, messages: list[str]) -> dict[str, tuple]:
    """Each non-substrate body's steps and phase (found as for the device); a body whose frames do
    not fit the frames per position gets none, with a note."""
    out = {}
    for name, poses in analysis.poses.items():
        try:
            out[name] = _label_steps(poses, params, [])
        except InputError:
            if name != analysis.primary:
                messages.append(f"body {name}: its frames do not fit {{frames_per_position}}; no steps are labelled")
    return out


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


#: What stability mode says when ``--mode auto`` chose it (then the bodies' tests, :func:`_tests_text`).
STABILITY_CHOSEN = (
    "stability mode: nothing moves as a device ({tests}), so the stage's drift, jitter and Allan deviation "
    "are reported (stage.csv) and no step or rest is labelled; give {{mode}} actuator to label steps and "
    "rests all the same"
)
#: What ``--mode auto`` refuses when a lone body moves steadily with one frame a position.
AMBIGUOUS = (
    "with one frame a position and no particle on the substrate, a steady drift of the stage and a steady "
    "actuator cannot be told apart, and the tracks move steadily ({tests}); give {{mode}} actuator or "
    "{{mode}} stability, or {{frames_per_position}} if more frames were taken at each position"
)


def _tests_text(bodies: pd.DataFrame) -> str:
    """The bodies' tests for a message: ``1 rigid body; device: place means p = 0.43, a step of 1.2 nm
    would be found with 95 % power``."""
    parts = []
    for row in bodies.itertuples():
        if row.role == "substrate":
            continue
        part = f"{row.body}: {row.test} p = {row.p_value:.2g}" if np.isfinite(row.p_value) else f"{row.body}: untested"
        if np.isfinite(row.minimum_detectable_step_nm):
            part += f", a step of {row.minimum_detectable_step_nm:.2g} nm would be found with 95 % power"
        parts.append(part)
    count = len(bodies)
    return f"{count} rigid bod{'y' if count == 1 else 'ies'}; " + "; ".join(parts)


#: Added to a refused step labelling when the tracks form one body: the sample may be still.
STABILITY_HINT = "; if nothing was actuated (a still sample, beads for stage stability), give {mode} stability"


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
        table,
        frame_index,
        messages,
        params.reference_correction,
        params.weighting,
        role="stage",
        registration=params.registration,
    )
    steps = pd.DataFrame({c: pd.Series(dtype=object if c == "kind" else float) for c in STEP_COLUMNS})
    steps["distance_scale_uncertainty_nm"] = pd.Series(dtype=float)
    for c in ("interval", "frame_a", "frame_b"):
        steps[c] = steps[c].astype(np.int64)
    return table, poses, correction, steps, stage_table(poses)


def _note_loose_tracks(table: pd.DataFrame, n_frames: int, messages: list[str]) -> None:
    """Note tracks present in most frames that got no role."""
    usable = (table["status"] == "converged") & (table["particle"] >= 0)
    if "body" in table.columns:  # a body of its own is measured in bodies.csv
        usable &= table["body"].fillna("").isin(["", "device", "substrate"])
    roles_seen = table.loc[usable].groupby("particle").agg(role=("role", "first"), frames=("frame", "nunique"))
    loose = int(((roles_seen["role"] == "unassigned") & (roles_seen["frames"] >= 0.5 * n_frames)).sum())
    if loose:
        messages.append(
            f"{loose} particle track(s) present in most frames move neither with the device nor with the "
            "substrate and are left out; give {device_roi} / {reference_rois} to decide"
        )


def prepare_localizations(
    table: pd.DataFrame,
    params: Parameters,
    calibration: Calibration | None,
    frame_shape_px: tuple[int, int] | None,
    messages: list[str],
    frame_index: np.ndarray | None = None,
) -> pd.DataFrame:
    """The fits as the analysis takes them: without earlier links and roles, at ``params``' pixel
    size, undistorted by the ``calibration`` (frames of another size refused) and with the
    ``excluded_fits`` marked (notes appended to ``messages``). A copy; ``params`` calibrated
    (:func:`calibrated_parameters`). With ``frame_index`` (the frames analysed), ``roi_frame``
    is checked to be among them first."""
    table = table.drop(columns=[c for c in ("particle", "role") if c in table.columns]).copy()
    table = at_pixel_size(table, params)  # fits made before the pixel size in use was set (the GUI)
    if calibration is not None:
        from .calibration.correction import apply_calibration, check_frame_shape

        if frame_shape_px is not None:
            check_frame_shape(calibration, frame_shape_px)
        table = apply_calibration(table, calibration)
    if frame_index is not None:
        check_roi_frame(params, frame_index)
    return apply_exclusions(table, params.excluded_fits, messages)


def analyze_localizations(
    table: pd.DataFrame,
    params: Parameters,
    frame_index: np.ndarray,
    source: str = "<table>",
    source_sha256: str = "",
    frame_shape_px: tuple[int, int] | None = None,
    calibration: Calibration | None = None,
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
    frame_shape_px : (int, int), optional
        ``(Y, X)`` of the frames: with a ``calibration``, frames of another size are refused.
    calibration : Calibration, optional
        ``params.calibration`` already read (:func:`calibrated_parameters`); read here if not given.

    Notes
    -----
    With a ``calibration`` (:func:`calibrated_parameters`), the localizations' ``x_nm, y_nm`` are
    its undistorted, scaled positions (``calibration.correction.apply_calibration``), the budget
    holds its terms, and ``summary["calibration"]`` records it.
    """
    params, calibration = calibrated_parameters(params, calibration)
    if params.pixel_size_nm is None:
        raise InputError(PIXEL_SIZE_UNKNOWN)
    messages: list[str] = []
    if not params.calibrated:
        messages.append(UNCALIBRATED)
    if table.empty:
        raise InputError("no particles were found in any frame; lower {k} or {min_area}, or check the stack")
    frame_index = np.asarray(frame_index)
    table = prepare_localizations(table, params, calibration, frame_shape_px, messages, frame_index)
    drawn = params.device_roi is not None or bool(params.reference_rois) or bool(params.bodies)
    bodies = _link_and_find_bodies(table, params, frame_index, messages)
    table = bodies.table
    messages.extend(bodies.notes)
    mode, stage = params.mode, None
    reason = f"given ({params.mode})"
    if mode == "auto":
        mode = "actuator"  # with regions drawn, a device is measured
        reason = "auto: regions are drawn, so the device drawn is measured"
        tests = _tests_text(bodies.bodies)
        if not drawn and bodies.verdict == "stability":
            mode = "stability"
            messages.append(STABILITY_CHOSEN.format(tests=tests))
            reason = f"auto: nothing moves as a device ({tests})"
        elif not drawn and bodies.verdict == "ambiguous":
            raise InputError(AMBIGUOUS.format(tests=tests))
        elif not drawn:
            reason = f"auto: a body moves ({tests})"
    if mode == "stability":
        table, poses, correction, steps, stage = _stage_result(table, params, frame_index, messages)
        phase = None
    else:
        if bodies.device is None and bodies.substrate is not None:
            raise InputError(
                f"every particle track is on the substrate ({bodies.substrate}): nothing is left to measure; draw "
                "the substrate's regions ({reference_rois}, {bodies}) around its own particles only"
            )
        poses, correction = device_poses(
            table,
            frame_index,
            messages,
            params.reference_correction,
            params.weighting,
            registration=params.registration,
        )
        try:
            steps, phase = _label_steps(poses, params, messages)
        except InputError as error:
            if drawn or len(bodies.bodies) != 1 or params.mode != "auto":
                raise
            raise InputError(f"{error.template}{STABILITY_HINT}", error.parameter) from None
        _note_loose_tracks(table, len(frame_index), messages)
    localizations = table[
        RESULT_LOCALIZATION_COLUMNS + [c for c in table.columns if c not in RESULT_LOCALIZATION_COLUMNS]
    ]
    steps_of = _body_steps(bodies, params, messages) if mode == "actuator" else {}
    summary = build_summary(
        localizations,
        poses,
        steps,
        params,
        phase,
        correction,
        source,
        source_sha256,
        messages,
        mode=mode,
        stage=stage,
        mode_reason=reason,
        calibration=calibration,
    )
    result = Result(localizations, poses, steps, summary, messages, params, stage=stage)
    result.psf_width = psf_width_series(localizations)
    _add_bodies(result, bodies, steps_of, calibration)
    if params.relative:
        result.relative_poses = relative_poses(
            table, frame_index, params.relative, params.weighting, params.registration
        )
    return result


#: The summary's keys that are not the device's measurement (provenance, parameters, notes, bodies).
_NOT_MEASURED = {
    "version", "input", "input_sha256", "mode", "parameters", "pixel_size_nm", "camera_calibrated",
    "reference_correction", "reference_rotation_chi2_ratio", "weighting", "messages", "bodies", "substrate",
    "device_body", "body_variance_scale", "input_format", "input_provenance", "calibration",
}  # fmt: skip


def _add_bodies(result: Result, analysis: BodyAnalysis, steps_of: dict[str, tuple], calibration=None) -> None:
    """``bodies.csv``, ``body_poses.csv``, ``body_steps.csv`` and ``summary["bodies"]``: each body's
    row of ``bodies.csv`` and, for a body with steps, its statistics and budget under the summary's
    own keys (:func:`~napari_mems_kin.kinematics.uncertainties.summarize` of its poses and steps)."""
    table = analysis.bodies.copy()
    params = result.parameters
    per_body = {}
    loc = result.localizations
    for row in table.to_dict("records"):
        name = row["body"]
        per_body[name] = {k: v for k, v in row.items() if k != "body"}
        if name not in steps_of:
            continue
        steps, phase = steps_of[name]
        if name == analysis.device and result.stage is None:  # the top-level body: its summary
            measured = {k: v for k, v in result.summary.items() if k not in _NOT_MEASURED}
        else:
            body = loc["body"].to_numpy()
            role = np.where(body == name, "device", np.where(body == analysis.substrate, "reference", "unassigned"))
            correction = analysis.corrections.get(name, "none")
            terms = None
            if calibration is not None:
                terms = calibration_uncertainties(calibration, analysis.poses[name], params.frames_per_position, phase)
            measured = summarize(loc.assign(role=role), analysis.poses[name], steps, params, phase, correction, terms)
        per_body[name].update(measured)
    result.bodies = table
    posed = [poses.assign(body=name)[["body", *poses.columns]] for name, poses in analysis.poses.items()]
    no_poses = result.poses.iloc[:0].assign(body=pd.Series(dtype=object))[["body", *result.poses.columns]]
    result.body_poses = pd.concat(posed, ignore_index=True) if posed else no_poses
    frames = [steps.assign(body=name)[["body", *steps.columns]] for name, (steps, _) in steps_of.items()]
    empty = result.steps.iloc[:0].assign(body=pd.Series(dtype=object))[["body", *result.steps.columns]]
    result.body_steps = pd.concat(frames, ignore_index=True) if frames else empty
    result.summary["bodies"] = jsonable(per_body)
    result.summary["substrate"] = analysis.substrate
    result.summary["device_body"] = analysis.device
    result.summary["body_variance_scale"] = analysis.scale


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
    if params.calibration is not None:
        raise InputError(
            "{calibration} applies to image stacks: a localization table's positions are its tool's, and the "
            "frames' size it was made on cannot be checked; analyze the stack itself with the calibration",
            "calibration",
        )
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
