"""What the dock widgets share: picking the image layer, its pixel size, and error reporting."""

from __future__ import annotations

import numpy as np
from magicgui.widgets import ComboBox, Label

from ..errors import InputError
from ..localize import as_frames


def image_layers(viewer) -> list:
    from napari.layers import Image

    return [layer for layer in viewer.layers if isinstance(layer, Image)]


def layer_chooser(viewer, label: str = "image") -> ComboBox:
    """A combo box of the viewer's image layers (by name), kept in step with the layer list."""
    box = ComboBox(label=label, choices=lambda _: [layer.name for layer in image_layers(viewer)])
    for event in (viewer.layers.events.inserted, viewer.layers.events.removed, viewer.layers.events.moved):
        event.connect(box.reset_choices)  # a bound method: napari holds it weakly
    return box


def chosen_layer(viewer, box: ComboBox):
    """The chosen image layer, or an InputError that says what to do."""
    if not image_layers(viewer):
        raise InputError("there is no image layer: open a stack (File > Open) or the sample data first")
    name = box.value
    if name is None or name not in viewer.layers:
        raise InputError("the chosen image layer is gone; pick another one")
    return viewer.layers[name]


def layer_frames(layer, channel: str) -> np.ndarray:
    """The layer's pixels as (T, Y, X) frames of the chosen channel (a view, not a copy)."""
    data = layer.data
    if isinstance(data, (list, tuple)):  # multiscale: the full resolution
        data = data[0]
    if layer.rgb and data.ndim == 3:
        data = data[None]
    return as_frames(data, channel)


def layer_pixel_size_nm(layer) -> float | None:
    """Pixel pitch from the layer's metadata, else from its scale when that reads as nm.

    A scale below 1 (e.g. 0.065 for µm) is not taken for nm; the user sets the pitch then.
    """
    size = layer.metadata.get("pixel_size_nm") if isinstance(layer.metadata, dict) else None
    if size:
        return float(size)
    scale = float(layer.scale[-1])
    return scale if scale > 1.0 else None


def current_frame(viewer, layer) -> int:
    """Index of the frame the viewer shows for a (T, Y, X) layer (through its scale and translate)."""
    spatial = 3 if layer.rgb else 2
    if layer.data.ndim <= spatial:
        return 0
    position = layer.world_to_data(viewer.dims.point[-layer.ndim:])
    return int(min(max(round(position[0]), 0), layer.data.shape[0] - 1))


def report(status: Label, message: str, error: bool = True) -> None:
    """Show ``message`` in the widget's status line and as a napari notification."""
    from napari.utils.notifications import show_error, show_info

    status.value = message
    (show_error if error else show_info)(message)


TRACKS_LAYER = "tracks"
ROLE_CODES = {"device": 0.0, "reference": 1.0, "unassigned": 2.0}


def image_placement(viewer, name: str | None, with_time: bool = False) -> dict:
    """``scale`` and ``translate`` for an overlay of the named image layer: its (y, x) axes
    (napari leaves an RGB layer's colour axis out of both), with its time axis in front if
    ``with_time``; unit placement if the layer is gone."""
    if name is None or name not in viewer.layers:
        n = 3 if with_time else 2
        return {"scale": (1.0,) * n, "translate": (0.0,) * n}
    layer = viewer.layers[name]
    scale, translate = tuple(layer.scale[-2:]), tuple(layer.translate[-2:])
    if with_time:
        has_time = layer.ndim >= 3
        scale = (float(layer.scale[0]) if has_time else 1.0, *scale)
        translate = (float(layer.translate[0]) if has_time else 0.0, *translate)
    return {"scale": scale, "translate": translate}


def show_tracks(viewer, result, image_layer: str | None) -> None:
    """The linked particle tracks as a Tracks layer coloured by role (replacing an earlier one)."""
    table = result.localizations
    linked = table[table["particle"] >= 0]
    from napari.layers import Tracks

    if TRACKS_LAYER in viewer.layers and isinstance(viewer.layers[TRACKS_LAYER], Tracks):  # ours: replace it
        viewer.layers.remove(TRACKS_LAYER)
    if linked.empty:
        return
    data = linked[["particle", "frame", "y_px", "x_px"]].to_numpy(np.float64)
    roles = linked["role"].map(ROLE_CODES).to_numpy()
    viewer.add_tracks(data, features={"role": roles}, color_by="role", name=TRACKS_LAYER, tail_length=10,
                      **image_placement(viewer, image_layer, with_time=True))
