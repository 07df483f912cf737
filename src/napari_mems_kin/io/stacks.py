"""Opening image stacks with their pixel size.

Readers accept OME-TIFF, ImageJ TIFF (resolution tags plus the ``unit`` key) and plain TIFF (no
pixel size; see :mod:`napari_mems_kin.io.ome`). A file is checked against its header first.
Files that cannot be memory-mapped (compressed, tiled or scattered pages) open as a dask array
that reads one page per frame when asked, so a stack larger than memory is never read whole.
"""

from __future__ import annotations

import os
import re
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import tifffile

from ..errors import InputError
from .files import available_memory_bytes, format_bytes
from .ome import TifffileLog, pixel_size_of_tiff, tifffile_log

__all__ = ["FRAME_WORKING_COPIES", "open_stack", "refuse_frame_memory", "resolve_pixel_size"]


def resolve_pixel_size(source: str | os.PathLike, given_nm: float | None, metadata_nm: float | None) -> float:
    """The pixel pitch to use: the one given, else the file's, checked against the range of
    ``--pixel-size`` (the same check as a value given).

    Raises
    ------
    InputError
        If neither is known, or the metadata's is out of range (saying to give ``--pixel-size``).
    """
    if given_nm is not None:
        return float(given_nm)
    if metadata_nm is None:
        raise InputError(f"{source} has no pixel size in its metadata; give it with {{pixel_size_nm}} NM")
    import dataclasses

    from ..config.parameters import spec_of

    try:  # the file's own pixel size meets the same check as --pixel-size
        dataclasses.replace(spec_of("pixel_size_nm"), optional=False).check("pixel_size_nm", metadata_nm)
    except InputError as error:
        raise InputError(
            f"{source}: its metadata gives {error.template}; give the pixel size with {{pixel_size_nm}} NM",
            "pixel_size_nm",
        ) from None
    return float(metadata_nm)


#: Float64 working images a frame needs while it is detected and fitted (the frame, its
#: smoothed copy, the threshold mask, labels ...): a frame needs this many times its pixel count
#: in 8-byte words of free memory.
FRAME_WORKING_COPIES = 6

#: Axes tifffile names for the one axis along which frames follow each other (time, focus, image
#: index, unknown); a channel ``C`` or a samples axis ``S`` is never one of them.
_FRAME_AXES = "TZIQRHEVLMPAJKNOUWFG"


def refuse_frame_memory(name, frame_shape: Sequence[int], dtype) -> None:
    """Refuse frames of ``frame_shape`` px (Y, X[, S]) and ``dtype`` that could not be analysed in the
    memory available (``FRAME_WORKING_COPIES`` float64 copies of one), before any pixel is read.

    Raises
    ------
    InputError
        Saying the frames' size, the memory one needs and the memory available.
    """
    frame_px = int(np.prod([int(v) for v in frame_shape], dtype=object)) if len(frame_shape) else 1
    need = frame_px * 8 * FRAME_WORKING_COPIES
    available = available_memory_bytes()
    if available is not None and need > available:
        raise InputError(
            f"{name}: the header declares frames of {_dims(frame_shape)} px "
            f"({format_bytes(frame_px * np.dtype(dtype).itemsize)} of {np.dtype(dtype)} each; about "
            f"{format_bytes(need)} of working memory to analyse one); expected frames that fit in the "
            f"{format_bytes(available)} available here - check the file or crop the frames"
        )


def _dims(shape: Sequence[int]) -> str:
    return "×".join(str(int(v)) for v in shape) or "()"


#: An OME header may declare this many planes beyond its pages before it is refused unread
_PLANES_BEYOND_PAGES = 100_000


def _refuse_declared_planes(path: Path, tif: tifffile.TiffFile, n_pages: int) -> None:
    """Refuse an OME header that declares far more planes (SizeT × SizeZ × SizeC) than the file has
    pages, before tifffile builds its list of them (one entry a declared plane: a one-page file
    declaring SizeT="1000000000" took gigabytes)."""
    if not tif.is_ome or not tif.ome_metadata:
        return
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(tif.ome_metadata)
    except ET.ParseError:
        return  # tifffile's own reading says what is wrong
    declared = 0
    for element in root.iter():
        if element.tag.endswith("Pixels"):
            try:
                planes = 1
                for key in ("SizeT", "SizeZ", "SizeC"):
                    planes *= max(1, int(element.attrib.get(key, 1)))
            except ValueError:
                return
            declared += planes
    if declared > 4 * n_pages + _PLANES_BEYOND_PAGES:
        raise InputError(
            f"{path}: its OME metadata declares {declared} planes (SizeT × SizeZ × SizeC) but the file holds "
            f"{n_pages} page(s); expected a complete file - save the stack again"
        )


