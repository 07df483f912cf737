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

``--table [--stages]``: for 12 x 12 (one spot a frame, 20 000 frames), 340 x 460 and 2048 x 2048
frames, each at PSF sigma 1.2, 2.0 and 3.4 px (the paper's 160 nm over a pixel of 160 / sigma nm),
ours and Picasso's Mpx/s (Picasso on the first 10 frames of 2048^2; it has no 12 x 12 box), the
ratio, our share of the memory bandwidth (a NumPy sum of a 2048^2 uint16 stack), and with
``--stages`` each stage's time a frame. The stacks are in memory.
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
    """Print the CPU time per frame of each stage of ``localize``'s default detection, in one thread."""
    stack, _ = open_stack(path)
    print("stages, CPU time per frame in one thread:")
    for name, seconds in stage_times(stack).items():
        print(f"  {name:48s} {1e3 * seconds:6.2f} ms")


def stage_times(stack: np.ndarray, pixel_size_nm: float = PIXEL_SIZE_NM) -> dict[str, float]:
    """Seconds per frame of each stage of ``localize``'s default path: the detection's and the ROI
    cut's stages frame by frame (CPU time in one thread), then the fit, the table's assembly and
    the flags over all the frames in one batch (wall time, the fit on all cores), and beside them
    the compiled path that ``localize`` takes for the detection and the cut (one thread)."""
    import importlib

    from napari_mems_kin.localization import detection as d
    from napari_mems_kin.localization.fit import fit_ragged
    from napari_mems_kin.localization.localizer import localize_parameters

    ours_localize = importlib.import_module("napari_mems_kin.localization.localizer")
    n, (h, w) = stack.shape[0], stack.shape[1:]
    p = localize_parameters(pixel_size_nm, {})
    offset, gain, z, k = p.offset_adu, p.gain_adu_per_photon, float(p.significance), float(p.k)
    eight, tile, margin = (
        p.connectivity == 8,
        int(p.background_tile_px),
        -1 if p.margin_px is None else int(p.margin_px),
    )
    workspace = d.Workspace()
    d.detect_frame(stack[0], p, workspace)  # warm-up
    totals: dict[str, float] = {}
    clock = time.thread_time

    def tick(name, started):
        totals[name] = totals.get(name, 0.0) + clock() - started
        return clock()

    def frame(i, batch):
        t = clock()
        raw = stack[i]
        finite = d.finite_photons(raw, offset, gain)
        medians, sds = d._tile_levels(raw, offset, gain, tile, finite)
        t = tick("tile statistics", t)
        y_axis, x_axis = d._interpolation(h, medians.shape[0]), d._interpolation(w, medians.shape[1])
        score, components, claimed, scratch, first, last = workspace.take((h, w))
        levels = (raw, offset, gain, medians, sds, y_axis, x_axis, score, z, first, last)
        if finite and min(h, w) >= 3 and np.isfinite(medians).all() and np.isfinite(sds).all():
            peak = d._sparse_maps_spans(*levels)
        else:
            peak = np.nan
            d._local_maps_spans(*levels)
        t = tick("significance map", t)
        areas, *_, candidates = d._label_spans(score, 0.0, 1.0, z, eight, components, first, last)
        t = tick("labelling", t)
        excess = d._excess_of(raw, offset, gain, medians, y_axis, x_axis, candidates)
        found = d._quarter_height_regions(
            raw, offset, gain, medians, sds, y_axis, x_axis, score, components, areas, candidates, excess,
            z, k, int(p.min_area), eight, claimed, scratch,
        )  # fmt: skip
        regions = d._finish_regions(raw, offset, gain, found, k, margin, bool(p.exclude_edge), medians, sds, peak)
        t = tick("regions (quarter height, area opening, ROIs)", t)
        rois, boxes, areas, touches, _, background, threshold, frame_levels = regions
        m = len(rois)
        sizes = (rois[:, 2] - rois[:, 0]) * (rois[:, 3] - rois[:, 1])
        pixel_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        pixels, initial = np.empty(pixel_offsets[-1]), np.empty((m, 5))
        saturated, nonfinite = np.empty(m, bool), np.empty(m, bool)
        ours_localize._cut_rois(
            raw, offset, gain, rois, background, threshold, 65535.0, True, frame_levels[2] * gain + offset - 0.5,
            pixel_offsets, pixels, initial, saturated, nonfinite,
        )  # fmt: skip
        rows = np.zeros((m, 13))
        rows[:, 0], rows[:, 1:5], rows[:, 5], rows[:, 6] = i, rois, areas, touches
        rows[:, 7], rows[:, 8], rows[:, 9], rows[:, 10] = saturated, nonfinite, background, threshold
        rows[:, 11], rows[:, 12] = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
        ours_localize._add(batch, (pixels, initial, rows))
        t = tick("ROI cut and seeds (eq. 4)", t)
        d.clear_used(components, candidates, claimed, found, score, first, last)
        first[:], last[:] = w, -1
        workspace.done = True
        tick("scratch maps cleared", t)

    frame(0, ours_localize._Batch.empty())  # a warm-up: each kernel compiles for these types, or loads
    totals.clear()
    batch = ours_localize._Batch.empty()
    for i in range(n):
        frame(i, batch)
    t = clock()
    ours_localize._cut_block(0, stack, p, 65535.0, workspace)
    compiled = clock() - t
    rows = np.concatenate(batch.rows)
    heights, widths = (rows[:, 4] - rows[:, 2]).astype(np.int64), (rows[:, 3] - rows[:, 1]).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(heights * widths)]).astype(np.int64)
    data, initial = np.concatenate(batch.pixels), np.concatenate(batch.initial)
    started = time.perf_counter()
    fit_ragged(data, offsets, heights, widths, initial, p.estimator, p.psf, p.xtol, p.ftol, p.max_iterations)
    fit = time.perf_counter() - started
    started = time.perf_counter()
    table = ours_localize._fit_gathered(batch, p)
    totals["fit (LM, all cores)"] = fit
    totals["table assembly"] = max(time.perf_counter() - started - fit, 0.0)
    started = time.perf_counter()
    ours_localize._flag(table, p)
    totals["flags"] = time.perf_counter() - started
    totals["detection + cut, compiled, as localize runs it"] = compiled
    return {name: seconds / n for name, seconds in totals.items()}


