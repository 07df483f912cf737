"""Live mode: what one kinematics update costs as the fits accumulate, and the latency from a
page written to its pose known while a writer appends pages to a TIFF.

Run: ``.venv/bin/python benchmarks/bench_watch.py [--positions 500] [--fps 50] [--field 2048]``

The stack is the ``paper`` preset (388 x 882 px, 6 device particles), 2 frames per position;
``--field 2048``: 2048 x 2048 px uint16 frames with 30 particles (``bench_localize``'s large
sensor, 8 MB a page), 250 positions unless told.
1. Kinematics: :func:`~napari_mems_kin.pipeline.analyze_localizations` (linking, roles,
   registration, steps, uncertainties) on the fits of the first 100, 250, 500 and all frames:
   the cost of :meth:`LiveAnalysis.update`, recomputed on the accumulated table, against the
   cost of localizing those frames (done once per frame, as they arrive).
2. Following: a writer process appends the pages to a TIFF at ``--fps`` (one ``TiffWriter``,
   flushed after each page, on a fixed schedule; the rate achieved is printed) while
   :meth:`LiveAnalysis.follow` follows it with the command line's settings (poll 0.2 s, an
   update at most once a second); the latency from each page
   written (the writer's clock) to its pose known, in each quarter of the pages (a lag that grows
   shows as a rising median) and its trend (least squares, s per 100 pages), and the final result
   against ``analyze``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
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


def write_pages(source: Path, path: Path, fps: float, times: Path, ready=None) -> None:
    """Append the frames of the ``.npy`` at ``source`` to the TIFF at ``path`` as pages, one every
    ``1 / fps`` s on the clock however long writing one takes (one ``TiffWriter``, flushed after
    each page); the monotonic clock's time of each page written, into ``times`` (``.npy``).
    ``ready`` (an event) is set when the frames are loaded and the clock starts."""
    frames = np.load(source)  # all in memory before the clock starts: a page costs only its writing
    written = []
    if ready is not None:
        ready.set()
    started = time.monotonic()
    with tifffile.TiffWriter(path) as tw:
        for index, frame in enumerate(frames):
            tw.write(np.asarray(frame), contiguous=False, metadata=None)
            tw.filehandle.flush()
            written.append(time.monotonic())
            time.sleep(max(0.0, started + (index + 1) / fps - time.monotonic()))
    np.save(times, np.asarray(written))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--positions", type=int, help="actuator positions (frames = 2 x positions; 500, or 250 with --field 2048)"
    )
    parser.add_argument("--fps", type=float, default=50.0, help="pages the writer appends per second")
    parser.add_argument("--field", choices=("paper", "2048"), default="paper", help="the preset's frames or 2048^2")
    args = parser.parse_args()
    if args.field == "2048":
        settings = {**CASES["2048"], "n_positions": args.positions or 250}
    else:
        settings = {"n_positions": args.positions or 500}
    stack, _ = simulate("paper", seed=7, **settings)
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

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "acquisition.tif"
        path.touch()
        source = Path(folder) / "frames.npy"
        np.save(source, stack)
        shape = stack.shape
        del stack  # (the writer holds the frames now: 4 GB of 2048² pages once, not twice)
        times = Path(folder) / "written.npy"
        context = multiprocessing.get_context("spawn")  # a process of its own, as a camera's software is
        ready = context.Event()
        writer = context.Process(target=write_pages, args=(source, path, args.fps, times, ready))
        live = LiveAnalysis(path, pixel_size_nm=PIXEL_NM)
        updates: list[float] = []
        writer.start()
        ready.wait()  # (loading 4 GB of frames takes longer than the idle timeout)
        live.follow(
            poll_s=0.2,
            idle_timeout_s=2.0,
            update_interval_s=1.0,
            on_update=lambda lv, result: updates.append(time.monotonic()),
        )
        writer.join()
        written = np.load(times)
        result = live.finish()
        latency = live.timing["pose_s"].to_numpy() - np.asarray(written)
        gaps = np.diff(updates)
        print(
            f"following {n} pages of {shape[1]}x{shape[2]} px written at {args.fps:g} frames/s "
            f"({(n - 1) / (written[-1] - written[0]):.1f} frames/s): {len(updates)} updates, at most "
            f"{gaps.max() if len(gaps) else float('nan'):.2f} s apart; latency page written -> pose known "
            f"median {np.median(latency):.3f} s, max {latency.max():.3f} s"
        )
        quarters = [f"{np.median(part):.3f}" for part in np.array_split(latency, 4)]
        trend = np.polyfit(np.arange(n), latency, 1)[0] * 100
        print(
            f"  latency by quarter of the pages, median: {' / '.join(quarters)} s; trend {trend:+.4f} s per 100 pages"
        )
        pixels, _ = open_stack(path)
        batch = analyze(pixels, pixel_size_nm=PIXEL_NM, source=str(path), source_sha256=file_sha256(path))
        pd.testing.assert_frame_equal(result.steps, batch.steps)
        pd.testing.assert_frame_equal(result.poses, batch.poses)
        print("final steps and poses identical to analyze on the finished file")


if __name__ == "__main__":
    main()
