"""This checkout's code against another's, interleaved: the fit kernel and ``analyze`` end to end.

Run: ``.venv/bin/python benchmarks/bench_interleaved.py OTHER/src [--rounds 7]``

A refactoring must not cost speed. Each round runs one fresh process per checkout (this one,
then the other, then the other way round the next round, so that neither always goes first),
each timing the public API only — which both layouts share:

1. ``fit_rois`` on 20 000 simulated 15 x 15 px spots, each engine seeding itself (best of 5);
2. ``analyze`` of the ``paper`` preset's stack (``--positions``, default 250: 500 frames of
   388 x 882 px), numba's cache warm, best of 3.

It prints, per measurement, the median over the rounds of each checkout, their ratio (this one
over the other: below 1 is faster) and the run-to-run spread (the median absolute deviation of
each checkout's rounds, in per cent of its median), so that a ratio can be read against the noise.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench_analyze import best_seconds

HERE = Path(__file__).resolve().parents[1] / "src"
PIXEL_NM = 46.82


def measure(data_path: str) -> dict:
    """The two timings with the code on ``sys.path``, on the data saved at ``data_path``."""
    from napari_mems_kin import analyze, fit_rois

    data = np.load(data_path)
    rois, stack = data["rois"], data["stack"]
    fit_rois(rois[:100])  # numba's cache is loaded on first use
    analyze(stack[:20], pixel_size_nm=PIXEL_NM)
    return {
        "fit_rois_s": best_seconds(lambda: fit_rois(rois), 5),
        "analyze_s": best_seconds(lambda: analyze(stack, pixel_size_nm=PIXEL_NM), 3),
    }


def make_data(path: Path, positions: int) -> None:
    """20 000 spots (amplitude 2000 photons, sigma 1.6 px, offset 100, Poisson noise) and the
    ``paper`` preset's stack."""
    from napari_mems_kin import simulate

    rng = np.random.default_rng(0)
    n, size = 20_000, 15
    yy, xx = np.mgrid[:size, :size]
    x0 = size // 2 + rng.uniform(-1, 1, n)
    y0 = size // 2 + rng.uniform(-1, 1, n)
    model = 100.0 + 2000.0 * np.exp(-((xx - x0[:, None, None]) ** 2 + (yy - y0[:, None, None]) ** 2) / (2 * 1.6**2))
    rois = rng.poisson(model).astype(np.float64)
    stack, _ = simulate("paper", n_positions=positions, seed=0)
    np.savez(path, rois=rois, stack=stack)


def run(src: Path, data_path: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    done = subprocess.run(
        [sys.executable, __file__, "--measure", str(data_path)], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", type=Path, nargs="?", help="the other checkout's src")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--positions", type=int, default=250)
    parser.add_argument("--measure", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure)))
        return
    if args.other is None:
        parser.error("give the other checkout's src")
    sources = {"this": HERE, "other": args.other.resolve()}
    with tempfile.TemporaryDirectory() as folder:
        data_path = Path(folder) / "data.npz"
        make_data(data_path, args.positions)
        rounds: dict[str, list[dict]] = {name: [] for name in sources}
        for index in range(args.rounds):
            order = list(sources) if index % 2 == 0 else list(sources)[::-1]
            for name in order:
                rounds[name].append(run(sources[name], data_path))
    print(f"{args.rounds} rounds interleaved; this = {HERE}, other = {sources['other']}")
    print(f"  {'':14s}{'this':>12s}{'other':>12s}{'this/other':>12s}{'spread this':>13s}{'spread other':>14s}")
    for key, label in (("fit_rois_s", "fit_rois"), ("analyze_s", "analyze")):
        values = {name: np.array([r[key] for r in rounds[name]]) for name in sources}
        medians = {name: float(np.median(v)) for name, v in values.items()}
        spread = {name: 100 * float(np.median(np.abs(v - medians[name]))) / medians[name] for name, v in values.items()}
        print(
            f"  {label:14s}{medians['this']:11.4f}s{medians['other']:11.4f}s{medians['this'] / medians['other']:12.3f}"
            f"{spread['this']:12.1f}%{spread['other']:13.1f}%"
        )


if __name__ == "__main__":
    main()
