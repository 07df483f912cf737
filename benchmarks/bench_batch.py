"""Wall time of ``napari-mems-kin batch`` on 6 small stacks (2-worker LocalCluster) beside 6
``napari-mems-kin analyze`` runs one after another, as a user would type them.

Run: ``.venv/bin/python benchmarks/bench_batch.py``. The stacks are simulated with the ``small``
preset (the paper's optics, 6 particles), ``--positions`` positions x 2 frames each, and written
as OME-TIFF once. Both sides are the console commands in fresh processes, so both pay their
start-up; the batch side includes starting and stopping its cluster. Also printed, for
reference: the same 6 analyses one after another inside one warm Python process (no start-up at
all), which is the hardest comparison for a batch. Results are compared; the ratios are printed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from napari_mems_kin.io.files import file_sha256
from napari_mems_kin.io.stacks import open_stack
from napari_mems_kin.pipeline import analyze
from napari_mems_kin.simulation.parameters import simulation_parameters
from napari_mems_kin.simulation.simulator import simulate_truth, write_simulation

COMMAND = str(Path(sys.executable).with_name("napari-mems-kin"))


def timed(argv: list[str]) -> float:
    started = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--positions", type=int, default=200, help="actuator positions per stack (2 frames each)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        paths = []
        for seed in range(6):
            truth = simulate_truth(simulation_parameters("small", n_positions=args.positions, seed=seed))
            write_simulation(truth, root / f"device{seed}")
            paths.append(root / f"device{seed}" / "stack.ome.tif")
        timed([COMMAND, "analyze", str(paths[0]), "--out", str(root / "warm")])  # numba's cache, the OS's

        serial = sum(
            timed([COMMAND, "analyze", str(path), "--out", str(root / "serial" / f"device{i}")])
            for i, path in enumerate(paths)
        )
        parallel = timed([COMMAND, "batch", *map(str, paths), "--out", str(root / "batch"), "--workers", "2"])

        started = time.perf_counter()
        for i, path in enumerate(paths):
            stack, pixel = open_stack(path)
            analyze(stack, pixel_size_nm=pixel, source=str(path), source_sha256=file_sha256(path)).save(
                root / "inprocess" / f"device{i}"
            )
        in_process = time.perf_counter() - started

        table = pd.read_csv(root / "batch" / "batch_summary.csv")
        same = all(
            pd.read_csv(root / "serial" / f"device{i}" / "steps.csv").equals(pd.read_csv(Path(folder) / "steps.csv"))
            for i, folder in enumerate(table["folder"])
        )
        stack, _ = open_stack(paths[0])
        print(f"6 stacks of {stack.shape[0]} frames x {stack.shape[1]} x {stack.shape[2]} px")
        print(f"6 x 'napari-mems-kin analyze', one after another: {serial:6.1f} s")
        print(f"'napari-mems-kin batch', 2-worker LocalCluster   : {parallel:6.1f} s  (cluster start/stop included)")
        print(f"ratio batch / analyze runs                       : {parallel / serial:.2f}  (target <= 0.65)")
        print(
            f"for reference, 6 analyses in one warm process    : {in_process:6.1f} s  "
            f"(batch / that = {parallel / in_process:.2f})"
        )
        print(f"same steps tables: {same}")


if __name__ == "__main__":
    main()
