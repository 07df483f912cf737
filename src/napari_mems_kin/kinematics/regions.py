"""The regions a user draws (the device's, the references'), checked against the image and the tracks.

A region is a rectangle ``(X0, Y0, X1, Y1)`` or a polygon ``((x, y), ...)`` in pixels of the frame
``roi_frame`` names (the first frame when it names none). Each check raises an
:class:`~napari_mems_kin.errors.InputError` that names the parameter and says where the
particles are.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..config.parameters import Parameters
from ..errors import InputError
from .tracks import region_positions

__all__ = [
    "check_regions_in_image",
    "check_roi_frame",
    "frame_words",
    "refuse_empty_device_region",
    "region_box",
    "region_text",
]


def region_text(region) -> str:
    if len(region) == 4 and np.ndim(region[0]) == 0:
        return ",".join(f"{float(v):g}" for v in region)
    return " ".join(f"({float(x):g},{float(y):g})" for x, y in region)


def region_box(region) -> tuple[float, float, float, float]:
    if len(region) == 4 and np.ndim(region[0]) == 0:
        x0, y0, x1, y1 = (float(v) for v in region)
        return min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)
    vertices = np.asarray(region, np.float64).reshape(-1, 2)
    return (*vertices.min(axis=0), *vertices.max(axis=0))


def frame_words(params: Parameters) -> str:
    """The frame the regions are in, for messages: ``frame 40``, or the first frame."""
    return "the first frame" if params.roi_frame is None else f"frame {params.roi_frame}"


def check_roi_frame(params: Parameters, frame_index: np.ndarray) -> None:
    """Refuse a ``--roi-frame`` outside the frames analysed.

    Raises
    ------
    InputError
        Naming the frame and the range of the frames analysed.
    """
    if params.roi_frame is None:
        return
    frame_index = np.asarray(frame_index)
    if not len(frame_index):
        raise InputError(f"{{roi_frame}} {params.roi_frame}: no frame is analysed; check {{frames}}")
    first, last = int(frame_index.min()), int(frame_index.max())
    if not first <= params.roi_frame <= last:
        raise InputError(
            f"{{roi_frame}} {params.roi_frame} is beyond the frames analysed ({first} to {last}); "
            f"give a frame from {first} to {last}, the one the regions were drawn on, or widen {{frames}}"
        )


def check_regions_in_image(params: Parameters, frame_shape: tuple[int, int]) -> None:
    """Refuse a ``--device-roi`` or ``--reference-roi`` that lies outside the frames.

    Raises
    ------
    InputError
        Naming the region and the image size.
    """
    height, width = frame_shape
    named = [("{device_roi}", params.device_roi)] if params.device_roi is not None else []
    named += [("{reference_rois}", region) for region in params.reference_rois]
    for flag, region in named:
        x0, y0, x1, y1 = region_box(region)
        if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height or x1 <= x0 or y1 <= y0:
            raise InputError(
                f"{flag} {region_text(region)} lies outside the image, which is {width}×{height} px (x from 0 "
                f"to {width}, y from 0 to {height}); draw it over the particles in pixels of {frame_words(params)}"
            )


def refuse_empty_device_region(table: pd.DataFrame, params: Parameters) -> None:
    """A ``--device-roi`` that holds no track's position (on ``--roi-frame``, or its first) is
    refused, saying where the tracks are."""
    if params.device_roi is None or (table["role"] == "device").any():
        return
    usable = table[table["particle"] >= 0]
    first = region_positions(usable[["particle", "frame", "x_px", "y_px"]], params.roi_frame)
    span = (
        (
            f"x {first['x_px'].min():.0f} to {first['x_px'].max():.0f}, y {first['y_px'].min():.0f} to "
            f"{first['y_px'].max():.0f} px"
        )
        if len(first)
        else ""
    )
    if not len(first):
        where = "no particle track was found"
    elif params.roi_frame is None:
        where = f"the {len(first)} particle tracks found start within {span}"
    else:
        where = f"the {len(first)} particle tracks found lie within {span} on frame {params.roi_frame}"
    raise InputError(
        f"{{device_roi}} {region_text(params.device_roi)} holds no particle: {where}; draw it over "
        f"the device's particles in pixels of {frame_words(params)}"
    )
