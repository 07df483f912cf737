"""napari reader: TIFF and OME-TIFF stacks, with the layer scale set from the pixel size."""

from __future__ import annotations

from pathlib import Path

from .errors import InputError
from .io import open_stack

_SUFFIXES = (".tif", ".tiff")


def napari_get_reader(path):
    """Return :func:`read_stack` for a single TIFF path, else ``None`` (not ours)."""
    if isinstance(path, list):
        if len(path) != 1:
            return None
        path = path[0]
    if not str(path).lower().endswith(_SUFFIXES):
        return None
    return read_stack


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

        show_error(str(error))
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
    return [(stack, kwargs, "image")]
