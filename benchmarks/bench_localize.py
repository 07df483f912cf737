"""Frames per second of ``localize`` end to end beside Picasso's ``localize``, on the same TIFF.

Run: ``.venv/bin/python benchmarks/bench_localize.py`` after ``pip install -e .[bench]``
(without Picasso, ``picassosr``, only our rate is printed).

The stack is simulated with the paper's optics: 300 frames of 340 x 460 px, 13 particles per
frame (``--field 2048``: 150 frames of 2048 x 2048 px, 30 particles), written once as a plain
uint16 TIFF. Both engines read that file from disk, detect and fit
every particle in every frame: ours with the paper's method (threshold, area opening, eq. 4,
LM at 1e-6), Picasso with its defaults (``gausslq``, its own tolerance and threading) and a
15 px box, with the net-gradient threshold set so that it finds the same 13 particles a frame.
Each rate is the best of a few repeats after a warm-up (numba compiles on first use in both),
measured in one run; the ratio is printed, and our CPU time per frame (with another process on
the machine, wall time alone understates a run that would have both cores).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
import tifffile

from napari_mems_kin import localize, simulate
from napari_mems_kin.io.stacks import open_stack

PIXEL_SIZE_NM = 46.82


#: the stacks: (frames/2 positions, field, particles, constellation diameter in nm)
CASES = {
    "paper": dict(n_particles=13, n_positions=150, field_shape_px=(340, 460), constellation_diameter_nm=12000.0),
    "2048": dict(n_particles=30, n_positions=75, field_shape_px=(2048, 2048), constellation_diameter_nm=60000.0),
}


def make_stack(path: Path, case: str = "paper", seed: int = 5, n_positions: int | None = None):
    """Simulate ``case`` and write it as a plain uint16 TIFF at ``path``; its truth."""
    settings = dict(CASES[case])
    if n_positions is not None:
        settings["n_positions"] = n_positions
    stack, truth = simulate("paper", n_transients=0, seed=seed, **settings)
    tifffile.imwrite(path, stack)
    return truth


def best_seconds(function, repeats: int) -> tuple[float, object]:
    best, result, _ = best_seconds_cpu(function, repeats)
    return best, result


def best_seconds_cpu(function, repeats: int) -> tuple[float, object, float]:
    """The best wall time of ``repeats`` calls, the last result, and the CPU time (all threads) of
    the best call."""
    best, result, cpu = np.inf, None, np.nan
    for _ in range(repeats):
        started, started_cpu = time.perf_counter(), time.process_time()
        result = function()
        seconds = time.perf_counter() - started
        if seconds < best:
            best, cpu = seconds, time.process_time() - started_cpu
    return best, result, cpu


#: the paper's literal Step 1: one global threshold, tight quarter-height boxes
LITERAL = dict(threshold="global", margin_px=0)


def ours(path: Path, **options):
    stack, _ = open_stack(path)
    return localize(stack, pixel_size_nm=PIXEL_SIZE_NM, **options)


def stage_breakdown(path: Path) -> None:
    """CPU time per frame of each stage of ``localize``'s default detection, in one thread."""
    import importlib

    from napari_mems_kin.localization import detection as d
    from napari_mems_kin.localization.localizer import localize_parameters

    ours_localize = importlib.import_module("napari_mems_kin.localization.localizer")
    stack, _ = open_stack(path)
    n, (h, w) = stack.shape[0], stack.shape[1:]
    settings = localize_parameters(PIXEL_SIZE_NM, {})
    offset, gain, z = settings.offset_adu, settings.gain_adu_per_photon, float(settings.significance)
    workspace = d.Workspace()
    d.detect_frame(stack[0], settings, workspace)  # warm-up
    totals: dict[str, float] = {}
    clock = time.thread_time

    def tick(name, started):
        totals[name] = totals.get(name, 0.0) + clock() - started
        return clock()

    batch = ours_localize._Batch.empty()
    for i in range(n):
        t = clock()
        raw = stack[i]
        medians, sds = d._tile_levels(raw, offset, gain, int(settings.background_tile_px))
        t = tick("tile levels", t)
        y_axis, x_axis = d._interpolation(h, medians.shape[0]), d._interpolation(w, medians.shape[1])
        score, components, claimed, scratch, first, last = workspace.take((h, w))
        t = tick("scratch maps cleared", t)
        d._local_maps_spans(raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last)
        t = tick("score pass", t)
        areas, *_, candidates = d._label_spans(score, 0.0, 1.0, z, settings.connectivity == 8, components, first, last)
        workspace.candidates = candidates
        t = tick("labelling", t)
        excess = d._excess_of(raw, offset, gain, medians, y_axis, x_axis, candidates)
        order = candidates[np.argsort(-excess, kind="stable")]
        workspace.boxes = d._quarter_height_regions(
            raw,
            offset,
            gain,
            medians,
            sds,
            y_axis,
            x_axis,
            score,
            components,
            areas,
            order,
            z,
            float(settings.k),
            int(settings.min_area),
            settings.connectivity == 8,
            claimed,
            scratch,
        )
        workspace.done = True
        t = tick("candidates' order, regions", t)
        ours_localize._add(batch, ours_localize._cut(i, raw, settings, 65535.0, workspace))
        t = tick("detect_frame + ROI cut + seeds (again, whole)", t)
    started = time.perf_counter()
    table = ours_localize._fit_gathered(batch, settings)
    fitted = time.perf_counter()
    ours_localize._flag(table, settings)
    totals["fit + table (all frames in one batch, wall)"] = fitted - started
    totals["flags (wall)"] = time.perf_counter() - fitted
    print("stages, CPU time per frame in one thread:")
    for name, seconds in totals.items():
        print(f"  {name:48s} {1e3 * seconds / n:6.2f} ms")


