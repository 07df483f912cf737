"""Live mode: follow an acquisition while it is written, and analyse it as frames arrive.

The frames come from a source polled for the frames complete so far
(:mod:`napari_mems_kin.io.growing`): :class:`~napari_mems_kin.io.growing.GrowingTiff`, a TIFF
to which pages are appended, or :class:`~napari_mems_kin.io.growing.TiffFolder`, a folder
receiving one TIFF per frame; neither ever reads a half-written page.

:class:`LiveAnalysis` analyses what a source gives. What is incremental, and what is not:

- **Localization (Steps 1-3) is incremental**: each frame is detected and fitted exactly once,
  when it arrives (:func:`~napari_mems_kin.localization.localizer.iter_batches`), and only its fits are kept,
  never its pixels. A fit does not depend on the other frames of its batch (``batch_frames`` is
  "speed only"), so the accumulated table is the table ``localize`` makes of the whole stack.
- **Kinematics are recomputed** on the accumulated table at each :meth:`LiveAnalysis.update`:
  linking, roles, registration, steps, phase and uncertainties
  (:func:`~napari_mems_kin.pipeline.analyze_localizations`). They are not made incremental
  because every one of them looks at the whole run: roles take tracks present in half the
  frames, the constellation's model is built from all frames, ``--phase auto`` picks the phase
  whose rests move least over all rests, and the rest-pair uncertainty pools all rests. That is
  what makes the final result exactly ``analyze``'s; but its cost grows with the frames, so the
  updates come further apart as the run grows (:class:`UpdateSchedule`).
- **Poses are extended in between** (:meth:`LiveAnalysis.extend`): the frames localized since the
  last update are linked to its tracks and registered against its last frames
  (:func:`~napari_mems_kin.kinematics.provisional.provisional_poses`), at a cost that does not
  grow with the run. Those poses are provisional, and the next update replaces them.

:meth:`LiveAnalysis.finish` is the final result: ``analyze`` of the finished stack, table for
table. Each frame's wall time when it was first seen complete and when its pose was first
known (an extension's or an update's) give the latency (:meth:`LiveAnalysis.latency_s`).

No Qt here: the command line's ``watch`` and the GUI call the same object from one thread; the
object runs its updates in a thread of its own (:meth:`LiveAnalysis.start_update`), on a table
taken before, so that the polls and the extensions of the poses go on while one runs.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np
import pandas as pd

from . import interrupt
from .config.parameters import Parameters
from .errors import InputError
from .io.growing import FrameSource, SourceChanged, frame_source
from .io.stacks import resolve_pixel_size
from .localization.localizer import DetectionThreads, as_frames, iter_batches
from .localization.schema import concat_localizations, pool_noise_scale, pooled_noise_scale
from .results.result import Result

__all__ = ["LiveAnalysis", "UpdateSchedule", "status_line"]

#: Frames read from a source in one go (the rest wait for the next call), to bound memory.
READ_CHUNK = 64
#: ... and bytes (at least a frame): 2048² pages go 8 a poll, so that the frames of one poll are
#: freed before the next is read and the allocator gives their memory again (512 MB of fresh
#: pages a poll cost ~4 ms a page in page faults, more than the read)
READ_BYTES = 64 * 2**20


#: The largest share of the time :class:`UpdateSchedule`'s updates take (their interval stretches).
MAX_UPDATE_SHARE = 0.25
#: Seconds at least between two provisional extensions of the poses (:meth:`LiveAnalysis.extend`).
PROVISIONAL_INTERVAL_S = 0.2


class _GlobalFrames:
    """Frames ``start ...`` of a poll, indexed by their frame number (for ``iter_batches``): each
    frame as read, in :func:`as_frames`' form, a view (a 2048² page is not copied into a stack)."""

    def __init__(self, frames: list[np.ndarray], start: int, channel: str) -> None:
        self._frames, self._start, self._channel = frames, start, channel
        first = self[start]
        self.dtype = first.dtype
        self.shape = (start + len(frames), *first.shape)  # frame numbers run up to start + len

    def __getitem__(self, index: int) -> np.ndarray:
        return as_frames(self._frames[index - self._start][None], self._channel)[0]