def _layout(path: Path, tif: tifffile.TiffFile, log: TifffileLog) -> tuple[tuple[int, ...], str, np.dtype]:
    """The shape, axes and pixel type of the one series of ``tif``, once the file has been checked
    to hold what its header declares: every page, each of the same shape, its data inside the file,
    and axes that are frames of one grey or RGB channel.

    Raises
    ------
    InputError
        Naming what was found and what is expected.
    """
    n_pages = len(tif.pages)  # walks the chain of page headers: a cut file logs where it breaks
    _refuse_declared_planes(path, tif, n_pages)
    try:
        all_series = tif.series
    except RuntimeError as error:  # "incompatible keyframe": a page unlike the first among them
        shapes = _page_shapes(path)
        if len(shapes) > 1:
            found = ", ".join(f"{n} page(s) of {dims}" for dims, n in shapes.items())
            raise InputError(
                f"{path}: pages of different shapes ({found}); expected one stack whose pages all have one shape"
            ) from None
        raise InputError(f"{path}: not a readable TIFF ({error}); check the file is complete and is a TIFF") from None
    if not all_series:
        raise InputError(f"{path}: no image in this TIFF ({n_pages} page(s)); expected a stack of frames")
    series = all_series[0]
    shape, axes, dtype = tuple(int(v) for v in series.shape), str(series.axes), np.dtype(series.dtype)
    # the header's sizes are checked before any pixel is read, so a header declaring a huge
    # image is refused with its size instead of failing in an allocation
    frame_axes = [i for i, a in enumerate(axes) if a in "YXS"]
    refuse_frame_memory(path, [shape[i] for i in frame_axes], dtype)
    size = tif.filehandle.size
    unread = [m for m in log.messages if re.search(r"series (raised|failed)", m)]
    if unread:
        raise InputError(
            f"{path}: its metadata cannot be read ({unread[0]}), so its axes are unknown; expected valid "
            "OME-XML, ImageJ or tifffile metadata - save the stack again"
        )
    damaged = log.messages
    if damaged:
        raise InputError(
            f"{path}: truncated or damaged TIFF ({damaged[0]}; {n_pages} page(s) readable of "
            f"{_dims(shape)} {axes} declared); expected a complete file - copy it again from its source"
        )
    if len(all_series) > 1 or len(series.pages) != n_pages:
        counts = _page_shapes(path)
        found = ", ".join(f"{n} page(s) of {dims}" for dims, n in counts.items())
        what = "pages of different shapes" if len(counts) > 1 else f"{len(all_series)} image series"
        raise InputError(f"{path}: {what} ({found}); expected one stack whose pages all have one shape")
    if series.dataoffset is not None:
        extents = [(series.dataoffset, series.nbytes)]
    else:
        first = series.pages[0].shape
        extents = []
        for index, page in enumerate(series.pages):
            if page is None:
                raise InputError(f"{path}: page {index} of {n_pages} is missing; expected a complete file")
            if tuple(page.shape) != tuple(first):
                raise InputError(
                    f"{path}: pages of different shapes (page 0 is {_dims(first)}, page {index} "
                    f"is {_dims(page.shape)}); expected one stack whose pages all have one shape"
                )
            extents.extend(zip(page.dataoffsets, page.databytecounts))
    end = max((offset + count for offset, count in extents), default=0)
    if end > size or any(count > 0 and offset <= 0 for offset, count in extents):
        raise InputError(
            f"{path}: truncated TIFF: the header declares {_dims(shape)} {axes} pixels up to byte {end}, "
            f"the file has {size} bytes; expected a complete file - copy it again from its source"
        )
    return shape, axes, dtype


def _page_shapes(path: Path) -> dict[str, int]:
    """How many pages of each shape the file holds (every page read as a full page)."""
    from collections import Counter

    with tifffile.TiffFile(path) as tif:
        tif.pages.useframes = False
        return dict(Counter(_dims(tif.pages[i].shape) for i in range(len(tif.pages))))


