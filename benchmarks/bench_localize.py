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
    parser.add_argument("--field", choices=sorted(CASES), default="paper",
                        help="paper: 300 frames of 340 x 460 px, 13 particles; 2048: 150 frames of 2048 x 2048 px, "
                             "30 particles")
    parser.add_argument("--positions", type=int, default=None, help="positions (2 frames each) instead of the case's")
    parser.add_argument("--no-literal", action="store_true", help="skip the paper's literal Step 1")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "stack.tif"
        truth = make_stack(path, args.field, n_positions=args.positions)
        n_frames = int(truth.particles["frame"].max()) + 1
        expected = len(truth.particles)
        height, width = CASES[args.field]["field_shape_px"]
        megapixels = n_frames * height * width / 1e6
        print(f"stack: {n_frames} frames of {height} x {width} px (uint16 TIFF, memory-mapped), {expected} particles "
              f"in all ({expected / n_frames:.0f} per frame)")

        ours(path)  # warm-up: numba compiles or loads its cache
        seconds, table = best_seconds(lambda: ours(path), args.repeats)
        our_fps = n_frames / seconds
        print(f"napari-mems-kin localize: {our_fps:8.1f} frames/s, {megapixels / seconds:7.1f} Mpx/s  "
              f"({len(table)} fits, {(table['status'] == 'converged').mean():.1%} converged)")
        if args.no_literal:
            return _picasso_column(path, args, n_frames, megapixels, expected, our_fps)
        ours(path, **LITERAL)
        seconds, literal = best_seconds(lambda: ours(path, **LITERAL), args.repeats)
        print(f"napari-mems-kin localize, the paper's literal Step 1 (--threshold global --margin 0): "
              f"{n_frames / seconds:8.1f} frames/s  ({len(literal)} fits); default / literal "
              f"{our_fps / (n_frames / seconds):.2f}x")

        _picasso_column(path, args, n_frames, megapixels, expected, our_fps)


def _picasso_column(path: Path, args, n_frames: int, megapixels: float, expected: int, our_fps: float) -> None:
    picasso = picasso_runner(path, args.min_net_gradient)
    if picasso is None:
        print("Picasso (picassosr) is not installed: pip install -e .[bench] for the side-by-side")
        return
    picasso()  # warm-up
    seconds, locs = best_seconds(picasso, args.repeats)
    picasso_fps = n_frames / seconds
    print(f"Picasso localize (gausslq): {picasso_fps:8.1f} frames/s, {megapixels / seconds:7.1f} Mpx/s  "
          f"({len(locs)} fits)")
    if len(locs) != expected:
        print(f"  note: Picasso found {len(locs)} spots, not {expected}; adjust --min-net-gradient")
    print(f"ratio ours / Picasso: {our_fps / picasso_fps:.1f}x")


if __name__ == "__main__":
    main()
