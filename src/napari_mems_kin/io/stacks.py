"""Reading and writing image stacks with their pixel size.

Stacks are written as uncompressed, contiguous OME-TIFF so that they can be memory-mapped when
read back; the pixel pitch travels in the OME ``PhysicalSizeX/Y`` attributes. Readers accept
OME-TIFF, ImageJ TIFF (resolution tags plus the ``unit`` key) and plain TIFF (no pixel size).
Files that cannot be memory-mapped (compressed, tiled or scattered pages) open as a dask array
that reads one page per frame when asked, so a stack larger than memory is never read whole.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import stat
import tempfile
import threading
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import tifffile

from ..errors import InputError

#: Length units of OME and ImageJ metadata, in nanometres.
_UNIT_NM = {
    "nm": 1.0,
    "nanometer": 1.0,
    "nanometre": 1.0,
    "um": 1e3,
    "µm": 1e3,
    "\u03bcm": 1e3,
    "micron": 1e3,
    "microns": 1e3,
    "micrometer": 1e3,
    "micrometre": 1e3,
    "mm": 1e6,
    "millimeter": 1e6,
    "cm": 1e7,
    "centimeter": 1e7,
    "m": 1e9,
    "meter": 1e9,
    "å": 0.1,
    "angstrom": 0.1,
    "pm": 1e-3,
}


def _unit_to_nm(unit: str | None, default: str) -> float | None:
    key = (unit or default).strip().lower().replace("\\u00b5", "µ")
    return _UNIT_NM.get(key)


def write_ome_tiff(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray] | np.ndarray,
    shape: tuple[int, ...],
    dtype: np.dtype,
    pixel_size_nm: float,
) -> Path:
    """Write a stack as an uncompressed OME-TIFF with its pixel size.

    Parameters
    ----------
    path
        Output file; written to a temporary name beside it and renamed at the end, so an
        interrupted write never leaves a half file under ``path``.
    frames
        An array of shape ``shape`` or an iterable yielding the frames one at a time, each of
        shape ``shape[1:]`` (``(Y, X)`` or ``(Y, X, 3)``).
    shape
        ``(T, Y, X)`` for a grey stack or ``(T, Y, X, 3)`` for RGB.
    dtype
        Pixel type, e.g. ``uint16``.
    pixel_size_nm
        Pixel pitch in the object plane, nm; stored as ``PhysicalSizeX/Y`` in nm.
    """
    path = Path(path)
    rgb = len(shape) == 4
    metadata = {
        "axes": "TYXS" if rgb else "TYX",
        "PhysicalSizeX": float(pixel_size_nm),
        "PhysicalSizeXUnit": "nm",
        "PhysicalSizeY": float(pixel_size_nm),
        "PhysicalSizeYUnit": "nm",
    }
    if isinstance(frames, np.ndarray):
        data = frames
    else:
        data = iter(frames)
    with atomic_path(path) as tmp:
        tifffile.imwrite(
            tmp,
            data,
            shape=shape,
            dtype=dtype,
            ome=True,
            photometric="rgb" if rgb else "minisblack",
            metadata=metadata,
            bigtiff=int(np.prod(shape)) * np.dtype(dtype).itemsize > 2**31,
        )
    return path


# --- Writing: files and result folders as transactions -------------------------------------------
#
# A single file is written to a fresh temporary name beside it (``tempfile.mkstemp``: created
# with O_EXCL, so a planted file or symlink is never followed or overwritten) and renamed onto its
# name. A result folder (``analyze``'s, ``simulate``'s, each of ``batch``'s) is written whole, the
# figures included, into a fresh temporary sibling folder (``tempfile.mkdtemp``, same O_EXCL
# guarantee) and then swapped in: on Linux with ``renameat2(RENAME_EXCHANGE)``, which exchanges
# the two folders in one step, so a reader sees the old set or the new set, never a mix; where
# that call is missing (other systems, file systems without it) with two renames, and between
# them, for the time of one rename, the folder's name is absent (still never a mix). The old set
# is then deleted. Files in the folder that are not ours (not among the result's names) are
# carried over into the new set, never deleted: they are moved just before the swap, so for that
# moment they are in the new set only (a run killed there has them put back by the next run).
# Refusing such folders instead would break ``demo``, whose ``analysis/`` lives in the
# simulation's folder, and users who keep notes beside their results.
#
# A lock file beside the folder (``.NAME.lock``, created with O_CREAT|O_EXCL and holding the
# pid, kept under ``flock`` while the run lasts) decides between concurrent runs: the second is
# refused, naming the first one's pid. The kernel drops the ``flock`` of a killed run, so its
# lock file is stale and taken over; its temporary siblings (``.NAME.<pid>.new.*`` and
# ``.NAME.<pid>.old.*``, the pid dead) are cleaned up by the next run on that folder: an old set
# caught between the two renames is put back, files carried over are put back, the rest deleted.
#
# Test-only hook: with the environment variable NAPARI_MEMS_KIN_TEST_PAUSE set to
# ``after-first-file``, ``before-swap``, ``after-carry`` (other files moved into the new set) or
# ``after-swap``, the writer prints ``test-pause: <moment> <pid>`` on stderr at that moment and sleeps for a minute, so a test can
# interrupt it there (SIGINT, SIGKILL). Never set it outside the test suite.

TEST_PAUSE_VARIABLE = "NAPARI_MEMS_KIN_TEST_PAUSE"
_paused: set[str] = set()


def _test_pause(moment: str) -> None:
    """Test-only: pause at ``moment`` (once per process) if the test hook asks for it."""
    if os.environ.get(TEST_PAUSE_VARIABLE) != moment or moment in _paused:
        return
    _paused.add(moment)
    import sys
    import time

    print(f"test-pause: {moment} {os.getpid()}", file=sys.stderr, flush=True)
    time.sleep(60)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (on Windows, where ``os.kill`` would end it, assumed so)."""
    if os.name == "nt":
        return True
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OverflowError:
        return False
    return True


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A fresh temporary name beside ``path`` to write to; renamed onto ``path`` when the block ends
    without error, removed otherwise, so an interrupted write leaves no half file under ``path``.

    The name is unpredictable (``.NAME.<pid>.XXXXXXXX.partial``, created with O_EXCL), so a
    symlink planted beside ``path`` is never followed; leftovers of killed runs (their pid dead)
    are removed.
    """
    path = Path(path)
    _remove_dead_partials(path)
    handle, name = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".partial", dir=path.parent)
    os.close(handle)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
        _test_pause("after-first-file")
    finally:
        if os.path.lexists(tmp):
            tmp.unlink()


def _remove_dead_partials(path: Path) -> None:
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.[a-z0-9_]{{8}}\.partial$")
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return
    for entry in entries:
        match = pattern.match(entry.name)
        if match and not _pid_alive(int(match.group(1))) and not entry.is_dir(follow_symlinks=False):
            try:
                os.unlink(entry.path)
            except OSError:
                pass


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`atomic_write_bytes` of ``text`` encoded as UTF-8."""
    return atomic_write_bytes(path, text.encode("utf-8"))


