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
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["GROUPS", "LOCALIZE_GROUPS", "Parameters", "Spec", "jsonable", "read_parameter_file", "spec_of"]

#: The groups of parameters, in the order of the method; ``localize`` takes the first three.
GROUPS = ("calibration", "detection", "fit", "analysis")
LOCALIZE_GROUPS = ("calibration", "detection", "fit")

#: Keys of a ``summary.json``'s parameters that record what was found, not what was asked.
RECORDED_KEYS = ("phase_used", "reference_correction_used")

_NONE_WORDS = ("", "none", "null", "off")


@dataclass(frozen=True)
class Spec:
    """What one parameter is: its kind, unit, range and how users see it.

    Attributes
    ----------
    kind : str
        ``float``, ``int``, ``bool``, ``choice``, ``frames`` (a ``FIRST:LAST`` range), ``phase``
        (``auto`` or a frame index), ``region`` (a rectangle ``X0,Y0,X1,Y1`` or a polygon),
        ``regions`` (several) or ``fits`` (fits identified by frame and ROI); the simulator's
        parameters also use ``pair`` (two numbers), ``shape`` (two whole numbers) and
        ``indices`` (a list of whole numbers), each element in the range.
    group : str
        One of :data:`GROUPS`.
    help : str
        One sentence for ``--help`` and the widgets' tooltips.
    flag : str
        The command line's flag, e.g. ``--k``.
    label : str
        The widget's label.
    widget : str
        The part of the workspace that shows it: ``calibration``, ``detect``, ``fit``,
        ``constellation``, ``inspector`` or ``trajectory``.
    unit : str
        ``nm``, ``px``, ``ADU``, ... (empty for pure numbers).
    low, high : float or None
        The range; ``low_open``/``high_open`` make an end exclusive.
    choices : tuple
        The allowed values of a ``choice``.
    optional : bool
        Whether None (JSON null, ``none`` on the command line) is allowed.
    """

    kind: str
    group: str
    help: str
    flag: str
    label: str
    widget: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    optional: bool = False

    # -- describing --------------------------------------------------------------------------

    def range_text(self) -> str:
        """The range as a user reads it, e.g. ``0 < value <= 1e+05 nm``."""
        if self.kind == "choice":
            return "one of " + ", ".join(str(c) for c in self.choices)
        unit = f" {self.unit}" if self.unit else ""
        if self.low is None and self.high is None:
            return f"any finite value{unit}" if self.kind == "float" else ""
        low = "" if self.low is None else f"{_shown(self.low)} {'<' if self.low_open else '<='} "
        high = "" if self.high is None else f" {'<' if self.high_open else '<='} {_shown(self.high)}"
        return f"{low}value{high}{unit}"

    def expected(self) -> str:
        """What a value must be, for messages: type, unit and range."""
        base = {
            "float": "a number", "int": "a whole number", "bool": "true or false", "choice": "",
            "frames": "a frame range FIRST:LAST (JSON [first, last])",
            "phase": "auto or a frame index 0, 1, ... below frames_per_position",
            "region": "a rectangle X0,Y0,X1,Y1 in pixels of the frame roi_frame names (none: each track's first "
                      "position), or a polygon [[x, y], ...]",
            "regions": "a list of rectangles [X0, Y0, X1, Y1] or polygons [[x, y], ...] in pixels",
            "fits": "a list of fits [frame, roi_x0, roi_y0, roi_x1, roi_y1]",
            "pair": "a pair [a, b] of numbers, each", "shape": "a pair [height, width] of whole numbers, each",
            "indices": "a list of whole numbers, each",
        }[self.kind]
        parts = [p for p in (base, self.range_text()) if p]
        text = ", ".join(parts)
        return text + (", or null" if self.optional else "")

    # -- checking ----------------------------------------------------------------------------

    def check(self, name: str, value: Any) -> Any:
        """``value`` (from Python or JSON) in its canonical form, or an InputError.

        Canonical forms are hashable: tuples for ranges, regions and fit lists, ints for whole
        numbers, floats for numbers.
        """
        if value is None:
            if self.optional:
                return None
            self._refuse(name, value)
        try:
            return getattr(self, f"_check_{self.kind}")(name, value)
        except (TypeError, ValueError, OverflowError) as error:
            if isinstance(error, InputError):
                raise
            self._refuse(name, value)

    def _refuse(self, name: str, value: Any, why: str = "") -> None:
        shown = "null" if value is None else repr(value) if not isinstance(value, (list, tuple, dict)) or len(repr(value)) < 80 else \
            f"{type(value).__name__} of {len(value)}"
        raise InputError(f"{name} = {shown}: expected {self.expected()}{'; ' + why if why else ''}")

    def _number(self, name: str, value: Any) -> float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            self._refuse(name, value)
        number = float(value)
        if not math.isfinite(number):
            self._refuse(name, value)
        if self.low is not None and (number < self.low or (self.low_open and number == self.low)):
            self._refuse(name, value)
        if self.high is not None and (number > self.high or (self.high_open and number == self.high)):
            self._refuse(name, value)
        return number

    def _check_float(self, name: str, value: Any) -> float:
        return self._number(name, value)

    def _check_int(self, name: str, value: Any) -> int:
        number = self._number(name, value)
        if not number.is_integer():
            self._refuse(name, value)
        return int(value) if isinstance(value, (int, np.integer)) else int(number)  # exact beyond 2^53

    def _check_bool(self, name: str, value: Any) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            self._refuse(name, value)
        return bool(value)

    def _check_choice(self, name: str, value: Any) -> Any:
        for choice in self.choices:
            if isinstance(choice, int) and not isinstance(value, (bool, np.bool_)) and \
                    isinstance(value, (int, float, np.number)) and value == choice:
                return choice
            if isinstance(choice, str) and value == choice:
                return choice
        self._refuse(name, value)

    def _check_frames(self, name: str, value: Any) -> tuple[int, int | None]:
        if isinstance(value, (str, bytes)) or len(value) != 2:
            self._refuse(name, value)
        first, last = value
        whole = Spec("int", self.group, "", "", "", "", low=-1e12, high=1e12)
        first = whole.check(name, first)
        last = None if last is None else whole.check(name, last)
        return (first, last)

    def _check_phase(self, name: str, value: Any) -> str | int:
        if value == "auto":
            return "auto"
        return Spec("int", self.group, "", "", "", "", low=0, high=1e6).check(name, value)

    def _check_region(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)) or len(value) < 3:
            self._refuse(name, value)
        coordinate = Spec("float", self.group, "", "", "", "", low=-1e9, high=1e9)
        if len(value) == 4 and all(np.ndim(v) == 0 for v in value):
            x0, y0, x1, y1 = (coordinate.check(name, v) for v in value)
            if not (x1 > x0 and y1 > y0):
                self._refuse(name, value, "a rectangle needs X1 > X0 and Y1 > Y0")
            return (x0, y0, x1, y1)
        vertices = []
        for vertex in value:
            if isinstance(vertex, (str, bytes, Mapping)) or np.ndim(vertex) != 1 or len(vertex) != 2:
                self._refuse(name, value)
            vertices.append(tuple(coordinate.check(name, v) for v in vertex))
        return tuple(vertices)

    def _check_regions(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)):
            self._refuse(name, value)
        one = dataclasses.replace(self, kind="region", optional=False)
        return tuple(one.check(name, region) for region in value)

    def _check_fits(self, name: str, value: Any) -> tuple:
        if isinstance(value, (str, bytes, Mapping)):
            self._refuse(name, value)
        index = Spec("int", self.group, "", "", "", "", low=0, high=1e12)
        keys = []
        for fit in value:
            if isinstance(fit, (str, bytes, Mapping)) or len(fit) != 5:
                self._refuse(name, value, "each fit is [frame, roi_x0, roi_y0, roi_x1, roi_y1]")
            keys.append(tuple(index.check(name, v) for v in fit))
        return tuple(sorted(set(keys)))

    def _check_pair(self, name: str, value: Any) -> tuple[float, float]:
        if isinstance(value, (str, bytes, Mapping)) or len(value) != 2:
            self._refuse(name, value)
        return tuple(self._number(name, v) for v in value)

    def _check_shape(self, name: str, value: Any) -> tuple[int, int]:
        if isinstance(value, (str, bytes, Mapping)) or len(value) != 2:
            self._refuse(name, value)
        return tuple(self._check_int(name, v) for v in value)

    def _check_indices(self, name: str, value: Any) -> tuple[int, ...]:
        if isinstance(value, (str, bytes, Mapping)) or np.ndim(value) != 1:
            self._refuse(name, value)
        return tuple(self._check_int(name, v) for v in value)

    # -- text (command line and the widgets' text fields) -------------------------------------

    def from_text(self, name: str, text: str) -> Any:
        """A value typed as text (a flag's argument, a widget's text field), checked."""
        text = text.strip()
        if self.optional and text.lower() in _NONE_WORDS:
            return None
        if self.kind in ("float", "int"):
            try:
                number = float(text)
            except ValueError:
                self._refuse(name, text)
            return self.check(name, int(number) if self.kind == "int" and number.is_integer() else number)
        if self.kind == "bool":
            words = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}
            if text.lower() not in words:
                self._refuse(name, text)
            return words[text.lower()]
        if self.kind == "choice":
            return self.check(name, next((c for c in self.choices if str(c) == text), text))
        if self.kind == "frames":
            first, sep, last = text.partition(":")
            if not sep:
                self._refuse(name, text)
            try:
                return self.check(name, (int(first) if first else 0, int(last) if last else None))
            except ValueError:
                self._refuse(name, text)
        if self.kind == "phase":
            return self.check(name, text if text == "auto" else self._int_text(name, text))
        if text.startswith("["):  # regions, fits: JSON
            try:
                return self.check(name, json.loads(text))
            except (json.JSONDecodeError, RecursionError):
                self._refuse(name, text)
        if self.kind in ("regions", "fits"):  # rectangles or fits separated by ';'
            return self.check(name, [self._numbers(name, part) for part in text.split(";") if part.strip()])
        return self.check(name, self._numbers(name, text))

    def _int_text(self, name: str, text: str) -> int:
        try:
            return int(text)
        except ValueError:
            self._refuse(name, text)

    def _numbers(self, name: str, text: str) -> list[float]:
        """Comma-separated numbers, e.g. ``X0,Y0,X1,Y1``."""
        try:
            return [float(v) for v in text.split(",")]
        except ValueError:
            self._refuse(name, text)

    def to_text(self, value: Any) -> str:
        """``value`` as :meth:`from_text` reads it back."""
        if value is None:
            return "none"
        if self.kind == "frames":
            first, last = value
            return f"{first}:{'' if last is None else last}"
        if self.kind in ("region", "regions", "fits"):
            return json.dumps(jsonable(value))
        if self.kind == "float":
            return repr(float(value))
        return str(value).lower() if self.kind == "bool" else str(value)


