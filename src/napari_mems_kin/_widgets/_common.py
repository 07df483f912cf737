"""What the dock widgets share: picking the image layer, its pixel size, and error reporting."""

from __future__ import annotations

import weakref

import numpy as np
import pandas as pd
from magicgui.widgets import ComboBox, Label

from ..errors import InputError, worded


def image_layers(viewer) -> list:
    """The viewer's image layers, without the plugin's own (the detection mask)."""
    from napari.layers import Image

    return [layer for layer in viewer.layers if isinstance(layer, Image) and layer.name not in OVERLAY_LAYERS]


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
    from ..localization.localizer import as_frames  # here: opening a dock must not wait for the fit engine's imports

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
    """Index of the frame the viewer shows for a (T, Y, X) layer (through its scale and translate);
    a Points layer of a localization table has (frame, y, x) points."""
    if not hasattr(layer, "rgb"):  # points: the first axis is the frame
        if layer.ndim < 3:
            return 0
        return max(int(round(layer.world_to_data(viewer.dims.point[-layer.ndim :])[0])), 0)
    spatial = 3 if layer.rgb else 2
    if layer.data.ndim <= spatial:
        return 0
    position = layer.world_to_data(viewer.dims.point[-layer.ndim :])
    return int(min(max(round(position[0]), 0), layer.data.shape[0] - 1))


def wrapping_label(value: str = "") -> Label:
    """A Label whose text wraps and whose width follows the dock, not the text: no message,
    however long, widens the window."""
    from qtpy.QtWidgets import QSizePolicy

    label = Label(value=value)
    label.native.setWordWrap(True)
    label.native.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
    label.native.setMinimumWidth(40)
    return label


#: How the GUI words an option of a face that is no parameter (the control that does it)
_OPTION_WORDS = {
    "out": "export folder",
    "force": "'replace earlier results there'",
    "params": "'Load parameters'",
    "report": "'Export report'",
    "help": "the tooltips",
}
#: The core's phrases about those options, as the GUI says them (whole phrases first)
_GUI_PHRASES = (
    (
        "choose another {out} folder or pass {force} to replace it",
        "choose another export folder or tick 'replace earlier results there'",
    ),
    ("pass {force}", "tick 'replace earlier results there'"),
)


#: the workspace's tab that shows a parameter's control (see Spec.widget)
_TAB_OF_WIDGET = {
    "calibration": "Calibration",
    "detect": "Detect",
    "fit": "Fit",
    "constellation": "Constellation",
    "inspector": "Inspect",
    "trajectory": "Trajectory",
}


def gui_words(name: str) -> str | None:
    """How the GUI words a name in braces of a message (:mod:`napari_mems_kin.errors`): a
    parameter as its control's label and tab (``'k' (Detect)``), an option as what does it."""
    from ..config.parameters import spec_of

    if name in _OPTION_WORDS:
        return _OPTION_WORDS[name]
    try:
        spec = spec_of(name)
    except KeyError:
        return None
    return f"'{spec.label}' ({_TAB_OF_WIDGET.get(spec.widget, spec.widget)})"


def in_gui_words(message: str | InputError) -> str:
    """A message (an :class:`InputError`, or a note of the analysis with its names in braces) as
    the GUI says it: each parameter named by its control."""
    text = message.template if isinstance(message, InputError) else str(message)
    name = message.parameter if isinstance(message, InputError) else None
    if name and text.startswith(f"{name} = ") and gui_words(name):  # a value refused: "'pixel size (nm)' = 'abc': ..."
        text = gui_words(name) + text[len(name) :]
        text = text.replace(", or null", ", or empty").replace("= null:", "= empty:")
    for phrase, words in _GUI_PHRASES:
        text = text.replace(phrase, words)
    return worded(text, gui_words)


