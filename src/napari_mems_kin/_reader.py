"""napari reader: TIFF and OME-TIFF stacks, with the layer scale set from the pixel size; localization
tables of ThunderSTORM (CSV) and Picasso (HDF5) as Points layers that overlay them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError
from .io.stacks import open_stack

_SUFFIXES = (".tif", ".tiff")


_TABLE_SUFFIXES = (".csv", ".hdf5", ".h5")


def napari_get_reader(path):
    """Return :func:`read_stack` for a single TIFF path, :func:`read_localizations` for a
    ThunderSTORM CSV (recognised by its header) or a Picasso HDF5 (with a ``locs`` dataset),
    else ``None`` (not ours: other CSVs and HDF5 files are left to other readers)."""
    if isinstance(path, list):
        if len(path) != 1:
            return None
        path = path[0]
    name = str(path).lower()
    if name.endswith(_SUFFIXES):
        return read_stack
    if name.endswith(_TABLE_SUFFIXES):
        from .io.tables import is_localization_table

        return read_localizations if is_localization_table(path) else None
    return None


def read_localizations(path):
    """Read a ThunderSTORM CSV or a Picasso HDF5 as one Points layer.

    The points are ``(frame, y_px, x_px)`` of our table (frames 0-based, pixel centres at
    integers) with scale ``(1, a, a)``, ``a`` the pixel size in nm, so that they overlay the
    stack opened by :func:`read_stack` (same scale); ``features`` are the table's columns
    (:data:`~napari_mems_kin.io.tables.TABLE_COLUMNS`), ``metadata`` holds ``pixel_size_nm``,
    ``path``, ``localization_table`` (the :class:`~napari_mems_kin.io.tables.LocalizationTable`),
    ``format`` and ``n_frames``. The pixel size is Picasso's YAML ``Pixelsize``, or for
    ThunderSTORM the ``<stem>-protocol.txt`` beside the table.

    A ThunderSTORM table without a protocol has no pixel size: it opens with the positions as
    the file gives them (``(frame - 1, y, x)`` in nm, or in px less 0.5 for a table in pixels),
    scale ``(1, 1, 1)``, the file's columns as ``features``, ``pixel_size_nm`` and
    ``localization_table`` None, and a warning saying to analyze it with ``--pixel-size NM``.
    A file that cannot be read shows an error notification and opens nothing.
    """
    from napari.utils.notifications import show_error, show_warning

    from ._widgets._common import in_gui_words
    from .io.tables import read_localization_table, thunderstorm_protocol_path

    if isinstance(path, list):
        path = path[0]
    path = Path(path)
    try:
        if path.suffix.lower() == ".csv" and not _has_pixel_size(path):
            layer = _thunderstorm_without_pixel_size(path)
            show_warning(
                f"{path.name}: a ThunderSTORM table carries no pixel size (no "
                f"{thunderstorm_protocol_path(path).name} beside it): its positions are shown as written, "
                f"in {layer[1]['metadata']['units']}, not on the image's pixels; enter the pixel size "
                "under Calibration (MEMS Kinematics) to analyse it here, or run napari-mems-kin analyze "
                "TABLE --pixel-size NM"
            )
            return [layer]
        table = read_localization_table(path)
    except InputError as error:
        show_error(in_gui_words(error))
        return [(None,)]
    frame = table.table["frame"].to_numpy(np.float64)
    data = np.column_stack([frame, table.table["y_px"].to_numpy(np.float64), table.table["x_px"].to_numpy(np.float64)])
    a = float(table.pixel_size_nm)
    kwargs = {
        "name": path.name,
        "scale": (1.0, a, a),
        "units": ("pixel", "nm", "nm"),
        "features": table.table.reset_index(drop=True),
        "size": 4.0,
        "metadata": {
            "pixel_size_nm": a,
            "path": str(path),
            "localization_table": table,
            "format": table.format,
            "n_frames": int(table.n_frames),
        },
    }
    return [(data, kwargs, "points")]


def _has_pixel_size(path: Path) -> bool:
    from .io.tables import thunderstorm_protocol_pixel_size

    return thunderstorm_protocol_pixel_size(path) is not None


def _thunderstorm_without_pixel_size(path: Path) -> tuple:
    """The Points layer of a ThunderSTORM table without a pixel size: positions as written."""
    from .io.tables import THUNDERSTORM, read_thunderstorm_positions

    values, frame, x, y, shown = read_thunderstorm_positions(path)
    features = pd.DataFrame(values)
    features["frame"] = frame
    kwargs = {
        "name": path.name,
        "scale": (1.0, 1.0, 1.0),
        "features": features,
        "size": 4.0 if shown == "px" else 100.0,
        "metadata": {
            "pixel_size_nm": None,
            "path": str(path),
            "localization_table": None,
            "format": THUNDERSTORM,
            "n_frames": int(frame.max()) + 1,
            "units": shown,
        },
    }
    return (np.column_stack([frame.astype(np.float64), y, x]), kwargs, "points")


def read_stack(path):
    """Read a stack as one image layer.

    The layer's scale is ``(1, a, a)`` for ``(T, Y, X)`` (``(a, a)`` for a single frame) with
    ``a`` the pixel pitch in nm from the file's metadata (1 if it has none); the pitch is also in
    ``metadata["pixel_size_nm"]``. RGB stacks ``(T, Y, X, 3)`` open as one RGB layer.
    Uncompressed files are memory-mapped, not copied.
    """
    if isinstance(path, list):
        path = path[0]
    try:
        stack, pixel_size_nm = open_stack(path)
    except InputError as error:
        from napari.utils.notifications import show_error

        from ._widgets._common import in_gui_words

        show_error(in_gui_words(error))
        return [(None,)]
    rgb = stack.ndim >= 3 and stack.shape[-1] in (3, 4)
    spatial = stack.ndim - (1 if rgb else 0)
    pitch = float(pixel_size_nm) if pixel_size_nm else 1.0
    scale = (1.0,) * (spatial - 2) + (pitch, pitch)
    kwargs = {
        "name": Path(path).name,
        "rgb": rgb,
        "scale": scale,
        "metadata": {"pixel_size_nm": pixel_size_nm, "path": str(path)},
    }
    if pixel_size_nm:  # the scale bar reads nm (napari takes its unit from the layers')
        kwargs["units"] = ("pixel",) * (spatial - 2) + ("nm", "nm")
    return [(stack, kwargs, "image")]
