"""The whole measurement: localize, link, pick constellations, register, steps, uncertainties.

``analyze(stack, pixel_size_nm, **options)`` returns a :class:`Result` holding the tables and
the summary of the contract; ``Result.save(folder)`` writes ``localizations.csv``,
``poses.csv``, ``steps.csv``, ``summary.json`` and the figures.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from .analysis import STEP_COLUMNS, check_frames_per_position, find_phase, steps_table, summarize
from .detect import DetectionParameters
from .errors import InputError
from .io import atomic_write_text
from .kinematics import (POSE_COLUMNS, assign_roles, link_tracks, register, remove_motion, stage_motion_at,
                         track_array)
from .localize import LOCALIZATION_COLUMNS, LocalizeParameters, _frame_range, as_frames, localize

__all__ = ["AnalysisParameters", "RESULT_FILES", "Result", "analyze", "analyze_localizations", "check_output_folder",
           "option_names", "read_parameter_file"]

#: Files that ``Result.save`` writes (figures under ``figures/``).
RESULT_FILES = ("localizations.csv", "poses.csv", "steps.csv", "summary.json")
FIGURES = ("trajectory.png", "orientation.png", "step_histogram.png", "step_series.png", "step_scatter.png")
#: localizations.csv: the contract's columns, then ours.
_ROI_AT = LOCALIZATION_COLUMNS.index("roi_x0")
RESULT_LOCALIZATION_COLUMNS = LOCALIZATION_COLUMNS[:_ROI_AT] + ["particle", "role"] + LOCALIZATION_COLUMNS[_ROI_AT:]


@dataclass(frozen=True)
class AnalysisParameters:
    """Parameters of the kinematics beyond localization.

    Attributes
    ----------
    frames_per_position : int
        Images taken at each actuator position.
    phase : "auto" or int
        Index of the first frame of the first position; ``auto`` picks the phase whose rest
        pairs move least.
    device_roi : (x0, y0, x1, y1) px, polygon [(x, y), ...] or None
        Region of the first frame holding the device constellation (automatic if None).
    reference_rois : tuple of regions
        Regions holding stationary reference particles.
    max_link_distance_nm : float
        Furthest a particle may move between frames and still be linked.
    pixel_size_uncertainty_nm : float
        Standard uncertainty of the pixel pitch, propagated into displacements.
    first_n : int
        Step statistics are also reported over the first N steps.
    transient_fraction : float
        A transient is a run of steps below this fraction of the median step...
    transient_min_steps : int
        ...at least this many steps long.
    """

    frames_per_position: int = 2
    phase: str | int = "auto"
    device_roi: tuple[float, float, float, float] | None = None
    reference_rois: tuple = ()
    max_link_distance_nm: float = 500.0
    pixel_size_uncertainty_nm: float = 0.0
    first_n: int = 100
    transient_fraction: float = 0.5
    transient_min_steps: int = 2

    def __post_init__(self) -> None:
        for name in ("frames_per_position", "first_n", "transient_min_steps"):  # 2.0 from JSON is 2
            object.__setattr__(self, name, _whole_number(name, getattr(self, name)))
        if self.phase != "auto":
            object.__setattr__(self, "phase", _whole_number("phase", self.phase))
        if self.first_n < 1:
            raise InputError(f"--first-n {self.first_n}: give 1 or more steps")
        if self.frames_per_position < 1:
            raise InputError(f"--frames-per-position {self.frames_per_position}: give 1 or more images per position")
        if self.phase != "auto":
            if not 0 <= self.phase < self.frames_per_position:
                raise InputError(f"--phase {self.phase}: give auto or a frame index from 0 to {self.frames_per_position - 1}")
        if not self.max_link_distance_nm > 0:
            raise InputError(f"--max-link-distance {self.max_link_distance_nm}: give a positive distance in nm")
        if self.pixel_size_uncertainty_nm < 0:
            raise InputError("--pixel-size-uncertainty must be 0 or more nm")
        for region in ([self.device_roi] if self.device_roi is not None else []) + list(self.reference_rois):
            if not (len(region) == 4 and np.ndim(region[0]) == 0) and not (np.ndim(region) == 2 and len(region) >= 3):
                raise InputError(f"ROI {region}: give X0,Y0,X1,Y1 in pixels, or a polygon of (x, y) vertices")


def _region(region) -> tuple:
    """A rectangle or polygon as nested tuples (hashable, and as JSON writes it back)."""
    return tuple(tuple(float(v) for v in vertex) if np.ndim(vertex) else float(vertex) for vertex in region)


def read_parameter_file(path: str | Path) -> dict:
    """Parameters saved by the GUI, or the ``parameters`` of a ``summary.json``, as a dict.

    Raises
    ------
    InputError
        If the file cannot be read or is not a JSON object.
    """
    try:
        values = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise InputError(f"{path}: not a readable JSON parameter file ({error})") from None
    if isinstance(values, dict) and isinstance(values.get("parameters"), dict):
        values = values["parameters"]  # a summary.json
    if not isinstance(values, dict):
        raise InputError(f"{path}: give a JSON object of parameter names and values")
    return {k: v for k, v in values.items() if k != "phase_used"}


def _whole_number(name: str, value) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)) or not float(value).is_integer():
        raise InputError(f"{name} = {value!r}: give a whole number")
    return int(value)


def option_names() -> set[str]:
    """Every option ``analyze`` takes: the fields of the detection, localization and analysis parameters."""
    return {f.name for cls in (DetectionParameters, LocalizeParameters, AnalysisParameters) for f in fields(cls)}


def _split(options: dict) -> tuple[dict, AnalysisParameters]:
    names = {f.name for f in fields(AnalysisParameters)}
    localize_names = option_names() - names
    unknown = sorted(set(options) - names - localize_names)
    if unknown:
        raise InputError(f"unknown analyze option {unknown[0]!r}; known ones are "
                         f"{', '.join(sorted(names | localize_names))}")
    kinematic = {k: v for k, v in options.items() if k in names}
    if "reference_rois" in kinematic:
        kinematic["reference_rois"] = tuple(_region(r) for r in kinematic["reference_rois"] or ())
    if kinematic.get("device_roi") is not None:
        kinematic["device_roi"] = _region(kinematic["device_roi"])
    return {k: v for k, v in options.items() if k in localize_names}, AnalysisParameters(**kinematic)


@dataclass
class Result:
    """What ``analyze`` measured: the contract's tables, the summary and the transients."""

    localizations: pd.DataFrame
    poses: pd.DataFrame
    steps: pd.DataFrame
    summary: dict
    messages: list = field(default_factory=list)

    def save(self, folder: str | Path, force: bool = False, figures: bool = True) -> Path:
        """Write the tables, ``summary.json`` and the figures into ``folder``.

        Raises
        ------
        InputError
            If ``folder`` already holds results and ``force`` is false, or is a file.
        """
        out = check_output_folder(folder, force)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "localizations.csv", self.localizations.to_csv(index=False))
        atomic_write_text(out / "poses.csv", self.poses.to_csv(index=False))
        atomic_write_text(out / "steps.csv", self.steps.to_csv(index=False))
        atomic_write_text(out / "summary.json", json.dumps(_jsonable(self.summary), indent=2) + "\n")
        if figures:
            from .figures import save_figures

            save_figures(self, out / "figures")
        return out


