"""``analyze`` on many stacks as dask tasks: a local cluster, or an existing scheduler.

Each stack gets a sub-folder with the files of ``analyze``, named after the stack's file name,
sanitized and made unique (``stack``, ``stack-2``, ...); ``batch_summary.csv`` has one row per
stack (its ``subfolder``, its summary's scalar keys, a ``status`` of ``done``, ``skipped`` or
``failed``, and the ``error`` of a failed one; text cells that a spreadsheet would read as a
formula are prefixed with ``'``). A stack whose sub-folder already holds a summary of the same
input (SHA-256) analysed with the same request is skipped. A stack that fails is reported in the
table while the others complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import unicodedata
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import pandas as pd

from . import __version__
from .config.parameters import flag_words
from .errors import InputError
from .io.transactions import atomic_write_text, check_output_folder, output_lock

__all__ = ["BATCH_SUMMARY", "batch", "request_sha256"]

BATCH_SUMMARY = "batch_summary.csv"


def request_sha256(options: dict, pixel_size_nm: float | None) -> str:
    """A digest of what was asked of ``analyze`` (options, pixel size, package version, and the
    bytes of a grid calibration named: a calib.json rewritten makes the results stale)."""
    request = {"options": options, "pixel_size_nm": pixel_size_nm, "version": __version__}
    calibration = options.get("calibration")
    if calibration and os.path.isfile(calibration):
        from .io.files import file_sha256

        request["calibration_sha256"] = file_sha256(calibration)
    text = json.dumps(request, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


#: Characters a spreadsheet reads as the start of a formula.
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def _stem(path: Path) -> str:
    return re.sub(r"(\.ome)?\.tiff?$", "", path.name, flags=re.IGNORECASE)


def _safe_name(path: Path) -> str:
    """A sub-folder name from a stack's file name: the TIFF suffixes dropped, no path separators,
    control characters or undecodable bytes, no leading dots, dashes or spaces; ``stack`` if
    nothing is left."""
    name = os.fsencode(_stem(path)).decode("utf-8", "replace")
    name = "".join(c for c in name if unicodedata.category(c)[0] != "C")  # control, format, surrogate
    name = re.sub(r"[/\\:\ufffd]", "_", name)
    name = name.lstrip(" .-").rstrip(" .")[:100].rstrip(" .")
    return name or "stack"


def _folder_names(stacks: Sequence[Path]) -> list[str]:
    """One sub-folder name per stack, sanitized (:func:`_safe_name`) and unique.

    A name that several stacks share is kept by the first of them whose file name gave it
    unchanged, in the order of their resolved paths; the others get ``NAME-2``, ``NAME-3``, ...,
    skipping every name another stack has as its own (and ``batch_summary.csv``), compared
    without case. The same stacks get the same sub-folders in every run, so current results are
    found and skipped.
    """
    reserved = BATCH_SUMMARY.casefold()
    bases = [f"{b}_" if b.casefold() == reserved else b for b in map(_safe_name, stacks)]
    taken = {base.casefold() for base in bases} | {BATCH_SUMMARY.casefold()}
    names: list[str | None] = [None] * len(stacks)
    groups: dict[str, list[int]] = {}
    for index, base in enumerate(bases):
        groups.setdefault(base.casefold(), []).append(index)
    for members in groups.values():
        members.sort(key=lambda i: (_stem(stacks[i]) != bases[i], os.path.realpath(stacks[i]), i))
        first, *others = members
        names[first] = bases[first]
        for index in others:
            count = 2
            while f"{bases[index]}-{count}".casefold() in taken:
                count += 1
            names[index] = f"{bases[index]}-{count}"
            taken.add(names[index].casefold())
    return names


def _escape_formulas(table: pd.DataFrame) -> pd.DataFrame:
    """Text cells that a spreadsheet would run as a formula, prefixed with a single quote."""
    table = table.copy()
    for column in table.columns:
        if not pd.api.types.is_numeric_dtype(table[column]):  # object or pandas' str dtype
            table[column] = [
                f"'{v}" if isinstance(v, str) and v.startswith(_FORMULA_START) else v for v in table[column]
            ]
    return table


def _current(folder: Path, input_sha256: str, request: str) -> dict | None:
    """The summary in ``folder`` if it is complete and of this input and request, else None."""
    from .results.result import RESULT_FILES

    if not all((folder / name).is_file() for name in RESULT_FILES):
        return None
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if summary.get("input_sha256") == input_sha256 and summary.get("request_sha256") == request:
        return summary
    return None


def analyze_one(stack_path: str, folder: str, options: dict, pixel_size_nm: float | None, force: bool) -> dict:
    """One batch task: analyze a stack into its folder. Never raises; returns a summary row.

    Runs in a dask worker; numba uses one thread there, the cluster provides the parallelism.
    """
    import numba

    from .io.files import file_sha256
    from .io.stacks import open_stack, resolve_pixel_size
    from .pipeline import analyze
    from .results.result import RESULT_FILES

    numba.set_num_threads(1)
    row = {"input": stack_path, "folder": folder, "status": "failed", "error": ""}
    try:
        out = Path(folder)
        input_sha256 = file_sha256(stack_path)
        request = request_sha256(options, pixel_size_nm)
        current = _current(out, input_sha256, request)
        if current is not None and not force:
            return {**_scalars(current), **row, "status": "skipped"}
        check_output_folder(out, RESULT_FILES, force, inputs=[stack_path])  # others replaced only with --force
        stack, metadata_pixel_nm = open_stack(stack_path)
        pixel = pixel_size_nm
        if not (options.get("calibration") and pixel_size_nm is None and metadata_pixel_nm is None):
            pixel = resolve_pixel_size(stack_path, pixel_size_nm, metadata_pixel_nm)  # else the calibration's
        result = analyze(stack, pixel_size_nm=pixel, source=stack_path, source_sha256=input_sha256, **options)
        result.summary["request_sha256"] = request
        result.save(out, force=force)
        return {**_scalars(result.summary), **row, "status": "done"}
    except InputError as error:
        return {**row, "error": error.worded(flag_words)}  # the table is the command line's: its flags
    except Exception as error:  # a task must report, not take the batch down
        return {**row, "error": f"{type(error).__name__}: {error}"}


def _start_method() -> str:
    """How local workers start: forked (they inherit the imports, ~2 s sooner) unless numba's
    OpenMP threads already run in this process, which a fork would not carry over safely."""
    import multiprocessing

    try:
        from numba.np.ufunc import parallel

        threads_started = bool(getattr(parallel, "_is_initialized", True))
    except ImportError:
        threads_started = True
    return "fork" if "fork" in multiprocessing.get_all_start_methods() and not threads_started else "spawn"


def _scalars(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if not isinstance(v, (dict, list))}


def batch(
    stacks: Sequence[str | Path],
    out: str | Path,
    scheduler: str | None = None,
    workers: int = 2,
    pixel_size_nm: float | None = None,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    **options,
) -> pd.DataFrame:
    """Analyze many stacks on a dask cluster; writes ``out/<stack>/`` and ``out/batch_summary.csv``.

    Parameters
    ----------
    stacks : sequence of paths
        TIFF or OME-TIFF stacks.
    out : path
        The batch folder.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:port``); a
        ``LocalCluster`` of ``workers`` processes otherwise. dask sends pickles to and from the
        scheduler, which runs them: connect only to a scheduler you trust, and use ``tls://``
        across machines.
    workers : int
    pixel_size_nm : float, optional
        Overrides every file's metadata.
    force : bool
        Re-analyze stacks whose results are current, and replace results of other requests.
        Without it, a stack whose sub-folder holds results of another input or request fails
        with that message (its results are kept) while the others run.
    progress : callable(done, total), optional
    **options
        As for :func:`~napari_mems_kin.pipeline.analyze`.

    Returns
    -------
    DataFrame
        The rows of ``batch_summary.csv``, in the order of ``stacks``.
    """
    if options.get("calibration"):  # the workers may start elsewhere
        options = {**options, "calibration": os.path.abspath(options["calibration"])}
    paths = _checked_stacks(stacks, workers, pixel_size_nm, options)
    out = check_output_folder(out, (), force, inputs=paths, may_hold_inputs=True)
    if any(os.path.realpath(p) == str(out / BATCH_SUMMARY) for p in paths):
        raise InputError(f"{out / BATCH_SUMMARY} is one of the stacks; give another {{out}}")
    names = _folder_names(paths)
    folders = [out / name for name in names]
    with output_lock(out):  # one batch at a time on this folder
        out.mkdir(parents=True, exist_ok=True)
        with _dask_client(scheduler, workers) as client:
            rows = _run_tasks(client, paths, folders, options, pixel_size_nm, force, progress)
        table = pd.DataFrame(rows)
        table.insert(2, "subfolder", names)
        front = ["input", "folder", "subfolder", "status", "error"]
        table = table[front + [c for c in table.columns if c not in front]]
        atomic_write_text(out / BATCH_SUMMARY, _escape_formulas(table).to_csv(index=False))
    return table


def _checked_stacks(
    stacks: Sequence[str | Path], workers: int, pixel_size_nm: float | None, options: dict
) -> list[Path]:
    """The stacks as paths, once they exist and the options make sense (before any task starts).

    Raises
    ------
    InputError
        For no stacks, a missing file, fewer than one worker or a bad option.
    """
    from .config.parameters import Parameters

    paths = [Path(p) for p in stacks]
    if not paths:
        raise InputError("give one or more stacks to analyze")
    for path in paths:
        try:
            str(path).encode("utf-8")
        except UnicodeEncodeError:
            shown = os.fsencode(path).decode("utf-8", "backslashreplace")
            raise InputError(
                f"{shown}: the file name is not valid UTF-8 text, so it cannot be written in "
                f"{BATCH_SUMMARY}; rename the file"
            ) from None
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise InputError(f"{missing[0]}: no such file; give the paths of TIFF or OME-TIFF stacks")
    if workers < 1:
        raise InputError(f"{{workers}} {workers}: give 1 or more")
    from .pipeline import calibrated_parameters

    calibrated_parameters(Parameters.from_mapping({**options, "pixel_size_nm": pixel_size_nm}))  # a bad file: now
    return paths


@contextmanager
def _workers_ignore_sigint(method: str) -> Iterator[None]:
    """Worker processes started in the block ignore SIGINT: a Ctrl-C in the terminal reaches the
    whole process group, and only this process should answer it, by closing the cluster, rather
    than every worker printing its traceback.

    Forked workers inherit a handler that only notes the press (in the worker, where nobody reads
    it); this process raises the KeyboardInterrupt of a press noted during the start when the block
    ends. Spawned workers inherit only an ignored signal, so a press while they start is lost.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pressed = []
    handler = (lambda signum, frame: pressed.append(signum)) if method == "fork" else signal.SIG_IGN
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pressed:
        raise KeyboardInterrupt