def napari_colours() -> tuple[str, str]:
    """napari's canvas and text colours (hex) in the theme in use (dark if it cannot be told)."""
    try:
        from napari.settings import get_settings
        from napari.utils.theme import available_themes, get_theme

        name = get_settings().appearance.theme
        theme = get_theme(name if name in available_themes() else "dark")
        return theme.canvas.as_hex(), theme.text.as_hex()
    except Exception:  # a theme API change must not break the plots
        return "#262930", "#f0f1f2"


def report(status: Label, message: str | InputError, error: bool = True) -> None:
    """Show ``message`` in the widget's status line and as a napari notification (in the GUI's words)."""
    from napari.utils.notifications import show_error, show_info

    message = in_gui_words(message)
    status.value = message
    status.native.setProperty("reported_error", message if error else "")
    (show_error if error else show_info)(message)


def succeeded(status: Label, message: str = "") -> None:
    """A newer action went well: its message, or none, replaces whatever the status line said."""
    status.value = message
    status.native.setProperty("reported_error", "")


def clear_error(status: Label) -> None:
    """Clear the status line if it still shows the error last reported there (a later action succeeded)."""
    error = status.native.property("reported_error")
    if error and status.value == error:
        succeeded(status)


def announce(messages, model=None) -> None:
    """The analysis's own messages as napari warnings (never silent); with ``model``, a message
    already shown for the analysis before this one is not shown again (it stays in the summary)."""
    from napari.utils.notifications import show_warning

    shown = getattr(model, "announced", frozenset())
    for message in messages:
        if message not in shown:
            show_warning(in_gui_words(message))
    if model is not None:
        model.announced = frozenset(messages)


#: the jobs running, and the redraws waiting in the order asked (see :func:`idle`)
_RUNNING: set = set()
_QUEUE: list = []
_DISPATCH: list = []  # the one timer that runs the queue, a redraw at each turn of the event loop


def idle() -> bool:
    """Whether no :class:`Job` is running and no :class:`Redraw` is waiting (what a test or a
    benchmark waits for; the Fit's and Follow's own workers are the widgets' ``worker``)."""
    return not _RUNNING and not any(redraw.waiting for redraw in list(_QUEUE) + list(_THROTTLED))


_WARM: list = []  # the warm-up's worker, once started
#: set to "0" to leave the cyclic garbage collector as it is (the GUI tests do: napari's fixture checks
#: that each test's viewer is collected, and a frozen one never is)
GC_FREEZE_ENV = "NAPARI_MEMS_KIN_GC_FREEZE"


def freeze_heap() -> None:
    """Take every object alive now (napari, Qt's wrappers, the libraries: some 300 000) out of the
    cyclic garbage collector's passes (:func:`gc.freeze`): a full pass over them is 0.18 s on the GUI
    thread, which Python runs by itself while layers are made and napari runs when one is removed
    (measured: adding an image 0.21-0.40 s -> 0.15-0.23 s, removing a layer 0.27-0.30 s -> 0.08-0.11
    s). Undone by :func:`thaw_heap`; skipped when :data:`GC_FREEZE_ENV` is "0"."""
    import gc
    import os

    if os.environ.get(GC_FREEZE_ENV, "1") != "0":
        gc.freeze()


def thaw_heap() -> None:
    """Give the frozen objects back to the collector (a workspace closed: its viewer may be garbage)."""
    import gc

    gc.unfreeze()


