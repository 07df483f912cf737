"""Follow acquisition: a TIFF being written, or a folder receiving TIFFs, analysed as frames arrive.

The GUI's side of :class:`~napari_mems_kin.watch.LiveAnalysis` (``napari-mems-kin watch``): a
worker thread polls the source, localizes each new frame once and recomputes the kinematics at
most once a second (the newer frames' poses provisional in between); the main thread grows a
``live: NAME`` image layer with the frames read, shows the fits so far and hands each
provisional result to the shared model, so that the Trajectory summary and the plots follow the
run. Stopping (the toggle again) analyses the frames
read, as ``analyze`` would the finished stack, and that result replaces the provisional one.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from magicgui.widgets import Container, FileEdit, PushButton

from ..errors import InputError
from ._common import Redraw, in_gui_words, leave_a_core, report, succeeded, wrapping_label

LIVE_PREFIX = "live: "
#: seconds between the kinematics' updates, and between polls of a source with nothing new
UPDATE_INTERVAL_S = 1.0
POLL_S = 0.1
#: at most one redraw of the live layer in this time (each costs napari a slice of every layer)
LAYER_INTERVAL_MS = 250
#: at most one provisional result shown in this time (the poses are extended up to 5 times a
#: second, and each result redraws the plots and the summary)
RESULT_INTERVAL_MS = 500


def _follow(live, stop, update_interval_s: float = UPDATE_INTERVAL_S, poll_s: float = POLL_S):
    """The worker: poll, localize, update; yields ``(frames so far or None, result or None, status)``; returns
    the final result (:meth:`LiveAnalysis.finish`) once ``stop()`` is true. Only this thread
    touches ``live`` until it returns; the main thread gets copies and results."""
    leave_a_core()
    try:
        return (yield from _follow_loop(live, stop, update_interval_s, poll_s))
    except RuntimeError as error:  # a worker takes a RuntimeError for its own deletion and swallows it
        raise ValueError(str(error)) from error


class FrameBuffer:
    """The frames read so far, in a buffer that doubles, filled by the worker: the main thread gets
    views of it (:meth:`frames`), whose frames are never written again (a full buffer is copied to a
    new one, the old left as it was). Copying 2048² frames there held the GUI 0.3 s a time."""

    def __init__(self) -> None:
        self._array: np.ndarray | None = None
        self.n = 0

    def extend(self, frames: list) -> None:
        """Append ``frames``, each (y, x) or (y, x, channel) as read."""
        frames = list(frames)
        if not frames:
            return
        new = np.stack(frames)
        if self._array is None:
            self._array = np.empty((max(64, len(new)), *new.shape[1:]), new.dtype)
        if self.n + len(new) > len(self._array):
            grown = np.empty((max(2 * len(self._array), self.n + len(new)), *self._array.shape[1:]), self._array.dtype)
            grown[: self.n] = self._array[: self.n]
            self._array = grown
        self._array[self.n : self.n + len(new)] = new
        self.n += len(new)

    def frames(self) -> np.ndarray | None:
        """The frames so far, (frames, y, x[, channel]), a view; None before the first."""
        return None if self._array is None else self._array[: self.n]


def _follow_loop(live, stop, update_interval_s: float, poll_s: float):
    from ..watch import UpdateSchedule, status_line

    buffer = FrameBuffer()
    live.on_frames = buffer.extend
    schedule, shown_frames = UpdateSchedule(update_interval_s), 0
    while not stop():
        got = live.poll()
        _, result = live.advance(schedule)  # an update ended, or the newer frames' poses extended
        frames = buffer.frames() if buffer.n != shown_frames else None
        shown_frames = buffer.n
        yield frames, result, status_line(live, live.result)
        if not got:
            time.sleep(live.wait_s(schedule, poll_s))
    return live.finish()


class FollowControls:
    """The "Follow acquisition" toggle, the path it follows, and its status line.

    Parameters
    ----------
    viewer : napari Viewer
    model : AnalysisModel
    show_fits : callable(table, layer_name)
        Draws the fits over the live layer (the Fit widget's ``show_fits``).
    """

    def __init__(self, viewer, model, show_fits: Callable[[pd.DataFrame, str], None]) -> None:
        self.viewer = viewer
        self.model = model
        self.show_fits = show_fits
        self.path = FileEdit(label="acquisition", mode="r")
        self.path.tooltip = (
            "a TIFF that is being written (pages appended) or a folder receiving one TIFF per "
            "frame: type or paste a folder's path"
        )
        self.toggle = PushButton(text="Follow acquisition")
        self.toggle.native.setCheckable(True)
        self.toggle.tooltip = (
            "analyse the acquisition as its frames arrive (the plots update about once a "
            "second); press again to stop and analyse all the frames read"
        )
        self.status = wrapping_label("")
        self.container = Container(widgets=[self.path, self.toggle, self.status])
        self.worker = None
        self.live = None
        self._stop = False
        self._frames: np.ndarray | None = None  # the frames read so far: a view of the worker's FrameBuffer
        self.layer_name: str | None = None
        self.toggle.native.toggled.connect(self._toggled)
        self._closed = False
        self._provisional = None  # the newest provisional result not yet shown
        self._shown = None  # (result, final) whose fits are to be shown next
        self._shown_result = None  # (result, final) whose fits are shown, the result itself next
        self._fits_shown = None  # the table of the fits drawn (a provisional extension keeps its update's)
        parent = self.container.native
        self._grow_layer = Redraw(parent, self._show_frames, LAYER_INTERVAL_MS)
        self._go_to_newest = Redraw(parent, self._show_newest_frame)
        self._show_provisional = Redraw(parent, self._show_newest)  # at the next turn ...
        self._show_provisional_later = Redraw(parent, self._show_newest, RESULT_INTERVAL_MS)  # ... or later
        self._result_shown_at = -np.inf
        self._next_fits = Redraw(parent, self._show_fits)
        self._next_result = Redraw(parent, self._show_result)
        self.container.native.destroyed.connect(self._close)

    def _close(self, *_) -> None:
        """The dock is gone: the worker stops (its result is dropped) and nothing is shown any more."""
        self._closed, self._stop = True, True

    @property
    def _n(self) -> int:
        """Frames read so far."""
        return 0 if self._frames is None else len(self._frames)

    @property
    def following(self) -> bool:
        return self.worker is not None

    def _toggled(self, on: bool) -> None:
        if on and self.worker is None:
            self.start()
        elif not on and self.worker is not None:
            self.stop()

    def _set_toggle(self, on: bool) -> None:
        self.toggle.native.blockSignals(True)
        self.toggle.native.setChecked(on)
        self.toggle.native.blockSignals(False)

    def start(self) -> None:
        """Start following the path (refused, with a message, when it cannot be)."""
        from napari.qt.threading import create_worker

        from ..watch import LiveAnalysis

        text = str(self.path.value) if self.path.value else ""
        try:
            if text in ("", "."):
                raise InputError("choose the acquisition to follow first: a TIFF being written or a folder")
            # the frames range of a stack does not apply to an acquisition: every frame is followed
            self.live = LiveAnalysis(text, params=dataclasses.replace(self.model.parameters, frames=None))
        except InputError as error:
            self._set_toggle(False)
            report(self.status, error)
            return
        self._stop, self._frames, self._fits_shown = False, None, None
        self.layer_name = LIVE_PREFIX + Path(text).name
        self.worker = create_worker(
            _follow,
            self.live,
            lambda: self._stop,
            _connect={"yielded": self._arrived, "returned": self._finished, "errored": self._errored},
        )
        self._set_toggle(True)
        succeeded(self.status, f"following {text}: waiting for frames...")

    def stop(self) -> None:
        """Stop following: the worker analyses the frames read and returns the final result."""
        self._stop = True
        succeeded(self.status, "stopping: analysing the frames read...")

    def _arrived(self, update) -> None:
        """A poll's news: the frames are buffered and the newest result kept; both are drawn
        coalesced (the layer at most every LAYER_INTERVAL_MS, a result at the next turn of the
        event loop but at most every RESULT_INTERVAL_MS), so a burst of news costs the GUI one
        redraw, not one per poll."""
        if self._closed:
            return
        frames, result, status = update
        if frames is not None:
            self._frames = frames
            self._grow_layer()
        if result is not None:
            self._provisional = result
            if time.monotonic() - self._result_shown_at >= RESULT_INTERVAL_MS / 1000:
                self._show_provisional()
            else:
                self._show_provisional_later()
        self.status.value = status

    def _show_newest(self) -> None:
        result, self._provisional = self._provisional, None
        if result is not None and not self._closed and self.worker is not None:
            self._result_shown_at = time.monotonic()
            self._show(result, final=False)

    def _show_frames(self) -> None:
        """The live layer as the frames buffered so far, on the newest frame."""
        if self._closed or self._frames is None:
            return
        data = self._frames
        if self.layer_name in self.viewer.layers and self.viewer.layers[self.layer_name].data.shape == data.shape:
            return
        if self.layer_name in self.viewer.layers:
            self.viewer.layers[self.layer_name].data = data
        else:
            size = self.live.params.pixel_size_nm if self.live.params is not None else None
            placed = {"scale": (1.0, size, size), "units": ("pixel", "nm", "nm")} if size and data.ndim == 3 else {}
            self.viewer.add_image(data, name=self.layer_name, metadata={"pixel_size_nm": size}, **placed)
        if data.ndim >= 3:
            self._go_to_newest()  # at the next turn: each slices every layer, some 0.1 s apiece

    def _show_newest_frame(self) -> None:
        if not self._closed and self.layer_name in self.viewer.layers:
            self.viewer.dims.set_current_step(0, self.viewer.layers[self.layer_name].data.shape[0] - 1)

    def _show(self, result, final: bool) -> None:
        """Show ``result``: the frames now, its fits at the next turn of the event loop, the result
        itself (the other widgets' redraws) at the turn after, so that no turn holds them all."""
        self._shown = (result, final)
        self._show_frames()  # the frames the result is of, and the layer its fits are drawn over
        self._next_fits()

    def _show_fits(self) -> None:
        if self._shown is None or self._closed:
            return
        (result, final), self._shown = self._shown, None
        if final:  # the worker is done: its table is ours to read
            self.model.set_localizations(
                self.live.localizations, self.layer_name, self._n, frame_shape_px=self.live.frame_shape_px
            )
        if result.localizations is not self._fits_shown:
            self.show_fits(result.localizations, self.layer_name)
            self._fits_shown = result.localizations
        if self._shown_result is None or not self._shown_result[1]:  # a provisional never replaces the final
            self._shown_result = (result, final)
        self._next_result()

    def _show_result(self) -> None:
        if self._shown_result is None or self._closed:
            return
        (result, final), self._shown_result = self._shown_result, None
        model = self.model
        model.image_layer, model.n_frames = self.layer_name, self._n
        model.set_result(result, provisional=not final)

    def _finished(self, result) -> None:
        self.worker = None
        if self._closed:
            return
        self._set_toggle(False)
        self._show(result, final=True)
        latency = self.live.latency_s()
        succeeded(
            self.status,
            f"stopped after {self.live.n_frames} frames: analysed as analyze would the finished "
            f"stack; latency frame → pose median {latency['median']:.2f} s, max "
            f"{latency['max']:.2f} s",
        )

    def _errored(self, error: Exception) -> None:
        self.worker = None
        if self._closed:
            return
        self._set_toggle(False)
        report(self.status, f"following stopped: {in_gui_words(error) if isinstance(error, InputError) else error}")