@contextmanager
def _dask_client(scheduler: str | None, workers: int) -> Iterator:
    """A client of the scheduler at ``scheduler``, or of a LocalCluster of ``workers`` processes;
    closed (with the local cluster) when the block ends."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    cluster = None
    saved_scheduler = dask.config.get("scheduler", None)
    if scheduler is not None:
        _check_scheduler_address(scheduler)
        try:
            client = Client(scheduler, timeout="10s")
        except Exception as error:  # distributed raises many kinds (even an AssertionError from its IO loop)
            _restore_scheduler(saved_scheduler)  # a Client that failed to connect stays the default
            reason = re.sub(r"\s+", " ", str(error)).strip() or type(error).__name__
            raise InputError(
                f"{{scheduler}} {scheduler!r}: cannot reach the dask scheduler there ({reason}); give "
                "the address of a running scheduler you trust, tcp://HOST:PORT or tls://HOST:PORT"
            ) from None
    else:
        method = _start_method()
        with dask.config.set({"distributed.worker.multiprocessing-method": method}):
            try:
                with _workers_ignore_sigint(method):
                    # the workers' own log lines (a task cancelled by a Ctrl-C ...) stay off stderr
                    cluster = LocalCluster(
                        n_workers=workers,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                        silence_logs=logging.CRITICAL,
                    )
            except KeyboardInterrupt:
                if cluster is not None:
                    cluster.close()
                raise
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        _restore_scheduler(saved_scheduler)


def _check_scheduler_address(scheduler: str) -> None:
    """Refuse an address that cannot name a scheduler before a Client is made of it: a Client
    that fails half-built lingers, and its clean-up can block the next one.

    Raises
    ------
    InputError
        If ``scheduler`` is not ``scheme://host:port`` of a scheme dask knows.
    """
    from distributed.comm.addressing import get_address_host_port, parse_address

    try:
        parse_address(scheduler, strict=True)
        get_address_host_port(scheduler)
    except (ValueError, TypeError) as error:
        reason = re.sub(r"\s+", " ", str(error)).strip() or type(error).__name__
        raise InputError(
            f"{{scheduler}} {scheduler!r}: not a dask scheduler address ({reason}); give the address of "
            "a running scheduler you trust, tcp://HOST:PORT or tls://HOST:PORT"
        ) from None


def _restore_scheduler(saved: object) -> None:
    """Put back dask's default scheduler as it was before a Client made itself the default, so
    that later dask work in the same process (the GUI's lazy stacks) does not look for it."""
    import dask

    if saved is None:
        dask.config.config.pop("scheduler", None)
    else:
        dask.config.set(scheduler=saved)


def _run_tasks(
    client,
    paths: list[Path],
    folders: list[Path],
    options: dict,
    pixel_size_nm: float | None,
    force: bool,
    progress: Callable[[int, int], None] | None,
) -> list[dict]:
    """One :func:`analyze_one` task per stack; the summary rows in the order of ``paths``."""
    from distributed import as_completed

    futures = {
        client.submit(analyze_one, str(path), str(folder), options, pixel_size_nm, force, pure=False): i
        for i, (path, folder) in enumerate(zip(paths, folders))
    }
    rows: list[dict | None] = [None] * len(paths)
    for done, future in enumerate(as_completed(futures), start=1):
        rows[futures[future]] = future.result()
        if progress is not None:
            progress(done, len(paths))
    return rows
