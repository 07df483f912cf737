"""Frames read as an acquisition writes them: a TIFF that grows page by page, or a folder that
receives one TIFF per frame.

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

Both give the pixels' SHA-256 and the pixel size of the first frame's metadata; the live
analysis of what they give is :class:`napari_mems_kin.watch.LiveAnalysis`.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import sys
import threading
import xml.etree.ElementTree as ET
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_for
from pathlib import Path

import numpy as np
import tifffile

from ..errors import InputError
from .files import file_sha256
from .ome import pixel_size_of_tiff, tifffile_log
from .stacks import refuse_frame_memory

__all__ = ["FrameSource", "GrowingTiff", "SourceChanged", "TiffFolder", "frame_source"]

#: bytes of the first page's pixels kept to tell the file followed from one rewritten in its place
_IDENTITY_PIXEL_BYTES = 4096


class SourceChanged(InputError):
    """The file followed is no longer the one whose frames were read: replaced by another file,
    cut short, or rewritten in place. The frames read before are of the old file."""


#: What tifffile (or the struct module under it) raises on a file cut short while it is parsed.
_PARSE_ERRORS = (tifffile.TiffFileError, struct.error, ValueError, OSError, IndexError, KeyError, TypeError, EOFError)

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
    with tifffile_log() as log:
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


def _page_frame(page: tifffile.TiffPage, name: str, out: np.ndarray | None = None) -> np.ndarray:
    """A page's pixels as ``(Y, X)`` or ``(Y, X, S)``; read into ``out`` (of the page's shape and
    type) where given."""
    frame = page.asarray() if out is None else page.asarray(out=out)
    axes = page.axes
    if frame.ndim == 3 and axes.startswith("S"):  # planar RGB
        frame = np.moveaxis(frame, 0, -1)
    if frame.ndim == 2 or (frame.ndim == 3 and frame.shape[-1] in (3, 4)):
        return frame
    raise InputError(
        f"{name}: a page of {'×'.join(map(str, page.shape))} ({axes}); expected frames Y×X, grey or RGB (Y×X×3)"
    )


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
        raise InputError(
            f"{name}: its metadata declares {channels} channels interleaved in its pages; expected one "
            "channel (save each channel as its own stack)"
        )


#: the thread that hashes the frames taken, in the order taken (hashlib releases the GIL): a
#: 2048² page's SHA-256 costs ~5 ms, which the poll that read it need not wait for. On Linux it runs
#: at a low priority (nice 10, :data:`HASHING_NICE`): the hash is needed only at the end, so it takes
#: the CPU the detection leaves (during the kinematics' updates, the reads, the sleeps), and against
#: a detection thread it gets ~10 % of a core. Not the lowest (19, ~1.5 %): a poll waits for the
#: hashes of the arrays it reads into, and programs beside it that fill every core must not starve it
_HASHING: ThreadPoolExecutor | None = None
_HASHING_LOCK = threading.Lock()
#: bytes of frames a source reads into again and again with ``poll(reuse=True)``: a frame's array
#: is read into again once the frame is hashed, so the hashing may lag the reading by this much
#: (16 frames of 2048² uint16, two polls of ``watch``); a poll takes no more frames than fit. (512
#: MB made the first second slower: fresh memory costs this VM's kernel ~20 ms a 2048² frame.)
REUSE_BYTES = 128 * 2**20
#: ... and at most this many arrays (small frames gain nothing from reuse; each array is held with
#: its frame's hash future)
REUSE_ARRAYS = 128


#: the frame-hashing thread's niceness on Linux (a thread's own there)
HASHING_NICE = 10


def _background_priority() -> None:
    """Lower the calling thread's priority to :data:`HASHING_NICE`, where the system allows it per
    thread (Linux)."""
    if sys.platform.startswith("linux"):
        try:
            thread = threading.get_native_id()  # never raised: a process run nicer keeps its niceness
            os.setpriority(os.PRIO_PROCESS, thread, max(HASHING_NICE, os.getpriority(os.PRIO_PROCESS, thread)))
        except (OSError, AttributeError):
            pass


def _hashing() -> ThreadPoolExecutor:
    global _HASHING
    with _HASHING_LOCK:
        if _HASHING is None:
            _HASHING = ThreadPoolExecutor(1, thread_name_prefix="frame-sha256", initializer=_background_priority)
        return _HASHING


def _forget_hashing() -> None:  # a forked child has no thread behind the parent's executor
    global _HASHING, _HASHING_LOCK
    _HASHING, _HASHING_LOCK = None, threading.Lock()


os.register_at_fork(after_in_child=_forget_hashing)


class FrameSource:
    """What the sources have in common: frames of one shape and type, and their pixel size."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.name = str(path)
        self.pixel_size_nm: float | None = None
        self.n_taken = 0
        self._shape: tuple[int, ...] | None = None
        self._dtype: np.dtype | None = None
        self._digest = hashlib.sha256()  # the pixels' SHA-256, as results.stack_sha256 makes it
        self._hashed: Future | None = None  # the last frame's update of it, in _hashing()
        self._hash_error: BaseException | None = None  # the first update that failed
        self._ring: list[np.ndarray] = []  # the arrays frames are read into with reuse, in turn
        self._ring_hashed: list[Future | None] = []  # each one's frame's hash, once submitted
        self._ring_next = 0  # the array the next frame is read into

    @staticmethod
    def _ring_capacity(nbytes: int) -> int:
        """How many arrays of ``nbytes`` a source reads into in turn (:data:`REUSE_BYTES`,
        :data:`REUSE_ARRAYS`; at least one)."""
        return max(1, min(REUSE_BYTES // max(nbytes, 1), REUSE_ARRAYS))

    def _ring_full(self, n_frames: int) -> bool:
        """Whether a poll holding ``n_frames`` has all the arrays :meth:`_ring_capacity` allows."""
        nbytes = self.frame_nbytes
        return nbytes is not None and n_frames >= self._ring_capacity(nbytes)

    def _buffer(self, page: tifffile.TiffPage) -> tuple[int, np.ndarray]:
        """The next of the arrays frames are read into with ``poll(reuse=True)`` (its index, and
        it, of ``page``'s shape and type), once the frame read into it before is hashed. Fresh 8 MB
        arrays cost the kernel ~2 ms a 2048² page to map and clear."""
        shape, dtype = tuple(page.shape), np.dtype(page.dtype)
        capacity = self._ring_capacity(int(np.prod(shape)) * dtype.itemsize)
        index = self._ring_next if self._ring_next < capacity else 0
        if index == len(self._ring):
            self._ring.append(np.empty(shape, dtype))
            self._ring_hashed.append(None)
        elif self._ring_hashed[index] is not None:
            wait_for([self._ring_hashed[index]])
        if self._ring[index].shape != shape or self._ring[index].dtype != dtype:
            self._ring[index] = np.empty(shape, dtype)
        self._ring_next = index + 1
        return index, self._ring[index]

    def _accept(self, frame: np.ndarray, where: str, slot: int | None = None) -> np.ndarray:
        """Check a frame against the first's shape and type and submit its hash (``slot``: the
        array of :meth:`_buffer` it was read into, read into again once the hash is done)."""
        if self._shape is None:
            self._shape, self._dtype = tuple(frame.shape), frame.dtype
        elif tuple(frame.shape) != self._shape or frame.dtype != self._dtype:
            raise InputError(
                f"{where}: a frame of {'×'.join(map(str, frame.shape))} {frame.dtype} after frames of "
                f"{'×'.join(map(str, self._shape))} {self._dtype}; expected frames of one shape and type"
            )
        pixels = memoryview(np.ascontiguousarray(frame)).cast("B")  # tobytes()' bytes, without the copy
        self._hashed = _hashing().submit(self._digest.update, pixels)  # one thread: in order
        self._hashed.add_done_callback(self._note_hash_error)
        if slot is not None:
            self._ring_hashed[slot] = self._hashed
        self.n_taken += 1
        return frame

    def _note_hash_error(self, future: Future) -> None:
        if self._hash_error is None and not future.cancelled() and future.exception() is not None:
            self._hash_error = future.exception()

    def _hashes_caught_up(self) -> None:
        """Wait until the frames taken before are hashed (at each poll without ``reuse``: the frames
        held for hashing are never more than a poll's)."""
        if self._hashed is not None:
            wait_for([self._hashed])

    def _full(self, frames: list, max_bytes: int | None) -> bool:
        """Whether one frame more would take ``frames`` past ``max_bytes`` (never before the first)."""
        nbytes = self.frame_nbytes
        return max_bytes is not None and bool(frames) and nbytes is not None and (len(frames) + 1) * nbytes > max_bytes

    @property
    def frame_nbytes(self) -> int | None:
        """The bytes of one frame, once the first is taken (None before)."""
        return None if self._shape is None else int(np.prod(self._shape)) * self._dtype.itemsize

    def pixels_sha256(self) -> str:
        """SHA-256 of the pixels taken so far (``results.stack_sha256`` of their stack)."""
        self._hashes_caught_up()  # (the frames before the last were hashed before it)
        if self._hash_error is not None:
            raise self._hash_error
        return self._digest.hexdigest()

    def sha256(self) -> str:
        """The input's SHA-256 for the summary, as ``analyze`` records it."""
        return self.pixels_sha256()

    def notes(self) -> list[str]:
        """What the source noted (files it could not read), for the result's messages."""
        return []


class GrowingTiff(FrameSource):
    """A TIFF being written page after page; :meth:`poll` returns the pages completed since."""

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__(Path(path))
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such file; give a TIFF being written or a folder receiving TIFFs")
        self._next_ifd: int | None = None  # where the first page not yet taken starts (0: not known yet)
        self._pointer = 0  # where the last page taken stores the offset of the next one
        self._identity: tuple[int, int] | None = None  # the file's device and inode
        self._size = 0  # the largest size seen: a file being written only grows
        self._head: list[tuple[int, bytes]] | None = None  # (offset, bytes): header, first tags, pixels
        self._taken_ifds: set[int] = set()  # the IFDs taken: a chain pointing back is a loop

    def _check_same_file(self) -> None:
        """Refuse a file replaced (another inode), cut short (smaller than seen) or rewritten (its
        first bytes changed) since the frames before were read from it.

        Raises
        ------
        SourceChanged
            Saying what changed, after how many frames.
        """
        try:
            status = os.stat(self.path)
        except FileNotFoundError:
            raise InputError(f"{self.path}: the file was removed while it was followed") from None
        identity = (status.st_dev, status.st_ino)
        after = f"after {self.n_taken} frame{'s' if self.n_taken != 1 else ''} read"
        if self._identity is None:
            self._identity = identity
        elif identity != self._identity:
            raise SourceChanged(f"{self.path}: replaced by another file {after} (a new inode)")
        if status.st_size < self._size:
            raise SourceChanged(f"{self.path}: cut from {self._size} to {status.st_size} bytes {after}")
        self._size = status.st_size
        if self._head is not None:
            with open(self.path, "rb") as handle:
                if any(_read_at(handle, offset, len(held)) != held for offset, held in self._head):
                    raise SourceChanged(f"{self.path}: rewritten in place {after} (its first page changed)")

    def _remember_head(self, tif: tifffile.TiffFile, page: tifffile.TiffPage) -> None:
        """Keep the file's header, the first IFD's tags (not its pointer to the next page, which the
        writer fills in with the second page) and the first of its pixels, wherever each lies."""
        start, count = int(page.dataoffsets[0]), int(page.databytecounts[0])
        tiff, fh = tif.tiff, tif.filehandle
        (tagno,) = struct.unpack(tiff.tagnoformat, _read_at(fh, page.offset, tiff.tagnosize))
        tags = tiff.tagnosize + tagno * tiff.tagsize
        self._head = [
            (0, _read_at(fh, 0, 2 * tiff.offsetsize)),  # byte order, version, first IFD: 8 or 16 bytes
            (page.offset, _read_at(fh, page.offset, tags)),
            (start, _read_at(fh, start, min(count, _IDENTITY_PIXEL_BYTES))),
        ]

    def poll(self, limit: int | None = None, max_bytes: int | None = None, reuse: bool = False) -> list[np.ndarray]:
        """The frames completed since the last poll (at most ``limit``, and no more than fit in
        ``max_bytes``, but at least one), in page order. ``reuse``: the frames are read into
        arrays read into again by the polls after (once hashed; at most :data:`REUSE_BYTES` and
        :data:`REUSE_ARRAYS` of them, and no more frames a poll), so they hold their pixels only
        until the next poll: copy what is kept."""
        frames: list[np.ndarray] = []
        if not reuse:
            self._hashes_caught_up()
        self._check_same_file()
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
            with tifffile_log(), tifffile.TiffFile(self.path) as tif:
                size = tif.filehandle.size
                if self._next_ifd == 0 and self._pointer:  # the last page had no next one: has it now?
                    tiff = tif.tiff
                    (pointer,) = struct.unpack(
                        tiff.offsetformat, _read_at(tif.filehandle, self._pointer, tiff.offsetsize)
                    )
                    self._next_ifd = int(pointer) if pointer < size else 0
                if self._next_ifd is None:  # the metadata is read once the first page is complete
                    first = int(tif.pages.first.offset)
                    if _page_complete(tif, first, size) is None:
                        return frames
                    _refuse_channels(tif, self.name)
                    self.pixel_size_nm = pixel_size_of_tiff(tif)
                    self._next_ifd = first
                while (
                    self._next_ifd
                    and (limit is None or len(frames) < limit)
                    and not self._full(frames, max_bytes)
                    and not (reuse and self._ring_full(len(frames)))
                ):
                    complete = _page_complete(tif, self._next_ifd, size)
                    if complete is None:
                        break
                    page, next_offset, pointer = complete
                    if self._head is None:
                        refuse_frame_memory(self.name, page.shape, page.dtype)  # before its pixels are read
                        self._remember_head(tif, page)
                    slot, out = self._buffer(page) if reuse else (None, None)
                    frame = _page_frame(page, self.name, out)
                    frames.append(self._accept(frame, f"{self.name}, page {self.n_taken}", slot))
                    self._taken_ifds.add(self._next_ifd)
                    if next_offset in self._taken_ifds:
                        raise InputError(
                            f"{self.name}: page {self.n_taken - 1} points back to an earlier page (the IFD at "
                            f"byte {next_offset}), so its pages never end; a damaged TIFF - save it again"
                        )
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


class TiffFolder(FrameSource):
    """A folder receiving one TIFF per frame; :meth:`poll` returns the files completed since."""

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__(Path(path))
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such folder; give a TIFF being written or a folder receiving TIFFs")
        self._taken: list[str] = []
        self._seen: dict[str, tuple[int, int]] = {}  # name -> (size, mtime) at the previous poll
        self._failed: dict[str, str] = {}  # name -> why tifffile could not read it (yet)

    def _names(self) -> list[str]:
        names = [
            entry.name
            for entry in os.scandir(self.path)
            if not entry.name.startswith((".", "~"))
            and entry.name.lower().endswith((".tif", ".tiff"))
            and entry.is_file()
        ]
        return sorted(names, key=_natural_key)

    def poll(self, limit: int | None = None, max_bytes: int | None = None, reuse: bool = False) -> list[np.ndarray]:
        """The frames whose files were completed since the last poll (at most ``limit``, and no more
        than fit in ``max_bytes``, but at least one). ``reuse``: as :meth:`GrowingTiff.poll`'s."""
        frames: list[np.ndarray] = []
        if not reuse:
            self._hashes_caught_up()
        names = self._names()
        taken = set(self._taken)
        if self._taken:
            last = _natural_key(self._taken[-1])
            late = [n for n in names if n not in taken and _natural_key(n) < last]
            if late:
                raise InputError(
                    f"{self.path / late[0]} arrived after {self._taken[-1]}, which sorts after it; expected "
                    "files named in acquisition order (e.g. frame_0001.tif, frame_0002.tif ...)"
                )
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
            full = self._full(frames, max_bytes) or (reuse and self._ring_full(len(frames)))
            if blocked or (limit is not None and len(frames) >= limit) or full:
                continue
            read = self._read(path, stat.st_size, reuse)
            if read is None:
                blocked = True
                continue
            slot, frame = read
            frames.append(self._accept(frame, str(path), slot))
            self._taken.append(name)
            self._seen.pop(name, None)
            self._failed.pop(name, None)
        return frames

    def _read(self, path: Path, size: int, reuse: bool = False) -> tuple[int | None, np.ndarray] | None:
        """The frame of the file at ``path`` and the array of :meth:`_buffer` it was read into
        (``reuse``; else None and a new array), or None while the file is incomplete."""
        try:
            with tifffile_log(), tifffile.TiffFile(path) as tif:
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
                    raise InputError(
                        f"{path}: more than one page; expected one TIFF per frame in a watched folder "
                        "(watch a stack's file itself)"
                    )
                slot, out = self._buffer(page) if reuse else (None, None)
                frame = _page_frame(page, str(path), out)
                if not self.n_taken:
                    self.pixel_size_nm = pixel_size_of_tiff(tif)
                return slot, frame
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
