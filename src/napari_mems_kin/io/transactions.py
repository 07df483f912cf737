"""Writing files and result folders as transactions: atomic writes, checked output paths, the
output folder's lock and the folder transaction that swaps a result set in whole.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import tempfile
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ..errors import InputError

__all__ = [
    "TEST_PAUSE_VARIABLE",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_output_folder",
    "folder_transaction",
    "output_lock",
    "output_path",
]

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
# ``after-swap``, the writer prints ``test-pause: <moment> <pid>`` on stderr at that moment and
# sleeps for a minute, so a test can interrupt it there (SIGINT, SIGKILL). Never set it outside the test suite.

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


_SPECIAL = (
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a fifo"),
    (stat.S_ISSOCK, "a socket"),
)


def output_path(
    target: str | os.PathLike,
    inputs: Sequence[str | os.PathLike] = (),
    option: str = "out",
    kind: str = "folder",
    may_hold_inputs: bool = False,
) -> Path:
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
        raise InputError(f"{{{option}}} is empty; give the path of a {kind}")
    out = Path(os.path.realpath(text))
    try:
        mode = os.stat(out).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as error:
        raise InputError(f"{text}: {error.strerror}; give another {{{option}}}") from None
    if mode is not None:
        for test, what in _SPECIAL:
            if test(mode):
                raise InputError(f"{text} is {what}, not a {kind}; give another {{{option}}}")
    if out.parent == out:
        raise InputError(f"{text} is the root of the file system; give a {kind} inside it for {{{option}}}")
    for source in inputs:
        src = Path(os.path.realpath(os.fspath(source)))
        if src == out:
            raise InputError(
                f"{{{option}}} {text} is the input {source}; give another {{{option}}} so the input is not replaced"
            )
        if kind == "folder" and not may_hold_inputs and out in src.parents:
            raise InputError(f"{{{option}}} {text} holds the input {source}; give a {kind} that does not contain it")
    return out


def check_output_folder(
    folder: str | os.PathLike,
    names: Sequence[str],
    force: bool,
    inputs: Sequence[str | os.PathLike] = (),
    may_hold_inputs: bool = False,
) -> Path:
    """``folder`` resolved, if results named ``names`` may be written there.

    Raises
    ------
    InputError
        If ``folder`` is empty, a file or a special file, is or holds one of ``inputs``, or
        already holds one of ``names`` and ``force`` is false.
    """
    out = output_path(folder, inputs, may_hold_inputs=may_hold_inputs)
    if os.path.lexists(out) and not out.is_dir():
        raise InputError(f"{folder} is a file; give a folder for {{out}}")
    existing = [name for name in names if os.path.lexists(out / name)]
    if existing and not force:
        raise InputError(
            f"{folder} already holds {existing[0]}; choose another {{out}} folder or pass {{force}} to replace it"
        )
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
                raise InputError(f"{lock} is not a lock file of napari-mems-kin; remove it and run again") from None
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
            raise InputError(
                f"another run ({who}) is writing {folder}; wait for it to end, or remove {lock} if it has gone"
            )
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            pid = _read_pid(lock)
            who = f"pid {pid}" if pid is not None else "another process"
            raise InputError(
                f"another run ({who}) is writing {folder}; wait for it to end or choose another {{out}}"
            ) from None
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
            raise InputError(f"{out} is not a folder; give a folder for {{out}}")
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