_SPECIAL = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a fifo"),
            (stat.S_ISSOCK, "a socket"))


def output_path(target: str | os.PathLike, inputs: Sequence[str | os.PathLike] = (), flag: str = "--out",
                kind: str = "folder", may_hold_inputs: bool = False) -> Path:
    """``target`` resolved (links followed, made absolute), once it may be written.

    Raises
    ------
    InputError
        If ``target`` is empty, a device, fifo or socket, the file system's root, one of
        ``inputs``, or (for a folder, unless ``may_hold_inputs``) holds one of ``inputs``.
    """
    text = os.fspath(target)
    if isinstance(text, bytes):
        text = os.fsdecode(text)
    if not text.strip():
        raise InputError(f"{flag} is empty; give the path of a {kind}")
    out = Path(os.path.realpath(text))
    try:
        mode = os.stat(out).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as error:
        raise InputError(f"{text}: {error.strerror}; give another {flag}") from None
    if mode is not None:
        for test, what in _SPECIAL:
            if test(mode):
                raise InputError(f"{text} is {what}, not a {kind}; give another {flag}")
    if out.parent == out:
        raise InputError(f"{text} is the root of the file system; give a {kind} inside it for {flag}")
    for source in inputs:
        src = Path(os.path.realpath(os.fspath(source)))
        if src == out:
            raise InputError(f"{flag} {text} is the input {source}; give another {flag} so the input is not replaced")
        if kind == "folder" and not may_hold_inputs and out in src.parents:
            raise InputError(f"{flag} {text} holds the input {source}; give a {kind} that does not contain it")
    return out


