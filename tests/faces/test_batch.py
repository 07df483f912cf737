"""batch: many stacks as dask tasks, on a local cluster and on a scheduler started here."""

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from napari_mems_kin import analyze
from napari_mems_kin.batch import BATCH_SUMMARY, batch
from napari_mems_kin.cli import main
from napari_mems_kin.io.stacks import open_stack
from napari_mems_kin.simulation.parameters import simulation_parameters
from napari_mems_kin.simulation.simulator import simulate_truth, write_simulation


@pytest.fixture(scope="module")
def stacks(tmp_path_factory):
    root = tmp_path_factory.mktemp("stacks")
    paths = []
    for seed in range(3):
        folder = root / f"device{seed}"
        write_simulation(simulate_truth(simulation_parameters("small", n_positions=15, seed=seed)), folder)
        paths.append(folder / "stack.ome.tif")
    broken = root / "broken.tif"
    broken.write_text("not a TIFF")
    return paths, broken


def test_batch_matches_separate_runs_skips_current_results_and_reports_a_failure(stacks, tmp_path):
    paths, broken = stacks
    out = tmp_path / "batch"
    table = batch([*paths, broken], out, workers=2)
    assert list(table["status"]) == ["done", "done", "done", "failed"]
    assert "not a readable TIFF" in table.loc[3, "error"]
    assert (out / BATCH_SUMMARY).is_file()
    folders = table["folder"].tolist()
    assert len(set(folders)) == 4  # three stacks called stack.ome.tif get their own folders
    for path, folder in zip(paths, folders):
        stack, pixel = open_stack(path)
        alone = analyze(stack, pixel_size_nm=pixel)
        # Equal to the fit's own tolerance (1e-6), not bit for bit: the fit's fast-math sums may
        # round differently with the scratch arrays' alignment, and a fit then stops an iteration
        # sooner or later (seen in a fresh clone: theta 1.7e-7 relative apart in one frame).
        for name in ("poses", "steps"):
            pd.testing.assert_frame_equal(
                pd.read_csv(Path(folder) / f"{name}.csv"),
                pd.read_csv(pd.io.common.StringIO(getattr(alone, name).to_csv(index=False))),
                rtol=1e-6,
                atol=1e-3,
            )
        summary = json.loads((Path(folder) / "summary.json").read_text())
        assert summary["step_mean_nm"] == pytest.approx(alone.summary["step_mean_nm"], rel=1e-6)
    written = {f: (Path(f) / "summary.json").stat().st_mtime_ns for f in folders[:3]}
    again = batch(paths, out, workers=1)
    assert list(again["status"]) == ["skipped"] * 3
    assert {f: (Path(f) / "summary.json").stat().st_mtime_ns for f in folders[:3]} == written
    # other parameters: the earlier results are kept unless --force
    changed = batch(paths[:1], out, workers=1, first_n=5)
    assert changed.loc[0, "status"] == "failed" and "--force" in changed.loc[0, "error"]
    assert batch(paths[:1], out, workers=1, first_n=5, force=True).loc[0, "status"] == "done"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_batch_on_a_running_scheduler(stacks, tmp_path, capsys):
    paths, _ = stacks
    port = free_port()
    dask = str(Path(sys.executable).with_name("dask"))
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [dask, "worker", f"tcp://127.0.0.1:{port}", "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        from distributed import Client

        deadline = time.time() + 60
        while time.time() < deadline:  # wait until the worker has joined
            try:
                with Client(f"tcp://127.0.0.1:{port}", timeout="2s") as client:
                    if client.scheduler_info()["workers"]:
                        break
            except OSError:
                pass
            time.sleep(0.5)
        code = main(
            ["batch", *map(str, paths[:2]), "--out", str(tmp_path / "remote"), "--scheduler", f"tcp://127.0.0.1:{port}"]
        )
        assert code == 0, capsys.readouterr().err
        table = pd.read_csv(tmp_path / "remote" / BATCH_SUMMARY)
        assert list(table["status"]) == ["done", "done"]
    finally:
        worker.terminate()
        scheduler.terminate()
        worker.wait(20)
        scheduler.wait(20)


def test_batch_bad_input(stacks, tmp_path, capsys):
    paths, _ = stacks
    assert main(["batch", str(tmp_path / "missing.tif"), "--out", str(tmp_path / "b")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["batch", str(paths[0]), "--out", str(tmp_path / "b"), "--workers", "0"]) == 2
    assert main(["batch", str(paths[0]), "--out", str(tmp_path / "b"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the dask scheduler" in err and err.count("\n") == 2
