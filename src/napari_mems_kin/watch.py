"""Live mode: follow an acquisition while it is written, and analyse it as frames arrive.

Two sources of frames, each polled for the frames that are complete so far:

- :class:`GrowingTiff`, a TIFF to which pages are appended (Micro-Manager and most acquisition
  software write this way). Each poll re-opens the file and walks the chain of page headers
  (IFDs) from the first page not yet taken. A page is taken only when it is complete: its IFD,
  every tag value stored outside it and every strip or tile of its pixels lie inside the file
  as it is at this poll, no byte count is still 0 and no offset still 0 (a writer that fills
  them in afterwards), and its pointer to the next IFD is 0 or points inside the file. A page
  that fails any of these, or that tifffile cannot parse yet, is tried again at the next poll;
  a half-written page is never read.
- :class:`TiffFolder`, a folder receiving one TIFF per frame, taken in natural name order
  (``frame_2`` before ``frame_10``). A file is taken once its size and modification time are
  unchanged since the previous poll and its one page passes the same completeness check.
  Hidden files (``.name``) and names not ending in ``.tif``/``.tiff`` are ignored, so a writer
  that writes ``.frame_7.tif.part`` and renames it is followed at once.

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
  whose rests move least over all rests, and the rest-pair uncertainty pools all rests. Their
  cost is small next to localization (``benchmarks/bench_watch.py``: see the README), and it is
  what makes the final result exactly ``analyze``'s.

:meth:`LiveAnalysis.finish` is the final result: ``analyze`` of the finished stack, table for
table. Each frame's wall time when it was first seen complete and when its pose was first
known (the update that followed) give the latency (:meth:`LiveAnalysis.latency_s`).

No Qt here: the command line's ``watch`` and the GUI call the same object from one thread.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile

from . import interrupt
from .errors import InputError
from .io.stacks import _pixel_size_of, _tifffile_log, resolve_pixel_size
from .localization.localizer import EXTRA_COLUMNS, LOCALIZATION_COLUMNS, as_frames, iter_batches
from .config.parameters import LOCALIZE_GROUPS, Parameters
from .results.result import Result, file_sha256

__all__ = ["GrowingTiff", "LiveAnalysis", "TiffFolder", "UpdateSchedule", "frame_source", "status_line"]

#: What tifffile (or the struct module under it) raises on a file cut short while it is parsed.
_PARSE_ERRORS = (tifffile.TiffFileError, struct.error, ValueError, OSError, IndexError, KeyError, TypeError,
                 EOFError)

#: Frames read from a source in one go (the rest wait for the next call), to bound memory.
READ_CHUNK = 64

_TIFF_MAGIC = (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+")


def _read_at(fh, offset: int, size: int) -> bytes:
    fh.seek(offset)
    return fh.read(size)


def _page_complete(tif: tifffile.TiffFile, offset: int, size: int) -> tuple[tifffile.TiffPage, int, int] | None:
    """The page whose IFD is at ``offset``, the offset of the next IFD (0 for none) and where
    that pointer is stored, if the page is complete in a file of ``size`` bytes; None while any
    part of it is still missing."""
    tiff = tif.tiff
    fh = tif.filehandle
    if offset <= 0 or offset + tiff.tagnosize > size:
        return None
    (tagno,) = struct.unpack(tiff.tagnoformat, _read_at(fh, offset, tiff.tagnosize))
    end = offset + tiff.tagnosize + tagno * tiff.tagsize + tiff.offsetsize  # the IFD ends with its next pointer
    if tagno == 0 or tagno > 4096 or end > size:
        return None
    (next_offset,) = struct.unpack(tiff.offsetformat, _read_at(fh, end - tiff.offsetsize, tiff.offsetsize))
    if next_offset != 0 and next_offset >= size:
        return None  # the writer is still writing the next IFD, or has not patched this one
    fh.seek(offset)
    with _tifffile_log() as log:
        page = tifffile.TiffPage(tif, index=0)
    if log.messages:  # a tag tifffile could not read: written later, or damaged
        return None
    for tag in page.tags.values():
        if tag.valueoffset + tag.valuebytecount > size:
            return None
    strips = list(zip(page.dataoffsets, page.databytecounts))
    if not strips or any(count <= 0 or start <= 0 or start + count > size for start, count in strips):
        return None
    return page, int(next_offset), end - tiff.offsetsize


def _page_frame(page: tifffile.TiffPage, name: str) -> np.ndarray:
    """A page's pixels as ``(Y, X)`` or ``(Y, X, S)``."""
    frame = page.asarray()
    axes = page.axes
    if frame.ndim == 3 and axes.startswith("S"):  # planar RGB
        frame = np.moveaxis(frame, 0, -1)
    if frame.ndim == 2 or (frame.ndim == 3 and frame.shape[-1] in (3, 4)):
        return frame
    raise InputError(f"{name}: a page of {'×'.join(map(str, page.shape))} ({axes}); expected frames Y×X, grey or "
                     "RGB (Y×X×3)")