def check_output_folder(folder: str | Path, force: bool) -> Path:
    """``folder`` as a Path, if results may be written there.

    Raises
    ------
    InputError
        If it is a file, or already holds results and ``force`` is false.
    """
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} is a file; give a folder for --out")
    existing = [name for name in RESULT_FILES if (out / name).exists()]
    if existing and not force:
        raise InputError(f"{out} already holds {existing[0]}; choose another --out folder or pass --force to replace it")
    return out


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def stack_sha256(stack: np.ndarray) -> str:
    """SHA-256 of a stack's pixels, read frame by frame (works on memory maps and dask arrays)."""
    digest = hashlib.sha256()
    for index in range(stack.shape[0] if stack.ndim > 2 else 1):
        frame = np.ascontiguousarray(np.asarray(stack[index] if stack.ndim > 2 else stack))
        digest.update(frame.tobytes())
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def _poses(localizations: pd.DataFrame, frame_index: np.ndarray, settings: AnalysisParameters,
           messages: list) -> pd.DataFrame:
    usable = localizations[(localizations["particle"] >= 0) & (localizations["status"] == "converged")]
    device = usable[usable["role"] == "device"]
    reference = usable[usable["role"] == "reference"]
    device_ids = np.unique(device["particle"].to_numpy())
    if len(device_ids) == 0:
        seen = usable.groupby("particle")["frame"].nunique()
        saturated = localizations["flags"].str.contains("saturated", na=False) if "flags" in localizations else None
        if saturated is not None and saturated.any() and saturated.groupby(localizations["frame"]).all().mean() > 0.5:
            raise InputError(
                "in most frames the only particles found are saturated: a clipped particle sets the maximum, "
                "so t = b + (m - b)/k lies above the others; lower the exposure or give --absolute-threshold")
        if len(seen):
            raise InputError(
                f"no particle track lasts long enough to be the device: the longest is found in {seen.max()} of "
                f"{len(frame_index)} frames (half are needed); restrict --frames or give --device-roi")
        raise InputError("no device particles were found; check the threshold (--k, --min-area) or give --device-roi")
    positions = track_array(device["frame"].to_numpy(), device["particle"].to_numpy(), device["x_nm"].to_numpy(),
                            device["y_nm"].to_numpy(), frame_index, device_ids)
    drift_xy = np.zeros((len(frame_index), 2))
    drift_theta = np.zeros(len(frame_index))
    if len(reference):
        reference_ids = np.unique(reference["particle"].to_numpy())
        stage = register(track_array(reference["frame"].to_numpy(), reference["particle"].to_numpy(),
                                     reference["x_nm"].to_numpy(), reference["y_nm"].to_numpy(), frame_index,
                                     reference_ids))
        if len(reference_ids) < 2:
            messages.append("one reference particle: drift is corrected in translation only")
        positions = remove_motion(positions, stage)  # NaN where the stage motion is unknown
        found = np.isfinite(positions).all(axis=2).any(axis=1)
        if not found.any():
            raise InputError("the device and the reference particles are never found in the same frame; "
                             "check --device-roi and --reference-roi")
        device_start = np.nanmean(positions[np.flatnonzero(found)[0]], axis=0)
        drift_xy, drift_theta = stage_motion_at(device_start, stage)
        missing = ~np.isfinite(stage.translation).all(axis=1)
        if missing.any():
            messages.append(f"{int(missing.sum())} frame(s) without reference particles: no pose there")
    motion = register(positions)
    if len(device_ids) < 2:
        messages.append("one device particle: translation only, rotation is unavailable")
    poses = pd.DataFrame({
        "frame": frame_index,
        "x_nm": motion.centroid[:, 0],
        "y_nm": motion.centroid[:, 1],
        "theta_urad": motion.theta * 1e6,
        "n_particles": motion.n_particles,
        "residual_nm": motion.residual,
        "drift_x_nm": drift_xy[:, 0],
        "drift_y_nm": drift_xy[:, 1],
        "drift_theta_urad": drift_theta * 1e6,
    })
    lost = int(poses["x_nm"].isna().sum())
    if lost:
        messages.append(f"{lost} frame(s) where the device was not found: their pose is NaN, the rest is analysed")
    return poses[POSE_COLUMNS]


