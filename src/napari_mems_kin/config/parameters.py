"""The one parameter model of the measurement: every option, its unit, range, help, flag and label.

:class:`Parameters` is a frozen dataclass. Each field carries a :class:`Spec` in its metadata,
and everything else is derived from it:

- the command line's flags (``cli.py`` adds one argparse option per field),
- the ``--params`` reader (:func:`read_parameter_file`, :meth:`Parameters.from_mapping`),
- the keyword checks of the API (``localize``, ``analyze``),
- the controls of the napari widgets (``_widgets/_controls.py``),
- and the ``parameters`` block of ``summary.json`` (:meth:`Parameters.to_dict`).

A parameter added later is one field here. Every value is checked where it enters, whatever
the door (flag, file, API, widget): a wrong type or an out-of-range value is one
:class:`~napari_mems_kin.errors.InputError` naming the key, its unit and its range.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..untrusted import read_text_file
from .spec import Spec, jsonable

__all__ = ["GROUPS", "LOCALIZE_GROUPS", "Parameters", "flag_words", "read_parameter_file", "spec_of"]

#: The groups of parameters, in the order of the method; ``localize`` takes the first three.
GROUPS = ("calibration", "detection", "fit", "analysis")
LOCALIZE_GROUPS = ("calibration", "detection", "fit")

#: Keys of a ``summary.json``'s parameters that record what was found, not what was asked.
RECORDED_KEYS = ("phase_used", "reference_correction_used")


def parameter(default: Any, kind: str, group: str, flag: str, label: str, widget: str, help: str, **spec: Any):
    """A dataclass field of :class:`Parameters` with its :class:`Spec`."""
    return field(default=default, metadata={"spec": Spec(kind, group, help, flag, label, widget, **spec)})


@dataclass(frozen=True)
class Parameters:
    """Every parameter of the measurement, checked on construction.

    Build with keywords (``Parameters(k=5)``), :meth:`from_mapping` (a ``--params`` file or the
    API's options) or ``dataclasses.replace``; each field's metadata holds its :class:`Spec`.
    The field list below is the one place a parameter is declared.
    """

    # calibration ---------------------------------------------------------------------------
    pixel_size_nm: float | None = parameter(
        None,
        "float",
        "calibration",
        "--pixel-size",
        "pixel size (nm)",
        "calibration",
        "camera pixel pitch in the object plane (default: from the file's metadata)",
        unit="nm",
        low=0.1,
        high=1e5,
        optional=True,
    )
    pixel_size_uncertainty_nm: float = parameter(
        0.0,
        "float",
        "calibration",
        "--pixel-size-uncertainty",
        "pixel size unc. (nm)",
        "calibration",
        "standard uncertainty of the pixel pitch, propagated into displacements",
        unit="nm",
        low=0.0,
        high=1e4,
    )
    camera_offset_adu: float | None = parameter(
        None,
        "float",
        "calibration",
        "--camera-offset",
        "camera offset (ADU)",
        "calibration",
        "camera offset: photons = (ADU - offset) / gain (none: uncalibrated, 0)",
        unit="ADU",
        low=-1e9,
        high=1e9,
        optional=True,
    )
    camera_gain_adu_per_photon: float | None = parameter(
        None,
        "float",
        "calibration",
        "--camera-gain",
        "camera gain (ADU/photon)",
        "calibration",
        "camera gain: photons = (ADU - offset) / gain (none: uncalibrated, 1; photons and precision are then "
        "in ADU and the precision is not reported)",
        unit="ADU/photon",
        low=0.0,
        high=1e6,
        low_open=True,
        optional=True,
    )
    calibration: str | None = parameter(
        None,
        "path",
        "analysis",
        "--calibration",
        "grid calibration",
        "calibration",
        "a calib.json of 'calibrate': localizations are undistorted and scaled with it, and the pixel size and "
        "its uncertainty come from it",
        optional=True,
    )
    channel: str = parameter(
        "auto",
        "choice",
        "calibration",
        "--channel",
        "channel",
        "calibration",
        "channel of an RGB stack (auto: green)",
        choices=("auto", "gray", "red", "green", "blue"),
    )

    # detection (Step 1) ----------------------------------------------------------------------
    threshold: str = parameter(
        "local",
        "choice",
        "detection",
        "--threshold",
        "threshold",
        "detect",
        "local: each particle's own quarter height above the local background, candidates by significance; "
        "global: the paper's one t = b + (m - b) / k per frame",
        choices=("local", "global"),
    )
    significance: float = parameter(
        6.0,
        "float",
        "detection",
        "--significance",
        "significance (SD)",
        "detect",
        "local threshold: candidates stand this many noise SDs above the local background (3 x 3 mean)",
        low=1.0,
        high=1e3,
    )
    background_tile_px: int = parameter(
        32,
        "int",
        "detection",
        "--background-tile",
        "background tile (px)",
        "detect",
        "local threshold: the background and its noise are medians over tiles of this size",
        unit="px",
        low=4,
        high=4096,
    )
    k: float = parameter(
        4.0,
        "float",
        "detection",
        "--k",
        "k",
        "detect",
        "threshold constant: t = b + (m - b) / k (the paper's 4)",
        low=1.0,
        high=1e3,
        low_open=True,
    )
    min_area: int = parameter(
        9,
        "int",
        "detection",
        "--min-area",
        "min area (px)",
        "detect",
        "area opening: keep connected components of at least this many pixels",
        unit="px",
        low=1,
        high=1e6,
    )
    connectivity: int = parameter(
        8,
        "choice",
        "detection",
        "--connectivity",
        "connectivity",
        "detect",
        "neighbourhood of the connected components",
        choices=(8, 4),
    )
    background: str = parameter(
        "median",
        "choice",
        "detection",
        "--background",
        "background",
        "detect",
        "how the frame's background b is estimated (global threshold; the local one takes tile medians)",
        choices=("median", "mean", "mode"),
    )
    absolute_threshold: float | None = parameter(
        None,
        "float",
        "detection",
        "--absolute-threshold",
        "absolute threshold",
        "detect",
        "one threshold in the frame's units for the whole frame instead of k (none: use k)",
        low=-1e12,
        high=1e12,
        optional=True,
    )
    margin_px: int | None = parameter(
        None,
        "int",
        "detection",
        "--margin",
        "margin (px)",
        "detect",
        "pixels added around each ROI, clipped at the frame edge (none: 1.2 sigma of each particle, which "
        "takes the box to about +-2.9 sigma; the paper's tight box is 0)",
        unit="px",
        low=0,
        high=1000,
        optional=True,
    )
    exclude_edge: bool = parameter(
        False,
        "bool",
        "detection",
        "--exclude-edge",
        "exclude edge ROIs",
        "detect",
        "drop ROIs whose component touches the frame edge (otherwise kept and flagged)",
    )
    hot_pixel_factor: float | None = parameter(
        4.0,
        "float",
        "detection",
        "--hot-pixel-factor",
        "hot pixel factor",
        "detect",
        "global threshold: a pixel this many times higher above b than its brightest neighbour is hot and "
        "does not set m (none: the plain maximum); the local threshold has no m to lift",
        low=1.0,
        high=1e6,
        low_open=True,
        optional=True,
    )

    # fit (Steps 2-3) -------------------------------------------------------------------------
    estimator: str = parameter(
        "lsq",
        "choice",
        "fit",
        "--estimator",
        "estimator",
        "fit",
        "least squares (the paper's), weighted least squares or Poisson maximum likelihood",
        choices=("lsq", "wlsq", "mle"),
    )
    psf: str = parameter(
        "gaussian",
        "choice",
        "fit",
        "--psf",
        "PSF",
        "fit",
        "the paper's Gaussian of eq. (3) or a pixel-integrated Gaussian",
        choices=("gaussian", "integrated"),
    )
    xtol: float = parameter(
        1e-6,
        "float",
        "fit",
        "--xtol",
        "xtol",
        "fit",
        "LM stops when a step changes every parameter by at most this, relative",
        low=0.0,
        high=0.1,
        low_open=True,
    )
    ftol: float = parameter(
        1e-6,
        "float",
        "fit",
        "--ftol",
        "ftol",
        "fit",
        "LM stops when the objective's relative reduction is at most this",
        low=0.0,
        high=0.1,
        low_open=True,
    )
    max_iterations: int = parameter(
        100,
        "int",
        "fit",
        "--max-iterations",
        "max iterations",
        "fit",
        "LM iterations before a fit is reported as max_iterations",
        low=1,
        high=1e5,
    )
    frames: tuple[int, int | None] | None = parameter(
        None,
        "frames",
        "fit",
        "--frames",
        "frames (first:last)",
        "fit",
        "frame range FIRST:LAST, Python-style (none: all frames)",
        optional=True,
    )
    saturation_adu: float | None = parameter(
        None,
        "float",
        "fit",
        "--saturation",
        "saturation (ADU)",
        "fit",
        "pixels at or above this are saturated (none: the integer type's maximum, and flat tops at 2^bits - 1)",
        unit="ADU",
        low=-1e12,
        high=1e12,
        optional=True,
    )
    sigma_tolerance: float = parameter(
        0.5,
        "float",
        "fit",
        "--sigma-tolerance",
        "sigma tolerance",
        "fit",
        "flag fits whose sigma differs from the frame's median sigma by more than this fraction",
        low=0.0,
        high=100.0,
        low_open=True,
    )
    merged_area_factor: float = parameter(
        2.0,
        "float",
        "fit",
        "--merged-area-factor",
        "merged area factor",
        "fit",
        "flag ROIs whose component is this many times the frame's median component area",
        low=1.0,
        high=1e4,
        low_open=True,
    )
    batch_frames: int = parameter(
        64,
        "int",
        "fit",
        "--batch-frames",
        "batch (frames)",
        "fit",
        (
            "frames whose ROIs are fitted in one batch, at least (small frames go as many as span 2^20 px; "
            "speed only: results do not depend on it)"
        ),
        low=1,
        high=1e5,
    )

    # analysis (tracks, registration, steps, statistics) -------------------------------------
    frames_per_position: int = parameter(
        2,
        "int",
        "analysis",
        "--frames-per-position",
        "frames per position",
        "trajectory",
        "images taken at each actuator position",
        low=1,
        high=1000,
    )
    phase: str | int = parameter(
        "auto",
        "phase",
        "analysis",
        "--phase",
        "phase",
        "trajectory",
        "index of the first frame of the first position (auto: the phase whose rests move least)",
    )
    device_roi: tuple | None = parameter(
        None,
        "region",
        "analysis",
        "--device-roi",
        "device region (px)",
        "constellation",
        "rectangle X0,Y0,X1,Y1 (or polygon) holding the device, on the frame of {roi_frame} (none: automatic)",
        unit="px",
        optional=True,
    )
    reference_rois: tuple = parameter(
        (),
        "regions",
        "analysis",
        "--reference-roi",
        "reference regions (px)",
        "constellation",
        "rectangles (or polygons) holding stationary reference particles, on the frame of {roi_frame} (repeatable)",
        unit="px",
    )
    bodies: tuple = parameter(
        (),
        "bodies",
        "analysis",
        "--body",
        "named bodies (px)",
        "constellation",
        "a body named and drawn, NAME=X0,Y0,X1,Y1 (or NAME=polygon) on the frame of {roi_frame}: the tracks "
        "there are that rigid body (repeatable; a body named device is the one measured)",
        unit="px",
    )
    substrate: str | None = parameter(
        None,
        "name",
        "analysis",
        "--substrate",
        "substrate body",
        "constellation",
        "the body the others are measured against (none: the reference regions drawn, else the body that "
        "moves least in the camera frame)",
        optional=True,
    )
    relative: tuple = parameter(
        (),
        "pairs",
        "analysis",
        "--relative",
        "relative poses",
        "trajectory",
        "A:B writes body B's pose in body A's frame to relative_poses.csv, e.g. a gripper's gap (repeatable)",
    )
    registration: str = parameter(
        "tracks",
        "choice",
        "analysis",
        "--registration",
        "registration",
        "trajectory",
        "each frame's rotation from the tracks' correspondences, or by nearest-neighbour ICP (the paper's)",
        choices=("tracks", "icp"),
    )
    roi_frame: int | None = parameter(
        None,
        "int",
        "analysis",
        "--roi-frame",
        "regions drawn on frame",
        "constellation",
        "frame whose particle positions the device and reference regions are drawn on (none: each track's "
        "first position); a track not found on it is taken where it is on its nearest frame",
        low=0,
        optional=True,
    )
    reference_correction: str = parameter(
        "auto",
        "choice",
        "analysis",
        "--reference-correction",
        "reference correction",
        "trajectory",
        "remove the references' translation only, or their rotation too (rigid); auto: rigid only when their "
        "rotation is significant against its own noise",
        choices=("auto", "translation", "rigid"),
    )
    weighting: str = parameter(
        "inverse_variance",
        "choice",
        "analysis",
        "--weighting",
        "weighting",
        "trajectory",
        "registration weights: each particle by its track's precision (inverse variance), or none (the "
        "paper's plain centroid)",
        choices=("inverse_variance", "none"),
    )
    max_link_distance_nm: float = parameter(
        500.0,
        "float",
        "analysis",
        "--max-link-distance",
        "max link distance (nm)",
        "trajectory",
        "furthest a particle may move between frames and still be linked",
        unit="nm",
        low=0.0,
        high=1e6,
        low_open=True,
    )
    mode: str = parameter(
        "auto",
        "choice",
        "analysis",
        "--mode",
        "mode",
        "trajectory",
        "actuator: label steps and rests of a device; stability: no device, the stage's drift, jitter and Allan "
        "deviation from the still sample; auto: stability when no region is drawn and nothing moves as a device",
        choices=("auto", "actuator", "stability"),
    )
    frame_interval_s: float | None = parameter(
        None,
        "float",
        "analysis",
        "--frame-interval",
        "frame interval (s)",
        "trajectory",
        "time between frames, for drift rates per minute and the Allan deviation's time axis (none: frames only)",
        unit="s",
        low=0.0,
        high=1e6,
        low_open=True,
        optional=True,
    )
    first_n: int = parameter(
        100,
        "int",
        "analysis",
        "--first-n",
        "first N steps",
        "trajectory",
        "also report step statistics of the first N steps",
        low=1,
        high=1e9,
    )
    transient_fraction: float = parameter(
        0.5,
        "float",
        "analysis",
        "--transient-fraction",
        "transient fraction",
        "trajectory",
        "a transient is a run of steps below this fraction of the median step",
        low=0.0,
        high=1.0,
        low_open=True,
        high_open=True,
    )
    transient_min_steps: int = parameter(
        2,
        "int",
        "analysis",
        "--transient-min-steps",
        "transient min. steps",
        "trajectory",
        "shortest run of small steps that counts as a transient",
        low=1,
        high=1e6,
    )
    excluded_fits: tuple = parameter(
        (),
        "fits",
        "analysis",
        "--exclude-fit",
        "excluded fits",
        "inspector",
        "fits left out of the analysis, each FRAME,ROI_X0,ROI_Y0,ROI_X1,ROI_Y1 (repeatable)",
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, f.metadata["spec"].check(f.name, getattr(self, f.name)))
        if self.phase != "auto" and not self.phase < self.frames_per_position:
            raise InputError(
                f"phase = {self.phase}: expected auto or a frame index from 0 to "
                f"{self.frames_per_position - 1} (frames_per_position = {self.frames_per_position})",
                "phase",
            )

    # -- views -------------------------------------------------------------------------------

    @property
    def calibrated(self) -> bool:
        """Whether the camera's gain and offset are given, so that amplitudes are in photons."""
        return self.camera_gain_adu_per_photon is not None and self.camera_offset_adu is not None

    @property
    def offset_adu(self) -> float:
        """The camera offset in use (0 when not given)."""
        return 0.0 if self.camera_offset_adu is None else self.camera_offset_adu

    @property
    def gain_adu_per_photon(self) -> float:
        """The camera gain in use (1 when not given: amplitudes stay in ADU)."""
        return 1.0 if self.camera_gain_adu_per_photon is None else self.camera_gain_adu_per_photon

    @classmethod
    def names(cls, groups: Iterable[str] = GROUPS) -> list[str]:
        """The fields of these groups, in declaration order."""
        groups = tuple(groups)
        return [f.name for f in fields(cls) if f.metadata["spec"].group in groups]

    @classmethod
    def names_for_widget(cls, widget: str) -> list[str]:
        """The fields the dock widget ``widget`` shows (see :attr:`Spec.widget`)."""
        return [f.name for f in fields(cls) if f.metadata["spec"].widget == widget]

    @classmethod
    def from_mapping(
        cls, values: Mapping[str, Any], groups: Iterable[str] = GROUPS, where: str = "", base: Parameters | None = None
    ) -> Parameters:
        """Parameters from a mapping of field names (an API call's options, a parameter file).

        Parameters
        ----------
        values : mapping
            Field names and values; fields not given keep ``base``'s values (the defaults).
        groups : iterable of str
            The groups these values may set (``localize`` takes no analysis options).
        where : str
            What the values came from, for messages (e.g. the file's path).

        Raises
        ------
        InputError
            For an unknown key (with the nearest known one), or a value of the wrong type or range.
        """
        known = cls.names(groups)
        prefix = f"{where}: " if where else ""
        for key in values:
            if key not in known:
                near = difflib.get_close_matches(str(key), cls.names(), n=1)
                hint = f"did you mean {near[0]!r}?" if near else f"known ones are {', '.join(known)}"
                scope = "" if set(known) == set(cls.names()) else " here"
                raise InputError(f"{prefix}unknown parameter {key!r}{scope}; {hint}", str(key))
        try:
            return cls(**dict(values)) if base is None else dataclasses.replace(base, **dict(values))
        except InputError as error:
            raise InputError(f"{prefix}{error.template}", error.parameter) from None

    def to_dict(self, groups: Iterable[str] = GROUPS) -> dict[str, Any]:
        """The fields of these groups as JSON writes them (tuples as lists)."""
        return {name: jsonable(getattr(self, name)) for name in self.names(groups)}

    def changed(self) -> dict[str, Any]:
        """The fields that differ from their defaults."""
        default = type(self)()
        return {
            f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)
        }