def _draw_a_figure() -> None:
    """A small figure with text drawn off screen (Agg), as the results' figures are drawn."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(2.0, 2.0), dpi=60, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.plot([0.0, 1.0], [0.0, 1.0], label="warm-up")
    axes.set(title="warm-up", xlabel="x (nm)", ylabel="y (nm)")
    axes.legend()
    figure.canvas.draw()


def warm_up() -> None:
    """Load in a worker, once, what napari would load on the GUI thread when the first layer is made:
    its unit registry (pint's, built on first use: 0.7 s on this machine) and the scipy.ndimage it
    imports for thumbnails (0.6 s); what the widgets import when a first result is shown (the
    analysis, scipy.stats, the report); and matplotlib's fonts, which Export's first figure loads.

    The registry built in the worker becomes the application's on the main thread, and only while
    the application's is still the unbuilt lazy one, so no unit made before is of another registry.
    Then the heap is frozen (:func:`freeze_heap`).
    """
    if _WARM:
        return
    from napari.qt.threading import create_worker

    try:  # napari's units come with pint (a napari dependency since its layers have units)
        import pint
        from pint.registry import LazyRegistry
    except ImportError:  # pragma: no cover - an older napari: no registry to build
        pint = None

    def unbuilt() -> bool:
        return pint is not None and isinstance(pint.get_application_registry().get(), LazyRegistry)

    def load():
        import scipy.ndimage  # noqa: F401
        import scipy.stats  # noqa: F401

        from .. import pipeline  # noqa: F401  the analysis and its results, imported lazily by the widgets
        from ..results import report  # noqa: F401

        _draw_a_figure()  # matplotlib's font manager and fonts: loaded by Export's first figure, GIL held

        return pint.UnitRegistry(on_redefinition="raise") if unbuilt() else None

    def built(registry) -> None:
        if registry is not None and unbuilt():
            pint.set_application_registry(registry)
        freeze_heap()  # what is loaded now stays loaded

    worker = create_worker(load, _start_thread=False)
    worker.returned.connect(built)
    worker.finished.connect(lambda: _RUNNING.discard(worker))
    _WARM.append(worker)
    _RUNNING.add(worker)
    worker.start()


#: the characters napari's canvas texts of ours show (scale bar, the tracks legend, the live status):
#: printable ASCII and the few others our units and legends use
CANVAS_GLYPHS = "".join(chr(code) for code in range(32, 127)) + "µ±θ·×−–°²"


def preload_glyphs(viewer, parent) -> None:
    """Render the canvas font's glyphs of :data:`CANVAS_GLYPHS` one an event-loop turn, ahead of use.

    napari draws canvas text (the scale bar, a text overlay, layer text) from a glyph atlas that it
    fills on the GUI thread, 6-8 ms a new character, when a text first shows it: the tracks
    legend's first display held the GUI some 0.2 s for its 30 characters. Loaded one a turn, no
    turn takes longer than a glyph. ``parent`` (the workspace) owns the timer, so the loading stops
    when it closes. Where the canvas's font is not where napari 0.9 keeps it, nothing is done: the
    texts then load their glyphs as they first show.
    """
    from qtpy.QtCore import QTimer

    try:
        canvas = viewer.window._qt_viewer.canvas
        info = canvas.font_info() if callable(canvas.font_info) else canvas.font_info
        font = info.font_manager.get_font(info.face, False, False)
    except (AttributeError, TypeError):  # another napari: nothing to preload
        return
    pending = list(CANVAS_GLYPHS)
    timer = QTimer(parent)
    timer.setInterval(0)

    def next_glyph() -> None:
        if not pending:
            timer.stop()
            return
        try:
            font[pending.pop(0)]
        except RuntimeError:  # the atlas is full: the rest are left to napari
            pending.clear()

    timer.timeout.connect(next_glyph)
    timer.start()


def _dispatch() -> None:
    """Run the first redraw waiting, then give the event loop a turn (repaints, clicks, timers)
    before the next: the widgets' views of one result never hold the GUI together."""
    try:
        while _QUEUE:
            redraw = _QUEUE.pop(0)
            if redraw.alive:
                redraw.draw()
                break
    finally:  # a redraw that raised must not stall the ones behind it
        if _QUEUE:
            _DISPATCH[0].start()


class Redraw:
    """``draw()`` run on the main thread at a later turn of its event loop, once however often it is
    asked for before: each widget's view of a new result is drawn in a turn of its own, one redraw
    a turn in the order asked (the GUI repaints and takes clicks between them), and a burst of
    results (live mode) is drawn once, as the newest.

    Parameters
    ----------
    parent : QWidget
        The widget that draws (nothing is drawn once it is gone).
    draw : callable()
        Reads the model when it runs.
    interval_ms : int
        At most one draw in this time (0: as soon as the redraws asked before it are done).
    """

    def __init__(self, parent, draw, interval_ms: int = 0) -> None:
        from qtpy.QtCore import QTimer

        self.draw = draw
        self._timer = QTimer(parent)  # deleted with the parent: tells whether it is still there
        self._timer.setSingleShot(True)
        self._timer.setInterval(interval_ms)
        self._timer.timeout.connect(self._queue)
        if not _DISPATCH:
            dispatcher = QTimer()
            dispatcher.setSingleShot(True)
            dispatcher.setInterval(0)
            dispatcher.timeout.connect(_dispatch)
            _DISPATCH.append(dispatcher)

    @property
    def alive(self) -> bool:
        try:
            self._timer.isActive()
        except RuntimeError:  # the widget is gone, and its timer with it
            return False
        return True

    @property
    def waiting(self) -> bool:
        if not self.alive:
            return False
        return self in _QUEUE or self._timer.isActive()

    def __call__(self, *_) -> None:
        if not self.alive:
            return
        if self._timer.interval():
            if not self._timer.isActive():  # asked again before it ran: it runs once, at the first time set
                self._timer.start()
                _THROTTLED.add(self)
        else:
            self._queue()

    def _queue(self) -> None:
        if self not in _QUEUE:
            _QUEUE.append(self)
        if not _DISPATCH[0].isActive():
            _DISPATCH[0].start()


_THROTTLED: weakref.WeakSet = weakref.WeakSet()


def leave_a_core() -> None:
    """In a worker thread: its compiled kernels use one thread fewer than the machine has (numba's
    count is per thread), so that the GUI thread, and the software renderer of a machine without a
    GPU, keep a core while a fit or an analysis runs."""
    import numba

    numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS - 1))


