"""Localization tables from other tools as input: ThunderSTORM CSV and Picasso HDF5.

Many labs localize with ThunderSTORM (ImageJ) or Picasso. :func:`read_localization_table`
turns their tables into ours (the columns of :data:`~napari_mems_kin.localization.schema.LOCALIZATION_COLUMNS`,
then ``x_se_px, y_se_px, x_se_nm, y_se_nm, sigma_nm``), so that the analysis after localization
(:func:`~napari_mems_kin.pipeline.analyze_table`, i.e. :func:`~napari_mems_kin.pipeline.analyze_localizations`)
runs on them unchanged, weighted by the tool's own uncertainties.

Conventions (ours): frames 0-based; ``x_px`` the column and ``y_px`` the row, 0-based, the
centre of pixel (row i, column j) at ``(y_px, x_px) = (i, j)``; ``x_nm = x_px * pixel_size_nm``.

* ThunderSTORM numbers frames from 1 (ImageJ's slice number) and puts the image's corner at 0:
  the centre of pixel column j is at x = j + 0.5 px (its fitters add ``xInt + 0.5`` to the
  sub-image position, ``MultipleLocationsImageFitting.java``). So ``frame = frame - 1`` and
  ``x_px = x [px] - 0.5 = x [nm] / pixel_size_nm - 0.5``.
* Picasso numbers frames from 0 and puts pixel centres at integers, as we do (its spot grid is
  ``arange(-half, half + 1)`` about the centre pixel, ``x = theta_x + x_centre``, ``gausslq.py``):
  no offset; ``x`` and ``y`` are in pixels, the pixel size is the YAML's ``Pixelsize`` (nm).

Pure: no Qt, no napari.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputError
from ..localization.schema import LOCALIZATION_COLUMNS
from ..untrusted import read_text_file, safe_yaml_documents, shown
from .files import available_memory_bytes, file_sha256, format_bytes

__all__ = [
    "PICASSO",
    "PICASSO_DTYPE",
    "TABLE_COLUMNS",
    "THUNDERSTORM",
    "LocalizationTable",
    "is_localization_table",
    "read_localization_table",
    "read_thunderstorm_positions",
    "read_thunderstorm_values",
    "thunderstorm_protocol_path",
    "thunderstorm_protocol_pixel_size",
    "write_picasso_hdf5",
    "write_thunderstorm_csv",
]

THUNDERSTORM = "thunderstorm"
PICASSO = "picasso"

#: The columns of a table read: the contract's, then the uncertainties and the PSF width in nm.
TABLE_COLUMNS = LOCALIZATION_COLUMNS + ["x_se_px", "y_se_px", "x_se_nm", "y_se_nm", "sigma_nm"]

_INT_COLUMNS = ("frame", "roi_x0", "roi_y0", "roi_x1", "roi_y1")
_CSV_SUFFIXES = (".csv",)
_HDF5_SUFFIXES = (".hdf5", ".h5")
#: ThunderSTORM's length units (MoleculeDescriptor.Units) in nm; ``px`` needs the pixel size.
_LENGTH_NM = {"nm": 1.0, "um": 1000.0, "µm": 1000.0, "μm": 1000.0, "px": None}
#: What Java's DecimalFormat and others write for a missing value.
_NAN_TOKENS = {"", "nan", "NaN", "NAN", "\ufffd", "null", "NA"}
#: What the analysis holds per frame of a stack (poses, their covariances, the frame index ...),
#: bytes: a table's frame numbers and Frames are refused when the frames they mean would not fit
BYTES_PER_FRAME = 2048
#: No table's frame numbers go this far (and int64 casts stay exact below it)
MAX_FRAMES = 2**40
#: The largest position or width in px, and in nm: a camera's field is a few thousand px
MAX_POSITION_PX = 1e7
#: The most localizations one frame may hold
MAX_PER_FRAME = 100_000
#: What a table's row costs as it is read and analysed, bytes (our table's columns, their copies)
BYTES_PER_ROW = 1024
#: What a CSV row costs while it is parsed, per byte of the file (Python's lists of strings)
CSV_BYTES_PER_FILE_BYTE = 40
#: Picasso's ``locs`` fields as ``picasso.gausslq.locs_from_fits`` writes them (a 2-D fit).
PICASSO_DTYPE = [
    ("frame", "u4"),
    ("x", "f4"),
    ("y", "f4"),
    ("photons", "f4"),
    ("sx", "f4"),
    ("sy", "f4"),
    ("bg", "f4"),
    ("lpx", "f4"),
    ("lpy", "f4"),
    ("ellipticity", "f4"),
    ("net_gradient", "f4"),
]


@dataclass(frozen=True, eq=False)
class LocalizationTable:
    """A localization table read from another tool, in our format.

    Attributes
    ----------
    table : DataFrame
        One row per localization, the columns :data:`TABLE_COLUMNS`: ``frame`` (0-based int64),
        ``x_px, y_px`` (pixel centres at integers), ``x_nm, y_nm``, ``sigma_px, sigma_nm``,
        ``amplitude`` (photons / (2 pi sigma_px^2)), ``photons``, ``offset`` and
        ``background_photons`` (per pixel), ``precision_nm``, ``x_se_nm, y_se_nm, x_se_px,
        y_se_px`` (the tool's own uncertainties), ``roi_x0 .. roi_y1`` (int64, a box of half-width
        ``max(2, ceil(3 sigma_px))`` px about the rounded centre, end exclusive, so that every fit
        has a stable key), ``status`` ``"converged"``; float64 throughout, NaN where the tool
        gives no value (``ssr``, ``rms``, ``iterations`` unless it does).
    pixel_size_nm : float
        Pixel pitch in the object plane, nm.
    n_frames : int
        Frames of the acquisition (Picasso: the YAML's ``Frames``; ThunderSTORM: the last frame).
    frame_index : ndarray, (n_frames,) int64
        ``arange(n_frames)``: the frames analysed.
    format : {"thunderstorm", "picasso"}
    provenance : dict
        JSON-ready: ``file`` (and ``yaml``), ``format``, ``columns`` (the tool's column -> ours),
        ``unused_columns``, ``conversions`` (each unit or origin change, in words),
        ``frame_offset`` (added to the tool's frame numbers), ``pixel_size_source``,
        ``yaml_keys`` (Picasso: the keys used and their values), ``sha256`` of each file.
    sha256 : str
        SHA-256 of the file's bytes (Picasso: of the HDF5's bytes then the YAML's).
    path : str
        The table's file.
    """

    table: pd.DataFrame
    pixel_size_nm: float
    n_frames: int
    frame_index: np.ndarray
    format: str
    provenance: dict = field(default_factory=dict)
    sha256: str = ""
    path: str = ""


# ---------------------------------------------------------------- recognising the files


def _split_header(line: str) -> list[str]:
    """The names of a CSV header line, quotes (", ', `) removed, as ThunderSTORM's reader does."""
    names = []
    for item in line.strip().lstrip("\ufeff").split(","):
        item = item.strip()
        if len(item) >= 2 and item[0] == item[-1] and item[0] in "\"'`":
            item = item[1:-1]
        names.append(item.strip())
    return names


_LABEL = re.compile(r"^(?P<name>[^\[\]]+?)\s*(?:\[(?P<unit>[^\[\]]*)\])?$")


def _parse_label(label: str) -> tuple[str, str | None]:
    """``"x [nm]"`` -> ``("x", "nm")``; ``"frame"`` -> ``("frame", None)``."""
    match = _LABEL.match(label.strip())
    if not match:
        return label.strip(), None
    unit = match.group("unit")
    return match.group("name").strip(), unit.strip() if unit is not None else None


def _thunderstorm_header(path: Path) -> list[str] | None:
    """The header's labels if the file's first line is a ThunderSTORM header, else None."""
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            line = handle.readline(1 << 16)
    except OSError:
        return None
    labels = _split_header(line)
    parsed = dict(_parse_label(label) for label in labels)
    if "frame" not in parsed or "x" not in parsed or "y" not in parsed:
        return None
    if parsed["x"] not in _LENGTH_NM or parsed["y"] not in _LENGTH_NM:
        return None
    return labels


def is_localization_table(path) -> bool:
    """Whether ``path`` is a localization table that :func:`read_localization_table` reads.

    A ThunderSTORM CSV is recognised by its header (``frame`` and ``x``, ``y`` with a length
    unit in brackets: ``x [nm]``, ``x [px]``, ``x [um]``), not by its suffix alone; a Picasso
    file is an ``.hdf5``/``.h5`` holding a ``locs`` dataset. Never raises.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        return False
    if suffix in _CSV_SUFFIXES:
        return _thunderstorm_header(path) is not None
    if suffix in _HDF5_SUFFIXES:
        try:
            import h5py

            with h5py.File(path, "r") as handle:
                return isinstance(handle.get("locs"), h5py.Dataset)
        except (OSError, ValueError):
            return False
    return False


# ---------------------------------------------------------------- reading


def _check_pixel_size(pixel_size_nm, where: str) -> float:
    try:
        if isinstance(pixel_size_nm, (bool, np.bool_)):  # YAML's true is not 1 nm
            raise TypeError
        value = float(pixel_size_nm)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{where} {shown(pixel_size_nm)} is not a number; give {{pixel_size_nm}} NM") from None
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{where} {value:g} nm is not a positive pixel size; give {{pixel_size_nm}} NM")
    return value


def _roi_boxes(x_px: np.ndarray, y_px: np.ndarray, sigma_px: np.ndarray) -> dict[str, np.ndarray]:
    """Boxes of half-width ``max(2, ceil(3 sigma_px))`` about the rounded centre (end exclusive,
    clipped at 0), so that each fit has a key ``(frame, roi_x0, roi_y0, roi_x1, roi_y1)``."""
    with np.errstate(invalid="ignore"):
        half = np.where(np.isfinite(sigma_px), np.ceil(3.0 * np.abs(sigma_px)), 2.0)
    half = np.maximum(half, 2.0).astype(np.int64)
    cx = np.rint(x_px).astype(np.int64)
    cy = np.rint(y_px).astype(np.int64)
    return {
        "roi_x0": np.maximum(cx - half, 0),
        "roi_y0": np.maximum(cy - half, 0),
        "roi_x1": cx + half + 1,
        "roi_y1": cy + half + 1,
    }


def _our_table(
    frame: np.ndarray,
    x_px: np.ndarray,
    y_px: np.ndarray,
    sigma_px: np.ndarray,
    photons: np.ndarray,
    background: np.ndarray,
    x_se_px: np.ndarray,
    y_se_px: np.ndarray,
    precision_nm: np.ndarray,
    pixel_size_nm: float,
    iterations: np.ndarray | None = None,
    se_nm: tuple[np.ndarray, np.ndarray] | None = None,
) -> pd.DataFrame:
    """Our localization table from the tool's values (all float64 but ``frame``); ``se_nm``, if
    the tool gives the standard errors in nm, is taken as it is (not ``x_se_px * a``)."""
    n = len(frame)
    nan = np.full(n, np.nan)
    a = float(pixel_size_nm)
    with np.errstate(invalid="ignore", divide="ignore"):
        amplitude = photons / (2.0 * np.pi * sigma_px**2)
    table = pd.DataFrame(
        {
            "frame": frame.astype(np.int64),
            "x_px": x_px,
            "y_px": y_px,
            "amplitude": amplitude,
            "sigma_px": sigma_px,
            "offset": background,
            "ssr": nan,
            "rms": nan.copy(),
            "iterations": nan.copy() if iterations is None else iterations,
            "status": np.full(n, "converged", dtype=object),
            "x_nm": x_px * a,
            "y_nm": y_px * a,
            "photons": photons,
            "background_photons": background.copy(),
            "precision_nm": precision_nm,
            **_roi_boxes(x_px, y_px, sigma_px),
            "x_se_px": x_se_px,
            "y_se_px": y_se_px,
            "x_se_nm": x_se_px * a if se_nm is None else se_nm[0],
            "y_se_nm": y_se_px * a if se_nm is None else se_nm[1],
            "sigma_nm": sigma_px * a,
        }
    )
    for name in TABLE_COLUMNS:
        if name not in _INT_COLUMNS and name != "status":
            table[name] = table[name].astype(np.float64)
    return table[TABLE_COLUMNS]


def _check_frame_count(n_frames: float, where: str, what: str) -> None:
    """Refuse a stack of ``n_frames`` frames whose per-frame tables would not fit in memory (each
    frame costs the analysis :data:`BYTES_PER_FRAME`), before anything of that length is made."""
    need = float(n_frames) * BYTES_PER_FRAME
    available = available_memory_bytes()
    if n_frames >= MAX_FRAMES or (available is not None and need > available):
        room = f"the {format_bytes(available)} available here" if available is not None else "memory"
        raise InputError(
            f"{where}: {what} means {float(n_frames):.4g} frames (about {format_bytes(need)} to analyse their "
            f"poses), more than fit in {room}; check the file's frame numbers"
        )


def _check_frames(frames: np.ndarray, first: int, where: str, line_of) -> np.ndarray:
    """Whole, non-negative (0-based) frame numbers as int64, as many as fit in memory and none
    holding more localizations than a field has (:func:`_check_density`); ``first`` is the tool's
    first frame."""
    bad = ~np.isfinite(frames) | (frames != np.round(frames))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{where}: {line_of(i)} has frame {frames[i]!r}, not a whole number; frames must be whole numbers"
        )
    low = frames < first
    if low.any():
        i = int(np.flatnonzero(low)[0])
        raise InputError(
            f"{where}: {line_of(i)} has frame {frames[i]:g}, below the first frame {first} (the tool "
            f"numbers frames from {first}); correct or remove it"
        )
    last = int(np.argmax(frames))
    _check_frame_count(frames[last] - first + 1, where, f"{line_of(last)} has frame {frames[last]:.6g}, which")
    frame = frames.astype(np.int64) - first
    _check_density(frame, where)
    return frame


def _check_range(values: np.ndarray, name: str, limit: float, unit: str, where: str, line_of) -> None:
    """Refuse a value beyond ``limit`` (a position or width no camera has) before it is cast to pixels."""
    with np.errstate(invalid="ignore"):
        beyond = np.abs(values) > limit
    if beyond.any():
        i = int(np.flatnonzero(beyond)[0])
        raise InputError(
            f"{where}: {line_of(i)} has {name} {values[i]:.6g} {unit}, beyond {limit:g} {unit} (no camera is "
            "that large); correct or remove it"
        )


def _check_density(frame: np.ndarray, where: str) -> None:
    """Refuse a frame holding more localizations than a sparse field of particles has."""
    counts = np.bincount(frame) if len(frame) else np.zeros(1, np.int64)
    worst = int(np.argmax(counts))
    if counts[worst] > MAX_PER_FRAME:
        raise InputError(
            f"{where}: frame {worst} holds {int(counts[worst])} localizations, more than {MAX_PER_FRAME} (a "
            "kinematics table holds a few to a few hundred particles a frame); give the table of one device's field"
        )


def _check_finite(values: np.ndarray, name: str, where: str, line_of) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{where}: {line_of(i)} has no finite {name} ({values[i]!r}); every localization needs a "
            "position: correct or remove it"
        )


def thunderstorm_protocol_path(path) -> Path:
    """The measurement protocol ThunderSTORM saves beside an exported table: ``<stem>-protocol.txt``
    (``ImportExportPlugIn.getProtocolFilePath``)."""
    path = Path(path)
    return path.with_name(path.stem + "-protocol.txt")


def thunderstorm_protocol_pixel_size(path) -> float | None:
    """The pixel size, nm, of ThunderSTORM's camera setup in the protocol beside the table at
    ``path`` (its JSON's ``cameraSettings.pixelSize``), or None if there is none or it cannot be
    read. Never raises."""
    import json

    protocol = thunderstorm_protocol_path(path)
    if not protocol.is_file():  # none, or a FIFO or device that would block or never end
        return None
    try:
        text = read_text_file(protocol, "ThunderSTORM protocol")
        settings = json.loads(text[text.index("{") :]).get("cameraSettings", {})
        value = settings["pixelSize"]
        if isinstance(value, bool):  # JSON's true is not 1 nm
            return None
        value = float(value)
    except (InputError, ValueError, KeyError, TypeError, AttributeError, OverflowError, RecursionError):
        return None
    return value if math.isfinite(value) and value > 0 else None


def read_thunderstorm_values(path) -> tuple[dict[str, np.ndarray], dict[str, str | None], list[str], np.ndarray]:
    """A ThunderSTORM CSV's columns as float64, as the file gives them (no unit converted).

    Returns
    -------
    values : dict of str to ndarray, (N,) float64
        By the column's name without its unit (``"x"`` for ``"x [nm]"``); NaN where empty.
    units : dict of str to str or None
        Each name's unit (``"nm"``), None for unitless columns.
    labels : list of str
        The header's labels as written.
    lines : ndarray, (N,) int64
        Each row's line in the file (1 is the header; blank lines are skipped).

    Raises
    ------
    InputError
        For a header that is not ThunderSTORM's, a repeated column, a malformed or empty table,
        or a value that is not a number (naming its row and column).
    """
    path = Path(path)
    where = str(path)
    labels = _thunderstorm_header(path)
    if labels is None:
        raise InputError(
            f'{where}: the first line is not a ThunderSTORM header (it needs "frame", "x [nm]" and '
            '"y [nm]", or x, y in [px] or [um]); export the results table from ThunderSTORM as CSV'
        )
    parsed = [_parse_label(label) for label in labels]
    names = [name for name, _ in parsed]
    duplicated = sorted({name for name in names if names.count(name) > 1})
    if duplicated:
        raise InputError(f"{where}: the header names {', '.join(duplicated)} more than once; keep one of each")
    available = available_memory_bytes()
    size = path.stat().st_size
    if available is not None and size * CSV_BYTES_PER_FILE_BYTE > available:
        raise InputError(
            f"{where}: {format_bytes(size)} of CSV, about {format_bytes(size * CSV_BYTES_PER_FILE_BYTE)} to read, more "
            f"than the {format_bytes(available)} available here; give the table of one device's field"
        )
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        with open(path, newline="", encoding="utf-8", errors="replace") as handle:
            reader = csv.reader(handle, skipinitialspace=True)
            next(reader, None)  # the header, read above
            for row in reader:
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue  # a blank line
                if len(row) != len(labels):
                    raise InputError(
                        f"{where}: not a well-formed CSV: line {reader.line_num} has {len(row)} fields, "
                        f"the header {len(labels)}; every row needs one value per column"
                    )
                rows.append(row)
                lines.append(reader.line_num)
    except csv.Error as error:
        raise InputError(f"{where}: not a well-formed CSV ({error}); export it again from ThunderSTORM") from None
    except OSError as error:
        raise InputError(f"{where}: cannot be read ({error.strerror or error}); check the path") from None
    if not rows:
        raise InputError(f"{where}: the table has a header but no localizations; export a table with rows")
    line_numbers = np.asarray(lines, dtype=np.int64)

    def line_of(i: int) -> str:
        return f"row {i + 1} (line {line_numbers[i]})"

    values: dict[str, np.ndarray] = {}
    for j, (label, (name, _)) in enumerate(zip(labels, parsed)):
        text = pd.Series([row[j] for row in rows], dtype=object).astype(str).str.strip()
        missing = text.isin(_NAN_TOKENS)
        number = pd.to_numeric(text.where(~missing, "nan"), errors="coerce").to_numpy(np.float64)
        wrong = np.isnan(number) & ~missing.to_numpy()
        if wrong.any():
            i = int(np.flatnonzero(wrong)[0])
            raise InputError(
                f"{where}: {line_of(i)} has {text.iloc[i]!r} in column {label!r}, not a number; "
                "correct or remove that row"
            )
        values[name] = number
    return values, {name: unit for name, unit in parsed}, labels, line_numbers


def _rows_of(lines: np.ndarray):
    """``line_of(i)``: how a message names row ``i`` of a CSV whose rows are on ``lines``."""

    def line_of(i: int) -> str:
        return f"row {i + 1} (line {lines[i]})"

    return line_of


def read_thunderstorm_positions(path) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, str]:
    """A ThunderSTORM CSV's localizations where no pixel size is known: frames 0-based, and the
    positions as the file gives them, checked as :func:`read_localization_table` checks them.

    Returns
    -------
    values : dict of str to ndarray
        The file's columns, as :func:`read_thunderstorm_values` gives them.
    frame : ndarray, (N,) int64
        ThunderSTORM's 1-based frame minus 1.
    x, y : ndarray, (N,) float64
        In nm for a table in nm or um; in px for a table in px, less 0.5 (our pixel centres).
    unit : {"nm", "px"}
        The unit of ``x`` and ``y``.

    Raises
    ------
    InputError
        As :func:`read_thunderstorm_values`; for a frame that is not a whole number or is below 1, a
        position that is not finite, or x and y in a length and in px.
    """
    path = Path(path)
    where = str(path)
    values, units, _, lines = read_thunderstorm_values(path)
    line_of = _rows_of(lines)
    frame = _check_frames(values["frame"], 1, where, line_of)
    in_px = [_LENGTH_NM[units[axis]] is None for axis in ("x", "y")]
    if in_px[0] != in_px[1]:
        raise InputError(f"{where}: x is in [{units['x']}] but y in [{units['y']}]; export both in nm")
    position = {}
    for axis in ("x", "y"):
        _check_finite(values[axis], axis, where, line_of)
        # px: our pixel centres (less 0.5); nm, um: nm as written
        position[axis] = values[axis] - 0.5 if in_px[0] else values[axis] * _LENGTH_NM[units[axis]]
        limit, unit = (MAX_POSITION_PX, "px") if in_px[0] else (MAX_POSITION_PX * 1e4, "nm")  # pixels to 10 um
        _check_range(position[axis], axis, limit, unit, where, line_of)
    return values, frame, position["x"], position["y"], "px" if in_px[0] else "nm"


def _read_thunderstorm(path: Path, pixel_size_nm: float | None) -> LocalizationTable:
    where = str(path)
    values, units, labels, lines = read_thunderstorm_values(path)
    parsed = [_parse_label(label) for label in labels]
    line_of = _rows_of(lines)
    protocol = thunderstorm_protocol_path(path)
    protocol_nm = thunderstorm_protocol_pixel_size(path) if pixel_size_nm is None else None  # read only if needed
    if pixel_size_nm is not None:
        a = _check_pixel_size(pixel_size_nm, "{pixel_size_nm}")
        source = "given (pixel_size_nm)" + (f", over {protocol.name}'s" if protocol.is_file() else "")
    elif protocol_nm is not None:
        a = _check_pixel_size(protocol_nm, f"{protocol}: its cameraSettings.pixelSize")
        source = f"{protocol.name}: cameraSettings.pixelSize"
    else:
        raise InputError(
            f"{where}: a ThunderSTORM table carries no pixel size (and no {protocol.name} beside it "
            "gives one), and its positions need one to become pixels; give {pixel_size_nm} NM (the camera "
            "pixel pitch in the object plane, as set in ThunderSTORM's camera setup)"
        )

    def length_nm(name: str) -> float:
        """nm per unit of column ``name`` (``px``: the pixel size)."""
        unit = units.get(name)
        if unit not in _LENGTH_NM:
            raise InputError(
                f"{where}: column {name!r} has unit [{unit}], not nm, um or px; export it from ThunderSTORM in nm"
            )
        scale = _LENGTH_NM[unit]
        return a if scale is None else scale

    frame = _check_frames(values["frame"], 1, where, line_of)
    conversions = ["frame: ThunderSTORM's 1-based frame minus 1 (ours is 0-based)"]
    centre = {}
    for axis in ("x", "y"):
        _check_finite(values[axis], axis, where, line_of)
        scale = length_nm(axis)
        _check_range(values[axis] * scale / a, axis, MAX_POSITION_PX, "px", where, line_of)
        centre[axis] = values[axis] * scale / a - 0.5
        conversions.append(
            f"{axis}_px = {axis} [{units[axis]}] * {scale:g} nm / {a:g} nm - 0.5 (ThunderSTORM puts "
            f"the image's corner at 0, so pixel 0's centre at 0.5 px; ours is at 0); "
            f"{axis}_nm = {axis}_px * {a:g}"
        )
    n = len(frame)
    nan = np.full(n, np.nan)
    columns = {"frame": "frame", "x": "x_px, x_nm", "y": "y_px, y_nm"}
    if "sigma" in values:
        sigma_px = values["sigma"] * length_nm("sigma") / a
        _check_range(sigma_px, "sigma", MAX_POSITION_PX, "px", where, line_of)
        columns["sigma"] = "sigma_px, sigma_nm"
        conversions.append(f"sigma_px = sigma [{units['sigma']}] / pixel size")
    else:
        sigma_px = nan.copy()
    photons = values.get("intensity", nan.copy())
    if "intensity" in values:
        columns["intensity"] = "photons (amplitude = photons / (2 pi sigma_px^2))"
    background = values.get("offset", nan.copy())
    if "offset" in values:
        columns["offset"] = "offset, background_photons"
    uncertainty_name = next((name for name in ("uncertainty", "uncertainty_xy") if name in values), None)
    if uncertainty_name is not None:
        uncertainty_nm = values[uncertainty_name] * length_nm(uncertainty_name)
        columns[uncertainty_name] = "precision_nm, x_se_nm, y_se_nm (x_se_px, y_se_px = / pixel size)"
        conversions.append(
            f"precision_nm = x_se_nm = y_se_nm = {uncertainty_name} [{units[uncertainty_name]}] "
            "(ThunderSTORM's lateral uncertainty, Thompson et al. 2002 / Mortensen et al. 2010)"
        )
    else:
        uncertainty_nm = nan.copy()
    table = _our_table(
        frame,
        centre["x"],
        centre["y"],
        sigma_px,
        photons,
        background,
        uncertainty_nm / a,
        uncertainty_nm / a,
        uncertainty_nm,
        a,
        se_nm=(uncertainty_nm, uncertainty_nm.copy()),
    )
    n_frames = int(frame.max()) + 1
    provenance = {
        "file": str(path),
        "format": THUNDERSTORM,
        "columns": {f"{name} [{units[name]}]" if units[name] else name: ours for name, ours in columns.items()},
        "unused_columns": [label for label, (name, _) in zip(labels, parsed) if name not in columns],
        "conversions": conversions,
        "frame_offset": -1,
        "pixel_size_nm": a,
        "pixel_size_source": source,
        "n_frames_source": "the last frame of the table (ThunderSTORM does not record the stack's length)",
        "yaml_keys": {},
        "sha256": {str(path): file_sha256(path)},
    }
    if protocol.is_file():
        provenance["protocol"] = str(protocol)
    return LocalizationTable(
        table, a, n_frames, np.arange(n_frames, dtype=np.int64), THUNDERSTORM, provenance, file_sha256(path), str(path)
    )


def _picasso_yaml_path(path: Path) -> Path:
    return path.with_suffix(".yaml")


def _read_picasso_yaml(path: Path) -> list[dict]:
    yaml_path = _picasso_yaml_path(path)
    if not yaml_path.exists():
        raise InputError(
            f"{path}: Picasso's YAML is missing: expected {yaml_path} beside it (Picasso writes it with "
            "the .hdf5; it gives Pixelsize and Frames); put it back"
        )
    documents = safe_yaml_documents(read_text_file(yaml_path, "Picasso YAML"), str(yaml_path))
    if not all(isinstance(d, dict) for d in documents):
        raise InputError(
            f"{yaml_path}: each YAML document should be a mapping (key: value), as Picasso writes them; "
            "restore the file Picasso wrote"
        )
    return documents


def _from_yaml(documents: list[dict], key: str):
    """The last document's value for ``key``, as ``picasso.lib.get_from_metadata`` looks it up."""
    for document in documents[::-1]:
        if document.get(key) is not None:
            return document[key]
    return None


def _one_real(kind: np.dtype) -> bool:
    """Whether a field's dtype is one real number a row (not a sub-array, complex, text or objects)."""
    return kind.shape == () and kind.kind in "biuf"


def _picasso_line(i: int) -> str:
    return f"localization {i} of 'locs'"


def _read_picasso(path: Path, pixel_size_nm: float | None) -> LocalizationTable:
    import h5py

    where = str(path)
    try:
        with h5py.File(path, "r") as handle:
            dataset = handle.get("locs")
            if not isinstance(dataset, h5py.Dataset):
                keys = ", ".join(sorted(handle.keys())) or "nothing"
                raise InputError(
                    f"{where}: an HDF5 file without a 'locs' dataset (it holds {keys}); give a Picasso "
                    "localization file (_locs.hdf5)"
                )
            rows = int(dataset.shape[0]) if dataset.ndim == 1 else 0
            available = available_memory_bytes()
            if available is not None and rows * BYTES_PER_ROW > available:  # declared; chunks may be unwritten
                raise InputError(
                    f"{where}: 'locs' declares {rows} localizations (about {format_bytes(rows * BYTES_PER_ROW)} "
                    f"to read and analyse), more than the {format_bytes(available)} available here; give the "
                    "table of one device's field"
                )
            frame = None
            kind = dataset.dtype.fields.get("frame", (None,))[0] if dataset.dtype.names else None
            if rows and dataset.ndim == 1 and kind is not None and _one_real(kind):
                # the frame numbers first, alone: a table holding more than a field has is refused
                # before its other fields are read
                frame = _check_frames(np.asarray(dataset.fields("frame")[()], np.float64), 0, where, _picasso_line)
            locs = dataset[()]
    except OSError as error:
        raise InputError(f"{where}: not readable as HDF5 ({error}); give a Picasso localization file") from None
    fields = locs.dtype.names or ()
    missing = [name for name in ("frame", "x", "y") if name not in fields]
    if missing:
        raise InputError(
            f"{where}: 'locs' lacks the field(s) {', '.join(missing)} (it has "
            f"{', '.join(fields) or 'no named fields'}); give a Picasso localization file"
        )
    if locs.ndim != 1 or locs.size == 0:
        raise InputError(f"{where}: 'locs' holds no localizations; localize the movie again")
    documents = _read_picasso_yaml(path)
    yaml_keys = {}
    if pixel_size_nm is not None:
        a = _check_pixel_size(pixel_size_nm, "{pixel_size_nm}")
        source = (
            "given (pixel_size_nm), over the YAML's"
            if _from_yaml(documents, "Pixelsize") is not None
            else "given (pixel_size_nm)"
        )
    else:
        from_yaml = _from_yaml(documents, "Pixelsize")
        if from_yaml is None:
            raise InputError(f"{_picasso_yaml_path(path)} gives no Pixelsize; give {{pixel_size_nm}} NM")
        a = _check_pixel_size(from_yaml, f"{_picasso_yaml_path(path)}: its Pixelsize")
        yaml_keys["Pixelsize"] = a
        source = "the YAML's Pixelsize"

    line_of = _picasso_line

    def column(name: str) -> np.ndarray:
        if name not in fields:
            return np.full(len(locs), np.nan)
        kind = locs.dtype[name]
        if not _one_real(kind):
            raise InputError(
                f"{where}: field {name!r} of 'locs' is {kind.str if kind.shape == () else kind} "
                "(expected one real number a localization); give a Picasso localization file"
            )
        try:
            return np.asarray(locs[name], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(
                f"{where}: field {name!r} of 'locs' is not numeric ({locs.dtype[name]}); give a "
                "Picasso localization file"
            ) from None

    if frame is None:
        frame = _check_frames(column("frame"), 0, where, line_of)
    x_px, y_px = column("x"), column("y")
    for name, values in (("x", x_px), ("y", y_px)):
        _check_finite(values, name, where, line_of)
        _check_range(values, name, MAX_POSITION_PX, "px", where, line_of)
    sx, sy = column("sx"), column("sy")
    for name, values in (("sx", sx), ("sy", sy)):
        _check_range(values, name, MAX_POSITION_PX, "px", where, line_of)
    frames_yaml = _from_yaml(documents, "Frames")
    if frames_yaml is not None:
        try:
            if isinstance(frames_yaml, bool) or not float(frames_yaml).is_integer():
                raise TypeError
            n_frames = int(frames_yaml)
        except (TypeError, ValueError, OverflowError):
            raise InputError(
                f"{_picasso_yaml_path(path)}: Frames {shown(frames_yaml)} is not a whole number; restore the "
                "file Picasso wrote"
            ) from None
        _check_frame_count(n_frames, str(_picasso_yaml_path(path)), f"Frames {n_frames}")
        yaml_keys["Frames"] = n_frames
        if frame.max() >= n_frames:
            raise InputError(
                f"{where}: a localization is in frame {int(frame.max())} but the YAML gives Frames "
                f"{n_frames} (frames 0 to {n_frames - 1}); give the YAML that belongs to this file"
            )
        n_frames_source = "the YAML's Frames"
    else:
        n_frames = int(frame.max()) + 1
        n_frames_source = "the last frame of the table (the YAML gives no Frames)"
    with np.errstate(invalid="ignore"):
        sigma_px = np.sqrt(sx * sy)
    lpx, lpy = column("lpx"), column("lpy")
    precision_nm = np.sqrt((lpx**2 + lpy**2) / 2.0) * a
    iterations = column("iterations") if "iterations" in fields else None
    table = _our_table(
        frame, x_px, y_px, sigma_px, column("photons"), column("bg"), lpx, lpy, precision_nm, a, iterations
    )
    mapping = {
        "frame": "frame",
        "x": "x_px, x_nm",
        "y": "y_px, y_nm",
        "photons": "photons",
        "sx": "sigma_px = sqrt(sx * sy), sigma_nm",
        "sy": "sigma_px = sqrt(sx * sy), sigma_nm",
        "bg": "offset, background_photons",
        "lpx": "x_se_px, x_se_nm, precision_nm",
        "lpy": "y_se_px, y_se_nm, precision_nm",
        "iterations": "iterations",
    }
    provenance = {
        "file": str(path),
        "yaml": str(_picasso_yaml_path(path)),
        "format": PICASSO,
        "columns": {name: ours for name, ours in mapping.items() if name in fields},
        "unused_columns": [name for name in fields if name not in mapping],
        "conversions": [
            "frame: Picasso's, 0-based as ours (offset 0)",
            "x_px = x, y_px = y: Picasso's pixel centres are at integers as ours (no offset)",
            f"x_nm = x * {a:g}, y_nm = y * {a:g}",
            f"x_se_nm = lpx * {a:g}, y_se_nm = lpy * {a:g}, precision_nm = sqrt((lpx^2 + lpy^2) / 2) * {a:g}",
            "sigma_px = sqrt(sx * sy); amplitude = photons / (2 pi sigma_px^2)",
        ],
        "frame_offset": 0,
        "pixel_size_nm": a,
        "pixel_size_source": source,
        "n_frames_source": n_frames_source,
        "yaml_keys": yaml_keys,
        "sha256": {str(p): file_sha256(p) for p in (path, _picasso_yaml_path(path))},
    }
    return LocalizationTable(
        table,
        a,
        n_frames,
        np.arange(n_frames, dtype=np.int64),
        PICASSO,
        provenance,
        file_sha256(path, _picasso_yaml_path(path)),
        str(path),
    )


def read_localization_table(path, pixel_size_nm: float | None = None) -> LocalizationTable:
    """Read a ThunderSTORM CSV or a Picasso HDF5 (with its YAML) as our localization table.

    Parameters
    ----------
    path : str or Path
        A ThunderSTORM ``.csv`` (recognised by its header) or a Picasso ``.hdf5``/``.h5``
        (``locs`` dataset, the ``.yaml`` of the same stem beside it).
    pixel_size_nm : float, optional
        Pixel pitch in the object plane, nm; wins over the file's own. ThunderSTORM's tables
        carry none: it is required unless the ``<stem>-protocol.txt`` ThunderSTORM saves beside
        the table gives ``cameraSettings.pixelSize``. Picasso's is the YAML's ``Pixelsize``.

    Returns
    -------
    LocalizationTable

    Raises
    ------
    InputError
        For a file that is neither, a missing column or field, a value that is not a number
        (naming its row), a frame below the tool's first, an empty table, a missing YAML
        (naming the path expected) or no pixel size: one line saying what to do.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file; give a ThunderSTORM .csv or a Picasso .hdf5")
    suffix = path.suffix.lower()
    if suffix in _HDF5_SUFFIXES:
        return _read_picasso(path, pixel_size_nm)
    if suffix in _CSV_SUFFIXES:
        return _read_thunderstorm(path, pixel_size_nm)
    raise InputError(f"{path}: not a localization table (expected a ThunderSTORM .csv or a Picasso .hdf5/.h5)")


# ---------------------------------------------------------------- writing


def _uncertainty_nm(table: pd.DataFrame) -> np.ndarray:
    """Each fit's lateral uncertainty, nm: ``precision_nm`` where known, else the root mean
    square of ``x_se_nm`` and ``y_se_nm`` (what :func:`~napari_mems_kin.kinematics.registration.particle_weights`
    weights by)."""
    precision = table["precision_nm"].to_numpy(np.float64) if "precision_nm" in table else np.full(len(table), np.nan)
    se = np.sqrt((table["x_se_nm"].to_numpy(np.float64) ** 2 + table["y_se_nm"].to_numpy(np.float64) ** 2) / 2.0)
    return np.where(np.isfinite(precision), precision, se)


def write_thunderstorm_csv(table: pd.DataFrame, path, pixel_size_nm: float) -> Path:
    """Write our localization table as a ThunderSTORM CSV.

    The header is ThunderSTORM's ``"id","frame","x [nm]","y [nm]","sigma [nm]","intensity
    [photon]","offset [photon]","bkgstd [photon]","uncertainty [nm]"``; frames 1-based, positions
    with the image's corner at 0 (``x [nm] = (x_px + 0.5) * pixel_size_nm``), ``uncertainty``
    ``precision_nm`` where known, else ``sqrt((x_se_nm^2 + y_se_nm^2) / 2)``; ``bkgstd`` NaN
    (we do not measure it). Values at full float64 precision (shortest round-trip repr).

    Parameters
    ----------
    table : DataFrame
        Ours (``frame, x_px, y_px, sigma_px, photons, background_photons, x_se_nm, y_se_nm``
        and optionally ``precision_nm``); every row is written.
    path : str or Path
    pixel_size_nm : float

    Returns
    -------
    Path
    """
    a = _check_pixel_size(pixel_size_nm, "pixel_size_nm")
    out = pd.DataFrame(
        {
            "id": np.arange(1, len(table) + 1, dtype=np.int64),
            "frame": table["frame"].to_numpy(np.int64) + 1,
            "x [nm]": (table["x_px"].to_numpy(np.float64) + 0.5) * a,
            "y [nm]": (table["y_px"].to_numpy(np.float64) + 0.5) * a,
            "sigma [nm]": table["sigma_px"].to_numpy(np.float64) * a,
            "intensity [photon]": table["photons"].to_numpy(np.float64),
            "offset [photon]": table["background_photons"].to_numpy(np.float64),
            "bkgstd [photon]": np.full(len(table), np.nan),
            "uncertainty [nm]": _uncertainty_nm(table),
        }
    )
    path = Path(path)
    header = ",".join(f'"{name}"' for name in out.columns)
    body = out.to_csv(index=False, header=False, na_rep="NaN", lineterminator="\n")
    path.write_text(header + "\n" + body, encoding="utf-8")
    return path


def write_picasso_hdf5(
    table: pd.DataFrame,
    path,
    pixel_size_nm: float,
    n_frames: int,
    image_shape: tuple[int, int] | None = None,
    dtype=np.float32,
) -> Path:
    """Write our localization table as a Picasso ``_locs.hdf5`` and its ``.yaml``.

    The ``locs`` dataset has Picasso's structured dtype (:data:`PICASSO_DTYPE`: ``frame`` uint32,
    ``x, y, photons, sx, sy, bg, lpx, lpy, ellipticity, net_gradient`` float32, as
    ``picasso.gausslq.locs_from_fits`` makes it; ``dtype=np.float64`` keeps full precision);
    positions in pixels with centres at integers, frames 0-based, ``sx = sy = sigma_px``,
    ``lpx, lpy`` ``precision_nm / pixel_size_nm`` where known, else ``x_se_px, y_se_px``,
    ``ellipticity`` 0 and ``net_gradient`` NaN. The YAML beside it (same stem) has two
    documents as Picasso's: the movie's (``Frames``, ``Width``, ``Height``) and the fit's
    (``Pixelsize``).

    Parameters
    ----------
    table : DataFrame
        Ours; every row is written.
    path : str or Path
        The ``.hdf5`` to write.
    pixel_size_nm : float
    n_frames : int
        Frames of the acquisition (``Frames``).
    image_shape : (int, int), optional
        ``(Height, Width)`` px; the ROIs' extent if not given.
    dtype : numpy float type
        Of the float fields.

    Returns
    -------
    Path
    """
    import h5py
    import yaml

    from .. import __version__

    a = _check_pixel_size(pixel_size_nm, "pixel_size_nm")
    path = Path(path)
    precision = table["precision_nm"].to_numpy(np.float64) if "precision_nm" in table else np.full(len(table), np.nan)
    lpx = np.where(np.isfinite(precision), precision / a, table["x_se_px"].to_numpy(np.float64))
    lpy = np.where(np.isfinite(precision), precision / a, table["y_se_px"].to_numpy(np.float64))
    float_type = np.dtype(dtype).str
    fields = [(name, kind if kind == "u4" else float_type) for name, kind in PICASSO_DTYPE]
    locs = np.zeros(len(table), dtype=fields)
    locs["frame"] = table["frame"].to_numpy(np.int64)
    locs["x"] = table["x_px"].to_numpy(np.float64)
    locs["y"] = table["y_px"].to_numpy(np.float64)
    locs["photons"] = table["photons"].to_numpy(np.float64)
    locs["sx"] = table["sigma_px"].to_numpy(np.float64)
    locs["sy"] = table["sigma_px"].to_numpy(np.float64)
    locs["bg"] = table["background_photons"].to_numpy(np.float64)
    locs["lpx"] = lpx
    locs["lpy"] = lpy
    locs["ellipticity"] = 0.0
    locs["net_gradient"] = np.nan
    if image_shape is None:
        image_shape = (int(table["roi_y1"].max()) if len(table) else 0, int(table["roi_x1"].max()) if len(table) else 0)
    with h5py.File(path, "w") as handle:
        handle.create_dataset("locs", data=locs)
    info = [
        {
            "Byte Order": "<",
            "Data Type": "uint16",
            "Frames": int(n_frames),
            "Height": int(image_shape[0]),
            "Width": int(image_shape[1]),
            "Generated by": f"napari-mems-kin {__version__}",
        },
        {"Generated by": f"napari-mems-kin {__version__} write_picasso_hdf5", "Pixelsize": a},
    ]
    with open(_picasso_yaml_path(path), "w", encoding="utf-8") as handle:
        yaml.safe_dump_all(info, handle, default_flow_style=False)
    return path