def _refuse_channels(tif: tifffile.TiffFile, name: str) -> None:
    """Refuse a file whose first page's metadata declares more than one channel."""
    channels = 1
    if tif.is_imagej:
        channels = int((tif.imagej_metadata or {}).get("channels", 1) or 1)
    elif tif.is_ome and tif.ome_metadata:
        try:
            root = ET.fromstring(tif.ome_metadata)
        except ET.ParseError:
            root = None
        for element in root.iter() if root is not None else ():
            if element.tag.endswith("Pixels"):
                channels = max(channels, int(element.attrib.get("SizeC", 1)))
    if channels > 1:
        raise InputError(f"{name}: its metadata declares {channels} channels interleaved in its pages; expected one "
                         "channel (save each channel as its own stack)")


class _Frames:
    """What the sources have in common: frames of one shape and type, and their pixel size."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.name = str(path)
        self.pixel_size_nm: float | None = None
        self.n_taken = 0
        self._shape: tuple[int, ...] | None = None
        self._dtype: np.dtype | None = None
        self._digest = hashlib.sha256()  # the pixels' SHA-256, as results.stack_sha256 makes it

    def _accept(self, frame: np.ndarray, where: str) -> np.ndarray:
        if self._shape is None:
            self._shape, self._dtype = tuple(frame.shape), frame.dtype
        elif tuple(frame.shape) != self._shape or frame.dtype != self._dtype:
            raise InputError(f"{where}: a frame of {'×'.join(map(str, frame.shape))} {frame.dtype} after frames of "
                             f"{'×'.join(map(str, self._shape))} {self._dtype}; expected frames of one shape and type")
        self._digest.update(np.ascontiguousarray(frame).tobytes())
        self.n_taken += 1
        return frame

    def pixels_sha256(self) -> str:
        """SHA-256 of the pixels taken so far (``results.stack_sha256`` of their stack)."""
        return self._digest.hexdigest()

    def sha256(self) -> str:
        """The input's SHA-256 for the summary, as ``analyze`` records it."""
        return self.pixels_sha256()

    def notes(self) -> list[str]:
        """What the source noted (files it could not read), for the result's messages."""
        return []