class UpdateSchedule:
    """When the next kinematics update is due: results at most ``interval_s`` apart while the
    updates are quick, and the updates never more than ``max_share`` of the time.

    An update is due ``interval`` after the previous one ended, less the time the previous one
    ran and a tenth of the interval for the poll in between: the next result is then known within
    ``interval`` of the last (while updates take the same time, give or take that tenth), and the
    updates start 0.9 ``interval`` apart. The ``interval`` is ``interval_s``, stretched to
    ``took / (0.9 max_share)`` once the last two updates both took longer than ``max_share`` of
    0.9 ``interval_s`` (``took`` the shorter of the two: one slow update, a cold cache's first,
    does not stretch it; an update in a thread of its own, :meth:`end`, stretches it by its CPU
    time, the share of the cores it takes from the reading). An update recomputes the kinematics
    of every frame so far, so its cost grows with the acquisition, and updates once a second
    would in time leave no time to read and localize the frames arriving (at 2048² and 50
    frames/s an update on 1000 frames takes ~0.3-0.8 s), and the lag would grow without end;
    stretched, the reading keeps up.
    :meth:`sleep_s` caps a poll's sleep at the time left until the next update is due.

    Parameters
    ----------
    interval_s : float
        The longest wanted time between two results known, s, while updates are quick.
    clock : callable, optional
        Seconds (``time.monotonic`` by default).
    max_share : float, optional
        The largest share of the time the updates take, 0 < ``max_share`` <= 1 (0.25).
    """

    def __init__(
        self, interval_s: float, clock: Callable[[], float] = time.monotonic, max_share: float = MAX_UPDATE_SHARE
    ) -> None:
        if not 0 < max_share <= 1:
            raise ValueError(f"max_share {max_share}: expected a share of the time, 0 < max_share <= 1")
        self.interval_s = float(interval_s)
        self.clock = clock
        self.max_share = float(max_share)
        self._ended = -np.inf
        self._started = -np.inf
        self._took = 0.0  # what the last update took (an update in a thread: its CPU)
        self._took_before = 0.0  # the update before the last's (0 before there were two)
        self._ran = 0.0  # the last update's wall time, from begin to end

    @property
    def interval(self) -> float:
        """The time between two results, s: ``interval_s``, or longer where updates are slow."""
        return max(self.interval_s, min(self._took, self._took_before) / (0.9 * self.max_share))

    @property
    def next_due(self) -> float:
        """The clock time the next update is due at."""
        interval = self.interval
        return self._ended + 0.9 * interval - self._ran

    def due(self, now: float | None = None) -> bool:
        """Whether an update is due now."""
        return (self.clock() if now is None else now) >= self.next_due

    def run(self, update: Callable[[], object]) -> object:
        """Call ``update()``, timing it; returns what it returns."""
        self.begin()
        out = update()
        self.end()
        return out

    def begin(self) -> None:
        """An update starts now (one run elsewhere, in a thread of its own: :meth:`end` when it ends)."""
        self._started = self.clock()

    def end(self, took_s: float | None = None) -> None:
        """The update begun last has ended now; ``took_s``: what it took (an update in a thread of
        its own: its CPU time), else the time since :meth:`begin`."""
        self._ended = self.clock()
        self._ran = self._ended - self._started
        took = self._ran if took_s is None or not np.isfinite(took_s) else took_s
        self._took_before, self._took = self._took, took

    def sleep_s(self, poll_s: float, now: float | None = None) -> float:
        """How long to sleep before the next poll: ``poll_s``, or less if an update falls due."""
        now = self.clock() if now is None else now
        return float(min(poll_s, max(0.0, self.next_due - now)))