class Job:
    """One long action of a widget in a napari worker thread, its result handed to the main thread.

    ``work`` (no arguments) runs in the worker and must not touch layers or widgets; ``done(value)``
    runs on the main thread with its return value. An :class:`InputError` raised by ``work``, or an
    OSError of a file it writes, is reported in ``status`` (one line and a notification, never a
    traceback) and ``failed()`` runs; any other exception is reported as "... failed" with napari's
    traceback notification beside it. While a job runs, ``buttons`` are disabled and ``cancel_button``
    enabled. :meth:`cancel` drops the result when it arrives (an analysis cannot be interrupted
    halfway; a cancelled job changes nothing it was to change).

    Parameters
    ----------
    status : magicgui Label
        The widget's status line.
    buttons : sequence of magicgui widgets
        Disabled while a job runs.
    cancel_button : magicgui PushButton, optional
        Enabled while a job runs; it cancels the job.
    """

    def __init__(self, status: Label, buttons=(), cancel_button=None) -> None:
        self.status = status
        self.buttons = list(buttons)
        self.cancel_button = cancel_button
        self.worker = None
        self._on_cancel = None
        if cancel_button is not None:
            cancel_button.enabled = False
            cancel_button.changed.connect(self.cancel)

    @property
    def busy(self) -> bool:
        return self.worker is not None

    def _enable(self, running: bool) -> None:
        for button in self.buttons:
            button.enabled = not running
        if self.cancel_button is not None:
            self.cancel_button.enabled = running

    def start(self, work, done, *, desc: str, failed=None, cancelled=None, replace: bool = False) -> bool:
        """Run ``work`` in a worker, then ``done`` with its value on the main thread.

        ``failed()`` runs if it is refused or fails, ``cancelled()`` if Cancel drops it (to undo what
        was changed before it started). With ``replace`` a running job is dropped for this one (a
        newer analysis of newer inputs); without, a running job refuses this one with a message.
        Returns whether it started.
        """
        from napari.qt.threading import create_worker

        if self.worker is not None:
            if not replace:
                report(self.status, f"still {desc}: wait for it to finish, or press Cancel", error=False)
                return False
            self.worker = None

        def guarded():
            leave_a_core()
            try:
                return True, work()
            except InputError as error:  # the user's to fix: one line, not a traceback
                return False, error
            except OSError as error:
                where = f"{error.filename}: " if error.filename else ""
                return False, InputError(f"{where}{error.strerror or error}")
            except RuntimeError as error:  # reported as any other error, not mistaken for the worker's own
                raise ValueError(str(error)) from error

        def returned(value) -> None:
            if worker is not self.worker or not self._alive():  # cancelled, replaced, or the dock closed
                return
            ok, payload = value
            if ok:
                done(payload)
            else:
                report(self.status, payload)
                if failed is not None:
                    failed()

        def errored(error: Exception) -> None:
            if worker is self.worker and self._alive():
                report(self.status, f"{desc} failed: {error}")
                if failed is not None:
                    failed()

        def finished() -> None:
            _RUNNING.discard(worker)
            if worker is self.worker:
                self.worker = None
                if self._alive():
                    self._enable(False)

        self._on_cancel = cancelled
        worker = create_worker(guarded, _progress={"desc": desc}, _start_thread=False)
        worker.returned.connect(returned)
        worker.errored.connect(errored)
        worker.finished.connect(finished)
        self.worker = worker
        _RUNNING.add(worker)
        self._enable(True)
        self.status.value = f"{desc}..."
        worker.start()
        return True

    def _alive(self) -> bool:
        """Whether the widget is still there (a dock closed while its job ran is not drawn into)."""
        try:
            self.status.native.objectName()
        except RuntimeError:
            return False
        return True

    def cancel(self, *_) -> None:
        """Drop the running job's result when it arrives (nothing it was to change is changed)."""
        if self.worker is not None:
            self.worker = None
            self._enable(False)
            undo, self._on_cancel = self._on_cancel, None
            if undo is not None:
                undo()
            succeeded(self.status, "cancelled: nothing was changed")


