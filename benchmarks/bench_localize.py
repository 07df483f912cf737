"""Frames per second of ``localize`` end to end beside Picasso's ``localize``, on the same TIFF.

Run: ``.venv/bin/python benchmarks/bench_localize.py`` after ``pip install -e .[bench]``
(without Picasso, ``picassosr``, only our rate is printed).

The stack is simulated with the paper's optics: 300 frames of 340 x 460 px, 13 particles per
frame, written once as a plain uint16 TIFF. Both engines read that file from disk, detect and fit
every particle in every frame: ours with the paper's method (threshold, area opening, eq. 4,
LM at 1e-6), Picasso with its defaults (``gausslq``, its own tolerance and threading) and a
15 px box, with the net-gradient threshold set so that it finds the same 13 particles a frame.
Each rate is the best of a few repeats after a warm-up (numba compiles on first use in both),
measured in one run; the ratio is printed.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import tifffile

from napari_mems_kin import localize, simulate
from napari_mems_kin.io import open_stack

PIXEL_SIZE_NM = 46.82


def make_stack(path: Path, seed: int = 5) -> np.ndarray:
    stack, truth = simulate("paper", n_particles=13, n_positions=150, field_shape_px=(340, 460),
                            constellation_diameter_nm=12000.0, n_transients=0, seed=seed)
    tifffile.imwrite(path, stack)
    return truth


def best_seconds(function, repeats: int) -> tuple[float, object]:
    best, result = np.inf, None
    for _ in range(repeats):
        started = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - started)
    return best, result


#: the paper's literal Step 1: one global threshold, tight quarter-height boxes
LITERAL = dict(threshold="global", margin_px=0)


def ours(path: Path, **options):
    stack, _ = open_stack(path)
    return localize(stack, pixel_size_nm=PIXEL_SIZE_NM, **options)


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
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "stack.tif"
        truth = make_stack(path)
        n_frames = int(truth.particles["frame"].max()) + 1
        expected = len(truth.particles)
        print(f"stack: {n_frames} frames of 340 x 460 px, {expected} particles in all "
              f"({expected / n_frames:.0f} per frame)")

        ours(path)  # warm-up: numba compiles or loads its cache
        seconds, table = best_seconds(lambda: ours(path), args.repeats)
        our_fps = n_frames / seconds
        print(f"napari-mems-kin localize: {our_fps:8.1f} frames/s  ({len(table)} fits, "
              f"{(table['status'] == 'converged').mean():.1%} converged)")
        ours(path, **LITERAL)
        seconds, literal = best_seconds(lambda: ours(path, **LITERAL), args.repeats)
        print(f"napari-mems-kin localize, the paper's literal Step 1 (--threshold global --margin 0): "
              f"{n_frames / seconds:8.1f} frames/s  ({len(literal)} fits); default / literal "
              f"{our_fps / (n_frames / seconds):.2f}x")

        picasso = picasso_runner(path, args.min_net_gradient)
        if picasso is None:
            print("Picasso (picassosr) is not installed: pip install -e .[bench] for the side-by-side")
            return
        picasso()  # warm-up
        seconds, locs = best_seconds(picasso, args.repeats)
        picasso_fps = n_frames / seconds
        print(f"Picasso localize (gausslq): {picasso_fps:8.1f} frames/s  ({len(locs)} fits)")
        if len(locs) != expected:
            print(f"  note: Picasso found {len(locs)} spots, not {expected}; adjust --min-net-gradient")
        print(f"ratio ours / Picasso: {our_fps / picasso_fps:.1f}x")


if __name__ == "__main__":
    main()