def check_output_folder(folder: str | os.PathLike, names: Sequence[str], force: bool,
                        inputs: Sequence[str | os.PathLike] = (), may_hold_inputs: bool = False) -> Path:
    """``folder`` resolved, if results named ``names`` may be written there.

    Raises
    ------
    InputError
        If ``folder`` is empty, a file or a special file, is or holds one of ``inputs``, or
        already holds one of ``names`` and ``force`` is false.
    """
    out = output_path(folder, inputs, may_hold_inputs=may_hold_inputs)
    if os.path.lexists(out) and not out.is_dir():
        raise InputError(f"{folder} is a file; give a folder for --out")
    existing = [name for name in names if os.path.lexists(out / name)]
    if existing and not force:
        raise InputError(f"{folder} already holds {existing[0]}; choose another --out folder or pass --force to replace it")
    return out


_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)

# Locks held by this process: (lock path, thread) -> [fd, depth]. A thread may nest holds.
_held: dict[tuple[str, int], list[int]] = {}


def _lock_path(folder: Path) -> Path:
    return folder.parent / f".{folder.name}.lock"


def _read_pid(path: Path) -> int | None:
    try:
        fd = os.open(path, os.O_RDONLY | _NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return None
    try:
        text = os.read(fd, 32).decode("ascii", "replace").strip()
    finally:
        os.close(fd)
    return int(text) if text.isdigit() else None


def _acquire(lock: Path, folder: Path) -> int:
    """The fd of ``lock``, created or taken over from a dead run and held under flock.

    Without ``fcntl`` (Windows) the exclusive create alone decides; a lock whose pid is gone is
    then removed before trying again.
    """
    try:
        import fcntl
    except ImportError:
        fcntl = None
    for _ in range(20):
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o644)
        except FileExistsError:
            try:
                fd = os.open(lock, os.O_RDWR | _NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
            except FileNotFoundError:
                continue  # released meanwhile
            except OSError:
                raise InputError(f"{lock} is not a lock file of napari-mems-kin; remove it and run again") from None
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                os.close(fd)
                raise InputError(f"{lock} is not a lock file of napari-mems-kin; remove it and run again")
        else:
            if fcntl is None:
                os.write(fd, f"{os.getpid()}\n".encode())
                return fd
        if fcntl is None:
            os.close(fd)
            pid = _read_pid(lock)
            if pid is not None and not _pid_alive(pid):
                os.unlink(lock)
                continue
            who = f"pid {pid}" if pid is not None else "another process"
            raise InputError(f"another run ({who}) is writing {folder}; wait for it to end, or remove {lock} if it "
                             "has gone")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            pid = _read_pid(lock)
            who = f"pid {pid}" if pid is not None else "another process"
            raise InputError(f"another run ({who}) is writing {folder}; wait for it to end or choose another --out")
        try:
            same = os.path.samestat(os.fstat(fd), os.lstat(lock))
        except FileNotFoundError:
            same = False
        if not same:  # released and removed between our open and our flock: try again
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return fd
    raise InputError(f"cannot lock {folder}: {lock} keeps changing; run again")


@contextmanager
def output_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold the lock of the output folder ``folder`` (resolved) while the block runs.

    The lock file ``.NAME.lock`` beside the folder is created with O_CREAT|O_EXCL and holds the
    pid; ``flock`` keeps it while the run lasts, so a killed run's lock is recognised as stale and
    taken over. On taking the lock, leftovers of killed runs on this folder are cleaned up. The
    same thread may nest holds of one folder.

    Raises
    ------
    InputError
        If another run holds the lock (naming its pid).
    """
    out = Path(os.path.realpath(os.fspath(folder)))
    lock = _lock_path(out)
    key = (str(lock), threading.get_ident())
    if key in _held:
        _held[key][1] += 1
        try:
            yield out
        finally:
            _held[key][1] -= 1
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    fd = _acquire(lock, out)
    _held[key] = [fd, 1]
    try:
        _clean_leftovers(out)
        yield out
    finally:
        del _held[key]
        if os.name == "nt":  # an open file cannot be removed there
            os.close(fd)
        try:
            os.unlink(lock)  # still under flock: a run that opened it meanwhile sees it gone and retries
        except OSError:
            pass
        if os.name != "nt":
            os.close(fd)


def _leftovers(folder: Path) -> tuple[list[Path], list[Path]]:
    """Temporary siblings of ``folder`` left by killed runs: (old sets, new sets)."""
    pattern = re.compile(rf"^\.{re.escape(folder.name)}\.(\d+)\.(new|old)\.[a-z0-9_]{{8}}$")
    old, new = [], []
    try:
        entries = sorted(os.scandir(folder.parent), key=lambda e: e.name)
    except OSError:
        return old, new
    for entry in entries:
        match = pattern.match(entry.name)
        if match and not _pid_alive(int(match.group(1))):
            (old if match.group(2) == "old" else new).append(Path(entry.path))
    return old, new


def _remove(path: Path) -> None:
    """Delete ``path`` without following links: a link is unlinked, a folder removed whole."""
    if os.path.islink(path) or not os.path.isdir(path):
        os.unlink(path)
    else:
        shutil.rmtree(path)


def _rescue(leftover: Path, folder: Path) -> None:
    """Move the entries of the new set ``leftover`` that are not ours (carried over from
    ``folder``) back into ``folder``, where it lacks them."""
    if os.path.islink(leftover) or not leftover.is_dir() or os.path.islink(folder) or not folder.is_dir():
        return
    ours = _ours_of(leftover)
    for entry in os.scandir(leftover):
        if entry.name not in ours and not os.path.lexists(folder / entry.name):
            os.rename(entry.path, folder / entry.name)


def _ours_of(leftover: Path) -> frozenset[str]:
    marker = leftover / _OURS_MARKER
    try:
        return frozenset(marker.read_text().split("\n")) | {_OURS_MARKER}
    except OSError:
        return frozenset({_OURS_MARKER})


#: Written into every temporary set: the names that are ours (the others were carried over).
_OURS_MARKER = ".napari-mems-kin-transaction"


def _clean_leftovers(folder: Path) -> None:
    """Undo or finish what killed runs left beside ``folder`` (called under its lock)."""
    old, new = _leftovers(folder)
    for leftover in old:
        if not os.path.lexists(folder) and not os.path.islink(leftover) and leftover.is_dir():
            os.rename(leftover, folder)  # killed between the two renames: the old set goes back
            continue
        _remove(leftover)  # an old set swapped out (what was not ours had been carried over)
    for leftover in new:
        _rescue(leftover, folder)
        _remove(leftover)
    if folder.is_dir() and not folder.is_symlink():
        _remove_marker(folder)


def _remove_marker(folder: Path) -> None:
    try:
        os.unlink(folder / _OURS_MARKER)
    except FileNotFoundError:
        pass


def _exchange(a: Path, b: Path) -> bool:
    """Exchange the names ``a`` and ``b`` in one step (Linux ``renameat2``); False if unavailable."""
    global _renameat2
    if _renameat2 is False:
        return False
    if _renameat2 is None:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            function = libc.renameat2
            function.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            function.restype = ctypes.c_int
            _renameat2 = function
        except (OSError, AttributeError):
            _renameat2 = False
            return False
    import ctypes
    import errno

    at_fdcwd, rename_exchange = -100, 2
    if _renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))


_renameat2 = None


@contextmanager
def folder_transaction(folder: str | os.PathLike, ours: Sequence[str]) -> Iterator[Path]:
    """A fresh temporary folder to write a result set into; swapped in for ``folder`` when the
    block ends without error, deleted otherwise.

    Holds the folder's lock (:func:`output_lock`) throughout. ``ours`` are the names the set
    consists of (files or folders, e.g. ``figures``); entries of an existing ``folder`` not in
    ``ours`` are carried over into the new set, so nothing but an earlier set of ours is replaced.
    """
    ours = frozenset(ours)
    with output_lock(folder) as out:
        if os.path.lexists(out) and (os.path.islink(out) or not out.is_dir()):
            raise InputError(f"{out} is not a folder; give a folder for --out")
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.{os.getpid()}.new.", dir=out.parent))
        old = None  # where the old set went, once swapped out
        try:
            (tmp / _OURS_MARKER).write_text("\n".join(sorted(ours)))
            yield tmp
            _test_pause("before-swap")
            if not os.path.lexists(out):
                os.chmod(tmp, 0o777 & ~_UMASK)
                os.unlink(tmp / _OURS_MARKER)
                os.rename(tmp, out)
                tmp = None
                return
            os.chmod(tmp, stat.S_IMODE(os.stat(out).st_mode))
            for entry in os.scandir(out):  # carried over: what is not ours stays with the folder
                if entry.name not in ours and entry.name != _OURS_MARKER and not os.path.lexists(tmp / entry.name):
                    os.rename(entry.path, tmp / entry.name)
            _test_pause("after-carry")
            if _exchange(tmp, out):
                old, tmp = tmp, None  # the old set now sits under the temporary name
            else:
                reserved = Path(tempfile.mkdtemp(prefix=f".{out.name}.{os.getpid()}.old.", dir=out.parent))
                if os.name == "nt":  # Windows renames onto no existing folder
                    os.rmdir(reserved)
                os.rename(out, reserved)  # onto the empty folder mkdtemp reserved
                old = reserved
                os.rename(tmp, out)
                tmp = None
            _remove_marker(out)
            _test_pause("after-swap")
        finally:
            if tmp is not None and os.path.lexists(tmp):  # not swapped in: carried files go back
                if old is not None and not os.path.lexists(out):
                    os.rename(old, out)
                    old = None
                _rescue(tmp, out)
                _remove(tmp)
            if old is not None and os.path.lexists(old):
                _remove(old)


def pixel_size_for(source: str | os.PathLike, given_nm: float | None, metadata_nm: float | None) -> float:
    """The pixel pitch to use: the one given, else the file's.

    Raises
    ------
    InputError
        If neither is known.
    """
    pixel = given_nm if given_nm is not None else metadata_nm
    if pixel is None:
        raise InputError(f"{source} has no pixel size in its metadata; give it with --pixel-size NM")
    return float(pixel)


def resolve_pixel_size(source: str | os.PathLike, given_nm: float | None, metadata_nm: float | None) -> float:
    """:func:`pixel_size_for`, with a pixel size from the metadata checked against the range of
    ``--pixel-size`` (the same check as a value given).

    Raises
    ------
    InputError
        If neither is known, or the metadata's is out of range (saying to give ``--pixel-size``).
    """
    import dataclasses

    from ..config.parameters import spec_of

    if given_nm is None and metadata_nm is not None:
        try:  # the file's own pixel size meets the same check as --pixel-size
            dataclasses.replace(spec_of("pixel_size_nm"), optional=False).check("pixel_size_nm", metadata_nm)
        except InputError as error:
            raise InputError(f"{source}: its metadata gives {error}; give the pixel size with --pixel-size NM") from None
    return pixel_size_for(source, given_nm, metadata_nm)


def _ome_pixel_size_nm(ome_xml: str) -> float | None:
    try:
        root = ET.fromstring(ome_xml)
    except ET.ParseError:
        return None
    for element in root.iter():
        if element.tag.endswith("Pixels") and "PhysicalSizeX" in element.attrib:
            scale = _unit_to_nm(element.attrib.get("PhysicalSizeXUnit"), default="µm")
            if scale is None:
                return None
            return float(element.attrib["PhysicalSizeX"]) * scale
    return None


def _imagej_pixel_size_nm(tif: tifffile.TiffFile) -> float | None:
    page = tif.pages.first
    tag = page.tags.get("XResolution")
    if tag is None:
        return None
    numerator, denominator = tag.value
    if numerator == 0:
        return None
    units_per_pixel = denominator / numerator
    unit = (tif.imagej_metadata or {}).get("unit")
    if unit is not None:
        scale = _unit_to_nm(unit, default="µm")
    else:
        resolution_unit = page.tags.get("ResolutionUnit")
        code = int(resolution_unit.value) if resolution_unit is not None else 1
        scale = {2: 2.54e7, 3: 1e7}.get(code)  # inch, centimetre; 1 means "no unit"
    if scale is None:
        return None
    return units_per_pixel * scale


def _pixel_size_of(tif: tifffile.TiffFile) -> float | None:
    if tif.is_ome and tif.ome_metadata:
        size = _ome_pixel_size_nm(tif.ome_metadata)
        if size is not None:
            return size
    if tif.is_imagej:
        return _imagej_pixel_size_nm(tif)
    return None


def read_pixel_size_nm(path: str | os.PathLike) -> float | None:
    """The pixel pitch stored in a TIFF's metadata, in nm, or ``None`` if it has none.

    OME ``PhysicalSizeX`` (unit default µm as in the OME schema) wins over ImageJ resolution tags.
    """
    with _tifffile_log(), tifffile.TiffFile(path) as tif:
        return _pixel_size_of(tif)


#: Float64 working images a frame needs while it is detected and fitted (the frame, its
#: smoothed copy, the threshold mask, labels ...): a frame needs this many times its pixel count
#: in 8-byte words of free memory.
FRAME_WORKING_COPIES = 6

#: Axes tifffile names for the one axis along which frames follow each other (time, focus, image
#: index, unknown); a channel ``C`` or a samples axis ``S`` is never one of them.
_FRAME_AXES = "TZIQRHEVLMPAJKNOUWFG"


class _TifffileLog(logging.Handler):
    """Collects what tifffile logs (damaged tags, invalid page offsets) instead of printing it."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.levelno >= logging.WARNING:
            message = re.sub(r"<[^<>]*> (raised )?", "", record.getMessage())  # tifffile's object names
            self.messages.append(re.sub(r"\s+", " ", message).strip())


@contextmanager
def _tifffile_log() -> Iterator[_TifffileLog]:
    """tifffile's log messages, gathered while the block runs and kept off stderr."""
    logger = logging.getLogger("tifffile")
    handler = _TifffileLog()
    propagate, disabled = logger.propagate, logging.root.manager.disable
    logger.addHandler(handler)
    logger.propagate = False
    logging.disable(logging.NOTSET)  # the command line's quiet mode must not hide them from us
    try:
        yield handler
    finally:
        logging.disable(disabled)
        logger.removeHandler(handler)
        logger.propagate = propagate


def available_memory_bytes() -> int:
    """Memory this process can still use, in bytes (psutil's "available"; the free physical
    pages where psutil is missing)."""
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:  # pragma: no cover - psutil comes with distributed
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units, e.g. ``4.0 GiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def _dims(shape: Sequence[int]) -> str:
    return "×".join(str(int(v)) for v in shape) or "()"


def _layout(path: Path, tif: tifffile.TiffFile, log: _TifffileLog) -> tuple[tuple[int, ...], str, np.dtype]:
    """The shape, axes and pixel type of the one series of ``tif``, once the file has been checked
    to hold what its header declares: every page, each of the same shape, its data inside the file,
    and axes that are frames of one grey or RGB channel.

    Raises
    ------
    InputError
        Naming what was found and what is expected.
    """
    n_pages = len(tif.pages)  # walks the chain of page headers: a cut file logs where it breaks
    try:
        all_series = tif.series
    except RuntimeError as error:  # "incompatible keyframe": a page unlike the first among them
        shapes = _page_shapes(path)
        if len(shapes) > 1:
            found = ", ".join(f"{n} page(s) of {dims}" for dims, n in shapes.items())
            raise InputError(f"{path}: pages of different shapes ({found}); expected one stack whose pages all "
                             "have one shape") from None
        raise InputError(f"{path}: not a readable TIFF ({error}); check the file is complete and is a TIFF") from None
    if not all_series:
        raise InputError(f"{path}: no image in this TIFF ({n_pages} page(s)); expected a stack of frames")
    series = all_series[0]
    shape, axes, dtype = tuple(int(v) for v in series.shape), str(series.axes), np.dtype(series.dtype)
    # the header's sizes are checked before any pixel is read, so a header declaring a huge
    # image is refused with its size instead of failing in an allocation
    frame_axes = [i for i, a in enumerate(axes) if a in "YXS"]
    frame_px = int(np.prod([shape[i] for i in frame_axes], dtype=object)) if frame_axes else 1
    need = frame_px * 8 * FRAME_WORKING_COPIES
    available = available_memory_bytes()
    if need > available:
        raise InputError(
            f"{path}: the header declares frames of {_dims([shape[i] for i in frame_axes])} px "
            f"({format_bytes(frame_px * dtype.itemsize)} of {dtype} each; about {format_bytes(need)} of "
            f"working memory to analyse one); expected frames that fit in the {format_bytes(available)} "
            "available here - check the file or crop the frames"
        )
    size = tif.filehandle.size
    unread = [m for m in log.messages if re.search(r"series (raised|failed)", m)]
    if unread:
        raise InputError(
            f"{path}: its metadata cannot be read ({unread[0]}), so its axes are unknown; expected valid "
            "OME-XML, ImageJ or tifffile metadata - save the stack again"
        )
    damaged = log.messages
    if damaged:
        raise InputError(
            f"{path}: truncated or damaged TIFF ({damaged[0]}; {n_pages} page(s) readable of "
            f"{_dims(shape)} {axes} declared); expected a complete file - copy it again from its source"
        )
    if len(all_series) > 1 or len(series.pages) != n_pages:
        counts = _page_shapes(path)
        found = ", ".join(f"{n} page(s) of {dims}" for dims, n in counts.items())
        what = "pages of different shapes" if len(counts) > 1 else f"{len(all_series)} image series"
        raise InputError(f"{path}: {what} ({found}); expected one stack whose pages all have one shape")
    if series.dataoffset is not None:
        extents = [(series.dataoffset, series.nbytes)]
    else:
        first = series.pages[0].shape
        extents = []
        for index, page in enumerate(series.pages):
            if page is None:
                raise InputError(f"{path}: page {index} of {n_pages} is missing; expected a complete file")
            if tuple(page.shape) != tuple(first):
                raise InputError(f"{path}: pages of different shapes (page 0 is {_dims(first)}, page {index} "
                                 f"is {_dims(page.shape)}); expected one stack whose pages all have one shape")
            extents.extend(zip(page.dataoffsets, page.databytecounts))
    end = max((offset + count for offset, count in extents), default=0)
    if end > size or any(count > 0 and offset <= 0 for offset, count in extents):
        raise InputError(
            f"{path}: truncated TIFF: the header declares {_dims(shape)} {axes} pixels up to byte {end}, "
            f"the file has {size} bytes; expected a complete file - copy it again from its source"
        )
    return shape, axes, dtype


def _page_shapes(path: Path) -> dict[str, int]:
    """How many pages of each shape the file holds (every page read as a full page)."""
    from collections import Counter

    with tifffile.TiffFile(path) as tif:
        tif.pages.useframes = False
        return dict(Counter(_dims(tif.pages[i].shape) for i in range(len(tif.pages))))


def _frame_axes_checked(path: Path, shape: tuple[int, ...], axes: str) -> tuple[int, ...] | None:
    """Where the samples axis of an RGB file must move for ``(T, Y, X, S)``, or None if it is
    already there; refuses channel axes, other sample counts and more than one frame axis."""
    described = f"axes {axes}, shape {_dims(shape)}"
    if "C" in axes:
        n = shape[axes.index("C")]
        raise InputError(
            f"{path}: a channel axis C of {n} ({described}); expected one channel: frames Y×X along time "
            "(TYX) or RGB (TYXS) - save each channel as its own stack"
        )
    if "S" in axes and shape[axes.index("S")] not in (3, 4):
        raise InputError(
            f"{path}: {shape[axes.index('S')]} samples per pixel ({described}); expected grey pixels "
            "or RGB(A) with 3 or 4 samples"
        )
    rest = axes.replace("S", "")
    if not rest.endswith("YX") or len(rest) > 3 or (len(rest) == 3 and rest[0] not in _FRAME_AXES):
        raise InputError(
            f"{path}: {described}; expected frames Y×X, a stack T×Y×X or an RGB stack T×Y×X×3"
        )
    if "S" in axes and not axes.endswith("S"):
        order = [i for i, a in enumerate(axes) if a != "S"] + [axes.index("S")]
        return tuple(order)
    return None


def open_stack(path: str | os.PathLike) -> tuple[np.ndarray, float | None]:
    """Open a TIFF stack without copying it into memory where the file allows.

    The file is checked against its header first: every page it declares is there, all of one
    shape and with its data inside the file, and its axes (tifffile's reading of the OME
    ``DimensionOrder``, the ImageJ ``hyperstack`` keys or its own shape metadata) are frames of
    one channel: ``YX``, one frame axis (``T``, ``Z``, ``I`` ...) then ``YX``, or RGB with the
    samples ``S`` last. A channel axis ``C`` or a samples axis is never taken for time. A frame too
    large for the memory available is refused before any pixel is read.

    Parameters
    ----------
    path
        A TIFF or OME-TIFF file.

    Returns
    -------
    stack
        The pixels: ``(T, Y, X)``, ``(T, Y, X, 3)``, ``(Y, X)`` or ``(Y, X, 3)``; a read-only
        memory map for uncompressed contiguous files, else a dask array with one chunk per frame
        (each read from its page on demand), or an in-memory array for a single frame.
    pixel_size_nm
        From the metadata, or ``None``.

    Raises
    ------
    InputError
        If the file does not exist, is not a readable TIFF, or does not hold what its header
        declares, or holds another kind of image (channels, a stack of stacks).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file; give the path of a TIFF or OME-TIFF stack")
    try:
        with _tifffile_log() as log:
            with tifffile.TiffFile(path) as tif:
                shape, axes, dtype = _layout(path, tif, log)
                pixel_size_nm = _pixel_size_of(tif)
            order = _frame_axes_checked(path, shape, axes)
            try:
                stack = tifffile.memmap(path, mode="r")
            except (ValueError, OSError):
                stack = _lazy_frames(path, shape)
            if tuple(stack.shape) != shape:
                if int(np.prod(stack.shape)) != int(np.prod(shape)):
                    raise InputError(f"{path}: read {_dims(stack.shape)} pixels where the header declares "
                                     f"{_dims(shape)} {axes}; expected the declared shape")
                stack = stack.reshape(shape)
            if order is not None:
                stack = stack.transpose(order)
    except InputError:
        raise
    except Exception as error:  # whatever a damaged file makes tifffile raise (TypeError, struct.error ...)
        reason = re.sub(r"\s+", " ", str(error)).strip() or type(error).__name__
        raise InputError(
            f"{path}: not a readable TIFF ({reason}); check the file is complete and is a TIFF"
        ) from error
    return stack, pixel_size_nm


def _lazy_frames(path: Path, shape: tuple[int, ...]):
    """A TIFF whose pages cannot be memory-mapped as a dask array of one chunk per page.

    A single page, or pages that do not map one-to-one onto frames, is read whole instead.
    """
    tif = tifffile.TiffFile(path)
    series = tif.series[0]
    pages = series.pages
    dtype = series.dtype
    if len(pages) < 2 or shape[0] != len(pages) or tuple(pages[0].shape) != shape[1:]:
        tif.close()
        if int(np.prod(shape)) * np.dtype(dtype).itemsize > available_memory_bytes() // 2:
            raise InputError(f"{path}: {_dims(shape)} pixels of {dtype} must be read whole from this file "
                             f"({format_bytes(int(np.prod(shape)) * np.dtype(dtype).itemsize)}), more than half "
                             "the memory available; expected a stack of one frame per page")
        return tifffile.imread(path)
    import dask
    import dask.array as da

    lock = threading.Lock()  # one file handle, read from dask's threads

    def read(index: int) -> np.ndarray:
        with lock:
            return pages[index].asarray()

    frames = [da.from_delayed(dask.delayed(read)(index), shape[1:], dtype) for index in range(shape[0])]
    return da.stack(frames)
