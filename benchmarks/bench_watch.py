"""Live mode: what one kinematics update costs as the fits accumulate, and the latency from a
page written to its pose known while a writer appends pages to a TIFF.

Run: ``.venv/bin/python benchmarks/bench_watch.py [--positions 500] [--fps 50] [--field 2048] [--step-nm 30]``

The stack is the ``paper`` preset (388 x 882 px, 6 device particles), 2 frames per position;
``--field 2048``: 2048 x 2048 px uint16 frames with 30 particles (``bench_localize``'s large
sensor, 8 MB a page), 250 positions unless told (500 fit the field with ``--step-nm 30``).
1. Kinematics: :func:`~napari_mems_kin.pipeline.analyze_localizations` (linking, roles,
   registration, steps, uncertainties) on the fits of the first 100, 250, 500 and all frames:
   the cost of :meth:`LiveAnalysis.update`, recomputed on the accumulated table, against the
   cost of localizing those frames (done once per frame, as they arrive).
2. Following: a writer process appends the pages to a TIFF at ``--fps`` (one ``TiffWriter``,
   flushed after each page, on a fixed schedule; the rate achieved is printed) while
   :meth:`LiveAnalysis.follow` follows it with the command line's settings (poll 0.2 s, an
   update at most once a second, the poses extended in between); the latency from each page
   written (the writer's clock) to its pose known (provisional or not) and to an update's
   analysis of it, in each quarter of the pages (a lag that grows shows as a rising median) and
   its trend (least squares, s per 100 pages); how far the provisional poses are from the final
   ones (in their standard errors); and the final result against ``analyze``. The writer runs
   alone first, for the rate the machine writes pages at without a follower, and both processes'
   CPU time per page is printed (the follower's by thread: detection, the main thread's reading,
   fitting and extensions, the SHA-256, numba's own, and the threads that ended: the updates').
   ``--writer preallocated`` (the default) writes into a file whose memory is set aside before
   the clock (``fallocate``, in RAM on ``/dev/shm`` where there is one), as a camera's recorder
   streams into a preallocated file: on this VM a page written to fresh page-cache memory costs
   the kernel 10-27 ms (the host backs each new page), more than the follower's work on it;
   ``--writer append``: plain appends to a new file in the temporary folder.
"""

from __future__ import annotations

import argparse
import ctypes
import inspect
import multiprocessing
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile

from bench_analyze import best_seconds  # the sibling scripts: run from benchmarks/ or by its path
from bench_localize import CASES
from napari_mems_kin import Parameters, analyze, localize, simulate
from napari_mems_kin.io.files import file_sha256
from napari_mems_kin.io.stacks import open_stack
from napari_mems_kin.pipeline import analyze_localizations
from napari_mems_kin.watch import LiveAnalysis

PIXEL_NM = 46.82


def _preallocate(handle, nbytes: int) -> bool:
    """Set aside ``nbytes`` for the open file ``handle`` without changing its size (Linux's
    ``fallocate`` with ``FALLOC_FL_KEEP_SIZE``); whether it was done."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.fallocate(handle.fileno(), 1, ctypes.c_long(0), ctypes.c_long(nbytes)) == 0
    except (OSError, AttributeError):
        return False


def write_pages(source: Path, path: Path, fps: float, times: Path, ready=None, preallocate: bool = False) -> None:
    """Append the frames of the ``.npy`` at ``source`` to the TIFF at ``path`` as pages, one every
    ``1 / fps`` s on the clock however long writing one takes (one ``TiffWriter``, flushed after
    each page); the monotonic clock's time of each page written, into ``times`` (``.npy``), and the
    CPU seconds of the writing (user + system) beside it (``times`` with ``.cpu.npy``).
    ``ready`` (an event) is set when the frames are loaded and the clock starts. ``preallocate``:
    the file's memory is set aside first (:func:`_preallocate`)."""
    frames = np.load(source)  # all in memory before the clock starts: a page costs only its writing
    written = []
    with open(path, "wb") as handle:
        if preallocate and not _preallocate(handle, frames.nbytes + 2**24):
            print(f"  (could not preallocate {path}: plain appends)")
        if ready is not None:
            ready.set()
        before = time.process_time()
        started = time.monotonic()
        with tifffile.TiffWriter(handle, bigtiff=frames.nbytes > 2**32 - 2**28) as tw:  # BigTIFF past 4 GB
            for index, frame in enumerate(frames):
                tw.write(np.asarray(frame), contiguous=False, metadata=None)
                handle.flush()
                written.append(time.monotonic())
                time.sleep(max(0.0, started + (index + 1) / fps - time.monotonic()))
        cpu = time.process_time() - before
    np.save(times, np.asarray(written))
    np.save(times.with_suffix(".cpu.npy"), np.asarray([cpu]))


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of this process's threads so far, by the name of their Python
    thread less its number (``localize``, ``frame-sha256``, ``MainThread``), ``numba`` for threads
    Python does not know (numba's parallel kernels'); empty where ``/proc`` does not tell."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    names = {thread.native_id: thread.name.rsplit("_", 1)[0] for thread in threading.enumerate()}
    seconds: dict[str, float] = {}
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return seconds
    for task in tasks:
        try:
            with open(f"/proc/self/task/{task}/stat") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = names.get(int(task), "numba")
        seconds[name] = seconds.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return seconds


