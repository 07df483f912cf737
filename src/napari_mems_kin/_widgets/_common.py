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
        event.connect(lambda *_: box.reset_choices())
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
    """Pixel pitch from the layer's metadata, else from its scale if that is not 1."""
    size = layer.metadata.get("pixel_size_nm") if isinstance(layer.metadata, dict) else None
    if size:
        return float(size)
    scale = float(layer.scale[-1])
    return scale if scale != 1.0 else None


def current_frame(viewer, layer) -> int:
    """Index of the frame the viewer shows for a (T, Y, X) layer."""
    spatial = 3 if layer.rgb else 2
    if layer.data.ndim <= spatial:
        return 0
    return int(viewer.dims.current_step[0])


def report(status: Label, message: str, error: bool = True) -> None:
    """Show ``message`` in the widget's status line and as a napari notification."""
    from napari.utils.notifications import show_error, show_info

    status.value = message
    (show_error if error else show_info)(message)


TRACKS_LAYER = "tracks"
ROLE_CODES = {"device": 0.0, "reference": 1.0, "unassigned": 2.0}


def image_scale(viewer, name: str | None) -> tuple[float, float]:
    """(y, x) scale of the named image layer, (1, 1) if it is gone."""
    if name is None or name not in viewer.layers:
        return (1.0, 1.0)
    layer = viewer.layers[name]
    return tuple(layer.scale[-3:-1]) if layer.rgb else tuple(layer.scale[-2:])


def show_tracks(viewer, result, image_layer: str | None) -> None:
    """The linked particle tracks as a Tracks layer coloured by role (replacing an earlier one)."""
    table = result.localizations
    linked = table[table["particle"] >= 0]
    if TRACKS_LAYER in viewer.layers:
        viewer.layers.remove(TRACKS_LAYER)
    if linked.empty:
        return
    data = linked[["particle", "frame", "y_px", "x_px"]].to_numpy(np.float64)
    roles = linked["role"].map(ROLE_CODES).to_numpy()
    viewer.add_tracks(data, features={"role": roles}, color_by="role", name=TRACKS_LAYER,
                      scale=(1.0, *image_scale(viewer, image_layer)), tail_length=10)