def _shown(number: float) -> str:
    """A range's end as a user reads it: ``%g``, or in full a whole number that ``%g`` would round."""
    if float(number).is_integer() and float(f"{number:g}") != number:
        return str(int(number))
    return f"{number:g}"


def jsonable(value: Any) -> Any:
    """``value`` as JSON holds it: dicts, tuples as lists, numpy scalars as Python's, NaN and inf as null."""
    if isinstance(value, Mapping):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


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
        None, "float", "calibration", "--pixel-size", "pixel size (nm)", "calibration",
        "camera pixel pitch in the object plane (default: from the file's metadata)",
        unit="nm", low=0.1, high=1e5, optional=True)
    pixel_size_uncertainty_nm: float = parameter(
        0.0, "float", "calibration", "--pixel-size-uncertainty", "pixel size unc. (nm)", "calibration",
        "standard uncertainty of the pixel pitch, propagated into displacements", unit="nm", low=0.0, high=1e4)
    camera_offset_adu: float | None = parameter(
        None, "float", "calibration", "--camera-offset", "camera offset (ADU)", "calibration",
        "camera offset: photons = (ADU - offset) / gain (none: uncalibrated, 0)", unit="ADU", low=-1e9, high=1e9,
        optional=True)
    camera_gain_adu_per_photon: float | None = parameter(
        None, "float", "calibration", "--camera-gain", "camera gain (ADU/photon)", "calibration",
        "camera gain: photons = (ADU - offset) / gain (none: uncalibrated, 1; photons and precision are then "
        "in ADU and the precision is not reported)", unit="ADU/photon", low=0.0, high=1e6, low_open=True,
        optional=True)
    channel: str = parameter(
        "auto", "choice", "calibration", "--channel", "channel", "calibration",
        "channel of an RGB stack (auto: green)", choices=("auto", "gray", "red", "green", "blue"))

    # detection (Step 1) ----------------------------------------------------------------------
    threshold: str = parameter(
        "local", "choice", "detection", "--threshold", "threshold", "detect",
        "local: each particle's own quarter height above the local background, candidates by significance; "
        "global: the paper's one t = b + (m - b) / k per frame", choices=("local", "global"))
    significance: float = parameter(
        6.0, "float", "detection", "--significance", "significance (SD)", "detect",
        "local threshold: candidates stand this many noise SDs above the local background (3 x 3 mean)",
        low=1.0, high=1e3)
    background_tile_px: int = parameter(
        32, "int", "detection", "--background-tile", "background tile (px)", "detect",
        "local threshold: the background and its noise are medians over tiles of this size", unit="px",
        low=4, high=4096)
    k: float = parameter(
        4.0, "float", "detection", "--k", "k", "detect",
        "threshold constant: t = b + (m - b) / k (the paper's 4)", low=1.0, high=1e3, low_open=True)
    min_area: int = parameter(
        9, "int", "detection", "--min-area", "min area (px)", "detect",
        "area opening: keep connected components of at least this many pixels", unit="px", low=1, high=1e6)
    connectivity: int = parameter(
        8, "choice", "detection", "--connectivity", "connectivity", "detect",
        "neighbourhood of the connected components", choices=(8, 4))
    background: str = parameter(
        "median", "choice", "detection", "--background", "background", "detect",
        "how the frame's background b is estimated (global threshold; the local one takes tile medians)",
        choices=("median", "mean", "mode"))
    absolute_threshold: float | None = parameter(
        None, "float", "detection", "--absolute-threshold", "absolute threshold", "detect",
        "one threshold in the frame's units for the whole frame instead of k (none: use k)", low=-1e12, high=1e12,
        optional=True)
    margin_px: int | None = parameter(
        None, "int", "detection", "--margin", "margin (px)", "detect",
        "pixels added around each ROI, clipped at the frame edge (none: 1.2 sigma of each particle, which "
        "takes the box to about +-2.9 sigma; the paper's tight box is 0)", unit="px", low=0, high=1000,
        optional=True)
    exclude_edge: bool = parameter(
        False, "bool", "detection", "--exclude-edge", "exclude edge ROIs", "detect",
        "drop ROIs whose component touches the frame edge (otherwise kept and flagged)")
    hot_pixel_factor: float | None = parameter(
        4.0, "float", "detection", "--hot-pixel-factor", "hot pixel factor", "detect",
        "global threshold: a pixel this many times higher above b than its brightest neighbour is hot and "
        "does not set m (none: the plain maximum); the local threshold has no m to lift",
        low=1.0, high=1e6, low_open=True, optional=True)

    # fit (Steps 2-3) -------------------------------------------------------------------------
    estimator: str = parameter(
        "lsq", "choice", "fit", "--estimator", "estimator", "fit",
        "least squares (the paper's), weighted least squares or Poisson maximum likelihood",
        choices=("lsq", "wlsq", "mle"))
    psf: str = parameter(
        "gaussian", "choice", "fit", "--psf", "PSF", "fit",
        "the paper's Gaussian of eq. (3) or a pixel-integrated Gaussian", choices=("gaussian", "integrated"))
    xtol: float = parameter(
        1e-6, "float", "fit", "--xtol", "xtol", "fit",
        "LM stops when a step changes every parameter by at most this, relative", low=0.0, high=0.1, low_open=True)
    ftol: float = parameter(
        1e-6, "float", "fit", "--ftol", "ftol", "fit",
        "LM stops when the objective's relative reduction is at most this", low=0.0, high=0.1, low_open=True)
    max_iterations: int = parameter(
        100, "int", "fit", "--max-iterations", "max iterations", "fit",
        "LM iterations before a fit is reported as max_iterations", low=1, high=1e5)
    frames: tuple[int, int | None] | None = parameter(
        None, "frames", "fit", "--frames", "frames (first:last)", "fit",
        "frame range FIRST:LAST, Python-style (none: all frames)", optional=True)
    saturation_adu: float | None = parameter(
        None, "float", "fit", "--saturation", "saturation (ADU)", "fit",
        "pixels at or above this are saturated (none: the integer type's maximum, and flat tops at 2^bits - 1)",
        unit="ADU", low=-1e12, high=1e12, optional=True)
    sigma_tolerance: float = parameter(
        0.5, "float", "fit", "--sigma-tolerance", "sigma tolerance", "fit",
        "flag fits whose sigma differs from the frame's median sigma by more than this fraction",
        low=0.0, high=100.0, low_open=True)
    merged_area_factor: float = parameter(
        2.0, "float", "fit", "--merged-area-factor", "merged area factor", "fit",
        "flag ROIs whose component is this many times the frame's median component area",
        low=1.0, high=1e4, low_open=True)
    batch_frames: int = parameter(
        64, "int", "fit", "--batch-frames", "batch (frames)", "fit",
        "frames whose ROIs are fitted in one batch (speed only; results do not depend on it)",
        low=1, high=1e5)

    # analysis (tracks, registration, steps, statistics) -------------------------------------
    frames_per_position: int = parameter(
        2, "int", "analysis", "--frames-per-position", "frames per position", "trajectory",
        "images taken at each actuator position", low=1, high=1000)
    phase: str | int = parameter(
        "auto", "phase", "analysis", "--phase", "phase", "trajectory",
        "index of the first frame of the first position (auto: the phase whose rests move least)")
    device_roi: tuple | None = parameter(
        None, "region", "analysis", "--device-roi", "device region (px)", "constellation",
        "rectangle X0,Y0,X1,Y1 (or polygon) holding the device, on the frame of --roi-frame (none: automatic)",
        unit="px", optional=True)
    reference_rois: tuple = parameter(
        (), "regions", "analysis", "--reference-roi", "reference regions (px)", "constellation",
        "rectangles (or polygons) holding stationary reference particles, on the frame of --roi-frame "
        "(repeatable)", unit="px")
    roi_frame: int | None = parameter(
        None, "int", "analysis", "--roi-frame", "regions drawn on frame", "constellation",
        "frame whose particle positions the device and reference regions are drawn on (none: each track's "
        "first position); a track not found on it is taken where it is on its nearest frame",
        low=0, optional=True)
    reference_correction: str = parameter(
        "auto", "choice", "analysis", "--reference-correction", "reference correction", "trajectory",
        "remove the references' translation only, or their rotation too (rigid); auto: rigid only when their "
        "rotation is significant against its own noise", choices=("auto", "translation", "rigid"))
    weighting: str = parameter(
        "inverse_variance", "choice", "analysis", "--weighting", "weighting", "trajectory",
        "registration weights: each particle by its track's precision (inverse variance), or none (the "
        "paper's plain centroid)", choices=("inverse_variance", "none"))
    max_link_distance_nm: float = parameter(
        500.0, "float", "analysis", "--max-link-distance", "max link distance (nm)", "trajectory",
        "furthest a particle may move between frames and still be linked", unit="nm", low=0.0, high=1e6,
        low_open=True)
    mode: str = parameter(
        "auto", "choice", "analysis", "--mode", "mode", "trajectory",
        "actuator: label steps and rests of a device; stability: no device, the stage's drift, jitter and Allan "
        "deviation from the still sample; auto: stability when no region is drawn and nothing moves as a device",
        choices=("auto", "actuator", "stability"))
    frame_interval_s: float | None = parameter(
        None, "float", "analysis", "--frame-interval", "frame interval (s)", "trajectory",
        "time between frames, for drift rates per minute and the Allan deviation's time axis (none: frames only)",
        unit="s", low=0.0, high=1e6, low_open=True, optional=True)
    first_n: int = parameter(
        100, "int", "analysis", "--first-n", "first N steps", "trajectory",
        "also report step statistics of the first N steps", low=1, high=1e9)
    transient_fraction: float = parameter(
        0.5, "float", "analysis", "--transient-fraction", "transient fraction", "trajectory",
        "a transient is a run of steps below this fraction of the median step", low=0.0, high=1.0,
        low_open=True, high_open=True)
    transient_min_steps: int = parameter(
        2, "int", "analysis", "--transient-min-steps", "transient min. steps", "trajectory",
        "shortest run of small steps that counts as a transient", low=1, high=1e6)
    excluded_fits: tuple = parameter(
        (), "fits", "analysis", "--exclude-fit", "excluded fits", "inspector",
        "fits left out of the analysis, each FRAME,ROI_X0,ROI_Y0,ROI_X1,ROI_Y1 (repeatable)")

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, f.metadata["spec"].check(f.name, getattr(self, f.name)))
        if self.phase != "auto" and not self.phase < self.frames_per_position:
            raise InputError(f"phase = {self.phase}: expected auto or a frame index from 0 to "
                             f"{self.frames_per_position - 1} (frames_per_position = {self.frames_per_position})")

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
    def from_mapping(cls, values: Mapping[str, Any], groups: Iterable[str] = GROUPS, where: str = "",
                     base: Parameters | None = None) -> Parameters:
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
                raise InputError(f"{prefix}unknown parameter {key!r}{scope}; {hint}")
        try:
            return dataclasses.replace(base or cls(), **dict(values))
        except InputError as error:
            raise InputError(f"{prefix}{error}") from None

    def to_dict(self, groups: Iterable[str] = GROUPS) -> dict[str, Any]:
        """The fields of these groups as JSON writes them (tuples as lists)."""
        return {name: jsonable(getattr(self, name)) for name in self.names(groups)}

    def changed(self) -> dict[str, Any]:
        """The fields that differ from their defaults."""
        default = type(self)()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)}