class GrowingTiff(_Frames):
    """A TIFF being written page after page; :meth:`poll` returns the pages completed since."""

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__(Path(path))
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file; give a TIFF being written or a folder receiving TIFFs")
        self._next_ifd: int | None = None  # where the first page not yet taken starts (0: not known yet)
        self._pointer = 0  # where the last page taken stores the offset of the next one

    def poll(self, limit: int | None = None) -> list[np.ndarray]:
        """The frames completed since the last poll (at most ``limit``), in page order."""
        frames: list[np.ndarray] = []
        try:
            with open(self.path, "rb") as handle:
                head = handle.read(4)
        except FileNotFoundError:
            raise InputError(f"{self.path}: the file was removed while it was followed") from None
        if len(head) < 4:
            return frames
        if head not in _TIFF_MAGIC:
            raise InputError(f"{self.path}: not a TIFF (it starts with {head!r}); give a TIFF being written")
        try:
            with _tifffile_log(), tifffile.TiffFile(self.path) as tif:
                size = tif.filehandle.size
                if self._next_ifd == 0 and self._pointer:  # the last page had no next one: has it now?
                    tiff = tif.tiff
                    (pointer,) = struct.unpack(tiff.offsetformat, _read_at(tif.filehandle, self._pointer,
                                                                           tiff.offsetsize))
                    self._next_ifd = int(pointer) if pointer < size else 0
                if self._next_ifd is None:  # the metadata is read once the first page is complete
                    first = int(tif.pages.first.offset)
                    if _page_complete(tif, first, size) is None:
                        return frames
                    _refuse_channels(tif, self.name)
                    self.pixel_size_nm = _pixel_size_of(tif)
                    self._next_ifd = first
                while self._next_ifd and (limit is None or len(frames) < limit):
                    complete = _page_complete(tif, self._next_ifd, size)
                    if complete is None:
                        break
                    page, next_offset, pointer = complete
                    frames.append(self._accept(_page_frame(page, self.name), f"{self.name}, page {self.n_taken}"))
                    self._next_ifd, self._pointer = next_offset, pointer
        except InputError:
            raise
        except _PARSE_ERRORS:  # the tail is still being written: the next poll tries again
            pass
        return frames

    def sha256(self) -> str:
        """The file's SHA-256, as ``analyze`` records it (of the file as it is now)."""
        return file_sha256(self.path)


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


class TiffFolder(_Frames):
    """A folder receiving one TIFF per frame; :meth:`poll` returns the files completed since."""

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__(Path(path))
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such folder; give a TIFF being written or a folder receiving TIFFs")
        self._taken: list[str] = []
        self._seen: dict[str, tuple[int, int]] = {}  # name -> (size, mtime) at the previous poll
        self._failed: dict[str, str] = {}  # name -> why tifffile could not read it (yet)

    def _names(self) -> list[str]:
        names = [entry.name for entry in os.scandir(self.path)
                 if not entry.name.startswith((".", "~")) and entry.name.lower().endswith((".tif", ".tiff"))
                 and entry.is_file()]
        return sorted(names, key=_natural_key)

    def poll(self, limit: int | None = None) -> list[np.ndarray]:
        """The frames whose files were completed since the last poll (at most ``limit``)."""
        frames: list[np.ndarray] = []
        names = self._names()
        taken = set(self._taken)
        if self._taken:
            last = _natural_key(self._taken[-1])
            late = [n for n in names if n not in taken and _natural_key(n) < last]
            if late:
                raise InputError(f"{self.path / late[0]} arrived after {self._taken[-1]}, which sorts after it; expected "
                                 "files named in acquisition order (e.g. frame_0001.tif, frame_0002.tif ...)")
        blocked = False  # frames are taken in order: once one must wait, the later ones wait too
        for name in (n for n in names if n not in taken):
            path = self.path / name
            try:
                stat = path.stat()
            except FileNotFoundError:
                blocked = True
                continue
            state = (stat.st_size, stat.st_mtime_ns)
            if self._seen.get(name) != state:  # still changing (or first seen): look again next poll
                self._seen[name] = state  # every waiting file's size is noted, so each needs one more look only
                blocked = True
                continue
            if blocked or (limit is not None and len(frames) >= limit):
                continue
            frame = self._read(path, stat.st_size)
            if frame is None:
                blocked = True
                continue
            frames.append(self._accept(frame, str(path)))
            self._taken.append(name)
            self._seen.pop(name, None)
            self._failed.pop(name, None)
        return frames

    def _read(self, path: Path, size: int) -> np.ndarray | None:
        try:
            with _tifffile_log(), tifffile.TiffFile(path) as tif:
                size = min(size, tif.filehandle.size)
                first = tif.pages.first
                if not self.n_taken:
                    _refuse_channels(tif, str(path))
                complete = _page_complete(tif, int(first.offset), size)
                if complete is None:
                    self._failed[path.name] = "incomplete"
                    return None
                page, next_offset, _ = complete
                if next_offset:
                    raise InputError(f"{path}: more than one page; expected one TIFF per frame in a watched folder "
                                     "(watch a stack's file itself)")
                frame = _page_frame(page, str(path))
                if not self.n_taken:
                    self.pixel_size_nm = _pixel_size_of(tif)
                return frame
        except InputError:
            raise
        except _PARSE_ERRORS as error:
            self._failed[path.name] = re.sub(r"\s+", " ", str(error)).strip() or type(error).__name__
            return None

    def notes(self) -> list[str]:
        taken = set(self._taken)
        waiting = [n for n in self._names() if n not in taken]
        if not waiting:
            return []
        reason = self._failed.get(waiting[0], "not complete, or still changing, at the last look")
        return [f"{len(waiting)} file(s) in {self.path} were not analysed, from {waiting[0]} ({reason})"]