def analyze(stack: np.ndarray, pixel_size_nm: float | None = None, source: str | None = None,
            source_sha256: str | None = None, progress: Callable[[int, int], None] | None = None,
            **options) -> Result:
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
        Fields of :class:`AnalysisParameters` and every option of :func:`localize`.

    Returns
    -------
    Result
    """
    if pixel_size_nm is None or not pixel_size_nm > 0:
        raise InputError("the pixel size is unknown; give --pixel-size NM (the camera pixel pitch in the object plane)")
    localize_options, settings = _split(options)
    table = localize(stack, pixel_size_nm=pixel_size_nm, progress=progress, **localize_options)
    frames = localize_options.get("frames")
    n_stack_frames = as_frames(stack, localize_options.get("channel", "auto")).shape[0]
    frame_index = np.asarray(_frame_range(n_stack_frames, None if frames is None else tuple(frames)))
    return analyze_localizations(
        table, pixel_size_nm, frame_index, source=source if source is not None else "<array>",
        source_sha256=source_sha256 if source_sha256 is not None else stack_sha256(stack), **options)


def analyze_localizations(table: pd.DataFrame, pixel_size_nm: float, frame_index: np.ndarray, source: str = "<table>",
                          source_sha256: str = "", **options) -> Result:
    """Everything after localization: links, roles, poses, steps, uncertainties and the summary.

    Parameters
    ----------
    table : DataFrame
        A localization table as :func:`localize` returns it (fits to leave out can be given a
        status other than ``converged``).
    pixel_size_nm : float
    frame_index : ndarray, (T,) int
        The frames analysed (frames without fits keep a NaN pose).
    source, source_sha256 : str
        The input's name and SHA-256 for the summary.
    **options
        As :func:`analyze`; the localization options are recorded in the summary's parameters.
    """
    if pixel_size_nm is None or not pixel_size_nm > 0:
        raise InputError("the pixel size is unknown; give --pixel-size NM (the camera pixel pitch in the object plane)")
    localize_options, settings = _split(options)
    table = table.drop(columns=[c for c in ("particle", "role") if c in table.columns])
    messages: list[str] = []
    if table.empty:
        raise InputError("no particles were found in any frame; lower --k or --min-area, or check the stack")
    frame_index = np.asarray(frame_index)
    usable = (table["status"] == "converged").to_numpy()
    particle = np.full(len(table), -1, np.int64)
    particle[usable] = link_tracks(table["frame"].to_numpy()[usable], table["x_nm"].to_numpy()[usable],
                                   table["y_nm"].to_numpy()[usable], settings.max_link_distance_nm)
    table["particle"] = particle
    roles = assign_roles(table.loc[usable, ["particle", "frame", "x_px", "y_px"]], len(frame_index), pixel_size_nm,
                         settings.device_roi, settings.reference_rois)
    table["role"] = table["particle"].map(roles).astype(object).fillna("unassigned")
    poses = _poses(table, frame_index, settings, messages)
    if settings.phase == "auto":
        phase = find_phase(poses, settings.frames_per_position)
    else:
        phase = int(settings.phase)
        check_frames_per_position(poses, settings.frames_per_position, phase)
    steps = steps_table(poses, settings.frames_per_position, phase)[STEP_COLUMNS]
    scale = settings.pixel_size_uncertainty_nm / float(pixel_size_nm)
    steps["distance_scale_uncertainty_nm"] = steps["distance_nm"] * scale  # the pitch's share, per pair
    if not (steps["kind"] == "rest").any():
        messages.append(f"no rest pairs ({settings.frames_per_position} frame(s) per position): the measured "
                        "uncertainties need 2 or more images at each position and are left empty")
    if not (steps["kind"] == "step").any():
        messages.append("no steps between the frames analysed: step statistics are left empty")
    roles_seen = table.loc[usable].groupby("particle").agg(role=("role", "first"), frames=("frame", "nunique"))
    loose = int(((roles_seen["role"] == "unassigned") & (roles_seen["frames"] >= 0.5 * len(frame_index))).sum())
    if loose:
        messages.append(f"{loose} particle track(s) present in most frames move neither with the device nor with the "
                        "substrate and are left out; give --device-roi / --reference-roi to decide")
    localizations = table[RESULT_LOCALIZATION_COLUMNS + [c for c in table.columns if c not in RESULT_LOCALIZATION_COLUMNS]]
    parameters = {"pixel_size_nm": float(pixel_size_nm), **{k: v for k, v in localize_options.items()},
                  **{f.name: getattr(settings, f.name) for f in fields(AnalysisParameters)}, "phase_used": phase}
    summary_settings = {**parameters, "phase": phase}
    summary = {
        "version": __version__,
        "input": source,
        "input_sha256": source_sha256,
        "parameters": _jsonable(parameters),
        "pixel_size_nm": float(pixel_size_nm),
        **summarize(localizations, poses, steps, summary_settings),
        "messages": messages,
    }
    return Result(localizations, poses, steps, summary, messages)