def _frame_axes_checked(path: Path, shape: tuple[int, ...], axes: str) -> tuple[int, ...] | None:
    """Where the samples axis of an RGB file must move for ``(T, Y, X, S)``, or None if it is
    already there; refuses channel axes, other sample counts and more than one frame axis."""
    described = f"axes {axes}, shape {_dims(shape)}"
    if "C" in axes:
        n = shape[axes.index("C")]
        raise InputError(
            f"{path}: a channel axis C of {n} ({described}); expected one channel: frames Y×X along time "
            "(TYX) or RGB (TYXS) - save each channel as its own stack"
        )
    if "S" in axes and shape[axes.index("S")] not in (3, 4):
        raise InputError(
            f"{path}: {shape[axes.index('S')]} samples per pixel ({described}); expected grey pixels "
            "or RGB(A) with 3 or 4 samples"
        )
    rest = axes.replace("S", "")
    if not rest.endswith("YX") or len(rest) > 3 or (len(rest) == 3 and rest[0] not in _FRAME_AXES):
        raise InputError(f"{path}: {described}; expected frames Y×X, a stack T×Y×X or an RGB stack T×Y×X×3")
    if "S" in axes and not axes.endswith("S"):
        order = [i for i, a in enumerate(axes) if a != "S"] + [axes.index("S")]
        return tuple(order)
    return None


def open_stack(path: str | os.PathLike) -> tuple[np.ndarray, float | None]:
    """Open a TIFF stack without copying it into memory where the file allows.

    The file is checked against its header first: every page it declares is there, all of one
    shape and with its data inside the file, and its axes (tifffile's reading of the OME
    ``DimensionOrder``, the ImageJ ``hyperstack`` keys or its own shape metadata) are frames of
    one channel: ``YX``, one frame axis (``T``, ``Z``, ``I`` ...) then ``YX``, or RGB with the
    samples ``S`` last. A channel axis ``C`` or a samples axis is never taken for time. A frame too
    large for the memory available is refused before any pixel is read.

    Parameters
    ----------
    path
        A TIFF or OME-TIFF file.

    Returns
    -------
    stack
        The pixels: ``(T, Y, X)``, ``(T, Y, X, 3)``, ``(Y, X)`` or ``(Y, X, 3)``; a read-only
        memory map for uncompressed contiguous files, else a dask array with one chunk per frame
        (each read from its page on demand), or an in-memory array for a single frame.
    pixel_size_nm
        From the metadata, or ``None``.

    Raises
    ------
    InputError
        If the file does not exist, is not a readable TIFF, or does not hold what its header
        declares, or holds another kind of image (channels, a stack of stacks).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file; give the path of a TIFF or OME-TIFF stack")
    try:
        with tifffile_log() as log:
            with tifffile.TiffFile(path) as tif:
                shape, axes, dtype = _layout(path, tif, log)
                pixel_size_nm = pixel_size_of_tiff(tif)
            order = _frame_axes_checked(path, shape, axes)
            try:
                stack = tifffile.memmap(path, mode="r")
            except (ValueError, OSError):
                stack = _lazy_frames(path, shape)
            if tuple(stack.shape) != shape:
                if int(np.prod(stack.shape)) != int(np.prod(shape)):
                    raise InputError(
                        f"{path}: read {_dims(stack.shape)} pixels where the header declares "
                        f"{_dims(shape)} {axes}; expected the declared shape"
                    )
                stack = stack.reshape(shape)
            if order is not None:
                stack = stack.transpose(order)
    except InputError:
        raise
    except Exception as error:  # whatever a damaged file makes tifffile raise (TypeError, struct.error ...)
        reason = re.sub(r"\s+", " ", str(error)).strip() or type(error).__name__
        raise InputError(f"{path}: not a readable TIFF ({reason}); check the file is complete and is a TIFF") from error
    return stack, pixel_size_nm


def _lazy_frames(path: Path, shape: tuple[int, ...]):
    """A TIFF whose pages cannot be memory-mapped as a dask array of one chunk per page.

    A single page, or pages that do not map one-to-one onto frames, is read whole instead.
    """
    tif = tifffile.TiffFile(path)
    series = tif.series[0]
    pages = series.pages
    dtype = series.dtype
    if len(pages) < 2 or shape[0] != len(pages) or tuple(pages[0].shape) != shape[1:]:
        tif.close()
        available = available_memory_bytes()
        if available is not None and int(np.prod(shape)) * np.dtype(dtype).itemsize > available // 2:
            raise InputError(
                f"{path}: {_dims(shape)} pixels of {dtype} must be read whole from this file "
                f"({format_bytes(int(np.prod(shape)) * np.dtype(dtype).itemsize)}), more than half "
                "the memory available; expected a stack of one frame per page"
            )
        return tifffile.imread(path)
    import dask
    import dask.array as da

    lock = threading.Lock()  # one file handle, read from dask's threads

    def read(index: int) -> np.ndarray:
        with lock:
            return pages[index].asarray()

    frames = [da.from_delayed(dask.delayed(read)(index), shape[1:], dtype) for index in range(shape[0])]
    return da.stack(frames)
