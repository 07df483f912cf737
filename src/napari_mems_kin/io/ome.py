"""OME-TIFF written with its pixel size, and the pixel size read back from OME or ImageJ metadata.

Stacks are written as uncompressed, contiguous OME-TIFF so that they can be memory-mapped when
read back; the pixel pitch travels in the OME ``PhysicalSizeX/Y`` attributes. The readers take
it from OME-TIFF or ImageJ TIFF (resolution tags plus the ``unit`` key); a plain TIFF has none.
What tifffile logs while a file is read is gathered (:func:`tifffile_log`), not printed.
"""

from __future__ import annotations

import logging
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import tifffile

from .transactions import atomic_path

__all__ = ["TifffileLog", "pixel_size_of_tiff", "read_pixel_size_nm", "tifffile_log", "write_ome_tiff"]

#: Length units of OME and ImageJ metadata, in nanometres.
_UNIT_NM = {
    "nm": 1.0,
    "nanometer": 1.0,
    "nanometre": 1.0,
    "um": 1e3,
    "µm": 1e3,
    "\u03bcm": 1e3,
    "micron": 1e3,
    "microns": 1e3,
    "micrometer": 1e3,
    "micrometre": 1e3,
    "mm": 1e6,
    "millimeter": 1e6,
    "cm": 1e7,
    "centimeter": 1e7,
    "m": 1e9,
    "meter": 1e9,
    "å": 0.1,
    "angstrom": 0.1,
    "pm": 1e-3,
}


def _unit_to_nm(unit: str | None, default: str) -> float | None:
    key = (unit or default).strip().lower().replace("\\u00b5", "µ")
    return _UNIT_NM.get(key)


def write_ome_tiff(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray] | np.ndarray,
    shape: tuple[int, ...],
    dtype: np.dtype,
    pixel_size_nm: float,
) -> Path:
    """Write a stack as an uncompressed OME-TIFF with its pixel size.

    Parameters
    ----------
    path
        Output file; written to a temporary name beside it and renamed at the end, so an
        interrupted write never leaves a half file under ``path``.
    frames
        An array of shape ``shape`` or an iterable yielding the frames one at a time, each of
        shape ``shape[1:]`` (``(Y, X)`` or ``(Y, X, 3)``).
    shape
        ``(T, Y, X)`` for a grey stack or ``(T, Y, X, 3)`` for RGB.
    dtype
        Pixel type, e.g. ``uint16``.
    pixel_size_nm
        Pixel pitch in the object plane, nm; stored as ``PhysicalSizeX/Y`` in nm.
    """
    path = Path(path)
    rgb = len(shape) == 4
    metadata = {
        "axes": "TYXS" if rgb else "TYX",
        "PhysicalSizeX": float(pixel_size_nm),
        "PhysicalSizeXUnit": "nm",
        "PhysicalSizeY": float(pixel_size_nm),
        "PhysicalSizeYUnit": "nm",
    }
    if isinstance(frames, np.ndarray):
        data = frames
    else:
        data = iter(frames)
    with atomic_path(path) as tmp:
        tifffile.imwrite(
            tmp,
            data,
            shape=shape,
            dtype=dtype,
            ome=True,
            photometric="rgb" if rgb else "minisblack",
            metadata=metadata,
            bigtiff=int(np.prod(shape)) * np.dtype(dtype).itemsize > 2**31,
        )
    return path


def _ome_pixel_size_nm(ome_xml: str) -> float | None:
    try:
        root = ET.fromstring(ome_xml)
    except ET.ParseError:
        return None
    for element in root.iter():
        if element.tag.endswith("Pixels") and "PhysicalSizeX" in element.attrib:
            scale = _unit_to_nm(element.attrib.get("PhysicalSizeXUnit"), default="µm")
            if scale is None:
                return None
            return float(element.attrib["PhysicalSizeX"]) * scale
    return None


def _imagej_pixel_size_nm(tif: tifffile.TiffFile) -> float | None:
    page = tif.pages.first
    tag = page.tags.get("XResolution")
    if tag is None:
        return None
    numerator, denominator = tag.value
    if numerator == 0:
        return None
    units_per_pixel = denominator / numerator
    unit = (tif.imagej_metadata or {}).get("unit")
    if unit is not None:
        scale = _unit_to_nm(unit, default="µm")
    else:
        resolution_unit = page.tags.get("ResolutionUnit")
        code = int(resolution_unit.value) if resolution_unit is not None else 1
        scale = {2: 2.54e7, 3: 1e7}.get(code)  # inch, centimetre; 1 means "no unit"
    if scale is None:
        return None
    return units_per_pixel * scale


def pixel_size_of_tiff(tif: tifffile.TiffFile) -> float | None:
    """The pixel pitch in the metadata of an open TIFF, nm, or ``None`` (see :func:`read_pixel_size_nm`)."""
    if tif.is_ome and tif.ome_metadata:
        size = _ome_pixel_size_nm(tif.ome_metadata)
        if size is not None:
            return size
    if tif.is_imagej:
        return _imagej_pixel_size_nm(tif)
    return None


def read_pixel_size_nm(path: str | os.PathLike) -> float | None:
    """The pixel pitch stored in a TIFF's metadata, in nm, or ``None`` if it has none.

    OME ``PhysicalSizeX`` (unit default µm as in the OME schema) wins over ImageJ resolution tags.
    """
    with tifffile_log(), tifffile.TiffFile(path) as tif:
        return pixel_size_of_tiff(tif)


class TifffileLog(logging.Handler):
    """Collects what tifffile logs (damaged tags, invalid page offsets) instead of printing it."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno >= logging.WARNING:
            message = re.sub(r"<[^<>]*> (raised )?", "", record.getMessage())  # tifffile's object names
            self.messages.append(re.sub(r"\s+", " ", message).strip())


@contextmanager
def tifffile_log() -> Iterator[TifffileLog]:
    """tifffile's log messages, gathered while the block runs and kept off stderr."""
    logger = logging.getLogger("tifffile")
    handler = TifffileLog()
    propagate, disabled = logger.propagate, logging.root.manager.disable
    logger.addHandler(handler)
    logger.propagate = False
    logging.disable(logging.NOTSET)  # the command line's quiet mode must not hide them from us
    try:
        yield handler
    finally:
        logging.disable(disabled)
        logger.removeHandler(handler)
        logger.propagate = propagate