def spec_of(name: str) -> Spec:
    """The :class:`Spec` of a field of :class:`Parameters`."""
    for f in fields(Parameters):
        if f.name == name:
            return f.metadata["spec"]
    raise KeyError(name)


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
        text = Path(path).read_bytes().decode("utf-8")
        values = json.loads(text)
    except OSError as error:
        raise InputError(f"{path}: cannot be read ({error.strerror or error}); check the path") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (not UTF-8); give a JSON parameter file") from None
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deeply; give a flat JSON object of parameters") from None
    except json.JSONDecodeError as error:
        raise InputError(f"{path}: not valid JSON ({error.msg} at line {error.lineno}); "
                         "give a JSON object of parameter names and values") from None
    summary = isinstance(values, dict) and isinstance(values.get("parameters"), dict)
    if summary:
        values = values["parameters"]  # a summary.json
    if not isinstance(values, dict):
        raise InputError(f"{path}: give a JSON object of parameter names and values")
    values = {k: v for k, v in values.items() if k not in RECORDED_KEYS}
    for key, value in values.items():  # a summary writes NaN as null
        if summary and value is None and key in Parameters.names() and not spec_of(key).optional:
            raise InputError(f"{path}: {key} is null in this summary's parameters (a value that was not a "
                             f"number when it was written); give {key} {spec_of(key).expected()} or remove it")
    Parameters.from_mapping(values, where=str(path))  # every key and value checked
    return values