def spec_of(name: str) -> Spec:
    """The :class:`Spec` of a field of :class:`Parameters`."""
    for f in fields(Parameters):
        if f.name == name:
            return f.metadata["spec"]
    raise KeyError(name)


def flag_words(name: str) -> str:
    """How the command line words a name in braces of a message (see :mod:`napari_mems_kin.errors`):
    a parameter as its flag (``k`` -> ``--k``, ``reference_rois`` -> ``--reference-roi``), an
    option of a command that is no parameter as ``--`` and its name (``out`` -> ``--out``)."""
    try:
        return spec_of(name).flag
    except KeyError:
        return "--" + name.replace("_", "-")


def read_parameter_file(path: str | Path) -> dict[str, Any]:
    """The parameters of a file saved by the GUI, or of a ``summary.json``, as a checked mapping.

    Every key must be a field of :class:`Parameters` (a summary's recorded ``phase_used`` is
    skipped) and every value of its kind and range; the mapping holds only the keys given.

    Raises
    ------
    InputError
        One line naming what is wrong: an unreadable file, JSON that is not an object, an
        unknown key, or a value of the wrong type or range.
    """
    try:
        text = read_text_file(path, "parameter file", errors="strict")  # a regular file of at most 1 MiB
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (not UTF-8); give a JSON parameter file") from None
    try:
        values = json.loads(text)
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deeply; give a flat JSON object of parameters") from None
    except json.JSONDecodeError as error:
        raise InputError(
            f"{path}: not valid JSON ({error.msg} at line {error.lineno}); "
            "give a JSON object of parameter names and values"
        ) from None
    summary = isinstance(values, dict) and isinstance(values.get("parameters"), dict)
    if summary:
        values = values["parameters"]  # a summary.json
    if not isinstance(values, dict):
        raise InputError(f"{path}: give a JSON object of parameter names and values")
    values = {k: v for k, v in values.items() if k not in RECORDED_KEYS}
    for key, value in values.items():  # a summary writes NaN as null
        if summary and value is None and key in Parameters.names() and not spec_of(key).optional:
            raise InputError(
                f"{path}: {key} is null in this summary's parameters (a value that was not a "
                f"number when it was written); give {key} {spec_of(key).expected()} or remove it"
            )
    Parameters.from_mapping(values, where=str(path))  # every key and value checked
    return values