TRACKS_LAYER = "tracks"
ROLE_CODES = {"device": 0.0, "reference": 1.0, "unassigned": 2.0, "stage": 3.0}
#: each role's track colour (by code), named as the legend names it
ROLE_COLOURS = {
    "device": ("orange", "#ff9f1c"),
    "reference": ("cyan", "#2ee6e6"),
    "unassigned": ("grey", "#8c8c8c"),
    "stage": ("lime", "#7CFC00"),
}
#: the colours of the bodies beyond the device and the substrate, in the order of bodies.csv
BODY_PALETTE = (
    ("magenta", "#e64980"),
    ("yellow", "#fcc419"),
    ("blue", "#5c7cfa"),
    ("green", "#40c057"),
    ("purple", "#be4bdb"),
    ("brown", "#a0522d"),
    ("teal", "#15aabf"),
    ("pink", "#faa2c1"),
)


def body_colours(result) -> dict[str, tuple[str, str]]:
    """Each body's track colour (name, hex), by its name: the device orange, the substrate cyan
    (the references' colour), the others from :data:`BODY_PALETTE` in the order of ``bodies.csv``."""
    out = {}
    bodies = result.bodies if getattr(result, "bodies", None) is not None else None
    if bodies is None or not len(bodies):
        return out
    loc = result.localizations
    device = set(loc.loc[loc["role"] == "device", "body"]) if "body" in loc else set()
    others = iter(BODY_PALETTE * (1 + len(bodies) // len(BODY_PALETTE)))
    for name, role in zip(bodies["body"], bodies["role"], strict=True):
        if role == "substrate":
            out[name] = ROLE_COLOURS["reference"]
        elif name in device:
            out[name] = ROLE_COLOURS["device"]
        else:
            out[name] = next(others)
    return out


def _track_keys(result) -> tuple[list[str], dict[str, tuple[str, str]], np.ndarray]:
    """The legend's entries (in order), their colours, and each linked fit's entry."""
    loc = result.localizations
    linked = loc[loc["particle"] >= 0]
    colours = body_colours(result)
    substrate = next((n for n, c in colours.items() if c == ROLE_COLOURS["reference"]), None)
    body = linked["body"].fillna("").astype(str) if "body" in linked else pd.Series("", index=linked.index)
    role = linked["role"].astype(str)
    key = np.where(role == "stage", "stage", np.where(role == "device", "device", body.to_numpy()))
    key = np.where((role == "reference") & (key == ""), "reference", key)
    key = np.where((key == substrate) & (role == "reference"), "reference", key)
    key = np.where((key == "") | (role == "unassigned") & ~np.isin(key, list(colours)), "unassigned", key)
    palette = {
        "device": ROLE_COLOURS["device"],
        "reference": ROLE_COLOURS["reference"],
        **{n: c for n, c in colours.items() if c not in (ROLE_COLOURS["device"], ROLE_COLOURS["reference"])},
        "stage": ROLE_COLOURS["stage"],
        "unassigned": ROLE_COLOURS["unassigned"],
    }
    order = [k for k in palette if (key == k).any()]
    return order, palette, key


def tracks_legend(result, lines: bool = True) -> str:
    """The canvas's legend of the tracks' colours: each body shown by its colour (with ``lines``,
    one a line for more than two: a row of them runs off a narrow canvas)."""
    order, palette, _ = _track_keys(result)
    colours = body_colours(result)
    substrate = next((n for n, c in colours.items() if c == ROLE_COLOURS["reference"]), None)
    device = next((n for n, c in colours.items() if c == ROLE_COLOURS["device"]), "device")

    def label(key: str) -> str:
        if key == "reference":
            return "substrate (references)" if substrate in (None, "substrate") else f"{substrate} (substrate)"
        if key == "device":
            return device if device == "device" else f"{device} (device)"
        return key

    entries = [f"{label(k)} {palette[k][0]}" for k in order]
    if len(entries) <= 2 or not lines:
        return "tracks: " + ", ".join(entries)
    return "tracks:\n" + "\n".join(entries)


def image_placement(viewer, name: str | None, with_time: bool = False) -> dict:
    """``scale`` and ``translate`` for an overlay of the named image layer: its (y, x) axes
    (napari leaves an RGB layer's colour axis out of both), with its time axis in front if
    ``with_time``; unit placement if the layer is gone."""
    if name is None or name not in viewer.layers:
        n = 3 if with_time else 2
        return {"scale": (1.0,) * n, "translate": (0.0,) * n}
    layer = viewer.layers[name]
    scale, translate = tuple(layer.scale[-2:]), tuple(layer.translate[-2:])
    units = tuple(str(u) for u in getattr(layer, "units", ())[-2:])
    if with_time:
        has_time = layer.ndim >= 3
        scale = (float(layer.scale[0]) if has_time else 1.0, *scale)
        translate = (float(layer.translate[0]) if has_time else 0.0, *translate)
        units = (str(layer.units[0]) if has_time and units else "pixel", *units)
    placement = {"scale": scale, "translate": translate}
    if len(units) == len(scale):  # napari's scale bar reads its unit from every layer's (0.9)
        placement["units"] = units
    return placement


#: the layers this plugin draws over the image, placed as the image is
OVERLAY_LAYERS = (
    "detection mask",
    "detection ROIs",
    "fits",
    "fit ROIs",
    TRACKS_LAYER,
    "constellation selection",
    "selected fit",
    "selected step",
)


def place_layer(layer, placement: dict) -> None:
    """Give ``layer`` the ``scale`` and ``translate`` of ``placement``, only where they differ (each
    assignment makes napari recompute the viewer's dims, some 8 ms)."""
    for name in ("scale", "translate"):
        if not np.array_equal(np.asarray(getattr(layer, name), float), np.asarray(placement[name], float)):
            setattr(layer, name, placement[name])
    units = placement.get("units")
    if units is not None and tuple(str(u) for u in getattr(layer, "units", units)) != tuple(units):
        layer.units = units


def place_overlays(viewer, image_name: str | None) -> None:
    """Place the plugin's layers as the named image is (after its pixel size, hence scale, changed)."""
    for layer in viewer.layers:
        if layer.name in OVERLAY_LAYERS:
            place_layer(layer, image_placement(viewer, image_name, with_time=layer.ndim >= 3))


def text_overlay(viewer):
    """The canvas's text overlay (``viewer.canvas.overlays.text`` from napari 0.9, before it
    ``viewer.text_overlay``)."""
    canvas = getattr(viewer, "canvas", None)
    overlays = getattr(canvas, "overlays", None)
    return overlays.text if overlays is not None else viewer.text_overlay


def show_tracks(viewer, result, image_layer: str | None) -> None:
    """The linked particle tracks as a Tracks layer coloured by body (our earlier one updated in
    place: removing a layer costs napari a garbage collection, some 0.3 s), each track's whole path
    shown at every frame, and the colours' legend in the canvas (:func:`tracks_legend`). A layer
    already showing ``result`` is left as it is."""
    from napari.layers import Tracks

    existing = viewer.layers[TRACKS_LAYER] if TRACKS_LAYER in viewer.layers else None
    if not isinstance(existing, Tracks):
        existing = None
    elif existing.metadata.get("result") is not None and existing.metadata["result"]() is result:
        return
    table = result.localizations
    linked = table[table["particle"] >= 0]
    legend = text_overlay(viewer)  # napari has no legend for tracks: the canvas's text overlay says it
    if linked.empty:
        if existing is not None:
            viewer.layers.remove(TRACKS_LAYER)
        if legend.text.startswith("tracks:"):
            legend.visible = False
        return
    from napari.utils.colormaps import Colormap

    data = linked[["particle", "frame", "y_px", "x_px"]].to_numpy(np.float64)
    roles = linked["role"].map(ROLE_CODES).fillna(ROLE_CODES["unassigned"]).to_numpy()
    order, palette, key = _track_keys(result)
    top = max(len(order) - 1, 1)
    codes = np.array([order.index(k) for k in key], np.float64) / top
    # one colour per body: the codes 0, 1, ... at the colormap's controls 0, 1/n, ..., 1
    entries = [palette[k][1] for k in order] + ([palette[order[-1]][1]] if len(order) == 1 else [])
    colours = Colormap(entries, controls=np.linspace(0, 1, len(entries)), name="bodies")
    n_frames = int(table["frame"].max() - table["frame"].min()) + 1 if len(table) else 1
    features = {"role": roles, "body_colour": codes}
    if "body" in linked:
        features["body"] = linked["body"].fillna("").astype(str).to_numpy()
    placement = image_placement(viewer, image_layer, with_time=True)
    if existing is None:
        existing = viewer.add_tracks(
            data,
            features=features,
            color_by="body_colour",
            colormaps_dict={"body_colour": colours},
            name=TRACKS_LAYER,
            tail_length=n_frames,
            head_length=n_frames,
            tail_width=3,
            **placement,
        )
    else:
        existing.color_by = "track_id"  # always there: new data clears the features it colours by
        existing.data = data
        existing.features = features
        existing.colormaps_dict = {"body_colour": colours}
        existing.color_by = "body_colour"
        existing.tail_length, existing.head_length = n_frames, n_frames
        place_layer(existing, placement)
    existing.metadata["result"] = weakref.ref(result)
    legend.text, legend.visible, legend.position = tracks_legend(result), True, "top_left"