def frame_source(path: str | os.PathLike) -> GrowingTiff | TiffFolder:
    """The source for ``path``: a folder of one TIFF per frame, or a TIFF being written.

    Raises
    ------
    InputError
        If ``path`` does not exist.
    """
    path = Path(path)
    if path.is_dir():
        return TiffFolder(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder; give a TIFF being written or a folder receiving TIFFs")
    return GrowingTiff(path)


class _GlobalFrames:
    """Frames ``start ...`` of a batch, indexed by their frame number (for ``iter_batches``)."""

    def __init__(self, frames: np.ndarray, start: int) -> None:
        self._frames, self._start, self.dtype = frames, start, frames.dtype

    def __getitem__(self, index: int) -> np.ndarray:
        return self._frames[index - self._start]


class UpdateSchedule:
    """When the next kinematics update is due, so that updates come at most ``interval_s`` apart.

    An update is due ``interval_s`` after the previous one ended, less the time the previous one
    took and a tenth of the interval for the poll in between: the next result is then known within
    ``interval_s`` of the last (while updates take the same time, give or take that tenth).
    :meth:`sleep_s` caps a poll's sleep at the time left until the next update is due.

    Parameters
    ----------
    interval_s : float
        The longest wanted time between two results known, s.
    clock : callable, optional
        Seconds (``time.monotonic`` by default).
    """

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.interval_s = float(interval_s)
        self.clock = clock
        self._ended = -np.inf
        self._took = 0.0

    @property
    def next_due(self) -> float:
        """The clock time the next update is due at."""
        return self._ended + self.interval_s - self._took - 0.1 * self.interval_s

    def due(self, now: float | None = None) -> bool:
        """Whether an update is due now."""
        return (self.clock() if now is None else now) >= self.next_due

    def run(self, update: Callable[[], object]) -> object:
        """Call ``update()``, timing it; returns what it returns."""
        started = self.clock()
        out = update()
        self._ended = self.clock()
        self._took = self._ended - started
        return out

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
        they are localized: how a viewer shows the stack growing without reading it twice.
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
        The latest provisional result (:meth:`update`), None before the first.
    waiting : str
        Why the last :meth:`update` has no result yet (too few frames, no rest ...), else "".
    """

    def __init__(self, source, pixel_size_nm: float | None = None, clock: Callable[[], float] = time.monotonic,
                 on_frames: Callable[[list], None] | None = None, **options) -> None:
        self.source = source if isinstance(source, _Frames) else frame_source(source)
        self.on_frames = on_frames
        self._given_pixel_nm = pixel_size_nm
        self._options = dict(options)
        Parameters.from_mapping({**options, "pixel_size_nm": pixel_size_nm})  # bad values refused now
        frames = options.get("frames")
        if frames is not None and (frames[0] < 0 or (frames[1] is not None and frames[1] < 0)):
            raise InputError(f"--frames {frames[0]}:{frames[1]}: a frame counted from the end is not known while "
                             "the stack is written; give FIRST:LAST counted from the first frame")
        self._first = 0 if frames is None else int(frames[0])
        self._last = None if frames is None else frames[1]
        self.clock = clock
        self.params: Parameters | None = None
        self._settings: Parameters | None = None
        self._tables: list[pd.DataFrame] = []
        self._table: pd.DataFrame | None = None
        self.n_seen = 0  # frames the source gave, all of them (also before --frames' first)
        self.n_frames = 0  # frames localized
        self._readable: list[float] = []  # per frame localized: when it was seen complete
        self._pose: list[float] = []  # per frame: when a result first held its pose
        self.result: Result | None = None
        self._result_frames = 0
        self.waiting = ""

    # -- reading and localizing ----------------------------------------------------------------
    def _resolve(self) -> None:
        pixel = resolve_pixel_size(self.source.name, self._given_pixel_nm, self.source.pixel_size_nm)
        self.params = Parameters.from_mapping({**self._options, "pixel_size_nm": pixel})
        self._settings = Parameters.from_mapping(
            {k: v for k, v in self.params.to_dict(LOCALIZE_GROUPS).items() if k != "frames"}, LOCALIZE_GROUPS)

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
        frames = self.source.poll(cap)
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
        if self.params is None:
            self._resolve()
            from .pipeline import check_regions_in_image

            check_regions_in_image(self.params, tuple(as_frames(np.stack(frames[:1]), self.params.channel).shape[1:]))
        start += skip
        batch = as_frames(np.stack(frames), self.params.channel)
        done = [0]

        def progress(count: int, total: int) -> None:
            done[0] = count

        before = self.n_frames
        try:
            for table in iter_batches(_GlobalFrames(batch, start), range(start, start + len(frames)), self._settings,
                                      progress):
                self._tables.append(table)
        finally:  # a Ctrl-C between batches keeps the batches fitted so far
            self.n_frames = start + done[0] - self._first
            self._readable.extend([seen_at] * (self.n_frames - before))
            self._pose.extend([np.nan] * (self.n_frames - before))
            self._table = None
        return self.n_frames - before

    @property
    def localizations(self) -> pd.DataFrame:
        if self._table is None:
            columns = LOCALIZATION_COLUMNS + EXTRA_COLUMNS
            if self._tables:
                self._table = pd.concat(self._tables, ignore_index=True)[columns]
                self._tables = [self._table]
            else:
                self._table = pd.DataFrame({name: pd.Series(dtype=float) for name in columns})
                self._table["status"] = self._table["status"].astype(object)
        return self._table

    @property
    def frame_index(self) -> np.ndarray:
        """The frames localized so far."""
        return np.arange(self._first, self._first + self.n_frames)

    # -- the kinematics ----------------------------------------------------------------------
    def _analyze(self, source_sha256: str, frame_index: np.ndarray) -> Result:
        from .pipeline import analyze_localizations

        options = {k: v for k, v in self.params.to_dict().items() if k != "pixel_size_nm"}
        return analyze_localizations(self.localizations, self.params.pixel_size_nm, frame_index,
                                     source=self.source.name, source_sha256=source_sha256, **options)

    def update(self) -> Result | None:
        """The provisional result on the frames localized so far (and the poses it holds known
        from now), or None while the kinematics cannot be computed yet (:attr:`waiting` says
        why). Costs one :func:`~napari_mems_kin.pipeline.analyze_localizations` of the table."""
        if self.params is None or not self.n_frames:
            self.waiting = "no frame yet"
            return None
        if self._result_frames == self.n_frames and self.result is not None:
            return self.result
        try:
            result = self._analyze("", self.frame_index)
        except InputError as error:  # too few frames for tracks, steps or rests yet
            self.waiting = str(error)
            return None
        self._known(self.n_frames)
        self.result, self._result_frames, self.waiting = result, self.n_frames, ""
        return result

    def _known(self, n_frames: int) -> None:
        now = self.clock()
        for i in range(n_frames):
            if np.isnan(self._pose[i]):
                self._pose[i] = now

    def finish(self) -> Result:
        """The final result: ``analyze`` of the stack made of the frames read (its input SHA-256
        the file's, for a TIFF, as ``analyze`` records it).

        Raises
        ------
        InputError
            If no frame arrived, or the frames do not make a measurement (as ``analyze`` would).
        """
        if self.params is None or not self.n_frames:
            raise InputError(f"{self.source.name}: no frame arrived; check the acquisition is writing there")
        result = self._analyze(self.source.sha256(), self.frame_index)
        result.messages.extend(self.source.notes())
        if self._last is not None and self._first + self.n_frames < self._last:
            result.messages.append(f"--frames {self._first}:{self._last} asked for frames up to {self._last - 1}; "
                                   f"frames {self._first} to {self._first + self.n_frames - 1} were analysed")
        self._known(self.n_frames)
        self.result, self._result_frames = result, self.n_frames
        return result

    # -- following -----------------------------------------------------------------------------
    def follow(self, poll_s: float = 0.2, idle_timeout_s: float = 10.0, max_frames: int | None = None,
               update_interval_s: float = 1.0, on_update: Callable[[LiveAnalysis, Result | None], None] | None = None,
               stop: Callable[[], bool] | None = None, sleep: Callable[[float], None] = time.sleep) -> str:
        """Poll the source until it is idle, ``max_frames`` are localized, ``stop()`` is true or
        Ctrl-C; while frames arrive, update the kinematics so that results come at most
        ``update_interval_s`` apart (:class:`UpdateSchedule`; ``on_update(self, result)`` after each). Returns why it stopped: ``"idle"``,
        ``"max_frames"``, ``"stopped"``, ``"interrupted"`` (Ctrl-C; the frames localized so far
        are kept) or ``"complete"`` (``frames``' last frame reached). Call :meth:`finish` next."""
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
                pending = self.n_frames > self._result_frames
                if pending and schedule.due(now):
                    result = schedule.run(self.update)
                    if on_update is not None:
                        on_update(self, result)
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
                sleep(schedule.sleep_s(poll_s) if self.n_frames > self._result_frames else poll_s)
        except KeyboardInterrupt:
            return "interrupted"
        except SystemError:  # numba's wrapping of a Ctrl-C inside a kernel
            if not interrupt.received():
                raise
            return "interrupted"

    # -- timing --------------------------------------------------------------------------------
    @property
    def timing(self) -> pd.DataFrame:
        """Per frame localized: ``frame``, when it was seen complete and when its pose was known
        (``clock`` seconds), and the latency between the two."""
        readable = np.asarray(self._readable, float)
        pose = np.asarray(self._pose, float)
        return pd.DataFrame({"frame": self.frame_index, "readable_s": readable, "pose_s": pose,
                             "latency_s": pose - readable})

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
        return (f"{head}, stability, {s.get('n_stage_particles', 0)} stage particles: drift "
                f"{num('stage_drift_nm_per_frame', '.3f')} ± {num('stage_drift_se_nm_per_frame', '.3f')} nm/frame, "
                f"jitter {num('stage_jitter_nm')} nm (precision {num('stage_precision_nm')} nm)")

    return (f"{head}, {s['n_steps']} steps: mean {num('step_mean_nm')} ± {num('step_mean_se_nm')} nm; "
            f"{s['n_rests']} rests: sigma_x {num('sigma_x_nm')} nm, sigma_y {num('sigma_y_nm')} nm")