#: the table's stacks: frame size (Y, X), frames, particles a frame
TABLE_SIZES = {"12x12": ((12, 12), 20000, 1), "340x460": ((340, 460), 300, 13), "2048x2048": ((2048, 2048), 40, 30)}
#: the table's PSF widths, px: sCMOS at 60x, a middle one, the paper's optics
TABLE_SIGMAS_PX = (1.2, 2.0, 3.4)
PSF_SIGMA_NM = 160.0


def table_stack(size: str, sigma_px: float, seed: int = 5) -> tuple[np.ndarray, float, int]:
    """A uint16 stack of ``size`` whose PSF is ``sigma_px`` wide (the paper's 160 nm over a pixel of
    160 / sigma nm), its pixel size and its particles in all. 12 x 12 frames hold one spot each,
    drawn directly (the simulator's scene does not fit in them)."""
    from napari_mems_kin.simulation.render import pixel_fractions

    shape, n_frames, n_particles = TABLE_SIZES[size]
    pixel_nm = PSF_SIGMA_NM / sigma_px
    if size == "12x12":
        rng = np.random.default_rng(seed)
        centres = 5.5 + rng.uniform(-1, 1, (n_frames, 2))
        stack = np.empty((n_frames, *shape), np.uint16)
        for i, (x, y) in enumerate(centres):
            spot = np.outer(pixel_fractions(y, sigma_px, 0, 12), pixel_fractions(x, sigma_px, 0, 12))
            expected = 15.0 + 20000.0 * spot
            stack[i] = np.minimum(rng.poisson(expected), 65535)
        return stack, pixel_nm, n_frames
    diameter_nm = 0.45 * min(shape) * pixel_nm
    stack, truth = simulate(
        "paper",
        n_particles=n_particles,
        n_positions=n_frames // 2,
        field_shape_px=shape,
        pixel_size_nm=pixel_nm,
        sigma_nm=PSF_SIGMA_NM,
        constellation_diameter_nm=diameter_nm,
        min_separation_nm=max(1500.0, 8 * PSF_SIGMA_NM),
        step_mean_nm=min(47.3, 0.2 * min(shape) * pixel_nm / (n_frames // 2)),
        n_transients=0,
        seed=seed,
    )
    return stack, pixel_nm, len(truth.particles)


def memory_bandwidth_mpx_s(repeats: int = 5) -> float:
    """The machine's floor: a NumPy sum of a 2048 x 2048 uint16 stack (40 frames, in memory), Mpx/s."""
    stack = np.ones((40, 2048, 2048), np.uint16)
    stack.sum(dtype=np.uint64)
    seconds = min(_timed(lambda: stack.sum(dtype=np.uint64)) for _ in range(repeats))
    return stack.size / seconds / 1e6


def _timed(function) -> float:
    started = time.perf_counter()
    function()
    return time.perf_counter() - started


def run_table(args) -> None:
    """The issue-28 table: ours beside Picasso for each frame size and PSF width, the stages, and
    the fraction of the memory bandwidth."""
    floor = memory_bandwidth_mpx_s()
    print(f"memory bandwidth (NumPy sum of a 2048^2 uint16 stack): {floor:.0f} Mpx/s ({2 * floor / 1e3:.1f} GB/s)")
    rows, stages = [], {}
    for size in args.sizes:
        for sigma_px in TABLE_SIGMAS_PX:
            stack, pixel_nm, expected = table_stack(size, sigma_px)
            n = stack.shape[0]
            megapixels = stack.size / 1e6
            run = lambda: localize(stack, pixel_size_nm=pixel_nm)  # noqa: E731
            run()  # warm-up: numba compiles or loads its cache
            seconds, found = best_seconds(run, args.repeats)
            ours_mpx = megapixels / seconds
            picasso = "n/a"
            ratio = "n/a"
            if size != "12x12":
                measured = _picasso_rate(stack, pixel_nm, args, size)
                if measured is not None:
                    rate, n_locs, n_picasso = measured
                    share = round(expected * n_picasso / n)
                    picasso, ratio = f"{rate:.1f} ({n_locs} of {share} fits)", f"{ours_mpx / rate:.1f}x"
            rows.append(
                f"| {size} | {sigma_px:g} | {n} | {len(found)} of {expected} | {1e3 * seconds / n:.3f} "
                f"| {ours_mpx:.0f} | {picasso} | {ratio} | {ours_mpx / floor:.1%} |"
            )
            if args.stages:
                stages[(size, sigma_px)] = stage_times(stack[: min(n, 2000)], pixel_nm)
            print(rows[-1], flush=True)
    print(
        "\n| frame size | σ (px) | frames | fits | ms a frame | ours Mpx/s | Picasso Mpx/s | ours / Picasso "
        "| of bandwidth |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if stages:
        names = list(next(iter(stages.values())))
        print(
            "\nstages, ms a frame (detection and cut: CPU time in one thread, frame by frame; fit, table and "
            "flags: wall time, all frames in one batch; last, the compiled path localize takes, one thread)"
        )
        print("| frame size | σ (px) | " + " | ".join(names) + " |")
        print("|---|---|" + "---|" * len(names))
        for (size, sigma_px), times in stages.items():
            print(f"| {size} | {sigma_px:g} | " + " | ".join(f"{1e3 * times[k]:.3f}" for k in names) + " |")


def _picasso_rate(stack: np.ndarray, pixel_nm: float, args, size: str) -> tuple[float, int, int] | None:
    """Picasso's Mpx/s on the stack's first frames (``--picasso-frames``), read from a TIFF, its fits
    and the frames it ran on."""
    try:
        from picasso import io as picasso_io  # noqa: F401
    except ImportError:
        return None
    n = min(len(stack), args.picasso_frames or (10 if size == "2048x2048" else len(stack)))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "picasso.tif"
        tifffile.imwrite(path, stack[:n])
        warm = Path(folder) / "warm-up.tif"
        tifffile.imwrite(warm, stack[:2])
        picasso_runner(warm, args.min_net_gradient, pixel_nm)()
        seconds, locs = best_seconds(picasso_runner(path, args.min_net_gradient, pixel_nm), args.repeats)
    return stack[:n].size / 1e6 / seconds, len(locs), n


def picasso_runner(path: Path, min_net_gradient: float, pixel_size_nm: float = PIXEL_SIZE_NM):
    try:
        from picasso import io as picasso_io
        from picasso import localize as picasso_localize
    except ImportError:
        return None
    camera = {"Baseline": 0, "Sensitivity": 1, "Gain": 1, "Pixelsize": pixel_size_nm, "Quantum Efficiency": 1}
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
    parser.add_argument(
        "--table",
        action="store_true",
        help="the table of frame sizes (12x12, 340x460, 2048x2048) and PSF widths (1.2, 2.0, 3.4 px), with the "
        "memory bandwidth's fraction (and the stages with --stages)",
    )
    parser.add_argument("--sizes", nargs="+", default=list(TABLE_SIZES), choices=list(TABLE_SIZES))
    args = parser.parse_args()
    if args.table:
        return run_table(args)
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