class LiveAnalysis:
    """Follow a source of frames: localize each frame once, as it arrives; recompute the
    kinematics on the fits so far on :meth:`update`; :meth:`finish` is ``analyze``'s result.

    Parameters
    ----------
    source : GrowingTiff, TiffFolder, str or path
        Where frames arrive (a path is given to :func:`frame_source`).
    pixel_size_nm : float, optional
        The pixel pitch; from the first frame's metadata if not given.
    clock : callable, optional
        Wall time in seconds (``time.monotonic``), for the latencies.
    on_frames : callable, optional
        Called with each poll's new frames (a list of arrays, as the source gives them) before
        they are localized: how a viewer shows the stack growing without reading it twice. The
        arrays are read into again by the next poll (fresh ones cost the kernel ~2 ms a 2048²
        page): copy what is kept.
    params : Parameters, optional
        Checked parameters, given instead of ``pixel_size_nm`` and ``options`` (its pixel size
        may be None: the first frame's metadata gives it).
    **options
        Fields of :class:`~napari_mems_kin.config.parameters.Parameters`, as ``analyze`` takes them.
        A ``frames`` range is taken as it arrives and must count from the start (no negative
        values: the end is not known while the stack grows).

    Attributes
    ----------
    localizations : DataFrame
        The fits of the frames localized so far.
    n_frames : int
        Frames localized so far (from the first of ``frames``).
    result : Result or None
        The latest provisional result (:meth:`update`, or :meth:`extend`: the last update's with
        the newer frames' provisional poses appended), None before the first.
    n_posed : int
        Frames whose pose is known so far, provisional or not.
    waiting : str
        Why the last :meth:`update` has no result yet (too few frames, no rest ...), else "".
    """

    def __init__(
        self,
        source,
        pixel_size_nm: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_frames: Callable[[list], None] | None = None,
        params: Parameters | None = None,
        **options,
    ) -> None:
        if params is not None and (options or pixel_size_nm is not None):
            raise TypeError("give params, or pixel_size_nm and the options, not both")
        self.source = source if isinstance(source, FrameSource) else frame_source(source)
        self.on_frames = on_frames
        if params is None:  # bad values refused now
            params = Parameters.from_mapping({**options, "pixel_size_nm": pixel_size_nm})
        self._given = params
        frames = params.frames
        if frames is not None and (frames[0] < 0 or (frames[1] is not None and frames[1] < 0)):
            raise InputError(
                f"{{frames}} {frames[0]}:{frames[1]}: a frame counted from the end is not known while "
                "the stack is written; give FIRST:LAST counted from the first frame"
            )
        self._first = 0 if frames is None else int(frames[0])
        self._last = None if frames is None else frames[1]
        self.clock = clock
        self.params: Parameters | None = None
        self._localize_params: Parameters | None = None
        self._tables: list[pd.DataFrame] = []
        self._fresh: list[pd.DataFrame] = []  # the fits since the last update, as fitted
        self._scale = float("nan")  # the last update's pooled noise scale (pool_noise_scale)
        self._table_scale = float("nan")  # ... and the table's, as last joined
        self._table: pd.DataFrame | None = None
        self.n_seen = 0  # frames the source gave, all of them (also before --frames' first)
        self.n_frames = 0  # frames localized
        self._readable: list[float] = []  # per frame localized: when it was seen complete
        self._pose: list[float] = []  # per frame: when a result first held its pose
        self._analysed: list[float] = []  # ... and when an update first analysed it
        self.result: Result | None = None
        self._updated: Result | None = None  # the last update's result (without provisional poses)
        self._result_frames = 0  # frames it analysed
        self.n_posed = 0
        self._covered = 0  # frames self.result holds the poses of
        self._ends: pd.DataFrame | None = None  # the last update's tracks' last positions (track_ends)
        self._extended_at = -np.inf
        self._tried = 0  # frames the last update begun was of (one that failed is not tried again on them)
        self._background: tuple | None = None  # (the update's future, its frames, its table's scale)
        self.took_s = float("nan")  # the CPU time the last update in the background took
        self.waiting = ""
        self.frame_shape_px: tuple[int, int] | None = None  # (Y, X), once the first frame is read
        self.calibration = None  # the grid calibration, read once with the first frame
        self.changed: SourceChanged | None = None  # why the source stopped being the file begun with
        self._threads: DetectionThreads | None = None

    # -- reading and localizing ----------------------------------------------------------------
    def _resolve(self) -> None:
        from .pipeline import calibrated_parameters

        given = self._given
        if given.calibration is not None and given.pixel_size_nm is None and self.source.pixel_size_nm is None:
            self.params, self.calibration = calibrated_parameters(given)  # the calibration's pixel size
        else:
            pixel = resolve_pixel_size(self.source.name, given.pixel_size_nm, self.source.pixel_size_nm)
            self.params, self.calibration = calibrated_parameters(dataclasses.replace(given, pixel_size_nm=pixel))
        self._localize_params = dataclasses.replace(self.params, frames=None)  # the frames are chosen as they arrive

    def _wanted(self) -> int | None:
        """How many more frames the source may give before ``frames``' last (None: no end)."""
        return None if self._last is None else max(0, self._last - self.n_seen)

    def poll(self, limit: int | None = None) -> int:
        """Read the frames completed since the last poll and localize them; returns how many
        were localized. ``limit`` caps the frames read (and localized) in this call."""
        wanted = self._wanted()
        cap = READ_CHUNK if limit is None else min(limit, READ_CHUNK)
        cap = cap if wanted is None else min(cap, wanted)
        if cap <= 0:
            return 0
        frames = self.source.poll(cap, max_bytes=READ_BYTES, reuse=True)  # (no pixels are kept)
        seen_at = self.clock()
        if not frames:
            return 0
        if self.on_frames is not None:
            self.on_frames(frames)
        start = self.n_seen
        self.n_seen += len(frames)
        skip = max(0, self._first - start)  # frames before --frames' first are read, never fitted
        frames = frames[skip:]
        if not frames:
            return 0
        start += skip
        if self.params is None:
            self._resolve()
        batch = _GlobalFrames(frames, start, self.params.channel)  # (a channel not in the frames: refused)
        if self.frame_shape_px is None:
            from .kinematics.regions import check_regions_in_image

            self.frame_shape_px = tuple(batch.shape[1:])
            check_regions_in_image(self.params, self.frame_shape_px)
            if self.calibration is not None:
                from .calibration.correction import check_frame_shape

                check_frame_shape(self.calibration, self.frame_shape_px)
        done = [0]

        def progress(count: int, total: int) -> None:
            done[0] = count

        before = self.n_frames
        try:
            if self._threads is None:  # kept from poll to poll, with their scratch maps
                self._threads = DetectionThreads()
            indices = range(start, start + len(frames))
            for table in iter_batches(batch, indices, self._localize_params, progress, self._threads):
                self._tables.append(table)
                self._fresh.append(table)
        finally:  # a Ctrl-C between batches keeps the batches fitted so far
            self.n_frames = start + done[0] - self._first
            self._readable.extend([seen_at] * (self.n_frames - before))
            self._pose.extend([np.nan] * (self.n_frames - before))
            self._analysed.extend([np.nan] * (self.n_frames - before))
            self._table = None
        return self.n_frames - before

    @property
    def localizations(self) -> pd.DataFrame:
        if self._table is None:
            raw = concat_localizations(self._tables, pool=False)  # the fits as fitted, joined once
            if self._tables:
                self._tables = [raw]
            self._table_scale = pooled_noise_scale(raw)
            self._table = pool_noise_scale(raw, self._table_scale)
        return self._table

    @property
    def frame_index(self) -> np.ndarray:
        """The frames localized so far."""
        return np.arange(self._first, self._first + self.n_frames)

    # -- the kinematics ----------------------------------------------------------------------
    def _analyze(self, source_sha256: str, frame_index: np.ndarray, table: pd.DataFrame | None = None) -> Result:
        """``analyze_localizations`` of ``table`` (the fits so far if None); reads nothing else that
        a poll changes, so that it runs in a thread of its own on a table taken before."""
        from .pipeline import analyze_localizations

        return analyze_localizations(
            self.localizations if table is None else table,
            self.params,
            frame_index,
            source=self.source.name,
            source_sha256=source_sha256,
            frame_shape_px=self.frame_shape_px,
            calibration=self.calibration,
        )

    @property
    def n_analysed(self) -> int:
        """Frames the last update analysed."""
        return self._result_frames

    @property
    def updating(self) -> bool:
        """Whether an update runs in the background (:meth:`start_update`)."""
        return self._background is not None

    def update(self) -> Result | None:
        """The provisional result on the frames localized so far (and the poses it holds known
        from now), or None while the kinematics cannot be computed yet (:attr:`waiting` says
        why). Costs one :func:`~napari_mems_kin.pipeline.analyze_localizations` of the table;
        an update running in the background is waited for first (its result taken)."""
        if self._background is not None:
            self.collect(wait=True)
        if self.params is None or not self.n_frames:
            self.waiting = "no frame yet"
            return None
        if self._result_frames == self.n_frames and self.result is not None:
            return self.result
        self._tried = self.n_frames
        table = self.localizations
        try:
            result = self._analyze("", self.frame_index, table)
        except InputError as error:  # too few frames for tracks, steps or rests yet
            self.waiting = str(error)
            return None
        self._adopt(result, self.n_frames, self._table_scale)
        return result

    def _adopt(self, result: Result, n_frames: int, scale: float, ends: pd.DataFrame | None = None) -> None:
        """``result``, an update of the first ``n_frames`` whose fits were pooled at ``scale``, is
        the newest; ``ends``: its tracks' ends (:func:`~napari_mems_kin.kinematics.provisional.track_ends`),
        made here if not given."""
        from .kinematics.provisional import track_ends

        self._known(n_frames, analysed=True)
        self.result, self._result_frames, self.waiting, self._updated = result, n_frames, "", result
        self._covered, self._scale = n_frames, scale
        self._ends = track_ends(result.localizations) if ends is None else ends
        if n_frames == self.n_frames:
            self._fresh = []  # (all the fits are in the table analysed)
        else:  # an update in the background: the fits that arrived while it ran stay
            raw = concat_localizations(self._fresh, pool=False)
            self._fresh = [raw[raw["frame"].to_numpy() >= self._first + n_frames]]

    def start_update(self) -> bool:
        """Begin an update of the frames localized so far in a thread of its own, while the polls
        and the extensions of the poses go on; :meth:`collect` takes its result. False if one runs
        already, or nothing is new since the last begun (one that failed is tried again on more
        frames only). The update holds the GIL for much of its pandas work, but a poll's reading,
        detection and fits mostly do not need it. The thread is a daemon: a second Ctrl-C ends
        the program without waiting for it."""
        if self._background is not None or self.params is None or self.n_frames <= self._tried:
            return False
        table, frame_index = self.localizations, self.frame_index  # taken now: the polls go on
        self._tried = self.n_frames
        future: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            from .kinematics.provisional import track_ends

            started = time.thread_time()  # its CPU: the share it takes of the cores is what the schedule bounds
            try:
                result = self._analyze("", frame_index, table)
                ends = track_ends(result.localizations)  # (here, not on the thread that follows)
            except BaseException as error:  # given to collect, in the thread that follows
                future.set_exception(error)
            else:
                future.set_result((result, ends, time.thread_time() - started))

        self._background = (future, self.n_frames, self._table_scale)
        threading.Thread(target=run, name="live-update", daemon=True).start()
        return True

    def collect(self, wait: bool = False) -> tuple[bool, Result | None]:
        """The update begun by :meth:`start_update`, once it has ended (``wait``: waits for it):
        ``(True, result)``, the result with the frames localized since it began extended
        (:meth:`extend`), or None while the kinematics cannot be computed yet (:attr:`waiting`
        says why); ``(False, None)`` while it runs, or when none was begun. :attr:`took_s` is
        the CPU time it took (its thread's; beside the polls, its wall time is longer)."""
        if self._background is None:
            return False, None
        future, n_frames, scale = self._background
        if not wait and not future.done():
            return False, None
        self._background = None
        try:
            result, ends, self.took_s = future.result()
        except InputError as error:  # too few frames for tracks, steps or rests yet
            self.waiting, self.took_s = str(error), float("nan")  # (the schedule takes its wall time)
            return True, None
        self._adopt(result, n_frames, scale, ends)
        if self.n_frames > n_frames:
            self.extend(force=True)
        return True, self.result

    def advance(self, schedule: UpdateSchedule, now: float | None = None) -> tuple[str, Result | None]:
        """What follows a poll, in :meth:`follow` and the GUI: take the update that has ended in
        the background, begin the next one when ``schedule`` says it is due, and extend the poses
        in between. Returns ``("update", result)`` when an update has ended (its result as
        :meth:`collect` gives it), ``("poses", result)`` when the poses were extended, else
        ``("", None)``."""
        ended, result = self.collect()
        if ended:
            schedule.end(self.took_s)
        now = self.clock() if now is None else now
        if not self.updating and self.n_frames > self._tried and schedule.due(now):
            schedule.begin()
            self.start_update()
        elif not ended and self.n_frames > self._covered:
            extended = self.extend()
            if extended is not None:
                return "poses", extended
        return ("update", result) if ended else ("", None)

    def wait_s(self, schedule: UpdateSchedule, poll_s: float) -> float:
        """How long a poll with nothing new may sleep: ``poll_s``, less if an update falls due."""
        if self.updating or self.n_frames <= self._tried:
            return poll_s
        return schedule.sleep_s(poll_s)

    def _sleep(self, sleep: Callable[[float], None], seconds: float) -> None:
        """``sleep(seconds)``; with ``time.sleep`` while an update runs, woken when it ends."""
        if self._background is not None and sleep is time.sleep:
            concurrent.futures.wait([self._background[0]], timeout=seconds)
        else:
            sleep(seconds)

    def extend(self, force: bool = False) -> Result | None:
        """The last update's result with the poses of the frames localized since appended,
        provisional (:func:`~napari_mems_kin.kinematics.provisional.provisional_poses`); its steps,
        uncertainties, summary and other tables (stability mode's stage, the bodies' poses) are
        the update's. None before the first update, when nothing is new, within
        :data:`PROVISIONAL_INTERVAL_S` of the last extension (unless ``force``), or where the
        new frames cannot be registered (the next update will say why)."""
        from .kinematics.provisional import provisional_poses
        from .pipeline import prepare_localizations

        updated, now = self._updated, self.clock()
        if updated is None or self.n_frames <= self._covered:
            return None
        if not force and now - self._extended_at < PROVISIONAL_INTERVAL_S:
            return None
        self._extended_at = now
        raw = concat_localizations(self._fresh, pool=False)
        self._fresh = [raw]
        params = self.params
        fits = prepare_localizations(pool_noise_scale(raw, self._scale), params, self.calibration, None, [])
        first = self._first + self._result_frames
        new_frames = np.arange(first, self._first + self.n_frames)
        poses = provisional_poses(
            updated.localizations,
            updated.poses,
            fits,
            new_frames,
            params.max_link_distance_nm,
            updated.summary.get("reference_correction", "translation"),
            params.weighting,
            params.registration,
            role="stage" if updated.stage is not None else "device",
            ends=self._ends,
        )
        if poses is None:
            return None
        summary = {**updated.summary, "messages": list(updated.summary.get("messages", []))}
        result = dataclasses.replace(
            updated,
            poses=pd.concat([updated.poses, poses], ignore_index=True),
            summary=summary,
            messages=list(updated.messages),
        )
        result.note(
            f"the poses of frames {first} to {new_frames[-1]} are provisional: registered against the last "
            f"update's tracks; its steps and uncertainties are of frames {self._first} to {first - 1}"
        )
        self._known(self.n_frames)
        self.result, self._covered = result, self.n_frames
        return result

    def _known(self, n_frames: int, analysed: bool = False) -> None:
        now = self.clock()
        for i in range(self.n_posed, n_frames):
            self._pose[i] = now
        self.n_posed = max(self.n_posed, n_frames)
        if analysed:
            for i in range(self._result_frames, n_frames):
                self._analysed[i] = now

    def finish(self) -> Result:
        """The final result: ``analyze`` of the stack made of the frames read (its input SHA-256
        the file's, for a TIFF, as ``analyze`` records it).

        Raises
        ------
        InputError
            If no frame arrived, or the frames do not make a measurement (as ``analyze`` would).
        """
        if self._threads is not None:
            self._threads.close()
            self._threads = None
        if self._background is not None:  # let it end: the final analysis is not to share the CPU with it
            concurrent.futures.wait([self._background[0]])
            self._background = None
        if self.params is None or not self.n_frames:
            raise InputError(f"{self.source.name}: no frame arrived; check the acquisition is writing there")
        if self.changed is None:
            result = self._analyze(self.source.sha256(), self.frame_index)
        else:  # the file is another now: the input is the pixels read before, and their hash
            result = self._analyze(self.source.pixels_sha256(), self.frame_index)
            result.note(
                f"partial: {self.changed}; the {self.n_frames} frames read before are analysed, and the "
                "input SHA-256 is of their pixels, not of the file"
            )
        for note in self.source.notes():
            result.note(note)
        if self._last is not None and self._first + self.n_frames < self._last:
            result.note(
                f"{{frames}} {self._first}:{self._last} asked for frames up to {self._last - 1}; "
                f"frames {self._first} to {self._first + self.n_frames - 1} were analysed"
            )
        self._known(self.n_frames, analysed=True)
        self.result, self._result_frames, self._covered = result, self.n_frames, self.n_frames
        return result

    # -- following -----------------------------------------------------------------------------
    def follow(
        self,
        poll_s: float = 0.2,
        idle_timeout_s: float = 10.0,
        max_frames: int | None = None,
        update_interval_s: float = 1.0,
        on_update: Callable[[LiveAnalysis, Result | None], None] | None = None,
        stop: Callable[[], bool] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        on_poses: Callable[[LiveAnalysis, Result], None] | None = None,
    ) -> str:
        """Poll the source until it is idle, ``max_frames`` are localized, ``stop()`` is true or
        Ctrl-C; while frames arrive, update the kinematics so that results come at most
        ``update_interval_s`` apart, or further where the updates would otherwise take more than
        a quarter of the time (:class:`UpdateSchedule`; each in the background,
        :meth:`start_update`; ``on_update(self, result)`` once it has ended), and extend the
        poses in between (:meth:`extend`; ``on_poses(self, result)`` after each).
        Returns why it stopped: ``"idle"``, ``"max_frames"``, ``"stopped"``,
        ``"interrupted"`` (Ctrl-C; the frames localized so far are kept), ``"complete"``
        (``frames``' last frame reached) or ``"changed"`` (the file was replaced, cut short or
        rewritten: :attr:`changed` says how; the frames read before are kept, none of the new
        file's). Call :meth:`finish` next."""
        last_new = self.clock()
        schedule = UpdateSchedule(update_interval_s, self.clock)
        try:
            while True:
                limit = None if max_frames is None else max_frames - self.n_seen
                seen = self.n_seen
                if limit is None or limit > 0:
                    self.poll(limit)
                got = self.n_seen - seen  # frames read (also those before --frames' first, not fitted)
                now = self.clock()
                if got:
                    last_new = now
                made, result = self.advance(schedule, now)
                if made == "update" and on_update is not None:
                    on_update(self, result)
                elif made == "poses" and on_poses is not None:
                    on_poses(self, result)
                if max_frames is not None and self.n_seen >= max_frames:
                    return "max_frames"
                if self._wanted() == 0:
                    return "complete"
                if stop is not None and stop():
                    return "stopped"
                if got:
                    continue  # more may be waiting: read on before sleeping
                if now - last_new >= idle_timeout_s:
                    return "idle"
                self._sleep(sleep, self.wait_s(schedule, poll_s))
        except SourceChanged as error:
            self.changed = error
            return "changed"
        except KeyboardInterrupt:
            return "interrupted"
        except SystemError:  # numba's wrapping of a Ctrl-C inside a kernel
            if not interrupt.received():
                raise
            return "interrupted"

    # -- timing --------------------------------------------------------------------------------
    @property
    def timing(self) -> pd.DataFrame:
        """Per frame localized: ``frame``, when it was seen complete, when its pose was known
        (provisional or not) and when an update analysed it (``clock`` seconds), and the latency
        from seen to pose known."""
        readable = np.asarray(self._readable, float)
        pose = np.asarray(self._pose, float)
        return pd.DataFrame(
            {
                "frame": self.frame_index,
                "readable_s": readable,
                "pose_s": pose,
                "analysed_s": np.asarray(self._analysed, float),
                "latency_s": pose - readable,
            }
        )

    def latency_s(self) -> dict:
        """Latency from a frame seen complete to its pose known: ``n``, ``median``, ``max`` (s)."""
        latency = self.timing["latency_s"].dropna().to_numpy()
        if not len(latency):
            return {"n": 0, "median": float("nan"), "max": float("nan")}
        return {"n": int(len(latency)), "median": float(np.median(latency)), "max": float(np.max(latency))}


def status_line(live: LiveAnalysis, result: Result | None) -> str:
    """One line on a provisional result: frames, steps, the mean step and its standard
    uncertainty, and the rest-pair uncertainty pooled so far."""
    head = f"{live.n_frames} frames"
    if result is None:
        return f"{head}: waiting ({live.waiting})" if live.waiting else head
    s = result.summary

    def num(key: str, fmt: str = ".2f") -> str:
        value = s.get(key)
        return "-" if value is None or not np.isfinite(value) else format(value, fmt)

    if result.stage is not None:
        return (
            f"{head}, stability, {s.get('n_stage_particles', 0)} stage particles: drift "
            f"{num('stage_drift_nm_per_frame', '.3f')} ± {num('stage_drift_se_nm_per_frame', '.3f')} nm/frame, "
            f"jitter {num('stage_jitter_nm')} nm (precision {num('stage_precision_nm')} nm)"
        )

    return (
        f"{head}, {s['n_steps']} steps: mean {num('step_mean_nm')} ± {num('step_mean_se_nm')} nm; "
        f"{s['n_rests']} rests: sigma_x {num('sigma_x_nm')} nm, sigma_y {num('sigma_y_nm')} nm"
    )
