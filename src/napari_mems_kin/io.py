"""Reading and writing image stacks with their pixel size.

Stacks are written as uncompressed, contiguous OME-TIFF so that they can be memory-mapped when
read back; the pixel pitch travels in the OME ``PhysicalSizeX/Y`` attributes. Readers accept
OME-TIFF, ImageJ TIFF (resolution tags plus the ``unit`` key) and plain TIFF (no pixel size).
Files that cannot be memory-mapped (compressed, tiled or scattered pages) open as a dask array
that reads one page per frame when asked, so a stack larger than memory is never read whole.
"""

from __future__ import annotations

import os
import re
import threading
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import tifffile

from .errors import InputError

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


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary name beside ``path`` to write to; renamed onto ``path`` when the block ends
    without error, removed otherwise, so an interrupted write leaves no half file under ``path``."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded as UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def check_output_folder(folder: str | os.PathLike, names: Sequence[str], force: bool) -> Path:
    """``folder`` as a Path, if results named ``names`` may be written there.

    Raises
    ------
    InputError
        If ``folder`` is a file, or already holds one of ``names`` and ``force`` is false.
    """
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} is a file; give a folder for --out")
    existing = [name for name in names if (out / name).exists()]
    if existing and not force:
        raise InputError(f"{out} already holds {existing[0]}; choose another --out folder or pass --force to replace it")
    return out


def pixel_size_for(source: str | os.PathLike, given_nm: float | None, metadata_nm: float | None) -> float:
    """The pixel pitch to use: the one given, else the file's.

    Raises
    ------
    InputError
        If neither is known.
    """
    pixel = given_nm if given_nm is not None else metadata_nm
    if pixel is None:
        raise InputError(f"{source} has no pixel size in its metadata; give it with --pixel-size NM")
    return float(pixel)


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


def read_pixel_size_nm(path: str | os.PathLike) -> float | None:
    """The pixel pitch stored in a TIFF's metadata, in nm, or ``None`` if it has none.

    OME ``PhysicalSizeX`` (unit default µm as in the OME schema) wins over ImageJ resolution tags.
    """
    with tifffile.TiffFile(path) as tif:
        if tif.is_ome and tif.ome_metadata:
            size = _ome_pixel_size_nm(tif.ome_metadata)
            if size is not None:
                return size
        if tif.is_imagej:
            return _imagej_pixel_size_nm(tif)
    return None


def open_stack(path: str | os.PathLike) -> tuple[np.ndarray, float | None]:
    """Open a TIFF stack without copying it into memory where the file allows.

    Parameters
    ----------
    path
        A TIFF or OME-TIFF file.

    Returns
    -------
    stack
        The pixels as stored: ``(T, Y, X)``, ``(T, Y, X, 3)`` or ``(Y, X)``; a read-only memory
        map for uncompressed contiguous files, else a dask array with one chunk per frame (each
        read from its page on demand), or an in-memory array for a single frame.
    pixel_size_nm
        From the metadata, or ``None``.

    Raises
    ------
    InputError
        If the file does not exist or is not a readable TIFF.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file; give the path of a TIFF or OME-TIFF stack")
    try:
        pixel_size_nm = read_pixel_size_nm(path)
        try:
            stack = tifffile.memmap(path, mode="r")
        except (ValueError, OSError):
            stack = _lazy_frames(path)
    except (tifffile.TiffFileError, ValueError, OSError, KeyError, IndexError) as error:
        reason = re.sub(r"\s+", " ", str(error)).strip() or type(error).__name__
        raise InputError(
            f"{path}: not a readable TIFF ({reason}); check the file is complete and is a TIFF"
        ) from error
    return stack, pixel_size_nm


def _lazy_frames(path: Path):
    """A TIFF whose pages cannot be memory-mapped as a dask array of one chunk per page.

    A single page, or pages that do not map one-to-one onto frames, is read whole instead.
    """
    tif = tifffile.TiffFile(path)
    series = tif.series[0]
    pages = series.pages
    shape, dtype = tuple(series.shape), series.dtype
    if len(pages) < 2 or shape[0] != len(pages) or tuple(pages[0].shape) != shape[1:]:
        tif.close()
        return tifffile.imread(path)
    import dask
    import dask.array as da

    lock = threading.Lock()  # one file handle, read from dask's threads

    def read(index: int) -> np.ndarray:
        with lock:
            return pages[index].asarray()

    frames = [da.from_delayed(dask.delayed(read)(index), shape[1:], dtype) for index in range(shape[0])]
    return da.stack(frames)