def _writer(context, source: Path, path: Path, fps: float, times: Path, preallocate: bool):
    """The writer process, started, once its frames are loaded and its clock runs."""
    ready = context.Event()
    writer = context.Process(target=write_pages, args=(source, path, fps, times, ready, preallocate))
    writer.start()
    ready.wait()  # (loading 4 GB of frames takes longer than the idle timeout)
    return writer


def _rate(written: np.ndarray) -> float:
    return (len(written) - 1) / (written[-1] - written[0])


def _compare_provisional(provisional: list[pd.DataFrame], final: pd.DataFrame) -> None:
    """Print how far the provisional poses were from the final ones: in their standard errors, and in nm / urad."""
    if not provisional:
        print("  no provisional poses")
        return
    given = pd.concat(provisional).set_index("frame")
    final = final.set_index("frame").loc[given.index]
    parts = []
    for column, se, unit in (
        ("x_nm", "x_se_nm", "nm"),
        ("y_nm", "y_se_nm", "nm"),
        ("theta_urad", "theta_se_urad", "urad"),
    ):
        off = (given[column] - final[column]).abs()
        parts.append(
            f"{column} max {np.nanmax(off / final[se]):.3f} SE ({np.nanmax(off):.3g} {unit}), "
            f"RMS {np.sqrt(np.nanmean((off / final[se]) ** 2)):.3f} SE"
        )
    print(
        f"  provisional poses ({len(given)} of {given.index.nunique()} frames) against the final: " + "; ".join(parts)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--positions", type=int, help="actuator positions (frames = 2 x positions; 500, or 250 with --field 2048)"
    )
    parser.add_argument("--fps", type=float, default=50.0, help="pages the writer appends per second")
    parser.add_argument("--field", choices=("paper", "2048"), default="paper", help="the preset's frames or 2048^2")
    parser.add_argument("--step-nm", type=float, help="the mean step (the preset's 47.3 nm unless told)")
    parser.add_argument(
        "--stack-cache", help="a .npy of the simulated stack: read if there (an earlier run's, same settings), or made"
    )
    parser.add_argument(
        "--writer",
        choices=("preallocated", "append"),
        default="preallocated",
        help="pages into a file whose memory is set aside first (in /dev/shm where there), or plain appends",
    )
    args = parser.parse_args()
    if args.field == "2048":
        settings = {**CASES["2048"], "n_positions": args.positions or 250}
    else:
        settings = {"n_positions": args.positions or 500}
    if args.step_nm is not None:
        settings.update(step_mean_nm=args.step_nm, step_sd_nm=args.step_nm * 10.6 / 47.3)
    cache = Path(args.stack_cache) if args.stack_cache else None
    if cache is not None and cache.exists():  # an earlier run's, with the same settings
        stack = np.load(cache, mmap_mode="r")
        print(f"the stack from {cache}")
    else:
        stack, _ = simulate("paper", seed=7, **settings)
        if cache is not None:
            np.save(cache, stack)
    n = len(stack)
    localize(stack[:4], pixel_size_nm=PIXEL_NM)  # numba's first use
    start = time.perf_counter()
    table = localize(stack, pixel_size_nm=PIXEL_NM)
    per_frame = (time.perf_counter() - start) / n
    print(f"{n} frames of {stack.shape[1]}x{stack.shape[2]} px: localization {per_frame * 1e3:.2f} ms a frame, once")
    analyze_localizations(table[table["frame"] < 100], Parameters(pixel_size_nm=PIXEL_NM), np.arange(100))  # warm-up
    for count in sorted({100, 250, 500, n} & set(range(1, n + 1))):
        part = table[table["frame"] < count]
        seconds = best_seconds(
            lambda: analyze_localizations(part, Parameters(pixel_size_nm=PIXEL_NM), np.arange(count)), 3
        )
        print(
            f"  kinematics update on {count:5d} frames: {seconds * 1e3:7.1f} ms "
            f"({seconds / (count * per_frame):.2f}x localizing them)"
        )

    preallocate = args.writer == "preallocated"
    place = "/dev/shm" if preallocate and os.path.isdir("/dev/shm") else None
    with tempfile.TemporaryDirectory() as folder, tempfile.TemporaryDirectory(dir=place) as pages:
        path = Path(pages) / "acquisition.tif"
        source = cache if cache is not None else Path(folder) / "frames.npy"
        if cache is None:
            np.save(source, stack)
        shape = stack.shape
        del stack  # (the writer holds the frames now: 4 GB of 2048² pages once, not twice)
        times = Path(folder) / "written.npy"
        context = multiprocessing.get_context("spawn")  # a process of its own, as a camera's software is
        where = "in RAM" if place else "in the temporary folder"
        _writer(context, source, path, args.fps, times, preallocate).join()
        alone, alone_cpu = np.load(times), float(np.load(times.with_suffix(".cpu.npy"))[0])
        print(
            f"the writer alone ({args.writer}, {where}): {_rate(alone):.1f} pages/s, "
            f"{alone_cpu / n * 1e3:.1f} ms of CPU a page"
        )
        path.unlink()
        path.touch()
        live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
        updates: list[float] = []
        provisional: list[pd.DataFrame] = []  # the poses of each result beyond its update's frames

        def posed(lv, result) -> None:
            analysed = getattr(lv, "n_analysed", len(result.poses) if result is not None else 0)  # (older code)
            if result is not None and len(result.poses) > analysed:
                provisional.append(result.poses.iloc[analysed:])

        def updated(lv, result) -> None:
            updates.append(time.monotonic())
            posed(lv, result)

        writer = _writer(context, source, path, args.fps, times, preallocate)
        before, process_before = _thread_cpu_s(), time.process_time()
        extended = {"on_poses": posed} if "on_poses" in inspect.signature(live.follow).parameters else {}
        live.follow(poll_s=0.2, idle_timeout_s=2.0, update_interval_s=1.0, on_update=updated, **extended)
        after, process_cpu = _thread_cpu_s(), time.process_time() - process_before
        writer.join()
        written, writer_cpu = np.load(times), float(np.load(times.with_suffix(".cpu.npy"))[0])
        result = live.finish()
        timing = live.timing
        latency = timing["pose_s"].to_numpy() - np.asarray(written)
        gaps = np.diff(updates)
        print(
            f"following {n} pages of {shape[1]}x{shape[2]} px written at {args.fps:g} frames/s "
            f"({_rate(written):.1f} frames/s): {len(updates)} updates, at most "
            f"{gaps.max() if len(gaps) else float('nan'):.2f} s apart, {len(provisional)} results with "
            "provisional poses; "
            f"latency page written -> pose known median {np.median(latency):.3f} s, max {latency.max():.3f} s"
        )
        analysed = timing["analysed_s" if "analysed_s" in timing else "pose_s"].to_numpy() - written
        for name, values in (("pose known", latency), ("analysed", analysed)):
            quarters = [f"{np.median(part):.3f}" for part in np.array_split(values, 4)]
            trend = np.polyfit(np.arange(n), values, 1)[0] * 100
            print(
                f"  latency to {name} by quarter of the pages, median: {' / '.join(quarters)} s; max "
                f"{values.max():.3f} s; trend {trend:+.4f} s per 100 pages"
            )
        _compare_provisional(provisional, result.poses)
        spent = {name: seconds - before.get(name, 0.0) for name, seconds in after.items()}
        if after:  # threads that ended (the updates') are in the process's time only
            spent["ended threads"] = max(0.0, process_cpu - sum(spent.values()))
        threads = ", ".join(f"{name} {seconds / n * 1e3:.1f}" for name, seconds in sorted(spent.items()) if seconds > 0)
        print(
            f"  CPU a page, ms: the writer {writer_cpu / n * 1e3:.1f}; the follower "
            f"{(process_cpu if after else sum(spent.values())) / n * 1e3:.1f} ({threads})"
        )
        pixels, _ = open_stack(path)
        batch = analyze(pixels, pixel_size_nm=PIXEL_NM, source=str(path), source_sha256=file_sha256(path))
        pd.testing.assert_frame_equal(result.steps, batch.steps)
        pd.testing.assert_frame_equal(result.poses, batch.poses)
        print("final steps and poses identical to analyze on the finished file")


if __name__ == "__main__":
    main()