def picasso_runner(path: Path, min_net_gradient: float):
    try:
        from picasso import io as picasso_io
        from picasso import localize as picasso_localize
    except ImportError:
        return None
    camera = {"Baseline": 0, "Sensitivity": 1, "Gain": 1, "Pixelsize": PIXEL_SIZE_NM, "Quantum Efficiency": 1}
    identification = {"Min. Net Gradient": min_net_gradient, "Box Size": 15}

    def run():
        movie, _ = picasso_io.load_movie(str(path))
        locs, _ = picasso_localize.localize(movie, camera_info=camera, identification_parameters=identification)
        return locs

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--min-net-gradient", type=float, default=20000.0)
    parser.add_argument(
        "--field",
        choices=sorted(CASES),
        default="paper",
        help="paper: 300 frames of 340 x 460 px, 13 particles; 2048: 150 frames of 2048 x 2048 px, 30 particles",
    )
    parser.add_argument("--positions", type=int, default=None, help="positions (2 frames each) instead of the case's")
    parser.add_argument("--no-literal", action="store_true", help="skip the paper's literal Step 1")
    parser.add_argument("--stages", action="store_true", help="also print the time of each stage per frame")
    parser.add_argument(
        "--picasso-frames",
        type=int,
        default=None,
        help="time Picasso on the stack's first N frames only (it is slow on large frames)",
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "stack.tif"
        truth = make_stack(path, args.field, n_positions=args.positions)
        n_frames = int(truth.particles["frame"].max()) + 1
        expected = len(truth.particles)
        height, width = CASES[args.field]["field_shape_px"]
        megapixels = n_frames * height * width / 1e6
        print(
            f"stack: {n_frames} frames of {height} x {width} px (uint16 TIFF, memory-mapped), {expected} particles "
            f"in all ({expected / n_frames:.0f} per frame)"
        )

        ours(path)  # warm-up: numba compiles or loads its cache
        seconds, table, cpu = best_seconds_cpu(lambda: ours(path), args.repeats)
        our_fps = n_frames / seconds
        print(
            f"napari-mems-kin localize: {our_fps:8.1f} frames/s, {megapixels / seconds:7.1f} Mpx/s  "
            f"({len(table)} fits, {(table['status'] == 'converged').mean():.1%} converged)"
        )
        cores = numba.get_num_threads()
        print(
            f"  CPU {1e3 * cpu / n_frames:.1f} ms a frame over its {cores} threads, {cpu / seconds:.2f} cores busy "
            f"(load average {os.getloadavg()[0]:.1f} over {os.cpu_count()} cores: "
            "another process's share is not ours); "
            f"{megapixels / (cpu / cores):.0f} Mpx/s if the {cores} cores were ours alone"
        )
        if args.stages:
            stage_breakdown(path)
        if args.no_literal:
            return _picasso_column(path, args, n_frames, megapixels, expected, our_fps)
        ours(path, **LITERAL)
        seconds, literal = best_seconds(lambda: ours(path, **LITERAL), args.repeats)
        print(
            f"napari-mems-kin localize, the paper's literal Step 1 (--threshold global --margin 0): "
            f"{n_frames / seconds:8.1f} frames/s  ({len(literal)} fits); default / literal "
            f"{our_fps / (n_frames / seconds):.2f}x"
        )

        _picasso_column(path, args, n_frames, megapixels, expected, our_fps)


def _picasso_column(path: Path, args, n_frames: int, megapixels: float, expected: int, our_fps: float) -> None:
    if picasso_runner(path, args.min_net_gradient) is None:
        print("Picasso (picassosr) is not installed: pip install -e .[bench] for the side-by-side")
        return
    # Picasso on the stack's first frames (all, unless --picasso-frames): the same frames, a rate per frame
    stack = tifffile.memmap(path)
    n = n_frames if args.picasso_frames is None else min(args.picasso_frames, n_frames)
    if n < n_frames:
        path = path.with_name("picasso.tif")
        tifffile.imwrite(path, stack[:n])
        expected = round(expected * n / n_frames)
        megapixels *= n / n_frames
    warm = path.with_name("warm-up.tif")
    tifffile.imwrite(warm, stack[:2])
    del stack
    picasso_runner(warm, args.min_net_gradient)()  # warm-up: numba compiles
    seconds, locs = best_seconds(picasso_runner(path, args.min_net_gradient), args.repeats)
    picasso_fps = n / seconds
    print(
        f"Picasso localize (gausslq), {n} frames: {picasso_fps:8.1f} frames/s, {megapixels / seconds:7.1f} Mpx/s  "
        f"({len(locs)} fits)"
    )
    if abs(len(locs) - expected) > 0.02 * expected:
        print(f"  note: Picasso found {len(locs)} spots, not {expected}; adjust --min-net-gradient")
    print(f"ratio ours / Picasso: {our_fps / picasso_fps:.1f}x")


if __name__ == "__main__":
    main()
